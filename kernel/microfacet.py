"""The GGX microfacet distribution, its visible-normal sampling, and the Fresnel terms.

Functions of (3, N) vectors in a shading frame (x, y along the tangents, z along the normal),
in the inputs' precision (float32 in the integrator); alpha is GGX's width, Blender's
roughness squared. Sources:
- D and Smith's Lambda, anisotropic: Heitz 2014, "Understanding the Masking-Shadowing Function
  in Microfacet-Based BRDFs", JCGT 3(2), eqs. 85-86 (Walter et al. 2007, eqs. 33-34 isotropic);
  the height-correlated G2 = 1 / (1 + Lambda(wo) + Lambda(wi)) (Heitz 2014, eq. 99).
- Visible normals: Heitz 2018, "Sampling the GGX Distribution of Visible Normals", JCGT 7(4);
  density D_wo(h) = G1(wo) max(0, wo.h) D(h) / wo.z (eq. 1 there).
- Refraction: Walter et al. 2007, "Microfacet Models for Refraction through Rough Surfaces"
  (EGSR), eqs. 16-17 (generalized half vector, its Jacobian).
- Fresnel: the exact unpolarised dielectric term; the F82-tint conductor of Kutz et al. 2021,
  "Novel Aspects of the Adobe Standard Material" (Hoffman's F82 form, 2019: Schlick minus
  b cos (1 - cos)^6, b chosen so F(1/7) is Schlick's value times the tint); the exact conductor
  term for a complex IOR n + ik (Born & Wolf, Principles of Optics, section 14.4.1).
"""

from __future__ import annotations

import numpy as np

from .sampling import square_to_concentric_disk

# Cosines below this count as grazing: Lambda and 1 / cos would overflow float32.
MIN_COS = 1e-7


