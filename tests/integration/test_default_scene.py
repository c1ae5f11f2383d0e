"""Blender's default scene (the cube, its camera and its 1000 W point light of radius 0.1 m with
Soft Falloff) renders with Ember as cleanly as the same scene with a point light of radius 0.

The light is a disk of radius r facing each shading point (Cycles' soft falloff), sampled in
area by next-event estimation: at 32 spp its noise must be within 1.3x of the delta light's
(sampling it by tessellated triangles gave 5.4% against 1.1%). And the two images agree where
the light is far: the disk's irradiance differs from the point's by r^2 / (d^2 + r^2) < 0.1%.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import render_still  # noqa: E402

from ember.engine import final  # noqa: E402

SIZE, SPP = 64, 32


def default_scene(radius: float):
    bpy.ops.wm.read_factory_settings(use_empty=False)
    import ember

    if not hasattr(bpy.types.Scene, "ember"):
        ember.register()
    scene = bpy.context.scene
    scene.render.engine = "EMBER"
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.ember.samples = SPP
    light = bpy.data.objects["Light"].data
    assert light.type == "POINT" and light.use_soft_falloff
    light.shadow_soft_size = radius
    return scene


def test_default_point_light_is_as_clean_as_a_delta_light(tmp_path) -> None:
    noise, images = {}, {}
    for radius in (0.1, 0.0):
        scene = default_scene(radius)
        images[radius] = render_still(scene, tmp_path / f"r{radius}")[..., :3]
        noise[radius] = final.last_stats["rel_rmse_estimate"]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    print(f"noise at 32 spp: radius 0.1 m {noise[0.1]:.4f}, radius 0 {noise[0.0]:.4f}")
    assert noise[0.1] <= 1.3 * noise[0.0]
    # Same light, both renders noisy: the image means agree within a few percent.
    assert images[0.1].mean() == pytest.approx(images[0.0].mean(), rel=0.03)
    assert np.isfinite(images[0.1]).all()
