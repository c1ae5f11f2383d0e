"""Tables, plots and the Markdown report of benchmarks/convergence.py.

Curves are interpolated piecewise-linearly on log-log axes between measured renders. Outside the
measured range they are extended along the Monte Carlo rate, relMSE proportional to 1 / cost
(PBRT 4th ed., section 2.1.4: variance of an unbiased estimator falls as 1/n), and such values
are marked with "~" in the tables.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ember.benchmarks.convergence import (  # noqa: E402
    DEFAULT_STRATEGY,
    SEED_TRIO,
    STRATEGIES,
    Results,
    Row,
    rays_per_spp,
    rel_rmse,
)

LABELS = {
    "bsdf": "BSDF only",
    "nee": "NEE only",
    "mis_balance": "MIS balance",
    "mis_power1": "MIS power β=1",
    "mis_power2": "MIS power β=2",
    "mis_power3": "MIS power β=3",
    "nee_solid_angle": "NEE only, solid-angle lights",
    "mis_default": "MIS power β=2, solid-angle lights (default)",
    "adaptive": "adaptive (MIS power β=2)",
}
COLOURS = {
    "bsdf": "tab:blue",
    "nee": "tab:orange",
    "mis_balance": "tab:green",
    "mis_power1": "tab:olive",
    "mis_power2": "tab:red",
    "mis_power3": "tab:purple",
    "nee_solid_angle": "tab:brown",
    "mis_default": "black",
}
SHORT = {  # image titles
    "bsdf": "BSDF only",
    "nee": "NEE only (area)",
    "mis_power2": "MIS β=2 (area)",
    "mis_default": "MIS β=2 (solid angle)",
}
DEFAULT_TRIO = ("bsdf", "nee_solid_angle", "mis_default")
# Time is CPU time of the render (every thread): on a shared machine wall time mostly measures the
# other jobs (ladder.csv keeps both).
TIME = "cpu_seconds"
TINY = 1e-12  # relMSE floor before taking logs (the var_r-corrected estimate can dip below 0)


# ---- curves -----------------------------------------------------------------------------------
def curve(rows: Sequence[Row], scene: str, strategy: str, x: str) -> tuple[np.ndarray, np.ndarray]:
    """(x, relMSE) of one strategy's ladder in spp order; x is a Row field: 'cpu_seconds',
    'seconds' (wall), 'rays' or 'spp'."""
    sel = sorted(
        (r for r in rows if r.scene == scene and r.strategy == strategy), key=lambda r: r.spp
    )
    xs = np.array([float(getattr(r, x)) for r in sel])
    ys = np.array([max(r.rel_mse, TINY) for r in sel])
    return xs, ys


def value_at(xs: np.ndarray, ys: np.ndarray, x0: float) -> tuple[float, bool]:
    """relMSE at cost x0, interpolated on log-log; (value, extrapolated)."""
    lx, ly, l0 = np.log(xs), np.log(ys), math.log(x0)
    for i in range(len(xs) - 1):
        a, b = lx[i], lx[i + 1]
        if min(a, b) <= l0 <= max(a, b):
            t = 0.0 if a == b else (l0 - a) / (b - a)
            return float(math.exp(ly[i] + t * (ly[i + 1] - ly[i]))), False
    end = 0 if l0 < lx.min() else len(xs) - 1  # extend from the nearer end along relMSE ~ 1/x
    return float(ys[end] * xs[end] / x0), True


def cost_to(xs: np.ndarray, ys: np.ndarray, y0: float) -> tuple[float, bool]:
    """Cost at which relMSE first falls to y0, interpolated on log-log; (cost, extrapolated)."""
    lx, ly, l0 = np.log(xs), np.log(ys), math.log(y0)
    if ly[0] <= l0:
        return float(xs[0] * ys[0] / y0), True
    for i in range(len(xs) - 1):
        if ly[i] >= l0 >= ly[i + 1]:
            t = (l0 - ly[i]) / (ly[i + 1] - ly[i]) if ly[i] != ly[i + 1] else 0.0
            return float(math.exp(lx[i] + t * (lx[i + 1] - lx[i]))), False
    return float(xs[-1] * ys[-1] / y0), True


def efficiency_constant(rows: Sequence[Row], scene: str, strategy: str, x: str = "rays") -> float:
    """relMSE x cost, geometric mean over the renders with >= 4 spp: the constant of
    relMSE = C / cost, i.e. 1 / efficiency (PBRT 4th ed., section 2.1.4)."""
    xs, ys = curve(rows, scene, strategy, x)
    spp = curve(rows, scene, strategy, "spp")[0]
    keep = spp >= 4
    return float(np.exp(np.mean(np.log(xs[keep] * ys[keep])))) if keep.any() else float("nan")


def strategies_of(rows: Sequence[Row], scene: str) -> list[str]:
    present = {r.strategy for r in rows if r.scene == scene}
    return [s for s in STRATEGIES if s in present]


def common_budget(rows: Sequence[Row], scene: str, x: str) -> float:
    """The largest cost every strategy reached: comparisons there need no extrapolation."""
    return min(curve(rows, scene, s, x)[0].max() for s in strategies_of(rows, scene))


def equal_cost(rows: Sequence[Row], scene: str, x: str) -> dict[str, tuple[float, bool]]:
    budget = common_budget(rows, scene, x)
    return {s: value_at(*curve(rows, scene, s, x), budget) for s in strategies_of(rows, scene)}


# The single strategy the seed found failing: NEE under the ceiling light, BSDF with small lights.
SEED_EXPECTS = {"cornell_large": "nee", "cornell_small": "bsdf"}


def seed_finding(
    rows: Sequence[Row], scene: str, trio: Sequence[str] = SEED_TRIO, expect: bool = True
) -> dict:
    """Issue 4 acceptance 4 at equal ray count: the single strategy the seed found failing is
    the worse one (if `expect`), MIS is within 1.5x of the better single strategy and at least
    3x better than the worse one (relative MSE). trio = (BSDF, NEE, MIS) labels."""
    at = equal_cost(rows, scene, "rays")
    bsdf, nee, m = (at[s][0] for s in trio)
    better, worse = min(bsdf, nee), max(bsdf, nee)
    worse_single = "nee" if nee > bsdf else "bsdf"
    expected = SEED_EXPECTS.get(scene) if expect else None
    return {
        "bsdf": bsdf,
        "nee": nee,
        "mis": m,
        "worse_single": worse_single,
        "expected": expected,
        "mis_over_better": m / better,
        "worse_over_mis": worse / m,
        "passes": m <= 1.5 * better and worse >= 3.0 * m and expected in (None, worse_single),
    }


# ---- formatting -------------------------------------------------------------------------------
def fmt(x: float, extrapolated: bool = False, digits: int = 3) -> str:
    if not math.isfinite(x):
        return "–"
    return ("~" if extrapolated else "") + f"{x:.{digits}g}"


def table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in body]


def rays_text(n: float) -> str:
    return f"{n / 1e6:.2f} M" if n >= 1e5 else f"{n / 1e3:.1f} k"


# ---- report sections --------------------------------------------------------------------------
def section_seed_finding(res: Results) -> list[str]:
    trios = [("the seed's light sampling (uniform by area)", SEED_TRIO, True)]
    if "mis_default" in STRATEGIES:
        # Solid-angle sampling is meant to remove NEE's failure under the big light: only the
        # MIS rule applies here.
        title = "Ember's default solid-angle light sampling (MIS rule only)"
        trios.append((title, DEFAULT_TRIO, False))
    out = [
        "## The seed's finding at equal ray count (issue 4, acceptance 4)",
        "",
        "relMSE of each strategy interpolated (log-log) at the same number of rays: the most rays "
        "every strategy reached (BSDF sampling casts no shadow rays, so it gets more samples per "
        "pixel for the same rays). MIS is the power heuristic with β = 2. *Meets it*: the "
        "single strategy the seed found failing is the worse one, MIS is within 1.5× of the "
        "better one and at least 3× better than the worse one.",
        "",
    ]
    head = ["scene", "rays", "relMSE BSDF", "relMSE NEE", "relMSE MIS", "worse single"]
    head += ["MIS / better (≤ 1.5)", "worse / MIS (≥ 3)", "meets it"]
    for title, trio, expect in trios:
        body = []
        for s in res.cfg.scenes:
            if not set(trio) <= _strats(res, s):
                continue
            f = seed_finding(res.rows, s, trio, expect)
            expected = f" (seed: {LABELS[f['expected']]})" if f["expected"] else ""
            body.append(
                [
                    s,
                    rays_text(common_budget(res.rows, s, "rays")),
                    fmt(f["bsdf"]),
                    fmt(f["nee"]),
                    fmt(f["mis"]),
                    LABELS[f["worse_single"]] + expected,
                    f"{f['mis_over_better']:.2f}",
                    f"{f['worse_over_mis']:.1f}",
                    "yes" if f["passes"] else "**no**",
                ]
            )
        if body:
            out += [f"With {title}:", ""] + table(head, body) + [""]
    return out


def _strats(res: Results, scene: str) -> set[str]:
    return set(strategies_of(res.rows, scene))


def section_scene(res: Results, scene: str) -> list[str]:
    rows, cfg = res.rows, res.cfg
    strats = strategies_of(rows, scene)
    out = [f"## {scene} ({cfg.resolution}×{cfg.resolution})", ""]
    out += [f"![relRMSE against time and rays, {scene}](error_vs_time_{scene}.png)", ""]
    if scene in res.images:
        out += [
            f"![{scene} at equal ray count: BSDF, NEE, MIS, reference](images_{scene}.png)",
            "",
            "Images at equal ray count (clamped to [0, 1], gamma 2.2): "
            + ", ".join(
                f"{LABELS[s]} {row.spp:g} spp, {rays_text(row.rays)} rays, relMSE {row.rel_mse:.3g}"
                for s, (_, row) in res.images[scene].items()
            )
            + ".",
            "",
        ]
    # Time to error.
    levels = cfg.rmse_levels
    body = []
    for s in strats:
        cells = [fmt(*cost_to(*curve(rows, scene, s, TIME), lv**2)) for lv in levels]
        body.append([LABELS[s]] + cells)
    out += ["**Time to error** (CPU seconds to reach a relRMSE):", ""]
    out += table(["strategy"] + [f"relRMSE {lv:g}" for lv in levels], body) + [""]
    # Equal time and equal rays.
    t_budget, r_budget = common_budget(rows, scene, TIME), common_budget(rows, scene, "rays")
    at_t, at_r = equal_cost(rows, scene, TIME), equal_cost(rows, scene, "rays")
    best_t = min(v for v, _ in at_t.values())
    best_r = min(v for v, _ in at_r.values())
    body = []
    for s in strats:
        body.append(
            [
                LABELS[s],
                fmt(rel_rmse(at_t[s][0]), at_t[s][1]),
                f"{at_t[s][0] / best_t:.2f}",
                fmt(at_r[s][0], at_r[s][1]),
                f"{at_r[s][0] / best_r:.2f}",
                fmt(efficiency_constant(rows, scene, s, "rays")),
                fmt(efficiency_constant(rows, scene, s, TIME)),
                f"{rays_per_spp_text(rows, scene, s)}",
            ]
        )
    out += [
        f"**Error at equal CPU time** ({t_budget:.2f} s) **and at equal ray count** "
        f"({rays_text(r_budget)} rays); the last columns fit relMSE = C / cost over the renders "
        "with ≥ 4 spp (C is the inverse efficiency: lower is better):",
        "",
    ]
    out += table(
        [
            "strategy",
            "relRMSE at equal CPU time",
            "relMSE / best",
            "relMSE at equal rays",
            "relMSE / best",
            "relMSE × rays",
            "relMSE × CPU s",
            "rays per spp",
        ],
        body,
    )
    return out + [""]


def rays_per_spp_text(rows: Sequence[Row], scene: str, strategy: str) -> str:
    return f"{rays_per_spp(rows, scene, strategy) / 1e3:.1f} k"


def section_summary(res: Results) -> list[str]:
    """Issue 4's acceptance criteria, as this run measured them."""
    out = ["## Summary (issue 4 acceptance)", ""]
    cal = [
        abs(r.rel_rmse_estimate / r.rel_rmse - 1)
        for r in res.rows
        if r.strategy == DEFAULT_STRATEGY and r.spp in res.cfg.calibration_spp
    ]
    if cal:
        spps = "/".join(map(str, res.cfg.calibration_spp))
        out.append(
            f"1. Error estimate ({LABELS[DEFAULT_STRATEGY]}, {spps} spp, every scene): within "
            f"{max(cal):.0%} of the true relRMSE (asked: ±20%)."
        )
    if res.adaptive:
        ratios = [r.rel_rmse / r.extra["target"] for r in res.adaptive]
        groups = adaptive_groups(res)
        mean_speedup = {
            k: float(np.mean([adaptive_speedup(res, r) for r in g])) for k, g in groups.items()
        }
        in_rays = {
            k: float(np.mean([adaptive_speedup(res, r, "rays") for r in g]))
            for k, g in groups.items()
        }
        faster = [k for k, v in mean_speedup.items() if v > 1.0]
        out.append(
            f"2. Noise target: true relRMSE {min(ratios):.2f}–{max(ratios):.2f}× the target over "
            f"{len(res.adaptive)} renders (asked: within ±25% or below). Mean speed-up over "
            f"uniform sampling to the same true error, CPU time / rays, above 1 in CPU time for "
            f"{len(faster)} of {len(groups)} scene–target pairs ("
            + ", ".join(
                f"{scene} {target:g}: {v:.2f}× / {in_rays[(scene, target)]:.2f}×"
                for (scene, target), v in mean_speedup.items()
            )
            + "); see the adaptive section."
        )
    if res.time_limits:
        worst = max(t["overshoot"] / t["limit"] for t in res.time_limits)
        out.append(f"3. Time limit: overshoot at most {worst:+.1%} (asked: about 10%).")
    trio = [s for s in res.cfg.scenes if s in SEED_EXPECTS and set(SEED_TRIO) <= _strats(res, s)]
    if trio:
        ok = [seed_finding(res.rows, s)["passes"] for s in trio]
        out.append(
            "4. The seed's finding at equal ray count: "
            + ", ".join(
                f"{s} {'reproduced' if k else '**not reproduced**'}"
                for s, k in zip(trio, ok, strict=True)
            )
            + " (table below)."
        )
    return out + [""]


