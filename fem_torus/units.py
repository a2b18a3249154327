"""Physical units of a scene: the ``[units]`` table, quantities with units, physical columns.

Everything the solvers compute is nondimensional: lengths per ring radius R, pressures per
S h / R, stress resultants per S h, stresses per S, volumes per R^3 (S the stress unit of the
law, S = C1 for Mooney-Rivlin; README, "The model"). A scene with a ``[units]`` table gives R,
the wall thickness h and S as quantities with units::

    [units]
    R = "300 mm"
    h = "1.5 mm"
    C1 = "0.2 MPa"        # the law's stress unit (mu, C10 or S for other laws)

and may then give the ends and requested states of the path as quantities
(``path.P_max = "120 kPa"``, ``output.at_rho0 = ["450 mm"]``, ``path.V_max = "0.1 m^3"``, ...,
:data:`QUANTITY_KEYS`). They are converted when the scene is read,

.. math::

    P = \\frac{p R}{S h}, \\qquad \\rho_0 = \\frac{\\rho_0^{phys}}{R}, \\qquad
    V = \\frac{V^{phys}}{R^3}, \\qquad k = \\frac{k^{phys} R^2}{S h}, \\qquad
    r = \\frac{r^{phys}}{R},

so the solvers see exactly the nondimensional scene. Units are parsed and their factors to SI
taken from pint (imported only here, and only when a scene has ``[units]``); the product of
magnitudes and factors is formed in decimal arithmetic (40 digits) from the decimal text of
the magnitude and pint's factor to 15 significant digits, and rounded to a float once, so
decimal data convert to the decimal result: 120 kPa * 300 mm / (0.2 MPa * 1.5 mm) is exactly
120.0, the float a nondimensional twin of the scene writes.

The result stage (:mod:`fem_torus.pipeline`) adds to every state the true stresses and the wall
thickness (:func:`stress_columns`, with or without units) and, with units, the physical
columns (:meth:`UnitSystem.columns`).

The stress unit of each law (:data:`STRESS_KEYS`): ``C1`` for Mooney-Rivlin and neo-Hookean
(S = C1), ``mu`` the initial shear modulus mu0 for Gent (S = mu0 / material.mu), Ogden
(S = mu0 / (sum mu_p alpha_p / 2)) and neo-Hookean (S = mu0 / 2), ``C10`` for Yeoh
(S = C10 / material.C10), and ``S`` itself for every law.
"""

from __future__ import annotations

import functools
import logging
import math
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation, localcontext
from typing import TYPE_CHECKING

from .errors import SceneError

if TYPE_CHECKING:  # (numpy on first use: the scene format imports this module)
    import numpy as np

log = logging.getLogger(__name__)

__all__ = [
    "QUANTITY_KEYS",
    "STRESS_KEYS",
    "UnitSystem",
    "registry",
    "quantity_text",
    "convert_scene",
    "unit_system",
    "wall_stretch",
    "stress_columns",
    "stress_fields",
]

#: the scene keys that take a quantity with units under ``[units]``, and its kind
QUANTITY_KEYS = {
    "path.P_max": "pressure",
    "output.at_P": "pressure",
    "load.P_ambient": "pressure",
    "path.rho0_max": "length",
    "output.at_rho0": "length",
    "rim.radius": "length",
    "torus.r": "length",
    "path.V_max": "volume",
    "output.at_V": "volume",
    "rim.k": "stiffness",
}

#: the name of the stress unit in ``[units]`` for each ``material.model`` (``units.S`` is
#: accepted for every law)
STRESS_KEYS = {
    "mooney-rivlin": ("C1",),
    "neo-hookean": ("C1", "mu"),
    "yeoh": ("C10",),
    "gent": ("mu",),
    "ogden": ("mu",),
}
#: every stress key of the ``[units]`` table
STRESS_NAMES = ("C1", "mu", "C10", "S")

#: the dimension of each kind of quantity (pint's dimension names) and an example
_KINDS = {
    "length": ("[length]", "'300 mm'"),
    "pressure": ("[pressure]", "'120 kPa'"),
    "volume": ("[length] ** 3", "'0.1 m^3'"),
    "stiffness": ("[pressure] / [length]", "'0.07 N/mm^3'"),
    "stress": ("[pressure]", "'0.2 MPa'"),
}
#: dimensions named in messages besides the kinds
_NAMED = {"[length] ** 2": "an area", "[force]": "a force", "[mass]": "a mass", "[time]": "a time",
          "[temperature]": "a temperature"}
