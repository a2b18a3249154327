"""Fault injection: resume across every event and leg, signals, files that are not what they seem.

Each kind has a fast test; the slow tier kills runs at random writes around every event
boundary and leg (both solvers, and ``compare``) and interrupts them at random times. A
resumed folder is compared with an uninterrupted run's, file by file, to 1e-12 relative
(:func:`test_output_folders.assert_same_folder`): the same program from the same stored
floats, so a lost, doubled or out-of-order row or event differs at O(1).
"""

from __future__ import annotations

import csv
import os
import random
import shutil
import signal
import subprocess
import sys
import time

import pytest
from test_output_folders import KILLED, assert_same_folder, run_killed, write_log

from fem_torus.cli import main

# the compliant rim to its onset (P = 5.19): the path ends at an event
ONSET = ["paper-compliant-k20-C0.3", "--set", "fe.elements=16", "--set", "output.at_P=[1.0]"]
# the free torus past its onset (P = 5.22), relaxed: a taut leg, the onset, a relaxed leg
RELAXED = ["paper-free-C0.3", "--set", "fe.elements=24", "--set", "path.stop_at_wrinkling=false",
           "--set", "path.P_max=5.3", "--set", "output.at_P=[5.25]", "--set", "output.at_rho0=[]",
           "--set", "path.rho0_max=20"]
# the Gent law with a short chain (Jm = 5): the path ends at the chain-limit stop (exit 3)
CHAIN = ["free-gent", "--set", "material.Jm=5", "--set", "path.rho0_max=10", "--set",
         "output.at_P=[1.0]", "--set", "output.at_rho0=[]", "--set", "fe.elements=16",
         "--set", "fe.ds_max=2"]
# the rigid rim with a lift-off (the membrane leaves the rim, then the path goes on free)
LIFTOFF = ["paper-rigid-C0.3", "--set", "torus.r=0.3", "--set", "material.C2=0", "--set",
           "path.rho0_max=1.75", "--set", "output.at_P=[1.0]", "--set", "fe.elements=32"]


def _events(folder) -> list[str]:
    with open(folder / "events.csv", newline="", encoding="utf-8") as fh:
        return [row[0] for row in list(csv.reader(fh))[1:]]


def _copy(src, dst):
    shutil.copytree(src, dst)
    (dst / ".lock").unlink(missing_ok=True)
    return dst


# -- kind 1: resume past a located event --------------------------------------------------------


#: the shooting reference's share of a kind runs in the slow tier (seconds a run)
BOTH = ["solve", pytest.param("shoot", marks=pytest.mark.slow)]


@pytest.mark.parametrize("command", BOTH)
def test_a_run_ended_at_its_onset_resumes_to_the_same_folder(command, tmp_path):
    out = tmp_path / "run"
    assert main([command, *ONSET, "--out", str(out)]) == 0
    assert _events(out)[-1] == "wrinkling_onset"
    before = _copy(out, tmp_path / "before")
    # nothing to add: the event row stays (it used to be cut off by the resume)
    assert main([command, *ONSET, "--out", str(out), "--resume"]) == 0
    assert_same_folder(out, before)


