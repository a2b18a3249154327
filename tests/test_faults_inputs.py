"""Bad input gets one line naming the key or option and what is allowed, and exit status 2.

NaN and inf in command-line options, state lookups at NaN or inf, TOML integers too large for
a float, an unbounded junction refinement and too coarse a mesh for it, the smallest pressure
of a scene, a damaged ``states.npz``, the benchmarks' options.
"""

from __future__ import annotations

import argparse
import io
import logging
import math
import time
from types import SimpleNamespace

import meshio
import numpy as np
import pytest
from test_export import compliant_scene, fake_path, write_fake_folder

from fem_torus import scene as scene_mod
from fem_torus.cli import build_parser, finite_float, main, nonnegative_float, positive_float, positive_int
from fem_torus.errors import InputError, SceneError
from fem_torus.fe.layer import MAX_PARTS, FollowingRefinement
from fem_torus.progress import Progress
from fem_torus.render import select_state
from fem_torus.results import NotOnPath, PathResult, read_state_records, state_at
from fem_torus.scene import describe_keys, load_scene
from fem_torus.studies import stability

BIG = "1" + "0" * 400  # a TOML integer beyond the float range (~1.8e308)


def _one_line_error(capsys, code: int, *words: str) -> str:
    """The run's stderr: exactly one line, ``fem-torus: error: ...``, holding ``words``."""
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("fem-torus: error: ") and "Traceback" not in err, err
    for word in words:
        assert word in err, (word, err)
    return err


# -- 1. NaN and inf in command-line options ------------------------------------------------------


@pytest.mark.parametrize("argv, option", [
    (["study", "stability", "--limit", "nan"], "--limit"),
    (["study", "stability", "--limit", "inf"], "--limit"),
    (["study", "stability", "--limit=-inf"], "--limit"),
    (["study", "stability", "--limit", "0"], "--limit"),
    (["render", "DIR", "--P", "nan"], "--P"),
    (["render", "DIR", "--P", "inf"], "--P"),
    (["render", "DIR", "--P=-1"], "--P"),
    (["study", "error-vs-time", "paper-free-C0.3", "--rtols", "1e-6,nan"], "--rtols"),
    (["study", "error-vs-time", "paper-free-C0.3", "--rtols", "inf"], "--rtols"),
    (["study", "error-vs-time", "paper-free-C0.3", "--repeats", "0"], "--repeats"),
    (["bench", "fe", "--repeat", "0"], "--repeat"),
    (["bench", "shooting", "--nm-P", "nan"], "--nm-P"),
    (["bench", "shooting", "--nm-P", "inf"], "--nm-P"),
    (["bench", "shooting", "--nm-P", "1.0"], "--nm-P"),  # the short paths start at P = 1
])
def test_non_finite_or_out_of_range_options_are_refused(argv, option, capsys, tmp_path):
    argv = [str(tmp_path) if a == "DIR" else a for a in argv]
    if argv[:2] == ["study", "error-vs-time"]:
        argv += ["--out", str(tmp_path / "study")]
    err = _one_line_error(capsys, main(argv), option)
    if "--repeat" not in option:
        assert "finite number" in err
    assert not any(tmp_path.iterdir())  # refused before anything is written


def _float_actions(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _float_actions(sub)
        elif action.type is float:
            yield f"{parser.prog} {'/'.join(action.option_strings) or action.dest}"


def test_no_option_of_any_command_takes_a_plain_float():
    # type=float takes "nan" and "inf"; every float option uses a finite-number type
    assert list(_float_actions(build_parser())) == []


@pytest.mark.parametrize("convert, good, bad", [
    (finite_float, ["-1.5", "0", "1e300"], ["nan", "inf", "-inf", "x", "1e400"]),
    (positive_float, ["1e-300", "2"], ["0", "-1", "nan", "inf"]),
    (nonnegative_float, ["0", "3"], ["-1e-9", "nan", "inf"]),
    (positive_int, ["1", "7"], ["0", "-2", "1.5", "x"]),
])
def test_option_types(convert, good, bad):
    for text in good:
        assert math.isfinite(convert(text))
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError, match=r"must be (a finite number|an integer)"):
            convert(text)


def test_stability_study_refuses_a_non_finite_limit(monkeypatch):
    ran = []
    monkeypatch.setattr(stability, "_run_limited", lambda *a: ran.append(a) or {"converged": 0})
    for limit in (math.nan, math.inf, 0.0, -1.0):
        with pytest.raises(InputError, match="--limit: must be a finite number > 0"):
            stability.run_stability(stability.CASES[:1], limit_s=limit)
    assert ran == []


