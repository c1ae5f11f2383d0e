"""Materials as weighted sums of closures: their per-point setup, evaluation and sampling.

Cycles' model (kernel/integrator/surface_shader.h, kernel/svm/closure.h): a shading point's
BSDF is sum_c w_c f_c. BSDF sampling picks one closure in proportion to its sample weight
(its weight times its estimated albedo), samples it and evaluates the whole mixture in that
direction: weight = sum_c w_c f_c cos / sum_c p_c pdf_c, the pdf MIS needs being the
mixture's (Veach 1997, section 9.2.4, one-sample model). Light sampling evaluates the same sum.
Transparency is decided first: pass straight through with probability avg(T) (T the summed
transparent weight), so a grey alpha keeps the path's throughput; the other closures share the
rest. Holdouts absorb (the integrator turns them into alpha on camera paths).

Per shading point the weights depend on the view: Fresnel and Layer Weight mix factors, the
Principled BSDF's layering (a coat or specular layer attenuates what lies under it by its
estimated reflectance, Cycles' closure_layering_weight, and a coat tints it by Beer's law along
the refracted path) and the Multiscatter GGX energy compensation (ggx_tables.py). One entry is
one closure at one point; entries are lane-major, in each material's closure order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import lobes
from .ggx_tables import ior_axis, lookup, multiscatter_scale
from .microfacet import (
    f0_from_ior,
    f82_albedo,
    f82_b,
    fresnel_conductor,
    fresnel_dielectric,
)
from .scene import (
    CLOSURE_DIFFUSE,
    CLOSURE_GLASS,
    CLOSURE_GLOSSY,
    CLOSURE_HOLDOUT,
    CLOSURE_REFRACTION,
    CLOSURE_TRANSLUCENT,
    CLOSURE_TRANSPARENT,
    FRESNEL_CONDUCTOR,
    FRESNEL_DIELECTRIC,
    FRESNEL_F82,
    FRESNEL_NONE,
    FRESNEL_SCHLICK_IOR,
    VIEW_FRESNEL,
    VIEW_INVERT,
    VIEW_LAYER_FACING,
    VIEW_LAYER_FRESNEL,
    VIEW_NONE,
    Closures,
    SceneError,
)
from .vec import F32, dot, frame, gather, normalize

MICROFACET = (CLOSURE_GLOSSY, CLOSURE_GLASS, CLOSURE_REFRACTION)
PASSIVE = (CLOSURE_TRANSPARENT, CLOSURE_HOLDOUT)  # never sampled as a lobe
# Bounce labels of sampled directions (Cycles' path_state_next counts them per type).
LABEL_DIFFUSE, LABEL_GLOSSY, LABEL_TRANSMIT, LABEL_TRANSPARENT = 0, 1, 2, 3


def _rows(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a).T)


def dielectric_albedo(eta: np.ndarray, nodes: int = 512) -> np.ndarray:
    """Cosine-weighted mean Fresnel 2 int_0^1 F(mu, eta) mu dmu of each index (the midpoint
    rule: F has a kink at the critical angle when eta < 1)."""
    mu = (np.arange(nodes) + 0.5) / nodes
    f, _ = fresnel_dielectric(mu[:, None], np.asarray(eta, np.float64)[None, :])
    return (2 * mu[:, None] * f).mean(axis=0)


class ClosureTable:
    """The scene's closures, prepared once: per-closure rows as (k, C) arrays, the derived
    constants (Fresnel b, mean Fresnel, layer attenuators) and each material's range."""

    def __init__(self, closures: Closures, n_materials: int) -> None:
        c = closures
        self.count = np.bincount(c.material, minlength=n_materials).astype(np.int64)
        self.start = np.cumsum(self.count) - self.count
        self.kind = c.kind.astype(np.int64)
        self.weight = _rows(c.weight)
        alpha = np.clip(c.alpha, 0, 1).astype(F32)
        self.ax, self.ay = alpha[:, 0].copy(), alpha[:, 1].copy()
        self.singular = self.ax * self.ay <= lobes.SINGULAR_ALPHA2
        self.ior = c.ior.astype(F32)
        self.fresnel = c.fresnel.copy()
        is_f82 = (c.fresnel == FRESNEL_F82)[:, None]
        b = np.where(is_f82 & (c.f82 != 1), f82_b(c.f0, c.f82), 0)
        self.f0 = _rows(c.f0).astype(F32)
        self.f82 = _rows(np.where(is_f82, b, c.f82)).astype(F32)
        self.rtint = _rows(c.reflection_tint).astype(F32)
        self.ttint = _rows(c.transmission_tint).astype(F32)
        self.multiscatter = c.multiscatter & np.isin(c.kind, (CLOSURE_GLOSSY, CLOSURE_GLASS))
        self.fss = _rows(self._mean_fresnel(c, b))
        self.layer_weight = c.layer_weight.astype(F32)
        self.layer_tint = _rows(c.layer_tint).astype(F32)
        self.is_layer = c.layer > 0
        self.attenuators = self._attenuators(c.layer)
        self.view_kind = _rows(c.view_kind).astype(np.int64)
        self.view_param = _rows(c.view_param).astype(F32)
        self.rotation = c.rotation.astype(F32)
        self.texture = c.texture.astype(np.int64)
        self.roughness_texture = c.roughness_texture.astype(np.int64)
        self.normal_texture = c.normal_texture.astype(np.int64)
        self.textured = bool(
            (np.stack([self.texture, self.roughness_texture, self.normal_texture]) >= 0).any()
        )
        self.kinds = set(np.unique(self.kind).tolist())
        self.anisotropic = bool((self.ax != self.ay).any())

    @staticmethod
    def _mean_fresnel(c: Closures, b: np.ndarray) -> np.ndarray:
        """(C, 3) F_ss, the lobe's cosine-weighted mean Fresnel, for energy compensation
        (Cycles' bsdf_microfacet_setup_fresnel_*): white without Fresnel but the colour
        the exporter puts in f0 (the Glossy BSDF's); the glass lobes' transmission tint."""
        fss = c.f0.copy()
        diel = dielectric_albedo(c.ior)[:, None]
        f0_real = f0_from_ior(c.ior)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.clip((diel - f0_real) / (1 - f0_real), 0, 1)
        is_ = {k: (c.fresnel == k)[:, None] for k in (FRESNEL_DIELECTRIC, FRESNEL_SCHLICK_IOR)}
        fss = np.where(is_[FRESNEL_DIELECTRIC], diel, fss)
        fss = np.where(is_[FRESNEL_SCHLICK_IOR], c.reflection_tint * (c.f0 + (1 - c.f0) * s), fss)
        fss = np.where((c.fresnel == FRESNEL_F82)[:, None], f82_albedo(c.f0, b), fss)
        # A conductor's F_ss through the F82 model fitted at 0 and 82 degrees (Cycles).
        f_0 = fresnel_conductor(np.ones(len(c.ior)), c.f0.T, c.f82.T).T
        f_82 = fresnel_conductor(np.full(len(c.ior), 1 / 7), c.f0.T, c.f82.T).T
        fit_b = (7 / ((6 / 7) ** 6)) * (f_0 + (1 - f_0) * (6 / 7) ** 5 - f_82)
        fss = np.where((c.fresnel == FRESNEL_CONDUCTOR)[:, None],
                       np.clip(f82_albedo(f_0, fit_b), 0, 1), fss)  # fmt: skip
        glass = (c.kind == CLOSURE_GLASS)[:, None]
        return np.where(glass & (c.transmission_tint > 0).any(axis=1, keepdims=True),
                        c.transmission_tint, fss)  # fmt: skip

    @staticmethod
    def _attenuators(layer: np.ndarray) -> np.ndarray:
        """(2, C) rows of the (at most two) layers above each closure that cover it, or -1."""
        out = np.full((2, layer.shape[0]), -1, np.int64)
        for a in np.flatnonzero(layer > 0):
            for r in range(a + 1, a + 1 + int(layer[a])):
                slot = 0 if out[0, r] < 0 else 1
                if out[slot, r] >= 0:
                    raise SceneError("closures.layer: more than two layers over one closure")
                out[slot, r] = a
        return out


