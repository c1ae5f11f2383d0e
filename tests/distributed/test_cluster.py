"""Renders on a Dask LocalCluster of two worker processes (kernel/distributed.py) equal the
one-process render; a worker killed mid-render loses nothing and counts nothing twice; the
faults give one clear error. One cluster serves the module (it takes seconds to start).

Oracle: `render()` / TiledRender of the same scene and settings in this process. Equality is
film_compare's: counts exactly, sums to 1e-12 relative (the tasks' films add in another order
than one process's batches); a whole-frame task runs the one-process batches, so bit for bit.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from film_compare import assert_films_equal

from ember.kernel import RenderSettings, TiledRender, render, scenes
from ember.kernel.distributed import (
    CANCEL_POLL_SECONDS,
    SCENE_MEMORY_SHARE,
    ClusterError,
    ClusterRenderer,
    ClusterTiledRender,
    SceneTooLarge,
    connect,
    frame_films,
    submit_frame,
    wire_bytes,
)
from ember.kernel.workers import scene_to_wire

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cluster():
    with connect("local:2") as cluster:
        yield cluster


@pytest.fixture(scope="module")
def scene():
    return scenes.cornell_box("small", 24)


def traced(renderer):
    for _ in renderer.passes():
        pass
    return renderer.film


def test_the_embedded_cluster_listens_on_localhost_only(cluster) -> None:
    workers = cluster.client.scheduler_info()["workers"]
    assert len(workers) == 2
    assert all(w["nthreads"] == 1 for w in workers.values())
    addresses = [cluster.address, *workers]
    assert all(a.startswith("tcp://127.0.0.1:") for a in addresses), addresses
    pids = cluster.client.run(os.getpid)
    assert len(set(pids.values()) | {os.getpid()}) == 3  # worker processes, not threads


def test_a_still_on_the_cluster_equals_the_one_process_render(cluster, scene) -> None:
    settings = RenderSettings(samples=10, seed=7)
    film = traced(ClusterRenderer(cluster, scene, settings))
    reference = render(scene, settings)
    assert_films_equal(film, reference)
    assert film.stats["rays"] == reference.stats["rays"]
    assert film.stats["cluster_tasks"] == 8  # 4 per worker, each a range of sample indices


def test_materials_on_the_cluster_equal_the_one_process_render(cluster) -> None:
    """Closures (rough glass, and half a holdout over a metal) travel in the wire scene: the
    cluster's film, holdout alpha included, is the one-process film."""
    from ember.kernel import shaders

    half = [{**r, "weight": (0.5,) * 3} for r in shaders.holdout() + shaders.glossy((1,) * 3, 0.3)]
    for rows in (shaders.glass((1, 1, 1), 0.3, 1.5), half):
        scene = scenes.glossy_sphere(rows, 16)
        settings = RenderSettings(samples=8, seed=4)
        film = traced(ClusterRenderer(cluster, scene, settings))
        reference = render(scene, settings)
        assert_films_equal(film, reference)
    assert reference.holdout_sum is not None and reference.holdout_sum.max() > 0


def test_adaptive_sampling_across_workers_equals_the_one_process_render(cluster) -> None:
    scene = scenes.cornell_box("large", 20)  # 3 rounds, 16 to 98 samples a pixel
    # Eight diffuse bounces: with Cycles' default of 4 the box is less noisy, done in 2 rounds.
    settings = RenderSettings(
        samples=256, noise_target=0.08, seed=2, max_bounces=8, diffuse_bounces=8
    )
    film = traced(ClusterRenderer(cluster, scene, settings))
    reference = render(scene, settings)
    assert reference.count.min() < reference.count.max()
    assert film.stats["adaptive_rounds"] == reference.stats["adaptive_rounds"] == 3
    assert film.stats["noise_target_met"] == reference.stats["noise_target_met"]
    assert_films_equal(film, reference)


def test_tiles_on_the_cluster_equal_the_tiles_of_one_process(cluster, scene) -> None:
    settings = RenderSettings(samples=4, seed=1)
    local = TiledRender(scene, settings, tile_size=10)
    remote = ClusterTiledRender(scene, settings, tile_size=10, cluster=cluster)
    assert remote.tile_count == local.tile_count == 9
    for a, b in zip(remote.tiles(), local.tiles(), strict=True):
        assert_films_equal(traced(a.renderer), traced(b.renderer))
    assert remote.stats()["samples"] == local.stats()["samples"] == 24 * 24 * 4


def test_a_frame_task_is_the_one_process_tiled_render_bit_for_bit(cluster, scene) -> None:
    settings = RenderSettings(samples=6, seed=3, batch_size=999)
    local = TiledRender(scene, settings, tile_size=16)
    future = submit_frame(cluster, scene, settings, local.layout, 16)
    tiles = frame_films(future.result(timeout=120))
    assert [crop for crop, _ in tiles] == local.crops
    for (_, film), tile in zip(tiles, local.tiles(), strict=True):
        reference = traced(tile.renderer)
        for name, array in reference.accumulators().items():
            np.testing.assert_array_equal(film.accumulators()[name], array, err_msg=name)
        assert film.stats["rays"] == reference.stats["rays"]


