"""Build the Cornell box as a Blender scene and save it as a .blend.

The geometry, colours and light are the kernel's `scenes.cornell_box` (so the .blend and the
kernel's procedural scene are the same scene, see `build_kernel_scene`): one mesh object per
material, Diffuse BSDF walls, an Emission ceiling light (colour x strength = the kernel's
radiance; mesh emission is two-sided in both), a black world, and a camera with the kernel's
field of view. Render settings: Ember, Standard view transform (the image shows radiance, not
AgX's tone curve), PNG.

    ./ember python examples/cornell_box.py --out cornell.blend [--light small] [--resolution 256]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import bpy
import mathutils
import numpy as np

import ember
from ember.kernel import scenes

SENSOR_MM = 36.0


def _material(name: str, albedo, emission) -> bpy.types.Material:
    """A Diffuse BSDF of colour `albedo`, an Emission of colour `emission` (strength 1), or the
    two added (Add Shader) where a surface both reflects and emits."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender before 5.0: node trees are opt-in
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    shaders = []
    if np.any(emission):
        shader = nodes.new("ShaderNodeEmission")
        shader.inputs["Color"].default_value = (*emission, 1.0)
        shader.inputs["Strength"].default_value = 1.0
        shaders.append(shader)
    if np.any(albedo) or not shaders:
        shader = nodes.new("ShaderNodeBsdfDiffuse")
        shader.inputs["Color"].default_value = (*albedo, 1.0)
        shaders.append(shader)
    mat.diffuse_color = (*np.clip(emission if np.any(emission) else albedo, 0, 1), 1.0)
    if len(shaders) == 2:
        add = nodes.new("ShaderNodeAddShader")
        links.new(shaders[0].outputs[0], add.inputs[0])
        links.new(shaders[1].outputs[0], add.inputs[1])
        shaders = [add]
    links.new(shaders[0].outputs[0], out.inputs["Surface"])
    return mat


def _mesh_object(name: str, vertices: np.ndarray, triangles: np.ndarray, mat) -> bpy.types.Object:
    used, local = np.unique(triangles, return_inverse=True)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices[used].tolist(), [], local.reshape(-1, 3).tolist())
    mesh.materials.append(mat)
    mesh.validate()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _camera(kernel_camera, width: int, height: int) -> bpy.types.Object:
    """A Blender camera with the kernel camera's pose and field of view: its screen window's
    shorter side spans +-half at depth 1 (scenes.fitted_window), and in Blender that half-extent
    is (sensor / 2) / lens on the fitted axis (Cycles' blender/camera.cc)."""
    x0, x1, y0, y1 = kernel_camera.screen_window
    half = 0.5 * min(x1 - x0, y1 - y0)
    cam = bpy.data.cameras.new("Camera")
    cam.sensor_width = cam.sensor_height = SENSOR_MM
    cam.sensor_fit = "VERTICAL" if width >= height else "HORIZONTAL"
    cam.lens = 0.5 * SENSOR_MM / half
    cam.clip_start, cam.clip_end = 0.01, 100.0
    obj = bpy.data.objects.new("Camera", cam)
    obj.matrix_world = mathutils.Matrix(kernel_camera.world_from_camera.tolist())
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _black_world() -> bpy.types.World:
    """A world that emits nothing (new worlds default to a 0.05 grey background)."""
    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is None:  # Blender before 5.0
        world.use_nodes = True
    for node in world.node_tree.nodes:
        if node.bl_idname == "ShaderNodeBackground":
            node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    return world


def build(light: str = "large", resolution=(256, 256), samples: int = 64) -> bpy.types.Scene:
    """Replace the current file with the Cornell box scene; return the scene."""
    width, height = (resolution, resolution) if isinstance(resolution, int) else resolution
    kernel_scene = scenes.cornell_box(light=light, resolution=(width, height))
    return build_kernel_scene(kernel_scene, samples)


def build_kernel_scene(kernel_scene, samples: int = 64) -> bpy.types.Scene:
    """Replace the current file with a kernel Scene of diffuse and emissive materials and no
    lamps (one mesh object per material, its camera, a black world); return the scene."""
    width, height = kernel_scene.camera.width, kernel_scene.camera.height
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    mesh, table = kernel_scene.mesh, kernel_scene.materials
    for m, name in enumerate(table.names):
        tris = mesh.triangles[mesh.material_ids == m]
        if len(tris):
            mat = _material(name, table.albedo[m], table.emission[m])
            _mesh_object(name.capitalize(), mesh.vertices, tris, mat)
    scene.camera = _camera(kernel_scene.camera, width, height)
    scene.world = _black_world()
    render = scene.render
    render.resolution_x, render.resolution_y, render.resolution_percentage = width, height, 100
    render.image_settings.file_format = "PNG"
    scene.view_settings.view_transform = "Standard"
    if hasattr(scene, "ember"):  # Ember is registered
        render.engine = "EMBER"
        scene.ember.samples = samples
    return scene


def save(path, **kwargs) -> Path:
    """Build the scene and save it to `path` (a .blend); return the absolute path."""
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    build(**kwargs)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return path


def parse_resolution(text: str) -> tuple[int, int]:
    """'256' or '320x240' -> (width, height)."""
    w, _, h = text.lower().partition("x")
    return int(w), int(h or w)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="cornell.blend", help="the .blend to write")
    parser.add_argument("--light", choices=("large", "small"), default="large")
    parser.add_argument("--resolution", type=parse_resolution, default=(256, 256))
    parser.add_argument("--samples", type=int, default=64)
    args = parser.parse_args(argv)
    _register_ember()
    path = save(args.out, light=args.light, resolution=args.resolution, samples=args.samples)
    print(f"cornell_box: wrote {path}")
    return 0


def _register_ember() -> None:
    """Register Ember (the checkout ./ember's venv imports as `ember`) so the saved file
    selects it as its render engine."""
    if not hasattr(bpy.types.Scene, "ember"):
        ember.register()


if __name__ == "__main__":
    sys.exit(main())
