"""The application layer: the solver registry and a path traced into its output folder.

:data:`SOLVERS` names the two solvers of the same scene and what each supports; the command
line, the comparison, the sweeps and the studies pick a solver here and nowhere else::

    >>> from fem_torus.app import SOLVERS, get_solver
    >>> sorted(SOLVERS)
    ['fe', 'shooting']
    >>> get_solver("shoot").name, get_solver("shoot").method_key
    ('shooting', 'shooting.method')

:func:`trace_to_folder` is the one workflow of ``solve``, ``shoot`` and ``compare``: a path
traced with a :class:`~fem_torus.output.PathWriter` as its state and event callback, a
failure while it runs turned into a ``stopped`` event and a
:class:`~fem_torus.results.PathResult` of what had converged (``completed`` False), and a
resume checked against the folder's scene. It logs; the caller decides what to print (``on_note``).

A solver's package is imported when it is first used (:meth:`Solver.trace_path`), so a run of
one solver -- a sweep worker, say -- never loads the other.

Threads: the solvers' linear algebra is small (banded FE systems of a few hundred unknowns,
dense shooting Jacobians of a few dozen), where BLAS and OpenMP threads only cost CPU time and,
on a busy machine, wall time too. :meth:`Solver.trace_path` and :meth:`Solver.run_bench` run
inside :func:`solver_threads` (one thread per pool, by ``threadpoolctl``); parallel work --
sweeps, the stability study -- uses processes instead.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError, SceneError
from .output import PathWriter
from .results import PathResult, event_record, read_folder
from .scene import LANDINGS, key_choices, load_scene, scene_to_dict

log = logging.getLogger(__name__)

__all__ = ["Solver", "SOLVERS", "get_solver", "trace_to_folder", "trace_or_resume",
           "describe_failure", "check_resumable", "solver_threads",
           "unreached_targets", "path_end"]

#: threads per BLAS / OpenMP pool inside a solver call
SOLVER_THREADS = 1


#: (the thread pools found, the number of modules imported then): a search of the loaded
#: libraries costs about a millisecond, which a sweep of small solves pays on every point
_POOLS: list = [None, -1]


def solver_threads(limit: int | None = SOLVER_THREADS):
    """A context in which BLAS and OpenMP pools use at most ``limit`` threads (None: no limit).

    The pools are searched for once, and again after an import (a module imported since may
    have loaded a library with a pool of its own).
    """
    if limit is None:
        return contextlib.nullcontext()
    from threadpoolctl import ThreadpoolController

    if _POOLS[1] != len(sys.modules):
        _POOLS[0], _POOLS[1] = ThreadpoolController(), len(sys.modules)
    return _POOLS[0].limit(limits=limit)


@dataclass(frozen=True)
class Solver:
    """One solver of a scene and what it supports.

    Attributes
    ----------
    name : str
        ``"fe"`` or ``"shooting"``: the subfolder of a comparison, the ``solver`` column of the
        studies and the tag of the checkpoints it writes.
    command : str
        Its command (``solve``, ``shoot``).
    package : str
        The package whose ``trace_path(scene, on_state=, on_event=, resume=)`` traces a path.
    bench : str
        The module whose ``main(argv)`` prints its benchmark table.
    method_key : str
        The scene key choosing its method (the rigid rim's contact for FE, the search for
        shooting); :attr:`methods` are its allowed values.
    resume : bool
        Whether a stopped path continues from a checkpoint (``--resume``).
    """

    name: str
    command: str
    package: str
    bench: str
    method_key: str
    resume: bool = True

    @property
    def methods(self) -> tuple[str, ...]:
        """The allowed values of :attr:`method_key`."""
        return key_choices(self.method_key)

    def trace_path(self, scene, on_state=None, on_event=None, resume=None):
        """Trace the scene's path (a :class:`~fem_torus.results.PathResult` of complete states)."""
        trace = importlib.import_module(self.package).trace_path
        extra = {"resume": resume} if resume is not None else {}
        with solver_threads():
            return trace(scene, on_state=on_state, on_event=on_event, **extra)

    def run_bench(self, argv: list[str], progress=None) -> int:
        """Run the benchmark with command-line options ``argv``; its exit status.

        ``progress(label, total)``, when given, is called after each row of the table.
        """
        main = importlib.import_module(self.bench).main
        with solver_threads():
            return main(argv, progress=progress, prog=f"fem-torus bench {self.name}") or 0


