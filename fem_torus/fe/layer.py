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

import logging
import math

import numpy as np

from ..errors import SceneError
from ..scene import JUNCTION_BASE_ELEMENTS, MAX_JUNCTION_PARTS

log = logging.getLogger(__name__)

__all__ = ["FollowingRefinement", "junction_theta"]


def junction_theta(problem, u) -> float | None:
    """theta_c: the last root of rho_h = 1 - r (None when the meridian is off the rim)."""
    sp = problem.space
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
