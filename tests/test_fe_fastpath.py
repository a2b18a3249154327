"""The vectorised FE hot path against straightforward references.

* assembly with the reference-element operators (:meth:`MeridianSpace.affine_scales`) against a
  per-element, per-point loop and against the general path, every order, on a fresh space and
  on a copy with moved vertices (:func:`fem_torus.fe.junction.moved_space`);
* its tangent against central differences of its residual;
* the batched row extremes (:func:`fem_torus.fe.post.refined_extremes`) against the scalar
  :func:`~fem_torus.fe.post.refined_extreme`, on random data, with and without a split;
* the law's and the membrane's fused derivatives against their separate functions.
"""

from __future__ import annotations

import numpy as np
import pytest
from newton_checks import dense_band
from test_fe_assembly import _random_state

from fem_torus.fe import membrane, pressure
from fem_torus.fe.assembly import MeridianSpace, Problem
from fem_torus.fe.junction import moved_space
from fem_torus.fe.mesh import mesh_from_points, uniform_points
from fem_torus.fe.post import refined_extreme, refined_extremes
from fem_torus.materials import Gent, MooneyRivlin, Ogden, Yeoh

R_SEC, C2 = 0.5, 0.3


def _space(order, n=6, points=None):
    return MeridianSpace(mesh_from_points(uniform_points(n) if points is None else points), order)


def _state(space, rng):
    return _random_state(space, rng, amplitude=0.03)




def _loop_reference(pb, u, P):
    """R, R_P and the dense K by explicit loops over elements, points and local DOFs."""
    sp = pb.space
    n = sp.n
    R, R_P, K = np.zeros(n + 1), np.zeros(n + 1), np.zeros((n + 1, n + 1))
    ue = np.append(u, 0.0)
    for e in range(sp.n_elements):
        rows = np.concatenate([sp.e_rho[e], sp.e_eta[e]])
        d = ue[rows]
        for q in range(sp.wq.shape[1]):
            phi, dphi, w = sp.phi[e, q], sp.dphi[e, q], sp.wq[e, q]
            # B maps the local unknowns to y = (rho, rho', eta')
            B = np.zeros((3, 2 * sp.na))
            B[0, : sp.na], B[1, : sp.na], B[2, sp.na:] = phi, dphi, dphi
            y = B @ d
            A = np.array(1.0 + pb.r * np.cos(sp.theta_q[e, q]))
            _, g, h = membrane.density(y, A, pb.r, pb.material, 2)
            _, gp, hp = pressure.density(y, P, 2)
            g, h = g + gp, h + hp
            H = np.zeros((3, 3))
            for m, (k1, k2) in enumerate(membrane.HESS_INDEX):
                H[k1, k2] = H[k2, k1] = h[m]
            for i in range(2 * sp.na):
                R[rows[i]] += w * g @ B[:, i]
                R_P[rows[i]] += w * pressure.load_gradient(y) @ B[:, i]
                for j in range(2 * sp.na):
                    K[rows[i], rows[j]] += w * B[:, i] @ H @ B[:, j]
    return R[:n], R_P[:n], K[:n, :n]


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("order", [1, 2, 3])
def test_fast_assembly_matches_a_per_element_loop(order):
    rng = np.random.default_rng(10 + order)
    sp = _space(order)
    pb = Problem(sp, R_SEC, C2)
    u = _state(sp, rng)
    assert sp.affine_scales() is not None  # the fast path is taken
    ev = pb.evaluate(u, 2.7, energy=True)
    R, R_P, K = _loop_reference(pb, u, 2.7)
    assert _rel(ev.R, R) <= 1e-13
    assert _rel(ev.R_P, R_P) <= 1e-13
    assert _rel(dense_band(ev.band, sp.kl, sp.ku, sp.n), K) <= 1e-13
    general = pb._evaluate_general(u, 2.7, True, True)
    assert ev.energy == pytest.approx(general.energy, rel=1e-14)
    assert ev.valid and general.valid


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("rule", ["split", "nodal"])
def test_fast_assembly_matches_the_general_path_with_a_compliant_rim(order, rule):
    """The rim's own quadrature (elements cut at the junction) on top of the fast pass."""
    rng = np.random.default_rng(order)
    sp = _space(order, n=7)
    pb = Problem(sp, R_SEC, C2, k=20.0, rim_rule=rule)
    u = _state(sp, rng)
    u[sp.rho_index] -= 0.08  # the inner side dips below the rim radius 1 - r
    assert pb._rim_parts(u, sp.qp_values(u))  # the rim term is active
    fast = pb.evaluate(u, 1.3, energy=True)
    general = pb._evaluate_general(u, 1.3, True, True)
    assert _rel(fast.R, general.R) <= 1e-13
    assert _rel(fast.R_P, general.R_P) <= 1e-13
    assert _rel(fast.band, general.band) <= 1e-13
    assert fast.energy == pytest.approx(general.energy, rel=1e-13)
    residual_only = pb.evaluate(u, 1.3, tangent=False)
    assert residual_only.band is None
    assert _rel(residual_only.R, fast.R) <= 1e-15


