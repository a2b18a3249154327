"""One results pipeline: the API returns exactly what the files hold.

For every bundled scene and both solvers (short paths), past the wrinkling onset (relaxed
states) and on a resumed run, the result a script gets and the folder read back
(:func:`fem_torus.results.read_folder`) have the columns of ``path.csv`` in its order, and
every value is the one written: a float is the number its digits parse to (``repr`` round
trips exactly), an int its digits, an empty field None. The events are the rows of
``events.csv``, the wrinkled-region events of the result stage included. The test parses the
files with the csv module itself, so it does not lean on the reader it checks.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

from fem_torus import load_scene
from fem_torus.app import trace_or_resume, trace_to_folder
from fem_torus.results import EVENT_COLUMNS, PATH_COLUMNS, read_folder

SCENES = sorted(p.stem for p in (Path(__file__).parents[1] / "fem_torus" / "scenes").glob("*.toml"))
#: short paths of every bundled scene: a requested P and rho(0) on the way, a coarse FE mesh
SHORT = ["path.rho0_max=2.0", "output.at_P=[0.5]", "output.at_rho0=[1.8]", "fe.elements=32"]
#: the paper's free scene past the wrinkling onset (P = 5.22), relaxed
RELAXED = ["path.stop_at_wrinkling=false", "path.P_max=5.4", "output.at_P=[5.3]",
           "output.at_rho0=[]", "path.rho0_max=20", "fe.elements=64"]
#: columns the writer used to add on its own, now the result stage's
STAGE_COLUMNS = {"n_wrinkled", "n_slack", "wrinkle_margin_min", "wrinkle_theta", "wrinkle_l1",
                 "wrinkle_l2", "unrelaxed"}


def _table(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as fh:
        lines = list(csv.reader(fh))
    return lines[0], lines[1:]


def _is_written(value, text: str) -> bool:
    """``value`` is what the written field ``text`` says, exactly."""
    if value is None:
        return text == ""
    if isinstance(value, bool):
        return False  # a row holds ints, never bools
    if isinstance(value, int):
        return text == str(value)
    if isinstance(value, float):
        return ("." in text or "e" in text) and float(text) == value
    return isinstance(value, str) and text == value


def _assert_files_hold(result, out: Path, *, tail: bool = False) -> None:
    """``result``'s rows and events are those of the folder (its last ones with ``tail``)."""
    header, body = _table(out / "path.csv")
    assert header[: len(PATH_COLUMNS)] == PATH_COLUMNS
    rows = result.rows()
    if tail:
        body = body[len(body) - len(rows):]
    assert rows and len(rows) == len(body)
    for row, line in zip(rows, body, strict=True):
        assert list(row) == header  # the same columns, in the file's order
        bad = [c for c, t in zip(header, line, strict=True) if not _is_written(row[c], t)]
        assert not bad, (row["step"], bad)
    assert STAGE_COLUMNS <= set(header)
    back = read_folder(out)
    assert back.rows()[len(back.rows()) - len(rows):] == rows
    assert [list(r) for r in back.rows()] == [header] * len(back.rows())
    ev_header, ev_body = _table(out / "events.csv")
    assert ev_header == EVENT_COLUMNS
    events = result.events
    if tail:
        ev_body = ev_body[len(ev_body) - len(events):]
    assert len(events) == len(ev_body)
    for event, line in zip(events, ev_body, strict=True):
        assert list(event) == EVENT_COLUMNS
        assert all(_is_written(event[c], t) for c, t in zip(EVENT_COLUMNS, line, strict=True))
    assert back.events[len(back.events) - len(events):] == events


#: the shooting reference's share runs in the slow tier (about 1.5 s a scene)
BOTH = ["fe", pytest.param("shooting", marks=pytest.mark.slow)]


@pytest.mark.parametrize("solver", BOTH)
@pytest.mark.parametrize("name", SCENES)
def test_every_bundled_scene_returns_what_its_files_hold(tmp_path, name, solver):
    scene = load_scene(name, SHORT)
    result = trace_to_folder(scene, solver, tmp_path / "out")
    assert result.completed, result.reason
    _assert_files_hold(result, tmp_path / "out")
    back = read_folder(tmp_path / "out")
    assert back.completed and back.scene == scene
    assert [s.step for s in back.saved_states()] == [s.step for s in result.states if s.requested]


