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
    assert all(s.solution.finite() for s in res.states)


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


@pytest.mark.slow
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
    assert all(s.solution.finite() for s in res.states)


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


# -- checkpoint and resume ------------------------------------------------------------------------


def _saved(checkpoint, path) -> dict:
    """The checkpoint as it comes back from checkpoint.npz (numpy arrays, 0-d for scalars)."""
    np.savez(path, **checkpoint.to_arrays())
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _numbers(row: dict) -> np.ndarray:
    return np.array([float(v) for v in row.values() if isinstance(v, int | float)])


def _sequence(scene, resume=None):
    """(result, [("state", State) | ("event", dict)] in the order they were reported)."""
    items = []
    res = trace_path(scene, on_state=lambda s: items.append(("state", s)),
                     on_event=lambda e: items.append(("event", e)), resume=resume)
    return res, items


def _after(items, i):
    """What a resume from the checkpoint of item i recomputes: everything after it."""
    return items[i + 1:]


def _assert_same(got, expected):
    assert [k for k, _ in got] == [k for k, _ in expected]
    for (kind, a), (_, b) in zip(got, expected, strict=True):
        if kind == "state":
            assert a.step == b.step and a.kind == b.kind
            # the same steps from the same stored floats: identical up to roundoff
            np.testing.assert_allclose(_numbers(a.row()), _numbers(b.row()), rtol=1e-12,
                                       atol=1e-14)
        else:
            assert a["kind"] == b["kind"] and a["detail"] == b["detail"]
            assert a["P"] == pytest.approx(b["P"], rel=1e-12)


def test_a_path_stopped_by_max_steps_resumes_to_the_uninterrupted_path(tmp_path):
    scene = load_scene("paper-free-C0.3", ["fe.elements=64"])
    full, items = _sequence(scene)
    stopped = trace_path(scene.replace(**{"path.max_steps": 15}))
    assert not stopped.completed and "max_steps" in stopped.reason
    n = len(stopped.states)
    last = stopped.states[-1]
    assert last.checkpoint.to_arrays()["leg"] == 2  # stopped at an accepted point of the up-leg
    res, got = _sequence(scene, resume=_saved(last.checkpoint, tmp_path / "ck.npz"))
    assert res.completed and res.reason == ""
    assert [s.step for s in res.states] == list(range(n, len(full.states)))
    i = next(j for j, (k, s) in enumerate(items) if k == "state" and s.step == n - 1)
    _assert_same(got, _after(items, i))
    # resumed stats count the continuation only; a step budget already spent stops at once
    assert 0 < res.stats["steps"] < full.stats["steps"]
    again = trace_path(scene.replace(**{"path.max_steps": 15}), resume=last.checkpoint)
    assert not again.completed and again.states == [] and "max_steps" in again.reason


@pytest.mark.parametrize("name, sets, every", [
    # limit point (the tangent's P component changes sign: a resume keeps its direction)
    pytest.param("free-neo-hookean", ["fe.elements=32"], 1, marks=pytest.mark.slow),
    # onset and at_P located below the taut start (the down-leg, computed again on resume),
    # at_rho0 located inside an up-leg step
    ("paper-free-C0.3", ["torus.r=0.95", "path.rho0_max=4.0", "output.at_P=[0.5]",
                         "output.at_rho0=[3.0]", "fe.P_start=1.5", "fe.elements=32"], 1),
    # the rigid rim's active set is part of the checkpoint
    ("paper-rigid-C0.3", ["fe.elements=32", "path.P_max=3.0", "output.at_P=[1.0, 2.0]"], 2),
])
def test_resume_after_any_checkpoint_gives_the_rest_of_the_same_path(name, sets, every, tmp_path):
    scene = load_scene(name, sets)
    full, items = _sequence(scene)
    assert full.completed
    start = next(i for i, s in enumerate(full.states) if s.checkpoint is not None)
    for i, st in enumerate(full.states):
        # checkpoints: the taut start and every accepted up-leg step; none for step 0, the
        # down-leg and the states located inside a step (a resume computes them again)
        has = st.checkpoint is not None
        assert has == (i >= start and (st.kind in ("step", "end") or i == start)), (i, st.kind)
    located = [s for s in full.states[start:] if s.checkpoint is None]
    assert located, "the scene must have states located inside a step"
    for i, (kind, st) in enumerate(items):
        if kind != "state" or st.checkpoint is None or st.step % every:
            continue
        res, got = _sequence(scene, resume=_saved(st.checkpoint, tmp_path / "ck.npz"))
        assert res.completed
        _assert_same(got, _after(items, i))


def test_no_checkpoint_before_the_taut_start_and_after_the_end_nothing_to_add():
    scene = load_scene("paper-free-C0.3", ["fe.elements=32", "path.rho0_max=3.0",
                                           "output.at_rho0=[2.5]"])
    full = trace_path(scene)
    assert full.states[0].checkpoint is None  # a resume there is a fresh run
    end = trace_path(scene, resume=full.states[-1].checkpoint)
    assert end.completed and end.states == [] and end.events == []
    # a raised end continues from the old one and lands on the new one exactly
    longer = trace_path(scene.replace(**{"path.rho0_max": 3.5}),
                        resume=full.states[-1].checkpoint)
    assert longer.completed and longer.states[0].step == len(full.states)
    assert longer.states[-1].row()["rho0"] == pytest.approx(3.5, abs=1e-12)


