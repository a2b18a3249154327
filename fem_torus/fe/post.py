"""Post-processing of a converged FE state: stretches, stress resultants, path.csv row, fields.

Fields are given at two sets of points:

* the **nodes** (output points of :class:`~fem_torus.fe.assembly.MeridianSpace`: vertices and,
  for P2/P3, the interior points of each element, sorted by theta) -- ``theta, rho, eta, lam1,
  lam2, T1, T2, sigma_n``;
* the **quadrature points** -- ``theta_q, lam1_q, lam2_q, T1_q, T2_q`` (direct evaluation of
  the FE fields).

Notes
-----
lam2 = rho / (1 + r cos theta) is a nodal value. lam1 = sqrt(rho'^2 + eta'^2) / r needs the
derivative, which a Lagrange field has only to O(h^p) at a vertex. At the vertices it is
therefore recovered from the equilibrium fluxes, which in one dimension are superconvergent
like the nodal values (O(h^{2p})):

.. math::

    q_1(\\theta_j) = \\partial_{\\rho'} \\mathcal{L} = \\int_0^{\\theta_j}
        \\partial_\\rho \\mathcal{L} \\, d\\theta, \\qquad
    q_2 = \\partial_{\\eta'} \\mathcal{L} = L \\text{ (the first integral, the eta reaction)},

and with (q1, q2 + P rho^2 / 2) = (A W_1(lam1, lam2) + f(rho)) t (t the unit tangent, f the
compliant-rim factor (k/2) gap^2 rho), lam1 solves A W_1 = +-|(q1, q2 + P rho^2/2)| - f, W_1
being increasing in lam1 (:func:`~fem_torus.fe.membrane.lam1_from_W1`); the sign is that of
the tangent. At the equators rho' = 0 exactly (symmetry), so q1 = 0 there; for the rigid rim
also at the contact nodes. Interior points use the direct derivative.

Row extremes (``T1_min, T2_min, l1_min, l1_max, l2_min, l2_max``) are taken over the quadrature
points and the nodes.
"""

from __future__ import annotations

import math

import numpy as np

from ..results import EMPTY_WHEN_TAUT
from . import contact, pressure
from .junction import stencils_of
from .layer import junction_theta

__all__ = ["State", "undeformed_state", "contact_geometry", "volume_of", "volume_rate"]

#: relative step of the central difference of the volume along the path tangent (its error:
#: the step squared times the third derivative, plus 1e-16 V / step: about 1e-10 of dV/ds)
_RATE_STEP = 1e-5


def volume_of(problem, u, active=None) -> float:
    """The enclosed volume V of the unknowns ``u`` of ``problem`` (on the mesh the rim item
    puts them on: a moving or gliding junction's moved mesh, a refinement's anchor).

    ``u`` need not be a solution: this is the functional V(u) of
    :func:`~fem_torus.fe.pressure.enclosed_volume`, whose gradient is the pressure's load
    vector -dR/dP.
    """
    rim = problem.rim
    pb, ue, _ = (problem, u, None) if rim is None else rim.realise(problem, u, active)
    sp = pb.space
    return pressure.enclosed_volume(sp.qp_values(ue), sp.wq)


def volume_rate(problem, u, t_u, active=None) -> float:
    """dV/ds = grad V(u) . t_u along a direction ``t_u`` of the unknowns (the path tangent's u
    part), by a central difference of :func:`volume_of` (:data:`_RATE_STEP`)."""
    size = float(np.max(np.abs(t_u)))
    if not size > 0.0:
        return 0.0
    eps = _RATE_STEP * max(1.0, float(np.max(np.abs(u)))) / size
    up = volume_of(problem, u + eps * t_u, active)
    down = volume_of(problem, u - eps * t_u, active)
    return (up - down) / (2.0 * eps)


#: the fields of a state (:meth:`State.fields`), at the nodes and at the quadrature points
_FIELD_KEYS = ("theta", "rho", "eta", "lam1", "lam2", "T1", "T2", "sigma_n",
               "theta_q", "lam1_q", "lam2_q", "T1_q", "T2_q")