@pytest.mark.parametrize("order", [1, 2])
def test_fast_tangent_matches_central_differences_of_the_residual(order):
    rng = np.random.default_rng(20 + order)
    sp = _space(order, n=7)
    pb = Problem(sp, R_SEC, C2)
    u = _state(sp, rng)
    h = 1e-6
    K = dense_band(pb.evaluate(u, 2.0).band, sp.kl, sp.ku, sp.n)
    eye = np.eye(sp.n)
    fd = np.array([(pb.evaluate(u + h * e, 2.0, tangent=False).R
                    - pb.evaluate(u - h * e, 2.0, tangent=False).R) / (2 * h) for e in eye]).T
    assert np.abs(K - fd).max() <= 1e-7 * np.abs(K).max()


@pytest.mark.parametrize("order", [1, 2])
def test_assembly_on_a_moved_copy_matches_a_fresh_space_on_the_moved_vertices(order):
    rng = np.random.default_rng(30 + order)
    base = _space(order, n=9)
    pb = Problem(base, R_SEC, C2)
    u = _state(base, rng)
    before = pb.evaluate(u, 1.7)
    J = 5
    theta_c = float(base.x0[J] - 0.35 * base.h[J - 1])
    ms = moved_space(base, J, theta_c)
    vertices = np.append(base.x0, base.x1[-1])
    vertices[J] = theta_c
    fresh = _space(order, points=vertices)
    assert np.allclose(ms.wq, fresh.wq, rtol=1e-14, atol=0)
    assert np.allclose(ms.dphi, fresh.dphi, rtol=1e-13, atol=0)
    moved = Problem(ms, R_SEC, C2).evaluate(u, 1.7)
    new = Problem(fresh, R_SEC, C2).evaluate(u, 1.7)
    assert _rel(moved.R, new.R) <= 1e-12
    assert _rel(moved.R_P, new.R_P) <= 1e-12
    assert _rel(moved.band, new.band) <= 1e-12
    assert np.allclose(ms.qp_values(u), fresh.qp_values(u), rtol=0, atol=1e-13)
    assert all(np.allclose(a, b, rtol=0, atol=1e-12)
               for a, b in zip(ms.point_values(u), fresh.point_values(u), strict=True))
    # the copy's scales are its own: the base space assembles as before
    again = pb.evaluate(u, 1.7)
    assert np.array_equal(again.R, before.R) and np.array_equal(again.band, before.band)
    assert not np.array_equal(moved.R, before.R)


def test_arrays_replaced_in_place_of_the_space_are_followed_or_fall_back_to_the_general_path():
    rng = np.random.default_rng(40)
    sp = _space(2, n=7)
    pb = Problem(sp, R_SEC, C2)
    u = _state(sp, rng)
    first = sp.affine_scales()
    assert sp.affine_scales() is first  # made once per set of arrays
    # dphi that is no image of the reference element (a per-point perturbation): general path
    sp.dphi = sp.dphi * (1.0 + 1e-6 * rng.standard_normal(sp.dphi.shape))
    assert sp.affine_scales() is None
    ev = pb.evaluate(u, 2.2)
    R, R_P, K = _loop_reference(pb, u, 2.2)
    assert _rel(ev.R, R) <= 1e-13
    assert _rel(dense_band(ev.band, sp.kl, sp.ku, sp.n), K) <= 1e-13


@pytest.mark.parametrize("trial", range(4))
def test_batched_extremes_are_the_scalar_extremes(trial):
    rng = np.random.default_rng(trial)
    for _ in range(150):
        n = int(rng.integers(1, 14))
        x = np.unique(rng.uniform(0.0, 3.0, n))
        n = x.size
        k = 7
        kind = rng.integers(4)
        if kind == 0:
            V = rng.standard_normal((k, n))
        elif kind == 1:
            V = np.cumsum(rng.standard_normal((k, n)), axis=1)
        elif kind == 2:
            V = np.sin(x * rng.uniform(1, 4, (k, 1)) + rng.uniform(0, 6, (k, 1)))
        else:  # degenerate rows: constant, linear, quadratic
            V = np.stack([np.ones(n), x, x**2, -x**2, 2.0 - x, np.zeros(n), x**3])
        signs = rng.choice([-1.0, 1.0], k)
        split = None if rng.random() < 0.5 else int(rng.integers(0, n))
        got = refined_extremes(x, V, signs, split)
        for i in range(k):
            want = refined_extreme(x, V[i], signs[i], split)
            assert got[i][0] == pytest.approx(want[0], rel=1e-12, abs=1e-12)
            assert got[i][1] == pytest.approx(want[1], rel=1e-12, abs=1e-12)


def test_batched_extremes_refine_inside_the_neighbouring_intervals():
    x = np.linspace(0.0, 1.0, 11)
    V = np.stack([(x - 0.437) ** 2, -((x - 0.612) ** 2), (x - 0.437) ** 2])
    (v0, t0), (v1, t1), (v2, t2) = refined_extremes(x, V, [1.0, -1.0, 1.0], split=7)
    assert t0 == pytest.approx(0.437, abs=1e-12) and v0 == pytest.approx(0.0, abs=1e-14)
    assert t1 == pytest.approx(0.612, abs=1e-12) and v1 == pytest.approx(0.0, abs=1e-14)
    assert (v2, t2) == (v0, t0)
    # at the split vertex the stencil does not look across it: the discrete extreme stays
    (v3, t3), = refined_extremes(x, V[:1], [1.0], split=4)
    assert t3 == x[4] and v3 == V[0, 4]


