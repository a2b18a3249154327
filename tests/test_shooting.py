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
from shooting_ref.meridian import Model
from shooting_ref.problems import FreeProblem, RigidProblem
from shooting_ref.search import nelder_mead, newton
from shooting_ref.state import build_state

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


PATHS = ["free03", "neo", "rigid03", "rigid05", "compliant03", "compliant05"]


def _at(result, P):
    """The requested state landed on pressure P."""
    hits = [s for s in result.states if s.requested and abs(s.P - P) < 1e-12]
    assert hits, f"no requested state at P = {P}"
    return hits[0]


@pytest.mark.parametrize("name", PATHS)
def test_residual_below_e_max_at_every_state(name, request):
    result = request.getfixturevalue(name)
    res = np.array([s.residual for s in result.states[1:]])
    assert len(res) > 10
    # every reported state is a converged shooting solution to the paper's e_max
    assert res.max() < E_MAX
    rows = [s.row() for s in result.states]
    assert all(math.isfinite(v) for r in rows for v in r.values())
    assert [r["step"] for r in rows] == list(range(len(rows)))


@pytest.mark.parametrize("name", PATHS)
def test_first_integral_constant_along_meridian(name, request):
    result = request.getfixturevalue(name)
    spread = max(s.values["L_spread"] for s in result.states[1:])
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
        assert any(s.requested and s.rho0 == rho0 for s in result.states)
    last = result.states[-1]
    ends = [
        scene.path.P_max == last.P,
        scene.path.rho0_max == last.rho0,
        any(e["kind"] == "wrinkling_onset" for e in result.events),
    ]
    assert any(ends)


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


@pytest.mark.parametrize("name", ["free03", "rigid03", "compliant03"])
def test_envelope_identity(name, request):
    result = request.getfixturevalue(name)
    lo, mid, hi = _at(result, 2.999), _at(result, 3.0), _at(result, 3.001)
    dPi_dP = (hi.values["energy"] - lo.values["energy"]) / (hi.P - lo.P)
    # dPi*/dP = -(1/2) int rho^2 eta' = -V/(4 pi); central difference error ~ dP^2 Pi''' ~1e-7
    assert dPi_dP == pytest.approx(-mid.values["volume"] / (4.0 * math.pi), rel=1e-6)


def test_results_unchanged_when_rtol_tightened(free03):
    tight = _trace("paper-free-C0.3", [*ENVELOPE, "shooting.rtol=1e-13", "shooting.atol=1e-14"])
    for P in (1.0, 2.0, 4.0):
        a, b = _at(free03, P), _at(tight, P)
        for key in ("rho0", "l1_0", "l2_0", "l1_pi", "l2_pi", "T2_min", "eta_max"):
            # the contract: tightening the integrator tenfold moves nothing beyond 1e-8
            assert a.values[key] == pytest.approx(b.values[key], abs=1e-8), (P, key)


@pytest.mark.parametrize("kind", ["free", "rigid", "compliant"])
def test_newton_and_nelder_mead_agree(kind, free03, rigid03, compliant03):
    result = {"free": free03, "rigid": rigid03, "compliant": compliant03}[kind]
    state = _at(result, 2.0)
    model = Model(0.5, 0.3, 20.0 if kind == "compliant" else 0.0)
    problem = RigidProblem(model) if kind == "rigid" else FreeProblem(model)
    fixed = 3 if kind == "rigid" else 0
    guess = state.Z * (1.0 + 2e-4 * np.array([0.0, 1.0, -1.0, 0.0])[: len(state.Z)])
    a = newton(problem, guess, fixed, e_max=E_MAX)
    b = nelder_mead(problem, guess, fixed, e_max=E_MAX)
    assert a.success and b.success, (a.message, b.message)
    sa, sb = build_state(problem, a.Z, 65), build_state(problem, b.Z, 65)
    for key in ("l1_0", "l2_0", "l1_pi", "l2_pi"):
        # both searches stop below e_max = 1e-10 on the same residual: the stretches agree far
        # inside the contract's 1e-8
        assert sa.values[key] == pytest.approx(sb.values[key], abs=1e-8), key


