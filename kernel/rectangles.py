"""Rectangular emitters: two emitting triangles that make a rectangle (a plane or a quad face
with an emission shader, a square or rectangular area light) are sampled as one light.

By solid angle, a rectangle is sampled in closed form over the whole of it (Urena, Fajardo and
King 2013, sampling.py), as Cycles samples rectangular area lights. One light instead of two
triangles picked by power, each sampled by Arvo's method: no pick, less arithmetic (light
sampling took a quarter less CPU on the ceiling-light Cornell box) and a density uniform over
the rectangle's whole solid angle instead of stepping at the diagonal (relMSE a tenth lower
there). By area, a rectangle is sampled uniformly like its triangles.
"""

from __future__ import annotations

import numpy as np

from .lights import (
    area_pdf,
    channel_sum,
    may_use_solid_angle,
    put_solid_angle_samples,
    solid_angle_lanes,
    surface_sample_pdf,
    with_solid_angle_pdf,
)
from .sampling import spherical_rectangle, square_to_spherical_rectangle
from .vec import F32, columns, normalize, select

# Two triangles pair into a rectangle when their right angles and the shared diagonal agree to
# this fraction of the diagonal's length: float32 vertices (as Blender stores them) a few thousand
# units from the origin round a quad's right angles by ~1e-5; a quad off by 1e-4 sampled as a
# rectangle moves its edges by 1e-4 of their length.
RECTANGLE_TOLERANCE = 1e-4
# Urena et al.'s warp holds up to a whole hemisphere (a light 1 km wide 1 m overhead subtends
# 2 pi - 0.011 sr), where Arvo's for triangles degenerates (lights.MAX_SPHERICAL_AREA):
# rectangles are sampled by solid angle up to where float32 no longer tells omega from 2 pi.
MAX_RECTANGLE_AREA = float(np.float32(2 * np.pi) - 8 * np.finfo(np.float32).eps)


