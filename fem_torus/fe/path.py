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
from functools import partial
from types import SimpleNamespace

import numpy as np

from ..errors import SceneError
from ..materials import from_spec
from ..pipeline import ResultStage
from ..results import COMPARED_EVENTS, PathResult
from ..scene import JUNCTION_BASE_ELEMENTS
from .assembly import MeridianSpace, Problem
from .checkpoint import Checkpoint
from .continuation import (
    AtP,
    AtRho0,
    ChainLimit,
    ContactSwitch,
    EndP,
    EndRho0,
    LegOptions,
    LegOutcome,
    LegPoint,
    Point,
    WrinklingOnset,
    _done,
    contact_event,
    leg_items,
    trace_leg,
)
from .control import Control, control_targets, is_end_reached
from .estimate import ErrorEstimator
from .layer import default_refinement, layer_layout
from .mesh import build_mesh
from .post import State, undeformed_state
from .rims import make_rim
from .stability import instability_targets
from .start import default_P_start, taut_start
from .system import PathSystem
from .wrinkle_vertex import WrinkleVertex

log = logging.getLogger(__name__)

__all__ = ["PathResult", "trace_path", "build_problem", "rim_rule"]


def build_problem(scene):
    """Mesh, space, discrete problem and path system of a scene."""
    fe = scene.fe
    rim = scene.rim
    if rim is not None and rim.kind == "rigid" and fe.order == 3:
        raise SceneError("fe.order", "the rigid rim needs a Lagrange element: order 1 or 2 "
                         "(order 3 is hierarchical)")
    mesh = build_mesh(fe, mesh_grading(fe, rim))
    space = MeridianSpace(mesh, fe.order)
    k = rim.k if rim is not None and rim.kind == "compliant" else None
    law = from_spec(scene.material)
    problem = Problem(space, scene.torus.r, law, k,
                      rim_rule=rim_rule(fe.rim_quadrature, k, law.modulus, space),
                      bound=scene.rim_radius)
    refine = fe.junction_refinement
    layer = None
    if refine < 0:
        # a compliant rim: the gliding junction with its graded meshes (a soft one: none)
        h = float(np.max(space.h))
        layer = layer_layout(k, law.modulus, h)
        if layer is not None and (fe.order not in (1, 2)
                                  or space.n_elements < max(JUNCTION_BASE_ELEMENTS, layer.reach + 2)):
            layer = None  # P3 (hierarchical) or a tiny mesh: the following refinement, as before
            refine = default_refinement(k, law.modulus, h, fe.order)
        else:
            refine = 0
    if refine > 1 and k is not None:
        # the rim rule of the refined elements at the junction, where the rim acts
        fine = SimpleNamespace(h=np.asarray(space.h) / refine)
        problem.rim_rule = rim_rule(fe.rim_quadrature, k, law.modulus, fine)
    item = make_rim(problem, None if rim is None else rim.kind, contact=fe.contact,
                    refine=refine if k is not None else 0, layer=layer if k is not None else None)
    system = PathSystem(problem, rim=item)
    return problem, system


#: ``fe.grading = -1`` (auto) for the rigid rim: element sizes 1.5 : 1 from theta = 0 to pi
RIGID_GRADING = 0.2


def mesh_grading(fe, rim) -> float:
    """The grading g of the generated mesh: ``fe.grading``, with auto (-1) resolved.

    Notes
    -----
    The rigid rim's error on a uniform mesh is led by the contact angle: the free side's
    solution changes fastest near the junction, at the inner equator. Elements graded toward
    theta = pi in the ratio 1.5 : 1 (g = 0.2) halve the largest relative error of the paper's
    rigid scenes on 128 P2 elements (C2 = 0.5, P = 1: 1.06e-6 uniform, 5.0e-7 graded); a
    stronger grading (g >= 0.3) makes the outer equator the weakest place again (T2(0) leads).
    The free and compliant problems keep the uniform mesh.
    """
    if fe.grading >= 0:
        return float(fe.grading)
    return RIGID_GRADING if rim is not None and rim.kind == "rigid" else 0.0


