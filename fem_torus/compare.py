"""FE against the shooting reference on the same scene: ``compare.csv`` and a summary.

Both solvers land exactly on the scene's requested states (``output.at_P``, ``at_rho0``,
``at_V``, ``at_m``),
so the states are matched by their target, not by position, and every ``path.csv`` quantity of
the pair is compared.

Notes
-----
For a quantity q with FE value q_h and shooting value q_s,

    abs_diff = |q_h - q_s|,    rel_diff = abs_diff / max(|q_s|, q_floor)

with q_floor = 1e-12 for radii and stretches (never near zero here) and, for stress resultants
and contact quantities, a floor of ``1e-8`` so that a quantity that vanishes in both solutions
(no contact, T2 at the onset) does not produce a meaningless ratio.

Past the wrinkling onset both solvers give relaxed states (``material.wrinkling =
"relaxed"``) and their wrinkled region is compared too (``wrinkled_from``; a region found by
one solver only is listed with the note "wrinkled in one solver only"). A state with a
negative stress resultant in either solver -- the taut-membrane energy past the onset
(``material.wrinkling = "none"``) -- is compared but every row of it carries the note
"unrelaxed: ...", and a warning is logged: such a state is not a membrane state.

Each row carries ``fe_err_est``, the FE path's own error estimate of the state the row is
about (``err_est`` of its ``path.csv`` row, :mod:`fem_torus.fe.estimate`): the estimated
relative error of the FE state, the largest over the estimated quantities, beside the
difference to the reference that it predicts. It is empty (NaN in :class:`CompareRow`) when
the scene did not ask for it (``fe.error_estimate = false``, the default), when the FE path
did not reach the state, or when the estimate of the state failed.

A requested state that the FE path reached and the shooting path did not (the reference
stopped first: it says where and why in its ``events.csv``) is still listed, with an empty
``shooting`` value, ``verified = 0`` and the reason in ``note``: an FE result that nothing
checked is never passed off as a compared one. A state the FE path did not reach is listed the
same way (empty ``fe``), and a state neither reached is one row with an empty ``quantity``:
``compare.csv`` names every requested state, and says why each one it could not compare was
not compared. The columns are described in ``docs/outputs.md``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import math
import os
import queue
import signal
import sys
import threading
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from .app import SOLVERS, Solver, path_end, trace_or_resume
from .output import atomic_write
from .results import COMPARED, COMPARED_EVENTS, COMPARED_SLOPES, EMPTY_WHEN_TAUT
from .scene import LANDINGS

log = logging.getLogger(__name__)

__all__ = ["COMPARED", "COMPARED_EVENTS", "CompareRow", "compare_results", "requested_rows",
           "requested_states", "value_of", "err_est_of", "run_compare", "write_compare_csv",
           "concurrent_available"]

#: the stress resultants at the equators, and the part of the largest of them below which a
#: resultant's difference is not divided by its own value
_RESULTANTS = ("T1_0", "T2_0", "T1_pi", "T2_pi")
RESULTANT_FLOOR = 1e-8

_FLOOR = {"contact_angle": 1e-8, "contact_length": 1e-8, "T1_0": 1e-8, "T2_0": 1e-8,
          "T1_pi": 1e-8, "T2_pi": 1e-8}


@dataclass(frozen=True)
class CompareRow:
    """One requested state and quantity: the two values and their differences.

    Attributes
    ----------
    state, quantity : str
        The state's label (``"P=1"``, an event's kind) and the ``path.csv`` quantity.
    fe, shooting : float
        The two solvers' values (NaN: the solver did not reach the state).
    note : str
        Why the row is not a plain comparison ("" when it is).
    fe_err_est : float
        The FE path's error estimate of the state (``err_est`` of its row): the estimated
        relative error, the largest over the estimated quantities; NaN when the FE row has
        none (no ``fe.error_estimate``, the state not reached, a failed estimate).
    floor : float
        A floor of the relative difference's denominator of this state besides the
        quantity's own (:data:`_FLOOR`): for a stress resultant, :data:`RESULTANT_FLOOR` of
        the state's largest resultant at the equators.
    """

    state: str
    quantity: str
    fe: float
    shooting: float
    note: str = ""
    fe_err_est: float = math.nan
    floor: float = 0.0

    @property
    def verified(self) -> bool:
        """True if both solvers reached the state (the row is a comparison)."""
        return not (math.isnan(self.shooting) or math.isnan(self.fe))

    @property
    def abs_diff(self) -> float:
        return abs(self.fe - self.shooting)

    @property
    def rel_diff(self) -> float:
        return self.abs_diff / max(abs(self.shooting), _FLOOR.get(self.quantity, 1e-12),
                                   self.floor)


def _targets(scene) -> list[tuple[str, str, float]]:
    return [(f"{name}={v:g}", column, v) for name, key, _end, column in LANDINGS
            for v in getattr(scene.output, key)]


def _find(states, column: str, value: float):
    """The row of the first requested state whose ``column`` equals ``value`` (to 1e-9), or
    None."""
    state = _find_state(states, column, value)
    return None if state is None else state.row()


def _find_state(states, column: str, value: float):
    """The first requested state whose ``column`` equals ``value`` (to 1e-9), or None."""
    for state in states:
        row = state.row()
        if (row["requested"] and row.get(column) is not None
                and abs(row[column] - value) <= 1e-9 * max(1.0, abs(value))):
            return state
    return None


def requested_rows(result, scene) -> dict[str, dict]:
    """The path.csv row of each requested state a result reached, keyed by its label."""
    return {label: state.row() for label, state in requested_states(result, scene).items()}


def requested_states(result, scene) -> dict:
    """Each requested state a result reached (its :class:`~fem_torus.results.PathState`),
    keyed by its label (``"P=1"``, ``"rho0=3.5"``), in the order of the scene's targets."""
    out = {}
    for label, column, value in _targets(scene):
        state = _find_state(result.states, column, value)
        if state is not None:
            out[label] = state
    return out


