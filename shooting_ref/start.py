"""The first state of the path, at a small pressure ``P_first``.

Near P = 0 the membrane is almost stress-free, and a membrane has no transverse stiffness
without tension: the shooting map from the outer equator amplifies perturbations by about
``exp(6.7 / sqrt(P))``, and at ``P_first`` (1e-2 by default, down to 1e-6 when asked) no guess
made from the undeformed torus is good enough for Newton's method, not even with multiple
shooting. The first state is therefore reached from a taut one:

1. **A taut free state at a moderate pressure** ``P_top`` (strains of about 1 %): Newton's
   method on the multiple-shooting equations from the uniformly dilated torus, whose tension
   balances the pressure at the outer equator. Multiple shooting does not need a guess that
   integrates to the far end, so this simple guess converges (if not, at 0.5, 2, 0.25 and 4
   times that pressure).
2. **The rim**, if any, at the same pressure: the contact angle is where the free meridian
   crosses ``rho = 1 - r`` (the inner equator moves inward for every ``C2``, so there is
   contact from P = 0+); the guess is the free meridian (soft compliant rims) or the rigid
   solution (rigid rims and stiff compliant ones, ``k > 100``).
3. **Down to** ``P_first`` at fixed pressure, in steps of a factor up to 4 with the tangent
   predictor ``X + dP dX/dP``; the segments are refined on the way as the growth rates
   rise like ``1 / sqrt(P)``.

None of these states is reported: the path starts at ``P_first`` and is traced upwards from
there, so that every reported state comes from the same continuation (and a resumed path is
the same as an uninterrupted one).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy.optimize import brentq

from .meridian import Model
from .multiple import (
    LinearSolver,
    MultipleShooting,
    growth_rates,
    lane_exponents,
    layout_from_growth,
    layout_from_rates,
)
from .problems import Breakdown
from .search import ms_newton

log = logging.getLogger(__name__)

__all__ = ["StartError", "first_state", "p_top"]

_DOWN_RATIO = 4.0  # largest pressure ratio of one step down
_FINE = np.linspace(0.0, math.pi, 1201)  # sampling of a meridian for rates and crossings
_STIFF_RIM = 100.0  # compliant rims stiffer than this start from the rigid solution


class StartError(RuntimeError):
    """No first state (the message says where and why)."""


def p_top(model: Model) -> float:
    """Pressure of the taut start: membrane strains of about 1 %.

    Notes
    -----
    Linear membrane theory of the torus: hoop resultant ``T2 = P r / 2`` and an in-plane
    modulus ``6 (1 + C2)``, so strains ``~ P r / (12 (1 + C2))``.
    """
    return 0.12 * (1.0 + model.C2) / model.r


def _dilated(r: float, eps: float, theta):
    theta = np.asarray(theta, dtype=float)
    f = 1.0 + eps
    return f * np.array([1.0 + r * np.cos(theta), r * np.sin(theta), -r * np.sin(theta), r * np.cos(theta)])


def _solve(problem, layout, X, fixed, e_max, stats):
    res = ms_newton(problem, layout, X, fixed, e_max=e_max)
    stats["newton_iterations"] += res.iterations
    return res


def _free_top(model: Model, P: float, e_max: float, stats):
    """The free solution at ``P`` from the dilated torus."""
    r = model.r
    free = MultipleShooting(Model(model.r, model.C2, 0.0, model.rtol, model.atol), None)
    # uniform biaxial stretch 1 + eps: T = 12 (1 + C2) eps balances P at the outer equator
    eps = P / (12.0 * (1.0 + model.C2) * (1.0 / r + 1.0 / (1.0 + r)))
    y = _dilated(r, eps, _FINE)
    layout = layout_from_rates(free, _FINE, growth_rates(free.model, _FINE, y, P, 0.0), 0.0)
    Z = np.array([(1.0 + eps) * (1.0 + r), (1.0 + eps) * r, P])
    X = free.from_single(Z, lambda t: _dilated(r, eps, t), layout)
    res = _solve(free, layout, X, 2, e_max, stats)
    if not res.success:
        raise StartError(f"no taut free state at P = {P:.6g} from the dilated torus ({res.message})")
    return free, layout, res.X


def _meridian(problem, layout, X):
    res = problem.integrate(layout, X, dense=True)
    return lambda t: problem.evaluate(layout, X, res, t)


def _crossing(at, rim: float) -> float:
    """Angle where the meridian ``at`` reaches ``rho = rim`` coming from the crown."""
    rho = at(_FINE)[0]
    inside = np.flatnonzero((rho < rim) & (_FINE > 0.5 * math.pi))
    if inside.size == 0:
        raise StartError(
            "the free meridian does not reach the rim (the inner equator moves outward): "
            "no contact at the start"
        )
    i = inside[0]
    return brentq(lambda t: at(t)[0, 0] - rim, _FINE[i - 1], _FINE[i], xtol=1e-14)


def _rim_guess(model, kind, free, lay_f, X_f):
    """Guess ``(layout, X)`` of the rim problem from a free solution at the same pressure."""
    problem = MultipleShooting(model, kind)
    at = _meridian(free, lay_f, X_f)
    theta_c = _crossing(at, model.rim_radius)
    C = math.pi - theta_c
    Z = np.array([X_f[0], X_f[1], X_f[2], C])
    k = np.where(_FINE > theta_c, model.k, 0.0) if kind == "compliant" else 0.0
    y = at(_FINE)
    if kind == "compliant":
        y[0] = np.where(_FINE > theta_c, np.minimum(y[0], model.rim_radius), y[0])
    layout = layout_from_rates(problem, _FINE, growth_rates(model, _FINE, y, X_f[2], k), C)
    return problem, layout, problem.from_single(Z, at, layout)


def _compliant_from_rigid(model, rigid, lay_r, X_r):
    """Guess of a stiff compliant rim from the rigid solution (its k -> infinity limit)."""
    from .state import build_state

    problem = MultipleShooting(model, "compliant")
    state = build_state(rigid, lay_r, X_r, 1025)
    f = state.arrays
    C = float(X_r[3])
    theta_c = math.pi - C

    def at(t):
        t = np.atleast_1d(t)
        y = np.array([np.interp(t, f["theta"], f[q]) for q in ("rho", "eta", "drho", "deta")])
        # the penalty's outer solution: the rim gives way by the rigid contact pressure / k
        y[0] -= np.interp(t, f["theta"], f["sigma_n"]) / model.k
        return y

    y = at(_FINE)
    k = np.where(_FINE > theta_c, model.k, 0.0)
    layout = layout_from_rates(problem, _FINE, growth_rates(model, _FINE, y, X_r[2], k), C)
    return problem, layout, problem.from_single(X_r[:4], at, layout)


def first_state(model: Model, kind: str | None, P_first: float, e_max: float, stats: dict):
    """Solve for the state at ``P_first`` (free, compliant or rigid rim).

    Returns
    -------
    problem : MultipleShooting
    layout : Layout
    X : ndarray
        The converged vector at ``P = P_first``.

    Raises
    ------
    StartError
    """
    failure = None
    for factor in (1.0, 0.5, 2.0, 0.25, 4.0):  # the dilated torus is a better guess for some P
        P = max(factor * p_top(model), P_first)
        try:
            free, layout, X = _free_top(model, P, e_max, stats)
            break
        except (StartError, Breakdown) as exc:
            failure = exc
    else:
        raise StartError(f"{failure} (and at 0.25-4 times that pressure)")
    problem = free
    if kind is not None:
        stats["residual_evaluations"] += free.integrations
        try:
            if kind == "compliant" and model.k > _STIFF_RIM:
                rig_model = Model(model.r, model.C2, 0.0, model.rtol, model.atol)
                rig, lay_r, X_r = _rim_guess(rig_model, "rigid", free, layout, X)
                res = _solve(rig, lay_r, X_r, 2, e_max, stats)
                stats["residual_evaluations"] += rig.integrations
                if not res.success:
                    raise StartError(f"no rigid-rim state at P = {P:.6g} ({res.message})")
                problem, layout, X = _compliant_from_rigid(model, rig, lay_r, res.X)
            else:
                problem, layout, X = _rim_guess(model, kind, free, layout, X)
        except Breakdown as exc:
            raise StartError(f"no contact guess at P = {P:.6g}: {exc}") from None
        res = _solve(problem, layout, X, 2, e_max, stats)
        if not res.success:
            raise StartError(f"no {kind}-rim state at P = {P:.6g} ({res.message})")
        X = res.X
    return problem, *_descend(problem, layout, X, P_first, e_max, stats)


def _descend(problem, layout, X, P_first, e_max, stats):
    """Follow the path down at fixed pressure from ``X`` to ``P = P_first``.

    Each step measures the segments' growth at the current state, refines the layout for the
    next pressure (rates ~ ``1 / sqrt(P)``), carries the current solution over to it (an exact
    re-integration from the old nodes) and predicts with the tangent there.
    """
    P = float(X[2])
    top = _DOWN_RATIO if problem.model.k <= _STIFF_RIM else 2.0
    ratio = top
    while P > P_first * (1.0 + 1e-12):
        C = float(X[3]) if problem.nz == 4 else 0.0
        try:
            exps = lane_exponents(problem.jacobian(layout, X)[2])
        except Breakdown as exc:
            raise StartError(f"descent to P_first at P = {P:.6g}: {exc}") from None
        while True:
            P_next = max(P / ratio, P_first)
            new = layout_from_growth(problem, layout, C, exps, math.sqrt(P / P_next))
            res = None
            try:
                Xn = problem.resample(layout, X, new)
                if problem.kind is None:
                    tangent = LinearSolver(problem.jacobian(new, Xn)[1], 2).tangent()
                    guess = Xn + (P_next - P) * tangent
                else:  # the contact angle goes like sqrt(P): scale, do not extrapolate
                    guess = problem.scaled(new, Xn, P_next / P)
                guess[2] = P_next  # exactly (P_first is landed on)
                res = _solve(problem, new, guess, 2, e_max, stats)
            except Breakdown:
                pass
            stats["steps"] += 1
            if res is not None and res.success:
                break
            stats["step_cuts"] += 1
            ratio = 1.0 + 0.5 * (ratio - 1.0)
            if ratio < 1.05:
                why = res.message if res is not None else "a trajectory broke down"
                raise StartError(
                    f"descent to P_first = {P_first:g} stalled below P = {P:.6g}, rho0 = "
                    f"{X[0]:.8g} ({why}; on {new.describe()} segments)"
                )
        log.debug("start: P = %.4g on %s segments", P_next, new.describe())
        X, layout, P = res.X, new, P_next
        ratio = min(top, ratio * 1.5)
    return layout, X
