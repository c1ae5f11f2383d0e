"""Sample warps and their densities, in pairs `square_to_X(u)` / `square_to_X_pdf(...)`.

Sources: PBRT 4th ed. section A.5 (concentric disk, cosine-weighted hemisphere, uniform sphere and
cone), PBRT 3rd ed. section 13.6.5 (uniform triangle barycentrics), Arvo 1995 and PBRT 4th ed.
section 6.5.4 (spherical triangles), Urena, Fajardo and King 2013 (spherical rectangles). Layout
as vec.py: uniforms are (2, N), directions (3, N) unit vectors; solid-angle densities are per
steradian, area densities per unit area. The warps keep the dtype of their input (float32 in the
integrator); spherical triangles and rectangles are computed in float32 too, above a minimum
solid angle (lights.py).
"""

from __future__ import annotations

from dataclasses import dataclass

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


# ---- spherical rectangles --------------------------------------------------------------------


@dataclass
class SphericalRectangle:
    """Rectangles corner + s x + t y (s in [0, len_x], t in [0, len_y]; x, y unit and
    orthogonal, z = x cross y) as seen from (3, N) points, in the frame of Urena, Fajardo and
    King 2013, "An Area-Preserving Parametrization for Spherical Rectangles" (EGSR), section 3:
    the corner's offsets x0, y0, z0 from the point along x, y, z and the far edges x1, y1."""

    x0: np.ndarray
    y0: np.ndarray
    z0: np.ndarray  # signed: the point is on the -z side where z0 > 0
    x1: np.ndarray
    y1: np.ndarray
    b0: np.ndarray  # z components of the unit normals of the planes through p and edges 0, 2
    b1: np.ndarray
    k: np.ndarray  # 2 pi - gamma_2 - gamma_3
    omega: np.ndarray  # (N,) solid angle


def spherical_rectangle(p: np.ndarray, corner, x, y, z, len_x, len_y) -> SphericalRectangle:
    """The rectangles of (3, N) corners and unit axes x, y, z (N,) side lengths, seen from p.
    The solid angle is the sum of the four interior angles less 2 pi (Urena et al. eq. 1);
    the angles come from the unit normals of the planes through p and each edge, whose
    components reduce to +-c / sqrt(z0^2 + c^2) for the edge's coordinate c (section 3.1)."""
    d = corner - p
    x0, y0, z0 = dot(d, x), dot(d, y), dot(d, z)
    x1, y1 = x0 + len_x, y0 + len_y
    z2 = z0 * z0

    def normal_z(c):
        return c / np.sqrt(np.maximum(z2 + c * c, np.finfo(c.dtype).tiny))

    n0, n1, n2, n3 = -normal_z(y0), normal_z(x1), normal_z(y1), -normal_z(x0)
    g0 = np.arccos(np.clip(-n0 * n1, -1, 1))
    g1 = np.arccos(np.clip(-n1 * n2, -1, 1))
    g2 = np.arccos(np.clip(-n2 * n3, -1, 1))
    g3 = np.arccos(np.clip(-n3 * n0, -1, 1))
    k = 2 * np.pi - g2 - g3
    omega = g0 + g1 - k
    return SphericalRectangle(x0, y0, z0, x1, y1, n0, n2, k, omega)


def square_to_spherical_rectangle(u: np.ndarray, r: SphericalRectangle):
    """(xu, yv): the rectangle-plane coordinates (along x and y, from the shading point) of
    points whose directions are uniform in the solid angle of rectangles `r` (density
    1 / r.omega); the point is p + xu x + yv y + z0 z. Urena et al. 2013, section 4: the
    sub-rectangle of solid angle u0 omega fixes xu, then u1 the height along y, both in
    closed form. Distances enter only as |z0| (the paper's frame has the point below)."""
    zn = -np.abs(r.z0)
    au = u[0] * r.omega + r.k
    sin_au = np.sin(au)
    fu = (np.cos(au) * r.b0 - r.b1) / np.where(sin_au != 0, sin_au, 1)
    cu = np.clip(np.copysign(1 / np.sqrt(fu * fu + r.b0 * r.b0), fu), -1, 1)
    xu = -(cu * zn) / np.maximum(np.sqrt(np.maximum(0, 1 - cu * cu)), 1e-7)
    xu = np.clip(xu, r.x0, r.x1)
    d2 = xu * xu + zn * zn
    h0 = r.y0 / np.sqrt(d2 + r.y0 * r.y0)
    h1 = r.y1 / np.sqrt(d2 + r.y1 * r.y1)
    hv = h0 + u[1] * (h1 - h0)
    hv2 = hv * hv
    inside = hv2 < 1 - 1e-6
    yv = np.where(inside, hv * np.sqrt(d2) / np.sqrt(np.where(inside, 1 - hv2, 1)), r.y1)
    return xu, np.clip(yv, r.y0, r.y1)
