"""The files of ``fem-torus modes`` and ``compare --modes`` from synthetic mode sets.

The mode shapes are rigid-body motions of a known surface, whose 3-D displacements are exact:
a lateral translation (n = 1, symmetric: u_r = 1, u_phi = -1 is the constant vector e_x), the
tilt about the y axis (n = 1, antisymmetric: u_r = eta, u_phi = -eta, u_z = -rho is e_y x x),
the axial translation (n = 0, antisymmetric: e_z) and the rotation about the axis (n = 0,
symmetric: u_phi = rho is e_z x x). They check the mirror images of both families on the lower
half and the revolution, to rounding.
"""

from __future__ import annotations

import csv
import math

import meshio
import numpy as np
import pytest

from fem_torus.modes import (
    MODES_COLUMNS,
    ModeRow,
    compare_modes,
    mode_field,
    mode_rows,
    read_mode_shapes,
    remove_modes,
    write_modes_folder,
)
from fem_torus.results import ModeSet, PathState

R = 0.5


def _section(n: int = 65):
    theta = np.linspace(0.0, math.pi, n)
    rho, eta = 1.0 + 1.2 * R * np.cos(theta), 1.1 * R * np.sin(theta)
    eta[-1] = 0.0
    return theta, rho, eta


def _rigid_sets(theta, rho, eta):
    one, zero = np.ones_like(theta), np.zeros_like(theta)
    return [
        ModeSet(0, "symmetric", np.array([1e-12, 2.5]), theta,
                np.stack([[zero, rho, zero], [one, zero, zero]])),
        ModeSet(0, "antisymmetric", np.array([-1e-12, 3.5]), theta,
                np.stack([[zero, zero, one], [zero, zero, one]])),
        ModeSet(1, "symmetric", np.array([0.0, 4.0]), theta,
                np.stack([[one, -one, zero], [one, -one, zero]])),
        ModeSet(1, "antisymmetric", np.array([0.0, -0.25]), theta,
                np.stack([[eta, -eta, -rho], [eta, -eta, -rho]])),
    ]


def _closed(theta, rho, eta):
    """The closed section in revolved_mesh's order (upper half, then the lower interior
    points from the inner equator back)."""
    lower = np.arange(theta.size - 2, 0, -1)
    return (np.concatenate([theta, 2 * math.pi - theta[lower]]),
            np.concatenate([rho, rho[lower]]), np.concatenate([eta, -eta[lower]]))


def _points(rho, eta, phi):
    return np.stack([np.outer(np.cos(phi), rho).ravel(), np.outer(np.sin(phi), rho).ravel(),
                     np.tile(eta, phi.size)], axis=-1)


def test_rigid_body_modes_are_the_rigid_motions_on_the_whole_revolved_surface():
    theta, rho, eta = _section()
    t_all, rho_all, eta_all = _closed(theta, rho, eta)
    phi = np.linspace(0.0, 2 * math.pi, 17)[:-1]
    x = _points(rho_all, eta_all, phi)
    rot_z, trans_z, trans_x, tilt = _rigid_sets(theta, rho, eta)
    ez = np.array([0.0, 0.0, 1.0])
    expected = {
        "rotation about the axis": (rot_z, np.cross(ez, x)),
        "axial translation": (trans_z, np.broadcast_to(ez, x.shape)),
        "lateral translation": (trans_x, np.broadcast_to([1.0, 0.0, 0.0], x.shape)),
        "tilt about y": (tilt, np.cross([0.0, 1.0, 0.0], x)),
    }
    for what, (s, exact) in expected.items():
        got = mode_field(s, 0, t_all, phi)
        # interpolation at the sample points themselves and the revolution: rounding only
        assert np.max(np.abs(got - exact)) < 1e-12, what


