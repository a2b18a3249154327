"""Compliant rim: the refinement that follows the contact junction (fe/layer.py).

The automatic choice (``fe.junction_refinement = -1``) is now the gliding junction
(tests/test_fe_glide.py); the following refinement is what an explicit number of parts asks
for, and what P3 and meshes too coarse for the gliding junction get.

* the parts rule (used where the gliding junction cannot be) leaves soft rims and free
  inflation alone, refines stiff ones;
* along a path the anchor stays within 3/4 of a base element of the junction, and each state
  lives on its own anchor's mesh;
* the Newton matrix on a refined mesh against central finite differences;
* k = 1e5 against the shooting reference (slow): within 1e-5 on at most 256 elements, where
  the uniform mesh of 128 misses by 1.6e-2; Newton converging for k = 1e2 ... 1e8.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from newton_checks import central_differences, dense_newton_matrix
from path_checks import assert_resumes_equal

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.layer import FollowingRefinement, default_refinement, junction_theta
from fem_torus.fe.path import build_problem

TO_P4 = ["path.P_max=4.0", "path.stop_at_wrinkling=false"]
COMPARED = ("rho0", "rho_pi", "eta_max", "l1_0", "l2_0", "l1_pi", "l2_pi", "T1_0", "T2_0",
            "T1_pi", "T2_pi", "T1_min", "T2_min", "l2_min", "contact_angle", "contact_length")


def test_auto_rule_refines_only_stiff_rims():
    h = math.pi / 128
    assert default_refinement(None, 1.3, h, 2) == 0
    assert default_refinement(20.0, 1.3, h, 2) == 0  # soft: the paper's rim keeps its mesh
    assert default_refinement(20.0, 1.3, math.pi / 4, 2) == 0  # ... on every mesh
    assert default_refinement(1e3, 1.3, h, 2) == 3  # the layer spans ~1.5 elements: 3 parts
    m = default_refinement(1e5, 1.3, h, 2)
    delta = math.sqrt(1.3 / 1e5)
    assert m == 14 and h / m <= 0.5 * delta < h / (m - 1)
    assert default_refinement(1e8, 1.3, h, 2) == 431  # the layer 2 parts wide, whatever k h^2
    assert default_refinement(1e9, 1.3, h, 2) == 0  # would need > 512 parts: nodal rule
    for k, refined in ((20.0, False), (1e5, True), (1e6, True), (1e9, False)):
        # P3 (hierarchical: no gliding vertex) takes the parts rule
        _, system = build_problem(load_scene("paper-compliant-k20-C0.3", [f"rim.k={k}",
                                                                          "fe.order=3"]))
        assert isinstance(system.rim, FollowingRefinement) == refined, k
    _, system = build_problem(load_scene("paper-compliant-k20-C0.3",
                                         ["rim.k=1e6", "fe.junction_refinement=8"]))
    assert system.rim.m == 8 and system.problem.rim_rule == "split"
    assert system.problem.space.n_elements == 128 + 4 * 7


def test_the_refinement_follows_the_junction_along_the_path():
    scene = load_scene("paper-compliant-k20-C0.3", ["rim.k=1e5", "fe.elements=128",
                                                    "fe.junction_refinement=6", *TO_P4])
    res = trace_path(scene)
    assert res.completed, res.reason
    anchors = set()
    for st in res.states[1:]:
        pb = st.solution.fe_problem
        fr = pb.rim
        J = fr.anchor_of(st.solution.active)
        anchors.add(J)
        assert pb is fr.problem_for(J)
        assert pb.space.n_elements == 128 + 4 * 5
        theta_c = junction_theta(pb, st.solution.fe_u)
        if theta_c is None:  # off the rim (the lowest pressures): nothing to follow
            assert st.row()["contact_angle"] == 0.0
            continue
        h = math.pi / 128
        # the anchor within 3/4 element of the junction (the hysteresis of the update) ...
        assert abs(theta_c - fr.vertices[J]) <= 0.75 * h + 1e-12 or J in (fr.lo, fr.hi)
        # ... so the junction lies in the refined elements [x_{J-1}, x_{J+3}]
        assert fr.vertices[J - 1] < theta_c < fr.vertices[J + 3]
        assert st.row()["contact_angle"] == pytest.approx(math.pi - theta_c, abs=1e-12)
        assert st.solution.multipliers().max() == 0.0  # no rigid-rim multipliers on a compliant rim
    assert len(anchors) >= 3  # the contact grows over several base elements


def test_newton_matrix_on_a_refined_mesh_matches_finite_differences():
    scene = load_scene("paper-compliant-k20-C0.3", ["rim.k=1e5", "fe.elements=16",
                                                    "fe.junction_refinement=4",
                                                    "path.P_max=2.0", "output.at_P=[2.0]"])
    res = trace_path(scene)
    st = next(s for s in res.states if s.requested)
    _, system = build_problem(scene)
    system.rim.active = st.solution.active
    n = system.n
    x = np.append(st.solution.u, st.P)
    rng = np.random.default_rng(5)
    # a small perturbation: the plateau of rho in contact is only sigma_n / k ~ 1e-5 inside
    # the rim, and a larger one puts kinks of the penalty between the difference points
    x = x + 1e-7 * rng.standard_normal(x.size)
    system.constrain_P(st.P)
    F, J = system.evaluate(x)
    A = dense_newton_matrix(J, n)
    fd = central_differences(system, x)
    # the kink of the penalty at the junction is inside a split element: smooth on each side
    assert np.max(np.abs(A - fd)) <= 1e-6 * np.max(np.abs(A))


@pytest.fixture(scope="module")
def shooting_k1e5():
    import shooting_ref

    ref = shooting_ref.trace_path(load_scene("paper-compliant-k20-C0.3", ["rim.k=1e5", *TO_P4]))
    assert ref.completed
    return {round(s.P, 9): s.row() for s in ref.states if s.requested}


def _worst(res, ref):
    worst = 0.0
    for st in res.states:
        if st.requested:
            r, f = ref[round(st.P, 9)], st.row()
            for q in COMPARED:
                floor = 1e-12 if q[0] in "rel" else 1e-8
                worst = max(worst, abs(f[q] - r[q]) / max(abs(r[q]), floor))
    return worst


# Measured (P = 1, 2, 3, 4, every compared quantity, relative): 128 uniform 1.65e-2; 128 base
# with 14 parts (180 elements) 6.7e-6; 232 base with 7 parts (256 elements) 5.0e-6; 128 base
# with 16 parts (188 elements) 2.2e-6. The contact length sets it.
@pytest.mark.slow
@pytest.mark.parametrize("sets, elements, bound", [(("fe.elements=128",
                                                      "fe.junction_refinement=14"), 180, 1e-5),
                                                    (("fe.elements=232",
                                                      "fe.junction_refinement=7"), 256, 1e-5)])
def test_k_1e5_against_shooting(shooting_k1e5, sets, elements, bound):
    scene = load_scene("paper-compliant-k20-C0.3", ["rim.k=1e5", *TO_P4, *sets])
    res = trace_path(scene)
    assert res.completed
    assert res.states[-1].solution.fe_problem.space.n_elements == elements
    assert _worst(res, shooting_k1e5) < bound


@pytest.mark.slow
def test_newton_converges_for_every_stiffness_with_the_parts_rule():
    for k in 10.0 ** np.arange(2, 9):
        parts = default_refinement(k, 1.3, math.pi / 128, 2)
        res = trace_path(load_scene("paper-compliant-k20-C0.3",
                                    [f"rim.k={k}", "path.P_max=3.0", "output.at_P=[2.0, 3.0]",
                                     f"fe.junction_refinement={parts}"]))
        assert res.completed, (k, res.reason)
        assert res.stats["newton_iterations"] <= 6 * res.stats["steps"], k


def test_resume_continues_on_the_checkpoint_s_mesh():
    # the anchor of the refinement is part of the checkpoint (its ``active`` array)
    scene = load_scene("paper-compliant-k20-C0.3", ["rim.k=1e5", "fe.elements=64",
                                                    "fe.junction_refinement=4",
                                                    "path.P_max=3.0", "output.at_P=[2.0]"])
    full = trace_path(scene)
    assert full.completed
    marks = [i for i, s in enumerate(full.states) if s.checkpoint is not None]
    anchors = [full.states[i].solution.fe_problem.rim.anchor_of(full.states[i].solution.active)
               for i in marks]
    assert len(set(anchors)) >= 2
    assert_resumes_equal(scene, full, marks)


# k = 1e6 on 128 P2 base elements: the base mesh alone would take the nodal rim rule (k h^2 =
# 600 > 50 (1 + C2)) and miss by 2e-2; the parts rule (44 parts per element, 300 elements)
# resolves the layer. Measured 1.5e-6 (P = 2, the contact length); bound 5e-6.
@pytest.mark.slow
def test_k_1e6_resolved_by_the_parts_rule():
    import shooting_ref

    sets = ["rim.k=1e6", "path.P_max=4.0", "output.at_P=[1.0, 2.0, 4.0]"]
    ref = shooting_ref.trace_path(load_scene("paper-compliant-k20-C0.3", sets))
    assert ref.completed
    res = trace_path(load_scene("paper-compliant-k20-C0.3", [*sets, "fe.elements=128",
                                                             "fe.junction_refinement=44"]))
    assert res.completed
    assert res.states[-1].solution.fe_problem.space.n_elements == 128 + 4 * 43
    worst = _worst(res, {round(s.P, 9): s.row() for s in ref.states if s.requested})
    assert worst < 5e-6
