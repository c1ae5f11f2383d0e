"""adaptive.py's decisions on synthetic moments, where the right answer is known.

- A pixel's own samples never enter its shape (the unbiasedness argument rests on it).
- Cross-validation: with no signal (every pixel the same distribution) it keeps uniform
  sampling; with a real two-level variance it finds the optimum's gain, mean(v)/mean(sqrt(v))^2.
- samples_to_add meets the predicted target, respects the cap and the growth limit.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import adaptive as adaptive_module
from ember.kernel.adaptive import (
    Moments,
    allocation_from_pilot,
    neighbour_mean,
    relative_variances,
    samples_to_add,
)


def moments(samples: np.ndarray) -> Moments:
    """Moments of (P, n) grey samples (the same value in all three channels)."""
    s = np.repeat(samples[:, :, None], 3, axis=2)
    return Moments(np.full(len(samples), samples.shape[1], float), s.sum(1), (s * s).sum(1))


def pilot_of(samples: np.ndarray) -> tuple[Moments, Moments]:
    """The pilot and its odd-indexed half, as render.py splits them."""
    return moments(samples), moments(samples[:, 1::2])


@pytest.mark.parametrize("shape", [(1, 1), (1, 5), (4, 3), (7, 7)])
def test_neighbour_mean_leaves_the_pixel_out(shape) -> None:
    rng = np.random.default_rng(1)
    img = rng.random(shape)
    base = neighbour_mean(img)
    for i in range(shape[0]):
        for j in range(shape[1]):
            bumped = img.copy()
            bumped[i, j] += 1e6
            again = neighbour_mean(bumped)
            if img.size > 1:
                assert again[i, j] == base[i, j]  # its own value is not used, even at a border
    if img.size > 1:
        h, w = shape
        i, j = min(1, h - 1), min(1, w - 1)
        nb = [
            img[a, b]
            for a in range(i - 1, i + 2)
            for b in range(j - 1, j + 2)
            if (a, b) != (i, j) and 0 <= a < h and 0 <= b < w
        ]
        assert base[i, j] == pytest.approx(np.mean(nb))
    else:  # a single pixel has no neighbours: the image-wide fallback is itself
        assert base[0, 0] == img[0, 0]


def test_a_pixels_shape_ignores_its_own_samples() -> None:
    rng = np.random.default_rng(2)
    h, w, n = 6, 5, 16
    samples = rng.exponential(1.0, (h * w, n))
    rel, _ = relative_variances(moments(samples), h, w)
    samples[13, 3] = 1e4  # a firefly in pixel 13
    again, own = relative_variances(moments(samples), h, w)
    assert again[13] == rel[13]
    assert again[12] > 10 * rel[12]  # its neighbours see it
    assert own[13] > 10 * again[13]  # the cross-validation's own-sample score does


def test_cross_validation_keeps_uniform_sampling_without_signal() -> None:
    rng = np.random.default_rng(3)
    h = w = 48
    # Heavy-tailed, identical in every pixel: any non-uniform shape follows noise only.
    samples = rng.lognormal(0.0, 1.2, (h * w, 16))
    alloc = allocation_from_pilot(*pilot_of(samples), np.full(h * w, 3.0), h, w)
    assert alloc.predicted_gain < 1.05
    spread = alloc.shape.max() / alloc.shape.min()
    assert alloc.shrinkage < 0 or spread < 2.0, (alloc.shrinkage, spread)


def test_cross_validation_finds_a_real_variance_structure() -> None:
    rng = np.random.default_rng(4)
    h = w = 48
    sigma = np.where(np.arange(w) < w // 2, 1.0, 10.0)  # left half 1, right half 10: v 1 : 100
    mean = 5.0
    samples = mean + sigma[None, :, None] * rng.standard_normal((h, w, 32))
    v = sigma**2 / (mean**2 + 1e-2)
    ideal = np.mean(v) / np.mean(np.sqrt(v)) ** 2  # 1.67 for v = 1 : 100 over equal halves
    alloc = allocation_from_pilot(*pilot_of(samples.reshape(h * w, 32)), np.ones(h * w), h, w)
    assert alloc.shrinkage == 1.0
    assert alloc.predicted_gain == pytest.approx(ideal, rel=0.1)
    left, right = alloc.shape.reshape(h, w)[:, 2:6], alloc.shape.reshape(h, w)[:, -6:-2]
    assert np.median(right) / np.median(left) == pytest.approx(10.0, rel=0.2)


def test_samples_to_add_meets_the_prediction_within_cap_and_growth() -> None:
    rng = np.random.default_rng(5)
    p = 1000
    shape = rng.uniform(0.5, 2.0, p)
    rel_var = shape**2  # the shape is the optimum for these variances
    done = np.full(p, 16)
    add = samples_to_add(shape, done, rel_var, 0.05, 4096, growth=1000.0)
    n = done + add
    assert (rel_var / n).mean() <= 0.05**2
    assert (rel_var / np.maximum(n - 1, 1)).mean() > 0.05**2 * 0.98  # not far beyond it
    assert np.corrcoef(n, shape)[0, 1] > 0.99
    capped = samples_to_add(shape, done, rel_var, 1e-4, 100, growth=1000.0)
    assert (done + capped).max() == 100
    slow = samples_to_add(shape, done, rel_var, 0.05, 4096, growth=2.0)
    assert (done + slow).sum() <= 2.0 * done.sum() and slow.sum() > 0
    assert not samples_to_add(shape, np.full(p, 100), rel_var, 1e-4, 100, 4.0).any()


@pytest.mark.parametrize("shape", [(10, 7), (1, 9), (7, 1)])
def test_relative_variances_in_bands_equal_the_whole_image(shape, monkeypatch) -> None:
    rng = np.random.default_rng(6)
    h, w = shape
    m = moments(rng.exponential(1.0, (h * w, 8)))
    monkeypatch.setattr(adaptive_module, "BAND_ROWS", 10_000)
    whole = relative_variances(m, h, w)
    monkeypatch.setattr(adaptive_module, "BAND_ROWS", 3)
    banded = relative_variances(m, h, w)
    for x, y in zip(whole, banded, strict=True):
        np.testing.assert_array_equal(x, y)
