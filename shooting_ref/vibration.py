r"""Small vibrations about a converged shooting state, by shooting on the linearised equations.

The lowest eigenvalues :math:`\omega^2` of the motion linearised about an inflated state, for
each circumferential wavenumber ``n`` and family (symmetric or antisymmetric about the plane
eta = 0), computed from this package's own state alone: the second variation of the 3-D energy
is written as a quadratic form in the displacement and its meridional derivative, with
coefficients evaluated from the state's meridian (its multiple-shooting solution integrated
once more with dense output); its Euler-Lagrange equations are a first-order linear system in
theta, and the two-point eigenvalue problem on ``[0, pi]`` is solved by multiple shooting with
omega^2 as the unknown (a root of the determinant of the shooting matrix, found by the secant
method). A Legendre spectral-element (Ritz) discretisation of the same quadratic form gives
the initial values and the count of the lowest eigenvalues (Ritz values bound the eigenvalues
from above, so none below them is missed once it is converged).

Notes
-----
**Kinematics.** Lengths by R; reference surface :math:`X = \rho_0 e_r + \eta_0 e_z`,
:math:`\rho_0 = 1 + r\cos\theta`; state :math:`x_0 = \rho(\theta) e_r + \eta(\theta) e_z`;
perturbation

.. math::

    u = U_r(\theta)\cos n\varphi\, e_r + U_\varphi(\theta)\sin n\varphi\, e_\varphi
        + U_z(\theta)\cos n\varphi\, e_z ,

so that :math:`u_\varphi = -(nU_r + U_\varphi)\,s\,e_r + (U_r + nU_\varphi)\,c\,e_\varphi
- nU_z\,s\,e_z` (``c, s = cos, sin n phi``). With :math:`a_1 = x_\theta / r`,
:math:`a_2 = x_\varphi / \rho_0` the surface Cauchy-Green tensor :math:`C_{ab} = a_a\cdot a_b`
is diagonal at the state, :math:`c_1 = \lambda_1^2`, :math:`c_2 = \lambda_2^2`, and its first
variations are

.. math::

    \delta C_{11} = \tfrac{2}{r^2}\, x_{0,\theta}\cdot u_\theta, \quad
    \delta C_{22} = \tfrac{2}{\rho_0^2}\, x_{0,\varphi}\cdot u_\varphi, \quad
    \delta C_{12} = \frac{x_{0,\theta}\cdot u_\varphi + u_\theta\cdot x_{0,\varphi}}{r\rho_0},

the second ones :math:`\delta^2 C_{11} = 2|u_\theta|^2/r^2`,
:math:`\delta^2 C_{22} = 2|u_\varphi|^2/\rho_0^2`.

**Membrane.** For the isotropic :math:`W(c_1, c_2)` (``W_ci = W_i / (2 lam_i)``,
:math:`W_{c_ic_j} = W_{ij}/(4\lambda_i\lambda_j) - \delta_{ij} W_i/(4\lambda_i^3)`) the
eigenvalues of :math:`C` move at second order by :math:`\pm\delta C_{12}^2/(c_1 - c_2)`, so

.. math::

    \delta^2 W = \sum_{ij} W_{c_ic_j}\,\delta C_{ii}\,\delta C_{jj} + 2 G\,\delta C_{12}^2
    + W_{c_1}\delta^2 C_{11} + W_{c_2}\delta^2 C_{22}, \qquad
    G = \frac{W_{c_1} - W_{c_2}}{c_1 - c_2}
      = \int_0^1 (W_{c_1c_1} - W_{c_1c_2})(c_2 + t d,\; c_1 - t d)\,dt

(``d = c1 - c2``; the integral, by Gauss-Legendre, is used near the equal-stretch limit
:math:`G \to W_{c_1c_1} - W_{c_1c_2}`). In a hoop-wrinkled region the relaxed energy
:math:`w(\lambda_1)` depends on the largest eigenvalue only: :math:`W_{c_2} = W_{c_1c_2} =
W_{c_2c_2} = 0`, :math:`G = W_{c_1}/(c_1 - c_2)`.

**Pressure.** :math:`-P\,\delta^2 V` with :math:`\delta^2 V = -\oint u\cdot(u_\theta\times
x_{0,\varphi} + x_{0,\theta}\times u_\varphi)\,d\theta\,d\varphi` (the normal
:math:`x_\theta\times x_\varphi` points inwards here). Its density is invariant under the
reflection eta -> -eta of a mode of either family, so the half meridian carries half of it
with no boundary term.

**Rims.** Compliant: :math:`\tfrac{k}{2} g^2 J`, :math:`g = a - |x_\perp|`,
:math:`J = |x_\theta\times x_\varphi|` on the contact region (``rho < a``):

.. math::

    \delta^2(\tfrac{k}{2} g^2 J) = k\left[(\delta g)^2 J + g\,\delta^2 g\, J
    + 2 g\,\delta g\,\delta J + \tfrac{g^2}{2}\,\delta^2 J\right],

:math:`\delta g = -u\cdot e_r`, :math:`\delta^2 g = -(u\cdot e_\varphi)^2/\rho`,
:math:`\delta J = \hat n\cdot N_1`, :math:`\delta^2 J = 2\hat n\cdot(u_\theta\times u_\varphi)
+ (|N_1|^2 - (\hat n\cdot N_1)^2)/J`, :math:`N_1 = u_\theta\times x_{0,\varphi} +
x_{0,\theta}\times u_\varphi`. Rigid: :math:`U_r = 0` on the contact region
``[pi - C, pi]`` (a segment with its own, reduced system) and the multiplier's term
:math:`-\mu\,(u\cdot e_\varphi)^2/a` with the state's contact force per
:math:`d\theta\,d\varphi`, :math:`\mu = r W_2 - P a \eta'` (the rho-equation of the contact
region; :math:`\sigma_n = \mu/(a|\eta'|) = P + T_2/a`).

**Averages over phi.** Every linear quantity is a ``cos`` part plus a ``sin`` part; the
average of a product is the sum of the products of the parts (the common factor, pi for
``n >= 1``, cancels against the mass). For ``n = 0`` this decouples ``(U_r, U_z)`` (constant
in phi) from the torsion ``U_phi e_phi``, each with the same weight: the two are solved apart
and merged into the families by parity.

**Quadratic form and equations.** On the half, per unit theta,
:math:`Q = U'^T A U' + 2U'^T B U + U^T D U` (the 6x6 matrix ``H`` of :func:`quadratic_form`)
and the mass :math:`r\rho_0 |U|^2`. With :math:`F = AU' + BU`,

.. math::

    U' = A^{-1}(F - BU), \qquad
    F' = B^T A^{-1} F + (D - B^T A^{-1} B - \omega^2 r\rho_0)\,U\; [+ \lambda v],

and the families' conditions at theta = 0 and pi: symmetric :math:`U_z = F_r = F_\varphi = 0`,
antisymmetric :math:`U_r = U_\varphi = F_z = 0`. Rigid junction ``pi - C``: :math:`U_r = 0`,
:math:`U_\varphi, U_z, F_\varphi, F_z` continuous, :math:`F_r` free.

**Load control** (n = 0, symmetric, in plane): :math:`\delta V = 4\pi\int_0^\pi v\cdot U`,
:math:`v = \rho(\eta', 0, -\rho')`; volume control adds the constraint
:math:`\int v\cdot U = 0` (multiplier :math:`\lambda`), gas control the stiffness
:math:`(P + P_a)/V\,(\delta V)^2`, i.e. :math:`\lambda = \kappa\int v\cdot U`,
:math:`\kappa = 4\pi (P + P_a)/V`. In the equations :math:`G = \int_0^\theta v\cdot U` and
:math:`\lambda` are two more components (``G(0) = 0``; at pi ``G = 0`` or
``kappa G - lambda = 0``).

**The compliant rim's penalty layer.** On the contact side of the junction ``pi - C`` the
state relaxes from ``rho = a`` to its indentation within a layer of width :math:`1/\kappa`,
:math:`\kappa \approx \sqrt{k\rho s^2/(\rho_0 W_1)}` (~3e-4 rad at k ~ 2e7): the
coefficients vary on that scale there, and so does ``U_r`` of every mode (the same rate
:math:`\kappa` makes the stiff solutions of the modes' system). The junction is an end of
the Ritz elements and of the shooting segments, and both are graded geometrically from it
into the layer (:meth:`Meridian._layer`). Without that, the Chebyshev series of a segment
holding the layer (the n = 0 torsion's, whose own rates are slow) decay to only ~3e-2 and the
Ritz values are 1e-3 off: inaccurate roots, found from far.

**Accuracy and cost.** On the paper scenes at P = 1 and 2 the shooting roots and the Ritz
values agree to ~1e-12 relative and the rigid-body zeros come out below ~4e-12
(``tests/test_shooting_modes.py``). On the compliant paper scene at P = 2 with k = 1e4,
1e6, 1e8 and a Gent torus on a rim of k = 2.3e7 the lowest elastic omega^2 of n = 0..2 agree
with the FE's (P2, 512 and 1024 elements) to 1e-8 .. 1e-9 (k = 1e4: 1e-7 .. 7e-7, the FE's
own scatter across meshes), the Ritz values with the shooting roots to ~1e-9. The shooting
matrix is block bidiagonal and factorised banded (LAPACK ``gbtrf``), so the cost grows
linearly with the segments (~250 on the stiffest rims, whose contact region holds
:math:`\int\kappa \sim 10^3`): one state's modes for n = 0..2, 4 per (n, family), take
1-4 s, most of it the DOP853 integrations of the segments' fundamental matrices.

Examples
--------
>>> from fem_torus.scene import load_scene
>>> from shooting_ref import trace_path
>>> from shooting_ref import modes
>>> scene = load_scene("paper-free-C0.3")
>>> state = trace_path(scene).states[-1]  # doctest: +SKIP
>>> sets = modes(state.solution, n=(0, 1), count=4, scene=scene)  # doctest: +SKIP
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre
from scipy import linalg
from scipy.integrate import solve_ivp
from scipy.linalg import lapack

from fem_torus.results import MODE_FAMILIES, ModeSet

from .material import derivatives, energy, law_of, relaxed_derivatives, relaxed_energy
from .meridian import Model
from .multiple import MultipleShooting, growth_rates
from .relaxed import RelaxedLayout, RelaxedShooting
from .rims import rim_item

__all__ = [
    "modes",
    "Meridian",
    "Piece",
    "System",
    "systems_of",
    "membrane_moduli",
    "quadratic_form",
    "ritz",
    "graded_nodes",
    "Shooter",
    "energy_3d",
]

log = logging.getLogger(__name__)

SYMMETRIC, ANTISYMMETRIC = MODE_FAMILIES
#: components of U (and of the 6-vector (U, U')): radial, circumferential, axial
R_, PHI_, Z_ = 0, 1, 2
#: |c1 - c2| / (c1 + c2) below which the shear modulus G is integrated (equal-stretch limit)
_G_NEAR = 2e-2
_G_GAUSS = legendre.leggauss(8)
#: DOP853 tolerances of the shooting integrations (relative; absolute on O(1) entries)
RTOL, ATOL = 1e-12, 1e-14
#: Chebyshev degree of the coefficients on one shooting segment (checked: tail below 1e-13)
CHEB_DEGREE = 28
#: growth exponent int kappa dtheta of one shooting segment, and the fewest segments on [0, pi]
SEGMENT_EXPONENT, MIN_SEGMENTS = 3.0, 16
#: Ritz discretisation: element length (rad) and polynomial degree
RITZ_ELEMENT, RITZ_DEGREE = 0.4, 12
#: the compliant rim's penalty layer (contact side of the junction, width 1 / kappa): the
#: first shooting segment and Ritz element there, in layer widths, and their growth ratio
LAYER_FIRST, LAYER_RATIO = 2.0, 2.0
RITZ_LAYER_FIRST, RITZ_LAYER_RATIO = 2.0, 2.0


# ---------------------------------------------------------------------------------------------
# the state's meridian
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Piece:
    """A part ``[lo, hi]`` of the meridian on which the coefficients are smooth.

    ``contact``: on the rim (compliant: its energy acts; rigid: ``U_r = 0`` and the
    multiplier's term); ``wrinkled``: hoop-wrinkled (the relaxed energy)."""

    lo: float
    hi: float
    contact: bool = False
    wrinkled: bool = False


class Meridian:
    """The state's deformed meridian at any theta, and what the second variation needs of it.

    Parameters
    ----------
    state : ShootingState or PathState
        A converged, taut or relaxed state (not the undeformed one: a membrane without tension
        has no first-order system).
    scene : fem_torus.scene.Scene
        The scene it was traced for (torus, law, rim, load control).

    Notes
    -----
    The multiple-shooting vector ``X`` of the state is integrated once more with dense output
    (the same problem, layout and tolerances the path used); the rigid contact region is the
    state's own: ``rho = a``, ``rho' = 0`` and ``eta'`` from the shared first integral.
    ``pieces`` are the parts on which the coefficients are smooth (:class:`Piece`), ``layer``
    the compliant rim's penalty layer ``(theta_c, width)`` or None (:meth:`_layer`).
    """

    def __init__(self, state, scene):
        st = getattr(state, "solution", None) or state
        if getattr(st, "X", None) is None or st.P <= 0.0:
            raise ValueError("no modes of the undeformed state (a membrane without tension)")
        self.state = st
        r = float(scene.torus.r)
        rim = scene.rim
        k = float(rim.k or 0.0) if rim is not None and rim.kind == "compliant" else 0.0
        sh = scene.shooting
        law = law_of(scene.material)
        model = Model(
            r, scene.material.C2 or 0.0, k, sh.rtol, sh.atol, law=tuple(law), radius=scene.rim_radius
        )
        layout, X = st.layout, np.asarray(st.X, dtype=float)
        nz = len(st.Z)
        kind = None if nz == 3 else ("compliant" if layout.contact is not None else "rigid")
        relaxed = isinstance(layout, RelaxedLayout)
        problem = RelaxedShooting(model, kind) if relaxed else MultipleShooting(model, rim_item(kind))
        self.model, self.problem, self.layout, self.X = model, problem, layout, X
        self.res = problem.integrate(layout, X, dense=True)
        self.r, self.law, self.k = r, model.material, k
        self.a = model.rim_radius
        self.P = float(st.P)
        self.kind = kind
        self.C = float(st.Z[3]) if nz == 4 else 0.0
        self.theta_w = float(X[-1]) if relaxed else math.nan
        self.volume = float(st.values["volume"])
        self.control = scene.load.control
        self.P_ambient = float(scene.load.ambient)
        self.region = None
        if kind == "rigid":
            self.region = problem.rim.far_end(model, self.res.y_end[:, -1], X)[1]
        self.pieces = self._pieces()
        self.layer = self._layer()

    def _layer(self):
        r"""``(theta_c, width)`` of the compliant rim's penalty layer, or None.

        On the contact side of the junction ``theta_c = pi - C`` the state relaxes from ``rho
        = a`` to the indentation ``a - rho ~ p / k`` like :math:`e^{-\kappa s}`, with the
        static variational equations' rate :math:`\kappa \approx \sqrt{k\rho s^2/(\rho_0
        W_1)}` at the junction (:func:`~shooting_ref.multiple.growth_rates`, the one the path's
        layouts are made of; the modes' own stiff rate there is the same to ~1e-3). The
        coefficients of the form vary on the width :math:`1/\kappa` there: shooting segments and
        Ritz elements are graded into it. None without a compliant contact, or where the layer
        is as wide as the contact region (:math:`\kappa C \le 1`: nothing to grade).
        """
        if self.kind != "compliant" or not self.C > 0.0:
            return None
        tc = math.pi - self.C
        y = self.at([tc])
        kappa = float(growth_rates(self.model, np.array([tc]), y, self.P, self.k)[0])
        if not (math.isfinite(kappa) and kappa * self.C > 1.0):
            return None
        return tc, 1.0 / kappa

    def _pieces(self) -> list[Piece]:
        ends = [0.0, math.pi]
        theta_c = math.pi - self.C if self.kind is not None else math.pi
        tw = self.theta_w if math.isfinite(self.theta_w) else math.pi
        for t in (theta_c, tw):
            if 0.0 < t < math.pi:
                ends.append(t)
        ends = sorted(set(ends))
        out = []
        for lo, hi in zip(ends[:-1], ends[1:], strict=True):
            mid = 0.5 * (lo + hi)
            out.append(Piece(lo, hi, contact=mid > theta_c, wrinkled=mid > tw))
        return out

    def at(self, theta) -> np.ndarray:
        """``(rho, eta, rho', eta')`` at the angles ``theta``: shape (4, len(theta))."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        if self.region is None:
            return self.problem.evaluate(self.layout, self.X, self.res, theta)
        out = np.empty((4, theta.size))
        contact = theta > math.pi - self.C
        out[:, ~contact] = self.problem.evaluate(self.layout, self.X, self.res, theta[~contact])
        tc = theta[contact]
        out[0, contact] = self.a
        out[1, contact] = float(self.res.y_end[1, -1]) + self.region.eta_from_junction(tc)
        out[2, contact] = 0.0
        out[3, contact] = self.region.eta_prime(tc)
        return out

    def multiplier(self, theta, deta) -> np.ndarray:
        r"""The rigid rim's contact force per :math:`d\theta\,d\varphi`,
        :math:`\mu = r W_2(\lambda_1, \lambda_2) - P a \eta'` (contact region)."""
        rho0 = 1.0 + self.r * np.cos(theta)
        W2 = derivatives(np.abs(deta) / self.r, self.a / rho0, self.law)[1]
        return self.r * W2 - self.P * self.a * deta


# ---------------------------------------------------------------------------------------------
# the quadratic form
# ---------------------------------------------------------------------------------------------
def membrane_moduli(lam1, lam2, law, wrinkled: bool = False):
    r"""Derivatives of W with respect to the squared stretches, and the shear modulus G.

    Returns ``(Wc1, Wc2, Wc11, Wc12, Wc22, G)`` (arrays like ``lam1``).

    Notes
    -----
    :math:`W_{c_i} = W_i/(2\lambda_i)`, :math:`W_{c_ic_i} = W_{ii}/(4\lambda_i^2) -
    W_i/(4\lambda_i^3)`, :math:`W_{c_1c_2} = W_{12}/(4\lambda_1\lambda_2)`,
    :math:`W_{22}(\lambda_1, \lambda_2) = W_{11}(\lambda_2, \lambda_1)` (isotropy);
    :math:`G = (W_{c_1} - W_{c_2})/(c_1 - c_2)`, near equal stretches the integral of
    :math:`W_{c_1c_1} - W_{c_1c_2}` along the segment from :math:`(c_2, c_1)` to
    :math:`(c_1, c_2)` (8-point Gauss: exact to rounding there). Hoop-wrinkled: the relaxed
    :math:`w(\lambda_1)`, ``W1 -> w'``, ``W11 -> w''``, no hoop terms, ``G = Wc1 / (c1 - c2)``.
    """
    lam1, lam2 = np.asarray(lam1, dtype=float), np.asarray(lam2, dtype=float)
    c1, c2 = lam1 * lam1, lam2 * lam2
    if wrinkled:
        w1, _, w11, _ = relaxed_derivatives(lam1, law)
        Wc1 = w1 / (2.0 * lam1)
        Wc11 = w11 / (4.0 * c1) - w1 / (4.0 * c1 * lam1)
        zero = np.zeros_like(lam1)
        return Wc1, zero, Wc11, zero, zero, Wc1 / (c1 - c2)

    def moduli(l1, l2):
        W1, W2, W11, W12 = derivatives(l1, l2, law)
        W22 = derivatives(l2, l1, law)[2]
        return (
            W1 / (2.0 * l1),
            W2 / (2.0 * l2),
            W11 / (4.0 * l1 * l1) - W1 / (4.0 * l1**3),
            W12 / (4.0 * l1 * l2),
            W22 / (4.0 * l2 * l2) - W2 / (4.0 * l2**3),
        )

    Wc1, Wc2, Wc11, Wc12, Wc22 = moduli(lam1, lam2)
    d = c1 - c2
    near = np.abs(d) < _G_NEAR * (c1 + c2)
    with np.errstate(divide="ignore", invalid="ignore"):
        G = np.where(near, 0.0, (Wc1 - Wc2) / np.where(near, 1.0, d))
    if np.any(near):
        x, w = _G_GAUSS
        t = 0.5 * (x + 1.0)
        cn1, cn2, dn = c1[near], c2[near], d[near]
        a = cn2[:, None] + t[None, :] * dn[:, None]
        b = cn1[:, None] - t[None, :] * dn[:, None]
        m = moduli(np.sqrt(a), np.sqrt(b))
        G[near] = (m[2] - m[3]) @ (0.5 * w)
    return Wc1, Wc2, Wc11, Wc12, Wc22, G


def _maps(n: int):
    """The cos and sin parts of ``u``, ``u_theta``, ``u_phi`` as 3x6 maps of
    ``(U_r, U_phi, U_z, U_r', U_phi', U_z')`` in the frame ``(e_r, e_phi, e_z)``."""
    u = np.zeros((2, 3, 6))
    ut = np.zeros((2, 3, 6))
    up = np.zeros((2, 3, 6))
    u[0, 0, 0] = u[0, 2, 2] = u[1, 1, 1] = 1.0
    ut[0, 0, 3] = ut[0, 2, 5] = ut[1, 1, 4] = 1.0
    up[0, 1, 0], up[0, 1, 1] = 1.0, n
    up[1, 0, 0], up[1, 0, 1], up[1, 2, 2] = -n, -1.0, -n
    return u, ut, up


_EPS = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_i, _j, _k], _EPS[_i, _k, _j] = 1.0, -1.0


def _outer(a, b):
    return a[:, :, None] * b[:, None, :]


def quadratic_form(mer: Meridian, piece: Piece, theta, n: int):
    r"""The phi-averaged second variation at the angles ``theta`` of one piece.

    Returns
    -------
    H : ndarray, shape (N, 6, 6)
        Symmetric: :math:`Q = Y^T H Y`, ``Y = (U_r, U_phi, U_z, U_r', U_phi', U_z')``, the
        stiffness per unit theta (membrane, pressure, rim; module notes).
    mass : ndarray, shape (N,)
        :math:`r\rho_0`: the mass form is ``mass |U|^2``.
    v : ndarray, shape (N, 6)
        The volume change per unit theta, :math:`\rho(\eta' U_r - \rho' U_z)` (n = 0;
        zero for n >= 1, whose volume change vanishes).
    """
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    r, P = mer.r, mer.P
    rho, _, drho, deta = mer.at(theta)
    N = theta.size
    rho0 = 1.0 + r * np.cos(theta)
    sm = np.hypot(drho, deta)
    lam1, lam2 = sm / r, rho / rho0
    Wc1, Wc2, Wc11, Wc12, Wc22, G = membrane_moduli(lam1, lam2, mer.law, piece.wrinkled)
    xt = np.stack([drho, np.zeros(N), deta], axis=1)  # x0_theta
    xp = np.stack([np.zeros(N), rho, np.zeros(N)], axis=1)  # x0_phi
    u, ut, up = _maps(n)
    H = np.zeros((N, 6, 6))
    for p in range(2):
        e11 = (2.0 / r**2) * xt @ ut[p]
        e22 = (2.0 / rho0**2)[:, None] * (xp @ up[p])
        e12 = (xt @ up[p] + xp @ ut[p]) / (r * rho0)[:, None]
        Hw = (
            Wc11[:, None, None] * _outer(e11, e11)
            + Wc22[:, None, None] * _outer(e22, e22)
            + Wc12[:, None, None] * (_outer(e11, e22) + _outer(e22, e11))
            + 2.0 * G[:, None, None] * _outer(e12, e12)
            + (2.0 * Wc1 / r**2)[:, None, None] * (ut[p].T @ ut[p])[None]
            + (2.0 * Wc2 / rho0**2)[:, None, None] * (up[p].T @ up[p])[None]
        )
        H += (r * rho0)[:, None, None] * Hw
        # pressure: P u . (u_theta x x0_phi + x0_theta x u_phi)
        T1 = np.einsum("ijk,nk->nij", _EPS, xp)
        T2 = np.einsum("ijk,nj->nik", _EPS, xt)
        X = u[p].T @ T1 @ ut[p] + u[p].T @ T2 @ up[p]
        H += 0.5 * P * (X + np.transpose(X, (0, 2, 1)))
    if piece.contact and mer.kind == "compliant":
        H += _compliant_form(mer, rho, drho, deta, sm, u, ut, up)
    if piece.contact and mer.kind == "rigid":
        mu = mer.multiplier(theta, deta)
        H[:, PHI_, PHI_] -= mu / mer.a
    v = np.zeros((N, 6))
    if n == 0:
        v[:, R_] = rho * deta
        v[:, Z_] = -rho * drho
    return H, r * rho0, v


def _compliant_form(mer, rho, drho, deta, sm, u, ut, up):
    """The compliant rim's term of :func:`quadratic_form` (module notes)."""
    N = rho.size
    g = mer.a - rho
    J0 = rho * sm
    nh = np.stack([-deta, np.zeros(N), drho], axis=1) / sm[:, None]
    xt = np.stack([drho, np.zeros(N), deta], axis=1)
    xp = np.stack([np.zeros(N), rho, np.zeros(N)], axis=1)
    cross_xp = np.einsum("ijk,nk->nij", _EPS, xp)  # (a x xp)_i = eps_ijk a_j xp_k
    cross_xt = np.einsum("ijk,nj->nik", _EPS, xt)  # (xt x b)_i = eps_ijk xt_j b_k
    Tn = np.einsum("ijk,ni->njk", _EPS, nh)  # n . (a x b) = a_j Tn_jk b_k
    out = np.zeros((N, 6, 6))
    for p in range(2):
        dg = -u[p][0][None, :].repeat(N, axis=0)
        N1 = cross_xp @ ut[p] + cross_xt @ up[p]  # (N, 3, 6)
        dJ = np.einsum("ni,nij->nj", nh, N1)
        d2J = (
            2.0 * np.einsum("ji,njk,kl->nil", ut[p], Tn, up[p])
            + (np.einsum("nij,nik->njk", N1, N1) - _outer(dJ, dJ)) / J0[:, None, None]
        )
        d2J = 0.5 * (d2J + np.transpose(d2J, (0, 2, 1)))
        uphi = u[p][1]
        out += (
            J0[:, None, None] * _outer(dg, dg)
            - (g * J0 / rho)[:, None, None] * np.outer(uphi, uphi)[None]
            + (g[:, None, None]) * (_outer(dg, dJ) + _outer(dJ, dg))
            + (0.5 * g * g)[:, None, None] * d2J
        )
    return mer.k * out


# ---------------------------------------------------------------------------------------------
# systems: a wavenumber, a family, the components solved together
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class System:
    """One two-point eigenvalue problem: wavenumber ``n``, ``family``, the components of U
    solved together (``(0, 1, 2)``; for n = 0 ``(0, 2)`` in plane or ``(1,)`` torsion) and the
    load control's extra unknown (``"volume"``, ``"gas"`` or None)."""

    n: int
    family: str
    comps: tuple
    control: str | None = None

    def zero_at_ends(self, c: int) -> bool:
        """True where U_c vanishes at theta = 0 and pi (else its force does)."""
        return c == Z_ if self.family == SYMMETRIC else c in (R_, PHI_)

    def active(self, piece: Piece, kind) -> tuple:
        """Components of U on ``piece`` (the rigid contact region drops U_r)."""
        if piece.contact and kind == "rigid":
            return tuple(c for c in self.comps if c != R_)
        return self.comps


def systems_of(n: int, family: str, control: str) -> list[System]:
    """The problems making up one (n, family): one for n >= 1, in plane and torsion for n = 0
    (the in-plane symmetric one with the load control's constraint or gas stiffness)."""
    if n > 0:
        return [System(n, family, (R_, PHI_, Z_))]
    extra = control if (family == SYMMETRIC and control in ("volume", "gas")) else None
    return [System(0, family, (R_, Z_), extra), System(0, family, (PHI_,))]


# ---------------------------------------------------------------------------------------------
# Ritz (Legendre spectral elements): initial values and the count
# ---------------------------------------------------------------------------------------------
def _basis(p: int, x):
    """Hierarchical basis on [-1, 1]: (1-x)/2, (1+x)/2, and (P_j - P_{j-2}) / sqrt(2(2j-1)),
    j = 2..p; values and derivatives, shape (len(x), p + 1)."""
    x = np.asarray(x, dtype=float)
    Pl = np.zeros((p + 1, x.size))
    Pl[0] = 1.0
    if p >= 1:
        Pl[1] = x
    for j in range(2, p + 1):
        Pl[j] = ((2 * j - 1) * x * Pl[j - 1] - (j - 1) * Pl[j - 2]) / j
    val = np.zeros((x.size, p + 1))
    der = np.zeros((x.size, p + 1))
    val[:, 0], val[:, 1] = 0.5 * (1.0 - x), 0.5 * (1.0 + x)
    der[:, 0], der[:, 1] = -0.5, 0.5
    for j in range(2, p + 1):
        s = 1.0 / math.sqrt(2.0 * (2 * j - 1))
        val[:, j] = s * (Pl[j] - Pl[j - 2])
        der[:, j] = s * (2 * j - 1) * Pl[j - 1]
    return val, der


def graded_nodes(lo: float, hi: float, first: float, ratio: float, longest: float) -> np.ndarray:
    """Nodes from ``lo`` to ``hi``: lengths ``first * ratio**i`` from ``lo`` while below
    ``longest`` (and the rest of the interval longer than the next), then equal lengths of
    at most ``longest``."""
    nodes = [lo]
    h = first
    while h < longest and nodes[-1] + h * (1.0 + ratio) < hi:
        nodes.append(nodes[-1] + h)
        h *= ratio
    rest = hi - nodes[-1]
    ne = max(1, int(math.ceil(rest / longest - 1e-9)))
    return np.concatenate([nodes[:-1], np.linspace(nodes[-1], hi, ne + 1)])


def _elements(mer: Meridian, h: float):
    """Ritz elements ``(lo, hi, piece)``: at most ``h`` long, graded geometrically into the
    penalty layer (:meth:`Meridian._layer`) on the contact piece."""
    out = []
    for pc in mer.pieces:
        if mer.layer is not None and pc.contact and pc.lo == mer.layer[0]:
            width = mer.layer[1]
            t = graded_nodes(pc.lo, pc.hi, RITZ_LAYER_FIRST * width, RITZ_LAYER_RATIO, h)
        else:
            ne = max(1, int(math.ceil((pc.hi - pc.lo) / h - 1e-9)))
            t = np.linspace(pc.lo, pc.hi, ne + 1)
        out += [(float(a), float(b), pc) for a, b in zip(t[:-1], t[1:], strict=True)]
    return out


def ritz(
    mer: Meridian,
    system: System,
    count: int,
    *,
    degree: int = RITZ_DEGREE,
    element: float = RITZ_ELEMENT,
    vectors: bool = False,
):
    r"""The lowest ``count`` eigenvalues of a Ritz discretisation of the quadratic form.

    Legendre spectral elements of ``degree`` (continuous, hierarchical basis), elements of at
    most ``element`` rad on each piece (on the compliant contact piece graded from the junction
    into the penalty layer: lengths ``RITZ_LAYER_FIRST * width * RITZ_LAYER_RATIO**i``, see
    :meth:`Meridian._layer`), Gauss quadrature of ``degree + 12`` points; essential
    conditions (the family's, and ``U_r = 0`` on the rigid contact region) by removing
    degrees of freedom, the volume constraint by a null-space basis, the gas stiffness as a
    rank-one term. Returns the eigenvalues (ascending), and with ``vectors`` also
    ``(theta, U)`` at the quadrature points.

    Notes
    -----
    :math:`K = \int B^T H B\,d\theta`, :math:`M = \int r\rho_0 N^T N\,d\theta`; the Ritz values
    are upper bounds of the eigenvalues and converge exponentially in ``degree`` on smooth
    pieces (the coefficients' jumps are element ends).
    """
    els = _elements(mer, element)
    p = int(degree)
    xq, wq = legendre.leggauss(p + 12)
    val, der = _basis(p, xq)
    comps = system.comps
    ne = len(els)
    act = [system.active(pc, mer.kind) for _, _, pc in els]
    # vertex dofs: node j between elements j-1 and j
    index = {}
    ndof = 0
    for ci, c in enumerate(comps):
        for j in range(ne + 1):
            adj = [e for e in (j - 1, j) if 0 <= e < ne]
            if not all(c in act[e] for e in adj):
                continue
            if j in (0, ne) and system.zero_at_ends(c):
                continue
            index[("v", ci, j)] = ndof
            ndof += 1
        for e in range(ne):
            if c in act[e]:
                for b in range(2, p + 1):
                    index[("b", ci, e, b)] = ndof
                    ndof += 1
    K = np.zeros((ndof, ndof))
    M = np.zeros((ndof, ndof))
    g = np.zeros(ndof)
    keep_theta, keep_B, keep_idx = [], [], []
    for e, (a, b, pc) in enumerate(els):
        half = 0.5 * (b - a)
        theta = a + half * (xq + 1.0)
        H, mass, v = quadratic_form(mer, pc, theta, system.n)
        cols, B = [], []
        for ci, c in enumerate(comps):
            if c not in act[e]:
                continue
            for loc in range(p + 1):
                key = ("v", ci, e + loc) if loc < 2 else ("b", ci, e, loc)
                if key not in index:
                    continue
                Bq = np.zeros((xq.size, 6))
                Bq[:, c] = val[:, loc]
                Bq[:, 3 + c] = der[:, loc] / half
                cols.append(index[key])
                B.append(Bq)
        if not cols:
            continue
        B = np.stack(B, axis=2)  # (q, 6, nloc)
        w = wq * half
        HB = H @ B
        Bw = B * w[:, None, None]
        Ke = Bw.reshape(-1, B.shape[2]).T @ HB.reshape(-1, B.shape[2])
        Bu = B[:, :3]
        Me = (Bu * (w * mass)[:, None, None]).reshape(-1, B.shape[2]).T @ Bu.reshape(-1, B.shape[2])
        ix = np.array(cols)
        K[np.ix_(ix, ix)] += Ke
        M[np.ix_(ix, ix)] += Me
        g[ix] += np.einsum("q,qa,qai->i", w, v, B)
        if vectors:
            keep_theta.append(theta)
            keep_B.append(B[:, :3])
            keep_idx.append(ix)
    K = 0.5 * (K + K.T)
    Zb = None
    if system.control == "gas":
        K += _kappa(mer) * np.outer(g, g)
    elif system.control == "volume":
        Zb = linalg.null_space(g[None, :])
        K, M = Zb.T @ K @ Zb, Zb.T @ M @ Zb
    m = min(count, K.shape[0])
    w, V = _lowest(K, M, m)
    if not vectors:
        return w
    if Zb is not None:
        V = Zb @ V
    theta = np.concatenate(keep_theta)
    U = np.concatenate(
        [np.einsum("qai,ij->jaq", B, V[ix]) for B, ix in zip(keep_B, keep_idx, strict=True)], axis=2
    )
    return w, (theta, U)


def _lowest(K, M, m: int):
    r"""The ``m`` lowest eigenpairs of ``K v = w M v`` by the inverted problem
    :math:`M v = \mu (K - \sigma M) v`, :math:`\mu = 1/(w - \sigma)`, with the shift
    :math:`\sigma` below the spectrum (lowered until :math:`K - \sigma M` is positive definite).

    The largest :math:`\mu` carry an absolute rounding error ~ eps mu, so the lowest ``w``
    are accurate to ~ eps (w - sigma); the direct problem would give them only to
    eps ||K|| (the largest Ritz value, ~ (degree^2 / element)^2, as large as 1e10).
    """
    sigma = -1.0
    for _ in range(40):
        try:
            L = linalg.cholesky(K - sigma * M, lower=True)
            break
        except linalg.LinAlgError:
            sigma *= 4.0
    else:
        raise RuntimeError("modes: no shift below the Ritz spectrum")
    Mt = linalg.solve_triangular(L, linalg.solve_triangular(L, M, lower=True).T, lower=True)
    n = K.shape[0]
    mu, V = linalg.eigh(0.5 * (Mt + Mt.T), subset_by_index=[n - m, n - 1], driver="evr")
    V = linalg.solve_triangular(L.T, V[:, ::-1], lower=False)
    return sigma + 1.0 / mu[::-1], V


def _kappa(mer: Meridian) -> float:
    r""":math:`\kappa = 4\pi (P + P_a)/V`: the gas stiffness per :math:`(\int v\cdot U)^2`."""
    return 4.0 * math.pi * (mer.P + mer.P_ambient) / mer.volume


# ---------------------------------------------------------------------------------------------
# shooting
# ---------------------------------------------------------------------------------------------
def _system_matrix(H, mass, v, comps, act, aug: bool):
    """``(M0, E)`` of ``Y' = (M0 - omega2 E) Y`` at each point, in the system's full size
    (``Y = (U_c, F_c[, G, lambda])``; rows and columns of components not in ``act`` zero)."""
    N = H.shape[0]
    nc = len(comps)
    k = 2 * nc + (2 if aug else 0)
    sub = [i for i, c in enumerate(comps) if c in act]
    cs = [comps[i] for i in sub]
    na = len(cs)
    A = H[:, 3 + np.array(cs)][:, :, 3 + np.array(cs)]
    B = H[:, 3 + np.array(cs)][:, :, np.array(cs)]
    D = H[:, np.array(cs)][:, :, np.array(cs)]
    Ainv = np.linalg.inv(A)
    AiB = Ainv @ B
    Bt = np.transpose(B, (0, 2, 1))
    blk = np.zeros((N, 2 * na, 2 * na))
    blk[:, :na, :na] = -AiB
    blk[:, :na, na:] = Ainv
    blk[:, na:, :na] = D - Bt @ AiB
    blk[:, na:, na:] = Bt @ Ainv
    pos = np.array(sub + [nc + i for i in sub])
    M0 = np.zeros((N, k, k))
    M0[:, pos[:, None], pos[None, :]] = blk
    E = np.zeros((N, k, k))
    for i in sub:
        E[:, nc + i, i] = mass
    if aug:
        vg = v[:, np.array(cs)]
        for j, i in enumerate(sub):
            M0[:, nc + i, 2 * nc + 1] = vg[:, j]  # F' += lambda v
            M0[:, 2 * nc, i] = vg[:, j]  # G' = v . U
    return M0, E


class Shooter:
    r"""Multiple shooting for one :class:`System` of a state.

    Parameters
    ----------
    mer : Meridian
    system : System
    omega2_max : float
        The largest omega^2 to be solved for (sets the segments' lengths).
    rtol : float
        DOP853 relative tolerance.

    Notes
    -----
    The meridian is split into segments (the pieces' ends are segment ends) short enough that
    the frozen-coefficient growth rate :math:`\kappa` (largest real part of the eigenvalues of
    the system matrix at ``omega2_max``) gives ``int kappa <= SEGMENT_EXPONENT`` on each; on
    the compliant contact piece the segments are also graded from the junction into the
    penalty layer (lengths ``LAYER_FIRST * width * LAYER_RATIO**i``, a segment count
    :math:`\ln(1 + (q - 1)s/h_0)/(q - 1)` added to the rates'), so that no segment holds more
    than a few layer widths of the coefficients' fast variation there. On a segment the
    coefficient matrices are Chebyshev interpolants (degree ``CHEB_DEGREE``) of their values
    at the state's meridian; the fundamental matrices of all segments and of several omega^2
    are integrated as one DOP853 system in the segment's parameter ``tau in [0, 1]``. The
    shooting matrix ``S(omega2)`` holds the admissible start at theta = 0 (the free half of
    the components), the matching of consecutive segments (at the rigid junction ``U_r = 0``
    and the shared components), and the conditions at pi; its determinant vanishes at the
    eigenvalues (the system is Hamiltonian: ``det Phi = 1`` on every segment, so ``det S`` is
    a smooth function of omega^2). ``S`` is block bidiagonal: its determinant and, at a root,
    its null vector (inverse iteration) come from banded LU factors with partial pivoting.
    """

    def __init__(self, mer: Meridian, system: System, omega2_max: float, rtol: float = RTOL):
        self.mer, self.system, self.rtol = mer, system, rtol
        self.aug = system.control is not None
        nc = len(system.comps)
        self.nc = nc
        self.k = 2 * nc + (2 if self.aug else 0)
        self._pattern = None
        self._segments(max(float(omega2_max), 0.0))
        self._fit()

    def _matrices(self, piece, theta):
        H, mass, v = quadratic_form(self.mer, piece, theta, self.system.n)
        act = self.system.active(piece, self.mer.kind)
        return _system_matrix(H, mass, v, self.system.comps, act, self.aug)

    def _segments(self, omega2_max):
        segs = []
        layer = self.mer.layer
        for pc in self.mer.pieces:
            graded = layer is not None and pc.contact and pc.lo == layer[0]
            t = np.linspace(pc.lo, pc.hi, 201)
            if graded:  # (sampled on the layer's scale too)
                h0 = LAYER_FIRST * layer[1]
                t = np.union1d(t, pc.lo + np.geomspace(1e-2 * h0, pc.hi - pc.lo, 120))
                t = t[t <= pc.hi]
            M0, E = self._matrices(pc, t)
            with np.errstate(all="ignore"):
                ev = np.linalg.eigvals(M0 - omega2_max * E)
            kappa = np.max(np.abs(ev.real), axis=1)
            kappa[~np.isfinite(kappa)] = 0.0
            dens = kappa / SEGMENT_EXPONENT + MIN_SEGMENTS / math.pi
            cum = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(t))])
            if graded:  # the layer's count: density 1 / (h0 + (q - 1) s), lengths h0 q^i
                q = LAYER_RATIO
                cum = cum + np.log1p((q - 1.0) * (t - pc.lo) / h0) / (q - 1.0)
            ns = max(1, int(math.ceil(cum[-1] - 1e-9)))
            nodes = np.interp(np.linspace(0.0, cum[-1], ns + 1), cum, t)
            nodes[0], nodes[-1] = pc.lo, pc.hi
            segs += [(float(a), float(b), pc) for a, b in zip(nodes[:-1], nodes[1:], strict=True)]
        self.segs = segs
        self.theta_a = np.array([s[0] for s in segs])
        self.length = np.array([s[1] - s[0] for s in segs])
        self.act = [self.system.active(s[2], self.mer.kind) for s in segs]

    def _fit(self):
        d = CHEB_DEGREE
        j = np.arange(d + 1)
        x = np.cos(math.pi * (j + 0.5) / (d + 1))  # Chebyshev points of the first kind
        T = np.cos(np.outer(j, math.pi * (j + 0.5) / (d + 1)))  # T_i(x_j)
        W = (2.0 / (d + 1)) * T
        W[0] *= 0.5
        m, k = len(self.segs), self.k
        C0 = np.empty((d + 1, m, k, k))
        CE = np.empty((d + 1, m, k, k))
        a, L = self.theta_a, self.length
        for pc in {id(sg[2]): sg[2] for sg in self.segs}.values():  # one evaluation per piece
            idx = np.array([i for i, sg in enumerate(self.segs) if sg[2] is pc])
            theta = (a[idx, None] + 0.5 * L[idx, None] * (x[None, :] + 1.0)).ravel()
            M0, E = self._matrices(pc, theta)
            M0 = M0.reshape(idx.size, d + 1, k, k)
            E = E.reshape(idx.size, d + 1, k, k)
            C0[:, idx] = np.einsum("ij,sjab->isab", W, M0)
            CE[:, idx] = np.einsum("ij,sjab->isab", W, E)
        scale = np.max(np.abs(C0[0]), axis=(1, 2)) + 1e-300
        if self.mer.kind == "compliant":
            # (on the contact: the entries hold k (a - rho), known to ~eps k a only, the noise
            # of the state's rho times the stiffness; against the stiff term k J ~ k a r)
            contact = np.array([sg[2].contact for sg in self.segs])
            scale = np.where(contact, np.maximum(scale, self.mer.k * self.mer.a * self.mer.r), scale)
        tails = np.max(np.abs(C0[-3:]), axis=(0, 2, 3)) / scale
        tail = float(np.max(tails))
        if tail > 1e-11:
            log.warning("modes: Chebyshev coefficients of the shooting segments decay to %.2g only", tail)
        self.cheb_tail = tail
        self.C0, self.CE = C0, CE
        nc = self.nc
        cm = CE[:, :, nc + np.arange(nc), np.arange(nc)]  # the mass at (F_c, U_c): (d + 1, m, nc)
        self._C = np.concatenate([C0.reshape(d + 1, -1), cm.reshape(d + 1, -1)], axis=1)

    def _coeffs(self, tau, full: bool = True):
        """``(M0, E)`` of every segment at ``tau`` (shapes (m, k, k)); with ``full`` False
        ``(M0, mass)``, the mass (m, nc) at the entries ``(F_c, U_c)`` of ``E`` (all others
        are zero)."""
        x = 2.0 * tau - 1.0
        d = self.C0.shape[0] - 1
        T = np.empty(d + 1)
        T[0], T[1] = 1.0, x
        for i in range(2, d + 1):
            T[i] = 2.0 * x * T[i - 1] - T[i - 2]
        vals = T @ self._C
        m, k, nc = self.C0.shape[1], self.k, self.nc
        M0 = vals[: m * k * k].reshape(m, k, k)
        mass = vals[m * k * k :].reshape(m, nc)
        if not full:
            return M0, mass
        E = np.zeros((m, k, k))
        E[:, nc + np.arange(nc), np.arange(nc)] = mass
        return M0, E

    def coefficients_at(self, theta):
        """The interpolated ``(M0, E)`` at angles ``theta`` (for checks)."""
        theta = np.atleast_1d(theta)
        out0, outE = [], []
        for t in theta:
            s = int(np.clip(np.searchsorted(self.theta_a, t, side="right") - 1, 0, len(self.segs) - 1))
            M0, E = self._coeffs((t - self.theta_a[s]) / self.length[s])
            out0.append(M0[s])
            outE.append(E[s])
        return np.array(out0), np.array(outE)

    def _integrate(self, omega2, Y0, dense=False):
        """Integrate ``Y' = L (M0 - omega2 E) Y`` on all segments for every omega2 at once.

        ``Y0``: shape (b, m, k, q) start values (q columns). Returns the end values, same
        shape (and with ``dense`` the OdeSolution, whose values are ordered (m, k, b, q)).

        The state is held as (m, k, b q): one product of each segment's ``M0`` with all
        columns of all omega2, and the mass term ``E Y`` (``E`` holds the mass ``r rho0`` at
        ``(F_c, U_c)`` only) as a scaled copy of the U rows."""
        omega2 = np.asarray(omega2, dtype=float)
        b, m, k, q = Y0.shape
        nc = self.nc
        w2 = np.repeat(omega2, q)[None, None, :]
        L = self.length[:, None, None]

        def rhs(tau, y):
            M0, mass = self._coeffs(tau, full=False)
            Y = y.reshape(m, k, b * q)
            out = M0 @ Y
            out[:, nc : 2 * nc] -= mass[:, :, None] * w2 * Y[:, :nc]
            return (L * out).ravel()

        y0 = np.ascontiguousarray(Y0.transpose(1, 2, 0, 3)).ravel()
        sol = solve_ivp(rhs, (0.0, 1.0), y0, method="DOP853", rtol=self.rtol, atol=ATOL, dense_output=dense)
        if sol.status != 0:
            raise RuntimeError(f"modes: shooting integration failed: {sol.message}")
        self.nfev = getattr(self, "nfev", 0) + sol.nfev
        end = sol.y[:, -1].reshape(m, k, b, q).transpose(2, 0, 1, 3)
        return end, (sol.sol if dense else None)

    def fundamental(self, omega2):
        """Fundamental matrices of every segment: shape (b, m, k, k)."""
        omega2 = np.atleast_1d(np.asarray(omega2, dtype=float))
        m, k = len(self.segs), self.k
        Y0 = np.broadcast_to(np.eye(k), (omega2.size, m, k, k)).copy()
        return self._integrate(omega2, Y0)[0]

    # -- the shooting matrix ------------------------------------------------------------------
    def _positions(self, act):
        comps, nc = self.system.comps, self.nc
        sub = [i for i, c in enumerate(comps) if c in act]
        pos = sub + [nc + i for i in sub]
        if self.aug:
            pos += [2 * nc, 2 * nc + 1]
        return np.array(pos)

    def _end_rows(self, act, start: bool):
        """Start: the admissible columns (k x k/2); end: the condition rows (k/2 x k)."""
        comps, nc, k = self.system.comps, self.nc, self.k
        vecs = []
        for i, c in enumerate(comps):
            if c not in act:
                continue
            zero = self.system.zero_at_ends(c)
            # start: the free entry (U if its force vanishes, else F); end: the vanishing one
            free_idx = nc + i if zero else i
            cond_idx = i if zero else nc + i
            e = np.zeros(k)
            e[free_idx if start else cond_idx] = 1.0
            vecs.append(e)
        if self.aug:
            e = np.zeros(k)
            if start:
                e[2 * nc + 1] = 1.0  # lambda free, G(0) = 0
            elif self.system.control == "gas":
                e[2 * nc], e[2 * nc + 1] = _kappa(self.mer), -1.0
            else:
                e[2 * nc] = 1.0
            vecs.append(e)
        return np.array(vecs).T if start else np.array(vecs)

    def _structure(self):
        """The pattern of the shooting matrix (independent of omega2), made once.

        The matrix is square (``n`` unknowns: the free half of the start state at 0, then
        every later segment's start state) and block bidiagonal: the rows of the junction
        between segments s and s + 1 hold columns of s (its end state, entries of
        ``Phi[s]``) and of s + 1 (minus its start); the conditions at pi hold entries of the
        last ``Phi``. Each entry is ``coef * Phi.flat[src]`` summed (or a constant), kept as
        coordinates ``(rows, cols)``; ``starts[s]`` (k, size_s) maps the unknowns
        ``offs[s]:offs[s + 1]`` to the start state of segment s.
        """
        if self._pattern is not None:
            return self._pattern
        m, k = len(self.segs), self.k
        pos = [self._positions(a) for a in self.act]
        starts = [self._end_rows(self.act[0], True)]
        for s in range(1, m):
            Ps = np.zeros((k, len(pos[s])))
            Ps[pos[s], np.arange(len(pos[s]))] = 1.0
            starts.append(Ps)
        offs = np.concatenate([[0], np.cumsum([P.shape[1] for P in starts])]).astype(int)
        n = int(offs[-1])
        rows, cols, src, coef = [], [], [], []
        crow, ccol = [], []  # the constants, all -1 (minus the next start)
        row = 0

        def take(r0, s, comp_rows, weights=None):
            """Rows r0.. of S: ``weights @ Phi[s][:, start comps]`` (one row per entry of
            ``comp_rows``, or the rows of ``weights``)."""
            cs = np.argmax(starts[s], axis=0)  # (the start component of each unknown)
            W = np.eye(k)[comp_rows] if weights is None else weights
            for i, j in zip(*np.nonzero(W), strict=True):
                rows.append(np.full(cs.size, r0 + i))
                cols.append(offs[s] + np.arange(cs.size))
                src.append(s * k * k + j * k + cs)
                coef.append(np.full(cs.size, W[i, j]))
            return W.shape[0]

        for s in range(m - 1):
            nxt = pos[s + 1]
            take(row, s, nxt)
            crow.append(row + np.arange(len(nxt)))
            ccol.append(offs[s + 1] + np.arange(len(nxt)))
            row += len(nxt)
            gone = [q for q in pos[s] if q not in set(nxt) and q < self.nc]  # U_c dropped
            if gone:
                row += take(row, s, gone)
        row += take(row, m - 1, None, self._end_rows(self.act[-1], False))
        if row != n:
            raise RuntimeError(f"modes: shooting matrix ({row}, {n}) is not square")
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        crow = np.concatenate(crow) if crow else np.zeros(0, dtype=int)
        ccol = np.concatenate(ccol) if ccol else np.zeros(0, dtype=int)
        kl = int(max(np.max(rows - cols), np.max(crow - ccol, initial=0), 0))
        ku = int(max(np.max(cols - rows), np.max(ccol - crow, initial=0), 0))
        self._pattern = {
            "n": n, "rows": rows, "cols": cols, "src": np.concatenate(src),
            "coef": np.concatenate(coef), "crow": crow, "ccol": ccol,
            "kl": kl, "ku": ku, "starts": starts, "offs": offs,
        }
        return self._pattern

    def matrix(self, Phi):
        """The square shooting matrix (dense, for checks) from one omega2's fundamental
        matrices (m, k, k); also the maps from its unknowns to every segment's start (a list
        of (k, size) arrays)."""
        pat = self._structure()
        n = pat["n"]
        vals = pat["coef"] * np.asarray(Phi).ravel()[pat["src"]]
        S = np.bincount(pat["rows"] * n + pat["cols"], weights=vals, minlength=n * n).reshape(n, n)
        S[pat["crow"], pat["ccol"]] -= 1.0
        full = []
        for s, P in enumerate(pat["starts"]):
            Ps = np.zeros((self.k, n))
            Ps[:, pat["offs"][s] : pat["offs"][s + 1]] = P
            full.append(Ps)
        return S, full

    def _factor(self, Phi):
        """The banded LU factors of one omega2's shooting matrix (LAPACK ``gbtrf``, partial
        pivoting: O(m k^3) where the dense matrix would cost O((m k)^3)).

        Returns ``(lu, ipiv, kl, ku)``."""
        pat = self._structure()
        n, kl, ku = pat["n"], pat["kl"], pat["ku"]
        band = kl + ku + pat["rows"] - pat["cols"]
        vals = pat["coef"] * np.asarray(Phi).ravel()[pat["src"]]
        size = (2 * kl + ku + 1) * n
        ab = np.bincount(band * n + pat["cols"], weights=vals, minlength=size)
        np.subtract.at(ab, (kl + ku + pat["crow"] - pat["ccol"]) * n + pat["ccol"], 1.0)
        lu, ipiv, info = lapack.dgbtrf(ab.reshape(2 * kl + ku + 1, n), kl, ku)
        if info < 0:
            raise RuntimeError(f"modes: banded factorisation failed (info = {info})")
        return lu, ipiv, kl, ku

    def det(self, omega2):
        """``(sign, log|det S|)`` at each omega2 (from the banded LU factors)."""
        Phi = self.fundamental(omega2)
        sign, logdet = np.empty(Phi.shape[0]), np.empty(Phi.shape[0])
        for b in range(Phi.shape[0]):
            lu, ipiv, kl, ku = self._factor(Phi[b])
            u = lu[kl + ku]
            swaps = int(np.count_nonzero(ipiv != np.arange(ipiv.size)))
            with np.errstate(divide="ignore"):
                logdet[b] = float(np.sum(np.log(np.abs(u))))
            sign[b] = 0.0 if np.any(u == 0.0) else float(np.prod(np.sign(u))) * (-1.0) ** swaps
        return sign, logdet

    def null_vector(self, Phi):
        """The unknowns of the shooting matrix's null vector at a root (two steps of inverse
        iteration on the banded factors), and the maps ``starts`` and offsets ``offs`` of
        :meth:`_structure`."""
        lu, ipiv, kl, ku = self._factor(Phi)
        pat = self._structure()
        starts, offs = pat["starts"], pat["offs"]
        u = lu[kl + ku]
        tiny = np.finfo(float).eps * max(float(np.max(np.abs(u))), 1e-300)
        u[np.abs(u) < tiny] = tiny  # (an exact zero pivot: the root itself)
        z = np.random.default_rng(0).standard_normal(u.size)
        for _ in range(2):
            z = lapack.dgbtrs(lu, kl, ku, z, ipiv)[0]
            z /= np.linalg.norm(z)
        return z, starts, offs

    def roots(self, guesses, scale: float, *, xtol: float = 1e-13, max_iter: int = 12):
        r"""Eigenvalues near ``guesses``: the secant method on :math:`\det S(\omega^2)`.

        All guesses are iterated together (one integration per iteration). The tolerance is
        ``xtol`` relative to ``max(|omega2|, 1e-3 scale)`` (``scale``: the size of the
        omega^2 sought, for roots near zero); an iteration also stops at the noise floor of
        the determinant (a step below 1e-10 of that size that no longer shrinks), and a step
        that grows tenfold from there is not taken.
        """
        x1 = np.asarray(guesses, dtype=float).copy()
        size = np.maximum(np.abs(x1), 1e-3 * scale)
        x0 = x1 - 1e-7 * size
        s, ld = self.det(np.concatenate([x0, x1]))
        b = x1.size
        ref = ld[b:].copy()
        f0 = s[:b] * np.exp(ld[:b] - ref)
        f1 = s[b:] * np.exp(ld[b:] - ref)
        done = f1 == 0.0
        last = np.full(b, np.inf)
        self.iterations = 0
        for it in range(max_iter):
            todo = np.flatnonzero(~done)
            if todo.size == 0:
                break
            den = f1[todo] - f0[todo]
            safe = np.where(den != 0.0, den, 1.0)
            step = np.where(den != 0.0, f1[todo] * (x1[todo] - x0[todo]) / safe, 0.0)
            wild = (np.abs(step) > 10.0 * last[todo]) & (last[todo] < 1e-8 * size[todo])
            step = np.where(wild, 0.0, step)
            x2 = x1[todo] - step
            s2, ld2 = self.det(x2)
            f2 = s2 * np.exp(ld2 - ref[todo])
            x0[todo], f0[todo] = x1[todo], f1[todo]
            x1[todo], f1[todo] = x2, f2
            a = np.abs(step)
            noise = (a <= 1e-10 * size[todo]) & (a >= 0.5 * last[todo])
            done[todo] = (a <= xtol * size[todo]) | (f2 == 0.0) | wild | noise
            last[todo] = a
            self.iterations = it + 1
        if np.any(~done & (last > 1e-9 * size)):
            log.warning(
                "modes: the secant iteration did not converge for omega2 = %s (n = %d, %s)",
                x1[~done],
                self.system.n,
                self.system.family,
            )
        return x1

    def shapes(self, omega2, theta):
        """Mode shapes U (len(omega2), 3, len(theta)) at the eigenvalues, from the null vectors
        of the shooting matrix integrated along every segment."""
        omega2 = np.atleast_1d(np.asarray(omega2, dtype=float))
        Phi = self.fundamental(omega2)
        m, k = len(self.segs), self.k
        Y0 = np.zeros((omega2.size, m, k, 1))
        for b in range(omega2.size):
            z, starts, offs = self.null_vector(Phi[b])
            for s in range(m):
                Y0[b, s, :, 0] = starts[s] @ z[offs[s] : offs[s + 1]]
        _, sol = self._integrate(omega2, Y0, dense=True)
        theta = np.asarray(theta, dtype=float)
        seg = np.clip(np.searchsorted(self.theta_a, theta, side="right") - 1, 0, m - 1)
        tau = np.clip((theta - self.theta_a[seg]) / self.length[seg], 0.0, 1.0)
        Y = sol(tau).reshape(m, k, omega2.size, theta.size).transpose(2, 0, 1, 3)  # all at every tau
        vals = Y[:, seg, :, np.arange(theta.size)]  # (len(theta), b, k)
        U = np.zeros((omega2.size, 3, theta.size))
        for i, c in enumerate(self.system.comps):
            U[:, c, :] = vals[:, :, i].T
        return U