def compare_results(fe_result, shooting_result, scene) -> list[CompareRow]:
    """Compare the requested states of two path results of the same scene.

    A requested state that one solver did not reach (its path ended before) gives rows with the
    other solver's values, ``verified = 0`` and why in ``note``; a state neither reached, one
    row with an empty ``quantity``. Each is logged as a warning.
    """
    rows: list[CompareRow] = []
    for label, column, value in _targets(scene):
        fe_row = _find(fe_result.states, column, value)
        sh_row = _find(shooting_result.states, column, value)
        if fe_row is not None and sh_row is None:
            note = ("unverified: the shooting reference did not reach this state "
                    f"({path_end(shooting_result, scene)})")
            log.warning("state %s: FE result %s", label, note)
            est = err_est_of(fe_row)
            rows += [CompareRow(label, q, value_of(fe_row[q]), math.nan, note, est)
                     for q in _present(fe_row)]
            continue
        if fe_row is None and sh_row is not None:
            note = f"not compared: the FE path did not reach this state ({path_end(fe_result, scene)})"
            log.warning("state %s: %s", label, note)
            rows += [CompareRow(label, q, math.nan, value_of(sh_row[q]), note) for q in _present(sh_row)]
            continue
        if fe_row is None or sh_row is None:
            note = (f"not compared: neither path reached this state (FE: {path_end(fe_result, scene)};"
                    f" shooting: {path_end(shooting_result, scene)})")
            log.warning("state %s: %s", label, note)
            rows.append(CompareRow(label, "", math.nan, math.nan, note))
            continue
        flag = _unrelaxed(fe_row, sh_row)
        if flag:
            log.warning("state %s: %s", label, flag)
        rows += _quantity_rows(label, fe_row, sh_row, flag)
    rows += _event_rows(fe_result, shooting_result)
    return rows


def _quantity_rows(label: str, fe_row: dict, sh_row: dict, note: str = "", *,
                   missing_too: bool = True) -> list[CompareRow]:
    """One row per quantity both rows have (:data:`COMPARED`, then the slopes).

    A wrinkled region of one solver only is a row with that note, none in either no row; any
    other quantity without a value in a solver is a row (unverified) unless ``missing_too`` is
    false (the events: a state at an extremum of V has no finite dP/dV).
    """
    rows = []
    est = err_est_of(fe_row)
    # a vanishing resultant (T2 at the wrinkling onset, zero there by construction in both
    # solvers) is measured against the state's stress level, not against its own rounding
    level = [abs(value_of(sh_row[q])) for q in _RESULTANTS if q in sh_row]
    level = [v for v in level if math.isfinite(v)]
    floor = RESULTANT_FLOOR * max(level) if level else 0.0
    for q in COMPARED + COMPARED_SLOPES:
        if q not in fe_row or q not in sh_row:
            continue
        a, b = value_of(fe_row[q]), value_of(sh_row[q])
        if math.isnan(a) or math.isnan(b):
            if q in EMPTY_WHEN_TAUT:
                if not (math.isnan(a) and math.isnan(b)):  # a region in one solver only
                    rows.append(CompareRow(label, q, a, b, "wrinkled in one solver only", est,
                                           floor if q in _RESULTANTS else 0.0))
                continue
            if not missing_too:
                continue
        rows.append(CompareRow(label, q, a, b, note, est, floor if q in _RESULTANTS else 0.0))
    return rows




