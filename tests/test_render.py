"""``fem-torus render``: an off-screen PNG of a saved state, coloured by a field, with the rim."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from test_export import compliant_scene, fake_path, solved_runs, write_fake_folder  # noqa: F401

from fem_torus.cli import main
from fem_torus.errors import InputError
from fem_torus.render import render_folder, render_state, select_state
from fem_torus.results import read_folder

SIZE = (360, 270)  # small pictures: a render takes well under a second


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    write_fake_folder(out, compliant_scene(), fake_path(requested=(2, 4, 6)))
    return out


def _image(path) -> np.ndarray:
    import matplotlib.image

    img = matplotlib.image.imread(path)
    return np.asarray(img[..., :3] * 255, dtype=np.uint8)


def _not_background(img: np.ndarray) -> np.ndarray:
    return np.any(img != 255, axis=-1)  # the background is white


def test_render_makes_a_coloured_picture(run_dir, tmp_path):
    pytest.importorskip("pyvista")
    out = render_folder(run_dir, "T1", step=6, out=tmp_path / "T1.png", window_size=SIZE)
    img = _image(out)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    # the torus fills about a third of the frame in this view; a blank or failed render is
    # uniform (0 %), a few text pixels are far below 10 %
    drawn = _not_background(img)
    assert drawn.mean() > 0.10
    # coloured by a field: viridis is saturated (a grey, unmapped body has r = g = b) and
    # both of its ends appear, the field spanning the colour range (measured: 72 % saturated,
    # 1.6 % purple, 9 % yellow pixels)
    rgb = img.astype(int)
    saturated = (rgb.max(axis=-1) - rgb.min(axis=-1) > 60) & drawn
    assert saturated.sum() > 0.4 * drawn.sum()
    purple = (rgb[..., 2] - rgb[..., 1] > 40) & drawn
    yellow = (rgb[..., 0] > 150) & (rgb[..., 1] > 150) & (rgb[..., 2] < 100)
    assert purple.mean() > 0.005 and yellow.mean() > 0.005


def test_the_field_decides_the_colours(run_dir, tmp_path):
    pytest.importorskip("pyvista")
    a = _image(render_folder(run_dir, "T1", step=6, out=tmp_path / "a.png", window_size=SIZE))
    b = _image(render_folder(run_dir, "rho", step=6, out=tmp_path / "b.png", window_size=SIZE))
    # same geometry, other colouring: most body pixels change (the silhouette does not)
    body = _not_background(a) & _not_background(b)
    changed = np.any(np.abs(a.astype(int) - b.astype(int)) > 30, axis=-1) & body
    assert changed.sum() > 0.3 * body.sum()


def test_render_command(run_dir, tmp_path, capsys):
    pytest.importorskip("pyvista")
    png = tmp_path / "cli.png"
    assert main(["render", str(run_dir), "--P", "2.3", "--field", "sigma_n",
                 "--out", str(png)]) == 0
    # a picture of the torus at the default size, not an empty frame (the torus fills about
    # a third of the frame in the default view; text alone is far below 10 %)
    assert _not_background(_image(png)).mean() > 0.10
    assert str(png) in capsys.readouterr().out
    assert main(["render", str(run_dir), "--field", "nope"]) == 2
    err = capsys.readouterr().err
    assert "--field" in err and "T1" in err and "wrinkle" in err and len(err.splitlines()) == 1
    assert main(["render", str(run_dir), "--state", "3"]) == 2
    assert "saved steps: 2, 4, 6" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "missing")]) == 2


def test_select_state(run_dir):
    records = read_folder(run_dir).saved_states()
    assert select_state(records).step == 6  # the last saved one
    assert select_state(records, step=4).step == 4
    assert select_state(records, P=2.0).step == 4  # P(4) = 16/7 is the nearest saved pressure
    with pytest.raises(InputError, match="not both"):
        select_state(records, step=4, P=2.0)
    with pytest.raises(InputError, match="no saved states"):
        select_state([])


def test_without_pyvista_render_says_what_to_install(run_dir, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pyvista", None)  # import pyvista now raises ImportError
    state = fake_path()[3]
    with pytest.raises(InputError, match=r"pip install fem-torus\[view\]"):
        render_state(state, compliant_scene(), "T1", tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("command", [pytest.param("shoot", marks=pytest.mark.slow), "solve"])
def test_render_a_real_state(solved_runs, command, tmp_path):  # noqa: F811 - the fixture
    pytest.importorskip("pyvista")
    out = render_folder(solved_runs[command], "T2", P=3.0, out=tmp_path / "real.png",
                        window_size=SIZE)
    img = _image(out)
    drawn = _not_background(img)
    rgb = img.astype(int)
    saturated = (rgb.max(axis=-1) - rgb.min(axis=-1) > 60) & drawn
    # as for the synthetic state: a body filling > 10 % of the frame, mostly colour-mapped
    assert drawn.mean() > 0.10 and saturated.sum() > 0.4 * drawn.sum()


@pytest.mark.parametrize("size", [SIZE, (1600, 1200)])
def test_the_colour_bar_title_sits_above_its_tick_labels(run_dir, tmp_path, monkeypatch, size):
    # the title is a text of its own above the bar's box (VTK fits the tick labels into the
    # box, on the title's side of a horizontal bar, where a long title ran across them)
    pytest.importorskip("pyvista")
    import fem_torus.render as render
    from fem_torus.render import COLOUR_BAR_BOX, FIELD_TITLES

    seen = {}
    original = render.colour_bar_title

    def recording(plotter, title, font):
        text = original(plotter, title, font)
        real_screenshot = plotter.screenshot

        def screenshot(*args, **kwargs):  # measure once the picture is laid out
            image = real_screenshot(*args, **kwargs)
            bbox = [0.0] * 4  # about the text's anchor, in pixels
            text.GetBoundingBox(plotter.renderer, bbox)
            ax, ay = text.GetPositionCoordinate().GetComputedDisplayValue(plotter.renderer)
            bbox = [ax + bbox[0], ax + bbox[1], ay + bbox[2], ay + bbox[3]]
            seen.update(title=title, bar_title=plotter.scalar_bars[title].GetTitle(), bbox=bbox,
                        bar=plotter.scalar_bars[title])
            return image

        plotter.screenshot = screenshot
        return text

    monkeypatch.setattr(render, "colour_bar_title", recording)
    render_folder(run_dir, "T2", step=6, out=tmp_path / "bar.png", window_size=size)
    assert seen["title"] == FIELD_TITLES["T2"] and seen["bar_title"] == ""
    x, y, width, height = COLOUR_BAR_BOX
    bar = seen["bar"]
    assert bar.GetPosition() == pytest.approx((x, y)) and bar.GetPosition2() == pytest.approx(
        (width, height))
    xmin, xmax, ymin, ymax = seen["bbox"]
    assert ymin >= (y + height) * size[1] - 0.5  # wholly above the bar and its labels
    assert ymax <= 0.25 * size[1]  # and still at the bottom of the picture
    assert xmin >= 0 and xmax <= size[0]  # not cut off
