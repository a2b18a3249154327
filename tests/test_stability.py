"""The hardest FE rows of the stability study (``fem-torus study stability``), pinned.

Each test runs the FE solver on a case of :data:`fem_torus.studies.stability.CASES` and checks
it against numbers of the shooting reference (``shooting_ref``, rtol 1e-12, quoted to the
digits that matter) or, where shooting has no answer, against a finer FE discretisation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.fe import trace_path
from fem_torus.results import EMPTY_WHEN_TAUT
from fem_torus.studies.stability import CASES, fe_shooting_diff


def _case(name: str, *extra: str):
    case = next(c for c in CASES if c.name == name)
    return load_scene(case.base, [*case.overrides, *extra])


def _requested(result) -> dict:
    return {(s.kind, round(s.P, 9)): s.row() for s in result.states if s.requested}


def _max_lam1(result) -> float:
    return max(max(r["l1_max"], r["l1_0"], r["l1_pi"]) for r in result.rows())


def _by(result, kind):
    return [s.row() for s in result.states if s.kind == kind]


# shooting_ref, the rigid rim (C2 = 0.3, r = 0.5) at P = 4: the k -> inf limit of the penalty
RIGID_RHO0_P4 = 1.7511010964
RIGID_CONTACT_LENGTH_P4 = 0.33956768


def test_penalty_at_the_rigid_limit_k_1e8():
    # the base mesh alone (no junction refinement): the nodal rim rule, the rigid rim's limit
    res = trace_path(_case("k=1e8", "fe.junction_refinement=0", "fe.elements=128"))
    assert res.completed and res.reason == ""
    # no penetration beyond the penalty's own sigma_n / k (measured 7e-8 at P = 4)
    gap = max(float(np.max(0.5 - s.fields()["rho"])) for s in res.states)
    sigma = max(float(np.max(s.fields()["sigma_n"])) for s in res.states)
    assert gap == pytest.approx(sigma / 1e8, rel=1e-9) and gap < 1e-7
    (at4,) = [r for r in _by(res, "at_P") if r["P"] == 4.0]
    # fields: the rigid limit to O(1/k) = 1e-8 plus the 128-element contact error (1.2e-6)
    assert at4["rho0"] == pytest.approx(RIGID_RHO0_P4, rel=5e-6)
    # the junction from the nodal force balance is first order in h: measured 5e-4
    assert at4["contact_length"] == pytest.approx(RIGID_CONTACT_LENGTH_P4, rel=2e-3)


# shooting_ref, the compliant rim k = 1e8 (C2 = 0.3, r = 0.5) at P = 4: its contact length lies
# 1.1e-3 above the rigid rim's (the penalty layer, ~sqrt(1.3 / k) = 1.1e-4 rad wide)
K1E8_RHO0_P4 = 1.7511010943
K1E8_CONTACT_LENGTH_P4 = 0.339942947
K1E8_CONTACT_ANGLE_P4 = 0.2127521925


@pytest.mark.slow
def test_k_1e8_resolved_by_the_automatic_junction_refinement():
    # 128 base elements with the gliding junction: 41 more, graded into the layer from
    # delta / 4 on both sides (the four elements at the junction in 431 parts each before)
    res = trace_path(_case("k=1e8"))
    assert res.completed
    assert res.states[-1].solution.fe_problem.space.n_elements == 169
    (at4,) = [r for r in _by(res, "at_P") if r["P"] == 4.0]
    # measured 8e-10, 3.7e-8 and 7.7e-9 rad (the largest over P = 1, 2, 4: 4.8e-7, T2_min)
    assert at4["rho0"] == pytest.approx(K1E8_RHO0_P4, rel=1e-8)
    assert at4["contact_length"] == pytest.approx(K1E8_CONTACT_LENGTH_P4, rel=5e-7)
    assert abs(at4["contact_angle"] - K1E8_CONTACT_ANGLE_P4) < 5e-7


@pytest.mark.slow
def test_k_1e8_starts_on_2048_elements_and_converges_to_the_rigid_rim():
    # the first Newton step into a rim this stiff overshoots; the start stiffens the rim
    # step by step (fem_torus.fe.start) instead of failing at P = 0
    res = trace_path(_case("k=1e8", "fe.elements=2048", "fe.junction_refinement=0"))
    assert res.completed
    (at4,) = [r for r in _by(res, "at_P") if r["P"] == 4.0]
    assert at4["rho0"] == pytest.approx(RIGID_RHO0_P4, rel=1e-7)  # measured 1e-8
    assert at4["contact_length"] == pytest.approx(RIGID_CONTACT_LENGTH_P4, rel=1e-4)  # 3e-5


@pytest.mark.slow
def test_stiff_rim_k_1e5_resolved_on_2048_elements():
    res = trace_path(_case("k=1e5 2048el"))
    assert res.completed
    (at1,) = [r for r in _by(res, "at_P") if r["P"] == 1.0]
    # shooting 0.0982800881 (the junction layer sqrt(T/k) ~ 2e-3 is resolved: measured 2e-6;
    # 128 elements miss it by 1.6e-2)
    assert at1["contact_length"] == pytest.approx(0.0982800881, rel=2e-5)


# The cases below run past the wrinkling onset; their numbers are those of the taut-membrane
# (unrelaxed) path of both solvers, which tests the solvers' reach at large stretches. The
# relaxed paths past the onset are tested in tests/test_relaxed.py.
UNRELAXED = ("material.wrinkling=none",)


@pytest.mark.slow
def test_strongly_stiffening_material_C2_5():
    res = trace_path(_case("C2=5", *UNRELAXED))
    assert res.completed
    (onset,) = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    # shooting: onset P = 16.9373452 at the inner equator, P = 28.2634627 at rho(0) = 2,
    # largest lam1 9.7546; FE (128 P2) measured 1.6e-7, 4e-8, 1e-9 off
    assert onset["P"] == pytest.approx(16.9373452, rel=1e-6)
    # at the inner equator, to the resolution of the refined minimum (measured 3e-6 off)
    assert onset["theta"] == pytest.approx(math.pi, abs=1e-5)
    (end,) = _by(res, "at_rho0")
    assert end["P"] == pytest.approx(28.2634627, rel=2e-7)
    assert _max_lam1(res) == pytest.approx(9.7546086, rel=1e-6)


def test_fat_torus_r_0_95_on_the_graded_mesh():
    res = trace_path(_case("r=0.95", *UNRELAXED))
    assert res.completed
    (onset,) = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    # no shooting answer here yet: FE references 1.18224606 (2048 P2) and 1.18224609
    # (512 P3) agree to 3e-8; graded-256 P2 measured 3e-6 low, uniform 128 P2 2e-3 low
    assert onset["P"] == pytest.approx(1.1822461, rel=1e-5)
    (end,) = _by(res, "at_rho0")
    assert end["P"] == pytest.approx(2.558662554, rel=1e-8)  # 2048 P2 and 512 P3 alike
    assert _max_lam1(res) > 10.0  # the inner equator runs to lam1 ~ 10


def test_huge_stretches_lam1_10():
    res = trace_path(_case("lam1~10", *UNRELAXED))
    assert res.completed
    (onset,) = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    assert onset["P"] == pytest.approx(4.9963007, rel=5e-7)  # shooting; measured 1.5e-7
    (at45,) = _by(res, "at_rho0")
    assert at45["P"] == pytest.approx(5.19600446, rel=1e-8)  # shooting; measured 8e-9
    assert at45["l1_pi"] == pytest.approx(9.5128130, rel=1e-5)  # shooting; measured 2e-6
    assert _max_lam1(res) > 9.8


@pytest.mark.slow
def test_finest_mesh_2048_elements_agrees_with_shooting_to_1e_9():
    res = trace_path(_case("2048 elements"))
    assert res.completed
    (at25,) = _by(res, "at_rho0")
    # shooting 4.685269004520 (measured FE difference 1e-11: the P2 nodal error is O(h^4))
    assert at25["P"] == pytest.approx(4.685269004520, rel=1e-9)


@pytest.mark.slow
def test_very_small_first_pressures_with_P3():
    res = trace_path(_case("P=1e-6"))
    assert res.completed
    first = res.states[1].row()
    assert first["P"] == 1e-6 and res.states[1].requested  # landed on exactly
    # shooting at P = 1e-6: rho(0) - 1.5 = 8.0127e-9, T2(pi) = 2.49998e-7 (two shooting
    # versions differ by 1.3e-12 there); FE (2048 P3) measured within 2e-13 and 4e-13
    assert first["rho0"] - 1.5 == pytest.approx(8.0127e-9, abs=1e-12)
    assert first["T2_pi"] == pytest.approx(2.49998e-7, rel=1e-5)
    assert res.stats["wrinkled_start_P"] == 0.0  # P3 resolves the stresses at P -> 0


def test_coarsest_mesh_4_elements_is_coarse_but_honest():
    res = trace_path(_case("4 elements"))
    assert res.completed
    rows = res.rows()
    assert all(np.all(np.isfinite([v for k, v in r.items()
                                    if isinstance(v, float) and k not in EMPTY_WHEN_TAUT]))
               for r in rows)
    # its first states are wrinkled by the discretisation: reported, not an onset ...
    assert rows[1]["T2_min"] < 0.0 and res.stats["wrinkled_start_P"] > 0.5
    # ... the onset is a crossing at the inner equator, past the requested rho(0) = 3.5
    (onset,) = [e for e in res.events if e["kind"] == "wrinkling_onset"]
    assert onset["theta"] == pytest.approx(math.pi, abs=1e-9) and onset["rho0"] > 3.5
    (at1,) = [r for r in _by(res, "at_P") if r["P"] == 1.0]
    # shooting rho(0) = 1.51815169 at P = 1; 4 P2 elements are 3e-3 off (measured)
    assert at1["rho0"] == pytest.approx(1.51815169, rel=5e-3)


def test_diff_pairs_states_by_their_target():
    a = [{"P": 1.0, "rho0": 1.5, "T2_pi": 0.2}, {"P": 5.0, "rho0": 4.0, "T2_pi": 1e-10}]
    b = [{"P": 2.0, "rho0": 1.6, "T2_pi": 0.9},  # another state: never paired with P = 1
         {"P": 5.000001, "rho0": 4.000001, "T2_pi": 2e-13}]  # the same onset, 2e-7 apart
    # rho0 of the onset differs by 2.5e-7 relative; its T2 is zero in both (no ratio)
    assert fe_shooting_diff(a, b) == pytest.approx(2.5e-7, rel=1e-3)
