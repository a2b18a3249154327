"""``fem-torus modes`` end to end: the files of a real FE run, its rigid-body zeros, a second
run in the same folder, and the folder's owner."""

from __future__ import annotations

import csv

import pytest

from fem_torus.cli import main
from fem_torus.modes import read_mode_shapes

FREE_P1 = ["--set", "output.at_P=[1.0]", "--set", "path.P_max=1.0", "--set", "fe.elements=64",
           "--set", "modes.count=3"]


def _rows(folder):
    with open(folder / "modes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_modes_of_the_free_torus_and_a_second_run_in_its_folder(tmp_path, capsys):
    out = tmp_path / "free"
    assert main(["modes", "paper-free-C0.3", *FREE_P1, "--set", "modes.n=[0, 1, 2]",
                 "--out", str(out)]) == 0
    rows = _rows(out)
    assert len(rows) == 3 * 2 * 3 and {r["state"] for r in rows} == {"P=1"}
    by = {(int(r["n"]), r["family"], int(r["j"])): float(r["omega2"]) for r in rows}
    # the six rigid-body modes of a free torus (four distinct eigenvalues: the n = 1 ones are
    # sin/cos pairs): zeros below 1e-8 of the first elastic omega^2 of their set (the issue's
    # bound; measured ~1e-12)
    for n, family in ((0, "symmetric"), (0, "antisymmetric"), (1, "symmetric"),
                      (1, "antisymmetric")):
        assert abs(by[(n, family, 1)]) < 1e-8 * by[(n, family, 2)], (n, family)
        assert by[(n, family, 2)] > 0.1
    # n = 2 has no rigid-body mode: every omega^2 of it is elastic and positive (a taut,
    # stable state)
    assert min(by[(2, f, 1)] for f in ("symmetric", "antisymmetric")) > 0.1
    step = int(next(iter(p.name[6:11] for p in out.glob("modes_*.npz"))))
    sets = read_mode_shapes(out / f"modes_{step:05d}.npz")
    assert [(s.n, s.family) for s in sets] == [(n, f) for n in (0, 1, 2)
                                               for f in ("symmetric", "antisymmetric")]
    for s in sets:
        assert s.omega2.tolist() == [by[(s.n, s.family, j)] for j in (1, 2, 3)]
        assert abs(abs(s.shapes).max(axis=(1, 2)) - 1.0).max() < 1e-12  # largest |u| = 1
    # again into the same folder, asking for n = 3 only: one run's rows and files
    assert main(["-q", "modes", "paper-free-C0.3", *FREE_P1, "--set", "modes.n=[3]",
                 "--out", str(out)]) == 0
    assert {r["n"] for r in _rows(out)} == {"3"}
    assert len(list(out.glob("modes_*.npz"))) == 1
    capsys.readouterr()
    # a solve there would mix its files with the modes: refused in one line
    assert main(["solve", "paper-free-C0.3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fem-torus modes" in err[0]


@pytest.mark.parametrize("setting, key", [("modes.n=[0, 0]", "modes.n"),
                                          ("modes.count=100", "modes.count"),
                                          ("modes.trak=true", "modes.trak")])
def test_bad_modes_keys_are_one_line_naming_the_key(setting, key, tmp_path, capsys):
    assert main(["modes", "paper-free-C0.3", "--set", setting, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