@pytest.mark.parametrize("solver", BOTH)
def test_relaxed_states_and_their_region_events_are_in_the_result(tmp_path, solver):
    scene = load_scene("paper-free-C0.3", RELAXED)
    result = trace_to_folder(scene, solver, tmp_path / "out")
    assert result.completed, result.reason
    _assert_files_hold(result, tmp_path / "out")
    relaxed = [s for s in result.states if s["n_wrinkled_regions"]]
    assert relaxed and all(s["unrelaxed"] == 0 for s in relaxed)
    assert all(s["wrinkled_from"] is not None for s in relaxed)
    # the region event of the result stage follows the first relaxed state, in the API too
    (region,) = [e for e in result.events if e["kind"] == "wrinkled_regions"]
    assert region["P"] == relaxed[0].P and region["theta"] == relaxed[0]["wrinkled_from"]
    kinds = [e["kind"] for e in result.events]
    assert kinds.index("wrinkling_onset") < kinds.index("wrinkled_regions")


@pytest.mark.parametrize("solver", BOTH)
def test_a_resumed_run_returns_what_the_files_hold(tmp_path, solver):
    scene = load_scene("paper-free-C0.3", RELAXED)
    full = trace_to_folder(scene, solver, tmp_path / "full")
    n = len(full.states)
    out = tmp_path / "out"
    # stopped by its step budget past the onset, then resumed with the scene's own budget
    short = scene.replace(**{"path.max_steps": max(3, n // 2)})
    stopped = trace_to_folder(short, solver, out)
    assert not stopped.completed and any(e["kind"] == "stopped" for e in stopped.events)
    resumed = trace_to_folder(scene, solver, out, resume=True)
    assert resumed.completed and resumed.states
    _assert_files_hold(resumed, out, tail=True)
    # the folder as a whole (trace_or_resume returns it) is the uninterrupted run's path
    whole = trace_or_resume(scene, solver, out, resume=True)
    assert whole.completed
    assert [r["step"] for r in whole.rows()] == [r["step"] for r in full.rows()]
    for a, b in zip(whole.rows(), full.rows(), strict=True):
        assert list(a) == list(b)
        assert a["requested"] == b["requested"] and a["n_wrinkled"] == b["n_wrinkled"]
        assert a["rho0"] == pytest.approx(b["rho0"], rel=1e-9, abs=0)  # deterministic steps


def test_output_writer_and_exporters_compute_no_physics():
    """The writer, the exporters and the figures serialise: none imports the tension-field
    check (the result stage runs it once, for every consumer)."""
    root = Path(__file__).parents[1] / "fem_torus"
    files = [root / "output.py", root / "export.py", root / "plots.py"]
    found = subprocess.run(["grep", "-n", r"import.*wrinkling\|annotate", *map(str, files)],
                           capture_output=True, text=True, check=False)
    assert found.returncode == 1 and found.stdout == "", found.stdout
    # nor does importing them load it
    code = ("import sys, fem_torus.output, fem_torus.export; "
            "print('fem_torus.wrinkling' in sys.modules)")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert loaded.stdout.strip() == "False"


def test_a_state_keeps_the_law_it_was_solved_with():
    """Relaxing the path's energy gives the system a new law; a state made before keeps the
    taut one (its row says relaxed = 0 and equals the row of an unrelaxed twin)."""
    from fem_torus.fe import trace_path
    from fem_torus.fe.path import build_problem
    from fem_torus.fe.post import State

    scene = load_scene("paper-free-C0.3", SHORT)
    last = trace_path(scene).states[-1]
    u, P = last.solution.u, last.P
    problem, system = build_problem(scene)
    before = State(system.problem, u, P)
    twin = State(build_problem(scene)[1].problem, u, P)
    taut_law = system.problem.material
    assert system.relax() and system.problem.material is not taut_law
    assert before.law is taut_law and before.row()["relaxed"] == 0
    after = State(system.problem, u, P)
    assert after.row()["relaxed"] == 1
    a, b = before.row(), twin.row()
    assert list(a) == list(b)
    assert all(a[c] == b[c] or (a[c] != a[c] and b[c] != b[c]) for c in a)  # NaN in both


def test_a_complete_state_is_read_only(tmp_path):
    result = trace_to_folder(load_scene("paper-free-C0.3", SHORT), "fe", tmp_path / "out")
    state = result.states[-1]
    with pytest.raises(AttributeError, match="read-only"):
        state.P = 0.0
    row = state.row()
    row["P"] = -1.0  # a copy: the state's own row is unchanged
    assert state["P"] == result.rows()[-1]["P"] != -1.0
    field = state.fields()["rho"]
    with pytest.raises(ValueError):
        field[0] = 0.0
