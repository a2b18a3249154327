"""Work-precision study: error against wall time for FE meshes and shooting tolerances.

Every run traces the whole path of one scene and lands on its requested states. The error of a
run is the largest relative difference, over the requested states and the compared ``path.csv``
quantities (:data:`fem_torus.compare.COMPARED`), against a reference run: the shooting solution
with ``newton`` at an integrator tolerance ten times tighter than the tightest of the ladder
(but not below 1e-13, where DOP853 runs out of digits). Each run is timed by wall clock, best of
``repeats``. A shooting run at integrator tolerance ``rtol`` accepts a shooting residual
``e_max = max(shooting.e_max, 100 rtol)``: the residual of an integration that is only accurate
to rtol cannot be driven below that.

Notes
-----
The observed order of an FE variant is the slope p of the least-squares fit

    log(error) = p log(h) + c,   h = pi / elements,

over the meshes whose error stays above a floor (100 x the reference's own accuracy), so that
the fit is not spoiled by the reference's error.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..app import SOLVERS
from ..compare import COMPARED, CompareRow, requested_rows, value_of
from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["Run", "StudyResult", "error_vs_time", "write_csv", "plot", "observed_orders"]

#: error below this is taken as "at the reference's accuracy" and left out of order fits
ERROR_FLOOR = 1e-10


@dataclass
class Run:
    """One timed run of the study."""

    solver: str
    variant: str
    resolution: float
    wall_s: float
    error: float
    n_states: int
    completed: bool
    worst: str = ""


@dataclass
class StudyResult:
    """All runs of a study and the reference it was measured against."""

    runs: list[Run] = field(default_factory=list)
    reference: str = ""


def run_error(result, reference: dict[str, dict], scene) -> tuple[float, str]:
    """Largest relative difference of a result's requested states against the reference rows.

    A state the run did not reach counts as an infinite error.
    """
    rows = requested_rows(result, scene)
    worst, where = 0.0, ""
    for label, ref in reference.items():
        if label not in rows:
            return float("inf"), f"{label} not reached"
        for q in COMPARED:
            if q in ref and q in rows[label]:
                rel = CompareRow(label, q, value_of(rows[label][q]), value_of(ref[q])).rel_diff
                if math.isnan(rel):  # a wrinkled region in one of the two only
                    rel = 0.0 if math.isnan(value_of(ref[q])) == math.isnan(
                        value_of(rows[label][q])) else math.inf
                if rel > worst:
                    worst, where = rel, f"{label} {q}"
    return worst, where


def _timed(fn, repeats: int):
    best, result = float("inf"), None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def error_vs_time(
    scene,
    orders=(1, 2),
    elements=(8, 16, 32, 64, 128, 256, 512, 1024),
    rtols=(1e-6, 1e-8, 1e-10, 1e-12),
    methods=("newton", "nelder-mead"),
    repeats: int = 3,
    progress=None,
    contacts=(),
) -> StudyResult:
    """Run the work-precision study of one scene.

    Parameters
    ----------
    scene : Scene
        The scene; its requested states are where errors are measured.
    orders, elements : sequences of int
        FE element orders and mesh sizes (uniform meshes).
    rtols : sequence of float
        Integrator tolerances of the shooting ladder (``atol = rtol / 10``).
    methods : sequence of str
        Shooting searches.
    repeats : int
        Each run is timed this many times and the best time kept (runs above 5 s once).
    progress : callable, optional
        Called with each finished :class:`Run` (the CLI prints a line).
    contacts : sequence of str
        Rigid rim only: further ``fe.contact`` methods to run beside the scene's own; every
        FE variant is then named ``P<order> <method>`` (e.g. ``P2 moving-node``,
        ``P2 active-set``).
    """
    fe, shooting = SOLVERS["fe"], SOLVERS["shooting"]
    out = scene.output
    if not (out.at_P or out.at_rho0 or out.at_V or out.at_m):
        raise InputError("output.at_P / output.at_rho0 / output.at_V / output.at_m: the study needs "
                         "requested states")
    rtol_ref = max(min(rtols) / 10.0, 1e-13)
    ref_scene = scene.replace(**{"shooting.method": "newton", "shooting.rtol": rtol_ref,
                                 "shooting.atol": rtol_ref / 10})
    ref_result = shooting.trace_path(ref_scene)
    reference = requested_rows(ref_result, scene)
    study = StudyResult(reference=f"shooting newton rtol={rtol_ref:g}")
    log.info("reference: %s, %d requested states", study.reference, len(reference))

    def record(solver, variant, resolution, s):
        """Run one variant (timed as ``repeats`` traces of scene ``s``) and keep its error."""
        def fn():
            return solver.trace_path(s)

        first_t0 = time.perf_counter()
        result = fn()
        first = time.perf_counter() - first_t0
        wall = first
        if repeats > 1 and first < 5.0:
            wall = min(first, _timed(fn, repeats - 1)[0])
        err, where = run_error(result, reference, scene)
        run = Run(solver.name, variant, resolution, wall, err, len(result.states), result.completed,
                  where)
        study.runs.append(run)
        if progress is not None:
            progress(run)

    rigid = scene.rim is not None and scene.rim.kind == "rigid"
    extra = [c for c in contacts if rigid and c != scene.fe.contact]
    for contact in (None, *extra):
        for order in orders:
            for n in elements:
                s = scene.replace(**{"fe.order": order, "fe.elements": n})
                variant = f"P{order}"
                if contact is not None:
                    s = s.replace(**{"fe.contact": contact})
                    variant = f"P{order} {contact}"
                elif extra:
                    variant = f"P{order} {scene.fe.contact}"
                record(fe, variant, n, s)
    for method in methods:
        for rtol in rtols:
            s = scene.replace(**{"shooting.method": method, "shooting.rtol": rtol,
                                 "shooting.atol": rtol / 10,
                                 "shooting.e_max": max(scene.shooting.e_max, 100 * rtol)})
            record(shooting, method, rtol, s)
    return study


def observed_orders(study: StudyResult) -> dict[str, float]:
    """Fitted convergence order of each FE variant (slope of log error on log h)."""
    orders = {}
    for variant in sorted({r.variant for r in study.runs if r.solver == "fe"}):
        runs = [r for r in study.runs if r.variant == variant and np.isfinite(r.error)
                and r.error > ERROR_FLOOR]
        if len(runs) >= 2:
            h = np.pi / np.array([r.resolution for r in runs])
            err = np.array([r.error for r in runs])
            orders[variant] = float(np.polyfit(np.log(h), np.log(err), 1)[0])
    return orders


def write_csv(study: StudyResult, path: Path) -> None:
    """``error_vs_time.csv``: solver, variant, resolution, wall_s, error, and what explains it."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["solver", "variant", "resolution", "wall_s", "error", "n_states",
                    "completed", "worst"])
        for r in study.runs:
            w.writerow([r.solver, r.variant, repr(r.resolution), repr(r.wall_s), repr(r.error),
                        r.n_states, int(r.completed), r.worst])


def plot(study: StudyResult, path: Path, title: str = "") -> None:
    """Log-log work-precision diagram: error against wall time, one line per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    markers = {"P1": "o", "P2": "s", "P3": "^", "newton": "D", "nelder-mead": "v",
               "P1 active-set": "x", "P2 active-set": "+", "P1 moving-node": "o",
               "P2 moving-node": "s"}
    for (solver, variant) in dict.fromkeys((r.solver, r.variant) for r in study.runs):
        runs = [r for r in study.runs if r.variant == variant and r.solver == solver
                and np.isfinite(r.error) and r.error > 0]
        if not runs:
            continue
        label = f"FE {variant}" if solver == "fe" else f"shooting, {variant}"
        ax.loglog([r.wall_s for r in runs], [r.error for r in runs],
                  marker=markers.get(variant, "o"), ls="-" if solver == "fe" else "--",
                  label=label)
    ax.set_xlabel("wall time per path  [s]")
    ax.set_ylabel("max relative error at requested states  [-]")
    if title:  # none by default: the file name says what it is (a figure for print)
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=300)
    plt.close(fig)
