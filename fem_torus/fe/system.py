"""The extended system of the path: equilibrium R(u, P) = 0 plus one constraint equation.

The unknowns are x = (u, P). The constraint row is one of

* ``P = value`` (load control, used for the start and for landing on ``output.at_P``),
* ``rho(0) = value`` (landing on ``output.at_rho0`` / ``path.rho0_max``),
* the pseudo arc-length equation t_a^T W (x - x_a) = s (the corrector of a path step).

W is the diagonal arc-length metric: ``mass / pi`` on u (so that the u part is a mean square
over the meridian, independent of the mesh) and ``1 / P_scale^2`` on P. The rim item
(:mod:`.rims`) assembles the equations: for the rigid rim the rows of the contact rho unknowns
are replaced by rho_a = a (the rim radius), at the nodes of a fixed mesh
(``fe.contact = "active-set"``) or with the junction vertex moving to the contact junction,
its theta an unknown (``fe.contact = "moving-node"``, :mod:`.junction`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..materials import Relaxed
from ..materials.relaxed import regions
from .linear import BorderedBand, SingularMatrix, band_abs_row_sums
from .rims import NoRim

__all__ = ["PathSystem"]


class PathSystem:
    """F(x) = [R(u, P); constraint] with its bordered band Jacobian.

    Parameters
    ----------
    problem : fem_torus.fe.assembly.Problem
        The problem when ``rim`` is not given (the rim item holds its problems otherwise).
    rim : rim item, optional
        The scene's rim (:mod:`.rims`, made by :func:`.rims.make_rim`); default none (free
        inflation, or a compliant rim on ``problem`` without refinement).
    P_scale : float
        Pressure scale of the arc-length metric.
    """

    def __init__(self, problem, rim=None, P_scale: float = 1.0):
        self.rim = rim if rim is not None else NoRim(problem)
        sp = self.rim.problem.space
        n = self.n = self.rim.problem.n
        self.weights = np.append(sp.mass / math.pi, 1.0 / P_scale**2)
        self.rho0_index = int(sp.rho_index[np.argmin(sp.scalar_pos)])
        self.rho_pi_index = int(sp.rho_index[np.argmax(sp.scalar_pos)])
        self.c = np.zeros(n + 1)
        self.value = 0.0
        self.kind = ""
        kl, ku = sp.kl, sp.ku
        # band slots of each row (for replacing a constrained row by the identity)
        i = np.arange(n)[:, None]
        j = i - np.arange(-ku, kl + 1)[None, :]
        ok = (j >= 0) & (j < n)
        self._row_slots = np.where(ok, (kl + ku + i - j) * n + np.clip(j, 0, n - 1), -1)
        self._last_x = None
        self._last_R = None
        self._arc = None
        self.newton_iterations = 0  # all Newton steps of all solves (for the benchmark)
        self.line_search_cuts = 0  # halvings of Newton steps by the line search
        self.step_cuts = 0  # rejected (halved) continuation steps

    def relax(self) -> bool:
        """Give every problem of this system the relaxed (tension-field) energy of its law.

        The path driver calls it at the wrinkling onset (``material.wrinkling = "relaxed"``);
        every problem of the rim item (a refinement's other anchors, a moved mesh) gets it
        too. False if the law was relaxed already.
        """
        law = self.problem.material
        if getattr(law, "relaxed", False):
            return False
        relaxed = Relaxed(law)
        for pb in self.rim.problems():
            pb.material = relaxed
        self.rim.forget()
        return True

    def regions(self, x) -> np.ndarray:
        """Relaxed energy: the region code of every quadrature point at x (taut, wrinkled,
        slack: :func:`fem_torus.materials.relaxed.regions`); an empty array otherwise."""
        pb = self.problem
        if not getattr(pb.material, "relaxed", False):
            return np.zeros(0, dtype=np.int8)
        y = pb.space.qp_values(x[: self.n])
        return regions(*pb.stretches(y))

    @property
    def problem(self):
        """The discrete problem of the current mesh (the rim item may move it)."""
        return self.rim.problem

    # -- constraints --------------------------------------------------------------------------
    def constrain(self, c, value: float, kind: str) -> None:
        """Constraint row c . x = value (``kind`` names it)."""
        self.c[:] = c
        self.value, self.kind = float(value), kind

    def constrain_P(self, value: float) -> None:
        """Constraint row P = value."""
        self.constrain_dof(self.n, value, "P")

    def constrain_rho0(self, value: float) -> None:
        """Constraint row rho(0) = value."""
        self.constrain_dof(self.rho0_index, value, "rho0")

    def constrain_dof(self, index: int, value: float, kind: str = "dof") -> None:
        """Constraint row x[index] = value (e.g. rho(pi) = a at a contact event)."""
        self.c[:] = 0.0
        self.c[index] = 1.0
        self.value, self.kind = float(value), kind

    def constrain_arc(self, t, x_ref, s: float) -> None:
        """Pseudo arc-length row t^T W (x - x_ref) = s."""
        self.c[:] = self.weights * t
        self.value, self.kind = float(self.c @ x_ref + s), "arc"
        self._arc = (np.array(t, dtype=float), np.array(x_ref, dtype=float), float(s))

    def carry_constraint(self, carry, old_slot: int, new_slot: int) -> None:
        """Re-express the constraint row after the rim moved the unknowns to another mesh.

        ``carry`` maps an unknown vector (u, P) of the old mesh onto the new one (the rim's
        transfer of the fields). The arc-length row's reference point and tangent are carried
        (the tangent as the difference of two carried points), so that the row still means the
        same hyperplane; a row fixing the unknown that moved (``old_slot``: the junction's
        theta_c) follows it to ``new_slot``. Rows on P, rho(0) and rho(pi) are unchanged.
        """
        if self.kind == "arc":
            t, x_ref, s = self._arc
            x_new, t_new = self.carried(carry, x_ref, t)
            self.constrain_arc(t_new, x_new, s)
        elif self.c[old_slot] == 1.0 and np.count_nonzero(self.c) == 1:
            self.constrain_dof(new_slot, self.value, self.kind)

    def carried(self, carry, x, t):
        """(carry(x), the direction t at x carried: the difference quotient of two carried
        points, carry(x + eps t) - carry(x) over eps)."""
        x_new = carry(x)
        eps = 1e-6 / max(float(np.max(np.abs(t[: self.n]))), 1e-300)
        return x_new, (carry(x + eps * t) - x_new) / eps

    # -- evaluation -------------------------------------------------------------------------------
    def evaluate(self, x):
        """Residual and bordered Jacobian at x; (None, None) at an invalid point."""
        if not np.all(np.isfinite(x)):
            return None, None
        return self.rim.evaluate(self, x)

    def assemble(self, pb, x, *, fixed=None, fixed_values=None):
        """Residual and Jacobian of ``pb`` at x, the rows ``fixed`` replaced by u = value.

        The rim items call it (:meth:`.rims.NoRim.evaluate`); ``fixed`` are the rho unknowns a
        rigid rim holds on its surface.
        """
        n = self.n
        u, P = x[:n], x[n]
        with np.errstate(all="ignore"):
            ev = pb.evaluate(u, P)
        if not ev.usable():
            return None, None
        self._last_x, self._last_R = x.copy(), ev.R
        F = np.empty(n + 1)
        F[:n] = ev.R
        R_P = ev.R_P
        band = ev.band
        if fixed is not None and fixed.size:
            F[fixed] = u[fixed] - fixed_values
            self._identity_rows(band, fixed)
            R_P = R_P.copy()
            R_P[fixed] = 0.0
        return self._finish(F, band, R_P, x)

    def _identity_rows(self, band, rows) -> None:
        slots = self._row_slots[rows]
        flat = band.reshape(-1)
        flat[slots[slots >= 0]] = 0.0
        sp = self.problem.space
        band[sp.kl + sp.ku, rows] = 1.0

    def _finish(self, F, band, R_P, x, u_eff=None, column=None):
        """The constraint row, the row scale and the bordered Jacobian (``u_eff``: the nodal
        values the band was assembled at, when they differ from x's; ``column``: (slot, dense
        column) replacing the band's column of that unknown)."""
        n = self.n
        u = x[:n] if u_eff is None else u_eff
        F[n] = self.c @ x - self.value
        sp = self.problem.space
        # row scale: sum_j |K_ij| max|u| (the size of the terms that cancel in R, whose
        # roundoff grows like 1/h^2: derivatives of nodal values) plus a pressure-sized floor,
        # so that one tolerance fits every mesh and order (a backward-error residual)
        scale = band_abs_row_sums(band, sp.kl, sp.ku) * float(np.max(np.abs(u)))
        scale += sp.mass * self.residual_scale(x[n])
        J = BorderedBand(band, sp.kl, sp.ku, R_P, self.c[:n], self.c[n], column=column)
        return F, _Jacobian(J, scale)

    def _on_moved_mesh(self, item, x, terms):
        """(u, P, u_eff, the evaluation on the moved mesh, terms(pb, u_eff, P)) of a junction
        item at x, or None at an invalid point (theta_c outside its window, a non-finite
        residual, tangent or term)."""
        n = self.n
        u, P = x[:n], x[n]
        if not item.valid(u):
            return None
        pb, u_eff, _theta_c = item.moved(self.problem, u)
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            ev = pb.evaluate(u_eff, P)
            extra = terms(pb, u_eff, P)
        self.problem.timer += time.perf_counter() - t0  # assembly on the moved mesh
        self.problem.calls += 1
        arrays = extra.values() if isinstance(extra, dict) else [extra]
        if not (ev.usable() and all(np.all(np.isfinite(a)) for a in arrays)):
            return None
        self._last_x, self._last_R = x.copy(), ev.R
        return u, P, u_eff, ev, extra

    def assemble_gliding(self, gj, x):
        """Residual and Jacobian with the compliant rim's gliding junction at theta_c
        (:class:`fem_torus.fe.layer.GradedJunction`): every Galerkin row on the moved mesh,
        the column of theta_c the residual's derivative in the mesh's motion."""
        out = self._on_moved_mesh(gj, x, gj.column)
        if out is None:
            return None, None
        _u, _P, u_eff, ev, col = out
        F = np.empty(self.n + 1)
        F[: self.n] = ev.R
        return self._finish(F, ev.band, ev.R_P, x, u_eff, column=(gj.slot, col))

    def assemble_moving(self, mj, x):
        """Residual and Jacobian with the junction vertex at theta_c (see :mod:`.junction`)."""
        n = self.n
        out = self._on_moved_mesh(mj, x, mj.junction_terms)
        if out is None:
            return None, None
        u, P, u_eff, ev, terms = out
        sp = self.problem.space
        kl, ku = sp.kl, sp.ku
        band = ev.band
        F = np.empty(n + 1)
        F[:n] = ev.R
        R_P = ev.R_P.copy()
        slot = mj.slot
        act = mj.dofs[mj.active]
        act = act[act != slot]
        # rows: contact nodes rho = a, the junction row G; column theta_c
        rows = np.append(act, slot)
        self._identity_rows(band, rows)
        band[:, slot] = 0.0
        fixed = np.zeros(n + 1, dtype=bool)
        fixed[rows] = True
        fixed[n] = True
        for idx, dR in ((terms["rows_m"], terms["dR_m"]), (terms["rows_p"], terms["dR_p"])):
            keep = ~fixed[idx]
            band[kl + ku + idx[keep] - slot, slot] += dR[keep]
        cols = terms["rows_m"]
        keep = (cols < n) & (cols != slot)
        band[kl + ku + slot - cols[keep], cols[keep]] = terms["dG"][keep]
        band[kl + ku, slot] = terms["dG_dt"]
        F[act] = u[act] - mj.bound
        F[slot] = terms["G"]
        R_P[act] = 0.0
        R_P[slot] = terms["dG_dP"]
        return self._finish(F, band, R_P, x, u_eff)

    def unconstrained_residual(self, x):
        """R(u, P) without the active-set rows (the reactions at the active rho nodes)."""
        if self._last_x is not None and np.array_equal(x, self._last_x):
            return self._last_R
        return self.problem.evaluate(x[: self.n], x[self.n], tangent=False).R

    def update(self, x, F) -> bool:
        """The rim's semi-smooth update after a Newton step; True when the equations changed."""
        return self.rim.update(self, x)

    # -- norms ----------------------------------------------------------------------------------
    def residual_scale(self, P) -> float:
        return 1.0 + abs(P)

    def residual_norm(self, F, J) -> float:
        """max_i |R_i| / (sum_j |K_ij| max|u| + m_i (1 + |P|)) and the constraint residual."""
        n = self.n
        ru = float(np.max(np.abs(F[:n]) / J.scale))
        rc = abs(F[n]) / (1.0 + abs(self.value))
        return max(ru, rc)

    def increment_norm(self, dx, x) -> float:
        n = self.n
        du = float(np.max(np.abs(dx[:n]))) / (1.0 + float(np.max(np.abs(x[:n]))))
        return max(du, abs(dx[n]) / (1.0 + abs(x[n])))

    # -- path geometry ----------------------------------------------------------------------------
    def wnorm(self, v) -> float:
        return math.sqrt(float(np.sum(self.weights * v * v)))

    def wdot(self, a, b) -> float:
        return float(np.sum(self.weights * a * b))

    def tangent(self, J, previous=None, sign: float = 1.0):
        """Unit (W-norm) path tangent from the Jacobian at a converged point.

        The tangent solves K t_u + R_P t_P = 0, i.e. t ~ (-K^{-1} R_P, 1); it is oriented along
        ``previous`` (or so that sign(t_P) = ``sign`` when there is none).
        """
        w = J.bordered.w
        t = np.append(-w, 1.0)
        t /= self.wnorm(t)
        if previous is not None:
            if self.wdot(t, previous) < 0.0:
                t = -t
        elif t[self.n] * sign < 0.0:
            t = -t
        return t


    def tangent_at(self, x, sign: float = 1.0):
        """The unit path tangent at a converged point x of this system (:meth:`tangent`, with
        sign(t_P) = ``sign``), from its Newton matrix there; None where that is singular or
        the tangent not finite."""
        try:
            F, J = self.evaluate(x)
        except (SingularMatrix, ArithmeticError, ValueError):
            return None
        if F is None:
            return None
        t = self.tangent(J, sign=sign)
        return t if np.all(np.isfinite(t)) else None


class _Jacobian:
    """Newton-facing wrapper: ``solve(F)`` returns J^{-1} F for the bordered system."""

    __slots__ = ("bordered", "scale")

    def __init__(self, bordered, scale):
        self.bordered = bordered
        self.scale = scale

    def solve(self, F):
        x, y = self.bordered.solve(F[:-1], F[-1])
        return np.append(x, y)
