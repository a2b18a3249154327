"""Path following for the shooting reference: ``trace_path``.

The path is a curve ``R(Z) = 0`` in the space of shooting vectors ``Z`` (``problems``). It
is followed in a natural parameter, the paper's choice -- ``rho(0)`` for free and compliant
inflation, the contact angle ``C`` for the rigid rim -- with the next guess extrapolated by a
cubic through the last four states and an adaptive step. If the natural parameter stops
being monotonic along the path (the tangent turns away from it), the entry of ``Z`` that
changes fastest becomes the parameter from there on (local parametrisation), and a note
says so.

Requested pressures and radii are landed on by solving with that entry of ``Z`` held at the
target (exact, not the nearest step); limit points of P (roots of dP/dparameter, from the
tangent) and the impending-wrinkling state (root of ``min(T1, T2)`` over the meridian) are
located by Brent's method on the continuation parameter.

The start: step 0 is the undeformed torus. Shooting near P = 0 is hopelessly ill-conditioned
(see ``start``), so the first shooting state comes from a collocation guess at a moderate
outer radius; from there the path is followed down to about P = 0.5 (or as far as the
search converges) and then traced upwards; the states of that descent are reported in path
order.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from .meridian import Model
from .problems import Breakdown, RigidProblem, make_problem
from .search import search
from .start import StartError, free_guess, rigid_guess
from .state import PathResult, ShootingState, build_state, undeformed_state

log = logging.getLogger(__name__)

__all__ = ["trace_path", "Tracer"]

_P_LOW = 0.5  # the descent from the collocation start stops below this pressure
_START_RISE = 0.1  # collocation start at rho(0) = 1 + r + 0.1 r
_PRED_TOL = 2e-3  # aimed-at predictor error (relative), sets the step size
_JUMP = 0.05  # a correction larger than this (relative) left the path: cut the step
_H_MAX = {0: 0.1, 1: 0.1, 2: 0.2, 3: 0.05}  # largest step in each entry of Z
_GROW, _SHRINK, _CUT = 2.0, 0.5, 0.25
_SWITCH = 0.02  # switch parameter when |t_param| < _SWITCH * max |t| and falling fast
_ROOT_XTOL = 1e-12  # Brent tolerance on the continuation parameter

_NAMES = {0: "rho(0)", 1: "eta'(0)", 2: "P", 3: "C"}


@dataclass
class _Point:
    """An accepted point of the path: its state and unit tangent."""

    state: ShootingState
    tangent: np.ndarray | None = None

    @property
    def Z(self) -> np.ndarray:
        return self.state.Z


class _Stop(Exception):
    """The path cannot go on (the message names where and why)."""


def _null_vector(J: np.ndarray) -> np.ndarray:
    return np.linalg.svd(J)[2][-1]


def _tangent(points, i: int, at: int) -> np.ndarray:
    """Unit tangent at ``points[at]`` from the polynomial through up to four neighbours.

    The derivative ``dZ/dZ[i]`` of the interpolating polynomial in the parameter ``Z[i]``,
    normalised and pointing along increasing list order.
    """
    lo = max(0, min(at - 3, len(points) - 4))
    pts = points[lo : lo + 4]
    x = np.array([p.Z[i] for p in pts]) - points[at].Z[i]
    Y = np.array([p.Z for p in pts])
    coef = np.polyfit(x, Y, len(pts) - 1)  # highest power first
    t = coef[-2]  # derivative at x = 0
    t = t / np.linalg.norm(t)
    direction = np.sign(points[-1].Z[i] - points[0].Z[i]) or 1.0
    return t * direction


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
    on_state, on_event : callable, optional
        Called with each state as it is emitted and with each event dict.
    method : {"newton", "nelder-mead"}, optional
        Overrides ``scene.shooting.method``.
    """

    def __init__(self, scene, on_state=None, on_event=None, method=None):
        sh = scene.shooting
        rim = scene.rim
        self.scene = scene
        self.method = method or sh.method
        self.e_max = sh.e_max
        self.n_output = sh.n_output
        kind = None if rim is None else rim.kind
        k = rim.k if kind == "compliant" else 0.0
        self.model = Model(scene.torus.r, scene.material.C2, k or 0.0, sh.rtol, sh.atol)
        self.problem = make_problem(self.model, kind)
        self.rigid = isinstance(self.problem, RigidProblem)
        self.param = 3 if self.rigid else 0
        self.on_state, self.on_event = on_state, on_event
        self.states: list[ShootingState] = []
        self.events: list[dict] = []
        self.notes: list[str] = []
        self.targets = {2: sorted(scene.output.at_P), 0: sorted(scene.output.at_rho0)}
        self.ends = {i: v for i, v in ((2, scene.path.P_max), (0, scene.path.rho0_max)) if v is not None}
        self.max_steps = scene.path.max_steps
        self.wrinkled = False
        self.finished = False

    # -- bookkeeping ---------------------------------------------------------------------------
    def _emit(self, state: ShootingState, requested: bool = False) -> None:
        state.step = len(self.states)
        state.requested = requested
        self.states.append(state)
        log.debug(
            "step %d: P = %.6g, rho0 = %.6g, residual %.2e", state.step, state.P, state.rho0, state.residual
        )
        if self.on_state is not None:
            self.on_state(state)

    def _event(self, kind: str, state_or_P, rho0=None, theta=None, detail="") -> None:
        if isinstance(state_or_P, ShootingState):
            P, rho0 = state_or_P.P, state_or_P.rho0
        else:
            P = state_or_P
        ev = {"kind": kind, "P": float(P), "rho0": float(rho0), "theta": theta, "detail": detail}
        self.events.append(ev)
        log.info("%s at P = %.10g, rho0 = %.10g%s", kind, P, rho0, f": {detail}" if detail else "")
        if self.on_event is not None:
            self.on_event(ev)

    def _note(self, text: str) -> None:
        self.notes.append(text)
        log.info("%s", text)

    # -- solving -------------------------------------------------------------------------------
    def _solve(self, Z_guess, fixed: int, scale=None) -> _Point | None:
        """Search from ``Z_guess`` with ``Z[fixed]`` held; the state, or None on failure."""
        res = search(self.method, self.problem, Z_guess, fixed, e_max=self.e_max, scale=scale)
        if not res.success:
            log.debug("search failed at %s: %s", np.array2string(res.Z, precision=8), res.message)
            self._last_failure = (res.Z, res.norm, res.message)
            return None
        jump = np.max(np.abs(res.Z - Z_guess) / np.maximum(np.abs(res.Z), 1.0))
        if jump > _JUMP or res.Z[2] <= 0.0:
            # a far-off solution of the shooting equations (another branch), not the path
            self._last_failure = (res.Z, res.norm, f"the search jumped by {jump:.2g}")
            return None
        try:
            state = build_state(self.problem, res.Z, self.n_output)
        except Breakdown as exc:
            self._last_failure = (res.Z, res.norm, str(exc))
            return None
        if not (state.residual <= self.e_max and all(map(math.isfinite, state.values.values()))):
            self._last_failure = (res.Z, state.residual, "dense re-integration")
            return None
        return _Point(state)

    def _fresh_slope(self, Z) -> float:
        """dP/d(parameter) from a fresh Jacobian at ``Z``."""
        J = self.problem.jacobian(Z)[1]
        t = _null_vector(J)
        return float(t[2] / t[self.param])

    # -- the path --------------------------------------------------------------------------------
    def run(self) -> PathResult:
        t0 = time.perf_counter()
        start_evals = self.problem.evaluations
        completed, reason = True, ""
        first = undeformed_state(self.problem, self.n_output)
        self._emit(first)
        try:
            history = self._start()
            self._main(history)
        except _Stop as exc:
            completed, reason = False, str(exc)
            last = self.states[-1]
            self._event("stopped", last, detail=reason)
            log.warning("path stopped: %s", reason)
        return PathResult(
            self.states,
            self.events,
            completed,
            reason,
            self.scene,
            self.notes,
            self.problem.evaluations - start_evals,
            time.perf_counter() - t0,
        )

    def _start(self) -> list[_Point]:
        r = self.model.r
        rho0 = 1.0 + r + _START_RISE * r
        try:
            guess = rigid_guess(self.model, rho0) if self.rigid else free_guess(self.model, rho0)[0]
        except StartError as exc:
            raise _Stop(f"no first state: {exc}") from None
        top = self._solve(guess, self.param)
        if top is None:
            Z, norm, msg = self._last_failure
            raise _Stop(
                f"no first state: shooting from the collocation guess at P = {Z[2]:.6g},"
                f" rho0 = {Z[0]:.6g} failed ({msg}; residual {norm:.3g})"
            )
        down = [top]
        h = -0.1 * (top.Z[self.param] - self.problem.undeformed[self.param])
        while down[-1].state.P > _P_LOW and abs(h) > 1e-4 * abs(down[0].Z[self.param]):
            point, h_used = self._step(down, h, tries=2)
            if point is None:
                break
            down.append(point)
            if self._cut and point.state.P < 2.0 * _P_LOW:  # the search struggles: low enough
                break
            h = h_used
        path = down[::-1]
        if len(path) < 2:
            raise _Stop(f"no descent from the first state at P = {top.state.P:.6g}")
        for j, p in enumerate(path):
            p.tangent = _tangent(path, self.param, j)
        self._note(
            f"shooting path starts at P = {path[0].state.P:.6g} (rho0 = "
            f"{path[0].Z[0]:.6g}); below it the shooting problem is too ill-conditioned"
        )
        for P in [v for v in self.targets[2] if v < path[0].state.P]:
            self._note(f"output.at_P = {P:g} lies below the first shooting state: not landed")
            self.targets[2].remove(P)
        for v in [v for v in self.targets[0] if v < path[0].Z[0]]:
            self._note(f"output.at_rho0 = {v:g} lies below the first shooting state: not landed")
            self.targets[0].remove(v)
        self._emit(path[0].state)
        for a, b in zip(path[:-1], path[1:], strict=True):
            if self._advance(a, b):
                return []
        self._h = abs(h) * 2.0
        return path

    def _predict(self, history: list[_Point], h: float) -> np.ndarray:
        i = self.param
        pts = [history[-1]]
        for p in reversed(history[:-1]):
            if len(pts) == 4:
                break
            # keep the parameter strictly monotonic over the points used
            if (pts[-1].Z[i] - p.Z[i]) * np.sign(h) > 0:
                pts.append(p)
            else:
                break
        xs = [p.Z[i] for p in pts]
        ys = [p.Z for p in pts]
        x = history[-1].Z[i] + h
        if len(pts) > 1:
            Z = _lagrange(xs, ys, x)
        else:
            Z = history[-1].Z.copy()
        Z[i] = x
        return Z

    def _step(self, history: list[_Point], h: float, tries: int = 40):
        """One continuation step with step cuts; ``(point, next h)`` or ``(None, h)``."""
        i = self.param
        last = history[-1]
        self._cut = False
        for _ in range(tries):
            if abs(h) < 1e-9 * max(1.0, abs(last.Z[i])):
                break
            Z_pred = self._predict(history, h)
            scale = np.maximum(0.1 * np.abs(Z_pred - last.Z), 1e-7)
            scale = np.delete(scale, i)
            point = self._solve(Z_pred, i, scale=scale)
            if point is not None:
                err = np.max(np.abs(point.Z - Z_pred) / np.maximum(np.abs(point.Z), 1.0))
                order = min(len(history), 4)
                factor = (_PRED_TOL / max(err, 1e-16)) ** (1.0 / (order + 1))
                factor = min(_GROW, max(_SHRINK, 0.9 * factor))
                h_next = math.copysign(min(abs(h) * factor, _H_MAX[i]), h)
                near = history[-3:] + [point]
                point.tangent = _tangent(near, i, len(near) - 1)
                return point, h_next
            h *= _CUT
            self._cut = True
        return None, h

    def _main(self, history: list[_Point]) -> None:
        if self.finished:
            return
        h = min(self._h, _H_MAX[self.param])
        steps = 0
        while not self.finished:
            if steps >= self.max_steps:
                raise _Stop(
                    f"path.max_steps = {self.max_steps} reached at P = "
                    f"{history[-1].state.P:.6g}, rho0 = {history[-1].Z[0]:.6g}"
                )
            point, h = self._step(history, h)
            if point is None:
                Z, norm, msg = self._last_failure
                raise _Stop(
                    f"the {self.method} search did not reach e_max = {self.e_max:g} "
                    f"after step cuts beyond P = {history[-1].state.P:.8g}, "
                    f"rho0 = {history[-1].Z[0]:.8g} ({msg}; residual {norm:.3g})"
                )
            steps += 1
            prev = history[-1]
            history.append(point)
            del history[:-6]
            self._advance(prev, point)
            h = self._maybe_switch(prev, point, h)

    def _maybe_switch(self, prev: _Point, point: _Point, h: float) -> float:
        t = point.tangent
        i = self.param
        falling = prev.tangent is None or abs(t[i]) < 0.7 * abs(prev.tangent[i])
        if abs(t[i]) >= _SWITCH * np.max(np.abs(t)) or not falling:
            return h
        j = int(np.argmax(np.abs(t)))
        self._note(
            f"{_NAMES[i]} is not monotonic along the path near P = {point.state.P:.6g}: "
            f"continuing in {_NAMES[j]}"
        )
        self.param = j
        return math.copysign(min(abs(h * t[j] / t[i]), _H_MAX[j]), t[j])

    # -- what happens between two accepted points ---------------------------------------------
    def _advance(self, a: _Point, b: _Point) -> bool:
        """Land on every target between ``a`` and ``b``, emit, then emit ``b``; True at the end."""
        todo = []
        for idx, values in self.targets.items():
            qa, qb = a.Z[idx], b.Z[idx]
            for v in values:
                if min(qa, qb) < v <= max(qa, qb):
                    todo.append(((v - qa) / (qb - qa), "target", idx, v))
        for idx, v in self.ends.items():
            qa, qb = a.Z[idx], b.Z[idx]
            if min(qa, qb) < v <= max(qa, qb):
                todo.append(((v - qa) / (qb - qa), "end", idx, v))
        ma, mb = a.state.taut_margin, b.state.taut_margin
        if not self.wrinkled and ma > 0.0 >= mb:
            todo.append((ma / (ma - mb), "wrinkling", None, 0.0))
        if a.tangent is not None and b.tangent is not None and a.tangent[2] * b.tangent[2] < 0:
            sa, sb = a.tangent[2], b.tangent[2]
            todo.append((sa / (sa - sb), "limit", None, 0.0))
        for _, kind, idx, v in sorted(todo, key=lambda x: x[0]):
            if kind == "limit":
                self._limit(a, b)
            elif kind == "wrinkling":
                if self._wrinkling(a, b):
                    return True
            else:
                state = self._land(a, b, idx, v)
                if kind == "target":
                    self.targets[idx].remove(v)
                    self._emit(state, requested=True)
                else:
                    self._emit(state, requested=v in self.targets.get(idx, []))
                    self.finished = True
                    return True
        self._emit(b.state)
        return False

    def _interp(self, a: _Point, b: _Point, frac: float) -> np.ndarray:
        return a.Z + frac * (b.Z - a.Z)

    def _land(self, a: _Point, b: _Point, idx: int, value: float) -> ShootingState:
        """The state with ``Z[idx] = value`` between ``a`` and ``b``."""
        frac = (value - a.Z[idx]) / (b.Z[idx] - a.Z[idx])
        guess = self._interp(a, b, frac)
        guess[idx] = value
        scale = np.delete(np.maximum(0.01 * np.abs(b.Z - a.Z), 1e-7), idx)
        point = self._solve(guess, idx, scale=scale)
        if point is None:  # root-find on the continuation parameter instead
            point = self._root(a, b, lambda p: p.Z[idx] - value)
        return point.state

    def _solve_at(self, a: _Point, b: _Point, sigma: float) -> _Point:
        i = self.param
        frac = (sigma - a.Z[i]) / (b.Z[i] - a.Z[i])
        guess = self._interp(a, b, frac)
        guess[i] = sigma
        scale = np.delete(np.maximum(0.01 * np.abs(b.Z - a.Z), 1e-7), i)
        point = self._solve(guess, i, scale=scale)
        if point is None:
            Z, norm, msg = self._last_failure
            raise _Stop(
                f"no state at {_NAMES[i]} = {sigma:.10g} between P = {a.state.P:.8g} "
                f"and {b.state.P:.8g} ({msg}; residual {norm:.3g})"
            )
        return point

    def _root(self, a: _Point, b: _Point, fun) -> _Point:
        """Brent's method on the continuation parameter for ``fun(point) = 0``."""
        i = self.param
        cache = {}

        def g(sigma):
            p = self._solve_at(a, b, sigma)
            cache[sigma] = p
            return fun(p)

        fa, fb = fun(a), fun(b)
        if fa == 0.0:
            return a
        if fa * fb > 0.0:
            raise _Stop("root-finding between two states found no sign change")
        sigma = brentq(g, a.Z[i], b.Z[i], xtol=_ROOT_XTOL * max(1.0, abs(a.Z[i])), rtol=1e-14)
        return cache.get(sigma) or self._solve_at(a, b, sigma)

    def _limit(self, a: _Point, b: _Point) -> None:
        i = self.param
        try:
            sa, sb = self._fresh_slope(a.Z), self._fresh_slope(b.Z)
        except Breakdown:
            return
        if sa * sb > 0.0:
            return
        slopes = {}

        def g(sigma):
            p = self._solve_at(a, b, sigma)
            slopes[sigma] = p
            return self._fresh_slope(p.Z)

        sigma = brentq(g, a.Z[i], b.Z[i], xtol=_ROOT_XTOL * max(1.0, abs(a.Z[i])), rtol=1e-14)
        p = slopes.get(sigma) or self._solve_at(a, b, sigma)
        kind = "maximum" if sa > 0 else "minimum"
        self._event(
            "limit_point",
            p.state,
            detail=f"P {kind}: dP/d{_NAMES[i]} = 0 at {_NAMES[i]} = {sigma:.10g} "
            f"(l1_pi = {p.state.values['l1_pi']:.6g})",
        )

    def _wrinkling(self, a: _Point, b: _Point) -> bool:
        p = self._root(a, b, lambda q: q.state.taut_margin)
        st = p.state
        which = "T1_min" if st.values["T1_min"] <= st.values["T2_min"] else "T2_min"
        theta = st.where[which]
        fields = st.arrays
        lam1 = float(np.interp(theta, fields["theta"], fields["lam1"]))
        lam2 = float(np.interp(theta, fields["theta"], fields["lam2"]))
        self.wrinkled = True
        self._emit(st, requested=True)
        self._event(
            "wrinkling_onset",
            st,
            theta=theta,
            detail=f"{which[:2]} = 0 at theta = {theta:.8g} (lam1 = {lam1:.8g}, lam2 = {lam2:.8g})",
        )
        if self.scene.path.stop_at_wrinkling:
            self.finished = True
            return True
        return False


def trace_path(scene, on_state=None, on_event=None, *, method: str | None = None) -> PathResult:
    """Trace the inflation path of ``scene`` with the shooting method.

    Parameters
    ----------
    scene : fem_torus.scene.Scene
        Torus, material, rim, path end, requested states and ``[shooting]`` controls.
    on_state : callable, optional
        Called with each :class:`~shooting_ref.state.ShootingState` as soon as it converges
        (path order).
    on_event : callable, optional
        Called with each event dict (``kind, P, rho0, theta, detail``).
    method : {"newton", "nelder-mead"}, optional
        Overrides ``scene.shooting.method``.

    Returns
    -------
    PathResult
        ``states``, ``events``, ``completed``, ``reason``, ``scene`` and ``notes``.

    Examples
    --------
    >>> from fem_torus.scene import load_scene
    >>> from shooting_ref import trace_path
    >>> result = trace_path(load_scene("paper-free-C0.3"))  # doctest: +SKIP
    >>> [round(s.P, 6) for s in result.states if s.requested]  # doctest: +SKIP
    """
    return Tracer(scene, on_state, on_event, method).run()
