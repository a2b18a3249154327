"""The rim of a multiple-shooting problem as one object: free, compliant or rigid.

Each rim item says what the multiple-shooting equations (``multiple``) need from it -- the
unknowns it adds to ``Z``, where its integrated free region ends, whether its contact region
is integrated as lanes, its far-end residual rows and their sensitivities -- and which
event of the path it watches for (``continuation``):

=========  =========================  ================  =========================================
item       ``Z``                      far end           event watched (and the function whose
                                                        sign change it is)
=========  =========================  ================  =========================================
free       ``(rho(0), eta'(0), P)``   ``(rho'(pi),      ``contact_made``: ``rho(pi) - a`` falls
                                      eta(pi))``        to 0 (only in a scene with a rim)
compliant  ``(rho(0), eta'(0), P,     ``(rho'(pi),      ``contact_lost``: the contact angle
           C)``                       eta(pi))``        ``C`` falls to 0
rigid      ``(rho(0), eta'(0), P,     ``(rho(pi-C) - a, ``contact_lost``: ``C`` falls to 0
           C)``                       rho'(pi-C),
                                      eta(pi))``
=========  =========================  ================  =========================================

``a`` is the rim radius (``Model.rim_radius``). At ``C = 0`` the rim problems *are* the free
problem with the extra equation ``rho(pi) = a`` (``P`` an unknown): the rigid contact region
has zero length, the compliant contact lanes too. This is how lift-off and touch-down are
located and how the path passes from one problem to the other: replace the item.

:func:`rim_item` maps a scene's rim kind (None, ``"compliant"``, ``"rigid"``) to its item; it
is the one place that reads the kind string.
"""

from __future__ import annotations

import math

import numpy as np

from .lanes import CS_STEP
from .meridian import first_integral
from .problems import ContactRegion

__all__ = ["Rim", "FreeRim", "CompliantRim", "RigidRim", "rim_item", "as_rim", "RIM_CODES"]


class Rim:
    """Base of the rim items (see the module notes); the free membrane's defaults.

    Attributes
    ----------
    kind : str or None
        The scene's name of the rim (None: free).
    code : float
        Its number in a checkpoint (:data:`RIM_CODES`).
    nz : int
        Entries of ``Z``: 3 without a contact angle, 4 with one.
    nbc : int
        Far-end residual rows.
    contact_lanes : bool
        True if the contact region ``[pi - C, pi]`` is integrated as lanes (compliant rim),
        with a junction node ``(eta, rho', eta')`` at ``rho = a``.
    watches : str
        The event of the path this problem ends at.
    """

    kind: str | None = None
    code = 0.0
    nz = 3
    nbc = 2
    contact_lanes = False
    watches = "contact_made"

    def free_end(self, C):
        """End ``theta_F`` of the integrated free region (``pi``, or ``pi - C``)."""
        return math.pi + 0.0 * C

    def contact_k(self, model) -> float:
        """Stiffness on the contact lanes (0 where the contact region is not integrated)."""
        return 0.0

    def far_end(self, model, y_end, X):
        """Far-end residual rows from the last lane's end state; ``(rows, contact region)``.

        Free and compliant: :math:`(\\rho'(\\pi), \\eta(\\pi))`.
        """
        return np.array([y_end[2], y_end[1]]), None

    def far_end_weights(self, length: float) -> list:
        """Row weights of :meth:`far_end`: the last segment's ``length`` for slopes, else 1."""
        return [length, 1.0]

    def far_end_sensitivity(self, model, last, Yc_last, X, nc) -> np.ndarray:
        """``d rows / d (start state, P[, C])`` of the last lane (nbc x nc), from its
        sensitivity ``last`` (4 x nc) and its complex-step end states ``Yc_last`` (4 x nc)."""
        return last[[2, 1]]

    def margin(self, state, model) -> float:
        """The function whose sign change is the watched event: ``rho(pi) - a``."""
        return float(state.values["rho_pi"]) - model.rim_radius


