"""Engineering units ([units]), true stresses and wall thickness, VTK displacement, fit range.

Tolerances: a conversion of decimal data is exact (bitwise); a physical column is one float
product of the nondimensional value and a factor, checked against a hand conversion (factors
written out here, not pint's) to 1e-12 relative (a few roundings of ~1e-16 each); identities of
the stress columns to 1e-14 relative (one or two roundings).
"""

from __future__ import annotations

import csv
import logging
import math
import subprocess
import sys
import tomllib
from fractions import Fraction

import meshio
import numpy as np
import pytest

from fem_torus.app import trace_to_folder
from fem_torus.cli import main
from fem_torus.fe import trace_path
from fem_torus.pipeline import ResultStage
from fem_torus.scene import load_scene, scene_from_dict, scene_to_dict
from fem_torus.units import stress_fields, unit_system, wall_stretch

UNITS = ["units.R='300 mm'", "units.h='1.5 mm'", "units.C1='0.2 MPa'"]
SMALL = ["fe.elements=32"]


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _close(a, b, rtol, atol=1e-300):
    return abs(float(a) - float(b)) <= rtol * max(abs(float(a)), abs(float(b))) + atol


# -- the scene ---------------------------------------------------------------------------------


def test_a_scene_in_MPa_mm_kPa_is_its_nondimensional_twin_bit_for_bit(tmp_path):
    units = load_scene("tube-kPa-compliant-k20", SMALL)
    twin = load_scene("paper-compliant-k20-C0.3", SMALL)
    a, b = scene_to_dict(units), scene_to_dict(twin)
    assert a.pop("units")["C1"] == "0.2 MPa"
    a.pop("name"), b.pop("name")
    assert a == b  # the converted floats are the twin's: 7 kPa -> 7.0, 1500 mm -> 5.0, ...
    trace_to_folder(units, "fe", tmp_path / "units")
    trace_to_folder(twin, "fe", tmp_path / "twin")
    with_units, plain = _rows(tmp_path / "units" / "path.csv"), _rows(tmp_path / "twin" / "path.csv")
    assert len(with_units) == len(plain) > 10
    for u, p in zip(with_units, plain, strict=True):
        assert {c: u[c] for c in p} == p  # every column of the twin, to the last digit
    assert (tmp_path / "units" / "events.csv").read_text() == (tmp_path / "twin" / "events.csv").read_text()
    extra = [c for c in with_units[0] if c not in plain[0]]
    assert extra[:3] == ["p_kPa", "dP_dV_kPa_per_L", "volume_L"]
    assert "sigma1_max_MPa" in extra and "thickness_pi_mm" in extra


def test_decimal_data_convert_exactly_and_other_units_by_their_factors():
    scene = load_scene("paper-free-C0.3", [*UNITS, "path.P_max='120 kPa'", "output.at_P=['50 kPa', 80]",
                                           "path.rho0_max='1200.3 mm'", "output.at_rho0=['0.6 m']",
                                           "output.at_V=['0.5 m^3']"])
    assert scene.path.P_max == 120.0 and scene.output.at_P == [50.0, 80.0]  # 80: nondimensional
    assert scene.path.rho0_max == 4.001 and scene.output.at_rho0 == [2.0]
    assert scene.output.at_V == [float(Fraction(500, 27))]  # 0.5 m^3 / (0.3 m)^3, rounded once
    psi = load_scene("paper-free-C0.3", ["units.R='12 in'", "units.h='0.06 in'", "units.C1='30 psi'",
                                         "path.P_max='0.3 psi'", "output.at_P=['1 kPa']"])
    assert psi.path.P_max == 2.0  # 0.3 psi * 12 in / (30 psi * 0.06 in), exactly
    # 1 kPa over 30 psi * 0.06 / 12 (psi = 0.45359237 kg * 9.80665 m/s^2 / (0.0254 m)^2)
    psi_Pa = 0.45359237 * 9.80665 / 0.0254**2
    assert _close(psi.output.at_P[0], 1000.0 / (30 * psi_Pa * 0.06 / 12), 1e-14)
    assert psi.units.pressure == "psi" and psi.units.length == "mm"  # the scene's own unit


