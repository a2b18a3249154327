"""Compliant rim: a mesh refinement that follows the contact junction along the path.

A stiff compliant rim (k large) has a boundary layer at the junction theta_c (where
rho = 1 - r): inside the contact region rho falls from 1 - r to the plateau 1 - r - sigma_n/k
over a width

.. math::

    \\delta \\sim \\sqrt{T / k},

with T the membrane tension there. P2 keeps its order only while an element is a few times
narrower than delta, i.e. while k h^2 is small: at k = 1e5 the layer is ~5e-3 wide against
h = 0.012 on 256 uniform elements. Uniform refinement pays for the layer over the whole
meridian; here only the elements at the junction are refined.

The refinement
--------------
With the base mesh x_0 < ... < x_N and an anchor vertex J, the four base elements
[x_{J-1}, x_{J+3}] (one before the junction, three into the contact region, where the layer
lies) are each split into m equal parts (``fe.junction_refinement`` = m): 4 (m - 1) more
elements, the same number for every anchor, so the unknowns keep their number and band
structure. The anchor is the base vertex nearest to theta_c; it is updated after every accepted
Newton step when theta_c of the iterate has moved more than 3/4 of a base element from it
(hysteresis: after a move theta_c lies a quarter element from the new anchor), and the fields
are carried over to the new mesh by interpolation. Within one anchor the mesh is fixed, so the
residual and tangent are those of :class:`fem_torus.fe.assembly.Problem` on that mesh,
unchanged; every converged state is a solution of the discrete problem on its own mesh.

The anchor travels with the path points as their ``active`` array (the first True entry is the
anchor's node), like the rigid rim's contact set, so that a continuation step, a landing and
a resume all start from the mesh their unknowns belong to.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass

import numpy as np

from ..errors import SceneError
from ..scene import JUNCTION_BASE_ELEMENTS, MAX_JUNCTION_PARTS
from .junction import _EPS, MovingJunction, local_residual, space_on

log = logging.getLogger(__name__)

__all__ = ["FollowingRefinement", "GradedJunction", "LayerLayout", "junction_theta", "layer_layout"]


def junction_theta(problem, u, rho=None) -> float | None:
    """theta_c: the last root of rho_h = 1 - r (None when the meridian is off the rim);
    ``rho`` the output points' values of ``u``, when the caller has them."""
    sp = problem.space
    if rho is None:
        rho = sp.point_values(u)[0]
    if rho[-1] >= problem.bound:
        return None
    above = np.flatnonzero(rho >= problem.bound)
    if above.size == 0:
        return 0.0
    j = int(above[-1])
    e = int(sp.out_elem[j]) if sp.out_k[j] < sp.order else int(sp.out_elem[j]) + 1
    e = min(e, sp.n_elements - 1)
    brk = problem.junction_breaks(u, np.array([e]))[0]
    inner = brk[(brk > 0.0) & (brk < 1.0)]
    xi = float(inner[-1]) if inner.size else 0.0
    return float(sp.x0[e] + sp.h[e] * xi)


