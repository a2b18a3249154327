"""A first taut state for the continuation, from a collocation solve.

Near P = 0 the membrane is almost stress-free and a membrane has no transverse stiffness
without tension, so the shooting map from the outer equator becomes extremely sensitive to
its unknowns (a small change of eta'(0) turns the meridian around behind the crown). A
guess from the undeformed state is therefore useless for shooting. The start used here is a
collocation solve (scipy ``solve_bvp``) of the same equations, which sees the whole meridian
at once, from a uniformly dilated torus at a moderate outer radius; for the rigid rim that
free solution is then pushed onto the rim by a second collocation solve at the same pressure
with the junction angle as unknown. The result is only a guess: it is polished by the
shooting search before it becomes a state.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.integrate import solve_bvp
from scipy.optimize import brentq

from .meridian import Model, accelerations, first_integral
from .problems import ContactRegion

__all__ = ["free_guess", "rigid_guess", "StartError"]

_BVP_TOL = 1e-6
_BVP_NODES = 20000


class StartError(RuntimeError):
    """No collocation solution to start the path from."""


def _rhs(model: Model, P_of):
    r, C2, k = model.r, model.C2, model.k

    def f(theta, y, p):
        kk = np.where(y[0] < 1.0 - r, k, 0.0) if k else 0.0
        a, b = accelerations(np.cos(theta), np.sin(theta), y[0], y[2], y[3], P_of(p), r, C2, kk)
        return np.vstack([y[2], y[3], a, b])

    return f


def _solve(*args, **kw):
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return solve_bvp(*args, tol=_BVP_TOL, max_nodes=_BVP_NODES, **kw)


def free_guess(model: Model, rho0: float):
    """Collocation solution at outer radius ``rho0`` (free or compliant rim).

    Returns
    -------
    Z : ndarray
        ``(rho(0), eta'(0), P)``.
    sol : scipy BVP solution
        For :func:`rigid_guess`.

    Notes
    -----
    Start: the torus dilated by ``rho0 / (1 + r)`` (stretched and taut everywhere) and P = 1.
    """
    r = model.r

    def bc(ya, yb, p):
        return np.array([ya[1], ya[2], yb[1], yb[2], ya[0] - rho0])

    theta = np.linspace(0.0, math.pi, 101)
    scale = rho0 / (1.0 + r)
    y = scale * np.vstack([1.0 + r * np.cos(theta), r * np.sin(theta), -r * np.sin(theta), r * np.cos(theta)])
    sol = _solve(_rhs(model, lambda p: p[0]), bc, theta, y, p=[1.0])
    if sol.status != 0 or not np.all(np.isfinite(sol.y)):
        raise StartError(f"collocation at rho(0) = {rho0:g} failed: {sol.message}")
    return np.array([rho0, sol.y[3, 0], sol.p[0]]), sol


def rigid_guess(model: Model, rho0: float):
    """Collocation solution on a rigid rim near outer radius ``rho0``.

    Returns
    -------
    Z : ndarray
        ``(rho(0), eta'(0), P, C)``.

    Notes
    -----
    The free solution at ``rho0`` gives the pressure P and, where it crosses ``rho = 1 - r``,
    a first junction angle. At that P the free-boundary problem on ``[0, theta_j]`` (mapped to
    ``[0, 1]``, with ``theta_j`` a parameter) is solved with the conditions
    ``rho(theta_j) = 1 - r``, ``rho'(theta_j) = 0`` and ``eta(pi) = 0`` through the contact
    region.
    """
    r, rim = model.r, model.rim_radius
    Zf, free = free_guess(model, rho0)
    P = float(Zf[2])
    try:
        theta_c = brentq(lambda t: free.sol(t)[0] - rim, 0.5 * math.pi, math.pi)
    except ValueError:
        raise StartError("the free solution does not reach the rim at the start") from None
    rhs = _rhs(model, lambda p: P)

    def f(x, y, p):
        return p[0] * rhs(p[0] * x, y, p)

    def bc(ya, yb, p):
        tj = p[0]
        L = first_integral(math.cos(tj), yb[0], yb[2], yb[3], P, r, model.C2)
        rise = ContactRegion(model, tj, L, P).rise()
        return np.array([ya[1], ya[2], yb[0] - rim, yb[2], yb[1] + rise])

    x = np.linspace(0.0, 1.0, 101)
    sol = _solve(f, bc, x, free.sol(x * theta_c), p=[theta_c])
    if sol.status != 0 or not np.all(np.isfinite(sol.y)):
        raise StartError(f"rigid-rim collocation at P = {P:g} failed: {sol.message}")
    return np.array([sol.y[0, 0], sol.y[3, 0], P, math.pi - sol.p[0]])