def _event_state(result, event) -> dict | None:
    """The path.csv row of an event's state (the row at its P and rho0), or None."""
    P, rho0 = event.get("P"), event.get("rho0")
    if P is None or rho0 is None:
        return None
    for state in result.states:
        row = state.row()
        if (abs(row["P"] - P) <= 1e-12 * max(1.0, abs(P))
                and abs(row["rho0"] - rho0) <= 1e-12 * max(1.0, abs(rho0))):
            return row
    return None


def _event_rows(fe_result, shooting_result) -> list[CompareRow]:
    """The located events of both paths (:data:`COMPARED_EVENTS`), paired by kind in path
    order: every compared quantity of their states where both solvers wrote the state as a
    row, else the event's P and rho0. An event of one solver only is one row with a note."""
    rows: list[CompareRow] = []
    for kind in COMPARED_EVENTS:
        fe_ev = [e for e in getattr(fe_result, "events", ()) if e.get("kind") == kind]
        sh_ev = [e for e in getattr(shooting_result, "events", ()) if e.get("kind") == kind]
        for i in range(max(len(fe_ev), len(sh_ev))):
            label = kind if max(len(fe_ev), len(sh_ev)) == 1 else f"{kind}#{i + 1}"
            if i >= len(fe_ev) or i >= len(sh_ev):
                which = "FE" if i < len(fe_ev) else "shooting"
                ev = (fe_ev if i < len(fe_ev) else sh_ev)[i]
                note = f"not compared: an event of the {which} path only"
                log.warning("event %s at P = %.8g: %s", label, ev["P"], note)
                a = value_of(ev["P"]) if which == "FE" else math.nan
                b = value_of(ev["P"]) if which == "shooting" else math.nan
                est = math.nan
                if which == "FE":
                    fe_row = _event_state(fe_result, ev)
                    est = math.nan if fe_row is None else err_est_of(fe_row)
                rows.append(CompareRow(label, "P", a, b, note, est))
                continue
            fe_row, sh_row = _event_state(fe_result, fe_ev[i]), _event_state(shooting_result, sh_ev[i])
            if fe_row is None or sh_row is None:
                fe_row, sh_row = fe_ev[i], sh_ev[i]  # the event's own P and rho0
            rows += _quantity_rows(label, fe_row, sh_row, missing_too=False)
    return rows


def _present(row: dict) -> list[str]:
    """The compared quantities a row of one solver has a value of (an empty wrinkled region of
    a taut state is no value: it is left out, as in a comparison of two taut states)."""
    return [q for q in COMPARED + COMPARED_SLOPES
            if q in row and not (q in EMPTY_WHEN_TAUT and row[q] is None)]


def err_est_of(row: dict) -> float:
    """The FE error estimate of a row (``err_est``) as a float; NaN when it has none (the
    scene did not ask for it, a failed estimate, an event's own record)."""
    return value_of(row.get("err_est"))


def value_of(value) -> float:
    """A row value as a float to compare; an empty field (None: no wrinkled region) is NaN."""
    return math.nan if value is None else float(value)


def _unrelaxed(*rows) -> str:
    """The note for a state that either solver's result stage marked ``unrelaxed``, or ''."""
    if not any(r.get("unrelaxed") for r in rows):
        return ""
    lowest = min(float(r[q]) for r in rows for q in ("T1_min", "T2_min"))
    return (f"unrelaxed: a stress resultant is negative ({lowest:.3g}): the taut-membrane "
            "energy past the wrinkling onset (material.wrinkling = none), not a membrane state")


