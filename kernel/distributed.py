"""Renders on a Dask cluster (dask.distributed): a frame's samples as tasks, merged exactly.

Work. A still's samples go out as tasks of sample-index ranges of every pixel (work.py's
SampleRange), a few per worker; with a noise target the pilot does too, and each later round's
per-pixel ranges go out as chunks of consecutive pixels (PixelRanges). The adaptive decisions
between rounds are the Renderer's own (`Renderer.adaptive_rounds`), made on the client from the
merged film, as one process makes them from its own. A path's numbers depend only on (pixel,
sample index, dimension, seed) (sampler.py), so the merged film is the one-process film up to
the order of its float64 additions (~1e-16 relative). The client merges results in task order,
not as they finish, so a render is deterministic whatever the timing. An animation's frames go
out whole (`submit_frame`): one task renders a frame start to end on one worker, with the very
batches of a one-process render, so its film is that render's bit for bit.

Transport. Nothing is pickled by an Ember class or function name: inside Blender the kernel is
`bl_ext.<repo>.ember.kernel`, which no worker can import. Tasks call `dask_entry.run`, sent by
value (stdlib only; `detached_entry` says how). Its arguments are plain data: the kernel's own
sources, sent once per connection and imported on each worker under a private name keyed by
their hash (so every worker runs the client's kernel, whatever is installed on it), with its
data files (the GGX tables); the scene as scene_to_wire's arrays, sent once per render and
prepared once per worker (cached by their
content hash); both are held as task results, not scattered (`Cluster.hold` says why); per
task, small dicts of settings, film layout, camera and ranges. Results are dicts of numpy
arrays: the film's accumulators of the pixels a task touched. Rejected: `Client.upload_file`
(a zip put on sys.path under a fixed name: two kernels on one cluster would clash) and a
WorkerPlugin (its class pickles by name).

Faults. Tasks are pure functions of their arguments: when a worker dies, the scheduler reruns its
tasks elsewhere, and the client takes one result per task key, so nothing is lost or counted
twice (tests/distributed). A cancel (Esc, Ctrl-C) cancels the tasks not done (`Client.cancel`)
and sets a Dask Event the running ones poll between batches (each then raises, so no partial
film is ever a result). An unreachable scheduler is one ClusterError after `CONNECT_SECONDS`.
`local:N` listens on 127.0.0.1 only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import secrets
import threading
import time
import warnings
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import dask_entry
from .film import Film, FilmLayout
from .prepare import PreparedScene
from .render import KERNEL_LAYOUT, Renderer, add_counters, update_rates
from .scene import Camera, Scene
from .settings import RenderSettings
from .tiles import TiledRender
from .work import PixelRanges, SampleRange, Work
from .workers import scene_from_wire, scene_to_wire

KERNEL_DIR = Path(__file__).resolve().parent
LOCAL_PREFIX = "local:"
# An unreachable scheduler is reported after this long (Client's own default is 30 s).
CONNECT_SECONDS = 5.0
# Tasks per worker thread in a still: more balance the load and refresh the display sooner,
# fewer cost less, since each returns the whole film (benchmarks/distributed.py measures both).
TASKS_PER_WORKER = 4
# Tasks submitted ahead of the merge, per worker thread: one running and one queued behind it,
# so no worker idles between tasks; results wait on the workers until merged in order.
INFLIGHT_PER_WORKER = 2
RESULT_POLL_SECONDS = 0.05  # how often the client checks for a cancel while it waits
CANCEL_POLL_SECONDS = 0.5  # how often a running task asks the scheduler whether to stop
# A worker holds the scene's arrays, its prepared copy (BVHs, triangle tables) and films and
# batches beside them: the scene may take at most this share of the smallest worker's memory
# limit (a margin chosen, not measured).
SCENE_MEMORY_SHARE = 0.25
PREPARED_CACHE = 2  # prepared scenes a worker keeps (a still's tiles share one)


class ClusterError(RuntimeError):
    """A cluster that cannot be reached or used, or a task that failed there, in one line."""


class SceneTooLarge(ClusterError):
    """The scene is larger than the cluster's workers can hold (the message names the limit)."""


