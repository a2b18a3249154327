"""The speed table: every ratio of the speed targets, measured side by side in one run.

``fem-torus bench`` (or ``fem-torus bench all``) prints one table; each row is a ratio of two
times taken in this run, one after the other, with its bound and a pass / FAIL mark:

* ``k-sweep`` -- the FE path of ``paper-compliant-k20-C0.3`` to P = 4 (``output.at_P = [1, 2,
  4]``) at k = 1e2, 1e3, ..., 1e8 against the same path at k = 20 (bound 3x), in-process, best
  of the repeats, with the element count of each mesh (the gliding junction's grading grows
  like log k);
* ``probe`` -- the FE path the reference probe ``../shared/bench/probe_time.py`` describes
  (paper-free-C0.3, 128 P2 elements to P = 4; best of 5, in-process) against the probe's own
  best of 3 (run as a subprocess; bound 0.25x). The probe lies outside the package: it is
  looked for beside the current folder and beside the project's root, and the row says
  "skipped" and why when it is not there or sympy (which it needs) is not installed;
* ``startup`` -- ``fem-torus --help``, ``fem-torus scenes`` and ``fem-torus scenes --keys``,
  each a subprocess, against ``python -c "import numpy"``: the absolute bound is 0.25 s (on an
  idle machine), the ratio is shown beside it;
* ``compare`` -- ``fem-torus compare paper-compliant-k20-C0.3`` against ``fem-torus solve`` of
  the same scene, subprocesses writing into a temporary folder (bound 2x);
* ``sweep`` -- a sweep of 200 points (``rim.k`` x ``material.C2``, paths to P = 1) on 2 local
  workers: the overhead wall / (sum of the points' times / workers) - 1 (bound 30%; the
  points' times are measured in the workers, :func:`fem_torus.sweep.timed_point`).

``--quick`` takes fewer repeats and smaller sweeps; ``--only NAME[,NAME]`` runs some of the
checks. Times are best-of-repeats of ``time.perf_counter``; the load average before and
after is printed under the table, since two cores shared with other work make every absolute
time (and the ratios of concurrent work) depend on that work.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["CHECKS", "Check", "main", "format_table", "find_probe", "parse_only", "run_checks"]

#: the checks, in the order of the table
CHECKS = ("k-sweep", "probe", "startup", "compare", "sweep", "estimate", "modes")

MAIN_SCENE = "paper-compliant-k20-C0.3"
#: (the mesh fixed: the rows time one discretisation, not fe.accuracy's choice of it)
K_SWEEP_OVERRIDES = ("fe.elements=128", "path.P_max=4", "output.at_P=[1, 2, 4]")
K_VALUES = (1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8)
K_VALUES_QUICK = (1e2, 1e4, 1e6, 1e8)
K_REFERENCE = 20.0
#: the FE path the probe's docstring names
PROBE_SCENE = "paper-free-C0.3"
PROBE_OVERRIDES = ("fe.elements=128", "fe.order=2", "path.P_max=4", "output.at_P=[1, 2, 3, 4]")
PROBE_RELATIVE = Path("..") / "shared" / "bench" / "probe_time.py"
STARTUP_COMMANDS = (("--help",), ("scenes",), ("scenes", "--keys"))
SWEEP_GRID = ("rim.k=" + ",".join(f"{10 ** (2 + 4 * i / 19):.4g}" for i in range(20)),
              "material.C2=0.1:0.5:10")
SWEEP_GRID_QUICK = ("rim.k=" + ",".join(f"{10 ** (2 + 4 * i / 7):.4g}" for i in range(8)),
                    "material.C2=0.1:0.5:5")
SWEEP_OVERRIDES = ("fe.elements=128", "path.P_max=1", "output.at_P=[1]")
SWEEP_WORKERS = 2

BOUNDS = {"k-sweep": 3.0, "probe": 0.25, "startup": 0.25, "compare": 2.0, "sweep": 0.30,
          "estimate": 0.30, "modes": 1.0}
#: the modes of one state: n = 0..3, both families, 6 each (P2 x 128, the state at P = 2)
MODES_OVERRIDES = ("fe.elements=128", "path.P_max=2", "output.at_P=[2]")
MODES_SCENES = ("paper-free-C0.3", "paper-compliant-k20-C0.3", "paper-rigid-C0.3")
#: the error estimate's cost: the main scene on a fixed mesh, with and without it
ESTIMATE_OVERRIDES = ("fe.elements=128",)


@dataclass(frozen=True)
class Check:
    """One row of the table.

    Attributes
    ----------
    name : str
        The check (one of :data:`CHECKS`).
    item : str
        What was measured.
    detail : str
        The times behind the ratio, in words.
    ratio : float or None
        The ratio shown (None: none).
    value : float or None
        What the bound applies to: the ratio, a time in seconds (``unit`` "s") or a fraction
        (``unit`` "%"); None for a row without a bound.
    bound : float or None
    unit : str
        "x", "s" or "%".
    skipped : str
        Why the row was not measured ("" when it was).
    """

    name: str
    item: str
    detail: str = ""
    ratio: float | None = None
    value: float | None = None
    bound: float | None = None
    unit: str = "x"
    skipped: str = ""

    @property
    def result(self) -> str:
        """``pass``, ``FAIL``, ``skipped`` or ``-`` (no bound)."""
        if self.skipped:
            return "skipped"
        if self.bound is None or self.value is None:
            return "-"
        return "pass" if math.isfinite(self.value) and self.value <= self.bound else "FAIL"

    def bound_text(self) -> str:
        if self.bound is None:
            return ""
        if self.unit == "%":
            return f"<= {self.bound:.0%}"
        if self.unit == "s":
            return f"<= {self.bound:g} s idle"
        return f"<= {self.bound:g}x"

    def ratio_text(self) -> str:
        if self.skipped:
            return ""
        if self.unit == "%" and self.value is not None:
            return f"{self.value:.1%}"
        return "" if self.ratio is None else f"{self.ratio:.2f}x"


def format_table(checks: list[Check]) -> str:
    """The table of ``checks`` (a header, a rule, a row each; a skipped row says why)."""
    head = ("check", "item", "measured", "ratio", "bound", "result")
    rows = []
    for c in checks:
        detail = f"skipped: {c.skipped}" if c.skipped else c.detail
        rows.append((c.name, c.item, detail, c.ratio_text(), c.bound_text(), c.result))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    right = {3}

    def line(cells):
        return "  ".join(cell.rjust(w) if i in right else cell.ljust(w)
                         for i, (cell, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    out = [line(head), "  ".join("-" * w for w in widths)]
    out += [line(r) for r in rows]
    return "\n".join(out)


def parse_only(text: str | None) -> tuple[str, ...]:
    """The checks ``--only`` names, in the table's order (all for None).

    Raises
    ------
    InputError
        For an empty list or an unknown name (one line naming ``--only`` and the names).
    """
    from .errors import InputError

    if text is None:
        return CHECKS
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise InputError(f"--only: give one or more of {', '.join(CHECKS)} (got {text!r})")
    unknown = [n for n in names if n not in CHECKS]
    if unknown:
        raise InputError(f"--only: unknown check {unknown[0]!r} (allowed: {', '.join(CHECKS)})")
    return tuple(c for c in CHECKS if c in names)


def project_root() -> Path:
    """The folder holding the ``fem_torus`` package (the project's root in a checkout)."""
    return Path(__file__).resolve().parent.parent


def find_probe(cwd: Path | None = None, root: Path | None = None) -> Path | None:
    """``../shared/bench/probe_time.py`` beside the current folder or the project's root."""
    for base in (Path.cwd() if cwd is None else Path(cwd), project_root() if root is None else Path(root)):
        candidate = base / PROBE_RELATIVE
        if candidate.is_file():
            return candidate.resolve()
    return None


def _fem_torus() -> list[str]:
    """The command that runs ``fem-torus``: the installed script beside this Python, else
    ``python -m fem_torus.cli``."""
    script = Path(sys.executable).parent / "fem-torus"
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    found = shutil.which("fem-torus")
    return [found] if found else [sys.executable, "-m", "fem_torus.cli"]


def _time_command(argv: list[str], cwd: Path | None = None, timeout: float = 1800) -> float:
    """Wall seconds of one subprocess run; RuntimeError naming its last stderr line when it
    fails."""
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or [""])[-1]
        raise RuntimeError(f"{' '.join(Path(a).name if i == 0 else a for i, a in enumerate(argv))} "
                           f"exited with status {proc.returncode}: {last}")
    return wall


