"""Where batches are traced: threads of this process, or worker processes.

Threads share one prepared scene. numpy and Embree release the GIL inside their loops, but the
Python between those calls holds it: 26% of a batch on the Cornell box (py-spy --gil), which
caps threads near 1 / 0.26 = 3.8x one thread whatever the core count. A worker process holds
its own copy of the scene and is limited by cores and memory bandwidth only.

Workers are plain interpreters started with `sys.executable` (Python under the bpy module,
Blender's bundled Python inside Blender and in `blender -b`), running a bootstrap that imports
this kernel package from its folder under a private name: inside Blender the add-on's package
(bl_ext.<repo>.ember) exists only in Blender's own interpreter, so nothing is pickled by class
or function name. Parent and workers exchange plain arrays over a localhost connection: the
scene's fields once per render, then batches of (pixel, sample) and their results. Workers
outlive a render that ends with nothing in flight and serve the next one (WorkerProcesses).
"""

from __future__ import annotations

import atexit
import ctypes
import dataclasses
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing.connection import Client, Connection, answer_challenge, deliver_challenge
from pathlib import Path

import numpy as np

from . import scene as scene_module
from .integrator import BatchResult, trace_batch, trace_batches
from .prepare import PreparedScene
from .settings import RenderSettings
from .vec import is_run

KERNEL_DIR = Path(__file__).resolve().parent
_PRIVATE_NAME = "_ember_worker_kernel"
_BOOTSTRAP = f"""
import importlib.util, sys
kernel, address, key = sys.argv[1], sys.argv[2], bytes.fromhex(sys.argv[3])
spec = importlib.util.spec_from_file_location(
    "{_PRIVATE_NAME}", kernel + "/__init__.py", submodule_search_locations=[kernel])
module = importlib.util.module_from_spec(spec)
sys.modules["{_PRIVATE_NAME}"] = module
spec.loader.exec_module(module)
from {_PRIVATE_NAME}.workers import serve
host, port = address.rsplit(":", 1)
serve((host, int(port)), key)
"""
START_SECONDS = 60.0  # a worker that has not connected by then failed to start
# glibc malloc settings of the workers (other C libraries ignore them). By default an array
# over 128 kB (most of a bounce's temporaries: 32k lanes of float32) may come from a fresh mmap
# whose every page faults on first use: 3,600 faults a batch on the Cornell box, about 5% of a
# worker's CPU. Kept on the heap below 32 MB (the default's own ceiling) and not trimmed back
# below 128 MB free, they fault 20x less; the heap is trimmed when a render ends (serve).
WORKER_MALLOC = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(128 << 20)}
STOP_SECONDS = 2.0  # a worker asked to stop that has not left by then is killed


# What batches report beyond radiance and alpha, as trace_batch's arguments after the work:
# (rays per path, denoising features, the camera hit's depth, its normal).
Tracked = tuple[bool, bool, bool, bool]
TRACK_ALL: Tracked = (True, True, True, True)


class ThreadBatches:
    """Batches traced by threads sharing the prepared scene."""

    def __init__(self, prepared: PreparedScene, threads: int, track: Tracked = TRACK_ALL) -> None:
        self.prepared, self.track = prepared, track
        self.pool = ThreadPoolExecutor(threads)
        self.in_flight = threads  # batches the renderer keeps in flight: one per thread

    def submit(self, pixel, sample) -> Future:
        return self.pool.submit(trace_batch, self.prepared, pixel, sample, *self.track)

    def release(self, future: Future) -> None:
        """Nothing to give back: a thread's result is its own arrays."""

    def shutdown(self, wait: bool) -> None:
        # Never wait for batches still tracing unless asked: a cancel returns within one poll;
        # they finish in the background holding their own references to the prepared scene.
        self.pool.shutdown(wait=wait, cancel_futures=True)


