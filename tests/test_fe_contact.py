"""Rim contact in the FE path: compliant (penalty) and rigid (active set) rims.

References are the shooting solutions of the bundled paper scenes (r = 0.5; compliant k = 20
and rigid; C2 = 0.3, 0.5) at P = 1, 2, 3, 4 (rtol 1e-12: accurate to ~1e-10, far below the FE
errors fitted here).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.contact import RigidActiveSet

SCENES = ["paper-compliant-k20-C0.3", "paper-compliant-k20-C0.5", "paper-rigid-C0.3",
          "paper-rigid-C0.5"]
TO_P4 = ["path.P_max=4.0", "path.stop_at_wrinkling=false"]
QUANTITIES = ("l1_0", "l2_0", "l1_pi", "l2_pi", "T1_0", "T2_0", "T1_pi", "T2_pi")


def _at_P(states, values=(1.0, 2.0, 3.0, 4.0)):
    rows = [s.row() for s in states if s.requested]
    return [min(rows, key=lambda r, v=v: abs(r["P"] - v)) for v in values]


@pytest.fixture(scope="module")
def shooting():
    import shooting_ref

    out = {}
    for name in SCENES:
        ref = shooting_ref.trace_path(load_scene(name, TO_P4))
        assert ref.completed
        out[name] = _at_P(ref.states)
    return out


def _rates(name, ref_rows, order, meshes, extra=()):
    errs = {q: [] for q in (*QUANTITIES, "contact_angle")}
    for n in meshes:
        fe = trace_path(load_scene(name, [*TO_P4, f"fe.order={order}", f"fe.elements={n}",
                                          *extra]))
        assert fe.completed, fe.reason
        rows = _at_P(fe.states)
        for q in errs:
            errs[q].append(max(abs(f[q] - r[q]) for f, r in zip(rows, ref_rows, strict=True)))
    h = math.pi / np.asarray(meshes)
    rates = {q: np.polyfit(np.log(h), np.log(e), 1)[0] for q, e in errs.items() if min(e) > 0}
    return rates, errs


# Compliant rim: the junction element's Gauss rule is split at the junction, so P2 keeps its
# order 2p = 4 at the equators (measured 3.96-3.97; P1 2.00). The contact angle is a root of
# the FE polynomial inside an element: about O(h^(p+1)) (measured 1.5-2.4 for P1, 2.9 for P2).
@pytest.mark.parametrize("name", SCENES[:2])
@pytest.mark.parametrize("order, meshes, expected, angle_rate",
                         [(1, (32, 64, 128, 256), 2.0, 1.4), (2, (16, 32, 64, 128), 4.0, 2.5)])
@pytest.mark.slow
def test_compliant_rim_converges_to_shooting(shooting, name, order, meshes, expected,
                                             angle_rate):
    rates, errs = _rates(name, shooting[name], order, meshes)
    for q in QUANTITIES:
        assert rates[q] == pytest.approx(expected, abs=0.2), (q, errs[q])
    assert rates["contact_angle"] >= angle_rate, errs["contact_angle"]
    if order == 2:
        # default mesh (128 P2): stretches and stresses within 1e-6 of shooting
        assert max(errs[q][-1] for q in QUANTITIES) < 1e-6


# Rigid rim on the node-based active set (fe.contact = "active-set"; the default moving
# junction vertex is tested in test_fe_junction.py): rho >= 1 - r at the nodes. The solution's
# rho'' jumps at the junction, which
# lies inside an element: like an obstacle problem, the error is limited by that regularity
# (measured orders: P1 1.7-2.1, P2 1.6-1.7 with the junction's position relative to the nodes
# making the sequence uneven). The contact angle comes from the force balance of the contact
# nodes (post.contact_geometry): measured orders 1.4 (P1) and 2.0 (P2).
@pytest.mark.parametrize("name", SCENES[2:])
@pytest.mark.parametrize("order, meshes, band, angle_rate",
                         [(1, (32, 64, 128, 256), (1.5, 2.4), 1.2),
                          (2, (32, 64, 128, 256), (1.2, 2.4), 1.5)])
@pytest.mark.slow
def test_rigid_rim_converges_to_shooting(shooting, name, order, meshes, band, angle_rate):
    # on uniform meshes (fe.grading = 0), where the orders above were measured
    rates, errs = _rates(name, shooting[name], order, meshes,
                         ["fe.contact=active-set", "fe.grading=0"])
    assert max(errs["l2_pi"]) == 0.0  # rho(pi) = 1 - r exactly: the inner equator is on the rim
    for q in QUANTITIES:
        if q != "l2_pi":
            assert band[0] <= rates[q] <= band[1], (q, rates[q], errs[q])
    assert rates["contact_angle"] >= angle_rate, errs["contact_angle"]
    # the contact angle is within a tenth of an element of shooting on the finest mesh
    assert errs["contact_angle"][-1] < 0.1 * math.pi / meshes[-1]
    # stretches and stresses within 5e-5 absolute on 256 elements (measured 2.5e-5 for P1,
    # 8e-6 for P2: the junction, not the order, limits the accuracy)
    assert max(errs[q][-1] for q in QUANTITIES) < 5e-5


@pytest.mark.slow
def test_penalty_converges_to_the_rigid_rim_like_one_over_k():
    """k = 1e2 .. 1e8 on one mesh: |compliant - rigid| ~ 1/k, Newton converging at every k.

    The nodal rim rule samples the penalty at the nodes, where the rigid rim's constraint
    acts, so the two discrete problems share the limit k -> inf (the split Gauss rule tends to
    a constraint at quadrature points instead, ~1e-6 away on this mesh). The rigid rim is
    therefore the node-based one here; the moving-junction rigid rim differs from it by the
    latter's discretisation error (~1e-4 on 128 elements), far above O(1/k) at k = 1e8.
    """
    common = ["fe.elements=128", "path.P_max=3.0", "path.rho0_max=4.0",
              "path.stop_at_wrinkling=false", "output.at_P=[2.0, 3.0]"]
    rigid = _at_P(trace_path(load_scene("paper-rigid-C0.3",  # on the compliant rim's mesh
                                        [*common, "fe.contact=active-set", "fe.grading=0"])
                             ).states, (2.0, 3.0))
    ks = 10.0 ** np.arange(2, 9)
    d_rho0, d_l1 = [], []
    for k in ks:
        # on the rigid rim's own mesh: no junction refinement (fe/layer.py)
        res = trace_path(load_scene("paper-compliant-k20-C0.3",
                                    [*common, f"rim.k={k}", "fe.rim_quadrature=nodal",
                                     "fe.junction_refinement=0"]))
        assert res.completed, (k, res.reason)
        # no loss to ill-conditioning: a handful of Newton steps per continuation step
        assert res.stats["newton_iterations"] <= 6 * res.stats["steps"], k
        rows = _at_P(res.states, (2.0, 3.0))
        d_rho0.append(max(abs(c["rho0"] - r["rho0"]) for c, r in zip(rows, rigid, strict=True)))
        d_l1.append(max(abs(c["l1_pi"] - r["l1_pi"]) for c, r in zip(rows, rigid, strict=True)))
    for d in (d_rho0, d_l1):
        slope = np.polyfit(np.log(ks), np.log(d), 1)[0]
        # O(1/k): slope -1 (measured -1.00 for lam1(pi), -0.97 for rho(0))
        assert slope == pytest.approx(-1.0, abs=0.1), d
    assert d_l1[-1] < 1e-7  # k = 1e8: the rigid solution to 1e-7


def test_auto_rim_rule_switches_to_nodal_for_very_stiff_rims():
    from fem_torus.fe.path import build_problem

    soft, _ = build_problem(load_scene("paper-compliant-k20-C0.3"))
    stiff, _ = build_problem(load_scene("paper-compliant-k20-C0.3",
                                        ["rim.k=1e6", "fe.junction_refinement=0"]))
    assert soft.rim_rule == "split" and stiff.rim_rule == "nodal"


@pytest.mark.parametrize("name", SCENES[2:])
def test_rigid_contact_never_penetrates_and_forces_push(name):
    res = trace_path(load_scene(name))
    assert res.completed
    bound = 0.5
    for st in res.states[1:]:
        f = st.fields()
        # every node at or outside the rim (exact for the active nodes, >= for the free ones)
        assert f["rho"].min() >= bound - 1e-12
        mu = st.solution.multipliers()
        assert mu.min() >= 0.0  # the rim only pushes
        assert np.all(mu[~st.solution.active] == 0.0)
        assert np.all(f["rho"][st.solution.active] == bound)
        assert f["sigma_n"].min() >= 0.0
    # contact from the first state on, growing with P
    angles = [s.row()["contact_angle"] for s in res.states[1:]]
    assert angles[0] > 0.0 and angles[-1] > 5 * angles[0]


@pytest.mark.slow
def test_paper_findings_on_the_rim_scenes():
    rigid3 = {r["P"]: (r, s) for s in trace_path(load_scene("paper-rigid-C0.3")).states
              if s.kind == "at_P" for r in [s.row()]}
    rigid5 = {r["P"]: r for s in trace_path(load_scene("paper-rigid-C0.5")).states
              if s.kind == "at_P" for r in [s.row()]}
    for P, (row, st) in rigid3.items():
        # rigid rim: lam2 < 1 near the junction with its minimum in the free region
        theta_j = math.pi - row["contact_angle"]
        where = st.solution.extreme_theta("l2_min")
        assert row["l2_min"] < 1.0 and theta_j - 0.6 < where < theta_j, P
        # contact length decreases with C2 at a given P
        assert rigid5[P]["contact_length"] < row["contact_length"]
    # and no impending wrinkling on the rigid path
    assert all(s.row()["T2_min"] > 0 for s in trace_path(load_scene("paper-rigid-C0.3")).states[1:])
    # contact length decreases with the rim stiffness at a given P (k = 20, 100, 2500, rigid)
    lengths = []
    for k in (20.0, 100.0, 2500.0):
        res = trace_path(load_scene("paper-compliant-k20-C0.3", [*TO_P4, f"rim.k={k}"]))
        lengths.append([r["contact_length"] for r in _at_P(res.states)])
    lengths.append([rigid3[P][0]["contact_length"] for P in (1.0, 2.0, 3.0, 4.0)])
    assert np.all(np.diff(np.asarray(lengths), axis=0) < 0)


def test_active_set_guard_breaks_a_cycle():
    """Two sets alternating: after the first repeat only one change per update is allowed."""
    rim = RigidActiveSet(np.arange(4), 0.5, np.ones(4))
    rim.reset_history()
    u_a = np.array([0.4, 0.4, 0.6, 0.6])  # nodes 0, 1 penetrate
    u_b = np.array([0.6, 0.6, 0.4, 0.4])  # nodes 2, 3 penetrate
    R_pull = -np.ones(4)  # reactions that would pull: release every active node
    assert rim.update(u_a, R_pull) and rim.active.tolist() == [True, True, False, False]
    rim.update(u_b, R_pull)
    assert rim.active.tolist() == [False, False, True, True]
    rim.update(u_a, R_pull)  # back to the first set: a cycle
    assert rim.guarded
    before = rim.active.copy()
    rim.update(u_b, R_pull)
    assert np.count_nonzero(rim.active != before) == 1
