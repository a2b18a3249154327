"""The membrane laws: strain energy, its stretch derivatives and the stress resultants.

All functions take the principal stretches ``lam1`` (meridional) and ``lam2``
(circumferential) as floats or numpy arrays of one shape and return the same kind; the
thickness stretch follows from incompressibility, ``lam3 = 1 / (lam1 lam2)``. Energies and
stresses are per unit undeformed volume, in the stress unit S of the scene (S = C1 for
Mooney-Rivlin, so ``C1 = 1`` and ``C2 = C2 / C1``).

A law is a float64 array ``law = [code, constants...]`` (:func:`law_of`), so that the
compiled integrator (``shooting_ref.kernel``) takes it as one argument:

========================  =========================  =====================================
code                      constants                  W
========================  =========================  =====================================
:data:`MOONEY_RIVLIN` 1   ``C2``                     (I1 - 3) + C2 (I2 - 3) (C2 = 0: neo-Hookean)
:data:`YEOH` 2            ``C10, C20, C30``          C10 x + C20 x^2 + C30 x^3, x = I1 - 3
:data:`GENT` 3            ``mu, Jm``                 -(mu Jm / 2) ln(1 - x / Jm)
:data:`OGDEN` 4           ``mu_1, alpha_1, ...``     sum mu_p / alpha_p (sum_i lam_i^alpha_p - 3)
========================  =========================  =====================================

This module is the reference solver's own statement of the material laws; it is written out
here (and not imported from the finite-element package) so that the two solvers stay
independent.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MOONEY_RIVLIN",
    "YEOH",
    "GENT",
    "OGDEN",
    "CHAIN_STOP",
    "law_of",
    "modulus",
    "chain_limit",
    "energy",
    "derivatives",
    "relaxed_energy",
    "relaxed_derivatives",
    "branch_derivatives",
    "resultants",
    "lam1_from_dW1",
]

MOONEY_RIVLIN, YEOH, GENT, OGDEN = 1.0, 2.0, 3.0, 4.0

#: the path stops where (I1 - 3) / Jm of the Gent law reaches this somewhere on the meridian
#: (dW/dI1 is then 20 times its initial value, and unbounded at 1)
CHAIN_STOP = 0.95


def law_of(material) -> np.ndarray:
    """The law array of a scene's ``[material]`` table (or of a Mooney-Rivlin C2, a float)."""
    if isinstance(material, int | float):
        return np.array([MOONEY_RIVLIN, float(material)])
    model = getattr(material, "model", "mooney-rivlin")
    if model == "neo-hookean":
        return np.array([MOONEY_RIVLIN, 0.0])
    if model == "mooney-rivlin":
        return np.array([MOONEY_RIVLIN, float(material.C2)])
    if model == "yeoh":
        return np.array([YEOH, material.C10, material.C20, material.C30], dtype=float)
    if model == "gent":
        return np.array([GENT, material.mu, material.Jm], dtype=float)
    if model == "ogden":
        pairs = [v for pair in zip(material.mu, material.alpha, strict=True) for v in pair]
        return np.array([OGDEN, *pairs], dtype=float)
    raise ValueError(f"unknown material model {model!r}")


def modulus(law) -> float:
    """Half the initial shear modulus, mu0 / 2, in units of S (1 + C2 for Mooney-Rivlin).

    Notes
    -----
    Small strains: T = 4 mu0 (eps1 + eps2 / 2) = 8 m (eps1 + eps2 / 2) with m = mu0 / 2, so
    E h = 6 m h. mu0 = 2 (1 + C2), 2 C10, mu, sum mu_p alpha_p / 2.
    """
    code = law[0]
    if code == MOONEY_RIVLIN:
        return 1.0 + float(law[1])
    if code == YEOH:
        return float(law[1])
    if code == GENT:
        return 0.5 * float(law[1])
    mu, alpha = np.asarray(law[1::2]), np.asarray(law[2::2])
    return 0.25 * float(np.sum(mu * alpha))


def chain_limit(lam1, lam2, law):
    """(I1 - 3) / Jm for the Gent law (1 at the limiting chain extensibility), else 0."""
    if law[0] != GENT:
        return 0.0 * np.real(lam1)
    a, b = np.real(lam1) ** 2, np.real(lam2) ** 2
    return (a + b + 1.0 / (a * b) - 3.0) / law[2]


