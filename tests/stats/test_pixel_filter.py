"""Pixel filters by filter importance sampling (kernel/camera.py, PixelFilter): the offsets a
sample gets from its pixel centre follow the filter's profile (chi^2 against the profile
integrated per bin), within its support, symmetric; and a film so sampled is the filtered
image: the mean of a filtered step edge equals the convolution of the step with the filter."""

from __future__ import annotations

import numpy as np
import pytest
from chi2 import pearson_chi2, sidak

from ember.kernel import Camera, Materials, RenderSettings, Scene, render, scenes
from ember.kernel.camera import PixelFilter

CASES = [("box", 1.0), ("box", 2.0), ("gaussian", 1.5), ("blackman_harris", 1.5),
         ("blackman_harris", 0.7)]  # fmt: skip
ALPHA = sidak(0.01, len(CASES))


@pytest.mark.parametrize(("kind", "width"), CASES)
def test_offsets_follow_the_filter(kind: str, width: float) -> None:
    f = PixelFilter(kind, width)
    n = 1_000_000
    offsets = f.offsets(np.random.default_rng(1).random(n))
    r = f.radius
    assert np.abs(offsets).max() <= r
    edges = np.linspace(-r, r, 201)
    counts, _ = np.histogram(offsets, edges)
    fine = np.linspace(-r, r, 200 * 64 + 1)
    mass = f.profile(fine)
    mass = 0.5 * (mass[1:] + mass[:-1])
    mass = mass.reshape(200, 64).sum(axis=1)
    expected = n * mass / mass.sum()
    assert pearson_chi2(counts, expected).p_value > ALPHA
    assert abs(offsets.mean()) < 5 * offsets.std() / np.sqrt(n)


def test_a_step_edge_is_filtered() -> None:
    """A white plane over the left half of an orthographic view, black sky: each column's mean
    is the filter's cumulative distribution at the edge's distance from the column centre."""
    width = 16
    b = scenes.MeshBuilder()
    b.quad([-10, -10, 0], [0, -10, 0], [0, 10, 0], [-10, 10, 0], 0)
    cam = np.eye(4)
    cam[2, 3] = 1.0
    camera = Camera(cam, width, 4, projection="orthographic", screen_window=(-8, 8, -2, 2))
    materials = Materials.single(albedo=(0.0, 0.0, 0.0), emission=(1.0, 1.0, 1.0))
    scene = Scene(camera, b.mesh(), materials)
    for kind, w in (("blackman_harris", 1.5), ("gaussian", 1.0), ("box", 1.0)):
        film = render(scene, RenderSettings(samples=4096, pixel_filter=kind, filter_width=w))
        column = film.mean()[..., 0].mean(axis=0)
        f = PixelFilter(kind, w)
        centres = np.arange(width) + 0.5 - width / 2  # the edge is at x = 0
        v = np.linspace(-f.radius, f.radius, 20001)
        cdf = np.cumsum(f.profile(v))
        cdf /= cdf[-1]
        expected = np.interp(-centres, v, cdf)  # share of the filter left of the edge
        np.testing.assert_allclose(column, expected, atol=0.01)
