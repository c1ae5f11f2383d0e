"""Tiled rendering: the frame (or its render border) in square tiles, one film at a time.

Memory then grows with the tile, not the image, as in Cycles' auto-tiling (Performance >
Memory > Tile Size, 2048 px by default). The scene is prepared once (its BVHs serve every tile,
PreparedScene.with_camera); each tile is a Renderer over the camera cropped to it. A pixel's
random numbers are keyed by its full-frame index (Camera.frame_pixel), so a tile holds exactly
the samples the untiled render gives its pixels.

Stopping rules across tiles:
- samples: every tile gets them all;
- time limit: the whole render's. Each tile gets the time left in proportion to its share of the
  pixels left, so every tile is traced and tracing ends at the limit; time a tile leaves unused
  goes to the tiles after it. (Cycles restarts the limit for each tile: its
  RenderScheduler::reset_for_next_tile resets the start time, so N tiles may take N limits.)
- noise target: per tile. Each tile samples adaptively until its own estimate meets the target,
  so the image's, the pixel-weighted mean of the tiles' relative MSE, meets it too. A single
  decision over the whole image could move samples between tiles and spend fewer, but would need
  every pixel's statistics at once: the memory tiles avoid.
- cancel: the tiles done stay, the current one keeps its samples, the rest are not traced.

The image's noise estimate is the tiles' combined by pixel count (`combined_noise`). Each
tile's pads its 3x3 neighbourhoods at the tile's own edges, so it differs a little from the
untiled estimate (measured on the 64 px Cornell boxes at 16 spp: within 0.03% with 8 to 32 px
tiles under the large light, 0.2-1.5% under the small one; pixel values do not differ at all).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

from .film import FULL_LAYOUT, Film, FilmLayout
from .prepare import PreparedScene
from .render import Renderer
from .scene import Camera, Scene
from .settings import RenderSettings

Crop = tuple[int, int, int, int]  # (x0, y0 from the top, w, h) in full-frame pixels


def tile_crops(camera: Camera, tile_size: int) -> list[Crop]:
    """The tiles of the camera's rendered window (its crop, or the full frame), at most
    tile_size a side, row by row from the top."""
    if tile_size < 1:
        raise ValueError(f"tile size must be >= 1, not {tile_size}")
    x0, y0, w, h = camera.crop or (0, 0, camera.width, camera.height)
    return [
        (x0 + x, y0 + y, min(tile_size, w - x), min(tile_size, h - y))
        for y in range(0, h, tile_size)
        for x in range(0, w, tile_size)
    ]


@dataclass
class Tile:
    """One tile's render: its crop, its Renderer (and film), and its share of the time."""

    index: int
    crop: Crop
    renderer: Renderer
    deadline: float | None  # perf_counter() at which its time runs out, None without a limit
    timed_out: bool = False

    @property
    def film(self) -> Film:
        return self.renderer.film

    @property
    def pixels(self) -> int:
        return self.crop[2] * self.crop[3]

    def passes(self, should_stop: Callable[[], bool] | None = None) -> Iterator[Film]:
        """The Renderer's passes; the time running out stops it as a cancel would (the
        batches in flight are dropped, so the tile ends within a poll of its deadline)."""

        def stop() -> bool:
            if should_stop is not None and should_stop():
                return True
            if self.deadline is not None and time.perf_counter() >= self.deadline:
                self.timed_out = True
            return self.timed_out

        yield from self.renderer.passes(stop)
        # The kernel also stops submitting batches at the limit by itself: a tile whose last
        # batch ended just before its deadline, short of its samples, ran out of time too.
        if self.deadline is not None and time.perf_counter() >= self.deadline:
            self.timed_out = self.timed_out or not self._complete()

    def _complete(self) -> bool:
        s, st = self.film.stats, self.renderer.settings
        if st.noise_target > 0:
            return bool(s.get("noise_target_met"))
        return s["samples"] >= st.samples * self.pixels


