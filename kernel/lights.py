"""Lights: where next-event estimation samples them, and the pdfs and emission BSDF rays find.

Each kind of light owns its sampling, its emission lookup and its pdf: emitting triangles (mesh
emitters, two-sided, and Blender area lights, one-sided), point and spot lights (delta, or of
radius r as a sphere or as Blender's soft-falloff disk, Cycles' light/point.h), suns (delta or
a cone of half-angle a), a uniform world and an environment image (environment.py). One alias
table over every light ("entries"), weighted by emitted power, picks which one a sample goes to
(PBRT 4th ed. section 12.6.2, power light sampler; the seed renderer did the same).

Conventions: the kernel frame (prepare.py) and radiance divided by the scene's radiance scale;
every pdf is per steradian at the shading point and already includes the light's selection
probability, delta lights report the selection probability alone and `is_delta`. Triangle
points are uniform in area, pdf_w = pdf_A d^2 / |cos theta_l| (Veach 1997, eq. 8.10), or uniform
in solid angle where the triangle is large and near (Arvo 1995). The stored numbers sampling
reads are the ones the BSDF-hit lookups read, so both MIS pdfs agree to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .alias import AliasTable
from .geometry import barycentrics_of
from .sampler import unit_f32, unit_f64
from .sampling import (
    INV_2PI,
    INV_4PI,
    one_minus_cos_from_sin2,
    spherical_triangle,
    square_to_concentric_disk,
    square_to_spherical_triangle,
    square_to_triangle,
    square_to_uniform_cone,
    square_to_uniform_sphere,
)
from .vec import ALL, F32, choose, columns, dot, frame, gather, normalize, scatter, select, spread

KIND_TRIANGLE, KIND_POINT, KIND_SUN, KIND_WORLD, KIND_ENVIRONMENT, KIND_RECTANGLE = range(6)
# Solid-angle sampling of triangles where they subtend between these (sr): below, area sampling
# is about as good and Arvo's trigonometry loses precision in float32 (sampling.py); near a
# hemisphere the warp degenerates (pbrt-v4 Triangle::MaxSphericalSampleArea). pbrt's lower
# bound is 3e-4 sr, for float64-exact sampling.
MIN_SPHERICAL_AREA, MAX_SPHERICAL_AREA = 1e-2, 6.22
# ... and only where longest_edge^2 > SPHERICAL_NEARNESS * distance_to_plane^2 (see _spherical).
# Measured on the large-light Cornell box (32 px, 256 spp, one thread): vs area sampling, MIS
# relMSE -30% at +45% CPU for 1, 4 or 16 (equal efficiency); NEE alone 5x more efficient.
SPHERICAL_NEARNESS = 4.0
DISTANT = 1e30  # shadow-ray length for lights at infinity
# Solid-angle sampling only at vertices after at most this many scatters (None: at all): deeper
# vertices carry less of the pixel, and the cheaper area sampling serves them about as well.
# Measured by benchmarks/light_depth.py (256 px, 16 spp, MIS, one thread; CPU s x relMSE against
# Cycles references, lower is better; unlimited -> 1): large-light Cornell box 4.98 -> 4.94
# (relMSE +5%, CPU -6%), small lights 166 -> 160 (relMSE the same), closed emissive room
# 4.02 -> 3.41 (relMSE +1%, CPU -16%; area sampling everywhere would cost the large-light box
# 20% instead). With quads sampled as rectangles (rectangles.py), at 32 spp: large-light box
# 3.48e-3 -> 3.46e-3, small lights 136 -> 122 (relMSE the same), emissive room 2.82 -> 2.57.
SOLID_ANGLE_MAX_BOUNCE: int | None = 1


def solid_angle_ok(scatters: np.ndarray) -> np.ndarray | None:
    """(N,) bool: may the vertices after these many scatters sample triangles by solid angle
    (None: all may)."""
    if SOLID_ANGLE_MAX_BOUNCE is None:
        return None
    return scatters <= SOLID_ANGLE_MAX_BOUNCE


def channel_sum(rgb: np.ndarray) -> np.ndarray:
    """Power weight of an RGB quantity: every non-black colour gets a positive weight."""
    return np.asarray(rgb, np.float64).sum(axis=-1)


@dataclass
class LightSample:
    """NEE samples of N shading points: contribution = f cos le / pdf (times the MIS weight).

    Read-only once sampled: a light kind that fills every lane hands its arrays over as they
    are, broadcast views of one light's values included (no copy of a (3, N) radiance that is
    one colour)."""

    wi: np.ndarray  # (3, N) unit direction to the light
    dist: np.ndarray  # (N,) distance to the sampled point (DISTANT for lights at infinity)
    le: np.ndarray  # (3, N) float64 radiance arriving (area), or irradiance (delta lights)
    pdf: np.ndarray  # (N,) solid-angle pdf incl. selection, or the selection pmf (delta)
    is_delta: np.ndarray  # (N,) bool
    valid: np.ndarray  # (N,) bool; invalid samples contribute nothing
    target_offset: np.ndarray  # (N,) how far short of the target the shadow ray must stop
    n: int = 0  # lanes

    # (rows, dtype, fill) of each field; a field is allocated, filled, only when some kind
    # fills part of the lanes (scenes with several kinds of light).
    LAYOUT = {
        "wi": (3, F32, 0), "dist": (None, F32, DISTANT), "le": (3, np.float64, 0),
        "pdf": (None, F32, 1), "valid": (None, bool, False), "is_delta": (None, bool, False),
        "target_offset": (None, F32, 0),
    }  # fmt: skip

    @staticmethod
    def empty(n: int) -> LightSample:
        return LightSample(*(None,) * len(LightSample.LAYOUT), n)

    def _shape(self, name: str) -> tuple[int, ...]:
        rows = self.LAYOUT[name][0]
        return (self.n,) if rows is None else (rows, self.n)

    def put(self, sel, wi, dist, le, pdf, valid, is_delta=False, target_offset=0.0) -> None:
        """Write the samples of lanes `sel` (a slice or an index array). For every lane (ALL),
        arrays of the field's shape and type are kept as they are, others converted (a
        scalar is broadcast, not copied)."""
        values = zip(self.LAYOUT, (wi, dist, le, pdf, valid, is_delta, target_offset),
                     strict=True)  # fmt: skip
        for name, value in values:
            _, dtype, fill = self.LAYOUT[name]
            if sel is ALL:
                setattr(self, name, _as_field(value, self._shape(name), dtype))
                continue
            field = getattr(self, name)
            if field is None:
                field = np.full(self._shape(name), fill, dtype)
                setattr(self, name, field)
            field[..., sel] = value


def _as_field(value, shape: tuple[int, ...], dtype) -> np.ndarray:
    """`value` as a read-only (or kept) array of this shape and type, copying only to convert
    its type."""
    if isinstance(value, np.ndarray) and value.shape == shape and value.dtype == dtype:
        return value
    if np.ndim(value) == 0:  # one value for every lane (a light kind's is_delta, say)
        return spread(np.full(shape[:-1] + (1,), value, dtype), shape[-1])
    return np.broadcast_to(np.asarray(value).astype(dtype, copy=False), shape)


def may_use_solid_angle(enabled: bool, solid_angle_ok: np.ndarray | None) -> bool:
    """Can any lane sample a planar emitter by solid angle (else area sampling alone is done,
    and read)? enabled: light_sampling is "solid_angle"; solid_angle_ok as solid_angle_lanes'."""
    return enabled and (solid_angle_ok is None or bool(solid_angle_ok.any()))


