"""Relaxed (tension-field) states of the shooting reference past the wrinkling onset.

The relaxed energy of a hoop-wrinkled point is the uniaxial ``w(lam1) = W(lam1, lam1^(-1/2))``
(``shooting_ref.material.relaxed_derivatives``); past the onset the meridian is split into a
taut region and a wrinkled region ``[theta_w, pi]`` whose boundary is an unknown
(``shooting_ref.relaxed``). Each tolerance carries its reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_torus.scene import load_scene
from shooting_ref import kernel, lanes, trace_path
from shooting_ref.continuation import Tracer
from shooting_ref.lanes import LaneSet, integrate_lanes
from shooting_ref.material import (
    MOONEY_RIVLIN,
    OGDEN,
    YEOH,
    derivatives,
    relaxed_derivatives,
    relaxed_energy,
)
from shooting_ref.meridian import accelerations, first_integral
from shooting_ref.relaxed import RelaxedShooting

E_MAX = 1e-10  # the paper's shooting tolerance (scene default)
H = 1e-20  # complex step: derivatives exact to rounding

LAWS = {
    "mooney-rivlin": np.array([MOONEY_RIVLIN, 0.3]),
    "yeoh": np.array([YEOH, 0.5, 0.02, 0.001]),
    "ogden": np.array([OGDEN, 1.3, 1.5, 0.01, 5.0, -0.02, -2.0]),
}
LAM1 = np.array([1.05, 1.7, 3.0, 9.0, 17.0])  # up to the stretches past the onset

#: the onsets on the two paper scenes (T2 = 0 at the inner equator; tests/test_shooting.py)
ONSET = {"paper-free-C0.3": 4.9963, "paper-compliant-k20-C0.3": 5.1904}
#: requested pressures past the onset; on the compliant rim the relaxed path has a pressure
#: maximum at P = 5.46837 (see test_compliant_relaxed_path_has_a_pressure_maximum)
PAST = {"paper-free-C0.3": (0.2, 0.5, 1.0), "paper-compliant-k20-C0.3": (0.1, 0.2, 0.25)}


@pytest.mark.parametrize("law", list(LAWS))
def test_relaxed_derivatives_are_those_of_the_uniaxial_energy(law):
    law = LAWS[law]
    w1, w2, w11, w12 = relaxed_derivatives(LAM1, law)
    # w(lam1) is analytic: its complex-step derivative is exact to rounding (~1e-15 relative)
    dw = relaxed_energy(LAM1 + 1j * H, law).imag / H
    np.testing.assert_allclose(w1, dw, rtol=1e-12)
    d2w = relaxed_derivatives(LAM1 + 1j * H, law)[0].imag / H
    np.testing.assert_allclose(w11, d2w, rtol=1e-12)
    # and a central difference of w itself (truncation h^2 w''' ~ 1e-8 relative at h = 1e-4)
    h = 1e-4
    fd = (relaxed_energy(LAM1 + h, law) - relaxed_energy(LAM1 - h, law)) / (2 * h)
    np.testing.assert_allclose(w1, fd, rtol=1e-7)
    assert np.all(w2 == 0.0) and np.all(w12 == 0.0)  # T2 = 0: no dependence on lam2
    assert np.all(w1 > 0.0) and np.all(w11 > 0.0)  # uniaxial tension, convex in lam1


@pytest.mark.parametrize("law", list(LAWS))
def test_relaxed_energy_is_C1_at_the_natural_width(law):
    law = LAWS[law]
    b = LAM1**-0.5
    W1, W2, W11, W12 = derivatives(LAM1, b, law)
    w1, _, w11, _ = relaxed_derivatives(LAM1, law)
    # W1 continuous (to rounding), and W2 = 0 on the boundary lam2 = lam1^(-1/2) for every law
    np.testing.assert_allclose(w1, W1, rtol=1e-13)
    assert np.all(np.abs(W2) <= 1e-12 * np.abs(W1))
    # the second derivatives jump: w'' = W11 - W12^2 / W22 < W11 (taut stiffness is larger)
    assert np.all(w11 < W11 * (1 - 1e-6))
    # the first integral is the same on both branches at the natural width (C1)
    r, rho0 = 0.5, 1.0 + 0.5 * math.cos(3.0)
    s = r * LAM1
    rho = rho0 * b
    drho, deta = 0.3 * s, math.sqrt(1 - 0.09) * s
    L_t = first_integral(math.cos(3.0), rho, drho, deta, 5.0, r, law)
    L_w = first_integral(math.cos(3.0), rho, drho, deta, 5.0, r, law, wrinkled=np.ones(LAM1.size, bool))
    np.testing.assert_allclose(L_w, L_t, rtol=1e-13, atol=1e-13)


def test_compiled_relaxed_accelerations_match_numpy():
    if not kernel.available():
        pytest.skip("numba not installed")
    law = LAWS["mooney-rivlin"]
    c, sn, r = math.cos(2.9), math.sin(2.9), 0.5
    for z in (1.0, 1.0 + 1j * H):  # real, and a complex-step copy
        for k in (0.0, 20.0):
            args = (c, sn, 0.2 * z, 0.9, 4.0 * z, 5.3 * z, r, law, k, 1.0)
            a1, b1 = kernel.accelerations_one(*args)
            a2, b2 = accelerations(*args)
            # the same source compiled: equal to rounding, also in the imaginary part
            assert a1 == pytest.approx(a2, rel=1e-13) and b1 == pytest.approx(b2, rel=1e-13)
            taut = accelerations(*args[:-1])
            assert abs(taut[0] - a2) > 1e-3 * abs(a2)  # the relaxed branch is another equation


def test_kernel_and_scipy_integrate_relaxed_lanes_alike(monkeypatch):
    from shooting_ref.meridian import Model

    model = Model(0.5, 0.3, 20.0)
    y0 = np.array([[0.3, 0.2], [0.1, 0.05], [-0.5, -0.2], [3.5, 4.0]])
    mk = lambda: LaneSet(y0, np.array([2.9, 3.0]), np.array([0.1, 0.1415]), np.array([5.3, 5.3]),  # noqa: E731
                         np.array([0.0, 20.0]), 2, np.array([0.0, 1.0]))  # fmt: skip
    ends = []
    for use in ([True] if kernel.available() else []) + [False]:
        monkeypatch.setattr(lanes, "USE_KERNEL", use)
        res = integrate_lanes(model, mk())
        assert res.ok, res.why
        ends.append(res.y_end)
    # DOP853 step for step in both (the first step sizes may differ at rounding): ~1e-13
    if len(ends) == 2:
        np.testing.assert_allclose(ends[0], ends[1], rtol=1e-11, atol=1e-12)


def test_no_relaxed_rigid_rim():
    from shooting_ref.meridian import Model

    with pytest.raises(ValueError, match="rigid"):
        RelaxedShooting(Model(0.5, 0.3), "rigid")


# -- the paper scenes past the onset -----------------------------------------------------------
def _scene(name, wrinkling="relaxed", P_max=None):
    at = [round(ONSET[name] + d, 4) for d in PAST[name]]
    over = ["path.stop_at_wrinkling=false", f"path.P_max={P_max or at[-1]}", "path.rho0_max=20.0",
            f"output.at_P=[{', '.join(map(str, at))}]", "output.at_rho0=[]",
            f"material.wrinkling={wrinkling}"]
    return load_scene(name, over)


@pytest.fixture(scope="module")
def relaxed_paths():
    return {name: trace_path(_scene(name)) for name in ONSET}


def _relaxed_states(result):
    return [s for s in result.states if s["n_wrinkled_regions"] == 1]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ONSET))
def test_relaxed_path_completes_past_the_onset(relaxed_paths, name):
    result = relaxed_paths[name]
    assert result.completed, result.reason
    assert any("continues with relaxed" in n for n in result.notes)
    onset = [e for e in result.events if e["kind"] == "wrinkling_onset"]
    assert len(onset) == 1 and onset[0]["P"] == pytest.approx(ONSET[name], abs=1e-4)
    assert onset[0]["theta"] == pytest.approx(math.pi, abs=1e-9)
    res = np.array([s.solution.residual for s in result.states[1:]])
    assert res.max() <= E_MAX  # every state a converged shooting solution
    # L conserved by the equations on both branches: drift = integration error (~1e-11 seen)
    assert max(s["L_spread"] for s in result.states[1:]) < 1e-9
    at = sorted(result.scene.output.at_P)
    landed = [s for s in result.states if s.requested and s.P in at]
    assert sorted(s.P for s in landed) == at  # landed exactly
    assert all(s["n_wrinkled_regions"] == 1 for s in landed)
    assert result.states[-1].P == at[-1]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ONSET))
def test_relaxed_fields_and_wrinkle_boundary(relaxed_paths, name):
    result = relaxed_paths[name]
    states = _relaxed_states(result)
    assert len(states) >= 5
    tw = np.array([s.solution.values["wrinkled_from"] for s in states])
    assert np.all(np.diff(tw) < 0) and np.all(np.diff([s.P for s in states]) > 0)  # spreads with P
    assert all(s.solution.values["wrinkled_to"] == math.pi for s in states)
    for s in states:
        f = s.solution.arrays
        wr = f["theta"] >= s.solution.values["wrinkled_from"]
        assert np.all(f["T2"][wr] == 0.0) and np.all(f["T2"][~wr] > 0.0)
        assert s["T2_min"] == 0.0
        # the wrinkled points are past the natural width (T2 of the taut law would be < 0)
        assert np.all(f["lam2"][wr] ** 2 * f["lam1"][wr] <= 1.0 + 1e-12)
        if s["contact_angle"] > 0.0:
            assert math.pi - s["contact_angle"] < s.solution.values["wrinkled_from"]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ONSET))
def test_relaxed_meridian_at_the_boundary(relaxed_paths, name):
    result = relaxed_paths[name]
    tracer = Tracer(result.scene, None)  # the model only: no path is traced
    problem = RelaxedShooting(tracer.model, tracer.kind)
    s = [s for s in _relaxed_states(result) if s.requested][-1]
    X, layout = s.solution.X, s.solution.layout
    # lam2^2 lam1 = 1 at theta_w: the boundary equation, solved to the residual (e_max)
    assert abs(problem.boundary_gap(layout, X)) <= E_MAX
    res = problem.integrate(layout, X, dense=True)
    i = layout.n_lanes - len(layout.wrinkled) - 1  # the first wrinkled lane
    left, right = res.at(1.0)[:, i - 1, 0].real, res.at(0.0)[:, i, 0].real
    # the state (rho, eta, rho', eta') is continuous (C1 energy): matched to e_max
    np.testing.assert_allclose(left, right, atol=1e-10)
    tw = X[-1]
    m = tracer.model
    k = m.k if m.k and left[0] < m.rim_radius else 0.0
    args = (math.cos(tw), math.sin(tw), left[0], left[2], left[3], s.P, m.r, m.material, k)
    taut, wrinkled = accelerations(*args), accelerations(*args, 1.0)
    # rho'' jumps there (w'' < W11 and W12 -> 0): by far more than the integration error
    assert abs(taut[0] - wrinkled[0]) > 1e-2 * abs(taut[0])


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ONSET))
def test_none_keeps_the_unrelaxed_path(relaxed_paths, name):
    relaxed = relaxed_paths[name]
    plain = trace_path(_scene(name, "none"))
    n_taut = min(i for i, s in enumerate(relaxed.states) if s["n_wrinkled_regions"])
    # up to the onset both paths are the same computation: bit for bit
    for a, b in zip(plain.states[:n_taut], relaxed.states[:n_taut], strict=True):
        assert a.row() == b.row()
    # past it the unrelaxed path goes on into compression, with no wrinkled region
    past = plain.states[n_taut:]
    assert past and all(s["n_wrinkled_regions"] == 0 for s in past)
    assert min(s["T2_min"] for s in past) < -1e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ONSET))
def test_relaxed_envelope_identity(name):
    P = round(ONSET[name] + PAST[name][1], 4)
    scene = _scene(name).replace(**{"output.at_P": [P - 1e-3, P, P + 1e-3], "path.P_max": P + 1e-3})
    result = trace_path(scene)
    assert result.completed, result.reason
    lo, mid, hi = (next(s for s in result.states if s.requested and s.P == p) for p in scene.output.at_P)
    assert mid["n_wrinkled_regions"] == 1
    # the relaxed states are equilibria of the relaxed potential (energy w(lam1) on [theta_w, pi]):
    # dPi*/dP = -(1/2) int rho^2 eta' = -V/(4 pi); central difference error ~ dP^2 Pi''' ~ 1e-7
    # (seen: 1e-7; with W(lam1, lam2) in place of w(lam1) on the wrinkled region the energy
    # would miss it by 1.4e-3 (free) and 1.0e-2 (compliant))
    dPi_dP = (hi["energy"] - lo["energy"]) / (hi.P - lo.P)
    assert dPi_dP == pytest.approx(-mid["volume"] / (4.0 * math.pi), rel=1e-6)


@pytest.mark.slow
def test_compliant_relaxed_path_has_a_pressure_maximum():
    result = trace_path(_scene("paper-compliant-k20-C0.3", P_max=5.6904))
    limits = [e for e in result.events if e["kind"] == "limit_point"]
    # past the onset the wrinkled contact region has no hoop stiffness, and the rim energy
    # (k/2) g^2 per deformed area falls as rho drops below (1 - r)/3 (rho(pi) = 0.163 at the
    # onset): P has a maximum, located by a root of dP/dtheta_w (reference value, 1e-6)
    assert len(limits) == 1 and "P maximum" in limits[0]["detail"]
    assert limits[0]["P"] == pytest.approx(5.468372, abs=1e-6)
    assert limits[0]["P"] >= max(s.P for s in result.states) - 1e-12
    # beyond it the inner equator is drawn to the axis: the path stops there, P_max unreached
    assert not result.completed and "axis" in result.reason
    rho_pi = [s["rho_pi"] for s in _relaxed_states(result)]
    assert rho_pi[-1] < 0.01 < rho_pi[0]


@pytest.mark.slow
def test_resume_from_a_relaxed_checkpoint(relaxed_paths):
    name = "paper-free-C0.3"
    full = relaxed_paths[name]
    point = [s for s in _relaxed_states(full) if s.checkpoint is not None][2]
    resumed = trace_path(full.scene, resume=point.checkpoint)
    assert resumed.completed, resumed.reason
    assert [s.step for s in resumed.states] == [s.step for s in full.states[point.step + 1 :]]
    for a, b in zip(full.states[point.step + 1 :], resumed.states, strict=True):
        # the continuation is deterministic: the same states to rounding
        assert a["wrinkled_from"] == pytest.approx(b["wrinkled_from"], abs=1e-12)
        assert a.row()["l1_pi"] == pytest.approx(b.row()["l1_pi"], abs=1e-12)
    from fem_torus.errors import InputError

    with pytest.raises(InputError, match="relaxed"):
        trace_path(_scene(name, "none"), resume=point.checkpoint)


@pytest.mark.slow
def test_stiffening_relaxed_path_past_the_wrinkle_extent_maximum():
    # stability case C2=5: the wrinkled region grows past the onset (P = 16.94), stops growing
    # (theta_w has a minimum near P = 31.42) and shrinks again; held at theta_w the path used to
    # stop there (a singular system with theta_w fixed, residual floor 4.7e-8)
    from fem_torus.fe import trace_path as fe_trace_path
    from fem_torus.studies.stability import CASES, fe_shooting_diff

    case = next(c for c in CASES if c.name == "C2=5")
    result = trace_path(load_scene(case.base, list(case.overrides)))
    assert result.completed, result.reason
    assert result.states[-1]["rho0"] == pytest.approx(2.5, abs=1e-12)  # path.rho0_max
    assert max(s.solution.residual for s in result.states[1:]) <= E_MAX
    tw = [s.solution.values["wrinkled_from"] for s in _relaxed_states(result)]
    k = int(np.argmin(tw))
    assert 0 < k < len(tw) - 1 and tw[-1] - tw[k] > 1e-3  # the extremum is passed, not ended on
    assert any("continuing in" in n and "theta_w" in n for n in result.notes)
    shooting = [s.row() for s in result.states if s.requested]
    relaxed = [r for r in shooting if r["n_wrinkled_regions"] == 1]
    assert len(shooting) == 3 and len(relaxed) == 1  # at_P = 1, the onset, at_rho0 = 2 (relaxed)
    # FE on the case's mesh: 1.4e-4 (rho(pi) of the relaxed state, measured); it is the FE mesh
    # error: 2.4e-6 on 512 elements (4x finer, the wrinkle boundary better resolved)
    for over, tol in (((), 3e-4), (("fe.elements=512",), 1e-5)):
        fe = fe_trace_path(load_scene(case.base, list(case.overrides) + list(over)))
        assert fe.completed, fe.reason
        fe_rows = [s.row() for s in fe.states if s.requested]
        assert len(fe_rows) == 3
        assert fe_shooting_diff(fe_rows, shooting) < tol
