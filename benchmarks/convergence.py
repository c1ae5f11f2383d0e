"""Convergence benchmark: relative RMSE against time and rays per strategy (issue 4).

    ./ember python benchmarks/convergence.py [--scenes cornell_large,cornell_small,...]
        [--resolution 64] [--out docs/convergence] [--quick] [--cycles]

For each scene and strategy (BSDF only, NEE only, MIS balance, MIS power beta = 1, 2, 3), renders
independent images (own seed each) at 1, 2, 4, ... spp and measures the relative MSE against a
high-sample MIS reference, relMSE = mean(((x - r)^2 - var_r) / (r^2 + 1e-2)) (pbrt-v4 imgtool and
Mitsuba's relative MSE; var_r, the reference's own noise, is subtracted because it adds to every
strategy alike), with the wall time and the rays cast (film.stats). The way pbrt-v4 reports
`--mse-reference-image` runs. Then adaptive sampling against uniform
sampling, the time limit's overshoot and, with --cycles, Blender's Cycles on the same .blend files.
Writes `README.md`, PNG plots and `ladder.csv` to --out; references are cached (with their
variance) under `.cache/ember-bench/`, keyed by scene, resolution, spp and the kernel's source hash.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import json
import pickle
import subprocess
import time
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from ember.kernel import Film, RenderSettings, Scene, render, scenes
from ember.kernel.film import FULL_LAYOUT, REL_EPS

REPO = Path(__file__).resolve().parent.parent
CACHE = REPO / ".cache" / "ember-bench"

SCENES: dict[str, Callable[[int], Scene]] = {
    "cornell_large": lambda res: scenes.cornell_box("large", res),
    "cornell_small": lambda res: scenes.cornell_box("small", res),
    "sunlit_shelter": lambda res: scenes.sunlit_shelter(res),
    # NEE/MIS need the sphere: in a cube the NEE estimator has infinite variance at the edges.
    "furnace": lambda res: scenes.furnace(0.8, 0.5, res, shape="sphere", subdivisions=3),
}

# The seed renderer picked light points uniformly by area; Ember may default to solid-angle
# sampling of large triangles (Arvo 1995) where RenderSettings has `light_sampling`. The seed's
# comparison uses the seed's light sampling; Ember's default is measured beside it.
HAS_LIGHT_SAMPLING = "light_sampling" in {f.name for f in fields(RenderSettings)}
AREA = {"light_sampling": "area"} if HAS_LIGHT_SAMPLING else {}
SOLID = {"light_sampling": "solid_angle"} if HAS_LIGHT_SAMPLING else {}

# label -> RenderSettings fields. Power with beta = 1 *is* the balance heuristic (Veach 1997,
# eq. 9.13 against 9.12): both rows are kept, rendered with different seeds, so their gap shows
# how much two independent measurements of one estimator differ.
STRATEGIES: dict[str, dict] = {
    "bsdf": {"strategy": "bsdf"},
    "nee": {"strategy": "nee", **AREA},
    "mis_balance": {"strategy": "mis", "heuristic": "balance", **AREA},
    "mis_power1": {"strategy": "mis", "heuristic": "power", "mis_power": 1.0, **AREA},
    "mis_power2": {"strategy": "mis", "heuristic": "power", "mis_power": 2.0, **AREA},
    "mis_power3": {"strategy": "mis", "heuristic": "power", "mis_power": 3.0, **AREA},
}
if HAS_LIGHT_SAMPLING:
    STRATEGIES["nee_solid_angle"] = {"strategy": "nee", **SOLID}
    STRATEGIES["mis_default"] = {"strategy": "mis", "heuristic": "power", "mis_power": 2.0, **SOLID}
# Ember's default settings: the references, and the uniform baseline of adaptive sampling.
DEFAULT_STRATEGY = "mis_default" if HAS_LIGHT_SAMPLING else "mis_power2"
SEED_TRIO = ("bsdf", "nee", "mis_power2")  # the seed's comparison, with the seed's light sampling


@dataclass(frozen=True)
class Config:
    scenes: tuple[str, ...] = ("cornell_large", "cornell_small", "sunlit_shelter")
    strategies: tuple[str, ...] = tuple(STRATEGIES)
    resolution: int = 64
    spp: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128, 256)
    reference_spp: int = 4096
    image_spp: int = 16  # MIS/NEE spp of the equal-ray-count images; BSDF gets the same rays
    rmse_levels: tuple[float, ...] = (0.2, 0.1, 0.05)
    calibration_spp: tuple[int, ...] = (4, 16, 64)
    adaptive_scenes: tuple[str, ...] = ("cornell_large", "cornell_small", "sunlit_shelter")
    adaptive_targets: tuple[float, ...] = (0.1, 0.05, 0.03)
    adaptive_cap: int = 4096
    adaptive_repeats: int = 3  # independent adaptive renders per target (seeds differ)
    baseline_spp: tuple[int, ...] = (512, 1024, 2048)  # more uniform renders for the targets
    time_limits: tuple[float, ...] = (10.0, 20.0)
    time_limit_resolution: int = 256
    cycles: bool = False
    cycles_scenes: tuple[str, ...] = ("cornell_large", "cornell_small")
    cycles_spp: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
    cycles_ember_spp: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128, 256)
    cycles_reference_spp: int = 4096
    cycles_reference_parts: int = 16  # independent renders whose spread gives the variance
    threads: int = 2
    cache: Path = CACHE
    command: str = "./ember python benchmarks/convergence.py"
    report_only: bool = False


QUICK = {
    "resolution": 32,
    "spp": (1, 4, 16, 64),
    "reference_spp": 1024,
    "image_spp": 8,
    "rmse_levels": (0.3, 0.1),
    "adaptive_targets": (0.1,),
    "adaptive_cap": 1024,
    "adaptive_repeats": 1,
    "baseline_spp": (),
    "time_limits": (2.0,),
    "time_limit_resolution": 64,
    "cycles_spp": (1, 4, 16, 64),
    "cycles_ember_spp": (1, 4, 16, 64),
    "cycles_reference_spp": 1024,
    "cycles_reference_parts": 8,
}


@dataclass
class Reference:
    mean: np.ndarray  # (H, W, 3)
    var: np.ndarray  # (H, W, 3) variance of the mean
    spp: int
    seconds: float
    cost: np.ndarray | None = None  # (H, W) rays per sample (Ember's references)

    def rel_var_per_sample(self) -> np.ndarray:
        """(H, W) per-sample relative variance, var * n / (r^2 + eps), averaged over channels."""
        return (self.var * self.spp / (self.mean**2 + REL_EPS)).mean(axis=2)

    def allocation_gain(self) -> float:
        """Ideal speed-up of n_i proportional to sqrt(v_i) over uniform sampling at equal relMSE:
        mean(v) / mean(sqrt(v))^2 (Lagrange optimum of mean(v_i / n_i) at fixed sum(n_i), the
        allocation kernel/render.py aims at)."""
        v = self.rel_var_per_sample()
        return float(v.mean() / np.sqrt(v).mean() ** 2)

    def allocation_gain_rays(self) -> float:
        """The same in rays: n_i proportional to sqrt(v_i / c_i) against uniform at equal
        sum(c_i n_i), mean(c) mean(v) / mean(sqrt(v c))^2 (c_i = rays per sample)."""
        if self.cost is None:
            return float("nan")
        v, c = self.rel_var_per_sample(), self.cost
        return float(c.mean() * v.mean() / np.sqrt(v * c).mean() ** 2)


@dataclass
class Row:
    """One render of the ladder (or of the adaptive runs)."""

    scene: str
    strategy: str
    spp: float
    seed: int
    seconds: float  # wall time of the render loop, film.stats["seconds"]
    cpu_seconds: float  # CPU time of the whole render() call, all threads: robust to load
    rays: int
    rel_mse: float
    rel_mse_se: float  # standard error of rel_mse from its spread over pixels
    rel_rmse: float
    rel_rmse_estimate: float
    extra: dict = field(default_factory=dict)


# ---- measurement ------------------------------------------------------------------------------
def relative_mse_terms(image: np.ndarray, ref: Reference) -> np.ndarray:
    """(H, W) per-pixel ((x - r)^2 - var_r) / (r^2 + eps), averaged over channels. Subtracting
    var_r makes each term unbiased for the pixel's squared error against the true image."""
    return (((image - ref.mean) ** 2 - ref.var) / (ref.mean**2 + REL_EPS)).mean(axis=2)


