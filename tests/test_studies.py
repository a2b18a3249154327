"""The work-precision study: files, error ordering and the observed FE orders."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from matplotlib.image import imread

from fem_torus.cli import main
from fem_torus.scene import load_scene
from fem_torus.studies.error_vs_time import error_vs_time, observed_orders

SETS = ["path.rho0_max=2.5", "path.P_max=2.0", "output.at_P=[1.0, 2.0]", "output.at_rho0=[]"]


@pytest.fixture(scope="module")
def study():
    scene = load_scene("paper-free-C0.3", SETS)
    return error_vs_time(scene, orders=(1, 2), elements=(8, 16, 32), rtols=(1e-8, 1e-10),
                         methods=("newton",), repeats=1)


@pytest.mark.slow
def test_observed_fe_orders(study):
    orders = observed_orders(study)
    # smooth free inflation: the nodal and equator quantities converge at the L2 rates h^2
    # (P1) and h^4 (P2, superconvergent at the nodes); 0.3 / 0.5 allow for the pre-asymptotic
    # coarsest mesh
    assert orders["P1"] == pytest.approx(2.0, abs=0.3)
    assert orders["P2"] == pytest.approx(4.0, abs=0.5)


@pytest.mark.slow
def test_errors_fall_with_resolution(study):
    for variant in ("P1", "P2"):
        errs = [r.error for r in study.runs if r.variant == variant]
        assert all(b < a / 3 for a, b in zip(errs, errs[1:], strict=False))  # at least h^1.6
    shoot = {r.resolution: r.error for r in study.runs if r.solver == "shooting"}
    # shooting accuracy follows the integrator tolerance; the reference is rtol 1e-11
    assert shoot[1e-10] < shoot[1e-8] < 1e-5
    assert all(r.completed and np.isfinite(r.wall_s) and r.wall_s > 0 for r in study.runs)


def test_cli_writes_csv_and_png(tmp_path):
    args = ["study", "error-vs-time", "paper-free-C0.3", "--out", str(tmp_path),
            "--orders", "2", "--elements", "8,16", "--rtols", "1e-8",
            "--methods", "newton", "--repeats", "1"]
    for s in SETS:
        args += ["--set", s]
    assert main(args) == 0
    with open(tmp_path / "error_vs_time.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["solver"], r["variant"], float(r["resolution"])) for r in rows] == [
        ("fe", "P2", 8.0), ("fe", "P2", 16.0), ("shooting", "newton", 1e-8)]
    assert {"wall_s", "error"} <= set(rows[0])
    assert float(rows[1]["error"]) < float(rows[0]["error"])
    # the diagram has one series per (solver, variant): FE P2 and shooting newton
    img = imread(tmp_path / "error_vs_time.png")[..., :3]
    ink = np.any(img < 0.9, axis=-1).mean()  # an empty axes frame with labels is 1.9 % (300 dpi)
    assert 0.022 < ink < 0.6 and img.std() > 0.05


def test_cli_rejects_bad_ladders(capsys):
    assert main(["study", "error-vs-time", "paper-free-C0.3", "--orders", "4"]) == 2
    assert "--orders: allowed 1, 2, 3" in capsys.readouterr().err
    assert main(["study", "error-vs-time", "paper-free-C0.3", "--rtols", "1e-8,x"]) == 2
    assert "--rtols" in capsys.readouterr().err
