"""Output folders never lose or mix data: kills at any write, resume, damage, locks, faults.

A run is "killed" in a forked child at its k-th write to the output folder (every append and
every temporary file goes through ``fem_torus.output._write_all``), optionally after writing
half of that write (a torn row or record). The folder is then resumed in this process and
compared with an uninterrupted run: same rows, events and saved states to 1e-12 relative
(the same program from the same stored floats; a lost, doubled or out-of-order row differs
at O(1)).
"""

from __future__ import annotations

import csv
import errno
import os
import random

import numpy as np
import pytest

import fem_torus.output as output
from fem_torus.cli import main
from fem_torus.output import PathWriter, read_states
from fem_torus.pipeline import ResultStage

KILLED = 77

# FE: taut start at P = 0.5 (P_max / 2), so at_P = 0.2 lies on the down-leg below it, 0.7 and
# 1.0 on the up-leg; 16 elements keep a run at a few tenths of a second
FE = ["solve", "paper-compliant-k20-C0.3", "--set", "fe.elements=16", "--set", "path.P_max=1",
      "--set", "output.at_P=[0.2, 0.7, 1.0]"]
SHOOT = ["shoot", "paper-free-C0.3", "--set", "path.rho0_max=2.2", "--set", "output.at_P=[1.0]",
         "--set", "output.at_rho0=[2.0]"]


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def _as_numbers(rows):
    out = []
    for r in rows:
        vals = []
        for v in r:
            try:
                vals.append(float(v))
            except ValueError:
                vals.append(v)
        out.append(vals)
    return out


def assert_same_folder(got, expected):
    """Rows, events and saved states of two output folders agree to 1e-12; nothing stray."""
    for name in ("path.csv", "events.csv"):
        a, b = _as_numbers(_rows(got / name)), _as_numbers(_rows(expected / name))
        assert len(a) == len(b), f"{name}: {len(a)} rows, expected {len(b)}"
        for ra, rb in zip(a, b, strict=True):
            assert len(ra) == len(rb)
            for va, vb in zip(ra, rb, strict=True):
                if isinstance(vb, float):
                    assert va == pytest.approx(vb, rel=1e-12, abs=1e-14), name
                else:
                    assert va == vb, name
    sa, sb = read_states(got), read_states(expected)
    assert sorted(sa) == sorted(sb)
    for key in sb:
        np.testing.assert_allclose(sa[key], sb[key], rtol=1e-12, atol=1e-14, err_msg=key)
    assert not (got / output.STATES_PART).exists()
    assert not [p.name for p in got.iterdir() if p.name.endswith(".tmp")]


