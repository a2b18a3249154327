"""Incompressible hyperelastic membrane laws behind one interface (:class:`Material`).

One module per law, its W, derivatives and stability condition written out in its docstring:

================  =========================  ==============================================
``model``         scene keys                 W (constants in units of the stress unit S)
================  =========================  ==============================================
neo-hookean       (none)                     I1 - 3
mooney-rivlin     ``C2``                     (I1 - 3) + C2 (I2 - 3)
yeoh              ``C10, C20, C30``          C10 x + C20 x^2 + C30 x^3, x = I1 - 3
gent              ``mu, Jm``                 -(mu Jm / 2) ln(1 - x / Jm)
ogden             ``mu, alpha`` (lists)      sum mu_p / alpha_p (lam1^a_p + lam2^a_p + lam3^a_p - 3)
================  =========================  ==============================================

The stress unit S is the same for every law (S = C1 for Mooney-Rivlin, as in the paper):
P = p R / (S h), T = T / (S h). Neo-Hookean is C2 = 0, C10 = 1, Gent with mu = 2 at small
strain, Ogden with mu = [2], alpha = [2]; Ogden with mu = [2, -2 C2], alpha = [2, -2] is
Mooney-Rivlin with that C2.

Examples
--------
>>> from fem_torus.materials import Ogden, MooneyRivlin
>>> round(float(Ogden([2.0, -0.6], [2.0, -2.0]).energy(1.3, 0.9)
...             - MooneyRivlin(0.3).energy(1.3, 0.9)), 12)
0.0
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # (the laws are imported on first use, below)
    from ._base import Material

__all__ = [
    "Material",
    "NeoHookean",
    "MooneyRivlin",
    "Yeoh",
    "Gent",
    "Ogden",
    "Relaxed",
    "MODEL_KEYS",
    "from_spec",
    "as_material",
    "i1_terms",
]

#: the scene keys of each ``material.model``, in order (a scene gives only these)
MODEL_KEYS = {
    "neo-hookean": (),
    "mooney-rivlin": ("C2",),
    "yeoh": ("C10", "C20", "C30"),
    "gent": ("mu", "Jm"),
    "ogden": ("mu", "alpha"),
}


#: where each law lives: imported on first use (the scene format reads MODEL_KEYS without
#: numpy, so that ``fem-torus scenes`` starts fast)
_LAWS = {"Material": "_base", "i1_terms": "_base", "Gent": "gent", "MooneyRivlin": "mooney_rivlin",
         "NeoHookean": "mooney_rivlin", "Ogden": "ogden", "Relaxed": "relaxed", "Yeoh": "yeoh"}


def __getattr__(name: str):
    module = _LAWS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted([*globals(), *_LAWS])


def from_spec(spec) -> Material:
    """The material of a scene's ``[material]`` table (a :class:`~fem_torus.scene.MaterialSpec`)."""
    from .gent import Gent
    from .mooney_rivlin import MooneyRivlin, NeoHookean
    from .ogden import Ogden
    from .yeoh import Yeoh

    model = spec.model
    if model == "neo-hookean":
        return NeoHookean()
    if model == "mooney-rivlin":
        return MooneyRivlin(spec.C2)
    if model == "yeoh":
        return Yeoh(spec.C10, spec.C20, spec.C30)
    if model == "gent":
        return Gent(spec.mu, spec.Jm)
    if model == "ogden":
        return Ogden(spec.mu, spec.alpha)
    raise ValueError(f"unknown material model {model!r} (known: {', '.join(MODEL_KEYS)})")


def as_material(material) -> Material:
    """A :class:`Material` from a material, a scene's material table or a Mooney-Rivlin C2."""
    Material = globals().get("Material") or __getattr__("Material")  # (once imported: a lookup)
    if isinstance(material, Material):
        return material
    if hasattr(material, "model"):
        return from_spec(material)
    return __getattr__("MooneyRivlin")(float(material))
