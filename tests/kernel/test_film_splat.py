"""Film.splat adds a batch all or nothing.

Under bpy a Ctrl-C raises KeyboardInterrupt between any two bytecodes of the main thread,
which also splats; a batch whose sums went in without its counts biased the partial image
a cancelled render keeps. Here the interrupt is forced inside the splat, after some
accumulators were already updated: the film must be exactly as before.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import Film

ACCUMULATORS = (
    "sum",
    "sum_sq",
    "normal_sum",
    "count",
    "alpha_sum",
    "depth_sum",
    "depth_count",
    "cost_sum",
)


class InterruptOnce(np.ndarray):
    """An accumulator whose first item assignment raises KeyboardInterrupt."""

    armed = True

    def __setitem__(self, key, value):
        if InterruptOnce.armed:
            InterruptOnce.armed = False
            raise KeyboardInterrupt
        super().__setitem__(key, value)


def batch(rng, n: int, pixels: int):
    pixel = rng.integers(0, pixels, n)
    depth = np.where(rng.random(n) < 0.8, rng.random(n), np.inf)
    return pixel, rng.random((n, 3)), rng.random(n), depth, rng.random((n, 3)), rng.random(n)


@pytest.mark.parametrize("victim", ["depth_count", "count", "cost_sum"])
@pytest.mark.parametrize("scattered", [False, True])
def test_an_interrupted_splat_leaves_the_film_unchanged(victim, scattered) -> None:
    rng = np.random.default_rng(7)
    film = Film(16, 16)
    film.splat(*batch(rng, 500, 256))
    before = {k: getattr(film, k).copy() for k in ACCUMULATORS}
    setattr(film, victim, getattr(film, victim).view(InterruptOnce))
    InterruptOnce.armed = True
    pixels = batch(rng, 40 if scattered else 2000, 256)  # 40 of 256: the unique-pixel path
    with pytest.raises(KeyboardInterrupt):
        film.splat(*pixels)
    for k in ACCUMULATORS:
        np.testing.assert_array_equal(getattr(film, k), before[k], err_msg=k)
    film.splat(*pixels)  # and the next splat adds normally
    assert film.count.sum() == before["count"].sum() + pixels[0].size
