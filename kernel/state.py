"""The wavefront's data: live paths (PathState) and the surface they hit (SurfaceInteraction).

Both are structures of arrays over lanes (vec.py layout). A lane holds one path; when paths end,
the live ones are compacted to the front with one index array (`keep`), and finished lanes are
refilled with new camera paths (integrator.py), so each bounce runs at near full width.
Geometry and directions are float32; throughput is float64 (with the radiance it multiplies, it
keeps noise-free estimators exact to float64 rounding: the furnace tests hold to 1e-12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .vec import F32

# Rows of PathState.f (float32): ray origin, direction, length, the previous vertex (for
# solid-angle light pdfs of BSDF-sampled hits) and the BSDF pdf of the direction.
ORIGIN, DIRECTION, TMAX, PREV_P, PREV_PDF = slice(0, 3), slice(3, 6), 6, slice(7, 10), 10
F_ROWS = 11
# Rows of PathState.i (int64): work item (its pixel and sample), depth (0 = the camera ray's hit
# comes next), pixel seed and bit-reversed sample index (sampler.py), and flags.
ITEM, DEPTH, SEED, REV_SAMPLE, FLAGS = 0, 1, 2, 3, 4
I_ROWS = 5
# FLAGS bits.
PREV_DELTA = 1  # the last bounce was a delta lobe (emission counts with weight 1, no MIS)


class PathState:
    """Up to `capacity` paths: float32 rows `f`, int64 rows `i`, float64 throughput `beta`."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.size = 0
        self.f = np.zeros((F_ROWS, capacity), F32)
        self.i = np.zeros((I_ROWS, capacity), np.int64)
        self.beta = np.zeros((3, capacity))

    # Views of the live lanes [0, size).
    def _rows(self, arr, rows):
        return arr[rows, : self.size]

    o = property(lambda self: self._rows(self.f, ORIGIN))
    d = property(lambda self: self._rows(self.f, DIRECTION))
    tmax = property(lambda self: self._rows(self.f, TMAX))
    prev_p = property(lambda self: self._rows(self.f, PREV_P))
    prev_pdf = property(lambda self: self._rows(self.f, PREV_PDF))
    item = property(lambda self: self._rows(self.i, ITEM))
    depth = property(lambda self: self._rows(self.i, DEPTH))
    seed = property(lambda self: self._rows(self.i, SEED))
    rev_sample = property(lambda self: self._rows(self.i, REV_SAMPLE))
    flags = property(lambda self: self._rows(self.i, FLAGS))
    throughput = property(lambda self: self.beta[:, : self.size])

    @property
    def prev_delta(self) -> np.ndarray:
        return (self.flags & PREV_DELTA) != 0

    def keep(self, lanes: np.ndarray) -> None:
        """Keep only `lanes` (ascending indices of live lanes), moved to the front."""
        k = lanes.shape[0]
        for arr in (self.f, self.i, self.beta):
            arr[:, :k] = np.take(arr[:, : self.size], lanes, axis=1, mode="wrap")
        self.size = k

    def free(self) -> int:
        return self.capacity - self.size

    def append(self) -> slice:
        """Lanes for new paths, [size, capacity): the caller fills them, then `grow`s."""
        return slice(self.size, self.capacity)


@dataclass
class SurfaceInteraction:
    """Where N live paths hit a surface, as the BSDF layer and light sampling read it."""

    lane: np.ndarray  # (N,) lane of each hit in the PathState
    p: np.ndarray  # (3, N) float32 hit point
    ng: np.ndarray  # (3, N) float32 unit geometric normal, on the side of wo (two-sided)
    ns: np.ndarray  # (3, N) float32 unit shading normal, on the side of ng
    wo: np.ndarray  # (3, N) float32 unit direction back along the incoming ray
    offset: np.ndarray  # (N,) float32 spawn offset of the hit triangle
    mat: np.ndarray  # (N,) material rows
    kind: np.ndarray  # (N,) material kinds (scene.MATERIAL_*)
    albedo: np.ndarray  # (3, N) float64 base colour (reflectance), the BSDF's input
    prim: np.ndarray  # (N,) triangle hit

    @property
    def size(self) -> int:
        return self.lane.shape[0]
