"""Final renders (F12, `blender -b`, `bpy.ops.render.render`) and preview thumbnails: export ->
kernel -> result. Previews use fixed preview settings and print nothing.

One `begin_result` per view layer, `update_result` while the kernel's passes arrive (throttled so
the display costs a bounded share of the render), one `end_result` in a `finally`: a render that
never merges a result can crash Blender (`write_still` segfaulted, exit 139). Cancelling
(`test_break()`, or KeyboardInterrupt under the bpy module) and the time limit stop within one
kernel poll (50 ms), dropping the batches in flight, and keep the samples already traced. The status
line shows the estimated relative error of the image (Film.relative_rmse_estimate on a sample of
rows, within its own time budget). Errors reach the user through `engine.report`, warnings once
each.
"""

from __future__ import annotations

import math
import time
import traceback

from ..kernel import Film, Renderer, RenderSettings, SceneError
from .export import export_scene
from .export.camera import border_crop
from .properties import preview_settings, render_settings
from .result import ResultWriter
from .throttle import Throttle

# Statistics of the last render() (for tools and tests; the status line shows the same).
last_stats: dict = {}

# The progressive display may take this share of the render time (issue 3: under 5%).
DISPLAY_BUDGET = 0.03
# ...but refreshes at most this often, whatever the image size.
DISPLAY_MIN_INTERVAL = 0.2
# The status line's noise estimate: this share of the render time, at most this often...
NOISE_BUDGET = 0.02
NOISE_MIN_INTERVAL = 0.5
# ...from every k-th row (with its 3x3 neighbourhoods), k chosen to read about this many pixels:
# the whole image up to 256x256, every 32nd row at 1080p (tens of ms instead of ~0.3 s).
NOISE_PIXELS = 1 << 16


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


def render(engine, depsgraph) -> None:
    """RenderEngine.render for one view layer: always ends with a merged result."""
    t0 = time.perf_counter()
    scene = depsgraph.scene_eval
    border = render_border(scene.render)
    w, h = result_size(border, engine.resolution_x, engine.resolution_y)
    result = engine.begin_result(0, 0, w, h, layer=depsgraph.view_layer.name)
    try:
        _render_into(engine, depsgraph, result, border, t0)
    except KeyboardInterrupt:
        # During export: nothing traced, nothing to keep; the result stays black.
        wall = time.perf_counter() - t0
        Status(engine, settings_for(engine, scene)).finish(Film(h, w), True, 0.0, wall)
    except SceneError as exc:
        engine.report({"ERROR"}, f"Ember: {exc}")
    except Exception as exc:  # noqa: BLE001 - Blender would print and swallow it
        traceback.print_exc()
        engine.report({"ERROR"}, f"Ember: internal error: {type(exc).__name__}: {exc}")
    finally:
        engine.end_result(result)


def _render_into(engine, depsgraph, result, border, t0: float) -> None:
    scene = depsgraph.scene_eval
    last_stats.clear()
    settings = settings_for(engine, scene)
    if cancel_requested(engine):
        # Cancelled during an earlier view layer: this one stays black. (np.zeros only reserves
        # the film's memory, so an empty film for the figures costs nothing.)
        film = Film(result.resolution_y, result.resolution_x)
        Status(engine, settings).finish(film, True, 0.0, time.perf_counter() - t0)
        return
    exported = export_scene(
        depsgraph,
        camera_object=engine.camera_override or scene.camera,
        resolution=(engine.resolution_x, engine.resolution_y),
        border=border,
        engine=engine,
        leave_out=is_hidden_preview_floor if engine.is_preview else None,
    )
    if not engine.is_preview:  # thumbnails are Blender's scene, not the user's: no warnings
        for warning in exported.warnings:
            engine.warn_once(f"Ember: {warning}")
    rows, cols = exported.scene.camera.film_shape
    if (cols, rows) != (result.resolution_x, result.resolution_y):
        raise RuntimeError(
            f"exported film {cols}x{rows} does not match the render result "
            f"{result.resolution_x}x{result.resolution_y}"
        )
    writer = ResultWriter(engine, result, exported.scene, scene.render.film_transparent)
    renderer = Renderer(exported.scene, settings)
    status = Status(engine, settings)
    film, cancelled = _trace(engine, renderer, writer, status)
    t_write = time.perf_counter()
    writer.write(film)
    status.finish(film, cancelled, time.perf_counter() - t_write, time.perf_counter() - t0)


def _trace(engine, renderer: Renderer, writer: ResultWriter, status: Status) -> tuple[Film, bool]:
    """Iterate the kernel's batches, refreshing the display when the budget allows."""
    status.start_clock()
    passes = renderer.passes(should_stop=status.should_stop)
    cancelled = False
    try:
        for film in passes:
            status.update(film)
            if status.display.due():
                t = time.perf_counter()
                writer.write(film, progressive_only=True)
                status.display.done(time.perf_counter() - t)
    except KeyboardInterrupt:
        cancelled = True  # Ctrl-C under the bpy module: keep what was traced
    finally:
        passes.close()  # stops the workers if the loop was left early
        status.trace_seconds = time.perf_counter() - status.start
    return renderer.film, cancelled or cancel_requested(engine)


