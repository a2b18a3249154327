"""Tension-field check of membrane states: taut, wrinkled or slack, and how far from wrinkling.

A membrane carries no compression. A point whose two principal Cauchy stress resultants are
positive is **taut**; one resultant <= 0 means the taut-membrane solution is no longer physical
there and the membrane **wrinkles**; both <= 0 means it is **slack**. For every law of
:mod:`fem_torus.materials` within its stability range (a monotone response: dW/dI1 > 0 for the
I1 laws, mu_p alpha_p >= 0 for Ogden) the zero-stress boundaries on the (lam1, lam2) plane are
curves that depend on the stretches only, not on the constants (README, "The model"):

* T2 = 0  <=>  lam2 = lam1**(-1/2)
* T1 = 0  <=>  lam1 = lam2**(-1/2)

Codes (integers, also usable as bit flags: bit 1 = "T2 <= 0", bit 2 = "T1 <= 0"):

=====  ============================  ==========================================================
code   name                          meaning
=====  ============================  ==========================================================
0      ``TAUT``                      T1 > 0 and T2 > 0
1      ``WRINKLED_MERIDIONAL``       T2 <= 0 < T1: no circumferential tension; the wrinkle
                                     crests run along the meridian (the tension field follows
                                     the meridional fibres)
2      ``WRINKLED_CIRCUMFERENTIAL``  T1 <= 0 < T2: no meridional tension; the crests run around
                                     the circumference
3      ``SLACK``                     T1 <= 0 and T2 <= 0 (e.g. the stress-free state at P = 0)
=====  ============================  ==========================================================

The **margin** of a point is its signed distance to the nearer zero-stress boundary measured in
log-stretches (see :func:`margins`): positive when taut, zero on a boundary, negative past it.

:func:`annotate` adds the check to a state: per-point codes and margins, the counts per state
that go into ``path.csv`` (``n_wrinkled``, ``n_slack``, ``wrinkle_margin_min`` and where it is) and, for a
finite-element state, a per-element summary. The result stage (:mod:`fem_torus.pipeline`) calls it
for every state of either solver.

Examples
--------
>>> import numpy as np
>>> from fem_torus.wrinkling import classify, TAUT, WRINKLED_MERIDIONAL
>>> classify(np.array([2.0, 4.0]), np.array([1.0, 0.45]), law=0.3).tolist()
[0, 1]
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .materials import Material, as_material

log = logging.getLogger(__name__)

__all__ = [
    "Tension",
    "TAUT",
    "WRINKLED_MERIDIONAL",
    "WRINKLED_CIRCUMFERENTIAL",
    "SLACK",
    "CODE_NAMES",
    "stress_resultants",
    "margins",
    "classify",
    "zero_stress_boundaries",
    "PointCheck",
    "WrinkleAnnotation",
    "annotate",
    "ROW_COLUMNS",
]


class Tension(enum.IntEnum):
    """Tension state of a membrane point (an ``int``; see the module docstring)."""

    TAUT = 0
    WRINKLED_MERIDIONAL = 1
    WRINKLED_CIRCUMFERENTIAL = 2
    SLACK = 3


TAUT = Tension.TAUT
WRINKLED_MERIDIONAL = Tension.WRINKLED_MERIDIONAL
WRINKLED_CIRCUMFERENTIAL = Tension.WRINKLED_CIRCUMFERENTIAL
SLACK = Tension.SLACK

CODE_NAMES = {
    TAUT: "taut",
    WRINKLED_MERIDIONAL: "wrinkled, meridional crests (T2 <= 0)",
    WRINKLED_CIRCUMFERENTIAL: "wrinkled, circumferential crests (T1 <= 0)",
    SLACK: "slack (T1 <= 0 and T2 <= 0)",
}

#: Columns :meth:`WrinkleAnnotation.row` adds to a ``path.csv`` row.
ROW_COLUMNS = ("n_wrinkled", "n_slack", "wrinkle_margin_min", "wrinkle_theta", "wrinkle_l1",
               "wrinkle_l2", "wrinkled_fraction", "slack_fraction")

# Integer type of the code fields (small, and exported to VTK as an integer array).
_CODE_DTYPE = np.int32


def _stretches(lam1, lam2) -> tuple[np.ndarray, np.ndarray]:
    lam1 = np.asarray(lam1, dtype=float)
    lam2 = np.asarray(lam2, dtype=float)
    if lam1.shape != lam2.shape:
        raise ValueError(f"lam1 and lam2 differ in shape: {lam1.shape} vs {lam2.shape}")
    if not (np.all(lam1 > 0) and np.all(lam2 > 0)):  # also rejects NaN
        raise ValueError("principal stretches must be finite and > 0")
    return lam1, lam2


def _checked_law(law) -> Material:
    """The law to check with: a Material, a scene's material table or a Mooney-Rivlin C2."""
    material = as_material(law)
    problem = material.problem()
    if problem:
        raise ValueError(problem)
    return material


