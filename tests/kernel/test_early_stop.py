"""Every way a render can end early ends cleanly in the kernel: the film is consistent (black or
partial), its statistics exist and agree with its counts, and nothing raises.

Early ends: a cancel before the first batch finishes, a time limit that expires before the first
batch is submitted, a noise target already met by the adaptive pilot, a film of zero pixels (the
camera refuses it with a SceneError naming the crop), and a scene with nothing a camera ray can
meet. The same cases through Blender are in tests/integration/test_early_stop_bpy.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ember.kernel import Camera, Film, Materials, Mesh, Renderer, RenderSettings, Scene, scenes
from ember.kernel.scene import SceneError

STAT_KEYS = (
    "samples",
    "samples_per_pixel",
    "samples_per_second",
    "rays_total",
    "rays_per_second",
    "seconds",
    "rejected_samples",
    "passes",
)


def assert_consistent(film: Film) -> None:
    """The figures every caller reads exist and agree with the film's own counts."""
    s = film.stats
    for key in STAT_KEYS:
        assert key in s, key
        assert math.isfinite(s[key]), (key, s[key])
    assert s["samples"] == int(film.count.sum())
    assert s["samples_per_pixel"] == pytest.approx(film.count.sum() / max(film.count.size, 1))
    assert np.isfinite(film.mean()).all()


def test_cancel_before_the_first_batch_leaves_a_black_consistent_film() -> None:
    renderer = Renderer(scenes.cornell_box(resolution=16), RenderSettings(samples=10_000))
    passes = list(renderer.passes(should_stop=lambda: True))
    renderer.wait_idle()
    film = renderer.film
    assert passes == []  # the only batch in flight was dropped
    assert_consistent(film)
    assert film.stats["samples"] == 0 and (film.mean() == 0).all()
    assert film.stats["rel_rmse_estimate"] == math.inf  # unknown: no pixel has 2 samples


def test_a_time_limit_over_before_the_first_batch_starts_traces_nothing() -> None:
    settings = RenderSettings(samples=10_000, time_limit=1e-12)
    renderer = Renderer(scenes.cornell_box(resolution=16), settings)
    assert list(renderer.passes()) == []
    assert_consistent(renderer.film)
    assert renderer.film.stats["samples"] == 0


def test_a_noise_target_met_by_the_pilot_stops_after_it() -> None:
    settings = RenderSettings(samples=256, noise_target=0.9, adaptive_min_samples=8)
    renderer = Renderer(scenes.cornell_box(resolution=16), settings)
    for _ in renderer.passes():
        pass
    film = renderer.film
    assert_consistent(film)
    assert film.stats["noise_target_met"] and film.stats["adaptive_rounds"] == 1
    assert (film.count == 8).all()
    assert film.stats["rel_rmse_estimate"] <= 0.9


def test_a_film_of_zero_pixels_is_refused_with_a_named_error() -> None:
    with pytest.raises(SceneError, match="crop"):
        Camera(np.eye(4), 32, 32, crop=(16, 0, 0, 32))
    # And the film's statistics on zero pixels are defined (an empty border in a caller).
    film = Film(0, 0)
    assert film.relative_rmse_estimate() == math.inf
    assert film.mean().shape == (0, 0, 3)


def test_a_scene_with_nothing_to_trace_finishes_at_once_and_black() -> None:
    camera = Camera(scenes.look_at([0, -3, 0], [0, 0, 0]), 8, 8)
    scene = Scene(camera, Mesh.empty(), Materials.single())
    renderer = Renderer(scene, RenderSettings(samples=1_000_000))
    assert list(renderer.passes()) == []
    film = renderer.film
    assert film.stats["nothing_to_trace"]
    assert_consistent(film)
    # The film tracing would give: every sample counted, all of them 0.
    assert (film.count == 1_000_000).all()
    assert (film.mean() == 0).all() and (film.alpha() == 0).all()
    assert np.isinf(film.depth()).all() and (film.standard_error() == 0).all()


def test_a_scene_with_only_a_world_is_still_traced() -> None:
    """The shortcut is for scenes that are black everywhere; a bright world is not."""
    camera = Camera(scenes.look_at([0, -3, 0], [0, 0, 0]), 4, 4)
    scene = Scene(camera, Mesh.empty(), Materials.single(), world_radiance=(0.5, 0.25, 1.0))
    renderer = Renderer(scene, RenderSettings(samples=2))
    for _ in renderer.passes():
        pass
    film = renderer.film
    assert "nothing_to_trace" not in film.stats
    assert np.allclose(film.mean(), [0.5, 0.25, 1.0])
