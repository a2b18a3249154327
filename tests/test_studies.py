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


@pytest.mark.slow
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
    assert {"wall_s", "error", "err_est", "effectivity"} <= set(rows[0])
    assert float(rows[1]["error"]) < float(rows[0]["error"])
    # the FE runs' estimates predict their errors (effectivity 0.99 and 1.02 on 8 and 16 P2
    # elements); the shooting run has none
    assert all(0.3 <= float(r["effectivity"]) <= 3.0 for r in rows[:2])
    assert rows[2]["err_est"] == rows[2]["effectivity"] == ""
    # the diagram has one series per (solver, variant): FE P2 and shooting newton
    img = imread(tmp_path / "error_vs_time.png")[..., :3]
    ink = np.any(img < 0.9, axis=-1).mean()  # an empty axes frame with labels is 1.9 % (300 dpi)
    assert 0.022 < ink < 0.6 and img.std() > 0.05


def test_cli_rejects_bad_ladders(capsys):
    assert main(["study", "error-vs-time", "paper-free-C0.3", "--orders", "4"]) == 2
    assert "--orders: allowed 1, 2, 3" in capsys.readouterr().err
    assert main(["study", "error-vs-time", "paper-free-C0.3", "--rtols", "1e-8,x"]) == 2
    assert "--rtols" in capsys.readouterr().err


class _Marked:
    """The FE solver, with a warning logged on every trace and the 8-element runs stopped."""

    def __init__(self, real):
        self.real, self.name, self.calls = real, real.name, 0

    def trace_path(self, scene):
        import dataclasses
        import logging

        self.calls += 1
        logging.getLogger("fem_torus.fe.path").warning(
            "coarse mesh on %d elements (a warning of every trace)", scene.fe.elements)
        result = self.real.trace_path(scene)
        if scene.fe.elements == 8:
            return dataclasses.replace(result, completed=False, reason="stopped by the test")
        return result


class _FineFE:
    """A stand-in for the shooting reference, quick to run: the FE on 64 P2 elements."""

    name = "shooting"

    def __init__(self, fe):
        self.fe = fe

    def trace_path(self, scene):
        return self.fe.trace_path(scene.replace(**{"fe.elements": 64, "fe.order": 2}))


@pytest.fixture
def marked_fe(monkeypatch):
    from fem_torus.app import SOLVERS
    from fem_torus.studies import error_vs_time as study_mod

    fake = _Marked(SOLVERS["fe"])
    monkeypatch.setattr(study_mod, "SOLVERS", {"fe": fake, "shooting": _FineFE(SOLVERS["fe"])})
    return fake


def test_an_incomplete_run_is_marked_in_table_figure_and_exit_status(tmp_path, capsys, caplog,
                                                                       marked_fe):
    args = ["study", "error-vs-time", "paper-free-C0.3", "--out", str(tmp_path),
            "--orders", "2", "--elements", "8,16", "--rtols", "1e-8",
            "--methods", "newton", "--repeats", "3"]
    for s in SETS:
        args += ["--set", s]
    with caplog.at_level("WARNING"):
        assert main(args) == 3  # a run did not complete
    assert marked_fe.calls == 6  # 2 meshes x 3 timing repeats
    # each warning once, although every one of the three repeats of a mesh logs it
    for n in (8, 16):
        said = [r for r in caplog.records if r.getMessage().startswith(f"coarse mesh on {n} ")]
        assert len(said) == 1
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("solver"))
    assert header.split() == ["solver", "variant", "resolution", "wall_s", "error", "err_est",
                              "effectivity", "completed"]
    rows = {line.split()[2]: line.split() for line in out.splitlines()
            if line.startswith("fe ")}
    assert rows["8"][-1] == "0" and rows["16"][-1] == "1"
    assert "1 of 3 runs did not complete" in out and "fe P2 8: stopped by the test" in out
    with open(tmp_path / "error_vs_time.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [(r["resolution"], r["completed"], r["reason"]) for r in table] == [
        ("8", "0", "stopped by the test"), ("16", "1", ""), ("1e-08", "1", "")]
    # each FE run estimates its error (64 P2 elements stand in for the reference here: their
    # own error, ~1e-5, is below the estimate of 16 elements, 3e-3, by 300)
    for r in table[:2]:
        assert float(r["effectivity"]) == pytest.approx(float(r["err_est"]) / float(r["error"]),
                                                        rel=1e-15)
    assert 0.9 <= float(table[1]["effectivity"]) <= 1.1
    assert table[2]["err_est"] == table[2]["effectivity"] == ""


