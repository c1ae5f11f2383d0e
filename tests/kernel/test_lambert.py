"""Direct lighting of a diffuse plane against Lambert's polygon formula (issue 2, criterion 2).

Oracle: the irradiance of a Lambertian polygon emitter of radiance L at a point p with normal n is
E = (L/2) sum_i theta_i (n . u_i) (Lambert 1760; Arvo 1995, "Applications of irradiance tensors",
eq. 2), after clipping the polygon to the receiver's upper half-space. The
receiver of albedo rho then leaves radiance rho E / pi. Pixels are box-filtered, so the expected
pixel value is that closed form averaged over a sub-pixel grid of the pixel's footprint on the
plane (an orthographic camera looks straight down). max_bounces = 0 with black emitters counts
direct light only. Each strategy's image must match per pixel within 5 sigma (sigma from the
film's own variance) in at least 99% of pixel-channels, and its image mean within 5 sigma; the same
when the whole scene is moved by 1e4..1e6 m or scaled by 1e-4.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

# The oracle itself lives in tests/oracles.py (shared with tests/extremes).
from oracles import irradiance_over_radiance

from ember.kernel import (
    MATERIAL_DIFFUSE,
    AreaLights,
    Camera,
    Materials,
    Mesh,
    RenderSettings,
    Scene,
    render,
    scenes,
)

RADIANCE = np.array([2.0, 1.0, 0.5])  # emitter radiance per channel
ALBEDO = np.array([0.5, 0.7, 0.9])  # receiver albedo per channel
RECEIVER_HALF = 6.0  # receiver plane z = 0 spans [-6, 6]^2: larger than anything in view
CAMERA_HEIGHT = 3.0
Z_LIMIT = 5.0
PASS_FRACTION = 0.99
SUBPIXEL = 4  # oracle points per pixel side (the closed form is smooth inside the view)

# Unit square at height 1 centred over the origin, emitting downwards (towards the receiver):
# its corners are clockwise seen from above, so (v1 - v0) x (v2 - v0) points along -z.
SQUARE = np.array([[-0.5, -0.5, 1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.5, -0.5, 1.0]])
# A tilted triangle whose lowest corner dips below the receiver plane: its horizon clip matters at
# every receiver point; it faces down-and-sideways, so part of the plane lies behind it (E = 0).
TILTED = np.array([[-0.2, 0.9, 1.3], [0.8, -0.2, 0.9], [-1.0, -0.6, -0.3]])


@dataclass(frozen=True)
class View:
    """Orthographic camera footprint on the receiver: centre (x, y), half-width, pixels."""

    centre: tuple[float, float]
    half: float
    res: int

    def footprint_points(self, sub: int) -> np.ndarray:
        """(res*sub, res*sub, 3) sub-pixel points; row 0 is the top of the image (+y)."""
        g = (np.arange(self.res)[:, None] + (np.arange(sub)[None, :] + 0.5) / sub).ravel()
        g /= self.res
        xs = self.centre[0] - self.half + 2 * self.half * g
        ys = self.centre[1] + self.half - 2 * self.half * g
        x, y = np.meshgrid(xs, ys)
        return np.stack([x, y, np.zeros_like(x)], axis=-1)


def expected_image(emitters: list[np.ndarray], two_sided: bool, view: View) -> np.ndarray:
    """(res, res, 3) box-filtered pixel radiance rho E / pi from the closed form."""
    pts = view.footprint_points(SUBPIXEL)
    flat = pts.reshape(-1, 3)
    e = sum(irradiance_over_radiance(poly, flat, two_sided) for poly in emitters)
    e = e.reshape(view.res, SUBPIXEL, view.res, SUBPIXEL).mean(axis=(1, 3))
    return e[..., None] * (ALBEDO * RADIANCE / np.pi)


def fan(poly: np.ndarray) -> np.ndarray:
    """(K-2, 3, 3) triangle fan of a convex polygon, keeping its orientation."""
    return np.array([[poly[0], poly[i], poly[i + 1]] for i in range(1, poly.shape[0] - 1)])


def build_scene(
    emitters: list[np.ndarray],
    two_sided: bool,
    view: View,
    offset: np.ndarray,
    scale: float,
) -> Scene:
    """Receiver plane + emitters (area lights, or an emissive black mesh when two-sided), with
    everything (camera included) mapped by x -> x * scale + offset."""
    b = scenes.MeshBuilder()
    h = RECEIVER_HALF
    b.quad([-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0], 0)
    tris = np.concatenate([fan(p) for p in emitters])
    if two_sided:
        for tri in tris:
            b.add(tri, [[0, 1, 2]], 1)
    m = b.mesh()
    mesh = Mesh(m.vertices * scale + offset, m.triangles, m.material_ids)
    materials = Materials(
        kind=np.full(2, MATERIAL_DIFFUSE),
        albedo=np.array([ALBEDO, np.zeros(3)]),
        emission=np.array([np.zeros(3), RADIANCE]),
    )
    if two_sided:
        lights = AreaLights()
    else:
        lights = AreaLights(tris * scale + offset, np.tile(RADIANCE, (tris.shape[0], 1)))
    world_from_camera = np.eye(4)  # looks down -z with +y up: image rows run along -y
    world_from_camera[:3, 3] = np.array([*view.centre, CAMERA_HEIGHT]) * scale + offset
    half = view.half * scale
    camera = Camera(
        world_from_camera,
        view.res,
        view.res,
        projection="orthographic",
        screen_window=(-half, half, -half, half),
        clip_start=1e-3 * scale,
    )
    return Scene(camera=camera, mesh=mesh, materials=materials, area_lights=lights)


@dataclass(frozen=True)
class Case:
    emitters: list[np.ndarray]
    two_sided: bool
    view: View


# Views stay away from the tilted triangle's contact line with the plane, where the closed form
# jumps (0 behind the emitter, large in front) and NEE's cos/d^2 estimator is heavy-tailed.
CASES = {
    "square": Case([SQUARE], False, View((0.0, 0.0), 1.5, 24)),
    "tilted-triangle": Case([TILTED], False, View((0.6, 0.6), 0.9, 24)),
    # The mesh emitter is visible from above: look at the lit plane beside it.
    "mesh-square": Case([SQUARE], True, View((1.5, 0.0), 0.9, 24)),
    "mesh-tilted-triangle": Case([TILTED[::-1]], True, View((1.2, 1.2), 0.7, 24)),
}
SAMPLES = {"bsdf": 1024, "nee": 256, "mis": 256}
TRANSFORMS = {
    "origin": (np.zeros(3), 1.0),
    "1e4m": (np.array([1e4, -0.7e4, 0.3e4]), 1.0),
    "1e5m": (np.array([-1e5, 0.4e5, 0.9e5]), 1.0),
    "1e6m": (np.array([1e6, 1e6, -0.5e6]), 1.0),
    "scale1e-4": (np.array([0.3, -0.2, 0.1]), 1e-4),
}


def z_scores(mean: np.ndarray, var: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """|mean - expected| / sigma; a pixel whose samples were all equal (var 0) and differ from the
    oracle scores inf (BSDF sampling seeing no light where a little is expected)."""
    diff = np.abs(mean - expected)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(diff == 0, 0.0, diff / np.sqrt(var))


def check_against_oracle(
    case: Case, strategy: str, offset: np.ndarray, scale: float, res: int, spp_factor: float = 1
) -> dict:
    """strategy: "bsdf", "nee" or "mis", optionally "-area" for area (not solid-angle) NEE."""
    view = replace(case.view, res=res)
    case = replace(case, view=view)
    scene = build_scene(case.emitters, case.two_sided, view, offset, scale)
    strategy, _, area = strategy.partition("-")
    settings = RenderSettings(
        samples=int(SAMPLES[strategy] * spp_factor),
        max_bounces=0,
        strategy=strategy,
        light_sampling="area" if area else "solid_angle",
        seed=7,
        batch_size=1 << 16,
    )
    film = render(scene, settings)
    mean, var = film.mean(), film.variance()
    expected = expected_image(case.emitters, case.two_sided, case.view)
    z = z_scores(mean, var, expected)
    n = mean[..., 0].size
    z_mean = (mean.mean(axis=(0, 1)) - expected.mean(axis=(0, 1))) / np.sqrt(
        var.sum(axis=(0, 1)) / n**2
    )
    result = {
        "pass_fraction": float((z <= Z_LIMIT).mean()),
        "worst_z": float(z.max()),
        "z_mean": z_mean,
        "rejected": film.stats["rejected_samples"],
        "finite": bool(np.isfinite(mean).all()),
    }
    assert result["finite"] and result["rejected"] == 0, result
    assert result["pass_fraction"] >= PASS_FRACTION, result
    assert np.all(np.abs(z_mean) <= Z_LIMIT), result
    return result


@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis", "nee-area", "mis-area"])
@pytest.mark.parametrize("case", list(CASES))
def test_direct_light_matches_lambert(case: str, strategy: str) -> None:
    check_against_oracle(CASES[case], strategy, *TRANSFORMS["origin"], res=24)


@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
@pytest.mark.parametrize("transform", [t for t in TRANSFORMS if t != "origin"])
@pytest.mark.parametrize("case", list(CASES))
def test_direct_light_matches_lambert_moved_and_scaled(
    case: str, transform: str, strategy: str
) -> None:
    """Same oracle, smaller images: precision failures (self-shadowing, leaks, lost light) are
    gross, not subtle."""
    check_against_oracle(CASES[case], strategy, *TRANSFORMS[transform], res=16)


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
@pytest.mark.parametrize("transform", ["origin", "1e6m"])
@pytest.mark.parametrize("case", list(CASES))
def test_direct_light_matches_lambert_high_resolution(
    case: str, transform: str, strategy: str
) -> None:
    """2.8x the pixels and 2x the samples of the default run."""
    check_against_oracle(CASES[case], strategy, *TRANSFORMS[transform], res=40, spp_factor=2)


# ---- the oracle itself -----------------------------------------------------------------------


def test_oracle_unit_square_value() -> None:
    """A unit square at height 1, centred over the point: E = 0.7522747 L (the polygon formula)."""
    e = irradiance_over_radiance(SQUARE, np.zeros((1, 3)), two_sided=False)
    assert e[0] == pytest.approx(0.7522747, abs=5e-8)


def test_oracle_disk_limit() -> None:
    """A regular 4096-gon approaches the on-axis disk: E = pi L r^2 / (r^2 + h^2)."""
    r, h = 0.7, 0.4
    phi = np.linspace(0, 2 * np.pi, 4096, endpoint=False)[::-1]  # clockwise from above: faces -z
    poly = np.column_stack([r * np.cos(phi), r * np.sin(phi), np.full(phi.size, h)])
    e = irradiance_over_radiance(poly, np.zeros((1, 3)), two_sided=False)
    assert e[0] == pytest.approx(np.pi * r * r / (r * r + h * h), rel=1e-5)


def test_oracle_clipped_triangle_against_quadrature() -> None:
    """The clipped, one-sided closed form equals E/L = int cos_p cos_l / d^2 dA over the part of
    the triangle above the horizon, by midpoint quadrature on a fine barycentric grid."""
    n = 600
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = i + j < n - 1  # whole sub-triangles only; the thin diagonal strip is handled below
    b1, b2 = (i[keep] + 1 / 3) / n, (j[keep] + 1 / 3) / n
    b1 = np.concatenate([b1, (i[keep] + 2 / 3) / n])
    b2 = np.concatenate([b2, (j[keep] + 2 / 3) / n])
    diag = np.arange(n)
    b1 = np.concatenate([b1, (diag + 1 / 3) / n])
    b2 = np.concatenate([b2, (n - 1 - diag + 1 / 3) / n])
    v0, v1, v2 = TILTED
    q = v0 + b1[:, None] * (v1 - v0) + b2[:, None] * (v2 - v0)
    normal = np.cross(v1 - v0, v2 - v0)
    d_a = 0.5 * np.linalg.norm(normal) / n**2
    unit_normal = normal / np.linalg.norm(normal)
    for p in ([0.6, 0.6, 0.0], [1.2, -0.3, 0.0], [-0.5, 1.4, 0.0]):
        d = q - np.asarray(p)
        dist = np.linalg.norm(d, axis=1)
        cos_p = d[:, 2] / dist
        cos_l = -(d @ unit_normal) / dist
        above = q[:, 2] > 0
        integrand = np.where(above & (cos_l > 0) & (cos_p > 0), cos_p * cos_l / dist**2, 0.0)
        quadrature = integrand.sum() * d_a
        closed = irradiance_over_radiance(TILTED, np.array([p]), two_sided=False)[0]
        assert closed > 0.05
        assert closed == pytest.approx(quadrature, rel=2e-3)
