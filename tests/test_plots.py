"""The paper's figures from output folders (fem_torus.plots, ``fem-torus plot``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.image import imread  # noqa: E402

from fem_torus.cli import main  # noqa: E402
from fem_torus.errors import InputError  # noqa: E402
from fem_torus.output import PathWriter  # noqa: E402
from fem_torus.pipeline import ResultStage  # noqa: E402
from fem_torus.plots import load_runs, make_figures, plot_folder  # noqa: E402
from fem_torus.scene import load_scene  # noqa: E402

ALL = ["fig2_pressure_stretch", "fig3_meridian", "fig4_stretch_domain", "fig5_stress_pressure",
       "fig6_cross_sections", "fig7_contact_length", "fig8_contact_stress"]
NO_RIM = ALL[:5]


class Section:
    """A synthetic state: rho = s + A cos(theta), eta = B sin(theta), growing with t in [0, 1]."""

    def __init__(self, step, t, r, C2, k, fe=False, requested=False, n=61):
        self.step, self.P, self.requested = step, 5.0 * t, requested
        self.t, self.r, self.C2, self.k, self.fe, self.n = t, r, C2, k, fe, n

    def fields(self):
        r, t = self.r, self.t
        theta = np.linspace(0, np.pi, self.n)
        rho0, rho_pi = (1 + r) * (1 + t), (1 - r) * (1 - 0.2 * t)
        s, A, B = (rho0 + rho_pi) / 2, (rho0 - rho_pi) / 2, r * (1 + 0.5 * t)
        rho, eta = s + A * np.cos(theta), B * np.sin(theta)
        lam1 = np.hypot(A * np.sin(theta), B * np.cos(theta)) / r
        lam2 = rho / (1 + r * np.cos(theta))
        inv = 1 / (lam1 * lam2) ** 3
        T1 = 2 * (lam1 / lam2 - inv) * (1 + self.C2 * lam2**2)
        T2 = 2 * (lam2 / lam1 - inv) * (1 + self.C2 * lam1**2)
        sigma_n = self.k * np.clip(1 - r - rho, 0, None)
        f = {"theta": theta, "rho": rho, "eta": eta, "lam1": lam1, "lam2": lam2, "T1": T1,
             "T2": T2, "sigma_n": sigma_n}
        if self.fe:  # one "quadrature point" per node interval is enough for the plots
            f.update(theta_q=(theta[1:] + theta[:-1]) / 2, lam1_q=(lam1[1:] + lam1[:-1]) / 2,
                     lam2_q=(lam2[1:] + lam2[:-1]) / 2)
        return f

    def row(self):
        f = self.fields()
        contact = f["sigma_n"] > 0
        C = np.pi - f["theta"][contact].min() if contact.any() else 0.0
        return {"step": self.step, "P": self.P, "rho0": f["rho"][0], "rho_pi": f["rho"][-1],
                "eta_max": f["eta"].max(), "l1_0": f["lam1"][0], "l2_0": f["lam2"][0],
                "l1_pi": f["lam1"][-1], "l2_pi": f["lam2"][-1], "T1_0": f["T1"][0],
                "T2_0": f["T2"][0], "T1_pi": f["T1"][-1], "T2_pi": f["T2"][-1],
                "T1_min": f["T1"].min(), "T2_min": f["T2"].min(), "l2_min": f["lam2"].min(),
                "contact_angle": C, "contact_length": 2 * self.r * C,
                "requested": self.requested, "l1_min": f["lam1"].min()}


def write_folder(out, scene_name="paper-compliant-k20-C0.3", fe=False, save="requested",
                 n_steps=26, onset=True, sets=()):
    scene = load_scene(scene_name, list(sets))
    k = 0.0 if scene.rim is None else (scene.rim.k or 1e3)
    ts = np.linspace(0, 1, n_steps)
    with PathWriter(out, scene, save=save) as writer:
        stage = ResultStage(scene, writer.add_state, writer.add_event)
        for i, t in enumerate(ts):
            stage.state(Section(i, t, scene.torus.r, scene.material.C2, k, fe=fe,
                                     requested=i % 5 == 0 and i > 0))
        if onset:
            writer.add_event({"kind": "wrinkling_onset", "P": 5.0 * ts[15], "rho0": 2.0,
                              "theta": np.pi, "detail": "T2 = 0"})
    return out


def assert_real_png(path):
    """A figure, not an empty canvas: a sensible size and enough non-background pixels."""
    img = imread(path)[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 500
    # fraction of pixels that are not (near) white: a blank canvas has none; lines of a given
    # width in points cover the same share at any dpi, a few per cent with the text
    ink = np.any(img < 0.9, axis=-1).mean()
    assert 0.015 < ink < 0.6
    assert img.std() > 0.05  # a blank or uniformly grey image has std ~ 0


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("plots")
    out = {
        "rim": write_folder(base / "rim", "paper-compliant-k20-C0.3"),
        "free": write_folder(base / "free", "paper-free-C0.3", onset=False),
        # 4 steps, none requested: states.npz holds no state
        "bare": write_folder(base / "bare", "paper-compliant-k20-C0.3", n_steps=4, onset=False),
    }
    cmp = base / "compare"
    write_folder(cmp / "shooting", "paper-compliant-k20-C0.3")
    write_folder(cmp / "fe", "paper-compliant-k20-C0.3", fe=True, save="all")
    out["compare"] = cmp
    return out


@pytest.mark.parametrize("kind,expected", [
    pytest.param("rim", ALL, marks=pytest.mark.slow),
    pytest.param("free", NO_RIM, marks=pytest.mark.slow),
    pytest.param("compare", ALL, marks=pytest.mark.slow),
])
def test_figures_written_and_not_blank(folders, tmp_path, kind, expected):
    from PIL import Image

    written = plot_folder(folders[kind], tmp_path)
    assert [p.name for p in written] == [f"{stem}.png" for stem in expected]
    name = load_runs(folders[kind])[0].name
    for path in written:
        assert_real_png(path)
        # 300 dpi, and the scene and figure number in the metadata (no title on the picture)
        info = Image.open(path).info
        assert info["dpi"] == pytest.approx((300, 300), abs=0.01), path.name
        assert info["Title"].startswith(f"{name}: ") and f"(Fig. {path.stem[3]} " in info["Title"]


def _pixels_near(img, points, rgb, radius=2, tol=0.15):
    """For each display point, whether a pixel within ``radius`` has colour ``rgb`` (to ``tol``)."""
    height = img.shape[0]
    near = []
    for x, y in points:
        col, row = int(round(x)), int(round(height - y))  # display y runs up, image rows down
        if not (0 <= row < height and 0 <= col < img.shape[1]):
            near.append(False)
            continue
        window = img[max(row - radius, 0):row + radius + 1, max(col - radius, 0):col + radius + 1]
        near.append(bool(window.size) and np.abs(window - rgb).sum(-1).min() < tol)
    return np.array(near)


@pytest.mark.slow
def test_the_written_curve_lies_where_the_data_says(folders, tmp_path):
    # Fig. 7 of the synthetic rim folder: the line's pixels in the PNG that plot_folder
    # writes sit at (P, contact length) of path.csv, and not a fifth of the axis above it
    from matplotlib.colors import to_rgb

    runs = load_runs(folders["rim"])
    fig = make_figures(runs)["fig7_contact_length"]
    own = tmp_path / "own.png"
    fig.savefig(own)  # draws the figure: its layout (and so the transforms) are now fixed
    (written,) = [p for p in plot_folder(folders["rim"], tmp_path) if p.stem == "fig7_contact_length"]
    img = imread(written)[..., :3]
    np.testing.assert_array_equal(img, imread(own)[..., :3])  # the same picture, drawn alike
    ax = fig.axes[0]
    P, lc = runs[0].path["P"], runs[0].path["contact_length"]
    inside = lc > 0.05 * ax.get_ylim()[1]  # off the axis line, where the grid is not the curve
    xy = np.column_stack([P[inside], lc[inside]])
    assert len(xy) >= 10
    rgb = np.array(to_rgb("C0"))
    curve = ax.transData.transform(np.column_stack([P, lc]))
    assert _pixels_near(img, ax.transData.transform(xy), rgb).all()
    # the same points a fifth of the axis higher, where they are inside the axes and far
    # (> 6 px) from the curve drawn through the data: none of them has the curve's colour
    wrong = ax.transData.transform(xy + [0.0, 0.2 * ax.get_ylim()[1]])
    far = np.array([_distance_to_polyline(w, curve) > 6.0 and ax.bbox.contains(*w) for w in wrong])
    assert far.sum() >= 5
    assert not _pixels_near(img, wrong[far], rgb).any()


def _distance_to_polyline(p, line):
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


def test_only_figures_that_make_sense(folders, tmp_path):
    # no saved state: only the figures drawn from path.csv
    names = [p.stem for p in plot_folder(folders["bare"], tmp_path)]
    assert names == ["fig2_pressure_stretch", "fig4_stretch_domain", "fig5_stress_pressure",
                     "fig7_contact_length"]


def test_compare_overlays_both_solvers(folders):
    figs = make_figures(load_runs(folders["compare"]))
    ax = figs["fig2_pressure_stretch"].axes[0]
    lines = [ln for ln in ax.get_lines() if np.size(ln.get_xdata()) > 2]
    drawn = [ln for ln in lines if ln.get_linestyle() == "-" and ln.get_marker() in ("None", "")]
    marked = [ln for ln in lines if ln.get_linestyle() == "None" and ln.get_marker() == "o"]
    # theta = 0 and theta = pi: shooting as two lines, FE as two marker series on the same data;
    # each line is drawn densely through every state (the states are among its vertices)
    assert len(drawn) == 2 and len(marked) == 2
    for a, b in zip(drawn, marked, strict=True):
        line = np.column_stack([a.get_xdata(), a.get_ydata()])
        states = np.column_stack([b.get_xdata(), b.get_ydata()])
        assert len(line) > 5 * len(states)
        for p in states:
            assert np.min(np.abs(line - p).sum(axis=1)) < 1e-12


def test_fig4_marks_the_onset_state(folders):
    runs = load_runs(folders["rim"])
    ax = make_figures(runs)["fig4_stretch_domain"].axes[0]
    stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    assert len(stars) == 1
    row = runs[0].path_row(15)  # the onset event was put at the P of step 15
    # the marker sits on the least-margin stretch pair of that state, read from path.csv
    assert stars[0].get_xdata()[0] == row["wrinkle_l1"]
    assert stars[0].get_ydata()[0] == row["wrinkle_l2"]


@pytest.mark.slow
@pytest.mark.parametrize("fmt,magic", [("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_other_formats(folders, tmp_path, fmt, magic):
    written = plot_folder(folders["free"], tmp_path, fmt=fmt)
    assert len(written) == 5
    for path in written:
        assert path.suffix == f".{fmt}" and path.read_bytes()[:5].startswith(magic)


@pytest.mark.slow
def test_cli_plot(folders, tmp_path, capsys):
    assert main(["plot", str(folders["free"]), "--out", str(tmp_path / "figs")]) == 0
    printed = capsys.readouterr().out.split()
    assert len(printed) == 5 and all((tmp_path / "figs" / p.split("/")[-1]).is_file()
                                     for p in printed)
    assert main(["plot", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["plot", str(folders["free"]), "--format", "gif"]) == 2
    with pytest.raises(InputError, match="path.csv"):
        plot_folder(tmp_path / "figs")


@pytest.fixture(scope="module")
def real_folders(tmp_path_factory):
    """A real FE path on the compliant rim (every state saved) and a real compare folder."""
    base = tmp_path_factory.mktemp("real")
    assert main(["solve", "paper-compliant-k20-C0.3", "--out", str(base / "rim"),
                 "--set", 'output.states="all"']) == 0
    assert main(["compare", "paper-free-C0.3", "--out", str(base / "compare")]) == 0
    return {"rim": base / "rim", "compare": base / "compare"}


@pytest.mark.slow
@pytest.mark.parametrize("kind,expected", [("rim", ALL + ["pressure_volume"]),
                                           ("compare", NO_RIM + ["pressure_volume"])])
def test_real_folders(real_folders, tmp_path, kind, expected):
    written = plot_folder(real_folders[kind], tmp_path)
    assert [p.name for p in written] == [f"{stem}.png" for stem in expected]
    for path in written:
        assert_real_png(path)


@pytest.mark.slow
def test_real_onset_marked_where_the_solver_put_it(real_folders):
    (run,) = load_runs(real_folders["rim"])
    (onset,) = run.events_of("wrinkling_onset")
    ax = make_figures([run])["fig4_stretch_domain"].axes[0]
    (star,) = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
    row = run.path_row(int(run.path["step"][np.argmin(np.abs(run.path["P"] - onset["P"]))]))
    assert row["P"] == pytest.approx(onset["P"], rel=1e-12)  # the onset is a path state
    assert (star.get_xdata()[0], star.get_ydata()[0]) == (row["wrinkle_l1"], row["wrinkle_l2"])
    # at the inner equator, T2 = 0 <=> lam2 = lam1^(-1/2) (to the solver's tolerance)
    assert row["wrinkle_l2"] == pytest.approx(row["wrinkle_l1"] ** -0.5, rel=1e-8)


def test_no_title_is_drawn(folders):
    figs = make_figures(load_runs(folders["bare"]))
    assert figs and all(fig.get_suptitle() == "" for fig in figs.values())


@pytest.mark.slow
@pytest.mark.parametrize("fmt,magic", [("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_pdf_and_svg_are_vector_files(folders, tmp_path, fmt, magic):
    # the folder without saved states: Figs. 2, 4, 5 and 7 only (quick to draw)
    (path,) = [p for p in plot_folder(folders["bare"], tmp_path, fmt=fmt) if p.stem == "fig7_contact_length"]
    data = path.read_bytes()
    assert data.startswith(magic)
    # curves as paths, no embedded raster image
    if fmt == "svg":
        assert b"<path" in data and b"<image" not in data
    else:
        assert b"/Subtype /Image" not in data
