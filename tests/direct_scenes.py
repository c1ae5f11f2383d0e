"""Direct-lighting scenes and their checks, shared by the extremes suite and the light tests.

Direct-lighting scenes: a Lambertian receiver plane z = 0 of albedo ALBEDO seen from straight
above by an orthographic camera, lit by planar emitters (one-sided area lights, or two-sided
emissive mesh polygons, which also occlude), with max_bounces = 0. The expected pixel value is
rho E / pi with E from Lambert's polygon formula (tests/oracles.py), box-filtered over a
sub-pixel grid of the pixel's footprint; a pixel whose camera ray hits a mesh emitter sees its
radiance instead. Checks are z-tests with sigma from the film's own variance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from oracles import irradiance_over_radiance

from ember.kernel import (
    MATERIAL_DIFFUSE,
    AreaLights,
    Camera,
    Film,
    Materials,
    Mesh,
    Scene,
    scenes,
)

ALBEDO = np.array([0.5, 0.7, 0.9])
Z_LIMIT = 5.0
PASS_FRACTION = 0.99
RECEIVER_HALF = 6.0
CAMERA_HEIGHT = 3.0


@dataclass(frozen=True)
class View:
    """Footprint of the orthographic camera on z = 0: centre, half extents, pixels."""

    centre: tuple[float, float] = (0.0, 0.0)
    half_x: float = 1.0
    half_y: float = 1.0
    res_x: int = 8
    res_y: int = 8

    def points(self, sub: int) -> np.ndarray:
        """(res_y * sub, res_x * sub, 3) sub-pixel centres; row 0 is the top of the image (+y)."""

        def axis(res: int) -> np.ndarray:
            return (np.arange(res)[:, None] + (np.arange(sub)[None, :] + 0.5) / sub).ravel() / res

        xs = self.centre[0] - self.half_x + 2 * self.half_x * axis(self.res_x)
        ys = self.centre[1] + self.half_y - 2 * self.half_y * axis(self.res_y)
        x, y = np.meshgrid(xs, ys)
        return np.stack([x, y, np.zeros_like(x)], axis=-1)


@dataclass
class Emitter:
    """A convex planar polygon (K, 3) emitting `radiance` (3,); one-sided emitters leave the
    side of (v1 - v0) x (v2 - v0) and are area lights, two-sided ones are mesh polygons."""

    polygon: np.ndarray
    radiance: np.ndarray
    two_sided: bool = False

    def triangles(self) -> np.ndarray:
        p = np.asarray(self.polygon, np.float64)
        return np.array([[p[0], p[i], p[i + 1]] for i in range(1, p.shape[0] - 1)])


@dataclass
class Occluders:
    """Extra black, non-emitting geometry (walls): a list of (vertices, triangles)."""

    parts: list = field(default_factory=list)


def square(centre, half: float, height: float, facing_down: bool = True) -> np.ndarray:
    """Axis-aligned square of half-width `half` at z = height; facing down emits towards -z."""
    cx, cy = centre
    ring = [[cx - half, cy - half], [cx - half, cy + half], [cx + half, cy + half]]
    ring.append([cx + half, cy - half])  # clockwise from above: normal -z
    poly = np.array([[x, y, height] for x, y in ring], np.float64)
    return poly if facing_down else poly[::-1].copy()


def disk(centre, radius: float, height: float, segments: int = 64) -> np.ndarray:
    """Regular polygon inscribed in a circle, facing down (-z)."""
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)[::-1]
    x = centre[0] + radius * np.cos(phi)
    y = centre[1] + radius * np.sin(phi)
    return np.column_stack([x, y, np.full(segments, height)])


def direct_scene(
    emitters: list[Emitter],
    view: View,
    offset=(0.0, 0.0, 0.0),
    scale: float = 1.0,
    occluders: Occluders | None = None,
    receiver_half: float = RECEIVER_HALF,
) -> Scene:
    """The receiver, the emitters and the camera, all mapped by x -> x * scale + offset."""
    offset = np.asarray(offset, np.float64)
    b = scenes.MeshBuilder()
    h = receiver_half
    b.quad([-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0], 0)
    for verts, tris in occluders.parts if occluders else []:
        b.add(verts, tris, 1)
    emission = [np.zeros(3), np.zeros(3)]
    area_tris, area_rad = [], []
    for e in emitters:
        tris = e.triangles()
        if e.two_sided:
            for tri in tris:
                b.add(tri, [[0, 1, 2]], len(emission))
            emission.append(np.asarray(e.radiance, np.float64))
        else:
            area_tris.append(tris)
            area_rad.append(np.tile(np.asarray(e.radiance, np.float64), (tris.shape[0], 1)))
    m = b.mesh()
    mesh = Mesh(m.vertices * scale + offset, m.triangles, m.material_ids)
    n_mat = len(emission)
    albedo = np.zeros((n_mat, 3))
    albedo[0] = ALBEDO
    materials = Materials(np.full(n_mat, MATERIAL_DIFFUSE), albedo, np.array(emission))
    if area_tris:
        tris = np.concatenate(area_tris) * scale + offset
        lights = AreaLights(tris, np.concatenate(area_rad), np.zeros(tris.shape[0], bool))
    else:
        lights = AreaLights()
    return Scene(
        camera=ortho_camera(view, offset, scale), mesh=mesh, materials=materials, area_lights=lights
    )


def ortho_camera(view: View, offset=(0.0, 0.0, 0.0), scale: float = 1.0) -> Camera:
    """Looks straight down from CAMERA_HEIGHT (camera -z = world -z, +y up)."""
    m = np.eye(4)
    m[:3, 3] = np.array([*view.centre, CAMERA_HEIGHT]) * scale + np.asarray(offset, np.float64)
    hx, hy = view.half_x * scale, view.half_y * scale
    return Camera(
        m,
        view.res_x,
        view.res_y,
        projection="orthographic",
        screen_window=(-hx, hx, -hy, hy),
        clip_start=1e-3 * scale,
    )


def _inside_convex_xy(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N,) bool: points inside the xy projection of a convex polygon (either winding)."""
    a = poly[:, :2]
    b = np.roll(a, -1, axis=0)
    cross = (b[:, 0] - a[:, 0])[None] * (pts[:, 1:2] - a[:, 1][None]) - (b[:, 1] - a[:, 1])[
        None
    ] * (pts[:, 0:1] - a[:, 0][None])
    return (cross > 0).all(axis=1) | (cross < 0).all(axis=1)


