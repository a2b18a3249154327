"""The material interface shared by every incompressible membrane law.

A law is W(lam1, lam2) per unit undeformed volume, in units of the stress unit S of the
scene (the same S for every model; for Mooney-Rivlin S = C1), with lam3 = 1 / (lam1 lam2).
A subclass writes :meth:`Material.energy`, :meth:`Material.dW` and :meth:`Material.d2W`
(vectorised, real or complex input: the complex step is used on them) and its small-strain
modulus; everything else follows here.

Notes
-----
Cauchy stress resultants per S h:

.. math::

    T_1 = W_{,1} / \\lambda_2, \\qquad T_2 = W_{,2} / \\lambda_1 .

The uniaxial (relaxed, tension-field) energy is the energy at the natural width,
:math:`w(\\lambda) = W(\\lambda, \\lambda^{-1/2})`; with :math:`d = -\\tfrac12\\lambda^{-3/2}`,

.. math::

    w' = W_{,1} + d\\, W_{,2}, \\qquad
    w'' = W_{,11} + 2 d\\, W_{,12} + d^2 W_{,22} + \\tfrac34 \\lambda^{-5/2} W_{,2} .

The small-strain modulus is :math:`\\mu_0 / 2`, half the initial shear modulus in units of
S (1 + C2 for Mooney-Rivlin): for small strains :math:`T_1 \\approx 8 m (\\epsilon_1 +
\\epsilon_2 / 2)` with ``m`` = :attr:`Material.modulus`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Material", "i1_terms"]


def i1_terms(lam1, lam2):
    """I1 - 3 and its stretch derivatives ``(x, x_1, x_2, x_11, x_12, x_22)``.

    Notes
    -----
    .. math::

        x = \\lambda_1^2 + \\lambda_2^2 + \\lambda_1^{-2}\\lambda_2^{-2} - 3, \\quad
        x_{,1} = 2 (\\lambda_1 - \\lambda_1^{-3}\\lambda_2^{-2}), \\quad
        x_{,11} = 2 + 6 \\lambda_1^{-4}\\lambda_2^{-2}, \\quad
        x_{,12} = 4 \\lambda_1^{-3}\\lambda_2^{-3}
    """
    c = 1.0 / (lam1 * lam2) ** 2
    x = lam1 * lam1 + lam2 * lam2 + c - 3.0
    x1 = 2.0 * (lam1 - c / lam1)
    x2 = 2.0 * (lam2 - c / lam2)
    x11 = 2.0 + 6.0 * c / (lam1 * lam1)
    x22 = 2.0 + 6.0 * c / (lam2 * lam2)
    x12 = 4.0 * c / (lam1 * lam2)
    return x, x1, x2, x11, x12, x22


class Material:
    """One incompressible isotropic membrane law W(lam1, lam2) (constants in units of S).

    Attributes
    ----------
    name : str
        The scene's ``material.model``.
    """

    name = ""
    #: True for a law with a limit of the stretches (:meth:`limit`)
    limited = False

    # -- what a law writes -------------------------------------------------------------------
    def energy(self, lam1, lam2):
        """Strain energy W per unit undeformed volume, per S."""
        raise NotImplementedError

    def dW(self, lam1, lam2):
        """First derivatives ``(W_1, W_2)``."""
        raise NotImplementedError

    def d2W(self, lam1, lam2):
        """Second derivatives ``(W_11, W_12, W_22)``."""
        raise NotImplementedError

    def derivatives(self, lam1, lam2, order: int = 2):
        """``(W_1, W_2)`` and, for ``order`` 2, ``(W_1, W_2, W_11, W_12, W_22)`` in one call.

        The assembly's hot path asks for both orders at once; a law may override this to share
        the subexpressions of :meth:`dW` and :meth:`d2W` (same values).
        """
        first = self.dW(lam1, lam2)
        return first if order < 2 else (*first, *self.d2W(lam1, lam2))

    @property
    def modulus(self) -> float:
        """Half the initial shear modulus, mu0 / 2 (1 + C2 for Mooney-Rivlin)."""
        raise NotImplementedError

    def limit(self, lam1, lam2):
        """How far the stretches are towards a limit of the law, 0 if it has none (Gent: (I1 - 3) / Jm)."""
        return np.zeros(np.shape(lam1))

    def problem(self) -> str | None:
        """Why the constants are outside the law's stable range (None: they are fine)."""
        return None

    # -- what follows ------------------------------------------------------------------------
    def admissible(self, lam1, lam2):
        """True where the energy is defined (inside a limit, if any)."""
        return np.asarray(self.limit(np.real(lam1), np.real(lam2))) < 1.0

    def stress_resultants(self, lam1, lam2):
        """Cauchy stress resultants ``(T1, T2) = (W_1 / lam2, W_2 / lam1)`` per S h."""
        W1, W2 = self.dW(lam1, lam2)
        return W1 / lam2, W2 / lam1

    def uniaxial(self, lam, order: int = 2):
        """Energy at the natural width w(lam) = W(lam, lam^(-1/2)) and its derivatives.

        Returns
        -------
        tuple
            ``(w,)``, ``(w, w')`` or ``(w, w', w'')`` for ``order`` 0, 1, 2.
        """
        lam2 = lam**-0.5
        out = (self.energy(lam, lam2),)
        if order == 0:
            return out
        W1, W2 = self.dW(lam, lam2)
        d = -0.5 * lam**-1.5
        out += (W1 + d * W2,)
        if order == 1:
            return out
        W11, W12, W22 = self.d2W(lam, lam2)
        return out + (W11 + 2.0 * d * W12 + d * d * W22 + 0.75 * lam**-2.5 * W2,)

    def lam1_from_W1(self, W1, lam2, guess, iterations: int = 60):
        """Solve W_1(lam1, lam2) = W1 for lam1 > 0 (W_1 increasing in lam1: W_11 > 0).

        Safeguarded Newton iterations, vectorised, from ``guess`` (a positive value).
        """
        target = np.asarray(W1, dtype=float)
        lam = np.array(guess, dtype=float, copy=True)
        lam = np.where(np.isfinite(lam) & (lam > 0), lam, 1.0)
        for _ in range(iterations):
            f = self.dW(lam, lam2)[0] - target
            slope = self.d2W(lam, lam2)[0]
            new = lam - f / slope
            new = np.where(np.isfinite(new) & (new > 0), new, 0.5 * lam)
            for _ in range(60):  # stay inside a limit of the law (Gent): halve towards lam
                bad = ~self.admissible(new, lam2)
                if not np.any(bad):
                    break
                new = np.where(bad, 0.5 * (lam + new), new)
            done = np.abs(new - lam) <= 1e-15 * new
            lam = new
            if np.all(done):
                break
        return lam

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name})"
