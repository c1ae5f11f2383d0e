"""Wavefront unidirectional path tracer with next-event estimation and MIS, laid out by stage.

A batch of work items (pixel, sample index) runs through a pool of path lanes (PBRT 4th ed.
ch. 15's wavefront design); lanes freed by finished paths are refilled with new camera paths, so
every bounce runs at near full width. Per bounce:

    intersect -> lights the ray passed (area, sphere and disk lights) -> escaped rays (world,
    suns) -> which paths go on (bounce limits, Russian roulette) -> surface interaction ->
    surface emission -> NEE (one shadow-ray query) -> BSDF sampling

The MIS estimator is Veach's one-sample-per-technique combination (thesis ch. 9, eq. 9.2, power
or balance heuristic, mis.py); delta lobes and delta lights take weight 1. Bounce counting
follows Cycles (settings.py). Each stage draws its numbers from the sampler's named sets
(sampler.py), keyed by (pixel, sample, depth), so images do not depend on batching.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from . import bsdf as bsdf_layer
from . import sampler as samples
from . import surface
from .camera import camera_depth
from .denoising import Features
from .geometry import SHADOW_SHORTEN, spawn
from .lights import DISTANT, solid_angle_ok
from .mis import mis_weight
from .prepare import PreparedScene
from .sampler import unit_f32
from .state import BOUNCE, THROUGH, PathState, SurfaceInteraction, count_of
from .vec import (
    ALL,
    F32,
    choose,
    dot,
    gather,
    max3,
    normalize,
    scatter,
    scatter_add,
    select,
    spread,
)

# Largest sample value kept: squares up to 1e200 summed over 1e100 samples stay finite (film.py).
# Radiance is at most 1e30 (scene.MAX_RADIANCE); NaN fails the comparison and is dropped too.
MAX_SAMPLE = 1e100
# Lanes in flight: 16-32k keep a bounce's arrays in L2 (128k fell out of it: 1.3x slower; 8k
# paid per-call overhead). Freed lanes are refilled once fewer than REFILL of them are live:
# at 0.75 against 0.5 a pair of 65536-path batches took 0.97-0.98x the time on the ceiling-light
# Cornell box (fuller bounces for a few more refills), the same on the others (A/B, 50-60 reps).
LANES = 1 << 15
REFILL = 0.75


@dataclass
class BatchResult:
    pixel: np.ndarray  # (N,) film pixel of each sample
    sample: np.ndarray  # (N,) sample index of each sample within its pixel
    radiance: np.ndarray  # (N, 3) float64
    alpha: np.ndarray  # (N,)
    depth: np.ndarray | None  # (N,) camera-space depth of the camera hit (inf on a miss)
    normal: np.ndarray | None  # (N, 3) shading normal there (None: not asked for)
    cost: np.ndarray  # (N,) rays each path cast: what a sample of its pixel costs
    rays: dict
    rejected: int
    holdout: np.ndarray | None = None  # (N,) alpha taken by holdouts (None: the scene has none)
    albedo: np.ndarray | None = None  # (N, 3) Denoising Albedo, when asked for (denoising.py)
    feature_normal: np.ndarray | None = None  # (N, 3) Denoising Normal, camera space


RAY_KINDS = ("camera", "bounce", "shadow", "light_geometry")


class Outputs:
    """Per-work-item results of a batch, written as paths pass vertices or finish.

    cost (rays each item cast) is kept only when asked for (adaptive sampling weighs pixels by
    it), and so are the depth and normal of the camera's hit and the denoising features; the
    ray counts per kind always."""

    def __init__(
        self,
        n: int,
        track_cost: bool,
        clamp: tuple[float, float] = (0.0, 0.0),
        holdout: bool = False,
        features: Features | None = None,
        depth: bool = True,
        normal: bool = True,
        bounds: tuple[int, ...] = (),
    ) -> None:
        """bounds: the first item of each batch after the first when the items are several
        batches' (trace_batches): rays are then counted per batch."""
        self.radiance = np.zeros((3, n))
        # Cycles' Clamp Direct / Indirect (film_clamp_light): a contribution whose R + G + B
        # exceeds 3 x the limit is scaled down to it; direct = found at the camera's vertex
        # (bounce 0), indirect = the rest. Limits in kernel units; 0 = off.
        self.clamp = tuple(3.0 * c if c > 0 else np.inf for c in clamp)
        # 1 minus what camera paths see through: escapes (weighted by the throughput straight
        # passes leave) and holdouts; `holdout` keeps the latter apart (the engine's
        # transparent film removes the world from escapes only).
        self.alpha = np.ones(n)
        self.holdout = np.zeros(n) if holdout else None
        self.depth = np.full(n, np.inf) if depth else None
        self.normal = np.zeros((3, n), F32) if normal else None
        self.cost = np.zeros(n) if track_cost else None
        self.features = features
        self.bounds = bounds
        self.rays = [dict.fromkeys(RAY_KINDS, 0) for _ in range(len(bounds) + 1)]

    def add(self, item: np.ndarray, contribution: np.ndarray, bounce: np.ndarray) -> None:
        """Add (3, N) float64 radiance found after `bounce` scatters (Cycles' bounce: straight
        passes not counted) to items (distinct within one call: one lane each)."""
        if self.clamp != (np.inf, np.inf):
            limit = np.where(bounce == 0, *self.clamp)
            total = np.abs(contribution).sum(axis=0)
            contribution = contribution * np.minimum(1.0, limit / np.maximum(total, 1e-300))
        scatter_add(self.radiance, item, contribution)

    def count(self, kind: str, item: np.ndarray, where: np.ndarray | None = None) -> None:
        """One ray of `kind` for each of the items (the ones `where` is True for, if given).
        The mask indexes only when the rays per item are kept: indexing by a mask that changes
        from lane to lane costs 4.5 ns an element, counting it 0.04 (numpy 2.5)."""
        if where is not None:
            self._count_rays(kind, item, where, int(np.count_nonzero(where)))
            if self.cost is not None:
                self.cost[item[np.flatnonzero(where)]] += 1.0
            return
        self._count_rays(kind, item, None, item.shape[0])
        if self.cost is not None:
            self.cost[item] += 1.0

    def _count_rays(self, kind: str, item, where, total: int) -> None:
        """Add `total` rays of `kind` to the batches of their items (the items of batch k are
        those from bounds[k - 1] on and before bounds[k]). Lanes hold their paths in item
        order (state.py), so each batch's lanes are one slice, found by bisection."""
        if not self.bounds:
            self.rays[0][kind] += total
            return
        edges = [0, *np.searchsorted(item, self.bounds).tolist(), item.shape[0]]
        for k, rays in enumerate(self.rays):
            lo, hi = edges[k], edges[k + 1]
            rays[kind] += hi - lo if where is None else int(np.count_nonzero(where[lo:hi]))


