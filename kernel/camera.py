"""Camera rays in Blender's conventions (looks down local -Z, +Y up; Cycles' blender/camera.cpp).

Pixel filters by filter importance sampling (PixelFilter: box, Gaussian, Blackman-Harris, as
Cycles; the box of width 1 puts each sample uniformly in its pixel). The thin lens follows PBRT
4th ed. section 5.2.3: lens point on a disk of `aperture_radius`, aimed at the plane
z = -focus_distance. Clipping is along the view axis, as Blender defines clip_start / clip_end.
Rays come out in the kernel frame (prepare.Frame), as (3, N) float32 rows; they are built in
float64 (the camera may sit far outside the scene the frame is fitted to).
"""

from __future__ import annotations

import numpy as np

from .sampling import square_to_concentric_disk
from .scene import Camera
from .vec import F32


def generate_rays(
    cam: Camera,
    frame,
    pixel: np.ndarray,
    u_pixel: np.ndarray,
    u_lens: np.ndarray | None,
    pixel_filter: PixelFilter | None = None,
):
    """Rays for film pixels `pixel` (N,) (row-major in the film, row 0 at the top).

    u_pixel, u_lens: (2, N) uniforms (u_lens None without depth of field); pixel_filter: where
    around its pixel a sample goes (None: uniform over the pixel, the box of width 1). Returns
    origins and unit directions (3, N) float32 and tmax (N,) float32 in the kernel frame.
    """
    rows, cols = cam.film_shape
    cx, cy = (0, 0) if cam.crop is None else cam.crop[:2]
    if pixel_filter is None or (pixel_filter.kind == "box" and pixel_filter.width == 1):
        dx, dy = u_pixel[0].astype(np.float64), u_pixel[1].astype(np.float64)
    else:
        dx, dy = 0.5 + pixel_filter.offsets(u_pixel[0]), 0.5 + pixel_filter.offsets(u_pixel[1])
    # The pixel's row and column in float64, exactly: the quotient (p + 0.5) / cols is at
    # least 0.5 / cols from an integer, far beyond the division's rounding for any film size
    # (1.3 ms for x and y of 131k pixels, against 1.6 by int64 % and //).
    row = np.floor((pixel + 0.5) / cols)
    x = cx + (pixel - row * cols) + dx
    y = cy + row + dy
    x0, x1, y0, y1 = cam.screen_window
    sx = x0 + (x / cam.width) * (x1 - x0)
    sy = y1 - (y / cam.height) * (y1 - y0)
    n = pixel.shape[0]
    if cam.projection == "perspective" and cam.aperture_radius == 0:
        return _pinhole_rays(cam, frame, sx, sy)
    if cam.projection == "perspective":
        org = np.zeros((3, n))
        d = np.stack([sx, sy, -np.ones(n)])
    else:
        org = np.stack([sx, sy, np.zeros(n)])
        d = np.zeros((3, n))
        d[2] = -1.0
    if cam.aperture_radius > 0:
        lens = cam.aperture_radius * square_to_concentric_disk(u_lens.astype(np.float64))
        focus = org + d * cam.focus_distance  # d has z = -1, so this lies on z = -focus
        org = org + np.concatenate([lens, np.zeros((1, n))])
        d = focus - org
    # Blender clips by depth along -z; depth z_clip is reached at t = z_clip / |d_z| per unit d.
    inv_z = 1.0 / np.abs(d[2])
    length = np.sqrt((d * d).sum(axis=0))
    t_start = cam.clip_start * inv_z * length
    t_end = cam.clip_end * inv_z * length
    d = d / length
    m = cam.world_from_camera
    d_world = m[:3, :3] @ d
    # world_from_camera may carry scale: renormalise directions and scale the clip distances.
    scale = np.sqrt((d_world * d_world).sum(axis=0))
    d_world /= scale
    origin = (m[:3, :3] @ org + m[:3, 3:4] - frame.centre[:, None]) * frame.scale
    origin += (t_start * scale * frame.scale) * d_world
    tmax = (t_end - t_start) * scale * frame.scale
    with np.errstate(over="ignore"):  # a camera beyond float32's range misses everything
        return origin.astype(F32), d_world.astype(F32), np.minimum(tmax, 3e38).astype(F32)


