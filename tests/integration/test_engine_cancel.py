"""Cancelling keeps the samples traced so far; the progressive display stays within budget.

Two ways a render is cancelled: test_break() turning True (Esc in the UI, Ctrl-C in
`blender -b`), simulated through final.cancel_requested (bpy resolves RNA methods before Python
attributes, so the engine class's test_break cannot be patched); and Ctrl-C under the bpy
module, a real SIGINT raising KeyboardInterrupt inside render(). Either way the written image
must be an unbiased partial render: its mean agrees with a full kernel render within the noise
of both. Timings are printed; only the issue's one-second cancel requirement is asserted.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import render_still  # noqa: E402

from ember.engine import final  # noqa: E402
from ember.examples import cornell_box  # noqa: E402
from ember.kernel import RenderSettings, render, scenes  # noqa: E402


def assert_unbiased_partial(image, size: int, spp_partial: float, spp_full: int) -> None:
    """The partial image's mean colour against a full kernel render: the difference has the
    variance of both means; the partial one's is (spp_full / spp_partial) times larger."""
    film = render(scenes.cornell_box(resolution=size), RenderSettings(samples=spp_full, seed=5))
    var_full = film.variance().sum(axis=(0, 1)) / size**4
    sigma = np.sqrt(var_full * (1 + spp_full / spp_partial))
    z = (image[..., :3].mean(axis=(0, 1)) - film.mean().mean(axis=(0, 1))) / sigma
    assert np.all(np.abs(z) < 4.5), z


def test_test_break_keeps_the_samples_traced(ember_engine, tmp_path, monkeypatch) -> None:
    size, spp, after = 32, 16, 4
    scene = cornell_box.build(resolution=size, samples=spp)
    scene.ember.batch_size = size * size
    scene.render.threads_mode, scene.render.threads = "FIXED", 1  # one batch = one sample/pixel
    calls = []

    def user_cancels_after_some_batches(engine) -> bool:
        calls.append(time.perf_counter())
        return len(calls) > after

    monkeypatch.setattr(final, "cancel_requested", user_cancels_after_some_batches)
    image = render_still(scene, tmp_path / "cancelled")
    stats = final.last_stats
    assert stats["cancelled"]
    assert 0 < stats["samples_per_pixel"] < spp
    assert np.isfinite(image).all() and image[..., :3].max() > 0
    assert_unbiased_partial(image, size, stats["samples_per_pixel"], 64)


def test_ctrl_c_under_bpy_keeps_samples_and_stops_within_a_second(ember_engine, tmp_path) -> None:
    """A real SIGINT mid-render: render() returns (Blender keeps running), the image holds the
    samples traced before it. Latency = SIGINT sent -> render.render returned."""
    size = 32
    scene = cornell_box.build(resolution=size, samples=100_000)  # hours if not cancelled
    scene.ember.batch_size = 8192
    rendering = threading.Event()
    sent = []

    def on_sigint(signum, frame):
        if rendering.is_set():  # never interrupt the test itself outside the render
            raise KeyboardInterrupt

    def send_sigint():
        sent.append(time.perf_counter())
        signal.raise_signal(signal.SIGINT)

    previous = signal.signal(signal.SIGINT, on_sigint)
    timer = threading.Timer(1.0, send_sigint)
    try:
        rendering.set()
        timer.start()
        image = render_still(scene, tmp_path / "interrupted")
        returned = time.perf_counter()
    finally:
        rendering.clear()
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    stats = final.last_stats
    latency = returned - sent[0]
    print(f"Ctrl-C latency {latency * 1e3:.0f} ms after {stats['samples_per_pixel']:.1f} spp")
    assert stats["cancelled"] and 0 < stats["samples_per_pixel"] < 100_000
    assert latency < 1.0
    assert np.isfinite(image).all() and image[..., :3].max() > 0
    assert_unbiased_partial(image, size, stats["samples_per_pixel"], 64)


def test_progressive_display_refreshes_within_budget(ember_engine) -> None:
    """Many batches: the image is refreshed more than once, and refreshing costs under the 5%
    the issue allows (the throttle targets final.DISPLAY_BUDGET)."""
    scene = cornell_box.build(resolution=64, samples=64)
    scene.ember.batch_size = 4096  # 64 batches
    bpy.ops.render.render()
    s = final.last_stats
    ms = s["display_seconds"] * 1e3
    print(f"{s['display_updates']} refreshes, {ms:.1f} ms of {s['seconds']:.2f} s")
    assert s["display_updates"] >= 2 or s["seconds"] < 2 * final.DISPLAY_MIN_INTERVAL
    assert s["display_seconds"] < 0.05 * s["seconds"]


@pytest.mark.slow
def test_display_overhead_and_cancel_latency_at_1080p(ember_engine, monkeypatch) -> None:
    """The display's and the noise estimate's share of a 1920x1080 render (printed; issue 3
    allows 5%), and a test_break cancel with the default batch size and the Noise pass on:
    within the issue's second (the kernel drops the batches in flight)."""
    scene = cornell_box.build(resolution=(1920, 1080), samples=2)
    scene.view_layers[0].ember.use_pass_noise = True
    bpy.ops.render.render()
    s = final.last_stats
    share = (s["display_seconds"] + s["noise_seconds"]) / s["seconds"]
    print(
        f"\n1080p {s['samples_per_pixel']:.0f} spp: tracing {s['seconds']:.2f} s, "
        f"{s['display_updates']} refreshes {s['display_seconds']:.3f} s, "
        f"{s['noise_updates']} noise estimates {s['noise_seconds']:.3f} s "
        f"({100 * share:.2f}% together), final write "
        f"{s['final_write_seconds']:.3f} s ({100 * s['final_write_seconds'] / s['seconds']:.2f}%)"
    )
    assert share < 0.05
    scene.ember.samples = 64
    start, first_true = time.perf_counter(), []

    def cancel_after_3s(engine) -> bool:
        if time.perf_counter() - start < 3.0:
            return False
        first_true.append(first_true[0] if first_true else time.perf_counter())
        return True

    monkeypatch.setattr(final, "cancel_requested", cancel_after_3s)
    bpy.ops.render.render()
    latency = time.perf_counter() - first_true[0]
    print(
        f"1080p cancel: render.render returned {latency * 1e3:.0f} ms after test_break, "
        f"{final.last_stats['samples_per_pixel']:.2f} spp kept"
    )
    assert final.last_stats["cancelled"] and latency < 1.0
