"""The FE error estimate beside the true error: ``compare.csv``'s ``fe_err_est`` and the
``err_est`` and ``effectivity`` columns of ``study error-vs-time``."""

from __future__ import annotations

import csv
import math
from types import SimpleNamespace

import pytest

from fem_torus.cli import main
from fem_torus.compare import compare_results, write_compare_csv
from fem_torus.fe.estimate import QUANTITIES
from fem_torus.scene import load_scene

COLUMNS = ["state", "quantity", "fe", "shooting", "abs_diff", "rel_diff", "verified", "note",
           "fe_err_est"]
SMALL = ["fe.elements=32", "path.P_max=2", "output.at_P=[1, 2]", "output.at_rho0=[]"]


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _compare(tmp_path, sets):
    args = ["compare", "paper-free-C0.3", "--out", str(tmp_path)]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    return _read(tmp_path / "compare.csv")


def test_compare_carries_the_fe_estimate_of_each_state(tmp_path, capsys):
    """With ``fe.error_estimate``: every row's ``fe_err_est`` is the ``err_est`` field of its
    state's row in ``fe/path.csv``, digit for digit, and it predicts the largest relative
    difference to the reference over the estimated quantities within a factor 3 (measured:
    1.05 at P = 1 and 1.08 at P = 2 on 32 P2 elements)."""
    rows = _compare(tmp_path, [*SMALL, "fe.error_estimate=true"])
    capsys.readouterr()
    assert list(rows[0]) == COLUMNS
    path = {float(r["P"]): r["err_est"] for r in _read(tmp_path / "fe" / "path.csv")
            if r["requested"] == "1"}
    states = {}
    for r in rows:
        states.setdefault(r["state"], []).append(r)
    assert set(states) == {"P=1", "P=2"}
    for label, group in states.items():
        written = path[float(label.removeprefix("P="))]
        assert written and all(r["fe_err_est"] == written for r in group)
        est = float(written)
        worst = max(float(r["rel_diff"]) for r in group if r["quantity"] in QUANTITIES)
        assert worst > 1e-10
        assert 0.3 <= est / worst <= 3.0, (label, est, worst)


class _Result:
    def __init__(self, rows, reason=""):
        self.states = [SimpleNamespace(row=lambda r=r: r, P=r["P"], step=r["step"]) for r in rows]
        self.events, self.reason, self.completed = [], reason, not reason


def test_the_estimate_column_is_empty_where_the_fe_row_has_none(tmp_path):
    """No ``err_est`` in the FE row (the scene did not ask), an empty one (a failed estimate)
    or no FE row (the state not reached): ``fe_err_est`` is NaN in the rows and empty in the
    file. An FE state the reference did not reach keeps its estimate."""
    scene = load_scene("paper-free-C0.3", ["output.at_P=[1.0, 2.0, 3.0]", "output.at_rho0=[]"])
    base = {"rho0": 1.5, "volume": 5.0, "contact_angle": 0.0, "contact_length": 0.0, "requested": 1}
    fe = _Result([{**base, "step": 1, "P": 1.0, "err_est": 2.5e-5},
                  {**base, "step": 2, "P": 2.0, "err_est": 3.25e-5},
                  {**base, "step": 3, "P": 3.0, "err_est": None}])
    sh = _Result([{**base, "step": 1, "P": 1.0}, {**base, "step": 2, "P": 2.0, "rho0": 1.6},
                  {**base, "step": 3, "P": 3.0}])
    rows = compare_results(fe, sh, scene)
    assert {r.fe_err_est for r in rows if r.state == "P=1"} == {2.5e-5}
    assert all(math.isnan(r.fe_err_est) for r in rows if r.state == "P=3")
    write_compare_csv(rows, tmp_path / "compare.csv")
    table = _read(tmp_path / "compare.csv")
    assert list(table[0]) == COLUMNS
    assert {r["fe_err_est"] for r in table if r["state"] == "P=2"} == {"3.25e-05"}
    assert {r["fe_err_est"] for r in table if r["state"] == "P=3"} == {""}

    # the scene did not ask for it: no err_est in any FE row; the reference stopped at P = 1
    plain = _Result([{**base, "step": 1, "P": 1.0}, {**base, "step": 2, "P": 2.0}])
    rows = compare_results(plain, _Result([{**base, "step": 1, "P": 1.0}], reason="stopped"), scene)
    assert rows and all(math.isnan(r.fe_err_est) for r in rows)
    write_compare_csv(rows, tmp_path / "plain.csv")
    assert {r["fe_err_est"] for r in _read(tmp_path / "plain.csv")} == {""}
    # an FE state nothing checked still has its estimate beside it
    rows = compare_results(fe, _Result([{**base, "step": 1, "P": 1.0}], reason="stopped"), scene)
    (p2,) = {r.fe_err_est for r in rows if r.state == "P=2"}
    assert p2 == 3.25e-5 and not any(r.verified for r in rows if r.state == "P=2")