def stress_resultants(lam1, lam2, law) -> tuple[np.ndarray, np.ndarray]:
    """Cauchy stress resultants T1 = W_1 / lam2, T2 = W_2 / lam1 (per S h).

    Parameters
    ----------
    lam1, lam2 : array_like
        Meridional and circumferential stretches (> 0), same shape.
    law : Material, material table or float
        The law (:mod:`fem_torus.materials`; a float is the Mooney-Rivlin C2 / C1 >= 0).

    Returns
    -------
    T1, T2 : ndarray

    Notes
    -----
    For Mooney-Rivlin:

    .. math::

        T_1 = 2\\left(\\frac{\\lambda_1}{\\lambda_2} - \\frac{1}{\\lambda_1^3\\lambda_2^3}\\right)
              (1 + C_2\\lambda_2^2), \\qquad
        T_2 = 2\\left(\\frac{\\lambda_2}{\\lambda_1} - \\frac{1}{\\lambda_1^3\\lambda_2^3}\\right)
              (1 + C_2\\lambda_1^2)
    """
    lam1, lam2 = _stretches(lam1, lam2)
    return _checked_law(law).stress_resultants(lam1, lam2)


def margins(lam1, lam2) -> tuple[np.ndarray, np.ndarray]:
    """Signed log-stretch margins to the two zero-stress boundaries.

    Parameters
    ----------
    lam1, lam2 : array_like
        Meridional and circumferential stretches (> 0), same shape.

    Returns
    -------
    m1, m2 : ndarray
        ``m1 > 0`` <=> T1 > 0 and ``m2 > 0`` <=> T2 > 0, for every C2 >= 0.

    Notes
    -----
    .. math::

        m_1 = \\ln\\lambda_1 + \\tfrac12\\ln\\lambda_2
            = \\ln\\frac{\\lambda_1}{\\lambda_2^{-1/2}}, \\qquad
        m_2 = \\ln\\lambda_2 + \\tfrac12\\ln\\lambda_1
            = \\ln\\frac{\\lambda_2}{\\lambda_1^{-1/2}}

    ``m2`` is the log of the ratio of lam2 to its zero-stress value lam1^(-1/2) at the same lam1
    (``m2 = 0.03``: lam2 is 3 % above the value where T2 vanishes). In the plane of
    (ln lam1, ln lam2) both boundaries are straight lines with normals of the same length
    sqrt(5)/2, so ``min(m1, m2) / (sqrt(5)/2)`` is the exact distance from a taut point to the
    edge of the taut region.

    The signs follow from the resultants: with :math:`J = \\lambda_1^4\\lambda_2^2`,
    :math:`T_1 = 2\\,(\\lambda_1/\\lambda_2)(1 - 1/J)(1 + C_2\\lambda_2^2)`; the last factor is
    positive for C2 >= 0, so sign(T1) = sign(ln J) = sign(m1), and likewise for T2. The same
    holds for the other laws: for W(I1), :math:`W_{,1} = W'(I_1)\\, 2 \\lambda_1 (1 - 1/J)` with
    W' > 0; for Ogden, :math:`\\lambda_1 W_{,1} = \\sum_p \\mu_p (\\lambda_1^{\\alpha_p} -
    \\lambda_3^{\\alpha_p})`, each term of the sign of :math:`\\mu_p\\alpha_p \\ln(\\lambda_1 /
    \\lambda_3) = \\mu_p\\alpha_p \\ln J / 2`.
    """
    lam1, lam2 = _stretches(lam1, lam2)
    ln1, ln2 = np.log(lam1), np.log(lam2)
    return ln1 + 0.5 * ln2, ln2 + 0.5 * ln1


