"""Pearson chi^2 goodness-of-fit tests of the kernel's samplers (issue 2, criterion 3).

Method of Mitsuba 3's `mitsuba.chi2` and pbrt-v4's sampling tests: 10^6
samples are histogrammed on an equal-area grid; expected counts are the sampler's own pdf
integrated over each cell (midpoint sub-sampling); cells expecting fewer than 5 samples are pooled;
the statistic's p-value (regularised upper incomplete gamma, Numerical Recipes 3rd ed. 6.2) must
exceed alpha = 0.01 Sidak-corrected over every case in this file. Directions use (cos theta, phi)
cells, 101 x 202 (odd, so no cell edge lies on the horizon), over a spherical cap z >= c0 (c0 = -1
is the whole sphere; narrow cones use a cap slightly wider than the cone). Separately, each pdf must
integrate to the fraction of valid samples within 1e-3 (a chi^2 test misses ~1% normalisation
errors at 10^6 samples).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from chi2 import Cap, gamma_q, histogram, integrate_cells, pearson_chi2, sidak

from ember.kernel import sampling
from ember.kernel.alias import AliasTable
from ember.kernel.sampling import spherical_triangle
from ember.kernel.vec import frame, to_world


# The kernel's warps take (2, N) uniforms and return (3, N) directions (structure of arrays);
# these tests hold samples as (N, k) rows.
def _rows(fn):
    return lambda u, *args: fn(np.asarray(u).T, *args).T


square_to_cosine_hemisphere = _rows(sampling.square_to_cosine_hemisphere)
square_to_cosine_hemisphere_pdf = _rows(sampling.square_to_cosine_hemisphere_pdf)
square_to_uniform_sphere = _rows(sampling.square_to_uniform_sphere)
square_to_uniform_sphere_pdf = _rows(sampling.square_to_uniform_sphere_pdf)
square_to_uniform_cone = _rows(sampling.square_to_uniform_cone)
square_to_uniform_cone_pdf = _rows(sampling.square_to_uniform_cone_pdf)
square_to_triangle = _rows(sampling.square_to_triangle)


def coordinate_frame(n: np.ndarray):
    s, t = frame(n.T)
    return s.T, t.T


def spherical_triangle_area(p, v0, v1, v2):
    return sampling.spherical_triangle_area(p.T, v0.T, v1.T, v2.T)


def dotc(a, b):
    return (a * b).sum(axis=0)


def ray_triangle_barycentrics(o, v0, e1, e2, w) -> np.ndarray:
    """(2, N) barycentrics (b1, b2) where rays o + t w meet the planes of triangles
    (v0, v0 + e1, v0 + e2) (Moller-Trumbore), clamped into the triangle; the centroid for rays
    parallel to it."""
    s1 = np.cross(w, e2, axis=0)
    div = dotc(s1, e1)
    inv = 1 / np.where(div != 0, div, 1)
    s = o - v0
    b1 = np.clip(dotc(s, s1) * inv, 0, 1)
    b2 = np.clip(dotc(w, np.cross(s, e1, axis=0)) * inv, 0, 1)
    total = b1 + b2
    scale = np.where(total > 1, 1 / np.where(total > 0, total, 1), 1)
    bary = np.stack([b1 * scale, b2 * scale])
    return np.where(div != 0, bary, np.asarray(1 / 3, bary.dtype))


def square_to_spherical_triangle(u, p, v0, v1, v2):
    """Barycentrics (N, 2) of directions sampled uniformly in solid angle."""
    a, b, c, omega = spherical_triangle(p.T, v0.T, v1.T, v2.T)
    w = sampling.square_to_spherical_triangle(u.T, a, b, c, omega)
    return ray_triangle_barycentrics(p.T, v0.T, (v1 - v0).T, (v2 - v0).T, w).T


SAMPLES = 1_000_000
ALPHA = 0.01
THETA_BINS, PHI_BINS = 101, 202

SUN_HALF_ANGLE = 0.5 * math.radians(0.533)  # the real sun: Blender's default sun angle is 0.526 deg
CONE_COS = {
    "cone-120deg": math.cos(math.radians(120)),
    "cone-hemisphere": 0.0,
    "cone-45deg": math.cos(math.radians(45)),
    "cone-sun": math.cos(SUN_HALF_ANGLE),
    "cone-1e-4rad": math.cos(1e-4),
}
SPHERICAL_CASES = ["cosine-hemisphere", "uniform-sphere", *CONE_COS]
DISCRETE_CASES = ["alias-1e-8..1e8", "alias-1e-30..1e30", "alias-with-zeros"]
# Triangles seen from the origin for solid-angle sampling: big and close, obtuse and oblique,
# and small (just above the area-sampling threshold).
SPHERICAL_TRIANGLES = {
    "sph-tri-big": ((-1.0, -1.0, 0.5), (2.0, -1.0, 0.5), (-1.0, 2.0, 0.5)),
    "sph-tri-oblique": ((0.2, 0.1, 0.3), (3.0, 0.5, 0.2), (0.5, 0.4, 2.5)),
    "sph-tri-small": ((0.0, 0.0, 3.0), (0.47, 0.0, 3.0), (0.0, 0.42, 3.05)),  # 1.06e-2 sr
}
# Rectangles (corner, x axis, y axis, lengths) seen from the origin: big and close (4.3 sr),
# oblique and off to the side, below the point (z0 > 0 in the paper's frame), and small (1.2e-2
# sr, just above the area-sampling threshold).
SPHERICAL_RECTANGLES = {
    "sph-rect-big": ((-1.0, -1.5, 0.5), (1, 0, 0), (0, 1, 0), 2.5, 3.0),
    "sph-rect-oblique": ((0.3, 0.2, 0.4), (0.6, 0.8, 0), (0, 0, 1), 3.0, 2.0),
    "sph-rect-below": ((-0.5, -0.5, -0.7), (0, 1, 0), (1, 0, 0), 2.0, 1.0),
    "sph-rect-small": ((0.0, 0.0, 3.0), (1, 0, 0), (0, 1, 0), 0.3, 0.35),
}
ALL_CASES = [*SPHERICAL_CASES, "triangle", *SPHERICAL_TRIANGLES, *SPHERICAL_RECTANGLES,
             *DISCRETE_CASES]  # fmt: skip
# Sidak: the family-wise false-failure rate of the whole file is ALPHA.
ALPHA_PER_CASE = sidak(ALPHA, len(ALL_CASES))


def test_gamma_q_reference_values() -> None:
    """The p-value helper itself: chi^2 with 2 dof has sf exp(-x/2); 1 dof has erfc(sqrt(x/2));
    the median of chi^2 with k dof is about k (1 - 2/(9k))^3 (Wilson-Hilferty)."""
    for x in (0.1, 1.0, 5.0, 30.0, 200.0):
        assert gamma_q(1.0, 0.5 * x) == pytest.approx(math.exp(-0.5 * x), rel=1e-12)
        assert gamma_q(0.5, 0.5 * x) == pytest.approx(math.erfc(math.sqrt(0.5 * x)), rel=1e-10)
    for k in (100, 10_000):
        median = k * (1 - 2 / (9 * k)) ** 3
        assert gamma_q(0.5 * k, 0.5 * median) == pytest.approx(0.5, abs=2e-3)


@dataclass(frozen=True)
class Warp:
    sample: Callable[[np.ndarray], np.ndarray]
    pdf: Callable[[np.ndarray], np.ndarray]
    cap: Cap


def spherical_warp(case: str) -> Warp:
    if case == "cosine-hemisphere":
        return Warp(square_to_cosine_hemisphere, square_to_cosine_hemisphere_pdf, Cap(-1.0))
    if case == "uniform-sphere":
        return Warp(square_to_uniform_sphere, square_to_uniform_sphere_pdf, Cap(-1.0))
    cos_max = CONE_COS[case]
    # A cap 1.37x the cone's (in 1 - cos): the cone's edge cuts a row of cells off its edges.
    c0 = max(-1.0, 1.0 - 1.37 * (1.0 - cos_max))
    one_minus = 1.0 - cos_max
    return Warp(
        lambda u: square_to_uniform_cone(u, np.full(u.shape[0], one_minus)),
        lambda w: square_to_uniform_cone_pdf(w, np.full(w.shape[0], one_minus)),
        Cap(c0),
    )


def uniforms(seed: int, n: int = SAMPLES) -> np.ndarray:
    return np.random.default_rng(seed).random((n, 2))


@pytest.mark.parametrize("case", SPHERICAL_CASES)
def test_spherical_sampler_chi2(case: str) -> None:
    warp = spherical_warp(case)
    w = warp.sample(uniforms(ALL_CASES.index(case)))
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), 1.0, atol=1e-12)
    counts, outside = histogram(warp.cap.to_square(w), THETA_BINS, PHI_BINS)
    cap = warp.cap
    cell_mass = integrate_cells(
        lambda xy: warp.pdf(cap.from_square(xy)) * (2 * np.pi * cap.span), THETA_BINS, PHI_BINS
    )
    expected = SAMPLES * cell_mass
    outside_expected = max(0.0, SAMPLES - expected.sum())
    result = pearson_chi2(
        np.append(counts.ravel(), outside), np.append(expected.ravel(), outside_expected)
    )
    assert result.p_value > ALPHA_PER_CASE, result


@pytest.mark.parametrize("case", SPHERICAL_CASES)
def test_spherical_pdf_normalisation(case: str) -> None:
    """int pdf d omega over the cap (fine 1-D midpoint rule in z: these pdfs do not depend on phi)
    equals the fraction of samples the sampler produces inside the support, within 1e-3."""
    warp = spherical_warp(case)
    n = 1_000_000
    x = (np.arange(n) + 0.5) / n
    xy = np.column_stack([x, np.zeros(n)])
    integral = float(warp.pdf(warp.cap.from_square(xy)).mean() * 2 * np.pi * warp.cap.span)
    w = warp.sample(uniforms(100 + ALL_CASES.index(case), 100_000))
    valid = float((warp.pdf(w) > 0).mean())
    assert valid == 1.0  # every sample lies where its own pdf is positive
    assert abs(integral - valid) < 1e-3, integral


def test_warps_at_the_unit_square_corners() -> None:
    """u = 0 and u -> 1 (the largest double below 1) give finite unit directions inside the
    support: the concentric map's origin guard and the cone's 1 - cos form hold at the edges."""
    edge = np.nextafter(1.0, 0.0)
    u = np.array([[a, b] for a in (0.0, 0.5, edge) for b in (0.0, 0.5, edge)])
    for w in (
        square_to_cosine_hemisphere(u),
        square_to_uniform_sphere(u),
        square_to_uniform_cone(u, np.full(u.shape[0], 1 - CONE_COS["cone-sun"])),
    ):
        assert np.isfinite(w).all()
        np.testing.assert_allclose(np.linalg.norm(w, axis=1), 1.0, atol=1e-12)
    assert (square_to_cosine_hemisphere(u)[:, 2] >= 0).all()
    one_minus = np.full(u.shape[0], 1 - CONE_COS["cone-sun"])
    cone = square_to_uniform_cone(u, one_minus)
    assert (square_to_uniform_cone_pdf(cone, one_minus) > 0).all()


def test_frames_are_orthonormal_and_right_handed() -> None:
    """coordinate_frame (Duff et al. 2017) for random normals and the poles, where the branch of
    its sign trick switches; to_world maps local +z onto n."""
    rng = np.random.default_rng(11)
    n = rng.normal(size=(10_000, 3))
    poles = [[0, 0, 1], [0, 0, -1], [1, 0, -0.0], [0, 1, 0.0], [1e-9, 0, -1], [0, -1e-9, 1]]
    n = np.concatenate([n, poles])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    s, t = coordinate_frame(n)
    for a, b in ((s, t), (s, n), (t, n)):
        np.testing.assert_allclose((a * b).sum(axis=1), 0.0, atol=1e-12)
    for a in (s, t):
        np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(s, t), n, atol=1e-12)
    local_z = np.tile([0.0, 0.0, 1.0], (n.shape[0], 1))
    np.testing.assert_allclose(to_world(local_z.T, n.T).T, n, atol=1e-12)


# ---- triangle points -------------------------------------------------------------------------


def test_triangle_sampler_chi2() -> None:
    """Barycentrics (b1, b2) binned on a 101 x 101 grid over [0, 1]^2. The diagonal b1 + b2 = 1
    passes through cell corners, so each cell lies fully inside the triangle (expected 2N/K^2),
    exactly half inside (N/K^2) or outside (0): the uniform-area expectation is exact."""
    k = 101
    b = square_to_triangle(uniforms(ALL_CASES.index("triangle")))
    assert (b >= 0).all() and (b.sum(axis=1) <= 1).all()
    counts, outside = histogram(b, k, k)
    assert outside == 0
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    inside_area = np.where(i + j < k - 1, 1.0, np.where(i + j == k - 1, 0.5, 0.0)) / k**2
    expected = SAMPLES * inside_area / 0.5  # the triangle's area in the (b1, b2) plane is 1/2
    result = pearson_chi2(counts, expected)
    assert result.p_value > ALPHA_PER_CASE, result


# ---- spherical triangles (solid-angle light sampling) ----------------------------------------


def _triangle_case(case: str, n: int):
    v = np.array(SPHERICAL_TRIANGLES[case], np.float64)
    p = np.zeros((n, 3))
    return p, np.tile(v[0], (n, 1)), np.tile(v[1], (n, 1)), np.tile(v[2], (n, 1))


def _solid_angle_density(case: str):
    """Density, over the unit square of square_to_triangle's (area-preserving) parameters, of
    points whose directions are uniform in solid angle: A (cos theta_l / d^2) / Omega."""
    v0, v1, v2 = (np.array(c) for c in SPHERICAL_TRIANGLES[case])
    e1, e2 = v1 - v0, v2 - v0
    n = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(n)
    n /= np.linalg.norm(n)
    omega = spherical_triangle_area(*(a[:1] for a in _triangle_case(case, 1)))[0]

    def density(u: np.ndarray) -> np.ndarray:
        b = square_to_triangle(u)
        x = v0 + b[:, 0:1] * e1 + b[:, 1:2] * e2
        d2 = (x * x).sum(axis=1)
        cos_l = np.abs(x @ n) / np.sqrt(d2)
        return area * cos_l / d2 / omega

    return density


def _triangle_square_coords(b: np.ndarray) -> np.ndarray:
    """Inverse of square_to_triangle: b1 = u1 sqrt(u0), b2 = 1 - sqrt(u0)."""
    s = 1.0 - b[:, 1]
    u = np.column_stack([s * s, b[:, 0] / np.where(s > 0, s, 1.0)])
    # Points on the triangle's edges can round to u = 1 (+1 ulp): keep them in the last cell.
    return np.clip(u, 0.0, np.nextafter(1.0, 0.0))


@pytest.mark.parametrize("case", list(SPHERICAL_TRIANGLES))
def test_spherical_triangle_sampler_chi2(case: str) -> None:
    k = 64
    u = uniforms(ALL_CASES.index(case))
    corners = _triangle_case(case, u.shape[0])
    b = square_to_spherical_triangle(u.astype(np.float32), *(c.astype(np.float32) for c in corners))
    assert (b >= 0).all() and (b.sum(axis=1) <= 1 + 1e-6).all()
    counts, outside = histogram(_triangle_square_coords(b.astype(np.float64)), k, k)
    assert outside == 0
    expected = SAMPLES * integrate_cells(_solid_angle_density(case), k, k)
    result = pearson_chi2(counts, expected)
    assert result.p_value > ALPHA_PER_CASE, result


@pytest.mark.parametrize("case", list(SPHERICAL_TRIANGLES))
def test_spherical_triangle_area_matches_the_integral(case: str) -> None:
    """Van Oosterom-Strackee's closed form against integral of cos / d^2 over the triangle."""
    total = integrate_cells(_solid_angle_density(case), 128, 128).sum()
    assert total == pytest.approx(1.0, abs=1e-3)