# -- 1b. the benchmarks' errors take one line ---------------------------------------------------


@pytest.mark.parametrize("argv, words", [
    (["bench", "fe", "--repeat", "x"], ["--repeat", "must be an integer >= 1"]),
    (["bench", "fe", "--bogus"], ["unrecognized arguments: --bogus"]),
    (["bench", "shooting", "--methods", "bfgs"], ["--methods", "invalid choice"]),
    (["bench", "shooting", "--scenes", "paper-free-C0.3", "no-such-scene"],
     ["--scenes", "no-such-scene", "bundled"]),
    (["bench", "shooting", "--scenes", "paper-free-C0.3", "--nm-scenes", "paper-rigid-C0.3"],
     ["--nm-scenes", "paper-rigid-C0.3", "not among --scenes"]),
])
def test_bench_errors_are_one_line(argv, words, capsys):
    _one_line_error(capsys, main(argv), *words)


# -- 2. a state at NaN or inf --------------------------------------------------------------------


def _states():
    def state(step, P, rho0):
        return SimpleNamespace(step=step, P=P, requested=step == 2, row=lambda: {"rho0": rho0})

    return [state(0, 0.0, 1.5), state(1, 1.0, 1.8), state(2, 2.0, 2.3)]


@pytest.mark.parametrize("where", [{"P": math.inf}, {"P": -math.inf}, {"P": math.nan},
                                   {"rho0": math.nan}, {"rho0": math.inf}])
def test_state_at_a_non_finite_value_is_an_error(where):
    name = next(iter(where))
    with pytest.raises(ValueError, match=f"{name} must be a finite number"):
        state_at(_states(), **where)
    with pytest.raises(ValueError, match=f"{name} must be a finite number"):
        PathResult(_states(), [], True).at(**where)


def test_state_at_still_finds_and_misses():
    assert state_at(_states(), P=2.0).step == 2
    assert state_at(_states(), rho0=1.8).step == 1
    with pytest.raises(NotOnPath, match="add 1.5 to output.at_P"):
        state_at(_states(), P=1.5)
    # beyond the path's range: no suggestion a longer list of requested states could honour
    with pytest.raises(NotOnPath, match="the path does not reach 3") as info:
        state_at(_states(), P=3.0)
    assert "add" not in str(info.value)
    with pytest.raises(ValueError, match="rtol"):
        state_at(_states(), P=2.0, rtol=math.inf)


# -- 3. TOML integers too large for a float ------------------------------------------------------


@pytest.mark.parametrize("override, key", [
    (f"rim.k={BIG}", "rim.k"),
    (f"path.P_max={BIG}", "path.P_max"),
    (f"output.at_P=[1.0, {BIG}]", "output.at_P[1]"),
    (f"path.max_steps={BIG}", "path.max_steps"),
    ("path.max_steps=1000000000000000000000000000000", "path.max_steps"),
    (f"fe.elements={BIG}", "fe.elements"),
    (f"shooting.n_output={BIG}", "shooting.n_output"),
    (f"output.vtk_n_phi={BIG}", "output.vtk_n_phi"),
    (f"fe.junction_refinement={BIG}", "fe.junction_refinement"),
    (f"fe.max_iter=-{BIG}", "fe.max_iter"),
    ("rim.k=1" + "0" * 5000, "rim.k"),  # beyond Python's integer conversion limit
])
def test_a_huge_integer_is_a_scene_error(override, key, capsys, tmp_path):
    code = main(["solve", "paper-compliant-k20-C0.3", "--set", override, "--out", str(tmp_path / "o")])
    err = _one_line_error(capsys, code, f"error: {key}: ")
    assert len(err) < 400  # the integer is shown by its size, not its 401 digits
    assert not (tmp_path / "o").exists()


def test_a_huge_integer_in_a_scene_file(tmp_path, capsys):
    for value, words in ((BIG, ["rim.k: must be a finite number", "~1e+400"]),
                         ("1" + "0" * 5000, ["rim.k: an integer of more than 4300 digits", "line 6"])):
        path = tmp_path / "big.toml"
        path.write_text(f'name = "big"\n[path]\nP_max = 1.0\n[rim]\nkind = "compliant"\nk = {value}\n')
        _one_line_error(capsys, main(["solve", str(path), "--out", str(tmp_path / "o")]), *words)
        with pytest.raises(SceneError) as info:
            load_scene(path)
        assert info.value.key == "rim.k"


