"""Shader graphs -> closures: node groups of any depth and reroutes,
Mix factors from Fresnel and Layer Weight, Bump and Normal Map, each closure node's
parameters, and warnings only for what is not modelled (one line per feature naming the
materials). Expected values follow Cycles' setup (kernel/svm/closure.h) and are written out
here, not taken from the exporter.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402

from ember.engine.export import export_scene  # noqa: E402
from ember.engine.export.shader_graph import NOTE_DISTRIBUTION  # noqa: E402
from ember.kernel.scene import (  # noqa: E402
    CLOSURE_GLASS,
    CLOSURE_GLOSSY,
    CLOSURE_HOLDOUT,
    CLOSURE_REFRACTION,
    CLOSURE_TRANSLUCENT,
    CLOSURE_TRANSPARENT,
    MATERIAL_CLOSURES,
    VIEW_FRESNEL,
    VIEW_INVERT,
    VIEW_LAYER_FACING,
    VIEW_LAYER_FRESNEL,
)


def export():
    return export_scene(sb.depsgraph())


def place(materials) -> None:
    """One quad per material, a camera and a world (so the scene is lit: no warning of that)."""
    for i, mat in enumerate(materials):
        sb.quad(mat.name, (2 * i, 0, 0), (2 * i + 1, 0, 0), (2 * i + 1, 1, 0), (2 * i, 1, 0), mat)
    sb.set_world(bpy.context.scene, (1.0, 1.0, 1.0))


def closures_of(res, name: str) -> dict:
    m = res.scene.materials
    c = m.closures
    sel = c.material == m.names.index(name)
    return {f: getattr(c, f)[sel] for f in ("kind", "weight", "alpha", "ior", "fresnel", "f0",
                                            "multiscatter", "view_kind", "view_param")}  # fmt: skip


def group_with(inner_type: str, **inputs):
    """A node group whose Shader output is one `inner_type` node fed, through a reroute, by
    the group's Color input; other inputs set on the node."""
    grp = bpy.data.node_groups.new(f"G {inner_type}", "ShaderNodeTree")
    grp.interface.new_socket("Shader", in_out="OUTPUT", socket_type="NodeSocketShader")
    grp.interface.new_socket("Col", in_out="INPUT", socket_type="NodeSocketColor")
    gi, go = grp.nodes.new("NodeGroupInput"), grp.nodes.new("NodeGroupOutput")
    node = grp.nodes.new(inner_type)
    for key, value in inputs.items():
        node.inputs[key].default_value = value
    reroute = grp.nodes.new("NodeReroute")
    grp.links.new(gi.outputs[0], reroute.inputs[0])
    grp.links.new(reroute.outputs[0], node.inputs["Color"])
    grp.links.new(node.outputs[0], go.inputs[0])
    return grp


def test_nested_node_groups_and_reroutes(scene):
    """Glossy inside a group inside a group: the outer group's colour input reaches it through
    both Group Inputs and a reroute, and its shader out through both Group Outputs."""
    inner = group_with("ShaderNodeBsdfGlossy", Roughness=0.4)
    outer = bpy.data.node_groups.new("Outer", "ShaderNodeTree")
    outer.interface.new_socket("Shader", in_out="OUTPUT", socket_type="NodeSocketShader")
    outer.interface.new_socket("Col", in_out="INPUT", socket_type="NodeSocketColor")
    gi, go = outer.nodes.new("NodeGroupInput"), outer.nodes.new("NodeGroupOutput")
    g = outer.nodes.new("ShaderNodeGroup")
    g.node_tree = inner
    outer.links.new(gi.outputs[0], g.inputs[0])
    outer.links.new(g.outputs[0], go.inputs[0])
    mat, out = sb._material("grouped")
    node = mat.node_tree.nodes.new("ShaderNodeGroup")
    node.node_tree = outer
    node.inputs[0].default_value = (0.1, 0.5, 0.2, 1.0)
    mat.node_tree.links.new(node.outputs[0], out.inputs["Surface"])
    place([mat])
    sb.camera(scene)
    res = export()
    assert res.warnings == []
    c = closures_of(res, "grouped")
    assert c["kind"].tolist() == [CLOSURE_GLOSSY]
    assert np.allclose(c["weight"], (0.1, 0.5, 0.2))
    assert np.allclose(c["alpha"], 0.4**2)  # Blender's roughness squared
    assert c["multiscatter"].tolist() == [True]  # the Glossy BSDF's default distribution