# ---- spherical rectangles (solid-angle light sampling) ---------------------------------------


def _rectangle_case(case: str, n: int):
    """The case's rectangle as float32 (3, n) rows for sampling.spherical_rectangle, and as
    float64 (corner, x, y, z, len_x, len_y)."""
    corner, x, y, lx, ly = SPHERICAL_RECTANGLES[case]
    corner, x, y = (np.array(v, np.float64) for v in (corner, x, y))
    z = np.cross(x, y)

    def rows(v):
        return np.tile(v.astype(np.float32)[:, None], (1, n))

    p = np.zeros((3, n), np.float32)
    lengths = np.full(n, lx, np.float32), np.full(n, ly, np.float32)
    r = sampling.spherical_rectangle(p, rows(corner), rows(x), rows(y), rows(z), *lengths)
    return r, (corner, x, y, z, lx, ly)


def _rectangle_density(case: str, omega: float):
    """Density over the rectangle's unit square (s / len_x, t / len_y) of points whose
    directions are uniform in solid angle: A cos theta_l / (d^2 Omega)."""
    _, (corner, x, y, z, lx, ly) = _rectangle_case(case, 1)

    def density(u: np.ndarray) -> np.ndarray:
        q = corner + u[:, 0:1] * lx * x + u[:, 1:2] * ly * y
        d2 = (q * q).sum(axis=1)
        return lx * ly * np.abs(q @ z) / np.sqrt(d2) / d2 / omega

    return density


