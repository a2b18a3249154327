"""Newton's method with a backtracking line search and a result object.

The system is any object with

* ``evaluate(x) -> (F, J)``: the residual vector and its linearisation, an object whose
  ``J.solve(F)`` returns J^{-1} F (the step is x -> x - J^{-1} F); both are ``None`` at an
  invalid point (e.g. a non-positive stretch);
* ``residual_norm(F, J) -> float`` and ``increment_norm(dx, x) -> float`` (scaled, so that one
  tolerance fits every mesh and every pressure);
* optionally ``update(x, F) -> bool``: a semi-smooth update (the rigid rim's active set) done
  at the start and after every accepted step; it returns True when the equations changed
  (a solve never counts as converged in an iteration that changed them).

Notes
-----
Convergence needs both tests: the scaled residual ||F|| <= tol and the estimated error after
the last increment, theta_k ||dx_k|| <= tol with the observed contraction
theta_k = min(1, ||dx_k|| / ||dx_{k-1}||) (1 for the first step). It is also reached, one
evaluation earlier, where ||F(x_k)|| <= tol and the next correction dx = J(x_k)^{-1} F(x_k)
(from the tangent already factorised at x_k) is itself below tol: the result is then
x_k - dx, whose error is of the order of ||dx||^2 (Newton's quadratic convergence), with
F and J those of x_k (a tangent within tol of the solution's). A step is accepted if the
residual decreases, ||F(x - a J^{-1} F)|| <= (1 - 1e-4 a) ||F(x)||; otherwise a is halved (at most
``max_cuts`` times). An invalid or non-finite trial point counts as an increase.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .linear import SingularMatrix

log = logging.getLogger(__name__)

__all__ = ["NewtonResult", "newton"]


@dataclass
class NewtonResult:
    """Outcome of one Newton solve.

    Attributes
    ----------
    x : ndarray
        The last iterate (the solution when ``converged``).
    converged : bool
    iterations : int
        Newton steps taken (linear solves).
    residuals : list of float
        Scaled residual norm at the start and after every step but an unevaluated last one.
    increments : list of float
        Scaled norm of every accepted increment.
    reason : str
        Why it stopped ("converged", "max_iter", "line search failed", ...).
    cuts : int
        Step halvings of the line search.
    F, J :
        Residual and linearisation at ``x``, or at the iterate before it when the last
        correction was below the tolerance (module notes); reused for the path tangent.
    final_correction : float or None
        The scaled norm of that last correction, taken without evaluating its result (None
        when the result of every step was evaluated).
    """

    x: np.ndarray
    converged: bool
    iterations: int
    residuals: list = field(default_factory=list)
    increments: list = field(default_factory=list)
    reason: str = ""
    cuts: int = 0
    F: np.ndarray | None = None
    J: object | None = None
    final_correction: float | None = None


def newton(system, x0, *, tol=1e-10, max_iter=30, max_cuts=8, divergence=1e8) -> NewtonResult:
    """Solve ``system`` from ``x0``; see the module notes for the tests and the line search."""
    x = np.array(x0, dtype=float, copy=True)
    F, J = system.evaluate(x)
    if F is None:
        return NewtonResult(x, False, 0, [], [], "invalid starting point")
    update = getattr(system, "update", None)
    if update is not None and update(x, F):
        F, J = system.evaluate(x)
    r = system.residual_norm(F, J)
    res = NewtonResult(x, False, 0, [r], [], "", 0, F, J)
    r0 = r
    prev_inc = None
    changed = True  # the starting point is never accepted without a step
    for it in range(1, max_iter + 1):
        try:
            dx = J.solve(F)
        except SingularMatrix as exc:
            res.reason = f"singular tangent ({exc})"
            return res
        if not np.all(np.isfinite(dx)):
            res.reason = "non-finite increment"
            return res
        inc = system.increment_norm(dx, x)
        if not changed and r <= tol and inc <= tol:
            # the correction from the exact tangent at x is below the tolerance: x - dx is
            # within about its square of the solution, and no evaluation is spent on a point
            # that would only confirm it (F and J stay those of x)
            res.x = x - dx
            res.iterations = it
            res.increments.append(inc)
            res.final_correction = inc
            res.converged = True
            res.reason = "converged"
            return res
        alpha = 1.0
        for _cut in range(max_cuts + 1):
            xt = x - alpha * dx
            Ft, Jt = system.evaluate(xt)
            rt = system.residual_norm(Ft, Jt) if Ft is not None else math.inf
            if math.isfinite(rt) and (rt <= (1.0 - 1e-4 * alpha) * r or rt <= tol):
                break
            alpha *= 0.5
            res.cuts += 1
        else:
            res.iterations = it
            res.reason = f"line search failed (residual {r:.3g})"
            return res
        x, F, J, r = xt, Ft, Jt, rt
        changed = update(x, F) if update is not None else False
        if changed:
            F, J = system.evaluate(x)
            r = system.residual_norm(F, J)
        step = alpha * inc
        theta = 1.0 if prev_inc is None or prev_inc == 0 else min(1.0, step / prev_inc)
        prev_inc = step
        res.x, res.F, res.J, res.iterations = x, F, J, it
        res.residuals.append(r)
        res.increments.append(step)
        if not changed and r <= tol and theta * step <= tol:
            res.converged = True
            res.reason = "converged"
            return res
        if r > divergence * max(r0, 1.0):
            res.reason = f"diverged (residual {r:.3g})"
            return res
    res.reason = f"no convergence in {max_iter} iterations (residual {r:.3g})"
    return res
