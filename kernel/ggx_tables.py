"""Albedo tables of GGX lobes: multiple-scattering energy compensation and layer weights.

A single-scattering microfacet lobe loses the light that scatters more than once between
microfacets: with a white Fresnel it reflects E(mu) < 1 of a white furnace at view cosine mu.
Cycles' "Multiscatter GGX" scales the lobe by 1 / E(mu) and, for a coloured Fresnel F, by
(1 + F_ms (1 - E) / E) with F_ms = F_ss E_avg / (1 - F_ss (1 - E_avg)) (Kulla & Conty 2017,
"Revisiting Physically Based Shading at Imageworks", SIGGRAPH course, appendix; the scaling is
Turquin 2019, "Practical multiple scattering compensation for microfacet models"), where
E_avg = 2 int E(mu) mu dmu and F_ss the lobe's cosine-weighted mean Fresnel. Layered materials
(the Principled BSDF's dielectric specular over its diffuse base) attenuate the layer below by
the layer's estimated reflectance, which the `*_s` tables give as an interpolation factor.

The tables are the integrals themselves, computed here by quadrature (`integrate_*`, run by
tools/ggx_tables.py into ggx_tables.npz; tests/stats/test_ggx_tables.py re-derives entries
independently), on the grids Cycles uses so that lookups interpolate alike (Cycles'
intern/cycles/app/cycles_precompute.cpp and kernel/util/lookup_table.h): node i of n at
coordinate i / (n - 1), read by multilinear interpolation; roughness r = sqrt(alpha); the IOR
axis z = ((ior - 1) / (ior + 1))^(1/2), so F0 = z^4 (nodes at z clamped to [1e-4, 0.99]).

E tables are integrals over the visible-normal parametrisation of the lobe: the quadrature
point u in [0, 1)^2 maps to h = sample_vndf(wo, u), whose density is D_wo(h), and the estimator
f cos / pdf is G2 / G1(wo) where the scattered direction is valid (reflections above the
surface, refractions below). That is exactly the mean of Cycles' sampled estimator.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

from .microfacet import (
    fresnel_dielectric,
    ggx_lambda,
    ior_from_f0,
    reflect,
    refract,
    sample_vndf,
)

PATH = Path(__file__).with_name("ggx_tables.npz")
# Table name -> shape, slowest axis first: (z,) mu, roughness (Cycles' layout).
SHAPES = {
    "ggx_E": (32, 32),
    "ggx_Eavg": (32,),
    "ggx_glass_E": (16, 16, 16),
    "ggx_glass_Eavg": (16, 16),
    "ggx_glass_inv_E": (16, 16, 16),
    "ggx_glass_inv_Eavg": (16, 16),
    "ggx_gen_schlick_ior_s": (16, 16, 16),
    "ggx_gen_schlick_s": (16, 16, 16),
}
# Default quadrature points per side of the visible-normal square (integrate_square).
QUADRATURE = 512
REFINE = 16  # sub-cells per side where the integrand jumps


@cache
def tables() -> dict[str, np.ndarray]:
    """The stored tables (float32, read once)."""
    with np.load(PATH) as data:
        return {name: data[name].astype(np.float32) for name in SHAPES}


# ---- lookups ---------------------------------------------------------------------------------


def _axis(x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower node and weight of the upper one for coordinates x in [0, 1] on n nodes."""
    t = np.clip(x, 0, 1).astype(np.float32) * (n - 1)
    i = np.minimum(t.astype(np.intp), n - 2) if n > 1 else np.zeros(t.shape, np.intp)
    return i, t - i


def lookup(name: str, *coords: np.ndarray) -> np.ndarray:
    """(N,) table `name` at (z,) mu, roughness, each (N,) in [0, 1], multilinearly."""
    table = tables()[name]
    flat = table.reshape(-1)
    strides = np.cumprod((1,) + table.shape[:0:-1])[::-1]
    nodes = [_axis(c, n) for c, n in zip(coords, table.shape, strict=True)]
    out = np.zeros(np.shape(coords[0]), np.float32)
    for corner in range(1 << len(nodes)):
        index, weight = 0, 1
        for axis, (i, t) in enumerate(nodes):
            upper = (corner >> axis) & 1
            index = index + (i + upper) * strides[axis]
            weight = weight * (t if upper else 1 - t)
        out += weight * flat.take(index, mode="wrap")
    return out


def ior_axis(eta: np.ndarray) -> np.ndarray:
    """The tables' IOR coordinate z = sqrt(|eta - 1| / (eta + 1)) of a relative index >= 1."""
    return np.sqrt(np.abs((eta - 1) / (eta + 1)))


