"""Searches for the shooting unknowns: Newton (Broyden-updated) and Nelder-Mead.

Both solve ``R(Z) = 0`` for the entries of ``Z`` other than ``Z[fixed]`` (the continuation
parameter), starting from a guess, and stop when the residual norm ``|R|`` is below
``e_max``. Newton uses the finite-difference Jacobian of the problem, refreshed only when
Broyden's rank-one updates stop giving fast convergence; Nelder-Mead (the paper's search)
minimises ``|R|`` without derivatives.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .multiple import LinearSolver
from .problems import Breakdown

log = logging.getLogger(__name__)

# integration steps allowed for a Newton trial point: a point near the solution needs 5-50 (the
# segments are short); one that needs more has excited the stiff modes of a segment (a stiff
# rim, a nearly slack membrane) and is treated as a failed trial, not integrated at great cost
_TRIAL_STEPS = 300

__all__ = ["SearchResult", "MSResult", "newton", "nelder_mead", "search", "ms_newton"]


@dataclass
class SearchResult:
    """Outcome of a search.

    Attributes
    ----------
    Z : ndarray
        Best vector found (the fixed entry unchanged).
    R : ndarray
        Residual at ``Z``.
    norm : float
        ``|R|`` (2-norm).
    success : bool
        ``norm <= e_max``.
    J : ndarray or None
        Latest Jacobian estimate at ``Z`` (Newton only).
    iterations : int
    evaluations : int
        Trajectories integrated (a Jacobian of an ``n + 1`` vector costs ``n + 2``).
    message : str
    """

    Z: np.ndarray
    R: np.ndarray
    norm: float
    success: bool
    J: np.ndarray | None
    iterations: int
    evaluations: int
    message: str = ""


def _free(Z, fixed):
    return [i for i in range(len(Z)) if i != fixed]


def newton(
    problem, Z0, fixed: int, *, e_max: float, J=None, max_iter: int = 25, target: float = 1e-2
) -> SearchResult:
    """Newton's method on the free entries of ``Z`` with Broyden updates of the Jacobian.

    Parameters
    ----------
    problem : FreeProblem or RigidProblem
    Z0 : array_like
        Start (the predictor); ``Z0[fixed]`` stays as it is.
    fixed : int
        Index of the continuation parameter in ``Z``.
    e_max : float
        Largest accepted residual norm.
    J : ndarray, optional
        A Jacobian estimate ``dR/dZ`` (e.g. from the previous state); computed if None.
    target : float
        Iterate on to ``target * e_max`` while that still pays (so the accepted states sit
        well inside the tolerance); accept ``<= e_max`` once progress stalls.

    Notes
    -----
    A step ``dx = -J_f^{-1} R`` (``J_f``: the free columns) that does not reduce ``|R|``
    triggers a fresh Jacobian, and with a fresh Jacobian, halving of the step (up to four
    times). After an accepted step, Broyden's update
    ``J += (R_new - R - J dZ) dZ^T / (dZ^T dZ)`` keeps ``J`` consistent with the secant.
    """
    start = problem.evaluations
    Z = np.array(Z0, dtype=float)
    idx = _free(Z, fixed)
    fresh = J is None
    try:
        if fresh:
            R, J = problem.jacobian(Z, idx)
        else:
            J = np.array(J, dtype=float)
            R = problem.residual(Z)
    except Breakdown as exc:
        return SearchResult(
            Z,
            np.full(problem.n, np.inf),
            np.inf,
            False,
            None,
            0,
            problem.evaluations - start,
            f"start: {exc}",
        )
    norm = float(np.linalg.norm(R))
    it = 0
    stalled = 0
    while it < max_iter:
        if norm <= target * e_max or (norm <= e_max and stalled):
            break
        it += 1
        try:
            dx = -np.linalg.solve(J[:, idx], R)
        except np.linalg.LinAlgError:
            dx = -np.linalg.lstsq(J[:, idx], R, rcond=None)[0]
        accepted = False
        for half in range(5):
            dZ = np.zeros_like(Z)
            dZ[idx] = dx * 0.5**half
            try:
                R1 = problem.residual(Z + dZ)
                norm1 = float(np.linalg.norm(R1))
            except Breakdown:
                norm1 = np.inf
            if norm1 < norm:
                accepted = True
                break
            if not fresh:  # a stale Jacobian: refresh it before shortening the step
                break
        if not accepted:
            if norm <= e_max:
                stalled += 1
                break
            if fresh:
                return SearchResult(
                    Z,
                    R,
                    norm,
                    False,
                    J,
                    it,
                    problem.evaluations - start,
                    "no decrease of the residual along the Newton step",
                )
            R, J = problem.jacobian(Z, idx)
            norm, fresh = float(np.linalg.norm(R)), True
            continue
        J = J + np.outer(R1 - R - J @ dZ, dZ) / (dZ @ dZ)
        ratio = norm1 / norm
        stalled = stalled + 1 if ratio > 0.5 else 0
        Z, R, norm = Z + dZ, R1, norm1
        fresh = False
        if ratio > 0.2 and norm > e_max:  # slow: a fresh Jacobian for the next step
            R, J = problem.jacobian(Z, idx)
            norm, fresh = float(np.linalg.norm(R)), True
    if fresh and norm <= e_max:
        # that residual came from the Jacobian's integration of several copies (another step
        # sequence): confirm it with a single trajectory, as a state is built from one
        try:
            R = problem.residual(Z)
            norm = float(np.linalg.norm(R))
        except Breakdown:
            norm = np.inf
    success = norm <= e_max
    msg = "" if success else f"residual {norm:.3g} > e_max after {it} iterations"
    return SearchResult(Z, R, norm, success, J, it, problem.evaluations - start, msg)


class _Reached(Exception):
    pass


def nelder_mead(
    problem, Z0, fixed: int, *, e_max: float, scale=None, max_fev: int = 4000, restarts: int = 6
) -> SearchResult:
    """The paper's search: Nelder-Mead on ``S = |R|`` until ``S < e_max``.

    Parameters
    ----------
    scale : array_like, optional
        Initial simplex edge for each free entry (default ``1e-4 max(|Z_i|, 1)``).
    max_fev : int
        Residual evaluations allowed in all.
    restarts : int
        When the simplex collapses before ``S < e_max``, the search restarts from the best
        point with a simplex ten times smaller than the last distance moved.

    Notes
    -----
    ``S`` is the paper's optimisation function (eqs. 24-25 with the corrected rigid
    residual). A trajectory that breaks down scores ``S = 1e3``.
    """
    start = problem.evaluations
    Z = np.array(Z0, dtype=float)
    idx = _free(Z, fixed)
    best = {"S": np.inf, "x": Z[idx].copy(), "R": np.full(problem.n, np.inf)}

    def S(x):
        Zx = Z.copy()
        Zx[idx] = x
        try:
            R = problem.residual(Zx)
        except Breakdown:
            return 1e3
        val = float(np.linalg.norm(R))
        if val < best["S"]:
            best.update(S=val, x=np.array(x), R=R)
        if val < e_max:
            raise _Reached
        if problem.evaluations - start >= max_fev:
            raise StopIteration
        return val

    step = np.asarray(scale, dtype=float) if scale is not None else 1e-4 * np.maximum(np.abs(Z[idx]), 1.0)
    x0 = Z[idx].copy()
    it = 0
    message = ""
    for _ in range(restarts + 1):
        simplex = np.vstack([x0] + [x0 + step[i] * np.eye(len(idx))[i] for i in range(len(idx))])
        try:
            res = minimize(
                S,
                x0,
                method="Nelder-Mead",
                options={"initial_simplex": simplex, "xatol": 1e-15, "fatol": 0.0, "maxfev": max_fev},
            )
            it += res.nit
        except _Reached:
            break
        except StopIteration:
            message = f"Nelder-Mead: {max_fev} evaluations, best residual {best['S']:.3g}"
            break
        moved = np.abs(best["x"] - x0)
        x0 = best["x"].copy()
        step = np.maximum(0.1 * moved, 1e-12 * np.maximum(np.abs(x0), 1.0))
    Z[idx] = best["x"]
    success = best["S"] < e_max
    if not success and not message:
        message = f"Nelder-Mead stalled at residual {best['S']:.3g}"
    return SearchResult(Z, best["R"], best["S"], success, None, it, problem.evaluations - start, message)


def search(method: str, problem, Z0, fixed: int, *, e_max: float, J=None, scale=None):
    """Dispatch to :func:`newton` or :func:`nelder_mead` by name."""
    if method == "newton":
        return newton(problem, Z0, fixed, e_max=e_max, J=J)
    if method == "nelder-mead":
        return nelder_mead(problem, Z0, fixed, e_max=e_max, scale=scale)
    raise ValueError(f"unknown search method {method!r}")


@dataclass
class MSResult:
    """Outcome of :func:`ms_newton`.

    Attributes
    ----------
    X : ndarray
        Best vector found (the fixed entry unchanged).
    norm : float
        Residual norm at ``X``.
    success : bool
    iterations : int
        Newton corrections taken.
    jacobians : int
        Jacobians computed.
    message : str
    jacobian : tuple or None
        ``(X_j, J, Phi)``: the latest Jacobian computed and the point ``X_j`` it was
        computed at (see :meth:`MultipleShooting.jacobian`).
    """

    X: np.ndarray
    norm: float
    success: bool
    iterations: int
    jacobians: int
    message: str = ""
    jacobian: tuple | None = None


def ms_newton(
    problem, layout, X0, fixed: int, *, e_max: float, max_iter: int = 20, target: float = 1e-2
) -> MSResult:
    """Damped Newton's method on the multiple-shooting equations.

    Parameters
    ----------
    problem : MultipleShooting
    layout : Layout
    X0 : array_like
        Start (the predictor); ``X0[fixed]`` stays as it is.
    fixed : int
        Index of the continuation parameter.
    e_max : float
        Largest accepted residual norm.
    target : float
        Iterate on to ``target * e_max`` while the residual still falls by half per step;
        accept ``<= e_max`` once it stalls (the floor of the integration's rounding).

    Notes
    -----
    The Jacobian is exact (complex-step copies of every segment) and sparse: block
    bidiagonal in the node states plus the ``P`` (and ``C``) columns; it is factorised once
    and reused (chord steps) while the residual falls at least tenfold per step, and
    computed afresh otherwise. A step that does not reduce the residual is halved (up to
    twelve times; a step into a slack membrane, or one whose integration needs more than
    ``max(_TRIAL_STEPS, 3 x`` the steps at the start point``)`` steps, counts as no reduction).
    """
    X = np.array(X0, dtype=float)
    jacobians = 0
    try:
        R, J, Phi = problem.jacobian(layout, X)
    except Breakdown as exc:
        return MSResult(X, np.inf, False, 0, 0, f"start: {exc}")
    latest = (X.copy(), J, Phi)
    # trial points may take a few times the steps of the start (stiff rims need hundreds)
    trial_steps = max(_TRIAL_STEPS, 3 * problem.last_steps)
    jacobians += 1
    solver = LinearSolver.of(J, fixed)
    norm = float(np.linalg.norm(R))
    fresh = True
    it = 0
    while it < max_iter and norm > target * e_max:
        it += 1
        dx = solver.step(R)
        lam, norm1, R1 = 1.0, np.inf, None
        for _ in range(13):
            try:
                R1 = problem.residual(layout, X + lam * dx, max_steps=trial_steps)
                norm1 = float(np.linalg.norm(R1))
            except Breakdown:
                norm1 = np.inf
            if norm1 < norm:
                break
            if not fresh:
                break
            lam *= 0.5
        if norm1 >= norm:
            if norm <= e_max:
                break  # at the rounding floor
            if fresh:
                return MSResult(
                    X,
                    norm,
                    False,
                    it,
                    jacobians,
                    f"no decrease of the residual {norm:.3g} along the Newton step",
                )
            R, J, Phi = problem.jacobian(layout, X)
            latest = (X.copy(), J, Phi)
            jacobians += 1
            solver, fresh = LinearSolver.of(J, fixed), True
            norm = float(np.linalg.norm(R))
            continue
        ratio = norm1 / norm
        log.debug("ms_newton %d: |R| %.3g -> %.3g (step %.3g, fresh %s)", it, norm, norm1, lam, fresh)
        X, R, norm = X + lam * dx, R1, norm1
        if norm <= e_max and ratio > 0.5:
            break  # stalled inside the tolerance
        if ratio > 0.1 and norm > target * e_max:
            R, J, Phi = problem.jacobian(layout, X)
            latest = (X.copy(), J, Phi)
            jacobians += 1
            solver, fresh = LinearSolver.of(J, fixed), True
            norm = float(np.linalg.norm(R))
        else:
            fresh = False
    success = norm <= e_max
    msg = "" if success else f"residual {norm:.3g} > e_max after {it} iterations"
    return MSResult(X, norm, success, it, jacobians, msg, latest)
