"""Point and spot lights of radius r, as Blender and Cycles define them (light/point.h).

A light of intensity I and radius r > 0 has radiance L = I / (pi r^2). Both shapes subtend a
circular cone from a shading point p at distance d from the centre, so where the cone lies above
the receiver's horizon (Lambert, a uniform cone of radiance L: E = pi L sin^2 theta_max cos beta):
- sphere (Soft Falloff off): sin^2 theta_max = r^2 / d^2, E = I cos beta / d^2, as a point light;
- disk facing p (Soft Falloff on, Blender's default): sin^2 theta_max = r^2 / (d^2 + r^2), so
  E = I cos beta / (d^2 + r^2);
- inside a sphere light, the whole hemisphere sees it: E = pi L.
A Lambertian receiver of albedo rho shows rho E / pi. NEE (cone / disk sampling), BSDF sampling
(the ray meets the sphere or disk) and MIS must all match, and the two pdfs MIS combines must be
the same number.
"""

from __future__ import annotations

import numpy as np
import pytest
from direct_scenes import ALBEDO, View, check_image, direct_scene, z_scores

from ember.kernel import PointLights, RenderSettings, Scene, render
from ember.kernel.prepare import PreparedScene

INTENSITY = np.array([3.0, 2.0, 1.0])
VIEW = View((0.0, 0.0), 1.5, 1.5, 8, 8)
STRATEGIES = ["nee", "bsdf", "mis"]


def light_scene(radius: float, soft: bool, height: float = 1.2, **spot) -> Scene:
    base = direct_scene([], VIEW)
    lights = PointLights(
        np.array([[0.3, -0.2, height]]),
        INTENSITY[None],
        radius=[radius],
        soft_falloff=[soft],
        camera_visible=[False],  # as Blender's lights: the camera sees the receiver only
        **spot,
    )
    return Scene(base.camera, base.mesh, base.materials, point_lights=lights)


def expected(radius: float, soft: bool, height: float = 1.2, sub: int = 8) -> np.ndarray:
    """Box-filtered rho E / pi over each pixel (sub x sub midpoints; E is smooth here)."""
    pts = VIEW.points(sub)
    rel = np.array([0.3, -0.2, height]) - pts
    d2 = (rel * rel).sum(axis=-1)
    cos_beta = rel[..., 2] / np.sqrt(d2)
    e = cos_beta / (d2 + radius**2 if soft else d2)
    per_point = e[..., None] * INTENSITY * ALBEDO / np.pi
    h, w = VIEW.res_y, VIEW.res_x
    return per_point.reshape(h, sub, w, sub, 3).mean(axis=(1, 3))


def spp(strategy: str) -> int:
    return 2048 if strategy == "bsdf" else 128


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("soft", [False, True], ids=["sphere", "disk"])
def test_lambert_under_a_light_of_radius(soft: bool, strategy: str) -> None:
    radius = 0.25  # the cone stays above every receiver's horizon (height 1.2)
    settings = RenderSettings(samples=spp(strategy), max_bounces=0, strategy=strategy, seed=3)
    film = render(light_scene(radius, soft), settings)
    check_image(film, expected(radius, soft))


def test_radius_zero_is_the_delta_light() -> None:
    film = render(light_scene(0.0, False), RenderSettings(samples=64, max_bounces=0))
    check_image(film, expected(0.0, False))


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_inside_a_sphere_light_the_whole_sky_is_lit(strategy: str) -> None:
    """Every receiver within 3 m of the centre, 0.5 m above them: E = pi L, the pixel rho L."""
    radius = 3.0
    scene = light_scene(radius, False, height=0.5)
    settings = RenderSettings(samples=spp(strategy), max_bounces=0, strategy=strategy, seed=5)
    film = render(scene, settings)
    radiance = INTENSITY / (np.pi * radius**2)
    want = np.broadcast_to(ALBEDO * radiance, film.mean().shape)
    check_image(film, np.array(want))
    if strategy == "bsdf":  # every BSDF ray meets the sphere: exact, noise-free
        np.testing.assert_allclose(film.mean(), want, rtol=1e-5)


@pytest.mark.parametrize("soft", [False, True], ids=["sphere", "disk"])
def test_a_spot_light_of_radius_is_masked_by_its_cone(soft: bool) -> None:
    """A spot pointing straight down with a 40 degree half cone and no blend: pixels wholly
    inside the cone see the unmasked light, those wholly outside see nothing (the pixels the
    cone's edge crosses, blurred by the 0.1 m radius, are left out)."""
    cone = {"spot_direction": [[0.0, 0.0, -1.0]], "cos_half_angle": [np.cos(np.radians(40))]}
    settings = RenderSettings(samples=256, max_bounces=0, seed=7)
    film = render(light_scene(0.1, soft, **cone), settings)
    corners = VIEW.points(2).reshape(VIEW.res_y, 2, VIEW.res_x, 2, 3)
    rel = corners - np.array([0.3, -0.2, 1.2])
    angle = np.degrees(np.arccos(-rel[..., 2] / np.linalg.norm(rel, axis=-1)))
    inside = (angle < 32).all(axis=(1, 3))
    outside = (angle > 48).all(axis=(1, 3))
    assert inside.sum() >= 4 and outside.sum() >= 4
    z = z_scores(film.mean()[inside], film.variance()[inside], expected(0.1, soft)[inside])
    assert z.max() < 5.0, z.max()
    assert (film.mean()[outside] == 0).all()


@pytest.mark.parametrize("soft", [False, True], ids=["sphere", "disk"])
def test_sampled_pdf_equals_the_pdf_a_bsdf_ray_finds(soft: bool) -> None:
    """NEE's pdf of each sampled direction equals the one the light reports when a ray from the
    same point along it meets the light (what MIS weighs the BSDF strategy's hit with)."""
    ps = PreparedScene(light_scene(0.25, soft), RenderSettings())
    points = ps.lights.points
    rng = np.random.default_rng(2)
    n = 50_000
    p = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.zeros(n)]).astype(np.float32)
    p = (p - ps.frame.centre[:, None]) * ps.frame.scale
    ls = ps.lights.sample(p.astype(np.float32), rng.random((2, n)).astype(np.float32), None)
    assert ls.valid.all() and not ls.is_delta.any()
    hit, k, le, pdf = points.intersect(p, ls.wi, np.full(n, 1e30, np.float32), camera=False)
    assert hit.size > 0.999 * n  # every sampled direction meets the light
    np.testing.assert_allclose(pdf, ls.pdf[hit], rtol=1e-4)
    np.testing.assert_allclose(le, ls.le[:, hit], rtol=1e-6)  # ... and the same radiance
