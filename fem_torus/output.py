"""Writing a path to disk as it is traced: ``path.csv``, ``events.csv``, ``states.npz``, ``scene.toml``.

The writer serialises the complete states of the result stage (:mod:`fem_torus.pipeline`):
:class:`~fem_torus.results.PathState` rows with the columns :data:`~fem_torus.results.PATH_COLUMNS`
first, their fields, the events of :data:`~fem_torus.results.EVENT_COLUMNS` and, for a state at
an accepted continuation point, its ``checkpoint.to_arrays()``. It computes nothing: every
value is written with :func:`~fem_torus.results.format_field`, so
:func:`~fem_torus.results.read_folder` gives back exactly what the solver's result holds.
Every file and column: ``docs/outputs.md``.

What a folder guarantees
------------------------
* **Nothing converged is lost.** Every row of ``path.csv`` and ``events.csv`` is appended with
  one ``write`` as soon as it is known, so a killed run leaves whole rows of every state it had
  converged. Saved states are appended, one record each, to ``states.part`` while the run goes
  (linear cost: no file is rewritten per state); when the run ends -- completed, stopped, or
  failed -- they are gathered into ``states.npz`` (written to a temporary file and renamed)
  and ``states.part`` is removed. :func:`read_states` reads either or both.
* **Checkpoints are consistent.** At every accepted continuation point the solver's restart
  data go into ``checkpoint.npz`` once the state's own events (those at its P and rho(0)) are
  written too -- when the next state comes, before any other event, or when the run ends -- after
  ``path.csv``, ``events.csv`` and ``states.part`` have been flushed to the disk (``fsync``).
  The checkpoint records the length and CRC-32 of those files at that moment and a SHA-256
  digest of itself, and is written to a temporary file and renamed, so it is either the old or
  the new one, never a mixture. A run that fails or is interrupted keeps the checkpoint before
  the state whose events it may not have written (:meth:`PathWriter.discard_pending`), so a
  resume recomputes that state and its events: an event is never cut off by a resume.
* **Resume cuts back and recomputes.** ``PathWriter(..., resume=True)`` checks the checkpoint
  and the prefixes it records, cuts ``path.csv``, ``events.csv`` and the saved states back to the
  checkpoint's step and hands the checkpoint to the solver (:attr:`PathWriter.resume_from`),
  which recomputes everything after it. A folder whose checkpoint or files do not pass the
  checks (missing, truncated, edited, NaN) is traced again from the start, with a warning that
  says what was wrong; a checkpoint of the other solver is an :class:`InputError`.
* **One writer per folder.** The writer holds an exclusive lock (``fcntl.flock`` on ``.lock``)
  while it is open; a second writer into the same folder raises :class:`FolderBusy` at once.
  The lock dies with its process, so a killed run never leaves a folder locked.
* **No stray files.** Temporary files are removed when a write fails (e.g. a full disk); the
  error is re-raised as the ``OSError`` it is.
"""

from __future__ import annotations

import csv
import errno
import hashlib
import io
import logging
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from .errors import InputError
from .results import (
    EVENT_COLUMNS,
    PATH_COLUMNS,
    STATES,
    STATES_PART,
    UNREADABLE,
    encode_record,
    encode_states_npz,
    event_record,
    format_field,
    read_records,
    read_state_records,
    read_states,
    read_table,
    record_fields,
    special_file,
)
from .scene import scene_to_toml

log = logging.getLogger(__name__)

# read_states is the results module's, named here too: the reader of the files this writes
__all__ = ["PathWriter", "FolderBusy", "FolderDamaged", "FolderLock", "prepare_out_dir",
           "folder_command", "check_folder_command",
           "read_checkpoint", "read_states", "atomic_write", "remove_stale_temporaries"]

CHECKPOINT = "checkpoint.npz"
LOCK = ".lock"
#: the files a writer replaces through a temporary (whose leftovers it may remove)
MESH_DIGEST = "mesh.sha256"
OWN_FILES = ("path.csv", "events.csv", "scene.toml", CHECKPOINT, STATES, STATES_PART, "sweep.csv",
             MESH_DIGEST)



class FolderBusy(InputError):
    """Another run is writing the output folder (exit status 2)."""


def check_own_files(folder: Path, names=None) -> None:
    """Raise InputError when one of the writer's files in ``folder`` is not a regular file."""
    for name in names or (*OWN_FILES, LOCK):
        what = special_file(folder / name)
        if what:
            raise InputError(f"--out: {folder / name} is {what}, not a file this program wrote; "
                             "remove it or choose another --out")