def relative_mse(image: np.ndarray, ref: Reference) -> float:
    return float(relative_mse_terms(image, ref).mean())


def rel_rmse(rel_mse: float) -> float:
    return float(np.sqrt(max(rel_mse, 0.0)))


@functools.cache
def code_version() -> str:
    """Hash of the kernel's sources and data (the GGX tables): a cached reference is reused
    only for the same kernel. Taken once per process, when the kernel was imported: the files
    may change under a run."""
    h = hashlib.sha256()
    kernel = REPO / "kernel"
    for path in sorted([*kernel.glob("*.py"), *kernel.glob("*.npz")]):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def seed_for(*parts) -> int:
    """A fixed seed per (scene, strategy, spp, ...): every render is independent of the others."""
    return zlib.crc32("/".join(map(str, parts)).encode()) & 0x7FFFFFFF


def settings_for(strategy: str, spp: int, seed: int, cfg: Config, **kw) -> RenderSettings:
    return RenderSettings(samples=spp, seed=seed, threads=cfg.threads, **STRATEGIES[strategy], **kw)


def reference(name: str, cfg: Config, log: Callable[[str], None] = print) -> Reference:
    """The high-sample MIS reference of scene `name`, from the cache or rendered once."""
    key = f"{name}_{cfg.resolution}px_{cfg.reference_spp}spp_{DEFAULT_STRATEGY}_{code_version()}"
    path = cfg.cache / f"{key}.npz"
    if path.exists():
        with np.load(path) as z:
            return Reference(z["mean"], z["var"], int(z["spp"]), float(z["seconds"]), z["cost"])
    log(f"reference {key}: rendering {cfg.reference_spp} spp ...")
    settings = settings_for(DEFAULT_STRATEGY, cfg.reference_spp, seed_for(name, "ref"), cfg)
    film = render(SCENES[name](cfg.resolution), settings, layout=FULL_LAYOUT)
    cost = (film.cost_sum / np.maximum(film.count, 1)).reshape(film.height, film.width)
    ref = Reference(film.mean(), film.variance(), cfg.reference_spp, film.stats["seconds"], cost)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        tmp, mean=ref.mean, var=ref.var, spp=ref.spp, seconds=ref.seconds, cost=ref.cost
    )
    tmp.replace(path)  # atomic: an interrupted run never leaves a truncated cache entry
    log(f"reference {key}: {ref.seconds:.1f} s")
    return ref