def _codes_from_margins(m1: np.ndarray, m2: np.ndarray, tol: float) -> np.ndarray:
    code = (m2 <= tol).astype(_CODE_DTYPE)  # bit 1: T2 <= 0
    code |= (m1 <= tol).astype(_CODE_DTYPE) << 1  # bit 2: T1 <= 0
    return code


def classify(lam1, lam2, law, *, tol: float = 0.0) -> np.ndarray:
    """Tension-state code of each stretch pair (0 taut, 1/2 wrinkled, 3 slack).

    Parameters
    ----------
    lam1, lam2 : array_like
        Meridional and circumferential stretches (> 0), same shape.
    law : Material, material table or float
        The law (a float is the Mooney-Rivlin C2 / C1 >= 0), checked to lie in its stable
        range.
    tol : float, optional
        A point counts as having lost a resultant when its margin is <= ``tol`` (default 0:
        the exact criterion T <= 0).

    Returns
    -------
    ndarray of int32
        Codes of :class:`Tension`, same shape as the input.

    Notes
    -----
    T1 <= 0 <=> lam1 <= lam2^(-1/2) and T2 <= 0 <=> lam2 <= lam1^(-1/2) (:func:`margins`).
    For C2 >= 0 the boundaries do not depend on C2: the factors (1 + C2 lam^2) only scale the
    resultants; nor, within their stable ranges, on the law (:func:`margins`). The law is
    checked so that constants outside that range are not silently classified.
    """
    _checked_law(law)
    m1, m2 = margins(lam1, lam2)
    return _codes_from_margins(m1, m2, float(tol))


def zero_stress_boundaries(lam) -> tuple[np.ndarray, np.ndarray]:
    """Both zero-stress boundary curves sampled at ``lam``.

    Returns
    -------
    (lam, lam**-0.5), (lam**-0.5, lam) : tuple of (lam1, lam2) pairs
        The first pair traces T2 = 0 (lam2 = lam1^(-1/2)), the second T1 = 0
        (lam1 = lam2^(-1/2)), each as arrays of (lam1, lam2) to plot.
    """
    lam = np.asarray(lam, dtype=float)
    other = lam**-0.5
    return np.stack([lam, other]), np.stack([other, lam])


@dataclass(frozen=True)
class PointCheck:
    """Codes and margins at one set of points of a state.

    Attributes
    ----------
    theta, lam1, lam2 : ndarray
        Material coordinates of the points and the stretches there.
    code, margin : ndarray
        :class:`Tension` code and margin ``min(m1, m2)`` (:func:`margins`).
    """

    theta: np.ndarray
    lam1: np.ndarray
    lam2: np.ndarray
    code: np.ndarray
    margin: np.ndarray
    margin_max: np.ndarray | None = None  # max(m1, m2): < 0 where slack

    @classmethod
    def of(cls, theta, lam1, lam2, tol: float = 0.0) -> PointCheck:
        lam1, lam2 = _stretches(lam1, lam2)
        m1, m2 = margins(lam1, lam2)
        theta = np.broadcast_to(np.asarray(theta, dtype=float), lam1.shape)
        return cls(theta, lam1, lam2, _codes_from_margins(m1, m2, tol), np.minimum(m1, m2),
                   np.maximum(m1, m2))

    @classmethod
    def of_both(cls, a, b, tol: float = 0.0) -> tuple[PointCheck, PointCheck]:
        """:meth:`of` of two sets of points ``a`` and ``b``, each (theta, lam1, lam2) of 1-D
        arrays, in one pass over both (the same values as two calls)."""
        parts = [[np.asarray(v, dtype=float).ravel() for v in p] for p in (a, b)]
        n = parts[0][1].size
        if any(p[0].size != p[1].size for p in parts):  # (a broadcast theta: one at a time)
            return cls.of(*a, tol), cls.of(*b, tol)
        both = cls.of(*(np.concatenate([x, y]) for x, y in zip(*parts, strict=True)), tol)
        return tuple(cls(*(f[sl] for f in (both.theta, both.lam1, both.lam2, both.code,
                                            both.margin, both.margin_max)))
                     for sl in (slice(None, n), slice(n, None)))


