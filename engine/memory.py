"""Before tracing: the memory a render needs against what the system can give it.

A render that cannot fit stops with one error naming the resolution and the memory it needs
(`engine.report`, so `bpy.ops.render.render` raises RuntimeError with it), instead of swapping
for minutes or being killed by the system. The estimate adds, for the largest tile:
- Blender's RenderResult: 4-byte floats for every channel of every enabled pass over the whole
  result, plus the tile's own result while it is written (benchmarks/memory.py, "Blender
  alone", measured 22 B/px at 4K with Combined only: 16 for the frame, the rest the tile's);
- Ember's film of the tile (FilmLayout.bytes_per_pixel; the adaptive pilot's half film too);
- the tile's pass buffers (ResultWriter: 4-byte floats per channel);
- the batches in flight: those tracing (in worker processes, TOGETHER per worker) and one being
  splatted, BATCH_BYTES_PER_PATH each path.
The scene, its BVHs and Blender itself are already resident when this runs (after export and
preparation), so the figure the system reports as available has paid for them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..kernel import RenderSettings, TiledRender
from ..kernel.render import PILOT_HALF_LAYOUT, film_layout
from ..kernel.workers import TOGETHER

# Peak memory of tracing one batch, per path: measured 190 B/path for 65536 paths of the
# 1080p Cornell box (benchmarks/memory.py: peak RSS growth around integrator.trace_batch, its
# arrays and its lane pool; 187 at 1 bounce); doubled, as the integrator's layout may change.
BATCH_BYTES_PER_PATH = 384
# A worker process's own interpreter, numpy, Embree and scene (when batches trace in worker
# processes): measured 60 MB each at 1080p (benchmarks/memory.py); rounded up.
WORKER_PROCESS_BYTES = 64e6
GB = 1e9


class NotEnoughMemory(Exception):
    """The render would need more memory than the system has available."""


@dataclass(frozen=True)
class MemoryEstimate:
    blender: float  # Blender's RenderResult (frame + one tile)
    film: float  # Ember's film of the largest tile (and the adaptive pilot's half)
    buffers: float  # the tile's pass buffers
    batches: float  # the batches in flight
    workers: float = 0.0  # worker processes beyond their batches

    @property
    def total(self) -> float:
        return self.blender + self.film + self.buffers + self.batches + self.workers


def estimate(tiled: TiledRender, settings: RenderSettings, channels: int) -> MemoryEstimate:
    """The bytes a tiled render of `channels` float channels of passes adds (module docstring)."""
    tile_w, tile_h = max(((w, h) for _, _, w, h in tiled.crops), key=lambda s: s[0] * s[1])
    tile = tile_w * tile_h
    layout = film_layout(tiled.layout, settings)
    film = layout.bytes_per_pixel(tile_h, tile_w) * tile
    if settings.noise_target > 0:
        film += PILOT_HALF_LAYOUT.bytes_per_pixel(tile_h, tile_w) * tile
    processes = settings.threads >= 2 and settings.workers != "threads"
    tracing = settings.threads * (TOGETHER if processes else 1)
    batches = (tracing + 1) * settings.batch_size * BATCH_BYTES_PER_PATH
    blender = 4.0 * channels * (tiled.pixels + tile)
    workers = settings.threads * WORKER_PROCESS_BYTES if processes else 0.0
    return MemoryEstimate(blender, film, 4.0 * channels * tile, batches, workers)


def available_bytes() -> float | None:
    """Memory the system can give this process without swapping: Linux's MemAvailable
    (proc(5): "an estimate of how much memory is available for starting new applications,
    without swapping"), lowered to what a cgroup memory limit leaves (containers); None where
    neither can be read (other systems: the render is not checked)."""
    free = _meminfo_available()
    limit = _cgroup_left()
    if free is None:
        return limit
    return free if limit is None else min(free, limit)


def _meminfo_available() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _cgroup_left() -> float | None:
    """What this process's memory cgroup leaves: limit - usage, from cgroup v2's memory.max and
    memory.current, else v1's memory.limit_in_bytes and memory.usage_in_bytes as a container
    mounts them (/sys/fs/cgroup/memory); None when unlimited or unknown."""
    try:
        rel = Path("/proc/self/cgroup").read_text().strip().split("::", 1)[1]
        group = Path("/sys/fs/cgroup") / rel.lstrip("/")
        limit = (group / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return float(limit) - float((group / "memory.current").read_text())
    except (OSError, IndexError, ValueError):
        pass
    try:
        v1 = Path("/sys/fs/cgroup/memory")
        limit = float((v1 / "memory.limit_in_bytes").read_text())
        if limit >= 2.0**62:  # the kernel's "no limit" (PAGE_COUNTER_MAX pages)
            return None
        return limit - float((v1 / "memory.usage_in_bytes").read_text())
    except (OSError, ValueError):
        return None


def check(tiled: TiledRender, settings: RenderSettings, channels: int, size: tuple[int, int]):
    """Raise NotEnoughMemory when the render of `size` (the result's pixels, w x h) would need
    more than is available."""
    need = estimate(tiled, settings, channels)
    have = available_bytes()
    if have is None or need.total <= have:
        return
    w, h = size
    tile_w = max(c[2] for c in tiled.crops)
    tile_h = max(c[3] for c in tiled.crops)
    raise NotEnoughMemory(
        f"a {w}x{h} render needs about {need.total / GB:.1f} GB of memory "
        f"(Blender's render result {need.blender / GB:.1f} GB, Ember's film and buffers for "
        f"{tile_w}x{tile_h} tiles {(need.film + need.buffers + need.batches) / GB:.1f} GB), "
        f"but {max(have, 0) / GB:.1f} GB are available. Lower the resolution, the passes or "
        "Performance > Memory > Tile Size"
    )
