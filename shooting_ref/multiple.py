"""Multiple shooting: the meridian split into segments, each integrated from its own start.

Single shooting integrates the whole meridian from the outer equator; its map from the
unknowns to the far-end conditions amplifies perturbations by about ``exp(6.7 / sqrt(P))``
(measured for r = 0.5, C2 = 0.3: ~5e2 at P = 1, ~1e5 at P = 0.3, ``e^212`` at P = 1e-3),
because a membrane under a small tension ``T ~ P`` resists normal perturbations only through
its hoop strain: the variational equations have exponential modes ``exp(+-kappa theta)`` with
``kappa ~ 1 / sqrt(P)`` everywhere but at the crown (a turning point). A stiff compliant rim
adds modes ``exp(+-sqrt(k / T1) s)`` in the contact region. Splitting ``[0, pi]`` into segments
short enough that each amplifies by at most ~``e^7`` keeps every integration well
conditioned; the unknowns are then the start state of every segment, matched to the end of
the previous one, and Newton's method solves the whole (sparse) system.

Unknowns ``X`` (``Z`` first, as in the single-shooting problems):

=========  =====================================  =============================================
rim        ``Z``                                   then
=========  =====================================  =============================================
none       ``(rho(0), eta'(0), P)``                ``(rho, eta, rho', eta')`` at interior nodes
compliant  ``(rho(0), eta'(0), P, C)``             free-region nodes, ``(eta, rho', eta')`` at the
                                                   junction ``theta_c = pi - C`` (where
                                                   ``rho = a``), contact-region nodes
rigid      ``(rho(0), eta'(0), P, C)``             free-region nodes on ``[0, pi - C]``
=========  =====================================  =============================================

Equations: the end of every segment equals the start of the next (four each), and the far-end
conditions of the last segment -- ``(rho'(pi), eta(pi))`` for free and compliant, and for the
rigid rim ``(rho(pi - C) - a, rho'(pi - C), eta(pi))`` with the contact region's rise
from the shared first integral (see ``problems``); ``a`` is the rim radius. Each rim is one
item (:mod:`shooting_ref.rims`) that supplies its unknowns, far-end rows and contact lanes.
The compliant rim's switch of the
right-hand side at ``rho = a`` is a node of the layout whose angle ``pi - C`` is solved
for, so that no integration step straddles it; each side is integrated on its own branch.
Every slope entry (``rho'``, ``eta'`` defects, ``rho'`` at the far end) is weighted by its
segment's length, so that all entries of the residual are lengths (see ``_weights``); the
residual norm is the ``e_max`` criterion.

A :class:`Layout` holds the interior nodes as fractions of each region, so that the nodes of
the rigid and compliant problems move with ``C``. Layouts are chosen from the local
exponential rates of the variational equations (:func:`growth_rates`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .lanes import CS_STEP, LaneResult, LaneSet, integrate_lanes
from .meridian import Model, accelerations
from .problems import Breakdown
from .rims import Rim, as_rim

__all__ = [
    "Layout",
    "MultipleShooting",
    "LinearSolver",
    "growth_rates",
    "layout_from_rates",
    "layout_from_growth",
    "lane_exponents",
    "better_layout",
    "initial_layout",
]

#: aimed-at growth exponent of one segment: its sensitivities amplify by about e^5.7 ~ 300
SEGMENT_EXPONENT = 5.7
#: ``int kappa dtheta`` of one segment for a layout from frozen-coefficient rates
RATE_EXPONENT = 3.0
#: fewest segments over [0, pi]: the lanes share their steps, so shorter lanes are cheaper
MIN_SEGMENTS = 16
#: integration steps allowed for one pass over all segments: a well-split layout needs 5-50,
#: a stiff rim integrated at rtol = 1e-13 up to a few thousand; far more means a trajectory
#: running into slackness (Newton's trial points have a tighter cap, see ``search``)
MAX_STEPS = 20000
#: layouts whose index plans (:class:`_Plan`) a problem keeps: a path uses a few at a time
PLANS_KEPT = 8


@dataclass(frozen=True)
class Layout:
    """Interior nodes of a multiple-shooting split, as fractions of each region.

    Attributes
    ----------
    free : tuple of float
        Interior nodes of the free region ``[0, theta_F]`` (``theta_F = pi`` without a rim,
        ``pi - C`` with one), strictly increasing in (0, 1).
    contact : tuple of float or None
        Interior nodes of the compliant rim's contact region ``[pi - C, pi]`` (None for the
        other rims, which have no integrated contact region).
    """

    free: tuple = ()
    contact: tuple | None = None

    @property
    def n_lanes(self) -> int:
        return len(self.free) + 1 + (len(self.contact) + 1 if self.contact is not None else 0)

    def describe(self) -> str:
        """Segments per region, e.g. ``"12+3"`` (free + contact region)."""
        text = f"{len(self.free) + 1}"
        return text + (f"+{len(self.contact) + 1}" if self.contact is not None else "")


class LinearSolver:
    """A factorised Jacobian with the continuation parameter's column removed.

    :meth:`of` hands out the solver of a Jacobian that was factorised already (the search's
    latest Jacobian serves the state's tangent and rates too).
    """

    #: the latest solvers, ``(J, fixed, solver)``, newest last
    _recent: list = []
    _KEPT = 4

    @classmethod
    def of(cls, J, fixed: int) -> LinearSolver:
        """The solver of ``J`` without column ``fixed``: a recent one of this very matrix
        (``J`` is not changed after it is made), else a new one."""
        for entry in cls._recent:
            if entry[0] is J and entry[1] == fixed:
                return entry[2]
        solver = cls(J, fixed)
        cls._recent = [*cls._recent[1 - cls._KEPT :], (J, fixed, solver)]
        return solver

    def __init__(self, J, fixed: int):
        self.fixed = fixed
        n = J.shape[1]
        self.idx = np.array([i for i in range(n) if i != fixed])
        J = sp.csc_matrix(J)
        if not J.has_canonical_format:  # (an entry given twice: summed, as a slice sums it)
            J = J.copy()
            J.sum_duplicates()
        # the column of the parameter and the matrix without it, straight from the CSC arrays
        # (the same entries, in the same order, as ``J[:, fixed]`` and ``J[:, idx]``)
        lo, hi = int(J.indptr[fixed]), int(J.indptr[fixed + 1])
        self.col = np.zeros(J.shape[0], dtype=J.dtype)
        np.add.at(self.col, J.indices[lo:hi], J.data[lo:hi])
        keep = np.ones(J.nnz, dtype=bool)
        keep[lo:hi] = False
        indptr = np.delete(J.indptr, fixed + 1)
        indptr[fixed + 1 :] -= hi - lo
        data, indices = J.data[keep], J.indices[keep]
        if n <= 80:
            dense = np.zeros((J.shape[0], n - 1), dtype=J.dtype)
            dense[indices, np.repeat(np.arange(n - 1), np.diff(indptr))] += data
            self._dense = dense
            self._lu = None
        else:
            self._dense = None
            self._lu = splu(sp.csc_matrix((data, indices, indptr), shape=(J.shape[0], n - 1)))

    def solve(self, b):
        if self._lu is not None:
            return self._lu.solve(b)
        return np.linalg.solve(self._dense, b)

    def step(self, R) -> np.ndarray:
        """Newton correction of all entries of ``X`` (the fixed one unchanged)."""
        dx = np.zeros(len(self.idx) + 1)
        dx[self.idx] = -self.solve(R)
        return dx

    def tangent(self) -> np.ndarray:
        """``dX / dX[fixed]`` along the solution curve."""
        t = np.zeros(len(self.idx) + 1)
        t[self.fixed] = 1.0
        t[self.idx] = -self.solve(self.col)
        return t


class _Plan:
    """What a layout fixes of a problem's arrays, computed once per layout.

    Attributes
    ----------
    smap : ndarray
        The start map (:meth:`MultipleShooting._start_map`), read-only.
    start_pos, start_src : ndarray
        Flat positions in the lanes' start states (4, n) and the entries of ``X`` they take.
    fractions : dict
        Per region (``"free"``, ``"contact"``, ``"wrinkled"``): its lanes' starts and lengths
        as fractions of the region.
    """

    def __init__(self, problem, layout):
        smap = problem._start_map(layout)
        smap.flags.writeable = False
        self.smap = smap
        flat = smap.T.ravel()
        self.start_pos = np.flatnonzero(flat >= 0)
        self.start_src = flat[self.start_pos]
        self.fractions = {}
        for name in ("free", "contact", "wrinkled"):
            nodes = getattr(layout, name, None)
            if nodes is not None:
                t = np.concatenate([[0.0], nodes, [1.0]])
                self.fractions[name] = (t[:-1], np.diff(t))
        self._jacobians = {}

    def jacobian(self, nc: int, nbc: int, size: int):
        """The sparsity pattern of :meth:`MultipleShooting.jacobian` with ``nc`` copies.

        Returns ``(gather, rows, cols, csc)``: the Jacobian's entries are ``V[gather] *
        w[rows]`` at ``(rows, cols)``, with ``V`` the lanes' sensitivities (n, 4, nc) raveled,
        then the far-end block (nbc, nc) raveled, then -1. ``csc`` is ``(order, indices,
        indptr)``, the permutation of the entries into CSC order (columns, then rows,
        ascending) and its CSC arrays; None where an entry repeats (the matrix then sums
        them).
        """
        key = (nc, nbc, size)
        if key not in self._jacobians:
            self._jacobians[key] = self._pattern(nc, nbc, size)
        return self._jacobians[key]

    def _pattern(self, nc, nbc, size):
        smap = self.smap
        n = smap.shape[0]
        extra = [2] + ([3] if nc == 6 else [])
        rows, cols, gather = [], [], []

        def put(r0, nr, j, base):
            for c in range(4):
                if smap[j, c] >= 0:
                    rows.extend(r0 + i for i in range(nr))
                    cols.extend([int(smap[j, c])] * nr)
                    gather.extend(base + i * nc + c for i in range(nr))
            for q, col in enumerate(extra):
                rows.extend(r0 + i for i in range(nr))
                cols.extend([col] * nr)
                gather.extend(base + i * nc + 4 + q for i in range(nr))

        minus_one = (n - 1) * 4 * nc + nbc * nc
        for j in range(n - 1):
            put(4 * j, 4, j, j * 4 * nc)
            for c in range(4):
                if smap[j + 1, c] >= 0:
                    rows.append(4 * j + c)
                    cols.append(int(smap[j + 1, c]))
                    gather.append(minus_one)
        put(4 * (n - 1), nbc, n - 1, (n - 1) * 4 * nc)
        rows, cols, gather = np.array(rows), np.array(cols), np.array(gather)
        if np.unique(rows * size + cols).size != rows.size:
            return gather, rows, cols, None
        order = np.lexsort((rows, cols))
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=size))])
        return gather, rows, cols, (order, rows[order].astype(np.int32), indptr.astype(np.int32))


class MultipleShooting:
    """The multiple-shooting equations of one rim item (:mod:`shooting_ref.rims`).

    Parameters
    ----------
    model : Model
    rim : Rim, str or None
        The rim item (or the scene's name of the rim kind, mapped by
        :func:`~shooting_ref.rims.as_rim`): its unknowns, far-end rows and contact lanes.
    """

    def __init__(self, model: Model, rim: Rim | str | None):
        self.model = model
        self.rim = as_rim(rim)
        self.nz = self.rim.nz
        self.nbc = self.rim.nbc
        self.evaluations = 0  # trajectories integrated (lanes x copies)
        self.integrations = 0  # calls of the lane integrator
        self.last_steps = 0  # integration steps of the latest call
        self.names = ("rho0", "eta1", "P", "C")[: self.nz]
        self._plans = {}

    def _plan(self, layout: Layout) -> _Plan:
        """The index plan of ``layout`` (kept for the latest :data:`PLANS_KEPT` layouts)."""
        try:
            plan = self._plans.get(layout)
        except TypeError:  # a layout of lists: not kept
            return _Plan(self, layout)
        if plan is None:
            if len(self._plans) >= PLANS_KEPT:
                del self._plans[next(iter(self._plans))]
            plan = self._plans[layout] = _Plan(self, layout)
        return plan

    @property
    def kind(self) -> str | None:
        """The scene's name of the rim item (None: free)."""
        return self.rim.kind

    @property
    def undeformed(self) -> np.ndarray:
        """``Z`` of the stress-free torus (P = 0, no contact)."""
        r = self.model.r
        return np.array([1.0 + r, r, 0.0, 0.0][: self.nz])

    # -- layout and geometry ---------------------------------------------------------------
    def size(self, layout: Layout) -> int:
        n = self.nz + 4 * len(layout.free)
        if self.rim.contact_lanes:
            n += 3 + 4 * len(layout.contact)
        return n

    def _junction(self, layout: Layout) -> int:
        return self.nz + 4 * len(layout.free)

    def regions(self, layout: Layout, C):
        """Lane ends ``(theta_a, length)`` (arrays, complex if ``C`` is) of every lane."""
        fractions = self._plan(layout).fractions
        tf, dtf = fractions["free"]
        theta_F = self.rim.free_end(C)
        theta_a = [tf * theta_F]
        length = [dtf * theta_F]
        if self.rim.contact_lanes:
            tc, dtc = fractions["contact"]
            theta_a.append(theta_F + tc * C)
            length.append(dtc * C)
        return np.concatenate(theta_a), np.concatenate(length)

    def regions_of(self, layout: Layout, X):
        """:meth:`regions` of the lanes of ``X`` (the node angles it places)."""
        return self.regions(layout, X[3] if self.nz == 4 else 0.0)

    def wrinkled_region(self, X) -> tuple[float, float] | None:
        """``(theta_from, theta_to)`` of the hoop-wrinkled region of ``X`` (None: all taut)."""
        return None

    def branch_w(self, layout: Layout) -> np.ndarray:
        """Per lane: 1 where the relaxed (hoop-wrinkled) equations hold, 0 where taut."""
        return np.zeros(layout.n_lanes)

    def _start_map(self, layout: Layout):
        """Per lane, where its start state comes from: 4 column indices of X or -1 (fixed)."""
        nz = self.nz
        rows = [[0, -1, -1, 1]]
        for i in range(len(layout.free)):
            rows.append([nz + 4 * i + c for c in range(4)])
        if self.rim.contact_lanes:
            j0 = self._junction(layout)
            rows.append([-1, j0, j0 + 1, j0 + 2])
            for i in range(len(layout.contact)):
                rows.append([j0 + 3 + 4 * i + c for c in range(4)])
        return np.array(rows)

    def starts(self, layout: Layout, X) -> np.ndarray:
        """Start states of all lanes, shape (4, n)."""
        plan = self._plan(layout)
        y = np.zeros((4, plan.smap.shape[0]))
        y.reshape(-1)[plan.start_pos] = X[plan.start_src]
        if self.rim.contact_lanes:  # the junction: rho = a
            y[0, len(layout.free) + 1] = self.model.rim_radius
        return y

    def branch_k(self, layout: Layout) -> np.ndarray:
        n_free = len(layout.free) + 1
        k = np.zeros(layout.n_lanes)
        k[n_free:] = self.rim.contact_k(self.model)
        return k

    # -- integration -----------------------------------------------------------------------
    def _lanes(self, layout: Layout, X, copies: bool) -> tuple[LaneSet, int, int]:
        X = np.asarray(X, dtype=float)
        y = self.starts(layout, X)
        n = y.shape[1]
        P, C = X[2], (X[3] if self.nz == 4 else 0.0)
        k = self.branch_k(layout)
        if not copies:
            theta_a, length = self.regions(layout, C)
            return LaneSet(y, theta_a, length, np.full(n, P), k, n), n, 1
        nc = 4 + 1 + (self.nz == 4)
        h = CS_STEP
        Y = np.tile(y, (1, nc)).astype(complex)
        Pc = np.full(nc * n, P, dtype=complex)
        Cc = np.full(nc * n, C, dtype=complex)
        for c in range(4):
            Y[c, c * n : (c + 1) * n] += 1j * h
        Pc[4 * n : 5 * n] += 1j * h
        if nc == 6:
            Cc[5 * n :] += 1j * h
        theta_a = np.empty(nc * n, dtype=complex)
        length = np.empty(nc * n, dtype=complex)
        ends = {}  # the copies share C but the last (C + i h)
        for c in range(nc):
            Cj = Cc[c * n]
            if Cj not in ends:
                ends[Cj] = self.regions(layout, Cj)
            theta_a[c * n : (c + 1) * n], length[c * n : (c + 1) * n] = ends[Cj]
        return LaneSet(Y, theta_a, length, Pc, np.tile(k, nc), n), n, nc

    def integrate(self, layout: Layout, X, *, copies=False, dense=False, max_steps=MAX_STEPS) -> LaneResult:
        lanes, n, nc = self._lanes(layout, X, copies)
        res = integrate_lanes(self.model, lanes, dense=dense, max_steps=max_steps)
        self.evaluations += n * nc
        self.integrations += 1
        self.last_steps = len(res.ts) - 1
        if not res.ok:
            raise Breakdown(res.why, math.nan)
        return res

    # -- residual and Jacobian ------------------------------------------------------------
    def _bc(self, y_end, X):
        """Far-end conditions from the last lane's end state (real): the rim item's rows."""
        return self.rim.far_end(self.model, y_end, X)

    def _weights(self, layout, X) -> np.ndarray:
        """Row weights: 1 for positions, the segment's length for slopes (matching and far end).

        A slope defect ``d rho'`` at the end of a segment of length ``l`` displaces its end by
        ``~ l d rho'``; weighting it so makes every entry a length, and keeps the norm from
        being dominated by the rounding of the node values amplified by the stiff slope
        equations (``d rho'/d rho ~ kappa`` over a segment, up to ~1e4 for a stiff rim).
        A segment of zero length (the compliant contact lanes at ``C = 0``, a contact event)
        weighs its slopes by 1: its defects are plain differences, not lost rows.
        """
        C = X[3] if self.nz == 4 else 0.0
        L = self.regions(layout, C)[1].real
        L = np.where(L > 0.0, L, 1.0)
        w = np.ones((len(L) - 1, 4))
        w[:, 2:] = L[:-1, None]
        bc = self.rim.far_end_weights(L[-1])
        return np.concatenate([w.ravel(), bc])

    def _assemble(self, layout, X, y_end):
        """Residual from the lanes' end states (4, n)."""
        starts = self.starts(layout, X)
        n = starts.shape[1]
        R = np.empty(4 * (n - 1) + self.nbc)
        R[: 4 * (n - 1)] = (y_end[:, :-1] - starts[:, 1:]).T.ravel()
        R[4 * (n - 1) :] = self._bc(y_end[:, -1], X)[0]
        return R * self._weights(layout, X)

    def residual(self, layout: Layout, X, max_steps: int = MAX_STEPS) -> np.ndarray:
        """The stacked residual (matching defects, then the far-end conditions).

        ``max_steps`` caps the integration (a trial point that needs more is a breakdown).
        """
        res = self.integrate(layout, X, max_steps=max_steps)
        return self._assemble(layout, X, res.y_end)

    def jacobian(self, layout: Layout, X):
        """Residual, sparse Jacobian ``dR/dX`` and the lanes' sensitivity blocks.

        Returns
        -------
        R : ndarray
        J : scipy.sparse.csc_matrix, shape (size - 1, size)
        Phi : ndarray, shape (n, 4, nc)
            ``d y_end / d (start state, P[, C])`` of every lane.
        """
        X = np.asarray(X, dtype=float)
        res = self.integrate(layout, X, copies=True)
        plan = self._plan(layout)
        smap = plan.smap
        lanes_n = smap.shape[0]
        nc = res.y_end.shape[1] // lanes_n
        Yc = res.y_end.reshape(4, nc, lanes_n)
        y_end = Yc[:, 0, :].real
        Phi = np.transpose(Yc.imag, (2, 0, 1)) / CS_STEP  # (n, 4, nc)
        R = self._assemble(layout, X, y_end)
        size = self.size(layout)
        far = self.rim.far_end_sensitivity(self.model, Phi[-1], Yc[:, :, -1], X, nc)
        w = self._weights(layout, X)
        gather, rows, cols, csc = plan.jacobian(nc, far.shape[0], size)
        V = np.concatenate([Phi[:-1].ravel(), np.ravel(far), [-1.0]])
        vals = V[gather] * w[rows]
        if csc is None:  # (an entry given twice: summed)
            J = sp.csc_matrix((vals, (rows, cols)), shape=(size - 1, size))
        else:
            order, indices, indptr = csc
            J = sp.csc_matrix((vals[order], indices, indptr), shape=(size - 1, size))
        return R, J, Phi

    def evaluate(self, layout: Layout, X, res: LaneResult, theta) -> np.ndarray:
        """The meridian ``(rho, eta, rho', eta')`` at angles ``theta`` from a dense result.

        Points beyond the integrated part (the rigid contact region) get the last lane's end.
        """
        return self.meridian_of(layout, X, res)(theta)

    def meridian_of(self, layout: Layout, X, res: LaneResult):
        """:meth:`evaluate` of one dense result as a function of the angles alone (the lanes'
        ends placed once)."""
        a, L = (v.real for v in self.regions_of(layout, X))
        n = len(a)

        def at(theta) -> np.ndarray:
            theta = np.atleast_1d(np.asarray(theta, dtype=float))
            j = np.clip(np.searchsorted(a, theta, side="right") - 1, 0, n - 1)
            # (a zero-length lane -- the wrinkled region of the onset, theta_w = pi -- is its
            # start)
            Lj = L[j]
            tau = np.clip(np.divide(theta - a[j], Lj, out=np.zeros_like(theta), where=Lj != 0.0), 0.0, 1.0)
            # every lane at every point in one call (the dense output holds all lanes), then
            # each point's own lane
            return res.at(tau)[:, j, np.arange(theta.size)].real

        return at

    # -- layouts -----------------------------------------------------------------------------
    def resample(self, layout: Layout, X, new: Layout) -> np.ndarray:
        """``X`` of the same solution on the layout ``new`` (by integration from old nodes)."""
        X = np.asarray(X, dtype=float)
        if new == layout:
            return X.copy()
        C = X[3] if self.nz == 4 else 0.0
        starts = self.starts(layout, X)
        a_old, L_old = (v.real for v in self.regions(layout, C))
        a_new, _ = (v.real for v in self.regions(new, C))
        n_old_free = len(layout.free) + 1
        n_new_free = len(new.free) + 1
        # new lane starts other than lane 0 (and the compliant junction, which stays put)
        want = list(range(1, n_new_free))
        if self.rim.contact_lanes:
            want += list(range(n_new_free + 1, new.n_lanes))
        Xn = np.empty(self.size(new))
        Xn[: self.nz] = X[: self.nz]
        if self.rim.contact_lanes:
            j_old, j_new = self._junction(layout), self._junction(new)
            Xn[j_new : j_new + 3] = X[j_old : j_old + 3]
        if not want:
            return Xn
        targets = a_new[want]
        src = []
        for w, t in zip(want, targets, strict=True):
            if self.rim.contact_lanes and w > n_new_free:
                lo, hi = n_old_free, len(a_old)
            else:
                lo, hi = 0, n_old_free
            j = lo + int(np.searchsorted(a_old[lo:hi], t, side="right")) - 1
            src.append(min(max(j, lo), hi - 1))
        src = np.array(src)
        k = self.branch_k(layout)[src]
        lanes = LaneSet(
            starts[:, src], a_old[src], targets - a_old[src], np.full(len(src), X[2]), k, len(src)
        )
        res = integrate_lanes(self.model, lanes, max_steps=MAX_STEPS)
        self.evaluations += len(src)
        if not res.ok:
            raise Breakdown(f"resampling: {res.why}", math.nan)
        smap = self._start_map(new)
        for i, w in enumerate(want):
            for c in range(4):
                if smap[w, c] >= 0:
                    Xn[smap[w, c]] = res.y_end[c, i]
        return Xn

    def undeformed_X(self, layout: Layout, C: float) -> np.ndarray:
        """``X`` of the stress-free torus on ``layout`` with the nodes placed for angle ``C``."""
        r = self.model.r
        Z = np.array([1.0 + r, r, 0.0, C][: self.nz])

        def at(t):
            t = np.atleast_1d(t)
            return np.array([1.0 + r * np.cos(t), r * np.sin(t), -r * np.sin(t), r * np.cos(t)])

        return self.from_single(Z, at, layout)

    def scaled(self, layout: Layout, X, s: float) -> np.ndarray:
        """Predictor at pressure ``s P``: deformation times ``s``, contact angle times ``sqrt(s)``.

        Notes
        -----
        Near P = 0 the deformation grows like P and the contact region like ``sqrt(P)`` (the
        rim is tangent to the undeformed torus at the inner equator, so a penetration
        ``~ P`` spans an angle ``~ sqrt(P)``); with the nodes at fixed fractions of the
        regions, the node states scale the same way.
        """
        X = np.asarray(X, dtype=float)
        C = X[3] if self.nz == 4 else 0.0
        Cn = C * math.sqrt(s)
        out = self.undeformed_X(layout, Cn) + s * (X - self.undeformed_X(layout, C))
        if self.nz == 4:
            out[3] = Cn
        return out

    def from_single(self, Z, traj_at, layout: Layout) -> np.ndarray:
        """``X`` on ``layout`` from a meridian ``traj_at(theta) -> (4, len)`` of the solution."""
        X = np.empty(self.size(layout))
        X[: self.nz] = Z[: self.nz]
        C = Z[3] if self.nz == 4 else 0.0
        a = self.regions(layout, C)[0].real
        fill_nodes(X, self._start_map(layout), traj_at(a))
        return X


def fill_nodes(X, smap, y) -> None:
    """Write the lanes' start states ``y`` (4, lanes) into ``X`` through the start map
    ``smap`` (lane 0, whose start is ``Z``, and the fixed entries, -1, are left alone)."""
    for j in range(1, y.shape[1]):
        for c in range(4):
            if smap[j, c] >= 0:
                X[smap[j, c]] = y[c, j]


def growth_rates(model: Model, theta, y, P, k) -> np.ndarray:
    """Local exponential rate ``kappa(theta)`` of the variational equations.

    Parameters
    ----------
    theta : ndarray
        Angles.
    y : ndarray, shape (4, len(theta))
        The meridian there.
    P : float
    k : ndarray or float
        Stiffness of the branch at each point.

    Notes
    -----
    The largest real part of the eigenvalues of ``df/dy`` (``y' = f(theta, y)``, the frozen
    coefficients of the variational equations), from complex steps of the right-hand side.
    Where the coefficients change slowly against ``1/kappa`` (the small-P membrane, the stiff
    contact region) the perturbations grow like ``exp(int kappa dtheta)``.
    """
    theta = np.asarray(theta, dtype=float)
    npt = theta.size
    h = CS_STEP
    A = np.zeros((npt, 4, 4))
    A[:, 0, 2] = A[:, 1, 3] = 1.0
    c, s = np.cos(theta), np.sin(theta)
    for j in (0, 2, 3):  # eta does not enter the right-hand side
        yy = [v.astype(complex) for v in y]
        yy[j] = yy[j] + 1j * h
        a, b = accelerations(c, s, yy[0], yy[2], yy[3], P, model.r, model.material, k, 0.0,
                             model.rim_radius)
        A[:, 2, j] = a.imag / h
        A[:, 3, j] = b.imag / h
    with np.errstate(all="ignore"):
        ev = np.linalg.eigvals(A)
    kappa = np.max(ev.real, axis=1)
    kappa[~np.isfinite(kappa)] = 0.0
    return np.maximum(kappa, 0.0)


def _fractions(theta, cum) -> tuple:
    """Interior node fractions of ``[theta[0], theta[-1]]`` splitting ``cum`` (cumulative
    segment count, increasing) into equal unit parts."""
    total = float(cum[-1])
    n = max(1, int(math.ceil(total - 1e-9)))
    if n == 1:
        return ()
    t = np.interp(total * np.arange(1, n) / n, cum, theta)
    frac = np.unique(np.clip((t - theta[0]) / (theta[-1] - theta[0]), 1e-9, 1.0 - 1e-9))
    return tuple(float(f) for f in frac)


def _segments_per_radian() -> float:
    return MIN_SEGMENTS / math.pi


def layout_from_rates(problem: MultipleShooting, theta, kappa, C: float) -> Layout:
    """A :class:`Layout` from local rates ``kappa(theta)`` (:func:`growth_rates`).

    Each segment gets ``int kappa dtheta <= RATE_EXPONENT`` (the frozen-coefficient rates
    underestimate the growth of a segment's sensitivities about twofold) and there are at
    least ``MIN_SEGMENTS`` over ``[0, pi]``.
    """
    theta = np.asarray(theta, dtype=float)
    kappa = np.asarray(kappa, dtype=float)
    ends = [(0.0, problem.rim.free_end(C))]
    if problem.rim.contact_lanes:
        ends.append((math.pi - C, math.pi))
    parts = []
    for lo, hi in ends:
        sel = (theta > lo) & (theta < hi)
        th = np.concatenate([[lo], theta[sel], [hi]])
        ka = np.interp(th, theta, kappa)
        dens = ka / RATE_EXPONENT + _segments_per_radian()
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(th))])
        parts.append(_fractions(th, cum))
    return Layout(parts[0], parts[1] if problem.rim.contact_lanes else None)


