"""Scenes drawn at random from the domain in which both solvers are expected to finish.

The domain (README, "Where both solvers finish"): sectional radius ``r`` in [0.05, 0.95],
every material law (Mooney-Rivlin ``C2`` in [0, 5], neo-Hookean, Yeoh, Gent, Ogden), free
inflation, a compliant rim with ``k`` in [1, 1e8] (log-uniform) or the rigid rim, of radius
1 - r or with a gap (0.6 (1 - r) to 1 - r); the path runs until the outer equator has
stretched by ``STRETCH_MAX`` or to the impending-wrinkling state, whichever comes first, or
for a third of the free and compliant scenes past the onset on the relaxed energy, and lands
on outer-equator radii on the way; lift-off and touch-down are followed as they come.
:func:`draw_scenes` makes such scenes from a seed; :func:`run_scene` traces one with both
solvers and compares the requested states.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..app import SOLVERS
from ..compare import compare_results, requested_rows
from ..fe.layer import default_refinement
from ..materials import from_spec
from ..scene import scene_from_dict

log = logging.getLogger(__name__)

__all__ = ["DOMAIN", "STRETCH_MAX", "draw_scenes", "run_scene", "SceneOutcome", "tolerance",
           "contact_events", "LAWS"]

#: the domain of the random scenes
DOMAIN = {"r": (0.05, 0.95), "C2": (0.0, 5.0), "log10_k": (0.0, 8.0), "gap": (0.6, 1.0)}
#: the laws drawn (a fifth each) and the ranges of their constants
LAWS = ("mooney-rivlin", "neo-hookean", "yeoh", "gent", "ogden")
#: the path ends when rho(0) = STRETCH_MAX (1 + r) (or at the wrinkling onset) ...
STRETCH_MAX = 1.25
_STRETCHES = (1.05, 1.15, 1.25)
#: ... or, for the scenes traced past the onset on the relaxed energy, RELAXED_MAX (1 + r)
RELAXED_MAX = 2.6
_RELAXED_STRETCHES = (1.6, 2.2, 2.6)
_STRESSES = ("T1_0", "T2_0", "T1_pi", "T2_pi")  # requested outer-equator stretches rho(0) / (1 + r)


def _law(rng, name: str) -> dict:
    """A material table of the law ``name`` with constants drawn from stable ranges."""
    if name == "mooney-rivlin":
        return {"C2": round(float(rng.uniform(*DOMAIN["C2"])), 3)}
    if name == "neo-hookean":
        return {"model": "neo-hookean"}
    if name == "yeoh":  # strain-stiffening, every constant >= 0 (stable at every stretch)
        return {"model": "yeoh", "C10": 1.0, "C20": round(float(rng.uniform(0.0, 0.1)), 4),
                "C30": round(float(rng.uniform(0.0, 0.005)), 5)}
    if name == "gent":  # mu = 2: neo-Hookean at small strain
        return {"model": "gent", "mu": 2.0, "Jm": round(float(rng.uniform(20.0, 100.0)), 2)}
    # two-term Ogden with mu_p alpha_p > 0 (alpha = [a, -2] with mu = [4 / a, -2 c]: the
    # Mooney-Rivlin law C1 = 1, C2 = c at a = 2)
    a1 = round(float(rng.uniform(1.3, 3.0)), 3)
    c = round(float(rng.uniform(0.0, 0.5)), 3)
    return {"model": "ogden", "mu": [round(4.0 / a1, 6), -2.0 * c], "alpha": [a1, -2.0]}


def draw_scenes(n: int, seed: int, *, elements: int = 256) -> list:
    """``n`` scenes drawn with ``numpy.random.default_rng(seed)``.

    The law is drawn among :data:`LAWS` (a fifth each). A quarter of the scenes are free, a
    quarter have the rigid rim and half a compliant rim; a quarter of the rims leave a gap
    (``rim.radius`` between 0.6 (1 - r) and 1 - r), so that the path starts free and
    touches down. Four in nine of the free and compliant scenes with r <= 0.8 (the shooting
    reference's relaxed problem: one wrinkled region at the inner equator; a fatter torus,
    relaxed to large stretch, falls back to P ~ 0 past its pressure maxima, where the
    reference's search stalls) run past the wrinkling onset on the relaxed energy, to
    rho(0) = :data:`RELAXED_MAX` (1 + r); the others stop at the onset or at rho(0) =
    :data:`STRETCH_MAX` (1 + r). The FE mesh has ``elements`` P2 elements, twice as many for
    the relaxed paths and for ``r > 0.8``: there the inner equator's radius ``1 - r`` is small
    and its stretch gradients steep (the wrinkling onset of a free ``r = 0.92`` torus is off by
    5e-4, 3.4e-5, 2.2e-6 on 128, 256, 512 elements: order 4).
    """
    rng = np.random.default_rng(seed)
    scenes = []
    for i in range(n):
        r = round(float(rng.uniform(*DOMAIN["r"])), 4)
        law = _law(rng, LAWS[int(rng.integers(len(LAWS)))])
        u = float(rng.uniform())
        log_k = float(rng.uniform(*DOMAIN["log10_k"]))
        gap = float(rng.uniform()) < 0.25
        radius = round((1.0 - r) * float(rng.uniform(*DOMAIN["gap"])), 6)
        # a third of all scenes: 4 in 9 of the free and compliant ones
        relaxed = float(rng.uniform()) < 4.0 / 9.0 and not 0.25 <= u < 0.5 and r <= 0.8
        stretches = _RELAXED_STRETCHES if relaxed else _STRETCHES
        raw = {
            "name": f"random-{seed}-{i:02d}",
            "torus": {"r": r},
            "material": law,
            "path": {"rho0_max": (1.0 + r) * stretches[-1], "stop_at_wrinkling": not relaxed},
            "output": {"at_rho0": [(1.0 + r) * s for s in stretches[:-1]]},
            # twice the elements for a fat torus and for the long relaxed paths (lambda1 up to ~8
            # at the inner equator; a compliant rim's contact angle just before a lift-off there
            # was 3.7e-5 off on 256 elements, 8e-8 on 512)
            "fe": {"elements": elements * (2 if r > 0.8 or relaxed else 1)},
        }
        if u < 0.25:
            pass
        elif u < 0.5:
            raw["rim"] = {"kind": "rigid"}
        else:
            raw["rim"] = {"kind": "compliant", "k": float(f"{10.0**log_k:.4g}")}
        if "rim" in raw and gap:
            raw["rim"]["radius"] = radius
        scenes.append(scene_from_dict(raw))
    return scenes


def tolerance(scene) -> float:
    """Expected largest relative FE-shooting difference of a scene's requested states.

    1e-5 (P2 on 256 elements) for free inflation, the rigid rim (the moving junction vertex)
    and compliant rims whose penalty layer at the contact junction the FE resolves: the split
    Gauss rule, with the automatic junction refinement once the layer is thinner than an
    element (:func:`fem_torus.fe.layer.default_refinement`). A rim so stiff that even the
    refinement would need more than :data:`~fem_torus.fe.layer.MAX_PARTS` parts is left to
    the nodal rule, which leaves that layer, ``~ sqrt((1 + C2) / k)`` wide, unresolved: its
    contact angle and length carry an error of up to a few per cent of the layer's share,
    hence 5e-2 (no such rim in the domain of :func:`draw_scenes` on 256 elements).
    """
    rim = scene.rim
    if rim is None or rim.kind == "rigid":
        return 1e-5
    h = math.pi / scene.fe.n_elements
    modulus = from_spec(scene.material).modulus  # 1 + C2 for Mooney-Rivlin
    delta = math.sqrt(modulus / rim.k)
    if h > delta and default_refinement(rim.k, modulus, h, scene.fe.order) == 0:
        return 5e-2
    return 1e-5


@dataclass
class SceneOutcome:
    """Both solvers on one scene.

    Attributes
    ----------
    compared : int
        Requested states reached by both solvers.
    worst, worst_where : float, str
        Largest relative difference over the compared states and quantities, and where
        (stress resultants relative to the state's largest resultant at the equators).
    onset : tuple of float or None
        Pressures of the wrinkling onset (FE, shooting) if both paths found it.
    missing : list of str
        Requested states reached by one solver only (a disagreement about where the path
        ends).
    contact_events : list of tuple
        ``(kind, P_fe, P_shooting)`` of the lift-offs and touch-downs of the two paths in path
        order (None for a P the other solver lacks).
    estimates : list of tuple
        ``(state, err_est, true)`` of each requested state both reached whose FE row has an
        error estimate (``fe.error_estimate`` or ``fe.accuracy``): the estimate and the true
        error, the FE row's relative difference from the reference's over the estimated
        quantities with the estimate's floors (:func:`fem_torus.fe.estimate.estimate_of` at
        p = infinity: no Richardson factor).
    """

    scene: object
    fe_completed: bool
    fe_reason: str
    shooting_completed: bool
    shooting_reason: str
    compared: int
    worst: float
    worst_where: str
    fe_s: float
    shooting_s: float
    onset: tuple | None = None
    missing: list = field(default_factory=list)
    contact_events: list = field(default_factory=list)
    estimates: list = field(default_factory=list)

    @property
    def finished(self) -> bool:
        """Both paths reached their end (``path.rho0_max`` or the wrinkling onset)."""
        return self.fe_completed and self.shooting_completed


def _onset(result):
    for ev in result.events:
        if ev["kind"] == "wrinkling_onset":
            return float(ev["P"])
    return None


def run_scene(scene) -> SceneOutcome:
    """Trace ``scene`` with the FE solver and the shooting reference; compare the requested states."""
    t0 = time.perf_counter()
    fe = SOLVERS["fe"].trace_path(scene)
    t1 = time.perf_counter()
    sh = SOLVERS["shooting"].trace_path(scene)
    t2 = time.perf_counter()
    rows = [row for row in compare_results(fe, sh, scene) if row.verified]
    # stress resultants are measured against the state's stress level (its largest resultant
    # at the equators): near the onset T2 -> 0, and a relative difference of a vanishing
    # quantity says nothing about the solution
    level = {}
    for row in rows:
        if row.quantity in _STRESSES:
            level[row.state] = max(level.get(row.state, 0.0), abs(row.shooting))
    worst, where = 0.0, ""
    for row in rows:
        rel = row.rel_diff
        if row.quantity in _STRESSES:
            rel = row.abs_diff / max(level[row.state], 1e-12)
        if rel > worst:
            worst, where = rel, f"{row.quantity} at {row.state}"
    onsets = (_onset(fe), _onset(sh))
    onset = onsets if None not in onsets else None
    if onset is not None:
        rel = abs(onset[0] - onset[1]) / onset[1]
        if rel > worst:
            worst, where = rel, "P of the wrinkling onset"
    reached = [set(requested_rows(res, scene)) for res in (fe, sh)]
    return SceneOutcome(
        scene, bool(fe.completed), fe.reason, bool(sh.completed), sh.reason,
        len(reached[0] & reached[1]), worst, where, t1 - t0, t2 - t1, onset,
        sorted(reached[0] ^ reached[1]), contact_events(fe, sh), estimates(fe, sh, scene),
    )  # fmt: skip


def estimates(fe, sh, scene) -> list:
    """``(state, err_est, true error)`` of the requested states of two paths (SceneOutcome)."""
    from ..fe.estimate import estimate_of

    ref = requested_rows(sh, scene)
    out = []
    for label, row in requested_rows(fe, scene).items():
        est = row.get("err_est")
        if est is None or label not in ref:
            continue
        out.append((label, float(est), estimate_of(row, ref[label], math.inf)))
    return out


def contact_events(fe, sh) -> list:
    """``(kind, P_fe, P_shooting)`` of the two paths' contact events, paired in path order."""
    def events(result):
        return [(ev["kind"], float(ev["P"])) for ev in result.events
                if ev["kind"] in ("contact_lost", "contact_made")]

    a, b = events(fe), events(sh)
    pairs = []
    for i in range(max(len(a), len(b))):
        ka, Pa = a[i] if i < len(a) else (None, None)
        kb, Pb = b[i] if i < len(b) else (None, None)
        pairs.append((ka if ka == kb else f"{ka} / {kb}", Pa, Pb))
    return pairs
