"""Properties of the closures' lobes: reciprocity, the sampled density against the visible-
normal density, finite values at every extreme.

- Reciprocity (Veach 1997, section 5.2): a reflection lobe's f(wo, wi) equals f(wi, wo); a
  refraction's obeys f(wo, wi) = eta^2 f(wi, wo), eta the index of wi's side over wo's (the
  form Cycles uses carries no 1 / eta^2 radiance factor, so this is its generalized
  reciprocity). Cycles' Multiscatter GGX scales a lobe by 1 / E(wo) and is not reciprocal; the
  lobes are tested without that scale.
- The pdf the closures evaluate for a sampled direction equals the density of the sampled
  microfacet normal, D_wo(h) (Heitz 2018, eq. 1), times the Jacobian of reflection, 1 /
  (4 wo.h), or of refraction, eta^2 |wi.h| / (wo.h + eta wi.h)^2 (Walter 2007, eq. 17),
  computed here from the sampled h itself (the closures recompute h from wo and wi).
- No NaN or Inf from roughness 0, views and directions at the horizon, an index of 1.
"""

from __future__ import annotations

import numpy as np
import pytest
from bsdf_cases import glass, glossy, point, principled

from ember.kernel import closures, lobes
from ember.kernel.microfacet import ggx_d, ggx_lambda, sample_vndf
from ember.kernel.scene import (
    CLOSURE_REFRACTION,
    CLOSURE_TRANSLUCENT,
    FRESNEL_CONDUCTOR,
    FRESNEL_DIELECTRIC,
    FRESNEL_F82,
    FRESNEL_SCHLICK_IOR,
)

F32 = np.float32
N = 20_000


def random_upper(rng, n: int) -> np.ndarray:
    w = rng.normal(size=(3, n))
    w[2] = np.abs(w[2]) + 0.02
    return (w / np.linalg.norm(w, axis=0)).astype(F32)


def lobe_of(row: dict, n: int, wo: np.ndarray, eta: float | None = None) -> lobes.Lobe:
    """The Lobe of n entries of one closure row seen from wo (3, n) local."""
    _, sh = point([row], 1.0, 1)
    one = sh.lobe
    rep = {k: np.repeat(v, n, axis=-1) for k, v in one.__dict__.items()}
    rep["wo"] = wo.astype(F32)
    if eta is not None:
        rep["eta"] = np.full(n, eta, F32)
    return lobes.Lobe(**rep)


REFLECTION_ROWS = {
    "ggx-white": glossy(0.4),
    "ggx-anisotropic": glossy(0, anisotropy=(0.6, 0.15)),
    "ggx-f82": {**glossy(0.3), "fresnel": FRESNEL_F82, "f0": (0.9, 0.6, 0.3), "f82": (0.7,) * 3},
    "ggx-conductor": {
        **glossy(0.5),
        "fresnel": FRESNEL_CONDUCTOR,
        "f0": (0.2, 0.9, 1.1),
        "f82": (3.9, 2.4, 2.2),
    },  # fmt: skip
    "ggx-dielectric": {**glossy(0.2), "fresnel": FRESNEL_DIELECTRIC, "ior": 1.5},
    "ggx-specular": {
        **glossy(0.7),
        "fresnel": FRESNEL_SCHLICK_IOR,
        "ior": 1.45,
        "f0": (0.04, 0.05, 0.06),
    },  # fmt: skip
}


@pytest.mark.parametrize("case", list(REFLECTION_ROWS))
def test_reflection_is_reciprocal(case: str) -> None:
    rng = np.random.default_rng(1)
    wo, wi = random_upper(rng, N), random_upper(rng, N)
    up = np.ones(N, bool)
    f_ab = lobes.glossy_eval(lobe_of(REFLECTION_ROWS[case], N, wo), wi, up)[0] / wi[2]
    f_ba = lobes.glossy_eval(lobe_of(REFLECTION_ROWS[case], N, wi), wo, up)[0] / wo[2]
    assert (f_ab > 0).all()
    np.testing.assert_allclose(f_ab, f_ba, rtol=2e-5)


