"""The stability matrix: hard scenes run with both solvers, one row per (case, solver).

Each run happens in its own process with a wall-clock limit, so a run that hangs is reported as
such instead of stopping the study. Every row is either converged -- and then checked against
the other solver on the requested states -- or failed with the solver's reason.

Columns: ``case, solver, status, converged, reason, steps, newton_iters, step_cuts, max_lam1,
fe_shooting_diff, wall_s``. ``status`` is ``ok`` (the path finished), ``stopped`` (it ended
early: ``reason`` says where and why) or ``error`` (the run raised, or gave no answer within
the time limit). ``fe_shooting_diff`` is the largest relative difference over the requested
states and :data:`fem_torus.compare.COMPARED` (on both rows of a case). ``fem-torus study
stability`` exits 3 when any row is not ``ok``.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..app import SOLVERS, get_solver
from ..compare import COMPARED, CompareRow, value_of
from ..errors import InputError
from ..results import EMPTY_WHEN_TAUT
from ..scene import load_scene

log = logging.getLogger(__name__)

__all__ = ["CASES", "Case", "run_stability", "fe_shooting_diff", "write_csv", "COLUMNS"]

COLUMNS = ["case", "solver", "status", "converged", "reason", "steps", "newton_iters", "step_cuts",
           "max_lam1", "fe_shooting_diff", "wall_s"]


@dataclass(frozen=True)
class Case:
    """One hard scene: a bundled base scene and the overrides that make it hard."""

    name: str
    base: str
    overrides: tuple[str, ...]
    why: str


CASES: list[Case] = [
    Case("k=20", "paper-compliant-k20-C0.3", ("path.P_max=4.0",), "the paper's compliant rim"),
    Case("k=1e3", "paper-compliant-k20-C0.3", ("rim.k=1e3", "path.P_max=4.0"), "stiff rim"),
    Case("k=1e5", "paper-compliant-k20-C0.3", ("rim.k=1e5", "path.P_max=4.0"), "very stiff rim"),
    # the penalty layer at the junction is sqrt(T / k) ~ 2e-3 wide: 128 elements (h = 0.025)
    # place the junction to ~2 % of the contact length, 2048 elements to 1e-6
    Case("k=1e5 2048el", "paper-compliant-k20-C0.3", ("rim.k=1e5", "path.P_max=4.0",
                                                      "fe.elements=2048"),
         "very stiff rim, layer resolved"),
    Case("k=1e8", "paper-compliant-k20-C0.3", ("rim.k=1e8", "path.P_max=4.0"),
         "penalty at the rigid limit"),
    Case("rigid", "paper-rigid-C0.3", ("path.P_max=4.0",), "active-set contact"),
    Case("C2=0", "free-neo-hookean", (), "pressure maximum (limit point)"),
    Case("C2=5", "paper-free-C0.3", ("material.C2=5.0", "path.rho0_max=2.5",
                                     "output.at_P=[1.0]", "output.at_rho0=[2.0]"),
         "strongly stiffening material"),
    Case("r=0.05", "paper-free-C0.3", ("torus.r=0.05", "path.rho0_max=1.5",
                                       "output.at_P=[1.0]", "output.at_rho0=[1.2]"),
         "thin torus"),
    # the inner equator lies at radius 0.05: its layer needs the mesh graded toward it (the
    # onset pressure on 128 uniform elements is 2e-3 low, on graded-256 within 3e-6)
    Case("r=0.95", "paper-free-C0.3", ("torus.r=0.95", "path.rho0_max=4.0",
                                       "output.at_P=[0.5]", "output.at_rho0=[3.0]",
                                       "fe.mesh=graded-256"),
         "fat torus, inner equator near the axis"),
    Case("lam1~10", "paper-free-C0.3", ("path.rho0_max=4.6", "output.at_rho0=[4.5]"),
         "huge stretches"),
    Case("4 elements", "paper-free-C0.3", ("fe.elements=4",), "coarsest mesh"),
    Case("2048 elements", "paper-free-C0.3", ("fe.elements=2048", "path.rho0_max=3.0",
                                              "output.at_rho0=[2.5]"), "finest mesh"),
    # the FE stresses at P -> 0 carry the discretisation error of the undeformed circle, which
    # does not vanish with P: O(h^2) for P2 (|T2| error 1.5e-4 on 128, 4e-7 on 2048 elements,
    # above T2 = P r / 2 = 2.5e-7 at P = 1e-6) but 1e-13 for P3 on 2048 elements
    Case("P=1e-6", "paper-free-C0.3", ("output.at_P=[1e-6, 1e-3, 1.0]", "path.rho0_max=2.0",
                                       "output.at_rho0=[]", "fe.order=3", "fe.elements=2048"),
         "very small first pressures"),
]


def _worker(case: Case, solver: str, queue) -> None:
    """Run one case in a child process and put a summary dict on ``queue``."""
    t0 = time.perf_counter()
    try:
        scene = load_scene(case.base, list(case.overrides))
        result = get_solver(solver).trace_path(scene)
        stats = getattr(result, "stats", {}) or {}
        rows = [s.row() for s in result.states]
        lam1 = [max(r.get("l1_max", r["l1_pi"]), r["l1_0"], r["l1_pi"]) for r in rows]
        finite = all(np.isfinite(float(v)) for r in rows for k, v in r.items()
                     if isinstance(v, float) and k not in EMPTY_WHEN_TAUT)
        out = {
            "status": "ok" if result.completed and finite else "stopped",
            "converged": int(result.completed and finite),
            "reason": result.reason if finite else "non-finite value in a state",
            "steps": len(rows),
            "newton_iters": stats.get("newton_iterations", ""),
            "step_cuts": stats.get("step_cuts", ""),
            "max_lam1": max(lam1) if lam1 else float("nan"),
            "requested": [r for r in rows if r["requested"]],
        }
    except Exception as exc:  # reported in the table, never raised through the study
        out = {"status": "error", "converged": 0, "reason": f"{type(exc).__name__}: {exc}", "steps": 0}
    out["wall_s"] = time.perf_counter() - t0
    queue.put(out)


def _run_limited(case: Case, solver: str, limit_s: float) -> dict:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_worker, args=(case, solver, queue), daemon=True)
    proc.start()
    t0 = time.monotonic()
    try:
        while True:
            try:
                return queue.get(timeout=min(1.0, max(limit_s - (time.monotonic() - t0), 0.01)))
            except Exception:  # queue.Empty: still running, or the process died
                if not proc.is_alive():
                    try:
                        return queue.get(timeout=1.0)
                    except Exception:
                        code = proc.exitcode
                        return {"status": "error", "converged": 0, "steps": 0,
                                "reason": f"the run's process died (exit code {code})",
                                "wall_s": time.monotonic() - t0}
                if time.monotonic() - t0 >= limit_s:
                    return {"status": "error", "converged": 0,
                            "reason": f"no answer within {limit_s:g} s (stopped)", "steps": 0,
                            "wall_s": limit_s}
    finally:
        proc.join(timeout=5)
        if proc.is_alive():
            proc.kill()


def fe_shooting_diff(a: list[dict], b: list[dict]) -> float:
    """Largest relative difference over the requested states that both solvers report.

    ``a`` and ``b`` are the requested ``path.csv`` rows of the two solvers.

    States are paired by their target: the same P or rho(0) to 1e-9 (``output.at_P`` and
    ``output.at_rho0`` are landed exactly by both) or else, for the located onset, P and
    rho(0) both within 1e-3; a state that the other solver lacks is not paired with another.
    """
    def gaps(ra, rb):
        return (abs(ra["P"] - rb["P"]) / (1.0 + abs(rb["P"])),
                abs(ra["rho0"] - rb["rho0"]) / abs(rb["rho0"]))

    def partner(ra):
        exact = [rb for rb in b if min(gaps(ra, rb)) <= 1e-9]
        if exact:
            return exact[0]
        near = [rb for rb in b if max(gaps(ra, rb)) <= 1e-3]
        return min(near, key=lambda rb: max(gaps(ra, rb)), default=None)

    stresses = ("T1_0", "T2_0", "T1_pi", "T2_pi")
    worst = 0.0
    for ra in a:
        rb = partner(ra)
        if rb is None:
            continue
        # a resultant that is zero to solver tolerance in both (T2 at the located onset) has
        # no relative difference: its size there is the root-finders' tolerance
        zero = 1e-9 * (1.0 + max(abs(float(ra.get(q, 0.0))) for q in stresses))
        for q in COMPARED:
            if q not in ra or q not in rb:
                continue
            if q in stresses and max(abs(float(ra[q])), abs(float(rb[q]))) <= zero:
                continue
            if q in EMPTY_WHEN_TAUT:
                va, vb = value_of(ra[q]), value_of(rb[q])
                if math.isnan(va) or math.isnan(vb):  # taut in one: the region in the other
                    worst = max(worst, 0.0 if math.isnan(va) and math.isnan(vb) else 1.0)
                    continue
            worst = max(worst, CompareRow("", q, float(ra[q]), float(rb[q])).rel_diff)
    return worst


def run_stability(cases=None, limit_s: float = 900.0, progress=None, starting=None) -> list[dict]:
    """Run every case with the FE and the shooting solver; return the table rows.

    Parameters
    ----------
    cases : list of Case, optional
        Default :data:`CASES`.
    limit_s : float
        Wall-clock limit of one run [s], a finite number > 0.
    progress : callable, optional
        Called with each row as soon as it is known (both rows of a case once its second run
        has finished: the FE-shooting difference needs both).
    starting : callable, optional
        Called with ``(case name, solver)`` as each run starts.

    Raises
    ------
    InputError
        When ``limit_s`` is not a finite number > 0 (NaN would disable the limit).
    """
    try:
        limit = float(limit_s)
    except (TypeError, ValueError):
        limit = math.nan
    if not (math.isfinite(limit) and limit > 0):
        raise InputError(f"--limit: must be a finite number > 0 seconds (got {limit_s!r})")
    limit_s = limit
    rows = []
    for case in cases or CASES:
        pair = {}
        for solver in SOLVERS:
            if starting is not None:
                starting(case.name, solver)
            pair[solver] = _run_limited(case, solver, limit_s)
        diff = float("nan")
        if pair["fe"].get("converged") and pair["shooting"].get("converged"):
            diff = fe_shooting_diff(pair["fe"].get("requested", []), pair["shooting"].get("requested", []))
        for solver, out in pair.items():
            row = {"case": case.name, "solver": solver, **{k: out.get(k, "") for k in COLUMNS
                                                             if k not in ("case", "solver")}}
            row["fe_shooting_diff"] = diff
            rows.append(row)
            if progress is not None:
                progress(row)
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    """Write the table (``stability.csv``), replaced whole (a temporary file and a rename):
    called after every finished case, so an interrupted study keeps the rows it finished."""
    from ..output import atomic_write

    fh = io.StringIO(newline="")
    w = csv.DictWriter(fh, fieldnames=COLUMNS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, fh.getvalue())