@dataclass
class Entries:
    """Closure entries at N shading points: entry e is closure row[e] at lane lane[e]."""

    lane: np.ndarray  # (E,) shading lane
    row: np.ndarray  # (E,) closure row
    first: np.ndarray  # (N,) first entry of each lane
    count: np.ndarray  # (N,) entries of each lane


def entries_of(table: ClosureTable, mat: np.ndarray) -> Entries:
    count = table.count[mat]
    first = np.cumsum(count) - count
    lane = np.repeat(np.arange(mat.shape[0]), count)
    row = table.start[mat][lane] + (np.arange(lane.shape[0]) - first[lane])
    return Entries(lane, row, first, count)


# ---- per-point setup ---------------------------------------------------------------------------


def ensure_valid_reflection(ng: np.ndarray, wo: np.ndarray, n: np.ndarray) -> np.ndarray:
    """A shading normal whose mirror reflection of wo stays above the geometric surface:
    tilted towards ng just enough where it would not (Cycles' ensure_valid_specular_reflection,
    bsdf_util.h, which solves 4 a Nz^4 - 2 b Nz^2 + c = 0 for the tilted normal's height)."""
    r = 2 * dot(n, wo) * n - wo
    iz = dot(wo, ng)
    threshold = np.minimum(F32(0.9) * iz, F32(0.01))
    ok = dot(ng, r) >= threshold
    if ok.all():
        return n
    x, length = normalize(n - dot(n, ng) * ng)
    x = np.where(length > 0, x, n)
    ix = dot(wo, x)
    a = ix * ix + iz * iz
    b = 2 * (a + iz * threshold)
    c = (threshold + iz) ** 2
    root = np.sqrt(np.maximum(b * b - 4 * a * c, 0))
    nz2 = 0.25 * np.where(ix < 0, b + root, b - root) / np.maximum(a, F32(1e-30))
    tilted = np.sqrt(np.maximum(1 - nz2, 0)) * x + np.sqrt(np.maximum(nz2, 0)) * ng
    return np.where(ok, n, tilted)


