"""Newton's method on the FE equations: quadratic convergence, the result object, step cuts."""

from __future__ import annotations

import numpy as np
import pytest

from fem_torus.fe.assembly import MeridianSpace, Problem
from fem_torus.fe.mesh import mesh_from_points, uniform_points
from fem_torus.fe.newton import NewtonResult, newton
from fem_torus.fe.rims import make_rim
from fem_torus.fe.system import PathSystem


def _system(order, n=32, k=None, rigid=False):
    sp = MeridianSpace(mesh_from_points(uniform_points(n)), order)
    pb = Problem(sp, 0.5, 0.3, k)
    return PathSystem(pb, rim=make_rim(pb, "rigid" if rigid else None, contact="active-set"))


def _converged(system, P):
    system.constrain_P(P)
    res = newton(system, np.append(system.problem.undeformed(), P), tol=1e-12, max_iter=40)
    assert res.converged, res.reason
    return res.x


@pytest.mark.parametrize("order, k", [(1, None), (2, None), (3, None), (2, 20.0)])
def test_newton_converges_quadratically_near_a_solution(order, k):
    system = _system(order, k=k)
    x_star = _converged(system, 3.0)
    theta = system.problem.space.theta
    # a smooth perturbation of rho and eta (1e-3) and of P is not needed: P is constrained
    bump = 1e-3 * np.cos(3.0 * np.linspace(0.0, np.pi, system.n))
    x0 = x_star.copy()
    x0[:-1] += bump
    res = newton(system, x0, tol=1e-13, max_iter=20)
    assert isinstance(res, NewtonResult) and res.converged and res.reason == "converged"
    r = np.asarray(res.residuals)
    # (a last correction below tol is taken without evaluating its result: no residual)
    assert len(r) == res.iterations + (1 if res.final_correction is None else 0)
    assert theta.size > 0
    # quadratic convergence r_{k+1} ~ C r_k^2: the slope of log r_{k+1} against log r_k is 2
    # (fitted over the steps above the roundoff floor 1e-14; +-0.3 allows for C varying)
    pairs = np.array([(a, b) for a, b in zip(r[:-1], r[1:], strict=True)
                      if a < 1e-2 and b > 1e-14])
    assert len(pairs) >= 2, r
    slope = np.polyfit(np.log(pairs[:, 0]), np.log(pairs[:, 1]), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.3), r
    # the solution is the same one (unique near x*)
    assert np.max(np.abs(res.x - x_star)) < 1e-10


@pytest.mark.parametrize("k", [None, 20.0])
def test_a_correction_below_the_tolerance_ends_the_solve_without_an_evaluation(k):
    """Where the correction from the tangent at x_k is below tol, x_k - dx is returned unevaluated:
    its error is of the order of that correction squared (Newton's quadratic convergence), so
    it lies far inside the tolerance (1e-6 here: the result within 1e-10 of the solution, the
    square 1e-12 with a margin of 100 for the constant), and one evaluation is saved."""
    system = _system(2, k=k)
    x_star = _converged(system, 3.0)
    x0 = x_star.copy()
    x0[:-1] += 1e-4 * np.cos(3.0 * np.linspace(0.0, np.pi, system.n))
    calls = []
    evaluate = system.evaluate
    system.evaluate = lambda x: (calls.append(1), evaluate(x))[1]
    res = newton(system, x0, tol=1e-6, max_iter=20)
    assert res.converged and res.final_correction is not None
    assert res.final_correction <= 1e-6
    assert np.max(np.abs(res.x - x_star)) < 1e-10
    # one evaluation per step but the last: the start and the steps whose results were checked
    assert len(calls) == res.iterations
    assert len(res.residuals) == res.iterations


def test_newton_result_reports_failure_with_a_reason():
    system = _system(2)
    system.constrain_P(3.0)
    # far from any solution (a collapsed meridian) and only 2 iterations allowed
    x0 = np.append(0.2 * system.problem.undeformed(), 3.0)
    res = newton(system, x0, tol=1e-12, max_iter=2)
    assert not res.converged
    assert res.reason and res.reason != "converged"
    assert res.iterations <= 2


def test_line_search_cuts_steps_from_a_poor_guess():
    """From the undeformed state at a high pressure the full Newton step is too long."""
    system = _system(1, n=64, k=None)
    system.constrain_P(4.0)
    res = newton(system, np.append(system.problem.undeformed(), 4.0), tol=1e-10, max_iter=40)
    assert res.converged
    # the residual never increases along the accepted steps (Armijo condition)
    r = np.asarray(res.residuals)
    assert np.all(np.diff(r) <= 0)


def test_convergence_needs_the_increment_test_too():
    """Converged means residual AND estimated error below tol: the last step is tiny."""
    system = _system(2)
    x_star = _converged(system, 2.0)
    x0 = x_star.copy()
    x0[:-1] *= 1.0 + 1e-6
    res = newton(system, x0, tol=1e-10, max_iter=20)
    assert res.converged
    inc = np.asarray(res.increments)
    theta = 1.0 if inc.size < 2 else min(1.0, inc[-1] / inc[-2])
    assert theta * inc[-1] <= 1e-10 and res.residuals[-1] <= 1e-10
