"""Writing a path to disk as it is traced: ``path.csv``, ``events.csv``, ``states.npz``, ``scene.toml``.

Both solvers hand their results to :class:`PathWriter` through the same small protocol, so the
files are the same whichever solver made them (``interfaces`` names the columns):

* a **state** has ``step`` (int), ``P`` (float), ``requested`` (bool), ``row()`` -> dict with at
  least :data:`PATH_COLUMNS` (extra columns are kept, after the required ones) and
  ``fields()`` -> dict of 1-D arrays on the state's meridian points, at least
  :data:`FIELD_NAMES` (``theta`` first);
* an **event** is a dict with the keys :data:`EVENT_COLUMNS`.

The writer adds the tension-field check of :mod:`fem_torus.wrinkling` to every state, so neither
solver has to: the ``path.csv`` columns ``n_wrinkled, n_slack, wrinkle_margin_min`` (with
``wrinkle_theta, wrinkle_l1, wrinkle_l2``, the point of smallest margin) and the saved fields
``wrinkle, wrinkle_margin`` (plus ``wrinkle_q, wrinkle_margin_q, wrinkle_e, wrinkle_margin_e``
for FE states with quadrature-point stretches).

Each row is flushed as soon as it is written, so a run that is killed leaves a valid CSV with
every state it had converged; ``states.npz`` is replaced atomically. A state that can restart
its solver (a ``checkpoint()`` method returning a dict of arrays, or None) is also kept, the latest one,
in ``checkpoint.npz``; ``PathWriter(..., resume=True)`` reopens a folder at that state so that
a stopped or killed path can be continued (``fem-torus solve SCENE --resume``).
"""

from __future__ import annotations

import csv
import logging
import math
import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .wrinkling import annotate

log = logging.getLogger(__name__)

__all__ = ["PATH_COLUMNS", "EVENT_COLUMNS", "FIELD_NAMES", "PathWriter", "prepare_out_dir",
           "read_checkpoint"]

CHECKPOINT = "checkpoint.npz"

PATH_COLUMNS = [
    "step", "P", "rho0", "rho_pi", "eta_max",
    "l1_0", "l2_0", "l1_pi", "l2_pi",
    "T1_0", "T2_0", "T1_pi", "T2_pi",
    "T1_min", "T2_min", "l2_min",
    "contact_angle", "contact_length", "requested",
]  # fmt: skip
EVENT_COLUMNS = ["kind", "P", "rho0", "theta", "detail"]
FIELD_NAMES = ["theta", "rho", "eta", "lam1", "lam2", "T1", "T2", "sigma_n"]