# Renders shorter than this are timed TIMING_RUNS times and the fastest kept: the work is
# deterministic (same seed, same film), so the spread is the machine's, and the minimum is the
# least disturbed measurement (as timeit reports). Single timings of 0.2 s renders scattered by
# 10-15%, as much as the adaptive speed-ups they were compared for.
TIMING_REPEAT_BELOW = 2.0
TIMING_RUNS = 3


def timed_render(scene: Scene, settings: RenderSettings) -> tuple[Film, float]:
    """render(), and the CPU seconds it took (every thread of this process). On a machine
    shared with other jobs, wall time measures their load too; CPU time mostly does not."""
    cpu0 = time.process_time()
    film = render(scene, settings)
    cpu = time.process_time() - cpu0
    if cpu < TIMING_REPEAT_BELOW:
        for _ in range(TIMING_RUNS - 1):
            cpu0 = time.process_time()
            render(scene, settings)
            cpu = min(cpu, time.process_time() - cpu0)
    return film, cpu


def measure(
    scene: str, strategy: str, film: Film, cpu: float, ref: Reference, seed: int, spp: float
) -> Row:
    terms = relative_mse_terms(film.mean(), ref)
    mse = float(terms.mean())
    st = film.stats
    return Row(
        scene,
        strategy,
        spp,
        seed,
        st["seconds"],
        cpu,
        int(st["rays_total"]),
        mse,
        float(terms.std(ddof=1) / np.sqrt(terms.size)),  # pixels are independent renders
        rel_rmse(mse),
        float(st["rel_rmse_estimate"]),
    )


