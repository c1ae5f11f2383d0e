"""Very high sample counts and repeated renders (issue 5).

- Radiance sums are float64 in every film layout: 1e6 samples of a constant average to the
  constant within 1e-9 relative (measured 1e-12), directly through Film.splat (also into the
  leanest film, sums and a uint32 count) and through a render of the BSDF furnace, where every
  sample is exactly Le (1 + rho) at max_bounces = 0. Alpha is summed in float32, exact for its
  per-sample 0 or 1 up to 2^24 samples.
- The variance of the mean comes from sum and sum of squares (film.py), so rounding puts a
  floor under it: 1e6 samples of a constant report a per-sample relative spread of up to
  1.7e-6 (measured over ten constants; 0 for some). Spreads of 1e-4 and more are estimated
  within their own statistical error, 5 sqrt(2 / n); a regime below ~1e-5 is only reached by
  exactly constant test scenes (README, Limits).
- Samples that are non-finite or above integrator.MAX_SAMPLE are dropped and counted in
  film.stats["rejected_samples"], never written.
- Rendering one scene 25 times neither grows the process (VmRSS from /proc/self/status, no
  psutil) beyond a bound nor leaves threads behind, also when a progressive render is abandoned
  after its first pass.
"""

from __future__ import annotations

import gc
import sys
import threading
import weakref

import numpy as np
import pytest
from direct_scenes import assert_finite_film

from ember.kernel import (
    AreaLights,
    Film,
    FilmLayout,
    Renderer,
    RenderSettings,
    Scene,
    TiledRender,
    render,
    scenes,
)

N = 1_000_000
BATCH = 1 << 16


def splat_constant(film: Film, value: float, n: int, pixels: int) -> None:
    rng = np.random.default_rng(0)
    for start in range(0, n, BATCH):
        k = min(BATCH, n - start)
        pix = rng.integers(0, pixels, k)
        film.splat(pix, np.full((k, 3), value), np.ones(k), np.ones(k), np.zeros((k, 3)))


@pytest.mark.parametrize("value", [0.1, 1e-30, 7.3e25])
def test_a_million_samples_of_a_constant_average_to_it(value: float) -> None:
    film = Film(1, 1)
    splat_constant(film, value, N, 1)
    assert film.count[0] == N
    np.testing.assert_allclose(film.mean(), value, rtol=1e-9, atol=0)
    # The variance of a constant is rounding only: a relative spread below 1e-5 (see above).
    assert film.variance().max() <= (1e-5 * value) ** 2 / N


def test_a_million_samples_into_the_leanest_film() -> None:
    """Sums, a uint32 count and the float32 alpha sum; no second moment (FilmLayout)."""
    layout = FilmLayout(alpha=True, depth=False, normal=False, cost=False, moments="none")
    film = Film(1, 1, layout)
    splat_constant(film, 0.1, N, 1)
    assert film.count[0] == N and film.count.dtype == np.uint32
    np.testing.assert_allclose(film.mean(), 0.1, rtol=1e-9, atol=0)
    assert film.alpha_sum[0] == N and film.alpha()[0, 0] == 1.0  # exact in float32


def test_a_million_samples_over_many_pixels() -> None:
    """The same through bincount with random pixel order: 16 pixels x ~62 500 samples."""
    film = Film(4, 4)
    splat_constant(film, 0.1, N, 16)
    assert film.count.sum() == N
    np.testing.assert_allclose(film.mean(), 0.1, rtol=1e-9, atol=0)


@pytest.mark.parametrize("relative_spread", [1e-2, 1e-3, 1e-4])
def test_variance_estimate_resolves_small_relative_spread(relative_spread: float) -> None:
    film = Film(1, 1)
    rng = np.random.default_rng(1)
    for start in range(0, N, BATCH):
        k = min(BATCH, N - start)
        x = 1.0 + relative_spread * rng.standard_normal(k)
        film.splat(np.zeros(k, np.int64), np.repeat(x[:, None], 3, axis=1), np.ones(k),
                   np.ones(k), np.zeros((k, 3)))  # fmt: skip
    per_sample = film.variance()[0, 0, 0] * N
    assert abs(per_sample / relative_spread**2 - 1.0) <= 5 * np.sqrt(2.0 / N)


