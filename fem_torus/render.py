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
from pathlib import Path

import numpy as np

from .errors import InputError
from .export import as_record, revolved_mesh, rim_half_height, rim_mesh
from .results import StateRecord, load_states
from .scene import load_scene

log = logging.getLogger(__name__)

__all__ = ["FIELD_TITLES", "offscreen_backend", "select_state", "render_state", "render_folder"]

FIELD_TITLES = {
    "rho": "rho (radius)",
    "eta": "eta (height)",
    "lam1": "lam1 (meridional stretch)",
    "lam2": "lam2 (circumferential stretch)",
    "T1": "T1 (meridional stress resultant)",
    "T2": "T2 (circumferential stress resultant)",
    "sigma_n": "sigma_n (contact stress)",
    "theta": "theta (material angle)",
}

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


def select_state(records: list[StateRecord], step: int | None = None,
                 P: float | None = None) -> StateRecord:
    """Pick a saved state by its step number, or the one with the pressure nearest ``P``.

    With neither, the last saved state. Raises InputError when there is none, or when ``step``
    is not among the saved ones (the message lists them).
    """
    if not records:
        raise InputError("no saved states to choose from (states.npz is empty)")
    if step is not None and P is not None:
        raise InputError("give --state or --P, not both")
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
                 window_size: tuple[int, int] = (1000, 750), cmap: str = "viridis") -> Path:
    """Render one state off-screen to a PNG, coloured by ``field``, with the rim when there is one.

    Parameters
    ----------
    state : StateRecord or solver state
        The state (protocol of :mod:`fem_torus.output`).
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
    rec = as_record(state, scene)
    if field not in rec.fields:
        raise InputError(f"--field: {field!r} is not a field of this state "
                         f"(available: {', '.join(rec.fields)})")
    pv = _import_pyvista()
    n_phi = n_phi or max(scene.output.vtk_n_phi, 96)
    phi_max = 1.5 * math.pi if cutaway else 2 * math.pi
    torus = _grid(pv, revolved_mesh(rec.fields, n_phi, phi_max=phi_max))
    scale = float(np.max(rec.fields["rho"]))

    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    plotter.set_background("white")
    title = FIELD_TITLES.get(field, field)
    font = max(8, round(window_size[1] / 45))  # text in proportion to the picture
    plotter.add_mesh(torus, scalars=field, cmap=cmap, smooth_shading=True,
                     scalar_bar_args={"title": title, "color": "black", "vertical": False,
                                      "position_x": 0.25, "position_y": 0.04, "width": 0.5,
                                      "title_font_size": font, "label_font_size": font,
                                      "fmt": "%.3g"})
    if cutaway:  # outline the section at both cut faces
        rho, eta = rec.fields["rho"], rec.fields["eta"]
        rho = np.concatenate([rho, rho[-2::-1]])  # closed section: back along the lower half
        eta = np.concatenate([eta, -eta[-2::-1]])
        for phi in (0.0, phi_max):
            ring = np.column_stack([rho * math.cos(phi), rho * math.sin(phi), eta])
            plotter.add_mesh(pv.lines_from_points(ring), color="black", line_width=3)
    if scene.rim is not None:
        r = scene.torus.r
        rim = _grid(pv, rim_mesh(r, rim_half_height([rec], r), n_phi, phi_max=phi_max))
        plotter.add_mesh(rim, color="#b0b0b0", smooth_shading=True, show_scalar_bar=False)
    plotter.add_text(f"{scene.name}   P = {rec.P:.4g}   (step {rec.step})", font_size=max(6, font // 2),
                     color="black", position="upper_left")
    plotter.camera_position = [(2.6 * scale, -3.4 * scale, 2.4 * scale), (0, 0, 0), (0, 0, 1)]
    plotter.camera.zoom(1.1)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plotter.screenshot(str(out))
    plotter.close()
    log.info("rendered step %d (P = %g), field %s -> %s", rec.step, rec.P, field, out)
    return out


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
        The PNG; default ``<out_dir>/render_<field>_<step>.png``.
    **options
        Passed to :func:`render_state` (``n_phi``, ``cutaway``, ``window_size``, ``cmap``).
    """
    folder = Path(out_dir)
    if not folder.is_dir():
        raise InputError(f"render: no such output folder: {folder}")
    if not (folder / "scene.toml").is_file():
        raise InputError(f"{folder}: no scene.toml (is this an output folder of solve/shoot?)")
    scene = load_scene(folder / "scene.toml")
    rec = select_state(load_states(folder), step=step, P=P)
    target = Path(out) if out is not None else folder / f"render_{field}_{rec.step:05d}.png"
    return render_state(rec, scene, field, target, **options)