#: display units when neither the table nor the scene's own values name one
_DEFAULT_DISPLAY = {"pressure": "kPa", "length": "mm", "volume": "L"}
#: the gas control's default ambient pressure, the atmosphere
ATMOSPHERE = "101.325 kPa"

_NUMBER = re.compile(r"\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")
_DIGITS = 40


@functools.cache
def registry():
    """pint's unit registry (made once, on the first scene with ``[units]``)."""
    import pint  # a scene without [units] never imports it

    return pint.UnitRegistry()


def quantity_text(value) -> bool:
    """Whether a scene value is (or a list holds) text, i.e. a quantity with units."""
    if isinstance(value, list):
        return any(isinstance(v, str) for v in value)
    return isinstance(value, str)


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _what(dimensionality) -> str:
    """A dimension in words for a message ("a length", "dimensionless", "of dimension ...")."""
    ureg = registry()
    if str(dimensionality) in ("", "dimensionless"):
        return "dimensionless"
    for kind in ("length", "pressure", "volume", "stiffness"):
        if dimensionality == ureg.get_dimensionality(_KINDS[kind][0]):
            return f"a {kind}"
    for dim, name in _NAMED.items():
        if dimensionality == ureg.get_dimensionality(dim):
            return name
    return f"of dimension {dimensionality}"


def _unit(key: str, text: str, kind: str, shown: str | None = None):
    """A unit expression ("kPa", "m^3") of the given kind, or a SceneError naming ``key``
    (``shown``: the value to name in the message, the unit's text by default)."""
    ureg = registry()
    dimension, example = _KINDS[kind]
    shown = text if shown is None else shown
    if not text:
        raise SceneError(key, f"{shown!r} needs a unit: a {kind} such as {example}")
    try:
        unit = ureg.parse_units(text)
    except Exception as exc:  # pint raises many kinds (undefined unit, syntax, scaling factor)
        raise SceneError(key, f"{shown!r}: {text!r} is not a unit ({_first_line(exc)}); give a "
                         f"{kind} such as {example}") from None
    if unit.dimensionality != ureg.get_dimensionality(dimension):
        raise SceneError(key, f"{shown!r} is {_what(unit.dimensionality)}, not a {kind} (such "
                         f"as {example})")
    return unit


def _factor(unit) -> Decimal:
    """The SI value of one ``unit``, pint's factor to 15 significant digits (decimal
    prefixes and exact definitions come out exact: 1 L = 0.001 m^3, 1 psi = 6894.75729316836 Pa)."""
    si = registry().Quantity(1.0, unit).to_base_units().magnitude
    return Decimal(f"{float(si):.15g}")


def _label(unit_text: str) -> str:
    """A unit as it appears in a column name: ``kPa``, ``mm``, ``m3``, ``N_per_mm2``."""
    text = unit_text.replace(" ", "").replace("**", "").replace("^", "")
    return text.replace("/", "_per_").replace("*", "_")


def _display_text(unit) -> str:
    """The short text of a pint unit for the resolved ``[units]`` table (litre as ``L``)."""
    text = format(unit, "~C")
    return "L" if text == "l" else text


@dataclass(frozen=True)
class Quantity:
    """A parsed quantity: its SI value (exact decimal) and the text of its unit."""

    si: Decimal
    unit: str


