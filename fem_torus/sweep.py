"""Parameter sweeps: the independent scenes of a grid, run in parallel, one summary table.

``fem-torus sweep SCENE --grid rim.k=20,100,1000 --grid material.C2=0.2:0.6:5`` builds the
Cartesian product of the grids on top of the scene and runs every point through an executor
with the :class:`concurrent.futures.Executor` interface:

* local processes (:class:`~concurrent.futures.ProcessPoolExecutor`) by default;
* a Dask cluster (``dask.distributed``, the optional ``dask`` extra) when a scheduler address
  is given -- the same sweep then runs on the cluster's workers.

Each finished point is written to ``sweep.csv`` at once (the table is replaced atomically); a
re-run with the same output folder skips the points already there *for the same problem*: a row
is reused only when its ``scene_key`` -- a digest of the point's whole resolved scene and the
solver -- matches, so a changed base scene (``--set material.C2=0.5``) runs every point again.
When the sweep is complete the table is rewritten in grid order, so two runs of the same sweep
-- whatever the executor -- give identical tables.

A point never takes the sweep down with it: its row has ``status`` ``ok`` (completed),
``stopped`` (the path ended early: ``reason`` says where and why) or ``failed`` (the run raised
or its worker process died; ``reason`` says what). Failed points are run again by a re-run.
A local worker process that dies breaks its pool; the points that were running are then run
again one per process, so the one that kills its process is the one marked failed. On a Dask
cluster the sweep watches the scheduler: with no worker for ``no_worker_timeout`` seconds the
points still to do are marked failed and the table is written.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import logging
import os
import time
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from .app import get_solver
from .compare import requested_rows
from .errors import InputError
from .output import LOCK, FolderLock, atomic_write, prepare_out_dir, remove_stale_temporaries
from .scene import Scene, scene_from_dict, scene_to_dict

log = logging.getLogger(__name__)

__all__ = ["parse_grid", "grid_points", "run_point", "run_sweep", "plot_map"]

#: per-requested-pressure quantities in the summary table
AT_P_COLUMNS = ["rho0", "contact_angle", "l1_0", "l2_0", "l1_pi", "l2_pi", "T2_min"]


def parse_grid(spec: str) -> tuple[str, list]:
    """Parse ``table.key=v1,v2,...`` or ``table.key=start:stop:count`` (linspace, inclusive).

    Raises
    ------
    InputError
        Naming ``--grid`` and the expected forms.
    """
    if "=" not in spec:
        raise InputError(f"--grid: expected table.key=v1,v2,... or table.key=a:b:n (got {spec!r})")
    key, text = (s.strip() for s in spec.split("=", 1))
    if key.count(".") != 1:
        raise InputError(f"--grid: the key must be table.key, e.g. rim.k (got {key!r})")
    try:
        if ":" in text:
            a, b, n = text.split(":")
            if int(n) < 1:
                raise ValueError
            values = [float(v) for v in np.linspace(float(a), float(b), int(n))]
        else:
            values = [_number_or_text(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--grid: {key}: bad values {text!r} (use v1,v2,... or a:b:n)") from None
    if not values:
        raise InputError(f"--grid: {key}: no values")
    return key, values


def _number_or_text(v: str):
    try:
        return int(v) if v.lstrip("-").isdigit() else float(v)
    except ValueError:
        return v


def grid_points(scene: Scene, grids: list[tuple[str, list]]) -> list[dict]:
    """The grid's points as ``{dotted key: value}`` dicts, each validated against the scene."""
    keys = [k for k, _ in grids]
    if len(set(keys)) != len(keys):
        raise InputError("--grid: a key is given twice")
    points = [dict(zip(keys, combo, strict=True))
              for combo in itertools.product(*(v for _, v in grids))]
    for point in points:  # validate every point before anything runs
        scene.replace(**point)
    return points


def _point_id(point: dict) -> str:
    return ";".join(f"{k}={point[k]!r}" for k in sorted(point))


