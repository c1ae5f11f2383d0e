"""The wavefront's data: live paths (PathState) and the surfaces they hit (SurfaceInteraction).

Both are structures of arrays (vec.py layout) over N lanes, one path each. A bounce reads the
paths, decides which of those that hit a surface go on (integrator.vertex_fate), gathers them
into a SurfaceInteraction together with their path data (throughput, work item, sampler keys,
depth), and builds the next bounce's PathState from it: a path's data moves once per bounce,
by one gather, and nothing is scattered back. Finished lanes are refilled with new camera
paths (integrator.py), so each bounce runs at near full width. Lanes keep the order their paths
started in (gathers take ascending lanes, new paths are appended), so their work items ascend:
integrator.Outputs finds each batch's lanes as one slice when several are traced together.
Geometry and directions are float32; throughput is float64 (with the radiance it multiplies,
it keeps noise-free estimators exact to float64 rounding: the furnace tests hold to 1e-12).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .vec import F32, gather


def _take(arrays, index):
    """Each array's lanes `index` (the last axis), in order (None stays None; an array that
    appears twice, as ns is ng on flat-shaded meshes, is gathered once)."""
    taken: dict[int, np.ndarray] = {}
    out = []
    for a in arrays:
        if a is not None and id(a) not in taken:
            taken[id(a)] = gather(a, index)
        out.append(None if a is None else taken[id(a)])
    return out


# Bounce counters, packed in one int64 per path: 12 bits each for Cycles' five counters
# (path_state.h: bounce counts every scatter but transparent passes, then per type), then flags.
COUNT_BITS = 12
BOUNCE, DIFFUSE, GLOSSY, TRANSMISSION, TRANSPARENT = range(5)
COUNT_MASK = (1 << COUNT_BITS) - 1
THROUGH = 1 << 60  # the ray continues a straight pass through a transparent surface
TERMINATE = 1 << 61  # the transparent bounce limit is reached: the next surface ends the path


def count_of(counts: np.ndarray, which: int) -> np.ndarray:
    """(N,) one counter of packed (N,) int64 counts."""
    return (counts >> (COUNT_BITS * which)) & COUNT_MASK


@dataclass
class PathState:
    """N live paths: the rays to trace next and what their vertices need."""

    o: np.ndarray  # (3, N) float32 ray origins
    d: np.ndarray  # (3, N) float32 unit ray directions
    tmax: np.ndarray  # (N,) float32 ray lengths
    prev_p: np.ndarray  # (3, N) float32 vertex the ray left (solid-angle light pdfs)
    prev_pdf: np.ndarray  # (N,) float32 solid-angle BSDF pdf of d (unused after delta lobes)
    prev_delta: np.ndarray  # (N,) bool: d came from the camera or a delta lobe (no MIS)
    beta: np.ndarray  # (3, N) float64 path throughput
    item: np.ndarray  # (N,) int64 work item (pixel and sample) the path belongs to
    depth: np.ndarray  # (N,) int64 index of the vertex the ray leads to (0: the camera's)
    seed: np.ndarray  # (N,) uint32 pixel seed (sampler.py)
    rev: np.ndarray  # (N,) uint32 bit-reversed sample index (sampler.py)
    counts: np.ndarray  # (N,) int64 packed bounce counters and flags (count_of)

    @property
    def size(self) -> int:
        return self.item.shape[0]

    @staticmethod
    def empty() -> PathState:
        z = np.zeros
        return PathState(
            z((3, 0), F32), z((3, 0), F32), z(0, F32), z((3, 0), F32), z(0, F32), z(0, bool),
            z((3, 0)), z(0, np.int64), z(0, np.int64), z(0, np.uint32), z(0, np.uint32),
            z(0, np.int64),
        )  # fmt: skip

    def concat(self, other: PathState) -> PathState:
        if self.size == 0:
            return other
        pairs = ((getattr(self, f.name), getattr(other, f.name)) for f in fields(self))
        return PathState(*(np.concatenate([a, b], axis=-1) for a, b in pairs))


@dataclass
class SurfaceInteraction:
    """Where N paths hit a surface, with their path data: what the BSDF layer, light sampling
    and the next bounce read. The interactions of paths that end at an emitter, which only
    emission reads, leave p, ns, offset, kind and albedo None (surface_interaction)."""

    lane: np.ndarray  # (N,) lane of each hit in the bounce's PathState (for rarely read data)
    item: np.ndarray  # (N,) work item
    depth: np.ndarray  # (N,) vertex index (0: the camera ray's hit)
    seed: np.ndarray  # (N,) uint32 pixel seed
    rev: np.ndarray  # (N,) uint32 bit-reversed sample index
    counts: np.ndarray  # (N,) int64 packed bounce counters of the path (count_of)
    beta: np.ndarray  # (3, N) float64 throughput up to this vertex
    p: np.ndarray  # (3, N) float32 hit point
    ng: np.ndarray  # (3, N) float32 unit geometric normal, on the side of wo (two-sided)
    ns: np.ndarray  # (3, N) float32 unit shading normal, on the side of ng
    wo: np.ndarray  # (3, N) float32 unit direction back along the incoming ray
    offset: np.ndarray  # (N,) float32 spawn offset of the hit triangle
    prim: np.ndarray  # (N,) triangle hit
    t: np.ndarray  # (N,) float32 distance along the incoming ray
    mat: np.ndarray  # (N,) material rows
    kind: np.ndarray  # (N,) material kinds (scene.MATERIAL_*)
    albedo: np.ndarray  # (3, N) float64 base colour (reflectance), the BSDF's input
    front: np.ndarray  # (N,) bool: wo is on the side of the triangle's right-hand normal
    tangent: np.ndarray | None = None  # (3, N) float32 mesh tangent (anisotropic closures)
    b1: np.ndarray | None = None  # (N,) float32 barycentrics of corners 1 and 2 (textures)
    b2: np.ndarray | None = None

    @property
    def size(self) -> int:
        return self.lane.shape[0]

    def take(self, index: np.ndarray) -> SurfaceInteraction:
        """The interactions `index` (ascending lanes), every field gathered once."""
        return SurfaceInteraction(*_take((getattr(self, f.name) for f in fields(self)), index))
