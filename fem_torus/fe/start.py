"""How the FE path leaves the stress-free state P = 0.

The difficulty
--------------
At P = 0 the membrane is stress-free, and a membrane without tension has no transverse
stiffness; on the torus the linear membrane problem is singular at the crown theta = pi/2,
where the meridian is horizontal (no axisymmetric inextensional motion is excluded there). The
discrete tangent at the undeformed state is therefore nearly singular, the more so the finer
the mesh (its smallest eigenvalue falls like a power of h), and the FE solution at small P has
a crown layer that a coarse mesh cannot resolve. Moreover the exact undeformed meridian
(a circle) is not a polynomial: the discrete equilibrium at P = 0 is not the undeformed state
but differs from it by the interpolation error amplified by that near-singular tangent.
Stepping up from P = 0 -- by load steps or arc length -- thus starts at a point that is not on
the discrete path, along a tangent that does not exist in the limit h -> 0.

What is done
------------
1. **A taut state at a moderate pressure.** P* (``fe.P_start``; by default
   0.6 (1 + C2) / r, a pressure with membrane strains of about 5 %, capped at half of
   ``path.P_max``) is solved at fixed pressure by Newton's method with a line search, from
   the undeformed meridian as the guess. There the tension makes the tangent well
   conditioned on every mesh. If that solve fails, the same is tried on a coarse mesh (16
   elements) whose solution, interpolated, is the guess on the real mesh; then, for a stiff
   compliant rim, with the rim stiffened from k = 100 tenfold per solve (a first Newton
   step into a rim of k = 1e8 overshoots out of the line search's reach); if that fails too,
   P* is halved (up to 6 times).
2. **Arc-length continuation both ways** from that state: *down* to ``fe.P_first`` (landed on
   exactly; 0.01 by default) and *up* to the end of the path. Along the way down the tension
   vanishes only in the limit, so every corrector solve has a regular tangent.
3. **Reporting in path order**: step 0 is the exact undeformed torus (P = 0, stretches 1,
   no stress), then the states of the down-leg from P_first upward, then the taut start
   state, then the up-leg. The down-leg is short and is reported when it is done; the up-leg
   is reported state by state as it converges.

Nothing of this enters the equations: every reported state (but step 0) is a converged
solution of the same discrete problem; only the order in which they are found differs.
"""

from __future__ import annotations

import logging

import numpy as np

from .assembly import MeridianSpace
from .continuation import LegOptions, Point
from .mesh import mesh_from_points, uniform_points
from .post import State
from .system import PathSystem

log = logging.getLogger(__name__)

__all__ = ["default_P_start", "taut_start"]

COARSE_ELEMENTS = 16


def default_P_start(r: float, modulus: float, P_max: float | None) -> float:
    """Pressure of the taut start: strains of about 5 % in the linear theory, <= P_max / 2.

    Notes
    -----
    Linear membrane theory of the torus gives T2 = P r / 2 and, with E h = 6 m (m the
    material's small-strain modulus mu0 / 2, 1 + C2 for Mooney-Rivlin), strains
    ~ P r / (12 m); 5 % gives P* = 0.6 m / r.
    """
    P = 0.6 * modulus / r
    if P_max is not None:
        P = min(P, 0.5 * P_max)
    return P


def _solve_at(system, x0, P, opts):
    """The state at the pressure P from the guess x0 (the rim item's own way to find it)."""
    system.constrain_P(P)
    x0 = np.array(x0, dtype=float)
    x0[-1] = P
    return system.rim.solve_at(system, x0, opts)


def _coarse_guess(system, P, opts):
    """Solve on a coarse uniform mesh and interpolate the result onto the system's space."""
    pb = system.problem
    sp = pb.space
    coarse = MeridianSpace(mesh_from_points(uniform_points(COARSE_ELEMENTS)), sp.order)
    cpb = pb.like(space=coarse)
    csys = PathSystem(cpb, rim=system.rim.nodal(cpb))  # the node-based rim
    res = _solve_at(csys, np.append(cpb.undeformed(), P), P, opts)
    if not res.converged:
        return None
    u = system.rim.clip(sp.interpolate_from(coarse, res.x[:-1]))
    return np.append(u, P)


def _stiffness_ladder(system, P, opts, k_soft: float = 100.0):
    """A stiff compliant rim's start: solve with k_soft, then raise k tenfold per solve.

    From the undeformed guess the first Newton step of a stiff rim (k >~ 1e6) pushes the inner
    equator deep into the rim, where the penalty force is out of all proportion, and the line
    search cannot recover. Each rung's solution penetrates the next rim only ten times as far
    as its own solution will: a few Newton steps each. Returns the guess for the real rim, or
    None.
    """
    pb = system.problem
    if pb.k is None or pb.k <= k_soft:
        return None
    x = np.append(pb.undeformed(), P)
    k = k_soft
    while k < pb.k:
        rung_pb = pb.like(k=k)
        rung = PathSystem(rung_pb, rim=system.rim.nodal(rung_pb))
        res = _solve_at(rung, x, P, opts)
        if not res.converged:
            log.info("stiffness ladder: no taut state at k = %.3g: %s", k, res.reason)
            return None
        x = res.x
        k = min(10.0 * k, pb.k)
    return x


def taut_start(system, opts: LegOptions, P_start: float, max_halvings: int = 6) -> Point:
    """Converged taut state at (or below) ``P_start`` with its path tangent (dP > 0).

    Raises
    ------
    RuntimeError
        When no taut state is found (the message says where and why).
    """
    pb = system.problem
    P = float(P_start)
    last = ""
    for _ in range(max_halvings + 1):
        res = _solve_at(system, np.append(pb.undeformed(), P), P, opts)
        if not res.converged:
            log.info("taut start at P = %.4g from the undeformed guess: %s", P, res.reason)
            for make_guess in (_coarse_guess, _stiffness_ladder):
                guess = make_guess(system, P, opts)
                if guess is not None:
                    res = _solve_at(system, guess, P, opts)
                    if res.converged:
                        break
        if res.converged:
            t = system.tangent(res.J, sign=1.0)
            active = system.rim.copy_active()
            st = State(system.problem, res.x[:-1].copy(), P, kind="step", active=active,
                       iterations=res.iterations)
            st.tangent = t
            if st.finite():
                log.info("taut start at P = %.6g (%d Newton iterations)", P, res.iterations)
                return Point(res.x.copy(), t, st, active)
        last = res.reason
        P *= 0.5
    raise RuntimeError(f"no taut starting state found down to P = {2 * P:.3g}: {last}")
