"""The speed table (``fem-torus bench``), the concurrent comparison and the sweep's point times.

No test asserts a time: the table is checked on fake measurements, the comparison run with
both solvers at once against the same comparison run one solver after the other.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import Executor, Future

import pytest
from test_output_folders import assert_same_folder

import fem_torus.bench as bench
import fem_torus.compare as compare_mod
import fem_torus.sweep as sweep
from fem_torus.bench import Check, find_probe, format_table, parse_only, run_checks
from fem_torus.cli import main
from fem_torus.errors import InputError
from fem_torus.scene import load_scene

# a short comparison: taut start at P = 0.5, requested states on both legs, 16 elements
SMALL = ["paper-compliant-k20-C0.3", "--set", "fe.elements=16", "--set", "path.P_max=1",
         "--set", "output.at_P=[0.2, 0.7, 1.0]"]
FILES = ("path.csv", "events.csv", "scene.toml", "states.npz", "checkpoint.npz")


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def _events(folder):
    return [r[0] for r in _rows(folder / "events.csv")[1:]]


# -- the table ----------------------------------------------------------------------------------


def _fake_checks():
    return [
        Check("k-sweep", "k = 1e2 / k = 20", "0.600 s / 0.300 s; 128 elements", 2.0, 2.0, 3.0),
        Check("k-sweep", "k = 1e8 / k = 20", "1.200 s / 0.300 s; 169 elements", 4.0, 4.0, 3.0),
        Check("probe", "FE path / probe", skipped="sympy is not installed", bound=0.25),
        Check("startup", "fem-torus --help", "0.060 s (import numpy 0.150 s)", 0.4, 0.06, 0.25,
              unit="s"),
        Check("sweep", "overhead", "wall 10.0 s, points 18.0 s / 2", None, 0.111, 0.30, unit="%"),
        Check("compare", "(could not be measured)", "RuntimeError: boom", None, math.inf, 2.0),
        Check("k-sweep", "informational", "no bound"),
    ]


def test_the_table_marks_each_row_by_its_bound():
    checks = _fake_checks()
    assert [c.result for c in checks] == ["pass", "FAIL", "skipped", "pass", "pass", "FAIL", "-"]
    lines = format_table(checks).splitlines()
    assert lines[0].split() == ["check", "item", "measured", "ratio", "bound", "result"]
    assert set(lines[1]) <= {"-", " "}
    assert len(lines) == 2 + len(checks)
    body = lines[2:]
    assert "2.00x" in body[0] and "<= 3x" in body[0] and body[0].endswith("pass")
    assert "4.00x" in body[1] and body[1].endswith("FAIL")
    assert "skipped: sympy is not installed" in body[2] and body[2].endswith("skipped")
    assert "0.40x" in body[3] and "<= 0.25 s idle" in body[3]
    assert "11.1%" in body[4] and "<= 30%" in body[4]
    assert "RuntimeError: boom" in body[5]
    assert body[6].endswith("-")
    # the result column starts at the same place in every row
    start = lines[0].index("result")
    assert all(line[start:].strip() in ("pass", "FAIL", "skipped", "-") for line in body)


def test_only_selects_checks_in_the_tables_order():
    assert parse_only(None) == bench.CHECKS
    assert parse_only("sweep,k-sweep") == ("k-sweep", "sweep")
    assert parse_only(" probe , probe ") == ("probe",)
    for bad, word in (("", "give one or more"), (",", "give one or more"), ("k", "unknown check 'k'")):
        with pytest.raises(InputError, match=word) as info:
            parse_only(bad)
        assert str(info.value).startswith("--only:") and "\n" not in str(info.value)


def test_run_checks_runs_the_named_ones_and_a_failing_check_is_a_row():
    ran, ticks = [], []

    def fake(name):
        def run(quick, tick):
            ran.append((name, quick))
            tick(name)
            return [Check(name, "x", "y", 1.0, 1.0, 2.0)]
        return run

    def broken(quick, tick):
        raise RuntimeError("the probe went away\nsecond line")

    runs = {n: fake(n) for n in bench.CHECKS} | {"probe": broken}
    checks = run_checks(("k-sweep", "probe", "sweep"), quick=True, runs=runs,
                        progress=lambda label, total: ticks.append((label, total)))
    assert ran == [("k-sweep", True), ("sweep", True)]
    assert [c.name for c in checks] == ["k-sweep", "probe", "sweep"]
    assert checks[1].result == "FAIL" and checks[1].detail == "RuntimeError: the probe went away"
    assert [t[0] for t in ticks] == ["k-sweep", "sweep"] and all(t[1] > 0 for t in ticks)


@pytest.fixture
def fake_runs(monkeypatch):
    ran = []

    def fake(name):
        def run(quick, tick):
            ran.append(name)
            return [Check(name, f"{name} row", "measured", 1.5, 1.5, 2.0)]
        return run

    monkeypatch.setattr(bench, "_RUNS", {n: fake(n) for n in bench.CHECKS})
    return ran


@pytest.mark.parametrize("argv,expected", [
    (["bench"], list(bench.CHECKS)),
    (["bench", "all"], list(bench.CHECKS)),
    (["bench", "--only", "startup,probe"], ["probe", "startup"]),
    (["bench", "all", "--quick", "--only", "compare"], ["compare"]),
    (["bench", "--quick", "all", "--only", "compare"], ["compare"]),
    (["bench", "sweep"], ["sweep"]),
    (["bench", "sweep", "--quick"], ["sweep"]),
])
def test_bench_runs_the_table(argv, expected, fake_runs, capsys):
    assert main(["-q", *argv]) == 0
    out = capsys.readouterr().out
    assert fake_runs == expected
    for name in expected:
        assert f"{name} row" in out
    assert f"{len(expected)} of {len(expected)} within their bounds" in out


@pytest.mark.parametrize("argv,option", [
    (["bench", "--only", "nope"], "--only"),
    (["bench", "all", "--only", ""], "--only"),
    (["bench", "--bogus"], "--bogus"),
    (["bench", "all", "--repeat", "2"], "--repeat"),
    (["bench", "--quick", "fe"], "--quick"),
    (["bench", "--only", "probe", "shooting"], "--only"),
    (["bench", "sweep", "--only", "probe"], "--only"),
    (["bench", "fe", "--only", "probe"], "--only"),
    (["bench", "fastest"], "fastest"),
])
def test_bad_bench_options_exit_2_in_one_line(argv, option, fake_runs, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0] and "Traceback" not in err[0]
    assert fake_runs == []


def test_the_solver_benchmarks_are_still_there(monkeypatch, capsys):
    from fem_torus.app import Solver

    seen = []
    monkeypatch.setattr(Solver, "run_bench",
                        lambda self, argv, progress=None: seen.append((self.name, argv)) or 0)
    assert main(["bench", "fe", "--quick"]) == 0
    assert main(["bench", "shooting", "--methods", "newton"]) == 0
    assert seen == [("fe", ["--quick"]), ("shooting", ["--methods", "newton"])]


def test_the_probe_row_is_skipped_without_the_script_or_sympy(tmp_path, monkeypatch):
    ticks = []
    missing = tmp_path / "nowhere" / "probe_time.py"
    rows = bench.check_probe(True, ticks.append, probe=missing)
    assert len(rows) == 1 and rows[0].result == "skipped" and "probe_time.py" in rows[0].skipped
    assert ticks == []  # nothing was timed
    assert find_probe(cwd=tmp_path / "a", root=tmp_path / "b") is None
    script = tmp_path / "shared" / "bench" / "probe_time.py"
    script.parent.mkdir(parents=True)
    script.write_text("print(1.0)\n")
    (tmp_path / "work").mkdir()
    assert find_probe(cwd=tmp_path / "work", root=tmp_path / "elsewhere") == script.resolve()
    assert find_probe(cwd=tmp_path / "elsewhere", root=tmp_path / "work") == script.resolve()
    real = bench.importlib.util.find_spec
    monkeypatch.setattr(bench.importlib.util, "find_spec",
                        lambda name, *a: None if name == "sympy" else real(name, *a))
    rows = bench.check_probe(True, ticks.append, probe=script)
    assert rows[0].result == "skipped" and "sympy" in rows[0].skipped
    text = format_table(rows)
    assert "skipped: sympy is not installed" in text


def test_a_failing_probe_is_skipped_with_its_words(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "_trace_time", lambda scene: (0.1, None))
    # sympy present or not (CI installs no sympy): the stand-in probe below needs none
    find_spec = bench.importlib.util.find_spec
    monkeypatch.setattr(bench.importlib.util, "find_spec",
                        lambda name, *a: object() if name == "sympy" else find_spec(name, *a))
    script = tmp_path / "probe_time.py"
    script.write_text("import sys\nsys.exit('no probe today')\n")
    rows = bench.check_probe(True, lambda label: None, probe=script)
    assert rows[0].result == "skipped" and "no probe today" in rows[0].skipped
    script.write_text("print('0.5')\n")
    rows = bench.check_probe(True, lambda label: None, probe=script)
    assert rows[0].result == "pass" and rows[0].ratio == pytest.approx(0.2)


# -- the sweep's point times --------------------------------------------------------------------


class _Inline(Executor):
    def submit(self, fn, *args, **kwargs):
        fut = Future()
        fut.set_result(fn(*args, **kwargs))
        return fut


def _fake_row(scene_dict, point, solver):
    return {"id": sweep._point_id(point), **{k: point[k] for k in sorted(point)},
            "scene_key": sweep.scene_key(scene_dict, solver), "status": "ok", "converged": 1,
            "reason": "", "P_end": 1.0}


def test_a_sweep_times_its_points_outside_the_table(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "_make_executor", lambda scheduler, workers: (_Inline(), None))
    monkeypatch.setattr(sweep, "run_point", _fake_row)
    scene = load_scene("paper-compliant-k20-C0.3")
    grids = [sweep.parse_grid("rim.k=100,1000"), sweep.parse_grid("material.C2=0.1:0.5:3")]
    timings = {}
    rows = sweep.run_sweep(scene, grids, tmp_path / "a", workers=1, timings=timings)
    assert sorted(timings) == sorted(r["id"] for r in rows) and len(timings) == 6
    assert all(t >= 0 for t in timings.values())
    plain = sweep.run_sweep(scene, grids, tmp_path / "b", workers=1)
    assert _rows(tmp_path / "a" / "sweep.csv") == _rows(tmp_path / "b" / "sweep.csv") and plain
    again = {}
    sweep.run_sweep(scene, grids, tmp_path / "a", workers=1, timings=again)
    assert again == {}  # reused rows were not run


# -- compare with both solvers at once ----------------------------------------------------------


def _compare(tmp_path, name, concurrent, monkeypatch, extra=(), code=0):
    monkeypatch.setattr(compare_mod, "concurrent_available", lambda: concurrent)
    out = tmp_path / name
    assert main(["-q", "compare", *SMALL, *extra, "--out", str(out)]) == code
    return out


def _same_comparison(a, b):
    for side in ("fe", "shooting"):
        assert sorted(p.name for p in (a / side).iterdir()) == sorted(p.name for p in (b / side).iterdir())
        assert_same_folder(a / side, b / side)
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    assert _rows(a / "compare.csv") == _rows(b / "compare.csv")


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    try:
        return _compare(tmp_path_factory.mktemp("cmp"), "seq", False, mp)
    finally:
        mp.undo()


@pytest.mark.slow
@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_concurrent_compare_writes_the_sequential_folder(sequential, tmp_path, monkeypatch, capsys):
    out = _compare(tmp_path, "con", True, monkeypatch)
    _same_comparison(out, sequential)
    for side in ("fe", "shooting"):
        assert all((out / side / f).is_file() for f in FILES)
    # a resume of the finished comparison, concurrently too, leaves it as it is
    assert main(["-q", "compare", *SMALL, "--out", str(out), "--resume"]) == 0
    _same_comparison(out, sequential)


@pytest.mark.slow
@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_concurrent_compare_hands_on_progress_notes_and_logs_in_order(tmp_path, monkeypatch, caplog):
    import logging

    seen = []
    monkeypatch.setattr(compare_mod, "concurrent_available", lambda: True)
    scene = load_scene(SMALL[0], ["fe.elements=16", "path.P_max=1", "output.at_P=[0.2, 0.7, 1.0]",
                                              "output.at_rho0=[3.0]"])
    with caplog.at_level(logging.INFO):
        rows, fe, sh = compare_mod.run_compare(scene, tmp_path / "c",
                                               progress=lambda name, s: seen.append((name, s.step)),
                                               on_note=lambda text: seen.append(("note", text)))
    names = [n for n, _ in seen]
    first_shooting = names.index("shooting")
    assert set(names[:first_shooting]) <= {"fe", "note"} and "fe" not in names[first_shooting:]
    notes = [t for n, t in seen if n == "note"]
    assert len(notes) == 2 and all("output.at_rho0 = 3 is not reached" in t for t in notes)
    assert [s for n, s in seen if n == "shooting"] == [s.step for s in sh.states]
    assert [s for n, s in seen if n == "fe"] == [s.step for s in fe.states]
    assert sh.completed and sh.stats and sh.notes and sh.events == [dict(e) for e in sh.events]
    assert all(s.solution is not None for s in sh.states)
    # the child's log records come back through this process's loggers
    assert any(r.name.startswith("shooting_ref") for r in caplog.records)


def _failing_shooting(monkeypatch, how):
    import shooting_ref

    real = shooting_ref.trace_path

    def trace(scene, on_state=None, on_event=None, **kw):
        def on(state):
            on_state(state)
            if state.step == 3:
                if how == "die":
                    os._exit(9)
                raise MemoryError()
        return real(scene, on_state=on, on_event=on_event, **kw)

    monkeypatch.setattr(shooting_ref, "trace_path", trace)


@pytest.mark.slow
@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_a_failing_shooting_path_ends_as_in_the_sequential_run(tmp_path, monkeypatch, capsys):
    _failing_shooting(monkeypatch, "raise")
    seq = _compare(tmp_path, "seq", False, monkeypatch, code=3)
    con = _compare(tmp_path, "con", True, monkeypatch, code=3)
    _same_comparison(con, seq)
    assert _events(con / "shooting")[-1] == "stopped"
    assert "out of memory" in _rows(con / "shooting" / "events.csv")[-1][-1]


@pytest.mark.slow
@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_a_shooting_process_that_dies_is_a_stopped_path_and_resumes(sequential, tmp_path, monkeypatch,
                                                                    capsys):
    _failing_shooting(monkeypatch, "die")
    out = _compare(tmp_path, "con", True, monkeypatch, code=3)
    err = capsys.readouterr().err
    assert "the shooting process ended before its path did (exit status 9)" in err
    assert _events(out / "shooting")[-1] == "stopped"
    assert_same_folder(out / "fe", sequential / "fe")
    monkeypatch.undo()
    monkeypatch.setattr(compare_mod, "concurrent_available", lambda: True)
    assert main(["-q", "compare", *SMALL, "--out", str(out), "--resume"]) == 0
    _same_comparison(out, sequential)


@pytest.mark.slow
@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_an_interrupt_of_the_fe_path_stops_both_and_the_folder_resumes(sequential, tmp_path,
                                                                      monkeypatch, capsys):
    import fem_torus.fe as fe

    real = fe.trace_path

    def trace(scene, on_state=None, on_event=None, **kw):
        def on(state):
            on_state(state)
            if state.step == 5:
                time.sleep(0.5)  # the shooting path is under way
                raise KeyboardInterrupt
        return real(scene, on_state=on, on_event=on_event, **kw)

    monkeypatch.setattr(fe, "trace_path", trace)
    out = _compare(tmp_path, "con", True, monkeypatch, code=130)
    assert "interrupted" in capsys.readouterr().err
    assert "stopped" not in _events(out / "fe")
    if (out / "shooting" / "events.csv").exists():
        assert "stopped" not in _events(out / "shooting")
    assert not (out / "compare.csv").exists()
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp") or p.name == "states.part"]
    monkeypatch.setattr(fe, "trace_path", real)
    assert main(["-q", "compare", *SMALL, "--out", str(out), "--resume"]) == 0
    _same_comparison(out, sequential)


@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_a_refused_fe_folder_leaves_the_shooting_folder_untouched(tmp_path, monkeypatch, capsys):
    out = tmp_path / "c"
    (out / "fe").mkdir(parents=True)
    os.mkfifo(out / "fe" / "path.csv")
    monkeypatch.setattr(compare_mod, "concurrent_available", lambda: True)
    assert main(["-q", "compare", *SMALL, "--out", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (out / "shooting").exists()


@pytest.mark.slow
@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
@pytest.mark.parametrize("delay", [0.3, 0.8, 1.5])
def test_ctrl_c_of_a_concurrent_compare_is_an_interrupt(sequential, tmp_path, delay):
    out = tmp_path / "c"
    code = "import sys; from fem_torus.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, "-q", "compare", *SMALL, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    if proc.returncode == 0:  # finished first
        _same_comparison(out, sequential)
        return
    assert proc.returncode in (130, -signal.SIGINT), err
    assert len(err.strip().splitlines()) <= 1 and "Traceback" not in err, err
    for side in ("fe", "shooting"):
        if (out / side / "events.csv").exists():
            assert "stopped" not in _events(out / side)
    if out.exists():
        assert main(["-q", "compare", *SMALL, "--out", str(out), "--resume"]) == 0
        _same_comparison(out, sequential)


_INTERRUPT_AT_START = """
import sys, threading
import fem_torus.compare as compare_mod
from fem_torus.scene import load_scene

class Interrupting(threading.Thread):
    def start(self):  # Ctrl-C right after the shooting thread has started
        super().start()
        if self.name == "compare-shooting":
            raise KeyboardInterrupt

compare_mod.threading.Thread = Interrupting
scene = load_scene("paper-compliant-k20-C0.3", ["fe.elements=16", "path.P_max=1", "output.at_P=[1.0]"])
try:
    compare_mod._run_concurrently(scene, __import__("pathlib").Path(sys.argv[1]), False, None, None)
except KeyboardInterrupt:
    print("interrupted")
"""


@pytest.mark.skipif(not compare_mod.concurrent_available(), reason="needs fork and two cores")
def test_an_interrupt_as_the_shooting_thread_starts_ends_the_compare(tmp_path):
    # the shooting thread waits for the FE path to start or end; an interrupt before the FE
    # path's own try block must still release it, or the process never exits (it hung once)
    proc = subprocess.run([sys.executable, "-c", _INTERRUPT_AT_START, str(tmp_path / "c")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "interrupted", proc.stderr
