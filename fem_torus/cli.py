"""The ``fem-torus`` command line: parse, call the Python API, write files, print a summary.

Exit status: 0 done; 2 bad input (one line on stderr, no traceback); 3 the path stopped early
(every converged state is in ``path.csv`` and ``events.csv`` says where and why), or a run of a
study or sweep did not finish; 130 interrupted. What each command writes: ``docs/outputs.md``.

Long work reports its progress on stderr (:mod:`fem_torus.progress`): a bar on a terminal, a
line every few seconds in a pipe or log; ``-q`` silences it with the warnings.

One handler maps what can go wrong outside the program's control to these codes with one line:
while a path runs, any failure of the solver or of the disk (a numerical breakdown, a full
disk, no memory) ends the path with a ``stopped`` event (when the disk still takes it) and
exit 3, every converged state kept; before or after, an ``OSError`` or ``MemoryError`` is
exit 2. ``-vv`` logs the traceback of such a failure.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import sys
import textwrap
import time
from pathlib import Path

# a command imports what it uses when it runs (start-up, and a Ctrl-C during it, stay cheap)
from .errors import InputError
from .progress import BarAwareStream, Progress, StderrHandler, path_fraction
from .progress import log as progress_log

log = logging.getLogger("fem_torus")

EXIT_OK, EXIT_INPUT, EXIT_STOPPED = 0, 2, 3

OUTPUTS_DOC = "docs/outputs.md"
EXIT_CODES = ("exit status: 0 done; 2 bad input (one line on stderr, no traceback); 3 the path "
              "stopped early (converged states kept; events.csv says where and why), or a run of "
              "a study or sweep did not finish; 130 interrupted.")


def _epilog(files: str = "") -> str:
    lines = [f"writes: {files}" if files else "", EXIT_CODES,
             f"Every file and column, with meanings and units: {OUTPUTS_DOC} (in the repository)."]
    return "\n".join(textwrap.fill(line, width=79) for line in lines if line)


class OptionParser(argparse.ArgumentParser):
    """argparse with exit status 2 and a one-line message on bad options (no usage lines).

    ``error`` raises :class:`~fem_torus.errors.InputError`, which :func:`main` prints as one
    line; the benchmarks (``fem-torus bench fe|shooting``) parse their options with it too.
    """

    def error(self, message):  # noqa: D401 - argparse API
        raise InputError(message)


def finite_float_type(low: float | None = None, strict: bool = False, name: str = "finite_float"):
    """An argparse ``type=`` for a float option: a finite number (NaN and inf refused), with
    ``low`` given also > ``low`` (``strict``) or >= ``low``; the message names the bound."""
    bound = "" if low is None else f" {'>' if strict else '>='} {low:g}"

    def convert(text: str) -> float:
        try:
            value = float(text)
        except (TypeError, ValueError):
            value = None
        if value is None or not math.isfinite(value) or (
                low is not None and (value <= low if strict else value < low)):
            raise argparse.ArgumentTypeError(f"must be a finite number{bound} (got {text!r})")
        return value

    convert.__name__ = name
    return convert


#: argparse types of float options: any finite number, one > 0, one >= 0 (NaN and inf refused)
finite_float = finite_float_type()
positive_float = finite_float_type(0.0, strict=True, name="positive_float")
nonnegative_float = finite_float_type(0.0, name="nonnegative_float")


def positive_int(text: str) -> int:
    """An argparse ``type=``: an integer >= 1."""
    try:
        value = int(text)
    except (TypeError, ValueError):
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1 (got {text!r})")
    return value


def _add_scene_args(p: argparse.ArgumentParser, out: str | None = None) -> None:
    p.add_argument("scene", help="a scene .toml file or the name of a bundled scene")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
        help="override one scene key (repeatable), e.g. --set rim.k=2500",
    )
    if out is not None:
        p.add_argument("--out", type=Path, default=None, help=f"output folder (default: {out})")


_PATH_FILES = ("path.csv, events.csv, states.npz, scene.toml, checkpoint.npz in --out "
               "(and vtk/ with --vtk)")


def _sub(sub, name: str, helptext: str, files: str = "", description: str = ""):
    return sub.add_parser(name, help=helptext, description=description or helptext,
                          epilog=_epilog(files), formatter_class=argparse.RawDescriptionHelpFormatter)


_GLOBAL_OPTION = re.compile(r"^(-v+|-q|--verbose|--quiet)$")


def _global_options_first(argv: list[str]) -> list[str]:
    """``-v`` / ``-vv`` / ``-q`` (and the long forms) wherever they stand, moved before the
    command, so that ``fem-torus solve SCENE -q`` means ``fem-torus -q solve SCENE``.

    Tokens after ``--`` stay where they are. No option's value can be one of these words, so
    an option left without its value (``--set -q``) is refused by the parser as before.
    """
    cut = argv.index("--") if "--" in argv else len(argv)
    head, tail = argv[:cut], argv[cut:]
    return ([a for a in head if _GLOBAL_OPTION.match(a)]
            + [a for a in head if not _GLOBAL_OPTION.match(a)] + tail)


def _command_of(argv: list[str]) -> str:
    """The command an argument list names (its first word that is not an option), or ""."""
    return next((a for a in argv if not a.startswith("-")), "")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser.

    ``command`` (the command about to run, "" for none) limits the work: the other commands
    get their name and help only, so that ``fem-torus --help`` and ``fem-torus scenes`` import
    nothing they do not show. None builds every command whole.
    """

    def whole(name: str) -> bool:
        return command is None or command == name

    parser = OptionParser(prog="fem-torus", description="Finite inflation of a Mooney-Rivlin torus on a "
                          "rim: FE solver, shooting reference, comparisons and studies.", epilog=_epilog(),
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v: info, -vv: debug with tracebacks)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="errors only: no progress, no warnings or notes")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OptionParser)

    p = _sub(sub, "scenes", "list the bundled scenes")
    p.add_argument("--keys", action="store_true", help="list every scene key and its default")
    p.set_defaults(func=cmd_scenes)

    for name, helptext in (("solve", "trace the FE inflation path"),
                           ("shoot", "trace the shooting-reference path")):
        p = _sub(sub, name, helptext, _PATH_FILES)
        if not whole(name):
            continue
        _add_scene_args(p, out="./<scene name>")
        p.add_argument("--vtk", action="store_true", help="also write VTK files (output.vtk)")
        p.add_argument("--resume", action="store_true",
                       help="continue a stopped or killed path in --out from its last state")
        p.set_defaults(func=cmd_path, solver=name)

    for name, helptext, files, description, add_args in _COMMANDS:
        p = _sub(sub, name, helptext, files, description)
        if whole(name):
            add_args(p)
    return parser


