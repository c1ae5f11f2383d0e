"""The Rendered viewport's progressive refinement, on one background thread.

The main thread (engine/viewport.py) hands in a kernel Scene, its RenderSettings and the view's
Camera; the worker prepares the scene once (BVHs, lights), then renders the view progressively:
first at a resolution of at most COARSE_PIXELS pixels, one sample (80x45 for 1280x720), then at
each halved divider down to the final one (Blender's viewport Pixel Size), then more samples at
that resolution up to `settings.samples`. Each stage's image replaces the last. A new scene,
view or setting restarts from the coarse image within one kernel poll (50 ms); a view change
reuses the prepared scene (PreparedScene.with_camera), only new geometry or settings rebuild it.

Images are premultiplied RGBA float32 with row 0 at the bottom (GPU order), published under a
lock for the main thread to draw. This module imports nothing from Blender: the worker only
ever sees numpy arrays and kernel objects. `close()` stops the worker and waits for it and for
the kernel threads of the batches it abandoned, so no thread outlives the session.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from dataclasses import dataclass, fields, replace

import numpy as np

from ..kernel import Camera, FilmLayout, Renderer, RenderSettings, Scene
from ..kernel.integrator import PreparedScene
from .result import PassContext, fill_combined
from .throttle import Throttle

# The first image has at most this many pixels: 1280x720 renders at 1/16 (80x45) first, in
# 27 ms median after a view move with 100k triangles on 2 cores (benchmarks/viewport.py; 1/8
# took 61 ms), then 160x90 and so on.
COARSE_PIXELS = 1 << 12
# Paths per batch at most: a restart waits for at most one batch of the old view (they are not
# cancellable mid-way), tens of milliseconds on two cores.
VIEWPORT_BATCH = 1 << 13
# While samples accumulate at the final resolution, images are published at most every 0.1 s
# and within 5% of the time (turning a 1280x720 film into RGBA takes ~10 ms).
PUBLISH_BUDGET, PUBLISH_INTERVAL = 0.05, 0.1
_FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclass(frozen=True)
class ViewImage:
    """One published image. pixels: (H, W, 4) float32 premultiplied RGBA, row 0 at the bottom."""

    pixels: np.ndarray
    version: int  # increases with every image published by the session
    divider: int  # screen pixels per image pixel along each axis
    samples_per_pixel: float
    final: bool  # the last image of the view: the refinement is done


@dataclass(frozen=True)
class ViewJob:
    """Everything an image depends on; `generation` increases with every change."""

    scene: Scene
    settings: RenderSettings
    camera: Camera
    transparent: bool
    pixel_size: int
    generation: int


def resolution_levels(
    width: int, height: int, pixel_size: int = 1, coarse_pixels: int = COARSE_PIXELS
) -> list[int]:
    """Dividers from the coarse first image to the final one, each half the last."""
    divider = max(1, pixel_size)
    while (width / divider) * (height / divider) > coarse_pixels:
        divider *= 2
    levels = []
    while divider >= max(1, pixel_size):
        levels.append(divider)
        divider //= 2
    return levels


def level_camera(camera: Camera, divider: int) -> Camera:
    """The view's camera with width / divider x height / divider pixels over the same screen
    window (the image is stretched over the region when drawn)."""
    width = max(1, math.ceil(camera.width / divider))
    height = max(1, math.ceil(camera.height / divider))
    return replace(camera, width=width, height=height, crop=None)


def same_camera(a: Camera | None, b: Camera | None) -> bool:
    """Field-wise equality (Camera holds a numpy matrix, so == would be ambiguous)."""
    if a is None or b is None:
        return a is b
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        if f.name == "world_from_camera"
        else getattr(a, f.name) == getattr(b, f.name)
        for f in fields(Camera)
    )


def preparation_key(settings: RenderSettings) -> RenderSettings:
    """The settings a PreparedScene depends on: all but the sample count and the scheduling."""
    return replace(settings, samples=1, batch_size=1, threads=1, time_limit=0.0, noise_target=0.0)


class ViewportSession:
    """Refines the current view on a worker thread; see the module docstring.

    update() (main thread) sets what changed and restarts; latest() is the newest image;
    busy says the refinement is not finished; close() stops everything."""

    def __init__(self, coarse_pixels: int = COARSE_PIXELS) -> None:
        self.coarse_pixels = coarse_pixels
        self._cond = threading.Condition()
        self._scene: Scene | None = None
        self._settings: RenderSettings | None = None
        self._camera: Camera | None = None
        self._transparent = False
        self._pixel_size = 1
        self._generation = 0
        self._done_generation = 0
        self._image: ViewImage | None = None
        self._closing = False
        self._thread: threading.Thread | None = None
        self.error: str | None = None  # the worker's last failure, for the main thread to report
        self.stats = {"prepares": 0, "restarts": 0, "images": 0}
        # (generation, divider, samples per pixel) of the latest images, oldest first.
        self.published: list[tuple[int, int, float]] = []

    # ---- main thread -------------------------------------------------------------------------
    def update(
        self,
        *,
        scene: Scene | None = None,
        settings: RenderSettings | None = None,
        camera: Camera | None = None,
        transparent: bool | None = None,
        pixel_size: int | None = None,
    ) -> bool:
        """Replace what is given (None = unchanged); restart when anything differs. Returns
        whether the refinement restarted."""
        with self._cond:
            changed = False
            if scene is not None and scene is not self._scene:
                self._scene, changed = scene, True
            if settings is not None and settings != self._settings:
                self._settings, changed = settings, True
            if camera is not None and not same_camera(camera, self._camera):
                self._camera, changed = camera, True
            if transparent is not None and transparent != self._transparent:
                self._transparent, changed = transparent, True
            if pixel_size is not None and pixel_size != self._pixel_size:
                self._pixel_size, changed = pixel_size, True
            ready = None not in (self._scene, self._settings, self._camera)
            if not (changed and ready) or self._closing:
                return False
            self._generation += 1
            self.stats["restarts"] += 1
            self.error = None
            if self._thread is None:
                # A daemon: should Blender quit without freeing the engine, the thread must
                # not keep the process alive (close() joins it in every other case).
                self._thread = threading.Thread(
                    target=self._run, name="ember-viewport", daemon=True
                )
                self._thread.start()
            self._cond.notify_all()
            return True

    def latest(self) -> ViewImage | None:
        return self._image

    @property
    def busy(self) -> bool:
        """A view is being refined (or waits for the worker to start on it)."""
        return not self._closing and self._done_generation != self._generation

    def wait_for_image(self, newer_than: int = 0, timeout: float | None = None):
        """The latest image once one with a version above `newer_than` is published (the
        images between may be skipped), or None at the timeout, at close, or when the
        refinement ended without one (tests, benchmarks)."""
        with self._cond:
            self._cond.wait_for(
                lambda: (
                    (self._image is not None and self._image.version > newer_than)
                    or self._closing
                    or not self.busy
                ),
                timeout,
            )
            image = self._image
        return image if image is not None and image.version > newer_than else None

    def wait_until_idle(self, timeout: float | None = None) -> bool:
        """True once the current view is fully refined (tests, benchmarks)."""
        with self._cond:
            return self._cond.wait_for(lambda: not self.busy, timeout)

    def close(self) -> None:
        """Stop the worker and wait for it and for the kernel threads it started."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join()

    # ---- worker thread -----------------------------------------------------------------------
    def _next_job(self) -> ViewJob | None:
        with self._cond:
            self._cond.wait_for(lambda: self._closing or self._generation != self._done_generation)
            if self._closing:
                return None
            return ViewJob(
                self._scene,
                self._settings,
                self._camera,
                self._transparent,
                self._pixel_size,
                self._generation,
            )

    def _stale(self, job: ViewJob) -> bool:
        return self._closing or job.generation != self._generation

    def _finished(self, job: ViewJob) -> None:
        with self._cond:
            self._done_generation = max(self._done_generation, job.generation)
            self._cond.notify_all()

    def _run(self) -> None:
        prepared: tuple | None = None  # (scene, preparation_key, PreparedScene)
        while (job := self._next_job()) is not None:
            try:
                key = preparation_key(job.settings)
                if prepared is None or prepared[0] is not job.scene or prepared[1] != key:
                    if prepared is not None:
                        prepared[2].close()
                    prepared = (job.scene, key, PreparedScene(job.scene, job.settings))
                    self.stats["prepares"] += 1
                if self._refine(job, prepared[2]):
                    self._finished(job)
            except Exception as exc:  # noqa: BLE001 - no Blender here to report to: keep it
                traceback.print_exc()
                self.error = f"{type(exc).__name__}: {exc}"
                self._finished(job)
        if prepared is not None:
            prepared[2].close()

    def _refine(self, job: ViewJob, prepared: PreparedScene) -> bool:
        """Every level of the view; False when a change made the job stale on the way."""
        size = (job.camera.width, job.camera.height)
        levels = resolution_levels(*size, job.pixel_size, self.coarse_pixels)
        for divider in levels:
            final = divider == levels[-1]
            view = prepared.with_camera(level_camera(job.camera, divider))
            settings = replace(
                job.settings,
                samples=job.settings.samples if final else 1,
                batch_size=min(job.settings.batch_size, VIEWPORT_BATCH),
                time_limit=0.0,
                noise_target=0.0,
            )
            # The viewport shows Combined only: colour sums and counts, alpha when transparent.
            layout = FilmLayout(
                alpha=job.transparent, depth=False, normal=False, cost=False, moments="none"
            )
            renderer = Renderer(view.scene, settings, prepared=view, layout=layout)
            try:
                if not self._trace_level(job, renderer, divider, final):
                    return False
            finally:
                renderer.wait_idle()  # batches abandoned at a restart: let them end here
        return True

    def _trace_level(self, job: ViewJob, renderer: Renderer, divider: int, final: bool) -> bool:
        """Trace one resolution level, publishing as it goes; False when the job went stale."""
        throttle = Throttle(PUBLISH_BUDGET, PUBLISH_INTERVAL)
        pixels = renderer.film.count.size
        passes = renderer.passes(should_stop=lambda: self._stale(job))
        try:
            for film in passes:
                if self._stale(job):
                    return False
                # Work is sample-major: once `pixels` samples are in, every pixel has one, so
                # the image has no black holes. Coarse levels show only when complete.
                if final and film.stats["samples"] >= pixels and throttle.due():
                    spent = self._publish(job, renderer, divider, final=False)
                    throttle.done(spent)
        finally:
            passes.close()
        if self._stale(job):
            return False
        self._publish(job, renderer, divider, final=final)
        return True

    def _publish(self, job: ViewJob, renderer: Renderer, divider: int, final: bool) -> float:
        """Convert the film to a ViewImage and make it the latest; returns the seconds spent."""
        t0 = time.perf_counter()
        film = renderer.film
        pixels = np.empty((film.height, film.width, 4), np.float32)
        with np.errstate(over="ignore"):  # radiance beyond float32 becomes inf, then the cap
            fill_combined(film, PassContext(renderer.scene, job.transparent), pixels[::-1])
        np.minimum(pixels, _FLOAT32_MAX, out=pixels)
        with self._cond:
            if self._stale(job):
                return time.perf_counter() - t0
            version = (self._image.version if self._image is not None else 0) + 1
            self._image = ViewImage(
                pixels, version, divider, film.stats["samples_per_pixel"], final
            )
            self.stats["images"] += 1
            spp = film.stats["samples_per_pixel"]
            self.published = [*self.published[-63:], (job.generation, divider, spp)]
            self._cond.notify_all()
        return time.perf_counter() - t0
