"""Shooting reference solver for the inflation of a hyperelastic torus on a rim (Mooney-Rivlin,
Yeoh, Gent, Ogden: ``shooting_ref.material``).

The method of Tamadapu & DasGupta (2014): the meridian equations are integrated as
initial-value problems (scipy DOP853 at tight tolerance) and the unknown initial values and
pressure are found from the far-end conditions. The default search, ``newton``, uses
*multiple* shooting (``multiple``): the meridian is split into segments short enough that
each integration is well conditioned -- near P = 0 and on stiff rims single shooting
amplifies perturbations by up to ``e^6700`` -- and Newton's method with an exact (complex-step)
sparse Jacobian solves for all segment starts at once. The paper's single-shooting
Nelder-Mead search, ``nelder-mead``, is used where single shooting is well conditioned
(P >~ 0.3 on the paper's scenes). The path starts at a small pressure ``shooting.P_first``
(``start``) and is followed by continuation in rho(0) (free, compliant rim) or in the
contact angle C (rigid rim; the compliant rim at small P), ``continuation``. Past the
wrinkling onset (T2 = 0 at the inner equator) the path goes on with relaxed (tension-field)
states, ``relaxed``: a hoop-wrinkled region ``[theta_w, pi]`` with the uniaxial energy
``W(lam1, lam1^(-1/2))`` and T2 = 0, its boundary ``theta_w`` an unknown. Each rim is one
item (``rims``: free, compliant, rigid; radius ``a = rim.radius``, default 1 - r); the path
switches between the rim's problem and the free one at the located events ``contact_lost``
(lift-off: C -> 0) and ``contact_made`` (touch-down: rho(pi) falls to a). Under volume or gas
control (``load.control``, ``control``) the same path lands on requested volumes and amounts
of gas; every state has the slope ``dP_dV`` of the pressure-volume curve from its path tangent.
The small vibrations of a state (``vibration``, :func:`modes`) solve the linearised meridian
equations as a two-point eigenvalue problem, and ``modes.track`` locates where an elastic
omega^2 of a wavenumber crosses zero along the path (``instability`` events).

It imports nothing from the finite-element package but the scene format and the results
contract (``fem_torus.results``, with the result stage ``fem_torus.pipeline`` that completes
each converged state the same way for both solvers), so that it can judge the FE results
independently: its solution is computed here alone.

Examples
--------
>>> from fem_torus.scene import load_scene
>>> from shooting_ref import trace_path
>>> result = trace_path(load_scene("paper-free-C0.3"))  # doctest: +SKIP
"""

from .checkpoint import Checkpoint
from .continuation import trace_path
from .meridian import Model
from .multiple import Layout, MultipleShooting
from .problems import CompliantProblem, FreeProblem, RigidProblem
from .relaxed import RelaxedLayout, RelaxedShooting
from .rims import CompliantRim, FreeRim, RigidRim, Rim, rim_item
from .state import ShootingState
from .vibration import modes

__all__ = [
    "trace_path",
    "modes",
    "Checkpoint",
    "ShootingState",
    "Model",
    "MultipleShooting",
    "Layout",
    "RelaxedShooting",
    "RelaxedLayout",
    "FreeProblem",
    "CompliantProblem",
    "RigidProblem",
    "Rim",
    "FreeRim",
    "CompliantRim",
    "RigidRim",
    "rim_item",
]
