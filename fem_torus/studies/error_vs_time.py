"""Work-precision study: error against wall time for FE meshes and shooting tolerances.

Every run traces the whole path of one scene and lands on its requested states. The error of a
run is the largest relative difference, over the requested states and the compared ``path.csv``
quantities (:data:`fem_torus.compare.COMPARED`), against a reference run: the shooting solution
with ``newton`` at an integrator tolerance ten times tighter than the tightest of the ladder
(but not below 1e-13, where DOP853 runs out of digits). Each run is timed by wall clock, best of
``repeats``. A shooting run at integrator tolerance ``rtol`` accepts a shooting residual
``e_max = max(shooting.e_max, 100 rtol)``: the residual of an integration that is only accurate
to rtol cannot be driven below that.

The ladder of runs is :data:`QUICK` by default (FE P1 and P2 on 8...256 elements, shooting
with ``newton`` at rtol = 1e-6...1e-12: well under a minute on two cores) and :data:`FULL` for
the published diagram (meshes up to 1024 elements and the paper's ``nelder-mead`` search,
minutes per run on a long path). A run that stops before its path's end (``completed`` False)
is kept with its error at the states it reached, and said so: ``incomplete`` lists them,
:func:`format_table` and the figure mark them. A warning logged by a run is shown once: the
timing repeats and the other runs that log the same line do not repeat it
(:func:`each_warning_once`).

Beside its true error, every FE run has its own estimate of it, ``err_est``: the largest
a posteriori error estimate (:mod:`fem_torus.fe.estimate`, the ``err_est`` column of
``path.csv`` under ``fe.error_estimate = true``) over the same requested states, and the
effectivity ``err_est / error`` (near 1 in the asymptotic range: the estimate predicts the
error the reference measures). The runs are timed with the estimate off (``wall_s`` is the time
of the path alone); the estimate is then computed on the states of the last timed trace,
outside the clock. Shooting runs have none (NaN: empty fields in the table and the csv).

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
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..app import SOLVERS
from ..compare import COMPARED, CompareRow, requested_rows, requested_states, value_of
from ..errors import InputError

log = logging.getLogger(__name__)

__all__ = ["Run", "StudyResult", "QUICK", "FULL", "ladder_options", "error_vs_time", "write_csv",
           "plot", "observed_orders", "format_table", "each_warning_once", "run_estimate"]

#: error below this is taken as "at the reference's accuracy" and left out of order fits
ERROR_FLOOR = 1e-10

#: the default ladder: every run of a bundled scene in a second or two
QUICK = {"orders": (1, 2), "elements": (8, 16, 32, 64, 128, 256),
         "rtols": (1e-6, 1e-8, 1e-10, 1e-12), "methods": ("newton",)}
#: the published diagram's ladder (``--full``): fine meshes and the paper's Nelder-Mead search
FULL = {"orders": (1, 2), "elements": (8, 16, 32, 64, 128, 256, 512, 1024),
        "rtols": (1e-6, 1e-8, 1e-10, 1e-12), "methods": ("newton", "nelder-mead")}


@dataclass
class Run:
    """One timed run of the study.

    Attributes
    ----------
    solver, variant : str
        ``"fe"`` and ``"P2"`` (or ``"P2 active-set"``), ``"shooting"`` and its search.
    resolution : float
        Elements of an FE run, the integrator tolerance of a shooting run.
    wall_s : float
        Wall time of the path, best of the repeats (an FE run's without its error estimate).
    error : float
        Largest relative difference to the reference over the requested states (inf: a
        requested state not reached).
    n_states, completed, worst, reason
        States of the path, whether it reached its end, where ``error`` is attained and why
        the path stopped early ("" when completed).
    err_est : float
        An FE run's own estimate of ``error``: the largest ``err_est`` over the requested
        states it reached (NaN for shooting runs, or when an estimate failed).
    """

    solver: str
    variant: str
    resolution: float
    wall_s: float
    error: float
    n_states: int
    completed: bool
    worst: str = ""
    reason: str = ""  # why the path stopped early ("" when completed)
    err_est: float = math.nan

    @property
    def effectivity(self) -> float:
        """``err_est / error``; NaN without an estimate or a finite, nonzero error."""
        if not (math.isfinite(self.err_est) and math.isfinite(self.error) and self.error > 0):
            return math.nan
        return self.err_est / self.error

    @property
    def name(self) -> str:
        """``"fe P2 128"``, ``"shooting newton 1e-08"``: the run in one phrase."""
        return f"{self.solver} {self.variant} {self.resolution:g}"


@dataclass
class StudyResult:
    """All runs of a study and the reference it was measured against."""

    runs: list[Run] = field(default_factory=list)
    reference: str = ""

    @property
    def incomplete(self) -> list[Run]:
        """The runs whose path stopped before its end (``completed`` False)."""
        return [r for r in self.runs if not r.completed]


def ladder_options(full: bool, given) -> dict[str, str]:
    """The ladder's command-line options as text: each given one as it is, the others from
    :data:`FULL` (``full``) or :data:`QUICK`.

    ``given`` has attributes ``orders``, ``elements``, ``rtols``, ``methods`` (None when not
    given), as the parsed arguments of ``fem-torus study error-vs-time``.
    """
    ladder = FULL if full else QUICK
    out = {}
    for key, default in ladder.items():
        value = getattr(given, key, None)
        out[key] = value if value is not None else ",".join(
            v if isinstance(v, str) else f"{v:g}" for v in default)
    return out


class _OncePerHandler(logging.Filter):
    """Pass a warning (or worse) only the first time its logger logs that message."""

    def __init__(self):
        super().__init__()
        self.seen: set[tuple[str, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.name, record.getMessage())
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


@contextmanager
def each_warning_once():
    """Within the block, each distinct warning reaches each log handler once.

    A study traces the same scene many times (timing repeats, meshes that share a coarse-mesh
    artefact): the solvers' warnings, one per path, would be printed once per run. The filter
    sits on the handlers (the root logger's, the ``fem_torus`` and ``shooting_ref`` loggers'
    and :data:`logging.lastResort`), which see the records of every logger below them.
    """
    handlers = list(logging.getLogger().handlers)
    for name in ("fem_torus", "shooting_ref"):
        handlers += logging.getLogger(name).handlers
    if logging.lastResort is not None:
        handlers.append(logging.lastResort)
    filters = []
    for handler in dict.fromkeys(handlers):
        f = _OncePerHandler()
        handler.addFilter(f)
        filters.append((handler, f))
    try:
        yield
    finally:
        for handler, f in filters:
            handler.removeFilter(f)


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


def run_estimate(result, reference: dict[str, dict], scene) -> float:
    """The largest FE error estimate over the requested states of ``reference`` a result reached.

    ``scene`` is the run's own (its ``fe.order`` and ``fe.tol`` are the estimator's). Each state
    is estimated as ``fe.error_estimate`` estimates it
    (:class:`~fem_torus.fe.estimate.ErrorEstimator`: the same state solved on the mesh with
    every element split); a state whose row has an ``err_est`` already keeps it. NaN when no
    state was reached or the estimate of a reached one failed (its refined solve did not
    converge): the largest of the others could understate the error.
    """
    from ..fe.estimate import ErrorEstimator

    states = requested_states(result, scene)
    estimator = ErrorEstimator(scene.fe.order, scene.fe.tol)
    worst = math.nan
    for label in reference:
        state = states.get(label)
        if state is None:
            continue
        est = value_of(state.row().get("err_est"))  # (a path that estimated already)
        if math.isnan(est):
            if state.solution is None:
                log.info("%s: no FE solution to estimate the error of", label)
                return math.nan
            est = estimator(state.solution)
        if math.isnan(est):
            log.info("%s: no error estimate (the refined solve at P = %.6g failed)", label, state.P)
            return math.nan
        worst = est if math.isnan(worst) else max(worst, est)
    return worst


def _timed(fn, repeats: int):
    best, result = float("inf"), None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def error_vs_time(
    scene,
    orders=QUICK["orders"],
    elements=QUICK["elements"],
    rtols=QUICK["rtols"],
    methods=QUICK["methods"],
    repeats: int = 3,
    progress=None,
    contacts=(),
    estimate: bool = True,
) -> StudyResult:
    """Run the work-precision study of one scene.

    Parameters
    ----------
    scene : Scene
        The scene; its requested states are where errors are measured.
    orders, elements : sequences of int
        FE element orders and mesh sizes (uniform meshes); default :data:`QUICK`'s.
    rtols : sequence of float
        Integrator tolerances of the shooting ladder (``atol = rtol / 10``).
    methods : sequence of str
        Shooting searches (default ``newton`` only; :data:`FULL` adds ``nelder-mead``).
    repeats : int
        Each run is timed this many times and the best time kept (runs above 5 s once).
    progress : callable, optional
        Called with each finished :class:`Run` (the CLI prints a line).
    contacts : sequence of str
        Rigid rim only: further ``fe.contact`` methods to run beside the scene's own; every
        FE variant is then named ``P<order> <method>`` (e.g. ``P2 moving-node``,
        ``P2 active-set``).
    estimate : bool
        Estimate every FE run's error (:attr:`Run.err_est`, see the module notes); False
        leaves it NaN.

    Returns
    -------
    StudyResult
        The runs in the order they ran; :attr:`StudyResult.incomplete` those that stopped
        early. Each distinct warning of the solvers is logged once (:func:`each_warning_once`).
    """
    with each_warning_once():
        return _study(scene, orders, elements, rtols, methods, repeats, progress, contacts,
                      estimate)


def _study(scene, orders, elements, rtols, methods, repeats, progress, contacts,
           estimate) -> StudyResult:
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
        est = math.nan
        if estimate and solver.name == "fe":  # outside the clock: wall_s is the path's alone
            est = run_estimate(result, reference, s)
        run = Run(solver.name, variant, resolution, wall, err, len(result.states), result.completed,
                  where, "" if result.completed else (result.reason or "stopped"), est)
        if math.isfinite(run.effectivity):
            log.info("%s: error %.3g, estimated %.3g (effectivity %.3g)", run.name, err, est,
                     run.effectivity)
        if not run.completed:
            log.info("%s did not complete (its path stopped early: %s); its error is that of "
                     "the states it reached", run.name, run.reason)
        study.runs.append(run)
        if progress is not None:
            progress(run)

    rigid = scene.rim is not None and scene.rim.kind == "rigid"
    extra = [c for c in contacts if rigid and c != scene.fe.contact]
    for contact in (None, *extra):
        for order in orders:
            for n in elements:
                s = scene.replace(**{"fe.order": order, "fe.elements": n,
                                     "fe.error_estimate": False})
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


def _field(value: float) -> str:
    return "" if math.isnan(value) else repr(value)


def write_csv(study: StudyResult, path: Path) -> None:
    """``error_vs_time.csv``: solver, variant, resolution, wall_s, error, what explains it, and
    an FE run's estimate of its error.

    ``completed`` is 0 for a run whose path stopped early, ``reason`` says why (empty else);
    ``err_est`` and ``effectivity`` (err_est / error) are empty for shooting runs and where
    there is no estimate (:attr:`Run.effectivity`).
    """
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["solver", "variant", "resolution", "wall_s", "error", "n_states",
                    "completed", "worst", "reason", "err_est", "effectivity"])
        for r in study.runs:
            w.writerow([r.solver, r.variant, repr(r.resolution), repr(r.wall_s), repr(r.error),
                        r.n_states, int(r.completed), r.worst, r.reason, _field(r.err_est),
                        _field(r.effectivity)])


def format_table(study: StudyResult) -> str:
    """The study as printed by ``fem-torus study error-vs-time``: one line per run.

    Columns solver, variant, resolution, wall_s, error, err_est and effectivity (an FE run's
    estimate of its error and err_est / error; ``-`` where there is none) and completed (1, or
    0 for a run whose path stopped early); below the table, each incomplete run with why it
    stopped.
    """
    lines = [f"reference: {study.reference}",
             f"{'solver':<9}{'variant':<14}{'resolution':>11}{'wall_s':>11}{'error':>11}"
             f"{'err_est':>11}{'effectivity':>13}{'completed':>11}"]
    for r in study.runs:
        est = "-" if math.isnan(r.err_est) else f"{r.err_est:.2e}"
        eff = "-" if math.isnan(r.effectivity) else f"{r.effectivity:.3f}"
        lines.append(f"{r.solver:<9}{r.variant:<14}{r.resolution:>11g}{r.wall_s:>11.4f}"
                     f"{r.error:>11.2e}{est:>11}{eff:>13}{int(r.completed):>11d}")
    if study.incomplete:
        lines.append(f"{len(study.incomplete)} of {len(study.runs)} runs did not complete "
                     "(completed = 0; the error is that of the states reached):")
        lines += [f"  {r.name}: {r.reason}" for r in study.incomplete]
    return "\n".join(lines)


_MARKERS = {"P1": "o", "P2": "s", "P3": "^", "newton": "D", "nelder-mead": "v",
            "P1 active-set": "x", "P2 active-set": "+", "P1 moving-node": "o",
            "P2 moving-node": "s"}


def plot(study: StudyResult, path: Path | None = None, title: str = ""):
    """Log-log work-precision diagram: error against wall time, one line per variant.

    The legend sits below the axes (it never covers a point). A run that did not complete is
    ringed in black (legend entry "did not complete"); a run with an infinite error (a requested
    state not reached) is drawn at the top edge of the axes, its wall time on the x axis. An FE
    run's estimate of its error (:attr:`Run.err_est`) is a hollow marker of its variant's
    colour at the same wall time (legend entry "FE estimate err_est (hollow)").
    Written to ``path`` (300 dpi; a PDF with TrueType fonts) when given; returns the figure.
    """
    from matplotlib import rc_context
    from matplotlib.figure import Figure
    from matplotlib.transforms import blended_transform_factory

    from ..plots import PRINT_RC

    fig = Figure(figsize=(6.4, 5.0), dpi=300, layout="constrained")
    ax = fig.subplots()
    ax.set_xscale("log")
    ax.set_yscale("log")
    top = blended_transform_factory(ax.transData, ax.transAxes)
    unreached_label = "a requested state not reached (error = inf)"
    estimate_marks: list[str] = []
    for (solver, variant) in dict.fromkeys((r.solver, r.variant) for r in study.runs):
        runs = [r for r in study.runs if r.variant == variant and r.solver == solver]
        shown = [r for r in runs if np.isfinite(r.error) and r.error > 0]
        label = f"FE {variant}" if solver == "fe" else f"shooting, {variant}"
        marker = _MARKERS.get(variant, "o")
        if shown:
            (line,) = ax.plot([r.wall_s for r in shown], [r.error for r in shown],
                                marker=marker, ls="-" if solver == "fe" else "--", label=label)
            color = line.get_color()
        else:
            color = None
        estimated = [r for r in runs if np.isfinite(r.err_est) and r.err_est > 0]
        if estimated:
            (est_line,) = ax.plot([r.wall_s for r in estimated], [r.err_est for r in estimated],
                                  marker=marker, ls="none", mfc="none", ms=9, mew=1.2,
                                  label="_nolegend_")
            if color is None:
                color = est_line.get_color()
            est_line.set_color(color)
            estimate_marks.append(marker)
        unreached = [r for r in runs if not np.isfinite(r.error)]
        if unreached:
            ax.plot([r.wall_s for r in unreached], [0.97] * len(unreached), marker=marker,
                    ls="none", color=color, mfc="none", transform=top, clip_on=False,
                    label=label if not shown else None)
            ax.plot([r.wall_s for r in unreached], [0.97] * len(unreached), marker="^",
                    ls="none", color="0.3", ms=3, transform=top, clip_on=False,
                    label=unreached_label)
            unreached_label = "_"
    if estimate_marks:  # one legend entry for the estimates of every variant
        ax.plot([], [], marker=estimate_marks[0], ls="none", mfc="none", ms=9, mew=1.2,
                color="0.3", label="FE estimate err_est (hollow)")
    bad = [r for r in study.incomplete if np.isfinite(r.error) and r.error > 0]
    if bad:
        ax.plot([r.wall_s for r in bad], [r.error for r in bad], ls="none", marker="o", ms=13,
                mfc="none", mec="k", mew=1.4, label="did not complete (completed = 0)",
                zorder=3)
    bad_inf = [r for r in study.incomplete if not np.isfinite(r.error)]
    if bad_inf:
        ax.plot([r.wall_s for r in bad_inf], [0.97] * len(bad_inf), ls="none", marker="o", ms=13,
                mfc="none", mec="k", mew=1.4, transform=top, clip_on=False, zorder=3,
                label=None if bad else "did not complete (completed = 0)")
    ax.set_xlabel("wall time per path  [s]")
    ax.set_ylabel("max relative error at requested states  [-]")
    if title:  # none by default: the file name says what it is (a figure for print)
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(3, len(handles)),
                   fontsize="small")
    if path is not None:
        with rc_context(PRINT_RC):
            fig.savefig(path, dpi=300, metadata={"Title": title or f"error against run time "
                                                 f"({study.reference})"})
    return fig