@pytest.mark.parametrize("case", list(SPHERICAL_RECTANGLES))
def test_spherical_rectangle_sampler_chi2(case: str) -> None:
    """Urena et al.'s warp against its own density 1 / omega, mapped back to the rectangle."""
    k = 64
    u = uniforms(ALL_CASES.index(case))
    r, (_, _, _, _, lx, ly) = _rectangle_case(case, u.shape[0])
    xu, yv = sampling.square_to_spherical_rectangle(u.T.astype(np.float32), r)
    assert ((xu >= r.x0) & (xu <= r.x1) & (yv >= r.y0) & (yv <= r.y1)).all()
    st = np.column_stack([(xu - r.x0) / lx, (yv - r.y0) / ly]).astype(np.float64)
    counts, outside = histogram(np.clip(st, 0.0, np.nextafter(1.0, 0.0)), k, k)
    assert outside == 0
    expected = SAMPLES * integrate_cells(_rectangle_density(case, float(r.omega[0])), k, k)
    result = pearson_chi2(counts, expected)
    assert result.p_value > ALPHA_PER_CASE, result


@pytest.mark.parametrize("case", list(SPHERICAL_RECTANGLES))
def test_spherical_rectangle_solid_angle_matches_the_integral(case: str) -> None:
    """The interior-angle solid angle (float32) against the integral of cos / d^2 over the
    rectangle, and against the same rectangle as two spherical triangles (float64)."""
    r, (corner, x, y, _, lx, ly) = _rectangle_case(case, 1)
    omega = float(r.omega[0])
    total = integrate_cells(_rectangle_density(case, omega), 128, 128).sum()
    assert total == pytest.approx(1.0, abs=1e-3)
    a, b, c, d = corner, corner + lx * x, corner + lx * x + ly * y, corner + ly * y
    p = np.zeros((1, 3))
    halves = spherical_triangle_area(p, a[None], b[None], c[None]) + spherical_triangle_area(
        p, a[None], c[None], d[None]
    )
    assert omega == pytest.approx(float(halves[0]), rel=2e-5)


