"""Off-screen pictures of a deformed torus on its rim, coloured by a field (pyvista).

The 3-D counterpart of the paper's deformed cross-sections: the revolved torus of
:func:`fem_torus.export.revolved_mesh`, cut open over a quarter turn so that the section shows,
with the meridian outlined at the cut faces and the rim drawn as a grey cylinder.

pyvista is an optional dependency (``pip install fem-torus[view]``) and is imported only when
a picture is made. Without a display, VTK renders through EGL (or OSMesa); see
:func:`offscreen_backend`.

Examples
--------
>>> from fem_torus.render import render_folder           # doctest: +SKIP
>>> render_folder("paper-compliant-k20-C0.3", field="T1", P=4.0)  # doctest: +SKIP
"""

from __future__ import annotations

import ctypes.util
import glob
import logging
import math
import os
import zipfile
from pathlib import Path

import numpy as np

from .errors import InputError
from .results import STATES, STATES_PART, UNREADABLE, PathState, read_folder, read_npz_records

log = logging.getLogger(__name__)

__all__ = ["FIELD_TITLES", "FIELDS", "point_fields", "offscreen_backend", "select_state",
           "render_state", "render_folder", "scalar_bar_args", "colour_bar_title",
           "COLOUR_BAR_BOX", "DPI"]

FIELD_TITLES = {
    "rho": "rho (radius, per R)",
    "eta": "eta (height, per R)",
    "lam1": "lam1 (meridional stretch)",
    "lam2": "lam2 (circumferential stretch)",
    "T1": "T1 (meridional stress resultant, per C1 h)",
    "T2": "T2 (circumferential stress resultant, per C1 h)",
    "sigma_n": "sigma_n (contact stress, per C1 h / R)",
    "theta": "theta (material angle, rad)",
    "wrinkle": "tension-field code (0 taut, 1, 2 wrinkled, 3 slack)",
    "wrinkle_margin": "margin to the zero-stress boundary (log-stretch)",
}
#: the fields every saved state of either solver can be coloured by (on the meridian points)
FIELDS = tuple(FIELD_TITLES)
#: resolution written into the PNG (the picture is ``window_size`` pixels)
DPI = 300

INSTALL_HINT = ("off-screen rendering needs an EGL or OSMesa library: on Debian/Ubuntu "
                "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri (or libosmesa6)")


def offscreen_backend() -> str:
    """Choose VTK's off-screen window before the first render and return its class name.

    With a display (``DISPLAY`` or ``WAYLAND_DISPLAY``), or when ``VTK_DEFAULT_OPENGL_WINDOW``
    is already set, VTK's own choice is kept. Otherwise EGL is chosen when an EGL vendor
    library is present (Mesa's software rasteriser is enough), else OSMesa.

    Raises
    ------
    InputError
        With no display and neither EGL nor OSMesa: VTK would crash when the first window
        opens, so say what to install instead.
    """
    chosen = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW")
    if chosen:
        return chosen
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return "default"
    egl_vendor = (ctypes.util.find_library("EGL_mesa") or ctypes.util.find_library("EGL_nvidia")
                  or glob.glob("/usr/share/glvnd/egl_vendor.d/*.json"))
    if ctypes.util.find_library("EGL") and egl_vendor:
        chosen = "vtkEGLRenderWindow"
    elif ctypes.util.find_library("OSMesa"):
        chosen = "vtkOSOpenGLRenderWindow"
    else:
        raise InputError(INSTALL_HINT)
    os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = chosen
    log.debug("no display: VTK renders with %s", chosen)
    return chosen


def _import_pyvista():
    try:
        import pyvista
    except ImportError:
        raise InputError("render needs pyvista: pip install fem-torus[view]") from None
    offscreen_backend()
    return pyvista


def select_state(records: list[PathState], step: int | None = None,
                 P: float | None = None) -> PathState:
    """Pick a saved state by its step number, or the one with the pressure nearest ``P``.

    With neither, the last saved state. Raises InputError when there is none, when ``step``
    is not among the saved ones (the message lists them) or when ``P`` is not a finite
    number (NaN would pick an arbitrary state). Why a folder has no saved states is
    :func:`render_folder`'s to say.
    """
    if step is not None and P is not None:
        raise InputError("give --state or --P, not both")
    if P is not None and not math.isfinite(P):
        raise InputError(f"--P: must be a finite number >= 0 (got {P!r})")
    if not records:
        raise InputError("no saved states to choose from")
    if step is not None:
        for rec in records:
            if rec.step == step:
                return rec
        saved = ", ".join(str(r.step) for r in records)
        raise InputError(f"--state: step {step} is not a saved state (saved steps: {saved})")
    if P is not None:
        rec = min(records, key=lambda r: abs(r.P - P))
        if abs(rec.P - P) > 1e-9 * max(1.0, abs(P)):
            log.warning("no saved state at P = %g: showing the nearest, P = %.6g (step %d)",
                        P, rec.P, rec.step)
        return rec
    return records[-1]


