"""Small vibrations of FE states (:mod:`fem_torus.fe.vibration`).

* the rigid-body modes: zeros of the free torus (axial translation, rotation about the axis,
  lateral translation, tilt) with their exact shapes; with a rim only the two n = 0 ones;
* the quadratic form against central differences of the 3-D energy of a perturbed surface,
  integrated numerically over phi (a taut, a relaxed, a compliant-rim and a rigid-rim state,
  every n = 0..3, family and n = 0 part; gas control too);
* the meridional-plane block of n = 0 is the static tangent; K and M symmetric on each
  family's space (and the pressure's form only there);
* the neo-Hookean pressure maximum: omega^2 = 0 in the symmetric n = 0 family under pressure
  control, not under volume or gas control;
* mesh convergence of omega^2 (P2: order 4) and the Lanczos solve against the dense one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from newton_checks import dense_band

from fem_torus import load_scene
from fem_torus.fe import State, trace_path
from fem_torus.fe.vibration import mode_matrices, modes, node_map, quadrature_points, stress_moduli
from fem_torus.materials import Gent, MooneyRivlin, NeoHookean, Ogden, Yeoh
from fem_torus.results import MODE_FAMILIES, ModeSet

#: (n, family, part) of every eigenproblem of n = 0..3
PROBLEMS = [(0, f, p) for f in MODE_FAMILIES for p in ("plane", "torsion")] + [
    (n, f, None) for n in (1, 2, 3) for f in MODE_FAMILIES]


def _state(name, elements, P, *extra):
    scene = load_scene(name, [f"fe.elements={elements}", f"output.at_P=[{P}]", "output.at_rho0=[]",
                              *extra])
    res = trace_path(scene)
    (st,) = [s for s in res.states if s.kind == "at_P"]
    return scene, st


@pytest.fixture(scope="module")
def free():
    return _state("paper-free-C0.3", 48, 1.0, "path.rho0_max=2.0")


@pytest.fixture(scope="module")
def compliant():
    return _state("paper-compliant-k20-C0.3", 48, 1.0, "path.P_max=1.5")


@pytest.fixture(scope="module")
def rigid():
    return _state("paper-rigid-C0.3", 48, 1.0, "path.P_max=1.5")


@pytest.fixture(scope="module")
def relaxed():
    # past the wrinkling onset (P = 4.996): a wrinkled band at the inner equator, the relaxed law
    return _state("paper-free-C0.3", 24, 5.5, "path.stop_at_wrinkling=false", "path.P_max=5.6",
                  "path.rho0_max=20")


def _by(sets):
    return {(m.n, m.family): m for m in sets}


# -- the rigid-body modes -----------------------------------------------------------------------
def _rigid_shape(state, n, family):
    """The exact rigid-body mode (u_r, u_phi, u_z) at the nodes (None where there is none)."""
    f = state.solution.fields()
    rho, eta = f["rho"], f["eta"]
    one, zero = np.ones_like(rho), np.zeros_like(rho)
    return {(0, "antisymmetric"): (zero, zero, one),  # axial translation
            (0, "symmetric"): (zero, rho, zero),  # rotation about the axis
            (1, "symmetric"): (one, -one, zero),  # lateral translation
            (1, "antisymmetric"): (eta, -eta, -rho),  # tilt about a horizontal axis
            }.get((n, family))


def _shape_error(shape, exact):
    """max |shape - exact| with exact scaled to max |u| = 1, for either sign (a shape's sign
    is its largest entry's, which a tie leaves to rounding)."""
    exact = np.array(exact) / np.max(np.abs(exact))
    return min(np.max(np.abs(shape - exact)), np.max(np.abs(shape + exact)))


def test_free_torus_has_the_four_rigid_body_zeros_with_their_shapes(free):
    scene, st = free
    sets = _by(modes(st, control=scene))
    for (n, family), m in sets.items():
        elastic = m.omega2[1]
        exact = _rigid_shape(st, n, family)
        if exact is None:  # n = 2, 3: no rigid-body motion, the lowest is elastic (~1.5 and up)
            assert m.omega2[0] > 1.0
            continue
        # the criterion: |omega2| < 1e-8 of the first elastic one (measured 1e-11:
        # the rounding of K, whose entries are ~1e3)
        assert abs(m.omega2[0]) < 1e-8 * elastic, (n, family)
        assert elastic > 1.0
        # the discrete zero mode is the exact motion's interpolant (its nodal values): rounding
        assert _shape_error(m.shapes[0], exact) < 1e-7, (n, family)


@pytest.mark.parametrize("which", ["compliant", "rigid"])
def test_a_rim_keeps_only_the_axial_zeros(which, request):
    scene, st = request.getfixturevalue(which)
    sets = _by(modes(st, control=scene))
    for family in MODE_FAMILIES:
        m = sets[(0, family)]
        assert abs(m.omega2[0]) < 1e-8 * m.omega2[1]
        assert _shape_error(m.shapes[0], _rigid_shape(st, 0, family)) < 1e-7
    # the lateral translation and the tilt meet the rim: positive, far from any rounding zero
    # (the softest, the tilt on the compliant rim k = 20, is 3.8e-3 at P = 1)
    for family in MODE_FAMILIES:
        assert sets[(1, family)].omega2[0] > 1e-3


def test_a_rigid_rim_needs_its_contact_term_for_the_rotation(rigid):
    """The Rayleigh quotient of the rotation u_phi = rho with and without the term
    -sum mu_a u_phi^2 / rho_a: zero with it, the rim's reaction times rho^2 without."""
    scene, st = rigid
    mm = mode_matrices(st, 0, "symmetric", "torsion")
    rho = st.solution.fe_problem.space.point_values(st.solution.fe_u)[0]
    U = np.zeros(mm.basis.shape[0])
    U[1::3] = rho
    v = np.linalg.lstsq(mm.basis, U, rcond=None)[0]
    quotient = v @ mm.K @ v / (v @ mm.M @ v)
    mu = st.solution.multipliers()
    assert mu.sum() > 0.01  # the rim's reaction (sum of the nodal forces: 0.039 at P = 1)
    without = (v @ mm.K @ v + np.sum(mu * rho)) / (v @ mm.M @ v)
    assert abs(quotient) < 1e-10 * without


# -- the quadratic form against the 3-D energy -----------------------------------------------------
#: the trapezoidal rule over phi is exact for trigonometric polynomials of degree < 24: the
#: t^2 part of the energy has degree 2 n <= 6, its t^4 part 4 n <= 12
_NPHI = 24


def _energy_3d(state, U, n, family, t, gas=None, part=None):
    """The whole torus's energy / (4 pi) at x0 + t u, by direct evaluation (``part`` "rim":
    the compliant rim's energy alone), and the enclosed volume.

    The surface is built in 3-D from the state's fields and the perturbation at the FE's
    quadrature points (its upper half, and the lower half as the mirror image of the
    state with the family's parity of u); C from the tangent vectors, its principal stretches
    by the 2 x 2 eigenvalues, W of the state's law; V = -(1/3) oint x . (x_theta x x_phi)
    (that normal points inward); the compliant rim (k/2) <a - |x_perp|>_+^2 |x_theta x x_phi|;
    the rigid rim's Lagrangian term -sum mu_a (|x_perp| - a) at its contact nodes; phi by the
    trapezoidal rule. None of the second-variation formulas of fem_torus.fe.vibration is used.
    """
    fe = state.solution
    pb, u = fe.fe_problem, fe.fe_u
    quad, rimq = quadrature_points(pb, u)
    node_of, N = node_map(pb.space)
    r, law, P = pb.r, pb.material, fe.P
    phi = 2.0 * np.pi * np.arange(_NPHI) / _NPHI
    dphi = 2.0 * np.pi / _NPHI
    # u = (a cos n phi) e_r + (b sin n phi) e_phi + (d cos n phi) e_z; the torsion of n = 0 is
    # b e_phi (sin 0 read as 1)
    cn = np.cos(n * phi) if n else np.ones(_NPHI)
    sn = np.sin(n * phi) if n else np.ones(_NPHI)
    dcn, dsn = -n * np.sin(n * phi), n * np.cos(n * phi)

    def surface(q, lower):
        (a, da), (b, db), (d, dd) = q.values(node_of, U)
        rho, drho, eta, deta = q.rho, q.drho, q.eta, q.deta
        if lower:  # theta -> -theta: eta odd; u_r, u_phi even and u_z odd for "symmetric"
            drho, eta = -drho, -eta
            if family == "symmetric":
                da, db, d = -da, -db, -d
            else:
                a, b, dd = -a, -b, -dd
        col = [v[:, None] for v in (rho, drho, eta, deta, a, da, b, db, d, dd)]
        rho, drho, eta, deta, a, da, b, db, d, dd = col
        X, Y, Zc = rho + t * a * cn, t * b * sn, eta + t * d * cn  # in (e_r, e_phi, e_z) at phi
        x = np.stack([X, Y, Zc])
        x_t = np.stack([drho + t * da * cn, t * db * sn, deta + t * dd * cn])
        # d/dphi with de_r/dphi = e_phi, de_phi/dphi = -e_r
        x_p = np.stack([t * a * dcn - Y, X + t * b * dsn, t * d * dcn + 0.0 * X])
        return x, x_t, x_p

    membrane = volume = rim = 0.0
    for lower in (False, True):
        x, x_t, x_p = surface(quad, lower)
        A = quad.A[:, None]
        a1, a2 = x_t / r, x_p / A
        C11, C22, C12 = (a1 * a1).sum(0), (a2 * a2).sum(0), (a1 * a2).sum(0)
        mean, dev = 0.5 * (C11 + C22), np.sqrt(0.25 * (C11 - C22) ** 2 + C12**2)
        W = law.energy(np.sqrt(mean + dev), np.sqrt(mean - dev))
        membrane += np.sum(quad.w[:, None] * dphi * W * r * A)
        volume -= np.sum(quad.w[:, None] * dphi * (x * np.cross(x_t, x_p, axis=0)).sum(0)) / 3.0
        if rimq is not None:
            x, x_t, x_p = surface(rimq, lower)
            J = np.linalg.norm(np.cross(x_t, x_p, axis=0), axis=0)
            gap = np.maximum(pb.bound - np.hypot(x[0], x[1]), 0.0)
            rim += np.sum(rimq.w[:, None] * dphi * 0.5 * pb.k * gap**2 * J)
    if part == "rim":
        return rim / (4.0 * math.pi), volume
    E = (membrane + rim) / (4.0 * math.pi)
    if gas is None:
        E -= P * volume / (4.0 * math.pi)
    else:  # the isothermal gas's potential (P_a V - m P_a V0 ln V) / (4 pi), m of the state
        V0 = 2.0 * math.pi**2 * r**2
        m = (P + gas) * fe.volume() / (gas * V0)
        E += (gas * volume - m * gas * V0 * math.log(volume)) / (4.0 * math.pi)
    if fe.contact_set is not None and fe.contact_set.any():
        mu = fe.multipliers()
        rho_n = pb.space.point_values(u)[0]
        Un = U.reshape(N, 3)
        for sign in (1.0, -1.0 if family == "antisymmetric" else 1.0):
            m_perp = np.hypot(rho_n[:, None] + t * sign * Un[:, 0, None] * cn,
                              t * sign * Un[:, 1, None] * sn)
            E -= np.sum(mu[:, None] * (m_perp - pb.bound) * dphi) / (4.0 * math.pi)
    return E, volume


def _form_and_differences(st, n, family, part, control="pressure", gas=None, seed=1, only=None):
    """(f_n v^T K v, the extrapolated central difference of the 3-D energy) for a random v;
    ``only`` "rim": the compliant rim's part alone (K less the K of the state without rim)."""
    mm = mode_matrices(st, n, family, part, control=control, P_ambient=gas)
    K = mm.K
    if only == "rim":
        fe = st.solution
        bare = State(fe.fe_problem.like(k=None), fe.fe_u, fe.P)
        K = K - mode_matrices(bare, n, family, part).K
    v = np.random.default_rng(seed).standard_normal(K.shape[0])
    U = mm.basis @ v
    scale = np.max(np.abs(U))
    U, v = U / scale, v / scale
    f_n = 1.0 if n == 0 else 0.5  # the mean of cos^2 n phi (the matrices take it as 1)
    # steps t and t / 2 (max |u| = 1): the rim's energy has a kink in its second derivative
    # where the gap closes, which a point may cross within 2 t: a shorter step there
    t = 1e-4 if only == "rim" else 2e-4
    E = {h: _energy_3d(st, U, n, family, h * t, gas, only)[0] for h in (-2, -1, -0.5, 0, 0.5, 1, 2)}

    def second(s):  # the fourth-order central difference with step s t
        return (-E[-2 * s] + 16.0 * E[-s] - 30.0 * E[0] + 16.0 * E[s] - E[2 * s]) / (12.0 * (s * t) ** 2)

    # its leading error ~ t^4 removed by Richardson's extrapolation
    return f_n * (v @ K @ v), (16.0 * second(0.5) - second(1)) / 15.0


@pytest.mark.parametrize("which", ["free", "relaxed", "compliant", "rigid"])
def test_second_variation_is_the_3d_energys(which, request):
    """v^T K v = d^2/dt^2 Pi(x0 + t u) for random u of every (n, family, part).

    Fourth-order central differences with steps t = 2e-4 and t / 2 (max |u| = 1, random nodal
    values), extrapolated: truncation ~ (t |u'|)^6 and rounding ~ 1e-16 Pi / t^2, both below
    1e-8 of the form (measured: at most 7e-9, the rigid rim's state); a missing term or a
    wrong factor shows at 1e-4 or more.
    """
    _scene, st = request.getfixturevalue(which)
    if which == "relaxed":
        assert st.row()["relaxed"] == 1 and st.row()["n_wrinkled_regions"] == 1
    for n, family, part in PROBLEMS:
        form, fd = _form_and_differences(st, n, family, part)
        assert form == pytest.approx(fd, rel=1e-7), (n, family, part)


def test_compliant_rims_second_variation_alone(compliant):
    """The rim's part of K (a small part of the whole at P = 1: its gap is ~ 0.01) against
    the differences of the rim energy alone: each of its terms checked. The rim's energy is
    ~ 1e-4, its forms 1e-3 - 0.3: the rounding of the differences, 1e-16 Pi_rim / t^2, is up
    to 1e-8 of the smallest form (measured 8e-8): bound 1e-6."""
    _scene, st = compliant
    for n, family, part in PROBLEMS:
        form, fd = _form_and_differences(st, n, family, part, only="rim")
        assert abs(form) > 5e-4
        assert form == pytest.approx(fd, rel=1e-6), (n, family, part)


def test_the_3d_energy_is_the_static_one_at_the_state(compliant):
    """The check's surface at t = 0 is the state: V = the static volume (exact quadrature)."""
    _scene, st = compliant
    U = np.zeros(3 * st.solution.fe_problem.space.theta.size)
    _E, V = _energy_3d(st, U, 2, "symmetric", 0.0)
    assert V == pytest.approx(st.solution.volume(), rel=1e-13)


def test_gas_stiffness_is_the_isothermal_gas_potentials(free):
    """Under gas control the symmetric n = 0 form is the second variation of the membrane
    and the gas potential (P_a V - m P_a V0 ln V) / (4 pi) (formulation.md), 1e-7 as above."""
    _scene, st = free
    form, fd = _form_and_differences(st, 0, "symmetric", "plane", control="gas", gas=1.0)
    pressure, _ = _form_and_differences(st, 0, "symmetric", "plane")
    assert form == pytest.approx(fd, rel=1e-7)
    assert form > pressure  # the gas stiffens the volume change


# -- structure ----------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["free", "relaxed", "compliant", "rigid"])
def test_plane_block_of_n0_is_the_static_tangent(which, request):
    """The symmetric n = 0 meridional-plane K is the static Newton matrix (the same unknowns
    (rho, eta) per node, eta(0) = eta(pi) = 0, the rigid rim's contact rows removed) to
    rounding: the same quadrature (split rules included) and the same second derivatives."""
    _scene, st = request.getfixturevalue(which)
    fe = st.solution
    pb = fe.fe_problem
    sp = pb.space
    K_static = dense_band(pb.evaluate(fe.fe_u, fe.P).band, sp.kl, sp.ku, pb.n)
    if fe.contact_set is not None:
        keep = np.setdiff1d(np.arange(pb.n), np.sort(sp.rho_index)[fe.contact_set])
        K_static = K_static[np.ix_(keep, keep)]
    K = mode_matrices(st, 0, "symmetric", "plane").K
    assert K.shape == K_static.shape
    assert np.max(np.abs(K - K_static)) < 1e-13 * np.max(np.abs(K_static))


def test_matrices_are_symmetric_on_each_familys_space(free, rigid):
    """K is assembled with the pressure's bilinear form as it stands, B(u, v) - B(v, u) =
    (rho (U_z V_r - U_r V_z))': symmetric to rounding (exact Gauss rule) under the family's
    end conditions, not without them; M symmetric positive definite."""
    for _scene, st in (free, rigid):
        for n, family, part in PROBLEMS:
            mm = mode_matrices(st, n, family, part)
            scale = np.max(np.abs(mm.K))
            assert np.max(np.abs(mm.K - mm.K.T)) < 1e-13 * scale, (n, family, part)
            assert np.max(np.abs(mm.M - mm.M.T)) < 1e-15 * np.max(mm.M)  # summation order
            assert np.linalg.eigvalsh(mm.M)[0] > 0.0
        # without them the boundary term stays: K[U_r(0), U_z(0)] - K[U_z(0), U_r(0)] = P rho(0)
        # (at theta = pi P rho(pi) < P rho(0))
        bare = mode_matrices(st, 2, None).K
        rho0 = st.row()["rho0"]
        assert np.max(np.abs(bare - bare.T)) == pytest.approx(st.P * rho0, rel=1e-10)


def test_lanczos_agrees_with_the_dense_solve(compliant, rigid):
    """Shift-invert Lanczos on banded factors against scipy.linalg.eigh on the dense
    matrices: the same eigenvalues to 1e-10 of the largest (measured 4e-12) and the same
    shapes (up to sign, where an eigenvalue is simple)."""
    for scene, st in (compliant, rigid):
        a, b = modes(st, control=scene), modes(st, control=scene, method="dense")
        for x, y in zip(a, b, strict=True):
            assert (x.n, x.family) == (y.n, y.family)
            assert np.max(np.abs(x.omega2 - y.omega2)) < 1e-10 * np.max(np.abs(y.omega2))
            assert np.max(np.abs(x.shapes - y.shapes)) < 1e-7


def test_modesets_follow_the_contract(free):
    scene, st = free
    sets = modes(st, n=(3, 0), count=4, control=scene)
    assert [(m.n, m.family) for m in sets] == [(3, "symmetric"), (3, "antisymmetric"),
                                             (0, "symmetric"), (0, "antisymmetric")]
    theta = st.solution.fields()["theta"]
    for m in sets:
        assert isinstance(m, ModeSet)
        assert m.omega2.shape == (4,) and np.all(np.diff(m.omega2) >= 0.0)
        assert m.shapes.shape == (4, 3, theta.size)
        np.testing.assert_array_equal(m.theta, theta)
        assert np.allclose(np.max(np.abs(m.shapes), axis=(1, 2)), 1.0, rtol=0, atol=1e-15)
        if m.family == "symmetric":  # u_z = 0 at the equators
            assert np.all(m.shapes[:, 2, [0, -1]] == 0.0)
        else:
            assert np.all(m.shapes[:, :2, [0, -1]] == 0.0)
    # a path state and its solver state give the same modes
    assert np.array_equal(modes(st.solution, n=1)[0].omega2, modes(st, n=1)[0].omega2)


# -- the pressure maximum -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def neo_paths():
    out = {}
    for control in ("pressure", "volume"):
        scene = load_scene("free-neo-hookean", ["fe.elements=64", "output.at_P=[2.9]",
                                                "output.at_rho0=[]", "path.rho0_max=2.8",
                                                f"load.control={control}"])
        out[control] = scene, trace_path(scene)
    return out


def test_pressure_maximum_is_a_zero_of_the_symmetric_n0_family(neo_paths):
    """free-neo-hookean: at the located pressure maximum (P = 3.0010024) the static tangent is
    singular, so the symmetric n = 0 family has a second zero beside the rotation (|omega2|
    below 1e-8 of the first elastic one; measured 1e-12); it is positive before the maximum
    and negative after it. Volume control removes it (dV = 0): the lowest plane mode is
    then elastic; gas control (P_a = 1) too."""
    scene, res = neo_paths["pressure"]
    (lp,) = [s for s in res.states if s.kind == "limit_point"]
    assert lp.P == pytest.approx(3.0010024, abs=1e-7)
    w = modes(lp, n=0, control=scene)[0].omega2
    assert abs(w[0]) < 1e-8 * w[2] and abs(w[1]) < 1e-8 * w[2]
    lowest = {}  # the symmetric n = 0 plane problem's lowest omega2 near the maximum
    for s in res.states:
        if s.P > 2.5 and s.kind != "limit_point":
            mm = mode_matrices(s, 0, "symmetric", "plane")
            lowest[s.row()["rho0"]] = scipy.linalg.eigh(0.5 * (mm.K + mm.K.T), mm.M,
                                                        eigvals_only=True, subset_by_index=[0, 0])[0]
    rho0 = lp.row()["rho0"]
    before = [w for r0, w in lowest.items() if r0 < rho0]
    after = [w for r0, w in lowest.items() if r0 > rho0]
    assert before and after and min(before) > 0.0 and max(after) < 0.0

    vscene, vres = neo_paths["volume"]
    (pm,) = [s for s in vres.states if s.kind == "pressure_maximum"]
    assert pm.P == pytest.approx(lp.P, abs=1e-8)
    sym = modes(pm, n=0, control=vscene)[0]
    assert abs(sym.omega2[0]) < 1e-8 * sym.omega2[1]  # the rotation remains
    assert sym.omega2[1] > 1.0  # the plane mode is elastic (6.79)
    gas = modes(pm, n=0, control="gas", P_ambient=1.0)[0]
    assert gas.omega2[1] > 1.0
    # the Lanczos solves with the constraint (bordered) and the gas (Sherman-Morrison) against
    # the dense ones (the constraint eliminated, the rank-one term added): 1e-10
    for mine, control in ((sym, vscene), (gas, "gas")):
        dense = modes(pm, n=0, control=control, P_ambient=1.0, method="dense")[0]
        assert np.max(np.abs(mine.omega2 - dense.omega2)) < 1e-10 * np.max(dense.omega2)


# -- convergence --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-free-C0.3",
                                  pytest.param("paper-rigid-C0.3", marks=pytest.mark.slow)])