# -- study error-vs-time -------------------------------------------------------------------------

STUDY_SETS = ["path.rho0_max=2.5", "path.P_max=2.0", "output.at_P=[1.0, 2.0]", "output.at_rho0=[]"]


class _Recording:
    """The FE solver, recording the scene of every trace."""

    def __init__(self, real):
        self.real, self.name, self.scenes = real, real.name, []

    def trace_path(self, scene):
        self.scenes.append(scene)
        return self.real.trace_path(scene)


@pytest.fixture(scope="module")
def tiny_study():
    from fem_torus.app import SOLVERS
    from fem_torus.studies import error_vs_time as study_mod

    fe = _Recording(SOLVERS["fe"])
    mp = pytest.MonkeyPatch()
    mp.setattr(study_mod, "SOLVERS", {"fe": fe, "shooting": SOLVERS["shooting"]})
    try:
        # the scene asks for the estimate: the timed runs are made without it all the same
        scene = load_scene("paper-free-C0.3", [*STUDY_SETS, "fe.error_estimate=true"])
        study = study_mod.error_vs_time(scene, orders=(1, 2), elements=(16, 32), rtols=(1e-8,),
                                        methods=("newton",), repeats=2)
    finally:
        mp.undo()
    return study, fe.scenes


@pytest.mark.slow
def test_the_study_estimates_every_fe_run_outside_the_clock(tiny_study, tmp_path):
    """``err_est`` beside ``error`` for each FE run, ``effectivity`` = err_est / error to
    rounding; the P2 runs' effectivity within [0.3, 3] (measured 1.02 and 1.05 on 16 and 32
    elements; P1 1.03 and 1.01). Every trace is one of the timed ones, with the estimate off;
    the estimate is that of ``fe.error_estimate`` (the largest ``err_est`` of the requested
    states, the same digits). Shooting rows leave both columns empty."""
    from fem_torus.fe import trace_path
    from fem_torus.studies.error_vs_time import format_table, write_csv

    study, scenes = tiny_study
    fe_runs = [r for r in study.runs if r.solver == "fe"]
    assert len(scenes) == 2 * len(fe_runs)  # the two timing repeats, no other trace
    assert not any(s.fe.error_estimate for s in scenes)
    write_csv(study, tmp_path / "error_vs_time.csv")
    table = _read(tmp_path / "error_vs_time.csv")
    assert list(table[0])[-2:] == ["err_est", "effectivity"]
    for r in table:
        if r["solver"] == "shooting":
            assert r["err_est"] == "" and r["effectivity"] == ""
            continue
        est, err, eff = float(r["err_est"]), float(r["error"]), float(r["effectivity"])
        assert eff == pytest.approx(est / err, rel=1e-15)
        if r["variant"] == "P2" and err > 1e-10:
            assert 0.3 <= eff <= 3.0, r
    assert sum(r["variant"] == "P2" for r in table) == 2
    # the same estimate as the path's own (fe.error_estimate = true), digit for digit
    p2_32 = next(r for r in fe_runs if r.variant == "P2" and r.resolution == 32)
    scene = load_scene("paper-free-C0.3", [*STUDY_SETS, "fe.elements=32", "fe.error_estimate=true"])
    own = max(s.row()["err_est"] for s in trace_path(scene).states
              if s.requested and s.kind == "at_P")
    assert p2_32.err_est == own
    # the printed table: two more columns, "-" for the shooting run
    lines = format_table(study).splitlines()
    assert lines[1].split() == ["solver", "variant", "resolution", "wall_s", "error", "err_est",
                                "effectivity", "completed"]
    shoot = next(line.split() for line in lines if line.startswith("shooting"))
    assert shoot[-3:] == ["-", "-", "1"]
    row = next(line.split() for line in lines if line.startswith("fe") and " P2 " in line
               and line.split()[2] == "32")
    assert float(row[5]) == pytest.approx(p2_32.err_est, rel=5e-3)
    assert float(row[6]) == pytest.approx(p2_32.effectivity, abs=5e-4)