@dataclass(frozen=True)
class WrinkleAnnotation:
    """The tension-field check of one state.

    Attributes
    ----------
    points : PointCheck
        The classified points: the quadrature points of an FE state (``theta_q, lam1_q,
        lam2_q``, the stretches its elements compute with), otherwise the meridian points.
        The counts ``n_wrinkled``, ``n_slack`` are taken over these.
    nodes : PointCheck
        The state's meridian points (``fields()["theta"]``); for a shooting state the same
        points as ``points``. Their codes are the ``wrinkle`` field (VTK point data).
    element_code, element_margin : ndarray or None
        FE only: per element, the bitwise OR of its quadrature-point codes (taut only if every
        point is taut; both wrinkling directions together give SLACK) and the smallest margin.
        Element ``e`` spans ``theta[order * e]`` to ``theta[order * (e + 1)]``.

    Notes
    -----
    The smallest margin of the state (:attr:`margin_min`, and where it is) is taken over
    ``points`` and ``nodes`` together, like the row extremes ``T1_min``, ``T2_min`` of an FE
    state: it changes sign where min(T1_min, T2_min) does, i.e. at the wrinkling onset the
    solvers locate.
    """

    points: PointCheck
    nodes: PointCheck
    element_code: np.ndarray | None = None
    element_margin: np.ndarray | None = None

    @property
    def on_quadrature(self) -> bool:
        """True when :attr:`points` are FE quadrature points (not the meridian points)."""
        return self.points is not self.nodes

    @property
    def n_wrinkled(self) -> int:
        """Classified points with exactly one resultant <= 0."""
        code = self.points.code
        return int(np.count_nonzero((code == WRINKLED_MERIDIONAL)
                                    | (code == WRINKLED_CIRCUMFERENTIAL)))

    @property
    def n_slack(self) -> int:
        """Classified points with both resultants <= 0."""
        return int(np.count_nonzero(self.points.code == SLACK))

    def _least(self) -> tuple[PointCheck, int]:
        i = int(np.argmin(self.points.margin))
        if not self.on_quadrature:
            return self.points, i
        j = int(np.argmin(self.nodes.margin))
        if self.nodes.margin[j] < self.points.margin[i]:
            return self.nodes, j
        return self.points, i

    @property
    def margin_min(self) -> float:
        """Smallest margin of the state (<= 0: some point is not taut)."""
        at, i = self._least()
        return float(at.margin[i])

    @property
    def theta_min(self) -> float:
        """Where the smallest margin is (material coordinate)."""
        at, i = self._least()
        return float(at.theta[i])

    def row(self) -> dict[str, float | int]:
        """The ``path.csv`` columns :data:`ROW_COLUMNS`.

        ``wrinkle_theta, wrinkle_l1, wrinkle_l2`` locate the point of smallest margin and give
        its stretch pair: the point of the state closest to the zero-stress boundaries
        (plotted along the path in Fig. 4). ``wrinkled_fraction`` and ``slack_fraction``
        (:func:`fraction_below`) are the parts of the meridian theta in [0, pi] that are not
        taut and that are slack, measured on the meridian points of either solver alike (the
        counts ``n_wrinkled``, ``n_slack`` are of the checked points: the quadrature points of
        an FE state, the output points of a shooting state).
        """
        at, i = self._least()
        nodes = self.nodes
        return {"n_wrinkled": self.n_wrinkled, "n_slack": self.n_slack,
                "wrinkle_margin_min": float(at.margin[i]), "wrinkle_theta": float(at.theta[i]),
                "wrinkle_l1": float(at.lam1[i]), "wrinkle_l2": float(at.lam2[i]),
                "wrinkled_fraction": fraction_below(nodes.theta, nodes.margin),
                "slack_fraction": (fraction_below(nodes.theta, nodes.margin_max)
                                   if nodes.margin_max is not None else 0.0)}

    def fields(self) -> dict[str, np.ndarray]:
        """Fields for ``states.npz`` (and VTK point data).

        ``wrinkle``, ``wrinkle_margin`` at the meridian points; FE states also get
        ``wrinkle_q``, ``wrinkle_margin_q`` at the quadrature points and, when the elements
        are known, ``wrinkle_e``, ``wrinkle_margin_e`` per element.
        """
        out = {"wrinkle": self.nodes.code, "wrinkle_margin": self.nodes.margin}
        if self.on_quadrature:
            out["wrinkle_q"] = self.points.code
            out["wrinkle_margin_q"] = self.points.margin
        if self.element_code is not None:
            out["wrinkle_e"] = self.element_code
            out["wrinkle_margin_e"] = self.element_margin
        return out


