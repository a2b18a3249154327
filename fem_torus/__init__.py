"""fem-torus: finite inflation of a hyperelastic toroidal membrane on a cylindrical rim.

Two independent solvers of the same model (see ``README.md`` and the module docs):

* :mod:`fem_torus.fe` -- axisymmetric membrane finite elements with arc-length continuation;
* :mod:`shooting_ref` -- the shooting method of Tamadapu & DasGupta (2014), the reference.

Heavy modules are imported on first use, so ``import fem_torus`` is cheap.
"""

from .errors import InputError, MeshError, SceneError

__version__ = "0.1.0"

__all__ = ["Scene", "load_scene", "InputError", "SceneError", "MeshError", "__version__"]


def __getattr__(name):
    """``Scene`` and ``load_scene`` from :mod:`fem_torus.scene`, imported on first use (so that
    the command line starts, and a Ctrl-C during its start is handled, before numpy loads)."""
    if name in ("Scene", "load_scene"):
        from . import scene

        return getattr(scene, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
