"""The figures as a referee reads them, checked by their data and metadata (not by pixels).

Every curve is the data of ``path.csv`` (or of a saved meridian), every marker in the axes has
its legend entry, no two legend entries look alike, the states are labelled by what was
requested, the shaded stretch domain closes along its boundary curves, and every PDF writer
embeds TrueType (Type 42) fonts.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from test_plots import write_folder  # noqa: E402

from fem_torus.plots import _dense, load_runs, make_figures, save_figure  # noqa: E402

# the synthetic path of test_plots: P = 5 t, t = i / 25, states 5, 10, ... requested; state 10
# (rho(0) = 1.5 * 1.4 = 2.1) is requested by rho(0), the others by P
RHO0_SETS = ["output.at_P=[1.0, 3.0, 4.0, 5.0]", "output.at_rho0=[2.1]"]


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("figures")
    cmp = base / "compare"
    write_folder(cmp / "shooting", sets=RHO0_SETS)
    write_folder(cmp / "fe", fe=True, save="all", sets=RHO0_SETS)
    # 24 states, 0...23: the last saved one is 20, the path's last (23) is not saved
    short = write_folder(base / "short", n_steps=24)
    bare = write_folder(base / "bare", n_steps=4, onset=False)  # no saved state: quick figures
    return {"compare": cmp, "short": short, "bare": bare}


@pytest.fixture(scope="module")
def compare_figures(folders):
    runs = load_runs(folders["compare"])
    return runs, make_figures(runs)


def _legend(fig):
    """{label: the artists drawn in its legend entry} of the figure's legend."""
    from matplotlib.offsetbox import DrawingArea, HPacker, TextArea

    (legend,) = fig.legends
    out = {}
    for row in legend.findobj(HPacker):
        kids = row.get_children()
        if len(kids) == 2 and isinstance(kids[0], DrawingArea) and isinstance(kids[1], TextArea):
            out[kids[1].get_text()] = tuple(kids[0].get_children())
    assert len(out) == len(legend.get_texts())
    return out


def _entry_style(artists):
    """(colour, line style, marker) of each artist of a legend entry (a line and a marker)."""
    from matplotlib.colors import to_hex

    out = []
    for h in artists:
        ls = h.get_linestyle() if hasattr(h, "get_linestyle") else None
        out.append((to_hex(h.get_color()) if hasattr(h, "get_color") else None, str(ls),
                    str(h.get_marker()) if hasattr(h, "get_marker") else None))
    return tuple(out)


def _series(ax, label):
    """The reference's line and the FE markers carrying ``label``."""
    lines = [ln for ln in ax.get_lines() if ln.get_label() == label]
    drawn = [ln for ln in lines if ln.get_linestyle() not in ("None", "none")]
    marked = [ln for ln in lines if ln.get_linestyle() in ("None", "none")]
    return drawn, marked


def _through_states(line, x, y):
    """The line's vertices include every state (x_i, y_i)."""
    pts = np.column_stack([line.get_xdata(), line.get_ydata()])
    return all(np.min(np.abs(pts - p).sum(axis=1)) < 1e-12 for p in np.column_stack([x, y]))


def test_fig5_plots_the_stress_resultants_of_path_csv(compare_figures):
    runs, figs = compare_figures
    shooting, fe = runs
    fig = figs["fig5_stress_pressure"]
    assert "(Fig. 5 of Tamadapu" in fig.fem_torus_meta["Title"]
    ax1, ax2 = fig.axes
    for ax, q in ((ax1, "T1"), (ax2, "T2")):
        for where, label in (("0", r"$\theta = 0$"), ("pi", r"$\theta = \pi$")):
            (line,), (marks,) = _series(ax, label)
            # shooting: a smooth line through every state; FE: its states as markers, exactly
            assert _through_states(line, shooting.path["P"], shooting.path[f"{q}_{where}"])
            np.testing.assert_array_equal(marks.get_xdata(), fe.path["P"])
            np.testing.assert_array_equal(marks.get_ydata(), fe.path[f"{q}_{where}"])
    onset = [ln for ln in ax2.get_lines() if ln.get_label().startswith("wrinkling onset")]
    assert onset and onset[0].get_xdata()[0] == pytest.approx(3.0, rel=1e-12)


