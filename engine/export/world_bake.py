"""World node graphs the kernel does not evaluate, rendered once by Cycles to an image.

A Sky Texture, a gradient, a mix of textures: anything but a constant or a plain Environment
Texture. The world datablock is written to a temporary .blend library
(`bpy.data.libraries.write`: no operator, safe from a render thread), and a separate Blender
process renders it with Cycles through an equirectangular panoramic camera of `width` x
`width / 2` pixels (box filter of one pixel: each pixel holds the mean radiance over its solid
angle, so the map's energy is the world's). That process is Blender itself inside Blender and in
`blender -b` (`bpy.app.binary_path`), or this Python with the bpy module under it. The map is
cached on disk by a hash of the written library, so re-renders and animations of an unchanged
world reuse it.

The camera's rotation makes the render the equirectangular texture Cycles' Environment Texture
reads (u = 0.5 along +X, v = 1 at +Z), checked against Cycles by the tests.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

from ...kernel import Environment
from ...kernel.textures import compact
from .report import ExportWarnings

BAKE_VERSION = 1  # part of the cache key: bump when the bake's settings change
# Samples per map pixel at most, and Cycles' adaptive threshold: smooth skies stop after 4, the
# pixels a sun disc's rim crosses (0 or 1e6 per sample) go on. Measured on Blender's default Sky
# Texture lighting a diffuse stage (32 px, 1024 spp against Cycles' own render): 64 samples to
# 0.01 left the map's sun 1.3% dim, 256 to 0.002 0.5%, 1024 to 0.001 within 0.01%.
BAKE_SAMPLES = 1024
BAKE_THRESHOLD = 0.001
BAKE_TIMEOUT = 300.0
POLL_SECONDS = 0.1
_SCRIPT = r"""
import math, sys
import numpy as np
import bpy
args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
library, name, out, width, height, samples, threshold = args
width, height, samples, threshold = int(width), int(height), int(samples), float(threshold)
bpy.ops.wm.read_factory_settings(use_empty=True)
with bpy.data.libraries.load(library) as (source, target):
    target.worlds = [name]
scene = bpy.context.scene
scene.world = target.worlds[0]
scene.render.engine = "CYCLES"
cycles = scene.cycles
cycles.device = "CPU"
cycles.samples = samples
cycles.use_adaptive_sampling = True
cycles.adaptive_threshold = threshold
cycles.adaptive_min_samples = 4
cycles.use_denoising = False
cycles.pixel_filter_type = "BOX"
cycles.filter_width = 1.0
scene.render.resolution_x, scene.render.resolution_y = width, height
scene.render.resolution_percentage = 100
camera = bpy.data.cameras.new("ember_world_map")
camera.type = "PANO"
camera.panorama_type = "EQUIRECTANGULAR"
obj = bpy.data.objects.new("ember_world_map", camera)
scene.collection.objects.link(obj)
scene.camera = obj
obj.rotation_euler = (math.pi / 2, 0.0, -math.pi / 2)  # looks along +X, +Z up
scene.render.image_settings.file_format = "OPEN_EXR"
scene.render.image_settings.color_depth = "32"
scene.render.filepath = out + ".exr"
bpy.ops.render.render(write_still=True)
image = bpy.data.images.load(out + ".exr")
pixels = np.empty(width * height * 4, np.float32)
image.pixels.foreach_get(pixels)
np.save(out + ".npy", pixels.reshape(height, width, 4)[..., :3])
"""


class BakeFailed(Exception):
    pass


def cache_dir() -> Path:
    return Path(tempfile.gettempdir()) / "ember-world-maps"


def bake_world(world, width: int, warnings: ExportWarnings, should_stop=None) -> Environment | None:
    """The world rendered to a (width / 2, width) equirectangular Environment, or None with a
    warning when it cannot be (the world then renders black)."""
    width = max(16, int(width) // 2 * 2)
    height = width // 2
    try:
        rgb = _baked_map(world, width, height, should_stop)
    except BakeFailed as exc:
        warnings.add(f"World '{world.name}' could not be rendered to a map ({exc}): it is black")
        return None
    if rgb is None:
        return None  # cancelled
    warnings.add(
        f"World '{world.name}': its node graph is rendered to a {width}x{height} map by Cycles "
        "(finer detail than a map pixel is averaged)"
    )
    rgb = np.where(np.isfinite(rgb), np.maximum(rgb, 0.0), 0.0)
    return Environment(compact(rgb), interpolation="linear", extension="repeat")


def _baked_map(world, width: int, height: int, should_stop) -> np.ndarray | None:
    with tempfile.TemporaryDirectory(prefix="ember-world-") as tmp:
        library = os.path.join(tmp, "world.blend")
        bpy.data.libraries.write(library, {world}, path_remap="ABSOLUTE", fake_user=True)
        key = hashlib.sha256(Path(library).read_bytes())
        key.update(
            f"{width}x{height}:{BAKE_SAMPLES}:{BAKE_VERSION}:{bpy.app.version_string}".encode()
        )
        cached = cache_dir() / f"{key.hexdigest()}.npy"
        if cached.exists():
            try:
                return np.load(cached)
            except (OSError, ValueError):
                cached.unlink(missing_ok=True)
        out = os.path.join(tmp, "map")
        args = [library, world.name, out, str(width), str(height), str(BAKE_SAMPLES),
                str(BAKE_THRESHOLD)]  # fmt: skip
        if not _run(_command(args), os.path.join(tmp, "log.txt"), should_stop):
            return None
        rgb = np.load(out + ".npy")
    _store(cached, rgb)
    return rgb


def _command(args: list[str], script: str = _SCRIPT) -> list[str]:
    """Blender running `script` with `args`: Blender itself, or this Python with bpy."""
    binary = bpy.app.binary_path
    if binary and Path(binary).exists() and not Path(binary).name.startswith("python"):
        return [binary, "-b", "--factory-startup", "--python-exit-code", "1",
                "--python-expr", script, "--", *args]  # fmt: skip
    return [sys.executable, "-c", script, *args]


def _run(command: list[str], log_path: str, should_stop) -> bool:
    """Run the bake; False when cancelled, BakeFailed when it fails."""
    with open(log_path, "w+b") as log:
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=log)
        deadline = time.monotonic() + BAKE_TIMEOUT
        try:
            while proc.poll() is None:
                if should_stop is not None and should_stop():
                    return False
                if time.monotonic() > deadline:
                    raise BakeFailed(f"no map after {BAKE_TIMEOUT:.0f} s")
                time.sleep(POLL_SECONDS)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode != 0:
            log.seek(0)
            lines = log.read().decode(errors="replace").strip().splitlines()
            raise BakeFailed(lines[-1] if lines else f"exit status {proc.returncode}")
    return True


def _store(path: Path, rgb: np.ndarray) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(partial, rgb)
        os.replace(partial, path)
    except OSError:
        pass  # a cache that cannot be written costs a bake next time, nothing else
