"""Rims as items: each rim of a scene is one object that the path system and driver call.

A rim item owns everything of its rim in the discrete problem: the problems it assembles on
(a refined or moved mesh), the rows it replaces in the Newton system (constraints), its update
after a Newton step (an active set, a moving vertex, a following refinement), how a state at
a fixed pressure is first found, the checkpointed state it travels with along the path (the
``active`` array of a path point), and the located event at which its contact ends or
begins. The path system (:mod:`.system`), the start (:mod:`.start`) and the states
(:mod:`.post`) call these methods and never ask which rim they hold.

======================  =================================================================
item                    rim
======================  =================================================================
:class:`NoRim`          free inflation (no rim)
:class:`CompliantRim`   the penalty (k/2) <a - rho>_+^2 per deformed area, on the base mesh
:class:`RefinedRim`     the same with the junction refinement (:mod:`.layer`)
:class:`CompliantJunction` the same with a gliding junction vertex and layer mesh (:mod:`.layer`)
:class:`RigidNodes`     rho >= a at the nodes, a primal-dual active set (:mod:`.contact`)
:class:`RigidJunction`  rho >= a with a mesh vertex at the junction (:mod:`.junction`)
======================  =================================================================

Contact that ends and begins
----------------------------
A rim state with contact angle C > 0 and the free state meet where C = 0: there the rim state
has rho(pi) = a, rho'(pi) = 0 and is a free state (the contact force vanishes with the
region). Along a rim branch C -> 0 with the free solution's rho(pi) rising through a is the
**lift-off** (event ``contact_lost``); along a free branch rho(pi) falling to a is the
**touch-down** (``contact_made``). Every item locates both as a state of the path:

* compliant rims: the penalty is part of the energy, so the path is one smooth problem
  through the event and the event is the state with rho(pi) = a (a linear target, landed on
  exactly like ``output.at_rho0``);
* the node-based rigid rim: the contact force of the inner-equator node, mu_pi / c in contact,
  continues as its gap a - rho(pi) off the rim, a continuous function of the path that changes
  sign at the event (Brent's root-find);
* the moving-junction rigid rim changes problem: its junction vertex cannot pass the inner
  equator, so the rim branch is followed to C = C_stop (a tiny fraction of the last element;
  a linear target on theta_c), and the event itself is solved on the free problem with the
  constraint rho(pi) = a, from which the path goes on free (:meth:`RigidJunction.switch`).
  A touch-down is the free problem's landing on rho(pi) = a, from which the rim problem is
  solved with theta_c = pi - C_start, and the path goes on there with C growing.

Both states of an event (the free one and the rim one) are solutions of their own discrete
problems; the free state at the event is exact for the rim too (C = 0).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from .contact import RigidActiveSet
from .continuation import ContactOnRhoPi, ContactReaction, ContactSwitch, Point, _make_state, solve_point
from .junction import MovingJunction
from .layer import FollowingRefinement, GradedJunction, junction_theta

log = logging.getLogger(__name__)

__all__ = ["NoRim", "CompliantRim", "RefinedRim", "CompliantJunction", "RigidNodes",
           "RigidJunction", "make_rim",
           "C_STOP", "C_START"]

#: the moving junction's rim branch is followed down to C = C_STOP h_last (h_last the last
#: element): nearer to the inner equator the element [theta_c, pi] is too short to assemble
#: well; the event itself is located on the free problem, exactly
C_STOP = 1e-3
#: after a touch-down the rim branch starts at C = C_START h_last
C_START = 2e-3

#: how far toward the edge of its junction vertex's window a predictor may move theta_c
WINDOW_SHARE = 0.9
#: on the rim branch a predictor toward P = 0 lowers P by at most this share of it
P_FALL = 0.5


class NoRim:
    """Free inflation: no rim terms, no constraints, nothing carried along the path.

    Parameters
    ----------
    problem : fem_torus.fe.assembly.Problem
    """

    #: whether the item ever changes its problem at a contact event
    switches = False

    #: the rim's state at a path point (None: nothing to carry; an array of the rho nodes
    #: for the rims that carry one)
    active = None

    def __init__(self, problem):
        #: the discrete problem of the current mesh
        self.problem = problem
        problem.rim = self

    # -- the problems ---------------------------------------------------------------------------
    def problems(self) -> list:
        """Every problem of the item (the law of each is changed at the wrinkling onset)."""
        return [self.problem]

    def forget(self) -> None:
        """Drop problems made from an earlier law (after :meth:`problems` changed it)."""

    # -- the path point's rim state ---------------------------------------------------------
    @property
    def n_active(self) -> int:
        """Length of :attr:`active` (0 when None), for checking a checkpoint."""
        return 0

    def copy_active(self):
        a = self.active
        return None if a is None else a.copy()

    def restore(self, active) -> None:
        """Restore the rim state of a path point before a solve from it."""
        if active is not None:
            self.active = np.array(active, dtype=bool)
            self.reset_history()

    def step_limit(self, x, t) -> float:
        """The longest continuation step from ``x`` along ``t`` the item allows (inf: none;
        a junction's window, :meth:`_Junction.step_limit`)."""
        return math.inf

    def rebase(self, system, x, t, ds):
        """The path point (x, t) carried to the mesh a step of ``ds`` along t predicts onto,
        or None where the item's mesh stays (:meth:`CompliantJunction.rebase`)."""
        return None

    def reset_history(self) -> None:
        """Start a new Newton solve."""

    def changed(self, a, b) -> bool:
        """Whether two path points have different contact sets (a corner of the path)."""
        return a is not None and b is not None and not np.array_equal(a, b)

    # -- the Newton system ------------------------------------------------------------------
    def evaluate(self, system, x):
        """Residual and Jacobian of the system at x (see :meth:`.system.PathSystem.assemble`)."""
        return system.assemble(self.problem, x)

    def update(self, system, x) -> bool:
        """Semi-smooth update after a Newton step; True when the equations changed."""
        return False

    def solve_at(self, system, x0, opts):
        """Newton solve of the system's current constraint (a fixed P) from x0."""
        return solve_point(system, x0, opts, active=self.copy_active())

    # -- the start ----------------------------------------------------------------------------
    def nodal(self, problem):
        """The node-based item of the same rim on another problem (a coarse mesh's guess)."""
        return NoRim(problem)

    def clip(self, u):
        """A guess made to respect the rim (rho >= a where it is a constraint)."""
        return u

    # -- states -------------------------------------------------------------------------------
    def realise(self, problem, u, active):
        """(problem, unknowns, theta_c) of a state: the mesh its unknowns live on."""
        return problem, u, None

    def contact_nodes(self, active):
        """The nodes held on a rigid rim (None for a rim without nodal constraints)."""
        return None

    # -- contact events -----------------------------------------------------------------------
    def contact_targets(self, reverse: bool = False) -> list:
        """The path targets of the rim's contact events (none without a rim)."""
        return []

    def switch(self, system, end, opts):
        """Change problem at a contact event located at ``end`` (see :class:`RigidJunction`)."""
        raise NotImplementedError


class CompliantRim(NoRim):
    """The compliant rim on the base mesh: its penalty term is part of the problem's energy."""

    def nodal(self, problem):
        return CompliantRim(problem)

    def contact_targets(self, reverse: bool = False) -> list:
        return [ContactOnRhoPi(value=self.problem.bound, reverse=reverse)]


class RefinedRim(FollowingRefinement, CompliantRim):
    """The compliant rim with the base elements at its junction refined (:mod:`.layer`).

    The anchor of the refinement is the path point's ``active`` array.
    """

    def __init__(self, problem, m: int):
        FollowingRefinement.__init__(self, problem, m)
        problem.rim = self

    def problems(self) -> list:
        return [self.base, *self._problems.values()]

    def nodal(self, problem):
        return CompliantRim(problem)

    @property
    def n_active(self) -> int:
        return self.dofs.size

    def update(self, system, x) -> bool:
        return FollowingRefinement.update(self, x[: system.n].view())  # in place, onto the new mesh

    def solve_at(self, system, x0, opts):
        # x0 lives on the current anchor's mesh; a failed solve returns to that mesh, so that
        # the next guess is made on it
        J0 = self.J
        res = solve_point(system, x0, opts, active=self.active)
        if not res.converged:
            self._switch(J0)
        return res

    def realise(self, problem, u, active):
        if active is None or not np.any(active):
            return problem, u, None
        return self.problem_for(self.anchor_of(active)), u, None


class _Rigid(NoRim):
    """What the two rigid rims share: the constraint rho >= a at the rho nodes (``dofs``)."""

    @property
    def n_active(self) -> int:
        return self.dofs.size

    def nodal(self, problem):
        return RigidNodes(problem)

    def clip(self, u):
        u = np.array(u, dtype=float, copy=True)
        u[self.dofs] = np.maximum(u[self.dofs], self.bound)
        return u

    def contact_nodes(self, active):
        return None if active is None else np.asarray(active, dtype=bool)


class RigidNodes(RigidActiveSet, _Rigid):
    """The rigid rim rho >= a at the rho nodes of a fixed mesh (primal-dual active set).

    Parameters
    ----------
    problem : fem_torus.fe.assembly.Problem
        The free problem (no penalty term); ``problem.bound`` is the rim radius a.
    """

    def __init__(self, problem):
        sp = problem.space
        dofs = np.sort(sp.rho_index)
        stiffness = 8.0 * problem.material.modulus / problem.r**2
        NoRim.__init__(self, problem)
        RigidActiveSet.__init__(self, dofs, problem.bound, stiffness * sp.mass[dofs])

    def evaluate(self, system, x):
        pb = self.problem
        act = self.dofs[self.active]
        return system.assemble(pb, x, fixed=act, fixed_values=np.full(act.size, self.bound))

    def update(self, system, x) -> bool:
        return RigidActiveSet.update(self, x[: system.n], system.unconstrained_residual(x))

    def solve_at(self, system, x0, opts):
        return solve_point(system, x0, opts, active=np.zeros(self.dofs.size, dtype=bool))

    def contact_targets(self, reverse: bool = False) -> list:
        return [ContactReaction(reverse=reverse)]

    def contact_function(self, system, x) -> float:
        """mu_pi / c_pi in contact, a - rho(pi) off it: > 0 in contact, continuous through 0."""
        i = self.dofs.size - 1
        u = x[: system.n]
        if self.active[i]:
            return float(system.unconstrained_residual(x)[self.dofs[i]]) / float(self.c[i])
        return float(self.bound - u[self.dofs[i]])


class _Junction:
    """What the two rims with a junction vertex share: engaged on the rim problem, or
    disengaged on the free one, and the change of problem at a contact event.

    Off the rim (after a lift-off, or before a touch-down) the item is *disengaged*: the
    problem is the free one and :attr:`active` is all False. The path point's ``active``
    array carries which problem the point belongs to.
    """

    switches = True

    # -- the rim state of a point -----------------------------------------------------------
    @property
    def active(self) -> np.ndarray:
        if not self.engaged:
            return np.zeros(self.dofs.size, dtype=bool)
        return MovingJunction.active.fget(self)

    @active.setter
    def active(self, value) -> None:
        value = np.asarray(value, dtype=bool)
        self.engaged = bool(value.any())
        MovingJunction.active.fset(self, value)

    def forget(self) -> None:
        self._cache = None  # its moved problem is made again from the relaxed one

    def step_limit(self, x, t) -> float:
        """The longest step ds whose predictor x + ds t keeps theta_c inside the window of
        the junction vertex (:data:`WINDOW_SHARE` of the way to its edge); inf off the rim
        or where the tangent does not move theta_c.

        A predictor past the window is no point of the moved mesh (its vertices would
        cross): its trial fails before any evaluation, and the step halved after it leaves
        the path at half its step length for several steps (fast junctions of soft rims).
        """
        if not self.engaged:
            return math.inf
        cap = math.inf
        P, dP = float(x[-1]), float(t[-1])
        if P > 0.0 and dP < 0.0:
            # toward P = 0 the contact region shrinks to a point, its angle a power of P: a
            # predictor linear in arc length over P falling tenfold misses the junction
            cap = P_FALL * P / -dP
        slot = self.slot_of(self.J)
        rate, theta = float(t[slot]), float(x[slot])
        lo, hi = self.window()
        room = hi - theta if rate > 0.0 else theta - lo
        if rate == 0.0 or room <= 0.0:
            return cap
        return min(cap, WINDOW_SHARE * room / abs(rate))

    def update(self, system, x) -> bool:
        if not self.engaged:
            return False
        # in place: the unknowns are carried over to the new junction vertex
        return MovingJunction.update(self, self.problem, x[: system.n].view())

    def _vertex_for(self, theta_c: float) -> int:
        J = int(np.argmin(np.abs(self.vertices - theta_c)))
        return min(max(J, 1), self.n_elements - 1)

    def engaged_guess(self, u_guess, theta_c, space=None):
        """The rim problem's unknowns carrying fields ``u_guess`` (on ``space``) with the
        junction at ``theta_c``: the vertex nearest it, theta_c kept inside its window. The
        item is engaged there."""
        J = self._vertex_for(theta_c)
        lo, hi = self.window(J)
        if not lo < theta_c < hi:
            theta_c = 0.5 * (self.vertices[J] + hi)
        u = self.transfer(self.problem, u_guess, None, J, theta_c, space=space)
        self.J, self.engaged = J, True
        return u

    def _engage_at(self, system, u_guess, P, theta_c, opts, space=None):
        """Solve the rim problem from :meth:`engaged_guess`."""
        u = self.engaged_guess(u_guess, theta_c, space=space)
        return solve_point(system, np.append(u, P), opts, active=self.active)

    # -- states -------------------------------------------------------------------------------
    def realise(self, problem, u, active):
        if active is None or not np.any(active):
            return problem, u, None
        return self.moved(problem, u, self.junction_of(active))

    # -- contact events -----------------------------------------------------------------------
    def h_last(self) -> float:
        return float(self.vertices[-1] - self.vertices[-2])

    def contact_targets(self, reverse: bool = False) -> list:
        return [ContactSwitch(rim=self, reverse=reverse)]

    def switch(self, system, end, opts):
        """Change problem at a contact event: ``end`` is the state where the leg stopped.

        Engaged (the rim branch stopped at C = C_STOP h_last): the event is the free problem's
        state with rho(pi) = a, solved from ``end``; the path goes on free from it. Disengaged
        (the free branch landed on rho(pi) = a): the event is ``end`` itself, and the path goes
        on on the rim problem from its state with theta_c = pi - C_START h_last (P free).

        Returns
        -------
        (event, first, kind)
            The event's :class:`~.continuation.Point` on the problem the path leaves or enters,
            the first point of the next leg (the same for a lift-off), and "lost" / "made";
            None when no such state is found.
        """
        n = system.n
        pi_dof = int(self.dofs[-1])
        self.restore(end.active)  # the problem and junction vertex of the point
        if self.engaged:
            J = self.J
            moved, u_eff, _tc = self.moved(self.problem, end.x[:n], J)
            # back onto the free problem's mesh: the fields interpolated at its nodes
            u0 = self.problem.space.interpolate_from(moved.space, u_eff)
            self.engaged = False
            system.constrain_dof(pi_dof, self.bound)
            res = solve_point(system, np.append(u0, end.x[n]), opts, active=self.active)
            if not res.converged:
                self.engaged = True
                self.J = J
                log.info("lift-off: no free state with rho(pi) = %g near P = %.6g: %s",
                         self.bound, end.P, res.reason)
                return None
            t = system.tangent(res.J, previous=end.t)
            if t[pi_dof] < 0.0:
                t = -t  # the free branch goes on with rho(pi) rising off the rim
            st = _make_state(system, res)
            event = Point(res.x.copy(), t, st, st.active)
            return event, event, "lost"
        # touch-down: end is the free state on rho(pi) = a
        J = self.n_elements - 1
        C = C_START * self.h_last()
        theta_c = math.pi - C
        self.J, self.engaged = J, True
        u = self.transfer(self.problem, end.x[:n], None, J, theta_c)
        slot = self.slot
        system.constrain_dof(slot, theta_c)
        res = solve_point(system, np.append(u, end.x[n]), opts, active=self.active)
        if not res.converged:
            self.engaged = False
            log.info("touch-down: no rim state with C = %.3g near P = %.6g: %s", C, end.P,
                     res.reason)
            return None
        t = system.tangent(res.J, previous=end.t)
        if t[slot] > 0.0:
            t = -t  # theta_c falls: the contact region grows
        st = _make_state(system, res)
        first = Point(res.x.copy(), t, st, st.active)
        return end, first, "made"


class RigidJunction(_Junction, MovingJunction, _Rigid):
    """The rigid rim rho >= a with a mesh vertex at the junction theta_c, an unknown."""

    def __init__(self, problem):
        MovingJunction.__init__(self, problem.space, problem.bound)
        NoRim.__init__(self, problem)
        self.engaged = True

    # -- the Newton system ------------------------------------------------------------------
    def evaluate(self, system, x):
        if not self.engaged:
            return system.assemble(self.problem, x)
        return system.assemble_moving(self, x)

    def solve_at(self, system, x0, opts):
        """First the node-based rim, then the junction.

        The node-based active set finds the contact region from any guess; its first contact
        node, half an element back toward the free side, is the first guess of theta_c. Without
        contact (a rim below the inner equator) the state is the free one, disengaged.
        """
        from .system import PathSystem  # the system module imports this one

        pb = self.problem
        nodal_pb = pb.like()  # its own problem: this one keeps this item as its rim
        nodal = PathSystem(nodal_pb, rim=RigidNodes(nodal_pb))
        nodal.constrain(system.c, system.value, system.kind)
        res = solve_point(nodal, x0, opts, active=np.zeros(nodal.rim.dofs.size, dtype=bool))
        if not res.converged:
            return res
        if not nodal.rim.active[-1]:
            self.engaged = False  # no contact: the free state (solved again on this system)
            return solve_point(system, res.x, opts, active=self.active)
        sp = pb.space
        first = int(np.flatnonzero(~nodal.rim.active)[-1]) + 1
        theta_c = float(sp.theta[first] - 0.5 * (sp.theta[first] - sp.theta[first - 1]))
        return self._engage_at(system, res.x[:-1], res.x[-1], theta_c, opts)


class CompliantJunction(_Junction, GradedJunction, CompliantRim):
    """The compliant rim with its junction a mesh vertex and a graded layer mesh behind it
    (:class:`fem_torus.fe.layer.GradedJunction`): for a stiff rim, whose penalty layer is
    thinner than the base elements.

    Disengaged (no contact, rho(pi) > a) the problem is the compliant one on the mesh of
    :attr:`problem` (the layer mesh parked at the inner equator), whose penalty is then
    inactive: the lift-off and touch-down are those of the rigid rim's junction vertex.
    """

    def __init__(self, problem, layout):
        GradedJunction.__init__(self, problem, layout)
        NoRim.__init__(self, self.topology)
        self.engaged = True

    @property
    def n_active(self) -> int:
        return self.dofs.size

    def problems(self) -> list:
        return [self.problem, self.base]

    def nodal(self, problem):
        return CompliantRim(problem)

    def contact_nodes(self, active):
        return None

    def contact_targets(self, reverse: bool = False) -> list:
        """The up-leg changes problem at a contact event (:meth:`switch`); the down-leg, traced
        from a taut start, goes on on the problem it has: its penalty holds the membrane on the
        rim when a disengaged start meets contact below it (a torus that touches down at a
        low pressure and lifts off again before the start), the event the state with rho(pi)
        = a, as for the compliant rim on the base mesh."""
        if reverse:
            return CompliantRim.contact_targets(self, reverse=True)
        return _Junction.contact_targets(self, reverse=False)

    # -- the Newton system ------------------------------------------------------------------
    def evaluate(self, system, x):
        if not self.engaged:
            return system.assemble(self.problem, x)
        return system.assemble_gliding(self, x)

    def rebase(self, system, x, t, ds):
        """(x, t) on the previous anchor's mesh, when a predictor x + ds t would put theta_c
        below the band where the junction passes to it (:meth:`update`); else None.

        The predictor is then made on the mesh its corrector ends on. Made on this anchor's,
        it would squeeze the graded free side [x_{J-1}, theta_c] toward the window's edge and
        extrapolate the nodal values of a mesh that moves far: a poor guess of the layer,
        which Newton's method, carried to the neighbour at its first update, followed in
        line-search cuts (k = 1e7: 11 iterations and 20 cuts where the carried predictor takes
        4). Toward pi (a shrinking contact region) the contact side is the one that
        shortens, by a part of its reach only, and the anchor passes at the update as before.
        The point is carried as the update carries an iterate (theta_c below the anchor
        vertex: inside the new window); the tangent as the difference of two carried points,
        of unit length again.
        """
        if not self.engaged:
            return None
        J = self.J
        slot = self.slot_of(J)
        theta = float(x[slot])
        if not (theta < self.vertices[J] and self.below_band(J, theta + ds * float(t[slot]))):
            return None
        x_new, t_new = system.carried(self._carry(system.n, J, J - 1), x, t)
        self.J = J - 1
        self.moves += 1
        return x_new, t_new / system.wnorm(t_new)

    def _carry(self, n: int, J_old: int, J_new: int):
        """The map of unknowns (u, P) of anchor J_old's mesh onto J_new's (the fields carried)."""
        def carry(v):
            return np.append(self.transfer(self.problem, v[:n], J_old, J_new), v[n])

        return carry

    def update(self, system, x) -> bool:
        """Pass the junction to the neighbouring anchor when theta_c nears it (in place).

        The gliding meshes of two anchors place many nodes differently, so the system's
        constraint row (the arc length about the step's start, or theta_c fixed) is carried
        to the new mesh with the unknowns.
        """
        if not self.engaged:
            return False
        n = system.n
        J0 = self.J
        if not MovingJunction.update(self, self.problem, x[:n].view()):
            return False
        system.carry_constraint(self._carry(n, J0, self.J), self.slot_of(J0), self.slot_of(self.J))
        return True

    def solve_at(self, system, x0, opts):
        """First the compliant rim on the base mesh, then the junction.

        ``x0`` holds plain nodal values on the mesh of :attr:`problem` (the start's guesses:
        the undeformed torus, a coarse mesh's state). The base mesh's solution (with the rim's
        own quadrature on it) places the junction to within about an element: the last root
        of rho = a is the first guess of theta_c. Without contact the state is the
        disengaged one.
        """
        from .system import PathSystem  # the system module imports this one

        n = system.n
        P = float(x0[n])
        space, u_eff = self.problem.space, np.asarray(x0[:n], dtype=float)  # plain nodal values
        base_pb = self.base.like()
        base = PathSystem(base_pb, rim=CompliantRim(base_pb))
        base.constrain_P(P)  # the start's constraint
        u_base = base_pb.space.interpolate_from(space, u_eff)
        res = solve_point(base, np.append(u_base, P), opts)
        if not res.converged:
            res.x = np.array(x0, dtype=float)  # the caller's guess, on the caller's mesh
            return res
        theta_c = junction_theta(base_pb, res.x[:-1])
        if theta_c is None:
            self.engaged = False  # no contact: the disengaged state (solved again here)
            u = self.problem.space.interpolate_from(base_pb.space, res.x[:-1])
            return solve_point(system, np.append(u, P), opts, active=self.active)
        return self._engage_at(system, res.x[:-1], P, theta_c, opts, space=base_pb.space)


def make_rim(problem, kind: str | None, *, contact: str = "moving-node", refine: int = 0,
             layer=None):
    """The rim item of a scene's rim table on ``problem``.

    Parameters
    ----------
    problem : fem_torus.fe.assembly.Problem
        With the compliant rim's stiffness for a compliant rim, none otherwise.
    kind : {None, "compliant", "rigid"}
        The scene's ``rim.kind`` (None: free inflation). This is the only place that reads it.
    contact : {"moving-node", "active-set"}
        The rigid rim's discretisation (``fe.contact``).
    refine : int
        The compliant rim's junction refinement (parts per base element; <= 1: none).
    layer : fem_torus.fe.layer.LayerLayout, optional
        The compliant rim's gliding junction (None: none).
    """
    if kind == "rigid":
        if contact not in ("active-set", "moving-node"):
            raise ValueError(f"contact must be 'active-set' or 'moving-node' (got {contact!r})")
        return RigidJunction(problem) if contact == "moving-node" else RigidNodes(problem)
    if kind == "compliant" or problem.k is not None:
        if layer is not None:
            return CompliantJunction(problem, layer)
        return RefinedRim(problem, refine) if refine > 1 else CompliantRim(problem)
    return NoRim(problem)
