"""Camera rays in Blender's conventions (looks down local -Z, +Y up; Cycles' blender/camera.cpp).

Pixels are box-filtered: each sample is uniform over its pixel. The thin lens follows PBRT 4th ed.
section 5.2.3: lens point on a disk of `aperture_radius`, aimed at the plane z = -focus_distance.
Clipping is along the view axis, as Blender defines clip_start / clip_end. Rays come out in the
kernel frame (prepare.Frame), as (3, N) float32 rows; they are built in float64 (the camera may
sit far outside the scene the frame is fitted to).
"""

from __future__ import annotations

import numpy as np

from .sampling import square_to_concentric_disk
from .scene import Camera
from .vec import F32


def generate_rays(
    cam: Camera, frame, pixel: np.ndarray, u_pixel: np.ndarray, u_lens: np.ndarray | None
):
    """Rays for film pixels `pixel` (N,) (row-major in the film, row 0 at the top).

    u_pixel, u_lens: (2, N) uniforms (u_lens None without depth of field). Returns origins and
    unit directions (3, N) float32 and tmax (N,) float32 in the kernel frame.
    """
    rows, cols = cam.film_shape
    cx, cy = (0, 0) if cam.crop is None else cam.crop[:2]
    x = cx + (pixel % cols) + u_pixel[0].astype(np.float64)
    y = cy + (pixel // cols) + u_pixel[1].astype(np.float64)
    x0, x1, y0, y1 = cam.screen_window
    sx = x0 + (x / cam.width) * (x1 - x0)
    sy = y1 - (y / cam.height) * (y1 - y0)
    n = pixel.shape[0]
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


def camera_depth(cam: Camera, frame, p: np.ndarray) -> np.ndarray:
    """(N,) float64 camera-space depth in metres of (3, N) kernel-frame points along the view
    axis: Blender's Z pass (Cycles' camera_z_depth); exact for thin-lens rays too (the lens
    lies in z = 0)."""
    m = cam.world_from_camera
    forward = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    eye = (m[:3, 3] - frame.centre) * frame.scale
    rel = p.astype(np.float64) - eye[:, None]
    return (forward @ rel) / frame.scale