def test_lambert_and_translucent_are_reciprocal() -> None:
    rng = np.random.default_rng(2)
    wo, wi = random_upper(rng, N), random_upper(rng, N)
    below = wi * np.array([[1], [1], [-1]], F32)
    row = {"kind": CLOSURE_TRANSLUCENT, "weight": (1, 1, 1)}
    up = np.zeros(N, bool)
    f_ab = lobes.diffuse_eval(lobe_of(row, N, wo), below, up, -1)[0] / wi[2]
    f_ba = lobes.diffuse_eval(lobe_of(row, N, wi), wo * np.array([[1], [1], [-1]], F32), up, -1)
    np.testing.assert_allclose(f_ab, f_ba[0] / wo[2], rtol=1e-6)
    np.testing.assert_allclose(f_ab, 1 / np.pi, rtol=1e-6)


@pytest.mark.parametrize(
    "row",
    [
        glass(0.3),
        glass(0.8, 1.33),
        {"kind": CLOSURE_REFRACTION, "weight": (1, 1, 1), "alpha": (0.2, 0.2), "fresnel": 0},
    ],
)
def test_refraction_obeys_generalized_reciprocity(row: dict) -> None:
    """f(wo, wi) = eta^2 f(wi, wo): evaluated from wo's side (index eta beyond) and from wi's
    (index 1 / eta beyond, the frame flipped so its normal faces wi)."""
    rng = np.random.default_rng(3)
    eta = 1.5 if row.get("ior", 1.5) == 1.5 else row["ior"]
    wo = random_upper(rng, N)
    wi = -random_upper(rng, N)
    flip = np.array([[1], [1], [-1]], F32)
    none = np.zeros(N, bool)
    f_ab = lobes.glass_eval(lobe_of(row, N, wo, eta), wi, none)[0] / -wi[2]
    f_ba = lobes.glass_eval(lobe_of(row, N, wi * flip, 1 / eta), wo * flip, none)[0] / wo[2]
    valid = f_ab[0] > 0
    assert valid.mean() > 0.1  # many pairs can refract into each other
    # The same pairs refract both ways, but for rounding at the edge of the valid set.
    assert ((f_ba[0] > 0) != valid).mean() < 1e-3
    both = valid & (f_ba[0] > 0)
    # float32 half vectors: near the edge of the valid set (a refraction that almost grazes)
    # the values are tiny and lose relative precision; atol covers them.
    a, b = f_ab[:, both], eta**2 * f_ba[:, both]
    np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-5 * a.max())
    assert np.median(np.abs(a / b - 1)) < 1e-6


