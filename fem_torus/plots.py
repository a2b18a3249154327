"""The paper's figures from an output folder (``fem-torus plot DIR``).

A folder written by ``fem-torus solve`` or ``shoot`` (``path.csv``, ``events.csv``,
``states.npz``, ``scene.toml``) gives one set of curves; a ``compare`` folder (subfolders ``fe/``
and ``shooting/``) overlays both: the shooting reference as lines, the FE result as markers.

=========  =================================================================================
figure     content (numbers as in Tamadapu & DasGupta 2014)
=========  =================================================================================
Fig. 2     P against lam1 and lam2 at theta = 0, pi (and at the junction pi - C when the path
           has those columns)
Fig. 3     lam1, lam2 and T1, T2 along the meridian at the saved (requested) states
Fig. 4     the stretch domain of the path on the lam1-lam2 plane, the zero-stress boundaries
           lam2 = lam1^(-1/2), lam1 = lam2^(-1/2) and the wrinkling onset
Fig. 5     T1 (left) and T2 (right) at theta = 0, pi against P
Fig. 6     deformed cross-sections (mirrored about eta = 0) with the undeformed section, the
           paths of material points and the rim
Fig. 7     contact length against P (rim only)
Fig. 8     contact stress sigma_n along the contact region (rim only)
=========  =================================================================================

matplotlib is imported only here and only when a figure is made; figures are drawn on
:class:`matplotlib.figure.Figure` objects (Agg canvas), so no GUI backend is ever touched.

Figures are made for print: PNG at 300 dpi, or vector PDF / SVG (``fmt``); no title on the
picture -- the scene and the paper's figure number are in the file name's folder and stem and
in the file's metadata (``Title``, ``Description`` / ``Subject``); legends sit beside the axes,
not over the curves. A path curve (P against a stretch, the contact length) of the reference
is drawn through every state of ``path.csv`` by a monotone cubic in arc length
(:func:`_dense`), so that the line has no corners between states; the FE states are markers,
each curve's legend entry showing its line and its marker together. A saved state is labelled by
what was requested (``output.at_P``, ``at_rho0``, ``at_V``, ``at_m``: "P = 2", "rho(0) = 2.5").
PDF and PostScript files embed TrueType (Type 42) fonts, not Type 3 (:data:`PRINT_RC`).

Examples
--------
>>> from fem_torus.plots import plot_folder          # doctest: +SKIP
>>> plot_folder("paper-compliant-k20-C0.3")          # doctest: +SKIP
[PosixPath('paper-compliant-k20-C0.3/fig2_pressure_stretch.png'), ...]
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .materials.relaxed import runs
from .output import prepare_out_dir
from .results import read_folder, stack, unstack
from .scene import LANDINGS, scene_to_dict

log = logging.getLogger(__name__)

__all__ = [
    "Run",
    "load_run",
    "load_runs",
    "FIGURES",
    "make_figures",
    "plot_folder",
    "save_figure",
    "state_label",
    "requested_by",
    "PRINT_RC",
    "fig2_pressure_stretch",
    "fig3_meridian",
    "fig4_stretch_domain",
    "fig5_stress_pressure",
    "fig6_cross_sections",
    "fig7_contact_length",
    "fig8_contact_stress",
    "pressure_volume",
]

FORMATS = ("png", "pdf", "svg")

# Column pairs (lam1, lam2) at the rigid rim's junction theta = pi - C, under the names a
# solver may give them (extra path.csv columns).
_JUNCTION_COLUMNS = (("l1_C", "l2_C"), ("l1_piC", "l2_piC"), ("l1_pi_C", "l2_pi_C"),
                     ("l1_junction", "l2_junction"))
_PI_TICKS = ([0, math.pi / 4, math.pi / 2, 3 * math.pi / 4, math.pi],
             ["0", r"$\pi/4$", r"$\pi/2$", r"$3\pi/4$", r"$\pi$"])
_FIELD_LABELS = {"lam1": r"$\lambda_1$", "lam2": r"$\lambda_2$", "T1": r"$T_1$", "T2": r"$T_2$"}
#: (colour, line style of the reference, FE marker) of the meridian fields of Fig. 3: the
#: stretches and the resultants differ in all three, so no two legend entries look alike
_FIELD_STYLES = {"lam1": ("C0", "-", "o"), "lam2": ("C3", "--", "s"),
                 "T1": ("C2", "-.", "^"), "T2": ("C1", ":", "v")}
_REFERENCE_LABELS = ("shooting",)  # drawn as lines; everything else as markers


# --------------------------------------------------------------------------------------------
# reading an output folder
# --------------------------------------------------------------------------------------------


@dataclass
class Run:
    """One solver's output folder, read back.

    Attributes
    ----------
    folder : Path
    label : str
        ``"fe"``, ``"shooting"`` or ``""`` (a single folder of unknown solver).
    scene : dict
        The resolved ``scene.toml`` as a dictionary.
    path : dict of ndarray
        ``path.csv`` by column.
    events : list of dict
        ``events.csv`` rows (``P``, ``rho0``, ``theta`` as floats or None).
    states : dict of ndarray
        The arrays of ``states.npz``.
    """

    folder: Path
    label: str
    scene: dict
    path: dict[str, np.ndarray]
    events: list[dict] = field(default_factory=list)
    states: dict[str, np.ndarray] = field(default_factory=dict)
    _by_step: dict | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def name(self) -> str:
        return str(self.scene.get("name", self.folder.name))

    @property
    def r(self) -> float:
        return float(self.scene.get("torus", {}).get("r", 0.5))

    @property
    def rim(self) -> dict | None:
        return self.scene.get("rim")

    @property
    def steps(self) -> np.ndarray:
        """Steps of the states saved in ``states.npz``."""
        return np.asarray(self.states.get("step", np.zeros(0, int)), dtype=int)

    def has(self, *columns: str) -> bool:
        return all(c in self.path for c in columns)

    def state(self, step: int) -> dict[str, np.ndarray]:
        """The saved fields of state ``step`` (1-D arrays keyed by field name)."""
        if self._by_step is None:
            self._by_step = {rec["step"]: rec for rec in unstack(self.states)}
        if step not in self._by_step:
            raise KeyError(f"step {step} is not in states.npz")
        return {k: v for k, v in self._by_step[step].items() if k not in ("step", "P")}

    def events_of(self, kind: str) -> list[dict]:
        return [e for e in self.events if e.get("kind") == kind]

    def path_row(self, step: int) -> dict[str, float]:
        i = int(np.flatnonzero(self.path["step"] == step)[0])
        return {c: v[i] for c, v in self.path.items()}


def load_run(folder: str | Path, label: str = "") -> Run:
    """Read one output folder (:func:`fem_torus.results.read_folder`) for drawing."""
    folder = Path(folder)
    try:
        result = read_folder(folder)
    except InputError as exc:
        raise InputError(f"plot: {exc}") from None
    if not result.states:
        raise InputError(f"plot: {folder / 'path.csv'} has no states")
    rows = result.rows()
    path = {}
    for c in rows[0]:
        values = [row[c] for row in rows]
        if all(v is None or isinstance(v, int | float) for v in values):
            path[c] = np.asarray([math.nan if v is None else v for v in values], dtype=float)
    if "step" in path:
        path["step"] = path["step"].astype(int)
    saved = [{"step": st.step, "P": st.P, **st.fields()} for st in result.saved_states()]
    states = stack(saved) if saved else {}
    if not label:
        label = folder.name if folder.name in ("fe", "shooting") else (
            "fe" if "lam1_q" in states or any(k.startswith("lam1_q_") for k in states) else "")
    return Run(folder, label, scene_to_dict(result.scene), path, list(result.events), states)


def load_runs(folder: str | Path) -> list[Run]:
    """The runs of a folder: ``[shooting, fe]`` for a ``compare`` folder, else ``[run]``.

    The reference (shooting) comes first so that it is drawn underneath.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"plot: no such folder: {folder}")
    subs = [folder / s for s in ("shooting", "fe") if (folder / s / "path.csv").is_file()]
    if subs:
        return [load_run(s, s.name) for s in subs]
    return [load_run(folder)]