def ggx_d(h: np.ndarray, ax: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """(N,) GGX normal density D(h) per steradian of h (Heitz 2014, eq. 85), written with
    h's tangential components, not 1 - h.z^2: at alpha 1e-4 that difference loses all its
    bits in float32."""
    sx, sy = h[0] / ax, h[1] / ay
    # q >= h.z^2 > 0 for any unit h above the surface; the floor only catches h = 0 (wo = -wi),
    # which callers mask, keeping D finite (alpha >= 1e-7 there) without a warning.
    q = np.maximum(sx * sx + sy * sy + h[2] * h[2], 1e-9)
    return 1 / (np.pi * ax * ay * q * q)


def ggx_lambda(v: np.ndarray, ax: np.ndarray, ay: np.ndarray) -> np.ndarray:
    """(N,) Smith's Lambda of a direction above the surface (Heitz 2014, eq. 86)."""
    z2 = np.maximum(v[2] * v[2], MIN_COS * MIN_COS)
    a2t2 = ((ax * v[0]) ** 2 + (ay * v[1]) ** 2) / z2
    return 0.5 * (np.sqrt(1 + a2t2) - 1)


def sample_vndf(wo: np.ndarray, ax: np.ndarray, ay: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(3, N) unit normals h with density D_wo(h) for (3, N) wo above the surface, from (2, N)
    uniforms (Heitz 2018, listing 1; the concentric disk instead of the polar map keeps the
    uniforms' stratification, as Cycles does)."""
    vh = np.stack([ax * wo[0], ay * wo[1], wo[2]])
    vh = vh * (1 / np.sqrt(np.maximum((vh * vh).sum(axis=0), 1e-30)))
    lensq = vh[0] * vh[0] + vh[1] * vh[1]
    # Normal incidence: any tangent frame will do.
    inv = 1 / np.sqrt(np.where(lensq > 0, lensq, 1))
    t1 = np.stack([np.where(lensq > 0, -vh[1] * inv, 1), np.where(lensq > 0, vh[0] * inv, 0)])
    t1 = np.concatenate([t1, np.zeros_like(t1[:1])])
    t2 = np.stack([vh[1] * t1[2] - vh[2] * t1[1], vh[2] * t1[0] - vh[0] * t1[2],
                   vh[0] * t1[1] - vh[1] * t1[0]])  # fmt: skip
    d = square_to_concentric_disk(u)
    s = 0.5 * (1 + vh[2])
    p2 = (1 - s) * np.sqrt(np.maximum(0, 1 - d[0] * d[0])) + s * d[1]
    p3 = np.sqrt(np.maximum(0, 1 - d[0] * d[0] - p2 * p2))
    nh = d[0] * t1 + p2 * t2 + p3 * vh
    h = np.stack([ax * nh[0], ay * nh[1], np.maximum(nh[2], 0)])
    return h * (1 / np.sqrt(np.maximum((h * h).sum(axis=0), 1e-30)))


def reflect(wo: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Mirror direction of wo about h: 2 (wo . h) h - wo."""
    return 2 * (wo * h).sum(axis=0) * h - wo


def refract(wo: np.ndarray, h: np.ndarray, cos_t: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Direction refracted from wo through the microfacet h into a medium of relative index
    eta (the far side over wo's side), given cos_t = wi . h < 0 from `fresnel_dielectric`
    (Cycles' refract_angle; Walter 2007, eq. 40)."""
    inv_eta = 1 / eta
    return (inv_eta * (wo * h).sum(axis=0) + cos_t) * h - inv_eta * wo


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, cos_t): unpolarised reflectance of a dielectric interface of relative index eta
    (transmitted side over incident side) at incidence cosine cos_i, and the cosine of the
    transmitted direction with the normal (negative: it leaves on the other side). Total
    internal reflection gives F = 1 (and cos_t = 0). As Cycles' fresnel_dielectric_polarized:
    r_s = (c + eta c_t) / (c - eta c_t), r_p = (c_t + eta c) / (eta c - c_t)."""
    c = np.abs(cos_i)
    eta_cos_t2 = eta * eta - (1 - c * c)
    tir = eta_cos_t2 <= 0
    cos_t = -np.sqrt(np.maximum(eta_cos_t2, 0)) / eta
    with np.errstate(divide="ignore", invalid="ignore"):
        r_s = (c + eta * cos_t) / (c - eta * cos_t)
        r_p = (cos_t + eta * c) / (eta * c - cos_t)
    f = 0.5 * (r_s * r_s + r_p * r_p)
    # c = 0 makes 0/0 at eta = 1 (no interface: F = 0 everywhere but there) and F = 1 otherwise.
    f = np.where(tir, 1, np.where(np.isfinite(f), np.minimum(f, 1), 1))
    return f.astype(cos_i.dtype, copy=False), cos_t


def f0_from_ior(ior):
    """Normal-incidence reflectance of a dielectric of relative index ior."""
    return ((ior - 1) / (ior + 1)) ** 2


def ior_from_f0(f0):
    """The relative index whose normal-incidence reflectance is f0 (at most 0.99, as Cycles)."""
    s = np.sqrt(np.clip(f0, 0.0, 0.99))
    return (1 + s) / (1 - s)


def schlick_remap(cos_i, eta, f0: np.ndarray, f90=1.0):
    """(3, N) reflectance between f0 and f90 following the exact dielectric curve of eta, and
    cos_t: the Principled BSDF's specular Fresnel (Cycles' generalized Schlick with exponent
    < 0): F = f0 + (f90 - f0) s, s = (F_eta(cos_i) - F0(eta)) / (1 - F0(eta)). Untinted
    (f0 = F0(eta), f90 = 1) it is the dielectric term itself."""
    f_real, cos_t = fresnel_dielectric(cos_i, eta)
    return remap_real(f_real, eta, f0, f90), cos_t


def remap_real(f_real, eta, f0, f90=1.0):
    """f0 + (f90 - f0) s with s = (f_real - F0(eta)) / (1 - F0(eta)) clamped to [0, 1]."""
    f0_real = f0_from_ior(eta)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip((f_real - f0_real) / (1 - f0_real), 0, 1)
    s = np.where(np.isfinite(s), s, 1)
    return f0 + (f90 - f0) * s


def f82_b(f0: np.ndarray, tint: np.ndarray) -> np.ndarray:
    """The F82-tint model's b: F(cos = 1/7) equals Schlick's value times the tint, so
    b = F_schlick(1/7) (1 - tint) 7 / (6/7)^6 (Kutz et al. 2021)."""
    f = 6.0 / 7.0
    f5 = f**5
    return (f0 + (1 - f0) * f5) * (7 / (f5 * f)) * (1 - tint)


def fresnel_f82(cos_i: np.ndarray, f0: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, N) F82-tint reflectance: f0 + (1 - f0)(1 - c)^5 - b c (1 - c)^6, clamped to
    [0, 1] (Kutz et al. 2021)."""
    s = np.clip(1 - cos_i, 0, 1)
    s5 = s**5
    return np.clip(f0 + (1 - f0) * s5 - b * (cos_i * s5 * s), 0, 1)


def f82_albedo(f0: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cosine-weighted mean of the F82 term, 2 int F(c) c dc over [0, 1]: f0 + (1 - f0) / 21
    - b / 126, in closed form (the integrals of 2 c (1 - c)^5 and 2 c^2 (1 - c)^6)."""
    return f0 + (1 - f0) / 21 - b / 126


def fresnel_conductor(cos_i: np.ndarray, n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(3, N) unpolarised reflectance of a conductor of complex relative IOR n + ik from a
    dielectric of index 1 (Born & Wolf, section 14.4.1, the u/v form Cycles uses)."""
    c2 = cos_i * cos_i
    t1 = n * n - k * k - (1 - c2)
    t2 = np.sqrt(t1 * t1 + (2 * n * k) ** 2)
    u2 = np.maximum(0.5 * (t2 + t1), 0)
    v2 = np.maximum(0.5 * (t2 - t1), 0)
    u = np.sqrt(u2)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_s = ((cos_i - u) ** 2 + v2) / ((cos_i + u) ** 2 + v2)
        t3 = (n * n - k * k) * cos_i
        t4 = 2 * n * k * cos_i
        r_p = ((t3 - u) ** 2 + (t4 - np.sqrt(v2)) ** 2) / ((t3 + u) ** 2 + (t4 + np.sqrt(v2)) ** 2)
    f = 0.5 * (r_s + r_p)
    return np.where(np.isfinite(f), np.clip(f, 0, 1), 1)