def ladder(name: str, ref: Reference, cfg: Config, log: Callable[[str], None] = print) -> list[Row]:
    """Every strategy at every spp level, each an independent render with its own seed."""
    scene = SCENES[name](cfg.resolution)
    rows = []
    for strategy in cfg.strategies:
        for spp in cfg.spp:
            seed = seed_for(name, strategy, spp)
            film, cpu = timed_render(scene, settings_for(strategy, spp, seed, cfg))
            rows.append(measure(name, strategy, film, cpu, ref, seed, spp))
        r = rows[-1]
        log(
            f"  {name} {strategy}: {r.spp} spp relRMSE {r.rel_rmse:.4f}, {r.seconds:.2f} s wall, "
            f"{r.cpu_seconds:.2f} s CPU"
        )
    return rows


def rays_per_spp(rows: list[Row], scene: str, strategy: str) -> float:
    """Rays per sample per pixel from the strategy's largest render (the most rays averaged)."""
    last = max(
        (r for r in rows if r.scene == scene and r.strategy == strategy), key=lambda r: r.spp
    )
    return last.rays / last.spp


def equal_ray_images(
    name: str, ref: Reference, rows: list[Row], cfg: Config
) -> dict[str, tuple[np.ndarray, Row]]:
    """BSDF, NEE and MIS (power 2) images with the same number of rays, as in the seed's figures,
    and Ember's default: MIS at cfg.image_spp, the others at the spp that casts as many rays
    (BSDF sampling casts no shadow rays)."""
    scene = SCENES[name](cfg.resolution)
    budget = rays_per_spp(rows, name, "mis_power2") * cfg.image_spp
    out = {}
    for strategy in [
        s for s in dict.fromkeys(SEED_TRIO + (DEFAULT_STRATEGY,)) if s in cfg.strategies
    ]:
        spp = max(1, round(budget / rays_per_spp(rows, name, strategy)))
        seed = seed_for(name, strategy, spp, "image")
        film, cpu = timed_render(scene, settings_for(strategy, spp, seed, cfg))
        out[strategy] = (film.mean(), measure(name, strategy, film, cpu, ref, seed, spp))
    return out