def parse_quantity(key: str, value, kind: str) -> Quantity:
    """A quantity string ("120 kPa") of the given kind as its SI value.

    Raises
    ------
    SceneError
        Naming ``key``: not a string, not a number followed by a unit, a unit of another
        dimension, a magnitude that is not finite.
    """
    dimension, example = _KINDS[kind]
    if not isinstance(value, str):
        raise SceneError(key, f"must be a {kind}: a quantity with units such as {example} or "
                         f"the nondimensional number (got {value!r})")
    match = _NUMBER.fullmatch(value)
    if match is None:
        raise SceneError(key, f"{value!r} is not a quantity: a number and a unit, such as {example}")
    try:
        magnitude = Decimal(match.group(1))
    except InvalidOperation:  # pragma: no cover - the pattern admits only numbers
        raise SceneError(key, f"{value!r}: {match.group(1)!r} is not a number") from None
    if not magnitude.is_finite() or abs(magnitude) > Decimal("1e300"):
        raise SceneError(key, f"{value!r}: the magnitude must be a finite number")
    unit = _unit(key, match.group(2), kind, value)
    with localcontext() as ctx:
        ctx.prec = _DIGITS
        si = magnitude * _factor(unit)
    return Quantity(si, _display_text(unit))


def _to_float(key: str, x: Decimal) -> float:
    value = float(x)
    if not math.isfinite(value):
        raise SceneError(key, f"the converted value {x:.6g} is beyond the float range")
    return value


@dataclass(frozen=True)
class UnitSystem:
    """The physical units of a scene: R, h and S in SI, and the display units of the columns.

    Attributes
    ----------
    R, h, S : Decimal
        Ring radius (m), wall thickness (m), stress unit (Pa).
    pressure, length, volume, stress : str
        Display units of the physical columns (pint unit expressions, e.g. ``"kPa"``).
    """

    R: Decimal
    h: Decimal
    S: Decimal
    pressure: str
    length: str
    volume: str
    stress: str

    def scale(self, kind: str) -> Decimal:
        """The SI value of the nondimensional unit of ``kind``: S h / R (pressure), R
        (length), R^3 (volume), S h / R^2 (stiffness), S (stress)."""
        with localcontext() as ctx:
            ctx.prec = _DIGITS
            return {"pressure": self.S * self.h / self.R, "length": self.R,
                    "volume": self.R ** 3, "stiffness": self.S * self.h / self.R ** 2,
                    "stress": self.S}[kind]

    def nondimensional(self, key: str, q: Quantity, kind: str) -> float:
        """A parsed quantity as the scene's nondimensional value (one rounding to float)."""
        with localcontext() as ctx:
            ctx.prec = _DIGITS
            return _to_float(key, q.si / self.scale(kind))

    def factor(self, kind: str) -> float:
        """Nondimensional value -> the display unit of ``kind`` ("pressure", "length",
        "volume", "stress"; "thickness": lambda3 -> lambda3 h in the length unit)."""
        unit = {"thickness": self.length}.get(kind) or getattr(self, kind)
        with localcontext() as ctx:
            ctx.prec = _DIGITS
            si = self.h if kind == "thickness" else self.scale(kind)
            return float(si / _factor(registry().parse_units(unit)))

    @property
    def labels(self) -> dict[str, str]:
        """The display units as they appear in column names (``kPa``, ``mm``, ``L``, ``MPa``)."""
        return {k: _label(getattr(self, k)) for k in ("pressure", "length", "volume", "stress")}

    def column_names(self) -> dict[str, str]:
        """Each physical column's name, keyed by the nondimensional quantity it converts."""
        lab = self.labels
        p, L, V, s = lab["pressure"], lab["length"], lab["volume"], lab["stress"]
        names = {"P": f"p_{p}", "dP_dV": f"dP_dV_{p}_per_{V}", "volume": f"volume_{V}"}
        for c in LENGTH_COLUMNS:
            names[c] = f"{c}_{L}"
        for c in SIGMA_COLUMNS:
            names[c] = f"{c}_{s}"
        for c, t in zip(LAMBDA3_COLUMNS, THICKNESS_COLUMNS, strict=True):
            names[c] = f"{t}_{L}"
        return names

    @functools.cached_property
    def _factors(self) -> dict[str, float]:
        f = {k: self.factor(k) for k in ("pressure", "length", "volume", "stress", "thickness")}
        f["slope"] = f["pressure"] / f["volume"]
        return f

    def columns(self, row: dict) -> dict:
        """The physical columns of a state's row (its nondimensional columns and those of
        :func:`stress_columns`), in the display units.

        .. math::

            p = P \\frac{S h}{R}, \\quad \\rho = \\rho R, \\quad V = V R^3, \\quad
            \\frac{dp}{dV} = \\frac{dP}{dV} \\frac{S h}{R^4}, \\quad
            \\sigma = \\sigma S, \\quad t = \\lambda_3 h

        An empty value (``dP_dV`` at the undeformed state) stays empty.
        """
        f = self._factors
        kinds = {"P": "pressure", "volume": "volume", "dP_dV": "slope"}
        kinds.update({c: "length" for c in LENGTH_COLUMNS})
        kinds.update({c: "stress" for c in SIGMA_COLUMNS})
        kinds.update({c: "thickness" for c in LAMBDA3_COLUMNS})
        out = {}
        for column, name in self.column_names().items():
            if column not in row:
                continue
            value = row[column]
            out[name] = None if value is None else float(value) * f[kinds[column]]
        return out


