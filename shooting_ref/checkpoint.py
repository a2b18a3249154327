"""The shooting path's continuation state: what restarts the tracer after an accepted point.

:class:`Checkpoint` is the one codec of the tracer's restart data: the tracer
(:mod:`.continuation`) makes one for every accepted path point, :meth:`Checkpoint.to_arrays`
is what ``checkpoint.npz`` holds beside the writer's own keys, and
:meth:`Checkpoint.from_arrays` reads it back (from the file or from the dataclass itself).
What the restored tracer checks it against (the scene's physics and tolerances) is the
tracer's business.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from fem_torus.errors import InputError

__all__ = ["Checkpoint", "VERSION"]

#: format of the arrays (1 replayed up to states inside a step; no longer read)
VERSION = 2

#: fields that older checkpoints of this version may lack, with what they meant then
_OPTIONAL = {"branch": None, "radius": None, "law": None, "relaxed": 0.0,
             "layout_wrinkled": np.zeros(0), "targets_V": np.zeros(0), "targets_m": np.zeros(0)}


@dataclass(frozen=True)
class Checkpoint:
    """The shooting path at an accepted point (arrays and numbers; see the tracer's notes).

    The physics and tolerances it was traced with (``kind, r, C2, law, k, radius, rtol, atol,
    e_max, n_output, nelder_mead``), where the path is (``branch``: the rim item's code,
    ``param``, ``h``, the layouts, the last four points ``history_X`` with their tangents,
    the extrapolation ``exponents``), what is still to come (``targets_P``,
    ``targets_rho0``, ``targets_V``, ``targets_m``: the requested states on the enclosed
    volume and the amount of gas not yet landed on, none in a checkpoint written before
    they existed; ``P_first``), the counters (``steps``, ``n_states``: the next step
    number, ``n_events``) and the work so far (``stats``).
    """

    kind: float
    r: float
    C2: float
    k: float
    rtol: float
    atol: float
    e_max: float
    n_output: float
    nelder_mead: float
    P_first: float
    param: float
    h: float
    steps: float
    n_states: float
    n_events: float
    layout_free: np.ndarray
    layout_contact: np.ndarray
    history_X: np.ndarray
    history_tangent: np.ndarray
    exponents: np.ndarray
    single: float
    targets_P: np.ndarray
    targets_rho0: np.ndarray
    wrinkled: float
    nm_note: float
    stats: dict = field(default_factory=dict)
    branch: float | None = None
    radius: float | None = None
    law: np.ndarray | None = None
    relaxed: float = 0.0
    layout_wrinkled: np.ndarray = field(default_factory=lambda: np.zeros(0))
    targets_V: np.ndarray = field(default_factory=lambda: np.zeros(0))
    targets_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The checkpoint as named numpy arrays (``stats_<name>`` for the work counters)."""
        out = {"version": np.asarray(float(VERSION))}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "stats":
                out.update({f"stats_{k}": np.asarray(float(v)) for k, v in value.items()})
            elif value is not None:
                out[f.name] = np.array(value, dtype=float, copy=True)
        return out

    @classmethod
    def from_arrays(cls, arrays) -> Checkpoint:
        """Read a checkpoint from :meth:`to_arrays`' arrays (a Checkpoint is returned as it is).

        Raises
        ------
        InputError
            When the arrays are not a shooting checkpoint of this version.
        """
        if isinstance(arrays, cls):
            return arrays
        try:
            if int(np.asarray(arrays.get("version", -1))) != VERSION:
                raise InputError("resume: not a shooting checkpoint of this version")
            values = {}
            for f in fields(cls):
                if f.name == "stats":
                    values["stats"] = {k[6:]: int(np.asarray(v)) for k, v in arrays.items()
                                       if k.startswith("stats_")}
                elif f.name in arrays:
                    a = np.array(arrays[f.name], dtype=float)
                    values[f.name] = float(a) if a.ndim == 0 else a
                elif f.name in _OPTIONAL:
                    values[f.name] = _OPTIONAL[f.name]
                else:
                    raise KeyError(f.name)
            return cls(**values)
        except InputError:
            raise
        except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"resume: not a shooting checkpoint ({type(exc).__name__}: "
                             f"{exc})") from None
