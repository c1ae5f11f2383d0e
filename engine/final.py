"""Final renders (F12, `blender -b`, `bpy.ops.render.render`) and preview thumbnails: export ->
kernel -> result, tile by tile. Previews use fixed preview settings and print nothing.

Each view layer is traced in tiles of Tile Size (Performance > Memory, 2048 px as Cycles'
auto-tiling; kernel/tiles.py says how the stopping rules share them): one `begin_result(x, y,
w, h)` per tile, `update_result` while the kernel's passes arrive (throttled so the display
costs a bounded share of the render), `end_result` in a `finally`, and a black result merged if
no tile was (a render that never merges a result can crash Blender: `write_still` segfaulted,
exit 139). Before tracing, a render that would not fit in memory stops with one error
(engine/memory.py). Cancelling (`test_break()`, or KeyboardInterrupt under the bpy module) and
the time limit stop within one kernel poll (50 ms), dropping the batches in flight; the tiles
done and the samples of the current one stay. The status line shows the estimated relative
error of the image so far (the tiles traced, each from a sample of its rows, within its own
time budget). Errors reach the user through `engine.report`, warnings once each.
"""

from __future__ import annotations

import math
import time
import traceback
from contextlib import contextmanager
from dataclasses import replace

from ..kernel import Film, RenderSettings, SceneError, TiledRender
from ..kernel.distributed import ClusterError, ClusterTiledRender, task_result
from ..kernel.distributed import frame_films as cluster_frame_films
from ..kernel.film import noise_row_step
from ..kernel.tiles import Crop, Tile, TileSummary, image_stats
from . import distributed, memory
from .denoise import DenoiserUnavailable
from .denoise_frame import FrameDenoiser
from .export import export_scene
from .export.camera import border_crop
from .properties import preview_settings, render_settings, render_threads
from .result import ResultWriter, film_layout, pass_channels
from .throttle import Throttle

# Statistics of the last render() (for tools and tests; the status line shows the same).
last_stats: dict = {}

# The progressive display may take this share of the render time (under 5%, with a margin).
DISPLAY_BUDGET = 0.03
# ...but refreshes at most this often, whatever the image size.
DISPLAY_MIN_INTERVAL = 0.2
# The status line's noise estimate: this share of the render time, at most this often (from
# every k-th row, kernel/film.py's noise_row_step).
NOISE_BUDGET = 0.02
NOISE_MIN_INTERVAL = 0.5
# The black result merged when no tile was (an error before tracing): this corner of it.
FALLBACK_RESULT = 64


def cancel_requested(engine) -> bool:
    """engine.test_break(): Esc in the UI, the first Ctrl-C in `blender -b`. A module function
    so tests can simulate a cancel (bpy resolves RNA methods such as test_break before Python
    class attributes, so patching the engine class has no effect)."""
    return engine.test_break()


def render_border(render) -> tuple[float, float, float, float] | None:
    """The render border (min_x, max_x, min_y, max_y; 0..1, y up), or None when it is off."""
    if not render.use_border:
        return None
    return (render.border_min_x, render.border_max_x, render.border_min_y, render.border_max_y)


def result_size(border, width: int, height: int) -> tuple[int, int]:
    """Pixels of the render result: the border region (sized as the exporter sizes the kernel's
    crop), or the full frame. An empty border is left for the exporter to report."""
    if border is None:
        return width, height
    try:
        return border_crop(border, width, height)[2:]
    except SceneError:
        return width, height


# Blender's preview scene (preview.blend) hides its floor from camera rays with this material
# (alpha = 1 - Light Path's Is Camera Ray), so thumbnails show the object on a transparent
# background. Ember models neither alpha nor ray types and would show an opaque floor filling
# the thumbnail: previews leave it out (it then neither shades nor lights the object).
PREVIEW_HIDDEN_MATERIAL = "FloorHidden"


def is_hidden_preview_floor(obj) -> bool:
    return any(
        slot.material is not None and slot.material.name == PREVIEW_HIDDEN_MATERIAL
        for slot in obj.material_slots
    )


def settings_for(engine, scene) -> RenderSettings:
    """A preview thumbnail's fixed settings, or the scene's for a final render."""
    if engine.is_preview:
        return preview_settings(scene)
    return render_settings(scene, scene.frame_current)


