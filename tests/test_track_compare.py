"""``modes.track`` in both solvers, compared: the n = 0 instability of the free neo-Hookean torus.

Reference: its pressure maximum at P = 3.0010024 (the issue's value, to 1e-7), where the
static tangent is singular and the lowest symmetric n = 0 elastic omega^2 vanishes; each
solver locates it from its own modes (the FE's generalized eigenproblem, the shooting
reference's linearised meridian equations). Under volume control the event disappears.
"""

from __future__ import annotations

import csv

import pytest

from fem_torus.cli import main
from fem_torus.results import read_folder

TRACK = ["--set", "modes.track=true", "--set", "modes.n=[0]"]


def _instabilities(folder):
    return [e for e in read_folder(folder).events if e["kind"] == "instability"]


@pytest.mark.slow
def test_both_solvers_locate_the_n0_instability_at_the_pressure_maximum(tmp_path):
    out = tmp_path / "cmp"
    assert main(["-q", "compare", "free-neo-hookean", *TRACK, "--out", str(out)]) == 0
    fe, sh = _instabilities(out / "fe"), _instabilities(out / "shooting")
    assert len(fe) == len(sh) == 1
    for ev in (fe[0], sh[0]):
        assert ev["detail"].startswith("n = 0, symmetric")
        assert ev["P"] == pytest.approx(3.0010024, abs=1e-7)
    # against each other: each root to its solver's tolerance (measured 8e-10 apart)
    assert fe[0]["P"] == pytest.approx(sh[0]["P"], rel=1e-8)
    with open(out / "compare.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["state"] == "instability"]
    assert rows and all(float(r["rel_diff"]) < 1e-6 for r in rows)


@pytest.mark.slow
def test_volume_control_has_no_n0_instability_in_either_solver(tmp_path):
    for command, sub in (("solve", "fe"), ("shoot", "shooting")):
        out = tmp_path / sub
        assert main(["-q", command, "free-neo-hookean", *TRACK, "--set", "load.control=volume",
                     "--set", "path.V_max=25", "--out", str(out)]) == 0
        events = read_folder(out).events
        assert not [e for e in events if e["kind"] == "instability"], sub
        assert [e["kind"] for e in events].count("pressure_maximum") == 1, sub


@pytest.mark.slow
def test_the_compliant_rim_loses_stability_to_n1_before_the_wrinkling_onset(tmp_path):
    """Found by tracking: on the paper's compliant scene the lowest n = 1 symmetric elastic
    omega^2 (a lateral shift of the torus on its springs) crosses zero at P = 5.17863, before
    the wrinkling onset at P = 5.19044. Both solvers, each from its own modes; measured
    4.7e-8 apart (the FE on its default mesh for fe.accuracy = 1e-6)."""
    out = tmp_path / "cmp"
    assert main(["-q", "compare", "paper-compliant-k20-C0.3", "--set", "modes.track=true",
                 "--set", "modes.n=[1]", "--out", str(out)]) == 0
    fe, sh = _instabilities(out / "fe"), _instabilities(out / "shooting")
    assert len(fe) == len(sh) == 1
    assert fe[0]["detail"].startswith("n = 1, symmetric")
    assert fe[0]["P"] == pytest.approx(5.17863, abs=1e-5)
    assert fe[0]["P"] == pytest.approx(sh[0]["P"], rel=1e-6)
    onset = [e for e in read_folder(out / "fe").events if e["kind"] == "wrinkling_onset"]
    assert onset and onset[0]["P"] > fe[0]["P"] + 0.01
