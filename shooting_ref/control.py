"""Volume and gas control of the shooting path (``load.control``): the load parameter and the
slope of the pressure-volume curve.

The equilibrium states are the same under every control (formulation.md, "Volume and gas
control"): the shooting reference follows the same path ``R(X) = 0`` whatever the user
controls, and the control decides only which scalar ``c`` of a state is the *load
parameter*, what is landed on and ended at, and which turning points are events:

* ``"pressure"``: ``c = P``;
* ``"volume"``: ``c = V = 2 pi int_0^pi rho^2 eta' dtheta``, the volume enclosed by the whole
  torus (the ``volume`` column of :func:`~shooting_ref.state.build_state`);
* ``"gas"``: ``c = m = (P + P_a) V / (P_a V0)`` (``fem_torus.scene.gas_amount``), the amount
  of a sealed isothermal ideal gas, 1 at the undeformed state (``V0 = 2 pi^2 r^2``).

**Landings on V and m** (``output.at_V``, ``output.at_m``, ``path.V_max``, ``path.m_max``) are
roots of ``c(state) - value`` between two accepted path points, located by Brent's method on
the continuation parameter, each evaluation a multiple-shooting solve with that parameter
held (the tracer's ``_root``). This was chosen over the volume as one more integrated
component with ``V = V_target`` in the shooting residual (and P an unknown) because it works
unchanged on every branch the tracer follows -- free, compliant and rigid rims (whose
contact-region volume is a quadrature outside the integration), relaxed states with their
wrinkle boundary, the contact events -- and leaves the integrator (the compiled kernel) and
the residuals of the pressure-controlled path untouched: under pressure control the path is
bit for bit the one it was. The root is taken to rounding (``xtol`` near the spacing of
floats), so that ``V`` or ``m`` of the landed state meets its target to ``~1e-14`` relative,
the noise of the solves' last Newton corrections.

**The slope dP/dV** of a state comes from the path tangent, not from neighbouring states:
``t = dX/dX[param]`` solves ``J t = 0`` with the continuation parameter's entry 1 (``J`` a fresh
complex-step Jacobian at the state), and ``dV = grad_X V . t`` is the complex-step derivative
of the volume functional along ``t`` (:func:`volume_rate`): the segments are integrated once
from ``X + i h t`` (start states, ``P``, the node angles through ``C`` and ``theta_w`` all
perturbed) and the volume quadrature of ``build_state`` is taken on that trajectory; its
imaginary part is ``h dV`` exact to rounding (no cancellation, unlike a central difference,
whose step-size choice trades truncation against the integrator's tolerance). The rigid
rim's contact region adds ``a^2`` times its rise, which on the path is ``-eta`` at the
junction. ``dP/dV = t_P / dV``; NaN at the undeformed state (no tangent).
"""

from __future__ import annotations

import math

import numpy as np

from fem_torus.scene import LoadParameter

from .lanes import LaneSet, integrate_lanes
from .multiple import MAX_STEPS, LinearSolver
from .problems import Breakdown
from .state import step_quadrature

__all__ = ["Control", "volume_rate", "path_rates"]

#: complex step of the directional derivative of the volume (the tangent scaled to max 1)
_H = 1e-20


class Control(LoadParameter):
    """The load parameter of ``load.control`` (:class:`fem_torus.scene.LoadParameter`) of a
    shooting state; :meth:`rate` from the rates of P and V along the path."""

    def value(self, state, quantity: str | None = None) -> float:
        """``quantity`` (``"P"``, ``"V"``, ``"m"``; default: the control's) at a state."""
        return self.of(state.P, float(state.values["volume"]), quantity)

    def rate(self, P: float, V: float, dP: float, dV: float, quantity: str | None = None) -> float:
        """The rate of ``quantity`` from the rates ``dP``, ``dV`` along the path at ``(P, V)``."""
        return self.rate_at(P, V, dP, dV, quantity)


def volume_rate(problem, layout, X, dX) -> float:
    """The derivative of the enclosed volume ``V(X)`` along ``dX`` (complex step, module notes).

    Parameters
    ----------
    problem : MultipleShooting or RelaxedShooting
    layout : Layout
    X, dX : ndarray
        A multiple-shooting vector and the direction (e.g. the path tangent).

    Returns
    -------
    float
        ``grad_X V . dX`` of ``V = 2 pi int_0^pi rho^2 eta' dtheta`` (whole torus), with the
        rigid rim's contact region.

    Raises
    ------
    Breakdown
        If the integration along the perturbed trajectory fails.
    """
    X = np.asarray(X, dtype=float)
    dX = np.asarray(dX, dtype=float)
    size = float(np.max(np.abs(dX)))
    if not size > 0.0:
        return 0.0
    u = dX / size
    lanes, n, _ = problem._lanes(layout, X, False)
    smap = problem._start_map(layout)
    y_dir = np.zeros((4, n))
    for c in range(4):
        cols = smap[:, c]
        have = cols >= 0
        y_dir[c, have] = u[cols[have]]  # (the junction's rho = a and the fixed starts: 0)
    Xc = X + 1j * _H * u
    theta_a, length = problem.regions_of(layout, Xc)
    theta_a = np.asarray(theta_a, dtype=complex)
    length = np.asarray(length, dtype=complex)
    P = np.asarray(lanes.P, dtype=float) + 1j * _H * u[2]
    perturbed = LaneSet(lanes.y0 + 1j * _H * y_dir, theta_a, length, P, lanes.k, n, lanes.wrinkled)
    res = integrate_lanes(problem.model, perturbed, dense=True, max_steps=MAX_STEPS)
    if not res.ok:
        raise Breakdown(f"volume rate: {res.why}", math.nan)
    tau, wt = step_quadrature(res.ts)  # build_state's quadrature
    Y = res.at(tau)  # (4, n, ng), complex
    rho, deta = Y[0], Y[3]
    vol = np.sum(wt[None, :] * length[:, None] * rho * rho * deta)
    d_half = vol.imag / _H
    if problem.kind == "rigid":
        # the contact region: rho = a, so its volume is a^2 times its rise, which the far-end
        # row eta(pi - C) + rise = 0 (kept by the tangent) makes -a^2 d eta(pi - C)
        a = problem.model.rim_radius
        d_half -= a * a * res.y_end[1, -1].imag / _H
    return float(2.0 * math.pi * d_half * size)


def path_rates(problem, layout, X, fixed: int, J=None) -> tuple[np.ndarray, float, float]:
    """The path tangent at a converged ``X`` and the rates of P and V along it.

    Parameters
    ----------
    problem, layout, X
        A converged state of the shooting equations.
    fixed : int
        The entry of ``X`` the tangent is normalised on (``t[fixed] = 1``; -1: ``theta_w``).
    J : sparse matrix, optional
        The Jacobian at exactly ``X`` if already computed (else computed here).

    Returns
    -------
    t : ndarray
        ``dX / dX[fixed]``.
    dP, dV : float
        ``t[2]`` and ``grad_X V . t``.
    """
    if J is None:
        J = problem.jacobian(layout, X)[1]
    t = LinearSolver.of(J, fixed % len(X)).tangent()
    return t, float(t[2]), volume_rate(problem, layout, X, t)
