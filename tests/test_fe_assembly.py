"""Residual and tangent of the discrete potential against finite differences, every order.

Central differences with step h have truncation error O(h^2) and roundoff O(eps / h); with
h = 1e-6 both are ~1e-10 relative to the entries, so 1e-7 relative is a safe bound that a
wrong term (errors of order 1) cannot pass.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from newton_checks import dense_band
from scipy.integrate import quad
from scipy.optimize import brentq

from fem_torus.fe.assembly import MeridianSpace, Problem
from fem_torus.fe.contact import compliant_density, compliant_factor, compliant_stress
from fem_torus.fe.mesh import mesh_from_points, uniform_points

R_SEC, C2 = 0.5, 0.3
H = 1e-6
REL = 1e-7


def _space(order, n=6):
    return MeridianSpace(mesh_from_points(uniform_points(n)), order)




def _random_state(space, rng, amplitude=0.04):
    """A deformed state: an inflated, shifted section plus random nodal noise."""
    u = space.interpolate(lambda t: 1.02 + 0.58 * np.cos(t) + 0.02 * np.sin(2 * t),
                          lambda t: 0.66 * np.sin(t))
    return u + amplitude * rng.standard_normal(space.n) * space.mass / space.mass.max()


def _fd_checks(pb, u, P):
    n = pb.n
    ev = pb.evaluate(u, P, energy=True)
    eye = np.eye(n)
    R_fd = np.array([(pb.energy(u + H * e, P) - pb.energy(u - H * e, P)) / (2 * H) for e in eye])
    K_fd = np.array([(pb.evaluate(u + H * e, P, tangent=False).R
                      - pb.evaluate(u - H * e, P, tangent=False).R) / (2 * H) for e in eye]).T
    RP_fd = (pb.evaluate(u, P + H, tangent=False).R - pb.evaluate(u, P - H, tangent=False).R) / (
        2 * H)
    K = dense_band(ev.band, pb.space.kl, pb.space.ku, n)
    return ev, R_fd, K, K_fd, RP_fd


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("P", [0.0, 2.7])
def test_residual_and_tangent_match_finite_differences(order, P):
    rng = np.random.default_rng(order)
    sp = _space(order)
    pb = Problem(sp, R_SEC, C2)
    u = _random_state(sp, rng)
    ev, R_fd, K, K_fd, RP_fd = _fd_checks(pb, u, P)
    scale = np.abs(ev.R).max()
    assert np.abs(ev.R - R_fd).max() <= REL * scale
    assert np.abs(K - K_fd).max() <= REL * np.abs(K).max()
    assert np.abs(ev.R_P - RP_fd).max() <= REL * np.abs(ev.R_P).max()
    # the potential's Hessian, pressure stiffness included, is symmetric (to roundoff)
    assert np.abs(K - K.T).max() <= 1e-12 * np.abs(K).max()


@pytest.mark.parametrize("rule", ["split", "nodal"])
@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("side", ["before", "after"])
def test_compliant_rim_terms_match_finite_differences_across_the_junction(order, side, rule):
    """The junction rho_h = 1 - r inside an element, in its first or second half."""
    sp = _space(order, n=6)
    k = 20.0
    pb = Problem(sp, R_SEC, C2, k, rim_rule=rule)
    # rho crosses 1 - r = 0.5 at theta_j, 20 % or 80 % into the last element
    xi_j = 0.2 if side == "before" else 0.8
    theta_j = sp.x0[-1] + xi_j * sp.h[-1]
    u = sp.interpolate(lambda t: 0.5 + 0.55 * (np.cos(t) - np.cos(theta_j)),
                       lambda t: 0.62 * np.sin(t))
    brk = pb.junction_breaks(u, [sp.n_elements - 1])[0]
    xi = brk[(brk > 0) & (brk < 1)]
    assert xi.size == 1  # the last element is cut once, on the intended side
    assert (xi[0] < 0.5) == (side == "before")
    ev, R_fd, K, K_fd, RP_fd = _fd_checks(pb, u, 1.3)
    free = Problem(sp, R_SEC, C2).evaluate(u, 1.3)
    assert np.abs(ev.R - free.R).max() > 1e-4  # the rim term is really active
    assert np.abs(ev.R - R_fd).max() <= REL * np.abs(ev.R).max()
    assert np.abs(K - K_fd).max() <= REL * np.abs(K).max()


@pytest.mark.parametrize("order", [1, 2, 3])
def test_split_quadrature_integrates_the_rim_energy_exactly(order):
    """The cut element's rim energy equals an adaptive integral of the same FE fields."""
    sp = _space(order, n=5)
    k = 50.0
    pb = Problem(sp, R_SEC, C2, k)
    u = sp.interpolate(lambda t: 1.0 + 0.545 * np.cos(t), lambda t: 0.6 * np.sin(t))
    fe_energy = pb.rim_energy(u)

    def integrand(t):
        rho, _eta, drho, deta = sp.eval_at(u, np.array([t]))
        return float(compliant_density(np.array([rho, drho, deta]), 1.0 - R_SEC, k, 0)[0][0])

    # the junction found independently (root of rho_h - (1 - r) by brentq)
    theta_j = brentq(lambda t: sp.eval_at(u, np.array([t]))[0][0] - 0.5, sp.x0[-1], math.pi)
    ref = quad(integrand, sp.x0[-1], math.pi, points=[theta_j], epsabs=1e-15, epsrel=1e-13,
               limit=200)[0]
    ref += quad(integrand, 0.0, sp.x0[-1], epsabs=1e-15, epsrel=1e-13, limit=200)[0]
    # Gauss rules on both sides of the junction are exact up to the integrand's smoothness
    # there: agreement to 1e-10 relative (an unsplit rule errs by ~1e-4 here)
    assert fe_energy == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_volume_of_the_interpolated_undeformed_torus_converges(order):
    from fem_torus.fe.post import State

    errors = []
    for n in (16, 32, 64):
        sp = _space(order, n=n)
        pb = Problem(sp, R_SEC, C2)
        volume = State(pb, pb.undeformed(), 0.0).row()["volume"]
        errors.append(abs(volume / (2 * math.pi**2 * R_SEC**2) - 1.0))
    rate = np.polyfit(np.log([16, 32, 64]), np.log(errors), 1)[0]
    # the volume of the interpolated circle (Gauss quadrature is exact for rho^2 eta') is
    # off by the interpolation error: O(h^2) for P1, O(h^4) for P2 and P3 (measured 2.00,
    # 4.00, 4.00); 0.2 allows for the pre-asymptotic range
    expected = {1: 2.0, 2: 4.0, 3: 4.0}[order]
    assert -rate == pytest.approx(expected, abs=0.2)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_element_values_on_the_elements_own_rule_are_the_quadrature_point_values(order):
    sp = _space(order, n=5)
    u = sp.interpolate(lambda t: 1.0 + 0.4 * np.cos(t), lambda t: 0.55 * np.sin(t))
    elems = np.array([1, 3])
    y = sp.qp_values(u)[:, elems]
    assert np.array_equal(sp.element_values(u, elems), y)
    # the same Gauss rule rebuilt from the polynomial basis on the whole element [0, 1]:
    # equal up to rounding (a few ulps of values of order 1)
    phi, dphi, _w, _th = sp.sub_quadrature(elems, np.array([[0.0, 1.0], [0.0, 1.0]]))
    assert np.abs(sp.element_values(u, elems, phi, dphi) - y).max() <= 1e-13


