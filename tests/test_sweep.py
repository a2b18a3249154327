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


@pytest.mark.slow  # a Dask cluster / two real paths in worker processes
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
    # the map of a 2-key grid: no point reaches the onset by P = 1, so each is a hollow square
    # "no onset before the path's end" (a coloured one would claim an onset pressure)
    from matplotlib.image import imread

    from fem_torus.sweep import plot_map

    fig = plot_map(local, ["rim.k", "material.C2"], tmp_path / "map.png")
    (squares,) = fig.axes[0].collections
    assert len(squares.get_offsets()) == 4 and squares.get_label() == "no onset before the path's end"
    rgb = imread(tmp_path / "local" / "sweep_map.png")[..., :3]
    assert (rgb == imread(tmp_path / "map.png")[..., :3]).all()  # the map the sweep wrote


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


def test_sweep_cli_bad_grid(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "paper-compliant-k20-C0.3", "--grid", "rim.q=1,2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "rim.q: unknown key" in err
    assert list(tmp_path.iterdir()) == []  # bad input makes no folder


# -- a sweep never reuses rows of another problem and never dies with one point --------------------

SMALL = ["fe.elements=16", "path.P_max=1.0", "output.at_P=[1.0]"]


@pytest.mark.slow
def test_rerun_with_a_changed_base_scene_runs_every_point_again(tmp_path):
    grids = [parse_grid("rim.k=20,200")]
    soft = run_sweep(load_scene("paper-compliant-k20-C0.3", SMALL), grids, tmp_path, workers=1)
    harder = run_sweep(load_scene("paper-compliant-k20-C0.3", [*SMALL, "material.C2=0.5"]),
                       grids, tmp_path, workers=1)
    assert [r["id"] for r in soft] == [r["id"] for r in harder]
    for a, b in zip(soft, harder, strict=True):
        assert a["scene_key"] != b["scene_key"]
        # a stiffer material (C2 = 0.5) stretches less at P = 1: lam1(pi) is smaller, by
        # far more than the 1e-7 of a mesh of 16 elements' roundoff
        assert float(b["l1_pi@P=1"]) < float(a["l1_pi@P=1"]) - 1e-3
    # the table is the union by scene: the new base scene's rows, then the earlier ones kept
    assert _table(tmp_path / "sweep.csv")[1:] == [[*r.values()] for r in [*harder, *soft]]


@pytest.mark.slow
def test_a_crashing_point_and_a_dying_worker_are_rows_marked_failed(tmp_path, monkeypatch, capsys):
    import os

    import fem_torus.fe as fe

    real = fe.trace_path

    def fragile(scene, *args, **kwargs):  # forked workers inherit the patch
        if scene.material.C2 == 0.4:
            raise FloatingPointError("overflow in an element")
        if scene.material.C2 == 0.5:
            os._exit(9)  # the worker process dies
        return real(scene, *args, **kwargs)

    monkeypatch.setattr(fe, "trace_path", fragile)
    out = tmp_path / "sw"
    code = main(["sweep", "paper-compliant-k20-C0.3", *sum((["--set", s] for s in SMALL), []),
                 "--grid", "material.C2=0.3,0.4,0.5", "--workers", "2", "--out", str(out)])
    assert code == 3
    rows = {r[1]: r for r in _table(out / "sweep.csv")[1:]}
    header = _table(out / "sweep.csv")[0]
    status, reason = header.index("status"), header.index("reason")
    assert rows["0.3"][status] == "ok"
    assert rows["0.4"][status] == "failed" and "FloatingPointError" in rows["0.4"][reason]
    assert rows["0.5"][status] == "failed" and "worker process died" in rows["0.5"][reason]
    printed = capsys.readouterr().out
    assert "failed: material.C2=0.4" in printed and "failed: material.C2=0.5" in printed
    # failed points are run again by a re-run; the good one is reused
    monkeypatch.setattr(fe, "trace_path", real)
    again = run_sweep(load_scene("paper-compliant-k20-C0.3", SMALL),
                      [parse_grid("material.C2=0.3,0.4,0.5")], out, workers=1)
    assert [r["status"] for r in again] == ["ok", "ok", "ok"]
    assert again[0] == {k: v for k, v in zip(header, rows["0.3"], strict=True)}


def test_bad_scheduler_address_is_one_line(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    code = main(["sweep", "paper-compliant-k20-C0.3", "--grid", "rim.k=20,200",
                 "--scheduler", "not a scheduler://", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "--scheduler" in err


@pytest.mark.slow
def test_dask_sweep_whose_only_worker_dies_ends_with_failed_rows(tmp_path):
    import signal
    import subprocess
    import sys
    import threading
    import time

    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=0, processes=True, dashboard_address=None) as cluster:
        worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", cluster.scheduler_address,
             "--no-nanny", "--nthreads", "1", "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            with distributed.Client(cluster.scheduler_address) as client:
                client.wait_for_workers(1, timeout=60)
                out, box = tmp_path / "dask", {}
                # shooting paths of several seconds: the worker dies while running one
                scene = load_scene("paper-free-C0.3")
                thread = threading.Thread(target=lambda: box.update(rows=run_sweep(
                    scene, [parse_grid("material.C2=0.3,0.31")], out, solver="shooting",
                    scheduler=cluster.scheduler_address, no_worker_timeout=3.0)))
                t0 = time.monotonic()
                thread.start()
                while not client.processing().get(next(iter(client.scheduler_info()["workers"]), ""), ()):
                    assert time.monotonic() - t0 < 60
                    time.sleep(0.05)
                worker.send_signal(signal.SIGKILL)
                thread.join(timeout=120)
                assert not thread.is_alive(), "the sweep hangs"
        finally:
            worker.kill()
            worker.wait()
    rows = box["rows"]
    assert [r["status"] for r in rows] == ["failed", "failed"]
    assert all("no Dask worker for 3 s" in r["reason"] for r in rows)
    assert len(_table(out / "sweep.csv")) == 3


@pytest.mark.slow  # two real paths in a worker process
def test_a_sweep_over_bundled_meshes_validates_and_runs(tmp_path):
    # each point's scene is written as a resolved dict and read back: fe.mesh must round-trip
    rows = run_sweep(load_scene("paper-compliant-k20-C0.3", SMALL[1:]),
                     [parse_grid("fe.mesh=graded-16,uniform-16")], tmp_path, workers=1)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    # the same problem on two meshes of 16 elements: close, not equal (different nodes)
    a, b = (float(r["l1_pi@P=1"]) for r in rows)
    assert a != b and abs(a - b) < 1e-2 * abs(a)


def test_a_table_name_taken_by_a_folder_is_one_line_and_leaves_no_temporary(tmp_path, capsys):
    out = tmp_path / "sw"
    (out / "sweep.csv").mkdir(parents=True)
    code = main(["sweep", "paper-compliant-k20-C0.3", *sum((["--set", s] for s in SMALL), []),
                 "--grid", "rim.k=20", "--workers", "1", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "sweep.csv" in err
    assert sorted(p.name for p in out.iterdir()) == [".lock", "sweep.csv"]


# -- one folder, one table: a second sweep keeps the first one's rows -------------------------------


def _unique_keys(path):
    rows = _table(path)
    header = rows[0]
    keys = [r[header.index("scene_key")] for r in rows[1:]]
    assert len(keys) == len(set(keys)), "a scene has two rows"
    return rows, header


@pytest.mark.slow
def test_a_second_sweep_into_the_folder_keeps_the_first_ones_rows(tmp_path):
    scene = load_scene("paper-compliant-k20-C0.3", SMALL)
    first = run_sweep(scene, [parse_grid("rim.k=20,200")], tmp_path, workers=1)
    second = run_sweep(scene, [parse_grid("rim.k=200,2000")], tmp_path, workers=1)
    assert second[0] == first[1]  # rim.k = 200: the same scene, its row reused
    rows, header = _unique_keys(tmp_path / "sweep.csv")
    # B's rows in grid order, then A's row that B has not, none lost, none twice
    assert [r[0] for r in rows[1:]] == ["rim.k=200", "rim.k=2000", "rim.k=20"]
    assert rows[1:] == [[*r.values()] for r in [*second, first[0]]]
    # physics of the kept row untouched: the soft rim (k = 20) lets the inner equator move most
    l2 = {r[0]: float(r[header.index("l2_pi@P=1")]) for r in rows[1:]}
    assert abs(l2["rim.k=20"] - 1) > abs(l2["rim.k=200"] - 1) > abs(l2["rim.k=2000"] - 1)