def rim_rule(choice: str, k: float | None, modulus: float, space) -> str:
    """The compliant-rim quadrature: ``fe.rim_quadrature``, with "auto" resolved.

    Notes
    -----
    The Gauss rule split at the junction keeps the element order's accuracy for a rim of
    membrane-like stiffness. When the rim is much stiffer than the membrane at the element
    scale, k h^2 > 50 m (h the smallest element; m the material's small-strain modulus
    mu0 / 2, 1 + C2 for Mooney-Rivlin), the penalty acts as a constraint at
    every quadrature point of the junction element, which a polynomial cannot meet: the
    solution oscillates there and the semi-smooth Newton method cycles. The nodal rule then
    samples the gap at the nodes only -- the rigid rim's constraint, which is its k -> inf
    limit.
    """
    if choice != "auto" or k is None:
        return "split" if choice == "auto" else choice
    return "nodal" if k * float(np.min(space.h)) ** 2 > 50.0 * modulus else "split"


def trace_path(scene, on_state=None, on_event=None, *, resume=None) -> PathResult:
    """Trace the FE equilibrium path of ``scene`` from P = 0 to its end.

    Parameters
    ----------
    scene : Scene
    on_state : callable, optional
        Called with every complete state (:class:`~fem_torus.results.PathState`, made by the
        result stage :mod:`fem_torus.pipeline`) in path order as soon as it is known (the
        down-leg below the taut start is reported when it is done, see :mod:`.start`).
    on_event : callable, optional
        Called with every event dict.
    resume : Checkpoint or dict, optional
        The :class:`~.checkpoint.Checkpoint` of a state at an accepted continuation point
        (``state.checkpoint``) or its arrays (``to_arrays()``, as read back from
        ``checkpoint.npz``): the path is continued from that point and everything after it
        is computed afresh -- steps numbered after it, only the new states and events
        reported (``result.states`` holds the new states only). The continuation is
        deterministic, so they are the states an uninterrupted run finds. Only the ``[path]``
        table of the scene may differ from the run that wrote the checkpoint (e.g. a larger
        ``path.max_steps`` or a later end).

    Returns
    -------
    PathResult
        The results contract's one result type (:class:`fem_torus.results.PathResult`), with
        ``stats``: ``wall_s, assembly_s`` (seconds), ``steps`` (continuation steps),
        ``newton_iterations``, ``step_cuts`` (rejected, halved continuation steps),
        ``line_search_cuts``, ``P_start``, ``wrinkled_start_P`` (see :func:`_wrinkled_start`),
        ``elements, order, unknowns`` -- the work of this call (after a resume: of the
        continuation only).

    Raises
    ------
    InputError
        When ``resume`` is not an FE checkpoint of this scene's discretisation.

    Notes
    -----
    Only the taut start and the ends of accepted up-leg steps carry a checkpoint (see
    :class:`~.checkpoint.Checkpoint`). The undeformed state, the down-leg below the taut start
    (traced before it is reported) and states located inside a step (requested states, limit
    points, the onset) have none (``state.checkpoint`` is None): a writer resumes from the
    checkpoint before them, and they are computed again.
    """
    if scene.fe.target_accuracy is not None:
        return _traced_to_accuracy(scene, on_state, on_event, resume)
    stage = ResultStage(scene, on_state, on_event)
    _Driver(scene, stage).run(resume)
    return stage.result


#: at most this many meshes are tried for fe.accuracy (the first one included)
MAX_MESHES = 5
#: the most a mesh grows from one try to the next
_GROW = 2.0
#: the next mesh aims at this part of fe.accuracy (the estimate's effectivity is 0.85 - 1.2)
_AIM = 0.5


def next_elements(n: int, worst: float, accuracy: float, order: int, most: int) -> int:
    """Elements of the next mesh of fe.accuracy: the error falls like h^(2p) at the requested
    states (nodal superconvergence of P1/P2, 2p = 6 taken for P3 as well),

    .. math::

        n' = n \\left(\\frac{\\eta}{a\\,\\alpha}\\right)^{1/(2p)},

    eta the largest estimate, a the accuracy, alpha = :data:`_AIM`; at least 1.25 n and at
    most :data:`_GROW` n (so that a feature the mesh does not resolve, whose estimate falls
    more slowly, is seen on a mesh of moderate size: :func:`slow_decrease`) and ``most``,
    rounded up to a multiple of 8. A failed estimate (NaN) doubles n.
    """
    if not math.isfinite(worst):
        grow = _GROW
    else:
        grow = min(max((worst / (accuracy * _AIM)) ** (1.0 / (2.0 * order)), 1.25), _GROW)
    return int(min(most, 8 * math.ceil(n * grow / 8.0)))


