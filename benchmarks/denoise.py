"""Denoising benchmark: the relative RMSE of a Cornell box before and after Open Image Denoise.

    ./ember python benchmarks/denoise.py [--resolution 256] [--spp 16] [--reference-spp 1024]

Renders the kernel's Cornell box (large light) at --spp with the denoising features, denoises
it as a final render does (engine/denoise.py: OIDN's RT filter, albedo and normal guides,
Cycles' Accurate prefilter), and prints the relative RMSE of the raw and the denoised image
against a high-sample Ember reference, with the image means. relMSE = mean(((x - r)^2 - var_r)
/ (r^2 + 1e-2)), benchmarks/convergence.py's measure: the reference's own noise var_r is
subtracted, so a reference of ~1000 spp measures errors well below its own. That needs an honest
var_r: the reference is traced with independent samples (with Sobol samples a pixel's sample
variance overstates the variance of its mean, and the subtraction would flatter the denoised
error). It is cached under .cache/ember-bench/ (keyed by the kernel's source hash). Also prints
the figures of the colour-only and Fast/None-prefilter variants, and what the denoiser took.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ember.benchmarks.convergence import CACHE, Reference, code_version, rel_rmse, relative_mse
from ember.engine import denoise
from ember.kernel import Film, FilmLayout, RenderSettings, render, scenes

FEATURES = FilmLayout(cost=False, moments="none", denoising=True)


@dataclass(frozen=True)
class Figures:
    raw: float  # relative RMSE of the raw image
    denoised: float  # relative RMSE of the denoised image
    raw_mean: float  # image means over the reference's
    denoised_mean: float
    seconds: float  # the denoiser's wall time

    @property
    def gain(self) -> float:
        return self.raw / self.denoised


def noisy_film(resolution: int, spp: int, seed: int = 1, threads: int = 2) -> Film:
    """The Cornell box at `spp` with its denoising features."""
    settings = RenderSettings(samples=spp, seed=seed, threads=threads)
    return render(scenes.cornell_box("large", resolution), settings, layout=FEATURES)


def reference(resolution: int, spp: int, threads: int = 2, cache: Path | None = CACHE):
    """The Cornell box at `spp` independent samples: its mean and variance of the mean, from
    `cache` (None: render, keep nothing)."""
    key = f"denoise_cornell_large_{resolution}px_{spp}spp_independent_{code_version()}"
    path = cache / f"{key}.npz" if cache is not None else None
    if path is not None and path.exists():
        with np.load(path) as z:
            return Reference(z["mean"], z["var"], spp, float(z["seconds"]))
    settings = RenderSettings(samples=spp, seed=12345, threads=threads, sampler="independent")
    layout = FilmLayout(alpha=False, depth=False, normal=False, cost=False)
    film = render(scenes.cornell_box("large", resolution), settings, layout=layout)
    ref = Reference(film.mean(), film.variance(), spp, film.stats["seconds"])
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, mean=ref.mean, var=ref.var, seconds=ref.seconds)
        tmp.replace(path)  # atomic: an interrupted run leaves no truncated entry
    return ref


def measure(film: Film, ref: Reference, **options) -> Figures:
    """Raw and denoised errors of `film` against `ref` (options: denoise.denoise's, and
    `guides=False` for the colour alone)."""
    colour = film.mean()
    guides = options.pop("guides", True)
    albedo = film.denoising_albedo() if guides else None
    normal = film.denoising_normal() if guides else None
    t0 = time.perf_counter()
    out = denoise.denoise(colour, albedo, normal, **options)
    seconds = time.perf_counter() - t0
    ref_mean = float(ref.mean.mean())
    return Figures(
        rel_rmse(relative_mse(colour, ref)),
        rel_rmse(relative_mse(out, ref)),
        float(colour.mean()) / ref_mean,
        float(out.mean()) / ref_mean,
        seconds,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--reference-spp", type=int, default=1024)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    try:
        import bpy  # noqa: F401 - loads the Open Image Denoise library Blender ships
    except ImportError:
        pass
    ref = reference(args.resolution, args.reference_spp, args.threads)
    film = noisy_film(args.resolution, args.spp, threads=args.threads)
    print(
        f"Cornell box {args.resolution}x{args.resolution}, {args.spp} spp, reference "
        f"{args.reference_spp} spp ({ref.seconds:.0f} s); OIDN: {denoise.library()._name}"
    )
    variants = {
        "albedo + normal, Accurate prefilter (Ember's)": {},
        "albedo + normal, Fast prefilter": {"prefilter": "FAST"},
        "albedo + normal, no prefilter": {"prefilter": "NONE"},
        "colour only": {"guides": False},
    }
    for label, options in variants.items():
        f = measure(film, ref, threads=args.threads, **options)
        print(
            f"{label:48s} relRMSE {f.raw:.4f} -> {f.denoised:.4f} ({f.gain:.2f}x lower), "
            f"mean/ref {f.raw_mean:.4f} -> {f.denoised_mean:.4f}, denoiser {f.seconds:.2f} s"
        )


if __name__ == "__main__":
    main()