def solid_angle_lanes(may: bool, p, p0, ng, extent2, solid_angle_ok, subtended,
                      max_omega: float = MAX_SPHERICAL_AREA):  # fmt: skip
    """Which lanes sample a planar emitter by solid angle, (N,) bool, and what `subtended`
    computed for the lanes considered: (lanes, geometry), or None. As Cycles
    (light/triangle.h, triangle_light_sample), an emitter is considered only where it is large
    for its distance (extent2, its longest extent^2, > SPHERICAL_NEARNESS x the distance to
    its plane^2): farther away 1/d^2 hardly varies over it, and area sampling is as good at a
    third of the cost; it is used where its solid angle lies in [MIN_SPHERICAL_AREA, max_omega].
    When most lanes are near, all are computed (cheaper than gathering the near ones).
    subtended(lanes) -> (geometry, (K,) solid angle); may: can any lane use solid angle."""
    n = p.shape[1]
    spherical = np.zeros(n, bool)
    if not may:
        return spherical, None
    plane = dot(p - p0, ng)
    near = extent2 > SPHERICAL_NEARNESS * plane * plane
    if solid_angle_ok is not None:
        near &= solid_angle_ok
    count = int(np.count_nonzero(near))
    if count == 0:
        return spherical, None
    lanes = ALL if count > n // 2 else np.flatnonzero(near)
    geometry, omega = subtended(lanes)
    spherical[lanes] = select(near, lanes) & (omega > MIN_SPHERICAL_AREA) & (omega < max_omega)
    return spherical, (lanes, geometry)


