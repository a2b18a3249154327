"""Mooney-Rivlin membrane: strain energy, its derivatives and the stress resultants.

All functions are vectorised over arrays of any (common) shape, one entry per quadrature point.

Notes
-----
Non-dimensional Mooney-Rivlin energy per unit undeformed volume (C1 = 1, incompressible,
lam3 = 1 / (lam1 lam2)):

.. math::

    W = I_1 - 3 + C_2 (I_2 - 3), \\quad
    I_1 = \\lambda_1^2 + \\lambda_2^2 + \\lambda_1^{-2}\\lambda_2^{-2}, \\quad
    I_2 = \\lambda_1^{-2} + \\lambda_2^{-2} + \\lambda_1^2 \\lambda_2^2

with the derivatives (and 1 <-> 2 by symmetry)

.. math::

    W_{,1} = 2 \\lambda_1 (1 - \\lambda_1^{-4}\\lambda_2^{-2})(1 + C_2 \\lambda_2^2), \\quad
    W_{,11} = 2 + 6 \\lambda_1^{-4}\\lambda_2^{-2} + C_2 (6 \\lambda_1^{-4} + 2 \\lambda_2^2),
    \\quad
    W_{,12} = 4 \\lambda_1^{-3}\\lambda_2^{-3} + 4 C_2 \\lambda_1 \\lambda_2 .

On the meridian theta in [0, pi] of the torus (ring radius 1, section radius r),
A = 1 + r cos(theta), s = sqrt(rho'^2 + eta'^2), lam1 = s / r, lam2 = rho / A, and the
membrane part of the potential per 2 pi h C1 is the integrand

.. math::

    \\mathcal{L}_m(\\rho, \\rho', \\eta') = r A \\, W(\\lambda_1, \\lambda_2).

Its gradient in y = (rho, rho', eta') is

.. math::

    \\partial_\\rho \\mathcal{L}_m = r W_{,2}, \\quad
    (\\partial_{\\rho'}, \\partial_{\\eta'}) \\mathcal{L}_m = A W_{,1} \\, \\mathbf{t},
    \\quad \\mathbf{t} = (\\rho', \\eta') / s,

and its Hessian, with n = (-eta', rho') / s the unit normal,

.. math::

    \\partial_{\\rho\\rho} = r W_{,22} / A, \\quad
    \\partial_{\\rho (\\rho', \\eta')} = W_{,12} \\, \\mathbf{t}, \\quad
    \\partial_{(\\rho', \\eta')^2} = A \\left( \\frac{W_{,11}}{r} \\mathbf{t}\\mathbf{t}^T
    + \\frac{W_{,1}}{s} \\mathbf{n}\\mathbf{n}^T \\right).

Cauchy stress resultants (per C1 h):

.. math::

    T_1 = \\frac{W_{,1}}{\\lambda_2} = 2 (\\lambda_1/\\lambda_2 - \\lambda_1^{-3}\\lambda_2^{-3})
    (1 + C_2 \\lambda_2^2), \\quad
    T_2 = \\frac{W_{,2}}{\\lambda_1}.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "energy",
    "dW",
    "d2W",
    "stress_resultants",
    "lam1_from_W1",
    "density",
    "HESS_INDEX",
]

# Symmetric 3x3 Hessians are stored as 6 components in this order of (i, j) pairs of
# y = (rho, rho', eta').
HESS_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def energy(lam1, lam2, C2):
    """Strain energy W(lam1, lam2) per unit undeformed volume (C1 = 1)."""
    inv = 1.0 / (lam1 * lam2) ** 2
    I1 = lam1**2 + lam2**2 + inv
    I2 = lam1**-2 + lam2**-2 + 1.0 / inv
    return I1 - 3.0 + C2 * (I2 - 3.0)


def dW(lam1, lam2, C2):
    """First derivatives (W_1, W_2) of :func:`energy`."""
    inv = 1.0 / (lam1 * lam2) ** 2
    W1 = 2.0 * lam1 * (1.0 - inv / lam1**2) * (1.0 + C2 * lam2**2)
    W2 = 2.0 * lam2 * (1.0 - inv / lam2**2) * (1.0 + C2 * lam1**2)
    return W1, W2


def d2W(lam1, lam2, C2):
    """Second derivatives (W_11, W_12, W_22) of :func:`energy`."""
    inv = 1.0 / (lam1 * lam2) ** 2
    W11 = 2.0 + 6.0 * inv / lam1**2 + C2 * (6.0 / lam1**4 + 2.0 * lam2**2)
    W22 = 2.0 + 6.0 * inv / lam2**2 + C2 * (6.0 / lam2**4 + 2.0 * lam1**2)
    W12 = 4.0 * inv / (lam1 * lam2) + 4.0 * C2 * lam1 * lam2
    return W11, W12, W22


def stress_resultants(lam1, lam2, C2):
    """Cauchy stress resultants (T1, T2) per C1 h (paper eqs. 22-23)."""
    W1, W2 = dW(lam1, lam2, C2)
    return W1 / lam2, W2 / lam1


def lam1_from_W1(W1, lam2, C2, guess, iterations=30):
    """Solve W_1(lam1, lam2) = W1 for lam1 > 0 (W_1 increases monotonically in lam1).

    Safeguarded Newton iterations, vectorised; ``guess`` is a positive starting value.

    Notes
    -----
    With f(lam1) = lam1 - lam1^-3 lam2^-2, W_1 = 2 (1 + C2 lam2^2) f(lam1), and
    f'(lam1) = 1 + 3 lam1^-4 lam2^-2 > 0, so the root is unique.
    """
    target = np.asarray(W1, dtype=float) / (2.0 * (1.0 + C2 * lam2**2))
    lam = np.array(guess, dtype=float, copy=True)
    lam = np.where(np.isfinite(lam) & (lam > 0), lam, 1.0)
    c = 1.0 / lam2**2
    for _ in range(iterations):
        f = lam - c / lam**3 - target
        step = f / (1.0 + 3.0 * c / lam**4)
        new = lam - step
        new = np.where(new > 0, new, 0.5 * lam)
        done = np.abs(new - lam) <= 1e-15 * new
        lam = new
        if np.all(done):
            break
    return lam


def density(y, A, r, C2, order=2):
    """Membrane integrand r A W and its derivatives in y = (rho, rho', eta').

    Parameters
    ----------
    y : ndarray, shape (3, ...)
        rho, rho', eta' at the quadrature points.
    A : ndarray
        1 + r cos(theta) at the same points.
    r, C2 : float
        Section radius and Mooney-Rivlin ratio.
    order : {0, 1, 2}
        Highest derivative returned.

    Returns
    -------
    value : ndarray
        r A W.
    grad : ndarray, shape (3, ...), if order >= 1
    hess : ndarray, shape (6, ...), if order >= 2
        Components in :data:`HESS_INDEX` order.
    """
    rho, drho, deta = y
    s = np.sqrt(drho**2 + deta**2)
    lam1 = s / r
    lam2 = rho / A
    value = r * A * energy(lam1, lam2, C2)
    if order == 0:
        return (value,)
    W1, W2 = dW(lam1, lam2, C2)
    t1, t2 = drho / s, deta / s
    grad = np.stack([r * W2, A * W1 * t1, A * W1 * t2])
    if order == 1:
        return value, grad
    W11, W12, W22 = d2W(lam1, lam2, C2)
    a = A * W11 / r
    b = A * W1 / s
    hess = np.stack([
        r * W22 / A,
        W12 * t1,
        W12 * t2,
        a * t1 * t1 + b * t2 * t2,
        (a - b) * t1 * t2,
        a * t2 * t2 + b * t1 * t1,
    ])  # fmt: skip
    return value, grad, hess
