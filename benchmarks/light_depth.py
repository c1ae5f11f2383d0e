"""Efficiency of solid-angle against area sampling of triangle lights, by path depth.

    ./ember python benchmarks/light_depth.py [--spp 16] [--variants none,0,1,2,area]

Renders the three scenes of benchmarks/vs_cycles.py with the kernel alone (256 px, all bounce
limits 64, MIS, one thread, seeds 1 and 2) for each setting of lights.SOLID_ANGLE_MAX_BOUNCE
("none": solid angle at every vertex; k: only after at most k scatters; "area": area sampling
everywhere), and prints CPU seconds (the fastest of four renders: the machine is shared),
relRMSE against vs_cycles' cached 4096-spp Cycles reference (run that first), and their
product CPU s x relMSE: lower is more efficient (constant for an unbiased renderer at any
sample count, so its ratio is the ratio of times to equal error).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from ember.benchmarks.convergence import CACHE, Reference, relative_mse
from ember.benchmarks.vs_cycles import SCENES, cached_reference, reference_key
from ember.kernel import Renderer, RenderSettings, lights
from ember.kernel.settings import every_bounce_limit


def reference(name: str, res: int) -> Reference:
    """vs_cycles' cached reference at its default settings (4096 spp in 8 parts, 64 bounces)."""
    path = CACHE / f"{reference_key(name, res, 4096, 8, 64)}.npz"
    if not path.exists():
        sys.exit(f"no cached Cycles reference for {name}: run benchmarks/vs_cycles.py first")
    return cached_reference(path)


def measure(scene, settings: RenderSettings, ref: Reference) -> tuple[float, float]:
    """(fastest CPU seconds of four renders, mean relMSE of seeds 1 and 2)."""
    cpu, rel = [], []
    for seed in (1, 2, 1, 1):
        renderer = Renderer(scene, replace(settings, seed=seed))
        t0 = time.process_time()
        for _ in renderer.passes():
            pass
        cpu.append(time.process_time() - t0)
        if len(rel) < 2:
            rel.append(relative_mse(renderer.film.mean(), ref))
    return min(cpu), float(np.mean(rel))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--variants", default="none,0,1,2,area")
    args = ap.parse_args(argv)
    base = RenderSettings(samples=args.spp, threads=1, workers="threads", **every_bounce_limit(64))
    default = lights.SOLID_ANGLE_MAX_BOUNCE
    for name, make in SCENES.items():
        scene, ref = make(args.resolution), reference(name, args.resolution)
        for variant in args.variants.split(","):
            settings = replace(base, light_sampling="area") if variant == "area" else base
            lights.SOLID_ANGLE_MAX_BOUNCE = None if variant in ("none", "area") else int(variant)
            try:
                cpu, rel = measure(scene, settings, ref)
            finally:
                lights.SOLID_ANGLE_MAX_BOUNCE = default
            print(f"{name:15s} {variant:5s} CPU {cpu:6.2f} s  relRMSE {np.sqrt(rel):.4f}  "
                  f"CPU s x relMSE {cpu * rel * 1e3:8.4f}e-3", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