@pytest.mark.parametrize("name", ["rigid03", "rigid05"])
def test_rigid_junction_and_contact(name, request):
    result = request.getfixturevalue(name)
    for s in result.states[1:]:
        C = s.values["contact_angle"]
        assert 0.0 < C < 1.0
        # rho'(pi - C) = 0 and eta(pi) = 0 are residual entries (< e_max); lambda1 is then
        # continuous across the junction by the shared first integral (a check, not imposed)
        assert abs(s.values["lam1_jump"]) < 1e-8
        f = s.fields()
        contact = f["theta"] > math.pi - C
        assert np.all(np.abs(f["rho"][contact] - 0.5) < 1e-14)  # on the rim exactly
        # the rim pushes, never pulls: contact pressure P + T2/rho > 0 where in contact
        assert f["sigma_n"][contact].min() > 0.0
        assert abs(f["eta"][-1]) < 1e-9  # eta(pi) = 0 through the contact quadrature


@pytest.mark.parametrize("name", ["rigid03", "rigid05"])
def test_rigid_paper_findings(name, request):
    result = request.getfixturevalue(name)
    # no impending wrinkling on a rigid rim: T2 stays positive all along the path
    assert min(s.values["T2_min"] for s in result.states[1:]) > 0.05
    assert not [e for e in result.events if e["kind"] == "wrinkling_onset"]
    for P in (2.0, 3.0, 4.0):
        s = _at(result, P)
        C, where = s.values["contact_angle"], s.where["l2_min"]
        # lambda2 < 1 near the junction, its minimum in the free region close to it
        assert s.values["l2_min"] < 1.0
        assert math.pi - C - 0.5 < where < math.pi - C


def test_compliant_wrinkling_onset_at_inner_equator(compliant03, compliant05):
    onsets = []
    for result in (compliant03, compliant05):
        ev = [e for e in result.events if e["kind"] == "wrinkling_onset"]
        assert len(ev) == 1
        assert ev[0]["theta"] == pytest.approx(math.pi, abs=1e-12)  # at the inner equator
        last = result.states[-1]
        assert last.requested and last.P == ev[0]["P"]  # the path stops there (scene)
        assert abs(last.values["T2_pi"]) < 1e-8  # located to solver tolerance
        onsets.append(ev[0]["P"])
    # later for the stiffer material; reference values of this solver (tolerance: the
    # Brent location of T2 = 0 to 1e-12 in rho(0), plus integration error)
    assert onsets[0] == pytest.approx(5.1904385, abs=1e-6)
    assert onsets[1] == pytest.approx(6.5520279, abs=1e-6)
    assert onsets[1] > onsets[0]


def test_contact_length_decreases_with_C2_and_stiffness(compliant03, compliant05, rigid03, rigid05):
    for P in (2.0, 3.0, 4.0):
        lc = {
            name: _at(r, P).values["contact_length"]
            for name, r in (("c3", compliant03), ("c5", compliant05), ("r3", rigid03), ("r5", rigid05))
        }
        # the paper's Fig. 7 ordering, with margins far above the solver error
        assert lc["c3"] > lc["c5"] + 1e-3
        assert lc["r3"] > lc["r5"] + 1e-3
        assert lc["c3"] > lc["r3"] + 1e-3
        assert lc["c5"] > lc["r5"] + 1e-3


@pytest.mark.slow
def test_stiff_compliant_rim_approaches_rigid(rigid03):
    rigid = _at(rigid03, 2.0)
    diffs = {}
    for k in (20.0, 1000.0):
        over = [
            f"rim.k={k}",
            "path.P_max=2.0",
            "output.at_P=[2.0]",
            "path.stop_at_wrinkling=false",
            "shooting.rtol=1e-13",
            "shooting.atol=1e-14",
        ]
        s = _at(_trace("paper-compliant-k20-C0.3", over), 2.0)
        diffs[k] = {key: abs(s.values[key] - rigid.values[key]) for key in ("rho0", "l1_pi")}
    for key in ("rho0", "l1_pi"):
        # penalty solutions converge to the rigid one as O(1/k): a 50-fold stiffer rim cuts
        # the difference by more than 10 (and it is small at k = 1000)
        assert diffs[1000.0][key] < diffs[20.0][key] / 10.0
        assert diffs[1000.0][key] < 1e-2


def test_cli_shoot_writes_the_four_files(tmp_path, free03):
    from fem_torus.cli import main
    from fem_torus.output import EVENT_COLUMNS, PATH_COLUMNS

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
    assert float(row["l1_pi"]) == pytest.approx(ref.values["l1_pi"], abs=1e-12)
    with np.load(out / "states.npz") as data:
        assert data["lam1"].shape == (len(requested), api.shooting.n_output)
        assert data["theta"].shape == (api.shooting.n_output,)
        assert np.isfinite(data["T2"]).all()
