"""Environment images: what loading an 8K HDRI costs, and what importance sampling buys.

    ./ember python benchmarks/environment.py                    # both parts, prints a report
    ./ember python benchmarks/environment.py --out docs/environment/README.md
    ./ember python benchmarks/environment.py --width 4096 --parts load

Load: an OpenEXR of width x width/2 texels (a synthetic sky with a sun, kernel.scenes
.sky_with_sun) is written once by a child process; a fresh child then opens it as a world's
Environment Texture the way a render does: the export reads the pixels (Blender decodes the file
on first access, engine/export/images.py copies them out), and the kernel builds the sampling
distribution (environment.EnvironmentEmitter). Time and peak RSS growth (VmHWM after resetting
it, as benchmarks/memory.py measures) are reported for the whole load, and for Ember's share
alone with the image already decoded and its pixels read once by Blender (as after a look at
it in the image editor). The file is tagged Linear Rec.709, as Blender tags float images opened
in its UI. Each figure is the fastest of --repeats fresh children (another process's work on a
shared machine only ever adds time), the file read through just before each, so a cold load
times Blender's decoding, not the disk. What varies most between runs is the first touch of
fresh memory: on the virtual machine these figures come from, filling 537 MB numpy had just
allocated (in huge pages) took from 0.1 s to 3.9 s, and 0.2 s steadily in 4 KB pages.

What a render pays for the file, Ember beside Cycles: a 1-sample 8x8 render of a camera under
the HDRI world, each in a fresh child (nothing decoded before the render), minus the same
render under the constant default Background. Cycles (CPU, benchmarks/cycles_compare.py's
settings, 1 bounce) reads the file itself and, with its default world importance sampling,
builds a map from it; with that sampling off the difference is its file read and texture alone.
Ember's render adds to the whole load above the image's peak (its radiance scale), the rest of
the scene setup and the 64 pixels.

Sampling: a diffuse plane under a sun-dominated sky (the report gives the sun's share of the
irradiance), lit by next-event estimation only, with directions drawn by importance
("importance") or uniformly over the sphere ("uniform"). Each render's efficiency is
1 / (seconds x mean per-pixel variance of the mean): equal-time variance ratio = efficiency
ratio. One thread, so the times compare on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from memory import peak_growth  # noqa: E402

from ember.kernel import Environment, Renderer, RenderSettings, Scene, scenes  # noqa: E402

SUN_RADIANCE = 2e4


# ---- load ------------------------------------------------------------------------------------
def make_child(path: str, width: int) -> dict:
    """Write the HDRI: a float image in Blender, saved as 32-bit OpenEXR."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    rgba = scenes.sky_with_sun(width, SUN_RADIANCE, channels=4)
    h = rgba.shape[0]
    img = bpy.data.images.new("hdri", width, h, float_buffer=True)
    img.colorspace_settings.name = "Linear Rec.709"
    img.pixels.foreach_set(rgba.ravel())
    del rgba
    img.filepath_raw = path
    img.file_format = "OPEN_EXR"
    img.save()
    return {"bytes": os.path.getsize(path)}


def hdri_world(scene, path: str | None):
    """Give `scene` a new world: Background(Environment Texture of the file at `path`), or the
    default constant Background when `path` is None; the image, or None."""
    import bpy

    world = bpy.data.worlds.new("World")
    scene.world = world
    if path is None:
        return None
    image = bpy.data.images.load(path)
    # What HDRIs are tagged as (Blender's default for float images opened in its UI). Left at
    # the "sRGB" a script's load gives, Blender's own Image.pixels read of an 8K float image
    # takes ~5 s instead of ~0.2 s (measured here): a Blender cost, not Ember's.
    image.colorspace_settings.name = "Linear Rec.709"
    nodes = world.node_tree.nodes
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = image
    world.node_tree.links.new(env.outputs["Color"], nodes["Background"].inputs["Color"])
    return image


