"""Cycles parity of materials: Ember's image of an exported scene
agrees with Cycles' for the Principled BSDF, metals, coat, glass, transparency, mixes and
Veach's plates.

Each scene is rendered as in test_cycles_parity.py (Cycles with unbiased settings, Filter
Glossy 0, caustics on, every bounce limit matched; K seeds give its per-pixel variance; Ember's
film its own), then compared: the image mean per channel within 1%, and at least 95% of 4x4
pixel blocks within 4 sigma (z from both images' variances). The fast budget is small images
and few samples; the slow one 4x the pixels and samples (`./ember test -m slow`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402
from test_cycles_parity import (  # noqa: E402
    MAX_BOUNCES,
    cycles_moments,
    image_means,
    pool,
    render_cycles,
    z_scores,
)

from ember.engine.export import export_scene  # noqa: E402
from ember.kernel import RenderSettings, render  # noqa: E402
from ember.kernel.settings import BOUNCE_LIMITS  # noqa: E402

MEAN_TOLERANCE = 0.01
BLOCK, BLOCK_Z, BLOCK_PASS = 4, 4.0, 0.95


@dataclass(frozen=True)
class Budget:
    resolution: tuple[int, int]
    cycles_seeds: int
    cycles_samples: int
    ember_samples: int


FAST = Budget((32, 32), cycles_seeds=4, cycles_samples=256, ember_samples=1024)
SLOW = Budget((64, 64), cycles_seeds=8, cycles_samples=1024, ember_samples=4096)


def metal(rough: float, distribution: str):
    return lambda: sb.principled_material(
        f"metal {rough} {distribution}", Base_Color=(0.95, 0.64, 0.54, 1.0), Metallic=1.0,
        Roughness=rough, distribution=distribution,
    )  # fmt: skip


MATERIALS = {
    "default-principled": lambda: bpy.data.materials.new("default"),
    **{
        f"metal-{r}-{d.lower()}": metal(r, d)
        for r in (0.05, 0.25, 0.6)
        for d in ("GGX", "MULTI_GGX")
    },  # fmt: skip
    "coat-over-red": lambda: sb.principled_material(
        "coat",
        Base_Color=(0.8, 0.05, 0.05, 1.0),
        Roughness=0.6,
        Coat_Weight=1.0,
        Coat_Roughness=0.05,
    ),  # fmt: skip
    "smooth-glass": lambda: sb.node_material("glass", "ShaderNodeBsdfGlass", Roughness=0.0),
    "rough-glass": lambda: sb.node_material("rough glass", "ShaderNodeBsdfGlass", Roughness=0.3),
    "transparent": lambda: sb.node_material(
        "transparent", "ShaderNodeBsdfTransparent", Color=(0.6, 0.7, 0.9, 1.0)
    ),
    "alpha-cut-out": lambda: sb.principled_material(
        "cut out", Base_Color=(0.2, 0.6, 0.2, 1.0), Alpha=0.35
    ),
    "mix-diffuse-glossy": lambda: sb.mix_material(
        "mix",
        0.3,
        ("ShaderNodeBsdfDiffuse", {"Color": (0.2, 0.4, 0.8, 1.0)}),
        ("ShaderNodeBsdfGlossy", {"Color": (0.9, 0.9, 0.9, 1.0), "Roughness": 0.3}),
    ),  # fmt: skip
}
SHAPES = {"transparent": "card", "alpha-cut-out": "card"}
CASES = [*MATERIALS, "veach-plates"]
# Veach's plates mirror lights of radiance up to 900 into a few pixels each: at the fast budget
# the image mean's noise is ~1% (pixels only partly covered by a highlight), so that test can
# only hold the mean to 4 sigma; the slow one samples 16x more and holds it to 1%.
SAMPLE_FACTOR = {"veach-plates": (4, 16)}


def build(scene, name: str, resolution) -> None:
    if name == "veach-plates":
        # The lights out of view: the visible lights' edges would carry most of the mean's
        # noise; their reflections in the plates are what the scene tests.
        sb.veach_plates(scene, (resolution[0] * 3 // 2, resolution[1]), lights_visible=False)
    else:
        sb.material_stage(scene, MATERIALS[name](), resolution, SHAPES.get(name, "sphere"))


def compare(ember_mean, ember_var, cycles: np.ndarray, samples: int):
    """(relative mean difference (3,), its sigma (3,), fraction of blocks within 4 sigma)."""
    c_mean, c_var = cycles_moments(cycles, samples)
    img_e, img_c, sigma = image_means(ember_mean, ember_var, c_mean, c_var)
    zb = z_scores(pool(ember_mean, BLOCK) - pool(c_mean, BLOCK),
                  (pool(ember_var, BLOCK) + pool(c_var, BLOCK)) / BLOCK**2)  # fmt: skip
    return img_e / img_c - 1.0, sigma, float((np.abs(zb) <= BLOCK_Z).mean())


def run(scene, name: str, budget: Budget, tmp_path):
    factor = SAMPLE_FACTOR.get(name, (1, 1))[budget is SLOW]
    budget = Budget(budget.resolution, budget.cycles_seeds, budget.cycles_samples * factor,
                    budget.ember_samples * factor)  # fmt: skip
    build(scene, name, budget.resolution)
    return against_cycles(scene, name, export_scene(sb.depsgraph()), budget, tmp_path)


def against_cycles(scene, name: str, result, budget: Budget, tmp_path):
    """(relative mean difference, its sigma, fraction of blocks within 4 sigma, warnings) of
    Ember's render of the export `result` against Cycles' renders of `scene`."""
    limits = dict.fromkeys(BOUNCE_LIMITS, MAX_BOUNCES)
    film = render(result.scene, RenderSettings(samples=budget.ember_samples, seed=1, **limits))
    cycles = render_cycles(scene, budget, tmp_path)
    rel, sigma, blocks = compare(film.mean(), film.variance(), cycles, budget.cycles_samples)
    print(
        f"\n{name}: mean rel {np.round(100 * rel, 2)}% (sigma {np.round(100 * sigma, 2)}%), "
        f"4x4 blocks within 4 sigma {100 * blocks:.1f}%; warnings {result.warnings}"
    )
    return rel, sigma, blocks, result.warnings


def check(rel, sigma, blocks, warnings, noisy: bool = False) -> None:
    assert warnings == [], warnings  # every case is modelled
    assert blocks >= BLOCK_PASS, blocks
    if noisy:
        assert (np.abs(rel) < np.maximum(MEAN_TOLERANCE, 4 * sigma)).all(), (rel, sigma)
        return
    # The 1% test must be able to see a 1% error: its noise has to be well below it.
    assert (sigma < MEAN_TOLERANCE / 3).all(), sigma
    assert (np.abs(rel) < MEAN_TOLERANCE).all(), rel


# Single-scatter GGX metals (the Multiscatter ones, Blender's default, run by default) and the
# converged budget run with -m slow.
SLOW_ONLY = tuple(n for n in CASES if n.startswith("metal-") and n.endswith("-ggx"))


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_ONLY else n for n in CASES]
)
def test_material_parity(scene, tmp_path, name):
    check(*run(scene, name, FAST, tmp_path), noisy=name in SAMPLE_FACTOR)


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_material_parity_converged(scene, tmp_path, name):
    check(*run(scene, name, SLOW, tmp_path))
