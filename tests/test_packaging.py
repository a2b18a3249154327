"""The package as users get it: a wheel, installed into a fresh virtual environment."""

from __future__ import annotations

import shutil
import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

SOLVE = """
import json, sys
import fem_torus
from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.fe.mesh import bundled_meshes
scene = load_scene("paper-free-C0.3", ["fe.mesh=graded-32", "path.P_max=1.0", "output.at_P=[1.0]"])
res = trace_path(scene)
print(json.dumps({"file": fem_torus.__file__, "meshes": bundled_meshes(),
                  "completed": res.completed, "rho0": res.states[-1].row()["rho0"],
                  "elements": res.stats["elements"]}))
"""


@pytest.mark.slow
def test_a_wheel_in_a_fresh_venv_solves_a_bundled_mesh_scene(tmp_path):
    # build from a copy of the sources: the build writes build/ and *.egg-info beside them
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for package in ("fem_torus", "shooting_ref"):
        shutil.copytree(ROOT / package, src / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist),
                    str(src)], check=True, timeout=600)
    wheel = next(dist.glob("fem_torus-*.whl"))
    env = tmp_path / "env"
    venv.create(env, with_pip=True)
    py = env / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "-q", str(wheel)], check=True,
                   timeout=600)
    # the dependencies come from this interpreter's site-packages (no network needed for them);
    # a path line in a .pth file runs no .pth found there, so an editable install of the
    # sources in this environment stays invisible
    purelib = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True).stdout.strip()
    Path(purelib, "_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    run = subprocess.run([str(py), "-c", SOLVE], cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    import json

    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert Path(got["file"]).resolve().is_relative_to(env.resolve())  # the installed copy
    assert "graded-32" in got["meshes"] and len(got["meshes"]) == 10
    assert got["completed"] and got["elements"] == 32
    # the same numbers as the source tree's solve on the same mesh
    from fem_torus import load_scene
    from fem_torus.fe import trace_path

    here = trace_path(load_scene("paper-free-C0.3", ["fe.mesh=graded-32", "path.P_max=1.0",
                                                     "output.at_P=[1.0]"]))
    assert got["rho0"] == pytest.approx(here.states[-1].row()["rho0"], rel=1e-12)