# --------------------------------------------------------------------------------------------
# drawing helpers
# --------------------------------------------------------------------------------------------


def _matplotlib():
    try:
        import matplotlib
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - depends on the installation
        raise InputError("plotting needs matplotlib: pip install fem-torus[plot]") from None
    matplotlib.rcParams.update({"axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 8,
                                "legend.framealpha": 0.85})
    return Figure


#: rc settings under which every figure is written (:func:`save_figure`, the sweep map, the
#: work-precision diagram): TrueType (Type 42) fonts in PDF and PostScript, which journals
#: accept (matplotlib's default, Type 3, they reject)
PRINT_RC = {"pdf.fonttype": 42, "ps.fonttype": 42}


#: dots per inch of a PNG (and of the figure's canvas)
DPI = 300


def _new_figure(ncols: int = 1, nrows: int = 1, size=(6.0, 4.2)):
    Figure = _matplotlib()
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, list(axes.ravel())


def _dense(x, y, per_interval: int = 12):
    """Points of a smooth curve through the states ``(x_i, y_i)``, every state among them.

    A monotone cubic (PCHIP, no overshoot) of each coordinate in the normalised arc length of
    the polyline: between two states the curve follows the path's bend instead of a chord.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size < 3:
        return x, y
    span_x = float(np.ptp(x)) or 1.0
    span_y = float(np.ptp(y)) or 1.0
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x) / span_x, np.diff(y) / span_y))])
    keep = np.concatenate([[True], np.diff(s) > 0])  # repeated states would stall the parameter
    x, y, s = x[keep], y[keep], s[keep]
    if x.size < 3:
        return x, y
    from scipy.interpolate import PchipInterpolator

    fine = np.linspace(0.0, 1.0, per_interval + 1)[:-1]
    t = np.concatenate([a + fine * (b - a) for a, b in zip(s[:-1], s[1:], strict=True)] + [s[-1:]])
    return PchipInterpolator(s, x)(t), PchipInterpolator(s, y)(t)


def _is_reference(run: Run, runs: list[Run]) -> bool:
    return len(runs) == 1 or run.label in _REFERENCE_LABELS


def _draw(ax, run: Run, runs: list[Run], x, y, color, label=None, style="-", n_markers=28,
          smooth=False, marker=None, lw=1.4, alpha=None, zorder=None):
    """Reference runs as lines, the others as open markers (at most ``n_markers`` of them).

    ``smooth``: the points are states of a path, joined by :func:`_dense` (not by chords).
    ``marker``: the FE marker (default ``"o"`` for a solid ``style``, else ``"s"``); ``lw``,
    ``alpha`` and ``zorder`` style the reference's line (``zorder`` the markers too). A curve
    given the same ``label`` in both runs gets one legend entry showing line and marker
    (:func:`_outside_legend`).
    """
    x, y = np.asarray(x), np.asarray(y)
    if _is_reference(run, runs):
        if smooth:
            x, y = _dense(x, y)
        ax.plot(x, y, linestyle=style, color=color, lw=lw, alpha=alpha, label=label,
                zorder=zorder)
    else:
        every = max(1, int(math.ceil(x.size / n_markers)))
        marker = marker or ("o" if style == "-" else "s")
        ax.plot(x, y, linestyle="none", marker=marker, ms=4.5, mfc="none", mew=1.0,
                color=color, markevery=every, label=label,
                zorder=None if zorder is None else zorder + 0.05)


def _solver_name(run: Run) -> str:
    return {"fe": "FE", "shooting": "shooting (reference)"}.get(run.label, run.label)


def _solver_handles(runs: list[Run]) -> list:
    """Legend entries saying which line style is which solver (none for a single run)."""
    if len(runs) < 2:
        return []
    from matplotlib.lines import Line2D

    handles = []
    for run in runs:
        if _is_reference(run, runs):
            handles.append(Line2D([], [], color="0.3", lw=1.4, label=_solver_name(run)))
        else:
            handles.append(Line2D([], [], color="0.3", ls="none", marker="o", mfc="none",
                                  label=_solver_name(run)))
    return handles


def _outside_legend(fig, axes, runs: list[Run], ncols: int = 4, extra=()):
    """One legend below the axes: the curves of ``axes`` (each label once) and the solvers.

    A label carried by a line of the reference and by the FE markers is one entry showing both
    (the marker drawn over the line), so that every marker in the axes is in the legend.
    """
    from matplotlib.legend_handler import HandlerTuple

    grouped: dict[str, list] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if not lab.startswith("_"):
                grouped.setdefault(lab, []).append(h)
    handles, labels = [], []
    for lab, hs in grouped.items():
        line = next((h for h in hs if _is_line(h)), None)
        marks = next((h for h in hs if not _is_line(h) and h is not line), None)
        if line is not None and marks is not None:
            handles.append((line, marks))
        else:
            handles.append(hs[0])
        labels.append(lab)
    for h, lab in extra:
        handles.append(h)
        labels.append(lab)
    for h in _solver_handles(runs):
        if h.get_label() not in labels:  # a figure whose curves are labelled by solver
            handles.append(h)
            labels.append(h.get_label())
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(ncols, len(handles)),
                   handler_map={tuple: HandlerTuple(ndivide=1)})


def _is_line(handle) -> bool:
    """A drawn line (not a marker series of FE states)."""
    ls = getattr(handle, "get_linestyle", lambda: "none")()
    return ls not in ("None", "none", "", " ")


def _title(fig, runs: list[Run], what: str, number: str):
    """What the figure shows, for the file's metadata (no title is drawn on the picture)."""
    fig.fem_torus_meta = {"Title": f"{runs[0].name}: {what} (Fig. {number} of Tamadapu & "
                                   "DasGupta 2014)",
                          "Description": f"scene {runs[0].name}; solvers: "
                                         + ", ".join(_solver_name(r) or "one" for r in runs)}