#: the ``path.csv`` columns in R that get a physical twin
LENGTH_COLUMNS = ("rho0", "rho_pi", "eta_max", "contact_length")
#: the true-stress columns (:func:`stress_columns`), in units of S
SIGMA_COLUMNS = ("sigma1_0", "sigma2_0", "sigma1_pi", "sigma2_pi", "sigma1_max", "sigma2_max")
#: the wall-thickness stretch columns and their physical twins (``thickness_*``)
LAMBDA3_COLUMNS = ("lambda3_0", "lambda3_pi", "lambda3_min")
THICKNESS_COLUMNS = ("thickness_0", "thickness_pi", "thickness_min")


def convert_scene(raw: dict, spec, material) -> dict:
    """The raw scene with its quantities converted and its ``[units]`` table resolved.

    Parameters
    ----------
    raw : dict
        The scene as read (TOML tables), with a ``units`` table.
    spec : UnitsSpec
        The ``[units]`` table, type-checked (:class:`fem_torus.scene.UnitsSpec`).
    material : MaterialSpec
        The scene's law (its model names the stress key; its constants give S from ``mu``
        or ``C10``).

    Returns
    -------
    dict
        A copy of ``raw``: every quantity of :data:`QUANTITY_KEYS` replaced by its
        nondimensional float, under gas control ``load.P_ambient`` the atmosphere
        (:data:`ATMOSPHERE`) when not given, and ``units`` with the display units filled in
        (those given, else the unit of the scene's first value of that kind, else kPa, mm,
        L; the stress unit's own unit for stresses), so that the resolved scene reads back
        the same.

    Raises
    ------
    SceneError
        Naming the key: a missing R, h or stress unit, a stress key of another law, a
        quantity of the wrong dimension.
    """
    system, stress_unit = _system_of(spec, material)
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    first: dict[str, str] = {}
    for dotted, kind in QUANTITY_KEYS.items():
        table, name = dotted.split(".")
        values = out.get(table)
        if not isinstance(values, dict) or name not in values:
            continue
        value = values[name]
        if isinstance(value, list):
            converted = []
            for v in value:
                if isinstance(v, str):
                    q = parse_quantity(dotted, v, kind)
                    first.setdefault(kind, q.unit)
                    v = system.nondimensional(dotted, q, kind)
                converted.append(v)
            values[name] = converted
        elif isinstance(value, str):
            q = parse_quantity(dotted, value, kind)
            first.setdefault(kind, q.unit)
            values[name] = system.nondimensional(dotted, q, kind)
    load = out.get("load")
    if isinstance(load, dict) and load.get("control") == "gas" and "P_ambient" not in load:
        q = parse_quantity("load.P_ambient", ATMOSPHERE, "pressure")
        load["P_ambient"] = system.nondimensional("load.P_ambient", q, "pressure")
        log.info("load.P_ambient: the atmosphere, %s = %r in the unit S h / R", ATMOSPHERE,
                 load["P_ambient"])
    table = {k: v for k, v in out["units"].items()}
    for kind in ("pressure", "length", "volume"):
        given = table.get(kind)
        if given is None:
            table[kind] = first.get(kind, _DEFAULT_DISPLAY[kind])
        else:
            _unit(f"units.{kind}", given, kind)
    if table.get("stress") is None:
        table["stress"] = stress_unit
    else:
        _unit("units.stress", table["stress"], "stress")
    out["units"] = table
    return out


