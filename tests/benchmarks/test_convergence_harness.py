"""The convergence benchmark's harness (benchmarks/convergence.py) in a tiny configuration.

16x16 Cornell boxes, two strategies, three spp levels, no Cycles, into a temporary folder: the
report, the CSV and the plots are written, and the numbers in them are sane. Oracles:
- the Monte Carlo rate: an unbiased estimator's MSE is exactly sigma^2 / n, so n x relMSE is the
  same at every spp; a two-sample z-test with the standard errors of relMSE from its spread over
  the (independent) pixels (Mitsuba's z-test method);
- the raw numbers: the equal-ray-count table must be the log-log interpolation of the CSV's
  rows, recomputed here from the CSV alone.
"""

from __future__ import annotations

import csv
import math
import pickle
import re
from pathlib import Path

import pytest

from ember.benchmarks import convergence as cv
from ember.benchmarks import convergence_report as rep

STRATS = ("bsdf", "mis_power2")
SPP = (4, 16, 64)
Z_MAX = 4.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("convergence")
    cfg = cv.Config(
        scenes=("cornell_large", "cornell_small"),
        strategies=STRATS,
        resolution=16,
        spp=SPP,
        reference_spp=1024,
        image_spp=8,
        rmse_levels=(0.3, 0.1),
        calibration_spp=(4, 16),
        adaptive_scenes=("cornell_large",),
        adaptive_targets=(0.1,),
        adaptive_cap=256,
        adaptive_repeats=2,
        baseline_spp=(128,),
        time_limits=(0.2,),
        time_limit_resolution=16,
        cache=base / "cache",
    )
    res = cv.run(cfg, log=lambda _: None)
    out = base / "out"
    rep.write(res, out)
    cv.write_csv(res, out / "ladder.csv")
    return res, out


def read_csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_report_csv_and_plots_are_written(run) -> None:
    res, out = run
    text = (out / "README.md").read_text()
    for heading in ("The seed's finding", "cornell_large (16×16)", "Calibration", "Adaptive"):
        assert heading in text
    for scene in res.cfg.scenes:
        for name in (f"error_vs_time_{scene}.png", f"images_{scene}.png"):
            data = (out / name).read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
            assert f"({name})" in text, f"{name} not linked from the report"
    rows = read_csv(out / "ladder.csv")
    ladder = [r for r in rows if r["strategy"] != "adaptive"]
    expected = {(s, t, n) for s in res.cfg.scenes for t in STRATS for n in SPP}
    # Adaptive sampling is compared with uniform sampling at Ember's default settings.
    expected |= {("cornell_large", cv.DEFAULT_STRATEGY, n) for n in SPP + (128,)}
    assert len(ladder) == len(expected)
    assert {(r["scene"], r["strategy"], int(float(r["spp"]))) for r in ladder} == expected
    assert len({r["seed"] for r in ladder}) == len(ladder), "every render has its own seed"
    assert len([r for r in rows if r["strategy"] == "adaptive"]) == 2  # two repeats
    # --report-only rewrites the report from the pickled measurements: the same report.
    assert rep.report(pickle.loads(pickle.dumps(res))) == text


def test_error_falls_at_least_as_one_over_spp(run) -> None:
    res, _ = run
    for scene in ("cornell_large",):  # small lights: BSDF sampling's 4-spp error is heavy-tailed
        for s in STRATS:
            rows = sorted(
                (r for r in res.rows if r.scene == scene and r.strategy == s), key=lambda r: r.spp
            )
            mse = [r.rel_mse for r in rows]
            assert all(a > b for a, b in zip(mse, mse[1:], strict=False)), (scene, s, mse)
            # spp x relMSE is constant for independent samples; Ember's default Sobol pattern
            # converges faster (measured: relMSE / 8 from 4 to 16 spp), never slower.
            lo, hi = rows[0], rows[-1]
            diff = lo.spp * lo.rel_mse - hi.spp * hi.rel_mse
            sigma = math.hypot(lo.spp * lo.rel_mse_se, hi.spp * hi.rel_mse_se)
            assert diff > -Z_MAX * sigma, (
                scene,
                s,
                [(r.spp, r.rel_mse, r.rel_mse_se) for r in rows],
            )
            assert all(r.seconds > 0 and r.rays >= r.spp * 16 * 16 for r in rows)