def view_factor(kind: np.ndarray, param: np.ndarray, cos: np.ndarray, front: np.ndarray):
    """(E,) one view-dependent factor per entry (Cycles' svm_node_fresnel and
    svm_node_layer_weight): Fresnel of index param (its inverse on back faces), Layer Weight's
    Fresnel of index 1 / (1 - blend) (blend on back faces) or its Facing 1 - |cos|^b, with
    b = 2 blend below 0.5 and 0.5 / (1 - blend) above; VIEW_INVERT adds one minus."""
    base = kind % VIEW_INVERT
    out = np.ones(cos.shape, F32)
    fres = (base == VIEW_FRESNEL) | (base == VIEW_LAYER_FRESNEL)
    if fres.any():
        eta = np.maximum(param, F32(1e-5))
        eta_l = np.maximum(1 - param, F32(1e-5))
        eta = np.where(base == VIEW_FRESNEL, np.where(front, eta, 1 / eta),
                       np.where(front, 1 / eta_l, eta_l))  # fmt: skip
        out = np.where(fres, fresnel_dielectric(cos, eta.astype(F32))[0], out)
    facing = base == VIEW_LAYER_FACING
    if facing.any():
        blend = np.clip(param, 0, 1 - 1e-5)
        b = np.where(blend < 0.5, 2 * blend, 0.5 / (1 - blend))
        f = np.abs(cos) ** np.where(param == 0.5, 1, b)
        out = np.where(facing, 1 - f, out)
    out = np.where(base == VIEW_NONE, 1, out)
    return np.where(kind >= VIEW_INVERT, 1 - out, out).astype(F32)


def rotate_about(t: np.ndarray, n: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """t rotated by angle about the unit axis n (Rodrigues)."""
    c, s = np.cos(angle), np.sin(angle)
    cross = np.stack([n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2],
                      n[0] * t[1] - n[1] * t[0]])  # fmt: skip
    return t * c + cross * s + n * (dot(n, t) * (1 - c))


def tangent_frame(n: np.ndarray, tangent: np.ndarray | None, angle: np.ndarray):
    """(x, y) tangents of the shading frame: along the (rotated) mesh tangent projected onto
    the normal's plane where there is one (Cycles' make_orthonormals_tangent), else any."""
    s, t = frame(n)
    if tangent is None:
        return s, t
    tan = rotate_about(tangent, n, angle * F32(2 * np.pi))
    y, length = normalize(np.stack([n[1] * tan[2] - n[2] * tan[1], n[2] * tan[0] - n[0] * tan[2],
                                    n[0] * tan[1] - n[1] * tan[0]]))  # fmt: skip
    x = np.stack([y[1] * n[2] - y[2] * n[1], y[2] * n[0] - y[0] * n[2], y[0] * n[1] - y[1] * n[0]])
    ok = length > 1e-6
    return np.where(ok, x, s), np.where(ok, y, t)