class ResultTiles:
    """begin_result / end_result for the tiles of one view layer's result, `width` x
    `height` pixels whose top-left pixel is full-frame pixel `origin` (a render border's
    corner); `close()` merges a black corner if no tile was merged."""

    def __init__(self, engine, layer: str, width: int, height: int) -> None:
        self.engine, self.layer = engine, layer
        self.width, self.height = width, height
        self.origin = (0, 0)  # set from the exported camera's crop
        self.merged = False

    def rect(self, crop: Crop) -> tuple[int, int, int, int]:
        """A tile's (x, y, w, h) in begin_result's coordinates: relative to the result (the
        border), y counted from the bottom row up; crops count y from the top."""
        x, y, w, h = crop
        return x - self.origin[0], self.height - (y - self.origin[1]) - h, w, h

    @contextmanager
    def tile(self, crop: Crop):
        result = self.engine.begin_result(*self.rect(crop), layer=self.layer)
        try:
            yield result
        finally:
            self.engine.end_result(result)
            self.merged = True

    def close(self) -> None:
        if not self.merged:
            w, h = min(self.width, FALLBACK_RESULT), min(self.height, FALLBACK_RESULT)
            with self.tile((self.origin[0], self.origin[1] + self.height - h, w, h)):
                pass


def render(engine, depsgraph) -> None:
    """RenderEngine.render for one view layer: always ends with a merged result."""
    t0 = time.perf_counter()
    scene = depsgraph.scene_eval
    border = render_border(scene.render)
    w, h = result_size(border, engine.resolution_x, engine.resolution_y)
    results = ResultTiles(engine, depsgraph.view_layer.name, w, h)
    try:
        _render_into(engine, depsgraph, results, border, t0)
    except KeyboardInterrupt:
        # During export: nothing traced, nothing to keep; the result stays black.
        wall = time.perf_counter() - t0
        Status(engine, settings_for(engine, scene), w, h).finish(None, True, wall)
    except (SceneError, memory.NotEnoughMemory, ClusterError) as exc:
        engine.report({"ERROR"}, f"Ember: {exc}")
    except Exception as exc:  # noqa: BLE001 - Blender would print and swallow it
        traceback.print_exc()
        engine.report({"ERROR"}, f"Ember: internal error: {type(exc).__name__}: {exc}")
    finally:
        results.close()


def _render_into(engine, depsgraph, results: ResultTiles, border, t0: float) -> None:
    scene = depsgraph.scene_eval
    last_stats.clear()
    settings = settings_for(engine, scene)
    status = Status(engine, settings, results.width, results.height)
    if cancel_requested(engine):
        # Cancelled during an earlier view layer: this one stays black.
        status.finish(None, True, time.perf_counter() - t0)
        return
    frame_key = (scene.name, depsgraph.view_layer.name, scene.frame_current)
    pending = distributed.frames.take(frame_key)
    if pending is not None:  # rendered whole on the cluster: write its tiles
        results.origin = pending.origin
        transparent = scene.render.film_transparent
        denoiser = frame_denoiser(engine, scene, results)
        figures, cancelled = _write_frame(engine, pending, results, transparent, denoiser)
        status.finish(figures, cancelled, time.perf_counter() - t0)
        _denoise_stats(denoiser)
        return
    exported = export_scene(
        depsgraph,
        camera_object=engine.camera_override or scene.camera,
        resolution=(engine.resolution_x, engine.resolution_y),
        border=border,
        engine=engine,
        leave_out=is_hidden_preview_floor if engine.is_preview else None,
        bake_inputs=not engine.is_preview,
    )
    if not engine.is_preview:  # thumbnails are Blender's scene, not the user's: no warnings
        for warning in exported.warnings:
            engine.warn_once(f"Ember: {warning}")
    camera = exported.scene.camera
    rows, cols = camera.film_shape
    if (cols, rows) != (results.width, results.height):
        raise RuntimeError(
            f"exported film {cols}x{rows} does not match the render result "
            f"{results.width}x{results.height}"
        )
    results.origin = camera.crop[:2] if camera.crop is not None else (0, 0)
    transparent = scene.render.film_transparent
    layer = depsgraph.view_layer
    denoiser = frame_denoiser(engine, scene, results)
    guides = denoiser is not None and denoiser.guides != "RGB"
    layout, tile_size = film_layout(layer, transparent, guides), scene.ember.tile_size
    address = scene.ember.scheduler.strip() if not engine.is_preview else ""
    cluster = distributed.cluster_for(address) if address else None
    if cluster is not None and distributed.frames.submitting:
        args = (cluster, exported.scene, settings, layout, tile_size, results.origin)
        distributed.frames.submit(frame_key, *args)
        return  # the black result is merged; Blender's render of this frame writes it
    if cluster is not None:
        tiled = ClusterTiledRender(exported.scene, settings, tile_size, layout, cluster=cluster)
    else:
        tiled = TiledRender(exported.scene, settings, tile_size, layout)
    channels = denoised_channels(pass_channels(layer), denoiser, tiled.tile_count)
    memory.check(tiled, settings, channels, (results.width, results.height))
    cancelled = _trace_tiles(engine, tiled, results, status, transparent, denoiser)
    status.finish(tiled.stats(), cancelled, time.perf_counter() - t0)
    _denoise_stats(denoiser)


