"""Shooting reference solver for the inflation of a Mooney-Rivlin torus on a rim.

The method of Tamadapu & DasGupta (2014): the meridian equations are integrated from the
outer equator as an initial-value problem (scipy DOP853 at tight tolerance), the unknown
initial values and pressure are found by a search on the far-end conditions (Newton, or the
paper's Nelder-Mead), and the inflation path is followed by continuation in rho(0) (free,
compliant rim) or in the contact angle C (rigid rim).

It imports nothing from the finite-element package but the scene format, so that it can
judge the FE results independently.

Examples
--------
>>> from fem_torus.scene import load_scene
>>> from shooting_ref import trace_path
>>> result = trace_path(load_scene("paper-free-C0.3"))  # doctest: +SKIP
"""

from .continuation import trace_path
from .meridian import Model
from .problems import FreeProblem, RigidProblem
from .state import PathResult, ShootingState

__all__ = ["trace_path", "PathResult", "ShootingState", "Model", "FreeProblem", "RigidProblem"]