class WorkerProcesses:
    """Started and connected worker interpreters, kept between renders: a render's processes
    go back to `_IDLE` when it ends with nothing in flight, so the next render (an animation's
    next frame, another F12) skips the start. A worker leaves by itself after IDLE_SECONDS
    without a message; the parent reuses one only well within that time."""

    def __init__(self, count: int) -> None:
        key = secrets.token_bytes(16)
        server = socket.create_server(("127.0.0.1", 0))  # localhost only
        server.settimeout(START_SECONDS)
        host, port = server.getsockname()[:2]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        for name, value in WORKER_MALLOC.items():
            env.setdefault(name, value)
        argv = [sys.executable, "-c", _BOOTSTRAP, str(KERNEL_DIR), f"{host}:{port}", key.hex()]
        self.procs = [subprocess.Popen(argv, env=env) for _ in range(count)]
        self.conns: list[Connection] = []
        try:
            for _ in range(count):
                self.conns.append(_accept(server, key, self.procs))
        except BaseException:
            self.kill()
            raise
        finally:
            server.close()
        self.idle_since = time.monotonic()
        self.sources = kernel_sources()

    @property
    def count(self) -> int:
        return len(self.procs)

    def reusable(self, count: int) -> bool:
        """Alive, this many, idle for well under the workers' own timeout, and running the
        kernel as it is on disk (an updated add-on gets new workers)."""
        fresh = time.monotonic() - self.idle_since < REUSE_SECONDS
        alive = all(p.poll() is None for p in self.procs)
        return fresh and alive and self.count == count and self.sources == kernel_sources()

    def stop(self) -> None:
        """Ask the workers to leave, and wait for them (a worker that does not leave within
        STOP_SECONDS is killed: Blender's exit never hangs on one)."""
        for conn in self.conns:
            try:
                conn.send(("stop",))
            except OSError:
                pass
        for proc in self.procs:
            try:
                proc.wait(timeout=STOP_SECONDS)
            except subprocess.TimeoutExpired:
                proc.kill()
        self._reap()

    def kill(self) -> None:
        """End the workers now (whatever they are tracing)."""
        for proc in self.procs:
            proc.kill()
        self._reap()

    def _reap(self) -> None:
        for proc in self.procs:
            proc.wait()
        for conn in self.conns:
            conn.close()


def kernel_sources() -> tuple:
    """What identifies the kernel a worker imports: its files' names, sizes and times."""
    files = []
    for path in sorted(KERNEL_DIR.iterdir()):
        if path.suffix in (".py", ".npz"):
            st = path.stat()
            files.append((path.name, st.st_size, st.st_mtime_ns))
    return tuple(files)


IDLE_SECONDS = 600.0  # a worker with no message for this long leaves
REUSE_SECONDS = IDLE_SECONDS - 60.0  # the parent reuses idle workers only before this
_IDLE: list[WorkerProcesses] = []  # at most one set, waiting for the next render
_IDLE_LOCK = threading.Lock()


def _acquire(count: int) -> WorkerProcesses:
    """Idle workers of this count if there are any fit to reuse, else new ones."""
    with _IDLE_LOCK:
        idle = _IDLE.pop() if _IDLE else None
    if idle is not None:
        if idle.reusable(count):
            return idle
        idle.stop()
    return WorkerProcesses(count)


def _release(workers: WorkerProcesses) -> None:
    """Keep workers that are done (nothing in flight) for the next render."""
    workers.idle_since = time.monotonic()
    with _IDLE_LOCK:
        previous = _IDLE.pop() if _IDLE else None
        _IDLE.append(workers)
    if previous is not None:
        previous.stop()


@atexit.register
def _stop_idle_workers() -> None:
    with _IDLE_LOCK:
        idle = list(_IDLE)
        _IDLE.clear()
    for workers in idle:
        workers.stop()