def frame_denoiser(engine, scene, results: ResultTiles) -> FrameDenoiser | None:
    """The denoiser of a final render with Denoise on (never of a thumbnail)."""
    props = scene.ember
    if engine.is_preview or not props.use_denoising:
        return None
    return FrameDenoiser(
        results.width,
        results.height,
        results.origin,
        props.denoising_input_passes,
        props.denoising_prefilter,
        render_threads(scene.render),
    )


def denoised_channels(channels: int, denoiser: FrameDenoiser | None, tiles: int) -> int:
    """The float channels a frame pixel takes with the denoiser (the memory check's count):
    its colour and guides (9), and with several tiles a copy of every pass (denoise_frame.py)."""
    if denoiser is None:
        return channels
    return channels + 9 + (channels if tiles > 1 else 0)


def _denoise_stats(denoiser: FrameDenoiser | None) -> None:
    last_stats["denoised"] = denoiser is not None and denoiser.denoised
    last_stats["denoise_seconds"] = denoiser.seconds if denoiser is not None else 0.0


def _denoise(engine, denoiser: FrameDenoiser) -> bool:
    """Run the denoiser; False, with one warning, when Open Image Denoise cannot be used."""
    try:
        return denoiser.run()
    except DenoiserUnavailable as exc:
        engine.warn_once(f"Ember: {exc}; the image is not denoised")
        return False


def _finish_denoising(engine, denoiser: FrameDenoiser, results: ResultTiles) -> None:
    """Denoise a frame of several tiles, written raw, and write each tile again."""
    if _denoise(engine, denoiser):
        for crop, writer in denoiser.tiles:
            with results.tile(crop) as result:
                writer.push(result)


def _write_frame(
    engine, pending, results: ResultTiles, transparent: bool, denoiser: FrameDenoiser | None
) -> tuple[dict, bool]:
    """Wait for a frame rendered whole on the cluster (Esc or Ctrl-C cancels its task), then
    write its tiles; (the image's figures, cancelled)."""
    try:
        result = task_result(pending.future, lambda: cancel_requested(engine))
    except KeyboardInterrupt:
        result = None
    if result is None:
        pending.future.cancel()
        return image_stats([], results.width * results.height, 0), True
    summaries = []
    for crop, film in cluster_frame_films(result):
        tile_scene = replace(pending.scene, camera=replace(pending.scene.camera, crop=crop))
        with results.tile(crop) as tile_result:
            writer = ResultWriter(engine, tile_result, tile_scene, transparent)
            writer.write(film)
        if denoiser is not None:
            denoiser.add(crop, writer, film)
        summaries.append(TileSummary.of_film(film))
    if denoiser is not None:
        _finish_denoising(engine, denoiser, results)
    return image_stats(summaries, results.width * results.height, len(summaries)), False


def _trace_tiles(
    engine,
    tiled: TiledRender,
    results: ResultTiles,
    status: Status,
    transparent: bool,
    denoiser: FrameDenoiser | None,
) -> bool:
    """Trace, write and merge each tile in turn, then denoise a frame of several tiles; True
    when the render was cancelled (then nothing is denoised)."""
    status.start_clock(tiled)
    single = tiled.tile_count == 1
    for tile in tiled.tiles():
        if _render_tile(engine, tile, results, status, transparent, denoiser, single):
            return True
    if denoiser is not None and not single:
        _finish_denoising(engine, denoiser, results)
    return False


