"""Axisymmetric membrane finite elements for the inflated torus, with arc-length continuation.

The public entry point is :func:`trace_path` (what ``fem-torus solve`` calls). The pieces,
one concept per module:

* :mod:`.mesh` -- meridian meshes (uniform, graded, bundled, from files) and their checks;
* :mod:`.membrane`, :mod:`.pressure`, :mod:`.contact` -- the integrands of the potential
  (the membrane of any law of :mod:`fem_torus.materials`, follower pressure as a volume
  potential, rim) with exact first and second derivatives;
* :mod:`.assembly` -- the FE space on scikit-fem data and the vectorised assembly;
* :mod:`.linear`, :mod:`.newton`, :mod:`.system` -- bordered band solves, Newton with line
  search, the extended system (u, P) with one constraint;
* :mod:`.start`, :mod:`.continuation`, :mod:`.path` -- leaving the stress-free state, the
  arc-length path driver, the whole path of a scene; :mod:`.checkpoint` -- the driver's
  continuation state (the one codec of its restart data);
* :mod:`.post` -- stretches, stress resultants, path.csv rows and fields of a state;
* :mod:`.vibration` -- small vibrations of a state (:func:`modes`: mass and the second
  variation of the 3-D energy per wavenumber), :mod:`.stability` -- ``modes.track``'s targets;
* :mod:`.bench` -- the benchmark table (``fem-torus bench fe``).
"""

from .path import PathResult, build_problem, trace_path
from .post import State
from .vibration import modes

__all__ = ["trace_path", "PathResult", "State", "build_problem", "modes"]
