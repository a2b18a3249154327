"""``modes.track`` on the FE path: the instability events where an elastic omega^2 crosses zero.

Reference: the free neo-Hookean torus (r = 0.5) has its pressure maximum at P = 3.0010024 (the
limit point the path locates, and the independent checks of the README); there the static
tangent is singular, so the lowest symmetric n = 0 elastic omega^2 vanishes. Under volume
control the constraint keeps it positive, while the n >= 1 modes (whose volume change is
zero) are the same as under pressure control.
"""

from __future__ import annotations

import numpy as np
import pytest

from fem_torus.fe import modes, trace_path
from fem_torus.modes import elastic_omega2
from fem_torus.scene import load_scene

P_MAX = 3.0010024


def _events(result, kind):
    return [e for e in result.events if e["kind"] == kind]


def _track(*sets):
    return trace_path(load_scene("free-neo-hookean", ["modes.track=true", *sets]))


def test_the_n0_instability_is_the_pressure_maximum_and_volume_control_removes_it():
    res = _track("modes.n=[0]")
    inst, limit = _events(res, "instability"), _events(res, "limit_point")
    assert len(inst) == 1 and len(limit) == 1
    assert inst[0]["detail"].startswith("n = 0, symmetric")
    # the value to its 8 digits; the two events are one state (the root of omega^2
    # and of dP/ds agree to the root-finder's tolerance in arc length, ~1e-12)
    assert inst[0]["P"] == pytest.approx(P_MAX, abs=1e-7)
    assert inst[0]["P"] == pytest.approx(limit[0]["P"], rel=1e-12)
    # the state is reported once, as the limit point
    kinds = [s.kind for s in res.states if abs(s.P - limit[0]["P"]) < 1e-12]
    assert kinds == ["limit_point"]
    vol = _track("modes.n=[0]", "load.control=volume", "path.V_max=30")
    assert not _events(vol, "instability")
    assert len(_events(vol, "pressure_maximum")) == 1


@pytest.mark.slow
def test_the_sign_of_the_lowest_elastic_omega2_changes_at_the_event():
    res = _track("modes.n=[0]")
    P_inst = _events(res, "instability")[0]["P"]
    i = next(k for k, s in enumerate(res.states) if s.kind == "limit_point")
    before = next(s for s in res.states[i::-1] if s.P < P_inst - 0.05)  # on the way up
    after = next(s for s in res.states[i:] if s.P < P_inst - 0.05)  # and down

    def lowest(state):
        s = modes(state.solution, n=(0,), count=2)[0]
        return float(np.min(elastic_omega2(s, state.fields(), 0.5)))

    assert lowest(before) > 1e-3 and lowest(after) < -1e-3


@pytest.mark.slow
def test_bifurcations_for_n_at_least_1_do_not_depend_on_the_control():
    pressure = _track()
    volume = _track("load.control=volume", "path.V_max=30")

    def higher(res):
        return sorted((e["detail"].split(":")[0], e["P"]) for e in _events(res, "instability")
                      if not e["detail"].startswith("n = 0"))

    a, b = higher(pressure), higher(volume)
    assert [d for d, _ in a] == [d for d, _ in b] and len(a) >= 1
    # the same states (P(V) is the same curve), located by the same root in each path's own
    # arc length: to the root-finder's tolerance
    for (_, pa), (_, pb) in zip(a, b, strict=True):
        assert pa == pytest.approx(pb, rel=1e-8)