def _render_tile(
    engine,
    tile: Tile,
    results: ResultTiles,
    status: Status,
    transparent: bool,
    denoiser: FrameDenoiser | None,
    single: bool,
) -> bool:
    """One tile: its result, trace, final write, merge; True when the render was cancelled.
    A function of its own, so its pass buffers are freed before the next tile's exist (unless
    the denoiser keeps them). A frame of one tile is denoised before its result ends."""
    with results.tile(tile.crop) as result:
        writer = ResultWriter(engine, result, tile.renderer.scene, transparent)
        cancelled = _trace(engine, tile, writer, status)
        t_write = time.perf_counter()
        writer.write(tile.film)
        status.write_seconds += time.perf_counter() - t_write
        if denoiser is not None and not cancelled:
            denoiser.add(tile.crop, writer, tile.film)
            if single and _denoise(engine, denoiser):
                writer.push()
    return cancelled


def _trace(engine, tile: Tile, writer: ResultWriter, status: Status) -> bool:
    """Iterate one tile's batches, refreshing the display when the budget allows; True when
    the render was cancelled."""
    passes = tile.passes(should_stop=status.should_stop)
    cancelled = False
    try:
        for film in passes:
            status.update(tile, film)
            if status.display.due():
                t = time.perf_counter()
                writer.write(film, progressive_only=True)
                status.display.done(time.perf_counter() - t)
    except KeyboardInterrupt:
        cancelled = True  # Ctrl-C under the bpy module: keep what was traced
    finally:
        passes.close()  # stops the workers if the loop was left early
        status.trace_seconds = time.perf_counter() - status.start
    return cancelled or cancel_requested(engine)