@dataclass
class Shading:
    """The closures of the lanes `sel` of a SurfaceInteraction, set up for one bounce: what
    light sampling evaluates and BSDF sampling samples."""

    sel: np.ndarray  # (N,) lanes of the SurfaceInteraction
    ent: Entries
    kind: np.ndarray  # (E,) closure kind of each entry
    groups: dict  # closure kind -> entry indices (sampleable kinds only)
    x: np.ndarray  # (3, E) float32 shading frame of each entry
    y: np.ndarray
    n: np.ndarray
    ng: np.ndarray  # (3, N) float32 geometric normal (viewer's side) and view direction
    wo: np.ndarray
    lobe: lobes.Lobe  # every entry's lobe parameters
    group_lobes: dict  # closure kind -> the lobe parameters of its entries
    w: np.ndarray  # (3, E) float64 weight the lobe's f cos is multiplied by
    p: np.ndarray  # (E,) float64 sample weight (0: never sampled)
    psum: np.ndarray  # (N,) float64 sum of the lane's sample weights
    p_pass: np.ndarray  # (N,) float64 probability of passing straight through
    transparent: np.ndarray  # (3, N) float64 summed transparent weight
    holdout: np.ndarray  # (3, N) float64 summed holdout weight

    @property
    def size(self) -> int:
        return self.sel.shape[0]


def setup(table: ClosureTable, si, sel: np.ndarray, smooth: bool, textures=None) -> Shading:
    """The Shading of lanes `sel` of SurfaceInteraction si (`smooth`: the mesh has shading
    normals, which the microfacet closures keep from reflecting below the surface; `textures`:
    the scene's texture_nodes.SceneTextures, whose colours multiply textured closures)."""
    ent = entries_of(table, si.mat[sel])
    row, lane = ent.row, ent.lane
    tint = alpha = None
    if textures is not None and table.textured and si.b1 is not None:
        at = sel[lane]
        prim, b1, b2 = si.prim[at], si.b1[at], si.b2[at]
        if (table.texture[row] >= 0).any():
            tint = textures.colours(table.texture[row], prim, b1, b2)
        rough_program = table.roughness_texture[row]
        if (rough_program >= 0).any():
            r = np.clip(textures.colours(rough_program, prim, b1, b2)[0], 0, 1)
            textured = rough_program >= 0
            alpha = (
                np.where(textured, r * r, table.ax[row]),
                np.where(textured, r * r, table.ay[row]),
            )
    ng, wo = gather(si.ng, sel), gather(si.wo, sel)
    ng_e, wo_e, ns_e = gather(ng, lane), gather(wo, lane), gather(gather(si.ns, sel), lane)
    front = si.front[sel][lane]
    kind = table.kind[row]
    if textures is not None and table.textured:
        ns_e = _textured_normal(table, textures, si, sel, row, lane, ng_e, wo_e, ns_e)
        smooth = smooth or bool((table.normal_texture[row] >= 0).any())
    n = ns_e
    if smooth:
        bends = np.isin(kind, (*MICROFACET, CLOSURE_TRANSLUCENT))
        n = np.where(bends, ensure_valid_reflection(ng_e, wo_e, ns_e), ns_e)
    tangent = None if si.tangent is None else gather(gather(si.tangent, sel), lane)
    x, y = tangent_frame(n, tangent if table.anisotropic else None, table.rotation[row])
    wo_local = np.stack([dot(wo_e, x), dot(wo_e, y), dot(wo_e, n)])
    lobe = _lobe(table, row, kind, wo_local, front, alpha)
    w, p = _weights(table, ent, kind, lobe, dot(wo_e, ns_e), front, tint)
    groups = {k: np.flatnonzero(kind == k) for k in table.kinds if k not in PASSIVE}
    m = sel.shape[0]
    psum = np.bincount(lane, p, minlength=m)
    transparent = _lane_sum(ent, w, kind == CLOSURE_TRANSPARENT, m)
    holdout = _lane_sum(ent, w, kind == CLOSURE_HOLDOUT, m)
    t_avg = np.minimum(transparent.mean(axis=0), 1.0)
    p_pass = np.where(psum > 0, t_avg, np.where(t_avg > 0, 1.0, 0.0))
    groups = {k: g for k, g in groups.items() if g.size}
    group_lobes = {k: lobe.take(g) for k, g in groups.items()}
    return Shading(sel, ent, kind, groups, x, y, n, ng, wo, lobe, group_lobes, w, p, psum,
                   p_pass, transparent, holdout)  # fmt: skip