def surface_sample_pdf(wi, dist, omega, spherical, ng, two_sided, area, pmf, offset):
    """(pdf, valid, shadow-ray target offset) of samples on planar emitters: pmf / omega in
    the `spherical` lanes (None: all), the area pdf pmf d^2 / (cos_l A) elsewhere (every lane
    when omega is None: none sampled by solid angle). A light seen edge-on has pdf -> inf and
    contribution -> 0: rejected, not divided by 0."""
    cos_l = -dot(wi, ng)
    facing = np.where(two_sided > 0, np.abs(cos_l), cos_l)
    ok = (dist > 0) & (facing > 0)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        if spherical is None:
            pdf = pmf / omega
        elif omega is None:
            pdf = pmf * dist * dist / (facing * area)
        else:
            pdf = choose(spherical, pmf / omega, pmf * dist * dist / (facing * area))
    ok &= np.isfinite(pdf) & (pdf > 0) & np.isfinite(dist)
    return pdf, ok, offset / np.maximum(np.abs(cos_l), F32(1e-2))


def area_pdf(pmf, area, dist, cos_l) -> np.ndarray:
    """(N,) solid-angle pdf of points sampled uniformly in area: pmf d^2 / (|cos_l| A)."""
    denom = np.abs(cos_l) * area
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        return np.where(denom > 0, pmf * dist * dist / denom, np.inf)


def with_solid_angle_pdf(pdf, pmf, spherical, sph, omega) -> np.ndarray:
    """`pdf` with the lanes that sample by solid angle (solid_angle_lanes' spherical and sph)
    set to pmf / omega ((K,) over sph's lanes)."""
    if sph is None:
        return pdf
    lanes = sph[0]
    # Lanes that do not sample by solid angle may have omega 0 (0 / 0): their pdf is kept.
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        pdf[lanes] = np.where(spherical[lanes], select(pmf, lanes) / omega, pdf[lanes])
    return pdf


def put_solid_angle_samples(wi, dist, omega, lanes, use, w, t, om) -> None:
    """Area samples (wi, dist; omega 1) replaced by the solid-angle samples (w, t, om) of
    `lanes` where `use` (over lanes) is set."""
    scatter(wi, lanes, choose(use, w, select(wi, lanes)))
    dist[lanes] = choose(use, t, dist[lanes])
    omega[lanes] = choose(use, om, 1)


# ---- emitting triangles ----------------------------------------------------------------------


