"""The shooting reference's start by homotopy, its compiled integrator, and random scenes.

The start (``shooting_ref.start``) reaches the first state of any scene of the stated domain by
a path of solved states; these tests pin the cases that used to fail at the first state, hold
the compiled integrator to the numpy/scipy one, and run the random-scene check of the domain.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import shooting_ref
from fem_torus.compare import compare_results, write_compare_csv
from fem_torus.scene import load_scene
from fem_torus.studies.random_scenes import draw_scenes, run_scene, tolerance
from shooting_ref import kernel, lanes
from shooting_ref.meridian import Model, accelerations
from shooting_ref.start import first_state
from shooting_ref.state import build_state

needs_kernel = pytest.mark.skipif(not kernel.available(), reason="numba is not installed")


def _stats():
    return {"steps": 0, "newton_iterations": 0, "step_cuts": 0, "residual_evaluations": 0}


#: one law of each kind (shooting_ref.material): Mooney-Rivlin C2 = 0.7, Yeoh, Gent, Ogden
LAWS = {
    "mooney-rivlin": np.array([1.0, 0.7]),
    "yeoh": np.array([2.0, 1.0, -0.02, 0.001]),
    "gent": np.array([3.0, 2.0, 50.0]),
    "ogden": np.array([4.0, 3.15, 1.3, 0.006, 5.0, -0.05, -2.0]),
}


@needs_kernel
@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("complex_step", [False, True])
def test_compiled_right_hand_side_is_the_numpy_one(complex_step, law):
    law = LAWS[law]
    rng = np.random.default_rng(3)
    n = 200
    theta = rng.uniform(0.0, math.pi, n)
    rho = rng.uniform(0.6, 2.0, n)
    drho, deta = rng.uniform(-0.5, 0.5, n), rng.uniform(0.2, 0.8, n)
    P, k = rng.uniform(0.01, 5.0, n), np.where(rng.uniform(size=n) < 0.5, 0.0, 1e3)
    if complex_step:  # the Jacobian's copies: derivatives ride in the imaginary part
        rho = rho + 1j * 1e-20
        theta = theta + 1j * 1e-20
    ref = accelerations(np.cos(theta), np.sin(theta), rho, drho, deta, P, 0.4, law, k)
    got = np.array(
        [kernel.accelerations_one(np.cos(t), np.sin(t), a, b, c, p, 0.4, law, kk)
         for t, a, b, c, p, kk in zip(theta, rho, drho, deta, P, k, strict=True)]  # fmt: skip
    ).T
    for want, have in zip(ref, got, strict=True):
        # the same operations in a different order: rounding only (values are O(1..1e3))
        assert np.max(np.abs(have.real - want.real) / np.maximum(np.abs(want.real), 1.0)) < 1e-12
        if complex_step:  # the complex-step derivative agrees to rounding as well
            scale = np.maximum(np.abs(want.imag), 1e-20)
            assert np.max(np.abs(have.imag - want.imag) / scale) < 1e-9


@needs_kernel
@pytest.mark.parametrize("kind", [None, "compliant", "rigid"])
def test_compiled_and_scipy_integrators_agree(kind, monkeypatch):
    """Residual, Jacobian and dense meridian of a solved state, with either integrator."""
    model = Model(0.5, 0.3, 20.0 if kind == "compliant" else 0.0)
    problem, layout, X = first_state(model, kind, 0.5, 1e-10, _stats())
    out = {}
    for use in (True, False):
        monkeypatch.setattr(lanes, "USE_KERNEL", use)
        R, J, _ = problem.jacobian(layout, X)
        state = build_state(problem, layout, X, 129)
        out[use] = (R, J.toarray(), state.arrays["rho"], state.values["volume"])
    (R1, J1, rho1, V1), (R0, J0, rho0, V0) = out[True], out[False]
    # both integrate to rtol = 1e-12; they may take slightly different steps where DOP853's
    # error estimate is at the rounding level, so results agree to ~1e-13, far below e_max
    assert np.max(np.abs(R1 - R0)) < 1e-12
    assert np.max(np.abs(J1 - J0)) < 1e-9 * np.max(np.abs(J0))
    assert np.max(np.abs(rho1 - rho0)) < 1e-11
    assert abs(V1 - V0) < 1e-11 * V0


# Cases that did not start before the homotopy: the two quoted in the issue, a thick torus whose
# dilated-torus guess does not converge (r = 0.95), and a stiff rim at a small sectional radius.
HARD = {
    "compliant k=158 r=0.385": (0.385, 0.4, "compliant", 157.86),
    "rigid r=0.25 neo-Hookean": (0.25, 0.0, "rigid", 0.0),
    "free r=0.95": (0.95, 0.3, None, 0.0),
    "compliant k=2.4e4 r=0.084": (0.084, 4.38, "compliant", 2.4e4),
}
FAST_HARD = ("compliant k=158 r=0.385", "rigid r=0.25 neo-Hookean")  # the others take 1-2 s


@pytest.mark.parametrize("case", [c if c in FAST_HARD else pytest.param(c, marks=pytest.mark.slow)
                                  for c in HARD])
def test_homotopy_start_reaches_the_first_state(case):
    r, C2, kind, k = HARD[case]
    e_max = 1e-10
    problem, layout, X = first_state(Model(r, C2, k), kind, 0.01, e_max, _stats())
    assert X[2] == 0.01  # landed exactly on P_first
    state = build_state(problem, layout, X, 257)
    # the dense re-integration reproduces a converged state of the scene's own equations
    assert problem.model.r == r and problem.model.C2 == C2 and problem.model.k == k
    assert state.residual <= e_max
    # the first integral is constant along the free region to the integration error
    assert state.values["L_spread"] < 1e-8
    if kind is not None:
        # P = 0.01: the inner equator is on the rim over a small contact angle C ~ sqrt(P)
        assert 0.0 < state.values["contact_angle"] < 0.5


@pytest.mark.slow
def test_homotopy_start_is_the_continued_path():
    """The start's state at P_first equals the path's state traced up to that P from below.

    The stiff rim (k = 1e3) starts by the log-k homotopy; the same state reached by the path
    from a lower P_first must agree to the solver tolerance.
    """
    model = Model(0.5, 0.3, 1e3)
    direct = first_state(model, "compliant", 0.3, 1e-10, _stats())
    low = first_state(model, "compliant", 0.05, 1e-10, _stats())
    a = build_state(*direct, 129)
    # continue from the lower state up to P = 0.3 with the shooting path itself
    scene = load_scene("paper-compliant-k20-C0.3", ["rim.k=1000", "output.at_P=[0.3]", "path.P_max=0.31",
                                                     "shooting.P_first=0.05"])  # fmt: skip
    res = shooting_ref.trace_path(scene)
    b = next(s for s in res.states if s.requested)
    assert low[2][2] == 0.05
    for q in ("rho0", "rho_pi", "l1_pi", "l2_pi", "contact_angle"):
        # two independent routes to one state: both converged to e_max = 1e-10
        assert abs(a.values[q] - b[q]) <= 1e-8 * max(abs(b[q]), 1.0), q


def test_unverified_states_are_marked(tmp_path):
    """An FE state the reference did not reach is listed as unverified, never as compared."""
    from types import SimpleNamespace

    scene = load_scene("paper-free-C0.3", ["output.at_P=[1.0, 2.0]", "output.at_rho0=[]",
                                           "path.P_max=2.0"])
    row = {"requested": 1, "P": 1.0, "rho0": 1.7, "l1_0": 1.1}

    def state(P):
        return SimpleNamespace(row=lambda P=P: {**row, "P": P})

    fe = SimpleNamespace(states=[state(1.0), state(2.0)], reason="")
    sh = SimpleNamespace(states=[state(1.0)], reason="no first state: (the reason)")
    rows = compare_results(fe, sh, scene)
    verified = [r for r in rows if r.verified]
    unverified = [r for r in rows if not r.verified]
    assert {r.state for r in verified} == {"P=1"} and {r.state for r in unverified} == {"P=2"}
    assert all("the reason" in r.note for r in unverified)
    write_compare_csv(rows, tmp_path / "compare.csv")
    text = (tmp_path / "compare.csv").read_text().splitlines()
    assert text[0].split(",")[-3:] == ["verified", "note", "fe_err_est"]
    p2 = [line for line in text if line.startswith("P=2")]
    assert p2 and all(",,,0," in line for line in p2)  # no shooting value, no difference


# The random-scene check of the domain: 40 scenes, fixed seed (README, "Where both solvers
# finish"): every law, a quarter of the rims with a gap, a third past the wrinkling onset on
# the relaxed energy. Each must finish in both solvers (to its rho(0) end or the wrinkling
# onset), reach the same requested states, agree within tolerance(scene), and find the same
# contact events at the same P.
RANDOM = draw_scenes(40, seed=2026)


# The error estimate on the same scenes (every law and rim, a third past the onset), on 64
# elements (twice for the fat tori and the relaxed paths), where the FE errors are large enough
# to be measured against the shooting reference (rtol 1e-12): err_est / true error in
# [0.3, 3] wherever the true error exceeds 1e-10 (issue contract).
@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(RANDOM)))
def test_random_scene_error_estimate_is_within_a_factor_3(index):
    base = RANDOM[index]
    scene = base.replace(**{"fe.elements": max(base.fe.n_elements // 4, 64),
                            "fe.error_estimate": True})
    out = run_scene(scene)
    assert out.fe_completed and out.shooting_completed, (out.fe_reason, out.shooting_reason)
    measured = [(state, est, true) for state, est, true in out.estimates if true > 1e-10]
    for state, est, true in measured:
        assert 0.3 <= est / true <= 3.0, (state, est, true)


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(RANDOM)))
def test_random_scene_both_solvers_finish_and_agree(index):
    scene = RANDOM[index]
    out = run_scene(scene)
    assert out.fe_completed, f"FE: {out.fe_reason}"
    assert out.shooting_completed, f"shooting: {out.shooting_reason}"
    assert not out.missing, f"requested states reached by one solver only: {out.missing}"
    assert out.compared >= 1 or out.onset is not None
    tol = tolerance(scene)
    assert out.worst <= tol, f"{out.worst:.2e} > {tol:.1e} in {out.worst_where}"
    # lift-offs and touch-downs: the same events in both, at the same P (both are the free
    # state with rho(pi) = a, located exactly; the FE's mesh error there is ~1e-9 on 256 P2)
    for kind, P_fe, P_sh in out.contact_events:
        assert P_fe is not None and P_sh is not None and "/" not in kind, out.contact_events
        assert abs(P_fe - P_sh) <= 1e-8 * P_sh, (kind, P_fe, P_sh)


# The same scenes with no [fe] table: fe.accuracy = 1e-6 picks each mesh. Every compared
# quantity of every requested state both solvers reach, within 1e-6 of the shooting reference
# (stress resultants against the state's stress level, as above).
@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(RANDOM)))
def test_random_scene_with_no_fe_table_meets_the_default_accuracy(index):
    from fem_torus.scene import scene_from_dict, scene_to_dict

    raw = scene_to_dict(RANDOM[index])
    raw["fe"].pop("elements", None)
    scene = scene_from_dict(raw)
    assert scene.fe.target_accuracy == 1e-6
    out = run_scene(scene)
    assert out.fe_completed and out.shooting_completed, (out.fe_reason, out.shooting_reason)
    assert out.worst < 1e-6, (out.worst, out.worst_where)
