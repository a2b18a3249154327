"""The wrinkle-region boundary as a mesh vertex: relaxed states at the element's full order.

Past the wrinkling onset the relaxed energy (:mod:`fem_torus.materials.relaxed`) is C^1 with
a jump of its second derivatives at the boundary theta_w of a wrinkled region, where the
hoop tension vanishes,

.. math::

    g(\\theta_w) = \\lambda_2 \\sqrt{\\lambda_1} - 1 = 0

(``lam1 sqrt(lam2) = 1`` for a region wrinkled around the circumference). The solution is
smooth on each side and has a kink in a higher derivative at theta_w. An element holding the
boundary inside cannot represent that kink, however its quadrature is split: past the onset
lam2(pi) converged at order 2.5 -- 3 instead of the 2p = 4 of taut P2 states. With a vertex
at theta_w every element holds a smooth solution again.

What is done
------------
The path is followed on its own mesh, as before. Each reported relaxed state is solved again
(:class:`WrinkleVertex`) on its mesh with a vertex at each interior region boundary:

1. theta_w is the boundary of the state's wrinkled bands (``wrinkled_from`` / ``wrinkled_to``);
   the vertex nearest it is moved there when it is within 0.2 of the element containing it
   (and the element on its other side keeps at least half its length), else the element is
   split there. The ends, and the vertices of a rim's contact junction, are not moved.
2. The state is solved on that mesh under one constraint: the same P for a requested P;
   the same P, then a secant iteration on P, for a requested volume or amount of gas; else
   the hyperplane through the path's state normal to the path's tangent (carried to the
   mesh by interpolation), which is regular at a limit point of P, of rho(0) and of V.
   Without a tangent on the state's own mesh (a rim's moving junction) the same P, or the
   same rho(0) at a located limit point, pressure extremum or requested rho(0).
3. The boundary of the new solution is the root of the cubic through g at the boundary
   vertex and the three taut vertices beyond it (lam2 from the nodal rho, lam1 recovered
   from the fluxes: both superconvergent, O(h^2p)); the vertex is moved there and step 2
   repeated until it moves less than 1e-8. A vertex off the boundary by d changes the state
   by about 0.2 d^2, and the map from vertex to root contracts by 1e-5 to 3e-2: two or three
   solves, the first from the path's state, each later one a Newton step.

The resulting state is a converged discrete state of the same model on a mesh that differs
from the path's by one vertex per boundary; its rates along the path (``dP_dV``) are the path
state's. A state whose solve fails keeps the path's mesh (logged).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from skfem import MeshLine

from .assembly import MeridianSpace
from .continuation import AT_RHO0_KINDS, RATE_KINDS, LegOptions, solve_point
from .junction import space_on, stencils_of
from .linear import SingularMatrix
from .post import State
from .system import PathSystem

log = logging.getLogger(__name__)

__all__ = ["WrinkleVertex", "interior_boundaries", "place_vertices", "taut_side_root"]

#: requested states on the load parameter: solved again at its value by a secant on P
ON_PARAMETER = {"at_V": "V", "at_m": "m", "end_V": "V", "end_m": "m"}

_MOVE = 0.2  # a vertex within this part of the element is moved there (else it is split)
#: the vertex is at the boundary when the root moves less than this: a vertex off the boundary
#: by d changes the state by about 0.2 d^2 (measured: d = 1.5e-3 on 512 P2 elements, 4e-7)
_VERTEX_TOL = 1e-8
_VERTEX_NEAR = 1e-7  # ... and near enough when the sweeps are spent (rounding of the root)
_MAX_SWEEPS = 6
_ONE_STEP = 1e-9  # a Newton step whose increment is below this leaves an error of its square
_EDGE = 1e-9  # a band end this close to 0 or pi is the meridian's end, not a boundary


def interior_boundaries(row: dict) -> list[float]:
    """The region boundaries inside the meridian of a state's ``wrinkled_bands`` column."""
    text = row.get("wrinkled_bands") or ""
    out = []
    for band in filter(None, str(text).split(";")):
        for end in band.split(":"):
            t = float(end)
            if _EDGE < t < math.pi - _EDGE:
                out.append(t)
    return sorted(set(out))


