"""Tension-field check (fem_torus.wrinkling) and its columns/fields in the output files."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from fem_torus.output import PathWriter
from fem_torus.pipeline import ResultStage
from fem_torus.results import unstack
from fem_torus.scene import load_scene
from fem_torus.wrinkling import (
    SLACK,
    TAUT,
    WRINKLED_CIRCUMFERENTIAL,
    WRINKLED_MERIDIONAL,
    annotate,
    classify,
    margins,
    stress_resultants,
    zero_stress_boundaries,
)

C2_VALUES = [0.0, 0.3, 0.5, 2.0]


def resultants(lam1, lam2, C2):
    """T1, T2 written out again from the README's model (independent of the module under test)."""
    T1 = 2 * (lam1 / lam2 - 1 / (lam1**3 * lam2**3)) * (1 + C2 * lam2**2)
    T2 = 2 * (lam2 / lam1 - 1 / (lam1**3 * lam2**3)) * (1 + C2 * lam1**2)
    return T1, T2


# --------------------------------------------------------------------------------------------
# classification of stretch pairs
# --------------------------------------------------------------------------------------------

# relative offset from a boundary: far above round-off (1e-16) of the log-stretch margins,
# small enough that the pair is a "hand-made" neighbour of the boundary point
DELTA = 1e-6


@pytest.mark.parametrize("C2", C2_VALUES)
@pytest.mark.parametrize("lam1", [1.2, 2.0, 4.0, 10.0])
def test_both_sides_of_T2_boundary(C2, lam1):
    on = lam1**-0.5  # lam2 on T2 = 0; T1 > 0 there since lam1 > 1
    lam2 = np.array([on * (1 + DELTA), on * (1 - DELTA), on * 0.9, on * 1.1])
    codes = classify(np.full(4, lam1), lam2, law=C2)
    assert codes.tolist() == [TAUT, WRINKLED_MERIDIONAL, WRINKLED_MERIDIONAL, TAUT]


@pytest.mark.parametrize("C2", C2_VALUES)
@pytest.mark.parametrize("lam2", [1.2, 2.0, 4.0, 10.0])
def test_both_sides_of_T1_boundary(C2, lam2):
    on = lam2**-0.5  # lam1 on T1 = 0; T2 > 0 there since lam2 > 1
    lam1 = np.array([on * (1 + DELTA), on * (1 - DELTA), on * 0.9, on * 1.1])
    codes = classify(lam1, np.full(4, lam2), law=C2)
    assert codes.tolist() == [TAUT, WRINKLED_CIRCUMFERENTIAL, WRINKLED_CIRCUMFERENTIAL, TAUT]


@pytest.mark.parametrize("C2", C2_VALUES)
def test_slack_and_corner(C2):
    # equibiaxial contraction: both resultants negative; the corner lam1 = lam2 = 1 (stress
    # free) has both exactly zero, which counts as slack (T <= 0)
    lam = np.array([0.5, 0.9, 1.0 - DELTA, 1.0])
    assert classify(lam, lam, law=C2).tolist() == [SLACK] * 4
    # just outside the corner, equibiaxially stretched: taut
    assert classify([1 + DELTA], [1 + DELTA], law=C2).tolist() == [TAUT]


