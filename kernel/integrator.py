"""Wavefront unidirectional path tracer with next-event estimation and MIS, laid out by stage.

A batch of work items (pixel, sample index) runs through a pool of path lanes (PBRT 4th ed.
ch. 15's wavefront design); lanes freed by finished paths are refilled with new camera paths, so
every bounce runs at near full width. Per bounce:

    intersect -> lights the ray passed (area, sphere and disk lights) -> escaped rays (world,
    suns) -> surface interaction -> surface emission -> NEE (one shadow-ray query) -> BSDF
    sampling -> Russian roulette -> compaction

The MIS estimator is Veach's one-sample-per-technique combination (thesis ch. 9, eq. 9.2, power
or balance heuristic, mis.py); delta lobes and delta lights take weight 1. Bounce counting
follows Cycles (settings.py). Each stage draws its numbers from the sampler's named sets
(sampler.py), keyed by (pixel, sample, depth), so images do not depend on batching.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import bsdf as bsdf_layer
from . import sampler as samples
from . import state as rows
from .camera import camera_depth
from .geometry import SHADOW_SHORTEN, spawn
from .lights import DISTANT
from .mis import mis_weight
from .prepare import PreparedScene
from .sampler import unit_f32, unit_f64
from .state import PREV_DELTA, PathState, SurfaceInteraction
from .vec import F32, dot, gather, max3, normalize

# Largest sample value kept: squares up to 1e200 summed over 1e100 samples stay finite (film.py).
# Radiance is at most 1e30 (scene.MAX_RADIANCE); NaN fails the comparison and is dropped too.
MAX_SAMPLE = 1e100
# Lanes in flight: 16-32k keep a bounce's arrays in L2 (128k fell out of it: 1.3x slower; 8k
# paid per-call overhead). Freed lanes are refilled once fewer than REFILL of them are live.
LANES = 1 << 15
REFILL = 0.5


@dataclass
class BatchResult:
    pixel: np.ndarray  # (N,) film pixel of each sample
    sample: np.ndarray  # (N,) sample index of each sample within its pixel
    radiance: np.ndarray  # (N, 3) float64
    alpha: np.ndarray  # (N,)
    depth: np.ndarray  # (N,) camera-space depth of the camera hit (inf on a miss)
    normal: np.ndarray  # (N, 3)
    cost: np.ndarray  # (N,) rays each path cast: what a sample of its pixel costs
    rays: dict
    rejected: int


class Outputs:
    """Per-work-item results of a batch, written as paths finish or pass vertices."""

    def __init__(self, n: int) -> None:
        self.radiance = np.zeros((3, n))
        self.alpha = np.zeros(n)
        self.depth = np.full(n, np.inf)
        self.normal = np.zeros((3, n), F32)
        self.cost = np.zeros(n)
        self.rays = {"camera": 0, "bounce": 0, "shadow": 0, "light_geometry": 0}

    def add(self, item: np.ndarray, contribution: np.ndarray) -> None:
        """Add (3, N) float64 radiance to items (distinct within one call: one lane each)."""
        self.radiance[:, item] += contribution

    def count(self, kind: str, item: np.ndarray) -> None:
        self.rays[kind] += item.shape[0]
        self.cost[item] += 1.0


def trace_batch(ps: PreparedScene, pixel: np.ndarray, sample: np.ndarray) -> BatchResult:
    """Trace one path per (pixel, sample) pair; returns per-path radiance and aux data."""
    n = pixel.shape[0]
    out = Outputs(n)
    paths = PathState(min(n, LANES))
    seeds = ps.sampler.pixel_seeds(ps.scene.camera.frame_pixel(pixel))
    rev = ps.sampler.reversed_samples(sample)
    started = 0
    while True:
        if started < n and paths.size <= REFILL * paths.capacity:
            started = start_paths(ps, paths, pixel, seeds, rev, started, out)
        if paths.size == 0:
            break
        bounce(ps, paths, out)
    radiance = out.radiance.T * ps.radiance_scale
    # Non-finite samples, and samples whose square could overflow the film's float64 sum of
    # squares, are dropped and counted (film.stats["rejected_samples"]).
    finite = (np.abs(radiance) <= MAX_SAMPLE).all(axis=1)
    rejected = int((~finite).sum())
    radiance[~finite] = 0.0
    normal = out.normal.T.astype(np.float64)
    return BatchResult(
        pixel, sample, radiance, out.alpha, out.depth, normal, out.cost, out.rays, rejected
    )


def start_paths(ps, paths: PathState, pixel, seeds, rev, started: int, out: Outputs) -> int:
    """Fill the free lanes with camera rays of the next work items; returns items started."""
    k = min(paths.free(), pixel.shape[0] - started)
    items = np.arange(started, started + k)
    lanes = slice(paths.size, paths.size + k)
    u = ps.sampler.draw(seeds[items], rev[items], samples.SET_CAMERA, 4 if ps.has_lens else 2)
    o, d, tmax = ps.camera_rays(pixel[items], u[samples.CAMERA_FILTER],
                                u[samples.CAMERA_LENS] if ps.has_lens else None)  # fmt: skip
    f, i = paths.f, paths.i
    f[rows.ORIGIN, lanes], f[rows.DIRECTION, lanes], f[rows.TMAX, lanes] = o, d, tmax
    f[rows.PREV_P, lanes], f[rows.PREV_PDF, lanes] = 0, 0
    i[rows.ITEM, lanes], i[rows.DEPTH, lanes], i[rows.FLAGS, lanes] = items, 0, PREV_DELTA
    i[rows.SEED, lanes], i[rows.REV_SAMPLE, lanes] = seeds[items], rev[items]
    paths.beta[:, lanes] = 1.0
    paths.size += k
    out.count("camera", items)
    return started + k


def bounce(ps: PreparedScene, paths: PathState, out: Outputs) -> None:
    """Advance every live path by one vertex, then keep the survivors."""
    item, depth = paths.item, paths.depth
    bounced = depth > 0
    if bounced.any():
        out.count("bounce", item[bounced])
    prim, t, b1, b2 = ps.accel.intersect(paths.o, paths.d, paths.tmax)
    hit = prim >= 0
    camera = ~bounced
    if camera.any():
        out.alpha[item[camera]] = hit[camera]
    add_light_hits(ps, paths, np.where(hit, t, paths.tmax), out)
    add_escaped(ps, paths, np.flatnonzero(~hit), out)
    si = surface_interaction(ps, paths, np.flatnonzero(hit), prim, b1, b2)
    record_first_hit(ps, paths, si, out)
    add_surface_emission(ps, paths, si, prim, t, out)
    # Vertices past the bounce limit only collect emission (Cycles counts bounces the same way).
    si = subset(si, paths.depth[si.lane] < ps.settings.max_bounces + 1)
    if ps.do_nee:
        next_event(ps, paths, si, out)
    survivors = sample_bsdf(ps, paths, si)
    paths.keep(russian_roulette(ps, paths, survivors))


def add_light_hits(ps: PreparedScene, paths: PathState, t_surface, out: Outputs) -> None:
    """Lights a ray passes before the surface it hits: Blender's area lights (a BVH of their
    triangles, one-sided) and point/spot lights of radius > 0 (spheres and disks). They do not
    stop the ray, as in Cycles."""
    camera = paths.depth == 0
    if ps.light_accel is not None:
        _area_light_hits(ps, paths, t_surface, camera, out)
    if ps.areal_points.size:
        for is_camera in (True, False):
            lanes = np.flatnonzero(camera == is_camera)
            if lanes.size == 0:
                continue
            o, d = paths.o[:, lanes], paths.d[:, lanes]
            hit, k, le, pdf = ps.lights.points.intersect(o, d, t_surface[lanes], is_camera)
            lanes = lanes[hit]
            w = emission_weight(ps, paths, lanes, pdf)
            out.add(paths.item[lanes], paths.throughput[:, lanes] * le * w)


def _area_light_hits(ps, paths, t_surface, camera, out) -> None:
    # Bounce rays look for area lights from the surface point itself, not the spawned origin:
    # the light BVH holds no surface to self-intersect, and the spawn offset put the origin
    # above a light hovering closer than it (BSDF sampling never found a light 1e-6 m over a
    # 12 m floor).
    origin = np.where(camera, paths.o, paths.prev_p)
    to_o = paths.o - paths.prev_p
    with np.errstate(over="ignore"):  # a camera beyond float32 range: its rays miss anyway
        lengthen = np.where(camera, 0, np.sqrt(dot(to_o, to_o)))
    out.count("light_geometry", paths.item)
    lprim, lt, _, _ = ps.light_accel.intersect(origin, paths.d, t_surface + lengthen)
    lanes = np.flatnonzero(lprim >= 0)
    if lanes.size == 0:
        return
    lp = lprim[lanes]
    cos_l = -dot(gather(ps.light_tris.ng, lp), paths.d[:, lanes])
    entry = ps.entry_of_light_prim[lp]
    pdf = ps.lights.triangles.pdf(entry, paths.prev_p[:, lanes], lt[lanes], cos_l)
    # One-sided: light leaves the right-hand normal's side only. Blender lights are hidden from
    # camera rays unless visible_camera is on.
    visible = (cos_l > 0) & (~camera[lanes] | ps.light_camera_visible[lp])
    w = emission_weight(ps, paths, lanes, pdf) * visible
    le = gather(ps.light_radiance, lp)
    out.add(paths.item[lanes], paths.throughput[:, lanes] * le * w)


def add_escaped(ps: PreparedScene, paths: PathState, lanes: np.ndarray, out: Outputs) -> None:
    """World and soft-sun radiance for rays that leave the scene (each light its own MIS)."""
    if lanes.size == 0 or not (ps.world.present or ps.soft_suns.size):
        return
    d = paths.d[:, lanes]
    le = np.zeros((3, lanes.size))
    if ps.world.present:
        pdf = np.full(lanes.size, F32(ps.world.pdf()))
        le += ps.world.radiance * emission_weight(ps, paths, lanes, pdf)
    camera = paths.depth[lanes] == 0
    suns = ps.lights.suns
    for s in ps.soft_suns:
        inside, pdf = suns.escaped(s, d)
        # NEE never samples a sun it gives pmf 0 (BSDF-only): then only BSDF rays find it.
        w = emission_weight(ps, paths, lanes, pdf) * inside
        # Blender hides the sun's disk from camera rays unless visible_camera is on.
        w = w * (~camera | suns.camera_visible[s])
        le += suns.emission[:, s : s + 1] * w
    out.add(paths.item[lanes], paths.throughput[:, lanes] * le)


def emission_weight(ps: PreparedScene, paths: PathState, lanes, pdf_light) -> np.ndarray:
    """MIS weight of emission found by BSDF sampling, for the live paths `lanes`: 1 after the
    camera or a delta lobe, whose directions no light sample can produce."""
    strategy = ps.settings.strategy
    delta = paths.prev_delta[lanes]
    if strategy == "bsdf":
        return np.ones(delta.shape[0], F32)
    if strategy == "nee":
        return delta.astype(F32)
    w = mis_weight(paths.prev_pdf[lanes], np.asarray(pdf_light, F32), ps.mis_power)
    return np.where(delta, F32(1), w)


def surface_interaction(ps: PreparedScene, paths: PathState, lanes, prim, b1, b2):
    """The SurfaceInteraction of the lanes that hit a surface."""
    prim, b1, b2 = prim[lanes], b1[lanes], b2[lanes]
    tris = ps.tris
    p = tris.point(prim, b1, b2)
    wo = -paths.d[:, lanes]
    ng = gather(tris.ng, prim)
    ng = np.where(dot(ng, wo) < 0, -ng, ng)  # face the outgoing side: surfaces are two-sided
    ns = ng if ps.normals is None else _shading_normal(ps, prim, b1, b2, ng)
    mat = ps.material.take(prim)
    return SurfaceInteraction(
        lanes, p, ng, ns, wo, tris.offset.take(prim), mat, ps.kind.take(mat),
        gather(ps.albedo, mat), prim,
    )  # fmt: skip


def _shading_normal(ps, prim, b1, b2, ng):
    """Interpolated corner normal flipped to ng's side, or ng itself where it degenerates."""
    cn = gather(ps.normals, prim)
    b0 = 1 - b1 - b2
    ns, length = normalize(b0 * cn[0:3] + b1 * cn[3:6] + b2 * cn[6:9])
    ns = np.where(length > 1e-12, ns, ng)
    return np.where(dot(ns, ng) < 0, -ns, ns)


