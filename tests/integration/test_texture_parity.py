"""Cycles parity of textured materials: Ember's image of an exported scene agrees with Cycles'
for an sRGB 8-bit image on a UV sphere, a float Non-Color image, Checker, Noise and Voronoi
textures through Mapping, vertex colours, utility nodes (Color Ramp, Math, Mix) between them,
a Color Ramp on roughness, a Normal Map, a Bump and a textured emitter.

Each scene is test_material_parity.py's stage (the textured material on a sphere over a grey
floor, an area light, a dim world), rendered and compared the same way: the image mean per
channel within 1%, and at least 95% of 4x4 pixel blocks within 4 sigma.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402
from test_material_parity import FAST, SLOW, Budget, against_cycles, check  # noqa: E402

from ember.engine.export import export_scene  # noqa: E402


def textured_material(name: str, build, shader: str = "ShaderNodeBsdfPrincipled"):
    """A material whose shader's base colour is `build(nodes, links)`'s output socket."""
    mat = bpy.data.materials.new(name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new(shader)
    links.new(bsdf.outputs[0], out.inputs["Surface"])
    key = "Base Color" if shader == "ShaderNodeBsdfPrincipled" else "Color"
    links.new(build(nodes, links), bsdf.inputs[key])
    return mat


def stripes(h: int = 8, w: int = 16) -> np.ndarray:
    """(H, W, 3) colours in [0, 1] that change along both axes (UV orientation shows)."""
    rng = np.random.default_rng(5)
    return rng.uniform(0.05, 0.95, (h, w, 3)).astype(np.float32)


def srgb_image(tmp_path):
    def build(nodes, links):
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = sb.byte_image_file("stripes", stripes(), tmp_path / "stripes.png")
        return tex.outputs["Color"]

    return textured_material("srgb image", build)


def float_non_color_image(tmp_path):
    def build(nodes, links):
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = sb.float_image("data", stripes() * 0.9, colorspace="Non-Color")
        tex.interpolation = "Closest"
        return tex.outputs["Color"]

    return textured_material("float image", build, "ShaderNodeBsdfDiffuse")


def checker_through_mapping(tmp_path):
    def build(nodes, links):
        coords = nodes.new("ShaderNodeTexCoord")
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = (0.3, 0.0, 0.6)
        mapping.inputs["Scale"].default_value = (1.5, 2.0, 1.0)
        checker = nodes.new("ShaderNodeTexChecker")
        checker.inputs["Color1"].default_value = (0.9, 0.6, 0.1, 1.0)
        checker.inputs["Color2"].default_value = (0.1, 0.2, 0.7, 1.0)
        checker.inputs["Scale"].default_value = 3.0
        links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], checker.inputs["Vector"])
        return checker.outputs["Color"]

    return textured_material("checker", build)


def ramp_of_math(tmp_path):
    """Object coordinates -> Separate XYZ -> Math -> Color Ramp, mixed with a checker."""

    def build(nodes, links):
        coords = nodes.new("ShaderNodeTexCoord")
        sep = nodes.new("ShaderNodeSeparateXYZ")
        math = nodes.new("ShaderNodeMath")
        math.operation = "MULTIPLY_ADD"
        math.inputs[1].default_value = 0.6
        math.inputs[2].default_value = 0.5
        ramp = nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.8, 0.1, 0.1, 1.0)
        ramp.color_ramp.elements[1].color = (0.1, 0.8, 0.3, 1.0)
        checker = nodes.new("ShaderNodeTexChecker")
        checker.inputs["Scale"].default_value = 4.0
        mix = nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.blend_type = "MULTIPLY"
        mix.inputs["Factor"].default_value = 0.7
        links.new(coords.outputs["Object"], sep.inputs[0])
        links.new(sep.outputs["Z"], math.inputs[0])
        links.new(math.outputs[0], ramp.inputs["Fac"])
        links.new(ramp.outputs["Color"], mix.inputs[6])
        links.new(checker.outputs["Color"], mix.inputs[7])
        return mix.outputs[2]

    return textured_material("ramp", build)


def vertex_colours(tmp_path):
    def build(nodes, links):
        return nodes.new("ShaderNodeVertexColor").outputs["Color"]

    return textured_material("vertex colours", build, "ShaderNodeBsdfDiffuse")


def paint_corners(obj) -> None:
    """A byte colour attribute on the sphere's corners, random per face."""
    mesh = obj.data
    attr = mesh.color_attributes.new("Col", "BYTE_COLOR", "CORNER")
    rng = np.random.default_rng(11)
    per_face = rng.uniform(0.05, 0.95, (len(mesh.polygons), 4))
    per_face[:, 3] = 1.0
    start = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("loop_start", start)
    total = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("loop_total", total)
    colours = np.repeat(per_face, total, axis=0).astype(np.float32)
    attr.data.foreach_set("color_srgb", colours.ravel())
    mesh.color_attributes.render_color_index = mesh.color_attributes.find("Col")


