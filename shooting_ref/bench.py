"""Benchmark of the shooting searches: ``python -m shooting_ref.bench``.

For each bundled paper scene it traces the whole path with ``newton`` (multiple shooting),
and a short path from ``P = 1`` to ``P = 1.1`` with ``newton`` and with ``nelder-mead``. The
paper's single-shooting search takes 1-10 s per state, so by default it runs on one scene per
rim kind (``--nm-scenes`` for more); below P ~ 0.3, where single shooting amplifies
perturbations by more than 1e5, it is not used at all, and the first state of a path is
always Newton's. The table gives states per second, Newton iterations and residual
evaluations per state. A residual evaluation is one
call of the integrator: a Newton residual or Jacobian (all segments at once), or one
single-shooting trajectory of Nelder-Mead. Both run at the scene's ``e_max``.
"""

from __future__ import annotations

import sys
import time

from fem_torus.errors import InputError
from fem_torus.scene import load_scene

from . import lanes
from .continuation import trace_path

__all__ = ["main", "run"]

SCENES = (
    "paper-free-C0.3",
    "paper-compliant-k20-C0.3",
    "paper-compliant-k20-C0.5",
    "paper-rigid-C0.3",
    "paper-rigid-C0.5",
)


def _short(scene, P_start: float, P_end: float):
    return scene.replace(
        **{
            "path.P_max": P_end,
            "path.rho0_max": 100.0,
            "output.at_P": [P for P in scene.output.at_P if P_start < P <= P_end],
            "output.at_rho0": [],
            "shooting.P_first": P_start,
        }
    )


#: scenes whose short paths are also run with Nelder-Mead by default (one per rim kind: the
#: paper's search takes 1-10 s per state, so all five would take minutes)
NM_SCENES = ("paper-free-C0.3", "paper-compliant-k20-C0.3", "paper-rigid-C0.3")


#: integrators of the multiple-shooting segments: compiled (numba) and scipy's DOP853 class
INTEGRATORS = ("compiled", "scipy")


def _trace(scene, method, integrator):
    saved = lanes.USE_KERNEL
    lanes.USE_KERNEL = integrator == "compiled"
    try:
        t0 = time.perf_counter()
        result = trace_path(scene, method=method)
        return result, time.perf_counter() - t0
    finally:
        lanes.USE_KERNEL = saved


#: pressure where the short paths start
NM_START = 1.0


def run(
    names=SCENES,
    nm_P: float = 1.1,
    methods=("newton", "nelder-mead"),
    nm_start: float = NM_START,
    nm_scenes=NM_SCENES,
    integrators=None,
    progress=None,
):
    """Trace the scenes and return one dict per (scene, method, integrator, path).

    ``progress(label, total)``, when given, is called after each traced path (``total``: how
    many there are).

    ``integrators`` defaults to both where numba is installed (the full Newton paths are
    then traced with each, side by side), else scipy's alone. Nelder-Mead runs with the
    compiled integrator where it is available (it only uses it below P ~ 0.3).
    """
    if integrators is None:
        integrators = INTEGRATORS if lanes.kernel.available() else ("scipy",)
    if "compiled" in integrators:  # load the compiled code before any timing
        _trace(_short(load_scene(names[0]), 1.0, 1.01), "newton", "compiled")
    rows = []
    total = sum(len(integrators) * ("newton" in methods)
                + len(methods) * (name in nm_scenes or "nelder-mead" not in methods) for name in names)
    for name in names:
        scene = load_scene(name)
        runs = [("newton", scene, i) for i in integrators] if "newton" in methods else []
        if name in nm_scenes or "nelder-mead" not in methods:
            runs += [(m, _short(scene, nm_start, nm_P), integrators[0]) for m in methods]
        for method, sc, integrator in runs:
            result, wall = _trace(sc, method, integrator)
            if progress is not None:
                progress(f"{name} {method} {integrator}", total)
            n = max(len(result.states) - 1, 1)  # step 0 is not solved
            stats = result.stats
            rows.append(
                {
                    "scene": name,
                    "method": method,
                    "integrator": integrator,
                    "path": "full" if sc is scene else f"P {nm_start:g}-{nm_P:g}",
                    "states": n,
                    "wall_s": wall,
                    "states_per_s": n / wall,
                    "evals_per_state": stats["residual_evaluations"] / n,
                    "newton_per_state": stats["newton_iterations"] / n,
                    "ms_per_state": 1e3 * wall / n,
                    "max_residual": max(s.solution.residual for s in result.states[1:]),
                    "completed": result.completed,
                }
            )
    return rows


