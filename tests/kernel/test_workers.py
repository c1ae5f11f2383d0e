"""Batches traced in worker processes (kernel/workers.py) give the image threads give, bit for
bit (the sampler keys every number on pixel, sample and seed), report a worker that dies as an
error, stop at once on a cancel, and leave no process behind."""

from __future__ import annotations

import os
import pickle
import time
from dataclasses import replace

import numpy as np
import pytest

from ember.kernel import Renderer, RenderSettings, render, scenes
from ember.kernel.integrator import trace_batch, trace_batches
from ember.kernel.prepare import PreparedScene
from ember.kernel.settings import every_bounce_limit
from ember.kernel.workers import (
    TOGETHER,
    ProcessBatches,
    pack,
    scene_from_wire,
    scene_to_wire,
    unpack,
)

SIZE = 24


@pytest.fixture(scope="module")
def scene():
    return scenes.cornell_box("small", SIZE)


def test_the_scene_crosses_as_plain_arrays(scene) -> None:
    again = scene_from_wire(scene_to_wire(scene))
    np.testing.assert_array_equal(again.mesh.vertices, scene.mesh.vertices)
    np.testing.assert_array_equal(again.materials.emission, scene.materials.emission)
    assert again.camera.screen_window == scene.camera.screen_window


def test_processes_render_the_image_threads_render(scene) -> None:
    settings = RenderSettings(samples=6, threads=2, batch_size=1000, seed=4)
    by_threads = render(scene, replace(settings, workers="threads"))
    by_processes = render(scene, replace(settings, workers="processes"))
    np.testing.assert_array_equal(by_processes.sum, by_threads.sum)
    np.testing.assert_array_equal(by_processes.count, by_threads.count)
    np.testing.assert_array_equal(by_processes.depth_sum, by_threads.depth_sum)
    assert by_processes.stats["rays"] == by_threads.stats["rays"]


def test_a_worker_that_dies_fails_its_batches_with_a_clear_error(scene) -> None:
    pool = ProcessBatches(scene, RenderSettings(), workers=1, depth=2)
    try:
        pool.procs[0].kill()
        # Both sent ahead to the one worker: neither may wait for an answer forever.
        futures = [pool.submit(np.arange(10), np.full(10, s, np.int64)) for s in range(2)]
        for future in futures:
            with pytest.raises(RuntimeError, match="worker process ended"):
                future.result(timeout=30)
    finally:
        pool.shutdown(wait=False)


def test_batches_sent_ahead_give_the_image_of_one_at_a_time(scene, monkeypatch) -> None:
    settings = RenderSettings(samples=6, threads=2, batch_size=500, seed=2, workers="processes")
    most_pending = []
    dispatch = ProcessBatches._dispatch

    def counting(self):
        dispatch(self)
        most_pending.append(max(len(p) for p in self.pending))

    monkeypatch.setattr(ProcessBatches, "_dispatch", counting)
    # Under a time limit a worker gets one batch at a time (the limit then waits for one).
    one = render(scene, replace(settings, time_limit=1000.0))
    assert max(most_pending) == 1
    most_pending.clear()
    ahead = render(scene, settings)
    # A worker had its next batches waiting: it traces TOGETHER of them in one wavefront.
    assert max(most_pending) == 2 * TOGETHER
    np.testing.assert_array_equal(ahead.sum, one.sum)
    np.testing.assert_array_equal(ahead.count, one.count)
    assert ahead.stats["rays"] == one.stats["rays"]


