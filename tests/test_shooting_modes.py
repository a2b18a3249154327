"""Small vibrations of the shooting reference (``shooting_ref.vibration``).

The omega^2 of a state are the roots of the determinant of a multiple-shooting matrix of the
Euler-Lagrange system of the second variation; the checks here hold its coefficients against
a finite-difference second derivative of the 3-D energy, its roots against the Ritz values of
the same quadratic form, and the physics against the rigid-body modes, the pressure maximum
of pressure control and the load controls. Each tolerance carries its reason.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from numpy.polynomial import legendre

from fem_torus.results import MODE_FAMILIES, ModeSet
from fem_torus.scene import load_scene
from shooting_ref import trace_path
from shooting_ref.material import derivatives, energy, law_of
from shooting_ref.vibration import (
    Meridian,
    Piece,
    Shooter,
    energy_3d,
    membrane_moduli,
    modes,
    quadratic_form,
    ritz,
    systems_of,
)

SYM, ANTI = MODE_FAMILIES
FREE, COMPLIANT, RIGID = "paper-free-C0.3", "paper-compliant-k20-C0.3", "paper-rigid-C0.3"
#: a rigid-body omega^2 is a zero when below this part of the first elastic one (the issue's
#: criterion; the shooting roots are ~1e-12, the state's residual and the integration's floor)
ZERO = 1e-8


@pytest.fixture(autouse=True)
def _one_blas_thread():
    """The checks call the Ritz solver directly, outside ``modes`` (which limits BLAS to one
    thread itself): its matrices of a few hundred unknowns take up to 50 times longer with
    competing BLAS threads on a busy machine."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def paper():
    """``paper(name, P)``: (scene, state) of a paper scene at P, traced once per scene."""
    cache = {}

    def get(name, P=1.0):
        if name not in cache:
            scene = load_scene(name).replace(
                **{"path.P_max": 2.0, "output.at_P": [1.0, 2.0], "output.at_rho0": []}
            )
            states = {s.P: s.solution for s in trace_path(scene).states if s.requested}
            cache[name] = (scene, states)
        scene, states = cache[name]
        return scene, states[P]

    return get


def _zeros(s: ModeSet, first: float) -> int:
    return int(np.sum(np.abs(s.omega2) < ZERO * first))


# -- the rigid-body modes ---------------------------------------------------------------------
@pytest.mark.parametrize("name", [FREE, pytest.param(COMPLIANT, marks=pytest.mark.slow),
                                  pytest.param(RIGID, marks=pytest.mark.slow)])
def test_rigid_body_modes_are_zeros(paper, name):
    scene, state = paper(name)
    sets = {(s.n, s.family): s for s in modes(state, n=(0, 1), count=3, scene=scene)}
    first = min(float(np.min(s.omega2[np.abs(s.omega2) > 1e-6])) for s in sets.values())
    assert first > 1e-3  # (the lowest elastic omega^2: 2.04 free, 3.8e-3 the compliant n = 1)
    # n = 0: the axial translation (antisymmetric) and the rotation about the axis (symmetric)
    # are zeros with or without a rim (a frictionless cylinder lets both slide)
    assert _zeros(sets[0, SYM], first) == 1 and _zeros(sets[0, ANTI], first) == 1
    # n = 1: the lateral translation (symmetric) and the tilt (antisymmetric) are zeros only
    # without a rim; a rim holds both (omega^2 = 0.25 / 3.8e-3 compliant, 0.62 / 0.015 rigid)
    expected = 1 if name == FREE else 0
    assert _zeros(sets[1, SYM], first) == expected and _zeros(sets[1, ANTI], first) == expected
    if name != FREE:
        assert sets[1, SYM].omega2[0] > 0.1 and sets[1, ANTI].omega2[0] > 1e-3


def test_rigid_body_shapes(paper):
    """The zero modes of the free torus are the rigid motions (max |u| = 1, largest component
    positive); the null vector of the shooting matrix at a root ~1e-12 and the integration
    (rtol 1e-12) reproduce them to ~1e-9, held to 1e-7."""
    scene, state = paper(FREE)
    mer = Meridian(state, scene)
    theta = np.linspace(0.0, math.pi, 41)
    rho, eta = mer.at(theta)[:2]
    sets = {(s.n, s.family): s for s in modes(state, n=(0, 1), count=1, scene=scene, theta=theta)}
    zero, one = np.zeros_like(theta), np.ones_like(theta)
    rigid = {
        (0, ANTI): (zero, zero, one),  # axial translation
        (0, SYM): (zero, rho, zero),  # rotation about the axis
        (1, SYM): (one, -one, zero),  # lateral translation, u = e_x
        (1, ANTI): (eta, -eta, -rho),  # tilt about e_y
    }
    for key, field in rigid.items():
        u = np.array(field)
        u /= np.max(np.sqrt((u * u).sum(axis=0)))
        shape = sets[key].shapes[0]
        shape = shape * np.sign(np.sum(shape * u))  # (the sign rule picks the larger of two equal components)
        np.testing.assert_allclose(shape, u, atol=1e-7, err_msg=str(key))


