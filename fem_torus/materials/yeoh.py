"""Yeoh membrane: a cubic in I1 - 3 (neo-Hookean for C10 = 1, C20 = C30 = 0).

Notes
-----
With :math:`x = I_1 - 3` and its stretch derivatives from :func:`~._base.i1_terms`,

.. math::

    W = C_{10} x + C_{20} x^2 + C_{30} x^3, \\quad
    W' = C_{10} + 2 C_{20} x + 3 C_{30} x^2, \\quad W'' = 2 C_{20} + 6 C_{30} x,

.. math::

    W_{,i} = W' x_{,i}, \\qquad W_{,ij} = W'' x_{,i} x_{,j} + W' x_{,ij} .

Initial shear modulus :math:`\\mu_0 = 2 C_{10}`. The law is taken as stable when
:math:`W'(x) > 0` for every :math:`x \\ge 0` (then T1 and T2 vanish exactly on the zero-stress
boundaries lam2 = lam1^(-1/2), lam1 = lam2^(-1/2), whatever the constants).
"""

from __future__ import annotations

import math

from ._base import Material, i1_terms

__all__ = ["Yeoh"]


class Yeoh(Material):
    """W = C10 (I1 - 3) + C20 (I1 - 3)^2 + C30 (I1 - 3)^3 in units of S."""

    name = "yeoh"

    def __init__(self, C10: float, C20: float = 0.0, C30: float = 0.0):
        self.C10, self.C20, self.C30 = float(C10), float(C20), float(C30)

    @property
    def modulus(self) -> float:
        return self.C10

    def problem(self):
        a, b, c = self.C10, 2.0 * self.C20, 3.0 * self.C30
        if not a > 0:
            return f"C10 must be > 0: the initial shear modulus is 2 C10 (got C10 = {a!r})"
        if c < 0:
            return f"C30 must be >= 0: else dW/dI1 turns negative at large I1 (got {self.C30!r})"
        # smallest value of W' on x >= 0
        x = -b / (2.0 * c) if c > 0 else (math.inf if b < 0 else 0.0)
        if x > 0 and (math.isinf(x) or a + b * x + c * x * x <= 0):
            at = "large I1" if math.isinf(x) else f"I1 - 3 = {x:.4g}"
            return f"dW/dI1 = C10 + 2 C20 x + 3 C30 x^2 must stay > 0 for all x = I1 - 3 >= 0 (not at {at})"
        return None

    def _f(self, x):
        C10, C20, C30 = self.C10, self.C20, self.C30
        return C10 + x * (2.0 * C20 + 3.0 * C30 * x), 2.0 * C20 + 6.0 * C30 * x

    def energy(self, lam1, lam2):
        x = i1_terms(lam1, lam2)[0]
        return x * (self.C10 + x * (self.C20 + self.C30 * x))

    def dW(self, lam1, lam2):
        x, x1, x2 = i1_terms(lam1, lam2)[:3]
        f1 = self._f(x)[0]
        return f1 * x1, f1 * x2

    def d2W(self, lam1, lam2):
        x, x1, x2, x11, x12, x22 = i1_terms(lam1, lam2)
        f1, f2 = self._f(x)
        return f2 * x1 * x1 + f1 * x11, f2 * x1 * x2 + f1 * x12, f2 * x2 * x2 + f1 * x22

    def __repr__(self) -> str:
        return f"Yeoh(C10={self.C10!r}, C20={self.C20!r}, C30={self.C30!r})"
