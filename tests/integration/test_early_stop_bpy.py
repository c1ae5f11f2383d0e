"""Every way a render can end early ends cleanly through Blender: `bpy.ops.render.render`
returns, the image is written (black or partial), `final.last_stats` holds the same figures as
for a full render and names why it stopped. The kernel's side: tests/kernel/test_early_stop.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import render_still  # noqa: E402

from ember.engine import final  # noqa: E402
from ember.examples import cornell_box  # noqa: E402

FIGURES = ("samples_per_pixel", "samples", "seconds", "rays_per_second", "wall_seconds")


def assert_consistent(stats: dict, reason: str) -> None:
    assert stats["stop_reason"] == reason, stats.get("status")
    for key in FIGURES:
        assert math.isfinite(stats[key]), (key, stats[key])
    assert stats["samples"] == stats["samples_per_pixel"] * stats["width"] * stats["height"]
    assert reason.replace("_", " ") in stats["status"]


def test_time_limit_before_the_first_batch(ember_engine, tmp_path) -> None:
    """Used to raise KeyError: 'samples_per_pixel' (the figures were read before any batch)."""
    scene = cornell_box.build(resolution=32, samples=100_000)
    scene.ember.time_limit = 0.01
    image = render_still(scene, tmp_path / "limit")
    stats = final.last_stats
    assert_consistent(stats, "time_limit")
    assert np.isfinite(image).all()
    assert stats["wall_seconds"] < 10


def test_cancel_before_the_first_batch(ember_engine, tmp_path, monkeypatch) -> None:
    calls = []

    def cancel_once_tracing_starts(engine) -> bool:
        calls.append(1)
        return len(calls) > 1  # the check before export passes; the kernel's polls cancel

    monkeypatch.setattr(final, "cancel_requested", cancel_once_tracing_starts)
    scene = cornell_box.build(resolution=32, samples=100_000)
    image = render_still(scene, tmp_path / "cancel")
    stats = final.last_stats
    assert_consistent(stats, "cancelled")
    assert stats["cancelled"] and stats["samples"] == 0
    assert (image[..., :3] == 0).all()


def test_cancel_before_export(ember_engine, tmp_path, monkeypatch) -> None:
    """A cancel already set when the view layer starts (Esc during an earlier layer)."""
    monkeypatch.setattr(final, "cancel_requested", lambda engine: True)
    scene = cornell_box.build(resolution=16, samples=16)
    image = render_still(scene, tmp_path / "cancel_early")
    assert_consistent(final.last_stats, "cancelled")
    assert image.shape == (16, 16, 4) and (image[..., :3] == 0).all()


def test_noise_target_met_by_the_pilot(ember_engine, tmp_path) -> None:
    scene = cornell_box.build(resolution=16, samples=256)
    scene.ember.noise_target, scene.ember.adaptive_min_samples = 0.9, 8
    image = render_still(scene, tmp_path / "pilot")
    stats = final.last_stats
    assert_consistent(stats, "noise_target")
    assert stats["samples_per_pixel"] == 8 and stats["adaptive_rounds"] == 1
    assert image[..., :3].max() > 0


def test_a_border_of_zero_size_never_reaches_ember(ember_engine, tmp_path, monkeypatch) -> None:
    """Blender refuses a border under one pixel itself ("Image too small") before calling the
    engine, so Ember cannot be left half-way."""
    entered = []
    monkeypatch.setattr(final, "render", lambda engine, depsgraph: entered.append(1))
    scene = cornell_box.build(resolution=32, samples=4)
    scene.render.use_border = True
    scene.render.border_min_x = scene.render.border_max_x = 0.5
    scene.render.filepath = str(tmp_path / "border")
    with pytest.raises(RuntimeError, match="Image too small"):
        bpy.ops.render.render(write_still=True)
    assert entered == []


def test_a_camera_only_scene_renders_black_at_once(ember_engine, tmp_path) -> None:
    scene = cornell_box.build(resolution=16, samples=1_000_000)
    for obj in list(scene.objects):
        if obj.type != "CAMERA":
            bpy.data.objects.remove(obj)
    scene.render.film_transparent = True
    image = render_still(scene, tmp_path / "empty")
    stats = final.last_stats
    assert_consistent(stats, "nothing_to_trace")
    assert stats["wall_seconds"] < 5 and stats["samples_per_pixel"] == 1_000_000
    assert (image == 0).all()  # transparent film: nothing hit, alpha 0
