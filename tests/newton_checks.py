"""Checks shared by the FE tests of Newton matrices: the dense matrix and its difference twin."""

from __future__ import annotations

import numpy as np


def dense_band(band, kl: int, ku: int, n: int) -> np.ndarray:
    """The n x n matrix of LAPACK gbtrf band storage ``band`` (A[i, j] = band[kl + ku + i - j, j])."""
    K = np.zeros((n, n))
    for d in range(-ku, kl + 1):
        i = np.arange(max(0, d), min(n, n + d))
        K[i, i - d] = band[kl + ku + d, i - d]
    return K


def dense_newton_matrix(J, n: int) -> np.ndarray:
    """The bordered Newton matrix ``J`` (band block, border ``b``, ``c``, corner ``d``) as a
    dense (n + 1) x (n + 1) array."""
    b = J.bordered
    A = np.zeros((n + 1, n + 1))
    for j in range(n):
        for i in range(max(0, j - b.ku), min(n, j + b.kl + 1)):
            A[i, j] = b.ab[b.kl + b.ku + i - j, j]
    A[:n, n], A[n, :n], A[n, n] = b.b, b.c, b.d
    return A


def central_differences(system, x, rel: float = 1e-6) -> np.ndarray:
    """Central differences of ``system.evaluate(x)[0]`` in every entry of ``x``.

    Step ``rel (1 + |x_j|)``: truncation ~ step^2 |F'''|, rounding ~ 1e-16 |F| / step.
    """
    fd = np.zeros((x.size, x.size))
    for j in range(x.size):
        e = rel * (1.0 + abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += e
        xm[j] -= e
        fd[:, j] = (system.evaluate(xp)[0] - system.evaluate(xm)[0]) / (2 * e)
    return fd
