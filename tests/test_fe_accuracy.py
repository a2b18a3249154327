"""``fe.accuracy``: the mesh picked so that every requested state's error estimate meets it.

* the scene keys: fe.accuracy picks the mesh only when neither fe.elements nor fe.mesh is given
  (given together: a one-line error); a replaced mesh drops the accuracy and the other way;
* the next mesh from the estimate's order (h^(2p) at the requested states);
* a free path asked for 1e-8: traced again on a finer mesh, its requested states within 1e-8 of
  a mesh 8 times finer, only the accepted run's states handed on, in order;
* a resume continues on the checkpoint's mesh;
* against the shooting reference at fe.accuracy = 1e-6 on every rim and past the onset (slow).
"""

from __future__ import annotations

import pytest

from fem_torus import load_scene
from fem_torus.errors import SceneError
from fem_torus.fe import trace_path
from fem_torus.fe.path import next_elements, slow_decrease


def test_accuracy_picks_the_mesh_only_when_no_mesh_is_given():
    scene = load_scene("paper-free-C0.3")
    assert scene.fe.elements is None and scene.fe.target_accuracy == 1e-6
    assert load_scene("paper-free-C0.3", ["fe.accuracy=1e-8"]).fe.target_accuracy == 1e-8
    fixed = load_scene("paper-free-C0.3", ["fe.elements=64"])
    assert fixed.fe.target_accuracy is None and fixed.fe.n_elements == 64
    assert load_scene("paper-free-C0.3", ["fe.mesh=uniform-64"]).fe.target_accuracy is None
    with pytest.raises(SceneError, match="fe.accuracy"):
        load_scene("paper-free-C0.3", ["fe.accuracy=1e-8", "fe.elements=64"])
    with pytest.raises(SceneError, match="fe.accuracy.*between"):
        load_scene("paper-free-C0.3", ["fe.accuracy=0.5"])
    # replacing one by the other (the studies' ladders do)
    acc = load_scene("paper-free-C0.3", ["fe.accuracy=1e-8"])
    assert acc.replace(**{"fe.elements": 32}).fe.target_accuracy is None
    assert fixed.replace(**{"fe.accuracy": 1e-7}).fe.target_accuracy == 1e-7


