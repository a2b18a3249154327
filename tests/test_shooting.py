"""Tests of the shooting reference solver (``shooting_ref``) on the bundled paper scenes.

Paths are traced once per module (fixtures); each test asserts numbers with a stated
tolerance and its reason.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from fem_torus.scene import load_scene
from shooting_ref import trace_path
from shooting_ref.meridian import Model, integrate
from shooting_ref.problems import ContactRegion, make_problem
from shooting_ref.search import nelder_mead

E_MAX = 1e-10  # the paper's shooting tolerance (scene default)

# extra landing points around P = 3 for the envelope identity (central difference, dP = 1e-3)
ENVELOPE = ["output.at_P=[1.0, 2.0, 2.999, 3.0, 3.001, 4.0]"]


def _trace(name, overrides=()):
    result = trace_path(load_scene(name, list(overrides)))
    assert result.completed, result.reason
    return result


@pytest.fixture(scope="module")
def free03():
    return _trace("paper-free-C0.3", ENVELOPE)


@pytest.fixture(scope="module")
def neo():
    return _trace("free-neo-hookean")


@pytest.fixture(scope="module")
def rigid03():
    return _trace("paper-rigid-C0.3", ENVELOPE)


@pytest.fixture(scope="module")
def rigid05():
    return _trace("paper-rigid-C0.5")


@pytest.fixture(scope="module")
def compliant03():
    return _trace("paper-compliant-k20-C0.3", ENVELOPE)


@pytest.fixture(scope="module")
def compliant05():
    return _trace("paper-compliant-k20-C0.5")


# the free path in the fast tier; the others (about 1 s each to trace) are slow
PATHS = [pytest.param(name, marks=pytest.mark.slow)
         for name in ("free03", "neo", "rigid03", "rigid05", "compliant03", "compliant05")]


def _at(result, P):
    """The requested state landed on pressure P."""
    hits = [s for s in result.states if s.requested and abs(s.P - P) < 1e-12]
    assert hits, f"no requested state at P = {P}"
    return hits[0]


@pytest.mark.parametrize("name", PATHS)
def test_residual_below_e_max_at_every_state(name, request):
    result = request.getfixturevalue(name)
    res = np.array([s.solution.residual for s in result.states[1:]])
    assert len(res) > 10
    # every reported state is a converged shooting solution to the paper's e_max
    assert res.max() < E_MAX
    rows = [s.row() for s in result.states]
    # (wrinkled_from / wrinkled_to are NaN on a taut state; dP_dV is empty at step 0, which
    # has no tangent)
    assert all(math.isfinite(v) for r in rows for k, v in r.items()
               if not isinstance(v, str) and v is not None and not k.startswith("wrinkled_"))
    assert all(r["dP_dV"] is not None and math.isfinite(r["dP_dV"]) for r in rows[1:])
    assert [r["step"] for r in rows] == list(range(len(rows)))


@pytest.mark.parametrize("name", PATHS)
def test_first_integral_constant_along_meridian(name, request):
    result = request.getfixturevalue(name)
    spread = max(s["L_spread"] for s in result.states[1:])
    # L is conserved exactly by the equations; along the integrated meridian it may drift only
    # by the integration error (rtol 1e-12 with stretches up to ~9: ~1e-10 observed)
    assert spread < 1e-9


@pytest.mark.parametrize("name", PATHS)
def test_requested_states_landed_exactly(name, request):
    result = request.getfixturevalue(name)
    scene = result.scene
    landed_P = sorted(s.P for s in result.states if s.requested and s.P in scene.output.at_P)
    # landing fixes P itself: it is hit to the last bit
    assert landed_P == sorted(scene.output.at_P)
    for rho0 in scene.output.at_rho0:
        assert any(s.requested and s["rho0"] == rho0 for s in result.states)
    last = result.states[-1]
    ends = [
        scene.path.P_max == last.P,
        scene.path.rho0_max == last["rho0"],
        any(e["kind"] == "wrinkling_onset" for e in result.events),
    ]
    assert any(ends)


@pytest.mark.slow
def test_neo_hookean_passes_a_pressure_maximum(neo):
    P = neo.column("P")
    i = int(np.argmax(P))
    assert 0 < i < len(P) - 1 and P[-1] < P[i] - 0.5  # a true maximum, passed by far
    limits = [e for e in neo.events if e["kind"] == "limit_point"]
    assert len(limits) == 1
    # located by a root of dP/drho(0): above every state and equal to the path maximum to
    # within the curvature error of the nearest states (P is flat there)
    assert limits[0]["P"] >= P.max() - 1e-12
    assert limits[0]["P"] == pytest.approx(3.0010023655, abs=1e-8)  # reference value
    assert limits[0]["rho0"] == pytest.approx(1.94184498, abs=1e-6)  # flat: rho0 less sharp


@pytest.mark.slow
@pytest.mark.parametrize("name", ["free03", "rigid03", "compliant03"])
def test_envelope_identity(name, request):
    result = request.getfixturevalue(name)
    lo, mid, hi = _at(result, 2.999), _at(result, 3.0), _at(result, 3.001)
    dPi_dP = (hi["energy"] - lo["energy"]) / (hi.P - lo.P)
    # dPi*/dP = -(1/2) int rho^2 eta' = -V/(4 pi); central difference error ~ dP^2 Pi''' ~1e-7
    assert dPi_dP == pytest.approx(-mid["volume"] / (4.0 * math.pi), rel=1e-6)


@pytest.mark.slow
def test_results_unchanged_when_rtol_tightened(free03):
    tight = _trace("paper-free-C0.3", [*ENVELOPE, "shooting.rtol=1e-13", "shooting.atol=1e-14"])
    for P in (1.0, 2.0, 4.0):
        a, b = _at(free03, P), _at(tight, P)
        for key in ("rho0", "l1_0", "l2_0", "l1_pi", "l2_pi", "T2_min", "eta_max"):
            # the contract: tightening the integrator tenfold moves nothing beyond 1e-8
            assert a.solution.values[key] == pytest.approx(b.solution.values[key], abs=1e-8), (P, key)


def _single_stretches(model, kind, Z):
    """lam1, lam2 at theta = 0 and pi of a single-shooting solution Z (one trajectory)."""
    r = model.r
    end = math.pi - Z[3] if kind == "rigid" else math.pi
    y = integrate(model, [Z[:3]], end).y_end[0]
    out = {"l1_0": Z[1] / r, "l2_0": Z[0] / (1.0 + r)}
    if kind == "rigid":  # inner equator on the rim; its lam1 from the contact region
        L = make_problem(model, "rigid").junction_L(end, y, Z[2])
        eta1_pi = ContactRegion(model, end, L, Z[2]).eta_prime(math.pi)
        out.update(l1_pi=abs(float(eta1_pi)) / r, l2_pi=1.0)
        return out
    out.update(l1_pi=math.hypot(y[2], y[3]) / r, l2_pi=y[0] / (1.0 - r))
    return out


@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.slow)
                                  for k in ("free", "rigid", "compliant")])
def test_newton_and_nelder_mead_agree(kind, request):
    result = request.getfixturevalue({"free": "free03", "rigid": "rigid03",
                                      "compliant": "compliant03"}[kind])
    state = _at(result, 2.0)  # a multiple-shooting Newton state
    model = Model(0.5, 0.3, 20.0 if kind == "compliant" else 0.0)
    problem = make_problem(model, None if kind == "free" else kind)
    # the paper's search on its single-shooting residual, from a perturbed start, at the
    # Newton state's parameter (rho(0) for free / compliant, C for rigid)
    fixed = 3 if kind == "rigid" else 0
    Z = state.solution.Z.copy()
    if kind == "compliant":
        Z = np.array([*Z[:3], state["contact_angle"]])
    guess = Z * (1.0 + 2e-4 * np.array([0.0, 1.0, -1.0, 1.0])[: len(Z)])
    guess[fixed] = Z[fixed]
    b = nelder_mead(problem, guess, fixed, e_max=E_MAX)
    assert b.success, b.message
    nm = _single_stretches(model, kind, b.Z)
    for key, value in nm.items():
        # both searches stop below e_max = 1e-10 on residuals of the same equations: the
        # stretches agree far inside the contract's 1e-8
        assert value == pytest.approx(state.solution.values[key], abs=1e-8), key


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rigid03", "rigid05"])
def test_rigid_junction_and_contact(name, request):
    result = request.getfixturevalue(name)
    for s in result.states[1:]:
        C = s["contact_angle"]
        assert 0.0 < C < 1.0
        # rho'(pi - C) = 0 and eta(pi) = 0 are residual entries (< e_max); lambda1 is then
        # continuous across the junction by the shared first integral (a check, not imposed)
        assert abs(s["lam1_jump"]) < 1e-8
        f = s.fields()
        contact = f["theta"] > math.pi - C
        assert np.all(np.abs(f["rho"][contact] - 0.5) < 1e-14)  # on the rim exactly
        # the rim pushes, never pulls: contact pressure P + T2/rho > 0 where in contact
        assert f["sigma_n"][contact].min() > 0.0
        assert abs(f["eta"][-1]) < 1e-9  # eta(pi) = 0 through the contact quadrature


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rigid03", "rigid05"])
def test_rigid_paper_findings(name, request):
    result = request.getfixturevalue(name)
    # no impending wrinkling on a rigid rim: T2 stays positive all along the path, from
    # P_first on (where T2 ~ P r / 2, membrane theory): a margin relative to that scale
    assert min(s["T2_min"] / (0.25 * s.P) for s in result.states[1:]) > 0.5
    assert not [e for e in result.events if e["kind"] == "wrinkling_onset"]
    for P in (2.0, 3.0, 4.0):
        s = _at(result, P)
        C, where = s["contact_angle"], s.solution.where["l2_min"]
        # lambda2 < 1 near the junction, its minimum in the free region close to it
        assert s["l2_min"] < 1.0
        assert math.pi - C - 0.5 < where < math.pi - C


@pytest.mark.slow
def test_compliant_wrinkling_onset_at_inner_equator(compliant03, compliant05):
    onsets = []
    for result in (compliant03, compliant05):
        ev = [e for e in result.events if e["kind"] == "wrinkling_onset"]
        assert len(ev) == 1
        assert ev[0]["theta"] == pytest.approx(math.pi, abs=1e-12)  # at the inner equator
        last = result.states[-1]
        assert last.requested and last.P == ev[0]["P"]  # the path stops there (scene)
        assert abs(last["T2_pi"]) < 1e-8  # located to solver tolerance
        onsets.append(ev[0]["P"])
    # later for the stiffer material; reference values of this solver (tolerance: the
    # Brent location of T2 = 0 to 1e-12 in rho(0), plus integration error)
    assert onsets[0] == pytest.approx(5.1904385, abs=1e-6)
    assert onsets[1] == pytest.approx(6.5520279, abs=1e-6)
    assert onsets[1] > onsets[0]


@pytest.mark.slow
def test_contact_length_decreases_with_C2_and_stiffness(compliant03, compliant05, rigid03, rigid05):
    for P in (2.0, 3.0, 4.0):
        lc = {
            name: _at(r, P)["contact_length"]
            for name, r in (("c3", compliant03), ("c5", compliant05), ("r3", rigid03), ("r5", rigid05))
        }
        # the paper's Fig. 7 ordering, with margins far above the solver error
        assert lc["c3"] > lc["c5"] + 1e-3
        assert lc["r3"] > lc["r5"] + 1e-3
        assert lc["c3"] > lc["r3"] + 1e-3
        assert lc["c5"] > lc["r5"] + 1e-3


@pytest.fixture(scope="module")
def stiff_rims():
    """Compliant rims k = 1e2 .. 1e5 to P = 2 (C2 = 0.3): the state at P = 2 of each."""
    out = {}
    for k in (1e2, 1e3, 1e4, 1e5):
        over = [f"rim.k={k}", "path.P_max=2.0", "output.at_P=[2.0]", "path.stop_at_wrinkling=false"]
        result = _trace("paper-compliant-k20-C0.3", over)
        assert max(s.solution.residual for s in result.states[1:]) < E_MAX
        out[k] = _at(result, 2.0)
    return out


@pytest.mark.slow
def test_stiff_compliant_rim_approaches_rigid(rigid03, stiff_rims):
    rigid = _at(rigid03, 2.0)
    ks = np.array(sorted(stiff_rims))
    for key in ("rho0", "l1_pi"):
        diff = np.array([abs(stiff_rims[k].solution.values[key] - rigid.solution.values[key]) for k in ks])
        slope = np.polyfit(np.log(ks), np.log(diff), 1)[0]
        # the penalty solution converges to the rigid one as O(1/k) (README, the model): the
        # fitted order over k = 1e2..1e5 is -1 (to 0.1: the k = 1e2 point is pre-asymptotic)
        assert slope == pytest.approx(-1.0, abs=0.1), (key, diff)
        # ... and k = 1e5 is within 1e-4 of the rigid rim
        assert diff[-1] < 1e-4, key
    # the contact angle converges too, more slowly (README, the model)
    C = [abs(stiff_rims[k]["contact_angle"] - rigid["contact_angle"]) for k in ks]
    assert C[-1] < C[0] / 10.0


@pytest.mark.slow
def test_stiff_rim_segments_the_contact_region(stiff_rims):
    # the contact region's modes grow like exp(sqrt(k / T1) s): the layout gives it more
    # segments the stiffer the rim (each segment amplifies by at most ~e^8.6)
    n = [stiff_rims[k]["segments"] for k in sorted(stiff_rims)]
    assert n[-1] > n[0]
    # and the integrated first integral stays constant to integration accuracy
    assert max(s["L_spread"] for s in stiff_rims.values()) < 1e-9


def test_cli_shoot_writes_the_four_files(tmp_path, free03):
    from fem_torus.cli import main
    from fem_torus.results import EVENT_COLUMNS, PATH_COLUMNS

    out = tmp_path / "run"
    assert main(["-q", "shoot", "paper-free-C0.3", "--out", str(out)]) == 0
    for name in ("path.csv", "events.csv", "states.npz", "scene.toml"):
        assert (out / name).is_file()
    with open(out / "path.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for col in [*PATH_COLUMNS, "volume", "l1_min", "l1_max", "l2_max", "energy"]:
        assert col in rows[0]
    with open(out / "events.csv", newline="") as fh:
        assert next(csv.reader(fh)) == EVENT_COLUMNS
    requested = [r for r in rows if r["requested"] == "1"]
    api = load_scene("paper-free-C0.3")
    assert len(requested) == len(api.output.at_P) + len(api.output.at_rho0)
    ref = _at(free03, 2.0)
    row = [r for r in requested if float(r["P"]) == 2.0][0]
    # same solver, same scene: the file holds the API's numbers (repr round trip)
    assert float(row["l1_pi"]) == pytest.approx(ref["l1_pi"], abs=1e-12)
    with np.load(out / "states.npz") as data:
        assert data["lam1"].shape == (len(requested), api.shooting.n_output)
        assert data["theta"].shape == (api.shooting.n_output,)
        assert np.isfinite(data["T2"]).all()


# -- the start near P = 0, multiple shooting, resume --------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-compliant-k20-C0.3", "paper-rigid-C0.3"])
def test_small_first_pressures_with_a_rim(name):
    over = ["output.at_P=[1e-4, 1e-3]", "path.P_max=2e-3", "path.stop_at_wrinkling=false"]
    result = _trace(name, over)
    first = result.states[1]
    # the path starts at the smallest requested pressure, landed exactly
    assert first.requested and first.P == 1e-4
    # ... with every state a converged shooting solution
    assert max(s.solution.residual for s in result.states[1:]) < E_MAX
    for P in (1e-4, 1e-3):
        s = _at(result, P)
        # small-strain limit of linear membrane theory at the outer equator: hoop strain
        # lam2(0) - 1 ~ P r (...) is linear in P; the ratio of the two states is 10 to O(P)
        assert (s["l2_0"] - 1.0) / P == pytest.approx((first["l2_0"] - 1.0) / first.P, rel=2e-2)
    # the contact angle grows like sqrt(P) (the rim is tangent to the undeformed inner
    # equator): a tenfold pressure widens it by sqrt(10) to within the O(sqrt(P)) correction
    ratio = _at(result, 1e-3)["contact_angle"] / first["contact_angle"]
    assert ratio == pytest.approx(math.sqrt(10.0), rel=3e-2)


@pytest.mark.slow
def test_path_from_P_1e_6_free():
    over = ["output.at_P=[1e-6, 1e-5]", "path.P_max=1e-5", "output.at_rho0=[]"]
    result = _trace("paper-free-C0.3", over)
    first = result.states[1]
    assert first.P == 1e-6 and first.requested
    # at P = 1e-6 the single-shooting map would amplify by ~e^6700; the multiple-shooting
    # residual is still below e_max at every state
    assert max(s.solution.residual for s in result.states[1:]) < E_MAX
    assert first["segments"] > 500
    # linear membrane theory at the outer equator: the strains are proportional to P
    a, b = first, _at(result, 1e-5)
    assert (b["l1_0"] - 1.0) / 1e-5 == pytest.approx((a["l1_0"] - 1.0) / 1e-6, rel=1e-2)
    # T2 = P r / 2 at small P (membrane theory of the torus, every angle)
    assert a["T2_0"] == pytest.approx(0.25e-6, rel=1e-2)


@pytest.mark.slow
def test_multiple_shooting_jacobian_matches_differences(rigid03):
    from shooting_ref.multiple import MultipleShooting

    state = _at(rigid03, 2.0)
    problem = MultipleShooting(Model(0.5, 0.3, 0.0), "rigid")
    X = state.solution.X
    _, J, _ = problem.jacobian(state.solution.layout, X)
    J = J.toarray()
    for i in (0, 2, 3, 7):
        h = 1e-6 * max(1.0, abs(X[i]))
        e = np.zeros_like(X)
        e[i] = h
        layout = state.solution.layout
        fd = (problem.residual(layout, X + e) - problem.residual(layout, X - e)) / (2 * h)
        # complex-step columns are exact; central differences err by ~h^2 and the integrator
        # tolerance / h ~ 1e-6 relative
        assert np.max(np.abs(J[:, i] - fd)) < 1e-5 * max(1.0, np.max(np.abs(fd))), i


def test_stats_count_the_work(free03):
    st = free03.stats
    assert set(st) >= {"steps", "newton_iterations", "step_cuts", "residual_evaluations"}
    # every accepted continuation step is a tried step; each solve takes >= 1 Newton
    # correction and >= 2 integrations (a residual and the state's Jacobian)
    accepted = sum(1 for s in free03.states[2:] if not s.requested)
    assert st["steps"] >= accepted
    assert st["newton_iterations"] >= accepted
    assert st["residual_evaluations"] >= 2 * accepted


@pytest.mark.slow
def test_resume_continues_a_stopped_path():
    over = ["path.rho0_max=2.0", "output.at_rho0=[]", "output.at_P=[1.0, 3.0]"]
    scene = load_scene("paper-free-C0.3", over)
    full = trace_path(scene)
    assert full.completed
    short = trace_path(scene.replace(**{"path.max_steps": 12}))
    assert not short.completed and "max_steps" in short.reason
    last = short.states[-1]
    resumed = trace_path(scene, resume=last.checkpoint)
    assert resumed.completed
    # numbering goes on after the checkpointed state, nothing is emitted twice
    assert [s.step for s in resumed.states] == list(range(last.step + 1, len(full.states)))
    for a, b in zip(full.states[last.step + 1 :], resumed.states, strict=True):
        assert a.requested == b.requested
        ra, rb = a.row(), b.row()
        for key in ("P", "rho0", "l1_pi", "l2_pi", "T2_min", "contact_length", "volume"):
            # the continuation is deterministic: the same later states (contract: 1e-9)
            assert ra[key] == pytest.approx(rb[key], abs=1e-9), (b.step, key)


@pytest.mark.slow
def test_resume_before_a_landed_state_lands_it_again():
    scene = load_scene("paper-rigid-C0.3", ["path.P_max=3.0", "output.at_P=[1.0, 2.0, 3.0]"])
    full = trace_path(scene)
    landed = [s for s in full.states if s.requested and s.P == 2.0][0]
    assert landed.checkpoint is None  # a landed state is not a continuation point
    point = [s for s in full.states[: landed.step] if s.checkpoint is not None][-1]
    resumed = trace_path(scene, resume=point.checkpoint)
    # the states after that point, and only those, with their numbers: the landed P = 2 again
    assert [s.step for s in resumed.states] == [s.step for s in full.states[point.step + 1 :]]
    assert resumed.states[-1].P == pytest.approx(3.0, abs=0)  # the end, landed exactly
    for a, b in zip(full.states[point.step + 1 :], resumed.states, strict=True):
        # the continuation is deterministic: the same states to rounding
        assert a.row()["l1_pi"] == pytest.approx(b.row()["l1_pi"], abs=1e-12)


def test_resume_rejects_other_physics(free03):
    from fem_torus.errors import InputError

    cp = free03.states[5].checkpoint
    other = load_scene("paper-free-C0.3", ["material.C2=0.5"])
    with pytest.raises(InputError, match="material.C2"):
        trace_path(other, resume=cp)