def table_row(text: str, section: str, label: str, after: str = "") -> list[str]:
    """Cells of the row starting with `label` in the first table after `section`, then `after`."""
    start = text.index(after, text.index(section))
    for line in text[start:].splitlines():
        if line.startswith(f"| {label} |"):
            return [c.strip() for c in line.strip("|").split("|")]
    raise AssertionError(f"no row {label!r} after {section!r}")


def test_equal_ray_count_table_matches_the_raw_numbers(run) -> None:
    res, out = run
    text = (out / "README.md").read_text()
    raw = [r for r in read_csv(out / "ladder.csv") if r["strategy"] != "adaptive"]
    for scene in res.cfg.scenes:
        curves = {}
        for s in STRATS:
            sel = sorted(
                (r for r in raw if r["scene"] == scene and r["strategy"] == s),
                key=lambda r: float(r["spp"]),
            )
            curves[s] = [(float(r["rays"]), float(r["rel_mse"])) for r in sel]
        budget = min(c[-1][0] for c in curves.values())
        section = f"## {scene} (16×16)"
        for s, pts in curves.items():
            # Log-log interpolation at the budget, by hand, from the CSV alone.
            i = next(k for k in range(len(pts) - 1) if pts[k][0] <= budget <= pts[k + 1][0])
            (x0, y0), (x1, y1) = pts[i], pts[i + 1]
            t = math.log(budget / x0) / math.log(x1 / x0)
            expected = math.exp(math.log(y0) + t * math.log(y1 / y0))
            assert min(y0, y1) * (1 - 1e-12) <= expected <= max(y0, y1) * (1 + 1e-12)
            cells = table_row(text, section, rep.LABELS[s], "**Error at equal CPU time**")
            assert cells[3] == rep.fmt(expected), (scene, s, cells, expected)
            if pts[-1][0] == budget:  # the strategy that set the budget: its own raw number
                assert cells[3] == rep.fmt(pts[-1][1])


def test_images_have_equal_ray_counts(run) -> None:
    res, _ = run
    for scene, imgs in res.images.items():
        assert set(imgs) == set(STRATS), scene
        rays = {s: row.rays for s, (_, row) in imgs.items()}
        # BSDF's spp is rounded to cast as many rays as MIS: within half a sample per pixel.
        per_spp = imgs["bsdf"][1].rays / imgs["bsdf"][1].spp
        assert abs(rays["bsdf"] - rays["mis_power2"]) <= 0.5 * per_spp + 0.05 * rays["mis_power2"]
        assert imgs["bsdf"][1].spp > imgs["mis_power2"][1].spp, "BSDF casts no shadow rays"
        for img, _ in imgs.values():
            assert img.shape == (16, 16, 3) and (img >= 0).all()


