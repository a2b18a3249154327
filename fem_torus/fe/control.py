"""Volume and gas control of the FE path (``load.control``): its parameter, targets and events.

The equilibrium states R(u, P) = 0 are the same whatever the user controls; the control
decides which scalar c of a state is the *load parameter*:

* ``"pressure"``: c = P (a pressure reservoir);
* ``"volume"``: c = V(u) = 2 pi int_0^pi rho^2 eta' dtheta, the volume enclosed by the whole
  torus (a test rig that pumps in a given volume);
* ``"gas"``: c = m = (P + P_a) V / (P_a V0), the amount of a sealed isothermal ideal gas in
  units of the amount that fills the undeformed torus (V0 = 2 pi^2 r^2) at the ambient
  pressure P_a (``load.P_ambient``): Boyle's law (P + P_a) V = m P_a V0 for the absolute
  pressure P + P_a.

The path is followed in pseudo arc length in (u, P) as under pressure control
(:mod:`.continuation`): the arc-length row borders the banded tangent, P is an unknown, and
the path passes every limit point of P and of V. The control enters through targets on it:

* requested states and ends at V = value or m = value (``output.at_V``, ``output.at_m``,
  ``path.V_max``, ``path.m_max``): roots of c(x(s)) - value on a step, located by Brent's
  method in s, each evaluation a bordered Newton solve at that arc length (so V and m are met
  to the solver's tolerance, whatever the rim item moves);
* ``limit_point`` events where dc/ds = 0 (a limit point of the *control* parameter) and, under
  volume or gas control, ``pressure_maximum`` / ``pressure_minimum`` events where dP/ds = 0:
  there the pressure-controlled path has its limit point, the volume-controlled one a smooth
  maximum of P.

The rates along the unit path tangent t = (t_u, t_P) are dP/ds = t_P and dV/ds = grad V .
t_u (:meth:`.post.State.rates`), and dm/ds = (t_P V + (P + P_a) dV/ds) / (P_a V0). The slope of
the pressure-volume curve is dP/dV = t_P / (grad V . t_u) (``path.csv``: ``dP_dV``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..scene import LoadParameter
from .continuation import LimitPoint, Target, capped_step

__all__ = ["Control", "AtV", "AtM", "EndV", "EndM", "ControlLimit", "PressureExtremum",
           "control_targets"]


class Control(LoadParameter):
    """The load parameter c of ``load.control`` (:class:`fem_torus.scene.LoadParameter`) of an
    FE state and its rate along a path tangent."""

    def value(self, state, kind: str | None = None) -> float:
        """c at a state (``kind``: another parameter than the control's: "V" or "m")."""
        return self.of(state.P, state.volume(), kind)

    def rate(self, state, tangent, kind: str | None = None) -> float:
        """dc/ds along the unit path tangent at a state."""
        dP, dV = state.rates(tangent)
        return self.rate_at(state.P, state.volume(), dP, dV, kind)


@dataclass
class _OnParameter(Target):
    """A target on V or m (``quantity``): the root of c - value, located by a root-find."""

    control: Control | None = None
    quantity: str = "V"

    def f(self, x, system, state=None, tangent=None) -> float:
        return self.control.value(state, self.quantity) - self.value


class _Requested:
    requested = True

    def done_when_found(self, reverse: bool) -> bool:
        return True


@dataclass
class AtV(_Requested, _OnParameter):
    """A requested state at the enclosed volume V = ``value`` (``output.at_V``)."""

    kind = state_kind = "at_V"


@dataclass
class AtM(_Requested, _OnParameter):
    """A requested state at the amount of gas m = ``value`` (``output.at_m``)."""

    quantity: str = "m"
    kind = state_kind = "at_m"


@dataclass
class _EndOn(_OnParameter):
    end: bool = True
    state_kind = "end"
    key = ""

    def cap(self, system, a, ds: float) -> float:
        """The step shortened so that its predictor runs at most 5 % of the gap past the end
        (the linear estimate from the rate at ``a``)."""
        if self.done:
            return ds
        return capped_step(ds, self.value - self.control.value(a.state, self.quantity),
                           self.control.rate(a.state, a.t, self.quantity))


@dataclass
class EndV(_EndOn):
    """The end of the path at V = ``value`` (``path.V_max``)."""

    kind = "end_V"
    key = "V_max"


@dataclass
class EndM(_EndOn):
    """The end of the path at m = ``value`` (``path.m_max``)."""

    quantity: str = "m"
    kind = "end_m"
    key = "m_max"


@dataclass
class ControlLimit(Target):
    """A limit point of the control parameter V or m: dc/ds = 0 along the path."""

    control: Control | None = None
    kind = "control_limit"
    state_kind = "limit_point"

    def f(self, x, system, state=None, tangent=None) -> float:
        return self.control.rate(state, tangent)

    def located(self, state, a) -> None:
        state.extremum = ("maximum" if self.control.rate(a.state, a.t) > 0.0 else "minimum")

    def event(self, state) -> dict:
        c = self.control
        return {"kind": "limit_point", "P": state.P, "rho0": state.row()["rho0"], "theta": None,
                "detail": f"{c.word} {state.extremum or 'extremum'}: d{c.name}/ds = 0 at "
                          f"{c.name} = {c.value(state):.10g} (load.control = {c.kind!r})"}


@dataclass
class PressureExtremum(LimitPoint):
    """Under volume or gas control, a maximum or minimum of P along the path (t_P = 0): not a
    limit point of the path, an event ``pressure_maximum`` / ``pressure_minimum``."""

    kind = "pressure_extremum"

    def located(self, state, a) -> None:
        super().located(state, a)
        state.kind = f"pressure_{state.extremum}"

    def event(self, state) -> dict:
        kind = f"pressure_{state.extremum or 'maximum'}"
        return {"kind": kind, "P": state.P, "rho0": state.row()["rho0"], "theta": None,
                "detail": f"dP/ds = 0 at V = {state.volume():.10g}: a smooth extremum of P under "
                          "volume or gas control (the limit point of pressure control)"}


def control_targets(scene):
    """The control's targets of a scene: (requested, ends, limits).

    ``limits`` replaces the pressure-controlled path's :class:`.continuation.LimitPoint`:
    itself under pressure control; a :class:`ControlLimit` and a :class:`PressureExtremum`
    under volume or gas control.
    """
    load, out, path = scene.load, scene.output, scene.path
    ctl = Control(load.control, scene.torus.r, load.ambient)
    requested = [AtV(v, control=ctl) for v in sorted(set(out.at_V))]
    requested += [AtM(v, control=ctl) for v in sorted(set(out.at_m))]
    ends = []
    if path.V_max is not None:
        ends.append(EndV(path.V_max, control=ctl))
    if path.m_max is not None:
        ends.append(EndM(path.m_max, control=ctl))
    if load.control == "pressure":
        limits = [LimitPoint()]
    else:
        limits = [ControlLimit(control=ctl), PressureExtremum()]
    return ctl, requested, ends, limits


def is_end_reached(tg, point, system) -> bool:
    """Whether a continuation point lies at (or past) the end target ``tg``."""
    value = tg.f_at(point, system)
    return value >= -1e-12 * (1.0 + abs(tg.value)) and not math.isnan(value)