def uniform_cost(rows: Sequence[Row], scene: str, x: str, rel_mse: float) -> tuple[float, bool]:
    """What uniform sampling with Ember's defaults spends (x: 'cpu_seconds', 'rays', 'spp') to
    reach `rel_mse`: C / rel_mse, with C the geometric mean of relMSE x cost over the ladder's
    renders within 4x of that error (relMSE = C / cost, PBRT 4th ed., section 2.1.4). A local
    fit over several independent renders, not one interpolated pair: a single render's
    relMSE scatters by about 10% on the small-light box. (cost, extrapolated)"""
    xs, ys = curve(rows, scene, DEFAULT_STRATEGY, x)
    near = (ys >= rel_mse / 4) & (ys <= rel_mse * 4)
    if near.sum() < 2:
        return cost_to(xs, ys, rel_mse)
    c = float(np.exp(np.mean(np.log(xs[near] * ys[near]))))
    return c / rel_mse, not (ys.min() <= rel_mse <= ys.max())


def uniform_cost_for(res: Results, r: Row, x: str) -> tuple[float, bool]:
    """uniform_cost for adaptive run r. CPU seconds are the uniform rays priced at the CPU time
    per ray of a uniform render timed right after r (when the run recorded one): the ladder
    ran minutes earlier, and this shared machine's speed drifts by more than the effect."""
    per_ray = r.extra.get("uniform_cpu_per_ray")
    if x == TIME and per_ray:
        rays, outside = uniform_cost(res.rows, r.scene, "rays", r.rel_mse)
        return rays * per_ray, outside
    return uniform_cost(res.rows, r.scene, x, r.rel_mse)


