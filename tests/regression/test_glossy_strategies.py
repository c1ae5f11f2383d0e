"""Glossy light transport: BSDF sampling, light sampling (NEE) and MIS
agree on glossy scenes, and on Veach's four plates MIS is nearly as efficient as the better
single strategy on every plate.

Agreement, on scenes where every strategy's variance is finite and estimated well at these
sample counts: a Multiscatter GGX sphere and a rough glass sphere under an area light and a sky,
and Veach's plates at roughness 0.2-0.4 under four sphere lights of Veach's equal power on radii
0.3 to 0.9. The criterion is the Cycles parity tests': at least 95% of 4x4 pixel blocks within
4 sigma in a two-sample z-test between every pair of strategies (pooling 16 pixels makes the
variances reliable), and each plate's or the image's mean within 5 sigma. On Veach's own lights
and plates no single strategy converges everywhere within a test's budget, which is the scene's
point: BSDF sampling finds the small bright lights in the GGX lobes' tails a handful of times
per pixel or never (each hit worth up to 900x the colour, so a block's sample variance is no
estimate of its error), and NEE's estimate of the sharp plates under the large lights is as
heavy-tailed. (Measured: with lights of radius 0.1 or less, or plates of roughness 0.1, 5-12%
of blocks fail between BSDF sampling and NEE in pixels where one of them found nothing.)
There only the efficiency is tested: relMSE x rays per plate against
a high-sample MIS reference, MIS at most 1.5x the better of BSDF sampling and NEE (rays, not
seconds, so the test does not depend on the machine's load; benchmarks/veach.py measures the
same at equal CPU time for the report).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ember.benchmarks.veach import plate_masks, rel_mse_per_plate
from ember.kernel import RenderSettings, render, scenes

RESOLUTION = (48, 32)
STRATEGIES = ("bsdf", "nee", "mis")
PAIRS = (("bsdf", "nee"), ("bsdf", "mis"), ("nee", "mis"))
BLOCK_Z, BLOCK_PASS = 4.0, 0.95  # as tests/integration/test_material_parity.py
# Veach's lights' equal powers (radiance x radius^2 = 1) on radii 0.3 to 0.9 (module docstring).
BROAD_RADII = (0.3, 0.45, 0.6, 0.9)
BROAD_LIGHTS = tuple(
    (light[0], r, 1 / (r * r)) for light, r in zip(scenes.VEACH_LIGHTS, BROAD_RADII, strict=True)
)


def films_of(scene, samples: int, seed: int) -> dict:
    return {s: render(scene, RenderSettings(samples=samples, strategy=s, seed=seed))
            for s in STRATEGIES}  # fmt: skip


def pool(a: np.ndarray, b: int = 4) -> np.ndarray:
    h, w = a.shape[0] // b * b, a.shape[1] // b * b
    return a[:h, :w].reshape(h // b, b, w // b, b, -1).mean(axis=(1, 3))


def check_blocks(films: dict, pairs=PAIRS) -> None:
    for a, b in pairs:
        fa, fb = films[a], films[b]
        var = (pool(floored_variance(fa)) + pool(floored_variance(fb))) / 16
        z = np.abs(pool(fa.mean()) - pool(fb.mean())) / np.sqrt(var + 1e-30)
        passed = float((z <= BLOCK_Z).mean())
        assert passed >= BLOCK_PASS, f"{a} vs {b}: {100 * passed:.1f}% blocks within 4 sigma"
        assert_means_agree(fa.mean(), fb.mean(), fa.variance(), fb.variance(), f"{a} vs {b}")


def floored_variance(film) -> np.ndarray:
    """(H, W, 3) variance of each pixel's mean, its sample variance floored at 1e-4 as
    Mitsuba 3's image z-test does: a strategy that never finds a faint light in a pixel
    has sample variance 0 there, which would make any difference infinitely significant."""
    spp = film.sample_counts()[..., None]
    return np.maximum(film.variance(), 1e-4 / spp)


def assert_means_agree(mean_a, mean_b, var_a, var_b, what: str) -> None:
    """The means over all pixels agree within 5 sigma (channel by channel)."""
    n = mean_a.shape[0] * mean_a.shape[1]
    diff = (mean_a - mean_b).mean(axis=(0, 1))
    sigma = np.sqrt((var_a + var_b).sum(axis=(0, 1))) / n
    assert (np.abs(diff) < 5 * sigma).all(), f"{what}: mean differs by {diff / sigma} sigma"


def check_plates(films: dict, masks: np.ndarray, pairs=PAIRS) -> None:
    for k in range(4):
        sel = masks == k
        assert sel.sum() > 50  # every plate is in view
        means = {s: f.mean()[sel].mean() for s, f in films.items()}
        sigma = {s: math.sqrt(f.variance()[sel].sum()) / (3 * sel.sum()) for s, f in films.items()}
        for a, b in pairs:
            z = abs(means[a] - means[b]) / math.hypot(sigma[a], sigma[b])
            assert z < 5, f"plate {k}: {a} {means[a]:.4f} vs {b} {means[b]:.4f} ({z:.1f} sigma)"


@pytest.mark.parametrize("material", ["multiscatter-ggx", "rough-glass"])
def test_strategies_agree_on_glossy_spheres(material: str) -> None:
    from ember.kernel import shaders

    rows = (shaders.glossy((0.9, 0.7, 0.5), 0.4) if material == "multiscatter-ggx"
            else shaders.glass((1, 1, 1), 0.3, 1.5))  # fmt: skip
    check_blocks(films_of(scenes.glossy_sphere(rows, 24), 1024, 3))


def test_strategies_agree_on_rough_plates() -> None:
    scene = scenes.veach_plates(RESOLUTION, roughness=(0.2, 0.25, 0.3, 0.4), lights=BROAD_LIGHTS)
    films = films_of(scene, 1024, 5)
    check_blocks(films)
    check_plates(films, plate_masks(scene))


@pytest.mark.slow  # 13 s; benchmarks/veach.py measures the same on Veach's plates
def test_mis_is_nearly_as_efficient_as_the_better_strategy() -> None:
    scene = scenes.veach_plates(RESOLUTION)
    masks = plate_masks(scene)
    films = films_of(scene, 1024, 11)
    ref = render(scene, RenderSettings(samples=4096, strategy="mis", seed=12))
    ref_mean, ref_var = ref.mean(), ref.variance()
    work = {}
    for s, film in films.items():
        mse = rel_mse_per_plate(film.mean(), ref_mean, ref_var, masks)
        work[s] = [m * film.stats["rays_total"] for m in mse]
    for k in range(4):
        best = min(work["bsdf"][k], work["nee"][k])
        assert work["mis"][k] <= 1.5 * best, (k, {s: w[k] for s, w in work.items()})