def _add_compare_args(p) -> None:
    _add_scene_args(p, out="./<scene name>")
    p.add_argument("--resume", action="store_true",
                   help="continue a stopped or killed comparison in --out (each solver's folder)")
    p.add_argument("--modes", action="store_true",
                   help="also compute both solvers' modes at the requested states and compare "
                        "them (modes_compare.csv; each solver's modes.csv in fe/, shooting/)")
    p.set_defaults(func=cmd_compare)


def _add_modes_args(p) -> None:
    _add_scene_args(p, out="./<scene name>")
    p.add_argument("--vtk", action="store_true",
                   help="also write each mode as a vector field on the revolved torus")
    p.add_argument("--solver", choices=("fe", "shooting"), default="fe",
                   help="whose states and modes (default: fe)")
    p.set_defaults(func=cmd_modes)


def _add_study_args(p) -> None:
    from .studies import stability

    studies = p.add_subparsers(dest="study", required=True, parser_class=OptionParser)
    q = _sub(studies, "error-vs-time", "work-precision diagram: error against run time",
             "error_vs_time.csv, error_vs_time.png in --out")
    _add_scene_args(q, out="./<scene name>-error-vs-time")
    q.add_argument("--full", action="store_true",
                   help="the published ladder: meshes up to 1024 elements and nelder-mead too (minutes)")
    q.add_argument("--orders", help="FE element orders (comma list; default 1,2)")
    q.add_argument("--elements", help="FE mesh sizes (comma list; default 8,...,256, --full to 1024)")
    q.add_argument("--rtols", help="shooting integrator tolerances (comma list of finite numbers > 0; "
                   "default 1e-6,1e-8,1e-10,1e-12)")
    q.add_argument("--methods", help="shooting searches (default newton; --full newton,nelder-mead)")
    q.add_argument("--repeats", type=positive_int, default=3, help="timing repeats (best kept; >= 1)")
    q.set_defaults(func=cmd_error_vs_time)
    q = _sub(studies, "stability", "hard scenes with both solvers: one table",
             "stability.csv in --out")
    q.add_argument("--cases", default=None,
                   help="comma list of case names (default: all: "
                   f"{', '.join(c.name for c in stability.CASES)})")
    q.add_argument("--limit", type=positive_float, default=900.0,
                   help="wall-clock limit per run [s] (default 900: a k = 1e8 rim takes minutes in shooting)")
    q.add_argument("--out", type=Path, default=Path("stability"),
                   help="output folder (default: ./stability)")
    q.set_defaults(func=cmd_stability)


