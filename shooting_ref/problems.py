"""Single-shooting problems (the paper's): unknowns and residuals for the three rims.

These integrate the whole meridian from the outer equator; they serve the ``nelder-mead``
search where single shooting is well conditioned (see ``multiple`` for the default solver).
Each problem works on one vector ``Z`` of ``n + 1`` numbers, ``n`` of which are found by the
search while one is held fixed as the continuation parameter:

=================  ====================================  ======================================
rim                ``Z``                                  residual ``R(Z)`` (``n`` entries)
=================  ====================================  ======================================
none               ``(rho(0), eta'(0), P)``               ``(rho'(pi), eta(pi))``
compliant          ``(rho(0), eta'(0), P, C)``            ``(rho'(pi), eta(pi), C(Z) - C)``
rigid              ``(rho(0), eta'(0), P, C)``            ``(rho(pi-C) - (1-r), rho'(pi-C),
                                                          eta(pi))``
=================  ====================================  ======================================

For the rigid rim the contact region ``pi - C <= theta <= pi`` is not integrated as an ODE:
there ``rho = 1 - r``, ``rho' = 0`` and ``eta'`` follows pointwise from the first integral
``L`` of the free region (the same constant), so ``eta(pi)`` is ``eta(pi - C)`` plus a
Gauss-Legendre quadrature of that ``eta'``. The paper's residual (its eq. 25) asks for
lambda1 continuity at the junction instead of ``eta(pi) = 0``; with ``rho'(pi - C) = 0`` and the
shared ``L`` that continuity holds by itself, so it is checked, not imposed.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import chebyshev, legendre

from .material import derivatives, energy, lam1_from_dW1
from .meridian import Model, accelerations, first_integral, integrate

__all__ = ["Breakdown", "FreeProblem", "CompliantProblem", "RigidProblem", "ContactRegion", "make_problem"]

# Central differences of the shooting Jacobian, step relative to max(|Z_i|, 1): the residual
# map is ill-conditioned (condition numbers 1e3-1e5), so a forward-difference Jacobian
# (relative error ~1e-6 at best) would turn Newton's method into a slow linear iteration.
_FD_REL = 1e-5
_N_GAUSS = 40  # Gauss-Legendre points over the rigid contact region (smooth integrand)
_N_CHEB = 48  # Chebyshev degree of eta' in the contact region, for eta(theta) on the grid
_GAUSS = legendre.leggauss(_N_GAUSS)


class Breakdown(RuntimeError):
    """A trajectory that is not a taut membrane (no residual can be formed)."""

    def __init__(self, why: str, theta: float):
        self.why, self.theta = why, theta
        super().__init__(f"{why} at theta = {theta:.6g}")


def _steps(Z) -> np.ndarray:
    return _FD_REL * np.maximum(np.abs(Z), 1.0)


def _copies(Z, cols):
    """Starts for central differences: ``Z``, then ``Z +- h_i e_i`` for ``i`` in ``cols``."""
    h = _steps(Z)
    starts = [np.array(Z, dtype=float)]
    for i in cols:
        e = np.zeros(len(Z))
        e[i] = h[i]
        starts += [Z + e, Z - e]
    return starts, h


class FreeProblem:
    """Free inflation (``k = 0``) or inflation over a compliant rim (``k > 0``).

    Parameters
    ----------
    model : Model
    """

    names = ("rho0", "eta1", "P")
    n = 2

    def __init__(self, model: Model):
        self.model = model
        self.evaluations = 0  # trajectories integrated (one per copy)

    @property
    def undeformed(self) -> np.ndarray:
        """``Z`` of the stress-free torus (P = 0)."""
        r = self.model.r
        return np.array([1.0 + r, r, 0.0])

    def _run(self, starts, **kw):
        traj = integrate(self.model, starts, math.pi, **kw)
        self.evaluations += len(starts)
        if not traj.ok:
            raise Breakdown(traj.why, traj.theta)
        return traj

    def residual(self, Z) -> np.ndarray:
        """``(rho'(pi), eta(pi))`` for the start ``Z``."""
        y = self._run([Z]).y_end[0]
        return np.array([y[2], y[1]])

    def jacobian(self, Z, cols=(0, 1, 2)):
        """Residual and its Jacobian ``dR/dZ`` (``n x (n + 1)``) by internal differences.

        Only the columns ``cols`` are computed (the others are zero).
        """
        Z = np.asarray(Z, dtype=float)
        starts, h = _copies(Z, cols)
        y = self._run(starts).y_end
        R = np.array([y[:, 2], y[:, 1]])
        J = np.zeros((2, 3))
        for j, i in enumerate(cols):
            J[:, i] = (R[:, 1 + 2 * j] - R[:, 2 + 2 * j]) / (2.0 * h[i])
        return R[:, 0].copy(), J


class CompliantProblem(FreeProblem):
    """The compliant rim with the contact angle in ``Z``: ``(rho(0), eta'(0), P, C)``.

    The paper's single shooting integrates through the switch at ``rho = 1 - r`` (an event);
    ``C`` is where that happens. As an entry of ``Z`` it gets the equation
    ``C(trajectory) - C = 0``, so that any entry of ``Z`` -- also ``C`` -- can be held as the
    continuation parameter, as in the multiple-shooting problem.
    """

    names = ("rho0", "eta1", "P", "C")
    n = 3

    @property
    def undeformed(self) -> np.ndarray:
        r = self.model.r
        return np.array([1.0 + r, r, 0.0, 0.0])

    def residual(self, Z) -> np.ndarray:
        traj = self._run([Z[:3]])
        y = traj.y_end[0]
        C = math.pi - traj.crossings[-1] if traj.crossings and y[0] < self.model.rim_radius else 0.0
        return np.array([y[2], y[1], C - Z[3]])


class ContactRegion:
    """The rigid-rim contact region ``theta_j <= theta <= pi`` for given ``L`` and ``P``.

    Notes
    -----
    With :math:`\\rho = 1 - r` and :math:`\\rho' = 0`, :math:`s = |\\eta'|` and the first
    integral reads :math:`\\rho_0 W_1(\\lambda_1, \\lambda_2)\\,\\mathrm{sign}(\\eta')
    = 2L + P (1 - r)^2/2`, with :math:`\\lambda_2 = (1 - r)/\\rho_0`. For a taut meridian
    (:math:`W_1 > 0`) this fixes the sign of :math:`\\eta'` and, through
    :func:`~shooting_ref.material.lam1_from_dW1`, :math:`\\lambda_1 = |\\eta'|/r`.
    """

    def __init__(self, model: Model, theta_j: float, L: float, P: float):
        self.model, self.theta_j, self.L, self.P = model, float(theta_j), float(L), float(P)
        self._cheb = None

    def eta_prime(self, theta):
        r, law = self.model.r, self.model.material
        a = self.model.rim_radius
        rho0 = 1.0 + r * np.cos(theta)
        lam2 = a / rho0
        A = (2.0 * self.L + 0.5 * self.P * a**2) / rho0
        sign = np.where(A > 0.0, 1.0, -1.0)
        return sign * r * lam1_from_dW1(np.abs(A), lam2, law)

    def _nodes(self):
        x, w = _GAUSS
        half = 0.5 * (math.pi - self.theta_j)
        return self.theta_j + half * (x + 1.0), half * w

    def rise(self) -> float:
        """``eta(pi) - eta(theta_j)``: the quadrature of ``eta'`` over the region."""
        t, w = self._nodes()
        return float(w @ self.eta_prime(t))

    def rise_gradient(self):
        r"""Partial derivatives of :meth:`rise` with respect to ``L``, ``P`` and ``theta_j``.

        Notes
        -----
        In contact :math:`W_1(\lambda_1, \lambda_2) = |A|`, :math:`A = (2L + P(1-r)^2/2)/\rho_0`,
        :math:`\eta' = \mathrm{sign}(A)\, r\lambda_1`, so
        :math:`\partial\eta'/\partial A = r / W_{11}`; the end ``theta_j`` moves the lower limit.
        """
        r, law = self.model.r, self.model.material
        a = self.model.rim_radius
        t, w = self._nodes()
        rho0 = 1.0 + r * np.cos(t)
        lam2 = a / rho0
        deta = self.eta_prime(t)
        W11 = derivatives(np.abs(deta) / r, lam2, law)[2]
        dA = r / (W11 * rho0)  # d eta' / d (rho0 A)
        dL = float(w @ (2.0 * dA))
        dP = float(w @ (0.5 * a**2 * dA))
        dth = -float(self.eta_prime(self.theta_j))
        return dL, dP, dth

    def integrals(self):
        """``(energy, rho^2 eta')`` integrals over the region (see ``meridian``)."""
        r, law, P = self.model.r, self.model.material, self.P
        a = self.model.rim_radius
        t, w = self._nodes()
        rho0 = 1.0 + r * np.cos(t)
        deta = self.eta_prime(t)
        dens = r * rho0 * energy(np.abs(deta) / r, a / rho0, law)
        vol = a**2 * float(w @ deta)
        return float(w @ dens) - 0.5 * P * vol, vol

    def eta_from_junction(self, theta):
        """``eta(theta) - eta(theta_j)`` from a Chebyshev antiderivative of ``eta'`` (0 for a
        region of zero length, the contact event ``C = 0``)."""
        if not self.theta_j < math.pi:
            return np.zeros_like(np.asarray(theta, dtype=float))
        if self._cheb is None:
            f = chebyshev.Chebyshev.interpolate(self.eta_prime, _N_CHEB, domain=[self.theta_j, math.pi])
            self._cheb = f.integ(lbnd=self.theta_j)
        return self._cheb(theta)


class RigidProblem:
    """Inflation over a rigid frictionless rim; the contact angle ``C`` is part of ``Z``."""

    names = ("rho0", "eta1", "P", "C")
    n = 3

    def __init__(self, model: Model):
        self.model = model
        self.evaluations = 0

    @property
    def undeformed(self) -> np.ndarray:
        r = self.model.r
        return np.array([1.0 + r, r, 0.0, 0.0])

    def _run(self, starts, theta_j, **kw):
        if not 0.0 < theta_j < math.pi:
            raise Breakdown("contact angle outside (0, pi)", theta_j)
        traj = integrate(self.model, starts, theta_j, **kw)
        self.evaluations += len(starts)
        if not traj.ok:
            raise Breakdown(traj.why, traj.theta)
        return traj

    def junction_L(self, theta_j, y, P):
        """First integral ``L`` from the free-region state ``y`` at the junction."""
        m = self.model
        return float(first_integral(math.cos(theta_j), y[0], y[2], y[3], P, m.r, m.material))

    def _res(self, theta_j, y, P):
        region = ContactRegion(self.model, theta_j, self.junction_L(theta_j, y, P), P)
        return np.array([y[0] - self.model.rim_radius, y[2], y[1] + region.rise()]), region

    def residual(self, Z) -> np.ndarray:
        theta_j = math.pi - Z[3]
        y = self._run([Z[:3]], theta_j).y_end[0]
        return self._res(theta_j, y, Z[2])[0]

    def jacobian(self, Z, cols=(0, 1, 2, 3)):
        """Residual and ``dR/dZ`` (``3 x 4``); the ``C`` column is analytic.

        Only the columns ``cols`` are computed (the others are zero).

        Notes
        -----
        Moving the junction by ``dC`` moves ``theta_j = pi - C`` by ``-dC``; ``L`` is constant
        along the free trajectory, so only the end values move:
        ``dR/dC = -(rho', rho'', eta' - eta'_contact)`` at ``theta_j``.
        """
        Z = np.asarray(Z, dtype=float)
        theta_j = math.pi - Z[3]
        fd = [i for i in cols if i < 3]
        starts, h = _copies(Z[:3], fd)
        y = self._run(starts, theta_j).y_end
        R = [self._res(theta_j, y[j], starts[j][2]) for j in range(len(starts))]
        J = np.zeros((3, 4))
        for j, i in enumerate(fd):
            J[:, i] = (R[1 + 2 * j][0] - R[2 + 2 * j][0]) / (2.0 * h[i])
        R0, region = R[0]
        if 3 in cols:
            m = self.model
            rho, _, drho, deta = y[0]
            dd_rho = accelerations(
                math.cos(theta_j), math.sin(theta_j), rho, drho, deta, Z[2], m.r, m.material, 0.0
            )[0]
            deta_c = float(region.eta_prime(theta_j))
            J[:, 3] = -np.array([drho, dd_rho, deta - deta_c])
        return R0, J


def make_problem(model: Model, rim_kind: str | None):
    """The single-shooting problem for a rim kind (None = free, "compliant", "rigid")."""
    if rim_kind == "rigid":
        return RigidProblem(model)
    if rim_kind == "compliant":
        return CompliantProblem(model)
    return FreeProblem(model)
