"""The results contract: what a solver hands out, and the one codec of the states file.

Both solvers -- :mod:`fem_torus.fe` and :mod:`shooting_ref` -- return a path result that the
writer (:mod:`fem_torus.output`), the comparison, the exporters and the plots read through the
names defined here, and nowhere else:

* :data:`PATH_COLUMNS` -- the required ``path.csv`` columns, in their order (extra columns are
  kept after them); :data:`EVENT_COLUMNS` -- the ``events.csv`` columns; :data:`FIELD_NAMES` --
  the meridian fields every saved state has (``theta`` first); :data:`COMPARED` -- the
  ``path.csv`` quantities compared between the solvers at every requested state.
* :class:`State` -- one converged state: ``step`` (int), ``P`` (float), ``requested`` (bool),
  ``row()`` (a dict with at least :data:`PATH_COLUMNS`) and ``fields()`` (1-D arrays on the
  state's meridian points, at least :data:`FIELD_NAMES`); a state at an accepted continuation
  point may also have ``checkpoint()``. :class:`PathResult` -- ``states``, ``events``,
  ``completed``, ``reason``, ``scene``.
* The states file. Saved states are written as **records** (:func:`encode_record`), appended
  to ``states.part`` while a run goes and read back by :func:`read_records`; when the run ends
  they are stacked into ``states.npz`` (:func:`encode_states_npz`). :func:`read_states` reads
  a folder's states in the stacked layout, :func:`load_states` as one :class:`StateRecord`
  per state, joined with its ``path.csv`` row, and :func:`unstack` turns the stacked layout
  back into one dict per state.

* :func:`state_at` -- the state of a path at a given ``P`` or ``rho(0)`` (what
  ``result.at(P=2.0)`` of either solver's result returns).

``shooting_ref`` computes nothing with ``fem_torus`` (it is the independent reference), so its
state builds its own row; the test suite checks it against this contract. The one lookup of
:func:`state_at` it shares. Every file and column is described in ``docs/outputs.md``.

The stacked layout of ``states.npz``
------------------------------------
``step`` and ``P`` (one entry per state); ``theta`` once when every state has the same one;
every other field a 2-D array with a row per state, or -- when the states differ in point
count (or a field is missing in some of them) -- one 1-D array ``<field>_<step>`` per state.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import struct
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .errors import InputError

log = logging.getLogger(__name__)

__all__ = [
    "PATH_COLUMNS", "EVENT_COLUMNS", "FIELD_NAMES", "COMPARED", "EMPTY_WHEN_TAUT",
    "State", "PathResult", "StateRecord", "missing_columns",
    "encode_record", "read_records", "encode_states_npz", "read_npz_records", "stack", "unstack",
    "read_state_records", "read_states", "read_path_rows", "load_states",
    "state_at", "NotOnPath", "STATES", "STATES_PART", "UNREADABLE",
]  # fmt: skip

#: required ``path.csv`` columns, in order (meanings and units: docs/outputs.md)
PATH_COLUMNS = [
    "step", "P", "rho0", "rho_pi", "eta_max",
    "l1_0", "l2_0", "l1_pi", "l2_pi",
    "T1_0", "T2_0", "T1_pi", "T2_pi",
    "T1_min", "T2_min", "l2_min",
    "contact_angle", "contact_length", "requested",
]  # fmt: skip
#: ``path.csv`` columns that are empty (NaN in a row) when the state has no wrinkled region
EMPTY_WHEN_TAUT = ("wrinkled_from", "wrinkled_to")
#: ``events.csv`` columns
EVENT_COLUMNS = ["kind", "P", "rho0", "theta", "detail"]
#: the fields every saved state has, ``theta`` first
FIELD_NAMES = ["theta", "rho", "eta", "lam1", "lam2", "T1", "T2", "sigma_n"]
#: ``path.csv`` quantities compared for every requested state (``volume`` is an extra column
#: both solvers write)
COMPARED = [
    "P", "rho0", "rho_pi", "eta_max",
    "l1_0", "l2_0", "l1_pi", "l2_pi",
    "T1_0", "T2_0", "T1_pi", "T2_pi",
    "l2_min", "volume", "contact_angle", "contact_length", "wrinkled_from",
]  # fmt: skip

STATES = "states.npz"
STATES_PART = "states.part"

#: what reading a damaged ``.npz`` can raise
UNREADABLE = (OSError, ValueError, EOFError, KeyError, zlib.error, zipfile.BadZipFile)

_RECORD_MAGIC = b"FTS2"
_RECORD_HEAD = struct.Struct("<4sQI")  # magic, payload length, CRC-32 of the payload


@runtime_checkable
class State(Protocol):
    """One converged state of a path, as either solver reports it."""

    step: int
    P: float
    requested: bool

    def row(self) -> dict:
        """The ``path.csv`` row: at least :data:`PATH_COLUMNS`."""

    def fields(self) -> dict:
        """1-D arrays on the meridian points: at least :data:`FIELD_NAMES`, ``theta`` first."""


@runtime_checkable
class PathResult(Protocol):
    """A traced path: its states in path order, its events and how it ended."""

    states: Sequence[State]
    events: list[dict]
    completed: bool
    reason: str
    scene: Any


class NotOnPath(LookupError):
    """No state of a path is at the asked ``P`` or ``rho(0)`` (the message says what there is)."""


def state_at(states: Sequence, *, P: float | None = None, rho0: float | None = None,
             rtol: float = 1e-9):
    """The state of a path at pressure ``P`` or outer-equator radius ``rho0``.

    Parameters
    ----------
    states : sequence of State
        A path's states (``result.states``) in path order.
    P, rho0 : float
        Exactly one: the value looked for. A requested state (``output.at_P``,
        ``output.at_rho0``) is landed on it exactly; any other state matches when its value
        is within ``rtol`` (relative, at least absolute for values below 1).
    rtol : float
        The match tolerance.

    Returns
    -------
    State
        The first state (in path order) at that value, a requested one if there is one: on a
        path through a limit point a pressure can be met more than once.

    Raises
    ------
    NotOnPath
        When no state is at that value: the message names the path's range and the scene key
        that lands a state there.
    """
    if (P is None) == (rho0 is None):
        raise TypeError("give exactly one of P= or rho0=")
    name, target = ("P", float(P)) if P is not None else ("rho0", float(rho0))

    def value(state):
        return float(state.P) if name == "P" else float(state.row()["rho0"])

    tol = rtol * max(1.0, abs(target))
    hits = [s for s in states if abs(value(s) - target) <= tol]
    if hits:
        return next((s for s in hits if s.requested), hits[0])
    key = "output.at_P" if name == "P" else "output.at_rho0"
    if not states:
        raise NotOnPath(f"no state at {name} = {target:g}: the path has no states")
    values = [value(s) for s in states]
    nearest = min(states, key=lambda s: abs(value(s) - target))
    raise NotOnPath(f"no state at {name} = {target:g} on this path (its states span {name} = "
                    f"{min(values):.6g} ... {max(values):.6g}; the nearest is step {nearest.step} at "
                    f"{name} = {value(nearest):.6g}); add {target:g} to {key} to land one there")


def missing_columns(row: dict) -> list[str]:
    """The required ``path.csv`` columns that ``row`` lacks (empty when it meets the contract)."""
    return [c for c in PATH_COLUMNS if c not in row]


@dataclass(frozen=True)
class StateRecord:
    """One state as plain data (read back from a folder, or taken from a solver state).

    Attributes
    ----------
    step : int
        Position along the path (0 = undeformed).
    P : float
        Pressure.
    requested : bool
        Landed on an ``output.at_P`` / ``output.at_rho0`` value (or an event state).
    fields : dict of str to ndarray
        1-D arrays on the meridian points, ``theta`` first (theta, rho, eta, lam1, lam2, T1, T2,
        sigma_n and any extras).
    row : dict of str to float
        The state's ``path.csv`` row (may be empty when it is not known).
    """

    step: int
    P: float
    requested: bool
    fields: dict[str, np.ndarray]
    row: dict[str, float] = field(default_factory=dict)


def field_array(values) -> np.ndarray:
    """A state field as saved: integer arrays (codes) stay integer, everything else is float."""
    a = np.asarray(values)
    return a if np.issubdtype(a.dtype, np.integer) else a.astype(float)


def _theta_first(fields: dict) -> dict:
    if "theta" in fields:
        return {"theta": fields["theta"], **{k: v for k, v in fields.items() if k != "theta"}}
    return fields


# --------------------------------------------------------------------------------------------
# records (states.part)
# --------------------------------------------------------------------------------------------


def encode_record(step: int, P: float, fields: dict) -> bytes:
    """One saved state as a record: head, JSON index of the arrays, their raw bytes.

    The head is the magic ``FTS2``, the payload length and its CRC-32, so a record torn by a
    kill or changed afterwards is recognised by :func:`read_records`.
    """
    arrays = {k: np.ascontiguousarray(v) for k, v in fields.items()}
    index = {"step": int(step), "P": float(P),
             "fields": [[k, a.dtype.str, list(a.shape)] for k, a in arrays.items()]}
    meta = json.dumps(index, separators=(",", ":")).encode("utf-8")
    payload = b"".join([struct.pack("<I", len(meta)), meta, *(a.tobytes() for a in arrays.values())])
    return _RECORD_HEAD.pack(_RECORD_MAGIC, len(payload), zlib.crc32(payload)) + payload


def _decode_record(payload: bytes) -> dict:
    (n_meta,) = struct.unpack_from("<I", payload, 0)
    index = json.loads(payload[4:4 + n_meta].decode("utf-8"))
    rec = {"step": int(index["step"]), "P": float(index["P"])}
    pos = 4 + n_meta
    for name, dtype, shape in index["fields"]:
        dt = np.dtype(dtype)
        count = int(np.prod(shape)) if shape else 1
        size = count * dt.itemsize
        if pos + size > len(payload):
            raise ValueError(f"field {name!r} runs past the record")
        rec[name] = np.frombuffer(payload, dt, count, pos).reshape(shape).copy()
        pos += size
    return rec


def read_records(path: str | Path) -> tuple[list[dict], int]:
    """The whole records of a ``states.part`` file and the byte length they span.

    Each record is a dict with ``step``, ``P`` and the state's fields. A torn or corrupt record
    ends the list (what follows it is not trusted); a missing file has no records.
    """
    path = Path(path)
    records, end = [], 0
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], 0
    while end + _RECORD_HEAD.size <= len(data):
        magic, size, crc = _RECORD_HEAD.unpack_from(data, end)
        start = end + _RECORD_HEAD.size
        payload = data[start:start + size]
        if magic != _RECORD_MAGIC or len(payload) != size or zlib.crc32(payload) != crc:
            log.warning("%s: record at byte %d is damaged; the %d records before it are kept",
                        path, end, len(records))
            break
        try:
            rec = _decode_record(payload)
        except (ValueError, KeyError, TypeError, struct.error) as exc:
            log.warning("%s: record at byte %d is unreadable (%s)", path, end, exc)
            break
        records.append(rec)
        end = start + size
    return records, end


# --------------------------------------------------------------------------------------------
# the stacked layout (states.npz)
# --------------------------------------------------------------------------------------------


def stack(records: list[dict]) -> dict[str, np.ndarray]:
    """The ``states.npz`` layout of a list of state records (in the given order)."""
    arrays: dict[str, np.ndarray] = {
        "step": np.asarray([r["step"] for r in records], dtype=int),
        "P": np.asarray([r["P"] for r in records], dtype=float),
    }
    names: list[str] = []
    for r in records:
        names += [k for k in r if k not in ("step", "P") and k not in names]
    for name in names:
        have = [r for r in records if name in r]
        stacked = [r[name] for r in have]
        if name == "theta" and len(have) == len(records) and all(
                np.array_equal(stacked[0], t) for t in stacked):
            arrays["theta"] = stacked[0]
            continue
        if len(have) == len(records) and len({a.shape for a in stacked}) == 1:
            arrays[name] = np.stack(stacked)
        else:  # ragged (e.g. different point counts): one array per state
            for r, a in zip(have, stacked, strict=True):
                arrays[f"{name}_{r['step']}"] = a
    return arrays


def unstack(arrays: dict[str, np.ndarray]) -> list[dict]:
    """The states of the stacked layout as one dict per state (``step``, ``P``, fields).

    Fields keep their dtype (integer codes stay integer, the rest float) and ``theta`` comes
    first; arrays of any other shape are skipped.
    """
    arrays = dict(arrays)
    steps = [int(s) for s in np.atleast_1d(arrays.pop("step", np.zeros(0, int)))]
    pressures = [float(p) for p in np.atleast_1d(arrays.pop("P", np.zeros(0)))]
    n = len(steps)
    records = [{"step": s, "P": p} for s, p in zip(steps, pressures, strict=True)]
    index = {s: i for i, s in enumerate(steps)}
    for name, a in arrays.items():
        base, _, suffix = name.rpartition("_")
        if a.ndim == 2 and a.shape[0] == n:
            for i in range(n):
                records[i][name] = field_array(a[i])
        elif a.ndim == 1 and base and suffix.isdigit() and int(suffix) in index:
            records[index[int(suffix)]][base] = field_array(a)
        elif a.ndim == 1:  # shared by every state (theta)
            for rec in records:
                rec[name] = field_array(a)
        else:
            log.debug("states: array %r of shape %s skipped", name, a.shape)
    return [{"step": r["step"], "P": r["P"], **_theta_first(_fields(r))} for r in records]


def _fields(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("step", "P")}


def encode_states_npz(records: list[dict]) -> bytes:
    """``states.npz`` (compressed) of a list of state records, as bytes to write."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **(stack(records) if records else
                                {"step": np.zeros(0, int), "P": np.zeros(0)}))
    return buf.getvalue()


