"""F12 through Blender traces in worker processes (two threads, a render long enough): the
image is the one threads trace, pass for pass, and the next render reuses the workers.

Oracle: the same scene rendered on threads of Blender's process (workers.PROCESS_MIN_PATHS
raised past the render's paths): every number a path draws is keyed by its pixel and sample,
so the processes' film must equal it to float32 precision."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_tiles_bpy import cornell, render_passes  # noqa: E402

from ember.kernel import workers  # noqa: E402

SPP = 32  # 40 x 24 x 32 paths: above PROCESS_MIN_PATHS once it is lowered below


def test_f12_in_worker_processes_equals_threads(ember_engine, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(workers, "PROCESS_MIN_PATHS", 1000)
    scene = cornell(tile_size=2048, samples=SPP)
    scene.render.threads_mode, scene.render.threads = "FIXED", 2
    workers._stop_idle_workers()  # none left over from earlier tests: this render starts its own
    started = []
    monkeypatch.setattr(workers, "WorkerProcesses", _recording(started))
    by_processes = render_passes(scene, tmp_path / "processes")
    again = render_passes(scene, tmp_path / "again")
    assert len(started) == 1  # the second render reused the workers
    monkeypatch.setattr(workers, "PROCESS_MIN_PATHS", 1 << 40)
    by_threads = render_passes(scene, tmp_path / "threads")
    assert len(started) == 1
    for name in by_threads:
        np.testing.assert_allclose(by_processes[name], by_threads[name], rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(by_processes[name], again[name])


def _recording(started: list):
    original = workers.WorkerProcesses

    def start(count: int):
        started.append(count)
        return original(count)

    return start
