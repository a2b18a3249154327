"""Bordered band solves: [[K, b], [c^T, d]] with K a band matrix (LAPACK gbtrf/gbtrs).

Every linear system of the path driver has this shape: the tangent K of the residual in the
unknowns u (banded, because the unknowns are ordered along the meridian), the column
b = dR/dP, and one constraint row (c, d): the arc-length equation, or P = const, or
rho(0) = const.

Notes
-----
Block elimination: with K v = f and K w = b (one factorisation, two right-hand sides),

.. math::

    \\delta P = \\frac{h - c^T v}{d - c^T w}, \\qquad \\delta u = v - w \\, \\delta P .

Near a limit point K is nearly singular while the bordered matrix is not; block elimination
then loses accuracy, which one step of iterative refinement on the whole bordered system (with
the same factors) restores.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs

__all__ = ["BorderedBand", "SingularMatrix", "band_matvec"]


class SingularMatrix(ArithmeticError):
    """The band matrix is exactly singular (LAPACK info > 0) or the border degenerates."""


def band_matvec(ab, kl, ku, x):
    """y = K x for K in gbtrf band storage ``ab`` (A[i, j] = ab[kl + ku + i - j, j])."""
    n = x.size
    y = np.zeros(n)
    for d in range(-ku, kl + 1):  # one pass per diagonal (at most a few dozen)
        row = ab[kl + ku + d]
        if d >= 0:
            y[d:] += row[: n - d] * x[: n - d]
        else:
            y[: n + d] += row[-d:] * x[-d:]
    return y


class BorderedBand:
    """Factorisation of the bordered matrix [[K, b], [c^T, d]].

    Parameters
    ----------
    ab : ndarray, shape (2 kl + ku + 1, n)
        K in LAPACK gbtrf storage (the first kl rows are workspace).
    kl, ku : int
        Lower and upper bandwidths.
    b, c : ndarray, shape (n,)
        Border column and row.
    d : float
        Corner.
    """

    def __init__(self, ab, kl, ku, b, c, d):
        self.ab, self.kl, self.ku = ab, kl, ku
        self.b, self.c, self.d = b, c, float(d)
        lu, piv, info = dgbtrf(ab, kl, ku)
        if info > 0:
            raise SingularMatrix(f"tangent is singular (pivot {info})")
        if info < 0:  # pragma: no cover - argument error
            raise ValueError(f"dgbtrf argument {-info}")
        self.lu, self.piv = lu, piv
        self.w = self._solve_k(b)
        self.den = self.d - float(c @ self.w)
        if not np.isfinite(self.den) or self.den == 0.0:
            raise SingularMatrix("bordered matrix is singular")

    def _solve_k(self, rhs):
        x, info = dgbtrs(self.lu, self.kl, self.ku, rhs, self.piv)
        if info != 0:  # pragma: no cover
            raise SingularMatrix(f"dgbtrs failed ({info})")
        return x

    def _solve_once(self, f, h):
        v = self._solve_k(f)
        y = (h - float(self.c @ v)) / self.den
        return v - self.w * y, y

    def solve(self, f, h):
        """Solve for (x, y): K x + b y = f, c.x + d y = h (one refinement step)."""
        x, y = self._solve_once(f, h)
        r1 = f - band_matvec(self.ab, self.kl, self.ku, x) - self.b * y
        r2 = h - float(self.c @ x) - self.d * y
        dx, dy = self._solve_once(r1, r2)
        return x + dx, y + dy