def _textured_normal(table, textures, si, sel, row, lane, ng_e, wo_e, ns_e) -> np.ndarray:
    """Shading normals of the entries, with those of textured Normal inputs (Normal Map, Bump)
    evaluated and kept above the surface for reflection (Cycles ends both nodes with
    ensure_valid_specular_reflection)."""
    program = table.normal_texture[row]
    if si.b1 is None or not (program >= 0).any():
        return ns_e
    at = sel[lane]
    n = textures.colours(program, si.prim[at], si.b1[at], si.b2[at], normal=ns_e)
    n = np.where(program >= 0, ensure_valid_reflection(ng_e, wo_e, n), ns_e)
    return n.astype(F32)


def _lane_sum(ent: Entries, w: np.ndarray, mask: np.ndarray, m: int) -> np.ndarray:
    if not mask.any():
        return np.zeros((3, m))
    idx = np.flatnonzero(mask)
    return np.stack([np.bincount(ent.lane[idx], w[k, idx], minlength=m) for k in range(3)])


def _lobe(table: ClosureTable, row, kind, wo_local, front, alpha=None) -> lobes.Lobe:
    """Every entry's lobe parameters; glass and refraction see the index of the side behind
    the surface from the viewer, ior on front faces, 1 / ior on back faces (Cycles). `alpha`:
    per-entry GGX widths (ax, ay) where a texture sets the roughness, else the table's."""
    ior = table.ior[row]
    refractive = (kind == CLOSURE_GLASS) | (kind == CLOSURE_REFRACTION)
    eta = np.where(refractive & ~front, 1 / ior, ior).astype(F32)
    if alpha is None:
        ax, ay, singular = table.ax[row], table.ay[row], table.singular[row]
    else:
        ax, ay = (a.astype(F32) for a in alpha)
        singular = ax * ay <= lobes.SINGULAR_ALPHA2
    return lobes.Lobe(
        wo_local.astype(F32), ax, ay, eta, table.fresnel[row],
        gather(table.f0, row), gather(table.f82, row), gather(table.rtint, row),
        gather(table.ttint, row), singular,
    )  # fmt: skip


def _weights(table: ClosureTable, ent: Entries, kind, lobe: lobes.Lobe, cos_ns, front, tint):
    """(w (3, E) float64, p (E,) float64): each entry's evaluation weight (its closure's
    weight times its texture's colour `tint` when textured, view factors, the layers above it
    and its energy compensation) and its sample weight (Cycles: |avg(weight)| times the
    estimated albedo, times avg(darkening))."""
    row = ent.row
    base = gather(table.weight, row)
    if tint is not None:
        base = base * np.maximum(tint, 0)
    for slot in range(table.view_kind.shape[0]):
        vk = table.view_kind[slot, row]
        if (vk != VIEW_NONE).any():
            base = base * view_factor(vk, table.view_param[slot, row], cos_ns, front)
    micro = np.flatnonzero(np.isin(kind, MICROFACET))
    scale = np.ones(base.shape)
    albedo = np.ones(base.shape, F32)
    darkening = np.ones(base.shape, F32)
    if micro.size:
        sub = lobe.take(micro)
        est, dark, sc = _microfacet_energy(table, row[micro], kind[micro], sub)
        albedo[:, micro], darkening[:, micro], scale[:, micro] = est, dark, sc
    factor = _layer_factors(table, row, lobe, albedo * darkening)
    for slot in range(2):
        above = table.attenuators[slot, row]
        has = np.flatnonzero(above >= 0)
        if has.size:
            base[:, has] *= gather(factor, has + (above[has] - row[has]))
    p = np.abs(base.mean(axis=0)) * albedo.mean(axis=0) * darkening.mean(axis=0)
    usable = ~np.isin(kind, PASSIVE) & ~(np.isin(kind, MICROFACET) & (lobe.wo[2] <= 0))
    return base * scale, np.where(usable, p, 0.0)


