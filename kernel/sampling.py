"""Sample warps and their densities, in pairs `square_to_X(u)` / `square_to_X_pdf(...)`.

Sources: PBRT 4th ed. section A.5 (concentric disk, cosine-weighted hemisphere, uniform sphere and
cone), PBRT 3rd ed. section 13.6.5 (uniform triangle barycentrics), Arvo 1995 and PBRT 4th ed.
section 6.5.4 (spherical triangles). Layout as vec.py: uniforms are (2, N), directions (3, N)
unit vectors; solid-angle densities are per steradian, area densities per unit area. The warps
keep the dtype of their input (float32 in the integrator); spherical triangles are computed in
float32 too, above a minimum solid angle (lights.py).
"""

from __future__ import annotations

import numpy as np

from .vec import choose, cross, dot

INV_PI = 1.0 / np.pi
INV_2PI = 0.5 / np.pi
INV_4PI = 0.25 / np.pi


def square_to_concentric_disk(u: np.ndarray) -> np.ndarray:
    """(2, N) uniforms -> (2, N) points uniform on the unit disk (Shirley-Chiu, PBRT A.5.1)."""
    return _concentric_disk_into(u, np.empty(u.shape, u.dtype))


def _concentric_disk_into(u: np.ndarray, out: np.ndarray) -> np.ndarray:
    """square_to_concentric_disk written into out's first two rows (no stacking copy)."""
    a = 2 * u - 1
    ax, ay = a[0], a[1]
    use_x = np.abs(ax) > np.abs(ay)
    # Both zero would divide by zero; r = 0 there anyway.
    r = choose(use_x, ax, ay)  # use_x changes from sample to sample: no np.where
    ratio = choose(use_x, ay, ax) / choose(r == 0, 1, r)
    theta = choose(use_x, ratio * (np.pi / 4), np.pi / 2 - ratio * (np.pi / 4))
    theta = theta.astype(u.dtype, copy=False)
    np.cos(theta, out=out[0])
    out[0] *= r
    np.sin(theta, out=out[1])
    out[1] *= r
    return out


def square_to_cosine_hemisphere(u: np.ndarray) -> np.ndarray:
    """(2, N) uniforms -> (3, N) local directions, z up, density cos(theta) / pi (Malley)."""
    out = np.empty((3, u.shape[1]), u.dtype)
    d = _concentric_disk_into(u, out)
    z = 1 - d[0] * d[0]
    z -= d[1] * d[1]
    np.sqrt(np.maximum(0, z, out=z), out=out[2])
    return out


def square_to_cosine_hemisphere_pdf(w: np.ndarray) -> np.ndarray:
    return np.maximum(w[2], 0) * INV_PI


def square_to_uniform_sphere(u: np.ndarray) -> np.ndarray:
    z = 1 - 2 * u[0]
    r = np.sqrt(np.maximum(0, 1 - z * z))
    phi = (2 * np.pi) * u[1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), z])


def square_to_uniform_sphere_pdf(w: np.ndarray) -> np.ndarray:
    return np.full(w.shape[1], INV_4PI, w.dtype)


def square_to_uniform_cone(u: np.ndarray, one_minus_cos_max: np.ndarray) -> np.ndarray:
    """Directions uniform in the cone of half-angle acos(1 - one_minus_cos_max) around +z
    (PBRT A.5.4). Taking 1 - cos keeps narrow cones (a sun of 1e-4 rad) precise."""
    one_minus = one_minus_cos_max * u[0]
    z = 1 - one_minus
    r = np.sqrt(np.maximum(0, one_minus * (2 - one_minus)))
    phi = (2 * np.pi) * u[1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), z])


def square_to_uniform_cone_pdf(w: np.ndarray, one_minus_cos_max: np.ndarray) -> np.ndarray:
    inside = w[2] >= 1 - one_minus_cos_max
    return np.where(inside, INV_2PI / one_minus_cos_max, 0)


def one_minus_cos_from_sin2(sin2: np.ndarray) -> np.ndarray:
    """1 - cos(theta) from sin^2(theta), precise for small angles (second-order Taylor below
    4e-4, as Cycles' sin_sqr_to_one_minus_cos): the cone of a small far sphere light."""
    return np.where(sin2 > 4e-4, 1 - np.sqrt(np.maximum(0, 1 - sin2)), 0.5 * sin2)


