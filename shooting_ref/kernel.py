"""Compiled lane integrator: DOP853 over many meridian trajectories at once (numba).

The multiple-shooting solver spends nearly all of its time integrating short segments of the
meridian (``lanes``). In pure numpy every Runge-Kutta stage is some fifty array operations on a
few hundred numbers, so the cost is the interpreter's, not the arithmetic's. This module runs
the same integration as compiled loops: it is the method of :class:`scipy.integrate.DOP853`
step for step (its Butcher tableau, error estimate, step-size controller, initial step and
dense output), with the per-lane error norm of :mod:`shooting_ref.lanes`, so the two give the
same results to rounding (``tests/test_shooting_kernel.py`` checks it). At the tolerances used
here the error estimate of the first steps is at the level of rounding, so the two may choose
slightly different step sizes there; the end states still agree to about 1e-14.

It needs ``numba`` (the ``fast`` extra). Without it :func:`available` is False and
:mod:`shooting_ref.lanes` integrates with scipy's class instead; nothing else changes.

Notes
-----
The right-hand side is :func:`shooting_ref.meridian.accelerations` itself, compiled for one
trajectory at a time (its source is written so that numpy and numba both take it); a test
holds the compiled and the numpy evaluation to rounding on real and complex arguments.
Complex inputs carry complex-step derivatives exactly as in the numpy version. Each column
carries its branch: the rim stiffness ``k`` and the flag of the relaxed (hoop-wrinkled)
equations, both passed to the right-hand side as ``shooting_ref.multiple`` sets them per lane.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import types

import numpy as np
from scipy.integrate import DOP853

from . import material, meridian

log = logging.getLogger(__name__)

__all__ = ["available", "integrate", "evaluate", "accelerations_one", "WHY"]

try:  # the compiler is an optional extra
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

#: reasons a trajectory stopped, by the kernel's status code
WHY = {
    1: "non-finite state",
    2: "meridian reaches the axis",
    3: "meridional stretch beyond 200",
    4: "meridian slack (T1 <= 0)",
    5: "integrator: Required step size is less than spacing between numbers.",
    6: meridian.CHAIN_LIMIT,
}

_A = np.ascontiguousarray(DOP853.A, dtype=float)
_B = np.ascontiguousarray(DOP853.B, dtype=float)
_C = np.ascontiguousarray(DOP853.C, dtype=float)
_E3 = np.ascontiguousarray(DOP853.E3, dtype=float)
_E5 = np.ascontiguousarray(DOP853.E5, dtype=float)
_D = np.ascontiguousarray(DOP853.D, dtype=float)
_AX = np.ascontiguousarray(DOP853.A_EXTRA, dtype=float)
_CX = np.ascontiguousarray(DOP853.C_EXTRA, dtype=float)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0
_EXPONENT = -1.0 / 8.0  # DOP853: error estimator of order 7


def available() -> bool:
    """True if the compiled integrator can be used."""
    return numba is not None


class _HeldInterrupt:
    """Ctrl-C while compiled code runs -- or is compiled, on the first call -- waits until it
    returns, and is then raised as the KeyboardInterrupt it is.

    A signal that lands inside the compiler can crash the process (a segmentation fault, seen
    once in twelve interrupts of a first run) and one inside the compiled loop comes back as a
    SystemError; held for the few milliseconds of a call, it does neither. Only the main
    thread holds it, and only while Python's own SIGINT handler is installed (elsewhere the
    command line's handler takes a SystemError caused by an interrupt for the interrupt).
    """

    def __enter__(self):
        self.old, self.hit = None, False
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self.old = signal.signal(signal.SIGINT, self._hold)
        return self

    def _hold(self, signum, frame):
        self.hit = True

    def __exit__(self, exc_type, exc, tb):
        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)
            if self.hit and exc_type is None:
                raise KeyboardInterrupt
        return False


def _rhs(tau, Y, out, theta_a, length, P, k, wr, r, law, rim, base):
    m = Y.shape[1]
    for j in range(m):
        theta = theta_a[j] + tau * length[j]
        L = length[j]
        if theta.imag == 0.0:  # real angle: real cos and sin (cheaper, same value)
            c = math.cos(theta.real) + 0.0 * theta
            sn = math.sin(theta.real) + 0.0 * theta
        else:
            c = np.cos(theta)
            sn = np.sin(theta)
        # row 0 holds rho - base: the gap (rim - base) - Y[0] is exact where base = rim
        a, b = _accelerations_gap(c, sn, base[j] + Y[0, j], (rim - base[j]) - Y[0, j], Y[2, j], Y[3, j],
                                  P[j], r, law, k[j], wr[j])
        out[0, j] = Y[2, j] * L
        out[1, j] = Y[3, j] * L
        out[2, j] = a * L
        out[3, j] = b * L


def _rms(x, scale):
    total = 0.0
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            v = abs(x[i, j] / scale[i, j])
            total += v * v
    return math.sqrt(total / x.size)


def _taut(Y, theta_a, length, tau, k, wr, r, law, rim, base):
    """0 if every column is a finite, taut meridian, else the code of :data:`WHY`."""
    m = Y.shape[1]
    for j in range(m):
        for c in range(4):
            v = Y[c, j]
            if not (np.isfinite(v.real) and np.isfinite(v.imag)):
                return 1
    for j in range(m):
        if base[j] + Y[0, j].real < 1e-3:
            return 2
    for j in range(m):
        if math.hypot(Y[2, j].real, Y[3, j].real) > 200.0 * r:
            return 3
    for j in range(m):
        rho = base[j] + Y[0, j].real
        s = math.hypot(Y[2, j].real, Y[3, j].real)
        rho0 = 1.0 + r * math.cos((theta_a[j] + tau * length[j]).real)
        lam1, lam2 = s / r, rho / rho0
        if law[0] == 3.0 and lam1 * lam1 + lam2 * lam2 + 1.0 / (lam1 * lam1 * lam2 * lam2) - 3.0 >= law[2]:
            return 6  # Gent: I1 - 3 reaches Jm
        W1 = _branch_derivatives(lam1, lam2, law, wr[j])[0]
        Fs = rho0 * W1
        kj = k[j].real
        if kj != 0.0:
            gap = (rim - base[j]) - Y[0, j].real
            Fs = Fs + 0.5 * kj * gap * gap * rho
        if Fs <= 0.0:
            return 4
    return 0


def _combine(out, base, h, coef, K, upto):
    """``out = base + h sum_q coef[q] K[q]`` over ``q < upto`` (zero coefficients skipped)."""
    m = base.shape[1]
    for c in range(4):
        for j in range(m):
            out[c, j] = base[c, j]
    for q in range(upto):
        w = h * coef[q]
        if w != 0.0:
            for c in range(4):
                for j in range(m):
                    out[c, j] += w * K[q, c, j]


def _error_norm(K, E5, E3, y, y_new, h_abs, rtol, atol, n_lanes, err5, err3):
    """DOP853's error norm with the per-lane maximum of ``lanes._LaneDOP853``.

    Only the first copy of each lane (columns ``< n_lanes``) is measured: the complex-step
    copies share its real part exactly, and their imaginary parts (~1e-20) are far below
    ``atol``, so the norm over all copies is the same number.
    """
    m = n_lanes
    nq = E5.shape[0]
    for lane in range(n_lanes):
        err5[lane] = 0.0
        err3[lane] = 0.0
    for c in range(4):
        for j in range(m):
            sc = atol + max(abs(y[c, j]), abs(y_new[c, j])) * rtol
            e5 = E5[0] * K[0, c, j]
            e3 = E3[0] * K[0, c, j]
            for q in range(1, nq):
                e5 += E5[q] * K[q, c, j]
                e3 += E3[q] * K[q, c, j]
            e5 = e5 / sc
            e3 = e3 / sc
            err5[j] += e5.real * e5.real + e5.imag * e5.imag
            err3[j] += e3.real * e3.real + e3.imag * e3.imag
    rows = 4
    norm = 0.0
    for lane in range(n_lanes):
        denom = err5[lane] + 0.01 * err3[lane]
        if denom > 0.0:
            v = h_abs * err5[lane] / math.sqrt(denom * rows)
            if v > norm:
                norm = v
    return norm


def _integrate(y0, theta_a, length, P, k, wr, base, n_lanes, r, law, rim, rtol, atol, max_steps, dense,
               A, B, Cn, E3, E5, D, AX, CX):  # fmt: skip
    m = y0.shape[1]
    n_stages = B.shape[0]
    n_ext = AX.shape[0]
    K = np.empty((n_stages + 1 + n_ext, 4, m), dtype=y0.dtype)
    y = y0.copy()
    f = np.empty_like(y)
    stage = np.empty_like(y)
    y_new = np.empty_like(y)
    _rhs(0.0, y, f, theta_a, length, P, k, wr, r, law, rim, base)
    nfev = 1
    # initial step, as scipy's select_initial_step (error estimator of order 7)
    scale = np.empty((4, m))
    for c in range(4):
        for j in range(m):
            scale[c, j] = atol + abs(y[c, j]) * rtol
    d0 = _rms(y, scale)
    d1 = _rms(f, scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, 1.0)
    for c in range(4):
        for j in range(m):
            stage[c, j] = y[c, j] + h0 * f[c, j]
    _rhs(h0, stage, y_new, theta_a, length, P, k, wr, r, law, rim, base)
    nfev += 1
    for c in range(4):
        for j in range(m):
            y_new[c, j] = y_new[c, j] - f[c, j]
    d2 = _rms(y_new, scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    h_abs = min(100.0 * h0, h1, 1.0)
    cap = 64 if dense else 0
    ts = np.empty(65)
    ts[0] = 0.0
    F = np.empty((cap, 7, 4, m), dtype=y0.dtype)
    Yold = np.empty((cap, 4, m), dtype=y0.dtype)
    err5 = np.empty(n_lanes)
    err3 = np.empty(n_lanes)
    n = 0
    t = 0.0
    status = 0
    while t < 1.0:
        if n + 1 > max_steps:
            status = -1
            break
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        accepted, rejected = False, False
        h = 0.0
        t_new = t
        while not accepted:
            if h_abs < min_step:
                status = 5
                break
            t_new = min(t + h_abs, 1.0)
            h = t_new - t
            h_abs = abs(h)
            K[0] = f
            for s in range(1, n_stages):
                _combine(stage, y, h, A[s], K, s)
                _rhs(t + Cn[s] * h, stage, K[s], theta_a, length, P, k, wr, r, law, rim, base)
            _combine(y_new, y, h, B, K, n_stages)
            _rhs(t + h, y_new, K[n_stages], theta_a, length, P, k, wr, r, law, rim, base)
            nfev += n_stages
            error_norm = _error_norm(K, E5, E3, y, y_new, h_abs, rtol, atol, n_lanes, err5, err3)
            if error_norm < 1.0:
                if error_norm == 0.0:
                    factor = _MAX_FACTOR
                else:
                    factor = min(_MAX_FACTOR, _SAFETY * error_norm**_EXPONENT)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                accepted = True
            else:
                h_abs *= max(_MIN_FACTOR, _SAFETY * error_norm**_EXPONENT)
                rejected = True
        if status != 0:
            break
        if dense:
            if n >= F.shape[0]:
                F2 = np.empty((2 * F.shape[0], 7, 4, m), dtype=y0.dtype)
                F2[:n] = F[:n]
                F = F2
                Y2 = np.empty((2 * Yold.shape[0], 4, m), dtype=y0.dtype)
                Y2[:n] = Yold[:n]
                Yold = Y2
            for e in range(n_ext):
                s = n_stages + 1 + e
                _combine(stage, y, h, AX[e], K, s)
                _rhs(t + CX[e] * h, stage, K[s], theta_a, length, P, k, wr, r, law, rim, base)
            nfev += n_ext
            for c in range(4):
                for j in range(m):
                    delta = y_new[c, j] - y[c, j]
                    F[n, 0, c, j] = delta
                    F[n, 1, c, j] = h * K[0, c, j] - delta
                    F[n, 2, c, j] = 2.0 * delta - h * (K[n_stages, c, j] + K[0, c, j])
                    Yold[n, c, j] = y[c, j]
            for p in range(D.shape[0]):
                for c in range(4):
                    for j in range(m):
                        acc = 0.0 * K[0, c, j]
                        for q in range(D.shape[1]):
                            acc += D[p, q] * K[q, c, j]
                        F[n, 3 + p, c, j] = h * acc
        for c in range(4):
            for j in range(m):
                y[c, j] = y_new[c, j]
                f[c, j] = K[n_stages, c, j]
        t = t_new
        n += 1
        if n + 1 > ts.shape[0]:
            ts2 = np.empty(2 * ts.shape[0])
            ts2[:n] = ts[:n]
            ts = ts2
        ts[n] = t
        code = _taut(y, theta_a, length, t, k, wr, r, law, rim, base)
        if code != 0:
            status = code
            break
    return status, y, ts[: n + 1].copy(), F[:n].copy(), Yold[:n].copy(), nfev


def _evaluate(ts, F, Yold, tau):
    """Dense output at ``tau`` (DOP853's interpolant): shape (4, m, len(tau))."""
    nseg = F.shape[0]
    m = F.shape[3]
    out = np.empty((4, m, tau.shape[0]), dtype=F.dtype)
    for i in range(tau.shape[0]):
        t = tau[i]
        seg = np.searchsorted(ts, t) - 1  # side="left", as scipy's OdeSolution
        if seg < 0:
            seg = 0
        if seg > nseg - 1:
            seg = nseg - 1
        x = (t - ts[seg]) / (ts[seg + 1] - ts[seg])
        for c in range(4):
            for j in range(m):
                v = 0.0 * F[seg, 0, c, j]
                for p in range(6, -1, -1):
                    v += F[seg, p, c, j]
                    if (6 - p) % 2 == 0:
                        v *= x
                    else:
                        v *= 1.0 - x
                out[c, j, i] = v + Yold[seg, c, j]
    return out


def _compiled(fun, **names):
    """``fun`` compiled, the module functions it calls (``names``) bound to their compiled
    versions (the same source, one statement of the equations)."""
    scope = {**fun.__globals__, **names}
    bound = types.FunctionType(fun.__code__, scope, fun.__name__, fun.__defaults__, fun.__closure__)
    return numba.njit(cache=True)(bound)


_accelerations = meridian.accelerations
_accelerations_gap = meridian.accelerations_gap
_derivatives = material.derivatives
_branch_derivatives = material.branch_derivatives
if numba is not None:
    _derivatives = numba.njit(cache=True)(material.derivatives)
    _relaxed = _compiled(material.relaxed_derivatives, derivatives=_derivatives)
    _branch_derivatives = _compiled(
        material.branch_derivatives, derivatives=_derivatives, relaxed_derivatives=_relaxed
    )
    # meridian.accelerations compiled, its call of branch_derivatives bound to the compiled one
    _accelerations_gap = _compiled(meridian.accelerations_gap, branch_derivatives=_branch_derivatives)
    _accelerations = _compiled(meridian.accelerations, accelerations_gap=_accelerations_gap)
    _rhs = numba.njit(cache=True)(_rhs)
    _rms = numba.njit(cache=True)(_rms)
    _taut = numba.njit(cache=True)(_taut)
    _combine = numba.njit(cache=True)(_combine)
    _error_norm = numba.njit(cache=True)(_error_norm)
    _integrate = numba.njit(cache=True)(_integrate)
    _evaluate = numba.njit(cache=True)(_evaluate)

#: the compiled right-hand side for one trajectory (the numpy function where numba is absent)
accelerations_one = _accelerations


def integrate(model, y0, theta_a, length, P, k, n_lanes: int, *, dense: bool, max_steps: int, wrinkled=0.0,
              base=0.0):
    """Integrate the columns of a lane set over ``tau in [0, 1]`` (see ``lanes``).

    ``wrinkled`` is the per-column branch flag of the relaxed (hoop-wrinkled) equations (0:
    taut), like ``k``. ``base`` (per column, like ``k``) is what row 0 of the states is
    measured from: row 0 holds ``rho - base`` in ``y0``, in the end states and in the dense
    output, and the right-hand side takes the gap as ``(a - base) - y[0]`` (exact for
    ``base = a``: see :func:`~shooting_ref.meridian.accelerations_gap`).

    Returns
    -------
    status : int
        0 done, -1 more than ``max_steps`` steps, else a key of :data:`WHY`.
    y_end : ndarray, shape (4, m)
    ts : ndarray
        Accepted step ends in ``tau``.
    dense : tuple or None
        ``(ts, F, y_old)`` of the interpolant, for :func:`evaluate`.
    nfev : int
    """
    complex_ = any(np.iscomplexobj(v) for v in (y0, theta_a, length, P))
    dtype = complex if complex_ else float
    m = y0.shape[1]
    kk = np.broadcast_to(np.asarray(np.real(k), dtype=float), (m,)).astype(dtype)
    wr = np.ascontiguousarray(np.broadcast_to(np.asarray(np.real(wrinkled), dtype=float), (m,)))
    bb = np.ascontiguousarray(np.broadcast_to(np.asarray(base, dtype=float), (m,)))
    args = [np.ascontiguousarray(np.broadcast_to(v, (m,)), dtype=dtype) for v in (theta_a, length, P)]
    with _HeldInterrupt():
        status, y, ts, F, Yold, nfev = _integrate(
            np.ascontiguousarray(y0, dtype=dtype), *args, kk, wr, bb, int(n_lanes), float(model.r),
            model.material, float(model.rim_radius),
            float(model.rtol), float(model.atol), int(max_steps), bool(dense),
            _A, _B, _C, _E3, _E5, _D, _AX, _CX,
        )  # fmt: skip
    return status, y, ts, ((ts, F, Yold) if dense else None), int(nfev)


def evaluate(dense, tau) -> np.ndarray:
    """States of every column at ``tau`` from :func:`integrate`'s dense output: (4, m, len)."""
    ts, F, Yold = dense
    with _HeldInterrupt():
        return _evaluate(ts, F, Yold, np.ascontiguousarray(np.atleast_1d(tau), dtype=float))