# ---------------------------------------------------------------------------------------------
# the 3-D energy (for checks of the quadratic form)
# ---------------------------------------------------------------------------------------------
def energy_3d(
    mer: Meridian,
    piece: Piece,
    theta,
    weights,
    n: int,
    U,
    dU,
    eps: float,
    n_phi: int = 64,
    volume: str = "cone",
):
    r"""Total energy of the perturbed surface :math:`x_0 + \varepsilon u` over ``theta`` (a
    quadrature with ``weights`` on one piece) and all phi (trapezoidal, ``n_phi`` points).

    Parameters
    ----------
    U, dU : ndarray, shape (3, len(theta))
        The components ``(U_r, U_phi, U_z)`` and their theta-derivatives.
    volume : {"cone", "swept"}
        How the pressure's :math:`-PV` is summed: ``"cone"``, :math:`V = -\tfrac13\oint
        x\cdot(x_\theta\times x_\varphi)` (the normal points inwards here), ``"swept"``, the
        change :math:`V - V_0 = -\oint\int_0^\varepsilon u\cdot(x_\theta\times
        x_\varphi)(x_0 + s u)\,ds` (2-point Gauss in s, exact: the integrand is quadratic).
        On the closed surface (the whole half with a family's parity) the two differ by a
        constant; on a part of it by boundary terms, so a part is checked with ``"swept"``.

    Notes
    -----
    The energy is :math:`\int\!\!\int r\rho_0 W(C)\,d\theta\,d\varphi - PV` plus the
    compliant rim's :math:`\tfrac{k}{2}\langle a - |x_\perp|\rangle_+^2 |x_\theta\times
    x_\varphi|` and, on the rigid contact region, the multiplier's :math:`-\mu(|x_\perp| -
    a)` (the Lagrangian, whose second variation the form is for any ``U``); in the frame
    :math:`(e_r, e_\varphi, e_z)` of each phi, with the principal stretches from the
    eigenvalues of the 2x2 :math:`C` and the relaxed law where ``piece`` is wrinkled. For a
    check of :func:`quadratic_form` by finite differences in ``eps``.
    """
    r, P = mer.r, mer.P
    rho, eta, drho, deta = mer.at(theta)
    rho0 = 1.0 + r * np.cos(theta)
    phi = 2.0 * math.pi * np.arange(n_phi) / n_phi
    c, s = np.cos(n * phi)[:, None], np.sin(n * phi)[:, None]
    dc, ds = -n * np.sin(n * phi)[:, None], n * np.cos(n * phi)[:, None]
    if n == 0:  # the torsion: u_phi e_phi constant in phi
        s, ds = np.ones_like(s), np.zeros_like(ds)
    Ur, Up, Uz = U
    dUr, dUp, dUz = dU
    u = np.stack([Ur * c, Up * s, Uz * c])

    def surface(e):
        X = np.stack([rho + e * Ur * c, e * Up * s, eta + e * Uz * c])
        Xt = np.stack([drho + e * dUr * c, e * dUp * s, deta + e * dUz * c])
        # d/dphi in the rotating frame: (dX_r/dphi - X_phi, dX_phi/dphi + X_r, dX_z/dphi)
        Xp = np.stack([e * Ur * dc - e * Up * s, e * Up * ds + rho + e * Ur * c, e * Uz * dc])
        return X, Xt, Xp

    X, Xt, Xp = surface(eps)
    a1, a2 = Xt / r, Xp / rho0
    C11, C22, C12 = (a1 * a1).sum(0), (a2 * a2).sum(0), (a1 * a2).sum(0)
    tr, det = C11 + C22, C11 * C22 - C12 * C12
    disc = np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    l1, l2 = np.sqrt(0.5 * tr + disc), np.sqrt(0.5 * tr - disc)
    W = relaxed_energy(l1, mer.law) if piece.wrinkled else energy(l1, l2, mer.law)
    Nv = np.cross(Xt, Xp, axis=0)
    dens = r * rho0 * W
    if volume == "cone":
        dens = dens + (P / 3.0) * (X * Nv).sum(0)
    else:
        for g in (0.5 - 0.5 / math.sqrt(3.0), 0.5 + 0.5 / math.sqrt(3.0)):
            _, Yt, Yp = surface(g * eps)
            dens = dens + 0.5 * eps * P * (u * np.cross(Yt, Yp, axis=0)).sum(0)
    if mer.kind == "compliant":  # (everywhere: a perturbation moves the contact's edge)
        gap = np.maximum(mer.a - np.hypot(X[0], X[1]), 0.0)
        dens = dens + 0.5 * mer.k * gap * gap * np.linalg.norm(Nv, axis=0)
    if piece.contact and mer.kind == "rigid":  # the Lagrangian: - mu (|x_perp| - a)
        dens = dens - mer.multiplier(theta, deta) * (np.hypot(X[0], X[1]) - mer.a)
    return float((dens.mean(axis=0) * 2.0 * math.pi) @ weights)