def subset(si: SurfaceInteraction, keep: np.ndarray) -> SurfaceInteraction:
    """The interactions where `keep` (a bool mask) holds; si itself when it holds everywhere."""
    if keep.all():
        return si
    sel = np.flatnonzero(keep)
    return SurfaceInteraction(
        si.lane[sel], si.p[:, sel], si.ng[:, sel], si.ns[:, sel], si.wo[:, sel],
        si.offset[sel], si.mat[sel], si.kind[sel], si.albedo[:, sel], si.prim[sel],
    )  # fmt: skip


def record_first_hit(ps: PreparedScene, paths: PathState, si, out: Outputs) -> None:
    """Depth and normal passes at the camera ray's hit."""
    first = np.flatnonzero(paths.depth[si.lane] == 0)
    if first.size == 0:
        return
    item = paths.item[si.lane[first]]
    out.depth[item] = camera_depth(ps.scene.camera, ps.frame, si.p[:, first])
    out.normal[:, item] = si.ns[:, first]


def add_surface_emission(ps: PreparedScene, paths: PathState, si, prim, t, out) -> None:
    """Emission of mesh emitters a ray hits (two-sided), MIS-weighted against NEE."""
    if not ps.has_mesh_emitters or si.size == 0:
        return
    entry = ps.entry_of_prim.take(si.prim)
    sel = np.flatnonzero(entry >= 0)
    if sel.size == 0:
        return
    lanes = si.lane[sel]
    cos_o = dot(si.ng[:, sel], si.wo[:, sel])
    pdf = ps.lights.triangles.pdf(entry[sel], paths.prev_p[:, lanes], t[lanes], cos_o)
    w = emission_weight(ps, paths, lanes, pdf)
    le = gather(ps.emission, si.mat[sel])
    out.add(paths.item[lanes], paths.throughput[:, lanes] * le * w)