@pytest.mark.parametrize("command", BOTH)
def test_a_run_stopped_at_the_onset_resumes_relaxed_as_the_uninterrupted_run(command, tmp_path):
    full = tmp_path / "full"
    assert main([command, *RELAXED, "--out", str(full)]) == 0
    out = tmp_path / "run"
    stop = ["--set", "path.stop_at_wrinkling=true"]
    assert main([command, *RELAXED, *stop, "--out", str(out)]) == 0
    assert _events(out)[-1] == "wrinkling_onset"
    # continued with the scene's own [path] table: on relaxed from the onset
    assert main([command, *RELAXED, "--out", str(out), "--resume"]) == 0
    assert_same_folder(out, full)
    with open(out / "path.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert int(rows[-1]["n_wrinkled_regions"]) == 1 and rows[-1]["unrelaxed"] == "0"


@pytest.mark.parametrize("command", BOTH)
def test_a_chain_limit_stop_resumes_to_the_same_stop(command, tmp_path):
    out = tmp_path / "run"
    assert main([command, *CHAIN, "--out", str(out)]) == 3
    assert _events(out)[-2:] == ["chain_limit", "stopped"]  # in both solvers
    before = _copy(out, tmp_path / "before")
    # the stop is the path's end: a resume stops there again, with the same files and exit 3
    assert main([command, *CHAIN, "--out", str(out), "--resume"]) == 3
    assert_same_folder(out, before)


@pytest.mark.slow
def test_kills_at_the_writes_around_an_event_resume_to_the_uninterrupted_run(tmp_path,
                                                                             monkeypatch):
    argv = ["solve", *RELAXED]
    log = write_log(monkeypatch, [*argv, "--out", str(tmp_path / "full")])
    event_writes = [i for i, (name, data) in enumerate(log)
                    if name == "events.csv" and not data.startswith(b"kind,")]
    assert len(event_writes) >= 2  # the onset and the wrinkled region
    k = event_writes[0]  # the write of the onset event (the first after the header)
    for j, kill in enumerate((k, k + 1)):  # the event's write (torn), the write after it
        out = tmp_path / f"k{j}"
        assert run_killed([*argv, "--out", str(out)], kill_at=kill + 1, torn=j == 0) == KILLED
        assert main([*argv, "--out", str(out), "--resume"]) == 0
        assert_same_folder(out, tmp_path / "full")


@pytest.mark.slow
@pytest.mark.parametrize("command", ["solve", "shoot"])
@pytest.mark.parametrize("scene", ["relaxed", "chain", "liftoff"])
def test_random_kills_across_events_and_legs_resume_to_the_uninterrupted_run(command, scene,
                                                                             tmp_path,
                                                                             monkeypatch):
    args = {"relaxed": RELAXED, "chain": CHAIN, "liftoff": LIFTOFF}[scene]
    argv = [command, *args]
    end = 3 if scene == "chain" else 0
    log = write_log(monkeypatch, [*argv, "--out", str(tmp_path / "full")], end)
    names = [name for name, _ in log]
    events = [i for i, n in enumerate(names) if n == "events.csv"][1:]
    assert events, f"{scene}: no event"
    rng = random.Random(hash((command, scene)) % 1000)
    kills = sorted({*(i + d for i in events for d in (0, 1)),
                    *rng.sample(range(3, len(log)), 4)})
    kills = [k for k in kills if 1 <= k < len(log)][:10]
    for j, kill in enumerate(kills):
        out = tmp_path / f"k{j}"
        assert run_killed([*argv, "--out", str(out)], kill_at=kill + 1, torn=bool(j % 2)) == KILLED
        code = run_killed([*argv, "--out", str(out), "--resume"], kill_at=rng.randrange(1, 6))
        assert code in (KILLED, end)
        assert main([*argv, "--out", str(out), "--resume"]) == end, (scene, kill)
        assert_same_folder(out, tmp_path / "full")


@pytest.mark.slow
def test_a_killed_compare_resumes_to_the_uninterrupted_comparison(tmp_path, monkeypatch):
    argv = ["compare", *RELAXED]
    log = write_log(monkeypatch, [*argv, "--out", str(tmp_path / "full")])
    rng = random.Random(7)
    for j, kill in enumerate(sorted(rng.sample(range(3, len(log)), 3))):
        out = tmp_path / f"k{j}"
        assert run_killed([*argv, "--out", str(out)], kill_at=kill, torn=True) == KILLED
        assert main([*argv, "--out", str(out), "--resume"]) == 0
        for side in ("fe", "shooting"):
            assert_same_folder(out / side, tmp_path / "full" / side)
        with open(out / "compare.csv") as a, open(tmp_path / "full" / "compare.csv") as b:
            ra, rb = list(csv.reader(a)), list(csv.reader(b))
        assert [r[:2] for r in ra] == [r[:2] for r in rb]
        for x, y in zip(ra[1:], rb[1:], strict=True):
            if x[2] and y[2]:
                assert float(x[2]) == pytest.approx(float(y[2]), rel=1e-12, abs=1e-14)


# -- kind 2: signals ------------------------------------------------------------------------------


def _interrupted_run(argv, out, delay):
    """Run ``fem-torus argv --out out`` and send it SIGINT after ``delay`` s: (exit status,
    its stderr)."""
    command = "import sys; from fem_torus.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", command, "-q", *argv, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err


def _check_interrupt(code, err, out, full, argv, end=0):
    if code == end and not err.strip():  # finished before the signal came
        assert_same_folder(out, full)
        return
    if code == end and "Exception ignored" in err and "KeyboardInterrupt" in err:
        # the signal landed in a callback of Python's import machinery, which drops it with
        # that message (nothing of the program's can catch it): the run went on and its
        # folder must be the whole uninterrupted one
        assert_same_folder(out, full)
        return
    # an interrupt: exit 130 (or killed by SIGINT before the program had started), one line,
    # no stopped event, and the folder resumes to the uninterrupted run
    assert code in (130, -signal.SIGINT), err
    assert len(err.strip().splitlines()) <= 1 and "Traceback" not in err, err
    if (out / "events.csv").exists():
        assert "stopped" not in _events(out)
    if (out / "scene.toml").exists():
        assert main([*argv, "--out", str(out), "--resume"]) == end
        assert_same_folder(out, full)


def test_an_interrupt_surfacing_as_another_error_is_an_interrupt(tmp_path, monkeypatch, capsys):
    """A Ctrl-C inside compiled code comes back as a SystemError whose cause is the
    KeyboardInterrupt: the run ends as an interrupt (130, no stopped event), not a failure."""
    from fem_torus.app import Solver

    real = Solver.trace_path

    def compiled(self, scene, on_state=None, on_event=None, resume=None):
        def on(state):
            on_state(state)
            if state.step == 4:
                try:
                    raise KeyboardInterrupt
                except KeyboardInterrupt as exc:
                    raise SystemError("returned a result with an exception set") from exc
        return real(self, scene, on_state=on, on_event=on_event, resume=resume)

    monkeypatch.setattr(Solver, "trace_path", compiled)
    out = tmp_path / "run"
    assert main(["solve", *ONSET, "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert "stopped" not in _events(out)
    monkeypatch.setattr(Solver, "trace_path", real)
    assert main(["solve", *ONSET, "--out", str(out), "--resume"]) == 0
    assert main(["solve", *ONSET, "--out", str(tmp_path / "full")]) == 0
    assert_same_folder(out, tmp_path / "full")


@pytest.mark.slow
def test_ctrl_c_is_an_interrupt_and_the_folder_resumes(tmp_path):
    argv = ["shoot", *ONSET]
    full = tmp_path / "full"
    assert main([*argv, "--out", str(full)]) == 0
    for j, delay in enumerate((1.2, 1.6)):  # past start-up: inside the compiled integrator
        out = tmp_path / f"i{j}"
        code, err = _interrupted_run(argv, out, delay)
        _check_interrupt(code, err, out, full, argv)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["solve", "shoot"])
def test_signals_at_random_times(command, tmp_path):
    argv = [command, *RELAXED]
    full = tmp_path / "full"
    t0 = time.perf_counter()
    assert main([*argv, "--out", str(full)]) == 0
    wall = time.perf_counter() - t0
    rng = random.Random(99)
    for j in range(6):
        out = tmp_path / f"i{j}"
        code, err = _interrupted_run(argv, out, rng.uniform(0.2, 1.2 + 1.5 * wall))
        _check_interrupt(code, err, out, full, argv)


# -- kind 3: files that are not what they seem -----------------------------------------------------


@pytest.mark.parametrize("name", ["path.csv", "events.csv", "states.part", ".lock"])
def test_a_fifo_or_a_link_in_the_folder_is_refused_not_followed(name, tmp_path, capsys):
    outside = tmp_path / "outside.txt"
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / name).symlink_to(outside)
    assert main(["solve", *ONSET, "--out", str(linked)]) == 2
    assert not outside.exists()  # nothing written through the link
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "symbolic link" in err and name in err
    fifo = tmp_path / "fifo"
    fifo.mkdir()
    os.mkfifo(fifo / name)
    t0 = time.perf_counter()
    assert main(["solve", *ONSET, "--out", str(fifo)]) == 2  # at once: never blocks on it
    assert time.perf_counter() - t0 < 10
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "FIFO" in err


def test_a_dangling_link_as_out_is_named(tmp_path, capsys):
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "missing")
    assert main(["solve", *ONSET, "--out", str(link)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not exist" in err and "missing" in err


def test_a_mesh_file_changed_in_place_is_not_resumed_on(tmp_path, capsys):
    """The writer records the mesh file's digest (``mesh.sha256``); a resume after the file
    changed under its name is refused in one line, the folder untouched."""
    import hashlib

    from test_faults_sweep import _mesh_copy, _move_node

    mesh = _mesh_copy(tmp_path)
    argv = ["solve", "paper-free-C0.3", "--set", f"fe.mesh={mesh}", "--set", "path.P_max=1",
            "--set", "output.at_P=[1.0]", "--set", "output.at_rho0=[]"]
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 0
    digest = hashlib.sha256(mesh.read_bytes()).hexdigest()
    assert (out / "mesh.sha256").read_text().split()[0] == digest
    _move_node(mesh)
    before = (out / "path.csv").read_bytes()
    capsys.readouterr()
    assert main([*argv, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fe.mesh" in err and "has changed" in err
    assert (out / "path.csv").read_bytes() == before


@pytest.mark.parametrize("damage", [
    "torn inner row", "fifo", *(pytest.param(d, marks=pytest.mark.slow)
                                for d in ("torn last row", "not utf-8", "bad scene",
                                          "garbage states"))])
def test_plot_and_render_of_a_damaged_folder_work_or_refuse_in_one_line(damage, tmp_path,
                                                                        capsys):
    out = tmp_path / "run"
    assert main(["solve", *ONSET, "--out", str(out)]) == 0
    n_rows = len(open(out / "path.csv").read().splitlines()) - 1
    path = out / "path.csv"
    if damage == "torn last row":  # a kill in the middle of the last row's write
        path.write_bytes(path.read_bytes()[:-40])
    elif damage == "torn inner row":
        lines = path.read_text().splitlines(keepends=True)
        lines[3] = lines[3][:20] + "\n"
        path.write_text("".join(lines))
    elif damage == "not utf-8":
        path.write_bytes(path.read_bytes() + b"\xff\xfe")
    elif damage == "fifo":
        (out / "events.csv").unlink()
        os.mkfifo(out / "events.csv")
    elif damage == "bad scene":
        (out / "scene.toml").write_text("[torus\n")
    else:
        (out / "states.npz").write_bytes(b"garbage")
    capsys.readouterr()
    t0 = time.perf_counter()
    code = main(["plot", str(out), "--out", str(tmp_path / "figs")])
    err = capsys.readouterr().err.strip()
    assert time.perf_counter() - t0 < 60  # never blocks (a FIFO)
    assert "Traceback" not in err
    if damage in ("torn last row", "garbage states"):
        assert code == 0  # the whole rows are drawn (the torn one left out, with a warning)
        if damage == "torn last row":
            from fem_torus.results import read_folder

            assert len(read_folder(out).rows()) == n_rows - 1
    else:
        assert code == 2 and len(err.splitlines()) == 1, err
        word = {"torn inner row": "damaged", "not utf-8": "utf-8", "fifo": "FIFO",
                "bad scene": "TOML"}[damage]
        assert word in err, err
    code = main(["render", str(out), "--out", str(tmp_path / "r.png")])
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and (code == 0 or len(err.splitlines()) == 1), err


def test_the_command_line_starts_without_what_it_does_not_use():
    """``--help`` loads no numpy and ``scenes`` none of the solvers, writers or figures: the
    start is short, and a Ctrl-C during it meets the command line's own handler."""
    code = ("import sys, io, contextlib; from fem_torus.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n"
            "        status = main(sys.argv[1:])\n"
            "    except SystemExit as done:  # --help\n"
            "        status = done.code\n"
            "heavy = ('numpy', 'fem_torus.app', 'fem_torus.output', 'fem_torus.plots', "
            "'fem_torus.render', 'multiprocessing', 'meshio', 'scipy')\n"
            "print(status, *[m for m in heavy if m in sys.modules])")
    for argv, allowed in ((["--help"], set()), (["scenes"], {"numpy"}),
                          (["scenes", "--keys"], {"numpy"})):
        out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True,
                             text=True, check=True).stdout.split()
        assert out[0] == "0" and set(out[1:]) <= allowed, (argv, out)


def test_an_interrupt_while_the_command_line_loads_is_exit_130(monkeypatch, capsys):
    import fem_torus.cli as cli

    def loading(command=None):
        raise KeyboardInterrupt  # as if Ctrl-C came while a command's modules load

    monkeypatch.setattr(cli, "build_parser", loading)
    assert cli.main(["solve", "paper-free-C0.3"]) == 130
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and "interrupted" in err
