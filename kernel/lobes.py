"""The closure lobes, each an eval/pdf/sample trio over entries in their own shading frame.

An entry is one closure at one shading point (closures.py builds them). Directions are (3, E)
local vectors (z along the closure's normal), wo towards the viewer, wi towards the light or
the sampled direction. Evaluations return f cos |wi.z| in float32 (the caller weighs them in
float64) and the solid-angle pdf of the lobe's own sampling, including its choice between
reflection and refraction; a failed or impossible direction has both 0. Smooth lobes (alpha
below Cycles' threshold) are delta: eval and pdf are 0 and sampling returns their weight.

Conventions are Cycles' (kernel/closure/bsdf_microfacet.h, bsdf_diffuse.h): wo must lie above
the closure's normal; refraction uses Walter et al. 2007 with eta the index of wi's side over
wo's, and carries no 1 / eta^2 radiance factor (it cancels for closed objects, as in Cycles);
`up` says whether wi lies on the viewer's side of the geometric surface, which must agree with
the lobe (reflection above, transmission below).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .microfacet import (
    fresnel_conductor,
    fresnel_dielectric,
    fresnel_f82,
    ggx_d,
    ggx_lambda,
    reflect,
    refract,
    remap_real,
    sample_vndf,
    schlick_remap,
)
from .sampling import INV_PI, square_to_cosine_hemisphere
from .scene import (
    FRESNEL_CONDUCTOR,
    FRESNEL_DIELECTRIC,
    FRESNEL_F82,
    FRESNEL_NONE,
    FRESNEL_SCHLICK_IOR,
)
from .vec import F32, gather

# Cycles' threshold on alpha_x alpha_y below which a microfacet lobe is a delta (5.2+:
# roughness_is_almost_specular): roughness below 0.0038.
SINGULAR_ALPHA2 = 2e-10
# A refraction into an index within this of 1 passes straight through (Cycles).
STRAIGHT_ETA = 1e-4


@dataclass
class Lobe:
    """The parameters of E entries of one closure kind, in their shading frames."""

    wo: np.ndarray  # (3, E) float32 local view direction
    ax: np.ndarray  # (E,) float32 GGX widths
    ay: np.ndarray
    eta: np.ndarray  # (E,) float32 index of the far side over the viewer's
    fresnel: np.ndarray  # (E,) int8 FRESNEL_*
    f0: np.ndarray  # (3, E) float32 Fresnel parameters
    f82: np.ndarray  # (3, E) float32 (F82 b, or a conductor's k)
    rtint: np.ndarray  # (3, E) float32 reflection tint (glass)
    ttint: np.ndarray  # (3, E) float32 transmission tint (glass)
    singular: np.ndarray  # (E,) bool: a delta lobe

    def take(self, idx: np.ndarray) -> Lobe:
        return Lobe(*(gather(a, idx) for a in self.__dict__.values()))


def fresnel(lobe: Lobe, cos: np.ndarray) -> np.ndarray:
    """(3, E) reflectance of each entry's Fresnel term at microfacet cosine cos."""
    out = np.ones((3, cos.shape[0]), F32)
    for kind in np.unique(lobe.fresnel):
        sel = np.flatnonzero(lobe.fresnel == kind)
        c, eta = cos[sel], lobe.eta[sel]
        if kind == FRESNEL_SCHLICK_IOR:
            out[:, sel] = schlick_remap(c, eta, lobe.f0[:, sel], 1)[0]
        elif kind == FRESNEL_DIELECTRIC:
            out[:, sel] = fresnel_dielectric(c, eta)[0]
        elif kind == FRESNEL_F82:
            out[:, sel] = fresnel_f82(c, lobe.f0[:, sel], lobe.f82[:, sel])
        elif kind == FRESNEL_CONDUCTOR:
            out[:, sel] = fresnel_conductor(c, lobe.f0[:, sel], lobe.f82[:, sel])
        else:
            assert kind == FRESNEL_NONE
    return out