def adaptive_runs(name: str, ref: Reference, cfg: Config, log=print) -> list[Row]:
    """Renders to each noise target with adaptive sampling (samples = cfg.adaptive_cap at most)."""
    scene = SCENES[name](cfg.resolution)
    rows = []
    for target in cfg.adaptive_targets:
        for repeat in range(cfg.adaptive_repeats):
            seed = seed_for(name, "adaptive", target, *([repeat] if repeat else []))
            st = settings_for(DEFAULT_STRATEGY, cfg.adaptive_cap, seed, cfg, noise_target=target)
            film, cpu = timed_render(scene, st)
            counts = film.sample_counts()
            row = measure(name, "adaptive", film, cpu, ref, seed, film.stats["samples_per_pixel"])
            s = film.stats
            # A uniform render of the same mean spp, timed right after: its CPU time per ray
            # prices the uniform rays in the report, so the machine's drift between the
            # ladder and these runs (10-40% on this shared machine) cancels.
            spp = max(1, round(s["samples_per_pixel"]))
            base_seed = seed_for(name, "adaptive-baseline", target, repeat)
            base, base_cpu = timed_render(
                scene, settings_for(DEFAULT_STRATEGY, spp, base_seed, cfg)
            )
            row.extra = {
                "target": target,
                "repeat": repeat,
                "image_spp_min": float(counts.min()),
                "image_spp_max": float(counts.max()),
                "rounds": s.get("adaptive_rounds", 0),
                # Absent when the pilot alone met the target: no allocation was made.
                "shrinkage": s.get("adaptive_shrinkage", float("nan")),
                "predicted_gain": s.get("adaptive_predicted_gain", float("nan")),
                "counts": counts,  # (H, W) image samples per pixel, for the report's map
                "uniform_cpu_per_ray": base_cpu / base.stats["rays_total"],
            }
            rows.append(row)
            log(
                f"  {name} adaptive target {target} #{repeat}: relRMSE {row.rel_rmse:.4f}, "
                f"{row.seconds:.2f} s wall, {row.cpu_seconds:.2f} s CPU, "
                f"shrinkage {row.extra['shrinkage']:g}"
            )
    return rows


def time_limit_runs(cfg: Config, log=print) -> list[dict]:
    """Overshoot of the time limit on the large-light Cornell box (issue 4, acceptance 3)."""
    scene = scenes.cornell_box("large", cfg.time_limit_resolution)
    out = []
    for limit in cfg.time_limits:
        settings = RenderSettings(samples=1 << 20, time_limit=limit, threads=cfg.threads, seed=5)
        t0 = time.perf_counter()
        film = render(scene, settings)
        wall = time.perf_counter() - t0
        st = film.stats
        out.append(
            {
                "limit": limit,
                "seconds": st["seconds"],
                "wall": wall,
                "overshoot": st["seconds"] - limit,
                "passes": st["passes"],
                "pass_seconds": st["seconds"] / max(st["passes"], 1),
                "spp": st["samples_per_pixel"],
                "batch_size": settings.batch_size,
            }
        )
        log(f"  time limit {limit} s: stopped at {st['seconds']:.2f} s ({wall:.2f} s wall)")
    return out


# ---- the whole run ----------------------------------------------------------------------------
@dataclass
class Results:
    cfg: Config
    references: dict[str, Reference] = field(default_factory=dict)
    rows: list[Row] = field(default_factory=list)
    images: dict[str, dict] = field(default_factory=dict)
    adaptive: list[Row] = field(default_factory=list)
    time_limits: list[dict] = field(default_factory=list)
    cycles: dict | None = None
    seconds: float = 0.0
    git: str = ""


