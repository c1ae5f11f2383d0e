"""Texture and utility nodes feeding a material input -> a kernel texture program
(kernel/texture_nodes.py), evaluated per shading point.

`TextureBuilder.build(socket, groups)` walks back from an input socket through reroutes and node
groups, giving each node output one register. Nodes it knows: Image Texture (flat projection),
Checker, Gradient, Noise (fBM 3D) and Voronoi (F1 3D) textures, Texture Coordinate (UV,
Generated, Object), UV Map, Color Attribute, Attribute (a UV map or colour attribute of the
mesh), Mapping, Mix (colour) and the legacy MixRGB, Math, Vector Math, Invert Color, Color Ramp,
Gamma, Hue/Saturation/Value, Brightness/Contrast, Separate / Combine XYZ and RGB, RGB and
Value, Normal Map (tangent space) and Bump. Unlinked vectors take Blender's defaults: UV for
an Image Texture, Generated for the procedural textures. Anything else (Wave, Magic, other
Noise and Voronoi modes, other projections, Normal or Camera coordinates...) raises
Unsupported: the material's input is then baked by Cycles (surface_bake.py) or uses the socket's
own value, with a note naming the node.
"""

from __future__ import annotations

import numpy as np

from ...kernel.texture_nodes import (
    GRADIENT_KINDS,
    MATH_OPS,
    MIX_BLENDS,
    RAMP_INTERPOLATIONS,
    VECTOR_MATH_OPS,
)
from .images import image_rgb
from .report import ExportWarnings

MAX_NODES = 256  # registers a program may use (a deeper graph is cyclic or pathological)


class Unsupported(Exception):
    """A node or setting the kernel's programs do not model (its label is the message)."""


def _interp(node) -> str:
    return {"Closest": "closest", "Cubic": "cubic", "Smart": "cubic"}.get(
        getattr(node, "interpolation", "Linear"), "linear"
    )


def _extension(node) -> str:
    return {"EXTEND": "extend", "CLIP": "clip", "MIRROR": "mirror"}.get(
        getattr(node, "extension", "REPEAT"), "repeat"
    )