class State:
    """One converged state of the FE path (the state protocol of :mod:`fem_torus.results`).

    A state keeps the problem and the law it was solved with (``law``): relaxing the path's
    energy at the wrinkling onset gives the system a new law and leaves this one as it is.
    Its row and fields are computed once, when the result stage (:mod:`fem_torus.pipeline`)
    completes the reported state.

    Attributes
    ----------
    step : int
        Position along the path (set when the state is reported).
    P : float
    requested : bool
        Landed on ``output.at_P`` / ``output.at_rho0`` or the wrinkling onset.
    kind : str
        "start", "step", "at_P", "at_rho0", "limit_point", "wrinkling_onset", "end".
    u : ndarray
        The FE unknowns.
    law : Material
        The membrane law of the state (the taut one, or the relaxed one past the onset).
    """

    def __init__(self, problem, u, P, *, kind="step", requested=False, active=None,
                 iterations=0):
        self.problem = problem
        self.law = problem.material
        self.u = np.asarray(u, dtype=float)
        self.P = float(P)
        self.kind = kind
        self.requested = bool(requested)
        self.step = -1
        self.iterations = int(iterations)
        self.active = None if active is None else np.asarray(active, dtype=bool).copy()
        self.extremum = ""  # "maximum" / "minimum" of P at a located limit point
        self.tangent = None  # the unit path tangent (u, P) at the state, where it is known
        self.err_est = None  # the error estimate (fem_torus.fe.estimate), set when reported
        #: only the quantities an error estimate compares (no wrinkled bands; of the row's
        #: extremes only eta_max and l2_min refined)
        self.light = False
        #: the region boundaries of a state solved with vertices at them (the taut side's
        #: root at each: :mod:`fem_torus.fe.wrinkle_vertex`); None otherwise
        self.boundaries = None
        self._volume = None
        self._rate = None
        self._cache = None
        self._row = None
        self._real = None

    # -- the discretisation of this state --------------------------------------------------------
    def _realise(self):
        if self._real is None:
            pb = self.problem
            rim = pb.rim
            self._real = (pb, self.u, None) if rim is None else rim.realise(pb, self.u,
                                                                            self.active)
            if self._real[0].material is not self.law:  # the system was relaxed since
                moved = self._real[0].like(material=self.law)
                moved.rim = self._real[0].rim
                self._real = (moved, *self._real[1:])
            stencils_of(self._real[0].space)  # a moved mesh's stencils, made on demand
        return self._real

    @property
    def contact_set(self):
        """The rigid rim's contact nodes (None without a rigid rim)."""
        rim = self.problem.rim
        return None if rim is None else rim.contact_nodes(self.active)

    @property
    def fe_problem(self):
        """The discrete problem of this state's mesh (the moved mesh of a moving junction)."""
        return self._realise()[0]

    @property
    def fe_u(self):
        """The nodal values of rho and eta on :attr:`fe_problem`'s mesh."""
        return self._realise()[1]

    @property
    def junction_theta(self):
        """theta_c of a rigid rim with a moving junction vertex (None otherwise)."""
        return self._realise()[2]

    # -- the path's load parameters ---------------------------------------------------------------
    def volume(self) -> float:
        """The enclosed volume V of the whole torus (cheap: no other post-processing)."""
        if self._volume is None:
            if self._cache is not None:
                self._volume = float(self._cache["volume"])
            else:
                pb, u = self.fe_problem, self.fe_u
                self._volume = pressure.enclosed_volume(pb.space.qp_values(u), pb.space.wq)
        return self._volume

    def rates(self, tangent=None):
        """(dP/ds, dV/ds) along the unit path tangent (``tangent`` or the state's own), or
        None where the state has none (the undeformed state)."""
        t = self.tangent if tangent is None else tangent
        if t is None:
            return None
        if tangent is None and self._rate is not None:
            return self._rate
        t = np.asarray(t, dtype=float)
        n = self.u.size
        out = (float(t[n]), volume_rate(self.problem, self.u, t[:n], self.active))
        if tangent is None:
            self._rate = out
        return out

    def dP_dV(self) -> float:
        """The slope dP/dV of the pressure-volume curve at the state, from the path tangent:
        t_P / (grad V . t_u); NaN without a tangent, +-inf where V has an extremum."""
        rates = self.rates()
        if rates is None:
            return math.nan
        dP, dV = rates
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(np.divide(dP, dV))

    # -- computation --------------------------------------------------------------------------
    def _compute(self):
        if self._cache is not None:
            return self._cache
        pb = self.fe_problem
        sp = pb.space
        r, law = pb.r, self.law
        u = self.fe_u
        rho, eta, drho, deta = sp.point_values(u)
        A = 1.0 + r * np.cos(sp.theta)
        lam2 = rho / A
        lam1 = np.hypot(drho, deta) / r
        vtx = sp.vertex_points
        mu = self._multipliers()
        y = sp.qp_values(u)
        lam1[vtx] = self._recovered_lam1(rho[vtx], drho[vtx], deta[vtx], A[vtx],
                                         lam2[vtx], lam1[vtx], mu, y)
        if sp.interior_points.size:
            lam1[sp.interior_points] = (sp.interior_weights
                                        * lam1[vtx][sp.interior_stencil]).sum(1)
        # quadrature points (direct evaluation of the FE fields); the resultants of the nodes
        # and of the quadrature points in one call of the law
        lam1_q, lam2_q = (v.ravel() for v in pb.stretches(y))
        nn = lam1.size
        T1, T2 = law.stress_resultants(np.concatenate([lam1, lam1_q]),
                                       np.concatenate([lam2, lam2_q]))
        T1, T1_q, T2, T2_q = T1[:nn], T1[nn:], T2[:nn], T2[nn:]
        volume = pressure.enclosed_volume(y, sp.wq)
        sigma = self._contact_stress(rho, y, mu)
        angle, length = contact_geometry(self, rho, sigma, mu, y)
        tv = sp.theta[vtx]
        junction = getattr(sp, "junction_vertex", None)  # the rigid rim's moving vertex
        keys = ("eta_max", "T1_min", "T2_min", "l1_min", "l1_max", "l2_min", "l2_max")
        stack = np.stack([eta, T1, T2, lam1, lam1, lam2, lam2])[:, vtx]
        if self.light:  # (an error estimate's refined state: only eta_max and l2_min refined)
            pick = _LIGHT_EXTREMES
            found = [(float(v), float(tv[0])) for v in
                     np.where(_EXTREME_SIGNS > 0, stack.min(1), stack.max(1))]
            for i, f in zip(pick, refined_extremes(tv, stack[pick], _EXTREME_SIGNS[pick],
                                                   junction), strict=True):
                found[i] = f
        else:
            found = refined_extremes(tv, stack, _EXTREME_SIGNS, junction)
        ext = dict(zip(keys, found, strict=True))
        relaxed = getattr(law, "relaxed", False)
        bands = []
        if relaxed and not self.light:
            # relaxed resultants are >= 0 by construction: an interpolant dipping below 0
            # next to a region boundary (where they have a kink) is not a compression
            for key in ("T1_min", "T2_min"):
                ext[key] = (max(ext[key][0], 0.0), ext[key][1])
            # (the boundaries at vertices, .wrinkle_vertex: from the taut side's vertex values)
            bands = wrinkled_bands(sp, u, pb.r, tv, lam1[vtx], lam2[vtx], self.boundaries,
                                   pb.bound if pb.k is not None else None)
        self._cache = dict(
            theta=sp.theta.copy(), rho=rho, eta=eta, lam1=lam1, lam2=lam2, T1=T1, T2=T2,
            sigma_n=sigma, theta_q=sp.theta_q.ravel().copy(), lam1_q=lam1_q, lam2_q=lam2_q,
            T1_q=T1_q, T2_q=T2_q, volume=volume, contact_angle=angle, contact_length=length,
            extremes=ext, relaxed=relaxed, bands=bands,
        )
        return self._cache

    def quantities(self) -> dict:
        """The row's values of the quantities an error estimate compares alone
        (:data:`fem_torus.fe.estimate.QUANTITIES`, and ``P``), for a state without a rigid rim.

        What :meth:`row` computes for them, and no more: lam1 recovered at the two equators
        (q1 = 0 there: the end elements' reactions give it), the resultants there, the volume,
        the contact geometry, and of the extremes eta_max and l2_min (refined as in a
        ``light`` state's row). The error estimate's states between requested ones read
        these (:mod:`fem_torus.fe.estimate`).
        """
        pb = self.fe_problem
        sp = pb.space
        u = self.fe_u
        rho, eta, drho, deta = sp.point_values(u)
        A = 1.0 + pb.r * np.cos(sp.theta)
        lam2 = rho / A
        vtx = sp.vertex_points
        ends = vtx[[0, -1]]
        y = sp.qp_values(u)
        lam1 = self._recovered_ends(rho[ends], drho[ends], deta[ends], A[ends], lam2[ends],
                                    np.hypot(drho[ends], deta[ends]) / pb.r, y)
        T1, T2 = self.law.stress_resultants(lam1, lam2[ends])
        angle, length = contact_geometry(self, rho, self._contact_stress(rho, y, None), None, y)
        (eta_max, _), (l2_min, _) = refined_extremes(
            sp.theta[vtx], np.stack([eta[vtx], lam2[vtx]]), _EXTREME_SIGNS[_LIGHT_EXTREMES],
            getattr(sp, "junction_vertex", None))
        return {
            "P": self.P, "rho0": float(rho[0]), "rho_pi": float(rho[-1]), "eta_max": eta_max,
            "l1_0": float(lam1[0]), "l2_0": float(lam2[0]), "l1_pi": float(lam1[1]),
            "l2_pi": float(lam2[-1]), "T1_0": float(T1[0]), "T2_0": float(T2[0]),
            "T1_pi": float(T1[1]), "T2_pi": float(T2[1]), "l2_min": l2_min,
            "volume": pressure.enclosed_volume(y, sp.wq), "contact_angle": angle,
            "contact_length": length,
        }

    def _recovered_lam1(self, rho, drho, deta, A, lam2, lam1_direct, mu, y=None):
        """lam1 at the vertices from the equilibrium fluxes (module notes); ``y`` the
        quadrature-point values of the state, when known."""
        pb = self.fe_problem
        sp = pb.space
        q1, L = pb.rho_flux(self.fe_u, self.P, y)
        if mu is not None:
            # nodal contact forces enter the rho flux downstream of their node
            vtx = sp.vertex_points
            before = np.concatenate([[0.0], np.cumsum(mu)])[vtx]
            q1 = q1 - before
            q1[self.contact_set[vtx]] = 0.0  # rho' = 0 on the rim
        return self._lam1_from_flux(q1, L, rho, drho, deta, A, lam2, lam1_direct)

    def _recovered_ends(self, rho, drho, deta, A, lam2, lam1_direct, y=None):
        """:meth:`_recovered_lam1` at the two equators alone (q1 = 0 there)."""
        pb = self.fe_problem
        L = pb.end_flux(self.fe_u, self.P, y)
        return self._lam1_from_flux(np.zeros(2), L, rho, drho, deta, A, lam2, lam1_direct)

    def _lam1_from_flux(self, q1, L, rho, drho, deta, A, lam2, lam1_direct):
        pb = self.fe_problem
        q2 = L + 0.5 * self.P * rho**2
        mag = np.hypot(q1, q2)
        sign = np.sign(q1 * drho + q2 * deta)
        sign[sign == 0.0] = 1.0
        f = 0.0
        if pb.k is not None:
            f = contact.compliant_factor(rho, pb.bound, pb.k)
        W1 = (sign * mag - f) / A
        return self.law.lam1_from_W1(W1, lam2, guess=lam1_direct)

    def _multipliers(self):
        """Rigid rim: contact forces mu per output point (None without a rigid rim)."""
        if self.contact_set is None:
            return None
        pb = self.fe_problem
        R = pb.evaluate(self.fe_u, self.P, tangent=False).R
        dofs = np.sort(pb.space.rho_index)  # rho unknowns in position order (P1/P2 nodes)
        return np.where(self.contact_set, R[dofs], 0.0)

    def multipliers(self):
        """Rigid rim: the contact force (reaction) of every node, zero off the contact set."""
        mu = self._multipliers()
        return np.zeros(self.problem.space.theta.size) if mu is None else mu

    def _contact_stress(self, rho, y, mu):
        pb = self.fe_problem
        if pb.k is not None:
            return contact.compliant_stress(rho, pb.bound, pb.k)
        if mu is None:
            return np.zeros_like(rho)
        sp = pb.space
        area = sp.wq * y[0] * np.hypot(y[1], y[2])  # deformed area / 2 pi per quadrature point
        lumped = np.bincount(sp.e_rho.ravel(), (sp.phi * area[..., None]).sum(1).ravel(),
                             minlength=sp.n + 1)[: sp.n]
        return mu / lumped[np.sort(sp.rho_index)]

    # -- state protocol ---------------------------------------------------------------------------
    def fields(self) -> dict:
        """Meridian fields at the nodes and at the quadrature points (1-D arrays)."""
        c = self._compute()
        return {k: np.asarray(c[k], dtype=float).copy() for k in _FIELD_KEYS}

    def field_views(self) -> dict:
        """The arrays of :meth:`fields` as read-only views (no copies: for checks)."""
        c = self._compute()
        out = {}
        for k in _FIELD_KEYS:
            v = np.asarray(c[k], dtype=float).view()
            v.flags.writeable = False
            out[k] = v
        return out

    def row(self) -> dict:
        """One path.csv row (the contract columns of fem_torus.results plus extras; docs/outputs.md)."""
        if self._row is None:
            c = self._compute()
            ext = c["extremes"]
            self._row = {
                "step": self.step, "P": self.P,
                "rho0": float(c["rho"][0]), "rho_pi": float(c["rho"][-1]),
                "eta_max": ext["eta_max"][0],
                "l1_0": float(c["lam1"][0]), "l2_0": float(c["lam2"][0]),
                "l1_pi": float(c["lam1"][-1]), "l2_pi": float(c["lam2"][-1]),
                "T1_0": float(c["T1"][0]), "T2_0": float(c["T2"][0]),
                "T1_pi": float(c["T1"][-1]), "T2_pi": float(c["T2"][-1]),
                "T1_min": ext["T1_min"][0], "T2_min": ext["T2_min"][0],
                "l2_min": ext["l2_min"][0],
                "contact_angle": c["contact_angle"], "contact_length": c["contact_length"],
                "requested": int(self.requested),
                "volume": c["volume"],
                "l1_min": ext["l1_min"][0], "l1_max": ext["l1_max"][0],
                "l2_max": ext["l2_max"][0],
                "T1_min_q": float(c["T1_q"].min()), "T2_min_q": float(c["T2_q"].min()),
                "l2_min_q": float(c["lam2_q"].min()),
                "iterations": self.iterations,
                "dP_dV": self.dP_dV(),
                **band_columns(c["bands"], c["relaxed"]),
            }
        out = dict(self._row)
        out["step"], out["requested"] = self.step, int(self.requested)
        if self.err_est is not None:  # (None: no estimate asked for)
            out["err_est"] = None if math.isnan(self.err_est) else float(self.err_est)
        return out

    def extreme_theta(self, key: str) -> float:
        """Where a row extreme (``T1_min``, ``eta_max``, ...) is attained."""
        return self._compute()["extremes"][key][1]

    # -- path functions ---------------------------------------------------------------------------
    def tension_margin(self):
        """(min over the meridian of min(T1, T2), theta there, "T1" or "T2")."""
        ext = self._compute()["extremes"]
        (t1, th1), (t2, th2) = ext["T1_min"], ext["T2_min"]
        return (t2, th2, "T2") if t2 <= t1 else (t1, th1, "T1")

    def finite(self) -> bool:
        """True when every row value and field is finite."""
        # (dP/dV is infinite at an extremum of V and undefined without a tangent)
        vals = [v for k, v in self.row().items()
                if isinstance(v, float) and k not in EMPTY_WHEN_TAUT and k != "dP_dV"]
        if not np.isfinite(vals).all():
            return False
        c = self._cache  # the fields themselves (fields() hands out copies)
        return bool(np.isfinite(np.concatenate([np.asarray(c[k], dtype=float).ravel()
                                                for k in _FIELD_KEYS])).all())


