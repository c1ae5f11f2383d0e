"""Ember and Cycles on the same .blend at equal wall time (the --cycles mode of convergence.py).

Each Cornell box is built once as a .blend by examples/cornell_box.py (the kernel's geometry and
materials, exactly) and rendered by both engines through `bpy.ops.render.render(write_still=True)`
to 32-bit linear EXR, timed as the wall time of that call. Cycles runs on the CPU with unbiased
settings (no clamping, denoising, adaptive sampling or light threshold; 1 px box filter; every
bounce limit = Ember's max_bounces, whose counting matches Cycles', settings.py). Each
engine's error is measured against its own reference: Cycles' from independent renders (their
spread gives its variance), Ember's the kernel reference of convergence.py.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import bpy
import numpy as np

import ember
from ember.benchmarks.convergence import (
    REPO,
    Config,
    Reference,
    reference,
    relative_mse,
    seed_for,
)
from ember.examples import cornell_box

MAX_BOUNCES = 8  # Ember's default (scene.ember.max_bounces), applied to Cycles
LIGHTS = {"cornell_large": "large", "cornell_small": "small"}
# Seconds of the equal-time columns of the report: CPU (2 busy threads: about 2x wall) and wall.
BUDGETS = {"cpu_seconds": (0.5, 2.0, 8.0), "seconds": (0.25, 1.0, 4.0)}


def builder_version() -> str:
    """Hash of what the .blend is built from: a cached Cycles reference is reused only for it."""
    h = hashlib.sha256()
    for rel in ("examples/cornell_box.py", "kernel/scenes.py"):
        h.update((REPO / rel).read_bytes())
    return f"{h.hexdigest()[:10]}_bpy{bpy.app.version_string.replace(' ', '')}"


def configure_cycles(
    scene, spp: int, seed: int, threads: int, bounces: int = MAX_BOUNCES, light_tree: bool = True
) -> None:
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    c.samples, c.seed, c.use_animated_seed = spp, seed, False
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.light_sampling_threshold = 0.0  # no probabilistic skipping of dim lights
    c.use_light_tree = light_tree
    c.pixel_filter_type, c.filter_width = "BOX", 1.0
    c.max_bounces = c.diffuse_bounces = c.glossy_bounces = bounces
    c.transmission_bounces = c.transparent_max_bounces = bounces
    c.time_limit = 0.0
    _common(scene, threads)


def configure_ember(scene, spp: int, seed: int, threads: int, bounces: int = MAX_BOUNCES) -> None:
    """Ember's defaults (MIS power 2, Sobol, Russian roulette) with this spp, seed and thread
    count, unbiased and filtered as Cycles is configured: box filter of width 1, no clamping,
    no denoising."""
    if not hasattr(bpy.types.Scene, "ember"):
        ember.register()
    scene.render.engine = "EMBER"
    e = scene.ember
    e.samples, e.seed, e.use_animated_seed = spp, seed, False
    e.max_bounces, e.time_limit = bounces, 0.0
    # Every per-type limit too, as Cycles is configured (their defaults are Cycles' own, 4 for
    # diffuse: a 64-bounce comparison would otherwise stop Ember's diffuse paths early).
    e.diffuse_bounces = e.glossy_bounces = e.transmission_bounces = bounces
    e.transparent_max_bounces = bounces
    e.pixel_filter_type, e.filter_width = "BOX", 1.0
    e.clamp_direct = e.clamp_indirect = 0.0
    e.use_denoising = False
    _common(scene, threads)  # Blender's render threads, which Ember and Cycles both use


def _common(scene, threads: int) -> None:
    scene.render.threads_mode, scene.render.threads = "FIXED", threads
    scene.render.use_border = False
    scene.view_settings.view_transform, scene.view_settings.look = "Standard", "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    fmt = scene.render.image_settings
    fmt.file_format, fmt.color_depth, fmt.exr_codec = "OPEN_EXR", "32", "NONE"


def render_exr(scene, path: Path) -> tuple[np.ndarray, float, float]:
    """Render to `path`.exr; return the (H, W, 3) linear image (row 0 at the top), and the wall
    and the CPU seconds (all threads of this process) of the render call, EXR reading excluded."""
    scene.render.filepath = str(path)
    t0, cpu0 = time.perf_counter(), time.process_time()
    bpy.ops.render.render(write_still=True)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    img = bpy.data.images.load(str(path) + ".exr")
    try:
        w, h = img.size
        buf = np.empty(w * h * img.channels, np.float32)
        img.pixels.foreach_get(buf)
        pixels = buf.reshape(h, w, img.channels)[::-1, :, :3].astype(np.float64)
    finally:
        bpy.data.images.remove(img)
    return pixels, seconds, cpu


def open_blend(path: Path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene


def cycles_reference(name: str, blend: Path, tmp: Path, cfg: Config, log=print) -> Reference:
    """cfg.cycles_reference_spp in cfg.cycles_reference_parts independent renders: the mean, and
    the variance of the mean from their spread (Cycles reports no per-pixel variance)."""
    parts = cfg.cycles_reference_parts
    spp = cfg.cycles_reference_spp // parts
    key = f"cycles_{name}_{cfg.resolution}px_{spp * parts}spp_{parts}parts_{builder_version()}"
    path = cfg.cache / f"{key}.npz"
    if path.exists():
        with np.load(path) as z:
            return Reference(z["mean"], z["var"], int(z["spp"]), float(z["seconds"]))
    log(f"reference {key}: rendering ...")
    images, seconds = [], 0.0
    for k in range(parts):
        scene = open_blend(blend)
        configure_cycles(scene, spp, seed_for("cycles-ref", name, k), cfg.threads)
        img, dt, _ = render_exr(scene, tmp / f"ref_{name}_{k}")
        images.append(img)
        seconds += dt
    stack = np.stack(images)
    ref = Reference(stack.mean(0), stack.var(0, ddof=1) / parts, spp * parts, seconds)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, mean=ref.mean, var=ref.var, spp=ref.spp, seconds=ref.seconds)
    log(f"reference {key}: {seconds:.1f} s")
    return ref


def references_agree(a: Reference, b: Reference) -> dict:
    """Image-mean ratio b / a with its 1-sigma, and the share of pixel-channels within 4 sigma."""
    n = a.mean.size
    ma, mb = a.mean.mean(), b.mean.mean()
    sigma_diff = np.sqrt((a.var.sum() + b.var.sum()) / n**2)
    # Pixels that see the light directly have zero variance in both; Cycles' are float32 (EXR):
    # allow its rounding, 2^-23 relative, rounded up to 1e-6.
    rounding = (1e-6 * np.maximum(np.abs(a.mean), np.abs(b.mean))) ** 2
    z = np.abs(a.mean - b.mean) / np.sqrt(a.var + b.var + rounding + 1e-30)
    return {
        "ref_mean_cycles": float(ma),
        "ref_mean_ember": float(mb),
        "ref_mean_ratio": float(mb / ma),
        "ref_mean_sigma": float(sigma_diff / ma),
        "pixels_within_4sigma": float(np.mean(z < 4.0)),
    }


def ladder(engine: str, name: str, blend: Path, ref: Reference, tmp: Path, cfg: Config) -> dict:
    configure = configure_cycles if engine == "cycles" else configure_ember
    levels = cfg.cycles_spp if engine == "cycles" else cfg.cycles_ember_spp
    scene = open_blend(blend)
    configure(scene, 1, 0, cfg.threads)
    render_exr(scene, tmp / f"warmup_{engine}")  # first render loads kernels: not timed
    out = {"spp": [], "seconds": [], "cpu_seconds": [], "rel_mse": []}
    for spp in levels:
        scene = open_blend(blend)
        configure(scene, spp, seed_for(engine, name, spp), cfg.threads)
        img, seconds, cpu = render_exr(scene, tmp / f"{engine}_{name}_{spp}")
        out["spp"].append(spp)
        out["seconds"].append(seconds)
        out["cpu_seconds"].append(cpu)
        out["rel_mse"].append(relative_mse(img, ref))
    return out


def run(cfg: Config, log=print) -> dict:
    work = cfg.cache / "cycles"
    work.mkdir(parents=True, exist_ok=True)
    result = {
        "reference_spp": cfg.cycles_reference_spp,
        "reference_parts": cfg.cycles_reference_parts,
        "budgets": BUDGETS,
        "bpy": bpy.app.version_string,
        "scenes": {},
    }
    for name in cfg.cycles_scenes:
        blend = work / f"{name}_{cfg.resolution}.blend"
        if not hasattr(bpy.types.Scene, "ember"):
            ember.register()
        res = (cfg.resolution, cfg.resolution)
        cornell_box.save(blend, light=LIGHTS[name], resolution=res)
        ref_cycles = cycles_reference(name, blend, work, cfg, log)
        ref_ember = reference(name, cfg, log)
        d = references_agree(ref_cycles, ref_ember)
        d["cycles"] = ladder("cycles", name, blend, ref_cycles, work, cfg)
        d["ember"] = ladder("ember", name, blend, ref_ember, work, cfg)
        log(
            f"  {name}: Cycles {d['cycles']['cpu_seconds'][-1]:.2f} s CPU, Ember "
            f"{d['ember']['cpu_seconds'][-1]:.2f} s CPU at the top spp; reference means "
            f"{d['ref_mean_ratio'] - 1:+.2%} apart"
        )
        result["scenes"][name] = d
    return result