def point_fields(fields: dict) -> list[str]:
    """The fields of a state that a picture can be coloured by: numeric, on the meridian points.

    Fields at the quadrature points (``*_q``) or per element (``*_e``) of an FE state are not
    among them (they are not point data of the surface).
    """
    n = len(fields["rho"])
    return [k for k, v in fields.items()
            if np.ndim(v) == 1 and len(v) == n and np.issubdtype(np.asarray(v).dtype, np.number)]


def check_field(field: str, fields: dict | None = None) -> None:
    """Raise InputError (one line: the allowed fields) when ``field`` cannot colour a picture."""
    allowed = point_fields(fields) if fields is not None else list(FIELDS)
    if field not in allowed:
        raise InputError(f"--field: {field!r} is not a field on the meridian points (choose from "
                         f"{', '.join(allowed)})")


def _colour_range(values: np.ndarray) -> tuple[float, float]:
    """The colour bar's range: round-off around zero (a -8e-16 minimum) shown as 0."""
    lo, hi = float(np.min(values)), float(np.max(values))
    size = max(abs(lo), abs(hi), 1e-300)
    if abs(lo) <= 1e-9 * size:
        lo = 0.0
    if abs(hi) <= 1e-9 * size:
        hi = 0.0
    if hi <= lo:
        hi = lo + max(1e-12, 1e-9 * size)
    return lo, hi


#: the colour bar's box in viewport coordinates (x, y of its lower left corner, width, height):
#: the bar and its tick labels (VTK fits the labels into the box, above the bar)
COLOUR_BAR_BOX = (0.2, 0.02, 0.6, 0.075)
#: the gap between the box and the colour bar's title above it (viewport height)
TITLE_GAP = 0.012


def scalar_bar_args(title: str, font: int) -> dict:
    """pyvista's ``scalar_bar_args`` of a picture: a horizontal bar in :data:`COLOUR_BAR_BOX`."""
    x, y, width, height = COLOUR_BAR_BOX
    return {"title": title, "color": "black", "vertical": False, "position_x": x,
            "position_y": y, "width": width, "height": height, "title_font_size": font,
            "label_font_size": font, "n_labels": 5, "fmt": "%.3g"}


def colour_bar_title(plotter, title: str, font: int):
    """Put the colour bar's title above its box, clear of the tick labels.

    VTK draws a horizontal bar's title on the side of its tick labels and, with a title as
    long as ``"T2 (circumferential stress resultant, per C1 h)"``, across them; so the bar
    keeps no title of its own and the title is a text of ``font`` points, centred
    :data:`TITLE_GAP` above :data:`COLOUR_BAR_BOX`. Returns the text actor.
    """
    bar = plotter.scalar_bars[title]
    bar.SetTitle("")
    x, y, width, height = COLOUR_BAR_BOX
    text = plotter.add_text(title, position=(x + width / 2, y + height + TITLE_GAP),
                            viewport=True, font_size=font, color="black")
    prop = text.GetTextProperty()
    prop.SetJustificationToCentered()
    prop.SetVerticalJustificationToBottom()
    prop.SetFontSize(font)  # add_text scales its font_size; the bar's labels are in this size
    return text


def _grid(pv, mesh):
    """A pyvista grid from a meshio mesh of one cell block (quads or lines)."""
    block = mesh.cells[0]
    cells = np.asarray(block.data)
    vtk_type = {"quad": pv.CellType.QUAD, "line": pv.CellType.LINE}[block.type]
    conn = np.hstack([np.full((len(cells), 1), cells.shape[1]), cells]).ravel()
    grid = pv.UnstructuredGrid(conn, np.full(len(cells), vtk_type, dtype=np.uint8), mesh.points)
    for name, values in mesh.point_data.items():
        grid.point_data[name] = values
    return grid