def visible_density(lobe: lobes.Lobe, h: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """D_wo(h) = G1(wo) (wo.h) D(h) / wo.z (Heitz 2018, eq. 1)."""
    g1 = 1 / (1 + ggx_lambda(lobe.wo, lobe.ax, lobe.ay))
    return g1 * cos * ggx_d(h, lobe.ax, lobe.ay) / lobe.wo[2]


@pytest.mark.parametrize("rough", [0.02, 0.3, 1.0])
@pytest.mark.parametrize("mu", [1.0, 0.1])
def test_reflection_pdf_is_the_visible_normal_density(rough: float, mu: float) -> None:
    _, sh = point([glossy(rough)], mu, N)
    lobe = sh.lobe
    u = np.random.default_rng(4).random((2, N)).astype(F32)
    h = sample_vndf(lobe.wo, lobe.ax, lobe.ay, u)
    wi = lobes.glossy_sample(lobe, u)
    _, pdf = lobes.glossy_eval(lobe, wi, wi[2] > 0)
    cos = (lobe.wo * h).sum(axis=0)
    d_vis = (
        ggx_d(h, lobe.ax, lobe.ay)
        * cos
        / (lobe.wo[2] * (1 + ggx_lambda(lobe.wo, lobe.ax, lobe.ay)))
    )
    ok = pdf > 0
    assert ok.mean() > 0.3
    ratio = np.abs(pdf[ok] / (d_vis / (4 * cos))[ok] - 1)
    # The closures recompute h from float32 wo and wi: at alpha 4e-4 a rounding of h (6e-8) is
    # 1.5e-4 of the lobe's width, and D changes by up to 4 times that.
    tolerance = 1e-5 if rough >= 0.3 else 3e-4
    assert np.median(ratio) < tolerance and np.quantile(ratio, 0.99) < 30 * tolerance


@pytest.mark.parametrize("front", [True, False])
def test_refraction_pdf_is_the_visible_normal_density(front: bool) -> None:
    _, sh = point([glass(0.3)], 0.7, N, front)
    lobe = sh.lobe
    u = np.random.default_rng(5).random((3, N)).astype(F32)
    h = sample_vndf(lobe.wo, lobe.ax, lobe.ay, u[:2])
    wi, _, refracts = lobes.glass_sample(lobe, u[:2], u[2])
    _, pdf = lobes.glass_eval(lobe, wi, wi[2] > 0)
    _, _, p_reflect, _ = lobes.glass_split(lobe, (lobe.wo * h).sum(axis=0))
    co, ci, eta = (lobe.wo * h).sum(axis=0), (wi * h).sum(axis=0), lobe.eta
    d_vis = (
        ggx_d(h, lobe.ax, lobe.ay) * co / (lobe.wo[2] * (1 + ggx_lambda(lobe.wo, lobe.ax, lobe.ay)))
    )
    jacobian = np.where(refracts, eta**2 * np.abs(ci) / (co + eta * ci) ** 2, 1 / (4 * co))
    expected = d_vis * jacobian * np.where(refracts, 1 - p_reflect, p_reflect)
    ok = (pdf > 0) & refracts
    assert ok.mean() > 0.1  # from inside, total internal reflection takes most
    ratio = pdf[ok] / expected[ok]
    assert np.median(np.abs(ratio - 1)) < 1e-5 and np.quantile(np.abs(ratio - 1), 0.99) < 1e-3


EXTREME_ROWS = {
    "smooth-mirror": [glossy(0.0)],
    "smooth-glass": [glass(0.0)],
    "glass-index-1": [glass(0.3, 1.0)],
    "rough-glass": [glass(1.0, multiscatter=True)],
    "principled": principled(roughness=0.0, metallic=0.3, coat=1.0),
    "principled-rough": principled(roughness=1.0, metallic=0.5),
}


@pytest.mark.parametrize("case", list(EXTREME_ROWS))
@pytest.mark.parametrize("mu", [1.0, 1e-3, 1e-7, 0.0])
@pytest.mark.parametrize("front", [True, False])
def test_closures_stay_finite_at_the_extremes(case: str, mu: float, front: bool) -> None:
    """Sampling and evaluation give finite, non-negative values for views at and beyond the
    horizon, directions along the normal and the horizon, uniforms at 0 and below 1."""
    _, sh = point(EXTREME_ROWS[case], mu, 9, front)
    edge = np.nextafter(F32(1), F32(0))
    u = np.array([[a, b, c] for a in (0, 0.5, edge) for b, c in ((0, 0), (0.5, 0.7), (edge, edge))],
                 F32).T  # fmt: skip
    s = closures.sample(sh, u)
    assert np.isfinite(s.weight).all() and (s.weight >= 0).all()
    assert np.isfinite(s.pdf).all() and (s.pdf >= 0).all()
    grazing = np.array(
        [
            [1, 0, 0],
            [0, 0, 1],
            [0, 0, -1],
            [0.6, 0, 0.8],
            [1, 0, 1e-7],
            [0, 1, -1e-7],
            [-1, 0, 0],
            [0.3, 0.3, -0.9],
            [0, -1, 0],
        ],
        F32,
    ).T
    f, pdf, _ = closures.eval_pdf(sh, grazing / np.linalg.norm(grazing, axis=0))
    assert np.isfinite(f).all() and (f >= 0).all() and np.isfinite(pdf).all()
