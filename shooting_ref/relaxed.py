r"""Relaxed (tension-field) states: multiple shooting over taut and hoop-wrinkled regions.

Past the wrinkling onset (T2 = 0 first reached at the inner equator ``theta = pi``) the
membrane wrinkles along the meridian on ``[theta_w, pi]`` and its mean surface is governed by
the relaxed energy (Pipkin): where the geometric hoop stretch ``lam2 = rho / (1 + r cos
theta)`` is below the natural width ``lam1^(-1/2)`` (and ``lam1 > 1``) the energy is that of
uniaxial tension, ``w(lam1) = W(lam1, lam1^(-1/2))``, with ``T2 = 0``. In the Euler-Lagrange
equations of :func:`~shooting_ref.meridian.accelerations` this replaces ``W1 -> w'``,
``W11 -> w''``, ``W2 = W12 = 0`` (:func:`~shooting_ref.material.relaxed_derivatives`): the
meridian there is a pressurised string of tension ``T1 = w'(lam1) / lam2``.

Regions, from the outer equator (the contact switch and the wrinkle boundary are both nodes
of the layout, so that no integration step straddles a switch of the right-hand side):

=========  ==========================================================================
rim        regions
=========  ==========================================================================
none       taut ``[0, theta_w]``, wrinkled ``[theta_w, pi]``
compliant  free taut ``[0, theta_c]``, contact taut ``[theta_c, theta_w]``, contact
           wrinkled ``[theta_w, pi]`` (``theta_c = pi - C < theta_w``)
=========  ==========================================================================

Unknowns ``X``: those of :class:`~shooting_ref.multiple.MultipleShooting` (``Z``, the nodes
of the free region, for the compliant rim the junction ``(eta, rho', eta')`` and the nodes of
the (taut) contact region, now on ``[theta_c, theta_w]``), then the state ``(rho, eta, rho',
eta')`` at ``theta_w``, the nodes of the wrinkled region and last ``theta_w`` itself.

Equations: the end of every segment equals the start of the next (four each; the relaxed
energy is C¹ across ``theta_w``, so the whole state is continuous there and only the
accelerations jump), the far-end conditions ``(rho'(pi), eta(pi))``, and the wrinkle
boundary

.. math::

    \lambda_2^2 \lambda_1 - 1 = \frac{\rho^2 s}{r (1 + r\cos\theta_w)^2} - 1 = 0
    \quad\text{at } \theta_w, \qquad s = \sqrt{\rho'^2 + \eta'^2},

i.e. ``lam2(theta_w) = lam1(theta_w)^(-1/2)`` (T2 = 0 of the taut side), as ``rho(theta_c) = 1
- r`` fixes the compliant junction. The layout is kept from the onset on (the regions move
with ``theta_w`` and ``C``, their nodes at fixed fractions); the path is short and far from
the small-pressure stiffness the re-layouts of the taut path are for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .lanes import CS_STEP, LaneSet
from .multiple import Layout, MultipleShooting, fill_nodes
from .problems import Breakdown

__all__ = ["RelaxedLayout", "RelaxedShooting", "WRINKLED_NODES"]

#: interior nodes of the wrinkled region (it starts at zero length and stays short)
WRINKLED_NODES = (0.25, 0.5, 0.75)


@dataclass(frozen=True)
class RelaxedLayout(Layout):
    """A :class:`~shooting_ref.multiple.Layout` with a hoop-wrinkled region at the far end.

    Attributes
    ----------
    wrinkled : tuple of float
        Interior nodes of the wrinkled region ``[theta_w, pi]`` as fractions of it (the
        free and contact regions end at ``theta_w`` for the free and compliant rims).
    """

    wrinkled: tuple = WRINKLED_NODES

    @property
    def n_lanes(self) -> int:
        return super().n_lanes + len(self.wrinkled) + 1

    def describe(self) -> str:
        return super().describe() + f"+{len(self.wrinkled) + 1}w"


class RelaxedShooting(MultipleShooting):
    """The multiple-shooting equations of a relaxed state (module notes).

    Parameters
    ----------
    model : Model
    kind : {None, "compliant"}
    """

    def __init__(self, model, kind):
        if kind not in (None, "compliant"):
            raise ValueError(f"no relaxed states for the {kind} rim")
        super().__init__(model, kind)
        self.nbc = 3  # rho'(pi), eta(pi) and the wrinkle boundary

    # -- layout and geometry ---------------------------------------------------------------
    def _node(self, layout: RelaxedLayout) -> int:
        """Index in ``X`` of the state at ``theta_w``."""
        return MultipleShooting.size(self, layout)

    def size(self, layout: RelaxedLayout) -> int:
        return self._node(layout) + 4 * (len(layout.wrinkled) + 1) + 1

    def tw_index(self, layout: RelaxedLayout) -> int:
        """Index in ``X`` of ``theta_w`` (the last entry)."""
        return self.size(layout) - 1

    def regions(self, layout: RelaxedLayout, C, tw):
        """Lane ends ``(theta_a, length)`` (complex if ``C`` or ``tw`` is) of every lane."""
        zero = 0.0 * C + 0.0 * tw
        theta_F = (math.pi - C + 0.0 * tw) if self.kind == "compliant" else tw + 0.0 * C
        tf = np.concatenate([[0.0], layout.free, [1.0]])
        theta_a = [tf[:-1] * theta_F]
        length = [np.diff(tf) * theta_F]
        if self.kind == "compliant":
            tc = np.concatenate([[0.0], layout.contact, [1.0]])
            theta_a.append(theta_F + tc[:-1] * (tw - theta_F))
            length.append(np.diff(tc) * (tw - theta_F))
        tw_ = np.concatenate([[0.0], layout.wrinkled, [1.0]])
        theta_a.append(tw + tw_[:-1] * (math.pi + zero - tw))
        length.append(np.diff(tw_) * (math.pi + zero - tw))
        return np.concatenate(theta_a), np.concatenate(length)

    def regions_of(self, layout, X):
        return self.regions(layout, X[3] if self.nz == 4 else 0.0, X[-1])

    def wrinkled_region(self, X) -> tuple[float, float]:
        return float(X[-1]), math.pi

    def branch_w(self, layout) -> np.ndarray:
        w = np.zeros(layout.n_lanes)
        w[layout.n_lanes - len(layout.wrinkled) - 1 :] = 1.0
        return w

    def _start_map(self, layout):
        rows = [list(v) for v in super()._start_map(layout)]
        jw = self._node(layout)
        for i in range(len(layout.wrinkled) + 1):
            rows.append([jw + 4 * i + c for c in range(4)])
        return np.array(rows)

    # -- integration -----------------------------------------------------------------------
    def _lanes(self, layout, X, copies: bool):
        X = np.asarray(X, dtype=float)
        if self.kind == "compliant" and not math.pi - X[3] < X[-1]:
            raise Breakdown(
                f"the wrinkle boundary theta_w = {X[-1]:.6g} reaches the contact junction "
                f"theta_c = {math.pi - X[3]:.6g} (relaxed states wrinkled across it are not built)",
                float(X[-1]),
            )
        y = self.starts(layout, X)
        n = y.shape[1]
        P, C, tw = X[2], (X[3] if self.nz == 4 else 0.0), X[-1]
        k, w = self.branch_k(layout), self.branch_w(layout)
        if not copies:
            theta_a, length = self.regions(layout, C, tw)
            return LaneSet(y, theta_a, length, np.full(n, P), k, n, w), n, 1
        nc = 4 + 1 + (self.nz == 4) + 1
        h = CS_STEP
        Y = np.tile(y, (1, nc)).astype(complex)
        Pc = np.full(nc * n, P, dtype=complex)
        Cc = np.full(nc * n, C, dtype=complex)
        Tc = np.full(nc * n, tw, dtype=complex)
        for c in range(4):
            Y[c, c * n : (c + 1) * n] += 1j * h
        Pc[4 * n : 5 * n] += 1j * h
        if self.nz == 4:
            Cc[5 * n : 6 * n] += 1j * h
        Tc[(nc - 1) * n :] += 1j * h
        theta_a = np.empty(nc * n, dtype=complex)
        length = np.empty(nc * n, dtype=complex)
        for c in range(nc):
            a, L = self.regions(layout, Cc[c * n], Tc[c * n])
            theta_a[c * n : (c + 1) * n], length[c * n : (c + 1) * n] = a, L
        return LaneSet(Y, theta_a, length, Pc, np.tile(k, nc), n, np.tile(w, nc)), n, nc

    # -- residual and Jacobian ------------------------------------------------------------
    def boundary_gap(self, layout, X):
        """``lam2^2 lam1 - 1`` at ``theta_w`` from the node state (0 on the boundary).

        Analytic in the entries of ``X`` (complex steps go through it)."""
        jw = self._node(layout)
        rho, _, drho, deta = (X[jw + c] for c in range(4))
        tw = X[-1]
        r = self.model.r
        rho0 = 1.0 + r * np.cos(tw)
        s = (drho * drho + deta * deta) ** 0.5
        return rho * rho * s / (r * rho0 * rho0) - 1.0

    def _weights(self, layout, X) -> np.ndarray:
        L = self.regions_of(layout, X)[1].real
        w = np.ones((len(L) - 1, 4))
        w[:, 2:] = L[:-1, None]
        return np.concatenate([w.ravel(), [L[-1], 1.0, 1.0]])

    def _assemble(self, layout, X, y_end):
        starts = self.starts(layout, X)
        n = starts.shape[1]
        R = np.empty(4 * (n - 1) + 3)
        R[: 4 * (n - 1)] = (y_end[:, :-1] - starts[:, 1:]).T.ravel()
        R[4 * (n - 1) :] = y_end[2, -1], y_end[1, -1], self.boundary_gap(layout, X)
        return R * self._weights(layout, X)

    def jacobian(self, layout, X):
        """Residual, sparse Jacobian ``dR/dX`` and the lanes' sensitivity blocks.

        As :meth:`MultipleShooting.jacobian`, with the complex-step copy of ``theta_w`` (it
        moves the lanes' ends) and the row of the wrinkle boundary.
        """
        X = np.asarray(X, dtype=float)
        res = self.integrate(layout, X, copies=True)
        smap = self._start_map(layout)
        lanes_n = smap.shape[0]
        nc = res.y_end.shape[1] // lanes_n
        Yc = res.y_end.reshape(4, nc, lanes_n)
        y_end = Yc[:, 0, :].real
        Phi = np.transpose(Yc.imag, (2, 0, 1)) / CS_STEP  # (n, 4, nc)
        R = self._assemble(layout, X, y_end)
        size = self.size(layout)
        copy_cols = [2] + ([3] if self.nz == 4 else []) + [size - 1]
        rows, cols, vals = [], [], []

        def put(r0, D, j):
            nr = D.shape[0]
            for c in range(4):
                if smap[j, c] >= 0:
                    rows.append(r0 + np.arange(nr))
                    cols.append(np.full(nr, smap[j, c]))
                    vals.append(D[:, c])
            for q, col in enumerate(copy_cols):
                rows.append(r0 + np.arange(nr))
                cols.append(np.full(nr, col))
                vals.append(D[:, 4 + q])

        for j in range(lanes_n - 1):
            r0 = 4 * j
            put(r0, Phi[j], j)
            for c in range(4):
                if smap[j + 1, c] >= 0:
                    rows.append(np.array([r0 + c]))
                    cols.append(np.array([smap[j + 1, c]]))
                    vals.append(np.array([-1.0]))
        r0 = 4 * (lanes_n - 1)
        put(r0, Phi[-1][[2, 1]], lanes_n - 1)
        # the wrinkle boundary: complex steps of the node state and of theta_w
        jw = self._node(layout)
        for col in [jw, jw + 2, jw + 3, size - 1]:
            Xc = X.astype(complex)
            Xc[col] += 1j * CS_STEP
            rows.append(np.array([r0 + 2]))
            cols.append(np.array([col]))
            vals.append(np.array([self.boundary_gap(layout, Xc).imag / CS_STEP]))
        rows, vals = np.concatenate(rows), np.concatenate(vals)
        w = self._weights(layout, X)
        J = sp.csr_matrix((vals * w[rows], (rows, np.concatenate(cols))), shape=(size - 1, size))
        return R, J, Phi

    # -- construction ------------------------------------------------------------------------
    def from_meridian(self, Z, traj_at, layout, tw: float) -> np.ndarray:
        """``X`` on ``layout`` with the boundary at ``tw`` from a meridian ``traj_at(theta)``."""
        X = np.empty(self.size(layout))
        X[: self.nz] = Z[: self.nz]
        X[-1] = tw
        C = Z[3] if self.nz == 4 else 0.0
        a = self.regions(layout, C, tw)[0].real
        fill_nodes(X, self._start_map(layout), traj_at(a))
        return X

    def scaled(self, layout, X, s: float) -> np.ndarray:
        """No scaling predictor past the onset: ``X`` itself (the guess of a one-point
        extrapolation)."""
        return np.array(X, dtype=float)

    def resample(self, layout, X, new):  # the layout is kept past the onset (module notes)
        raise NotImplementedError("relaxed states keep their layout")