@dataclass
class TileSummary:
    """What the image's statistics need of a tile once its film is gone."""

    pixels: int
    stats: dict
    count_min: int
    count_max: int
    rel_mse: float  # its relative RMSE estimate squared (inf while unknown)
    timed_out: bool

    @staticmethod
    def of(tile: Tile) -> TileSummary:
        return TileSummary.of_film(tile.film, tile.timed_out)

    @staticmethod
    def of_film(film: Film, timed_out: bool = False) -> TileSummary:
        """The summary of a tile's film (rendered here or by a cluster's worker)."""
        rel = film.stats.get("rel_rmse_estimate")
        if rel is None:  # its loop was left early (Ctrl-C): estimate now
            rel = film.relative_rmse_estimate()
        counts = film.count
        return TileSummary(
            film.count.size,
            dict(film.stats),
            int(counts.min()),
            int(counts.max()),
            rel * rel,
            timed_out or bool(film.stats.get("time_limit_reached")),
        )


@dataclass
class TiledRender:
    """Render `scene` tile by tile: iterate `tiles()`, trace each one's `passes()`, read the
    image's figures from `stats()` (the tiles traced so far, the current one included)."""

    scene: Scene
    settings: RenderSettings
    tile_size: int
    layout: FilmLayout = FULL_LAYOUT
    summaries: list[TileSummary] = field(default_factory=list)

    def __post_init__(self) -> None:
        t0 = time.perf_counter()
        self._prepare()
        self.crops = tile_crops(self.scene.camera, self.tile_size)
        self.pixels = sum(w * h for _, _, w, h in self.crops)
        self.current: Tile | None = None
        self.started = 0.0  # perf_counter() when tiles() began: the time limit counts from it
        self.prepare_seconds = time.perf_counter() - t0

    def _prepare(self) -> None:
        """What every tile shares: the prepared scene, whose BVHs serve every tile."""
        self.prepared = PreparedScene(self.scene, self.settings)

    def _renderer(self, camera: Camera, settings: RenderSettings) -> Renderer:
        """A tile's renderer: the shared prepared scene seen through the tile's camera."""
        view = self.prepared.with_camera(camera)
        return Renderer(view.scene, settings, prepared=view, layout=self.layout)

    @property
    def tile_count(self) -> int:
        return len(self.crops)

    def tiles(self) -> Iterator[Tile]:
        """Each tile in turn, with its share of the time limit (module docstring)."""
        self.started = start = time.perf_counter()
        limit = self.settings.time_limit
        left = self.pixels
        for index, crop in enumerate(self.crops):
            pixels = crop[2] * crop[3]
            deadline = None
            if limit:
                now = time.perf_counter()
                if index > 0 and now >= start + limit:
                    break  # no time left: the remaining tiles stay black, as when cancelled
                deadline = now + max(start + limit - now, 0.0) * pixels / left
            left -= pixels
            self.current = self._tile(index, crop, deadline)
            yield self.current
            self.summaries.append(TileSummary.of(self.current))
            self.current = None

    def _tile(self, index: int, crop: Crop, deadline: float | None) -> Tile:
        camera = replace(self.scene.camera, crop=crop)
        settings = self.settings
        if deadline is not None:  # the kernel stops submitting batches at it too
            settings = replace(settings, time_limit=max(deadline - time.perf_counter(), 1e-9))
        return Tile(index, crop, self._renderer(camera, settings), deadline)

    def tile_summaries(self) -> list[TileSummary]:
        """The finished tiles' summaries and the current tile's as it stands."""
        current = [TileSummary.of(self.current)] if self.current is not None else []
        return self.summaries + current

    def stats(self) -> dict:
        """The image's figures over the tiles traced so far (module docstring): the same keys
        as Film.stats, samples per pixel over the whole image's pixels."""
        s = image_stats(self.tile_summaries(), self.pixels, self.tile_count)
        s["prepare_seconds"] = self.prepare_seconds
        return s

    def running_stats(self, film: Film) -> dict:
        """The sums of `stats()` while `film` (the current tile's) fills: cheap enough for
        every batch (no pass over the film's pixels)."""
        parts = [s.stats for s in self.summaries] + [film.stats]
        return {**summed_stats(parts, self.pixels), "tiles": self.tile_count}

    def noise(self, current_noise: float | None = None) -> float:
        """The image's estimated relative RMSE over the tiles traced so far: the root of the
        pixel-weighted mean of their relative MSE (each tile's mean over its pixels). With
        `current_noise`, that value stands for the current tile's (a cheaper estimate)."""
        done = [(s.pixels, s.rel_mse) for s in self.summaries]
        if self.current is not None:
            rel = current_noise
            if rel is None:
                rel = TileSummary.of(self.current).rel_mse ** 0.5
            done.append((self.current.pixels, rel * rel))
        return combined_noise(done)


