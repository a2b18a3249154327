"""Mesh convergence of the FE path against the independent shooting reference.

Free torus C2 = 0.3, r = 0.5 at P = 1, 2, 4 and rho(0) = 2.5, 3.5 (the bundled paper scene).
The nodal values and the equator stretches (recovered from the equilibrium fluxes) of a
Galerkin solution in 1-D converge like h^(2p); the fitted order of log(error) on log(h) is
asserted for each element order. The shooting reference (rtol 1e-12) is accurate to ~1e-11,
below every error used in the fits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.fe import trace_path

QUANTITIES = ("rho0", "rho_pi", "l1_0", "l2_0", "l1_pi", "l2_pi")
LADDERS = {1: (32, 64, 128, 256), 2: (16, 32, 64, 128), 3: (16, 24, 32, 48)}
# expected order 2p; the tolerance covers the pre-asymptotic coarse end of each ladder
# (measured: P1 2.00, P2 3.97-4.00, P3 5.73-6.19)
EXPECTED = {1: (2.0, 0.15), 2: (4.0, 0.2), 3: (6.0, 0.4)}


def _pick(states, scene):
    """Rows of the requested states, in the order of output.at_P then output.at_rho0."""
    rows = [s.row() for s in states if s.requested]
    out = [min(rows, key=lambda r, v=v: abs(r["P"] - v)) for v in scene.output.at_P]
    out += [min(rows, key=lambda r, v=v: abs(r["rho0"] - v)) for v in scene.output.at_rho0]
    return out


@pytest.fixture(scope="module")
def reference():
    import shooting_ref

    scene = load_scene("paper-free-C0.3")
    ref = shooting_ref.trace_path(scene)
    assert ref.completed
    return scene, _pick(ref.states, scene)


def _errors(scene, ref_rows, order, meshes, mesh_key="fe.elements"):
    errs = []
    for m in meshes:
        if mesh_key == "fe.mesh":  # a fresh scene: fe.mesh and fe.elements exclude each other
            run = load_scene(scene.name, [f"fe.order={order}", f"fe.mesh={m}"])
        else:
            run = scene.replace(**{"fe.order": order, mesh_key: m})
        fe = trace_path(run)
        assert fe.completed, fe.reason
        rows = _pick(fe.states, scene)
        e = {}
        for q in QUANTITIES:
            # rho(0) is imposed exactly at the rho(0) targets: use the pressure there
            pairs = [(f[q], r[q]) for f, r in zip(rows, ref_rows, strict=True)
                     if not (q == "rho0" and r["P"] not in scene.output.at_P)]
            e[q] = max(abs(a - b) for a, b in pairs)
        e["P"] = max(abs(f["P"] - r["P"]) for f, r in zip(rows[3:], ref_rows[3:], strict=True))
        errs.append(e)
    return errs


@pytest.mark.parametrize("order", [1, 2, 3])
def test_uniform_mesh_convergence_orders(reference, order):
    scene, ref_rows = reference
    ns = LADDERS[order]
    errs = _errors(scene, ref_rows, order, ns)
    h = math.pi / np.asarray(ns)
    expected, tol = EXPECTED[order]
    for q in (*QUANTITIES, "P"):
        e = np.array([row[q] for row in errs])
        rate = np.polyfit(np.log(h), np.log(e), 1)[0]
        assert rate == pytest.approx(expected, abs=tol), (q, e)
    if order == 2:
        # the target: error in rho below 1e-7 on 128 P2 elements (measured 9e-9)
        assert max(errs[-1]["rho0"], errs[-1]["rho_pi"]) < 1e-7


def test_graded_bundled_meshes_converge_at_the_same_order(reference):
    scene, ref_rows = reference
    names = ("graded-32", "graded-64", "graded-128")
    errs = _errors(scene, ref_rows, 2, names, mesh_key="fe.mesh")
    h = math.pi / np.array([32, 64, 128])
    for q in QUANTITIES:
        e = np.array([row[q] for row in errs])
        rate = np.polyfit(np.log(h), np.log(e), 1)[0]
        # a smooth grading keeps the order 2p = 4 (tolerance as for the uniform ladder)
        assert rate == pytest.approx(4.0, abs=0.25), (q, e)
