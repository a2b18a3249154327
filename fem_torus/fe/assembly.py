"""Assembly of the residual and tangent of the discrete potential on scikit-fem data.

:class:`MeridianSpace` takes the mesh, the element, the Gauss quadrature and the DOF map from
scikit-fem once (a vector Lagrange element ``ElementVector(ElementLineP1/P2, dim=2)`` for
(rho, eta); P3 uses scikit-fem's hierarchical ``ElementLinePp(3)``) and keeps them as plain
arrays. :class:`Problem` then evaluates the potential, its gradient (the residual) and its
Hessian (the tangent) with vectorised numpy: the three variables y = (rho, rho', eta') at
every quadrature point, the integrand derivatives of :mod:`.membrane`, :mod:`.pressure` and
:mod:`.contact` there, and the element sums scattered by ``numpy.bincount`` into a fixed
banded pattern (LAPACK band storage). There is no Python loop over elements or quadrature
points.

On the element's own Gauss rule the element sums are products with operators of the reference
element (:meth:`MeridianSpace._build_reference_operators`): y at all points is one matrix
product, the element vectors and matrices one product each of the weighted integrand
derivatives, and the scatter one ``bincount`` each; the element sizes enter through the
weights and shape-function derivatives on the space at assembly time, so that a copy of the
space on moved vertices (:func:`fem_torus.fe.junction.moved_space`) assembles with the same
operators. Elements cut at a rim junction or a wrinkling boundary add their own rules on top.

Unknowns are ordered by position along the meridian, (rho, eta) per DOF, so the tangent is a
band matrix; eta(0) = eta(pi) = 0 are removed from the unknowns.

Notes
-----
With phi_a the scalar shape functions and w_q the quadrature weights (times the element
Jacobian), the residual and tangent of Pi = sum_q w_q L(y_q) are

.. math::

    R^\\rho_a = \\sum_q w_q (L_{,\\rho} \\phi_a + L_{,\\rho'} \\phi_a'), \\quad
    R^\\eta_a = \\sum_q w_q L_{,\\eta'} \\phi_a',

    K^{\\rho\\rho}_{ab} = \\sum_q w_q (L_{,\\rho\\rho} \\phi_a \\phi_b
        + L_{,\\rho\\rho'} (\\phi_a \\phi_b' + \\phi_a' \\phi_b)
        + L_{,\\rho'\\rho'} \\phi_a' \\phi_b'), \\quad
    K^{\\rho\\eta}_{ab} = \\sum_q w_q (L_{,\\rho\\eta'} \\phi_a
        + L_{,\\rho'\\eta'} \\phi_a') \\phi_b', \\quad
    K^{\\eta\\eta}_{ab} = \\sum_q w_q L_{,\\eta'\\eta'} \\phi_a' \\phi_b' .

Gauss quadrature with ``order + 1`` points per element is used (exact for the pressure term).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
from skfem import CellBasis, ElementLineP1, ElementLineP2, ElementVector
from skfem.assembly import Dofs
from skfem.element import ElementLinePp
from skfem.quadrature import get_quadrature_line

from ..materials import as_material
from . import contact, membrane, pressure

__all__ = ["MeridianSpace", "Problem", "Evaluation"]


@functools.cache
def _gauss_line(intorder: int):
    """scikit-fem's Gauss rule of a line exact to degree ``intorder`` (computed once)."""
    X, W = get_quadrature_line(intorder)
    X.flags.writeable = False
    W.flags.writeable = False
    return X, W


def _scalar_element(order: int):
    if order == 1:
        return ElementLineP1()
    if order == 2:
        return ElementLineP2()
    if order == 3:
        return ElementLinePp(3)
    raise ValueError(f"element order must be 1, 2 or 3 (got {order})")