def slow_decrease(meshes, order: int) -> float | None:
    """The observed order of the last two meshes' estimates when it is below half the
    expected 2p (the refinement would not pay), else None."""
    if len(meshes) < 2:
        return None
    (n0, e0), (n1, e1) = meshes[-2], meshes[-1]
    if not (math.isfinite(e0) and math.isfinite(e1)) or e0 <= 0.0 or e1 <= 0.0 or n1 <= n0:
        return None
    observed = math.log(e0 / e1) / math.log(n1 / n0)
    return observed if observed < order else None


#: the located events whose states are estimated with the requested ones (those compare.csv
#: compares)
ESTIMATED_EVENTS = COMPARED_EVENTS


def _worst_estimate(result) -> tuple[float, float | None]:
    """The largest err_est of the requested and located-event states of a result, and the P
    where it is."""
    worst, where = 0.0, None
    for st in result.states:
        if not (st.requested or st.kind in ESTIMATED_EVENTS) or st.step == 0:
            continue
        est = st.row().get("err_est")
        value = math.nan if est is None else float(est)
        if not (value <= worst):  # NaN counts as the worst
            worst, where = value, st.P
    return worst, where


def _hold(held: list, call, item) -> None:
    held.append((call, item))


def _traced_to_accuracy(scene, on_state, on_event, resume) -> PathResult:
    """The FE path on a mesh that meets ``fe.accuracy`` (see :class:`~fem_torus.scene.FESpec`).

    The path is traced on fe.n_elements elements with an error estimate at every requested
    state (:mod:`.estimate`); while the largest estimate exceeds the accuracy it is traced
    again on :func:`next_elements` elements, at most :data:`MAX_MESHES` meshes. The states of
    a run are handed on (``on_state``, ``on_event``) once it is accepted, in path order; the
    result's ``stats`` holds ``meshes`` ([elements, largest estimate] of each run) and
    ``wall_s`` the time of all of them. A resume continues on the checkpoint's mesh.
    """
    from ..scene import MAX_FE_UNKNOWNS

    accuracy, order = scene.fe.target_accuracy, scene.fe.order
    most = (MAX_FE_UNKNOWNS // 2 - 1) // order // 2  # room for a rim's junction layer
    if resume is not None:
        ck = Checkpoint.from_arrays(resume)
        fixed = scene.replace(**{"fe.elements": ck.elements or scene.fe.n_elements})
        stage = ResultStage(fixed, on_state, on_event)
        _Driver(fixed, stage, estimate="requested").run(ck)
        stage.result.scene = scene
        stage.result.stats["meshes"] = [[fixed.fe.n_elements, _worst_estimate(stage.result)[0]]]
        return stage.result
    wall0 = time.perf_counter()
    n, meshes, best = scene.fe.n_elements, [], None
    while True:
        fixed = scene.replace(**{"fe.elements": n})
        held: list = []  # what the run hands on, in order: replayed once it is accepted
        stage = ResultStage(fixed, partial(_hold, held, on_state), partial(_hold, held, on_event))
        _Driver(fixed, stage, estimate="requested").run(None)
        worst, where = _worst_estimate(stage.result)
        meshes.append([n, worst])
        at = "?" if where is None else f"{where:.6g}"
        if best is None or worst < best[0] or not math.isfinite(best[0]):
            best = (worst, stage, held, n)
        if worst <= accuracy:
            break
        nxt = next_elements(n, worst, accuracy, order, most)
        slow = slow_decrease(meshes, order)
        why = None
        if slow is not None:
            why = (f"the error estimate went from {meshes[-2][1]:.3g} to {worst:.3g} from "
                   f"{meshes[-2][0]} to {n} elements (order {slow:.2g}, where {2 * order} is "
                   "expected: a feature the mesh does not resolve)")
        elif not math.isfinite(worst) and len(meshes) >= 2:
            why = f"the error estimate failed at P = {at} on {meshes[-2][0]} and {n} elements"
        elif len(meshes) >= MAX_MESHES or nxt <= n:
            why = (f"the largest error estimate is {worst:.3g} (at P = {at}) on {n} elements, "
                   "the last mesh tried")
        if why is not None:
            log.warning("fe.accuracy = %g is not met: %s; the path on %d elements (estimate "
                        "%.3g) stands, give fe.elements to choose the mesh", accuracy, why,
                        best[3], best[0])
            break
        log.info("fe.accuracy = %g: the error estimate is %.3g at P = %s on %d elements: "
                 "traced again on %d", accuracy, worst, at, n, nxt)
        n = nxt
    _worst, stage, held, _n = best
    for call, item in held:
        if call is not None:
            call(item)
    result = stage.result
    result.scene = scene  # (a resume with it continues on the checkpoint's mesh)
    result.stats["meshes"] = meshes
    result.stats["wall_s"] = time.perf_counter() - wall0
    return result


class _Driver:
    """One FE path: numbers the states in path order, makes the checkpoint of every state at
    a continuation point (the one place that does) and hands states and events to the
    result stage."""

    def __init__(self, scene, stage, estimate: str = "all"):
        self.scene, self.stage, self.result = scene, stage, stage.result
        self.step = 0
        self.checkpoints = True
        self.emitted: set = set()  # ids of the states reported (a state is reported once)
        fe = scene.fe
        # every state's estimate (fe.error_estimate), or the requested states' (fe.accuracy)
        self.estimate_all = bool(fe.error_estimate)
        wanted = fe.error_estimate or estimate == "requested"
        self.estimator = ErrorEstimator(fe.order, fe.tol) if wanted else None
        self.wrinkle_vertex = None
        if fe.wrinkle_vertex and scene.material.wrinkling == "relaxed":
            load = scene.load
            self.wrinkle_vertex = WrinkleVertex(fe.tol, Control(load.control, scene.torus.r,
                                                                load.ambient))
        self._replaced: list = []  # path states solved again: kept, their ids are in emitted

    def state(self, st, leg: LegPoint | None) -> None:
        self.emitted.add(id(st))
        if self.wrinkle_vertex is not None:
            # a relaxed state: solved again with a vertex at each wrinkle boundary
            placed = self.wrinkle_vertex(st)
            if placed is not None:
                self._replaced.append(st)
                st = placed
        st.step = self.step
        self.step += 1
        if self.estimator is not None:  # every row has the column (empty: not estimated)
            full = st.requested or st.kind in ESTIMATED_EVENTS
            wanted = self.estimate_all or full
            # (a state between them may take one refined step: fem_torus.fe.estimate)
            st.err_est = self.estimator(st, quick=not full) if wanted else math.nan
        ck = None
        if leg is not None and self.checkpoints:
            done = set(leg.done)
            ck = Checkpoint(
                step=st.step, x=leg.x, t=leg.t, active=leg.active, ds=leg.ds,
                elements=self.scene.fe.n_elements if self.scene.fe.mesh is None else 0,
                steps_used=self.scene.path.max_steps - leg.budget,
                done_at_P=np.array([v for k, v in done if k == "at_P"], dtype=float),
                done_at_rho0=np.array([v for k, v in done if k == "at_rho0"], dtype=float),
                done_at_V=np.array([v for k, v in done if k == "at_V"], dtype=float),
                done_at_m=np.array([v for k, v in done if k == "at_m"], dtype=float),
                done_wrinkling=("wrinkling", 0.0) in done,
                relaxed=self.run.relaxed_after(done), P_start=self.run.info["P_start"],
                wrinkled_start_P=self.run.info["wrinkled_start_P"],
                onset_below_start=self.run.onset_below_start,
                done_chain=any(kind == ChainLimit.kind for kind, _ in done))
        self.stage.state(st, ck)

    def event(self, ev) -> None:
        self.stage.event(ev)

    def chain_stop(self, last, finish, *legs) -> None:
        """End the path at the Gent law's chain-limit stop: not completed, a ``stopped`` event
        (the same after a resume from the stop's checkpoint)."""
        result = self.result
        result.completed = False
        result.reason = (f"I1 - 3 reached {self.run.chain.value:g} Jm (the Gent law's limiting "
                         f"chain extensibility) at P = {last.P:.6g}, rho0 = "
                         f"{last.row()['rho0']:.6g}")
        log.warning("%s", result.reason)
        self.event({"kind": "stopped", "P": last.P, "rho0": last.row()["rho0"], "theta": None,
                    "detail": result.reason})
        return finish(*legs)

    def run(self, resume) -> None:
        scene, result = self.scene, self.result
        wall0 = time.perf_counter()
        problem, system = build_problem(scene)
        ck = None if resume is None else Checkpoint.from_arrays(resume)
        if ck is not None:
            ck.check(system)
        run = self.run = _PathRun(scene, system, self.emitted)
        finish = _Finish(result, system, wall0, run.info)
        if ck is not None:
            # continue the up-leg from the checkpoint's continuation point
            self.step = ck.step + 1
            start, ds, orient = run.restart(ck)
            self.stage.resumed(start.state)
            if run.chain is not None and run.chain.done:
                return self.chain_stop(start.state, finish)  # the stop, as when it was found
            if _at_an_end(start, run.ends, run.wrinkle, system):
                result.completed = True  # the checkpoint is the end of the path: nothing to add
                return finish()
        else:
            self.state(undeformed_state(problem), None)
            try:
                start = run.taut_start()
                items, stop_here = run.down_leg(start)
            except (RuntimeError, ArithmeticError) as exc:
                result.reason = f"at P = 0, rho0 = {1 + scene.torus.r:.6g}: {exc}"
                self.event({"kind": "stopped", "P": 0.0, "rho0": 1 + scene.torus.r,
                            "theta": None, "detail": result.reason})
                return finish()
            if not run.down.completed:
                # what the down-leg lacks may depend on the [path] table (path.max_steps),
                # which a resume may change: this path carries no checkpoint, a resume starts
                # it afresh
                self.checkpoints = False
            for kind, obj in items:
                if kind == "event":
                    self.event(obj)
                else:  # the down-leg is computed again on any resume before the taut start
                    self.state(obj, None)
            if stop_here:
                result.completed = True
                return finish(run.down)
            start, first = run.up_start(start)
            self.state(start.state, first)
            ds, orient = None, True

        # up-leg, reported as it goes
        for kind, obj, leg in run.up_leg(start, ds, orient):
            if kind == "state":
                self.state(obj, leg)
            elif kind == "relax":
                # every state so far is complete (the result stage made its row with the
                # taut law it was solved with); the states from here on get the relaxed one
                system.relax()
                log.info("past the wrinkling onset at P = %.6g the path goes on with the "
                         "relaxed (tension-field) energy: wrinkled points carry no hoop stress "
                         "(material.wrinkling = relaxed)", obj.P)
            else:
                self.event(obj)
        up = run.up
        result.completed = up.completed
        if run.chain is not None and run.chain.done:
            return self.chain_stop(up.end_state, finish, run.down, up)
        for tg in run.requested:
            if not tg.done:
                log.info("output.%s = %g is not reached on the path", tg.kind, tg.value)
        if not up.completed:
            result.reason = up.reason
            last = up.end_state if up.end_state is not None else start.state
            self.event({"kind": "stopped", "P": last.P, "rho0": last.row()["rho0"],
                        "theta": None, "detail": up.reason})
        return finish(run.down, up)


class _PathRun:
    """The steps of one path: the taut start, the down-leg, the up-leg, and its targets.

    The legs are traced in that order: the taut start at P* (:mod:`.start`), the down-leg from
    it to ``P_first`` (reported afterwards in path order), the up-leg from it to the end
    (yielded as it goes) -- or, after a resume, the up-leg from the checkpoint.
    """

    def __init__(self, scene, system, emitted=None):
        fe, path, out = scene.fe, scene.path, scene.output
        self.scene, self.system = scene, system
        self.emitted = set() if emitted is None else emitted
        self.opts = LegOptions(tol=fe.tol, max_iter=fe.max_iter, ds_max=fe.ds_max,
                               ds0=min(0.05, fe.ds_max))
        self.budget = [path.max_steps]
        self.requested = [AtP(v) for v in sorted(set(out.at_P))]
        self.requested += [AtRho0(v) for v in sorted(set(out.at_rho0))]
        # the load parameter (load.control): its requested states, ends and limit points
        self.control, requested, control_ends, self.limits = control_targets(scene)
        self.requested += requested
        self.wrinkle = WrinklingOnset(end=path.stop_at_wrinkling)
        # modes.track: where an elastic omega^2 of a wavenumber crosses zero (.stability)
        self.stability = instability_targets(scene)
        # past the onset the path goes on with the relaxed energy (material.wrinkling)
        self.relax_at_onset = (not path.stop_at_wrinkling
                               and scene.material.wrinkling == "relaxed")
        self.onset_below_start = False  # the down-leg found the onset: the start is past it
        # a law with a limit (Gent): the path ends before it (trial states past it are rejected)
        self.chain = ChainLimit() if system.problem.material.limited else None
        self.ends = []
        if path.P_max is not None:
            self.ends.append(EndP(path.P_max))
        if path.rho0_max is not None:
            self.ends.append(EndRho0(path.rho0_max))
        self.control_ends = control_ends
        self.ends += control_ends
        self.info = {"P_start": math.nan, "wrinkled_start_P": 0.0}
        self.down = self.up = None
        # lift-off and touch-down (rim.radius = a): located on both legs
        self.contact = system.rim.contact_targets(reverse=False)
        self.gap = (scene.rim is not None
                    and scene.rim_radius < 1.0 - scene.torus.r - 1e-12)

    def relaxed_after(self, done) -> bool:
        """Whether the path goes on relaxed after a point whose done targets are ``done``."""
        return (self.relax_at_onset and not self.onset_below_start
                and ("wrinkling", 0.0) in set(done))

    def restart(self, ck: Checkpoint):
        """The continuation point of a checkpoint, its next step length and orientation."""
        self.info.update(P_start=ck.P_start, wrinkled_start_P=ck.wrinkled_start_P)
        self.budget[0] = self.scene.path.max_steps - ck.steps_used
        for tg in self.requested:
            done = getattr(ck, "done_" + tg.kind)
            tg.done = done.size > 0 and bool(np.any(done == tg.value))
        self.wrinkle.done = ck.done_wrinkling
        self.onset_below_start = ck.onset_below_start
        if self.chain is not None:
            self.chain.done = ck.done_chain
        # past an onset on the up-leg the path is relaxed when the scene asks for it now (a
        # run stopped at the onset, resumed with path.stop_at_wrinkling = false, goes on as
        # the uninterrupted run does: relaxed from the onset)
        if ck.relaxed or (self.relax_at_onset and ck.done_wrinkling
                          and not ck.onset_below_start):
            self.system.relax()
        state = State(self.system.problem, ck.x[:-1], ck.P, active=ck.active)
        state.step = ck.step
        state.tangent = ck.t
        return Point(ck.x, ck.t, state, ck.active), ck.ds, False

    def taut_start(self) -> Point:
        """The taut start at P* (before the path's end), its requested states marked.

        Raises
        ------
        RuntimeError, ArithmeticError
            When no taut state is found.
        """
        scene, system, opts, path = self.scene, self.system, self.opts, self.scene.path
        fe = scene.fe
        P_star = fe.P_start if fe.P_start is not None else default_P_start(
            scene.torus.r, self.system.problem.material.modulus, path.P_max)
        if path.P_max is not None:
            P_star = min(P_star, path.P_max)
        start = taut_start(system, opts, P_star)
        # the start must lie before the path's end: a low rho0_max may need a lower P*; a rim
        # that changes problem at its contact events is met, below a gap, free (the path
        # touches down on the up-leg, where the events are followed)
        for _ in range(8):
            rho0 = float(start.x[system.rho0_index])
            if ((path.rho0_max is None or rho0 < path.rho0_max)
                    and not any(is_end_reached(tg, start, system) for tg in self.control_ends)
                    and not (self.gap and system.rim.switches and start.active.any())):
                break
            start = taut_start(system, opts, 0.5 * start.P)
        self.info["P_start"] = start.P
        start.state.tangent = start.t
        for tg in self.requested:  # a requested state at the taut start itself (no crossing)
            if abs(tg.f_at(start, system)) <= 1e-12 * (1.0 + abs(tg.value)):
                tg.done, start.state.kind, start.state.requested = True, tg.state_kind, True
        return start

    def down_leg(self, start: Point):
        """The down-leg's items in path order, and whether the path ends in it (the onset).

        Traced from the taut start toward ``P_first`` (``fe.P_first``, lower if a requested
        pressure lies below it); step 0 of the reported sequence is its lowest state.
        """
        scene, path = self.scene, self.scene.path
        P_first = min([scene.fe.P_first, 0.5 * start.P, *scene.output.at_P])
        down_states, down_events, self.down = _down_leg(
            self.system, start, self.requested + self.system.rim.contact_targets(reverse=True),
            self.limits, P_first, self.opts, self.budget, self.emitted)
        if isinstance(self.down.end_target, ContactSwitch):
            raise RuntimeError(f"the contact with the rim changes below the taut start at "
                               f"P = {self.down.end_state.P:.6g}: set fe.P_start below it")
        onset = _first_onset(down_states, down_events)
        self.info["wrinkled_start_P"] = _wrinkled_start(down_states, start)
        if onset is not None:
            self.wrinkle.done = True
            self.onset_below_start = True
            if self.relax_at_onset:
                log.warning("the taut start (P = %.6g) lies past the wrinkling onset (P = %.6g): "
                            "the path is not relaxed (lower fe.P_start below the onset)",
                            start.P, onset.P)
        seq = []
        for st in down_states:
            seq.append(("state", st))
            if path.stop_at_wrinkling and st is onset:
                seq += [("event", ev) for ev in down_events if ev["P"] <= st.P]
                return seq, True
        seq += [("event", ev) for ev in down_events]
        return seq, False

    def up_start(self, start: Point):
        """The taut start as the up-leg's first point, and its :class:`LegPoint`."""
        # the up-leg's first tangent, turned to dP > 0 as the leg turns it
        t_up = start.t if start.t[-1] > 0 else -start.t
        first = LegPoint(start.x, t_up, start.active, self.opts.ds0, self.budget[0],
                         _done([*self.requested, self.wrinkle]))
        return Point(start.x, t_up, start.state, start.active), first

    def up_leg(self, start: Point, ds, orient: bool):
        """Yield the up-leg's items from ``start`` to the end (see :func:`.leg_items`).

        The leg is traced in parts, each on one problem:

        * With ``material.wrinkling = "relaxed"``: to the wrinkling onset with the
          taut-membrane energy (the two energies agree up to there), then, after the item
          ``("relax", onset_state, None)`` on which the caller relaxes the system
          (:meth:`~.system.PathSystem.relax`), from the onset on with the relaxed one. The
          onset state is exact for both (no point is past a boundary), and so is its tangent
          (no point is strictly inside a wrinkled region, so the two Hessians agree).
        * A rim that changes problem at its contact events (:mod:`.rims`): a part ends where
          the rim's :class:`~.continuation.ContactSwitch` is reached; the rim's ``switch``
          gives the event state and the first point on the other problem, from which the next
          part goes on (a checkpoint at that point resumes there; one at the end of the part
          before the switch makes the switch again).
        """
        targets = (self.requested + self.ends + [*self.limits, self.wrinkle] + self.contact
                   + self.stability)
        if self.chain is not None:
            targets.append(self.chain)
        system, opts = self.system, self.opts
        split = self.relax_at_onset and not self.wrinkle.done
        self.wrinkle.end = self.scene.path.stop_at_wrinkling or split
        switch = next((tg for tg in self.contact if tg.end), None)
        point, steps, iterations = start, 0, 0
        while True:
            if switch is not None and switch.at_switch(point, system):
                sw = system.rim.switch(system, point, opts)
                if sw is None:
                    out = LegOutcome(reason=f"no state of the other problem found at the "
                                            f"contact event near P = {point.P:.6g}, rho0 = "
                                            f"{point.x[system.rho0_index]:.6g}",
                                     end_state=point.state)
                    break
                event, first, kind = sw
                for pt in (event, first):
                    if pt.state.tangent is None:
                        pt.state.tangent = pt.t
                resume = LegPoint(first.x, first.t, first.active, opts.ds0, self.budget[0],
                                  _done(targets))
                if kind == "lost":
                    event.state.kind = "contact_lost"
                    yield ("state", event.state, resume)
                    yield ("event", contact_event(event.state, True, system.problem.bound), None)
                else:
                    yield ("state", first.state, resume)
                log.info("contact %s at P = %.10g: the path goes on %s", kind, event.P,
                         "free" if kind == "lost" else "on the rim")
                point, ds, orient = first, opts.ds0, False
                continue
            leg = leg_items(system, point, targets, opts, direction=1.0,
                            step_budget=self.budget, ds=ds, orient=orient, emitted=self.emitted)
            resume = None
            while True:
                try:
                    item = next(leg)
                except StopIteration as stop:
                    out = stop.value
                    break
                if item[0] == "state" and item[2] is not None:
                    resume = item[2]
                yield item
            steps += out.steps
            iterations += out.iterations
            end = out.end_state
            if out.completed and out.end_target is switch and switch is not None:
                point = Point(resume.x, resume.t, end, resume.active)
                continue
            if split and out.completed and end is not None and end.kind == "wrinkling_onset":
                self.wrinkle.end = self.scene.path.stop_at_wrinkling
                split = False
                yield ("relax", end, None)
                point = Point(resume.x, resume.t, end, resume.active)
                ds, orient = resume.ds, False
                continue
            break
        self.wrinkle.end = self.scene.path.stop_at_wrinkling
        out.steps, out.iterations = steps, iterations
        self.up = out


def _at_an_end(point, ends, wrinkle, system) -> bool:
    """A continuation point at (or past) an end of the scene's path.

    The path ends at the first P = path.P_max or rho(0) = path.rho0_max, or at the onset with
    ``path.stop_at_wrinkling``; a checkpoint there (or beyond an end lowered since) has no
    continuation. A raised end continues the path.
    """
    if wrinkle.end and wrinkle.done:
        return True
    for tg in ends:
        if is_end_reached(tg, point, system):
            if tg.f_at(point, system) > 1e-9 * abs(tg.value):
                log.warning("the checkpoint (P = %.6g) lies beyond path.%s = %g: nothing to "
                            "continue", point.P, tg.key, tg.value)
            return True
    return False


def _down_leg(system, start, requested, limits, P_first, opts, budget, emitted=None):
    """States and events of the leg from the taut start down to P_first, in path order."""
    items = []
    down_opts = LegOptions(**{**opts.__dict__, "reverse": True, "P_floor": 0.0})
    targets = [*requested, EndP(P_first), *limits, WrinklingOnset()]
    leg = trace_leg(system, start, targets, down_opts, direction=-1.0,
                    on_item=lambda *item: items.append(item), step_budget=budget,
                    emitted=emitted)
    if not leg.completed:
        log.warning("the path below P = %.4g stops at P = %.4g: %s", start.P,
                    leg.end_state.P if leg.end_state else start.P, leg.reason)
    # states below P_first exist only if the landing there failed: not part of the path
    states = [obj for kind, obj, _ in items
              if kind == "state" and obj.P >= P_first * (1 - 1e-12)][::-1]
    events = [obj for kind, obj, _ in items if kind == "event"][::-1]
    return states, events, leg


def _first_onset(states, events):
    """Keep only the first wrinkling onset of the down-leg in path order (lowest P).

    The onset is a crossing from taut to wrinkled along the path; a first state that is
    already wrinkled is not an onset (see :func:`_wrinkled_start`).
    """
    onset = next((s for s in states if s.kind == "wrinkling_onset"), None)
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


def _wrinkled_start(states, start) -> float:
    """Pressure up to which the first states of the path are wrinkled (0 if it starts taut).

    Notes
    -----
    Linear membrane theory gives a taut torus at small P (T2 ~ P r / 2 > 0, T1 > 0). The
    discrete states at small P, however, carry the discretisation error of the undeformed
    meridian amplified by the nearly singular tangent there (:mod:`.start`): stresses of
    O(h^p) that do not vanish with P. On coarse meshes (measured: P2 up to ~16 elements at
    P = 0.01) they exceed the pressure's T2 and the lowest states come out wrinkled. That is
    a property of the discrete solution, not of the torus, so it is not reported as a
    wrinkling onset -- the onset is a crossing from taut to wrinkled along the path -- but
    logged as a warning and given in ``stats["wrinkled_start_P"]``; the states show it in
    their ``T2_min`` (and the writer's ``n_wrinkled``).
    """
    seq = [*states, start.state]
    if not seq or seq[0].tension_margin()[0] > 0.0:
        return 0.0
    taut = next((s for s in seq if s.tension_margin()[0] > 0.0), None)
    margin, theta, which = seq[0].tension_margin()
    P_taut = taut.P if taut is not None else start.P
    log.warning("the discrete path is wrinkled at its lowest pressures (%s = %.3g at theta = "
                "%.4g, P = %.3g) %s P = %.4g: a discretisation artefact of a coarse mesh, not "
                "a wrinkling onset (refine fe.elements)", which, margin, theta, seq[0].P,
                "up to" if taut is not None else "at least up to", P_taut)
    return P_taut


class _Finish:
    """Puts the work of the path into ``result.stats`` when it ends."""

    def __init__(self, result, system, wall0, info):
        self.result, self.system, self.wall0, self.info = result, system, wall0, info

    def __call__(self, down=None, up=None) -> None:
        problem = self.system.problem
        sp = problem.space
        self.result.stats = {
            "wall_s": time.perf_counter() - self.wall0,
            "assembly_s": problem.timer,
            "steps": sum(x.steps for x in (down, up) if x is not None),
            "newton_iterations": self.system.newton_iterations,
            "step_cuts": self.system.step_cuts,
            "line_search_cuts": self.system.line_search_cuts,
            "P_start": self.info["P_start"],
            "wrinkled_start_P": self.info["wrinkled_start_P"],
            "elements": sp.n_elements,
            "order": sp.order,
            "unknowns": sp.n,
        }