def adaptive_speedup(res: Results, r: Row, x: str = TIME) -> float:
    """What uniform sampling needs for adaptive run r's true error, over what r spent."""
    spent = {"cpu_seconds": r.cpu_seconds, "rays": r.rays, "spp": r.spp}[x]
    return uniform_cost_for(res, r, x)[0] / spent


def adaptive_groups(res: Results) -> dict[tuple[str, float], list[Row]]:
    """The adaptive runs by (scene, target), repeats together, in run order."""
    groups: dict[tuple[str, float], list[Row]] = {}
    for r in res.adaptive:
        groups.setdefault((r.scene, r.extra["target"]), []).append(r)
    return groups


def spread(values: Sequence[float], digits: int = 2) -> str:
    """Mean, and the range over repeats when there are several."""
    v = np.asarray(values, float)
    if v.size == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ({v.min():.{digits}f}–{v.max():.{digits}f})"


def section_calibration(res: Results) -> list[str]:
    spps = res.cfg.calibration_spp
    body = []
    for scene in res.cfg.scenes:
        for s in strategies_of(res.rows, scene):
            cells = []
            for n in spps:
                r = [r for r in res.rows if r.scene == scene and r.strategy == s and r.spp == n]
                if r:
                    est, true = r[0].rel_rmse_estimate, r[0].rel_rmse
                    cells.append(f"{est:.3g} / {true:.3g} ({est / true - 1:+.0%})")
                else:
                    cells.append("–")
            body.append([scene, LABELS[s]] + cells)
    out = [
        "## Calibration of the error estimate",
        "",
        '`film.stats["rel_rmse_estimate"]` (from the film\'s own per-pixel variance, no '
        "reference) beside the true relRMSE against the reference, as *estimate / true "
        "(difference)*. Issue 4 asks for ±20% on the default strategy (MIS power β=2); the "
        "single strategies are shown too, where rare high-value samples (BSDF sampling of small "
        "lights, NEE at glancing angles) make a sample variance from few samples an "
        "underestimate.",
        "",
    ]
    return out + table(["scene", "strategy"] + [f"{n} spp" for n in spps], body) + [""]


