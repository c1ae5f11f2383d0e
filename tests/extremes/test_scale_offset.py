"""Scenes at extreme scales and far from the origin (issue 5).

Oracles: the furnace (tests/oracles.py) is exact with BSDF sampling and no roulette (every sample
equals Le (1 - rho^(n+2)) / (1 - rho)), and within 5 sigma with NEE and MIS; direct light on a
plane matches Lambert's formula; both are invariant under x -> s x + t, since radiance does not
depend on the units. tests/kernel covers offsets 1e4..1e6 m and scale 1e-4; this file adds scales
1e-20..1e20 (before Accel's power-of-two scaling, Embree lost hits below ~1e-9 m and above
~3e12 m), 1e4 with 1e6 m offsets, leak-free slabs of zero thickness, and the smallest separation
of two surfaces that still renders correctly at a given distance from the scene's centre.
"""

from __future__ import annotations

import numpy as np
import pytest
from direct_scenes import (
    Emitter,
    View,
    check_image,
    direct_scene,
    expected_direct,
    image_mean_z,
    square,
)
from oracles import furnace_radiance
from shared_scenes import slab_scene

from ember.kernel import (
    MATERIAL_DIFFUSE,
    Camera,
    Materials,
    Mesh,
    RenderSettings,
    Scene,
    render,
    scenes,
)

LE, RHO = 0.5, 0.8
SCALES = [1e-20, 1e-12, 1e-9, 1e-4, 1e4, 1e9, 1e12, 1e20]


def furnace(scale: float, offset=(0.0, 0.0, 0.0), shape: str = "sphere", resolution: int = 8):
    return scenes.furnace(
        RHO, LE, resolution=resolution, offset=offset, scale=scale, shape=shape, subdivisions=3
    )


@pytest.mark.parametrize("shape", ["cube", "sphere"])
@pytest.mark.parametrize("scale", SCALES)
def test_bsdf_furnace_is_exact_at_every_scale(scale: float, shape: str) -> None:
    film = render(
        furnace(scale, shape=shape),
        RenderSettings(
            samples=4, max_bounces=8, diffuse_bounces=8, strategy="bsdf", russian_roulette=False
        ),
    )
    np.testing.assert_allclose(film.mean(), furnace_radiance(LE, RHO, 8), rtol=1e-12, atol=0)
    assert (film.alpha() == 1.0).all()  # no camera ray escaped through a crack


MOVED = {
    "1e6m-scale1e4": ((1e6, -1e6, 1e6), 1e4),
    "1e6m-scale1e-4": ((1e6, -1e6, 1e6), 1e-4),
    "1e18m-scale1e9": ((1e18, 0.0, -1e18), 1e9),
}


@pytest.mark.parametrize("shape", ["cube", "sphere"])
@pytest.mark.parametrize("case", list(MOVED))
def test_bsdf_furnace_is_exact_moved_and_scaled(case: str, shape: str) -> None:
    offset, scale = MOVED[case]
    film = render(
        furnace(scale, offset, shape),
        RenderSettings(
            samples=4, max_bounces=8, diffuse_bounces=8, strategy="bsdf", russian_roulette=False
        ),
    )
    # The float64 vertices themselves are rounded at 1e6 m (ulp 1.2e-10 m = 1e-6 of 1e-4 m):
    # the furnace does not care where exactly its walls are, only that they are closed.
    np.testing.assert_allclose(film.mean(), furnace_radiance(LE, RHO, 8), rtol=1e-12, atol=0)
    assert (film.alpha() == 1.0).all()


@pytest.mark.parametrize("strategy", ["nee", "mis"])
@pytest.mark.parametrize(("scale", "offset"), [(1e-12, 0.0), (1e4, 1e6), (1e12, 0.0), (1e-4, 1e6)])
def test_nee_and_mis_furnace_at_extreme_scales(strategy: str, scale: float, offset: float):
    film = render(
        furnace(scale, (offset, offset, -offset)),
        RenderSettings(samples=256, max_bounces=3, strategy=strategy, seed=11),
    )
    assert film.stats["rejected_samples"] == 0 and np.isfinite(film.mean()).all()
    z = image_mean_z(film, furnace_radiance(LE, RHO, 3))
    assert abs(z) <= 5.0, z


LAMBERT_TRANSFORMS = {
    "scale1e4": ((0.0, 0.0, 0.0), 1e4),
    "1e6m-scale1e4": ((1e6, -1e6, 1e6), 1e4),
    "scale1e-9": ((0.0, 0.0, 0.0), 1e-9),
    "scale1e12": ((0.0, 0.0, 0.0), 1e12),
    "1e5m-scale1e-4": ((1e5, 1e5, -1e5), 1e-4),
}