@pytest.mark.parametrize("material, stress, S_MPa", [
    ({"model": "gent", "mu": 2.1125, "Jm": 97.2}, {"mu": "0.4225 MPa"}, 0.2),
    ({"model": "ogden", "mu": [3.15, 0.006, -0.05], "alpha": [1.3, 5.0, -2.0]}, {"mu": "0.4225 MPa"}, 0.2),
    ({"model": "yeoh", "C10": 0.893}, {"C10": "0.1786 MPa"}, 0.2),
    ({"model": "neo-hookean"}, {"mu": "0.5 MPa"}, 0.25),
    ({"model": "neo-hookean"}, {"C1": "0.25 MPa"}, 0.25),
    ({"model": "yeoh"}, {"S": "0.3 MPa"}, 0.3),
])
def test_each_law_names_its_stress_unit(material, stress, S_MPa):
    scene = scene_from_dict({"material": material, "units": {"R": "300 mm", "h": "1.5 mm", **stress},
                             "path": {"P_max": "30 kPa"}})
    # P = p R / (S h): 30 kPa * 300 mm / (S * 1.5 mm); the division S = mu / mu0 rounds once
    assert _close(scene.path.P_max, 30e3 * 0.3 / (S_MPa * 1e6 * 1.5e-3), 1e-15)
    assert unit_system(scene).stress == "MPa"


BAD = [
    (["path.P_max='120 mm'"], "path.P_max", "is a length, not a pressure"),
    (["output.at_P=['50 kPa', '3 mm']"], "output.at_P", "'3 mm' is a length"),
    (["path.rho0_max='3 kPa'"], "path.rho0_max", "not a length"),
    (["path.V_max='2 mm^2'"], "path.V_max", "is an area, not a volume"),
    (["units.C1='0.2 mm'"], "units.C1", "not a stress"),
    (["units.mu='0.2 MPa'"], "units.mu", "not the stress unit of material.model = 'mooney-rivlin'"),
    (["path.P_max='120 kPaa'"], "path.P_max", "is not a unit"),
    (["units.pressure='mm'"], "units.pressure", "not a pressure"),
    (["path.P_max='kPa'"], "path.P_max", "not a quantity"),
    (["units.R=300"], "units.R", "a quantity with units"),
]


@pytest.mark.parametrize("sets, key, what", BAD)
def test_a_wrong_dimension_exits_2_with_one_line_naming_the_key(sets, key, what, tmp_path, capsys):
    args = ["solve", "paper-free-C0.3", "--out", str(tmp_path / "out")]
    for s in [*UNITS, *sets]:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and what in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("sets, key", [
    (["path.P_max='120 kPa'"], "path.P_max"),  # a quantity without [units]
    (["output.at_rho0=['450 mm']"], "output.at_rho0"),
    (["units.R='300 mm'", "units.C1='0.2 MPa'"], "units.h"),  # a missing h
    (["units.h='1 mm'", "units.C1='0.2 MPa'"], "units.R"),
    (["units.R='300 mm'", "units.h='1 mm'"], "units.C1"),  # no stress unit
])
def test_a_quantity_without_units_or_a_missing_unit_exits_2_naming_the_key(sets, key, tmp_path, capsys):
    args = ["solve", "paper-free-C0.3", "--out", str(tmp_path / "out")]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and "Traceback" not in err[0], err