def write_compare_csv(rows: list[CompareRow], path: Path) -> None:
    """Write ``compare.csv``: state, quantity, fe, shooting, abs_diff, rel_diff, verified, note,
    fe_err_est.

    Unverified rows (see the module notes) leave the missing value, ``abs_diff`` and
    ``rel_diff`` empty; ``fe_err_est`` is empty where the FE row has no estimate. The file is
    replaced whole (a temporary file and a rename): a reader never sees a part of it.
    """
    fh = io.StringIO(newline="")
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(["state", "quantity", "fe", "shooting", "abs_diff", "rel_diff", "verified", "note",
                "fe_err_est"])
    for r in rows:
        est = "" if math.isnan(r.fe_err_est) else repr(r.fe_err_est)
        if r.verified:
            w.writerow([r.state, r.quantity, repr(r.fe), repr(r.shooting),
                        repr(r.abs_diff), repr(r.rel_diff), 1, r.note, est])
        else:
            fe = "" if math.isnan(r.fe) else repr(r.fe)
            sh = "" if math.isnan(r.shooting) else repr(r.shooting)
            w.writerow([r.state, r.quantity, fe, sh, "", "", 0, r.note, est])
    atomic_write(path, fh.getvalue())


def worst_by_state(rows: list, use=None) -> dict:
    """For each state, the row with the largest relative difference among the rows ``use``
    accepts (default: the verified ones; any rows with ``state`` and ``rel_diff``, the
    :class:`fem_torus.modes.ModeRow` s too)."""
    worst: dict = {}
    for r in rows:
        if not (r.verified if use is None else use(r)):
            continue
        if r.state not in worst or r.rel_diff > worst[r.state].rel_diff:
            worst[r.state] = r
    return worst


def concurrent_available() -> bool:
    """Whether :func:`run_compare` runs the two solvers at once by default: a forking platform
    (Linux) with at least two cores."""
    return sys.platform.startswith("linux") and (os.cpu_count() or 1) >= 2


def run_compare(scene, out_dir: Path, *, resume: bool = False, progress=None, on_note=None,
                concurrent: bool | None = None):
    """Trace the scene with both solvers into ``out_dir/fe`` and ``out_dir/shooting``.

    Parameters
    ----------
    scene : Scene
    out_dir : Path
    resume : bool
        Continue each solver's folder from its checkpoint (a folder never begun is begun);
        the comparison is then made from every row on disk.
    progress : callable, optional
        ``progress(solver_name, state)`` after each converged state: all the FE states first,
        then the shooting ones, in this thread (see Notes).
    on_note : callable, optional
        Remarks for the user (see :func:`fem_torus.app.trace_to_folder`).
    concurrent : bool, optional
        Run the shooting reference in a second process while the FE path runs in this one
        (default: :func:`concurrent_available`). False traces the FE path, then the shooting
        path, in this process.

    Returns
    -------
    rows, fe_result, shooting_result

    Notes
    -----
    Run concurrently, the shooting reference computes in a forked process that holds no file
    and no folder lock and dies with this one; it sends each converged state, event and log
    record back, and this process writes ``out_dir/shooting`` (a thread of its own) as it
    writes ``out_dir/fe``, so both folders are what the sequential run writes, each one's
    files in their own order. The shooting folder is begun once the FE path has passed its
    checks (a refused FE folder leaves the shooting one untouched, as before). The progress,
    notes and log records of the shooting path are handed on once the FE path has ended, so
    that what the user sees comes in the sequential order. A Ctrl-C, or an error that ends
    the comparison, stops the other solver as an interrupt stops it: its folder keeps its
    converged states and resumes to the uninterrupted run; a shooting process that dies
    ends its path with a ``stopped`` event, as any failure of a running path does.
    """
    out_dir = Path(out_dir)
    if concurrent is None:
        concurrent = concurrent_available()
    if concurrent:
        return _run_concurrently(scene, out_dir, resume, progress, on_note)
    results = {}
    for name in ("fe", "shooting"):
        on_state = None if progress is None else partial(progress, name)
        results[name] = trace_or_resume(scene, name, out_dir / name, resume=resume,
                                        on_state=on_state, on_note=on_note)
    rows = compare_results(results["fe"], results["shooting"], scene)
    write_compare_csv(rows, out_dir / "compare.csv")
    return rows, results["fe"], results["shooting"]


# --------------------------------------------------------------------------------------------
# the two solvers at once: FE here, the shooting reference in a forked process
# --------------------------------------------------------------------------------------------


class _Cancelled(KeyboardInterrupt):
    """The other solver ended the comparison: this path stops as an interrupt stops it."""


@dataclass(frozen=True)
class _Watched(Solver):
    """A solver that says when its path begins (after its folder's checks and writer)."""

    started: threading.Event | None = None

    def trace_path(self, scene, on_state=None, on_event=None, resume=None):
        self.started.set()
        return super().trace_path(scene, on_state=on_state, on_event=on_event, resume=resume)