def _widths(lobe: Lobe):
    """GGX widths safe to divide by: singular entries (alpha ~ 0) are masked out of every
    evaluation, but their D would divide by zero on the way."""
    return np.maximum(lobe.ax, F32(1e-7)), np.maximum(lobe.ay, F32(1e-7))


def _avg(rgb: np.ndarray) -> np.ndarray:
    return (rgb[0] + rgb[1] + rgb[2]) * F32(1 / 3)


def glass_split(lobe: Lobe, cos: np.ndarray):
    """(R, T, p_reflect, cos_t): a glass or refraction lobe's reflectance and transmittance
    at microfacet cosine cos, the probability of sampling reflection, avg(R) / avg(R + T)
    (Cycles), and the transmitted cosine (for refract; 0 on total internal reflection). A
    refraction-only lobe (no Fresnel term: the Refraction BSDF) has R = 0 and T = 1 but under
    total internal reflection."""
    f_real, cos_t = fresnel_dielectric(cos, lobe.eta)
    f = remap_real(f_real, lobe.eta, lobe.f0)
    refraction_only = lobe.fresnel == FRESNEL_NONE
    r = np.where(refraction_only, 0, f * lobe.rtint).astype(F32)
    t = np.where(f_real >= 1, 0, np.where(refraction_only, 1, 1 - f) * lobe.ttint).astype(F32)
    total = _avg(r + t)
    p_reflect = np.where(total > 0, _avg(r) / np.where(total > 0, total, 1), 0).astype(F32)
    return r, t, p_reflect, cos_t


# ---- Lambertian reflection and transmission --------------------------------------------------


def diffuse_eval(lobe: Lobe, wi: np.ndarray, up: np.ndarray, side: int):
    """Lambert, f = 1 / pi on the side `side` (+1 reflection, -1 translucency) of the normal;
    sampled by the cosine-weighted hemisphere there (PBRT 4e section 9.2)."""
    cos = np.maximum(side * wi[2], 0) * (up if side > 0 else ~up)
    v = (cos * INV_PI).astype(F32)
    return np.broadcast_to(v, (3,) + v.shape), v


def diffuse_sample(lobe: Lobe, u: np.ndarray, side: int) -> np.ndarray:
    w = square_to_cosine_hemisphere(u)
    w[2] *= side
    return w


# ---- GGX reflection --------------------------------------------------------------------------


def glossy_eval(lobe: Lobe, wi: np.ndarray, up: np.ndarray, split=None):
    """GGX reflection, f cos = F D G2 / (4 wo.z), pdf = D G1(wo) / (4 wo.z) (Heitz 2018, eq. 17
    with the reflection Jacobian 1 / (4 wo.h)). `split`: (R, p) of a glass lobe, else the
    entry's own Fresnel with p = 1."""
    wo = lobe.wo
    valid = (wo[2] > 0) & (wi[2] > 0) & up & ~lobe.singular
    h = wo + wi
    h = h * (1 / np.sqrt(np.maximum((h * h).sum(axis=0), F32(1e-30))))
    ax, ay = _widths(lobe)
    d = ggx_d(h, ax, ay)
    lo, li = ggx_lambda(wo, ax, ay), ggx_lambda(wi, ax, ay)
    common = d / (4 * np.maximum(wo[2], F32(1e-7)))
    cos_h = (wo * h).sum(axis=0)
    f, p = (fresnel(lobe, cos_h), F32(1)) if split is None else split(lobe, cos_h)
    value = np.where(valid, f * (common / (1 + lo + li)), 0).astype(F32)
    pdf = np.where(valid, p * common / (1 + lo), 0).astype(F32)
    return value, pdf


def glossy_sample(lobe: Lobe, u: np.ndarray) -> np.ndarray:
    """wi mirrored about a visible normal (the normal itself when singular)."""
    h = sample_vndf(lobe.wo, lobe.ax, lobe.ay, u)
    h = np.where(lobe.singular, np.array([[0], [0], [1]], F32), h)
    return reflect(lobe.wo, h)


def glossy_delta(lobe: Lobe) -> np.ndarray:
    """(3, E) weight of a singular reflection: its Fresnel at the normal."""
    return fresnel(lobe, lobe.wo[2])


