"""The FE inflation path of a scene: :func:`trace_path` and its :class:`PathResult`.

Examples
--------
>>> from fem_torus import load_scene
>>> from fem_torus.fe import trace_path
>>> result = trace_path(load_scene("paper-free-C0.3", ["fe.elements=32"]))
>>> result.completed, round(result.states[-1].row()["rho0"], 6)
(True, 4.0)
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import SceneError
from .assembly import MeridianSpace, Problem
from .continuation import LegOptions, Target, trace_leg
from .mesh import build_mesh
from .post import undeformed_state
from .start import default_P_start, taut_start
from .system import PathSystem

log = logging.getLogger(__name__)

__all__ = ["PathResult", "trace_path", "build_problem", "rim_rule"]


@dataclass
class PathResult:
    """A traced FE path.

    Attributes
    ----------
    states : list of State
        Converged states in path order (step 0 = undeformed, P = 0).
    events : list of dict
        ``kind, P, rho0, theta, detail`` (limit_point, wrinkling_onset, stopped).
    completed : bool
        The path reached its end (``path.P_max`` / ``path.rho0_max`` or the wrinkling onset
        with ``path.stop_at_wrinkling``).
    reason : str
        Why it stopped early ("" when completed).
    scene : Scene
    stats : dict
        ``wall_s, assembly_s, steps, newton_iterations, P_start, elements, order, unknowns``.
    """

    states: list = field(default_factory=list)
    events: list = field(default_factory=list)
    completed: bool = False
    reason: str = ""
    scene: object = None
    stats: dict = field(default_factory=dict)

    def rows(self) -> list[dict]:
        """path.csv rows of all states."""
        return [s.row() for s in self.states]


def build_problem(scene):
    """Mesh, space, discrete problem and path system of a scene."""
    fe = scene.fe
    rim = scene.rim
    if rim is not None and rim.kind == "rigid" and fe.order == 3:
        raise SceneError("fe.order", "the rigid rim needs a Lagrange element: order 1 or 2 "
                         "(order 3 is hierarchical)")
    mesh = build_mesh(fe)
    space = MeridianSpace(mesh, fe.order)
    k = rim.k if rim is not None and rim.kind == "compliant" else None
    problem = Problem(space, scene.torus.r, scene.material.C2, k,
                      rim_rule=rim_rule(fe.rim_quadrature, k, scene.material.C2, space))
    system = PathSystem(problem, rigid=rim is not None and rim.kind == "rigid")
    return problem, system


def rim_rule(choice: str, k: float | None, C2: float, space) -> str:
    """The compliant-rim quadrature: ``fe.rim_quadrature``, with "auto" resolved.

    Notes
    -----
    The Gauss rule split at the junction keeps the element order's accuracy for a rim of
    membrane-like stiffness. When the rim is much stiffer than the membrane at the element
    scale, k h^2 > 50 (1 + C2) (h the smallest element), the penalty acts as a constraint at
    every quadrature point of the junction element, which a polynomial cannot meet: the
    solution oscillates there and the semi-smooth Newton method cycles. The nodal rule then
    samples the gap at the nodes only -- the rigid rim's constraint, which is its k -> inf
    limit.
    """
    if choice != "auto" or k is None:
        return "split" if choice == "auto" else choice
    return "nodal" if k * float(np.min(space.h)) ** 2 > 50.0 * (1.0 + C2) else "split"


def trace_path(scene, on_state=None, on_event=None) -> PathResult:
    """Trace the FE equilibrium path of ``scene`` from P = 0 to its end.

    Parameters
    ----------
    scene : Scene
    on_state : callable, optional
        Called with every state in path order as soon as it is known (the down-leg below the
        taut start is reported when it is done, see :mod:`.start`).
    on_event : callable, optional
        Called with every event dict.

    Returns
    -------
    PathResult
    """
    wall0 = time.perf_counter()
    problem, system = build_problem(scene)
    fe, path, out = scene.fe, scene.path, scene.output
    result = PathResult(scene=scene)
    step = [0]

    def report(state):
        state.step = step[0]
        step[0] += 1
        result.states.append(state)
        if on_state is not None:
            on_state(state)

    def event(ev):
        result.events.append(ev)
        if on_event is not None:
            on_event(ev)

    opts = LegOptions(tol=fe.tol, max_iter=fe.max_iter, ds_max=fe.ds_max,
                      ds0=min(0.05, fe.ds_max))
    budget = [path.max_steps]
    report(undeformed_state(problem))

    P_star = fe.P_start if fe.P_start is not None else default_P_start(
        scene.torus.r, scene.material.C2, path.P_max)
    if path.P_max is not None:
        P_star = min(P_star, path.P_max)
    try:
        start = taut_start(system, opts, P_star)
        # the start must lie before the path's end: a low rho0_max may need a lower P*
        for _ in range(8):
            rho0 = float(start.x[system.rho0_index])
            if path.rho0_max is None or rho0 < path.rho0_max:
                break
            start = taut_start(system, opts, 0.5 * start.P)
    except RuntimeError as exc:
        result.reason = f"at P = 0, rho0 = {1 + scene.torus.r:.6g}: {exc}"
        event({"kind": "stopped", "P": 0.0, "rho0": 1 + scene.torus.r, "theta": None,
               "detail": result.reason})
        return _finish(result, system, wall0, None)
    P_star = start.P
    requested = [Target("at_P", v) for v in sorted(set(out.at_P))]
    requested += [Target("at_rho0", v) for v in sorted(set(out.at_rho0))]
    limit = Target("limit")
    wrinkle = Target("wrinkling", end=path.stop_at_wrinkling)

    # down-leg: traced from the taut start toward P_first, reported afterwards in path order
    P_first = min(fe.P_first, 0.5 * P_star)
    down_states, down_events, down = _down_leg(system, start, requested, limit, P_first, opts,
                                               budget)
    onset = _first_onset(down_states, down_events)
    if onset is not None:
        wrinkle.done = True
    for st in down_states:
        report(st)
        if path.stop_at_wrinkling and st is onset:
            for ev in down_events:
                if ev["P"] <= st.P:
                    event(ev)
            result.completed = True
            return _finish(result, system, wall0, P_star, down)
    for ev in down_events:
        event(ev)
    report(start.state)

    # up-leg, reported as it goes
    ends = []
    if path.P_max is not None:
        ends.append(Target("end_P", path.P_max, end=True))
    if path.rho0_max is not None:
        ends.append(Target("end_rho0", path.rho0_max, end=True))

    def on_item(kind, obj):
        if kind == "state":
            report(obj)
        else:
            event(obj)

    up = trace_leg(system, start, requested + ends + [limit, wrinkle], opts, direction=1.0,
                   on_item=on_item, step_budget=budget)
    result.completed = up.completed
    for tg in requested:
        if not tg.done:
            log.warning("output.%s = %g is not reached on the path", tg.kind, tg.value)
    if not up.completed:
        result.reason = up.reason
        last = result.states[-1]
        event({"kind": "stopped", "P": last.P, "rho0": last.row()["rho0"], "theta": None,
               "detail": up.reason})
    return _finish(result, system, wall0, P_star, down, up)


def _down_leg(system, start, requested, limit, P_first, opts, budget):
    """States and events of the leg from the taut start down to P_first, in path order."""
    items = []
    down_opts = LegOptions(**{**opts.__dict__, "reverse": True})
    targets = [*requested, Target("end_P", P_first, end=True), limit, Target("wrinkling")]
    leg = trace_leg(system, start, targets, down_opts, direction=-1.0,
                    on_item=lambda *item: items.append(item), step_budget=budget)
    if not leg.completed:
        log.warning("the path below P = %.4g stops at P = %.4g: %s", start.P,
                    leg.end_state.P if leg.end_state else start.P, leg.reason)
    # states below P_first exist only if the landing there failed: not part of the path
    states = [obj for kind, obj in items
              if kind == "state" and obj.P >= P_first * (1 - 1e-12)][::-1]
    events = [obj for kind, obj in items if kind == "event"][::-1]
    return states, events, leg


def _first_onset(states, events):
    """Keep only the first wrinkling onset of the down-leg in path order (lowest P).

    A first state that is already wrinkled (min T <= 0 at P_first, possible on coarse
    meshes) is its own onset.
    """
    onset = next((s for s in states if s.kind == "wrinkling_onset"), None)
    if states and states[0].tension_margin()[0] <= 0.0:
        first = states[0]
        margin, theta, which = first.tension_margin()
        if onset is not None:
            onset.kind, onset.requested = "step", False
        onset = first
        first.kind, first.requested = "wrinkling_onset", True
        events.insert(0, {"kind": "wrinkling_onset", "P": first.P,
                          "rho0": first.row()["rho0"], "theta": theta,
                          "detail": f"{which} = {margin:.3g} <= 0 at theta = {theta:.6g} "
                                    "already at the lowest pressure of the path"})
    kept, seen = [], False
    for ev in events:
        if ev["kind"] == "wrinkling_onset":
            if seen:
                continue
            seen = True
        kept.append(ev)
    events[:] = kept
    for st in states:
        if st.kind == "wrinkling_onset" and st is not onset:
            st.kind, st.requested = "step", False
    return onset


def _finish(result, system, wall0, P_star, down=None, up=None):
    problem = system.problem
    sp = problem.space
    result.stats = {
        "wall_s": time.perf_counter() - wall0,
        "assembly_s": problem.timer,
        "steps": sum(x.steps for x in (down, up) if x is not None),
        "newton_iterations": system.newton_iterations,
        "P_start": P_star if P_star is not None else math.nan,
        "elements": sp.n_elements,
        "order": sp.order,
        "unknowns": sp.n,
    }
    return result
