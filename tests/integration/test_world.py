"""World export (engine/export/world.py, world_bake.py): which route each world takes, what the
kernel receives, and how the map of a world graph is made, cached, cancelled and failed.

Radiometry against Cycles is in test_cycles_parity.py (an HDRI with a sun, a Sky Texture)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402

from ember.engine.export import export_scene, world_bake  # noqa: E402
from ember.engine.export.report import ExportWarnings  # noqa: E402
from ember.engine.export.world import export_world  # noqa: E402
from ember.kernel.textures import linear_to_srgb  # noqa: E402

SMALL_MAP = 64  # map width for bakes in these tests: what they check does not need detail


def stage(scene):
    sb.open_stage(scene, (8, 8))


def test_constant_graph_is_one_radiance(ember_engine):
    stage(ember_engine)
    world = sb.set_world(ember_engine, (0.2, 0.4, 0.6), 2.0)
    nodes, links = world.node_tree.nodes, world.node_tree.links
    mix = nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = 0.25
    other = nodes.new("ShaderNodeBackground")
    other.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    other.inputs["Strength"].default_value = 1.0
    links.new(nodes["Background"].outputs[0], mix.inputs[1])
    links.new(other.outputs[0], mix.inputs[2])
    links.new(mix.outputs[0], nodes["World Output"].inputs["Surface"])
    result = export_scene(sb.depsgraph())
    expected = 0.75 * np.array([0.4, 0.8, 1.2]) + 0.25
    np.testing.assert_allclose(result.scene.world_radiance, expected, rtol=1e-6)
    assert result.scene.environment is None and result.warnings == []


def test_environment_texture_is_used_as_the_image(ember_engine):
    stage(ember_engine)
    rgb = np.random.default_rng(1).random((16, 32, 3)).astype(np.float32) * 5
    image = sb.float_image("hdri", rgb)
    world = sb.environment_world(ember_engine, image, strength=1.5, rotation_z=0.7)
    world.node_tree.nodes["Environment Texture"].interpolation = "Cubic"
    result = export_scene(sb.depsgraph())
    env = result.scene.environment
    assert result.warnings == [] and env is not None
    np.testing.assert_allclose(env.image, rgb, rtol=1e-6)
    assert env.dtype if False else env.image.dtype == np.float32
    assert (env.interpolation, env.projection, env.encoding) == (
        "cubic",
        "equirectangular",
        "linear",
    )
    np.testing.assert_allclose(env.strength, 1.5)
    c, s = math.cos(0.7), math.sin(0.7)
    np.testing.assert_allclose(
        env.texture_from_world, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-7
    )
    assert result.scene.world_radiance == (0.0, 0.0, 0.0)


def test_srgb_byte_image_stays_encoded(ember_engine, tmp_path):
    """An 8-bit sRGB image reaches the kernel encoded, to be decoded after interpolation, as
    Cycles does; a Non-Color one as it is."""
    stage(ember_engine)
    levels = np.arange(48, dtype=np.float32).reshape(4, 4, 3) / 47.0
    image = sb.byte_image_file("ldr", levels, tmp_path / "ldr.png")
    world = sb.environment_world(ember_engine, image)
    world.node_tree.nodes["Environment Texture"].projection = "MIRROR_BALL"
    env = export_scene(sb.depsgraph()).scene.environment
    assert env.encoding == "srgb" and env.projection == "mirror_ball"
    np.testing.assert_allclose(env.image, np.round(levels * 255) / 255, atol=1e-6)
    image.colorspace_settings.name = "Non-Color"
    env = export_scene(sb.depsgraph()).scene.environment
    assert env.encoding == "linear"


def test_float_image_in_srgb_is_reencoded(ember_engine):
    stage(ember_engine)
    rgb = np.array([[[0.01, 0.5, 3.0]]], np.float32).repeat(2, 0).repeat(4, 1)
    image = sb.float_image("srgb_float", rgb, colorspace="sRGB")
    sb.environment_world(ember_engine, image)
    env = export_scene(sb.depsgraph()).scene.environment
    px = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(px)
    linear = px.reshape(2, 4, 4)[..., :3]  # what Blender holds: decoded to scene linear
    assert env.encoding == "srgb"
    np.testing.assert_allclose(env.image, linear_to_srgb(linear), rtol=1e-5)


def test_missing_image_renders_magenta_with_a_warning(ember_engine, tmp_path):
    stage(ember_engine)
    image = bpy.data.images.new("gone", 4, 4, float_buffer=True)
    image.source = "FILE"
    image.filepath = str(tmp_path / "nowhere.exr")
    sb.environment_world(ember_engine, image, strength=2.0)
    result = export_scene(sb.depsgraph())
    assert result.scene.environment is None
    assert result.scene.world_radiance == (2.0, 0.0, 2.0)
    assert any("'gone'" in w and "magenta" in w for w in result.warnings), result.warnings


def sky_scene(scene, width: int = SMALL_MAP):
    stage(scene)
    world = sb.sky_world(scene)
    world.ember.map_resolution = width
    return world


def test_sky_texture_is_rendered_to_a_map(ember_engine):
    sky_scene(ember_engine)
    result = export_scene(sb.depsgraph())
    env = result.scene.environment
    assert env is not None and env.image.shape == (SMALL_MAP // 2, SMALL_MAP, 3)
    assert any(f"{SMALL_MAP}x{SMALL_MAP // 2} map by Cycles" in w for w in result.warnings)
    # The sun (elevation 35 degrees) is the map's brightest texel, in the upper half.
    row, col = np.unravel_index(env.image.sum(axis=2).argmax(), env.image.shape[:2])
    elevation = (row + 0.5) / env.image.shape[0] * 180.0 - 90.0
    assert abs(elevation - 35.0) < 180.0 / env.image.shape[0] * 1.5, elevation
    assert env.image[: env.image.shape[0] // 2].mean() < env.image[env.image.shape[0] // 2 :].mean()


def test_location_in_the_mapping_is_baked_not_dropped(ember_engine):
    stage(ember_engine)
    image = sb.float_image("hdri_loc", np.ones((8, 16, 3), np.float32))
    world = sb.environment_world(ember_engine, image)
    world.ember.map_resolution = SMALL_MAP
    world.node_tree.nodes["Mapping"].inputs["Location"].default_value = (0.0, 0.0, 0.5)
    result = export_scene(sb.depsgraph())
    assert result.scene.environment.image.shape == (SMALL_MAP // 2, SMALL_MAP, 3)
    assert any("map by Cycles" in w for w in result.warnings)


def test_an_unchanged_world_reuses_its_map(ember_engine, monkeypatch):
    world = sky_scene(ember_engine)
    first = export_world(ember_engine, ExportWarnings(), SMALL_MAP)

    def no_bake(*args, **kwargs):
        raise AssertionError("the map was rendered again")

    monkeypatch.setattr(world_bake, "_run", no_bake)
    again = export_world(ember_engine, ExportWarnings(), SMALL_MAP)
    np.testing.assert_array_equal(first.environment.image, again.environment.image)
    world.node_tree.nodes["Sky Texture"].sun_elevation = math.radians(20.0)
    with pytest.raises(AssertionError, match="rendered again"):
        export_world(ember_engine, ExportWarnings(), SMALL_MAP)


def test_a_failed_bake_is_one_warning_and_a_black_world(ember_engine, monkeypatch):
    sky_scene(ember_engine, width=SMALL_MAP + 2)  # a size no earlier test cached
    monkeypatch.setattr(world_bake, "_command", lambda args: ["false"])
    warnings = ExportWarnings()
    light = export_world(ember_engine, warnings, SMALL_MAP + 2)
    assert light.environment is None and light.radiance == (0.0, 0.0, 0.0)
    assert len(warnings) == 1 and "could not be rendered to a map" in warnings.lines()[0]


def test_a_cancel_stops_the_bake_at_once(ember_engine):
    sky_scene(ember_engine, width=SMALL_MAP + 4)
    t0 = time.perf_counter()
    light = export_world(ember_engine, ExportWarnings(), SMALL_MAP + 4, should_stop=lambda: True)
    assert light.environment is None
    assert time.perf_counter() - t0 < 2.0


def test_a_cached_image_is_not_decoded_again(ember_engine, tmp_path):
    """Re-exports (the viewport's) find the image in the cache without Blender decoding the
    file again: the key reads nothing that loads it."""
    from ember.engine.export import images

    stage(ember_engine)
    image = sb.byte_image_file("cached", np.full((4, 8, 3), 0.5), tmp_path / "cached.png")
    sb.environment_world(ember_engine, image)
    images._cache.clear()
    first = export_scene(sb.depsgraph()).scene.environment
    assert not image.has_data  # read, then freed from Blender's memory
    again = export_scene(sb.depsgraph()).scene.environment
    assert not image.has_data
    assert again.image is first.image
