"""The shooting reference on a stiff compliant rim (issue 28: speed at the limit).

On the rim's branch the contact force is ``k g`` with the gap ``g = a - rho ~ P / k``: from a
stored ``rho ~ a`` the gap carries the rounding of ``rho`` (``~1e-16``), a noise of ``k 1e-16`` in
``rho''`` that the step-size control took for truncation error (``~k`` times more steps than the
solution needs). The contact lanes now integrate ``rho - a`` and pass the gap exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from shooting_ref import kernel
from shooting_ref.lanes import LaneSet, integrate_lanes
from shooting_ref.meridian import Model, accelerations, accelerations_gap

#: two contact-lane start states of the k = 1e7 compliant state at P = 0.01 (r = 0.5, C2 = 0.3;
#: contact angle 4.9e-3 on 37 + 19 segments, each contact segment growing by e^4.7):
#: (rho, eta, rho', eta'), theta_a, length
_LANES = [
    ((0.4999999982835784, 0.0023268506149094125, -2.882067239009012e-07, -0.5003631607614676),
     3.1369423132543863, 0.0002583511394225743),
    ((0.4999999982576527, 0.0014219647319331941, -4.469156639761385e-09, -0.5003614684288962),
     3.1387507748025443, 0.0002583522321856606),
]
_K, _P = 1e7, 0.01


def _model(k=_K):
    return Model(0.5, 0.3, k, rtol=1e-13, atol=1e-14)


def test_gap_form_is_the_same_equation():
    """``accelerations`` is ``accelerations_gap`` with ``g = a - rho`` (numpy and compiled)."""
    rng = np.random.default_rng(3)
    law = np.array([1.0, 0.3])
    theta = rng.uniform(2.5, math.pi, 20)
    rho = 0.5 - rng.uniform(0.0, 1e-3, 20)
    drho, deta = rng.normal(0.0, 0.01, 20), -0.5 - rng.uniform(0.0, 0.3, 20)
    ref = accelerations(np.cos(theta), np.sin(theta), rho, drho, deta, 2.0, 0.5, law, 1e6, 0.0, 0.5)
    got = accelerations_gap(np.cos(theta), np.sin(theta), rho, 0.5 - rho, drho, deta, 2.0, 0.5, law, 1e6)
    np.testing.assert_array_equal(ref[0], got[0])
    np.testing.assert_array_equal(ref[1], got[1])
    one = [kernel.accelerations_one(math.cos(t), math.sin(t), p, d, e, 2.0, 0.5, law, 1e6, 0.0, 0.5)
           for t, p, d, e in zip(theta, rho, drho, deta, strict=True)]
    np.testing.assert_allclose(np.array(one).T, np.array(ref), rtol=1e-13, atol=0.0)


def _lane(i, copies=False):
    y, a, L = _LANES[i]
    y0 = np.array(y, dtype=float).reshape(4, 1)
    if copies:  # complex-step copies (4 start components, P), as a Jacobian pass
        y0 = np.tile(y0, (1, 5)).astype(complex)
        for c in range(4):
            y0[c, c] += 1e-20j
        P = np.full(5, _P, dtype=complex)
        P[4] += 1e-20j
        return LaneSet(y0, np.full(5, a), np.full(5, L), P, np.full(5, _K), 1)
    return LaneSet(y0, np.array([a]), np.array([L]), np.array([_P]), np.array([_K]), 1)


@pytest.mark.parametrize("i", [0, 1])
def test_contact_segment_steps_are_few(i):
    """A contact segment of e^4.7 growth at k = 1e7 takes ~5-10 steps (it took ~300 with the gap
    computed as a - rho: the step count grew like k at fixed growth per segment)."""
    res = integrate_lanes(_model(), _lane(i))
    assert res.ok
    assert len(res.ts) - 1 <= 20
    res_c = integrate_lanes(_model(), _lane(i, copies=True))
    assert res_c.ok and len(res_c.ts) - 1 <= 20
    # the same equation: the end state matches a much finer integration to ~1e-13
    fine = integrate_lanes(Model(0.5, 0.3, _K, rtol=1e-14, atol=1e-16), _lane(i), max_steps=10**6)
    assert fine.ok
    np.testing.assert_allclose(res.y_end[:, 0], fine.y_end[:, 0], rtol=0, atol=2e-13)
    # the gap itself (rho - a ~ -1.7e-9) to ~1e-6 of its size, far below the old rounding noise
    gap, gap_fine = 0.5 - res.y_end[0, 0], 0.5 - fine.y_end[0, 0]
    assert abs(gap - gap_fine) <= 1e-6 * abs(gap_fine) + 1e-16


@pytest.mark.skipif(not kernel.available(), reason="needs numba")
def test_rho_as_the_state_collapses_the_steps():
    """The cause, counted: integrating rho itself (base 0) on the rim's branch needs >= 10x the
    steps of integrating rho - a, for the same segment."""
    y, a, L = _LANES[0]
    model = _model()
    y0 = np.array(y).reshape(4, 1)
    args = (model, y0, np.array([a]), np.array([L]), np.array([_P]), np.array([_K]), 1)
    old = kernel.integrate(*args, dense=False, max_steps=10**5, base=0.0)
    y1 = y0.copy()
    y1[0] -= model.rim_radius
    new = kernel.integrate(model, y1, *args[2:], dense=False, max_steps=10**5, base=model.rim_radius)
    assert old[0] == 0 and new[0] == 0
    assert len(old[2]) - 1 >= 10 * (len(new[2]) - 1)
    assert abs((new[1][0, 0] + model.rim_radius) - old[1][0, 0]) <= 1e-12


@pytest.mark.slow
def test_stiff_start_cost_is_bounded():
    """The first state at k = 1e8 (the stiffness homotopy from k = 1, then down to P = 0.01) in
    a bounded number of integrations (the segments of the contact region refined before each
    step in k): it took ~3000 integrator passes, and every contact pass thousands of steps."""
    from shooting_ref.start import first_state

    stats = {"steps": 0, "newton_iterations": 0, "step_cuts": 0, "residual_evaluations": 0}
    problem, layout, X = first_state(_model(1e8), "compliant", 0.01, 1e-10, stats)
    assert X[2] == pytest.approx(0.01, rel=1e-12)
    assert stats["residual_evaluations"] <= 800
    problem.integrate(layout, X, copies=True)
    assert problem.last_steps <= 200  # one Jacobian pass over 37 + 57 segments


#: requested states of the k = 1e6 path (paper-compliant-k20-C0.3, rim.k = 1e6, P_max = 4) computed
#: before the gap form: (P, rho(0), contact angle, lambda1(pi), T1(pi))
_OLD_1E6 = [
    (1.0, 1.5184069323183087, 0.0876740471059735, 1.078554617029072, 0.7319564629538979),
    (2.0, 1.5559830159061943, 0.14653864443476858, 1.1795776987080078, 1.482745660470005),
    (3.0, 1.6201588717307709, 0.18814674941105622, 1.326778656061853, 2.3364027403601177),
    (4.0, 1.7511008889193151, 0.2148651871057649, 1.5990487522313028, 3.5216359791073946),
]


@pytest.mark.slow
def test_k1e6_path_matches_the_old_integration():
    """The requested states at k = 1e6 agree with the old integration's to 1e-9 (relative): both
    solve the same equations to e_max = 1e-10 at rtol = 1e-13; measured agreement 3e-10 (lambda1
    and T1 at the inner equator, where the old integration's rounding noise was largest)."""
    from fem_torus.scene import load_scene
    from shooting_ref import trace_path

    scene = load_scene("paper-compliant-k20-C0.3", ["rim.k=1e6", "path.P_max=4.0"])
    result = trace_path(scene)
    assert result.completed
    rows = [s.row() for s in result.states if s.requested]
    assert len(rows) == len(_OLD_1E6)
    for row, old in zip(rows, _OLD_1E6, strict=True):
        got = (row["P"], row["rho0"], row["contact_angle"], row["l1_pi"], row["T1_pi"])
        np.testing.assert_allclose(got, old, rtol=1e-9, atol=0.0)