class TriangleEmitters:
    """Emitting triangles: mesh emitters (two-sided) then area-light triangles (one-sided,
    light leaves the right-hand normal's side). One packed (16, E) float32 table, gathered once
    per sample: p0, e1, e2, ng, area, spawn offset, two-sided, longest edge^2; the radiance is
    float64 (3, E), as all emission: sums of radiance stay exact to float64 rounding."""

    P0, E1, E2, NG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
    AREA, OFFSET, TWO_SIDED, EDGE2 = 12, 13, 14, 15

    def __init__(self, tris, radiance: np.ndarray, two_sided: np.ndarray, solid_angle: bool,
                 textured=None):  # fmt: skip
        """`textured`: (SceneTextures, (E,) program or -1, (E,) mesh triangle) when some
        emitters' radiance is multiplied by a texture, else None."""
        self.size = tris.size
        self.solid_angle = solid_angle
        e3 = tris.e2 - tris.e1
        edge2 = np.maximum(np.maximum(dot(tris.e1, tris.e1), dot(tris.e2, tris.e2)), dot(e3, e3))
        self.table = np.concatenate(
            [
                tris.p0,
                tris.e1,
                tris.e2,
                tris.ng,
                tris.area[None],
                tris.offset[None],
                two_sided[None],
                edge2[None],
            ]
        ).astype(F32)
        self.radiance = np.ascontiguousarray(radiance.T, np.float64)
        self.area = tris.area  # float64; the table's float32 copy is what pdfs read
        self.textured = textured
        mean = radiance if textured is None else radiance * self._mean_texture(*textured).T
        self.power = np.pi * tris.area * channel_sum(mean) * np.where(two_sided, 2.0, 1.0)
        self.pmf = np.zeros(self.size)  # set by LightSampler

    # Barycentric points per textured emitter that its mean radiance (its selection weight) is
    # estimated from: any weight keeps NEE unbiased, and MIS gives BSDF sampling full weight
    # where a light sample cannot reach.
    MEAN_POINTS = 16

    @staticmethod
    def _mean_texture(textures, program: np.ndarray, prim: np.ndarray) -> np.ndarray:
        """(3, E) mean texture colour over each emitter (1 where untextured), from
        MEAN_POINTS stratified points."""
        k = TriangleEmitters.MEAN_POINTS
        u = (np.stack(np.meshgrid(np.arange(4), np.arange(4))).reshape(2, -1) + 0.5) / 4
        b = square_to_triangle(u.astype(F32))  # (2, k)
        e = program.shape[0]
        colours = textures.colours(np.repeat(program, k), np.repeat(np.maximum(prim, 0), k),
                                   np.tile(b[0], e), np.tile(b[1], e))  # fmt: skip
        return colours.reshape(3, e, k).mean(axis=2)

    def _textured_radiance(self, radiance, idx, g, point) -> np.ndarray:
        """The radiance of emitters idx at points on them (textured ones looked up there)."""
        textures, program, prim = self.textured
        prog = program[idx]
        lanes = np.flatnonzero(prog >= 0)
        if lanes.size == 0:
            return radiance
        v = select(point, lanes) - select(g[self.P0], lanes)
        b1, b2 = barycentrics_of(v, select(g[self.E1], lanes), select(g[self.E2], lanes))
        colour = textures.colours(prog[lanes], prim[idx[lanes]], b1.astype(F32), b2.astype(F32))
        radiance = radiance.copy()
        radiance[:, lanes] *= colour
        return radiance

    def sample(self, out: LightSample, sel, p: np.ndarray, idx: np.ndarray, u: np.ndarray,
               solid_angle_ok: np.ndarray | None = None):  # fmt: skip
        """Light samples of lanes `sel` (solid_angle_ok: (N,) bool, the lanes that may sample
        by solid angle; None: all)."""
        g = columns(self.table, idx)
        p0, ng = g[self.P0], g[self.NG]
        spherical, sph = self._spherical(
            p, p0, g[self.E1], g[self.E2], ng, g[self.EDGE2], solid_angle_ok
        )
        every = sph is not None and sph[0] is ALL and bool(spherical.all())
        if every:  # all by solid angle (a large light in a small room): no area samples
            wi, dist, omega = self._spherical_samples(p, p0, ng, u, sph[1])
        else:
            wi, dist, omega = self._mixed_samples(p, g, u, spherical, sph)
        pdf, ok, offset = surface_sample_pdf(
            wi, dist, omega, None if every else spherical, ng, g[self.TWO_SIDED], g[self.AREA],
            self.pmf_of(idx), g[self.OFFSET],
        )  # fmt: skip
        radiance = columns(self.radiance, idx)
        if self.textured is not None:
            radiance = self._textured_radiance(radiance, idx, g, p + wi * np.where(ok, dist, 0))
        out.put(sel, wi, dist, radiance, pdf, ok, target_offset=offset)

    @staticmethod
    def _spherical_samples(p, p0, ng, u, sph):
        """(wi, dist, omega): directions uniform in the lanes' spherical triangles, and the
        distance to the triangle's plane along them (the point lies in the triangle by
        construction)."""
        a, b, c, omega = sph
        wi = square_to_spherical_triangle(u, a, b, c, omega)
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = dot(p0 - p, ng) / dot(wi, ng)
        return wi, dist, omega

    def _mixed_samples(self, p, g, u, spherical, sph):
        """(wi, dist, omega): points uniform in area, replaced by solid-angle directions in the
        `spherical` lanes (omega 1 elsewhere; None when no lane samples by solid angle)."""
        p0, ng = g[self.P0], g[self.NG]
        b = square_to_triangle(u)
        wi, dist = normalize(p0 + b[0] * g[self.E1] + b[1] * g[self.E2] - p)
        omega = None
        if sph is not None:
            omega = np.ones(p.shape[1], F32)
            lanes = sph[0]
            w, t, om = self._spherical_samples(
                select(p, lanes), select(p0, lanes), select(ng, lanes), select(u, lanes), sph[1]
            )
            put_solid_angle_samples(wi, dist, omega, lanes, spherical[lanes], w, t, om)
        return wi, dist, omega

    def pmf_of(self, idx: np.ndarray) -> np.ndarray:
        return columns(self.pmf32, idx)

    def _spherical(self, p, p0, e1, e2, ng, edge2, solid_angle_ok=None):
        """solid_angle_lanes for triangles: the spherical triangles of the lanes considered,
        (lanes, (a, b, c, omega)), or None. Lanes not solid_angle_ok (an (N,) bool, or None
        for all) sample by area."""

        def subtended(lanes):
            v0, v1, v2 = select(p0, lanes), select(e1, lanes), select(e2, lanes)
            sph = spherical_triangle(select(p, lanes), v0, v0 + v1, v0 + v2)
            return sph, sph[3]

        may = may_use_solid_angle(self.solid_angle, solid_angle_ok)
        return solid_angle_lanes(may, p, p0, ng, edge2, solid_angle_ok, subtended)

    def pdf(self, idx: np.ndarray, p_from: np.ndarray, dist: np.ndarray, cos_l: np.ndarray,
            solid_angle_ok: np.ndarray | None = None):  # fmt: skip
        """(N,) NEE pdf of reaching emitter `idx` from p_from at distance `dist` with cosine
        cos_l at the light: the sampler's own decision, from the same stored numbers (and the
        same solid_angle_ok as `sample`'s)."""
        pmf = self.pmf_of(idx)
        pdf = area_pdf(pmf, columns(self.table[self.AREA], idx), dist, cos_l)
        if not may_use_solid_angle(self.solid_angle, solid_angle_ok):
            return pdf  # area sampling only: the triangles' geometry is not read
        g = columns(self.table[: self.NG.stop], idx)
        spherical, sph = self._spherical(
            p_from, g[self.P0], g[self.E1], g[self.E2], g[self.NG],
            columns(self.table[self.EDGE2], idx), solid_angle_ok,
        )  # fmt: skip
        return with_solid_angle_pdf(pdf, pmf, spherical, sph, None if sph is None else sph[1][3])


