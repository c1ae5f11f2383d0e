"""Blender's evaluated depsgraph -> the kernel's `Scene`, converted exactly once.

Walks `depsgraph.object_instances` (objects, collection / vertex / geometry-node instances with
their world matrices), reads each mesh datablock once (mesh.py), evaluates materials
(materials.py), lights (lights.py), the camera (camera.py) and the world (world.py) in Cycles'
conventions and units (lights.py has the table). What the kernel cannot model is approximated and
reported once in `ExportResult.warnings`; what cannot be rendered at all raises `SceneError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from ...kernel import Camera, Scene, SceneError
from .camera import export_camera
from .lights import LightCollector
from .materials import MaterialTable
from .mesh import MeshCache, MeshCollector, object_materials
from .report import ExportWarnings
from .world import export_world

__all__ = ["ExportResult", "NoCameraError", "export_scene"]

# Object types Cycles renders that the kernel has no primitive for.
UNSUPPORTED_TYPES = {"CURVES": "hair curves", "POINTCLOUD": "point clouds", "VOLUME": "volumes"}
RAY_VISIBILITY = (
    "visible_camera",
    "visible_diffuse",
    "visible_glossy",
    "visible_transmission",
    "visible_volume_scatter",
    "visible_shadow",
)


class NoCameraError(SceneError):
    """The scene has no camera to render from."""


@dataclass
class ExportResult:
    scene: Scene
    warnings: list[str] = field(default_factory=list)  # one line per distinct problem
    stats: dict = field(default_factory=dict)  # triangles, objects, instances, lights, seconds


def export_scene(
    depsgraph,
    *,
    camera_object=None,
    resolution=None,
    border=None,
    engine=None,
    leave_out=None,
    mesh_cache: MeshCache | None = None,
    view_camera: Camera | None = None,
    render_visibility: bool = True,
    bake_inputs: bool = True,
) -> ExportResult:
    """Export an evaluated depsgraph.

    camera_object: defaults to the scene camera (pass `engine.camera_override or scene.camera`).
    resolution: (W, H) full-frame pixels; default render resolution x percentage.
    border: (min_x, max_x, min_y, max_y) in 0..1 frame coordinates (y up); default the scene's
        render border when `render.use_border` is on.
    engine: a RenderEngine, for `camera_model_matrix`.
    leave_out: a predicate on evaluated objects; those it accepts are not exported.
    mesh_cache: meshes read by earlier exports (the viewport's PersistentMeshCache); afterwards
        it keeps only the meshes this export used. Default: a fresh one for this export.
    view_camera: a kernel Camera to render from (the viewport's view) instead of a camera
        object; the scene then needs no camera.
    render_visibility: filter a viewport depsgraph to what a render shows (below). The
        Rendered viewport passes False: it shows what the viewport shows, as Cycles' does.
    bake_inputs: let Cycles bake material inputs behind nodes the kernel does not model
        (surface_bake.py, a second Blender process, seconds); the viewport and previews pass
        False and use the sockets' own values instead.

    A render depsgraph (RenderEngine.render) already holds only what a render shows. A viewport
    depsgraph (`context.evaluated_depsgraph_get()`, as in scripts and tests) is filtered to the
    same set: objects disabled for rendering and the children of vertex/face instancers are
    dropped. Collections disabled for rendering and objects hidden only in the viewport are
    not recovered from a viewport depsgraph.
    """
    t0 = time.perf_counter()
    scene = depsgraph.scene_eval
    if camera_object is None:
        camera_object = scene.camera
    if camera_object is None and view_camera is None:
        raise NoCameraError(f"Scene '{scene.name}' has no camera: add one, or set Scene > Camera")
    warnings = ExportWarnings()
    materials = MaterialTable(warnings, bake_inputs)
    meshes = MeshCollector(materials, mesh_cache)
    lights = LightCollector(warnings)
    counts = {"objects": set()}
    reads_before = meshes.cache.reads
    check = render_visibility and depsgraph.mode == "VIEWPORT"
    _walk_instances(depsgraph, meshes, lights, warnings, counts, leave_out, check)
    meshes.cache.keep_only(meshes.used_keys)

    if view_camera is not None:
        camera = view_camera
    else:
        camera = export_camera(depsgraph, camera_object, resolution, border, engine, warnings)
    mesh = meshes.build()
    area, points, suns = lights.build()
    world = export_world(scene, warnings, _map_resolution(scene), _stop_check(engine))
    table = materials.build()
    kernel_scene = Scene(
        camera, mesh, table, area, points, suns, world.radiance, environment=world.environment
    )
    if _is_unlit(kernel_scene):
        warnings.add("The scene has no lights, no emission and a black world: it renders black")
    stats = {
        "triangles": int(mesh.triangles.shape[0]),
        "objects": len(counts["objects"]),  # distinct source objects with triangles
        "instances": meshes.placements,  # every placement of them, instanced or not
        "meshes": meshes.mesh_count,
        "mesh_reads": meshes.cache.reads - reads_before,  # meshes read from Blender
        "materials": int(table.kind.shape[0]),
        "lights": lights.count,
        "light_triangles": int(area.triangles.shape[0]),
        "seconds": time.perf_counter() - t0,
    }
    return ExportResult(kernel_scene, warnings.lines(), stats)


def _walk_instances(
    depsgraph, meshes, lights, warnings, counts, leave_out=None, check_render_visibility=False
) -> None:
    """Send every renderable object instance to the mesh or light collector."""
    for inst in depsgraph.object_instances:
        obj = inst.object
        if not inst.is_instance and not inst.show_self:
            continue  # an instancer that only shows its instances
        if leave_out is not None and leave_out(obj):
            continue
        if check_render_visibility and _hidden_in_render(inst, obj):
            continue  # a viewport depsgraph still holds objects a render depsgraph drops
        kind = obj.type
        if kind == "LIGHT":
            visible = getattr(obj, "visible_camera", False)
            lights.add(obj.data, np.array(inst.matrix_world), obj.name, visible)
            continue
        if kind in UNSUPPORTED_TYPES:
            warnings.add(f"{UNSUPPORTED_TYPES[kind].capitalize()} are not rendered", obj.name)
            continue
        # Cycles' rule (blender/object.cpp, object_is_geometry): only instances whose data is a
        # Mesh. Curves, text, surfaces and metaballs reach render engines as separate mesh
        # instances of their evaluated geometry; converting the curve object as well would
        # render it twice. Empties, cameras, armatures... have no geometry.
        if not isinstance(obj.data, bpy.types.Mesh) or not _ray_visible(obj, warnings):
            continue
        data = meshes.geometry(obj)
        before = meshes.placements
        meshes.add(data, np.array(inst.matrix_world), object_materials(obj, obj.data), obj.name,
                   obj)  # fmt: skip
        if meshes.placements > before:
            counts["objects"].add(obj.original.name_full)


def _hidden_in_render(inst, obj) -> bool:
    """What a render-mode depsgraph leaves out but a viewport one keeps: objects disabled for
    rendering, and children of a vertex/face instancer at their own place (Blender's
    deg_object_hide_original hides those only when evaluating for render)."""
    if obj.original.hide_render:
        return True
    if inst.is_instance:
        return inst.parent is not None and inst.parent.original.hide_render
    parent = obj.parent
    return parent is not None and parent.instance_type in ("VERTS", "FACES")


def _ray_visible(obj, warnings) -> bool:
    """False when the object is invisible to every ray type; warn for partial visibility."""
    flags = [getattr(obj, name, True) for name in RAY_VISIBILITY]
    if not any(flags):
        return False
    if not all(flags):
        warnings.add("Per-ray-type object visibility not modelled (visible to all rays)", obj.name)
    if getattr(obj, "is_holdout", False) or getattr(obj, "is_shadow_catcher", False):
        warnings.add("Holdout and shadow catcher objects render as ordinary objects", obj.name)
    return True


def _map_resolution(scene) -> int:
    """Width of the map a world node graph is rendered to (world.ember.map_resolution)."""
    settings = getattr(scene.world, "ember", None) if scene.world is not None else None
    return int(settings.map_resolution) if settings is not None else 1024


def _stop_check(engine):
    """engine.test_break, for long steps of an export (a world map); None without an engine."""
    test_break = getattr(engine, "test_break", None)
    return test_break if callable(test_break) else None


def _is_unlit(scene: Scene) -> bool:
    return (
        not scene.materials.emission.any()
        and scene.area_lights.triangles.shape[0] == 0
        and scene.point_lights.position.shape[0] == 0
        and scene.sun_lights.direction.shape[0] == 0
        and not any(scene.world_radiance)
        and scene.environment is None
    )