def _snap(theta, i: int, j: int, boundaries) -> tuple[int, float] | None:
    """The boundary at vertex i or j (a band's taut and wrinkled vertices), when one of
    ``boundaries`` is within 1e-6 of it: (the vertex, the boundary); None otherwise."""
    for k in (i, j):
        near = min(boundaries, key=lambda t: abs(t - theta[k]))
        if abs(near - theta[k]) < 1e-6:
            return k, float(near)
    return None


def band_columns(bands, relaxed: bool) -> dict:
    """The ``path.csv`` columns of a state's wrinkled regions (docs/outputs.md).

    ``relaxed`` (1 for a state of the relaxed energy), ``n_wrinkled_regions``,
    ``wrinkled_from`` and ``wrinkled_to`` (theta of the first region's start and the last
    region's end, radians; NaN when none) and ``wrinkled_bands`` (every region as
    ``from:to``, ``;``-separated; empty when none).
    """
    nan = float("nan")
    return {"relaxed": int(relaxed), "n_wrinkled_regions": len(bands),
            "wrinkled_from": bands[0][0] if bands else nan,
            "wrinkled_to": bands[-1][1] if bands else nan,
            "wrinkled_bands": ";".join(f"{a:.10g}:{b:.10g}" for a, b in bands)}


def wrinkled_bands(space, u, r, theta, lam1, lam2, boundaries=None,
                   bound=None) -> list[tuple[float, float]]:
    """The wrinkled (or slack) regions of a relaxed state as (theta from, theta to) pairs.

    A vertex is wrinkled when its stretches lie past a natural width
    (:func:`fem_torus.materials.relaxed.regions` on the recovered lam1 and lam2 = rho / A);
    a run of such vertices is one region. Each end inside the meridian is a root of the
    natural-width condition

    .. math::

        g = \\lambda_2 \\sqrt{\\lambda_1} - 1 = 0

    (``lam1 sqrt(lam2) - 1`` for a circumferential region) near the element between a taut
    and a wrinkled vertex:

    * a state solved with a vertex at each boundary (``boundaries``, the last roots of
      :mod:`fem_torus.fe.wrinkle_vertex`, each within 1e-8 of its vertex): the root of the
      polynomial through g at that vertex and the next taut ones, from these superconvergent
      vertex values (:func:`~fem_torus.fe.wrinkle_vertex.taut_side_root`, ``bound`` the
      compliant rim's radius), the state's own; the boundary itself when that has no root;
    * otherwise the boundary is not a mesh node: the root of the cubic through g at four
      taut vertices (recovered lam1), or of g on the element's FE fields, to the fields'
      accuracy there.

    Parameters
    ----------
    space : MeridianSpace
    u : ndarray
        The unknowns on ``space``.
    r : float
        The tube radius.
    theta, lam1, lam2 : ndarray
        The vertices and the stretches there (lam1 recovered).
    boundaries : list of float, optional
        The region boundaries at vertices.
    bound : float, optional
        The compliant rim's radius (None without a compliant rim).

    Returns
    -------
    list of (float, float)
    """
    from scipy.optimize import brentq

    from ..materials.relaxed import TAUT, boundary_condition, regions, runs

    code = regions(lam1, lam2)
    off = code != TAUT
    if not off.any():
        return []

    def condition(t, which):
        rho, _eta, drho, deta = (v[0] for v in space.eval_at(u, np.array([t])))
        return boundary_condition(TAUT, which, math.hypot(drho, deta) / r,
                                  rho / (1.0 + r * math.cos(t)))

    def edge(i, j):
        """The boundary between taut vertex i and wrinkled vertex j (adjacent)."""
        which = int(code[j])
        a, b = sorted((float(theta[i]), float(theta[j])))
        at = None if not boundaries else _snap(theta, i, j, boundaries)
        if at is not None:  # a vertex at the boundary
            from .wrinkle_vertex import taut_side_root

            k, t = at
            root = taut_side_root(space, u, k, r, which, i < j, (lam1, lam2), bound)
            lo, hi = theta[max(k - 1, 0)], theta[min(k + 1, len(theta) - 1)]
            return float(root) if root is not None and lo < root < hi else t
        # the condition is smooth on the taut side, and its vertex values (recovered lam1)
        # keep the nodes' accuracy: the cubic through four of them, continued to its root
        step = -1 if i < j else 1
        side = np.arange(i, i + 4 * step, step)
        if side.min() >= 0 and side.max() < len(theta) and not off[side].any():
            nodal = boundary_condition(TAUT, which, lam1[side], lam2[side])
            coef = np.polyfit(theta[side] - theta[i], nodal, 3)
            roots = np.roots(coef)
            real = roots[np.abs(roots.imag) < 1e-12].real + theta[i]
            inside = real[(real >= a) & (real <= b)]
            if inside.size:
                return float(inside[np.argmin(np.abs(inside - theta[i]))])
        fa, fb = condition(a, which), condition(b, which)
        if fa * fb < 0.0:
            return brentq(condition, a, b, args=(which,), xtol=1e-14, rtol=1e-14)
        return float(theta[j])  # the direct fields do not change sign: the vertex itself

    n = len(off)
    return [(float(theta[0]) if i == 0 else edge(i - 1, i),
             float(theta[-1]) if j == n - 1 else edge(j + 1, j)) for i, j in runs(off)]


