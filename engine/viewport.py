"""The Rendered viewport: EmberRenderEngine.view_update and view_draw (main thread only).

view_update exports what changed. A PersistentMeshCache keeps every object's triangles between
updates, so only objects the depsgraph reports with new geometry (`is_updated_geometry`) are
read from Blender again; moved objects are only re-placed (a matrix product), and materials,
lights and the world are re-evaluated (cheap). Updates that change nothing rendered (the scene
camera moving: the view comes from the region) export nothing. The kernel Scene then goes to
the ViewportSession (viewport_session.py), which renders on its own thread and never touches
Blender.

view_draw reads the region's view and window matrices (export.camera.camera_from_view): a view
move or a resized region restarts the session with the new camera and exports nothing. It
draws the session's latest image (viewport_draw.py) and asks for another redraw while the
session is still refining, since the worker may not call Blender to say a new image is ready.
"""

from __future__ import annotations

import traceback

import bpy
import numpy as np

from ..kernel import Camera, SceneError
from .export import ExportResult, export_scene
from .export.camera import camera_from_view
from .export.mesh import PersistentMeshCache
from .properties import viewport_pixel_size, viewport_settings
from .viewport_session import ViewportSession

# The exported Scene needs a camera; the session renders through the view's instead.
PLACEHOLDER_CAMERA = Camera(world_from_camera=np.eye(4), width=1, height=1)


def scan_updates(updates) -> tuple[set[str], bool]:
    """(names of the original objects whose geometry changed, whether anything the viewport
    renders changed). Cameras are not rendered (the region gives the view); the scene's own
    settings are compared by the session instead, so a bare Scene update is not a change."""
    geometry: set[str] = set()
    relevant = False
    for update in updates:
        idb = update.id
        if isinstance(idb, bpy.types.Camera):
            continue
        if isinstance(idb, bpy.types.Object) and idb.type == "CAMERA":
            continue
        if isinstance(idb, bpy.types.Scene) and not (
            update.is_updated_geometry or update.is_updated_transform
        ):
            continue
        relevant = True
        if isinstance(idb, bpy.types.Object) and update.is_updated_geometry:
            geometry.add(idb.original.name_full)
    return geometry, relevant


class ViewportExporter:
    """Exports a viewport depsgraph incrementally (see the module docstring)."""

    def __init__(self) -> None:
        self.meshes = PersistentMeshCache()
        self.result: ExportResult | None = None
        self.exports = 0

    def update(self, depsgraph) -> ExportResult | None:
        """The new export when anything rendered changed since the last call, else None.
        Reads `depsgraph.updates`, so call it where they are valid (view_update)."""
        changed, relevant = scan_updates(depsgraph.updates)
        if self.result is not None and not relevant:
            return None
        self.meshes.invalidate(changed)
        self.result = export_scene(
            depsgraph,
            view_camera=PLACEHOLDER_CAMERA,
            mesh_cache=self.meshes,
            render_visibility=False,
            bake_inputs=False,  # a bake takes seconds; the viewport shows the sockets' values
        )
        self.exports += 1
        return self.result

    @property
    def mesh_reads(self) -> int:
        """Meshes read from Blender over the exporter's life."""
        return self.meshes.reads


class ViewportState:
    """What one engine instance keeps for its viewport."""

    def __init__(self) -> None:
        from .viewport_draw import ImageDrawer  # no gpu import: that waits for draw()

        self.exporter = ViewportExporter()
        self.session = ViewportSession()
        self.drawer = ImageDrawer()
        self.reported: set[str] = set()

    def close(self) -> None:
        self.session.close()
        self.drawer = None  # the texture goes with it


def state_of(engine) -> ViewportState:
    if engine.ember_viewport is None:
        engine.ember_viewport = ViewportState()
    return engine.ember_viewport


def view_update(engine, context, depsgraph) -> None:
    """RenderEngine.view_update: export what changed, restart the session if needed."""
    state = state_of(engine)
    scene = depsgraph.scene_eval
    try:
        result = state.exporter.update(depsgraph)
    except SceneError as exc:
        report_once(engine, state, f"Ember: {exc}")
        return
    except Exception as exc:  # noqa: BLE001 - Blender would print it on every update
        traceback.print_exc()
        report_once(engine, state, f"Ember: viewport: internal error: {type(exc).__name__}: {exc}")
        return
    if result is not None:
        for warning in result.warnings:
            engine.warn_once(f"Ember: {warning}")
    state.session.update(
        scene=None if result is None else result.scene,
        settings=viewport_settings(scene),
        transparent=scene.render.film_transparent,
        pixel_size=viewport_pixel_size(scene.render, context.preferences),
    )


def view_draw(engine, context, depsgraph) -> None:
    """RenderEngine.view_draw: follow the view, draw the latest image, keep redrawing while
    the image refines."""
    from . import viewport_draw

    state = state_of(engine)
    region, view = context.region, context.region_data
    if region.width < 1 or region.height < 1:
        return
    try:
        camera = camera_from_view(
            np.array(view.view_matrix), np.array(view.window_matrix), region.width, region.height
        )
    except SceneError as exc:  # a degenerate view (zero-size frustum): keep the last image
        report_once(engine, state, f"Ember: viewport: {exc}")
    else:
        state.session.update(camera=camera)
    if state.session.error:
        report_once(engine, state, f"Ember: viewport: {state.session.error}")
    image = state.session.latest()
    if image is not None:
        viewport_draw.draw(
            engine, state.drawer, image, depsgraph.scene, region.width, region.height
        )
        engine.update_stats("", status_text(image, depsgraph.scene_eval.ember.viewport_samples))
    if state.session.busy:
        engine.tag_redraw()


def status_text(image, samples: int) -> str:
    """The viewport's status line: the resolution while coarse, then the samples."""
    if image.divider > 1 and not image.final:
        return f"Ember | 1/{image.divider} resolution"
    return f"Ember | Sample {image.samples_per_pixel:.0f}/{samples}"


def report_once(engine, state: ViewportState, message: str) -> None:
    """An error in the viewport, reported once (view_draw runs many times a second)."""
    if message not in state.reported:
        state.reported.add(message)
        engine.report({"ERROR"}, message)


def free(engine) -> None:
    """The engine is being freed (Rendered shading ended, the viewport closed): stop the
    session's thread and the kernel threads it started."""
    state = getattr(engine, "ember_viewport", None)
    if state is not None:
        engine.ember_viewport = None
        state.close()
