"""Denoising features: the albedo and normal of each camera path's first non-specular hit.

Follows Cycles' film_write_denoising_features_surface (intern/cycles/kernel/film/
denoising_passes.h): a path carries a feature throughput, 1 at the camera; at each surface hit
the BSDF's lobes are split into diffuse-like and specular-like ones. While 75% or more of the
lobes' sample weight is specular-like the hit is passed through (the throughput is multiplied by
the specular lobes' albedo, as through a mirror); at the first other hit the path writes

    albedo = throughput * (sum of the diffuse-like lobes' albedo)
    normal = (sum of every lobe's normal * its sample weight) / (sum of the weights),

turned into Cycles' camera space (x right, y up, z along the view direction), and writes no
more. Escaped rays write nothing (0), as in Cycles' shade_background.h. The film averages the
features over samples, like the colour. As in Cycles, a vertex writes its features after
Russian roulette and the bounce limit let the path go on: they are read from the same closure
setup light and BSDF sampling use.

Closure materials (closures.py): each closure is one lobe; a microfacet closure of GGX width
alpha_x alpha_y <= SPECULAR_ROUGHNESS^2 (Cycles' bsdf_get_specular_roughness_squared), a delta
lobe or a transparent pass is specular-like, diffuse and translucent closures are not. A
closure's albedo is its weight times its estimated reflectance (Cycles' bsdf_albedo), which its
sample weight carries: weight x sample weight / |average(weight)|.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import bsdf as bsdf_layer
from .closures import MICROFACET
from .scene import CLOSURE_HOLDOUT, CLOSURE_TRANSPARENT
from .vec import F32, gather, scatter, select

# Cycles' split (bsdf_get_specular_roughness_squared(sc) > sqr(0.075f)): a lobe of roughness at
# or below this is specular-like. Ember's lobes are Lambert (rough) and the ideal mirror (delta);
# a layer with rough glossy lobes classifies them by this threshold.
SPECULAR_ROUGHNESS = 0.075


@dataclass
class FeatureLobes:
    """A BSDF's lobes at N hits, as the denoising features read them."""

    diffuse_albedo: np.ndarray  # (3, N) float64 albedo of the diffuse-like lobes
    specular_albedo: np.ndarray  # (3, N) float64 albedo of the specular-like lobes
    diffuse_weight: np.ndarray  # (N,) sample weight of the diffuse-like lobes
    weight: np.ndarray  # (N,) sample weight of every lobe
    normal: np.ndarray  # (3, N) float32 mean of the lobes' shading normals by sample weight
    # (0 where the weight is 0)


def is_specular(bsdf) -> bool:
    """Whether every lobe of `bsdf` is specular-like: Ember's BSDFs have one lobe each, the
    mirror a delta (roughness 0 <= SPECULAR_ROUGHNESS), Lambert a rough one."""
    return bool(bsdf.is_delta)


def closure_feature_lobes(sh) -> FeatureLobes:
    """The FeatureLobes of a closures.Shading's lanes (module docstring)."""
    m = sh.size
    lane = sh.ent.lane
    kind = sh.kind
    rough = ~np.isin(kind, (*MICROFACET, CLOSURE_TRANSPARENT)) | (
        (sh.lobe.ax * sh.lobe.ay > SPECULAR_ROUGHNESS**2) & ~sh.lobe.singular
    )
    bsdf = kind != CLOSURE_HOLDOUT
    p = np.where(bsdf, sh.p, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(p > 0, p / np.abs(sh.w.mean(axis=0)), 0.0)
    albedo = np.nan_to_num(sh.w * scale)

    def lane_sum(values, mask):
        return np.bincount(lane[mask], values[mask], minlength=m)

    diffuse = np.stack([lane_sum(albedo[c], rough & bsdf) for c in range(3)])
    specular = np.stack([lane_sum(albedo[c], ~rough & bsdf) for c in range(3)])
    weight = lane_sum(p, bsdf)
    normal = np.stack([lane_sum(sh.n[c] * p, bsdf) for c in range(3)])
    with np.errstate(divide="ignore", invalid="ignore"):
        normal = np.where(weight > 0, normal / weight, 0.0).astype(F32)
    return FeatureLobes(diffuse, specular, lane_sum(p, rough & bsdf), weight, normal)


def feature_lobes(bsdf, si, sel) -> FeatureLobes:
    """The lobes of one BSDF kind at the hits `sel` of `si`: one lobe of albedo si.albedo
    (Lambert's reflectance, the mirror's) about the shading normal, of sample weight the
    albedo's average (Cycles' sample_weight = |average(weight)|; a black lobe weighs 0, as a
    closure Cycles never allocates, so a pure emitter writes albedo and normal 0)."""
    if isinstance(bsdf, bsdf_layer.ClosureMix):
        return closure_feature_lobes(bsdf.shading)
    albedo = select(si.albedo, sel)
    zero = np.zeros(albedo.shape)
    weight = np.abs(albedo.mean(axis=0))
    normal = select(si.ns, sel) * (weight > 0)
    if is_specular(bsdf):
        return FeatureLobes(zero, albedo, np.zeros(weight.shape), weight, normal)
    return FeatureLobes(albedo, zero, weight, weight, normal)


class Features:
    """Per-work-item feature state and results of one batch (integrator.Outputs keeps one
    when the film asks for denoising features)."""

    def __init__(self, n: int, camera_from_world: np.ndarray) -> None:
        self.pending = np.ones(n, bool)  # no feature written yet
        self.throughput = np.ones((3, n))
        self.albedo = np.zeros((3, n))
        self.normal = np.zeros((3, n), F32)
        # Cycles' camera space: Blender's (x right, y up, looking down -z) with z flipped.
        self.rotation = (np.diag([1.0, 1.0, -1.0]) @ camera_from_world).astype(F32)

    def record(self, kinds_present, si, shading=None) -> None:
        """Write the features of the hits whose path has none yet, or pass them through
        (`shading`: the bounce's closures.Shading of its closure lanes)."""
        if si.size == 0 or not self.pending[si.item].any():
            return
        for bsdf, sel in bsdf_layer.by_kind(kinds_present, si, shading):
            self._record(bsdf, si, sel)

    def _record(self, bsdf, si, sel) -> None:
        lobes = feature_lobes(bsdf, si, sel)
        item = select(si.item, sel)
        # Cycles: write unless 75% or more of the weight is specular-like (or there is none);
        # paths that have written theirs are left alone.
        write = (lobes.weight == 0) | (4 * lobes.diffuse_weight > lobes.weight)
        pending = self.pending[item]
        if not pending.all():
            keep = np.flatnonzero(pending)
            item, write = item[keep], write[keep]
            lobes = FeatureLobes(*(a[..., keep] for a in vars(lobes).values()))
        every = bool(write.all())  # the usual case: no lane passes through
        done = item if every else item[write]
        normal = lobes.normal if every else lobes.normal[:, write]
        albedo = lobes.diffuse_albedo if every else lobes.diffuse_albedo[:, write]
        scatter(self.normal, done, (self.rotation @ normal).astype(F32))
        scatter(self.albedo, done, gather(self.throughput, done) * albedo)
        self.pending[done] = False
        if not every:
            through = item[~write]
            passed = gather(self.throughput, through) * lobes.specular_albedo[:, ~write]
            scatter(self.throughput, through, passed)
