"""Wavefront unidirectional path tracer with next-event estimation and MIS.

One batch of paths advances one bounce at a time as a struct of arrays (PBRT 4th ed. ch. 15's
wavefront design): intersect -> emission (MIS against the previous BSDF pdf) -> NEE with one
shadow-ray call -> BSDF sampling per material kind -> Russian roulette -> compaction. The MIS
estimator is Veach's one-sample-per-technique combination (thesis ch. 9, eq. 9.2 with the power
heuristic); delta lobes and delta lights take weight 1. Bounce counting follows Cycles
(settings.py). All shading runs in float64 on the re-centred scene; only Embree sees float32.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import numpy as np

from . import rng
from .accel import Accel
from .camera import generate_rays
from .geometry import SHADOW_SHORTEN, Triangles, scene_bounds, spawn
from .lights import DISTANT, LightSampler
from .mis import mis_weight
from .sampling import INV_PI, dot, max3, square_to_cosine_hemisphere, to_world
from .scene import MATERIAL_DIFFUSE, MATERIAL_MIRROR, Camera, Scene
from .settings import RenderSettings

# Largest sample value kept: squares up to 1e200 summed over 1e100 samples stay finite (film.py).
# Radiance is at most 1e30 (scene.MAX_RADIANCE); NaN fails the comparison and is dropped too.
MAX_SAMPLE = 1e100


@dataclass
class BatchResult:
    pixel: np.ndarray  # (N,) film pixel of each path
    sample: np.ndarray  # (N,) sample index of each path within its pixel
    radiance: np.ndarray  # (N, 3)
    alpha: np.ndarray  # (N,)
    depth: np.ndarray  # (N,) camera-space depth of the camera hit (inf on a miss)
    normal: np.ndarray  # (N, 3)
    cost: np.ndarray  # (N,) rays each path cast: what a sample of its pixel costs
    rays: dict
    rejected: int


class PreparedScene:
    """A Scene re-centred in float64 with its BVHs and light sampler, ready to trace."""

    def __init__(self, scene: Scene, settings: RenderSettings) -> None:
        self.scene = scene
        self.settings = settings
        mesh, mats = scene.mesh, scene.materials
        lo, hi = scene_bounds(
            mesh.vertices, scene.area_lights.triangles, scene.point_lights.position
        )
        # Re-centre in float64 before anything is rounded to float32 (geometry.py).
        self.recentre = 0.5 * (lo + hi)
        self.scene_radius = float(0.5 * np.linalg.norm(hi - lo))
        corners = mesh.vertices[mesh.triangles] - self.recentre
        self.tris = Triangles.from_corners(corners)
        self.material = mesh.material_ids.astype(np.int64)
        self.normals = mesh.corner_normals
        self.accel = Accel(corners, threads=1)
        self.kind = mats.kind
        self.albedo = mats.albedo
        self.emission = mats.emission
        self.has_mirror = bool((mats.kind == MATERIAL_MIRROR).any())

        area = scene.area_lights
        light_corners = area.triangles - self.recentre
        self.light_tris = Triangles.from_corners(light_corners)
        self.light_accel = Accel(light_corners, threads=1) if area.triangles.shape[0] else None

        emissive_mat = channel_positive(mats.emission)
        mesh_emitters = np.flatnonzero(emissive_mat[self.material])
        emit_corners = np.concatenate([corners[mesh_emitters], light_corners])
        emitters = Triangles.from_corners(emit_corners)
        radiance = np.concatenate([mats.emission[self.material[mesh_emitters]], area.radiance])
        two_sided = np.concatenate(
            [np.ones(mesh_emitters.size, bool), np.zeros(area.radiance.shape[0], bool)]
        )
        self.lights = LightSampler(
            emitters,
            radiance,
            two_sided,
            # Shading points live in the re-centred frame: so must the point lights.
            replace(scene.point_lights, position=scene.point_lights.position - self.recentre),
            scene.sun_lights,
            np.array(scene.world_radiance),
            self.scene_radius,
            include_area=settings.strategy != "bsdf",
            solid_angle=settings.light_sampling == "solid_angle",
        )
        # Emitter entry of each main-BVH and light-BVH triangle, for the MIS pdf lookup.
        self.entry_of_prim = np.full(self.tris.area.size, -1, np.int64)
        self.entry_of_prim[mesh_emitters] = np.arange(mesh_emitters.size)
        self.entry_of_light_prim = mesh_emitters.size + np.arange(area.radiance.shape[0])
        self.world = np.array(scene.world_radiance)
        self.has_world = bool(self.world.sum() > 0)
        self.soft_suns = np.flatnonzero(scene.sun_lights.half_angle > 0)
        self.do_nee = not self.lights.empty
        # A camera ray can meet nothing that is not black: no surface, no light it may see, a
        # black world. Every sample would be exactly 0 with alpha 0 (a camera-only scene).
        self.nothing_to_trace = (
            self.tris.area.size == 0
            and not area.camera_visible.any()
            and not self.has_world
            and not scene.sun_lights.camera_visible[self.soft_suns].any()
        )
        self.use_mis = settings.strategy == "mis"
        self.shared = False  # True for with_camera() copies

    def with_camera(self, camera: Camera) -> PreparedScene:
        """The same prepared geometry, lights and BVHs seen through another camera, so a view
        change or another resolution needs no rebuild (the viewport). Nothing here depends on
        the camera but `scene.camera`. The copy shares the BVHs and never closes them."""
        view = copy.copy(self)
        view.scene = replace(self.scene, camera=camera)
        view.shared = True
        return view

    def close(self) -> None:
        if self.shared:
            return  # a with_camera() copy: the original owns the BVHs
        self.accel.close()
        if self.light_accel is not None:
            self.light_accel.close()


def channel_positive(rgb: np.ndarray) -> np.ndarray:
    return (rgb > 0).any(axis=-1)


def _column(lo: int, hi: int | None = None) -> property:
    """A view of columns [lo, hi) (or column lo) of the packed float state, assignable."""
    cols = slice(lo, hi) if hi is not None else lo

    def get(self):
        return self.f[:, cols]

    def put(self, value):
        self.f[:, cols] = value

    return property(get, put)


class _Paths:
    """Struct of arrays of the live paths of one batch.

    The float state lives in one (N, 14) array so compaction is one row gather, not six.
    """

    o = _column(0, 3)  # ray origins
    d = _column(3, 6)  # unit ray directions
    beta = _column(6, 9)  # path throughput
    tmax = _column(9)  # ray lengths
    prev_pdf = _column(10)  # solid-angle BSDF pdf of d (unused after delta lobes)
    prev_p = _column(11, 14)  # the vertex d left from, for solid-angle light pdfs

    def __init__(self, idx, key, o, d, tmax):
        n = idx.shape[0]
        self.idx = idx  # (N,) index into the batch's output arrays
        self.key = key  # (N,) uint64 RNG keys
        self.f = np.empty((n, 14))
        self.o, self.d, self.tmax = o, d, tmax
        self.beta = 1.0
        self.prev_pdf = 0.0
        self.prev_p = 0.0
        self.prev_delta = np.ones(n, bool)  # camera rays count emission with weight 1

    def keep(self, mask: np.ndarray) -> None:
        self.f = self.f[mask]
        self.idx, self.key, self.prev_delta = self.idx[mask], self.key[mask], self.prev_delta[mask]

    @property
    def size(self) -> int:
        return self.idx.shape[0]


def trace_batch(ps: PreparedScene, pixel: np.ndarray, sample: np.ndarray) -> BatchResult:
    """Trace one path per (pixel, sample) pair; returns per-path radiance and aux data."""
    st = ps.settings
    n = pixel.shape[0]
    keys = rng.path_keys(pixel, sample, st.seed)
    u_cam = rng.uniform(keys, 0, 4)
    o, d, tmax = generate_rays(ps.scene.camera, ps.recentre, pixel, u_cam[:, :2], u_cam[:, 2:])
    paths = _Paths(np.arange(n), keys, o, d, tmax)
    out_l = np.zeros((n, 3))
    alpha = np.zeros(n)
    depth = np.full(n, np.inf)
    normal = np.zeros((n, 3))
    cost = np.ones(n)  # the camera ray
    rays = {"camera": n, "bounce": 0, "shadow": 0, "light_geometry": 0}
    beta_exp = st.mis_exponent

    last = st.max_bounces + 1  # vertex index whose emission is the last one counted
    for k in range(last + 1):
        if paths.size == 0:
            break
        if k:
            rays["bounce"] += paths.size
            cost[paths.idx] += 1.0
        prim, t, b1, b2 = ps.accel.intersect(paths.o, paths.d, paths.tmax)
        hit = prim >= 0
        if ps.light_accel is not None:
            rays["light_geometry"] += paths.size
            cost[paths.idx] += 1.0
            _add_area_light_hits(ps, paths, t, hit, out_l, beta_exp, camera_ray=k == 0)
        if k == 0:
            alpha[paths.idx] = hit.astype(np.float64)
        _add_escaped(ps, paths, ~hit, out_l, beta_exp, camera_ray=k == 0)
        paths.keep(hit)
        prim, t, b1, b2 = prim[hit], t[hit], b1[hit], b2[hit]
        if paths.size == 0:
            break
        p = ps.tris.point(prim, b1, b2)
        wo = -paths.d
        ng = ps.tris.ng[prim]
        cos_o = dot(ng, wo)
        _add_surface_emission(ps, paths, prim, t, cos_o, out_l, beta_exp)
        ng = np.where(cos_o[:, None] < 0, -ng, ng)  # face the outgoing side: surfaces are two-sided
        ns = _shading_normal(ps, prim, b1, b2, ng)
        if k == 0:
            depth[paths.idx] = _camera_depth(ps, p)
            normal[paths.idx] = ns
        if k == last:
            break
        mat = ps.material[prim]
        kind = ps.kind[mat]
        is_diffuse = kind == MATERIAL_DIFFUSE
        offset = ps.tris.offset[prim]
        dim = rng.DIMS_CAMERA + k * rng.DIMS_PER_BOUNCE
        if ps.do_nee:
            shadowed = _next_event(
                ps, paths, p, ng, ns, offset, mat, is_diffuse, dim, out_l, beta_exp
            )
            rays["shadow"] += shadowed.size
            cost[paths.idx[shadowed]] += 1.0
        alive = _sample_bsdf(ps, paths, p, wo, ng, ns, offset, mat, is_diffuse, dim)
        if st.russian_roulette and k + 1 >= st.rr_min_depth:
            alive &= _russian_roulette(paths, dim)
        paths.keep(alive)

    # Non-finite samples, and samples whose square could overflow the film's float64 sum of
    # squares, are dropped and counted (film.stats["rejected_samples"]).
    finite = (np.abs(out_l) <= MAX_SAMPLE).all(axis=1)
    rejected = int((~finite).sum())
    out_l[~finite] = 0.0
    return BatchResult(pixel, sample, out_l, alpha, depth, normal, cost, rays, rejected)


def _camera_depth(ps, p):
    """Camera-space depth of hit points p (re-centred frame) along the view axis: Blender's
    Z pass (Cycles' camera_z_depth); exact for thin-lens rays too (the lens lies in z = 0)."""
    cam = ps.scene.camera.world_from_camera
    forward = -cam[:3, 2] / np.linalg.norm(cam[:3, 2])
    return (p - (cam[:3, 3] - ps.recentre)) @ forward


def _shading_normal(ps, prim, b1, b2, ng):
    """Interpolated corner normal flipped to ng's side, or ng itself for flat meshes."""
    if ps.normals is None:
        return ng
    cn = ps.normals[prim].astype(np.float64)
    ns = (1.0 - b1 - b2)[:, None] * cn[:, 0] + b1[:, None] * cn[:, 1] + b2[:, None] * cn[:, 2]
    length = np.sqrt(dot(ns, ns))
    ns = np.where(length[:, None] > 1e-12, ns / np.maximum(length, 1e-12)[:, None], ng)
    return np.where((dot(ns, ng) < 0)[:, None], -ns, ns)


def _emission_weight(ps, paths, sel, pdf_light, beta_exp):
    """MIS weight of emission found by BSDF sampling, for the live paths `sel`."""
    if ps.settings.strategy == "bsdf":
        return np.ones(sel.size)
    if ps.settings.strategy == "nee":
        return paths.prev_delta[sel].astype(np.float64)
    w = mis_weight(paths.prev_pdf[sel], pdf_light, beta_exp)
    return np.where(paths.prev_delta[sel], 1.0, w)


def _add_surface_emission(ps, paths, prim, t, cos_o, out_l, beta_exp):
    emitting = ps.entry_of_prim[prim] >= 0
    if not emitting.any():
        return
    sel = np.flatnonzero(emitting)
    entry = ps.entry_of_prim[prim[sel]]
    le = ps.emission[ps.material[prim[sel]]]
    pdf_light = ps.lights.triangle_pdf(entry, t[sel], cos_o[sel], paths.prev_p[sel])
    w = _emission_weight(ps, paths, sel, pdf_light, beta_exp)
    out_l[paths.idx[sel]] += paths.beta[sel] * le * w[:, None]


def _add_area_light_hits(ps, paths, t_main, hit_main, out_l, beta_exp, camera_ray=False):
    """Area lights are not occluders: a ray sees one if it lies before the closest surface."""
    if camera_ray:
        origin, extra = paths.o, 0.0
    else:
        # Bounce rays look for area lights from the surface point itself, not the spawned origin:
        # the light BVH holds no surface to self-intersect, and the spawn offset (2^-19 x the
        # triangle's largest coordinate: 1.1e-5 m on a 12 m floor) put the origin above a light
        # hovering closer than that, so BSDF sampling never found it (MIS and BSDF images black
        # under a light 1e-6 m above the floor; tests/extremes/test_grazing.py).
        origin = paths.prev_p
        extra = np.sqrt(dot(paths.o - origin, paths.o - origin))
    tmax = np.where(hit_main, t_main, paths.tmax) + extra
    lprim, lt, _, _ = ps.light_accel.intersect(origin, paths.d, tmax)
    sel = np.flatnonzero(lprim >= 0)
    if sel.size == 0:
        return
    lp = lprim[sel]
    cos_l = -dot(ps.light_tris.ng[lp], paths.d[sel])
    front = cos_l > 0  # one-sided: light leaves the right-hand normal's side only
    entry = ps.entry_of_light_prim[lp]
    pdf_light = ps.lights.triangle_pdf(entry, lt[sel], cos_l, paths.prev_p[sel])
    w = _emission_weight(ps, paths, sel, pdf_light, beta_exp) * front
    if camera_ray:  # Blender lights are hidden from camera rays unless visible_camera is on
        w = w * ps.scene.area_lights.camera_visible[lp]
    le = ps.scene.area_lights.radiance[lp]
    out_l[paths.idx[sel]] += paths.beta[sel] * le * w[:, None]


def _add_escaped(ps, paths, missed, out_l, beta_exp, camera_ray=False):
    """World and soft-sun radiance for rays that leave the scene (each light its own MIS)."""
    if not missed.any() or not (ps.has_world or ps.soft_suns.size):
        return
    sel = np.flatnonzero(missed)
    d = paths.d[sel]
    le = np.zeros((sel.size, 3))
    if ps.has_world:
        pdf = np.full(sel.size, ps.lights.pmf_world * 0.25 / np.pi)
        le += ps.world * _emission_weight(ps, paths, sel, pdf, beta_exp)[:, None]
    for s in ps.soft_suns:
        if camera_ray and not ps.scene.sun_lights.camera_visible[s]:
            continue  # Blender hides the sun's disk from camera rays unless visible_camera is on
        pdf = ps.lights.sun_pdf(s, d)
        inside = (
            pdf > 0
            if ps.lights.pmf_sun[s] > 0
            else (d @ ps.lights.suns.direction[s] >= ps.lights.sun_cos_max[s])
        )
        w = _emission_weight(ps, paths, sel, pdf, beta_exp) * inside
        le += ps.lights.sun_radiance[s] * w[:, None]
    out_l[paths.idx[sel]] += paths.beta[sel] * le


def _next_event(ps, paths, p, ng, ns, offset, mat, is_diffuse, dim, out_l, beta_exp):
    """Light sampling at diffuse vertices with one batched shadow-ray query; returns the live
    paths that cast a shadow ray."""
    sel = np.flatnonzero(is_diffuse)
    if sel.size == 0:
        return sel
    u = rng.uniform(paths.key[sel], dim, 3)
    ls = ps.lights.sample(p[sel], u[:, 0], u[:, 1:3])
    cos_s = dot(ns[sel], ls.wi)
    cos_g = dot(ng[sel], ls.wi)
    # Light below the shading or geometric horizon cannot reach a reflecting surface.
    ok = ls.valid & (cos_s > 0) & (cos_g > 0)
    if not ok.any():
        return sel[:0]
    sel, cos_s = sel[ok], cos_s[ok]
    wi, pdf_light = ls.wi[ok], ls.pdf[ok]
    origin = spawn(p[sel], ng[sel], offset[sel], wi)
    # Aim from the spawned origin at the light point itself (pbrt-v4 SpawnRayTo): a ray parallel
    # to wi from the offset origin meets the emitter's plane up to offset / cos_l early, so a mesh
    # emitter (an occluder) blocked its own samples (tests/kernel/test_lambert.py, mesh cases).
    dist = ls.dist[ok]
    finite = dist < DISTANT
    to_light = np.where(finite[:, None], p[sel] + wi * dist[:, None] - origin, wi)
    length = np.sqrt(dot(to_light, to_light))
    tmax = np.where(finite, length * (1.0 - SHADOW_SHORTEN) - ls.target_offset[ok], DISTANT)
    blocked = ps.accel.occluded(origin, to_light / length[:, None], np.maximum(tmax, 0.0))
    f = ps.albedo[mat[sel]] * INV_PI
    if ps.use_mis:
        w = np.where(ls.is_delta[ok], 1.0, mis_weight(pdf_light, cos_s * INV_PI, beta_exp))
    else:
        w = np.ones(sel.size)
    contrib = paths.beta[sel] * f * ls.radiance[ok] * (cos_s * w / pdf_light)[:, None]
    contrib[blocked] = 0.0
    out_l[paths.idx[sel]] += contrib
    return sel


def _sample_bsdf(ps, paths, p, wo, ng, ns, offset, mat, is_diffuse, dim) -> np.ndarray:
    """Next direction for every live path; returns the mask of paths that continue."""
    n = paths.size
    wi = np.empty((n, 3))
    alive = np.ones(n, bool)
    u = rng.uniform(paths.key, dim + 3, 2)
    if is_diffuse.all() or not ps.has_mirror:
        wi[:] = to_world(square_to_cosine_hemisphere(u), ns)
        cos = dot(wi, ns)
        paths.prev_pdf = cos * INV_PI
        paths.prev_delta = np.zeros(n, bool)
    else:
        dsel = np.flatnonzero(is_diffuse)
        msel = np.flatnonzero(~is_diffuse)
        wi[dsel] = to_world(square_to_cosine_hemisphere(u[dsel]), ns[dsel])
        # Ideal mirror: wi = 2 (wo . ns) ns - wo (PBRT 4e eq. 9.1); a delta lobe.
        cos_m = dot(wo[msel], ns[msel])
        wi[msel] = 2.0 * cos_m[:, None] * ns[msel] - wo[msel]
        paths.prev_pdf = np.where(is_diffuse, dot(wi, ns) * INV_PI, 0.0)
        paths.prev_delta = ~is_diffuse
    # Lambertian: f cos / pdf = albedo exactly; mirror: the reflectance.
    paths.beta = paths.beta * ps.albedo[mat]
    # A direction under the geometric surface would leak through it (shading-normal artefact).
    alive &= dot(wi, ng) > 0
    alive &= max3(paths.beta) > 0
    paths.o = spawn(p, ng, offset, wi)
    paths.prev_p = p
    paths.d = wi / np.sqrt(dot(wi, wi))[:, None]
    paths.tmax = np.full(n, DISTANT)
    return alive


def _russian_roulette(paths, dim) -> np.ndarray:
    """Unbiased termination (PBRT 4e section 14.1.6): survive with q = min(1, max(beta))."""
    q = np.minimum(max3(paths.beta), 1.0)
    u = rng.uniform(paths.key, dim + 5)
    survive = u < q
    paths.beta = paths.beta / np.where(survive, q, 1.0)[:, None]
    return survive
