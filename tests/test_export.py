"""VTK export: files read back with meshio and pyvista, enclosed volume, bounds, the .pvd series.

The states are synthetic with known geometry (see :func:`ellipse_fields`), written through the
same protocol and files as the solvers' states, so every number has an exact reference.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import meshio
import numpy as np
import pytest

from fem_torus.errors import InputError
from fem_torus.export import (
    enclosed_volume,
    export_folder_vtk,
    meridian_mesh,
    read_pvd,
    revolved_mesh,
    rim_half_height,
    write_path_vtk,
)
from fem_torus.output import PathWriter
from fem_torus.pipeline import ResultStage
from fem_torus.results import read_folder
from fem_torus.scene import load_scene

R = 0.5  # sectional radius of the bundled paper scenes

# ---------------------------------------------------------------------------------------------
# synthetic states (also used by test_render.py)
# ---------------------------------------------------------------------------------------------


def ellipse_fields(a: float, b: float, c: float, r: float = R, C2: float = 0.3,
                   k: float = 20.0, n: int = 129) -> dict[str, np.ndarray]:
    """Fields of an elliptic section rho = c + a cos(theta), eta = b sin(theta), theta in [0, pi].

    Its torus encloses V = 2 pi^2 a b c (Pappus; 2 pi int rho^2 eta' dtheta gives the same);
    a = b = r, c = 1 is the undeformed torus, V = 2 pi^2 r^2. Stretches and Mooney-Rivlin
    resultants are those of the shape (which is not an equilibrium).
    """
    theta = np.linspace(0.0, math.pi, n)
    rho = c + a * np.cos(theta)
    eta = b * np.sin(theta)
    eta[-1] = 0.0  # sin(pi) = 1.2e-16: put the inner equator on the plane of symmetry
    lam1 = np.hypot(a * np.sin(theta), b * np.cos(theta)) / r
    lam2 = rho / (1.0 + r * np.cos(theta))
    inv = 1.0 / (lam1**3 * lam2**3)
    T1 = 2.0 * (lam1 / lam2 - inv) * (1.0 + C2 * lam2**2)
    T2 = 2.0 * (lam2 / lam1 - inv) * (1.0 + C2 * lam1**2)
    sigma_n = k * np.maximum(1.0 - r - rho, 0.0)
    return {"theta": theta, "rho": rho, "eta": eta, "lam1": lam1, "lam2": lam2,
            "T1": T1, "T2": T2, "sigma_n": sigma_n}


def shape(s: float, r: float = R) -> tuple[float, float, float]:
    """(a, b, c) of synthetic state s in [0, 1]; s = 0 is undeformed, s = 1 rests on the rim."""
    return r * (1.0 + 0.8 * s), r * (1.0 + 0.6 * s), 1.0 + 0.25 * s


@dataclass
class FakeState:
    """A state of the protocol of fem_torus.output: step, P, requested, row(), fields()."""

    step: int
    P: float
    requested: bool
    a: float
    b: float
    c: float
    n: int = 129
    extra: bool = False  # add a field the exporter does not know

    def fields(self) -> dict[str, np.ndarray]:
        f = ellipse_fields(self.a, self.b, self.c, n=self.n)
        if self.extra:
            f["foo"] = np.cos(3 * f["theta"])
            f["foo_q"] = np.zeros(2 * self.n)  # another length (e.g. quadrature points)
        return f

    @property
    def volume(self) -> float:
        return 2.0 * math.pi**2 * self.a * self.b * self.c

    def row(self) -> dict[str, float]:
        f = self.fields()
        contact = f["sigma_n"] > 0
        return {
            "step": self.step, "P": self.P, "rho0": f["rho"][0], "rho_pi": f["rho"][-1],
            "eta_max": f["eta"].max(), "l1_0": f["lam1"][0], "l2_0": f["lam2"][0],
            "l1_pi": f["lam1"][-1], "l2_pi": f["lam2"][-1], "T1_0": f["T1"][0],
            "T2_0": f["T2"][0], "T1_pi": f["T1"][-1], "T2_pi": f["T2"][-1],
            "T1_min": f["T1"].min(), "T2_min": f["T2"].min(), "l2_min": f["lam2"].min(),
            "contact_angle": math.pi - f["theta"][contact].min() if contact.any() else 0.0,
            "contact_length": 0.0, "requested": self.requested, "volume": self.volume,
            "l1_min": f["lam1"].min(), "l1_max": f["lam1"].max(), "l2_max": f["lam2"].max(),
        }  # fmt: skip


@dataclass
class FakeResult:
    """A solver result as trace_path returns it: the fake states completed by the stage."""

    raw: list
    completed: bool = True
    reason: str = ""

    @property
    def states(self):
        stage = ResultStage(compliant_scene())
        return [stage.state(s) for s in self.raw]


def fake_path(n_states: int = 8, requested=(2, 4, 6), P_of_s=None, n: int = 129,
              extra: bool = False) -> list[FakeState]:
    """States s = 0 .. 1, P = 4 s unless ``P_of_s``; the steps in ``requested`` are flagged."""
    out = []
    for step, s in enumerate(np.linspace(0.0, 1.0, n_states)):
        P = 4.0 * s if P_of_s is None else P_of_s(s)
        out.append(FakeState(step, float(P), step in requested, *shape(s), n=n, extra=extra))
    return out


def write_fake_folder(out_dir, scene, states, save: str = "requested") -> None:
    """Write ``states`` into ``out_dir`` as ``fem-torus solve`` would."""
    with PathWriter(out_dir, scene, save=save) as writer:
        stage = ResultStage(scene, writer.add_state, writer.add_event)
        for state in states:
            stage.state(state)


def compliant_scene(n_phi: int = 16):
    return load_scene("paper-compliant-k20-C0.3").replace(**{"output.vtk_n_phi": n_phi})


def sinc(x: float) -> float:
    return math.sin(x) / x


def polyline_revolved_volume(rho: np.ndarray, eta: np.ndarray) -> float:
    """Exact volume of the closed polygonal section (rho_i, eta_i) revolved about the axis."""
    rb, eb = np.roll(rho, -1), np.roll(eta, -1)
    return float(np.sum(math.pi * (eb - eta) * (rho**2 + rho * rb + rb**2) / 3.0))


# ---------------------------------------------------------------------------------------------
# meshes and files of one state
# ---------------------------------------------------------------------------------------------


def test_meridian_polyline_reads_back_with_meshio(tmp_path):
    state = FakeState(3, 1.5, True, *shape(0.7), extra=True)
    fields = state.fields()
    meshio.write(tmp_path / "m.vtu", meridian_mesh(fields))
    back = meshio.read(tmp_path / "m.vtu")
    n = len(fields["rho"])
    # binary VTU keeps float64 bit for bit: compare exactly
    np.testing.assert_array_equal(back.points, np.column_stack([fields["rho"], 0 * fields["rho"],
                                                                fields["eta"]]))
    assert back.cells[0].type == "line" and len(back.cells[0].data) == n - 1
    for name in ("theta", "rho", "eta", "lam1", "lam2", "T1", "T2", "sigma_n", "foo"):
        np.testing.assert_array_equal(back.point_data[name], fields[name])
    assert "foo_q" not in back.point_data  # not one value per meridian point


def test_revolved_surface_arrays_and_bounds_with_pyvista(tmp_path):
    pv = pytest.importorskip("pyvista")
    n, n_phi = 65, 24
    fields = FakeState(3, 1.5, True, *shape(0.7), n=n, extra=True).fields()
    meshio.write(tmp_path / "t.vtu", revolved_mesh(fields, n_phi))
    grid = pv.read(tmp_path / "t.vtu")
    m = 2 * n - 2  # points per ring: the upper meridian plus its n - 2 mirrored interior points
    assert grid.n_points == n_phi * m and grid.n_cells == n_phi * m
    for name in ("theta", "rho", "eta", "lam1", "lam2", "T1", "T2", "sigma_n", "foo"):
        values = grid.point_data[name]
        assert len(values) == grid.n_points
        np.testing.assert_array_equal(values[:n], fields[name])  # ring phi = 0, upper half
    T1 = grid.point_data["T1"][:m]
    np.testing.assert_array_equal(T1[n:], fields["T1"][-2:0:-1])  # even mirror
    np.testing.assert_array_equal(grid.point_data["eta"][n:m], -fields["eta"][-2:0:-1])
    np.testing.assert_allclose(grid.point_data["theta"][n:m], 2 * np.pi - fields["theta"][-2:0:-1],
                               rtol=0, atol=1e-15)
    pts = grid.points
    # the point data sits on the right points (round-off of cos, sin: 1e-15)
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1]), grid.point_data["rho"], atol=1e-14)
    np.testing.assert_array_equal(pts[:, 2], grid.point_data["eta"])
    # bounds: max radius = max rho (phi = 0 and, n_phi being a multiple of 4, 90, 180, 270
    # degrees are rings), height = 2 max eta; only round-off of cos/sin enters
    x0, x1, y0, y1, z0, z1 = grid.bounds
    rmax, emax = fields["rho"].max(), fields["eta"].max()
    np.testing.assert_allclose([x0, x1, y0, y1], [-rmax, rmax, -rmax, rmax], rtol=1e-14)
    np.testing.assert_allclose([z0, z1], [-emax, emax], rtol=0, atol=0)


@pytest.mark.parametrize("s", [0.0, 1.0])
def test_enclosed_volume_equals_the_revolved_polygon(s):
    """The surface is made of planar trapezoids: its volume is that of the revolved polygonal
    section times n sin(2 pi / n) / (2 pi), exactly (docstring of revolved_mesh)."""
    fields = ellipse_fields(*shape(s), n=97)
    fields["rho"] = fields["rho"] + 0.05 * np.cos(2 * fields["theta"])  # not an ellipse any more
    n_phi = 40
    n = len(fields["rho"])
    rho = np.concatenate([fields["rho"], fields["rho"][-2:0:-1]])
    eta = np.concatenate([fields["eta"], -fields["eta"][-2:0:-1]])
    expected = sinc(2 * np.pi / n_phi) * polyline_revolved_volume(rho, eta)
    mesh = revolved_mesh(fields, n_phi)
    assert mesh.points.shape[0] == n_phi * (2 * n - 2)
    # a sum of ~10^4 terms of size ~1e-3: round-off ~1e-13 relative
    assert enclosed_volume(mesh) == pytest.approx(expected, rel=1e-12)


def test_volume_of_the_written_surface_matches_the_state_and_converges(tmp_path):
    """Against the state's own volume V = 2 pi^2 a b c: an ellipse sampled at equal theta steps
    h = pi / (n - 1) gives a polygon of area sinc(h) pi a b with the same centroid, and the
    azimuthal polygon scales it by sinc(2 pi / n_phi), so V_mesh = V sinc(h) sinc(2 pi / n_phi)
    exactly; the error is second order in both resolutions."""
    pv = pytest.importorskip("pyvista")
    state = FakeState(7, 4.0, True, *shape(1.0))
    errors, sizes = [], []
    for n, n_phi in [(33, 32), (65, 64), (129, 128), (257, 256)]:
        fields = ellipse_fields(state.a, state.b, state.c, n=n)
        meshio.write(tmp_path / "t.vtu", revolved_mesh(fields, n_phi))
        grid = pv.read(tmp_path / "t.vtu")
        surface = pv.PolyData(grid.points, grid.cells).triangulate()
        V = surface.volume  # vtkMassProperties on the closed triangulated surface
        exact = state.volume * sinc(np.pi / (n - 1)) * sinc(2 * np.pi / n_phi)
        assert V == pytest.approx(exact, rel=1e-11)  # round-off only
        assert V == pytest.approx(enclosed_volume(meshio.read(tmp_path / "t.vtu")), rel=1e-11)
        errors.append(abs(V / state.volume - 1.0))
        sizes.append(1.0 / n_phi)
    rate = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert rate == pytest.approx(2.0, abs=0.05)
    # at the default n_phi = 64: within the leading term (2 pi / n_phi)^2 / 6 + h^2 / 6 (+10 %)
    assert errors[1] < 1.1 * ((2 * np.pi / 64) ** 2 + (np.pi / 64) ** 2) / 6


def test_undeformed_torus_volume_and_bounds():
    fields = ellipse_fields(R, R, 1.0, n=257)
    n_phi = 128
    mesh = revolved_mesh(fields, n_phi)
    V = 2 * np.pi**2 * R**2
    # relative error (2 pi / n_phi)^2 / 6 + h^2 / 6 = 4.0e-4 + 2.5e-5, leading terms of the
    # sinc factors; 1e-6 covers their next terms
    expected_error = ((2 * np.pi / n_phi) ** 2 + (np.pi / 256) ** 2) / 6
    assert enclosed_volume(mesh) / V - 1 == pytest.approx(-expected_error, abs=1e-6)
    assert mesh.points[:, 0].max() == 1 + R and mesh.points[:, 2].min() == -R


def test_revolved_wedge_is_open_and_covers_the_angle():
    mesh = revolved_mesh(ellipse_fields(R, R, 1.0, n=17), n_phi=16, phi_max=1.5 * np.pi)
    phi = np.arctan2(mesh.points[:, 1], mesh.points[:, 0]) % (2 * np.pi)
    # 12 divisions of 22.5 degrees: 13 rings from 0 to 270 degrees, no cell across the gap
    assert mesh.points.shape[0] == 13 * 32 and len(mesh.cells[0].data) == 12 * 32
    assert phi.max() == pytest.approx(1.5 * np.pi, abs=1e-12)


def test_bad_meridians_are_refused():
    fields = ellipse_fields(R, R, 1.0, n=9)
    with pytest.raises(ValueError, match="theta must increase"):
        revolved_mesh({**fields, "theta": fields["theta"][::-1]})
    with pytest.raises(KeyError, match="rho"):
        meridian_mesh({"theta": fields["theta"], "eta": fields["eta"]})
    with pytest.raises(ValueError, match="n_phi"):
        revolved_mesh(fields, n_phi=2)


# ---------------------------------------------------------------------------------------------
# a path: .pvd series, rim, folder export
# ---------------------------------------------------------------------------------------------


def test_path_series_has_one_frame_per_requested_state(tmp_path):
    scene = compliant_scene()
    states = fake_path(requested=(2, 4, 6))
    files = write_path_vtk(FakeResult(states), scene, tmp_path)
    frames = read_pvd(files.torus_pvd)
    assert [t for t, _ in frames] == [states[i].P for i in (2, 4, 6)]  # P is the time value
    assert np.all(np.diff([t for t, _ in frames]) > 0)
    assert files.time_kind == "P" and files.steps == [2, 4, 6]
    assert len(read_pvd(files.meridian_pvd)) == 3
    for (_, path), i in zip(frames, (2, 4, 6), strict=True):
        mesh = meshio.read(path)
        assert mesh.points.shape[0] == 16 * (2 * 129 - 2)
        # the solver states carry no wrinkling field: the exporter adds the tension-field check
        assert {"wrinkle", "wrinkle_margin"} <= set(mesh.point_data)
        np.testing.assert_array_equal(mesh.point_data["T1"][:129], states[i].fields()["T1"])


def test_path_series_every_step_and_pyvista_reader(tmp_path):
    pv = pytest.importorskip("pyvista")
    scene = compliant_scene().replace(**{"output.vtk_frames": "steps"})
    states = fake_path(n_states=6)
    files = write_path_vtk(FakeResult(states), scene, tmp_path)
    reader = pv.get_reader(files.torus_pvd)
    assert reader.time_values == pytest.approx([s.P for s in states], rel=0, abs=0)
    reader.set_active_time_point(3)
    block = reader.read()
    grid = block[0]
    assert grid.n_points == 16 * (2 * 129 - 2)
    np.testing.assert_array_equal(grid.point_data["rho"][:129], states[3].fields()["rho"])


def test_time_falls_back_to_step_past_a_pressure_maximum(tmp_path):
    states = fake_path(requested=(2, 4, 6), P_of_s=lambda s: 4.0 * math.sin(np.pi * s))
    files = write_path_vtk(FakeResult(states), compliant_scene(), tmp_path)
    # P(2) = P(5)-like values: ParaView would sort by time, so the frames keep path order
    assert files.time_kind == "step"
    assert [t for t, _ in read_pvd(files.torus_pvd)] == [2.0, 4.0, 6.0]


def test_rim_spans_the_contact_and_only_with_a_rim(tmp_path):
    states = fake_path()
    files = write_path_vtk(FakeResult(states), compliant_scene(), tmp_path / "rim")
    rim = meshio.read(files.rim)
    radius = np.hypot(rim.points[:, 0], rim.points[:, 1])
    np.testing.assert_allclose(radius, 1 - R, rtol=1e-14)  # round-off of cos, sin
    # the highest contact point of the frames (rho <= 1 - r), with a quarter to spare
    eta_c = max(np.abs(f["eta"][f["rho"] <= 1 - R]).max(initial=0.0)
                for f in (states[i].fields() for i in files.steps))
    assert eta_c > 0.2  # the last frames do press into the rim
    half = rim.points[:, 2].max()
    assert half == pytest.approx(1.25 * eta_c, rel=1e-14)
    assert rim.points[:, 2].min() == pytest.approx(-half, rel=1e-14)
    assert rim_half_height([states[0]], R) == 0.5 * R  # a point contact: a band of r / 2
    free = load_scene("paper-free-C0.3").replace(**{"output.vtk_n_phi": 16})
    files = write_path_vtk(FakeResult(states), free, tmp_path / "free")
    assert files.rim is None and not (tmp_path / "free" / "vtk" / "rim.vtu").exists()


def test_folder_export_equals_the_in_memory_export(tmp_path):
    scene = compliant_scene()
    states = fake_path(extra=True)
    write_fake_folder(tmp_path / "run", scene, states)
    records = read_folder(tmp_path / "run").saved_states()
    assert [r.step for r in records] == [2, 4, 6] and all(r.requested for r in records)
    assert records[1]["volume"] == pytest.approx(states[4].volume, rel=1e-15)
    from_files = export_folder_vtk(tmp_path / "run")
    in_memory = write_path_vtk(FakeResult(states), scene, tmp_path / "mem")
    assert from_files.steps == in_memory.steps and from_files.times == in_memory.times
    assert from_files.rim is not None
    for (_, a), (_, b) in zip(read_pvd(from_files.torus_pvd), read_pvd(in_memory.torus_pvd),
                              strict=True):
        ma, mb = meshio.read(a), meshio.read(b)
        np.testing.assert_array_equal(ma.points, mb.points)
        assert set(ma.point_data) == set(mb.point_data)
        assert {"wrinkle", "foo"} <= set(ma.point_data)  # extra fields carried through
        for name in ma.point_data:
            np.testing.assert_array_equal(ma.point_data[name], mb.point_data[name])


def test_folder_export_of_every_saved_step(tmp_path):
    scene = compliant_scene()
    states = fake_path(n_states=5)
    write_fake_folder(tmp_path, scene, states, save="all")
    files = export_folder_vtk(tmp_path, frames="steps", n_phi=8)
    assert files.steps == [0, 1, 2, 3, 4]
    assert meshio.read(read_pvd(files.torus_pvd)[0][1]).points.shape[0] == 8 * (2 * 129 - 2)


def test_folder_export_needs_an_output_folder(tmp_path):
    with pytest.raises(InputError, match="no path.csv"):
        export_folder_vtk(tmp_path)
    with pytest.raises(InputError, match="no path.csv"):
        read_folder(tmp_path)


# ---------------------------------------------------------------------------------------------
# end to end: real paths through the command line
# ---------------------------------------------------------------------------------------------

E2E_SETTINGS = ["--set", "path.P_max=3.0", "--set", "output.at_P=[1.0, 3.0]",
                "--set", "output.vtk_n_phi=32"]


class _Runs(dict):
    """paper-compliant-k20-C0.3 up to P = 3 with --vtk, each solver's run made when first
    asked for (``runs["shoot"]``, ``runs["solve"]``)."""

    EXTRA = {"shoot": [], "solve": ["--set", "fe.elements=32"]}

    def __init__(self, base):
        super().__init__()
        self.base = base

    def __missing__(self, command):
        from fem_torus.cli import main

        folder = self.base / command
        assert main([command, "paper-compliant-k20-C0.3", *E2E_SETTINGS, *self.EXTRA[command],
                     "--vtk", "--out", str(folder)]) == 0
        self[command] = folder
        return folder


@pytest.fixture(scope="session")
def solved_runs(tmp_path_factory):
    """The two solvers' real runs (:class:`_Runs`; shared with test_render.py, which imports
    the fixture): the shooting one only where a test asks for it."""
    return _Runs(tmp_path_factory.mktemp("e2e"))


@pytest.mark.parametrize("command", [pytest.param("shoot", marks=pytest.mark.slow), "solve"])
def test_real_path_vtk_agrees_with_the_solver(solved_runs, command):
    folder = solved_runs[command]
    with open(folder / "path.csv", encoding="utf-8") as fh:
        rows = {int(float(r["step"])): {k: float(v) for k, v in r.items() if v and k != "method"}
                for r in csv.DictReader(fh)}
    records = {r.step: r for r in read_folder(folder).saved_states()}
    frames = read_pvd(folder / "vtk" / "torus.pvd")
    # one frame per requested state, P as the time value: landed on 1 and 3 to solver tolerance
    assert [t for t, _ in frames] == pytest.approx([1.0, 3.0], abs=1e-8)
    assert len(read_pvd(folder / "vtk" / "meridian.pvd")) == 2
    for time, path in frames:
        step = int(path.stem.split("_")[1])
        row, rec = rows[step], records[step]
        assert row["requested"] == 1 and rec.P == time
        mesh = meshio.read(path)
        n = len(rec.fields()["rho"])
        assert mesh.points.shape[0] == 32 * (2 * n - 2)
        for name, values in rec.fields().items():  # every meridian field, wrinkle included
            if len(values) == n:
                np.testing.assert_array_equal(mesh.point_data[name][:n], values)
        assert {"wrinkle", "wrinkle_margin"} <= set(mesh.point_data)
        # the solver's own volume: the azimuthal polygon scales it by sinc(2 pi / n_phi)
        # exactly; the meridian polygon through the n points loses about h^2 / 6 with
        # h = pi / (n - 1) (exactly so for an ellipse; measured 6e-6 shooting, 3.9e-4 FE with
        # 65 nodes); twice that bounds it for these smooth sections
        h = np.pi / (n - 1)
        loss = 1.0 - enclosed_volume(mesh) / (row["volume"] * sinc(2 * np.pi / 32))
        assert 0 < loss < 2 * h**2 / 6
        # bounds: the outer equator is a mesh point; the crown (eta_max) may lie between two
        # points, a chord of length s under an arc of radius R_c being at most s^2 / (8 R_c)
        # lower; R_c > eta_max / 2 on these sections, so s^2 / (4 eta_max) bounds the drop
        assert mesh.points[:, 0].max() == pytest.approx(row["rho0"], rel=1e-14)
        s_max = np.hypot(np.diff(rec.fields()["rho"]), np.diff(rec.fields()["eta"])).max()
        drop = row["eta_max"] - mesh.points[:, 2].max()
        assert -1e-12 <= drop <= s_max**2 / (4 * row["eta_max"])
        assert mesh.points[:, 2].min() == -mesh.points[:, 2].max()
    rim = meshio.read(folder / "vtk" / "rim.vtu")
    np.testing.assert_allclose(np.hypot(rim.points[:, 0], rim.points[:, 1]), 1 - R, rtol=1e-14)
