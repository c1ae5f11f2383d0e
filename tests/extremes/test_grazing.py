"""Grazing and near-contact configurations (issue 5).

pdf_w = pdf_A d^2 / |cos theta_l| blows up when the light is seen edge-on (cos -> 0) or almost
touched (d -> 0). Every case must stay finite and match the closed form:
- a light hovering 1e-1..1e-5 m above the plane seen from 1..2 m away: emitter and receiver both
  at grazing angles (E ~ h^2), and a vertical light whose top is 1e-2 rad above the receivers'
  horizon (cos theta_s -> 0): Lambert's polygon formula, 5 sigma per pixel and image mean;
- a light almost touching the plane (1e-2..1e-6 m), as an area light and as a two-sided mesh
  emitter: Lambert under and around it;
- camera rays meeting a floor at grazing angles down to 1e-5 rad under a white sky: with BSDF
  sampling every sample is exactly rho L (floor) or L (sky), so each pixel must equal
  alpha rho L + (1 - alpha) L to rounding; NEE and MIS within 5 sigma on the floor pixels.
"""

from __future__ import annotations

import numpy as np
import pytest
from direct_scenes import (
    Emitter,
    View,
    assert_finite_film,
    check_image,
    direct_scene,
    expected_direct,
    pixels_touching_rect,
    square,
)

from ember.kernel import Camera, Materials, Mesh, RenderSettings, Scene, render, scenes

RADIANCE = np.array([1.0, 0.8, 0.6])
STRATEGIES = [
    ("nee", "solid_angle"),
    ("nee", "area"),
    ("mis", "solid_angle"),
    ("mis", "area"),
    ("bsdf", "area"),
]


def bound(strategy: str, emitters: list[Emitter]) -> np.ndarray | None:
    """An upper bound on one sample (direct_scenes.bounded_variance: judges zero-variance
    pixels). BSDF: rho L on the plane, L on a mesh emitter seen from above. MIS with one light
    and the power heuristic: the BSDF part is rho L w_b <= rho L and the NEE part
    f L cos w_l / p_l = f L cos p_l / (p_l^2 + p_b^2) <= f L cos / (2 p_b) = rho L / 2, so 2 L
    bounds both (rho < 1). NEE alone (1 / pdf) is unbounded: None."""
    if strategy == "nee":
        return None
    peak = np.max([e.radiance for e in emitters], axis=0)
    return peak if strategy == "bsdf" else 2.0 * peak


def settings(strategy: str, sampling: str, seed: int, samples: int | None = None):
    spp = samples or (1024 if strategy == "bsdf" else 256)
    return RenderSettings(
        samples=spp, max_bounces=0, strategy=strategy, light_sampling=sampling, seed=seed
    )


@pytest.mark.parametrize(("strategy", "sampling"), STRATEGIES)
@pytest.mark.parametrize("height", [1e-1, 1e-3, 1e-5])
def test_light_edge_on_to_distant_receivers(height: float, strategy: str, sampling: str) -> None:
    """A 1 m square light at `height`, facing down; receivers 1..2 m from its centre see it at
    cos theta_l ~ cos theta_s ~ height / distance, down to 5e-6 (E / L ~ 1e-11)."""
    if strategy == "bsdf" and height < 1e-2:
        pytest.skip("BSDF sampling hits a light under 1e-3 rad high with odds ~1e-7")
    emitters = [Emitter(square((0.0, 0.0), 0.5, height), RADIANCE * 1e-2 / height**2)]
    view = View((1.5, 0.0), 0.5, 0.5, 8, 8)
    film = render(direct_scene(emitters, view), settings(strategy, sampling, seed=21))
    check_image(film, expected_direct(emitters, view), sample_bound=bound(strategy, emitters))


@pytest.mark.parametrize(("strategy", "sampling"), STRATEGIES[:4])
def test_light_just_above_the_receivers_horizon(strategy: str, sampling: str) -> None:
    """A vertical 2 m x 0.02 m light facing -x, 2 m away, its lower edge 1e-4 m above the plane:
    the receivers see it between 5e-5 and 1e-2 rad above their horizon (cos theta_s -> 0)."""
    x, z0, z1 = 2.5, 1e-4, 2e-2
    light = np.array([[x, -1.0, z0], [x, -1.0, z1], [x, 1.0, z1], [x, 1.0, z0]])
    normal = np.cross(light[1] - light[0], light[2] - light[0])
    assert normal[0] < 0  # faces the receivers at x < 2.5
    emitters = [Emitter(light, RADIANCE * 1e3)]
    view = View((0.0, 0.0), 0.5, 0.5, 8, 8)
    film = render(direct_scene(emitters, view), settings(strategy, sampling, seed=22))
    check_image(film, expected_direct(emitters, view))


# ---- near contact ----------------------------------------------------------------------------

# The light's rim lies on pixel edges (pixels 0.25 m wide). Next to the rim E changes over
# ~height: a midpoint rule misses that (32 x 32 points put the rim pixels 36x too dark at 1e-4
# m), so the oracle integrates each pixel with tanh-sinh quadrature. The renderer meets the same
# problem: the part of a rim pixel within `height` of the rim carries much of its value, and 256
# uniform samples land there with odds 256 h / 0.25 (0.1 at 1e-4 m): its sample variance is
# then meaningless, so rim pixels are left to the image-mean test, and the pixels under the light
# (E = pi L (1 - O(h)), the nearest light point at distance h) and around it are tested per pixel.
CONTACT_VIEW = View((0.0, 0.0), 1.0, 1.0, 8, 8)
RIM = pixels_touching_rect(CONTACT_VIEW, (-0.5, -0.5), (0.5, 0.5))


