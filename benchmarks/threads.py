"""How the kernel uses cores: one thread, two threads, two worker processes, and the share of a
batch that holds Python's global interpreter lock (GIL), with the scaling it predicts.

    ./ember python benchmarks/threads.py [--scene cornell_large] [--resolution 256] [--spp 16]

The GIL share is measured with py-spy (pinned in the environment): it samples the tracing
process at 250 Hz twice, once counting every sample of the thread that traces and once only the
samples where that thread holds the GIL (`py-spy record --gil`); their ratio is the share. With
a share g, N threads need N g of one GIL, and Amdahl's law gives S(N) = N / (1 + (N - 1) g);
processes hold a GIL each and scale as cores do, S(N) = N e, e the efficiency measured with two
(memory bandwidth and clock shared by the cores; held constant, an optimistic assumption).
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

SCENES = {
    "cornell_large": lambda res: scenes.cornell_box("large", res),
    "cornell_small": lambda res: scenes.cornell_box("small", res),
    "emissive_room": lambda res: scenes.emissive_room(res),
}
# The process py-spy samples: batches of one thread, for a fixed time.
TRACER = """
import sys, time
import numpy as np
from ember.benchmarks.threads import SCENES
from ember.kernel import RenderSettings
from ember.kernel.integrator import trace_batch
from ember.kernel.prepare import PreparedScene
scene, res, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
ps = PreparedScene(SCENES[scene](res), RenderSettings(samples=64, max_bounces=8))
n = res * res
flat = np.arange(2 * n)
end = time.perf_counter() + seconds
while time.perf_counter() < end:
    trace_batch(ps, flat % n, flat // n)
"""


def throughput(scene, threads: int, workers: str, spp: int) -> dict:
    """Rays per second of a whole render (the best of two, the machine is shared)."""
    best = None
    for _ in range(2):
        settings = RenderSettings(samples=spp, threads=threads, workers=workers, max_bounces=8)
        renderer = Renderer(scene, settings)
        t0 = time.perf_counter()
        for _ in renderer.passes():
            pass
        seconds = time.perf_counter() - t0
        rate = renderer.film.stats["rays_total"] / seconds
        if best is None or rate > best["rays_per_second"]:
            best = {"seconds": seconds, "rays_per_second": rate}
    return best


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
    e = runs["processes_2"]["rays_per_second"] / (2 * one)
    print(f"{args.scene} {args.resolution}^2, {args.spp} spp:")
    for name, r in runs.items():
        print(f"  {name:12s} {r['rays_per_second'] / 1e6:6.2f} M rays/s  "
              f"({r['rays_per_second'] / one:.2f}x one thread, {r['seconds']:.2f} s)")  # fmt: skip
    model = {}
    if g is not None:
        print(f"  GIL held by the tracing thread: {g:.1%} of its time (py-spy --gil)")
        for n in (2, 8, 16):
            model[n] = {"threads": n / (1 + (n - 1) * g), "processes": n * e}
            print(f"  model, {n:2d} cores: threads {model[n]['threads']:.1f}x, "
                  f"processes {model[n]['processes']:.1f}x one thread")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "gil_share": g, "model": model}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
