"""The result stage: a solver's converged state made complete, once, for every consumer.

Both solvers report each converged state (and each event) to a :class:`ResultStage`; what it
hands on -- to the API's :class:`~fem_torus.results.PathResult`, to the path writer, to the
exporters and to the comparison -- is a :class:`~fem_torus.results.PathState` that holds every
contract column, so a script, a notebook and ``path.csv`` see the same state:

* the solver's row, its columns put in the file's order (:data:`~fem_torus.results.PATH_COLUMNS`
  first) and its values made what the file gives back (:func:`~fem_torus.results.row_value`);
* the tension-field check of :mod:`fem_torus.wrinkling` (columns ``n_wrinkled, n_slack,
  wrinkle_margin_min, wrinkle_theta, wrinkle_l1, wrinkle_l2``; fields ``wrinkle,
  wrinkle_margin`` and, for FE states with quadrature-point stretches, ``wrinkle_q,
  wrinkle_margin_q, wrinkle_e, wrinkle_margin_e``);
* ``unrelaxed``: 1 when a point is past a zero-stress boundary (margin below
  ``-UNRELAXED_MARGIN``) and a stress resultant is negative -- the taut-membrane solution with
  compressive resultants, not relaxed by a tension field (``material.wrinkling = "none"``, or
  a coarse mesh's lowest states). A relaxed state's wrinkled points are past a natural width
  too (``n_wrinkled``) but carry no stress across the wrinkles: not flagged. The first such
  state of a path is logged as a warning;
* a ``wrinkled_regions`` event where the number of wrinkled regions (``n_wrinkled_regions``)
  changes from the state before: it follows its state, in the result's events as in
  ``events.csv``;
* the true (Cauchy) stresses and the wall thickness (:func:`fem_torus.units.stress_columns`):
  ``lambda3_0``, ``lambda3_pi``, ``lambda3_min`` (lambda3 = 1 / (lambda1 lambda2) where taut),
  ``sigma1_0 = T1_0 / lambda3_0``, ``sigma2_0``, ``sigma1_pi``, ``sigma2_pi`` and the largest
  ``sigma1_max``, ``sigma2_max`` on the meridian, in units of S (C1);
* with a ``[units]`` table, the physical columns (:meth:`fem_torus.units.UnitSystem.columns`):
  ``p_<unit>`` = P S h / R, ``rho0_<unit>``, ``rho_pi_<unit>``, ``eta_max_<unit>``,
  ``contact_length_<unit>`` = value R, ``volume_<unit>`` = V R^3, ``dP_dV_<p>_per_<V>`` =
  dP_dV S h / R^4, ``sigma*_<unit>`` = sigma S and ``thickness_0/pi/min_<unit>`` = lambda3 h;
* a ``stretch_limit`` event at the first state whose lambda1 or lambda2 exceeds
  ``material.max_stretch`` (the range the law's constants were fitted to) anywhere on the
  meridian, with one warning per path.

The stage computes the row and fields of a state once, when the state is reported, with the
law the state was solved with; nothing later changes them.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from .results import (
    PATH_COLUMNS,
    PathResult,
    PathState,
    event_record,
    missing_columns,
    row_value,
)
from .scene import gas_amount
from .units import stress_columns, unit_system
from .wrinkling import annotate

log = logging.getLogger(__name__)

__all__ = ["ResultStage", "UNRELAXED_MARGIN", "unrelaxed"]

#: a margin (log-stretch) below minus this is compression, not the root-finders' tolerance
UNRELAXED_MARGIN = 1e-8


def unrelaxed(row: dict) -> int:
    """1 for a state past a zero-stress boundary with a compressive resultant (module notes).

    ``row`` needs ``P``, ``wrinkle_margin_min``, ``T1_min`` and ``T2_min``.
    """
    return int(float(row["P"]) > 0.0
               and float(row["wrinkle_margin_min"]) < -UNRELAXED_MARGIN
               and min(float(row["T1_min"]), float(row["T2_min"])) < -UNRELAXED_MARGIN)


class ResultStage:
    """Completes a solver's states and events into a :class:`~fem_torus.results.PathResult`.

    Parameters
    ----------
    scene : Scene
        The resolved scene (its law checks the tension field; ``fe.order`` groups an FE
        state's quadrature points into elements).
    on_state : callable, optional
        Called with each complete :class:`~fem_torus.results.PathState`, in path order.
    on_event : callable, optional
        Called with each event dict (:func:`~fem_torus.results.event_record`), after the
        state it belongs to.

    Attributes
    ----------
    result : PathResult
        The states and events so far; the solver sets ``completed``, ``reason``, ``stats``
        and ``notes`` when it ends.
    """

    def __init__(self, scene, on_state=None, on_event=None):
        self.scene = scene
        self.result = PathResult(scene=scene)
        self.on_state, self.on_event = on_state, on_event
        self._law = scene.material
        self._order = scene.fe.order
        self._regions = 0  # wrinkled regions of the state before (an event when it changes)
        self._warned = False
        load = scene.load
        self._gas = (scene.torus.r, load.ambient) if load.control == "gas" else None
        self._units = unit_system(scene)  # None without [units]
        self._max_stretch = scene.material.max_stretch
        self._stretched = False  # a stretch_limit event was made (once per path)

    def resumed(self, state) -> None:
        """The solver continues after ``state`` (a checkpoint's, not reported again): the
        wrinkled regions of the next state are counted from it."""
        self._regions = int(state.row().get("n_wrinkled_regions") or 0)
        beyond = None if self._max_stretch is None else self._beyond(state.fields())
        if beyond is not None:  # the event is in the files already: say so once, no new event
            self._stretched = True
            log.warning("the resumed path is already beyond material.max_stretch = %g (%s = "
                        "%.6g at theta = %.6g), the stretch the law's constants were fitted "
                        "to: its states extrapolate the law", self._max_stretch, *beyond)

    def state(self, state, checkpoint=None) -> PathState:
        """Complete one reported solver state (``checkpoint``: its continuation state or None)."""
        fields = state.fields()
        check = annotate(fields, self._law, order=self._order)
        raw = {**state.row(), **check.row()}
        raw["unrelaxed"] = unrelaxed(raw)
        slope = raw.get("dP_dV")
        if slope is not None and not math.isfinite(slope):
            raw["dP_dV"] = None  # no tangent (the undeformed state) or an extremum of V
        if self._gas is not None:  # the load parameter of gas control (scene.gas_amount)
            raw["m"] = gas_amount(float(raw["P"]), float(raw["volume"]), *self._gas)
        raw.update(stress_columns(raw, fields))
        if self._units is not None:
            raw.update(self._units.columns(raw))
        missing = missing_columns(raw)
        if missing:
            raise KeyError(f"state row lacks required columns {missing}")
        order = PATH_COLUMNS + [c for c in raw if c not in PATH_COLUMNS]
        row = {c: row_value(c, raw[c]) for c in order}
        done = PathState(row, {**fields, **check.fields()}, kind=getattr(state, "kind", ""),
                         checkpoint=checkpoint, solution=state)
        if row["unrelaxed"] and not self._warned:
            self._warned = True
            log.warning("from step %d (P = %.6g) the states have compressive stress resultants "
                        "(wrinkled points): they are the taut-membrane solution, not relaxed by "
                        "a tension field (path.csv: unrelaxed = 1)", done.step, done.P)
        self.result.states.append(done)
        if self.on_state is not None:
            self.on_state(done)
        region = self._region_event(row)
        if region is not None:
            self.event(region)
        stretch = self._stretch_event(done, fields)
        if stretch is not None:
            self.event(stretch)
        return done

    def event(self, event: dict) -> dict:
        """Hand on one event (a dict with :data:`~fem_torus.results.EVENT_COLUMNS`)."""
        record = event_record(event)
        self.result.events.append(record)
        if self.on_event is not None:
            self.on_event(record)
        return record

    def _region_event(self, row) -> dict | None:
        """A ``wrinkled_regions`` event where the number of wrinkled regions changes."""
        n = int(row.get("n_wrinkled_regions") or 0)
        if n == self._regions:
            return None
        self._regions = n
        bands = str(row.get("wrinkled_bands") or "")
        if not bands and n:
            bands = f"{float(row['wrinkled_from']):.10g}:{float(row['wrinkled_to']):.10g}"
        where = "; ".join(f"theta in [{b.replace(':', ', ')}]" for b in bands.split(";") if b)
        return {"kind": "wrinkled_regions", "P": row["P"], "rho0": row["rho0"],
                "theta": row["wrinkled_from"] if n else None,
                "detail": f"{n} wrinkled region{'s' if n != 1 else ''}" + (f": {where}" if n else "")}

    def _beyond(self, fields) -> tuple[str, float, float] | None:
        """``(name, stretch, theta)`` of the largest stretch on the meridian when it exceeds
        ``material.max_stretch`` (None when it does not, or without a limit)."""
        limit = self._max_stretch
        if limit is None or not fields or "lam1" not in fields:
            return None
        lam1, lam2 = np.asarray(fields["lam1"], float), np.asarray(fields["lam2"], float)
        i1, i2 = int(np.argmax(lam1)), int(np.argmax(lam2))
        name, value, i = (("lambda1", lam1[i1], i1) if lam1[i1] >= lam2[i2]
                          else ("lambda2", lam2[i2], i2))
        if not value > limit:
            return None
        theta = float(np.asarray(fields["theta"], float)[i]) if "theta" in fields else math.nan
        return name, float(value), theta

    def _stretch_event(self, state, fields) -> dict | None:
        """A ``stretch_limit`` event at the first state past ``material.max_stretch``, with
        one warning; none after it (once per path)."""
        if self._stretched:
            return None
        beyond = self._beyond(fields)
        if beyond is None:
            return None
        self._stretched = True
        name, value, theta = beyond
        limit = self._max_stretch
        log.warning("from step %d (P = %.6g, rho0 = %.6g) %s = %.6g at theta = %.6g exceeds "
                    "material.max_stretch = %g, the stretch the law's constants were fitted to: "
                    "the states from here on extrapolate the law (events.csv: stretch_limit)",
                    state.step, state.P, float(state["rho0"]), name, value, theta, limit)
        return {"kind": "stretch_limit", "P": state.P, "rho0": state["rho0"], "theta": theta,
                "detail": f"{name} = {value:.10g} > material.max_stretch = {limit:g} at theta = "
                          f"{theta:.10g} (beyond the law's fit range)"}