def bounce_of(state, lanes) -> np.ndarray:
    """(N,) Cycles' bounce count of lanes of a PathState or SurfaceInteraction."""
    return count_of(select(state.counts, lanes), BOUNCE)


def trace_batch(
    ps: PreparedScene,
    pixel: np.ndarray,
    sample: np.ndarray,
    track_cost: bool = False,
    features: bool = False,
    depth: bool = True,
    normal: bool = True,
) -> BatchResult:
    """Trace one path per (pixel, sample) pair; returns per-path radiance and alpha, and what
    is asked for: rays per path (track_cost), the camera hit's depth and normal, the denoising
    albedo and normal (features)."""
    return trace_batches(ps, [(pixel, sample)], track_cost, features, depth, normal)[0]


def trace_batches(
    ps: PreparedScene,
    batches: list[tuple[np.ndarray, np.ndarray]],
    track_cost: bool = False,
    features: bool = False,
    depth: bool = True,
    normal: bool = True,
) -> list[BatchResult]:
    """trace_batch for several (pixel, sample) batches in one wavefront: the last paths of one
    batch go on beside the first of the next instead of through bounces of a few lanes each
    (with every bounce limit at 64, a batch of 65536 paths on the Cornell box took 22 bounces,
    half of them under 4000 lanes, each costing most of a full one's fixed ~0.7 ms). Each
    batch's result is bit for bit what trace_batch gives it alone: a path's numbers depend on
    its pixel and sample only."""
    sizes = [p.shape[0] for p, _ in batches]
    pixel = np.concatenate([p for p, _ in batches]) if len(batches) > 1 else batches[0][0]
    sample = np.concatenate([s for _, s in batches]) if len(batches) > 1 else batches[0][1]
    n = pixel.shape[0]
    st = ps.settings
    clamp = (st.clamp_direct / ps.radiance_scale, st.clamp_indirect / ps.radiance_scale)
    camera_from_world = np.linalg.inv(ps.scene.camera.world_from_camera[:3, :3])
    features_state = Features(n, camera_from_world) if features else None
    bounds = tuple(int(b) for b in np.cumsum(sizes)[:-1])
    out = Outputs(n, track_cost, clamp, ps.has_holdout, features_state, depth, normal, bounds)
    lanes = min(n, LANES)
    seeds = ps.sampler.pixel_seeds(ps.scene.camera.frame_pixel(pixel))
    rev = ps.sampler.reversed_samples(sample)
    paths, started = PathState.empty(), 0
    while True:
        if started < n and paths.size <= REFILL * lanes:
            k = min(lanes - paths.size, n - started)
            paths = paths.concat(camera_paths(ps, pixel, seeds, rev, started, k, out))
            started += k
        if paths.size == 0:
            break
        paths = bounce(ps, paths, out)
    return _results(ps, out, pixel, sample, (0, *bounds, n))


