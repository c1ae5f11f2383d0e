"""The sample patterns (kernel/sampler.py): Owen-scrambled Sobol and independent numbers.

- The unscrambled table is the Sobol sequence: Joe & Kuo's dimensions 1-4 by their published
  direction numbers, checked here against an independent generator (a Gray-code recurrence,
  Bratley & Fox 1988) and against the first points printed in the literature.
- The first two dimensions of a set (where the stages put their 2D choices) of the first 2^m
  samples of a pixel are a (0, m, 2)-net: each elementary interval of area 2^-m holds exactly
  one point (Owen scrambling and the index shuffle keep this, Burley 2020 section 4); each single
  dimension is stratified into 2^m equal intervals. (Sobol dimensions 2 and 3 together are only a
  (t, m, 2)-net with t > 0.)
- Values depend only on (pixel, sample index, set, dimension, seed): any split of the sample
  indices into ranges gives the same numbers.
- Sets are decorrelated: the same dimension of two sets is uncorrelated across samples.
- Convergence: RMSE over many scrambles (pixels) against the sample count falls with a log-log
  slope steeper than -0.5 (Monte Carlo's) on a smooth and on a discontinuous 2D integrand;
  independent samples give -0.5.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel.sampler import (
    DIMS,
    SET_CAMERA,
    Sampler,
    bounce_set,
    reverse_bits,
    sobol_directions,
    sobol_table,
)


def gray_code_sobol(n: int) -> np.ndarray:
    """(4, n) uint32 Sobol points by the Gray-code recurrence x_{i+1} = x_i xor v_c, c the
    index of the lowest zero bit of i (Antonov & Saleev 1979), in Gray-code order: point i of
    this sequence is point gray(i) = i ^ (i >> 1) of the natural order."""
    v = sobol_directions()
    out = np.zeros((4, n), np.uint32)
    x = np.zeros(4, np.uint32)
    for i in range(1, n):
        c = (~(i - 1) & i).bit_length() - 1  # lowest zero bit of i - 1
        x = x ^ v[:, c]
        out[:, i] = x
    return out


def test_table_is_the_sobol_sequence() -> None:
    bits = 8
    table = sobol_table(bits)  # bit-reversed values, indexed by reversed indices
    j = np.arange(1 << bits, dtype=np.uint32)
    natural = reverse_bits(table[:, reverse_bits(j) >> np.uint32(32 - bits)])
    gray = gray_code_sobol(1 << bits)
    order = j ^ (j >> np.uint32(1))
    np.testing.assert_array_equal(natural[:, order], gray)
    # The first points as printed (Joe & Kuo 2008, dimensions 1-4): 0, 1/2, then 3/4 1/4 ...
    first = natural[:, :4].astype(np.float64) / 2**32
    np.testing.assert_array_equal(first[0], [0, 0.5, 0.25, 0.75])
    np.testing.assert_array_equal(first[1], [0, 0.5, 0.75, 0.25])
    np.testing.assert_array_equal(first[2], [0, 0.5, 0.75, 0.25])
    np.testing.assert_array_equal(first[3], [0, 0.5, 0.75, 0.25])


def draw(sampler: Sampler, pixel: int, samples: np.ndarray, set_id: int, dims: int):
    seed = sampler.pixel_seeds(np.full(samples.size, pixel))
    return sampler.draw(seed, sampler.reversed_samples(samples), set_id, dims)


def is_net(x: np.ndarray, y: np.ndarray, m: int) -> bool:
    """Every elementary interval 2^-a x 2^-(m-a) holds exactly one of the 2^m points."""
    for a in range(m + 1):
        cells = (np.floor(x * 2**a).astype(np.int64) << (m - a)) | np.floor(
            y * 2 ** (m - a)
        ).astype(np.int64)
        if np.unique(cells).size != 2**m:
            return False
    return True


@pytest.mark.parametrize("m", [4, 7, 10])
def test_every_power_of_two_prefix_is_a_net(m: int) -> None:
    sampler = Sampler("sobol", seed=3, max_samples=1 << 12)
    for pixel in (0, 17, 123456):
        for set_id in (SET_CAMERA, bounce_set(0, 0), bounce_set(5, 1)):
            u = draw(sampler, pixel, np.arange(2**m), set_id, 4).astype(np.float64)
            assert is_net(u[0], u[1], m), (pixel, set_id)
            for d in range(4):
                assert np.unique(np.floor(u[d] * 2**m)).size == 2**m, (pixel, set_id, d)


def test_numbers_lie_in_the_unit_interval() -> None:
    sampler = Sampler("sobol", seed=0, max_samples=1 << 16)
    u = draw(sampler, 5, np.arange(1 << 16), 3, 4)
    assert u.dtype == np.float32 and u.min() >= 0 and u.max() < 1


@pytest.mark.parametrize("pattern", ["sobol", "independent"])
def test_values_do_not_depend_on_how_samples_are_split(pattern: str) -> None:
    sampler = Sampler(pattern, seed=9, max_samples=256)
    rng = np.random.default_rng(0)
    pixel = rng.integers(0, 10_000, 5000)
    sample = rng.integers(0, 256, 5000)
    set_id = rng.integers(0, 40, 5000)

    def numbers(lanes):
        s = sampler.pixel_seeds(pixel[lanes])
        return sampler.draw(s, sampler.reversed_samples(sample[lanes]), set_id[lanes], 3)

    whole = numbers(np.arange(5000))
    order = rng.permutation(5000)
    parts = [numbers(part) for part in np.array_split(order, 7)]
    np.testing.assert_array_equal(np.concatenate(parts, axis=1), whole[:, order])


def test_sets_are_uncorrelated() -> None:
    """The first dimension of the camera set against that of every bounce's sets, over 4096
    samples of one pixel and over 4096 pixels at one sample: |corr| < 4 / sqrt(n)."""
    sampler = Sampler("sobol", seed=1, max_samples=4096)
    n = 4096
    limit = 4 / np.sqrt(n)
    base = draw(sampler, 7, np.arange(n), SET_CAMERA, 1)[0]
    across = sampler.pixel_seeds(np.arange(n))
    zero = sampler.reversed_samples(np.zeros(n, np.int64))
    base_px = sampler.draw(across, zero, SET_CAMERA, 1)[0]
    for depth in range(4):
        for which in DIMS:
            if which == SET_CAMERA:
                continue
            set_id = bounce_set(depth, which)
            other = draw(sampler, 7, np.arange(n), set_id, 1)[0]
            assert abs(np.corrcoef(base, other)[0, 1]) < limit, set_id
            other_px = sampler.draw(across, zero, set_id, 1)[0]
            assert abs(np.corrcoef(base_px, other_px)[0, 1]) < limit, set_id


def smooth(u: np.ndarray) -> np.ndarray:
    return np.exp(u[0] * u[1]) * np.cos(2.0 * u[0] - u[1])


def disk(u: np.ndarray) -> np.ndarray:
    return ((u[0] - 0.45) ** 2 + (u[1] - 0.55) ** 2 < 0.3**2).astype(np.float64)


DISK_INTEGRAL = np.pi * 0.3**2  # the disk lies inside the unit square


def smooth_integral() -> float:
    k = 2048
    g = (np.arange(k) + 0.5) / k
    x, y = np.meshgrid(g, g)
    return float(smooth(np.stack([x.ravel(), y.ravel()])).mean())


def rmse_curve(pattern: str, f, truth: float, counts, pixels: int = 2000) -> np.ndarray:
    """RMSE over `pixels` independent scrambles of the mean of the first n samples."""
    sampler = Sampler(pattern, seed=4, max_samples=max(counts))
    n_max = max(counts)
    pixel = np.repeat(np.arange(pixels), n_max)
    sample = np.tile(np.arange(n_max), pixels)
    u = sampler.draw(sampler.pixel_seeds(pixel), sampler.reversed_samples(sample), 11, 2)
    values = f(u.astype(np.float64)).reshape(pixels, n_max)
    return np.array([np.sqrt(((values[:, :n].mean(axis=1) - truth) ** 2).mean()) for n in counts])


@pytest.mark.parametrize("integrand", ["smooth", "disk"])
def test_sobol_converges_faster_than_monte_carlo(integrand: str) -> None:
    f, truth = (smooth, smooth_integral()) if integrand == "smooth" else (disk, DISK_INTEGRAL)
    counts = np.array([16, 32, 64, 128, 256])
    slope_sobol = np.polyfit(np.log(counts), np.log(rmse_curve("sobol", f, truth, counts)), 1)[0]
    slope_mc = np.polyfit(np.log(counts), np.log(rmse_curve("independent", f, truth, counts)), 1)[0]
    print(f"{integrand}: slope Sobol {slope_sobol:.2f}, independent {slope_mc:.2f}")
    assert abs(slope_mc + 0.5) < 0.1  # the control: Monte Carlo's rate
    assert slope_sobol < -0.5 - 0.2  # clearly steeper (Owen: -1.5 smooth, ~-0.75 on an edge)
