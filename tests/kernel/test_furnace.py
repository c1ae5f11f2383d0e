"""Furnace tests (issue 2, criterion 1): a closed diffuse enclosure of albedo rho emitting Le.

Oracle (tests/oracles.py, Cycles' bounce convention in settings.py): with max_bounces = n (and
as many diffuse bounces: Cycles' default limits diffuse ones to 4) every point has radiance
Le (1 - rho^(n+2)) / (1 - rho), whatever the enclosure's shape. With cosine BSDF sampling, no
NEE and no Russian roulette, every sample carries exactly that value (f cos / pdf = rho at every
bounce and every path reaches the bounce limit), so any deviation beyond float rounding is a bug.
NEE and MIS are noisy there but unbiased: their image mean must lie within 5 sigma, sigma from
the film's own variance. The sphere furnace is used for NEE and MIS because in a cube
cos cos / d^2 is unbounded along the edges (heavy-tailed, the sample variance is unreliable).
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import RenderSettings, render, scenes

LE = 0.5
Z_LIMIT = 5.0


def closed_form(rho: float, bounces: int) -> float:
    """Le (1 - rho^(n+2)) / (1 - rho): n + 1 reflections after the camera hit (Cycles)."""
    return LE * (1.0 - rho ** (bounces + 2)) / (1.0 - rho)


def render_furnace(rho: float, bounces: int, **kw):
    shape = kw.pop("shape", "sphere")
    scene = scenes.furnace(
        rho,
        LE,
        resolution=kw.pop("resolution", 8),
        offset=kw.pop("offset", (0.0, 0.0, 0.0)),
        scale=kw.pop("scale", 1.0),
        shape=shape,
        subdivisions=3,
    )
    film = render(scene, RenderSettings(max_bounces=bounces, diffuse_bounces=bounces, **kw))
    assert film.stats["rejected_samples"] == 0
    assert np.isfinite(film.mean()).all()
    return film


def image_mean_z(film, expected: float) -> float:
    """z of the image mean: pixels are independent, so Var(mean) = sum(var) / npix^2. The three
    channels are identical (grey furnace), so one channel carries all the information."""
    mean, var = film.mean()[..., 0], film.variance()[..., 0]
    return float((mean.mean() - expected) / np.sqrt(var.sum() / mean.size**2))


@pytest.mark.parametrize("shape", ["cube", "sphere"])
@pytest.mark.parametrize("bounces", [0, 1, 3, 8, 20])
@pytest.mark.parametrize("rho", [0.3, 0.8, 0.95])
def test_bsdf_furnace_is_exact(rho: float, bounces: int, shape: str) -> None:
    film = render_furnace(
        rho, bounces, shape=shape, samples=4, strategy="bsdf", russian_roulette=False
    )
    expected = closed_form(rho, bounces)
    np.testing.assert_allclose(film.mean(), expected, rtol=1e-12, atol=0)
    # Every sample equal: the variance is pure rounding.
    assert film.variance().max() <= (1e-12 * expected) ** 2


def test_closed_form_matches_documented_values() -> None:
    """The classic figures count n + 1 reflections, Le (1 - rho^(n+1)) / (1 - rho); ours
    (Cycles') n + 2: shift by one."""
    assert closed_form(0.5, 7) == pytest.approx(0.9980469, abs=1e-7)
    assert closed_form(0.8, 2) == pytest.approx(1.476, abs=1e-9)
    assert closed_form(0.8, 19) == pytest.approx(2.4769416, abs=1e-7)
    assert closed_form(0.5, 0) == pytest.approx(0.75)  # Cycles, measured with bpy 5.3


@pytest.mark.parametrize("bounces", [0, 1, 3, 8])
@pytest.mark.parametrize("rho", [0.3, 0.8, 0.95])
@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_nee_and_mis_furnace_mean(strategy: str, rho: float, bounces: int) -> None:
    film = render_furnace(
        rho, bounces, samples=256, strategy=strategy, russian_roulette=False, seed=3
    )
    z = image_mean_z(film, closed_form(rho, bounces))
    assert abs(z) <= Z_LIMIT, z


@pytest.mark.parametrize("bounces", [0, 3])
@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_area_light_sampling_furnace_mean(strategy: str, bounces: int) -> None:
    """NEE sampling triangle areas (the seed renderer's way) instead of solid angle."""
    film = render_furnace(
        0.8, bounces, samples=256, strategy=strategy, light_sampling="area", seed=10
    )
    z = image_mean_z(film, closed_form(0.8, bounces))
    assert abs(z) <= Z_LIMIT, z


@pytest.mark.slow
@pytest.mark.parametrize("bounces", [0, 3, 8])
@pytest.mark.parametrize("rho", [0.3, 0.8, 0.95])
@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_nee_and_mis_furnace_mean_many_samples(strategy: str, rho: float, bounces: int) -> None:
    """8x the samples of the default test."""
    film = render_furnace(
        rho, bounces, samples=2048, strategy=strategy, russian_roulette=False, seed=8
    )
    z = image_mean_z(film, closed_form(rho, bounces))
    assert abs(z) <= Z_LIMIT, z


@pytest.mark.parametrize(
    ("heuristic", "beta"), [("balance", 2.0), ("power", 1.0), ("power", 3.0), ("power", 0.5)]
)
def test_mis_heuristics_furnace_mean(heuristic: str, beta: float) -> None:
    """In the cube: inside a sphere the light and BSDF pdfs are equal (both cos / pi), so every
    heuristic gives w = 1/2 there. MIS bounds the cube's NEE tail (w_light f cos / pdf_light
    <= rho L / 2 for beta = 2), so its variance estimate is trustworthy."""
    film = render_furnace(
        0.8,
        3,
        shape="cube",
        samples=256,
        strategy="mis",
        heuristic=heuristic,
        mis_power=beta,
        seed=4,
    )
    z = image_mean_z(film, closed_form(0.8, 3))
    assert abs(z) <= Z_LIMIT, z


@pytest.mark.parametrize(("rho", "bounces"), [(0.8, 8), (0.95, 20)])
@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
def test_russian_roulette_is_unbiased(strategy: str, rho: float, bounces: int) -> None:
    film = render_furnace(
        rho, bounces, samples=256, strategy=strategy, russian_roulette=True, seed=5
    )
    expected = closed_form(rho, bounces)
    z = image_mean_z(film, expected)
    assert abs(z) <= Z_LIMIT, z
    if strategy == "bsdf":
        # Roulette really ran: samples differ (a furnace without it is exact).
        assert film.variance()[..., 0].max() > (1e-6 * expected) ** 2


TRANSFORMS = {
    "1e4m": ((1e4, -0.6e4, 0.3e4), 1.0),
    "1e5m": ((-1e5, 0.8e5, 0.2e5), 1.0),
    "1e6m": ((1e6, 1e6, -1e6), 1.0),
    "scale1e-4": ((0.3, 0.1, -0.2), 1e-4),
    "1e5m-scale1e-4": ((1e5, 0.0, 0.0), 1e-4),
}


@pytest.mark.parametrize("shape", ["cube", "sphere"])
@pytest.mark.parametrize("transform", list(TRANSFORMS))
def test_bsdf_furnace_moved_and_scaled(transform: str, shape: str) -> None:
    """Re-centring in float64 keeps the exact furnace exact far from the origin and tiny."""
    offset, scale = TRANSFORMS[transform]
    film = render_furnace(
        0.8,
        8,
        shape=shape,
        offset=offset,
        scale=scale,
        samples=4,
        strategy="bsdf",
        russian_roulette=False,
    )
    np.testing.assert_allclose(film.mean(), closed_form(0.8, 8), rtol=1e-9, atol=0)
    assert (film.alpha() == 1.0).all()  # no camera ray escaped through a crack


@pytest.mark.parametrize("transform", ["1e6m", "scale1e-4"])
@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_nee_and_mis_furnace_moved_and_scaled(strategy: str, transform: str) -> None:
    offset, scale = TRANSFORMS[transform]
    film = render_furnace(
        0.8, 3, offset=offset, scale=scale, samples=256, strategy=strategy, seed=6
    )
    z = image_mean_z(film, closed_form(0.8, 3))
    assert abs(z) <= Z_LIMIT, z
