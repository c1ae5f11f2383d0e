"""Cycles parity (issue 3, acceptance 3): Ember's image of an exported scene agrees with Cycles'.

Each scene is built with bpy (Diffuse BSDF + Emission only, which Ember models exactly) and
rendered twice:
- Cycles on the CPU, clamping, denoising, adaptive sampling and the light threshold off, a 1 px
  box filter, max_bounces matched (every per-type bounce limit too), linear float EXR read back
  with `Image.pixels` (bottom row first). It is rendered K times with different seeds, so its
  per-pixel variance is measured, not assumed: var_c = sample variance over the K images / K.
- Ember: `export_scene` + `kernel.render` on the same depsgraph; var_e = the film's own
  variance of the mean (iid samples per pixel).
Statistics:
- image mean per channel within 1% (and the test is only meaningful if the standard error of
  that ratio is well under 1%, which is asserted);
- pooled 4x4 blocks: z = (mean_e - mean_c) / sqrt((sum var_e + sum var_c) / 16^2), two-sided
  Sidak-corrected alpha = 0.01 over all block-channels; >= 99% must pass. Pooling 16 pixels
  gives var_c about 16 (K - 1) degrees of freedom, so z is close to normal;
- the per-pixel z-test of Mitsuba's render regressions (same var_e + var_c, per pixel-channel) is
  reported and must pass for >= 99% too; with var_c from only K - 1 degrees of freedom its tails
  are heavier than normal, which the 99% rule absorbs.
Nothing is cached between runs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from statistics import NormalDist

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402

from ember.engine.export import export_scene  # noqa: E402
from ember.kernel import RenderSettings, render  # noqa: E402

ALPHA = 0.01
PASS_FRACTION = 0.99
MEAN_TOLERANCE = 0.01
BLOCK = 4
MAX_BOUNCES = 4


@dataclass(frozen=True)
class Budget:
    resolution: tuple[int, int]
    cycles_seeds: int
    cycles_samples: int  # per seed
    ember_samples: int


FAST = Budget((32, 32), cycles_seeds=8, cycles_samples=128, ember_samples=1024)
SLOW = Budget((64, 64), cycles_seeds=16, cycles_samples=256, ember_samples=4096)
# A light seen by the camera makes its edge pixels (radiance ~50 over part of the pixel) carry
# most of the image mean's noise: three times the samples keep that mean's sigma under 0.25%.
BUDGET_FACTOR = {"cornell_area_light_visible": 3}

SCENES = {
    "cornell_emissive_ceiling": lambda scene, res: sb.cornell_box(scene, "emissive", res),
    "cornell_area_light": lambda scene, res: sb.cornell_box(scene, "area", res),
    # The same light seen by the camera (visible_camera on; Blender's default is off).
    "cornell_area_light_visible": lambda scene, res: setattr(
        sb.cornell_box(scene, "area", res)["light"], "visible_camera", True
    ),
    "point_and_sun": lambda scene, res: sb.point_and_sun(scene, res),
    "world_only": lambda scene, res: sb.world_only(scene, resolution=res),
    # A sky with a sun of about a degree, 1e3 brighter than the sky (HDRI lighting).
    "hdri_with_sun": lambda scene, res: sb.hdri_stage(scene, _hdri(), res),
    "sky_texture": lambda scene, res: sb.sky_stage(scene, res),
}
# The one message a scene may give: what Ember does with it, not an approximation of it.
EXPECTED_WARNINGS = {"sky_texture": "rendered to a 1024x512 map by Cycles"}


def _hdri():
    from environments import sky_with_sun

    return sb.float_image("hdri", sky_with_sun(width=256, sun_radiance=1000.0))


def configure_cycles(scene, samples: int, seed: int, pixel_filter=("BOX", 1.0)) -> None:
    """Cycles settings that make its image an unbiased estimate comparable to Ember's."""
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    c.samples = samples
    c.seed = seed
    c.use_animated_seed = False
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0
    c.light_sampling_threshold = 0.0  # else lights below 1% contribution are skipped (biased)
    c.max_bounces = MAX_BOUNCES
    for name in ("diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces"):
        setattr(c, name, MAX_BOUNCES)
    c.transparent_max_bounces = MAX_BOUNCES
    # Unbiased light transport: no roughening of glossy lobes after blurry bounces (Filter
    # Glossy, default 1), caustics kept (their defaults, set in case a file changed them).
    c.blur_glossy = 0.0
    c.caustics_reflective = c.caustics_refractive = True
    # The box of width 1 puts each sample uniformly in its pixel, the kernel's default.
    c.pixel_filter_type, c.filter_width = pixel_filter
    r = scene.render
    r.threads_mode, r.threads = "FIXED", 2
    r.film_transparent = False
    r.use_compositing = False
    r.use_sequencer = False
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0


