"""Gent membrane: limiting chain extensibility, I1 - 3 < Jm (neo-Hookean as Jm -> inf, mu = 2).

Notes
-----
With :math:`x = I_1 - 3` (:func:`~._base.i1_terms`) and :math:`g = 1 - x / J_m`,

.. math::

    W = -\\frac{\\mu J_m}{2} \\ln g, \\quad
    W' = \\frac{\\mu}{2 g}, \\quad W'' = \\frac{\\mu}{2 J_m g^2},
    \\qquad W_{,i} = W' x_{,i}, \\quad W_{,ij} = W'' x_{,i} x_{,j} + W' x_{,ij} .

Initial shear modulus :math:`\\mu_0 = \\mu`. The energy is defined for x < Jm only and grows
without bound there: :meth:`Gent.limit` is x / Jm, the fraction of the chains' extensibility
used (the path stops before it reaches 1).
"""

from __future__ import annotations

import numpy as np

from ._base import Material, i1_terms

__all__ = ["Gent"]


class Gent(Material):
    """W = -(mu Jm / 2) ln(1 - (I1 - 3) / Jm) in units of S."""

    name = "gent"
    limited = True

    def __init__(self, mu: float, Jm: float):
        self.mu, self.Jm = float(mu), float(Jm)

    @property
    def modulus(self) -> float:
        return 0.5 * self.mu

    def problem(self):
        if not self.mu > 0:
            return f"mu must be > 0: it is the initial shear modulus (got {self.mu!r})"
        if not self.Jm > 0:
            return f"Jm must be > 0: the largest I1 - 3 (got {self.Jm!r})"
        return None

    def limit(self, lam1, lam2):
        return np.real(i1_terms(lam1, lam2)[0]) / self.Jm

    def energy(self, lam1, lam2):
        x = i1_terms(lam1, lam2)[0]
        return -0.5 * self.mu * self.Jm * np.log(1.0 - x / self.Jm)

    def dW(self, lam1, lam2):
        x, x1, x2 = i1_terms(lam1, lam2)[:3]
        f1 = 0.5 * self.mu / (1.0 - x / self.Jm)
        return f1 * x1, f1 * x2

    def d2W(self, lam1, lam2):
        x, x1, x2, x11, x12, x22 = i1_terms(lam1, lam2)
        g = 1.0 - x / self.Jm
        f1 = 0.5 * self.mu / g
        f2 = f1 / (self.Jm * g)
        return f2 * x1 * x1 + f1 * x11, f2 * x1 * x2 + f1 * x12, f2 * x2 * x2 + f1 * x22

    def __repr__(self) -> str:
        return f"Gent(mu={self.mu!r}, Jm={self.Jm!r})"