class Status:
    """Progress bar, status line, stopping rules, throttles and final statistics of a render."""

    def __init__(self, engine, settings: RenderSettings) -> None:
        self.engine = engine
        self.settings = settings
        self.display = Throttle(DISPLAY_BUDGET, DISPLAY_MIN_INTERVAL)
        self.noise_throttle = Throttle(NOISE_BUDGET, NOISE_MIN_INTERVAL)
        self.noise = math.inf  # the image's estimated relative RMSE, as last computed
        self.start = time.perf_counter()
        self.trace_seconds = 0.0  # start_clock() to the end of the kernel's loop
        self.timed_out = False

    def start_clock(self) -> None:
        """Tracing starts: the time limit and the budgets count from here."""
        self.start = time.perf_counter()
        self.display.restart()
        self.noise_throttle.restart()

    def should_stop(self) -> bool:
        """The kernel's stop poll: a cancel, or the time limit (the kernel itself only stops
        starting batches at the limit; this also drops the ones in flight)."""
        if cancel_requested(self.engine):
            return True
        limit = self.settings.time_limit
        if limit and time.perf_counter() - self.start >= limit:
            self.timed_out = True
        return self.timed_out

    def update(self, film: Film) -> None:
        if self.noise_throttle.due():
            t = time.perf_counter()
            self.noise = progressive_noise(film)
            self.noise_throttle.done(time.perf_counter() - t)
        self.engine.update_progress(self.progress(film))
        self.engine.update_stats("", self.text(film, self.noise))

    def progress(self, film: Film) -> float:
        """Fraction done by the nearest stopping rule. Towards a noise target: the image's
        relative MSE falls as 1/samples, so (target / noise)^2 of the work is done."""
        s, st = film.stats, self.settings
        done = s["samples_per_pixel"] / st.samples
        if st.time_limit:
            done = max(done, s["seconds"] / st.time_limit)
        if st.noise_target and math.isfinite(self.noise) and self.noise > 0:
            done = max(done, (st.noise_target / self.noise) ** 2)
        return min(done, 1.0)

    def text(self, film: Film, noise: float, seconds: float | None = None) -> str:
        """The status line; `seconds` defaults to the film's (the time of its last batch)."""
        s, st = film.stats, self.settings
        seconds = s["seconds"] if seconds is None else seconds
        text = (
            f"Sample {s['samples_per_pixel']:.1f}/{st.samples} | "
            f"{format_seconds(seconds)} | {s['rays_per_second'] / 1e6:.2f} M rays/s"
        )
        if math.isfinite(noise):  # unknown until every pixel has 2 samples
            text += f" | noise {format_percent(noise)}"
            if st.noise_target:
                text += f" (target {format_percent(st.noise_target)})"
        return text

    def stop_reason(self, film: Film, cancelled: bool) -> str:
        st, s = self.settings, film.stats
        if cancelled:
            return "cancelled"
        if s.get("nothing_to_trace"):
            return "nothing_to_trace"
        if self.timed_out or (st.time_limit and s["seconds"] >= st.time_limit):
            return "time_limit"
        if st.noise_target and s.get("noise_target_met"):
            return "noise_target"
        return "samples"

    def finish(self, film: Film, cancelled: bool, write_seconds: float, wall: float) -> None:
        s = film.stats
        # The kernel sets it when its loop ends; not when the loop was closed by Ctrl-C.
        noise = s.get("rel_rmse_estimate")
        if noise is None:
            noise = film.relative_rmse_estimate()
        reason = self.stop_reason(film, cancelled)
        last_stats.update(
            samples_per_pixel=s["samples_per_pixel"],
            image_samples_min=int(film.count.min()) if film.count.size else 0,
            image_samples_max=int(film.count.max()) if film.count.size else 0,
            samples=s["samples"],
            seconds=s["seconds"],
            rays_per_second=s["rays_per_second"],
            rel_rmse_estimate=noise,
            adaptive_shrinkage=s.get("adaptive_shrinkage"),
            adaptive_rounds=s.get("adaptive_rounds"),
            noise_target=self.settings.noise_target,
            time_limit=self.settings.time_limit,
            stop_reason=reason,
            display_seconds=self.display.seconds,
            display_updates=self.display.runs,
            noise_seconds=self.noise_throttle.seconds,
            noise_updates=self.noise_throttle.runs,
            trace_seconds=self.trace_seconds,
            final_write_seconds=write_seconds,
            wall_seconds=wall,
            cancelled=cancelled,
            width=film.width,
            height=film.height,
        )
        # Tracing time as the user counts it: up to the stop, batches dropped at a stop included.
        text = self.text(film, noise, max(self.trace_seconds, s["seconds"]))
        if reason != "samples":
            text += " | " + reason.replace("_", " ")
        last_stats["status"] = text
        self.engine.update_stats("", text)
        self.engine.update_progress(1.0)
        if self.engine.is_preview:
            return  # one line per thumbnail, for every material edit, would flood the console
        share = (self.display.seconds + self.noise_throttle.seconds) / max(s["seconds"], 1e-9)
        print(
            f"Ember: {film.width}x{film.height}, {text}; progressive display "
            f"{self.display.seconds:.3f} s in {self.display.runs} refreshes, noise estimate "
            f"{self.noise_throttle.seconds:.3f} s in {self.noise_throttle.runs} "
            f"({100 * share:.2f}% of tracing together), final write {write_seconds:.3f} s",
            flush=True,
        )


def progressive_noise(film: Film) -> float:
    """The image's estimated relative RMSE, from every k-th row so it reads ~NOISE_PIXELS."""
    row_step = max(1, round(film.height * film.width / NOISE_PIXELS))
    return film.relative_rmse_estimate(row_step)


def format_seconds(seconds: float) -> str:
    minutes, sec = divmod(seconds, 60.0)
    return f"{int(minutes):02d}:{sec:05.2f}"


def format_percent(fraction: float) -> str:
    """4.1%, 12.3%, 0.35%: two significant digits below 1%."""
    percent = 100.0 * fraction
    return f"{percent:.1f}%" if percent >= 1.0 else f"{percent:.2f}%"