def test_gas_control_with_units_takes_the_atmosphere_as_its_ambient_pressure():
    # S h / R = 0.2 MPa * 3 mm / 300 mm = 2 kPa: the atmosphere 101.325 kPa is P_a = 50.6625
    scene = load_scene("paper-free-C0.3", ["units.R='300 mm'", "units.h='3 mm'", "units.C1='0.2 MPa'",
                                           "load.control='gas'", "path.m_max=1.5"])
    assert scene.load.P_ambient == 50.6625
    given = load_scene("paper-free-C0.3", [*UNITS, "load.control='gas'", "load.P_ambient='1 bar'",
                                           "path.m_max=1.5"])
    assert given.load.P_ambient == 100.0


def test_without_units_nothing_is_converted_and_pint_is_not_imported():
    code = ("import sys, fem_torus.cli\nfrom fem_torus.scene import load_scene\n"
            "s = load_scene('paper-free-C0.3')\nprint('pint' in sys.modules, s.units)\n"
            "load_scene('tube-kPa-compliant-k20')\nprint('pint' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "None", "True"]
    assert "units" not in scene_to_dict(load_scene("paper-free-C0.3"))


# -- the columns -------------------------------------------------------------------------------


def test_physical_columns_match_a_hand_conversion(tmp_path):
    """Inches, psi, gallons and MPa (factors by hand: 1 in = 0.0254 m, 1 psi = 0.45359237 kg g0 /
    in^2, 1 gal = 231 in^3), to 1e-12 relative."""
    scene = load_scene("paper-free-C0.3", ["units.R='12 in'", "units.h='0.06 in'", "units.C1='30 psi'",
                                           "units.length='in'", "units.volume='gal'",
                                           "units.stress='MPa'", "path.P_max='0.6 psi'",
                                           "output.at_P=['0.3 psi']", "output.at_rho0=[]",
                                           "path.rho0_max=3.0", *SMALL])
    trace_to_folder(scene, "fe", tmp_path / "run")
    rows = _rows(tmp_path / "run" / "path.csv")
    psi = 0.45359237 * 9.80665 / 0.0254**2  # Pa
    unit_p = 30 * 0.06 / 12  # C1 h / R in psi
    gal = 231 * 0.0254**3  # m^3
    unit_V = (12 * 0.0254) ** 3 / gal  # R^3 in gal
    for row in rows:
        assert _close(row["p_psi"], float(row["P"]) * unit_p, 1e-12)
        for c in ("rho0", "rho_pi", "eta_max", "contact_length"):
            assert _close(row[f"{c}_in"], float(row[c]) * 12, 1e-12)
        assert _close(row["volume_gal"], float(row["volume"]) * unit_V, 1e-12)
        if row["dP_dV"]:
            assert _close(row["dP_dV_psi_per_gal"], float(row["dP_dV"]) * unit_p / unit_V, 1e-12)
        else:
            assert row["dP_dV_psi_per_gal"] == ""
        for c in ("sigma1_0", "sigma2_0", "sigma1_pi", "sigma2_pi", "sigma1_max", "sigma2_max"):
            assert _close(row[f"{c}_MPa"], float(row[c]) * 30 * psi / 1e6, 1e-12)
        for c, t in (("lambda3_0", "thickness_0"), ("lambda3_pi", "thickness_pi"),
                     ("lambda3_min", "thickness_min")):
            assert _close(row[f"{t}_in"], float(row[c]) * 0.06, 1e-12)
    assert float(rows[-1]["p_psi"]) == pytest.approx(0.6, rel=1e-12)


def test_true_stress_and_thickness_columns_follow_from_T_and_the_stretches():
    result = trace_path(load_scene("paper-free-C0.3", [*SMALL, "path.P_max=3.0", "output.at_P=[1.0, 3.0]",
                                                     "output.at_rho0=[]"]))
    assert not any(c.endswith("_kPa") for c in result.states[-1].row())  # no units: no physical
    for state in result.states:
        row = state.row()
        for end in ("0", "pi"):
            lam3 = row[f"lambda3_{end}"]
            assert _close(lam3, 1.0 / (row[f"l1_{end}"] * row[f"l2_{end}"]), 1e-14)  # taut path
            assert _close(row[f"sigma1_{end}"], row[f"T1_{end}"] / lam3, 1e-14, 1e-300)
            assert _close(row[f"sigma2_{end}"], row[f"T2_{end}"] / lam3, 1e-14, 1e-300)
        f = state.fields()
        area = f["lam1"] * f["lam2"]  # sigma = lam1 lam2 T, on the meridian points
        assert row["sigma1_max"] == float(np.max(area * f["T1"]))
        assert row["sigma2_max"] == float(np.max(area * f["T2"]))
        assert row["lambda3_min"] == float(np.min(1.0 / (f["lam1"] * f["lam2"])))
        assert row["lambda3_min"] <= min(row["lambda3_0"], row["lambda3_pi"]) * (1 + 1e-14)
    last = result.states[-1].row()
    assert last["sigma1_pi"] > last["T1_pi"] > 0  # thinned wall: the true stress is larger


def test_a_wrinkled_wall_is_as_thick_as_its_natural_width():
    # taut, wrinkled along the meridian (lam2 below lam1^-1/2), around it, slack
    lam1 = np.array([1.2, 4.0, 0.3, 0.9])
    lam2 = np.array([1.1, 0.3, 4.0, 0.8])
    assert np.allclose(wall_stretch(lam1, lam2), [1 / 1.32, 0.5, 0.5, 1.0], rtol=1e-15, atol=0)
    f = stress_fields({"lam1": lam1, "lam2": lam2, "T1": np.array([1.0, 2.0, 0.0, 0.0]),
                       "T2": np.array([1.0, 0.0, 3.0, 0.0])})
    # T is per length of the mean surface: sigma = lam1 lam2 T (= T / lambda3 where taut)
    assert np.allclose(f["sigma1"], [1.32, 2.4, 0.0, 0.0], rtol=1e-15, atol=0)
    assert np.allclose(f["sigma2"], [1.32, 0.0, 3.6, 0.0], rtol=1e-15, atol=0)


class _State:
    """A solver state of the result stage's protocol (any solver)."""

    def __init__(self, step, P, stretch):
        theta = np.linspace(0.0, math.pi, 9)
        self.step, self.P, self.requested, self.kind = step, P, False, "step"
        lam1 = 1.0 + (stretch - 1.0) * theta / math.pi
        self._fields = {"theta": theta, "rho": 1.0 + 0.5 * np.cos(theta), "eta": 0.5 * np.sin(theta),
                        "lam1": lam1, "lam2": np.full(9, 1.1), "T1": np.full(9, 1.0),
                        "T2": np.full(9, 0.5), "sigma_n": np.zeros(9)}
        self._row = {"step": step, "P": P, "rho0": 1.5 + P, "rho_pi": 0.5, "eta_max": 0.5,
                     "l1_0": 1.0, "l2_0": 1.1, "l1_pi": stretch, "l2_pi": 1.1, "T1_0": 1.0,
                     "T2_0": 0.5, "T1_pi": 1.0, "T2_pi": 0.5, "T1_min": 1.0, "T2_min": 0.5,
                     "l2_min": 1.1, "contact_angle": 0.0, "contact_length": 0.0, "requested": 0,
                     "volume": 5.0, "dP_dV": 0.25 if step else math.nan}

    def row(self):
        return dict(self._row)

    def fields(self):
        return dict(self._fields)


def test_the_result_stage_adds_the_columns_for_any_solver():
    scene = load_scene("tube-kPa-compliant-k20")
    stage = ResultStage(scene)
    row = stage.state(_State(1, 2.0, 2.0)).row()
    assert row["p_kPa"] == 2.0 and row["rho0_mm"] == 3.5 * 300 and row["volume_L"] == 5.0 * 27.0
    assert row["dP_dV_kPa_per_L"] == 0.25 / 27.0
    assert row["sigma1_pi_MPa"] == pytest.approx(2.0 * 1.1 * 0.2, rel=1e-15)
    assert row["thickness_pi_mm"] == pytest.approx(1.5 / 2.2, rel=1e-15)
    assert stage.state(_State(0, 0.0, 1.0)).row()["dP_dV_kPa_per_L"] is None


# -- the fit range -----------------------------------------------------------------------------


def _stretch_warnings(caplog):
    return [r for r in caplog.records if r.levelno == logging.WARNING and "max_stretch" in r.getMessage()]


def test_the_ogden_scene_says_when_it_leaves_the_range_of_its_fit(caplog):
    scene = load_scene("free-ogden", [*SMALL, "path.rho0_max=8.0"])
    assert scene.material.max_stretch == 7.6  # Treloar's uniaxial data, stated in the scene
    with caplog.at_level(logging.WARNING):
        result = trace_path(scene)
    events = result.events_of("stretch_limit")
    assert len(events) == 1 and len(_stretch_warnings(caplog)) == 1
    peak = [max(float(np.max(s.fields()["lam1"])), float(np.max(s.fields()["lam2"])))
            for s in result.states]
    first = next(i for i, p in enumerate(peak) if p > 7.6)
    assert events[0]["P"] == result.states[first].P and events[0]["rho0"] == result.states[first]["rho0"]
    detail = events[0]["detail"]
    assert events[0]["theta"] == pytest.approx(math.pi) and detail.startswith("lambda1 = ")
    assert "> material.max_stretch = 7.6" in detail
    assert max(peak[:first]) <= 7.6 < max(peak)


def test_a_stretch_limit_is_one_event_and_one_warning_and_a_resume_adds_none(caplog):
    scene = load_scene("paper-free-C0.3", ["material.max_stretch=1.5"])
    with caplog.at_level(logging.WARNING):
        stage = ResultStage(scene)
        for step, stretch in enumerate([1.0, 1.4, 1.6, 1.8, 1.2, 1.9]):
            stage.state(_State(step, 0.1 * step, stretch))
    (event,) = stage.result.events_of("stretch_limit")
    assert event["P"] == pytest.approx(0.2) and event["theta"] == pytest.approx(math.pi)
    assert event["detail"].startswith("lambda1 = 1.6 > material.max_stretch = 1.5")
    assert len(_stretch_warnings(caplog)) == 1
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        again = ResultStage(scene)
        again.resumed(_State(3, 0.3, 1.8))  # a checkpoint past the limit: the event is on disk
        again.state(_State(4, 0.4, 1.9))
    assert again.result.events_of("stretch_limit") == [] and len(_stretch_warnings(caplog)) == 1


def test_max_stretch_must_exceed_one(capsys, tmp_path):
    args = ["solve", "free-ogden", "--set", "material.max_stretch=1.0", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "material.max_stretch: must be > 1" in err[0]


# -- the files ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_resolved_scene_reads_back_and_resumes(tmp_path, capsys):
    out = tmp_path / "tube"
    args = ["solve", "tube-kPa-compliant-k20", "--set", "fe.elements=32", "--set", "output.vtk=true",
            "--set", "output.vtk_n_phi=8", "--out", str(out)]
    assert main(args) == 0
    raw = tomllib.loads((out / "scene.toml").read_text())
    assert raw["units"] == {"R": "300 mm", "h": "1.5 mm", "C1": "0.2 MPa", "pressure": "kPa",
                            "length": "mm", "volume": "L", "stress": "MPa"}
    assert raw["path"]["P_max"] == 7.0 and raw["output"]["at_P"] == [1.0, 2.0, 3.0, 4.0]
    assert load_scene(out / "scene.toml") == load_scene("tube-kPa-compliant-k20", ["fe.elements=32",
                                                        "output.vtk=true", "output.vtk_n_phi=8"])
    before = (out / "path.csv").read_text()
    assert main([*args, "--resume"]) == 0
    assert (out / "path.csv").read_text() == before
    assert main(["solve", str(out / "scene.toml"), "--out", str(tmp_path / "again")]) == 0
    assert (tmp_path / "again" / "path.csv").read_text() == before

    # VTK: the displacement is the deformed minus the undeformed position
    r = 0.5
    for kind in ("meridian", "torus"):
        mesh = meshio.read(sorted((out / "vtk").glob(f"{kind}_*.vtu"))[-1])
        pts, d = mesh.points, mesh.point_data["displacement"]
        theta = mesh.point_data["theta"]
        x = pts - d  # the undeformed position
        assert np.allclose(np.hypot(x[:, 0], x[:, 1]), 1 + r * np.cos(theta), rtol=0, atol=1e-13)
        assert np.allclose(x[:, 2], r * np.sin(theta), rtol=0, atol=1e-13)
        # same azimuth as the deformed point: the displacement lies in the meridian plane
        assert np.allclose(pts[:, 0] * x[:, 1] - pts[:, 1] * x[:, 0], 0.0, atol=1e-13)
        assert np.array_equal(mesh.point_data["displacement_mm"], d * 300.0)
        pd = mesh.point_data
        assert np.allclose(pd["sigma1_MPa"], pd["T1"] * pd["lam1"] * pd["lam2"] * 0.2, rtol=1e-14, atol=0)
        assert np.allclose(pd["thickness_mm"], 1.5 / (pd["lam1"] * pd["lam2"]), rtol=1e-14, atol=0)


def test_vtk_without_units_has_the_displacement_and_no_physical_arrays(tmp_path):
    out = tmp_path / "free"
    assert main(["solve", "paper-free-C0.3", "--set", "fe.elements=16", "--set", "path.P_max=1.0",
                 "--set", "output.at_P=[1.0]", "--set", "output.at_rho0=[]", "--set",
                 "output.vtk_n_phi=8", "--set", "path.rho0_max=3.0", "--vtk", "--out", str(out)]) == 0
    (torus,) = (out / "vtk").glob("torus_*.vtu")
    mesh = meshio.read(torus)
    assert mesh.point_data["displacement"].shape == (len(mesh.points), 3)
    assert {"lambda3", "sigma1", "sigma2"} <= set(mesh.point_data)
    assert not [n for n in mesh.point_data if n.endswith(("_MPa", "_mm"))]


def test_scenes_keys_name_each_laws_stress_unit():
    from fem_torus.scene import describe_keys

    docs = {key: doc for key, _default, doc in describe_keys()}
    assert "units.C1 for mooney-rivlin, neo-hookean" in docs["units.C1"]
    assert "units.mu for neo-hookean, gent, ogden" in docs["units.C1"]
    assert "units.C10 for yeoh" in docs["units.C1"] and "any law" in docs["units.S"]
    assert "stretch_limit" in docs["material.max_stretch"]


@pytest.mark.slow
def test_the_shooting_reference_gets_the_same_physical_columns(tmp_path):
    """Both solvers' states pass the result stage: the shooting rows carry the columns, and
    they agree with the FE's at a requested state to the solvers' agreement (about 1e-6 on the
    default 128 elements; 1e-5 asserted)."""
    scene = load_scene("tube-kPa-compliant-k20", ["path.P_max='2 kPa'", "output.at_P=['1 kPa']"])
    fe = trace_to_folder(scene, "fe", tmp_path / "fe")
    ref = trace_to_folder(scene, "shooting", tmp_path / "shooting")
    a, b = fe.at(P=1.0).row(), ref.at(P=1.0).row()
    for c in ("p_kPa", "rho0_mm", "sigma1_pi_MPa", "sigma2_0_MPa", "thickness_pi_mm", "volume_L"):
        assert _close(a[c], b[c], 1e-5), c
    rows = _rows(tmp_path / "shooting" / "path.csv")
    assert all(_close(r["p_kPa"], r["P"], 1e-15, 1e-300) for r in rows)  # C1 h / R = 1 kPa