def _results(ps: PreparedScene, out: Outputs, pixel, sample, edges) -> list[BatchResult]:
    """The BatchResult of each batch [edges[k], edges[k + 1]) of the items."""
    radiance = out.radiance  # scaled in place: the outputs are this call's own
    if ps.radiance_scale != 1:
        radiance *= ps.radiance_scale
    # Non-finite samples, and samples whose square could overflow the film's float64 sum of
    # squares, are dropped and counted (film.stats["rejected_samples"]). Lanes are tested only
    # when the whole batch's extremes are not in range (NaN fails the comparison too).
    finite = None
    in_range = radiance.max(initial=0) <= MAX_SAMPLE and -radiance.min(initial=0) <= MAX_SAMPLE
    if not in_range:
        size = np.abs(radiance)
        finite = (size[0] <= MAX_SAMPLE) & (size[1] <= MAX_SAMPLE) & (size[2] <= MAX_SAMPLE)
        radiance[:, ~finite] = 0.0
    f = out.features

    def part(a, lo, hi):
        return None if a is None else a[..., lo:hi]

    def rows(a, lo, hi):  # (3, N) outputs as (N, 3)
        return None if a is None else a[:, lo:hi].T

    results = []
    for k, (lo, hi) in enumerate(pairwise(edges)):
        results.append(BatchResult(
            pixel[lo:hi], sample[lo:hi], rows(radiance, lo, hi), out.alpha[lo:hi],
            part(out.depth, lo, hi), rows(out.normal, lo, hi), part(out.cost, lo, hi),
            out.rays[k], 0 if finite is None else int(hi - lo - np.count_nonzero(finite[lo:hi])),
            part(out.holdout, lo, hi), rows(f.albedo if f else None, lo, hi),
            rows(f.normal if f else None, lo, hi),
        ))  # fmt: skip
    return results


def camera_paths(ps, pixel, seeds, rev, start: int, k: int, out: Outputs) -> PathState:
    """New paths for work items [start, start + k): their camera rays."""
    items = np.arange(start, start + k)
    seed, rv = seeds[start : start + k], rev[start : start + k]
    u = ps.sampler.draw(seed, rv, samples.SET_CAMERA, 4 if ps.has_lens else 2)
    o, d, tmax = ps.camera_rays(pixel[start : start + k], u[samples.CAMERA_FILTER],
                                u[samples.CAMERA_LENS] if ps.has_lens else None)  # fmt: skip
    out.count("camera", items)
    z = np.zeros
    return PathState(
        o, d, tmax, z((3, k), F32), z(k, F32), np.ones(k, bool), np.ones((3, k)), items,
        z(k, np.int64), seed, rv, z(k, np.int64),
    )  # fmt: skip


def bounce(ps: PreparedScene, paths: PathState, out: Outputs) -> PathState:
    """Advance every live path by one vertex; returns the paths that go on."""
    bounced = paths.depth > 0
    out.count("bounce", paths.item, bounced)
    prim, t, b1, b2 = ps.accel.intersect(paths.o, paths.d, paths.tmax)
    hit = prim >= 0
    travelled = surface.travelled(paths) if ps.has_transparency else None
    if ps.light_accel is not None or ps.areal_points.size:
        add_light_hits(ps, paths, choose(hit, t, paths.tmax), out, travelled)
    missed = np.flatnonzero(~hit)
    add_escaped(ps, paths, missed, out)
    # Which vertices go on is decided from the path data and the hit's material alone, so the
    # interaction is gathered once, for those that go on (and, apart, for the ending ones that
    # emission, the passes or holdouts read), and nothing is compacted after it.
    lanes = np.flatnonzero(hit)
    fate = vertex_fate(ps, paths, lanes, prim)
    going = lanes if fate.go is None else lanes.take(fate.go)
    si = surface_interaction(ps, paths, going, prim, t, b1, b2)
    ending = None if fate.go is None else _ending(ps, paths, out, lanes.take(fate.end), prim)
    found = [si]
    if ending is not None:
        # Only emission reads them unless the passes or holdouts do: no shading data then.
        full = ps.has_holdout or out.depth is not None or out.normal is not None
        found.append(surface_interaction(ps, paths, ending, prim, t, b1, b2, shading=full))
    for s in found:
        record_first_hit(ps, s, out)
        if s is not si or ps.emitters_go_on:  # else no emitter is among the paths that go on
            add_surface_emission(ps, paths, s, out, travelled)
        surface.add_holdouts(ps, s, out)
    fate.divide_survivors(si)
    shading = surface.shading_of(ps, si)
    if out.features is not None:
        out.features.record(ps.kinds_present, si, shading)
    if ps.do_nee:
        next_event(ps, si, out, shading, fate.pass_only)
    return sample_bsdf(ps, paths, si, shading, fate.pass_only)