class FreeRim(Rim):
    """No contact: the free membrane (also the free branch of a scene with a rim)."""


class CompliantRim(Rim):
    """The compliant rim: penalty ``(k/2) <a - rho>_+^2`` per unit deformed area, its contact
    region ``[pi - C, pi]`` integrated on the ``k`` branch from the junction ``rho = a``."""

    kind = "compliant"
    code = 1.0
    nz = 4
    contact_lanes = True
    watches = "contact_lost"

    def free_end(self, C):
        return math.pi - C

    def contact_k(self, model) -> float:
        return model.k

    def margin(self, state, model) -> float:
        """The contact angle ``C``."""
        return float(state.Z[3])


class RigidRim(Rim):
    r"""The rigid frictionless rim ``rho >= a``: contact region ``[pi - C, pi]`` with
    ``rho = a``, ``eta'`` from the shared first integral (:class:`~shooting_ref.problems.ContactRegion`).

    Far-end rows :math:`(\rho(\pi - C) - a,\ \rho'(\pi - C),\ \eta(\pi - C) + \Delta\eta_c)`,
    :math:`\Delta\eta_c = \int_{\pi - C}^{\pi} \eta'_c\,d\theta` the contact region's rise.
    """

    kind = "rigid"
    code = 2.0
    nz = 4
    nbc = 3
    watches = "contact_lost"

    def free_end(self, C):
        return math.pi - C

    def far_end(self, model, y_end, X):
        P, C = X[2], X[3]
        theta_j = math.pi - C
        L = float(first_integral(math.cos(theta_j), y_end[0], y_end[2], y_end[3], P, model.r, model.material))
        region = ContactRegion(model, theta_j, L, P)
        return np.array([y_end[0] - model.rim_radius, y_end[2], y_end[1] + region.rise()]), region

    def far_end_weights(self, length: float) -> list:
        return [1.0, length, 1.0]

    def far_end_sensitivity(self, model, last, Yc_last, X, nc) -> np.ndarray:
        D = np.empty((3, nc))
        D[0], D[1] = last[0], last[2]
        D[2] = last[1] + self._rise_derivative(model, Yc_last, X, nc)
        return D

    def margin(self, state, model) -> float:
        """The contact angle ``C``."""
        return float(state.Z[3])

    @staticmethod
    def _rise_derivative(model, Yc_last, X, nc):
        """Derivative of the contact region's rise along every complex-step copy."""
        m = model
        P, C = X[2], X[3]
        h = CS_STEP
        Pc = np.full(nc, P, dtype=complex)
        Pc[4] += 1j * h
        Cc = np.full(nc, C, dtype=complex)
        if nc == 6:
            Cc[5] += 1j * h
        theta_j = math.pi - Cc
        y = Yc_last
        L = first_integral(np.cos(theta_j), y[0], y[2], y[3], Pc, m.r, m.material, 0.0)
        region = ContactRegion(m, math.pi - C, float(L[0].real), P)
        dL, dP, dth = region.rise_gradient()
        out = dL * L.imag / h
        out[4] += dP
        if nc == 6:
            out[5] -= dth  # theta_j = pi - C
        return out


_ITEMS = {None: FreeRim, "compliant": CompliantRim, "rigid": RigidRim}
#: checkpoint codes of the items
RIM_CODES = {cls.code: cls for cls in _ITEMS.values()}


def rim_item(kind: str | None) -> Rim:
    """The rim item of a scene's rim kind (None: free, ``"compliant"``, ``"rigid"``)."""
    try:
        return _ITEMS[kind]()
    except KeyError:
        raise ValueError(f"no rim kind {kind!r} (allowed: None, 'compliant', 'rigid')") from None


def as_rim(rim) -> Rim:
    """``rim`` itself if it is a rim item, else the item of the kind it names."""
    return rim if isinstance(rim, Rim) else rim_item(rim)
