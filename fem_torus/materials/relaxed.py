"""The relaxed (tension-field) energy of a membrane law: wrinkled and slack points.

A membrane carries no compression. Where the taut-membrane energy would make a principal
stress resultant negative, the membrane wrinkles: fine wrinkles take up the excess width, the
stress across them is zero, and the energy is that of the taut direction alone (Pipkin's
relaxed energy). For an isotropic incompressible law W(lam1, lam2) the zero-stress boundaries
are the natural widths (:mod:`fem_torus.wrinkling`):

* T2 = 0  <=>  lam2 = lam1^(-1/2),  T1 = 0  <=>  lam1 = lam2^(-1/2),

and the relaxed energy, with the uniaxial energy w(lam) = W(lam, lam^(-1/2))
(:meth:`~fem_torus.materials.Material.uniaxial`), is

.. math::

    \\bar W(\\lambda_1, \\lambda_2) =
    \\begin{cases}
      W(\\lambda_1, \\lambda_2) & \\text{taut: } \\lambda_2 > \\lambda_1^{-1/2}
          \\text{ and } \\lambda_1 > \\lambda_2^{-1/2}, \\\\
      w(\\lambda_1) & \\text{wrinkled along the meridian: } \\lambda_1 > 1,\\;
          \\lambda_2 \\le \\lambda_1^{-1/2} \\;(T_2 = 0), \\\\
      w(\\lambda_2) & \\text{wrinkled around the circumference: } \\lambda_2 > 1,\\;
          \\lambda_1 \\le \\lambda_2^{-1/2} \\;(T_1 = 0), \\\\
      0 & \\text{slack: } \\lambda_1 \\le 1,\\; \\lambda_2 \\le 1,
    \\end{cases}

(w(lam2) = W(lam2^(-1/2), lam2) by isotropy). Its derivatives in the wrinkled-along-the-
meridian region are :math:`\\bar W_{,1} = w'(\\lambda_1) = W_{,1}(\\lambda_1,
\\lambda_1^{-1/2})`, :math:`\\bar W_{,11} = w''(\\lambda_1)`, and zero for every derivative in
lam2 (the other regions alike). At a boundary W_2 = 0 on the taut side, so the energy and
its gradient are continuous: the relaxed energy is C^1 and its second derivatives jump there.
It is the convex hull in lam2 of W along each line of constant lam1 (constant below the
natural width, W above, which is convex and increasing there), so its wrinkled states are
the membrane's minimisers.

Newton's method on the relaxed energy
-------------------------------------
The Newton matrix is the relaxed energy's Hessian on the side of the boundary where each
quadrature point lies: a generalised (Clarke) Jacobian of the C^1 gradient, which is
piecewise smooth, hence semismooth. Newton's method then converges superlinearly once the
points near a boundary keep their side, and quadratically after that, as with an active set;
a point crossing a boundary between iterates costs an iteration or two. In the
wrinkled region the hoop direction has no stiffness of its own (W_22 = W_12 = 0): the rho
unknowns there are held by the meridional tension's curvature term and the pressure.
"""

from __future__ import annotations

import numpy as np

from ._base import Material

__all__ = ["Relaxed", "TAUT", "WRINKLED_MERIDIONAL", "WRINKLED_CIRCUMFERENTIAL", "SLACK", "regions",
           "boundary_condition", "runs"]

TAUT, WRINKLED_MERIDIONAL, WRINKLED_CIRCUMFERENTIAL, SLACK = 0, 1, 2, 3


def regions(lam1, lam2) -> np.ndarray:
    """Region code of each point (module table), decided on the real parts of the stretches.

    Points on a boundary count as taut (both sides agree there to first order).
    """
    a = np.maximum(np.real(np.asarray(lam1)), 0.0)  # the sqrt of a folded state's stretch
    b = np.maximum(np.real(np.asarray(lam2)), 0.0)
    code = np.full(np.broadcast(a, b).shape, TAUT, dtype=np.int8)
    code[(a > 1.0) & (b * np.sqrt(a) < 1.0)] = WRINKLED_MERIDIONAL
    code[(b > 1.0) & (a * np.sqrt(b) < 1.0)] = WRINKLED_CIRCUMFERENTIAL
    code[(a <= 1.0) & (b <= 1.0)] = SLACK
    return code


def boundary_condition(code_a: int, code_b: int, lam1, lam2):
    """The function of the stretches that vanishes on the boundary between two regions.

    ``lam2 sqrt(lam1) - 1`` between taut and wrinkled along the meridian, ``lam1 sqrt(lam2) -
    1`` between taut and wrinkled around it, ``lam1 - 1`` between slack and wrinkled along
    the meridian, ``lam2 - 1`` otherwise (slack and wrinkled around it).
    """
    pair = {int(code_a), int(code_b)}
    if pair == {TAUT, WRINKLED_MERIDIONAL}:
        return lam2 * np.sqrt(lam1) - 1.0
    if pair == {TAUT, WRINKLED_CIRCUMFERENTIAL}:
        return lam1 * np.sqrt(lam2) - 1.0
    if pair == {SLACK, WRINKLED_MERIDIONAL}:
        return lam1 - 1.0
    return lam2 - 1.0


def runs(mask) -> list[tuple[int, int]]:
    """Index ranges ``(i, j)``, both ends included, of the runs of True in a 1-D mask."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool).ravel(), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


class Relaxed(Material):
    """The relaxed energy of ``law`` (module notes): what a membrane with wrinkles stores.

    Parameters
    ----------
    law : Material
        The taut-membrane law; its name, modulus, limit and checks are the relaxed law's.
    """

    relaxed = True

    def __init__(self, law: Material):
        self.law = law
        self.name = law.name
        self.limited = law.limited

    @property
    def modulus(self) -> float:
        return self.law.modulus

    def limit(self, lam1, lam2):
        return self.law.limit(lam1, lam2)

    def problem(self):
        return self.law.problem()

    def _relaxed(self, lam1, lam2, order: int) -> tuple:
        """The derivatives of one order: ``(W,)``, ``(W_1, W_2)`` or ``(W_11, W_12, W_22)``.

        The law's where taut; where wrinkled the uniaxial energy's derivative of that order in
        the taut direction's slot (the first for lam1, the last for lam2), zero in the others;
        zero where slack.
        """
        lam1, lam2 = np.broadcast_arrays(lam1, lam2)
        code = regions(lam1, lam2)
        taut = (self.law.energy, self.law.dW, self.law.d2W)[order](lam1, lam2)
        out = [np.array(v, copy=True) for v in ((taut,) if order == 0 else taut)]
        for region, lam, slot in ((WRINKLED_MERIDIONAL, lam1, 0), (WRINKLED_CIRCUMFERENTIAL, lam2, -1)):
            sel = code == region
            if sel.any():
                for v in out:
                    v[sel] = 0.0
                out[slot][sel] = self.law.uniaxial(lam[sel], order)[order]
        for v in out:
            v[code == SLACK] = 0.0
        return tuple(out)

    def energy(self, lam1, lam2):
        return self._relaxed(lam1, lam2, 0)[0]

    def dW(self, lam1, lam2):
        return self._relaxed(lam1, lam2, 1)

    def d2W(self, lam1, lam2):
        return self._relaxed(lam1, lam2, 2)

    def __repr__(self) -> str:
        return f"Relaxed({self.law!r})"
