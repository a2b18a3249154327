"""The membrane laws of both solvers: derivatives, special cases, validation and the paths.

``fem_torus.materials`` (the FE element's laws) and ``shooting_ref.material`` (the reference's
own statement of the same equations) are checked against finite differences of their own
energies, against each other, and on whole paths: Ogden with mu = [2, -2 C2], alpha = [2, -2]
is Mooney-Rivlin, Yeoh with C10 = 1 alone is neo-Hookean, FE and shooting agree for every law,
and the Gent law's limiting-chain stop is located by both.
"""

from __future__ import annotations

import numpy as np
import pytest

import shooting_ref
from fem_torus.cli import main
from fem_torus.errors import SceneError
from fem_torus.fe.path import trace_path as fe_trace
from fem_torus.materials import MODEL_KEYS, Gent, MooneyRivlin, NeoHookean, Ogden, Yeoh, from_spec
from fem_torus.scene import bundled_scenes, load_scene, scene_from_dict
from shooting_ref import material as sm

C2 = 0.3
#: one law of each model, constants in units of S (the bundled scenes' values for Yeoh, Gent
#: and Ogden: Treloar's rubber, S = 0.2 MPa)
FE_LAWS = {
    "neo-hookean": NeoHookean(),
    "mooney-rivlin": MooneyRivlin(C2),
    "yeoh": Yeoh(0.893, -0.0087, 0.000225),
    "gent": Gent(2.1125, 97.2),
    "ogden": Ogden([3.15, 0.006, -0.05], [1.3, 5.0, -2.0]),
    "ogden-as-mr": Ogden([2.0, -2.0 * C2], [2.0, -2.0]),
}
SH_LAWS = {
    "neo-hookean": np.array([sm.MOONEY_RIVLIN, 0.0]),
    "mooney-rivlin": np.array([sm.MOONEY_RIVLIN, C2]),
    "yeoh": np.array([sm.YEOH, 0.893, -0.0087, 0.000225]),
    "gent": np.array([sm.GENT, 2.1125, 97.2]),
    "ogden": np.array([sm.OGDEN, 3.15, 1.3, 0.006, 5.0, -0.05, -2.0]),
    "ogden-as-mr": np.array([sm.OGDEN, 2.0, 2.0, -2.0 * C2, -2.0]),
}

# stretches from compression to the inner equator's 8 of the paper's paths
_L1, _L2 = np.meshgrid(np.geomspace(0.6, 8.0, 9), np.geomspace(0.5, 3.0, 7))
LAM1, LAM2 = _L1.ravel(), _L2.ravel()


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.maximum(np.abs(b), 1.0)))


