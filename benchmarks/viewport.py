"""The Rendered viewport's latency: time to the first coarse image for a 100k-triangle scene
in a 1280x720 region, after opening the view, after a view move, after edits.

Runs the viewport's own code (engine/viewport.py's view_update and view_draw, the session's
worker) under the bpy module, with stand-ins for the engine and the region (the region shows
what the scene camera shows: its view and window matrices). Each time runs from the call that
starts the work to the moment the worker publishes the first image; drawing is timed apart
(texture upload and draw of a 1280x720 image) when an offscreen GPU context can be made.
No assertions: the figures are printed, for the README.

    ./ember python benchmarks/viewport.py [--width 1280 --height 720 --repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from types import SimpleNamespace

import bpy
import numpy as np
from mathutils import Matrix

import ember


class StandInEngine:
    """What engine/viewport.py uses of a RenderEngine (which Python cannot instantiate), with
    a record of the calls (tests/integration/test_viewport.py uses it too)."""

    def __init__(self) -> None:
        self.ember_viewport = None
        self.redraws = 0
        self.reports: list[tuple[str, str]] = []
        self.status = ""

    def tag_redraw(self) -> None:
        self.redraws += 1

    def update_stats(self, stats: str, info: str) -> None:
        self.status = info

    def warn_once(self, message: str) -> None:
        self.reports.append(("WARNING", message))

    def report(self, kind, message: str) -> None:
        self.reports.append((next(iter(kind)), message))


def build_scene() -> tuple[bpy.types.Object, bpy.types.Object]:
    """A ~100k-triangle UV sphere on a floor, an area light, a camera; Ember's settings."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "EMBER"
    bpy.ops.mesh.primitive_uv_sphere_add(segments=256, ring_count=198, radius=1.0)
    sphere = bpy.context.active_object
    sphere.location = (0.0, 0.0, 1.0)
    bpy.ops.mesh.primitive_plane_add(size=10.0)
    floor = bpy.context.active_object
    light = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "AREA"))
    light.data.energy, light.data.size = 500.0, 2.0
    light.location = (1.0, -1.0, 4.0)
    scene.collection.objects.link(light)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (0.0, -6.0, 2.0)
    camera.rotation_euler = (np.radians(80.0), 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.ember.viewport_samples = 1 << 16  # keep refining: every restart interrupts work
    return sphere, floor


def region_context(camera, width: int, height: int):
    """A stand-in for view_draw's context: a width x height region showing what `camera`
    shows (its view matrix and Object.calc_matrix_camera's projection)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    window = camera.calc_matrix_camera(depsgraph, x=width, y=height)
    return SimpleNamespace(
        preferences=bpy.context.preferences,
        region=SimpleNamespace(width=width, height=height),
        region_data=SimpleNamespace(
            view_matrix=camera.matrix_world.inverted(), window_matrix=window
        ),
    )


class Updates:
    """Calls view_update from depsgraph_update_post, where depsgraph.updates are valid."""

    def __init__(self, engine, context) -> None:
        self.engine, self.context = engine, context

    def __call__(self, scene, depsgraph) -> None:
        ember.engine.viewport.view_update(self.engine, self.context, depsgraph)


def first_image_after(session, start_work) -> tuple[float, object]:
    """Seconds from start_work() to the next published image, and that image."""
    latest = session.latest()
    version = latest.version if latest is not None else 0
    t0 = time.perf_counter()
    start_work()
    image = session.wait_for_image(version, timeout=120)
    return time.perf_counter() - t0, image


def wait_for_full_resolution(session) -> None:
    """Let the session reach its final resolution, so a restart interrupts real work."""
    image = session.latest()
    while image is None or image.divider != 1:
        image = session.wait_for_image(image.version if image else 0, timeout=120)


def draw_timing(width: int, height: int) -> str:
    """Texture upload and draw of one image, in an offscreen context if one can be made."""
    import gpu

    try:
        gpu.init()
    except SystemError as exc:
        return f"not measured (no GPU context: {exc})"
    from ember.engine.viewport_draw import ImageDrawer
    from ember.engine.viewport_session import ViewImage

    pixels = np.random.default_rng(0).random((height, width, 4)).astype(np.float32)
    drawer, times = ImageDrawer(), []
    offscreen = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    for version in range(1, 6):
        with offscreen.bind(), gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            gpu.matrix.load_projection_matrix(Matrix.Identity(4))
            gpu.matrix.translate((-1.0, -1.0))
            gpu.matrix.scale((2.0 / width, 2.0 / height))
            t0 = time.perf_counter()
            drawer.draw(ViewImage(pixels, version, 1, 1.0, False), width, height)
            gpu.state.active_framebuffer_get().read_color(0, 0, 1, 1, 4, 0, "FLOAT")  # finish
            times.append(time.perf_counter() - t0)
    offscreen.free()
    renderer = gpu.platform.renderer_get()
    return f"median {statistics.median(times) * 1e3:.1f} ms over {len(times)} ({renderer})"


def report(name: str, seconds: list[float], image) -> None:
    h, w = image.pixels.shape[:2]
    print(
        f"{name:<34} median {statistics.median(seconds) * 1e3:6.0f} ms, max "
        f"{max(seconds) * 1e3:6.0f} ms over {len(seconds)}; first image {w}x{h}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    ember.register()
    from ember.engine import viewport

    sphere, floor = build_scene()
    scene = bpy.context.scene
    engine = StandInEngine()
    context = region_context(scene.camera, args.width, args.height)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    triangles = sum(len(o.data.loop_triangles) for o in (sphere, floor))
    print(
        f"Ember viewport, {triangles} triangles, {args.width}x{args.height} region, "
        f"{scene.render.threads} threads"
    )
    timings: dict[str, list[float]] = {}
    images = {}

    # Drawing needs a GPU context, timed apart below; the images are what it would draw.
    from ember.engine import viewport_draw

    viewport_draw.draw = lambda *args: None
    t0 = time.perf_counter()
    viewport.view_update(engine, context, depsgraph)
    viewport.view_draw(engine, context, depsgraph)
    session = engine.ember_viewport.session
    images["open"] = session.wait_for_image(0, timeout=120)
    timings["open the view (export + BVH)"] = [time.perf_counter() - t0]
    handler = Updates(engine, context)
    bpy.app.handlers.depsgraph_update_post.append(handler)
    try:
        for i in range(args.repeat):
            wait_for_full_resolution(session)
            step = Matrix.Translation((0.05 * (i + 1), 0.0, 0.0))
            view = region_context(scene.camera, args.width, args.height)
            view.region_data.view_matrix = (step @ scene.camera.matrix_world).inverted()
            seconds, images["view"] = first_image_after(
                session, lambda v=view: viewport.view_draw(engine, v, depsgraph)
            )
            timings.setdefault("view move (no export)", []).append(seconds)
        for _ in range(args.repeat):
            wait_for_full_resolution(session)

            def move() -> None:
                sphere.location.x += 0.01
                bpy.context.view_layer.update()

            seconds, images["move"] = first_image_after(session, move)
            timings.setdefault("object moved (re-placed)", []).append(seconds)
        for i in range(args.repeat):
            wait_for_full_resolution(session)

            def edit(i=i) -> None:
                floor.data.vertices[0].co.z = 0.01 * (i + 1)
                floor.data.update()
                bpy.context.view_layer.update()

            seconds, images["edit"] = first_image_after(session, edit)
            timings.setdefault("small object edited (1 re-read)", []).append(seconds)
        exporter = engine.ember_viewport.exporter
        for kind, message in engine.reports:
            print(f"report: {kind} {message}")
        print(
            f"exports {exporter.exports}, meshes read {exporter.mesh_reads}, scene "
            f"preparations (BVH builds) {session.stats['prepares']}"
        )
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
        t0 = time.perf_counter()
        viewport.free(engine)
        print(f"free() while refining: {(time.perf_counter() - t0) * 1e3:.0f} ms")
    names = ("open", "view", "move", "edit")
    for (name, seconds), key in zip(timings.items(), names, strict=True):
        report(name, seconds, images[key])
    print(
        f"upload + draw of a {args.width}x{args.height} image:",
        draw_timing(args.width, args.height),
    )


if __name__ == "__main__":
    main()