def _microfacet_energy(table: ClosureTable, row, kind, lobe: lobes.Lobe):
    """(albedo estimate, darkening, scale), each (3, E): the lobes' estimated reflectance
    (Cycles' bsdf_microfacet_estimate_albedo) and their Multiscatter GGX compensation: scale
    1 + F_ms (1 - E) / E on f, darkening = scale E on the weight layers see."""
    mu = np.clip(lobe.wo[2], 0, 1)
    rough = np.sqrt(np.sqrt(lobe.ax * lobe.ay))  # the table's, or a texture's roughness
    z = ior_axis(lobe.eta)
    est = _albedo_estimate(kind, lobe, mu, rough, z)
    scale = np.ones(est.shape)
    ms = np.flatnonzero(table.multiscatter[row])
    if ms.size:
        glass = kind[ms] == CLOSURE_GLASS
        inv = lobe.eta[ms] < 1
        e, e_avg = lookup("ggx_E", mu[ms], rough[ms]), lookup("ggx_Eavg", rough[ms])
        for sel, name in ((glass & ~inv, "ggx_glass"), (glass & inv, "ggx_glass_inv")):
            if sel.any():
                at = (z[ms][sel], mu[ms][sel], rough[ms][sel])
                e[sel] = lookup(name + "_E", *at)
                e_avg[sel] = lookup(name + "_Eavg", at[0], at[2])
        scale[:, ms] = multiscatter_scale(e, e_avg, gather(table.fss, row[ms]))
        darkening = np.ones(est.shape, F32)
        darkening[:, ms] = scale[:, ms] * np.maximum(e, 1e-3)
        return est, darkening, scale
    return est, np.ones(est.shape, F32), scale


def _albedo_estimate(kind, lobe: lobes.Lobe, mu, rough, z) -> np.ndarray:
    """(3, E) estimated albedo of microfacet entries at view cosine mu: the tables' mean
    Fresnel interpolation s for Schlick-like terms, the Fresnel at mu for the others."""
    out = np.ones((3, mu.shape[0]), F32)
    s_ior = None
    needs_s = (lobe.fresnel == FRESNEL_SCHLICK_IOR) | (
        (lobe.fresnel == FRESNEL_DIELECTRIC) & (lobe.eta > 1)
    )
    if needs_s.any():
        s_ior = lookup("ggx_gen_schlick_ior_s", z, mu, rough)
    for fk in np.unique(lobe.fresnel):
        sel = np.flatnonzero(lobe.fresnel == fk)
        f0 = lobe.f0[:, sel]
        if fk == FRESNEL_SCHLICK_IOR:
            f = f0 + (1 - f0) * s_ior[sel]
            out[:, sel] = f * lobe.rtint[:, sel]
            glass = kind[sel] == CLOSURE_GLASS
            out[:, sel] += np.where(glass, (1 - f) * lobe.ttint[:, sel], 0)
        elif fk == FRESNEL_F82:
            s = lookup("ggx_gen_schlick_s", np.full(sel.size, 0.5, F32), mu[sel], rough[sel])
            out[:, sel] = f0 + (1 - f0) * s
        elif fk == FRESNEL_DIELECTRIC:
            f_mu = fresnel_dielectric(mu[sel], lobe.eta[sel])[0]
            f0_real = f0_from_ior(lobe.eta[sel])
            rough_est = f0_real + (1 - f0_real) * s_ior[sel] if s_ior is not None else f_mu
            out[:, sel] = np.where(lobe.eta[sel] > 1, rough_est, f_mu)
        elif fk == FRESNEL_CONDUCTOR:
            out[:, sel] = fresnel_conductor(mu[sel], f0, lobe.f82[:, sel])
        elif fk == FRESNEL_NONE:
            refr = kind[sel] == CLOSURE_REFRACTION
            tir = fresnel_dielectric(mu[sel], lobe.eta[sel])[0] >= 1
            out[:, sel] = np.where(refr & tir, 0, 1)
    return out