def section_adaptive(res: Results) -> list[str]:
    if not res.adaptive:
        return []
    repeats = max(len(g) for g in adaptive_groups(res).values())
    out = [
        "## Adaptive sampling against uniform sampling (issue 4, acceptance 2)",
        "",
        f"`RenderSettings(noise_target=t, samples={res.cfg.adaptive_cap})`, otherwise Ember's "
        f"defaults ({LABELS[DEFAULT_STRATEGY]}; a 16-spp pilot), {repeats} independent renders "
        "per target: mean (min–max). Speed-up = what uniform sampling with the same settings "
        "needs for the same **true** relRMSE (samples, rays: C / relMSE with C fitted to the "
        "uniform ladder's renders within 4× of that error; `~` = outside the ladder; CPU "
        "seconds: those rays at the CPU time per ray of a uniform render of the same mean spp "
        "timed right after each adaptive one) over what adaptive sampling spent, pilot "
        "included. Every adaptive sample is in "
        "the image. *Shrinkage* is the cross-validated amount by which the allocation follows "
        "its estimate (1: fully, 0: only the pixels' costs, – : uniform sampling chosen, or the "
        "pilot alone met the target); *predicted* its cross-validated gain at equal rays. "
        "*Ideal* is the gain of the optimal allocation computed from the reference's own "
        "per-pixel relative variance v_i (and rays per sample c_i): mean(v) / mean(√v)² in "
        "samples, mean(c) mean(v) / mean(√(vc))² in rays: no allocation can do better.",
        "",
    ]
    body = []
    for (scene, target), rows in adaptive_groups(res).items():
        ref = res.references[scene]
        extrapolated = any(uniform_cost_for(res, r, TIME)[1] for r in rows)
        mark = "~" if extrapolated else ""
        shrink = [r.extra.get("shrinkage", float("nan")) for r in rows]
        predicted = [r.extra.get("predicted_gain", float("nan")) for r in rows]
        body.append(
            [
                scene,
                f"{target:g}",
                spread([r.rel_rmse for r in rows], 4),
                spread([r.rel_rmse / target for r in rows]),
                spread([r.rel_rmse_estimate for r in rows], 4),
                f"{np.mean([r.spp for r in rows]):.0f} "
                f"({min(r.extra['image_spp_min'] for r in rows):.0f}–"
                f"{max(r.extra['image_spp_max'] for r in rows):.0f})",
                spread([r.cpu_seconds for r in rows]),
                mark + spread([uniform_cost_for(res, r, TIME)[0] for r in rows]),
                mark + spread([adaptive_speedup(res, r) for r in rows]),
                mark + spread([adaptive_speedup(res, r, "spp") for r in rows]),
                mark + spread([adaptive_speedup(res, r, "rays") for r in rows]),
                " ".join("–" if not (x >= 0) else f"{x:g}" for x in shrink),
                " ".join("–" if not (x > 0) else f"{x:.2f}" for x in predicted),
                f"{ref.allocation_gain():.2f}",
                f"{ref.allocation_gain_rays():.2f}",
            ]
        )
    out += table(
        [
            "scene",
            "target",
            "true relRMSE",
            "true / target",
            "estimated",
            "spp mean (image min–max)",
            "adaptive CPU s",
            "uniform CPU s",
            "speed-up (CPU time)",
            "speed-up (samples)",
            "speed-up (rays)",
            "shrinkage",
            "predicted",
            "ideal (samples)",
            "ideal (rays)",
        ],
        body,
    )
    out += ["", *ADAPTIVE_READING]
    for scene in dict.fromkeys(r.scene for r in res.adaptive):
        out += ["", f"![adaptive sample counts, {scene}](adaptive_{scene}.png)"]
    return out + [""]


