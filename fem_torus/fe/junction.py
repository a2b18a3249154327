"""Rigid rim with the contact junction inside the discretisation: a vertex that moves to it.

The rigid rim's active set of :class:`fem_torus.fe.contact.RigidActiveSet` is a set of nodes,
so the junction theta_c = pi - C lies, in effect, on a node: the contact angle converges at
first order in h, and the fields near the junction (where rho'' jumps) lose the element's
accuracy. Here one mesh vertex, the *junction vertex* J, sits at theta_c, and theta_c is an
unknown of the Newton system.

Why a moving vertex (and not a mortar-type split)
--------------------------------------------------
The exact solution is smooth on each side of theta_c, C^1 across it, with a jump of rho''.
Any polynomial that spans the junction approximates this kink at O(h^2) locally, however the
quadrature is split, so an element holding the junction inside cannot keep the order of P2.
A vertex at theta_c leaves every element with a smooth solution, and the discrete solution is
the Galerkin solution of two smooth problems coupled at a node: nodal values and fluxes keep
their superconvergence (O(h^{2p}) in one dimension). The vertex takes the slot of its rho
unknown (rho_J = 1 - r is known), so the number of unknowns and the band structure of the
tangent are those of the node-based rim.

Equations
---------
With the vertices x_i of the base mesh, the geometry of the elements J - 1 = [x_{J-1},
theta_c] and J = [theta_c, x_{J+1}] depends on theta_c; all other elements are those of the base
mesh. The unknowns are the nodal values of (rho, eta), with rho replaced by theta_c at vertex
J. The equations are

.. math::

    R_a(u, \\theta_c) = 0 \\quad \\text{(free rho and all eta rows)}, \\qquad
    \\rho_a = 1 - r \\quad (a \\text{ at or beyond } \\theta_c), \\qquad
    G(u, \\theta_c) = \\sum_{q \\in e_{J-1}} w_q (\\mathcal{L}_{,\\rho} \\phi_J
        + \\mathcal{L}_{,\\rho'} \\phi_J') = 0 .

G is the reaction of the free side at the junction vertex: the discrete flux
dL/drho'(theta_c^-) = A W_1 rho'/s, which vanishes exactly when rho'(theta_c^-) = 0. So the
two rigid junction conditions of the formulation are rho(theta_c) = 1 - r (the vertex is on
the rim) and rho'(theta_c) = 0 (G = 0: no point force at the junction, the membrane leaves the
rim tangentially). The energy's own derivative in theta_c is not used: it vanishes to second
order at the solution (the smooth-fit condition is quadratic in rho'), which would make the
Newton matrix singular.

Tangent: the real assembly on the moved mesh gives dR/du; the column dR/dtheta_c (elements
J - 1 and J) and the row dG/du, dG/dtheta_c are element derivatives computed by the complex
step, f'(x) = Im f(x + i eps) / eps with eps = 1e-30, exact to rounding (no difference is
taken). dG/dP is the element load vector.

Active set
----------
The contact set is the set of nodes at or beyond theta_c; it is not fixed in advance but
follows the iterate. Vertex J may move inside (x_{J-1}, x_{J+1}); after every accepted Newton
step, if theta_c has left the band x_J + [-0.8, 0.3] h (h the base element beside it), the
junction passes to the neighbour (the primal-dual update of this formulation: the next vertex
joins the contact set, or the junction vertex leaves it), and the fields are carried over by
interpolation onto the new node positions. The band is wider than one element, so the update
cannot cycle (after a move theta_c lies 0.1 h inside the new band). It is asymmetric on
purpose: the free-side element at the junction, where the solution has its largest
derivatives, stays between 0.2 and 1.3 base lengths (the contact side, where rho is constant,
between 0.7 and 1.8); a symmetric band of +-0.75 h gave contact angles up to 2.4 times less
accurate on the same mesh.
Multipliers -- the reactions of the contact rows, the contact force of each node -- are >= 0
and the free side never penetrates on converged states (checked by the tests at every
quadrature point); the junction vertex carries no point force from the free side (G = 0).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from . import contact, membrane, pressure

__all__ = ["MovingJunction", "moved_space", "space_on"]

_EPS = 1e-30  # complex-step size


def moved_space(space, J: int | None, theta_c: float):
    """A shallow copy of ``space`` with vertex ``J`` moved to ``theta_c`` (geometry only).

    The DOF maps and the band pattern are those of ``space``; element lengths, quadrature
    points and weights, shape-function derivatives and output points follow the moved vertex.
    ``J`` None returns ``space`` itself.
    """
    if J is None:
        return space
    x = np.append(space.x0, space.x1[-1])
    x[J] = theta_c
    return space_on(space, x, J)


def space_on(space, vertices, J: int | None = None):
    """A shallow copy of ``space`` on other vertex positions (the same number, in order).

    Only the geometry changes: x0, x1, h, the quadrature points and weights, the
    shape-function derivatives (scaled by h_old / h_new: the reference functions are the same)
    and the output points. ``J`` is the vertex the recovered-field stencils must not cross
    (a junction; None for none).
    """
    x = np.asarray(vertices, dtype=float)
    sp = copy.copy(space)
    x0, x1 = x[:-1].copy(), x[1:].copy()
    h = x1 - x0
    ratio = space.h / h
    sp.x0, sp.x1, sp.h = x0, x1, h
    sp.dphi = space.dphi * ratio[:, None, None]
    sp.wq = space.wq / ratio[:, None]
    sp.theta_q = x0[:, None] + h[:, None] * space.xg[None, :]
    p = space.order
    xi = np.linspace(0.0, 1.0, p + 1)
    sp.theta = np.concatenate([(x0[:, None] + h[:, None] * xi[None, :-1]).ravel(), [x1[-1]]])
    sp.interior_weights = None  # recovered-field stencils: made on demand (stencils_of)
    sp.junction_vertex = J
    return sp


def stencils_of(space):
    """Make the interior-point stencils of a moved space (not reaching across the junction)."""
    if getattr(space, "interior_weights", 0) is None:
        space._interior_stencils(split=space.junction_vertex)
    return space


class MovingJunction:
    """The rigid rim rho >= 1 - r with its junction vertex at the unknown theta_c.

    Parameters
    ----------
    space : fem_torus.fe.assembly.MeridianSpace
        The base space (Lagrange P1 or P2 on a mesh whose elements are ordered along the
        meridian).
    bound : float
        1 - r.

    Attributes
    ----------
    dofs : ndarray of int
        rho unknowns in position order (one per output point of the space).
    J : int
        The junction vertex (1 <= J <= number of elements - 1).
    active : ndarray of bool
        Contact nodes: the output points at or beyond the junction vertex.
    """

    def __init__(self, space, bound: float):
        if space.order not in (1, 2):
            raise ValueError("the moving junction needs a Lagrange element of order 1 or 2")
        if not (np.all(np.diff(space.x0) > 0) and np.allclose(space.x0[1:], space.x1[:-1])):
            raise ValueError("the moving junction needs elements ordered along the meridian")
        self.space = space
        self.p = space.order
        self.bound = float(bound)
        self.dofs = np.sort(space.rho_index)
        self.vertices = np.append(space.x0, space.x1[-1])
        self.n_elements = space.n_elements
        self.J = self.n_elements - 1
        self.guarded = False  # interface of RigidActiveSet (no cycling guard needed here)
        self.moves = 0  # junction moves to a neighbouring vertex (all solves)
        # where theta_c may lie, in element lengths from its vertex (see the module notes)
        self.band = (-0.8, 0.3)
        self._cache = None

    # -- the contact set ----------------------------------------------------------------------
    #: the mesh vertex at theta_c is vertex J + shift of the moved mesh (J: the base vertex
    #: nearest to it; a gliding junction's mesh has more vertices before it)
    shift = 0

    @property
    def slot(self) -> int:
        """Unknown index that holds theta_c (the rho slot of the junction vertex)."""
        return self.slot_of(self.J)

    def slot_of(self, J: int) -> int:
        """The unknown that holds theta_c when the junction vertex is at base vertex J."""
        return int(self.dofs[self.p * (J + self.shift)])

    @property
    def active(self) -> np.ndarray:
        return np.arange(self.dofs.size) >= self.p * (self.J + self.shift)

    @active.setter
    def active(self, value) -> None:
        value = np.asarray(value, dtype=bool)
        if value.any():
            self.J = self.junction_of(value)

    def junction_of(self, active) -> int:
        """Junction vertex of a contact set (its first node, a vertex)."""
        first = int(np.flatnonzero(np.asarray(active, dtype=bool))[0])
        return int(min(max(first // self.p - self.shift, 1), self.n_elements - 1))

    def reset_history(self) -> None:
        """Interface of RigidActiveSet: nothing to forget."""

    def gaps(self, u):
        """rho - (1 - r) at the constrained dofs (the junction slot counts as on the rim)."""
        g = u[self.dofs] - self.bound
        g[self.p * self.J] = 0.0
        return g

    def window(self, J: int | None = None) -> tuple[float, float]:
        """Open interval of theta_c for junction vertex J: (x_{J-1}, x_{J+1})."""
        J = self.J if J is None else J
        return float(self.vertices[J - 1]), float(self.vertices[J + 1])

    # -- geometry and fields ------------------------------------------------------------------
    def moved(self, problem, u, J: int | None = None):
        """(problem on the moved mesh, unknowns with rho_J = 1 - r, theta_c) for raw ``u``."""
        J = self.J if J is None else int(J)
        slot = self.slot_of(J)
        theta_c = float(u[slot])
        key = (J, theta_c, id(problem), id(problem.material))
        if self._cache is not None and self._cache[0] == key:
            pb = self._cache[1]
        else:
            pb = self._problem_on(problem, self._space_at(problem.space, J, theta_c))
            self._cache = (key, pb)
        u_eff = np.array(u, dtype=float, copy=True)
        u_eff[slot] = self.bound
        return pb, u_eff, theta_c

    def _space_at(self, space, J: int, theta_c: float):
        """The moved mesh's space with the junction of vertex J at theta_c."""
        return moved_space(space, J, theta_c)

    def _problem_on(self, problem, space):
        """The junction's problem on a moved space (the rigid rim: no penalty term)."""
        return problem.like(space=space, k=None)

    def _place(self, u_new, J: int, theta_c: float) -> None:
        """Put the junction into transferred unknowns: rho = a on the contact nodes, theta_c in
        its slot."""
        first = self.p * J
        u_new[self.dofs[first:]] = self.bound
        u_new[self.dofs[first]] = theta_c

    def valid(self, u, J: int | None = None) -> bool:
        """theta_c strictly inside the window of the junction vertex."""
        lo, hi = self.window(J)
        t = float(u[self.slot_of(self.J if J is None else J)])
        return bool(lo < t < hi) and math.isfinite(t)

    def transfer(self, problem, u_old, J_old, J_new, theta_c=None, space=None):
        """Unknowns for junction vertex ``J_new`` carrying the fields of ``u_old``.

        ``J_old`` None means ``u_old`` lives on the base mesh (the node-based rim; or on
        ``space``); then ``theta_c`` is the junction to place. The fields are interpolated onto
        the new node positions and the junction is placed (:meth:`_place`: for the rigid rim
        the contact nodes get rho = a exactly).
        """
        if J_old is None:
            sp_old = problem.space if space is None else space
            u_eff = np.asarray(u_old, dtype=float)
        else:
            pb_old, u_eff, theta_c = self.moved(problem, u_old, J_old)
            sp_old = pb_old.space
        sp_new = self._space_at(problem.space, J_new, theta_c)
        u_new = sp_new.interpolate_from(sp_old, u_eff)
        self._place(u_new, J_new, theta_c)
        return u_new

    def below_band(self, J: int, theta_c: float) -> bool:
        """Whether theta_c lies below junction vertex J's band, where the junction passes to
        vertex J - 1 (:meth:`update`)."""
        x = self.vertices
        return J > 1 and theta_c < x[J] + self.band[0] * (x[J] - x[J - 1])

    def update(self, problem, u) -> bool:
        """Pass the junction to a neighbour when theta_c nears it (in place); True if moved."""
        moved = False
        hi = self.band[1]
        for _ in range(self.n_elements):
            t = float(u[self.slot])
            J = self.J
            x = self.vertices
            if self.below_band(J, t):
                J_new = J - 1
            elif J < self.n_elements - 1 and t > x[J] + hi * (x[J + 1] - x[J]):
                J_new = J + 1
            else:
                break
            u[:] = self.transfer(problem, u, J, J_new)
            self.J = J_new
            self.moves += 1
            moved = True
        return moved

    # -- the junction's terms -----------------------------------------------------------------
    def junction_terms(self, pb_moved, u_eff, P):
        """Element derivatives at the junction, by the complex step.

        Returns a dict: ``rows_m, rows_p`` (unknown indices of the local DOFs of elements
        J - 1 and J, ``n`` for a fixed one), ``dR_m, dR_p`` (their residuals' derivatives in
        theta_c), ``G`` (free-side reaction at vertex J), ``dG`` (its derivatives in the local
        DOFs of element J - 1), ``dG_dt`` and ``dG_dP``.
        """
        sp = pb_moved.space
        J = self.J
        em, ep = J - 1, J
        ue = np.append(u_eff, 0.0)
        na = sp.na
        rows_m = np.concatenate([sp.e_rho[em], sp.e_eta[em]])
        rows_p = np.concatenate([sp.e_rho[ep], sp.e_eta[ep]])
        loc_m, loc_p = ue[rows_m], ue[rows_p]
        nd = 2 * na
        # batch: element J-1 in its 2a local directions and theta_c, element J in theta_c
        vals = np.empty((nd + 2, nd), dtype=complex)
        x0 = np.empty(nd + 2, dtype=complex)
        h = np.empty(nd + 2, dtype=complex)
        vals[: nd + 1] = loc_m
        vals[: nd] += 1j * _EPS * np.eye(nd)
        x0[: nd + 1], h[: nd + 1] = sp.x0[em], sp.h[em]
        h[nd] += 1j * _EPS  # x1 of element J-1 is theta_c
        vals[nd + 1] = loc_p
        x0[nd + 1], h[nd + 1] = sp.x0[ep] + 1j * _EPS, sp.h[ep] - 1j * _EPS
        res = local_residual(sp, pb_moved.r, pb_moved.material, vals, x0, h, P)
        d = res.imag / _EPS
        G_index = 1  # local rho DOF of the element's right vertex
        load = local_residual(sp, pb_moved.r, pb_moved.material, loc_m[None, :].astype(complex),
                              np.array([sp.x0[em]], dtype=complex),
                              np.array([sp.h[em]], dtype=complex), 1.0, membrane_part=False)
        return {
            "rows_m": rows_m, "rows_p": rows_p, "dR_m": d[nd], "dR_p": d[nd + 1],
            "G": float(res[nd, G_index].real), "dG": d[:nd, G_index], "dG_dt": d[nd, G_index],
            "dG_dP": float(load[0, G_index].real),
        }


