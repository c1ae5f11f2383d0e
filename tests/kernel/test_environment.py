"""Environment images lighting a scene (kernel/environment.py through the integrator).

Oracle: a Lambertian plane z = 0 under an environment sees the whole upper hemisphere, so its
radiance is rho E / pi with E = integral over z > 0 of L(w) cos(theta) dw, computed here by a
fine midpoint rule over (cos theta, phi) with the same texture lookups. Every strategy (NEE with
importance or uniform sampling, BSDF sampling, MIS) must agree with it (z-tests).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from direct_scenes import ALBEDO, View, check_image, direct_scene
from environments import environment_cases, sky_with_sun

from ember.kernel import Environment, RenderSettings, render
from ember.kernel.environment import EnvironmentEmitter
from ember.kernel.scene import Scene
from ember.kernel.workers import scene_from_wire, scene_to_wire

VIEW = View(res_x=8, res_y=8)


def lit_plane(env: Environment) -> Scene:
    return replace(direct_scene([], VIEW), environment=env)


def plane_irradiance(env: Environment, n: int = 1024) -> np.ndarray:
    """(3,) E on a plane facing +z: midpoints in (cos theta, phi), where dw cos = d(cos^2/2)."""
    em = EnvironmentEmitter(env, 1.0, 1.0)
    t = (np.arange(n) + 0.5) / n  # t = cos^2 theta, uniform: cos theta dw = dt dphi / 2
    phi = 2 * np.pi * (np.arange(2 * n) + 0.5) / (2 * n)
    tt, pp = np.meshgrid(t, phi)
    cos = np.sqrt(tt.ravel())
    sin = np.sqrt(1 - cos**2)
    d = np.stack([sin * np.cos(pp.ravel()), sin * np.sin(pp.ravel()), cos])
    return em.radiance(d).mean(axis=1) * np.pi  # integral of dt dphi / 2 = pi


def settings(**kw) -> RenderSettings:
    return RenderSettings(**{"samples": 256, "max_bounces": 0, "seed": 4, **kw})


@pytest.mark.parametrize("name", ["equirect_linear", "equirect_stretched", "mirror_ball"])
@pytest.mark.parametrize(
    "strategy, sampling",
    [("mis", "importance"), ("nee", "importance"), ("nee", "uniform"), ("bsdf", "importance")],
)
def test_plane_under_environment(name, strategy, sampling):
    # Uniform and BSDF directions find a sun of 1e-3 of the sphere too rarely for per-pixel
    # z-tests at 256 samples (heavy tails): they get a dimmer one.
    bright = sampling == "importance" and strategy != "bsdf"
    env = environment_cases(2000.0 if bright else 2.0)[name]
    expected = np.broadcast_to(ALBEDO * plane_irradiance(env) / np.pi, (8, 8, 3))
    film = render(lit_plane(env), settings(strategy=strategy, environment_sampling=sampling))
    check_image(film, np.ascontiguousarray(expected))


def test_constant_image_is_the_uniform_world():
    """An image of one colour lights like world_radiance of that colour: E = pi L."""
    colour = np.array([0.3, 0.5, 0.8])
    env = Environment(np.tile(colour.astype(np.float32), (4, 8, 1)), strength=np.full(3, 2.0))
    expected = np.broadcast_to(ALBEDO * 2.0 * colour, (8, 8, 3))
    check_image(render(lit_plane(env), settings()), np.ascontiguousarray(expected))
    world = replace(direct_scene([], VIEW), world_radiance=tuple(2.0 * colour))
    check_image(render(world, settings()), np.ascontiguousarray(expected))


def test_camera_sees_the_environment():
    """A ray that leaves the scene returns the image's radiance in its direction: the
    orthographic camera looks down (-z) past nothing."""
    env = environment_cases()["equirect_linear"]
    scene = replace(lit_plane(env), mesh=replace_mesh_empty())
    film = render(scene, settings(samples=4))
    em = EnvironmentEmitter(env, 1.0, 1.0)
    down = em.radiance(np.array([[0.0], [0.0], [-1.0]]))[:, 0]
    np.testing.assert_allclose(film.mean(), np.broadcast_to(down, (8, 8, 3)), rtol=1e-5)
    assert film.stats["rejected_samples"] == 0


def replace_mesh_empty():
    from ember.kernel import Mesh

    return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64))


def test_importance_sampling_beats_uniform_under_a_sun():
    """Per sample (the same rays), NEE variance under a sun-dominated sky is >= 10x lower with
    importance sampling than with uniform directions. The equal-time figure is
    benchmarks/environment.py's."""
    env = Environment(sky_with_sun(width=128, sun_radiance=2e4))
    scene = lit_plane(env)
    variance = {}
    for sampling in ("importance", "uniform"):
        film = render(scene, settings(strategy="nee", environment_sampling=sampling, samples=64))
        variance[sampling] = float(film.variance().mean())
    assert variance["uniform"] >= 10 * variance["importance"], variance


def test_environment_survives_the_wire():
    env = environment_cases()["equirect_cubic_rotated"]
    scene = lit_plane(env)
    back = scene_from_wire(scene_to_wire(scene))
    assert back.environment is not None
    np.testing.assert_array_equal(back.environment.image, env.image)
    np.testing.assert_array_equal(back.environment.texture_from_world, env.texture_from_world)
    assert back.environment.interpolation == "cubic"
