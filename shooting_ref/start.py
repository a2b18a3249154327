"""The first state of the path, at a small pressure ``P_first``, reached by homotopy.

Near P = 0 the membrane is almost stress-free, and a membrane has no transverse stiffness
without tension: the shooting map from the outer equator amplifies perturbations by about
``exp(6.7 / sqrt(P))``, and at ``P_first`` (1e-2 by default, down to 1e-6 when asked) no guess
made from the undeformed torus is good enough for Newton's method, not even with multiple
shooting. A stiff rim adds its own stiff modes, and a guess for its contact region made from
a free meridian is poor. The first state is therefore reached by a path of solved states, each
a Newton solve of the multiple-shooting equations from the one before, with step control:

1. **A taut free state at a moderate pressure** ``P_top = 0.12 m / r`` (``m = 1 + C2`` for
   Mooney-Rivlin, the law's small-strain modulus; strains
   of about 1 %), from the uniformly dilated torus. Where that guess does not converge (a very
   thick torus, ``r`` near 1, where the hole is small), the free state is solved at
   ``r = 1/2`` and followed in ``r`` to the scene's value, ``P`` following ``P_top(r)``.
2. **The rim** at the same pressure. A compliant rim is followed in ``log k`` from a soft
   rim, ``k_soft = min(k, 1)`` (where the free meridian, cut at its crossing of ``rho = 1 - r``,
   is a good guess), up to the scene's ``k``. The rigid rim is the end of the same homotopy:
   after every compliant state the rigid problem is tried from it (contact angle and free
   region as they are), and ``k`` is raised until the rigid solve converges.
3. **Down to** ``P_first`` at fixed pressure, in steps of a factor up to 4 with the tangent
   predictor ``X + dP dX/dP`` (free) or the small-P scaling of the deformation (rims); the
   segments are refined on the way as the growth rates rise like ``1 / sqrt(P)``.

Every homotopy step has the same step control: a step that does not converge (or jumps off
the branch) is halved, one that does is followed by a longer one. The segment layout is
re-chosen from the measured growth of the segments as it changes (a stiff rim needs many
short segments in its contact region). None of these states is reported: the path starts at
``P_first`` and is traced upwards from there, so that every reported state comes from the same
continuation.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy.optimize import brentq

from .lanes import GAP_FORM_K
from .material import modulus
from .meridian import Model
from .multiple import (
    Layout,
    LinearSolver,
    MultipleShooting,
    better_layout,
    growth_rates,
    lane_exponents,
    layout_from_growth,
    layout_from_rates,
)
from .problems import Breakdown
from .search import ms_newton

log = logging.getLogger(__name__)
#: where the start reports how far its homotopy has come (a progress line listens: fem-torus)
progress_log = logging.getLogger("shooting_ref.progress")

__all__ = ["StartError", "first_state", "p_top"]

_DOWN_RATIO = 4.0  # largest pressure ratio of one step down
_FINE = np.linspace(0.0, math.pi, 1201)  # sampling of a meridian for rates and crossings
_R_EASY = 0.5  # sectional radius at which the dilated torus is a good guess
_K_SOFT = 1.0  # the compliant homotopy starts at min(k, this)
_K_RIGID_MAX = 1e12  # the rigid end of the k homotopy gives up beyond this stiffness
_JUMP = 0.2  # a homotopy step whose Z moves more than this (relative) left the branch
_MIN_STEP = 1e-4  # smallest homotopy step (fraction of the whole interval, or of a decade)
#: largest step of the stiffness homotopy, in decades of k: the contact region's boundary layer
#: (width ~ k^(-1/2)) narrows by a factor 10^(step/2), and the secant predictor misses it beyond
_K_STEP_MAX = 0.5


class StartError(RuntimeError):
    """No first state (the message says where and why)."""


def p_top(model: Model) -> float:
    """Pressure of the taut start: membrane strains of about 1 %.

    Notes
    -----
    Linear membrane theory of the torus: hoop resultant ``T2 = P r / 2`` and an in-plane
    modulus ``6 m`` (``m`` the law's :func:`~shooting_ref.material.modulus`, ``1 + C2`` for
    Mooney-Rivlin), so strains ``~ P r / (12 m)``.
    """
    return 0.12 * modulus(model.law) / model.r


def _with(model: Model, **changes) -> Model:
    values = {"r": model.r, "C2": model.C2, "k": model.k, "rtol": model.rtol, "atol": model.atol,
              "law": model.law, "radius": model.radius}
    values.update(changes)
    return Model(**values)


def _dilated(r: float, eps: float, theta):
    theta = np.asarray(theta, dtype=float)
    f = 1.0 + eps
    return f * np.array([1.0 + r * np.cos(theta), r * np.sin(theta), -r * np.sin(theta), r * np.cos(theta)])


class _Budget:
    """Counters of the start, added into the path's statistics."""

    def __init__(self, stats: dict):
        self.stats = stats

    def solve(self, problem, layout, X, e_max):
        res = ms_newton(problem, layout, X, 2, e_max=e_max)
        self.stats["newton_iterations"] += res.iterations
        self.stats["residual_evaluations"] += problem.integrations
        problem.integrations = 0
        return res