def test_batches_traced_together_give_each_its_own_result(scene) -> None:
    """trace_batches over three batches (of different sizes and sample indices) gives each
    batch bit for bit what trace_batch gives it alone, rays per kind and per path included."""
    ps = PreparedScene(scene, RenderSettings(samples=4, seed=3, **every_bounce_limit(64)))
    n = scene.camera.width * scene.camera.height
    batches = [
        (np.arange(n), np.zeros(n, np.int64)),
        (np.arange(n)[::-1].copy(), np.full(n, 1, np.int64)),
        (np.arange(0, n, 3), np.full(-(-n // 3), 7, np.int64)),
    ]
    together = trace_batches(ps, batches, track_cost=True)
    for (pixel, sample), mine in zip(batches, together, strict=True):
        alone = trace_batch(ps, pixel, sample, track_cost=True)
        for field in ("pixel", "sample", "radiance", "alpha", "depth", "normal", "cost"):
            np.testing.assert_array_equal(getattr(mine, field), getattr(alone, field))
        assert mine.rays == alone.rays and mine.rejected == alone.rejected
    assert together[2].rays["camera"] == batches[2][0].size


@pytest.mark.parametrize(
    "value",
    [
        np.arange(5, 70_000, dtype=np.int64),  # a run of pixels
        np.full(65_536, 3, np.int64),  # one sample index
        np.arange(10, dtype=np.int64)[::-1].copy(),  # indices, not a run: int32 on the wire
        np.array([0, 2**40], np.int64),  # beyond int32
        np.array([-1, 5], np.int64),
        np.ones(1000),  # the alpha of paths that all hit
        np.array([0.0, -0.0, 0.0]),  # equal but not the same bits
        np.full(4, np.uint32(0x7FC00001)).view(np.float32),  # a NaN with a payload
        np.full((10, 3), 2.5, np.float32),
        np.zeros(3, bool),
        np.random.default_rng(1).random((7, 3)),
        np.array([5], np.int64),
        np.empty(0),
    ],
)
def test_arrays_cross_packed_and_come_back_bit_for_bit(value) -> None:
    again = unpack(pickle.loads(pickle.dumps(pack(value))))
    assert again.dtype == value.dtype and again.shape == value.shape
    assert again.tobytes() == value.tobytes()


def test_a_uniform_batch_crosses_in_a_few_bytes() -> None:
    pixel, sample = np.arange(65_536, dtype=np.int64), np.full(65_536, 7, np.int64)
    assert len(pickle.dumps((pack(pixel), pack(sample)))) < 500  # not 1 MB


def test_a_batch_radiance_comes_back_through_the_reply_area_bit_for_bit(scene) -> None:
    """The worker writes a batch's radiance and alpha to its slot and replies in a few bytes;
    the parent reads them there, equal bit for bit to what the batch traced, each batch in its
    own slot when two are traced together. A batch larger than a slot, or sent without one,
    sends them along instead."""
    from ember.kernel.workers import ReplyArea, SharedArrays, _traced

    settings = RenderSettings(samples=4)
    prepared = PreparedScene(scene, settings)
    pixel, sample = np.arange(SIZE * SIZE), np.full(SIZE * SIZE, 3, np.int64)
    track = (False, False, False, False)  # an F12 render's: radiance and alpha only
    want = trace_batch(prepared, pixel, sample, *track)
    # Some camera rays leave the open box: alpha is not one value the connection packs small.
    assert np.unique(want.alpha).size > 1

    def same(got: tuple, res) -> bool:
        radiance, alpha = (unpack(a) for a in got[:2])
        return all(a.dtype == b.dtype and a.tobytes() == b.tobytes()
                   for a, b in ((radiance, res.radiance), (alpha, res.alpha)))  # fmt: skip

    shared = SharedArrays()
    try:
        fits, small = ReplyArea(shared, 2, pixel.size), ReplyArea(shared, 2, pixel.size - 1)
        message = ("batch", pack(pixel), pack(sample), 1, *track)
        (reply,) = _traced(prepared, ReplyArea.mapped(fits.description), [message])
        assert len(pickle.dumps(reply)) < 1000 and reply[-1] == 1
        assert same(fits.collect(reply), want)
        (sent,) = _traced(prepared, ReplyArea.mapped(small.description), [message])
        assert same(small.collect(sent), want)
        no_slot = ("batch", pack(pixel), pack(sample), None, *track)
        (sent,) = _traced(prepared, ReplyArea.mapped(fits.description), [no_slot])
        assert sent[-1] is None and same(fits.collect(sent), want)
        other = trace_batch(prepared, pixel, sample + 1, *track)
        second = ("batch", pack(pixel), pack(sample + 1), 0, *track)
        replies = _traced(prepared, ReplyArea.mapped(fits.description), [message, second])
        assert [r[-1] for r in replies] == [1, 0]
        got = [fits.collect(r) for r in replies]
        assert same(got[0], want) and same(got[1], other)
    finally:
        shared.remove()


def test_a_result_keeps_its_values_until_released(scene) -> None:
    """A result's radiance and alpha are views of its worker's reply slot until the renderer
    releases it: with none released, later batches take the free slots, then the connection,
    and every result stays what its batch traced; released slots are used again."""
    settings = RenderSettings(samples=4, seed=5)
    prepared = PreparedScene(scene, settings)
    n = SIZE * SIZE
    batches = [(np.arange(n), np.full(n, s, np.int64)) for s in range(6)]
    pool = ProcessBatches(scene, settings, workers=1, depth=2)
    try:
        futures = [pool.submit(pixel, sample) for pixel, sample in batches]
        results = [f.result(timeout=60) for f in futures]
        # Three slots (depth + 1) for six results held at once: the last three came along.
        assert len(pool.held) == 3 and not pool.free_slots[0]
        for (pixel, sample), got in zip(batches, results, strict=True):
            want = trace_batch(prepared, pixel, sample)
            np.testing.assert_array_equal(got.radiance, want.radiance)
            np.testing.assert_array_equal(got.alpha, want.alpha)
        for future in futures:
            pool.release(future)
        assert not pool.held and len(pool.free_slots[0]) == 3
        again = pool.submit(*batches[1]).result(timeout=60)  # in a released slot
        assert len(pool.held) == 1
        np.testing.assert_array_equal(again.radiance, trace_batch(prepared, *batches[1]).radiance)
    finally:
        pool.shutdown(wait=True)


def test_without_room_for_reply_areas_results_use_the_connection(scene, monkeypatch) -> None:
    """A full /dev/shm (a container's is 64 MB) leaves no room: the render goes on, the same."""
    from ember.kernel import workers

    def no_room(self, shape, dtype):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(workers.SharedArrays, "new_file", no_room)
    settings = RenderSettings(samples=4, threads=2, batch_size=1000, seed=3)
    by_processes = render(scene, replace(settings, workers="processes"))
    by_threads = render(scene, replace(settings, workers="threads"))
    np.testing.assert_array_equal(by_processes.sum, by_threads.sum)


def test_a_cancel_ends_the_workers_at_once(scene) -> None:
    settings = RenderSettings(samples=10_000, threads=2, workers="processes", batch_size=1 << 18)
    renderer = Renderer(scene, settings)
    t0 = time.perf_counter()
    for _ in renderer.passes(should_stop=lambda: time.perf_counter() - t0 > 2.0):
        pass
    stopped = time.perf_counter()
    procs = renderer._pool.procs
    assert all(p.poll() is not None for p in procs)  # killed, not left running
    assert stopped - t0 < 2.0 + 1.0


def test_auto_traces_long_renders_of_two_threads_in_processes(scene) -> None:
    from ember.kernel.prepare import PreparedScene
    from ember.kernel.workers import PROCESS_MIN_PATHS, ThreadBatches, batch_executor

    prepared = PreparedScene(scene, RenderSettings())
    kinds = {}
    for threads, paths in ((1, 10 * PROCESS_MIN_PATHS), (2, PROCESS_MIN_PATHS - 1),
                           (2, PROCESS_MIN_PATHS), (2, None)):  # fmt: skip
        pool = batch_executor(prepared, RenderSettings(threads=threads), paths=paths)
        kinds[threads, paths] = type(pool)
        pool.shutdown(wait=False)
    assert kinds[1, 10 * PROCESS_MIN_PATHS] is ThreadBatches
    assert kinds[2, PROCESS_MIN_PATHS - 1] is ThreadBatches
    assert kinds[2, PROCESS_MIN_PATHS] is ProcessBatches
    assert kinds[2, None] is ProcessBatches
    short = RenderSettings(threads=2, time_limit=1.0)  # the start would eat half of it
    pool = batch_executor(prepared, short, paths=10 * PROCESS_MIN_PATHS)
    assert type(pool) is ThreadBatches
    pool.shutdown(wait=False)


def test_the_next_render_reuses_the_workers_and_renders_the_same_image(scene) -> None:
    settings = RenderSettings(samples=6, threads=2, batch_size=1000, seed=4, workers="processes")
    first = Renderer(scene, settings)
    for _ in first.passes():
        pass
    second = Renderer(scene, settings)
    for _ in second.passes():
        pass
    pids = [p.pid for p in first._pool.procs]
    assert [p.pid for p in second._pool.procs] == pids  # no new start
    assert all(p.poll() is None for p in second._pool.procs)  # idle, waiting for the next
    np.testing.assert_array_equal(first.film.sum, second.film.sum)
    by_threads = render(scene, replace(settings, workers="threads"))
    np.testing.assert_array_equal(second.film.sum, by_threads.sum)


def test_idle_workers_that_died_are_replaced(scene) -> None:
    settings = RenderSettings(samples=2, threads=2, batch_size=1000, workers="processes")
    first = Renderer(scene, settings)
    for _ in first.passes():
        pass
    for proc in first._pool.procs:
        proc.kill()
        proc.wait()
    again = render(scene, settings)
    assert again.count.min() == 2


def test_large_arrays_reach_the_workers_as_shared_files(scene, monkeypatch) -> None:
    """Every array over SHARE_MIN_BYTES is mapped, not pickled: with the threshold at 0, all
    of them; the image is the threads' image and the files are gone after the render."""
    from ember.kernel import workers

    made = []
    share = workers.SharedArrays.share

    def recording_share(self, value):
        out = share(self, value)
        made.append(self.folder)
        return out

    monkeypatch.setattr(workers, "SHARE_MIN_BYTES", 0)
    monkeypatch.setattr(workers.SharedArrays, "share", recording_share)
    settings = RenderSettings(samples=4, threads=2, batch_size=1000, seed=2)
    by_processes = render(scene, replace(settings, workers="processes"))
    by_threads = render(scene, replace(settings, workers="threads"))
    np.testing.assert_array_equal(by_processes.sum, by_threads.sum)
    folder = made[-1]
    assert folder is not None and not os.path.exists(folder)


def test_workers_of_a_changed_kernel_are_not_reused(scene, monkeypatch) -> None:
    from ember.kernel import workers

    settings = RenderSettings(samples=2, threads=2, batch_size=1000, workers="processes")
    first = Renderer(scene, settings)
    for _ in first.passes():
        pass
    before = [p.pid for p in first._pool.procs]
    monkeypatch.setattr(workers, "kernel_sources", lambda: ("an updated add-on",))
    second = Renderer(scene, settings)
    for _ in second.passes():
        pass
    assert not {p.pid for p in second._pool.procs} & set(before)
    assert all(p.poll() is not None for p in first._pool.procs)  # the old ones were stopped


def test_waiting_after_a_render_leaves_its_workers_to_the_next(scene) -> None:
    """passes() hands the workers back; a later wait_idle() (tools, tests) must not hand them
    back again (a second release would stop them, or leave a stray reply in their socket)."""
    settings = RenderSettings(samples=2, threads=2, batch_size=1000, workers="processes")
    first = Renderer(scene, settings)
    for _ in first.passes():
        pass
    first.wait_idle()
    second = Renderer(scene, settings)
    for _ in second.passes():
        pass
    assert [p.pid for p in second._pool.procs] == [p.pid for p in first._pool.procs]
    assert second.film.count.min() == 2


@pytest.mark.skipif(not os.path.exists("/proc/self/environ"), reason="reads /proc")
def test_workers_keep_temporaries_on_the_heap_unless_the_user_set_malloc(
    scene, monkeypatch
) -> None:
    from ember.kernel import workers

    workers._stop_idle_workers()  # fresh workers: the environment is read at their start
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "12345")
    pool = ProcessBatches(scene, RenderSettings(), workers=1)
    try:
        with open(f"/proc/{pool.procs[0].pid}/environ", "rb") as f:
            env = dict(v.split(b"=", 1) for v in f.read().split(b"\0") if b"=" in v)
    finally:
        pool.shutdown(wait=False)
        workers._stop_idle_workers()
    assert env[b"MALLOC_MMAP_THRESHOLD_"] == str(32 << 20).encode()
    assert env[b"MALLOC_TRIM_THRESHOLD_"] == b"12345"  # the user's own setting wins
