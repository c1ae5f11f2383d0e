"""Blender shader node trees -> sums of closures, as Cycles builds them (kernel/svm/closure.h).

A tree's Surface evaluates to a `ShaderSum`: closure rows in the kernel's terms
(kernel.scene.Closures) plus emitted radiance. Mix Shader takes (1 - f) of its first input and
f of its second, f a constant or a view-dependent factor (Fresnel, Layer Weight), which each
closure carries along; Add Shader sums; node groups (any depth) and reroutes are looked
through. Inputs are constants (their own values, RGB and Value nodes, group inputs), or
texture programs where texture and utility nodes drive them (texture_graph.py): a Base Color
or Color (the closure's weight per point), a Roughness (its width per point), an emission
colour, and a Normal fed by a Normal Map or a Bump. Where a node there is not one the programs
model, Cycles bakes that input to the mesh's corners (surface_bake.py); other inputs driven by
nodes, and inputs inside node groups, use the socket's own value. A note says which. Normal inputs
left unlinked, or fed by a Bump of constant height or a Normal Map of the default colour, are
the shading normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...kernel import shaders
from ...kernel.scene import (
    CLOSURE_DIFFUSE,
    VIEW_FRESNEL,
    VIEW_INVERT,
    VIEW_LAYER_FACING,
    VIEW_LAYER_FRESNEL,
    VIEW_NONE,
    VIEW_SLOTS,
)
from ...kernel.shaders import WEIGHT_CUTOFF
from .surface_bake import attribute_name
from .texture_graph import TextureBuilder, Unsupported

DEFAULT_GREY = (0.8, 0.8, 0.8)  # Cycles' default surface (scene/shader.cpp: diffuse 0.8)
MAX_DEPTH = 64  # node chains deeper than this are cyclic or pathological
CONSTANT_SOURCES = ("ShaderNodeRGB", "ShaderNodeValue")

# Notes: each is one line of the export's warnings, naming every material that has it.
NOTE_APPROXIMATED = (
    "Principled BSDF sheen, subsurface scattering, thin film and thin walls are approximated "
    "(sheen and thin film left out, subsurface scattering as diffuse, thin walls as solid)"
)
NOTE_DISTRIBUTION = "Beckmann and Ashikhmin-Shirley distributions approximated as GGX"
NOTE_OREN_NAYAR = "diffuse roughness (Oren-Nayar) approximated as Lambertian"
NOTE_VIEW_EMISSION = "view-dependent Mix factors on emission taken at normal incidence"
NOTE_COAT_EMISSION = "emission under a Principled coat attenuated as at normal incidence"
NOTE_MIXED_EMISSION = ("a textured emission added to other emission: the texture multiplies "
                       "their sum")  # fmt: skip
NOTE_TOO_MANY_VIEWS = "more than two view-dependent Mix factors on one shader: the rest taken "
NOTE_TOO_MANY_VIEWS += "at normal incidence"
NOTE_TANGENT = "anisotropy along a custom Tangent input approximated along the default tangent"
NOTE_TEXTURED_BASE = ("a textured Base Color on a metallic or transmissive Principled BSDF is "
                      "not modelled yet (the socket's own value is used)")  # fmt: skip


def _rgb(value) -> np.ndarray:
    v = np.asarray(tuple(value) if not np.isscalar(value) else (value,), np.float64).ravel()
    return np.full(3, float(v[0])) if v.size == 1 else v[:3].copy()


def _rows(rows: list[dict]) -> list[dict]:
    """Closure rows as kernel/shaders.py makes them, with array weights and view slots."""
    out = []
    for r in rows:
        r = {**r, "weight": np.asarray(r["weight"], np.float64) * np.ones(3)}
        r.setdefault("view_kind", [VIEW_NONE] * VIEW_SLOTS)
        r.setdefault("view_param", [0.0] * VIEW_SLOTS)
        out.append(r)
    return out


def _with_normal(rows: list[dict], program: dict | None, skip: int | None = None) -> list[dict]:
    """Rows shaded with the normal `program` computes (all but row `skip`), when there is one."""
    if program is None:
        return rows
    return [r if i == skip else {**r, "normal_program": program} for i, r in enumerate(rows)]


def _textured(rows: list[dict], program: dict) -> list[dict]:
    """Rows whose weight is multiplied by the program's colour at each shading point."""
    return [{**r, "program": program} for r in rows]