def _ending(ps: PreparedScene, paths: PathState, out: Outputs, lanes, prim):
    """The lanes among those whose path ends at this vertex that a stage still reads: hits
    on emitters, the camera's hits when the depth or normal pass is kept, any with holdouts
    in the scene (None: none)."""
    if ps.has_holdout:
        return lanes if lanes.size else None
    read = np.zeros(lanes.size, bool)
    if ps.has_mesh_emitters:
        read |= gather(ps.entry_of_prim, gather(prim, lanes)) >= 0
    if out.depth is not None or out.normal is not None:
        read |= gather(paths.depth, lanes) == 0
    kept = lanes[read]
    return kept if kept.size else None


def add_light_hits(ps: PreparedScene, paths: PathState, t_surface, out: Outputs,
                   travelled=None) -> None:  # fmt: skip
    """Lights a ray passes before the surface it hits: Blender's area lights (a BVH of their
    triangles, one-sided) and point/spot lights of radius > 0 (spheres and disks). They do not
    stop the ray, as in Cycles. `travelled`: how far rays continuing straight passes are from
    the vertex whose MIS state they carry (surface.travelled; None: no transparency)."""
    camera = surface.is_camera_path(paths.counts)
    if ps.light_accel is not None:
        _area_light_hits(ps, paths, t_surface, camera, out, travelled)
    if ps.areal_points.size:
        for is_camera in (True, False):
            lanes = np.flatnonzero(camera == is_camera)
            if lanes.size == 0:
                continue
            o, d = gather(paths.o, lanes), gather(paths.d, lanes)
            tmax = t_surface[lanes]
            if travelled is None or is_camera:
                hit, k, le, pdf = ps.lights.points.intersect(o, d, tmax, is_camera)
            else:
                hit, k, le, pdf = ps.lights.points.intersect(
                    o, d, tmax, is_camera, gather(paths.prev_p, lanes), travelled[lanes]
                )
            lanes = lanes[hit]
            w = emission_weight(ps, paths.prev_pdf[lanes], paths.prev_delta[lanes], pdf)
            out.add(paths.item[lanes], gather(paths.beta, lanes) * le * w, bounce_of(paths, lanes))


def _area_light_hits(ps, paths, t_surface, camera, out, travelled) -> None:
    # Bounce rays look for area lights from the surface point itself, not the spawned origin:
    # the light BVH holds no surface to self-intersect, and the spawn offset put the origin
    # above a light hovering closer than it (BSDF sampling never found a light 1e-6 m over a
    # 12 m floor). Rays continuing straight passes start at the pass: lights before it were
    # found by the ray before.
    from_origin = camera if travelled is None else camera | ((paths.counts & THROUGH) != 0)
    origin = np.where(from_origin, paths.o, paths.prev_p)
    to_o = paths.o - paths.prev_p
    with np.errstate(over="ignore"):  # a camera beyond float32 range: its rays miss anyway
        lengthen = np.where(from_origin, 0, np.sqrt(dot(to_o, to_o)))
    out.count("light_geometry", paths.item)
    lprim, lt, _, _ = ps.light_accel.intersect(origin, paths.d, t_surface + lengthen)
    lanes = np.flatnonzero(lprim >= 0)
    if lanes.size == 0:
        return
    lp = lprim[lanes]
    cos_l = -dot(gather(ps.light_tris.ng, lp), gather(paths.d, lanes))
    entry = ps.entry_of_light_prim[lp]
    dist = lt[lanes] if travelled is None else lt[lanes] + travelled[lanes]
    ok = solid_angle_ok(bounce_of(paths, lanes) - 1)  # the vertex the ray left
    pdf = ps.lights.surface_pdf(entry, gather(paths.prev_p, lanes), dist, cos_l, ok)
    # One-sided: light leaves the right-hand normal's side only. Blender lights are hidden from
    # camera rays unless visible_camera is on.
    visible = (cos_l > 0) & (~camera[lanes] | ps.light_camera_visible[lp])
    w = emission_weight(ps, paths.prev_pdf[lanes], paths.prev_delta[lanes], pdf) * visible
    le = gather(ps.light_radiance, lp)
    out.add(paths.item[lanes], gather(paths.beta, lanes) * le * w, bounce_of(paths, lanes))


