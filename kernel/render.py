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
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout

import numpy as np

from .adaptive import DecisionCancelled, Moments, allocation_from_pilot, samples_to_add
from .film import Film
from .integrator import trace_batch
from .prepare import PreparedScene
from .scene import Scene
from .settings import RenderSettings

BARRIER = None  # work-stream marker: wait until every batch so far is splatted
# Largest factor by which the image's samples grow in one adaptive round: the prediction of k
# rests on the current estimate, so a round may not bet far beyond it.
GROWTH = 4.0
STOP_POLL_SECONDS = 0.05  # how often a cancel is checked while a batch traces


class Renderer:
    """Prepare once, then iterate `passes()` for progressive films.

    prepared: a PreparedScene of this scene to reuse instead of building one (typically
    `other.with_camera(scene.camera)`, as the viewport does for view moves and resolutions).
    track_cost: fill film.cost_sum (rays per sample); by default only with a noise target.
    """

    def __init__(
        self,
        scene: Scene,
        settings: RenderSettings,
        prepared: PreparedScene | None = None,
        track_cost: bool | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.scene = scene
        self.settings = settings
        self.prepared = PreparedScene(scene, settings) if prepared is None else prepared
        rows, cols = scene.camera.film_shape
        self.film = Film(rows, cols)
        self.adaptive = settings.noise_target > 0
        # Rays per sample of each pixel (film.cost_sum): adaptive sampling weighs pixels by it;
        # otherwise only on request (benchmarks), as counting it is a scatter per ray kind.
        self.track_cost = self.adaptive if track_cost is None else track_cost
        # The odd-indexed half of the pilot, for adaptive.py's cross-validation.
        self.pilot = min(settings.adaptive_min_samples, settings.samples)
        self.pilot_half = Film(rows, cols) if self.adaptive else None
        self._stop_requested: Callable[[], bool] = lambda: False  # set by passes()
        self.film.stats["prepare_seconds"] = time.perf_counter() - t0

    # ---- work generation ---------------------------------------------------------------------
    def _batch(self, total: int) -> int:
        """Batch size for `total` paths: at most settings.batch_size, and a whole number of
        batches per thread, so the last batches do not leave a thread idle (a 64x64 pilot of
        16 spp is exactly one default batch: one of two threads would sit out the round)."""
        st = self.settings
        batches = -(-total // st.batch_size)
        batches = -(-batches // st.threads) * st.threads
        return max(1, -(-total // batches))

    def _uniform_work(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        n_pix = self.film.count.size
        total = n_pix * self.settings.samples
        step = self._batch(total)
        for start in range(0, total, step):
            flat = np.arange(start, min(start + step, total), dtype=np.int64)
            yield flat % n_pix, flat // n_pix

    def _adaptive_work(self):
        st, film = self.settings, self.film
        n_pix = film.count.size
        done = np.zeros(n_pix, np.int64)
        add = np.full(n_pix, self.pilot, np.int64)
        rounds = 0
        allocation = None
        while add.any():
            pixels = np.flatnonzero(add)
            total = int(add.sum())
            yield from _expand(pixels, done[pixels], add[pixels], self._batch(total))
            yield BARRIER
            done += add
            rounds += 1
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
                        self._stop_requested,
                    )
                except DecisionCancelled:
                    break
                film.stats["adaptive_shrinkage"] = allocation.shrinkage
                film.stats["adaptive_predicted_gain"] = allocation.predicted_gain
            if self._stop_requested():
                break  # a cancel while the round's estimate was computed
            add = samples_to_add(
                allocation.shape, done, rel_var, st.noise_target, st.samples, GROWTH
            )
        film.stats["adaptive_rounds"] = rounds

    # ---- the loop ------------------------------------------------------------------------------
    def passes(self, should_stop: Callable[[], bool] | None = None) -> Iterator[Film]:
        """Trace batch after batch, yielding the film after each one is splatted."""
        st = self.settings
        t0 = time.perf_counter()
        if self.prepared.nothing_to_trace:
            self._count_untraced_samples()
            self.prepared.close()
            return
        work = self._adaptive_work() if self.adaptive else self._uniform_work()
        inflight: deque = deque()
        waiting = False  # at a barrier: submit nothing until the in-flight batches are splatted
        pool = self._pool = ThreadPoolExecutor(st.threads)

        def submit() -> None:
            nonlocal waiting
            if st.time_limit and time.perf_counter() - t0 >= st.time_limit:
                return
            if waiting:
                if inflight:
                    return
                waiting = False
            nxt = next(work, False)
            if nxt is BARRIER:
                waiting = True
                submit()
            elif nxt is not False:
                inflight.append(pool.submit(trace_batch, self.prepared, *nxt, self.track_cost))

        def stop_requested() -> bool:
            return should_stop is not None and bool(should_stop())

        self._stop_requested = stop_requested  # the adaptive decisions poll it too

        for _ in range(st.threads):
            submit()
        try:
            while inflight:
                res = _wait(inflight[0], stop_requested)
                if res is None:
                    break  # cancelled while a batch was tracing: drop it, keep the film
                # The finished batch stays in `inflight` until splatted, so a barrier reached by
                # this submit waits for it: the next round's decisions must see its samples.
                if not waiting:
                    submit()  # keep the workers busy while this batch is splatted
                self._splat(res)
                self._update_stats(res, time.perf_counter() - t0)
                inflight.popleft()
                while len(inflight) < st.threads:
                    before = len(inflight)
                    submit()  # refill, e.g. once a barrier has cleared
                    if len(inflight) == before:
                        break
                yield self.film
                if stop_requested():
                    break
        finally:
            # Never wait for batches still tracing: a cancel returns within one poll. They finish
            # in the background holding their own references to the prepared scene.
            pool.shutdown(wait=False, cancel_futures=True)
        self.film.stats["rel_rmse_estimate"] = self.film.relative_rmse_estimate()
        self.prepared.close()

    def _count_untraced_samples(self) -> None:
        """A scene in which no camera ray meets anything: every sample is exactly 0, with alpha
        0 and no depth, so the film traced would be the empty film with its counts. Count them
        without tracing (with a noise target the pilot already meets it: zero variance)."""
        film, st = self.film, self.settings
        per_pixel = self.pilot if self.adaptive else st.samples
        film.count[:] = per_pixel
        s = film.stats
        s["nothing_to_trace"] = True
        s["samples"] = per_pixel * film.count.size
        s["samples_per_pixel"] = float(per_pixel)
        s["rel_rmse_estimate"] = 0.0
        if self.adaptive:
            s["noise_target_met"], s["adaptive_rounds"] = True, 1

    def wait_idle(self) -> None:
        """Block until batches abandoned by a cancel have finished tracing (tests, tools)."""
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(wait=True)

    def _splat(self, res) -> None:
        self.film.splat(
            res.pixel, res.radiance, res.alpha, res.depth, res.normal, res.cost, res.holdout
        )
        if self.pilot_half is not None:
            half = (res.sample < self.pilot) & (res.sample % 2 == 1)
            if half.any():
                self.pilot_half.splat(
                    res.pixel[half],
                    res.radiance[half],
                    res.alpha[half],
                    res.depth[half],
                    res.normal[half],
                    res.cost[half],
                    None if res.holdout is None else res.holdout[half],
                )

    def _update_stats(self, res, seconds: float) -> None:
        s = self.film.stats
        s["samples"] += res.pixel.size
        s["passes"] += 1
        s["rejected_samples"] += res.rejected
        for k, v in res.rays.items():
            s["rays"][k] = s["rays"].get(k, 0) + v
        s["seconds"] = seconds
        total_rays = sum(s["rays"].values())
        s["rays_total"] = total_rays
        s["samples_per_pixel"] = s["samples"] / self.film.count.size
        s["samples_per_second"] = s["samples"] / max(seconds, 1e-9)
        s["rays_per_second"] = total_rays / max(seconds, 1e-9)


def _wait(future, stop_requested: Callable[[], bool]):
    """The batch's result, or None as soon as stop_requested() turns true (polled every 50 ms)."""
    while True:
        try:
            return future.result(timeout=STOP_POLL_SECONDS)
        except FutureTimeout:
            if stop_requested():
                return None


def _expand(pixels: np.ndarray, start: np.ndarray, count: np.ndarray, batch: int):
    """(pixel, sample) pairs for count[i] samples of pixels[i] from index start[i], in batches."""
    end = np.cumsum(count)
    total = int(end[-1]) if end.size else 0
    for b0 in range(0, total, batch):
        flat = np.arange(b0, min(b0 + batch, total), dtype=np.int64)
        owner = np.searchsorted(end, flat, side="right")
        first_of_owner = end[owner] - count[owner]
        yield pixels[owner], start[owner] + (flat - first_of_owner)


def render(
    scene: Scene,
    settings: RenderSettings | None = None,
    should_stop: Callable[[], bool] | None = None,
    track_cost: bool | None = None,
) -> Film:
    """Render `scene` to completion, or until should_stop() or the time limit; return the film
    (track_cost: see Renderer)."""
    renderer = Renderer(scene, settings or RenderSettings(), track_cost=track_cost)
    for _ in renderer.passes(should_stop):
        pass
    return renderer.film