ADAPTIVE_READING = [
    "Reading it: the *rays* columns are exact and CPU time is proportional to them (0.78–0.80 "
    "µs per ray, adaptive or uniform, on sunlit_shelter), so they are the cleaner measure; the "
    "CPU columns add the machine's timing scatter (a few percent, more for sub-second "
    "renders). No allocation can gain more than the *ideal (rays)* column, and it is only "
    "large where the relative noise differs between pixels more than their cost does. Where "
    "the pilot shows that structure (sunlit_shelter, cornell_large at 5% and 3%) adaptive "
    "sampling is faster than uniform sampling, reaching most of the ideal on sunlit_shelter. "
    "On cornell_small the ideal is 1.10 and the 16-spp pilot's heavy-tailed estimates cannot "
    "find it: cross-validation keeps (nearly) uniform sampling, and the result ties with "
    "uniform sampling instead of losing to it. At a loose target the pilot alone may already "
    "meet it (cornell_large at 10%): that render *is* a uniform one.",
]


def section_time_limit(res: Results) -> list[str]:
    if not res.time_limits:
        return []
    out = [
        "## Time limit (issue 4, acceptance 3)",
        "",
        f"`cornell_box('large', {res.cfg.time_limit_resolution})`, "
        "`RenderSettings(time_limit=T, samples=2**20)`: no batch starts after T; the batches in "
        "flight (one per thread) finish. *Render s* is `film.stats['seconds']` (the loop), "
        "*wall s* the whole `render()` call including scene preparation; with "
        f"{res.cfg.threads} threads one batch takes about {res.cfg.threads}× the time between "
        "batches, the most the overshoot should be.",
        "",
    ]
    body = [
        [
            f"{t['limit']:g}",
            f"{t['seconds']:.2f}",
            f"{t['overshoot']:+.2f} ({t['overshoot'] / t['limit']:+.1%})",
            f"{t['wall']:.2f}",
            f"{t['passes']}",
            f"{t['pass_seconds']:.3f}",
            f"{t['spp']:.1f}",
        ]
        for t in res.time_limits
    ]
    head = ["limit s", "render s", "overshoot", "wall s", "batches", "s between batches"]
    head += ["spp reached"]
    return out + table(head, body) + [""]


