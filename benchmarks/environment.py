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
alone with the image already decoded by Blender (as after a look at it in the node editor).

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
    image = bpy.data.images.load(path)  # the colour space Blender gives the file is kept
    world = bpy.data.worlds.new("World")
    scene.world = world
    nodes = world.node_tree.nodes
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = image
    world.node_tree.links.new(env.outputs["Color"], nodes["Background"].inputs["Color"])
    if preloaded:
        image.pixels[0]  # Blender decodes the file now, before the measurement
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


def load_part(width: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="ember-hdri-") as tmp:
        path = os.path.join(tmp, "sky.exr")
        made = run_child("make", path, str(width))
        cold = run_child("load", path, "0")
        warm = run_child("load", path, "1")
    return {"width": width, "file_bytes": made["bytes"], "cold": cold, "warm": warm}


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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        kind, *rest = argv[1:]
        if kind == "make":
            result = make_child(rest[0], int(rest[1]))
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
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    load = load_part(args.width) if "load" in args.parts else None
    sampling = sampling_part(args.samples, 512) if "sampling" in args.parts else None
    text = report(load, sampling)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