def _free_top(model: Model, e_max: float, budget: _Budget):
    """The free solution at ``P_top`` from the dilated torus: ``(problem, layout, X)`` or raise."""
    r = model.r
    free = MultipleShooting(_with(model, k=0.0), None)
    P = p_top(model)
    # uniform biaxial stretch 1 + eps: T = 12 m eps balances P at the outer equator
    eps = P / (12.0 * modulus(model.law) * (1.0 / r + 1.0 / (1.0 + r)))
    y = _dilated(r, eps, _FINE)
    layout = layout_from_rates(free, _FINE, growth_rates(free.model, _FINE, y, P, 0.0), 0.0)
    Z = np.array([(1.0 + eps) * (1.0 + r), (1.0 + eps) * r, P])
    X = free.from_single(Z, lambda t: _dilated(r, eps, t), layout)
    res = budget.solve(free, layout, X, e_max)
    if not res.success:
        raise StartError(f"no taut free state at P = {P:.6g} from the dilated torus ({res.message})")
    return free, layout, res.X


def _relayout(problem, layout, X, Phi):
    """``(layout, X)`` re-chosen from the segments' growth if the layout is off
    (:func:`~shooting_ref.multiple.better_layout`)."""
    C = float(X[3]) if problem.nz == 4 else 0.0
    new = better_layout(problem, layout, C, lane_exponents(Phi))
    if new is None:
        return layout, X
    try:
        return new, problem.resample(layout, X, new)
    except Breakdown:
        return layout, X


def _reached(what: str, s: float, s1: float) -> str:
    """How far a homotopy has come, for a progress line (``log10(k)`` shown as k)."""
    if what == "log10(k)":
        return f"homotopy k = {10.0**s:.3g} of {10.0**s1:.3g}"
    return f"homotopy {what} = {s:.4g} of {s1:.4g}"


