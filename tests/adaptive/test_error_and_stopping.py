"""Error estimates and stopping rules (issue 4, acceptance 1-3).

Oracle: a high-sample reference of the same scene, rendered with independent samples so that
its per-pixel variance estimate is unbiased; the "true" relative RMSE is
sqrt(mean(((x - r)^2 - var_r) / (r^2 + 1e-2))), the reference's own variance subtracted.

The estimate (Film.relative_rmse_estimate) assumes independent samples: s^2 / n per pixel. With
them it is calibrated. With the default Owen-scrambled Sobol pattern a pixel's mean converges
faster than s^2 / n says, so the estimate is an upper bound: a noise target is met with room to
spare (measured at 4-64 spp on the three scenes below: the estimate 1.0-2.0x the true error).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from ember.kernel import Renderer, RenderSettings, render, scenes
from ember.kernel.film import REL_EPS

RES = 32


def true_rel_rmse(image: np.ndarray, ref: np.ndarray, ref_var: np.ndarray) -> float:
    return math.sqrt(max(float((((image - ref) ** 2 - ref_var) / (ref**2 + REL_EPS)).mean()), 0))


SCENES = {
    "cornell_large": lambda: scenes.cornell_box("large", RES),
    "cornell_small": lambda: scenes.cornell_box("small", RES),
    "furnace": lambda: scenes.furnace(0.8, 0.5, resolution=RES, shape="sphere", subdivisions=3),
    "sunlit_shelter": lambda: scenes.sunlit_shelter(RES),
}
CALIBRATED = ("cornell_large", "cornell_small", "furnace")


@pytest.fixture(scope="module")
def references():
    return {
        name: render(make(), RenderSettings(samples=2048, seed=12345, sampler="independent"))
        for name, make in SCENES.items()
    }


@pytest.mark.parametrize("sampler", ["independent", "sobol"])
@pytest.mark.parametrize("name", CALIBRATED)
def test_relative_rmse_estimate_is_calibrated(name, sampler, references) -> None:
    """Independent samples: within 20% of the true error. Sobol: never below it (beyond noise),
    and at most 2.5x it."""
    ref = references[name]
    r, rv = ref.mean(), ref.variance()
    for spp in (4, 16, 64):
        film = render(SCENES[name](), RenderSettings(samples=spp, seed=spp, sampler=sampler))
        truth = true_rel_rmse(film.mean(), r, rv)
        est = film.stats["rel_rmse_estimate"]
        assert est == pytest.approx(film.relative_rmse_estimate())
        low, high = (0.8, 1.2) if sampler == "independent" else (0.9, 2.5)
        assert low * truth <= est <= high * truth, (
            f"{name} {spp} spp: est {est:.4f}, true {truth:.4f}"
        )
        se = film.standard_error()
        assert se.shape == (RES, RES, 3) and np.isfinite(se).all()
        # The adaptive rounds' per-pixel terms add up to the same estimate.
        terms = film.relative_variance_per_sample() / film.count
        assert math.sqrt(terms.mean()) == pytest.approx(est, rel=1e-9)


@pytest.mark.parametrize("sampler", ["independent", "sobol"])
@pytest.mark.parametrize("name", ["cornell_large", "cornell_small", "sunlit_shelter"])
def test_noise_target_is_met_without_bias(name, sampler, references) -> None:
    ref = references[name]
    r, rv = ref.mean(), ref.variance()
    target = 0.1
    settings = RenderSettings(samples=4096, noise_target=target, seed=3, sampler=sampler)
    film = render(SCENES[name](), settings)
    truth = true_rel_rmse(film.mean(), r, rv)
    low = 0.75 if sampler == "independent" else 0.3  # Sobol: the estimate is an upper bound
    assert low * target <= truth <= 1.25 * target, f"true relRMSE {truth:.4f}, target {target}"
    assert film.stats["noise_target_met"] and film.stats["rel_rmse_estimate"] <= target
    assert film.sample_counts().min() >= 16  # the pilot
    # Unbiased: the adaptive image agrees with the reference per pixel (Sidak over pixels).
    z = np.abs(film.mean() - r) / np.sqrt(film.variance() + rv + 1e-30)
    assert np.mean(z < 4.5) >= 0.99
    pooled = abs((film.mean() - r).mean()) / math.sqrt((film.variance() + rv).sum() / r.size**2)
    assert pooled < 5.0


def test_samples_go_where_the_noise_is(references) -> None:
    """sunlit_shelter: the sky (exact, zero variance) gets the fewest samples, the noisiest
    tenth of the pixels (the shelter's inside) more than the middle: at least 40% of the extra
    share the optimal allocation n ~ sqrt(v / c) gives them (v from the reference, c the rays a
    sample costs; the inside's paths are longer, which the optimum weighs against its noise);
    the cross-validated gain is real. (Sky pixels next to the shelter get more: their
    neighbours decide.)"""
    film = render(SCENES["sunlit_shelter"](), RenderSettings(samples=4096, noise_target=0.05))
    counts = film.sample_counts()
    ref = references["sunlit_shelter"]
    rel_var = ref.variance() * ref.count.reshape(RES, RES, 1) / (ref.mean() ** 2 + REL_EPS)
    rel_var = rel_var.mean(axis=2)
    cost = (film.cost_sum / np.maximum(film.count, 1)).reshape(RES, RES)
    sky = rel_var < 1e-12
    noisy = rel_var > np.quantile(rel_var, 0.9)
    assert sky.mean() > 0.2 and noisy.any()
    mid = ~sky & ~noisy
    middle = np.median(counts[mid])
    optimum = np.sqrt(np.median((rel_var / cost)[noisy]) / np.median((rel_var / cost)[mid]))
    assert optimum > 1.1  # the scene has the structure the test needs
    assert np.median(counts[noisy]) > (1 + 0.4 * (optimum - 1)) * middle
    assert np.median(counts[sky]) < 0.5 * middle
    assert film.stats["adaptive_shrinkage"] >= 0.5 and film.stats["adaptive_predicted_gain"] > 1.05


def test_noise_target_stops_at_the_sample_limit() -> None:
    film = render(
        scenes.cornell_box("small", 16), RenderSettings(samples=40, noise_target=1e-4, seed=1)
    )
    # Every pixel hit the per-pixel limit long before the target.
    assert film.stats["samples"] == 40 * 16 * 16
    assert not film.stats["noise_target_met"]


def test_time_limit_stops_early_and_keeps_samples() -> None:
    scene = scenes.cornell_box("large", 64)
    film = render(scene, RenderSettings(samples=100000, time_limit=0.5, batch_size=8192))
    assert 0 < film.stats["samples"] < 100000 * 64 * 64
    assert np.isfinite(film.mean()).all() and film.mean().mean() > 0
    # No batch starts after the limit: at most the in-flight batches (threads) finish after it.
    # Generous bound, the machine may be loaded; benchmarks report the real overshoot.
    assert film.stats["seconds"] < 0.5 + 5.0


def test_cancel_returns_without_waiting_for_the_batch_in_flight() -> None:
    """A stop request while a long batch traces returns within a poll, keeping the film."""
    scene = scenes.cornell_box("large", 128)
    # One batch is the whole 128x128 x 32 spp image: over a second of work on any machine.
    settings = RenderSettings(samples=32, batch_size=128 * 128 * 32, threads=1)
    requested: list[float] = []

    def should_stop() -> bool:
        if not requested:
            requested.append(time.perf_counter() + 0.3)
        return time.perf_counter() >= requested[0]

    t0 = time.perf_counter()
    renderer = Renderer(scene, settings)
    for _ in renderer.passes(should_stop):
        pass
    returned = time.perf_counter()
    latency = returned - requested[0]
    renderer.wait_idle()  # the abandoned batch must not run on into later tests
    film = renderer.film
    assert film.stats["samples"] == 0  # the batch was dropped, nothing half-splatted
    assert latency < 1.0, f"returned {latency:.2f} s after the stop request"
    assert returned - t0 < 2.0


def test_a_single_sample_never_counts_as_meeting_the_target() -> None:
    """One sample a pixel has no variance estimate: the target is unknown, not met."""
    film = render(scenes.cornell_box("large", 8), RenderSettings(samples=1, noise_target=0.5))
    assert film.stats["samples"] == 64 and not film.stats["noise_target_met"]
    assert film.stats["rel_rmse_estimate"] == math.inf


def test_a_cancel_during_the_adaptive_decision_stops_the_render() -> None:
    """The decision polls the stop request (between bands of rows): a cancel that arrives once
    the pilot is splatted ends the render with the pilot, before any allocation."""
    res, pilot = 48, 8
    settings = RenderSettings(samples=1024, noise_target=0.01, adaptive_min_samples=pilot)
    renderer = Renderer(scenes.cornell_box("large", res), settings)
    polls = []

    def should_stop() -> bool:
        polls.append(renderer.film.stats["samples"])
        return renderer.film.stats["samples"] >= res * res * pilot

    for _ in renderer.passes(should_stop):
        pass
    renderer.wait_idle()
    stats = renderer.film.stats
    assert stats["samples"] == res * res * pilot
    assert "adaptive_shrinkage" not in stats and not stats["noise_target_met"]