def run_killed(argv, kill_at, torn=False):
    """Run ``fem-torus argv`` in a forked child killed at its ``kill_at``-th write."""
    pid = os.fork()
    if pid == 0:  # the child never returns into pytest
        code = 99
        try:
            real, count = output._write_all, [0]

            def faulty(fd, data):
                count[0] += 1
                if count[0] == kill_at:
                    if torn:
                        real(fd, bytes(data)[: max(1, len(data) // 2)])
                    os._exit(KILLED)
                real(fd, data)

            output._write_all = faulty
            code = main(argv)
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def write_log(monkeypatch, argv, code=0):
    """(file name, bytes) of every write of an uninterrupted run (ending with exit status
    ``code``), in order."""
    real, log = output._write_all, []

    def recording(fd, data):
        log.append((os.path.basename(os.readlink(f"/proc/self/fd/{fd}")), bytes(data)))
        real(fd, data)

    monkeypatch.setattr(output, "_write_all", recording)
    assert main(argv) == code
    monkeypatch.setattr(output, "_write_all", real)
    return log


def count_writes(monkeypatch, argv):
    real, count = output._write_all, [0]

    def counting(fd, data):
        count[0] += 1
        real(fd, data)

    monkeypatch.setattr(output, "_write_all", counting)
    assert main(argv) == 0
    monkeypatch.setattr(output, "_write_all", real)
    return count[0]


@pytest.fixture(scope="module")
def fe_full(tmp_path_factory):
    out = tmp_path_factory.mktemp("fe") / "full"
    assert main([*FE, "--out", str(out)]) == 0
    return out


def _down_leg_rows(folder):
    """Steps of the rows below the taut start (written after the down-leg is traced)."""
    rows = _rows(folder / "path.csv")
    P = [float(r[1]) for r in rows[1:]]
    top = int(np.argmax(np.array(P) >= 0.5 - 1e-12))  # the taut start, P = 0.5
    return list(range(1, top))


# -- class 3: resume after a kill at any write --------------------------------------------------------


def test_kill_inside_the_down_leg_and_right_after_a_resume(fe_full, tmp_path, monkeypatch):
    down = _down_leg_rows(fe_full)
    assert len(down) >= 4 and any(abs(float(r[1]) - 0.2) < 1e-12
                                  for r in _rows(fe_full / "path.csv")[1:])
    out = tmp_path / "run"
    args = [*FE, "--out", str(out)]
    log = write_log(monkeypatch, [*FE, "--out", str(tmp_path / "log")])
    # the write of the row of the 3rd down-leg state: killed half-way through it (torn)
    k = 1 + next(i for i, (name, data) in enumerate(log)
                 if name == "path.csv" and data.startswith(f"{down[2]},".encode()))
    assert run_killed(args, kill_at=k, torn=True) == KILLED
    rows = _rows(out / "path.csv")
    assert 1 < len(rows) - 1 < len(_rows(fe_full / "path.csv")) - 1
    assert not (out / output.CHECKPOINT).exists()  # no accepted point yet: a fresh start
    # the resumed run is killed right after it reopened (cut) the files: at its first write
    assert run_killed([*args, "--resume"], kill_at=1) == KILLED
    assert main([*args, "--resume"]) == 0
    assert_same_folder(out, fe_full)


def test_kill_at_random_writes_then_resume_equals_the_uninterrupted_run(fe_full, tmp_path,
                                                                        monkeypatch):
    n = count_writes(monkeypatch, [*FE, "--out", str(tmp_path / "count")])
    assert n > 20
    rng = random.Random(12)
    for i, k in enumerate(sorted(rng.sample(range(3, n), 3))):
        out = tmp_path / f"k{i}"
        args = [*FE, "--out", str(out)]
        assert run_killed(args, kill_at=k, torn=bool(i % 2)) == KILLED
        # a second kill at a random write of the resumed run, then the last resume
        assert run_killed([*args, "--resume"], kill_at=rng.randrange(1, 8)) == KILLED
        assert main([*args, "--resume"]) == 0, k
        assert_same_folder(out, fe_full)


@pytest.mark.slow
@pytest.mark.parametrize("argv", [FE, SHOOT], ids=["fe", "shooting"])
def test_many_random_kills_both_solvers(argv, tmp_path, monkeypatch):
    full = tmp_path / "full"
    n = count_writes(monkeypatch, [*argv, "--out", str(full)])
    rng = random.Random(2026)
    out = tmp_path / "run"
    args = [*argv, "--out", str(out)]
    assert run_killed(args, kill_at=rng.randrange(3, n), torn=True) == KILLED
    for i in range(6):  # resume after resume, each killed at a random write
        code = run_killed([*args, "--resume"], kill_at=rng.randrange(1, n // 3), torn=bool(i % 2))
        assert code in (KILLED, 0)
    assert main([*args, "--resume"]) == 0
    assert_same_folder(out, full)


def test_a_run_stopped_inside_the_down_leg_resumes_to_the_whole_path(fe_full, tmp_path):
    out = tmp_path / "short"
    args = [*FE, "--out", str(out)]
    assert main([*args, "--set", "path.max_steps=3"]) == 3  # the budget ends in the down-leg
    assert len(_rows(out / "path.csv")) < len(_rows(fe_full / "path.csv"))
    assert main([*args, "--resume"]) == 0
    assert_same_folder(out, fe_full)


def test_a_stopped_up_leg_resumes_from_its_checkpoint(fe_full, tmp_path):
    n_down = len(_down_leg_rows(fe_full))
    out = tmp_path / "short"
    args = [*FE, "--out", str(out)]
    assert main([*args, "--set", f"path.max_steps={n_down + 3}"]) == 3
    events = _rows(out / "events.csv")
    assert events[-1][0] == "stopped" and "max_steps" in events[-1][4]
    assert main([*args, "--resume"]) == 0  # the stopped event goes, the rest is appended
    assert_same_folder(out, fe_full)


# -- class 4: damaged folders ---------------------------------------------------------------------


def _damage(folder, how):
    ck = folder / output.CHECKPOINT
    if how == "empty checkpoint":
        ck.write_bytes(b"")
    elif how == "truncated checkpoint":
        ck.write_bytes(ck.read_bytes()[:100])
    elif how == "NaN checkpoint":
        with np.load(ck) as d:
            data = {k: d[k] for k in d.files}
        key = next(k for k in data if not k.startswith("_") and data[k].dtype.kind == "f"
                   and data[k].size > 1)
        data[key] = data[key].copy()
        data[key][0] = np.nan
        data["_digest"] = np.asarray(output._digest(data))  # a consistent but NaN checkpoint
        np.savez(ck, **data)
    elif how == "edited checkpoint":
        with np.load(ck) as d:
            data = {k: d[k] for k in d.files}
        data["_step"] = np.asarray(int(data["_step"]) - 2)
        np.savez(ck, **data)
    elif how == "corrupt states.npz":
        blob = bytearray((folder / "states.npz").read_bytes())
        blob[len(blob) // 3: len(blob) // 3 + 64] = b"\x00" * 64
        (folder / "states.npz").write_bytes(bytes(blob))
    elif how == "missing path.csv":
        (folder / "path.csv").unlink()
    elif how == "missing events.csv":
        (folder / "events.csv").unlink()
    elif how == "emptied path.csv":
        (folder / "path.csv").write_bytes(b"")
    elif how == "cut path.csv":
        lines = (folder / "path.csv").read_text().splitlines(keepends=True)
        (folder / "path.csv").write_text("".join(lines[: len(lines) // 2]))
    elif how == "garbage row inside":
        lines = (folder / "path.csv").read_text().splitlines(keepends=True)
        lines[3] = "3,not a number,\x00\n"
        (folder / "path.csv").write_text("".join(lines))
    elif how == "damaged scene.toml":
        (folder / "scene.toml").write_bytes(b"\xff\xfe[torus")
    elif how == "missing scene.toml":
        (folder / "scene.toml").unlink()
    elif how == "garbage row at the end":
        with open(folder / "path.csv", "a") as fh:
            fh.write("99,garbage\n")
    else:  # pragma: no cover
        raise ValueError(how)


@pytest.mark.parametrize("how", [
    "empty checkpoint", "truncated checkpoint", "NaN checkpoint", "edited checkpoint",
    "corrupt states.npz", "missing path.csv", "missing events.csv", "emptied path.csv",
    "cut path.csv", "garbage row inside", "garbage row at the end", "damaged scene.toml",
    "missing scene.toml"])
def test_resume_on_a_damaged_folder_recovers_the_whole_path(how, fe_full, tmp_path, capsys):
    import shutil

    out = tmp_path / "run"
    args = [*FE, "--out", str(out)]
    shutil.copytree(fe_full, out)
    _damage(out, how)
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if how != "garbage row at the end":  # that one lies after the checkpoint: just cut off
        assert "traced again from its start" in err
    assert_same_folder(out, fe_full)


def test_resume_with_the_other_solvers_checkpoint_is_refused(fe_full, tmp_path, capsys):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(fe_full, out)
    assert main(["shoot", *FE[1:], "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'fe' solver" in err[0]
    assert_same_folder(out, fe_full)  # untouched


def test_resume_of_an_empty_folder_is_bad_input(tmp_path, capsys):
    assert main([*FE, "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err


# -- class 5: one writer per folder ---------------------------------------------------------------


def test_a_second_writer_into_a_locked_folder_refuses_in_one_line(fe_full, tmp_path, capsys):
    from fem_torus import load_scene

    out = tmp_path / "busy"
    scene = load_scene(FE[1], [a for a in FE[2:] if a != "--set"])
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # another process holds the folder until told to stop
        try:
            os.close(r)
            PathWriter(out, scene)
            os.write(w, b"1")
            import time

            time.sleep(60)  # killed by the parent long before
        finally:
            os._exit(0)
    os.close(w)
    assert os.read(r, 1) == b"1"
    try:
        before = sorted(p.name for p in out.iterdir())
        assert main([*FE, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "being written by another run" in err[0] and str(pid) in err[0]
        assert main([*FE, "--out", str(out), "--resume"]) == 2
        assert sorted(p.name for p in out.iterdir()) == before  # nothing touched
    finally:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
    # the lock dies with its process: the folder is free again
    assert main([*FE, "--out", str(out)]) == 0
    assert_same_folder(out, fe_full)


def test_compare_locks_its_folder(tmp_path, capsys):
    from fem_torus.output import FolderLock

    out = tmp_path / "cmp"
    out.mkdir()
    with FolderLock(out):
        assert main(["compare", *FE[1:], "--out", str(out)]) == 2
    assert "being written by another run" in capsys.readouterr().err


# -- class 8: faults of the disk ---------------------------------------------------------------------


def test_disk_full_while_a_path_runs_is_exit_3_in_one_line_without_temporary_files(
        fe_full, tmp_path, monkeypatch, capsys):
    n = count_writes(monkeypatch, [*FE, "--out", str(tmp_path / "count")])
    real, count = output._write_all, [0]
    fail_from = n // 2

    def full_disk(fd, data):
        count[0] += 1
        if count[0] >= fail_from:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd, data)

    monkeypatch.setattr(output, "_write_all", full_disk)
    out = tmp_path / "full-disk"
    capsys.readouterr()
    assert main([*FE, "--out", str(out)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert any("No space left on device" in line for line in err)
    assert not any("Traceback" in line for line in err)
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    # what is on disk is whole rows of the uninterrupted path; states.part still holds them
    got, want = _rows(out / "path.csv"), _rows(fe_full / "path.csv")
    assert 1 < len(got) < len(want)
    assert got == want[: len(got)]
    monkeypatch.setattr(output, "_write_all", real)
    assert main([*FE, "--out", str(out), "--resume"]) == 0  # space again: the run finishes
    assert_same_folder(out, fe_full)


def test_a_file_size_limit_of_the_kernel_is_exit_3(fe_full, tmp_path):
    import resource
    import signal

    out = tmp_path / "limited"
    pid = os.fork()
    if pid == 0:
        code = 99
        try:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes then fail with EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))
            code = main([*FE, "--out", str(out)])
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 3
    got, want = _rows(out / "path.csv"), _rows(fe_full / "path.csv")
    assert 1 < len(got) < len(want) and got == want[: len(got)]
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


# -- class 10: saved states are appended -----------------------------------------------------------


class _FakeState:
    def __init__(self, step, n=513):
        self.step, self.P, self.requested = step, 0.01 * step, True
        self.theta = np.linspace(0, np.pi, n)

    def row(self):
        from fem_torus.results import PATH_COLUMNS

        row = {c: float(self.step) for c in PATH_COLUMNS}
        row.update(step=self.step, requested=1)
        return row

    def fields(self):
        lam = 1.0 + 0.01 * self.step + 0.0 * self.theta
        return {"theta": self.theta, "rho": 1 + self.theta, "eta": self.theta, "lam1": lam,
                "lam2": lam, "T1": lam, "T2": lam, "sigma_n": 0 * lam}


def _bytes_written(tmp_path, monkeypatch, n_states):
    from fem_torus import load_scene

    real, total = output._write_all, [0]

    def counting(fd, data):
        total[0] += len(data)
        real(fd, data)

    monkeypatch.setattr(output, "_write_all", counting)
    out = tmp_path / f"n{n_states}"
    scene = load_scene("paper-free-C0.3")
    with PathWriter(out, scene, sync=False) as writer:
        stage = ResultStage(scene, writer.add_state, writer.add_event)
        for step in range(n_states):
            stage.state(_FakeState(step))
        during = read_states(out)  # a run still going: the records of states.part
    monkeypatch.setattr(output, "_write_all", real)
    after = read_states(out)
    assert not (out / output.STATES_PART).exists()
    for key in after:
        np.testing.assert_array_equal(during[key], after[key])
    assert list(after["step"]) == list(range(n_states))
    return total[0]


def test_saved_states_cost_linear_bytes(tmp_path, monkeypatch):
    # rewriting the whole file at each state would write ~n^2/2 states' bytes: the ratio
    # would be ~4 when n doubles; appending gives ~2 (plus the final states.npz, also linear)
    small = _bytes_written(tmp_path, monkeypatch, 20)
    large = _bytes_written(tmp_path, monkeypatch, 40)
    assert 1.8 < large / small < 2.2


# -- class 1: the main job, run twice in the same folder ----------------------------------------------


@pytest.mark.slow
def test_the_main_job_runs_twice_in_the_same_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    job = ["compare", "paper-compliant-k20-C0.3", "--set", "fe.elements=32", "--set",
           "path.P_max=1", "--set", "output.at_P=[0.5, 1.0]"]
    assert main(job) == 0
    first = _rows(tmp_path / "paper-compliant-k20-C0.3" / "compare.csv")
    assert len(first) > 10
    assert main(job) == 0  # the output folder of the first run is not taken for a scene
    assert _rows(tmp_path / "paper-compliant-k20-C0.3" / "compare.csv") == first


@pytest.mark.slow
def test_two_real_runs_into_one_folder(tmp_path):
    import subprocess
    import sys
    import time

    full = tmp_path / "full"
    longer = ["solve", "paper-compliant-k20-C0.3", "--set", "fe.elements=2048"]  # a few seconds
    assert main([*longer, "--out", str(full)]) == 0
    out = tmp_path / "shared"
    first = subprocess.Popen([sys.executable, "-m", "fem_torus.cli", *longer, "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "path.csv").exists() or (out / "path.csv").stat().st_size == 0:
        assert time.monotonic() < deadline and first.poll() is None
        time.sleep(0.01)
    second = subprocess.run([sys.executable, "-m", "fem_torus.cli", *longer, "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert first.poll() is None, "the first run must still be writing"
    assert second.returncode == 2
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pid {first.pid}" in lines[0]
    assert first.wait(timeout=300) == 0
    assert_same_folder(out, full)  # the refused run left no trace


def test_a_failure_right_after_a_resume_names_the_last_state_on_disk(fe_full, tmp_path,
                                                                    monkeypatch, capsys):
    import shutil

    import fem_torus.fe as fe

    out = tmp_path / "run"
    shutil.copytree(fe_full, out)
    kept = _rows(out / "path.csv")
    n_down = len(_down_leg_rows(fe_full))
    assert main([*FE, "--out", str(out), "--set", f"path.max_steps={n_down + 3}"]) == 3
    last = _rows(out / "path.csv")[-1]

    def failing(scene, on_state=None, on_event=None, *, resume=None):
        assert resume is not None  # the stopped run's checkpoint
        raise MemoryError()

    monkeypatch.setattr(fe, "trace_path", failing)
    capsys.readouterr()
    assert main([*FE, "--out", str(out), "--resume"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"stopped: out of memory after step {last[0]} (P = {float(last[1]):.6g})"
    ev = _rows(out / "events.csv")[-1]
    assert ev[0] == "stopped" and float(ev[1]) == float(last[1]) and float(ev[2]) == float(last[2])
    monkeypatch.undo()
    assert main([*FE, "--out", str(out), "--resume"]) == 0
    assert _rows(out / "path.csv") == kept


@pytest.mark.slow
def test_the_main_job_killed_anywhere_resumes_to_the_same_comparison(tmp_path, monkeypatch):
    job = ["compare", "paper-compliant-k20-C0.3", "--set", "fe.elements=16", "--set",
           "path.P_max=1", "--set", "output.at_P=[0.2, 0.7, 1.0]"]
    full = tmp_path / "full"
    n = count_writes(monkeypatch, [*job, "--out", str(full)])
    rng = random.Random(5)
    for i, k in enumerate(sorted(rng.sample(range(3, n), 3))):  # in the FE or the shooting run
        out = tmp_path / f"k{i}"
        assert run_killed([*job, "--out", str(out)], kill_at=k, torn=True) == KILLED
        assert main([*job, "--out", str(out), "--resume"]) == 0
        assert _rows(out / "compare.csv") == _rows(full / "compare.csv")
        for sub in ("fe", "shooting"):
            assert_same_folder(out / sub, full / sub)