@pytest.mark.parametrize("name", [FREE, pytest.param(RIGID, marks=pytest.mark.slow)])
def test_shapes_are_the_ritz_eigenvectors(paper, name):
    """The shapes from the shooting matrix's null vectors, integrated along the segments, are
    the Ritz eigenvectors (degree 16) at the Ritz quadrature points, both normalised to max
    |u| = 1: measured ~1e-12 apart (the rigid rim: U_r = 0 on its contact region in both);
    held to 1e-9."""
    scene, state = paper(name)
    mer = Meridian(state, scene)
    for n, family in ((2, SYM), (1, ANTI)):
        system = systems_of(n, family, "pressure")[0]
        w, (theta, U) = ritz(mer, system, 4, degree=16, vectors=True)
        order = np.argsort(theta)
        theta, U = theta[order], U[:, :, order]
        U /= np.max(np.sqrt((U * U).sum(axis=1)), axis=1)[:, None, None]
        s = modes(state, n=(n,), count=4, scene=scene, theta=theta)[MODE_FAMILIES.index(family)]
        assert (s.n, s.family) == (n, family)
        np.testing.assert_allclose(s.omega2, w, rtol=1e-10, atol=1e-10)
        for j in range(4):
            shape = s.shapes[j] * np.sign(np.sum(s.shapes[j] * U[j]))
            np.testing.assert_allclose(shape, U[j], atol=1e-9, err_msg=f"{name} n = {n} {family} j = {j}")


# -- the quadratic form against the 3-D energy ------------------------------------------------
def _trial(theta, family):
    """A smooth displacement of the family's parity (U, U') with all three components."""
    even = [(np.cos(k * theta), -k * np.sin(k * theta)) for k in (1, 2, 3)]
    odd = [(np.sin(k * theta), k * np.cos(k * theta)) for k in (1, 2, 3)]
    parts = [even[0], even[1], odd[2]] if family == SYM else [odd[1], odd[0], even[2]]
    amp = [(0.3, 0.1), (0.2, -0.15), (0.25, 0.05)]
    c, s = np.cos(theta), np.sin(theta)
    U = np.array([a * f + b * c * f for (f, _), (a, b) in zip(parts, amp, strict=True)])
    dU = np.array([a * d + b * (c * d - s * f) for (f, d), (a, b) in zip(parts, amp, strict=True)])
    return U, dU


def _ranges(mer):
    """Pieces to check on: the compliant contact's edge left out by 0.05 rad on each side (the
    <a - |x_perp|>+ kink moves with the perturbation, so the energy is C2 only, not smooth,
    in eps there; the form itself is checked on both sides)."""
    out = []
    for pc in mer.pieces:
        lo, hi = pc.lo, pc.hi
        if mer.kind == "compliant":
            lo, hi = (lo + 0.05 if pc.contact else lo), (hi if pc.contact else hi - 0.05)
        out.append(Piece(lo, hi, pc.contact, pc.wrinkled))
    return out


def _fd_check(mer, n, family, pieces, volume="swept"):
    """(form, second difference of the 3-D energy) summed over ``pieces``."""
    x, w = legendre.leggauss(80)
    h = 2e-3
    form, E = 0.0, np.zeros(5)
    for pc in pieces:
        half = 0.5 * (pc.hi - pc.lo)
        theta, weights = pc.lo + half * (x + 1.0), w * half
        U, dU = _trial(theta, family)
        H = quadratic_form(mer, pc, theta, n)[0]
        Y = np.concatenate([U, dU]).T
        form += np.einsum("q,qa,qab,qb->", weights, Y, H, Y)
        for i, e in enumerate((-2, -1, 0, 1, 2)):
            E[i] += energy_3d(mer, pc, theta, weights, n, U, dU, e * h, volume=volume)
    d2 = (-E[0] + 16.0 * E[1] - 30.0 * E[2] + 16.0 * E[3] - E[4]) / (12.0 * h * h)
    # the phi-average of the form has weight 1 per cos^2 or sin^2 part: times 2 pi (n = 0) or pi
    return form * (2.0 * math.pi if n == 0 else math.pi), d2


