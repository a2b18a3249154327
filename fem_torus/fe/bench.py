"""Benchmark of the FE path: wall time, steps, Newton iterations, assembly share, error.

``fem-torus bench fe`` (or ``python -m fem_torus.fe.bench``) prints one row per run:
the bundled free scene to P = 4 and to rho(0) = 4 on several meshes and orders, and the
contact scenes on the default mesh. Wall time is the best of ``--repeat`` runs. The error
column is the largest difference of the nodal rho over all requested states against a
reference FE run of the same scene with P3 elements on a 4x finer mesh (error ~1e-12 or below),
so that no second solver is needed.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from ..scene import load_scene
from .path import trace_path

__all__ = ["main", "run_case", "CASES"]

# (label, scene, overrides)
CASES = [
    ("free to P=4", "paper-free-C0.3", ["path.P_max=4.0", "path.rho0_max=4.0", "output.at_rho0=[]"]),
    ("free to rho0=4", "paper-free-C0.3", []),
    ("neo-Hookean", "free-neo-hookean", []),
    ("compliant k=20", "paper-compliant-k20-C0.3", []),
    ("rigid", "paper-rigid-C0.3", []),
]
MESHES = [(1, 128), (2, 32), (2, 64), (2, 128), (2, 256), (3, 32), (3, 64)]


def run_case(scene, repeat: int = 3):
    """Best-of-``repeat`` run of ``trace_path``: (result, wall seconds)."""
    best, result = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = trace_path(scene)
        dt = time.perf_counter() - t0
        if dt < best:
            best, result = dt, res
    return result, best


def _rho_error(result, reference) -> float:
    """Largest nodal rho difference over the requested states (matched in path order)."""
    a = [s for s in result.states if s.requested]
    b = [s for s in reference.states if s.requested]
    if not a or len(a) != len(b):
        return float("nan")
    err = 0.0
    for sa, sb in zip(a, b, strict=True):
        fa = sa.fields()
        ref = getattr(sb, "solution", None) or sb  # the FE state behind a reported one
        sp = ref.fe_problem.space  # the state's own mesh (a moved or refined one)
        rho_ref = sp.eval_at(ref.fe_u, fa["theta"])[0]
        err = max(err, float(np.max(np.abs(fa["rho"] - rho_ref))))
    return err


def main(argv=None, progress=None, prog="fem-torus bench fe") -> int:
    """Print the benchmark table.

    ``progress(label, total)``, when given, is called after each row (``total``: how many).

    Raises
    ------
    InputError
        For a bad option (one line naming it; ``fem-torus`` exits with status 2).
    """
    from ..cli import OptionParser, positive_int

    parser = OptionParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=positive_int, default=3,
                        help="runs per case (best time kept; >= 1)")
    parser.add_argument("--quick", action="store_true", help="only the P2-128 rows")
    args = parser.parse_args(argv)
    header = (f"{'case':16s} {'elem':>6s} {'order':>5s} {'states':>6s} {'steps':>5s} "
              f"{'newton':>6s} {'wall_s':>8s} {'assembly':>8s} {'err_rho':>9s}  done")
    print(header)
    print("-" * len(header))

    def meshes_of(label):
        return MESHES if label.startswith("free to") and not args.quick else [(2, 128)]

    total = sum(len(meshes_of(label)) for label, _, _ in CASES)
    for label, name, over in CASES:
        meshes = meshes_of(label)
        base = load_scene(name, over)
        if base.rim is not None and base.rim.kind == "rigid":  # P3 has no nodal active set
            ref_scene = base.replace(**{"fe.order": 2, "fe.elements": 1024})
        else:
            ref_scene = base.replace(**{"fe.order": 3, "fe.elements": 4 * max(n for _, n in meshes)})
        reference = trace_path(ref_scene)
        for order, n in meshes:
            scene = base.replace(**{"fe.order": order, "fe.elements": n})
            res, wall = run_case(scene, args.repeat)
            st = res.stats
            share = st["assembly_s"] / st["wall_s"] if st["wall_s"] > 0 else float("nan")
            print(f"{label:16s} {n:6d} {order:5d} {len(res.states):6d} {st['steps']:5d} "
                  f"{st['newton_iterations']:6d} {wall:8.4f} {share:8.0%} "
                  f"{_rho_error(res, reference):9.2e}  {'yes' if res.completed else 'NO'}", flush=True)
            if progress is not None:
                progress(f"{label} P{order}-{n}", total)
    return 0


if __name__ == "__main__":  # pragma: no cover
    from ..cli import main as cli_main

    raise SystemExit(cli_main(["bench", "fe", *sys.argv[1:]]))