def next_event(ps: PreparedScene, paths: PathState, si, out: Outputs) -> None:
    """Light sampling at every vertex whose BSDF is not a delta, with one shadow-ray query."""
    if si.size == 0:
        return
    depth = paths.depth[si.lane]
    lights = ps.lights
    bits = ps.sampler.draw_bits(
        paths.seed[si.lane], paths.rev_sample[si.lane],
        samples.bounce_set(depth, samples.LIGHT), 2 if lights.single_entry else 3,
    )  # fmt: skip
    pick = None if lights.single_entry else unit_f64(bits[samples.LIGHT_PICK])
    ls = lights.sample(si.p, unit_f32(bits[samples.LIGHT_POINT]), pick)
    f = np.zeros((3, si.size))
    pdf_bsdf = np.zeros(si.size, F32)
    for bsdf, sel in bsdf_layer.by_kind(ps.kinds_present, si):
        if not bsdf.is_delta:
            f[:, sel] = bsdf.eval(si, sel, ls.wi[:, sel])
            pdf_bsdf[sel] = bsdf.pdf(si, sel, ls.wi[:, sel])
    ok = np.flatnonzero(ls.valid & (f.max(axis=0) > 0))
    if ok.size == 0:
        return
    unblocked = _shadow_rays(ps, si, ls, ok, paths.item[si.lane[ok]], out)
    ok = ok[unblocked]
    w = np.ones(ok.size, F32)
    if ps.settings.strategy == "mis":
        w = np.where(ls.is_delta[ok], F32(1), mis_weight(ls.pdf[ok], pdf_bsdf[ok], ps.mis_power))
    lanes = si.lane[ok]
    contribution = paths.throughput[:, lanes] * f[:, ok] * ls.le[:, ok] * (w / ls.pdf[ok])
    out.add(paths.item[lanes], contribution)