@pytest.mark.parametrize("name", [FREE, COMPLIANT, pytest.param(RIGID, marks=pytest.mark.slow)])
def test_quadratic_form_is_the_second_derivative_of_the_3d_energy(paper, name):
    """The form (membrane with shear, pressure, compliant rim, rigid rim's multiplier) against
    a 5-point second difference of the 3-D energy integrated over theta (Gauss, 80 points) and
    phi (64 points) for a perturbed surface, piece by piece (the pressure as the swept volume,
    pointwise the same second variation; on the free scene also the whole half with V =
    -1/3 oint x . N, equal to it on the closed surface): truncation ~h^4 f^(6) ~ 1e-10 at h =
    2e-3 (measured: the error falls as h^4 from h = 3e-2), rounding ~30 eps E / (12 h^2) ~
    1e-10 relative; held to 1e-8 (the rim's terms are 1-9 % of the contact piece's form)."""
    scene, state = paper(name)
    mer = Meridian(state, scene)
    for n in (0, 1, 2, 3):
        for family in MODE_FAMILIES:
            checks = [[pc] for pc in _ranges(mer)]
            if name == FREE:
                checks.append(mer.pieces)
            for i, pieces in enumerate(checks):
                form, d2 = _fd_check(mer, n, family, pieces, "cone" if i == len(mer.pieces) else "swept")
                assert abs(d2 - form) <= 1e-8 * abs(form), (n, family, pieces, form, d2)


def test_shear_modulus_at_equal_stretches():
    """G = (W_c1 - W_c2) / (c1 - c2) and its equal-stretch limit W_c11 - W_c12: continuous
    across the switch to the integral form (both exact to ~1e-13 there), the limit the one
    of the derivatives, and W_c1, W_c11 the derivatives of W(c1, c2) (complex step, exact)."""
    for law in (law_of(0.3), np.array([4.0, 1.3, 1.5, 0.01, 5.0, -0.02, -2.0])):
        lam2 = np.full(5, 1.3)
        # c1 / c2 - 1: the integral form below (c1 - c2) / (c1 + c2) = 0.02, the quotient above
        ratio = 1.0 + np.array([0.0408, 0.0409, 1e-7, 0.0, 0.3])
        lam1 = lam2 * np.sqrt(ratio)
        Wc1, Wc2, Wc11, Wc12, Wc22, G = membrane_moduli(lam1, lam2, law)
        with np.errstate(invalid="ignore"):  # (0 / 0 at equal stretches; ~2 digits lost at 0.04)
            direct = (Wc1 - Wc2) / (lam1**2 - lam2**2)
        np.testing.assert_allclose(G[[0, 1, 4]], direct[[0, 1, 4]], rtol=1e-11)
        np.testing.assert_allclose(G[3], Wc11[3] - Wc12[3], rtol=1e-13)
        np.testing.assert_allclose(G[2], G[3], rtol=1e-6)
        h = 1e-20
        c1, c2 = lam1**2, lam2**2
        dW = energy(np.sqrt(c1 + 1j * h), lam2, law).imag / h
        np.testing.assert_allclose(Wc1, dW, rtol=1e-12)
        W1 = derivatives(np.sqrt(c1 + 1j * h), lam2, law)[0]
        np.testing.assert_allclose(Wc11, (W1 / (2 * np.sqrt(c1 + 1j * h))).imag / h, rtol=1e-12)
        W1 = derivatives(lam1, np.sqrt(c2 + 1j * h), law)[0]
        np.testing.assert_allclose(Wc12, (W1 / (2 * lam1)).imag / h, rtol=1e-12)