def main(argv=None, progress=None, prog="python -m shooting_ref.bench") -> int:
    """Print the benchmark table; returns the exit status (``progress``: see :func:`run`).

    Raises
    ------
    InputError
        For a bad option (one line naming it; ``fem-torus`` exits with status 2): every
        scene is read before the first path is traced.
    """
    from fem_torus.cli import OptionParser, finite_float_type

    parser = OptionParser(prog=prog, description=__doc__)
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), help="bundled scene names")
    parser.add_argument(
        "--nm-P", type=finite_float_type(NM_START, strict=True), default=1.1,
        help=f"the short paths end at this pressure, > {NM_START:g} where they start (default 1.1)",
    )  # fmt: skip
    parser.add_argument(
        "--nm-scenes",
        nargs="+",
        default=None,
        help="scenes also run with Nelder-Mead, among --scenes (default: one per rim kind)",
    )
    parser.add_argument(
        "--methods", nargs="+", default=["newton", "nelder-mead"], choices=["newton", "nelder-mead"]
    )
    parser.add_argument(
        "--integrators", nargs="+", choices=list(INTEGRATORS), default=None,
        help="segment integrators of the full Newton paths (default: both where numba is installed)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.integrators and "compiled" in args.integrators and not lanes.kernel.available():
        parser.error("--integrators compiled: numba is not installed (pip install 'fem-torus[fast]')")
    for name in args.scenes:  # every scene read before the first path
        try:
            load_scene(name)
        except InputError as exc:
            raise InputError(f"--scenes: {exc}") from None
    if args.nm_scenes is None:
        args.nm_scenes = list(NM_SCENES)
    else:
        other = [n for n in args.nm_scenes if n not in args.scenes]
        if other:
            raise InputError(f"--nm-scenes: {other[0]!r} is not among --scenes "
                             f"({', '.join(args.scenes)})")
    rows = run(args.scenes, args.nm_P, args.methods, nm_scenes=args.nm_scenes, integrators=args.integrators,
               progress=progress)
    head = (
        f"{'scene':<26} {'method':<12} {'integrator':<10} {'path':<11} {'states':>6} {'wall s':>7} "
        f"{'states/s':>9} {'ms/state':>9} {'evals/state':>11} {'iters/state':>11} {'max resid':>9}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        flag = "" if r["completed"] else "  (stopped early)"
        print(
            f"{r['scene']:<26} {r['method']:<12} {r['integrator']:<10} {r['path']:<11} {r['states']:>6d} "
            f"{r['wall_s']:>7.2f} {r['states_per_s']:>9.1f} {r['ms_per_state']:>9.1f} "
            f"{r['evals_per_state']:>11.1f} {r['newton_per_state']:>11.1f} {r['max_residual']:>9.1e}{flag}"
        )
    by = {}
    for r in rows:
        if r["path"] != "full":
            by.setdefault(r["scene"], {})[r["method"]] = r["ms_per_state"]
    ratios = [v["nelder-mead"] / v["newton"] for v in by.values() if len(v) == 2]
    if ratios:
        lo, hi = min(ratios), max(ratios)
        print(f"\nNelder-Mead / Newton time per state (short paths): {lo:.1f}x to {hi:.1f}x")
    full = {}
    for r in rows:
        if r["path"] == "full":
            full.setdefault(r["scene"], {})[r["integrator"]] = r["ms_per_state"]
    speed = [v["scipy"] / v["compiled"] for v in full.values() if len(v) == 2]
    if speed:
        print(f"Newton, scipy / compiled integrator time per state (full paths): "
              f"{min(speed):.1f}x to {max(speed):.1f}x")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from fem_torus.cli import main as cli_main

    raise SystemExit(cli_main(["bench", "shooting", *sys.argv[1:]]))