def fraction_below(theta, margin) -> float:
    r"""The part of the meridian theta in [0, pi] where ``margin`` < 0, the margin taken linear
    between the points (its roots located in each interval), per pi.

    .. math::

        f = \frac{1}{\pi} \sum_i \left|\{\theta \in [\theta_i, \theta_{i+1}] :
            m_i + (m_{i+1} - m_i) \tfrac{\theta - \theta_i}{\theta_{i+1} - \theta_i} < 0\}\right|

    A resolved measure of the wrinkled region's length in the material coordinate, the same
    for any set of points to O(h^2).
    """
    theta = np.asarray(theta, dtype=float)
    m = np.asarray(margin, dtype=float)
    if theta.size < 2 or not (m < 0).any():  # (taut everywhere: nothing below)
        return 0.0
    a, b = m[:-1], m[1:]
    h = np.diff(theta)
    both = (a < 0) & (b < 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.where(a != b, a / (a - b), 0.0)  # where the linear margin is 0 (in [0, 1])
    part = np.where(both, 1.0,
                    np.where((a < 0) & (b >= 0), cross,
                             np.where((a >= 0) & (b < 0), 1.0 - cross, 0.0)))
    return float(np.sum(h * np.clip(part, 0.0, 1.0)) / math.pi)


def _element_index(theta: np.ndarray, theta_q: np.ndarray, order: int | None):
    """Element of each quadrature point from the sorted node coordinates, or None."""
    if order is None or order < 1 or (theta.size - 1) % order:
        return None
    vertices = theta[::order]
    n_elements = vertices.size - 1
    if n_elements < 1 or np.any(np.diff(vertices) <= 0):
        return None
    index = np.clip(np.searchsorted(vertices, theta_q, side="right") - 1, 0, n_elements - 1)
    if not np.bincount(index, minlength=n_elements).all():  # an element without points:
        return None  # layout unknown
    return index, n_elements


def _element_summary(code, margin, index, n_elements):
    if np.all(index[1:] >= index[:-1]):  # (the points in element order already)
        idx = index
    else:
        order = np.argsort(index, kind="stable")
        idx, code, margin = index[order], code[order], margin[order]
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
    element_code = np.bitwise_or.reduceat(code, starts).astype(_CODE_DTYPE)
    element_margin = np.minimum.reduceat(margin, starts)
    assert element_code.size == n_elements
    return element_code, element_margin


def annotate(fields: Mapping[str, np.ndarray], law, *, order: int | None = None,
             tol: float = 0.0) -> WrinkleAnnotation:
    """Run the tension-field check on one state's fields.

    Parameters
    ----------
    fields : mapping
        A state's ``fields()``: at least ``theta, lam1, lam2`` on the meridian points; an FE
        state also has ``theta_q, lam1_q, lam2_q`` at its quadrature points, which are then the
        checked points (the stretches the elements compute with; ``T1_min`` and ``T2_min`` of
        ``path.csv`` are taken over the same points).
    law : Material, material table or float
        The law (:mod:`fem_torus.materials`; a float is the Mooney-Rivlin C2 / C1 >= 0).
    order : int, optional
        FE element order. With it, and node fields sorted by theta with ``order - 1`` interior
        nodes per element, the quadrature points are grouped into elements for the per-element
        summary (skipped, with a debug message, when the layout does not fit).
    tol : float, optional
        Passed to :func:`classify`.

    Returns
    -------
    WrinkleAnnotation
    """
    _checked_law(law)
    theta = np.asarray(fields["theta"], dtype=float)
    if not all(name in fields for name in ("theta_q", "lam1_q", "lam2_q")):
        nodes = PointCheck.of(theta, fields["lam1"], fields["lam2"], tol)
        return WrinkleAnnotation(nodes, nodes)
    nodes, points = PointCheck.of_both((theta, fields["lam1"], fields["lam2"]),
                                       (fields["theta_q"], fields["lam1_q"], fields["lam2_q"]),
                                       tol)
    element_code = element_margin = None
    found = _element_index(theta, points.theta, order)
    if found is not None:
        element_code, element_margin = _element_summary(points.code, points.margin, *found)
    elif order is not None:
        log.debug("quadrature points not grouped into elements (node layout unknown)")
    return WrinkleAnnotation(points, nodes, element_code, element_margin)

