"""Tiles and render borders reproduce the untiled render of the same pixels (kernel/tiles.py).

A pixel's random numbers are keyed by its full-frame index (Camera.frame_pixel), so a crop of
the frame (a render border, a tile) traces the very paths the full render traces for those
pixels; only the grouping of the film's float64 sums into batches may differ, hence 1e-12.
The control: a crop keyed by its own local index (the old behaviour) differs. Stopping rules
over tiles: the samples to every tile, the time limit shared (every tile traced, deadlines
within the limit), the noise target met by every tile, a cancel keeping the tiles done.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from direct_scenes import film_images

from ember.kernel import RenderSettings, TiledRender, render, scenes
from ember.kernel.tiles import tile_crops

W, H = 23, 17


@pytest.fixture(scope="module")
def scene():
    return scenes.cornell_box("small", resolution=(W, H))


def assert_same_pixels(film, full: dict, crop) -> None:
    x, y, w, h = crop
    for name, value in film_images(film).items():
        np.testing.assert_allclose(
            value, full[name][y : y + h, x : x + w], rtol=1e-12, err_msg=name
        )


@pytest.fixture(scope="module")
def full(scene) -> dict:
    return film_images(render(scene, RenderSettings(samples=8, seed=3)))


@pytest.mark.parametrize("crop", [None, (3, 2, 15, 11)])
@pytest.mark.parametrize("size", [4, 7, 100])
def test_tiles_cover_the_window_once(scene, crop, size: int) -> None:
    camera = replace(scene.camera, crop=crop)
    x0, y0, w, h = crop or (0, 0, W, H)
    covered = np.zeros((H, W), int)
    for x, y, tw, th in tile_crops(camera, size):
        assert 1 <= tw <= size and 1 <= th <= size
        covered[y : y + th, x : x + tw] += 1
    inside = np.zeros((H, W), bool)
    inside[y0 : y0 + h, x0 : x0 + w] = True
    assert (covered[inside] == 1).all() and (covered[~inside] == 0).all()


def test_a_render_border_traces_the_full_renders_samples(scene, full) -> None:
    crop = (3, 2, 15, 11)
    film = render(
        replace(scene, camera=replace(scene.camera, crop=crop)), RenderSettings(8, seed=3)
    )
    assert_same_pixels(film, full, crop)


def test_a_crop_keyed_by_its_own_pixel_index_would_differ(scene, full, monkeypatch) -> None:
    """The control: the seeds of the crop-local index give another noise pattern."""
    from ember.kernel.scene import Camera

    monkeypatch.setattr(Camera, "frame_pixel", lambda self, pixel: pixel)
    crop = (3, 2, 15, 11)
    film = render(
        replace(scene, camera=replace(scene.camera, crop=crop)), RenderSettings(8, seed=3)
    )
    x, y, w, h = crop
    assert not np.allclose(film.mean(), full["mean"][y : y + h, x : x + w], rtol=1e-3)


@pytest.mark.parametrize("crop", [None, (3, 2, 15, 11)])
def test_tiles_hold_the_untiled_renders_pixels(scene, full, crop) -> None:
    tiled = TiledRender(
        replace(scene, camera=replace(scene.camera, crop=crop)), RenderSettings(8, seed=3), 6
    )
    assert tiled.tile_count > 4
    for tile in tiled.tiles():
        for _ in tile.passes():
            pass
        assert_same_pixels(tile.film, full, tile.crop)
    s = tiled.stats()
    assert s["samples"] == tiled.pixels * 8 and s["samples_per_pixel"] == 8
    assert s["tiles_traced"] == tiled.tile_count and s["count_min"] == s["count_max"] == 8


def test_the_noise_target_is_met_by_every_tile() -> None:
    scene = scenes.cornell_box("small", resolution=32)
    target = 0.12
    st = RenderSettings(samples=512, noise_target=target, adaptive_min_samples=8)
    tiled = TiledRender(scene, st, 16)
    counts = []
    for tile in tiled.tiles():
        for _ in tile.passes():
            pass
        assert tile.film.stats["noise_target_met"], tile.crop
        assert tile.film.stats["rel_rmse_estimate"] <= target
        counts.append(tile.film.count.copy())
    s = tiled.stats()
    assert s["noise_target_met"] and s["rel_rmse_estimate"] <= target
    assert max(c.max() for c in counts) > 8  # more than the pilot somewhere: it sampled adaptively


def test_the_time_limit_is_shared_by_the_tiles() -> None:
    """Every tile gets a share of the time left: all are traced, the deadlines stay within the
    limit. (Generous shares, 0.5 s a tile, so a loaded machine still traces a batch in each.)"""
    scene = scenes.cornell_box(resolution=32)
    limit = 2.0
    st = RenderSettings(samples=1 << 16, time_limit=limit, batch_size=2048)
    tiled = TiledRender(scene, st, 16)
    deadlines = []
    for tile in tiled.tiles():
        deadlines.append(tile.deadline)
        for _ in tile.passes():
            pass
        assert tile.timed_out and tile.film.count.min() >= 1, tile.crop
    assert len(deadlines) == 4 and deadlines == sorted(deadlines)
    assert deadlines[-1] <= tiled.started + limit + 1e-9  # the last tile: the time left
    s = tiled.stats()
    assert s["time_limit_reached"] and s["tiles_traced"] == 4 and s["count_min"] >= 1


def test_a_cancel_keeps_the_tiles_done_and_the_current_tiles_samples() -> None:
    scene = scenes.cornell_box(resolution=32)
    tiled = TiledRender(scene, RenderSettings(samples=64, batch_size=256, threads=1), 16)
    batches = 0

    def cancel_in_the_second_tile() -> bool:
        return batches >= 64 + 10  # tile 0 has 64 batches (256 px, 1 spp each)

    for tile in tiled.tiles():
        for _ in tile.passes(cancel_in_the_second_tile):
            batches += 1
        if cancel_in_the_second_tile():
            break
    s = tiled.stats()
    assert s["tiles_traced"] == 2 and s["samples"] == 256 * 74
    assert s["count_min"] == 10 and s["count_max"] == 64
    assert s["samples_per_pixel"] == 256 * 74 / (32 * 32)
