"""Many short meridian trajectories integrated at once ("lanes" of a multiple-shooting solve).

A multiple-shooting solve integrates the meridian equations over every segment
``[theta_a, theta_b]`` of its layout from the segment's own start state. All segments are
mapped onto ``tau in [0, 1]`` (``theta = theta_a + tau (theta_b - theta_a)``) and integrated
as one system with scipy's DOP853, the right-hand side evaluated for all of them in one
vectorised call. The error norm is taken per lane and the largest one controls the step, so
every lane meets the tolerance on its own, as if integrated alone (scipy's default norm, the
root mean square over all components, would let one lane's error hide among the others).

Derivatives come from complex-step copies: a lane started from ``y0 + i h e_j`` (or with
``P + i h``, or with its end points moved by ``i h``) carries ``h`` times the derivative of its
trajectory in its imaginary part, exact to rounding because every operation of the
right-hand side is analytic and all copies share the real trajectory's step sequence. The
imaginary parts (about ``1e-20``) are far below ``atol`` and do not steer the steps.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np
from scipy.integrate import DOP853
from scipy.integrate._ivp.common import OdeSolution

from . import kernel
from .material import chain_limit, derivatives, relaxed_derivatives
from .meridian import CHAIN_LIMIT, accelerations_gap

log = logging.getLogger(__name__)
progress_log = logging.getLogger("shooting_ref.progress")

__all__ = ["LaneSet", "LaneResult", "integrate_lanes", "CS_STEP"]

#: complex-step size (relative); derivatives are ``Im(y) / CS_STEP``
CS_STEP = 1e-20


class _LaneDOP853(DOP853):
    """DOP853 whose error norm is the largest per-lane norm (lanes are the last axis)."""

    n_lanes = 1

    def _estimate_error_norm(self, K, h, scale):
        n = self.n_lanes
        err5 = (K.T @ self.E5 / scale).reshape(-1, n)
        err3 = (K.T @ self.E3 / scale).reshape(-1, n)
        e5 = np.sum(err5.real**2 + err5.imag**2, axis=0)
        e3 = np.sum(err3.real**2 + err3.imag**2, axis=0)
        denom = e5 + 0.01 * e3
        ok = denom > 0.0
        if not np.any(ok):
            return 0.0
        return float(np.max(abs(h) * e5[ok] / np.sqrt(denom[ok] * err5.shape[0])))


@dataclass
class LaneSet:
    """What to integrate: ``m`` trajectories ("columns"), grouped into ``n`` lanes.

    Columns are ordered copy-major: column ``c * n + j`` is copy ``c`` of lane ``j``. All
    copies of a lane share its step sequence (they are the lane's complex-step perturbations).

    Attributes
    ----------
    y0 : ndarray, shape (4, m)
        Start states ``(rho, eta, rho', eta')``.
    theta_a, length : ndarray, shape (m,)
        Start angle and signed length of each column's interval (complex for copies that
        differentiate with respect to the interval's ends).
    P : ndarray, shape (m,)
        Pressure of each column.
    k : ndarray, shape (m,) or float
        Rim stiffness on each column's branch (0 off the rim).
    n : int
        Number of lanes (``m`` is a multiple of it).
    wrinkled : ndarray, shape (m,) or float
        1 on a column integrated with the relaxed (hoop-wrinkled) equations, 0 on a taut one
        (:func:`~shooting_ref.meridian.accelerations`).
    """

    y0: np.ndarray
    theta_a: np.ndarray
    length: np.ndarray
    P: np.ndarray
    k: np.ndarray | float
    n: int
    wrinkled: np.ndarray | float = 0.0


@dataclass
class LaneResult:
    """Result of :func:`integrate_lanes`.

    Attributes
    ----------
    ok : bool
        False if the integration broke down (``why`` says how).
    y_end : ndarray, shape (4, m)
        End states of every column.
    sol : OdeSolution or None
        Dense output over ``tau in [0, 1]`` of the flattened state (``dense=True`` only).
    ts : ndarray
        Accepted step ends in ``tau``.
    nfev : int
        Right-hand-side evaluations (each evaluates all columns).
    """

    ok: bool
    y_end: np.ndarray
    sol: OdeSolution | None
    ts: np.ndarray
    nfev: int
    why: str = ""
    compiled: tuple | None = None
    base: np.ndarray | float = 0.0

    def at(self, tau) -> np.ndarray:
        """States of every column at ``tau`` (needs dense output): shape (4, m, len(tau))."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        if self.compiled is not None:
            out = kernel.evaluate(self.compiled, tau)
        else:
            m = self.y_end.shape[1]
            out = self.sol(tau).reshape(4, m, tau.size)
        out[0] += np.reshape(self.base, (-1, 1))  # rho from the integrated rho - base
        return out


def _rhs(lanes: LaneSet, model, base):
    r, law, rim = model.r, model.material, model.rim_radius
    theta_a, length, P, k = lanes.theta_a, lanes.length, lanes.P, lanes.k
    m = lanes.y0.shape[1]
    if np.isscalar(k) or not np.any(k):
        k = 0.0
    wr = np.broadcast_to(np.real(lanes.wrinkled), (m,)) != 0.0
    relaxed = np.flatnonzero(wr) if np.any(wr) else None

    def fun(tau, y):
        Y = y.reshape(4, m)
        theta = theta_a + tau * length
        rho, gap = base + Y[0], (rim - base) - Y[0]  # row 0 is rho - base (see integrate_lanes)
        a, b = accelerations_gap(np.cos(theta), np.sin(theta), rho, gap, Y[2], Y[3], P, r, law, k, 0.0)
        if relaxed is not None:  # the wrinkled columns on their own branch
            j = relaxed
            kj = k if np.isscalar(k) else k[j]
            a[j], b[j] = accelerations_gap(np.cos(theta[j]), np.sin(theta[j]), rho[j], gap[j], Y[2, j],
                                           Y[3, j], P[j], r, law, kj, 1.0)
        out = np.empty_like(Y)
        out[0] = Y[2] * length
        out[1] = Y[3] * length
        out[2] = a * length
        out[3] = b * length
        return out.ravel()

    return fun


def _taut(tau: float, y: np.ndarray, model, lanes: LaneSet, base) -> str:
    """Why the states ``y`` (4, m; row 0 ``rho - base``) at ``tau`` are not a taut, finite
    meridian ("" if they are)."""
    if not np.all(np.isfinite(y)):
        return "non-finite state"
    Yr = y.real.copy()
    gap = (model.rim_radius - base) - Yr[0]
    Yr[0] += base
    r = model.r
    s = np.hypot(Yr[2], Yr[3])
    if np.any(Yr[0] < 1e-3):
        return "meridian reaches the axis"
    if np.any(s > 200.0 * r):
        return "meridional stretch beyond 200"
    rho0 = 1.0 + r * np.cos((lanes.theta_a + tau * lanes.length).real)
    if np.any(chain_limit(s / r, Yr[0] / rho0, model.law) >= 1.0):
        return CHAIN_LIMIT
    Fs = rho0 * derivatives(s / r, Yr[0] / rho0, model.material)[0]
    wr = np.broadcast_to(np.real(lanes.wrinkled), Fs.shape) != 0.0
    if np.any(wr):
        Fs = np.where(wr, rho0 * relaxed_derivatives(s / r, model.material)[0], Fs)
    k = np.real(lanes.k)
    if np.any(k):
        Fs = Fs + 0.5 * k * gap * gap * Yr[0]
    if np.any(Fs <= 0.0):  # F s <= 0: the normal equation is singular (no taut meridian)
        return "meridian slack (T1 <= 0)"
    return ""


#: rim stiffness from which the rim's branch is integrated in ``rho - a`` (``integrate_lanes``)
GAP_FORM_K = 1e3

#: use the compiled integrator (:mod:`shooting_ref.kernel`) where numba is installed
USE_KERNEL = kernel.available()

#: a first call of the compiled integrator that takes longer than this is compiling it
_COMPILE_NOTE_S = 2.0
_called: set = set()  # the kinds of call (dense, complex) made in this process
_said = threading.Event()


def _compile_watch(kind):
    """A timer that says, once per process, that the integrator is being compiled, if the first
    call of this kind is still running after :data:`_COMPILE_NOTE_S` (numba compiles it then
    and caches the machine code: later runs load it in a fraction of a second)."""
    if kind in _called or _said.is_set():
        return None
    _called.add(kind)

    def say():
        if not _said.is_set():
            _said.set()
            log.warning("compiling the shooting integrator (once: later runs load it from numba's "
                        "cache; 15-70 s, longer on a busy machine)")
            progress_log.info("compiling the integrator (once)")

    timer = threading.Timer(_COMPILE_NOTE_S, say)
    timer.daemon = True
    timer.start()
    return timer


def integrate_lanes(model, lanes: LaneSet, *, dense: bool = False, max_steps: int = 2000) -> LaneResult:
    """Integrate every column of ``lanes`` over ``tau in [0, 1]``.

    Parameters
    ----------
    model : Model
        ``r``, ``C2`` and the tolerances ``rtol``, ``atol``.
    lanes : LaneSet
    dense : bool
        Keep the dense output (for states: fields and quadratures).
    max_steps : int
        Steps allowed (a well-split layout needs 5-50); more means a trajectory
        running into slackness, where the normal equation becomes singular.

    Notes
    -----
    A step whose result is not finite or not taut (``F s <= 0`` somewhere makes the
    normal equation singular) makes the integration fail rather than continue: the caller
    treats that as a trajectory that broke down.

    With :data:`USE_KERNEL` the same method runs compiled (:mod:`shooting_ref.kernel`);
    otherwise scipy's :class:`~scipy.integrate.DOP853` takes the steps.

    **Columns on the rim's branch** (``k != 0``) are integrated in ``u = rho - a`` (``a`` the rim
    radius) instead of ``rho``: there the contact force ``k g`` needs the gap ``g = -u`` to
    full relative precision, which ``a - rho`` from a stored ``rho`` does not have (it carries
    the rounding of ``rho``, ``~1e-16``, times ``k``: see
    :func:`~shooting_ref.meridian.accelerations_gap`). The step-size control measured that
    noise on ``rho'`` against ``atol`` and took ``~k`` times more steps than the solution
    needs: ~300 per segment of ``e^4.7`` growth at ``k = 1e7`` in place of ~10. The states
    passed in and handed back are ``rho`` as before; only the integrated variable changes (and
    with it the error scale of row 0 on those columns, ``atol + rtol |u|``: stricter). Rims
    softer than :data:`GAP_FORM_K`, where the noise ``k 1e-16`` is far below ``atol``, keep
    ``rho`` (their states bit for bit as before).
    """
    m = lanes.y0.shape[1]
    k_cols = np.broadcast_to(np.real(lanes.k), (m,))
    base = np.where(k_cols >= GAP_FORM_K, model.rim_radius, 0.0)
    y0 = np.array(lanes.y0, copy=True)
    y0[0] = y0[0] - base  # exact (Sterbenz) for rho near a
    if USE_KERNEL:
        timer = _compile_watch((dense, np.iscomplexobj(y0)))
        try:
            status, y, ts, compiled, nfev = kernel.integrate(
                model, y0, lanes.theta_a, lanes.length, lanes.P, lanes.k, lanes.n,
                dense=dense, max_steps=max_steps, wrinkled=lanes.wrinkled, base=base,
            )  # fmt: skip
        finally:
            if timer is not None:
                timer.cancel()
        if status == 0:
            y[0] += base
            return LaneResult(True, y, None, ts, nfev, compiled=compiled, base=base)
        why = (
            f"more than {max_steps} integration steps (a trajectory near slackness)"
            if status == -1
            else kernel.WHY[status]
        )
        return LaneResult(False, np.full(y.shape, np.nan), None, ts, nfev, why)
    complex_ = np.iscomplexobj(y0) or any(np.iscomplexobj(v) for v in (lanes.theta_a, lanes.length, lanes.P))
    y0 = y0.astype(complex if complex_ else float).ravel()
    fun = _rhs(lanes, model, base)
    with np.errstate(all="ignore"):
        solver = _LaneDOP853(fun, 0.0, y0, 1.0, rtol=model.rtol, atol=model.atol)
        solver.n_lanes = lanes.n
        ts, interps = [0.0], []
        why = ""
        while solver.status == "running":
            if len(ts) > max_steps:
                why = f"more than {max_steps} integration steps (a trajectory near slackness)"
                break
            msg = solver.step()
            if solver.status == "failed":
                why = f"integrator: {msg}"
                break
            y = solver.y.reshape(4, m)
            why = _taut(solver.t, y, model, lanes, base)
            if why:
                break
            ts.append(solver.t)
            if dense:
                interps.append(solver.dense_output())
    if why:
        return LaneResult(False, np.full((4, m), np.nan), None, np.array(ts), solver.nfev, why)
    sol = OdeSolution(np.array(ts), interps) if dense else None
    y_end = solver.y.reshape(4, m).copy()
    y_end[0] += base
    return LaneResult(True, y_end, sol, np.array(ts), solver.nfev, base=base)
