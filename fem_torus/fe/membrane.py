"""Membrane element: the integrand r A W(lam1, lam2), its derivatives and the stress resultants.

The law W is a :class:`fem_torus.materials.Material` (any model of the scene's
``material.model``; a float is taken as the Mooney-Rivlin C2, for the paper's scenes). All
functions are vectorised over arrays of any (common) shape, one entry per quadrature point,
real or complex (the complex step of ``fe.junction``).

Notes
-----
On the meridian theta in [0, pi] of the torus (ring radius 1, section radius r),
A = 1 + r cos(theta), s = sqrt(rho'^2 + eta'^2), lam1 = s / r, lam2 = rho / A, and the
membrane part of the potential per 2 pi h S is the integrand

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

Cauchy stress resultants (per S h, S the scene's stress unit; S = C1 for Mooney-Rivlin):

.. math::

    T_1 = \\frac{W_{,1}}{\\lambda_2}, \\quad T_2 = \\frac{W_{,2}}{\\lambda_1}.
"""

from __future__ import annotations

import numpy as np

from ..materials import as_material

__all__ = [
    "energy",
    "dW",
    "d2W",
    "stress_resultants",
    "lam1_from_W1",
    "density",
    "derivatives",
    "HESS_INDEX",
]

# Symmetric 3x3 Hessians are stored as 6 components in this order of (i, j) pairs of
# y = (rho, rho', eta').
HESS_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def energy(lam1, lam2, material):
    """Strain energy W(lam1, lam2) per unit undeformed volume, per S."""
    return as_material(material).energy(lam1, lam2)


def dW(lam1, lam2, material):
    """First derivatives (W_1, W_2) of :func:`energy`."""
    return as_material(material).dW(lam1, lam2)


def d2W(lam1, lam2, material):
    """Second derivatives (W_11, W_12, W_22) of :func:`energy`."""
    return as_material(material).d2W(lam1, lam2)


def stress_resultants(lam1, lam2, material):
    """Cauchy stress resultants (T1, T2) = (W_1 / lam2, W_2 / lam1) per S h (paper eqs. 22-23)."""
    return as_material(material).stress_resultants(lam1, lam2)


def lam1_from_W1(W1, lam2, material, guess, iterations=30):
    """Solve W_1(lam1, lam2) = W1 for lam1 > 0 (W_1 increases monotonically in lam1).

    Safeguarded Newton iterations, vectorised; ``guess`` is a positive starting value.
    """
    return as_material(material).lam1_from_W1(W1, lam2, guess, iterations)


def density(y, A, r, material, order=2):
    """Membrane integrand r A W and its derivatives in y = (rho, rho', eta').

    Parameters
    ----------
    y : ndarray, shape (3, ...)
        rho, rho', eta' at the quadrature points.
    A : ndarray
        1 + r cos(theta) at the same points.
    r : float
        Section radius.
    material : Material or float
        The membrane law (a float: the Mooney-Rivlin C2).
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
    law = as_material(material)
    rho, drho, deta = y
    s = np.sqrt(drho**2 + deta**2)
    lam1 = s / r
    lam2 = rho / A
    value = r * A * law.energy(lam1, lam2)
    if order == 0:
        return (value,)
    W1, W2 = law.dW(lam1, lam2)
    t1, t2 = drho / s, deta / s
    grad = np.stack([r * W2, A * W1 * t1, A * W1 * t2])
    if order == 1:
        return value, grad
    W11, W12, W22 = law.d2W(lam1, lam2)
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


def derivatives(y, A, r, material, order=2, grad=None, hess=None):
    """Gradient and (``order`` 2) Hessian of the membrane integrand r A W, written into arrays.

    The values of :func:`density` (the gradient and Hessian of the module notes) without the
    energy itself, for the assembly's hot path: ``grad`` (3, ...) and ``hess`` (6, ...) may be
    given (views of the caller's buffers, of any strides, e.g. slices of a larger array), so
    that nothing is stacked. The last three Hessian components use t1^2 + t2^2 = 1:
    a t1^2 + b t2^2 = b + (a - b) t1^2 with a = A W_11 / r, b = A W_1 / s (equal to rounding).

    Parameters
    ----------
    y : sequence of 3 ndarrays
        rho, rho', eta' at the quadrature points.
    A : ndarray
        1 + r cos(theta) at the same points.
    r : float
        Section radius.
    material : Material or float
        The membrane law.
    order : {1, 2}
        Highest derivative.
    grad, hess : ndarray, optional
        Outputs of shapes (3, ...) and (6, ...) (:data:`HESS_INDEX` order); new arrays when
        not given.

    Returns
    -------
    grad : ndarray
    hess : ndarray, if order >= 2
    """
    law = as_material(material)
    rho, drho, deta = y
    s = np.sqrt(drho * drho + deta * deta)
    lam1 = s / r
    lam2 = rho / A
    W = law.derivatives(lam1, lam2, order)
    W1, W2 = W[0], W[1]
    inv_s = 1.0 / s
    t1, t2 = drho * inv_s, deta * inv_s
    shape = np.shape(s)
    if grad is None:
        grad = np.empty((3, *shape), dtype=np.result_type(s, A))
    AW1 = A * W1
    np.multiply(r, W2, out=grad[0])
    np.multiply(AW1, t1, out=grad[1])
    np.multiply(AW1, t2, out=grad[2])
    if order < 2:
        return grad
    W11, W12, W22 = W[2], W[3], W[4]
    if hess is None:
        hess = np.empty((6, *shape), dtype=grad.dtype)
    # a t1^2 + b t2^2 = b + (a - b) t1^2 and a t2^2 + b t1^2 = a - (a - b) t1^2
    a = A * W11 / r
    b = AW1 * inv_s
    dt1 = (a - b) * t1
    x = dt1 * t1
    np.divide(r * W22, A, out=hess[0])
    np.multiply(W12, t1, out=hess[1])
    np.multiply(W12, t2, out=hess[2])
    np.add(b, x, out=hess[3])
    np.multiply(dt1, t2, out=hess[4])
    np.subtract(a, x, out=hess[5])
    return grad, hess
