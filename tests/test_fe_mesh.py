"""Meridian meshes: uniform, graded, bundled, read from files, and their validation."""

from __future__ import annotations

import math
import re

import meshio
import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.cli import main as cli_main
from fem_torus.errors import MeshError
from fem_torus.fe.mesh import (
    BUNDLED_SIZES,
    build_mesh,
    bundled_meshes,
    graded_points,
    read_mesh,
    write_bundled_meshes,
)


def _write(path, x, y=None, cells=None, cell_type="line"):
    pts = np.zeros((len(x), 3))
    pts[:, 0] = x
    if y is not None:
        pts[:, 1] = y
    if cells is None:
        cells = np.column_stack([np.arange(len(x) - 1), np.arange(1, len(x))])
    cells = np.asarray(cells)
    tags = {"gmsh:physical": [np.ones(len(cells), int)],
            "gmsh:geometrical": [np.ones(len(cells), int)]}
    meshio.Mesh(pts, [(cell_type, cells)], cell_data=tags).write(path, file_format="gmsh22",
                                                                  binary=False)
    return path


def test_uniform_mesh_from_elements():
    mesh = build_mesh(load_scene("paper-free-C0.3", ["fe.elements=24"]).fe)
    x = mesh.p[0]
    assert mesh.t.shape[1] == 24
    # uniform spacing to roundoff (linspace)
    assert np.ptp(np.diff(x)) < 1e-14
    assert x[0] == 0.0 and x[-1] == math.pi


def test_graded_mesh_refines_toward_inner_equator():
    x = graded_points(64)
    h = np.diff(x)
    assert np.all(h > 0)
    # size ratio (1 + g)/(1 - g) = 4 for g = 0.6, up to the discrete end effect O(1/n^2)
    assert h[0] / h[-1] == pytest.approx(4.0, rel=2e-3)
    assert np.all(np.diff(h) < 0)  # monotone grading


def test_bundled_meshes_are_listed_and_regenerate_identically(tmp_path):
    names = bundled_meshes()
    for n in BUNDLED_SIZES:
        assert f"uniform-{n}" in names and f"graded-{n}" in names
    written = write_bundled_meshes(tmp_path)
    assert len(written) == 2 * len(BUNDLED_SIZES)
    for path in written:
        fresh = read_mesh(path).p[0]
        bundled = build_mesh(load_scene("paper-free-C0.3", [f"fe.mesh={path.stem}"]).fe).p[0]
        # the ASCII files keep 17 significant digits: the nodes round-trip exactly
        assert np.array_equal(fresh, bundled)


def test_bundled_graded_mesh_runs_a_path():
    from fem_torus.fe import trace_path

    scene = load_scene("paper-free-C0.3", ["fe.mesh=graded-32", "path.rho0_max=1.6",
                                           "output.at_rho0=[]", "output.at_P=[1.0]"])
    res = trace_path(scene)
    assert res.completed
    assert res.stats["elements"] == 32
    at1 = next(s for s in res.states if s.kind == "at_P").row()
    # graded 32 P2 vs the shooting value rho(0; P=1) = 1.51815169 (error ~ h^4 ~ 1e-5)
    assert at1["rho0"] == pytest.approx(1.5181516882, abs=5e-5)


@pytest.mark.parametrize(
    "case, message",
    [
        ("short", "span theta in [0, pi]"),
        ("unordered", "ordered by increasing theta"),
        ("repeated", "repeated node"),
        ("not1d", "not a 1-D mesh"),
        ("triangles", "not a 1-D mesh"),
        ("missing", "neither a mesh file nor a bundled mesh"),
        ("corrupt", "cannot read"),
        ("gap", "consecutive points"),
    ],
)
def test_bad_mesh_files_raise_mesh_error(tmp_path, case, message):
    x = np.linspace(0.0, math.pi, 9)
    path = tmp_path / f"{case}.msh"
    if case == "short":
        _write(path, np.linspace(0.0, 3.0, 9))
    elif case == "unordered":
        xs = x.copy()
        xs[3], xs[4] = xs[4], xs[3]
        _write(path, xs)
    elif case == "repeated":
        _write(path, np.concatenate([x[:4], x[3:]]))
    elif case == "not1d":
        _write(path, x, y=0.1 * np.sin(x))
    elif case == "triangles":
        _write(path, x[:3], cells=[[0, 1, 2]], cell_type="triangle")
    elif case == "corrupt":
        path.write_text("$MeshFormat\nthis is not a mesh\n")
    elif case == "gap":
        _write(path, x, cells=[[0, 1], [1, 2], [3, 4], [4, 5], [5, 6], [6, 7], [7, 8], [2, 4]])
    with pytest.raises(MeshError, match=re.escape(message)):
        build_mesh(load_scene("paper-free-C0.3", [f"fe.mesh={path}"]).fe)


def test_bad_mesh_on_the_command_line_exits_2(tmp_path, capsys):
    path = _write(tmp_path / "short.msh", np.linspace(0.0, 3.0, 9))
    code = cli_main(["solve", "paper-free-C0.3", "--set", f"fe.mesh={path}",
                     "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "span theta in [0, pi]" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_unknown_bundled_mesh_name_lists_the_bundled_ones():
    with pytest.raises(MeshError, match="graded-64"):
        build_mesh(load_scene("paper-free-C0.3", ["fe.mesh=graded-65"]).fe)
