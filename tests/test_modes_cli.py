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


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["paper-free-C0.3", "paper-compliant-k20-C0.3", "paper-rigid-C0.3"])
def test_compare_modes_fe_256_and_shooting_agree_within_1e_6(scene, tmp_path):
    """The issue's check: FE (P2, 256 elements) and the shooting reference on the lowest 6
    elastic omega^2 of each n = 0..3 and family at P = 1 and 2 (count 7: the rigid-body zero
    of a set, where it has one, is the seventh lowest's companion)."""
    out = tmp_path / "cmp"
    assert main(["-q", "compare", scene, "--modes", "--set", "output.at_P=[1.0, 2.0]",
                 "--set", "path.P_max=2.0", "--set", "fe.elements=256",
                 "--set", "modes.count=7", "--out", str(out)]) == 0
    with open(out / "modes_compare.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    elastic = {}
    for r in rows:
        if r["rigid_body"] == "0":
            elastic.setdefault((r["state"], r["n"], r["family"]), []).append(float(r["rel_diff"]))
    assert {k[0] for k in elastic} == {"P=1", "P=2"} and len(elastic) == 2 * 4 * 2
    for key, diffs in elastic.items():
        assert len(diffs) >= 6, key
        assert max(diffs[:6]) < 1e-6, (key, max(diffs[:6]))
    zeros = [r for r in rows if r["rigid_body"] == "1"]
    # free: four rigid-body zeros per state; a rim keeps the two of n = 0
    assert len(zeros) == 2 * (4 if "free" in scene else 2)
    for r in zeros:  # zeros of both solvers, to 1e-8 of their set's scale
        assert abs(float(r["fe"])) < 1e-8 and abs(float(r["shooting"])) < 1e-8
    # each solver's modes.csv is in its folder
    assert (out / "fe" / "modes.csv").is_file() and (out / "shooting" / "modes.csv").is_file()


def test_a_state_whose_modes_fail_is_one_line_and_the_others_are_written(tmp_path, capsys,
                                                                         monkeypatch):
    import fem_torus.fe.vibration as vibration

    real = vibration.modes

    def failing(state, *args, **kwargs):
        if abs(state.P - 2.0) < 1e-12:
            raise ArithmeticError("the shifted matrix is singular")
        return real(state, *args, **kwargs)

    monkeypatch.setattr(vibration, "modes", failing)
    out = tmp_path / "free"
    code = main(["modes", "paper-free-C0.3", "--set", "output.at_P=[1.0, 2.0]",
                 "--set", "path.P_max=2.0", "--set", "fe.elements=64", "--set", "modes.n=[2]",
                 "--set", "modes.count=2", "--out", str(out)])
    assert code == 3  # the path is complete, a state's modes are missing: exit 3
    err = [line for line in capsys.readouterr().err.splitlines() if "failed" in line]
    assert err == ["fe modes of state P=2 (P = 2) failed: the shifted matrix is singular"]
    assert {r["state"] for r in _rows(out)} == {"P=1"}
    assert len(list(out.glob("modes_*.npz"))) == 1


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["paper-free-C0.3", "paper-compliant-k20-C0.3", "paper-rigid-C0.3"])
def test_the_fe_estimate_of_omega2_against_its_true_error(scene, tmp_path):
    """The FE's err_est of each omega^2 (the refined state's modes) against its difference
    from the shooting reference, on 64 elements where the errors are measurable: effectivity
    1.00 on the free and rigid scenes (measured 0.99-1.01, bound [0.5, 2]: the Richardson
    factor at order 4 is exact in the asymptotic range); on the compliant rim, whose penalty
    junction lies inside an element, the median (measured 1.01) within [0.5, 2]."""
    out = tmp_path / "cmp"
    assert main(["-q", "compare", scene, "--modes", "--set", "output.at_P=[2.0]",
                 "--set", "path.P_max=2.0", "--set", "fe.elements=64",
                 "--set", "modes.count=5", "--out", str(out)]) == 0
    with open(out / "modes_compare.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["rigid_body"] == "0"]
    assert all(r["fe_err_est"] != "" for r in rows)
    eff = [float(r["fe_err_est"]) / float(r["rel_diff"]) for r in rows
           if float(r["rel_diff"]) > 1e-9]
    assert len(eff) >= 20
    if "compliant" in scene:
        assert 0.5 <= sorted(eff)[len(eff) // 2] <= 2.0
    else:
        assert 0.5 <= min(eff) and max(eff) <= 2.0
    with open(out / "fe" / "modes.csv", newline="") as fh:
        fe_rows = list(csv.DictReader(fh))
    # a rigid-body mode has no estimate of its own; every other mode has one
    assert all((r["err_est"] == "") == (abs(float(r["omega2"])) < 1e-8) for r in fe_rows)


@pytest.mark.slow
def test_compare_after_compare_modes_in_the_same_folder(tmp_path):
    """A compare with --modes, then without, then with again, into one folder: each exits 0
    and the folder holds the last run's files only (no modes after the plain one)."""
    out = tmp_path / "cmp"
    args = ["-q", "compare", "paper-free-C0.3", *FREE_P1, "--set", "modes.n=[2]", "--out", str(out)]
    assert main([*args, "--modes"]) == 0
    assert (out / "modes_compare.csv").is_file() and (out / "fe" / "modes.csv").is_file()
    assert main(args) == 0
    assert not list(out.rglob("modes*"))
    assert main([*args, "--modes"]) == 0
    with open(out / "modes_compare.csv", newline="") as fh:
        assert {r["n"] for r in csv.DictReader(fh)} == {"2"}
