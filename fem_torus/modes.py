"""Small vibrations about the requested states: ``fem-torus modes`` and ``compare --modes``.

Each solver computes the modes of its own states (:func:`fem_torus.fe.modes`, the FE's
generalized eigenproblem of the second variation; :func:`shooting_ref.modes`, the
linearised meridian ODEs as a two-point eigenvalue problem); this module runs them at the
requested states of a traced path and writes what they found:

* ``modes.csv`` -- one row per state, wavenumber, family and mode: :data:`MODES_COLUMNS`
  (``omega`` empty where omega^2 < 0: the state is unstable in that mode);
* ``modes_SSSSS.npz`` -- the mode shapes of the state of step ``SSSSS``: ``theta`` and, per
  wavenumber n and family f, ``n<n>_<f>_omega2`` (count) and ``n<n>_<f>_shapes`` (count, 3,
  len(theta)), the components u_r, u_phi, u_z along the upper meridian (largest |u| = 1);
* with ``vtk``, ``vtk/modes_SSSSS.vtu`` -- the revolved deformed torus of the state with each
  mode as a point vector field ``mode_n<n>_<f>_<j>`` (3-D displacement), for ParaView's Warp By
  Vector (animate its scale factor to see the vibration);
* ``modes_compare.csv`` (``compare --modes``) -- :data:`COMPARE_COLUMNS`, the FE's and the
  shooting reference's omega^2 side by side.

The displacement about the axisymmetric state is u = u_r cos(n phi) e_r + u_phi sin(n phi) e_phi
+ u_z cos(n phi) e_z (for n = 0 the torsion u_phi e_phi, constant in phi like u_r and u_z: it
decouples from them); the ``symmetric`` family has u_r, u_phi even and u_z odd about the plane
eta = 0, the ``antisymmetric`` one the opposite. omega^2 is in units of C1 / (rho_m R^2),
rho_m the membrane's density (undeformed areal mass rho_m h).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
from pathlib import Path

import numpy as np

from .output import atomic_write
from .results import MODE_FAMILIES, ModeSet, elastic_omega2, rigid_flags, rigid_motions

log = logging.getLogger(__name__)

__all__ = ["MODES_COLUMNS", "COMPARE_COLUMNS", "state_modes", "modes_of_result", "mode_rows",
           "write_modes_csv", "write_mode_shapes", "read_mode_shapes", "mode_field",
           "write_modes_vtk", "compare_modes", "write_modes_compare_csv", "ModeRow", "run_modes",
           "compare_modes_folder", "write_modes_folder", "remove_modes", "rigid_motions",
           "elastic_omega2", "rigid_flags", "largest_elastic_difference",
           "relative_difference", "fe_mode_estimates"]

#: ``modes.csv`` columns
MODES_COLUMNS = ["state", "P", "rho0", "n", "family", "j", "omega2", "omega", "err_est"]
#: ``modes_compare.csv`` columns
COMPARE_COLUMNS = ["state", "n", "family", "j", "fe", "shooting", "abs_diff", "rel_diff",
                   "rigid_body", "fe_err_est"]
#: an omega^2 is compared relative to max(|shooting|, this part of the largest |omega^2| of its
#: set): a rigid-body zero (|omega^2| ~ 1e-10 in either solver) has no relative error of its own
ZERO_FLOOR = 1e-6


def state_modes(solution, solver: str, n=(0, 1, 2, 3), count: int = 6, scene=None) -> list[ModeSet]:
    """The modes of one solver state (a :class:`~fem_torus.results.PathState`'s ``solution``).

    Parameters
    ----------
    solution : object
        The solver's own converged state (the FE :class:`fem_torus.fe.State`, the shooting
        :class:`shooting_ref.ShootingState`).
    solver : str
        "fe" or "shooting".
    n : sequence of int
        Circumferential wavenumbers.
    count : int
        Lowest omega^2 per wavenumber and family.
    scene : Scene, optional
        The path's scene: its ``load.control`` (and ambient pressure) enter the n = 0 modes
        (the states do not record it); None is pressure control.
    """
    ns, count = tuple(int(k) for k in n), int(count)
    if solver in ("fe", "solve"):
        from .fe.vibration import modes

        return list(modes(solution, n=ns, count=count, control=scene))
    if solver in ("shooting", "shoot"):
        from shooting_ref.vibration import modes

        return list(modes(solution, n=ns, count=count, scene=scene))
    raise ValueError(f"unknown solver {solver!r} (allowed: fe, shooting)")


def relative_difference(a, b) -> np.ndarray:
    """|a - b| / max(|b|, :data:`ZERO_FLOOR` x max |b|) of two solvers' or two meshes' omega^2
    of one set (``b`` the reference): a rigid-body zero is measured against its set."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    floor = max(ZERO_FLOOR * float(np.max(np.abs(b))), 1e-300)
    return np.abs(a - b) / np.maximum(np.abs(b), floor)