def _trace_time(scene) -> tuple[float, object]:
    """Wall seconds and result of one in-process FE path (one BLAS thread, as the CLI)."""
    from .app import get_solver

    solver = get_solver("fe")
    t0 = time.perf_counter()
    result = solver.trace_path(scene)
    return time.perf_counter() - t0, result


# --------------------------------------------------------------------------------------------
# the checks
# --------------------------------------------------------------------------------------------

Tick = Callable[[str], None]


def _sci(k: float) -> str:
    return f"1e{round(math.log10(k))}" if k > 0 and math.log10(k).is_integer() else f"{k:g}"


def check_k_sweep(quick: bool, tick: Tick) -> list[Check]:
    """The FE path at each k against k = 20 (in-process, interleaved, best of the repeats)."""
    from .scene import load_scene

    ks = K_VALUES_QUICK if quick else K_VALUES
    repeats = 1 if quick else 3
    scenes = {k: load_scene(MAIN_SCENE, [*K_SWEEP_OVERRIDES, f"rim.k={k!r}"])
              for k in (K_REFERENCE, *ks)}
    _trace_time(scenes[K_REFERENCE])  # imports and first-call costs out of the timings
    best = {k: math.inf for k in scenes}
    results = {}
    for _ in range(repeats):
        for k in (K_REFERENCE, *ks, K_REFERENCE):  # the reference at both ends of each round
            wall, result = _trace_time(scenes[k])
            best[k] = min(best[k], wall)
            results[k] = result
            tick(f"k-sweep k={_sci(k)}")
    ref = best[K_REFERENCE]
    n_ref = results[K_REFERENCE].stats.get("elements", "?")
    rows = []
    for k in ks:
        res = results[k]
        elements = res.stats.get("elements", "?")
        ratio = best[k] / ref
        done = "" if res.completed else f"; stopped: {res.reason}"
        rows.append(Check("k-sweep", f"k = {_sci(k)} / k = 20",
                          f"{best[k]:.3f} s / {ref:.3f} s; {elements} elements (k = 20: {n_ref}){done}",
                          ratio, ratio if res.completed else math.inf, BOUNDS["k-sweep"]))
    return rows