def test_rim_factor_and_stress_are_the_density_per_length_and_its_gap_derivative():
    k = 20.0
    rho = np.linspace(0.31, 0.69, 20)  # both sides of 1 - r = 0.5, no point on the kink
    s = 0.5
    y = np.stack([rho, np.full_like(rho, 0.3), np.full_like(rho, 0.4)])  # s = 0.5
    # the same products in another order: equal to rounding
    assert np.allclose(compliant_factor(rho, 1.0 - R_SEC, k) * s, compliant_density(y, 1.0 - R_SEC, k, 0)[0],
                       rtol=1e-14, atol=0.0)
    # sigma_n = d/dg (k/2) g_+^2 with g = 1 - r - rho; a central difference of a quadratic is
    # exact up to rounding (~1e-16 k g^2 / eps)
    eps = 1e-6

    def area_energy(r_):
        return 0.5 * k * np.maximum(1.0 - R_SEC - r_, 0.0) ** 2

    fd = (area_energy(rho - eps) - area_energy(rho + eps)) / (2 * eps)
    sigma = compliant_stress(rho, 1.0 - R_SEC, k)
    assert np.abs(sigma - fd).max() <= 1e-7
    assert np.all(sigma[rho > 0.5] == 0.0) and np.all(sigma[rho < 0.5] > 0.0)
