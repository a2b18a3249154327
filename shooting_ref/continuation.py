"""Path following for the shooting reference: ``trace_path``.

The path is a curve ``R(X) = 0`` of multiple-shooting vectors ``X`` (``multiple``; ``Z`` =
``(rho(0), eta'(0), P[, C])`` first). It starts at ``P_first`` (``shooting.P_first``, lowered
to the smallest ``output.at_P``; see ``start``) and is followed in one entry of ``Z`` held
fixed, the *continuation parameter*, with the next guess extrapolated by a polynomial (up
to cubic) through the last states and an adaptive step:

* **free rim: rho(0)**, the paper's choice, from the start: ``rho(0) - (1 + r)`` grows like
  P, so steps are limited to twice the current deviation (geometric growth from the tiny
  first deviation) and to 0.1;
* **rigid and compliant rims: the contact angle C**. At small P the contact region grows
  like ``sqrt(P)`` and the deformation like ``P ~ C^2``: smooth in ``C``, singular in P or
  rho(0). The rigid rim keeps C (the paper's choice). The compliant rim's C has a maximum
  near the inflexion pressure, so it hands over to rho(0) (the paper's choice) as soon as
  rho(0) changes faster than C along the path.
* Whatever the parameter, if its tangent component falls below 2 % of the largest one (it
  approaches an extremum), the fastest-changing entry takes over (local parametrisation),
  and a note says so.

The step size aims at a predictor error of 10 % of the step's change of ``X``. The segment
layout is re-chosen from the measured growth of the segments whenever it is off by more
than a quarter; the stored states are then carried over to the new layout.

Requested pressures and radii are landed on by solving with that entry of ``Z`` held at the
target (exact, not the nearest step); limit points of P (roots of ``dP/dparameter``, from
the tangent) and the impending-wrinkling state (root of ``min(T1, T2)`` over the meridian)
are located by Brent's method on the continuation parameter.

**Volume and gas control** (``load.control``, :mod:`shooting_ref.control`): the path is the
same under every control; requested states and ends on the enclosed volume V or the amount of
gas m (``output.at_V``, ``output.at_m``, ``path.V_max``, ``path.m_max``) are roots of ``V`` (or
``m``) minus the target between two accepted points, by Brent's method on the continuation
parameter taken to rounding (state kind ``at_V`` / ``at_m``); under volume or gas control a
sign change of the control parameter's rate along the tangent is a ``limit_point`` event
(located by Brent's method on that rate), targets crossed twice between the two points are
landed before it, and a limit point of P becomes the event ``pressure_maximum`` /
``pressure_minimum``. Every emitted state has ``dP_dV`` from its path tangent (a Jacobian at
the state itself; NaN at the undeformed state). Under pressure control the path, its
states and events are the ones without these (bit for bit; ``dP_dV`` is computed aside).

**Past the wrinkling onset** (``path.stop_at_wrinkling = false``), with ``material.wrinkling =
"relaxed"`` (the default) the path switches at the onset to relaxed (tension-field) states
(:mod:`shooting_ref.relaxed`): the onset is the relaxed state with a wrinkled region of zero
length, ``theta_w = pi``; the first relaxed state is solved with ``theta_w = pi - 0.05`` held,
and the path goes on in ``theta_w`` (decreasing; P and rho(0) may turn, ``X`` is smooth in
``theta_w`` near the onset, where ``pi - theta_w ~ sqrt(P - P_onset)``). ``theta_w`` can have
an extremum too (a stiffening material's wrinkled region stops growing and shrinks again),
so the hand-over rule above applies to it as to any parameter. Relaxed states are
built for T2 = 0 first at the inner equator of the free or compliant rim; any other onset
stops the path there with the reason. ``material.wrinkling = "none"`` carries on unrelaxed.

**Contact that ends and begins.** Each branch is one rim item (:mod:`shooting_ref.rims`),
and the path passes from one to the other at located events (formulation.md): at ``C = 0``
the rim problem *is* the free problem with ``rho(pi) = a`` (``a`` the rim radius,
``rim.radius``), so the event state is solved as the rim problem with ``C = 0`` held (P an
unknown; to ``e_max``), emitted as a row (a free state: ``contact_angle = 0``) and written as
an event with ``theta = pi``.

* ``contact_lost`` (lift-off): on a rim branch whose contact angle falls, when the step ahead
  is predicted to take C through 0 (or the step fails there), the state at ``C = 0`` is solved
  from the extrapolation of the last points to ``C = 0``; targets before it are landed on the
  rim branch; the path goes on free, in rho(0), in the direction P was moving (near the
  event P is smooth in C on the rim branch). A limit point of P between the last rim point
  and the event is not looked for.
* ``contact_made`` (touch-down): on the free branch of a scene with a rim, ``rho(pi) - a``
  changes sign between two points; Brent's method on the parameter brackets it and the rim
  problem at ``C = 0`` polishes it; the path goes on with the rim problem in C from
  ``C = _FIRST_CONTACT`` (``P - P_touch`` is smooth in C). With ``a < 1 - r`` the path
  starts free and touches down this way.

A path may lose and regain contact any number of times; relaxed states (past the wrinkling
onset) watch for no contact event.

**Resume.** The state of every accepted path point has a
:meth:`~shooting_ref.state.ShootingState.checkpoint`: the continuation data at that point
(parameter, step, direction, the points of the extrapolation, layout, remaining targets on
P, rho(0), V and m, counters, the rim radius and the branch: free or the rim). ``trace_path(..., resume=cp)``
continues from that point and computes everything
after it afresh, numbered on from it; the continuation is deterministic, so the states are
the ones an uninterrupted run gives. States landed or located between two accepted points
(requested states, the onset, the end) carry no checkpoint: a writer resumes from the
accepted point before them and they are found again.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from fem_torus.errors import InputError
from fem_torus.results import MODE_FAMILIES, TRACK_COUNT, instability_detail, lowest_elastic_omega2

from .checkpoint import Checkpoint
from .control import Control, path_rates
from .material import CHAIN_STOP, GENT, chain_limit, law_of
from .meridian import Model, integrate
from .multiple import (
    Layout,
    LinearSolver,
    MultipleShooting,
    better_layout,
    lane_exponents,
)
from .problems import Breakdown, make_problem
from .relaxed import RelaxedLayout, RelaxedShooting
from .rims import RIM_CODES, FreeRim, rim_item
from .search import ms_newton, nelder_mead
from .start import StartError, first_state
from .state import ShootingState, build_state, undeformed_state

log = logging.getLogger(__name__)

__all__ = ["trace_path", "Tracer"]

_PRED_TOL = 0.1  # aimed-at predictor error, relative to the step's change of X
_JUMP = 0.05  # a correction larger than this (relative to max(|Z|, 1)) left the path
_H_MAX = {0: 0.1, 1: 0.1, 2: 0.25, 3: 0.05}  # largest step in each entry of Z
# a step changes the parameter by at most this times its deviation from the undeformed value:
# P at most triples per step (rho(0) - (1 + r) ~ P, C ~ sqrt(P))
_DEV_GROWTH = {0: 2.0, 1: 2.0, 2: 2.0, 3: 0.75}
_GROW, _SHRINK, _CUT = 2.0, 0.5, 0.25
_SWITCH = 0.02  # hand over when |t_param| < _SWITCH * max |t| and falling fast
_ROOT_XTOL = 1e-12  # Brent tolerance on the continuation parameter
_RTOL_FINE = 4.0 * float(np.finfo(float).eps)  # Brent to rounding: targets on V and m
_C_FTOL = 1e-14  # a target on V or m is met when |V - target| <= _C_FTOL |target| ...
_C_TOL = 1e-12  # ... and a landing that misses by more than this relative is noted
_SINGLE_OK = math.log(1e5)  # Nelder-Mead (single shooting) where the map amplifies < 1e5
_SUBDIVIDE = 6  # halvings of the interval when a state between two points is not found
_JAC_REUSE = 1e-4  # a search's Jacobian this close to the solution serves its tangent
_KINDS = {None: 0.0, "compliant": 1.0, "rigid": 2.0}
#: extent pi - theta_w of the wrinkled region of the first relaxed state past the onset
_FIRST_EXTENT = 0.05
#: contact angle of the first rim state past a touch-down (X is smooth in C there, P - P_touch ~ C^2)
_FIRST_CONTACT = 0.02
#: first step in rho(0) of the free branch past a lift-off
_FIRST_FREE = 0.005
#: the onset must be this close to the inner equator for the relaxed states of ``relaxed``
_ONSET_AT_PI = 1e-6

_NAMES = {0: "rho(0)", 1: "eta'(0)", 2: "P", 3: "C", -1: "theta_w"}
# relaxed states are followed in theta_w (X[-1]; the last entry of their tangents) from the
# onset: X is smooth in it there (pi - theta_w ~ sqrt(P - P_onset), as C ~ sqrt(P) at the
# start); where it turns (a minimum) the hand-over of _maybe_switch takes over
_H_MAX[-1] = 0.05
_DEV_GROWTH[-1] = 1.0  # pi - theta_w at most doubles per step


@dataclass(frozen=True)
class _Hit:
    """A target crossed between two accepted points ``a`` and ``b``, ``frac`` of the way."""

    frac: float

    def take(self, tracer: Tracer, a: _Point, b: _Point) -> bool:
        """Locate the target, emit its state or event; True when the path ends there."""
        raise NotImplementedError


class _RequestedTake:
    """A requested state between two points: landed on, emitted as requested, done."""

    def take(self, tracer, a, b) -> bool:
        state = self.land(tracer, a, b)
        self.targets(tracer).remove(self.value)
        self.mark(state)
        tracer._emit(state, requested=True)
        return False


class _EndTake:
    """The end of the path between two points (requested too if it is a target)."""

    def take(self, tracer, a, b) -> bool:
        state = self.land(tracer, a, b)
        tracer.finished = True
        targets = self.targets(tracer)
        requested = self.value in targets
        if requested:
            self.mark(state)
        tracer._emit(state, requested=requested)
        if requested:
            targets.remove(self.value)
        return True


@dataclass(frozen=True)
class _Linear(_Hit):
    """A target linear in ``Z``: ``Z[idx] = value`` (P or rho(0)), landed on exactly."""

    idx: int
    value: float

    def land(self, tracer, a, b):
        return tracer._land(a, b, self.idx, self.value)

    def targets(self, tracer) -> list:
        return tracer.targets.get(self.idx, [])

    def mark(self, state) -> None:
        """(a landed state's kind stays as the state has it)"""


class _Requested(_RequestedTake, _Linear):
    """A requested state (``output.at_P``, ``output.at_rho0``)."""


class _End(_EndTake, _Linear):
    """The end of the path (``path.P_max``, ``path.rho0_max``)."""


@dataclass(frozen=True)
class _OnControl(_Hit):
    """A target on the enclosed volume V or the amount of gas m (``quantity``), landed on by a
    root-find on the continuation parameter."""

    quantity: str
    value: float

    def land(self, tracer, a, b):
        return tracer._land_on(a, b, self.quantity, self.value)

    def targets(self, tracer) -> list:
        return tracer.c_targets.get(self.quantity, [])

    def mark(self, state) -> None:
        state.kind = f"at_{self.quantity}"


class _RequestedOn(_RequestedTake, _OnControl):
    """A requested state (``output.at_V``, ``output.at_m``)."""


class _EndOn(_EndTake, _OnControl):
    """The end of the path (``path.V_max``, ``path.m_max``)."""


@dataclass(frozen=True)
class _ControlLimit(_Hit):
    """Under volume or gas control, an extremum of the control parameter along the path;
    targets between it and the larger (maximum) or smaller (minimum) end value are crossed
    twice between the two points: they are landed on before the extremum (first crossing)."""

    def take(self, tracer, a, b) -> bool:
        found = tracer._control_limit(a, b)
        if found is None:
            return False
        ext, maximum = found
        q = tracer.control.name
        ca, cb, ce = (tracer.control.value(p.state, q) for p in (a, b, ext))

        def twice(v):
            return max(ca, cb) < v <= ce if maximum else ce <= v < min(ca, cb)

        end = tracer.c_ends.get(q)
        hits = [_RequestedOn(0.0, q, v) for v in tracer.c_targets.get(q, []) if twice(v) and v != end]
        if end is not None and twice(end):
            hits.append(_EndOn(0.0, q, end))
        for hit in sorted(hits, key=lambda h: abs(h.value - ca)):
            if hit.take(tracer, a, ext):
                return True
        return False


class _Found(Exception):
    """A root-find's evaluation met its tolerance on the function (``point``)."""

    def __init__(self, point):
        super().__init__()
        self.point = point


@dataclass(frozen=True)
class _Limit(_Hit):
    """A limit point: dP/d(parameter) changes sign."""

    def take(self, tracer, a, b) -> bool:
        tracer._limit(a, b)
        return False


@dataclass(frozen=True)
class _Onset(_Hit):
    """The wrinkling onset: min(T1, T2) over the meridian reaches 0 (ends the path if asked)."""

    def take(self, tracer, a, b) -> bool:
        return tracer._wrinkling(a, b)


@dataclass(frozen=True)
class _Touch(_Hit):
    """Touch-down: on the free branch of a scene with a rim, rho(pi) falls to the rim radius."""

    def take(self, tracer, a, b) -> bool:
        return tracer._touchdown(a, b)


@dataclass(frozen=True)
class _Instability(_Hit):
    """``modes.track``: the lowest elastic omega^2 of wavenumber ``n`` and ``family`` changes
    sign (:mod:`shooting_ref.vibration`)."""

    n: int = 0
    family: str = "symmetric"

    def take(self, tracer, a, b) -> bool:
        tracer._instability(a, b, self.n, self.family)
        return False


@dataclass(frozen=True)
class _Chain(_Hit):
    """The Gent law's limit used up to ``CHAIN_STOP`` somewhere: the path stops there."""

    def take(self, tracer, a, b) -> bool:
        return tracer._chain(a, b)


def _chain_use(state, law) -> tuple[float, float]:
    """Largest (I1 - 3) / Jm of a state on its meridian points, and the angle there."""
    f = state.arrays
    use = chain_limit(f["lam1"], f["lam2"], law)
    i = int(np.argmax(use))
    return float(use[i]), float(f["theta"][i])


@dataclass
class _Point:
    """An accepted point of the path: its state, ``X`` on the current layout, the tangent
    ``dZ/ds`` (unit, along the path) and its segments' growth exponents."""

    state: ShootingState
    X: np.ndarray
    tangent: np.ndarray
    exponents: np.ndarray
    single: float = math.inf  # log of the single-shooting amplification through all segments
    full: np.ndarray | None = None  # dX/d rho(0) of a contact event's free state (all of X)
    rim: tuple | None = None  # a touch-down's rim problem and layout, to go on with

    @property
    def Z(self) -> np.ndarray:
        return self.state.Z


class _Stop(Exception):
    """The path cannot go on (the message names where and why)."""


def _lagrange(xs, ys, x):
    """Value at ``x`` of the polynomial through the points ``(xs[i], ys[i])``."""
    out = np.zeros_like(ys[0])
    for i, xi in enumerate(xs):
        w = 1.0
        for j, xj in enumerate(xs):
            if j != i:
                w *= (x - xj) / (xi - xj)
        out = out + w * ys[i]
    return out


class Tracer:
    """Follows one scene's path; :func:`trace_path` is the public entry point.

    Parameters
    ----------
    scene : Scene
    stage : fem_torus.pipeline.ResultStage
        Takes each state as it is emitted (with its checkpoint or None) and each event dict.
    method : {"newton", "nelder-mead"}, optional
        Overrides ``scene.shooting.method``.
    """

    def __init__(self, scene, stage, method=None):
        sh = scene.shooting
        rim = scene.rim
        self.scene = scene
        self.method = method or sh.method
        self.stats = {"steps": 0, "newton_iterations": 0, "step_cuts": 0, "residual_evaluations": 0}
        self._base_integrations = 0
        self.e_max = sh.e_max
        self.n_output = sh.n_output
        self.rim_kind = None if rim is None else rim.kind  # the scene's rim
        k = rim.k if self.rim_kind == "compliant" else 0.0
        radius = scene.rim_radius
        self.model = Model(scene.torus.r, scene.material.C2 or 0.0, k or 0.0, sh.rtol, sh.atol,
                           law=tuple(law_of(scene.material)), radius=radius)
        # a rim narrower than the undeformed hole: the path starts free and touches down later
        self.gap = radius is not None and radius < 1.0 - scene.torus.r
        self._set_problem(MultipleShooting(self.model, rim_item(None if self.gap else self.rim_kind)))
        self.param = 0 if self.kind is None else 3
        self.stage = stage
        self.states: list[ShootingState] = []  # the states emitted by this trace
        self.notes: list[str] = []
        at_P = sorted(scene.output.at_P)
        self.P_first = min([sh.P_first, *at_P[:1]])
        if scene.path.P_max is not None:
            self.P_first = min(self.P_first, 0.5 * scene.path.P_max)
        self.targets = {2: at_P, 0: sorted(scene.output.at_rho0)}
        self.ends = {i: v for i, v in ((2, scene.path.P_max), (0, scene.path.rho0_max)) if v is not None}
        # the load parameter (load.control): requested states and ends on V and m (control)
        self.control = Control(scene.load.control, scene.torus.r, scene.load.ambient)
        self.c_targets = {"V": sorted(scene.output.at_V), "m": sorted(scene.output.at_m)}
        self.c_ends = {q: v for q, v in (("V", scene.path.V_max), ("m", scene.path.m_max)) if v is not None}
        self.max_steps = scene.path.max_steps
        self.wrinkled = False
        self.finished = False
        self.layout: Layout | None = None
        self.h = 0.0
        self.steps = 0  # continuation steps taken (accepted)
        self.n_emitted = 0  # states emitted (or replayed) so far, = next step number
        self.n_events = 0
        self._contact: _Point | None = None  # a located touch-down, to go on from on the rim
        self._nm_note = False
        #: pressures of the emitted states nelder-mead left to Newton (ill-conditioned single
        #: shooting, and the start)
        self._nm_newton: list[float] = []
        self._nm_fell_back = False
        self._last_failure = (np.zeros(self.nz), math.inf, "")
        self._method_used = "newton"
        self._onset: _Point | None = None  # the onset, when the path goes on relaxed from it
        # modes.track: the wavenumbers and families whose lowest elastic omega^2 is followed
        spec = getattr(scene, "modes", None)
        self.track = ([(int(n), f) for n in spec.n for f in MODE_FAMILIES]
                      if spec is not None and spec.track else [])
        self._modes_of: dict = {}  # id(state) -> (state, {n: {family: ModeSet}})

    @property
    def kind(self) -> str | None:
        """The rim kind of the branch the path is on (None: free, also between contacts)."""
        return self.problem.kind

    def _set_problem(self, problem) -> None:
        """Put the path on ``problem`` (its integrations so far are counted)."""
        old = getattr(self, "problem", None)
        if old is not None:
            self.stats["residual_evaluations"] += old.integrations - self._base_integrations
        self._base_integrations = problem.integrations
        self.problem = problem
        self.nz = problem.nz
        self.single = make_problem(self.model, problem.kind) if self.method == "nelder-mead" else None

    @property
    def relaxed(self) -> bool:
        """True once the path follows relaxed (tension-field) states."""
        return isinstance(self.problem, RelaxedShooting)

    # -- bookkeeping ---------------------------------------------------------------------------
    def _emit(self, state: ShootingState, requested: bool = False,
              checkpoint: Checkpoint | None = None):
        """Number and report a state; ``checkpoint`` only for an accepted path point."""
        state.step = self.n_emitted
        state.requested = requested
        if self.method == "nelder-mead" and getattr(state, "method", "") == "newton":
            self._nm_newton.append(float(state.P))  # a state nelder-mead left to Newton
        if "dP_dV" not in state.values:  # the slope of the pressure-volume curve (control)
            rates = self._rates(state)
            dP, dV = (rates[1], rates[2]) if rates is not None else (math.nan, math.nan)
            state.values["dP_dV"] = dP / dV if dV != 0.0 else math.nan
        self.n_emitted += 1
        self.states.append(state)
        log.debug(
            "step %d: P = %.6g, rho0 = %.6g, residual %.2e", state.step, state.P, state.rho0, state.residual
        )
        self.stage.state(state, checkpoint)

    def _event(self, kind: str, state_or_P, rho0=None, theta=None, detail="") -> None:
        if isinstance(state_or_P, ShootingState):
            P, rho0 = state_or_P.P, state_or_P.rho0
        else:
            P = state_or_P
        self.n_events += 1
        ev = {"kind": kind, "P": float(P), "rho0": float(rho0), "theta": theta, "detail": detail}
        log.info("%s at P = %.10g, rho0 = %.10g%s", kind, P, rho0, f": {detail}" if detail else "")
        self.stage.event(ev)

    def _note(self, text: str, warn: bool = False) -> None:
        self.notes.append(text)
        (log.warning if warn else log.info)("%s", text)

    def _count(self, res) -> None:
        self.stats["newton_iterations"] += getattr(res, "iterations", 0)

    def _rates(self, state: ShootingState):
        """``(t, dP, dV, tz)`` of a state along its path tangent ``t`` (:func:`.control.path_rates`,
        computed once from ``state.source``; ``tz`` its entries of ``Z`` and ``theta_w``, those
        of a point's ``tangent``); None without a tangent (the undeformed state)."""
        if state.rates is None and state.source is not None:
            problem, fixed, J = state.source
            try:
                t, dP, dV = path_rates(problem, state.layout, state.X, fixed, J)
                tz = t[: problem.nz]
                if isinstance(problem, RelaxedShooting):
                    tz = np.append(tz, t[-1])
                state.rates = (t, dP, dV, tz)
            except Breakdown as exc:
                log.info("no path tangent at P = %.10g: %s", state.P, exc)
                state.rates = (None, math.nan, math.nan, None)
            state.source = None
        return state.rates

    def _control_rate(self, p: _Point, step: np.ndarray) -> float:
        """The rate of the control parameter at ``p`` per unit length of its tangent's
        ``(rho(0), eta'(0), P)``, in the direction the path moves; NaN if unknown.

        The direction is the one of the point's (oriented) tangent; where that has no such
        entries (the onset embedded in the relaxed problem), the one of ``step``, the change of
        ``(rho(0), eta'(0), P)`` to the next point."""
        rates = self._rates(p.state)
        if rates is None or rates[0] is None:
            return math.nan
        t, dP, dV, tz = rates
        size = float(np.linalg.norm(t[:3]))
        if len(tz) == len(p.tangent):
            side = float(np.dot(tz, p.tangent))
        else:
            side = float(np.dot(t[:3], p.tangent[:3]))
        if side == 0.0:
            side = float(np.dot(t[:3], step))
        if not (size > 0.0 and side != 0.0):
            return math.nan
        rate = self.control.rate(p.state.P, p.state.values["volume"], dP, dV)
        return math.copysign(1.0, side) * rate / size

    # -- solving -------------------------------------------------------------------------------
    def _point(self, X, jacobian=None) -> _Point:
        """State, tangent and growth at the converged ``X`` (raises Breakdown).

        ``jacobian`` is the search's latest ``(X_j, J, Phi)``: used for the tangent and the
        segments' growth if ``X_j`` is within ``_JAC_REUSE`` of ``X`` (the tangent is then
        exact to that relative order, ample for the predictor and the sign tests), and
        computed afresh at ``X`` otherwise.
        """
        state = build_state(self.problem, self.layout, X, self.n_output)
        state.method = self._method_used  # the search that found X (Newton for the start)
        finite = all(math.isfinite(v) for key, v in state.values.items() if not key.startswith("wrinkled_"))
        if not (state.residual <= self.e_max and finite):  # (a taut state has NaN wrinkled_from/to)
            raise Breakdown(f"dense re-integration: residual {state.residual:.3g}", math.nan)
        if jacobian is not None and (
            np.max(np.abs(jacobian[0] - X) / np.maximum(np.abs(X), 1.0)) <= _JAC_REUSE
        ):
            J, Phi = jacobian[1], jacobian[2]
            at_X = J if np.array_equal(jacobian[0], X) else None
        else:
            _, J, Phi = self.problem.jacobian(self.layout, X)
            at_X = J
        # the accurate tangent of the state's rates (dP_dV, control) is computed when needed,
        # from a Jacobian at X itself (the one above may be the search's, up to _JAC_REUSE off)
        state.source = (self.problem, self.param, at_X)
        full = LinearSolver.of(J, self.param % len(X)).tangent()
        t = np.append(full[: self.nz], full[-1]) if self.relaxed else full[: self.nz]
        # what single shooting would see: the product of the segments' sensitivities, kept
        # normalised (near P = 0 it reaches e^6700) with its log-norm summed aside
        chain, single = np.eye(4), 0.0
        for block in Phi:
            chain = block[:, :4] @ chain
            size = float(np.linalg.norm(chain))
            if not (math.isfinite(size) and size > 0.0):
                single = math.inf
                break
            single += math.log(size)
            chain /= size
        return _Point(state, np.array(X, dtype=float), t / np.linalg.norm(t), lane_exponents(Phi), single)

    def _orient(self, point: _Point, direction: float) -> None:
        """Make the tangent point along ``direction`` of the parameter."""
        if point.tangent[self.param] * direction < 0:
            point.tangent = -point.tangent

    def _search(self, X_guess, fixed: int, single: float = math.inf):
        """Newton (multiple shooting), or the paper's Nelder-Mead where single shooting is
        well conditioned; returns ``(X, jacobian)`` -- the converged ``X`` and Newton's
        latest ``(X_j, J, Phi)`` (None after Nelder-Mead) -- or None (``_last_failure`` says
        why)."""
        fixed = fixed % len(X_guess)  # (-1: theta_w of a relaxed state)
        use_nm = self.method == "nelder-mead" and not self.relaxed  # single shooting is taut only
        self._method_used = "newton"
        fallback = use_nm and single > _SINGLE_OK
        if fallback:
            use_nm = False
            self._nm_fell_back = True
        elif use_nm and self._nm_fell_back:
            self._nm_hand_over(float(X_guess[2]))
        if use_nm:
            self._method_used = "nelder-mead"
            Z0 = np.array(X_guess[: self.nz], dtype=float)
            if self.kind is None:
                Z0 = Z0[:3]
            res = nelder_mead(self.single, Z0, fixed, e_max=self.e_max)
            self.stats["residual_evaluations"] += res.evaluations
            self.stats["nelder_mead_solves"] = self.stats.get("nelder_mead_solves", 0) + 1
            if not res.success:
                self._last_failure = (res.Z, res.norm, res.message)
                return None
            try:
                return self._from_single(res.Z), None
            except Breakdown as exc:
                self._last_failure = (res.Z, res.norm, str(exc))
                return None
        try:
            res = ms_newton(self.problem, self.layout, X_guess, fixed, e_max=self.e_max)
        except Breakdown as exc:
            self._last_failure = (X_guess[: self.nz], math.inf, str(exc))
            return None
        self._count(res)
        if not res.success:
            self._last_failure = (res.X[: self.nz], res.norm, res.message)
            return None
        return res.X, res.jacobian

    def _nm_hand_over(self, P_next: float | None = None) -> None:
        """Say once which states nelder-mead left to multiple-shooting Newton: at the first
        Nelder-Mead solve after them (``P_next``), or at the end of a path that never handed
        over."""
        if self._nm_note or not (self._nm_fell_back and self._nm_newton):
            return
        self._nm_note = True
        lo, hi = min(self._nm_newton), max(self._nm_newton)
        then = (f"; Nelder-Mead from P = {P_next:.3g} on" if P_next is not None
                else "; Nelder-Mead solved none of this path")
        self._note(
            warn=True,
            text="nelder-mead: single shooting amplifies perturbations by more than 1e5 there, "
            f"so the states from P = {lo:.3g} to {hi:.3g} were solved by multiple-shooting Newton "
            f"(a derivative-free search cannot converge on that map; path.csv: method){then}",
        )

    def _from_single(self, Z) -> np.ndarray:
        """``X`` on the current layout from a single-shooting solution ``Z``."""
        end = math.pi - Z[3] if self.kind == "rigid" else math.pi
        traj = integrate(self.model, [Z[:3]], end, dense=True)
        self.stats["residual_evaluations"] += 1
        if not traj.ok:
            raise Breakdown(traj.why, traj.theta)

        def at(theta):
            theta = np.atleast_1d(theta)
            out = np.empty((4, theta.size))
            starts = np.array([s[0] for s in traj.segments])
            for i, t in enumerate(theta):
                j = max(int(np.searchsorted(starts, t, side="right")) - 1, 0)
                out[:, i] = traj.segments[j][2](t)[:4]
            return out

        return self.problem.from_single(np.asarray(Z, dtype=float), at, self.layout)

    def _solve(self, X_guess, fixed: int, near: _Point | None = None) -> _Point | None:
        """Search from ``X_guess`` with ``Z[fixed]`` held; the point, or None on failure.

        ``near`` is an accepted point close by: its conditioning decides where Nelder-Mead
        (single shooting) can be used."""
        found = self._search(X_guess, fixed, near.single if near is not None else math.inf)
        if found is None:
            return None
        X, jacobian = found
        jump = np.max(np.abs(X[: self.nz] - X_guess[: self.nz]) / np.maximum(np.abs(X[: self.nz]), 1.0))
        if jump > _JUMP or X[2] <= 0.0 or (self.nz == 4 and X[3] <= 0.0):
            # a far-off solution of the shooting equations (another branch), not the path
            self._last_failure = (X[: self.nz], 0.0, f"the search jumped by {jump:.2g}")
            return None
        try:
            return self._point(X, jacobian)
        except Breakdown as exc:
            self._last_failure = (X[: self.nz], math.inf, str(exc))
            return None

    def _fresh_slope(self, X) -> float:
        """dP/d(parameter) from a fresh Jacobian at ``X``."""
        J = self.problem.jacobian(self.layout, X)[1]
        return float(LinearSolver(J, self.param % len(X)).tangent()[2])

    # -- the path --------------------------------------------------------------------------------
    def run(self, resume=None):
        """Trace the path (after ``resume``, a :class:`~.checkpoint.Checkpoint` or its
        arrays); the stage's result gets how it ended and the work done."""
        t0 = time.perf_counter()
        completed, reason = True, ""
        try:
            if resume is None:
                undeformed = undeformed_state(self.problem, self.n_output)
                undeformed.method = "none"
                self._emit(undeformed, checkpoint=None)
                history = self._start()
            else:
                history = self._restore(Checkpoint.from_arrays(resume))
                self.stage.resumed(history[-1].state)
            self._main(history)
        except _Stop as exc:
            completed, reason = False, str(exc)
            last = self.states[-1] if self.states else None
            self._event("stopped", last if last is not None else 0.0, rho0=math.nan, detail=reason)
            log.warning("path stopped: %s", reason)
        finally:
            if self.method == "nelder-mead":
                self._nm_hand_over()
        self.stats["residual_evaluations"] += self.problem.integrations - self._base_integrations
        self._base_integrations = self.problem.integrations
        result = self.stage.result
        result.completed, result.reason, result.notes = completed, reason, list(self.notes)
        result.stats = {**self.stats, "evaluations": self.problem.evaluations,
                        "wall_s": time.perf_counter() - t0}
        return result

    def _start(self) -> list[_Point]:
        stats = {"steps": 0, "newton_iterations": 0, "step_cuts": 0, "residual_evaluations": 0}
        try:
            problem, layout, X = first_state(self.model, self.kind, self.P_first, self.e_max, stats)
        except (StartError, Breakdown) as exc:
            for key, v in stats.items():
                self.stats[key] += v
            raise _Stop(f"no first state at P = {self.P_first:.6g}: {exc}") from None
        for key, v in stats.items():
            self.stats[key] += v
        self.stats["residual_evaluations"] += problem.integrations
        self.problem = problem
        self.layout = layout
        try:
            first = self._point(X)
        except Breakdown as exc:
            raise _Stop(f"no first state at P = {self.P_first:.6g}: {exc}") from None
        self._orient(first, 1.0)
        requested = self.P_first in self.targets[2]
        if requested:
            self.targets[2].remove(self.P_first)
        for v in [v for v in self.targets[0] if v <= first.Z[0]]:
            self._note(f"output.at_rho0 = {v:g} lies below the first state: not landed")
            self.targets[0].remove(v)
        for q, values in self.c_targets.items():
            c = self.control.value(first.state, q)
            for v in [v for v in values if v <= c]:
                self._note(f"output.at_{q} = {v:g} lies below the first state ({q} = {c:.10g}): not landed")
                values.remove(v)
        self._note(
            f"the path starts at P = {self.P_first:.6g} (rho0 = {first.Z[0]:.10g}) on "
            f"{layout.describe()} shooting segments"
        )
        dev = abs(first.Z[self.param] - self.problem.undeformed[self.param])
        self.h = min(0.5 * _DEV_GROWTH[self.param] * dev, _H_MAX[self.param])
        history = [first]
        self._emit(first.state, requested=requested, checkpoint=self._checkpoint(history))
        return history

    def _predict(self, history: list[_Point], h: float) -> tuple[np.ndarray, int]:
        """Guess of ``X`` at ``parameter + h`` and the number of points it used."""
        i = self.param
        last = history[-1]
        x = last.X[i] + h
        pts = [last]
        for p in reversed(history[:-1]):
            if len(pts) == 4:
                break
            # keep the parameter strictly monotonic over the points used
            if (pts[-1].X[i] - p.X[i]) * np.sign(h) > 0:
                pts.append(p)
            else:
                break
        if len(pts) > 1:
            # extrapolate the changes from the last point: at small P they are ~1e-8 of X,
            # and rounding of the weights times X itself would swamp them
            X = last.X + _lagrange([p.X[i] for p in pts], [p.X - last.X for p in pts], x)
        else:
            # one point: scale the deformation (it grows like P, the contact angle like
            # sqrt(P), see MultipleShooting.scaled) to match the parameter's new deviation
            u = self.problem.undeformed[i]
            ratio = (x - u) / (last.X[i] - u)
            s = ratio * ratio if i == 3 else ratio
            X = self.problem.scaled(self.layout, last.X, s) if s > 0 else last.X.copy()
        X[i] = x
        return X, len(pts)

    def _limit_h(self, h: float, point: _Point) -> float:
        i = self.param
        dev = abs(point.X[i] - self.problem.undeformed[i]) if i not in (1, -1) else math.inf
        if i == -1:
            dev = math.pi - point.X[-1]  # the extent of the wrinkled region
        return math.copysign(min(abs(h), _H_MAX[i], _DEV_GROWTH[i] * dev if dev > 0 else math.inf), h)

    def _step(self, history: list[_Point], h: float):
        """One continuation step with step cuts; ``(point, next h)`` or ``(None, h)``."""
        i = self.param
        last = history[-1]
        for _ in range(40):
            if abs(h) < 1e-9 * max(1.0, abs(last.X[i])) or abs(h) < 1e-14:
                break
            X_pred, order = self._predict(history, h)
            self.stats["steps"] += 1
            point = self._solve(X_pred, i, last)
            if point is not None:
                change = np.max(np.abs(point.X - last.X))
                err = np.max(np.abs(point.X - X_pred)) / max(change, 1e-300)
                factor = (_PRED_TOL / max(err, 1e-16)) ** (1.0 / max(order, 1))
                factor = min(_GROW, max(_SHRINK, 0.9 * factor))
                log.debug("step h = %.3g: predictor error %.3g of the change (%d points)", h, err, order)
                self._orient(point, math.copysign(1.0, h))
                return point, self._limit_h(h * factor, point)
            h *= _CUT
            self.stats["step_cuts"] += 1
        return None, h

    def _main(self, history: list[_Point]) -> None:
        h = self.h
        while not self.finished:
            if self.steps >= self.max_steps:
                raise _Stop(
                    f"path.max_steps = {self.max_steps} reached at P = "
                    f"{history[-1].state.P:.6g}, rho0 = {history[-1].Z[0]:.6g}"
                )
            if self._watches("contact_lost") and self._lift_ahead(history, h):
                lift = self._liftoff(history)
                if lift is not None:
                    history, h = self._through_liftoff(history, lift)
                    if self.finished:
                        break
                    continue
            point, h = self._step(history, h)
            if point is None and self._watches("contact_lost"):
                lift = self._liftoff(history)  # the step cuts may have crawled into C = 0
                if lift is not None:
                    history, h = self._through_liftoff(history, lift)
                    if self.finished:
                        break
                    continue
            if point is None:
                Z, norm, msg = self._last_failure
                raise _Stop(
                    f"the {self.method} search did not reach e_max = {self.e_max:g} "
                    f"after step cuts beyond P = {history[-1].state.P:.8g}, "
                    f"rho0 = {history[-1].Z[0]:.8g} ({msg}; residual {norm:.3g})"
                )
            self.steps += 1
            prev = history[-1]
            history.append(point)
            del history[:-6]
            if self._advance(prev, point):
                if self._contact is not None:  # touch-down: on with the rim problem
                    history = self._go_rim(self._contact)
                    self._contact = None
                    h = self.h
                    if self.finished:
                        break
                    continue
                if self._onset is None:
                    break
                history = self._go_relaxed(self._onset)  # on past the onset, relaxed
                self._onset = None
                h = self.h
                continue
            h = self._maybe_switch(prev, point, h)
            self._relayout(history)
            self.h = h
            self._emit(point.state, checkpoint=self._checkpoint(history))

    def _relayout(self, history: list[_Point]) -> None:
        """Re-choose the segments from the last point's growth if the layout is off."""
        if self.relaxed:
            return  # the layout is kept past the onset (shooting_ref.relaxed)
        last = history[-1]
        C = float(last.X[3]) if self.nz == 4 else 0.0
        new = better_layout(self.problem, self.layout, C, last.exponents)
        if new is None:
            return
        try:
            moved = [self.problem.resample(self.layout, p.X, new) for p in history]
        except Breakdown:
            return  # keep the old layout: it still converged
        log.debug(
            "layout %s -> %s segments at P = %.4g", self.layout.describe(), new.describe(), last.state.P
        )
        for p, X in zip(history, moved, strict=True):
            p.X = X
        self.layout = new
        # exponents per new segment: spread the old ones proportionally (a fresh estimate comes
        # with the next point)
        last.exponents = np.full(new.n_lanes, float(np.sum(last.exponents)) / new.n_lanes)

    def _maybe_switch(self, prev: _Point, point: _Point, h: float) -> float:
        t = point.tangent
        i = self.param
        if self.kind == "compliant" and i == 3 and abs(t[0]) > abs(t[3]) and not self.relaxed:
            j = 0
            self._note(
                f"continuing in rho(0) from P = {point.state.P:.6g}: it now changes faster "
                "along the path than the contact angle C (which has a maximum further on)"
            )
        else:
            falling = abs(t[i]) < 0.7 * abs(prev.tangent[i])
            if abs(t[i]) >= _SWITCH * np.max(np.abs(t)) or not falling:
                return h
            j = int(np.argmax(np.abs(t)))
            if self.relaxed and j == len(t) - 1:
                j = -1  # theta_w (the last entry of a relaxed tangent and of X)
            self._note(
                f"continuing in {_NAMES[j]} from P = {point.state.P:.6g}: d{_NAMES[i]}/ds has "
                f"fallen to {abs(t[i]) / np.max(np.abs(t)):.1%} of the fastest entry "
                f"({_NAMES[i]} approaches an extremum along the path)"
            )
        self.param = j
        for p in (prev, point):
            self._orient(p, math.copysign(1.0, t[j]))
        return math.copysign(min(abs(h * t[j] / t[i]), _H_MAX[j]), t[j])

    # -- what happens between two accepted points ---------------------------------------------
    def _advance(self, a: _Point, b: _Point) -> bool:
        """Land on every target between ``a`` and ``b`` and emit them; True at the end."""
        hits: list[_Hit] = []
        for idx, values in self.targets.items():
            qa, qb = a.X[idx], b.X[idx]
            for v in values:
                if min(qa, qb) < v <= max(qa, qb) and self.ends.get(idx) != v:
                    hits.append(_Requested((v - qa) / (qb - qa), idx, v))
        for idx, v in self.ends.items():
            qa, qb = a.X[idx], b.X[idx]
            if min(qa, qb) < v <= max(qa, qb):
                hits.append(_End((v - qa) / (qb - qa), idx, v))
        if self._watches("contact_made"):
            ga, gb = (self.problem.rim.margin(p.state, self.model) for p in (a, b))
            if ga > 0.0 >= gb:
                hits.append(_Touch(ga / (ga - gb)))
        ma, mb = a.state.taut_margin, b.state.taut_margin
        if not self.wrinkled and ma > 0.0 >= mb:
            hits.append(_Onset(ma / (ma - mb)))
        if a.tangent[2] * b.tangent[2] < 0:
            sa, sb = a.tangent[2], b.tangent[2]
            hits.append(_Limit(sa / (sa - sb)))
        if self.model.law[0] == GENT:
            ca, cb = _chain_use(a.state, self.model.law)[0], _chain_use(b.state, self.model.law)[0]
            if ca < CHAIN_STOP <= cb:
                hits.append(_Chain((CHAIN_STOP - ca) / (cb - ca)))
        for n, family in self.track:
            fa, fb = (self._lowest_elastic(p.state, n, family) for p in (a, b))
            if (fa > 0.0) != (fb > 0.0):
                hits.append(_Instability(fa / (fa - fb), n, family))
        self._control_hits(a, b, hits)
        for hit in sorted(hits, key=lambda h: h.frac):  # stable: ties in the order above
            if hit.take(self, a, b):
                return True
        return False

    def _lowest_elastic(self, state: ShootingState, n: int, family: str) -> float:
        """The lowest omega^2 of wavenumber ``n`` and ``family`` at ``state`` without the
        rigid-body modes (:func:`fem_torus.results.lowest_elastic_omega2`); the modes of a state are
        computed once per wavenumber."""
        from .vibration import modes

        held = self._modes_of.get(id(state))
        if held is None or held[0] is not state:
            if len(self._modes_of) > 64:  # (the states of the last few steps suffice)
                self._modes_of.clear()
            held = self._modes_of[id(state)] = (state, {})
        sets = held[1]
        if n not in sets:
            sets[n] = {m.family: m for m in modes(state, n=(n,), count=TRACK_COUNT,
                                                  scene=self.scene)}
        w = lowest_elastic_omega2(sets[n][family], state.arrays, self.model.r)
        if math.isnan(w):
            raise _Stop(f"modes.track: no elastic mode among the {TRACK_COUNT} lowest of n = {n}, "
                        f"{family} at P = {state.P:.8g}")
        return w

    def _instability(self, a: _Point, b: _Point, n: int, family: str) -> None:
        """Locate where the lowest elastic omega^2 of ``n`` and ``family`` vanishes between
        ``a`` and ``b`` (Brent's method on the continuation parameter); emit the event."""
        p = self._root(a, b, lambda q: self._lowest_elastic(q.state, n, family))
        self._event("instability", p.state, detail=instability_detail(n, family))

    def _control_hits(self, a: _Point, b: _Point, hits: list[_Hit]) -> None:
        """The targets on V and m between ``a`` and ``b`` and, under volume or gas control, an
        extremum of the control parameter (none of them under pressure control without them)."""
        ctl = self.control
        for q, values in self.c_targets.items():
            if not values:
                continue
            qa, qb = ctl.value(a.state, q), ctl.value(b.state, q)
            for v in values:
                if min(qa, qb) < v <= max(qa, qb) and self.c_ends.get(q) != v:
                    hits.append(_RequestedOn((v - qa) / (qb - qa), q, v))
        for q, v in self.c_ends.items():
            qa, qb = ctl.value(a.state, q), ctl.value(b.state, q)
            if min(qa, qb) < v <= max(qa, qb):
                hits.append(_EndOn((v - qa) / (qb - qa), q, v))
        if ctl.kind != "pressure":
            step = b.X[:3] - a.X[:3]
            ra, rb = self._control_rate(a, step), self._control_rate(b, step)
            if ra * rb < 0.0:
                hits.append(_ControlLimit(ra / (ra - rb)))

    def _interp(self, a: _Point, b: _Point, frac: float) -> np.ndarray:
        return a.X + frac * (b.X - a.X)

    def _land(self, a: _Point, b: _Point, idx: int, value: float) -> ShootingState:
        """The state with ``Z[idx] = value`` between ``a`` and ``b``."""
        frac = (value - a.X[idx]) / (b.X[idx] - a.X[idx])
        guess = self._interp(a, b, frac)
        guess[idx] = value
        point = self._solve(guess, idx, b)
        if point is None:  # root-find on the continuation parameter instead
            point = self._root(a, b, lambda p: p.X[idx] - value)
        return point.state

    def _solve_at(self, a: _Point, b: _Point, sigma: float, depth: int = 0) -> _Point:
        """The state with the continuation parameter at ``sigma`` between ``a`` and ``b``.

        The guess interpolates ``a`` and ``b`` linearly. Two accepted points can lie far apart
        (the step grows while the predictor is good), and between them a straight line can
        be too poor a guess; then the interval is halved towards ``sigma`` (a state solved
        half way serves as the nearer end), up to ``_SUBDIVIDE`` times.
        """
        i = self.param
        frac = (sigma - a.X[i]) / (b.X[i] - a.X[i])
        guess = self._interp(a, b, frac)
        guess[i] = sigma
        point = self._solve(guess, i, b)
        if point is not None:
            return point
        if depth < _SUBDIVIDE:
            near = self._solve_at(a, b, 0.5 * (a.X[i] + sigma), depth + 1)
            return self._solve_at(near, b, sigma, depth + 1)
        Z, norm, msg = self._last_failure
        raise _Stop(
            f"no state at {_NAMES[i]} = {sigma:.10g} between P = {a.state.P:.8g} "
            f"and {b.state.P:.8g} ({msg}; residual {norm:.3g})"
        )

    def _root(self, a: _Point, b: _Point, fun, ftol: float | None = None) -> _Point:
        """Brent's method on the continuation parameter for ``fun(point) = 0``.

        With ``ftol`` the root is taken to rounding of the parameter, or until ``|fun| <=
        ftol`` (a target on V or m, met to ~1e-14 relative)."""
        i = self.param
        cache = {}

        def g(sigma):
            p = self._solve_at(a, b, sigma)
            cache[sigma] = p
            f = fun(p)
            if ftol is not None and abs(f) <= ftol:
                raise _Found(p)
            return f

        fa, fb = fun(a), fun(b)
        if fa == 0.0:
            return a
        if fa * fb > 0.0:
            raise _Stop("root-finding between two states found no sign change")
        if ftol is None:
            sigma = brentq(g, a.X[i], b.X[i], xtol=_ROOT_XTOL * max(1.0, abs(a.X[i])), rtol=1e-14)
        else:
            try:
                sigma = brentq(g, a.X[i], b.X[i], xtol=1e-300, rtol=_RTOL_FINE, maxiter=200)
            except _Found as found:
                return found.point
        return cache.get(sigma) or self._solve_at(a, b, sigma)

    def _land_on(self, a: _Point, b: _Point, quantity: str, value: float) -> ShootingState:
        """The state with V or m (``quantity``) at ``value`` between ``a`` and ``b``."""
        ctl = self.control
        p = self._root(a, b, lambda q: ctl.value(q.state, quantity) - value, ftol=_C_FTOL * abs(value))
        if p is a:  # (the target is a's value: a new state there, not a's again)
            p = self._solve_at(a, b, a.X[self.param])
        miss = abs(ctl.value(p.state, quantity) - value)
        if miss > _C_TOL * abs(value):
            self._note(f"{quantity} = {value:g} landed on to {miss / abs(value):.2g} relative only "
                       f"(P = {p.state.P:.10g})", warn=True)
        return p.state

    def _limit(self, a: _Point, b: _Point) -> None:
        i = self.param
        try:
            sa, sb = self._fresh_slope(a.X), self._fresh_slope(b.X)
        except Breakdown:
            return
        if sa * sb > 0.0:
            return
        slopes = {}

        def g(sigma):
            p = self._solve_at(a, b, sigma)
            slopes[sigma] = p
            return self._fresh_slope(p.X)

        sigma = brentq(g, a.X[i], b.X[i], xtol=_ROOT_XTOL * max(1.0, abs(a.X[i])), rtol=1e-14)
        p = slopes.get(sigma) or self._solve_at(a, b, sigma)
        kind = "maximum" if sa * np.sign(b.X[i] - a.X[i]) > 0 else "minimum"
        if self.control.kind != "pressure":  # a smooth extremum of P, not a limit point
            self._event(
                f"pressure_{kind}",
                p.state,
                detail=f"dP/ds = 0 at V = {p.state.values['volume']:.10g}: a smooth extremum of P "
                f"under volume or gas control (the limit point of pressure control; dP/d{_NAMES[i]} "
                f"= 0 at {_NAMES[i]} = {sigma:.10g})",
            )
            return
        self._event(
            "limit_point",
            p.state,
            detail=f"P {kind}: dP/d{_NAMES[i]} = 0 at {_NAMES[i]} = {sigma:.10g} "
            f"(l1_pi = {p.state.values['l1_pi']:.6g})",
        )

    def _control_limit(self, a: _Point, b: _Point):
        """Locate an extremum of the control parameter (V or m) between ``a`` and ``b``: the
        root of its rate along the tangent ``dX / d(parameter)``, by Brent's method; emit the
        event. Returns ``(point, maximum)``, or None where the fresh rates at ``a`` and ``b``
        show no sign change."""
        i = self.param
        ctl = self.control

        def rate(state, rates):
            return ctl.rate(state.P, state.values["volume"], rates[1], rates[2])

        try:
            sa = rate(a.state, path_rates(self.problem, self.layout, a.X, i))
            sb = rate(b.state, path_rates(self.problem, self.layout, b.X, i))
        except Breakdown:
            return None
        if sa * sb > 0.0:
            return None
        points = {}

        def g(sigma):
            p = self._solve_at(a, b, sigma)
            points[sigma] = p
            rates = self._rates(p.state)
            if rates is None or rates[0] is None:
                raise _Stop(f"no path tangent at {_NAMES[i]} = {sigma:.10g} (P = {p.state.P:.10g})")
            return rate(p.state, rates)

        sigma = brentq(g, a.X[i], b.X[i], xtol=_ROOT_XTOL * max(1.0, abs(a.X[i])), rtol=1e-14)
        p = points.get(sigma) or self._solve_at(a, b, sigma)
        kind = "maximum" if sa * np.sign(b.X[i] - a.X[i]) > 0 else "minimum"
        self._event(
            "limit_point",
            p.state,
            detail=f"{ctl.word} {kind}: d{ctl.name}/ds = 0 at {ctl.name} = {ctl.value(p.state):.10g} "
            f"(load.control = {ctl.kind!r}; d{ctl.name}/d{_NAMES[i]} = 0 at {_NAMES[i]} = {sigma:.10g})",
        )
        return p, kind == "maximum"

    def _chain(self, a: _Point, b: _Point) -> bool:
        """Locate the state where (I1 - 3) / Jm reaches ``CHAIN_STOP``, emit it and stop."""
        p = self._root(a, b, lambda q: CHAIN_STOP - _chain_use(q.state, self.model.law)[0])
        st = p.state
        use, theta = _chain_use(st, self.model.law)
        self._emit(st)
        self._event("chain_limit", st, theta=theta,
                    detail=f"I1 - 3 = {use:.4g} Jm at theta = {theta:.6g}: the path stops before "
                    "the limiting chain extensibility of the Gent law")
        self.finished = True
        raise _Stop(f"I1 - 3 reached {CHAIN_STOP:g} Jm (the Gent law's limiting chain extensibility) "
                    f"at P = {st.P:.6g}, rho0 = {st.Z[0]:.6g}")

    def _wrinkling(self, a: _Point, b: _Point) -> bool:
        p = self._root(a, b, lambda q: q.state.taut_margin)
        st = p.state
        which = "T1_min" if st.values["T1_min"] <= st.values["T2_min"] else "T2_min"
        theta = st.where[which]
        fields = st.arrays
        lam1 = float(np.interp(theta, fields["theta"], fields["lam1"]))
        lam2 = float(np.interp(theta, fields["theta"], fields["lam2"]))
        self.wrinkled = True
        stop = self.scene.path.stop_at_wrinkling
        relax = not stop and getattr(self.scene.material, "wrinkling", "relaxed") == "relaxed"
        if stop:
            self.finished = True
        self._emit(st, requested=True)
        self._event(
            "wrinkling_onset",
            st,
            theta=theta,
            detail=f"{which[:2]} = 0 at theta = {theta:.8g} (lam1 = {lam1:.8g}, lam2 = {lam2:.8g})",
        )
        if relax:
            why = ""
            if self.kind == "rigid":
                why = "the rigid rim"
            elif which != "T2_min" or abs(theta - math.pi) > _ONSET_AT_PI:
                why = f"an onset with {which[:2]} = 0 at theta = {theta:.6g}"
            if why:
                self.finished = True
                raise _Stop(
                    f"wrinkling onset at P = {st.P:.8g}: relaxed states are built for T2 = 0 first "
                    f"at the inner equator of the free or compliant rim, not for {why}; the path "
                    "stops at the onset (material.wrinkling = none continues unrelaxed)"
                )
            self._onset = p
            return True
        return stop

    def _go_relaxed(self, onset: _Point) -> list[_Point]:
        """Switch to relaxed states at the onset; the history to go on from.

        The onset is a (degenerate) relaxed state with ``theta_w = pi``; the first relaxed
        state is solved with ``theta_w = pi - _FIRST_EXTENT`` held, from the onset's meridian,
        and the path then goes on in ``theta_w`` (decreasing) through the two.
        """
        old, old_layout = self.problem, self.layout
        problem = RelaxedShooting(self.model, self.kind)
        layout = RelaxedLayout(old_layout.free, old_layout.contact)
        try:
            res = old.integrate(old_layout, onset.X, dense=True)
        except Breakdown as exc:
            raise _Stop(f"no relaxed state past the wrinkling onset at P = {onset.state.P:.8g}: "
                        f"{exc}") from None

        def at(theta):
            return old.evaluate(old_layout, onset.X, res, theta)

        Z = onset.X[: self.nz]
        self.problem, self.layout = problem, layout
        self.param, direction = -1, -1.0
        # at the onset d theta_w / dP is infinite: the unit tangent is along theta_w alone
        tangent = np.zeros(self.nz + 1)
        tangent[-1] = direction
        embedded = _Point(onset.state, problem.from_meridian(Z, at, layout, math.pi), tangent, None,
                          onset.single)  # fmt: skip
        guess = problem.from_meridian(Z, at, layout, math.pi - _FIRST_EXTENT)
        found = self._search(guess, problem.tw_index(layout))
        first = None
        if found is not None:
            try:
                first = self._point(*found)
            except Breakdown as exc:
                self._last_failure = (found[0][: self.nz], math.inf, str(exc))
        if first is None:
            _, norm, msg = self._last_failure
            raise _Stop(
                f"no relaxed state past the wrinkling onset at P = {onset.state.P:.8g} "
                f"({msg}; residual {norm:.3g})"
            )
        self._orient(first, direction)
        self._note(
            f"past the wrinkling onset (P = {onset.state.P:.8g}) the path continues with relaxed "
            "(tension-field) states, hoop-wrinkled on [theta_w, pi], followed in theta_w "
            "(material.wrinkling = relaxed)"
        )
        self.h = -_FIRST_EXTENT
        self.steps += 1
        history = [embedded, first]
        if self._advance(embedded, first):
            return history
        self._emit(first.state, checkpoint=self._checkpoint(history))
        return history

    # -- contact that ends and begins ------------------------------------------------------------
    def _watches(self, kind: str) -> bool:
        """True if the branch the path is on ends at the event ``kind`` (taut branches of a
        scene with a rim; relaxed states are followed on their own problem)."""
        return self.rim_kind is not None and not self.relaxed and self.problem.rim.watches == kind

    def _lift_ahead(self, history: list[_Point], h: float) -> bool:
        """True if the step ``h`` from the last point is predicted to take C through 0."""
        last = history[-1]
        if last.tangent[3] >= 0.0:
            return False
        X_pred, _ = self._predict(history, h)
        # C ~ sqrt(P_lift - P): stepping on, the path would crawl into C = 0
        return X_pred[3] <= 0.0

    def _meridian(self, problem, layout, X):
        """The meridian ``theta -> (rho, eta, rho', eta')`` of the solution ``X``."""
        res = problem.integrate(layout, X, dense=True)
        return lambda theta: problem.evaluate(layout, X, res, theta)

    def _rim_problem(self) -> MultipleShooting:
        return MultipleShooting(self.model, rim_item(self.rim_kind))

    def _event_point(self, rim, rim_layout, X_rim, tangent) -> tuple[_Point, MultipleShooting, Layout]:
        """The event's state as a free state, from the rim problem's solution ``X_rim`` at
        ``C = 0`` (there it *is* a free state with ``rho(pi) = a``, ``rho'(pi) = 0``).

        Returns the point (its ``X`` the free one, its tangent ``tangent``), the free problem
        and its layout.
        """
        free = MultipleShooting(self.model, FreeRim())
        layout = Layout(rim_layout.free, None)
        X_f = free.from_single(X_rim[:3], self._meridian(rim, rim_layout, X_rim), layout)
        state = build_state(free, layout, X_f, self.n_output)
        state.method = self._method_used
        if not state.residual <= self.e_max:
            raise Breakdown(f"the free state at the contact event has residual {state.residual:.3g}",
                            math.pi)
        _, J, Phi = free.jacobian(layout, X_f)
        state.source = (free, 0, J)
        point = _Point(state, X_f, np.array(tangent, dtype=float), lane_exponents(Phi))
        point.full = LinearSolver(J, 0).tangent()  # dX / d rho(0) along the free branch
        return point, free, layout

    def _liftoff(self, history: list[_Point]):
        """Locate the lift-off past the last point of a rim branch: the rim problem's state
        with ``C = 0`` held (the free problem with ``rho(pi) = a``, P an unknown), from the
        extrapolation of the last points to ``C = 0``.

        Returns ``(rim point at C = 0, free point)`` or None (not found: the path goes on).
        """
        last = history[-1]
        pts = [last]
        for p in reversed(history[:-1]):
            if len(pts) == 4 or not p.X[3] > pts[-1].X[3]:
                break
            pts.append(p)
        if len(pts) > 1:
            guess = last.X + _lagrange([p.X[3] for p in pts], [p.X - last.X for p in pts], 0.0)
        else:
            guess = last.X.copy()
        guess[3] = 0.0
        found = self._search(guess, 3)
        if found is None:
            return None
        X, _ = found
        Zs = slice(0, 3)
        jump = np.max(np.abs(X[Zs] - last.X[Zs]) / np.maximum(np.abs(X[Zs]), 1.0))
        if jump > _JUMP or X[2] <= 0.0:
            return None
        try:
            free_pt, free, layout = self._event_point(self.problem, self.layout, X, last.tangent)
        except Breakdown as exc:
            log.info("no lift-off state from P = %.10g: %s", last.state.P, exc)
            return None
        rim_pt = _Point(free_pt.state, np.array(X, dtype=float), last.tangent.copy(), None, last.single)
        return rim_pt, (free_pt, free, layout)

    def _contact_event(self, kind: str, state) -> None:
        a = self.model.rim_radius
        what = "lifts off the rim" if kind == "contact_lost" else "touches down on the rim"
        self._event(kind, state, theta=math.pi,
                    detail=f"the membrane {what} (rho(pi) = a = {a:.10g}; contact angle 0)")

    def _through_liftoff(self, history: list[_Point], lift):
        """Targets up to the lift-off, its state and event, then the free branch from it."""
        rim_pt, (free_pt, free, layout) = lift
        prev = history[-1]
        self.steps += 1
        if self._advance(prev, rim_pt):  # a target or the path's end before the lift-off
            if self._onset is not None:
                history = self._go_relaxed(self._onset)
                self._onset = None
                return history, self.h
            self.finished = True
            return history, self.h
        P_lift = free_pt.state.P
        self._set_problem(free)
        self.layout = layout
        self.param = 0
        # the path goes on in P's direction on the rim branch (P - P_lift ~ C^2 there)
        direction = math.copysign(1.0, (P_lift - prev.state.P) * free_pt.full[2])
        free_pt.tangent = free_pt.full[: self.nz] / np.linalg.norm(free_pt.full[: self.nz])
        self._orient(free_pt, direction)
        self._emit(free_pt.state)
        self._contact_event("contact_lost", free_pt.state)
        self._note(f"the membrane lifts off the rim at P = {P_lift:.10g}: the path goes on free, in rho(0)")
        first, h0 = self._first_past(lambda h: free_pt.X + h * free_pt.full, direction * _FIRST_FREE,
                                     0, free_pt, 8, f"free state past the lift-off at P = {P_lift:.10g}")
        self._orient(first, direction)
        self.steps += 1
        history = [free_pt, first]
        if self._advance(free_pt, first):
            if self._contact is not None:
                history = self._go_rim(self._contact)
                self._contact = None
            return history, self.h
        self.h = self._limit_h(h0, first)
        self._emit(first.state, checkpoint=self._checkpoint(history))
        return history, self.h

    def _first_past(self, guess_at, h: float, fixed: int, near: _Point, tries: int, what: str):
        """The first point past a contact event: solved from ``guess_at(h)`` with ``Z[fixed]``
        held, ``h`` cut by ``_CUT`` up to ``tries`` times; ``(point, h)``.

        Raises
        ------
        _Stop
            When no try converges ("no {what} (...)").
        """
        for _ in range(tries):
            first = self._solve(guess_at(h), fixed, near)
            if first is not None:
                return first, h
            h *= _CUT
        _, norm, msg = self._last_failure
        raise _Stop(f"no {what} ({msg}; residual {norm:.3g})")

    def _touchdown(self, a: _Point, b: _Point) -> bool:
        """Locate the touch-down between two free points (rho(pi) - a changes sign), emit it
        and hand over to the rim problem (``_go_rim``)."""
        rim_a = self.model.rim_radius
        p = self._root(a, b, lambda q: q.state.values["rho_pi"] - rim_a)
        # polish: the rim problem at C = 0 held is the free problem with rho(pi) = a exactly
        rim = self._rim_problem()
        layout = Layout(self.layout.free, () if rim.rim.contact_lanes else None)
        at = self._meridian(self.problem, self.layout, p.X)
        Z = np.append(p.X[:3], 0.0)
        guess = rim.from_single(Z, at, layout)
        try:
            res = ms_newton(rim, layout, guess, 3, e_max=self.e_max)
        except Breakdown as exc:
            raise _Stop(f"touch-down at P = {p.state.P:.10g}: no rim state at C = 0 ({exc})") from None
        if not res.success:
            raise _Stop(f"touch-down at P = {p.state.P:.10g}: no rim state at C = 0 ({res.message})")
        self._count(res)
        point, _, _ = self._event_point(rim, layout, res.X, p.tangent)
        self._emit(point.state)
        self._contact_event("contact_made", point.state)
        self._contact = _Point(point.state, res.X, p.tangent, None, p.single)
        self._contact.rim = (rim, layout)
        return True

    def _go_rim(self, event: _Point) -> list[_Point]:
        """Switch to the rim problem at the touch-down; the history to go on from.

        The touch-down is the rim state with ``C = 0``; the first rim state is solved with
        ``C = _FIRST_CONTACT`` held from the event's meridian, and the path goes on in C
        (growing): X is smooth in C there, ``P - P_touch ~ C^2``.
        """
        rim, layout = event.rim
        self._set_problem(rim)
        self.layout = layout
        self.param, direction = 3, 1.0
        self._note(f"the membrane touches down on the rim at P = {event.state.P:.10g}: the path goes "
                   "on with the rim problem, in the contact angle C")
        tangent = np.zeros(self.nz)
        tangent[3] = direction
        embedded = _Point(event.state, event.X, tangent, None, event.single)
        at = self._meridian(rim, layout, event.X)
        first, C1 = self._first_past(lambda C: rim.from_single(np.append(event.X[:3], C), at, layout),
                                     _FIRST_CONTACT, 3, embedded, 6,
                                     f"rim state past the touch-down at P = {event.state.P:.10g}")
        self._orient(first, direction)
        self.steps += 1
        self.h = C1
        history = [embedded, first]
        if self._advance(embedded, first):
            self.finished = self._onset is None or self.finished
            if self._onset is not None:
                history = self._go_relaxed(self._onset)
                self._onset = None
            return history
        self._emit(first.state, checkpoint=self._checkpoint(history))
        return history

    # -- checkpoints -------------------------------------------------------------------------------
    def _checkpoint(self, history: list[_Point]) -> Checkpoint:
        """The continuation state after the last accepted point (see the module notes)."""
        pts = history[-4:]
        m = self.model
        stats = {k: float(v) for k, v in self.stats.items()}
        stats["residual_evaluations"] += float(self.problem.integrations - self._base_integrations)
        return Checkpoint(
            kind=_KINDS[self.rim_kind], branch=self.problem.rim.code, radius=m.rim_radius,
            r=m.r, C2=m.C2, law=np.array(m.law, dtype=float), k=m.k, rtol=m.rtol, atol=m.atol,
            e_max=self.e_max, n_output=float(self.n_output),
            nelder_mead=float(self.method == "nelder-mead"), P_first=self.P_first,
            param=float(self.param), h=float(self.h), steps=float(self.steps),
            n_states=float(self.n_emitted + 1),  # the point itself is emitted next
            n_events=float(self.n_events),
            layout_free=np.array(self.layout.free, dtype=float),
            layout_contact=np.array(self.layout.contact if self.layout.contact is not None
                                    else [], float),
            history_X=np.array([p.X for p in pts]),
            history_tangent=np.array([p.tangent for p in pts]),
            exponents=np.array(history[-1].exponents, dtype=float),
            single=float(history[-1].single),
            targets_P=np.array(self.targets[2], dtype=float),
            targets_rho0=np.array(self.targets[0], dtype=float),
            targets_V=np.array(self.c_targets["V"], dtype=float),
            targets_m=np.array(self.c_targets["m"], dtype=float),
            wrinkled=float(self.wrinkled), relaxed=float(self.relaxed),
            layout_wrinkled=np.array(getattr(self.layout, "wrinkled", ()), dtype=float),
            nm_note=float(self._nm_note), stats=stats)

    def _restore(self, cp: Checkpoint) -> list[_Point]:
        """Rebuild the tracer's state from a checkpoint; the history of the extrapolation."""
        m = self.model
        mine = {"kind": _KINDS[self.rim_kind], "r": m.r, "C2": m.C2, "k": m.k, "rtol": m.rtol,
                "atol": m.atol, "e_max": self.e_max, "n_output": float(self.n_output),
                "nelder_mead": float(self.method == "nelder-mead")}  # fmt: skip
        names = {"kind": "rim.kind", "r": "torus.r", "C2": "material.C2", "k": "rim.k",
                 "rtol": "shooting.rtol", "atol": "shooting.atol", "e_max": "shooting.e_max",
                 "n_output": "shooting.n_output", "nelder_mead": "shooting.method"}  # fmt: skip
        for key, v in mine.items():
            if float(getattr(cp, key)) != v:
                raise InputError(f"resume: {names[key]} differs from the checkpointed path")
        if cp.law is not None and tuple(float(v) for v in cp.law) != m.law:
            raise InputError("resume: the [material] table differs from the checkpointed path")
        self.P_first = float(cp.P_first)
        self.param = int(cp.param)
        self.h = float(cp.h)
        self.steps = int(cp.steps)
        self.n_emitted = int(cp.n_states)  # the next step number
        self.n_events = int(cp.n_events)
        if cp.radius is not None and float(cp.radius) != m.rim_radius:
            raise InputError("resume: rim.radius differs from the checkpointed path")
        if cp.branch is not None:  # the problem the path is on (free between contacts, or the rim)
            self._set_problem(MultipleShooting(self.model, RIM_CODES[float(cp.branch)]()))
        contact = (tuple(float(v) for v in cp.layout_contact) if self.problem.rim.contact_lanes
                   else None)
        self.layout = Layout(tuple(float(v) for v in cp.layout_free), contact)
        if cp.relaxed:
            if getattr(self.scene.material, "wrinkling", "relaxed") != "relaxed" or self.kind == "rigid":
                raise InputError("resume: the checkpoint is a relaxed state past the wrinkling onset, "
                                 "and this scene does not continue relaxed (material.wrinkling)")
            self.problem = RelaxedShooting(self.model, self.kind)
            self.layout = RelaxedLayout(self.layout.free, contact,
                                        tuple(float(v) for v in cp.layout_wrinkled))
        self.targets = {2: [float(v) for v in cp.targets_P], 0: [float(v) for v in cp.targets_rho0]}
        self.c_targets = {"V": [float(v) for v in cp.targets_V], "m": [float(v) for v in cp.targets_m]}
        self.wrinkled = bool(cp.wrinkled)
        self._nm_note = bool(cp.nm_note)
        for key, value in cp.stats.items():
            self.stats[key] = int(value)
        history = []
        for X, t in zip(cp.history_X, cp.history_tangent, strict=True):
            state = build_state(self.problem, self.layout, X, self.n_output)
            state.source = (self.problem, self.param, None)  # (its rates: only if asked for)
            history.append(_Point(state, np.array(X, dtype=float), np.array(t, dtype=float), None))
        history[-1].exponents = np.array(cp.exponents, dtype=float)
        history[-1].single = float(cp.single)
        self._base_integrations = self.problem.integrations
        return history


def trace_path(scene, on_state=None, on_event=None, *, method: str | None = None, resume=None):
    """Trace the inflation path of ``scene`` with the shooting method.

    Parameters
    ----------
    scene : fem_torus.scene.Scene
        Torus, material, rim, path end, requested states and ``[shooting]`` controls.
    on_state : callable, optional
        Called with each complete state (``fem_torus.results.PathState``) as soon as it
        converges (path order).
    on_event : callable, optional
        Called with each event dict (``kind, P, rho0, theta, detail``).
    method : {"newton", "nelder-mead"}, optional
        Overrides ``scene.shooting.method``.
    resume : Checkpoint or dict, optional
        The checkpoint of an accepted path point (``state.checkpoint``, a
        :class:`~shooting_ref.checkpoint.Checkpoint`, or its ``to_arrays()`` as read back
        from ``checkpoint.npz``): continue the path after it (same physics and tolerances;
        the path's ends and targets still to come are the checkpoint's). Everything after it
        is computed afresh; only the new states are emitted and returned, numbered on from
        the checkpointed state.

    Returns
    -------
    fem_torus.results.PathResult
        The results contract's one result type: ``states``, ``events``, ``completed``,
        ``reason``, ``scene``, ``notes`` and ``stats`` (``steps`` tried,
        ``newton_iterations``, ``step_cuts``, ``residual_evaluations``, ``evaluations``:
        segment trajectories integrated, ``wall_s``).

    Notes
    -----
    The states are handed out through the result stage of ``fem_torus.pipeline``, which
    completes each converged state the same way for both solvers (the column order, the
    tension-field check of its stretches, ``unrelaxed``, the wrinkled-region events); the
    solution itself is this package's alone.

    Examples
    --------
    >>> from fem_torus.scene import load_scene
    >>> from shooting_ref import trace_path
    >>> result = trace_path(load_scene("paper-free-C0.3"))  # doctest: +SKIP
    >>> [round(s.P, 6) for s in result.states if s.requested]  # doctest: +SKIP
    """
    from fem_torus.pipeline import ResultStage

    stage = ResultStage(scene, on_state, on_event)
    return Tracer(scene, stage, method).run(resume)