def place_vertices(vertices, boundaries, locked=()) -> tuple[np.ndarray, list[int]] | None:
    """Vertices with one at each boundary (module notes, step 1), and the indices of those.

    ``locked`` are vertex indices that may not move (besides the ends). None when a boundary
    falls next to a locked vertex or two boundaries share an element.
    """
    x = np.asarray(vertices, dtype=float).copy()
    locked = {0, x.size - 1, *(int(j) for j in locked)}
    moves, splits = {}, []
    for t in boundaries:
        e = int(np.clip(np.searchsorted(x, t) - 1, 0, x.size - 2))
        h = x[e + 1] - x[e]
        near = e if t - x[e] <= x[e + 1] - t else e + 1
        d = abs(t - x[near])
        other = near - 1 if near == e else near + 1  # the far end of the element beyond `near`
        ok_other = 0 <= other < x.size and abs(x[near] - x[other]) - d >= 0.5 * abs(x[near] - x[other])
        if d <= _MOVE * h and near not in locked and ok_other:
            if near in moves:
                return None
            moves[near] = t
        else:
            if e in locked and e + 1 in locked and x.size == 2:
                return None
            splits.append(t)
    for j, t in moves.items():
        x[j] = t
    x = np.sort(np.concatenate([x, splits]))
    if np.any(np.diff(x) <= 0.0):
        return None
    at = [int(np.argmin(np.abs(x - t))) for t in boundaries]
    if any(j in (0, x.size - 1) for j in at) or len(set(at)) != len(at):
        return None
    return x, at


#: taut elements beyond the boundary vertex whose vertices the boundary's polynomial
#: interpolates (at most; with fewer than _FIT_MIN the element's own polynomials are used)
_FIT_ELEMENTS = 3
_FIT_MIN = 2


def taut_side_root(space, u, j: int, r: float, which: int, left_taut: bool, recovered=None,
                   bound: float | None = None) -> float | None:
    """The root of the boundary condition near vertex ``j``, from the taut side's vertex values.

    In one dimension the vertex values of a Galerkin solution superconverge, O(h^{2p}): rho,
    hence lam2 = rho / (1 + r cos theta), and lam1 recovered from the equilibrium fluxes
    (:mod:`fem_torus.fe.post`, module notes) -- while the element's own derivatives at a
    vertex are only O(h^p). The boundary condition
    (:func:`fem_torus.materials.relaxed.boundary_condition` between taut and ``which``)

    .. math::

        g_i = \\lambda_{2,i} \\sqrt{\\lambda_{1,i}} - 1

    (``lam1 sqrt(lam2) - 1`` for a region wrinkled around the circumference) is taken at the
    m + 1 vertices theta_j, theta_{j -+ 1}, ..., theta_{j -+ m} of the m taut elements next
    to the vertex (the boundary vertex included: the fields are smooth on each side of it),
    and the root sought of their interpolating polynomial,

    .. math::

        G(\\theta_{j \\mp i}) = g_{j \\mp i}, \\quad i = 0, \\dots, m, \\qquad
        G(\\theta_w) = 0,

    within half an element of the vertex (continued past it), by Brent's method. With the
    vertex at the boundary, g_j is small and theta_w - theta_j = -g_j / G'(theta_j) to second
    order: theta_w has the vertex values' accuracy (measured past the onset against 2048 P2
    elements on 128 ... 1024: order 3.9 free, 3.7 compliant rim, 6.0e-7 and 2.1e-7 on 128; the
    root on the element's own polynomials had 2.3 and 3.1, 9.6e-6 and 2.1e-5). It also lies on
    the side of theta_j where g_j puts it: a vertex beyond theta_w is wrinkled by its own
    stretches (the row's region codes and resultants), one short of it taut.

    The stencil takes up to :data:`_FIT_ELEMENTS` elements whose far vertices are taut, none
    beyond a rim junction (the space's ``junction_vertex``, or with ``bound`` the compliant
    rim's radius a: an element whose vertices lie on either side of rho = a), where the fields
    have a kink. With fewer than :data:`_FIT_MIN` such elements, without ``recovered``, or
    when G keeps its sign, g is taken on the element's own polynomials next to the vertex,
    continued past it.

    Parameters
    ----------
    space : MeridianSpace
        The space of ``u`` (a vertex at the boundary).
    u : ndarray
        The unknowns.
    j : int
        The boundary vertex (not an end of the meridian).
    r : float
        The tube radius.
    which : int
        The region beyond the boundary (:data:`~fem_torus.materials.relaxed.WRINKLED_MERIDIONAL`
        or :data:`~fem_torus.materials.relaxed.WRINKLED_CIRCUMFERENTIAL`).
    left_taut : bool
        The taut side is theta < theta_j.
    recovered : tuple of ndarray, optional
        (lam1, lam2) at every vertex, lam1 recovered (the state's row fields there).
    bound : float, optional
        The compliant rim's radius (None without a compliant rim).

    Returns
    -------
    float or None
        theta of the root; None when g keeps its sign in the half elements either side.
    """
    from scipy.optimize import brentq

    from ..materials.relaxed import TAUT, boundary_condition, regions

    grid = np.append(space.x0, space.x1[-1])
    step = -1 if left_taut else 1
    h = float(space.h[j - 1] if left_taut else space.h[j])
    if recovered is not None:
        lam1, lam2 = (np.asarray(v, dtype=float) for v in recovered)
        code = regions(lam1, lam2)
        rho = lam2 * (1.0 + r * np.cos(grid))
        junction = getattr(space, "junction_vertex", None)
        m = 0
        while m < _FIT_ELEMENTS:
            far = j + step * (m + 1)
            if not 0 <= far < grid.size or code[far] != TAUT:
                break
            if bound is not None and (rho[far] > bound) != (rho[far - step] > bound):
                break
            m += 1
            if junction is not None and far == junction:
                break  # (the junction vertex may end the stencil, not lie inside it)
        if m >= _FIT_MIN:
            nodes = j + step * np.arange(m + 1)
            s = (grid[nodes] - grid[j]) / h  # the vertices in units of the adjacent element
            c = np.linalg.solve(np.vander(s, m + 1, increasing=True),
                                boundary_condition(TAUT, which, lam1[nodes], lam2[nodes]))

            def fitted(xi):
                return float(np.polynomial.polynomial.polyval(xi, c))

            if fitted(-0.5) * fitted(0.5) <= 0.0:
                return float(grid[j]) + h * brentq(fitted, -0.5, 0.5, xtol=1e-15, rtol=1e-15)

    # the element's polynomials of rho and eta, in its own xi
    e = j - 1 if left_taut else j
    rl, el = space.local(u)
    cr, ce = rl[e] @ space.poly, el[e] @ space.poly  # increasing powers of xi
    x0 = float(space.x0[e])
    k = np.arange(space.order + 1)

    def g(xi):
        pw = xi**k
        dpw = np.zeros_like(pw, dtype=float)
        dpw[1:] = k[1:] * xi ** k[:-1]
        rho = float(pw @ cr)
        lam1 = math.hypot(float(dpw @ cr), float(dpw @ ce)) / (h * r)
        lam2 = rho / (1.0 + r * math.cos(x0 + h * xi))
        return float(boundary_condition(TAUT, which, lam1, lam2))

    end = 1.0 if left_taut else 0.0
    lo, hi = end - 0.5, end + 0.5
    try:
        g_lo, g_hi = g(lo), g(hi)
    except (ValueError, ArithmeticError):
        return None
    if not (np.isfinite(g_lo) and np.isfinite(g_hi)) or g_lo * g_hi > 0.0:
        return None
    return x0 + h * brentq(g, lo, hi, xtol=1e-15, rtol=1e-15)