def _units_of(run: Run):
    """The scene's :class:`~fem_torus.units.UnitSystem` (None without ``[units]``)."""
    if not run.scene.get("units"):
        return None
    from .scene import scene_from_dict
    from .units import unit_system

    try:
        return unit_system(scene_from_dict(run.scene))
    except Exception:  # noqa: BLE001 - a figure without its physical axis, never none at all
        log.debug("scene.toml's [units] could not be read back", exc_info=True)
        return None


def physical_axis(ax, run: Run, which: str, kind: str, per: float = 1.0):
    """With ``[units]``: a second axis on the other side of ``ax`` in physical units, the
    nondimensional value times ``per`` times the unit factor (``kind``: "pressure",
    "volume", "length"; e.g. the pressure in kPa beside P = pR/(C1 h)). Returns it, or None."""
    units = _units_of(run)
    if units is None:
        return None
    f = per * units.factor(kind)
    label = {"pressure": "pressure $p$", "volume": "volume $V$", "length": "length"}[kind]
    funcs = (lambda x: x * f, lambda x: x / f)
    if which == "x":
        sec = ax.secondary_xaxis("top", functions=funcs)
        sec.set_xlabel(f"{label} ({units.labels[kind]})")
    else:
        sec = ax.secondary_yaxis("right", functions=funcs)
        sec.set_ylabel(f"{label} ({units.labels[kind]})")
    return sec


def _pressure_marks(ax, run: Run, line, onset_style: str) -> None:
    """The pressures of a run's limit points (dotted) and of its wrinkling onset (labelled),
    as lines across a pressure axis: ``line`` is ``ax.axhline`` or ``ax.axvline``."""
    for e in run.events_of("limit_point"):
        if e.get("P") is not None:
            line(e["P"], color="0.5", lw=0.8, ls=":")
    onset = _onset(run)
    if onset is not None and onset[0] is not None:
        line(onset[0], color="C1", lw=1.0, ls=onset_style,
             label=f"wrinkling onset, $P = {onset[0]:.4g}$")


def _theta_axis(ax):
    ax.set_xlim(0, math.pi)
    ax.set_xticks(*_PI_TICKS)
    ax.set_xlabel(r"material coordinate $\theta$ (0 outer, $\pi$ inner equator)")


def _pi_ticks(ax, lo: float, hi: float):
    """Ticks at round multiples of pi between ``lo`` and ``hi`` (about five of them)."""
    span = (hi - lo) / math.pi
    step = next((s for s in (0.005, 0.01, 0.02, 0.025, 0.05, 0.1) if span / s <= 6), 0.25)
    first = math.ceil(lo / math.pi / step - 1e-9)
    last = math.floor(hi / math.pi / step + 1e-9)
    ticks = np.arange(first, last + 1) * step
    labels = [r"$\pi$" if abs(t - 1) < 1e-12 else f"${t:g}\\pi$" for t in ticks]
    ax.set_xticks(ticks * math.pi, labels)


def _pick_steps(run: Run, max_states: int = 6, spread: bool = False) -> list[int]:
    """Saved states to draw (not the undeformed one), at most ``max_states``.

    The requested states when there are any; with ``spread`` and more states saved than
    requested (``output.states = "all"``), states evenly spaced in rho(0) instead, so that
    the shapes spread out even where the pressure hardly changes.
    """
    steps = [int(s) for s in run.steps if s != 0]
    requested = set()
    if "requested" in run.path:
        requested = set(run.path["step"][run.path["requested"] > 0].tolist())
    chosen = [s for s in steps if s in requested] or steps
    if spread and len(steps) > len(chosen) and run.has("rho0"):
        rho0 = np.array([run.path_row(s)["rho0"] for s in steps])
        targets = np.linspace(rho0.min(), rho0.max(), max_states)
        chosen = sorted({steps[int(np.argmin(np.abs(rho0 - t)))] for t in targets})
    if len(chosen) > max_states:
        idx = np.unique(np.round(np.linspace(0, len(chosen) - 1, max_states)).astype(int))
        chosen = [chosen[i] for i in idx]
    return chosen


def _state_P(run: Run, step: int) -> float:
    return float(run.states["P"][np.flatnonzero(run.steps == step)[0]])


#: how a requested value is written in a label, by the landing's name (fem_torus.scene.LANDINGS)
_LANDING_TEXT = {"P": "P", "rho0": r"\rho(0)", "V": "V", "m": "m"}


def requested_by(run: Run, step: int) -> tuple[str, str, float]:
    """What state ``step`` was requested by: ``(landing, path.csv column, value)``.

    The landing (``"P"``, ``"rho0"``, ``"V"``, ``"m"``, :data:`fem_torus.scene.LANDINGS`) whose
    ``output.at_*`` value the state lies on (to 1e-9); a state requested by none of them (an
    event state, a state saved with ``output.states = "all"``) is named by its pressure.
    """
    row = run.path_row(step)
    output = run.scene.get("output", {})
    for name, key, _end, column in LANDINGS:
        x = row.get(column)
        if x is None or not np.isfinite(x):
            continue
        for v in output.get(key) or ():
            if abs(x - v) <= 1e-9 * max(1.0, abs(v)):
                return name, column, float(v)
    return "P", "P", float(row["P"])


