"""Render borders reproduce the full render of the same pixels.

A pixel's random numbers are keyed by its full-frame index (Camera.frame_pixel), so a crop of
the frame (a render border) traces the very paths the full render traces for those pixels;
only the grouping of the film's float64 sums into batches may differ, hence 1e-12. The control:
a crop keyed by its own local index (the old behaviour) differs.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from direct_scenes import film_images

from ember.kernel import RenderSettings, render, scenes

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