def test_omega2_converges_at_order_four(name):
    """P2 on 64, 128, 256 elements at P = 1: the elastic omega^2 converge like h^4
    (eigenvalues at twice the energy-norm order 2): measured orders 3.95 - 4.05, except two
    modes of n = 3 not yet in the asymptotic range (free: 3.50, 3.80; from 32 to 512
    elements 3.19, 3.50, 3.91); bounds 3.4 - 4.3, the median within 0.1 of 4. The compliant
    rim's junction inside an element makes its orders erratic (not checked)."""
    W = {}
    for E in (64, 128, 256):
        scene, st = _state(name, E, 1.0, "path.P_max=1.5")
        W[E] = np.array([m.omega2 for m in modes(st, count=4, control=scene)])
    elastic = np.abs(W[256]) > 1e-6  # the rigid-body zeros have no order
    d1, d2 = np.abs(W[64] - W[128])[elastic], np.abs(W[128] - W[256])[elastic]
    order = np.log2(d1 / d2)
    assert np.all((order > 3.4) & (order < 4.3)), order
    assert abs(np.median(order) - 4.0) < 0.1
    assert np.max(d2 / np.abs(W[256][elastic])) < 5e-6


# -- the law's moduli ---------------------------------------------------------------------------
@pytest.mark.parametrize("law", [MooneyRivlin(0.3), NeoHookean(), Yeoh(1.0, -0.05, 0.01), Gent(2.0, 97.2),
                                 Ogden([1.3, 0.0024, -0.02], [1.3, 5.0, -2.0])])