def scene_key(scene_dict: dict, solver: str) -> str:
    """Digest of a point's whole resolved scene and solver: when a stored row may be reused."""
    text = json.dumps({"scene": scene_dict, "solver": solver}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def _failed_row(point: dict, key: str, reason: str) -> dict:
    return {"id": _point_id(point), **{k: point[k] for k in sorted(point)}, "scene_key": key,
            "status": "failed", "converged": 0, "reason": reason}


def run_point(scene_dict: dict, point: dict, solver: str) -> dict:
    """Run one grid point and return its summary row (a plain dict, picklable).

    Runs in a worker process (local or on a cluster), so it takes and returns plain data.
    """
    key = scene_key(scene_dict, solver)
    row = {"id": _point_id(point), **{k: point[k] for k in sorted(point)}, "scene_key": key}
    try:
        scene = scene_from_dict(scene_dict)
        result = get_solver(solver).trace_path(scene)
    except InputError as exc:
        return {**row, "status": "failed", "converged": 0, "reason": str(exc)}
    except Exception as exc:  # noqa: BLE001 - one point must not end the sweep
        log.warning("sweep point %s failed", row["id"], exc_info=True)
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return {**row, "status": "failed", "converged": 0,
                "reason": f"{type(exc).__name__}: {text}" if text else type(exc).__name__}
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


def _make_executor(scheduler: str | None, workers: int | None) -> tuple[Executor, object]:
    if scheduler is None:
        return ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1), None
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError("--scheduler: Dask is not installed; pip install 'fem-torus[dask]'") from None
    try:
        client = Client(scheduler, timeout="10s")
    except Exception as exc:  # noqa: BLE001 - dask raises OSError, ValueError, TypeError, ...
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"--scheduler: cannot reach {scheduler!r} ({text}); give the address "
                         "of a running Dask scheduler, e.g. tcp://host:8786") from None
    return client.get_executor(), client


def _read_done(path: Path) -> dict[str, dict]:
    if not path.exists():
        return {}
    with open(path, newline="", encoding="utf-8") as fh:
        return {r["id"]: r for r in csv.DictReader(fh)}


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _write_table(path: Path, rows: list[dict]) -> None:
    """Replace ``path`` by the table of ``rows`` (a temporary file renamed into place)."""
    columns: list[str] = []
    for r in rows:
        columns += [c for c in r if c not in columns]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c, "")) for c in columns])
    atomic_write(path, buf.getvalue(), sync=False)


def run_sweep(
    scene: Scene,
    grids: list[tuple[str, list]],
    out_dir: Path,
    solver: str = "fe",
    scheduler: str | None = None,
    workers: int | None = None,
    progress=None,
    no_worker_timeout: float = 120.0,
) -> list[dict]:
    """Run a sweep and write ``sweep.csv`` (and ``sweep_map.png`` if matplotlib is there).

    Parameters
    ----------
    scene : Scene
        The base scene.
    grids : list of (dotted key, values)
        From :func:`parse_grid`.
    out_dir : Path
        Output folder (locked while the sweep runs); a ``sweep.csv`` already there marks
        points as done when their ``scene_key`` matches.
    solver : {"fe", "shooting"}
    scheduler : str, optional
        Address of a running Dask scheduler (e.g. ``tcp://host:8786``).
    workers : int, optional
        Local processes (default: the number of cores).
    progress : callable, optional
        Called with each finished row.
    no_worker_timeout : float
        Dask only: seconds without any worker after which the points not done are marked
        failed.

    Returns
    -------
    list of dict
        The summary rows in grid order (``status`` ok / stopped / failed).
    """
    solver = get_solver(solver).name

    points = grid_points(scene, grids)
    out_dir = Path(out_dir)
    made = not out_dir.exists()
    out_dir = prepare_out_dir(out_dir)
    try:
        with FolderLock(out_dir):
            remove_stale_temporaries(out_dir)
            return _run_locked(scene, grids, points, out_dir, solver, scheduler, workers, progress,
                               no_worker_timeout)
    except InputError:
        if made:  # a rejected sweep (an unreachable scheduler, say) leaves no empty folder
            _remove_if_empty(out_dir)
        raise


def _remove_if_empty(folder: Path) -> None:
    """Remove ``folder`` when it holds nothing but its lock file."""
    try:
        if all(p.name == LOCK for p in folder.iterdir()):
            (folder / LOCK).unlink(missing_ok=True)
            folder.rmdir()
    except OSError:
        pass


