"""Ogden membrane: N pairs (mu_p, alpha_p) (Mooney-Rivlin for mu = [2, -2 C2], alpha = [2, -2]).

Notes
-----
With :math:`\\lambda_3 = 1 / (\\lambda_1 \\lambda_2)`,

.. math::

    W = \\sum_p \\frac{\\mu_p}{\\alpha_p}
        (\\lambda_1^{\\alpha_p} + \\lambda_2^{\\alpha_p} + \\lambda_3^{\\alpha_p} - 3),

.. math::

    W_{,1} = \\sum_p \\frac{\\mu_p}{\\lambda_1} (\\lambda_1^{\\alpha_p} - \\lambda_3^{\\alpha_p}),
    \\quad
    W_{,11} = \\sum_p \\frac{\\mu_p}{\\lambda_1^2}
        ((\\alpha_p - 1) \\lambda_1^{\\alpha_p} + (\\alpha_p + 1) \\lambda_3^{\\alpha_p}),
    \\quad
    W_{,12} = \\sum_p \\frac{\\mu_p \\alpha_p \\lambda_3^{\\alpha_p}}{\\lambda_1 \\lambda_2}

(and 1 <-> 2). Initial shear modulus :math:`\\mu_0 = \\tfrac12 \\sum_p \\mu_p \\alpha_p`.
Stable when every :math:`\\mu_p \\alpha_p \\ge 0` and their sum is positive (each term is then
convex in the log-stretches; T2 = 0 exactly on lam2 = lam1^(-1/2), T1 = 0 on lam1 = lam2^(-1/2)).
"""

from __future__ import annotations

from ._base import Material

__all__ = ["Ogden"]


class Ogden(Material):
    """W = sum_p mu_p / alpha_p (lam1^alpha_p + lam2^alpha_p + lam3^alpha_p - 3), mu_p in units of S."""

    name = "ogden"

    def __init__(self, mu, alpha):
        self.mu = tuple(float(m) for m in mu)
        self.alpha = tuple(float(a) for a in alpha)

    @property
    def modulus(self) -> float:
        return 0.25 * sum(m * a for m, a in zip(self.mu, self.alpha, strict=True))

    def problem(self):
        if len(self.mu) != len(self.alpha) or not self.mu:
            return (
                f"mu and alpha need the same number (>= 1) of values (got {len(self.mu)} and "
                f"{len(self.alpha)})"
            )
        for p, (m, a) in enumerate(zip(self.mu, self.alpha, strict=True)):
            if a == 0:
                return f"alpha[{p}] must not be 0"
            if m * a < 0:
                return f"mu[{p}] alpha[{p}] = {m * a:g} < 0: each term must be stable (mu_p alpha_p >= 0)"
        if not self.modulus > 0:
            return "the initial shear modulus sum(mu_p alpha_p) / 2 must be > 0"
        return None

    def energy(self, lam1, lam2):
        lam3 = 1.0 / (lam1 * lam2)
        W = 0.0 * lam1
        for m, a in zip(self.mu, self.alpha, strict=True):
            W = W + m / a * (lam1**a + lam2**a + lam3**a - 3.0)
        return W

    def dW(self, lam1, lam2):
        lam3 = 1.0 / (lam1 * lam2)
        W1 = W2 = 0.0 * lam1
        for m, a in zip(self.mu, self.alpha, strict=True):
            t3 = lam3**a
            W1 = W1 + m * (lam1**a - t3)
            W2 = W2 + m * (lam2**a - t3)
        return W1 / lam1, W2 / lam2

    def d2W(self, lam1, lam2):
        lam3 = 1.0 / (lam1 * lam2)
        W11 = W12 = W22 = 0.0 * lam1
        for m, a in zip(self.mu, self.alpha, strict=True):
            t3 = lam3**a
            W11 = W11 + m * ((a - 1.0) * lam1**a + (a + 1.0) * t3)
            W22 = W22 + m * ((a - 1.0) * lam2**a + (a + 1.0) * t3)
            W12 = W12 + m * a * t3
        return W11 / lam1**2, W12 / (lam1 * lam2), W22 / lam2**2

    def __repr__(self) -> str:
        return f"Ogden(mu={list(self.mu)!r}, alpha={list(self.alpha)!r})"