def _follow(what, make, s0, s1, X0, layout, e_max, budget, *, step, on_state=None, ahead=None,
            max_step=None):
    """Follow solutions of ``make(s)`` (a MultipleShooting problem) from ``s0`` to ``s1``.

    Parameters
    ----------
    what : str
        Name of the homotopy parameter, for messages.
    make : callable
        ``make(s) -> MultipleShooting`` (same unknowns for every ``s``) and ``prepare(s, X)``:
        ``make(s)`` returns ``(problem, prepare)``, where ``prepare`` fixes the entries of a
        guess that ``s`` decides (the pressure).
    s0, s1 : float
        Start (solved: ``X0`` on ``layout``) and end of the parameter.
    step : float
        First step in ``s``; steps double after a success (up to ``4 step``) and halve after a
        failure, down to ``_MIN_STEP`` of ``step``.
    on_state : callable, optional
        ``on_state(s, problem, layout, X)`` after every accepted state; a true return ends
        the homotopy there.
    ahead : callable, optional
        ``ahead(s, s_new, problem, layout, X, exponents) -> layout``: the layout to try
        ``s_new`` on, from the segments' growth ``exponents`` at the state ``X`` at ``s``
        (the stiffness homotopy refines the contact region before the step, as its rates grow
        like ``sqrt(k)``); the state is carried over to it by re-integration.
    max_step : float, optional
        Largest step in ``s`` (default ``4 step``).

    Returns
    -------
    s, problem, layout, X
        The last accepted state.
    """
    s, X = s0, np.array(X0, dtype=float)
    problem = make(s0)[0]
    prev = None  # (s, X) on the same layout, for the secant predictor
    exps = None  # the segments' growth at (s, X), for ``ahead``
    max_step = 4.0 * abs(step) if max_step is None else max_step
    ds = math.copysign(min(abs(step), abs(s1 - s0)), s1 - s0)
    failure = ""
    while s != s1:
        if abs(ds) < _MIN_STEP * abs(step):
            raise StartError(
                f"the {what} homotopy stalled at {what} = {s:.6g} on the way to {s1:.6g} ({failure})"
            )
        s_new = s1 if abs(s1 - s) <= abs(ds) * (1.0 + 1e-9) else s + ds
        cand, prepare = make(s_new)
        lay_try, X_at, prev_at = layout, X, prev
        if ahead is not None and exps is not None:
            lay_try = ahead(s, s_new, problem, layout, X, exps)
            if lay_try != layout:
                try:
                    X_at = problem.resample(layout, X, lay_try)
                    if prev is not None:  # (re-integrated on its own problem)
                        prev_at = (prev[0], make(prev[0])[0].resample(layout, prev[1], lay_try))
                except Breakdown:
                    lay_try, X_at, prev_at = layout, X, prev
        if prev_at is not None:
            guess = X_at + (X_at - prev_at[1]) * (s_new - s) / (s - prev_at[0])
        else:
            guess = X_at.copy()
        prepare(guess)
        budget.stats["steps"] += 1
        try:
            res = budget.solve(cand, lay_try, guess, e_max)
        except Breakdown as exc:
            res, failure = None, str(exc)
        if res is not None and res.success:
            nz = cand.nz
            jump = np.max(np.abs(res.X[:nz] - guess[:nz]) / np.maximum(np.abs(res.X[:nz]), 1.0))
            if jump <= _JUMP and (nz == 3 or res.X[3] > 0.0):
                prev = (s, X_at)
                s, X, problem, layout = s_new, res.X, cand, lay_try
                exps = lane_exponents(res.jacobian[2])
                new_layout, X = _relayout(problem, layout, X, res.jacobian[2])
                if new_layout != layout:
                    layout, prev, exps = new_layout, None, None
                log.debug("start: %s = %.6g on %s segments", what, s, layout.describe())
                progress_log.info("%s", _reached(what, s, s1))
                if on_state is not None and on_state(s, problem, layout, X):
                    return s, problem, layout, X
                ds = math.copysign(min(2.0 * abs(ds), max_step), ds)
                continue
            failure = f"the solve jumped by {jump:.2g}"
        elif res is not None:
            failure = res.message
        budget.stats["step_cuts"] += 1
        ds *= 0.5
    return s, problem, layout, X


def _free_state(model: Model, e_max: float, budget: _Budget):
    """The taut free state at ``P_top``, by homotopy in ``r`` where the direct guess fails."""
    try:
        return _free_top(model, e_max, budget)
    except (StartError, Breakdown) as exc:
        if model.r == _R_EASY:
            raise StartError(str(exc)) from None
        log.info("start: %s; following the free state in r from r = %g", exc, _R_EASY)
    try:
        free, layout, X = _free_top(_with(model, r=_R_EASY), e_max, budget)
    except Breakdown as exc:
        raise StartError(f"no taut free state at r = {_R_EASY}: {exc}") from None

    def make(r):
        problem = MultipleShooting(_with(model, r=r, k=0.0), None)

        def prepare(X):
            X[2] = p_top(problem.model)

        return problem, prepare

    _, free, layout, X = _follow("r", make, _R_EASY, model.r, X, layout, e_max, budget, step=0.05)
    return free, layout, X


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


