"""The a posteriori error estimate of FE states (``fe.error_estimate``, :mod:`fem_torus.fe.estimate`).

The estimate is the Richardson difference to the same state solved on the mesh with every
element split; the tests check it against the true error (a mesh 8 times finer, whose own
error is 8^4 = 4096 times smaller on taut P2 states) and check its parts.
"""

from __future__ import annotations

import numpy as np
import pytest
from skfem import MeshLine

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.assembly import MeridianSpace
from fem_torus.fe.estimate import QUANTITIES, estimate_of, prolong, richardson_factor, split_vertices
from fem_torus.fe.path import build_problem

FLOORS = {**QUANTITIES}


def _true_errors(scene, fine_factor=8, shooting=False):
    """(err_est, true error) at each requested state: the true error the largest relative
    difference to the same requested state on a mesh ``fine_factor`` times finer (or of the
    shooting reference)."""
    # (the scene's mesh fixed: fe.accuracy would pick another)
    scene = scene.replace(**{"fe.elements": scene.fe.n_elements})
    res = trace_path(scene.replace(**{"fe.error_estimate": True}))
    if shooting:
        from shooting_ref import trace_path as shoot

        ref = shoot(scene)
    else:
        ref = trace_path(scene.replace(**{"fe.elements": fine_factor * scene.fe.elements}))
    refs = {round(s.P, 10): s.row() for s in ref.states if s.requested}
    out = []
    for s in res.states:
        row = s.row()
        key = round(s.P, 10)
        if not s.requested or key not in refs or s.kind not in ("at_P", "at_rho0"):
            continue
        r = refs[key]
        true = estimate_of(row, r, 1e9)  # factor 1: the plain largest relative difference
        out.append((row["err_est"], true))
    assert out
    return out


@pytest.mark.parametrize("order", [1, 2, 3])
def test_prolongation_onto_the_split_mesh_is_exact(order):
    """The fields on the split mesh are the coarse fields (the coarse polynomials are
    polynomials of the children): equal at 101 points to rounding, 1e-13."""
    pb, _system = build_problem(load_scene("paper-free-C0.3", [f"fe.order={order}", "fe.elements=9"]))
    sp = pb.space
    u = np.random.default_rng(7).normal(size=sp.n)
    fine = MeridianSpace(MeshLine(split_vertices(sp)), order)
    v = prolong(sp, fine, u)
    theta = np.linspace(0.0, np.pi, 101)
    for a, b in zip(sp.eval_at(u, theta), fine.eval_at(v, theta), strict=True):
        assert np.max(np.abs(a - b)) < 1e-13


def test_richardson_factor():
    """1 / (1 - 2^-p): 16/15 at p = 4 (taut P2), 8/7 at p = 3 (relaxed states)."""
    assert richardson_factor(4) == pytest.approx(16 / 15, rel=1e-15)
    assert richardson_factor(3) == pytest.approx(8 / 7, rel=1e-15)


def test_the_estimate_is_asked_for():
    """No ``err_est`` column unless ``fe.error_estimate``; with it every state has one, 0 at
    the exact undeformed state."""
    scene = load_scene("paper-free-C0.3", ["fe.elements=16", "path.P_max=1", "output.at_P=[1.0]"])
    assert "err_est" not in trace_path(scene).states[2].row()
    rows = [s.row() for s in trace_path(scene.replace(**{"fe.error_estimate": True})).states]
    assert rows[0]["err_est"] == 0.0
    assert all(r["err_est"] is not None and r["err_est"] > 0 for r in rows[1:])


def test_effectivity_on_the_free_path():
    """Free path, P2 on 32 elements: err_est / true error within [0.7, 1.4] at P = 1, 2, 4 (the
    asymptotic range: the two meshes' differences converge at order 4)."""
    scene = load_scene("paper-free-C0.3", ["fe.elements=32", "path.P_max=4", "output.at_P=[1, 2, 4]",
                                           "output.at_rho0=[]"])
    for est, true in _true_errors(scene):
        assert 0.7 <= est / true <= 1.4, (est, true)


@pytest.mark.slow
@pytest.mark.parametrize("name, sets, shooting", [
    ("paper-compliant-k20-C0.3", ["output.at_P=[1, 2, 3, 4]"], False),
    ("paper-rigid-C0.3", ["output.at_P=[1, 2, 3, 4]"], False),
    # the gliding junction's error against the shooting reference (a finer FE mesh resolves the
    # layer on its base mesh, whose own error is not 4096 times smaller)
    ("paper-compliant-k20-C0.3", ["rim.k=1e4", "output.at_P=[1, 2, 4]", "path.P_max=4"], True),
    ("paper-compliant-k20-C0.3", ["path.stop_at_wrinkling=false", "path.P_max=5.45",
                                  "output.at_P=[5.3, 5.45]"], False),
    ("free-neo-hookean", ["fe.order=1", "output.at_rho0=[2.5]"], False),
])
def test_effectivity_on_every_rim_and_past_the_onset(name, sets, shooting):
    """Compliant (penalty on the base mesh, and the gliding junction of k = 1e4), rigid (the
    moving junction found again on the refined mesh), relaxed states past the onset (order
    about 3) and P1: err_est / true error within [0.5, 2]."""
    scene = load_scene(name, sets)
    for est, true in _true_errors(scene, shooting=shooting):
        assert 0.5 <= est / true <= 2.0, (est, true)