# ---- point and spot lights -------------------------------------------------------------------


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return x * x * (3 - 2 * x)


class PointEmitters:
    """Point and spot lights (Cycles' light/point.h and light/spot.h). Radius 0: a delta light of
    intensity I. Radius r > 0: radiance I / (pi r^2), either a sphere (sampled uniformly in the
    cone it subtends; from inside, uniformly over all directions) or, with soft falloff, a disk
    of radius r facing the shading point (sampled uniformly in area). Spots multiply by
    smoothstep((cos - cos_half) / smooth) of the direction from the light to the point. Lights
    do not block rays."""

    def __init__(self, lights) -> None:
        self.size = lights.position.shape[0]
        self.position = np.ascontiguousarray(lights.position.T, F32)
        self.radius = lights.radius.astype(F32)
        self.is_disk = lights.soft_falloff & (lights.radius > 0)
        self.is_sphere = ~lights.soft_falloff & (lights.radius > 0)
        r2 = np.where(lights.radius > 0, np.pi * lights.radius**2, 1.0)
        # Delta lights carry intensity; the others radiance (the same far-field intensity).
        self.emission = np.ascontiguousarray(
            (lights.intensity / np.where(lights.radius > 0, r2, 1.0)[:, None]).T, np.float64
        )
        self.axis = np.ascontiguousarray(lights.spot_direction.T, F32)
        self.cos_half = lights.cos_half_angle.astype(F32)
        self.inv_smooth = (1 / np.where(lights.spot_smooth > 0, lights.spot_smooth, 1)).astype(F32)
        self.has_smooth = lights.spot_smooth > 0
        self.camera_visible = lights.camera_visible
        self.power = 4 * np.pi * channel_sum(lights.intensity)
        self.pmf = np.zeros(self.size)
        self.areal = np.flatnonzero(lights.radius > 0)  # what BSDF rays can hit

    def spot(self, idx, w_from_light: np.ndarray) -> np.ndarray:
        """(N,) spot cone attenuation of lights idx for directions leaving them (1 for points)."""
        cos_half = gather(self.cos_half, idx)
        cos_a = dot(w_from_light, gather(self.axis, idx))
        edge = np.where(
            gather(self.has_smooth, idx),
            smoothstep((cos_a - cos_half) * gather(self.inv_smooth, idx)),
            1,
        )
        return np.where(cos_half <= -1, 1, np.where(cos_a > cos_half, edge, 0)).astype(F32)

    def sample(self, out: LightSample, sel, p: np.ndarray, idx: np.ndarray, u: np.ndarray):
        c = gather(self.position, idx)
        r = gather(self.radius, idx)
        to_p, d = normalize(p - c)
        pmf = gather(self.pmf, idx).astype(F32)
        wi, dist = normalize(c - p)
        pdf = pmf.copy()
        le = gather(self.emission, idx) / np.where(r > 0, 1, np.maximum(d * d, F32(1e-30)))
        disk, sphere = gather(self.is_disk, idx), gather(self.is_sphere, idx)
        for mask, shape_sampler, axis in ((disk, _sample_disk, to_p), (sphere, _sample_sphere, d)):
            if mask.any():
                s = ALL if mask.all() else np.flatnonzero(mask)
                pick = (select(x, s) for x in (p, c, axis, r, u))
                w, dist_s, pdf_s = shape_sampler(*pick)
                scatter(wi, s, w)
                dist[s], pdf[s] = dist_s, pdf_s
        pdf = np.where(r > 0, pdf * pmf, pmf)
        le = le * self.spot(idx, -wi)
        ok = (d > 0) & (pdf > 0) & np.isfinite(pdf) & (le.max(axis=0) > 0)
        out.put(sel, wi, dist, le, pdf, ok, is_delta=r == 0)

    def intersect(self, o, d, tmax, camera: bool, pdf_from=None, travelled=None):
        """For rays (3, N) from o along unit d up to tmax: (light, t, le, pdf) of the first light
        of radius > 0 each ray meets, light -1 where none; pdf is the NEE pdf of that direction
        from o (incl. selection), or from the points pdf_from (3, N) `travelled` (N,) back along
        the rays (rays continuing straight passes through transparent surfaces). Cycles also
        tests every such light per ray (lights_intersect)."""
        n = o.shape[1]
        best, t_best = np.full(n, -1), np.array(tmax, F32)
        for k in self.areal:
            if camera and not self.camera_visible[k]:
                continue
            c, r = self.position[:, k : k + 1], self.radius[k]
            t = _ray_disk(o, d, c, r) if self.is_disk[k] else _ray_sphere(o, d, c, r)
            closer = (t > 0) & (t < t_best)
            best = np.where(closer, k, best)
            t_best = np.where(closer, t, t_best)
        hit = np.flatnonzero(best >= 0)
        k = best[hit]
        le = gather(self.emission, k) * self.spot(k, -d[:, hit])
        if pdf_from is None:
            return hit, k, le, self.pdf_of_direction(k, o[:, hit], d[:, hit], t_best[hit])
        t_from = t_best[hit] + travelled[hit]
        return hit, k, le, self.pdf_of_direction(k, pdf_from[:, hit], d[:, hit], t_from)

    def pdf_of_direction(self, k, o, d, t) -> np.ndarray:
        """NEE pdf (incl. selection) of direction d from o reaching light k at distance t."""
        c = gather(self.position, k)
        r = gather(self.radius, k)
        to_o, dist = normalize(o - c)
        pmf = gather(self.pmf, k).astype(F32)
        inside = dist <= r
        cone = one_minus_cos_from_sin2((r * r) / np.maximum(dist * dist, F32(1e-30)))
        sphere_pdf = np.where(inside, INV_4PI, INV_2PI / np.maximum(cone, F32(1e-30)))
        cos_l = np.abs(dot(to_o, d))
        disk_pdf = t * t / np.maximum(np.pi * r * r * cos_l, F32(1e-30))
        return np.where(gather(self.is_disk, k), disk_pdf, sphere_pdf).astype(F32) * pmf


