"""Extreme and broken input that comes from Blender (issue 5), through engine/export and the
RenderEngine: every case renders (what can be rendered) or stops with one clear message; a
broken object never stops the render of the rest, and Ember says how much it dropped.

Oracles: exact counts (triangles skipped = loop triangles touching a NaN/Inf vertex), exact
black (no light, zero or negative power, a camera inside a closed box), the exported arrays
(mirrored objects keep geometric and shading normals on one side; mirrored area lights still
face their local -Z, as Cycles), mirror symmetry of the rendered image (z-test of the
difference), and the film being finite and fully sampled at 1x1 and at 8K with 1 sample
(in tiles).
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402

from ember.engine import final  # noqa: E402
from ember.engine import result as result_module  # noqa: E402
from ember.engine.export import NoCameraError, export_scene  # noqa: E402
from ember.kernel import RenderSettings, render  # noqa: E402

WHITE = (0.8, 0.8, 0.8)


@pytest.fixture
def films(monkeypatch) -> list:
    """Every final film Ember writes to Blender, with the Combined pixels Blender then holds."""
    out: list = []
    write = result_module.ResultWriter.write

    def spy(self, film, progressive_only=False):
        write(self, film, progressive_only)
        if not progressive_only:
            combined = None
            for spec, render_pass, _ in self.targets:
                if spec.name == "Combined":
                    combined = np.empty(len(render_pass.rect) * 4, np.float32)
                    render_pass.rect.foreach_get(combined)
            out.append((film, combined))

    monkeypatch.setattr(result_module.ResultWriter, "write", spy)
    return out


def assert_finite(film) -> None:
    for name, accumulator in film.accumulators().items():
        assert np.isfinite(accumulator).all(), name


def stage(scene, size: int = 8, samples: int = 4):
    """A floor, an area light and a camera looking down; Ember, `size` px, `samples` spp."""
    sb.quad(
        "floor", (-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0), sb.diffuse_material("w", WHITE)
    )
    sb.camera(scene, eye=(0.0, -3.0, 3.0), target=(0.0, 0.0, 0.3), lens=30.0)
    sb.black_world(scene)
    scene.render.engine = "EMBER"
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.ember.samples = samples
    scene.ember.max_bounces = 2
    return scene


def grid_object(name: str, n: int = 4, smooth: bool = False, z: float = 0.5):
    """An n x n grid of quads (2 n^2 triangles) at height z."""
    verts = [(x / n - 0.5, y / n - 0.5, z) for y in range(n + 1) for x in range(n + 1)]
    faces = [
        (y * (n + 1) + x, y * (n + 1) + x + 1, (y + 1) * (n + 1) + x + 1, (y + 1) * (n + 1) + x)
        for y in range(n)
        for x in range(n)
    ]
    obj = sb.mesh_object(name, verts, faces, sb.diffuse_material(name, WHITE))
    if smooth:
        for poly in obj.data.polygons:
            poly.use_smooth = True
    return obj


def break_vertices(obj, indices, value: float) -> int:
    """Set coordinates of vertices `indices` to `value` (what a broken importer leaves behind);
    returns the number of loop triangles that touch one of them."""
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[list(indices), 2] = value
    mesh.vertices.foreach_set("co", co.ravel())
    mesh.update()
    tris = np.array([list(t.vertices) for t in mesh.loop_triangles])
    return int(np.isin(tris, list(indices)).any(axis=1).sum())


# ---- NaN and Inf coordinates from a broken import --------------------------------------------


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_broken_object_is_skipped_with_a_count(ember_engine, films, capfd, value, smooth):
    scene = stage(ember_engine)
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    grid_object("good", z=0.2)
    broken = grid_object("broken", smooth=smooth, z=0.6)
    broken.location.x = 1.0
    bad = break_vertices(broken, [0, 7, 12], value)
    assert 0 < bad < 32
    res = export_scene(sb.depsgraph())
    lines = [w for w in res.warnings if "broken" in w]
    assert any(f"skipped {bad} of 32 triangles with NaN, Inf" in w for w in lines), res.warnings
    assert not any("'good'" in w for w in res.warnings)
    # floor 2 + good 32 + broken's intact triangles
    assert res.scene.mesh.triangles.shape[0] == 2 + 32 + (32 - bad)
    assert np.isfinite(res.scene.mesh.vertices).all()
    if res.scene.mesh.corner_normals is not None:
        assert np.isfinite(res.scene.mesh.corner_normals).all()
    # Through F12: no error, the warning shown once, a finite image of the rest.
    capfd.readouterr()
    bpy.ops.render.render()
    printed = capfd.readouterr().out
    assert f"skipped {bad} of 32 triangles" in printed
    film, combined = films[-1]
    assert_finite(film) and np.isfinite(combined).all()
    assert film.mean().max() > 0


def test_object_with_only_nan_vertices_renders_the_rest(ember_engine, films) -> None:
    scene = stage(ember_engine)
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    broken = grid_object("broken", n=2)
    break_vertices(broken, range(9), np.nan)
    res = export_scene(sb.depsgraph())
    assert any("'broken': skipped 8 of 8 triangles" in w for w in res.warnings), res.warnings
    assert res.scene.mesh.triangles.shape[0] == 2  # the floor
    bpy.ops.render.render()
    assert_finite(films[-1][0])


def test_nan_object_transform_is_skipped_with_a_warning(ember_engine, films) -> None:
    scene = stage(ember_engine)
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    obj = grid_object("drifting", n=2)
    obj.location.x = float("nan")
    res = export_scene(sb.depsgraph())
    assert any("'drifting': transform has NaN or Inf values" in w for w in res.warnings)
    assert res.scene.mesh.triangles.shape[0] == 2
    bpy.ops.render.render()
    assert_finite(films[-1][0])


# ---- empty meshes, no camera, no light -------------------------------------------------------


def test_empty_meshes_export_and_render(ember_engine, films) -> None:
    scene = stage(ember_engine)
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    sb.mesh_object("no_vertices", [], [])
    sb.mesh_object("loose_points", [(0, 0, 1), (1, 0, 1), (0, 1, 1)], [])
    res = export_scene(sb.depsgraph())
    assert res.scene.mesh.triangles.shape[0] == 2 and res.warnings == []
    bpy.ops.render.render()
    film = films[-1][0]
    assert_finite(film) and film.mean().max() > 0


def test_no_camera_is_a_clear_error(ember_engine) -> None:
    stage(ember_engine)
    ember_engine.camera = None
    with pytest.raises(NoCameraError, match="has no camera"):
        export_scene(sb.depsgraph())
    with pytest.raises(RuntimeError, match="(?i)camera"):
        bpy.ops.render.render()


@pytest.mark.parametrize("case", ["no-lights", "zero-power", "black-world"])
def test_unlit_scenes_render_black(ember_engine, films, case: str) -> None:
    scene = stage(ember_engine)
    if case == "zero-power":
        sb.light(scene, "AREA", "Lamp", 0.0, (0.0, 0.0, 2.0), size=1.0)
        sb.light(scene, "POINT", "Bulb", 0.0, (0.5, 0.0, 1.0), shadow_soft_size=0.0)
        sb.light(scene, "SUN", "Sun", 0.0, (0.0, 0.0, 5.0))
    elif case == "black-world":
        sb.set_world(scene, (1.0, 1.0, 1.0), 0.0)
    res = export_scene(sb.depsgraph())
    assert any("renders black" in w for w in res.warnings), res.warnings
    bpy.ops.render.render()
    film, combined = films[-1]
    assert_finite(film)
    assert (film.mean() == 0).all() and (combined.reshape(-1, 4)[:, :3] == 0).all()


@pytest.mark.parametrize("kind", ["AREA", "POINT", "SPOT", "SUN"])
def test_negative_light_power_is_treated_as_zero_with_a_warning(ember_engine, films, kind):
    """Cycles subtracts light for negative energy (engine/export/lights.py, measured); the
    kernel cannot, so Ember says so and renders the light as off."""
    scene = stage(ember_engine)
    sb.light(scene, kind, "Minus", -10.0, (0.0, 0.0, 2.0))
    res = export_scene(sb.depsgraph())
    assert any(
        "Light 'Minus': negative power (-10 W) is not supported, treated as 0" in w
        for w in res.warnings
    ), res.warnings
    bpy.ops.render.render()
    film = films[-1][0]
    assert_finite(film) and (film.mean() == 0).all()


# ---- negative object scale -------------------------------------------------------------------


def wedge(name: str, x: float, mirrored: bool):
    """An asymmetric smooth-shaded wedge centred at (x, 0): its slope rises towards +x (towards
    -x when mirrored by scale (-1, 1, 1))."""
    verts = [(-0.4, -0.4, 0), (0.4, -0.4, 0), (0.4, 0.4, 0), (-0.4, 0.4, 0), (0.4, -0.4, 0.7),
             (0.4, 0.4, 0.7)]  # fmt: skip
    faces = [(0, 3, 2, 1), (0, 1, 4), (3, 5, 2), (1, 2, 5, 4), (0, 4, 5, 3)]
    obj = sb.mesh_object(name, verts, faces, sb.diffuse_material(name, (0.7, 0.5, 0.3)))
    for poly in obj.data.polygons:
        poly.use_smooth = True
    obj.location = (x, 0.0, 0.0)
    if mirrored:
        obj.scale = (-1.0, 1.0, 1.0)
    return obj


def mirror_scene(scene, mirrored: bool):
    stage(scene, size=16)
    wedge("wedge", -0.8 if mirrored else 0.8, mirrored)
    lamp = sb.light(scene, "AREA", "Lamp", 80.0, (0.0, 0.0, 2.5), size=1.5)
    if mirrored:
        lamp.scale = (-1.0, 1.0, 1.0)  # a mirrored light still emits along its local -Z
    return export_scene(sb.depsgraph())


def test_mirrored_object_keeps_normals_consistent(ember_engine) -> None:
    res = mirror_scene(ember_engine, mirrored=True)
    mesh = res.scene.mesh
    c = mesh.vertices[mesh.triangles]
    ng = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    wedge_tris = mesh.corner_normals is not None
    assert wedge_tris
    # Geometric and shading normals on one side for every triangle (the exporter reversed the
    # winding of the det < 0 instance, as Cycles' transform_negative_scale).
    mean_ns = mesh.corner_normals.mean(axis=1)
    assert ((ng * mean_ns).sum(axis=1) > 0).all()
    lights = res.scene.area_lights.triangles
    ln = np.cross(lights[:, 1] - lights[:, 0], lights[:, 2] - lights[:, 0])
    assert (ln[:, 2] < 0).all()  # still facing down


def test_mirrored_object_renders_the_mirror_image(ember_engine) -> None:
    st = RenderSettings(samples=64, max_bounces=2, seed=3)
    film_a = render(mirror_scene(ember_engine, mirrored=False).scene, st)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    film_b = render(mirror_scene(bpy.context.scene, mirrored=True).scene, st)
    ma, va = film_a.mean(), film_a.variance()
    mb, vb = film_b.mean()[:, ::-1], film_b.variance()[:, ::-1]
    z = np.abs(ma - mb) / np.sqrt(va + vb + 1e-300)
    assert (z <= 5).mean() >= 0.99, float(z.max())
    assert ma.max() > 0.02


# ---- resolution ------------------------------------------------------------------------------


def test_one_by_one_pixel_through_the_engine(ember_engine, films) -> None:
    """Blender's resolution is at least 4 px a side: 4 x 25% renders 1 x 1."""
    scene = stage(ember_engine, size=4, samples=16)
    scene.render.resolution_percentage = 25
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    bpy.ops.render.render()
    film, combined = films[-1]
    assert film.mean().shape == (1, 1, 3) and combined.shape == (4,)
    assert_finite(film) and np.isfinite(combined).all() and combined[:3].max() > 0
    assert final.last_stats["samples_per_pixel"] == 16