def check_probe(quick: bool, tick: Tick, probe: Path | None = None) -> list[Check]:
    """The FE path the probe describes (best of 5, in-process) against the probe's best of 3."""
    item = "FE path / probe (P2 x 128, free, P = 1 -> 4)"
    probe = find_probe() if probe is None else probe
    if probe is None or not Path(probe).is_file():
        where = f"{PROBE_RELATIVE} is not beside the current folder nor the project's root"
        return [Check("probe", item, skipped=where, bound=BOUNDS["probe"])]
    if importlib.util.find_spec("sympy") is None:
        return [Check("probe", item, skipped="sympy is not installed (the probe needs it)",
                      bound=BOUNDS["probe"])]
    from .scene import load_scene

    scene = load_scene(PROBE_SCENE, list(PROBE_OVERRIDES))
    _trace_time(scene)  # first-call costs out of the timings
    fe = []

    def fe_runs(n):
        for _ in range(n):
            fe.append(_trace_time(scene)[0])
            tick("probe: FE path")

    fe_runs(3)
    try:
        proc = subprocess.run([sys.executable, str(probe)], capture_output=True, text=True,
                              timeout=1800, cwd=Path(probe).parent, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return [Check("probe", item, skipped=f"the probe did not run ({exc})", bound=BOUNDS["probe"])]
    tick("probe: probe_time.py")
    fe_runs(2)
    last = (proc.stdout.strip().splitlines() or [""])[-1]
    try:
        probe_s = float(last)
    except ValueError:
        probe_s = math.nan
    if proc.returncode != 0 or not math.isfinite(probe_s) or probe_s <= 0:
        why = (proc.stderr.strip().splitlines() or [last or "no output"])[-1]
        return [Check("probe", item, skipped=f"the probe failed (status {proc.returncode}: {why})",
                      bound=BOUNDS["probe"])]
    ratio = min(fe) / probe_s
    return [Check("probe", item, f"{min(fe):.3f} s (best of 5) / {probe_s:.3f} s (probe's best of 3)",
                  ratio, ratio, BOUNDS["probe"])]


def check_startup(quick: bool, tick: Tick) -> list[Check]:
    """Each command's best wall time against ``python -c "import numpy"`` (round-robin)."""
    repeats = 3 if quick else 7
    base = [sys.executable, "-c", "import numpy"]
    commands = [("import numpy", base)] + [
        (" ".join(("fem-torus", *c)), [*_fem_torus(), *c]) for c in STARTUP_COMMANDS]
    best = {label: math.inf for label, _ in commands}
    with tempfile.TemporaryDirectory(prefix="fem-torus-bench-") as cwd:
        for _ in range(repeats):
            for label, argv in commands:
                best[label] = min(best[label], _time_command(argv, cwd=Path(cwd)))
                tick(f"startup {label}")
    numpy_s = best["import numpy"]
    return [Check("startup", label, f"{best[label]:.3f} s (import numpy {numpy_s:.3f} s)",
                  best[label] / numpy_s, best[label], BOUNDS["startup"], unit="s")
            for label, _ in commands[1:]]


def check_compare(quick: bool, tick: Tick) -> list[Check]:
    """``compare`` against ``solve`` of the main scene, subprocesses, interleaved."""
    repeats = 1 if quick else 3
    cli = [*_fem_torus(), "-q"]
    best = {"solve": math.inf, "compare": math.inf}
    with tempfile.TemporaryDirectory(prefix="fem-torus-bench-") as tmp:
        tmp = Path(tmp)
        # the shooting reference's compiled integrator loaded (or compiled) once, untimed
        _time_command([*cli, "shoot", MAIN_SCENE, "--set", "path.P_max=0.2", "--set",
                       "output.at_P=[]", "--out", str(tmp / "warm")], cwd=tmp)
        tick("compare: warm-up")
        for i in range(repeats):
            for command in ("solve", "compare"):
                out = tmp / f"{command}{i}"
                best[command] = min(best[command],
                                    _time_command([*cli, command, MAIN_SCENE, "--out", str(out)], cwd=tmp))
                shutil.rmtree(out, ignore_errors=True)
                tick(f"compare: {command}")
    ratio = best["compare"] / best["solve"]
    return [Check("compare", f"compare / solve ({MAIN_SCENE})",
                  f"{best['compare']:.2f} s / {best['solve']:.2f} s", ratio, ratio, BOUNDS["compare"])]


def check_sweep(quick: bool, tick: Tick) -> list[Check]:
    """A sweep on :data:`SWEEP_WORKERS` local workers: wall against the points' own times."""
    from .scene import load_scene
    from .sweep import _worker_count, parse_grid, run_sweep

    grids = [parse_grid(g) for g in (SWEEP_GRID_QUICK if quick else SWEEP_GRID)]
    scene = load_scene(MAIN_SCENE, list(SWEEP_OVERRIDES))
    n_points = math.prod(len(v) for _, v in grids)
    workers = _worker_count(SWEEP_WORKERS, n_points)
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="fem-torus-bench-") as tmp:
        t0 = time.perf_counter()
        rows = run_sweep(scene, grids, Path(tmp) / "sweep", workers=workers, timings=timings,
                         progress=lambda row: tick("sweep point"))
        wall = time.perf_counter() - t0
    solves = sum(timings.values())
    failed = sum(r.get("status") == "failed" for r in rows)
    overhead = wall / (solves / workers) - 1 if solves > 0 else math.inf
    note = f"; {failed} points failed" if failed else ""
    return [Check("sweep", f"overhead: {len(rows)} points on {workers} workers",
                  f"wall {wall:.1f} s, points {solves:.1f} s / {workers}{note}", None, overhead,
                  BOUNDS["sweep"], unit="%")]