def multiscatter_scale(e: np.ndarray, e_avg: np.ndarray, f_ss: np.ndarray) -> np.ndarray:
    """(3, N) factor on a single-scattering lobe of albedo e (N,) that restores the energy of
    multiple scattering, 1 + F_ms (1 - E) / E (Kulla & Conty 2017, appendix; Turquin 2019);
    f_ss (3, N) is the lobe's mean Fresnel (1: no Fresnel)."""
    e = np.maximum(e, 1e-3)  # E >= 0.4 in every table: the floor only guards bad input
    f_ms = f_ss * e_avg / (1 - f_ss * (1 - e_avg))
    return 1 + f_ms * ((1 - e) / e)


# ---- quadrature --------------------------------------------------------------------------------


def grid_values(n: int, lo: float = 1e-4, hi: float = 1.0) -> np.ndarray:
    """Coordinates of the n table nodes as Cycles samples them: i / (n - 1) clamped."""
    return np.clip(np.arange(n) / max(n - 1, 1), lo, hi)


def ior_of_node(z: np.ndarray) -> np.ndarray:
    """Relative index of IOR-axis coordinate z: F0 = z^4 (Cycles' ior_parametrization)."""
    return ior_from_f0(z**4)


def _view(mu: float, count: int) -> np.ndarray:
    wo = np.array([np.sqrt(max(0.0, 1 - mu * mu)), 0.0, mu])
    return np.repeat(wo[:, None], count, axis=1)


def _g2_over_g1(wo, wi, alpha):
    lo, li = ggx_lambda(wo, alpha, alpha), ggx_lambda(wi, alpha, alpha)
    return (1 + lo) / (1 + lo + li)


def integrate_square(fn, n: int = QUADRATURE, refine: int = REFINE) -> float:
    """Integral over [0, 1]^2 of fn(u) -> (value, branch): `value` smooth within each `branch`
    (which lobes the point's scattered directions are valid for). The midpoint rule on n x n
    cells, and refine x refine sub-cells in the cells whose corners or midpoint disagree on the
    branch: the integrand jumps there (where a direction crosses the horizon)."""
    g = np.arange(n + 1) / n
    cu, cv = np.meshgrid(np.minimum(g, np.nextafter(1, 0)), g, indexing="ij")
    _, corner = fn(np.stack([cu.ravel(), cv.ravel()]))
    corner = corner.reshape(n + 1, n + 1)
    m = (np.arange(n) + 0.5) / n
    mu_, mv_ = np.meshgrid(m, m, indexing="ij")
    value, branch = fn(np.stack([mu_.ravel(), mv_.ravel()]))
    value, branch = value.reshape(n, n), branch.reshape(n, n)
    mixed = np.zeros((n, n), bool)
    for di, dj in ((0, 0), (0, 1), (1, 0), (1, 1)):
        mixed |= corner[di : di + n, dj : dj + n] != branch
    total = value[~mixed].sum()
    ci, cj = np.nonzero(mixed)
    if ci.size:
        sub = (np.arange(refine) + 0.5) / (refine * n)
        su, sv = np.meshgrid(sub, sub, indexing="ij")
        uu = (ci[:, None] / n + su.ravel()[None]).ravel()
        vv = (cj[:, None] / n + sv.ravel()[None]).ravel()
        total += fn(np.stack([uu, vv]))[0].sum() / (refine * refine)
    return float(total / (n * n))


def integrate_reflection(rough: float, mu: float, weight=None, n: int = QUADRATURE) -> float:
    """Mean over visible normals of `weight(wo, h)` (default: the lobe's f cos / pdf) where
    the reflection stays above the surface: with the default, the albedo E of a GGX lobe with
    a white Fresnel."""
    alpha = rough * rough

    def fn(u):
        wo = _view(mu, u.shape[1])
        h = sample_vndf(wo, alpha, alpha, u)
        wi = reflect(wo, h)
        w = _g2_over_g1(wo, wi, alpha) if weight is None else weight(wo, h)
        valid = wi[2] > 0
        return np.where(valid, w, 0), valid.astype(np.int8)

    return integrate_square(fn, n)