def _add_sweep_args(p) -> None:
    from .app import SOLVERS

    _add_scene_args(p, out="./<scene name>-sweep")
    p.add_argument("--grid", action="append", default=[], metavar="TABLE.KEY=VALUES",
                   help="v1,v2,... or start:stop:count (repeatable; the product is swept)")
    p.add_argument("--solver", default="fe", choices=tuple(SOLVERS), help="fe (default) or shooting")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (tcp://...); default: local processes")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: cores)")
    p.set_defaults(func=cmd_sweep)


#: what ``fem-torus bench`` runs besides a solver's benchmark: the speed table (fem_torus.bench)
#: and its sweep row alone
_BENCH_TABLES = ("all", "sweep")


def _add_bench_args(p) -> None:
    from .app import SOLVERS

    names = ",".join((*SOLVERS, *_BENCH_TABLES))
    p.add_argument("solver", nargs="?", default="all", metavar=f"{{{names}}}",
                   help="a solver's benchmark table (fe, shooting); all (the default): the speed "
                   "table, every ratio side by side; sweep: its sweep-overhead row alone")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options passed to the benchmark")
    table = p.add_argument_group("options of the speed table (before or after all / sweep)")
    table.add_argument("--quick", action="store_true", help="fewer repeats, smaller sweeps")
    table.add_argument("--only", default=None, metavar="NAME[,NAME]",
                       help="only these checks: k-sweep, probe, startup, compare, sweep, estimate, modes")
    p.set_defaults(func=cmd_bench)


def _add_render_args(p) -> None:
    from .render import FIELDS

    p.add_argument("dir", type=Path, help="an output folder of solve / shoot (of a compare folder: its fe/)")
    p.add_argument("--field", default="T1", metavar="FIELD",
                   help=f"field to colour by (default T1): {', '.join(FIELDS)}")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--state", type=int, default=None, metavar="N", help="the saved step N")
    which.add_argument("--P", type=nonnegative_float, default=None,
                       help="the saved state nearest this P (a finite number >= 0)")
    p.add_argument("--out", type=Path, default=None,
                   help="PNG file (default: DIR/render_<field>_<step, 5 digits>.png)")
    p.add_argument("--full", action="store_true", help="the closed torus, no cut-away")
    p.set_defaults(func=cmd_render)


def _add_plot_args(p) -> None:
    from .plots import FORMATS

    p.add_argument("dir", type=Path, help="an output folder of solve / shoot / compare")
    p.add_argument("--format", dest="fmt", default="png", choices=FORMATS,
                   help="png (300 dpi, default), pdf or svg (vector)")
    p.add_argument("--out", type=Path, default=None, help="folder for the figures (default: DIR)")
    p.set_defaults(func=cmd_plot)


#: the commands after solve and shoot: name, help, files written, description, their arguments
_COMMANDS = (
    ("compare", "FE and shooting on the same scene, side by side",
     "fe/ and shooting/ (each as solve / shoot writes it) and compare.csv in --out", "",
     _add_compare_args),
    ("modes", "small vibrations about the requested states: the lowest omega^2 of each "
     "wavenumber n and family ([modes] n, count)",
     "the files of solve, modes.csv and modes_SSSSS.npz (mode shapes) in --out; "
     "vtk/modes_SSSSS.vtu with --vtk", "", _add_modes_args),
    ("study", "studies over many runs", "", "", _add_study_args),
    ("sweep", "run a parameter grid of scenes in parallel",
     "sweep.csv and sweep_map.png (with matplotlib) in --out", "", _add_sweep_args),
    ("bench", "print the speed table, or a benchmark table of one solver",
     "nothing (a table on stdout)",
     "print the speed table (`fem-torus bench`, or `bench all`: every speed ratio measured "
     "side by side, with its bound; `bench sweep`: the sweep-overhead row) or a benchmark "
     "table of one solver; `fem-torus bench NAME --help` lists its own options", _add_bench_args),
    ("render", "PNG of a saved state in 3-D, coloured by a field (pyvista)", "one PNG (300 dpi)",
     "", _add_render_args),
    ("plot", "the paper's figures (Figs. 2-4, 6-8) from an output folder",
     "fig2_pressure_stretch, fig3_meridian, fig4_stretch_domain, fig6_cross_sections, "
     "fig7_contact_length, fig8_contact_stress (.png, .pdf or .svg; Figs. 7-8 with a rim) "
     "in --out", "", _add_plot_args),
)


def cmd_scenes(args) -> int:
    from .scene import bundled_scenes, describe_keys

    if args.keys:
        rows = describe_keys()
        width = max(len(r[0]) for r in rows)
        dwidth = max(len(r[1]) for r in rows)
        for key, default, doc in rows:
            print(f"{key:<{width}}  {default:<{dwidth}}  {doc}")
        return EXIT_OK
    scenes = bundled_scenes()
    width = max(len(n) for n in scenes)
    for name, doc in scenes.items():
        print(f"{name:<{width}}  {doc}")
    return EXIT_OK


def _load(args):
    from .scene import load_scene

    scene = load_scene(args.scene, args.overrides)
    if getattr(args, "vtk", False) and not scene.output.vtk:
        scene = scene.replace(**{"output.vtk": True})
    return scene


class _StartNotes(logging.Handler):
    """Shows what the shooting reference reports before its first state (the start's homotopy,
    the integrator's compilation: the ``shooting_ref.progress`` logger) on the progress line."""

    def __init__(self, owner):
        super().__init__(logging.INFO)
        self.owner, self.pid = owner, os.getpid()

    def emit(self, record) -> None:
        current = self.owner.current
        if current is None or os.getpid() != self.pid:  # (a forked worker has its own line)
            return
        current[1].update(0, start=record.getMessage())


class _PathProgress:
    """The progress of one or more paths traced one after the other (``compare``: FE, then shooting)."""

    def __init__(self, scene):
        self.scene = scene
        self.current: tuple[str, Progress] | None = None
        self.t0 = time.perf_counter()  # a path's time runs from the end of the one before
        self._notes = _StartNotes(self)

    def __call__(self, solver: str, state) -> None:
        if self.current is None or self.current[0] != solver:
            from .app import get_solver

            self.close()
            label = f"{get_solver(solver).command} {self.scene.name}"
            self.current = (solver, Progress(label, fraction=path_fraction(self.scene), t0=self.t0))
        if state.P > 0.0:
            self.current[1].values.pop("start", None)  # the start is done
        self.current[1].state(state)

    def close(self, note: str = "") -> None:
        if self.current is not None:
            self.current[1].close(note)
            self.current = None
            self.t0 = time.perf_counter()

    def __enter__(self):
        notes = logging.getLogger("shooting_ref.progress")
        notes.setLevel(logging.INFO)
        notes.propagate = False  # (on the progress line, not as log lines)
        notes.addHandler(self._notes)
        return self

    def __exit__(self, exc_type, *exc):
        logging.getLogger("shooting_ref.progress").removeHandler(self._notes)
        if self.current is not None:
            self.current[1].__exit__(exc_type, *exc)
            self.current = None
        return False


def _note(text: str) -> None:
    if not progress_log.isEnabledFor(logging.WARNING):
        return  # -q
    print(f"fem-torus: {text}", file=sys.stderr)


def trace(scene, solver: str, out_dir: Path, progress: bool = True, resume: bool = False):
    """:func:`fem_torus.app.trace_to_folder` with the CLI's progress and notes on stderr."""
    from .app import trace_to_folder

    with _PathProgress(scene) as show:
        on_state = (lambda state: show(solver, state)) if progress else None
        return trace_to_folder(scene, solver, out_dir, resume=resume, on_state=on_state, on_note=_note)


def cmd_path(args) -> int:
    scene = _load(args)
    out = args.out or Path(scene.name)
    result = trace(scene, args.solver, out, resume=args.resume)
    n = len(result.states)
    last = result.states[-1] if n else None
    where = f"; last P = {last.P:.6g}" if last is not None else ""
    first = result.states[0].step if n else None
    new = f" (steps {first}-{last.step} new)" if args.resume and n and first else ""
    if args.resume and not n and result.completed:
        print(f"{scene.name}: the checkpoint is the end of the path; nothing to add -> {out}/")
    else:
        print(f"{scene.name}: {n} states{new}{where} -> {out}/")
    if not result.completed:
        print(f"stopped: {result.reason}", file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK


def cmd_compare(args) -> int:
    from .compare import run_compare, worst_by_state
    from .output import FolderLock, check_folder_command, prepare_out_dir

    scene = _load(args)
    out = args.out or Path(scene.name)
    if args.modes and args.resume:
        raise InputError("--modes: a comparison of modes traces both paths afresh (the states "
                         "of a resumed path are on disk only); drop --resume or --modes")
    with FolderLock(prepare_out_dir(out)), _PathProgress(scene) as progress:
        check_folder_command(out, "compare")
        from .modes import compare_modes_folder, remove_modes

        # an earlier compare --modes: its modes are not this run's (and its fe/ and shooting/
        # would read as a modes run's folders)
        remove_modes(out)
        # (the modes need each solver's own states: both run in this process)
        rows, fe_result, sh_result = run_compare(scene, out, resume=args.resume,
                                                 progress=progress, on_note=_note,
                                                 concurrent=False if args.modes else None)
        mode_failures: list[str] = []
        if args.modes:
            mode_rows, mode_failures = compare_modes_folder(scene, out, fe_result, sh_result)
    worst = worst_by_state(rows)
    print(f"{scene.name}: FE {len(fe_result.states)} states, shooting "
          f"{len(sh_result.states)} states -> {out}/compare.csv")
    print(f"{'state':<12} {'largest rel. diff':>18}  in")
    for state, r in worst.items():
        print(f"{state:<12} {r.rel_diff:>18.3e}  {r.quantity} (fe {r.fe:.10g}, "
              f"shooting {r.shooting:.10g})")
    for state, note in {r.state: r.note for r in rows if r.note}.items():
        print(f"{state:<12} {'-':>18}  {note}")
    if args.modes:
        rigid = sum(r.rigid_body for r in mode_rows)
        print(f"modes: {len(mode_rows)} omega^2 compared ({rigid} rigid-body zeros) -> "
              f"{out}/modes_compare.csv")
        # (rigid-body zeros of both solvers left out: their difference is rounding)
        for state, r in worst_by_state(mode_rows, use=lambda r: not r.rigid_body).items():
            print(f"{state:<12} {r.rel_diff:>18.3e}  omega^2 n = {r.n} {r.family} j = {r.j} "
                  f"(fe {r.fe:.10g}, shooting {r.shooting:.10g})")
    for line in mode_failures:
        print(line, file=sys.stderr)
    stopped = [name for name, res in (("FE", fe_result), ("shooting", sh_result))
               if not res.completed]
    for name, res in (("FE", fe_result), ("shooting", sh_result)):
        if not res.completed:
            print(f"{name} path stopped: {res.reason}", file=sys.stderr)
    return EXIT_STOPPED if stopped or mode_failures else EXIT_OK


def _print_modes(table: dict) -> None:
    """The lowest omega^2 of each state, wavenumber and family (a few per line)."""
    import numpy as np

    for label, (_state, sets, est) in table.items():
        print(f"{label}:")
        for s in sets:
            values = " ".join(f"{w:.6g}" for w in s.omega2)
            e = est.get((s.n, s.family))
            e = None if e is None else np.asarray(e)[~np.isnan(e)]  # (rigid-body modes: NaN)
            worst = "" if e is None or not e.size else f"  (err_est <= {float(e.max()):.1e})"
            print(f"  n = {s.n:<2d} {s.family:<13} omega^2: {values}{worst}")


def cmd_modes(args) -> int:
    from .modes import run_modes

    scene = _load(args)
    out = args.out or Path(scene.name)
    with _PathProgress(scene) as show:
        result, table, rows, failed = run_modes(
            scene, out, solver=args.solver, vtk=args.vtk,
            on_state=lambda state: show(args.solver, state), on_note=_note)
    n = sum(len(s.omega2) for _st, sets, _est in table.values() for s in sets)
    print(f"{scene.name}: modes of {len(table)} states ({n} eigenvalues) -> {out}/modes.csv")
    _print_modes(table)
    for line in failed:
        print(line, file=sys.stderr)
    if not result.completed:
        print(f"stopped: {result.reason}", file=sys.stderr)
    return EXIT_STOPPED if failed or not result.completed else EXIT_OK


def _csv_list(text: str, conv, option: str) -> list:
    try:
        items = [conv(x.strip()) for x in text.split(",") if x.strip()]
    except argparse.ArgumentTypeError as exc:  # an item of a ``type=`` function's kind
        raise InputError(f"{option}: every value {exc}") from None
    except ValueError:
        raise InputError(f"{option}: expected a comma-separated list (got {text!r})") from None
    if not items:
        raise InputError(f"{option}: the list is empty")
    return items


def cmd_error_vs_time(args) -> int:
    from .app import SOLVERS
    from .output import prepare_out_dir
    from .studies import error_vs_time as study_mod

    scene = _load(args)
    ladder = study_mod.ladder_options(args.full, args)  # the options as given, else the ladder's
    orders = _csv_list(ladder["orders"], int, "--orders")
    bad = [o for o in orders if o not in (1, 2, 3)]
    if bad:
        raise InputError(f"--orders: allowed 1, 2, 3 (got {bad[0]})")
    elements = _csv_list(ladder["elements"], int, "--elements")
    if min(elements) < 2:
        raise InputError("--elements: every mesh needs >= 2 elements")
    rtols = _csv_list(ladder["rtols"], positive_float, "--rtols")
    methods = _csv_list(ladder["methods"], str, "--methods")
    allowed = SOLVERS["shooting"].methods
    bad = [m for m in methods if m not in allowed]
    if bad:
        raise InputError(f"--methods: allowed {', '.join(allowed)} (got {bad[0]!r})")
    out = args.out or Path(f"{scene.name}-error-vs-time")
    prepare_out_dir(out)
    total = len(orders) * len(elements) + len(methods) * len(rtols)
    with Progress(f"study error-vs-time {scene.name}", total=total, unit="runs") as bar:

        def progress(run):
            bar.update(run=f"{run.solver} {run.variant} {run.resolution:g}",
                       error=float(run.error))

        result = study_mod.error_vs_time(scene, orders, elements, rtols, methods,
                                         repeats=args.repeats, progress=progress)
    study_mod.write_csv(result, out / "error_vs_time.csv")
    study_mod.plot(result, out / "error_vs_time.png")
    print(study_mod.format_table(result))
    for variant, p in study_mod.observed_orders(result).items():
        print(f"observed order FE {variant}: {p:.2f}")
    print(f"-> {out}/error_vs_time.csv, {out}/error_vs_time.png")
    return EXIT_STOPPED if result.incomplete else EXIT_OK


def cmd_sweep(args) -> int:
    from .sweep import grid_points, parse_grid, run_sweep

    scene = _load(args)
    if not args.grid:
        raise InputError("--grid: give at least one, e.g. --grid rim.k=20,100,1000")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers: must be >= 1")
    grids = [parse_grid(g) for g in args.grid]
    points = grid_points(scene, grids)  # every point valid before a folder is made
    out = args.out or Path(f"{scene.name}-sweep")
    with Progress(f"sweep {scene.name}", total=len(points), unit="points") as bar:

        def progress(row):
            bar.update(last=row["id"], status=row.get("status", ""))

        rows = run_sweep(scene, grids, out, solver=args.solver, scheduler=args.scheduler,
                         workers=args.workers, progress=progress)
    failed = [r for r in rows if r["converged"] != "1"]
    print(f"{scene.name}: {len(rows)} scenes, {len(rows) - len(failed)} converged "
          f"-> {out}/sweep.csv")
    for r in failed:
        print(f"  {'failed' if r.get('status') == 'failed' else 'not converged'}: {r['id']}: "
              f"{r['reason']}")
    return EXIT_STOPPED if failed else EXIT_OK


def cmd_stability(args) -> int:
    from .app import SOLVERS
    from .output import check_folder_command, prepare_out_dir
    from .studies import stability

    cases = stability.CASES
    if args.cases:
        names = {c.name: c for c in cases}
        wanted = _csv_list(args.cases, str, "--cases")
        unknown = [w for w in wanted if w not in names]
        if unknown:
            raise InputError(f"--cases: unknown case {unknown[0]!r} (allowed: {', '.join(names)})")
        cases = [names[w] for w in wanted]
    out = prepare_out_dir(args.out)
    check_folder_command(out, "study stability")
    header = (f"{'case':<14}{'solver':<10}{'ok':>3}{'steps':>7}{'newton':>8}{'cuts':>6}"
              f"{'max lam1':>10}{'FE-shoot':>11}{'wall s':>9}  reason")
    print(header)

    def progress(r):
        def num(v, fmt):
            return format(v, fmt) if isinstance(v, int | float) and v == v else "-"

        print(f"{r['case']:<14}{r['solver']:<10}{r['converged']:>3}{r['steps']:>7}"
              f"{num(r['newton_iters'], 'd'):>8}{num(r['step_cuts'], 'd'):>6}"
              f"{num(r['max_lam1'], '.3f'):>10}{num(r['fe_shooting_diff'], '.2e'):>11}"
              f"{r['wall_s']:>9.2f}  {r['reason']}", flush=True)

    done: list[dict] = []
    table = out / "stability.csv"
    try:
        with Progress("study stability", total=len(cases) * len(SOLVERS), unit="runs") as bar:

            def starting(case, solver):  # the status line names the run going on
                bar.update(0, running=f"{case} {solver}")

            def show(r):
                bar.update(last=f"{r['case']} {r['solver']}", status=r.get("status", ""))
                progress(r)
                done.append(r)
                if len(done) % len(SOLVERS) == 0:  # a case is finished: its rows are kept
                    stability.write_csv(done, table)
                    bar.values.pop("running", None)

            rows = stability.run_stability(cases, limit_s=args.limit, progress=show,
                                           starting=starting)
    except KeyboardInterrupt:
        finished = len(done) // len(SOLVERS)
        where = (f"the {finished} finished case{'s are' if finished != 1 else ' is'} in {table}"
                 if finished else "no case had finished: nothing was written")
        print(f"fem-torus: interrupted; {where}", file=sys.stderr)
        return 130
    stability.write_csv(rows, table)
    print(f"-> {out}/stability.csv")
    bad = [r for r in rows if r.get("status") != "ok"]
    for r in bad:
        print(f"fem-torus: stability case {r['case']} ({r['solver']}): {r.get('status')}: "
              f"{r['reason']}", file=sys.stderr)
    if bad:
        errors = sum(r.get("status") == "error" for r in bad)
        print(f"fem-torus: {len(bad)} of {len(rows)} runs did not finish ({errors} failed to run)",
              file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK


def cmd_bench(args) -> int:
    from .app import SOLVERS

    if args.solver not in SOLVERS and args.solver not in _BENCH_TABLES:
        raise InputError(f"argument solver: invalid choice: {args.solver!r} (choose from "
                         f"{', '.join(map(repr, SOLVERS))}) or a speed table: "
                         f"{', '.join(map(repr, _BENCH_TABLES))}")
    bar = None
    t0 = time.perf_counter()

    def progress(label, total):  # the benchmark says how many runs it has with the first
        nonlocal bar
        if bar is None:
            bar = Progress(f"bench {args.solver}", total=total, unit="runs", t0=t0)
        bar.update(last=label)

    own = [*(["--quick"] if args.quick else []), *(["--only", args.only] if args.only is not None else [])]
    if own and args.solver not in _BENCH_TABLES:
        raise InputError(f"{own[0]}: an option of the speed table (fem-torus bench [all] {own[0]} ...); "
                         f"the {args.solver} benchmark's options follow its name: "
                         f"fem-torus bench {args.solver} --help")
    try:
        if args.solver in _BENCH_TABLES:
            from .bench import main as table

            rest = [*own, *args.rest]
            if args.solver == "sweep":
                if args.only is not None or "--only" in rest:
                    raise InputError("--only: bench sweep is the sweep row alone (fem-torus bench "
                                     "--only sweep,...: several checks)")
                rest = ["--only", "sweep", *rest]
            return table(rest, progress=progress, prog=f"fem-torus bench {args.solver}") or EXIT_OK
        from .app import get_solver

        return get_solver(args.solver).run_bench(args.rest, progress=progress) or EXIT_OK
    finally:
        if bar is not None:
            bar.close()


def cmd_render(args) -> int:
    from .render import render_folder

    out = render_folder(args.dir, args.field, step=args.state, P=args.P, out=args.out,
                        cutaway=not args.full)
    print(f"-> {out}")
    return EXIT_OK


def cmd_plot(args) -> int:
    from .plots import plot_folder

    for path in plot_folder(args.dir, args.out, args.fmt):
        print(path)
    return EXIT_OK


_PROGRESS_HANDLER = StderrHandler()
_PROGRESS_HANDLER.setFormatter(logging.Formatter("%(message)s"))


def _progress_output(quiet: bool) -> None:
    """Progress lines on stderr (their own handler, plain text), or none with ``-q``."""
    progress_log.propagate = False
    if _PROGRESS_HANDLER not in progress_log.handlers:
        progress_log.addHandler(_PROGRESS_HANDLER)
    progress_log.setLevel(logging.ERROR if quiet else logging.INFO)
    try:  # stdout on the bar's terminal: a printed line first erases the bar
        if sys.stdout.isatty() and sys.stderr.isatty() and not isinstance(sys.stdout, BarAwareStream):
            sys.stdout = BarAwareStream(sys.stdout)
    except (AttributeError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the command line (``argv`` without the program name); the exit status."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # also while the command's modules load
        print("fem-torus: interrupted; converged states are in the output folder", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    argv = _global_options_first(sys.argv[1:] if argv is None else list(argv))
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except InputError as exc:
        print(f"fem-torus: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    level = logging.ERROR if args.quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[
        min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s",
                        handlers=[StderrHandler()])
    _progress_output(quiet=args.quiet)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"fem-torus: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except (OSError, MemoryError) as exc:
        from .app import describe_failure

        log.debug("failed", exc_info=True)
        print(f"fem-torus: error: {describe_failure(exc)}", file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