def local_residual(sp, r, law, vals, x0, h, P, membrane_part=True, rim=None):
    """Local residual vectors of single elements, complex-safe (for the complex step).

    Parameters
    ----------
    sp : MeridianSpace
        For the reference shape functions and the Gauss rule of the element.
    r : float
        Section radius.
    law : Material
        The membrane law.
    vals : ndarray, shape (B, 2a)
        Local (rho_0..rho_{a-1}, eta_0..eta_{a-1}) of B element instances.
    x0, h : ndarray, shape (B,)
        Left end and length of each instance.
    P : float
        Pressure.
    membrane_part : bool
        False: the pressure part only.
    rim : (a, k), optional
        A compliant rim of radius a and stiffness k: its penalty (k/2) <a - rho>_+^2 rho s
        (:func:`fem_torus.fe.contact.compliant_density`) at the element's own quadrature
        points (right for an element in which rho_h - a keeps its sign).

    Returns
    -------
    ndarray, shape (B, 2a)
        sum_q w_q (L_rho phi_a + L_rho' phi_a') for rho, sum_q w_q L_eta' phi_a' for eta.
    """
    na = sp.na
    k = np.arange(sp.order + 1)
    xg = sp.xg
    phi = (xg[:, None] ** k) @ sp.poly.T  # (Q, a)
    dpow = np.zeros((xg.size, k.size))
    dpow[:, 1:] = k[1:] * xg[:, None] ** k[:-1]
    dphi_ref = dpow @ sp.poly.T
    rl, el = vals[:, :na], vals[:, na:]
    dphi = dphi_ref[None, :, :] / h[:, None, None]  # (B, Q, a)
    theta = x0[:, None] + h[:, None] * xg[None, :]
    w = h[:, None] * sp.wg[None, :]
    y = np.stack([rl @ phi.T, np.einsum("bqa,ba->bq", dphi, rl),
                  np.einsum("bqa,ba->bq", dphi, el)])
    g = pressure.density(y, P, 1)[1]
    if membrane_part:
        A = 1.0 + r * np.cos(theta)
        g = g + membrane.density(y, A, r, law, 1)[1]
    if rim is not None:
        g = g + contact.compliant_density(y, rim[0], rim[1], 1)[1]
    wg = w * g
    Rr = np.einsum("bq,qa->ba", wg[0], phi) + np.einsum("bq,bqa->ba", wg[1], dphi)
    Re = np.einsum("bq,bqa->ba", wg[2], dphi)
    return np.concatenate([Rr, Re], axis=1)
