"""Ember beside Cycles on the same .blend files, in one run: time to equal error and kernel speed.

    ./ember python benchmarks/vs_cycles.py [--resolution 256] [--spp 64] [--threads 2]
        [--scenes cornell_large,cornell_small,emissive_room] [--out docs/vs_cycles] [--quick]

Each scene is a kernel procedural scene (kernel/scenes.py) saved as a .blend by
examples/cornell_box.build_kernel_scene, so both engines render exactly the same geometry,
materials (Diffuse BSDF and Emission) and camera. Both render through bpy.ops.render.render to
32-bit linear EXR, timed as the wall time of that call (scene sync, BVH build and writing
included for both), after one untimed warm-up render each, in turns (so a load on the machine
falls on both alike). Settings are unbiased and equal:
Cycles on the CPU with adaptive sampling, denoising, clamping and the light threshold off, box
filter 1 px, every bounce limit = --bounces, light tree on and off (the better one is compared);
Ember with its defaults (MIS, Sobol, Russian roulette). Threads: --threads for both.

Error: relMSE = mean(((x - r)^2 - var_r) / (r^2 + 1e-2)) against one converged Cycles reference
(--reference-spp samples in --reference-parts independent renders, whose spread gives var_r),
so a bias of either engine counts as error. time x relMSE is constant for an unbiased renderer,
so (t relMSE)_Ember / (t relMSE)_Cycles is the ratio of their times to any equal error.

Kernel speed: Ember kernel renders of each scene (--kernel-spp, by default the timed renders'
sample count; the film keeps what the timed F12 renders' view layer asks for) record every ray
query; the same queries replayed through raw Embree on the same threads give the ray-casting
share of the kernel's time. The two run in turns, --kernel-repeats rounds; the share is given
from the fastest of each and as the median of the rounds' ratios.

The report (README.md and results.json) goes to --out; references are cached under
.cache/ember-bench/ keyed by scene, resolution, settings and the bpy version.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import bpy
import numpy as np

from ember.benchmarks.convergence import CACHE, REPO, Reference, relative_mse
from ember.benchmarks.cycles_compare import configure_cycles, configure_ember, render_exr
from ember.benchmarks.threads import BOUNCES as CORES_BOUNCES
from ember.benchmarks.threads import SCENES, gil_share, scaling_model, throughput
from ember.engine.result import film_layout
from ember.examples import cornell_box
from ember.kernel import Renderer, RenderSettings
from ember.kernel.film import FilmLayout
from ember.kernel.settings import every_bounce_limit
from ember.kernel.workers import TOGETHER

TITLES = {
    "cornell_large": "Cornell box, ceiling-sized light",
    "cornell_small": "Cornell box, four small cube lights",
    "emissive_room": "closed emissive room with a diffuse sphere",
}


def save_blend(name: str, res: int, path: Path) -> Path:
    cornell_box.build_kernel_scene(SCENES[name](res))
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return path


def open_blend(path: Path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene


def reference_key(name: str, resolution: int, spp: int, parts: int, bounces: int) -> str:
    """The cache name of a scene's Cycles reference (bpy's version in it)."""
    return (
        f"vs_cycles_{name}_{resolution}px_{spp}spp_{parts}parts_"
        f"{bounces}bounces_bpy{bpy.app.version_string.replace(' ', '')}"
    )


def cached_reference(path: Path) -> Reference:
    with np.load(path) as z:
        return Reference(z["mean"], z["var"], int(z["spp"]), float(z["seconds"]))


def cycles_reference(name: str, blend: Path, args, work: Path) -> Reference:
    """args.reference_spp samples in args.reference_parts renders: mean and variance of the mean."""
    parts = args.reference_parts
    spp = args.reference_spp // parts
    key = reference_key(name, args.resolution, spp * parts, parts, args.bounces)
    path = CACHE / f"{key}.npz"
    if path.exists():
        return cached_reference(path)
    print(f"  reference {key}: rendering {parts} x {spp} spp ...", flush=True)
    images, seconds = [], 0.0
    for k in range(parts):
        scene = open_blend(blend)
        configure_cycles(scene, spp, 1000 + k, args.threads, args.bounces, light_tree=True)
        img, dt, _ = render_exr(scene, work / f"ref_{name}_{k}")
        images.append(img)
        seconds += dt
    stack = np.stack(images)
    ref = Reference(stack.mean(0), stack.var(0, ddof=1) / parts, spp * parts, seconds)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, mean=ref.mean, var=ref.var, spp=ref.spp, seconds=ref.seconds)
    print(f"  reference {key}: {seconds:.1f} s", flush=True)
    return ref


# The renderers compared: (name, engine, configure's keywords).
CONTENDERS = (
    ("cycles_tree", "cycles", {"light_tree": True}),
    ("cycles_no_tree", "cycles", {"light_tree": False}),
    ("ember", "ember", {}),
)


def timed_renders(blend: Path, args, work: Path, ref: Reference) -> dict:
    """Per contender: a warm-up, then args.repeats timed renders at args.spp (seeds differ),
    taken in turns (Cycles, Cycles, Ember, Cycles, ...) so that a load on the shared machine
    falls on all of them alike; the mean relMSE and the fastest time of each (the least
    disturbed)."""
    for name, engine, kw in CONTENDERS:
        scene = open_blend(blend)
        configure(engine)(scene, 1, 0, args.threads, args.bounces, **kw)
        render_exr(scene, work / f"warmup_{name}")
    runs: dict[str, list] = {name: [] for name, _, _ in CONTENDERS}
    for k in range(args.repeats):
        for name, engine, kw in CONTENDERS:
            scene = open_blend(blend)
            configure(engine)(scene, args.spp, 17 + k, args.threads, args.bounces, **kw)
            img, seconds, cpu = render_exr(scene, work / f"{name}_{k}")
            runs[name].append((seconds, cpu, relative_mse(img, ref)))
    return {name: summary(r) for name, r in runs.items()}


def configure(engine: str):
    return configure_cycles if engine == "cycles" else configure_ember


def summary(runs: list) -> dict:
    seconds, cpu, rel = (np.array(x) for x in zip(*runs, strict=True))
    return {
        "seconds": float(seconds.min()),
        "seconds_all": seconds.tolist(),
        "cpu_seconds": float(cpu.min()),
        "rel_mse": float(rel.mean()),
        "rel_rmse": float(np.sqrt(max(rel.mean(), 0.0))),
        "work": float(seconds.min() * rel.mean()),
    }


def median_ratio(a: list, b: list) -> float:
    """The median over rounds of a[k] / b[k], two timings taken in the same round: a load
    burst on the shared machine slows both, so it hardly moves this, where the fastest of each
    can pair one's lucky round with the other's slow ones."""
    return float(np.median(np.array(a) / np.array(b)))


def paired_ratio(ember: dict, cycles: dict) -> float:
    """Time to equal error from the renders taken in turns: the median over rounds of Ember's
    time over Cycles' (median_ratio), times the ratio of their mean relMSEs."""
    rounds = median_ratio(ember["seconds_all"], cycles["seconds_all"])
    return rounds * ember["rel_mse"] / cycles["rel_mse"]


