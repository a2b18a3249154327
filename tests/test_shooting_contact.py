"""The shooting reference follows contact that ends and begins (lift-off, touch-down) and the
rim's radius ``rim.radius``.

At a contact event the rim state with contact angle ``C = 0`` is the free state with
``rho(pi) = a`` and ``rho'(pi) = 0`` (formulation.md, "Contact that ends and begins"): the
event is solved as that state (P an unknown), emitted as a row, written to the events, and
the path goes on with the other problem. Rims are items (``shooting_ref.rims``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import shooting_ref
from fem_torus.scene import load_scene
from shooting_ref import trace_path
from shooting_ref.meridian import Model
from shooting_ref.multiple import MultipleShooting
from shooting_ref.rims import CompliantRim, FreeRim, RigidRim, rim_item

#: the scenes of the issue: lift-off on a rigid and a compliant rim, touch-down on gap rims
SCENES = {
    "liftoff-rigid": """
[torus]
r = 0.3
[material]
model = "neo-hookean"
[rim]
kind = "rigid"
[path]
rho0_max = 1.75
""",
    "liftoff-compliant": """
[torus]
r = 0.2
[material]
model = "yeoh"
C10 = 1.0
C20 = 0.02
[rim]
kind = "compliant"
k = 50.0
[path]
rho0_max = 1.5
""",
    "gap-rigid": """
[torus]
r = 0.5
[material]
C2 = 0.3
[rim]
kind = "rigid"
radius = 0.4
[path]
P_max = 4.5
""",
    "gap-compliant": """
