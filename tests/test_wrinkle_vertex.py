"""The wrinkle-region boundary as a mesh vertex (:mod:`fem_torus.fe.wrinkle_vertex`).

* the vertex layout: the nearest vertex moved to a boundary near it, an element split at one
  far from its ends, the ends and locked vertices kept;
* a reported relaxed state: a vertex at its boundary, where the hoop condition
  lam2 sqrt(lam1) = 1 holds on the row's stretches (lam1 recovered) to the vertex's
  tolerance, and the state a converged discrete state (its Galerkin residual at rounding) at
  the path state's P;
* the reported boundary against the shooting reference on the coarse default mesh (the
  root from the vertex values, not from the element's derivatives);
* the same state without the vertex (``fe.wrinkle_vertex = false``) is the old one;
* the fitted orders past the onset (slow: ``tests/test_relaxed.py``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.wrinkle_vertex import interior_boundaries, place_vertices
from fem_torus.materials.relaxed import TAUT, WRINKLED_MERIDIONAL, boundary_condition


def test_a_boundary_near_a_vertex_moves_it_and_one_far_from_both_splits_the_element():
    x = np.linspace(0.0, math.pi, 9)
    h = x[1] - x[0]
    moved, at = place_vertices(x, [x[5] + 0.1 * h])
    assert moved.size == x.size and at == [5]
    assert moved[5] == pytest.approx(x[5] + 0.1 * h, abs=0.0)
    split, at = place_vertices(x, [x[5] + 0.5 * h])
    assert split.size == x.size + 1 and split[at[0]] == x[5] + 0.5 * h
    # a locked vertex is not moved: the element is split beside it
    kept, at = place_vertices(x, [x[5] + 0.1 * h], locked=(5,))
    assert kept.size == x.size + 1 and kept[5] == x[5]
    # the ends never move
    end, at = place_vertices(x, [x[-1] - 0.05 * h])
    assert end[-1] == x[-1] and end.size == x.size + 1


def test_the_band_ends_inside_the_meridian_are_the_boundaries():
    row = {"wrinkled_bands": f"2.5:{math.pi:.10g};0.1:0.3"}
    assert interior_boundaries(row) == [0.1, 0.3, 2.5]
    assert interior_boundaries({"wrinkled_bands": ""}) == []


def _relaxed(*extra):
    return trace_path(load_scene("paper-free-C0.3", [
        "path.stop_at_wrinkling=false", "path.P_max=5.55", "path.rho0_max=20",
        "output.at_P=[5.5]", "output.at_rho0=[]", "fe.elements=128", *extra]))


@pytest.fixture(scope="module")
def with_and_without():
    return _relaxed(), _relaxed("fe.wrinkle_vertex=false")


def test_a_relaxed_state_has_a_vertex_at_its_boundary_where_the_hoop_tension_vanishes(
        with_and_without):
    res, _ = with_and_without
    (st,) = [s for s in res.states if s.kind == "at_P"]
    fe = st.solution
    assert fe.P == 5.5  # the requested P itself
    theta_w = st.row()["wrinkled_from"]
    pb, u = fe.fe_problem, fe.fe_u
    grid = np.append(pb.space.x0, pb.space.x1[-1])
    j = int(np.argmin(np.abs(grid - theta_w)))
    # the vertex is the boundary (to the 1e-8 it is placed to: the row gives the last root)
    assert abs(grid[j] - theta_w) < 1e-8
    # the row's own stretches there (lam1 recovered from the fluxes) meet lam2 sqrt(lam1) = 1,
    # to the vertex's 1e-8 times the condition's slope, about 3 here
    f = st.fields()
    k = int(np.argmin(np.abs(f["theta"] - grid[j])))
    assert abs(boundary_condition(TAUT, WRINKLED_MERIDIONAL, f["lam1"][k], f["lam2"][k])) < 1e-7
    # ... and on the side of the reported boundary their sign puts it: no hoop stress past it
    assert np.all(f["T2"][f["theta"] > theta_w] == 0.0) and f["T2"][k - 1] > 0.0
    # the element's own derivatives there are off by their O(h^p) error (measured 1.4e-5)
    rho, _eta, drho, deta = pb.space.eval_at(u, np.array([grid[j]]))
    lam1 = math.hypot(drho[0], deta[0]) / pb.r
    lam2 = rho[0] / (1.0 + pb.r * math.cos(grid[j]))
    assert abs(boundary_condition(TAUT, WRINKLED_MERIDIONAL, lam1, lam2)) < 1e-4
    # a converged discrete state: its Galerkin residual at rounding (scaled by the load's)
    R = pb.evaluate(u, fe.P, tangent=False).R
    load = pb.like().evaluate(u, 1.0, tangent=False).R - pb.like().evaluate(u, 0.0, tangent=False).R
    assert np.max(np.abs(R)) < 1e-9 * np.max(np.abs(load))


# wrinkled_from at P = 5.5 of shooting_ref.trace_path with the overrides of _relaxed but the
# mesh (its own multi-region formulation); the FE on 1024 elements agrees to 7e-11
SHOOTING_WRINKLED_FROM = 2.9850860371397596


def test_the_boundary_from_the_taut_side_vertex_values_converges_at_their_order(
        with_and_without):
    res, _ = with_and_without
    (st,) = [s for s in res.states if s.kind == "at_P"]
    # 128 P2 elements: 2.3e-7 measured (the root of the hoop condition through the taut side's
    # superconvergent vertex values). On the taut element's own polynomials, whose derivatives
    # at the vertex converge at h^p only, it is off by 3.1e-6
    rel = abs(st.row()["wrinkled_from"] - SHOOTING_WRINKLED_FROM) / SHOOTING_WRINKLED_FROM
    assert rel < 5e-7


def test_without_the_vertex_the_boundary_stays_inside_an_element(with_and_without):
    res, old = with_and_without
    (a,) = [s for s in res.states if s.kind == "at_P"]
    (b,) = [s for s in old.states if s.kind == "at_P"]
    grid = np.append(b.solution.fe_problem.space.x0, b.solution.fe_problem.space.x1[-1])
    assert np.min(np.abs(grid - b.row()["wrinkled_from"])) > 1e-6
    # the two discretisations of one state: apart by the path mesh's error at this P
    # (128 P2: lam2(pi) 5.6e-6 measured against 2048 elements)
    for q in ("rho0", "l2_pi", "volume"):
        assert a.row()[q] == pytest.approx(b.row()[q], rel=2e-5), q
    # states before the onset are taut: the same on both
    taut = [(s, t) for s, t in zip(res.states, old.states, strict=False) if not s.row()["relaxed"]]
    assert taut and all(s.row()["rho0"] == t.row()["rho0"] for s, t in taut)