#: the files that mark an output folder as a command's (its own, beside the solvers' path files)
_COMMAND_FILES = (("compare", "compare.csv"), ("sweep", "sweep.csv"), ("modes", "modes.csv"),
                  ("study error-vs-time", "error_vs_time.csv"), ("study stability", "stability.csv"))
_SOLVER_COMMANDS = {"fe": "solve", "shooting": "shoot"}


def folder_command(folder: str | Path) -> tuple[str, str] | None:
    """The command whose output ``folder`` holds and the file that says so, or None (empty or
    new folder).

    ``compare``, ``sweep`` and the studies are told by their tables (``compare.csv``, or the
    ``fe/`` and ``shooting/`` path folders of a compare that has not written it yet, ...);
    ``solve`` and ``shoot`` by the solver of the checkpoint beside ``path.csv`` (``"solve or
    shoot"`` when there is none to read).
    """
    folder = Path(folder)
    for command, name in _COMMAND_FILES:
        if (folder / name).is_file():
            return command, name
    if all((folder / sub / "path.csv").is_file() for sub in ("fe", "shooting")):
        return "compare", "fe/ and shooting/"
    if (folder / "path.csv").is_file():
        solver = ""
        try:
            with np.load(folder / CHECKPOINT) as data:
                solver = str(data["_solver"]) if "_solver" in data.files else ""
        except (*UNREADABLE, TypeError):
            pass
        return _SOLVER_COMMANDS.get(solver, "solve or shoot"), "path.csv"
    return None


def check_folder_command(folder: str | Path, command: str) -> None:
    """Raise InputError when ``folder`` holds another command's output (writing there would mix
    two runs' files): one line naming the command and the file that tells it."""
    found = folder_command(folder)
    if found is None or found[0] == command or (found[0] == "solve or shoot"
                                                and command in ("solve", "shoot", "modes")):
        return
    if command == "modes" and found[0] in ("solve", "shoot"):
        return  # (its path files are a solve's or shoot's: run again, with the modes beside)
    other, name = found
    raise InputError(f"--out: {folder} holds the output of fem-torus {other} ({name}); "
                     f"fem-torus {command} would mix its files with it: choose another --out")


def prepare_out_dir(out_dir: str | Path) -> Path:
    """Create ``out_dir`` (and parents) and check that it is a writable folder, or raise InputError."""
    out = Path(out_dir)
    if out.is_symlink() and not out.exists():
        raise InputError(f"--out: {out} is a symbolic link to {os.readlink(out)}, which does not "
                         "exist; remove the link or choose another --out")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InputError(f"--out: cannot write to {out} ({exc.strerror or exc})") from None
    return out


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, data: bytes | str, *, sync: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    Readers see the old file or the new one, never a part; the temporary file is removed when
    the write fails (the ``OSError`` is re-raised).
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, data)
            if sync:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if sync:
        _fsync_dir(path.parent)


def remove_stale_temporaries(folder: Path) -> list[str]:
    """Remove the temporary files of :func:`atomic_write` that a killed run left in ``folder``.

    Call it only while holding the folder's lock (no other writer can be half-way through).
    """
    removed = []
    for tmp in Path(folder).glob(".*.tmp"):
        parts = tmp.name[1:].rsplit(".", 2)  # ".<file name>.<pid>.tmp"
        if len(parts) == 3 and parts[1].isdigit() and parts[0] in OWN_FILES:
            tmp.unlink(missing_ok=True)
            removed.append(tmp.name)
    if removed:
        log.info("%s: removed %s left by a killed run", folder, ", ".join(removed))
    return removed


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        if n <= 0:  # pragma: no cover - os.write raises instead
            raise OSError(errno.EIO, "short write")
        view = view[n:]


