"""FE (P2, default mesh) against the shooting reference on every bundled paper scene."""

from __future__ import annotations

import csv
import math

import pytest

from fem_torus.cli import main
from fem_torus.scene import load_scene

# A reduced set of states per scene keeps the suite quick; the paths are still traced from P = 0.
CASES = {
    "paper-free-C0.3": ["output.at_P=[1.0, 4.0]", "output.at_rho0=[3.5]"],
    "paper-compliant-k20-C0.3": ["output.at_P=[1.0, 3.0]", "path.P_max=3.0"],
    "paper-compliant-k20-C0.5": ["output.at_P=[2.0, 3.0]", "path.P_max=3.0"],
    "paper-rigid-C0.3": ["output.at_P=[1.0, 3.0]", "path.P_max=3.0"],
    "paper-rigid-C0.5": ["output.at_P=[2.0, 3.0]", "path.P_max=3.0"],
}
FIELD_QUANTITIES = {"P", "rho0", "rho_pi", "eta_max", "l1_0", "l2_0", "l1_pi", "l2_pi",
                    "T1_0", "T2_0", "T1_pi", "T2_pi", "l2_min", "volume", "dP_dV"}


# the main job's scene in the fast tier, the other four slow
FAST = ("paper-compliant-k20-C0.3",)


@pytest.mark.parametrize("name", [n if n in FAST else pytest.param(n, marks=pytest.mark.slow)
                                  for n in CASES])
def test_fe_agrees_with_shooting(name, tmp_path, capsys):
    args = ["compare", name, "--out", str(tmp_path)]
    for s in CASES[name]:
        args += ["--set", s]
    assert main(args) == 0
    printed = capsys.readouterr().out
    scene = load_scene(name, CASES[name])
    with open(tmp_path / "compare.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["state", "quantity", "fe", "shooting", "abs_diff", "rel_diff",
                             "verified", "note", "fe_err_est"]
    assert all(r["verified"] == "1" for r in rows)  # both solvers reach every requested state
    states = {r["state"] for r in rows}
    requested = {s for s in states if "=" in s}  # (the others are located events of both paths)
    # no [fe] table: fe.accuracy = 1e-6 picked the mesh; every requested state carries the
    # estimate that met it (fe.error_estimate: every state; a fixed mesh: none)
    for r in rows:
        if r["state"] in requested and scene.fe.target_accuracy is not None:
            assert 0.0 < float(r["fe_err_est"]) <= scene.fe.target_accuracy, r
        elif scene.fe.target_accuracy is None and not scene.fe.error_estimate:
            assert r["fe_err_est"] == "", r
    assert len(requested) == len(scene.output.at_P) + len(scene.output.at_rho0)
    for state in states:
        assert state in printed  # the summary names every state
    # Tolerances: relative 1e-5 for free inflation and 1e-4 with a rim (issue contract). The
    # discretisation error of 128 P2 elements is ~1e-7 free / ~1e-6 compliant / ~2e-5 rigid
    # (the active set is resolved to a node), so these bounds hold with room but would catch
    # an O(h^2) P1-like or a wrong-model error.
    rel_tol = 1e-5 if scene.rim is None else 1e-4
    h = math.pi / scene.fe.n_elements  # (the first mesh fe.accuracy tries: the coarsest)
    for r in rows:
        q, rel, diff = r["quantity"], float(r["rel_diff"]), float(r["abs_diff"])
        if q in FIELD_QUANTITIES:
            assert rel <= rel_tol, f"{r['state']} {q}: rel. diff {rel:.2e} > {rel_tol:g}"
        elif scene.rim is None:  # free inflation: no contact in either solution
            assert float(r["fe"]) == 0.0 and float(r["shooting"]) == 0.0
        elif q == "contact_angle":
            # the contact angle: a compliant rim's junction is located inside its element
            # (1e-5 relative); a rigid rim's active set is a set of nodes, so within one
            # element length h of the reference
            tol = 1e-5 * float(r["shooting"]) if scene.rim.kind == "compliant" else h
            assert diff <= tol, f"{r['state']} contact angle off by {diff:.2e} (> {tol:.2e})"
        elif q == "contact_length":
            # deformed length in contact, both halves: 2 r lam1 dC at most
            tol = 1e-5 * float(r["shooting"]) if scene.rim.kind == "compliant" else 4 * h
            assert diff <= tol
    assert (tmp_path / "fe" / "path.csv").exists() and (tmp_path / "shooting" / "path.csv").exists()