SOLVERS: dict[str, Solver] = {
    "fe": Solver("fe", "solve", "fem_torus.fe", "fem_torus.fe.bench", "fe.contact"),
    "shooting": Solver("shooting", "shoot", "shooting_ref", "shooting_ref.bench", "shooting.method"),
}


def get_solver(name: str) -> Solver:
    """The solver called ``name`` (``fe``, ``shooting``) or run by the command ``name``.

    Raises
    ------
    InputError
        Naming the allowed solvers.
    """
    if isinstance(name, Solver):
        return name
    for solver in SOLVERS.values():
        if name in (solver.name, solver.command):
            return solver
    raise InputError(f"--solver: allowed {', '.join(SOLVERS)} (got {name!r})")


def _interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is a Ctrl-C in disguise (a KeyboardInterrupt in its cause or context,
    as compiled code raises it: a SystemError "returned a result with an exception set")."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def describe_failure(exc: BaseException) -> str:
    """One line for an error from outside the program's logic (disk, memory, numerics)."""
    if isinstance(exc, MemoryError):
        return "out of memory" + (f" ({exc})" if str(exc) else "")
    if isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename else ""
        return f"{where}{exc.strerror or exc}"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def check_resumable(scene, out_dir: Path) -> str:
    """A resume must continue the same problem: only the [path] table may differ.

    Returns "" when the folder can be resumed, or why it is written afresh instead (its
    ``scene.toml`` is damaged or missing beside a ``path.csv``).

    Raises
    ------
    InputError
        When there is nothing to resume or the scene differs outside ``[path]``.
    """
    out_dir = Path(out_dir)
    saved_file = out_dir / "scene.toml"
    if not saved_file.is_file():
        if (out_dir / "path.csv").is_file():
            return "scene.toml is missing: the path is traced again from its start"
        raise InputError(f"--resume: no scene.toml in {out_dir} (nothing to resume)")
    try:
        saved = scene_to_dict(load_scene(saved_file))
    except SceneError as exc:
        return f"scene.toml is damaged ({exc}): the path is traced again from its start"
    given = scene_to_dict(scene)
    for table in sorted(set(saved) | set(given)):
        if table not in ("path", "name") and saved.get(table) != given.get(table):
            raise InputError(f"--resume: [{table}] differs from {saved_file}; only [path] may change")
    changed = mesh_changed(scene, out_dir)
    if changed:
        raise InputError(f"--resume: fe.mesh: {changed}; run without --resume to trace the path "
                         "afresh on the mesh as it is now")
    return ""


def mesh_changed(scene, out_dir: Path) -> str:
    """Why the mesh file the scene names is not the one the folder's path was traced on.

    The folder's ``mesh.sha256`` holds the SHA-256 of that mesh file's bytes (the first word
    of its first line); it is compared with :func:`fem_torus.fe.mesh.mesh_digest` of the file
    now.

    Returns
    -------
    str
        "" when the digests agree or the folder has no ``mesh.sha256``; else one line saying
        what differs.

    Raises
    ------
    MeshError
        ``fe.mesh`` names a file that cannot be read now.
    """
    record = Path(out_dir) / "mesh.sha256"
    if not record.is_file():
        return ""
    try:
        words = record.read_text(encoding="ascii").split()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        return f"the digest of the folder's mesh file cannot be read ({record}: {why})"
    saved = words[0].lower() if words else ""
    now = ""
    if getattr(scene.fe, "mesh", None) is not None:
        from .fe.mesh import mesh_digest  # the FE package only for a scene with a mesh file

        now = mesh_digest(scene.fe)
    if saved == now:
        return ""
    if len(saved) != 64 or any(c not in "0123456789abcdef" for c in saved):
        return f"{record} does not hold a SHA-256 digest (got {saved[:20]!r})"
    if not now:
        return f"the folder's path was traced on a mesh file (SHA-256 {saved[:12]}...), the scene names none"
    return (f"the mesh file {scene.fe.mesh} has changed since the folder was written (SHA-256 "
            f"{saved[:12]}... then, {now[:12]}... now)")


