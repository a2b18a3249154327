"""Contact with the rim: the compliant rim as a penalty energy, the rigid rim as a constraint.

Compliant rim
-------------
A cylinder of radius 1 - r with a linear distributed stiffness k (paper eq. 11): energy
(k/2) gap^2 per unit deformed area, gap = <1 - r - rho>_+. Per 2 pi h C1 the integrand is

.. math::

    \\mathcal{L}_k = f(\\rho) \\, s, \\qquad f(\\rho) = \\frac{k}{2} g_+^2 \\rho, \\quad
    g = 1 - r - \\rho, \\quad s = \\sqrt{\\rho'^2 + \\eta'^2},

with, in y = (rho, rho', eta') and t = (rho', eta') / s, n = (-eta', rho') / s,

.. math::

    \\partial_y \\mathcal{L}_k = (f' s, \\; f \\mathbf{t}), \\qquad
    f' = \\frac{k}{2} (g_+^2 - 2 g_+ \\rho), \\qquad
    f'' = k (H(g) \\rho - 2 g_+),

    \\partial_{\\rho\\rho} \\mathcal{L}_k = f'' s, \\quad
    \\partial_{\\rho (\\rho', \\eta')} \\mathcal{L}_k = f' \\mathbf{t}, \\quad
    \\partial_{(\\rho', \\eta')^2} \\mathcal{L}_k = \\frac{f}{s} \\mathbf{n}\\mathbf{n}^T .

H is the Heaviside function: the integrand is C^1 in rho with a jump of its second derivative
at the junction rho = 1 - r, so Newton with H in the tangent is a semi-smooth Newton method.
The element containing the junction is integrated with its Gauss rule split at the junction
(:class:`fem_torus.fe.assembly.Problem`), so the quadrature sees a smooth integrand on each
side and P2 keeps its accuracy. The contact stress is sigma_n = k (1 - r - rho)_+. A stiff rim's
boundary layer at the junction is resolved by a refinement that follows the junction
(:mod:`fem_torus.fe.layer`).

Rigid rim
---------
Two discretisations (``fe.contact``). The default, ``moving-node``, puts a mesh vertex at the
contact junction, its theta an unknown (:mod:`fem_torus.fe.junction`): full order. The
node-based one, ``active-set``, is described here: the constraint rho >= 1 - r at the nodes of
the fixed mesh, frictionless, enforced exactly by a primal-dual active set (a semi-smooth
Newton method on the complementarity conditions) :class:`RigidActiveSet`; its contact angle
converges at first order in h, the junction lying between nodes. The multiplier of node a is
the reaction of its rho equation, mu_a = dPi/drho_a >= 0 (the rim can only push); the contact
stress per unit deformed area is sigma_n = mu_a / int phi_a rho s dtheta.
"""

from __future__ import annotations

import numpy as np

__all__ = ["compliant_density", "compliant_factor", "compliant_stress", "RigidActiveSet"]


def compliant_density(y, a, k, order=2):
    """Compliant-rim integrand (k/2) <a - rho>_+^2 rho s and its derivatives in y.

    ``a`` is the rim radius (``rim.radius``, 1 - r by default).

    Returns ``value`` and, with ``order`` >= 1 and >= 2, the gradient (3, ...) and the Hessian
    (6, ...) in :data:`fem_torus.fe.membrane.HESS_INDEX` order.
    """
    rho, drho, deta = y
    gap = np.maximum(a - rho, 0.0)
    s = np.sqrt(drho**2 + deta**2)
    f = 0.5 * k * gap**2 * rho
    value = f * s
    if order == 0:
        return (value,)
    t1, t2 = drho / s, deta / s
    df = 0.5 * k * (gap**2 - 2.0 * gap * rho)
    grad = np.stack([df * s, f * t1, f * t2])
    if order == 1:
        return value, grad
    # at the kink (touching, gap = 0) the tangent takes the contact branch: a Newton step from
    # a touching state then feels the rim instead of running into it (semi-smooth Newton may
    # use either one-sided derivative there)
    d2f = k * (np.where(a - rho >= 0.0, rho, 0.0) - 2.0 * gap)
    fs = f / s
    hess = np.stack([d2f * s, df * t1, df * t2, fs * t2 * t2, -fs * t1 * t2, fs * t1 * t1])
    return value, grad, hess


def compliant_factor(rho, a, k):
    """f(rho) = (k/2) <a - rho>_+^2 rho, the rim integrand per unit meridian length s (a the
    rim radius).

    The rim's share of the flux (dL_k/drho', dL_k/deta') is f t, t the unit tangent.
    """
    return 0.5 * k * np.maximum(a - np.asarray(rho, dtype=float), 0.0) ** 2 * rho


def compliant_stress(rho, a, k):
    """Contact stress sigma_n = k <a - rho>_+ of the compliant rim of radius a."""
    return k * np.maximum(a - np.asarray(rho, dtype=float), 0.0)


class RigidActiveSet:
    """Primal-dual active set for rho >= 1 - r at the rho unknowns ``dofs``.

    Parameters
    ----------
    dofs : ndarray of int
        Indices (in the unknown vector) of the constrained rho values.
    bound : float
        1 - r.
    c : ndarray
        Positive complementarity weights per constrained dof (a stiffness-like scale); they
        change the iterates, never the solution.

    Notes
    -----
    With the reaction mu_a = R_a(u) (the residual of the unconstrained rho equation) the
    complementarity conditions mu_a >= 0, g_a = rho_a - (1 - r) >= 0, mu_a g_a = 0 are
    written as C_a = mu_a - max(0, mu_a - c_a g_a) = 0. One semi-smooth Newton step on them is
    the primal-dual active set update

    .. math::

        \\mathcal{A} = \\{ a : \\mu_a - c_a g_a > 0 \\},

    where mu_a = 0 on the inactive set. Active dofs get the equation rho_a = 1 - r, inactive
    ones the unconstrained equation. A node is released only when its reaction turns negative
    (the rim would have to pull); a free node joins when it penetrates.

    Anti-cycling guard: if a set recurs within one Newton solve before convergence, the
    update is restricted to the single most violated change per iteration, which cannot
    cycle on a finite set while the residual decreases.
    """

    def __init__(self, dofs, bound, c):
        self.dofs = np.asarray(dofs, dtype=int)
        self.bound = float(bound)
        self.c = np.asarray(c, dtype=float)
        self.active = np.zeros(self.dofs.size, dtype=bool)
        self._seen: set[bytes] = set()
        self.guarded = False

    def reset_history(self):
        """Start a new Newton solve: forget the sets seen so far."""
        self._seen = {self.active.tobytes()}
        self.guarded = False

    def gaps(self, u):
        """g_a = rho_a - (1 - r) at the constrained dofs."""
        return u[self.dofs] - self.bound

    def update(self, u, R):
        """Update the active set from the iterate ``u`` and its unconstrained residual ``R``.

        Returns True when the set changed.
        """
        gap = self.gaps(u)
        mu = np.where(self.active, R[self.dofs], 0.0)
        indicator = mu - self.c * gap
        new = indicator > 0.0
        if self.guarded and np.count_nonzero(new != self.active) > 1:
            # one change only: the largest violation (penetration or negative reaction)
            violation = np.where(self.active, -mu, -gap * self.c)
            violation[new == self.active] = -np.inf
            a = int(np.argmax(violation))
            new = self.active.copy()
            new[a] = not new[a]
        changed = bool(np.any(new != self.active))
        self.active = new
        if changed:
            key = new.tobytes()
            if key in self._seen:
                self.guarded = True
            self._seen.add(key)
        return changed