def _soft_rim(model: Model, k: float, free, lay_f, X_f):
    """Compliant problem with stiffness ``k`` and its guess from the free solution."""
    problem = MultipleShooting(_with(model, k=k), "compliant")
    at = _meridian(free, lay_f, X_f)
    theta_c = _crossing(at, model.rim_radius)
    C = math.pi - theta_c
    Z = np.array([X_f[0], X_f[1], X_f[2], C])
    y = at(_FINE)
    y[0] = np.where(_FINE > theta_c, np.minimum(y[0], model.rim_radius), y[0])
    kk = np.where(_FINE > theta_c, k, 0.0)
    layout = layout_from_rates(problem, _FINE, growth_rates(problem.model, _FINE, y, X_f[2], kk), C)
    return problem, layout, problem.from_single(Z, at, layout)


def _rim_state(model: Model, kind: str, e_max: float, budget: _Budget, free, lay_f, X_f):
    """The rim's state at ``P_top``: compliant by homotopy in ``log k``, rigid at its end."""
    k_end = model.k if kind == "compliant" else _K_RIGID_MAX
    k0 = min(k_end, _K_SOFT)
    try:
        problem, layout, X = _soft_rim(model, k0, free, lay_f, X_f)
        res = budget.solve(problem, layout, X, e_max)
    except Breakdown as exc:
        raise StartError(f"no soft-rim state (k = {k0:g}) at P = {X_f[2]:.6g}: {exc}") from None
    if not res.success:
        raise StartError(f"no soft-rim state (k = {k0:g}) at P = {X_f[2]:.6g} ({res.message})")
    X = res.X
    rigid = {}

    def make(logk):
        k = k_end if logk == math.log10(k_end) else 10.0**logk  # the scene's k exactly at the end
        problem = MultipleShooting(_with(model, k=k), "compliant")
        return problem, lambda X: None

    def try_rigid(logk, problem, layout, X):
        """The rigid problem from the compliant state (same contact angle and free region)."""
        rig = MultipleShooting(_with(model, k=0.0), "rigid")
        lay_r = Layout(layout.free, None)
        X_r = np.array(X[: rig.size(lay_r)], dtype=float)
        try:
            res = budget.solve(rig, lay_r, X_r, e_max)
        except Breakdown:
            return False
        # the rigid state is unique: one that converged near the compliant meridian (its
        # rho(0) and eta'(0)) with a contact angle in (0, pi) is it; its angle may differ much
        # from the compliant one's (a stiff penalty solved at a loose tolerance places it badly)
        jump = np.max(np.abs(res.X[:2] - X[:2]) / np.abs(X[:2]))
        if res.success and 0.0 < res.X[3] < math.pi and jump <= _JUMP:
            rigid.update(problem=rig, layout=lay_r, X=res.X, k=10.0**logk)
            return True
        return False

    if kind == "rigid" and try_rigid(math.log10(k0), problem, layout, X):
        pass
    else:
        on_state = try_rigid if kind == "rigid" else None

        def ahead(logk, logk_new, problem, layout, X, exps):
            # the contact region's rates grow like sqrt(k): its segments are refined before the step
            grow = 10.0 ** (0.5 * (logk_new - logk))
            return layout_from_growth(problem, layout, float(X[3]), exps, (1.0, grow))

        stiff = k_end >= GAP_FORM_K  # (a soft rim's homotopy is short: its states as they were)
        logk, problem, layout, X = _follow(
            "log10(k)", make, math.log10(k0), math.log10(k_end), X, layout, e_max, budget,
            step=0.5, on_state=on_state, ahead=ahead if stiff else None,
            max_step=_K_STEP_MAX if stiff else None,
        )  # fmt: skip
        if kind == "rigid" and not rigid:
            raise StartError(f"the rigid rim did not converge from the compliant one up to k = {k_end:g}")
    if kind == "rigid":
        log.info("start: rigid rim from the compliant state at k = %.3g", rigid["k"])
        return rigid["problem"], rigid["layout"], rigid["X"]
    return problem, layout, X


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
    budget = _Budget(stats)
    free, layout, X = _free_state(model, e_max, budget)
    problem = free
    if kind is not None:
        try:
            problem, layout, X = _rim_state(model, kind, e_max, budget, free, layout, X)
        except Breakdown as exc:
            raise StartError(f"no {kind}-rim state at P = {X[2]:.6g}: {exc}") from None
    return problem, *_descend(problem, layout, X, P_first, e_max, budget)