class FolderLock:
    """An exclusive, non-blocking lock on an output folder (``.lock``, ``fcntl.flock``).

    The lock belongs to the open file, so it is released when the process ends in any way;
    the file itself (holding the owner's pid) stays.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        import fcntl

        path = self.folder / LOCK
        check_own_files(self.folder, (LOCK,))
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise InputError(f"--out: cannot lock {self.folder} ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            owner = ""
            try:
                owner = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
            except OSError:
                pass
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                who = f" (pid {owner})" if owner.isdigit() else ""
                raise FolderBusy(f"--out: {self.folder} is being written by another run{who}; "
                                 "wait for it to finish or choose another --out") from None
            raise InputError(f"--out: cannot lock {self.folder} ({exc.strerror or exc})") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        except OSError:
            pass  # the pid is a courtesy; the lock holds without it
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the file drops the flock
            self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


# --------------------------------------------------------------------------------------------
# append-only text files with their length and CRC
# --------------------------------------------------------------------------------------------


class _AppendFile:
    """A file written by appending whole records; its length and running CRC-32 are kept."""

    def __init__(self, path: Path, keep: int = 0, crc: int = 0):
        self.path = path
        # never through a link, never blocking on a FIFO (the writer checked the folder first)
        mode = os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW | os.O_NONBLOCK
        self.fd = os.open(path, mode, 0o644)
        os.ftruncate(self.fd, keep)
        self.size, self.crc = keep, crc

    def append(self, data: bytes) -> None:
        try:
            _write_all(self.fd, data)
        except OSError:
            try:  # leave the file whole: drop the torn record
                os.ftruncate(self.fd, self.size)
            except OSError:
                pass
            raise
        self.size += len(data)
        self.crc = zlib.crc32(data, self.crc)

    def sync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def _prefix_ok(path: Path, size: int, crc: int) -> str:
    """"" when the first ``size`` bytes of ``path`` have CRC-32 ``crc``, else what is wrong."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(size)
    except FileNotFoundError:
        return f"{path.name} is missing"
    except OSError as exc:
        return f"{path.name} is unreadable ({exc.strerror or exc})"
    if len(data) < size:
        return f"{path.name} is shorter than at the checkpoint ({len(data)} of {size} bytes)"
    if zlib.crc32(data) != crc:
        return f"{path.name} was changed before the checkpoint's step"
    return ""


def _steps_crc(crc: int, step: int, P: float) -> int:
    return zlib.crc32(struct.pack("<qd", int(step), float(P)), crc)


