"""Rectangular emitters (kernel/rectangles.py): which emitting triangles pair into rectangles,
the rectangles' frames, and that a scene renders the same whether its quads are sampled as
rectangles or as triangles.

The sampler's own distribution is checked by chi^2 in tests/stats/test_chi2.py, its pdf against
the emission lookup in tests/stats/test_light_pdf.py, and direct light from square emitters
against Lambert's polygon formula in tests/kernel/test_lambert.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import RenderSettings, prepare, render, scenes
from ember.kernel.prepare import PreparedScene
from ember.kernel.rectangles import pair_rectangles, rectangle_frames

A, B, C, D = (np.array(v, np.float64) for v in ([0, 0, 1], [2, 0, 1], [2, 1, 1], [0, 1, 1]))


def pairs_of(*triangles, group=None) -> set[tuple[int, int]]:
    corners = np.array(triangles, np.float64)
    g = np.zeros(corners.shape[0], np.int64) if group is None else np.asarray(group)
    return {tuple(sorted(p)) for p in pair_rectangles(corners, g).tolist()}


def test_a_quad_pairs_along_either_diagonal() -> None:
    assert pairs_of((A, B, C), (A, C, D)) == {(0, 1)}
    assert pairs_of((A, B, D), (B, C, D)) == {(0, 1)}
    # Any corner order that keeps the winding.
    assert pairs_of((C, A, B), (D, A, C)) == {(0, 1)}


def test_shapes_that_are_not_rectangles_do_not_pair() -> None:
    shear = np.array([0.5, 0, 0])
    # A parallelogram: its halves share a diagonal but have no right angle.
    assert pairs_of((A, B, C + shear), (A, C + shear, D + shear)) == set()
    # A kite: two right triangles on one hypotenuse, their right angles not opposite.
    mid = 0.5 * (A + C)
    r = np.linalg.norm(C - A) / 2
    e = (C - A) / (2 * r)
    side = np.cross(e, [0, 0, 1])
    p1 = mid + r * (np.cos(0.3) * e + np.sin(0.3) * side)
    p2 = mid + r * (np.cos(1.0) * e - np.sin(1.0) * side)
    assert pairs_of((A, p1, C), (A, C, p2)) == set()
    # Opposite windings (normals facing away from each other).
    assert pairs_of((A, B, C), (A, D, C)) == set()


def test_groups_decide_which_halves_may_pair() -> None:
    assert pairs_of((A, B, C), (A, C, D), group=[0, 1]) == set()
    assert pairs_of((A, B, C), (A, C, D), group=[-1, -1]) == set()
    assert pairs_of((A, B, C), (A, C, D), group=[3, 3]) == {(0, 1)}


def test_a_subdivided_rotated_plane_pairs_every_quad() -> None:
    """A 3 x 2 grid of quads sharing vertices (a subdivided plane), rotated and stored in
    float32 as Blender stores vertices: six rectangles, no triangle left alone."""
    b = scenes.MeshBuilder()
    for i in range(3):
        for j in range(2):
            b.quad([i, j, 0], [i + 1, j, 0], [i + 1, j + 1, 0], [i, j + 1, 0], 0)
    m = b.mesh()
    a = 0.7
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a) * 0.6, np.cos(a) * 0.6, -0.8],
                    [np.sin(a) * 0.8, np.cos(a) * 0.8, 0.6]])  # fmt: skip
    vertices = (m.vertices @ rot.T * 3.7 + [1e3, -2e2, 5]).astype(np.float32).astype(np.float64)
    corners = vertices[m.triangles]
    pairs = pair_rectangles(corners, np.zeros(corners.shape[0], np.int64))
    assert pairs.shape == (6, 2)
    assert np.unique(pairs).size == 12
    corner, x, y, z, lx, ly = rectangle_frames(corners, pairs)
    np.testing.assert_allclose(lx * ly, 3.7**2, rtol=1e-5)
    # The frame's far corner is the partner triangle's right-angle corner, and z the normal.
    far = corner + lx[:, None] * x + ly[:, None] * y
    to_far = np.linalg.norm(corners[pairs[:, 1]] - far[:, None], axis=2).min(axis=1)
    assert (to_far < 1e-5 * 3.7).all(), to_far
    t = corners[pairs[:, 0]]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    np.testing.assert_allclose(z, n / np.linalg.norm(n, axis=1, keepdims=True), atol=1e-6)


def test_the_cornell_boxes_emitters_become_rectangles() -> None:
    lights = PreparedScene(scenes.cornell_box("large", 8), RenderSettings()).lights
    assert (lights.triangles.size, lights.rectangles.size) == (0, 1)
    assert lights.single_entry  # one light: no light-pick dimension drawn
    lights = PreparedScene(scenes.cornell_box("small", 8), RenderSettings()).lights
    assert (lights.triangles.size, lights.rectangles.size) == (0, 24)


@pytest.mark.parametrize("light", ["large", "small"])
def test_rectangles_render_what_their_triangles_render(light: str, monkeypatch) -> None:
    """The same Cornell box with its quads sampled as rectangles and as triangle pairs (both
    unbiased): every pixel's difference within 5 sigma of the two films' own variances, the
    image mean within 4 (MIS, solid-angle and area sampling both in play)."""
    scene = scenes.cornell_box(light, 24)
    settings = RenderSettings(samples=256, max_bounces=8, seed=3, workers="threads")
    rect = render(scene, settings)
    monkeypatch.setattr(prepare, "pair_rectangles", lambda c, g: np.zeros((0, 2), np.int64))
    tri = render(scene, settings)
    assert PreparedScene(scene, settings).lights.rectangles.size == 0
    diff = rect.mean() - tri.mean()
    var = rect.variance() + tri.variance()
    z = np.abs(diff) / np.sqrt(np.maximum(var, 1e-30))
    assert (z < 5).mean() > 0.999, z.max()
    z_mean = diff.mean(axis=(0, 1)) / np.sqrt(var.sum(axis=(0, 1)) / diff[..., 0].size ** 2)
    assert np.all(np.abs(z_mean) < 4), z_mean
