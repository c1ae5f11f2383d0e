"""Peak memory per pixel of a 1-sample render through Blender: Ember, Cycles, and Blender alone.

Each render runs in its own subprocess (`--child`), so one render's peak never hides in
another's: the child imports bpy, builds the Cornell box (examples/cornell_box.build), resets
the kernel's peak-RSS counter to the current RSS (writing 5 to /proc/self/clear_refs, proc(5)'s
way to reset VmHWM), calls `bpy.ops.render.render()` and reports VmHWM - VmRSS before the call:
the bytes the render added at its peak, divided by the pixels. "Blender alone" is a render
engine that writes Combined in tiles of 2048 px (Cycles' default tile size) through
begin_result / end_result from a buffer it allocated before the peak was reset: Blender's own
share, its RenderResult, which every engine pays. Ember and Cycles run with 1 sample, max
bounces 1 (memory does not depend on them; time does), 2 render threads, no denoising, no
adaptive sampling (benchmarks/cycles_compare.py's settings). Where Ember traces in worker
processes, their whole peak RSS (interpreter included) is added to its figure. Ember's rows
also give the memory
engine/memory.py estimates for that render. Last, the peak memory of tracing one batch of
65536 paths in the kernel (integrator.trace_batch, 1080p Cornell box, 8 bounces), per path:
what engine/memory.py's BATCH_BYTES_PER_PATH rests on.

    ./ember python benchmarks/memory.py                       # 1080p, 4K, 8K; prints a table
    ./ember python benchmarks/memory.py --out docs/memory/README.md
    ./ember python benchmarks/memory.py --resolutions 1080p --engines EMBER
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESOLUTIONS = {"1080p": (1920, 1080), "4K": (3840, 2160), "8K": (7680, 4320)}
ENGINES = ("BLENDER", "EMBER", "CYCLES")
LABELS = {"BLENDER": "Blender alone", "EMBER": "Ember", "CYCLES": "Cycles"}
NULL_TILE = 2048  # Cycles' default tile size (its Performance > Memory > Tile Size)
BATCH_PATHS = 1 << 16  # Ember's default batch size


def status_kb(field: str) -> int:
    """A `VmRSS:`-style field of /proc/self/status, in kB (1024 bytes)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def peak_growth(run) -> tuple[int, float]:
    """(bytes the peak RSS grew by while run() ran, seconds)."""
    gc.collect()
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # VmHWM := VmRSS
    before = status_kb("VmRSS")
    t0 = time.perf_counter()
    run()
    seconds = time.perf_counter() - t0
    return (status_kb("VmHWM") - before) * 1024, seconds


def register_null_engine(bpy, width: int, height: int) -> str:
    """A render engine that writes Combined tile by tile (2048 px) from one buffer allocated
    now, before the peak is reset: what the render adds is Blender's share alone (Blender
    allocates a pass's pixels only when they are first written)."""
    import numpy as np

    tile = min(NULL_TILE, width) * min(NULL_TILE, height)
    buffer = np.full(tile * 4, 0.5, np.float32)  # filled, so its pages are resident already

    class NullEngine(bpy.types.RenderEngine):
        bl_idname = "MEMORY_NULL"
        bl_label = "Blender alone"

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)  # without it every render fails (a TypeError)

        def render(self, depsgraph) -> None:
            w, h = self.resolution_x, self.resolution_y
            for y in range(0, h, NULL_TILE):
                for x in range(0, w, NULL_TILE):
                    tw, th = min(NULL_TILE, w - x), min(NULL_TILE, h - y)
                    result = self.begin_result(x, y, tw, th)
                    rect = result.layers[0].passes.find_by_name("Combined", "").rect
                    rect.foreach_set(buffer[: tw * th * 4])
                    self.end_result(result)

    bpy.utils.register_class(NullEngine)
    return NullEngine.bl_idname


def render_child(engine: str, width: int, height: int, threads: int) -> dict:
    """One render in this process; the figures as a dict."""
    import bpy

    import ember
    from ember.benchmarks.cycles_compare import configure_cycles, configure_ember
    from ember.examples import cornell_box

    ember.register()
    null = register_null_engine(bpy, width, height)
    scene = cornell_box.build(resolution=(width, height), samples=1)
    if engine == "CYCLES":
        configure_cycles(scene, 1, 0, threads, bounces=1)
    else:
        configure_ember(scene, 1, 0, threads, bounces=1)
        if engine == "BLENDER":
            scene.render.engine = null
    grown, seconds = peak_growth(bpy.ops.render.render)
    row = {"engine": engine, "width": width, "height": height, "seconds": seconds}
    if engine == "EMBER":  # and the worker processes it traced in: their whole peak
        workers = worker_peaks()
        row.update(workers=len(workers), workers_peak_mb=sum(workers) / 2**20)
        grown += sum(workers)
    row.update(peak_growth_mb=grown / 2**20, bytes_per_pixel=grown / (width * height))
    if engine == "EMBER":
        row["estimate_bytes_per_pixel"] = ember_estimate(scene) / (width * height)
    return row


def worker_peaks() -> list[int]:
    """Peak RSS (bytes) of each of Ember's worker processes, idle after the render."""
    from ember.kernel import workers

    peaks = []
    for pool in workers._IDLE:
        for proc in pool.procs:
            with open(f"/proc/{proc.pid}/status") as f:
                hwm = next(line for line in f if line.startswith("VmHWM:"))
            peaks.append(int(hwm.split()[1]) * 1024)
    return peaks