def _layer_factors(table: ClosureTable, row, lobe: lobes.Lobe, layer_albedo) -> np.ndarray:
    """(3, E) what each layer entry lets through to the closures under it: 1 - its estimated
    reflectance (Cycles' closure_layering_weight: 1 - max over channels of albedo / weight), and
    for a tinted coat mix(1, tint^(1 / cos_t), coat weight), Beer's law along the refracted view
    ray (Cycles' Principled coat)."""
    out = np.ones(layer_albedo.shape, F32)
    layers = np.flatnonzero(table.is_layer[row])
    if layers.size == 0:
        return out
    r = row[layers]
    lw = table.layer_weight[r]
    out[:, layers] = np.clip(1 - (lw * layer_albedo[:, layers]).max(axis=0), 0, 1)
    tint = gather(table.layer_tint, r)
    tinted = (tint != 1).any(axis=0)
    if tinted.any():
        mu = np.clip(lobe.wo[2, layers], 0, 1)
        inv = 1 / np.maximum(table.ior[r], F32(1))
        cos_t = np.sqrt(np.maximum(1 - inv * inv * (1 - mu * mu), F32(1e-6)))
        path = np.where(tinted, tint ** (1 / cos_t), 1)
        out[:, layers] *= 1 + lw * (path - 1)
    return out


# ---- evaluation and sampling ------------------------------------------------------------------


def _eval_kind(kind: int, lobe: lobes.Lobe, wi: np.ndarray, up: np.ndarray):
    if kind == CLOSURE_DIFFUSE:
        return lobes.diffuse_eval(lobe, wi, up, 1)
    if kind == CLOSURE_TRANSLUCENT:
        return lobes.diffuse_eval(lobe, wi, up, -1)
    if kind == CLOSURE_GLOSSY:
        return lobes.glossy_eval(lobe, wi, up)
    return lobes.glass_eval(lobe, wi, up)


def eval_pdf(sh: Shading, wi: np.ndarray):
    """(f cos (3, N) float64, pdf (N,) float64, pdf of each entry (E,) float32) of the mixture
    for unit directions wi (3, N): sum_c w_c f_c cos and sum_c p_c pdf_c / sum_c p_c, times the
    probability of not passing through."""
    m, lane = sh.size, sh.ent.lane
    up = (dot(wi, sh.ng) > 0)[lane]
    wi_e = gather(wi, lane)
    local = np.stack([dot(wi_e, sh.x), dot(wi_e, sh.y), dot(wi_e, sh.n)])
    f = np.zeros((3, m))
    pdf = np.zeros(m)
    entry_pdf = np.zeros(lane.shape[0], F32)
    for kind, idx in sh.groups.items():
        value, p = _eval_kind(kind, sh.group_lobes[kind], local[:, idx], up[idx])
        lanes = lane[idx]
        for c in range(3):
            f[c] += np.bincount(lanes, sh.w[c, idx] * value[c], minlength=m)
        pdf += np.bincount(lanes, sh.p[idx] * p, minlength=m)
        entry_pdf[idx] = p
    pdf *= (1 - sh.p_pass) / np.where(sh.psum > 0, sh.psum, 1)
    return f, pdf, entry_pdf


