"""Volume and gas control of the FE path (``[load]``, :mod:`fem_torus.fe.control`).

The equilibrium states do not depend on the control: the tests check that the controls find
the same states (to the landing tolerance), that V and m are landed exactly, that dP/dV from
the tangent is the slope of the path, and that the events follow the control.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from path_checks import assert_resumes_equal

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.results import state_at
from fem_torus.scene import gas_amount, undeformed_volume

#: the neo-Hookean torus's pressure maximum (free-neo-hookean: shooting and FE of 1024
#: elements agree on these digits)
P_MAX_NEO = 3.0010024


def _kinds(result):
    return [e["kind"] for e in result.events]


def _requested(result, key):
    return [s.row() for s in result.states if s.requested and s.kind == key]


@pytest.fixture(scope="module")
def neo_volume():
    scene = load_scene("free-neo-hookean", ["load.control=volume", "output.at_V=[10.0, 40.0]"])
    return scene, trace_path(scene)


@pytest.fixture(scope="module")
def neo_pressure():
    return trace_path(load_scene("free-neo-hookean"))


def test_volume_control_passes_the_pressure_maximum_as_an_event(neo_volume, neo_pressure):
    """Under volume control the P maximum is a ``pressure_maximum`` event (no limit point: V
    rises along the whole path) at the pressure-controlled path's limit point: the same
    state, located by the same root-find of dP/ds = 0 (to 1e-8), and at the reference's
    P = 3.0010024 to its 8 digits (1e-7)."""
    _scene, res = neo_volume
    assert res.completed
    assert "limit_point" not in _kinds(res)
    (ev,) = [e for e in res.events if e["kind"] == "pressure_maximum"]
    (lp,) = [e for e in neo_pressure.events if e["kind"] == "limit_point"]
    assert ev["P"] == pytest.approx(lp["P"], abs=1e-8)
    assert ev["rho0"] == pytest.approx(lp["rho0"], abs=1e-8)
    assert ev["P"] == pytest.approx(P_MAX_NEO, abs=1e-7)
    # the state there has a zero slope dP/dV (t_P = 0 at the located root)
    (st,) = [s for s in res.states if s.kind == "pressure_maximum"]
    assert abs(st.row()["dP_dV"]) < 1e-8


def test_requested_volumes_are_landed_exactly(neo_volume):
    """output.at_V is met to the corrector's tolerance (1e-12 relative), each state once, in
    path order, and V rises monotonically along this path (volume control is monotone)."""
    _scene, res = neo_volume
    rows = _requested(res, "at_V")
    assert [r["volume"] for r in rows] == pytest.approx([10.0, 40.0], rel=1e-12)
    V = np.array([s.row()["volume"] for s in res.states])
    assert np.all(np.diff(V) > 0)
    assert state_at(res.states, V=40.0).row()["volume"] == pytest.approx(40.0, rel=1e-12)


def test_controls_give_the_same_states(neo_volume, neo_pressure):
    """The states at the same requested P coincide under pressure and volume control (the
    same discrete path: the control adds targets, not equations): 1e-12."""
    _scene, res = neo_volume
    for P in (1.0,):
        a = state_at(res.states, P=P).row()
        b = state_at(neo_pressure.states, P=P).row()
        for q in ("rho0", "volume", "l1_pi", "dP_dV"):
            assert a[q] == pytest.approx(b[q], rel=1e-12), q


@pytest.mark.slow
def test_dP_dV_is_the_slope_of_the_path():
    """dP/dV from the tangent against a central difference of three landed states V - d, V,
    V + d (d = 1e-3 V): their difference is O(d^2 P''') ~ 1e-6 of the slope; before and past
    the pressure maximum (dP/dV > 0, < 0), and on the compliant and rigid rims."""
    for name, V, extra in (("free-neo-hookean", 8.0, []), ("free-neo-hookean", 30.0, []),
                           ("paper-compliant-k20-C0.3", 8.0, []),
                           ("paper-rigid-C0.3", 8.0, [])):
        d = 1e-3 * V
        scene = load_scene(name, ["load.control=volume", f"output.at_V=[{V - d}, {V}, {V + d}]",
                                  "output.at_P=[]", *extra])
        res = trace_path(scene)
        lo, mid, hi = (state_at(res.states, V=v).row() for v in (V - d, V, V + d))
        central = (hi["P"] - lo["P"]) / (2 * d)
        assert mid["dP_dV"] == pytest.approx(central, rel=2e-5, abs=1e-7), (name, V)


@pytest.mark.slow
def test_gas_control_lies_on_the_pressure_path():
    """Gas control (P + P_a) V = m P_a V0: at a requested m the state is the pressure path's
    state at that P (V within 1e-8, the landing tolerances of both); m = 1 at the undeformed
    state, and the m column is the gas law of each row's P and V (1e-14)."""
    Pa = 2.0
    scene = load_scene("paper-compliant-k20-C0.3", ["load.control=gas", f"load.P_ambient={Pa}",
                                                    "output.at_m=[1.5, 3.0]"])
    res = trace_path(scene)
    rows = [s.row() for s in res.states]
    assert rows[0]["m"] == pytest.approx(1.0, abs=1e-15)
    assert rows[0]["volume"] == pytest.approx(undeformed_volume(0.5), rel=1e-15)
    for r in rows:
        assert r["m"] == pytest.approx(gas_amount(r["P"], r["volume"], 0.5, Pa), rel=1e-14)
    landed = _requested(res, "at_m")
    assert [r["m"] for r in landed] == pytest.approx([1.5, 3.0], rel=1e-12)
    ref = trace_path(load_scene("paper-compliant-k20-C0.3",
                                [f"output.at_P=[{landed[0]['P']!r}, {landed[1]['P']!r}]"]))
    for r in landed:
        b = state_at(ref.states, P=r["P"]).row()
        assert r["volume"] == pytest.approx(b["volume"], rel=1e-8)
        assert r["rho0"] == pytest.approx(b["rho0"], rel=1e-8)


@pytest.mark.slow
def test_relaxed_compliant_path_has_its_volume_maximum_just_past_the_pressure_maximum():
    """The relaxed compliant path (k = 20, past the onset): P has its maximum 5.468372284
    (the reference; 128 elements: within 2e-6 relative, the relaxed path's discretisation
    error) and V a maximum right after it (dP/dV < 0 between them), after which P and V fall
    together as the inner equator nears the axis -- under volume control that is a limit point
    of the path (a ``limit_point`` event), under pressure control none (P turns at its own
    maximum)."""
    scene = load_scene("paper-compliant-k20-C0.3", ["load.control=volume",
                                                    "path.stop_at_wrinkling=false",
                                                    "path.rho0_max=6", "fe.elements=256"])
    res = trace_path(scene)
    kinds = _kinds(res)
    i_p, i_v = kinds.index("pressure_maximum"), kinds.index("limit_point")
    assert i_p < i_v
    pmax, vmax = res.events[i_p], res.events[i_v]
    assert pmax["P"] == pytest.approx(5.468372284, rel=2e-6)
    assert 0 < pmax["P"] - vmax["P"] < 1e-4
    st = next(s for s in res.states if s.kind == "limit_point")
    # at the V extremum dV/ds = 0 to the root-find's tolerance: the slope dP/dV is unbounded
    slope = st.row()["dP_dV"]
    assert slope is None or abs(slope) > 1e4


def test_resume_across_a_volume_landing():
    """A run resumed from checkpoints before and after a landing on V gives the same rows
    (the targets done travel with the checkpoint): 1e-12."""
    scene = load_scene("paper-compliant-k20-C0.3", ["load.control=volume",
                                                    "output.at_V=[6.0, 8.0, 12.0]",
                                                    "output.at_P=[]", "fe.elements=64"])
    full = trace_path(scene)
    marks = [i for i, s in enumerate(full.states) if s.checkpoint is not None]
    assert len(_requested(full, "at_V")) == 3
    assert_resumes_equal(scene, full, marks)


@pytest.mark.parametrize("setting, key", [
    ("load.control=volumes", "load.control"),
    ("load.P_ambient=0", "load.P_ambient"),
    ("path.V_max=-1", "path.V_max"),
])
def test_bad_control_keys_exit_2_with_one_line(tmp_path, setting, key):
    """A misspelt control, P_ambient <= 0 and a negative V_max: exit 2, one line naming the
    key, no traceback."""
    extra = ["--set", "load.control=gas"] if "P_ambient" in setting else []
    proc = subprocess.run([sys.executable, "-m", "fem_torus.cli", "solve", "free-neo-hookean",
                           *extra, "--set", setting, "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in proc.stderr