class WrinkleVertex:
    """Solves a relaxed state again with a mesh vertex at each wrinkle boundary (module notes).

    Parameters
    ----------
    tol : float
        Newton tolerance (the path's ``fe.tol``, at most 1e-11 here).
    control : fem_torus.scene.LoadParameter, optional
        The load parameter, for requested states on V or m.

    Attributes
    ----------
    solves, failures : int
        Newton solves made; states left on the path's mesh.
    """

    def __init__(self, tol: float = 1e-10, control=None):
        self.opts = LegOptions(tol=min(tol, 1e-11), max_iter=30)
        self.control = control
        self._spaces: dict = {}
        self.solves = 0
        self.failures = 0

    # -- meshes ---------------------------------------------------------------------------------
    def _space_on(self, x, order: int):
        """The space on vertices ``x``: one space per number of vertices, on a uniform mesh,
        moved there (so a state's space does not depend on the states before it)."""
        key = (x.size, order)
        cached = self._spaces.get(key)
        if cached is None:
            grid = np.linspace(0.0, math.pi, x.size)
            cached = self._spaces[key] = MeridianSpace(MeshLine(grid), order)
        return stencils_of(space_on(cached, x))

    # -- the state --------------------------------------------------------------------------------
    def __call__(self, state) -> State | None:
        """The state on a mesh with its boundaries at vertices, or None (nothing to do, or the
        solve failed: the path's state stands)."""
        law = state.law
        if not getattr(law, "relaxed", False) or state.P == 0.0:
            return None
        row = state.row()
        bounds = interior_boundaries(row)
        if not bounds:
            return None
        try:
            out = self._solve(state, bounds)
        except (SingularMatrix, ArithmeticError, ValueError, IndexError) as exc:
            log.debug("wrinkle vertex at P = %.6g: %s", state.P, exc)
            out = None
        if out is None:
            self.failures += 1
            log.debug("the state at P = %.6g keeps its boundary inside an element", state.P)
            return None
        out.kind, out.requested, out.iterations = state.kind, state.requested, state.iterations
        out.extremum = state.extremum
        if state.tangent is not None and out.tangent is None:
            # no tangent of its own (its system was singular there): the path's rates
            out.tangent, out._rate = state.tangent, state.rates()
        out.wrinkle_vertices = True
        # (its row made only now, with the path's rates in place)
        if not out.finite() or np.min(out.fields()["lam2"]) <= 0.0:
            self.failures += 1
            log.debug("the state at P = %.6g keeps its boundary inside an element (the state "
                      "on the boundary's mesh is not finite)", state.P)
            return None
        return out

    def _solve(self, state, bounds):
        from ..materials.relaxed import TAUT, regions
        from .rims import CompliantJunction, CompliantRim, NoRim, RigidJunction, RigidNodes

        rim = state.problem.rim
        base, pb, u = state.problem, state.fe_problem, state.fe_u
        engaged = rim is not None and np.any(state.active)
        rigid = isinstance(rim, RigidJunction) and engaged
        if isinstance(rim, RigidNodes) and engaged:
            return None  # the node-based rigid rim: its contact set is a set of nodes
        if rigid:
            theta_c = float(state.junction_theta)
            grid = np.append(base.space.x0, base.space.x1[-1])
            J = int(np.argmin(np.abs(grid - theta_c)))
            locked = range(J - 2, J + 3)
        else:
            grid = np.append(pb.space.x0, pb.space.x1[-1])
            locked = ()
            if isinstance(rim, CompliantJunction) and engaged:
                locked = (int(np.argmin(np.abs(grid - float(state.junction_theta)))),)
        placed = place_vertices(grid, bounds, locked)
        if placed is None:
            return None
        x, at = placed
        # which side of each boundary is taut, and the region beyond it
        codes = regions(*pb.stretches(pb.space.qp_values(u)))
        thq = pb.space.theta_q
        sides = []
        for t in bounds:
            left = codes[thq < t]
            right = codes[thq > t]
            if left.size == 0 or right.size == 0:
                return None
            cl, cr = int(left[np.argmax(thq[thq < t])]), int(right[np.argmin(thq[thq > t])])
            if (cl == TAUT) == (cr == TAUT):
                return None
            sides.append((cl == TAUT, cr if cl == TAUT else cl))
        kind = state.kind
        quantity = ON_PARAMETER.get(kind) if self.control is not None else None
        target = None if quantity is None else self.control.of(state.P, state.volume(), quantity)
        P, rho0 = state.P, float(row_rho0(state))
        prev_space, prev_u = pb.space, u
        # off the requested P (and V, m): the plane through the path state normal to the path,
        # regular at a limit point of P, of rho(0) and of V (fields on the path's mesh only)
        along, tangent_space = None, pb.space
        same_mesh = u.size == state.u.size and np.array_equal(pb.space.x0, base.space.x0)
        if kind not in ("at_P", *ON_PARAMETER) and state.tangent is not None and same_mesh:
            along = np.asarray(state.tangent, dtype=float)
        fine = system = None
        for sweep in range(_MAX_SWEEPS):
            sp = self._space_on(x, pb.space.order)
            fpb = (base if rigid else pb).like(space=sp, material=state.law)
            if rigid:
                item = RigidJunction(fpb)
            else:
                item = CompliantRim(fpb) if fpb.k is not None else NoRim(fpb)
            system = PathSystem(fpb, rim=item)
            if rigid:
                u0 = item.engaged_guess(prev_u, theta_c, space=prev_space)
            else:
                u0 = sp.interpolate_from(prev_space, prev_u)
            # the first solve from the path's state, a Newton step after each small move
            plane = None
            if along is not None:  # the path's tangent, carried to this mesh
                plane = np.append(sp.interpolate_from(tangent_space, along[:-1]), along[-1])
                plane = (plane, float(plane @ np.append(sp.interpolate_from(pb.space, u), state.P)))
            res = self._constrained(system, u0, P, rho0, kind, one_step=sweep > 0, plane=plane)
            if res is None:
                return None
            P = res[1]
            fine = State(fpb, res[0][:-1], P, active=item.copy_active())
            real_pb, real_u = fine.fe_problem, fine.fe_u
            if rigid:
                theta_c = float(fine.junction_theta)
            # the stretches at the vertices, lam1 recovered (the row's fields; no bands)
            probe = State(fpb, res[0][:-1], P, active=item.copy_active())
            probe.light = True
            fields = probe.fields()
            vp = real_pb.space.vertex_points
            recovered = (fields["lam1"][vp], fields["lam2"][vp])
            moved = 0.0
            for i, (left_taut, which) in enumerate(sides):
                j = at[i]
                root = self._root(real_pb.space, real_u, x[j], fpb.r, which, left_taut,
                                  recovered, fpb.bound if fpb.k is not None else None)
                if root is None or not x[j - 1] < root < x[j + 1]:
                    continue
                moved = max(moved, abs(root - x[j]))
                x[j] = root
            prev_space, prev_u = real_pb.space, real_u
            if moved < _VERTEX_TOL:
                break
        else:
            if moved >= _VERTEX_NEAR:
                return None
        if quantity is not None:  # a requested V or m: met by a secant on P
            res = self._on_parameter(system, fine, quantity, target, state)
            if res is None:
                return None
            fine = State(system.problem, res[0][:-1], res[1], active=system.rim.copy_active())
        fine.boundaries = [float(x[j]) for j in at]  # the last roots: within 1e-8 of the vertices
        if state.tangent is not None and kind not in RATE_KINDS:
            # its own tangent (oriented as the path's): its dP_dV has the state's accuracy;
            # a limit point or extremum keeps the path's, which defines it
            sign = 1.0 if state.tangent[-1] >= 0.0 else -1.0
            fine.tangent = system.tangent_at(np.append(fine.u, fine.P), sign=sign)
        return fine

    def _root(self, space, u, t, r, which, left_taut, recovered=None, bound=None):
        """taut_side_root at the vertex of ``space`` at theta ``t`` (``recovered``: lam1, lam2
        at the vertices; ``bound``: the compliant rim's radius, None without one)."""
        grid = np.append(space.x0, space.x1[-1])
        j = int(np.argmin(np.abs(grid - t)))
        if j in (0, grid.size - 1):
            return None
        return taut_side_root(space, u, j, r, which, left_taut, recovered, bound)

    def _constrained(self, system, u0, P, rho0, kind, one_step=False, plane=None):
        """Solve under the state's constraint (module notes, step 2): (x, P) or None.
        ``one_step``: a Newton step, a full solve if its increment is not small; ``plane``:
        the constraint (c, value) c . x = value, else P or rho(0) by the state's kind."""
        if plane is not None:
            system.constrain(plane[0], plane[1], "normal")
        elif kind in AT_RHO0_KINDS:
            system.constrain_rho0(rho0)
        else:
            system.constrain_P(P)
        x0 = np.append(u0, P)
        if one_step:
            F, J = system.evaluate(x0)
            if F is not None:
                dx = J.solve(F)
                x = x0 - dx
                if system.increment_norm(dx, x0) <= _ONE_STEP and np.all(np.isfinite(x)):
                    return x, float(x[-1])
        return self._point(system, x0)

    def _on_parameter(self, system, fine, quantity, target, state):
        """The state at c = ``target`` (c = V or m) near ``fine``: a secant on P started with
        the path's own slope dc/dP; (x, P) or None."""
        dP, dV = state.rates() if state.tangent is not None else (math.nan, math.nan)
        rate = self.control.rate_at(state.P, state.volume(), dP, dV, quantity)
        slope = rate / dP if dP else math.nan
        xs, Ps = np.append(fine.u, fine.P), fine.P
        for _ in range(8):
            at = State(system.problem, xs[:-1], Ps, active=system.rim.copy_active())
            miss = self.control.of(Ps, at.volume(), quantity) - target
            if abs(miss) <= 1e-13 * max(abs(target), 1.0):
                return xs, Ps
            if not math.isfinite(slope) or abs(slope) < 1e-12:
                return None
            Ps = Ps - miss / slope
            system.constrain_P(Ps)
            nxt = self._point(system, np.append(xs[:-1], Ps))
            if nxt is None:
                return None
            xs = nxt[0]
        return None

    def _point(self, system, x0):
        self.solves += 1
        res = solve_point(system, x0, self.opts, active=system.rim.copy_active())
        if not res.converged:
            return None
        return res.x, float(res.x[-1])


def row_rho0(state) -> float:
    """rho(0) of a state (its row's value)."""
    return state.row()["rho0"]
