"""What Ember writes into Blender's RenderResult: passes, row order, alpha, border, layers.

Oracles are closed forms: a camera looking straight down at a plane z = 0 from height 3 sees
camera-space depth 3 at every pixel that hits it (Blender's Z pass), the normal (0, 0, 1), and
world colour exactly where camera rays escape (weight 1 at the camera vertex). The plane covers
only the image's top half, so a missing or doubled row flip shows. Pass pixels are read back
from Blender's RenderPass rects (rect.foreach_get) after Ember's final write.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy  # noqa: E402
from render_bpy import exr_channels, load_pixels  # noqa: E402

from ember.engine import result as result_module  # noqa: E402
from ember.examples import cornell_box  # noqa: E402
from ember.kernel import RenderSettings, render, scenes  # noqa: E402

WORLD = (0.3, 0.5, 0.7)
HEIGHT = 3.0


@pytest.fixture
def captured(monkeypatch) -> dict:
    """Pass name -> (H, W, C) pixels Blender holds after Ember's final write (row 0 = BOTTOM,
    as in RenderPass.rect), for the last view layer rendered; 'progressive' counts refreshes."""
    out: dict = {"progressive": 0}
    write = result_module.ResultWriter.write

    def spy(self, film, progressive_only=False):
        write(self, film, progressive_only)
        if progressive_only:
            out["progressive"] += 1
            return
        for spec, render_pass, _ in self.targets:
            flat = np.empty(len(render_pass.rect) * len(spec.channels), np.float32)
            render_pass.rect.foreach_get(flat)
            out[spec.name] = flat.reshape(film.height, film.width, len(spec.channels))

    monkeypatch.setattr(result_module.ResultWriter, "write", spy)
    return out


def top_half_plane(scene, size=16, transparent=False):
    """Camera at z = HEIGHT looking down -Z (+Y up in the image); a diffuse plane z = 0 over
    y in [0, 20], i.e. the top half of the image; a uniform world."""
    mat = scenes_bpy.diffuse_material("grey", (0.5, 0.5, 0.5))
    scenes_bpy.quad("plane", (-20, 0, 0), (20, 0, 0), (20, 20, 0), (-20, 20, 0), mat)
    cam = scenes_bpy.camera(scene, eye=(0, 0, HEIGHT), target=(0, 0, 0), lens=30.0)
    cam.rotation_euler = (0.0, 0.0, 0.0)  # exactly down -Z with +Y up
    cam.data.clip_start = 0.1
    scenes_bpy.set_world(scene, WORLD)
    scene.render.engine = "EMBER"
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = transparent
    scene.ember.samples = 4
    scenes_bpy.box_filter(scene)  # the edge stays on a pixel boundary: exact rows on each side
    layer = scene.view_layers[0]
    layer.use_pass_z = layer.use_pass_normal = True
    return scene


def test_depth_normal_and_row_order(ember_engine, captured) -> None:
    top_half_plane(ember_engine)
    bpy.ops.render.render()
    depth, normal, rgba = captured["Depth"][..., 0], captured["Normal"], captured["Combined"]
    top, bottom = slice(8, 16), slice(0, 8)  # rect rows: row 0 is the bottom of the image
    np.testing.assert_allclose(depth[top], HEIGHT, rtol=1e-5)
    assert np.all(depth[bottom] == result_module.BACKGROUND_DEPTH)
    np.testing.assert_allclose(normal[top], np.broadcast_to([0, 0, 1], normal[top].shape))
    assert np.all(normal[bottom] == 0)
    # Escaped camera rays see the world with weight 1: exact, whatever the noise elsewhere.
    np.testing.assert_allclose(rgba[bottom][..., :3], np.broadcast_to(WORLD, (8, 16, 3)), 1e-6)
    assert np.all(rgba[..., 3] == 1.0)


def test_transparent_film_premultiplies_and_zeroes_the_background(ember_engine, captured) -> None:
    top_half_plane(ember_engine, transparent=True)
    bpy.ops.render.render()
    rgba = captured["Combined"]
    assert np.all(rgba[:8] == 0.0)  # escaped camera rays: no colour, alpha 0
    assert np.all(rgba[8:, :, 3] == 1.0) and rgba[8:, :, :3].min() > 0


def test_passes_are_declared_per_view_layer(ember_engine, captured) -> None:
    top_half_plane(ember_engine)
    ember_engine.view_layers[0].use_pass_normal = False
    bpy.ops.render.render()
    assert {"Combined", "Depth"} <= captured.keys() and "Normal" not in captured


def test_multilayer_exr_holds_every_view_layer_and_pass(ember_engine, tmp_path) -> None:
    scene = top_half_plane(ember_engine)
    scene.view_layers.new("Second")
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    scene.render.filepath = str(tmp_path / "layers")
    bpy.ops.render.render(write_still=True)
    channels = exr_channels(tmp_path / "layers.exr")
    first = scene.view_layers[0].name
    for name in ("Combined.R", "Combined.A", "Depth.Z", "Normal.X", "Normal.Z"):
        assert f"{first}.{name}" in channels, sorted(channels)
    assert "Second.Combined.R" in channels and "Second.Depth.Z" not in channels


def region_z(image: np.ndarray, film, rows: slice, cols: slice) -> np.ndarray:
    """z-scores of a region's mean colour: Blender's image against a kernel film of the same
    scene and sample count (independent seeds, so the difference has twice the variance)."""
    diff = image[rows, cols, :3].mean(axis=(0, 1)) - film.mean()[rows, cols].mean(axis=(0, 1))
    n = image[rows, cols].shape[0] * image[rows, cols].shape[1]
    return diff / (np.sqrt(2 * film.variance()[rows, cols].sum(axis=(0, 1))) / n)


def test_render_border_renders_its_region_of_the_frame(ember_engine, tmp_path) -> None:
    width, height, spp = 32, 24, 16
    scene = cornell_box.build(resolution=(width, height), samples=spp)
    scenes_bpy.box_filter(scene)  # compared pixel by pixel with box-filtered kernel renders
    r = scene.render
    r.use_border, r.use_crop_to_border = True, False
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.25, 0.75, 0.5, 1.0
    r.image_settings.file_format, r.filepath = "OPEN_EXR", str(tmp_path / "border")
    bpy.ops.render.render(write_still=True)
    image = load_pixels(tmp_path / "border.exr")
    assert image.shape == (height, width, 4)
    # Border region: columns 8-23, rows 12-23 from the bottom = rows 0-11 from the top.
    inside = np.zeros((height, width), bool)
    inside[0:12, 8:24] = True
    assert np.all(image[inside][:, 3] == 1.0) and np.all(image[~inside] == 0.0)
    film = render(scenes.cornell_box(resolution=(width, height)), RenderSettings(samples=spp))
    z = region_z(image, film, slice(0, 12), slice(8, 24))
    assert np.all(np.abs(z) < 4.5), z

    r.use_crop_to_border = True
    bpy.ops.render.render(write_still=True)
    assert load_pixels(tmp_path / "border.exr").shape == (12, 16, 4)


def test_resolution_percentage(ember_engine, tmp_path) -> None:
    spp = 16
    scene = cornell_box.build(resolution=(40, 24), samples=spp)
    scenes_bpy.box_filter(scene)  # compared pixel by pixel with box-filtered kernel renders
    scene.render.resolution_percentage = 50
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = str(tmp_path / "half")
    bpy.ops.render.render(write_still=True)
    image = load_pixels(tmp_path / "half.exr")
    assert image.shape == (12, 20, 4)
    film = render(scenes.cornell_box(resolution=(20, 12)), RenderSettings(samples=spp))
    z = region_z(image, film, slice(None), slice(None))
    assert np.all(np.abs(z) < 4.5), z


@pytest.mark.parametrize("transparent", [False, True])
def test_holdout_and_transparency_reach_the_alpha(ember_engine, captured, transparent) -> None:
    """The plane as a holdout: where it covers, colour 0 and alpha 0 whatever the film (as
    Cycles, measured with bpy 5.3); the plane as a white Transparent BSDF: the world shows
    through exactly, and a transparent film makes it alpha 0 and no colour."""
    top_half_plane(ember_engine, transparent=transparent)
    plane = bpy.data.objects["plane"]
    plane.data.materials[0] = scenes_bpy.node_material("hold", "ShaderNodeHoldout")
    bpy.ops.render.render()
    rgba = captured["Combined"]
    assert np.all(rgba[8:] == 0.0)  # the holdout's half
    np.testing.assert_allclose(rgba[:8, :, 3], 0.0 if transparent else 1.0)
    plane.data.materials[0] = scenes_bpy.node_material(
        "clear", "ShaderNodeBsdfTransparent", Color=(1, 1, 1, 1)
    )
    bpy.ops.render.render()
    rgba = captured["Combined"]
    expect = (0, 0, 0) if transparent else WORLD
    np.testing.assert_allclose(rgba[..., :3], np.broadcast_to(expect, (16, 16, 3)), atol=1e-6)
    np.testing.assert_allclose(rgba[..., 3], 0.0 if transparent else 1.0)