def _sample_disk(p, c, to_p, r, u):
    """A point uniform on the disk of radius r at c facing p: (wi, dist, solid-angle pdf)."""
    s, t = frame(to_p)
    xy = square_to_concentric_disk(u) * r
    q = c + xy[0] * s + xy[1] * t
    wi, dist = normalize(q - p)
    cos_l = -dot(wi, to_p)
    with np.errstate(divide="ignore", invalid="ignore"):
        pdf = dist * dist / (np.pi * r * r * cos_l)
    return wi, dist, np.where(cos_l > 0, pdf, 0)


def _sample_sphere(p, c, d, r, u):
    """A direction uniform in the cone a sphere subtends from p outside it (uniform over the
    sphere of directions from inside): (wi, distance to the sphere along it, pdf)."""
    axis, _ = normalize(c - p)
    inside = d <= r
    one_minus = np.where(inside, 2, one_minus_cos_from_sin2((r * r) / np.maximum(d * d, 1e-30)))
    local = np.where(inside, square_to_uniform_sphere(u), square_to_uniform_cone(u, one_minus))
    s, t = frame(axis)
    wi = local[0] * s + local[1] * t + local[2] * axis
    cos_t = local[2]
    # Law of cosines: the near root from outside, the far one (the exit) from inside.
    root = np.sqrt(np.maximum(0, r * r - d * d + d * d * cos_t * cos_t))
    dist = d * cos_t - np.where(inside, -root, root)
    pdf = np.where(inside, INV_4PI, INV_2PI / np.maximum(one_minus, 1e-30))
    return wi, dist, pdf


def _ray_sphere(o, d, c, r):
    """(N,) distance along unit d from o to the sphere (c, r): the near root from outside, the
    exit from inside; -1 on a miss (Cycles' ray_sphere_intersect)."""
    to_c = c - o
    d_cos = dot(to_c, d)
    d2 = dot(to_c, to_c)
    perp = to_c - d_cos * d
    sin2 = dot(perp, perp)
    outside = d2 > r * r
    root = np.sqrt(np.maximum(0, r * r - sin2))
    t = d_cos - np.where(outside, root, -root)
    miss = (sin2 > r * r) | (outside & (d_cos < 0))
    return np.where(miss, -1, t)


