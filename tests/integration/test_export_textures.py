"""Texture export (engine/export/texture_graph.py, mesh.py attributes): what reaches the kernel
for textured inputs, what is noted, and that untextured scenes carry nothing extra."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402
from test_texture_parity import checker_through_mapping, textured_material  # noqa: E402

from ember.engine.export import export_scene  # noqa: E402


def plane_with(material):
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    obj = bpy.context.active_object
    obj.data.materials.append(material)
    return obj


def stage(scene):
    sb.open_stage(scene, (8, 8))


def test_uvs_reach_the_kernel_per_corner(ember_engine, tmp_path):
    stage(ember_engine)
    obj = plane_with(checker_through_mapping(tmp_path))
    coords = obj.material_slots[0].material.node_tree.nodes["Texture Coordinate"]
    links = obj.material_slots[0].material.node_tree.links
    links.new(
        coords.outputs["UV"], obj.material_slots[0].material.node_tree.nodes["Mapping"].inputs[0]
    )
    mesh = export_scene(sb.depsgraph()).scene.mesh
    uv = np.empty(len(obj.data.loops) * 2, np.float32)
    obj.data.uv_layers.active.uv.foreach_get("vector", uv)
    got = mesh.attributes["uv:"]
    plane = np.flatnonzero(mesh.material_ids == mesh.material_ids.max())
    assert got.shape[1:] == (3, 2)
    # Every corner's UV is one of the plane's four, and together they cover all four.
    corners = {tuple(np.round(c, 6)) for c in got[plane].reshape(-1, 2)}
    assert corners == {tuple(np.round(c, 6)) for c in uv.reshape(-1, 2)}


def test_a_node_not_modelled_is_baked_to_the_corners_and_said_once(ember_engine):
    stage(ember_engine)

    def magic(nodes, links):
        return nodes.new("ShaderNodeTexMagic").outputs["Color"]

    obj = plane_with(textured_material("magic", magic))
    result = export_scene(sb.depsgraph())
    (program,) = result.scene.materials.textures
    (name,) = [op[1] for op in program["ops"] if op[0] == "attribute"]
    assert name.startswith("bake:")
    baked = result.scene.mesh.attributes[name]
    plane = result.scene.mesh.material_ids == result.scene.mesh.material_ids.max()
    assert baked[plane].shape == (2, 3, 4) and len(obj.data.polygons) == 1
    assert 0 < baked[plane][..., :3].max() and np.isfinite(baked).all()
    notes = [w for w in result.warnings if "Magic Texture not modelled: baked by Cycles" in w]
    assert len(notes) == 1, result.warnings


def test_a_node_not_modelled_inside_a_group_uses_the_socket_value(ember_engine):
    stage(ember_engine)
    group = bpy.data.node_groups.new("wrapped", "ShaderNodeTree")
    group.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    out = group.nodes.new("NodeGroupOutput")
    group.links.new(group.nodes.new("ShaderNodeTexMagic").outputs["Color"], out.inputs[0])

    def wrapped(nodes, links):
        node = nodes.new("ShaderNodeGroup")
        node.node_tree = group
        return node.outputs[0]

    plane_with(textured_material("wrapped magic", wrapped))
    result = export_scene(sb.depsgraph())
    assert result.scene.materials.textures == ()
    assert any("Magic Texture not modelled: the inputs it drives use their own values" in w
               for w in result.warnings), result.warnings  # fmt: skip


def test_untextured_scenes_export_no_attributes(ember_engine):
    stage(ember_engine)
    plane_with(sb.principled_material("plain", Base_Color=(0.3, 0.5, 0.7, 1.0)))
    scene = export_scene(sb.depsgraph()).scene
    assert scene.mesh.attributes == {} and scene.materials.textures == ()


def test_a_textured_metal_base_is_noted(ember_engine, tmp_path):
    stage(ember_engine)
    mat = checker_through_mapping(tmp_path)
    mat.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    plane_with(mat)
    result = export_scene(sb.depsgraph())
    assert any("metallic or transmissive" in w for w in result.warnings), result.warnings
    assert result.scene.materials.textures == ()


def test_the_viewport_and_previews_do_not_bake(ember_engine):
    """A bake takes a second Blender process: exports that must be quick (bake_inputs=False,
    the Rendered viewport's and previews') use the socket's own value and say so."""
    stage(ember_engine)

    def magic(nodes, links):
        return nodes.new("ShaderNodeTexMagic").outputs["Color"]

    plane_with(textured_material("quick magic", magic))
    result = export_scene(sb.depsgraph(), bake_inputs=False)
    assert result.scene.materials.textures == ()
    assert any("Magic Texture not modelled: the inputs it drives use their own values" in w
               for w in result.warnings), result.warnings  # fmt: skip