def energy(lam1, lam2, law):
    r"""Strain energy density W(lam1, lam2).

    Notes
    -----
    .. math::

        I_1 = \lambda_1^2 + \lambda_2^2 + \lambda_1^{-2}\lambda_2^{-2}, \quad
        I_2 = \lambda_1^{-2} + \lambda_2^{-2} + \lambda_1^{2}\lambda_2^{2}

    and W of the law (module table).
    """
    code = law[0]
    a, b = lam1 * lam1, lam2 * lam2
    I1 = a + b + 1.0 / (a * b)
    if code == MOONEY_RIVLIN:
        I2 = 1.0 / a + 1.0 / b + a * b
        return (I1 - 3.0) + law[1] * (I2 - 3.0)
    x = I1 - 3.0
    if code == YEOH:
        return ((law[3] * x + law[2]) * x + law[1]) * x
    if code == GENT:
        return -0.5 * law[1] * law[2] * np.log(1.0 - x / law[2])
    lam3 = 1.0 / (lam1 * lam2)
    W = 0.0 * x
    for p in range((len(law) - 1) // 2):
        mu, al = law[1 + 2 * p], law[2 + 2 * p]
        W = W + mu / al * (lam1**al + lam2**al + lam3**al - 3.0)
    return W


def derivatives(lam1, lam2, law):
    r"""First and second stretch derivatives of W: ``(W1, W2, W11, W12)``.

    Works on floats and numpy arrays, real or complex, and compiles with numba (the law an
    array, its code a float compared with the module constants).

    Notes
    -----
    **Mooney-Rivlin.** With :math:`q = 1/(\lambda_1^3 \lambda_2^2)`,

    .. math::

        W_1 &= 2 (1 + C_2\lambda_2^2)(\lambda_1 - q), \quad
        W_2 = 2 (1 + C_2\lambda_1^2)(\lambda_2 - 1/(\lambda_2^3\lambda_1^2)), \\
        W_{11} &= 2 (1 + C_2\lambda_2^2)(1 + 3 q/\lambda_1), \quad
        W_{12} = 4 C_2 \lambda_2 (\lambda_1 - q) + 4 (1 + C_2\lambda_2^2)\, q/\lambda_2 .

    **Laws of I1** (Yeoh, Gent), :math:`W = f(x)`, :math:`x = I_1 - 3`:
    :math:`W_i = f'\, x_i`, :math:`W_{11} = f'' x_1^2 + f' x_{11}`,
    :math:`W_{12} = f'' x_1 x_2 + f' x_{12}` with :math:`x_1 = 2(\lambda_1 - q)`,
    :math:`x_{11} = 2 + 6 q / \lambda_1`, :math:`x_{12} = 4 q / \lambda_2`; Yeoh
    :math:`f' = C_{10} + 2 C_{20} x + 3 C_{30} x^2`, :math:`f'' = 2 C_{20} + 6 C_{30} x`; Gent
    :math:`f' = \mu / (2 g)`, :math:`f'' = \mu / (2 J_m g^2)`, :math:`g = 1 - x / J_m`.

    **Ogden.** With :math:`\lambda_3 = 1/(\lambda_1\lambda_2)`:
    :math:`\lambda_1 W_1 = \sum_p \mu_p (\lambda_1^{\alpha_p} - \lambda_3^{\alpha_p})`,
    :math:`\lambda_1^2 W_{11} = \sum_p \mu_p ((\alpha_p - 1)\lambda_1^{\alpha_p}
    + (\alpha_p + 1)\lambda_3^{\alpha_p})`,
    :math:`\lambda_1\lambda_2 W_{12} = \sum_p \mu_p \alpha_p \lambda_3^{\alpha_p}`.

    Within each law's stable range :math:`W_{11} > 0`, so :math:`W_1` is strictly increasing
    in :math:`\lambda_1` (used by :func:`lam1_from_dW1`).
    """
    code = law[0]
    if code == MOONEY_RIVLIN:
        C2 = law[1]
        a = 1.0 + C2 * lam2 * lam2
        q = 1.0 / (lam1 * lam1 * lam1 * lam2 * lam2)
        W1 = 2.0 * a * (lam1 - q)
        W2 = 2.0 * (1.0 + C2 * lam1 * lam1) * (lam2 - 1.0 / (lam2 * lam2 * lam2 * lam1 * lam1))
        W11 = 2.0 * a * (1.0 + 3.0 * q / lam1)
        W12 = 4.0 * C2 * lam2 * (lam1 - q) + 4.0 * a * q / lam2
        return W1, W2, W11, W12
    if code == OGDEN:
        lam3 = 1.0 / (lam1 * lam2)
        S1 = 0.0 * lam1
        S2 = 0.0 * lam1
        S11 = 0.0 * lam1
        S12 = 0.0 * lam1
        for p in range((len(law) - 1) // 2):
            mu, al = law[1 + 2 * p], law[2 + 2 * p]
            t1, t2, t3 = lam1**al, lam2**al, lam3**al
            S1 = S1 + mu * (t1 - t3)
            S2 = S2 + mu * (t2 - t3)
            S11 = S11 + mu * ((al - 1.0) * t1 + (al + 1.0) * t3)
            S12 = S12 + mu * al * t3
        return S1 / lam1, S2 / lam2, S11 / (lam1 * lam1), S12 / (lam1 * lam2)
    q = 1.0 / (lam1 * lam1 * lam1 * lam2 * lam2)
    x = lam1 * lam1 + lam2 * lam2 + q * lam1 - 3.0
    x1 = 2.0 * (lam1 - q)
    x2 = 2.0 * (lam2 - q * lam1 / lam2)
    if code == YEOH:
        f1 = law[1] + x * (2.0 * law[2] + 3.0 * law[3] * x)
        f2 = 2.0 * law[2] + 6.0 * law[3] * x
    else:  # GENT
        g = 1.0 - x / law[2]
        f1 = 0.5 * law[1] / g
        f2 = f1 / (law[2] * g)
    W11 = f2 * x1 * x1 + f1 * (2.0 + 6.0 * q / lam1)
    W12 = f2 * x1 * x2 + f1 * 4.0 * q / lam2
    return f1 * x1, f1 * x2, W11, W12


def relaxed_energy(lam1, law):
    r"""Energy of uniaxial tension at the natural width, :math:`w(\lambda_1) = W(\lambda_1,
    \lambda_1^{-1/2})` (the relaxed energy of a hoop-wrinkled point)."""
    return energy(lam1, lam1**-0.5, law)


def relaxed_derivatives(lam1, law):
    r"""Derivatives of the relaxed energy of a hoop-wrinkled point: ``(w', 0, w'', 0)``.

    In the order of :func:`derivatives` (``W1, W2, W11, W12``): the relaxed energy
    :math:`w(\lambda_1) = W(\lambda_1, \lambda_1^{-1/2})` does not depend on the
    circumferential stretch, so ``W2 = W12 = 0`` (T2 = 0). Compiles with numba like
    :func:`derivatives`.

    Notes
    -----
    With the natural width :math:`b(\lambda) = \lambda^{-1/2}`, :math:`d = b' =
    -\tfrac12\lambda^{-3/2}`, :math:`b'' = \tfrac34\lambda^{-5/2}`, and all derivatives of W
    at :math:`(\lambda_1, b)`:

    .. math::

        w' = W_1 + d\,W_2, \qquad
        w'' = W_{11} + 2 d\,W_{12} + d^2 W_{22} + \tfrac34\lambda_1^{-5/2} W_2 ,

    where :math:`W_2 = 0` at the natural width for every law here (T2 = 0 there), and
    :math:`W_{22}(a, b) = W_{11}(b, a)` by isotropy. So :math:`w' = W_1` on the boundary
    :math:`\lambda_2 = \lambda_1^{-1/2}`: the relaxed energy is C¹ there, its second
    derivatives jump.
    """
    b = lam1**-0.5
    d = -0.5 * b / lam1
    W1, W2, W11, W12 = derivatives(lam1, b, law)
    W22 = derivatives(b, lam1, law)[2]
    w1 = W1 + d * W2
    w11 = W11 + 2.0 * d * W12 + d * d * W22 + 0.75 * b / (lam1 * lam1) * W2
    zero = 0.0 * lam1
    return w1, zero, w11, zero


def branch_derivatives(lam1, lam2, law, wrinkled):
    """:func:`derivatives` on a taut branch (``wrinkled == 0``), :func:`relaxed_derivatives`
    on a hoop-wrinkled one (``wrinkled`` a scalar flag, as the rim's ``k`` of a branch)."""
    if wrinkled != 0.0:
        return relaxed_derivatives(lam1, law)
    return derivatives(lam1, lam2, law)


def resultants(lam1, lam2, law):
    r"""Cauchy stress resultants ``(T1, T2)`` per unit deformed length (per S h).

    Notes
    -----
    Paper eqs. (22)-(23): :math:`T_1 = W_1/\lambda_2`, :math:`T_2 = W_2/\lambda_1`; for
    Mooney-Rivlin

    .. math::

        T_1 = 2\left(\frac{\lambda_1}{\lambda_2} - \frac{1}{\lambda_1^3\lambda_2^3}\right)
              (1 + C_2\lambda_2^2), \qquad
        T_2 = 2\left(\frac{\lambda_2}{\lambda_1} - \frac{1}{\lambda_1^3\lambda_2^3}\right)
              (1 + C_2\lambda_1^2).
    """
    if law[0] == MOONEY_RIVLIN:
        C2 = law[1]
        c = 1.0 / (lam1 * lam2) ** 3
        T1 = 2.0 * (lam1 / lam2 - c) * (1.0 + C2 * lam2 * lam2)
        T2 = 2.0 * (lam2 / lam1 - c) * (1.0 + C2 * lam1 * lam1)
        return T1, T2
    W1, W2 = derivatives(lam1, lam2, law)[:2]
    return W1 / lam2, W2 / lam1


def lam1_from_dW1(W1, lam2, law, *, iterations: int = 60, rtol: float = 1e-15):
    r"""Invert :math:`W_1(\lambda_1, \lambda_2) = W_1` for :math:`\lambda_1` (``W1 > 0``).

    Parameters
    ----------
    W1 : float or ndarray
        Target value of :math:`\partial W/\partial\lambda_1`, positive (a taut meridian).
    lam2 : float or ndarray
        Circumferential stretch.

    Notes
    -----
    Mooney-Rivlin: with :math:`b = W_1 / (2 (1 + C_2\lambda_2^2))` and
    :math:`c = \lambda_2^{-2}` the equation is :math:`f(\lambda) = \lambda - c\lambda^{-3} - b
    = 0`. ``f`` is increasing and concave, so Newton's method started left of the root, at
    :math:`\max(b, c^{1/4})`, increases monotonically to it. Other laws: Newton's method on
    the bracket :math:`[\lambda_2^{-1/2}, \lambda_{hi}]` (W_1 = 0 at its left end), a step
    leaving the bracket replaced by bisection.
    """
    W1 = np.asarray(W1, dtype=float)
    lam2 = np.asarray(lam2, dtype=float)
    if law[0] == MOONEY_RIVLIN:
        C2 = law[1]
        b = W1 / (2.0 * (1.0 + C2 * lam2 * lam2))
        c = 1.0 / (lam2 * lam2)
        lam = np.maximum(b, c**0.25)
        for _ in range(iterations):
            step = (lam - c / lam**3 - b) / (1.0 + 3.0 * c / lam**4)
            lam = lam - step
            if np.all(np.abs(step) <= rtol * lam):
                break
        return lam
    W1, lam2 = np.broadcast_arrays(W1, lam2)
    lo = lam2**-0.5
    hi = np.array(lo, copy=True)
    if law[0] == GENT:  # the largest lam1 inside the limit, from I1 - 3 < Jm
        top = law[2] + 3.0 - lam2 * lam2
        hi = np.sqrt(0.5 * (top + np.sqrt(np.maximum(top * top - 4.0 / (lam2 * lam2), 0.0))))
        hi = np.nextafter(hi, 0.0)
    else:
        for _ in range(200):  # double until W_1(hi) >= W1
            short = derivatives(hi, lam2, law)[0] < W1
            if not np.any(short):
                break
            hi = np.where(short, 2.0 * hi, hi)
    lam = 0.5 * (lo + hi)
    for _ in range(200):
        f, _, f1, _ = derivatives(lam, lam2, law)
        f = f - W1
        lo = np.where(f < 0, lam, lo)
        hi = np.where(f > 0, lam, hi)
        new = lam - f / f1
        new = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
        done = np.abs(new - lam) <= rtol * new
        lam = new
        if np.all(done):
            break
    return lam
