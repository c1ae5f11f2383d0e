"""A still on a Dask LocalCluster of 1 and 2 worker processes: speed-up, CPU time, load, the bytes
and time each task costs, and the scaling those figures predict for 16 and 64 workers.

    ./ember python benchmarks/distributed.py [--resolution 128] [--spp 64] [--out FILE.json]

Each cluster renders the same frame twice (the first run loads the kernel and prepares the
scene on each worker) and the second is timed. The machine may be shared: the load average
and each worker's CPU seconds (psutil, inside the workers) are reported with the wall time, so
a speed-up short of 2 can be told apart from workers that got less than a core.

Per-task cost: tasks of nearly no samples (an 8x8 film, 128 tasks) give the fixed cost of a
task seen by the client, `(wall - sum(task seconds) / N) / (tasks / N)`; the same formula at
the benchmark's resolution adds the transfer of its film (`cluster_bytes` / task); merging one
task's film on the client (Film.add) is timed alone, since it is the serial part.

Model (Amdahl's law with a serial part that grows with N; Amdahl 1967, "Validity of the single
processor approach to achieving large scale computing capabilities"): with the still split
into k N tasks (k = TASKS_PER_WORKER), T(N) = T1 / N + k o + k N m, T1 the one-worker tracing
time, o a task's overhead on its worker, m a merge on the client; S(N) = T(1) / T(N). Across
machines a task's film also crosses the network: the report adds b / B per task for a link of
B = 125 MB/s (1 Gb/s, an assumption, not a measurement), on the client's link, so serial too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# Run as a script, this file's folder is sys.path[0], and `import distributed` (Dask's, inside
# the kernel) would import this file.
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]

from ember.kernel import RenderSettings, scenes  # noqa: E402
from ember.kernel.distributed import TASKS_PER_WORKER, ClusterRenderer, connect  # noqa: E402
from ember.kernel.film import Film  # noqa: E402

LINK_BYTES_PER_SECOND = 125e6  # 1 Gb/s, for the model only


def worker_cpu_seconds(cluster) -> float:
    """User + system CPU seconds the workers' processes have used so far."""

    def cpu() -> float:
        import psutil

        times = psutil.Process().cpu_times()
        return times.user + times.system

    return sum(cluster.client.run(cpu).values())


def timed_render(cluster, scene, settings, tasks_per_worker=TASKS_PER_WORKER) -> dict:
    """One render's wall time, worker CPU, load and task figures."""
    cpu0, load0, t0 = worker_cpu_seconds(cluster), os.getloadavg()[0], time.perf_counter()
    renderer = ClusterRenderer(cluster, scene, settings, tasks_per_worker=tasks_per_worker)
    for _ in renderer.passes():
        pass
    wall = time.perf_counter() - t0
    s = renderer.film.stats
    return {
        "wall_seconds": wall,
        "worker_cpu_seconds": worker_cpu_seconds(cluster) - cpu0,
        "load_before": load0,
        "load_after": os.getloadavg()[0],
        "tasks": s["cluster_tasks"],
        "task_seconds": s["cluster_task_seconds"],
        "bytes_per_task": s["cluster_bytes"] / s["cluster_tasks"],
        "rays": s["rays_total"],
    }


def overhead_per_task(run: dict, workers: int) -> float:
    """Time per task the client waits beyond the tracing its workers did (module docstring)."""
    tasks = run["tasks"] / workers
    return (run["wall_seconds"] - run["task_seconds"] / workers) / tasks


def merge_seconds(scene, settings) -> float:
    """Film.add of one task's film on the client (best of 5)."""
    rows, cols = scene.camera.film_shape
    film, part = Film(rows, cols), Film(rows, cols)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        film.add(part.accumulators())
        best = min(best, time.perf_counter() - t0)
    return best


def measure(workers: int, scene, settings, tiny_scene) -> dict:
    t0 = time.perf_counter()
    with connect(f"local:{workers}") as cluster:
        start = time.perf_counter() - t0
        shared = cluster.share_scene(scene)
        scene_bytes = shared.nbytes
        timed_render(cluster, scene, settings)  # warm-up: kernel import, prepared scene
        run = timed_render(cluster, scene, settings)
        tiny_settings = RenderSettings(samples=128, max_bounces=1)
        timed_render(cluster, tiny_scene, tiny_settings, tasks_per_worker=64)
        tiny = timed_render(cluster, tiny_scene, tiny_settings, tasks_per_worker=64)
    run.update(
        workers=workers,
        cluster_start_seconds=start,
        scene_bytes=scene_bytes,
        overhead_seconds=overhead_per_task(run, workers),
        fixed_overhead_seconds=overhead_per_task(tiny, workers),
        cpu_share=run["worker_cpu_seconds"] / (run["wall_seconds"] * workers),
    )
    return run


# A frame 10 minutes long on one worker, beside the benchmark's own (a heavy still's scale).
LONG_FRAME_SECONDS = 600.0


def model(one: dict, two: dict, merge: float, counts=(1, 2, 16, 64)) -> dict:
    """Predicted speed-up S(N) on localhost and over a 1 Gb/s link, for the benchmark's frame
    and for a frame of LONG_FRAME_SECONDS (module docstring)."""
    k = TASKS_PER_WORKER
    o = two["overhead_seconds"]
    link = two["bytes_per_task"] / LINK_BYTES_PER_SECOND

    def speedup(t1: float, n: int, serial: float) -> float:
        def wall(n: int) -> float:
            return t1 / n + k * o + k * n * serial

        return wall(1) / wall(n)

    frames = {"this frame": one["task_seconds"], "10 min frame": LONG_FRAME_SECONDS}
    return {
        f"{name}, {where}": {n: speedup(t1, n, serial) for n in counts}
        for name, t1 in frames.items()
        for where, serial in (("localhost", merge), ("1 Gb/s link", merge + link))
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    scene = scenes.cornell_box("large", args.resolution)
    tiny = scenes.cornell_box("large", 8)
    settings = RenderSettings(samples=args.spp, seed=1)
    one = measure(1, scene, settings, tiny)
    two = measure(2, scene, settings, tiny)
    merge = merge_seconds(scene, settings)
    report = {
        "resolution": args.resolution,
        "spp": args.spp,
        "cores": os.cpu_count(),
        "one": one,
        "two": two,
        "speedup_wall": one["wall_seconds"] / two["wall_seconds"],
        # What two workers would give with a core each: the one-worker wall time over the CPU
        # time the two needed, per worker (a worker on a busy machine waits for a core).
        "speedup_if_a_core_each": one["wall_seconds"] / (two["worker_cpu_seconds"] / 2),
        "merge_seconds_per_task": merge,
        "model": model(one, two, merge),
    }
    print(json.dumps(report, indent=2))
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