def add_escaped(ps: PreparedScene, paths: PathState, lanes: np.ndarray, out: Outputs) -> None:
    """World, environment and soft-sun radiance for rays that leave the scene (each light its
    own MIS); camera paths that escape leave the pixel's alpha by their throughput (1 for a
    camera ray that meets nothing)."""
    if lanes.size == 0:
        return
    camera = surface.is_camera_path(gather(paths.counts, lanes))
    if camera.any():
        through = lanes[camera]
        out.alpha[paths.item[through]] -= gather(paths.beta, through).mean(axis=0)
    env = ps.environment
    if not (ps.world.present or env is not None or ps.soft_suns.size):
        return
    d = gather(paths.d, lanes)
    le = np.zeros((3, lanes.size))
    prev_pdf, prev_delta = gather(paths.prev_pdf, lanes), gather(paths.prev_delta, lanes)
    if ps.world.present:
        pdf = np.full(lanes.size, F32(ps.world.pdf()))
        le += ps.world.radiance * emission_weight(ps, prev_pdf, prev_delta, pdf)
    if env is not None:
        le += env.radiance(d) * emission_weight(ps, prev_pdf, prev_delta, env.pdf(d))
    suns = ps.lights.suns
    for s in ps.soft_suns:
        inside, pdf = suns.escaped(s, d)
        # NEE never samples a sun it gives pmf 0 (BSDF-only): then only BSDF rays find it.
        w = emission_weight(ps, prev_pdf, prev_delta, pdf) * inside
        # Blender hides the sun's disk from camera rays unless visible_camera is on.
        w = w * (~camera | suns.camera_visible[s])
        le += suns.emission[:, s : s + 1] * w
    out.add(paths.item[lanes], gather(paths.beta, lanes) * le, bounce_of(paths, lanes))


def emission_weight(ps: PreparedScene, prev_pdf, prev_delta, pdf_light) -> np.ndarray:
    """MIS weight of emission found by BSDF sampling, given the BSDF pdf of the ray and whether
    it left the camera or a delta lobe (weight 1: no light sample can produce it)."""
    strategy = ps.settings.strategy
    if strategy == "bsdf":
        return np.ones(prev_delta.shape[0], F32)
    if strategy == "nee":
        return prev_delta.astype(F32)
    w = mis_weight(prev_pdf, np.asarray(pdf_light, F32), ps.mis_power)
    return np.where(prev_delta, F32(1), w)


def surface_interaction(ps: PreparedScene, paths: PathState, lanes, prim, t, b1, b2,
                        shading: bool = True):  # fmt: skip
    """The SurfaceInteraction of the lanes that hit a surface, with their path data (no copy
    of the path data when every lane hit, as in a closed scene). shading=False leaves out what
    only shading reads (the point, shading normal, spawn offset, BSDF inputs: None), for
    paths that end at an emitter: emission reads the normal, distance and material."""
    if lanes.size == paths.size:
        lanes = ALL
    prim, b1, b2, t = (select(a, lanes) for a in (prim, b1, b2, t))
    # Embree's int32 ids as intp once: every take converts other index types itself (a
    # 13-row gather took 1.3x as long).
    prim = prim.astype(np.intp)
    g = gather(ps.tri_table if shading else ps.tri_table[9:12], prim)
    ng = g[9:12] if shading else g
    wo = select(paths.d, lanes)
    # A gathered copy is negated in place; the paths' own array (every lane hit) is not.
    wo = np.negative(wo, out=wo) if lanes is not ALL and wo.flags.writeable else -wo
    front = dot(ng, wo) >= 0  # Blender's front face: the right-hand normal's side
    # Face the outgoing side (surfaces are two-sided), in place: ng is the gathered copy's rows.
    np.negative(ng, out=ng, where=~front)
    mat = gather(ps.material, prim)
    path_data = (select(a, lanes) for a in (paths.item, paths.depth, paths.seed, paths.rev,
                                             paths.counts))  # fmt: skip
    if shading:
        p = g[0:3] + b1 * g[3:6] + b2 * g[6:9]
        ns = ng if ps.normals is None else _shading_normal(ps, prim, b1, b2, ng)
        tangent = None if ps.tangents is None else _interpolate(ps.tangents, prim, b1, b2)
        kind, albedo, offset = _kinds(ps, mat), gather(ps.albedo, mat), g[12]
    else:
        p = ns = tangent = kind = albedo = offset = None
    return SurfaceInteraction(
        np.arange(paths.size) if lanes is ALL else lanes, *path_data,
        select(paths.beta, lanes), p, ng, ns, wo, offset, prim, t, mat, kind, albedo, front,
        tangent, *((b1, b2) if ps.textures is not None else (None, None)),
    )  # fmt: skip


def _kinds(ps: PreparedScene, mat: np.ndarray) -> np.ndarray:
    """(N,) material kinds of the hits: a broadcast of the one kind of a scene that has one
    (nothing reads them per lane then: bsdf.by_kind hands out every lane at once)."""
    if len(ps.kinds_present) == 1:
        return spread(np.full(1, ps.kinds_present[0], np.int64), mat.shape[0])
    return gather(ps.kind, mat)


def _interpolate(table, prim, b1, b2):
    """Barycentric mix of a per-corner (9, T) table's three (3,) vectors at the hits."""
    c = gather(table, prim)
    return (1 - b1 - b2) * c[0:3] + b1 * c[3:6] + b2 * c[6:9]