def pair_rectangles(corners: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(R, 2) indices of triangles of (T, 3, 3) float64 corners that pair into rectangles:
    each right-angled, with the same hypotenuse (the same two corner points, as triangles of
    one quad share them), the same normal, the same `group` (T,) (an emitter's radiance and
    sidedness, or -1: never paired), and right-angle corners opposite across the diagonal.
    Every triangle is in at most one pair."""
    if corners.shape[0] < 2:
        return np.zeros((0, 2), np.int64)
    best = _right_corners(corners)
    candidates = np.flatnonzero((best >= 0) & (group >= 0))
    if candidates.size < 2:
        return np.zeros((0, 2), np.int64)
    r = best[candidates]
    right_corner = corners[candidates, r]
    ends = np.stack([corners[candidates, (r + 1) % 3], corners[candidates, (r + 2) % 3]], axis=1)
    normal = np.cross(ends[:, 0] - right_corner, ends[:, 1] - right_corner)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    # The hypotenuse as an unordered pair of exact corner points, and the group: triangles with
    # equal keys are the two halves of one quad (checked below to be coplanar and opposite).
    first_is_low = _lexically_less(ends[:, 0], ends[:, 1])
    low = np.where(first_is_low[:, None], ends[:, 0], ends[:, 1])
    high = np.where(first_is_low[:, None], ends[:, 1], ends[:, 0])
    key = np.column_stack([low, high, group[candidates]])
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    twice = np.flatnonzero(counts[inverse] == 2)
    by_key = twice[np.argsort(inverse[twice], kind="stable")].reshape(-1, 2)
    i, j = by_key[:, 0], by_key[:, 1]
    diagonal = np.linalg.norm(high[i] - low[i], axis=1)
    opposite = np.linalg.norm(right_corner[i] + right_corner[j] - low[i] - high[i], axis=1)
    same_side = (normal[i] * normal[j]).sum(axis=1) > 1 - 1e-6
    ok = (opposite <= RECTANGLE_TOLERANCE * diagonal) & same_side
    return np.stack([candidates[i[ok]], candidates[j[ok]]], axis=1)


def _right_corners(corners: np.ndarray) -> np.ndarray:
    """(T,) the corner (0, 1 or 2) of each of (T, 3, 3) triangles with a right angle (within
    RECTANGLE_TOLERANCE of its cosine), or -1 for none."""
    best = np.full(corners.shape[0], -1)
    for r in range(3):
        la = corners[:, (r + 1) % 3] - corners[:, r]
        lb = corners[:, (r + 2) % 3] - corners[:, r]
        na, nb = np.linalg.norm(la, axis=1), np.linalg.norm(lb, axis=1)
        right = np.abs((la * lb).sum(axis=1)) <= RECTANGLE_TOLERANCE * na * nb
        best = np.where((best < 0) & right & (na > 0) & (nb > 0), r, best)
    return best


def _lexically_less(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) bool: is row a[k] before row b[k] in (x, y, z) order?"""
    less = np.zeros(a.shape[0], bool)
    decided = np.zeros(a.shape[0], bool)
    for c in range(a.shape[1]):
        less |= ~decided & (a[:, c] < b[:, c])
        decided |= a[:, c] != b[:, c]
    return less


def rectangle_frames(corners: np.ndarray, pairs: np.ndarray):
    """(corner, x, y, z, len_x, len_y), float64 rows, of the rectangles of `pairs`: the corner
    at the first triangle's right angle, x and y along its legs (y made exactly orthogonal),
    z = x cross y: the triangle's right-handed normal, as its legs follow its corners' order."""
    tri = corners[pairs[:, 0]]
    rows = np.arange(tri.shape[0])
    r = _right_corners(tri)  # every paired triangle has one
    corner = tri[rows, r]
    la = tri[rows, (r + 1) % 3] - corner
    lb = tri[rows, (r + 2) % 3] - corner
    len_x = np.linalg.norm(la, axis=1)
    x = la / len_x[:, None]
    y = lb - (lb * x).sum(1, keepdims=True) * x
    len_y = np.linalg.norm(y, axis=1)
    y /= len_y[:, None]
    return corner, x, y, np.cross(x, y), len_x, len_y


class RectangleEmitters:
    """Emitting rectangles, one packed (18, R) float32 table gathered once per sample: corner,
    unit axes x, y and normal z (light leaves z's side; both sides when two-sided), side
    lengths, area, spawn offset, two-sided, diagonal^2; radiance (3, R) float64, as all
    emission. pmf is set by LightSampler."""

    CORNER, X, Y, Z = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
    LEN_X, LEN_Y, AREA, OFFSET, TWO_SIDED, DIAG2 = 12, 13, 14, 15, 16, 17

    def __init__(self, frames, radiance: np.ndarray, two_sided: np.ndarray, offset: np.ndarray,
                 solid_angle: bool) -> None:  # fmt: skip
        corner, x, y, z, len_x, len_y = frames
        self.size = corner.shape[0]
        self.solid_angle = solid_angle
        self.area = len_x * len_y
        diag2 = len_x * len_x + len_y * len_y
        rows = [corner.T, x.T, y.T, z.T, len_x, len_y, self.area, offset, two_sided, diag2]
        self.table = np.vstack(rows).astype(F32).reshape(18, self.size)
        self.radiance = np.ascontiguousarray(np.asarray(radiance, np.float64).T.reshape(3, -1))
        sides = np.where(two_sided > 0, 2.0, 1.0)
        self.power = np.pi * self.area * channel_sum(radiance).reshape(-1) * sides
        self.pmf = np.zeros(self.size)
        self.pmf32 = self.pmf.astype(F32)

    def _spherical(self, p, g, solid_angle_ok):
        """solid_angle_lanes for rectangles: (lanes, SphericalRectangle) or None."""

        def subtended(lanes):
            r = spherical_rectangle(
                select(p, lanes), *(select(g[k], lanes) for k in (self.CORNER, self.X, self.Y,
                                                                   self.Z, self.LEN_X, self.LEN_Y))
            )  # fmt: skip
            return r, r.omega

        may = may_use_solid_angle(self.solid_angle, solid_angle_ok)
        return solid_angle_lanes(may, p, g[self.CORNER], g[self.Z], g[self.DIAG2], solid_angle_ok,
                                 subtended, MAX_RECTANGLE_AREA)  # fmt: skip

    def sample(self, out, sel, p: np.ndarray, idx: np.ndarray, u: np.ndarray,
               solid_angle_ok: np.ndarray | None = None) -> None:  # fmt: skip
        """Light samples of lanes `sel`: uniform in area, or in solid angle where
        solid_angle_lanes says so (solid_angle_ok: (N,) bool, the lanes that may; None: all)."""
        g = columns(self.table, idx)
        spherical, sph = self._spherical(p, g, solid_angle_ok)
        x, y, z = g[self.X], g[self.Y], g[self.Z]
        point = g[self.CORNER] + (u[0] * g[self.LEN_X]) * x + (u[1] * g[self.LEN_Y]) * y
        wi, dist = normalize(point - p)
        omega = None  # every lane by area, unless some sample by solid angle
        if sph is not None:
            lanes, r = sph
            xu, yv = square_to_spherical_rectangle(select(u, lanes), r)
            w = xu * select(x, lanes) + yv * select(y, lanes) + r.z0 * select(z, lanes)
            w, t = normalize(w)
            omega = np.ones(p.shape[1], F32)
            put_solid_angle_samples(wi, dist, omega, lanes, spherical[lanes], w, t, r.omega)
        pdf, ok, offset = surface_sample_pdf(
            wi, dist, omega, spherical, z, g[self.TWO_SIDED], g[self.AREA],
            columns(self.pmf32, idx), g[self.OFFSET],
        )  # fmt: skip
        out.put(sel, wi, dist, columns(self.radiance, idx), pdf, ok, target_offset=offset)

    def pdf(self, idx: np.ndarray, p_from: np.ndarray, dist: np.ndarray, cos_l: np.ndarray,
            solid_angle_ok: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """(N,) NEE pdf of reaching rectangle `idx` from p_from at distance `dist` with cosine
        cos_l at the light: the sampler's own decision, from the same stored numbers."""
        pmf = columns(self.pmf32, idx)
        pdf = area_pdf(pmf, columns(self.table[self.AREA], idx), dist, cos_l)
        if not may_use_solid_angle(self.solid_angle, solid_angle_ok):
            return pdf
        g = columns(self.table, idx)
        spherical, sph = self._spherical(p_from, g, solid_angle_ok)
        return with_solid_angle_pdf(pdf, pmf, spherical, sph, None if sph is None else sph[1].omega)
