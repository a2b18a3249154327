"""VTK export of deformed shapes: meridian polylines, revolved tori, the rim and a path series.

Everything here is built on the state protocol of :mod:`fem_torus.results` (``step``, ``P``,
``requested``, ``row()``, ``fields()``), so it works for either solver, from a result in memory
(:func:`write_path_vtk`) or from an output folder's files (:func:`export_folder_vtk`). Only
meshio is needed; pyvista is not imported.

Coordinates: the axis of revolution is the z axis; a meridian point (rho, eta) at azimuth phi is
``(rho cos phi, rho sin phi, eta)``. The files written into ``<out>/vtk/`` are

* ``meridian_SSSSS.vtu`` -- the state's meridian (upper half, theta in [0, pi]) as a polyline in
  the plane y = 0, with every 1-D field of the state as point data;
* ``torus_SSSSS.vtu`` -- the whole deformed torus (upper meridian mirrored about eta = 0 and
  revolved with ``output.vtk_n_phi`` divisions) as a closed surface of planar quads with the same
  point data;
* ``rim.vtu`` -- the rim cylinder of radius a (``rim.radius``, 1 - r by default; only when
  the scene has a rim);
* ``torus.pvd`` and ``meridian.pvd`` -- the path as ParaView collections, one frame per
  requested state (``output.vtk_frames = "requested"``) or per state (``"steps"``), with the
  pressure P as the time value.

``SSSSS`` is the state's step number.

Point data besides the state's fields: ``displacement`` (3 components, the deformed minus the
undeformed position: on the meridian (rho - (1 + r cos theta), 0, eta - r sin theta), on the
torus the same revolved, for ParaView's Warp By Vector), ``lambda3`` (the wall-thickness
stretch), ``sigma1`` and ``sigma2`` (true stresses per S, :func:`fem_torus.units.stress_fields`).
With a ``[units]`` table also ``sigma1_<unit>``, ``sigma2_<unit>`` (the stress unit),
``thickness_<unit>`` (lambda3 h) and ``displacement_<unit>`` (the length unit): the unit is
in the array's name. Coordinates stay in R.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np

from .errors import InputError
from .results import PathState, field_array, read_folder
from .units import stress_fields, unit_system

log = logging.getLogger(__name__)

__all__ = [
    "VTKFiles",
    "meridian_mesh",
    "revolved_mesh",
    "rim_mesh",
    "rim_half_height",
    "enclosed_volume",
    "write_state_vtk",
    "vtk_fields",
    "write_pvd",
    "read_pvd",
    "write_path_vtk",
    "export_folder_vtk",
]

VTK_DIR = "vtk"


@dataclass
class VTKFiles:
    """What :func:`write_path_vtk` and :func:`export_folder_vtk` wrote.

    Attributes
    ----------
    folder : Path
        ``<out_dir>/vtk``.
    torus_pvd, meridian_pvd : Path
        The two collections.
    rim : Path or None
        ``rim.vtu``, None without a rim.
    steps, times : list
        Step number and time value of each frame, in path order.
    time_kind : {"P", "step"}
        What the time value is: the pressure, or the step number when the frames' pressures
        do not increase (ParaView orders a series by its time values).
    """

    folder: Path
    torus_pvd: Path
    meridian_pvd: Path
    rim: Path | None
    steps: list[int]
    times: list[float]
    time_kind: str  # "P" or "step"


# --------------------------------------------------------------------------------------------
# meshes
# --------------------------------------------------------------------------------------------


def _point_fields(fields: dict[str, np.ndarray]) -> tuple[int, dict[str, np.ndarray]]:
    """The fields that can be point data: numeric, 1-D, as long as ``rho``."""
    for name in ("rho", "eta"):
        if name not in fields:
            raise KeyError(f"state fields lack {name!r} (have {sorted(fields)})")
    n = len(fields["rho"])
    keep = {}
    for name, values in fields.items():
        arr = np.asarray(values)
        if arr.ndim == 1 and arr.shape[0] == n and np.issubdtype(arr.dtype, np.number):
            keep[name] = field_array(arr)
        else:
            log.debug("field %r (shape %s) is not point data of %d points", name, arr.shape, n)
    if n < 2:
        raise ValueError(f"a meridian needs at least 2 points (got {n})")
    if "theta" in keep and np.any(np.diff(keep["theta"]) <= 0):
        raise ValueError("state field theta must increase strictly along the meridian")
    return n, keep


def _azimuths(n_phi: int, phi_max: float) -> tuple[np.ndarray, int]:
    """Ring angles and divisions: ``n_phi`` rings of a full turn (the last joins the first), or
    ``n + 1`` rings bounding the ``n = ceil(n_phi phi_max / 2 pi)`` divisions of a wedge."""
    if phi_max >= 2 * math.pi * (1 - 1e-12):
        return np.arange(n_phi) * (2 * math.pi / n_phi), n_phi
    n_div = max(1, math.ceil(n_phi * phi_max / (2 * math.pi)))
    return np.arange(n_div + 1) * (phi_max / n_div), n_div


def _undeformed(theta: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """The undeformed meridian rho0 = 1 + r cos theta, eta0 = r sin theta at material angles
    theta (in [0, 2 pi): the lower half too)."""
    return 1.0 + r * np.cos(theta), r * np.sin(theta)


def meridian_mesh(fields: dict[str, np.ndarray], r: float | None = None) -> meshio.Mesh:
    """The meridian (upper half) as a polyline in the plane y = 0, fields as point data.

    Parameters
    ----------
    fields : dict of str to ndarray
        A state's ``fields()``; at least ``rho`` and ``eta``. Every numeric 1-D array as long as
        ``rho`` becomes point data.
    r : float, optional
        The sectional radius: with it (and ``theta``) the point data ``displacement``, the
        deformed minus the undeformed position, (rho - rho0, 0, eta - eta0) with
        rho0 = 1 + r cos theta, eta0 = r sin theta.

    Returns
    -------
    meshio.Mesh
        ``n`` points ``(rho, 0, eta)`` and ``n - 1`` ``line`` cells.
    """
    n, data = _point_fields(fields)
    points = np.column_stack([data["rho"], np.zeros(n), data["eta"]])
    lines = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    point_data = dict(data)
    if r is not None and "theta" in data:
        rho0, eta0 = _undeformed(data["theta"], r)
        point_data["displacement"] = points - np.column_stack([rho0, np.zeros(n), eta0])
    return meshio.Mesh(points, [("line", lines)], point_data=point_data)


def revolved_mesh(fields: dict[str, np.ndarray], n_phi: int = 64,
                  phi_max: float = 2 * math.pi, r: float | None = None) -> meshio.Mesh:
    """The whole deformed torus: the meridian mirrored about eta = 0 and revolved about z.

    Parameters
    ----------
    fields : dict of str to ndarray
        A state's ``fields()`` on the upper meridian, theta from 0 (outer equator) to pi
        (inner equator); at least ``rho`` and ``eta``.
    n_phi : int
        Circumferential divisions of the full turn (>= 3).
    phi_max : float
        Azimuth covered, in (0, 2 pi]. Less than 2 pi gives an open cut-away wedge (for views
        of the cross-section); 2 pi gives a closed surface.
    r : float, optional
        The sectional radius: with it (and ``theta``) the point data ``displacement``, the
        deformed minus the undeformed position of each point,
        ((rho - rho0) cos phi, (rho - rho0) sin phi, eta - eta0), rho0 = 1 + r cos theta,
        eta0 = r sin theta, theta continued as 2 pi - theta on the lower half.

    Returns
    -------
    meshio.Mesh
        Planar ``quad`` cells with outward normals (for the closed surface). Point data: every
        field of the meridian, mirrored evenly onto the lower half, except ``eta`` (odd: the
        height of the point) and ``theta`` (continued as 2 pi - theta around the section).

    Notes
    -----
    The closed section has the ``n`` upper points and, mirrored, the ``n - 2`` interior ones
    (the equator points lie on the plane of symmetry), so ``2 n - 2`` points per ring. A quad
    joins two neighbouring section points on two neighbouring rings; its corners lie on two
    parallel horizontal chords, so it is a planar trapezoid. Every horizontal slice of the
    closed surface is then the annulus between two regular ``n_phi``-gons inscribed in the
    circles of the polygonal meridian, and its enclosed volume is exactly

        V_h = n_phi sin(2 pi / n_phi) / (2 pi) * sum_i pi (eta_{i+1} - eta_i)
              (rho_i^2 + rho_i rho_{i+1} + rho_{i+1}^2) / 3

    (the sum running around the closed section), which tends to the smooth
    V = 2 pi int_0^pi rho^2 eta' dtheta as O(n_phi^-2) + O(h^2).
    """
    if n_phi < 3:
        raise ValueError(f"n_phi must be >= 3 (got {n_phi})")
    if not 0 < phi_max <= 2 * math.pi:
        raise ValueError(f"phi_max must be in (0, 2 pi] (got {phi_max})")
    n, data = _point_fields(fields)
    rho_top, eta_top = data["rho"], data["eta"]
    scale = max(float(np.max(np.abs(rho_top))), 1e-300)
    if abs(eta_top[0]) > 1e-8 * scale or abs(eta_top[-1]) > 1e-8 * scale:
        log.warning("meridian ends are off the plane of symmetry (eta = %g, %g): the mirrored "
                    "section gets a step there", eta_top[0], eta_top[-1])
    lower = np.arange(n - 2, 0, -1)  # interior points, from the inner equator back to the outer
    section = {}
    for name, values in data.items():
        if name == "eta":
            section[name] = np.concatenate([values, -values[lower]])
        elif name == "theta":
            section[name] = np.concatenate([values, 2 * math.pi - values[lower]])
        else:
            section[name] = np.concatenate([values, values[lower]])
    m = len(section["rho"])

    phi, n_div = _azimuths(n_phi, phi_max)
    n_rings = len(phi)
    rho, eta = section["rho"], section["eta"]
    points = np.column_stack([
        np.outer(np.cos(phi), rho).ravel(),
        np.outer(np.sin(phi), rho).ravel(),
        np.tile(eta, n_rings),
    ])

    i = np.arange(m)
    i2 = (i + 1) % m
    j = np.arange(n_div)
    j2 = (j + 1) % n_rings
    # corner order (i, j) -> (i, j+1) -> (i+1, j+1) -> (i+1, j): normal t_phi x t_theta, which
    # points outwards because the section runs counter-clockwise in the (rho, eta) plane
    quads = np.stack([
        j[:, None] * m + i[None, :],
        j2[:, None] * m + i[None, :],
        j2[:, None] * m + i2[None, :],
        j[:, None] * m + i2[None, :],
    ], axis=-1).reshape(-1, 4)
    point_data = {name: np.tile(values, n_rings) for name, values in section.items()}
    if r is not None and "theta" in section:
        rho0, eta0 = _undeformed(section["theta"], r)
        undeformed = np.column_stack([
            np.outer(np.cos(phi), rho0).ravel(),
            np.outer(np.sin(phi), rho0).ravel(),
            np.tile(eta0, n_rings),
        ])
        point_data["displacement"] = points - undeformed
    return meshio.Mesh(points, [("quad", quads)], point_data=point_data)


def rim_half_height(states, r: float, radius: float | None = None) -> float:
    """Half the axial width of the rim drawn with the given states.

    The rim reaches a quarter beyond the highest contact point of any of the states (points
    with sigma_n > 0 or rho <= a), and at least r / 2, so that a point contact still shows a
    band of rim.

    Parameters
    ----------
    states : iterable of PathState
    r : float
        Sectional radius.
    radius : float, optional
        The rim radius a (``rim.radius``; default 1 - r).
    """
    a = 1.0 - r if radius is None else radius
    eta_c = 0.0
    for state in states:
        fields = state.fields()
        touching = fields["rho"] <= a * (1 + 1e-9)
        if "sigma_n" in fields:
            touching |= fields["sigma_n"] > 0
        if np.any(touching):
            eta_c = max(eta_c, float(np.max(np.abs(fields["eta"][touching]))))
    return max(1.25 * eta_c, 0.5 * r)


def rim_mesh(r: float, half_height: float, n_phi: int = 64, n_z: int = 4,
             phi_max: float = 2 * math.pi, radius: float | None = None) -> meshio.Mesh:
    """The rim: an open cylinder of radius a about the z axis, |z| <= half_height.

    Parameters
    ----------
    r : float
        Sectional radius of the torus; the rim radius a is 1 - r unless ``radius`` is given.
    half_height : float
        Half the axial width.
    n_phi, n_z : int
        Circumferential and axial divisions.
    phi_max : float
        Azimuth covered (2 pi: the full cylinder).
    radius : float, optional
        The rim radius a (``rim.radius``).

    Returns
    -------
    meshio.Mesh
        ``quad`` cells with normals pointing away from the axis; point data ``z``.
    """
    radius = 1.0 - r if radius is None else float(radius)
    phi, n_div = _azimuths(n_phi, phi_max)
    n_rings = len(phi)
    z = np.linspace(-half_height, half_height, n_z + 1)
    m = len(z)
    points = np.column_stack([
        np.repeat(radius * np.cos(phi), m),
        np.repeat(radius * np.sin(phi), m),
        np.tile(z, n_rings),
    ])
    i = np.arange(m - 1)
    j = np.arange(n_div)
    j2 = (j + 1) % n_rings
    quads = np.stack([
        j[:, None] * m + i[None, :],
        j2[:, None] * m + i[None, :],
        j2[:, None] * m + i[None, :] + 1,
        j[:, None] * m + i[None, :] + 1,
    ], axis=-1).reshape(-1, 4)
    return meshio.Mesh(points, [("quad", quads)], point_data={"z": points[:, 2].copy()})


def enclosed_volume(mesh: meshio.Mesh) -> float:
    """Volume enclosed by a closed, outward-oriented polygonal surface (divergence theorem).

    Notes
    -----
    V = (1/3) oint x . n dA; for each polygon, fan-triangulated from its first corner, every
    triangle (a, b, c) adds a . (b x c) / 6.
    """
    total = 0.0
    pts = np.asarray(mesh.points, dtype=float)
    for block in mesh.cells:
        cells = np.asarray(block.data)
        if cells.ndim != 2 or cells.shape[1] < 3:
            continue
        a = pts[cells[:, 0]]
        for k in range(1, cells.shape[1] - 1):
            b, c = pts[cells[:, k]], pts[cells[:, k + 1]]
            total += float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6.0
    return total


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def vtk_fields(fields: dict[str, np.ndarray], scene=None) -> dict[str, np.ndarray]:
    """A state's fields with the derived point arrays of the VTK files.

    ``lambda3``, ``sigma1``, ``sigma2`` (:func:`fem_torus.units.stress_fields`, per S) when the
    state has ``lam1``, ``lam2``, ``T1``, ``T2``; with the scene's ``[units]`` also
    ``sigma1_<unit>``, ``sigma2_<unit>`` = sigma S and ``thickness_<unit>`` = lambda3 h.
    """
    out = dict(fields)
    if not all(k in fields for k in ("lam1", "lam2", "T1", "T2")):
        return out
    derived = stress_fields(fields)
    out.update(derived)
    system = None if scene is None else unit_system(scene)
    if system is not None:
        stress, length = system.labels["stress"], system.labels["length"]
        out[f"sigma1_{stress}"] = derived["sigma1"] * system.factor("stress")
        out[f"sigma2_{stress}"] = derived["sigma2"] * system.factor("stress")
        out[f"thickness_{length}"] = derived["lambda3"] * system.factor("thickness")
    return out


def _physical(mesh: meshio.Mesh, system) -> meshio.Mesh:
    """The physical displacement of a mesh of a scene with ``[units]`` (meshio's VTU writer
    has no field data: the unit is in the array's name)."""
    if system is None:
        return mesh
    if "displacement" in mesh.point_data:
        name = f"displacement_{system.labels['length']}"
        mesh.point_data[name] = mesh.point_data["displacement"] * system.factor("length")
    return mesh


def write_state_vtk(state, out_dir: str | Path, n_phi: int = 64, *, scene=None) -> tuple[Path, Path]:
    """Write one state's ``meridian_SSSSS.vtu`` and ``torus_SSSSS.vtu`` into ``out_dir``.

    Parameters
    ----------
    state : PathState
    out_dir : path-like
    n_phi : int
        Circumferential divisions of the torus.
    scene : Scene, optional
        The scene of the state: with it the ``displacement`` (its ``torus.r``) and, with
        ``[units]``, the physical arrays (module notes).

    Returns
    -------
    (Path, Path)
        The meridian and the torus file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meridian = out / f"meridian_{state.step:05d}.vtu"
    torus = out / f"torus_{state.step:05d}.vtu"
    fields = vtk_fields(state.fields(), scene)
    r = None if scene is None else scene.torus.r
    system = None if scene is None else unit_system(scene)
    meshio.write(meridian, _physical(meridian_mesh(fields, r), system))
    meshio.write(torus, _physical(revolved_mesh(fields, n_phi, r=r), system))
    return meridian, torus


def write_pvd(path: str | Path, frames: list[tuple[float, str]]) -> Path:
    """Write a ParaView collection: one ``DataSet`` per ``(time, file)``, files relative to it."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for time, name in frames:
        ET.SubElement(coll, "DataSet", timestep=repr(float(time)), group="", part="0",
                      file=str(name))
    ET.indent(root)
    path = Path(path)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


def read_pvd(path: str | Path) -> list[tuple[float, Path]]:
    """The ``(time, file)`` pairs of a ParaView collection, files resolved next to it."""
    path = Path(path)
    root = ET.parse(path).getroot()
    return [(float(ds.get("timestep", "0")), path.parent / ds.get("file", ""))
            for ds in root.iter("DataSet")]


def _frame_times(records: list[PathState]) -> tuple[list[float], str]:
    pressures = [r.P for r in records]
    if all(b > a for a, b in zip(pressures, pressures[1:], strict=False)):
        return pressures, "P"
    log.warning("the VTK frames' pressures do not increase along the path (a limit point lies "
                "between them); the time value of the .pvd series is the step number instead")
    return [float(r.step) for r in records], "step"


def _write_records(records: list[PathState], scene, out_dir: Path, n_phi: int) -> VTKFiles:
    folder = out_dir / VTK_DIR
    folder.mkdir(parents=True, exist_ok=True)
    times, kind = _frame_times(records) if records else ([], "P")
    torus_frames, meridian_frames = [], []
    for rec, time in zip(records, times, strict=True):
        meridian, torus = write_state_vtk(rec, folder, n_phi, scene=scene)
        meridian_frames.append((time, meridian.name))
        torus_frames.append((time, torus.name))
    torus_pvd = write_pvd(folder / "torus.pvd", torus_frames)
    meridian_pvd = write_pvd(folder / "meridian.pvd", meridian_frames)
    rim = None
    if scene.rim is not None:
        r = scene.torus.r
        rim = folder / "rim.vtu"
        a = scene.rim_radius
        meshio.write(rim, rim_mesh(r, rim_half_height(records, r, a), n_phi, radius=a))
    log.info("VTK: %d frames (time = %s) in %s", len(records), kind, folder)
    return VTKFiles(folder, torus_pvd, meridian_pvd, rim, [r.step for r in records], times, kind)


def _select_frames(records: list[PathState], frames: str) -> list[PathState]:
    if frames == "steps":
        return records
    if frames != "requested":
        raise InputError(f"output.vtk_frames: must be 'requested' or 'steps' (got {frames!r})")
    chosen = [r for r in records if r.requested]
    if not chosen and records:
        log.warning("no requested state on this path: the VTK series holds its last state only")
        chosen = [records[-1]]
    return chosen


def write_path_vtk(result, scene, out_dir: str | Path, *, frames: str | None = None,
                   n_phi: int | None = None) -> VTKFiles:
    """Write the VTK files of a traced path into ``<out_dir>/vtk/``.

    Parameters
    ----------
    result : PathResult
        A path result (:mod:`fem_torus.results`); its states with fields are written.
    scene : Scene
        The scene of the path (rim and sectional radius; defaults for the options below).
    out_dir : path-like
        The output folder.
    frames : {"requested", "steps"}, optional
        Frames of the series; default ``scene.output.vtk_frames``.
    n_phi : int, optional
        Circumferential divisions; default ``scene.output.vtk_n_phi``.

    Returns
    -------
    VTKFiles
        The folder, the two ``.pvd`` files, the rim file (None without a rim), the frames'
        steps and time values, and what the time value is ("P", or "step" when the frames'
        pressures do not increase).
    """
    frames = frames or scene.output.vtk_frames
    n_phi = n_phi or scene.output.vtk_n_phi
    chosen = _select_frames([s for s in result.states if s.saved], frames)
    return _write_records(chosen, scene, Path(out_dir), n_phi)


def export_folder_vtk(out_dir: str | Path, *, frames: str | None = None,
                      n_phi: int | None = None) -> VTKFiles:
    """Write the VTK files of an output folder from its ``states.npz``, ``path.csv``, ``scene.toml``.

    The same files as :func:`write_path_vtk`, for the states saved in ``states.npz`` (with
    ``output.states = "requested"`` only the requested ones exist, so ``frames = "steps"``
    gives those).

    Raises
    ------
    InputError
        When the folder lacks ``scene.toml`` or ``states.npz``.
    """
    out = Path(out_dir)
    folder = read_folder(out)
    scene = folder.scene
    frames = frames or scene.output.vtk_frames
    n_phi = n_phi or scene.output.vtk_n_phi
    records = folder.saved_states()
    if not records:
        raise InputError(f"{out}: no saved states (states.npz; is this an output folder of "
                         "solve/shoot?)")
    if frames == "steps" and len(folder.states) > len(records):
        log.warning("states.npz holds %d of the %d states (output.states = 'all' saves "
                    "every one)", len(records), len(folder.states))
    return _write_records(_select_frames(records, frames), scene, out, n_phi)
