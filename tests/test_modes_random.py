"""The modes of both solvers on scenes drawn at random (the random-scene test's draw): every
law, free, compliant and rigid rims, fat and thin tori.

At the last requested state of each scene, the lowest 4 omega^2 of n = 0, 1, 2 and both
families: FE (P2, the scene's mesh: 256 or 512 elements, graded into a compliant rim's
penalty layer) against the shooting reference, relative to max(|shooting|, 1e-6 x the largest
of the set), rigid-body modes left out. Bound 1e-6 (the issue's); measured 2.3e-9 to 1.6e-7
(stiff rims, k up to 8.3e7: 4.5e-9 to 1.0e-7).
"""

from __future__ import annotations

import pytest

from fem_torus.fe import modes as fe_modes
from fem_torus.fe import trace_path as fe_trace
from fem_torus.modes import largest_elastic_difference
from fem_torus.studies.random_scenes import draw_scenes
from shooting_ref import modes as sh_modes
from shooting_ref import trace_path as sh_trace

#: Mooney-Rivlin rigid, Gent compliant (k = 2.3e7), Yeoh free, Ogden compliant (k = 3.2e4),
#: Gent rigid, neo-Hookean compliant (k = 8.3e7), neo-Hookean compliant (k = 1.9e5, r = 0.9),
#: neo-Hookean compliant (k = 53, r = 0.72), Gent compliant (k = 836), neo-Hookean free
INDICES = (0, 1, 3, 4, 5, 8, 12, 17, 21, 30)


@pytest.mark.slow
@pytest.mark.parametrize("index", INDICES)
def test_random_scene_modes_agree(index):
    scene = draw_scenes(40, seed=2026)[index]
    fe, sh = fe_trace(scene), sh_trace(scene)
    a = max((s for s in fe.states if s.kind in ("at_P", "at_rho0")), key=lambda s: s.step)
    b = min((s for s in sh.states if s.requested), key=lambda s: abs(s.P - a.P))
    assert abs(b.P - a.P) <= 1e-6 * a.P  # the same requested state (the paths agree to ~1e-7)
    A = fe_modes(a.solution, n=(0, 1, 2), count=4, control=scene)
    B = sh_modes(b.solution, n=(0, 1, 2), count=4, scene=scene)
    assert largest_elastic_difference(A, B, a.fields(), b.fields(), scene.torus.r) < 1e-6
