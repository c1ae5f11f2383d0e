"""Material, world and light thumbnails render with Ember (bl_use_preview).

`bpy.ops.wm.previews_ensure()` renders the preview of every shading datablock that has users
and no preview yet, synchronously and through the scene's engine with `is_preview` set, in
Blender's own preview scene (preview.blend: a sphere on a floor hidden from the camera, two
area lights, a transparent film). That works under the bpy module, so these tests render real
thumbnails and read `ID.preview.image_pixels_float`. What only the UI shows (the thumbnail
refreshing while a material is edited, the preview job cancelling) is not covered here.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ember.engine import final, properties  # noqa: E402


def principled(name: str, colour) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*colour, 1.0)
    return mat


def thumbnail(idblock) -> np.ndarray:
    """(H, W, 4) float pixels of the 128 px preview, row 0 at the top."""
    preview = idblock.preview
    w, h = preview.image_size
    assert (w, h) == (128, 128), (w, h)
    pixels = np.array(preview.image_pixels_float[:], np.float32)
    return pixels.reshape(h, w, 4)[::-1]


@pytest.fixture
def previews(ember_engine, monkeypatch):
    """Records every Ember render (is_preview, resolution, settings' samples and bounces)."""
    calls = []
    real = final.settings_for

    def recording(engine, scene):
        settings = real(engine, scene)
        calls.append((engine.is_preview, engine.resolution_x, settings))
        return settings

    monkeypatch.setattr(final, "settings_for", recording)
    ember_engine.render.engine = "EMBER"
    return calls


def test_material_thumbnails_render_with_ember(previews, capfd) -> None:
    red = principled("Red", (0.8, 0.05, 0.05))
    green = principled("Green", (0.05, 0.8, 0.05))
    for i, mat in enumerate((red, green)):
        bpy.ops.mesh.primitive_cube_add(location=(3 * i, 0, 0))
        bpy.context.active_object.data.materials.append(mat)
    capfd.readouterr()
    bpy.ops.wm.previews_ensure()
    printed = capfd.readouterr().out
    # Each material: the 32 px icon and the 128 px preview, both Ember's, with preview settings.
    assert len(previews) == 4 and all(is_preview for is_preview, _, _ in previews), previews
    assert sorted(size for _, size, _ in previews) == [32, 32, 128, 128]
    for _, _, settings in previews:
        assert settings.samples == properties.PREVIEW_SAMPLES
        assert settings.max_bounces == properties.PREVIEW_MAX_BOUNCES
        assert settings.batch_size == properties.PREVIEW_BATCH_SIZE
    # Blender's preview scene is not the user's: no warnings, no status line per thumbnail.
    assert "Warning: Ember" not in printed and "Ember: 128x128" not in printed, printed
    for mat, channel in ((red, 0), (green, 1)):
        image = thumbnail(mat)
        assert np.isfinite(image).all()
        sphere = image[..., 3] > 0.99
        # The sphere covers the middle of the frame, the corners are background: the floor,
        # hidden from the camera in Blender's preview scene, is left out (not opaque grey).
        assert sphere[64, 64] and not sphere[2, 2] and image[2, 2, 3] == 0.0
        assert 0.3 < sphere.mean() < 0.7, sphere.mean()
        # Thumbnails are display-referred (the scene's view transform desaturates them).
        rgb = image[sphere][:, :3].mean(axis=0)
        assert rgb[channel] > 1.4 * np.delete(rgb, channel).max(), (mat.name, rgb)


def test_world_thumbnail_renders_with_ember(previews) -> None:
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.1, 0.3, 0.8, 1.0)
    bpy.ops.wm.previews_ensure()
    assert len(previews) == 2 and all(p[0] for p in previews), previews
    image = thumbnail(world)
    assert np.isfinite(image).all() and (image[..., 3] == 1.0).all()
    mean = image[..., :3].mean(axis=(0, 1))
    assert mean[2] > mean[1] > mean[0], mean  # blue sky, through the view transform
