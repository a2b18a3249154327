"""Scene format: defaults, overrides, round trip, and the bad-input corpus (exit 2, one line)."""

from __future__ import annotations

import tomllib

import pytest

from fem_torus.cli import main
from fem_torus.errors import SceneError
from fem_torus.scene import (
    bundled_scenes,
    load_scene,
    scene_from_dict,
    scene_to_dict,
    scene_to_toml,
)

PAPER_SCENES = [
    "paper-free-C0.3",
    "paper-compliant-k20-C0.3",
    "paper-compliant-k20-C0.5",
    "paper-rigid-C0.3",
    "paper-rigid-C0.5",
]


def test_bundled_paper_scenes_have_the_paper_parameters():
    names = bundled_scenes()
    for name in PAPER_SCENES + ["free-neo-hookean"]:
        assert name in names
    for name in PAPER_SCENES:
        scene = load_scene(name)
        assert scene.torus.r == 0.5  # the paper uses r = 0.5 throughout
    assert load_scene("paper-free-C0.3").rim is None
    assert load_scene("free-neo-hookean").material.C2 == 0.0
    for C2 in (0.3, 0.5):
        compliant = load_scene(f"paper-compliant-k20-C{C2}")
        assert (compliant.rim.kind, compliant.rim.k, compliant.material.C2) == ("compliant", 20.0, C2)
        rigid = load_scene(f"paper-rigid-C{C2}")
        assert (rigid.rim.kind, rigid.rim.k, rigid.material.C2) == ("rigid", None, C2)


def test_defaults_fill_a_minimal_scene():
    scene = scene_from_dict({"path": {"P_max": 2.0}})
    assert scene.torus.r == 0.5
    assert scene.material.C2 == 0.3
    assert scene.rim is None
    # no mesh given: fe.accuracy picks it, from 128 elements, for the default 1e-6
    assert scene.fe.order == 2 and scene.fe.elements is None and scene.fe.n_elements == 128
    assert scene.fe.target_accuracy == 1e-6
    assert scene.shooting.method == "newton"
    assert scene.output.at_P == [] and scene.output.vtk is False


def test_overrides_are_parsed_as_toml_values():
    scene = load_scene(
        "paper-compliant-k20-C0.3",
        ["rim.k=2500", "output.at_P=[0.5, 1.5]", "shooting.method=nelder-mead", "output.vtk=true"],
    )
    assert scene.rim.k == 2500.0
    assert scene.output.at_P == [0.5, 1.5]
    assert scene.shooting.method == "nelder-mead"
    assert scene.output.vtk is True


def test_resolved_scene_round_trips_through_toml(tmp_path):
    for name in PAPER_SCENES:
        scene = load_scene(name)
        file = tmp_path / f"{name}.toml"
        file.write_text(scene_to_toml(scene))
        assert load_scene(file) == scene
        # the resolved file carries every default explicitly (no fe.elements: fe.accuracy
        # picks the mesh, and a resume takes the checkpoint's)
        raw = tomllib.loads(file.read_text())
        assert set(raw["fe"]) >= {"order", "tol"} and "elements" not in raw["fe"]
        assert scene_to_dict(scene) == raw


def test_replace_validates():
    scene = load_scene("paper-compliant-k20-C0.3")
    assert scene.replace(**{"rim.k": 100.0}).rim.k == 100.0
    with pytest.raises(SceneError, match=r"rim\.k"):
        scene.replace(**{"rim.k": -1.0})


# The bad-input corpus: (scene TOML or None for a bundled scene, extra CLI args, the text the
# one-line message must contain). Each must exit 2 without a traceback.
_VALID = """
[torus]
r = 0.5
[material]
C2 = 0.3
[path]
P_max = 2.0
"""