def check_estimate(quick: bool, tick: Tick) -> list[Check]:
    """The error estimate's share of the path: the main scene on 128 P2 elements without an
    estimate, with one at its requested states (what ``fe.accuracy`` asks for) and at every
    state (``fe.error_estimate = true``); in-process, interleaved, best of the repeats."""
    from .scene import load_scene

    base = load_scene(MAIN_SCENE, list(ESTIMATE_OVERRIDES))
    kinds = {"none": base, "requested": base.replace(**{"fe.accuracy": 1.0e-2}),
             "every": base.replace(**{"fe.error_estimate": True})}
    # (fe.accuracy = 1e-2 is met on the first mesh: the run is the path with the requested
    # states' estimates)
    _trace_time(base)
    best = {k: math.inf for k in kinds}
    # (five rounds: with the best of three, one run timed the path without an estimate at
    # 0.47 s, where it takes 0.32 s, and showed the every-state estimate at 29 % of it)
    for _ in range(1 if quick else 5):
        for k, scene in kinds.items():
            best[k] = min(best[k], _trace_time(scene)[0])
            tick(f"estimate: {k}")
    rows = []
    for k, what in (("requested", "requested states (fe.accuracy)"),
                    ("every", "every state (fe.error_estimate)")):
        share = best[k] / best["none"] - 1.0
        rows.append(Check("estimate", f"estimate at {what}",
                          f"{best[k]:.3f} s / {best['none']:.3f} s without", best[k] / best["none"],
                          share, BOUNDS["estimate"], unit="%"))
    return rows