def _shading_normal(ps, prim, b1, b2, ng):
    """Interpolated corner normal flipped to ng's side, or ng itself where it degenerates."""
    ns, length = normalize(_interpolate(ps.normals, prim, b1, b2))
    ns = np.where(length > 1e-12, ns, ng)
    return np.where(dot(ns, ng) < 0, -ns, ns)


def record_first_hit(ps: PreparedScene, si: SurfaceInteraction, out: Outputs) -> None:
    """Depth and normal passes at the camera ray's hit (when asked for)."""
    if out.depth is None and out.normal is None:
        return
    first = np.flatnonzero(si.depth == 0)
    if first.size == 0:
        return
    item = si.item[first]
    if out.depth is not None:
        out.depth[item] = camera_depth(ps.scene.camera, ps.frame, gather(si.p, first))
    if out.normal is not None:
        scatter(out.normal, item, gather(si.ns, first))


def add_surface_emission(ps: PreparedScene, paths: PathState, si, out: Outputs,
                         travelled=None) -> None:  # fmt: skip
    """Emission of mesh emitters a ray hits (two-sided), MIS-weighted against NEE."""
    if not ps.has_mesh_emitters or si.size == 0:
        return
    entry = gather(ps.entry_of_prim, si.prim)
    sel = np.flatnonzero(entry >= 0)
    if sel.size == 0:
        return
    if sel.size == si.size:
        sel = ALL  # every hit is on an emitter (a room of emitting walls): no gathers
    lanes = select(si.lane, sel)
    cos_o = dot(select(si.ng, sel), select(si.wo, sel))
    t = select(si.t, sel)
    dist = t if travelled is None else t + travelled[lanes]
    ok = solid_angle_ok(bounce_of(paths, lanes) - 1)  # the vertex the ray left
    pdf = ps.lights.surface_pdf(select(entry, sel), gather(paths.prev_p, lanes), dist, cos_o,
                                  ok)  # fmt: skip
    w = emission_weight(ps, gather(paths.prev_pdf, lanes), gather(paths.prev_delta, lanes), pdf)
    mat = select(si.mat, sel)
    le = gather(ps.emission, mat)
    if ps.textures is not None and si.b1 is not None:
        program = ps.emission_texture[mat]
        if (program >= 0).any():
            le = le * ps.textures.colours(program, select(si.prim, sel), select(si.b1, sel),
                                          select(si.b2, sel))  # fmt: skip
    contribution = select(si.beta, sel) * le
    contribution *= w
    out.add(select(si.item, sel), contribution, bounce_of(si, sel))


@dataclass
class VertexFate:
    """Which hit lanes go on past this vertex and how their throughput changes there.

    go, end: positions among the bounce's hit lanes of those that go on and of those whose
    path ends here (None: all go on); pass_only: (K,) bool over the lanes that go on, those
    that only pass straight through their transparency (None without transparency);
    survivors: (positions among the lanes that go on, Russian roulette probability q) of the
    paths roulette kept, whose throughput is divided by q once this vertex's emission has
    been added."""

    go: np.ndarray | None
    end: np.ndarray | None
    pass_only: np.ndarray | None
    survivors: tuple[np.ndarray, np.ndarray] | None

    def divide_survivors(self, si: SurfaceInteraction) -> None:
        if self.survivors is not None:
            pos, q = self.survivors
            # In place: nothing reads this bounce's throughput again (it may be the PathState's
            # own array when every lane hit).
            scatter(si.beta, pos, gather(si.beta, pos) / q)


def vertex_fate(ps: PreparedScene, paths: PathState, lanes: np.ndarray, prim) -> VertexFate:
    """The fate of the paths whose rays hit, `lanes` of paths (prim: the bounce's hits): they go
    on within the bounce limits (beyond them a vertex only collects emission, or passes straight
    through its transparency: `pass_only`; Cycles counts bounces the same way, surface.py), at a
    surface that reflects, if they survive Russian roulette. Roulette (PBRT 4e section 14.1.6),
    from vertex rr_min_depth on, before the vertex is shaded as in Cycles (path_state.h):
    survive with q = min(1, max(beta)) (PBRT's rule) or min(1, sqrt(max(beta))) (Cycles')."""
    st = ps.settings
    mat = gather(ps.material, gather(prim, lanes))
    counts = gather(paths.counts, lanes)
    within = ps.within_limits(counts)
    # Not at a black surface (an emitter of albedo 0, say): its NEE and BSDF sample would be 0.
    go_on = within & gather(ps.reflects, mat)
    pass_only = None
    if ps.has_transparency:
        pass_only = ~within & gather(ps.transparent_material, mat)
        pass_only &= (counts & surface.TERMINATE) == 0
        go_on |= pass_only
    judged = survive = q = None
    if st.russian_roulette:
        depth = gather(paths.depth, lanes)
        judged = np.flatnonzero(go_on & (depth >= st.rr_min_depth))
        if judged.size:
            path = gather(lanes, judged)
            beta = max3(gather(paths.beta, path))
            q = np.minimum(np.sqrt(beta) if st.rr_rule == "cycles" else beta, 1.0)
            set_id = samples.bounce_set(gather(depth, judged), samples.ROULETTE)
            u = ps.sampler.draw(gather(paths.seed, path), gather(paths.rev, path), set_id, 1)[0]
            survive = u < q
            go_on[judged] = survive
    every = bool(go_on.all())
    survivors = None
    if judged is not None and judged.size and survive.any():
        pos = judged[survive] if every else np.cumsum(go_on)[judged[survive]] - 1
        survivors = (pos, q[survive])
    if every:
        return VertexFate(None, None, pass_only, survivors)
    # Index arrays, not masks: a mask that changes from lane to lane indexes at 4.5 ns an element.
    go = np.flatnonzero(go_on)
    pass_only = None if pass_only is None else pass_only.take(go)
    return VertexFate(go, np.flatnonzero(~go_on), pass_only, survivors)