class TextureBuilder:
    """Builds one program per textured input (a fresh builder per input)."""

    def __init__(self, resolve, user: str) -> None:
        self.resolve = resolve  # shader_graph.resolve: (link, groups, socket) of an input
        self.user = user
        self.ops: list[tuple] = []
        self.images: list[dict] = []
        self.memo: dict = {}
        self.warnings = ExportWarnings()

    # ---- entry points ---------------------------------------------------------------------------
    def build(self, socket, groups: tuple) -> dict:
        """The program computing `socket`'s value as a colour; raises Unsupported."""
        reg = self.input(socket, groups, "colour")
        return {"ops": self.ops, "images": self.images, "output": reg}

    # ---- registers ------------------------------------------------------------------------------
    def emit(self, op: tuple) -> int:
        if len(self.ops) >= MAX_NODES:
            raise Unsupported("a texture graph too large (or cyclic)")
        self.ops.append(op)
        return len(self.ops) - 1

    def const(self, value) -> int:
        v = np.atleast_1d(np.asarray(value, np.float64)).ravel()
        return self.emit(("const", tuple(float(x) for x in v)))

    def input(self, socket, groups: tuple, want: str, implicit: str | None = None) -> int:
        """Register of an input socket's value as `want` ("colour", "vector", "value"); an
        unlinked texture vector reads the coordinates `implicit` names (as Blender's texture
        nodes default to UV or Generated), any other unlinked input its own value."""
        link, inner, own = self.resolve(socket, groups)
        if link is None:
            if implicit is not None:
                return self.emit(("attribute", implicit))
            value = getattr(own, "default_value", 0.0)
            value = (value,) if np.isscalar(value) else tuple(value)[:3]
            have = "value" if len(value) == 1 else "colour"
            return self.convert(self.const(value), have, want)
        key = (link.from_node.as_pointer(), link.from_socket.identifier,
               tuple(g.as_pointer() for g in inner))  # fmt: skip
        if key not in self.memo:
            self.memo[key] = self.node_output(link.from_node, link.from_socket, inner)
        reg, have = self.memo[key]
        return self.convert(reg, have, want)

    def convert(self, reg: int, have: str, want: str) -> int:
        """Blender's implicit socket conversions (Cycles' svm_node_convert)."""
        if have == want or {have, want} == {"colour", "vector"}:
            return reg
        if want == "value":
            return self.emit(("luminance" if have == "colour" else "average", reg))
        return self.emit(("grey", reg))

    # ---- nodes ----------------------------------------------------------------------------------
    def node_output(self, node, output, groups: tuple) -> tuple[int, str]:
        """(register, "colour" | "vector" | "value") of one node output."""
        kind = node.bl_idname
        if node.mute:
            raise Unsupported(f"muted {node.bl_label}")
        handler = getattr(self, "_" + kind, None)
        if handler is None:
            raise Unsupported(node.bl_label)
        return handler(node, output.name, groups)

    def _ShaderNodeRGB(self, node, out, groups):
        return self.const(tuple(node.outputs[0].default_value)[:3]), "colour"

    def _ShaderNodeValue(self, node, out, groups):
        return self.const(node.outputs[0].default_value), "value"

    def _ShaderNodeTexCoord(self, node, out, groups):
        names = {"UV": "uv:", "Generated": "generated", "Object": "object"}
        if out not in names or (out == "Object" and node.object is not None):
            raise Unsupported(f"Texture Coordinate {out}")
        return self.emit(("attribute", names[out])), "vector"

    def _ShaderNodeUVMap(self, node, out, groups):
        if getattr(node, "from_instancer", False):
            raise Unsupported("UV Map from the instancer")
        return self.emit(("attribute", "uv:" + node.uv_map)), "vector"

    def _ShaderNodeVertexColor(self, node, out, groups):
        if out != "Color":
            raise Unsupported("Color Attribute alpha")
        return self.emit(("attribute", "color:" + node.layer_name)), "colour"

    def _ShaderNodeAttribute(self, node, out, groups):
        if node.attribute_type != "GEOMETRY" or out not in ("Color", "Vector"):
            raise Unsupported(f"Attribute {node.attribute_type.lower()} {out}")
        # Which kind the name is decided at mesh export (a UV map or a colour attribute).
        return self.emit(("attribute", "any:" + node.attribute_name)), "colour"

    def _ShaderNodeMapping(self, node, out, groups):
        vector = self.input(node.inputs["Vector"], groups, "vector")
        args = []
        for name in ("Location", "Rotation", "Scale"):
            sock = node.inputs.get(name)
            if sock is None or not sock.enabled:
                args.append(self.const((1.0, 1.0, 1.0) if name == "Scale" else (0.0, 0.0, 0.0)))
            else:
                args.append(self.input(sock, groups, "vector"))
        return self.emit(("mapping", node.vector_type, vector, *args)), "vector"

    def _ShaderNodeTexImage(self, node, out, groups):
        if node.projection != "FLAT":
            raise Unsupported(f"Image Texture {node.projection.lower()} projection")
        if out != "Color":
            raise Unsupported("Image Texture alpha")
        image = node.image
        rgb = None if image is None else image_rgb(image, self.warnings, self.user)
        if rgb is None:  # no image, or no pixels: Cycles' missing-texture magenta
            return self.const((1.0, 0.0, 1.0)), "colour"
        texels, encoding = rgb
        vector = self.input(node.inputs["Vector"], groups, "vector", "uv:")
        self.images.append({"image": texels, "interpolation": _interp(node),
                            "extension": _extension(node), "encoding": encoding})  # fmt: skip
        return self.emit(("image", len(self.images) - 1, vector)), "colour"

    def _ShaderNodeTexChecker(self, node, out, groups):
        vector = self.input(node.inputs["Vector"], groups, "vector", "generated")
        c1 = self.input(node.inputs["Color1"], groups, "colour")
        c2 = self.input(node.inputs["Color2"], groups, "colour")
        scale = self.input(node.inputs["Scale"], groups, "value")
        reg = self.emit(("checker", vector, c1, c2, scale))
        if out == "Fac":
            one, zero = self.const((1.0, 1.0, 1.0)), self.const((0.0, 0.0, 0.0))
            return self.emit(
                ("luminance", self.emit(("checker", vector, one, zero, scale)))
            ), "value"
        return reg, "colour"

    def _ShaderNodeTexNoise(self, node, out, groups):
        if node.noise_dimensions != "3D" or getattr(node, "noise_type", "FBM") != "FBM":
            raise Unsupported(f"Noise Texture {node.noise_dimensions} "
                              f"{getattr(node, 'noise_type', 'FBM').title()}")  # fmt: skip
        if self.resolve(node.inputs["Detail"], groups)[0] is not None:
            raise Unsupported("Noise Texture with a linked Detail")
        vector = self.input(node.inputs["Vector"], groups, "vector", "generated")
        regs = [self.input(node.inputs[name], groups, "value")
                for name in ("Scale", "Roughness", "Lacunarity", "Distortion")]  # fmt: skip
        detail = float(node.inputs["Detail"].default_value)
        output = "color" if out == "Color" else "fac"
        op = ("noise", vector, regs[0], detail, *regs[1:], bool(node.normalize), output)
        return self.emit(op), "colour" if output == "color" else "value"

    def _ShaderNodeTexVoronoi(self, node, out, groups):
        if (node.voronoi_dimensions != "3D" or node.feature != "F1"
                or node.distance != "EUCLIDEAN" or getattr(node, "normalize", False)):  # fmt: skip
            raise Unsupported(f"Voronoi Texture {node.voronoi_dimensions} {node.feature} "
                              f"{node.distance.title()}")  # fmt: skip
        detail = node.inputs.get("Detail")
        if detail is not None and (self.resolve(detail, groups)[0] is not None
                                   or detail.default_value != 0):  # fmt: skip
            raise Unsupported("Voronoi Texture with Detail")
        if out not in ("Distance", "Color", "Position"):
            raise Unsupported(f"Voronoi Texture {out}")
        vector = self.input(node.inputs["Vector"], groups, "vector", "generated")
        scale = self.input(node.inputs["Scale"], groups, "value")
        randomness = self.input(node.inputs["Randomness"], groups, "value")
        op = ("voronoi", vector, scale, randomness, out.lower())
        return self.emit(op), {"Distance": "value", "Color": "colour"}.get(out, "vector")

    def _ShaderNodeTexGradient(self, node, out, groups):
        if node.gradient_type not in GRADIENT_KINDS:
            raise Unsupported(f"Gradient Texture {node.gradient_type.title()}")
        vector = self.input(node.inputs["Vector"], groups, "vector", "generated")
        value = self.emit(("gradient", vector, node.gradient_type))
        return (value, "value") if out == "Fac" else (self.emit(("grey", value)), "colour")

    def _ShaderNodeHueSaturation(self, node, out, groups):
        args = [self.input(node.inputs[name], groups, "value")
                for name in ("Fac", "Hue", "Saturation", "Value")]  # fmt: skip
        colour = self.input(node.inputs["Color"], groups, "colour")
        return self.emit(("hsv", colour, *args)), "colour"

    def _ShaderNodeBrightContrast(self, node, out, groups):
        colour = self.input(node.inputs["Color"], groups, "colour")
        bright = self.input(node.inputs["Bright"], groups, "value")
        contrast = self.input(node.inputs["Contrast"], groups, "value")
        return self.emit(("bright_contrast", colour, bright, contrast)), "colour"

    def _ShaderNodeVectorMath(self, node, out, groups):
        if node.operation not in VECTOR_MATH_OPS:
            raise Unsupported(f"Vector Math {node.operation.title()}")
        vectors = [s for s in node.inputs if s.type == "VECTOR"]
        a, b, c = (self.input(vectors[i], groups, "vector") for i in range(3))
        # Unavailable sockets are not found by name: look for it among all.
        scale_socket = next((s for s in node.inputs if s.identifier == "Scale"), None)
        scale = (self.const(1.0) if scale_socket is None
                 else self.input(scale_socket, groups, "value"))  # fmt: skip
        output = "value" if out == "Value" else "vector"
        op = ("vector_math", node.operation, a, b, c, scale, output)
        return self.emit(op), output

    def _ShaderNodeMix(self, node, out, groups):
        if node.data_type != "RGBA":
            raise Unsupported(f"Mix ({node.data_type.lower()})")
        if node.blend_type not in MIX_BLENDS:
            raise Unsupported(f"Mix blend {node.blend_type.title()}")
        sockets = [s for s in node.inputs if s.enabled]
        fac = self.input(sockets[0], groups, "value")
        a = self.input(sockets[1], groups, "colour")
        b = self.input(sockets[2], groups, "colour")
        if node.clamp_factor is False:
            raise Unsupported("Mix without Clamp Factor")
        return self.emit(("mix", node.blend_type, fac, a, b, bool(node.clamp_result))), "colour"

    def _ShaderNodeMixRGB(self, node, out, groups):
        if node.blend_type not in MIX_BLENDS:
            raise Unsupported(f"Mix blend {node.blend_type.title()}")
        fac = self.input(node.inputs["Fac"], groups, "value")
        a = self.input(node.inputs["Color1"], groups, "colour")
        b = self.input(node.inputs["Color2"], groups, "colour")
        return self.emit(("mix", node.blend_type, fac, a, b, bool(node.use_clamp))), "colour"

    def _ShaderNodeMath(self, node, out, groups):
        if node.operation not in MATH_OPS:
            raise Unsupported(f"Math {node.operation.title()}")
        a, b, c = (self.input(node.inputs[i], groups, "value") for i in range(3))
        return self.emit(("math", node.operation, a, b, c, bool(node.use_clamp))), "value"

    def _ShaderNodeInvert(self, node, out, groups):
        fac = self.input(node.inputs["Fac"], groups, "value")
        colour = self.input(node.inputs["Color"], groups, "colour")
        return self.emit(("invert", fac, colour)), "colour"

    def _ShaderNodeGamma(self, node, out, groups):
        colour = self.input(node.inputs["Color"], groups, "colour")
        gamma = self.input(node.inputs["Gamma"], groups, "value")
        return self.emit(("gamma", colour, gamma)), "colour"

    def _ShaderNodeValToRGB(self, node, out, groups):
        ramp = node.color_ramp
        if ramp.interpolation not in RAMP_INTERPOLATIONS or ramp.color_mode != "RGB":
            raise Unsupported(f"Color Ramp {ramp.interpolation.title()}")
        if out != "Color":
            raise Unsupported("Color Ramp alpha")
        fac = self.input(node.inputs["Fac"], groups, "value")
        stops = sorted(ramp.elements, key=lambda e: e.position)
        positions = tuple(float(e.position) for e in stops)
        colours = tuple(tuple(float(x) for x in e.color[:3]) for e in stops)
        return self.emit(("ramp", fac, positions, colours, ramp.interpolation)), "colour"

    def _ShaderNodeNormalMap(self, node, out, groups):
        if node.space != "TANGENT":
            raise Unsupported(f"Normal Map in {node.space.lower()} space")
        colour = self.input(node.inputs["Color"], groups, "colour")
        strength = self.input(node.inputs["Strength"], groups, "value")
        return self.emit(("normal_map", colour, strength, "tangent:" + node.uv_map)), "vector"

    def _ShaderNodeBump(self, node, out, groups):
        height_socket = node.inputs["Height"]
        link, inner, _ = self.resolve(height_socket, groups)
        if link is None:  # a constant height: the normal it is given, unchanged
            return self.input(node.inputs["Normal"], groups, "vector", "@normal"), "vector"
        sub = TextureBuilder(self.resolve, self.user)
        height = {"ops": sub.ops, "images": sub.images,
                  "output": sub.input(height_socket, groups, "value")}  # fmt: skip
        strength = self.input(node.inputs["Strength"], groups, "value")
        distance = self.input(node.inputs["Distance"], groups, "value")
        normal_link = self.resolve(node.inputs["Normal"], groups)[0]
        normal = -1 if normal_link is None else self.input(node.inputs["Normal"], groups, "vector")
        op = ("bump", height, strength, distance, bool(node.invert), normal)
        return self.emit(op), "vector"

    def _separate(self, node, out, groups, axes):
        vec = self.input(node.inputs[0], groups, "vector")
        return self.emit(("separate", vec, axes.index(out))), "value"

    def _ShaderNodeSeparateXYZ(self, node, out, groups):
        return self._separate(node, out, groups, ("X", "Y", "Z"))

    def _ShaderNodeSeparateColor(self, node, out, groups):
        if node.mode != "RGB":
            raise Unsupported(f"Separate Color {node.mode}")
        return self._separate(node, out, groups, ("Red", "Green", "Blue"))

    def _combine(self, node, groups, kind):
        x, y, z = (self.input(node.inputs[i], groups, "value") for i in range(3))
        return self.emit(("combine", x, y, z)), kind

    def _ShaderNodeCombineXYZ(self, node, out, groups):
        return self._combine(node, groups, "vector")

    def _ShaderNodeCombineColor(self, node, out, groups):
        if node.mode != "RGB":
            raise Unsupported(f"Combine Color {node.mode}")
        return self._combine(node, groups, "colour")
