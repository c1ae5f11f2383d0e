"""A film keeps only the accumulators its FilmLayout asks for, and what it keeps is exactly
what a film with everything holds: the same splats give the same sums, means and estimates.

Oracles: a full film (FULL_LAYOUT) fed the same batches. The "estimate" second moment keeps
only the rows the progressive noise estimate reads (every noise_row_step-th row with its
neighbours), so its relative_rmse_estimate() equals the full film's at that row step, bit for
bit; NOISE_PIXELS is lowered here so a small film has a row step above 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import Film, FilmLayout, Renderer, RenderSettings, render, scenes
from ember.kernel import film as film_module

LEANEST = FilmLayout(alpha=False, depth=False, normal=False, cost=False, moments="none")


def batches(rng, h: int, w: int, n: int = 6):
    """Batches of samples in sample-major runs of pixels, as render.py makes them."""
    for _ in range(n):
        pixel = np.arange(h * w, dtype=np.int64)
        depth = np.where(rng.random(h * w) < 0.7, rng.random(h * w) * 5, np.inf)
        radiance = rng.lognormal(0.0, 1.0, (h * w, 3))
        alpha = np.isfinite(depth).astype(np.float64)
        yield pixel, radiance, alpha, depth, rng.standard_normal((h * w, 3)), rng.random(h * w)


def filled(layout: FilmLayout, h: int = 30, w: int = 40) -> Film:
    film = Film(h, w, layout)
    for batch in batches(np.random.default_rng(3), h, w):
        film.splat(*batch)
    return film


def test_the_leanest_film_keeps_sums_and_counts_only() -> None:
    film = filled(LEANEST)
    assert set(film.accumulators()) == {"sum", "count"}
    assert LEANEST.bytes_per_pixel(30, 40) == 28.0  # 3 float64 sums and a uint32 count
    assert FilmLayout().bytes_per_pixel(30, 40) == 28 + 4 + 12 + 24 + 8 + 24
    for read in (film.alpha, film.depth, film.normal, film.variance):
        with pytest.raises(ValueError, match="film"):
            read()
    assert film.relative_rmse_estimate() == np.inf  # unknown without a second moment


def test_what_a_lean_film_keeps_equals_the_full_films() -> None:
    full = filled(FilmLayout())
    for layout in (LEANEST, FilmLayout(alpha=True, depth=True, normal=False, moments="none")):
        film = filled(layout)
        np.testing.assert_array_equal(film.mean(), full.mean())
        np.testing.assert_array_equal(film.count, full.count)
        if layout.alpha:
            np.testing.assert_array_equal(film.alpha(), full.alpha())
        if layout.depth:
            np.testing.assert_array_equal(film.depth(), full.depth())


def test_the_estimate_rows_give_the_full_films_estimate(monkeypatch) -> None:
    monkeypatch.setattr(film_module, "NOISE_PIXELS", 64)
    h, w = 30, 40
    step = film_module.noise_row_step(h, w)
    assert step == 19  # round(1200 / 64): rows 8 and 27 with their neighbours
    lean = filled(FilmLayout(False, False, False, cost=False, moments="estimate"))
    full = filled(FilmLayout())
    assert lean.sum_sq.shape == (6 * w, 3)
    assert lean.relative_rmse_estimate() == full.relative_rmse_estimate(step)
    assert np.isfinite(lean.relative_rmse_estimate())
    with pytest.raises(ValueError, match="second moment"):
        lean.relative_rmse_estimate(1)  # every row: it does not have them
    expected = 28 + 24 * 6 / h
    assert lean.layout.bytes_per_pixel(h, w) == pytest.approx(expected)


def test_small_films_keep_every_rows_moment_for_the_estimate() -> None:
    """Up to NOISE_PIXELS pixels the estimate reads every row: all are kept."""
    film = Film(16, 16, FilmLayout(moments="estimate"))
    assert film.has_all_moments and film.sum_sq.shape == (256, 3)


def test_a_render_into_a_lean_film_is_the_full_renders() -> None:
    scene = scenes.cornell_box(resolution=12)
    st = RenderSettings(samples=4)
    lean = Renderer(scene, st, layout=LEANEST)
    for _ in lean.passes():
        pass
    np.testing.assert_array_equal(lean.film.mean(), render(scene, st).mean())


def test_adaptive_sampling_adds_what_it_reads() -> None:
    st = RenderSettings(samples=64, noise_target=0.2, adaptive_min_samples=8)
    renderer = Renderer(scenes.cornell_box(resolution=12), st, layout=LEANEST)
    assert renderer.film.has_all_moments and renderer.film.cost_sum is not None
    assert renderer.film.alpha_sum is None
