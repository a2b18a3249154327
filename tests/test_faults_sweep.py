"""A sweep against misuse: bounded sizes, damaged tables, a killed sweep's workers and lock, a
mesh file changed in place, a lost Dask scheduler."""

from __future__ import annotations

import csv
import hashlib
import logging
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import Executor, Future
from pathlib import Path

import pytest

import fem_torus.sweep as sweep
from fem_torus.app import check_resumable
from fem_torus.cli import main
from fem_torus.errors import InputError, MeshError
from fem_torus.fe.mesh import bundled_mesh_dir, mesh_digest
from fem_torus.output import FolderLock
from fem_torus.scene import load_scene
from fem_torus.sweep import MAX_POINTS, grid_points, parse_grid, run_sweep

SCENE = "paper-compliant-k20-C0.3"
SMALL = ["fe.elements=16", "path.P_max=1.0", "output.at_P=[1.0]"]
SETS = sum((["--set", s] for s in SMALL), [])


def _table(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


class InlineExecutor(Executor):
    """Runs each submitted point at once, in this process; counts them."""

    def __init__(self):
        self.points = []

    def submit(self, fn, *args, **kwargs):
        self.points.append(args[1])
        fut = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - handed to the sweep like a pool would
            fut.set_exception(exc)
        return fut


def _fake_row(scene_dict, point, solver):
    """A row as run_point makes it, without a solver: P_end = rim.k + C2 of the point's scene."""
    return {"id": sweep._point_id(point), **{k: point[k] for k in sorted(point)},
            "scene_key": sweep.scene_key(scene_dict, solver), "status": "ok", "converged": 1,
            "reason": "", "P_end": scene_dict["rim"]["k"] + scene_dict["material"]["C2"]}


@pytest.fixture
def inline(monkeypatch):
    """Sweeps of this test run inline with fake rows; the executor records the workers asked."""
    executor = InlineExecutor()
    executor.workers = []

    def make(scheduler, workers):
        executor.workers.append(workers)
        return executor, None

    monkeypatch.setattr(sweep, "_make_executor", make)
    monkeypatch.setattr(sweep, "run_point", _fake_row)
    return executor


# -- 1. bounded sizes ---------------------------------------------------------------------------


def test_a_huge_linspace_is_refused_on_its_count_before_any_value_is_made():
    t0 = time.perf_counter()
    with pytest.raises(InputError) as info:
        parse_grid("rim.k=1:2:1000000000")  # 8 GB of values if it were built
    assert time.perf_counter() - t0 < 0.1
    text = str(info.value)
    assert text.count("\n") == 0 and text.startswith("--grid: 1000000000 points")
    assert f"more than the {MAX_POINTS}" in text
    assert "about 3814.7 GB of memory" in text  # 1e9 x 4096 B
    assert "1,111,111 core-hours" in text  # 1e9 x 4 s
    key, values = parse_grid(f"rim.k=1:2:{MAX_POINTS}")  # the bound itself is allowed
    assert len(values) == MAX_POINTS and values[-1] == 2.0
    with pytest.raises(InputError, match=f"--grid: {MAX_POINTS + 1} points"):
        parse_grid("rim.k=" + ",".join(str(i) for i in range(1, MAX_POINTS + 2)))


def test_a_grid_product_over_the_bound_is_refused_before_it_is_built(monkeypatch):
    scene = load_scene(SCENE)

    def no_point(*args, **kwargs):
        raise AssertionError("a point of a refused grid was built")

    monkeypatch.setattr(type(scene), "replace", no_point)
    grids = [parse_grid("rim.k=1:1000:100"), parse_grid("material.C2=0.1:0.6:100"),
             parse_grid("torus.r=0.1:0.5:100")]
    t0 = time.perf_counter()
    with pytest.raises(InputError) as info:
        grid_points(scene, grids)
    assert time.perf_counter() - t0 < 0.1
    assert str(info.value).startswith("--grid: 1000000 points (100 x 100 x 100) is more than the "
                                      "10000 a sweep may have (about 3.8 GB of memory")
    assert "1,111 core-hours" in str(info.value)
    with pytest.raises(InputError, match=r"10100 points \(100 x 101\)"):
        grid_points(scene, [grids[0], parse_grid("material.C2=0.1:0.6:101")])


def test_a_refused_grid_is_one_line_and_makes_no_folder(tmp_path, capsys):
    out = tmp_path / "sw"
    code = main(["sweep", SCENE, "--grid", "rim.k=1:100:200", "--grid", "material.C2=0.1:0.5:100",
                 "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert "--grid: 20000 points (200 x 100)" in err and "10000" in err
    assert not out.exists()


def test_a_value_given_twice_is_refused(tmp_path):
    scene = load_scene(SCENE, SMALL)
    with pytest.raises(InputError, match=r"--grid: rim\.k: the value 20\.0 is given twice"):
        grid_points(scene, [parse_grid("rim.k=20,200,20.0")])
    with pytest.raises(InputError, match="given twice"):
        run_sweep(scene, [parse_grid("material.C2=0.3:0.3:2")], tmp_path / "sw")
    assert not (tmp_path / "sw").exists()


def test_workers_are_at_least_one_and_at_most_the_cores_and_the_points(tmp_path, inline, monkeypatch,
                                                                       caplog, capsys):
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    scene = load_scene(SCENE, SMALL)
    with caplog.at_level(logging.WARNING, logger="fem_torus.sweep"):
        rows = run_sweep(scene, [parse_grid("rim.k=20,200,2000")], tmp_path / "a", workers=64)
    assert inline.workers == [2] and len(inline.points) == 3
    assert [float(r["P_end"]) for r in rows] == [20.3, 200.3, 2000.3]
    assert [r.getMessage() for r in caplog.records] == [
        "--workers 64 is more than the 2 cores of this machine: 2 processes are used"]
    caplog.clear()
    # one point still to run: one process, whatever was asked
    run_sweep(scene, [parse_grid("rim.k=20,200,2000,5")], tmp_path / "a", workers=2)
    run_sweep(scene, [parse_grid("rim.k=7")], tmp_path / "b")
    assert inline.workers == [2, 1, 1] and len(inline.points) == 5
    assert not caplog.records
    for bad in (0, -3):
        with pytest.raises(InputError, match=r"--workers: must be an integer >= 1 .* at most the 2 cores"):
            run_sweep(scene, [parse_grid("rim.k=9")], tmp_path / "c", workers=bad)
    assert not (tmp_path / "c").exists()
    assert main(["sweep", SCENE, *SETS, "--grid", "rim.k=9", "--workers", "0",
                 "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--workers" in err and not (tmp_path / "c").exists()


def test_a_folder_table_is_bounded_too(tmp_path, inline, monkeypatch):
    monkeypatch.setattr(sweep, "MAX_POINTS", 5)
    scene = load_scene(SCENE, SMALL)
    run_sweep(scene, [parse_grid("rim.k=1,2,3")], tmp_path)
    before = (tmp_path / "sweep.csv").read_bytes()
    with pytest.raises(InputError, match=r"--out: .*sweep\.csv holds 3 rows of other sweeps; with "
                       r"this grid's 3 points it would have 6, more than the 5"):
        run_sweep(scene, [parse_grid("rim.k=4,5,6")], tmp_path)
    run_sweep(scene, [parse_grid("rim.k=3,4")], tmp_path)  # 2 kept + 2: allowed
    assert (tmp_path / "sweep.csv").read_bytes() != before
    assert [r["id"] for r in _table(tmp_path / "sweep.csv")] == ["rim.k=3", "rim.k=4", "rim.k=1",
                                                                 "rim.k=2"]


# -- 2. one table per folder (the union by scene) --------------------------------------------------


def test_sweeps_of_other_grids_make_one_table_by_scene(tmp_path, inline):
    scene = load_scene(SCENE, SMALL)  # rim.k = 20, C2 = 0.3
    run_sweep(scene, [parse_grid("rim.k=20,200")], tmp_path)
    run_sweep(scene, [parse_grid("rim.k=200,2000")], tmp_path)
    assert [p for p in inline.points] == [{"rim.k": 20}, {"rim.k": 200}, {"rim.k": 2000}]
    # material.C2 = 0.3 on this base is the scene of rim.k = 20: reused, under its new id
    rows = run_sweep(scene, [parse_grid("material.C2=0.3,0.4")], tmp_path)
    assert inline.points[3:] == [{"material.C2": 0.4}]
    assert [r["id"] for r in rows] == ["material.C2=0.3", "material.C2=0.4"]
    table = _table(tmp_path / "sweep.csv")
    assert [(r["id"], r["rim.k"], r["material.C2"], r["P_end"]) for r in table] == [
        ("material.C2=0.3", "", "0.3", "20.3"), ("material.C2=0.4", "", "0.4", "20.4"),
        ("rim.k=200", "200", "", "200.3"), ("rim.k=2000", "2000", "", "2000.3")]
    assert len({r["scene_key"] for r in table}) == 4


def test_a_sweep_interrupted_midway_keeps_the_earlier_rows_on_disk(tmp_path, inline):
    scene = load_scene(SCENE, SMALL)
    run_sweep(scene, [parse_grid("rim.k=20,200")], tmp_path)

    def interrupt(row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(scene, [parse_grid("material.C2=0.4,0.5,0.6")], tmp_path, progress=interrupt)
    ids = [r["id"] for r in _table(tmp_path / "sweep.csv")]
    # the one new row written before the interrupt (whichever finished first), then A's rows
    assert len(ids) == 3 and ids[0] in ("material.C2=0.4", "material.C2=0.5", "material.C2=0.6")
    assert ids[1:] == ["rim.k=20", "rim.k=200"]


# -- 3. a sweep.csv that is not a sweep table -------------------------------------------------------

DAMAGED = {
    "not UTF-8": (b"id,scene_key,status\nrim.k=20,ab\xe9cd,ok\n",
                  "is not UTF-8 text (byte 0xe9 at offset 31)"),
    "NUL": (b"id,scene_key,status\n\x00\x00\x00\n", "is not a text table (a NUL byte at offset 20)"),
    "empty": (b"", "is empty (no header line)"),
    "other table": (b"x,y\n1,2\n", "is not a sweep table (no column id, scene_key, status"),
    "short line": (b"id,scene_key,status,reason\nrim.k=20,abc,ok,\nrim.k=2\n",
                   "is damaged (line 3 has 1 fields, the header 4)"),
    "unclosed quote": (b'id,scene_key,status\n"' + b"x" * 200_000,
                       "is not a CSV table (line 2: field larger than field limit (131072))"),
}


@pytest.mark.parametrize("case", list(DAMAGED))
def test_a_damaged_table_is_refused_in_one_line_and_kept(tmp_path, capsys, monkeypatch, case):
    data, what = DAMAGED[case]

    def refuse(*args):
        raise AssertionError("a point ran beside a damaged table")

    monkeypatch.setattr(sweep, "_make_executor", refuse)
    out = tmp_path / "sw"
    out.mkdir()
    (out / "sweep.csv").write_bytes(data)
    code = main(["sweep", SCENE, *SETS, "--grid", "rim.k=20", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "Traceback" not in err
    assert f"--out: {out / 'sweep.csv'} " in err and what in err
    assert err.endswith("it is not overwritten: move it away or choose another --out")
    assert (out / "sweep.csv").read_bytes() == data
    assert sorted(p.name for p in out.iterdir()) == [".lock", "sweep.csv"]


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs a non-root POSIX user")
def test_an_unreadable_table_is_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "sw"
    out.mkdir()
    (out / "sweep.csv").write_text("id,scene_key,status\n")
    (out / "sweep.csv").chmod(0)
    try:
        code = main(["sweep", SCENE, *SETS, "--grid", "rim.k=20", "--out", str(out)])
    finally:
        (out / "sweep.csv").chmod(0o644)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "cannot read" in err and "Permission denied" in err


# -- 4. a killed sweep: no worker left, the lock free ----------------------------------------------

_KILLED_SWEEP = textwrap.dedent("""
    import os, sys, time
    out, marks, real = sys.argv[1], sys.argv[2], sys.argv[3] == "real"
    import fem_torus.fe as fe
    from fem_torus.scene import load_scene
    from fem_torus.sweep import parse_grid, run_sweep

    if not real:
        def slow(scene, *args, **kwargs):  # a point that runs until the sweep is killed
            open(os.path.join(marks, str(os.getpid())), "w").close()
            time.sleep(120)
        fe.trace_path = slow
    scene = load_scene("paper-compliant-k20-C0.3", [] if real else ["fe.elements=16"])
    run_sweep(scene, [parse_grid("rim.k=20,200,2000,20000")], out, workers=2)
""")


def _children(pid: int) -> list[int]:
    """The pids of the processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _running(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")  # a zombie is dead


def _holds(pid: int, path: Path) -> bool:
    """Whether process ``pid`` has a descriptor of the file ``path`` (Linux /proc)."""
    st = path.stat()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            s = fd.stat()
        except OSError:
            continue
        if (s.st_dev, s.st_ino) == (st.st_dev, st.st_ino):
            return True
    return False


def _kill_a_sweep_while_its_points_run(tmp_path, real: bool) -> dict:
    out, marks = tmp_path / "sw", tmp_path / "marks"
    marks.mkdir()
    expected = min(2, os.cpu_count() or 1)
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_SWEEP, str(out), str(marks),
                             "real" if real else "fake"], stderr=subprocess.PIPE)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while True:  # until the workers run points
            workers = _children(proc.pid)
            started = [int(p.name) for p in marks.iterdir()] if not real else workers
            if len(workers) >= expected and len(started) >= expected:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep's workers did not start"
            time.sleep(0.02)
        if real:
            time.sleep(1.0)  # well inside the first points (about 4 s each)
        assert set(started) <= set(workers)
        # while the points run, only the sweep process has the lock file open
        assert _holds(proc.pid, out / ".lock")
        assert [p for p in workers if _holds(p, out / ".lock")] == []
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        t0 = time.monotonic()
        while True:  # the lock: free as soon as the sweep process is gone
            try:
                FolderLock(out).acquire().release()
                break
            except InputError:
                assert time.monotonic() - t0 < 1.0, "a process still holds the folder's lock"
                time.sleep(0.01)
        lock_s = time.monotonic() - t0
        while any(_running(p) for p in workers):
            assert time.monotonic() - t0 < 5.0, "a worker outlived its sweep"
            time.sleep(0.01)
        return {"workers": workers, "lock_s": lock_s, "gone_s": time.monotonic() - t0, "out": out}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        for p in workers:  # nothing is left by a passing test; a failing one cleans up
            if _running(p):
                os.kill(p, signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux: PR_SET_PDEATHSIG and /proc")
def test_a_killed_sweep_leaves_no_worker_and_frees_its_lock(tmp_path):
    got = _kill_a_sweep_while_its_points_run(tmp_path, real=False)
    assert len(got["workers"]) == min(2, os.cpu_count() or 1)
    assert got["lock_s"] < 0.5 and got["gone_s"] < 5.0


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux: PR_SET_PDEATHSIG and /proc")
def test_a_sweep_killed_while_real_points_run_frees_its_folder_for_the_next(tmp_path):
    got = _kill_a_sweep_while_its_points_run(tmp_path, real=True)
    assert got["lock_s"] < 0.5
    # the folder is free: the next sweep into it runs every point there
    rows = run_sweep(load_scene(SCENE, SMALL), [parse_grid("rim.k=20,200")], got["out"], workers=2)
    assert [r["status"] for r in rows] == ["ok", "ok"]


def test_a_worker_closes_its_copy_of_the_lock_and_keeps_the_sweeps(tmp_path):
    # what the initializer does, in a fork of this process: the fork's copy goes, the lock stays
    if not hasattr(os, "fork"):
        pytest.skip("no fork")
    with FolderLock(tmp_path) as lock:
        st = os.stat(tmp_path / ".lock")
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            try:
                sweep._close_descriptors_of({(st.st_dev, st.st_ino)})
                held = sum(1 for fd in os.listdir("/proc/self/fd") if _is_lock(fd, st))
                os.write(w, str(held).encode())
            finally:
                os._exit(0)
        os.close(w)
        held_in_child = int(os.read(r, 16).decode())
        os.waitpid(pid, 0)
        os.close(r)
        assert held_in_child == 0
        with pytest.raises(InputError, match="being written by another run"):
            FolderLock(tmp_path).acquire()  # still the sweep's
        assert lock._fd is not None


def _is_lock(fd: str, st) -> bool:
    try:
        s = os.fstat(int(fd))
    except OSError:
        return False
    return (s.st_dev, s.st_ino) == (st.st_dev, st.st_ino)


# -- 5. a mesh file changed in place ----------------------------------------------------------------


def _mesh_copy(tmp_path: Path) -> Path:
    path = tmp_path / "graded-16-copy.msh"
    shutil.copyfile(bundled_mesh_dir() / "graded-16.msh", path)
    return path


def _move_node(path: Path, node: int = 9, by: float = 0.02) -> None:
    """Move a node of a gmsh 2.2 mesh along theta, in place (the mesh stays valid)."""
    lines = path.read_text().splitlines(keepends=True)
    start = lines.index("$Nodes\n") + 2
    i, x, y, z = lines[start + node - 1].split()
    lines[start + node - 1] = f"{i} {float(x) + by!r} {y} {z}\n"
    path.write_text("".join(lines))


def test_mesh_digest_is_the_sha256_of_the_mesh_files_bytes(tmp_path):
    bundled = load_scene(SCENE, ["fe.mesh=graded-16"]).fe
    expected = hashlib.sha256((bundled_mesh_dir() / "graded-16.msh").read_bytes()).hexdigest()
    assert mesh_digest(bundled) == expected
    assert mesh_digest(load_scene(SCENE).fe) == ""  # a generated mesh: no file
    path = _mesh_copy(tmp_path)
    copy = load_scene(SCENE, [f"fe.mesh={path}"]).fe
    assert mesh_digest(copy) == expected
    _move_node(path)
    assert mesh_digest(copy) == hashlib.sha256(path.read_bytes()).hexdigest() != expected
    with pytest.raises(MeshError, match=r"^fe\.mesh: '.*nowhere\.msh' is neither a mesh file"):
        mesh_digest(load_scene(SCENE, [f"fe.mesh={tmp_path / 'nowhere.msh'}"]).fe)


def test_a_mesh_file_changed_in_place_runs_the_sweeps_points_again(tmp_path, monkeypatch):
    executor = InlineExecutor()  # real points, in this process
    monkeypatch.setattr(sweep, "_make_executor", lambda scheduler, workers: (executor, None))
    path = _mesh_copy(tmp_path)
    scene = load_scene(SCENE, [f"fe.mesh={path}", *SMALL[1:]])
    out = tmp_path / "sw"
    (first,) = run_sweep(scene, [parse_grid("rim.k=20")], out)
    assert run_sweep(scene, [parse_grid("rim.k=20")], out) == [first]
    assert len(executor.points) == 1  # unchanged mesh: reused
    _move_node(path)  # same name, other bytes
    (second,) = run_sweep(scene, [parse_grid("rim.k=20")], out)
    assert len(executor.points) == 2 and second["scene_key"] != first["scene_key"]
    assert second["status"] == first["status"] == "ok"
    # run on the edited mesh: another node, another discrete solution
    assert 0 < abs(float(second["l1_pi@P=1"]) - float(first["l1_pi@P=1"])) < 1e-2
    # the row of the earlier mesh is kept after it (another scene, by its bytes)
    assert [r["scene_key"] for r in _table(out / "sweep.csv")] == [second["scene_key"],
                                                                  first["scene_key"]]


def test_a_sweep_naming_a_missing_mesh_file_is_refused_before_it_runs(tmp_path, capsys, monkeypatch):
    def refuse(*args):
        raise AssertionError("a point ran")

    monkeypatch.setattr(sweep, "_make_executor", refuse)
    out = tmp_path / "sw"
    code = main(["sweep", SCENE, *SETS[2:], "--set", f"fe.mesh={tmp_path / 'gone.msh'}",
                 "--grid", "rim.k=20,200", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "fe.mesh:" in err and "gone.msh" in err
    assert not out.exists()


def test_a_resume_is_refused_when_the_mesh_file_changed(tmp_path, capsys):
    path = _mesh_copy(tmp_path)
    sets = ["--set", f"fe.mesh={path}", *SETS[2:]]
    out = tmp_path / "run"
    assert main(["solve", SCENE, *sets, "--out", str(out)]) == 0
    scene = load_scene(out / "scene.toml")
    assert check_resumable(scene, out) == ""  # no mesh.sha256: nothing to compare
    (out / "mesh.sha256").write_text(f"{mesh_digest(scene.fe)}  {path.name}\n")
    assert check_resumable(scene, out) == ""
    _move_node(path)
    with pytest.raises(InputError) as info:
        check_resumable(scene, out)
    text = str(info.value)
    assert text.startswith(f"--resume: fe.mesh: the mesh file {path} has changed since the folder "
                           "was written") and text.count("\n") == 0
    capsys.readouterr()
    before = (out / "path.csv").read_bytes()
    assert main(["solve", SCENE, *sets, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fe.mesh" in err and "has changed" in err
    assert (out / "path.csv").read_bytes() == before  # the folder untouched
    (out / "mesh.sha256").write_text("not a digest\n")
    with pytest.raises(InputError, match="does not hold a SHA-256 digest"):
        check_resumable(scene, out)


# -- 6. a lost Dask scheduler -----------------------------------------------------------------------


class _LostScheduler:
    """A Dask client whose scheduler dies after the first point.

    As ``distributed.Client`` does then: its status leaves "running", every future is
    cancelled (``concurrent.futures.CancelledError``), a call to the scheduler raises
    ``OSError`` and Dask logs the broken connection with tracebacks.
    """

    def __init__(self):
        self.status = "running"
        self.futures: list[Future] = []
        self.dask_log = logging.getLogger("distributed.client")

    def scheduler_info(self):
        if self.status == "running":
            self.status = "connecting"
            for fut in self.futures:  # as distributed's ClientExecutor cancels them
                fut.cancel()
                fut.set_running_or_notify_cancel()
            try:
                raise ConnectionRefusedError(111, "Connection refused")
            except OSError:
                self.dask_log.exception("")
        raise OSError("Timed out trying to connect to tcp://lost:8786 after 10 s")

    def close(self):
        try:
            raise RuntimeError("the reconnection was cancelled")
        except RuntimeError:
            self.dask_log.exception("Failed to reconnect to scheduler, closing client")
        self.status = "closed"


class _DaskExecutor(Executor):
    def __init__(self, client):
        self.client = client

    def submit(self, fn, *args, **kwargs):
        fut = Future()
        if not hasattr(self, "first"):  # the first point is done before the scheduler dies
            self.first = fut
            fut.set_result(fn(*args, **kwargs))
        else:
            self.client.futures.append(fut)
        return fut

    def shutdown(self, wait=True, **kwargs):
        pass


def test_a_lost_dask_scheduler_gives_failed_rows_and_no_traceback(tmp_path, monkeypatch, capsys, caplog):
    client = _LostScheduler()
    monkeypatch.setattr(sweep, "_make_executor", lambda scheduler, workers: (_DaskExecutor(client), client))
    monkeypatch.setattr(sweep, "run_point", _fake_row)
    out = tmp_path / "sw"
    t0 = time.monotonic()
    with caplog.at_level(logging.INFO):
        code = main(["sweep", SCENE, *SETS, "--grid", "rim.k=20,200,2000", "--scheduler",
                     "tcp://lost:8786", "--out", str(out)])
    assert time.monotonic() - t0 < 5.0  # at once: not after the 120 s of no_worker_timeout
    assert code == 3
    rows = _table(out / "sweep.csv")
    assert [(r["id"], r["status"], r["reason"]) for r in rows] == [
        ("rim.k=20", "ok", ""),
        ("rim.k=200", "failed", "the Dask scheduler at tcp://lost:8786 was lost"),
        ("rim.k=2000", "failed", "the Dask scheduler at tcp://lost:8786 was lost")]
    printed = capsys.readouterr()
    assert "Traceback" not in printed.err + printed.out and "CancelledError" not in printed.out
    assert "failed: rim.k=200: the Dask scheduler at tcp://lost:8786 was lost" in printed.out
    assert not [r for r in caplog.records if r.name.startswith("distributed")]
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR] == [
        "sweep: the Dask scheduler at tcp://lost:8786 was lost; 2 points not done"]
    assert not client.dask_log.filters  # Dask's logging as it was


@pytest.mark.slow
def test_a_real_dask_scheduler_killed_while_points_run(tmp_path):
    pytest.importorskip("dask.distributed")
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                                  "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet)
    worker = None
    try:
        from distributed import Client

        out = tmp_path / "sw"
        cli = "import sys; from fem_torus.cli import main; sys.exit(main(sys.argv[1:]))"
        with Client(address, timeout="60s") as probe:
            worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                       "--no-nanny", "--nthreads", "1", "--no-dashboard"], **quiet)
            probe.wait_for_workers(1, timeout=60)
            # shooting paths of several seconds; the scheduler dies while the first one runs
            sweep_proc = subprocess.Popen(
                [sys.executable, "-c", cli, "sweep", "paper-free-C0.3", "--solver", "shooting",
                 "--grid", "material.C2=0.3,0.31,0.32", "--scheduler", address, "--out", str(out)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            t0 = time.monotonic()
            while not any(probe.processing().values()):
                assert time.monotonic() - t0 < 60 and sweep_proc.poll() is None
                time.sleep(0.05)
        time.sleep(0.5)
        scheduler.send_signal(signal.SIGKILL)
        stdout, stderr = sweep_proc.communicate(timeout=120)
    finally:
        for p in (scheduler, worker):
            if p is not None:
                p.kill()
                p.wait()
    assert sweep_proc.returncode == 3, stderr
    assert "Traceback" not in stderr and "CancelledError" not in stdout + stderr
    rows = _table(out / "sweep.csv")
    failed = [r for r in rows if r["status"] != "ok"]
    assert len(rows) == 3 and len(failed) >= 2  # the first one may have just finished
    assert {(r["status"], r["reason"]) for r in failed} == {
        ("failed", f"the Dask scheduler at {address} was lost")}
    assert f"the Dask scheduler at {address} was lost; {len(failed)} points not done" in stderr
    assert stderr.count("\n") <= 3, stderr  # the progress line, the error, a summary
