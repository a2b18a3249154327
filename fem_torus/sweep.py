"""Parameter sweeps: the independent scenes of a grid, run in parallel, one summary table.

``fem-torus sweep SCENE --grid rim.k=20,100,1000 --grid material.C2=0.2:0.6:5`` builds the
Cartesian product of the grids on top of the scene and runs every point through an executor
with the :class:`concurrent.futures.Executor` interface:

* local processes (:class:`~concurrent.futures.ProcessPoolExecutor`) by default;
* a Dask cluster (``dask.distributed``, the optional ``dask`` extra) when a scheduler address
  is given -- the same sweep then runs on the cluster's workers.

Each finished point is written to ``sweep.csv`` at once (the table is replaced atomically); a
re-run with the same output folder skips the points already there *for the same problem*: a row
is reused only when its ``scene_key`` -- a digest of the point's whole resolved scene, the
solver and the bytes of the mesh file the scene names (``fe.mesh``) -- matches, so a changed
base scene (``--set material.C2=0.5``) or a mesh file changed in place runs every point again.
When the sweep is complete the table is rewritten in grid order, so two runs of the same sweep
-- whatever the executor -- give identical tables.

One folder, one table: ``sweep.csv`` is the union of every sweep run into the folder, keyed by
``scene_key``. The new grid's rows come first, in grid order; the rows of earlier sweeps that
are not in the new grid (another grid, another base scene) follow in their earlier order, so a
second sweep into the folder loses none of the first one's rows and repeats none. A
``sweep.csv`` that is not such a table (not UTF-8, not CSV, no ``id`` / ``scene_key`` /
``status`` columns, a line with the wrong number of fields, ...) is never overwritten: the
sweep is refused with one line naming the file.

A point never takes the sweep down with it: its row has ``status`` ``ok`` (completed),
``stopped`` (the path ended early: ``reason`` says where and why) or ``failed`` (the run raised
or its worker process died; ``reason`` says what). Failed points are run again by a re-run.
A local worker process that dies breaks its pool; the points that were running are then run
again one per process, so the one that kills its process is the one marked failed. On a Dask
cluster the sweep watches the scheduler: with no worker for ``no_worker_timeout`` seconds the
points still to do are marked failed and the table is written; when the scheduler itself is
lost, the points not done are marked failed with the reason "the Dask scheduler at ADDR was
lost" at once (Dask's own tracebacks of the lost connection are not shown; ``-vv`` shows them).

Bounds
------
A sweep has at most :data:`MAX_POINTS` (10000) points, and its folder's table at most as many
rows. The grid is counted before it is built (the product of the value counts; ``a:b:n`` is
refused on ``n`` alone), so a grid of a million points is refused in no time and no memory.
Why 10000: before anything runs, every point's resolved scene is built and validated in this
process (about 3 ms and 2.5 kB a point: 30 s and 25 MB at the bound), and the table is
rewritten after every finished point, a cost that grows as the square of the points (at 10000
rows of a bundled scene's 40 columns a rewrite is 6.5 MB and about 0.35 s; all of them together
about half an hour). At the 4 s a point of a bundled compliant scene, 10000 points are also
about 11 core-hours: a larger study is several sweeps.

Local worker processes: ``workers`` must be >= 1 and is capped at the smaller of the points
still to run and the machine's cores (``os.cpu_count()``); more than the cores is accepted, with
a logged warning, and the cores are used (the solvers are single-threaded, so more processes
than cores only share the cores). On a Dask cluster the cluster's workers run the points and
``workers`` is not used.

Workers and the folder lock: on Linux the local workers are forked; each one first closes the
descriptor of the folder lock (``.lock``) it inherited, so only the sweep process holds the
lock, and asks the kernel for a ``SIGTERM`` when the sweep process dies
(``prctl(PR_SET_PDEATHSIG)``). A sweep killed in any way (``kill -9`` too) thus frees its folder
at once and leaves no worker running. Elsewhere the platform's default start method is used
(spawned workers inherit no lock).
"""

from __future__ import annotations

import contextlib
import csv
import gc
import hashlib
import io
import itertools
import json
import logging
import math
import multiprocessing
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, CancelledError, Executor, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .app import get_solver
from .compare import requested_rows
from .errors import InputError
from .output import (
    LOCK,
    FolderLock,
    atomic_write,
    check_folder_command,
    prepare_out_dir,
    remove_stale_temporaries,
)
from .scene import Scene, scene_from_dict, scene_to_dict

log = logging.getLogger(__name__)

__all__ = ["parse_grid", "grid_points", "run_point", "timed_point", "run_sweep", "plot_map", "scene_key",
           "MAX_POINTS"]