# ---- alias tables ----------------------------------------------------------------------------


def alias_weights(case: str) -> np.ndarray:
    rng = np.random.default_rng(21)
    if case == "alias-1e-8..1e8":
        return 10.0 ** rng.uniform(-8, 8, 997)
    if case == "alias-1e-30..1e30":
        return rng.permutation(10.0 ** np.arange(-30, 31))
    w = 10.0 ** rng.uniform(-2, 2, 500)
    w[rng.random(500) < 0.3] = 0.0
    w[-1] = 0.0
    return w


def implied_pmf(table: AliasTable) -> np.ndarray:
    """The exact distribution the table samples: column i keeps prob[i] / n, gives the rest to
    alias[i] (Walker 1977)."""
    n = table.prob.size
    return (table.prob + np.bincount(table.alias, 1.0 - table.prob, n)) / n


@pytest.mark.parametrize("case", DISCRETE_CASES)
def test_alias_table_chi2(case: str) -> None:
    w = alias_weights(case)
    table = AliasTable.build(w)
    # The reference pmf, normalised independently in exact rational-free float64 (fsum).
    reference = w / math.fsum(w)
    assert (table.pmf[w > 0] > 0).all()  # no weight underflowed (1e-30 / 1e30 = 1e-60)
    np.testing.assert_allclose(table.pmf, reference, rtol=1e-12, atol=0)
    # The table's own distribution equals its pmf: exactly 0 for zero weights, and within
    # rounding elsewhere (absolute 1e-15 for large entries, 1e-12 relative for tiny ones).
    implied = implied_pmf(table)
    assert (implied[w == 0] == 0).all()
    np.testing.assert_allclose(implied, table.pmf, rtol=1e-12, atol=1e-15)
    rng = np.random.default_rng(ALL_CASES.index(case))
    idx = table.sample(rng.random(SAMPLES))
    assert idx.min() >= 0 and idx.max() < w.size
    assert (w[idx] > 0).all()  # a zero-weight light is never picked
    counts = np.bincount(idx, minlength=w.size)
    result = pearson_chi2(counts, SAMPLES * reference)
    assert result.p_value > ALPHA_PER_CASE, result