BAD_INPUT = [
    ("r_zero", _VALID.replace("r = 0.5", "r = 0.0"), [], "torus.r"),
    ("r_one", _VALID.replace("r = 0.5", "r = 1.0"), [], "torus.r"),
    ("r_string", _VALID.replace("r = 0.5", 'r = "half"'), [], "torus.r: must be a number"),
    ("C2_negative", _VALID.replace("C2 = 0.3", "C2 = -0.1"), [], "material.C2: must be >= 0"),
    ("unknown_model", _VALID, ["--set", "material.model=arruda-boyce"], "material.model: must be one of"),
    ("unknown_key_near_miss", _VALID.replace("C2 = 0.3", "c2 = 0.3"), [], "did you mean 'C2'"),
    ("unknown_table", _VALID + "\n[solver]\nx = 1\n", [], "solver: unknown key"),
    ("unknown_rim_kind", _VALID + '\n[rim]\nkind = "soft"\n', [], "rim.kind: must be one of"),
    ("compliant_without_k", _VALID + '\n[rim]\nkind = "compliant"\n', [], "rim.k: required"),
    ("compliant_k_zero", _VALID + '\n[rim]\nkind = "compliant"\nk = 0.0\n', [], "rim.k: must be > 0"),
    ("compliant_k_negative", _VALID + '\n[rim]\nkind = "compliant"\nk = -5\n', [], "rim.k"),
    ("rigid_with_k", _VALID + '\n[rim]\nkind = "rigid"\nk = 10.0\n', [], "rim.k: only for"),
    ("rim_without_kind", _VALID + "\n[rim]\nk = 10.0\n", [], "rim.kind: required"),
    ("empty_path", _VALID.replace("P_max = 2.0", ""), [], "path"),
    ("no_path_table", "[torus]\nr = 0.5\n", [], "path: required"),
    ("P_max_negative", _VALID.replace("P_max = 2.0", "P_max = -1.0"), [], "path.P_max"),
    ("rho0_max_below_start", _VALID.replace("P_max = 2.0", "rho0_max = 1.2"), [], "path.rho0_max"),
    ("at_P_beyond_P_max", _VALID + "\n[output]\nat_P = [3.0]\n", [], "output.at_P"),
    ("at_P_not_a_list", _VALID + "\n[output]\nat_P = 1.0\n", [], "output.at_P: must be a list"),
    ("at_P_bad_item", _VALID + '\n[output]\nat_P = [1.0, "x"]\n', [], "output.at_P[1]"),
    ("order_out_of_range", _VALID + "\n[fe]\norder = 7\n", [], "fe.order: must be one of"),
    ("elements_float", _VALID + "\n[fe]\nelements = 12.5\n", [], "fe.elements: must be an integer"),
    ("mesh_and_elements", _VALID + '\n[fe]\nmesh = "x"\nelements = 8\n', [], "fe.mesh"),
    ("shooting_method", _VALID + '\n[shooting]\nmethod = "bfgs"\n', [], "shooting.method"),
    ("bool_as_number", _VALID + "\n[output]\nvtk = 1\n", [], "output.vtk: must be true or false"),
    ("table_not_table", _VALID.replace("[torus]\nr = 0.5", "torus = 3"), [], "torus: must be a table"),
    ("broken_toml", "[torus\nr = ", [], "not valid TOML"),
    ("set_without_equals", _VALID, ["--set", "rim.k"], "--set: expected table.key=value"),
    ("set_unknown_key", _VALID, ["--set", "torus.R=2"], "torus.R: unknown key"),
    ("unknown_option", _VALID, ["--frobnicate"], "unrecognized arguments"),
]


@pytest.mark.parametrize("case", BAD_INPUT, ids=[c[0] for c in BAD_INPUT])
def test_bad_input_exits_2_with_one_line(case, tmp_path, capsys):
    _, text, extra, expected = case
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    code = main(["shoot", str(scene), "--out", str(tmp_path / "out"), *extra])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # one line, no traceback
    assert lines[0].startswith("fem-torus: error: ")
    assert expected in lines[0]