@pytest.mark.parametrize("name", list(FE_LAWS))
def test_fe_law_derivatives_match_finite_differences(name):
    law = FE_LAWS[name]
    # central differences with a relative step 1e-5: truncation ~1e-10 W''' and rounding
    # ~1e-16 W / 1e-5 ~ 1e-11 relative; 1e-7 leaves room, a wrong term is O(1)
    h = 1e-5 * LAM1, 1e-5 * LAM2
    W1, W2 = law.dW(LAM1, LAM2)
    W11, W12, W22 = law.d2W(LAM1, LAM2)
    fd = lambda f, i: (  # noqa: E731 - derivative of f along lam_i
        (f(LAM1 + h[0], LAM2) - f(LAM1 - h[0], LAM2)) / (2 * h[0])
        if i == 1
        else (f(LAM1, LAM2 + h[1]) - f(LAM1, LAM2 - h[1])) / (2 * h[1])
    )
    assert _rel(W1, fd(law.energy, 1)) < 1e-7
    assert _rel(W2, fd(law.energy, 2)) < 1e-7
    assert _rel(W11, fd(lambda a, b: law.dW(a, b)[0], 1)) < 1e-7
    assert _rel(W12, fd(lambda a, b: law.dW(a, b)[0], 2)) < 1e-7
    assert _rel(W12, fd(lambda a, b: law.dW(a, b)[1], 1)) < 1e-7  # symmetric
    assert _rel(W22, fd(lambda a, b: law.dW(a, b)[1], 2)) < 1e-7
    # complex step (the FE junction uses it): exact to rounding, 1e-12
    hc = 1e-30
    assert _rel(W1, law.energy(LAM1 + 1j * hc, LAM2).imag / hc) < 1e-12
    assert _rel(W22, law.dW(LAM1, LAM2 + 1j * hc)[1].imag / hc) < 1e-12
    # uniaxial (relaxed) energy w(lam) = W(lam, lam^-1/2) and its derivatives
    lam = np.geomspace(1.05, 8.0, 9)
    w, w1, w2 = law.uniaxial(lam)
    assert _rel(w1, law.uniaxial(lam + 1j * hc, 0)[0].imag / hc) < 1e-12
    assert _rel(w2, law.uniaxial(lam + 1j * hc, 1)[1].imag / hc) < 1e-12
    # natural width: T2 = 0 on lam2 = lam1^(-1/2) for every stable law (the wrinkling boundary)
    T2 = law.stress_resultants(lam, lam**-0.5)[1]
    assert np.max(np.abs(T2)) < 1e-12 * np.max(np.abs(w1))


@pytest.mark.parametrize("name", list(SH_LAWS))
def test_shooting_law_derivatives_match_finite_differences_and_the_fe_law(name):
    law = SH_LAWS[name]
    h = 1e-5 * LAM1, 1e-5 * LAM2
    W1, W2, W11, W12 = sm.derivatives(LAM1, LAM2, law)
    e = lambda a, b: sm.energy(a, b, law)  # noqa: E731
    assert _rel(W1, (e(LAM1 + h[0], LAM2) - e(LAM1 - h[0], LAM2)) / (2 * h[0])) < 1e-7
    assert _rel(W2, (e(LAM1, LAM2 + h[1]) - e(LAM1, LAM2 - h[1])) / (2 * h[1])) < 1e-7
    d1 = lambda a, b: sm.derivatives(a, b, law)[0]  # noqa: E731
    assert _rel(W11, (d1(LAM1 + h[0], LAM2) - d1(LAM1 - h[0], LAM2)) / (2 * h[0])) < 1e-7
    assert _rel(W12, (d1(LAM1, LAM2 + h[1]) - d1(LAM1, LAM2 - h[1])) / (2 * h[1])) < 1e-7
    # two independent statements of one law: the same numbers to rounding (1e-12)
    fe = FE_LAWS[name]
    assert _rel(sm.energy(LAM1, LAM2, law), fe.energy(LAM1, LAM2)) < 1e-12
    assert _rel(W1, fe.dW(LAM1, LAM2)[0]) < 1e-12 and _rel(W2, fe.dW(LAM1, LAM2)[1]) < 1e-12
    assert _rel(W11, fe.d2W(LAM1, LAM2)[0]) < 1e-12 and _rel(W12, fe.d2W(LAM1, LAM2)[1]) < 1e-12
    assert sm.modulus(law) == pytest.approx(fe.modulus, rel=1e-15)
    # lam1 from W_1 (the contact region of the rigid rim, the FE flux recovery) inverts W_1
    taut = W1 > 0
    assert _rel(sm.lam1_from_dW1(W1[taut], LAM2[taut], law), LAM1[taut]) < 1e-12
    assert _rel(fe.lam1_from_W1(W1[taut], LAM2[taut], guess=np.ones(taut.sum())), LAM1[taut]) < 1e-12