def normal_incidence(kind: int, param: float) -> float:
    """A view factor's value looking straight down the normal, from the front."""
    base = kind % VIEW_INVERT
    if base == VIEW_FRESNEL:
        f = ((param - 1) / (param + 1)) ** 2
    elif base == VIEW_LAYER_FRESNEL:
        eta = 1 / max(1 - param, 1e-5)
        f = ((eta - 1) / (eta + 1)) ** 2
    elif base == VIEW_LAYER_FACING:
        f = 0.0
    else:
        return 1.0
    return 1 - f if kind >= VIEW_INVERT else f


@dataclass
class ShaderSum:
    """Closure rows and emitted radiance, in Cycles' units."""

    rows: list[dict] = field(default_factory=list)
    emission: np.ndarray = field(default_factory=lambda: np.zeros(3))
    notes: set[str] = field(default_factory=set)
    emission_program: dict | None = None  # a texture multiplying `emission` point by point

    def scaled(self, w, view: tuple[int, float] | None = None) -> ShaderSum:
        """Every closure and the emission times w (a number or an RGB), and times a view
        factor (kind, parameter) when given."""
        rows = []
        notes = set(self.notes)
        for r in self.rows:
            r = {**r, "weight": r["weight"] * w}
            if view is not None:
                r = _with_view(r, view, notes)
            rows.append(r)
        emission = self.emission * w
        if view is not None and emission.any():
            emission = emission * normal_incidence(*view)
            notes.add(NOTE_VIEW_EMISSION)
        return ShaderSum(rows, emission, notes, self.emission_program)

    def __add__(self, other: ShaderSum) -> ShaderSum:
        notes = self.notes | other.notes
        programs = [s.emission_program for s in (self, other) if s.emission_program is not None]
        if programs and (len(programs) > 1 or self.emission.any() and other.emission.any()):
            notes.add(NOTE_MIXED_EMISSION)
        return ShaderSum(self.rows + other.rows, self.emission + other.emission, notes,
                         programs[0] if programs else None)  # fmt: skip


def _with_view(r: dict, view: tuple[int, float], notes: set) -> dict:
    kinds, params = list(r["view_kind"]), list(r["view_param"])
    if VIEW_NONE in kinds:
        slot = kinds.index(VIEW_NONE)
        kinds[slot], params[slot] = view
        return {**r, "view_kind": kinds, "view_param": params}
    notes.add(NOTE_TOO_MANY_VIEWS)
    return {**r, "weight": r["weight"] * normal_incidence(*view)}


def active_link(socket):
    """The link feeding an input socket, skipping reroutes; None when unlinked or muted."""
    for _ in range(MAX_DEPTH):
        links = [lk for lk in socket.links if lk.is_valid and not lk.is_muted]
        if not links:
            return None
        link = links[0]
        if link.from_node.bl_idname != "NodeReroute":
            return link
        socket = link.from_node.inputs[0]
    return None


def group_output(tree):
    """A node group's active Group Output node (or its first one)."""
    outputs = [n for n in tree.nodes if n.bl_idname == "NodeGroupOutput"]
    active = [n for n in outputs if getattr(n, "is_active_output", False)]
    return (active or outputs or [None])[0]


def resolve(socket, groups: tuple):
    """(link, groups) of the node output an input socket really reads, through reroutes and
    node groups (into a group's output, out of a Group Input to the enclosing group node's
    own input); (None, groups, socket) when it reads its own value: then `socket` is the one
    whose default value applies."""
    for _ in range(MAX_DEPTH):
        link = active_link(socket)
        if link is None:
            return None, groups, socket
        node = link.from_node
        if node.bl_idname == "NodeGroupInput":
            if not groups:
                return None, groups, socket
            outer = groups[-1]
            socket, groups = outer.inputs[link.from_socket.identifier], groups[:-1]
            continue
        if node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None:
            out = group_output(node.node_tree)
            if out is None:
                return None, groups, socket
            socket, groups = out.inputs[link.from_socket.identifier], (*groups, node)
            continue
        return link, groups, socket
    return None, groups, socket