def _log_note(text: str) -> None:
    log.warning("%s", text)


def _where(row: dict) -> str:
    return f"P = {row['P']:.6g}, rho(0) = {row['rho0']:.6g}"


def unreached_targets(result, scene) -> list[str]:
    """One line for each requested state (``output.at_P``, ``at_rho0``, ``at_V``, ``at_m``) a
    path did not reach, saying why: where the path ended and what ended it."""
    rows = result.rows()
    wanted = [(column, key, v) for _name, key, _end, column in LANDINGS
              for v in getattr(scene.output, key)]
    missing = []
    for column, key, value in wanted:
        tol = 1e-9 * abs(value)  # requested states are landed exactly: relative at any size
        if not any(r["requested"] and r.get(column) is not None and abs(r[column] - value) <= tol
                   for r in rows):
            missing.append((key, value))
    if not missing:
        return []
    why = path_end(result, scene)
    return [f"output.{key} = {value:g} is not reached: {why}" for key, value in missing]


def path_end(result, scene) -> str:
    """Where and why a path ended, in words (why a requested state beyond it is missing)."""
    last = result.states[-1].row() if result.states else None
    events = getattr(result, "events", None) or []
    kinds = [e.get("kind") for e in events]
    reason = getattr(result, "reason", "") or ""
    if last is None:
        return f"the path has no state ({reason})" if reason else "the path has no state"
    if not getattr(result, "completed", not reason):
        return f"the path stopped early at {_where(last)} ({reason})"
    if "wrinkling_onset" in kinds and scene.path.stop_at_wrinkling:
        return (f"the path stopped at the wrinkling onset at {_where(last)} "
                "(path.stop_at_wrinkling = true)")
    ends = [(key, getattr(scene.path, key), last.get(column))
            for _name, _at, key, column in LANDINGS if getattr(scene.path, key) is not None]
    ends = [(k, v, now) for k, v, now in ends if now is not None]
    hit = [f"path.{k} = {v:g}" for k, v, now in ends if abs(now - v) <= 1e-6 * max(1.0, abs(v))]
    end = hit[0] if hit else " or ".join(f"path.{k} = {v:g}" for k, v, _ in ends) or "its end"
    limit = [e for e in events if e.get("kind") == "limit_point"]
    extra = f"; P has a maximum of {limit[0]['P']:.6g} on it" if limit else ""
    return f"the path ended at {_where(last)} (its end, {end}{extra})"