def read_npz_records(path: str | Path) -> list[dict]:
    """The states of a ``states.npz`` as one dict per state (``step``, ``P``, fields)."""
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    return unstack(arrays)


def read_state_records(folder: str | Path) -> list[dict]:
    """Every saved state of an output folder, one dict each, sorted by step.

    Reads ``states.npz`` and, for a run that is still going or was killed, the records of
    ``states.part`` (which win for the same step). An unreadable ``states.npz`` is skipped
    with a warning.
    """
    folder = Path(folder)
    by_step: dict[int, dict] = {}
    npz = folder / STATES
    if npz.is_file():
        try:
            for rec in read_npz_records(npz):
                by_step[rec["step"]] = rec
        except UNREADABLE as exc:
            log.warning("%s is unreadable (%s): its states are not used", npz, exc)
    for rec in read_records(folder / STATES_PART)[0]:
        by_step[rec["step"]] = rec
    return [by_step[s] for s in sorted(by_step)]


def _require_states(folder: Path) -> None:
    if not (folder / STATES).is_file() and not (folder / STATES_PART).is_file():
        raise InputError(f"{folder}: no {STATES} (is this an output folder of solve/shoot?)")


def read_states(folder: str | Path) -> dict[str, np.ndarray]:
    """The saved states of an output folder in the stacked ``states.npz`` layout.

    ``step`` and ``P`` (one entry per state), ``theta`` (shared) and one 2-D array per field
    (a row per state; ``<field>_<step>`` 1-D arrays when the states differ in point count).
    Reads ``states.npz`` and the records of ``states.part`` (see :func:`read_state_records`).

    Raises
    ------
    InputError
        When the folder has neither file.
    """
    folder = Path(folder)
    _require_states(folder)
    return stack(read_state_records(folder))