def read_exr(path) -> np.ndarray:
    """(H, W, 3) float64 linear RGB, row 0 = top (Image.pixels starts at the bottom row)."""
    img = bpy.data.images.load(str(path))
    try:
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[::-1, :, :3].astype(np.float64)


def render_cycles(scene, budget: Budget, tmp_path, pixel_filter=("BOX", 1.0)) -> np.ndarray:
    """(K, H, W, 3) Cycles images, one per seed."""
    images = []
    for seed in range(budget.cycles_seeds):
        configure_cycles(scene, budget.cycles_samples, seed, pixel_filter)
        scene.render.filepath = str(tmp_path / f"cycles_{seed}.exr")
        bpy.ops.render.render(write_still=True)
        images.append(read_exr(scene.render.filepath))
    return np.stack(images)


def pool(img: np.ndarray, b: int) -> np.ndarray:
    h, w = img.shape[0] // b * b, img.shape[1] // b * b
    return img[:h, :w].reshape(h // b, b, w // b, b, -1).mean(axis=(1, 3))


def z_scores(diff: np.ndarray, var: np.ndarray) -> np.ndarray:
    """diff / sigma; 0 where both images are exactly equal and noiseless (e.g. black)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z = diff / np.sqrt(var)
    return np.where(var > 0, z, np.where(diff == 0, 0.0, np.inf))


def sidak_critical(n_tests: int) -> float:
    """Two-sided |z| threshold with family-wise alpha over n_tests (Sidak)."""
    per_test = 1.0 - (1.0 - ALPHA) ** (1.0 / n_tests)
    return NormalDist().inv_cdf(1.0 - per_test / 2.0)


@dataclass
class Parity:
    mean_ember: np.ndarray
    mean_cycles: np.ndarray
    mean_ratio_sigma: np.ndarray  # standard error of mean_ember / mean_cycles
    block_pass: float
    block_max_z: float
    pixel_pass: float
    pixel_max_z: float

    def report(self, name: str) -> str:
        rel = self.mean_ember / self.mean_cycles - 1.0
        return (
            f"{name}: mean Ember {np.round(self.mean_ember, 5)} Cycles "
            f"{np.round(self.mean_cycles, 5)} rel {np.round(100 * rel, 3)}% "
            f"(sigma {np.round(100 * self.mean_ratio_sigma, 3)}%); "
            f"4x4 blocks pass {100 * self.block_pass:.2f}% (max |z| {self.block_max_z:.2f}); "
            f"pixels pass {100 * self.pixel_pass:.2f}% (max |z| {self.pixel_max_z:.2f})"
        )


def cycles_moments(cycles: np.ndarray, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean, variance of the mean) per pixel of K Cycles images of `samples` spp."""
    k = cycles.shape[0]
    c_mean = cycles.mean(axis=0)
    # Cycles' scatter over seeds, plus a bound on its float32 rounding: a pixel is a float32 sum
    # of `samples` values, relative error <= samples * 2^-24 (Higham 2002, sec. 4.2). Noiseless
    # pixels (a uniform sky, a light seen directly) differ from Ember's float64 by that alone.
    rounding = samples * 2.0**-24 * np.abs(c_mean)
    return c_mean, cycles.var(axis=0, ddof=1) / k + rounding**2


def image_means(ember_mean, ember_var, c_mean, c_var):
    """(Ember's image mean (3,), Cycles' (3,), standard error of their ratio (3,))."""
    n_pix = c_mean.shape[0] * c_mean.shape[1]
    img_e, img_c = ember_mean.mean(axis=(0, 1)), c_mean.mean(axis=(0, 1))
    sigma = np.sqrt(ember_var.sum(axis=(0, 1)) + c_var.sum(axis=(0, 1))) / n_pix / img_c
    return img_e, img_c, sigma


def compare(ember_mean, ember_var, cycles: np.ndarray, samples: int) -> Parity:
    """Ember's film (mean, variance of the mean) against K Cycles images of `samples` spp."""
    c_mean, c_var = cycles_moments(cycles, samples)
    img_e, img_c, sigma = image_means(ember_mean, ember_var, c_mean, c_var)

    zb = z_scores(
        pool(ember_mean, BLOCK) - pool(c_mean, BLOCK),
        (pool(ember_var, BLOCK) + pool(c_var, BLOCK)) / BLOCK**2,
    )
    zp = z_scores(ember_mean - c_mean, ember_var + c_var)
    return Parity(
        img_e,
        img_c,
        sigma,
        float((np.abs(zb) <= sidak_critical(zb.size)).mean()),
        float(np.abs(zb).max()),
        float((np.abs(zp) <= sidak_critical(zp.size)).mean()),
        float(np.abs(zp).max()),
    )


def run_parity(scene, name: str, budget: Budget, tmp_path) -> Parity:
    factor = BUDGET_FACTOR.get(name, 1)
    budget = replace(
        budget,
        cycles_samples=budget.cycles_samples * factor,
        ember_samples=budget.ember_samples * factor,
    )
    SCENES[name](scene, budget.resolution)
    result = export_scene(sb.depsgraph())
    expected = EXPECTED_WARNINGS.get(name)
    if expected is None:
        assert result.warnings == [], result.warnings  # these scenes are modelled exactly
    else:
        assert len(result.warnings) == 1 and expected in result.warnings[0], result.warnings
    film = render(
        result.scene,
        RenderSettings(samples=budget.ember_samples, max_bounces=MAX_BOUNCES, seed=1),
    )
    cycles = render_cycles(scene, budget, tmp_path)
    parity = compare(film.mean(), film.variance(), cycles, budget.cycles_samples)
    print("\n" + parity.report(name))
    return parity


def check(parity: Parity) -> None:
    # The 1% mean test must be able to see a 1% error: its noise has to be well below it.
    assert (parity.mean_ratio_sigma < MEAN_TOLERANCE / 4).all(), parity.mean_ratio_sigma
    rel = parity.mean_ember / parity.mean_cycles - 1.0
    assert (np.abs(rel) < MEAN_TOLERANCE).all(), rel
    assert parity.block_pass >= PASS_FRACTION
    assert parity.pixel_pass >= PASS_FRACTION


@pytest.mark.parametrize("name", list(SCENES))
def test_cycles_parity(scene, tmp_path, name):
    check(run_parity(scene, name, FAST, tmp_path))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCENES))