@pytest.mark.parametrize(
    ("factor", "output", "value", "kind", "param"),
    [("ShaderNodeFresnel", "Fac", 1.33, VIEW_FRESNEL, 1.33),
     ("ShaderNodeLayerWeight", "Fresnel", 0.3, VIEW_LAYER_FRESNEL, 0.3),
     ("ShaderNodeLayerWeight", "Facing", 0.7, VIEW_LAYER_FACING, 0.7)],
)  # fmt: skip
def test_view_dependent_mix_factors(scene, factor, output, value, kind, param):
    """Mix(a, b) by a Fresnel or Layer Weight factor f: b's closures carry f, a's 1 - f."""
    mat = sb.mix_material("mixed", 0.5, ("ShaderNodeBsdfDiffuse", {}),
                          ("ShaderNodeBsdfGlossy", {"Roughness": 0.2}))  # fmt: skip
    nt = mat.node_tree
    src = nt.nodes.new(factor)
    src.inputs[0].default_value = value  # IOR or Blend
    nt.links.new(src.outputs[output], nt.nodes["Mix Shader"].inputs["Fac"])
    place([mat])
    sb.camera(scene)
    res = export()
    assert res.warnings == []
    c = closures_of(res, "mixed")
    assert c["view_kind"][:, 0].tolist() == [kind + VIEW_INVERT, kind]
    assert np.allclose(c["view_param"][:, 0], param)
    assert np.allclose(c["weight"][0], 0.8) and np.allclose(c["weight"][1], 0.8)


def bumped(name: str, textured: bool, normal_map: bool = False):
    mat = sb.diffuse_material(name, (0.5, 0.5, 0.5))
    nt = mat.node_tree
    node = nt.nodes.new("ShaderNodeNormalMap" if normal_map else "ShaderNodeBump")
    if textured:
        tex = nt.nodes.new("ShaderNodeTexMagic")
        nt.links.new(tex.outputs["Color" if normal_map else "Fac"],
                     node.inputs["Color" if normal_map else "Height"])  # fmt: skip
    nt.links.new(node.outputs[0], nt.nodes["Diffuse BSDF"].inputs["Normal"])
    return mat


def test_bump_and_normal_maps_warn_only_when_textured(scene):
    """A Bump of constant height and a Normal Map of the flat colour change nothing and say
    nothing; ones driven by a texture not modelled (Magic) are one line naming both
    materials."""
    mats = [bumped("flat bump", False), bumped("flat map", False, True),
            bumped("rough bump", True), bumped("rough map", True, True)]  # fmt: skip
    place(mats)
    sb.camera(scene)
    res = export()
    note = "Magic Texture not modelled: the inputs it drives use their own values"
    assert res.warnings == [f"Materials 'rough bump', 'rough map': {note} (2 objects)"]


def test_closure_nodes_as_cycles_sets_them_up(scene):
    mats = [
        sb.node_material("glass", "ShaderNodeBsdfGlass", Roughness=0.2, IOR=1.33),
        sb.node_material("refraction", "ShaderNodeBsdfRefraction", Roughness=0.0, IOR=1.6),
        sb.node_material("translucent", "ShaderNodeBsdfTranslucent", Color=(0.3, 0.4, 0.5, 1)),
        sb.node_material("transparent", "ShaderNodeBsdfTransparent", Color=(0.9, 0.8, 0.7, 1)),
        sb.node_material("holdout", "ShaderNodeHoldout"),
        sb.principled_material("half", Alpha=0.25, Base_Color=(1, 1, 1, 1)),
    ]
    place(mats)
    sb.camera(scene)
    res = export()
    assert res.warnings == []  # every one is modelled (the Refraction BSDF is smooth)
    g = closures_of(res, "glass")
    assert g["kind"].tolist() == [CLOSURE_GLASS] and np.allclose(g["ior"], 1.33)
    assert np.allclose(g["f0"], ((1.33 - 1) / (1.33 + 1)) ** 2) and np.allclose(g["alpha"], 0.04)
    assert closures_of(res, "refraction")["kind"].tolist() == [CLOSURE_REFRACTION]
    t = closures_of(res, "translucent")
    assert t["kind"].tolist() == [CLOSURE_TRANSLUCENT] and np.allclose(t["weight"], (0.3, 0.4, 0.5))
    assert closures_of(res, "transparent")["kind"].tolist() == [CLOSURE_TRANSPARENT]
    assert closures_of(res, "holdout")["kind"].tolist() == [CLOSURE_HOLDOUT]
    half = closures_of(res, "half")  # 1 - alpha passes straight through, alpha shades
    assert half["kind"][0] == CLOSURE_TRANSPARENT and np.allclose(half["weight"][0], 0.75)
    assert np.allclose(half["weight"][-1], 0.25)
    m = res.scene.materials
    assert (m.kind[[m.names.index(x.name) for x in mats]] == MATERIAL_CLOSURES).all()


def test_approximated_distributions_are_named(scene):
    """A rough Beckmann refraction (the Refraction BSDF's default) and a rough Beckmann Glossy
    become GGX, one line for both; the smooth Beckmann one is exact and not named."""
    rough = sb.node_material("rough refraction", "ShaderNodeBsdfRefraction", Roughness=0.3)
    glossy = sb.node_material("beckmann", "ShaderNodeBsdfGlossy", Roughness=0.3)
    glossy.node_tree.nodes["Glossy BSDF"].distribution = "BECKMANN"
    smooth = sb.node_material("smooth refraction", "ShaderNodeBsdfRefraction", Roughness=0.0)
    place([rough, glossy, smooth])
    sb.camera(scene)
    assert export().warnings == [
        f"Materials 'rough refraction', 'beckmann': {NOTE_DISTRIBUTION} (2 objects)"
    ]