def load_child(path: str, preloaded: bool) -> dict:
    """Open the HDRI as a world and load it as a render does; peak growth and seconds."""
    import bpy

    import ember
    from ember.engine.export.report import ExportWarnings
    from ember.engine.export.world import export_world
    from ember.kernel.environment import EnvironmentEmitter

    ember.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    image = hdri_world(scene, path)
    if preloaded:
        # Blender decodes the file, and on the first read of its pixels converts them to its
        # working space (0.35-0.5 s for 8K here, once): both before the measurement.
        w, h = image.size
        throwaway = np.empty(w * h * image.channels, np.float32)
        image.pixels.foreach_get(throwaway)
        del throwaway
    out: dict = {}

    def load() -> None:
        t0 = time.perf_counter()
        light = export_world(scene, ExportWarnings())
        t1 = time.perf_counter()
        emitter = EnvironmentEmitter(light.environment, 1.0, 1.0)
        out.update(
            export_seconds=t1 - t0,
            distribution_seconds=time.perf_counter() - t1,
            cells=[emitter.rows, emitter.cols],
            dtype=str(light.environment.image.dtype),
            image_bytes=light.environment.image.nbytes,
            colorspace=image.colorspace_settings.name,
        )

    cpu0 = time.process_time()  # all the process's threads: Blender's decoder is threaded
    growth, seconds = peak_growth(load)
    cpu = time.process_time() - cpu0
    out.update(peak_growth_bytes=growth, seconds=seconds, cpu_seconds=cpu, preloaded=preloaded)
    return out