def _shadow_rays(ps, si, ls, ok, item, out) -> np.ndarray:
    """(len(ok),) bool: which light samples `ok` are unblocked."""
    p, ng, wi = si.p[:, ok], si.ng[:, ok], ls.wi[:, ok]
    origin = spawn(p, ng, si.offset[ok], wi)
    # Aim from the spawned origin at the light point itself (pbrt-v4 SpawnRayTo): a ray parallel
    # to wi from the offset origin meets the emitter's plane up to offset / cos_l early, so a
    # mesh emitter (an occluder) blocked its own samples.
    dist = ls.dist[ok]
    finite = dist < DISTANT
    to_light = np.where(finite, p + wi * dist - origin, wi)
    direction, length = normalize(to_light)
    tmax = np.where(finite, length * (1 - SHADOW_SHORTEN) - ls.target_offset[ok], DISTANT)
    out.count("shadow", item)
    return ~ps.accel.occluded(origin, direction, np.maximum(tmax, 0))


def sample_bsdf(ps: PreparedScene, paths: PathState, si) -> np.ndarray:
    """Next direction of every interaction through its BSDF; returns the lanes that go on."""
    if si.size == 0:
        return si.lane
    lanes = si.lane
    depth = paths.depth[lanes]
    u = ps.sampler.draw(
        paths.seed[lanes], paths.rev_sample[lanes], samples.bounce_set(depth, samples.BSDF), 2
    )
    wi = np.empty((3, si.size), F32)
    weight = np.empty((3, si.size))
    pdf = np.empty(si.size, F32)
    delta = np.zeros(si.size, bool)
    for bsdf, sel in bsdf_layer.by_kind(ps.kinds_present, si):
        s = bsdf.sample(si, sel, u[:, sel])
        wi[:, sel], weight[:, sel], pdf[sel], delta[sel] = s.wi, s.weight, s.pdf, s.is_delta
    wi, _ = normalize(wi)
    f = paths.f
    f[rows.ORIGIN, lanes] = spawn(si.p, si.ng, si.offset, wi)
    f[rows.DIRECTION, lanes] = wi
    f[rows.TMAX, lanes] = DISTANT
    f[rows.PREV_P, lanes] = si.p
    f[rows.PREV_PDF, lanes] = pdf
    paths.i[rows.DEPTH, lanes] = depth + 1
    paths.i[rows.FLAGS, lanes] = np.where(delta, PREV_DELTA, 0)
    paths.beta[:, lanes] *= weight
    return lanes[max3(paths.beta[:, lanes]) > 0]


