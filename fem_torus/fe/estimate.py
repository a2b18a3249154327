"""A posteriori error estimate of an FE state: the same state on the uniformly refined mesh.

For a converged state u_h at pressure P, the estimator solves the same discrete problem at the
same P (at the same rho(0) for a state landed on a requested rho(0): the error of a quantity at
a fixed rho(0) is another than at a fixed P) on the mesh of the state with every element split
in two (h/2), starting from u_h
interpolated there, and compares the contract quantities Q (:data:`QUANTITIES`: the radii,
stretches and stress resultants at the equators, the largest height, the volume, the contact
angle and length) of the two states. In the asymptotic range Q_h - Q = c h^p + ..., so

.. math::

    Q_h - Q \\approx \\frac{Q_h - Q_{h/2}}{1 - 2^{-p}},

and the estimate of the state, ``err_est`` in ``path.csv``, is the largest relative one,

.. math::

    \\eta = \\max_Q \\frac{|Q_h - Q_{h/2}|}{(1 - 2^{-p}) \\max(|Q_{h/2}|, f_Q)},

f_Q the floor of ``compare.csv``'s relative differences (1e-8 for the contact quantities,
1e-12 for the radii and stretches) and, for a stress resultant, 1e-2 of the state's largest
resultant at the equators (a resultant that vanishes, T2 at the wrinkling onset, has an
error at a fixed P that is absolute). The factor 1/(1 - 2^-p) is 16/15 for the nodal order
p = 4 of taut P2 states and 8/7 for p = 3 past the wrinkling onset, where the region boundary
inside an element lowers the order: it changes the estimate by less than 15 % whatever p
is, which is why a refined solve (and not a coarsened one, Q_2h - Q_h, whose factor 1/(2^p - 1)
depends on p tenfold and whose mesh misplaces a compliant rim's penalty layer) is used.

Why a refined solve: it measures the error of every quantity the same way, at every kind of
state (free, either rim with its junction, relaxed), without a model of where the error
comes from, and it is exact in the limit. Its cost is one Newton step of twice the unknowns
per state for the smooth problems (the free and compliant ones: the interpolated state is
within the discretisation error of the refined solution, so one step leaves an error of its
square) and a Newton solve for the rigid rim, whose contact set and junction are found again
on the refined mesh (the moving junction: theta_c is an unknown there too).

States between the requested ones (``fe.error_estimate = true``) take a cheaper road where
their problem is smooth (free and compliant, on their own mesh): the refined state of the
path's previous state is carried, as its defect d = x_{h/2} - I x_h (the refined unknowns less
the prolonged ones), to start the next one from I x_h + d. Along a path d changes by a small
part of itself per step, so that one Newton step of the refined problem from there, and one
chord step with the same factors (a residual, no new tangent), reach the refined state: the
chord correction |dx_2| measures the error the Newton step left, and the state is taken
where it is below :data:`_QUICK_DONE` (the chord step then leaves about K |dx_1| |dx_2|, K
the problem's Newton constant); the full solve is made otherwise. Such a state has no
refined tangent: its ``err_est`` covers the compared quantities of
:data:`QUANTITIES` and not the slope dP/dV (each requested state's and event's estimate, what
``fe.accuracy`` and ``compare.csv`` use, covers it). Of its row only the compared quantities
are made (:meth:`.post.State.quantities`: lam1 at the two equators alone).

The refined mesh of a state is its own mesh split: the moved mesh of a gliding or moving
junction (the compliant rim's penalty acts on any mesh, so the refined problem is the plain
compliant one there); for the rigid rim the base mesh split, on which a junction item of its
own places its vertex at the state's theta_c and solves for it.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs
from skfem import MeshLine

from .assembly import MeridianSpace
from .continuation import AT_RHO0_KINDS, RATE_KINDS, LegOptions, solve_point
from .junction import space_on, stencils_of
from .linear import SingularMatrix
from .post import State
from .system import PathSystem

log = logging.getLogger(__name__)

__all__ = ["ErrorEstimator", "QUANTITIES", "richardson_factor", "estimate_of", "split_vertices"]

#: the path.csv quantities the estimate is taken over, with the floors of their relative error
QUANTITIES = {
    "rho0": 1e-12, "rho_pi": 1e-12, "eta_max": 1e-12, "l1_0": 1e-12, "l2_0": 1e-12,
    "l1_pi": 1e-12, "l2_pi": 1e-12, "T1_0": 1e-8, "T2_0": 1e-8, "T1_pi": 1e-8, "T2_pi": 1e-8,
    "l2_min": 1e-12, "volume": 1e-12, "contact_angle": 1e-8, "contact_length": 1e-8,
}  # fmt: skip

#: a first Newton correction larger than this (relative) is iterated to convergence
_ONE_STEP = 1e-4
#: a correction below this leaves an error of about K times its square (K the Newton
#: constant): the refined state is solved. One step from the prolonged state left up to 1e-8
#: (the error of a state whose own error is 1e-9 was then overestimated 30-fold: random scenes
#: on 128 elements); stopping at 1e-8 left 1.7e-9 where K ~ 1e7 (a stiffening Yeoh law at
#: lam1 ~ 3.5: an estimate of 4.4e-9 came out 7.2e-9)
_STEP_DONE = 1e-10
_STEPS = 4
#: an in-between state's refined state is the chord step's result where its correction is
#: below this (module notes)
_QUICK_DONE = 1e-9


def richardson_factor(p: float) -> float:
    """1 / (1 - 2^-p): the error of Q_h from Q_h - Q_{h/2} at order p."""
    return 1.0 / (1.0 - 2.0 ** (-p))


def split_vertices(space) -> np.ndarray:
    """The vertices of ``space``'s mesh with the midpoint of every element added."""
    v = np.append(space.x0, space.x1[-1])
    out = np.empty(2 * v.size - 1)
    out[0::2] = v
    out[1::2] = 0.5 * (v[1:] + v[:-1])
    return out


