"""Stability along the FE path (``modes.track``): where an elastic omega^2 crosses zero.

For each wavenumber n of ``modes.n`` and each family, the target's function along the path is
the lowest elastic eigenvalue omega^2 of the state's small vibrations
(:func:`fem_torus.fe.modes`; the rigid-body modes, zeros at every state, are left out
by their shapes, :func:`fem_torus.results.lowest_elastic_omega2`). The continuation driver locates its
roots like any other target (a root-find in arc length between two accepted points, each
trial a converged state): an ``instability`` event (``events.csv``) with the wavenumber and
family in its detail, and a state of kind ``instability``.

For n = 0 and the symmetric family under pressure control the root is the pressure maximum
(the static tangent stiffness is the n = 0 symmetric block of the vibration stiffness, and it is
singular there); under volume or gas control the constraint or the gas stiffness keeps it
positive. A root for n >= 1 is a bifurcation to a non-axisymmetric shape; the path does not
follow the new branch.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

from ..results import MODE_FAMILIES, TRACK_COUNT, instability_detail, lowest_elastic_omega2
from .continuation import Target

__all__ = ["Instability", "instability_targets"]


class _ModeCache:
    """The mode sets of the states last asked for, per wavenumber (one computation serves the
    two families' targets of a state)."""

    def __init__(self, scene, count: int):
        self.scene, self.count = scene, int(count)
        self._sets = weakref.WeakKeyDictionary()

    def sets(self, state, n: int):
        from .vibration import modes

        per_state = self._sets.setdefault(state, {})
        if n not in per_state:
            per_state[n] = {s.family: s for s in modes(state, n=(n,), count=self.count,
                                                       control=self.scene)}
        return per_state[n]


@dataclass
class Instability(Target):
    """The lowest elastic omega^2 of wavenumber ``n`` and ``family`` is zero."""

    n: int = 0
    family: str = "symmetric"
    cache: _ModeCache | None = field(default=None, repr=False)

    kind = "instability"
    state_kind = "instability"
    requested = True
    priority = -1  # (at a pressure maximum the state is the limit point's)

    def f(self, x, system, state=None, tangent=None) -> float:
        s = self.cache.sets(state, self.n)[self.family]
        w = lowest_elastic_omega2(s, state.fields(), float(state.problem.r))
        if math.isnan(w):  # (every computed mode rigid: more are asked for than rigid ones)
            raise ArithmeticError(f"no elastic mode among the {self.cache.count} lowest of n = "
                                  f"{self.n}, {self.family}")
        return w

    def event(self, state) -> dict:
        return {"kind": "instability", "P": state.P, "rho0": state.row()["rho0"], "theta": None,
                "detail": instability_detail(self.n, self.family)}


def instability_targets(scene) -> list[Instability]:
    """The targets of ``modes.track`` (none without it): one per wavenumber and family."""
    if scene.modes is None or not scene.modes.track:
        return []
    spec = scene.modes
    cache = _ModeCache(scene, TRACK_COUNT)
    return [Instability(n=int(n), family=family, cache=cache) for n in spec.n
            for family in MODE_FAMILIES]