def _encode(state) -> tuple:
    return (state.row(), state.fields(), state.kind, state.checkpoint, state.solution)


def _decode(data):
    from .results import PathState

    row, fields, kind, checkpoint, solution = data
    return PathState(row, fields, kind=kind, checkpoint=checkpoint, solution=solution)


class _Forward(logging.Handler):
    """The child's log records, sent to the parent (which hands them to its own loggers)."""

    def __init__(self, send):
        super().__init__(logging.DEBUG)
        self._send = send

    def emit(self, record):
        try:
            if record.exc_info and not record.exc_text:
                record.exc_text = logging.Formatter().formatException(record.exc_info)
            record.msg, record.args = record.getMessage(), None
            record.exc_info = record.stack_info = None
            self._send(("log", record))
        except Exception:  # noqa: BLE001 - a log record never ends the path
            pass


def _child_setup(parent: int) -> None:
    """The forked child: no Ctrl-C of its own, dies with the parent, holds no folder lock,
    logs through the parent."""
    from .output import LOCK

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops it
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no libc prctl
        pass
    if os.getppid() != parent:
        os._exit(1)
    try:
        fds = [int(fd) for fd in os.listdir("/proc/self/fd")]
    except OSError:  # pragma: no cover - no /proc
        fds = []
    for fd in fds:  # the lock belongs to the open file: the parent's copy alone holds it
        try:
            if fd > 2 and os.path.basename(os.readlink(f"/proc/self/fd/{fd}")) == LOCK:
                os.close(fd)
        except OSError:
            pass


def _child_main(conn, other, parent: int, name: str) -> None:
    """Run one solver's path for the parent: wait for (scene, resume), send every state,
    event and log record, then the end (the result's own data) or the failure. ``other`` is
    the parent's end of the pipe, closed here (the parent's death is then an end of file)."""
    other.close()
    _child_setup(parent)
    # the messages leave through a thread of their own: a state the parent has not read yet
    # (a full pipe, while its FE path holds its interpreter) waits in the queue, not the path
    outbox: queue.Queue = queue.Queue()

    def pump():
        while (message := outbox.get()) is not None:
            try:
                conn.send(message)
            except (OSError, ValueError):  # the parent is gone: nothing to send to
                return

    sender = threading.Thread(target=pump, name="compare-send", daemon=True)
    sender.start()
    try:
        _child_path(conn, name, outbox.put)
    finally:
        outbox.put(None)
        sender.join()


def _child_path(conn, name: str, send) -> None:
    """:func:`_child_main`'s path: every message handed to ``send``."""
    import importlib
    import pickle

    for logger in [logging.getLogger(), *(v for v in logging.root.manager.loggerDict.values()
                                          if isinstance(v, logging.Logger))]:
        for handler in list(logger.handlers):
            logger.removeHandler(handler)
    logging.getLogger().addHandler(_Forward(send))
    solver = SOLVERS[name]
    try:
        importlib.import_module(solver.package)  # while the parent's FE path begins
    except ImportError:
        pass  # raised again, and sent, by trace_path
    try:
        message = conn.recv()
    except (EOFError, OSError):
        return
    if message[0] != "go":
        return
    _, scene, resume = message
    sent: dict[int, int] = {}

    def on_state(state):
        sent[id(state)] = len(sent)
        send(("state", _encode(state)))

    def on_event(event):
        send(("event", dict(event)))

    try:
        result = solver.trace_path(scene, on_state=on_state, on_event=on_event, resume=resume)
        states = [sent[id(s)] if id(s) in sent else _encode(s) for s in result.states]
        send(("done", states, list(result.events), result.completed, result.reason,
              dict(result.stats), list(result.notes)))
    except BaseException as exc:  # noqa: BLE001 - every failure goes to the parent
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:  # noqa: BLE001 - an exception that does not travel: its words do
            exc = RuntimeError(f"{type(exc).__name__}: {exc}")
        send(("error", exc))


@dataclass(frozen=True)
class _Remote(Solver):
    """A solver whose path is computed in the forked child (see :func:`run_compare`)."""

    link: _Link | None = None

    def trace_path(self, scene, on_state=None, on_event=None, resume=None):
        return self.link.trace(scene, on_state, on_event, resume)


