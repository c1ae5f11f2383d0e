"""White furnaces of the closures.

- Multiscatter GGX (a white Glossy BSDF) and the Principled BSDF's white base under its
  dielectric specular layer reflect at least 99% (and at most 101%) of a white furnace at every
  roughness, from normal views down to a grazing 0.15: Cycles' energy compensation and
  layering with our own tables. Below mu ~ 0.1 at low roughness the 32 view nodes of Cycles'
  E table are too coarse for 1% (tested at 0.05 with a wider bound).
- A glass sphere in a uniform white world neither gains nor loses energy: smooth glass renders
  1 to float32 rounding (every sample exactly 1), rough Multiscatter glass within 1%, while
  single-scattering rough glass loses what its missing multiple scattering takes.
- The same through the whole integrator: a Multiscatter GGX sphere under a white world renders
  white, with BSDF sampling and with MIS against the world's light samples.
"""

from __future__ import annotations

import numpy as np
import pytest
from bsdf_cases import albedo, glass, glossy, principled

from ember.kernel import RenderSettings, render
from ember.kernel.scene import MATERIAL_CLOSURES, Camera, Closures, Materials, Mesh, Scene
from ember.kernel.scenes import icosphere, look_at

ROUGHNESS = np.linspace(0, 1, 11)
VIEWS = [1.0, 0.6, 0.3, 0.15]
N = 300_000


@pytest.mark.parametrize("mu", VIEWS)
def test_multiscatter_ggx_reflects_a_white_furnace(mu: float) -> None:
    values = [
        albedo([glossy(r, multiscatter=True)], mu, N, seed=int(r * 100))[0] for r in ROUGHNESS
    ]
    assert min(values) >= 0.99 and max(values) <= 1.01, np.round(values, 4)


@pytest.mark.parametrize("mu", VIEWS)
def test_principled_base_and_specular_reflect_a_white_furnace(mu: float) -> None:
    rows = [principled((1, 1, 1), r) for r in ROUGHNESS]
    values = [albedo(r, mu, N, seed=7 + i)[0] for i, r in enumerate(rows)]
    assert min(values) >= 0.99 and max(values) <= 1.01, np.round(values, 4)


def test_energy_compensation_near_the_horizon() -> None:
    """At mu = 0.05 the table's nodes bound the error to 2% (Cycles' tables alike)."""
    values = [albedo([glossy(r, multiscatter=True)], 0.05, N, seed=3)[0] for r in ROUGHNESS]
    assert min(values) >= 0.98 and max(values) <= 1.02, np.round(values, 4)


def test_single_scattering_ggx_loses_energy_multiscatter_restores_it() -> None:
    """The comparison that matters for Cycles parity: at roughness 0.6 the single-scattering
    lobe reflects 18% less at normal view (the table says 0.824), Multiscatter all of it."""
    single = albedo([glossy(0.6)], 1.0, N)[0]
    multi = albedo([glossy(0.6, multiscatter=True)], 1.0, N)[0]
    assert single == pytest.approx(0.8246, abs=3e-3)
    assert multi == pytest.approx(1.0, abs=3e-3)


def sphere(rows: list[dict], subdivisions: int = 5, resolution: int = 20) -> Scene:
    """A unit sphere with smooth normals, seen whole by an orthographic camera, in a white
    world of radiance 1."""
    v, t = icosphere(subdivisions)
    rows = [{"material": 0, **r} for r in rows]
    mats = Materials(np.array([MATERIAL_CLOSURES]), np.ones((1, 3)), np.zeros((1, 3)),
                     closures=Closures.from_rows(rows))  # fmt: skip
    mesh = Mesh(v, t.astype(np.int32), np.zeros(len(t), np.int32), v[t].astype(np.float32))
    cam = Camera(look_at([0, -4, 0], [0, 0, 0]), resolution, resolution,
                 projection="orthographic", screen_window=(-1.05, 1.05, -1.05, 1.05))  # fmt: skip
    return Scene(camera=cam, mesh=mesh, materials=mats, world_radiance=(1.0, 1.0, 1.0))


# Refraction paths inside a sphere need more bounces than Cycles' defaults leave them.
DEEP = {"max_bounces": 64, "glossy_bounces": 64, "transmission_bounces": 64,
        "russian_roulette": False}  # fmt: skip


def image_mean(film) -> tuple[float, float]:
    m = film.mean()[..., 0]
    return float(m.mean()), float(np.sqrt(film.variance()[..., 0].sum()) / m.size)


@pytest.mark.parametrize("strategy", ["bsdf", "mis"])
def test_smooth_glass_sphere_keeps_a_furnace_exact(strategy: str) -> None:
    """Every path through smooth glass carries weight R / P_R = T / (1 - P_R) = 1 at each
    interface (Fresnel picks the branch): each sample is 1 to float32 rounding of the weights."""
    film = render(sphere([glass(0.0)]), RenderSettings(samples=16, strategy=strategy, **DEEP))
    assert film.stats["rejected_samples"] == 0
    np.testing.assert_allclose(film.mean(), 1.0, atol=2e-7)


def test_rough_glass_sphere_neither_gains_nor_loses_energy() -> None:
    film = render(sphere([glass(0.5, multiscatter=True)]), RenderSettings(samples=128, **DEEP))
    mean, sigma = image_mean(film)
    assert sigma < 3e-3  # a 2% loss would stand out
    assert abs(mean - 1) < 0.01 + 3 * sigma, (mean, sigma)
    single = render(sphere([glass(0.5)]), RenderSettings(samples=64, **DEEP))
    assert image_mean(single)[0] < 0.97  # what multiple scattering adds back


@pytest.mark.parametrize("strategy", ["bsdf", "mis"])
def test_multiscatter_sphere_renders_white(strategy: str) -> None:
    film = render(sphere([glossy(0.6, multiscatter=True)]), RenderSettings(samples=64,
                  strategy=strategy))  # fmt: skip
    hit = film.alpha() > 0.999
    m = film.mean()[..., 0][hit]
    sigma = np.sqrt(film.variance()[..., 0][hit].sum()) / m.size
    assert abs(m.mean() - 1) < 0.01 + 3 * sigma, (m.mean(), sigma)