def russian_roulette(ps: PreparedScene, paths: PathState, lanes: np.ndarray) -> np.ndarray:
    """Unbiased termination past rr_min_depth reflections (PBRT 4e section 14.1.6): survive with
    q = min(1, max(beta)) (PBRT) or min(1, sqrt(max(beta))) (Cycles, path_state.h), and divide
    the survivors' throughput by q. Returns the lanes that go on, ascending."""
    st = ps.settings
    if not st.russian_roulette or lanes.size == 0:
        return lanes
    depth = paths.depth[lanes]  # already the next vertex's
    judged = depth >= st.rr_min_depth
    if not judged.any():
        return lanes
    lanes_j = lanes[judged]
    beta = max3(paths.beta[:, lanes_j])
    q = np.minimum(np.sqrt(beta) if st.rr_rule == "cycles" else beta, 1.0)
    u = ps.sampler.draw(
        paths.seed[lanes_j], paths.rev_sample[lanes_j],
        samples.bounce_set(depth[judged] - 1, samples.ROULETTE), 1,
    )[0]  # fmt: skip
    survive = u < q
    paths.beta[:, lanes_j] /= np.where(survive, q, 1.0)
    keep = np.ones(lanes.size, bool)
    keep[np.flatnonzero(judged)] = survive
    return lanes[keep]