def ramp_on_roughness(tmp_path):
    """A Color Ramp of a checker's factor drives a glossy Principled's roughness (0.1 / 0.6)."""
    mat = sb.principled_material("glossy ramp", Base_Color=(0.9, 0.6, 0.3, 1.0), Metallic=1.0)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    checker = nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 3.0
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.interpolation = "CONSTANT"
    ramp.color_ramp.elements[0].color = (0.1, 0.1, 0.1, 1.0)
    ramp.color_ramp.elements[1].position = 0.5
    ramp.color_ramp.elements[1].color = (0.6, 0.6, 0.6, 1.0)
    links.new(checker.outputs["Fac"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Roughness"])
    return mat


def textured_emitter(tmp_path):
    """An emissive card whose colour is an image (strength 6), lighting the floor beside the
    area light: NEE must find its bright texels, and the card shows them."""

    def build(nodes, links):
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = sb.byte_image_file("glow", stripes(4, 8), tmp_path / "glow.png")
        tex.interpolation = "Closest"
        return tex.outputs["Color"]

    mat = textured_material("glow", build, "ShaderNodeEmission")
    next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeEmission").inputs[
        "Strength"
    ].default_value = 6.0
    return mat


def glossy_principled(name: str):
    mat = sb.principled_material(name, Base_Color=(0.6, 0.35, 0.2, 1.0), Roughness=0.3)
    bsdf = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    return mat, bsdf


def normal_map(tmp_path):
    """A tangent-space Normal Map from a Non-Color image of tilts on a glossy Principled."""
    mat, bsdf = glossy_principled("normal map")
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    rng = np.random.default_rng(13)
    tilt = rng.uniform(-0.35, 0.35, (8, 16, 2))
    colour = np.concatenate([0.5 + tilt, np.ones((8, 16, 1))], axis=2).astype(np.float32)
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = sb.float_image("tilts", colour, colorspace="Non-Color")
    nmap = nodes.new("ShaderNodeNormalMap")
    nmap.inputs["Strength"].default_value = 0.8
    links.new(tex.outputs["Color"], nmap.inputs["Color"])
    links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def bump(tmp_path):
    """A Bump of a smooth height, 0.05 sin(4 z) of object coordinates, on a glossy
    Principled: Cycles' finite differences (Filter Width 0.1 pixels) and Ember's tend to the
    same gradient for a height this smooth."""
    mat, bsdf = glossy_principled("bump")
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    coords = nodes.new("ShaderNodeTexCoord")
    sep = nodes.new("ShaderNodeSeparateXYZ")
    scaled = nodes.new("ShaderNodeMath")
    scaled.operation = "MULTIPLY"
    scaled.inputs[1].default_value = 4.0
    sine = nodes.new("ShaderNodeMath")
    sine.operation = "SINE"
    amplitude = nodes.new("ShaderNodeMath")
    amplitude.operation = "MULTIPLY"
    amplitude.inputs[1].default_value = 0.05
    node = nodes.new("ShaderNodeBump")
    node.inputs["Distance"].default_value = 1.0  # Blender's default, 0.001, hides the bump
    links.new(coords.outputs["Object"], sep.inputs[0])
    links.new(sep.outputs["Z"], scaled.inputs[0])
    links.new(scaled.outputs[0], sine.inputs[0])
    links.new(sine.outputs[0], amplitude.inputs[0])
    links.new(amplitude.outputs[0], node.inputs["Height"])
    links.new(node.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def procedural_through_mapping(node_type: str, output: str, **inputs):
    """Object coordinates -> Mapping (rotation and scale) -> a procedural texture's `output`."""

    def make(tmp_path):
        def build(nodes, links):
            coords = nodes.new("ShaderNodeTexCoord")
            mapping = nodes.new("ShaderNodeMapping")
            mapping.inputs["Rotation"].default_value = (0.4, -0.2, 0.9)
            mapping.inputs["Scale"].default_value = (1.2, 0.8, 1.5)
            tex = nodes.new(node_type)
            for name, value in inputs.items():
                tex.inputs[name].default_value = value
            links.new(coords.outputs["Object"], mapping.inputs["Vector"])
            links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
            return tex.outputs[output]

        return textured_material(node_type, build)

    return make


def utilities(tmp_path):
    """Gradient (spherical, of object coordinates) -> Hue/Saturation -> Brightness/Contrast,
    mixed with a colour from Vector Math (cross product of object coordinates and a vector)."""

    def build(nodes, links):
        coords = nodes.new("ShaderNodeTexCoord")
        grad = nodes.new("ShaderNodeTexGradient")
        grad.gradient_type = "SPHERICAL"
        ramp = nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.9, 0.2, 0.1, 1.0)
        ramp.color_ramp.elements[1].color = (0.1, 0.3, 0.9, 1.0)
        hsv = nodes.new("ShaderNodeHueSaturation")
        hsv.inputs["Hue"].default_value = 0.3
        hsv.inputs["Saturation"].default_value = 0.7
        bc = nodes.new("ShaderNodeBrightContrast")
        bc.inputs["Bright"].default_value = 0.05
        bc.inputs["Contrast"].default_value = 0.4
        vmath = nodes.new("ShaderNodeVectorMath")
        vmath.operation = "CROSS_PRODUCT"
        vmath.inputs[1].default_value = (0.3, 0.5, 0.8)
        absolute = nodes.new("ShaderNodeVectorMath")
        absolute.operation = "ABSOLUTE"
        mix = nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.inputs["Factor"].default_value = 0.4
        links.new(coords.outputs["Object"], grad.inputs["Vector"])
        links.new(grad.outputs["Fac"], ramp.inputs["Fac"])
        links.new(ramp.outputs["Color"], hsv.inputs["Color"])
        links.new(hsv.outputs["Color"], bc.inputs["Color"])
        links.new(coords.outputs["Object"], vmath.inputs[0])
        links.new(vmath.outputs["Vector"], absolute.inputs[0])
        links.new(bc.outputs["Color"], mix.inputs[6])
        links.new(absolute.outputs["Vector"], mix.inputs[7])
        return mix.outputs[2]

    return textured_material("utilities", build)


def baked_wave(tmp_path):
    """A Wave texture (not translated: baked by Cycles to the sphere's corners), smooth at the
    scale of the mesh so the corners carry it."""

    def build(nodes, links):
        wave = nodes.new("ShaderNodeTexWave")
        wave.inputs["Scale"].default_value = 0.8
        wave.inputs["Distortion"].default_value = 0.0
        ramp = nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.1, 0.2, 0.6, 1.0)
        ramp.color_ramp.elements[1].color = (0.9, 0.7, 0.2, 1.0)
        links.new(wave.outputs["Fac"], ramp.inputs["Fac"])
        return ramp.outputs["Color"]

    return textured_material("baked wave", build)