@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
@pytest.mark.parametrize("transform", list(LAMBERT_TRANSFORMS))
def test_lambert_irradiance_is_scale_and_translation_invariant(transform: str, strategy: str):
    """A unit square light at height 1 (one-sided area light) and a two-sided emissive mesh
    quad beside it, over the plane; the oracle is computed in unit coordinates."""
    offset, scale = LAMBERT_TRANSFORMS[transform]
    emitters = [
        Emitter(square((0.0, 0.0), 0.5, 1.0), np.array([2.0, 1.0, 0.5])),
        Emitter(square((2.5, 0.0), 0.5, 0.7)[::-1], np.array([1.0, 1.5, 2.0]), two_sided=True),
    ]
    view = View((0.8, 0.0), 1.2, 1.2, 8, 8)
    film = render(
        direct_scene(emitters, view, offset=offset, scale=scale),
        RenderSettings(
            samples=1024 if strategy == "bsdf" else 256, max_bounces=0, strategy=strategy, seed=12
        ),
    )
    check_image(film, expected_direct(emitters, view))


# ---- thin slabs ------------------------------------------------------------------------------


@pytest.mark.parametrize("offset", [0.0, 1e4, 1e6])
@pytest.mark.parametrize("relative_thickness", [0.0, 2.0**-24, 1e-7])
@pytest.mark.parametrize("strategy", ["bsdf", "mis"])
def test_slab_thinner_than_float32_resolution_does_not_leak(
    strategy: str, relative_thickness: float, offset: float
) -> None:
    """Even a slab whose two faces coincide (thickness 0) or round to one float32 plane blocks
    every shadow and bounce ray: a ray must cross some face to get through, and Embree's
    watertight test never lets it slip between two triangles of a closed mesh."""
    thickness = relative_thickness * 8.0
    scene = slab_scene(thickness, np.array([offset, -offset, offset]), resolution=8)
    film = render(scene, RenderSettings(samples=32, max_bounces=3, strategy=strategy, seed=13))
    assert film.stats["rejected_samples"] == 0
    assert (film.alpha() == 1).all()
    assert film.stats["rays"]["shadow"] > 0
    assert (film.mean() == 0).all(), float(film.mean().max())


# ---- smallest resolvable separation ----------------------------------------------------------

DECAL_ALBEDO, FLOOR_ALBEDO = 0.9, 0.2


def decal_scene(distance: float, gap: float, offset: float = 0.0) -> Scene:
    """A 1 m decal at height `gap` over a 2 m floor, seen from above under a white sky, at
    `distance` (along all three axes) from the scene's bounding-box centre: a speck of geometry
    at -distance moves the centre. Every camera ray should hit the decal: pixel = 0.9 exactly
    (BSDF sampling, the bounce escapes to the sky)."""
    b = scenes.MeshBuilder()
    c = np.array([distance, distance, distance]) if distance > 0 else np.zeros(3)
    b.quad(c + [-1, -1, 0], c + [1, -1, 0], c + [1, 1, 0], c + [-1, 1, 0], 0)
    h = 0.5
    b.quad(c + [-h, -h, gap], c + [h, -h, gap], c + [h, h, gap], c + [-h, h, gap], 1)
    if distance > 0:
        s = 1e-3 * distance
        b.add(-c + [[0, 0, 0], [s, 0, 0], [0, s, 0]], [[0, 1, 2]], 0)
    m = b.mesh()
    mesh = Mesh(m.vertices + offset, m.triangles, m.material_ids)
    materials = Materials(
        np.full(2, MATERIAL_DIFFUSE),
        np.array([[FLOOR_ALBEDO] * 3, [DECAL_ALBEDO] * 3]),
        np.zeros((2, 3)),
    )
    cam = np.eye(4)
    cam[:3, 3] = c + [0.0, 0.0, 1.0] + offset
    camera = Camera(
        cam, 16, 16, projection="orthographic", screen_window=(-0.45, 0.45, -0.45, 0.45)
    )
    return Scene(camera, mesh, materials, world_radiance=(1.0, 1.0, 1.0))


def decal_wrong_fraction(distance: float, gap: float, offset: float = 0.0) -> float:
    film = render(
        decal_scene(distance, gap, offset),
        RenderSettings(samples=4, max_bounces=1, strategy="bsdf", russian_roulette=False),
    )
    return float((np.abs(film.mean() - DECAL_ALBEDO) > 1e-12).mean())


def float32_ulp(x: float) -> float:
    return float(np.spacing(np.float32(x)))


@pytest.mark.parametrize("distance", [0.0, 1.0, 1e2, 1e4, 1e5])
def test_two_surfaces_over_one_float32_ulp_apart_are_resolved(distance: float) -> None:
    """Measured (README, Limits): a decal 1.5 float32 ulps (of its coordinate, ~its distance
    from the scene's centre) above a floor always shows, at any distance; the absolute position
    does not matter (the same at a 1e6 m offset): the kernel re-centres in float64."""
    ulp = float32_ulp(max(distance, 1.0))
    assert decal_wrong_fraction(distance, 1.5 * ulp) == 0.0
    assert decal_wrong_fraction(distance, 1.5 * ulp, offset=1e6) == 0.0


@pytest.mark.parametrize("distance", [1.0, 1e4])
def test_two_surfaces_under_one_float32_ulp_apart_merge(distance: float) -> None:
    """Power check of the test above: 0.5 ulp apart, both planes round to one float32 plane
    and the floor shows through (at exactly 1 ulp it depends on round-half-even ties: measured
    merged at 1e2..1e5, resolved at 1), so the limit is a real one, not a blind test."""
    assert decal_wrong_fraction(distance, 0.5 * float32_ulp(distance)) > 0.1
