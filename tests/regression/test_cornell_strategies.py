"""The seed's finding on both Cornell boxes: BSDF sampling, NEE and MIS agree in the mean, and MIS
is the efficient one (issue 2, acceptance 4).

Means: per-pixel two-sample z-test between every pair of strategies, Sidak-corrected over all
pixel-channels (Mitsuba's render-regression method).
Efficiency: relative MSE against a high-sample MIS reference, relMSE = mean((x - r)^2 / (r^2 +
1e-2)) with the reference's own variance subtracted (it is independent noise that every strategy
would otherwise share); "equal ray count" multiplies relMSE by the rays cast, since the MSE of an
unbiased estimator falls as 1/N.

The seed's comparison uses its own light sampling, uniform by area ("area"); Ember's default
solid-angle sampling of large triangles then improves on it (last test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ember.kernel import RenderSettings, render, scenes

STRATEGIES = ("bsdf", "nee", "mis")
ALPHA = 0.01


def z_critical(alpha: float, tests: int) -> float:
    """Two-sided normal quantile for the Sidak-corrected per-test level 1 - (1 - alpha)^(1/n)."""
    per_test = 1.0 - (1.0 - alpha) ** (1.0 / tests)
    lo, hi = 0.0, 40.0
    for _ in range(200):  # bisection on erfc(z / sqrt 2) = per_test
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if math.erfc(mid / math.sqrt(2.0)) > per_test else (lo, mid)
    return 0.5 * (lo + hi)


def relative_mse(image: np.ndarray, ref: np.ndarray, ref_var: np.ndarray) -> float:
    return float((((image - ref) ** 2 - ref_var) / (ref**2 + 1e-2)).mean())


@pytest.mark.parametrize("light", ["large", "small"])
def test_strategies_agree_per_pixel(light: str) -> None:
    # 4096 spp: BSDF sampling must hit the small lights often enough in every pixel for its
    # sample variance to be an honest estimate (rare events otherwise look like zero variance).
    scene = scenes.cornell_box(light, 16)
    films = {s: render(scene, RenderSettings(samples=4096, strategy=s, seed=7)) for s in STRATEGIES}
    pairs = [("bsdf", "nee"), ("bsdf", "mis"), ("nee", "mis")]
    zc = z_critical(ALPHA, 16 * 16 * 3)
    for a, b in pairs:
        fa, fb = films[a], films[b]
        z = np.abs(fa.mean() - fb.mean()) / np.sqrt(fa.variance() + fb.variance() + 1e-30)
        passed = float(np.mean(z < zc))
        assert passed >= 0.99, f"{light}: {a} vs {b}: {passed:.2%} pixels pass (z_c {zc:.2f})"
        # The image means agree too (pooled over all pixels, where the CLT certainly holds).
        pooled = abs(fa.mean().mean() - fb.mean().mean()) / math.sqrt(
            (fa.variance().sum() + fb.variance().sum()) / fa.variance().size ** 2
        )
        assert pooled < 5.0, f"{light}: {a} vs {b}: image means differ by {pooled:.1f} sigma"


@pytest.fixture(scope="module")
def references():
    return {
        light: render(scenes.cornell_box(light, 24), RenderSettings(samples=2048, seed=1000))
        for light in ("large", "small")
    }


@pytest.mark.parametrize("light", ["large", "small"])
def test_mis_is_the_efficient_strategy(light: str, references) -> None:
    scene = scenes.cornell_box(light, 24)
    r, rv = references[light].mean(), references[light].variance()
    err, rays = {}, {}
    for s in STRATEGIES:
        settings = RenderSettings(samples=128, strategy=s, seed=1, light_sampling="area")
        film = render(scene, settings)
        err[s] = relative_mse(film.mean(), r, rv)
        rays[s] = film.stats["rays_total"]
    per_ray = {s: err[s] * rays[s] for s in STRATEGIES}
    report = ", ".join(f"{s}: relMSE {err[s]:.3g}, x rays {per_ray[s]:.3g}" for s in STRATEGIES)
    # Equal sample count: MIS lowest, within 10%.
    assert err["mis"] <= 1.1 * min(err["bsdf"], err["nee"]), report
    # Equal ray count: within 1.5x of the better single strategy, >= 3x better than the worse.
    better, worse = sorted([per_ray["bsdf"], per_ray["nee"]])
    assert per_ray["mis"] <= 1.5 * better, report
    assert per_ray["mis"] * 3.0 <= worse, report
    # The seed's finding itself: which single strategy fails where.
    failing = "nee" if light == "large" else "bsdf"
    assert per_ray[failing] == worse, report


def test_solid_angle_light_sampling_beats_area_sampling(references) -> None:
    """Under the ceiling-sized light, sampling its solid angle removes area sampling's 1/d^2
    noise near the light: NEE improves several-fold and MIS with it."""
    scene = scenes.cornell_box("large", 24)
    r, rv = references["large"].mean(), references["large"].variance()
    err = {}
    for mode in ("area", "solid_angle"):
        for s in ("nee", "mis"):
            settings = RenderSettings(samples=128, strategy=s, seed=2, light_sampling=mode)
            err[mode, s] = relative_mse(render(scene, settings).mean(), r, rv)
    assert err["solid_angle", "nee"] * 2.0 < err["area", "nee"], err
    assert err["solid_angle", "mis"] < err["area", "mis"], err