def test_cycles_parity_converged(scene, tmp_path, name):
    check(run_parity(scene, name, SLOW, tmp_path))


@pytest.mark.parametrize(("kind", "width"), [("BLACKMAN_HARRIS", 1.5), ("GAUSSIAN", 1.0)])
def test_pixel_filters_match_cycles(scene, tmp_path, kind, width):
    """Filter importance sampling with Cycles' filters and widths: the Cornell box's edges
    (walls against the open front, the boxes) are blurred as Cycles blurs them."""
    sb.cornell_box(scene, "emissive", FAST.resolution)
    result = export_scene(sb.depsgraph())
    settings = RenderSettings(
        samples=FAST.ember_samples,
        max_bounces=MAX_BOUNCES,
        seed=2,
        pixel_filter=kind.lower(),
        filter_width=width,
    )
    film = render(result.scene, settings)
    cycles = render_cycles(scene, FAST, tmp_path, (kind, width))
    parity = compare(film.mean(), film.variance(), cycles, FAST.cycles_samples)
    print("\n" + parity.report(f"cornell, {kind} {width}"))
    check(parity)
    # ... and a different filter is told apart: the box against Cycles' filter fails.
    boxed = render(
        result.scene, RenderSettings(samples=FAST.ember_samples, max_bounces=MAX_BOUNCES)
    )
    with pytest.raises(AssertionError):
        check(compare(boxed.mean(), boxed.variance(), cycles, FAST.cycles_samples))


def test_parity_statistics_measure_a_two_percent_error(scene, tmp_path):
    """The harness has power: with the ceiling light made 2% brighter in Ember's scene only, the
    measured mean ratio is 1.02 within its own standard error, and the parity check fails."""
    sb.cornell_box(scene, "emissive", FAST.resolution)
    exported = export_scene(sb.depsgraph()).scene
    m = exported.materials
    emission = m.emission.copy()
    emission[m.names.index("light")] *= 1.02
    brighter = replace(exported, materials=replace(m, emission=emission))
    film = render(brighter, RenderSettings(samples=FAST.ember_samples, max_bounces=MAX_BOUNCES))
    cycles = render_cycles(scene, FAST, tmp_path)
    parity = compare(film.mean(), film.variance(), cycles, FAST.cycles_samples)
    print("\n" + parity.report("cornell, Ember's light +2%"))
    rel = parity.mean_ember / parity.mean_cycles - 1.0
    assert (np.abs(rel - 0.02) < 4 * parity.mean_ratio_sigma).all(), rel
    with pytest.raises(AssertionError):
        check(parity)