def lane_exponents(Phi) -> np.ndarray:
    """Growth exponent of each segment: ``log`` of the spectral radius of its state sensitivity.

    The spectral radius, unlike the norm, does not depend on the units of the state
    components (``rho'`` varies on the scale ``1/kappa`` of ``rho``), so a short segment
    scores ~0 and a long one ``~ int kappa``.
    """
    with np.errstate(all="ignore"):
        ev = np.abs(np.linalg.eigvals(Phi[:, :, :4]))
    rad = np.max(ev, axis=1)
    rad[~np.isfinite(rad)] = np.exp(SEGMENT_EXPONENT * 4.0)
    return np.log(np.maximum(rad, 1.0))


def layout_from_growth(
    problem: MultipleShooting, layout: Layout, C: float, exponents, scale=1.0
) -> Layout:
    """A :class:`Layout` giving every segment about ``SEGMENT_EXPONENT`` of growth.

    Parameters
    ----------
    layout, C
        The layout and contact angle the ``exponents`` were measured on.
    exponents : ndarray
        :func:`lane_exponents` of the current solution.
    scale : float or tuple of float
        Factor on the exponents (``sqrt(P / P_next)`` when stepping down in P: the rates
        grow like ``1 / sqrt(P)``); a pair is (free region, contact region): ``(1,
        sqrt(k_next / k))`` when stepping up in the rim stiffness (the contact region's rates
        ``sqrt(k rho s^2 / (rho0 W1))`` grow like ``sqrt(k)``).

    Notes
    -----
    The exponent density is constant on each old segment, so the cumulative count is
    piecewise linear between the old nodes and the new nodes follow by interpolation.
    """
    a, L = (v.real for v in problem.regions(layout, C))
    n_free = len(layout.free) + 1
    groups = [range(0, n_free)]
    if problem.rim.contact_lanes:
        groups.append(range(n_free, layout.n_lanes))
    scales = tuple(scale) if np.ndim(scale) else (scale, scale)
    parts = []
    for g, sc in zip(groups, scales[: len(groups)], strict=True):
        idx = np.array(list(g))
        th = np.concatenate([a[idx], [a[idx[-1]] + L[idx[-1]]]])
        inc = sc * np.asarray(exponents)[idx] / SEGMENT_EXPONENT + _segments_per_radian() * L[idx]
        parts.append(_fractions(th, np.concatenate([[0.0], np.cumsum(inc)])))
    return Layout(parts[0], parts[1] if problem.rim.contact_lanes else None)


#: a layout is re-chosen when its segment count is off by this fraction of the count ...
RELAYOUT_FRACTION = 0.25
#: ... or when one of its segments grows by more than e^WORST_SEGMENT (about e^8.6)
WORST_SEGMENT = 1.5 * SEGMENT_EXPONENT


def better_layout(problem: MultipleShooting, layout: Layout, C: float, exponents) -> Layout | None:
    """The layout from the segments' measured growth if ``layout`` is off, else None.

    ``layout`` is off when :func:`layout_from_growth` would give a segment count different by
    more than ``RELAYOUT_FRACTION`` of it, or when one of its segments grows by more than
    ``e^WORST_SEGMENT``.
    """
    new = layout_from_growth(problem, layout, C, exponents)
    off = abs(new.n_lanes - layout.n_lanes) > RELAYOUT_FRACTION * layout.n_lanes
    if off or float(np.max(exponents)) > WORST_SEGMENT:
        return new
    return None


def initial_layout(problem: MultipleShooting) -> Layout:
    """The layout with one segment per region."""
    return Layout((), () if problem.rim.contact_lanes else None)
