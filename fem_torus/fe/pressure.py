"""Follower pressure as a volume potential, with its consistent (symmetric) load stiffness.

Notes
-----
The pressure term of the potential (per 2 pi h C1, upper half of the meridian) is

.. math::

    \\Pi_p = -P \\, \\frac{V_{half}}{2\\pi} = -\\frac{P}{2} \\int_0^\\pi \\rho^2 \\eta' \\, d\\theta,
    \\qquad \\mathcal{L}_p(\\rho, \\eta') = -\\frac{P}{2} \\rho^2 \\eta' .

Its first variation is the follower load (normal to the deformed meridian, after integrating
by parts with eta(0) = eta(pi) = 0), its second variation the load stiffness. In
y = (rho, rho', eta'):

.. math::

    \\partial_y \\mathcal{L}_p = -P (\\rho \\eta', 0, \\rho^2/2), \\qquad
    \\partial_{\\rho\\rho} \\mathcal{L}_p = -P \\eta', \\quad
    \\partial_{\\rho\\eta'} \\mathcal{L}_p = -P \\rho,

all other second derivatives zero. The Hessian is symmetric because the load derives from a
potential. The derivative of the gradient with respect to P (needed by the arc-length
corrector) is the gradient at P = 1.

The enclosed volume of the whole torus (both halves) is V = 2 pi int_0^pi rho^2 eta' dtheta.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["density", "add_derivatives", "enclosed_volume", "load_gradient"]


def enclosed_volume(y, w) -> float:
    """Volume V = 2 pi int_0^pi rho^2 eta' dtheta enclosed by the whole torus.

    Parameters
    ----------
    y : ndarray
        (rho, rho', eta') at quadrature points, shape (3, ...).
    w : ndarray
        The quadrature weights of those points, shape (...).

    Returns
    -------
    float
        V (the radius of the rim's axis is the length unit).
    """
    return 2.0 * math.pi * float(np.sum(w * y[0] ** 2 * y[2]))


def density(y, P, order=2):
    """Pressure integrand -(P/2) rho^2 eta' and its derivatives in y = (rho, rho', eta').

    Returns ``value`` and, with ``order`` >= 1 and >= 2, the gradient (3, ...) and the Hessian
    (6, ...) in :data:`fem_torus.fe.membrane.HESS_INDEX` order.
    """
    rho, _, deta = y
    value = -0.5 * P * rho**2 * deta
    if order == 0:
        return (value,)
    zero = np.zeros_like(rho)
    grad = np.stack([-P * rho * deta, zero, -0.5 * P * rho**2])
    if order == 1:
        return value, grad
    hess = np.stack([-P * deta, zero, -P * rho, zero, zero, zero])
    return value, grad, hess


def add_derivatives(y, P, grad, hess=None):
    """Add the pressure integrand's gradient (and Hessian) of :func:`density` to arrays, in place.

    ``grad`` (3, ...) and ``hess`` (6, ...) hold another integrand's derivatives (the
    membrane's), as written by :func:`fem_torus.fe.membrane.derivatives`; only the nonzero
    terms -P rho eta', -P rho^2 / 2 (gradient) and -P eta', -P rho (Hessian) are added.
    """
    rho, _, deta = y
    Prho = P * rho
    grad[0] -= Prho * deta
    grad[2] -= 0.5 * Prho * rho
    if hess is not None:
        hess[0] -= P * deta
        hess[2] -= Prho


def load_gradient(y):
    """d(grad L_p)/dP: the gradient of the pressure integrand at P = 1."""
    rho, _, deta = y
    return np.stack([-rho * deta, np.zeros_like(rho), -0.5 * rho**2])