def test_shear_modulus_takes_its_equal_stretch_limit(law):
    """(W_c1 - W_c2) / (c1 - c2) at c1 = c2 is (W_c1c1 + W_c2c2) / 2 - W_c1c2: the cubic
    through the quotient at lam1 = lam2 (1 + d), d = 2e-4 .. 2e-3, continued to d = 0,
    meets it to 1e-8 (the fit's truncation ~ d^4 ~ 1e-11, the quotient's rounding 1e-16 / d
    amplified by the extrapolation). At the switch (c1 - c2 = 1e-5 (c1 + c2), d = 1e-5) the
    two branches meet to their errors there, O(d^2) and 1e-16 / d: 1e-8."""
    lam2 = 1.7
    d = np.linspace(2e-4, 2e-3, 8)
    shear = stress_moduli(law, lam2 * (1.0 + d), np.full_like(d, lam2))[5]
    extrapolated = np.polyval(np.polyfit(d, shear, 3), 0.0)
    limit = stress_moduli(law, np.array([lam2]), np.array([lam2]))[5][0]
    assert np.isfinite(limit)
    assert limit == pytest.approx(extrapolated, rel=1e-8)
    below, above = stress_moduli(law, lam2 * (1.0 + np.array([0.9999e-5, 1.0001e-5])),
                                 np.full(2, lam2))[5]
    assert below == pytest.approx(above, rel=1e-8)