# -- shooting against the Ritz values -----------------------------------------------------------
@pytest.mark.parametrize("name", [FREE, COMPLIANT, pytest.param(RIGID, marks=pytest.mark.slow)])
def test_shooting_agrees_with_ritz(paper, name):
    """Two discretisations of the same quadratic form: the shooting roots (DOP853 at rtol
    1e-12, segments growing by e^3 at most; started from a coarse Ritz, degree 6) and the
    Legendre-Ritz values of degree 24 (converged: degrees 10 to 24 agree to ~1e-12; the
    inverted eigenproblem is exact to ~eps) agree to ~1e-12 relative (measured on all n = 0..3,
    both families, the three paper scenes); held to 1e-10 relative to max(|omega2|, 1e-3 of
    the largest) (a zero has no relative error of its own)."""
    scene, state = paper(name, 2.0)
    mer = Meridian(state, scene)
    for n, family in ((0, SYM), (1, ANTI), (3, SYM)):
        for system in systems_of(n, family, "pressure"):
            fine = ritz(mer, system, 6, degree=24)
            scale = float(np.max(np.abs(fine)))
            w2 = Shooter(mer, system, 1.5 * scale).roots(ritz(mer, system, 6, degree=6), scale)
            err = np.abs(w2 - fine) / np.maximum(np.abs(w2), 1e-3 * scale)
            assert np.all(err < 1e-10), (n, family, system.comps, w2, fine)


def test_paper_values(paper):
    """The lowest elastic omega^2 of the free paper scene at P = 1 (this solver's numbers, the
    FE's P2 x 256 agreeing to 5e-9 .. 2.5e-7 relative: its discretisation error); held to
    1e-9, the shooting's own reproducibility across segmentations and tolerances (~1e-13)."""
    scene, state = paper(FREE)
    sets = {(s.n, s.family): s.omega2 for s in modes(state, n=(0, 2), count=3, scene=scene)}
    expected = {
        (0, SYM): 5.255388126543,
        (0, ANTI): 2.041487829608,
        (2, SYM): 2.031521392896,
        (2, ANTI): 1.553833642810,
    }
    for key, value in expected.items():
        w = sets[key]
        np.testing.assert_allclose(w[np.abs(w) > 1e-6][0], value, rtol=1e-9, err_msg=str(key))


# -- load control ----------------------------------------------------------------------------
@pytest.mark.slow
def test_volume_and_gas_control(paper):
    """The control acts on n = 0 symmetric in-plane modes only. The volume constraint and the
    gas stiffness raise them (a constraint and a positive rank-one term: each omega^2 rises,
    no more than to the next one's constrained value), gas approaches volume control as the
    ambient pressure grows (kappa = 4 pi (P + Pa) / V: a gap ~ 1 / kappa ~ 4e-9 at Pa = 1e9)."""
    scene, state = paper(FREE)
    out = {}
    for control, Pa in (("pressure", None), ("gas", 5.0), ("gas", 1e9), ("volume", None)):
        changes = {"load.control": control} | ({"load.P_ambient": Pa} if Pa else {})
        sc = scene.replace(**changes)
        out[control, Pa] = {(s.n, s.family): s.omega2 for s in modes(state, n=(0, 1), count=4, scene=sc)}
    p, g5, g9, v = out["pressure", None], out["gas", 5.0], out["gas", 1e9], out["volume", None]
    for key in ((0, ANTI), (1, SYM), (1, ANTI)):
        for other in (g5, g9, v):
            np.testing.assert_array_equal(other[key], p[key])  # the same computation
    ps, gs, vs = p[0, SYM], g5[0, SYM], v[0, SYM]
    assert abs(ps[0]) < 1e-10 and abs(vs[0]) < 1e-10  # the rotation is untouched
    assert np.all(gs >= ps - 1e-10) and np.all(vs >= gs - 1e-10)
    assert np.all(vs[:-1] <= ps[1:] + 1e-10)  # interlacing of a rank-one constraint
    assert vs[2] - ps[2] > 0.1  # the breathing mode's change (14.38 -> 14.70)
    np.testing.assert_allclose(g9[0, SYM], vs, rtol=1e-7, atol=1e-10)


