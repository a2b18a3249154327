"""Scene files: one problem description, read from TOML, validated, with defaults.

A scene names only what it needs; every other key takes the default documented here
(``fem-torus scenes --keys`` prints them). Unknown keys, wrong types and out-of-range values
raise :class:`~fem_torus.errors.SceneError` naming the key and what is allowed.

The schema *is* the dataclasses below: each field's ``metadata`` carries its check, its allowed
values and a one-line description, so adding a key means adding one field.

Examples
--------
>>> from fem_torus.scene import load_scene
>>> scene = load_scene("paper-compliant-k20-C0.3", overrides=["rim.k=2500"])
>>> scene.rim.k
2500.0
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import math
import os
import re
import stat
import sys
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import tomli_w

from .errors import SceneError
from .materials import MODEL_KEYS, from_spec
from .units import QUANTITY_KEYS, STRESS_KEYS, quantity_text

log = logging.getLogger(__name__)

__all__ = [
    "Scene",
    "TorusSpec",
    "MaterialSpec",
    "RimSpec",
    "LoadSpec",
    "LANDINGS",
    "LoadParameter",
    "gas_amount",
    "undeformed_volume",
    "PathSpec",
    "OutputSpec",
    "FESpec",
    "ShootingSpec",
    "ModesSpec",
    "UnitsSpec",
    "load_scene",
    "scene_from_dict",
    "scene_to_dict",
    "scene_to_toml",
    "bundled_scenes",
    "apply_overrides",
    "describe_keys",
    "key_choices",
]

_REQUIRED = object()


def _key(default=_REQUIRED, doc="", *, check=None, choices=None):
    """Declare one scene key: its default, a one-line description, a check and allowed values."""
    meta = {"doc": doc, "check": check, "choices": choices, "required": default is _REQUIRED}
    if isinstance(default, list):
        return field(default_factory=lambda d=default: list(d), metadata=meta)
    return field(default=None if default is _REQUIRED else default, metadata=meta)


def _positive(x):
    return None if x > 0 else "must be > 0"


#: the first mesh of fe.accuracy, and the mesh of a scene that fixes nothing else
DEFAULT_ELEMENTS = 128
#: fe.accuracy when neither it nor fe.elements nor fe.mesh is given
DEFAULT_ACCURACY = 1e-6


def _accuracy(x):
    return None if 1e-12 <= x <= 1e-2 else "must be between 1e-12 and 1e-2"


#: stiffest compliant rim: beyond it the penalty is the rigid rim to ~1e-10 relative (the
#: compliant solution approaches the rigid one as 1/k) and its contact layer is ~1e-5 of r wide
MAX_RIM_K = 1e10


def _rim_stiffness(x):
    if not x > 0:
        return "must be > 0"
    if x > MAX_RIM_K:
        return f"must be <= {MAX_RIM_K:g} (a stiffer rim is the rigid one: use rim.kind = 'rigid')"
    return None


def _above_one(x):
    return None if x > 1 else "must be > 1"


def _nonnegative(x):
    return None if x >= 0 else "must be >= 0"


def _grading(x):
    return None if x == -1 or 0 <= x < 1 else "must be -1 (auto) or in [0, 1)"


def _open_unit(x):
    return None if 0 < x < 1 else "must be in the open interval (0, 1)"


def _at_least(n):
    def check(x):
        return None if x >= n else f"must be >= {n}"

    return check


def _all_positive(xs):
    return None if all(x > 0 for x in xs) else "all values must be > 0"


def _mib(count, bytes_each: float = 1.0) -> str:
    """The memory of ``count`` items of ``bytes_each`` bytes in words read at a glance ("about
    12 MB"); ``count`` may be an integer of any size (a TOML integer is unbounded)."""
    try:
        n_bytes = float(count) * bytes_each
    except OverflowError:
        n_bytes = math.inf
    if not n_bytes < 1e15:
        return "more than 1000 TB"
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n_bytes >= size:
            return f"about {n_bytes / size:.3g} {unit}"
    return f"about {n_bytes / 1e3:.3g} kB"


def _shown(value) -> str:
    """``repr`` of a scene value for a message; an integer of more than 20 digits in the form
    ``~1.23e+400`` (a TOML integer has any number of digits)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**20:
        size = abs(value)
        exp = len(str(size)) - 1 if size < 10**4000 else math.floor(math.log10(size))
        lead = size // 10 ** (exp - 2)
        return f"{'-' if value < 0 else ''}~{lead / 100:.3g}e+{exp}"
    if isinstance(value, list):
        items = [_shown(v) for v in value[:8]]
        more = f", ... ({len(value)} values)" if len(value) > 8 else ""
        return "[" + ", ".join(items) + more + "]"
    return repr(value)


# Size limits: each bound keeps one run within a few GB of memory. The estimates are the
# dominant arrays: for the FE solver the band tangent, its factor and the fields of a state on
# the quadrature points (~1.2 kB per unknown); for a revolved VTK surface 3 coordinates and ~20
# fields per vertex; for the saved states a row of ~20 fields per meridian point.
MAX_FE_UNKNOWNS = 2_000_000
FE_BYTES_PER_UNKNOWN = 1200.0
MAX_VTK_N_PHI = 4096
MAX_N_OUTPUT = 200_001
MAX_REQUESTED = 100_000
MAX_STEPS = 1_000_000
MAX_VTK_VERTICES = 20_000_000
VTK_BYTES_PER_VERTEX = 23 * 8.0
#: most parts of ``fe.junction_refinement`` (the automatic refinement's limit too, see
#: :data:`fem_torus.fe.layer.MAX_PARTS`: a layer thinner than 2 / 512 of a base element takes
#: the nodal rim rule)
MAX_JUNCTION_PARTS = 512
#: base elements the junction refinement needs: the 4 it splits and one more
JUNCTION_BASE_ELEMENTS = 5


def _bounded(n_max: int, what: str, bytes_each: float):
    def check(x):
        if x > n_max:
            return (f"must be <= {n_max} ({what}: {_shown(x)} would need {_mib(x, bytes_each)} "
                    "of memory)")
        return None

    return check


def _both(*checks):
    def check(x):
        for c in checks:
            problem = c(x)
            if problem:
                return problem
        return None

    return check


#: smallest pressure of a scene (``output.at_P``, ``shooting.P_first``, half ``path.P_max``):
#: the shooting reference starts its path at the smallest, reached by a homotopy down from a
#: moderate pressure whose cost grows steeply as P falls. Measured (``fem-torus shoot``, the
#: paper's scenes to P_max = 0.5, one core), free: 2 s at 1e-3, 4.5 s at 1e-4, 11 s at 1e-5,
#: 74 s at 1e-6, more than 15 min at 1e-7; with a rim (rigid / compliant k = 20): 3-4 s at
#: 1e-3, 6-13 s at 1e-4, 17-210 s at 1e-5, 170 s / more than 15 min at 1e-6.
MIN_PRESSURE = 1e-6
#: the smallest pressure of a scene with a rim (see :data:`MIN_PRESSURE`)
MIN_PRESSURE_RIM = 1e-4
_MIN_P_REASON = ("the shooting reference's start takes about a minute at 1e-6 and more than 15 "
                 "min at 1e-7")
_MIN_P_RIM_REASON = ("with a rim the shooting reference's start takes up to 4 min at 1e-5 and "
                     "more than 15 min at 1e-6")


def _sci(x: float) -> str:
    """A bound in one-digit scientific notation, as the help text gives it: 1e-6, 2e-4."""
    return re.sub(r"e([+-])0*(\d)", r"e\1\2", f"{x:.0e}")


def _pressure_at_least(low: float, reason: str = _MIN_P_REASON):
    def check(x):
        if not x > 0:
            return "must be > 0"
        if x < low:
            return f"must be >= {_sci(low)} ({reason})"
        return None

    return check


def _requested_P(xs):
    problem = _requested(xs)
    if problem:
        return problem
    low = [x for x in xs if x < MIN_PRESSURE]
    if low:
        return f"every value must be >= {_sci(MIN_PRESSURE)}, {low[0]!r} is not ({_MIN_P_REASON})"
    return None


def _requested(xs):
    if len(xs) > MAX_REQUESTED:
        return (f"at most {MAX_REQUESTED} values (got {len(xs)}; each saved state takes "
                f"{_mib(1025, 20 * 8)})")
    return _all_positive(xs)


@dataclass(frozen=True)
class TorusSpec:
    """Undeformed torus: circular cross-section of radius ``r`` (ring radius = 1)."""

    r: float = _key(0.5, "sectional radius / ring radius, 0 < r < 1", check=_open_unit)


#: default of material.C2 when a Mooney-Rivlin scene omits it
DEFAULT_C2 = 0.3


@dataclass(frozen=True)
class MaterialSpec:
    """Incompressible membrane law, constants in units of the stress unit S (S = C1 for
    Mooney-Rivlin): P = p R / (S h), T = T / (S h). A scene gives only its model's keys
    (:data:`fem_torus.materials.MODEL_KEYS`); the laws are in :mod:`fem_torus.materials`."""

    model: str = _key("mooney-rivlin", "constitutive model; each takes only its own keys below",
                      choices=tuple(MODEL_KEYS))
    C2: float | None = _key(None, f"mooney-rivlin: C2/C1 >= 0 (0 is neo-Hookean; default {DEFAULT_C2})",
                            check=_nonnegative)
    C10: float | None = _key(None, "yeoh: W = C10 x + C20 x^2 + C30 x^3, x = I1 - 3 (default 1: "
                             "neo-Hookean)")
    C20: float | None = _key(None, "yeoh: see C10 (default 0)")
    C30: float | None = _key(None, "yeoh: see C10 (default 0)")
    mu: float | list[float] | None = _key(None, "gent: shear modulus, W = -(mu Jm / 2) ln(1 - (I1 - 3)"
                                          " / Jm) (2 is neo-Hookean at small strain); ogden: the "
                                          "list mu_p, W = sum mu_p / alpha_p (lam1^alpha_p + "
                                          "lam2^alpha_p + lam3^alpha_p - 3)")
    Jm: float | None = _key(None, "gent: limit of I1 - 3 (the path stops before it)", check=_positive)
    alpha: list[float] | None = _key(None, "ogden: the exponents alpha_p, as many as mu")
    wrinkling: str = _key("relaxed", "past the wrinkling onset (path.stop_at_wrinkling = false): "
                          "relaxed (tension field: a wrinkled point carries no hoop or no "
                          "meridional stress, a slack one none) or none (the unrelaxed "
                          "energy, compressive stresses: not physical, flagged)",
                          choices=("relaxed", "none"))
    max_stretch: float | None = _key(None, "the largest stretch the law's constants were fitted "
                                     "to (> 1; the bundled Ogden, Yeoh and Gent scenes give "
                                     "their data's range): the first state with lambda1 or "
                                     "lambda2 above it anywhere on the meridian gives one "
                                     "warning and a stretch_limit event; default none",
                                     check=_above_one)

    def __post_init__(self):
        used = MODEL_KEYS[self.model]
        for name in ("C2", "C10", "C20", "C30", "mu", "Jm", "alpha"):
            if name not in used and getattr(self, name) is not None:
                keys = ", ".join(used) if used else "no constants"
                raise SceneError(f"material.{name}", f"not a key of material.model = "
                                 f"'{self.model}' (it takes {keys})")
        fill = {"mooney-rivlin": {"C2": DEFAULT_C2}, "yeoh": {"C10": 1.0, "C20": 0.0, "C30": 0.0}}
        for name, value in fill.get(self.model, {}).items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.model == "gent":
            for name in ("mu", "Jm"):
                if getattr(self, name) is None:
                    raise SceneError(f"material.{name}", "required for material.model = 'gent'")
            if isinstance(self.mu, list):
                raise SceneError("material.mu", f"must be a number for 'gent' (got {self.mu!r})")
        if self.model == "ogden":
            for name in ("mu", "alpha"):
                if not isinstance(getattr(self, name), list):
                    raise SceneError(f"material.{name}", "required for material.model = 'ogden': "
                                     f"a list of numbers (got {getattr(self, name)!r})")
        problem = from_spec(self).problem()
        if problem:  # named by the first of the model's keys the message names
            found = [(m.start(), name) for name in used if (m := re.search(rf"\b{name}\b", problem))]
            key = min(found)[1] if found else (used[0] if used else "model")
            raise SceneError(f"material.{key}", problem)


@dataclass(frozen=True)
class RimSpec:
    """Cylindrical rim about the axis, radius ``radius`` (default 1 - r, touching the undeformed
    inner equator); omit the table for free inflation."""

    kind: str = _key(doc="rim model", choices=("compliant", "rigid"))
    k: float | None = _key(None, f"distributed rim stiffness (compliant only), 0 < k <= {MAX_RIM_K:g}",
                           check=_rim_stiffness)
    radius: float | None = _key(None, "rim radius a, 0 < a <= 1 - r (default 1 - r: the paper's rim, "
                                "touching the undeformed inner equator; a smaller rim leaves a gap "
                                "that the membrane closes at the touch-down)", check=_positive)

    def radius_of(self, r: float) -> float:
        """The rim radius a for sectional radius ``r`` (``radius``, or 1 - r by default)."""
        return 1.0 - r if self.radius is None else float(self.radius)


#: the default ambient pressure of gas control, in the pressure unit C1 h / R: the atmosphere
#: (101.325 kPa) over C1 h / R = 1 kPa, a tire tube of ring radius R = 300 mm, wall h = 1.5 mm
#: and C1 = 0.2 MPa
P_AMBIENT = 101.325


def undeformed_volume(r: float) -> float:
    """The volume V0 = 2 pi^2 r^2 enclosed by the undeformed torus (the ring radius is 1)."""
    return 2.0 * math.pi**2 * r**2


def gas_amount(P, V, r: float, P_ambient: float):
    """The amount of gas m = (P + P_ambient) V / (P_ambient V0) of a state (1 at the undeformed
    state: P = 0, V = V0; isothermal ideal gas, P the gauge pressure)."""
    return (P + P_ambient) * V / (P_ambient * undeformed_volume(r))


class LoadParameter:
    """The load parameter c of ``load.control`` from a state's P and V (both solvers' own
    controls build on it).

    c = P (``"pressure"``), V (``"volume"``) or m = (P + P_a) V / (P_a V0) (``"gas"``); along
    the path dc/ds from dP/ds and dV/ds: dm/ds = (V dP/ds + (P + P_a) dV/ds) / (P_a V0).

    Parameters
    ----------
    kind : {"pressure", "volume", "gas"}
    r : float
        Sectional radius (the undeformed volume V0 = 2 pi^2 r^2).
    P_ambient : float
        Ambient pressure of gas control (unused otherwise).
    """

    NAMES = {"pressure": "P", "volume": "V", "gas": "m"}
    WORDS = {"pressure": "pressure", "volume": "volume", "gas": "amount of gas"}

    def __init__(self, kind: str, r: float, P_ambient: float):
        self.kind, self.r, self.P_ambient = kind, float(r), float(P_ambient)
        self.V0 = undeformed_volume(r)

    @property
    def name(self) -> str:
        """``"P"``, ``"V"`` or ``"m"``."""
        return self.NAMES[self.kind]

    @property
    def word(self) -> str:
        return self.WORDS[self.kind]

    def of(self, P: float, V: float, quantity: str | None = None) -> float:
        """``quantity`` (``"P"``, ``"V"``, ``"m"``; default: the control's) at (P, V)."""
        quantity = quantity or self.name
        if quantity == "P":
            return float(P)
        return float(V) if quantity == "V" else float(gas_amount(P, V, self.r, self.P_ambient))

    def rate_at(self, P: float, V: float, dP: float, dV: float, quantity: str | None = None) -> float:
        """The rate of ``quantity`` from the rates ``dP``, ``dV`` along the path at (P, V)."""
        quantity = quantity or self.name
        if quantity == "P":
            return dP
        if quantity == "V":
            return dV
        return (dP * V + (P + self.P_ambient) * dV) / (self.P_ambient * self.V0)


#: what a path lands on (``output.at_*``) and ends at (``path.*_max``):
#: (name, output key, path key, path.csv column)
LANDINGS = (("P", "at_P", "P_max", "P"), ("rho0", "at_rho0", "rho0_max", "rho0"),
            ("V", "at_V", "V_max", "volume"), ("m", "at_m", "m_max", "m"))


@dataclass(frozen=True)
class LoadSpec:
    """How the torus is inflated: the quantity the user controls along the path.

    The equilibrium states are the same under every control; the control decides which
    parameter rises monotonically along the path, where its limit points are
    (``limit_point`` events) and what ``path.*_max`` and ``output.at_*`` may name.
    """

    control: str = _key("pressure", "the load parameter: 'pressure' (a pressure reservoir: P), "
                        "'volume' (the enclosed volume V of the whole torus, a test rig) or "
                        "'gas' (a sealed amount m of ideal gas at constant temperature: "
                        "(P + P_ambient) V = m P_ambient V0, V0 = 2 pi^2 r^2 the undeformed "
                        "volume, m = 1 there)", choices=("pressure", "volume", "gas"))
    P_ambient: float | None = _key(None, "gas control only: the ambient (absolute) pressure "
                                   "in the unit of P, C1 h / R (default "
                                   f"{P_AMBIENT:g}: the atmosphere, 101.325 kPa, for a tire tube "
                                   "with R = 300 mm, h = 1.5 mm, C1 = 0.2 MPa, whose unit C1 h / R "
                                   "is 1 kPa)", check=_positive)

    @property
    def ambient(self) -> float:
        """The ambient pressure of gas control (``P_ambient`` or its default)."""
        return P_AMBIENT if self.P_ambient is None else float(self.P_ambient)


@dataclass(frozen=True)
class PathSpec:
    """Where the inflation path ends (at least one of ``P_max``, ``rho0_max``, ``V_max``,
    ``m_max``: the first reached ends it)."""

    P_max: float | None = _key(
        None, f"end the path when P reaches this pressure (>= {_sci(2 * MIN_PRESSURE)}, >= "
        f"{_sci(2 * MIN_PRESSURE_RIM)} with a rim: the shooting path starts at P_max / 2 or lower)",
        check=_pressure_at_least(2 * MIN_PRESSURE, "the shooting path starts at P_max / 2 or lower, "
                                 f"and at least at {_sci(MIN_PRESSURE)}: {_MIN_P_REASON}"))
    rho0_max: float | None = _key(None, "end the path when rho(0) reaches this radius", check=_positive)
    V_max: float | None = _key(None, "end the path when the enclosed volume V reaches this value "
                               "(> the undeformed 2 pi^2 r^2)", check=_positive)
    m_max: float | None = _key(None, "load.control = 'gas' only: end the path when the amount of "
                               "gas m reaches this value (> 1, the undeformed state's)",
                               check=_positive)
    stop_at_wrinkling: bool = _key(False, "end the path at the impending-wrinkling state")
    max_steps: int = _key(2000, "largest number of continuation steps",
                          check=_both(_at_least(1), _bounded(MAX_STEPS, "steps", 20 * 8 * 1025)))


@dataclass(frozen=True)
class OutputSpec:
    """Which states are landed on exactly and what is written."""

    at_P: list[float] = _key(
        [], f"pressures to land on (first crossing); each >= {_sci(MIN_PRESSURE)}, >= "
        f"{_sci(MIN_PRESSURE_RIM)} with a rim: the shooting reference starts its path at the "
        "smallest, and its start takes seconds at 1e-4, minutes at 1e-6 (free) or 1e-5 (a rim) and "
        "more than 15 min at 1e-7 (free) or 1e-6 (compliant rim)", check=_requested_P)
    at_rho0: list[float] = _key([], "outer-equator radii rho(0) to land on", check=_requested)
    at_V: list[float] = _key([], "enclosed volumes V to land on (each > the undeformed 2 pi^2 r^2)",
                             check=_requested)
    at_m: list[float] = _key([], "load.control = 'gas' only: amounts of gas m to land on (each > 1)",
                             check=_requested)
    states: str = _key("requested", "states saved in states.npz", choices=("requested", "all"))
    vtk: bool = _key(False, "write VTK files for the requested states and the path")
    vtk_frames: str = _key("requested", "frames of the VTK time series", choices=("requested", "steps"))
    vtk_n_phi: int = _key(64, "circumferential divisions of the revolved surface",
                          check=_both(_at_least(8), _bounded(MAX_VTK_N_PHI, "divisions",
                                                             1025 * 23 * 8)))


@dataclass(frozen=True)
class FESpec:
    """Finite-element discretisation and path-following controls (read by the FE solver only)."""

    order: int = _key(2, "Lagrange element order", choices=(1, 2, 3))
    elements: int | None = _key(None, "elements of the generated meridian mesh (see fe.grading; "
                                f"at most {MAX_FE_UNKNOWNS // 6} for order 3); given (or fe.mesh), "
                                "it fixes the mesh, else fe.accuracy picks it, from "
                                f"{DEFAULT_ELEMENTS} up", check=_at_least(2))
    mesh: str | None = _key(None, "name of a bundled mesh (package data fem_torus/meshes/) or a "
                            "meshio-readable file")
    grading: float = _key(-1.0, "grading of the generated mesh toward theta = pi: element sizes "
                          "in the ratio (1 + g)/(1 - g) (0: uniform; -1: auto, 0.2 for the rigid "
                          "rim, finer at its contact junction, 0 otherwise)", check=_grading)
    accuracy: float | None = _key(None, "the estimated relative error (path.csv: err_est) every "
                                  "requested state must meet when neither fe.elements nor "
                                  f"fe.mesh is given (default {DEFAULT_ACCURACY:g}): the path is "
                                  f"traced on {DEFAULT_ELEMENTS} elements, and again on a finer "
                                  "mesh until it does", check=_accuracy)
    tol: float = _key(1e-10, "Newton tolerance on the scaled residual and increment", check=_positive)
    max_iter: int = _key(30, "Newton iterations per step", check=_at_least(1))
    error_estimate: bool = _key(False, "estimate every state's error (path.csv: err_est, the "
                                "largest relative error of the compared quantities) by the same "
                                "state solved on the mesh with each element split in two; it "
                                "adds about half the path's time")
    wrinkle_vertex: bool = _key(True, "past the wrinkling onset, each reported state is solved "
                                "again on its mesh with a vertex at every wrinkle-region "
                                "boundary, so relaxed states converge at the element's full "
                                "order (false: the boundary stays inside an element)")
    ds_max: float = _key(0.2, "largest arc-length step (rms change of rho, eta and P)",
                         check=_positive)
    P_start: float | None = _key(None, "pressure of the taut starting state (default: "
                                 "0.6 (1 + C2) / r, at most P_max / 2)", check=_positive)
    P_first: float = _key(0.01, "lowest pressure of the path after the undeformed step 0 "
                          "(lower if output.at_P asks for less)", check=_positive)
    rim_quadrature: str = _key("auto", "compliant-rim integration: Gauss split at the junction"
                               ", nodal (the rigid rim's k -> inf limit), or auto (split unless"
                               " k h^2 > 50 (1 + C2))", choices=("auto", "split", "nodal"))
    contact: str = _key("moving-node", "rigid-rim contact: moving-node (a mesh vertex moves to the"
                        " junction, its theta an unknown: full order) or active-set (the "
                        "contact set is a set of fixed nodes: first order in the contact angle)",
                        choices=("moving-node", "active-set"))
    junction_refinement: int = _key(-1, "compliant rim: -1 (auto): the contact junction is a "
                                    "mesh vertex gliding with it, the elements on both sides "
                                    "graded into the penalty layer of width sqrt((1 + C2) / k) "
                                    "(for k > 16 (1 + C2); orders 1 and 2, else as for parts); "
                                    "m >= 2: split the 4 base elements at the junction into m "
                                    "parts, the refinement following the junction (none for k "
                                    "<= 400 (1 + C2) when auto); 0: none; "
                                    f"at most {MAX_JUNCTION_PARTS}, on at least "
                                    f"{JUNCTION_BASE_ELEMENTS} base elements",
                                    check=_at_least(-1))

    @property
    def n_elements(self) -> int:
        """Elements of the generated mesh: ``fe.elements``, else the first mesh fe.accuracy
        tries."""
        return DEFAULT_ELEMENTS if self.elements is None else int(self.elements)

    @property
    def target_accuracy(self) -> float | None:
        """The accuracy that picks the mesh (None: fe.elements or fe.mesh fixes it)."""
        if self.elements is not None or self.mesh is not None:
            return None
        return DEFAULT_ACCURACY if self.accuracy is None else float(self.accuracy)


@dataclass(frozen=True)
class ShootingSpec:
    """Shooting reference controls (read by the shooting solver only)."""

    method: str = _key("newton", "search for the shooting unknowns", choices=("newton", "nelder-mead"))
    rtol: float = _key(1e-12, "relative tolerance of the ODE integrator", check=_positive)
    atol: float = _key(1e-13, "absolute tolerance of the ODE integrator", check=_positive)
    e_max: float = _key(1e-10, "largest accepted shooting residual", check=_positive)
    n_output: int = _key(513, "meridian points per saved state",
                         check=_both(_at_least(3), _bounded(MAX_N_OUTPUT, "points", 20 * 8)))
    P_first: float = _key(0.01, "pressure of the first state after the undeformed step 0 "
                          f"(lowered to the smallest output.at_P), >= {_sci(MIN_PRESSURE)}, >= "
                          f"{_sci(MIN_PRESSURE_RIM)} with a rim (see output.at_P)",
                          check=_pressure_at_least(MIN_PRESSURE))


#: the largest circumferential wavenumber and number of modes per wavenumber and family
MAX_MODE_N = 64
MAX_MODE_COUNT = 64


def _wavenumbers(ns):
    if not ns:
        return "must list at least one wavenumber"
    if any(n < 0 or n > MAX_MODE_N for n in ns):
        return f"each must be an integer in [0, {MAX_MODE_N}]"
    if len(set(ns)) != len(ns):
        return "must not repeat a wavenumber"
    return None


@dataclass(frozen=True)
class ModesSpec:
    """Small vibrations about the requested states (optional table; ``fem-torus modes``):
    the lowest ``count`` omega^2 of each circumferential wavenumber in ``n`` and each family
    (symmetric and antisymmetric about eta = 0)."""

    n: list[int] = _key([0, 1, 2, 3], "circumferential wavenumbers n of the modes (u ~ cos n phi)",
                        check=_wavenumbers)
    count: int = _key(6, "lowest eigenvalues omega^2 per wavenumber and family",
                      check=_both(_at_least(1), lambda x: None if x <= MAX_MODE_COUNT
                                  else f"must be <= {MAX_MODE_COUNT}"))
    track: bool = _key(False, "follow the lowest omega^2 of each n along the path and locate "
                       "where one crosses zero (events.csv: instability)")


def _stress_keys_doc() -> str:
    by_key: dict[str, list[str]] = {}
    for model, keys in STRESS_KEYS.items():
        for k in keys:
            by_key.setdefault(k, []).append(model)
    return "; ".join(f"units.{k} for {', '.join(models)}" for k, models in by_key.items())


@dataclass(frozen=True)
class UnitsSpec:
    """Physical units (optional table; :mod:`fem_torus.units`): R, h and the stress unit S as
    quantities with units. With it the ends and requested states (path.P_max, path.rho0_max,
    path.V_max, output.at_P, output.at_rho0, output.at_V; also load.P_ambient, rim.radius,
    rim.k, torus.r) may be quantities such as "120 kPa", converted on load (P = p R / (S h),
    lengths / R, volumes / R^3, k R^2 / (S h)); a plain number stays nondimensional."""

    R: str | None = _key(None, "ring radius, a length such as '300 mm' (required with [units]; "
                         "with the table path.P_max, rho0_max, V_max, output.at_P, at_rho0, "
                         "at_V, load.P_ambient, rim.radius, rim.k and torus.r may be quantities "
                         "such as '120 kPa', converted on load; a plain number stays "
                         "nondimensional)")
    h: str | None = _key(None, "wall thickness of the undeformed membrane, a length such as "
                         "'1.5 mm' (required with [units])")
    C1: str | None = _key(None, "mooney-rivlin, neo-hookean: the stress unit S = C1, a stress "
                          "such as '0.2 MPa' (one stress key is required: "
                          f"{_stress_keys_doc()}; units.S for any law)")
    mu: str | None = _key(None, "gent, ogden, neo-hookean: the initial shear modulus mu0 "
                          "(gent: S = mu0 / material.mu; ogden: S = mu0 / (sum mu_p alpha_p / "
                          "2); neo-hookean: S = mu0 / 2)")
    C10: str | None = _key(None, "yeoh: the physical C10; S = C10 / material.C10")
    S: str | None = _key(None, "any law: the stress unit S itself (every material constant is "
                         "in units of it)")
    pressure: str | None = _key(None, "display unit of the physical pressure columns (default: "
                                "the unit of the scene's first pressure, else kPa)")
    length: str | None = _key(None, "display unit of the physical lengths and thicknesses "
                              "(default: the unit of the scene's first length, else mm)")
    volume: str | None = _key(None, "display unit of the physical volume (default: the unit of "
                              "the scene's first volume, else L)")
    stress: str | None = _key(None, "display unit of the true stresses (default: the unit of "
                              "the stress key)")


_TABLES: dict[str, type] = {
    "torus": TorusSpec,
    "material": MaterialSpec,
    "rim": RimSpec,
    "load": LoadSpec,
    "path": PathSpec,
    "output": OutputSpec,
    "fe": FESpec,
    "shooting": ShootingSpec,
    "units": UnitsSpec,
    "modes": ModesSpec,
}


@dataclass(frozen=True)
class Scene:
    """One problem: torus, material, optional rim, path end, outputs and solver controls.

    ``rim`` is ``None`` for free inflation. Build one with :func:`load_scene` or
    :func:`scene_from_dict`, never by hand-filled dictionaries, so that it is validated.
    """

    name: str
    torus: TorusSpec
    material: MaterialSpec
    rim: RimSpec | None
    load: LoadSpec
    path: PathSpec
    output: OutputSpec
    fe: FESpec
    shooting: ShootingSpec
    units: UnitsSpec | None = None
    modes: ModesSpec | None = None

    @property
    def modes_spec(self) -> ModesSpec:
        """The ``[modes]`` table, or its defaults when the scene has none."""
        return ModesSpec() if self.modes is None else self.modes

    @property
    def rim_radius(self) -> float | None:
        """The rim radius a (``rim.radius``, default 1 - r); None for free inflation."""
        return None if self.rim is None else self.rim.radius_of(self.torus.r)

    def replace(self, **changes: Any) -> Scene:
        """A validated copy with dotted-key changes, e.g. ``scene.replace(**{"rim.k": 100.0})``."""
        raw = scene_to_dict(self)
        # fe.mesh and fe.elements are alternatives: the one changed replaces the other
        if "fe.mesh" in changes and "fe.elements" not in changes:
            raw["fe"].pop("elements", None)
            if "fe.grading" not in changes:
                raw["fe"].pop("grading", None)
        if "fe.elements" in changes and "fe.mesh" not in changes:
            raw["fe"].pop("mesh", None)
        # a fixed mesh replaces the accuracy that picks one, and the other way round
        if ("fe.elements" in changes or "fe.mesh" in changes) and "fe.accuracy" not in changes:
            raw["fe"].pop("accuracy", None)
        if "fe.accuracy" in changes and not {"fe.elements", "fe.mesh"} & set(changes):
            raw["fe"].pop("elements", None)
            raw["fe"].pop("mesh", None)
        for dotted, value in changes.items():
            _set_dotted(raw, dotted, value)
        return scene_from_dict(raw)


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


def _suggest(word: str, allowed) -> str:
    lowered = {a.lower(): a for a in allowed}
    close = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    hint = f"; did you mean '{lowered[close[0]]}'?" if close else ""
    return f"unknown key (allowed: {', '.join(allowed)}){hint}"


def _type_name(tp) -> str:
    args = [a for a in get_args(tp) if a is not type(None)]
    if get_origin(tp) is list:
        return f"a list of {_type_name(args[0])}s"
    if args:
        return _type_name(args[0])
    return {float: "number", int: "integer", bool: "boolean", str: "string"}.get(tp, str(tp))


def _coerce(key: str, value: Any, tp):
    """Convert a TOML value to the declared type or raise a SceneError naming ``key``."""
    args = [a for a in get_args(tp) if a is not type(None)]
    if get_origin(tp) is list:
        if not isinstance(value, list):
            raise SceneError(key, f"must be {_type_name(tp)} (got {_shown(value)})")
        return [_coerce(f"{key}[{i}]", v, args[0]) for i, v in enumerate(value)]
    lists = [a for a in args if get_origin(a) is list]
    if lists:  # list[X] | None, or X | list[X] (a number or a list of numbers)
        others = [a for a in args if get_origin(a) is not list]
        return _coerce(key, value, lists[0] if isinstance(value, list) or not others else others[0])
    if args:  # Optional[X]
        tp = args[0]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SceneError(key, f"must be a number (got {_shown(value)})")
        try:
            number = float(value)
        except OverflowError:  # a TOML integer has no size limit, a float ends near 1.8e308
            raise SceneError(key, f"must be a finite number, at most {sys.float_info.max:.3g} in size "
                             f"(got {_shown(value)})") from None
        if not math.isfinite(number):
            raise SceneError(key, f"must be finite (got {value!r})")
        return number
    if tp is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(key, f"must be an integer (got {_shown(value)})")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise SceneError(key, f"must be true or false (got {_shown(value)})")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise SceneError(key, f"must be a string (got {_shown(value)})")
        return value
    raise TypeError(f"unsupported scene type {tp!r}")  # pragma: no cover - schema bug


def _build_table(table: str, cls: type, raw: Any):
    if not isinstance(raw, dict):
        raise SceneError(table, f"must be a table [{table}] (got {raw!r})")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    types = _resolve_types(cls)
    values = {}
    for name, value in raw.items():
        key = f"{table}.{name}"
        if name not in fields:
            raise SceneError(key, _suggest(name, fields))
        value = _coerce(key, value, types[name])
        meta = fields[name].metadata
        if meta["choices"] is not None and value not in meta["choices"]:
            allowed = ", ".join(repr(c) for c in meta["choices"])
            raise SceneError(key, f"must be one of {allowed} (got {_shown(value)})")
        if meta["check"] is not None and value is not None:
            problem = meta["check"](value)
            if problem:
                raise SceneError(key, f"{problem} (got {_shown(value)})")
        values[name] = value
    for name, f in fields.items():
        if f.metadata["required"] and name not in values:
            raise SceneError(f"{table}.{name}", f"required ({f.metadata['doc']})")
    return cls(**values)


_TYPE_CACHE: dict[type, dict[str, Any]] = {}


def _resolve_types(cls: type) -> dict[str, Any]:
    if cls not in _TYPE_CACHE:
        _TYPE_CACHE[cls] = get_type_hints(cls)
    return _TYPE_CACHE[cls]


def scene_from_dict(raw: dict, *, default_name: str = "scene") -> Scene:
    """Validate a scene given as a (TOML-like) dictionary and fill in the defaults.

    Parameters
    ----------
    raw : dict
        Top-level ``name`` and the tables ``torus``, ``material``, ``rim``, ``path``,
        ``output``, ``fe``, ``shooting`` (all optional but ``path``).
    default_name : str
        Name used when ``raw`` has none (the file stem, for a file).

    Raises
    ------
    SceneError
        Naming the first offending key.
    """
    if not isinstance(raw, dict):
        raise SceneError("", "a scene must be a TOML table")
    allowed = ["name", *_TABLES]
    for top in raw:
        if top not in allowed:
            raise SceneError(top, _suggest(top, allowed))
    name = raw.get("name", default_name)
    _check_name(name)
    if "path" not in raw:
        raise SceneError("path", "required: give one or more of path.P_max, path.rho0_max, "
                         "path.V_max, path.m_max")
    raw = _with_units(raw)
    parts = {}
    for table, cls in _TABLES.items():
        if table in ("rim", "units", "modes") and table not in raw:
            parts[table] = None
            continue
        parts[table] = _build_table(table, cls, raw.get(table, {}))
    scene = Scene(name=name, **parts)
    _check_consistency(scene, raw)
    return scene


def _with_units(raw: dict) -> dict:
    """The scene with its quantities converted to nondimensional values (:mod:`fem_torus.units`,
    which imports pint only here, for a scene with ``[units]``); without ``[units]`` the scene
    as it is, and a quantity with units at a key is an error naming it."""
    if "units" not in raw:
        for dotted in QUANTITY_KEYS:
            table, name = dotted.split(".")
            values = raw.get(table)
            if isinstance(values, dict) and quantity_text(values.get(name)):
                value, key = values[name], dotted
                if isinstance(value, list):
                    i = next(i for i, v in enumerate(value) if isinstance(v, str))
                    value, key = value[i], f"{dotted}[{i}]"
                raise SceneError(key, f"must be a number (got {_shown(value)}): a quantity with "
                                 "units such as '120 kPa' needs a [units] table (units.R, units.h "
                                 "and the stress unit, units.C1 for Mooney-Rivlin; fem-torus "
                                 "scenes --keys)")
        return raw
    from .units import convert_scene

    if isinstance(raw["units"], dict):
        for name, value in raw["units"].items():
            display = name in ("pressure", "length", "volume", "stress")
            if not isinstance(value, str) and name in UnitsSpec.__dataclass_fields__:
                what = "a unit, a string such as 'kPa'" if display else ("a quantity with units, "
                                                                         "a string such as '300 mm'")
                raise SceneError(f"units.{name}", f"must be {what} (got {_shown(value)})")
    spec = _build_table("units", UnitsSpec, raw["units"])
    material = _build_table("material", MaterialSpec, raw.get("material", {}))
    return convert_scene(raw, spec, material)


def _check_name(name) -> None:
    """A scene name is used as a folder and file name: one plain path component."""
    if not isinstance(name, str) or not name.strip():
        raise SceneError("name", f"must be a non-empty string (got {name!r})")
    bad = next((c for c in name if ord(c) < 32 or ord(c) == 127), None)
    if bad is not None:
        raise SceneError("name", f"must not contain control characters (got {name!r})")
    if "/" in name or "\\" in name or name in (".", "..") or name != name.strip():
        raise SceneError("name", "must be a plain file name: no '/' or '\\', not '.' or '..', "
                         f"no leading or trailing blanks (got {name!r}); it names the output "
                         "folder")
    if len(name.encode("utf-8")) > 200:
        raise SceneError("name", f"must be at most 200 bytes long (got {len(name.encode())})")


def _check_consistency(scene: Scene, raw: dict) -> None:
    """Checks that involve more than one key."""
    path, out, rim = scene.path, scene.output, scene.rim
    if all(v is None for v in (path.P_max, path.rho0_max, path.V_max, path.m_max)):
        raise SceneError("path", "give one or more of path.P_max, path.rho0_max, path.V_max, "
                         "path.m_max: the path needs an end")
    _check_control(scene)
    if rim is not None:
        if rim.kind == "compliant" and rim.k is None:
            raise SceneError("rim.k", "required for rim.kind = 'compliant' (a stiffness > 0)")
        if rim.kind == "rigid" and rim.k is not None:
            raise SceneError("rim.k", "only for rim.kind = 'compliant'; a rigid rim has no stiffness")
        hole = 1.0 - scene.torus.r
        if rim.radius is not None and not rim.radius <= hole:
            raise SceneError("rim.radius", f"must be in (0, 1 - r = {hole:g}] (got {rim.radius!r}): a "
                             "rim wider than the undeformed hole would need a mounted, non-taut "
                             "state at P = 0, which is out of scope")
    if rim is not None:
        _check_rim_pressures(scene)
    rho0_undeformed = 1.0 + scene.torus.r
    if path.rho0_max is not None and path.rho0_max <= rho0_undeformed:
        raise SceneError(
            "path.rho0_max",
            f"must exceed the undeformed outer radius 1 + r = {rho0_undeformed:g} "
            f"(got {path.rho0_max!r})",
        )
    if path.P_max is not None:
        for P in out.at_P:
            if P > path.P_max:
                raise SceneError("output.at_P", f"{P!r} lies beyond path.P_max = {path.P_max!r}")
    for rho0 in out.at_rho0:
        if rho0 <= rho0_undeformed:
            raise SceneError(
                "output.at_rho0",
                f"{rho0!r} must exceed the undeformed outer radius 1 + r = {rho0_undeformed:g}",
            )
        if path.rho0_max is not None and rho0 > path.rho0_max:
            raise SceneError(
                "output.at_rho0", f"{rho0!r} lies beyond path.rho0_max = {path.rho0_max!r}"
            )
    if rim is not None and rim.kind == "rigid" and scene.fe.order == 3:
        raise SceneError(
            "fe.order",
            "the rigid rim's active set acts on nodal values: use fe.order = 1 or 2 (got 3)",
        )
    fe_raw = raw.get("fe", {})
    if "mesh" in fe_raw and "elements" in fe_raw:
        raise SceneError("fe.mesh", "give fe.mesh or fe.elements, not both")
    if "accuracy" in fe_raw and ("mesh" in fe_raw or "elements" in fe_raw):
        raise SceneError("fe.accuracy", "picks the mesh: give fe.accuracy, or fe.elements or "
                         "fe.mesh to fix the mesh, not both")
    if "mesh" in fe_raw and "grading" in fe_raw:
        raise SceneError("fe.grading", "grades the generated mesh (fe.elements); fe.mesh names a "
                         "mesh of its own: give one of them")
    unknowns = 2 * (scene.fe.order * scene.fe.n_elements + 1)
    if unknowns > MAX_FE_UNKNOWNS:
        most = (MAX_FE_UNKNOWNS // 2 - 1) // scene.fe.order
        raise SceneError(
            "fe.elements",
            f"must be <= {most} for fe.order = {scene.fe.order} (got {_shown(scene.fe.n_elements)}: "
            f"{_shown(unknowns)} unknowns would need {_mib(unknowns, FE_BYTES_PER_UNKNOWN)} of "
            "memory)")
    _check_junction_refinement(scene)
    if out.vtk:
        # the revolved surface: one vertex per meridian point and division, per state written
        points = max(scene.shooting.n_output,
                     0 if scene.fe.mesh is not None else scene.fe.order * scene.fe.n_elements + 1)
        vertices = points * out.vtk_n_phi
        if vertices > MAX_VTK_VERTICES:
            raise SceneError(
                "output.vtk_n_phi",
                f"{out.vtk_n_phi} divisions of {points} meridian points make {vertices} vertices "
                f"per VTK surface, {_mib(vertices, VTK_BYTES_PER_VERTEX)} of memory (at "
                f"most {MAX_VTK_VERTICES}): lower output.vtk_n_phi or the resolution")


def _check_control(scene: Scene) -> None:
    """The keys of volume and gas control: ends and requested states above the undeformed
    state's volume V0 and gas amount 1, ``m`` and ``P_ambient`` under gas control only."""
    path, out, load = scene.path, scene.output, scene.load
    gas = load.control == "gas"
    if load.P_ambient is not None and not gas:
        raise SceneError("load.P_ambient", f"only for load.control = 'gas' (got load.control = "
                         f"{load.control!r})")
    if not gas:
        for key, given in (("path.m_max", path.m_max is not None), ("output.at_m", bool(out.at_m))):
            if given:
                raise SceneError(key, "the amount of gas m is the load parameter of load.control = "
                                 f"'gas' only (got load.control = {load.control!r})")
    V0 = undeformed_volume(scene.torus.r)
    for key, end, values, low, what in (
            ("V", path.V_max, out.at_V, V0, f"the undeformed volume 2 pi^2 r^2 = {V0:.10g}"),
            ("m", path.m_max, out.at_m, 1.0, "1, the undeformed state's amount of gas")):
        if end is not None and not end > low:
            raise SceneError(f"path.{key}_max", f"must exceed {what} (got {end!r})")
        for v in values:
            if not v > low:
                raise SceneError(f"output.at_{key}", f"{v!r} must exceed {what}")
            if end is not None and v > end:
                raise SceneError(f"output.at_{key}", f"{v!r} lies beyond path.{key}_max = {end!r}")


def _check_rim_pressures(scene: Scene) -> None:
    """The smallest pressures of a scene with a rim: :data:`MIN_PRESSURE_RIM` (the shooting
    reference's start is slower with a rim than without, see :data:`MIN_PRESSURE`)."""
    low = MIN_PRESSURE_RIM
    below = [P for P in scene.output.at_P if P < low]
    if below:
        raise SceneError("output.at_P", f"every value must be >= {_sci(low)} with a rim, "
                         f"{below[0]!r} is not ({_MIN_P_RIM_REASON})")
    if scene.shooting.P_first < low:
        raise SceneError("shooting.P_first", f"must be >= {_sci(low)} with a rim (got "
                         f"{scene.shooting.P_first!r}; {_MIN_P_RIM_REASON})")
    if scene.path.P_max is not None and scene.path.P_max < 2 * low:
        raise SceneError("path.P_max", f"must be >= {_sci(2 * low)} with a rim (got "
                         f"{scene.path.P_max!r}; the shooting path starts at P_max / 2 or lower: "
                         f"{_MIN_P_RIM_REASON})")


def _check_junction_refinement(scene: Scene) -> None:
    """``fe.junction_refinement`` against the mesh: at most :data:`MAX_JUNCTION_PARTS` parts,
    and a generated mesh with the 5 base elements the refinement needs when it refines.

    The refinement (:mod:`fem_torus.fe.layer`) splits 4 base elements (one before the contact
    junction, three after it) into m parts each: 4 (m - 1) more elements; it acts on a
    compliant rim only. A mesh file's elements are counted when it is read (the FE solver then
    refuses a mesh of fewer than 5).
    """
    fe, rim = scene.fe, scene.rim
    m = fe.junction_refinement
    refined = rim is not None and rim.kind == "compliant" and fe.mesh is None and m > 1
    if m > MAX_JUNCTION_PARTS or (refined and 2 * (fe.order * (fe.n_elements + 4 * (m - 1)) + 1)
                                  > MAX_FE_UNKNOWNS):
        base = None if fe.mesh is not None else fe.n_elements
        elements = (base if base is not None else 0) + 4 * (m - 1)
        unknowns = 2 * (fe.order * elements + 1)
        size = (f"{_shown(elements)} elements" if base is not None
                else f"{_shown(4 * (m - 1))} more elements")
        raise SceneError(
            "fe.junction_refinement",
            f"must be -1 (auto), 0 (none) or 2 to {MAX_JUNCTION_PARTS} parts per refined element "
            f"(the automatic refinement's limit; a thinner contact layer takes the nodal rim rule)"
            f", with at most {MAX_FE_UNKNOWNS} unknowns (got {_shown(m)}: {size}, "
            f"{_shown(unknowns)} unknowns, {_mib(unknowns, FE_BYTES_PER_UNKNOWN)} of memory)")
    if rim is None or rim.kind != "compliant" or fe.mesh is not None:
        return
    if fe.n_elements >= JUNCTION_BASE_ELEMENTS:
        return
    if m == -1:
        m = _auto_refinement(scene)
        if m <= 1:
            return
        what = f"fe.junction_refinement = -1 (auto) refines this rim ({m} parts)"
    elif m > 1:
        what = f"fe.junction_refinement = {m}"
    else:
        return
    raise SceneError(
        "fe.elements",
        f"must be >= {JUNCTION_BASE_ELEMENTS} when {what}: the refinement splits the 4 base "
        f"elements at the contact junction, 1 before it and 3 after (got {fe.n_elements}); give "
        f"fe.elements >= {JUNCTION_BASE_ELEMENTS} or fe.junction_refinement = 0")


def _auto_refinement(scene: Scene) -> int:
    """The parts of ``fe.junction_refinement = -1`` on the scene's generated mesh."""
    from .fe.layer import default_refinement  # the FE package only for this rare check
    from .fe.mesh import graded_points, uniform_points

    fe = scene.fe
    grading = fe.grading if fe.grading >= 0 else 0.0  # auto: uniform for the compliant rim
    x = graded_points(fe.n_elements, grading) if grading > 0 else uniform_points(fe.n_elements)
    law = from_spec(scene.material)
    return default_refinement(scene.rim.k, law.modulus, float(max(x[1:] - x[:-1])), fe.order)


# --------------------------------------------------------------------------------------------
# reading, overrides, writing
# --------------------------------------------------------------------------------------------


def _scene_dir():
    return resources.files("fem_torus") / "scenes"


def bundled_scenes() -> dict[str, str]:
    """Names of the bundled scenes and their one-line descriptions (first comment line)."""
    out = {}
    for entry in sorted(_scene_dir().iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            first = entry.read_text(encoding="utf-8").splitlines()[0]
            out[entry.name[:-5]] = first.lstrip("# ").strip() if first.startswith("#") else ""
    return out


#: Python reads an integer of at most this many digits (``sys.get_int_max_str_digits``)
_MAX_DIGITS_NOTE = "an integer of more than 4300 digits (no scene key takes one)"


def _parse_value(text: str, key: str = "--set"):
    """A ``--set`` value: any TOML value (``2500``, ``[1, 2]``, ``true``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except ValueError:  # an integer beyond Python's conversion limit
        raise SceneError(key, _MAX_DIGITS_NOTE) from None


def _set_dotted(raw: dict, dotted: str, value) -> None:
    parts = dotted.split(".")
    if len(parts) == 1:
        raw[parts[0]] = value
        return
    if len(parts) != 2 or not all(parts):
        raise SceneError(dotted, "use table.key, e.g. rim.k")
    table = raw.setdefault(parts[0], {})
    if not isinstance(table, dict):
        raise SceneError(parts[0], "is not a table")
    table[parts[1]] = value


def apply_overrides(raw: dict, overrides: list[str] | None) -> dict:
    """Apply ``table.key=value`` overrides (as given to ``--set``) to a raw scene dictionary."""
    for item in overrides or []:
        if "=" not in item:
            raise SceneError("--set", f"expected table.key=value (got {item!r})")
        dotted, text = item.split("=", 1)
        _set_dotted(raw, dotted.strip(), _parse_value(text.strip(), dotted.strip()))
    return raw


MAX_SCENE_BYTES = 1_000_000


def _read_scene_file(path: Path, shown: str) -> str:
    """The text of a scene file: a regular file of UTF-8 text, at most 1 MB."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise SceneError("scene", f"no such scene file: {shown}") from None
    except OSError as exc:
        raise SceneError("scene", f"cannot read {shown} ({exc.strerror or exc})") from None
    if stat.S_ISDIR(info.st_mode):
        raise SceneError("scene", f"{shown} is a folder, not a scene file (give a .toml file "
                         "or a bundled scene name)")
    if not stat.S_ISREG(info.st_mode):
        raise SceneError("scene", f"{shown} is not a regular file (a scene is a .toml file)")
    if info.st_size > MAX_SCENE_BYTES:
        raise SceneError("scene", f"{shown} is {info.st_size} bytes; a scene file is at most "
                         f"{MAX_SCENE_BYTES} bytes")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_SCENE_BYTES + 1)
    except OSError as exc:
        raise SceneError("scene", f"cannot read {shown} ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError("scene", f"{shown} is not UTF-8 text (byte {data[exc.start]:#04x} at "
                         f"offset {exc.start})") from None


def _long_integer_at(text: str) -> tuple[str, int]:
    """The dotted key ("" when not found) and line of the first integer of > 4300 digits."""
    table = ""
    for number, line in enumerate(text.splitlines(), 1):
        head = re.match(r"\s*\[\s*([A-Za-z0-9_.-]+)\s*\]", line)
        if head:
            table = head.group(1)
        if re.search(r"\d{4301}", line.replace("_", "")):
            name = re.match(r"\s*([A-Za-z0-9_-]+)\s*=", line)
            key = f"{table}.{name.group(1)}" if name and table else (name.group(1) if name else "")
            return key, number
    return "", 0


def load_scene(source: str | Path, overrides: list[str] | None = None) -> Scene:
    """Read a scene from a ``.toml`` file or a bundled scene name, apply overrides, validate.

    Parameters
    ----------
    source : str or Path
        A path to a TOML file, or the name of a bundled scene (``fem-torus scenes`` lists them).
        A name ending in ``.toml`` is always a file; any other name of a bundled scene is
        that scene, even where a file or folder of that name exists (e.g. the output folder
        of an earlier run); other names are files.
    overrides : list of str, optional
        ``"table.key=value"`` items applied before validation.
    """
    text_source = os.fspath(source)
    if "\x00" in text_source:
        raise SceneError("scene", f"the scene name contains a NUL character ({text_source!r})")
    source_path = Path(text_source)
    names = bundled_scenes()
    if source_path.suffix != ".toml" and text_source in names:
        if source_path.exists():
            log.info("scene %r: the bundled scene (the %s of that name here is not read; give "
                     "a path ending in .toml to read a file)", text_source,
                     "folder" if source_path.is_dir() else "file")
        else:
            log.info("scene %r: the bundled scene", text_source)
        text = (_scene_dir() / f"{text_source}.toml").read_text(encoding="utf-8")
        stem = text_source
    elif source_path.suffix == ".toml" or source_path.exists():
        text = _read_scene_file(source_path, text_source)
        stem = source_path.stem
        log.info("scene %r: the file %s", text_source, source_path)
    else:
        close = difflib.get_close_matches(text_source, list(names), n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise SceneError(
            "scene", f"'{text_source}' is neither a .toml file nor a bundled scene "
            f"(bundled: {', '.join(names)}){hint}"
        )
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("scene", f"{text_source} is not valid TOML: {exc}") from None
    except ValueError:  # an integer beyond Python's conversion limit
        key, line = _long_integer_at(text)
        raise SceneError(key or "scene", f"{_MAX_DIGITS_NOTE}, {text_source} line {line}") from None
    return scene_from_dict(apply_overrides(raw, overrides), default_name=stem)


def scene_to_dict(scene: Scene) -> dict:
    """The resolved scene (every default filled in) as a TOML-ready dictionary."""
    out: dict[str, Any] = {"name": scene.name}
    for table in _TABLES:
        spec = getattr(scene, table)
        if spec is None:
            continue
        out[table] = {k: v for k, v in dataclasses.asdict(spec).items() if v is not None}
    if scene.fe.mesh is not None:  # the mesh sets the elements: writing both would not load
        out["fe"].pop("elements", None)
        out["fe"].pop("grading", None)
    return out


def scene_to_toml(scene: Scene) -> str:
    """The resolved scene as TOML text (what ``scene.toml`` in an output folder holds)."""
    return tomli_w.dumps(scene_to_dict(scene))


def key_choices(dotted: str) -> tuple:
    """The allowed values of a scene key with a fixed set of them (``"shooting.method"``).

    Raises
    ------
    KeyError
        When there is no such key or it has no fixed set of values.
    """
    table, _, name = dotted.partition(".")
    fields = {f.name: f for f in dataclasses.fields(_TABLES[table])}
    choices = fields[name].metadata["choices"]
    if not choices:
        raise KeyError(f"{dotted} has no fixed set of values")
    return tuple(choices)


def describe_keys() -> list[tuple[str, str, str]]:
    """Every scene key as ``(dotted name, default, description)`` rows, for the CLI."""
    rows = [("name", "file stem", "optional; used in titles and file names")]
    for table, cls in _TABLES.items():
        for f in dataclasses.fields(cls):
            meta = f.metadata
            if meta["required"]:
                default = "required"
            elif f.default_factory is not dataclasses.MISSING:
                default = repr(f.default_factory())
            else:
                default = repr(f.default)
            doc = meta["doc"]
            if meta["choices"]:
                doc += " (" + " | ".join(repr(c) for c in meta["choices"]) + ")"
            rows.append((f"{table}.{f.name}", default, doc))
    return rows
