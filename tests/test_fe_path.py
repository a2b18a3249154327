"""The FE inflation path: start from P = 0, landing, limit points, wrinkling, stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.assembly import MeridianSpace, Problem
from fem_torus.fe.mesh import mesh_from_points, uniform_points
from fem_torus.fe.newton import newton
from fem_torus.fe.system import PathSystem

# shooting_ref values (rtol 1e-12) for the free torus C2 = 0.3, r = 0.5, quoted to 10 digits
SHOOT_RHO0_AT_P1 = 1.5181516882
SHOOT_RHO0_AT_P1_FULL = 1.5181516882438644  # all digits, for the fine-mesh checks
SHOOT_P_AT_RHO0_4 = 4.9794205  # end of the paper's free path (rho(0) = 4)


@pytest.fixture(scope="module")
def paper_path():
    return trace_path(load_scene("paper-free-C0.3"))


def test_paper_free_path_reaches_rho0_4_without_tuning(paper_path):
    res = paper_path
    assert res.completed and res.reason == ""
    last = res.states[-1].row()
    assert last["rho0"] == pytest.approx(4.0, abs=1e-12)  # landed exactly on path.rho0_max
    # lam1 at the inner equator ~ 8 (paper); P there agrees with shooting to 1e-6
    assert 7.5 < last["l1_pi"] < 8.1
    assert last["P"] == pytest.approx(SHOOT_P_AT_RHO0_4, rel=1e-6)
    assert [s.step for s in res.states] == list(range(len(res.states)))
    assert all(s.finite() for s in res.states)


def test_step_0_is_the_undeformed_torus(paper_path):
    row = paper_path.states[0].row()
    assert row["P"] == 0.0 and row["rho0"] == 1.5 and row["rho_pi"] == 0.5
    assert row["l1_0"] == row["l2_pi"] == 1.0 and row["T1_min"] == row["T2_min"] == 0.0
    assert row["volume"] == pytest.approx(2 * math.pi**2 * 0.25, rel=1e-15)
    # then the path rises from P_first (0.01) upward, pressures increasing up to the plateau
    P = [s.P for s in paper_path.states[1:12]]
    assert P[0] == pytest.approx(0.01, abs=1e-14)
    assert np.all(np.diff(P) > 0)


def test_requested_states_are_landed_exactly(paper_path):
    req = [s.row() for s in paper_path.states if s.requested]
    assert [r["P"] for r in req[:3]] == pytest.approx([1.0, 2.0, 4.0], abs=1e-13)
    assert [r["rho0"] for r in req[3:]] == pytest.approx([2.5, 3.5], abs=1e-13)
    assert req[0]["rho0"] == pytest.approx(SHOOT_RHO0_AT_P1, abs=1e-8)
    # requested states appear once each and in path order
    assert len(req) == 5
    steps = [r["step"] for r in req]
    assert steps == sorted(steps)


# measured errors of rho(0) at P = 1 against shooting: 4.2e-3, 2.5e-7, 4.8e-4, 2.3e-12,
# 1.3e-7, 5e-15; the bounds are 2-5x these (the O(h^2p) nodal error, not the start, decides)
@pytest.mark.parametrize("order, n, tol", [(1, 8, 1e-2), (1, 1024, 1e-6), (2, 8, 1e-3),
                                           (2, 1024, 1e-11), (3, 8, 5e-7), (3, 512, 1e-12)])
def test_stress_free_start_works_on_coarse_and_fine_meshes(order, n, tol):
    scene = load_scene("paper-free-C0.3", [f"fe.order={order}", f"fe.elements={n}",
                                           "path.rho0_max=1.56", "output.at_rho0=[]",
                                           "output.at_P=[1.0]"])
    res = trace_path(scene)
    assert res.completed, res.reason
    assert res.states[1].P == pytest.approx(0.01, abs=1e-14)
    at1 = next(s for s in res.states if s.kind == "at_P").row()
    assert at1["rho0"] == pytest.approx(SHOOT_RHO0_AT_P1_FULL, abs=tol)


def test_neo_hookean_passes_its_pressure_maximum_and_comes_back_down():
    import shooting_ref

    scene = load_scene("free-neo-hookean", ["fe.elements=512"])
    res = trace_path(scene)
    ref = shooting_ref.trace_path(scene)
    assert res.completed
    limits = [e for e in res.events if e["kind"] == "limit_point"]
    assert len(limits) == 1 and limits[0]["detail"] == "pressure maximum"
    ref_limits = [e for e in ref.events if e["kind"] == "limit_point"]
    assert len(ref_limits) == 1
    # the maximum agrees with shooting to 1e-6 (measured ~1e-12 on 512 P2 elements)
    assert limits[0]["P"] == pytest.approx(ref_limits[0]["P"], abs=1e-6)
    assert limits[0]["rho0"] == pytest.approx(ref_limits[0]["rho0"], abs=1e-5)
    P = np.array([s.P for s in res.states])
    i = int(np.argmax(P))
    assert P[i] == pytest.approx(limits[0]["P"], abs=1e-12)  # the located maximum is a state
    assert P[-1] < P[i] - 1.0  # and the path came back down (P = 1.68 at rho(0) = 4)


def test_a_path_that_runs_out_of_steps_keeps_what_it_converged():
    scene = load_scene("paper-free-C0.3", ["path.max_steps=12"])
    seen = []
    res = trace_path(scene, on_state=seen.append)
    assert not res.completed
    assert "max_steps" in res.reason and "P = " in res.reason
    assert res.events[-1]["kind"] == "stopped"
    assert seen == res.states and len(res.states) >= 12
    assert all(s.finite() for s in res.states)


def test_a_start_that_cannot_converge_stops_with_a_reason():
    res = trace_path(load_scene("paper-free-C0.3", ["fe.max_iter=1"]))
    assert not res.completed
    assert "P = 0" in res.reason and res.events[-1]["kind"] == "stopped"
    assert len(res.states) == 1  # only the undeformed state


def test_stop_at_wrinkling_ends_the_path_at_the_onset():
    scene = load_scene("paper-free-C0.3", ["path.rho0_max=4.5", "path.stop_at_wrinkling=true",
                                           "output.at_rho0=[]", "output.at_P=[]"])
    res = trace_path(scene)
    assert res.completed
    onset = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    assert len(onset) == 1
    last = res.states[-1]
    assert last.kind == "wrinkling_onset" and last.requested
    # located to solver tolerance: min T2 over the meridian is zero there, at the inner equator
    assert abs(last.row()["T2_min"]) < 1e-9
    assert onset[0]["theta"] == pytest.approx(math.pi, abs=1e-9)
    assert 4.0 < last.row()["rho0"] < 4.5


def test_envelope_identity_holds_for_the_discrete_path():
    """dPi*/dP = -V/(4 pi) at equilibrium (V the whole torus' volume), to FD accuracy."""
    from fem_torus.fe.post import State

    sp = MeridianSpace(mesh_from_points(uniform_points(64)), 2)
    pb = Problem(sp, 0.5, 0.3)
    system = PathSystem(pb)
    energies, x = [], np.append(pb.undeformed(), 2.0)
    dP = 1e-3
    for P in (2.0 - dP, 2.0, 2.0 + dP):
        system.constrain_P(P)
        x[-1] = P
        res = newton(system, x, tol=1e-13, max_iter=30)
        assert res.converged
        x = res.x
        energies.append(pb.energy(x[:-1], P))
        if P == 2.0:
            volume = State(pb, x[:-1], P).row()["volume"]
    dPi = (energies[2] - energies[0]) / (2 * dP)
    # central difference error O(dP^2) ~ 1e-7 relative
    assert dPi == pytest.approx(-volume / (4 * math.pi), rel=1e-6)
