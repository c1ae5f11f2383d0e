"""Veach's four plates: BSDF sampling, light sampling (NEE) and MIS side by side at equal time,
plate by plate (Veach 1997, section 9.3.4, figure 9.2).

    ./ember python benchmarks/veach.py [--resolution 192x128] [--reference-spp 16384]
        [--spp 4,16,64,256] [--out docs/convergence]
    ./ember python benchmarks/veach.py --quick --out out/veach   # a smoke run

Each strategy renders a ladder of sample counts; every render's CPU time and relative MSE
against a high-sample MIS reference (cached in .cache/ember-bench/) are measured per plate
(the pixels whose camera ray meets it). relMSE x time is constant for an unbiased estimator
past a few samples, so (relMSE x time) at the largest render of the ladder gives each
strategy's error at any equal time budget; the ratio MIS / best single strategy is the figure
to watch (Ember's target: at most 1.5 on every plate). Writes veach.json, veach.png (the images at
equal time) and a Markdown section, veach.md, which docs/convergence/README.md includes.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ember.benchmarks.convergence import code_version, seed_for, timed_render
from ember.kernel import RenderSettings, render, scenes
from ember.kernel.film import FULL_LAYOUT
from ember.kernel.prepare import PreparedScene

REPO = Path(__file__).resolve().parent.parent
CACHE = REPO / ".cache" / "ember-bench"
STRATEGIES = ("bsdf", "nee", "mis")
MIN_SPP = 16  # below, a render's time is mostly overhead
REL_EPS = 1e-2  # as convergence.py: relMSE = mean(((x - r)^2 - var_r) / (r^2 + eps))


@dataclass(frozen=True)
class Config:
    resolution: tuple[int, int] = (192, 128)
    spp: tuple[int, ...] = (4, 16, 64, 256)
    reference_spp: int = 16384
    image_seconds: float = 0.0  # the equal-time images' budget (0: MIS at 64 spp's time)
    threads: int = 2
    out: Path = REPO / "docs" / "convergence"


QUICK = Config(resolution=(48, 32), spp=(4, 16, 64), reference_spp=2048)


def plate_masks(scene) -> np.ndarray:
    """(H, W) index of the plate each pixel's centre sees (-1: none), by tracing the camera's
    rays through the pixel centres."""
    ps = PreparedScene(scene, RenderSettings())
    h, w = scene.camera.film_shape
    pixel = np.arange(h * w)
    o, d, tmax = ps.camera_rays(pixel, np.full((2, h * w), 0.5, np.float32), None)
    prim, _, _, _ = ps.accel.intersect(o, d, tmax)
    plate = np.where(prim >= 0, ps.material[np.maximum(prim, 0)], -1)
    return plate.reshape(h, w)


def rel_mse_per_plate(image, ref_mean, ref_var, masks) -> list[float]:
    terms = (((image - ref_mean) ** 2 - ref_var) / (ref_mean**2 + REL_EPS)).mean(axis=2)
    return [float(terms[masks == k].mean()) for k in range(4)]


def reference(scene, cfg: Config, log=print):
    res = f"{cfg.resolution[0]}x{cfg.resolution[1]}"
    key = f"veach_{res}_{cfg.reference_spp}spp_{code_version()}"
    path = CACHE / f"{key}.npz"
    if path.exists():
        with np.load(path) as z:
            return z["mean"], z["var"]
    log(f"reference {key}: rendering ...")
    film = render(scene, RenderSettings(samples=cfg.reference_spp, seed=977, threads=cfg.threads),
                  layout=FULL_LAYOUT)  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, mean=film.mean(), var=film.variance())
    return film.mean(), film.variance()


def ladder(scene, cfg: Config, ref, masks, log=print) -> dict:
    """strategy -> rows (spp, CPU seconds, rays, relMSE per plate)."""
    out = {}
    for strategy in STRATEGIES:
        rows = []
        for spp in cfg.spp:
            seed = seed_for("veach", strategy, spp)
            st = RenderSettings(samples=spp, strategy=strategy, seed=seed, threads=cfg.threads)
            film, cpu = timed_render(scene, st)  # the fastest of 3 runs when under 2 s
            mse = rel_mse_per_plate(film.mean(), *ref, masks)
            rows.append({"spp": spp, "cpu_seconds": cpu, "rays": int(film.stats["rays_total"]),
                         "rel_mse": mse})  # fmt: skip
        log(f"  {strategy}: {rows[-1]['spp']} spp, {rows[-1]['cpu_seconds']:.1f} s CPU, "
            f"relMSE per plate {np.round(rows[-1]['rel_mse'], 5).tolist()}")  # fmt: skip
        out[strategy] = rows
    return out


def efficiency(rows: dict) -> dict:
    """Per strategy and plate, relMSE x CPU seconds (and x rays): constant for an unbiased
    estimator, so the median over the ladder's renders of MIN_SPP samples or more (robust to
    one render's firefly or a lucky miss, which heavy-tailed strategies have at any count), and
    per plate MIS over the best single strategy."""
    out = {}
    for cost, name in (("cpu_seconds", "seconds"), ("rays", "rays")):
        work = {
            s: [float(np.median([r["rel_mse"][k] * r[cost] for r in rs if r["spp"] >= MIN_SPP]))
                for k in range(4)]
            for s, rs in rows.items()
        }  # fmt: skip
        ratio = [work["mis"][k] / min(work["bsdf"][k], work["nee"][k]) for k in range(4)]
        out[f"rel_mse_x_{name}"] = work
        out["mis_over_best" + ("" if name == "seconds" else "_rays")] = ratio
    return out


def equal_time_images(scene, rows: dict, cfg: Config) -> dict:
    """Each strategy at the samples that take as long as MIS at 64 spp (from the ladder's
    CPU time per sample): the images the report shows."""
    per_spp = {s: r[-1]["cpu_seconds"] / r[-1]["spp"] for s, r in rows.items()}
    budget = cfg.image_seconds or per_spp["mis"] * 64
    images = {}
    for s in STRATEGIES:
        spp = max(1, round(budget / per_spp[s]))
        seed = seed_for("veach image", s, spp)
        st = RenderSettings(samples=spp, strategy=s, seed=seed, threads=cfg.threads)
        film = render(scene, st)
        images[s] = (film.mean(), spp)
    return images


def save_images(images: dict, ref_mean, path: Path) -> None:
    """BSDF | NEE | MIS | reference, tone-mapped x / (1 + x) and gamma 2.2, pixels enlarged
    to at least 3x3 so that small renders stay legible."""
    from PIL import Image

    tiles = [images[s][0] for s in STRATEGIES] + [ref_mean]
    strip = np.concatenate([np.clip(t / (1 + t), 0, 1) ** (1 / 2.2) for t in tiles], axis=1)
    k = max(1, -(-192 // strip.shape[0]))
    strip = np.repeat(np.repeat(strip, k, axis=0), k, axis=1)
    Image.fromarray((strip * 255).astype(np.uint8)).save(path)


def markdown(result: dict) -> str:
    eff, rows = result["efficiency"], result["ladder"]
    names = [f"{r} ({c})" for r, c in zip(scenes.VEACH_ROUGHNESS, ("far", "2nd", "3rd", "near"),
                                          strict=True)]  # fmt: skip
    lines = [
        "## Veach's four plates (glossy MIS)",
        "",
        f"`{result['command']}`, {result['resolution'][0]}x{result['resolution'][1]}, "
        f"reference {result['reference_spp']} spp MIS; relMSE per plate (the pixels whose "
        "camera ray meets it) x CPU seconds of the render, the median over renders of "
        f"{', '.join(str(r['spp']) for r in rows['mis'] if r['spp'] >= MIN_SPP)} spp. "
        "relMSE x time is the work to reach any error: lower is better; the last rows are MIS "
        "over the better single strategy, at equal CPU time and at equal rays (the target is "
        "at most 1.5 on every plate). Raw numbers: [veach.json](veach.json).",
        "",
        "| strategy | " + " | ".join(f"plate {n}" for n in names) + " |",
        "| --- | " + " | ".join("---" for _ in names) + " |",
    ]
    for s in STRATEGIES:
        cells = [f"{v:.3g}" for v in eff["rel_mse_x_seconds"][s]]
        lines.append(f"| {s.upper()} relMSE x s | " + " | ".join(cells) + " |")
    lines.append("| MIS / best | " + " | ".join(f"{v:.2f}" for v in eff["mis_over_best"]) + " |")
    lines.append(
        "| MIS / best, at equal rays | "
        + " | ".join(f"{v:.2f}" for v in eff["mis_over_best_rays"])
        + " |"
    )
    better = [
        "BSDF" if b < n else "NEE"
        for b, n in zip(eff["rel_mse_x_seconds"]["bsdf"], eff["rel_mse_x_seconds"]["nee"],
                        strict=True)
    ]  # fmt: skip
    met = all(v <= 1.5 for v in eff["mis_over_best"])
    spp = {s: result["images_spp"][s] for s in STRATEGIES}
    lines += [
        "",
        "At equal CPU time (BSDF, NEE, MIS, reference): "
        + ", ".join(f"{s.upper()} {spp[s]} spp" for s in STRATEGIES)
        + ".",
        "",
        "![Veach's plates: BSDF, NEE, MIS at equal time, reference](veach.png)",
        "",
        "The better single strategy per plate, far to near: " + ", ".join(better) + ". "
        "Within a plate, BSDF sampling does best on the large lights' reflections and NEE on "
        "the small ones' (Veach's figure 9.2); MIS is "
        + (
            "within 1.5x of the better one on every plate."
            if met
            else "**not** within 1.5x of the better one on every plate."
        ),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", default="192x128")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--reference-spp", type=int, default=None)
    ap.add_argument("--spp", default=None, help="the ladder, e.g. 4,16,64,256")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    cfg = (
        QUICK
        if args.quick
        else Config(resolution=tuple(int(v) for v in args.resolution.split("x")))
    )
    changes = {"out": args.out, "reference_spp": args.reference_spp}
    if args.spp is not None:
        changes["spp"] = tuple(int(v) for v in args.spp.split(","))
    cfg = Config(**{**cfg.__dict__, **{k: v for k, v in changes.items() if v is not None}})
    scene = scenes.veach_plates(cfg.resolution)
    masks = plate_masks(scene)
    ref = reference(scene, cfg)
    rows = ladder(scene, cfg, ref, masks)
    eff = efficiency(rows)
    print("MIS / best single strategy per plate:", np.round(eff["mis_over_best"], 3).tolist())
    images = equal_time_images(scene, rows, cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    save_images(images, ref[0], cfg.out / "veach.png")
    result = {
        "command": "./ember python benchmarks/veach.py " + " ".join(sys.argv[1:]),
        "resolution": list(cfg.resolution), "reference_spp": cfg.reference_spp,
        "ladder": rows, "efficiency": eff, "images_spp": {s: v[1] for s, v in images.items()},
    }  # fmt: skip
    (cfg.out / "veach.json").write_text(json.dumps(result, indent=1))
    (cfg.out / "veach.md").write_text(markdown(result))
    print(f"wrote {cfg.out / 'veach.md'}")


if __name__ == "__main__":
    main()