def _system_of(spec, material) -> tuple[UnitSystem, str]:
    """The unit system of a ``[units]`` table (display units as given or the defaults) and
    the unit the stress key was given in."""
    model = material.model
    allowed = (*STRESS_KEYS[model], "S")
    given = [n for n in STRESS_NAMES if getattr(spec, n) is not None]
    names = " or ".join(f"units.{n}" for n in allowed)
    for n in given:
        if n not in allowed:
            raise SceneError(f"units.{n}", f"not the stress unit of material.model = {model!r}: "
                             f"give {names} ({_stress_doc(model)})")
    if not given:
        raise SceneError(f"units.{allowed[0]}", f"required with [units]: the stress unit of "
                         f"material.model = {model!r}, {names} ({_stress_doc(model)}), a "
                         "stress such as '0.2 MPa'")
    if len(given) > 1:
        raise SceneError(f"units.{given[1]}", f"give one stress unit, not units.{given[0]} "
                         f"and units.{given[1]}")
    for name, what in (("R", "the ring radius"), ("h", "the wall thickness")):
        if getattr(spec, name) is None:
            raise SceneError(f"units.{name}", f"required with [units]: {what}, a length such "
                             "as '300 mm'" if name == "R" else f"required with [units]: {what}"
                             " of the undeformed membrane, a length such as '1.5 mm'")
    key = given[0]
    R = parse_quantity("units.R", spec.R, "length")
    h = parse_quantity("units.h", spec.h, "length")
    stress = parse_quantity(f"units.{key}", getattr(spec, key), "stress")
    for name, q in (("R", R), ("h", h), (key, stress)):
        if not q.si > 0:
            raise SceneError(f"units.{name}", f"must be > 0 (got {getattr(spec, name)!r})")
    with localcontext() as ctx:
        ctx.prec = _DIGITS
        S = stress.si / Decimal(repr(_stress_in_S(key, material)))
    system = UnitSystem(R.si, h.si, S, spec.pressure or _DEFAULT_DISPLAY["pressure"],
                        spec.length or _DEFAULT_DISPLAY["length"],
                        spec.volume or _DEFAULT_DISPLAY["volume"], spec.stress or stress.unit)
    return system, stress.unit


def _stress_doc(model: str) -> str:
    return {"mooney-rivlin": "C1 = S, the paper's scaling",
            "neo-hookean": "C1 = S, or mu = 2 S the shear modulus",
            "yeoh": "the physical C10; S = C10 / material.C10",
            "gent": "the shear modulus mu; S = mu / material.mu",
            "ogden": "the initial shear modulus mu0 = sum mu_p alpha_p / 2; S = mu0 over that "
                     "sum of the scene's constants"}[model]


def _stress_in_S(key: str, material) -> float:
    """The value, in units of S, of the constant the stress key gives physically."""
    if key in ("C1", "S"):
        return 1.0
    if key == "C10":
        return float(material.C10)
    from .materials import from_spec

    return 2.0 * from_spec(material).modulus  # mu0 = 2 x the small-strain modulus


_SYSTEMS: dict = {}


def unit_system(scene) -> UnitSystem | None:
    """The :class:`UnitSystem` of a resolved scene (None without ``[units]``; made once per
    ``[units]`` table and law)."""
    spec = scene.units
    if spec is None:
        return None
    key = (spec, repr(scene.material))
    if key not in _SYSTEMS:
        _SYSTEMS[key] = _system_of(spec, scene.material)[0]
    return _SYSTEMS[key]


# --------------------------------------------------------------------------------------------
# true stresses and the wall thickness (with or without units)
# --------------------------------------------------------------------------------------------