def _run_locked(scene, grids, points, out_dir, solver, scheduler, workers, progress,
                no_worker_timeout):
    table = out_dir / "sweep.csv"
    dicts = {_point_id(p): scene_to_dict(scene.replace(**p)) for p in points}
    keys = {pid: scene_key(d, solver) for pid, d in dicts.items()}
    done = {pid: row for pid, row in _read_done(table).items()
            if pid in keys and row.get("scene_key") == keys[pid] and row.get("status") in ("ok", "stopped")}
    stale = len([1 for pid, row in _read_done(table).items() if pid in keys and pid not in done])
    todo = [p for p in points if _point_id(p) not in done]
    log.info("sweep: %d points, %d already done%s", len(points), len(points) - len(todo),
             f", {stale} stored rows of another scene or failed: run again" if stale else "")
    results: dict[str, dict] = dict(done)

    def finished(row):
        results[row["id"]] = row
        _write_table(table, list(results.values()))  # on disk as it comes
        if progress is not None:
            progress(row)

    if todo:
        by_id = {_point_id(p): p for p in todo}
        executor, client = _make_executor(scheduler, workers)
        try:
            lost = _drain(executor, client, todo, dicts, solver, finished, no_worker_timeout)
        finally:
            if client is None:
                executor.shutdown(wait=True, cancel_futures=True)
            else:  # what is still pending on a cluster without workers is not waited for
                executor.shutdown(wait=False)
                client.close()
        # a local worker died: its pool is broken; run those points one process each
        for pid in lost:
            with ProcessPoolExecutor(max_workers=1) as single:
                fut = single.submit(run_point, dicts[pid], by_id[pid], solver)
                try:
                    finished(fut.result())
                except BrokenProcessPool:
                    finished(_failed_row(by_id[pid], keys[pid], "the worker process died "
                                         "(killed, out of memory or crashed)"))
    ordered = [_normalise(results[_point_id(p)]) for p in points]
    _write_table(table, ordered)
    try:
        plot_map(ordered, [k for k, _ in grids], out_dir / "sweep_map.png",
                 title=f"sweep of {scene.name}: wrinkling onset pressure")
    except ImportError:
        log.warning("matplotlib not installed: no sweep_map.png")
    return ordered


def _drain(executor, client, todo, dicts, solver, finished, no_worker_timeout) -> list[str]:
    """Submit the points, hand each finished row to ``finished``; the ids lost with a pool."""
    futures = {executor.submit(run_point, dicts[_point_id(p)], p, solver): p for p in todo}
    pending = set(futures)
    lost: list[str] = []
    no_worker_since = None
    while pending:
        ready, pending = wait(pending, timeout=2.0, return_when=FIRST_COMPLETED)
        for fut in ready:
            point = futures[fut]
            pid = _point_id(point)
            try:
                finished(fut.result())
            except BrokenProcessPool:
                lost.append(pid)
            except Exception as exc:  # noqa: BLE001 - e.g. dask's KilledWorker, CancelledError
                text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                finished(_failed_row(point, scene_key(dicts[pid], solver),
                                     f"{type(exc).__name__}: {text}" if text else type(exc).__name__))
        if client is None or not pending:
            continue
        try:
            n_workers = len(client.scheduler_info().get("workers", {}))
        except Exception:  # noqa: BLE001 - the scheduler itself is gone
            n_workers = 0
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
                finished(_failed_row(point, scene_key(dicts[_point_id(point)], solver), reason))
            pending = set()
    return lost


def _normalise(row: dict) -> dict:
    """Rows read back from CSV are strings; give every row the same (text) form."""
    return {k: _fmt(v) if not isinstance(v, str) else v for k, v in row.items()}


def _log_axis(values) -> bool:
    """A log axis for a swept key whose values are positive and span more than 20x (rim.k)."""
    v = np.asarray([x for x in values if np.isfinite(x)])
    return len(np.unique(v)) > 2 and bool(np.all(v > 0)) and v.max() / v.min() > 20


_QUANTITY_LABELS = {"wrinkling_P": "wrinkling onset pressure $P$", "P_end": "pressure at the end $P$",
                    "rho0_end": r"$\rho(0)$ at the end"}


def plot_map(rows: list[dict], keys: list[str], path: Path, quantity: str = "wrinkling_P",
             title: str = ""):
    """A map of ``quantity`` over the grid: a line for one key, a coloured grid for two.

    Points without a value are drawn apart by why: the path reached its end without the event
    ("no onset before the path's end") or it stopped or failed first ("path ended first").
    Keys whose values span more than 20x (``rim.k``) get a log axis. 300 dpi; ``title`` and
    the swept keys go into the file's metadata, not onto the picture. Returns the figure.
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
        ax.set_ylabel(keys[1])
        if _log_axis(y):
            ax.set_yscale("log")
        if never.any() or ended.any():
            fig.legend(loc="outside lower center", ncols=2, fontsize=8)
    ax.set_xlabel(keys[0])
    if _log_axis(x):
        ax.set_xscale("log")
    ax.margins(0.08, 0.12)  # markers clear of the frame
    ax.grid(True, alpha=0.3)
    meta = {"Title": title or f"sweep over {', '.join(keys)}: {quantity}"}
    fig.savefig(path, dpi=300, metadata=meta)
    return fig