def next_event(ps: PreparedScene, si: SurfaceInteraction, out: Outputs, shading=None,
               pass_only=None) -> None:  # fmt: skip
    """Light sampling at every vertex whose BSDF is not a delta, with one shadow-ray query.
    Every lane is computed (a lane that cannot use its sample contributes 0 and its shadow ray
    has tmax -1, which Embree skips): cheaper than gathering the usable ones. Shadow rays pass
    transparent surfaces where the scene has them (surface.shadow_transmittance)."""
    if si.size == 0:
        return
    lights = ps.lights
    set_id = samples.bounce_set(si.depth, samples.LIGHT)
    bits = ps.sampler.draw_bits(si.seed, si.rev, set_id, 2 if lights.single_entry else 3)
    pick = None if lights.single_entry else lights.pick_uniform(bits[samples.LIGHT_PICK])
    scatters = bounce_of(si, ALL)
    ok = solid_angle_ok(scatters)
    ls = lights.sample(si.p, unit_f32(bits[samples.LIGHT_POINT]), pick, ok)
    f, pdf_bsdf = _eval_bsdfs(ps, si, shading, ls.wi)
    if pass_only is not None:
        f[:, pass_only] = 0
    usable = ls.valid & (max3(f) > 0)
    out.count("shadow", si.item, usable)
    if ps.has_transparency:
        origin, direction, tmax = shadow_rays(ps, si, ls, usable)
        through = surface.shadow_transmittance(ps, origin, direction, tmax, si.counts, usable)
        f = f * through
        unblocked = usable & (max3(through) > 0)
    else:
        unblocked = usable & shadow_rays_clear(ps, si, ls, usable)
    w = choose(unblocked, 1 / ls.pdf, 0).astype(F32, copy=False)
    if ps.settings.strategy == "mis":
        mis = mis_weight(ls.pdf, pdf_bsdf, ps.mis_power)
        w *= np.where(ls.is_delta, F32(1), mis) if ls.is_delta.any() else mis
    contribution = si.beta * f  # the products in place: (3, N) float64 written once
    contribution *= ls.le
    contribution *= w
    out.add(si.item, contribution, scatters)


def _one_bsdf(kinds: list):
    """The BSDF of every lane when by_kind gave one for all lanes (its results can then be
    used as they are, not scattered into copies), else None."""
    return kinds[0][0] if len(kinds) == 1 and kinds[0][1] is ALL else None


def _eval_bsdfs(ps: PreparedScene, si, shading, wi: np.ndarray):
    """((3, N) f, (N,) pdf) of every lane's BSDF for directions wi (0 for delta lobes)."""
    kinds = list(bsdf_layer.by_kind(ps.kinds_present, si, shading))
    only = _one_bsdf(kinds)
    if only is not None and not only.is_delta:
        return only.eval_pdf(si, ALL, wi)
    f = np.zeros((3, si.size))
    pdf = np.zeros(si.size, F32)
    for bsdf, sel in kinds:
        if not bsdf.is_delta:
            f_sel, pdf_sel = bsdf.eval_pdf(si, sel, select(wi, sel))
            scatter(f, sel, f_sel)
            pdf[sel] = pdf_sel
    return f, pdf


def shadow_rays_clear(ps: PreparedScene, si, ls, usable: np.ndarray) -> np.ndarray:
    """(N,) bool: the light samples' shadow rays reach their light (rays of unusable samples
    are not traced)."""
    return ~ps.accel.occluded(*shadow_rays(ps, si, ls, usable))