class ProcessBatches:
    """Batches traced by worker processes, each with its own prepared scene. Up to `depth`
    batches per worker are sent ahead (the renderer keeps `in_flight` of them in flight): with
    the next batch already waiting in its connection, a worker goes straight on from one batch
    to the next instead of idling while the parent receives, splats and sends (5-12% of a
    worker's time on the Cornell box with one batch each). A batch's radiance and alpha come
    back through the worker's reply area, slots of shared memory (ReplyArea), instead
    of the connection: 1.5 MB of radiance a batch cost the parent 2.3 ms to receive and
    unpickle, a copy out of the slot 0.2. A result's radiance and alpha stay views of its slot
    until the renderer has added them to the film and calls `release` (the copy out took the
    parent 0.85 ms a batch of 65536 while both workers traced): each worker has a slot more than
    `depth` for the result being added, and a batch sent when none is free replies through the
    connection."""

    def __init__(
        self,
        scene,
        settings: RenderSettings,
        workers: int,
        track: Tracked = TRACK_ALL,
        depth: int = 2,
    ):
        self.track = track
        self.workers = _acquire(workers)
        self.procs, self.conns = self.workers.procs, self.workers.conns
        self.shared = SharedArrays()
        try:
            wire = self.shared.share(scene_to_wire(scene))
            slots = depth + 1  # one more for the result being added to the film (release)
            self.replies = [ReplyArea(self.shared, slots, settings.batch_size) for _ in self.conns]
            for conn, reply in zip(self.conns, self.replies, strict=True):
                conn.send(("scene", wire, dataclasses.asdict(settings), reply.description))
        except BaseException:
            self.workers.kill()
            self.shared.remove()
            raise
        self.depth = depth
        self.in_flight = workers * depth
        self.queue: deque = deque()
        self.lock = threading.Lock()
        self.failed = self.closed = False
        # Per worker, the (future, pixel, sample, slot) it was sent, oldest (the one tracing)
        # first, and the slots of its reply area that neither a batch in flight nor a result
        # not yet released uses; the (worker, slot) of each result not yet released.
        self.pending: list[deque] = [deque() for _ in range(workers)]
        self.free_slots: list[deque] = [deque(range(slots)) for _ in range(workers)]
        self.held: dict[Future, tuple[int, int]] = {}
        self.readers = [
            threading.Thread(target=self._read, args=(k,), daemon=True) for k in range(workers)
        ]
        for reader in self.readers:
            reader.start()

    def submit(self, pixel, sample) -> Future:
        future: Future = Future()
        with self.lock:
            self.queue.append((future, pixel, sample))
            self._dispatch()
        return future

    def _dispatch(self) -> None:
        """Send queued batches to the workers with the fewest pending, up to `depth` each."""
        while self.queue:
            k = min(range(len(self.pending)), key=lambda w: len(self.pending[w]))
            if len(self.pending[k]) >= self.depth:
                return
            future, pixel, sample = self.queue.popleft()
            if not future.set_running_or_notify_cancel():
                continue
            slot = self.free_slots[k].popleft() if self.free_slots[k] else None
            self.pending[k].append((future, pixel, sample, slot))
            self.conns[k].send(("batch", pack(pixel), pack(sample), slot, *self.track))

    def _read(self, k: int) -> None:
        """Results of worker k until it acknowledges a release, or fails."""
        conn = self.conns[k]
        while True:
            try:
                reply = conn.recv()
            except (EOFError, OSError):
                reply = RuntimeError("an Ember worker process ended")
            if isinstance(reply, str):  # RELEASED: the worker dropped the scene
                return
            if not isinstance(reply, Exception):
                reply = self.replies[k].collect(reply)  # views of the slot until released
            with self.lock:
                pending = self.pending[k]
                future, pixel, sample, slot = pending.popleft() if pending else (None,) * 4
                if isinstance(reply, Exception):
                    self.failed = True
                    failed_too = list(pending)
                    pending.clear()
                else:
                    if future is not None and slot is not None:
                        self.held[future] = (k, slot)
                    self._dispatch()  # into another slot: this one is read until released
            if future is not None:
                if isinstance(reply, Exception):
                    future.set_exception(reply)
                else:
                    future.set_result(BatchResult(pixel, sample, *map(unpack, reply[:-1])))
            if isinstance(reply, Exception):
                for later, *_ in failed_too:  # sent after it: this worker will not answer
                    later.set_exception(reply)
                return

    def release(self, future: Future) -> None:
        """The result of `future` has been read: its slot may take another batch's reply (its
        radiance and alpha, views of the slot, change then)."""
        with self.lock:
            held = self.held.pop(future, None)
            if held is not None:
                self.free_slots[held[0]].append(held[1])
                self._dispatch()

    def shutdown(self, wait: bool) -> None:
        """Stop tracing: let the batches in flight finish (wait) or end them now (killing the
        workers). Workers left with nothing to do are kept for the next render. Once only:
        after it, the workers are another render's or gone."""
        if self.closed:
            return
        self.closed = True
        with self.lock:
            for future, _, _ in self.queue:
                future.cancel()
            self.queue.clear()
            busy = any(self.pending)
        if (busy and not wait) or self.failed:
            self.workers.kill()
            self.shared.remove()
            return
        for conn in self.conns:
            try:
                conn.send(("release",))
            except OSError:
                self.failed = True
        for reader in self.readers:
            reader.join()
        if self.failed:
            self.workers.kill()
        else:
            _release(self.workers)
        self.shared.remove()  # the workers have dropped their maps


