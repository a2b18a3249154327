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
    assert scene.fe.order == 2 and scene.fe.elements == 128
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
        # the resolved file carries every default explicitly
        raw = tomllib.loads(file.read_text())
        assert set(raw["fe"]) >= {"order", "elements", "tol"}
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
    ("unknown_model", _VALID + '', ["--set", "material.model=ogden"], "material.model"),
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
