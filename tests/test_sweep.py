"""Sweeps: grid parsing, local processes vs a Dask LocalCluster, skip-what-is-done."""

from __future__ import annotations

import csv

import pytest

from fem_torus.cli import main
from fem_torus.errors import InputError
from fem_torus.scene import load_scene
from fem_torus.sweep import grid_points, parse_grid, run_sweep

# short compliant paths: cheap with the FE solver, still with contact
BASE = ["path.P_max=1.0", "path.rho0_max=4.0", "output.at_P=[0.5, 1.0]"]
GRIDS = ["rim.k=20,200", "material.C2=0.3:0.5:2"]


def _table(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_parse_grid_forms():
    assert parse_grid("rim.k=20,100,1000") == ("rim.k", [20, 100, 1000])
    key, values = parse_grid("material.C2=0.2:0.6:5")
    assert key == "material.C2"
    assert values == pytest.approx([0.2, 0.3, 0.4, 0.5, 0.6], abs=1e-15)  # linspace, inclusive
    for bad in ("rim.k", "k=1,2", "rim.k=1:2", "rim.k=a:b:3", "rim.k=1:2:0"):
        with pytest.raises(InputError, match="--grid"):
            parse_grid(bad)


def test_grid_points_are_validated_before_running():
    scene = load_scene("paper-compliant-k20-C0.3", BASE)
    assert len(grid_points(scene, [parse_grid(g) for g in GRIDS])) == 4
    with pytest.raises(InputError, match=r"rim\.k: must be > 0"):
        grid_points(scene, [parse_grid("rim.k=20,-1")])


def test_local_processes_and_dask_give_identical_tables(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    scene = load_scene("paper-compliant-k20-C0.3", BASE)
    grids = [parse_grid(g) for g in GRIDS]
    local = run_sweep(scene, grids, tmp_path / "local", solver="fe", workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask_rows = run_sweep(scene, grids, tmp_path / "dask", solver="fe",
                              scheduler=cluster.scheduler_address)
    assert local == dask_rows
    assert _table(tmp_path / "local" / "sweep.csv") == _table(tmp_path / "dask" / "sweep.csv")
    assert all(r["converged"] == "1" for r in local)
    # physics, not just bookkeeping: a stiffer rim holds the shrinking inner equator closer
    # to the rim radius 1 - r, so lam2(pi) = rho(pi)/(1 - r) is closer to 1 for k = 200
    by_key = {(float(r["rim.k"]), float(r["material.C2"])): r for r in local}
    for C2 in (0.3, 0.5):
        soft, stiff = by_key[(20.0, C2)], by_key[(200.0, C2)]
        assert abs(float(stiff["l2_pi@P=1"]) - 1.0) < abs(float(soft["l2_pi@P=1"]) - 1.0)
    assert (tmp_path / "local" / "sweep_map.png").stat().st_size > 5000


def test_rerun_skips_done_points(tmp_path, monkeypatch):
    scene = load_scene("paper-compliant-k20-C0.3", BASE)
    grids = [parse_grid("rim.k=20,200")]
    first = run_sweep(scene, grids, tmp_path, solver="fe", workers=1)
    import fem_torus.sweep as sweep_mod

    def refuse(*args, **kwargs):  # any run now would be a failure of skip-what-is-done
        raise AssertionError("a finished point was run again")

    monkeypatch.setattr(sweep_mod, "_make_executor", refuse)
    again = run_sweep(scene, grids, tmp_path, solver="fe", workers=1)
    assert again == first


def test_sweep_cli_bad_grid(capsys):
    assert main(["sweep", "paper-compliant-k20-C0.3", "--grid", "rim.q=1,2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "rim.q: unknown key" in err
