"""``fem-torus solve`` writes the interface files, and they hold what the Python API returns."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.cli import main
from fem_torus.fe import trace_path
from fem_torus.results import EVENT_COLUMNS, PATH_COLUMNS


def _read_csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_solve_writes_the_files_and_they_match_the_api(tmp_path):
    out = tmp_path / "free"
    code = main(["solve", "paper-free-C0.3", "--out", str(out)])
    assert code == 0
    for name in ("path.csv", "events.csv", "states.npz", "scene.toml"):
        assert (out / name).is_file()
    rows = _read_csv(out / "path.csv")
    assert list(rows[0])[: len(PATH_COLUMNS)] == PATH_COLUMNS
    api = trace_path(load_scene("paper-free-C0.3"))
    assert len(rows) == len(api.states)
    for row, state in zip(rows, api.states, strict=True):
        ref = state.row()
        for col in PATH_COLUMNS:
            # floats are written with repr(): the solve is deterministic, so they agree exactly
            assert float(row[col]) == pytest.approx(float(ref[col]), rel=1e-15, abs=1e-300), col
    header = (out / "events.csv").read_text(encoding="utf-8").splitlines()[0]
    assert header.split(",") == EVENT_COLUMNS
    assert len(_read_csv(out / "events.csv")) == len(api.events)
    npz = np.load(out / "states.npz")
    requested = [s for s in api.states if s.requested]
    assert list(npz["step"]) == [s.step for s in requested]
    f = requested[0].fields()
    assert np.array_equal(npz["theta"], f["theta"])
    assert np.allclose(npz["lam1"][0], f["lam1"], rtol=1e-15, atol=0)
    for key in ("rho", "eta", "lam1", "lam2", "T1", "T2", "sigma_n", "theta_q", "T2_q"):
        assert key in npz


def test_stopped_path_exits_3_and_keeps_its_states(tmp_path, capsys):
    out = tmp_path / "short"
    code = main(["solve", "paper-free-C0.3", "--set", "path.max_steps=6", "--out", str(out)])
    assert code == 3
    rows = _read_csv(out / "path.csv")
    events = _read_csv(out / "events.csv")
    assert len(rows) >= 6
    assert events[-1]["kind"] == "stopped" and "max_steps" in events[-1]["detail"]
    assert "stopped" in capsys.readouterr().err


def test_bad_fe_key_exits_2_with_the_allowed_values(tmp_path, capsys):
    code = main(["solve", "paper-free-C0.3", "--set", "fe.order=4", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "fe.order" in err and "1, 2, 3" in err


def test_rigid_rim_with_hierarchical_p3_is_refused(tmp_path, capsys):
    code = main(["solve", "paper-rigid-C0.3", "--set", "fe.order=3", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    # the scene check names the key and the allowed orders (one line, no traceback)
    assert code == 2 and "fe.order" in err and "1 or 2" in err and "Traceback" not in err


# -- class 7: a path that runs into a wall ends with exit 3 and a stopped event --------------------


def _last_event(out):
    return _read_csv(out / "events.csv")[-1]


def test_a_singular_tangent_stops_the_path_with_exit_3(tmp_path, capsys, monkeypatch):
    # a tangent that LAPACK finds exactly singular from P = 1.6 on (as a penalty that swamps
    # the membrane would make it; such rims are refused by the scene, see the next test)
    from fem_torus.fe import linear

    factor = linear.BorderedBand.__init__

    def singular_beyond(self, ab, kl, ku, b, c, d, **kwargs):
        factor(self, ab, kl, ku, b, c, d, **kwargs)
        if singular_beyond.P > 1.6:
            raise linear.SingularMatrix("tangent is singular (pivot 7)")

    singular_beyond.P = 0.0
    from fem_torus.fe import system

    evaluate = system.PathSystem.evaluate

    def spy(self, x, *args, **kwargs):
        singular_beyond.P = float(x[-1])
        return evaluate(self, x, *args, **kwargs)

    monkeypatch.setattr(linear.BorderedBand, "__init__", singular_beyond)
    monkeypatch.setattr(system.PathSystem, "evaluate", spy)
    out = tmp_path / "stiff"
    code = main(["solve", "paper-compliant-k20-C0.3", "--set", "fe.elements=32", "--set",
                 "path.P_max=2", "--set", "output.at_P=[1.0]", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 3 and "Traceback" not in err
    ev = _last_event(out)
    assert ev["kind"] == "stopped"
    rows = _read_csv(out / "path.csv")
    assert float(ev["P"]) == pytest.approx(float(rows[-1]["P"]), rel=1e-12)
    assert 1.0 <= float(rows[-1]["P"]) < 2.0  # the converged states up to the wall are kept


def test_a_rim_stiffer_than_rigid_is_refused(capsys):
    code = main(["solve", "paper-compliant-k20-C0.3", "--set", "rim.k=1e30"])
    err = capsys.readouterr().err
    assert code == 2 and "rim.k" in err and "rigid" in err and "Traceback" not in err


@pytest.mark.slow
def test_the_inner_equator_reaching_the_axis_stops_the_path_with_exit_3(tmp_path, capsys):
    out = tmp_path / "far"
    code = main(["solve", "paper-free-C0.3", "--set", "path.P_max=50", "--set",
                 "path.rho0_max=1000", "--set", "fe.elements=16", "--set", "fe.ds_max=2",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 3 and "Traceback" not in err
    ev = _last_event(out)
    # beyond the last state the meridian passes through the axis / folds: no membrane there
    assert ev["kind"] == "stopped" and "<= 0" in ev["detail"]
    rows = _read_csv(out / "path.csv")
    assert min(float(r["rho_pi"]) for r in rows) > 0.0
    assert float(rows[-1]["P"]) > 10.0


def test_any_failure_inside_a_running_path_is_exit_3_with_a_stopped_event(tmp_path, monkeypatch,
                                                                           capsys):
    import fem_torus.fe as fe

    real = fe.trace_path

    def breaking(scene, on_state=None, on_event=None, **kw):
        def on(st):
            on_state(st)
            if st.step == 5:
                raise FloatingPointError("overflow encountered in multiply")
        return real(scene, on_state=on, on_event=on_event, **kw)

    monkeypatch.setattr(fe, "trace_path", breaking)
    out = tmp_path / "broken"
    code = main(["solve", "paper-free-C0.3", "--set", "fe.elements=16", "--set", "path.P_max=1",
                 "--set", "output.at_P=[1.0]", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and not any("Traceback" in e for e in err)
    assert err[-1] == ("stopped: FloatingPointError: overflow encountered in multiply after "
                       "step 5 (P = " + err[-1].split("(P = ")[1])
    rows = _read_csv(out / "path.csv")
    assert [int(r["step"]) for r in rows] == list(range(6))  # every state before it is kept
    ev = _last_event(out)
    assert ev["kind"] == "stopped" and "FloatingPointError" in ev["detail"]
    assert float(ev["P"]) == float(rows[-1]["P"])
    assert (out / "states.npz").is_file() and not (out / "states.part").exists()