def combined_noise(parts: list[tuple[int, float]]) -> float:
    """sqrt(sum(P_i m_i) / sum(P_i)) of (pixels P_i, relative MSE m_i); inf if any m_i is
    unknown (inf) or there is nothing."""
    pixels = sum(p for p, _ in parts)
    if not pixels or any(not math.isfinite(m) for _, m in parts):
        return float("inf")
    return math.sqrt(sum(p * m for p, m in parts) / pixels)


def summed_stats(parts: list[dict], pixels: int) -> dict:
    """Film.stats' counters summed over tiles' stats, the rates over their summed seconds,
    samples per pixel over `pixels` (the image's)."""
    s: dict = {"samples": 0, "rays": {}, "rejected_samples": 0, "passes": 0, "seconds": 0.0}
    for part in parts:
        for key in ("samples", "rejected_samples", "passes", "seconds"):
            s[key] += part[key]
        for kind, n in part["rays"].items():
            s["rays"][kind] = s["rays"].get(kind, 0) + n
    seconds = max(s["seconds"], 1e-9)
    s["rays_total"] = sum(s["rays"].values())
    s["samples_per_pixel"] = s["samples"] / max(pixels, 1)
    s["samples_per_second"] = s["samples"] / seconds
    s["rays_per_second"] = s["rays_total"] / seconds
    return s


def image_stats(tiles: list[TileSummary], pixels: int, tile_count: int) -> dict:
    """The figures of Film.stats for the whole image, from its tiles' (pixels: the image's)."""
    s = summed_stats([t.stats for t in tiles], pixels)
    s["rel_rmse_estimate"] = combined_noise([(t.pixels, t.rel_mse) for t in tiles])
    s["tiles"], s["tiles_traced"] = tile_count, len(tiles)
    s["time_limit_reached"] = any(t.timed_out for t in tiles)
    s["count_min"] = min((t.count_min for t in tiles), default=0)
    s["count_max"] = max((t.count_max for t in tiles), default=0)
    if tiles and all(t.stats.get("nothing_to_trace") for t in tiles):
        s["nothing_to_trace"] = True
    _adaptive_stats(s, tiles)
    return s


def _adaptive_stats(s: dict, tiles: list[TileSummary]) -> None:
    """Adaptive sampling's figures: the target met when every tile met it; the most rounds a
    tile took; the mean cross-validated shrinkage (that of the one tile, untiled)."""
    met = [t.stats["noise_target_met"] for t in tiles if "noise_target_met" in t.stats]
    if met:
        s["noise_target_met"] = all(met) and len(met) == len(tiles)
    rounds = [t.stats["adaptive_rounds"] for t in tiles if "adaptive_rounds" in t.stats]
    if rounds:
        s["adaptive_rounds"] = max(rounds)
    shrink = [t.stats["adaptive_shrinkage"] for t in tiles if "adaptive_shrinkage" in t.stats]
    if shrink:
        s["adaptive_shrinkage"] = sum(shrink) / len(shrink)