def test_special_cases_are_the_laws_they_reduce_to():
    mr, ogden = FE_LAWS["mooney-rivlin"], FE_LAWS["ogden-as-mr"]
    for f in ("energy", "dW", "d2W"):
        assert _rel(getattr(ogden, f)(LAM1, LAM2), getattr(mr, f)(LAM1, LAM2)) < 1e-13
    assert ogden.modulus == pytest.approx(1.0 + C2, rel=1e-15)  # one stress unit: S = C1
    nh, yeoh = NeoHookean(), Yeoh(1.0)
    assert _rel(yeoh.d2W(LAM1, LAM2), nh.d2W(LAM1, LAM2)) < 1e-14
    # Gent with a large Jm and mu = 2 is neo-Hookean to O(x / Jm)
    assert _rel(Gent(2.0, 1e9).dW(LAM1, LAM2), nh.dW(LAM1, LAM2)) < 1e-6
    # neo-Hookean evaluates Mooney-Rivlin's expressions with C2 = 0: bit for bit
    assert all(
        np.array_equal(a, b)
        for a, b in zip(nh.d2W(LAM1, LAM2), MooneyRivlin(0.0).d2W(LAM1, LAM2), strict=True)
    )


def test_gent_is_inadmissible_at_its_limit():
    law = Gent(2.0, 10.0)
    lam = np.array([2.0, 3.0, 3.2, 3.5])  # equibiaxial: x = 2 lam^2 + lam^-4 - 3
    x = 2 * lam**2 + lam**-4 - 3
    assert np.array_equal(law.admissible(lam, lam), x < 10.0)
    assert np.allclose(law.limit(lam, lam), x / 10.0, rtol=1e-14)
    assert not MooneyRivlin(0.3).limited and law.limited


# -- scenes ---------------------------------------------------------------------------------------


def _scene(material):
    return scene_from_dict({"path": {"P_max": 1.0}, "material": material})


def test_bundled_scenes_cover_every_model_and_the_old_scenes_are_unchanged():
    models = {load_scene(n).material.model for n in bundled_scenes()}
    assert models >= set(MODEL_KEYS) - {"neo-hookean"}  # neo-Hookean: free-neo-hookean, C2 = 0
    old = load_scene("paper-free-C0.3").material
    assert (old.model, old.C2) == ("mooney-rivlin", 0.3)
    assert isinstance(from_spec(old), MooneyRivlin) and from_spec(old).C2 == 0.3
    assert _scene({}).material.C2 == 0.3  # model and C2 omitted: the default
    yeoh = _scene({"model": "yeoh"}).material
    assert (yeoh.C10, yeoh.C20, yeoh.C30) == (1.0, 0.0, 0.0)
    og = from_spec(load_scene("free-ogden").material)
    assert og.modulus == pytest.approx((0.63 * 1.3 + 0.0012 * 5.0 + 0.01 * 2.0) / 4 / 0.2, rel=1e-12)


BAD_MATERIAL = [
    (
        "key_of_another_model",
        {"model": "ogden", "mu": [2.0], "alpha": [2.0], "C2": 0.3},
        "material.C2: not a key of material.model = 'ogden'",
    ),
    ("c2_for_neo_hookean", {"model": "neo-hookean", "C2": 0.1}, "material.C2: not a key"),
    ("jm_for_yeoh", {"model": "yeoh", "Jm": 50.0}, "material.Jm: not a key"),
    (
        "mismatched_lengths",
        {"model": "ogden", "mu": [2.0, -0.6], "alpha": [2.0]},
        "material.mu: mu and alpha need the same number",
    ),
    ("unstable_ogden_term", {"model": "ogden", "mu": [2.0, 0.6], "alpha": [2.0, -2.0]}, "mu_p alpha_p >= 0"),
    ("ogden_zero_alpha", {"model": "ogden", "mu": [2.0], "alpha": [0.0]}, "alpha[0] must not be 0"),
    ("ogden_mu_number", {"model": "ogden", "mu": 2.0, "alpha": [2.0]}, "material.mu: required"),
    ("negative_yeoh_modulus", {"model": "yeoh", "C10": -1.0}, "material.C10: C10 must be > 0"),
    (
        "yeoh_softening",
        {"model": "yeoh", "C10": 1.0, "C20": -1.0, "C30": 0.1},
        "dW/dI1 = C10 + 2 C20 x + 3 C30 x^2 must stay > 0",
    ),
    ("negative_gent_modulus", {"model": "gent", "mu": -2.0, "Jm": 50.0}, "material.mu: mu must be > 0"),
    ("gent_without_Jm", {"model": "gent", "mu": 2.0}, "material.Jm: required"),
    ("gent_list_mu", {"model": "gent", "mu": [2.0], "Jm": 50.0}, "material.mu: must be a number"),
    ("negative_C2", {"model": "mooney-rivlin", "C2": -0.5}, "material.C2: must be >= 0"),
]