def test_tasks_reach_workers_that_cannot_import_the_kernel_by_its_name(cluster) -> None:
    """The kernel loaded under Blender's kind of name (bl_ext.<repo>.ember), which no worker
    can import: a still and a frame task still render (nothing is pickled by Ember's names)."""
    code = f"""
import importlib.util, sys, types
import numpy as np
for name in ("bl_ext", "bl_ext.user_default"):
    sys.modules[name] = types.ModuleType(name)
spec = importlib.util.spec_from_file_location("bl_ext.user_default.ember",
    "{REPO}/__init__.py", submodule_search_locations=["{REPO}"])
ember = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = ember
spec.loader.exec_module(ember)
from bl_ext.user_default.ember.kernel import RenderSettings, render, scenes
from bl_ext.user_default.ember.kernel import distributed as d
scene, settings = scenes.cornell_box("small", 12), RenderSettings(samples=3)
cluster = d.Cluster(d.connect("{cluster.address}").client)
renderer = d.ClusterRenderer(cluster, scene, settings)
for _ in renderer.passes():
    pass
frame = d.submit_frame(cluster, scene, settings, renderer.film.layout, 64).result()
ref = render(scene, settings)
print(np.abs(renderer.film.sum - ref.sum).max() / ref.sum.max(),
      np.abs(d.frame_films(frame)[0][1].sum - ref.sum).max())
"""
    out = subprocess.run(
        [sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=180
    )
    assert out.returncode == 0, out.stderr[-3000:]
    still, frame = map(float, out.stdout.split())
    assert still < 1e-12 and frame == 0.0


def test_a_scene_too_large_to_send_is_one_error_naming_the_limit(cluster, scene) -> None:
    limit, memory = cluster.scene_limit()
    workers = cluster.client.scheduler_info()["workers"].values()
    assert memory == min(w["memory_limit"] for w in workers) > 0
    assert limit == int(memory * SCENE_MEMORY_SHARE)
    size = wire_bytes(scene_to_wire(scene))
    with pytest.raises(SceneTooLarge) as error:
        cluster.share_scene(scene, max_bytes=size // 2)
    message = str(error.value)
    assert f"take {size / 1e6:.3f} MB, over the limit of {size // 2 / 1e6:.3f} MB" in message


def test_an_unreachable_scheduler_is_one_error_within_seconds() -> None:
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    with pytest.raises(
        ClusterError, match=f"cannot reach a Dask scheduler at 'tcp://127.0.0.1:{port}'"
    ):
        connect(f"tcp://127.0.0.1:{port}", timeout=2.0)
    assert time.perf_counter() - t0 < 5.0


def test_a_bad_local_address_is_refused() -> None:
    with pytest.raises(ClusterError, match="worker count"):
        connect("local:zero")


def test_a_cancel_stops_the_clusters_tasks(cluster, scene) -> None:
    settings = RenderSettings(samples=4000, seed=1)  # ~minutes of tasks
    renderer = ClusterRenderer(cluster, scene, settings)
    t0 = time.perf_counter()
    for _ in renderer.passes(should_stop=lambda: time.perf_counter() - t0 > 1.0):
        pass
    film = renderer.film
    returned = time.perf_counter() - t0
    assert returned < 1.0 + 0.5
    # The running tasks stop at their next poll of the cancel event; none is left queued.
    deadline = time.perf_counter() + CANCEL_POLL_SECONDS + 5.0
    while any(cluster.client.processing().values()) and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert not any(cluster.client.processing().values())
    # What was merged is whole tasks' samples, consistently counted.
    assert int(film.count.sum()) == film.stats["samples"] < 24 * 24 * 4000


def test_killing_a_worker_mid_render_loses_nothing_and_counts_nothing_twice(cluster) -> None:
    scene = scenes.cornell_box("small", 40)
    settings = RenderSettings(samples=48, seed=9)  # 8 tasks of about a second each
    renderer = ClusterRenderer(cluster, scene, settings)
    pids = cluster.client.run(os.getpid)
    killed = None
    for _ in renderer.passes():
        busy = [(w, tasks[0]) for w, tasks in cluster.client.processing().items() if tasks]
        if killed is None and busy:
            # A worker with a task right now: kill its process (its nanny starts a new one).
            killed = busy[0]
            os.kill(pids[killed[0]], signal.SIGKILL)
    assert killed is not None
    film = renderer.film
    assert_films_equal(film, render(scene, settings))
    assert film.stats["cluster_tasks"] == 8
    # The killed worker's task ran twice: once on the dead worker, once again elsewhere.
    story = cluster.client.story(killed[1])
    # Scheduler entries are (source, key, from-state, to-state, ...); a rerun may pass "queued".
    starts = [e for e in story if e[0] == "scheduler" and e[3] == "processing"]
    assert len(starts) == 2, story
    cluster.client.wait_for_workers(2, timeout=60)