def test_max_steps_bound_says_the_memory_in_words():
    with pytest.raises(SceneError, match=r"path\.max_steps: must be <= 1000000 .*more than 1000 TB") as info:
        load_scene("paper-free-C0.3", ["path.max_steps=" + BIG])
    assert "\n" not in str(info.value)


# -- 4. the junction refinement: a bound, and the base elements it needs --------------------------


def test_junction_refinement_has_an_upper_bound(capsys, tmp_path):
    code = main(["solve", "paper-compliant-k20-C0.3", "--set", "fe.junction_refinement=1000000000",
                 "--out", str(tmp_path / "o")])
    err = _one_line_error(capsys, code, "fe.junction_refinement: ", f"2 to {MAX_PARTS}", "-1 (auto)",
                          "4000000124 elements", "16000000498 unknowns", "19.2 TB")
    assert "got 1000000000" in err and not (tmp_path / "o").exists()
    with pytest.raises(SceneError, match=r"fe\.junction_refinement: must be .* 2 to 512"):
        load_scene("paper-compliant-k20-C0.3", ["fe.junction_refinement=513"])
    # the refined mesh's unknowns count against the FE bound too
    with pytest.raises(SceneError, match=r"fe\.junction_refinement: .*at most 2000000 unknowns"):
        load_scene("paper-compliant-k20-C0.3", ["fe.order=3", "fe.elements=333000",
                                                "fe.junction_refinement=500"])
    assert load_scene("paper-compliant-k20-C0.3", [f"fe.junction_refinement={MAX_PARTS}"])


def test_the_bound_is_the_automatic_refinements():
    assert MAX_PARTS == scene_mod.MAX_JUNCTION_PARTS
    assert scene_mod.JUNCTION_BASE_ELEMENTS == FollowingRefinement.BEFORE + FollowingRefinement.AFTER + 1
    doc = dict((k, d) for k, _, d in describe_keys())["fe.junction_refinement"]
    assert f"at most {MAX_PARTS}" in doc and "at least 5 base elements" in doc


@pytest.mark.parametrize("sets, what", [
    (["fe.elements=2", "fe.junction_refinement=4"], "fe.junction_refinement = 4"),
    (["fe.elements=4", "fe.junction_refinement=2"], "fe.junction_refinement = 2"),
    (["fe.elements=4", "rim.k=1000"], "fe.junction_refinement = -1 (auto) refines this rim (44 parts)"),
])
def test_too_few_base_elements_for_the_refinement_is_bad_input(sets, what, capsys, tmp_path):
    argv = ["solve", "paper-compliant-k20-C0.3", *[a for s in sets for a in ("--set", s)],
            "--out", str(tmp_path / "o")]
    _one_line_error(capsys, main(argv), "fe.elements: must be >= 5 when", what,
                    "fe.junction_refinement = 0")
    assert not (tmp_path / "o").exists()


def test_coarse_meshes_without_refinement_stay_valid():
    for sets in (["fe.elements=4"], ["fe.elements=2", "fe.junction_refinement=0"],
                 ["fe.elements=3", "fe.junction_refinement=1"],
                 ["fe.elements=5", "fe.junction_refinement=4"]):
        load_scene("paper-compliant-k20-C0.3", sets)
    load_scene("paper-free-C0.3", ["fe.elements=2", "fe.junction_refinement=4"])  # no rim: unused


def test_a_mesh_file_too_coarse_for_the_refinement(tmp_path, capsys):
    x = np.linspace(0.0, math.pi, 5)  # 4 elements
    pts = np.zeros((len(x), 3))
    pts[:, 0] = x
    cells = np.column_stack([np.arange(4), np.arange(1, 5)])
    tags = {"gmsh:physical": [np.ones(4, int)], "gmsh:geometrical": [np.ones(4, int)]}
    mesh = tmp_path / "coarse.msh"
    meshio.Mesh(pts, [("line", cells)], cell_data=tags).write(mesh, file_format="gmsh22", binary=False)
    code = main(["-q", "solve", "paper-compliant-k20-C0.3", "--set", f"fe.mesh='{mesh}'",
                 "--set", "fe.junction_refinement=4", "--out", str(tmp_path / "o")])
    _one_line_error(capsys, code, "fe.junction_refinement: ", "at least 5 elements", "has 4")


# -- 5a. a damaged states.npz ---------------------------------------------------------------------


@pytest.fixture
def folder(tmp_path):
    out = tmp_path / "run"
    write_fake_folder(out, compliant_scene(), fake_path(n_states=4, requested=(2,), n=17))
    return out