def test_fig4_theta_pi_curve_is_drawn_over_the_least_margin_band(compare_figures):
    runs, figs = compare_figures
    shooting, fe = runs
    fig = figs["fig4_stretch_domain"]
    (ax,) = fig.axes
    (pi_line,), (pi_marks,) = _series(ax, r"$\theta = \pi$")
    (band,), (band_marks,) = _series(ax, "least-margin point")
    # on the compliant rim the two curves coincide: theta = pi is a thin line on top of a
    # wide translucent band, both visible
    assert pi_line.get_zorder() > band.get_zorder()
    assert band.get_linewidth() >= 2.5 * pi_line.get_linewidth() and band.get_alpha() < 1
    keep = shooting.path["step"] > 0
    assert _through_states(pi_line, shooting.path["l1_pi"][keep], shooting.path["l2_pi"][keep])
    assert _through_states(band, shooting.path["wrinkle_l1"][keep],
                           shooting.path["wrinkle_l2"][keep])
    keep = fe.path["step"] > 0
    np.testing.assert_array_equal(band_marks.get_xdata(), fe.path["wrinkle_l1"][keep])
    assert pi_marks.get_zorder() > band_marks.get_zorder()
    assert pi_marks.get_marker() != band_marks.get_marker()


@pytest.mark.parametrize("stem", ["fig2_pressure_stretch", "fig3_meridian", "fig4_stretch_domain",
                                  "fig5_stress_pressure"])
def test_every_fe_marker_is_in_the_legend(compare_figures, stem):
    from matplotlib.colors import to_hex

    _runs, figs = compare_figures
    fig = figs[stem]
    entries = {style for h in _legend(fig).values() for style in _entry_style(h)}
    markers = {(to_hex(ln.get_color()), str(ln.get_marker())) for ax in fig.axes
               for ln in ax.get_lines() if ln.get_linestyle() == "None" and ln.get_marker() != "."}
    assert markers
    for color, marker in markers:  # the same colour and marker in a legend entry
        assert (color, "None", marker) in entries, (stem, color, marker)


@pytest.mark.parametrize("stem,names", [
    ("fig3_meridian", [r"$\lambda_1$", r"$\lambda_2$", r"$T_1$", r"$T_2$"]),
    ("fig2_pressure_stretch", [r"$\theta = 0$", r"$\theta = \pi$"]),
    ("fig5_stress_pressure", [r"$\theta = 0$", r"$\theta = \pi$"]),
])
def test_no_two_legend_entries_look_alike(compare_figures, stem, names):
    _runs, figs = compare_figures
    legend = _legend(figs[stem])
    styles = [_entry_style(legend[n]) for n in names]
    assert len(set(styles)) == len(styles)
    if stem == "fig3_meridian":  # stretches and resultants differ in colour, line and marker
        for a, b in ((0, 2), (1, 3)):
            (line_a, mark_a), (line_b, mark_b) = styles[a], styles[b]
            assert line_a[0] != line_b[0] and line_a[1] != line_b[1] and mark_a[2] != mark_b[2]
    all_styles = [_entry_style(h) for h in legend.values()]
    assert len(set(all_styles)) == len(all_styles)


def test_states_requested_by_rho0_are_labelled_by_rho0(compare_figures):
    runs, figs = compare_figures
    shooting, fe = runs
    label = r"$\rho(0) = 2.1$"
    titles = [ax.get_title() for ax in figs["fig3_meridian"].axes if ax.get_title()]
    assert titles == ["$P = 1$", label, "$P = 3$", "$P = 4$", "$P = 5$"]
    for stem in ("fig6_cross_sections", "fig8_contact_stress"):
        texts = [t.get_text() for t in figs[stem].legends[0].get_texts()]
        assert label in texts and "$P = 2$" not in texts
    texts = [t.get_text() for t in figs["fig4_stretch_domain"].axes[0].texts]
    assert label in texts and not any(re.fullmatch(r"\$P = 2(\.0*)?\$", t) for t in texts)
    # in the FE's column the matched state is the FE's state at rho(0) = 2.1 (step 10)
    col = figs["fig3_meridian"].axes[1]
    (marks,) = [ln for ln in col.get_lines() if ln.get_linestyle() == "None"
                and ln.get_label() == r"$\lambda_1$"]
    np.testing.assert_array_equal(marks.get_ydata(), fe.state(10)["lam1"])
    assert fe.path_row(10)["rho0"] == pytest.approx(2.1, rel=1e-12)