def section_cycles(res: Results) -> list[str]:
    c = res.cycles
    if not c:
        return []
    out = [
        "## Ember and Cycles at equal time",
        "",
        "The same `.blend` (built by `examples/cornell_box.py`, the kernel's Cornell geometry and "
        "materials) rendered by both engines through `bpy.ops.render.render(write_still=True)` "
        "to linear 32-bit EXR, each timed over that call (scene sync, BVH and file write "
        "included, for both), in CPU seconds of the process (both engines render on in-process "
        "threads) and in wall seconds. Cycles: CPU device, "
        f"{res.cfg.threads} threads, clamping 0, denoising off, adaptive sampling off, light "
        "threshold 0, box filter 1 px, Standard view, all bounce limits = Ember's max_bounces "
        "(8); its default sampling pattern (a scrambled low-discrepancy sequence, so its error "
        "can fall faster than 1/√n). Each engine is measured against its own reference: "
        f"Cycles {c['reference_spp']} spp as {c['reference_parts']} independent renders "
        "(their spread gives the reference's variance), Ember the kernel reference above "
        "(same scene arrays).",
        "",
    ]
    body = []
    for scene, d in c["scenes"].items():
        body.append(
            [
                scene,
                f"{d['ref_mean_cycles']:.5f}",
                f"{d['ref_mean_ember']:.5f}",
                f"{d['ref_mean_ratio'] - 1:+.2%} ± {d['ref_mean_sigma']:.2%}",
                f"{d['pixels_within_4sigma']:.1%}",
            ]
        )
    out += ["**References agree?**", ""]
    out += table(
        [
            "scene",
            "Cycles mean",
            "Ember mean",
            "Ember / Cycles − 1 (± 1σ)",
            "pixels with \\|z\\| < 4",
        ],
        body,
    )
    for key, what in (("cpu_seconds", "CPU"), ("seconds", "wall")):
        out += [
            "",
            f"**relRMSE at equal {what} time** (each against its own reference), and "
            f"{what} seconds to reach a relRMSE:",
            "",
        ]
        budgets = c["budgets"][key]
        body = []
        for scene, d in c["scenes"].items():
            for engine in ("cycles", "ember"):
                xs = np.array(d[engine][key])
                ys = np.maximum(np.array(d[engine]["rel_mse"]), TINY)
                cells = [fmt(rel_rmse(v), ex) for v, ex in (value_at(xs, ys, b) for b in budgets)]
                ttl = [fmt(*cost_to(xs, ys, lv**2)) for lv in res.cfg.rmse_levels]
                body.append([scene, engine.capitalize()] + cells + ttl)
        head = ["scene", "engine"] + [f"relRMSE at {b:g} s" for b in budgets]
        head += [f"s to relRMSE {lv:g}" for lv in res.cfg.rmse_levels]
        out += table(head, body)
    out += ["", "![Ember and Cycles, relRMSE against CPU time](cycles_vs_ember.png)", ""]
    return out