def fe_mode_estimates(solution, sets: list[ModeSet], scene) -> dict:
    r"""The FE's error estimate of each omega^2: the same modes of the state solved again on
    its mesh with every element split (:meth:`fem_torus.fe.estimate.ErrorEstimator.refined`,
    the state's own ``err_est``), and, at the order 2p of the eigenvalues of P_p elements,

    .. math::

        \eta_j = \frac{|\omega^2_{j,h} - \omega^2_{j,h/2}|}{(1 - 2^{-2p})
                  \max(|\omega^2_{j,h/2}|, 10^{-6} \max_k |\omega^2_{k,h/2}|)}

    (the floor of ``modes_compare.csv``), NaN for a rigid-body mode (a zero: no error of its
    own). Returns ``{(n, family): ndarray}``; empty when the refined state cannot be solved
    or its modes fail (the column is then empty).
    """
    from .fe.estimate import ErrorEstimator, richardson_factor
    from .fe.vibration import modes

    order = int(solution.problem.space.order)
    try:
        fine = ErrorEstimator(order, tol=scene.fe.tol).refined(solution)
        if fine is None:
            return {}
        count = max(len(s.omega2) for s in sets)
        finer = {(f.n, f.family): np.asarray(f.omega2, dtype=float)
                 for f in modes(fine, n=tuple(sorted({s.n for s in sets})), count=count,
                                control=scene)}
    except MODE_FAILURES as exc:
        log.warning("the error estimate of the modes at P = %.6g failed: %s", solution.P, exc)
        return {}
    factor = richardson_factor(2.0 * order)
    out = {}
    for s in sets:
        e = factor * relative_difference(s.omega2, finer[(s.n, s.family)][: len(s.omega2)])
        e[rigid_flags(s, solution.fields(), float(solution.problem.r))] = math.nan
        out[(s.n, s.family)] = e
    return out


#: what a solver's modes raise when they cannot be computed at a state
MODE_FAILURES = (ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError)


