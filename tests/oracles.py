"""Closed-form oracles shared by the test folders.

Importable as `oracles` from any test (tests/conftest.py puts this folder on sys.path).

- Polygon irradiance (Lambert 1760; Arvo 1995, "Applications of irradiance tensors", eq. 2):
  E = (L/2) sum_i theta_i (n . u_i), after clipping the polygon to the receiver's upper half-space.
- Disk on axis: E = pi L r^2 / (r^2 + h^2); sphere fully above the horizon: E = pi L (R/d)^2 cos b.
- Furnace with Cycles' bounce convention (kernel/settings.py): Le (1 - rho^(n+2)) / (1 - rho).
"""

from __future__ import annotations

import numpy as np


def clip_to_upper_half_space(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a (K, 3) polygon to z >= 0 (the receiver's horizon)."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if a[2] >= 0:
            out.append(a)
        if (a[2] >= 0) != (b[2] >= 0):
            out.append(a + (a[2] / (a[2] - b[2])) * (b - a))
    return np.array(out).reshape(-1, 3)


def polygon_irradiance_signed(poly: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N,) E/L at points p (N, 3) with normal +z; positive when the polygon's right-hand normal
    points away from p (Arvo 1995 eq. 2: E = (L/2) sum theta_i n . unit(r_i x r_i+1))."""
    r = poly[None, :, :] - p[:, None, :]
    r /= np.linalg.norm(r, axis=2, keepdims=True)
    r_next = np.roll(r, -1, axis=1)
    c = np.cross(r, r_next)
    s = np.linalg.norm(c, axis=2)
    theta = np.arctan2(s, (r * r_next).sum(axis=2))
    return 0.5 * (theta * c[..., 2] / np.where(s > 0, s, 1.0)).sum(axis=1)


def irradiance_over_radiance(poly: np.ndarray, p: np.ndarray, two_sided: bool) -> np.ndarray:
    """(N,) E/L of a planar emitter at receiver points p on z = 0 (normal +z).

    One-sided emitters light only the side their right-hand normal points to.
    """
    clipped = clip_to_upper_half_space(poly)
    if clipped.shape[0] < 3:
        return np.zeros(p.shape[0])
    signed = polygon_irradiance_signed(clipped, p)
    if two_sided:
        return np.abs(signed)
    normal = np.cross(poly[1] - poly[0], poly[2] - poly[0])
    in_front = (p - poly[0]) @ normal > 0
    # In front, the emitter's normal points towards p, so the signed formula is negative.
    return np.where(in_front, -signed, 0.0)


def irradiance_at(
    poly: np.ndarray, p: np.ndarray, n: np.ndarray, two_sided: bool = False
) -> np.ndarray:
    """(N,) E/L of a planar polygon at points p (N, 3) with one unit normal n (3,), any
    orientation: the scene is moved so p is the origin and rotated so n is +z, then clipped."""
    n = np.asarray(n, np.float64) / np.linalg.norm(n)
    # An orthonormal frame (s, t, n) (Duff et al. 2017, as kernel/sampling.py).
    sign = 1.0 if n[2] >= 0 else -1.0
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    s = np.array([1.0 + sign * n[0] ** 2 * a, sign * b, -sign * n[0]])
    t = np.array([b, sign + n[1] ** 2 * a, -n[1]])
    frame = np.stack([s, t, n])  # rows: world -> local
    out = np.empty(p.shape[0])
    for i, q in enumerate(np.asarray(p, np.float64)):
        local = (np.asarray(poly, np.float64) - q) @ frame.T
        out[i] = irradiance_over_radiance(local, np.zeros((1, 3)), two_sided)[0]
    return out


def disk_on_axis(radius: float, height: float) -> float:
    """E/L under the centre of a disk of `radius` at `height`: pi r^2 / (r^2 + h^2)."""
    return np.pi * radius**2 / (radius**2 + height**2)


def sphere_above_horizon(radius: float, distance: float, cos_beta: float) -> float:
    """E/L of a sphere light of `radius` whose centre is `distance` away at angle beta from the
    receiver normal, wholly above the horizon: pi (R/d)^2 cos beta."""
    return np.pi * (radius / distance) ** 2 * cos_beta


def furnace_radiance(le: float, rho: float, bounces: int) -> float:
    """Le (1 - rho^(n+2)) / (1 - rho): n + 1 reflections after the camera hit (Cycles)."""
    return le * (1.0 - rho ** (bounces + 2)) / (1.0 - rho)