def _ray_disk(o, d, c, r):
    """(N,) distance along unit d from o to the disk (c, r) facing o; -1 on a miss."""
    n, _ = normalize(o - c)
    cos_l = -dot(n, d)
    dp = dot(o - c, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = dp / cos_l
    q = o + t * d - c
    hit = (cos_l > 0) & (t > 0) & (dot(q, q) < r * r)
    return np.where(hit, t, -1)


# ---- suns and the world ----------------------------------------------------------------------


class SunEmitters:
    """Distant lights: a direction (delta) or a cone of half-angle a, whose disk radiance
    E / (pi sin^2 a) gives irradiance E at normal incidence (Blender's sun), sampled uniformly
    in the cone."""

    def __init__(self, suns, scene_radius: float) -> None:
        self.size = suns.direction.shape[0]
        self.direction = np.ascontiguousarray(suns.direction.T, F32)
        half = suns.half_angle
        self.soft = half > 0
        self.one_minus_cos = np.where(self.soft, 2 * np.sin(half / 2) ** 2, 0).astype(F32)
        sin2 = np.sin(half) ** 2
        radiance = suns.irradiance / np.where(sin2 > 0, np.pi * sin2, 1.0)[:, None]
        self.emission = np.ascontiguousarray(
            np.where(self.soft[:, None], radiance, suns.irradiance).T, np.float64
        )
        self.camera_visible = suns.camera_visible
        self.power = np.pi * max(scene_radius, 1e-30) ** 2 * channel_sum(suns.irradiance)
        self.pmf = np.zeros(self.size)

    def sample(self, out: LightSample, sel, p: np.ndarray, idx: np.ndarray, u: np.ndarray):
        axis = gather(self.direction, idx)
        one_minus = gather(self.one_minus_cos, idx)
        soft = gather(self.soft, idx)
        s, t = frame(axis)
        local = square_to_uniform_cone(u, one_minus)
        wi = np.where(soft, local[0] * s + local[1] * t + local[2] * axis, axis)
        pmf = gather(self.pmf, idx).astype(F32)
        pdf = np.where(soft, pmf * (INV_2PI / np.where(soft, one_minus, 1)), pmf)
        out.put(sel, wi, DISTANT, gather(self.emission, idx), pdf, pdf > 0, is_delta=~soft)

    def escaped(self, k: int, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(inside, pdf) of soft sun k for escaped rays along d (3, N): whether each ray sees
        its disk, and the NEE pdf of that direction (0 if it is never light-sampled)."""
        # |d - axis|^2 = 2 (1 - cos): the chord keeps a narrow cone's edge precise in float32
        # (1 - d . axis rounds at 6e-8, 0.5% of the real sun's 1 - cos).
        chord = d - self.direction[:, k : k + 1]
        inside = dot(chord, chord) <= 2 * self.one_minus_cos[k]
        pdf = F32(self.pmf[k] * INV_2PI / self.one_minus_cos[k])
        return inside, np.where(inside, pdf, F32(0))


class WorldEmitter:
    """A uniform environment of radiance L, sampled uniformly over the sphere."""

    def __init__(self, radiance: np.ndarray, scene_radius: float) -> None:
        self.radiance = np.asarray(radiance, np.float64).reshape(3, 1)
        self.present = bool(self.radiance.sum() > 0)
        self.power = 4 * np.pi**2 * max(scene_radius, 1e-30) ** 2 * float(channel_sum(radiance))
        self.pmf = 0.0

    def sample(self, out: LightSample, sel, p: np.ndarray, idx: np.ndarray, u: np.ndarray):
        n = u.shape[1]
        pdf = np.full(n, F32(self.pmf * INV_4PI))
        le = np.broadcast_to(self.radiance, (3, n))
        out.put(sel, square_to_uniform_sphere(u), DISTANT, le, pdf, pdf > 0)

    def pdf(self) -> float:
        return self.pmf * INV_4PI


# ---- selection -------------------------------------------------------------------------------


class LightSampler:
    """Every light of a scene behind one power-weighted alias table. Builds nothing for an
    unlit scene (`empty`). include_area=False (BSDF-only rendering) leaves lights BSDF rays can
    hit to BSDF sampling; delta lights, which no BSDF ray reaches, are still sampled."""

    def __init__(
        self, triangles, rectangles, points, suns, world, environment=None,
        include_area: bool = True,
    ) -> None:  # fmt: skip
        """rectangles: RectangleEmitters (rectangles.py)."""
        self.triangles, self.points, self.suns, self.world = triangles, points, suns, world
        self.environment = environment
        self.rectangles = rectangles
        w_tri = triangles.power
        w_rect = rectangles.power
        w_point = points.power
        w_sun = suns.power
        w_world = np.array([world.power]) if world.present else np.zeros(0)
        has_env = environment is not None and environment.present
        w_env = np.array([environment.power]) if has_env else np.zeros(0)
        if not include_area:
            w_tri = np.zeros_like(w_tri)
            w_point = np.where(points.radius > 0, 0.0, w_point)
            w_sun = np.where(suns.soft, 0.0, w_sun)
            w_world = np.zeros_like(w_world)
            w_env = np.zeros_like(w_env)
            w_rect = np.zeros_like(w_rect)
        parts = (w_tri, w_point, w_sun, w_world, w_env, w_rect)
        weights = np.concatenate(parts)
        self.kind = np.concatenate([np.full(w.size, k, np.int8) for k, w in enumerate(parts)])
        self.local = np.concatenate([np.arange(w.size) for w in parts])
        self.empty = not (weights.size and np.isfinite(weights).all() and weights.max() > 0)
        self.table = None if self.empty else AliasTable.build(weights)
        self.pmf = np.zeros(weights.size) if self.empty else self.table.pmf
        starts = np.cumsum([0, *[w.size for w in parts]])
        triangles.pmf = self.pmf[starts[0] : starts[1]]
        triangles.pmf32 = triangles.pmf.astype(F32)
        points.pmf = self.pmf[starts[1] : starts[2]]
        suns.pmf = self.pmf[starts[2] : starts[3]]
        world.pmf = float(self.pmf[starts[3]]) if w_world.size else 0.0
        if has_env:
            environment.pmf = float(self.pmf[starts[4]])
        rectangles.pmf = self.pmf[starts[5] : starts[6]]
        rectangles.pmf32 = rectangles.pmf.astype(F32)
        self.by_kind = {
            KIND_TRIANGLE: triangles,
            KIND_POINT: points,
            KIND_SUN: suns,
            KIND_WORLD: world,
            KIND_ENVIRONMENT: environment,
            KIND_RECTANGLE: rectangles,
        }
        present = np.unique(self.kind[self.pmf > 0]) if not self.empty else []
        self.kinds_present = [int(k) for k in present]
        self.single_entry = not self.empty and int((self.pmf > 0).sum()) == 1
        # Can a sample lie at infinity (dist DISTANT)? Shadow rays need a case for it then.
        self.at_infinity = bool({KIND_SUN, KIND_WORLD, KIND_ENVIRONMENT} & set(self.kinds_present))

    def pick_uniform(self, bits: np.ndarray) -> np.ndarray:
        """The uniform that picks a light, from the sampler's bits: 24 bits (float32) leave the
        alias table's fractional part 12 bits up to 4096 entries; above, all 32 in float64
        (with 1e6 lights, 24 bits would quantise each light's acceptance to 6%)."""
        return unit_f32(bits) if self.pmf.size <= 4096 else unit_f64(bits)

    def sample(self, p: np.ndarray, u: np.ndarray, u_pick: np.ndarray | None,
               solid_angle_ok: np.ndarray | None = None) -> LightSample:  # fmt: skip
        """One light sample for each (3, N) shading point: u (2, N) for the point on the light,
        u_pick (N,) for the choice of light (None when the scene has one light);
        solid_angle_ok: the points where triangles may be sampled by solid angle (None: all)."""
        n = p.shape[1]
        out = LightSample.empty(n)
        if len(self.kinds_present) == 1:
            # One kind of light (the common case): no partition, no gather of the inputs.
            k = self.kinds_present[0]
            if u_pick is None:  # one light: its index spread over the lanes, no array of n
                one = int(np.argmax(self.pmf))
                idx = spread(self.local[one : one + 1], n)
            else:
                idx = gather(self.local, self.table.sample(u_pick))
            self._sample_kind(k, out, ALL, p, idx, u, solid_angle_ok)
            return out
        if u_pick is None:
            entry = np.full(n, int(np.argmax(self.pmf)))
        else:
            entry = self.table.sample(u_pick)
        kinds = gather(self.kind, entry)
        for k in self.kinds_present:
            sel = np.flatnonzero(kinds == k)
            if sel.size:
                idx = gather(self.local, entry[sel])
                ok = None if solid_angle_ok is None else solid_angle_ok[sel]
                self._sample_kind(k, out, sel, p[:, sel], idx, u[:, sel], ok)
        return out

    def _sample_kind(self, k, out, sel, p, idx, u, solid_angle_ok) -> None:
        if k in (KIND_TRIANGLE, KIND_RECTANGLE):
            self.by_kind[k].sample(out, sel, p, idx, u, solid_angle_ok)
        else:
            self.by_kind[k].sample(out, sel, p, idx, u)

    def surface_pdf(self, entry, p_from, dist, cos_l, solid_angle_ok=None) -> np.ndarray:
        """(N,) NEE pdf of the emitting surfaces a BSDF ray hit: `entry` numbers the emitter
        triangles first, then the rectangles (PreparedScene.entry_of_prim); the other
        arguments as TriangleEmitters.pdf's."""
        t = self.triangles.size
        if self.rectangles.size == 0:
            return self.triangles.pdf(entry, p_from, dist, cos_l, solid_angle_ok)
        if t == 0:
            return self.rectangles.pdf(entry, p_from, dist, cos_l, solid_angle_ok)
        pdf = np.empty(entry.shape[0], F32)
        parts = ((self.triangles, np.flatnonzero(entry < t), 0),
                 (self.rectangles, np.flatnonzero(entry >= t), t))  # fmt: skip
        for emitters, lanes, first in parts:
            if lanes.size:
                ok = None if solid_angle_ok is None else solid_angle_ok[lanes]
                pdf[lanes] = emitters.pdf(
                    entry[lanes] - first, gather(p_from, lanes), dist[lanes], cos_l[lanes], ok
                )
        return pdf
