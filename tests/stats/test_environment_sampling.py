"""Importance sampling of environment images (kernel/environment.py).

Oracles: Pearson chi^2 of sampled directions against the emitter's own pdf on an equal-area grid
of the sphere (tests/chi2.py), the pdf's integral over the sphere (1), the pdf evaluated at a
sample equal to the one the sample reported, and coverage: wherever the filtered image gives
radiance, the pdf is positive (else NEE alone would be biased).
"""

from __future__ import annotations

import numpy as np
import pytest
from chi2 import Cap, histogram, integrate_cells, pearson_chi2, sidak
from environments import environment_cases, sky_with_sun

from ember.kernel import Environment
from ember.kernel.environment import (
    EnvironmentEmitter,
    equirectangular_direction,
    equirectangular_uv,
    mirror_ball_direction,
    mirror_ball_uv,
)

CASES = environment_cases()
ALPHA = sidak(0.01, len(CASES))
N = 400_000
SPHERE = Cap(-1.0)


def emitter(env: Environment) -> EnvironmentEmitter:
    em = EnvironmentEmitter(env, radiance_scale=1.0, scene_radius=1.0)
    em.pmf = 1.0  # the environment alone: pdfs without a selection probability
    return em


def uniforms(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((2, n)).astype(np.float32)


@pytest.mark.parametrize("name", CASES)
def test_directions_follow_the_pdf(name):
    em = emitter(CASES[name])
    d, pdf = em.sample_directions(uniforms(N, 1))
    valid = pdf > 0
    # float32 directions may land a rounding outside the square (z = -1 - 1 ulp).
    xy = np.clip(SPHERE.to_square(d[:, valid].T.astype(np.float64)), 0, 1 - 1e-12)
    counts, _ = histogram(xy, 32, 64)

    def density(points):  # per unit of the square: dw = 4 pi dx dy on the whole sphere
        w = SPHERE.from_square(points).T.astype(np.float32)
        return em.pdf(w).astype(np.float64) * 4 * np.pi

    # The pdf is piecewise constant on cells the grid's do not align with: 48 x 48 midpoints
    # per grid cell (16 left a bias chi^2 found at 400k samples). Samples a mirror ball draws
    # outside its disk are part of N: the valid ones' density integrates to their fraction.
    expected = integrate_cells(density, 32, 64, ires=48) * N
    result = pearson_chi2(counts, expected)
    assert result.p_value > ALPHA, (name, result)


@pytest.mark.parametrize("name", CASES)
def test_pdf_integrates_to_one(name):
    em = emitter(CASES[name])
    w = SPHERE.from_square(np.random.default_rng(2).random((N, 2))).T.astype(np.float32)
    estimate = em.pdf(w).astype(np.float64) * 4 * np.pi
    # Mirror balls lose the probability of samples drawn outside the disk; the rest sums to 1.
    d, pdf = em.sample_directions(uniforms(N, 3))
    inside = float((pdf > 0).mean())
    sigma = estimate.std() / np.sqrt(N)
    assert abs(estimate.mean() - inside) < 5 * sigma + 1e-6, (estimate.mean(), inside, sigma)


@pytest.mark.parametrize("name", CASES)
def test_sampled_pdf_is_the_looked_up_pdf(name):
    em = emitter(CASES[name])
    d, pdf = em.sample_directions(uniforms(50_000, 4))
    np.testing.assert_allclose(em.pdf(d), pdf, rtol=1e-6)
    assert np.isfinite(pdf).all() and (pdf >= 0).all()


@pytest.mark.parametrize("name", CASES)
def test_pdf_covers_every_lit_direction(name):
    em = emitter(CASES[name])
    w = SPHERE.from_square(np.random.default_rng(5).random((N, 2))).T.astype(np.float32)
    lit = em.radiance(w).sum(axis=0) > 0
    assert lit.any()
    assert (em.pdf(w)[lit] > 0).all()


def test_pdf_follows_radiance_where_it_varies():
    """Importance: the brightest direction (the sun) gets a far higher pdf than the ground."""
    em = emitter(Environment(sky_with_sun()))
    sun = np.array([[np.sin(0.7) * np.cos(0.5)], [np.sin(0.7) * np.sin(0.5)], [np.cos(0.7)]])
    ground = np.array([[0.6], [0.0], [-0.8]])  # off the pole, where the pdf has a 1/sin peak
    ratio_pdf = em.pdf(sun.astype(np.float32))[0] / em.pdf(ground.astype(np.float32))[0]
    ratio_le = em.radiance(sun).sum() / em.radiance(ground).sum()
    assert 0.2 * ratio_le < ratio_pdf < 5 * ratio_le


def test_projections_round_trip():
    uv = np.random.default_rng(6).random((2, 10_000))
    d = equirectangular_direction(uv[0], uv[1])
    np.testing.assert_allclose(np.stack(equirectangular_uv(d)), uv, atol=1e-9)
    d, inside = mirror_ball_direction(uv[0], uv[1])
    back = np.stack(mirror_ball_uv(d[:, inside]))
    np.testing.assert_allclose(back, uv[:, inside], atol=1e-7)


def test_equirectangular_matches_cycles_orientation():
    """Cycles: the image's middle column looks along +X, u = 0.25 along +Y, v = 1 up."""
    d = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0]])
    u, v = equirectangular_uv(d)
    np.testing.assert_allclose(u[:2], [0.5, 0.25], atol=1e-12)
    np.testing.assert_allclose(v, [0.5, 0.5, 1.0, 0.0], atol=1e-12)