#: sign of each row extreme of a state (-1: a maximum), in the order of State._compute's keys
_EXTREME_SIGNS = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
#: the two of them a ``light`` state refines, eta_max and l2_min (the error estimate's)
_LIGHT_EXTREMES = [0, 5]


def refined_extremes(x, values, signs, split=None):
    """:func:`refined_extreme` of several fields on the same vertices at once.

    Parameters
    ----------
    x : ndarray, shape (n,)
        The vertices.
    values : ndarray, shape (k, n)
        One field per row.
    signs : array_like, shape (k,)
        1 for a minimum, -1 for a maximum, per row.
    split : int, optional
        The junction vertex bounding the stencils (as in :func:`refined_extreme`).

    Returns
    -------
    list of (float, float)
        (value, location) per row, the values of :func:`refined_extreme` row by row.

    Notes
    -----
    The rows with the same stencil size m share one batched solve of their Vandermonde
    systems and one batched eigenvalue problem for the roots of the derivative of their
    interpolants (the companion matrices :func:`numpy.roots` builds), the candidate values
    by Horner's rule as :func:`numpy.polyval`. A row whose derivative has a vanishing
    leading or trailing coefficient, or a value that is not finite, takes the scalar
    function.
    """
    x = np.asarray(x, dtype=float)
    values = np.asarray(values, dtype=float)
    signs = np.asarray(signs, dtype=float)
    W = signs[:, None] * values
    k, n = W.shape
    rows = np.arange(k)
    j = W.argmin(axis=1)
    best = W[rows, j]
    where = x[j]
    if split is None:
        first, last = 0, n
        m_rows = [(min(5, n), rows)]
    else:
        left = j <= split
        first, last = np.where(left, 0, split), np.where(left, split + 1, n)
        m = np.minimum(5, last - first)
        m_rows = [(mm, rows[m == mm]) for mm in sorted(set(m.tolist()))]
    scalar = []
    for mm, sel in m_rows:
        if mm < 3:
            continue
        js = j[sel]
        f_s = first if split is None else first[sel]
        l_s = last if split is None else last[sel]
        lo = np.minimum(np.maximum(js - mm // 2, f_s), l_s - mm)
        xj = x[js]
        idx = lo[:, None] + np.arange(mm)
        xs = x[idx] - xj[:, None]
        vander = np.empty((sel.size, mm, mm))  # decreasing powers, built as numpy.vander does
        vander[:, :, 0] = 1.0
        vander[:, :, 1:] = xs[:, :, None]
        np.multiply.accumulate(vander, axis=2, out=vander)
        coef = np.linalg.solve(vander[:, :, ::-1], W[sel[:, None], idx][:, :, None])[:, :, 0]
        der = coef[:, :-1] * np.arange(mm - 1, 0, -1)
        ok = np.isfinite(der).all(1) & (der[:, 0] != 0.0) & (der[:, -1] != 0.0)
        if not ok.all():
            scalar.extend(sel[~ok].tolist())
            if not ok.any():
                continue
            sel, js, xj, coef, der = sel[ok], js[ok], xj[ok], coef[ok], der[ok]
            f_s = f_s if split is None else f_s[ok]
            l_s = l_s if split is None else l_s[ok]
        d = mm - 2
        comp = np.zeros((sel.size, d, d))
        comp[:, 1:, :-1] = np.eye(d - 1)
        comp[:, 0, :] = -der[:, 1:] / der[:, :1]
        roots = np.linalg.eigvals(comp)  # (g, d), as numpy.roots
        re = roots.real
        a = x[np.maximum(js - 1, f_s)] - xj
        b = x[np.minimum(js + 1, l_s - 1)] - xj
        inside = (np.abs(roots.imag) < 1e-12) & (a[:, None] < re) & (re < b[:, None])
        val = np.zeros_like(re)
        for c in coef.T:  # Horner, as numpy.polyval
            val = val * re + c[:, None]
        val[~inside] = np.inf
        kb = val.argmin(axis=1)
        g = np.arange(sel.size)
        vb = val[g, kb]
        better = vb < best[sel]
        if better.any():
            best[sel[better]] = vb[better]
            where[sel[better]] = xj[better] + re[g[better], kb[better]]
    out = [(float(sg * bv), float(w)) for sg, bv, w in zip(signs.tolist(), best.tolist(),
                                                              where.tolist(), strict=True)]
    for i in scalar:
        out[i] = refined_extreme(x, values[i], signs[i], split)
    return out


def refined_extreme(x, v, sign, split=None):
    """Extreme of a field known at the vertices x: (value, location).

    ``sign`` = 1 for a minimum, -1 for a maximum. The discrete extreme is refined by the
    extreme of the degree-4 polynomial through the 5 nearest vertices on the two adjacent
    intervals, so that superconvergent vertex values keep their accuracy. ``split`` (a vertex
    index, the rigid rim's junction vertex) bounds the stencil: the fields are smooth on
    either side of it but not across (rho'' jumps there), and a polynomial through the kink
    misplaces an extreme next to it (l2_min at r = 0.7 by 2e-4).
    """
    w = sign * np.asarray(v, dtype=float)
    n = w.size
    j = int(np.argmin(w))
    best, where = w[j], x[j]
    first, last = 0, n  # the stencil's vertices lie in [first, last)
    if split is not None:
        first, last = (0, split + 1) if j <= split else (split, n)
    m = min(5, last - first)
    if m >= 3:
        lo = min(max(j - m // 2, first), last - m)
        idx = np.arange(lo, lo + m)
        xs = x[idx] - x[j]
        coef = np.linalg.solve(np.vander(xs, m), w[idx])  # interpolating polynomial
        a = x[max(j - 1, first)] - x[j]
        b = x[min(j + 1, last - 1)] - x[j]
        for root in np.roots(np.polyder(coef)):
            if abs(root.imag) < 1e-12 and a < root.real < b:
                val = float(np.polyval(coef, root.real))
                if val < best:
                    best, where = val, x[j] + root.real
    return sign * float(best), float(where)


def contact_geometry(state, rho, sigma=None, mu=None, y=None):
    """Contact angle C (undeformed, from the inner equator) and contact length (both halves).

    Compliant rim: C = pi - theta_j with theta_j the last root of rho_h = 1 - r (the FE
    polynomial, found exactly in its element). Rigid rim: see :func:`_rigid_junction`. A
    compliant rim on the nodal rule (so stiff that its junction layer is far thinner than an
    element) has its junction from the same force balance, with the rim's nodal forces: the
    FE polynomial cannot follow the layer, and its root wanders within the element. The
    length is 2 int s dtheta over [theta_j, pi]. ``y``: the quadrature-point values of the
    state (:meth:`~.assembly.MeridianSpace.qp_values`), when the caller has them.
    """
    pb = state.fe_problem
    bound = pb.bound
    if pb.k is None and state.contact_set is None:
        return 0.0, 0.0
    if state.contact_set is not None:
        if not state.contact_set[-1]:
            return 0.0, 0.0
        theta_j = state.junction_theta
        if theta_j is None:
            theta_j = _rigid_junction(state, sigma, mu)
    elif rho[-1] >= bound:
        return 0.0, 0.0
    elif _thin_layer(pb):
        # the penalty layer is thinner than an element: the rim acts like the rigid one
        theta_j = _rigid_junction(state, sigma, _rim_forces(state), rho < bound)
    else:
        theta_j = junction_theta(pb, state.fe_u, rho)
    return math.pi - theta_j, 2.0 * _arc_length(state, theta_j, y)


def _thin_layer(pb) -> bool:
    """A compliant rim integrated with the nodal rule: stiff at the element scale, its
    junction layer (width ~ sqrt((1 + C2) / k)) far thinner than an element (see
    :func:`fem_torus.fe.path.rim_rule`), the rigid rim's constraint at the nodes."""
    return pb.rim_rule == "nodal" and pb.space.order in (1, 2)


def _rim_forces(state):
    """Compliant rim: its nodal forces on the membrane, -dPi_rim/drho_a, per output point."""
    pb = state.fe_problem
    free = pb.like(k=None)
    R_rim = (pb.evaluate(state.fe_u, state.P, tangent=False).R
             - free.evaluate(state.fe_u, state.P, tangent=False).R)
    return -R_rim[np.sort(pb.space.rho_index)]


def _rigid_junction(state, sigma, mu, act=None):
    """Junction of the rigid contact region from the force balance of the contact nodes.

    The nodal constraint puts whole nodes on the rim, so the contact block overstates the
    region by up to an element. The total contact force is known accurately,
    F = sum_a mu_a (= int dL/drho dtheta over the meridian); the contact stress sigma_n is
    smooth inside the region (a straight line through the block's nodes away from its
    edge). theta_j solves

    .. math::

        \\int_{\\theta_j}^{\\pi} \\sigma_n(\\theta) \\, \\rho s \\, d\\theta = F .
    """
    sp = state.fe_problem.space
    act = state.contact_set if act is None else act
    theta = sp.theta
    free = np.flatnonzero(~act)
    first = int(free[-1]) + 1 if free.size else 0
    block = np.arange(first, theta.size)
    F = float(np.sum(mu[block]))
    if F <= 0.0:
        return float(theta[first])
    if block.size >= 5:
        inner = block[2:]  # away from the edge, whose nodes carry a partial load
        coef = np.polyfit(theta[inner] - math.pi, sigma[inner], 1)
    else:  # a short block: the stress of the innermost node, held constant
        coef = np.array([0.0, float(sigma[-1])])

    # the integrand over the elements from one node spacing before the block to pi
    lo = float(theta[max(first - 1, 0)])
    hi = float(theta[min(first + 1, theta.size - 1)])
    e_lo = int(np.clip(np.searchsorted(sp.x1, lo, side="right"), 0, sp.n_elements - 1))
    elems = np.arange(e_lo, sp.n_elements)
    per_elem = _element_integrals(state, elems, coef)
    tail = np.concatenate([np.cumsum(per_elem[::-1])[::-1], [0.0]])  # int over elems[i:]
    if tail[0] < F:
        return float(sp.x0[e_lo])
    i = int(np.flatnonzero(tail[:-1] >= F)[-1])  # the element holding the junction
    e = int(elems[i])
    target = F - tail[i + 1]  # int_{theta_j}^{x1_e} of the integrand
    xi = 0.5
    for _ in range(8):  # Newton on xi: d/dxi int_xi^1 f = -f(xi) h
        val, f_xi = _partial_integral(state, e, xi, coef)
        if f_xi <= 0.0:
            break
        step = (val - target) / (f_xi * sp.h[e])
        xi = min(max(xi + step, 0.0), 1.0)
        if abs(step) < 1e-13:
            break
    theta_j = float(sp.x0[e] + sp.h[e] * xi)
    return min(max(theta_j, lo), hi)


def _element_integrals(state, elems, coef):
    """int sigma_fit rho s dtheta over each of ``elems``."""
    sp = state.fe_problem.space
    y = sp.element_values(state.fe_u, elems)
    f = np.polyval(coef, sp.theta_q[elems] - math.pi) * y[0] * np.hypot(y[1], y[2])
    return (sp.wq[elems] * f).sum(1)


def _partial_integral(state, e, xi, coef):
    """(int_xi^1 f, f(xi)) on element e for f = sigma_fit rho s."""
    sp = state.fe_problem.space
    elems = np.array([e])
    phi, dphi, w, th = sp.sub_quadrature(elems, np.array([[xi, 1.0]]))
    y = sp.element_values(state.fe_u, elems, phi, dphi)
    val = float(np.sum(w * np.polyval(coef, th - math.pi) * y[0] * np.hypot(y[1], y[2])))
    t = sp.x0[e] + sp.h[e] * xi
    rho, _eta, drho, deta = sp.eval_at(state.fe_u, np.array([t]))
    f_xi = float(np.polyval(coef, t - math.pi) * rho[0] * np.hypot(drho[0], deta[0]))
    return val, f_xi


def _arc_length(state, theta_j, y=None):
    """int_{theta_j}^{pi} s dtheta of the FE meridian: the element holding theta_j on the
    element's Gauss rule over [xi_j, 1], the elements after it on their own rule (from
    ``y``, the quadrature-point values, when given)."""
    sp = state.fe_problem.space
    e = int(np.clip(np.searchsorted(sp.x1, theta_j, side="right"), 0, sp.n_elements - 1))
    xi = (theta_j - sp.x0[e]) / sp.h[e]
    first = np.array([e])
    phi, dphi, w, _ = sp.sub_quadrature(first, np.array([[min(max(xi, 0.0), 1.0), 1.0]]))
    ye = sp.element_values(state.fe_u, first, phi, dphi)
    length = float(np.sum(w * np.hypot(ye[1], ye[2])))
    if e + 1 < sp.n_elements:
        if y is None:
            y = sp.qp_values(state.fe_u)
        length += float(np.sum(sp.wq[e + 1:] * np.hypot(y[1][e + 1:], y[2][e + 1:])))
    return length


def undeformed_state(problem) -> State:
    """Step 0: the exact stress-free torus at P = 0 (rho0 = 1 + r cos, eta0 = r sin)."""
    st = State(problem, problem.undeformed(), 0.0, kind="start")
    sp = problem.space
    r = problem.r
    th = sp.theta
    ones, zeros = np.ones_like(th), np.zeros_like(th)
    thq = sp.theta_q.ravel()
    oq, zq = np.ones_like(thq), np.zeros_like(thq)
    ext = {"eta_max": (r, math.pi / 2)}
    ext.update({key: (val, 0.0) for key, val in (("T1_min", 0.0), ("T2_min", 0.0),
                                                ("l1_min", 1.0), ("l1_max", 1.0),
                                                ("l2_min", 1.0), ("l2_max", 1.0))})
    st._cache = dict(
        theta=th.copy(), rho=1.0 + r * np.cos(th), eta=r * np.sin(th), lam1=ones, lam2=ones,
        T1=zeros, T2=zeros, sigma_n=zeros, theta_q=thq.copy(), lam1_q=oq, lam2_q=oq,
        T1_q=zq, T2_q=zq, volume=2.0 * math.pi**2 * r**2, contact_angle=0.0,
        contact_length=0.0, extremes=ext, relaxed=False, bands=[],
    )
    return st
