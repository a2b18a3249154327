"""Converged shooting states: fields on a fixed meridian grid and the path.csv row.

:func:`build_state` integrates a converged shooting vector once more with dense output and
evaluates everything a state reports; :class:`ShootingState` follows the state protocol of
``fem_torus.results`` (``step``, ``P``, ``requested``, ``row()``, ``fields()``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import legendre

from .material import energy, relaxed_derivatives, relaxed_energy, resultants
from .meridian import first_integral

__all__ = ["ShootingState", "build_state", "undeformed_state"]

_ZOOMS, _ZOOM_POINTS = 3, 17  # refining a meridian extremum between grid points (see _refine)


@dataclass
class ShootingState:
    """One converged state of the path.

    Attributes
    ----------
    step : int
        Position along the path (0 = undeformed); set when the state is emitted.
    P : float
        Pressure.
    requested : bool
        Landed on ``output.at_P`` / ``output.at_rho0`` / ``output.at_V`` / ``output.at_m`` (or
        the wrinkling onset).
    Z : ndarray
        Shooting vector ``(rho(0), eta'(0), P[, C])``.
    X, layout
        The multiple-shooting vector (``Z`` first) and its segment layout.
    residual : float
        Norm of the shooting residual at ``Z`` (from the dense integration).
    values : dict
        Scalars of the path.csv row (without ``step`` and ``requested``).
    arrays : dict
        Fields on the meridian grid.
    where : dict
        Angles of the meridian extremes (``T1_min``, ``T2_min``, ...).
    kind : str
        ``"at_V"`` / ``"at_m"`` for a state landed on ``output.at_V`` / ``output.at_m`` (the
        FE's state kinds), else empty.
    source : tuple or None
        ``(problem, fixed, J)``: what the path tangent at the state is computed from (the
        problem it solves, the entry the tangent is normalised on, the Jacobian at ``X`` if
        at hand), until the tracer has computed its rates (then None).
    rates : tuple or None
        ``(t, dP, dV)`` from :func:`~shooting_ref.control.path_rates` once computed: the
        tangent ``dX / dX[fixed]`` and the rates of P and V along it.
    """

    P: float
    Z: np.ndarray
    residual: float
    values: dict
    arrays: dict
    where: dict = field(default_factory=dict)
    step: int = -1
    requested: bool = False
    X: np.ndarray | None = None
    layout: object = None
    #: the search that solved it: "newton", "nelder-mead" or "none" (the undeformed state)
    method: str = "newton"
    kind: str = ""
    source: tuple | None = field(default=None, repr=False)
    rates: tuple | None = field(default=None, repr=False)

    @property
    def rho0(self) -> float:
        return float(self.values["rho0"])

    @property
    def taut_margin(self) -> float:
        """``min(T1_min, T2_min)``: reaches 0 at the impending-wrinkling state."""
        return min(self.values["T1_min"], self.values["T2_min"])

    def row(self) -> dict:
        """The path.csv row: required columns first, then the extras."""
        v = self.values
        out = {"step": self.step, "P": self.P}
        for key in (
            "rho0",
            "rho_pi",
            "eta_max",
            "l1_0",
            "l2_0",
            "l1_pi",
            "l2_pi",
            "T1_0",
            "T2_0",
            "T1_pi",
            "T2_pi",
            "T1_min",
            "T2_min",
            "l2_min",
            "contact_angle",
            "contact_length",
        ):
            out[key] = float(v[key])
        out["requested"] = int(bool(self.requested))
        out["volume"] = float(v["volume"])
        # the slope of the pressure-volume curve from the path tangent (NaN: none computed)
        out["dP_dV"] = float(v.get("dP_dV", math.nan))
        for key in (
            "l1_min",
            "l1_max",
            "l2_max",
            "energy",
            "residual",
            "eta1",
            "L",
            "L_spread",
            "lam1_jump",
            "sigma_n_max",
            "segments",
            "wrinkled_from",  # the hoop-wrinkled region [theta_w, pi] (NaN when taut)
            "wrinkled_to",
        ):
            out[key] = float(v[key])
        out["n_wrinkled_regions"] = int(v["n_wrinkled_regions"])
        out["method"] = self.method
        return out

    def fields(self) -> dict:
        """Meridian fields on the fixed grid (``theta`` first)."""
        return dict(self.arrays)


def _grid(n: int) -> np.ndarray:
    return np.linspace(0.0, math.pi, n)


def _stretches(theta, y, r):
    """The meridional and hoop stretches ``(lam1, lam2)`` of the meridian ``y`` at ``theta``."""
    return np.hypot(y[2], y[3]) / r, y[0] / (1.0 + r * np.cos(theta))


def _kinematics(theta, y, r, law, theta_w=math.nan):
    """Stretches and resultants; hoop-wrinkled (relaxed) at ``theta >= theta_w``: ``T2 = 0``,
    ``T1 = w'(lam1) / lam2`` with the geometric ``lam2 = rho / (1 + r cos theta)``."""
    lam1, lam2 = _stretches(theta, y, r)
    T1, T2 = resultants(lam1, lam2, law)
    wrinkled = theta >= theta_w
    if np.any(wrinkled):
        T1 = np.where(wrinkled, relaxed_derivatives(lam1, law)[0] / lam2, T1)
        T2 = np.where(wrinkled, 0.0, T2)
    return lam1, lam2, T1, T2


def _refine(fun, grid, values, sign):
    """Extreme of ``values`` (min for sign=+1, max for -1), refined between grid points.

    ``fun(t)`` evaluates the quantity at an array of angles. Around the best grid point the
    bracket of its two neighbours is sampled at ``_ZOOM_POINTS`` angles and narrowed to the
    best sample's neighbours, ``_ZOOMS`` times (each pass shrinks it eightfold: from 2/512 of
    pi to ~2e-5 rad); a parabola through the last best sample and its neighbours then places
    the extreme (location error ~ bracket^2 ~ 1e-10 rad, value error ~ bracket^4, far below
    the integration error). Each pass is one vectorised evaluation of the dense meridian.
    """
    i = int(np.argmin(sign * values))
    best, where = sign * float(values[i]), float(grid[i])  # best: the signed value, minimised
    if 0 < i < len(grid) - 1:
        lo, hi = float(grid[i - 1]), float(grid[i + 1])
        j = None
        for _ in range(_ZOOMS):
            t = np.linspace(lo, hi, _ZOOM_POINTS)
            v = sign * np.asarray(fun(t), dtype=float)
            j = int(np.argmin(v))
            if v[j] < best:
                best, where = float(v[j]), float(t[j])
            if not 0 < j < _ZOOM_POINTS - 1:
                j = None  # the extreme is at the bracket's end: a grid point is the best
                break
            lo, hi = float(t[j - 1]), float(t[j + 1])
        if j is not None:  # the parabola through the last best sample and its neighbours
            a, b, c = v[j - 1], v[j], v[j + 1]
            curv = a - 2.0 * b + c
            if curv > 0.0:
                x = float(t[j]) + 0.5 * (t[1] - t[0]) * (a - c) / curv
                vx = sign * float(np.asarray(fun(np.array([x])), dtype=float)[0])
                if vx < best:
                    best, where = vx, x
    return sign * best, where


def build_state(problem, layout, X, n_output: int) -> ShootingState:
    """Integrate the converged multiple-shooting vector ``X`` densely and evaluate the state.

    Parameters
    ----------
    problem : MultipleShooting
    layout : Layout
    X : ndarray
    n_output : int
        Points of the fixed meridian grid.

    Raises
    ------
    Breakdown
        If a segment's trajectory is not a taut membrane.

    Notes
    -----
    * The integration is the one the search used (dense output does not change the steps),
      so the residual is reproduced exactly.
    * Fields are on ``n_output`` equally spaced angles in ``[0, pi]`` (the same for all states).
    * Contact stress: compliant rim ``sigma_n = k (a - rho)_+`` (``a`` the rim radius); rigid
      rim, from the normal equilibrium of the contact region (a straight vertical meridian, so only the hoop
      curvature ``-1/rho`` acts): ``sigma_n = P + T2 / rho`` per unit deformed area.
    * ``energy`` is the total potential per 2 pi h C1 of the upper half, ``volume`` the volume
      enclosed by the whole torus, ``2 pi int rho^2 eta' dtheta``.
    * ``L`` is the first integral at ``theta = 0``; ``L_spread`` its range over the grid points
      of the integrated region, a measure of the integration and matching error.
    * A relaxed state (:mod:`shooting_ref.relaxed`) is hoop-wrinkled on ``[wrinkled_from,
      wrinkled_to] = [theta_w, pi]``: there ``T2 = 0``, ``T1 = w'(lam1) / lam2`` (``lam2`` the
      geometric ``rho / (1 + r cos theta)``), the energy density is ``w(lam1)`` and ``L`` uses
      ``w'``. Taut states have ``wrinkled_from = wrinkled_to = NaN``, ``n_wrinkled_regions = 0``.
    """
    model = problem.model
    r, law, k, rim = model.r, model.material, model.k, model.rim_radius
    X = np.asarray(X, dtype=float)
    nz = problem.nz
    Z = X[:nz].copy()
    P = float(Z[2])
    kind = problem.kind
    C = float(Z[3]) if nz == 4 else 0.0
    res = problem.integrate(layout, X, dense=True)
    R = problem._assemble(layout, X, res.y_end)
    y_end = res.y_end[:, -1]
    energy_half, vol_half, lengths = _quadratures(problem, layout, X, res)
    theta_F = math.pi - C if kind is not None else math.pi
    region = None
    if kind == "rigid":
        region = problem._bc(y_end, X)[1]
        e_c, v_c = region.integrals()
        energy_half += e_c
        vol_half += v_c
    eta_j = float(y_end[1])
    wrinkled = problem.wrinkled_region(X)
    theta_w = wrinkled[0] if wrinkled is not None else math.nan

    integrated = problem.meridian_of(layout, X, res)

    def meridian(theta):
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        if region is None:
            return integrated(theta)
        out = np.empty((4, theta.size))
        contact = theta > theta_F
        free = ~contact
        out[:, free] = integrated(theta[free])
        tc = theta[contact]
        out[0, contact] = rim
        out[1, contact] = eta_j + region.eta_from_junction(tc)
        out[2, contact] = 0.0
        out[3, contact] = region.eta_prime(tc)
        return out

    theta = _grid(n_output)
    y = meridian(theta)
    lam1, lam2, T1, T2 = _kinematics(theta, y, r, law, theta_w)
    sigma_n = np.zeros_like(theta)
    if kind == "rigid":
        contact = theta > theta_F
        sigma_n[contact] = P + T2[contact] / rim
        sigma_n[-1] = P + T2[-1] / rim
    elif k:
        sigma_n = k * np.maximum(rim - y[0], 0.0)
    free_pts = theta <= theta_F
    L = first_integral(np.cos(theta), y[0], y[2], y[3], P, r, law, k, wrinkled=theta >= theta_w, a=rim)
    if kind == "rigid":
        L[~free_pts] = region.L
    values = {"rho0": Z[0], "eta1": Z[1], "rho_pi": y[0, -1]}

    def quantity(name):
        def f(t):
            yy = meridian(t)
            if name == "eta":
                return yy[1]
            if name in ("lam1", "lam2"):
                return _stretches(t, yy, r)[name == "lam2"]
            l1, l2, t1, t2 = _kinematics(t, yy, r, law, theta_w)
            return {"T1": t1, "T2": t2}[name]

        return f

    where = {}
    for key, name, arr, sign in (
        ("eta_max", "eta", y[1], -1),
        ("T1_min", "T1", T1, 1),
        ("T2_min", "T2", T2, 1),
        ("l2_min", "lam2", lam2, 1),
        ("l1_min", "lam1", lam1, 1),
        ("l1_max", "lam1", lam1, -1),
        ("l2_max", "lam2", lam2, -1),
    ):
        values[key], where[key] = _refine(quantity(name), theta, arr, sign)
    values.update(
        l1_0=lam1[0],
        l2_0=lam2[0],
        l1_pi=lam1[-1],
        l2_pi=lam2[-1],
        T1_0=T1[0],
        T2_0=T2[0],
        T1_pi=T1[-1],
        T2_pi=T2[-1],
    )
    if kind == "rigid":
        length = 2.0 * abs(region.rise())
        lam1_minus = math.hypot(y_end[2], y_end[3]) / r
        lam1_plus = abs(float(region.eta_prime(theta_F))) / r
        jump = lam1_minus - lam1_plus
    elif kind == "compliant":
        length, jump = 2.0 * lengths[len(layout.free) + 1 :].sum(), 0.0
    else:
        C, length, jump = 0.0, 0.0, 0.0
    values.update(
        contact_angle=C,
        contact_length=length,
        lam1_jump=jump,
        volume=2.0 * math.pi * vol_half,
        energy=energy_half,
        residual=float(np.linalg.norm(R)),
        L=L[0],
        L_spread=float(np.ptp(L[free_pts] if kind == "rigid" else L)),
        sigma_n_max=float(sigma_n.max()),
        segments=float(layout.n_lanes),
        wrinkled_from=theta_w,
        wrinkled_to=wrinkled[1] if wrinkled is not None else math.nan,
        n_wrinkled_regions=0 if wrinkled is None else 1,
    )
    arrays = {
        "theta": theta,
        "rho": y[0],
        "eta": y[1],
        "lam1": lam1,
        "lam2": lam2,
        "T1": T1,
        "T2": T2,
        "sigma_n": sigma_n,
        "drho": y[2],
        "deta": y[3],
        "L": L,
    }
    values = {key: float(v) for key, v in values.items()}
    return ShootingState(
        P=P,
        Z=Z,
        residual=values["residual"],
        values=values,
        arrays=arrays,
        where=where,
        X=X.copy(),
        layout=layout,
    )


@functools.cache
def _gauss8() -> tuple[np.ndarray, np.ndarray]:
    """The eight Gauss-Legendre points and weights on [-1, 1] (read-only)."""
    x, w = legendre.leggauss(8)
    x.flags.writeable = w.flags.writeable = False
    return x, w


def step_quadrature(ts) -> tuple[np.ndarray, np.ndarray]:
    """Eight Gauss-Legendre points per solver step of a lane integration (steps ``ts`` in
    tau): the points and their weights in tau (the order-7 dense output is integrated far
    below the integration error)."""
    x, w = _gauss8()
    half = 0.5 * np.diff(ts)
    tau = (ts[:-1, None] + half[:, None] * (x[None, :] + 1.0)).ravel()
    wt = (half[:, None] * w[None, :]).ravel()
    return tau, wt


def _quadratures(problem, layout, X, res):
    """Energy, ``int rho^2 eta'`` and meridian length per lane, Gauss on each solver step.

    Eight Gauss-Legendre points per step of the order-7 dense output: the quadrature error is
    far below the integration error.
    """
    model = problem.model
    r, law = model.r, model.material
    P = float(X[2])
    a, Lk = (v.real for v in problem.regions_of(layout, X))
    kb = problem.branch_k(layout)
    wb = problem.branch_w(layout)
    tau, wt = step_quadrature(res.ts)
    Y = res.at(tau).real  # (4, n, ng)
    theta = a[:, None] + tau[None, :] * Lk[:, None]
    rho, _, drho, deta = Y
    rho0 = 1.0 + r * np.cos(theta)
    s = np.hypot(drho, deta)
    vol = rho * rho * deta
    W = energy(s / r, rho / rho0, law)
    if np.any(wb):  # hoop-wrinkled lanes: the relaxed energy w(lam1)
        W = np.where(wb[:, None] != 0.0, relaxed_energy(s / r, law), W)
    dens = r * rho0 * W - 0.5 * P * vol
    gap = np.maximum(model.rim_radius - rho, 0.0)
    dens = dens + 0.5 * kb[:, None] * gap * gap * rho * s
    weights = wt[None, :] * Lk[:, None]
    return float(np.sum(weights * dens)), float(np.sum(weights * vol)), np.sum(weights * s, axis=1)


def undeformed_state(problem, n_output: int) -> ShootingState:
    """Step 0: the stress-free torus at P = 0."""
    r = problem.model.r
    theta = _grid(n_output)
    rho0 = 1.0 + r * np.cos(theta)
    ones, zeros = np.ones_like(theta), np.zeros_like(theta)
    arrays = {
        "theta": theta,
        "rho": rho0,
        "eta": r * np.sin(theta),
        "lam1": ones,
        "lam2": ones.copy(),
        "T1": zeros,
        "T2": zeros.copy(),
        "sigma_n": zeros.copy(),
        "drho": -r * np.sin(theta),
        "deta": r * np.cos(theta),
        "L": zeros.copy(),
    }
    values = dict(
        rho0=1.0 + r,
        eta1=r,
        rho_pi=1.0 - r,
        eta_max=r,
        l1_0=1.0,
        l2_0=1.0,
        l1_pi=1.0,
        l2_pi=1.0,
        T1_0=0.0,
        T2_0=0.0,
        T1_pi=0.0,
        T2_pi=0.0,
        T1_min=0.0,
        T2_min=0.0,
        l2_min=1.0,
        l1_min=1.0,
        l1_max=1.0,
        l2_max=1.0,
        contact_angle=0.0,
        contact_length=0.0,
        lam1_jump=0.0,
        volume=2.0 * math.pi**2 * r**2,
        energy=0.0,
        residual=0.0,
        L=0.0,
        L_spread=0.0,
        sigma_n_max=0.0,
        segments=0.0,
        wrinkled_from=math.nan,
        wrinkled_to=math.nan,
        n_wrinkled_regions=0,
    )
    return ShootingState(
        P=0.0,
        Z=problem.undeformed,
        residual=0.0,
        values=values,
        arrays=arrays,
        where={"eta_max": math.pi / 2},
    )