def modes_of_result(result, scene, solver: str, *, on_state=None, failures=None) -> dict:
    """The modes of every requested state of ``result`` (traced in this process: its states
    carry their solver states), keyed by the state's label (``"P=1"``, as in compare.csv).

    Returns ``{label: (PathState, [ModeSet, ...], estimates)}`` in the order of the scene's
    targets; ``estimates`` is :func:`fe_mode_estimates`'s (empty for the shooting reference).
    ``on_state(label, state)`` is called before each state's modes are computed. A state
    whose modes fail is left out with a warning, and ``failures`` (a list) gets one line per
    such state saying where and why; without the list the failure is raised.
    """
    from .compare import requested_states

    spec = scene.modes_spec
    out = {}
    for label, state in requested_states(result, scene).items():
        if state.solution is None:
            raise ValueError(f"state {label} has no solver state (read from a folder): trace "
                             "the path in this process to compute its modes")
        if on_state is not None:
            on_state(label, state)
        try:
            sets = state_modes(state.solution, solver, spec.n, spec.count, scene)
            est = (fe_mode_estimates(state.solution, sets, scene) if solver in ("fe", "solve")
                   else {})
        except MODE_FAILURES as exc:
            if failures is None:
                raise
            line = (f"{solver} modes of state {label} (P = {state.P:.6g}) failed: "
                    f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            log.warning("%s", line)
            failures.append(line)
            continue
        out[label] = (state, sets, est)
    return out


def _omega(omega2: float) -> float | None:
    return math.sqrt(omega2) if omega2 >= 0.0 else None


def _estimate_of(est, j: int) -> float | None:
    """The FE's estimate of mode ``j`` of one set (:func:`fe_mode_estimates`), None where it has
    none (no estimates, a rigid-body mode)."""
    return None if est is None or math.isnan(est[j]) else float(est[j])


def mode_rows(table: dict) -> list[dict]:
    """The ``modes.csv`` rows of :func:`modes_of_result`'s table."""
    rows = []
    for label, (state, sets, est) in table.items():
        row = state.row()
        for s in sets:
            e = est.get((s.n, s.family))
            for j, w2 in enumerate(np.asarray(s.omega2, dtype=float), start=1):
                rows.append({"state": label, "P": float(row["P"]), "rho0": float(row["rho0"]),
                             "n": int(s.n), "family": s.family, "j": j, "omega2": float(w2),
                             "omega": _omega(float(w2)),
                             "err_est": _estimate_of(e, j - 1)})
    return rows


def _csv_text(columns, rows) -> str:
    fh = io.StringIO(newline="")
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow(["" if r[c] is None else (repr(r[c]) if isinstance(r[c], float) else r[c])
                    for c in columns])
    return fh.getvalue()


def write_modes_csv(rows: list[dict], path: str | Path) -> None:
    """Write ``modes.csv`` (:data:`MODES_COLUMNS`), replaced whole (a temporary file and a
    rename: a reader never sees a part of it)."""
    atomic_write(Path(path), _csv_text(MODES_COLUMNS, rows))


def _key(s: ModeSet) -> str:
    return f"n{int(s.n)}_{s.family}"


def write_mode_shapes(out_dir: str | Path, step: int, sets: list[ModeSet]) -> Path:
    """``modes_SSSSS.npz``: the mode shapes of the state of step ``step`` (module notes)."""
    arrays: dict[str, np.ndarray] = {}
    for s in sets:
        arrays.setdefault("theta", np.asarray(s.theta, dtype=float))
        theta = np.asarray(s.theta, dtype=float)
        shapes = np.asarray(s.shapes, dtype=float)
        if not np.array_equal(theta, arrays["theta"]):
            shapes = np.stack([[np.interp(arrays["theta"], theta, c) for c in m] for m in shapes])
        arrays[f"{_key(s)}_omega2"] = np.asarray(s.omega2, dtype=float)
        arrays[f"{_key(s)}_shapes"] = shapes
    fh = io.BytesIO()
    np.savez_compressed(fh, **arrays)
    path = Path(out_dir) / f"modes_{int(step):05d}.npz"
    atomic_write(path, fh.getvalue())
    return path


def read_mode_shapes(path: str | Path) -> list[ModeSet]:
    """The mode sets of a ``modes_SSSSS.npz`` file (:func:`write_mode_shapes`)."""
    with np.load(path) as data:
        theta = np.asarray(data["theta"])
        out = []
        for name in data.files:
            if not name.endswith("_omega2"):
                continue
            key = name[: -len("_omega2")]
            n_text, family = key.split("_", 1)
            out.append(ModeSet(int(n_text[1:]), family, np.asarray(data[name]), theta,
                               np.asarray(data[f"{key}_shapes"])))
    return sorted(out, key=lambda s: (s.n, MODE_FAMILIES.index(s.family)))


def mode_field(s: ModeSet, j: int, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Mode ``j`` (0-based) of ``s`` as a 3-D displacement on the closed, revolved section.

    ``theta`` runs around the whole section (upper half in [0, pi], lower half 2 pi - theta,
    as :func:`fem_torus.export.revolved_mesh` orders its points); the lower half takes the
    family's parity (symmetric: u_r, u_phi even and u_z odd; antisymmetric: the opposite).
    Returns ``(len(phi) * len(theta), 3)``: rings of constant phi, as the revolved mesh.
    """
    theta = np.asarray(theta, dtype=float)
    lower = theta > math.pi
    t_up = np.where(lower, 2 * math.pi - theta, theta)
    ur, uphi, uz = (np.interp(t_up, s.theta, c) for c in np.asarray(s.shapes)[j])
    odd = -1.0 if s.family == "symmetric" else 1.0  # the sign of u_z's mirror image
    even = 1.0 if s.family == "symmetric" else -1.0  # and of u_r's, u_phi's
    ur, uphi = np.where(lower, even * ur, ur), np.where(lower, even * uphi, uphi)
    uz = np.where(lower, odd * uz, uz)
    c = np.cos(s.n * phi)[:, None]
    # (n = 0: the torsional u_phi is constant in phi, as u_r and u_z are)
    sn = np.sin(s.n * phi)[:, None] if s.n else np.ones_like(c)
    cp, sp = np.cos(phi)[:, None], np.sin(phi)[:, None]
    a_r, a_phi, a_z = ur[None, :] * c, uphi[None, :] * sn, uz[None, :] * c
    return np.stack([a_r * cp - a_phi * sp, a_r * sp + a_phi * cp, a_z], axis=-1).reshape(-1, 3)


def write_modes_vtk(out_dir: str | Path, state, sets: list[ModeSet], n_phi: int = 64,
                    r: float | None = None) -> Path:
    """``vtk/modes_SSSSS.vtu``: the state's revolved torus with each mode as a point vector
    field ``mode_n<n>_<family>_<j>`` (j from 1), for Warp By Vector in ParaView."""
    import meshio

    from .export import _azimuths, revolved_mesh

    fields = state.fields()
    mesh = revolved_mesh(fields, n_phi=n_phi, r=r)
    phi, _ = _azimuths(n_phi, 2 * math.pi)
    theta = np.asarray(mesh.point_data["theta"]).reshape(len(phi), -1)[0]
    for s in sets:
        for j in range(len(s.omega2)):
            mesh.point_data[f"mode_{_key(s)}_{j + 1}"] = mode_field(s, j, theta, phi)
    folder = Path(out_dir) / "vtk"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"modes_{int(state.step):05d}.vtu"
    part = folder / f".{path.name}.{os.getpid()}.part"
    try:
        meshio.write(part, mesh, file_format="vtu")
        os.replace(part, path)  # (a reader never sees a part of the file)
    finally:
        part.unlink(missing_ok=True)
    return path


class ModeRow:
    """One ``modes_compare.csv`` row: one omega^2 of both solvers."""

    __slots__ = ("state", "n", "family", "j", "fe", "shooting", "floor", "rigid_body",
                 "fe_err_est")

    def __init__(self, state, n, family, j, fe, shooting, floor, rigid_body=False,
                 fe_err_est=None):
        self.state, self.n, self.family, self.j = state, int(n), family, int(j)
        self.fe, self.shooting, self.floor = float(fe), float(shooting), float(floor)
        self.rigid_body = int(bool(rigid_body))
        self.fe_err_est = None if fe_err_est is None else float(fe_err_est)

    @property
    def abs_diff(self) -> float:
        return abs(self.fe - self.shooting)

    @property
    def rel_diff(self) -> float:
        return self.abs_diff / max(abs(self.shooting), self.floor, 1e-300)

    def as_dict(self) -> dict:
        return {c: getattr(self, c) for c in COMPARE_COLUMNS}


def compare_modes(fe_table: dict, shooting_table: dict, r: float | None = None) -> list[ModeRow]:
    """The omega^2 of both solvers side by side, state by state, for every wavenumber, family
    and mode index both computed. ``rel_diff`` is relative to max(|shooting|,
    :data:`ZERO_FLOOR` x the largest |omega^2| of its set); ``rigid_body`` marks the modes
    whose FE shape is a rigid motion (:func:`rigid_flags`, with the sectional radius ``r``;
    none marked without it): zeros of both solvers, whose difference is rounding."""
    rows = []
    for label, (state, fe_sets, est) in fe_table.items():
        if label not in shooting_table:
            continue
        sh = {(s.n, s.family): s for s in shooting_table[label][1]}
        for s in fe_sets:
            other = sh.get((s.n, s.family))
            if other is None:
                continue
            a, b = np.asarray(s.omega2, dtype=float), np.asarray(other.omega2, dtype=float)
            m = min(a.size, b.size)
            floor = ZERO_FLOOR * float(np.max(np.abs(b[:m]))) if m else 0.0
            rigid = (rigid_flags(s, state.fields(), r) if r is not None and state.saved
                     else np.zeros(a.size, dtype=bool))
            e = est.get((s.n, s.family))
            rows += [ModeRow(label, s.n, s.family, j + 1, a[j], b[j], floor, rigid[j],
                             _estimate_of(e, j))
                     for j in range(m)]
    return rows


def largest_elastic_difference(a_sets: list[ModeSet], b_sets: list[ModeSet], a_fields: dict,
                               b_fields: dict, r: float) -> float:
    """The largest relative difference of two solvers' omega^2 (``b`` the reference) over the
    modes that are not rigid-body modes, relative to max(|b|, :data:`ZERO_FLOOR` x the
    largest |omega^2| of its set); ``*_fields`` are each state's meridian fields.

    Raises
    ------
    ValueError
        When the sets are not of the same wavenumbers and families, or the two solvers do not
        find the same modes rigid.
    """
    worst = 0.0
    for x, y in zip(a_sets, b_sets, strict=True):
        if (x.n, x.family) != (y.n, y.family):
            raise ValueError(f"mode sets differ: n = {x.n} {x.family} against {y.n} {y.family}")
        rigid = rigid_flags(x, a_fields, r)
        if not np.array_equal(rigid, rigid_flags(y, b_fields, r)):
            raise ValueError(f"the solvers' rigid-body modes differ for n = {x.n}, {x.family}")
        if np.any(~rigid):
            worst = max(worst, float(np.max(relative_difference(x.omega2, y.omega2)[~rigid])))
    return worst


def write_modes_compare_csv(rows: list[ModeRow], path: str | Path) -> None:
    """Write ``modes_compare.csv`` (:data:`COMPARE_COLUMNS`), replaced whole."""
    atomic_write(Path(path), _csv_text(COMPARE_COLUMNS, [r.as_dict() for r in rows]))


def _remove_stale(out_dir: Path, keep: set[str]) -> None:
    """Remove the mode files of an earlier run that this one did not write (a state it did
    not reach): the folder then holds one run's modes only."""
    for pattern in ("modes_*.npz", "vtk/modes_*.vtu"):
        for path in out_dir.glob(pattern):
            if path.name not in keep and path.is_file() and not path.is_symlink():
                path.unlink()


def remove_modes(out_dir: str | Path) -> None:
    """Remove every mode file of an earlier run from ``out_dir`` and its solver folders (a
    ``compare`` without ``--modes`` in a folder that had them: no file of the old run stays)."""
    out_dir = Path(out_dir)
    for folder in (out_dir, out_dir / "fe", out_dir / "shooting"):
        for name in ("modes.csv", "modes_compare.csv"):
            path = folder / name
            if path.is_file() and not path.is_symlink():
                path.unlink()
        if folder.is_dir():
            _remove_stale(folder, set())


def write_modes_folder(out_dir: str | Path, table: dict, *, vtk: bool = False, n_phi: int = 64,
                       r: float | None = None) -> list[dict]:
    """Write ``modes.csv``, the shape files and (``vtk``) the VTK files of ``table``
    (:func:`modes_of_result`) into ``out_dir``; returns the rows of ``modes.csv``."""
    out_dir = Path(out_dir)
    keep: set[str] = set()
    for _label, (state, sets, _est) in table.items():
        keep.add(write_mode_shapes(out_dir, state.step, sets).name)
        if vtk:
            keep.add(write_modes_vtk(out_dir, state, sets, n_phi=n_phi, r=r).name)
    _remove_stale(out_dir, keep)
    rows = mode_rows(table)
    write_modes_csv(rows, out_dir / "modes.csv")
    return rows


def run_modes(scene, out_dir: str | Path, *, solver: str = "fe", vtk: bool = False,
              on_state=None, on_note=None, on_modes=None):
    """``fem-torus modes``: trace the scene's path into ``out_dir`` (the files of ``solve``),
    then compute and write the modes of its requested states.

    Parameters
    ----------
    scene : Scene
    out_dir : path-like
    solver : str
        "fe" (the default) or "shooting".
    vtk : bool
        Also write ``vtk/modes_SSSSS.vtu`` (and the path's VTK files).
    on_state, on_note : callable, optional
        As :func:`fem_torus.app.trace_to_folder`.
    on_modes : callable, optional
        Called with ``(label, state)`` before each state's modes are computed.

    Returns
    -------
    (PathResult, dict, list of dict, list of str)
        The path, :func:`modes_of_result`'s table, the ``modes.csv`` rows and a line for
        each state whose modes failed (its rows are missing).
    """
    from .app import trace_to_folder
    from .output import FolderLock, check_folder_command, prepare_out_dir

    out_dir = prepare_out_dir(out_dir)
    check_folder_command(out_dir, "modes")
    with FolderLock(out_dir):
        remove_modes(out_dir)  # (an earlier run's: the path is traced afresh, then its modes)
    if vtk and not scene.output.vtk:
        scene = scene.replace(**{"output.vtk": True})
    result = trace_to_folder(scene, solver, out_dir, on_state=on_state, on_note=on_note)
    failures: list[str] = []
    table = modes_of_result(result, scene, solver, on_state=on_modes, failures=failures)
    with FolderLock(out_dir):
        rows = write_modes_folder(out_dir, table, vtk=vtk, n_phi=scene.output.vtk_n_phi,
                                  r=scene.torus.r)
    return result, table, rows, failures


def compare_modes_folder(scene, out_dir: str | Path, fe_result, shooting_result):
    """``compare --modes``: both solvers' modes at the requested states, each written into its
    folder (``fe/``, ``shooting/``), and ``modes_compare.csv`` in ``out_dir``. Returns the
    rows of ``modes_compare.csv`` and a line per state whose modes failed in a solver."""
    out_dir = Path(out_dir)
    tables = {}
    failures: list[str] = []
    for solver, result in (("fe", fe_result), ("shooting", shooting_result)):
        tables[solver] = modes_of_result(result, scene, solver, failures=failures)
        write_modes_folder(out_dir / solver, tables[solver])
    rows = compare_modes(tables["fe"], tables["shooting"], scene.torus.r)
    write_modes_compare_csv(rows, out_dir / "modes_compare.csv")
    return rows, failures