def kernel_speed(name: str, args, layout: FilmLayout) -> dict:
    """The kernel's rays/s and raw Embree's on the same recorded rays, args.threads each, in
    turns (a kernel render, then the replay), args.kernel_repeats rounds: the fastest of each,
    and the median over rounds of their ratio (the machine is shared: a load burst slows both
    of a round, and a render's time moves by 20% between runs)."""
    scene = SCENES[name](args.resolution)
    # Every bounce limit, as the F12 renders are configured (cycles_compare.configure_ember).
    settings = RenderSettings(samples=args.kernel_spp, threads=args.threads,
                              **every_bounce_limit(args.bounces))  # fmt: skip
    # Recording needs the queries in this process: threads (the rays are the same either way),
    # in batches of the wavefronts the workers trace (TOGETHER batches at a time): the same
    # queries, grouped as the kernel render sends them to Embree.
    wavefront = settings.batch_size * TOGETHER
    recorded = Renderer(scene, replace(settings, workers="threads", batch_size=wavefront),
                        layout=layout)  # fmt: skip
    records: list = []
    recorded.prepared.accel.recorder = records
    for _ in recorded.passes():
        pass
    accel = recorded.prepared.accel
    n_rays = sum(r[1].shape[0] for r in records)
    stats, raw = [], []
    for _ in range(args.kernel_repeats):
        timed = Renderer(scene, settings, layout=layout)
        for _ in timed.passes():
            pass
        stats.append(timed.film.stats)
        t0 = time.perf_counter()
        with ThreadPoolExecutor(args.threads) as pool:
            list(pool.map(lambda r: accel.replay(*r), records))
        raw.append(time.perf_counter() - t0)
    st = min(stats, key=lambda s: s["seconds"])
    kernel_all = [s["seconds"] for s in stats]
    return {
        "kernel_seconds": st["seconds"],
        "kernel_seconds_all": kernel_all,
        "embree_seconds_all": raw,
        "samples_per_second": st["samples_per_second"],
        "rays_per_second": st["rays_per_second"],
        "rays_per_sample": st["rays_total"] / st["samples"],
        "embree_rays_per_second": n_rays / min(raw),
        "embree_share": min(raw) / st["seconds"],
        "embree_share_paired": median_ratio(raw, kernel_all),
    }