def test_a_million_sample_furnace_is_exact() -> None:
    """1x1 pixel, 1e6 samples, BSDF sampling, no roulette: each sample is Le (1 + rho)."""
    film = render(
        scenes.furnace(0.8, 0.5, resolution=1),
        RenderSettings(
            samples=N, max_bounces=0, strategy="bsdf", russian_roulette=False, batch_size=1 << 17
        ),
    )
    assert film.count[0] == N and film.stats["samples"] == N
    np.testing.assert_allclose(film.mean(), 0.5 * 1.8, rtol=1e-9, atol=0)
    assert film.variance().max() <= (1e-5 * 0.9) ** 2 / N


# ---- repeated renders: memory and threads ----------------------------------------------------


def rss_bytes() -> int:
    """Resident set size of this process (Linux /proc; no psutil)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def leak_scene() -> Scene:
    """The small-light Cornell box plus an area light: both BVHs, every light kind's code."""
    box = scenes.cornell_box("small", resolution=16)
    light = np.array([[[-0.3, -0.3, 1.95], [-0.3, 0.3, 1.95], [0.3, 0.0, 1.95]]])
    return Scene(box.camera, box.mesh, box.materials, AreaLights(light, [[5.0, 5.0, 5.0]]))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_repeated_renders_do_not_leak() -> None:
    scene = leak_scene()
    st = RenderSettings(samples=4, max_bounces=4, seed=41)
    for _ in range(5):  # warm-up: numpy and Embree allocate their pools once
        assert_finite_film(render(scene, st))
    gc.collect()
    threads, before = threading.active_count(), rss_bytes()
    for i in range(20):
        film = render(scene, RenderSettings(samples=4, max_bounces=4, seed=i))
        assert_finite_film(film)
        # Abandon a progressive render after its first pass (what a cancelled F12 does). The
        # batch still in flight finishes in the background; wait for it, then count threads.
        renderer = Renderer(scene, st)
        passes = renderer.passes()
        next(passes)
        passes.close()
        renderer.wait_idle()
    gc.collect()
    growth = rss_bytes() - before
    # One render's working set here is ~10 MB; 40 more renders leaking even 1 MB each would
    # show. Allocator noise on a shared machine stays well under this bound.
    assert growth < 32 * 2**20, f"RSS grew {growth / 2**20:.1f} MB over 40 renders"
    assert threading.active_count() <= threads, (threading.active_count(), threads)


@pytest.mark.parametrize("noise_target", [0.0, 0.3])
def test_a_finished_render_frees_its_film_without_the_cycle_collector(noise_target) -> None:
    """Reference counting alone frees a renderer's film once the caller drops it: Python's cycle
    collector runs on object counts, which a few large arrays do not prompt, so a cycle through
    a renderer kept every tile's film of a tiled 8K render alive (+0.6 GB). Also for a tile,
    whose stop poll refers back to it, and with adaptive sampling's barriers."""
    scene = scenes.cornell_box(resolution=16)
    st = RenderSettings(samples=32, noise_target=noise_target, adaptive_min_samples=8)
    gc.collect()
    gc.disable()
    try:
        renderer = Renderer(scene, st)
        passes = sum(1 for _ in renderer.passes())  # (a loop variable would hold the film)
        renderer.wait_idle()
        film = weakref.ref(renderer.film)
        del renderer
        assert passes and film() is None
        tiled = TiledRender(scene, st, 8)
        for tile in tiled.tiles():
            passes = sum(1 for _ in tile.passes(lambda: False))
            tile.renderer.wait_idle()
            film = weakref.ref(tile.film)
        del tile
        assert passes and film() is None
    finally:
        gc.enable()


def test_rejected_samples_are_counted_and_never_written(monkeypatch) -> None:
    """trace_batch drops samples above integrator.MAX_SAMPLE (1e100: their squares could
    overflow the film) and counts them. Lowered to 0.5 here, the furnace's every sample
    (Le (1 + rho) = 0.9 at max_bounces = 0) is rejected: the film holds zeros, the count all."""
    from ember.kernel import integrator

    monkeypatch.setattr(integrator, "MAX_SAMPLE", 0.5)
    film = render(
        scenes.furnace(0.8, 0.5, resolution=4),
        RenderSettings(samples=8, max_bounces=0, strategy="bsdf", russian_roulette=False),
    )
    assert film.stats["rejected_samples"] == 16 * 8
    assert (film.mean() == 0).all() and (film.count == 8).all()
    assert_finite_film(film)
