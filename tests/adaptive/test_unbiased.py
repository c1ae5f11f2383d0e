"""Adaptive sampling keeps every pixel's mean unbiased, where deciding from its own samples would
not (issue 4: "a pixel's mean never depends on the noise of its own samples").

Oracle: the Renderer runs its real adaptive loop on a synthetic integrand with a known mean and
variance per pixel: a sample is H with probability q_i, else 0 (the shape of rare bright paths),
q_i = 0.1 in the left half of the image and 0.5 in the right (so the allocation is not uniform),
drawn from the kernel's sampler keyed on (pixel, sample). With the true variances, the error of
the image mean, sum_i (m_i - mu_i) / P, is N(0, sum_i sigma_i^2 / n_i / P^2) when the counts are
independent of each pixel's own samples and the samples are independent (z-test). With the Sobol
pattern a pixel's samples are stratified, so that sigma is an upper bound: the image mean is
unbiased too (any count of an Owen-scrambled sequence is, each point being uniform, and a
pixel's count never depends on its own scramble) and the z-test is conservative.

The test has power: the same loop deciding from each pixel's *own* pilot variance (a pixel whose
pilot drew no bright sample looks noise-free, keeps its few samples, and stays dark) measured
z = -7.8 .. -9.2 over 5 seeds with independent samples, and is asserted to fail; Ember's rule
gave |z| < 1 in 12 seeds.
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from ember.kernel import Renderer, RenderSettings, scenes
from ember.kernel import adaptive as adaptive_module
from ember.kernel.integrator import BatchResult

# The module, not the function ember.kernel.render that the package exports under its name.
render_module = importlib.import_module("ember.kernel.render")
workers_module = importlib.import_module("ember.kernel.workers")

RES = 48
BRIGHT = 50.0
RARE, COMMON = 0.1, 0.5


def hit_probability(pixel: np.ndarray) -> np.ndarray:
    return np.where(pixel % RES < RES // 2, RARE, COMMON)


def synthetic_batch(
    ps,
    pixel: np.ndarray,
    sample: np.ndarray,
    track_cost=False,
    features=False,
    depth=True,
    normal=True,
) -> BatchResult:
    sampler = ps.sampler
    u = sampler.draw(sampler.pixel_seeds(pixel), sampler.reversed_samples(sample), 0, 1)[0]
    value = np.where(u < hit_probability(pixel), BRIGHT, 0.0)
    n = pixel.size
    return BatchResult(
        pixel=pixel,
        sample=sample,
        radiance=np.repeat(value[:, None], 3, axis=1),
        alpha=np.ones(n),
        depth=np.ones(n),
        normal=np.zeros((n, 3)),
        cost=np.ones(n),
        rays={"camera": n},
        rejected=0,
    )


def image_mean_z(seed: int, monkeypatch, sampler: str = "independent") -> tuple[float, dict]:
    monkeypatch.setattr(workers_module, "trace_batch", synthetic_batch)
    settings = RenderSettings(
        samples=4096, noise_target=0.2, seed=seed, sampler=sampler, workers="threads"
    )
    renderer = Renderer(scenes.cornell_box("large", RES), settings)
    for _ in renderer.passes():
        pass
    film = renderer.film
    pixel = np.arange(RES * RES)
    q = hit_probability(pixel)
    mu, var = BRIGHT * q, BRIGHT**2 * q * (1 - q)
    n = film.count
    error = (film.sum[:, 0] / n - mu).mean()
    sigma = np.sqrt((var / n).sum()) / pixel.size
    return float(error / sigma), film.stats | {"counts": n}


@pytest.mark.parametrize("sampler", ["independent", "sobol"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_adaptive_image_mean_is_unbiased(seed, sampler, monkeypatch) -> None:
    z, stats = image_mean_z(seed, monkeypatch, sampler)
    counts = stats["counts"].reshape(RES, RES)
    left, right = np.median(counts[:, 2 : RES // 2 - 2]), np.median(counts[:, RES // 2 + 2 : -2])
    # Relative variance (1 - q) / q: 9 on the left, 1 on the right: the optimum is 3x.
    assert left > 2.5 * right, "the allocation did not follow the variance"
    assert abs(z) < 4.0, f"image mean off by {z:.2f} sigma"


def test_deciding_from_own_samples_is_detected_as_biased(monkeypatch) -> None:
    """The naive rule, n_i proportional to the square root of pixel i's own pilot variance."""

    def from_own_samples(pilot, half, cost, h, w, should_stop) -> adaptive_module.Allocation:
        rel = adaptive_module.relative_variances(pilot, h, w)[1]
        return adaptive_module.Allocation(adaptive_module.floored_shape(rel, cost), 1.0, 1.0)

    monkeypatch.setattr(render_module, "allocation_from_pilot", from_own_samples)
    z, _ = image_mean_z(1, monkeypatch)
    assert z < -5.0, f"the biased variant was not detected (z = {z:.2f})"