def f12_layout(blend: Path) -> FilmLayout:
    """The film an F12 render of `blend` keeps (its view layer's passes), as the engine asks."""
    scene = open_blend(blend)
    return film_layout(scene.view_layers[0], scene.render.film_transparent)


def run_scene(name: str, args, work: Path) -> dict:
    blend = save_blend(name, args.resolution, work / f"{name}.blend")
    ref = cycles_reference(name, blend, args, work)
    out = {"reference_spp": ref.spp, "reference_seconds": ref.seconds}
    out.update(timed_renders(blend, args, work, ref))
    best = min(out["cycles_tree"]["work"], out["cycles_no_tree"]["work"])
    out["time_to_equal_error_ratio"] = out["ember"]["work"] / best
    cycles_best = min(("cycles_tree", "cycles_no_tree"), key=lambda k: out[k]["work"])
    out["cycles_best"] = cycles_best
    out["rel_rmse_ratio"] = out["ember"]["rel_rmse"] / out[cycles_best]["rel_rmse"]
    out["time_to_equal_error_paired"] = paired_ratio(out["ember"], out[cycles_best])
    out["kernel"] = kernel_speed(name, args, f12_layout(blend))
    print(
        f"{name}: Ember {out['ember']['seconds']:.2f} s relRMSE {out['ember']['rel_rmse']:.4f}; "
        f"Cycles ({cycles_best}) {out[cycles_best]['seconds']:.2f} s relRMSE "
        f"{out[cycles_best]['rel_rmse']:.4f}; time to equal error "
        f"{out['time_to_equal_error_ratio']:.2f}x Cycles' (rounds' median "
        f"{out['time_to_equal_error_paired']:.2f}x); kernel "
        f"{out['kernel']['rays_per_second'] / 1e6:.2f} M rays/s = "
        f"{out['kernel']['embree_share']:.0%} of raw Embree (rounds' median "
        f"{out['kernel']['embree_share_paired']:.0%})",
        flush=True,
    )
    return out


