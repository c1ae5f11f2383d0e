"""Kernel speed on the large-light Cornell box: samples/s and rays/s beside raw Embree's rate for
the very same rays (issue 2, acceptance 7).

Run: ./ember python benchmarks/speed.py [--resolution 256] [--samples 16] [--threads 2]

Two renders of the same image: the first is timed as users see it; the second records every ray
query (origins, directions, lengths, kind) and those recorded queries are then replayed through
Embree alone, on the same number of threads. The ratio says how much of the kernel's time is
shading in numpy rather than ray casting.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

from ember.kernel import Renderer, RenderSettings, scenes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--light", choices=["large", "small"], default="large")
    ap.add_argument("--strategy", choices=["mis", "nee", "bsdf"], default="mis")
    args = ap.parse_args()

    scene = scenes.cornell_box(args.light, args.resolution)
    settings = RenderSettings(samples=args.samples, threads=args.threads, strategy=args.strategy)

    timed = Renderer(scene, settings)
    for _ in timed.passes():
        pass
    st = timed.film.stats

    # Recording needs the queries in this process: threads (the rays are the same either way).
    recorded = Renderer(scene, replace(settings, workers="threads"))
    records: list = []
    recorded.prepared.accel.recorder = records
    for _ in recorded.passes():
        pass
    accel = recorded.prepared.accel
    n_rays = sum(r[1].shape[0] for r in records)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.threads) as pool:
        list(pool.map(lambda r: accel.replay(*r), records))
    raw_seconds = time.perf_counter() - t0
    closest = sum(r[1].shape[0] for r in records if r[0] == "INTERSECT")

    seconds = st["seconds"]
    print(
        f"scene: cornell_box({args.light!r}) {args.resolution}x{args.resolution}, "
        f"{args.samples} spp, strategy {args.strategy}, {args.threads} threads"
    )
    print(
        f"kernel: {seconds:.3f} s, {st['samples_per_second'] / 1e6:.3f} M samples/s, "
        f"{st['rays_per_second'] / 1e6:.3f} M rays/s ({st['rays_total'] / st['samples']:.2f} "
        f"rays per sample: {st['rays']})"
    )
    print(
        f"raw embree, same {n_rays} rays ({closest} closest-hit, {n_rays - closest} "
        f"occlusion): {raw_seconds:.3f} s, {n_rays / raw_seconds / 1e6:.3f} M rays/s"
    )
    print(
        f"ray casting is {raw_seconds / seconds:.0%} of the kernel's time "
        f"(prepare {st['prepare_seconds'] * 1e3:.0f} ms not included)"
    )


if __name__ == "__main__":
    main()