def test_fig4_domain_closes_along_the_last_saved_meridian(folders):
    (run,) = load_runs(folders["short"])
    assert int(run.path["step"][-1]) == 23 and run.steps[-1] == 20  # the end is not saved
    (ax,) = make_figures([run])["fig4_stretch_domain"].axes
    (patch,) = [p for p in ax.patches if p.get_label() == "stretches along the path"]
    xy = patch.get_path().vertices
    xy = xy[:-1] if np.allclose(xy[0], xy[-1]) else xy  # the closing vertex
    # theta = 0 from the undeformed state to step 20 (drawn as the curve is), the meridian of
    # step 20, the least-margin curve back: nothing of steps 21-23, no chord
    upper = np.column_stack(_dense(run.path["l1_0"][:21], run.path["l2_0"][:21]))
    f = run.state(20)
    meridian = np.column_stack([f["lam1"], f["lam2"]])
    l1, l2 = run.path["wrinkle_l1"][:21], run.path["wrinkle_l2"][:21]
    ok = np.isfinite(l1) & np.isfinite(l2)  # the undeformed state may have no least-margin point
    lower = np.column_stack(_dense(l1[ok], l2[ok]))[::-1]
    np.testing.assert_allclose(xy, np.vstack([upper, meridian, lower]), rtol=0, atol=1e-12)
    assert xy[:, 1].max() == pytest.approx(max(run.path["l2_0"][20], f["lam2"].max()), rel=1e-12)
    # each edge is short: along a curve, not across the domain (the longest chord the drawn
    # curves make is a meridian's step)
    steps = np.hypot(*np.diff(np.vstack([xy, xy[:1]]), axis=0).T)
    assert steps.max() < 0.1


@pytest.mark.parametrize("writer", ["plots", "sweep", "error_vs_time"])
def test_pdfs_embed_truetype_not_type3_fonts(folders, tmp_path, writer):
    if writer == "plots":
        # as plot_folder writes each figure; Fig. 5 (mathtext in its labels and legend)
        fig = make_figures(load_runs(folders["bare"]))["fig5_stress_pressure"]
        written = [save_figure(fig, tmp_path / "fig5.pdf", "pdf")]
    elif writer == "sweep":
        from fem_torus.sweep import plot_map

        rows = [{"rim.k": k, "material.C2": c, "wrinkling_P": 5 + c, "status": "ok"}
                for k in (20, 100, 1000) for c in (0.2, 0.4)]
        plot_map(rows, ["rim.k", "material.C2"], tmp_path / "map.pdf")
        written = [tmp_path / "map.pdf"]
    else:
        from fem_torus.studies.error_vs_time import Run, StudyResult, plot

        study = StudyResult([Run("fe", "P2", 8, 0.1, 1e-3, 10, True),
                             Run("fe", "P2", 16, 0.2, 1e-5, 10, True)], "ref")
        plot(study, tmp_path / "evt.pdf")
        written = [tmp_path / "evt.pdf"]
    assert written
    for path in written:
        data = path.read_bytes()
        assert data.startswith(b"%PDF")
        assert b"/Type3" not in data and b"/FontFile2" in data, path.name  # TrueType embedded