class PathWriter:
    """Write a path's files into ``out_dir`` while the path is traced (see the module notes).

    Parameters
    ----------
    out_dir : path-like
        Output folder (created). It is locked while the writer is open.
    scene : Scene
        The resolved scene; written as ``scene.toml``.
    save : {"requested", "all"}
        Which states are saved (``states.npz``).
    solver : str
        Name of the solver, kept in the checkpoint (a resume must use the same one).
    resume : bool
        Reopen an existing folder at its checkpoint: everything after the checkpoint's step is
        cut off, and :attr:`resume_from` is the checkpoint to hand to the solver (None when
        the folder could not be resumed and is written afresh; :attr:`resume_note` says why).
    sync : bool
        ``fsync`` the files before each checkpoint (off only for throw-away folders).

    Raises
    ------
    FolderBusy
        When another writer holds the folder.
    InputError
        When the folder cannot be written, or its checkpoint is another solver's.
    """

    def __init__(self, out_dir, scene, save: str = "requested", solver: str = "",
                 resume: bool = False, sync: bool = True):
        self.out = prepare_out_dir(out_dir)
        self.save = save
        self.solver = solver
        self.sync = sync
        self.resume_from: dict | None = None
        self.resume_note = ""
        #: ``step, P, rho0`` of the last row in ``path.csv`` (None before the first)
        self.last_row: dict | None = None
        self._columns: list[str] | None = None
        self._n_saved, self._saved_crc = 0, 0
        self._pending = None  # the latest state with a checkpoint not yet written
        self._closed = False
        self._files: list[_AppendFile] = []
        self._lock = FolderLock(self.out).acquire()
        try:
            check_own_files(self.out)
            if solver in _SOLVER_COMMANDS and not resume:  # (a resume checks the checkpoint's)
                check_folder_command(self.out, _SOLVER_COMMANDS[solver])
            remove_stale_temporaries(self.out)
            if resume:
                self._open_resumed()
            else:
                self._open_fresh()
            atomic_write(self.out / "scene.toml", scene_to_toml(scene), sync=False)
            self._record_mesh(scene, resumed=self.resume_from is not None)
        except BaseException:
            self._close_files()
            self._lock.release()
            raise

    # -- opening -----------------------------------------------------------------------------
    def _record_mesh(self, scene, resumed: bool) -> None:
        """``mesh.sha256``: the digest of the mesh file the path is traced on (a resume checks
        it, :func:`fem_torus.app.mesh_changed`); none without a mesh file. A resume keeps the
        file (it was checked) and writes it where an older folder lacks it."""
        path = self.out / MESH_DIGEST
        if scene.fe.mesh is None:
            path.unlink(missing_ok=True)
            return
        if resumed and path.is_file():
            return
        from .fe.mesh import mesh_digest

        atomic_write(path, f"{mesh_digest(scene.fe)}  {scene.fe.mesh}\n", sync=False)

    def _open_fresh(self) -> None:
        for name in (CHECKPOINT, STATES, STATES_PART):
            (self.out / name).unlink(missing_ok=True)
        self._path = _AppendFile(self.out / "path.csv")
        self._events = _AppendFile(self.out / "events.csv")
        self._states = _AppendFile(self.out / STATES_PART)
        self._files = [self._path, self._events, self._states]
        self._events.append((",".join(EVENT_COLUMNS) + "\n").encode("utf-8"))

    def _open_resumed(self) -> None:
        try:
            ck = read_checkpoint(self.out, self.solver)
        except FolderDamaged as exc:
            self._fall_back(str(exc))
            return
        problem = ""
        for name, key in (("path.csv", "_path"), ("events.csv", "_events")):
            problem = problem or _prefix_ok(self.out / name, int(ck[key + "_bytes"]),
                                            int(ck[key + "_crc"]))
        records: list[dict] = []
        step = int(ck["_step"])
        if not problem:
            records = [r for r in read_state_records(self.out) if r["step"] <= step]
            crc = 0
            for r in records:
                crc = _steps_crc(crc, r["step"], r["P"])
            if len(records) != int(ck["_saved_count"]) or crc != int(ck["_saved_crc"]):
                problem = (f"the saved states do not match the checkpoint ({len(records)} of "
                           f"{int(ck['_saved_count'])} up to step {step})")
        if problem:
            self._fall_back(problem)
            return
        kept = (self.out / "path.csv").read_bytes()[: int(ck["_path_bytes"])].decode("utf-8")
        header, rows = read_table(kept)
        self._columns = header or None
        if rows:
            last = rows[-1]
            self.last_row = {"step": int(last["step"]), "P": float(last["P"]),
                             "rho0": float(last["rho0"])}
        self._path = _AppendFile(self.out / "path.csv", int(ck["_path_bytes"]), int(ck["_path_crc"]))
        self._events = _AppendFile(self.out / "events.csv", int(ck["_events_bytes"]),
                                   int(ck["_events_crc"]))
        self._files = [self._path, self._events]
        # the kept states, alone and whole, in a fresh record file; states.npz goes (it is
        # written again when this run ends)
        blob = b"".join(encode_record(r["step"], r["P"], record_fields(r)) for r in records)
        atomic_write(self.out / STATES_PART, blob, sync=self.sync)
        (self.out / STATES).unlink(missing_ok=True)
        self._states = _AppendFile(self.out / STATES_PART, len(blob), zlib.crc32(blob))
        self._files.append(self._states)
        self._n_saved = len(records)
        for r in records:
            self._saved_crc = _steps_crc(self._saved_crc, r["step"], r["P"])
        ck = {k: v for k, v in ck.items() if not k.startswith("_") or k in ("_step", "_solver")}
        self.resume_from = ck
        log.info("resuming %s after step %d (rows and states after it are recomputed)",
                 self.out, step)

    def _fall_back(self, problem: str) -> None:
        self.resume_note = f"{problem}: the path is traced again from its start"
        log.info("--resume %s: %s", self.out, self.resume_note)
        self._open_fresh()

    # -- states -------------------------------------------------------------------------------
    def add_state(self, state) -> None:
        """Append one complete state (:class:`~fem_torus.results.PathState`) to ``path.csv``,
        its fields to the saved states (when saved); its checkpoint (when it has one) is written
        once its events are in (see the module notes)."""
        self._flush_checkpoint()
        row = state.row()
        text = ""
        if self._columns is None:
            self._columns = list(row)
            text = ",".join(self._columns) + "\n"
        elif list(row) != self._columns:
            differ = sorted(set(row) ^ set(self._columns))
            raise KeyError(f"state row columns differ from path.csv's: {differ}")
        text += ",".join(format_field(row[c]) for c in self._columns) + "\n"
        self._path.append(text.encode("utf-8"))
        self.last_row = {"step": state.step, "P": state.P, "rho0": float(row["rho0"])}
        if self.save == "all" or state.requested:
            self._states.append(encode_record(state.step, state.P, state.fields()))
            self._n_saved += 1
            self._saved_crc = _steps_crc(self._saved_crc, state.step, state.P)
        if state.checkpoint is not None:
            self._pending = state

    def discard_pending(self) -> None:
        """Keep the checkpoint on disk: the latest state's events may be incomplete (the run
        failed or was interrupted), so a resume starts before it and recomputes it."""
        self._pending = None

    def _flush_checkpoint(self) -> None:
        if self._pending is not None:
            state, self._pending = self._pending, None
            self._write_checkpoint(state)

    def _write_checkpoint(self, state) -> None:
        if self.sync:
            for f in self._files:
                f.sync()
        data = {k: np.asarray(v) for k, v in state.checkpoint.to_arrays().items()}
        data.update({
            "_step": np.asarray(int(state.step)),
            "_solver": np.asarray(self.solver),
            "_path_bytes": np.asarray(self._path.size), "_path_crc": np.asarray(self._path.crc),
            "_events_bytes": np.asarray(self._events.size),
            "_events_crc": np.asarray(self._events.crc),
            "_saved_count": np.asarray(self._n_saved), "_saved_crc": np.asarray(self._saved_crc),
        })
        data["_digest"] = np.asarray(_digest(data))
        buf = io.BytesIO()
        np.savez(buf, **data)
        atomic_write(self.out / CHECKPOINT, buf.getvalue(), sync=self.sync)

    def add_event(self, event: dict) -> None:
        """Append one event (a dict with :data:`EVENT_COLUMNS`) to ``events.csv``.

        An event at the latest state's point (its P and rho(0)) belongs to that state: a
        resume from the state's checkpoint does not find it again, so the checkpoint waits for
        it. Any other event -- one located inside the next step without a state of its own (the
        shooting reference's pressure extrema), or a ``stopped`` event -- is found again by a
        resume from the latest checkpoint, which is therefore written before it.
        """
        record = event_record(event)
        last = self.last_row
        own = (last is not None and record["P"] == last["P"] and record["rho0"] == last["rho0"])
        if record["kind"] == "stopped" or not own:
            self._flush_checkpoint()
        line = io.StringIO()
        csv.writer(line, lineterminator="\n").writerow(
            [format_field(record[c]) for c in EVENT_COLUMNS])
        self._events.append(line.getvalue().encode("utf-8"))

    # -- closing ------------------------------------------------------------------------------
    def _close_files(self) -> None:
        for f in self._files:
            f.close()

    def close(self) -> None:
        """Finish the files: the header of an empty ``path.csv``, ``states.npz`` from the records.

        The folder's lock is released even when finishing fails (the ``OSError`` is raised;
        ``states.part`` then still holds the saved states).
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_checkpoint()
            if self._columns is None:
                self._path.append((",".join(PATH_COLUMNS) + "\n").encode("utf-8"))
            self._close_files()
            records, _ = read_records(self.out / STATES_PART)
            atomic_write(self.out / STATES, encode_states_npz(records), sync=self.sync)
            (self.out / STATES_PART).unlink(missing_ok=True)
        finally:
            self._close_files()
            self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:  # the error that ended the run is the one to report
            self.discard_pending()
            try:
                self.close()
            except OSError as err:
                log.warning("could not finish %s: %s", self.out, err)
        return False


def _digest(data: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(k for k in data if k != "_digest"):
        a = np.asarray(data[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}|".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


class FolderDamaged(InputError):
    """An output folder's checkpoint is missing or fails its checks (the run starts afresh)."""