def state_label(run: Run, step: int) -> str:
    """The label of a saved state: what was requested, ``$\\rho(0) = 2.5$``, ``$P = 2$``."""
    name, _column, value = requested_by(run, step)
    return f"${_LANDING_TEXT[name]} = {value:.4g}$"


def _matching_step(run: Run, column: str, value: float) -> int | None:
    """The saved state of ``run`` whose ``column`` is ``value`` (requested states land on it)."""
    if not run.steps.size or column not in run.path:
        return None
    xs = np.array([run.path_row(int(step))[column] for step in run.steps], dtype=float)
    if not np.isfinite(xs).any():
        return None
    i = int(np.nanargmin(np.abs(xs - value)))
    return int(run.steps[i]) if abs(xs[i] - value) <= 1e-6 * max(1.0, abs(value)) else None


def _state_sets(runs: list[Run], max_states: int = 6, spread: bool = False):
    """[(label, {run index: step})] for the states drawn, matched across runs by what was
    requested (a state requested by rho(0) is matched on rho(0), not on P)."""
    ref = runs[0]
    out = []
    for step in _pick_steps(ref, max_states, spread):
        _name, column, value = requested_by(ref, step)
        steps = {0: step}
        for i, run in enumerate(runs[1:], start=1):
            match = _matching_step(run, column, value)
            if match is not None:
                steps[i] = match
        out.append((state_label(ref, step), steps))
    return out


def _state_colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(0.85 * i / max(1, n - 1)) for i in range(n)]


def _onset(run: Run):
    """(P, theta, lam1, lam2) of the first wrinkling onset of a run, or None."""
    events = run.events_of("wrinkling_onset")
    if not events:
        return None
    e = events[0]
    P, theta = e.get("P"), e.get("theta")
    lam1 = lam2 = None
    if P is not None and run.has("P", "wrinkle_l1", "wrinkle_l2") and run.path["P"].size:
        i = int(np.argmin(np.abs(run.path["P"] - P)))
        if abs(run.path["P"][i] - P) <= 1e-8 * max(1.0, abs(P)):
            lam1, lam2 = run.path["wrinkle_l1"][i], run.path["wrinkle_l2"][i]
    if lam1 is None:
        detail = str(e.get("detail") or "")
        m1 = re.search(r"lam1\s*[=:]\s*([-+0-9.eE]+)", detail)
        m2 = re.search(r"lam2\s*[=:]\s*([-+0-9.eE]+)", detail)
        if m1 and m2:
            lam1, lam2 = float(m1.group(1)), float(m2.group(1))
    if lam1 is None and P is not None and run.has("P", "l1_pi", "l2_pi"):
        lam1 = float(np.interp(P, run.path["P"], run.path["l1_pi"]))
        lam2 = float(np.interp(P, run.path["P"], run.path["l2_pi"]))
    return P, theta, lam1, lam2


def _theta_text(theta) -> str:
    if theta is None:
        return "?"
    if abs(theta - math.pi) < 1e-6:
        return r"\pi"
    return f"{theta / math.pi:.4g}\\pi"


# --------------------------------------------------------------------------------------------
# the figures
# --------------------------------------------------------------------------------------------


def fig2_pressure_stretch(runs: list[Run]):
    """Fig. 2: P against lam1 (left) and lam2 (right) at the equators (and the junction)."""
    fig, (ax1, ax2) = _new_figure(2, size=(7.5, 3.9))
    where = [("0", r"$\theta = 0$", "C0"), ("pi", r"$\theta = \pi$", "C3")]
    for run in runs:
        pairs = [(f"l1_{k}", f"l2_{k}", lab, c) for k, lab, c in where]
        for c1, c2 in _JUNCTION_COLUMNS:
            if run.has(c1, c2):
                pairs.append((c1, c2, r"$\theta = \pi - C$", "C2"))
                break
        for c1, c2, lab, color in pairs:
            if not run.has(c1, c2):
                continue
            _draw(ax1, run, runs, run.path[c1], run.path["P"], color, lab, smooth=True)
            _draw(ax2, run, runs, run.path[c2], run.path["P"], color, lab, smooth=True)
    for ax in (ax1, ax2):
        _pressure_marks(ax, runs[0], ax.axhline, "--")
        ax.set_ylabel(r"pressure $P = pR/(C_1 h)$")
        ax.set_ylim(bottom=0)
    ax1.set_xlabel(r"meridional stretch $\lambda_1$")
    ax2.set_xlabel(r"circumferential stretch $\lambda_2$")
    ax1.set_title("(a)", fontsize=10, loc="left")
    ax2.set_title("(b)", fontsize=10, loc="left")
    ax2.set_ylabel("")
    physical_axis(ax2, runs[0], "y", "pressure")
    _outside_legend(fig, (ax1, ax2), runs, ncols=6)
    _title(fig, runs, "pressure against principal stretches", "2")
    return fig


def _junction_lines(ax, run: Run, step: int, color):
    if run.has("contact_angle"):
        C = float(run.path_row(step)["contact_angle"])
        if C > 0:
            ax.axvline(math.pi - C, color=color, lw=0.9, ls="-.")


def _wrinkled_runs(theta, f) -> list[tuple[int, int]]:
    """Index ranges [i, j] of the meridian points past a natural width (the saved ``wrinkle``
    codes of :mod:`fem_torus.wrinkling`), one per wrinkled band."""
    code = f.get("wrinkle")
    if code is None or np.size(code) != np.size(theta):
        return []
    return runs(np.asarray(code) != 0)


def _wrinkled_spans(ax, f, shown: list) -> None:
    """Shade the wrinkled bands of a state on a theta axis (labelled once per figure)."""
    theta = f["theta"]
    for i, j in _wrinkled_runs(theta, f):
        ax.axvspan(theta[max(i - 1, 0)], theta[j], color="0.85", lw=0, zorder=0)
        shown.append(True)


