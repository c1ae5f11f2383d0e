"""Ray queries against a static triangle set with Embree 4 (embreex 4.4).

Geometry arrives in the kernel frame (prepare.py: re-centred, scaled by a power of two to unit
size), where Embree's float32 triangle test is reliable: it clamps the reciprocal of its
determinant below 1e-18, so triangles under ~1e-9 units returned barycentrics (0, 0), and t
grows as size^3, so triangles over ~3e12 units were never hit (measured on the furnace).

embreex facts this wrapper relies on: inputs are (N, 3) float32 rows; t starts at 0 inclusive
(callers offset their origins); `run()` overwrites the distance array it is given (it gets a
fresh one); OCCLUDED returns 0 when blocked and -1 when clear, and rays with tfar < 0 are
skipped (and read as blocked); `run()` releases the GIL.
"""

from __future__ import annotations

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _rows(v: np.ndarray) -> np.ndarray:
    """(3, N) SoA -> (N, 3) contiguous float32, as Embree reads rays: column by column (4x
    faster than np.ascontiguousarray(v.T), whose transposing copy is slow for 3 columns)."""
    out = np.empty((v.shape[1], 3), np.float32)
    for k in range(3):
        out[:, k] = v[k]
    return out


class Accel:
    """BVH over (T, 3, 3) triangle corners; geometry is copied, inputs are never mutated."""

    def __init__(self, corners: np.ndarray) -> None:
        self.size = int(corners.shape[0])
        self._scene = None
        if self.size:
            self._scene = rtcore_scene.EmbreeScene()
            TriangleMesh(self._scene, np.ascontiguousarray(corners, dtype=np.float32))
        # Set to a list to keep a copy of every query (benchmarks replay them through raw Embree).
        self.recorder: list | None = None

    def _run(self, origins, directions, tmax, query: str):
        # An origin beyond float32's range (a camera 1e38 times farther than the scene is large)
        # becomes inf: Embree reports a miss, which is what float32 can resolve.
        # Lengths too: a fresh float32 array (run() overwrites it), clamped to float32's range.
        with np.errstate(over="ignore"):
            o = _rows(origins)
            t = np.minimum(tmax, _FLOAT32_MAX, dtype=np.float32)
        d = _rows(directions)
        if self.recorder is not None:
            self.recorder.append((query, o, d, t.copy()))
        return self._scene.run(o, d, dists=t, query=query, output=query == "INTERSECT")

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray):
        """Closest hits of (3, N) rays within (N,) tmax.

        Returns prim (N,) int32 (-1 = miss), t (N,) float32 (tmax on a miss), b1 and b2 (N,)
        float32 (barycentric weights of corners 1 and 2).
        """
        n = origins.shape[1]
        if self._scene is None or n == 0:
            t = np.asarray(tmax, np.float32)
            return np.full(n, -1, np.int32), t, np.zeros(n, np.float32), np.zeros(n, np.float32)
        res = self._run(origins, directions, tmax, "INTERSECT")
        return res["primID"], res["tfar"], res["u"], res["v"]

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """(N,) bool: is anything hit within [0, tmax)? (Rays with tmax < 0 read True.)"""
        n = origins.shape[1]
        if self._scene is None or n == 0:
            return np.asarray(tmax) < 0
        return self._run(origins, directions, tmax, "OCCLUDED") != -1

    def replay(self, query: str, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> None:
        """Run one recorded query as raw Embree would (for benchmarks); the result is dropped."""
        self._scene.run(o, d, dists=t.copy(), query=query, output=query == "INTERSECT")

    def close(self) -> None:
        """Kept for callers that release resources explicitly; Embree frees with the object."""