def square_to_triangle(u: np.ndarray) -> np.ndarray:
    """(2, N) uniforms -> (2, N) barycentrics (b1, b2), uniform in area (PBRT 3e 13.6.5)."""
    s = np.sqrt(u[0])
    return np.stack([u[1] * s, 1 - s])


# ---- spherical triangles ---------------------------------------------------------------------


def _unit(a):
    return a * (1 / np.sqrt(np.maximum(dot(a, a), np.finfo(a.dtype).tiny)))


def spherical_triangle(p: np.ndarray, v0: np.ndarray, v1: np.ndarray, v2: np.ndarray):
    """(a, b, c, omega): unit directions from (3, N) points p to the corners of triangles
    (v0, v1, v2), and the (N,) solid angle they subtend (Van Oosterom & Strackee 1983:
    tan(omega / 2) = |a . (b x c)| / (1 + a.b + b.c + c.a); atan2 keeps it exact up to a
    hemisphere and beyond). In the inputs' precision (float32: PBRT 4th ed. samples spherical
    triangles in float too, above a minimum solid angle)."""
    a, b, c = _unit(v0 - p), _unit(v1 - p), _unit(v2 - p)
    det = np.abs(dot(a, cross(b, c)))
    omega = 2 * np.arctan2(det, 1 + dot(a, b) + dot(b, c) + dot(c, a))
    return a, b, c, omega


def spherical_triangle_area(p: np.ndarray, v0: np.ndarray, v1: np.ndarray, v2: np.ndarray):
    """(N,) solid angle subtended at (3, N) points p by triangles (v0, v1, v2)."""
    return spherical_triangle(p, v0, v1, v2)[3]


def square_to_spherical_triangle(u: np.ndarray, a, b, c, omega: np.ndarray) -> np.ndarray:
    """(3, N) directions uniform in the solid angle of spherical triangles (a, b, c) (unit
    corners and solid angle from `spherical_triangle`; the density is 1 / omega). Arvo 1995,
    "Stratified sampling of spherical triangles", as PBRT 4th ed. section 6.5.4
    (SampleSphericalTriangle); omega, given, saves the interior angles beta and gamma: only
    alpha's cosine and sine are needed (the angles sum to pi + omega, Girard).

    In the inputs' precision. float32 is exact enough above lights.MIN_SPHERICAL_AREA (1e-2 sr):
    below ~1e-3 sr, sin b' = sqrt(1 - cos^2 b') of the short arc from a to c' loses ~3e-4 of its
    length and a chi^2 test at 1e6 samples fails (measured at 4e-4 sr)."""
    n_ab, n_ca = _unit(cross(a, b)), _unit(cross(c, a))
    cos_a = np.clip(-dot(n_ab, n_ca), -1, 1)
    sin_a = np.sqrt(np.maximum(0, 1 - cos_a * cos_a))
    # Area of the sub-triangle to sample, A' = u0 omega, then the point c' on edge a-c. Arvo
    # writes the angle sum pi + A': its sine and cosine are -sin A' and -cos A', and adding pi
    # first would round A' to float32's spacing at pi (2.4e-7, a visible fraction of a small
    # triangle's omega).
    sub_area = u[0] * omega
    sin_ap, cos_ap = -np.sin(sub_area), -np.cos(sub_area)
    sin_phi = sin_ap * cos_a - cos_ap * sin_a
    cos_phi = cos_ap * cos_a + sin_ap * sin_a
    k1 = cos_phi + cos_a
    k2 = sin_phi - sin_a * dot(a, b)
    num = k2 + (k2 * cos_phi - k1 * sin_phi) * cos_a
    den = (k2 * sin_phi + k1 * cos_phi) * sin_a
    cos_bp = np.clip(num / np.where(den != 0, den, 1), -1, 1)
    sin_bp = np.sqrt(np.maximum(0, 1 - cos_bp * cos_bp))
    cp = cos_bp * a + sin_bp * _unit(c - dot(c, a) * a)
    # Then a direction between b and c' with the right density in cos(theta); 1 - cos from the
    # chord, |c' - b|^2 / 2, keeps its precision when the arc is short.
    chord = cp - b
    one_minus_t = u[1] * (0.5 * dot(chord, chord))
    cos_t = 1 - one_minus_t
    sin_t = np.sqrt(np.maximum(0, one_minus_t * (2 - one_minus_t)))
    return cos_t * b + sin_t * _unit(cp - dot(cp, b) * b)