def read_path_rows(path_csv: str | Path) -> list[dict]:
    """The rows of a ``path.csv``, in file order: numbers as floats, any other text as text."""
    rows = []
    with open(path_csv, newline="", encoding="utf-8") as fh:
        for raw in csv.DictReader(fh):
            row = {}
            for key, text in raw.items():
                try:
                    row[key] = float(text)
                except (TypeError, ValueError):
                    row[key] = text
            rows.append(row)
    return rows


def load_states(out_dir: str | Path) -> list[StateRecord]:
    """The states saved in an output folder, each joined with its ``path.csv`` row.

    Parameters
    ----------
    out_dir : path-like
        A folder written by ``fem-torus solve`` / ``shoot``.

    Returns
    -------
    list of StateRecord
        In path order; ``requested`` and ``row`` come from ``path.csv`` (False / empty when the
        step is not in it; the row holds its numeric columns).

    Raises
    ------
    InputError
        When the folder has no saved states (``states.npz`` or ``states.part``).
    """
    out = Path(out_dir)
    _require_states(out)
    rows: dict[int, dict] = {}
    if (out / "path.csv").is_file():
        for raw in read_path_rows(out / "path.csv"):
            row = {k: v for k, v in raw.items() if isinstance(v, float)}
            if "step" in row:
                rows[int(row["step"])] = row
    records = []
    for rec in read_state_records(out):
        row = rows.get(rec["step"], {})
        records.append(StateRecord(rec["step"], rec["P"], bool(row.get("requested", 0.0)),
                                   _fields(rec), row))
    return records
