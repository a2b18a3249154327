"""What a user of the command line and the API sees: progress, messages, exit codes, lookups.

Small FE paths (16-32 elements) keep these in the fast tier; the Nelder-Mead path of the
shooting reference takes seconds and is marked slow.
"""

from __future__ import annotations

import csv
import math
import queue

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.app import SOLVERS, trace_to_folder, unreached_targets
from fem_torus.cli import main
from fem_torus.compare import compare_results, write_compare_csv
from fem_torus.results import NotOnPath, read_folder

SMALL = [
    "--set",
    "fe.elements=16",
    "--set",
    "path.P_max=1",
    "--set",
    "output.at_P=[0.5, 1.0]",
    "--set",
    "output.at_rho0=[]",
]


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


# -- progress -----------------------------------------------------------------------------------


def test_progress_lines_in_a_pipe_and_none_with_quiet(tmp_path, capsys, monkeypatch):
    import fem_torus.progress as progress

    monkeypatch.setattr(progress, "INTERVAL_S", 0.0)  # a line for every state
    assert main(["solve", "paper-free-C0.3", *SMALL, "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err.splitlines()
    lines = [e for e in err if e.startswith("solve paper-free-C0.3: ")]
    n_states = len(_rows(tmp_path / "a" / "path.csv"))
    # one line per state (stderr is not a terminal here) and the final one
    assert len(lines) == n_states + 1
    last = lines[-1]
    assert f"{n_states} states" in last and "P = 1" in last and "rho0 = 1.518" in last
    # the end: nothing left to estimate; a rate unless the run took under 0.05 s (noise)
    assert ("states/s" in last or last.endswith(" 0.0 s")) and "left" not in last
    assert any("left" in e for e in lines[1:-1])  # on the way: P / P_max gives the time left
    assert main(["-q", "solve", "paper-free-C0.3", *SMALL, "--out", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err == ""


# -- messages and exit codes ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "free"
    assert main(["-q", "solve", "paper-free-C0.3", *SMALL, "--out", str(out)]) == 0
    return out


def test_render_rejects_a_quadrature_field_in_one_line(small_run, capsys):
    assert main(["render", str(small_run), "--field", "T1_q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'T1_q'" in err[0] and "T1, T2" in err[0] and "sigma_n" in err[0]
    assert "T2_q" not in err[0]  # only the fields a picture can show are offered


def test_help_states_exit_codes_outputs_and_the_benchmarks_name(capsys):
    with pytest.raises(SystemExit):
        main(["solve", "--help"])
    out = capsys.readouterr().out
    assert "docs/outputs.md" in out and "exit status" in out and "default: ./<scene name>" in out
    with pytest.raises(SystemExit):
        main(["bench", "shooting", "--help"])
    assert capsys.readouterr().out.startswith("usage: fem-torus bench shooting")


def test_stability_exits_3_when_a_case_cannot_run(tmp_path, capsys, monkeypatch):
    from fem_torus.studies import stability

    broken = stability.Case("broken", "no-such-scene", (), "a scene that does not exist")
    monkeypatch.setattr(stability, "CASES", [*stability.CASES, broken])

    def in_process(case, solver, limit_s):  # the worker, without a process of its own
        q = queue.Queue()
        stability._worker(case, solver, q)
        return q.get()

    monkeypatch.setattr(stability, "_run_limited", in_process)
    assert main(["study", "stability", "--cases", "broken", "--out", str(tmp_path)]) == 3
    rows = _rows(tmp_path / "stability.csv")
    assert [r["status"] for r in rows] == ["error", "error"]
    assert "no-such-scene" in rows[0]["reason"]
    assert "2 of 2 runs did not finish (2 failed to run)" in capsys.readouterr().err


def test_a_rejected_sweep_leaves_no_folder(tmp_path, capsys, monkeypatch):
    import fem_torus.sweep as sweep
    from fem_torus.errors import InputError

    def refuse(scheduler, workers):
        raise InputError("--scheduler: cannot reach 'tcp://nowhere:1'")

    monkeypatch.setattr(sweep, "_make_executor", refuse)
    out = tmp_path / "sw"
    assert main(["sweep", "paper-free-C0.3", *SMALL, "--grid", "material.C2=0.2,0.3", "--out", str(out)]) == 2
    assert not out.exists()
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_a_missing_requested_state_says_why(tmp_path):
    scene = load_scene(
        "paper-compliant-k20-C0.3",
        ["fe.elements=32", "path.stop_at_wrinkling=true", "path.P_max=6", "output.at_P=[1.0, 5.5]"],
    )
    notes = []
    result = trace_to_folder(scene, "fe", tmp_path / "fe", on_note=notes.append)
    onset = next(e for e in result.events if e["kind"] == "wrinkling_onset")
    assert notes == unreached_targets(result, scene)
    (line,) = notes
    assert line.startswith(
        "output.at_P = 5.5 is not reached: the path stopped at the wrinkling "
        f"onset at P = {onset['P']:.6g}, rho(0) = {onset['rho0']:.6g}"
    )


class _Result:
    def __init__(self, rows, reason=""):
        self.states = [_Row(r) for r in rows]
        self.events, self.completed, self.reason = [], not reason, reason


class _Row:
    def __init__(self, row):
        self._row, self.P, self.step, self.requested = row, row["P"], row["step"], True

    def row(self):
        return self._row


def test_compare_csv_says_which_states_were_not_compared_and_why(tmp_path):
    scene = load_scene("paper-free-C0.3", ["output.at_P=[1.0, 2.0, 3.0]", "output.at_rho0=[]"])
    base = {"rho0": 1.5, "volume": 5.0, "contact_angle": 0.0, "contact_length": 0.0, "requested": 1}
    fe = _Result([{**base, "step": 1, "P": 1.0}, {**base, "step": 2, "P": 2.0}])
    sh = _Result([{**base, "step": 1, "P": 1.0}], reason="max_steps reached")
    rows = compare_results(fe, sh, scene)
    write_compare_csv(rows, tmp_path / "compare.csv")
    table = _rows(tmp_path / "compare.csv")
    by_state = {}
    for r in table:
        by_state.setdefault(r["state"], []).append(r)
    assert all(r["verified"] == "1" for r in by_state["P=1"])
    assert all(r["verified"] == "0" and r["shooting"] == "" and r["fe"] != "" for r in by_state["P=2"])
    assert "shooting reference did not reach" in by_state["P=2"][0]["note"]
    assert "max_steps reached" in by_state["P=2"][0]["note"]
    (neither,) = by_state["P=3"]  # one row: neither solver has a value
    assert neither["quantity"] == "" and neither["verified"] == "0"
    assert "neither path reached" in neither["note"]


# -- the API --------------------------------------------------------------------------------------


def test_result_at_returns_the_landed_state(tmp_path):
    scene = load_scene("paper-free-C0.3", [a for a in SMALL if a != "--set"])
    result = trace_to_folder(scene, "fe", tmp_path / "fe")
    state = result.at(P=1.0)
    assert state.requested and state.P == 1.0
    (row,) = [r for r in read_folder(tmp_path / "fe").rows() if r["step"] == state.step]
    # the same columns in the same order, each value as written (repr() round-trips floats;
    # an empty field, no wrinkled region, is None in both)
    assert row == state.row() and list(row) == list(state.row())
    assert result.at(rho0=state.row()["rho0"]) is state
    with pytest.raises(NotOnPath, match=r"no state at P = 1.234 .*does not reach 1.234"):
        result.at(P=1.234)
    with pytest.raises(TypeError):
        result.at(P=1.0, rho0=1.5)


def test_sweep_rows_have_rho0(tmp_path):
    from fem_torus.scene import scene_to_dict
    from fem_torus.sweep import run_point

    scene = load_scene("paper-free-C0.3", [a for a in SMALL if a != "--set"])
    row = run_point(scene_to_dict(scene), {"material.C2": 0.3}, "fe")
    result = SOLVERS["fe"].trace_path(scene)
    assert row["rho0@P=1"] == result.at(P=1.0).row()["rho0"]
    assert row["rho0_end"] == result.states[-1].row()["rho0"]


def test_sweep_map_has_a_log_axis_for_k_and_tells_missing_points_apart(tmp_path):
    pytest.importorskip("matplotlib")
    from fem_torus.sweep import plot_map

    rows = [
        {"rim.k": k, "material.C2": c, "wrinkling_P": w, "status": s}
        for k, c, w, s in [
            (20, 0.2, 5.1, "ok"),
            (200, 0.2, 4.8, "ok"),
            (2e3, 0.2, "nan", "ok"),
            (2e4, 0.2, "nan", "stopped"),
            (20, 0.4, 5.5, "ok"),
            (200, 0.4, 5.0, "ok"),
            (2e3, 0.4, 4.9, "ok"),
            (2e4, 0.4, 4.7, "ok"),
        ]
    ]
    fig = plot_map(rows, ["rim.k", "material.C2"], tmp_path / "map.png")
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["no onset before the path's end", "path ended first"]
    from PIL import Image

    assert Image.open(tmp_path / "map.png").info["dpi"] == pytest.approx((300, 300), abs=0.01)


def test_the_colour_bar_shows_round_off_as_zero():
    from fem_torus.render import _colour_range

    assert _colour_range(np.array([-8e-16, 0.3, 1.0])) == (0.0, 1.0)
    assert _colour_range(np.array([-0.5, 1.0])) == (-0.5, 1.0)


# -- the method of each shooting state --------------------------------------------------------------


def test_shooting_rows_name_their_method(tmp_path):
    scene = load_scene("paper-free-C0.3", ["path.P_max=0.3", "output.at_P=[0.3]", "output.at_rho0=[]"])
    trace_to_folder(scene, "shooting", tmp_path / "sh")
    rows = _rows(tmp_path / "sh" / "path.csv")
    assert [r["method"] for r in rows] == ["none"] + ["newton"] * (len(rows) - 1)


@pytest.mark.slow
def test_nelder_mead_falls_back_to_newton_at_small_P_and_says_so(tmp_path, caplog):
    scene = load_scene(
        "paper-free-C0.3",
        ["shooting.method=nelder-mead", "path.P_max=0.33", "output.at_P=[0.33]", "output.at_rho0=[]"],
    )
    with caplog.at_level("WARNING", logger="shooting_ref"):
        result = trace_to_folder(scene, "shooting", tmp_path / "nm")
    rows = _rows(tmp_path / "nm" / "path.csv")
    methods = [r["method"] for r in rows]
    P = [float(r["P"]) for r in rows]
    assert methods[0] == "none" and methods[-1] == "nelder-mead"
    assert result.at(P=0.33)["method"] == methods[-1]
    # below P ~ 0.3 single shooting is too ill-conditioned for Nelder-Mead: Newton solved them
    assert all(m == "newton" for m, p in zip(methods[1:], P[1:], strict=True) if p < 0.2)
    warned = [r for r in caplog.records if "multiple-shooting Newton" in r.getMessage()]
    assert len(warned) == 1 and warned[0].levelname == "WARNING"
    # the warning names the pressures path.csv shows Newton solved (the first and the last)
    newton = [p for m, p in zip(methods, P, strict=True) if m == "newton"]
    assert f"from P = {min(newton):.3g} to {max(newton):.3g}" in warned[0].getMessage()
    assert math.isclose(P[-1], 0.33)