def prolong(coarse, fine, u) -> np.ndarray:
    """The unknowns on ``fine`` (the split of ``coarse``'s mesh) of the same fields as ``u``.

    Exact (the coarse polynomials are polynomials of the children): the children's output
    points are xi / 2 and 1/2 + xi / 2 of their parent, where the parent's local fields are
    evaluated and turned into the children's local unknowns, as
    :meth:`~.assembly.MeridianSpace.interpolate` does.
    """
    p = coarse.order
    xi = np.linspace(0.0, 1.0, p + 1)
    points = np.concatenate([0.5 * xi, 0.5 + 0.5 * xi])
    basis = (points[:, None] ** np.arange(p + 1)) @ coarse.poly.T  # (2 (p + 1), a)
    to_local = np.linalg.inv(fine.out_vals).T
    E = coarse.n_elements
    out = np.zeros(fine.n + 1)
    for local, index in zip(coarse.local(u), (fine.e_rho, fine.e_eta), strict=True):
        values = (local @ basis.T).reshape(2 * E, p + 1)  # (children in order, their points)
        out[index] = values @ to_local
    return out[: fine.n]


class ErrorEstimator:
    """``err_est`` of the states of one FE path (module notes).

    Parameters
    ----------
    order : int
        The element order: the nodal values converge at p = 2 order on taut states.
    tol : float
        The Newton tolerance of the refined solves (the path's ``fe.tol``).

    Attributes
    ----------
    solves : int
        Refined solves made; ``failures`` of them did not converge (their estimate is NaN).
    """

    def __init__(self, order: int, tol: float = 1e-10):
        self.order = int(order)
        self.opts = LegOptions(tol=tol, max_iter=20)
        self._spaces: dict = {}
        self._rigid: dict = {}
        self._last = None  # (key, (problem, system)) of the last smooth refined problem
        self.solves = 0
        self.failures = 0
        #: in-between states estimated by one refined step (module notes)
        self.quick = 0
        self._defect = None  # refined less prolonged unknowns of the last smooth state

    # -- the refined problem --------------------------------------------------------------------
    def _space(self, space):
        """The split of ``space``'s mesh: built once per number of vertices, moved after."""
        x = split_vertices(space)
        key = (x.size, space.order)
        cached = self._spaces.get(key)
        if cached is None:
            cached = self._spaces[key] = (MeridianSpace(MeshLine(x), space.order), x)
        built, x_built = cached
        if np.array_equal(x, x_built):
            return built
        return stencils_of(space_on(built, x))

    def refined(self, state):
        """The state solved on its refined mesh (a :class:`~.post.State`), or None."""
        from .rims import RigidJunction, RigidNodes

        rim, P, law = state.problem.rim, state.P, state.law
        self.solves += 1
        try:
            if isinstance(rim, RigidJunction | RigidNodes) and np.any(state.active):
                fine, x, system = self._rigid_solve(state, rim)
            else:
                pb = state.fe_problem
                fine, system = self._smooth(pb, law)
                self._constrain(system, state)
                x0 = np.append(prolong(pb.space, fine.space, state.fe_u), P)
                x = self._one_step(system, x0)
                self._defect = None if x is None else x - x0
        except (SingularMatrix, ArithmeticError, ValueError) as exc:
            log.debug("refined solve at P = %.6g failed: %s", P, exc)
            x = None
        if x is None:
            self.failures += 1
            return None
        st = State(fine, x[:-1], float(x[-1]), active=fine.rim.copy_active())
        st.light = True
        if state.tangent is not None and state.kind not in RATE_KINDS:
            # its own tangent: dP_dV estimated too (not where a rate along the path vanishes
            # by definition: the refined state is not at its own limit point)
            st.tangent = system.tangent_at(x, sign=1.0 if state.tangent[-1] >= 0.0 else -1.0)
        return st

    def _smooth(self, pb, law):
        """The refined problem and system of a free or compliant state's problem ``pb`` (the
        last one kept: on a fixed mesh every state of the path has the same)."""
        from .rims import CompliantRim, NoRim

        space = self._space(pb.space)
        key = (id(space), id(law), pb.k, pb.rim_rule)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        fpb = pb.like(space=space, material=law)
        item = CompliantRim(fpb) if fpb.k is not None else NoRim(fpb)
        made = (fpb, PathSystem(fpb, rim=item))
        self._last = (key, made)
        return made

    @staticmethod
    def _constrain(system, state) -> None:
        """The refined state under the state's own constraint: its rho(0) for a state landed
        on a rho(0) (the error of a quantity at a fixed rho(0) is not its error at a fixed P)
        and at a limit point of P (where a fixed P has no regular solution: the estimate
        would fall like the square root of the error), else its P."""
        if state.kind in AT_RHO0_KINDS:
            system.constrain_rho0(float(state.row()["rho0"]))
        else:
            system.constrain_P(state.P)

    def _one_step(self, system, x0):
        """Newton steps from x0 while their correction is above :data:`_STEP_DONE` (at most
        :data:`_STEPS`), iterated to convergence if the first one is large."""
        x = x0
        for i in range(_STEPS):
            F, J = system.evaluate(x)
            if F is None:
                return None
            dx = J.solve(F)
            inc = system.increment_norm(dx, x)
            x = x - dx
            if not np.all(np.isfinite(x)) or (i == 0 and inc > _ONE_STEP):
                break
            if inc <= _STEP_DONE:
                return x
        res = solve_point(system, x, self.opts)
        return res.x if res.converged else None

    def _rigid_solve(self, state, rim):
        """The rigid rim's refined state: its contact set (and junction) found again."""
        from .rims import RigidJunction, RigidNodes

        base, P = state.problem, state.P
        key = (id(base), id(state.law))
        if key not in self._rigid:
            fpb = base.like(space=self._space(base.space), material=state.law)
            item = RigidJunction(fpb) if isinstance(rim, RigidJunction) else RigidNodes(fpb)
            self._rigid = {key: (fpb, item, PathSystem(fpb, rim=item))}
        fpb, item, system = self._rigid[key]
        self._constrain(system, state)
        if isinstance(item, RigidJunction):
            # the junction vertex nearest theta_c, moved there; the fields carried over
            u = item.engaged_guess(state.fe_u, float(state.junction_theta),
                                   space=state.fe_problem.space)
            return fpb, self._one_step(system, np.append(u, P)), system
        else:
            u0 = prolong(base.space, fpb.space, state.u)
            res = solve_point(system, np.append(u0, P), self.opts,
                              active=np.zeros(item.dofs.size, dtype=bool))
        if not res.converged:
            return fpb, None, system
        return fpb, res.x, system

    def _order_of(self, state, row) -> float:
        """The order p of the state's quantities: 2 x the element order, 3 where a wrinkle
        boundary lies inside an element (``fe.wrinkle_vertex`` false)."""
        inside = row.get("relaxed") and not getattr(state, "wrinkle_vertices", False)
        return 3.0 if inside else 2.0 * self.order

    def _quick_row(self, state):
        """The row of the refined state reached from the carried defect by one Newton and one
        chord step (module notes) and that state's unknowns less the prolonged ones; None
        where the road does not apply (no defect of the same unknowns, a rigid rim, a state
        landed on a rho(0)) or does not arrive."""
        from .rims import RigidJunction, RigidNodes

        d = self._defect
        if (d is None or state.kind in AT_RHO0_KINDS
                or isinstance(state.problem.rim, RigidJunction | RigidNodes)):
            return None
        pb = state.fe_problem
        fine, system = self._smooth(pb, state.law)
        u0 = prolong(pb.space, fine.space, state.fe_u)
        if d.size != u0.size + 1:
            return None
        sp, P = fine.space, state.P
        u = u0 + d[:-1]
        with np.errstate(all="ignore"):
            ev = fine.evaluate(u, P)
            if not ev.usable():
                return None
            lu, piv, info = dgbtrf(ev.band, sp.kl, sp.ku)
            if info != 0:
                return None
            u = u - dgbtrs(lu, sp.kl, sp.ku, ev.R, piv)[0]  # the Newton step
            chord = fine.evaluate(u, P, tangent=False)
            if not chord.usable():
                return None
            du = dgbtrs(lu, sp.kl, sp.ku, chord.R, piv)[0]  # the chord step
        if not system.increment_norm(np.append(du, 0.0), np.append(u, P)) <= _QUICK_DONE:
            return None
        u = u - du
        try:
            row = State(fine, u, P, active=fine.rim.copy_active()).quantities()
        except (ArithmeticError, ValueError, IndexError):
            return None
        return row, np.append(u - u0, 0.0)

    # -- the estimate ---------------------------------------------------------------------------
    def __call__(self, state, row: dict | None = None, quick: bool = False) -> float:
        """``err_est`` of a converged state (0 at P = 0, the exact undeformed torus; NaN when
        the refined solve fails). ``row`` is the state's own row, when already made; ``quick``
        lets a state between requested ones take one refined step (module notes)."""
        if state.P == 0.0:
            return 0.0
        found = self._quick_row(state) if quick else None
        if found is not None:
            b, self._defect = found
            self.quick += 1
            a = state.row() if row is None else row
            return estimate_of(a, b, self._order_of(state, a))
        fine = self.refined(state)
        if fine is None:
            return math.nan
        a = state.row() if row is None else row
        try:
            b = fine.row()
        except (ArithmeticError, ValueError, IndexError) as exc:
            log.debug("refined state at P = %.6g: no row (%s)", state.P, exc)
            self.failures += 1
            return math.nan
        p = self._order_of(state, a)
        est = estimate_of(a, b, p)
        if state.kind in ("contact_made", "contact_lost"):
            shift = event_shift(state, a, b)
            if shift is not None:
                est = max(est, richardson_factor(p) * shift)
        return est