def _accept(server: socket.socket, key: bytes, procs) -> Connection:
    """The next worker's authenticated connection (the handshake of multiprocessing's
    Listener.accept); a clear error if the workers do not start."""
    try:
        sock, _ = server.accept()
    except OSError as exc:
        codes = [p.poll() for p in procs]
        raise RuntimeError(f"Ember: worker processes failed to start (exit codes {codes})") from exc
    sock.settimeout(None)
    _no_delay(sock)
    conn = Connection(sock.detach())
    deliver_challenge(conn, key)
    answer_challenge(conn, key)
    return conn


def _no_delay(sock: socket.socket) -> None:
    """Send small messages at once (TCP_NODELAY). With Nagle's algorithm a batch's few hundred
    bytes waited for the ACK of the message before, which Linux delays up to 40 ms: every
    render's first batches reached the workers 40 ms late (measured), replies too."""
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


RELEASED = "released"  # a worker's reply to "release"
# A worker traces up to this many of the batches waiting in its connection in one wavefront
# (integrator.trace_batches): one batch's last paths then go on beside the next one's first.
TOGETHER = 2


def serve(address, key: bytes) -> None:
    """A worker's loop: a scene, its batches, a release; again for the next render, until told
    to stop, the parent leaves or IDLE_SECONDS pass without a message."""
    conn = Client(address, authkey=key)
    with socket.socket(fileno=os.dup(conn.fileno())) as sock:  # the same socket, one more fd
        _no_delay(sock)
    prepared = reply = None
    held = None  # a message read while looking for batches to trace together
    try:
        while held is not None or conn.poll(IDLE_SECONDS):
            message, held = (held, None) if held is not None else (conn.recv(), None)
            if message[0] == "stop":
                return
            if message[0] == "scene":
                prepared = _prepared(*message[1:3])
                reply = ReplyArea.mapped(message[3])
            elif message[0] == "release":
                prepared = reply = None  # the scene's memory goes back before the next render
                _trim_heap()
                conn.send(RELEASED)
            else:
                batches = [message]
                while len(batches) < TOGETHER and conn.poll(0):
                    message = conn.recv()
                    if message[0] != "batch":
                        held = message
                        break
                    batches.append(message)
                for answer in _traced(prepared, reply, batches):
                    conn.send(answer)
    except (EOFError, OSError):
        return  # the parent has gone