def tanh_sinh(levels: int = 30, step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Tanh-sinh nodes and weights on [0, 1] (Takahasi & Mori 1974): x = (1 + tanh(pi/2 sinh t))
    / 2; nodes crowd doubly exponentially towards both ends, so features of width 1e-10 at a
    pixel's edge (the rim of a light almost touching the plane) are integrated exactly."""
    t = step * np.arange(-levels, levels + 1)
    u = 0.5 * np.pi * np.sinh(t)
    x = 0.5 * (1.0 + np.tanh(u))
    w = 0.5 * step * 0.5 * np.pi * np.cosh(t) / np.cosh(u) ** 2
    return x, w / w.sum()


def _pixel_nodes(view: View, sub: int, exact_edges: bool):
    """Sub-pixel points (res_y, k, res_x, k, 3) and their weights (k, k) within a pixel."""
    if exact_edges:
        x, w = tanh_sinh()
    else:
        x, w = (np.arange(sub) + 0.5) / sub, np.full(sub, 1.0 / sub)
    k = x.size
    px = 2 * view.half_x / view.res_x
    py = 2 * view.half_y / view.res_y
    xs = view.centre[0] - view.half_x + px * (np.arange(view.res_x)[:, None] + x[None, :])
    ys = view.centre[1] + view.half_y - py * (np.arange(view.res_y)[:, None] + x[None, :])
    gx, gy = np.meshgrid(xs.ravel(), ys.ravel())
    pts = np.stack([gx, gy, np.zeros_like(gx)], axis=-1).reshape(view.res_y, k, view.res_x, k, 3)
    return pts, np.outer(w, w)


def expected_direct(
    emitters: list[Emitter], view: View, sub: int = 4, exact_edges: bool = False
) -> np.ndarray:
    """(res_y, res_x, 3) box-filtered radiance: rho E / pi on the receiver, L where the camera
    sees a two-sided (mesh) emitter from above. The pixel average is a sub x sub midpoint rule,
    or with `exact_edges` tanh-sinh quadrature, exact for features at pixel edges."""
    pts, weights = _pixel_nodes(view, sub, exact_edges)
    k = weights.shape[0]
    pts = pts.reshape(-1, 3)
    out = np.zeros((pts.shape[0], 3))
    for e in emitters:
        e_over_l = irradiance_over_radiance(np.asarray(e.polygon, np.float64), pts, e.two_sided)
        out += e_over_l[:, None] * (ALBEDO * np.asarray(e.radiance) / np.pi)
    for e in emitters:
        if e.two_sided:
            inside = _inside_convex_xy(np.asarray(e.polygon, np.float64), pts)
            out[inside] = np.asarray(e.radiance)
    per_point = out.reshape(view.res_y, k, view.res_x, k, 3)
    return np.einsum("ikjlc,kl->ijc", per_point, weights)


def z_scores(mean: np.ndarray, var: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """|mean - expected| / sigma. Where every sample was equal (var 0) the mean must equal the
    oracle to rounding (1e-12 relative), else the score is inf."""
    diff = np.abs(mean - expected)
    exact = diff <= 1e-12 * np.maximum(np.abs(expected), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(exact, 0.0, diff / np.sqrt(var))


def bounded_variance(film: Film, expected: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """The film's variance of the mean, except where all of a pixel's samples were equal: an
    estimator with values in [0, bound] and mean mu has variance <= mu (bound - mu) (equality
    for two-valued ones: BSDF sampling either hits the light or not), so there that bound / n
    is used. A rare event (a 1e-4 chance of hitting a light) seen 0 times in 1024 samples is
    then judged by how unlikely that is, not as an infinite z."""
    var = film.variance()
    n = np.maximum(film.sample_counts(), 1)[..., None]
    mu = np.clip(expected, 0.0, bound)
    # "All equal" up to the rounding of sum_sq - n mean^2 (relative ~1e-16).
    equal = var <= 1e-12 * film.mean() ** 2
    return np.where(equal, mu * (bound - mu) / n, var)


def pixels_touching_rect(view: View, lo, hi) -> np.ndarray:
    """(res_y, res_x) bool: pixels whose closed footprint meets the boundary of the closed
    axis-aligned rectangle [lo, hi] (xy)."""
    px = 2 * view.half_x / view.res_x
    py = 2 * view.half_y / view.res_y
    x0 = view.centre[0] - view.half_x + px * np.arange(view.res_x)
    y1 = view.centre[1] + view.half_y - py * np.arange(view.res_y)
    x0, y1 = np.meshgrid(x0, y1)
    x1, y0 = x0 + px, y1 - py
    eps = 1e-9 * max(px, py)
    meets = (x0 <= hi[0] + eps) & (x1 >= lo[0] - eps) & (y0 <= hi[1] + eps) & (y1 >= lo[1] - eps)
    inside = (x0 > lo[0] + eps) & (x1 < hi[0] - eps) & (y0 > lo[1] + eps) & (y1 < hi[1] - eps)
    return meets & ~inside


def check_image(
    film: Film,
    expected: np.ndarray,
    pass_fraction: float = PASS_FRACTION,
    sample_bound: np.ndarray | None = None,
    skip_pixels: np.ndarray | None = None,
) -> dict:
    """Per-pixel and image-mean z-tests against `expected`; finite film, nothing rejected.
    `sample_bound`: the largest value one sample can take (see bounded_variance).
    `skip_pixels`: (H, W) pixels left out of the per-pixel test (they still count in the image
    mean), for pixels whose value hangs on a sub-pixel feature a few samples rarely meet."""
    mean = film.mean()
    if sample_bound is None:
        var = film.variance()
    else:
        var = bounded_variance(film, expected, np.asarray(sample_bound, np.float64))
    z = z_scores(mean, var, expected)
    if skip_pixels is not None:
        z = np.where(skip_pixels[..., None], 0.0, z)
    n = mean[..., 0].size
    with np.errstate(divide="ignore", invalid="ignore"):
        z_mean = (mean.mean(axis=(0, 1)) - expected.mean(axis=(0, 1))) / np.sqrt(
            var.sum(axis=(0, 1)) / n**2
        )
    z_mean = np.where(
        np.isclose(mean.mean(axis=(0, 1)), expected.mean(axis=(0, 1)), rtol=1e-12, atol=0),
        0.0,
        z_mean,
    )
    result = {
        "pass_fraction": float((z <= Z_LIMIT).mean()),
        "worst_z": float(z.max()),
        "z_mean": np.round(z_mean, 2).tolist(),
        "rejected": film.stats["rejected_samples"],
        "finite": bool(np.isfinite(mean).all() and np.isfinite(film.sum_sq).all()),
        "expected_mean": expected.mean(axis=(0, 1)).tolist(),
    }
    assert result["finite"] and result["rejected"] == 0, result
    assert result["pass_fraction"] >= pass_fraction, result
    assert np.all(np.abs(z_mean) <= Z_LIMIT), result
    return result


def image_mean_z(film: Film, expected: float, channel: int = 0) -> float:
    """z of the image mean of one channel (pixels independent: Var = sum(var) / npix^2)."""
    mean, var = film.mean()[..., channel], film.variance()[..., channel]
    return float((mean.mean() - expected) / np.sqrt(var.sum() / mean.size**2))


def film_images(film: Film) -> dict[str, np.ndarray]:
    """Every per-pixel image a full film gives, by name: what two renders compare."""
    return {
        "mean": film.mean(),
        "variance": film.variance(),
        "alpha": film.alpha(),
        "depth": film.depth(),
        "normal": film.normal(),
        "counts": film.sample_counts(),
    }


def assert_finite_film(film: Film) -> None:
    """No NaN or Inf anywhere in the film's accumulators."""
    for name, arr in film.accumulators().items():
        assert np.isfinite(arr).all(), (name, int((~np.isfinite(arr)).sum()))
