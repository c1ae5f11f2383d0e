"""An image depends on the seed only: not on batch size or thread count (issue 2, sampler.py).

Random numbers are keyed on (pixel, sample, dimension, seed) and work is split sample-major into
fixed batches splatted in order (render.py), so different batchings trace bit-identical paths; only
the order of the film's float64 sums may change, hence the 1e-12 tolerance. The control: another
seed gives a different image.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import RenderSettings, render, scenes

RES, SAMPLES = 32, 80  # 81920 paths: more than one batch at 65536, twenty at 4096


@pytest.fixture(scope="module")
def scene():
    return scenes.cornell_box("small", resolution=RES)


def film_arrays(scene, **kw) -> dict[str, np.ndarray]:
    settings = RenderSettings(samples=SAMPLES, max_bounces=6, strategy="mis", seed=1, **kw)
    film = render(scene, settings)
    assert film.stats["samples"] == RES * RES * SAMPLES
    return {
        "mean": film.mean(),
        "variance": film.variance(),
        "alpha": film.alpha(),
        "depth": film.depth(),
        "normal": film.normal(),
        "counts": film.sample_counts(),
    }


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