def shadow_rays(ps: PreparedScene, si, ls, usable: np.ndarray):
    """(origin, direction, tmax) of the light samples' shadow rays (tmax -1 where unusable)."""
    origin = spawn(si.p, si.ng, si.offset, ls.wi)
    # Aim from the spawned origin at the light point itself (pbrt-v4 SpawnRayTo): a ray parallel
    # to wi from the offset origin meets the emitter's plane up to offset / cos_l early, so a
    # mesh emitter (an occluder) blocked its own samples.
    to_light = si.p + ls.wi * ls.dist - origin
    if ps.lights.at_infinity:  # suns, the world: rays along wi, as long as DISTANT
        finite = ls.dist < DISTANT
        to_light = np.where(finite, to_light, ls.wi)
    direction, length = normalize(to_light)
    tmax = length * (1 - SHADOW_SHORTEN) - ls.target_offset
    if ps.lights.at_infinity:
        tmax = np.where(finite, tmax, DISTANT)
    tmax = choose(usable, np.maximum(tmax, 0), -1)
    return origin, direction, tmax


def sample_bsdf(ps: PreparedScene, paths: PathState, si: SurfaceInteraction, shading=None,
                pass_only=None) -> PathState:  # fmt: skip
    """Next direction of every interaction through its BSDF: the paths of the next bounce.
    Straight passes through transparent surfaces keep the MIS state of the vertex before."""
    if si.size == 0:
        return PathState.empty()
    set_id = samples.bounce_set(si.depth, samples.BSDF)
    u = ps.sampler.draw(si.seed, si.rev, set_id, 2 if ps.closures is None else 3)
    wi, weight, pdf, delta, label = _sample_bsdfs(ps, si, shading, u)
    if pass_only is not None and pass_only.any():
        lanes = np.flatnonzero(pass_only)
        wi_pass, w_pass = surface.pass_through(si, shading, lanes)
        scatter(wi, lanes, wi_pass)
        scatter(weight, lanes, w_pass)
        label = np.full(si.size, label, np.int8) if np.ndim(label) == 0 else label
        pdf[lanes], delta[lanes], label[lanes] = 0, True, surface.LABEL_TRANSPARENT
    beta = si.beta * weight
    alive = max3(beta) > 0
    if not alive.all():  # a sample under the geometric surface, or a black BSDF
        keep = np.flatnonzero(alive)
        si, pdf, delta = si.take(keep), pdf[keep], delta[keep]
        label = label if np.ndim(label) == 0 else label[keep]
        wi, beta = gather(wi, keep), gather(beta, keep)
    wi, _ = normalize(wi)
    origin = spawn(si.p, si.ng, si.offset, wi)
    prev_p = si.p
    if ps.has_transparency:
        prev_p, pdf, delta = _keep_mis_state(paths, si, label, prev_p, pdf, delta)
    n = si.size
    return PathState(
        origin, wi, np.full(n, DISTANT, F32), prev_p, pdf, delta, beta, si.item, si.depth + 1,
        si.seed, si.rev, surface.next_counts(ps.settings, si.counts, label),
    )  # fmt: skip


def _sample_bsdfs(ps: PreparedScene, si, shading, u: np.ndarray):
    """(wi, weight, pdf, delta, label) of every lane's BSDF sample, as arrays of their own
    (the caller writes into them); label is one number when one BSDF without lobes sampled
    every lane."""
    n = si.size
    kinds = list(bsdf_layer.by_kind(ps.kinds_present, si, shading))
    only = _one_bsdf(kinds)
    if only is not None:
        s = only.sample(si, ALL, u)
        # One label for every lane stays one number: the counters add it to all lanes at once.
        label = s.label if np.ndim(s.label) == 0 else np.array(s.label, np.int8)
        return s.wi, s.weight, s.pdf, np.full(n, s.is_delta, bool), label
    wi = np.empty((3, n), F32)
    weight = np.empty((3, n))
    pdf = np.empty(n, F32)
    delta = np.zeros(n, bool)
    label = np.empty(n, np.int8)
    for bsdf, sel in kinds:
        s = bsdf.sample(si, sel, select(u, sel))
        scatter(wi, sel, s.wi)
        scatter(weight, sel, s.weight)
        pdf[sel], delta[sel], label[sel] = s.pdf, s.is_delta, s.label
    return wi, weight, pdf, delta, label


def _keep_mis_state(paths: PathState, si, label, prev_p, pdf, delta):
    """Straight passes carry on the MIS state (vertex, pdf, delta flag) of the ray they
    continue: the pass scatters nothing (Cycles keeps the previous ray's MIS data)."""
    passes = np.flatnonzero(label == surface.LABEL_TRANSPARENT)
    if passes.size == 0:
        return prev_p, pdf, delta
    lanes = si.lane[passes]
    prev_p = prev_p.copy()
    scatter(prev_p, passes, gather(paths.prev_p, lanes))
    pdf, delta = pdf.copy(), delta.copy()
    pdf[passes], delta[passes] = paths.prev_pdf[lanes], paths.prev_delta[lanes]
    return prev_p, pdf, delta