def _down_guesses(problem, layout, X, P_next):
    """Predictors at ``P_next`` from the state ``X``, the one of smallest residual first.

    The tangent ``X + (P_next - P) dX/dP`` is right for smooth dependence on P; near P = 0
    the deformation grows like P and a contact angle like ``sqrt(P)``, for which the scaling
    of :meth:`MultipleShooting.scaled` is exact to leading order, and the tangent taken in
    ``u = sqrt(P)`` is right for the angle. Which of them is closest differs between rims and
    pressures, so each is measured on the residual (one integration each); the caller tries
    them in that order.
    """
    P = float(X[2])
    candidates = []
    try:
        tangent = LinearSolver(problem.jacobian(layout, X)[1], 2).tangent()
        candidates.append(X + (P_next - P) * tangent)
        if problem.kind is not None:
            u, u_next = math.sqrt(P), math.sqrt(P_next)
            candidates.append(X + 2.0 * u * (u_next - u) * tangent)
    except Breakdown:
        pass
    if problem.kind is not None:
        candidates.append(problem.scaled(layout, X, P_next / P))
    scored = []
    for guess in candidates:
        guess[2] = P_next  # exactly (P_first is landed on)
        try:
            R = problem.residual(layout, guess)
            scored.append((float(np.linalg.norm(R)), len(scored), guess))
        except Breakdown:
            continue
    return [guess for _, _, guess in sorted(scored, key=lambda item: item[:2])]


def _descend(problem, layout, X, P_first, e_max, budget: _Budget):
    """Follow the path at fixed pressure from ``X`` to ``P = P_first`` (down, or up if
    ``P_first`` lies above the taut start).

    Each step measures the segments' growth at the current state, refines the layout for the
    next pressure (rates ~ ``1 / sqrt(P)``), carries the current solution over to it (an exact
    re-integration from the old nodes) and predicts with the tangent there.
    """
    P = float(X[2])
    ratio = 2.0
    stats = budget.stats
    up = P_first > P
    while abs(P - P_first) > 1e-12 * P_first:
        C = float(X[3]) if problem.nz == 4 else 0.0
        try:
            exps = lane_exponents(problem.jacobian(layout, X)[2])
        except Breakdown as exc:
            raise StartError(f"walk to P_first at P = {P:.6g}: {exc}") from None
        while True:
            P_next = min(P * ratio, P_first) if up else max(P / ratio, P_first)
            new = layout_from_growth(problem, layout, C, exps, math.sqrt(P / P_next))
            res = None
            try:
                Xn = problem.resample(layout, X, new)
                for guess in _down_guesses(problem, new, Xn, P_next):
                    try:
                        res = budget.solve(problem, new, guess, e_max)
                    except Breakdown:
                        continue
                    if res.success:
                        break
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
                    f"walk to P_first = {P_first:g} stalled at P = {P:.6g}, rho0 = "
                    f"{X[0]:.8g} ({why}; on {new.describe()} segments)"
                )
        log.debug("start: P = %.4g on %s segments", P_next, new.describe())
        X, layout, P = res.X, new, P_next
        ratio = min(_DOWN_RATIO, ratio * 1.5)
    return layout, X