_WRITER_KEYS = ("_step", "_solver", "_path_bytes", "_path_crc", "_events_bytes", "_events_crc",
                "_saved_count", "_saved_crc", "_digest")


def read_checkpoint(out_dir: str | Path, solver: str = "") -> dict:
    """The latest checkpoint in ``out_dir`` as a dict of arrays (the writer's ``_`` keys added).

    Raises
    ------
    FolderDamaged
        If there is none, it is unreadable, incomplete, contains NaN or fails its digest.
    InputError
        If it was written by another solver.
    """
    path = Path(out_dir) / CHECKPOINT
    if not path.is_file():
        raise FolderDamaged(f"no {CHECKPOINT} (the run ended before its first checkpoint)")
    try:
        with np.load(path) as data:
            ckpt = {k: data[k] for k in data.files}
    except UNREADABLE as exc:
        raise FolderDamaged(f"{CHECKPOINT} is unreadable ({exc})") from None
    missing = [k for k in _WRITER_KEYS if k not in ckpt]
    if missing:
        raise FolderDamaged(f"{CHECKPOINT} lacks {missing[0]}")
    if str(ckpt["_digest"]) != _digest(ckpt):
        raise FolderDamaged(f"{CHECKPOINT} fails its digest (it was changed or damaged)")
    for key, a in ckpt.items():
        if a.dtype.kind == "f" and np.isnan(a).any():
            raise FolderDamaged(f"{CHECKPOINT} holds NaN in {key}")
    if solver and str(ckpt["_solver"]) != solver:
        raise InputError(f"--resume: {path} was written by the '{ckpt['_solver']}' solver, "
                         f"not '{solver}'")
    return ckpt
