"""Clamp Direct / Indirect, as Cycles (film_clamp_light): each contribution's R + G + B is
limited to 3x the clamp value, direct ones (at the camera's vertex) and indirect ones apart.
Biased on purpose: less variance, less energy; off (0) changes nothing."""

from __future__ import annotations

import numpy as np

from ember.kernel import Camera, Materials, RenderSettings, Scene, render, scenes


def test_clamp_direct_limits_what_the_camera_sees_exactly() -> None:
    """A camera facing an emitter of radiance (10, 20, 30): clamped at 2 the sum 60 becomes 6,
    each channel scaled alike: (1, 2, 3)."""
    b = scenes.MeshBuilder()
    b.quad([-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0], 0)
    cam = np.eye(4)
    cam[2, 3] = 1.0
    camera = Camera(cam, 4, 4, projection="orthographic", screen_window=(-1, 1, -1, 1))
    scene = Scene(camera, b.mesh(), Materials.single((0, 0, 0), (10, 20, 30)))
    clamped = render(scene, RenderSettings(samples=4, clamp_direct=2.0, max_bounces=0))
    np.testing.assert_allclose(clamped.mean(), np.broadcast_to([1, 2, 3], (4, 4, 3)), rtol=1e-12)
    loose = render(scene, RenderSettings(samples=4, clamp_direct=50.0, max_bounces=0))
    np.testing.assert_allclose(loose.mean(), np.broadcast_to([10, 20, 30], (4, 4, 3)))


def test_clamping_trades_energy_for_variance() -> None:
    """The small-light Cornell box (lights of radiance ~15 a channel, so sums ~37 > 3): clamping
    at 1 lowers the image mean and its variance, direct light most (measured: mean x0.54,
    variance x0.14 with Clamp Direct; x0.97 and x0.95 with Clamp Indirect alone, the box's
    noise being mostly direct); clamping off is the unclamped render, bit for bit."""
    scene = scenes.cornell_box("small", 24)
    free = render(scene, RenderSettings(samples=64, seed=3))
    off = render(scene, RenderSettings(samples=64, seed=3, clamp_direct=0.0, clamp_indirect=0.0))
    np.testing.assert_array_equal(off.sum, free.sum)
    for direct, indirect, mean_below, var_below in ((1.0, 0.0, 0.7, 0.3), (0.0, 1.0, 0.99, 0.99)):
        settings = RenderSettings(samples=64, seed=3, clamp_direct=direct, clamp_indirect=indirect)
        clamped = render(scene, settings)
        assert clamped.mean().mean() < mean_below * free.mean().mean(), (direct, indirect)
        assert clamped.variance().mean() < var_below * free.variance().mean(), (direct, indirect)
