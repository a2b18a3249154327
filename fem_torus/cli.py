"""The ``fem-torus`` command line: parse, call the Python API, write files, print a summary.

Exit status: 0 done; 2 bad input (one line on stderr, no traceback); 3 the path stopped early
(every converged state is in ``path.csv`` and ``events.csv`` says where and why).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .errors import InputError

log = logging.getLogger("fem_torus")

EXIT_OK, EXIT_INPUT, EXIT_STOPPED = 0, 2, 3


class _Parser(argparse.ArgumentParser):
    """argparse with exit status 2 and a one-line message on bad options."""

    def error(self, message):  # noqa: D401 - argparse API
        raise InputError(message)


def _add_scene_args(p: argparse.ArgumentParser, out=True) -> None:
    p.add_argument("scene", help="a scene .toml file or the name of a bundled scene")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
        help="override one scene key (repeatable), e.g. --set rim.k=2500",
    )
    if out:
        p.add_argument("--out", type=Path, default=None,
                       help="output folder (default: a folder named after the scene)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fem-torus", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scenes", help="list the bundled scenes")
    p.add_argument("--keys", action="store_true", help="list every scene key and its default")
    p.set_defaults(func=cmd_scenes)

    for name, helptext in (("solve", "trace the FE inflation path"),
                           ("shoot", "trace the shooting-reference path")):
        p = sub.add_parser(name, help=helptext)
        _add_scene_args(p)
        p.add_argument("--vtk", action="store_true", help="also write VTK files (output.vtk)")
        p.set_defaults(func=cmd_path, solver=name)

    p = sub.add_parser("compare", help="FE and shooting on the same scene, side by side")
    _add_scene_args(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("bench", help="print a benchmark table of one solver")
    p.add_argument("solver", choices=("fe", "shooting"), help="which solver to time")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options passed to the benchmark")
    p.set_defaults(func=cmd_bench)
    return parser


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


def trace(scene, solver: str, out_dir: Path):
    """Trace one path with ``solver`` ("solve" = FE, "shoot" = shooting) and write its files."""
    from .output import PathWriter

    with PathWriter(out_dir, scene, save=scene.output.states) as writer:
        if solver == "solve":
            from .fe import trace_path
        else:
            from shooting_ref import trace_path
        result = trace_path(scene, on_state=writer.add_state, on_event=writer.add_event)
    if scene.output.vtk:
        from .export import write_path_vtk

        write_path_vtk(result, scene, out_dir)
    return result


def cmd_path(args) -> int:
    scene = _load(args)
    out = args.out or Path(scene.name)
    result = trace(scene, args.solver, out)
    n = len(result.states)
    last = result.states[-1] if n else None
    where = f"; last P = {last.P:.6g}" if last is not None else ""
    print(f"{scene.name}: {n} states{where} -> {out}/")
    if not result.completed:
        print(f"stopped: {result.reason}", file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK


def cmd_compare(args) -> int:
    from .compare import run_compare, worst_by_state

    scene = _load(args)
    out = args.out or Path(scene.name)
    rows, fe_result, sh_result = run_compare(scene, out, trace)
    worst = worst_by_state(rows)
    print(f"{scene.name}: FE {len(fe_result.states)} states, shooting "
          f"{len(sh_result.states)} states -> {out}/compare.csv")
    print(f"{'state':<12} {'largest rel. diff':>18}  in")
    for state, r in worst.items():
        print(f"{state:<12} {r.rel_diff:>18.3e}  {r.quantity} (fe {r.fe:.10g}, "
              f"shooting {r.shooting:.10g})")
    stopped = [name for name, res in (("FE", fe_result), ("shooting", sh_result))
               if not res.completed]
    for name, res in (("FE", fe_result), ("shooting", sh_result)):
        if not res.completed:
            print(f"{name} path stopped: {res.reason}", file=sys.stderr)
    return EXIT_STOPPED if stopped else EXIT_OK


def cmd_bench(args) -> int:
    if args.solver == "fe":
        from .fe.bench import main as bench_main
    else:
        from shooting_ref.bench import main as bench_main
    return bench_main(args.rest) or EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except InputError as exc:
        print(f"fem-torus: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    level = logging.ERROR if args.quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[
        min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except InputError as exc:
        print(f"fem-torus: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("fem-torus: interrupted; converged states are in the output folder", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