class FollowingRefinement:
    """The anchor of the junction refinement and the problems on its meshes.

    Parameters
    ----------
    problem : fem_torus.fe.assembly.Problem
        The compliant-rim problem on the base mesh (its vertices are the base vertices).
    m : int
        Each of the four base elements at the junction is split into m parts (m >= 2).

    Attributes
    ----------
    J : int
        The anchor vertex (1 <= J <= N - 3).
    active : ndarray of bool
        The anchor, encoded for the path driver: True from the anchor's node on.
    dofs : ndarray of int
        rho unknowns in position order (the encoding's length).

    Raises
    ------
    SceneError
        When the base mesh has fewer than 5 elements (``fe.junction_refinement`` names the
        problem; the scene refuses such a generated mesh before a solve).
    """

    BEFORE, AFTER = 1, 3  # base elements refined before and after the anchor

    def __init__(self, problem, m: int):
        from .assembly import MeridianSpace

        self._space_cls = MeridianSpace
        sp = problem.space
        self.m = int(m)
        self.order = sp.order
        self.base = problem
        self.vertices = np.append(sp.x0, sp.x1[-1])
        self.N = self.vertices.size - 1
        if self.N < JUNCTION_BASE_ELEMENTS:  # a mesh file (the scene checks a generated mesh)
            raise SceneError("fe.junction_refinement", f"splits the {self.BEFORE + self.AFTER} base "
                             f"elements at the contact junction ({self.m} parts each): it needs a "
                             f"mesh of at least {JUNCTION_BASE_ELEMENTS} elements (the mesh has "
                             f"{self.N}); use a finer mesh or fe.junction_refinement = 0")
        self.lo, self.hi = self.BEFORE, self.N - self.AFTER
        self.guarded = False  # interface of the rigid rim's active set
        self.moves = 0
        self._problems: dict[int, object] = {}
        self.J = self.hi
        self.problem = self.problem_for(self.J)
        self.dofs = np.sort(self.problem.space.rho_index)
        self.n = self.problem.n

    # -- meshes -----------------------------------------------------------------------------------
    def points(self, J: int) -> np.ndarray:
        """Vertices of the mesh anchored at J."""
        x = self.vertices
        a, b = J - self.BEFORE, J + self.AFTER
        parts = [x[:a]]
        for e in range(a, b):
            parts.append(np.linspace(x[e], x[e + 1], self.m + 1)[:-1])
        parts.append(x[b:])
        return np.concatenate(parts)

    def problem_for(self, J: int):
        """The compliant-rim problem on the mesh anchored at J (made once per anchor)."""
        pb = self._problems.get(J)
        if pb is None:
            from .mesh import mesh_from_points

            space = self._space_cls(mesh_from_points(self.points(J)), self.order)
            pb = self.base.like(space=space)
            pb.rim = self
            self._problems[J] = pb
        return pb

    def anchor_node(self, J: int) -> int:
        """Output-point index of the anchor vertex on its own mesh."""
        return self.order * (J + (self.m - 1) * self.BEFORE)

    # -- the anchor as a path point's "active" array --------------------------------------------
    @property
    def active(self) -> np.ndarray:
        return np.arange(self.dofs.size) >= self.anchor_node(self.J)

    @active.setter
    def active(self, value) -> None:
        value = np.asarray(value, dtype=bool)
        if value.any():
            self._switch(self.anchor_of(value))

    def _switch(self, J: int) -> None:
        """Make J the anchor; the assembly time and calls move with it (for the statistics)."""
        new = self.problem_for(J)
        if new is not self.problem:
            new.timer += self.problem.timer
            new.calls += self.problem.calls
            self.problem.timer, self.problem.calls = 0.0, 0
        self.J, self.problem = J, new

    def anchor_of(self, active) -> int:
        first = int(np.flatnonzero(np.asarray(active, dtype=bool))[0])
        return int(first // self.order - (self.m - 1) * self.BEFORE)

    def reset_history(self) -> None:
        """Interface of the rigid rim's active set: nothing to forget."""

    def nearest_anchor(self, theta_c: float) -> int:
        J = int(np.argmin(np.abs(self.vertices - theta_c)))
        return int(min(max(J, self.lo), self.hi))

    # -- the update ---------------------------------------------------------------------------------
    def transfer(self, u, J_old: int, J_new: int) -> np.ndarray:
        """Unknowns on the mesh anchored at J_new carrying the fields of ``u`` (anchor J_old)."""
        old = self.problem_for(J_old).space
        return self.problem_for(J_new).space.interpolate_from(old, u)

    def update(self, u) -> bool:
        """Move the anchor toward theta_c of ``u`` (in place); True when it moved."""
        theta_c = junction_theta(self.problem, u)
        if theta_c is None:
            return False
        J = self.J
        h = self.vertices[min(J + 1, self.N)] - self.vertices[J]
        if abs(theta_c - self.vertices[J]) <= 0.75 * h:
            return False
        J_new = self.nearest_anchor(theta_c)
        if J_new == J:
            return False
        u[:] = self.transfer(u, J, J_new)
        self._switch(J_new)
        self.moves += 1
        log.debug("junction refinement moved to vertex %d (theta_c = %.6g)", J_new, theta_c)
        return True

    def junction_of(self, active) -> int:
        return self.anchor_of(active)


#: most parts per base element of the automatic refinement (k ~ 1.4e8 on 128 elements), and
#: of an explicit ``fe.junction_refinement`` (the scene's bound)
MAX_PARTS = MAX_JUNCTION_PARTS
#: a layer at least this wide (k <= 400 m) is a soft rim's: never refined by "auto"
MAX_LAYER = 0.05


def default_refinement(k: float | None, modulus: float, h: float, order: int) -> int:
    """``fe.junction_refinement = -1`` (auto): parts per element so that delta / h_sub >= 2.

    delta = sqrt(m / k), the layer width of the penalty: m is the law's small-strain modulus
    (``Material.modulus``, mu0 / 2: 1 + C2 for Mooney-Rivlin) over the rim's stiffness; h the
    largest base element. No refinement without a rim; for a soft rim (delta >=
    :data:`MAX_LAYER`, whatever the mesh: k = 20 keeps its discretisation); while the layer
    spans two base elements or more (h <= delta / 2); a layer one to two elements wide takes
    3 parts (k = 1e3 on 128 elements); or when it would take more
    than :data:`MAX_PARTS` parts (k >~ 1.4e8 on 128 elements). A layer that thin is left
    to the nodal rim rule, the rigid rim's constraint (:func:`fem_torus.fe.path.rim_rule`):
    the fields are then within O(1/k) of the rigid rim's but the junction is first order in
    h (measured 5e-4 in the contact length at k = 1e8 on 128 elements without refinement).
    The refined elements take the rim rule of their own size, the split Gauss rule while
    k h_sub^2 <= 50 m. Measured on the paper's compliant scene, 128 P2 base elements,
    P = 1, 2, 4, against the shooting reference (largest relative difference of the path
    quantities): k = 1e6 (44 parts) 1.5e-6, k = 1e7 (137 parts) 8.5e-7 where the base mesh
    alone gives 2e-2 and 7e-3. An explicit ``fe.junction_refinement`` refines any rim.
    """
    if k is None:
        return 0
    delta = math.sqrt(modulus / k)
    if delta >= MAX_LAYER:
        return 0
    m = math.ceil(h / (0.5 * delta))
    # a layer of 1 to 2 elements' width takes 3 parts (2 left 2e-5 in the contact length of
    # a random Ogden scene at k = 6.1e3, 3 gave 1.1e-6; unrefined it was 2.1e-5)
    return max(int(m), 3) if 2 <= m <= MAX_PARTS else 0


# -- the gliding junction -----------------------------------------------------------------------------
#: element size ratio of the free side's mesh at the gliding junction
LAYER_RATIO = 1.5
#: the layer mesh's first element is this many times thinner than the layer width delta
LAYER_RESOLUTION = 4.0
#: the contact side's elements grow like exp(s / (LAYER_GROWTH delta)) as the layer fades
LAYER_GROWTH = 6.0
#: the gliding junction serves every rim whose layer is thinner than this (k > 16 m; the
#: paper's k = 20 keeps the base mesh, which resolves its layer of width 0.25)
GLIDE_LAYER = 0.25
#: ... on a base mesh coarser than this (the junction inside an element costs the contact
#: length 2e-5 at k = 1e2 on 128 elements), or finer but with elements wider than half the
#: layer. A fine mesh that resolves the layer keeps it: there the junction crosses several
#: base elements per continuation step, more than a gliding vertex may move in one
#: (2048 elements at k = 1e5 took 246 steps gliding, 44 on the base mesh)
GLIDE_COARSE = 0.01


@dataclass(frozen=True)
class LayerLayout:
    """The element sizes of the gliding junction's meshes (see :class:`GradedJunction`).

    Attributes
    ----------
    sizes : tuple of float
        Nominal element sizes on the contact side, from the junction on; they add up to
        ``reach`` base elements.
    free : tuple of float
        Nominal element sizes on the free side, from the junction back; they add up to one
        base element.
    reach : int
        The contact side ends ``reach`` base vertices after the junction's anchor vertex.
    """

    sizes: tuple
    free: tuple
    reach: int

    @property
    def m(self) -> int:
        return len(self.sizes)


def _fill(span: float, grow) -> list:
    """Element sizes from 0 to ``span``, each ``grow(s, size)`` from the distance s covered and
    the size before; a sliver at the end is merged into the element before it."""
    sizes: list = []
    s = 0.0
    size = None
    while s < span * (1.0 - 1e-12):
        size = min(grow(s, size), span - s)
        sizes.append(size)
        s += size
    if len(sizes) > 1 and sizes[-1] < 0.5 * sizes[-2]:
        last = sizes.pop()
        sizes[-1] += last
    return sizes


def layer_layout(k: float | None, modulus: float, h: float, ratio: float = LAYER_RATIO,
                 resolution: float = LAYER_RESOLUTION,
                 growth: float = LAYER_GROWTH) -> LayerLayout | None:
    """The gliding junction's layout for a compliant rim of stiffness k (None: not needed).

    delta = sqrt(m / k) is the penalty layer's width (m the law's small-strain modulus,
    ``Material.modulus``; h the largest base element). On the contact side the layer's depth
    falls like exp(-s / delta), so an element may grow as the layer it has to follow fades
    (the P2 error of an element of size h_i in the layer is ~ (h_i / delta)^3 exp(-s / delta);
    a growth like exp(s / (3 delta)) left 1.2e-8 in rho 7 delta past the junction at k = 1e6,
    1.4e-6 in the contact angle, exp(s / (6 delta)) 8e-7):

    .. math::

        h_i = \\min\\left(\\frac{\\delta}{\\text{resolution}} \\, e^{s_i / (g \\delta)}, \\; h\\right),

    s_i the distance of the element from the junction, g = ``growth``. That takes about
    g resolution elements (two dozen) to reach h, then base-sized ones: the contact side
    spans ``reach`` base elements, enough to
    hold the part where the sizes are below h (at least 2). The free side has no layer; it is
    graded geometrically (ratio q) over one base element, so that a vertex placed a few delta
    off the junction during Newton's iterations still holds the layer (see the class notes).
    The number of elements grows like log(h / delta), i.e. like log k. None for a rim whose
    layer is at least :data:`GLIDE_LAYER` wide, and for a base mesh finer than
    :data:`GLIDE_COARSE` whose elements are at most half the layer's width.
    """
    if k is None:
        return None
    delta = math.sqrt(modulus / k)
    if delta >= GLIDE_LAYER or (h <= 0.5 * delta and h <= GLIDE_COARSE):
        return None
    first = min(delta / resolution, h)
    grow = growth * delta
    graded = grow * math.log(h / first)  # where the contact side's sizes reach h
    reach = max(2, math.ceil(graded / h) + 1)
    cap = math.log(h / first)
    sizes = _fill(reach * h, lambda s, _prev: h if s / grow >= cap else first * math.exp(s / grow))
    free = _fill(h, lambda _s, prev: first if prev is None else min(prev * ratio, h))
    return LayerLayout(tuple(sizes), tuple(free), reach)


def _fractions(sizes) -> np.ndarray:
    """Vertex fractions 0 = g_0 < ... < g_m = 1 of elements in the proportions ``sizes``."""
    c = np.cumsum(np.asarray(sizes, dtype=float))
    return np.concatenate([[0.0], c / c[-1]])


class GradedJunction(MovingJunction):
    """Compliant rim: the contact junction as a mesh vertex, graded meshes on both sides.

    The penalty layer of a stiff compliant rim lies on the contact side of the junction
    theta_c, where rho falls from a (the rim radius) to the plateau a - sigma_n / k over a
    width delta ~ sqrt(T / k). A mesh refined at a fixed place must resolve the layer wherever
    the junction may travel, and a junction that crosses the nodes of a fixed mesh moves the
    layer's profile across them: a nonlinear change that limits every continuation step to
    about delta (the cost of :class:`FollowingRefinement` grows like sqrt(k)). Here the
    junction is a mesh vertex at theta_c, an unknown (as the rigid rim's
    :class:`~fem_torus.fe.junction.MovingJunction`), and the meshes on both sides of it are
    graded toward it (:func:`layer_layout`); they glide with the junction, so the layer stands
    still in the mesh and the path is as smooth as a soft rim's.

    Equations
    ---------
    With the anchor J (the base vertex near theta_c) the vertices are x_0 .. x_{J-1}, then the
    free side x_{J-1} + (theta_c - x_{J-1}) f_i (elements shrinking toward the junction in the
    layout's proportions, reversed), theta_c, the contact side theta_c + (x_{J+R} - theta_c)
    g_i (the layout's proportions; R its reach), and x_{J+R} .. x_N. Nearer to pi the contact
    side ends at pi with as many fewer elements as base elements are missing, so every
    anchor's mesh has the same elements and unknowns. The unknowns are the nodal values of
    (rho, eta) with rho = a known at the junction vertex and theta_c in its slot; the
    equations are all Galerkin rows of the compliant problem on the moved mesh,

    .. math::

        R_a\\big(u, \\theta_c\\big) = 0 \\quad \\text{for every row } a .

    The Jacobian is the tangent on the moved mesh with the column of the junction's rho
    replaced by dR/dtheta_c at fixed nodal values (the residuals of the elements that move,
    both graded sides: :meth:`column`), a dense column solved with the band factors by
    Sherman-Morrison
    (:class:`fem_torus.fe.linear.BorderedBand`). The junction passes to the neighbouring
    anchor when theta_c leaves x_J + [-0.8, 0.3] h, the fields carried over by interpolation,
    as for the rigid rim.

    Why both sides are graded: the junction condition rho(theta_c) = a is flat on the contact
    side, where rho - a is at most sigma_n / k. A vertex placed a few delta off the junction
    puts the layer into whichever neighbouring element is coarse, whose error there is as
    large as the layer's depth: with only the contact side graded, the discrete problem had a
    second root 6 delta past the junction (k = 1e7, P = 2), which continuation found. With
    both sides graded rho(theta_c) - a is monotone across the layer and the root is the
    junction.

    Parameters
    ----------
    problem : fem_torus.fe.assembly.Problem
        The compliant problem on the base mesh (P1 or P2 Lagrange elements).
    layout : LayerLayout
        The graded elements.

    Attributes
    ----------
    topology : Problem
        The problem on the mesh of the disengaged rim (anchor N - 1, theta_c half the last
        base element from pi): its unknowns' layout is every anchor's.
    base : Problem
        The problem on the base mesh (the first guess of a state at a fixed pressure).
    """

    def __init__(self, problem, layout: LayerLayout):
        from .assembly import MeridianSpace
        from .mesh import mesh_from_points

        sp = problem.space
        if sp.order not in (1, 2):
            raise ValueError("the gliding junction needs a Lagrange element of order 1 or 2")
        self.base = problem
        self.p = sp.order
        self.bound = float(problem.bound)
        self.vertices = np.append(sp.x0, sp.x1[-1])
        self.n_elements = self.N = self.vertices.size - 1
        self.layout = layout
        self.reach = int(layout.reach)
        if self.N < max(JUNCTION_BASE_ELEMENTS, self.reach + 2):
            raise SceneError("fe.junction_refinement", f"the gliding junction needs a mesh of at "
                             f"least {max(JUNCTION_BASE_ELEMENTS, self.reach + 2)} elements (the "
                             f"mesh has {self.N}); use a finer mesh or fe.junction_refinement = 0")
        self.m = layout.m
        self._g: dict[int, np.ndarray] = {}
        # the free side [x_{J-1}, theta_c], graded toward the junction
        self._free = 1.0 - _fractions(layout.free)[::-1]
        self.shift = len(layout.free) - 1  # the junction vertex follows the free side's vertices
        self.J = self.N - 1
        self.guarded = False
        self.moves = 0
        self.band = (-0.8, 0.3)
        self._cache = None
        rest = self.vertices[-1] - 0.5 * (self.vertices[-1] - self.vertices[-2])
        space = MeridianSpace(mesh_from_points(self.points(self.N - 1, rest)), self.p)
        self.topology = problem.like(space=space, rim_rule="split")
        self.dofs = np.sort(space.rho_index)

    # -- meshes -----------------------------------------------------------------------------------
    def _layer(self, J: int):
        """(fractions of the contact side, its end vertex in the base mesh) for anchor J.

        The contact side ends at x_{J + reach}; nearer to pi it ends there with fewer
        elements, so that every anchor's mesh has the same number of elements.
        """
        end = min(J + self.reach, self.N)
        count = self.m - (J + self.reach - end)  # fewer when the contact side ends at pi
        g = self._g.get(count)
        if g is None:
            g = self._g[count] = _fractions(self.layout.sizes[:count])
        return g, end

    def points(self, J: int, theta_c: float) -> np.ndarray:
        """Vertices of the mesh with the junction at theta_c, anchor J."""
        g, end = self._layer(J)
        x = self.vertices
        free = x[J - 1] + (theta_c - x[J - 1]) * self._free
        if self._short(J):
            g = self._last_fractions(g.size - 1, x[end] - theta_c)
        layer = theta_c + (x[end] - theta_c) * g
        return np.concatenate([x[: J - 1], free[:-1], layer, x[end + 1:]])

    def _short(self, J: int) -> bool:
        """Whether anchor J's contact side ends at pi short of its reach (its fractions then
        follow the span, :meth:`_last_fractions`)."""
        return J + self.reach > self.N

    def _last_fractions(self, count: int, span: float) -> np.ndarray:
        """The contact side's fractions between a junction near pi and pi itself.

        Scaling the nominal sizes into a short contact region would shrink the first element
        far below the layer's resolution (1e-6 for C = 2e-3 at k = 1e8, where Newton stalled
        on the rounding of such elements); instead the first element keeps the layout's
        size and the others grow geometrically, in the ratio q that fills the span,
        first (q^count - 1) / (q - 1) = span (uniform when the span is shorter than count
        first elements). q changes smoothly with theta_c, and so does the mesh.
        """
        first = self.layout.sizes[0]
        if count <= 1 or span <= count * first * (1.0 + 1e-9):
            return np.linspace(0.0, 1.0, count + 1)
        target = span / first

        def filled(q):
            return count * np.log(q) - np.log1p(target * (q - 1.0)) if q != 1.0 else -1.0

        lo, hi = 1.0 + 1e-12, 2.0
        while filled(hi) < 0.0:
            hi *= 2.0
        for _ in range(60):  # bisection on log(q^count) = log(1 + target (q - 1))
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if filled(mid) < 0.0 else (lo, mid)
        return _fractions((0.5 * (lo + hi)) ** np.arange(count))

    def point_rates(self, J: int, theta_c: float) -> np.ndarray:
        """d(vertex)/d(theta_c) of the mesh of anchor J at theta_c: 1 - g_i and f_i of the
        scaled fractions; near pi, where the contact side's ratio follows its span, a central
        difference of the vertices (smooth in theta_c, exactly zero off the moving part)."""
        g, end = self._layer(J)
        if self._short(J):
            eps = 1e-7 * (self.vertices[-1] - theta_c)
            return (self.points(J, theta_c + eps) - self.points(J, theta_c - eps)) / (2.0 * eps)
        return np.concatenate([np.zeros(J - 1), self._free[:-1], 1.0 - g, np.zeros(self.N - end)])

    # -- the hooks of MovingJunction's moved(), valid() and transfer() ------------------------
    def _space_at(self, space, J: int, theta_c: float):
        return space_on(space, self.points(J, theta_c), J + self.shift)

    def _problem_on(self, problem, space):
        return problem.like(space=space, rim_rule="split")  # the penalty stays

    def _place(self, u_new, J: int, theta_c: float) -> None:
        u_new[self.slot_of(J)] = theta_c  # the contact side's rho stays the transferred field

    def column(self, pb, u_eff, P) -> np.ndarray:
        """dR/dtheta_c at fixed nodal values on the moved mesh ``pb``.

        Only the elements that move depend on theta_c. Their derivative is the complex step
        through their ends (exact to rounding: f'(x) = Im f(x + i eps) / eps, eps = 1e-30) on
        the element's own Gauss rule, also where the assembly splits an element at a root of
        rho_h - a: there the split is a fixed point xi* of the reference element (a root of
        the nodal values' polynomial), and the rim and pressure terms do not depend on the
        element's ends at all (with s d theta = |dy/dxi| d xi their integrands times the
        weight are functions of xi alone, on any rule in xi), so that the split rule
        contributes nothing and the membrane term's plain rule is the one the assembly uses.
        An element split at a wrinkled region's boundary, which moves in xi with the element,
        takes a central difference of the assembly itself on those elements alone
        (:func:`_window`), so that the column is that of the residual Newton solves (the
        complex step on the plain Gauss rule there stalled Newton where a wrinkle boundary
        crossed the junction's elements). The difference's step is 1e-4 of the smallest
        moving element: truncation ~1e-8 of the column, rounding ~1e-16 times the rows' terms
        over the step.
        """
        sp = pb.space
        J = self.J
        theta_c = float(sp.x0[J + self.shift])
        rate = self.point_rates(J, theta_c)
        moving = np.flatnonzero((rate[:-1] != 0.0) | (rate[1:] != 0.0))
        ue = np.append(u_eff, 0.0)
        cut = self._cut(pb, u_eff, moving)
        col = np.zeros(sp.n + 1)
        smooth = moving[~cut]
        if smooth.size:
            rows = np.concatenate([sp.e_rho[smooth], sp.e_eta[smooth]], axis=1)
            vals = ue[rows].astype(complex)
            x0 = sp.x0[smooth] + 1j * _EPS * rate[smooth]
            h = sp.h[smooth] + 1j * _EPS * (rate[smooth + 1] - rate[smooth])
            res = local_residual(sp, pb.r, pb.material, vals, x0, h, P, rim=(pb.bound, pb.k))
            col += np.bincount(rows.ravel(), (res.imag / _EPS).ravel(), minlength=sp.n + 1)
        if cut.any():
            elems = moving[cut]
            step = 1e-4 * float(np.min(sp.h[moving]))
            R = []
            for d in (step, -step):
                moved = self._space_at(self.problem.space, J, theta_c + d)
                R.append(pb.like(space=_window(moved, elems)).evaluate(u_eff, P, tangent=False).R)
            col[: sp.n] += (R[0] - R[1]) / (2.0 * step)
        return col[: sp.n]

    def _cut(self, pb, u_eff, elems) -> np.ndarray:
        """Which of ``elems`` the assembly splits at a wrinkled region's boundary (a relaxed
        law), as it decides."""
        cut = np.zeros(elems.size, dtype=bool)
        if getattr(pb.material, "relaxed", False):
            parts = pb._wrinkle_parts(u_eff, pb.space.qp_values(u_eff))
            if parts is not None:
                cut |= np.isin(elems, parts[0])
        return cut


def _window(space, elems):
    """A copy of ``space`` holding only the elements ``elems`` (the same unknowns): its
    residual is theirs alone. It is assembled element by element (the general path)."""
    sp = copy.copy(space)
    for name in ("x0", "x1", "h", "phi", "dphi", "wq", "theta_q", "e_rho", "e_eta",
                 "band_index"):
        setattr(sp, name, getattr(space, name)[elems])
    sp.n_elements = int(elems.size)
    sp.affine_scales = lambda: None  # the reference operators are the whole mesh's
    return sp