def _pinhole_rays(cam: Camera, frame, sx: np.ndarray, sy: np.ndarray):
    """generate_rays for the pinhole, the common camera: every ray leaves the eye, so only the
    directions are per ray, rotated in float32 (the eye, one per camera, stays float64).
    Blender clips by depth along -z: the camera-space direction (sx, sy, -1) reaches depth z at
    z times its own length, and world_from_camera may scale it: both are |R (sx, sy, -1)|."""
    m = cam.world_from_camera
    rot = m[:3, :3].astype(F32)
    d = rot[:, 0:1] * sx.astype(F32) + rot[:, 1:2] * sy.astype(F32) - rot[:, 2:3]
    length = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    d /= length
    stretch = length.astype(np.float64) * frame.scale
    eye = (m[:3, 3] - frame.centre) * frame.scale
    with np.errstate(over="ignore"):  # a camera beyond float32's range misses everything
        origin = (eye[:, None] + (cam.clip_start * stretch) * d).astype(F32)
        tmax = np.minimum((cam.clip_end - cam.clip_start) * stretch, 3e38).astype(F32)
    return origin, d, tmax


def camera_depth(cam: Camera, frame, p: np.ndarray) -> np.ndarray:
    """(N,) float64 camera-space depth in metres of (3, N) kernel-frame points along the view
    axis: Blender's Z pass (Cycles' camera_z_depth); exact for thin-lens rays too (the lens
    lies in z = 0)."""
    m = cam.world_from_camera
    forward = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    eye = (m[:3, 3] - frame.centre) * frame.scale
    rel = p.astype(np.float64) - eye[:, None]
    return (forward @ rel) / frame.scale


class PixelFilter:
    """Where in and around its pixel a camera sample goes: filter importance sampling, as
    Cycles (scene/film.cpp filter_table, kernel/camera/camera.h): offsets from the pixel centre
    are drawn along x and y independently from the 1D filter (a separable 2D filter), so every
    sample weighs 1 and the film stays one sum per pixel, unbiased for the filtered image.
    Filters and widths as Cycles': box over [-w/2, w/2]; Gaussian exp(-2 (6 v / (3 w))^2) over
    [-3w/2, 3w/2]; Blackman-Harris (4 terms) over [-w, w]; w the user's width in pixels."""

    # Nodes of the piecewise-linear CDF the offsets invert (trapezoid rule): a coarser table
    # of the inverse CDF itself, linearly interpolated, failed chi^2 in the steep tails.
    NODES = 1 << 16

    def __init__(self, kind: str = "box", width: float = 1.0) -> None:
        if kind not in ("box", "gaussian", "blackman_harris"):
            raise ValueError(f"pixel filter must be box, gaussian or blackman_harris, not {kind!r}")
        if not (0.01 <= width <= 10.0):
            raise ValueError("pixel filter width must be in [0.01, 10] pixels")
        self.kind, self.width = kind, float(width)
        self.cdf = self.nodes = None
        if kind != "box":
            self.nodes = np.linspace(-self.radius, self.radius, self.NODES + 1)
            f = self.profile(self.nodes)
            cdf = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]))])
            self.cdf = cdf / cdf[-1]

    def profile(self, v: np.ndarray) -> np.ndarray:
        """The (unnormalised) 1D filter at offsets v (pixels), 0 outside its support."""
        w = self.width
        if self.kind == "box":
            return np.where(np.abs(v) <= w / 2, 1.0, 0.0)
        if self.kind == "gaussian":
            s = 3 * w
            x = v * (6.0 / s)
            return np.where(np.abs(v) <= s / 2, np.exp(-2.0 * x * x), 0.0)
        s = 2 * w
        x = 2 * np.pi * (v / s + 0.5)
        bh = 0.35875 - 0.48829 * np.cos(x) + 0.14128 * np.cos(2 * x) - 0.01168 * np.cos(3 * x)
        return np.where(np.abs(v) <= s / 2, bh, 0.0)

    @property
    def radius(self) -> float:
        return {"box": 0.5, "gaussian": 1.5, "blackman_harris": 1.0}[self.kind] * self.width

    def offsets(self, u: np.ndarray) -> np.ndarray:
        """Offsets from the pixel centre, in pixels, for uniforms u (any shape)."""
        u = np.asarray(u, np.float64)
        if self.cdf is None:
            return self.width * (u - 0.5)
        return np.interp(u, self.cdf, self.nodes)
