"""The results contract: what a path result is, and the one codec of its files.

Both solvers -- :mod:`fem_torus.fe` and :mod:`shooting_ref` -- hand their converged states to
the result stage (:mod:`fem_torus.pipeline`), which completes them; what comes out is the one
result type of this module, and the writer (:mod:`fem_torus.output`), the comparison, the
exporters, the plots and the sweeps read nothing else:

* :data:`PATH_COLUMNS` -- the required ``path.csv`` columns, in their order (extra columns are
  kept after them); :data:`EVENT_COLUMNS` -- the ``events.csv`` columns; :data:`FIELD_NAMES` --
  the meridian fields every saved state has (``theta`` first); :data:`COMPARED` -- the
  ``path.csv`` quantities compared between the solvers at every requested state.
* :class:`State` -- what a solver reports (``step``, ``P``, ``requested``, ``row()``,
  ``fields()``); :class:`PathState` -- a complete, read-only state (its row in the file's
  column order with the values the file gives back, its fields, its checkpoint or None);
  :class:`PathResult` -- ``states``, ``events``, ``completed``, ``reason``, ``scene``,
  ``stats``, with ``rows()`` and ``at(P=)`` / ``at(rho0=)``.
* :func:`read_folder` -- an output folder read back as a :class:`PathResult`: the one parser of
  ``path.csv``, ``events.csv`` and ``scene.toml``. :func:`format_field` writes a value and
  :func:`typed` reads it back (ints, exact floats, text, None for an empty field), so
  ``result.rows() == read_folder(out).rows()`` for a run written to ``out``.
* The states file. Saved states are written as **records** (:func:`encode_record`), appended
  to ``states.part`` while a run goes and read back by :func:`read_records`; when the run ends
  they are stacked into ``states.npz`` (:func:`encode_states_npz`). :func:`read_states` reads
  a folder's states in the stacked layout and :func:`unstack` turns it back into one dict per
  state.
* :func:`state_at` -- the state of a path at a given ``P`` or ``rho(0)`` (what
  ``result.at(P=2.0)`` returns).

``shooting_ref`` computes nothing with ``fem_torus`` (it is the independent reference): its
states build their own rows, and it uses this contract and the result stage only to hand
them out. Every file and column is described in ``docs/outputs.md``.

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
import math
import os
import stat
import struct
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .errors import InputError

log = logging.getLogger(__name__)

__all__ = [
    "PATH_COLUMNS", "EVENT_COLUMNS", "FIELD_NAMES", "COMPARED", "COMPARED_SLOPES", "EMPTY_WHEN_TAUT",
    "State", "PathState", "PathResult", "missing_columns", "read_folder",
    "format_field", "typed", "row_value", "event_record", "read_table", "record_fields",
    "special_file",
    "encode_record", "read_records", "encode_states_npz", "read_npz_records", "stack", "unstack",
    "read_state_records", "read_states",
    "state_at", "NotOnPath", "STATES", "STATES_PART", "UNREADABLE", "ModeSet", "MODE_FAMILIES",
    "RIGID_COSINE", "rigid_motions", "rigid_flags", "elastic_omega2", "TRACK_COUNT",
    "lowest_elastic_omega2", "instability_detail",
]  # fmt: skip

#: the events whose states are compared too (each kind paired in path order), and estimated
#: with the requested states (fe.accuracy)
COMPARED_EVENTS = ("wrinkling_onset", "limit_point", "pressure_maximum", "pressure_minimum",
                   "contact_lost", "contact_made", "chain_limit", "instability")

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
#: what ``fem-torus compare`` compares besides: the pressure-volume slope from each solver's
#: tangent and, under gas control, the amount of gas
COMPARED_SLOPES = ["dP_dV", "m"]

STATES = "states.npz"
STATES_PART = "states.part"

#: what reading a damaged ``.npz`` can raise
UNREADABLE = (OSError, ValueError, EOFError, KeyError, zlib.error, zipfile.BadZipFile)

_RECORD_MAGIC = b"FTS2"
_RECORD_HEAD = struct.Struct("<4sQI")  # magic, payload length, CRC-32 of the payload


#: the two families of modes about the plane eta = 0 (``modes.csv`` column ``family``)
MODE_FAMILIES = ("symmetric", "antisymmetric")


@dataclass(frozen=True)
class ModeSet:
    """The lowest small-vibration modes of one state for one wavenumber and family.

    Both solvers return these (:func:`fem_torus.fe.modes`, :func:`shooting_ref.modes`); the
    displacement is ``u = (u_r cos n phi, u_phi sin n phi, u_z cos n phi)`` about the
    axisymmetric state (for n = 0, u_phi constant in phi: a torsion), on the upper half
    theta in [0, pi] (the family gives the lower half:
    ``symmetric`` has u_r, u_phi even and u_z odd about eta = 0, ``antisymmetric`` the
    opposite). Frequencies are in units of sqrt(C1 / (rho_m R^2)).

    Attributes
    ----------
    n : int
        Circumferential wavenumber (0, 1, 2, ...).
    family : str
        "symmetric" or "antisymmetric".
    omega2 : ndarray
        The lowest eigenvalues omega^2, ascending (negative where the state is unstable).
    theta : ndarray
        Material coordinates of the shape samples, [0, pi].
    shapes : ndarray
        ``(len(omega2), 3, len(theta))``: u_r, u_phi, u_z of each mode (largest |u| = 1).
    """

    n: int
    family: str
    omega2: np.ndarray
    theta: np.ndarray
    shapes: np.ndarray


#: a mode whose shape has this cosine (area-weighted) with a rigid motion is that motion
RIGID_COSINE = 1.0 - 1e-6


def rigid_motions(n: int, family: str, theta, rho, eta) -> list[np.ndarray]:
    """The rigid-body motions of wavenumber ``n`` and ``family`` on a state's meridian
    ``(rho, eta)(theta)``, as ``(3, len(theta))`` fields u_r, u_phi, u_z.

    n = 0: the rotation about the axis u_phi = rho (symmetric) and the axial translation
    u_z = 1 (antisymmetric); n = 1: the lateral translation e_x, u_r = 1, u_phi = -1
    (symmetric) and the tilt e_y x x, u_r = eta, u_phi = -eta, u_z = -rho (antisymmetric).
    """
    one, zero = np.ones_like(theta), np.zeros_like(theta)
    if n == 0:
        return [np.stack([zero, rho, zero])] if family == "symmetric" else [np.stack([zero, zero, one])]
    if n == 1:
        return ([np.stack([one, -one, zero])] if family == "symmetric"
                else [np.stack([eta, -eta, -rho])])
    return []


def rigid_flags(s: ModeSet, fields: dict, r: float) -> np.ndarray:
    """Which modes of ``s`` are rigid-body modes: those whose shape is a rigid motion
    (:func:`rigid_motions` on the state's ``fields``) to a cosine of :data:`RIGID_COSINE` in
    the mass inner product int u . v dA0 (dA0 = r (1 + r cos theta) dtheta)."""
    theta = np.asarray(s.theta, dtype=float)
    rho = np.interp(theta, fields["theta"], fields["rho"])
    eta = np.interp(theta, fields["theta"], fields["eta"])
    weight = np.gradient(theta) * r * (1.0 + r * np.cos(theta))

    def dot(a, b):
        return float(np.sum(weight * np.sum(a * b, axis=0)))

    motions = rigid_motions(int(s.n), s.family, theta, rho, eta)
    return np.array([any(abs(dot(shape, m)) >= RIGID_COSINE * math.sqrt(dot(shape, shape)
                                                                       * dot(m, m))
                         for m in motions) for shape in np.asarray(s.shapes)], dtype=bool)


def elastic_omega2(s: ModeSet, fields: dict, r: float) -> np.ndarray:
    """The omega^2 of ``s`` without its rigid-body modes (:func:`rigid_flags`)."""
    return np.asarray(s.omega2, dtype=float)[~rigid_flags(s, fields, r)]


#: the modes each solver computes per wavenumber and family to follow them along a path
#: (``modes.track``): at most one rigid-body mode, and the lowest elastic one
TRACK_COUNT = 2


def lowest_elastic_omega2(s: ModeSet, fields: dict, r: float) -> float:
    """The lowest omega^2 of ``s`` that is not a rigid-body mode (what ``modes.track``
    follows); NaN when every mode of ``s`` is rigid."""
    w = elastic_omega2(s, fields, r)
    return float(np.min(w)) if w.size else math.nan


def instability_detail(n: int, family: str) -> str:
    """The ``detail`` of an ``instability`` event (both solvers write the same)."""
    shape = "an axisymmetric" if n == 0 else "a non-axisymmetric"
    return (f"n = {n}, {family}: the lowest elastic omega^2 crosses zero (stiffness lost to "
            f"{shape} mode)")



@runtime_checkable
class State(Protocol):
    """One converged state of a path, as either solver reports it to the result stage."""

    step: int
    P: float
    requested: bool

    def row(self) -> dict:
        """The ``path.csv`` row: at least :data:`PATH_COLUMNS`."""

    def fields(self) -> dict:
        """1-D arrays on the meridian points: at least :data:`FIELD_NAMES`, ``theta`` first."""


def _frozen_fields(fields) -> MappingProxyType:
    """Read-only copies of the fields (codes stay integer, the rest float), ``theta`` first."""
    arrays = {}
    for name, values in _theta_first(dict(fields)).items():
        a = np.asarray(values)
        a = a.copy() if np.issubdtype(a.dtype, np.integer) else a.astype(float)  # one copy
        a.flags.writeable = False
        arrays[name] = a
    return MappingProxyType(arrays)


class PathState:
    """One complete state of a path: what the API, the files and every consumer see.

    Made once (by the result stage, :mod:`fem_torus.pipeline`, from a solver's state, or by
    :func:`read_folder` from an output folder) and never changed: its row and fields are
    read-only, and a copy is handed out by :meth:`row` and :meth:`fields`.

    Attributes
    ----------
    step : int
        Position along the path (0 = undeformed, P = 0).
    P : float
        Pressure.
    requested : bool
        Landed on an ``output.at_P`` / ``output.at_rho0`` value (or an event state).
    kind : str
        What placed the state ("step", "at_P", "limit_point", ...; "" when read from a folder).
    checkpoint : object or None
        The solver's continuation state at this point (``to_arrays()`` gives what
        ``checkpoint.npz`` holds); None for every state that is not an accepted continuation
        point -- in both solvers.
    solution : object or None
        The solver's own state (the FE unknowns ``u``, the shooting vector ``Z``); None when
        read from a folder.

    Notes
    -----
    Row values are ``int``, ``float``, ``str`` or None (an empty ``path.csv`` field), exactly
    what :func:`read_folder` reads back from the written digits.
    """

    __slots__ = ("step", "P", "requested", "kind", "checkpoint", "solution", "_row", "_fields")

    def __init__(self, row: dict, fields=None, *, kind: str = "", checkpoint=None,
                 solution=None):
        row = MappingProxyType(dict(row))
        set_ = object.__setattr__
        set_(self, "_row", row)
        set_(self, "_fields", _frozen_fields(fields or {}))
        set_(self, "step", int(row["step"]))
        set_(self, "P", float(row["P"]))
        set_(self, "requested", bool(row["requested"]))
        set_(self, "kind", str(kind))
        set_(self, "checkpoint", checkpoint)
        set_(self, "solution", solution)

    def __setattr__(self, name, value):
        raise AttributeError(f"a PathState is read-only (cannot set {name!r})")

    def __repr__(self) -> str:
        return (f"PathState(step={self.step}, P={self.P!r}, rho0={self._row.get('rho0')!r}, "
                f"requested={self.requested}, saved={self.saved})")

    def row(self) -> dict:
        """The ``path.csv`` row (a new dict, columns in the file's order)."""
        return dict(self._row)

    def fields(self) -> dict:
        """The saved fields (read-only 1-D arrays, ``theta`` first); empty when not saved."""
        return dict(self._fields)

    def __getitem__(self, column: str):
        return self._row[column]

    @property
    def saved(self) -> bool:
        """Whether the state has its meridian fields (``states.npz`` holds them)."""
        return bool(self._fields)


@dataclass
class PathResult:
    """A traced path, as both solvers return it and :func:`read_folder` reads it back.

    Attributes
    ----------
    states : list of PathState
        In path order.
    events : list of dict
        ``kind, P, rho0, theta, detail`` (:data:`EVENT_COLUMNS`), exactly the rows of
        ``events.csv`` (numbers as floats, empty fields as None).
    completed : bool
        The path reached its end.
    reason : str
        Why it stopped early ("" when completed).
    scene : Scene
        The resolved scene.
    stats : dict
        The work of the trace (solver-specific counts and seconds; empty when read back).
    notes : list of str
        Remarks on the trace (the shooting reference's start, switches).
    """

    states: list = field(default_factory=list)
    events: list = field(default_factory=list)
    completed: bool = False
    reason: str = ""
    scene: Any = None
    stats: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    def rows(self) -> list[dict]:
        """The ``path.csv`` rows of all states, in path order."""
        return [s.row() for s in self.states]

    def column(self, name: str) -> np.ndarray:
        """One ``path.csv`` column over all states (None as NaN)."""
        return np.array([math.nan if s[name] is None else s[name] for s in self.states],
                        dtype=float)

    def at(self, P: float | None = None, rho0: float | None = None, V: float | None = None,
           m: float | None = None) -> PathState:
        """The state at pressure ``P``, outer-equator radius ``rho0``, volume ``V`` or amount
        of gas ``m`` (``result.at(P=2.0)``).

        See :func:`state_at` (given this result's scene, so that a suggested
        ``output.at_*`` value is one the scene accepts); raises :class:`NotOnPath` when there is
        none, ValueError for a NaN or infinite value.
        """
        return state_at(self.states, P=P, rho0=rho0, V=V, m=m, scene=self.scene)

    def events_of(self, kind: str) -> list[dict]:
        """The events of one kind, in path order."""
        return [e for e in self.events if e.get("kind") == kind]

    def saved_states(self) -> list[PathState]:
        """The states with fields (what ``states.npz`` holds)."""
        return [s for s in self.states if s.saved]


class NotOnPath(LookupError):
    """No state of a path is at the asked ``P`` or ``rho(0)`` (the message says what there is)."""


def state_at(states: Sequence, *, P: float | None = None, rho0: float | None = None,
             V: float | None = None, m: float | None = None, rtol: float = 1e-9, scene=None):
    """The state of a path at pressure ``P``, outer-equator radius ``rho0``, enclosed volume
    ``V`` or amount of gas ``m`` (gas control).

    Parameters
    ----------
    states : sequence of State
        A path's states (``result.states``) in path order.
    P, rho0, V, m : float
        Exactly one: the value looked for. A requested state (``output.at_P``,
        ``at_rho0``, ``at_V``, ``at_m``) is landed on it exactly; any other state matches when its value
        is within ``rtol`` (relative, at least absolute for values below 1).
    rtol : float
        The match tolerance.
    scene : Scene, optional
        The path's scene: a suggestion to add the value to ``output.at_*`` is made only when
        the scene accepts it (else the message says why not).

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
    ValueError
        When the value looked for (or ``rtol``) is not a finite number: NaN or inf is no
        state's value (an infinite tolerance would match any state).
    """
    asked = [(name, value) for name, value in (("P", P), ("rho0", rho0), ("V", V), ("m", m))
             if value is not None]
    if len(asked) != 1:
        raise TypeError("give exactly one of P=, rho0=, V= or m=")
    name, target = asked[0][0], float(asked[0][1])
    column = {"P": "P", "rho0": "rho0", "V": "volume", "m": "m"}[name]
    if not math.isfinite(target):
        raise ValueError(f"{name} must be a finite number (got {target!r})")
    if not (math.isfinite(rtol) and rtol >= 0):
        raise ValueError(f"rtol must be a finite number >= 0 (got {rtol!r})")

    def value(state):
        if name == "P":
            return float(state.P)
        v = state.row().get(column)
        return math.nan if v is None else float(v)

    tol = rtol * max(1.0, abs(target))
    hits = [s for s in states if abs(value(s) - target) <= tol]
    if hits:
        return next((s for s in hits if s.requested), hits[0])
    key = f"output.at_{name}"
    if not states:
        raise NotOnPath(f"no state at {name} = {target:g}: the path has no states")
    values = [v for v in (value(s) for s in states) if not math.isnan(v)]
    if not values:
        raise NotOnPath(f"no state at {name} = {target:g}: the path's states have no {column} "
                        "(m is a column under load.control = 'gas' only)")
    nearest = min((s for s in states if not math.isnan(value(s))), key=lambda s: abs(value(s) - target))
    where = (f"no state at {name} = {target:g} on this path (its states span {name} = "
             f"{min(values):.6g} ... {max(values):.6g}; the nearest is step {nearest.step} at "
             f"{name} = {value(nearest):.6g})")
    if not min(values) <= target <= max(values):
        raise NotOnPath(f"{where}: the path does not reach {target:g} (only a path that goes on "
                        f"past its end could, and only if {name} rises further)")
    why = _rejected(scene, key, target)
    if why:
        raise NotOnPath(f"{where}; {key} cannot land one there: {why}")
    raise NotOnPath(f"{where}; add {target:g} to {key} to land one there")


def _rejected(scene, key: str, value: float) -> str:
    """Why ``scene`` would not accept ``value`` in the list ``key`` ("" if it would, or with no
    scene to ask)."""
    if scene is None:
        return ""
    from .errors import SceneError

    table, _, name = key.partition(".")
    current = list(getattr(getattr(scene, table), name))
    try:
        scene.replace(**{key: [*current, float(value)]})
    except SceneError as exc:
        return str(exc)
    return ""


def missing_columns(row: dict) -> list[str]:
    """The required ``path.csv`` columns that ``row`` lacks (empty when it meets the contract)."""
    return [c for c in PATH_COLUMNS if c not in row]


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
    return [{"step": r["step"], "P": r["P"], **_theta_first(record_fields(r))} for r in records]


def record_fields(record: dict) -> dict:
    """The fields of a state record (everything but ``step`` and ``P``)."""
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
    ``states.part`` (which win for the same step). An unreadable ``states.npz`` (damaged,
    cut short, not an archive) is skipped with a warning.
    """
    folder = Path(folder)
    by_step: dict[int, dict] = {}
    npz = folder / STATES
    if npz.is_file():
        try:
            for rec in read_npz_records(npz):
                by_step[rec["step"]] = rec
        except UNREADABLE as exc:  # numpy calls any file that is not a zip "pickled data"
            why = (f"{type(exc).__name__}: {exc}" if zipfile.is_zipfile(npz)
                   else "not a zip (.npz) archive")
            log.warning("%s is unreadable, damaged or not a states file (%s): its states are not "
                        "used", npz, why)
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


# --------------------------------------------------------------------------------------------
# the text files: one codec of a field, one reader of a folder
# --------------------------------------------------------------------------------------------


def format_field(value) -> str:
    """A row or event value as it is written: ints as digits, floats as ``repr`` (exact), None
    as an empty field, text as it is.

    Raises
    ------
    ValueError
        For a non-finite float (a converged state has none; an empty field is None).
    """
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_ | int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"non-finite value {value!r} in a converged state")
        return repr(value)
    return str(value)


def typed(text: str):
    """A written field as a value (the inverse of :func:`format_field`): digits as int, a
    number as float, empty as None, anything else as text."""
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def row_value(column: str, value):
    """A solver's row value as the files give it back (:func:`typed` of :func:`format_field`).

    bools and integers become ``int``, floating values ``float``, an empty text None; NaN of a
    column in :data:`EMPTY_WHEN_TAUT` (no wrinkled region) is None.
    """
    if value is None:
        return None
    if isinstance(value, bool | np.bool_ | int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        value = float(value)
        return None if math.isnan(value) and column in EMPTY_WHEN_TAUT else value
    text = str(value)
    return typed(text) if text == "" else text


def event_record(event: dict) -> dict:
    """An event as ``events.csv`` gives it back: :data:`EVENT_COLUMNS`, numbers as floats,
    NaN and empty as None."""
    out = {}
    for column in EVENT_COLUMNS:
        value = event.get(column)
        if column in ("P", "rho0", "theta"):
            value = None if value is None or value == "" else float(value)
            value = None if value is not None and math.isnan(value) else value
        else:
            value = None if value is None or str(value) == "" else str(value)
        out[column] = value
    return out


def read_table(text: str, name: str = "path.csv", text_columns=()) -> tuple[list[str], list[dict]]:
    """The header and the typed rows (:func:`typed`) of the text of ``path.csv`` or
    ``events.csv`` (``name`` is used in the error; ``text_columns`` stay text, empty as None).

    Raises
    ------
    InputError
        When a line has another number of fields than the header (a damaged file).
    """
    lines = list(csv.reader(io.StringIO(text, newline="")))
    if not lines:
        return [], []
    if len(lines) > 1 and not text.endswith("\n") and len(lines[-1]) != len(lines[0]):
        # a row torn by a kill in the middle of its write (the next --resume cuts it off)
        log.warning("%s: the last row is torn (a killed run): it is left out", name)
        lines = lines[:-1]
    header, rows = lines[0], []
    for number, fields in enumerate(lines[1:], start=2):
        if len(fields) != len(header):
            raise InputError(f"{name}: line {number} has {len(fields)} fields, the header "
                             f"{len(header)} (the file is damaged)")
        rows.append({c: (t or None) if c in text_columns else typed(t)
                     for c, t in zip(header, fields, strict=True)})
    return header, rows


_FILE_KINDS = ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO"),
               (stat.S_ISDIR, "a folder"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a device"),
               (stat.S_ISBLK, "a device"))


def special_file(path: Path, follow_links: bool = False) -> str:
    """What ``path`` is when it exists and is not a regular file ("" otherwise, and when it
    cannot be looked at): a writer never writes through a link (``follow_links`` False), and
    no reader or writer blocks on a FIFO."""
    try:
        mode = (os.stat if follow_links else os.lstat)(path).st_mode
    except OSError:
        return ""
    if stat.S_ISREG(mode):
        return ""
    return next((what for test, what in _FILE_KINDS if test(mode)), "not a regular file")


def _read_table(path: Path, text_columns=()) -> tuple[list[str], list[dict]]:
    what = special_file(path, follow_links=True)
    if what:
        raise InputError(f"{path} is {what}, not a file a run wrote")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None
    return read_table(text, str(path), text_columns)


def read_folder(folder: str | Path) -> PathResult:
    """An output folder of ``solve`` / ``shoot`` (or one side of ``compare``) as a PathResult.

    The one reader of a folder's ``path.csv``, ``events.csv``, ``scene.toml`` and saved
    states: rows and events typed by :func:`typed` (ints, floats, text, None for an empty
    field), the saved fields joined to their rows, the resolved scene.

    Parameters
    ----------
    folder : path-like

    Returns
    -------
    PathResult
        ``completed`` is False (``reason`` saying why) when the run stopped (a ``stopped``
        event) or did not finish (``states.part`` is still there); ``stats`` is empty.

    Raises
    ------
    InputError
        When the folder has no ``path.csv`` or ``scene.toml``, or a file is damaged.
    """
    from .scene import load_scene

    folder = Path(folder)
    path_csv = folder / "path.csv"
    for name in ("path.csv", "events.csv", "scene.toml", STATES, STATES_PART):
        what = special_file(folder / name, follow_links=True)
        if what:
            raise InputError(f"{folder / name} is {what}, not a file a run wrote")
    if not path_csv.is_file():
        sides = [s for s in ("fe", "shooting") if (folder / s / "path.csv").is_file()]
        hint = (f" (a compare folder: read its {' or '.join(s + '/' for s in sides)})" if sides
                else " (is this an output folder of solve, shoot or compare?)")
        raise InputError(f"{folder}: no path.csv{hint}")
    if not (folder / "scene.toml").is_file():
        raise InputError(f"{folder}: no scene.toml beside path.csv (the folder is damaged)")
    try:
        scene = load_scene(folder / "scene.toml")
    except InputError as exc:
        raise InputError(f"{folder / 'scene.toml'}: {exc}") from None
    _, rows = _read_table(path_csv)
    records = {rec["step"]: rec for rec in read_state_records(folder)}
    states = []
    for row in rows:
        rec = records.get(row.get("step"))
        states.append(PathState(row, None if rec is None else record_fields(rec)))
    events = []
    if (folder / "events.csv").is_file():
        events = [event_record(e) for e in
                  _read_table(folder / "events.csv", ("kind", "detail"))[1]]
    stops = [e for e in events if e["kind"] == "stopped"]
    completed, reason = True, ""
    if stops:
        completed, reason = False, stops[-1]["detail"] or "stopped"
    elif (folder / STATES_PART).is_file():
        completed, reason = False, (f"the run did not finish ({STATES_PART} remains: a killed "
                                    "run, which --resume continues)")
    return PathResult(states, events, completed, reason, scene)
