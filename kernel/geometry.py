"""Triangle tables in the kernel frame, and where rays leaving a surface start.

Tables are (k, T) float32 rows (vec.py) gathered per hit; areas stay float64 (a float32 cross
product has 0.27% area error at aspect ratio 1e6, and the same stored area must serve light
sampling and the MIS lookup). Spawned rays are offset along the geometric normal by a bound on
the float32 error of the triangle's plane (pbrt-v4 section 6.8.6 bounds the error of the
intersection; here the dominant term is rounding the corners to float32).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .vec import F32, gather

# Rounding a corner to float32 moves it by <= 2^-24 |v|, and the hit point computed in float32
# from barycentrics is a few ulp of the largest corner off the float64 plane; 2^-19 (16 ulp)
# leaves a margin for the plane tilt this causes and for rounding the spawned origin itself.
SPAWN_RELATIVE_OFFSET = 2.0**-19
# Shadow rays stop this fraction short of their target so the target surface is not hit.
SHADOW_SHORTEN = 2.0**-20


@dataclass(frozen=True)
class Triangles:
    """Triangles with what every stage reads, as (k, T) float32 tables (kernel frame)."""

    p0: np.ndarray  # (3, T) corner 0
    e1: np.ndarray  # (3, T) corner 1 - corner 0
    e2: np.ndarray  # (3, T) corner 2 - corner 0
    ng: np.ndarray  # (3, T) unit geometric normal, right-handed ((e1 x e2) / |e1 x e2|)
    offset: np.ndarray  # (T,) spawn offset along ng
    area: np.ndarray  # (T,) float64 area

    @property
    def size(self) -> int:
        return self.area.shape[0]

    @staticmethod
    def from_corners(corners: np.ndarray) -> Triangles:
        """(T, 3, 3) float64 corners -> Triangles; degenerate ones get area 0 and ng = +z."""
        p0 = corners[:, 0]
        e1 = corners[:, 1] - p0
        e2 = corners[:, 2] - p0
        cross = np.cross(e1, e2)
        norm = np.sqrt((cross * cross).sum(axis=1))
        ng = np.where(norm[:, None] > 0, cross / np.where(norm > 0, norm, 1)[:, None], [0, 0, 1])
        scale = np.abs(corners).max(axis=(1, 2)) if corners.size else np.zeros(0)
        # The tiny absolute floor keeps the offset positive for a triangle exactly at the origin.
        offset = SPAWN_RELATIVE_OFFSET * scale + 1e-30

        def rows(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(a.T, dtype=F32)

        return Triangles(rows(p0), rows(e1), rows(e2), rows(ng), offset.astype(F32), 0.5 * norm)

    def take(self, index: np.ndarray) -> Triangles:
        """The triangles `index`, in that order."""
        rows = (a[:, index] for a in (self.p0, self.e1, self.e2, self.ng))
        return Triangles(*rows, self.offset[index], self.area[index])

    def point(self, prim: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
        """(3, N) float32 points of triangles `prim` at barycentrics (b1, b2): relative to
        the triangle, so a point is within a few ulp of its largest corner of the plane."""
        return gather(self.p0, prim) + b1 * gather(self.e1, prim) + b2 * gather(self.e2, prim)


def scene_bounds(*point_sets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of several (..., 3) point sets; (0, 0) if all are empty."""
    pts = [p.reshape(-1, 3) for p in point_sets if p.size]
    if not pts:
        return np.zeros(3), np.zeros(3)
    return (
        np.min([p.min(axis=0) for p in pts], axis=0),
        np.max([p.max(axis=0) for p in pts], axis=0),
    )


def unit_scale(peak: float) -> float:
    """A power of two k with k * peak in [1, 2): the kernel frame's scale for a scene whose
    largest re-centred coordinate is `peak`. A power of two only changes exponents, so every
    value keeps its mantissa; 1 for an empty or degenerate scene."""
    if not (np.isfinite(peak) and peak > 0):
        return 1.0
    return float(2.0 ** -np.floor(np.log2(peak)))


def spawn(p: np.ndarray, ng: np.ndarray, offset: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(3, N) origins for rays leaving (3, N) points p in directions w: moved off the surface to
    w's side by `offset` along the unit geometric normal ng."""
    side = np.where(ng[0] * w[0] + ng[1] * w[1] + ng[2] * w[2] >= 0, offset, -offset)
    return p + side * ng


def barycentrics_of(v: np.ndarray, e1: np.ndarray, e2: np.ndarray):
    """(b1, b2) with b1 e1 + b2 e2 the part of (3, N) v in the plane of edges e1, e2 (least
    squares: Ericson, "Real-Time Collision Detection", 3.4). v = p - p0 gives a point's
    barycentrics, v = a step along the surface their change; 0 on degenerate triangles."""
    d00, d01, d11 = (e1 * e1).sum(0), (e1 * e2).sum(0), (e2 * e2).sum(0)
    d20, d21 = (v * e1).sum(0), (v * e2).sum(0)
    det = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(det > 0, 1 / np.where(det > 0, det, 1), 0)
    return (d11 * d20 - d01 * d21) * inv, (d00 * d21 - d01 * d20) * inv