def test_modes_csv_rows_shapes_and_vtk_read_back(tmp_path):
    theta, rho, eta = _section()
    sets = _rigid_sets(theta, rho, eta)
    fields = {"theta": theta, "rho": rho, "eta": eta}
    state = PathState({"step": 7, "P": 1.0, "rho0": float(rho[0]), "requested": 1}, fields)
    table = {"P=1": (state, sets, {})}
    rows = write_modes_folder(tmp_path, table, vtk=True, n_phi=16, r=R)
    with open(tmp_path / "modes.csv", newline="") as fh:
        got = list(csv.DictReader(fh))
    assert list(got[0]) == MODES_COLUMNS
    assert len(got) == len(rows) == 8
    # omega is sqrt(omega2), empty where omega2 < 0 (an unstable mode)
    for r in got:
        w2 = float(r["omega2"])
        assert (r["omega"] == "") == (w2 < 0)
        if w2 >= 0:
            assert float(r["omega"]) == pytest.approx(math.sqrt(w2), rel=1e-15)
    assert [int(r["j"]) for r in got[:2]] == [1, 2]
    back = read_mode_shapes(tmp_path / "modes_00007.npz")
    assert [(s.n, s.family) for s in back] == [(s.n, s.family) for s in sets]
    for a, b in zip(back, sets, strict=True):
        assert np.array_equal(a.omega2, b.omega2) and np.array_equal(a.shapes, b.shapes)
    mesh = meshio.read(tmp_path / "vtk" / "modes_00007.vtu")
    # the tilt's field at every point of the revolved torus is e_y x (the point)
    tilt = mesh.point_data["mode_n1_antisymmetric_1"]
    assert np.max(np.abs(tilt - np.cross([0.0, 1.0, 0.0], mesh.points))) < 1e-12
    rot = mesh.point_data["mode_n0_symmetric_1"]
    assert np.max(np.abs(rot - np.cross([0.0, 0.0, 1.0], mesh.points))) < 1e-12


def test_a_second_run_leaves_no_mode_file_of_the_first(tmp_path):
    theta, rho, eta = _section()
    sets = _rigid_sets(theta, rho, eta)
    fields = {"theta": theta, "rho": rho, "eta": eta}

    def state(step):
        return PathState({"step": step, "P": 1.0 + step, "rho0": 1.6, "requested": 1}, fields)

    write_modes_folder(tmp_path, {"P=1": (state(3), sets, {}), "P=2": (state(9), sets, {})}, vtk=True,
                       n_phi=8)
    write_modes_folder(tmp_path, {"P=1": (state(4), sets, {})}, vtk=False)
    assert sorted(p.name for p in tmp_path.glob("modes_*.npz")) == ["modes_00004.npz"]
    assert not list((tmp_path / "vtk").glob("modes_*.vtu"))
    remove_modes(tmp_path)
    assert not list(tmp_path.glob("modes*"))


def test_compare_measures_a_zero_against_its_set():
    theta, rho, eta = _section()
    sets = _rigid_sets(theta, rho, eta)
    state = PathState({"step": 1, "P": 1.0, "rho0": 1.6, "requested": 1})
    other = [ModeSet(s.n, s.family, s.omega2 * (1 + 1e-7) + 3e-11, s.theta, s.shapes)
             for s in sets]
    rows = compare_modes({"P=1": (state, sets, {})}, {"P=1": (state, other, {})})
    assert len(rows) == 8
    # elastic: the relative change 1e-7 (to the 3e-11 shift); a zero: 3e-11 against 1e-6 of
    # the set's largest |omega2|
    elastic = [r for r in rows if abs(r.shooting) > 1e-3]
    assert all(abs(r.rel_diff - 1e-7) < 2e-10 for r in elastic)
    zero = next(r for r in rows if r.n == 0 and r.family == "symmetric" and r.j == 1)
    assert zero.rel_diff == pytest.approx(3e-11 / (1e-6 * 2.5 * (1 + 1e-7)), rel=1e-3)
    assert isinstance(zero, ModeRow)


def test_mode_rows_follow_the_sets():
    theta, rho, eta = _section()
    sets = _rigid_sets(theta, rho, eta)
    state = PathState({"step": 1, "P": 2.0, "rho0": 1.6, "requested": 1})
    rows = mode_rows({"P=2": (state, sets, {})})
    assert [(r["n"], r["family"], r["j"]) for r in rows[:4]] == [
        (0, "symmetric", 1), (0, "symmetric", 2), (0, "antisymmetric", 1), (0, "antisymmetric", 2)]
    assert rows[-1]["omega"] is None and rows[-1]["omega2"] == -0.25


def test_elastic_omega2_drops_exactly_the_rigid_motions():
    theta, rho, eta = _section()
    fields = {"theta": theta, "rho": rho, "eta": eta}
    from fem_torus.modes import elastic_omega2

    for s in _rigid_sets(theta, rho, eta):
        # mode 1 is the family's rigid motion; mode 2 is another field (or, for n = 1, the
        # same one: both dropped), and a rigid motion perturbed by 1e-2 is kept
        got = elastic_omega2(s, fields, R)
        same = np.allclose(s.shapes[0], s.shapes[1])
        assert got.tolist() == ([] if same else [s.omega2[1]]), (s.n, s.family)
        bent = ModeSet(s.n, s.family, s.omega2[:1], theta,
                       s.shapes[:1] + 1e-2 * np.sin(3 * theta))
        assert elastic_omega2(bent, fields, R).tolist() == s.omega2[:1].tolist()
