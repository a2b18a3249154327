"""The solver registry (``fem_torus.app``): one place that names the solvers and what they support."""

from __future__ import annotations

import csv
import dataclasses

import pytest

from fem_torus import load_scene
from fem_torus.app import SOLVERS, Solver, get_solver, trace_to_folder
from fem_torus.cli import main
from fem_torus.errors import InputError
from fem_torus.fe.bench import run_case
from fem_torus.results import PathResult
from fem_torus.scene import key_choices, scene_to_dict
from fem_torus.sweep import run_point

SHORT = ["path.P_max=1.0", "output.at_P=[1.0]", "output.at_rho0=[]", "fe.elements=16"]


def test_registry_names_the_solvers_and_what_they_support():
    assert sorted(SOLVERS) == ["fe", "shooting"]
    assert {s.command for s in SOLVERS.values()} == {"solve", "shoot"}
    assert SOLVERS["shooting"].methods == ("newton", "nelder-mead")
    assert SOLVERS["fe"].methods == key_choices("fe.contact")
    assert all(s.resume for s in SOLVERS.values())
    for name, solver in SOLVERS.items():
        assert get_solver(name) is solver and get_solver(solver.command) is solver


def test_an_unknown_solver_is_bad_input_naming_the_allowed_ones():
    with pytest.raises(InputError, match=r"allowed fe, shooting \(got 'fem'\)"):
        get_solver("fem")
    with pytest.raises(KeyError):
        key_choices("torus.r")  # a number, not a choice


def test_sweep_point_and_registry_give_the_same_state(tmp_path):
    # a sweep point runs the registry's solver: its row carries that solver's numbers
    scene = load_scene("paper-free-C0.3", SHORT)
    result = SOLVERS["fe"].trace_path(scene)
    row = run_point(scene_to_dict(scene), {"rim.k": 1.0}, "fe")
    assert row["status"] == "ok" and row["n_states"] == len(result.states)
    at1 = next(s.row() for s in result.states if s.requested)
    assert row["l1_0@P=1"] == at1["l1_0"]  # same solver, same scene: bit for bit
    bad = run_point(scene_to_dict(scene), {"rim.k": 1.0}, "fem")
    assert bad["status"] == "failed" and "allowed fe, shooting" in bad["reason"]


def test_a_solver_without_resume_refuses_it(tmp_path):
    scene = load_scene("paper-free-C0.3", SHORT)
    frozen = dataclasses.replace(SOLVERS["fe"], resume=False)
    assert isinstance(frozen, Solver)
    with pytest.raises(InputError, match="cannot resume"):
        trace_to_folder(scene, frozen, tmp_path / "run", resume=True)
    assert not (tmp_path / "run").exists()  # refused before any file is made


def test_a_failure_in_the_solver_is_a_broken_path_with_a_stopped_event(tmp_path, monkeypatch):
    scene = load_scene("paper-free-C0.3", SHORT)
    real = Solver.trace_path

    def breaking(self, scene, on_state=None, on_event=None, resume=None):
        def on(st):
            on_state(st)
            if st.step == 3:
                raise ZeroDivisionError("float division by zero")
        return real(self, scene, on_state=on, on_event=on_event, resume=resume)

    monkeypatch.setattr(Solver, "trace_path", breaking)
    seen = []
    result = trace_to_folder(scene, "shooting", tmp_path / "run", on_state=seen.append)
    assert isinstance(result, PathResult) and not result.completed
    assert result.reason.startswith("ZeroDivisionError: float division by zero after step 3")
    assert [s.step for s in seen] == [0, 1, 2, 3]
    with open(tmp_path / "run" / "path.csv", newline="") as fh:
        assert [int(r["step"]) for r in csv.DictReader(fh)] == [0, 1, 2, 3]
    with open(tmp_path / "run" / "events.csv", newline="") as fh:
        last = list(csv.DictReader(fh))[-1]
    assert last["kind"] == "stopped" and float(last["P"]) == seen[-1].P


def test_bench_names_come_from_the_registry(capsys):
    assert main(["bench", "fem"]) == 2
    assert "invalid choice: 'fem' (choose from 'fe', 'shooting')" in capsys.readouterr().err


def test_fe_bench_keeps_the_best_of_its_runs():
    result, wall = run_case(load_scene("paper-free-C0.3", SHORT), repeat=2)
    assert result.completed
    # the best of two timings of the whole call, which contains the solver's own timing
    assert 0.0 < result.stats["wall_s"] <= wall


@pytest.mark.slow
def test_shooting_bench_through_the_registry(capsys):
    args = ["--scenes", "paper-free-C0.3", "--methods", "newton", "--integrators", "compiled"]
    assert SOLVERS["shooting"].run_bench(args) == 0
    lines = capsys.readouterr().out.splitlines()
    # the full path and a short one (P 1-1.1, the one Nelder-Mead would run too)
    full, short = [ln.split() for ln in lines if ln.startswith("paper-free-C0.3")]
    assert full[1:4] == ["newton", "compiled", "full"] and short[3:5] == ["P", "1-1.1"]
    assert not any("stopped early" in ln for ln in lines)
    cells = full
    # every state of the paper's free path converged below the paper's e_max = 1e-10
    assert int(cells[4]) > 10 and float(cells[-1]) < 1e-10
