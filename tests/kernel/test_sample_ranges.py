"""A frame's samples traced apart by sample-index ranges (or an adaptive round by runs of
pixels), each into its own film, add up to the one-process film: the counts exactly, the sums
to 1e-12 (only the order of float64 additions differs). This is what a cluster's workers do
(kernel/distributed.py, tested over Dask in tests/distributed); here without one.

Oracle: `render()` of the same scene and settings in one process. Control: a range split that
skips one sample index fails the comparison.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from film_compare import assert_films_equal, film_differences

from ember.kernel import Film, Renderer, RenderSettings, render, scenes
from ember.kernel.distributed import TaskCancelled, _as_tasks, trace_work
from ember.kernel.prepare import PreparedScene
from ember.kernel.work import PixelRanges, SampleRange

SIZE = 20


@pytest.fixture(scope="module")
def scene():
    return scenes.cornell_box("small", SIZE)


def traced_apart(scene, settings: RenderSettings, works, layout) -> Film:
    """The films of `works`, each traced by its own Renderer, merged in order."""
    prepared = PreparedScene(scene, settings)
    rows, cols = scene.camera.film_shape
    film = Film(rows, cols, layout)
    for work in works:
        result = trace_work(prepared, layout, work)
        film.add(result["film"], result["lo"])
    return film


def test_sample_ranges_add_up_to_the_one_process_film(scene) -> None:
    settings = RenderSettings(samples=9, seed=5, batch_size=700)
    reference = render(scene, settings)
    works = SampleRange(SIZE * SIZE, 0, 9).split(4)
    assert [(w.start, w.stop) for w in works] == [(0, 2), (2, 4), (4, 6), (6, 9)]
    merged = traced_apart(scene, settings, works, reference.layout)
    assert_films_equal(merged, reference)
    # Control: one sample index left out is seen.
    gap = [SampleRange(SIZE * SIZE, 0, 4), SampleRange(SIZE * SIZE, 5, 9)]
    short = traced_apart(scene, settings, gap, reference.layout)
    assert film_differences(short, reference)["count"] == np.inf


def test_adaptive_rounds_traced_in_chunks_equal_the_adaptive_render() -> None:
    # Under the large light the pilot finds pixels that differ: 17 to 124 samples, 3 rounds.
    scene = scenes.cornell_box("large", SIZE)
    settings = RenderSettings(samples=256, noise_target=0.07, seed=2, batch_size=3000)
    reference = render(scene, settings)
    assert reference.stats["adaptive_rounds"] >= 2  # the later rounds are not uniform
    assert reference.count.min() < reference.count.max()
    decisions = Renderer(scene, settings, layout=reference.layout)
    prepared = PreparedScene(scene, settings)
    for work in decisions.adaptive_rounds():
        for task in _as_tasks(work, SIZE * SIZE, 5):
            result = trace_work(prepared, decisions.film.layout, task)
            decisions.film.add(result["film"], result["lo"])
            decisions.pilot_half.add(result["pilot_half"], result["lo"])
    assert decisions.film.stats["adaptive_rounds"] == reference.stats["adaptive_rounds"]
    assert_films_equal(decisions.film, reference)


def test_splits_cover_every_sample_once() -> None:
    rng = np.random.default_rng(1)
    pixels = np.sort(rng.choice(500, 120, replace=False)).astype(np.int64)
    ranges = PixelRanges(pixels, rng.integers(0, 9, 120), rng.integers(0, 7, 120))
    for work in (ranges, SampleRange(37, 3, 11)):
        pixel, sample = (np.concatenate(a) for a in zip(*work.batches(50), strict=True))
        whole = sorted(zip(pixel, sample, strict=True))
        for parts in (1, 3, 8, 1000):
            pieces = work.split(parts)
            assert len(pieces) <= parts
            assert sum(p.total for p in pieces) == work.total
            traced = [pair for p in pieces for b in p.batches(50) for pair in zip(*b, strict=True)]
            assert sorted(traced) == whole


def test_a_round_of_pixel_runs_splits_into_narrow_windows() -> None:
    pixels = np.arange(0, 1000, 2, dtype=np.int64)
    work = PixelRanges(pixels, np.zeros(500, np.int64), np.full(500, 4, np.int64))
    pieces = work.split(4)
    assert [p.window for p in pieces] == [(0, 249), (250, 499), (500, 749), (750, 999)]


def test_a_film_of_some_rows_moments_has_no_pixel_window(scene) -> None:
    film = Film(256, 512, replace(Film(1, 1).layout, moments="estimate"))  # every 2nd row
    assert film.moment_row_step == 2
    assert film.window(0, 256 * 512).keys() == film.accumulators().keys()
    with pytest.raises(ValueError, match="window"):
        film.window(0, 64)


def test_a_task_told_to_stop_raises_instead_of_returning_part_of_its_film(scene) -> None:
    settings = RenderSettings(samples=64, batch_size=500, threads=1)
    prepared = PreparedScene(scene, settings)
    calls = []

    def stop_after_a_batch() -> bool:
        calls.append(1)
        return len(calls) > 1

    with pytest.raises(TaskCancelled, match="stopped after"):
        trace_work(prepared, Film(1, 1).layout, SampleRange(SIZE * SIZE, 0, 64), stop_after_a_batch)


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_a_long_render_ends_in_half_batches_covering_every_sample_once(scene, threads) -> None:
    """With more than one thread the last TAPER_BATCHES per thread are cut in halves (so the
    workers run dry together); a render of few batches and one thread keep whole ones."""
    from ember.kernel.render import TAPER_BATCHES

    settings = RenderSettings(samples=256, batch_size=700, threads=threads)
    renderer = Renderer(scene, settings)
    work = SampleRange(SIZE * SIZE, 0, 256)  # 147 batches or more
    whole = list(work.batches(renderer._batch(work.total)))
    got = list(renderer._batches(work))
    tapered = TAPER_BATCHES * threads if threads > 1 else 0
    assert len(got) == len(whole) + tapered
    kept = len(whole) - tapered
    assert [p.size for p, _ in got[:kept]] == [p.size for p, _ in whole[:kept]]
    assert all(p.size <= (whole[0][0].size + 1) // 2 for p, _ in got[kept:])
    pairs = [pair for p, s in got for pair in zip(p, s, strict=True)]
    assert sorted(pairs) == sorted(pair for p, s in whole for pair in zip(p, s, strict=True))
    few = SampleRange(SIZE * SIZE, 0, 4)  # 3 batches: a taper would be most of them
    assert len(list(renderer._batches(few))) == len(list(few.batches(renderer._batch(few.total))))
