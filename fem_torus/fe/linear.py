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
the same factors) restores. The step is taken where the elimination cancels (the denominator
below 1e-3 of its terms); elsewhere it changes the solution by rounding only.

A moving mesh vertex whose position is an unknown in the slot j of a nodal value (the
compliant rim's gliding junction, :mod:`fem_torus.fe.layer`) makes column j of the Jacobian a
dense vector g (the residual's derivative in the vertex position, nonzero over every element
that moves with it) instead of the band's column K e_j. The matrix K' = K + (g - K e_j) e_j^T
is solved with the factors of K (Sherman-Morrison): with K y = f and K z = g,

.. math::

    K'^{-1} f = y - (z - e_j) \\frac{y_j}{z_j} ,

where z_j = 0 exactly when the moved vertex has no influence on its own nodal value.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs

__all__ = ["BorderedBand", "SingularMatrix", "band_abs_row_sums", "band_matvec"]


class SingularMatrix(ArithmeticError):
    """The band matrix is exactly singular (LAPACK info > 0) or the border degenerates."""


def band_matvec(ab, kl, ku, x):
    """y = K x for K in gbtrf band storage ``ab`` (A[i, j] = ab[kl + ku + i - j, j]).

    The products ab[kl + ku + d, j] x_j of every diagonal d = i - j in [-ku, kl] are formed at
    once and summed along the anti-diagonals of a skewed view: row d of the products, shifted
    by d, lands on y_i (one strided sum instead of a pass per diagonal).
    """
    n = x.size
    w = kl + ku + 1
    prod = np.zeros((w, n + w))
    # prod[r, j + ku] = ab[kl + r, j] x_j, r = ku + d
    np.multiply(ab[kl:kl + w], x, out=prod[:, ku:ku + n])
    return _diagonal_sums(prod, n, w, ku)


def band_abs_row_sums(ab, kl, ku):
    """The row sums of |K|, sum_j |K_ij|, for K in gbtrf band storage ``ab`` (the products
    of :func:`band_matvec` with x = 1, without forming them)."""
    n = ab.shape[1]
    w = kl + ku + 1
    prod = np.zeros((w, n + w))
    np.abs(ab[kl:kl + w], out=prod[:, ku:ku + n])
    return _diagonal_sums(prod, n, w, ku)


def _diagonal_sums(prod, n, w, ku):
    """y_i = sum over the diagonals of the products laid out by :func:`band_matvec`."""
    # y_i = sum_r prod[r, i - (r - ku) + ku] = sum_r prod[r, i + 2 ku - r]: a skewed view whose
    # row r starts r columns to the left
    flat = prod.ravel()
    stride = flat.strides[0]
    view = np.lib.stride_tricks.as_strided(flat[2 * ku:], shape=(w, n),
                                           strides=((n + w - 1) * stride, stride))
    return view.sum(axis=0)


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
    column : (int, ndarray), optional
        (j, g): column j of the matrix is the dense vector g, not the band's (module notes).
    """

    def __init__(self, ab, kl, ku, b, c, d, column=None):
        self.ab, self.kl, self.ku = ab, kl, ku
        self.b, self.c, self.d = b, c, float(d)
        lu, piv, info = dgbtrf(ab, kl, ku)
        if info > 0:
            raise SingularMatrix(f"tangent is singular (pivot {info})")
        if info < 0:  # pragma: no cover - argument error
            raise ValueError(f"dgbtrf argument {-info}")
        self.lu, self.piv = lu, piv
        self.column = None
        if column is not None:
            j, g = int(column[0]), np.asarray(column[1], dtype=float)
            z = self._solve_band(g)
            if not np.isfinite(z[j]) or z[j] == 0.0:
                raise SingularMatrix("the moving vertex does not move its own value")
            e = np.zeros(g.size)
            e[j] = 1.0
            # g - K e_j: the dense column minus the band's own column j
            self.column = (j, z, g - band_matvec(ab, kl, ku, e))
        self.w = self._solve_k(b)
        cw = float(c @ self.w)
        self.den = self.d - cw
        if not np.isfinite(self.den) or self.den == 0.0:
            raise SingularMatrix("bordered matrix is singular")
        # the refinement step pays where the elimination loses digits: a denominator that
        # cancels (near a limit point, where K is nearly singular) or a replaced column whose
        # Sherman-Morrison pivot is small
        self.refine = abs(self.den) < 1e-3 * (abs(self.d) + float(np.abs(c) @ np.abs(self.w)))
        if self.column is not None:
            j, z, _ = self.column
            self.refine |= abs(z[j]) < 1e-3 * float(np.max(np.abs(z)))

    def _solve_band(self, rhs):
        x, info = dgbtrs(self.lu, self.kl, self.ku, rhs, self.piv)
        if info != 0:  # pragma: no cover
            raise SingularMatrix(f"dgbtrs failed ({info})")
        return x

    def _solve_k(self, rhs):
        """K^{-1} rhs, with K's column j replaced when a dense column is given."""
        y = self._solve_band(rhs)
        if self.column is not None:
            j, z, _ = self.column
            alpha = y[j] / z[j]
            y = y - alpha * z
            y[j] += alpha
        return y

    def matvec(self, x):
        """K x (with the replaced column)."""
        y = band_matvec(self.ab, self.kl, self.ku, x)
        if self.column is not None:
            j, _, dg = self.column
            y = y + dg * x[j]
        return y

    def _solve_once(self, f, h):
        v = self._solve_k(f)
        y = (h - float(self.c @ v)) / self.den
        return v - self.w * y, y

    def solve(self, f, h):
        """Solve for (x, y): K x + b y = f, c.x + d y = h (with one refinement step where the
        elimination cancels, :attr:`refine`)."""
        x, y = self._solve_once(f, h)
        if not self.refine:
            return x, y
        r1 = f - self.matvec(x) - self.b * y
        r2 = h - float(self.c @ x) - self.d * y
        dx, dy = self._solve_once(r1, r2)
        return x + dx, y + dy