def _trim_heap() -> None:
    """Give the heap's free memory back to the system (glibc's malloc_trim; elsewhere
    nothing): an idle worker holds only what it uses (WORKER_MALLOC keeps up to 128 MB free
    on the heap while it renders)."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (AttributeError, OSError):
        pass


def _prepared(wire, settings: dict) -> PreparedScene:
    """The render's scene, prepared (its large arrays mapped: SharedArrays)."""
    return PreparedScene(scene_from_wire(unshare(wire)), RenderSettings(**settings))


def _traced(prepared: PreparedScene, reply: np.ndarray | None, messages: list) -> list:
    """The answers to batch messages traced together (trace_batches): per batch, its result
    as plain fields, its radiance and alpha written to slot `slot` of the reply area (or sent
    along if they do not fit), then the slot; or the one error to re-raise in the parent."""
    track = messages[0][4:]
    try:
        batches = [(unpack(pixel), unpack(sample)) for _, pixel, sample, *_ in messages]
        results = trace_batches(prepared, batches, *track)
    except Exception as exc:  # noqa: BLE001 - the parent re-raises it for the batch
        return [RuntimeError(f"{type(exc).__name__}: {exc}")]
    return [_answer(res, reply, m[3]) for res, m in zip(results, messages, strict=True)]


def _answer(res: BatchResult, reply: np.ndarray | None, slot: int | None) -> tuple:
    # All but the work items, which the parent keeps: a fifth less to send.
    fields = [getattr(res, f.name) for f in dataclasses.fields(res)[2:]]
    n = res.radiance.shape[0]
    if reply is not None and slot is not None and 4 * n <= reply.shape[1]:
        radiance, alpha = slot_parts(reply[slot], n)
        radiance[...] = res.radiance
        alpha[...] = res.alpha
        fields[0] = fields[1] = (_IN_REPLY, n)
    return (*map(pack, fields), slot)


# ---- batches on the wire -------------------------------------------------------------------
_INT32_MAX = np.iinfo(np.int32).max


# A packed array is a plain tuple (the two sides import the kernel under different names, so
# nothing goes by class): (_PACKED, kind, first, shape, dtype, data) for a run first, first + 1,
# ... ("run"), one value repeated ("same", data its one element: a uniform batch's sample index,
# the alpha of paths that all hit), or int64 indices sent as int32 ("int32", in data).
_PACKED = "__ember_packed__"


def pack(value):
    """A batch's array in as few bytes as it exactly takes (unpack restores it bit for bit):
    a batch of a uniform render is a run of pixels at one sample index, 1 MB as int64."""
    if not isinstance(value, np.ndarray) or value.size < 2 or value.dtype.itemsize > 8:
        return value
    flat = value.reshape(-1)
    first = flat[0]
    if value.dtype == np.int64 and value.ndim == 1 and is_run(flat):
        return (_PACKED, "run", int(first), value.shape, "int64", None)
    bits = flat.view(f"u{value.dtype.itemsize}")  # bit for bit: -0.0 is not 0.0
    # The whole-array test only where the first two pass it (most arrays fail at once).
    if bits[1] == bits[0] and (bits == bits[0]).all():  # kept as an array of one: NaNs too
        return (_PACKED, "same", 0, value.shape, value.dtype.str, flat[:1].copy())
    if value.dtype == np.int64 and 0 <= flat.min() and flat.max() <= _INT32_MAX:
        return (_PACKED, "int32", 0, value.shape, "int64", value.astype(np.int32))
    return value


def unpack(value):
    """The array `pack` made `value` from."""
    if not (isinstance(value, tuple) and len(value) == 6 and value[0] == _PACKED):
        return value
    _, kind, first, shape, dtype, data = value
    if kind == "run":
        return np.arange(first, first + shape[0], dtype=dtype)
    if kind == "same":
        return np.repeat(data, int(np.prod(shape))).reshape(shape)
    return data.astype(dtype)