def fig3_meridian(runs: list[Run]):
    """Fig. 3: lam1, lam2 (top) and T1, T2 (bottom) along the meridian, one column per state."""
    sets = _state_sets(runs, max_states=5)
    if not sets:
        return None
    n = len(sets)
    shaded: list = []
    fig, axes = _new_figure(n, 2, size=(max(6.0, 2.9 * n + 0.6), 5.6))
    top, bottom = axes[:n], axes[n:]
    for col, (label, steps) in enumerate(sets):
        ax1, ax2 = top[col], bottom[col]
        for i, step in steps.items():
            run = runs[i]
            f = run.state(step)
            ref = _is_reference(run, runs)
            for ax, names in ((ax1, ("lam1", "lam2")), (ax2, ("T1", "T2"))):
                for name in names:
                    color, style, marker = _FIELD_STYLES[name]
                    _draw(ax, run, runs, f["theta"], f[name], color, _FIELD_LABELS[name],
                          style=style, marker=marker)
                if ref:
                    _junction_lines(ax, run, step, "0.3")
                    _wrinkled_spans(ax, f, shaded)
        ax2.axhline(0.0, color="k", lw=0.7)
        ax1.set_title(label, fontsize=10)
        for ax in (ax1, ax2):
            _theta_axis(ax)
            ax.set_xlabel(r"$\theta$")
    top[0].set_ylabel(r"principal stretches $\lambda_1, \lambda_2$")
    bottom[0].set_ylabel(r"stress resultants $T_1, T_2$ (per $C_1 h$)")
    extra = []
    if runs[0].rim is not None:
        from matplotlib.lines import Line2D

        extra.append((Line2D([], [], color="0.3", ls="-.", lw=0.9), r"junction $\pi - C$"))
    if shaded:
        from matplotlib.patches import Patch

        extra.append((Patch(color="0.85"), "wrinkled band"))
    _outside_legend(fig, (top[0], bottom[0]), runs, ncols=7, extra=extra)
    _title(fig, runs, "stretches and stress resultants along the meridian (theta = 0 outer, "
           "pi inner equator)", "3")
    return fig


def _least_margin_columns(run: Run) -> tuple[str, str]:
    """The path's least-margin columns (smallest lam2: theta = pi on a compliant rim, pi - K on
    a rigid one), or the theta = pi columns when the path has none."""
    return ("wrinkle_l1", "wrinkle_l2") if run.has("wrinkle_l1", "wrinkle_l2") else (
        "l1_pi", "l2_pi")


def _domain_polygon(run: Run):
    """Vertices (lam1, lam2) of the region swept by the meridian along the path.

    The region of the paper's Fig. 4 up to the last saved state S of the path: bounded by the
    theta = 0 curve (smallest lam1) from the undeformed point (1, 1) to S, the meridian of S
    (from theta = 0 to pi) and the least-margin curve (:func:`_least_margin_columns`) from S
    back to the start, the two path curves drawn as the figure draws them (:func:`_dense`).
    Each edge lies on one of these curves: where the path goes on past S (its last state was
    not saved) the region is not closed by a chord but ends at S's meridian. None without a
    saved deformed state (or without the columns).
    """
    if not run.has("l1_0", "l2_0", "l1_pi", "l2_pi"):
        return None
    steps = run.path["step"]
    saved = set(run.steps.tolist())
    rows = [i for i in range(steps.size) if int(steps[i]) in saved and int(steps[i]) > 0]
    if not rows:
        return None
    last = rows[-1]
    if last < steps.size - 1:
        log.info("fig4: the path's last state (step %d) is not saved: the stretch domain is "
                 "shaded up to step %d, the last saved one", int(steps[-1]), int(steps[last]))
    f = run.state(int(steps[last]))
    c1, c2 = _least_margin_columns(run)
    upper = _finite(run.path["l1_0"][:last + 1], run.path["l2_0"][:last + 1])
    lower = _finite(run.path[c1][:last + 1], run.path[c2][:last + 1])
    x0, y0 = _dense(*upper)
    x1, y1 = _dense(*lower)
    return (np.concatenate([x0, f["lam1"], x1[::-1]]),
            np.concatenate([y0, f["lam2"], y1[::-1]]))