#: per-requested-pressure quantities in the summary table
AT_P_COLUMNS = ["rho0", "contact_angle", "l1_0", "l2_0", "l1_pi", "l2_pi", "T2_min"]

#: most points of one sweep and most rows of a folder's table (why: the module docstring)
MAX_POINTS = 10_000
#: for the estimate of a refused grid: this process's memory a point takes (its resolved scene,
#: its row, its future) and the core time of a point (a bundled compliant scene: about 4 s)
BYTES_PER_POINT = 4096
SECONDS_PER_POINT = 4.0
#: a sweep.csv larger than this is not read (10000 rows of 40 columns are about 6.5 MB)
MAX_TABLE_BYTES = 64 * 2**20
#: the columns every sweep table has
TABLE_COLUMNS = ("id", "scene_key", "status")
#: the columns of a row that are results (what a reused row carries over), besides ``q@P=...``
_RESULT_COLUMNS = ("status", "converged", "reason", "n_states", "P_end", "rho0_end",
                   "wrinkling_P", "wrinkling_theta")

#: (st_dev, st_ino) of the folder locks this process holds while a sweep runs: what its forked
#: workers close
_HELD_LOCKS: set[tuple[int, int]] = set()


def _too_many(n: int, counts: list[int]) -> InputError:
    product = " x ".join(str(c) for c in counts)
    shape = f" ({product})" if len(counts) > 1 else ""
    memory = n * BYTES_PER_POINT
    size = f"{memory / 2**30:.1f} GB" if memory >= 2**30 else f"{memory / 2**20:.0f} MB"
    hours = n * SECONDS_PER_POINT / 3600
    return InputError(
        f"--grid: {n} points{shape} is more than the {MAX_POINTS} a sweep may have (about {size} "
        f"of memory to hold them and, at ~{SECONDS_PER_POINT:g} s a point, {hours:,.0f} core-hours); "
        "give fewer values or split the grid into several sweeps")


def parse_grid(spec: str) -> tuple[str, list]:
    """Parse ``table.key=v1,v2,...`` or ``table.key=start:stop:count`` (linspace, inclusive).

    Raises
    ------
    InputError
        Naming ``--grid`` and the expected forms; also for more than :data:`MAX_POINTS`
        values (``a:b:n`` is refused on ``n``, before any value is made).
    """
    if "=" not in spec:
        raise InputError(f"--grid: expected table.key=v1,v2,... or table.key=a:b:n (got {spec!r})")
    key, text = (s.strip() for s in spec.split("=", 1))
    if key.count(".") != 1:
        raise InputError(f"--grid: the key must be table.key, e.g. rim.k (got {key!r})")
    bad = InputError(f"--grid: {key}: bad values {text!r} (use v1,v2,... or a:b:n)")
    if ":" in text:
        try:
            a, b, n = text.split(":")
            start, stop, count = float(a), float(b), int(n)
        except ValueError:
            raise bad from None
        if count < 1:
            raise bad
        if count > MAX_POINTS:
            raise _too_many(count, [count])
        values = [float(v) for v in np.linspace(start, stop, count)]
    else:
        parts = [v.strip() for v in text.split(",") if v.strip()]
        if len(parts) > MAX_POINTS:
            raise _too_many(len(parts), [len(parts)])
        values = [_number_or_text(v) for v in parts]
    if not values:
        raise InputError(f"--grid: {key}: no values")
    return key, values


def _number_or_text(v: str):
    try:
        return int(v) if v.lstrip("-").isdigit() else float(v)
    except ValueError:
        return v


def _check_grids(grids: list[tuple[str, list]]) -> list[str]:
    """The grid keys, after the checks that need no scene: keys and values once, the size."""
    keys = [k for k, _ in grids]
    if len(set(keys)) != len(keys):
        raise InputError("--grid: a key is given twice")
    for key, values in grids:
        seen: set = set()
        for v in values:  # 20 and 20.0 are one value
            if v in seen:
                raise InputError(f"--grid: {key}: the value {v!r} is given twice (each point once)")
            seen.add(v)
    counts = [len(v) for _, v in grids]
    n = math.prod(counts)
    if n > MAX_POINTS:
        raise _too_many(n, counts)
    return keys


def grid_points(scene: Scene, grids: list[tuple[str, list]]) -> list[dict]:
    """The grid's points as ``{dotted key: value}`` dicts, each validated against the scene.

    Raises
    ------
    InputError
        A key or a value given twice, more than :data:`MAX_POINTS` points (counted before the
        points are made), or a point that is not a valid scene.
    """
    keys = _check_grids(grids)
    points = [dict(zip(keys, combo, strict=True))
              for combo in itertools.product(*(v for _, v in grids))]
    for point in points:  # validate every point before anything runs
        scene.replace(**point)
    return points