def intro(res: Results) -> list[str]:
    cfg = res.cfg
    solid = (
        " Solid-angle light sampling only changes how NEE picks points on emitting triangles "
        "(Arvo 1995); sunlit_shelter is lit by a sun and the sky, so there those rows are the "
        "same estimators as their area-sampling twins."
        if "mis_default" in STRATEGIES
        else ""
    )
    return [
        "# Convergence: error against time and rays, per strategy",
        "",
        "Generated by",
        "",
        "```sh",
        cfg.command,
        "```",
        "",
        f"({res.seconds / 60:.1f} min, {cfg.threads} render threads, on a 2-core machine shared "
        f"with other jobs; kernel: commit {res.git}.) Time is the CPU time of each render call "
        "over all its threads (renders under 2 s: the fastest of 3 identical runs): on this "
        "machine wall time mostly measured the other jobs "
        "(`ladder.csv` keeps both); ray counts are exact. Error is the relative MSE against a "
        "high-sample reference, "
        "relMSE = mean(((x − r)² − var_r) / (r² + 10⁻²)) over pixels and channels (pbrt-v4 "
        "`imgtool` and Mitsuba's relative MSE; var_r, the reference's own noise, is subtracted "
        "since it would add to every strategy alike), relRMSE = √relMSE. References: "
        f"{LABELS[DEFAULT_STRATEGY]}, {cfg.reference_spp} spp, cached under "
        "`.cache/ember-bench/` by scene, resolution, spp, settings and a hash of `kernel/*.py`. "
        "Every render is independent, with its own seed, at "
        + ", ".join(map(str, cfg.spp))
        + " spp. Raw numbers: [ladder.csv](ladder.csv).",
        "",
        "Strategies: BSDF sampling only, NEE (light sampling) only, and MIS of the two (Veach "
        "1997, ch. 9) with the balance heuristic and the power heuristic at β = 1, 2, 3, all "
        "with the seed renderer's light sampling (uniform by area). MIS power β=1 *is* the "
        "balance heuristic (eq. 9.13 with β = 1 is eq. 9.12): the two rows are one estimator "
        "measured twice with different seeds, so their gap shows the measurement noise of the "
        "tables." + solid,
        "",
    ]


def report(res: Results, veach: str = "") -> str:
    """The README; `veach`: benchmarks/veach.py's section (veach.md), placed before the
    limitations when there is one."""
    lines = intro(res)
    lines += section_summary(res)
    lines += section_seed_finding(res)
    for scene in res.cfg.scenes:
        lines += section_scene(res, scene)
    lines += section_calibration(res)
    lines += section_adaptive(res)
    lines += section_time_limit(res)
    lines += section_cycles(res)
    if veach:
        lines += [*veach.rstrip().splitlines(), ""]
    lines += LIMITATIONS
    return "\n".join(lines).rstrip() + "\n"


LIMITATIONS = [
    "## What these numbers do not show",
    "",
    "- One render per strategy and spp: each relMSE carries its own noise (compare the "
    "balance and power β=1 rows; `ladder.csv` has each value's standard error from its spread "
    "over pixels). Estimators with heavy tails (NEE by area near the ceiling light, BSDF "
    "sampling of small lights or the sun) scatter most.",
    "- CPU time is not wall time: on an idle machine a render's wall time is about its CPU "
    "time / threads, less where numpy runs single-threaded between Embree calls. CPU time "
    "still shifts a little with the machine's load (caches, memory bandwidth); ray counts "
    "are exact, so prefer the equal-ray tables for comparing strategies.",
    "- Low resolutions (64 px) favour fixed per-render costs; times at 1–4 spp are mostly "
    "overhead.",
    "- Adaptive speed-ups at 64 px are small numbers from short renders (0.2–30 s): a few "
    "percent is within the spread of the repeats; the range over repeats is shown.",
    "- Cycles uses a scrambled low-discrepancy sampler, Ember independent random numbers: the "
    "Cycles comparison measures the engines as shipped, not the same estimator.",
    "",
]


# ---- plots ------------------------------------------------------------------------------------
def tonemap(img: np.ndarray) -> np.ndarray:
    """Clamp to [0, 1], then gamma 2.2: the seed's plain display transform."""
    return np.clip(img, 0.0, 1.0) ** (1 / 2.2)


