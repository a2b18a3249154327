"""Mooney-Rivlin and neo-Hookean membranes (S = C1, so C1 = 1 and ``C2`` is C2 / C1).

Notes
-----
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

Initial shear modulus :math:`\\mu_0 = 2 (1 + C_2)`; stable (Drucker) for C2 >= 0. The
neo-Hookean law is C2 = 0 (W = I1 - 3, mu0 = 2), evaluated by the same expressions.
"""

from __future__ import annotations

import numpy as np

from ._base import Material

__all__ = ["MooneyRivlin", "NeoHookean"]


class MooneyRivlin(Material):
    """W = (I1 - 3) + C2 (I2 - 3) in units of C1."""

    name = "mooney-rivlin"

    def __init__(self, C2: float):
        self.C2 = float(C2)

    @property
    def modulus(self) -> float:
        return 1.0 + self.C2

    def problem(self):
        return None if self.C2 >= 0 else f"C2 must be >= 0 (got {self.C2!r})"

    def energy(self, lam1, lam2):
        inv = 1.0 / (lam1 * lam2) ** 2
        I1 = lam1**2 + lam2**2 + inv
        I2 = lam1**-2 + lam2**-2 + 1.0 / inv
        return I1 - 3.0 + self.C2 * (I2 - 3.0)

    def dW(self, lam1, lam2):
        C2 = self.C2
        inv = 1.0 / (lam1 * lam2) ** 2
        W1 = 2.0 * lam1 * (1.0 - inv / lam1**2) * (1.0 + C2 * lam2**2)
        W2 = 2.0 * lam2 * (1.0 - inv / lam2**2) * (1.0 + C2 * lam1**2)
        return W1, W2

    def d2W(self, lam1, lam2):
        C2 = self.C2
        inv = 1.0 / (lam1 * lam2) ** 2
        W11 = 2.0 + 6.0 * inv / lam1**2 + C2 * (6.0 / lam1**4 + 2.0 * lam2**2)
        W22 = 2.0 + 6.0 * inv / lam2**2 + C2 * (6.0 / lam2**4 + 2.0 * lam1**2)
        W12 = 4.0 * inv / (lam1 * lam2) + 4.0 * C2 * lam1 * lam2
        return W11, W12, W22

    def derivatives(self, lam1, lam2, order=2):
        """:meth:`dW` and (order 2) :meth:`d2W` with their common terms computed once.

        Notes
        -----
        With x_i = lam_i^2, q_i = 2 + 2 C2 x_i and a_1 = lam1^-4 lam2^-2 (a_2 likewise),

        .. math::

            W_{,1} = \\lambda_1 (1 - a_1) q_2, \\quad
            W_{,11} = q_2 + 6 a_1 + 6 C_2 / x_1^2, \\quad
            W_{,12} = 4 / (\\lambda_1 \\lambda_2)^3 + 4 C_2 \\lambda_1 \\lambda_2 .
        """
        C2 = self.C2
        x1, x2 = lam1 * lam1, lam2 * lam2
        l12 = lam1 * lam2
        inv = 1.0 / (l12 * l12)
        a1, a2 = inv / x1, inv / x2
        q1, q2 = 2.0 + (2.0 * C2) * x1, 2.0 + (2.0 * C2) * x2
        W1 = lam1 * (1.0 - a1) * q2
        W2 = lam2 * (1.0 - a2) * q1
        if order < 2:
            return W1, W2
        W11 = q2 + 6.0 * a1 + (6.0 * C2) / (x1 * x1)
        W22 = q1 + 6.0 * a2 + (6.0 * C2) / (x2 * x2)
        W12 = 4.0 * inv / l12 + (4.0 * C2) * l12
        return W1, W2, W11, W12, W22

    def lam1_from_W1(self, W1, lam2, guess, iterations=30):
        """Solve W_1(lam1, lam2) = W1 for lam1 > 0 (safeguarded Newton, vectorised).

        Notes
        -----
        With f(lam1) = lam1 - lam1^-3 lam2^-2, W_1 = 2 (1 + C2 lam2^2) f(lam1), and
        f'(lam1) = 1 + 3 lam1^-4 lam2^-2 > 0, so the root is unique.
        """
        x2 = lam2 * lam2
        target = np.asarray(W1, dtype=float) / (2.0 * (1.0 + self.C2 * x2))
        lam = np.asarray(guess, dtype=float)
        lam = np.where(np.isfinite(lam) & (lam > 0), lam, 1.0)
        c = 1.0 / x2
        for _ in range(iterations):
            inv = 1.0 / lam
            a = c * (inv * inv * inv)  # c / lam^3 (products: the powers' libm calls cost more)
            new = lam - (lam - a - target) / (1.0 + 3.0 * a * inv)
            if not (new > 0).all():
                new = np.where(new > 0, new, 0.5 * lam)
            done = (np.abs(new - lam) <= 1e-15 * new).all()
            lam = new
            if done:
                break
        return lam

    def __repr__(self) -> str:
        return f"MooneyRivlin(C2={self.C2!r})"


class NeoHookean(MooneyRivlin):
    """W = I1 - 3 (Mooney-Rivlin with C2 = 0)."""

    name = "neo-hookean"

    def __init__(self):
        super().__init__(0.0)

    def __repr__(self) -> str:
        return "NeoHookean()"