def _finite(x, y):
    """The points of a curve where both coordinates are finite (a state without a value left
    out: the undeformed state has no least-margin point)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok]


#: Fig. 4's path curves: columns, label, colour, the reference's line (style, width, alpha,
#: z-order) and the FE marker. The least-margin curve is a wide pale band *under* the theta = pi
#: curve (on a compliant rim the two coincide: both stay visible), its FE markers crosses
#: inside theta = pi's circles.
_FIG4_CURVES = (
    ("l1_0", "l2_0", r"$\theta = 0$", "C0", "-", 1.4, None, 2.4, "o"),
    ("wrinkle_l1", "wrinkle_l2", "least-margin point", "0.25", "-", 4.5, 0.35, 2.1, "+"),
    ("l1_pi", "l2_pi", r"$\theta = \pi$", "C4", "-", 1.4, None, 2.6, "o"),
)


def fig4_stretch_domain(runs: list[Run]):
    """Fig. 4: the path's stretch domain on the lam1-lam2 plane and the wrinkling boundaries."""
    from matplotlib.lines import Line2D

    fig, (ax,) = _new_figure(1, size=(6.0, 5.6))
    ref = runs[0]
    xs, ys = [1.0], [1.0]
    poly = _domain_polygon(ref)
    if poly is not None:
        ax.fill(*poly, color="C0", alpha=0.12, lw=0, label="stretches along the path",
                zorder=1.0)
        xs += [poly[0].min(), poly[0].max()]
        ys += [poly[1].min(), poly[1].max()]
    for run in runs:
        for c1, c2, lab, color, style, lw, alpha, zorder, marker in _FIG4_CURVES:
            if run.has(c1, c2):
                x, y = _finite(run.path[c1][run.path["step"] > 0],
                               run.path[c2][run.path["step"] > 0])
                _draw(ax, run, runs, x, y, color, lab, style=style, smooth=True, marker=marker,
                      lw=lw, alpha=alpha, zorder=zorder)
                if x.size:
                    xs += [x.min(), x.max()]
                    ys += [y.min(), y.max()]
    labelled = []
    for step in _pick_steps(ref, max_states=8):
        f = ref.state(step)
        ax.plot(f["lam1"], f["lam2"], color="0.55", lw=0.6, zorder=1.5)
        labelled.append((_state_P(ref, step), state_label(ref, step), f["lam1"][0], f["lam2"][0]))
    x_lo, x_hi = min(0.9, 0.95 * min(xs)), 1.06 * max(xs)
    y_lo = 0.9 * min(min(ys), x_hi**-0.5)
    y_hi = 1.06 * max(ys)
    lam = np.linspace(min(x_lo, y_lo), max(x_hi, y_hi), 400)
    # the zero-stress boundaries (fem_torus.wrinkling): T2 = 0 on lam2 = lam1^(-1/2), T1 = 0 on
    # lam1 = lam2^(-1/2), whatever the law's constants
    a1, a2 = lam, lam**-0.5
    b1, b2 = lam**-0.5, lam
    ax.fill_between(a1, 0, a2, color="C3", alpha=0.10, lw=0)
    ax.fill_betweenx(b2, 0, b1, color="C2", alpha=0.10, lw=0)
    ax.plot(a1, a2, color="C3", lw=1.2, label=r"$T_2 = 0$: $\lambda_2 = \lambda_1^{-1/2}$")
    ax.plot(b1, b2, color="C2", lw=1.2, label=r"$T_1 = 0$: $\lambda_1 = \lambda_2^{-1/2}$")
    onset = _onset(ref)
    if onset is not None and onset[2] is not None:
        P, theta, lam1, lam2 = onset
        ax.plot([lam1], [lam2], marker="*", ms=14, color="gold", mec="k", ls="none", zorder=3,
                label=f"wrinkling onset $P = {P:.5g}$, $\\theta = {_theta_text(theta)}$")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    # the meridians' labels at their outer-equator ends, left of the theta = 0 curve, where
    # they do not crowd each other: a label within 7 % of the axes of an earlier one, or of
    # the undeformed point (where every curve starts), is left out
    u0, v0 = (1.0 - x_lo) / (x_hi - x_lo), (1.0 - y_lo) / (y_hi - y_lo)
    placed = [(u0, v0)]
    for _P, text, x, y in sorted(labelled, key=lambda item: item[0], reverse=True):
        u, v = (x - x_lo) / (x_hi - x_lo), (y - y_lo) / (y_hi - y_lo)
        if any(math.hypot(u - a, v - b) < 0.07 for a, b in placed) or not (0.08 <= u <= 1):
            continue
        placed.append((u, v))
        ax.text(x - 0.012 * (x_hi - x_lo), y + 0.004 * (y_hi - y_lo), text,
                fontsize=7, color="0.3", ha="right", va="bottom")
    ax.set_xlabel(r"meridional stretch $\lambda_1$")
    ax.set_ylabel(r"circumferential stretch $\lambda_2$")
    ax.text(0.5, 0.02, r"wrinkled: $T_2 \leq 0$", transform=ax.transAxes, ha="center",
            va="bottom", color="C3", fontsize=8)
    extra = [(Line2D([], [], color="0.55", lw=0.6), "meridian of a saved state")] if labelled else []
    _outside_legend(fig, (ax,), runs, ncols=3, extra=extra)
    _title(fig, runs, "stretch domain and zero-stress boundaries", "4")
    return fig


def fig5_stress_pressure(runs: list[Run]):
    """Fig. 5: T1 (left) and T2 (right) at the equators theta = 0 and pi against P.

    The stress resultants of ``path.csv`` (``T1_0``, ``T1_pi``, ``T2_0``, ``T2_pi``, per C1 h);
    the wrinkling onset (T2 = 0 at the inner equator) and limit points are marked as in Fig. 2.
    """
    if not runs[0].has("P", "T1_0", "T1_pi", "T2_0", "T2_pi"):
        return None
    fig, (ax1, ax2) = _new_figure(2, size=(7.5, 3.9))
    where = (("0", r"$\theta = 0$", "C0", "-", "o"), ("pi", r"$\theta = \pi$", "C3", "--", "s"))
    for run in runs:
        for k, lab, color, style, marker in where:
            for ax, q in ((ax1, "T1"), (ax2, "T2")):
                if run.has("P", f"{q}_{k}"):
                    _draw(ax, run, runs, run.path["P"], run.path[f"{q}_{k}"], color, lab,
                          style=style, marker=marker, smooth=True)
    for ax in (ax1, ax2):
        _pressure_marks(ax, runs[0], ax.axvline, "-.")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel(r"pressure $P = pR/(C_1 h)$")
        ax.set_xlim(left=0)
    ax1.set_ylabel(r"meridional resultant $T_1$ (per $C_1 h$)")
    ax2.set_ylabel(r"circumferential resultant $T_2$ (per $C_1 h$)")
    for ax in (ax1, ax2):
        physical_axis(ax, runs[0], "x", "pressure")
    ax1.set_title("(a)", fontsize=10, loc="left")
    ax2.set_title("(b)", fontsize=10, loc="left")
    _outside_legend(fig, (ax1, ax2), runs, ncols=5)
    _title(fig, runs, "stress resultants at the equators against pressure", "5")
    return fig


def _rim_patch(ax, run: Run, height: float):
    """The rim: radius a (``rim.radius``, 1 - r by default), drawn up to ``height``
    (undeformed surface, dot-dashed)."""
    if run.rim is None:
        return
    a = float(run.rim.get("radius", 1.0 - run.r))
    kind = run.rim.get("kind", "rim")
    where = "1 - r" if "radius" not in run.rim else f"{a:g}"
    label = f"{kind} rim $\\rho = {where}$" + (f", $k = {run.rim['k']:g}$" if "k" in run.rim else "")
    ax.fill_betweenx([-height, height], 0, a, color="0.6", alpha=0.25, lw=0)
    ax.axvline(a, color="0.2", lw=1.0, ls="-.", label=label)