def test_sweep_map_axes_name_the_keys_and_tick_every_value(tmp_path):
    from fem_torus.sweep import plot_map

    rows = [{"rim.k": k, "material.C2": c, "wrinkling_P": 5 + c + k / 1e4, "status": "ok"}
            for k in (20, 100, 1000) for c in (0.2, 0.3, 0.4, 0.5, 0.6)]
    fig = plot_map(rows, ["rim.k", "material.C2"], tmp_path / "map.png")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "rim stiffness $k$" and "rim.k" not in ax.get_xlabel()
    assert "C_2 / C_1" in ax.get_ylabel() and "material.C2" not in ax.get_ylabel()
    assert ax.get_xscale() == "log"
    np.testing.assert_allclose(ax.get_xticks(), [20, 100, 1000])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["20", "100", "1000"]
    assert len(ax.get_xticks(minor=True)) == 0
    np.testing.assert_allclose(ax.get_yticks(), [0.2, 0.3, 0.4, 0.5, 0.6])
    assert [t.get_text() for t in ax.get_yticklabels()] == ["0.2", "0.3", "0.4", "0.5", "0.6"]
    # one key: the values on the x axis, the quantity on y
    fig = plot_map(rows[:5], ["material.C2"], tmp_path / "line.png")
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["0.2", "0.3", "0.4", "0.5",
                                                                    "0.6"]


def test_pressure_volume_plots_the_volume_and_slope_columns(tmp_path):
    # a path with volume and dP_dV columns (the FE's, under pressure control): (a) P against
    # V / V0 through every state, (b) V0 dP/dV at the states
    from fem_torus.cli import main

    out = tmp_path / "run"
    assert main(["solve", "paper-free-C0.3", "--out", str(out), "--set", "fe.elements=16",
                 "--set", "path.P_max=2.0", "--set", "output.at_P=[1.0]", "-q"]) == 0
    (run,) = load_runs(out)
    fig = make_figures([run])["pressure_volume"]
    ax1, ax2 = fig.axes
    V0 = 2 * np.pi**2 * run.r**2
    (line,) = [ln for ln in ax1.get_lines() if np.size(ln.get_xdata()) > 2]
    assert _through_states(line, run.path["volume"] / V0, run.path["P"])
    (slope,) = [ln for ln in ax2.get_lines() if np.size(ln.get_xdata()) > 2]
    ok = np.isfinite(run.path["dP_dV"])
    np.testing.assert_allclose(slope.get_ydata(), run.path["dP_dV"][ok] * V0, rtol=1e-12)
    assert fig.fem_torus_meta["Title"].startswith("paper-free-C0.3: pressure against")


@pytest.mark.slow
def test_figures_of_a_scene_in_units_carry_a_physical_axis(tmp_path):
    # with [units], the pressure axes get a second scale in the scene's display unit: the
    # tube (R = 300 mm, h = 1.5 mm, C1 = 0.2 MPa) has C1 h / R = 1 kPa, so p in kPa equals P
    # (to the factor's rounding, 1e-12)
    from fem_torus.cli import main

    out = tmp_path / "tube"
    assert main(["solve", "tube-kPa-compliant-k20", "--out", str(out), "--set", "fe.elements=32",
                 "--set", 'path.P_max="2 kPa"', "--set", 'output.at_P=["1 kPa"]', "-q"]) == 0
    (run,) = load_runs(out)
    figs = make_figures([run])
    def second(fig):  # the secondary axes (children of the figure's axes)
        return [c for ax in fig.axes for c in ax.child_axes]

    primary = figs["fig2_pressure_stretch"].axes[1]
    (sec,) = [c for c in second(figs["fig2_pressure_stretch"]) if "(kPa)" in c.get_ylabel()]
    # the secondary axis's scale: P times the factor (1 kPa per unit of P)
    forward, inverse = sec._functions
    assert forward(2.0) == pytest.approx(2.0, rel=1e-12) and inverse(3.0) == pytest.approx(3.0, rel=1e-12)
    assert "P = pR" in primary.get_ylabel() or primary.get_ylabel() == ""
    labels = [c.get_xlabel() for c in second(figs["pressure_volume"])]
    assert any("volume $V$ (L)" in lab for lab in labels)
    # without [units] there is none
    (plain,) = load_runs(write_folder(tmp_path / "plain", n_steps=4, onset=False))
    assert second(make_figures([plain])["fig2_pressure_stretch"]) == []