@pytest.mark.parametrize("damage", ["garbage", "cut", "empty"])
def test_render_says_a_damaged_states_file_is_damaged(folder, damage, capsys, caplog):
    npz = folder / "states.npz"
    data = npz.read_bytes()
    npz.write_bytes({"garbage": bytes(range(256)) * 4, "cut": data[: len(data) // 2],
                     "empty": b""}[damage])
    err = _one_line_error(capsys, main(["render", str(folder)]), "states.npz is unreadable, damaged",
                          "trace the path again")
    assert "empty" not in err and "pickled" not in err
    if damage != "cut":
        assert "not a zip (.npz) archive" in err
    with caplog.at_level(logging.WARNING, logger="fem_torus.results"):
        assert read_state_records(folder) == []
    assert "unreadable, damaged or not a states file" in caplog.text


def test_render_without_a_states_file(folder, capsys):
    (folder / "states.npz").unlink()
    _one_line_error(capsys, main(["render", str(folder)]), "has no states.npz")


def test_select_state_refuses_a_non_finite_pressure():
    records = [SimpleNamespace(step=1, P=1.0), SimpleNamespace(step=2, P=2.0)]
    for P in (math.nan, math.inf):
        with pytest.raises(InputError, match="--P: must be a finite number"):
            select_state(records, P=P)
    with pytest.raises(InputError) as info:
        select_state([], P=None)
    assert "empty" not in str(info.value)
    assert select_state(records, P=1.9).step == 2


# -- 5c. the smallest pressure of a scene ----------------------------------------------------------


@pytest.mark.parametrize("scene, sets, key, bound", [
    ("paper-free-C0.3", ["output.at_P=[1e-9]"], "output.at_P", "1e-6"),
    ("paper-free-C0.3", ["output.at_P=[1e-3, 9.9e-7]"], "output.at_P", "1e-6"),
    ("paper-free-C0.3", ["shooting.P_first=1e-7"], "shooting.P_first", "1e-6"),
    ("paper-free-C0.3", ["path.P_max=1e-6", "output.at_P=[]", "output.at_rho0=[]"], "path.P_max", "2e-6"),
    ("paper-rigid-C0.3", ["output.at_P=[1e-5]"], "output.at_P", "1e-4 with a rim"),
    ("paper-compliant-k20-C0.3", ["shooting.P_first=5e-5"], "shooting.P_first", "1e-4 with a rim"),
    ("paper-compliant-k20-C0.3", ["path.P_max=1e-4", "output.at_P=[]", "output.at_rho0=[]"],
     "path.P_max", "2e-4 with a rim"),
])
def test_pressures_below_the_shooting_start_are_refused(scene, sets, key, bound, capsys, tmp_path):
    argv = ["shoot", scene, *[a for s in sets for a in ("--set", s)], "--out", str(tmp_path / "o")]
    _one_line_error(capsys, main(argv), f"{key}: ", f">= {bound}", "more than 15 min at 1e-")
    assert not (tmp_path / "o").exists()


def test_the_smallest_pressures_are_allowed_and_documented():
    scene = load_scene("paper-free-C0.3", ["shooting.P_first=1e-6", "path.P_max=2e-6",
                                           "output.at_P=[1e-6]", "output.at_rho0=[]"])
    assert scene.output.at_P == [1e-6]
    scene = load_scene("paper-rigid-C0.3", ["shooting.P_first=1e-4", "path.P_max=2e-4",
                                            "output.at_P=[1e-4]", "output.at_rho0=[]"])
    assert scene.output.at_P == [1e-4]
    doc = dict((k, d) for k, _, d in describe_keys())
    assert "each >= 1e-6, >= 1e-4 with a rim" in doc["output.at_P"]
    assert "more than 15 min at 1e-7" in doc["output.at_P"]
    assert ">= 1e-6, >= 1e-4 with a rim" in doc["shooting.P_first"]
    assert ">= 2e-6, >= 2e-4 with a rim" in doc["path.P_max"]
    with pytest.raises(SceneError, match=r"output\.at_P: all values must be > 0"):
        load_scene("paper-free-C0.3", ["output.at_P=[0.0]"])


# -- progress: a NaN fraction draws no bar rather than failing -----------------------------------


def test_progress_with_a_nan_fraction():
    stream = io.StringIO()
    bar = Progress("work", fraction=lambda **_: math.nan, stream=stream)
    try:
        bar.values = {"P": math.nan}
        bar._draw(time.perf_counter())  # a terminal's redraw: int(round(nan)) failed here
        assert "work: 0 states" in stream.getvalue() and "[" not in stream.getvalue()
        assert "left" not in bar.line()
    finally:
        bar.close()