@pytest.mark.parametrize("C2", C2_VALUES)
def test_codes_agree_with_resultant_signs(C2):
    rng = np.random.default_rng(7)
    lam1 = np.exp(rng.uniform(np.log(0.3), np.log(12.0), 20000))
    lam2 = np.exp(rng.uniform(np.log(0.3), np.log(4.0), 20000))
    T1, T2 = resultants(lam1, lam2, C2)
    m1, m2 = margins(lam1, lam2)
    # keep pairs clearly off a boundary: within ~1e-9 the sign of the resultant computed by
    # the formula is decided by round-off, not by the criterion
    clear = (np.abs(m1) > 1e-9) & (np.abs(m2) > 1e-9)
    assert clear.sum() > 19000
    expected = (T2 <= 0).astype(int) + 2 * (T1 <= 0).astype(int)
    codes = classify(lam1, lam2, law=C2)
    np.testing.assert_array_equal(codes[clear], expected[clear])
    # the sample covers all four states, so the comparison above means something
    assert set(np.unique(codes[clear])) == {0, 1, 2, 3}
    # the module's own resultants are the formulas of the README's model (round-off level)
    S1, S2 = stress_resultants(lam1, lam2, C2)
    np.testing.assert_allclose(S1, T1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(S2, T2, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("C2", C2_VALUES)
def test_resultants_vanish_on_the_boundaries(C2):
    lam = np.linspace(0.4, 12.0, 200)
    (a1, a2), (b1, b2) = zero_stress_boundaries(lam)
    _, T2 = resultants(a1, a2, C2)
    T1, _ = resultants(b1, b2, C2)
    # both terms of each resultant are O(lam^2 (1 + C2 lam^2)) <= ~1e5 here; their difference
    # vanishes up to round-off of that size
    scale = 2 * (1 + C2 * lam**2) * (lam + lam**-1.5) ** 2
    assert np.max(np.abs(T2) / scale) < 1e-14
    assert np.max(np.abs(T1) / scale) < 1e-14


def test_margin_is_log_ratio_and_distance_to_nearest_boundary():
    # m2 = ln(lam2 / lam1^(-1/2)): 3 % above the boundary gives ln 1.03
    m1, m2 = margins([4.0], [1.03 * 0.5])
    assert abs(m2[0] - np.log(1.03)) < 1e-14  # round-off of two logs
    assert abs(m1[0] - (np.log(4.0) + 0.5 * np.log(0.515))) < 1e-14
    # min(m1, m2) / (sqrt(5)/2) = distance, in (ln lam1, ln lam2), from a taut point to the
    # nearest point of either boundary; compared with a brute-force search over a fine sample
    # of both boundary curves (sample spacing 1e-4 in log-stretch -> distance error < 1e-8)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 2.0, 40)
    y = rng.uniform(-0.5, 1.0, 40)
    m1, m2 = margins(np.exp(x), np.exp(y))
    taut = (m1 > 0) & (m2 > 0)
    assert taut.sum() > 10
    s = np.arange(-6.0, 6.0, 1e-4)
    bx = np.r_[s, -0.5 * s]  # T2 = 0: y = -x/2 ; T1 = 0: x = -y/2
    by = np.r_[-0.5 * s, s]
    for xi, yi, d in zip(x[taut], y[taut], np.minimum(m1, m2)[taut], strict=True):
        brute = np.min(np.hypot(bx - xi, by - yi))
        assert abs(d / (np.sqrt(5) / 2) - brute) < 1e-8


def test_bad_input():
    with pytest.raises(ValueError, match="C2"):
        classify([1.0], [1.0], law=-0.1)
    with pytest.raises(ValueError, match="> 0"):
        classify([1.0, 0.0], [1.0, 1.0], law=0.3)
    with pytest.raises(ValueError, match="> 0"):
        margins([np.nan], [1.0])
    with pytest.raises(ValueError, match="shape"):
        classify([1.0, 2.0], [1.0], law=0.3)


# --------------------------------------------------------------------------------------------
# annotation of states
# --------------------------------------------------------------------------------------------

# stretch pairs with known codes: taut, wrinkled-meridional (T2 < 0), wrinkled-circumferential
# (T1 < 0), slack
PAIRS = {TAUT: (2.0, 1.0), WRINKLED_MERIDIONAL: (4.0, 0.4),
         WRINKLED_CIRCUMFERENTIAL: (0.4, 4.0), SLACK: (0.8, 0.8)}


def fe_like_fields(qp_codes, order=2):
    """A P-``order`` state with 3 quadrature points per element and prescribed qp codes."""
    qp_codes = np.asarray(qp_codes).reshape(-1, 3)
    n_el = qp_codes.shape[0]
    vertices = np.linspace(0, np.pi, n_el + 1) ** 1.3 / np.pi**0.3  # graded mesh
    nodes = np.concatenate([np.linspace(a, b, order + 1)[:-1] for a, b in
                            zip(vertices[:-1], vertices[1:], strict=True)] + [[np.pi]])
    gauss = np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
    mid, half = (vertices[1:] + vertices[:-1]) / 2, (vertices[1:] - vertices[:-1]) / 2
    theta_q = (mid[:, None] + half[:, None] * gauss).ravel()
    lam1_q = np.array([PAIRS[c][0] for c in qp_codes.ravel()])
    lam2_q = np.array([PAIRS[c][1] for c in qp_codes.ravel()])
    ones = np.ones_like(nodes)
    return {"theta": nodes, "lam1": 2 * ones, "lam2": ones, "theta_q": theta_q,
            "lam1_q": lam1_q, "lam2_q": lam2_q}


@pytest.mark.parametrize("order", [1, 2, 3])
def test_annotate_fe_state(order):
    qp = [[0, 0, 0], [0, 1, 0], [1, 1, 1], [2, 0, 0], [1, 2, 0], [3, 0, 0], [0, 0, 0]]
    fields = fe_like_fields(qp, order)
    check = annotate(fields, law=0.3, order=order)
    assert check.on_quadrature
    np.testing.assert_array_equal(check.points.code, np.ravel(qp))
    # element summary = OR of the qp codes: taut only if all taut, both directions -> slack
    np.testing.assert_array_equal(check.element_code, [0, 1, 1, 2, 3, 3, 0])
    m = np.minimum(*margins(fields["lam1_q"], fields["lam2_q"])).reshape(-1, 3).min(axis=1)
    np.testing.assert_array_equal(check.element_margin, m)
    assert check.n_wrinkled == 7 and check.n_slack == 1
    row = check.row()
    assert row["n_wrinkled"] == 7 and row["n_slack"] == 1
    # the smallest margin is at the slack point (0.8, 0.8): 1.5 ln 0.8
    assert row["wrinkle_margin_min"] == pytest.approx(1.5 * np.log(0.8), rel=1e-14)
    assert row["wrinkle_theta"] == fields["theta_q"][15]
    assert (row["wrinkle_l1"], row["wrinkle_l2"]) == (0.8, 0.8)
    out = check.fields()
    assert out["wrinkle"].shape == fields["theta"].shape  # node-length: VTK point data
    assert out["wrinkle_q"].shape == fields["theta_q"].shape
    assert out["wrinkle_e"].shape == (7,)
    assert np.issubdtype(out["wrinkle"].dtype, np.integer)
    np.testing.assert_array_equal(out["wrinkle"], 0)  # nodes at (2, 1): taut


def test_state_minimum_includes_the_nodes():
    # all quadrature points taut; the node at the inner equator just past T2 = 0 (as an FE
    # state right at the onset, whose extremes T1_min, T2_min include the nodes)
    fields = fe_like_fields([[0, 0, 0]] * 4, order=2)
    fields["lam1"][-1] = 9.0
    fields["lam2"][-1] = 9.0**-0.5 * np.exp(-1e-3)  # m2 = -1e-3 exactly (up to round-off)
    check = annotate(fields, law=0.3, order=2)
    assert check.n_wrinkled == 0 and check.n_slack == 0  # counts: quadrature points
    row = check.row()
    assert row["wrinkle_margin_min"] == pytest.approx(-1e-3, rel=1e-10)  # log round-off
    assert row["wrinkle_theta"] == np.pi and row["wrinkle_l1"] == 9.0
    assert check.fields()["wrinkle"][-1] == WRINKLED_MERIDIONAL


def test_annotate_meridian_state_and_unknown_layout():
    theta = np.linspace(0, np.pi, 9)
    lam1 = np.array([2.0, 2.0, 2.0, 4.0, 4.0, 0.4, 0.8, 2.0, 2.0])
    lam2 = np.array([1.0, 1.0, 1.0, 0.4, 0.4, 4.0, 0.8, 1.0, 1.0])
    check = annotate({"theta": theta, "lam1": lam1, "lam2": lam2}, law=0.0)
    assert not check.on_quadrature and check.element_code is None
    np.testing.assert_array_equal(check.points.code, [0, 0, 0, 1, 1, 2, 3, 0, 0])
    assert set(check.fields()) == {"wrinkle", "wrinkle_margin"}
    assert check.theta_min == theta[6] and check.margin_min == pytest.approx(1.5 * np.log(0.8))
    # qp fields but a node count that does not fit the order: no element summary
    fields = fe_like_fields([[0, 0, 0], [1, 0, 0]], order=2)
    check = annotate(fields, law=0.3, order=3)
    assert check.on_quadrature and check.element_code is None and check.n_wrinkled == 1


# --------------------------------------------------------------------------------------------
# PathWriter: every state of every solver gets the check
# --------------------------------------------------------------------------------------------


class SyntheticState:
    """An inflation-like family of sections, rho = s + A cos(theta), eta = B sin(theta).

    The inner equator is pulled inward (lam2(pi) = 1 - 0.2 t) while the section grows
    (lam1(pi) = 1 + 0.5 t), so T2 at theta = pi vanishes at the root of
    (1 - 0.2 t)^2 (1 + 0.5 t) = 1 and is negative after it.
    """

    def __init__(self, step, t, r=0.5, C2=0.3, fe=False, n=41):
        self.step, self.t, self.r, self.C2, self.fe, self.n = step, t, r, C2, fe, n
        self.P = 5.0 * t
        self.requested = step % 4 == 0

    def _shape(self, theta):
        r, t = self.r, self.t
        rho0, rho_pi = (1 + r) * (1 + t), (1 - r) * (1 - 0.2 * t)
        s, A, B = (rho0 + rho_pi) / 2, (rho0 - rho_pi) / 2, r * (1 + 0.5 * t)
        rho = s + A * np.cos(theta)
        lam1 = np.hypot(A * np.sin(theta), B * np.cos(theta)) / r
        return rho, B * np.sin(theta), lam1, rho / (1 + r * np.cos(theta))

    def fields(self):
        theta = np.linspace(0, np.pi, self.n)
        rho, eta, lam1, lam2 = self._shape(theta)
        T1, T2 = resultants(lam1, lam2, self.C2)
        f = {"theta": theta, "rho": rho, "eta": eta, "lam1": lam1, "lam2": lam2, "T1": T1,
             "T2": T2, "sigma_n": np.zeros_like(theta)}
        if self.fe:  # P2 elements: vertices theta[::2], 3 Gauss points each
            v = theta[::2]
            g = np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
            tq = ((v[1:] + v[:-1])[:, None] / 2 + (v[1:] - v[:-1])[:, None] / 2 * g).ravel()
            _, _, l1, l2 = self._shape(tq)
            T1q, T2q = resultants(l1, l2, self.C2)
            f.update(theta_q=tq, lam1_q=l1, lam2_q=l2, T1_q=T1q, T2_q=T2q)
        return f

    def row(self):
        f = self.fields()
        T1, T2 = (f["T1_q"], f["T2_q"]) if self.fe else (f["T1"], f["T2"])
        # row extremes as the FE solver takes them: over the quadrature points and the nodes
        T1_min, T2_min = min(T1.min(), f["T1"].min()), min(T2.min(), f["T2"].min())
        row = {"step": self.step, "P": self.P, "rho0": f["rho"][0], "rho_pi": f["rho"][-1],
               "eta_max": f["eta"].max(), "l1_0": f["lam1"][0], "l2_0": f["lam2"][0],
               "l1_pi": f["lam1"][-1], "l2_pi": f["lam2"][-1], "T1_0": f["T1"][0],
               "T2_0": f["T2"][0], "T1_pi": f["T1"][-1], "T2_pi": f["T2"][-1],
               "T1_min": T1_min, "T2_min": T2_min, "l2_min": f["lam2"].min(),
               "contact_angle": 0.0, "contact_length": 0.0, "requested": self.requested}
        # the counts as a solver would compute them from its own resultants
        row["_n_wrinkled"] = int(np.sum((T1 > 0) != (T2 > 0)))
        row["_n_slack"] = int(np.sum((T1 <= 0) & (T2 <= 0)))
        return row


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("fe", [False, True], ids=["meridian", "fe"])
def test_path_writer_adds_counts_and_fields(tmp_path, fe):
    scene = load_scene("paper-compliant-k20-C0.3")
    ts = np.linspace(0.0, 1.0, 21)
    with PathWriter(tmp_path, scene, save="requested") as writer:
        stage = ResultStage(scene, writer.add_state, writer.add_event)
        for step, t in enumerate(ts):
            stage.state(SyntheticState(step, t, C2=scene.material.C2, fe=fe))
    rows = read_csv(tmp_path / "path.csv")
    assert len(rows) == ts.size
    for row in rows[1:]:  # step 0 is stress free: every point slack, checked below
        assert int(row["n_wrinkled"]) == int(row["_n_wrinkled"])
        assert int(row["n_slack"]) == int(row["_n_slack"])
        # the smallest margin is <= 0 exactly when some resultant is <= 0
        assert (float(row["wrinkle_margin_min"]) <= 0) == (
            min(float(row["T1_min"]), float(row["T2_min"])) <= 0)
    n_points = 60 if fe else 41
    assert int(rows[0]["n_slack"]) + int(rows[0]["n_wrinkled"]) == n_points
    # the onset of this family is at the root of (1 - 0.2 t)^2 (1 + 0.5 t) = 1 at theta = pi
    t_onset = next(t for t in np.linspace(0.01, 1, 100000)
                   if (1 - 0.2 * t) ** 2 * (1 + 0.5 * t) < 1)
    first = next(int(r["step"]) for r in rows[1:] if int(r["n_wrinkled"]) > 0)
    assert ts[first - 1] < t_onset <= ts[first]
    assert float(rows[-1]["wrinkle_theta"]) > np.pi * 0.95  # at the inner equator
    with np.load(tmp_path / "states.npz") as npz:
        saved = npz["step"].tolist()
        assert saved == [0, 4, 8, 12, 16, 20]
        assert npz["wrinkle"].shape == (len(saved), 41)
        assert np.issubdtype(npz["wrinkle"].dtype, np.integer)
        last = SyntheticState(20, 1.0, C2=scene.material.C2, fe=fe).fields()
        np.testing.assert_array_equal(npz["wrinkle"][-1], classify(last["lam1"], last["lam2"],
                                                                   law=0.3))
        if fe:
            assert npz["wrinkle_q"].shape == (len(saved), 60)
            assert npz["wrinkle_e"].shape == (len(saved), 20)
            # the last element touches the inner equator, where the membrane has wrinkled
            assert npz["wrinkle_e"][-1, -1] == WRINKLED_MERIDIONAL
        else:
            assert "wrinkle_q" not in npz.files


# --------------------------------------------------------------------------------------------
# the real solvers: onset agreement and the paper's findings (README, "Where this differs")
# --------------------------------------------------------------------------------------------

COMPLIANT = ["paper-compliant-k20-C0.3", "paper-compliant-k20-C0.5"]


def onsets(result):
    return [e for e in result.events if e["kind"] == "wrinkling_onset"]


def solve(tmp_path, scene, *sets):
    """``fem-torus solve`` (FE, P2, 128 elements) into ``tmp_path``: path rows and events."""
    from fem_torus.cli import main

    args = ["solve", scene, "--out", str(tmp_path)]
    for item in sets:
        args += ["--set", item]
    assert main(args) == 0
    return read_csv(tmp_path / "path.csv"), read_csv(tmp_path / "events.csv")


@pytest.mark.parametrize("name", [pytest.param(c, marks=pytest.mark.slow) for c in COMPLIANT[:2]])
def test_onset_fe_and_shooting_agree(name):
    import shooting_ref
    from fem_torus import fe

    scene = load_scene(name, ["path.stop_at_wrinkling=true", "path.P_max=9.0",
                              "path.rho0_max=10.0"])
    ref = shooting_ref.trace_path(scene)
    res = fe.trace_path(scene)
    assert ref.completed and res.completed
    (e_ref,), (e_fe,) = onsets(ref), onsets(res)
    # issue 6: the onset pressure to 1e-5 relative (both locate it to solver tolerance; the FE
    # discretisation error of P2/128 elements is ~1e-7 here)
    assert abs(e_fe["P"] - e_ref["P"]) <= 1e-5 * e_ref["P"]
    # ... and its place to a mesh size (the FE locates the minimum between its points)
    h = np.pi / scene.fe.n_elements
    assert abs(e_fe["theta"] - e_ref["theta"]) <= h
    # the onset is the last state (stop_at_wrinkling); there the check finds a resultant at
    # zero to solver tolerance (|T2| <= ~1e-10 -> margin ~1e-11), and the state before taut
    for result in (ref, res):
        at = annotate(result.states[-1].fields(), scene.material.C2, order=scene.fe.order)
        assert abs(at.margin_min) < 1e-8
        assert abs(at.theta_min - e_ref["theta"]) <= h
        before = annotate(result.states[-2].fields(), scene.material.C2, order=scene.fe.order)
        assert before.margin_min > 0 and before.n_wrinkled == 0 and before.n_slack == 0
    # the stretches there agree as the rim states of issue 5 do (1e-4 relative)
    row_ref, row_fe = ref.states[-1].row(), res.states[-1].row()
    for key in ("l1_pi", "l2_pi", "rho0"):
        assert row_fe[key] == pytest.approx(row_ref[key], rel=1e-4)


@pytest.mark.slow
def test_compliant_rim_wrinkles_at_inner_equator_later_for_larger_C2(tmp_path):
    P_onset = {}
    for name in COMPLIANT:
        rows, events = solve(tmp_path / name, name, "path.stop_at_wrinkling=true",
                             "path.P_max=9.0", "path.rho0_max=10.0")
        (onset,) = [e for e in events if e["kind"] == "wrinkling_onset"]
        P_onset[name] = float(onset["P"])
        # at the inner equator (within a mesh size)
        assert abs(float(onset["theta"]) - np.pi) <= np.pi / 128
        # path.csv: taut (no wrinkled or slack point) from the first step to just before it
        for row in rows[1:-1]:
            assert int(row["n_wrinkled"]) == 0 and int(row["n_slack"]) == 0
            assert float(row["wrinkle_margin_min"]) > 0
        last = rows[-1]
        assert float(last["P"]) == pytest.approx(P_onset[name], rel=1e-12)  # same state
        assert abs(float(last["wrinkle_margin_min"])) < 1e-8
        assert abs(float(last["wrinkle_theta"]) - np.pi) <= np.pi / 128
    # later for C2 = 0.5 than for 0.3 (measured: 6.552 vs 5.190, FE and shooting alike)
    assert P_onset[COMPLIANT[1]] > 1.2 * P_onset[COMPLIANT[0]]


@pytest.mark.slow
def test_past_the_onset_the_inner_equator_wrinkles_meridionally(tmp_path):
    rows, events = solve(tmp_path, COMPLIANT[0], "path.stop_at_wrinkling=false",
                         "path.rho0_max=5.0", 'output.states="all"')
    (onset,) = [e for e in events if e["kind"] == "wrinkling_onset"]
    after = [r for r in rows if float(r["P"]) > float(onset["P"]) * (1 + 1e-9)]
    assert len(after) >= 2
    counts = [int(r["n_wrinkled"]) for r in after]
    assert counts[0] > 0 and counts == sorted(counts)  # the wrinkled zone grows
    assert all(int(r["n_slack"]) == 0 for r in after)  # T1 stays positive: not slack
    with np.load(tmp_path / "states.npz") as npz:
        # (the relaxed states' meshes may differ by a vertex at the wrinkle boundary, which
        # splits an element: their fields are then stored per state)
        last = unstack(dict(npz))[-1]
    code_q, theta_q, T1_q, T2_q = (last[k] for k in ("wrinkle_q", "theta_q", "T1_q", "T2_q"))
    wrinkled = code_q != TAUT
    assert np.all(code_q[wrinkled] == WRINKLED_MERIDIONAL)  # circumferential stress lost
    assert theta_q[wrinkled].min() > 0.9 * np.pi  # a zone around the inner equator
    # the codes are the signs of the solver's own resultants at the quadrature points
    np.testing.assert_array_equal(wrinkled, T2_q <= 0)
    assert np.all(T1_q > 0)


@pytest.mark.slow
@pytest.mark.parametrize("C2,P_compliant", [(0.3, 5.19), (0.5, 6.55)])
def test_rigid_rim_does_not_wrinkle(tmp_path, C2, P_compliant):
    # over the pressures at which the compliant rim (k = 20) reaches its onset, and beyond
    P_max = 1.05 * P_compliant
    rows, events = solve(tmp_path, f"paper-rigid-C{C2}", f"path.P_max={P_max}",
                         "path.rho0_max=10.0")
    assert float(rows[-1]["P"]) == pytest.approx(P_max, rel=1e-12)
    assert not [e for e in events if e["kind"] == "wrinkling_onset"]
    for row in rows[1:]:
        assert int(row["n_wrinkled"]) == 0 and int(row["n_slack"]) == 0
        assert float(row["wrinkle_margin_min"]) > 0 and float(row["T2_min"]) > 0
    # the paper: the least circumferential stretch lies in the free region near the junction
    # (theta = pi - K with K > C), not on the rim
    last = rows[-1]
    junction = np.pi - float(last["contact_angle"])
    assert junction - 0.5 < float(last["wrinkle_theta"]) < junction


@pytest.mark.slow
def test_stiffer_compliant_rim_delays_wrinkling(tmp_path):
    P_onset = []
    for k in (20.0, 50.0, 100.0):
        _, events = solve(tmp_path / f"k{k:g}", COMPLIANT[0], f"rim.k={k}", "path.P_max=9.0",
                          "path.rho0_max=10.0", "path.stop_at_wrinkling=true")
        (onset,) = [e for e in events if e["kind"] == "wrinkling_onset"]
        P_onset.append(float(onset["P"]))
    # measured 5.190, 5.353, 5.566: each step in k delays the onset by well over the FE
    # error of the onset pressure (~1e-7 relative)
    assert P_onset[0] < P_onset[1] < P_onset[2]
    assert P_onset[2] - P_onset[0] > 0.3
