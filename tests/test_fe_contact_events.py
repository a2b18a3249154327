"""FE lift-off and touch-down: located contact events, the path going on with the other problem.

The scenes are those of the contact issue: an I1-type law whose inner equator moves outward
as the torus inflates (the contact region shrinks to nothing: lift-off) and a rim below the
undeformed inner equator (the path starts free and touches down).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from fem_torus.errors import SceneError
from fem_torus.fe import trace_path
from fem_torus.scene import load_scene, scene_from_dict

#: r = 0.3 neo-Hookean on the rigid rim: lifts off near P = 4.9796
LIFTOFF_RIGID = {"name": "liftoff-rigid", "torus": {"r": 0.3}, "material": {"model": "neo-hookean"},
                 "rim": {"kind": "rigid"}, "path": {"rho0_max": 1.75}}
#: r = 0.2 Yeoh on a compliant rim k = 50: lifts off near P = 6.816
LIFTOFF_COMPLIANT = {"name": "liftoff-compliant", "torus": {"r": 0.2},
                     "material": {"model": "yeoh", "C10": 1.0, "C20": 0.02},
                     "rim": {"kind": "compliant", "k": 50.0}, "path": {"rho0_max": 1.5}}
#: the paper's torus on a rim of radius 0.4 < 1 - r: touches down near P = 3.8172
GAP = {"name": "gap", "torus": {"r": 0.5}, "material": {"C2": 0.3},
       "rim": {"kind": "rigid", "radius": 0.4}, "path": {"P_max": 4.5},
       "output": {"at_P": [2.0, 4.0]}}


def _scene(raw, *changes):
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for change in changes:
        key, value = change
        table, name = key.split(".")
        raw.setdefault(table, {})[name] = value
    return scene_from_dict(raw)


@cache
def _traced(name: str, contact: str = "moving-node"):
    """The FE path of one of the scenes above (traced once for the tests that read it)."""
    raw = {"liftoff-rigid": LIFTOFF_RIGID, "liftoff-compliant": LIFTOFF_COMPLIANT, "gap": GAP}[name]
    return trace_path(_scene(raw, ("fe.contact", contact)))


def _same_rows(a, b) -> bool:
    """Rows equal value for value (NaN, an empty wrinkled-region field, equals NaN)."""
    def key(rows):
        return [{k: ("nan" if isinstance(v, float) and v != v else v) for k, v in r.items()}
                for r in rows]

    return key(a) == key(b)


def _events(result, kind):
    return [ev for ev in result.events if ev["kind"] == kind]


def _event_state(result, kind):
    return next(i for i, st in enumerate(result.states) if st.kind == kind)


@pytest.mark.parametrize("raw", [LIFTOFF_RIGID, pytest.param(LIFTOFF_COMPLIANT, marks=pytest.mark.slow)],
                         ids=["rigid", "compliant"])
def test_lift_off_is_a_located_state_and_the_path_goes_on_free(raw):
    res = _traced(raw["name"])
    assert res.completed, res.reason
    (ev,) = _events(res, "contact_lost")
    i = _event_state(res, "contact_lost")
    rows = res.rows()
    a = res.scene.rim_radius
    event = rows[i]
    # the event is the free state with rho(pi) = a: landed on it by a constrained solve
    # (Newton tolerance 1e-10 on the residual; rho(pi) is an unknown held exactly)
    assert event["contact_angle"] == 0.0 and event["contact_length"] == 0.0
    assert abs(event["rho_pi"] - a) <= 1e-12
    assert ev["P"] == event["P"] and ev["theta"] == pytest.approx(math.pi, abs=0)
    # before it the membrane is on the rim, after it off (rho(pi) > a, no contact)
    assert rows[i - 1]["contact_angle"] > 0.0
    assert rows[i + 1]["contact_angle"] == 0.0 and rows[i + 1]["rho_pi"] > a + 1e-6
    assert all(r["rho_pi"] > a for r in rows[i + 1:])
    assert rows[-1]["rho0"] == pytest.approx(raw["path"]["rho0_max"], abs=1e-12)


def test_touch_down_on_a_gap_rim_and_the_rim_problem_after_it():
    res = _traced("gap")
    assert res.completed, res.reason
    (ev,) = _events(res, "contact_made")
    i = _event_state(res, "contact_made")
    rows = res.rows()
    assert abs(rows[i]["rho_pi"] - 0.4) <= 1e-12 and rows[i]["contact_angle"] == 0.0
    # free before it (no contact, rho(pi) above the rim), on the rim after it, C growing
    assert all(r["contact_angle"] == 0.0 and r["rho_pi"] > 0.4 for r in rows[1:i])
    after = [r["contact_angle"] for r in rows[i + 1:]]
    assert after[0] > 0.0 and np.all(np.diff(after) > 0.0)
    assert all(abs(r["rho_pi"] - 0.4) <= 1e-12 for r in rows[i + 1:])
    # the free state at the event is the P = 3.8172 touch-down (FE, 128 graded elements,
    # within 1e-7 of the shooting reference's 3.81721089)
    assert ev["P"] == pytest.approx(3.8172108, abs=1e-6)
    assert [r["P"] for r in rows if r["requested"]] == [2.0, 4.0]


def test_node_based_rigid_rim_locates_the_lift_off_near_the_moving_vertex():
    junction = _traced("liftoff-rigid")
    nodes = _traced("liftoff-rigid", "active-set")
    assert nodes.completed, nodes.reason
    (a,), (b,) = _events(junction, "contact_lost"), _events(nodes, "contact_lost")
    i = _event_state(nodes, "contact_lost")
    # the node-based rim's event is the root of the inner node's reaction-or-gap: the free
    # state with rho(pi) = a to Brent's tolerance (the root is a kink-free crossing)
    assert abs(nodes.rows()[i]["rho_pi"] - 0.7) <= 1e-9
    # both discretise the same free state at the event: the same P to the mesh error
    assert abs(a["P"] - b["P"]) <= 1e-6 * a["P"]


@pytest.mark.parametrize("at", ["before", "after"])
def test_resume_across_the_lift_off_equals_the_uninterrupted_run(at):
    full = _traced("liftoff-rigid")
    scene = full.scene
    i = _event_state(full, "contact_lost")
    states = full.states[: i + 1] if at == "after" else full.states[:i]
    ck = next(st.checkpoint for st in reversed(states) if st.checkpoint is not None)
    step = ck.step
    rest = trace_path(scene, resume=ck)
    assert rest.completed, rest.reason
    assert _same_rows(rest.rows(), full.rows()[step + 1:])
    # the events after the checkpoint, as the uninterrupted run found them
    assert rest.events and rest.events == full.events[-len(rest.events):]
    assert any(ev["kind"] == "contact_lost" for ev in rest.events) == (at == "before")


def test_resume_across_the_touch_down_equals_the_uninterrupted_run():
    full = _traced("gap")
    scene = full.scene
    i = _event_state(full, "contact_made")
    for j in (i, i + 1):  # the free landing (before the switch) and the first rim state
        ck = full.states[j].checkpoint
        assert ck is not None
        rest = trace_path(scene, resume=ck)
        assert _same_rows(rest.rows(), full.rows()[j + 1:])


def test_default_rim_radius_is_the_undeformed_inner_equator():
    base = load_scene("paper-rigid-C0.3", ["path.P_max=2.0", "output.at_P=[1.0, 2.0]"])
    same = base.replace(**{"rim.radius": 0.5})
    assert base.rim_radius == 0.5
    assert _same_rows(trace_path(base).rows(), trace_path(same).rows())  # bit for bit


@pytest.mark.parametrize("value", [0.6, 0.0, -0.1])
def test_a_rim_radius_out_of_its_bounds_names_the_key(value):
    with pytest.raises(SceneError) as err:
        load_scene("paper-rigid-C0.3", [f"rim.radius={value}"])
    assert "rim.radius" in str(err.value)
    if value > 0:
        assert "1 - r = 0.5" in str(err.value) and "out of scope" in str(err.value)


@pytest.mark.slow
@pytest.mark.parametrize("raw, at", [(LIFTOFF_RIGID, [1.65, 1.7]), (LIFTOFF_COMPLIANT, [1.4, 1.45]),
                                     (GAP, None)], ids=["rigid", "compliant", "gap"])
def test_fe_and_shooting_agree_past_the_contact_event(raw, at):
    """Both solvers follow the event; the states past it agree within 1e-5 (P2, 256 elements:
    the FE's discretisation error, ~1e-7 here) and the events' P within 1e-8 (both the free
    state with rho(pi) = a: the FE's mesh error there is ~1e-9 on 256 elements)."""
    from fem_torus.studies.random_scenes import run_scene

    changes = [("fe.elements", 256)]
    if at is not None:
        changes.append(("output.at_rho0", at))
    out = run_scene(_scene(raw, *changes))
    assert out.finished, (out.fe_reason, out.shooting_reason)
    assert not out.missing and out.compared == 2
    assert out.worst <= 1e-5, out.worst_where
    (kind, P_fe, P_sh), = out.contact_events
    assert kind == ("contact_made" if raw is GAP else "contact_lost")
    assert abs(P_fe - P_sh) <= 1e-8 * P_sh