def contact_strategies(height: float) -> list[tuple[str, str]]:
    """NEE alone under a light almost touching the plane is heavy-tailed with either sampler:
    the light fills more than MAX_SPHERICAL_AREA (6.22 sr) of the hemisphere, so the spherical
    sampler falls back to area sampling, whose samples mostly land ~0.5 m away with cos ~ h / 0.5
    (measured at 1e-4 m: the pixels under the light read ~0.01 instead of 0.5 at 256 spp, and
    area sampling already fails at 1e-2 m). MIS (BSDF sampling finds the light) and BSDF alone
    converge; NEE with solid-angle sampling is tested while the light stays below 6.22 sr."""
    pairs = [("mis", "solid_angle"), ("mis", "area"), ("bsdf", "area")]
    return pairs + ([("nee", "solid_angle")] if height >= 1e-2 else [])


CONTACT_CASES = [(h, *pair) for h in (1e-2, 1e-4, 1e-6) for pair in contact_strategies(h)]
# Mesh emitters are occluders in the main BVH: a ray leaving the plane starts 2^-19 x 6 m =
# 1.1e-5 m above it (geometry.spawn, 6 m = the plane's largest coordinate), so an emitter
# hovering lower than that is skipped by BSDF rays (README, Limits; measured at 1e-6 m: MIS
# image mean -1e5 sigma). Area lights are found from the surface point itself (integrator.py).
MESH_CONTACT_CASES = [(h, *pair) for h in (1e-2, 1e-4, 3e-5) for pair in contact_strategies(h)]


@pytest.mark.parametrize(("height", "strategy", "sampling"), CONTACT_CASES)
def test_area_light_almost_touching_the_plane(height: float, strategy: str, sampling: str):
    emitters = [Emitter(square((0.0, 0.0), 0.5, height), RADIANCE)]
    film = render(direct_scene(emitters, CONTACT_VIEW), settings(strategy, sampling, seed=23))
    expected = expected_direct(emitters, CONTACT_VIEW, exact_edges=True)
    check_image(film, expected, sample_bound=bound(strategy, emitters), skip_pixels=RIM)


@pytest.mark.parametrize(("height", "strategy", "sampling"), MESH_CONTACT_CASES)
def test_mesh_emitter_almost_touching_the_plane(height: float, strategy: str, sampling: str):
    """Two-sided and an occluder: the camera sees its radiance inside the footprint, the plane
    around it is lit by its underside."""
    emitters = [Emitter(square((0.0, 0.0), 0.5, height), RADIANCE, two_sided=True)]
    film = render(direct_scene(emitters, CONTACT_VIEW), settings(strategy, sampling, seed=24))
    expected = expected_direct(emitters, CONTACT_VIEW, exact_edges=True)
    check_image(film, expected, sample_bound=bound(strategy, emitters), skip_pixels=RIM)


# ---- grazing camera rays ---------------------------------------------------------------------

FLOOR_ALBEDO = 0.5


def horizon_scene(floor_half: float, eye_height: float, res: int = 16) -> Scene:
    """A floor [-h, h]^2 under a white sky, seen by a camera `eye_height` above it looking at
    the horizon along +y: the lower half of the image meets the floor at angles from ~0.3 rad
    down to eye_height / floor_half."""
    b = scenes.MeshBuilder()
    h = floor_half
    b.quad([-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0], 0)
    m = b.mesh()
    materials = Materials.single((FLOOR_ALBEDO,) * 3)
    cam = scenes.look_at([0.0, -h * 0.999, eye_height], [0.0, 0.0, eye_height])
    camera = Camera(cam, res, res, screen_window=(-0.3, 0.3, -0.3, 0.3), clip_start=1e-6)
    return Scene(
        camera,
        Mesh(m.vertices, m.triangles, m.material_ids),
        materials,
        world_radiance=(1.0, 1.0, 1.0),
    )


HORIZONS = {"1e4m-floor": (1e4, 1.0), "1e2m-floor-eye1e-3": (1e2, 1e-3)}


@pytest.mark.parametrize("case", list(HORIZONS))
def test_grazing_camera_rays_are_exact_with_bsdf_sampling(case: str) -> None:
    floor_half, eye = HORIZONS[case]
    film = render(
        horizon_scene(floor_half, eye),
        RenderSettings(samples=16, max_bounces=0, strategy="bsdf", russian_roulette=False),
    )
    assert_finite_film(film)
    alpha = film.alpha()[..., None]
    # Each sample is rho L on the floor, L in the sky.
    expected = np.broadcast_to(alpha * FLOOR_ALBEDO + (1.0 - alpha), film.mean().shape)
    np.testing.assert_allclose(film.mean(), expected, rtol=1e-12, atol=1e-15)
    assert (film.alpha()[-4:] == 1).all() and (film.alpha()[:4] == 0).all()  # floor and sky
    assert 0 < (film.alpha() == 1).mean() < 1


@pytest.mark.parametrize("strategy", ["nee", "mis"])
@pytest.mark.parametrize("case", list(HORIZONS))
def test_grazing_camera_rays_nee_and_mis(case: str, strategy: str) -> None:
    floor_half, eye = HORIZONS[case]
    film = render(
        horizon_scene(floor_half, eye),
        RenderSettings(samples=256, max_bounces=0, strategy=strategy, seed=25),
    )
    assert_finite_film(film)
    floor = film.alpha() == 1
    mean, var = film.mean()[floor], film.variance()[floor]
    z = np.abs(mean - FLOOR_ALBEDO) / np.sqrt(var)
    assert (z <= 5).mean() >= 0.99, float(z.max())
    z_mean = (mean.mean() - FLOOR_ALBEDO) / np.sqrt(var.sum() / mean.size**2)
    assert abs(z_mean) <= 5, z_mean