def test_the_next_mesh_follows_the_order_of_the_error():
    # P2: the error at the requested states falls like h^4: 4 times the error asks for 2^(1/2)
    # times the elements (aimed at half the accuracy: 2^(1/4) more), rounded up to a multiple
    # of 8; at least 1.25 times, at most twice
    assert next_elements(128, 2e-6, 1e-6, 2, 10_000) == 8 * -(-128 * (4.0 ** 0.25) / 8 // 1)
    assert next_elements(128, 1.1e-6, 1e-6, 2, 10_000) == 160
    assert next_elements(128, 1e-3, 1e-6, 2, 10_000) == 256
    assert next_elements(128, float("nan"), 1e-6, 2, 10_000) == 256  # a failed estimate
    assert next_elements(128, 1.0, 1e-6, 2, 200) == 200  # the largest mesh allowed
    assert next_elements(64, 1.5e-6, 1e-6, 1, 10_000) == 8 * -(-64 * (3.0 ** 0.5) / 8 // 1)


def test_a_refinement_that_does_not_pay_stops():
    # an estimate falling at first order where 4 is expected: the feature is not resolved
    assert slow_decrease([[128, 1e-4], [256, 5e-5]], 2) == pytest.approx(1.0)
    assert slow_decrease([[128, 1.6e-5], [256, 1e-6]], 2) is None  # order 4
    assert slow_decrease([[128, 1e-4]], 2) is None


@pytest.fixture(scope="module")
def free_to_1e8():
    handed = []
    sets = ["path.P_max=4", "output.at_P=[1, 2, 3, 4]", "output.at_rho0=[]"]
    res = trace_path(load_scene("paper-free-C0.3", [*sets, "fe.accuracy=1e-8"]),
                     on_state=lambda st: handed.append(("state", st)),
                     on_event=lambda ev: handed.append(("event", ev)))
    ref = trace_path(load_scene("paper-free-C0.3", [*sets, "fe.elements=1024"]))
    return res, handed, ref


def test_a_path_asked_for_1e8_is_traced_again_until_its_estimates_meet_it(free_to_1e8):
    res, _, ref = free_to_1e8
    assert res.completed
    meshes = res.stats["meshes"]
    # 128 elements: the largest estimate 8.3e-7 (measured), above 1e-8: a finer mesh
    assert meshes[0][0] == 128 and meshes[0][1] > 1e-8
    assert meshes[-1][1] <= 1e-8 and res.stats["elements"] == meshes[-1][0] > 128
    got = [s.row() for s in res.states if s.kind == "at_P"]
    want = [s.row() for s in ref.states if s.kind == "at_P"]
    assert len(got) == len(want) == 4
    for a, b in zip(got, want, strict=True):
        assert a["err_est"] <= 1e-8
        # the true error (1024 elements: about 1e-11 off) below the accuracy asked for
        for q in ("rho0", "rho_pi", "l1_pi", "l2_pi", "T1_pi", "T2_pi", "volume"):
            assert abs(a[q] - b[q]) / abs(b[q]) < 1e-8, (q, a["P"])
    # steps carry no estimate (only the requested states are estimated)
    assert all(s.row().get("err_est") is None for s in res.states if s.kind == "step")


def test_only_the_accepted_run_is_handed_on_in_path_order(free_to_1e8):
    res, handed, _ = free_to_1e8
    states = [x for kind, x in handed if kind == "state"]
    events = [x for kind, x in handed if kind == "event"]
    assert len(states) == len(res.states) and len(events) == len(res.events)
    assert [s.step for s in states] == list(range(len(states)))
    assert all(a is b for a, b in zip(states, res.states, strict=True))


def test_a_resume_continues_on_the_checkpoint_mesh(free_to_1e8):
    res, _, _ = free_to_1e8
    scene = load_scene("paper-free-C0.3", ["path.P_max=4", "output.at_P=[1, 2, 3, 4]",
                                           "output.at_rho0=[]", "fe.accuracy=1e-8"])
    marks = [i for i, s in enumerate(res.states) if s.checkpoint is not None]
    i = marks[len(marks) // 2]
    ck = res.states[i].checkpoint
    assert ck.elements == res.stats["elements"]
    again = trace_path(scene, resume=ck)
    assert again.stats["elements"] == ck.elements and again.stats["meshes"][0][0] == ck.elements
    rest = [s.row() for s in res.states[i + 1:]]
    got = [s.row() for s in again.states]
    assert len(got) == len(rest)
    for a, b in zip(got, rest, strict=True):
        for q in ("P", "rho0", "l2_pi"):
            assert a[q] == pytest.approx(b[q], rel=1e-12), (q, a["step"])


# Every scene class with no [fe] table (fe.accuracy = 1e-6 by default) against the shooting
# reference: every compared quantity of every requested state and located event within 1e-6.
CLASSES = [
    ("paper-free-C0.3", []),
    ("free-ogden", []),
    ("paper-compliant-k20-C0.3", []),  # its onset: 4e-6 on 128 elements, met on 208
    ("paper-compliant-k20-C0.3", ["rim.k=1e3", "path.P_max=4", "output.at_P=[1, 2, 4]"]),
    ("paper-compliant-k20-C0.3", ["rim.k=1e5", "path.P_max=4", "output.at_P=[1, 2, 4]"]),
    ("paper-rigid-C0.3", []),
    # the relaxed compliant path past the onset (5.8e-5 on 128 elements before the wrinkle
    # vertex; 7.9e-6 estimated with it, met on 256)
    ("paper-compliant-k20-C0.3", ["path.stop_at_wrinkling=false", "path.P_max=5.45",
                                  "output.at_P=[5.3, 5.45]"]),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, sets", CLASSES, ids=[f"{n}{'+' if s else ''}{'/'.join(s)[:30]}"
                                                     for n, s in CLASSES])
def test_a_scene_with_no_fe_table_meets_1e6_against_the_shooting_reference(name, sets):
    import shooting_ref
    from fem_torus.compare import compare_results

    scene = load_scene(name, sets)
    assert scene.fe.target_accuracy == 1e-6
    fe = trace_path(scene)
    sh = shooting_ref.trace_path(scene)
    assert fe.completed and sh.completed, (fe.reason, sh.reason)
    rows = [r for r in compare_results(fe, sh, scene) if r.verified and not r.note]
    assert rows
    worst = max(rows, key=lambda r: r.rel_diff)
    assert worst.rel_diff < 1e-6, (worst, fe.stats["meshes"])


def test_a_limit_point_is_estimated_at_its_rho0():
    """At the pressure maximum of the neo-Hookean torus a fixed P has no regular solution on
    the refined mesh: refined at the state's rho(0), the estimate is within a factor 3 of the
    true error (a mesh 8 times finer); at a fixed P it was the square root of it."""
    import math

    from fem_torus.fe.estimate import estimate_of

    def limit(n, *extra):
        res = trace_path(load_scene("free-neo-hookean", [f"fe.elements={n}", *extra]))
        (st,) = [s for s in res.states if s.kind == "limit_point"]
        return st.row()

    a, ref = limit(32, "fe.error_estimate=true"), limit(256)
    true = estimate_of(a, ref, math.inf)
    assert true > 1e-9  # (measured 5.1e-6 on 32 elements, T2(pi))
    assert 0.3 <= a["err_est"] / true <= 3.0, (a["err_est"], true)