def test_alias_table_edge_uniforms() -> None:
    """u -> 1 (the largest double below 1, float32's below 1, and 1.0 itself) never indexes past
    the table nor picks a zero-weight entry."""
    w = np.array([3.0, 0.0, 1e-20, 5.0, 0.0])
    table = AliasTable.build(w)
    u = np.array(
        [0.0, np.nextafter(1.0, 0.0), float(np.nextafter(np.float32(1), np.float32(0))), 1.0]
    )
    idx = table.sample(u)
    assert ((idx >= 0) & (idx < w.size)).all()
    assert (w[idx] > 0).all()


@pytest.mark.parametrize(
    "weights", [[], [0.0, 0.0], [1.0, -1.0], [1.0, np.nan], [1.0, np.inf], [[1.0, 2.0]]]
)
def test_alias_table_rejects_bad_weights(weights) -> None:
    with pytest.raises(ValueError, match="alias table"):
        AliasTable.build(np.array(weights, dtype=np.float64))


def test_alias_table_huge_weights_do_not_overflow() -> None:
    """Many weights near the float64 maximum: the sum would overflow without the scaling."""
    w = np.full(1000, 1e306)
    table = AliasTable.build(w)
    np.testing.assert_allclose(table.pmf, 1e-3, rtol=1e-12)
    np.testing.assert_allclose(implied_pmf(table), 1e-3, rtol=1e-12)