def _pick(sh: Shading, u: np.ndarray):
    """(entry (N,), its rescaled uniform (N,)): an entry of each lane chosen in proportion to
    the sample weights, and u's position within it, uniform again (Cycles reuses it so)."""
    ent, p = sh.ent, sh.p
    cdf = np.cumsum(p)
    first = np.minimum(ent.first, max(p.shape[0] - 1, 0))
    before = np.where(ent.count > 0, cdf[first] - p[first], 0) if p.size else 0 * u
    target = before + u * sh.psum
    e = np.searchsorted(cdf, target, side="right") if p.size else np.zeros(u.shape, np.int64)
    e = np.clip(e, ent.first, ent.first + np.maximum(ent.count, 1) - 1)
    pe = p[e] if p.size else np.ones(u.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        u_e = (target - (cdf[e] - pe)) / pe if p.size else u
    return e, np.clip(np.nan_to_num(u_e), 0, np.nextafter(1, 0))


def _sample_kind(kind: int, lobe: lobes.Lobe, u: np.ndarray, u_lobe: np.ndarray):
    """(wi local, delta weight (3, E), is_delta, label) of sampled entries of one kind."""
    e = u.shape[1]
    ones = np.ones((3, e), F32)
    none = np.zeros(e, bool)
    if kind == CLOSURE_DIFFUSE:
        return lobes.diffuse_sample(lobe, u, 1), ones, none, np.full(e, LABEL_DIFFUSE)
    if kind == CLOSURE_TRANSLUCENT:
        return lobes.diffuse_sample(lobe, u, -1), ones, none, np.full(e, LABEL_TRANSMIT)
    if kind == CLOSURE_GLOSSY:
        delta_w = lobes.glossy_delta(lobe)
        return lobes.glossy_sample(lobe, u), delta_w, lobe.singular, np.full(e, LABEL_GLOSSY)
    wi, delta_w, refracts = lobes.glass_sample(lobe, u, u_lobe)
    delta = (lobe.singular & ~refracts) | lobes.delta_refraction(lobe, refracts)
    return wi, delta_w, delta, np.where(refracts, LABEL_TRANSMIT, LABEL_GLOSSY)


@dataclass
class ClosureSample:
    wi: np.ndarray  # (3, N) float32 unit direction
    weight: np.ndarray  # (3, N) float64 f cos / pdf (0: the sample failed)
    pdf: np.ndarray  # (N,) float32 mixture pdf (0 for delta lobes)
    is_delta: np.ndarray  # (N,) bool
    label: np.ndarray  # (N,) int8 LABEL_*


def sample(sh: Shading, u: np.ndarray) -> ClosureSample:
    """Pass through with probability p_pass, else a closure picked by sample weight, sampled
    with u[0:2] (u[2] chose it and, rescaled, picks a glass lobe's reflection or refraction).
    Non-delta samples are weighted by the whole mixture, delta ones by their own lobe over the
    probability of having picked it."""
    m = sh.size
    u_lobe = u[2].astype(np.float64)
    passes = u_lobe < sh.p_pass
    rest = (u_lobe - sh.p_pass) / np.where(sh.p_pass < 1, 1 - sh.p_pass, 1)
    e, u_e = _pick(sh, rest)
    picked = ~passes & (sh.psum > 0)
    wi = -sh.wo.copy()
    delta_w = np.zeros((3, m), F32)
    delta = passes.copy()
    label = np.full(m, LABEL_TRANSPARENT, np.int8)
    z = np.zeros(m, F32)  # the sampled direction's height over its closure's normal
    kind_of = np.full(m, -1)
    kind_of[picked] = sh.kind[e[picked]]
    for kind in sh.groups:
        lanes = np.flatnonzero(picked & (kind_of == kind))
        if lanes.size == 0:
            continue
        ents = e[lanes]
        lobe = sh.lobe.take(ents)
        local, dw, dl, lb = _sample_kind(kind, lobe, u[0:2, lanes], u_e[lanes].astype(F32))
        world = gather(sh.x, ents) * local[0] + gather(sh.y, ents) * local[1]
        wi[:, lanes] = world + gather(sh.n, ents) * local[2]
        delta_w[:, lanes], delta[lanes], label[lanes], z[lanes] = dw, dl, lb, local[2]
    wi, _ = normalize(wi)
    # Cycles' check (bsdf_microfacet_sample): a reflection must leave above both the closure's
    # normal and the geometric surface, a transmission below both; else the sample fails (a
    # reflection about a steep microfacet may point down, where the lobe's refraction would
    # otherwise claim it).
    up = dot(wi, sh.ng) > 0
    side_ok = np.where(label == LABEL_TRANSMIT, (z < 0) & ~up, (z > 0) & up)
    return _weigh(sh, e, picked & side_ok, passes, wi, delta_w, delta, label)


def _weigh(sh: Shading, e, picked, passes, wi, delta_w, delta, label) -> ClosureSample:
    """The throughput weights of sampled directions (see `sample`; `picked`: the lanes whose
    closure produced a direction on its side); a direction its own lobe gives no density fails."""
    m = sh.size
    weight = np.zeros((3, m))
    pdf = np.zeros(m, F32)
    smooth = picked & ~delta
    if smooth.any():
        f, mix_pdf, entry_pdf = eval_pdf(sh, wi)
        ok = smooth & (mix_pdf > 0) & (entry_pdf[e] > 0)
        weight = np.where(ok, f / np.where(ok, mix_pdf, 1), 0)
        pdf = np.where(ok, mix_pdf, 0).astype(F32)
    sharp = picked & delta & (sh.lobe.wo[2, e] > 0)
    if sharp.any():
        prob = (1 - sh.p_pass) * sh.p[e] / np.where(sh.psum > 0, sh.psum, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            w_delta = gather(sh.w, e) * delta_w / prob
        weight = np.where(sharp & (prob > 0), w_delta, weight)
    if passes.any():
        w_pass = sh.transparent / np.where(sh.p_pass > 0, sh.p_pass, 1)
        weight = np.where(passes, w_pass, weight)
    return ClosureSample(wi, weight, pdf, delta, label)
