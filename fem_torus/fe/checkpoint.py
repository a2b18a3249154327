"""The FE path's continuation state: what restarts the up-leg right after an accepted point.

:class:`Checkpoint` is the one codec of the FE driver's restart data: the path driver
(:mod:`.path`) makes one for every state at an accepted continuation point (the taut start
and the end of every accepted up-leg step), :meth:`Checkpoint.to_arrays` is what
``checkpoint.npz`` holds beside the writer's own keys, and :meth:`Checkpoint.from_arrays`
reads it back (from the file or from the dataclass itself) and checks it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ..errors import InputError

__all__ = ["Checkpoint", "FORMAT"]

#: format of the arrays (format 1, replayed segments, is no longer read)
FORMAT = 2


@dataclass(frozen=True)
class Checkpoint:
    """The FE up-leg at an accepted continuation point.

    Attributes
    ----------
    step : int
        The state's step (the next state is ``step + 1``).
    x, t : ndarray
        The point (unknowns with P last) and its unit tangent along the path.
    active : ndarray of bool or None
        The rim item's path state at the point (the rigid rim's contact set; None without).
    ds : float
        The next step length.
    steps_used : int
        Continuation steps so far (against ``path.max_steps``).
    done_at_P, done_at_rho0, done_at_V, done_at_m : ndarray
        The requested values landed so far (``output.at_P``, ``at_rho0``, ``at_V``,
        ``at_m``).
    done_wrinkling : bool
        The wrinkling onset is behind the point.
    relaxed : bool
        The path goes on with the relaxed (tension-field) energy.
    onset_below_start : bool
        The onset was found on the down-leg (the taut start lies past it): the path is not
        relaxed from it, whatever the scene's ``[path]`` table says on a resume.
    done_chain : bool
        The point is the Gent law's chain-limit stop: nothing follows it.
    P_start, wrinkled_start_P : float
        The taut start's pressure and the pressure up to which the first states are wrinkled
        (``result.stats``).
    elements : int
        The generated mesh's elements (0: a mesh file, or a checkpoint written before the
        field): a resume under ``fe.accuracy`` continues on this mesh.
    """

    step: int
    x: np.ndarray
    t: np.ndarray
    active: np.ndarray | None
    ds: float
    steps_used: int
    done_at_P: np.ndarray
    done_at_rho0: np.ndarray
    done_wrinkling: bool
    relaxed: bool
    P_start: float
    wrinkled_start_P: float
    onset_below_start: bool = False
    done_chain: bool = False
    done_at_V: np.ndarray = field(default_factory=lambda: np.zeros(0))
    done_at_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    elements: int = 0

    @property
    def P(self) -> float:
        return float(self.x[-1])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The checkpoint as named numpy arrays (0-d for scalars; no active set: empty)."""
        out = {"format": np.asarray(FORMAT), "leg": np.asarray(2)}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "active":
                value = np.zeros(0, bool) if value is None else value
            out[f.name] = np.array(value, copy=True)
        return out

    @classmethod
    def from_arrays(cls, arrays) -> Checkpoint:
        """Read a checkpoint from :meth:`to_arrays`' arrays (or return a Checkpoint as it is).

        Raises
        ------
        InputError
            When the arrays are not an FE checkpoint of this format, or hold non-finite
            values.
        """
        if isinstance(arrays, cls):
            return arrays
        try:
            fmt = int(np.asarray(arrays.get("format", 0)))
            if fmt != FORMAT or int(np.asarray(arrays.get("leg", 0))) != 2:
                raise ValueError(f"checkpoint format {fmt}, leg {arrays.get('leg')} (expected "
                                 f"format {FORMAT}, leg 2)")
            optional = ("relaxed", "onset_below_start", "done_chain")  # absent: False
            # (elements absent: 0)
            landed = ("done_at_V", "done_at_m")  # absent: none
            missing = [f.name for f in fields(cls)
                       if f.name not in arrays and f.name not in (*optional, *landed, "elements")]
            if missing:
                raise KeyError(missing[0])
            act = np.array(arrays["active"], dtype=bool).ravel()
            ck = cls(
                step=int(np.asarray(arrays["step"])),
                x=np.array(arrays["x"], dtype=float).ravel(),
                t=np.array(arrays["t"], dtype=float).ravel(),
                active=act if act.size else None,
                ds=float(np.asarray(arrays["ds"])),
                steps_used=int(np.asarray(arrays["steps_used"])),
                done_at_P=np.array(arrays["done_at_P"], dtype=float).ravel(),
                done_at_rho0=np.array(arrays["done_at_rho0"], dtype=float).ravel(),
                done_wrinkling=bool(np.asarray(arrays["done_wrinkling"])),
                P_start=float(np.asarray(arrays["P_start"])),
                wrinkled_start_P=float(np.asarray(arrays["wrinkled_start_P"])),
                **{k: bool(np.asarray(arrays[k])) for k in optional if k in arrays},
                **{k: np.array(arrays[k], dtype=float).ravel() for k in landed if k in arrays},
                elements=int(np.asarray(arrays["elements"])) if "elements" in arrays else 0,
            )
            if not (np.all(np.isfinite(ck.x)) and np.all(np.isfinite(ck.t))
                    and np.isfinite(ck.ds)) or ck.ds <= 0:
                raise ValueError("non-finite or non-positive values")
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise InputError(f"--resume: not an FE checkpoint ({type(exc).__name__}: {exc})") from None
        return ck

    def check(self, system) -> None:
        """Raise InputError unless the checkpoint fits the path system's mesh and rim."""
        n = system.n
        if self.x.size != n + 1:
            raise InputError(f"--resume: the checkpoint has {self.x.size - 1} unknowns, the "
                             f"scene's mesh {n}: fe.order, fe.elements and fe.mesh must stay "
                             "as they were")
        n_active = 0 if self.active is None else self.active.size
        if self.t.size != n + 1 or n_active != system.rim.n_active:
            raise InputError("--resume: the checkpoint does not fit the scene's mesh and rim")