def git_state() -> str:
    """HEAD, and whether kernel/ differs from it: the report says which kernel it measured."""

    def git(*args: str) -> str:
        try:
            return subprocess.run(
                ["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--", "kernel")
    return f"{head}" + (" with uncommitted kernel changes" if dirty else "")


def run(cfg: Config, log: Callable[[str], None] = print) -> Results:
    t0 = time.perf_counter()
    res = Results(cfg, git=git_state())
    code_version()  # fix the kernel hash now, for every reference of this run
    for name in dict.fromkeys(cfg.scenes + cfg.adaptive_scenes):
        res.references[name] = reference(name, cfg, log)
    for name in cfg.scenes:
        res.rows += ladder(name, res.references[name], cfg, log)
        if "mis_power2" in cfg.strategies and len(set(SEED_TRIO) & set(cfg.strategies)) >= 2:
            res.images[name] = equal_ray_images(name, res.references[name], res.rows, cfg)
    for name in cfg.adaptive_scenes:
        # The uniform baseline: Ember's default settings, up to the spp the targets need.
        have = {r.spp for r in res.rows if r.scene == name and r.strategy == DEFAULT_STRATEGY}
        spp = tuple(n for n in cfg.spp + cfg.baseline_spp if n not in have)
        base = replace(cfg, strategies=(DEFAULT_STRATEGY,), spp=spp)
        res.rows += ladder(name, res.references[name], base, log) if spp else []
        res.adaptive += adaptive_runs(name, res.references[name], cfg, log)
    res.time_limits = time_limit_runs(cfg, log)
    if cfg.cycles:
        from ember.benchmarks import cycles_compare  # imports bpy: only in this mode

        res.cycles = cycles_compare.run(cfg, log)
    res.seconds = time.perf_counter() - t0
    return res


def write_csv(res: Results, path: Path) -> None:
    rows = res.rows + res.adaptive
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([k for k in asdict(rows[0]) if k != "extra"] + ["target"])
        for r in rows:
            d = asdict(r)
            w.writerow([d[k] for k in d if k != "extra"] + [r.extra.get("target", "")])


def parse_args(argv: list[str] | None = None) -> tuple[Config, Path]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(Config.scenes), help="comma-separated")
    ap.add_argument("--resolution", type=int, default=None)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "convergence")
    ap.add_argument("--quick", action="store_true", help="small and fast, for a smoke run")
    ap.add_argument("--cycles", action="store_true", help="also run Cycles (needs bpy)")
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite the report and plots from the last run's measurements (no rendering)",
    )
    args = ap.parse_args(argv)
    names = tuple(s for s in args.scenes.split(",") if s)
    unknown = set(names) - set(SCENES)
    if unknown:
        ap.error(f"unknown scenes {sorted(unknown)}; known: {sorted(SCENES)}")
    cfg = Config(**QUICK) if args.quick else Config()
    adaptive = tuple(s for s in cfg.adaptive_scenes if s in names)
    cycles_scenes = tuple(s for s in cfg.cycles_scenes if s in names)
    cfg = replace(
        cfg, scenes=names, adaptive_scenes=adaptive, cycles=args.cycles, cycles_scenes=cycles_scenes
    )
    if args.resolution:
        cfg = replace(cfg, resolution=args.resolution)
    cmd = ["./ember python benchmarks/convergence.py"]
    if args.scenes != ",".join(Config.scenes):
        cmd.append(f"--scenes {args.scenes}")
    cmd += (
        [f"--resolution {cfg.resolution}"] + ["--quick"] * args.quick + ["--cycles"] * args.cycles
    )
    if args.out.resolve() != (REPO / "docs" / "convergence").resolve():
        cmd.append(f"--out {args.out}")
    return replace(cfg, command=" ".join(cmd), report_only=args.report_only), args.out


def last_run(cfg: Config, out: Path) -> Path:
    """Where the measurements of the last complete run into `out` are kept (in the cache)."""
    tag = hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:10]
    return cfg.cache / f"last_run_{tag}.pkl"


def main(argv: list[str] | None = None) -> int:
    from ember.benchmarks import convergence_report  # matplotlib: only when writing the report

    cfg, out = parse_args(argv)
    if cfg.report_only:
        with last_run(cfg, out).open("rb") as f:
            res = pickle.load(f)  # our own file, written below
    else:
        res = run(cfg)
        cfg.cache.mkdir(parents=True, exist_ok=True)
        with last_run(cfg, out).open("wb") as f:
            pickle.dump(res, f)
    out.mkdir(parents=True, exist_ok=True)
    cfg = res.cfg
    convergence_report.write(res, out)
    write_csv(res, out / "ladder.csv")
    (out / "config.json").write_text(json.dumps(asdict(cfg), default=str, indent=1) + "\n")
    print(f"wrote {out / 'README.md'} ({res.seconds:.0f} s)")
    return 0


if __name__ == "__main__":
    # Run the package's copy of this module, the one convergence_report and the tests import.
    from ember.benchmarks.convergence import main as package_main

    raise SystemExit(package_main())