def test_the_figure_rings_incomplete_runs_and_keeps_its_legend_off_the_points():
    from fem_torus.studies.error_vs_time import Run, StudyResult, plot

    study = StudyResult([Run("fe", "P2", 8, 0.1, 1e-3, 10, False, reason="stopped"),
                         Run("fe", "P2", 16, 0.2, 1e-5, 10, True),
                         Run("shooting", "newton", 1e-6, 0.5, 2e-4, 10, True),
                         Run("shooting", "nelder-mead", 1e-6, 3.0, float("inf"), 4, False)],
                        "shooting newton rtol=1e-07")
    fig = plot(study)
    (ax,) = fig.axes
    (ring,) = [ln for ln in ax.get_lines() if ln.get_label() == "did not complete (completed = 0)"]
    np.testing.assert_allclose(ring.get_xdata(), [0.1])
    np.testing.assert_allclose(ring.get_ydata(), [1e-3])
    # the run that reached no state (error = inf) sits at the top edge, ringed too
    tops = [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [3.0]]
    assert tops and all(list(ln.get_ydata()) == [0.97] for ln in tops)
    assert any(ln.get_marker() == "o" and ln.get_markeredgecolor() == "k" for ln in tops)
    # the legend is the figure's, outside the axes: it covers no point
    assert ax.get_legend() is None
    (legend,) = fig.legends
    fig.canvas.draw()
    box = legend.get_window_extent()
    for ln in ax.get_lines():
        for xy in ln.get_transform().transform(np.column_stack([ln.get_xdata(), ln.get_ydata()])):
            assert not box.contains(*xy)
    labels = [t.get_text() for t in legend.get_texts()]
    assert "did not complete (completed = 0)" in labels and "FE P2" in labels


def test_the_figure_draws_each_estimate_hollow_at_its_run_s_time():
    """An FE run's err_est is a hollow marker of its variant's colour at the run's wall time
    (one legend entry for all); a run without one (shooting, a failed estimate) has none."""
    from fem_torus.studies.error_vs_time import Run, StudyResult, plot

    nan = float("nan")
    study = StudyResult([Run("fe", "P2", 8, 0.1, 1e-3, 10, True, err_est=1.2e-3),
                         Run("fe", "P2", 16, 0.2, 1e-5, 10, True, err_est=nan),
                         Run("fe", "P1", 16, 0.3, 1e-2, 10, True, err_est=6e-3),
                         Run("shooting", "newton", 1e-6, 0.5, 2e-4, 10, True)],
                        "shooting newton rtol=1e-07")
    assert study.runs[0].effectivity == pytest.approx(1.2, rel=1e-15)
    assert np.isnan(study.runs[1].effectivity) and np.isnan(study.runs[3].effectivity)
    (ax,) = plot(study).axes
    hollow = [ln for ln in ax.get_lines() if ln.get_markerfacecolor() == "none" and len(ln.get_xdata())]
    assert sorted((tuple(ln.get_xdata()), tuple(ln.get_ydata())) for ln in hollow) == [
        ((0.1,), (1.2e-3,)), ((0.3,), (6e-3,))]
    solid = {ln.get_label(): ln for ln in ax.get_lines() if ln.get_label().startswith("FE P")}
    for ln in hollow:  # the variant's colour and marker
        line = solid["FE P2" if ln.get_xdata()[0] == 0.1 else "FE P1"]
        assert (ln.get_color(), ln.get_marker()) == (line.get_color(), line.get_marker())
    (legend,) = plot(study).legends
    assert "FE estimate err_est (hollow)" in [t.get_text() for t in legend.get_texts()]


def test_the_default_ladder_is_the_quick_one_and_full_the_published_one():
    from types import SimpleNamespace

    from fem_torus.studies.error_vs_time import FULL, QUICK, ladder_options

    none = SimpleNamespace(orders=None, elements=None, rtols=None, methods=None)
    assert ladder_options(False, none) == {"orders": "1,2", "elements": "8,16,32,64,128,256",
                                           "rtols": "1e-06,1e-08,1e-10,1e-12", "methods": "newton"}
    full = ladder_options(True, SimpleNamespace(orders=None, elements="8,16", rtols=None,
                                                methods=None))
    assert full["elements"] == "8,16" and full["methods"] == "newton,nelder-mead"
    assert max(QUICK["elements"]) == 256 and max(FULL["elements"]) == 1024


@pytest.mark.slow
def test_the_tour_command_runs_the_quick_ladder_once_per_warning(tmp_path, capsys, caplog):
    # the README tour's command with no options: 12 FE runs and 4 shooting runs, all complete
    with caplog.at_level("WARNING"):
        assert main(["study", "error-vs-time", "paper-compliant-k20-C0.3",
                     "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    runs = [line.split() for line in out.splitlines() if line.startswith(("fe ", "shooting "))]
    assert len(runs) == 16 and all(r[-1] == "1" for r in runs)
    said = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert said and len(said) == len(set(said))
