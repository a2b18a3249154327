"""Relaxed (tension-field) states past the wrinkling onset in the FE solver.

* the relaxed energy of :mod:`fem_torus.materials.relaxed`: equal to the law where taut, its
  gradient continuous across the natural widths (C^1), convex in lam2 along lines of constant
  lam1, its derivatives against finite differences in every region;
* the Newton matrix of a relaxed state against central differences of the residual;
* relaxed paths of the paper's free and compliant scenes: the onset, T2 = 0 exactly on the
  wrinkled region and nowhere else, the region's growth with P, the outputs (path.csv columns,
  the writer's flags), ``material.wrinkling = "none"`` unchanged, a resume through the
  relaxed leg;
* mesh convergence past the onset (slow).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from newton_checks import central_differences, dense_newton_matrix

from fem_torus import load_scene
from fem_torus.app import trace_to_folder
from fem_torus.fe import trace_path
from fem_torus.fe.path import build_problem
from fem_torus.materials import MooneyRivlin, Ogden, Relaxed, Yeoh
from fem_torus.materials.relaxed import (
    SLACK,
    TAUT,
    WRINKLED_CIRCUMFERENTIAL,
    WRINKLED_MERIDIONAL,
    regions,
)
from fem_torus.results import read_folder

LAWS = [MooneyRivlin(0.3), Ogden([1.3, 0.0024, -0.02], [1.3, 5.0, -2.0]), Yeoh(1.0, -0.05, 0.01)]
# onsets of the paper's scenes (FE 128 P2 and shooting agree to 1e-6; see README)
ONSET = {"paper-free-C0.3": 4.9963007, "paper-compliant-k20-C0.3": 5.1904385}
PAST = {"paper-free-C0.3": (5.2, 5.5, 6.0), "paper-compliant-k20-C0.3": (5.25, 5.3, 5.4)}


def _relaxed_path(name, *extra):
    Ps = PAST[name]
    return trace_path(load_scene(name, ["path.stop_at_wrinkling=false",
                                        f"path.P_max={Ps[-1] + 0.05}", "path.rho0_max=20",
                                        f"output.at_P=[{', '.join(map(str, Ps))}]",
                                        "output.at_rho0=[]", *extra]))


def _at_P(res):
    return [s for s in res.states if s.kind == "at_P"]


# -- the relaxed energy -----------------------------------------------------------------------


def test_regions_partition_the_stretch_plane():
    lam1 = np.array([2.0, 2.0, 0.8, 0.9, 1.2, 0.95])
    lam2 = np.array([1.2, 0.5, 1.3, 0.9, 0.95, 1.05])
    # (0.8, 1.3): lam1 sqrt(lam2) = 0.91 < 1; (0.95, 1.05): 0.97 < 1 and lam2 sqrt(lam1) > 1
    assert regions(lam1, lam2).tolist() == [TAUT, WRINKLED_MERIDIONAL, WRINKLED_CIRCUMFERENTIAL,
                                            SLACK, TAUT, WRINKLED_CIRCUMFERENTIAL]


@pytest.mark.parametrize("law", LAWS, ids=lambda m: m.name)
def test_relaxed_energy_is_the_law_where_taut_and_uniaxial_where_wrinkled(law):
    rel = Relaxed(law)
    lam1, lam2 = np.meshgrid(np.linspace(0.6, 3.0, 25), np.linspace(0.4, 2.5, 23))
    code = regions(lam1, lam2)
    assert {TAUT, WRINKLED_MERIDIONAL, WRINKLED_CIRCUMFERENTIAL, SLACK} <= set(code.ravel())
    taut = code == TAUT
    # the same arithmetic where taut: equal to rounding
    np.testing.assert_array_equal(rel.energy(lam1, lam2)[taut], law.energy(lam1, lam2)[taut])
    m = code == WRINKLED_MERIDIONAL
    np.testing.assert_allclose(rel.energy(lam1, lam2)[m], law.energy(lam1[m], lam1[m] ** -0.5),
                               rtol=1e-13)
    assert np.all(rel.energy(lam1, lam2)[code == SLACK] == 0.0)
    # the relaxed energy is below the law's everywhere (it is its relaxation)
    assert np.all(rel.energy(lam1, lam2) <= law.energy(lam1, lam2) + 1e-12)


@pytest.mark.parametrize("law", LAWS, ids=lambda m: m.name)
def test_relaxed_gradient_is_continuous_across_the_natural_width(law):
    rel = Relaxed(law)
    lam1 = np.array([1.5, 2.5, 4.0])
    width = lam1**-0.5
    eps = 1e-9
    below = np.array(rel.dW(lam1, width * (1 - eps)))
    above = np.array(rel.dW(lam1, width * (1 + eps)))
    # C^1: W_1 and W_2 agree on both sides to O(eps) (W_2 = 0 at the natural width)
    np.testing.assert_allclose(below, above, atol=1e-7 * np.max(np.abs(above)))
    # ... and the second derivatives jump (the kink the split rule is there for)
    assert np.all(np.abs(np.array(rel.d2W(lam1, width * (1 + eps)))[2]) > 0.1)
    assert np.all(np.array(rel.d2W(lam1, width * (1 - eps)))[2] == 0.0)


@pytest.mark.parametrize("law", LAWS, ids=lambda m: m.name)
def test_relaxed_energy_is_convex_in_lam2(law):
    rel = Relaxed(law)
    for l1 in (1.2, 2.0, 4.0):
        lam2 = np.linspace(0.2, 2.0, 4001)
        w = rel.energy(np.full_like(lam2, l1), lam2)
        second = w[2:] - 2 * w[1:-1] + w[:-2]
        # convex (second differences >= 0 up to rounding of W ~ 1e1: 1e-12)
        assert np.all(second >= -1e-12), (l1, second.min())
        assert np.all(np.diff(w) >= -1e-12)  # non-decreasing: no energy gain from wrinkling
        below = lam2 < l1**-0.5
        assert np.ptp(w[below]) < 1e-12  # constant below the natural width


@pytest.mark.parametrize("law", LAWS, ids=lambda m: m.name)
@pytest.mark.parametrize("point", [(2.0, 1.3), (2.0, 0.5), (0.8, 2.5), (0.9, 0.95)],
                         ids=["taut", "wrinkled-meridional", "wrinkled-circumferential", "slack"])
def test_relaxed_derivatives_against_finite_differences(law, point):
    rel = Relaxed(law)
    a, b = point
    e = 1e-6
    W1, W2 = rel.dW(a, b)
    W11, W12, W22 = rel.d2W(a, b)
    # central differences: truncation ~ e^2 |W'''| ~ 1e-10, rounding ~ 1e-16 |W| / e ~ 1e-9
    assert float(W1) == pytest.approx((rel.energy(a + e, b) - rel.energy(a - e, b)) / (2 * e),
                                      abs=1e-7)
    assert float(W2) == pytest.approx((rel.energy(a, b + e) - rel.energy(a, b - e)) / (2 * e),
                                      abs=1e-7)
    assert float(W11) == pytest.approx((rel.dW(a + e, b)[0] - rel.dW(a - e, b)[0]) / (2 * e),
                                       abs=1e-7)
    assert float(W12) == pytest.approx((rel.dW(a, b + e)[0] - rel.dW(a, b - e)[0]) / (2 * e),
                                       abs=1e-7)
    assert float(W22) == pytest.approx((rel.dW(a, b + e)[1] - rel.dW(a, b - e)[1]) / (2 * e),
                                       abs=1e-7)


# -- the FE problem ---------------------------------------------------------------------------


def test_newton_matrix_of_a_relaxed_state_matches_finite_differences():
    # (fe.wrinkle_vertex = false: the path's own state, its boundary inside an element)
    scene = load_scene("paper-free-C0.3", ["fe.elements=24", "path.stop_at_wrinkling=false",
                                           "path.P_max=5.6", "output.at_P=[5.5]",
                                           "output.at_rho0=[]", "path.rho0_max=20",
                                           "fe.wrinkle_vertex=false"])
    res = trace_path(scene)
    (st,) = [s for s in res.states if s.kind == "at_P"]
    assert st.row()["n_wrinkled_regions"] == 1
    _, system = build_problem(scene)
    assert system.relax()
    system.constrain_P(st.P)
    x = np.append(st.solution.u, st.P)
    # the state lies on both sides of a region boundary, inside an element on the split rule
    assert system.problem._wrinkle_parts(
        st.solution.u, system.problem.space.qp_values(st.solution.u)) is not None
    F, J = system.evaluate(x)
    assert np.max(np.abs(F[:-1])) < 1e-8
    A = dense_newton_matrix(J, system.n)
    fd = central_differences(system, x)
    # the residual is C^1 in x (the relaxed energy's gradient is continuous): differences
    # agree to their truncation and rounding (measured 5e-10 relative); bound 1e-7
    assert np.max(np.abs(A - fd)) < 1e-7 * np.max(np.abs(A))


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  for n in ("paper-free-C0.3", "paper-compliant-k20-C0.3")])
def test_relaxed_path_past_the_onset(name):
    res = _relaxed_path(name)
    assert res.completed, res.reason
    (onset,) = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    assert onset["P"] == pytest.approx(ONSET[name], rel=2e-6)  # 128 P2: measured 1e-7
    rows = [s.row() for s in _at_P(res)]
    assert [r["P"] for r in rows] == list(PAST[name])
    starts = []
    for st in _at_P(res):
        r, f = st.row(), st.fields()
        assert r["relaxed"] == 1 and r["n_wrinkled_regions"] == 1
        assert r["wrinkled_to"] == math.pi  # the region reaches the inner equator
        starts.append(r["wrinkled_from"])
        inside = f["theta"] > r["wrinkled_from"] + 1e-9
        # no hoop stress on the wrinkled region, and none lost elsewhere
        assert np.all(f["T2"][inside] == 0.0)
        # (the boundary is a mesh vertex, fe.wrinkle_vertex: T2 vanishes there too)
        taut = f["theta"] < r["wrinkled_from"] - 1e-9
        assert np.all(f["T2"][taut] > 0.0) and np.all(f["T1"] > 0.0)
        assert np.all(f["T2"][~taut & ~inside] >= 0.0)
        assert r["T2_min"] == 0.0 and r["T2_pi"] == 0.0
        # the geometric hoop stretch is below the natural width there: wrinkles
        assert np.all(f["lam2"][inside] * np.sqrt(f["lam1"][inside]) < 1.0 + 1e-9)
    assert starts[0] > starts[1] > starts[2]  # the wrinkled band widens with P
    # the states before the onset are the taut membrane's (relaxed = 0)
    assert all(s.row()["relaxed"] == 0 for s in res.states if s.P < onset["P"] - 1e-9)


@pytest.mark.slow
def test_wrinkling_none_keeps_the_unrelaxed_path_and_is_flagged(tmp_path):
    scene = load_scene("paper-free-C0.3", ["path.stop_at_wrinkling=false", "path.P_max=5.6",
                                           "output.at_P=[5.5]", "output.at_rho0=[]",
                                           "path.rho0_max=20", "material.wrinkling=none"])
    res = trace_to_folder(scene, "fe", tmp_path / "none")
    (st,) = _at_P(res)
    r = st.row()
    assert r["relaxed"] == 0 and r["T2_min"] < -1e-3  # compressive: not a membrane state
    rows = {row["step"]: row for row in read_folder(tmp_path / "none").rows()}
    assert rows[st.step]["unrelaxed"] == 1
    relaxed = trace_to_folder(scene.replace(**{"material.wrinkling": "relaxed"}), "fe",
                              tmp_path / "relaxed")
    (sr,) = _at_P(relaxed)
    rows = {row["step"]: row for row in read_folder(tmp_path / "relaxed").rows()}
    assert rows[sr.step]["unrelaxed"] == 0 and rows[sr.step]["n_wrinkled"] > 0
    assert rows[sr.step]["wrinkled_from"] == pytest.approx(sr.row()["wrinkled_from"], rel=1e-15)
    # the relaxed membrane is softer in the wrinkled band: a larger rho(0) at the same P
    assert sr.row()["rho0"] > r["rho0"]


@pytest.mark.slow
def test_resume_on_the_relaxed_leg_gives_the_same_states():
    scene = load_scene("paper-free-C0.3", ["path.stop_at_wrinkling=false", "path.P_max=5.6",
                                           "output.at_P=[5.2, 5.5]", "path.rho0_max=20"])
    full = trace_path(scene)
    marks = [i for i, s in enumerate(full.states)
             if s.checkpoint is not None and s.row()["relaxed"]]
    assert marks
    i = marks[len(marks) // 2]
    ck = full.states[i].checkpoint
    assert ck.relaxed
    res = trace_path(scene, resume=ck)
    assert res.completed
    rest = [s.row() for s in full.states[i + 1:]]
    got = [s.row() for s in res.states]
    assert len(got) == len(rest)
    for a, b in zip(got, rest, strict=True):
        for q in ("P", "rho0", "l1_pi", "wrinkled_from"):
            assert a[q] == pytest.approx(b[q], rel=1e-12), (q, a["step"])


# Fitted orders past the onset against 2048 P2 elements, P = 5.2, 5.5, 6.0 (free) and 5.25,
# 5.3, 5.4 (compliant), 128 ... 1024 elements. The region boundary is a mesh vertex of every
# reported state (fe.wrinkle_vertex): measured on 64 ... 512, free rho(0) 4.00, lam1(pi) 4.02,
# lam2(pi) 3.99, wrinkled_from 4.1; compliant rho(0) 4.02, lam1(pi) 4.00, lam2(pi) 4.2,
# wrinkled_from 5.0. With the boundary inside an element (split rule only): free lam2(pi) 2.9,
# compliant 2.5. On 128 ... 1024 against 2048, wrinkled_from (the root of the hoop condition on
# the cubic through its superconvergent values at the boundary vertex and three taut ones,
# lam1 recovered from the fluxes) fits 3.86 (free: 6.0e-7, 3.8e-8, 2.4e-9, 2.0e-10) and 3.66
# (compliant: 2.1e-7, 1.4e-8, 1.05e-9, 1.06e-10; the 2048 run's own 4e-11, the vertex's 1e-8
# times the root's sensitivity to it, flattens the fit); on the taut element's own
# polynomials, whose derivatives at a vertex converge at h^p only, it fitted 2.3 and 3.1 (on
# 512: 2.3e-7 and 6.3e-8).
@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-free-C0.3", "paper-compliant-k20-C0.3"])
def test_relaxed_mesh_convergence(name):
    meshes = (128, 256, 512, 1024)
    rows = {}
    for n in (*meshes, 2048):
        res = _relaxed_path(name, f"fe.elements={n}")
        assert res.completed, (n, res.reason)
        rows[n] = [s.row() for s in _at_P(res)]
    for q, rate in (("rho0", 3.8), ("l1_pi", 3.8), ("l2_pi", 3.8), ("wrinkled_from", 3.5)):
        errs = [max(abs(a[q] - b[q]) / abs(b[q]) for a, b in zip(rows[n], rows[2048], strict=True))
                for n in meshes]
        slope = np.polyfit(np.log(1.0 / np.array(meshes)), np.log(errs), 1)[0]
        assert slope >= rate, (q, slope, errs)
        assert errs[2] < 1e-6, (q, errs)  # 512 elements (measured <= 3.6e-7)


# FE against the shooting reference's relaxed paths (its own multi-region formulation:
# shooting_ref/relaxed.py), every compared path.csv quantity and the region's start, relative
# with compare.py's floors. Measured on 512 P2 elements: free <= 6.2e-7, compliant <= 9.6e-7
# (T1(pi), wrinkled_from); on 256: 8.3e-6 and 3.3e-6.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-free-C0.3", "paper-compliant-k20-C0.3"])
def test_relaxed_fe_agrees_with_shooting(name):
    import shooting_ref
    from fem_torus.compare import _FLOOR
    from fem_torus.results import COMPARED

    Ps = PAST[name]
    sets = ["path.stop_at_wrinkling=false", f"path.P_max={Ps[-1] + 0.05}", "path.rho0_max=20",
            f"output.at_P=[{', '.join(map(str, Ps))}]", "output.at_rho0=[]"]
    sh = shooting_ref.trace_path(load_scene(name, sets))
    assert sh.completed, sh.reason
    ref = [s.row() for s in sh.states if s.requested and min(abs(s.P - v) for v in Ps) < 1e-9]
    fe = _relaxed_path(name, "fe.elements=512")
    assert fe.completed
    rows = [s.row() for s in _at_P(fe)]
    assert len(rows) == len(ref) == 3
    for f, r in zip(rows, ref, strict=True):
        assert r["n_wrinkled_regions"] == f["n_wrinkled_regions"] == 1
        for q in COMPARED:
            rel = abs(f[q] - r[q]) / max(abs(r[q]), _FLOOR.get(q, 1e-12))
            assert rel < 1e-5, (q, f["P"], rel)