# ---- GGX glass and refraction -----------------------------------------------------------------


def _glass_reflect_split(lobe: Lobe, cos: np.ndarray):
    r, _, p, _ = glass_split(lobe, cos)
    return r, p


def glass_eval(lobe: Lobe, wi: np.ndarray, up: np.ndarray):
    """Rough dielectric: its reflection (GGX, weighted by R and picked with p_reflect) where
    wi is above, its refraction where below (Walter 2007, eqs. 16-17 and 21, Cycles' form)."""
    refl, refl_pdf = glossy_eval(lobe, wi, up & (wi[2] > 0), _glass_reflect_split)
    trans, trans_pdf = _refraction_eval(lobe, wi, ~up & (wi[2] < 0))
    below = wi[2] < 0
    return np.where(below, trans, refl), np.where(below, trans_pdf, refl_pdf)


def _refraction_eval(lobe: Lobe, wi: np.ndarray, ok: np.ndarray):
    """f cos = T D G2 eta^2 |wo.h| |wi.h| / (wo.z (wo.h + eta wi.h)^2), pdf the visible-normal
    density times the refraction Jacobian, times 1 - p_reflect."""
    wo, eta = lobe.wo, lobe.eta
    h = -(wo + eta * wi)
    h = h * np.where(h[2] < 0, F32(-1), F32(1))
    h = h * (1 / np.sqrt(np.maximum((h * h).sum(axis=0), F32(1e-30))))
    cos_o, cos_i = (wo * h).sum(axis=0), (wi * h).sum(axis=0)
    straight = np.abs(eta - 1) < STRAIGHT_ETA
    valid = ok & (wo[2] > 0) & (cos_o > 0) & (cos_i < 0) & ~lobe.singular & ~straight
    _, t, p_reflect, _ = glass_split(lobe, cos_o)
    ax, ay = _widths(lobe)
    d = ggx_d(h, ax, ay)
    lo, li = ggx_lambda(wo, ax, ay), ggx_lambda(wi, ax, ay)
    denom = cos_o + eta * cos_i
    jac = eta * eta * np.abs(cos_o * cos_i) / np.maximum(denom * denom, F32(1e-30))
    common = d * jac / np.maximum(wo[2], F32(1e-7))
    value = np.where(valid, t * (common / (1 + lo + li)), 0).astype(F32)
    pdf = np.where(valid, (1 - p_reflect) * common / (1 + lo), 0).astype(F32)
    return value, pdf


def glass_sample(lobe: Lobe, u: np.ndarray, u_lobe: np.ndarray):
    """(wi, delta weight (3, E), is_refraction): a visible normal (the normal when singular),
    then reflection with probability p_reflect, else refraction (total internal reflection
    always reflects). The weight is for delta cases (singular lobe, or an index of 1)."""
    h = sample_vndf(lobe.wo, lobe.ax, lobe.ay, u)
    h = np.where(lobe.singular, np.array([[0], [0], [1]], F32), h)
    cos_h = (lobe.wo * h).sum(axis=0)
    r, t, p_reflect, cos_t = glass_split(lobe, cos_h)
    refracts = u_lobe >= p_reflect
    straight = np.abs(lobe.eta - 1) < STRAIGHT_ETA
    wr = reflect(lobe.wo, h)
    wt = np.where(straight, -lobe.wo, refract(lobe.wo, h, cos_t, lobe.eta))
    wi = np.where(refracts, wt, wr)
    with np.errstate(divide="ignore", invalid="ignore"):
        weight = np.where(refracts, t / (1 - p_reflect), r / p_reflect)
    weight = np.where(np.isfinite(weight), weight, 0).astype(F32)
    return wi, weight, refracts


def delta_refraction(lobe: Lobe, refracts: np.ndarray) -> np.ndarray:
    """(E,) bool: a sampled refraction that is a delta (smooth, or into an index of 1)."""
    return refracts & (lobe.singular | (np.abs(lobe.eta - 1) < STRAIGHT_ETA))
