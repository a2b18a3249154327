"""Small vibrations of an inflated FE state: mass, stiffness and the lowest modes per n.

About a converged axisymmetric state x0 = rho(theta) e_r + eta(theta) e_z the displacement

.. math::

    \\mathbf u = U_r(\\theta) \\cos n\\phi \\, \\mathbf e_r + U_\\phi(\\theta) \\sin n\\phi \\,
    \\mathbf e_\\phi + U_z(\\theta) \\cos n\\phi \\, \\mathbf e_z

decouples by the wavenumber n. The three amplitudes live on the state's own scalar FE space
(the Lagrange space of rho and eta, on the state's mesh: a moved junction or wrinkle vertex
included) and are integrated with the state's own quadrature (the Gauss rule of each element,
the split rules of elements cut by a wrinkle-region boundary or by the compliant rim's
junction). K and M are dense, the eigenproblem K v = omega^2 M v is solved by
:func:`scipy.linalg.eigh` for its lowest eigenvalues (no inverse of M is formed).

Notes
-----
**Normalisation.** Every term is the static potential's (per 2 pi h C1, the upper half,
:mod:`fem_torus.fe.assembly`) with cos^2 n phi and sin^2 n phi averaged to one: the true
second variation is f_n v^T K v with f_0 = 1, f_n = 1/2 for n >= 1, and the kinetic energy
(1/2) f_n v'^T M v' alike, so omega^2 (in units C1 / (rho_m R^2)) does not see f_n. For n = 0
the same form splits into the meridional-plane amplitudes (U_r, U_z) and the torsion U_phi
(with sin 0 read as 1): two decoupled problems.

**Membrane.** With a1 = x_theta / r, a2 = x_phi / A (A = 1 + r cos theta) and C_ab = a_a . a_b,
the first and second variations of C about the state (C0 = diag(c1, c2), c_i = lam_i^2) are

.. math::

    \\delta C_{11} = \\tfrac{2}{r^2} (\\rho' U_r' + \\eta' U_z'), \\quad
    \\delta C_{22} = \\tfrac{2\\rho}{A^2} (U_r + n U_\\phi), \\quad
    \\delta C_{12} = \\tfrac{1}{rA} \\left(\\rho U_\\phi' - \\rho' (n U_r + U_\\phi)
        - n \\eta' U_z\\right),

    \\delta^2 C_{11} = \\tfrac{2}{r^2} |\\mathbf u_\\theta|^2, \\quad
    \\delta^2 C_{22} = \\tfrac{2}{A^2} |\\mathbf u_\\phi|^2 = \\tfrac{2}{A^2}
        \\left((n U_r + U_\\phi)^2 + (U_r + n U_\\phi)^2 + n^2 U_z^2\\right),

and, W isotropic (a function of the eigenvalues c1, c2 of C), the membrane's density of the
second variation per undeformed area r A dtheta is

.. math::

    \\sum_{ij} W_{c_i c_j} \\delta C_{ii} \\delta C_{jj}
    + 2 \\frac{W_{c_1} - W_{c_2}}{c_1 - c_2} (\\delta C_{12})^2
    + W_{c_1} \\delta^2 C_{11} + W_{c_2} \\delta^2 C_{22},

    W_{c_i} = \\frac{W_{,i}}{2 \\lambda_i}, \\quad
    W_{c_i c_i} = \\frac{W_{,ii} - W_{,i} / \\lambda_i}{4 \\lambda_i^2}, \\quad
    W_{c_1 c_2} = \\frac{W_{,12}}{4 \\lambda_1 \\lambda_2}

(the second term from the second-order shift of the eigenvalues under a shear; where
|c1 - c2| < 1e-5 (c1 + c2) its quotient takes its equal-stretch limit
(W_c1c1 + W_c2c2) / 2 - W_c1c2, accurate to O((c1 - c2)^2)). W, W_,i, W_,ij are the state's
law (:class:`fem_torus.materials.Relaxed` past the wrinkling onset, as the static solver).

**Pressure.** -P V with V = (1/3) oint x . n dA; with the parametrisation's normal
x_theta x x_phi (pointing inward) its second variation, per the normalisation above, gives the
stiffness P int B(u, u) dtheta with the bilinear form

.. math::

    B(\\mathbf u, \\mathbf v) = \\mathbf u \\cdot (\\mathbf v_\\theta \\times \\mathbf x_{0,\\phi}
        + \\mathbf x_{0,\\theta} \\times \\mathbf v_\\phi)
    = U_r(-\\rho V_z' - \\eta'(V_r + n V_\\phi)) + U_\\phi(n \\rho' V_z - \\eta'(n V_r + V_\\phi))
      + U_z(\\rho V_r' + \\rho'(V_r + n V_\\phi)),

which is assembled as it stands: B(u, v) - B(v, u) = (rho (U_z V_r - U_r V_z))', a boundary
term that the essential conditions of either family remove, so the matrix is symmetric on
each family's space (a check of the tests).

**Compliant rim.** (k/2) <a - m>_+^2 per deformed area, m = |x_perp| = sqrt((rho + U_r)^2 +
U_phi^2) (amplitudes), J = |x_theta x x_phi| = rho s:

.. math::

    \\delta^2 \\left(G(m) J\\right) = (k H \\, U_r^2 - k g \\, U_\\phi^2 / \\rho) \\rho s
    - 2 k g \\, U_r \\, \\delta J + \\tfrac{k}{2} g^2 \\delta^2 J, \\qquad g = \\langle a - \\rho
    \\rangle_+,

    \\delta J = \\frac{\\rho (\\rho' U_r' + \\eta' U_z') + s^2 (U_r + n U_\\phi)}{s}, \\quad
    \\delta^2 J = \\frac{2 N_0 \\cdot N_2 + |N_{1\\perp}|^2}{\\rho s},

with N0 = x0_theta x x0_phi, N1 its first variation (its part in the tangent plane N1_perp)
and N2 = u_theta x u_phi; integrated with the static rim rule (split at the junction, or
nodal).

**Rigid rim.** U_r = 0 at the contact nodes (bilateral, the region fixed), and the
Lagrangian's term -sum_a mu_a delta^2 m_a = -sum_a mu_a U_phi,a^2 / rho_a with mu_a >= 0 the
nodal contact forces of the state (:meth:`fem_torus.fe.post.State.multipliers`); with it the
rigid rotation U_phi = rho is a zero mode.

**Load control.** Under volume control the symmetric n = 0 meridional-plane modes satisfy
dV[u] = 0 (V the static volume functional; other n and families have dV = 0 identically),
imposed by eliminating the unknown with the largest coefficient. Under gas control the
isothermal gas adds (P + P_a) / V_s (dV_s[u])^2 with V_s = V / (4 pi) (the static
normalisation of formulation.md's (P + P_a)/V (dV)^2 / (4 pi)).

**Families** on theta in [0, pi]: ``symmetric`` U_z = 0 at theta = 0, pi; ``antisymmetric``
U_r = U_phi = 0 there. The n = 0 torsion belongs to the family of its parity (U_phi even:
symmetric), and its eigenvalues are merged into that family's.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..results import MODE_FAMILIES, ModeSet

log = logging.getLogger(__name__)

__all__ = ["modes", "mode_matrices", "ModeMatrices", "quadrature_points", "QuadraturePoints",
           "node_map", "stress_moduli", "load_control", "N0_PARTS"]

#: below this relative difference of c1 = lam1^2 and c2 = lam2^2 the shear modulus of the
#: second variation takes its equal-stretch limit (error O(d^2) there, rounding eps / d above)
_EQUAL = 1e-5

#: the amplitude components in a node's unknowns (global index 3 node + component)
R, PHI, Z = 0, 1, 2

#: the amplitudes of each n = 0 part (the meridional plane and the torsion)
N0_PARTS = {"plane": (R, Z), "torsion": (PHI,)}


# -- the state's quadrature ---------------------------------------------------------------------
@dataclass
class QuadraturePoints:
    """Flattened quadrature points of a state: one entry per point (any element's rule).

    Attributes
    ----------
    elem : ndarray of int, (p,)
        Element of each point.
    w : ndarray, (p,)
        Weight (d theta).
    phi, dphi : ndarray, (p, a)
        Scalar shape functions and their theta-derivatives at the points.
    rho, drho, eta, deta : ndarray, (p,)
        The state's fields there.
    A : ndarray, (p,)
        1 + r cos theta (None for the rim's points, which need none).
    """

    elem: np.ndarray
    w: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    rho: np.ndarray
    drho: np.ndarray
    eta: np.ndarray
    deta: np.ndarray
    A: np.ndarray | None = None

    def values(self, node_of, U):
        """Amplitudes and their derivatives at the points: (3, 2, p) of a nodal vector
        ``U`` (3 N, node-major), [component, (value, derivative), point]."""
        loc = np.asarray(U, dtype=float).reshape(-1, 3)[node_of[self.elem]]  # (p, a, 3)
        val = np.einsum("pa,pac->cp", self.phi, loc)
        der = np.einsum("pa,pac->cp", self.dphi, loc)
        return np.stack([val, der], axis=1)


def _points(elems, phi, dphi, w, eta_loc, ys, A=None):
    p = phi.shape[0] * phi.shape[1]
    na = phi.shape[2]
    eta = np.einsum("eqa,ea->eq", phi, eta_loc[elems])
    return QuadraturePoints(
        elem=np.repeat(elems, phi.shape[1]), w=w.reshape(p), phi=phi.reshape(p, na),
        dphi=dphi.reshape(p, na), rho=ys[0].reshape(p), drho=ys[1].reshape(p),
        eta=eta.reshape(p), deta=ys[2].reshape(p), A=None if A is None else A.reshape(p))


def _join(parts):
    if len(parts) == 1:
        return parts[0]
    kw = {f: np.concatenate([getattr(q, f) for q in parts])
          for f in ("elem", "w", "phi", "dphi", "rho", "drho", "eta", "deta")}
    kw["A"] = None if parts[0].A is None else np.concatenate([q.A for q in parts])
    return QuadraturePoints(**kw)


def quadrature_points(problem, u):
    """The membrane's and the compliant rim's quadrature points of the unknowns ``u``.

    The static potential's rules (:class:`fem_torus.fe.assembly.Problem`): every element's
    Gauss rule, except the elements cut by a region boundary of the relaxed law, which take
    their split rule; the rim's rule of :meth:`~fem_torus.fe.assembly.Problem._rim_parts`.

    Returns
    -------
    (QuadraturePoints, QuadraturePoints or None)
        The membrane (and pressure, mass) points; the rim's (None without a compliant rim).
    """
    sp = problem.space
    y = sp.qp_values(u)  # (3, E, Q)
    _, eta_loc = sp.local(u)
    E = sp.n_elements
    keep = np.ones(E, dtype=bool)
    split = problem._wrinkle_parts(u, y)
    parts = []
    if split is not None:
        keep[split[0]] = False
    idx = np.flatnonzero(keep)
    parts.append(_points(idx, sp.phi[idx], sp.dphi[idx], sp.wq[idx], eta_loc, y[:, idx],
                         problem.A_q[idx]))
    if split is not None:
        elems, phi, dphi, w, ys, A = split
        parts.append(_points(elems, phi, dphi, w, eta_loc, ys, A))
    membrane = _join(parts)
    rim = None
    if problem.k is not None:
        rim_parts = [_points(e, phi, dphi, w, eta_loc, ys)
                     for e, phi, dphi, w, ys in problem._rim_parts(u, y)]
        if rim_parts:
            rim = _join(rim_parts)
    return membrane, rim


def node_map(space):
    """Scalar node (position order, 0 .. N - 1) of each element's local DOFs, (E, a), and N."""
    order = np.sort(space.rho_index)  # the rho unknowns in position order: one per node
    inv = np.full(space.n + 1, -1, dtype=int)
    inv[order] = np.arange(order.size)
    nodes = inv[space.e_rho]
    if np.any(nodes < 0):
        raise RuntimeError("unexpected DOF layout: a rho DOF without a node")
    return nodes, order.size


# -- the law's moduli ---------------------------------------------------------------------------
def stress_moduli(law, lam1, lam2):
    """First and second derivatives of W in c_i = lam_i^2 and the shear modulus of C.

    Returns
    -------
    Wc1, Wc2, Wc11, Wc12, Wc22, shear : ndarray
        ``shear`` = (W_c1 - W_c2) / (c1 - c2), its equal-stretch limit
        (W_c1c1 + W_c2c2) / 2 - W_c1c2 where |c1 - c2| < 1e-5 (c1 + c2) (module notes).
    """
    W1, W2, W11, W12, W22 = law.derivatives(lam1, lam2, 2)
    Wc1, Wc2 = W1 / (2.0 * lam1), W2 / (2.0 * lam2)
    Wc11 = (W11 - W1 / lam1) / (4.0 * lam1 * lam1)
    Wc22 = (W22 - W2 / lam2) / (4.0 * lam2 * lam2)
    Wc12 = W12 / (4.0 * lam1 * lam2)
    c1, c2 = lam1 * lam1, lam2 * lam2
    near = np.abs(c1 - c2) < _EQUAL * (c1 + c2)
    with np.errstate(divide="ignore", invalid="ignore"):
        quotient = (Wc1 - Wc2) / (c1 - c2)
    shear = np.where(near, 0.5 * (Wc11 + Wc22) - Wc12, quotient)
    return Wc1, Wc2, Wc11, Wc12, Wc22, shear


# -- the forms per point --------------------------------------------------------------------------
# a point's amplitudes y = (U_r, U_r', U_phi, U_phi', U_z, U_z'): index 2 c + (0 value, 1 derivative)
def _outer(a, b):
    """(p, 6, 6) of a_i b_j, symmetrised: y^T D y = (a . y)(b . y)."""
    o = a[:, :, None] * b[:, None, :]
    return 0.5 * (o + o.transpose(0, 2, 1))


def _membrane_form(q, r, law, n):
    """(p, 6, 6): the membrane's second-variation density times r A (module notes)."""
    rho, drho, deta, A = q.rho, q.drho, q.deta, q.A
    s = np.hypot(drho, deta)
    lam1, lam2 = s / r, rho / A
    Wc1, Wc2, Wc11, Wc12, Wc22, shear = stress_moduli(law, lam1, lam2)
    p = rho.size
    z = np.zeros(p)
    alpha = np.stack([z, 2.0 * drho / r**2, z, z, z, 2.0 * deta / r**2], axis=1)
    bfac = 2.0 * rho / A**2
    beta = np.stack([bfac, z, n * bfac, z, z, z], axis=1)
    rA = r * A
    gamma = np.stack([-n * drho, z, -drho, rho, -n * deta, z], axis=1) / rA[:, None]
    D = (Wc11[:, None, None] * _outer(alpha, alpha)
         + 2.0 * Wc12[:, None, None] * _outer(alpha, beta)
         + Wc22[:, None, None] * _outer(beta, beta)
         + 2.0 * shear[:, None, None] * _outer(gamma, gamma))
    g1 = 2.0 * Wc1 / r**2  # W_c1 delta^2 C11: |u_theta|^2
    for i in (1, 3, 5):
        D[:, i, i] += g1
    g2 = 2.0 * Wc2 / A**2  # W_c2 delta^2 C22: (n^2 + 1)(U_r^2 + U_phi^2) + 4 n U_r U_phi + n^2 U_z^2
    D[:, 0, 0] += (n * n + 1) * g2
    D[:, 2, 2] += (n * n + 1) * g2
    D[:, 0, 2] += 2 * n * g2
    D[:, 2, 0] += 2 * n * g2
    D[:, 4, 4] += n * n * g2
    return D * rA[:, None, None]


def _pressure_form(q, P, n):
    """(p, 6, 6): P B(u, v) per d theta, D[i, j] the coefficient of y_u[i] y_v[j] (not
    symmetric; module notes)."""
    rho, drho, deta = q.rho, q.drho, q.deta
    D = np.zeros((rho.size, 6, 6))
    D[:, 0, 5] = -rho
    D[:, 0, 0] = -deta
    D[:, 0, 2] = -n * deta
    D[:, 2, 0] = -n * deta
    D[:, 2, 2] = -deta
    D[:, 2, 4] = n * drho
    D[:, 4, 1] = rho
    D[:, 4, 0] = drho
    D[:, 4, 2] = n * drho
    return P * D


def _rim_form(q, k, bound, n):
    """(p, 6, 6): the compliant rim's second-variation density per d theta (module notes)."""
    rho, p_, e = q.rho, q.drho, q.deta
    s = np.hypot(p_, e)
    g = np.maximum(bound - rho, 0.0)
    H = np.where(bound - rho >= 0.0, 1.0, 0.0)  # the contact branch at the kink, as the static tangent
    npt = rho.size
    z = np.zeros(npt)
    one = np.ones(npt)
    D = np.zeros((npt, 6, 6))
    D[:, 0, 0] += k * H * rho * s
    D[:, 2, 2] += -k * g * s
    # -2 k g U_r delta J
    dJ = np.stack([s, rho * p_ / s, n * s, z, z, rho * e / s], axis=1)
    unit_r = np.stack([one, z, z, z, z, z], axis=1)
    D += (-2.0 * k * g)[:, None, None] * _outer(unit_r, dJ)
    # (k/2) g^2 delta^2 J
    c = 0.5 * k * g * g
    d2 = np.zeros((npt, 6, 6))

    def pair(i, j, coef):
        d2[:, i, j] += 0.5 * coef
        d2[:, j, i] += 0.5 * coef

    # 2 N0 . N2 / (rho s)
    pair(3, 4, 2.0 * n * e / s)
    pair(5, 0, 2.0 * e / s)
    pair(5, 2, 2.0 * n * e / s)
    pair(1, 0, 2.0 * p_ / s)
    pair(1, 2, 2.0 * n * p_ / s)
    pair(3, 0, 2.0 * n * p_ / s)
    pair(3, 2, 2.0 * p_ / s)
    # |N1_perp|^2 / (rho s): the meridional and the circumferential parts
    l1 = np.stack([z, e, z, z, z, -p_], axis=1)
    l2 = np.stack([-n * e, z, -e, z, n * p_, z], axis=1)
    d2 += (rho / s**3)[:, None, None] * _outer(l1, l1)
    d2 += (1.0 / (rho * s))[:, None, None] * _outer(l2, l2)
    return D + c[:, None, None] * d2


def _mass_form(q, r):
    D = np.zeros((q.rho.size, 6, 6))
    rA = r * q.A
    for i in (0, 2, 4):
        D[:, i, i] = rA
    return D


def _entries(q, D, node_of):
    """The element sums w G^T D G of the points ``q`` as matrix entries (rows, cols, values)
    in the node-major unknowns 3 node + component (G: local DOFs -> y; duplicates summed by
    whoever makes a matrix of them)."""
    F = np.stack([q.phi, q.dphi], axis=1)  # (p, 2, a)
    Dw = (D * q.w[:, None, None]).reshape(-1, 3, 2, 3, 2)
    loc = np.einsum("pckdl,pki,plj->pcidj", Dw, F, F, optimize=True)  # (p, 3, a, 3, a)
    nodes = node_of[q.elem]  # (p, a)
    gi = 3 * nodes[:, None, :] + np.arange(3)[None, :, None]  # (p, 3, a)
    rows = np.broadcast_to(gi[:, :, :, None, None], loc.shape).ravel()
    cols = np.broadcast_to(gi[:, None, None, :, :], loc.shape).ravel()
    return rows, cols, loc.ravel()


def _join_entries(*parts):
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


# -- the control --------------------------------------------------------------------------------
def load_control(control=None, P_ambient=None):
    """``(kind, P_ambient)`` of a control given as a string, a scene, its ``[load]`` table or
    a load parameter (:class:`fem_torus.scene.LoadParameter`); None is pressure control.

    Parameters
    ----------
    control : None, str, Scene, LoadSpec or LoadParameter
    P_ambient : float, optional
        The ambient pressure of gas control (overrides the one of ``control``).
    """
    kind, ambient = "pressure", None
    if control is None:
        pass
    elif isinstance(control, str):
        kind = control
    elif hasattr(control, "load"):  # a scene
        kind, ambient = control.load.control, control.load.ambient
    elif hasattr(control, "P_ambient") and hasattr(control, "kind"):  # a load parameter
        kind, ambient = control.kind, control.P_ambient
    elif hasattr(control, "control") and hasattr(control, "ambient"):  # a [load] table
        kind, ambient = control.control, control.ambient
    else:
        raise TypeError(f"cannot read a load control from {control!r}")
    if kind not in ("pressure", "volume", "gas"):
        raise ValueError(f"load control must be 'pressure', 'volume' or 'gas' (got {kind!r})")
    if P_ambient is not None:
        ambient = float(P_ambient)
    if kind == "gas" and ambient is None:
        from ..scene import P_AMBIENT

        ambient = P_AMBIENT
    return kind, (None if ambient is None else float(ambient))


# -- the matrices of one n -----------------------------------------------------------------------
@dataclass
class ModeMatrices:
    """K and M of one wavenumber and family on the unknowns left by its conditions (dense).

    Attributes
    ----------
    K, M : ndarray
        (m, m). K as assembled (its pressure part symmetric only to rounding on the family's
        space, module notes); M symmetric positive definite.
    basis : ndarray
        (3 N, m): the full nodal vector (node-major: U_r, U_phi, U_z per node) of the
        unknowns, v_full = basis @ v (columns of the identity, and under volume control one
        unknown eliminated).
    """

    K: np.ndarray
    M: np.ndarray
    basis: np.ndarray


@dataclass
class _Reduced:
    """One eigenproblem on the unknowns left by its conditions, as sparse entries."""

    free: np.ndarray  # the kept unknowns (full indices, ascending)
    K: tuple  # (rows, cols, values) in the kept numbering
    M: tuple
    c: np.ndarray | None  # the volume constraint c . v = 0 (volume control), else None
    gas: float = 0.0  # the gas's rank-one stiffness factor (gas control), else 0

    @property
    def size(self) -> int:
        return int(self.free.size)


def _dense(entries, m):
    r, c, v = entries
    return np.bincount(r * m + c, v, minlength=m * m).reshape(m, m)


class _StateForms:
    """A state's quadrature, mass and constraint data, and its stiffness entries per n."""

    def __init__(self, state, control=None, P_ambient=None):
        if hasattr(state, "solution") and not hasattr(state, "fe_problem"):  # a PathState
            state = state.solution
        if not hasattr(state, "fe_problem"):
            raise TypeError(f"modes need a converged FE state (fem_torus.fe.State), got {state!r}"
                            " (a state read from a folder has no solution)")
        self.state = state
        pb = state.fe_problem
        self.problem = pb
        self.u = state.fe_u
        self.P = float(state.P)
        self.r = pb.r
        self.law = pb.material
        sp = pb.space
        self.space = sp
        self.node_of, self.N = node_map(sp)
        self.quad, self.rim_quad = quadrature_points(pb, self.u)
        self.kind, self.ambient = load_control(control, P_ambient)
        contact = state.contact_set
        self.contact = None
        self.mu = None
        if contact is not None and np.any(contact):
            if sp.order not in (1, 2):
                raise ValueError("the rigid rim needs a Lagrange element (order 1 or 2)")
            self.contact = np.asarray(contact, dtype=bool)
            self.mu = np.asarray(state.multipliers(), dtype=float)
            self.rho_nodes = sp.point_values(self.u)[0]
        self.M = _entries(self.quad, _mass_form(self.quad, self.r), self.node_of)
        self._dV = None

    def stiffness(self, n: int) -> tuple:
        """The entries of K for wavenumber n (all 3 N unknowns)."""
        q = self.quad
        D = _membrane_form(q, self.r, self.law, n) + _pressure_form(q, self.P, n)
        parts = [_entries(q, D, self.node_of)]
        if self.rim_quad is not None:
            rq = self.rim_quad
            parts.append(_entries(rq, _rim_form(rq, self.problem.k, self.problem.bound, n),
                                  self.node_of))
        if self.mu is not None:
            i = 3 * np.flatnonzero(self.contact) + PHI
            parts.append((i, i, -self.mu[self.contact] / self.rho_nodes[self.contact]))
        return _join_entries(*parts)

    def volume_gradient(self) -> np.ndarray:
        """dV_s[u] = int (rho eta' U_r + rho^2 U_z' / 2) d theta as a nodal vector (3 N)."""
        if self._dV is None:
            q = self.quad
            nodes = self.node_of[q.elem]  # (p, a)
            m = 3 * self.N
            c = np.bincount((3 * nodes + R).ravel(), ((q.w * q.rho * q.deta)[:, None] * q.phi).ravel(),
                            minlength=m)
            c += np.bincount((3 * nodes + Z).ravel(), ((0.5 * q.w * q.rho**2)[:, None] * q.dphi).ravel(),
                             minlength=m)
            self._dV = c
        return self._dV

    def fixed(self, n: int, family: str, part: str | None) -> np.ndarray:
        """The unknowns removed by the conditions (a mask of 3 N)."""
        N = self.N
        drop = np.zeros((N, 3), dtype=bool)
        if n == 0:
            for c in (R, PHI, Z):
                drop[:, c] = c not in N0_PARTS[part]
        ends = [0, N - 1]
        if family == "symmetric":
            drop[ends, Z] = True
        elif family == "antisymmetric":
            drop[ends, R] = True
            drop[ends, PHI] = True
        if self.contact is not None:
            drop[self.contact, R] = True
        return drop.ravel()

    def reduced(self, n: int, family: str, part: str | None = None, K=None) -> _Reduced:
        """The eigenproblem of (n, family, part) on its kept unknowns (``K``: the entries of
        :meth:`stiffness`, when made already)."""
        if family not in (*MODE_FAMILIES, None):
            raise ValueError(f"family must be one of {MODE_FAMILIES} (got {family!r})")
        if n == 0 and part not in N0_PARTS:
            raise ValueError(f"n = 0 needs part 'plane' or 'torsion' (got {part!r})")
        K = self.stiffness(n) if K is None else K
        keep = ~self.fixed(n, family, part)
        free = np.flatnonzero(keep)
        new = np.full(keep.size, -1, dtype=int)
        new[free] = np.arange(free.size)

        def restrict(entries):
            r, c, v = entries
            r, c = new[r], new[c]
            sel = (r >= 0) & (c >= 0)
            return r[sel], c[sel], v[sel]

        c = None
        gas = 0.0
        if n == 0 and part == "plane" and family == "symmetric" and self.kind != "pressure":
            c = self.volume_gradient()[free]
            if self.kind == "gas":  # the rank-one stiffness gas c c^T
                Vs = self.state.volume() / (4.0 * math.pi)
                gas = (self.P + self.ambient) / Vs
        return _Reduced(free, restrict(K), restrict(self.M), c, gas)

    def dense(self, red: _Reduced) -> ModeMatrices:
        """Dense K, M of a reduced problem (the volume constraint eliminated, the gas's
        rank-one stiffness added)."""
        m = red.size
        K, M = _dense(red.K, m), _dense(red.M, m)
        basis = np.zeros((3 * self.N, m))
        basis[red.free, np.arange(m)] = 1.0
        if red.c is not None and red.gas:
            K = K + red.gas * np.outer(red.c, red.c)
        elif red.c is not None:  # dv = 0: the unknown with the largest coefficient eliminated
            c = red.c
            j = int(np.argmax(np.abs(c)))
            others = np.delete(np.arange(m), j)
            T = np.zeros((m, m - 1))
            T[others, np.arange(m - 1)] = 1.0
            T[j] = -c[others] / c[j]
            K, M, basis = T.T @ K @ T, T.T @ M @ T, basis @ T
        return ModeMatrices(K, M, basis)

    def lowest(self, red: _Reduced, count: int, method: str = "lanczos"):
        """The lowest ``count`` eigenvalues and their full nodal vectors (3 N, count)."""
        m = red.size - (1 if red.c is not None and not red.gas else 0)
        k = min(count, m)
        if k <= 0:
            return np.zeros(0), np.zeros((3 * self.N, 0))
        if method == "lanczos" and k < m - 1:
            found = _shift_invert(red, k)
            if found is not None:
                w, v = found
                full = np.zeros((3 * self.N, k))
                full[red.free] = v
                return w, full
            log.info("shift-invert Lanczos did not converge (%d unknowns): dense solve", m)
        elif method not in ("lanczos", "dense"):
            raise ValueError(f"method must be 'lanczos' or 'dense' (got {method!r})")
        mm = self.dense(red)
        K = 0.5 * (mm.K + mm.K.T)
        w, v = scipy.linalg.eigh(K, mm.M, subset_by_index=[0, k - 1], check_finite=False,
                                 driver="gvx")
        return w, mm.basis @ v


def _band(entries, m):
    """Upper LAPACK band storage of the symmetric part of a matrix's entries: ab[kd + i - j, j]
    = (A_ij + A_ji) / 2 for i <= j."""
    r, c, v = entries
    i, j = np.minimum(r, c), np.maximum(r, c)
    kd = int(np.max(j - i)) if j.size else 0
    wgt = np.where(r == c, 1.0, 0.5)
    ab = np.bincount((kd + i - j) * m + j, wgt * v, minlength=(kd + 1) * m).reshape(kd + 1, m)
    return ab, kd


#: the first shift of the shift-invert Lanczos (omega^2 of the paper's tori are O(1) and above)
_SIGMA0 = -1.0


def _shift_invert(red: _Reduced, k: int):
    """The k lowest eigenpairs by shift-invert Lanczos (ARPACK) on banded Cholesky factors.

    The shift sigma is lowered from -1 until K - sigma M is positive definite (its banded
    Cholesky factorisation exists), so that every eigenvalue lies above sigma and the k
    nearest to it are the k lowest. Under volume control each solve is the bordered one of
    the constraint (two solves with the same factor); under gas control the rank-one stiffness
    enters by the Sherman-Morrison formula. Returns None when ARPACK does not converge.
    """
    import scipy.sparse
    import scipy.sparse.linalg

    m = red.size
    Kb, kdk = _band(red.K, m)
    Mb, kdm = _band(red.M, m)
    kd = max(kdk, kdm)
    ab_K = np.zeros((kd + 1, m))
    ab_K[kd - kdk:] = Kb
    ab_M = np.zeros((kd + 1, m))
    ab_M[kd - kdm:] = Mb
    sigma = _SIGMA0
    factor = None
    for _ in range(40):
        try:
            factor = scipy.linalg.cholesky_banded(ab_K - sigma * ab_M, lower=False,
                                                  check_finite=False)
            break
        except np.linalg.LinAlgError:
            sigma = 4.0 * sigma
    if factor is None:
        return None
    c, gas = red.c, red.gas

    def solve(b):
        return scipy.linalg.cho_solve_banded((factor, False), b, check_finite=False)

    if c is not None:
        y = solve(c)
        cy = float(c @ y)
        if gas:  # (A + gas c c^T)^-1 b = x - y gas (c . x) / (1 + gas c . y)
            def op(b):
                x = solve(b)
                return x - y * (gas * float(c @ x) / (1.0 + gas * cy))
        else:  # the bordered solve: A x + c mu = b, c . x = 0
            def op(b):
                x = solve(b)
                return x - y * (float(c @ x) / cy)
    else:
        op = solve
    Ms = scipy.sparse.csr_matrix((red.M[2], (red.M[0], red.M[1])), shape=(m, m))
    Ks = scipy.sparse.csr_matrix((red.K[2], (red.K[0], red.K[1])), shape=(m, m))
    OPinv = scipy.sparse.linalg.LinearOperator((m, m), matvec=op, dtype=float)
    v0 = np.cos(np.arange(m) * 0.7) + 1.0  # a fixed start: the same modes on every run
    try:
        w, v = scipy.sparse.linalg.eigsh(Ks, k=k, M=Ms, sigma=sigma, OPinv=OPinv, which="LM",
                                         v0=v0, tol=0.0)
    except scipy.sparse.linalg.ArpackNoConvergence:
        return None
    order = np.argsort(w)
    return w[order], v[:, order]


def mode_matrices(state, n: int, family: str, part: str | None = None, *, control=None,
                  P_ambient=None) -> ModeMatrices:
    """Dense K and M of one wavenumber and family of an FE state (module notes).

    Parameters
    ----------
    state : fem_torus.fe.State or fem_torus.results.PathState
        A converged FE state (a path state's ``solution``).
    n : int
        Wavenumber.
    family : {"symmetric", "antisymmetric"} or None
        None: no conditions at theta = 0, pi (the bare half; a check of the symmetry that
        only the family's conditions give the pressure's form).
    part : {"plane", "torsion"}, optional
        For n = 0: the meridional-plane amplitudes (U_r, U_z) or the torsion U_phi.
    control, P_ambient
        The load control (:func:`load_control`).

    Returns
    -------
    ModeMatrices
    """
    forms = _StateForms(state, control, P_ambient)
    return forms.dense(forms.reduced(int(n), family, part if int(n) == 0 else None))


def _shapes(forms: _StateForms, vectors):
    """(count, 3, len(theta)) shapes at the space's output points, largest |u| = 1 (that
    entry positive)."""
    sp = forms.space
    U = vectors.T.reshape(vectors.shape[1], forms.N, 3)  # (count, node, comp)
    if sp.order in (1, 2):
        vals = U  # Lagrange: the output points are the nodes, in position order
    else:  # the FE fields at the output points of each element
        nodes = forms.node_of[sp.out_elem]  # (points, a)
        vals = np.einsum("ka,ckaj->ckj", sp.out_vals[sp.out_k], U[:, nodes, :])
    shapes = vals.transpose(0, 2, 1).copy()  # (count, 3, points)
    for s in shapes:
        flat = s.ravel()
        i = int(np.argmax(np.abs(flat)))
        if flat[i] != 0.0:
            s /= flat[i]
    return shapes


def modes(state, n=(0, 1, 2, 3), count: int = 6, *, control=None, P_ambient=None,
          method: str = "lanczos", threads: int | None = 1) -> list:
    """The lowest small-vibration modes of a converged FE state, per wavenumber and family.

    Parameters
    ----------
    state : fem_torus.fe.State or fem_torus.results.PathState
        A converged state of an FE path (free, compliant or rigid rim; taut or relaxed).
    n : int or sequence of int
        Circumferential wavenumbers.
    count : int
        Eigenvalues per (n, family), the lowest, zeros included.
    control : None, str, Scene, LoadSpec or LoadParameter
        The path's ``load.control`` ("pressure", "volume", "gas"; a scene gives its own and
        its ambient pressure). The FE state does not record it: pass the path's scene.
    P_ambient : float, optional
        The ambient pressure of gas control (default: the scene's, or the scene default).
    method : {"lanczos", "dense"}
        Shift-invert Lanczos on banded factors (default), or the dense
        :func:`scipy.linalg.eigh` (the check of the other).
    threads : int or None
        BLAS threads inside the call (``threadpoolctl``; None leaves the pools as they are).
        The matrices are small and banded: more threads only cost time, on a busy machine
        several times the call's own (the solvers' rule, :func:`fem_torus.app.solver_threads`).

    Returns
    -------
    list of fem_torus.results.ModeSet
        One per n (in the order given) and family (symmetric, then antisymmetric): omega^2
        ascending (units C1 / (rho_m R^2)), the shapes at the state's nodes.
    """
    from ..app import solver_threads  # (the thread pools found once, as for the paths)

    with solver_threads(threads):
        return _modes(state, n, count, control, P_ambient, method)


def _modes(state, n, count, control, P_ambient, method):
    t0 = time.perf_counter()
    forms = _StateForms(state, control, P_ambient)
    ns = [int(n)] if np.isscalar(n) else [int(v) for v in n]
    theta = forms.space.theta.copy()
    out = []
    for nn in ns:
        if nn < 0:
            raise ValueError(f"wavenumbers must be >= 0 (got {nn})")
        K = forms.stiffness(nn)
        for family in MODE_FAMILIES:
            parts = list(N0_PARTS) if nn == 0 else [None]
            found = [forms.lowest(forms.reduced(nn, family, part, K), count, method)
                     for part in parts]
            w = np.concatenate([f[0] for f in found])
            v = np.concatenate([f[1] for f in found], axis=1)
            order = np.argsort(w, kind="stable")[:count]
            out.append(ModeSet(n=nn, family=family, omega2=w[order], theta=theta,
                               shapes=_shapes(forms, v[:, order])))
    log.debug("modes of a state at P = %.6g: n = %s on %d nodes in %.3f s", forms.P, ns,
              forms.N, time.perf_counter() - t0)
    return out