def test_missing_scene_file_and_unknown_bundled_name(tmp_path, capsys):
    assert main(["shoot", str(tmp_path / "nope.toml")]) == 2
    assert "no such scene file" in capsys.readouterr().err
    assert main(["shoot", "paper-rigid-C0.4"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'paper-rigid-C0.3'" in err or "did you mean 'paper-rigid-C0.5'" in err


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(["shoot", "paper-free-C0.3", "--out", str(blocker / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "--out: cannot write" in err


# -- class 1: a bundled name is the bundled scene, whatever lies in the working folder ---------------


def test_a_bundled_name_wins_over_a_folder_or_file_of_that_name(tmp_path, monkeypatch, caplog):
    import logging

    monkeypatch.chdir(tmp_path)
    sets = ["--set", "fe.elements=16", "--set", "path.P_max=1", "--set", "output.at_P=[1.0]"]
    assert main(["solve", "paper-compliant-k20-C0.3", *sets]) == 0
    assert (tmp_path / "paper-compliant-k20-C0.3").is_dir()  # the output folder
    with caplog.at_level(logging.INFO, logger="fem_torus.scene"):
        assert main(["solve", "paper-compliant-k20-C0.3", *sets]) == 0  # run again: same name
    assert any("the bundled scene" in r.message and "folder" in r.message for r in caplog.records)
    # a file of that name is not read either; a .toml path is
    (tmp_path / "paper-free-C0.3").write_text("not toml at all")
    assert load_scene("paper-free-C0.3") == load_scene("paper-free-C0.3")
    mine = tmp_path / "paper-free-C0.3.toml"
    mine.write_text(scene_to_toml(load_scene("paper-free-C0.3", ["material.C2=0.7"])))
    assert load_scene(str(mine)).material.C2 == 0.7
    assert load_scene("paper-free-C0.3").material.C2 == 0.3


def test_a_folder_is_never_a_scene_file(tmp_path, capsys):
    (tmp_path / "results").mkdir()
    (tmp_path / "dir.toml").mkdir()
    for arg in (tmp_path / "results", tmp_path / "dir.toml"):
        assert main(["solve", str(arg)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "is a folder, not a scene file" in err


# -- class 2: every written scene loads again ---------------------------------------------------------

# one override per table (and the optional keys) on top of every bundled scene
ROUND_TRIP_SETS = [
    [], ["torus.r=0.3"], ["material.C2=0.0"], ["rim.kind='compliant'", "rim.k=50"],
    ["path.max_steps=50", "path.stop_at_wrinkling=true"],
    ["output.at_P=[0.5]", "output.vtk=true", "output.states='all'", "output.vtk_n_phi=16"],
    ["fe.mesh='graded-32'"], ["fe.order=1", "fe.elements=40", "fe.P_start=0.4"],
    ["shooting.method='nelder-mead'", "shooting.n_output=101"],
]


@pytest.mark.parametrize("name", sorted(bundled_scenes()))
def test_every_bundled_scene_with_every_table_round_trips(name, tmp_path):
    for sets in ROUND_TRIP_SETS:
        if name.startswith("paper-rigid") and "fe.order=3" in sets:
            continue
        base = load_scene(name)
        extra = [s for s in sets if not (s.startswith("output.at_P") and base.path.P_max
                                          is not None and base.path.P_max < 0.5)]
        if base.material.model != "mooney-rivlin":  # C2 is a key of Mooney-Rivlin only
            extra = [s for s in extra if not s.startswith("material.")]
        scene = load_scene(name, extra)
        file = tmp_path / "scene.toml"
        file.write_text(scene_to_toml(scene))
        again = load_scene(file)
        assert again == scene, (name, sets)
        assert scene_to_toml(again) == scene_to_toml(scene)


def test_a_written_scene_with_a_mesh_loads_again_on_resume(tmp_path):
    out = tmp_path / "graded"
    args = ["solve", "paper-free-C0.3", "--set", "fe.mesh=graded-16", "--set", "path.P_max=1",
            "--set", "output.at_P=[1.0]", "--out", str(out)]
    assert main(args) == 0
    raw = tomllib.loads((out / "scene.toml").read_text())
    assert raw["fe"]["mesh"] == "graded-16" and "elements" not in raw["fe"]
    assert load_scene(out / "scene.toml").fe.mesh == "graded-16"
    assert main([*args, "--resume"]) == 0  # reads scene.toml back


# -- class 8: hostile scene input: one line, exit 2, never a hang --------------------------------------


def _one_line_exit_2(argv, capsys, expected):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "Traceback" not in err, err
    assert expected in err, err
    return err


def test_hostile_scene_files(tmp_path, capsys):
    import os

    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes('name = "Ä"\n[path]\nP_max = 1.0\n'.encode("latin-1"))
    _one_line_exit_2(["solve", str(latin1)], capsys, "is not UTF-8 text (byte 0xc4 at offset 8)")
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)  # reading it would block for ever
    _one_line_exit_2(["solve", str(fifo)], capsys, "is not a regular file")
    _one_line_exit_2(["solve", "/dev/zero"], capsys, "is not a regular file")
    huge = tmp_path / "huge.toml"
    with open(huge, "wb") as fh:
        fh.truncate(50_000_000)
    _one_line_exit_2(["solve", str(huge)], capsys, "a scene file is at most 1000000 bytes")
    _one_line_exit_2(["solve", "paper-free\x00.toml"], capsys, "NUL")


@pytest.mark.parametrize("name, expected", [
    ('"a\\u0000b"', "name: must not contain control characters"),
    ('"../x"', "name: must be a plain file name"),
    ('"/tmp/abs"', "name: must be a plain file name"),
    ('"a/b"', "name: must be a plain file name"),
    ('".."', "name: must be a plain file name"),
    ('" padded"', "name: must be a plain file name"),
])
def test_names_that_could_leave_the_output_folder_are_refused(name, expected, tmp_path,
                                                              monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    scene = work / "s.toml"
    scene.write_text(f"name = {name}\n" + _VALID)
    before = sorted(p.name for p in tmp_path.iterdir())
    _one_line_exit_2(["solve", str(scene)], capsys, expected)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written beside
    assert sorted(p.name for p in work.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("sets, expected", [
    (["fe.elements=1e11"], "fe.elements: must be <= 499999 for fe.order = 2 (got 100000000000"),
    (["fe.elements=400000", "fe.order=3"], "would need about 2.88 GB"),
    (["output.vtk_n_phi=100000000"], "output.vtk_n_phi: must be <= 4096"),
    (["shooting.n_output=1e9"], "shooting.n_output: must be <= 200001"),
    (["path.max_steps=1e12"], "path.max_steps: must be <= 1000000"),
    (["output.vtk=true", "output.vtk_n_phi=4096", "fe.elements=100000"],
     "output.vtk_n_phi: 4096 divisions of 200001 meridian points make 819204096 vertices"),
])
def test_size_limits_are_scene_bounds_with_a_memory_estimate(sets, expected, tmp_path, capsys):
    args = ["solve", "paper-free-C0.3", "--out", str(tmp_path / "o")]
    for s in sets:
        args += ["--set", s]
    err = _one_line_exit_2(args, capsys, expected)
    assert "memory" in err
    assert not (tmp_path / "o").exists()


def test_an_output_name_taken_by_a_file_or_folder(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("a file")
    sets = ["--set", "fe.elements=16", "--set", "path.P_max=1", "--set", "output.at_P=[1.0]"]
    _one_line_exit_2(["solve", "paper-free-C0.3", *sets, "--out", str(taken)], capsys,
                     "exists and is not a folder")
    out = tmp_path / "out"
    (out / "path.csv").mkdir(parents=True)  # a file the run must write is a folder
    code = main(["solve", "paper-free-C0.3", *sets, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "path.csv" in err and "is a folder" in err