def prepare_out_dir(out_dir: str | Path) -> Path:
    """Create ``out_dir`` (and parents) and check that it is writable, or raise InputError."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InputError(f"--out: cannot write to {out} ({exc.strerror or exc})") from None
    return out


def _fmt(value) -> str:
    if isinstance(value, bool | np.bool_):
        return str(int(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"non-finite value {value!r} in a converged state")
        return repr(value)
    return str(value)


def _field_array(values) -> np.ndarray:
    """A state field as saved: integer arrays (codes) stay integer, everything else is float."""
    a = np.asarray(values)
    return a if np.issubdtype(a.dtype, np.integer) else a.astype(float)


class PathWriter:
    """Write a path's files into ``out_dir`` while the path is traced.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created).
    scene : Scene
        The resolved scene; written as ``scene.toml``.
    save : {"requested", "all"}
        Which states go into ``states.npz``.
    solver : str
        Name of the solver, kept in the checkpoint (a resume must use the same one).
    resume : bool
        Reopen an existing folder at its checkpoint: rows and saved states after the checkpoint's
        step and ``stopped`` events are dropped, everything else is kept and appended to.
    """

    def __init__(self, out_dir, scene, save: str = "requested", solver: str = "",
                 resume: bool = False):
        from .scene import scene_to_toml

        self.out = prepare_out_dir(out_dir)
        (self.out / "scene.toml").write_text(scene_to_toml(scene), encoding="utf-8")
        self.save = save
        self.solver = solver
        # the tension-field check (wrinkling.py) runs on every state, whichever solver made it
        self._C2 = scene.material.C2
        self._fe_order = scene.fe.order
        self._columns: list[str] | None = None
        self._saved: list[dict] = []
        self._saved_steps: list[int] = []
        self._saved_P: list[float] = []
        kept_rows, kept_events = [], []
        if resume:
            step = int(read_checkpoint(self.out, solver)["_step"])
            kept_rows, kept_events = self._reload(step)
        self._path_file = open(self.out / "path.csv", "w", newline="", encoding="utf-8")
        if kept_rows:
            self._columns = kept_rows[0]
            self._path_file.write("\n".join(",".join(r) for r in kept_rows) + "\n")
            self._path_file.flush()
        self._events_file = open(self.out / "events.csv", "w", newline="", encoding="utf-8")
        self._events = csv.writer(self._events_file, lineterminator="\n")
        self._events.writerow(EVENT_COLUMNS)
        self._events.writerows(kept_events)
        self._events_file.flush()

    def _reload(self, step: int) -> tuple[list[list[str]], list[list[str]]]:
        """Read back what a previous run wrote, up to and including ``step``."""
        with open(self.out / "path.csv", newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        kept = rows[:1] + [r for r in rows[1:] if len(r) == len(rows[0]) and int(r[0]) <= step]
        with open(self.out / "events.csv", newline="", encoding="utf-8") as fh:
            events = [e for e in list(csv.reader(fh))[1:] if e and e[0] != "stopped"]
        states = self.out / "states.npz"
        if states.exists():
            with np.load(states) as data:
                arrays = {k: data[k] for k in data.files}
            for i, s in enumerate(arrays.get("step", [])):
                if s > step:
                    continue
                fields = {}
                for name, a in arrays.items():
                    if name in ("step", "P"):
                        continue
                    fields[name] = a if (name == "theta" and a.ndim == 1) else a[i]
                self._saved.append(fields)
                self._saved_steps.append(int(s))
                self._saved_P.append(float(arrays["P"][i]))
        return (kept if len(kept) > 1 else []), events

    # -- states -------------------------------------------------------------------------------
    def add_state(self, state) -> None:
        """Append one converged state to ``path.csv`` (and to ``states.npz`` if it is saved)."""
        fields = state.fields()
        check = annotate(fields, self._C2, order=self._fe_order)
        row = {**state.row(), **check.row()}
        missing = [c for c in PATH_COLUMNS if c not in row]
        if missing:
            raise KeyError(f"state row lacks required columns {missing}")
        if self._columns is None:
            self._columns = PATH_COLUMNS + [c for c in row if c not in PATH_COLUMNS]
            self._path_file.write(",".join(self._columns) + "\n")
        line = ",".join(_fmt(row.get(c, "")) for c in self._columns)
        self._path_file.write(line + "\n")
        self._path_file.flush()
        if self.save == "all" or bool(state.requested):
            self._saved.append({k: _field_array(v) for k, v in {**fields, **check.fields()}.items()})
            self._saved_steps.append(int(state.step))
            self._saved_P.append(float(state.P))
            self._write_states()
        if hasattr(state, "checkpoint"):
            self._write_checkpoint(state)

    def _write_checkpoint(self, state) -> None:
        try:
            ckpt = state.checkpoint()
        except ValueError:  # a state the solver cannot restart from (e.g. its step 0)
            ckpt = None
        if ckpt is None:
            return
        data = {k: np.asarray(v) for k, v in ckpt.items()}
        data["_step"] = np.asarray(int(state.step))
        data["_solver"] = np.asarray(self.solver)
        tmp = self.out / "checkpoint.tmp.npz"
        np.savez(tmp, **data)
        os.replace(tmp, self.out / CHECKPOINT)

    def add_event(self, event: dict) -> None:
        """Append one event (a dict with :data:`EVENT_COLUMNS`) to ``events.csv``."""
        self._events.writerow([_fmt(event.get(c, "")) if event.get(c) is not None else ""
                               for c in EVENT_COLUMNS])
        self._events_file.flush()

    def _write_states(self) -> None:
        arrays: dict[str, np.ndarray] = {
            "step": np.asarray(self._saved_steps, dtype=int),
            "P": np.asarray(self._saved_P, dtype=float),
        }
        names = list(self._saved[0])
        for name in names:
            stacked = [s[name] for s in self._saved]
            if name == "theta" and all(np.array_equal(stacked[0], t) for t in stacked):
                arrays["theta"] = stacked[0]
                continue
            if len({a.shape for a in stacked}) == 1:
                arrays[name] = np.stack(stacked)
            else:  # ragged (e.g. different point counts): one array per state
                for step, a in zip(self._saved_steps, stacked, strict=True):
                    arrays[f"{name}_{step}"] = a
        tmp = self.out / "states.tmp.npz"
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, self.out / "states.npz")

    def close(self) -> None:
        """Close the CSV files (writing an empty ``states.npz`` if no state was saved)."""
        if not self._saved:
            np.savez_compressed(self.out / "states.npz", step=np.zeros(0, int), P=np.zeros(0))
        if self._columns is None:
            self._path_file.write(",".join(PATH_COLUMNS) + "\n")
        self._path_file.close()
        self._events_file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def read_checkpoint(out_dir: str | Path, solver: str = "") -> dict:
    """The latest checkpoint in ``out_dir`` as a dict of arrays (``_step``, ``_solver`` added).

    Raises
    ------
    InputError
        If there is none, it is unreadable, or it was written by another solver.
    """
    path = Path(out_dir) / CHECKPOINT
    if not path.exists():
        raise InputError(f"--resume: no {CHECKPOINT} in {out_dir} (nothing to resume)")
    try:
        with np.load(path) as data:
            ckpt = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"--resume: {path} is unreadable ({exc})") from None
    if solver and str(ckpt.get("_solver", "")) != solver:
        raise InputError(f"--resume: {path} was written by '{ckpt.get('_solver')}', not '{solver}'")
    return ckpt