def run_child(*args: str) -> dict:
    proc = subprocess.run(
        [sys.executable, __file__, "--child", *args], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"child {args} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def fastest_child(repeats: int, kind: str, path: str, *args: str) -> dict:
    """The run with the least wall time of `repeats` fresh children (a shared machine's other
    work only ever adds time), the file read through first each time; its figures, and every
    run's seconds."""
    runs = []
    for _ in range(repeats):
        into_page_cache(path)
        runs.append(run_child(kind, path, *args))
    best = dict(min(runs, key=lambda r: r["seconds"]))
    best["runs_seconds"] = [r["seconds"] for r in runs]
    return best


def into_page_cache(path: str) -> None:
    """Read the file once, so that a child's cold load decodes it rather than waits for the
    disk: a machine that reclaims idle page cache would otherwise time its disk too."""
    with open(path, "rb") as f:
        while f.read(1 << 24):
            pass


def load_part(width: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="ember-hdri-") as tmp:
        path = os.path.join(tmp, "sky.exr")
        made = run_child("make", path, str(width))
        cold = fastest_child(repeats, "load", path, "0")
        warm = fastest_child(repeats, "load", path, "1")
        renders = render_part(path, repeats)
    return {"width": width, "file_bytes": made["bytes"], "cold": cold, "warm": warm,
            "renders": renders}  # fmt: skip


# ---- what a render pays: Ember beside Cycles -------------------------------------------------
# Renderers compared: engine, and Cycles' world importance sampling (its default "AUTOMATIC"
# builds the map from the image; "NONE" leaves reading the file alone).
RENDERERS = {
    "cycles": ("CYCLES", "AUTOMATIC"),
    "cycles_no_map": ("CYCLES", "NONE"),
    "ember": ("EMBER", None),
}
RENDERER_LABELS = {
    "cycles": "Cycles",
    "cycles_no_map": "Cycles, world importance sampling off",
    "ember": "Ember",
}
RENDER_SIZE = 8  # px a side: the render itself costs next to nothing beside the load


def render_child(path: str, renderer: str, with_image: bool) -> dict:
    """One 1-sample render by `renderer` (RENDERERS) of a camera under the world (the HDRI, or
    a constant Background): seconds, CPU seconds (all threads) and peak growth of the call."""
    import bpy

    import ember
    from ember.benchmarks.cycles_compare import configure_cycles, configure_ember

    ember.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    hdri_world(scene, path if with_image else None)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.resolution_x = scene.render.resolution_y = RENDER_SIZE
    scene.render.resolution_percentage = 100
    engine, world_sampling = RENDERERS[renderer]
    configure = configure_cycles if engine == "CYCLES" else configure_ember
    configure(scene, 1, 0, os.cpu_count() or 1, bounces=1)
    if world_sampling is not None:
        scene.world.cycles.sampling_method = world_sampling
    cpu0 = time.process_time()
    growth, seconds = peak_growth(bpy.ops.render.render)
    cpu = time.process_time() - cpu0
    return {"seconds": seconds, "cpu_seconds": cpu, "peak_growth_bytes": growth}


def render_part(path: str, repeats: int) -> dict:
    """Per engine: the render under a constant world, under the HDRI, and the difference (what
    loading the HDRI costs that engine's render), each render cold in a fresh process."""
    rows = {}
    for renderer in RENDERERS:
        constant = fastest_child(repeats, "render", path, renderer, "0")
        image = fastest_child(repeats, "render", path, renderer, "1")
        cost = {k: image[k] - constant[k]
                for k in ("seconds", "cpu_seconds", "peak_growth_bytes")}  # fmt: skip
        rows[renderer] = {"constant": constant, "hdri": image, "hdri_cost": cost}
    return rows


# ---- sampling --------------------------------------------------------------------------------
def plane_scene(width: int):
    """A diffuse plane seen from above (tests' direct-lighting layout) under the sunny sky."""
    b = scenes.MeshBuilder()
    b.quad([-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0], 0)
    from ember.kernel import Camera, Materials

    m = np.eye(4)
    m[:3, 3] = (0.0, 0.0, 3.0)
    camera = Camera(m, 32, 32, projection="orthographic", screen_window=(-1, 1, -1, 1))
    materials = Materials(np.zeros(1, np.int64), np.full((1, 3), 0.7), np.zeros((1, 3)))
    env = Environment(scenes.sky_with_sun(width, SUN_RADIANCE))
    return Scene(camera, b.mesh(), materials, environment=env)


def sampling_part(samples: int, width: int) -> dict:
    scene = plane_scene(width)
    rows = {}
    for sampling in ("importance", "uniform"):
        settings = RenderSettings(
            samples=samples, max_bounces=0, strategy="nee", threads=1, seed=1,
            environment_sampling=sampling,
        )  # fmt: skip
        renderer = Renderer(scene, settings)
        t0 = time.perf_counter()
        for _ in renderer.passes():
            pass
        seconds = time.perf_counter() - t0
        film = renderer.film
        variance = float(film.variance().mean())
        rows[sampling] = {
            "seconds": seconds,
            "variance_of_mean": variance,
            "mean": film.mean().mean(axis=(0, 1)).tolist(),
            "efficiency": 1.0 / (seconds * variance),
        }
    rows["equal_time_variance_ratio"] = (
        rows["importance"]["efficiency"] / rows["uniform"]["efficiency"]
    )
    rows["sun_share"] = sun_share(scene)
    rows.update(samples=samples, width=width)
    return rows


def sun_share(scene) -> float:
    """The sun's share of the plane's irradiance (texels within 3 texel widths of it)."""
    from ember.kernel.environment import EnvironmentEmitter, equirectangular_direction

    env = scene.environment
    h, w, _ = env.image.shape
    em = EnvironmentEmitter(replace(env), 1.0, 1.0)
    u, v = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    d = equirectangular_direction(u.ravel(), v.ravel())
    le = em.radiance(d).sum(axis=0)
    cos = np.clip(d[2], 0, None)
    solid = np.sin(np.pi * (1 - v.ravel()))
    sun = np.array([np.sin(0.7) * np.cos(0.5), np.sin(0.7) * np.sin(0.5), np.cos(0.7)])
    near = np.arccos(np.clip(sun @ d, -1, 1)) < 3 * np.pi / h
    total = (le * cos * solid).sum()
    return float((le * cos * solid)[near].sum() / total)


# ---- report ----------------------------------------------------------------------------------
def report(load: dict | None, sampling: dict | None) -> str:
    lines = [
        "# Environment images: load cost and importance sampling",
        "",
        f"Written by `./ember python benchmarks/environment.py` ({date.today()}, "
        f"Python {platform.python_version()}, {os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.1f} when it finished: on a shared machine the CPU seconds are "
        "the steadier figure). The script's docstring has the method.",
        "",
    ]
    if load:
        w = load["width"]
        for name, row in (("Whole load (Blender decodes the file)", load["cold"]),
                          ("Ember's share (file already decoded)", load["warm"])):  # fmt: skip
            lines.append(
                f"- {name}, {w}x{w // 2} HDRI ({row['colorspace']}): **{row['seconds']:.2f} s**"
                f" ({row['cpu_seconds']:.2f} CPU s), peak growth "
                f"**{row['peak_growth_bytes'] / 1e9:.2f} GB** (export {row['export_seconds']:.2f}"
                f" s, distribution {row['distribution_seconds']:.2f} s over "
                f"{row['cells'][0]}x{row['cells'][1]} cells; stored as {row['dtype']}, "
                f"{row['image_bytes'] / 1e6:.0f} MB)"
            )
        lines.append(f"- file: {load['file_bytes'] / 1e6:.0f} MB of 32-bit OpenEXR")
        lines.append("")
        lines += render_table(load["renders"])
    if sampling:
        s = sampling
        lines += [
            f"Sampling: {s['width']}-wide sky, sun {100 * s['sun_share']:.0f}% of the plane's "
            f"irradiance, {s['samples']} spp NEE, 32x32 px, one thread.",
            "",
            "| directions | seconds | variance of the mean | efficiency 1/(s x var) |",
            "| --- | --- | --- | --- |",
        ]
        for k in ("importance", "uniform"):
            r = s[k]
            lines.append(
                f"| {k} | {r['seconds']:.2f} | {r['variance_of_mean']:.4g} | "
                f"{r['efficiency']:.4g} |"
            )
        lines += ["", f"Equal-time variance: uniform / importance = "
                  f"**{s['equal_time_variance_ratio']:.0f}x**.", ""]  # fmt: skip
    lines += ["```json", json.dumps({"load": load, "sampling": sampling}, indent=1), "```", ""]
    return "\n".join(lines)


def render_table(renders: dict) -> list[str]:
    lines = [
        f"Renders of {RENDER_SIZE}x{RENDER_SIZE} px at 1 sample, each cold in a fresh process, "
        "under a constant world and under the HDRI; the difference is what the HDRI costs the "
        "render:",
        "",
        "| renderer | constant world | HDRI world | the HDRI's cost | its peak growth |",
        "| --- | --- | --- | --- | --- |",
    ]
    for renderer, row in renders.items():
        cells = [
            f"{r['seconds']:.2f} s ({r['cpu_seconds']:.2f} CPU s)"
            for r in (row["constant"], row["hdri"], row["hdri_cost"])
        ]
        growth = row["hdri_cost"]["peak_growth_bytes"] / 1e9
        lines.append(f"| {RENDERER_LABELS[renderer]} | {' | '.join(cells)} | {growth:.2f} GB |")
    return [*lines, ""]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        kind, *rest = argv[1:]
        if kind == "make":
            result = make_child(rest[0], int(rest[1]))
        elif kind == "render":
            result = render_child(rest[0], rest[1], rest[2] == "1")
        else:
            result = load_child(rest[0], rest[1] == "1")
        print(json.dumps(result))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=8192, help="HDRI width for the load part")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument(
        "--parts", nargs="+", choices=["load", "sampling"], default=["load", "sampling"]
    )
    ap.add_argument("--repeats", type=int, default=3, help="fresh children per load figure")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    load = load_part(args.width, args.repeats) if "load" in args.parts else None
    sampling = sampling_part(args.samples, 512) if "sampling" in args.parts else None
    text = report(load, sampling)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