# -- the pressure maximum ----------------------------------------------------------------------
@pytest.mark.slow
def test_pressure_maximum_has_a_zero_under_pressure_control_only():
    """Free neo-Hookean torus: at the path's pressure maximum (P = 3.0010024, the located
    limit point) the static tangent of pressure control is singular, so the lowest symmetric
    in-plane n = 0 omega^2 is zero -- beside the rotation about the axis -- to the landing's
    accuracy (measured 7e-12; held to 1e-8 of the next); under volume control it is not."""
    base = load_scene("free-neo-hookean").replace(
        **{"path.rho0_max": 1.96, "output.at_P": [], "output.at_rho0": []}
    )
    limit = [e for e in trace_path(base).events if e["kind"] == "limit_point"]
    assert len(limit) == 1 and abs(limit[0]["P"] - 3.0010024) < 1e-7
    rho0 = limit[0]["rho0"]
    lowest = {}
    for control in ("pressure", "volume"):
        scene = base.replace(**{"load.control": control, "output.at_rho0": [rho0], "path.rho0_max": 1.95})
        state = [s for s in trace_path(scene).states if s.requested][0]
        assert abs(state.P - limit[0]["P"]) < 1e-9
        sym = modes(state.solution, n=(0,), count=3, scene=scene)[0]
        assert sym.family == SYM
        lowest[control] = sym.omega2
    w = lowest["pressure"]
    assert abs(w[0]) < 1e-8 * w[2] and abs(w[1]) < 1e-8 * w[2]  # rotation and the limit point
    v = lowest["volume"]
    assert abs(v[0]) < 1e-8 * v[1] and v[1] > 1.0  # only the rotation (6.79)


# -- relaxed states ----------------------------------------------------------------------------
@pytest.mark.slow
def test_relaxed_state():
    """Past the wrinkling onset (free paper scene at P = 5.2, hoop-wrinkled on [3.035, pi]):
    the form with the relaxed energy on the wrinkled piece is the second derivative of the 3-D
    relaxed energy (tolerance as for the taut form), the shooting roots agree with the Ritz
    values (as on taut states) and the four rigid-body zeros remain."""
    scene = load_scene(FREE).replace(
        **{
            "path.P_max": 5.25,
            "path.rho0_max": 6.0,
            "output.at_P": [5.2],
            "output.at_rho0": [],
            "path.stop_at_wrinkling": False,
        }
    )
    state = [s for s in trace_path(scene).states if s.requested and s.P == 5.2][0].solution
    mer = Meridian(state, scene)
    assert [pc.wrinkled for pc in mer.pieces] == [False, True]
    for n in (0, 2):
        for family in MODE_FAMILIES:
            for pc in mer.pieces:
                form, d2 = _fd_check(mer, n, family, [pc])
                assert abs(d2 - form) <= 1e-8 * abs(form), (n, family, pc, form, d2)
    sets = modes(state, n=(0, 1, 2), count=3, scene=scene)
    for s in sets:
        w = np.concatenate(
            [ritz(mer, system, 3, degree=24) for system in systems_of(s.n, s.family, "pressure")]
        )
        elastic = s.omega2[np.abs(s.omega2) > 1e-6]
        assert np.min(np.abs(w[:, None] - elastic[None, :]), axis=0).max() < 1e-10 * elastic.max()
        assert _zeros(s, 1.0) == (1 if s.n < 2 else 0)


# -- stiff compliant rims: the penalty layer ---------------------------------------------------
def test_graded_nodes():
    """The grading into the layer: lengths first * ratio^i from the start while below the
    longest (and the rest longer than the next), then equal lengths of at most the longest;
    the ends exact (a float sum of lengths would move them by ~1e-16, a node apart)."""
    from shooting_ref.vibration import graded_nodes

    t = graded_nodes(1.0, 1.5, 1e-3, 2.0, 0.1)
    h = np.diff(t)
    assert t[0] == 1.0 and t[-1] == 1.5 and np.all(h > 0.0)
    np.testing.assert_allclose(h[:7], 1e-3 * 2.0 ** np.arange(7), rtol=1e-12)
    assert np.all(h <= 0.1 + 1e-15)
    np.testing.assert_allclose(h[7:], h[-1], rtol=1e-12)  # (then equal)
    # a layer as wide as the interval: one element, no grading
    np.testing.assert_array_equal(graded_nodes(0.0, 0.1, 0.2, 2.0, 0.4), [0.0, 0.1])