class _Link:
    """The parent's side of the child: start it, hand it the path, read what comes back."""

    def __init__(self, name: str):
        import multiprocessing

        context = multiprocessing.get_context("fork")
        self.conn, child = context.Pipe(duplex=True)
        self.name = name
        self.cancelled = threading.Event()
        self.process = context.Process(target=_child_main, args=(child, self.conn, os.getpid(), name),
                                       name=f"compare-{name}", daemon=True)
        self.process.start()
        child.close()
        self.logs: queue.Queue = queue.Queue()  # the child's records, for the main thread

    def trace(self, scene, on_state, on_event, resume):
        from .results import PathResult

        if self.cancelled.is_set():
            raise _Cancelled
        try:
            self.conn.send(("go", scene, resume))
        except OSError:
            self.conn_lost()
        states = []
        while True:
            try:
                message = self.conn.recv()
            except (EOFError, OSError):
                self.conn_lost()
            kind = message[0]
            if kind == "state":
                state = _decode(message[1])
                states.append(state)
                if on_state is not None:
                    on_state(state)
            elif kind == "event":
                if on_event is not None:
                    on_event(message[1])
            elif kind == "log":
                self.logs.put(message[1])
            elif kind == "error":
                raise message[1]
            elif kind == "done":
                _, order, events, completed, reason, stats, notes = message
                got = [states[i] if isinstance(i, int) else _decode(i) for i in order]
                return PathResult(got, events, completed, reason, scene, stats, notes)

    def conn_lost(self):
        if self.cancelled.is_set():
            raise _Cancelled
        self.process.join(timeout=5)
        code = self.process.exitcode
        how = (f"killed by signal {-code}" if code is not None and code < 0
               else f"exit status {code}")
        raise RuntimeError(f"the {self.name} process ended before its path did ({how})")

    def stop(self):
        """End the child (an interrupt of its path: the writer keeps what it has)."""
        self.cancelled.set()
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=10)


def _fields_of(solver: Solver) -> dict:
    return {f.name: getattr(solver, f.name) for f in dataclasses.fields(Solver)}


def _run_concurrently(scene, out_dir: Path, resume: bool, progress, on_note):
    link = _Link("shooting")
    started = threading.Event()
    fe = _Watched(**_fields_of(SOLVERS["fe"]), started=started)
    shooting = _Remote(**_fields_of(SOLVERS["shooting"]), link=link)
    later: queue.Queue = queue.Queue()  # the shooting path's progress and notes, for after the FE's
    outcome: dict = {}
    fe_done = threading.Event()

    def run_shooting():
        try:
            while not (started.wait(0.05) or fe_done.is_set()):
                pass
            if "fe_error" in outcome or link.cancelled.is_set():
                return
            on_state = None if progress is None else (lambda s: later.put(("state", s)))
            note = None if on_note is None else (lambda text: later.put(("note", text)))
            outcome["result"] = trace_or_resume(scene, shooting, out_dir / "shooting", resume=resume,
                                                on_state=on_state, on_note=note)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            outcome["error"] = exc
        finally:
            later.put(("end", None))

    thread = threading.Thread(target=run_shooting, name="compare-shooting", daemon=False)

    def hand_on(item):
        kind, value = item
        if kind == "state" and progress is not None:
            progress("shooting", value)
        elif kind == "note" and on_note is not None:
            on_note(value)

    def drain_logs():
        while True:
            try:
                record = link.logs.get_nowait()
            except queue.Empty:
                return
            logging.getLogger(record.name).handle(record)

    try:
        thread.start()  # (inside: an interrupt at any point lets the thread end below)
        try:
            on_state = None if progress is None else partial(progress, "fe")
            fe_result = trace_or_resume(scene, fe, out_dir / "fe", resume=resume, on_state=on_state,
                                        on_note=on_note)
        except BaseException:
            outcome["fe_error"] = True
            raise
        finally:
            fe_done.set()
        while True:
            drain_logs()
            try:
                item = later.get(timeout=0.1)
            except queue.Empty:
                continue
            if item[0] == "end":
                break
            hand_on(item)
        thread.join()
        drain_logs()
    except BaseException:
        outcome.setdefault("fe_error", True)  # a shooting path not started yet is not started
        fe_done.set()
        link.stop()
        if thread.ident is not None:
            thread.join()
        drain_logs()
        raise
    finally:
        link.stop()
        link.conn.close()
    if "error" in outcome:
        raise outcome["error"]
    sh_result = outcome["result"]
    rows = compare_results(fe_result, sh_result, scene)
    write_compare_csv(rows, out_dir / "compare.csv")
    return rows, fe_result, sh_result