def write_report(results: dict, args, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    lines = [
        "# Ember beside Cycles",
        "",
        f"Generated by `{results['command']}` on {results['date']} ({results['machine']}), "
        f"commit {results['commit']}, bpy {results['bpy']}. {args.resolution}x{args.resolution}, "
        f"{args.spp} spp, every bounce limit {args.bounces}, {args.threads} threads, fastest "
        f"of {args.repeats} renders each; errors against a {args.reference_spp}-spp Cycles "
        f"reference; kernel speed from kernel renders of {args.kernel_spp} spp with the "
        "bounce limits and passes the F12 renders keep (kernel and raw Embree in turns, "
        f"{args.kernel_repeats} rounds: the fastest of each, then the rounds' median), cores "
        f"from kernel renders of {args.kernel_spp} spp, every limit {CORES_BOUNCES}, with every "
        "pass. "
        "Lower is better everywhere but in the last three columns. Time to equal error: "
        "(t relMSE) of Ember over Cycles', from each one's fastest render and mean relMSE; "
        "then from the renders taken in the same round (the median over rounds of their "
        "times' ratio), which a load burst on the machine hardly moves.",
        "",
        "| scene | Ember s | Ember relRMSE | Cycles s | Cycles relRMSE | relRMSE ratio | "
        "time to equal error / Cycles' | the same, median of rounds | kernel M rays/s | "
        "share of raw Embree | the same, median of rounds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in results["scenes"].items():
        e, c, k = r["ember"], r[r["cycles_best"]], r["kernel"]
        tree = "tree" if r["cycles_best"] == "cycles_tree" else "no tree"
        lines.append(
            f"| {TITLES[name]} | {e['seconds']:.2f} | {e['rel_rmse']:.4f} | "
            f"{c['seconds']:.2f} ({tree}) | {c['rel_rmse']:.4f} | {r['rel_rmse_ratio']:.2f} | "
            f"**{r['time_to_equal_error_ratio']:.2f}x** | "
            f"{r['time_to_equal_error_paired']:.2f}x | {k['rays_per_second'] / 1e6:.2f} | "
            f"{k['embree_share']:.0%} | {k['embree_share_paired']:.0%} |"
        )
    lines += [
        "",
        "Cycles with and without its light tree (seconds, relRMSE):",
        "",
        "| scene | light tree on | light tree off |",
        "| --- | --- | --- |",
    ]
    for name, r in results["scenes"].items():
        a, b = r["cycles_tree"], r["cycles_no_tree"]
        lines.append(
            f"| {TITLES[name]} | {a['seconds']:.2f} s, {a['rel_rmse']:.4f} | "
            f"{b['seconds']:.2f} s, {b['rel_rmse']:.4f} |"
        )
    lines += cores_section(results.get("cores"))
    before, after = results["load"]
    lines += [
        "",
        f"Load average before and after the run: {before:.2f}, {after:.2f} "
        "(a shared machine: other work slows either engine). Ember traces in worker processes "
        "(two threads of one process trace barely faster than one: the Python between numpy "
        "calls holds the GIL); the first render of a session starts them (about 0.25 s), the "
        "timed renders here reuse them, as a second F12 or an animation's next frame does.",
    ]
    (out / "README.md").write_text("\n".join(lines) + "\n")


def cores(args) -> dict:
    """Throughput on one thread, two threads and two worker processes (cornell_large, the
    kernel alone), the GIL share of a tracing thread and the scaling it predicts."""
    scene = SCENES["cornell_large"](args.resolution)
    runs = {
        "threads_1": throughput(scene, 1, "threads", args.kernel_spp),
        "threads_2": throughput(scene, 2, "threads", args.kernel_spp),
        "processes_2": throughput(scene, 2, "processes", args.kernel_spp),
    }
    g = gil_share("cornell_large", args.resolution)
    return {"runs": runs, "gil_share": g, **scaling_model(runs, g)}


def cores_section(c: dict | None) -> list[str]:
    if c is None:
        return []
    one = c["runs"]["threads_1"]["rays_per_second"]
    lines = ["", "Cores (Cornell box, ceiling-sized light, the kernel alone, M rays/s):", ""]
    lines += ["| one thread | two threads | two worker processes |", "| --- | --- | --- |"]
    rates = [c["runs"][k]["rays_per_second"] for k in ("threads_1", "threads_2", "processes_2")]
    lines.append("| " + " | ".join(f"{r / 1e6:.2f} ({r / one:.2f}x)" for r in rates) + " |")
    g = c["gil_share"]
    held = "not measured (py-spy could not attach)" if g is None else f"{g:.0%} of its time"
    lines += [
        "",
        f"A tracing thread holds the GIL {held} (py-spy --gil). Modelled speed-up over one "
        f"thread, threads by Amdahl's law N / (1 + (N - 1) g), processes as N x the measured "
        f"efficiency of two ({c['process_efficiency']:.2f}, at most 1, held constant: "
        "optimistic where memory bandwidth binds) until the parent's work per batch (receiving "
        "a result, adding it to the film, sending the next batch) fills its core, at "
        f"{c['parent_bound']:.0f}x (one thread's seconds per batch over the parent's CPU "
        "seconds per batch):",
        "",
        "| cores | threads | processes |",
        "| --- | --- | --- |",
    ]
    for n, m in c["model"].items():
        t = "?" if m["threads"] is None else f"{m['threads']:.1f}x"
        lines.append(f"| {n} | {t} | {m['processes']:.1f}x |")
    return lines


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--bounces", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--reference-spp", type=int, default=4096)
    ap.add_argument("--reference-parts", type=int, default=8)
    ap.add_argument(
        "--kernel-spp",
        type=int,
        default=None,
        help="samples of the kernel-speed and cores renders (default --spp: the timed renders'; "
        "at 16 spp a render's fixed costs, ~0.1 s, were 10-30%% of a 1 s render)",
    )
    ap.add_argument(
        "--kernel-repeats",
        type=int,
        default=5,
        help="rounds of a kernel render and a raw Embree replay per scene, taken in turns",
    )
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "vs_cycles")
    ap.add_argument("--quick", action="store_true", help="64 px, 1024-spp reference: a smoke run")
    args = ap.parse_args(argv)
    if args.quick:
        args.resolution, args.reference_spp, args.repeats = 64, 1024, 1
        args.kernel_repeats = 1
    if args.kernel_spp is None:
        args.kernel_spp = args.spp
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    work = CACHE / "vs_cycles"
    work.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    results = {
        "command": "./ember python benchmarks/vs_cycles.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "commit": commit,
        "bpy": bpy.app.version_string,
        "load": [os.getloadavg()[0]],
        "scenes": {name: run_scene(name, args, work) for name in args.scenes.split(",")},
    }
    results["cores"] = None if args.quick else cores(args)
    results["load"].append(os.getloadavg()[0])
    write_report(results, args, args.out)
    print(f"wrote {args.out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