#: the stress resultants: a vanishing one (T2 at the wrinkling onset) is measured against this
#: part of the largest resultant of the state (its error at a fixed P is absolute, not relative)
_RESULTANTS = ("T1_0", "T2_0", "T1_pi", "T2_pi")
_RESULTANT_FLOOR = 1e-2
_SLOPE_FLOOR = 1e-2


def event_shift(state, a: dict, b: dict) -> float | None:
    """The relative change of a touch-down's or lift-off's P on the refined mesh.

    The event is where rho(pi) = a (the rim radius) on the path; the refined state at the
    same P has rho(pi) off a by delta, so its event lies at P - delta / (d rho(pi) / dP), the
    rate along the path's tangent: |delta / (d rho(pi)/dP)| / P. None without a tangent or
    where rho(pi) is not an unknown of the state's own (a junction's moved mesh).
    """
    t = state.tangent
    if t is None or state.P == 0.0:
        return None
    sp = state.problem.space
    i = int(sp.rho_index[np.argmax(sp.scalar_pos)])
    t = np.asarray(t, dtype=float)
    if i >= state.u.size or abs(state.u[i] - float(a["rho_pi"])) > 1e-9 or t[-1] == 0.0:
        return None
    rate = t[i] / t[-1]  # d rho(pi) / dP along the path
    if rate == 0.0 or not math.isfinite(rate):
        return None
    return abs((float(b["rho_pi"]) - float(a["rho_pi"])) / rate) / abs(state.P)


def estimate_of(a: dict, b: dict, p: float) -> float:
    """The largest relative Richardson estimate over :data:`QUANTITIES` of two rows: ``a`` the
    state's, ``b`` the refined state's, at order ``p`` (module notes)."""
    factor = richardson_factor(p)
    scale = _RESULTANT_FLOOR * max(abs(float(b[q])) for q in _RESULTANTS if b.get(q) is not None)
    worst = 0.0
    for q, floor in QUANTITIES.items():
        qa, qb = a.get(q), b.get(q)
        if qa is None or qb is None:
            continue
        if q in _RESULTANTS:
            floor = max(floor, scale)
        worst = max(worst, factor * abs(qa - qb) / max(abs(qb), floor))
    # the slope of the pressure-volume curve, where both have it: against 1e-2 of P / V (it
    # vanishes at a pressure maximum, where its error is absolute)
    qa, qb = a.get("dP_dV"), b.get("dP_dV")
    if qa is not None and qb is not None and math.isfinite(qa) and math.isfinite(qb):
        floor = _SLOPE_FLOOR * abs(float(b["P"])) / float(b["volume"])
        worst = max(worst, factor * abs(qa - qb) / max(abs(qb), floor, 1e-300))
    return worst