[torus]
r = 0.5
[material]
C2 = 0.3
[rim]
kind = "compliant"
k = 20.0
radius = 0.4
[path]
P_max = 4.5
""",
}

#: the event state is the free state with rho(pi) = a: it is solved to e_max = 1e-10 (a
#: residual of lengths), so rho(pi) - a is below it
EVENT_RHO_TOL = 1e-10


def _scene(tmp_path_factory, name, overrides=None):
    folder = tmp_path_factory.mktemp(name)
    path = Path(folder) / f"{name}.toml"
    path.write_text(f'name = "{name}"\n' + SCENES[name])
    return load_scene(str(path), overrides)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    cache = {}

    def run(name):
        if name not in cache:
            cache[name] = trace_path(_scene(tmp_path_factory, name))
        return cache[name]

    return run


def _event_row(result, kind):
    """The event of ``kind`` (exactly one) and the index of its state among the rows."""
    events = [e for e in result.events if e["kind"] == kind]
    assert len(events) == 1, [e["kind"] for e in result.events]
    ev = events[0]
    idx = [i for i, s in enumerate(result.states) if s.P == ev["P"] and s.solution.Z[0] == ev["rho0"]]
    assert len(idx) == 1  # the event's state is a row of path.csv
    return ev, idx[0]


def _check_event(result, kind):
    ev, i = _event_row(result, kind)
    st = result.states[i]
    a = result.scene.rim_radius
    assert ev["theta"] == math.pi
    assert f"a = {a:.10g}" in ev["detail"]
    v = st.solution.values
    assert v["contact_angle"] == 0.0 and v["contact_length"] == 0.0
    assert abs(v["rho_pi"] - a) < EVENT_RHO_TOL
    assert st.solution.residual <= result.scene.shooting.e_max  # a free state: the free problem's residual
    # rho'(pi) = 0: the free meridian meets the rim tangentially (solved to the same tolerance)
    assert abs(st.solution.arrays["drho"][-1]) < 1e-8
    before, after = result.states[i - 1], result.states[i + 1]
    # the event lies between its neighbouring rows along the path, in P and in rho(0)
    lo, hi = sorted((before.P, after.P))
    assert lo < st.P < hi
    lo, hi = sorted((before.solution.Z[0], after.solution.Z[0]))
    assert lo < st.solution.Z[0] < hi
    return ev, i


# -- fast: rims as items, the radius in the equations ------------------------------------------
def test_rim_items_and_no_kind_dispatch_in_multiple():
    assert isinstance(rim_item(None), FreeRim)
    assert isinstance(rim_item("compliant"), CompliantRim)
    assert isinstance(rim_item("rigid"), RigidRim)
    with pytest.raises(ValueError):
        rim_item("soft")
    model = Model(0.5, 0.3)
    assert MultipleShooting(model, "rigid").nbc == 3 and MultipleShooting(model, None).nz == 3
    text = (Path(shooting_ref.__file__).parent / "multiple.py").read_text()
    assert not re.search(r'"rigid"|"compliant"|kind ==', text)


def test_model_rim_radius():
    assert Model(0.3, 0.0).rim_radius == 1.0 - 0.3
    assert Model(0.5, 0.3, radius=0.4).rim_radius == 0.4


@pytest.mark.slow
def test_default_radius_reproduces_the_paper_rim_bit_for_bit():
    """rim.radius = 1 - r (given or by default) gives the same rows bit for bit, and the rows
    of the code before the key (the values below) to 1e-12: the last digits move with the
    numpy and scipy builds (2e-15 measured between two), not with the code."""
    over = ["path.P_max=2.0", "output.at_P=[1.0]"]
    res = trace_path(load_scene("paper-compliant-k20-C0.3", over))
    same = trace_path(load_scene("paper-compliant-k20-C0.3", [*over, "rim.radius=0.5"]))
    assert res.completed and len(res.states) == 14
    last = res.states[-1].solution.values
    assert (last["rho0"], last["l1_pi"], last["contact_angle"], last["contact_length"]) == (
        pytest.approx((1.5543053221450795, 1.2202808971626422, 0.3413406009940512,
                       0.41511829985747023), rel=1e-12))
    assert res.states[5]["rho0"] == pytest.approx(1.5007454298708023, rel=1e-12)
    assert not [e for e in res.events if e["kind"].startswith("contact_")]
    for s, t in zip(res.states, same.states, strict=True):
        for key, v in s.solution.values.items():  # bit for bit (NaN: an empty field in both)
            assert v == t.solution.values[key] or (math.isnan(v) and math.isnan(t.solution.values[key])), key


# -- slow: the events ---------------------------------------------------------------------------
def test_default_radius_rigid_rows_bit_for_bit():
    """As above for the rigid rim (2 s): the rows of the code before ``rim.radius`` (to 1e-12,
    as above)."""
    res = trace_path(load_scene("paper-rigid-C0.3", ["path.P_max=2.0", "output.at_P=[1.0]"]))
    assert res.completed and len(res.states) == 16
    last = res.states[-1].solution.values
    assert (last["rho0"], last["l1_pi"], last["contact_angle"], last["contact_length"]) == (
        pytest.approx((1.5559831263975763, 1.1795738095762511, 0.1444846105962776,
                       0.1706096393730212), rel=1e-12))
    assert res.states[5]["contact_angle"] == pytest.approx(0.01474004602973204, rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["liftoff-rigid", "liftoff-compliant"])
def test_liftoff_is_located_and_the_path_goes_on_free(runs, name):
    res = runs(name)
    assert res.completed, res.reason
    ev, i = _check_event(res, "contact_lost")
    # before it the contact angle falls to 0 along the rim branch, after it there is none and
    # rho(pi) rises above the rim
    rim_rows, free_rows = res.states[1:i], res.states[i + 1 :]
    assert rim_rows[-1]["contact_angle"] > 0.0
    assert all(s["contact_angle"] == 0.0 for s in free_rows)
    a = res.scene.rim_radius
    assert all(s["rho_pi"] > a for s in free_rows)
    assert res.states[-1].solution.Z[0] == res.scene.path.rho0_max  # the end, landed exactly
    # located, not stepped into: the last rim rows are far from C = 0 (no crawl)
    assert rim_rows[-1]["contact_angle"] > 1e-4


@pytest.mark.slow
def test_liftoff_event_pressures(runs):
    """The P of the events (stable to the located accuracy, 1e-8 with margin: the rows of
    the crawl into C = 0 before the events were found reach 1e-9 below them)."""
    for name, P in (("liftoff-rigid", 4.979562525), ("liftoff-compliant", 6.816007036)):
        assert _event_row(runs(name), "contact_lost")[0]["P"] == pytest.approx(P, abs=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gap-rigid", "gap-compliant"])
def test_gap_rim_touches_down_and_the_path_goes_on_with_the_rim(runs, name):
    res = runs(name)
    assert res.completed, res.reason
    ev, i = _check_event(res, "contact_made")
    free_rows, rim_rows = res.states[1:i], res.states[i + 1 :]
    assert all(s["contact_angle"] == 0.0 for s in free_rows)
    a = res.scene.rim_radius
    assert all(s["rho_pi"] > a for s in free_rows)
    assert all(s["contact_angle"] > 0.0 for s in rim_rows)
    # the contact angle grows from 0 past the touch-down
    assert rim_rows[1]["contact_angle"] > rim_rows[0]["contact_angle"]


@pytest.mark.slow
def test_touchdown_is_the_same_state_for_both_rims(runs):
    """Touch-down is a free state: the rigid and the compliant gap rims meet it at the same P
    (both solve the same equations to e_max = 1e-10; 1e-9 allows for the two solves)."""
    p_rigid = _event_row(runs("gap-rigid"), "contact_made")[0]["P"]
    p_soft = _event_row(runs("gap-compliant"), "contact_made")[0]["P"]
    assert p_rigid == pytest.approx(p_soft, abs=1e-9)


@pytest.mark.slow
def test_resume_across_a_liftoff_reproduces_the_run(runs):
    full = runs("liftoff-rigid")
    _, i = _event_row(full, "contact_lost")
    points = [s for s in full.states[1:i] if s.checkpoint is not None]
    cp = points[-2].checkpoint  # a rim point before the event
    resumed = trace_path(full.scene, resume=cp)
    assert resumed.completed
    expect = full.states[points[-2].step + 1 :]
    assert [s.step for s in resumed.states] == [s.step for s in expect]
    for a, b in zip(expect, resumed.states, strict=True):
        # the continuation is deterministic: the same states to rounding
        for key in ("P", "rho0", "rho_pi", "contact_angle", "l1_pi"):
            assert a.row()[key] == pytest.approx(b.row()[key], abs=1e-12), (b.step, key)
    assert [e["kind"] for e in resumed.events if e["kind"] == "contact_lost"] == ["contact_lost"]
    # and from a free point past it: the checkpoint says the path is on the free problem
    after = [s for s in full.states[i + 1 :] if s.checkpoint is not None][1]
    again = trace_path(full.scene, resume=after.checkpoint)
    assert again.completed
    for a, b in zip(full.states[after.step + 1 :], again.states, strict=True):
        assert a.row()["rho_pi"] == pytest.approx(b.row()["rho_pi"], abs=1e-12)
        assert b["contact_angle"] == 0.0
    assert np.isfinite(again.states[-1].P)