def ember_estimate(scene) -> float:
    """engine/memory.py's estimate for this scene's render, in bytes."""
    from ember.engine import memory
    from ember.engine.properties import render_settings
    from ember.engine.result import film_layout, pass_channels
    from ember.kernel import TiledRender, scenes

    layer = scene.view_layers[0]
    settings = render_settings(scene)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    kernel_scene = scenes.cornell_box(resolution=(w, h))
    layout = film_layout(layer, scene.render.film_transparent)
    tiled = TiledRender(kernel_scene, settings, scene.ember.tile_size, layout)
    return memory.estimate(tiled, settings, pass_channels(layer)).total


def batch_child() -> dict:
    """Peak memory of tracing one batch in the kernel, per path."""
    import numpy as np

    from ember.kernel import RenderSettings, scenes
    from ember.kernel.integrator import trace_batch
    from ember.kernel.prepare import PreparedScene

    prepared = PreparedScene(scenes.cornell_box(resolution=(1920, 1080)), RenderSettings())
    pixel, sample = np.arange(BATCH_PATHS, dtype=np.int64), np.zeros(BATCH_PATHS, np.int64)
    trace_batch(prepared, pixel[:1024], sample[:1024])  # warm-up: numpy's and Embree's pools
    grown, seconds = peak_growth(lambda: trace_batch(prepared, pixel, sample))
    return {"engine": "BATCH", "paths": BATCH_PATHS, "bytes_per_path": grown / BATCH_PATHS}


def run_child(*args: str) -> dict:
    cmd = [sys.executable, __file__, "--child", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        tail = "\n".join((out.stdout + out.stderr).splitlines()[-20:])
        raise RuntimeError(f"{' '.join(args)} failed (exit {out.returncode}):\n{tail}")
    return json.loads(lines[-1])


def cell(r: dict | None) -> str:
    if r is None:
        return "-"
    text = f"**{r['bytes_per_pixel']:.0f}** ({r['peak_growth_mb'] * 2**20 / 1e9:.2f} GB"
    if r.get("workers"):
        text += f" with {r['workers']} worker processes' {r['workers_peak_mb'] / 1e3:.2f} GB"
    if "estimate_bytes_per_pixel" in r:
        text += f", estimate {r['estimate_bytes_per_pixel']:.0f}"
    return text + f", {r['seconds']:.0f} s)"


def table(rows: list[dict]) -> str:
    """Markdown: one row per resolution; per engine bytes a pixel (peak growth, time)."""
    engines = [e for e in ENGINES if any(r["engine"] == e for r in rows)]
    head = " | ".join(f"{LABELS[e]}: B/px (peak growth, time)" for e in engines)
    lines = [f"| resolution | {head} |", "| --- |" + " --- |" * len(engines)]
    for name, size in RESOLUTIONS.items():
        at = {r["engine"]: r for r in rows if (r.get("width"), r.get("height")) == size}
        if at:
            cells = " | ".join(cell(at.get(e)) for e in engines)
            lines.append(f"| {name} {size[0]}x{size[1]} | {cells} |")
    return "\n".join(lines)


def shares(rows: list[dict]) -> str:
    """Ember's and Cycles' own share: their bytes a pixel less Blender alone's."""
    out = []
    for name, size in RESOLUTIONS.items():
        at = {r["engine"]: r for r in rows if (r.get("width"), r.get("height")) == size}
        if "BLENDER" not in at:
            continue
        base = at["BLENDER"]["bytes_per_pixel"]
        parts = ", ".join(
            f"{LABELS[e]} {at[e]['bytes_per_pixel'] - base:.0f}"
            for e in ("EMBER", "CYCLES")
            if e in at
        )
        out.append(f"- {name}: Blender's RenderResult {base:.0f} B/px; beyond it: {parts}")
    batch = [r for r in rows if r["engine"] == "BATCH"]
    if batch:
        b = batch[0]
        out.append(f"- one kernel batch of {b['paths']} paths: {b['bytes_per_path']:.0f} B/path")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    p.add_argument("--resolutions", default=",".join(RESOLUTIONS), help=", ".join(RESOLUTIONS))
    p.add_argument("--engines", default=",".join(ENGINES), help=", ".join(ENGINES))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, help="also write the report (markdown) here")
    args = p.parse_args(argv)
    if args.child:
        if args.child[0] == "BATCH":
            row = batch_child()
        else:
            w, h = (int(v) for v in args.child[1].split("x"))
            row = render_child(args.child[0], w, h, int(args.child[2]))
        print(json.dumps(row), flush=True)
        return 0
    rows = []
    for name in args.resolutions.split(","):
        w, h = RESOLUTIONS[name]
        for engine in args.engines.split(","):
            rows.append(run_child(engine, f"{w}x{h}", str(args.threads)))
            print(f"{name:>6} {LABELS[engine]:>13}: {cell(rows[-1])}", flush=True)
    rows.append(run_child("BATCH"))
    report = table(rows) + "\n\n" + shares(rows)
    print("\n" + report)
    if args.out:
        write_report(args.out, report, rows, args.threads)
    return 0


def write_report(path: Path, report: str, rows: list[dict], threads: int) -> None:
    import bpy

    path.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join(["./ember python benchmarks/memory.py", *sys.argv[1:]])
    text = (
        "# Memory per pixel: Ember, Cycles and Blender alone\n\n"
        f"Written by `{command}` ({time.strftime('%Y-%m-%d')}, bpy {bpy.app.version_string}, "
        f"Python {platform.python_version()}, {os.cpu_count()} cores, {threads} render "
        "threads). Each figure is the peak RSS growth of one `bpy.ops.render.render()` in its "
        "own process, divided by the pixels (GB = 1e9 bytes); the script's docstring has the "
        f"method.\n\n{report}\n\n```json\n{json.dumps(rows, indent=1)}\n```\n"
    )
    path.write_text(text)


if __name__ == "__main__":
    sys.exit(main())