@pytest.mark.parametrize("law", [MooneyRivlin(0.3), MooneyRivlin(0.0), Yeoh(1.0, 0.1, 0.01),
                                 Gent(2.0, 30.0), Ogden([2.0, -0.6], [2.0, -2.0])])
def test_fused_law_and_membrane_derivatives_are_the_separate_ones(law):
    rng = np.random.default_rng(5)
    lam1, lam2 = rng.uniform(0.6, 2.5, 50), rng.uniform(0.6, 2.5, 50)
    fused = law.derivatives(lam1, lam2)
    for a, b in zip(fused, (*law.dW(lam1, lam2), *law.d2W(lam1, lam2)), strict=True):
        assert np.allclose(a, b, rtol=1e-14, atol=1e-14)
    assert all(np.array_equal(a, b) for a, b in zip(law.derivatives(lam1, lam2, 1),
                                                       law.dW(lam1, lam2), strict=True))
    y = np.stack([rng.uniform(0.5, 2, 50), rng.uniform(-1, 1, 50), rng.uniform(0.2, 1, 50)])
    A = 1.0 + R_SEC * np.cos(rng.uniform(0, np.pi, 50))
    _, g, h = membrane.density(y, A, R_SEC, law, 2)
    g2, h2 = membrane.derivatives(y, A, R_SEC, law, 2)
    assert np.allclose(g2, g, rtol=1e-13, atol=1e-13)
    assert np.allclose(h2, h, rtol=1e-13, atol=1e-12)
    # the pressure terms added in place are pressure.density's
    g3, h3 = g2.copy(), h2.copy()
    pressure.add_derivatives(y, 1.9, g3, h3)
    _, gp, hp = pressure.density(y, 1.9, 2)
    assert np.allclose(g3 - g2, gp, rtol=1e-14, atol=1e-14)
    assert np.allclose(h3 - h2, hp, rtol=1e-14, atol=1e-14)


def test_band_row_sums_and_products_are_the_dense_matrix_ones():
    """The row scale's sum_j |K_ij| and the band product K x, on a random band with every
    diagonal filled (the workspace rows zero, as gbtrf storage has them), equal the dense
    matrix's to rounding."""
    from fem_torus.fe.linear import band_abs_row_sums, band_matvec

    rng = np.random.default_rng(11)
    kl, ku, n = 5, 5, 37
    band = np.zeros((2 * kl + ku + 1, n))
    band[kl:] = rng.standard_normal((kl + ku + 1, n))
    K = dense_band(band, kl, ku, n)
    x = rng.standard_normal(n)
    assert np.allclose(band_abs_row_sums(band, kl, ku), np.abs(K).sum(1), rtol=1e-14, atol=0)
    assert np.allclose(band_matvec(band, kl, ku, x), K @ x, rtol=1e-13, atol=1e-13)


def test_one_pass_over_two_point_sets_is_two_point_checks():
    """The tension check of the nodes and the quadrature points in one pass
    (:meth:`PointCheck.of_both`) gives each set's codes and margins exactly, here with points
    of every region (taut, either wrinkling, slack)."""
    from fem_torus.wrinkling import PointCheck

    rng = np.random.default_rng(3)
    sets = [(np.sort(rng.uniform(0, np.pi, m)), rng.uniform(0.5, 2.0, m), rng.uniform(0.5, 2.0, m))
            for m in (17, 40)]
    both = PointCheck.of_both(*sets)
    for one, (theta, lam1, lam2) in zip(both, sets, strict=True):
        ref = PointCheck.of(theta, lam1, lam2)
        assert len(set(ref.code.tolist())) == 4  # (every region among the points)
        for name in ("theta", "lam1", "lam2", "code", "margin", "margin_max"):
            assert np.array_equal(getattr(one, name), getattr(ref, name)), name


@pytest.mark.parametrize("C2", [0.0, 0.3, 2.0])
def test_the_inverted_law_recovers_lam1_from_any_start(C2):
    """Mooney-Rivlin W_1(lam1, lam2) = W1 solved for lam1 (the flux recovery's inversion)
    from the FE value nearby and from 1, over stretches 0.6..4, to 4 ulp."""
    law = MooneyRivlin(C2)
    rng = np.random.default_rng(7)
    lam1, lam2 = rng.uniform(0.6, 4.0, 200), rng.uniform(0.6, 4.0, 200)
    W1 = law.dW(lam1, lam2)[0]
    for guess in (lam1 * (1 + 1e-6 * rng.standard_normal(200)), np.ones(200)):
        got = law.lam1_from_W1(W1, lam2, guess)
        assert np.max(np.abs(got / lam1 - 1.0)) < 1e-15 * 4