@pytest.mark.parametrize("case", BAD_MATERIAL, ids=[c[0] for c in BAD_MATERIAL])
def test_bad_material_exits_2_with_one_line(case, tmp_path, capsys):
    _, material, expected = case
    with pytest.raises(SceneError, match="material"):
        _scene(material)
    import tomli_w

    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps({"material": material, "path": {"P_max": 1.0}}))
    assert main(["solve", str(path), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fem-torus: error: ")
    assert expected in lines[0], lines[0]


# -- paths ----------------------------------------------------------------------------------------

_FIELDS = (
    "P",
    "rho0",
    "rho_pi",
    "eta_max",
    "l1_0",
    "l2_0",
    "l1_pi",
    "l2_pi",
    "T1_0",
    "T2_0",
    "T1_pi",
    "T2_pi",
    "l2_min",
    "volume",
)


def _requested(result):
    """path.csv rows of the requested states, by (kind of target, value)."""
    return [s.row() for s in result.states if s.requested]


def _max_rel(rows_a, rows_b, names=_FIELDS):
    """Largest relative difference of the field quantities (all of them O(0.1) or larger)."""
    assert len(rows_a) == len(rows_b) > 0
    return max(abs(a[q] - b[q]) / abs(b[q]) for a, b in zip(rows_a, rows_b, strict=True) for q in names)


def test_fe_ogden_as_mooney_rivlin_reproduces_its_path():
    sets = ["fe.elements=32", "path.rho0_max=2.6", "output.at_P=[1.0]", "output.at_rho0=[2.5]"]
    mr = load_scene("paper-free-C0.3", sets)
    og = scene_from_dict(
        {**_as_raw(mr), "material": {"model": "ogden", "mu": [2.0, -2.0 * C2], "alpha": [2.0, -2.0]}}
    )
    a, b = _requested(fe_trace(og)), _requested(fe_trace(mr))
    # the same equations to rounding (1e-16 relative): the Newton-converged states agree to
    # the solver's tolerance (fe.tol = 1e-10 on the scaled increment) at the worst; measured
    # 1e-14 (and 2e-13 for the shooting reference)
    assert _max_rel(a, b) < 1e-10


def _as_raw(scene):
    from fem_torus.scene import scene_to_dict

    raw = scene_to_dict(scene)
    raw.pop("material")
    return raw


@pytest.mark.slow
def test_shooting_ogden_as_mooney_rivlin_and_yeoh_as_neo_hookean_reproduce_their_paths():
    sets = ["path.rho0_max=2.6", "output.at_P=[1.0]", "output.at_rho0=[2.5]"]
    base = _as_raw(load_scene("paper-free-C0.3", sets))
    mr = scene_from_dict({**base, "material": {"C2": C2}})
    og = scene_from_dict(
        {**base, "material": {"model": "ogden", "mu": [2.0, -2.0 * C2], "alpha": [2.0, -2.0]}}
    )
    # the shooting residual is solved to e_max = 1e-10: states agree to about that
    assert _max_rel(_requested(shooting_ref.trace_path(og)), _requested(shooting_ref.trace_path(mr))) < 1e-10
    nh = scene_from_dict({**base, "material": {"model": "neo-hookean"}})
    yeoh = scene_from_dict({**base, "material": {"model": "yeoh", "C10": 1.0}})
    assert (
        _max_rel(_requested(shooting_ref.trace_path(yeoh)), _requested(shooting_ref.trace_path(nh))) < 1e-10
    )
    assert _max_rel(_requested(fe_trace(yeoh)), _requested(fe_trace(nh))) < 1e-10


#: free and compliant (k = 20) paths of each law; the compliant ones end at rho(0) = 2.45, before
#: the I1 laws' contact region shrinks to nothing (near rho(0) = 2.51)
AGREE = {
    "free": ["path.rho0_max=3.0", "output.at_P=[1.0]", "output.at_rho0=[2.5]"],
    "compliant": [
        "rim.kind='compliant'",
        "rim.k=20",
        "path.rho0_max=2.45",
        "output.at_P=[1.0]",
        "output.at_rho0=[2.3]",
    ],
}
#: neo-Hookean as its own model on the free-neo-hookean scene (which gives it as C2 = 0)
MODELS = ("neo-hookean", "yeoh", "gent", "ogden")


@pytest.mark.slow
@pytest.mark.parametrize("rim", list(AGREE))
@pytest.mark.parametrize("model", MODELS)
def test_fe_and_shooting_agree_for_every_law(model, rim):
    base = "free-neo-hookean" if model == "neo-hookean" else f"free-{model}"
    raw = _as_raw(load_scene(base, AGREE[rim]))
    material = {"model": "neo-hookean"} if model == "neo-hookean" else None
    scene = (
        load_scene(base, AGREE[rim]) if material is None else scene_from_dict({**raw, "material": material})
    )
    sh = _requested(shooting_ref.trace_path(scene))
    # 128 P2 elements: the FE discretisation error of the field quantities is ~5e-7 at P = 1
    # (T2 at the inner equator; measured at most 5.5e-7, Ogden free), ~1e-8 further up
    fe = _requested(fe_trace(scene))
    assert _max_rel(fe, sh) < 1e-6
    if rim == "compliant":
        # the junction lies inside its element: on 128 elements the contact angle and length
        # are off by up to 3.1e-6 (Yeoh), on 256 by at most 4.2e-7 (Gent)
        fe = _requested(fe_trace(scene.replace(**{"fe.elements": 256})))
        assert _max_rel(fe, sh) < 1e-6
        assert _max_rel(fe, sh, ("contact_angle", "contact_length")) < 1e-6


@pytest.mark.slow
def test_gent_path_stops_at_the_limiting_chain_in_both_solvers():
    sets = ["material.mu=2.0", "material.Jm=10.0", "output.at_P=[1.0]", "output.at_rho0=[]"]
    scene = load_scene("free-gent", sets)
    fe, sh = fe_trace(scene), shooting_ref.trace_path(scene)
    for res in (fe, sh):
        assert not res.completed and "I1 - 3 reached 0.95 Jm" in res.reason
        ev = [e for e in res.events if e["kind"] == "chain_limit"]
        assert len(ev) == 1 and ev[0]["theta"] == pytest.approx(np.pi)  # at the inner equator
        last = res.states[-1].row()
        assert all(np.isfinite(v) for k, v in last.items()
                   if isinstance(v, float) and not k.startswith("wrinkled_"))  # NaN when taut
        # located: (I1 - 3) / Jm = 0.95 at the inner equator of the last state
        lam1, lam2 = last["l1_pi"], last["l2_pi"]
        assert (lam1**2 + lam2**2 + (lam1 * lam2) ** -2 - 3) / 10.0 == pytest.approx(0.95, abs=1e-8)
    # measured: P = 35.47819252 (FE), 35.47819256 (shooting)
    a, b = fe.states[-1].row(), sh.states[-1].row()
    assert abs(a["P"] - b["P"]) < 1e-6 * b["P"] and abs(a["rho0"] - b["rho0"]) < 1e-6