def integrate_glass(rough: float, mu: float, eta: float, n: int = QUADRATURE) -> float:
    """Albedo (reflection plus transmission) of a rough dielectric interface of relative index
    eta, each branch taken with its Fresnel probability as Cycles samples it."""
    alpha = rough * rough

    def fn(u):
        wo = _view(mu, u.shape[1])
        h = sample_vndf(wo, alpha, alpha, u)
        cos_h = (wo * h).sum(axis=0)
        f, cos_t = fresnel_dielectric(cos_h, np.full_like(cos_h, eta))
        wr = reflect(wo, h)
        reflects = wr[2] > 0
        wt = refract(wo, h, cos_t, eta)
        refracts = (wt[2] < 0) & (f < 1)
        # Cycles takes a refraction through an index within 1e-4 of 1 as a straight pass.
        g = 1.0 if abs(eta - 1) < 1e-4 else _g2_over_g1(wo, wt, alpha)
        value = f * np.where(reflects, _g2_over_g1(wo, wr, alpha), 0)
        value = value + (1 - f) * np.where(refracts, g, 0)
        return value, (reflects + 2 * refracts).astype(np.int8)

    return integrate_square(fn, n)


def _schlick_ior_s(eta: float):
    f0 = ((eta - 1) / (eta + 1)) ** 2

    def s(wo, h):
        f, _ = fresnel_dielectric((wo * h).sum(axis=0), np.full(h.shape[1], eta))
        return np.clip((f - f0) / (1 - f0), 0, 1) if f0 < 1 else np.ones_like(f)

    return s


def _schlick_s(exponent: float):
    def s(wo, h):
        c = np.clip((wo * h).sum(axis=0), 0, 1)
        with np.errstate(divide="ignore"):
            return np.where(c > 0, (1 - c) ** exponent, 1.0)

    return s


# Quadrature points per side for each table (the 3-D tables have 16x more entries), and
# Gauss-Legendre nodes in mu for the averages (E is smooth in mu): all tables take about
# 40 minutes on one core. Entries are within ~2e-4 of the exact integrals (tests/stats/
# test_ggx_tables.py checks them against a spherical quadrature and against sampling).
RESOLUTION = {"ggx_E": 512, "ggx_Eavg": 256, "ggx_glass_E": 256, "ggx_glass_inv_E": 256,
              "ggx_glass_Eavg": 128, "ggx_glass_inv_Eavg": 128, "ggx_gen_schlick_ior_s": 256,
              "ggx_gen_schlick_s": 256}  # fmt: skip
AVERAGE_NODES = {"ggx_Eavg": 16, "ggx_glass_Eavg": 8, "ggx_glass_inv_Eavg": 8}


def integrate_table(name: str, progress=None) -> np.ndarray:
    """The whole table `name` by quadrature (tools/ggx_tables.py stores them)."""
    shape, n = SHAPES[name], RESOLUTION[name]
    rough = grid_values(shape[-1])
    if name == "ggx_E":
        mus = grid_values(shape[0])
        return np.array([[integrate_reflection(r, mu, n=n) for r in rough] for mu in mus])
    if name == "ggx_Eavg":
        return np.array([average_over_mu(lambda mu, r=r: integrate_reflection(r, mu, n=n),
                                         AVERAGE_NODES[name]) for r in rough])  # fmt: skip
    out = np.zeros(shape)
    zs = np.clip(np.arange(shape[0]) / (shape[0] - 1), 1e-4, 0.99)
    for k, z in enumerate(zs):
        out[k] = _slice(name, float(ior_of_node(z)), z, rough, n)
        if progress is not None:
            progress(name, k + 1, shape[0])
    return out


def _slice(name: str, eta: float, z: float, rough: np.ndarray, n: int) -> np.ndarray:
    """One IOR slice of a 3-D table (or a row of a glass average)."""
    glass_eta = 1 / eta if "_inv_" in name else eta
    if name.endswith("Eavg"):
        return np.array([average_over_mu(lambda mu, r=r: integrate_glass(r, mu, glass_eta, n),
                                         AVERAGE_NODES[name]) for r in rough])  # fmt: skip
    if name.startswith("ggx_glass"):
        weight = None
    elif name == "ggx_gen_schlick_ior_s":
        weight = _schlick_ior_s(eta)
    else:
        weight = _schlick_s(5.0 * (1.0 - z) / z)  # Cycles maps z in (0, 1) to 0..inf, 0.5 -> 5

    def entry(r, mu):
        if weight is None:
            return integrate_glass(r, mu, glass_eta, n)
        return integrate_reflection(r, mu, weight, n)

    return np.array([[entry(r, mu) for r in rough] for mu in grid_values(SHAPES[name][1])])


def average_over_mu(albedo, nodes: int = 16) -> float:
    """2 int_0^1 E(mu) mu dmu by Gauss-Legendre on `nodes` points (E is smooth in mu)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    mu = 0.5 * (x + 1)
    return float(sum(wk * 2 * m * albedo(m) for m, wk in zip(mu, 0.5 * w, strict=True)))