CASES = {
    "baked-wave": baked_wave,
    "gradient-hsv-contrast-vector-math": utilities,
    "noise-through-mapping": procedural_through_mapping(
        "ShaderNodeTexNoise", "Color", Scale=2.5, Detail=3.0, Roughness=0.6, Distortion=0.4
    ),
    "voronoi-through-mapping": procedural_through_mapping(
        "ShaderNodeTexVoronoi", "Color", Scale=3.0, Randomness=0.8
    ),
    "normal-map": normal_map,
    "bump": bump,
    "textured-emitter": textured_emitter,
    "ramp-on-roughness": ramp_on_roughness,
    "srgb-image-uv-sphere": srgb_image,
    "float-non-color-image": float_non_color_image,
    "checker-through-mapping": checker_through_mapping,
    "ramp-math-mix": ramp_of_math,
    "vertex-colours": vertex_colours,
}


def run(scene, name: str, budget: Budget, tmp_path):
    shape = "card" if name == "textured-emitter" else "sphere"
    objs = sb.material_stage(scene, CASES[name](tmp_path), budget.resolution, shape)
    if name == "vertex-colours":
        paint_corners(objs["object"])
    result = export_scene(sb.depsgraph())
    assert result.scene.materials.textures, "the material was not exported as textured"
    expected = [w for w in result.warnings if "baked by Cycles" in w]
    if name == "baked-wave":  # the one case that bakes, and says so
        assert len(expected) == 1, result.warnings
        result.warnings.remove(expected[0])
    return against_cycles(scene, name, result, budget, tmp_path)


# The default run covers every kind of input and node family once; the others (and every case
# at the converged budget) run with -m slow.
SLOW_ONLY = ("float-non-color-image", "ramp-math-mix", "vertex-colours", "ramp-on-roughness",
             "gradient-hsv-contrast-vector-math")  # fmt: skip


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_ONLY else n for n in CASES]
)
def test_texture_parity(scene, tmp_path, name):
    check(*run(scene, name, FAST, tmp_path))


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_texture_parity_converged(scene, tmp_path, name):
    check(*run(scene, name, SLOW, tmp_path))