def check_modes(quick: bool, tick: Tick) -> list[Check]:
    """The FE modes of one state (n = 0..3, both families, the lowest 6 each; P2 x 128, the
    state at P = 2) on each paper rim, in-process, best of the repeats, against 1 s."""
    from .fe.vibration import modes
    from .scene import load_scene

    rows = []
    for name in MODES_SCENES:
        scene = load_scene(name, list(MODES_OVERRIDES))
        state = next(s for s in _trace_time(scene)[1].states if s.requested and s.P == 2.0)
        modes(state.solution, control=scene)  # first-call costs out of the timing
        best = math.inf
        for _ in range(2 if quick else 5):
            t0 = time.perf_counter()
            modes(state.solution, n=(0, 1, 2, 3), count=6, control=scene)
            best = min(best, time.perf_counter() - t0)
            tick(f"modes {name}")
        rows.append(Check("modes", f"FE modes of one state, n = 0..3 ({name})",
                          f"{best:.3f} s (P2 x 128, P = 2, 6 per n and family)", None, best,
                          BOUNDS["modes"], unit="s"))
    return rows


_RUNS = {"k-sweep": check_k_sweep, "probe": check_probe, "startup": check_startup,
         "compare": check_compare, "sweep": check_sweep, "estimate": check_estimate,
         "modes": check_modes}


def _count(name: str, quick: bool) -> int:
    """How many progress ticks a check makes (for the bar's total)."""
    if name == "k-sweep":
        ks = len(K_VALUES_QUICK if quick else K_VALUES)
        return (1 if quick else 3) * (ks + 2)
    if name == "probe":
        return 6
    if name == "estimate":
        return 3 * (1 if quick else 3)
    if name == "modes":
        return len(MODES_SCENES) * (2 if quick else 5)
    if name == "startup":
        return (3 if quick else 7) * (len(STARTUP_COMMANDS) + 1)
    if name == "compare":
        return 1 + 2 * (1 if quick else 3)
    return _grid_size(SWEEP_GRID_QUICK if quick else SWEEP_GRID)


def _grid_size(grid) -> int:
    from .sweep import parse_grid

    return math.prod(len(parse_grid(g)[1]) for g in grid)


def run_checks(names, quick: bool = False, progress=None, runs=None) -> list[Check]:
    """Run the named checks in the table's order; their rows.

    ``progress(label, total)`` is called after each timed unit; ``runs`` maps a check's name
    to its function (the defaults: :data:`_RUNS`). A check that raises gives a FAIL row
    saying what went wrong; the others still run.
    """
    runs = {**_RUNS, **(runs or {})}
    total = sum(_count(n, quick) for n in names)

    def tick(label):
        if progress is not None:
            progress(label, total)

    checks: list[Check] = []
    for name in names:
        try:
            checks += runs[name](quick, tick)
        except Exception as exc:  # noqa: BLE001 - one check does not end the table
            log.debug("bench check %s failed", name, exc_info=True)
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            checks.append(Check(name, "(could not be measured)", f"{type(exc).__name__}: {text}",
                                None, math.inf, BOUNDS[name]))
    return checks


def _load() -> str:
    try:
        one, five, _ = os.getloadavg()
    except OSError:  # pragma: no cover - no load average
        return "unknown"
    return f"{one:.2f} (1 min), {five:.2f} (5 min)"


def main(argv=None, progress=None, prog="fem-torus bench") -> int:
    """Print the speed table; the exit status (0 once the table is printed).

    Raises
    ------
    InputError
        For a bad option (one line naming it; ``fem-torus`` exits with status 2).
    """
    from .cli import OptionParser

    parser = OptionParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="fewer repeats, a smaller k sweep and a 40-point sweep")
    parser.add_argument("--only", default=None, metavar="NAME[,NAME]",
                        help=f"only these checks: {', '.join(CHECKS)}")
    args = parser.parse_args(argv)
    names = parse_only(args.only)
    before = _load()
    t0 = time.perf_counter()
    checks = run_checks(names, quick=args.quick, progress=progress)
    wall = time.perf_counter() - t0
    print(format_table(checks))
    measured = [c for c in checks if c.result in ("pass", "FAIL")]
    passed = sum(c.result == "pass" for c in measured)
    print(f"\n{passed} of {len(measured)} within their bounds "
          f"({len(checks) - len(measured)} skipped or without a bound); {wall:.0f} s; "
          f"{os.cpu_count() or 1} cores, load average {before} before, {_load()} after")
    return 0
