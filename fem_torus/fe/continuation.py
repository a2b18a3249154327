"""Pseudo arc-length continuation of the FE equilibrium path in (u, P).

One step from a converged point a with unit tangent t_a (W-norm, see :mod:`.system`):

1. **predictor** x_p = x_a + ds t_a;
2. **corrector** Newton on R(u, P) = 0 together with t_a^T W (x - x_a) = ds (bordered solve);
3. **tangent** at the new point b: t_b ~ (-K^{-1} dR/dP, 1), normalised and oriented so that
   t_a^T W t_b > 0 -- the direction is kept through limit points, where t_P changes sign;
4. **step control**: ds grows (up to ``ds_max``) when the corrector needs few iterations and is
   halved when it fails or the tangent turns by more than ``max_turn`` (a *step cut*, counted
   in ``PathSystem.step_cuts``); below ``ds_min`` the path stops with a reason.

Between a and b the path is known to high order: x(s) is interpolated by the cubic Hermite
polynomial through (x_a, t_a) and (x_b, t_b / t_a^T W t_b). Every quantity that must be
*located* on the segment is found from it:

* **targets** that are linear in x (P = value, rho(0) = value: ``output.at_P``,
  ``output.at_rho0``, ``path.P_max``, ``path.rho0_max``) are landed exactly by a Newton solve
  with that equation as the constraint row, from the Hermite predictor at the crossing;
* **limit points** (t_P = 0) and the **wrinkling onset** (min(T1, T2) = 0) are located by a
  root-find (Brent) on s in (0, ds), each evaluation a corrector solve at arc length s.

:func:`leg_items` yields the converged states of one leg in order, with the events
(:func:`trace_leg` hands them to a callback).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from .linear import SingularMatrix
from .newton import NewtonResult, newton
from .post import State

log = logging.getLogger(__name__)

__all__ = ["Point", "LegPoint", "Target", "LinearTarget", "AtP", "AtRho0", "EndP", "EndRho0", "LimitPoint",
           "WrinklingOnset", "ContactOnRhoPi", "ContactReaction", "ContactSwitch", "contact_event",
           "ChainLimit", "CHAIN_STOP", "TARGETS", "LegOptions", "LegOutcome", "leg_items",
           "trace_leg", "solve_point", "RATE_KINDS", "AT_RHO0_KINDS"]


#: the kinds of the states placed where a rate along the path vanishes (dP/ds; dV/ds or dm/ds
#: under volume or gas control): their tangent defines them; a state of the same problem on
#: another mesh is not at its own such point (a finite dP/dV at the maximum of V)
RATE_KINDS = ("limit_point", "pressure_maximum", "pressure_minimum")
#: the kinds of the states solved again, on another mesh, at their rho(0) rather than their
#: P: a requested rho(0), and where P is not a regular parameter (a fixed P there has no
#: regular solution)
AT_RHO0_KINDS = ("at_rho0", "end_rho0", "instability", *RATE_KINDS)


@dataclass
class Point:
    """A converged point of the path: x = (u, P), its unit tangent and its state."""

    x: np.ndarray
    t: np.ndarray
    state: State
    active: np.ndarray | None = None

    @property
    def P(self) -> float:
        return float(self.x[-1])


@dataclass(frozen=True)
class LegPoint:
    """What restarts a leg right after an accepted continuation point.

    Attributes
    ----------
    x, t : ndarray
        The point (unknowns with P last) and its unit tangent.
    active : ndarray or None
        The rim item's path state there (the rigid rim's contact set).
    ds : float
        The next step length.
    budget : int or None
        Continuation steps left (``path.max_steps``).
    done : tuple of (str, float)
        ``(kind, value)`` of the targets done.
    """

    x: np.ndarray
    t: np.ndarray
    active: np.ndarray | None
    ds: float
    budget: int | None
    done: tuple = ()


@dataclass
class Target:
    """Something located on the path: a root of :meth:`f` along the leg.

    Attributes
    ----------
    value : float
        The target value (of P or rho(0) for the linear targets).
    end : bool
        Reaching it ends the leg.
    done : bool
        Already found (requested states and the onset are found once).

    Notes
    -----
    The class attributes say what the driver does with a located target: ``kind`` names it
    (in log lines and in the checkpoint's list of targets done), ``state_kind`` is the kind of
    a state located on it, ``requested`` marks that state as requested.
    """

    value: float = 0.0
    end: bool = False
    done: bool = False

    kind = ""
    state_kind = ""
    requested = False
    #: of targets found at the same point, the state (and its kind) of the highest is reported
    priority = 0

    def f(self, x, system, state=None, tangent=None) -> float:
        """Signed function of a point whose root is the target (positive before it)."""
        raise NotImplementedError

    def f_at(self, point: Point, system) -> float:
        """:meth:`f` at a converged point of the path."""
        return self.f(point.x, system, point.state, point.t)

    def crossed(self, fa: float, fb: float, reverse: bool) -> bool:
        """Whether the target lies between two points with values ``fa`` and ``fb``."""
        return _crossed(fa, fb)

    def done_when_found(self, reverse: bool) -> bool:
        """Whether the target is found once only (then not looked for again on the leg)."""
        return False

    def cap(self, system, a: Point, ds: float) -> float:
        """The step from ``a`` shortened so as not to run far past this target (ends only)."""
        return ds

    def land(self, system, a: Point, b: Point, ds: float, hi: float, opts, x_of):
        """(s, State, tangent) of the target by a direct solve on it, or None (root-find)."""
        return None

    def located(self, state, a: Point) -> None:
        """Mark what a root-find found (the limit point's kind of extremum)."""

    def event(self, state) -> dict | None:
        """The event dict of a state located on the target (None: no event)."""
        return None


@dataclass
class LinearTarget(Target):
    """P = value or rho(0) = value: landed on exactly, the equation as the constraint row."""

    def index(self, system) -> int:
        """Position of the constrained unknown in x = (u, P)."""
        raise NotImplementedError

    def constrain(self, system) -> None:
        raise NotImplementedError

    def f(self, x, system, state=None, tangent=None) -> float:
        return float(x[self.index(system)]) - self.value

    def land(self, system, a: Point, b: Point, ds: float, hi: float, opts, x_of):
        idx = self.index(system)
        # crossing of the Hermite interpolant (bisection on the scalar cubic)
        lo, up = 0.0, hi
        flo = x_of.component(lo, idx) - self.value
        for _ in range(60):
            mid = 0.5 * (lo + up)
            fm = x_of.component(mid, idx) - self.value
            if (fm > 0) == (flo > 0):
                lo, flo = mid, fm
            else:
                up = mid
        # first from the interpolated crossing, then from the nearer end of the segment
        near = a if abs(a.x[idx] - self.value) <= abs(b.x[idx] - self.value) else b
        for guess, active in ((x_of(0.5 * (lo + up)), a.active), (near.x.copy(), near.active)):
            guess[idx] = self.value
            self.constrain(system)
            res = solve_point(system, guess, opts, active=active)
            if not res.converged:
                log.debug("landing on %s = %g failed: %s", self.kind, self.value, res.reason)
                continue
            s = system.wdot(a.t, res.x - a.x)
            if -1e-6 * ds <= s <= hi + 1e-6 * ds:
                t = system.tangent(res.J, previous=a.t)
                return s, _make_state(system, res, tangent=t), t
            log.debug("landing on %s = %g converged outside the segment (s = %g of %g)",
                      self.kind, self.value, s, hi)
        return None


class _OnP:
    def index(self, system) -> int:
        return system.n

    def constrain(self, system) -> None:
        system.constrain_P(self.value)


class _OnRho0:
    def index(self, system) -> int:
        return system.rho0_index

    def constrain(self, system) -> None:
        system.constrain_rho0(self.value)


class _Requested:
    """A requested state: found once, the state requested."""

    requested = True

    def done_when_found(self, reverse: bool) -> bool:
        return True


@dataclass
class AtP(_Requested, _OnP, LinearTarget):
    """A requested state at the pressure ``value`` (``output.at_P``)."""

    kind = state_kind = "at_P"


@dataclass
class AtRho0(_Requested, _OnRho0, LinearTarget):
    """A requested state at the outer-equator radius rho(0) = ``value`` (``output.at_rho0``)."""

    kind = state_kind = "at_rho0"


@dataclass
class _End(LinearTarget):
    end: bool = True
    state_kind = "end"

    #: a pressure end is overshot by at most this part of its value
    overshoot: float | None = None

    def cap(self, system, a: Point, ds: float) -> float:
        """Shorten the step so that the predictor does not run far past the end of the leg.

        A step that overshoots the end by much (e.g. the down-leg through P = 0, where the
        contact changes and the membrane loses its tension) gives a poor predictor for the
        landing; stopping 5 % past it does not. A pressure end is overshot by at most half
        its value, so that the down-leg to a tiny ``P_first`` never predicts P <= 0.
        """
        if not self.end or self.done:
            return ds
        idx = self.index(system)
        limit = None if self.overshoot is None else self.overshoot * abs(self.value)
        return capped_step(ds, self.value - a.x[idx], a.t[idx], limit)


def capped_step(ds: float, gap: float, rate: float, limit: float | None = None) -> float:
    """``ds`` shortened so that a predictor moving a quantity at ``rate`` per unit arc length
    runs at most 5 % of its ``gap`` to an end past it (and at most ``limit``)."""
    if rate != 0.0 and gap / rate > 0.0:
        over = 0.05 * abs(gap)
        if limit is not None:
            over = min(over, limit)
        ds = min(ds, (abs(gap) + over) / abs(rate))
    return ds


@dataclass
class EndP(_OnP, _End):
    """The end of a leg at the pressure ``value`` (``path.P_max``, ``fe.P_first``)."""

    overshoot: float | None = 0.5
    kind = "end_P"
    key = "P_max"


@dataclass
class EndRho0(_OnRho0, _End):
    """The end of a leg at rho(0) = ``value`` (``path.rho0_max``)."""

    kind = "end_rho0"
    key = "rho0_max"


@dataclass
class LimitPoint(Target):
    """A local extremum of P along the path: the tangent's P component t_P = 0."""

    kind = "limit"
    state_kind = "limit_point"

    def f(self, x, system, state=None, tangent=None) -> float:
        return float(tangent[-1])

    def located(self, state, a: Point) -> None:
        # P rises before the root along the leg: a maximum (whatever the leg's direction)
        state.extremum = "maximum" if a.t[-1] > 0 else "minimum"

    def event(self, state) -> dict:
        return {"kind": "limit_point", "P": state.P, "rho0": state.row()["rho0"], "theta": None,
                "detail": f"pressure {state.extremum or 'extremum'}"}


@dataclass
class WrinklingOnset(Target):
    """The first state where T1 or T2 reaches 0 somewhere: min(T1, T2) = 0 (taut before)."""

    kind = "wrinkling"
    state_kind = "wrinkling_onset"
    requested = True

    def f(self, x, system, state=None, tangent=None) -> float:
        return state.tension_margin()[0]

    def crossed(self, fa: float, fb: float, reverse: bool) -> bool:
        # onset in path order: positive -> non-positive (reversed on the down-leg)
        before, after = (fb, fa) if reverse else (fa, fb)
        return before > 0.0 >= after

    def done_when_found(self, reverse: bool) -> bool:
        return not reverse  # the down-leg keeps the onset of lowest P (see fe.path)

    def event(self, state) -> dict:
        margin, theta, which = state.tension_margin()
        f = state.fields()
        i = int(np.argmin(np.abs(f["theta"] - theta)))
        return {"kind": "wrinkling_onset", "P": state.P, "rho0": state.row()["rho0"],
                "theta": theta,
                "detail": f"{which} = 0 at theta = {theta:.6g} (lam1 = {f['lam1'][i]:.6g},"
                          f" lam2 = {f['lam2'][i]:.6g})"}


#: a law with a limit (Gent) ends the path where (I1 - 3) / Jm reaches this at some point: its
#: stiffness dW/dI1 is then 20 times the initial one, and rises without bound beyond
CHAIN_STOP = 0.95


@dataclass
class ChainLimit(Target):
    """The first state where a law's limit is used up to :data:`CHAIN_STOP` somewhere (Gent:
    (I1 - 3) / Jm at the nodes); it ends the path. Trial states past the limit itself are
    rejected by the Newton solver (``Evaluation.valid``), which shortens the step."""

    value: float = CHAIN_STOP
    end: bool = True
    kind = "chain_limit"
    state_kind = "end"

    def f(self, x, system, state=None, tangent=None) -> float:
        return self.value - _chain_use(state)[0]

    def done_when_found(self, reverse: bool) -> bool:
        return True

    def event(self, state) -> dict:
        use, theta = _chain_use(state)
        return {"kind": "chain_limit", "P": state.P, "rho0": state.row()["rho0"], "theta": theta,
                "detail": f"I1 - 3 = {use:.4g} Jm at theta = {theta:.6g}: the path stops before the "
                          "limiting chain extensibility of the Gent law"}


def _chain_use(state) -> tuple[float, float]:
    """Largest (I1 - 3) / Jm over the nodes of a state (the ends theta = 0, pi included, where
    the largest stretches are) and the angle there."""
    f = state.fields()
    use = state.law.limit(f["lam1"], f["lam2"])
    i = int(np.argmax(use))
    return float(use[i]), float(f["theta"][i])


class _ContactEvent:
    """Lift-off (``contact_lost``) and touch-down (``contact_made``): f = 0 where the contact
    region is empty and rho(pi) = a; f < 0 in contact, f > 0 off the rim.

    The kind of a crossing is read from its direction along the path (``reverse`` for a leg
    traced against path order, the down-leg).
    """

    kind = "contact"
    state_kind = "contact"

    def crossed(self, fa: float, fb: float, reverse: bool) -> bool:
        hit = _crossed(fa, fb)
        if hit:
            lost = fa < 0.0  # in leg order: contact, then none
            self._lost = lost != bool(reverse)
        return hit

    def event(self, state) -> dict | None:
        lost = getattr(self, "_lost", True)
        state.kind = "contact_lost" if lost else "contact_made"
        return contact_event(state, lost, float(state.problem.bound))


def contact_event(state, lost: bool, a: float) -> dict:
    """The ``events.csv`` row of a lift-off (``lost``) or touch-down at ``state``."""
    what = ("the contact region vanishes: the membrane lifts off the rim" if lost else
            "the membrane touches down on the rim")
    return {"kind": "contact_lost" if lost else "contact_made", "P": state.P,
            "rho0": state.row()["rho0"], "theta": math.pi,
            "detail": f"{what} (rho(pi) = a = {a:.10g})"}


@dataclass
class ContactOnRhoPi(_ContactEvent, LinearTarget):
    """A compliant rim's contact event: rho(pi) = a (``value``), landed on exactly."""

    reverse: bool = False

    def index(self, system) -> int:
        return system.rho_pi_index

    def constrain(self, system) -> None:
        system.constrain_dof(system.rho_pi_index, self.value, "rho_pi")


@dataclass
class ContactReaction(_ContactEvent, Target):
    """The node-based rigid rim's contact event: f = -(mu_pi / c) in contact, rho(pi) - a off
    it (:meth:`fem_torus.fe.rims.RigidNodes.contact_function`), located by a root-find."""

    reverse: bool = False

    def f(self, x, system, state=None, tangent=None) -> float:
        rim = system.rim
        if state is not None:
            rim.restore(state.active)
        return -rim.contact_function(system, x)


@dataclass
class ContactSwitch(_ContactEvent, LinearTarget):
    """The moving-junction rigid rim's change of problem (:class:`fem_torus.fe.rims.RigidJunction`).

    On the rim branch the leg ends where theta_c reaches pi - C_STOP h_last (the junction
    vertex cannot pass the inner equator); on the free branch where rho(pi) falls to the rim
    radius a (the touch-down, landed on exactly). The driver then calls the rim's
    :meth:`~fem_torus.fe.rims.RigidJunction.switch`.
    """

    rim: object = None
    reverse: bool = False
    end: bool = True
    kind = "contact_switch"

    def _goal(self, active):
        """(unknown index or None for rho(pi), value) for a point with rim state ``active``."""
        from .rims import C_STOP

        rim = self.rim
        if active is not None and np.any(active):
            J = rim.junction_of(active)
            return rim.slot_of(J), math.pi - C_STOP * rim.h_last()
        return None, rim.bound

    def _set(self, system, active):
        idx, self.value = self._goal(active)
        self._idx = system.rho_pi_index if idx is None else idx
        self.state_kind = "step" if idx is not None else "contact"
        return self._idx

    def index(self, system) -> int:
        return self._set(system, self.rim.active)

    def f(self, x, system, state=None, tangent=None) -> float:
        active = state.active if state is not None else self.rim.active
        idx = self._set(system, active)
        return float(x[idx]) - self.value

    def constrain(self, system) -> None:
        system.constrain_dof(self.index(system), self.value, self.kind)

    def crossed(self, fa: float, fb: float, reverse: bool) -> bool:
        hit = _crossed(fa, fb)
        if hit:
            self._lost = bool(reverse)  # a touch-down in leg order
        return hit

    def cap(self, system, a: Point, ds: float) -> float:
        """The step shortened so that the predictor stays short of the inner equator."""
        if self.done:
            return ds
        idx = self._set(system, a.active)
        if idx == system.rho_pi_index:
            return ds
        rate, gap = a.t[idx], self.value - a.x[idx]
        if rate > 0.0 and gap > 0.0:
            over = min(0.05 * gap, 0.5 * (math.pi - self.value))
            ds = min(ds, (gap + over) / rate)
        return ds

    def at_switch(self, point: Point, system) -> bool:
        """Whether the path changes problem at ``point``: it lies on the target, heading into
        it (theta_c rising to the inner equator on the rim, rho(pi) falling to a off it)."""
        idx = self._set(system, point.active)
        if abs(float(point.x[idx]) - self.value) > 1e-12 * (1.0 + abs(self.value)):
            return False
        rate = float(point.t[idx])
        return rate > 0.0 if idx != system.rho_pi_index else rate < 0.0

    def event(self, state) -> dict | None:
        if state.active is not None and np.any(state.active):
            return None  # the rim branch's last state: the event is solved by the switch
        return _ContactEvent.event(self, state)


#: the target classes by ``kind`` (the checkpoint names the targets done by kind)
TARGETS = {cls.kind: cls for cls in (AtP, AtRho0, EndP, EndRho0, LimitPoint, WrinklingOnset,
                                     ChainLimit)}


@dataclass
class LegOptions:
    tol: float = 1e-10
    max_iter: int = 30
    ds0: float = 0.05
    ds_max: float = 0.2
    ds_min: float = 1e-9
    max_turn: float = math.radians(25.0)
    iter_target: int = 4
    max_steps: int = 2000
    reverse: bool = False  # path order is the reverse of the leg order (the down-leg)
    P_floor: float | None = None  # a step to P <= P_floor is rejected (the down-leg: 0)


@dataclass
class LegOutcome:
    """How a leg ended."""

    completed: bool = False
    reason: str = ""
    steps: int = 0
    iterations: int = 0
    end_state: State | None = None
    end_target: Target | None = None  # the end target that finished the leg


def _make_state(system, res, kind="step", requested=False, tangent=None):
    """The :class:`~.post.State` of a converged solve (``tangent``: its unit path tangent)."""
    pb = system.problem
    active = system.rim.copy_active()
    st = State(pb, res.x[: pb.n].copy(), float(res.x[-1]), kind=kind, requested=requested,
               active=active, iterations=res.iterations)
    st.tangent = tangent
    return st


def solve_point(system, x0, opts, *, active=None):
    """Newton solve of the current constraint from x0 (restoring the rigid active set)."""
    system.rim.restore(active)
    try:
        res = newton(system, x0, tol=opts.tol, max_iter=opts.max_iter)
    except SingularMatrix as exc:  # raised while assembling a trial point of the line search
        return NewtonResult(np.array(x0, dtype=float), False, 0, [], [], f"singular tangent ({exc})")
    system.newton_iterations += res.iterations
    system.line_search_cuts += res.cuts
    return res


class _Hermite:
    """x(s), s in [0, ds]: cubic Hermite through (x_a, t_a), (x_b, t_b / (t_a.W t_b)).

    .. math::

        x(s) = h_{00}(\\tau) x_a + h_{10}(\\tau) \\Delta s \\, m_a + h_{01}(\\tau) x_b
               + h_{11}(\\tau) \\Delta s \\, m_b, \\qquad \\tau = s / \\Delta s

    Calling it gives the whole vector; :meth:`component` one unknown of it (what a landing's
    bisection on that unknown needs, without forming the others).
    """

    def __init__(self, a: Point, b: Point, ds: float, system):
        self.xa, self.xb, self.ma = a.x, b.x, a.t
        self.mb = b.t / max(system.wdot(a.t, b.t), 1e-3)
        self.ds = ds

    def _basis(self, s):
        tau = s / self.ds
        return (2 * tau**3 - 3 * tau**2 + 1, tau**3 - 2 * tau**2 + tau,
                -2 * tau**3 + 3 * tau**2, tau**3 - tau**2)

    def __call__(self, s):
        h00, h10, h01, h11 = self._basis(s)
        ds = self.ds
        return h00 * self.xa + h10 * ds * self.ma + h01 * self.xb + h11 * ds * self.mb

    def component(self, s, i: int) -> float:
        """Unknown ``i`` of x(s)."""
        h00, h10, h01, h11 = self._basis(s)
        ds = self.ds
        return float(h00 * self.xa[i] + h10 * ds * self.ma[i] + h01 * self.xb[i]
                     + h11 * ds * self.mb[i])


def _crossed(fa: float, fb: float) -> bool:
    return fa != 0.0 and (fb == 0.0 or (fa > 0.0) != (fb > 0.0))


def trace_leg(system, start: Point, targets: list[Target], opts: LegOptions, *,
              direction: float, on_item=None, step_budget=None, ds: float | None = None,
              orient: bool = True, emitted: set | None = None) -> LegOutcome:
    """:func:`leg_items` with a callback: ``on_item(kind, obj, resume)`` for each item."""
    items = leg_items(system, start, targets, opts, direction=direction,
                      step_budget=step_budget, ds=ds, orient=orient, emitted=emitted)
    while True:
        try:
            item = next(items)
        except StopIteration as done:
            return done.value
        if on_item is not None:
            on_item(*item)


def leg_items(system, start: Point, targets: list[Target], opts: LegOptions, *,
              direction: float, step_budget=None, ds: float | None = None, orient: bool = True,
              emitted: set | None = None):
    """Trace one leg of the path from ``start`` in the direction sign(dP) = ``direction``.

    Parameters
    ----------
    system : PathSystem
    start : Point
        Converged starting point.
    targets : list of Target
        What to land on / locate; ``end`` targets finish the leg.
    step_budget : list of one int, optional
        Shared counter of remaining continuation steps (``path.max_steps``).
    ds : float, optional
        First step length (default ``opts.ds0``).
    orient : bool
        Turn the start tangent to ``direction`` (off when continuing a leg: past a limit
        point the tangent's P component has the other sign).
    emitted : set, optional
        The ids of the states the driver has reported already (a state is yielded once; the
        set is updated). Default: a set of this leg's own.

    Yields
    ------
    ("state", State, LegPoint or None) and ("event", dict, None)
        In leg order; the :class:`LegPoint` restarts the leg right after that state, for a
        state at an accepted continuation point, else None (see Notes).

    Returns
    -------
    LegOutcome
        The generator's return value (``StopIteration.value``; ``yield from`` gives it).

    Notes
    -----
    The :class:`LegPoint` of the state at the end of an accepted step (and of the end of the
    leg) has ``x, t, active, ds, budget, done``: that point (its unknowns with P, unit tangent,
    rigid active set), the next step length, the step budget left and the (kind, value) of
    the targets done. Calling :func:`leg_items` from it (``orient=False``) gives what follows
    exactly as the uninterrupted leg does -- every step is deterministic. States located
    inside a step (requested states, limit points, the onset) get ``resume`` None: they are
    found again from the step's start. Each event follows its state.
    """
    out = LegOutcome()
    emitted = set() if emitted is None else emitted
    t0 = start.t if (not orient or start.t[-1] * direction > 0) else -start.t
    a = Point(start.x, t0, start.state, start.active)
    ds = opts.ds0 if ds is None else float(ds)
    values_a = {id(tg): tg.f_at(a, system) for tg in targets}
    while True:
        if step_budget is not None and step_budget[0] <= 0:
            out.reason = (f"path.max_steps reached at P = {a.P:.6g}, rho0 = "
                          f"{a.x[system.rho0_index]:.6g}")
            out.end_state = a.state
            return out
        ds_try = _cap_at_ends(system, a, ds, targets)
        system.rim.restore(a.active)
        moved = system.rim.rebase(system, a.x, a.t, ds_try)
        if moved is not None:  # the step starts from the point carried to the predicted mesh
            a = Point(moved[0], moved[1], a.state, system.rim.copy_active())
            values_a = {id(tg): tg.f_at(a, system) for tg in targets}
        while True:
            b, res, ds_used = _step(system, a, ds_try, opts)
            if b is None:
                out.reason = (f"continuation failed at P = {a.P:.6g}, rho0 = "
                              f"{a.x[system.rho0_index]:.6g}: "
                              f"{res.reason if res is not None else 'no step'} "
                              f"(step length below {opts.ds_min:g})")
                out.end_state = a.state
                return out
            values_b = {id(tg): tg.f_at(b, system) for tg in targets}
            hits, missed = _segment_hits(system, targets, a, b, ds_used, values_a, values_b,
                                         opts)
            if not missed:
                break
            # a target crossed but not located: a shorter step gives a closer predictor
            if 0.5 * ds_used < opts.ds_min:
                names = ", ".join(f"{tg.kind} = {tg.value:g}" for tg in missed)
                if any(tg.end for tg in missed):
                    out.reason = (f"could not land on {names} after P = {a.P:.6g}, rho0 = "
                                  f"{a.x[system.rho0_index]:.6g} (step length below "
                                  f"{opts.ds_min:g})")
                    out.end_state = a.state
                    return out
                log.warning("could not locate %s between P = %.6g and %.6g", names, a.P, b.P)
                break
            system.step_cuts += 1
            ds_try = 0.5 * ds_used
        if step_budget is not None:
            step_budget[0] -= 1
        out.steps += 1
        out.iterations += res.iterations
        items = []  # [kind, object, resume dict] in leg order
        end_hit = None
        for _s, tg, st, t_st in hits:
            if st.tangent is None:
                st.tangent = t_st
            if tg.done_when_found(opts.reverse):
                tg.done = True
            kind = tg.state_kind
            if kind == "end" and opts.reverse:
                kind = "first"  # the down-leg ends where the reported path begins
            if st.kind == "step":
                st.kind = kind
            if tg.requested:
                st.requested = True
            if id(st) not in emitted:  # the state first, then its event
                emitted.add(id(st))
                items.append(["state", st, None])
            ev = tg.event(st)
            if ev is not None:
                items.append(["event", ev, None])
            if tg.end:
                end_hit = (st, t_st)
                out.end_target = tg
                break
        budget_now = None if step_budget is None else step_budget[0]
        if end_hit is not None:
            st, t_st = end_hit
            clean = (st, np.append(st.u, st.P), t_st, ds_used)
        else:
            # step control: aim at ``iter_target`` corrector iterations
            if res.iterations <= 1:
                factor = 2.0
            else:
                factor = min(2.0, max(0.5, math.sqrt(opts.iter_target / res.iterations)))
            ds_next = min(opts.ds_max, ds_used * factor)
            if id(b.state) not in emitted:
                emitted.add(id(b.state))
                items.append(["state", b.state, None])
            clean = (b.state, b.x, b.t, ds_next)
        for item in items:
            if item[0] == "state" and item[1] is clean[0]:
                item[2] = LegPoint(clean[1], clean[2], item[1].active, clean[3], budget_now,
                                   _done(targets))
        for item in items:
            yield tuple(item)
        if end_hit is not None:
            out.completed = True
            out.end_state = end_hit[0]
            return out
        ds = ds_next
        a, values_a = b, values_b


def _done(targets) -> tuple[tuple[str, float], ...]:
    """(kind, value) of the targets already done (requested states, the onset)."""
    return tuple((tg.kind, tg.value) for tg in targets if tg.done)


def _cap_at_ends(system, a: Point, ds: float, targets) -> float:
    """The step shortened so that the predictor does not run far past an end of the leg."""
    for tg in targets:
        ds = tg.cap(system, a, ds)
    return ds


def _segment_hits(system, targets, a, b, ds, values_a, values_b, opts):
    """Targets crossed on a -> b, located, sorted by arc length: [(s, target, state, t)].

    ``t`` is the unit path tangent at the located state. Returns the hits and the targets
    that were crossed but could not be located (``[]`` hits when an end is among them).

    End targets are located first; the others only before the earliest end.
    """
    def crossing(tg, fa, fb):
        return not tg.done and tg.crossed(fa, fb, opts.reverse)

    hi, end_val, end = ds, values_b, None
    missed = []
    for tg in targets:
        if tg.end and crossing(tg, values_a[id(tg)], values_b[id(tg)]):
            hit = _locate(system, tg, a, b, ds, hi, opts, values_a[id(tg)], end_val[id(tg)])
            if hit is None:
                missed.append(tg)
            elif end is None or hit[0] < end[0]:
                end = (hit[0], tg, hit[1], hit[2])
    if missed:
        return [], missed
    hits = []
    if end is not None:
        s_end, tg_end, st_end, t_end = end
        if abs(s_end - ds) <= 1e-9 * ds:
            st_end, t_end = b.state, b.t  # the end is the step itself
        hi = s_end
        end_point = Point(np.append(st_end.u, st_end.P), t_end, st_end, st_end.active)
        end_val = {id(tg): tg.f_at(end_point, system) for tg in targets}
        hits.append((s_end, tg_end, st_end, t_end))
    for tg in targets:
        if tg.end and end is not None and tg is end[1]:
            continue
        if tg.end and end is not None:
            continue  # a later end is never reached
        fa, fb = values_a[id(tg)], end_val[id(tg)]
        if isinstance(tg, LinearTarget) and abs(fb) <= 1e-12 * (1.0 + abs(tg.value)):
            if tg.done or fa == 0.0:
                continue
            # the target is the segment's end point itself (e.g. at_P = P_max)
            st_hi, t_hi = (hits[0][2], hits[0][3]) if end is not None else (b.state, b.t)
            hits.append((hi, tg, st_hi, t_hi))
            continue
        if not crossing(tg, fa, fb):
            continue
        hit = _locate(system, tg, a, b, ds, hi, opts, fa, fb)
        if hit is None:
            log.debug("could not locate %s %.6g between P = %.6g and %.6g",
                      tg.kind, tg.value, a.P, b.P)
            missed.append(tg)
            continue
        s_hit, st, t = hit
        if isinstance(tg, LinearTarget) and tg.requested and abs(s_hit - ds) <= 1e-9 * ds:
            st, t = b.state, b.t
        hits.append((s_hit, tg, st, t))
    hits.sort(key=lambda h: h[0])
    # one state for targets at the same point: that of the target of the highest priority (a
    # limit point's, not an instability's found there too), which then comes first
    groups: list[list] = []
    for h in hits:
        if groups and abs(h[0] - groups[-1][-1][0]) <= 1e-9 * ds:
            groups[-1].append(h)
        else:
            groups.append([h])
    merged = []
    for group in groups:
        group.sort(key=lambda h: -h[1].priority)  # (stable: path order among equals)
        s0, st, t = group[0][0], group[0][2], group[0][3]
        merged += [(s0, tg, st, t) for _s, tg, _st, _t in group]
    # ends last among coincident hits, so that every event at the end point is reported
    merged.sort(key=lambda h: (h[0] if not (merged and abs(h[0] - hi) <= 1e-9 * ds) else hi,
                               1 if h[1].end else 0))
    return merged, missed


def _inadmissible(st) -> str:
    """Why a converged solution of the equations is not a membrane state ("" if it is one).

    Beyond the last admissible state the inner equator passes through the axis (rho <= 0,
    lam2 <= 0) or the meridian folds (lam1 <= 0): the equations still have solutions there,
    but no membrane.
    """
    if not st.finite():
        return "non-finite state"
    f = st.field_views()
    theta = f["theta"]
    rho = np.asarray(f["rho"])
    if rho.size and float(np.min(rho)) <= 0.0:
        i = int(np.argmin(rho))
        return (f"rho = {rho[i]:.3g} <= 0 at theta = {theta[i]:.4g}: the meridian reached "
                "the axis")
    for name in sorted(k for k in f if k.startswith(("lam1", "lam2"))):
        a = np.asarray(f[name], dtype=float)
        if a.size and float(np.min(a)) <= 0.0:
            return f"{name} = {float(np.min(a)):.3g} <= 0: the meridian folds"
    return ""


def _why_invalid(system, x) -> str:
    """Why a predictor is no membrane state (the inner equator through the axis), or ""."""
    sp = system.problem.space
    rho = sp.point_values(np.asarray(x[: system.n], dtype=float))[0]
    if rho.size and float(np.min(rho)) <= 0.0:
        i = int(np.argmin(rho))
        return (f"the predictor has rho = {rho[i]:.3g} <= 0 at theta = {sp.theta[i]:.4g}: the "
                "meridian reaches the axis")
    return ""


def _step(system, a: Point, ds: float, opts: LegOptions):
    """One predictor-corrector step; halves ds until it converges (or ds < ds_min). A
    junction's window shortens it first (``rim.step_limit``: the predictor stays a point of
    the moved mesh)."""
    res = None
    system.rim.restore(a.active)
    cap = system.rim.step_limit(a.x, a.t)
    if cap >= 2.0 * opts.ds_min:
        ds = min(ds, cap)
    while ds >= opts.ds_min:
        system.constrain_arc(a.t, a.x, ds)
        res = solve_point(system, a.x + ds * a.t, opts, active=a.active)
        if not res.converged and res.reason == "invalid starting point":
            res.reason = _why_invalid(system, a.x + ds * a.t) or res.reason
        t_b = None
        if res.converged:
            try:
                t_b = system.tangent(res.J, previous=a.t)
            except SingularMatrix as exc:
                res.reason = f"singular tangent at the new point ({exc})"
        if t_b is not None:
            # a new contact set or a new set of wrinkled points is a corner of the discrete
            # path: its tangent may turn there by any angle
            changed_set = (system.rim.changed(system.rim.active, a.active)
                           or not np.array_equal(system.regions(res.x), system.regions(a.x)))
            turn = math.acos(min(1.0, max(-1.0, system.wdot(a.t, t_b))))
            if opts.P_floor is not None and res.x[-1] <= opts.P_floor:
                res.reason = f"step to P = {res.x[-1]:.3g} <= {opts.P_floor:g}"
            elif turn <= opts.max_turn or changed_set:
                st = _make_state(system, res, tangent=t_b)
                res.reason = _inadmissible(st)
                if not res.reason:
                    return Point(res.x.copy(), t_b, st, st.active), res, ds
            else:
                res.reason = f"tangent turned by {math.degrees(turn):.1f} degrees"
        system.step_cuts += 1  # a rejected trial: the step is halved
        ds *= 0.5
    return None, res, ds


def _locate(system, tg: Target, a: Point, b: Point, ds: float, hi: float, opts, fa, fb):
    """(s, State, tangent) of the target on the segment a -> b within s in (0, hi], or None."""
    x_of = _Hermite(a, b, ds, system)
    hit = _locate_any(system, tg, a, b, ds, hi, opts, fa, fb, x_of)
    if hit is not None and _inadmissible(hit[1]):
        log.warning("%s located at P = %.6g dropped: %s", tg.kind, hit[1].P, _inadmissible(hit[1]))
        return None
    return hit


def _locate_any(system, tg, a, b, ds, hi, opts, fa, fb, x_of):
    hit = tg.land(system, a, b, ds, hi, opts, x_of)
    if hit is not None:
        return hit
    # a root-find in arc length (the linear targets' fall-back)
    return _root_find(system, tg, a, hi, opts, x_of, fa, fb)


def _root_find(system, tg, a, hi, opts, x_of, fa, fb):
    cache = {}

    def solve_at(s):
        if s in cache:
            return cache[s]
        system.constrain_arc(a.t, a.x, s)
        res = solve_point(system, x_of(s), opts, active=a.active)
        if not res.converged:
            raise _NoConvergence(res.reason)
        t = system.tangent(res.J, previous=a.t)
        st = _make_state(system, res, tangent=t)
        cache[s] = (res, st, t)
        return cache[s]

    def f(s):
        if s <= 0.0:
            return fa
        if s >= hi:
            return fb
        res, st, t = solve_at(s)
        return tg.f(res.x, system, st, t)

    try:
        s_star = brentq(f, 0.0, hi, xtol=max(1e-14, 1e-12 * hi), rtol=1e-15, maxiter=100)
        s_star = min(max(s_star, 1e-12 * hi), hi * (1 - 1e-12))
        res, st, t = solve_at(s_star)
    except (_NoConvergence, ValueError) as exc:
        log.debug("root-find failed: %s", exc)
        return None
    tg.located(st, a)
    return s_star, st, t


class _NoConvergence(RuntimeError):
    pass
