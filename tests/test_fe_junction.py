"""The rigid rim with a moving junction vertex (``fe.contact = "moving-node"``, fe/junction.py).

* the Newton matrix of the extended system (theta_c in the junction's rho slot, the junction
  row G = free-side reaction) against central finite differences of the residual, and the
  complex-step element derivatives against finite differences;
* the passing of the junction to a neighbouring vertex (the contact set follows the iterate,
  with hysteresis);
* the contact semantics on converged states: no penetration at any quadrature point,
  contact forces >= 0, no point force of the free side at the junction, rho'(theta_c) = 0;
* accuracy against the shooting reference on 128 P2 elements and fitted convergence orders
  (slow).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from newton_checks import central_differences, dense_newton_matrix

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.junction import MovingJunction, local_residual, moved_space
from fem_torus.fe.path import build_problem

TO_P4 = ["path.P_max=4.0", "path.stop_at_wrinkling=false"]
COMPARED = ("rho0", "rho_pi", "eta_max", "l1_0", "l2_0", "l1_pi", "l2_pi", "T1_0", "T2_0",
            "T1_pi", "T2_pi", "T1_min", "T2_min", "l2_min", "contact_angle", "contact_length")


def _at_P(states, values=(1.0, 2.0, 3.0, 4.0)):
    rows = [s.row() for s in states if s.requested]
    return [min(rows, key=lambda r, v=v: abs(r["P"] - v)) for v in values]


def _state(order, n=24, P=2.0, grading=-1):
    scene = load_scene("paper-rigid-C0.3", [f"fe.order={order}", f"fe.elements={n}",
                                            f"fe.grading={grading}", "path.P_max=3.0",
                                            f"output.at_P=[{P}]"])
    res = trace_path(scene)
    assert res.completed, res.reason
    st = next(s for s in res.states if s.requested)
    _, system = build_problem(scene)
    system.rim.active = st.solution.active
    return system, np.append(st.solution.u, st.P)


@pytest.mark.parametrize("order", [1, 2])
def test_newton_matrix_matches_finite_differences(order):
    system, x = _state(order)
    mj = system.rim
    assert isinstance(mj, MovingJunction)
    n = system.n
    rng = np.random.default_rng(3)
    # a generic point near the solution (theta_c moved too), the arc-length row active
    x = x + 1e-3 * rng.standard_normal(x.size) * (np.abs(x) + 0.1)
    lo, hi = mj.window()
    x[mj.slot] = lo + 0.6 * (hi - lo)
    t = rng.standard_normal(n + 1)
    system.constrain_arc(t / system.wnorm(t), x, 0.01)
    F, J = system.evaluate(x)
    A = dense_newton_matrix(J, n)
    fd = central_differences(system, x)
    # central differences: truncation ~ e^2 |F'''|, rounding ~ 1e-16 |F| / e
    scale = np.max(np.abs(A))
    assert np.max(np.abs(A - fd)) <= 2e-7 * scale, np.unravel_index(np.argmax(np.abs(A - fd)),
                                                                       A.shape)
    # the junction's own terms are not trivially zero
    assert abs(A[mj.slot, mj.slot]) > 1e-5 * scale
    assert np.count_nonzero(A[:, mj.slot]) >= 3


def test_complex_step_element_derivatives_match_finite_differences():
    system, x = _state(2)
    mj = system.rim
    pb, u_eff, theta_c = mj.moved(system.problem, x[:-1])
    terms = mj.junction_terms(pb, u_eff, x[-1])
    sp = pb.space

    def element_residual(e, t, dv=None):
        ue = np.append(u_eff, 0.0)
        rows = np.concatenate([sp.e_rho[e], sp.e_eta[e]])
        vals = ue[rows].astype(complex)
        if dv is not None:
            vals = vals + dv
        x0 = sp.x0[e] if e == mj.J - 1 else t
        x1 = t if e == mj.J - 1 else sp.x1[e]
        return local_residual(sp, pb.r, pb.material, vals[None, :], np.array([x0], complex),
                              np.array([x1 - x0], complex), x[-1])[0].real

    e = 1e-6
    for elem, key in ((mj.J - 1, "dR_m"), (mj.J, "dR_p")):
        fd = (element_residual(elem, theta_c + e) - element_residual(elem, theta_c - e)) / (2 * e)
        assert np.allclose(terms[key], fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(fd)))
    # the junction row in the local DOFs of the free-side element
    for a in range(2 * sp.na):
        dv = np.zeros(2 * sp.na)
        dv[a] = e
        fd = (element_residual(mj.J - 1, theta_c, dv)[1]
              - element_residual(mj.J - 1, theta_c, -dv)[1]) / (2 * e)
        assert terms["dG"][a] == pytest.approx(fd, rel=1e-6, abs=1e-7)
    # G itself is the free-side element's residual at its right vertex
    assert terms["G"] == pytest.approx(element_residual(mj.J - 1, theta_c)[1], abs=1e-14)
    # the moved mesh is the base mesh with one vertex at theta_c
    ms = moved_space(system.problem.space, mj.J, theta_c)
    assert ms.x1[mj.J - 1] == theta_c == ms.x0[mj.J]
    assert np.allclose(ms.wq.sum(), math.pi, rtol=0, atol=1e-13)


def test_junction_passes_to_a_neighbour_and_back_without_cycling():
    # uniform mesh: the push below (0.9 of an element, far beyond any Newton step) and the way
    # back are then the same distance on both sides of the vertex
    system, x = _state(2, n=32, grading=0)
    mj = system.rim
    pb = system.problem
    J0 = mj.J
    u = x[:-1].copy()
    theta0 = float(u[mj.slot])
    # theta_c pushed toward the free side by 0.9 of an element: the junction passes to J - 1
    h = mj.vertices[J0] - mj.vertices[J0 - 1]
    u[mj.slot] = mj.vertices[J0] - 0.9 * h
    assert mj.update(pb, u) and mj.J == J0 - 1
    assert u[mj.slot] == pytest.approx(mj.vertices[J0] - 0.9 * h)
    # the fields are carried over: rho on the rim from the new junction on
    act = mj.dofs[mj.active]
    assert np.all(u[act[1:]] == mj.bound)
    assert not mj.update(pb, u)  # inside the new band: no change (no cycling)
    # and back: theta_c at its converged value, the Newton solve finds the same solution
    u[mj.slot] = theta0
    mj.update(pb, u)
    assert mj.J == J0
    system.constrain_P(x[-1])
    from fem_torus.fe.newton import newton

    res = newton(system, np.append(u, x[-1]), tol=1e-10)
    assert res.converged
    assert mj.J == J0
    assert res.x[mj.slot] == pytest.approx(theta0, abs=1e-10)


@pytest.mark.parametrize("order", [1, 2])
def test_converged_states_keep_the_contact_conditions(order):
    res = trace_path(load_scene("paper-rigid-C0.3", [f"fe.order={order}", "fe.elements=48"]))
    assert res.completed, res.reason
    bound = 0.5
    for st in res.states[1:]:
        pb, u = st.solution.fe_problem, st.solution.fe_u
        sp = pb.space
        y = sp.qp_values(u)
        # no penetration at any quadrature point (free side: >= 1 - r; contact side: on it)
        assert y[0].min() >= bound - 1e-12
        f = st.fields()
        assert np.all(f["rho"][st.solution.active] == bound)
        mu = st.solution.multipliers()
        assert mu.min() >= 0.0 and np.all(mu[~st.solution.active] == 0.0)
        theta_c = st.solution.junction_theta
        assert st.row()["contact_angle"] == pytest.approx(math.pi - theta_c, abs=1e-15)
        # no point force of the free side at the junction (G = 0 to the Newton tolerance:
        # the flux dL/drho' = A W_1 rho'/s, i.e. rho'(theta_c-) = 0 in the flux sense) ...
        mj = st.solution.problem.rim
        mj.J = mj.junction_of(st.solution.active)
        G = mj.junction_terms(pb, u, st.P)["G"]
        assert abs(G) < 1e-9 * (1.0 + st.P)
        # ... while the FE field's own derivative there is O(h^p) (measured 0.17 for P1 and
        # 0.011 for P2 on 48 elements, a quarter of that on 96 for P2)
        drho = sp.eval_at(u, np.array([theta_c - 1e-12]))[2][0]
        assert abs(drho) < (0.3 if order == 1 else 0.02)
    angles = [s.row()["contact_angle"] for s in res.states[1:]]
    assert angles[0] > 0.0 and angles[-1] > 5 * angles[0]


@pytest.fixture(scope="module")
def shooting():
    import shooting_ref

    out = {}
    for name in ("paper-rigid-C0.3", "paper-rigid-C0.5"):
        ref = shooting_ref.trace_path(load_scene(name, TO_P4))
        assert ref.completed
        out[name] = _at_P(ref.states)
    return out


# 128 P2 elements (the default mesh, graded toward the rim), every compared path.csv quantity
# against shooting (rtol 1e-12), relative with compare.py's floors: the target 1e-6.
# Measured: C2 = 0.3 largest 3.6e-7, C2 = 0.5 5.0e-7 (both the contact angle and length at
# P = 1), contact angle within 3.9e-8 rad. The uniform mesh (fe.grading = 0) gives 7.9e-7 and
# 1.06e-6.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-rigid-C0.3", "paper-rigid-C0.5"])
def test_rigid_rim_128_p2_against_shooting(shooting, name):
    fe = trace_path(load_scene(name, TO_P4))
    assert fe.completed
    assert fe.states[-1].solution.fe_problem.space.n_elements == 128
    for f, r in zip(_at_P(fe.states), shooting[name], strict=True):
        assert abs(f["contact_angle"] - r["contact_angle"]) < 1e-6  # radians
        for q in COMPARED:
            floor = 1e-12 if q[0] in "rel" else 1e-8
            rel = abs(f[q] - r[q]) / max(abs(r[q]), floor)
            assert rel < 1e-6, (q, f["P"], rel)


def _errors(name, ref_rows, order, meshes, quantities):
    errs = {q: [] for q in quantities}
    for n in meshes:
        fe = trace_path(load_scene(name, [*TO_P4, f"fe.order={order}", f"fe.elements={n}"]))
        assert fe.completed, fe.reason
        for q in quantities:
            errs[q].append(max(abs(f[q] - r[q])
                               for f, r in zip(_at_P(fe.states), ref_rows, strict=True)))
    h = math.pi / np.asarray(meshes)
    return {q: np.polyfit(np.log(h), np.log(e), 1)[0] for q, e in errs.items()}, errs


# Fitted orders (np.polyfit of log error on log h, largest error over P = 1, 2, 3, 4).
# Measured: see the README's convergence section.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-rigid-C0.3", "paper-rigid-C0.5"])
@pytest.mark.parametrize("order, meshes, expected, angle_rate",
                         [(1, (32, 64, 128, 256), 2.0, 1.8), (2, (16, 32, 64, 128), 4.0, 3.0)])
def test_rigid_rim_orders(shooting, name, order, meshes, expected, angle_rate):
    quantities = ("rho0", "l1_0", "l2_0", "l1_pi", "T1_0", "T2_0", "T1_pi", "T2_pi",
                  "contact_angle")
    rates, errs = _errors(name, shooting[name], order, meshes, quantities)
    assert rates["contact_angle"] >= angle_rate, errs["contact_angle"]
    for q in quantities[:-1]:
        assert rates[q] >= expected - 0.3, (q, rates[q], errs[q])
