"""Mooney-Rivlin membrane: strain energy, its stretch derivatives and the stress resultants.

All functions take the principal stretches ``lam1`` (meridional) and ``lam2``
(circumferential) as floats or numpy arrays of one shape and return the same kind; the
thickness stretch follows from incompressibility, ``lam3 = 1 / (lam1 lam2)``. Energies and
stresses are per unit undeformed volume and scaled by C1 (so ``C1 = 1``, ``C2 = C2 / C1``).

This module is the reference solver's own statement of the material law; it is written out
here (and not imported from the finite-element package) so that the two solvers stay
independent.
"""

from __future__ import annotations

import numpy as np

__all__ = ["energy", "derivatives", "resultants", "lam1_from_dW1"]


def energy(lam1, lam2, C2: float):
    r"""Strain energy density W(lam1, lam2).

    Notes
    -----
    .. math::

        W = (I_1 - 3) + C_2 (I_2 - 3), \quad
        I_1 = \lambda_1^2 + \lambda_2^2 + \lambda_1^{-2}\lambda_2^{-2}, \quad
        I_2 = \lambda_1^{-2} + \lambda_2^{-2} + \lambda_1^{2}\lambda_2^{2}
    """
    a, b = lam1 * lam1, lam2 * lam2
    I1 = a + b + 1.0 / (a * b)
    I2 = 1.0 / a + 1.0 / b + a * b
    return (I1 - 3.0) + C2 * (I2 - 3.0)


def derivatives(lam1, lam2, C2: float):
    r"""First and second stretch derivatives of W: ``(W1, W2, W11, W12)``.

    Notes
    -----
    With :math:`q = 1/(\lambda_1^3 \lambda_2^2)`,

    .. math::

        W_1 &= \partial W/\partial\lambda_1
             = 2 (1 + C_2\lambda_2^2)(\lambda_1 - q), \\
        W_2 &= \partial W/\partial\lambda_2
             = 2 (1 + C_2\lambda_1^2)(\lambda_2 - 1/(\lambda_2^3\lambda_1^2)), \\
        W_{11} &= 2 (1 + C_2\lambda_2^2)(1 + 3 q/\lambda_1), \\
        W_{12} &= 4 C_2 \lambda_2 (\lambda_1 - q) + 4 (1 + C_2\lambda_2^2)\, q/\lambda_2 .

    :math:`W_{11} > 0` for all stretches, so :math:`W_1` is strictly increasing in
    :math:`\lambda_1` (used by :func:`lam1_from_dW1`).
    """
    a = 1.0 + C2 * lam2 * lam2
    q = 1.0 / (lam1 * lam1 * lam1 * lam2 * lam2)
    W1 = 2.0 * a * (lam1 - q)
    W2 = 2.0 * (1.0 + C2 * lam1 * lam1) * (lam2 - 1.0 / (lam2 * lam2 * lam2 * lam1 * lam1))
    W11 = 2.0 * a * (1.0 + 3.0 * q / lam1)
    W12 = 4.0 * C2 * lam2 * (lam1 - q) + 4.0 * a * q / lam2
    return W1, W2, W11, W12


def resultants(lam1, lam2, C2: float):
    r"""Cauchy stress resultants ``(T1, T2)`` per unit deformed length (scaled by C1 h).

    Notes
    -----
    Paper eqs. (22)-(23): :math:`T_1 = W_1/\lambda_2`, :math:`T_2 = W_2/\lambda_1`, i.e.

    .. math::

        T_1 = 2\left(\frac{\lambda_1}{\lambda_2} - \frac{1}{\lambda_1^3\lambda_2^3}\right)
              (1 + C_2\lambda_2^2), \qquad
        T_2 = 2\left(\frac{\lambda_2}{\lambda_1} - \frac{1}{\lambda_1^3\lambda_2^3}\right)
              (1 + C_2\lambda_1^2).
    """
    c = 1.0 / (lam1 * lam2) ** 3
    T1 = 2.0 * (lam1 / lam2 - c) * (1.0 + C2 * lam2 * lam2)
    T2 = 2.0 * (lam2 / lam1 - c) * (1.0 + C2 * lam1 * lam1)
    return T1, T2


def lam1_from_dW1(W1, lam2, C2: float, *, iterations: int = 60, rtol: float = 1e-15):
    r"""Invert :math:`W_1(\lambda_1, \lambda_2) = W_1` for :math:`\lambda_1` (``W1 > 0``).

    Parameters
    ----------
    W1 : float or ndarray
        Target value of :math:`\partial W/\partial\lambda_1`, positive (a taut meridian).
    lam2 : float or ndarray
        Circumferential stretch.

    Notes
    -----
    With :math:`b = W_1 / (2 (1 + C_2\lambda_2^2))` and :math:`c = \lambda_2^{-2}` the equation
    is :math:`f(\lambda) = \lambda - c\lambda^{-3} - b = 0`. ``f`` is increasing and concave,
    so Newton's method started left of the root, at :math:`\max(b, c^{1/4})`, increases
    monotonically to it.
    """
    W1 = np.asarray(W1, dtype=float)
    lam2 = np.asarray(lam2, dtype=float)
    b = W1 / (2.0 * (1.0 + C2 * lam2 * lam2))
    c = 1.0 / (lam2 * lam2)
    lam = np.maximum(b, c**0.25)
    for _ in range(iterations):
        step = (lam - c / lam**3 - b) / (1.0 + 3.0 * c / lam**4)
        lam = lam - step
        if np.all(np.abs(step) <= rtol * lam):
            break
    return lam
