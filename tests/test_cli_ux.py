"""What a new user trips over: options after the command, folders of another command, the
suggestions of NotOnPath, a comparable measure of the wrinkled region."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from fem_torus import load_scene
from fem_torus.cli import main
from fem_torus.fe import trace_path
from fem_torus.results import NotOnPath, read_folder
from fem_torus.wrinkling import fraction_below

SMALL = ["paper-free-C0.3", "--set", "path.P_max=1", "--set", "output.at_P=[1.0]",
         "--set", "fe.elements=16"]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "fem_torus.cli", *args], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.slow
def test_quiet_and_verbose_after_the_command(tmp_path):
    """``-q`` after the command silences progress and warnings as before it; ``-v`` after it
    logs at info level (the scene that was read)."""
    quiet = _cli("solve", *SMALL, "--out", str(tmp_path / "q"), "-q")
    assert quiet.returncode == 0 and quiet.stderr == ""
    loud = _cli("solve", *SMALL, "--out", str(tmp_path / "v"), "-v")
    assert loud.returncode == 0 and "INFO fem_torus.scene" in loud.stderr
    # a value of --set is not an option, wherever it stands
    bad = _cli("solve", "paper-free-C0.3", "--set", "-q", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "--set" in bad.stderr


@pytest.mark.slow
def test_solve_into_a_compare_folder_refuses_in_one_line(tmp_path, capsys):
    """A path command into a folder of another command (a compare's, the other solver's)
    refuses with one line naming it and writes nothing; the same command again is fine."""
    out = tmp_path / "cmp"
    assert main(["-q", "compare", *SMALL, "--out", str(out)]) == 0
    before = sorted(p.name for p in out.iterdir())
    capsys.readouterr()
    assert main(["solve", *SMALL, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fem-torus compare" in err[0] and "compare.csv" in err[0]
    assert sorted(p.name for p in out.iterdir()) == before
    assert main(["shoot", *SMALL, "--out", str(out / "fe")]) == 2
    assert "fem-torus solve" in capsys.readouterr().err
    assert main(["-q", "solve", *SMALL, "--out", str(out / "fe")]) == 0
    assert main(["-q", "compare", *SMALL, "--out", str(out)]) == 0
    assert len(read_folder(out / "fe").states) > 0


def test_not_on_path_suggests_only_what_the_scene_accepts():
    """Inside the path's range the message suggests adding the value to output.at_P, unless
    the scene would reject it (below the smallest pressure: then it says why); beyond the
    range it suggests nothing a list of requested states could honour."""
    res = trace_path(load_scene("paper-free-C0.3", ["path.P_max=1", "output.at_P=[1.0]",
                                                    "fe.elements=16"]))
    with pytest.raises(NotOnPath, match="add 0.7 to output.at_P"):
        res.at(P=0.7)
    with pytest.raises(NotOnPath, match=r"cannot land one there: .*must be >= 1e-6") as info:
        res.at(P=1e-7)
    assert "add" not in str(info.value)
    with pytest.raises(NotOnPath, match="does not reach 2"):
        res.at(P=2.0)


@pytest.mark.slow
def test_wrinkled_fraction_is_a_length_of_the_meridian():
    """``wrinkled_fraction``: the linear margin's negative part per pi. One interval from
    m = -1 to +1 is half negative; a relaxed state's region [theta_w, pi] gives
    (pi - theta_w) / pi to the interpolation error, O(h^2) (below 1e-4 on 128 P2
    elements); the counts n_wrinkled are of other points and differ from it."""
    assert fraction_below([0.0, math.pi], [-1.0, 1.0]) == pytest.approx(0.5, abs=1e-15)
    assert fraction_below([0.0, math.pi / 2, math.pi], [1.0, 1.0, -1.0]) == pytest.approx(0.25)
    scene = load_scene("paper-compliant-k20-C0.3", ["path.stop_at_wrinkling=false",
                                                    "path.P_max=5.4", "output.at_P=[5.3]"])
    row = trace_path(scene).at(P=5.3).row()
    assert row["wrinkled_fraction"] == pytest.approx((math.pi - row["wrinkled_from"]) / math.pi,
                                                     abs=1e-4)
    assert row["slack_fraction"] == 0.0


@pytest.mark.slow
def test_wrinkled_fraction_agrees_between_the_solvers():
    """The fraction is measured the same way on either solver's meridian points: FE and
    shooting agree to the O(h^2) of their point spacing (1e-3 of the fraction)."""
    from shooting_ref import trace_path as shoot

    scene = load_scene("paper-compliant-k20-C0.3", ["path.stop_at_wrinkling=false",
                                                    "path.P_max=5.4", "output.at_P=[5.3]"])
    a = trace_path(scene).at(P=5.3).row()
    b = shoot(scene).at(P=5.3).row()
    assert a["wrinkled_fraction"] == pytest.approx(b["wrinkled_fraction"], rel=1e-3)


@pytest.mark.slow
def test_compare_compares_the_event_states(tmp_path):
    """compare.csv has rows for the located events too: the neo-Hookean pressure maximum
    (a limit point under pressure control: FE of 64 elements against shooting, P within 1e-6,
    the located states' discretisation error), paired by kind in path order."""
    from fem_torus.compare import compare_results
    from shooting_ref import trace_path as shoot

    scene = load_scene("free-neo-hookean", ["path.rho0_max=2.2", "output.at_rho0=[2.1]",
                                            "output.at_P=[]", "fe.elements=64"])
    rows = compare_results(trace_path(scene), shoot(scene), scene)
    by = {(r.state, r.quantity): r for r in rows}
    assert by[("limit_point", "P")].verified
    assert by[("limit_point", "P")].rel_diff < 1e-6
    assert by[("limit_point", "P")].shooting == pytest.approx(3.0010024, abs=1e-7)
    assert by[("rho0=2.1", "rho0")].rel_diff < 1e-12


def test_an_interrupted_stability_study_keeps_its_finished_cases(tmp_path, capsys, monkeypatch):
    """Each finished case's rows are in stability.csv as soon as it is done; Ctrl-C during the
    next case says how many finished cases the file holds (exit 130), and the status line
    names the run going on, not the last finished one."""
    from fem_torus.studies import stability

    seen = []

    def fake(case, solver, limit_s):
        if case.name == stability.CASES[1].name:
            raise KeyboardInterrupt
        return {"converged": 1, "status": "ok", "steps": 3, "newton_iters": 9, "step_cuts": 0,
                "max_lam1": 1.5, "wall_s": 0.01, "reason": "", "requested": []}

    monkeypatch.setattr(stability, "_run_limited", fake)
    monkeypatch.setattr(stability, "run_stability", _spy(stability.run_stability, seen))
    names = ",".join(c.name for c in stability.CASES[:3])
    assert main(["study", "stability", "--cases", names, "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert "interrupted; the 1 finished case is in" in err
    rows = (tmp_path / "stability.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith(stability.CASES[0].name)  # header + FE + shooting
    assert seen[:3] == [(stability.CASES[0].name, "fe"), (stability.CASES[0].name, "shooting"),
                        (stability.CASES[1].name, "fe")]


def _spy(run, seen):
    def wrapped(cases, limit_s, progress, starting):
        def start(case, solver):
            seen.append((case, solver))
            starting(case, solver)

        return run(cases, limit_s=limit_s, progress=progress, starting=start)

    return wrapped


def test_the_start_says_what_it_does_before_the_first_state(monkeypatch):
    """The progress line of a path shows the shooting start's homotopy (the
    ``shooting_ref.progress`` logger) until the first state past P = 0 arrives."""
    import logging
    from types import SimpleNamespace

    from fem_torus.cli import _PathProgress

    scene = load_scene("paper-compliant-k20-C0.3")
    row = {"P": 0.0, "rho0": 1.5, "volume": 4.93}
    with _PathProgress(scene) as show:
        show("shooting", SimpleNamespace(P=0.0, row=lambda: row))
        logging.getLogger("shooting_ref.progress").info("homotopy k = %.3g of %.3g", 1e3, 1e8)
        bar = show.current[1]
        assert bar.values["start"] == "homotopy k = 1e+03 of 1e+08"
        show("shooting", SimpleNamespace(P=0.01, row=lambda: {**row, "P": 0.01}))
        assert "start" not in bar.values


def test_a_slow_first_integration_says_it_is_compiling(monkeypatch, caplog):
    """A first call of the compiled integrator still running after the watch's delay logs,
    once per process, that it is compiling (the first shooting run's silent minute)."""
    import time as _time

    from shooting_ref import lanes

    if not lanes.USE_KERNEL:
        pytest.skip("numba is not installed: nothing is compiled")
    monkeypatch.setattr(lanes, "_COMPILE_NOTE_S", 0.01)
    monkeypatch.setattr(lanes, "_called", set())
    monkeypatch.setattr(lanes, "_said", lanes.threading.Event())
    real = lanes.kernel.integrate
    calls = []

    def slow(*args, **kwargs):  # the first call as slow as a compilation, the rest as they are
        if not calls:
            _time.sleep(0.2)
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(lanes.kernel, "integrate", slow)
    from shooting_ref import trace_path as shoot

    with caplog.at_level("WARNING", logger="shooting_ref"):
        shoot(load_scene("paper-free-C0.3", ["path.P_max=0.2", "output.at_P=[0.1]"]))
    said = [r for r in caplog.records if "compiling the shooting integrator" in r.getMessage()]
    assert len(said) == 1


def test_the_fe_benchmark_compares_reported_states():
    """``bench fe``'s accuracy column reads the FE state behind each reported one (it failed
    with an AttributeError on the result's states): the same path gives 0 to rounding, a coarser mesh the
    difference of its nodal rho (below 1e-4 on 16 P2 elements at P = 1)."""
    from fem_torus.fe.bench import _rho_error

    scene = load_scene("paper-free-C0.3", ["path.P_max=1", "output.at_P=[1.0]", "output.at_rho0=[]"])
    fine = trace_path(scene.replace(**{"fe.elements": 64}))
    assert _rho_error(fine, fine) < 1e-15  # (evaluated at its own nodes: rounding)
    coarse = trace_path(scene.replace(**{"fe.elements": 16}))
    assert 0.0 < _rho_error(coarse, fine) < 1e-4