def test_a_vanishing_resultant_is_measured_against_the_state_s_resultants():
    """At the wrinkling onset T2(pi) = 0: its error at a fixed P is absolute, so it is
    measured against 1e-2 of the largest resultant, not against 1e-8 (which would make the
    estimate of the onset state O(1))."""
    a = {q: 1.0 for q in QUANTITIES} | {"T1_pi": 59.0, "T2_pi": 0.0}
    b = dict(a, T2_pi=-1.1e-6)
    assert estimate_of(a, b, 4) == pytest.approx(16 / 15 * 1.1e-6 / 0.59, rel=1e-12)


def _every_state_estimates(scene):
    """(state, err_est, its full refined estimate over QUANTITIES without the slope, quick)
    of each in-between state of ``scene`` traced with ``fe.error_estimate``."""
    from fem_torus.fe import estimate as est_mod

    made = []
    quick_states = set()
    original = est_mod.ErrorEstimator.__call__

    def spy(self, state, row=None, quick=False):
        if not made or made[-1] is not self:
            made.append(self)
        before = self.quick
        value = original(self, state, row, quick)
        if self.quick > before:
            quick_states.add(id(state))
        return value

    est_mod.ErrorEstimator.__call__ = spy
    try:
        res = trace_path(scene.replace(**{"fe.error_estimate": True}))
    finally:
        est_mod.ErrorEstimator.__call__ = original
    check = est_mod.ErrorEstimator(scene.fe.order, scene.fe.tol)
    out = []
    for ps in res.states:
        st = ps.solution
        if st.P == 0.0 or st.requested or st.kind != "step":
            continue
        fine = check.refined(st)
        b = dict(fine.row(), dP_dV=None)
        a = st.row()
        out.append((st, a["err_est"], estimate_of(a, b, check._order_of(st, a)),
                    id(st) in quick_states))
    return out


@pytest.mark.parametrize("name, sets", [
    ("paper-free-C0.3", ["fe.elements=32", "path.P_max=4", "output.at_P=[1, 2, 4]"]),
    ("paper-compliant-k20-C0.3", ["fe.elements=48", "path.P_max=4", "output.at_P=[1, 2, 4]"]),
])
def test_states_between_the_requested_ones_take_one_refined_step(name, sets):
    """A state between requested ones starts its refined state from the previous state's
    defect, one Newton and one chord step: most of them do (measured: all but the first after
    a requested state or event), and their estimate is the full refined solve's over the
    compared quantities (without the slope dP/dV, which needs the refined tangent) to 1e-5
    (measured 2e-7 to 8e-7: the chord step leaves about 1e-9 relative of the unknowns)."""
    rows = _every_state_estimates(load_scene(name, sets))
    quick = [r for r in rows if r[3]]
    assert len(quick) >= 0.7 * len(rows), (len(quick), len(rows))
    for st, got, full, _q in quick:
        assert got == pytest.approx(full, rel=1e-5), st.P


def test_the_compared_quantities_alone_equal_the_row_s():
    """``State.quantities`` (lam1 recovered at the two equators alone, from the end elements'
    reactions, the resultants there, two refined extremes, the volume and the contact
    geometry) gives the row's values of every compared quantity: to 1e-14 (the same
    arithmetic; a law evaluated at two points instead of all may round differently), on the
    free path, on the compliant rim in contact and on its gliding junction's moved mesh."""
    from fem_torus.fe.post import State

    for name, sets in (("paper-free-C0.3", []), ("paper-compliant-k20-C0.3", []),
                       ("paper-compliant-k20-C0.3", ["rim.k=1e4"])):
        res = trace_path(load_scene(name, ["fe.elements=32", "path.P_max=2", "output.at_P=[2]",
                                           *sets]))
        st = res.states[-1].solution
        s = State(st.fe_problem, st.fe_u, st.P, active=st.active)
        s.light = True
        row, got = s.row(), s.quantities()
        assert set(got) == {*QUANTITIES, "P"}
        if name != "paper-free-C0.3":
            assert row["contact_length"] > 0.1  # (the rim's quantities are compared)
        for q in QUANTITIES:
            assert got[q] == pytest.approx(row[q], rel=1e-14, abs=1e-300), (name, sets, q)


#: random scenes (tests/test_shooting_start.py's draw): Gent compliant (k = 2.3e7), Yeoh free
#: past the onset, Ogden compliant (k = 3.2e4), neo-Hookean compliant (k = 8.3e7; k = 1.9e5 at
#: r = 0.9; k = 53 at r = 0.72), Gent compliant (k = 836), neo-Hookean free
RANDOM_QUICK = (1, 3, 4, 8, 12, 17, 21, 30)


@pytest.mark.slow
@pytest.mark.parametrize("index", RANDOM_QUICK)
def test_random_scene_states_between_take_the_refined_step_to_the_same_estimate(index):
    """On random scenes of every law and compliant rims up to k = 8e7 (64 elements, as the
    random-scene effectivity test): the one-step estimates of the states between the requested
    ones equal the full refined solve's within 1e-4 (measured 2e-7 to 4e-5; the full solve is
    iterated to 1e-10, the one step's chord correction is below 1e-9), and most states take it."""
    from fem_torus.studies.random_scenes import draw_scenes

    base = draw_scenes(40, seed=2026)[index]
    rows = _every_state_estimates(base.replace(**{"fe.elements": max(base.fe.n_elements // 4, 64)}))
    quick = [r for r in rows if r[3]]
    assert len(quick) >= 0.6 * len(rows), (len(quick), len(rows))
    for st, got, full, _q in quick:
        assert got == pytest.approx(full, rel=1e-4), st.P