class TaskCancelled(Exception):
    """Raised on a worker by a task told to stop: a partial film never becomes a result."""


# ---- connecting ----------------------------------------------------------------------------
def connect(address: str, timeout: float = CONNECT_SECONDS) -> Cluster:
    """A cluster: `local:N` starts N worker processes of one thread each on this machine,
    listening on 127.0.0.1 only; `tcp://HOST:PORT` (or `tls://`, with Dask's security settings
    from its configuration) joins a running scheduler that has at least one worker."""
    from distributed import Client, LocalCluster

    if address.startswith(LOCAL_PREFIX):
        count = address.removeprefix(LOCAL_PREFIX)
        if not count.isdigit() or int(count) < 1:
            raise ClusterError(f"'{address}': local:N needs a worker count N of 1 or more")
        local = LocalCluster(
            n_workers=int(count),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        return Cluster(Client(local, timeout=timeout), local)
    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(
            f"cannot reach a Dask scheduler at '{address}' within {timeout:g} s ({exc})"
        ) from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        client.close()
        raise ClusterError(f"the Dask scheduler at '{address}' has no workers") from None
    return Cluster(client)


def kernel_bundle() -> dict:
    """This kernel's sources and data files (the GGX albedo tables) as data: {"key": hash of
    them all, "files": {name: bytes}}."""
    paths = sorted([*KERNEL_DIR.glob("*.py"), *KERNEL_DIR.glob("*.npz")])
    files = {p.name: p.read_bytes() for p in paths}
    digest = hashlib.sha256()
    for name, source in files.items():
        digest.update(name.encode() + b"\0" + source + b"\0")
    return {"key": digest.hexdigest()[:16], "files": files}


# A module name no process can import (kept out of sys.modules).
ENTRY_MODULE = "_ember_dask_entry"


def detached_entry() -> Callable:
    """dask_entry.run, from its module's source executed afresh under ENTRY_MODULE. Pickle
    sends a function by reference (module and name) whenever the module is importable here,
    and distributed pickles task graphs with pickle first: dask_entry itself would go as
    `bl_ext.<repo>.ember.kernel.dask_entry.run` inside Blender and fail on every worker. Under
    a name nothing can import, pickle refuses it and distributed falls back to cloudpickle,
    which sends the functions' code by value."""
    path = Path(dask_entry.__file__)
    namespace = {"__name__": ENTRY_MODULE}
    exec(compile(path.read_text(), str(path), "exec"), namespace)
    return namespace["run"]


def wire_bytes(wire) -> int:
    """Bytes of the arrays in a nested dict of arrays and numbers (what is sent)."""
    if isinstance(wire, dict):
        return sum(wire_bytes(v) for v in wire.values())
    if isinstance(wire, np.ndarray):
        return wire.nbytes
    return 8


@dataclass(frozen=True)
class SharedScene:
    """A scene held on the cluster: its content key (the workers' cache key) and future."""

    key: str
    future: object
    nbytes: int


class Cluster:
    """A Dask client (and the LocalCluster it started, if any) with this kernel on its workers."""

    def __init__(self, client, local_cluster=None) -> None:
        self.client, self.local_cluster = client, local_cluster
        self.entry = detached_entry()
        bundle = kernel_bundle()
        self.kernel = self.hold(bundle, "ember-kernel-" + bundle["key"])

    def hold(self, data: dict, key: str):
        """A future of `data` on the cluster that survives any worker's death. Not a scatter:
        the scheduler's memory manager drops the replicas of a broadcast (ReduceReplicas), and
        scattered data whose last copy dies with its worker is lost for good, failing every
        task that needs it. As a task's result (a copy by the builtin `dict`, which pickles by
        name anywhere) it lives in the scheduler's task graph, so a lost copy is rebuilt."""
        with warnings.catch_warnings():
            # The data is in the graph on purpose; Dask warns of large graphs (over 10 MB).
            warnings.simplefilter("ignore", UserWarning)
            return self.client.submit(dict, data, key=key, pure=False)

    @property
    def address(self) -> str:
        return self.client.scheduler.address

    def worker_threads(self) -> int:
        """Tasks the cluster runs at once (its workers' threads)."""
        return max(1, sum(self.client.nthreads().values()))

    def scene_limit(self) -> tuple[int, int]:
        """(the most bytes of scene arrays a render may send, the smallest worker memory
        limit it derives from); (0, 0) when no worker has a limit."""
        limits = [w["memory_limit"] for w in self.client.scheduler_info()["workers"].values()]
        limits = [m for m in limits if m]
        if not limits:
            return 0, 0
        return int(min(limits) * SCENE_MEMORY_SHARE), min(limits)

    def share_scene(self, scene: Scene, max_bytes: int | None = None) -> SharedScene:
        """Put the scene on the cluster once for all of a render's tasks (`hold`); a scene
        too large for the workers: SceneTooLarge."""
        wire = scene_to_wire(scene)
        nbytes = wire_bytes(wire)
        limit, memory = (max_bytes, 0) if max_bytes is not None else self.scene_limit()
        if limit and nbytes > limit:
            basis = (
                f"{SCENE_MEMORY_SHARE:.0%} of the smallest worker's memory limit, "
                f"{_gb(memory)}: each worker holds the scene and its prepared copy"
                if memory
                else "the limit asked for"
            )
            raise SceneTooLarge(
                f"the scene's arrays take {_gb(nbytes)}, over the limit of {_gb(limit)} for "
                f"sending a scene to the cluster ({basis})"
            )
        from dask.base import tokenize

        key = "ember-scene-" + tokenize(wire)  # of the content: the workers' cache key
        return SharedScene(key, self.hold(wire, key), nbytes)

    def submit(self, entry: str, *args, key: str):
        """A task calling distributed.<entry>(*args) on a worker, under `key`."""
        return self.client.submit(self.entry, self.kernel, entry, *args, key=key, pure=False)

    def cancel(self, futures: list, event: str | None) -> None:
        """Cancel tasks not done, and tell the running ones to stop (`event`)."""
        from distributed import Event

        if event is not None:
            Event(event, client=self.client).set()
        if futures:
            self.client.cancel(futures)

    def close(self) -> None:
        self.kernel.release()
        self.client.close()
        if self.local_cluster is not None:
            self.local_cluster.close()

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _gb(nbytes: int) -> str:
    return f"{nbytes / 1e9:.2f} GB" if nbytes >= 1e7 else f"{nbytes / 1e6:.3f} MB"


# ---- a still, task by task ------------------------------------------------------------------
class ClusterRenderer:
    """A Renderer whose samples are traced on a cluster: `film`, `passes()`, `scene` and
    `settings` as Renderer's. `shared`: the scene already on the cluster (a tiled render's tiles
    share it); each tile's camera travels with its tasks."""

    def __init__(
        self,
        cluster: Cluster,
        scene: Scene,
        settings: RenderSettings,
        layout: FilmLayout = KERNEL_LAYOUT,
        shared: SharedScene | None = None,
        tasks_per_worker: int = TASKS_PER_WORKER,
    ) -> None:
        self.cluster, self.scene, self.settings = cluster, scene, settings
        self.decisions = Renderer(scene, settings, layout=layout)  # never traces: no BVH here
        self.shared = shared if shared is not None else cluster.share_scene(scene)
        self.tasks_per_worker = tasks_per_worker
        self.cancel_event = "ember-cancel-" + secrets.token_hex(8)
        # What every task of this render sends (the worker's Renderer, one thread per task).
        self.task_args = (
            self.shared.key,
            self.shared.future,
            dataclasses.asdict(scene.camera),
            dataclasses.asdict(replace(settings, threads=1, workers="threads", time_limit=0.0)),
            dataclasses.asdict(self.film.layout),
        )

    @property
    def film(self) -> Film:
        return self.decisions.film

    @property
    def pilot_half(self) -> Film | None:
        return self.decisions.pilot_half

    def passes(self, should_stop: Callable[[], bool] | None = None) -> Iterator[Film]:
        """Submit tasks and merge their films in order, yielding the film after each merge."""
        st = self.settings
        run = _TaskRun(self, should_stop, st.time_limit)
        tasks = self.cluster.worker_threads() * self.tasks_per_worker
        pixels = self.film.count.size
        try:
            if self.decisions.adaptive:
                for work in self.decisions.adaptive_rounds(run.stopped):
                    yield from run.trace(_as_tasks(work, pixels, tasks))
                    if run.ended_early:
                        break
            else:
                yield from run.trace(SampleRange(pixels, 0, st.samples).split(tasks))
        finally:
            run.close()
        self.film.stats["rel_rmse_estimate"] = self.film.relative_rmse_estimate()

    def wait_idle(self) -> None:
        """Nothing runs on after passes() ends: its tasks were cancelled (Renderer's API)."""


def _as_tasks(work: PixelRanges, pixels: int, tasks: int) -> list[Work]:
    """A round's work in about `tasks` pieces: a round giving every pixel the same range
    (the pilot) by sample ranges of every pixel, others by runs of consecutive pixels."""
    same = work.pixels.size == pixels and pixels > 0
    if same and (work.start == work.start[0]).all() and (work.count == work.count[0]).all():
        start = int(work.start[0])
        return SampleRange(pixels, start, start + int(work.count[0])).split(tasks)
    return work.split(tasks)


class _TaskRun:
    """The tasks of one render: submitted a window ahead, merged in order, cancelled at the end
    if not done (a cancel, the time limit, an error, the caller leaving the loop)."""

    def __init__(self, renderer: ClusterRenderer, should_stop, time_limit: float) -> None:
        self.renderer, self.should_stop = renderer, should_stop
        self.cluster = renderer.cluster
        self.t0 = time.perf_counter()
        self.deadline = self.t0 + time_limit if time_limit else None
        self.window = self.cluster.worker_threads() * INFLIGHT_PER_WORKER
        self.pending: deque = deque()
        self.merged: set[str] = set()
        self.ended_early = False
        self.count = 0
        stats = renderer.film.stats
        stats.update(cluster_tasks=0, cluster_bytes=0, cluster_task_seconds=0.0)

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def stopped(self) -> bool:
        """A cancel, or the time limit (then noted in the film's stats)."""
        if self.out_of_time():
            self.renderer.film.stats["time_limit_reached"] = True
            return True
        return self.should_stop is not None and bool(self.should_stop())

    def trace(self, works: list[Work]) -> Iterator[Film]:
        """Trace `works` and merge each result in order; stops early on stopped()."""
        todo = iter(works)
        self._submit(todo)
        while self.pending:
            result = task_result(self.pending[0], self.stopped)
            if result is None:
                self.ended_early = True
                return
            future = self.pending.popleft()
            self._submit(todo)  # keep the workers busy while this one merges
            self._merge(future.key, result)
            yield self.renderer.film

    def _submit(self, todo) -> None:
        while len(self.pending) < self.window and not self.out_of_time():
            work = next(todo, None)
            if work is None:
                return
            key = f"ember-trace-{self.renderer.cancel_event[13:]}-{self.count}"
            self.count += 1
            args = (*self.renderer.task_args, work_to_wire(work), self.renderer.cancel_event)
            self.pending.append(self.cluster.submit("trace_task", *args, key=key))

    def _merge(self, key: str, result: dict) -> None:
        """Add a task's film once: a key merged before is never merged again."""
        if key in self.merged:
            return
        self.merged.add(key)
        r = self.renderer
        r.film.add(result["film"], result["lo"])
        if r.pilot_half is not None:
            r.pilot_half.add(result["pilot_half"], result["lo"])
        s = r.film.stats
        add_counters(s, result["samples"], result["rejected"], result["rays"], result["passes"])
        s["cluster_tasks"] += 1
        s["cluster_bytes"] += wire_bytes(result["film"]) + wire_bytes(result["pilot_half"] or {})
        s["cluster_task_seconds"] += result["seconds"]
        update_rates(s, r.film.count.size, time.perf_counter() - self.t0)

    def close(self) -> None:
        """Cancel what is still out (nothing after a complete render)."""
        if self.pending:
            self.cluster.cancel(list(self.pending), self.renderer.cancel_event)
            self.pending.clear()


def task_result(future, stopped: Callable[[], bool]):
    """The task's result, or None as soon as stopped() (polled every RESULT_POLL_SECONDS);
    ClusterError if the task failed (its exception, or its workers dying too often). It waits
    on a done-callback, not on `future.result(timeout=...)`: polled that way under load,
    distributed's sync() now and then raised UnboundLocalError instead of a TimeoutError."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    while not done.wait(RESULT_POLL_SECONDS):
        if stopped():
            return None
    try:
        return future.result()
    except Exception as exc:
        message = f"a task failed on the cluster: {type(exc).__name__}: {exc}"
        raise ClusterError(message) from exc


def work_to_wire(work: Work) -> dict:
    if isinstance(work, SampleRange):
        return {"pixels": work.pixels, "start": work.start, "stop": work.stop}
    # int32 pixels and uint32 ranges: 12 bytes a pixel of a round, not 24.
    return {
        "pixels": work.pixels.astype(np.int32),
        "start": work.start.astype(np.uint32),
        "count": work.count.astype(np.uint32),
    }


def work_from_wire(wire: dict) -> Work:
    if "stop" in wire:
        return SampleRange(int(wire["pixels"]), int(wire["start"]), int(wire["stop"]))
    return PixelRanges(*(wire[k].astype(np.int64) for k in ("pixels", "start", "count")))


# ---- tiles ---------------------------------------------------------------------------------
@dataclass
class ClusterTiledRender(TiledRender):
    """TiledRender with each tile's samples traced on `cluster`: the scene is sent once
    (no BVH is built here) and every tile's tasks send only the tile's camera."""

    cluster: Cluster | None = None

    def _prepare(self) -> None:
        self.shared = self.cluster.share_scene(self.scene)

    def _renderer(self, camera: Camera, settings: RenderSettings) -> ClusterRenderer:
        scene = replace(self.scene, camera=camera)
        return ClusterRenderer(self.cluster, scene, settings, self.layout, shared=self.shared)


# ---- an animation's frames, each one task ---------------------------------------------------
def submit_frame(
    cluster: Cluster, scene: Scene, settings: RenderSettings, layout: FilmLayout, tile_size: int
):
    """A task rendering the whole frame on one worker, tile by tile as TiledRender does here
    (with the same settings, so the same batches); `frame_films` reads its result."""
    key = "ember-frame-" + secrets.token_hex(8)
    # The scene goes inside the task (Cluster.hold says why not a scatter); it lives exactly
    # as long as the task.
    args = (scene_to_wire(scene), dataclasses.asdict(replace(settings, workers="threads")))
    return cluster.submit("frame_task", *args, dataclasses.asdict(layout), tile_size, key=key)


def frame_films(result: dict) -> list[tuple[tuple, Film]]:
    """(crop, film) of each tile of a frame task's result, in the order they were rendered."""
    out = []
    for crop, layout, parts, stats in result["tiles"]:
        film = Film(crop[3], crop[2], FilmLayout(**layout))
        film.add(parts)
        film.stats.update(stats)
        out.append((tuple(crop), film))
    return out


# ---- on the workers -------------------------------------------------------------------------
_PREPARED: OrderedDict = OrderedDict()


def prepared_scene(scene_key: str, wire: dict, settings: RenderSettings) -> PreparedScene:
    """This worker's prepared copy of a scene held on the cluster, built once per scene and
    settings."""
    key = (scene_key, tuple(sorted(dataclasses.asdict(settings).items())))
    if key not in _PREPARED:
        _PREPARED[key] = PreparedScene(scene_from_wire(wire), settings)
        while len(_PREPARED) > PREPARED_CACHE:
            _PREPARED.popitem(last=False)
    _PREPARED.move_to_end(key)
    return _PREPARED[key]


def trace_task(scene_key, wire, camera, settings, layout, work, cancel_event) -> dict:
    """A worker's task: trace `work` of the scene seen through `camera`; the film's
    accumulators of the pixels it touched and its counters."""
    t0 = time.perf_counter()
    st = RenderSettings(**settings)
    prepared = prepared_scene(scene_key, wire, st).with_camera(Camera(**camera))
    result = trace_work(prepared, FilmLayout(**layout), work_from_wire(work), _poll(cancel_event))
    result["seconds"] = time.perf_counter() - t0
    return result


def trace_work(
    prepared: PreparedScene,
    layout: FilmLayout,
    work: Work,
    should_stop: Callable[[], bool] | None = None,
) -> dict:
    """Trace exactly `work` into a fresh film (and the pilot's odd half, with a noise target):
    their accumulators over work.window, with the counters. TaskCancelled if stopped first."""
    renderer = Renderer(prepared.scene, prepared.settings, prepared=prepared, layout=layout)
    for _ in renderer.passes(should_stop, work=work):
        pass
    s = renderer.film.stats
    if s["samples"] != work.total:
        raise TaskCancelled(f"stopped after {s['samples']} of {work.total} samples")
    lo, hi = work.window
    half = renderer.pilot_half
    return {
        "lo": lo,
        "film": _copies(renderer.film.window(lo, hi)),
        "pilot_half": None if half is None else _copies(half.window(lo, hi)),
        "samples": s["samples"],
        "rejected": s["rejected_samples"],
        "rays": dict(s["rays"]),
        "passes": s["passes"],
    }


def _copies(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Copies of a film's window: a view would pickle with the whole film behind it."""
    return {k: v.copy() for k, v in arrays.items()}


def frame_task(wire, settings, layout, tile_size) -> dict:
    """A worker's task: a whole frame, tile by tile; each tile's crop, accumulators, stats."""
    scene, st = scene_from_wire(wire), RenderSettings(**settings)
    tiled = TiledRender(scene, st, tile_size, FilmLayout(**layout))
    tiles = []
    for tile in tiled.tiles():
        for _ in tile.passes():
            pass
        layout = dataclasses.asdict(tile.film.layout)  # with what the stopping rules added
        stats = _plain_stats(tile.film.stats)
        tiles.append((tile.crop, layout, tile.film.accumulators(), stats))
    return {"tiles": tiles}


def _plain_stats(stats: dict) -> dict:
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in stats.items()}


def _poll(event_name: str | None) -> Callable[[], bool] | None:
    """should_stop for a task: whether the render's cancel Event is set, asked of the
    scheduler at most every CANCEL_POLL_SECONDS (the renderer polls every 50 ms)."""
    if event_name is None:
        return None
    from distributed import Event

    event = Event(event_name)
    last = [time.monotonic()]

    def stop() -> bool:
        now = time.monotonic()
        if now - last[0] < CANCEL_POLL_SECONDS:
            return False
        last[0] = now
        return event.is_set()

    return stop