def plot_curves(ax, res: Results, scene: str, x: str) -> None:
    """relRMSE against `x` on log-log axes, one line per strategy (β=1 dashed: it is balance)."""
    for s in strategies_of(res.rows, scene):
        xs, ys = curve(res.rows, scene, s, x)
        style = "--" if s == "mis_power1" else "-"
        ax.loglog(xs, np.sqrt(ys), style, marker="o", ms=3, color=COLOURS[s], label=LABELS[s])


def plot_scene(res: Results, scene: str, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), layout="constrained")
    for ax, x, label in ((axes[0], TIME, "CPU time (s)"), (axes[1], "rays", "rays cast")):
        plot_curves(ax, res, scene, x)
        ax.set_xlabel(label)
        ax.set_ylabel("relative RMSE")
        ax.grid(True, which="both", alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{scene}, {res.cfg.resolution}×{res.cfg.resolution}")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_overview(res: Results, path: Path) -> None:
    """relRMSE against time for every ladder scene side by side (the README's plot)."""
    names = list(res.cfg.scenes)
    fig, axes = plt.subplots(
        1, len(names), figsize=(4.6 * len(names), 4.6), squeeze=False, layout="constrained"
    )
    for ax, scene in zip(axes[0], names, strict=True):
        plot_curves(ax, res, scene, TIME)
        ax.set_title(scene)
        ax.set_xlabel("CPU time (s)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("relative RMSE")
    handles = axes[0][0].get_legend_handles_labels()
    fig.legend(*handles, loc="outside lower center", ncol=4, fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_images(res: Results, scene: str, path: Path) -> None:
    imgs = res.images[scene]
    fig, axes = plt.subplots(
        1, len(imgs) + 1, figsize=(3.2 * (len(imgs) + 1), 4.0), layout="constrained"
    )
    for ax, (s, (img, row)) in zip(axes, imgs.items(), strict=False):
        ax.imshow(tonemap(img), interpolation="nearest")
        ax.set_title(
            f"{SHORT.get(s, s)}\n{row.spp:g} spp, {rays_text(row.rays)} rays\n"
            f"relMSE {row.rel_mse:.3g}",
            fontsize=9,
        )
    axes[-1].imshow(tonemap(res.references[scene].mean), interpolation="nearest")
    axes[-1].set_title(f"reference\n{res.references[scene].spp} spp MIS", fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_adaptive(res: Results, scene: str, path: Path) -> None:
    """The reference next to the per-pixel image sample counts of the tightest target."""
    row = min((r for r in res.adaptive if r.scene == scene), key=lambda r: r.extra["target"])
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.8))
    axes[0].imshow(tonemap(res.references[scene].mean), interpolation="nearest")
    axes[0].set_title(f"{scene} (reference)", fontsize=9)
    im = axes[1].imshow(row.extra["counts"], interpolation="nearest", cmap="magma")
    axes[1].set_title(f"image samples per pixel, target {row.extra['target']:g}", fontsize=9)
    fig.colorbar(im, ax=axes[1], fraction=0.046)
    for ax in axes:
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_cycles(res: Results, path: Path) -> None:
    c = res.cycles
    names = list(c["scenes"])
    fig, axes = plt.subplots(1, len(names), figsize=(4.8 * len(names), 4), squeeze=False)
    for ax, scene in zip(axes[0], names, strict=True):
        for engine, colour in (("cycles", "tab:blue"), ("ember", "tab:red")):
            d = c["scenes"][scene][engine]
            rmse = np.sqrt(np.maximum(d["rel_mse"], TINY))
            ax.loglog(
                d["cpu_seconds"], rmse, marker="o", ms=3, color=colour, label=engine.capitalize()
            )
        ax.set_title(scene)
        ax.set_xlabel("CPU time of bpy.ops.render.render (s)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("relative RMSE (own reference)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(res: Results, out: Path) -> None:
    """The report and every plot into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    for scene in res.cfg.scenes:
        plot_scene(res, scene, out / f"error_vs_time_{scene}.png")
        if scene in res.images:
            plot_images(res, scene, out / f"images_{scene}.png")
    if res.cfg.scenes:
        plot_overview(res, out / "error_vs_time.png")
    for scene in dict.fromkeys(r.scene for r in res.adaptive):
        plot_adaptive(res, scene, out / f"adaptive_{scene}.png")
    if res.cycles:
        plot_cycles(res, out / "cycles_vs_ember.png")
    veach = out / "veach.md"
    (out / "README.md").write_text(report(res, veach.read_text() if veach.exists() else ""))