def test_resume_from_a_checkpoint_of_another_mesh_or_garbage_is_refused():
    from fem_torus.errors import InputError

    scene = load_scene("paper-free-C0.3", ["fe.elements=32"])
    full = trace_path(scene)
    located = next(s for s in full.states if s.kind == "at_rho0")
    assert located.checkpoint is None  # inside its step: found again from the step's start
    ck = full.states[-1].checkpoint
    other_mesh = load_scene("paper-free-C0.3", ["fe.elements=16"])
    with pytest.raises(InputError, match="unknowns"):
        trace_path(other_mesh, resume=ck)
    with pytest.raises(InputError, match="not an FE checkpoint"):
        trace_path(scene, resume={"leg": np.asarray(2), "step": np.asarray(3)})
    with pytest.raises(InputError, match="not an FE checkpoint"):
        trace_path(scene, resume={**ck.to_arrays(), "ds": np.asarray(np.nan)})


# -- step control, small pressures, coarse meshes --------------------------------------------------


def test_step_cuts_count_the_halvings_of_a_rejected_step():
    from fem_torus.fe.continuation import EndP, LegOptions, trace_leg
    from fem_torus.fe.start import taut_start

    pb = Problem(MeridianSpace(mesh_from_points(uniform_points(32)), 2), 0.5, 0.3)
    system = PathSystem(pb)
    start = taut_start(system, LegOptions(), 1.0)
    opts = LegOptions(max_iter=3, ds_max=100.0)
    items = []
    out = trace_leg(system, start, [EndP(1e3)], opts, direction=1.0,
                    ds=4.0, step_budget=[1], on_item=lambda *item: items.append(item))
    # one step, far too long for 3 iterations at first: it converged after halvings
    (state_item,) = [it for it in items if it[0] == "state"]
    _, st, resume = state_item
    assert out.steps == 1 and st.iterations <= 3 and resume is not None
    # every rejected trial halves the step: 4 / ds_used = 2^cuts exactly, and the next step
    # (in the state's resume data) is ds_used times the step control's factor, bit for bit
    assert system.step_cuts >= 2
    it = st.iterations
    factor = 2.0 if it <= 1 else min(2.0, max(0.5, math.sqrt(opts.iter_target / it)))
    assert float(resume.ds) == (4.0 / 2**system.step_cuts) * factor


def test_pressures_below_P_first_are_landed_on_and_a_coarse_start_is_no_onset():
    # P3 resolves the stresses at P -> 0 (T2 = P r / 2 at first order): shooting_ref (rtol
    # 1e-12) gives T2(pi) = 2.4999859e-7 at P = 1e-6; P3 on 512 elements is within 2.3e-5
    # relative (measured), P2 on 128 elements not even of the right sign (below)
    sets = ["output.at_P=[1e-6, 1e-3]", "path.P_max=0.5", "output.at_rho0=[]",
            "path.rho0_max=3.0"]
    res = trace_path(load_scene("paper-free-C0.3", [*sets, "fe.order=3", "fe.elements=512"]))
    assert res.completed
    first = res.states[1].row()
    assert first["P"] == 1e-6 and res.states[1].requested
    assert first["T2_pi"] == pytest.approx(2.4999859354624966e-07, rel=1e-4)
    assert res.stats["wrinkled_start_P"] == 0.0
    coarse = trace_path(load_scene("paper-free-C0.3", [*sets, "fe.elements=128"]))
    row = coarse.states[1].row()
    assert row["P"] == 1e-6 and row["T2_min"] < 0.0  # the discretisation artefact ...
    assert 1e-6 < coarse.stats["wrinkled_start_P"] < 0.01  # ... is reported, not an onset
    assert not [e for e in coarse.events if e["kind"] == "wrinkling_onset"]


@pytest.mark.parametrize("n, tol", [(4, 0.2), (8, 0.2), (16, 0.01)])
def test_a_wrinkled_first_state_on_a_coarse_mesh_is_not_the_onset(n, tol):
    scene = load_scene("paper-compliant-k20-C0.3", [f"fe.elements={n}"])
    res = trace_path(scene)
    assert res.completed
    assert res.states[1].row()["T2_min"] < 0.0  # the lowest state is wrinkled ...
    assert res.stats["wrinkled_start_P"] > res.states[1].P
    (onset,) = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    # ... but the onset is the real one, at the inner equator: shooting finds P = 5.1904; the
    # coarse meshes miss it by 0.1 (4, 8 elements) and 3e-3 (16 elements), measured
    assert onset["P"] == pytest.approx(5.1904, abs=tol)
    assert onset["theta"] == pytest.approx(math.pi, abs=1e-9)
    assert res.states[-1].kind == "wrinkling_onset"  # stop_at_wrinkling stops there