# ---------------------------------------------------------------------------------------------
# the modes of a state
# ---------------------------------------------------------------------------------------------
def _normalised(U):
    """Each shape scaled to max |u| = 1, its largest component positive."""
    out = np.array(U, dtype=float)
    for j in range(out.shape[0]):
        mag = np.sqrt((out[j] ** 2).sum(axis=0))
        big = float(mag.max())
        if big > 0.0:
            i = np.unravel_index(np.argmax(np.abs(out[j])), out[j].shape)
            out[j] *= math.copysign(1.0 / big, out[j][i])
    return out


def _solve_system(mer, system, count, theta, degree, stats):
    """The lowest ``count`` eigenvalues of one :class:`System` and their shapes: Ritz values
    refined by shooting (a root that moved far from its Ritz value, or two guesses that found
    the same root, are reported: the count would then be in doubt)."""
    guesses = ritz(mer, system, count, degree=degree)
    scale = float(np.max(np.abs(guesses))) if guesses.size else 1.0
    shooter = Shooter(mer, system, 1.5 * scale)
    w2 = shooter.roots(guesses, scale)
    floor = np.maximum(np.abs(w2), 1e-3 * scale)
    moved = np.abs(w2 - guesses) / floor
    twins = np.where(np.eye(w2.size, dtype=bool), np.inf, np.abs(np.subtract.outer(w2, w2)))
    if np.any(moved > 1e-4) or np.any(twins < 1e-9 * scale):
        log.warning(
            "modes: shooting roots %s far from the Ritz values %s (n = %d, %s)",
            w2,
            guesses,
            system.n,
            system.family,
        )
    order = np.argsort(w2)
    w2 = w2[order]
    U = shooter.shapes(w2, theta)
    stats["segments"] = max(stats.get("segments", 0), len(shooter.segs))
    stats["nfev"] = stats.get("nfev", 0) + shooter.nfev
    stats["ritz_gap"] = max(stats.get("ritz_gap", 0.0), float(np.max(moved)))
    return w2, U