# ---- large arrays, shared ------------------------------------------------------------------
SHARE_MIN_BYTES = 1 << 20  # arrays this large go to workers as mapped files, not pickles
_SHARED_KEY = "__ember_shared__"


class SharedArrays:
    """A scene's large arrays written once to files that every worker maps copy-on-write
    (np.memmap), so N workers add no copy of an 8K image or a large mesh and nothing large is
    pickled. Files go to /dev/shm where it exists (memory, not disk), else the temporary folder;
    they are removed once the workers are done with the render."""

    def __init__(self) -> None:
        self.folder: str | None = None

    def share(self, value):
        """`value` (nested dicts, lists and tuples of arrays) with its large arrays replaced by
        descriptions of their files."""
        if isinstance(value, dict):
            return {k: self.share(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return type(value)(self.share(v) for v in value)
        if isinstance(value, np.ndarray) and value.size and value.nbytes >= SHARE_MIN_BYTES:
            path = self._next_path()
            value.tofile(path)  # C order, whatever the array's layout
            return {_SHARED_KEY: path, "dtype": value.dtype.str, "shape": value.shape}
        return value

    def new_file(self, shape: tuple, dtype) -> np.memmap:
        """A zeroed array in a new file of the folder, mapped read-write. Its space is reserved
        first where the system can (OSError if there is none): a write to a mapped page of a
        full /dev/shm would kill the process with SIGBUS instead of raising."""
        path = self._next_path()
        size = int(np.prod(shape)) * np.dtype(dtype).itemsize
        with open(path, "wb") as f:
            if hasattr(os, "posix_fallocate"):
                os.posix_fallocate(f.fileno(), 0, size)
            else:
                f.truncate(size)
        return np.memmap(path, np.dtype(dtype), "r+", shape=shape)

    def _next_path(self) -> str:
        if self.folder is None:
            shm = "/dev/shm" if os.path.isdir("/dev/shm") else None
            self.folder = tempfile.mkdtemp(prefix="ember-", dir=shm)
        return os.path.join(self.folder, f"{len(os.listdir(self.folder))}.bin")

    def remove(self) -> None:
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None


def unshare(value):
    """The inverse of SharedArrays.share, in a worker: files mapped copy-on-write."""
    if isinstance(value, dict):
        if _SHARED_KEY in value:
            shape = tuple(value["shape"])
            return np.memmap(value[_SHARED_KEY], np.dtype(value["dtype"]), "c", shape=shape)
        return {k: unshare(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(unshare(v) for v in value)
    return value


_IN_REPLY = "__ember_in_reply_area__"  # a result field left in the reply area: (_IN_REPLY, rows)


class ReplyArea:
    """A worker's radiance and alpha replies: `slots` rows of 4 x capacity float64 in one
    shared file (SharedArrays' folder, removed with it). The parent gives each batch it sends a
    free slot; the worker writes the batch's radiance and alpha there (alpha through the
    connection took 1.4% of a worker's time on the Cornell box, whose front is open) and
    replies with the slot; the parent reads them there until it releases the slot. A slot
    holds an (n, 3) C-ordered radiance, then, from 3 x capacity on, the alpha (slot_parts):
    numpy's loops over a strided (n, 3) view, 3 elements each, took 4x as long to add to
    the film or square."""

    def __init__(self, shared: SharedArrays, slots: int, capacity: int) -> None:
        try:
            self.array = shared.new_file((slots, 4 * capacity), np.float64)
        except OSError:  # no room (a container's small /dev/shm): results use the connection
            self.array = None
        a = self.array
        self.description = None if a is None else {"path": a.filename, "shape": a.shape}

    @staticmethod
    def mapped(description: dict | None) -> np.ndarray | None:
        """The worker's view of a reply area (writable: the parent reads what it writes)."""
        if description is None:
            return None
        return np.memmap(description["path"], np.float64, "r+", shape=tuple(description["shape"]))

    def collect(self, reply: tuple) -> tuple:
        """A worker's reply with its radiance and alpha as views of the slot it names (plain
        ndarrays, not memmaps), valid until the slot takes another batch's reply."""
        field = reply[0]
        if not (isinstance(field, tuple) and len(field) == 2 and field[0] == _IN_REPLY):
            return reply
        radiance, alpha = slot_parts(np.asarray(self.array[reply[-1]]), field[1])
        return (radiance, alpha, *reply[2:])


def slot_parts(row: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The (n, 3) radiance and (n,) alpha views of a reply slot's row (ReplyArea)."""
    capacity = row.shape[0] // 4
    return row[: 3 * n].reshape(n, 3), row[3 * capacity : 3 * capacity + n]


# ---- the scene as plain data ----------------------------------------------------------------
_PARTS = ("camera", "mesh", "materials", "area_lights", "point_lights", "sun_lights")


def scene_to_wire(scene) -> dict:
    """The Scene as nested dicts of arrays and numbers (no kernel classes in the pickle)."""
    wire = {name: dataclasses.asdict(getattr(scene, name)) for name in _PARTS}
    wire["world_radiance"] = scene.world_radiance
    env = scene.environment
    wire["environment"] = None if env is None else dataclasses.asdict(env)
    return wire


def scene_from_wire(wire: dict):
    """The Scene scene_to_wire describes, built (and validated) with this kernel's classes."""
    classes = {f.name: f.type for f in dataclasses.fields(scene_module.Scene)}
    wire = {**wire, "materials": dict(wire["materials"])}
    closures = wire["materials"].get("closures")  # asdict made the nested table a dict too
    if isinstance(closures, dict):
        wire["materials"]["closures"] = scene_module.Closures(**closures)
    parts = {
        name: getattr(scene_module, classes[name].split(".")[-1])(**wire[name]) for name in _PARTS
    }
    env = wire.get("environment")
    environment = None if env is None else scene_module.Environment(**env)
    return scene_module.Scene(
        **parts, world_radiance=wire["world_radiance"], environment=environment
    )


# "auto" traces in worker processes when at least two batches run at once and the render is
# long enough to repay their start (a quarter of a second: a fresh interpreter imports numpy and
# Embree and builds its own BVH). Threads share the GIL for the Python between numpy calls:
# measured on the Cornell box (2 cores), two threads trace 1.0-1.3x one thread, two processes
# 1.7-1.8x. PROCESS_MIN_PATHS is about a second of one core's tracing; a time limit shorter
# than PROCESS_MIN_SECONDS keeps threads too (the start would take a good part of it).
PROCESS_MIN_PATHS = 1 << 19
PROCESS_MIN_SECONDS = 2.0


def batch_executor(
    prepared: PreparedScene,
    settings: RenderSettings,
    track: Tracked = TRACK_ALL,
    paths: int | None = None,
):
    """Threads or worker processes for the renderer's batches (settings.workers), reporting
    what `track` asks for; paths: how many the render traces at most (None: unknown, taken as
    many)."""
    processes = settings.workers == "processes" or (
        settings.workers == "auto"
        and settings.threads >= 2
        and (paths is None or paths >= PROCESS_MIN_PATHS)
        and not 0 < settings.time_limit < PROCESS_MIN_SECONDS
    )
    if processes:
        # Under a time limit the batches in flight at its end are dropped (a render's tiles)
        # or waited for (the kernel's own loop): one each is lost or waited for. Otherwise two
        # for each batch a worker traces together, so that the next ones already wait.
        depth = 1 if settings.time_limit else 2 * TOGETHER
        return ProcessBatches(prepared.scene, prepared.settings, settings.threads, track, depth)
    return ThreadBatches(prepared, settings.threads, track)
