"""The Rendered viewport without a window: its scheduling, its incremental export, its drawing.

ViewportSession (engine/viewport_session.py) runs on kernel scenes alone: coarse to fine, the
final image equal to a direct kernel render of the same view, restarts that reuse the prepared
scene, no thread left after close(). ViewportExporter is driven from a depsgraph_update_post
handler, where `depsgraph.updates` are valid as in view_update, and counts the meshes it reads
from Blender. view_update / view_draw run with stand-ins for the engine and the region (a
RenderEngine cannot be instantiated from Python). The gpu drawing runs in a subprocess with an
offscreen context (`gpu.init()`), skipped where the machine offers none; colour management
(bind_display_space_shader) needs a real engine and is only checked by hand.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
import threading
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402
from mathutils import Matrix  # noqa: E402

from ember.benchmarks.viewport import StandInEngine, region_context  # noqa: E402
from ember.engine import viewport, viewport_draw  # noqa: E402
from ember.engine.export import export_scene  # noqa: E402
from ember.engine.result import PassContext, fill_combined  # noqa: E402
from ember.engine.viewport_session import ViewportSession, resolution_levels  # noqa: E402
from ember.examples import cornell_box  # noqa: E402
from ember.kernel import RenderSettings, render, scenes  # noqa: E402

ENGINE_DIR = Path(__file__).resolve().parents[2] / "engine"
WAIT = 120.0  # seconds: only a hang reaches it


# ---- the session (kernel scenes only) -----------------------------------------------------------
def test_the_background_thread_code_imports_nothing_from_blender() -> None:
    """The worker may never touch bpy: its module, and the modules it imports from engine/,
    import only the kernel, numpy and the standard library."""
    allowed_engine = {"result", "throttle"}
    for name in ("viewport_session", *allowed_engine):
        tree = ast.parse((ENGINE_DIR / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                roots = {alias.name.split(".")[0] for alias in node.names}
                assert roots <= {"math", "threading", "time", "traceback", "numpy"}, roots
            elif isinstance(node, ast.ImportFrom):
                module = node.module or ""
                if node.level == 0:
                    assert module in ("__future__", "dataclasses", "collections.abc"), module
                elif node.level == 1:
                    assert module in allowed_engine | {"viewport_session"}, module
                else:
                    assert module.startswith("kernel"), module


def test_resolution_levels_start_coarse_and_halve() -> None:
    assert resolution_levels(1280, 720) == [16, 8, 4, 2, 1]  # 80x45 first
    assert resolution_levels(1280, 720, pixel_size=2) == [16, 8, 4, 2]
    assert resolution_levels(64, 48, coarse_pixels=64) == [8, 4, 2, 1]
    assert resolution_levels(8, 8) == [1]


@pytest.fixture
def box():
    return scenes.cornell_box(resolution=(64, 48))


def viewport_settings(**kw) -> RenderSettings:
    return RenderSettings(**{"samples": 3, "max_bounces": 3, "seed": 4, "threads": 2, **kw})


def kernel_image(scene, settings, transparent=False) -> np.ndarray:
    """What the viewport must show at full resolution: the film of a direct kernel render,
    as RGBA with row 0 at the bottom."""
    film = render(scene, settings)
    out = np.empty((film.height, film.width, 4), np.float32)
    fill_combined(film, PassContext(scene, transparent), out[::-1])
    return out


@pytest.fixture
def session():
    s = ViewportSession(coarse_pixels=64)
    yield s
    s.close()


def test_refinement_goes_coarse_to_fine_and_ends_at_the_kernel_image(session, box) -> None:
    settings = viewport_settings()
    session.update(scene=box, settings=settings, camera=box.camera)
    assert session.wait_until_idle(WAIT)
    image = session.latest()
    assert image.final and image.divider == 1 and image.samples_per_pixel == 3
    assert image.pixels.shape == (48, 64, 4) and np.isfinite(image.pixels).all()
    # One sample at each coarse level, from 8x6 pixels, then the samples at full size.
    dividers = [d for _, d, _ in session.published]
    assert dividers[:3] == [8, 4, 2] and set(dividers[3:]) == {1}, session.published
    assert np.array_equal(image.pixels, kernel_image(box, settings))
    assert session.stats["prepares"] == 1 and not session.busy


def test_view_moves_restart_without_preparing_again(session, box) -> None:
    settings = viewport_settings()
    session.update(scene=box, settings=settings, camera=box.camera)
    assert session.wait_until_idle(WAIT)
    moved = np.array(box.camera.world_from_camera)
    moved[:3, 3] += [0.4, 0.0, 0.1]
    camera = replace(box.camera, world_from_camera=moved)
    assert session.update(camera=camera)
    assert not session.update(camera=replace(camera))  # an equal camera is no change
    assert session.wait_until_idle(WAIT)
    assert session.stats["prepares"] == 1  # the BVHs were reused
    expected = kernel_image(replace(box, camera=camera), settings)
    assert np.array_equal(session.latest().pixels, expected)
    # More samples only: the same preparation; other bounces or new geometry: a new one.
    session.update(settings=replace(settings, samples=4))
    assert session.wait_until_idle(WAIT) and session.stats["prepares"] == 1
    session.update(settings=replace(settings, max_bounces=1))
    assert session.wait_until_idle(WAIT) and session.stats["prepares"] == 2
    session.update(scene=scenes.cornell_box("small", resolution=(64, 48)))
    assert session.wait_until_idle(WAIT) and session.stats["prepares"] == 3


def test_a_view_change_mid_render_restarts_and_close_leaves_no_thread(box) -> None:
    before = set(threading.enumerate())
    session = ViewportSession(coarse_pixels=64)
    session.update(scene=box, settings=viewport_settings(samples=1 << 20), camera=box.camera)
    first = session.wait_for_image(0, WAIT)
    assert first is not None and first.divider == 8
    full = None
    while full is None or full.divider != 1:  # refining at full size, hours from done
        full = session.wait_for_image(full.version if full else first.version, WAIT)
        assert full is not None
    moved = np.array(box.camera.world_from_camera)
    moved[:3, 3] += [0.0, 0.3, 0.0]
    session.update(camera=replace(box.camera, world_from_camera=moved))
    restarted = session.wait_for_image(full.version, WAIT)
    # The next image is the new view's coarse one, not more samples of the old view.
    assert restarted is not None and restarted.divider == 8 and session.busy
    session.close()
    assert not session.busy
    assert set(threading.enumerate()) == before  # the worker and every kernel thread ended


def test_a_failure_in_the_worker_is_kept_for_the_main_thread(session, box, monkeypatch) -> None:
    """The worker cannot report to Blender: it keeps the error for view_draw and lives on."""
    from ember.engine import viewport_session

    def broken(*args, **kwargs):
        raise RuntimeError("simulated kernel bug")

    monkeypatch.setattr(viewport_session, "PreparedScene", broken)
    session.update(scene=box, settings=viewport_settings(), camera=box.camera)
    assert session.wait_until_idle(WAIT)
    assert session.error == "RuntimeError: simulated kernel bug" and session.latest() is None
    monkeypatch.undo()
    session.update(settings=viewport_settings(seed=5))
    assert session.wait_until_idle(WAIT) and session.error is None and session.latest().final


# ---- incremental export -------------------------------------------------------------------------
class Recorder:
    """Calls ViewportExporter.update from depsgraph_update_post, where updates are valid."""

    def __init__(self, exporter) -> None:
        self.exporter, self.results = exporter, []

    def __call__(self, scene, depsgraph) -> None:
        self.results.append(self.exporter.update(depsgraph))

    def step(self, change):
        """Make a change, let the depsgraph evaluate it, return the export (None: none)."""
        self.results.clear()
        change()
        bpy.context.view_layer.update()
        assert len(self.results) <= 1
        return self.results[0] if self.results else None


def sorted_triangles(scene) -> np.ndarray:
    """World-space corners and albedo of every triangle, in a canonical order (the order of
    objects and materials in an export may differ)."""
    mesh = scene.mesh
    corners = mesh.vertices[mesh.triangles].reshape(-1, 9)
    rows = np.column_stack([corners, scene.materials.albedo[mesh.material_ids]])
    return rows[np.lexsort(rows.T[::-1])]


def assert_same_as_a_full_export(result) -> None:
    full = export_scene(bpy.context.evaluated_depsgraph_get(), view_camera=result.scene.camera)
    assert np.allclose(sorted_triangles(result.scene), sorted_triangles(full.scene))
    assert result.scene.world_radiance == full.scene.world_radiance
    assert np.array_equal(result.scene.area_lights.triangles, full.scene.area_lights.triangles)


@pytest.fixture
def staged(scene):
    """Three meshes, a light, a camera; an exporter fed by the depsgraph handler."""
    red = sb.diffuse_material("red", (0.8, 0.1, 0.1))
    objects = {}
    for i, name in enumerate(("a", "b", "c")):
        objects[name] = sb.mesh_object(
            name,
            [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)],
            [(0, 1, 2, 3)],
            material=red if name == "c" else None,
        )
        objects[name].location = (2 * i, 0, 0)
    sb.light(scene, "AREA", "Lamp", 100.0, (0.0, 0.0, 3.0), size=1.0)
    camera = sb.camera(scene)
    exporter = viewport.ViewportExporter()
    recorder = Recorder(exporter)
    first = exporter.update(bpy.context.evaluated_depsgraph_get())
    assert exporter.mesh_reads == 3 and first.stats["triangles"] == 6
    bpy.app.handlers.depsgraph_update_post.append(recorder)
    yield SimpleNamespace(
        objects=objects, camera=camera, red=red, recorder=recorder, exporter=exporter
    )
    bpy.app.handlers.depsgraph_update_post.remove(recorder)


def test_camera_moves_export_nothing(staged) -> None:
    result = staged.recorder.step(lambda: setattr(staged.camera, "location", (0.5, -6.0, 2.0)))
    assert result is None and staged.exporter.mesh_reads == 3
    result = staged.recorder.step(lambda: setattr(staged.camera.data, "lens", 30.0))
    assert result is None and staged.exporter.mesh_reads == 3


def test_moving_an_object_re_places_it_without_reading_meshes(staged) -> None:
    result = staged.recorder.step(lambda: setattr(staged.objects["b"], "location", (2, 5, 1)))
    assert result is not None and staged.exporter.mesh_reads == 3
    assert_same_as_a_full_export(result)


def test_an_edit_reads_only_the_changed_object(staged) -> None:
    mesh = staged.objects["a"].data

    def edit() -> None:
        mesh.vertices[2].co = (1.0, 1.0, 0.7)
        mesh.update()

    result = staged.recorder.step(edit)
    assert result is not None and staged.exporter.mesh_reads == 4  # 'a' alone
    assert_same_as_a_full_export(result)
    # A material edit re-evaluates the material and reads its user again (Blender reports the
    # objects using it as changed geometry); the other objects stay cached.
    bsdf = staged.red.node_tree.nodes["Diffuse BSDF"]
    result = staged.recorder.step(
        lambda: setattr(bsdf.inputs["Color"], "default_value", (0.1, 0.8, 0.1, 1.0))
    )
    assert result is not None and staged.exporter.mesh_reads == 5
    assert_same_as_a_full_export(result)
    green = result.scene.materials.names.index("red")
    assert np.allclose(result.scene.materials.albedo[green], (0.1, 0.8, 0.1))


def test_the_viewport_shows_what_the_viewport_shows(staged) -> None:
    """Objects disabled for renders (the camera icon) still show in the Rendered viewport, as
    in Cycles' and EEVEE's; a final render leaves them out."""
    result = staged.recorder.step(lambda: setattr(staged.objects["b"], "hide_render", True))
    assert result is not None and result.stats["triangles"] == 6
    final = export_scene(bpy.context.evaluated_depsgraph_get())
    assert final.stats["triangles"] == 4
    result = staged.recorder.step(lambda: setattr(staged.objects["b"], "hide_viewport", True))
    assert result is not None and result.stats["triangles"] == 4
    assert staged.exporter.mesh_reads == 3


def test_added_and_deleted_objects(staged) -> None:
    added = staged.recorder.step(
        lambda: sb.mesh_object("d", [(0, 0, 2), (1, 0, 2), (0, 1, 2)], [(0, 1, 2)])
    )
    assert added is not None and staged.exporter.mesh_reads == 4
    assert added.stats["triangles"] == 7
    removed = staged.recorder.step(lambda: bpy.data.objects.remove(staged.objects["a"]))
    assert removed is not None and staged.exporter.mesh_reads == 4
    assert removed.stats["triangles"] == 5
    assert_same_as_a_full_export(removed)


# ---- view_update / view_draw with stand-ins (benchmarks/viewport.py's) ---------------------------
def test_view_update_and_draw_follow_the_view_without_exporting(ember_engine, monkeypatch):
    """view_draw restarts the session on a view move and draws its images, exporting nothing;
    it asks for redraws while the session refines and stops asking once it is done."""
    drawn = []
    monkeypatch.setattr(
        viewport_draw, "draw", lambda engine, drawer, image, *rest: drawn.append(image)
    )
    cornell_box.build(resolution=32, samples=2)
    scene = bpy.context.scene
    scene.ember.viewport_samples = 2
    scene.render.threads_mode, scene.render.threads = "FIXED", 2
    engine = StandInEngine()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    context = region_context(scene.camera, 40, 30)
    try:
        viewport.view_update(engine, context, depsgraph)
        state = engine.ember_viewport
        assert state.exporter.exports == 1
        viewport.view_draw(engine, context, depsgraph)
        assert state.session.wait_until_idle(WAIT)
        viewport.view_draw(engine, context, depsgraph)
        assert drawn and drawn[-1].final and drawn[-1].pixels.shape == (30, 40, 4)
        assert engine.status == "Ember | Sample 2/2"
        redraws = engine.redraws
        viewport.view_draw(engine, context, depsgraph)  # done: no more redraw requests
        assert engine.redraws == redraws and redraws >= 1
        reads = state.exporter.mesh_reads
        scene.camera.matrix_world = Matrix.Translation((0.2, 0, 0)) @ scene.camera.matrix_world
        moved = region_context(scene.camera, 40, 30)
        viewport.view_draw(engine, moved, depsgraph)  # a view move: a restart, no export
        assert state.session.busy and engine.redraws == redraws + 1
        assert state.exporter.exports == 1 and state.exporter.mesh_reads == reads
        assert state.session.wait_until_idle(WAIT) and state.session.stats["prepares"] == 1
        assert not [r for r in engine.reports if r[0] == "ERROR"], engine.reports
    finally:
        viewport.free(engine)
    assert engine.ember_viewport is None


# ---- drawing with the gpu module ------------------------------------------------------------
DRAW_SCRIPT = textwrap.dedent(
    """
    import sys
    import bpy, gpu, numpy as np
    try:
        gpu.init()
    except SystemError as exc:
        print("NO-GPU", exc)
        sys.exit(0)
    from mathutils import Matrix
    from ember.engine.viewport_draw import ImageDrawer
    from ember.engine.viewport_session import ViewImage

    rng = np.random.default_rng(1)
    pixels = rng.random((4, 8, 4)).astype(np.float32)  # row 0 = bottom, GPU order
    pixels[..., 3] = 1.0
    image = ViewImage(pixels, 1, 8, 1.0, True)
    drawer = ImageDrawer()

    def draw_at(width, height):
        off = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
        with off.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=(0.0, 0.0, 0.0, 0.0))
            with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
                # The region's pixel space, as view_draw gets it: (0, 0) at the bottom left.
                gpu.matrix.load_matrix(Matrix.Identity(4))
                gpu.matrix.load_projection_matrix(Matrix.Identity(4))
                gpu.matrix.translate((-1.0, -1.0))
                gpu.matrix.scale((2.0 / width, 2.0 / height))
                drawer.draw(image, width, height)
            out = np.array(fb.read_color(0, 0, width, height, 4, 0, "FLOAT").to_list())
        off.free()
        return out.astype(np.float32)

    same = draw_at(8, 4)
    print("SAME-SIZE-MAX-ERROR", float(np.abs(same - pixels).max()))
    big = draw_at(64, 32)
    corners = [(0, 0), (0, 63), (31, 0), (31, 63)]
    texels = [(0, 0), (0, 7), (3, 0), (3, 7)]
    err = max(float(np.abs(big[c] - pixels[t]).max()) for c, t in zip(corners, texels))
    print("STRETCHED-CORNER-MAX-ERROR", err, "COVERED", bool((big[..., 3] > 0.99).all()))
    print("UPLOADS", drawer.version)
    """
)


def test_the_image_is_drawn_over_the_region_through_a_gpu_texture() -> None:
    out = subprocess.run(
        [sys.executable, "-c", DRAW_SCRIPT], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stdout + out.stderr
    if "NO-GPU" in out.stdout:
        pytest.skip("no offscreen GPU context here: " + out.stdout.strip())
    values = dict(
        line.split(" ", 1) for line in out.stdout.splitlines() if line.split(" ")[0].isupper()
    )
    assert float(values["SAME-SIZE-MAX-ERROR"]) < 1e-6, out.stdout
    stretched, covered = values["STRETCHED-CORNER-MAX-ERROR"].split(" COVERED ")
    assert float(stretched) < 1e-6 and covered == "True", out.stdout