def modes(
    state,
    n=(0, 1, 2, 3),
    count: int = 6,
    *,
    scene=None,
    theta=None,
    degree: int = RITZ_DEGREE,
    stats: dict | None = None,
    threads: int | None = 1,
) -> list[ModeSet]:
    r"""The lowest small-vibration modes of a converged shooting state.

    Parameters
    ----------
    state : ShootingState or PathState
        A converged state of a path (free, compliant or rigid rim; taut or relaxed; any load
        control).
    n : sequence of int
        Circumferential wavenumbers.
    count : int
        Eigenvalues per wavenumber and family (the lowest, zeros included).
    scene : fem_torus.scene.Scene
        The scene the state was traced for (torus, law, rim, ``load.control``); None: the
        state's own ``scene`` attribute, where it has one (a :class:`ShootingState` does not
        carry it: then the scene is required).
    theta : array, optional
        Angles of the shape samples (default: the state's meridian grid).
    degree : int
        Polynomial degree of the Ritz elements that give the initial values and the count.
    stats : dict, optional
        Filled with the work done (``segments``, ``nfev``, ``ritz_gap``: the largest relative
        difference between a Ritz value and its shooting eigenvalue).
    threads : int or None
        BLAS threads inside the call (``threadpoolctl``; None leaves the pools as they are).
        The linear algebra is small (Ritz matrices of a few hundred unknowns, banded shooting
        matrices): more threads only cost time, on a busy machine many times the call's own.

    Returns
    -------
    list of fem_torus.results.ModeSet
        One per (n, family), in the order of ``n`` and :data:`~fem_torus.results.MODE_FAMILIES`;
        ``omega2`` ascending, in units of C1 / (rho_m R^2), ``shapes`` (count, 3, len(theta))
        = (u_r, u_phi, u_z), max |u| = 1 with the largest component positive.

    Notes
    -----
    The method is in the module notes. For n = 0 the in-plane and the torsion problems are
    solved apart, ``count`` each, and merged by parity (a torsion with U_phi even is
    symmetric).
    """
    if scene is None:
        scene = getattr(getattr(state, "solution", None) or state, "scene", None)
        if scene is None:
            raise TypeError("modes() needs the scene the state was traced for (scene=...)")
    if threads is None:
        return _modes(state, n, count, scene, theta, degree, stats)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=threads):
        return _modes(state, n, count, scene, theta, degree, stats)


def _modes(state, n, count, scene, theta, degree, stats):
    mer = Meridian(state, scene)
    if theta is None:
        theta = np.asarray(mer.state.arrays["theta"], dtype=float)
    theta = np.asarray(theta, dtype=float)
    stats = {} if stats is None else stats
    out = []
    for nn in n:
        for family in MODE_FAMILIES:
            w_all, U_all = [], []
            for system in systems_of(int(nn), family, mer.control):
                w2, U = _solve_system(mer, system, count, theta, degree, stats)
                w_all.append(w2)
                U_all.append(U)
            w2 = np.concatenate(w_all)
            U = np.concatenate(U_all, axis=0)
            order = np.argsort(w2, kind="stable")[:count]
            out.append(
                ModeSet(
                    n=int(nn),
                    family=family,
                    omega2=w2[order],
                    theta=theta.copy(),
                    shapes=_normalised(U[order]),
                )
            )
            log.debug("modes n = %d %s: %s", nn, family, w2[order])
    return out