def fig6_cross_sections(runs: list[Run]):
    """Fig. 6: deformed cross-sections, the undeformed section, material-point paths, the rim."""
    sets = _state_sets(runs, max_states=6, spread=True)
    if not sets:
        return None
    ref = runs[0]
    r = ref.r
    fig, (ax,) = _new_figure(1, size=(7.5, 5.0))
    th = np.linspace(0, 2 * math.pi, 361)
    ax.plot(1 + r * np.cos(th), r * np.sin(th), "k--", lw=1.0, label="undeformed")
    colors = _state_colors(len(sets))
    wrinkled_drawn: list = []
    height = r
    rho_max, rho_min = 1 + r, 1 - r
    for (label, steps), color in zip(sets, colors, strict=True):
        for i, step in steps.items():
            run = runs[i]
            f = run.state(step)
            rho = np.r_[f["rho"], f["rho"][::-1]]
            eta = np.r_[f["eta"], -f["eta"][::-1]]
            is_ref = _is_reference(run, runs)
            _draw(ax, run, runs, rho, eta, color, label if is_ref else None, n_markers=36)
            if is_ref:  # the wrinkled band: a wide translucent stroke over the meridian
                for a, b in _wrinkled_runs(f["theta"], f):
                    seg = slice(max(a - 1, 0), b + 1)
                    for sign in (1, -1):
                        ax.plot(f["rho"][seg], sign * f["eta"][seg], color=color, lw=8,
                                alpha=0.5, solid_capstyle="butt",
                                label=None if wrinkled_drawn or sign < 0 else "wrinkled band")
                    wrinkled_drawn.append(True)
            height = max(height, float(np.max(f["eta"])))
            rho_max = max(rho_max, float(np.max(f["rho"])))
            rho_min = min(rho_min, float(np.min(f["rho"])))
    # material points: positions at the undeformed state and every saved state, in path order
    theta_pts = np.linspace(0, math.pi, 9)
    track_rho = [1 + r * np.cos(theta_pts)]
    track_eta = [r * np.sin(theta_pts)]
    for step in ref.steps[ref.steps != 0]:
        f = ref.state(int(step))
        track_rho.append(np.interp(theta_pts, f["theta"], f["rho"]))
        track_eta.append(np.interp(theta_pts, f["theta"], f["eta"]))
    track_rho, track_eta = np.array(track_rho), np.array(track_eta)
    drawn = [0] + [1 + int(np.flatnonzero(ref.steps[ref.steps != 0] == steps[0])[0])
                   for _, steps in sets]  # rows of the tracks at the drawn sections
    for j in range(theta_pts.size):
        label = "material points" if j == 0 else None
        for sign in (1, -1) if 0 < j < theta_pts.size - 1 else (1,):
            ax.plot(track_rho[:, j], sign * track_eta[:, j], ":", color="0.25", lw=0.9,
                    label=label if sign == 1 else None)
            ax.plot(track_rho[drawn, j], sign * track_eta[drawn, j], ".", color="0.25", ms=4)
    _rim_patch(ax, ref, 1.1 * height)
    # frame the membrane (and the rim): from the axis of revolution only when the membrane
    # comes near it, else from a margin inside the innermost point
    span = rho_max - rho_min
    x_lo = max(0.0, rho_min - 0.12 * span)
    if x_lo < 0.25 * span:
        x_lo = 0.0
        ax.axvline(0.0, color="k", lw=0.6)
    x_hi = rho_max + 0.06 * span
    y_hi = 1.08 * height
    ax.set_aspect("equal")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(-y_hi, y_hi)
    ax.set_xlabel(r"distance from the axis $\rho$ (per $R$)")
    ax.set_ylabel(r"height $\eta$ (per $R$)")
    width = 6.4  # inches; the height follows the frame's aspect (equal scales), plus the legend
    fig.set_size_inches(width, min(9.0, max(3.6, 0.82 * width * 2 * y_hi / (x_hi - x_lo) + 1.5)))
    _outside_legend(fig, (ax,), runs, ncols=4)
    _title(fig, runs, "deformed cross-sections", "6")
    return fig