class Status:
    """Progress bar, status line, cancel poll, throttles and final statistics of a render."""

    def __init__(self, engine, settings: RenderSettings, width: int, height: int) -> None:
        self.engine = engine
        self.settings = settings
        self.width, self.height = width, height  # the result's
        self.display = Throttle(DISPLAY_BUDGET, DISPLAY_MIN_INTERVAL)
        self.noise_throttle = Throttle(NOISE_BUDGET, NOISE_MIN_INTERVAL)
        self.tiled: TiledRender | None = None
        self.tile_noise = math.inf  # the current tile's estimated relative RMSE, as last computed
        self.noise = math.inf  # the image's so far (the tiles traced), as last computed
        self.start = time.perf_counter()
        self.trace_seconds = 0.0  # start_clock() to the end of the kernel's loop
        self.write_seconds = 0.0  # the tiles' final writes

    def start_clock(self, tiled: TiledRender) -> None:
        """Tracing starts: the budgets count from here (the time limit from the first tile)."""
        self.tiled = tiled
        self.start = time.perf_counter()
        self.display.restart()
        self.noise_throttle.restart()

    def should_stop(self) -> bool:
        """The kernel's stop poll: a cancel (the tiles handle the time limit themselves)."""
        return cancel_requested(self.engine)

    def update(self, tile: Tile, film: Film) -> None:
        if self.noise_throttle.due():
            t = time.perf_counter()
            self.tile_noise = progressive_noise(film)
            self.noise = self.tiled.noise(self.tile_noise)
            self.noise_throttle.done(time.perf_counter() - t)
        self.engine.update_progress(self.progress(tile, film))
        figures = {**self.tiled.running_stats(film), "tile": tile.index + 1}
        figures["samples_per_pixel"] = film.stats["samples_per_pixel"]  # the tile's, as Cycles
        self.engine.update_stats("", self.text(figures, self.noise))

    def progress(self, tile: Tile, film: Film) -> float:
        """Fraction done by the nearest stopping rule: the tiles done plus the current one's
        share. Towards a noise target: the tile's relative MSE falls as 1/samples, so
        (target / noise)^2 of its work is done."""
        st = self.settings
        done = film.stats["samples_per_pixel"] / st.samples
        if st.noise_target and math.isfinite(self.tile_noise) and self.tile_noise > 0:
            done = max(done, (st.noise_target / self.tile_noise) ** 2)
        finished = sum(s.pixels for s in self.tiled.summaries)
        done = (finished + tile.pixels * min(done, 1.0)) / max(self.tiled.pixels, 1)
        if st.time_limit:
            done = max(done, (time.perf_counter() - self.start) / st.time_limit)
        return min(done, 1.0)

    def text(self, figures: dict, noise: float, seconds: float | None = None) -> str:
        """The status line from a stats dict (samples_per_pixel, seconds, rays_per_second,
        tiles and the tile shown); `seconds` defaults to the figures'."""
        st = self.settings
        seconds = figures["seconds"] if seconds is None else seconds
        text = f"Sample {figures['samples_per_pixel']:.1f}/{st.samples}"
        if figures.get("tiles", 1) > 1:
            text += f" | Tile {figures['tile']}/{figures['tiles']}"
        text += f" | {format_seconds(seconds)} | {figures['rays_per_second'] / 1e6:.2f} M rays/s"
        if math.isfinite(noise):  # unknown until every pixel traced has 2 samples
            text += f" | noise {format_percent(noise)}"
            if st.noise_target:
                text += f" (target {format_percent(st.noise_target)})"
        return text

    def stop_reason(self, figures: dict, cancelled: bool) -> str:
        st = self.settings
        if cancelled:
            return "cancelled"
        if figures.get("nothing_to_trace"):
            return "nothing_to_trace"
        if figures.get("time_limit_reached"):
            return "time_limit"
        if st.noise_target and figures.get("noise_target_met"):
            return "noise_target"
        return "samples"

    def finish(self, figures: dict | None, cancelled: bool, wall: float) -> None:
        """The final status line, last_stats and the console line; `figures` the image's
        (TiledRender.stats()), None when nothing was traced."""
        s = figures if figures is not None else image_stats([], self.width * self.height, 0)
        reason = self.stop_reason(s, cancelled)
        last_stats.update(
            samples_per_pixel=s["samples_per_pixel"],
            image_samples_min=s["count_min"],
            image_samples_max=s["count_max"],
            samples=s["samples"],
            seconds=s["seconds"],
            rays_per_second=s["rays_per_second"],
            rel_rmse_estimate=s["rel_rmse_estimate"],
            adaptive_shrinkage=s.get("adaptive_shrinkage"),
            adaptive_rounds=s.get("adaptive_rounds"),
            noise_target=self.settings.noise_target,
            time_limit=self.settings.time_limit,
            stop_reason=reason,
            tiles=s["tiles"],
            tiles_traced=s["tiles_traced"],
            display_seconds=self.display.seconds,
            display_updates=self.display.runs,
            noise_seconds=self.noise_throttle.seconds,
            noise_updates=self.noise_throttle.runs,
            trace_seconds=self.trace_seconds,
            final_write_seconds=self.write_seconds,
            wall_seconds=wall,
            cancelled=cancelled,
            width=self.width,
            height=self.height,
        )
        # Tracing time as the user counts it: up to the stop, batches dropped at a stop included.
        figures = {**s, "tile": s["tiles_traced"]}
        text = self.text(figures, s["rel_rmse_estimate"], max(self.trace_seconds, s["seconds"]))
        if reason != "samples":
            text += " | " + reason.replace("_", " ")
        last_stats["status"] = text
        self.engine.update_stats("", text)
        self.engine.update_progress(1.0)
        if not self.engine.is_preview:  # a line per thumbnail, per material edit, would flood
            self._print(text, s)

    def _print(self, text: str, s: dict) -> None:
        share = (self.display.seconds + self.noise_throttle.seconds) / max(s["seconds"], 1e-9)
        print(
            f"Ember: {self.width}x{self.height}, {text}; progressive display "
            f"{self.display.seconds:.3f} s in {self.display.runs} refreshes, noise estimate "
            f"{self.noise_throttle.seconds:.3f} s in {self.noise_throttle.runs} "
            f"({100 * share:.2f}% of tracing together), final write {self.write_seconds:.3f} s",
            flush=True,
        )


def progressive_noise(film: Film) -> float:
    """The film's estimated relative RMSE from every k-th row, so it reads ~NOISE_PIXELS
    (kernel/film.py; the rows a film without every pixel's second moment keeps)."""
    return film.relative_rmse_estimate(noise_row_step(film.height, film.width))


def format_seconds(seconds: float) -> str:
    minutes, sec = divmod(seconds, 60.0)
    return f"{int(minutes):02d}:{sec:05.2f}"


def format_percent(fraction: float) -> str:
    """4.1%, 12.3%, 0.35%: two significant digits below 1%."""
    percent = 100.0 * fraction
    return f"{percent:.1f}%" if percent >= 1.0 else f"{percent:.2f}%"