class MeridianSpace:
    """The FE space of (rho, eta) on a meridian mesh, as arrays taken from scikit-fem.

    Parameters
    ----------
    mesh : skfem.MeshLine
        Sorted vertices from theta = 0 to theta = pi (see :mod:`.mesh`).
    order : {1, 2, 3}
        Polynomial order.

    Attributes
    ----------
    n : int
        Number of unknowns (rho and eta at every DOF, without eta(0), eta(pi)).
    phi, dphi : ndarray, shape (E, Q, a)
        Shape functions and their theta-derivatives at the quadrature points.
    wq, theta_q : ndarray, shape (E, Q)
        Quadrature weights (with Jacobian) and points.
    e_rho, e_eta : ndarray, shape (E, a)
        Unknown index of each local DOF (a fixed eta maps to ``n``, an always-zero slot).
    theta : ndarray
        The output points (vertices and, for order > 1, the order - 1 equally spaced interior
        points of each element; for Lagrange elements these are the nodes), sorted.
    """

    def __init__(self, mesh, order: int):
        self.mesh = mesh
        self.order = int(order)
        self._build_quadrature()
        self._build_geometry()
        self._build_reference_basis()
        self._build_dof_maps()
        self._build_output_points()
        self._interior_stencils()
        self._build_mass()
        self._build_band_pattern()
        self._build_reference_operators()

    @functools.cached_property
    def vbasis(self):
        """The scikit-fem basis of the vector element (rho, eta) on the mesh (made on demand;
        its DOF layout is the one of :attr:`e_rho`, :attr:`e_eta`, checked at construction)."""
        return CellBasis(self.mesh, ElementVector(_scalar_element(self.order), dim=2),
                         quadrature=tuple(a.copy() for a in _gauss_line(self._intorder)))

    # -- builders (called once, in this order, by __init__) ---------------------------------------
    def _build_quadrature(self):
        """scikit-fem bases; shape functions, weights and points of the Gauss rules."""
        elem = _scalar_element(self.order)
        nq = self.order + 1
        intorder = 2 * nq - 1
        self._intorder = intorder
        sbasis = CellBasis(self.mesh, elem, quadrature=tuple(a.copy() for a in _gauss_line(intorder)),
                           disable_doflocs=self.order == 3)
        self.sbasis = sbasis
        na = sbasis.Nbfun
        self.na = na
        self.phi = np.stack([np.asarray(sbasis.basis[a][0]) for a in range(na)], axis=-1)
        self.dphi = np.stack([sbasis.basis[a][0].grad[0] for a in range(na)], axis=-1)
        self.wq = np.asarray(sbasis.dx)
        self.theta_q = np.asarray(sbasis.global_coordinates())[0]
        self.xg, self.wg = sbasis.X[0].copy(), sbasis.W.copy()
        # a richer Gauss rule for the sub-intervals of elements cut at the rim junction: the
        # rim integrand there is a degree-3p polynomial times s, integrated almost exactly, so
        # that the split point's dependence on u does not show in the residual
        xs, ws = _gauss_line(2 * (self.order + 3) - 1)
        self.xs, self.ws = xs[0].copy(), ws.copy()
        # closed Newton-Cotes weights on the p+1 equally spaced nodes of [0, 1]
        # (trapezoid, Simpson, Simpson 3/8) for the nodal rim rule
        self.nc_weights = {1: np.array([1.0, 1.0]) / 2.0, 2: np.array([1.0, 4.0, 1.0]) / 6.0,
                           3: np.array([1.0, 3.0, 3.0, 1.0]) / 8.0}[self.order]
        self.n_elements = self.mesh.t.shape[1]

    def _build_geometry(self):
        """Element ends x0, x1 and lengths h (vertices sorted along the meridian)."""
        x = self.mesh.p[0]
        t = np.sort(self.mesh.t, axis=0)
        self.x0, self.x1 = x[t[0]], x[t[1]]
        self.h = self.x1 - self.x0
        if np.any(self.h <= 0):
            raise ValueError("mesh elements must have positive length")

    def _build_reference_basis(self):
        """The local basis as polynomials in xi in [0, 1], and its values at the output points."""
        # from skfem; a fresh element instance, since ElementLinePp caches its values by
        # array shape
        p = self.order
        xi = np.linspace(0.0, 1.0, p + 1)
        ref = _scalar_element(self.order)
        lb = [ref.lbasis(xi[None, :], a) for a in range(self.na)]
        vals = np.stack([v for v, _ in lb])  # (a, p+1)
        vander = np.vander(xi, p + 1, increasing=True)  # (p+1, p+1)
        self.poly = np.linalg.solve(vander, vals.T).T  # (a, p+1): phi_a = sum_k poly[a,k] xi^k
        # orientation: the reference coordinate runs from x0 to x1 for every element
        ref_x = self.x0[:, None] + self.h[:, None] * self.xg[None, :]
        if not np.allclose(ref_x, self.theta_q, atol=1e-12 * math.pi):
            raise ValueError("unexpected element orientation in the mesh")
        self.out_vals = vals.T  # (p+1, a): shape functions at the output points of an element
        self.out_dvals = np.stack([d[0] for _, d in lb]).T

    def _build_dof_maps(self):
        """Unknown numbering along the meridian: e_rho, e_eta, rho_index, n."""
        p, na = self.order, self.na
        sdofs = self.sbasis.element_dofs  # (a, E)
        n_s = self.sbasis.N
        pos = np.empty(n_s)
        pos[sdofs[0]] = self.x0
        pos[sdofs[1]] = self.x1
        for j in range(2, na):  # interior DOFs: ordered inside their element (loop over <= 2)
            pos[sdofs[j]] = self.x0 + self.h * (j - 1) / p
        rank = np.empty(n_s, dtype=int)
        rank[np.argsort(pos, kind="stable")] = np.arange(n_s)
        first, last = int(np.argmin(pos)), int(np.argmax(pos))
        # full index 2*rank + comp; remove eta at the first and last position
        full_to_free = np.full(2 * n_s, -1, dtype=int)
        keep = np.ones(2 * n_s, dtype=bool)
        keep[2 * rank[first] + 1] = False
        keep[2 * rank[last] + 1] = False
        full_to_free[keep] = np.arange(int(keep.sum()))
        self.n = int(keep.sum())
        full_to_free[~keep] = self.n
        self.e_rho = full_to_free[2 * rank[sdofs]].T.copy()  # (E, a)
        self.e_eta = full_to_free[2 * rank[sdofs] + 1].T.copy()
        self.rho_index = full_to_free[2 * rank]  # per scalar DOF
        self.scalar_pos = pos
        # the vector DOF map of skfem agrees with this one (rho = u^1, eta = u^2)
        vd = Dofs(self.mesh, ElementVector(_scalar_element(self.order), dim=2)).element_dofs
        if not (np.array_equal(vd[0::2] // 2, sdofs) and np.all(vd[1::2] == vd[0::2] + 1)):
            raise RuntimeError("unexpected DOF layout of ElementVector")

    def _build_output_points(self):
        """Output points: per element the p+1 equally spaced points, shared vertices once."""
        p, E = self.order, self.n_elements
        xi = np.linspace(0.0, 1.0, p + 1)
        self.theta = np.concatenate([(self.x0[:, None] + self.h[:, None] * xi[None, :-1]).ravel(),
                                     [self.x1[-1]]])
        self.out_elem = np.concatenate([np.repeat(np.arange(E), p), [E - 1]])
        self.out_k = np.concatenate([np.tile(np.arange(p), E), [p]])
        self.is_vertex = self.out_k % p == 0 if p > 1 else np.ones(self.theta.size, bool)
        self.vertex_points = np.flatnonzero(self.is_vertex)

    def _build_mass(self):
        """Arc-length / residual scaling: the integral of |phi_a| per unknown."""
        absint = np.abs(self.phi) * self.wq[:, :, None]
        m = np.bincount(self.e_rho.ravel(), absint.sum(1).ravel(), minlength=self.n + 1)
        m += np.bincount(self.e_eta.ravel(), absint.sum(1).ravel(), minlength=self.n + 1)
        self.mass = m[: self.n]

    def _build_band_pattern(self):
        """Banded pattern of the tangent (LAPACK gbtrf storage) and each entry's slot."""
        E, na = self.n_elements, self.na
        gl = np.concatenate([self.e_rho, self.e_eta], axis=1)  # (E, 2a)
        rows = np.broadcast_to(gl[:, :, None], (E, 2 * na, 2 * na))
        cols = np.broadcast_to(gl[:, None, :], (E, 2 * na, 2 * na))
        valid = (rows < self.n) & (cols < self.n)
        bw = int(np.max(np.abs(rows - cols)[valid]))
        self.kl = self.ku = bw
        self.band_rows = 2 * bw + bw + 1  # LAPACK gbtrf storage: 2 kl + ku + 1 rows
        flat = (2 * bw + rows - cols) * self.n + cols
        self.dump = self.band_rows * self.n
        self.band_index = np.where(valid, flat, self.dump)  # (E, 2a, 2a)

    def _build_reference_operators(self):
        """The element operators of the assembly's fast path, from the reference element only.

        With the reference shape functions N_a(xi_q), N_a'(xi_q) at the Gauss points (in xi,
        the derivative per unit xi) and the local unknowns d = (rho_0..rho_{a-1},
        eta_0..eta_{a-1}) of an element, y = (rho, rho', eta') at its point q is
        y_{kq} = c_k (B d)_{kq}, with the rows B_{0q} = (N, 0), B_{1q} = (N', 0),
        B_{2q} = (0, N') and the element's scales c = (1, j, j), j = dxi/dtheta = 1 / h. The
        element vectors and matrices are then

        .. math::

            R_i = \\sum_{kq} (w_q c_k g_{kq}) B_{kq,i}, \\qquad
            K_{ij} = \\sum_{mq} (w_q c_k c_l H_{mq}) \\,
                (B_{kq,i} B_{lq,j} + [k \\ne l] B_{lq,i} B_{kq,j}),

        m running over the pairs (k, l) of :data:`~fem_torus.fe.membrane.HESS_INDEX`. With
        the point values of all elements as columns -- arrays (3 Q, E) and (6 Q, E), the
        layout (component, point, element) of the fast path -- each is one matrix product,
        with ``ref_B`` (3Q, 2a) and ``ref_K`` (6Q, (2a)^2), which depend on neither the element
        sizes nor u. The sizes enter at assembly time through the weights and derivatives on
        the space (:meth:`affine_scales`), so a copy of the space with moved vertices (new
        ``wq``, ``dphi``) assembles correctly with the same operators.
        """
        na, Q, E = self.na, self.xg.size, self.n_elements
        k = np.arange(self.order + 1)
        pw = self.xg[:, None] ** k
        dpw = np.zeros_like(pw)
        dpw[:, 1:] = k[1:] * self.xg[:, None] ** k[:-1]
        self.ref_phi = pw @ self.poly.T  # (Q, a)
        self.ref_dphi = dpw @ self.poly.T  # (Q, a), d/dxi
        B = np.zeros((3, Q, 2 * na))
        B[0, :, :na] = self.ref_phi
        B[1, :, :na] = self.ref_dphi
        B[2, :, na:] = self.ref_dphi
        self.ref_B = B.reshape(3 * Q, 2 * na)
        Kr = np.empty((6, Q, 2 * na, 2 * na))
        for m, (kk, ll) in enumerate(membrane.HESS_INDEX):
            Kr[m] = B[kk][:, :, None] * B[ll][:, None, :]
            if kk != ll:
                Kr[m] += B[ll][:, :, None] * B[kk][:, None, :]
        self.ref_K = Kr.reshape(6 * Q, (2 * na) ** 2)
        self._ref_BT = np.ascontiguousarray(self.ref_B.T)
        self._ref_KT = np.ascontiguousarray(self.ref_K.T)
        loc = np.concatenate([self.e_rho, self.e_eta], axis=1)  # (E, 2a)
        self._loc_T = np.ascontiguousarray(loc.T)  # (2a, E): the local unknowns as columns
        # R and R_P in one bincount of the (2a, 2, E) local vectors: R_P's slots follow R's
        self._vector_index = np.stack([loc.T, loc.T + self.n + 1], axis=1).ravel()
        self._band_index_T = self.band_index.reshape(E, -1).T.ravel()  # ((2a)^2, E) order
        self._out_VdV = np.concatenate([self.out_vals, self.out_dvals])  # (2 (p + 1), a)
        self._phi_ref_array = self.phi
        self._affine = None

    def affine_scales(self):
        """Per-point scales of the fast path in (component, point, element) layout, or None.

        ``(c1, c2, j)``: ``w_q c_k`` (3, Q, E), ``w_q c_k c_l`` (6, Q, E) in
        :data:`~fem_torus.fe.membrane.HESS_INDEX` order, and j (E,) (see
        :meth:`_build_reference_operators`), from the arrays ``wq`` and ``dphi`` now on the
        space: j_e = dphi_e / N', checked to hold at every point (to 1e-12 of the largest).
        They are remade whenever ``wq``, ``dphi`` or ``phi`` is another array (a moved copy of
        the space, :func:`fem_torus.fe.junction.moved_space`, replaces them); None when the
        arrays are not the reference element's images (the assembly then takes the general
        path).
        """
        c = self._affine
        if c is not None and c[0] is self.wq and c[1] is self.dphi and c[2] is self.phi:
            return c[3]
        scales = None
        phi_ok = self.phi is self._phi_ref_array or (
            self.phi.shape == (self.n_elements, *self.ref_phi.shape)
            and np.allclose(self.phi, self.ref_phi, rtol=0.0, atol=1e-13))
        ref = self.ref_dphi
        if phi_ok and self.dphi.shape == (self.n_elements, *ref.shape):
            q, a = np.unravel_index(int(np.argmax(np.abs(ref))), ref.shape)
            j = self.dphi[:, q, a] / ref[q, a]
            tol = 1e-12 * np.abs(self.dphi).max()
            if np.all(np.isfinite(j)) and np.allclose(self.dphi, j[:, None, None] * ref,
                                                      rtol=0.0, atol=tol):
                w = self.wq.T[None]  # (1, Q, E)
                wj = w * j
                wjj = wj * j
                c1 = np.concatenate([w, wj, wj])
                c2 = np.concatenate([w, wj, wj, wjj, wjj, wjj])
                scales = (c1, c2, j)
        self._affine = (self.wq, self.dphi, self.phi, scales)
        return scales

    def _interior_stencils(self, split: int | None = None):
        """Lagrange weights of the interior output points on the nearest vertices.

        Recovered fields (lam1) are interpolated from the vertices with degree 5 when the mesh
        has enough vertices. With ``split`` (a vertex number: the rigid rim's junction, where
        the second derivative of the fields jumps) no stencil reaches across that vertex.
        """
        vtheta = self.theta[self.vertex_points]
        nv = vtheta.size
        inner = np.flatnonzero(~self.is_vertex)
        m = min(6, nv)
        e_in = self.out_elem[inner]
        lo = np.zeros_like(e_in)
        hi = np.full_like(e_in, nv)
        if split is not None and 0 < split < nv - 1:
            left = e_in < split
            hi = np.where(left, split + 1, nv)
            lo = np.where(left, 0, split)
        width = np.minimum(m, hi - lo)
        first = np.clip(e_in - (width // 2 - 1), lo, hi - width)
        self.interior_points = inner
        self.interior_stencil = first[:, None] + np.minimum(np.arange(m)[None, :],
                                                            width[:, None] - 1)
        xs = vtheta[self.interior_stencil]  # (Ni, m)
        xt = self.theta[inner][:, None]
        wts = np.ones_like(xs)
        used = np.arange(m)[None, :] < width[:, None]
        for j in range(m):  # Lagrange basis products over the (<= 6) stencil points
            others = np.delete(np.arange(m), j)
            both = used[:, others] & used[:, [j]]
            den = np.where(both, xs[:, [j]] - xs[:, others], 1.0)
            num = np.where(used[:, others], xt - xs[:, others], 1.0)
            wts[:, j] = np.where(used[:, j], np.prod(num / den, axis=1), 0.0)
        self.interior_weights = wts

    # -- fields -------------------------------------------------------------------------------
    def local(self, u):
        """Local (rho, eta) DOF values per element, shape (E, a) each."""
        ue = np.append(u, 0.0)
        return ue[self.e_rho], ue[self.e_eta]

    def qp_values(self, u):
        """y = (rho, rho', eta') at the quadrature points, shape (3, E, Q)."""
        y = self.qp_values_by_point(u)
        if y is None:
            rl, el = self.local(u)
            return self._y(self.phi, self.dphi, rl, el)
        return np.ascontiguousarray(y.transpose(0, 2, 1))

    def _extended(self, u):
        """The unknowns with the always-zero slot ``n`` appended (for the DOF maps)."""
        ue = np.empty(self.n + 1)
        ue[: self.n] = u
        ue[self.n] = 0.0
        return ue

    def qp_values_by_point(self, u):
        """y at the quadrature points in the fast path's layout (3, Q, E), or None.

        ``y_{kq} = c_k (B d)_{kq}`` for all elements at once (:meth:`_build_reference_operators`):
        one product of ``ref_B`` with the local unknowns as columns, the derivative rows scaled
        by j = 1 / h. None when the space's arrays are not the reference element's images
        (:meth:`affine_scales`).
        """
        scales = self.affine_scales()
        if scales is None:
            return None
        y = (self.ref_B @ self._extended(u)[self._loc_T]).reshape(3, self.xg.size, self.n_elements)
        y[1:] *= scales[2]
        return y

    @staticmethod
    def _y(phi, dphi, rl, el):
        rho = np.matmul(phi, rl[:, :, None])[..., 0]
        drho = np.matmul(dphi, rl[:, :, None])[..., 0]
        deta = np.matmul(dphi, el[:, :, None])[..., 0]
        return np.stack([rho, drho, deta])

    def element_values(self, u, elems, phi=None, dphi=None):
        """y = (rho, rho', eta') on the elements ``elems``.

        Parameters
        ----------
        u : ndarray
            The unknowns.
        elems : ndarray of int
            The elements, shape (n,).
        phi, dphi : ndarray, optional
            Shape functions and their theta-derivatives at the points of each element, shape
            (n, Q, a), e.g. from :meth:`sub_quadrature`; by default the element's own Gauss
            points.

        Returns
        -------
        ndarray
            Shape (3, n, Q).
        """
        if phi is None:  # the values of qp_values, to the bit
            return self.qp_values(u)[:, elems]
        rl, el = self.local(u)
        return self._y(phi, dphi, rl[elems], el[elems])

    def point_values(self, u):
        """(rho, eta, rho', eta') at the output points :attr:`theta`."""
        if self.out_k.size == self.n_elements * self.order + 1:
            # every element's points 0..p-1 in turn, then the last vertex: products with the
            # shape functions at the p + 1 points of an element, derivatives over the h on
            # the space
            p, E = self.order, self.n_elements
            X = self._out_VdV @ self._extended(u)[self._loc_T].reshape(2, self.na, E)
            X[:, p + 1:] /= self.h  # (2, 2 (p + 1), E): rho, eta; values, then derivatives
            out = np.empty((2, 2, E * p + 1))  # (value or derivative, rho or eta, point)
            out[0, :, :-1] = X[:, :p].transpose(0, 2, 1).reshape(2, E * p)
            out[1, :, :-1] = X[:, p + 1: 2 * p + 1].transpose(0, 2, 1).reshape(2, E * p)
            out[0, :, -1] = X[:, p, -1]  # the values at x1 of the last element
            out[1, :, -1] = X[:, 2 * p + 1, -1]
            return out[0, 0], out[0, 1], out[1, 0], out[1, 1]
        rl, el = self.local(u)
        V = self.out_vals[self.out_k]  # (Npts, a)
        dV = self.out_dvals[self.out_k] / self.h[self.out_elem, None]
        rloc, eloc = rl[self.out_elem], el[self.out_elem]
        return ((V * rloc).sum(1), (V * eloc).sum(1), (dV * rloc).sum(1), (dV * eloc).sum(1))

    def interpolate(self, rho_fun, eta_fun):
        """Unknown vector interpolating rho(theta), eta(theta) at the output points."""
        p = self.order
        xi = np.linspace(0.0, 1.0, p + 1)
        th = self.x0[:, None] + self.h[:, None] * xi[None, :]  # (E, p+1)
        inv = np.linalg.inv(self.out_vals)  # (a, p+1)
        u = np.zeros(self.n + 1)
        for fun, idx in ((rho_fun, self.e_rho), (eta_fun, self.e_eta)):
            loc = fun(th) @ inv.T  # (E, a)
            u[idx] = loc
        u[self.n] = 0.0
        return u[: self.n]

    def interpolate_from(self, space, u):
        """Unknown vector on this space interpolating the FE fields ``u`` of another space."""
        def field(k):
            def f(t):
                return space.eval_at(u, np.ravel(t))[k].reshape(np.shape(t))
            return f

        return self.interpolate(field(0), field(1))

    def eval_at(self, u, theta):
        """rho, eta, rho', eta' of the FE fields at arbitrary points ``theta`` in [0, pi]."""
        theta = np.asarray(theta, dtype=float)
        e = np.clip(np.searchsorted(self.x1, theta, side="left"), 0, self.n_elements - 1)
        xi = (theta - self.x0[e]) / self.h[e]
        powers = xi[:, None] ** np.arange(self.order + 1)
        dpowers = np.zeros_like(powers)
        dpowers[:, 1:] = np.arange(1, self.order + 1) * xi[:, None] ** np.arange(self.order)
        V = powers @ self.poly.T
        dV = dpowers @ self.poly.T / self.h[e, None]
        rl, el = self.local(u)
        return ((V * rl[e]).sum(1), (V * el[e]).sum(1), (dV * rl[e]).sum(1), (dV * el[e]).sum(1))

    def sub_quadrature(self, elems, breaks, rich=False):
        """Gauss rules on the sub-intervals ``breaks`` (n, m+1) of the reference elements.

        ``rich`` uses the (order + 3)-point rule instead of the element's own.

        Returns phi, dphi (n, m Q, a), weights and points (n, m Q) for the elements ``elems``.
        """
        a, b = breaks[:, :-1], breaks[:, 1:]  # (n, m)
        xg, wg = (self.xs, self.ws) if rich else (self.xg, self.wg)
        xi = a[:, :, None] + (b - a)[:, :, None] * xg[None, None, :]  # (n, m, Q)
        w = (b - a)[:, :, None] * wg[None, None, :] * self.h[elems, None, None]
        n = elems.size
        xi = xi.reshape(n, -1)
        w = w.reshape(n, -1)
        k = np.arange(self.order + 1)
        powers = xi[..., None] ** k
        dpowers = np.zeros_like(powers)
        dpowers[..., 1:] = k[1:] * xi[..., None] ** k[:-1]
        phi = powers @ self.poly.T
        dphi = dpowers @ self.poly.T / self.h[elems, None, None]
        theta = self.x0[elems, None] + self.h[elems, None] * xi
        return phi, dphi, w, theta


class Evaluation:
    """Residual, its P-derivative and (optionally) the banded tangent at one (u, P)."""

    __slots__ = ("R", "R_P", "band", "energy", "valid")

    def __init__(self, R, R_P, band, energy=None, valid=True):
        self.R, self.R_P, self.band, self.energy = R, R_P, band, energy
        self.valid = valid  # rho > 0, s > 0 (and inside a limit of the law) at every quadrature point

    def usable(self) -> bool:
        """A valid point whose residual (and tangent, when assembled) is finite: a point a
        Newton step may start from."""
        # (a sum is finite only where every term is: a NaN or an infinity carries through,
        # and finite terms overflow only beyond 1e308, a point no step may start from either)
        return bool(self.valid and math.isfinite(float(np.sum(self.R)))
                    and (self.band is None or math.isfinite(float(np.sum(self.band)))))


class Problem:
    """The discrete potential of one scene on one space: membrane, pressure, compliant rim.

    Parameters
    ----------
    space : MeridianSpace
    r : float
        Section radius.
    material : Material or float
        The membrane law (:mod:`fem_torus.materials`; a float is the Mooney-Rivlin C2).
    k : float or None
        Compliant-rim stiffness (None: no compliant rim; the rigid rim is a constraint handled
        by the path driver, :mod:`fem_torus.fe.rims`).
    rim_rule : {"split", "nodal"}
        Quadrature of the compliant rim term.
    bound : float, optional
        The rim radius a (``rim.radius``; default 1 - r).
    """

    def __init__(self, space: MeridianSpace, r: float, material, k: float | None = None,
                 rim_rule: str = "split", bound: float | None = None):
        self.space = space
        self.r, self.k = float(r), (None if k is None else float(k))
        self.material = as_material(material)
        if rim_rule not in ("split", "nodal"):
            raise ValueError(f"rim_rule must be 'split' or 'nodal' (got {rim_rule!r})")
        self.rim_rule = rim_rule
        self.A_q = 1.0 + self.r * np.cos(space.theta_q)
        self.bound = 1.0 - self.r if bound is None else float(bound)  # the rim radius a
        self.n = space.n
        self.rim = None  # the rim item that assembles on this problem (fem_torus.fe.rims)
        self._A_t = None  # A_q in the fast path's (point, element) layout, made on first use
        self.timer = 0.0  # seconds spent in evaluate() (for the benchmark)
        self.calls = 0

    def like(self, *, space=None, k=..., rim_rule=None, material=None) -> Problem:
        """A problem of the same torus, law and rim radius with other parts (``k=None``: no
        compliant rim term; ``material``: another law)."""
        return Problem(self.space if space is None else space, self.r,
                       self.material if material is None else material,
                       self.k if k is ... else k, rim_rule=rim_rule or self.rim_rule,
                       bound=self.bound)

    # -- states ---------------------------------------------------------------------------------
    def undeformed(self):
        """Unknowns of the undeformed meridian rho0 = 1 + r cos(theta), eta0 = r sin(theta)."""
        r = self.r
        return self.space.interpolate(lambda t: 1.0 + r * np.cos(t), lambda t: r * np.sin(t))

    def stretches(self, y):
        """The principal stretches ``(lam1, lam2) = (s / r, rho / A)`` at the quadrature points
        of ``y = (rho, rho', eta')`` (as from :meth:`MeridianSpace.qp_values`)."""
        return np.hypot(y[1], y[2]) / self.r, y[0] / self.A_q

    # -- integrand --------------------------------------------------------------------------------
    def _density(self, y, A, P, order):
        out = membrane.density(y, A, self.r, self.material, order)
        pr = pressure.density(y, P, order)
        return [a + b for a, b in zip(out, pr, strict=True)]

    def _rim_parts(self, u, y, elements=None):
        """Quadrature sets for the rim term: plain elements and elements cut at the junction.

        Candidates are the elements with rho < 1 - r at a node or a quadrature point; those
        whose polynomial rho_h - (1 - r) has real roots inside are split at every root. Roots
        enter and leave through the element ends or appear as double roots, so the split
        rule, and with it the residual, changes continuously with u. ``elements`` (sorted)
        restricts the candidates to these.
        """
        sp = self.space
        rl, el = sp.local(u)
        if elements is None:
            vals = rl @ sp.out_vals.T  # rho at the p+1 output points of each element
            cand = np.flatnonzero((vals <= self.bound).any(1) | (y[0] <= self.bound).any(1))
            vals = vals[cand]
        else:  # (only these elements' values)
            elements = np.asarray(elements)
            vals = rl[elements] @ sp.out_vals.T
            under = (vals <= self.bound).any(1) | (y[0][elements] <= self.bound).any(1)
            cand, vals = elements[under], vals[under]
        parts = []
        if cand.size == 0:
            return parts
        if self.rim_rule == "nodal":
            # closed Newton-Cotes rule on the element's nodes: the gap is sampled at the
            # nodes only, like the rigid rim's constraint (its k -> infinity limit)
            V, dV = sp.out_vals, sp.out_dvals / sp.h[cand, None, None]  # (p+1, a), (n, p+1, a)
            phi = np.broadcast_to(V, (cand.size, *V.shape))
            w = sp.nc_weights[None, :] * sp.h[cand, None]
            ys = sp._y(phi, dV, rl[cand], el[cand])
            parts.append((cand, phi, dV, w, ys))
            return parts
        # an element below the rim at all its nodes has no root inside unless rho_h bulges
        # above a between them (P2: a concave parabola whose vertex is above a); only the
        # others are root-found
        below = (vals < self.bound).all(1)
        if sp.order == 2:
            c = (rl[cand] @ sp.poly)  # increasing powers: c0 + c1 xi + c2 xi^2
            c2 = c[:, 2]
            xi = np.where(c2 < 0.0, -c[:, 1] / np.where(c2 < 0.0, 2.0 * c2, 1.0), -1.0)
            top = c[:, 0] + c[:, 1] * xi + c2 * xi**2
            below &= ~((xi > 0.0) & (xi < 1.0) & (top >= self.bound))
        elif sp.order != 1:
            below[:] = False  # P3: root-found
        has_root = np.zeros(cand.size, dtype=bool)
        breaks = None
        maybe = np.flatnonzero(~below)
        if maybe.size:
            breaks = self._junction_breaks(rl[cand[maybe]])
            has_root[maybe] = ((breaks > 0.0) & (breaks < 1.0)).any(1)
            breaks = breaks[has_root[maybe]]
        plain, cut = cand[~has_root], cand[has_root]
        if plain.size:
            parts.append((plain, sp.phi[plain], sp.dphi[plain], sp.wq[plain], y[:, plain]))
        if cut.size:
            phi, dphi, w, _ = sp.sub_quadrature(cut, breaks, rich=True)
            ys = sp._y(phi, dphi, rl[cut], el[cut])
            parts.append((cut, phi, dphi, w, ys))
        return parts

    def _wrinkle_parts(self, u, y):
        """Relaxed energy: the elements holding a region boundary, with their split rule.

        Returns None for a taut-membrane law or when no element is cut; else ``(elems, phi,
        dphi, w, ys, A)``: the Gauss rule of :meth:`MeridianSpace.sub_quadrature` (rich) on the
        pieces between the boundaries. The relaxed integrand is C^1 with a kink in its second
        derivative at a boundary (:mod:`fem_torus.materials.relaxed`): the element's own rule
        across it would lose the order, as would the rim's penalty at the contact junction.
        A boundary is where the region code changes between two of the element's sample
        points (its nodes and quadrature points, in order); it is the root between them,
        by bisection, of the condition of that boundary on the element's polynomials
        (lam2 sqrt(lam1) = 1 between taut and wrinkled along the meridian, lam1 sqrt(lam2) = 1
        around it, lam1 = 1 or lam2 = 1 at a slack region). The gradient of the integrand is
        continuous at a boundary, so its motion with u adds nothing to the residual or the
        Newton matrix.
        """
        if not getattr(self.material, "relaxed", False):
            return None
        from ..materials.relaxed import boundary_condition, regions

        sp = self.space
        r = self.r
        rl, el = sp.local(u)
        code_q = regions(*self.stretches(y))  # (E, Q)
        # element ends too: a boundary between an end and the nearest Gauss point
        ends = np.array([0, sp.order])
        rho_n = rl @ sp.out_vals[ends].T
        dV = sp.out_dvals[ends] / sp.h[:, None, None]  # (E, 2, a)
        s_n = np.hypot((dV * rl[:, None, :]).sum(2), (dV * el[:, None, :]).sum(2))
        th_n = np.stack([sp.x0, sp.x1], axis=1)
        code_n = regions(s_n / r, rho_n / (1.0 + r * np.cos(th_n)))
        codes = np.concatenate([code_n[:, :1], code_q, code_n[:, 1:]], axis=1)  # in xi order
        cut = np.flatnonzero((codes != codes[:, :1]).any(1))
        if cut.size == 0:
            return None
        xi = np.concatenate([[0.0], sp.xg, [1.0]])
        cr, ce = rl[cut] @ sp.poly, el[cut] @ sp.poly  # increasing powers of xi
        k = np.arange(sp.order + 1)
        h = sp.h[cut]

        def stretches(i, t):
            """lam1, lam2 of elements ``cut[i]`` at their points ``t`` (arrays alike)."""
            pw = t[:, None] ** k
            dpw = np.zeros_like(pw)
            dpw[:, 1:] = k[1:] * t[:, None] ** k[:-1]
            rho = (pw * cr[i]).sum(1)
            s = np.hypot((dpw * cr[i]).sum(1), (dpw * ce[i]).sum(1)) / h[i]
            theta = sp.x0[cut[i]] + h[i] * t
            return s / r, rho / (1.0 + r * np.cos(theta))

        def condition(i, a, b, t):
            """The boundary condition of the region pairs (a, b) at the points t."""
            lam1, lam2 = stretches(i, t)
            out = np.empty_like(t)
            for pair in set(zip(a.tolist(), b.tolist(), strict=True)):
                sel = (a == pair[0]) & (b == pair[1])
                out[sel] = boundary_condition(*pair, lam1[sel], lam2[sel])
            return out

        c = codes[cut]
        change = c[:, 1:] != c[:, :-1]  # (n, Q + 1)
        m = int(change.sum(1).max())
        breaks = np.ones((cut.size, m + 2))
        breaks[:, 0] = 0.0
        # every change between two sample points at once: the Illinois variant of regula
        # falsi (superlinear, the root kept bracketed), to rounding
        ii, pos = np.nonzero(change)
        slot = 1 + np.concatenate([np.arange(n) for n in change.sum(1)])
        ca, cb = c[ii, pos], c[ii, pos + 1]
        lo, hi = xi[pos].astype(float), xi[pos + 1].astype(float)
        f_lo, f_hi = condition(ii, ca, cb, lo), condition(ii, ca, cb, hi)
        side = np.zeros(lo.size, dtype=np.int8)  # the end kept last time (Illinois halving)
        for _ in range(60):
            live = (hi - lo > 4e-16) & (f_lo != 0.0) & (f_hi != 0.0)
            if not live.any():
                break
            with np.errstate(divide="ignore", invalid="ignore"):
                t = hi - f_hi * (hi - lo) / (f_hi - f_lo)
            bad = ~np.isfinite(t) | (t <= lo) | (t >= hi)
            t = np.where(bad, 0.5 * (lo + hi), t)
            f_t = np.where(live, condition(ii, ca, cb, t), 0.0)
            left = live & (np.sign(f_t) == np.sign(f_lo))  # the root is in (t, hi)
            right = live & ~left
            lo, f_lo = np.where(left, t, lo), np.where(left, f_t, f_lo)
            hi, f_hi = np.where(right, t, hi), np.where(right, f_t, f_hi)
            f_hi = np.where(left & (side == 1), 0.5 * f_hi, f_hi)
            f_lo = np.where(right & (side == -1), 0.5 * f_lo, f_lo)
            side = np.where(left, 1, np.where(right, -1, side)).astype(np.int8)
        root = np.where(f_lo == 0.0, lo, np.where(f_hi == 0.0, hi, 0.5 * (lo + hi)))
        # an end point where the pair's condition is not bracketed (rounding at a vertex):
        # the end itself
        breaks[ii, slot] = root
        breaks = np.sort(breaks, axis=1)
        phi, dphi, w, theta = sp.sub_quadrature(cut, breaks, rich=True)
        ys = sp._y(phi, dphi, rl[cut], el[cut])
        return cut, phi, dphi, w, ys, 1.0 + r * np.cos(theta)

    def junction_breaks(self, u, elems):
        """Break points 0 <= ... <= 1 of the elements ``elems`` at the roots of rho_h = 1 - r.

        Parameters
        ----------
        u : ndarray
            The unknowns.
        elems : ndarray of int
            The elements, shape (n,).

        Returns
        -------
        ndarray
            Shape (n, p + 2): 0, the p roots (1 where a root is complex or outside (0, 1)),
            and 1, sorted; an element is cut where a break lies strictly inside (0, 1).
        """
        rl, _ = self.space.local(u)
        return self._junction_breaks(rl[np.asarray(elems, dtype=int)])

    def rim_energy(self, u) -> float:
        """The compliant rim's energy per 2 pi h C1, int (k/2) <1 - r - rho>_+^2 rho s dtheta.

        Integrated with the rim's own rule (split at the junction or nodal), as in
        :meth:`evaluate`; 0 without a compliant rim.
        """
        if self.k is None:
            return 0.0
        y = self.space.qp_values(u)
        return sum(float(np.sum(w * contact.compliant_density(ys, self.bound, self.k, 0)[0]))
                   for _e, _p, _d, w, ys in self._rim_parts(u, y))

    def _junction_breaks(self, rl):
        """Break points 0 <= ... <= 1 of each cut element at the roots of rho_h = 1 - r."""
        sp = self.space
        p = sp.order
        coef = rl @ sp.poly  # (n, p+1), increasing powers
        coef[:, 0] -= self.bound
        n = coef.shape[0]
        if p == 1:
            roots = (-coef[:, 0] / coef[:, 1])[:, None]
        elif p == 2:
            # the quadratic's roots in closed form (the stable pair: q = -(c1 + sgn(c1) sqrt(d))
            # / 2, roots q / c2 and c0 / q); none when they are complex
            c0, c1, c2 = coef[:, 0], coef[:, 1], coef[:, 2]
            disc = c1 * c1 - 4.0 * c2 * c0
            real = disc >= 0.0
            q = -0.5 * (c1 + np.where(c1 >= 0.0, 1.0, -1.0) * np.sqrt(np.where(real, disc, 0.0)))
            with np.errstate(divide="ignore", invalid="ignore"):
                r1 = np.where(c2 != 0.0, q / c2, -1.0)
                r2 = np.where(q != 0.0, c0 / q, -1.0)
            roots = np.where(real[:, None], np.stack([r1, r2], axis=1), -1.0)
            roots = np.where(np.isfinite(roots), roots, -1.0)
        else:
            lead = coef[:, -1]
            safe = np.where(np.abs(lead) > 1e-300, lead, 1e-300)
            comp = np.zeros((n, p, p))
            comp[:, 1:, :-1] = np.eye(p - 1)
            comp[:, :, -1] = -coef[:, :-1] / safe[:, None]
            roots = np.linalg.eigvals(comp)
            # only real roots near [0, 1] can be breaks: they alone are polished (a far one,
            # from a nearly linear gap on a tiny element, would overflow; a placeholder could
            # converge onto a real root and double it)
            near = (np.abs(roots.imag) <= 1e-9 * (1.0 + np.abs(roots.real))) & (np.abs(roots.real) <= 2.0)
            roots = np.where(near, roots.real, 0.5)
            # polish (Newton on the polynomial) to full precision
            k = np.arange(p + 1)
            for _ in range(3):
                val = (roots[..., None] ** k * coef[:, None, :]).sum(-1)
                der = (k[1:] * roots[..., None] ** k[:-1] * coef[:, None, 1:]).sum(-1)
                roots = roots - np.where(np.abs(der) > 0, val / np.where(der == 0, 1, der), 0)
            roots = np.where(near, roots, -1.0)
        roots = np.where((roots > 0.0) & (roots < 1.0), roots, 1.0)
        return np.sort(np.concatenate([np.zeros((n, 1)), roots, np.ones((n, 1))], axis=1), axis=1)

    # -- assembly ---------------------------------------------------------------------------------
    def evaluate(self, u, P, tangent=True, energy=False) -> Evaluation:
        """Residual R = dPi/du, R_P = dR/dP and (if ``tangent``) the banded K = d2Pi/du2."""
        t0 = time.perf_counter()
        try:
            return self._evaluate(u, P, tangent, energy)
        finally:
            self.timer += time.perf_counter() - t0
            self.calls += 1

    def _evaluate(self, u, P, tangent, energy):
        y = self.space.qp_values_by_point(u)
        if y is not None:
            return self._evaluate_fast(u, P, tangent, energy, y)
        return self._evaluate_general(u, P, tangent, energy)

    def _evaluate_fast(self, u, P, tangent, energy, y):
        """:meth:`evaluate` with the reference operators (the module notes, and
        :meth:`MeridianSpace._build_reference_operators`).

        The integrand's derivatives at all points are written into buffers of the layout
        (component, point, element), scaled by the point weights and element scales,
        contracted with ``ref_B`` / ``ref_K`` in one matrix product each and scattered by one
        ``bincount`` each (R with R_P, and the band).
        """
        sp = self.space
        c1, c2, _j = sp.affine_scales()
        Q, E = sp.xg.size, sp.n_elements
        n = self.n
        if self._A_t is None or self._A_t.shape != (Q, E):
            self._A_t = np.ascontiguousarray(self.A_q.T)
        Gb = np.empty((3, Q, 2, E))  # the integrand's gradient and its P-derivative
        g, gP = Gb[:, :, 0], Gb[:, :, 1]
        h = np.empty((6, Q, E)) if tangent else None
        membrane.derivatives(y, self._A_t, self.r, self.material, 2 if tangent else 1,
                             grad=g, hess=h)
        pressure.add_derivatives(y, P, g, h)
        rho, deta = y[0], y[2]
        np.multiply(rho, deta, out=gP[0])
        np.negative(gP[0], out=gP[0])
        gP[1] = 0.0
        np.multiply(rho, rho, out=gP[2])
        gP[2] *= -0.5
        ye = y.transpose(0, 2, 1)  # (3, E, Q) view, the other parts' layout
        split = self._wrinkle_parts(u, ye)
        if split is not None:  # the elements cut by a region boundary take their split rule
            c1z = c1.copy()
            c1z[..., split[0]] = 0.0
            g *= c1z
            if tangent:
                c2 = c2.copy()
                c2[..., split[0]] = 0.0
        else:
            g *= c1
        gP *= c1
        loc = sp._ref_BT @ Gb.reshape(3 * Q, 2 * E)  # (2a, 2E): element vectors as columns
        both = np.bincount(sp._vector_index, loc.ravel(), minlength=2 * (n + 1))
        R, R_P = both[: n + 1], both[n + 1:]
        band = None
        if tangent:
            h *= c2
            K = sp._ref_KT @ h.reshape(6 * Q, E)  # ((2a)^2, E)
            band = np.bincount(sp._band_index_T, K.ravel(), minlength=sp.dump + 1)
        value = None
        if energy:
            wq = sp.wq
            if split is not None:
                wq = wq.copy()
                wq[split[0]] = 0.0
            value = float(np.sum(wq * self._density(ye, self.A_q, P, 0)[0]))
        return self._finish_evaluation(u, P, tangent, energy, ye, R, R_P, band, value, split)

    def _evaluate_general(self, u, P, tangent, energy):
        """:meth:`evaluate` with the arrays of the space at every point (any shape functions)."""
        sp = self.space
        order = 2 if tangent else 1
        y = sp.qp_values(u)
        out = self._density(y, self.A_q, P, order)
        gP = pressure.load_gradient(y)
        n = self.n
        R = np.zeros(n + 1)
        R_P = np.zeros(n + 1)
        band = np.zeros(sp.dump + 1) if tangent else None
        wq = sp.wq
        split = self._wrinkle_parts(u, y)
        if split is not None:  # the elements cut by a region boundary take their split rule
            wq = wq.copy()
            wq[split[0]] = 0.0
        self._scatter(R, band, sp.e_rho, sp.e_eta, sp.phi, sp.dphi, wq, out[1],
                      out[2] if tangent else None, sp.band_index)
        self._scatter(R_P, None, sp.e_rho, sp.e_eta, sp.phi, sp.dphi, sp.wq, gP, None, None)
        value = float(np.sum(wq * out[0])) if energy else None
        return self._finish_evaluation(u, P, tangent, energy, y, R, R_P, band, value, split)

    def _finish_evaluation(self, u, P, tangent, energy, y, R, R_P, band, value, split):
        """The parts on their own rules (wrinkle boundaries, the compliant rim), the band's
        shape and the validity of the point."""
        sp = self.space
        n = self.n
        order = 2 if tangent else 1
        if split is not None:
            elems, phi, dphi, w, ys, A = split
            part = self._density(ys, A, P, order)
            self._scatter(R, band, sp.e_rho[elems], sp.e_eta[elems], phi, dphi, w, part[1],
                          part[2] if tangent else None, sp.band_index[elems])
            if energy:
                value += float(np.sum(w * part[0]))
        if self.k is not None:
            for elems, phi, dphi, w, ys in self._rim_parts(u, y):
                rim = contact.compliant_density(ys, self.bound, self.k, order)
                self._scatter(R, band, sp.e_rho[elems], sp.e_eta[elems], phi, dphi, w, rim[1],
                              rim[2] if tangent else None, sp.band_index[elems])
                if energy:
                    value += float(np.sum(w * rim[0]))
        if tangent:
            band = band[:-1].reshape(sp.band_rows, n)
        valid = bool((y[0] > 0.0).all() and (np.abs(y[1]) + np.abs(y[2]) > 0.0).all())
        if valid and self.material.limited:
            # a law with a limit (Gent): a trial state at or past it is no membrane state
            valid = bool(np.all(self.material.admissible(*self.stretches(y))))
        return Evaluation(R[:n], R_P[:n], band, value, valid)

    def energy(self, u, P) -> float:
        """The discrete potential Pi(u, P)."""
        return self.evaluate(u, P, tangent=False, energy=True).energy

    def _scatter(self, R, band, e_rho, e_eta, phi, dphi, w, g, H, band_index):
        wg = w * g  # (3, E, Q)
        Rr = (phi * wg[0][..., None] + dphi * wg[1][..., None]).sum(1)
        Re = (dphi * wg[2][..., None]).sum(1)
        R += np.bincount(e_rho.ravel(), Rr.ravel(), minlength=R.size)
        R += np.bincount(e_eta.ravel(), Re.ravel(), minlength=R.size)
        if H is None:
            return
        wH = w * H  # (6, E, Q)
        pT = np.swapaxes(phi, 1, 2)
        dT = np.swapaxes(dphi, 1, 2)
        cross = pT @ (dphi * wH[1][..., None])
        Krr = pT @ (phi * wH[0][..., None]) + cross + np.swapaxes(cross, 1, 2)
        Krr += dT @ (dphi * wH[3][..., None])
        Kre = pT @ (dphi * wH[2][..., None]) + dT @ (dphi * wH[4][..., None])
        Kee = dT @ (dphi * wH[5][..., None])
        K = np.concatenate([np.concatenate([Krr, Kre], axis=2),
                            np.concatenate([np.swapaxes(Kre, 1, 2), Kee], axis=2)], axis=1)
        band += np.bincount(band_index.ravel(), K.ravel(), minlength=band.size)

    # -- quantities at the quadrature points -------------------------------------------------------
    def rho_flux(self, u, P, y=None):
        """Recovered fluxes at the vertices: q1 = dL/drho' and q2 = dL/deta' (first integral).

        q1 at vertex j is int_0^{theta_j} dL/drho dtheta (exact for the Euler-Lagrange equation
        d/dtheta dL/drho' = dL/drho with dL/drho'(0) = 0); q2 is the reaction of eta at the
        two ends (the constant L of the first integral). ``y``: the quadrature-point values of
        ``u`` (:meth:`MeridianSpace.qp_values`), when the caller has them.
        """
        sp = self.space
        if y is None:
            y = sp.qp_values(u)
        g = membrane.derivatives(y, self.A_q, self.r, self.material, 1)
        pressure.add_derivatives(y, P, g)
        per_elem = (sp.wq * g[0]).sum(1)
        split = self._wrinkle_parts(u, y)
        if split is not None:
            elems, _phi, _dphi, w, ys, A = split
            per_elem[elems] = (w * self._density(ys, A, P, 1)[1][0]).sum(1)
        L0, L1 = self._end_reactions(g)
        if self.k is not None:
            for part in self._rim_parts(u, y):
                elems, w, gr = part[0], part[3], self._rim_gradient(part)
                per_elem = per_elem + np.bincount(elems, (w * gr[0]).sum(1),
                                                  minlength=sp.n_elements)
                L0, L1 = self._add_rim_reactions(part, gr, L0, L1)
        q1 = np.concatenate([[0.0], np.cumsum(per_elem)])
        q1[-1] = 0.0  # the natural condition at pi (sum of all rho equations)
        return q1, 0.5 * (L0 + L1)

    def end_flux(self, u, P, y=None) -> float:
        """The constant L of the first integral alone (:meth:`rho_flux`'s q2 without the
        pressure term) from the two end elements: at the equators, where q1 = 0, the
        recovered flux needs nothing else."""
        sp = self.space
        if y is None:
            y = sp.qp_values(u)
        ends = np.unique([0, sp.n_elements - 1])
        ye = y[:, ends]
        g = membrane.derivatives(ye, self.A_q[ends], self.r, self.material, 1)
        pressure.add_derivatives(ye, P, g)
        L0, L1 = self._end_reactions(g)
        if self.k is not None:
            for part in self._rim_parts(u, y, ends):
                L0, L1 = self._add_rim_reactions(part, self._rim_gradient(part), L0, L1)
        return 0.5 * (L0 + L1)

    def _end_reactions(self, g):
        """The eta reactions at theta = 0 (local vertex 0 of the first element) and at pi
        (vertex 1 of the last) of the gradient ``g`` of the first and last elements' points."""
        sp = self.space
        L0 = -float((sp.wq[0] * g[2][0] * sp.dphi[0, :, 0]).sum())
        L1 = float((sp.wq[-1] * g[2][-1] * sp.dphi[-1, :, 1]).sum())
        return L0, L1

    def _rim_gradient(self, part):
        return contact.compliant_density(part[4], self.bound, self.k, 1)[1]

    def _add_rim_reactions(self, part, gr, L0, L1):
        """The compliant rim's share of the eta reactions of one rim part."""
        elems, _phi, dphi, w, _ys = part
        if elems[0] == 0:
            L0 -= float((w[0] * gr[2][0] * dphi[0, :, 0]).sum())
        if elems[-1] == self.space.n_elements - 1:
            L1 += float((w[-1] * gr[2][-1] * dphi[-1, :, 1]).sum())
        return L0, L1