@pytest.mark.slow
def test_8k_with_one_sample_through_the_engine(ember_engine, films) -> None:
    """7680 x 4320 with 1 sample, in 4 x 3 tiles of 2048 px: every pixel sampled once, the
    result finite (benchmarks/memory.py measures its memory: docs/memory/README.md)."""
    scene = stage(ember_engine, samples=1)
    scene.render.resolution_x, scene.render.resolution_y = 7680, 4320
    scene.ember.max_bounces = 1
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    bpy.ops.render.render()
    assert len(films) == 12 and sum(film.count.size for film, _ in films) == 7680 * 4320
    for film, combined in films:
        assert (film.count == 1).all() and combined.size == film.count.size * 4
        assert_finite(film) and np.isfinite(combined).all()
    assert final.last_stats["samples_per_pixel"] == 1 and final.last_stats["tiles"] == 12


# ---- camera inside an object -----------------------------------------------------------------


def test_camera_inside_a_closed_object_renders_black(ember_engine, films) -> None:
    scene = stage(ember_engine)
    sb.box("shell", (-0.5, -3.5, 2.5), (0.5, -2.5, 3.5), sb.diffuse_material("shell", WHITE))
    sb.light(scene, "AREA", "Lamp", 50.0, (0.0, 0.0, 2.0), size=1.0)
    sb.light(scene, "SUN", "Sun", 3.0, (0.0, 0.0, 5.0))
    sb.set_world(scene, (1.0, 1.0, 1.0), 1.0)
    scene.render.film_transparent = True  # the film keeps alpha: every camera ray hits
    bpy.ops.render.render()
    film, combined = films[-1]
    assert_finite(film)
    assert (film.alpha() == 1).all() and (film.mean() == 0).all()
    assert (combined.reshape(-1, 4) == [0, 0, 0, 1]).all()