@pytest.mark.slow
def test_stiff_rim_layer_is_resolved(caplog):
    """Compliant paper scene at k = 1e5, P = 2: a penalty layer ~6.5e-3 rad wide on the contact
    side of the junction (1 / kappa, the static rate there). With the Ritz elements graded
    into it the starting values (degree 12) agree with degree 24 to ~1e-13 (ungraded: 1.5e-7);
    held to 1e-10. With the shooting segments graded into it every Chebyshev series decays
    below 1e-11 -- no warning (ungraded the torsion's segment holding the layer stops at
    5.5e-10) -- and the roots agree with the degree-24 Ritz values as on the paper's k = 20
    (1e-10, the bound of ``test_shooting_agrees_with_ritz``)."""
    scene = load_scene(COMPLIANT, ["rim.k=1e5"]).replace(
        **{"path.P_max": 2.0, "output.at_P": [2.0], "output.at_rho0": []}
    )
    state = [s for s in trace_path(scene).states if s.requested][0].solution
    mer = Meridian(state, scene)
    theta_c, width = mer.layer
    assert theta_c == math.pi - mer.C and 3e-3 < width < 1e-2
    # the state's indentation k (a - rho) rises like 1 - exp(-s / width) to the outer solution
    # (1 - 1/e = 0.63 at one width, 0.993 at five; the outer one varies by ~1 % over ten)
    p = mer.k * (mer.a - mer.at(theta_c + np.array([0.0, 1.0, 5.0, 10.0]) * width)[0])
    assert p[0] == 0.0 and 0.55 < p[1] / p[3] < 0.7 and 0.97 < p[2] / p[3] < 1.0
    caplog.set_level("WARNING", logger="shooting_ref.vibration")
    sets = {(s.n, s.family): s.omega2 for s in modes(state, n=(0, 1), count=3, scene=scene)}
    # (the modes' own warnings: other loggers' records depend on the levels earlier tests in
    # the process left, e.g. the shooting start's progress lines at INFO)
    warned = [r.getMessage() for r in caplog.records
              if r.name == "shooting_ref.vibration" and r.levelno >= logging.WARNING]
    assert not warned, warned
    for n, family in ((0, SYM), (1, ANTI)):
        fine = np.sort(np.concatenate(
            [ritz(mer, system, 3, degree=24) for system in systems_of(n, family, "pressure")]
        ))[:3]
        start = np.sort(np.concatenate(
            [ritz(mer, system, 3) for system in systems_of(n, family, "pressure")]
        ))[:3]
        scale = float(np.max(np.abs(fine)))
        floor = np.maximum(np.abs(fine), 1e-3 * scale)
        assert np.all(np.abs(start - fine) / floor < 1e-10), (n, family, start, fine)
        assert np.all(np.abs(sets[n, family] - fine) / floor < 1e-10), (n, family, sets[n, family], fine)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["paper-k1e8", "random-1"])
def test_stiff_rim_agrees_with_fe(case, caplog):
    """Stiff compliant rims, far beyond the paper's k = 20: the paper scene at k = 1e8 (P = 2,
    layer 2e-4 rad) and the random draw's Gent torus on a rim of k = 2.3e7 (r = 0.6375, layer
    3.5e-4 rad). The lowest 4 omega^2 of n = 0, 1, 2 and both families against the FE's (P2,
    the scene's mesh, graded into the layer), rigid-body modes left out, relative to
    max(|omega2|, 1e-6 of the set's largest): measured 2.1e-7 and 8e-9 (the FE's discretisation
    error: with 512 and 1024 elements it agrees to 2e-9 and 1e-9); held to 1e-6, the issue's
    bound. No warning (Chebyshev series converged, roots where the Ritz values put them)."""
    from fem_torus.fe import modes as fe_modes
    from fem_torus.fe import trace_path as fe_trace
    from fem_torus.studies.random_scenes import draw_scenes

    if case == "random-1":
        scene = draw_scenes(40, seed=2026)[1]
    else:
        scene = load_scene(COMPLIANT, ["rim.k=1e8"]).replace(
            **{"path.P_max": 2.0, "output.at_P": [2.0], "output.at_rho0": []}
        )
    fe, sh = fe_trace(scene), trace_path(scene)
    a = [s for s in fe.states if s.requested][-1]
    b = min((s for s in sh.states if s.requested), key=lambda s: abs(s.P - a.P))
    assert abs(b.P - a.P) <= 1e-6 * a.P
    A = fe_modes(a.solution, n=(0, 1, 2), count=4, control=scene)
    caplog.set_level("WARNING", logger="shooting_ref.vibration")
    B = modes(b.solution, n=(0, 1, 2), count=4, scene=scene)
    # (the modes' own warnings: other loggers' records depend on the levels earlier tests in
    # the process left, e.g. the shooting start's progress lines at INFO)
    warned = [r.getMessage() for r in caplog.records
              if r.name == "shooting_ref.vibration" and r.levelno >= logging.WARNING]
    assert not warned, warned
    from fem_torus.modes import largest_elastic_difference

    worst = largest_elastic_difference(A, B, a.fields(), b.fields(), scene.torus.r)
    assert worst < 1e-6, worst