def trace_to_folder(scene, solver, out_dir: Path, *, resume: bool = False, on_state=None,
                    on_note=None):
    """Trace one path with ``solver`` and write its files into ``out_dir``.

    Parameters
    ----------
    scene : Scene
    solver : Solver or str
        A :data:`SOLVERS` entry, its name or its command.
    out_dir : path-like
        The output folder (locked while the path runs).
    resume : bool
        Continue from the checkpoint in ``out_dir`` (the writer cuts the files back to it; a
        folder that cannot be resumed is written afresh, with a note saying why).
    on_state : callable, optional
        Called with each converged state after it is written (a progress line, say).
    on_note : callable, optional
        Called with each remark a user should see (why a resume starts afresh); by default
        they are logged as warnings.

    Returns
    -------
    PathResult
        The solver's result; when a failure -- the solver's or the disk's -- ended the path,
        one with the converged states, ``completed`` False and the failure as ``reason`` (a
        ``stopped`` event is then written when the disk takes it).

    Raises
    ------
    InputError
        Bad input: the solver cannot resume, the folder is another run's or another scene's.
    """
    solver = get_solver(solver)
    note = on_note or _log_note
    out_dir = Path(out_dir)
    if resume:
        if not solver.resume:
            raise InputError(f"--resume: the {solver.name} solver cannot resume a path")
        why = check_resumable(scene, out_dir)
        if why:
            note(f"--resume {out_dir}: {why}")
            resume = False
    states, events, result, broken = [], [], None, False
    writer = PathWriter(out_dir, scene, save=scene.output.states, solver=solver.name, resume=resume)
    try:
        if writer.resume_note:
            note(f"--resume {out_dir}: {writer.resume_note}")

        def state_done(state):
            writer.add_state(state)
            states.append(state)
            if on_state is not None:
                on_state(state)

        def event_done(event):
            writer.add_event(event)
            events.append(event)

        try:
            result = solver.trace_path(scene, on_state=state_done, on_event=event_done,
                                       resume=writer.resume_from)
        except (InputError, KeyboardInterrupt):
            writer.discard_pending()  # the latest state's events may not all be written
            raise
        except Exception as exc:  # noqa: BLE001 - the one handler of a running path
            writer.discard_pending()
            if _interrupted(exc):  # Ctrl-C surfacing through compiled code as another error
                raise KeyboardInterrupt from None
            log.debug("the %s path failed", solver.name, exc_info=True)
            last = writer.last_row  # the last state on disk (after a resume, maybe an old one)
            where = (f"after step {last['step']} (P = {last['P']:.6g})" if last is not None
                     else "before its first state")
            reason = f"{describe_failure(exc)} {where}"
            stop = event_record({"kind": "stopped", "P": last["P"] if last is not None else 0.0,
                                 "rho0": last["rho0"] if last is not None else 1 + scene.torus.r,
                                 "theta": None, "detail": reason})
            try:
                writer.add_event(stop)
            except OSError as err:
                log.warning("could not record the stop in events.csv: %s", describe_failure(err))
            events.append(stop)
            result, broken = PathResult(states, events, False, reason, scene), True
    finally:
        try:
            writer.close()  # states.npz from the saved records; the lock goes
        except OSError as exc:
            text = (f"{describe_failure(exc)} while finishing {out_dir} (the saved states stay "
                    "in states.part)")
            if result is not None and not broken:
                result, broken = PathResult(states, events, False, text, scene), True
            else:
                log.warning("%s", text)
    if not resume and not broken:
        for line in unreached_targets(result, scene):
            note(line)
    if scene.output.vtk and not broken:
        from .export import export_folder_vtk, write_path_vtk  # meshio, on first use

        if resume:  # the earlier states are on disk only
            export_folder_vtk(out_dir)
        else:
            write_path_vtk(result, scene, out_dir)
    return result


def trace_or_resume(scene, solver, out_dir: Path, *, resume: bool = False, on_state=None,
                    on_note=None):
    """:func:`trace_to_folder`, with a resume that returns every state of the folder.

    A folder never begun is begun (``compare --resume`` after a kill before the second
    solver started); a resumed one gives the folder read back (:func:`read_folder`: every
    state and event, the earlier ones too), with how the resumed run ended and its work.
    """
    out_dir = Path(out_dir)
    begun = (out_dir / "scene.toml").is_file() or (out_dir / "path.csv").is_file()
    if not resume or not begun:
        return trace_to_folder(scene, solver, out_dir, on_state=on_state, on_note=on_note)
    result = trace_to_folder(scene, solver, out_dir, resume=True, on_state=on_state, on_note=on_note)
    folder = read_folder(out_dir)
    folder.completed, folder.reason = result.completed, result.reason
    folder.stats, folder.notes = dict(result.stats), list(result.notes)
    return folder