def wall_stretch(lam1, lam2):
    """The thickness stretch lambda3 of the wall at stretches (lam1, lam2).

    .. math::

        \\lambda_3 = \\frac{1}{\\lambda_1 \\lambda_2} \\ \\text{(taut)}, \\quad
        \\lambda_1^{-1/2} \\ \\text{(wrinkled along the meridian)}, \\quad
        \\lambda_2^{-1/2} \\ \\text{(wrinkled around it)}, \\quad 1 \\ \\text{(slack)}

    On a wrinkled point of a relaxed state ``lam2`` is the geometric hoop stretch, below the
    natural width lam1^(-1/2) at which the wrinkled wall is stretched; the wall's thickness
    is that of the natural width (:mod:`fem_torus.materials.relaxed`).
    """
    import numpy as np  # (on first use: the scene format imports this module)

    from .materials.relaxed import SLACK, WRINKLED_CIRCUMFERENTIAL, WRINKLED_MERIDIONAL, regions

    lam1 = np.asarray(lam1, dtype=float)
    lam2 = np.asarray(lam2, dtype=float)
    code = regions(lam1, lam2)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam3 = np.asarray(1.0 / (lam1 * lam2))
        if code.any():  # (the points that are not taut: most states have none)
            lam3 = np.where(code == WRINKLED_MERIDIONAL, lam1 ** -0.5, lam3)
            lam3 = np.where(code == WRINKLED_CIRCUMFERENTIAL, lam2 ** -0.5, lam3)
            lam3 = np.where(code == SLACK, 1.0, lam3)
    return lam3


def stress_fields(fields: dict) -> dict[str, np.ndarray]:
    """True (Cauchy) stresses and the wall-thickness stretch on a state's meridian points.

    .. math::

        \\sigma_1 = \\frac{T_1}{\\lambda_3 h} = \\lambda_1 \\lambda_2 T_1, \\qquad
        \\sigma_2 = \\lambda_1 \\lambda_2 T_2 \\quad (\\text{per } S)

    with T per S h on the mean surface: on taut points lambda3 = 1/(lambda1 lambda2)
    (:func:`wall_stretch`); on a wrinkled point T1 is carried by the wall of the natural width
    over the geometric hoop length, and lambda1 lambda2 T1 = lambda1 W_1 is again its true
    stress. Returns ``lambda3``, ``sigma1``, ``sigma2``.
    """
    import numpy as np

    lam1 = np.asarray(fields["lam1"], dtype=float)
    lam2 = np.asarray(fields["lam2"], dtype=float)
    area = lam1 * lam2
    return {"lambda3": wall_stretch(lam1, lam2),
            "sigma1": area * np.asarray(fields["T1"], dtype=float),
            "sigma2": area * np.asarray(fields["T2"], dtype=float)}


def stress_columns(row: dict, fields: dict | None) -> dict[str, float]:
    """The ``path.csv`` columns of the true stresses and the wall thickness (per S and per h).

    ``lambda3_0``, ``lambda3_pi`` (:func:`wall_stretch` of ``l1_0, l2_0`` and ``l1_pi,
    l2_pi``; 1/(lambda1 lambda2) where taut), ``sigma1_0 = T1_0 / lambda3_0``, ``sigma2_0``,
    ``sigma1_pi``, ``sigma2_pi`` (lambda1 lambda2 T, :func:`stress_fields`), and over the
    meridian points of ``fields`` ``sigma1_max``, ``sigma2_max`` and ``lambda3_min`` (the
    thinnest wall).
    """
    import numpy as np

    out: dict[str, float] = {}
    ends = ("0", "pi")
    l1 = [float(row[f"l1_{end}"]) for end in ends]
    l2 = [float(row[f"l2_{end}"]) for end in ends]
    lam3 = wall_stretch(np.array(l1), np.array(l2))  # (both equators in one call)
    if fields:
        f = stress_fields(fields)
        out["sigma1_max"] = float(np.max(f["sigma1"]))
        out["sigma2_max"] = float(np.max(f["sigma2"]))
        out["lambda3_min"] = float(np.min(f["lambda3"]))
    else:  # pragma: no cover - every reported state has fields
        out.update({k: None for k in ("sigma1_max", "sigma2_max", "lambda3_min")})
    for i, end in enumerate(ends):
        out[f"lambda3_{end}"] = float(lam3[i])
        out[f"sigma1_{end}"] = l1[i] * l2[i] * float(row[f"T1_{end}"])
        out[f"sigma2_{end}"] = l1[i] * l2[i] * float(row[f"T2_{end}"])
    return {c: out[c] for c in ("lambda3_0", "lambda3_pi", "lambda3_min", "sigma1_0", "sigma2_0",
                                "sigma1_pi", "sigma2_pi", "sigma1_max", "sigma2_max")}