def test_adaptive_and_time_limit_sections(run) -> None:
    res, out = run
    a, b = res.adaptive
    assert a.strategy == b.strategy == "adaptive" and a.extra["target"] == b.extra["target"] == 0.1
    assert a.seed != b.seed and a.rel_mse != b.rel_mse, "the repeats are independent renders"
    text = (out / "README.md").read_text()
    cells = table_row(text, "## Adaptive", "cornell_large")
    lo, hi = sorted((a.rel_rmse, b.rel_rmse))
    assert cells[2] == f"{(lo + hi) / 2:.4f} ({lo:.4f}–{hi:.4f})"
    # Uniform rays from the ladder's C / relMSE, priced at the CPU time per ray of the uniform
    # render timed right after the adaptive one.
    rays = rep.uniform_cost(res.rows, "cornell_large", "rays", a.rel_mse)[0]
    per_ray = a.extra["uniform_cpu_per_ray"]
    assert 1e-8 < per_ray < 1e-4  # seconds per ray: 10 ns .. 100 us
    assert rep.adaptive_speedup(res, a) == pytest.approx(rays * per_ray / a.cpu_seconds)
    assert rep.adaptive_speedup(res, a, "rays") == pytest.approx(rays / a.rays)
    (t,) = res.time_limits
    # No batch starts after the limit, so the loop runs at least until it.
    assert t["seconds"] >= t["limit"] and t["passes"] >= 1
    assert re.search(r"\| 0\.2 \| [0-9.]+ \| \+", text), "time-limit row missing"


def synthetic(scene: str, constants: dict[str, float], rays_per_spp: dict[str, float]) -> list:
    """Ladders with relMSE = C / rays exactly (the Monte Carlo rate without noise)."""
    rows = []
    for s, c in constants.items():
        for n in SPP:
            rays = int(n * rays_per_spp[s])
            rows.append(
                cv.Row(
                    scene, s, n, 0, 0.01 * n, 0.02 * n, rays, c / rays, 0.0, (c / rays) ** 0.5, 0
                )
            )
    return rows


@pytest.mark.parametrize(
    ("scene", "constants", "passes"),
    [
        # NEE fails under the ceiling light, MIS 1.2x the better and 5x better than the worse.
        ("cornell_large", {"bsdf": 100.0, "nee": 600.0, "mis_power2": 120.0}, True),
        # MIS only 2x better than the worse: fails the 3x rule.
        ("cornell_large", {"bsdf": 100.0, "nee": 240.0, "mis_power2": 120.0}, False),
        # The wrong strategy fails for the small lights (the seed expects BSDF to).
        ("cornell_small", {"bsdf": 100.0, "nee": 600.0, "mis_power2": 110.0}, False),
        ("cornell_small", {"bsdf": 900.0, "nee": 100.0, "mis_power2": 140.0}, True),
    ],
)
def test_seed_finding_rule(scene, constants, passes) -> None:
    # Different rays per spp: the comparison must be at equal rays, not at equal spp.
    rows = synthetic(scene, constants, {"bsdf": 600.0, "nee": 1000.0, "mis_power2": 1000.0})
    f = rep.seed_finding(rows, scene)
    better, worse = sorted([constants["bsdf"], constants["nee"]])
    assert f["mis_over_better"] == pytest.approx(constants["mis_power2"] / better)
    assert f["worse_over_mis"] == pytest.approx(worse / constants["mis_power2"])
    assert f["passes"] is passes


def test_uniform_cost_fits_the_monte_carlo_rate() -> None:
    """On a noise-free ladder (relMSE = C / rays) the fit returns C / relMSE exactly, inside the
    ladder and beyond it; with noise it averages the renders near the error asked for."""
    rows = synthetic("cornell_large", {rep.DEFAULT_STRATEGY: 50.0}, {rep.DEFAULT_STRATEGY: 3.0})
    for rel_mse in (50.0 / 40, 50.0 / 100, 50.0 / 5000):
        cost, outside = rep.uniform_cost(rows, "cornell_large", "rays", rel_mse)
        assert cost == pytest.approx(50.0 / rel_mse)
        assert outside == (rel_mse < min(r.rel_mse for r in rows))
    noisy = [
        cv.replace(r, rel_mse=r.rel_mse * f) for r, f in zip(rows, (1.1, 0.9, 1.0), strict=True)
    ]
    # 24 spp: the 16 and 64 spp renders are within 4x of its error, the 4 spp one is not.
    cost, _ = rep.uniform_cost(noisy, "cornell_large", "rays", 50.0 / 72)
    assert cost == pytest.approx(72 * (0.9 * 1.0) ** 0.5)