def render_state(state, scene, field: str = "T1", out: str | Path = "render.png", *,
                 n_phi: int | None = None, cutaway: bool = True,
                 window_size: tuple[int, int] = (1600, 1200), cmap: str = "viridis") -> Path:
    """Render one state off-screen to a PNG, coloured by ``field``, with the rim when there is one.

    Parameters
    ----------
    state : PathState
        The state (:mod:`fem_torus.results`), with its fields.
    scene : Scene
        Its scene (sectional radius, rim, name, ``output.vtk_n_phi``).
    field : str
        A key of ``state.fields()`` (T1, T2, lam1, lam2, sigma_n, rho, eta, ...).
    out : path-like
        The PNG to write.
    n_phi : int, optional
        Circumferential divisions of the full turn; default ``max(scene.output.vtk_n_phi, 96)``
        (a picture wants a smooth silhouette).
    cutaway : bool
        Leave a quarter turn open to show the cross-section.
    window_size : (int, int)
        Image size in pixels.
    cmap : str
        Matplotlib colour map name.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    InputError
        Unknown field, pyvista missing, or no off-screen OpenGL.
    """
    rec = state
    fields = rec.fields()
    check_field(field, fields)
    pv = _import_pyvista()
    n_phi = n_phi or max(scene.output.vtk_n_phi, 96)
    phi_max = 1.5 * math.pi if cutaway else 2 * math.pi
    from .export import revolved_mesh, rim_half_height, rim_mesh  # meshio, on first use

    torus = _grid(pv, revolved_mesh(fields, n_phi, phi_max=phi_max))
    scale = float(np.max(fields["rho"]))

    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    plotter.set_background("white")
    title = FIELD_TITLES.get(field, field)
    font = max(8, round(window_size[1] / 45))  # text in proportion to the picture
    plotter.add_mesh(torus, scalars=field, cmap=cmap, smooth_shading=True,
                     clim=_colour_range(np.asarray(fields[field], dtype=float)),
                     scalar_bar_args=scalar_bar_args(title, font))
    colour_bar_title(plotter, title, font)
    if cutaway:  # outline the section at both cut faces
        rho, eta = fields["rho"], fields["eta"]
        rho = np.concatenate([rho, rho[-2::-1]])  # closed section: back along the lower half
        eta = np.concatenate([eta, -eta[-2::-1]])
        for phi in (0.0, phi_max):
            ring = np.column_stack([rho * math.cos(phi), rho * math.sin(phi), eta])
            plotter.add_mesh(pv.lines_from_points(ring), color="black", line_width=3)
    if scene.rim is not None:
        r = scene.torus.r
        a = scene.rim_radius
        rim = _grid(pv, rim_mesh(r, rim_half_height([rec], r, a), n_phi, phi_max=phi_max,
                                 radius=a))
        plotter.add_mesh(rim, color="#b0b0b0", smooth_shading=True, show_scalar_bar=False)
    plotter.add_text(f"P = {rec.P:.4g}", font_size=max(8, round(0.7 * font)), color="black",
                     position="upper_left")
    plotter.camera_position = [(2.6 * scale, -3.4 * scale, 2.4 * scale), (0, 0, 0), (0, 0, 1)]
    plotter.camera.zoom(1.3)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    image = plotter.screenshot(None, return_img=True)
    plotter.close()
    _save_png(image, out, {"Title": f"{scene.name}: {title}, P = {rec.P:.6g} (step {rec.step})",
                           "Software": "fem-torus render"})
    log.info("rendered step %d (P = %g), field %s -> %s", rec.step, rec.P, field, out)
    return out


def _save_png(image: np.ndarray, out: Path, text: dict) -> None:
    """The picture as a PNG of :data:`DPI` dots per inch with ``text`` as its metadata."""
    from PIL import Image, PngImagePlugin

    info = PngImagePlugin.PngInfo()
    for key, value in text.items():
        info.add_text(key, value)
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(out, format="png", dpi=(DPI, DPI),
                                                              pnginfo=info)


def _check_states_file(folder: Path) -> None:
    """Refuse a folder whose saved states cannot be read, saying why (a missing or damaged
    ``states.npz``); a run that is still going or was killed has its records in
    ``states.part`` (:func:`fem_torus.results.read_state_records` reads both)."""
    npz, part = folder / STATES, folder / STATES_PART
    if part.is_file():
        return
    if not npz.is_file():
        raise InputError(f"render: {folder} has no {STATES} (no saved states; is it an output "
                         "folder of solve / shoot?)")
    try:
        read_npz_records(npz)
    except UNREADABLE as exc:
        why = (f"{type(exc).__name__}: {exc}" if zipfile.is_zipfile(npz)
               else "not a zip (.npz) archive")
        raise InputError(f"render: {npz} is unreadable, damaged or not a states file ({why}); "
                         "trace the path again to write it") from None


def render_folder(out_dir: str | Path, field: str = "T1", *, step: int | None = None,
                  P: float | None = None, out: str | Path | None = None,
                  **options) -> Path:
    """Render a saved state of an output folder (``states.npz``, ``path.csv``, ``scene.toml``).

    Parameters
    ----------
    out_dir : path-like
        A folder written by ``fem-torus solve`` / ``shoot``.
    field : str
        Field to colour by.
    step, P : optional
        Which state: by step number, or the saved one with the nearest pressure; default the
        last saved state.
    out : path-like, optional
        The PNG; default ``<out_dir>/render_<field>_<step>.png`` (step with five digits).
    **options
        Passed to :func:`render_state` (``n_phi``, ``cutaway``, ``window_size``, ``cmap``).

    A ``compare`` folder (with ``fe/`` and ``shooting/``) renders its FE result.
    """
    folder = Path(out_dir)
    if not folder.is_dir():
        raise InputError(f"render: no such output folder: {folder}")
    if not (folder / "path.csv").is_file() and (folder / "fe" / "path.csv").is_file():
        log.info("%s is a compare folder: rendering its FE result (%s)", folder, folder / "fe")
        folder = folder / "fe"
    _check_states_file(folder)
    saved = read_folder(folder)
    scene = saved.scene
    records = saved.saved_states()
    if not records:
        raise InputError(f"render: {folder} has no saved states ({STATES} holds none)")
    rec = select_state(records, step=step, P=P)
    target = Path(out) if out is not None else folder / f"render_{field}_{rec.step:05d}.png"
    return render_state(rec, scene, field, target, **options)