def fig7_contact_length(runs: list[Run]):
    """Fig. 7: deformed contact length (both halves) against the pressure."""
    if runs[0].rim is None or not runs[0].has("P", "contact_length"):
        return None
    fig, (ax,) = _new_figure(1, size=(6.0, 4.2))
    for run in runs:
        _draw(ax, run, runs, run.path["P"], run.path["contact_length"], "C0",
              _solver_name(run) if len(runs) > 1 else None, smooth=True)
    ax.set_xlabel(r"pressure $P = pR/(C_1 h)$")
    ax.set_ylabel(r"contact length $l_c$ (per $R$, both halves)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    physical_axis(ax, runs[0], "x", "pressure")
    physical_axis(ax, runs[0], "y", "length")
    if len(runs) > 1:
        ax.legend(loc="upper left")
    _title(fig, runs, "contact length against pressure", "7")
    return fig


def fig8_contact_stress(runs: list[Run]):
    """Fig. 8: contact stress sigma_n along the contact region at the saved states."""
    if runs[0].rim is None:
        return None
    sets = _state_sets(runs)
    if not sets:
        return None
    fig, (ax,) = _new_figure(1, size=(6.4, 4.0))
    colors = _state_colors(len(sets))
    theta_lo = math.pi
    for _, steps in sets:
        for i, step in steps.items():
            f = runs[i].state(step)
            in_contact = f["sigma_n"] > 0
            if np.any(in_contact):
                theta_lo = min(theta_lo, float(f["theta"][in_contact].min()))
    window = math.pi - 1.15 * max(math.pi - theta_lo, 0.02)
    for (label, steps), color in zip(sets, colors, strict=True):
        for i, step in steps.items():
            run = runs[i]
            f = run.state(step)
            if not np.any(f["sigma_n"] > 0):
                continue
            shown = f["theta"] >= window
            is_ref = _is_reference(run, runs)
            _draw(ax, run, runs, f["theta"][shown], f["sigma_n"][shown], color,
                  label if is_ref else None, n_markers=20)
    ax.set_xlim(window, math.pi)
    ax.set_ylim(bottom=0)
    _pi_ticks(ax, window, math.pi)
    ax.set_xlabel(r"material coordinate $\theta$ (contact region, inner equator at $\pi$)")
    rim = runs[0].rim or {}
    what = f"compliant rim, $k = {rim['k']:g}$" if "k" in rim else "rigid rim"
    ax.set_ylabel(r"contact stress $\sigma_n$ (per $C_1 h / R$)")
    ax.set_title(what, fontsize=9, loc="left")
    handles, labels = ax.get_legend_handles_labels()
    handles += _solver_handles(runs)
    labels += [h.get_label() for h in _solver_handles(runs)]
    fig.legend(handles, labels, loc="outside right upper")  # beside the axes, off the curves
    _title(fig, runs, "contact stress on the rim", "8")
    return fig


def pressure_volume(runs: list[Run]):
    """The pressure-volume curve (a) and its slope dP/dV from the path tangent (b).

    V is the volume enclosed by the whole torus per R^3, drawn as V / V0 (V0 = 2 pi^2 r^2, the
    undeformed volume); under gas control (a column ``m``) the gas law's curve of the path's
    largest amount of gas, (P + P_a) V = m P_a V0, is drawn too. Pressure extrema (the
    ``pressure_maximum`` events of volume and gas control, the ``limit_point`` of pressure
    control) are marked.
    """
    if not runs[0].has("P", "volume"):
        return None
    fig, (ax1, ax2) = _new_figure(2, size=(7.5, 3.9))
    V0 = 2.0 * math.pi**2 * runs[0].r**2
    for run in runs:
        label = _solver_name(run) if len(runs) > 1 else None
        V = np.asarray(run.path["volume"], dtype=float) / V0
        _draw(ax1, run, runs, V, run.path["P"], "C0", label, smooth=True)
        if run.has("dP_dV"):
            slope = np.asarray(run.path["dP_dV"], dtype=float) * V0
            ok = np.isfinite(slope)
            _draw(ax2, run, runs, V[ok], slope[ok], "C0", label)
    run = runs[0]
    marks = [e for e in run.events if e.get("kind") in ("pressure_maximum", "limit_point")]
    for e in marks:
        step = _event_step(run, e)
        if step is None:
            continue
        row = run.path_row(step)
        ax1.plot(row["volume"] / V0, row["P"], "v" if e["kind"] == "pressure_maximum" else "D",
                 color="C3", ms=6, mfc="none",
                 label="pressure maximum" if e["kind"] == "pressure_maximum" else "limit point")
    load = run.scene.get("load", {})
    if load.get("control") == "gas" and run.has("m"):
        Pa = float(load.get("P_ambient", 101.325))
        m = float(np.nanmax(run.path["m"]))
        v = np.linspace(1.0, float(np.nanmax(run.path["volume"])) / V0, 200)
        ax1.plot(v, m * Pa / v - Pa, color="0.5", lw=0.8, ls="--",
                 label=f"gas law, $m = {m:.4g}$")
    top = max(float(np.nanmax(r.path["P"])) for r in runs)
    ax1.set_ylim(0.0, 1.15 * top if top > 0 else 1.0)  # the path, not the gas law's pole
    ax1.set_xlabel(r"enclosed volume $V / V_0$")
    ax1.set_ylabel(r"pressure $P = pR/(C_1 h)$")
    ax2.axhline(0.0, color="0.6", lw=0.6)
    ax2.set_xlabel(r"enclosed volume $V / V_0$")
    ax2.set_ylabel(r"stiffness $V_0\, dP/dV$")
    physical_axis(ax1, runs[0], "y", "pressure")
    physical_axis(ax1, runs[0], "x", "volume", per=V0)
    physical_axis(ax2, runs[0], "x", "volume", per=V0)
    ax1.set_title("(a)", fontsize=10, loc="left")
    ax2.set_title("(b)", fontsize=10, loc="left")
    _outside_legend(fig, (ax1, ax2), runs, ncols=4)
    fig.fem_torus_meta = {"Title": f"{runs[0].name}: pressure against enclosed volume and the "
                                   "slope dP/dV",
                          "Description": f"scene {runs[0].name}; solvers: "
                                         + ", ".join(_solver_name(r) or "one" for r in runs)}
    return fig


def _event_step(run: Run, event: dict) -> int | None:
    """The step of the path row at an event's P and rho0 (None if there is none)."""
    P, rho0 = event.get("P"), event.get("rho0")
    if P is None or rho0 is None:
        return None
    d = np.abs(np.asarray(run.path["P"]) - P) + np.abs(np.asarray(run.path["rho0"]) - rho0)
    i = int(np.argmin(d))
    return int(run.path["step"][i]) if d[i] <= 1e-9 * (1.0 + abs(P)) else None


#: File stem -> figure function, in the order they are made.
FIGURES = {
    "fig2_pressure_stretch": fig2_pressure_stretch,
    "fig3_meridian": fig3_meridian,
    "fig4_stretch_domain": fig4_stretch_domain,
    "fig5_stress_pressure": fig5_stress_pressure,
    "fig6_cross_sections": fig6_cross_sections,
    "fig7_contact_length": fig7_contact_length,
    "fig8_contact_stress": fig8_contact_stress,
    "pressure_volume": pressure_volume,
}


def make_figures(runs: list[Run]) -> dict:
    """Every figure that makes sense for ``runs`` as ``{file stem: Figure}``.

    Figures of states need saved states; Figs. 7 and 8 need a rim.
    """
    out = {}
    for stem, make in FIGURES.items():
        fig = make(runs)
        if fig is None:
            log.info("%s: skipped (nothing to draw for this folder)", stem)
            continue
        out[stem] = fig
    return out


def plot_folder(folder: str | Path, out_dir: str | Path | None = None,
                fmt: str = "png") -> list[Path]:
    """Write the paper's figures for an output folder.

    Parameters
    ----------
    folder : path-like
        A ``solve``/``shoot`` output folder, or a ``compare`` folder with ``fe/`` and
        ``shooting/``.
    out_dir : path-like, optional
        Where the figures go (default: ``folder``).
    fmt : {"png", "pdf", "svg"}
        PNG at :data:`DPI` dots per inch, or vector PDF / SVG.

    Returns
    -------
    list of Path
        The files written (``fig2_pressure_stretch.png``, ...).
    """
    if fmt not in FORMATS:
        raise InputError(f"--format: must be one of {', '.join(FORMATS)} (got {fmt!r})")
    runs = load_runs(folder)
    out = prepare_out_dir(out_dir if out_dir is not None else folder)
    written = []
    for stem, fig in make_figures(runs).items():
        written.append(save_figure(fig, out / f"{stem}.{fmt}", fmt))
    return written


def save_figure(fig, target: Path, fmt: str = "png") -> Path:
    """Write one figure as :func:`plot_folder` does: :data:`DPI`, the metadata of ``fmt``,
    TrueType fonts in a PDF (:data:`PRINT_RC`). Returns ``target``."""
    import matplotlib

    with matplotlib.rc_context(PRINT_RC):
        fig.savefig(target, format=fmt, dpi=DPI, metadata=_metadata(fig, fmt))
    log.info("wrote %s", target)
    return target


def _metadata(fig, fmt: str) -> dict:
    """The figure's title and description under the keys of the file format."""
    meta = dict(getattr(fig, "fem_torus_meta", {}))
    text = meta.pop("Description", "")
    if fmt == "pdf":
        return {**meta, "Subject": text, "Creator": "fem-torus plot"}
    if fmt == "svg":
        return {**meta, "Description": text, "Creator": "fem-torus plot"}
    return {**meta, "Description": text, "Software": "fem-torus plot"}