class NodeEvaluator:
    """Evaluates shader node trees into ShaderSums, collecting what it approximates."""

    def __init__(self, material=None, bake_inputs: bool = True) -> None:
        self.notes: list[str] = []
        self.material = material  # the bpy Material evaluated (bakes need it), or None
        self.bake_inputs = bake_inputs and material is not None
        self.user = "" if material is None else material.name  # for image warnings
        self.programs: list[dict] = []  # texture programs built (rows carry them as "program")

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    # ---- constant inputs ---------------------------------------------------------------------
    def value(self, node, name: str, groups: tuple = (), default=0.0):
        """The constant value of input `name` of `node` (see the module docstring)."""
        sock = node.inputs.get(name)
        if sock is None:
            return default
        link, _, own = resolve(sock, groups)
        if link is None:
            return own.default_value if hasattr(own, "default_value") else default
        src = link.from_node
        if src.bl_idname in CONSTANT_SOURCES:
            return link.from_socket.default_value
        self.note(f"{src.bl_label} not modelled: the inputs it drives use their own values")
        return sock.default_value if hasattr(sock, "default_value") else default

    def texture(self, node, name: str, groups: tuple = ()) -> dict | None:
        """The texture program computing input `name` when texture or utility nodes drive it
        (texture_graph.py), else None (also when a node there is not modelled: then a note,
        and the input's own value stands in)."""
        sock = node.inputs.get(name)
        if sock is None:
            return None
        link, _, _ = resolve(sock, groups)
        if link is None or link.from_node.bl_idname in CONSTANT_SOURCES:
            return None
        try:
            program = TextureBuilder(resolve, self.user).build(sock, groups)
        except Unsupported as exc:
            program = self._bake_program(node, sock, link, groups, str(exc))
            if program is None:
                return None
        self.programs.append(program)
        return program

    def _bake_program(self, node, sock, link, groups: tuple, what: str) -> dict | None:
        """A program reading the input baked by Cycles to the mesh's corners (surface_bake.py),
        for an input of the material's own tree; None (and a note) inside a node group, for a
        Normal input, or without a material to bake."""
        direct = link.to_node.as_pointer() == node.as_pointer()
        if groups or not self.bake_inputs or sock.type == "VECTOR" or not direct:
            self.note(f"{what} not modelled: the inputs it drives use their own values")
            return None
        self.note(f"{what} not modelled: baked by Cycles to the mesh's corners (detail finer "
                  "than the mesh is lost)")  # fmt: skip
        name = attribute_name(self.material.name, node.name, sock.identifier)
        default = getattr(sock, "default_value", 0.0)
        default = (default,) * 3 if np.isscalar(default) else tuple(default)[:3]
        spec = {"material": self.material, "node": node.name, "input": sock.identifier,
                "default": tuple(float(x) for x in default)}  # fmt: skip
        return {"ops": [("attribute", name)], "images": [], "output": 0, "bake": spec}

    def colour(self, node, name: str, groups: tuple = (), default=DEFAULT_GREY) -> np.ndarray:
        return _rgb(self.value(node, name, groups, default))

    def scalar(self, node, name: str, groups: tuple = (), default=0.0) -> float:
        v = self.value(node, name, groups, default)
        return float(v if np.isscalar(v) else tuple(v)[0])

    def check_normal(self, node, name: str, groups: tuple) -> dict | None:
        """The program of a Normal-like input that perturbs the shading normal (a Normal Map or
        a Bump, texture_graph.py), or None: unlinked, Geometry > Normal, a Bump of constant
        height, a Normal Map of the default colour; or not modelled (then a note)."""
        sock = node.inputs.get(name)
        if sock is None:
            return None
        link, inner, _ = resolve(sock, groups)
        if link is None:
            return None
        src = link.from_node
        if src.bl_idname == "ShaderNodeBump" and resolve(src.inputs["Height"], inner)[0] is None:
            return self.check_normal(src, "Normal", inner)
        if src.bl_idname == "ShaderNodeNormalMap":
            colour, _, _ = resolve(src.inputs["Color"], inner)
            flat = colour is None and np.allclose(self.colour(src, "Color", inner), (0.5, 0.5, 1))
            if flat or self.scalar(src, "Strength", inner, 1.0) == 0:
                return None
        if src.bl_idname == "ShaderNodeNewGeometry" and link.from_socket.name == "Normal":
            return None
        return self.texture(node, name, groups)

    # ---- closures ----------------------------------------------------------------------------
    def surface(self, socket, groups: tuple = (), depth: int = 0) -> ShaderSum:
        """The ShaderSum arriving at a shader input socket (nothing when unconnected)."""
        link, inner, _ = resolve(socket, groups)
        if link is None or depth > MAX_DEPTH:
            return ShaderSum()
        node = link.from_node
        if node.mute:
            self.note(f"muted node {node.name} renders nothing")
            return ShaderSum()
        result = HANDLERS.get(node.bl_idname, NodeEvaluator.other)(self, node, inner, depth)
        for text in sorted(result.notes):
            self.note(text)
        return result

    # ---- node kinds (Cycles' svm_node_closure_bsdf) --------------------------------------------
    def multiscatter(self, node) -> bool:
        """Multiscatter GGX (Blender's default) or GGX; other distributions become GGX."""
        dist = getattr(node, "distribution", "MULTI_GGX")
        if dist in ("BECKMANN", "ASHIKHMIN_SHIRLEY") and self.scalar(node, "Roughness") > 0:
            self.note(NOTE_DISTRIBUTION)
        return dist == "MULTI_GGX"

    def diffuse(self, node, groups: tuple, depth: int) -> ShaderSum:
        normal = self.check_normal(node, "Normal", groups)
        if self.scalar(node, "Roughness", groups) > 0:
            self.note(NOTE_OREN_NAYAR)
        program = self.texture(node, "Color", groups)
        if program is not None:
            rows = _textured(shaders.diffuse((1.0, 1.0, 1.0)), program)
        else:
            rows = shaders.diffuse(self.colour(node, "Color", groups))
        return ShaderSum(_rows(_with_normal(rows, normal)))

    def emission(self, node, groups: tuple, depth: int) -> ShaderSum:
        program = self.texture(node, "Color", groups)
        colour = np.ones(3) if program is not None else self.colour(node, "Color", groups)
        rgb = colour * self.scalar(node, "Strength", groups, 1.0)
        return ShaderSum(emission=rgb, emission_program=program)

    def glossy(self, node, groups: tuple, depth: int) -> ShaderSum:
        normal = self.check_normal(node, "Normal", groups)
        self._check_tangent(node, groups, self.scalar(node, "Anisotropy", groups))
        rough = self._roughness_texture(node, groups, self.scalar(node, "Anisotropy", groups))
        rows = shaders.glossy(
            self.colour(node, "Color", groups),
            0.5 if rough is not None else self.scalar(node, "Roughness", groups, 0.5),
            self.scalar(node, "Anisotropy", groups), self.scalar(node, "Rotation", groups),
            self.multiscatter(node),
        )  # fmt: skip
        if rough is not None:
            rows = [{**r, "roughness_program": rough} for r in rows]
        return ShaderSum(_rows(_with_normal(rows, normal)))

    def metallic(self, node, groups: tuple, depth: int) -> ShaderSum:
        normal = self.check_normal(node, "Normal", groups)
        aniso = self.scalar(node, "Anisotropy", groups)
        self._check_tangent(node, groups, aniso)
        if self.scalar(node, "Thin Film Thickness", groups) > 0.1:
            self.note(NOTE_APPROXIMATED)
        rough, rot, ms = (
            self.scalar(node, "Roughness", groups, 0.5),
            self.scalar(node, "Rotation", groups),
            self.multiscatter(node),
        )
        if getattr(node, "fresnel_type", "F82") == "PHYSICAL_CONDUCTOR":
            n, k = self.colour(node, "IOR", groups), self.colour(node, "Extinction", groups)
            return ShaderSum(_rows(_with_normal(shaders.conductor(n, k, rough, aniso, rot, ms),
                                                normal)))  # fmt: skip
        base = self.colour(node, "Base Color", groups)
        tint = self.colour(node, "Edge Tint", groups)
        return ShaderSum(_rows(_with_normal(shaders.metal_f82(base, tint, rough, aniso, rot, ms),
                                            normal)))  # fmt: skip

    def glass(self, node, groups: tuple, depth: int) -> ShaderSum:
        normal = self.check_normal(node, "Normal", groups)
        if self.scalar(node, "Thin Film Thickness", groups) > 0.1:
            self.note(NOTE_APPROXIMATED)
        rows = shaders.glass(
            self.colour(node, "Color", groups), self.scalar(node, "Roughness", groups),
            self.scalar(node, "IOR", groups, 1.5), self.multiscatter(node),
        )  # fmt: skip
        return ShaderSum(_rows(_with_normal(rows, normal)))

    def refraction(self, node, groups: tuple, depth: int) -> ShaderSum:
        normal = self.check_normal(node, "Normal", groups)
        self.multiscatter(node)  # Beckmann, its default, is noted when rough
        rows = shaders.refraction(
            self.colour(node, "Color", groups), self.scalar(node, "Roughness", groups),
            self.scalar(node, "IOR", groups, 1.45),
        )  # fmt: skip
        return ShaderSum(_rows(_with_normal(rows, normal)))

    def translucent(self, node, groups: tuple, depth: int) -> ShaderSum:
        normal = self.check_normal(node, "Normal", groups)
        rows = shaders.translucent(self.colour(node, "Color", groups))
        return ShaderSum(_rows(_with_normal(rows, normal)))

    def transparent(self, node, groups: tuple, depth: int) -> ShaderSum:
        colour = self.colour(node, "Color", groups, (1.0, 1.0, 1.0))
        return ShaderSum(_rows(shaders.transparent(colour)))

    def holdout(self, node, groups: tuple, depth: int) -> ShaderSum:
        return ShaderSum(_rows(shaders.holdout()))

    def mix(self, node, groups: tuple, depth: int) -> ShaderSum:
        a = self.surface(node.inputs[1], groups, depth + 1)
        b = self.surface(node.inputs[2], groups, depth + 1)
        view = self._view_factor(node, groups)
        if view is not None:
            kind, param = view
            return a.scaled(1.0, (kind + VIEW_INVERT, param)) + b.scaled(1.0, view)
        fac = float(np.clip(self.scalar(node, "Fac", groups, 0.5), 0.0, 1.0))
        return a.scaled(1.0 - fac) + b.scaled(fac)

    def _view_factor(self, node, groups: tuple):
        """(VIEW_*, parameter) when the Mix factor comes from a Fresnel or Layer Weight node
        (their own normals unlinked), else None."""
        link, inner, _ = resolve(node.inputs["Fac"], groups)
        if link is None:
            return None
        src, out = link.from_node, link.from_socket.name
        if src.bl_idname == "ShaderNodeFresnel":
            self._view_normal(src, inner)
            return VIEW_FRESNEL, self.scalar(src, "IOR", inner, 1.5)
        if src.bl_idname == "ShaderNodeLayerWeight":
            self._view_normal(src, inner)
            kind = VIEW_LAYER_FRESNEL if out == "Fresnel" else VIEW_LAYER_FACING
            return kind, self.scalar(src, "Blend", inner, 0.5)
        return None

    def _view_normal(self, node, groups: tuple) -> None:
        if self.check_normal(node, "Normal", groups) is not None:
            self.programs.pop()
            self.note(f"a perturbed Normal input of {node.bl_label} is not modelled yet")

    def add(self, node, groups: tuple, depth: int) -> ShaderSum:
        return self.surface(node.inputs[0], groups, depth + 1) + self.surface(
            node.inputs[1], groups, depth + 1
        )

    def _check_tangent(self, node, groups: tuple, anisotropy: float) -> None:
        sock = node.inputs.get("Tangent")
        if anisotropy != 0 and sock is not None and resolve(sock, groups)[0] is not None:
            self.note(NOTE_TANGENT)

    def other(self, node, groups: tuple, depth: int) -> ShaderSum:
        """Any other shader: a diffuse surface of its colour (or grey 0.8)."""
        for key in ("Color", "Base Color"):
            if key in node.inputs and node.inputs[key].type == "RGBA":
                colour = self.colour(node, key, groups)
                break
        else:
            colour = np.array(DEFAULT_GREY)
        self.note(f"{node.bl_label} approximated as diffuse")
        return ShaderSum(_rows(shaders.diffuse(colour)))

    def principled(self, node, groups: tuple, depth: int) -> ShaderSum:
        """The Principled BSDF (kernel/shaders.py builds its closures as Cycles does)."""

        def v(name: str, default=0.0) -> float:
            return self.scalar(node, name, groups, default)

        def c(name: str, default=DEFAULT_GREY) -> np.ndarray:
            return self.colour(node, name, groups, default)

        normal = self.check_normal(node, "Normal", groups)
        if self.check_normal(node, "Coat Normal", groups) is not None:
            self.programs.pop()
            self.note("a Normal Map or Bump on the Coat Normal is not modelled yet")
        self._check_tangent(node, groups, v("Anisotropic"))
        thin_wall = bool(self.value(node, "Thin Wall", groups, False))
        if (v("Sheen Weight") > 1e-5 or v("Subsurface Weight") > 1e-5
                or v("Thin Film Thickness") > 0.1 or thin_wall):  # fmt: skip
            self.note(NOTE_APPROXIMATED)
        if v("Diffuse Roughness") > 0:
            self.note(NOTE_OREN_NAYAR)
        white = (1.0, 1.0, 1.0)
        program = None
        if v("Metallic") <= 0 and v("Transmission Weight") <= 0:
            program = self.texture(node, "Base Color", groups)  # only the diffuse base uses it
            base = np.ones(3) if program is not None else c("Base Color")
        elif self.texture(node, "Base Color", groups) is not None:
            self.programs.pop()
            self.note(NOTE_TEXTURED_BASE)
            base = _rgb(node.inputs["Base Color"].default_value)  # the socket's own value
        else:
            base = c("Base Color")
        rough = self._roughness_texture(node, groups, v("Anisotropic"))
        roughness = 0.5 if rough is not None else v("Roughness", 0.5)
        lit = self.texture(node, "Emission Color", groups) if v("Emission Strength") else None
        args = (
            base, v("Metallic"), roughness, v("IOR", 1.5), v("Alpha", 1.0),
            v("Specular IOR Level", 0.5), c("Specular Tint", white), v("Anisotropic"),
            v("Anisotropic Rotation"), v("Transmission Weight"), v("Coat Weight"),
            v("Coat Roughness", 0.03), v("Coat IOR", 1.5), c("Coat Tint", white),
            (np.ones(3) if lit is not None else c("Emission Color", white))
            * v("Emission Strength"),
            getattr(node, "distribution", "MULTI_GGX") == "MULTI_GGX",
        )  # fmt: skip
        rows, emission = shaders.principled(*args)
        if v("Coat Weight") > 1e-5 and emission.any():
            self.note(NOTE_COAT_EMISSION)
        if program is not None:
            rows = [{**r, "program": program} if r["kind"] == CLOSURE_DIFFUSE else r for r in rows]
        if rough is not None:
            # The rows Roughness sets are those whose widths change with it (metal, glass,
            # specular; not the coat's): found by building the node at another roughness.
            other, _ = shaders.principled(*args[:2], 0.9, *args[3:])
            rows = [{**r, "roughness_program": rough} if r.get("alpha") != o.get("alpha") else r
                    for r, o in zip(rows, other, strict=True)]  # fmt: skip
        coat_row = (1 if v("Alpha", 1.0) < 1 else 0) if v("Coat Weight") > WEIGHT_CUTOFF else None
        return ShaderSum(_rows(_with_normal(rows, normal, coat_row)), emission,
                         emission_program=lit)  # fmt: skip

    def _roughness_texture(self, node, groups: tuple, anisotropy: float) -> dict | None:
        """The program of a textured Roughness input (isotropic lobes only; else a note)."""
        sock = node.inputs.get("Roughness")
        link = None if sock is None else resolve(sock, groups)[0]
        if link is None or link.from_node.bl_idname in CONSTANT_SOURCES:
            return None
        if abs(anisotropy) > 1e-4:
            self.note("a textured Roughness on an anisotropic lobe is not modelled yet")
            return None
        return self.texture(node, "Roughness", groups)


HANDLERS = {
    "ShaderNodeBsdfDiffuse": NodeEvaluator.diffuse,
    "ShaderNodeEmission": NodeEvaluator.emission,
    "ShaderNodeBsdfPrincipled": NodeEvaluator.principled,
    "ShaderNodeBsdfAnisotropic": NodeEvaluator.glossy,  # the Glossy BSDF since 4.0
    "ShaderNodeBsdfGlossy": NodeEvaluator.glossy,
    "ShaderNodeBsdfMetallic": NodeEvaluator.metallic,
    "ShaderNodeBsdfGlass": NodeEvaluator.glass,
    "ShaderNodeBsdfRefraction": NodeEvaluator.refraction,
    "ShaderNodeBsdfTranslucent": NodeEvaluator.translucent,
    "ShaderNodeBsdfTransparent": NodeEvaluator.transparent,
    "ShaderNodeHoldout": NodeEvaluator.holdout,
    "ShaderNodeMixShader": NodeEvaluator.mix,
    "ShaderNodeAddShader": NodeEvaluator.add,
}
