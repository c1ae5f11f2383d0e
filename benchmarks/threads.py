"""How the kernel uses cores: one thread, two threads, two worker processes, and the share of a
batch that holds Python's global interpreter lock (GIL), with the scaling it predicts.

    ./ember python benchmarks/threads.py [--scene cornell_large] [--resolution 256] [--spp 16]

The GIL share is measured with py-spy (pinned in the environment): it samples the tracing
process at 250 Hz twice, once counting every sample of the thread that traces and once only the
samples where that thread holds the GIL (`py-spy record --gil`); their ratio is the share. With
a share g, N threads need N g of one GIL, and Amdahl's law gives S(N) = N / (1 + (N - 1) g);
processes hold a GIL each and scale as cores do, S(N) = N e, e the efficiency measured with two
(memory bandwidth and clock shared by the cores; held constant, an optimistic assumption; at
most 1), until the parent's own work per batch (receiving its result, adding it to the film,
sending the next) fills its core: S(N) = min(N e, B), B = one thread's seconds per batch over
the parent's CPU seconds per batch in the processes' render.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ember.kernel import Renderer, RenderSettings, scenes
from ember.kernel.settings import every_bounce_limit

SCENES = {
    "cornell_large": lambda res: scenes.cornell_box("large", res),
    "cornell_small": lambda res: scenes.cornell_box("small", res),
    "emissive_room": lambda res: scenes.emissive_room(res),
}
BOUNCES = 8  # of the throughput renders: enough for the Cornell box's paths, quicker than 64
# The process py-spy samples: batches of one thread, for a fixed time.
TRACER = """
import sys, time
import numpy as np
from ember.benchmarks.threads import BOUNCES, SCENES
from ember.kernel import RenderSettings
from ember.kernel.integrator import trace_batch
from ember.kernel.prepare import PreparedScene
from ember.kernel.settings import every_bounce_limit
scene, res, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
ps = PreparedScene(SCENES[scene](res), RenderSettings(samples=64, **every_bounce_limit(BOUNCES)))
n = res * res
flat = np.arange(2 * n)
end = time.perf_counter() + seconds
while time.perf_counter() < end:
    trace_batch(ps, flat % n, flat // n)
"""


def throughput(scene, threads: int, workers: str, spp: int) -> dict:
    """Rays per second of a whole render (the best of two, the machine is shared), its batches
    and the CPU seconds of this process (with worker processes: the parent's own work)."""
    best = None
    for _ in range(2):
        settings = RenderSettings(samples=spp, threads=threads, workers=workers,
                                  **every_bounce_limit(BOUNCES))  # fmt: skip
        renderer = Renderer(scene, settings)
        t0, cpu0 = time.perf_counter(), time.process_time()
        for _ in renderer.passes():
            pass
        seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        rate = renderer.film.stats["rays_total"] / seconds
        if best is None or rate > best["rays_per_second"]:
            batches = renderer.film.stats["passes"]
            best = {"seconds": seconds, "rays_per_second": rate, "batches": batches,
                    "cpu_seconds": cpu}  # fmt: skip
    return best


def scaling_model(runs: dict, g: float | None, cores=(8, 16)) -> dict:
    """Modelled speed-ups over one thread (module docstring) from runs of throughput():
    threads_1 and processes_2, and the GIL share g (None: threads not modelled)."""
    one, two = runs["threads_1"], runs["processes_2"]
    e = min(1.0, two["rays_per_second"] / (2 * one["rays_per_second"]))
    parent_bound = (one["seconds"] / one["batches"]) / (two["cpu_seconds"] / two["batches"])
    model = {
        n: {
            "threads": None if g is None else n / (1 + (n - 1) * g),
            "processes": min(n * e, parent_bound),
        }  # fmt: skip
        for n in cores
    }
    return {"process_efficiency": e, "parent_bound": parent_bound, "model": model}


def gil_share(scene: str, res: int, seconds: float = 8.0) -> float | None:
    """The tracing thread's samples holding the GIL over all its samples (py-spy)."""
    counts = []
    with tempfile.TemporaryDirectory() as tmp:
        for extra in ([], ["--gil"]):
            out = Path(tmp) / f"raw{len(extra)}.txt"
            spy = Path(sys.executable).with_name("py-spy")  # the venv's, beside its Python
            spy = str(spy) if spy.exists() else "py-spy"
            cmd = [spy, "record", "--format", "raw", "-r", "250", "-o", str(out), *extra]
            cmd += ["--", sys.executable, "-c", TRACER, scene, str(res), str(seconds)]
            try:
                subprocess.run(cmd, check=True, capture_output=True, timeout=seconds + 120)
            except (OSError, subprocess.SubprocessError):
                return None  # py-spy missing or not allowed to attach here
            lines = [line.rsplit(" ", 1) for line in out.read_text().splitlines() if line]
            counts.append(sum(int(n) for stack, n in lines if "trace_batch" in stack))
    return counts[1] / counts[0] if counts[0] else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=SCENES, default="cornell_large")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    scene = SCENES[args.scene](args.resolution)
    runs = {
        "threads_1": throughput(scene, 1, "threads", args.spp),
        "threads_2": throughput(scene, 2, "threads", args.spp),
        "processes_2": throughput(scene, 2, "processes", args.spp),
    }
    one = runs["threads_1"]["rays_per_second"]
    g = gil_share(args.scene, args.resolution)
    scaling = scaling_model(runs, g, (2, 8, 16))
    print(f"{args.scene} {args.resolution}^2, {args.spp} spp:")
    for name, r in runs.items():
        print(f"  {name:12s} {r['rays_per_second'] / 1e6:6.2f} M rays/s  "
              f"({r['rays_per_second'] / one:.2f}x one thread, {r['seconds']:.2f} s)")  # fmt: skip
    if g is not None:
        print(f"  GIL held by the tracing thread: {g:.1%} of its time (py-spy --gil)")
    print(f"  the parent's work per batch bounds processes at {scaling['parent_bound']:.0f}x")
    for n, m in scaling["model"].items():
        t = "?" if m["threads"] is None else f"{m['threads']:.1f}x"
        print(f"  model, {n:2d} cores: threads {t}, processes {m['processes']:.1f}x one thread")
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "gil_share": g, **scaling}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
