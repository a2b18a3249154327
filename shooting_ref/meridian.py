"""The meridian equations and their integration from the outer equator.

The deformed meridian of the upper half, ``rho(theta)``, ``eta(theta)`` for
``0 <= theta <= pi``, is integrated as the first-order system
``y = (rho, eta, rho', eta')`` with scipy's DOP853 (an explicit Runge-Kutta method of order 8
with dense output of order 7).

The right-hand side (:func:`accelerations`) is shared by both integrators: the whole-meridian
trajectories of single shooting here (:func:`integrate`), and the segments of multiple
shooting (``lanes``). In :func:`integrate` several trajectories that differ only in their
initial values and pressure ("copies") are integrated as one system, sharing one step-size
sequence, so that their differences are smooth functions of the perturbations (internal
numerical differentiation for the single-shooting Jacobian). Events (the compliant rim's
contact switch, break-down of the membrane) are watched on the first copy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.integrate import solve_ivp

from .material import GENT, branch_derivatives, chain_limit, derivatives

__all__ = ["Model", "Trajectory", "accelerations", "accelerations_gap", "integrate", "first_integral"]

#: terminal events that mean "no taut membrane along this trajectory"
_RHO_FLOOR = 1e-3  # rho below this is treated as reaching the axis
_LAM1_CEILING = 200.0  # meridional stretch beyond anything physical on these paths
#: why a Gent trajectory stopped
CHAIN_LIMIT = "I1 - 3 reaches Jm (the Gent law's limiting chain extensibility)"


@dataclass(frozen=True)
class Model:
    """Problem constants read by the right-hand side.

    Parameters
    ----------
    r : float
        Sectional radius / ring radius.
    C2 : float
        Mooney-Rivlin ratio C2/C1 (the law when ``law`` is not given).
    k : float
        Compliant-rim stiffness (0 for free inflation and for the rigid rim, whose contact
        region is not integrated by this system).
    rtol, atol : float
        DOP853 tolerances.
    law : tuple of float
        The membrane law ``(code, constants...)`` of :mod:`shooting_ref.material`
        (:func:`~shooting_ref.material.law_of`); empty: Mooney-Rivlin with ``C2``.
    radius : float or None
        The rim radius ``a`` (``0 < a <= 1 - r``, the scene's ``rim.radius``); None: ``1 - r``,
        the paper's rim, touching the undeformed inner equator.
    """

    r: float
    C2: float
    k: float = 0.0
    rtol: float = 1e-12
    atol: float = 1e-13
    law: tuple = ()
    radius: float | None = None

    def __post_init__(self):
        if not self.law:
            object.__setattr__(self, "law", (1.0, float(self.C2)))
        object.__setattr__(self, "law", tuple(float(v) for v in self.law))

    @cached_property
    def material(self) -> np.ndarray:
        """The law as the float64 array the equations take."""
        return np.array(self.law, dtype=float)

    @property
    def rim_radius(self) -> float:
        """Radius ``a`` of the rim (default ``1 - r``, the undeformed inner-equator radius)."""
        return 1.0 - self.r if self.radius is None else float(self.radius)


def accelerations(cos_t, sin_t, rho, drho, deta, P, r, law, k, wrinkled=0.0, a=-1.0):
    r"""Second derivatives ``(rho'', eta'')`` from the Euler-Lagrange equations.

    Works on floats or on numpy arrays of one shape, real or complex (every operation is
    analytic, so a complex-step derivative through it is exact), and compiles unchanged
    with numba for one trajectory at a time (``shooting_ref.kernel``). ``k`` is the rim stiffness
    *on the branch in use*: the caller passes ``k`` where the meridian is in contact
    (``rho < a``, ``a`` the rim radius; a negative ``a`` stands for ``1 - r``) and 0 elsewhere,
    so that the right-hand side is smooth on each branch and the switch between them is placed
    by the caller (an event or a shooting node).
    ``law`` is the membrane law array (:mod:`shooting_ref.material`, ``Model.material``).
    ``wrinkled`` (a scalar flag, like ``k`` the branch in use) selects the relaxed energy of a
    hoop-wrinkled region, :math:`w(\lambda_1) = W(\lambda_1, \lambda_1^{-1/2})`: there
    ``W1 -> w'``, ``W11 -> w''`` and ``W2 = W12 = 0`` (T2 = 0), the equations below unchanged
    (:func:`~shooting_ref.material.relaxed_derivatives`).

    Notes
    -----
    With :math:`\rho_0 = 1 + r\cos\theta`, :math:`s = \sqrt{\rho'^2 + \eta'^2} = r\lambda_1`,
    :math:`\lambda_2 = \rho/\rho_0`, the gap :math:`g = a - \rho` (positive in contact) and

    .. math::

        F = \frac{\rho_0 W_1 + \tfrac{k}{2} g^2 \rho}{s}
        \quad(\partial\mathcal{L}/\partial\rho' = F\rho',\;
              \partial\mathcal{L}/\partial\eta' = F\eta' - \tfrac{P}{2}\rho^2),

    the Euler-Lagrange equations are

    .. math::

        (F\rho')' = R_\rho = r W_2 - P\rho\eta' + \tfrac{k}{2} s (g^2 - 2\rho g), \qquad
        (F\eta')' = R_\eta = P\rho\rho' .

    Split along the unit tangent :math:`t = (\rho', \eta')/s` and normal
    :math:`n = (-\eta', \rho')/s`, with :math:`a_t = t\cdot u''`, :math:`a_n = n\cdot u''`,
    :math:`u = (\rho', \eta')`:

    .. math::

        a_t = \frac{R\cdot t - s (F_\theta + F_\rho \rho')}{\rho_0 W_{11}/r}, \qquad
        a_n = \frac{R\cdot n}{F},

    where :math:`\rho_0 W_{11}/r = F + s F_s > 0` and
    :math:`F_\theta = \rho_0' (W_1 - \lambda_2 W_{12})/s`,
    :math:`F_\rho = (W_{12} + \tfrac{k}{2}(g^2 - 2\rho g))/s`. The normal equation needs
    :math:`F > 0`: a taut meridian.
    """
    rim = 1.0 - r if a < 0.0 else a
    return accelerations_gap(cos_t, sin_t, rho, rim - rho, drho, deta, P, r, law, k, wrinkled)


def accelerations_gap(cos_t, sin_t, rho, gap, drho, deta, P, r, law, k, wrinkled=0.0):
    r""":func:`accelerations` with the gap :math:`g = a - \rho` passed on its own.

    The rim terms are :math:`k g` and :math:`k g^2`: on a stiff rim they amplify the error of
    ``g`` by ``k``. Computed as ``a - rho`` from a stored ``rho ~ a`` the gap carries the
    rounding of ``rho`` (about ``1e-16``), which for ``k = 1e8`` is a relative error of
    ``1e-8`` of the contact force and of :math:`\rho''` -- a noise ``~ kappa^2 1e-16`` that
    step-size control at ``atol`` cannot tell from truncation error, so the steps shrink like
    ``1 / k``. A caller that keeps the gap itself as a state variable (the contact lanes,
    ``shooting_ref.lanes``) passes it exactly; ``rho`` is used only in the smooth terms.
    """
    rho0 = 1.0 + r * cos_t
    drho0 = -r * sin_t
    s = (drho * drho + deta * deta) ** 0.5
    lam1 = s / r
    lam2 = rho / rho0
    W1, W2, W11, W12 = branch_derivatives(lam1, lam2, law, wrinkled)
    # the rim terms vanish exactly for k = 0 (x + 0.0 is x), so they are always added: one
    # statement for numpy arrays and for the compiled scalar kernel (shooting_ref.kernel)
    extra = 0.5 * k * (gap * gap - 2.0 * rho * gap)
    Fs = rho0 * W1 + 0.5 * k * gap * gap * rho  # F * s
    Rrho = r * W2 - P * rho * deta + extra * s
    Frho = W12 + extra
    Reta = P * rho * drho
    a_t = (Rrho * drho + Reta * deta) / s - (drho0 * (W1 - lam2 * W12) + Frho * drho)
    a_t = a_t * r / (rho0 * W11)
    a_n = (Reta * drho - Rrho * deta) / Fs
    return (a_t * drho - a_n * deta) / s, (a_t * deta + a_n * drho) / s


def first_integral(cos_t, rho, drho, deta, P, r, law, k=0.0, wrinkled=None, a=None):
    r"""The first integral L of the eta-equation (constant along a solution).

    ``k`` is the stiffness on the branch in use (see :func:`accelerations`); the gap is
    clipped at 0 for real arguments, so a whole meridian may be passed with the rim's ``k``.
    ``wrinkled`` (a boolean array like ``rho``, or None) marks hoop-wrinkled points, where
    ``W1`` is the relaxed :math:`w'(\lambda_1)`. ``a`` is the rim radius (None: ``1 - r``),
    the gap :math:`g = a - \rho`.

    Notes
    -----
    .. math::

        L = \tfrac12\left(F\eta' - \tfrac{P}{2}\rho^2\right)
          = \frac{\eta'}{2 s}\Bigl(\rho_0 W_1 + \frac{k}{2} g^2 \rho\Bigr) - \frac{P\rho^2}{4},

    for Mooney-Rivlin :math:`\rho_0 W_1 \eta' / (2 s) = (\eta'/r)(1 + C_2\lambda_2^2)
    (1 - \lambda_1^{-4}\lambda_2^{-2})(1 + r\cos\theta)` (paper eqs. 14, 19, 21).
    """
    rho0 = 1.0 + r * cos_t
    s = (drho * drho + deta * deta) ** 0.5
    W1 = derivatives(s / r, rho / rho0, law)[0]
    if wrinkled is not None and np.any(wrinkled):
        W1 = np.where(wrinkled, branch_derivatives(s / r, rho / rho0, law, 1.0)[0], W1)
    Fs = rho0 * W1
    if not (np.isscalar(k) and k == 0.0):
        gap = (1.0 - r if a is None else a) - rho
        if not np.iscomplexobj(gap):
            gap = np.maximum(gap, 0.0)
        Fs = Fs + 0.5 * k * gap * gap * rho
    return 0.5 * (Fs * deta / s - 0.5 * P * rho * rho)


@dataclass
class Trajectory:
    """Result of :func:`integrate`.

    Attributes
    ----------
    ok : bool
        False if the integration broke down (``why`` says how, ``theta`` where).
    y_end : ndarray, shape (m, 4)
        ``(rho, eta, rho', eta')`` of every copy at the end point.
    segments : list of (theta_start, theta_end, OdeSolution or None)
        Pieces between restarts (dense output only if asked for).
    crossings : list of float
        Angles where the first copy crossed ``rho = a`` (compliant rim).
    nfev : int
        Right-hand-side evaluations (each evaluates all copies).
    """

    ok: bool
    y_end: np.ndarray
    segments: list = field(default_factory=list)
    crossings: list = field(default_factory=list)
    nfev: int = 0
    why: str = ""
    theta: float = math.nan


def _make_rhs(model: Model, P: list[float]):
    r, law, k = model.r, model.material, model.k
    rim = model.rim_radius
    m = len(P)

    def fun(theta, y):
        c, sn = math.cos(theta), math.sin(theta)
        v = y.tolist()
        out = [0.0] * len(v)
        for j in range(m):
            i = 4 * j
            rho, drho, deta = v[i], v[i + 2], v[i + 3]
            kj = k if rho < rim else 0.0  # the branch; the switch itself is an event
            a, b = accelerations(c, sn, rho, drho, deta, P[j], r, law, kj, 0.0, rim)
            out[i], out[i + 1], out[i + 2], out[i + 3] = drho, deta, a, b
        return out

    return fun


def _breakdown_events(model: Model):
    r, law, k = model.r, model.material, model.k
    rim = model.rim_radius

    def slack(theta, y):  # F s = rho0 W1 + k/2 g^2 rho reaches 0: meridian not taut
        rho0 = 1.0 + r * math.cos(theta)
        s = math.hypot(y[2], y[3])
        W1 = derivatives(s / r, y[0] / rho0, law)[0]
        gap = max(rim - y[0], 0.0) if k else 0.0
        return rho0 * W1 + 0.5 * k * gap * gap * y[0]

    def axis(theta, y):
        return y[0] - _RHO_FLOOR

    def runaway(theta, y):
        return _LAM1_CEILING * r - math.hypot(y[2], y[3])

    def chain(theta, y):  # Gent: I1 - 3 reaches Jm (limiting chain extensibility)
        rho0 = 1.0 + r * math.cos(theta)
        return 1.0 - float(chain_limit(math.hypot(y[2], y[3]) / r, y[0] / rho0, law))

    events = [slack, axis, runaway] + ([chain] if law[0] == GENT else [])
    for ev in events:
        ev.terminal = True
        ev.direction = -1
    return events, (
        "meridian slack (T1 <= 0)",
        "meridian reaches the axis",
        f"meridional stretch beyond {_LAM1_CEILING:g}",
        CHAIN_LIMIT,
    )


def integrate(model: Model, starts, theta_end: float, *, dense: bool = False) -> Trajectory:
    """Integrate copies of the meridian system from ``theta = 0`` to ``theta_end``.

    Parameters
    ----------
    model : Model
    starts : sequence of (rho(0), eta'(0), P)
        One triple per copy; the first is the reference copy (events).
    theta_end : float
    dense : bool
        Keep dense output of every segment.

    Notes
    -----
    Initial values are the symmetry conditions at the outer equator:
    ``rho'(0) = 0``, ``eta(0) = 0``. For a compliant rim the integration stops where the first
    copy crosses ``rho = a`` (the rim radius; a terminal event, located by root finding on the dense
    output) and restarts there, so that no step straddles the switch of the right-hand side.
    """
    starts = [tuple(map(float, z)) for z in starts]
    m = len(starts)
    P = [z[2] for z in starts]
    y0 = []
    for rho0, eta1, _ in starts:
        y0 += [rho0, 0.0, 0.0, eta1]
    y = np.array(y0)
    fun = _make_rhs(model, P)
    stops, reasons = _breakdown_events(model)
    rim = model.rim_radius
    contact = None
    if model.k:

        def contact(theta, yy):
            return yy[0] - rim

        contact.terminal = True
        contact.direction = -1.0 if y[0] > rim else 1.0
    events = stops + ([contact] if contact is not None else [])
    traj = Trajectory(ok=True, y_end=np.empty((m, 4)))
    atol = model.atol
    t0 = 0.0
    while True:
        sol = solve_ivp(
            fun,
            (t0, theta_end),
            y,
            method="DOP853",
            rtol=model.rtol,
            atol=atol,
            events=events,
            dense_output=dense,
        )
        traj.nfev += sol.nfev
        traj.segments.append((t0, float(sol.t[-1]), sol.sol if dense else None))
        if sol.status == -1:
            traj.ok, traj.why, traj.theta = False, f"integrator: {sol.message}", float(sol.t[-1])
            break
        hit = [i for i, te in enumerate(sol.t_events) if len(te)]
        stopped = [i for i in hit if i < len(stops)]
        if stopped:
            traj.ok, traj.why = False, reasons[stopped[0]]
            traj.theta = float(sol.t_events[stopped[0]][0])
            break
        y = sol.y[:, -1].copy()
        if sol.status == 1:  # contact switch: restart exactly at the crossing
            t0 = float(sol.t_events[-1][0])
            y = sol.y_events[-1][0].copy()
            traj.crossings.append(t0)
            contact.direction = -contact.direction
            if theta_end - t0 > 1e-14:
                continue
        break
    if traj.ok:
        traj.y_end = y[: 4 * m].reshape(m, 4)
    return traj
