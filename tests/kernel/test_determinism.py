"""An image depends on the seed only: not on batch size or thread count (issue 2, sampler.py).

Random numbers are keyed on (pixel, sample, dimension, seed) and work is split sample-major into
fixed batches splatted in order (render.py), so different batchings trace bit-identical paths; only
the order of the film's float64 sums may change, hence the 1e-12 tolerance. The control: another
seed gives a different image.
"""

from __future__ import annotations

import numpy as np
import pytest
from direct_scenes import film_images

from ember.kernel import RenderSettings, render, scenes

RES, SAMPLES = 32, 80  # 81920 paths: more than one batch at 65536, twenty at 4096


@pytest.fixture(scope="module")
def scene():
    return scenes.cornell_box("small", resolution=RES)


def film_arrays(scene, **kw) -> dict[str, np.ndarray]:
    settings = RenderSettings(samples=SAMPLES, max_bounces=6, strategy="mis", seed=1, **kw)
    film = render(scene, settings)
    assert film.stats["samples"] == RES * RES * SAMPLES
    return film_images(film)


@pytest.fixture(scope="module")
def reference(scene) -> dict[str, np.ndarray]:
    return film_arrays(scene, batch_size=4096, threads=1)


@pytest.mark.parametrize(("batch_size", "threads"), [(65536, 1), (4096, 2), (65536, 2), (5000, 2)])
def test_image_independent_of_batching_and_threads(scene, reference, batch_size, threads):
    other = film_arrays(scene, batch_size=batch_size, threads=threads)
    for name, ref in reference.items():
        np.testing.assert_allclose(other[name], ref, rtol=1e-12, atol=1e-300, err_msg=name)


def test_seed_changes_the_image(scene, reference) -> None:
    settings = RenderSettings(samples=SAMPLES, max_bounces=6, strategy="mis", seed=2)
    other = render(scene, settings).mean()
    assert np.abs(other - reference["mean"]).max() > 1e-3


def test_a_prepared_scene_reused_with_another_camera_renders_as_a_fresh_one(scene) -> None:
    """PreparedScene.with_camera (the viewport's view moves and resolutions) shares the BVHs and
    lights; the image through the new camera must be the one a fresh preparation gives, and the
    original must still render once its copy has finished."""
    from dataclasses import replace

    from ember.kernel import Renderer

    settings = RenderSettings(samples=4, max_bounces=4, seed=2, threads=1)
    moved = np.array(scene.camera.world_from_camera)
    moved[:3, 3] += [0.3, 0.2, -0.1]
    camera = replace(scene.camera, world_from_camera=moved, width=20, height=12)
    fresh = render(replace(scene, camera=camera), settings)
    original = Renderer(scene, settings)
    view = original.prepared.with_camera(camera)
    reused = Renderer(view.scene, settings, prepared=view)
    for _ in reused.passes():
        pass
    assert reused.prepared.accel is original.prepared.accel  # no rebuild
    assert np.array_equal(reused.film.sum, fresh.sum) and np.array_equal(
        reused.film.count, fresh.count
    )
    for _ in original.passes():  # the original still renders after its copy finished
        pass
    assert original.film.stats["samples"] == RES * RES * 4
