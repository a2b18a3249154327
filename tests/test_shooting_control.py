"""Volume and gas control of the shooting reference (``load.control``): landings on the
enclosed volume V and the amount of gas m, the slope ``dP_dV`` from the path tangent, the
events of the control parameter, resume across a V landing, and the agreement with the FE
solver at requested volumes.

Paths are traced once per module (fixtures); each test asserts numbers with a stated
tolerance and its reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_shooting import _trace

from fem_torus.pipeline import ResultStage
from fem_torus.scene import gas_amount, load_scene
from shooting_ref import Checkpoint, MultipleShooting, rim_item, trace_path
from shooting_ref.continuation import Tracer
from shooting_ref.control import volume_rate
from shooting_ref.state import build_state

#: free neo-Hookean torus under volume control: the pressure maximum at V ~ 14.4 is passed;
#: three landings around V = 10 for the central difference of P(V) (dV = 1e-3)
NEO_VOLUME = ["load.control=volume", "output.at_P=[]", "output.at_rho0=[]",
              "output.at_V=[9.999, 10.0, 10.001, 15.0]", "path.V_max=16.0"]
#: the pressure maximum of the free neo-Hookean torus (the FE's and the shooting's agree to 1e-9)
P_MAX_NEO = 3.0010024
#: the shooting reference's pressure maximum on the relaxed compliant path
P_MAX_RELAXED = 5.468372284


@pytest.fixture(scope="module")
def neo_volume():
    return _trace("free-neo-hookean", NEO_VOLUME)


def _at(result, kind, value, column):
    """The state of ``kind`` whose ``column`` is ``value`` (to 1e-9)."""
    found = [s for s in result.states if s.kind == kind and abs(s.row()[column] - value) <= 1e-9 * value]
    assert len(found) == 1, (kind, value, [s.row()[column] for s in result.states if s.kind == kind])
    return found[0]


def _rel(a, b):
    return abs(a - b) / abs(b)


# -- volume control on the free neo-Hookean torus ------------------------------------------------
def test_volume_control_passes_the_pressure_maximum_as_an_event(neo_volume):
    kinds = [e["kind"] for e in neo_volume.events]
    # under volume control a maximum of P is no limit point of the path (V rises through it)
    assert "limit_point" not in kinds
    assert kinds.count("pressure_maximum") == 1
    ev = neo_volume.events_of("pressure_maximum")[0]
    # located by Brent's method to 1e-12 in rho(0) on a maximum: P to far below 1e-7
    assert ev["P"] == pytest.approx(P_MAX_NEO, abs=1e-7)
    assert "V = 14.40386" in ev["detail"]


def test_volume_landings_are_exact(neo_volume):
    for target in (9.999, 10.0, 10.001, 15.0):
        st = _at(neo_volume, "at_V", target, "volume")
        # the root-find on the continuation parameter goes to rounding: |V - target| <= 1e-12 V
        assert st.requested
        assert abs(st.row()["volume"] - target) <= 1e-12 * target, target
    end = neo_volume.states[-1]
    assert end.row()["volume"] == pytest.approx(16.0, rel=1e-12)  # path.V_max: the end, landed on
    assert not end.requested
    # V rises monotonically through the pressure maximum: the landings are in path order
    V = [s.row()["volume"] for s in neo_volume.states]
    assert all(b > a for a, b in zip(V, V[1:], strict=False))


def test_dP_dV_from_the_tangent_matches_a_central_difference(neo_volume):
    lo, mid, hi = (_at(neo_volume, "at_V", v, "volume") for v in (9.999, 10.0, 10.001))
    central = (hi.P - lo.P) / (hi.row()["volume"] - lo.row()["volume"])
    slope = mid.row()["dP_dV"]
    # O(dV^2) with dV = 1e-3: |P'''| dV^2 / 6 ~ 1e-8 of the slope 0.12; the landings' P to 1e-12
    # add 1e-9: 1e-6 relative leaves a margin
    assert slope == pytest.approx(central, rel=1e-6)
    assert slope == pytest.approx(0.123340772, rel=1e-6)  # the FE's (128 elements) to 3e-9
    rows = [s.row() for s in neo_volume.states]
    assert rows[0]["dP_dV"] is None  # the undeformed state: no tangent
    # dP/dV changes sign at the pressure maximum, and only there
    signs = [math.copysign(1.0, r["dP_dV"]) for r in rows[1:]]
    flips = [i for i in range(1, len(signs)) if signs[i] != signs[i - 1]]
    assert len(flips) == 1
    assert rows[flips[0]]["P"] <= P_MAX_NEO <= rows[flips[0]]["P"] + 1e-2


def test_resume_across_a_volume_landing(neo_volume):
    scene = load_scene("free-neo-hookean", NEO_VOLUME)
    landed = _at(neo_volume, "at_V", 9.999, "volume")
    assert landed.checkpoint is None  # a landed state is not a continuation point
    point = [s for s in neo_volume.states[: landed.step] if s.checkpoint is not None][-1]
    resumed = trace_path(scene, resume=point.checkpoint)
    assert resumed.completed, resumed.reason
    expect = neo_volume.states[point.step + 1 :]
    # the states after that point, and only those, with their numbers and kinds: the landings again
    assert [(s.step, s.kind, s.requested) for s in resumed.states] == [
        (s.step, s.kind, s.requested) for s in expect]
    for a, b in zip(expect, resumed.states, strict=True):
        ra, rb = a.row(), b.row()
        for key in ("P", "rho0", "volume", "dP_dV", "l1_pi"):
            # the continuation is deterministic: the same states to rounding
            assert ra[key] == pytest.approx(rb[key], rel=1e-12, abs=1e-14), (b.step, key)
    assert [e["kind"] for e in resumed.events] == ["pressure_maximum"]


def test_a_checkpoint_without_volume_targets_still_loads(neo_volume):
    arrays = neo_volume.states[5].checkpoint.to_arrays()
    assert list(arrays["targets_V"]) == [9.999, 10.0, 10.001, 15.0]  # still to come at step 5
    old = {k: v for k, v in arrays.items() if k not in ("targets_V", "targets_m")}
    cp = Checkpoint.from_arrays(old)  # written before volume control: none remaining
    assert cp.targets_V.size == 0 and cp.targets_m.size == 0


# -- gas control ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_gas_control_states_lie_on_the_pressure_path():
    # m = 1.5 is requested and the end (path.m_max): landed once, as a requested state
    gas = _trace("free-neo-hookean", ["load.control=gas", "output.at_P=[]", "output.at_rho0=[]",
                                      "output.at_m=[1.3, 1.5]", "path.m_max=1.5"])
    scene = gas.scene
    Pa, r = scene.load.ambient, scene.torus.r
    assert gas.states[0].row()["m"] == pytest.approx(1.0, abs=1e-15)  # m = 1 undeformed, by definition
    landed = [_at(gas, "at_m", m, "m") for m in (1.3, 1.5)]
    assert gas.states[-1] is landed[-1] and landed[-1].requested
    for st, m in zip(landed, (1.3, 1.5), strict=True):
        row = st.row()
        # m of the landed state: the root-find goes to rounding
        assert abs(gas_amount(row["P"], row["volume"], r, Pa) - m) <= 1e-12 * m
    Ps = [st.P for st in landed]
    ref = _trace("free-neo-hookean", ["output.at_P=[" + ", ".join(repr(P) for P in Ps) + "]",
                                      "output.at_rho0=[]", "path.P_max=2.2"])
    for st in landed:
        same = [s for s in ref.states if s.requested and s.P == st.P]
        assert len(same) == 1
        # the same equilibrium state: both solved to e_max = 1e-10, so V agrees to ~1e-10
        for key in ("volume", "rho0", "dP_dV"):
            assert same[0].row()[key] == pytest.approx(st.row()[key], rel=1e-8), key


# -- FE and shooting at requested volumes (slow: both solvers on the paper scenes) --------------
_CACHE = {}
_COMPARED = ("P", "rho0", "rho_pi", "eta_max", "l1_0", "l2_0", "l1_pi", "l2_pi", "volume")


def _both(name, overrides):
    key = (name, tuple(overrides))
    if key not in _CACHE:
        from fem_torus.fe import trace_path as fe_trace

        scene = load_scene(name, list(overrides))
        _CACHE[key] = (trace_path(scene), fe_trace(scene))
    return _CACHE[key]


PAPER = ["paper-free-C0.3", "paper-compliant-k20-C0.3", "paper-rigid-C0.3"]
AT_V = ["load.control=volume", "output.at_V=[6.0, 10.0]"]


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER)
def test_fe_and_shooting_agree_at_requested_volumes(name):
    sh, fe = _both(name, AT_V)
    assert sh.completed and fe.completed
    for V in (6.0, 10.0):
        a, b = _at(sh, "at_V", V, "volume").row(), _at(fe, "at_V", V, "volume").row()
        for q in _COMPARED:
            # measured <= 2e-8 (FE 128 elements); 1e-6 is the contract of the comparison
            assert _rel(a[q], b[q]) <= 1e-6, (name, V, q, a[q], b[q])
        if a["contact_angle"] > 0.0:
            # the FE places the contact junction within an element: measured <= 8e-7
            assert _rel(a["contact_angle"], b["contact_angle"]) <= 5e-6, (name, V)
        # both from the path tangent; measured <= 5e-9
        assert _rel(a["dP_dV"], b["dP_dV"]) <= 1e-5, (name, V, a["dP_dV"], b["dP_dV"])


@pytest.mark.slow
def test_volume_rate_is_the_derivative_of_the_volume_on_the_rigid_rim():
    sh, _ = _both("paper-rigid-C0.3", AT_V)
    st = _at(sh, "at_V", 10.0, "volume").solution
    assert st.Z[3] > 0.1  # on the rim: the contact region's volume counts
    tracer = Tracer(sh.scene, ResultStage(sh.scene))
    problem = MultipleShooting(tracer.model, rim_item("rigid"))
    t = st.rates[0]
    u = t / np.max(np.abs(t))
    eps = 1e-5
    V = [build_state(problem, st.layout, st.X + s * eps * u, 5).values["volume"] for s in (1, -1)]
    central = (V[0] - V[1]) / (2 * eps)
    # the complex step is exact to rounding; the central difference's error is O(eps^2) plus
    # the integrator's 1e-12 over eps: measured 2e-11, 1e-8 leaves a margin
    assert volume_rate(problem, st.layout, st.X, u) == pytest.approx(central, rel=1e-8)


RELAXED = ["load.control=volume", "path.stop_at_wrinkling=false", "path.rho0_max=6",
           "output.at_V=[299.9, 300.0, 300.1, 389.7]", "fe.elements=256"]


@pytest.mark.slow
def test_relaxed_compliant_path_through_its_pressure_and_volume_maxima():
    sh, fe = _both("paper-compliant-k20-C0.3", RELAXED)
    # past the maxima the path turns back and the inner equator reaches the axis: both stop there
    assert not sh.completed and "axis" in sh.reason
    assert not fe.completed and "axis" in fe.reason
    kinds = [e["kind"] for e in sh.events]
    assert kinds.index("pressure_maximum") < kinds.index("limit_point")
    pmax, vmax = sh.events_of("pressure_maximum")[0], sh.events_of("limit_point")[0]
    # Brent's method to 1e-12 in theta_w on a maximum: P to ~1e-15 (reproducible to 1e-9)
    assert pmax["P"] == pytest.approx(P_MAX_RELAXED, abs=1e-9)
    assert "volume maximum" in vmax["detail"]
    V_max = float(vmax["detail"].split("V = ")[1].split()[0])
    # just after the pressure maximum: P a little lower, V ~ 389.73
    assert 0.0 < pmax["P"] - vmax["P"] < 1e-4
    assert V_max == pytest.approx(389.728, abs=1e-3)
    fe_pmax, fe_vmax = fe.events_of("pressure_maximum")[0], fe.events_of("limit_point")[0]
    fe_V_max = float(fe_vmax["detail"].split("V = ")[1].split()[0])
    # FE on 256 elements: measured 2.4e-7 (P max), 2.5e-7 and 6.3e-7 (P and V at the V max);
    # 128 elements are 1.6e-6 and 1.1e-5 off, the error falls ~h^3 to h^4
    assert _rel(pmax["P"], fe_pmax["P"]) <= 1e-6
    assert _rel(vmax["P"], fe_vmax["P"]) <= 1e-6
    assert _rel(V_max, fe_V_max) <= 1e-6
    # V = 389.7 is crossed twice between two accepted points (the next one lies past the volume
    # maximum): landed on the first crossing, before the pressure maximum and the volume maximum
    at = _at(sh, "at_V", 389.7, "volume")
    assert abs(at.row()["volume"] - 389.7) <= 1e-12 * 389.7
    assert at.P < pmax["P"] and at.row()["dP_dV"] > 0.0
    assert sh.states[at.step + 1].row()["volume"] < 389.7
    for V, inner in ((300.0, 2e-6), (389.7, 1e-3)):
        a, b = _at(sh, "at_V", V, "volume").row(), _at(fe, "at_V", V, "volume").row()
        for q in ("P", "rho0", "eta_max", "l1_0", "l2_0", "l1_pi", "volume"):
            # relaxed states on 256 elements: measured <= 6.2e-7 (at V = 389.7, by the maxima)
            assert _rel(a[q], b[q]) <= 1e-6, (V, q, a[q], b[q])
        # the inner equator, in the wrinkled region: measured 8.5e-7 at V = 300; at V = 389.7
        # it is 0.07 from the axis and the FE's error there falls slowly (3.2e-4 on 256
        # elements, 9.9e-5 on 512)
        assert _rel(a["rho_pi"], b["rho_pi"]) <= inner, (V, a["rho_pi"], b["rho_pi"])
        # the contact junction within an element: measured 4.3e-7 and 3.8e-6 (9.7e-7 on 512)
        assert _rel(a["contact_angle"], b["contact_angle"]) <= 1e-5, V
    a, b = _at(sh, "at_V", 300.0, "volume").row(), _at(fe, "at_V", 300.0, "volume").row()
    assert _rel(a["dP_dV"], b["dP_dV"]) <= 1e-5  # measured 1.2e-6 (5.4e-7 on 512 elements)
    # at V = 389.7 dP/dV falls by ~0.05 per unit V to 0 at the pressure maximum, whose volume the
    # FE places 2.8e-4 higher: ~1.5 % of the slope 8.3e-4 is the honest agreement there (measured
    # 1.0e-2; 4.2e-3 on 512 elements)
    a, b = at.row(), _at(fe, "at_V", 389.7, "volume").row()
    assert _rel(a["dP_dV"], b["dP_dV"]) <= 3e-2
    lo, mid, hi = (_at(sh, "at_V", v, "volume") for v in (299.9, 300.0, 300.1))
    central = (hi.P - lo.P) / (hi.row()["volume"] - lo.row()["volume"])
    # the relaxed path's slope from the tangent against a central difference: dV = 0.1, where
    # P(V) is nearly straight (O(dV^2) ~ 1e-9 of the slope), the landings' P to 1e-12 (2e-8)
    assert mid.row()["dP_dV"] == pytest.approx(central, rel=1e-6)