def _point_id(point: dict) -> str:
    return ";".join(f"{k}={point[k]!r}" for k in sorted(point))


def _mesh_sha(mesh) -> str:
    """:func:`fem_torus.fe.mesh.mesh_digest` of an ``fe.mesh`` value ("" for none)."""
    if mesh is None:
        return ""
    from .fe.mesh import mesh_digest  # the FE package only when a scene names a mesh

    return mesh_digest(SimpleNamespace(mesh=mesh))


def scene_key(scene_dict: dict, solver: str, mesh_sha256: str | None = None) -> str:
    """Digest of a point's whole resolved scene and solver: when a stored row may be reused.

    Parameters
    ----------
    scene_dict : dict
        The resolved scene (:func:`~fem_torus.scene.scene_to_dict`).
    solver : str
    mesh_sha256 : str, optional
        The SHA-256 of the mesh file the scene names (``fe.mesh``); by default read from the
        file now. It is part of the digest, so a mesh file changed in place gives another key.

    Raises
    ------
    MeshError
        ``fe.mesh`` names a file that cannot be read.
    """
    if mesh_sha256 is None:
        mesh_sha256 = _mesh_sha((scene_dict.get("fe") or {}).get("mesh"))
    content = {"scene": scene_dict, "solver": solver}
    if mesh_sha256:  # a scene without a mesh file keeps the key it always had
        content["mesh_sha256"] = mesh_sha256
    text = json.dumps(content, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def _failed_row(point: dict, key: str, reason: str) -> dict:
    return {"id": _point_id(point), **{k: point[k] for k in sorted(point)}, "scene_key": key,
            "status": "failed", "converged": 0, "reason": reason}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_point(scene_dict: dict, point: dict, solver: str) -> dict:
    """Run one grid point and return its summary row (a plain dict, picklable).

    Runs in a worker process (local or on a cluster), so it takes and returns plain data.
    """
    try:
        key = scene_key(scene_dict, solver)
    except InputError as exc:  # its mesh file went away since the sweep began
        return _failed_row(point, "", str(exc))
    row = {"id": _point_id(point), **{k: point[k] for k in sorted(point)}, "scene_key": key}
    try:
        scene = scene_from_dict(scene_dict)
        result = get_solver(solver).trace_path(scene)
    except InputError as exc:
        return {**row, "status": "failed", "converged": 0, "reason": str(exc)}
    except Exception as exc:  # noqa: BLE001 - one point must not end the sweep
        log.warning("sweep point %s failed", row["id"], exc_info=True)
        return {**row, "status": "failed", "converged": 0, "reason": _one_line(exc)}
    onset = next((e for e in result.events if e["kind"] == "wrinkling_onset"), None)
    row["status"] = "ok" if result.completed else "stopped"
    row["converged"] = int(result.completed)
    row["reason"] = result.reason or ""
    row["n_states"] = len(result.states)
    row["P_end"] = result.states[-1].P if result.states else float("nan")
    row["rho0_end"] = float(result.states[-1].row()["rho0"]) if result.states else float("nan")
    row["wrinkling_P"] = onset["P"] if onset else float("nan")
    row["wrinkling_theta"] = onset["theta"] if onset else float("nan")
    reached = requested_rows(result, scene)
    for P in scene.output.at_P:
        match = reached.get(f"P={P:g}")
        for q in AT_P_COLUMNS:
            row[f"{q}@P={P:g}"] = match[q] if match else float("nan")
    return row


def timed_point(scene_dict: dict, point: dict, solver: str) -> tuple[dict, float]:
    """:func:`run_point` and the seconds it took in its worker (``time.perf_counter``).

    What the executors run: the row goes into the table, the seconds only to the caller of
    :func:`run_sweep` that asks for them (``timings``), so two runs of a sweep still give the
    same table.
    """
    t0 = time.perf_counter()
    row = run_point(scene_dict, point, solver)
    return row, time.perf_counter() - t0


# --------------------------------------------------------------------------------------------
# local worker processes
# --------------------------------------------------------------------------------------------

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _worker_start(parent: int, locks: tuple[tuple[int, int], ...]) -> None:
    """Initializer of a local worker: hold none of the sweep's folder locks, die with the sweep.

    A forked worker shares the open file of the folder lock with the sweep process; while any
    process has it open, the ``flock`` stays. Closing the worker's descriptor (never
    ``LOCK_UN``, which would release the sweep's own lock) leaves the lock to the sweep alone.
    On Linux the worker also asks for a ``SIGTERM`` when its parent dies; a parent that died
    before that is seen by the worker's new parent pid, and the worker ends at once.
    """
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a parent's handler must not keep it alive
    except (OSError, ValueError):
        pass
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl
            pass
        if os.getppid() != parent:  # the sweep is already gone
            os._exit(1)
    if locks:
        _close_descriptors_of(set(locks))


def _close_descriptors_of(files: set[tuple[int, int]]) -> None:
    """Close this process's descriptors of the files with these (st_dev, st_ino)."""
    try:
        fds = [int(fd) for fd in os.listdir("/proc/self/fd")]
    except OSError:
        fds = list(range(3, 4096))
    for fd in fds:
        try:
            st = os.fstat(fd)
        except OSError:
            continue
        if (st.st_dev, st.st_ino) in files:
            try:
                os.close(fd)
            except OSError:
                pass


def _local_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` local processes started by :func:`_worker_start` (forked on Linux)."""
    context = multiprocessing.get_context("fork") if sys.platform.startswith("linux") else None
    return ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_start,
                               initargs=(os.getpid(), tuple(sorted(_HELD_LOCKS))))


def _preload(solver: str) -> None:
    """Import the solver's package here, before the local workers are forked: they inherit it
    instead of each importing it on its first point (a second or two of each worker's time)."""
    if not sys.platform.startswith("linux"):
        return  # the workers are forked on Linux only (elsewhere they inherit nothing)
    import importlib

    try:
        importlib.import_module(get_solver(solver).package)
    except ImportError:  # the points say so, each in its row
        log.debug("sweep: cannot import the %s solver", solver, exc_info=True)


def _worker_count(workers: int | None, todo: int) -> int:
    """Local processes for ``todo`` points: ``workers`` (default the cores), at most the cores
    and the points."""
    cores = os.cpu_count() or 1
    if workers is not None and workers > cores:
        log.warning("--workers %d is more than the %d cores of this machine: %d processes are used",
                    workers, cores, min(cores, max(todo, 1)))
    return max(1, min(workers or cores, cores, todo))


def _make_executor(scheduler: str | None, workers: int | None) -> tuple[Executor, object]:
    if scheduler is None:
        return _local_pool(workers or os.cpu_count() or 1), None
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError("--scheduler: Dask is not installed; pip install 'fem-torus[dask]'") from None
    text = None
    try:
        client = Client(scheduler, timeout="10s")
    except Exception as exc:  # noqa: BLE001 - dask raises OSError, ValueError, TypeError, ...
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if text is not None:
        # the half-made client closes itself when collected; collected later, inside another
        # client's start, that close waits for a lock the start holds (a deadlock seen once
        # in the tests): collect it here, outside any client
        gc.collect()
        raise InputError(f"--scheduler: cannot reach {scheduler!r} ({text}); give the address "
                         "of a running Dask scheduler, e.g. tcp://host:8786")
    return client.get_executor(), client


class _DaskLogs(logging.Filter):
    """Dask's log records while a sweep uses its cluster: without tracebacks, none once lost.

    A lost scheduler makes Dask log the broken connection with tracebacks (and again when the
    client is closed); the sweep says it in one line of its own instead. With debug logging
    (``-vv``) nothing is filtered.
    """

    def __init__(self):
        super().__init__()
        self.lost = False
        self._loggers: list[logging.Logger] = []

    def filter(self, record: logging.LogRecord) -> bool:
        if self.lost:
            return False
        if record.exc_info or record.exc_text or record.stack_info:
            record.exc_info = record.exc_text = record.stack_info = None
            if not record.getMessage().strip():
                return False
        return True

    def __enter__(self):
        if not log.isEnabledFor(logging.DEBUG):
            names = [n for n in list(logging.root.manager.loggerDict)
                     if n == "distributed" or n.startswith("distributed.")]
            for name in ["distributed", *names]:
                logger = logging.getLogger(name)
                if self not in logger.filters:
                    logger.addFilter(self)
                    self._loggers.append(logger)
        return self

    def __exit__(self, *exc):
        for logger in self._loggers:
            logger.removeFilter(self)
        self._loggers.clear()
        return False


def _scheduler_lost(client) -> bool:
    """Whether a Dask client has lost its scheduler (reconnecting, closed or failed)."""
    return client is not None and str(getattr(client, "status", "running")) not in (
        "running", "newly-created")


# --------------------------------------------------------------------------------------------
# the table
# --------------------------------------------------------------------------------------------


def _read_table(path: Path) -> list[dict]:
    """The rows of the table an earlier sweep left in the folder, in order ([] when none).

    Raises
    ------
    InputError
        Naming the file and what is wrong with it -- not a file, unreadable, too large, not
        UTF-8, not CSV, without the columns of a sweep table or with a line of the wrong
        number of fields. Such a file is never overwritten: the user moves it away.
    """
    if not path.exists() and not path.is_symlink():
        return []
    advice = "; it is not overwritten: move it away or choose another --out"
    if not path.is_file():
        raise InputError(f"--out: {path} is not a file{advice}")
    try:
        size = path.stat().st_size
        if size > MAX_TABLE_BYTES:
            raise InputError(f"--out: {path} has {size} bytes, more than the {MAX_TABLE_BYTES} of a "
                             f"sweep table of {MAX_POINTS} rows{advice}")
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"--out: cannot read {path} ({exc.strerror or exc}){advice}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"--out: {path} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                         f"{exc.start}){advice}") from None
    if "\x00" in text:
        raise InputError(f"--out: {path} is not a text table (a NUL byte at offset "
                         f"{text.index(chr(0))}){advice}")
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        if header is None:
            raise InputError(f"--out: {path} is empty (no header line){advice}")
        missing = [c for c in TABLE_COLUMNS if c not in header]
        if missing:
            raise InputError(f"--out: {path} is not a sweep table (no column {', '.join(missing)} "
                             f"in its first line){advice}")
        if len(set(header)) != len(header):
            raise InputError(f"--out: {path} is not a sweep table (a column name twice in its "
                             f"first line){advice}")
        rows = []
        for fields in reader:
            if not fields:
                continue
            if len(fields) != len(header):
                raise InputError(f"--out: {path} is damaged (line {reader.line_num} has "
                                 f"{len(fields)} fields, the header {len(header)}){advice}")
            rows.append(dict(zip(header, fields, strict=True)))
    except csv.Error as exc:
        raise InputError(f"--out: {path} is not a CSV table (line {reader.line_num}: {exc})"
                         f"{advice}") from None
    return rows


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _write_table(path: Path, rows: list[dict]) -> None:
    """Replace ``path`` by the table of ``rows`` (a temporary file renamed into place)."""
    columns: list[str] = []
    seen: set[str] = set()
    for r in rows:
        for c in r:
            if c not in seen:
                seen.add(c)
                columns.append(c)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c, "")) for c in columns])
    atomic_write(path, buf.getvalue(), sync=False)


def _reused(row: dict, point: dict, key: str) -> dict:
    """A stored row of the same scene as the row of ``point``: its id and grid columns, the
    stored results (a row of another grid carries its own grid's columns, left out here)."""
    out = {"id": _point_id(point), **{k: _fmt(point[k]) for k in sorted(point)}, "scene_key": key}
    for c, v in row.items():
        if c in _RESULT_COLUMNS or ("@P=" in c and v != ""):
            out[c] = v
    return out


# --------------------------------------------------------------------------------------------
# the sweep
# --------------------------------------------------------------------------------------------


def run_sweep(
    scene: Scene,
    grids: list[tuple[str, list]],
    out_dir: Path,
    solver: str = "fe",
    scheduler: str | None = None,
    workers: int | None = None,
    progress=None,
    no_worker_timeout: float = 120.0,
    timings: dict | None = None,
) -> list[dict]:
    """Run a sweep and write ``sweep.csv`` (and ``sweep_map.png`` if matplotlib is there).

    Parameters
    ----------
    scene : Scene
        The base scene.
    grids : list of (dotted key, values)
        From :func:`parse_grid`; at most :data:`MAX_POINTS` points in all.
    out_dir : Path
        Output folder (locked while the sweep runs); a ``sweep.csv`` already there marks
        points as done when their ``scene_key`` matches, and its other rows are kept.
    solver : {"fe", "shooting"}
    scheduler : str, optional
        Address of a running Dask scheduler (e.g. ``tcp://host:8786``).
    workers : int, optional
        Local processes, >= 1 (default: the number of cores); capped at the cores and the
        points still to run, with a logged warning when above the cores.
    progress : callable, optional
        Called with each finished row.
    no_worker_timeout : float
        Dask only: seconds without any worker after which the points not done are marked
        failed.
    timings : dict, optional
        Filled with ``{point id: seconds}``: how long each point run here took in its worker
        (:func:`timed_point`; points reused from the table have none). Not written to the
        table.

    Returns
    -------
    list of dict
        This grid's summary rows in grid order (``status`` ok / stopped / failed); the table
        has the rows of earlier sweeps into the folder too, after them.

    Raises
    ------
    InputError
        A bad grid (see :func:`grid_points`), ``workers`` < 1, a ``sweep.csv`` in the folder
        that is not a sweep table, a table that would have more than :data:`MAX_POINTS` rows,
        a mesh file that cannot be read, an unreachable scheduler.
    """
    solver = get_solver(solver).name
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers: must be an integer >= 1 (got {workers!r}); at most the "
                         f"{os.cpu_count() or 1} cores are used")

    keys_of_grid = _check_grids(grids)
    points = [dict(zip(keys_of_grid, combo, strict=True))
              for combo in itertools.product(*(v for _, v in grids))]
    # every point resolved (and so validated) before a folder is made
    dicts = {_point_id(p): scene_to_dict(scene.replace(**p)) for p in points}
    out_dir = Path(out_dir)
    made = not out_dir.exists()
    out_dir = prepare_out_dir(out_dir)
    try:
        with FolderLock(out_dir):
            check_folder_command(out_dir, "sweep")
            held = _lock_identity(out_dir)
            if held:
                _HELD_LOCKS.add(held)
            try:
                remove_stale_temporaries(out_dir)
                return _run_locked(scene, grids, points, dicts, out_dir, solver, scheduler, workers,
                                   progress, no_worker_timeout, timings)
            finally:
                _HELD_LOCKS.discard(held)
    except InputError:
        if made:  # a rejected sweep (an unreachable scheduler, say) leaves no empty folder
            _remove_if_empty(out_dir)
        raise


def _lock_identity(folder: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(folder / LOCK)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _remove_if_empty(folder: Path) -> None:
    """Remove ``folder`` when it holds nothing but its lock file."""
    try:
        if all(p.name == LOCK for p in folder.iterdir()):
            (folder / LOCK).unlink(missing_ok=True)
            folder.rmdir()
    except OSError:
        pass


def _run_locked(scene, grids, points, dicts, out_dir, solver, scheduler, workers, progress,
                no_worker_timeout, timings=None):
    table = out_dir / "sweep.csv"
    shas: dict = {}  # each mesh file read once
    keys = {}
    for pid, d in dicts.items():
        mesh = (d.get("fe") or {}).get("mesh")
        if mesh not in shas:
            shas[mesh] = _mesh_sha(mesh)
        keys[pid] = scene_key(d, solver, shas[mesh])
    # the earlier table: one row per scene_key, in its order (rows without a key are kept as
    # they are)
    stored, stored_keys = [], set()
    for row in _read_table(table):
        k = row.get("scene_key", "")
        if k and k in stored_keys:
            continue
        stored_keys.add(k)
        stored.append(row)
    by_key = {row["scene_key"]: row for row in stored if row.get("scene_key")}
    by_id = {_point_id(p): p for p in points}
    done = {pid: _reused(by_key[k], by_id[pid], k) for pid, k in keys.items()
            if k in by_key and by_key[k].get("status") in ("ok", "stopped")}
    grid_keys = set(keys.values())
    others = [r for r in stored if r.get("scene_key") not in grid_keys or not r.get("scene_key")]
    if len(points) + len(others) > MAX_POINTS:
        raise InputError(f"--out: {table} holds {len(others)} rows of other sweeps; with this grid's "
                         f"{len(points)} points it would have {len(points) + len(others)}, more "
                         f"than the {MAX_POINTS} of a sweep table: choose another --out")
    stale = len([1 for pid, k in keys.items() if k in by_key and pid not in done])
    todo = [p for p in points if _point_id(p) not in done]
    log.info("sweep: %d points, %d already done%s%s", len(points), len(points) - len(todo),
             f", {stale} stored failed rows: run again" if stale else "",
             f"; {len(others)} rows of other sweeps kept" if others else "")
    results: dict[str, dict] = dict(done)

    def rest() -> list[dict]:
        """The stored rows not (yet) replaced by a row of this grid."""
        taken = {keys[pid] for pid in results} | {r.get("scene_key") for r in results.values()}
        return [r for r in stored if not r.get("scene_key") or r.get("scene_key") not in taken]

    def finished(row, seconds=None):
        if seconds is not None and timings is not None:
            timings[row["id"]] = seconds
        results[row["id"]] = row
        _write_table(table, [*results.values(), *rest()])  # on disk as it comes
        if progress is not None:
            progress(row)

    if todo:
        if scheduler is None:
            n = _worker_count(workers, len(todo))
            _preload(solver)
        else:
            n = workers
            if workers is not None:
                log.info("--workers %d is not used with --scheduler (the cluster's workers run "
                         "the points)", workers)
        executor, client = _make_executor(scheduler, n)
        quiet = _DaskLogs()
        with quiet if client is not None else contextlib.nullcontext():
            try:
                lost, _ = _drain(executor, client, todo, dicts, keys, solver, finished,
                                 no_worker_timeout, scheduler, quiet)
            finally:
                if client is None:
                    executor.shutdown(wait=True, cancel_futures=True)
                else:  # what is still pending on a cluster without workers is not waited for
                    try:
                        executor.shutdown(wait=False)
                        client.close()
                    except Exception:  # noqa: BLE001 - closing a client of a lost scheduler
                        log.debug("closing the Dask client", exc_info=True)
        # a local worker died: its pool is broken; run those points one process each
        for pid in lost:
            with _local_pool(1) as single:
                fut = single.submit(timed_point, dicts[pid], by_id[pid], solver)
                try:
                    finished(*fut.result())
                except BrokenProcessPool:
                    finished(_failed_row(by_id[pid], keys[pid], "the worker process died "
                                         "(killed, out of memory or crashed)"))
    ordered = [_normalise(results[_point_id(p)]) for p in points]
    _write_table(table, [*ordered, *rest()])
    try:
        plot_map(ordered, [k for k, _ in grids], out_dir / "sweep_map.png",
                 title=f"sweep of {scene.name}: wrinkling onset pressure")
    except ImportError:
        log.warning("matplotlib not installed: no sweep_map.png")
    return ordered


def _drain(executor, client, todo, dicts, keys, solver, finished, no_worker_timeout,
           scheduler=None, quiet=None) -> tuple[list[str], bool]:
    """Submit the points, hand each finished row to ``finished``.

    Returns the ids lost with a broken local pool, and whether the Dask scheduler was lost
    (the points not done then have failed rows saying so).
    """
    futures = {executor.submit(timed_point, dicts[_point_id(p)], p, solver): p for p in todo}
    pending = set(futures)
    lost: list[str] = []
    no_worker_since = None
    while pending:
        ready, pending = wait(pending, timeout=2.0, return_when=FIRST_COMPLETED)
        cut_off = []  # points whose futures went with the scheduler
        for fut in ready:
            point = futures[fut]
            pid = _point_id(point)
            try:
                finished(*fut.result())
            except BrokenProcessPool:
                lost.append(pid)
            except (CancelledError, OSError) as exc:
                if _scheduler_lost(client):
                    cut_off.append(point)
                    continue
                why = ("cancelled on the Dask cluster" if isinstance(exc, CancelledError)
                       else _one_line(exc))
                finished(_failed_row(point, keys[pid], why))
            except Exception as exc:  # noqa: BLE001 - e.g. dask's KilledWorker
                finished(_failed_row(point, keys[pid], _one_line(exc)))
        if client is None:
            continue
        n_workers = 0
        if pending and not cut_off and not _scheduler_lost(client):
            try:
                n_workers = len(client.scheduler_info().get("workers", {}))
            except Exception:  # noqa: BLE001 - the scheduler itself may be gone: see below
                n_workers = 0
        if cut_off or (pending and _scheduler_lost(client)):
            if quiet is not None:
                quiet.lost = True
            reason = f"the Dask scheduler at {scheduler} was lost"
            not_done = cut_off + [futures[f] for f in pending]
            log.error("sweep: %s; %d point%s not done", reason, len(not_done),
                      "" if len(not_done) == 1 else "s")
            for fut in pending:
                fut.cancel()
            for point in not_done:
                finished(_failed_row(point, keys[_point_id(point)], reason))
            return lost, True
        if not pending:
            continue
        if n_workers:
            no_worker_since = None
            continue
        now = time.monotonic()
        if no_worker_since is None:
            no_worker_since = now
            log.warning("sweep: the Dask scheduler has no worker; waiting up to %g s",
                        no_worker_timeout)
        elif now - no_worker_since >= no_worker_timeout:
            reason = f"no Dask worker for {no_worker_timeout:g} s (the workers died or left)"
            log.error("sweep: %s; %d points not done", reason, len(pending))
            for fut in pending:
                fut.cancel()
                point = futures[fut]
                finished(_failed_row(point, keys[_point_id(point)], reason))
            pending = set()
    return lost, False


def _normalise(row: dict) -> dict:
    """Rows read back from CSV are strings; give every row the same (text) form."""
    return {k: _fmt(v) if not isinstance(v, str) else v for k, v in row.items()}


def _log_axis(values) -> bool:
    """A log axis for a swept key whose values are positive and span more than 20x (rim.k)."""
    v = np.asarray([x for x in values if np.isfinite(x)])
    return len(np.unique(v)) > 2 and bool(np.all(v > 0)) and v.max() / v.min() > 20


_QUANTITY_LABELS = {"wrinkling_P": "wrinkling onset pressure $P$", "P_end": "pressure at the end $P$",
                    "rho0_end": r"$\rho(0)$ at the end"}

#: axis labels of the keys most often swept (others: :func:`key_label`)
_KEY_LABELS = {
    "rim.k": "rim stiffness $k$",
    "rim.radius": "rim radius $a$ (per $R$)",
    "torus.r": "sectional radius $r$ (per $R$)",
    "material.C2": "Mooney–Rivlin $C_2$ (= $C_2 / C_1$)",
    "material.mu": r"shear modulus $\mu$",
    "fe.elements": "FE elements",
    "fe.order": "FE element order",
    "path.P_max": "largest pressure $P$",
}
#: at most this many distinct values of a key are each given a tick of their own
_MAX_VALUE_TICKS = 12


def key_label(key: str) -> str:
    """A readable axis label of a swept scene key: ``"rim stiffness $k$"`` for ``rim.k``.

    A key without a label of its own is named by the first phrase of its description
    (:func:`fem_torus.scene.describe_keys`) and the key: ``"sectional radius (torus.r)"``.
    """
    if key in _KEY_LABELS:
        return _KEY_LABELS[key]
    from .scene import describe_keys

    for name, _default, meaning in describe_keys():
        if name == key and meaning:
            phrase = meaning.split(";")[0].split(",")[0].split(" (")[0].strip()
            return f"{phrase} ({key})" if phrase else key
    return key


def _value_ticks(axis, values, log_scale: bool) -> None:
    """A tick at each swept value (``20, 100, 1000`` on a log axis too, not only the decades),
    labelled as it was given; many values keep the automatic ticks."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

    v = np.unique(np.asarray([x for x in values if np.isfinite(x)], dtype=float))
    if not 0 < v.size <= _MAX_VALUE_TICKS:
        return
    axis.set_major_locator(FixedLocator(v))
    axis.set_major_formatter(FixedFormatter([f"{x:g}" for x in v]))
    if log_scale:
        axis.set_minor_locator(NullLocator())  # no unlabelled decade ticks between them


def plot_map(rows: list[dict], keys: list[str], path: Path, quantity: str = "wrinkling_P",
             title: str = ""):
    """A map of ``quantity`` over the grid: a line for one key, a coloured grid for two.

    Points without a value are drawn apart by why: the path reached its end without the event
    ("no onset before the path's end") or it stopped or failed first ("path ended first").
    Keys whose values span more than 20x (``rim.k``) get a log axis. The axes are labelled by
    what the keys mean (:func:`key_label`) with a tick at each swept value (up to 12 of them).
    300 dpi (a PDF embeds TrueType fonts); ``title`` and the swept keys go into the file's
    metadata, not onto the picture. Returns the figure.
    """
    from matplotlib.figure import Figure

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return float("nan")

    fig = Figure(figsize=(6.4, 4.6), layout="constrained")
    ax = fig.subplots()
    z = np.array([num(r.get(quantity)) for r in rows])
    ok = np.array([str(r.get("status", "ok")) == "ok" for r in rows])
    has = np.isfinite(z)
    never, ended = ~has & ok, ~has & ~ok
    label = _QUANTITY_LABELS.get(quantity, quantity)
    x = np.array([num(r[keys[0]]) for r in rows])
    if len(keys) == 1:
        order = np.argsort(x)
        xs, zs, hs = x[order], z[order], has[order]
        ax.plot(xs[hs], zs[hs], "o-", color="C0", label=label)
        # points without a value along the bottom of the axes (not at a value they lack)
        edge = ax.get_xaxis_transform()
        if never.any():
            ax.plot(x[never], np.full(never.sum(), 0.04), "o", mfc="none", color="0.35",
                    transform=edge, clip_on=False, label="no onset before the path's end")
        if ended.any():
            ax.plot(x[ended], np.full(ended.sum(), 0.04), "x", color="C3", transform=edge,
                    clip_on=False, label="path ended first")
        ax.set_ylabel(label)
        ax.legend(loc="best")
    else:
        y = np.array([num(r[keys[1]]) for r in rows])
        if has.any():
            sc = ax.scatter(x[has], y[has], c=z[has], s=140, cmap="viridis", marker="s")
            fig.colorbar(sc, ax=ax, label=label)
        if never.any():
            ax.scatter(x[never], y[never], s=140, marker="s", facecolors="none", edgecolors="0.35",
                       label="no onset before the path's end")
        if ended.any():
            ax.scatter(x[ended], y[ended], s=90, marker="x", color="C3", label="path ended first")
        ax.set_ylabel(key_label(keys[1]))
        if _log_axis(y):
            ax.set_yscale("log")
        _value_ticks(ax.yaxis, y, _log_axis(y))
        if never.any() or ended.any():
            fig.legend(loc="outside lower center", ncols=2, fontsize=8)
    ax.set_xlabel(key_label(keys[0]))
    if _log_axis(x):
        ax.set_xscale("log")
    _value_ticks(ax.xaxis, x, _log_axis(x))
    ax.margins(0.08, 0.12)  # markers clear of the frame
    ax.grid(True, alpha=0.3)
    meta = {"Title": title or f"sweep over {', '.join(keys)}: {quantity}"}
    from matplotlib import rc_context

    from .plots import PRINT_RC

    with rc_context(PRINT_RC):
        fig.savefig(path, dpi=300, metadata=meta)
    return fig
