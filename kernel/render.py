"""The render loop: batches of (pixel, sample) paths traced on worker threads, splatted in order.

Uniform sampling walks the flat index space sample-major (all pixels of sample 0, then sample 1,
...) in equal batches (a whole number per thread, so none idles at the end), and the image depends
on neither the thread count nor the batch size nor the time batches take.
Each yield is one batch: callers refresh displays, check for cancellation, and may stop early;
the film then holds every sample traced so far (a pixel's mean uses its own sample count).

Adaptive sampling (settings.noise_target > 0) works in rounds. Round one is a uniform pilot
of adaptive_min_samples per pixel; from it adaptive.py fixes the shape of the allocation
(n_i proportional to sqrt(v_i / c_i), each pixel's from its neighbours' samples, shrunk toward
uniform by cross-validation). Each later round raises the image-wide scale k so the predicted
error meets the target, at most GROWTH-fold more samples a round, until the image's own error
estimate (Film.relative_rmse_estimate) is at or below the target, or every pixel that would
get more is at `samples`. Every sample is in the image; adaptive.py says why the means stay
unbiased.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import replace

import numpy as np

from .adaptive import DecisionCancelled, Moments, allocation_from_pilot, samples_to_add
from .film import Film, FilmLayout
from .prepare import PreparedScene
from .scene import Scene
from .settings import RenderSettings
from .work import Batch, PixelRanges, SampleRange, Work
from .workers import batch_executor

BARRIER = None  # work-stream marker: wait until every batch so far is splatted
# Largest factor by which the image's samples grow in one adaptive round: the prediction of k
# rests on the current estimate, so a round may not bet far beyond it.
GROWTH = 4.0
STOP_POLL_SECONDS = 0.05  # how often a cancel is checked while a batch traces
TAPER_BATCHES = 4  # per thread: the last batches of a long render, traced as halves


# The pilot's odd half feeds adaptive.py's cross-validation, which reads its moments only.
PILOT_HALF_LAYOUT = FilmLayout(alpha=False, depth=False, normal=False, cost=False)
KERNEL_LAYOUT = FilmLayout(cost=False)


class Renderer:
    """Prepare once, then iterate `passes()` for progressive films.

    prepared: a PreparedScene of this scene to reuse instead of building one (typically
    `other.with_camera(scene.camera)`, as the viewport does for view moves and resolutions).
    layout: the accumulators the film keeps (default: every pass but the rays per sample,
    whose count costs a scatter per ray kind); adaptive sampling adds the per-pixel second
    moment and costs it needs.
    """

    def __init__(
        self,
        scene: Scene,
        settings: RenderSettings,
        prepared: PreparedScene | None = None,
        layout: FilmLayout = KERNEL_LAYOUT,
    ) -> None:
        self.scene = scene
        self.settings = settings
        self._prepared = prepared
        rows, cols = scene.camera.film_shape
        self.adaptive = settings.noise_target > 0
        self.film = Film(rows, cols, film_layout(layout, settings))
        # What batches report beyond radiance and alpha: what the film keeps (workers.Tracked).
        film = self.film
        self.track = (film.cost_sum is not None, film.albedo_sum is not None,
                      film.depth_sum is not None, film.normal_sum is not None)  # fmt: skip
        # The odd-indexed half of the pilot, for adaptive.py's cross-validation.
        self.pilot = min(settings.adaptive_min_samples, settings.samples)
        self.pilot_half = Film(rows, cols, PILOT_HALF_LAYOUT) if self.adaptive else None
        self._stop_requested: Callable[[], bool] = lambda: False  # set by passes()
        self.film.stats["prepare_seconds"] = 0.0

    @property
    def prepared(self) -> PreparedScene:
        """The scene prepared to trace, built on first use: a cluster's client makes the
        decisions of a Renderer but traces nothing, so it never builds BVHs."""
        if self._prepared is None:
            t0 = time.perf_counter()
            self._prepared = PreparedScene(self.scene, self.settings)
            self.film.stats["prepare_seconds"] = time.perf_counter() - t0
        return self._prepared

    # ---- work generation ---------------------------------------------------------------------
    def _batch(self, total: int) -> int:
        """Batch size for `total` paths: at most settings.batch_size, and a whole number of
        batches per thread, so the last batches do not leave a thread idle (a 64x64 pilot of
        16 spp is exactly one default batch: one of two threads would sit out the round)."""
        st = self.settings
        batches = -(-total // st.batch_size)
        batches = -(-batches // st.threads) * st.threads
        return max(1, -(-total // batches))

    def _batches(self, work: Work) -> Iterator[Batch]:
        """The batches of `work` (_batch), the last TAPER_BATCHES per thread cut in halves
        when that is at most a quarter of them: the workers then run dry within about half a
        batch of each other at the end, not a whole one (two workers, 256x256 Cornell box at
        64 spp: one sat idle for 53-186 ms of a 2.8 s render, waiting for the other's last
        two batches). Halves trace as fast per path (pairs of 32768 against 65536)."""
        size = self._batch(work.total)
        count, threads = -(-work.total // size), self.settings.threads
        tapered = TAPER_BATCHES * threads if threads > 1 else 0
        whole = count - tapered if 4 * tapered <= count else count
        for k, (pixel, sample) in enumerate(work.batches(size)):
            if k < whole or pixel.size < 2:
                yield pixel, sample
                continue
            half = (pixel.size + 1) // 2
            yield pixel[:half], sample[:half]
            yield pixel[half:], sample[half:]

    def _uniform_work(self) -> Iterator[Batch]:
        return self._batches(SampleRange(self.film.count.size, 0, self.settings.samples))

    def _adaptive_work(self) -> Iterator[Batch | None]:
        for work in self.adaptive_rounds():
            yield from self._batches(work)
            yield BARRIER

    def adaptive_rounds(
        self, should_stop: Callable[[], bool] | None = None
    ) -> Iterator[PixelRanges]:
        """The adaptive rounds' work: the pilot, then each round's samples. The caller traces a
        round's work into `film` (and the pilot's odd samples into `pilot_half`) before asking
        for the next: each decision reads what the rounds so far put in the film. Worker
        processes of a cluster can trace a round (kernel/distributed.py): the decisions stay
        here, on the merged film. should_stop (default: passes()'s) is polled by the decision
        between bands of rows, so a cancel never waits for a whole 1080p decision."""
        st, film = self.settings, self.film
        stop = should_stop if should_stop is not None else (lambda: self._stop_requested())
        n_pix = film.count.size
        done = np.zeros(n_pix, np.int64)
        add = np.full(n_pix, self.pilot, np.int64)
        rounds = 0
        allocation = None
        while add.any():
            pixels = np.flatnonzero(add)
            yield PixelRanges(pixels, done[pixels], add[pixels])
            done += add
            rounds += 1
            film.stats["adaptive_rounds"] = rounds
            rel_var = film.relative_variance_per_sample()
            # As Film.relative_rmse_estimate: unknown (inf) while a pixel has fewer than 2.
            n = film.count
            estimate = float(np.sqrt((rel_var / n).mean())) if n.min() >= 2 else float("inf")
            film.stats["noise_target_met"] = estimate <= st.noise_target
            if estimate <= st.noise_target:
                break
            if allocation is None:
                cost = film.cost_sum / np.maximum(film.count, 1)
                try:
                    allocation = allocation_from_pilot(
                        Moments.of(film),
                        Moments.of(self.pilot_half),
                        cost,
                        film.height,
                        film.width,
                        stop,
                    )
                except DecisionCancelled:
                    break
                film.stats["adaptive_shrinkage"] = allocation.shrinkage
                film.stats["adaptive_predicted_gain"] = allocation.predicted_gain
            if stop():
                break  # a cancel while the round's estimate was computed
            add = samples_to_add(
                allocation.shape, done, rel_var, st.noise_target, st.samples, GROWTH
            )

    # ---- the loop ------------------------------------------------------------------------------
    def passes(
        self, should_stop: Callable[[], bool] | None = None, work: Work | None = None
    ) -> Iterator[Film]:
        """Trace batch after batch, yielding the film after each one is splatted.

        work: trace these samples only (kernel/work.py), with no stopping rule but the time
        limit and should_stop; by default the settings' samples, or adaptive rounds."""
        st = self.settings
        prepared = self.prepared  # built before the clock starts: the time limit is tracing's
        t0 = time.perf_counter()
        if prepared.nothing_to_trace:
            self._count_untraced_samples(work)
            self.prepared.close()
            return
        if work is not None:
            batches = self._batches(work)
        else:
            batches = self._adaptive_work() if self.adaptive else self._uniform_work()
        paths = work.total if work is not None else self.film.count.size * st.samples
        pool = self._pool = batch_executor(self.prepared, st, self.track, paths)
        feed = _Feeder(batches, pool, t0 + st.time_limit if st.time_limit else None)

        def stop_requested() -> bool:
            return should_stop is not None and bool(should_stop())

        self._stop_requested = stop_requested  # the adaptive decisions poll it too
        feed.refill(pool.in_flight)
        try:
            while feed.inflight:
                res = _wait(feed.inflight[0], stop_requested)
                if res is None:
                    break  # cancelled while a batch was tracing: drop it, keep the film
                # The finished batch stays in flight until splatted, so a barrier reached by
                # this submit waits for it: the next round's decisions must see its samples.
                if not feed.waiting:
                    feed.submit()  # keep the workers busy while this batch is splatted
                try:
                    self._splat(res)
                finally:
                    pool.release(feed.inflight[0])  # its arrays may be the worker's reply slot
                self._update_stats(res, time.perf_counter() - t0)
                feed.inflight.popleft()
                feed.refill(pool.in_flight)  # e.g. once a barrier has cleared
                yield self.film
                if stop_requested():
                    break
        finally:
            # Never wait for batches still tracing: a cancel returns within one poll. They finish
            # in the background holding their own references to the prepared scene.
            pool.shutdown(wait=False)
            # should_stop may refer back to this renderer (a tile's does): no cycle through it.
            self._stop_requested = lambda: False
        self.film.stats["rel_rmse_estimate"] = self.film.relative_rmse_estimate()
        self.prepared.close()

    def _count_untraced_samples(self, work: Work | None) -> None:
        """A scene in which no camera ray meets anything: every sample is exactly 0, with alpha
        0 and no depth, so the film traced would be the empty film with its counts. Count them
        without tracing (with a noise target the pilot already meets it: zero variance)."""
        film, st = self.film, self.settings
        n_pix = film.count.size
        if work is None:
            per_pixel = self.pilot if self.adaptive else st.samples
            work = SampleRange(n_pix, 0, per_pixel)
        counts = work.counts(n_pix)
        film.count += counts.astype(film.count.dtype)
        s = film.stats
        s["nothing_to_trace"] = True
        s["samples"] = int(counts.sum())
        s["samples_per_pixel"] = s["samples"] / max(n_pix, 1)
        s["rel_rmse_estimate"] = 0.0
        if self.adaptive and work is None:
            s["noise_target_met"], s["adaptive_rounds"] = True, 1

    def wait_idle(self) -> None:
        """Block until batches abandoned by a cancel have finished tracing (tests, tools)."""
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(wait=True)

    def _splat(self, res) -> None:
        self.film.splat(
            res.pixel, res.radiance, res.alpha, res.depth, res.normal, res.cost, res.holdout,
            res.albedo, res.feature_normal,
        )  # fmt: skip
        if self.pilot_half is not None:
            half = (res.sample < self.pilot) & (res.sample % 2 == 1)
            if half.any():
                self.pilot_half.splat(
                    res.pixel[half],
                    res.radiance[half],
                    res.alpha[half],
                    None if res.depth is None else res.depth[half],
                    None if res.normal is None else res.normal[half],
                    res.cost[half],
                    None if res.holdout is None else res.holdout[half],
                )

    def _update_stats(self, res, seconds: float) -> None:
        add_counters(self.film.stats, res.pixel.size, res.rejected, res.rays)
        update_rates(self.film.stats, self.film.count.size, seconds)


def add_counters(stats: dict, samples: int, rejected: int, rays: dict, passes: int = 1) -> None:
    """Add what a batch (or a worker's task) traced to a film's stats counters."""
    stats["samples"] += samples
    stats["passes"] += passes
    stats["rejected_samples"] += rejected
    for k, v in rays.items():
        stats["rays"][k] = stats["rays"].get(k, 0) + v


def update_rates(stats: dict, pixels: int, seconds: float) -> None:
    """The figures derived from the counters, after `seconds` of tracing a film of `pixels`."""
    stats["seconds"] = seconds
    total_rays = sum(stats["rays"].values())
    stats["rays_total"] = total_rays
    stats["samples_per_pixel"] = stats["samples"] / pixels
    stats["samples_per_second"] = stats["samples"] / max(seconds, 1e-9)
    stats["rays_per_second"] = total_rays / max(seconds, 1e-9)


class _Feeder:
    """Submits the work stream's batches to the pool until `deadline` (perf_counter(), None
    for none); after a BARRIER, nothing until the batches in flight are splatted. A class, not
    a closure that calls itself at a barrier: such a closure refers to itself, a cycle that kept
    the renderer's film alive until Python's cycle collector ran (large arrays do not prompt
    it: a tiled 8K render kept every tile's film, +0.6 GB)."""

    def __init__(self, work, pool, deadline: float | None) -> None:
        self.work, self.pool, self.deadline = work, pool, deadline
        self.inflight: deque = deque()
        self.waiting = False  # at a barrier

    def submit(self) -> None:
        """Submit the next batch, if the time, the work and a barrier allow."""
        while True:
            if self.deadline is not None and time.perf_counter() >= self.deadline:
                return
            if self.waiting:
                if self.inflight:
                    return
                self.waiting = False
            nxt = next(self.work, False)
            if nxt is BARRIER:
                self.waiting = True
                continue
            if nxt is not False:
                self.inflight.append(self.pool.submit(*nxt))
            return

    def refill(self, in_flight: int) -> None:
        """Submit until `in_flight` batches are in flight, or nothing more may be submitted."""
        while len(self.inflight) < in_flight:
            before = len(self.inflight)
            self.submit()
            if len(self.inflight) == before:
                return


def film_layout(layout: FilmLayout, settings: RenderSettings) -> FilmLayout:
    """`layout` plus what the stopping rules read: adaptive sampling decides from every
    pixel's second moment and its rays per sample."""
    if settings.noise_target > 0:
        return replace(layout, cost=True, moments="all")
    return layout


def _wait(future, stop_requested: Callable[[], bool]):
    """The batch's result, or None as soon as stop_requested() turns true (polled every 50 ms)."""
    while True:
        try:
            return future.result(timeout=STOP_POLL_SECONDS)
        except FutureTimeout:
            if stop_requested():
                return None


def render(
    scene: Scene,
    settings: RenderSettings | None = None,
    should_stop: Callable[[], bool] | None = None,
    layout: FilmLayout = KERNEL_LAYOUT,
) -> Film:
    """Render `scene` to completion, or until should_stop() or the time limit; return the film
    (layout: see Renderer)."""
    renderer = Renderer(scene, settings or RenderSettings(), layout=layout)
    for _ in renderer.passes(should_stop):
        pass
    return renderer.film
