"""Blender materials -> the kernel's material table (diffuse or mirror, plus two-sided emission).

The active Cycles output's Surface is evaluated into a `Closure`: weighted diffuse and mirror
albedos plus emitted radiance, combined linearly through Mix and Add shaders (a mix of
Lambertian lobes is a Lambertian lobe with the mixed albedo, so that part is exact). Fallbacks
follow Cycles (blender/shader.cpp): no node tree -> `diffuse_color`, an empty slot -> the default
surface, a grey 0.8 diffuse. Everything the kernel cannot model (textures, rough glossy, glass,
SSS, ...) becomes its closest modelled equivalent and one warning naming the material.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ...kernel import MATERIAL_DIFFUSE, MATERIAL_MIRROR, Materials
from .report import ExportWarnings

DEFAULT_GREY = (0.8, 0.8, 0.8)  # Cycles' default surface (scene/shader.cpp: diffuse 0.8)
DEFAULT_NAME = "Default surface"
# GGX roughness up to this value renders closer to a mirror than to a diffuse surface
# (alpha = roughness^2 <= 0.09, a lobe a few degrees wide); above it, diffuse is closer.
MIRROR_ROUGHNESS = 0.3
MAX_DEPTH = 64  # node chains deeper than this are cyclic or pathological


@dataclass
class Closure:
    """A linear combination of the lobes the kernel models, in Cycles' units."""

    diffuse: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mirror: np.ndarray = field(default_factory=lambda: np.zeros(3))
    emission: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def scaled(self, w: float) -> Closure:
        return Closure(self.diffuse * w, self.mirror * w, self.emission * w)

    def __add__(self, other: Closure) -> Closure:
        return Closure(
            self.diffuse + other.diffuse,
            self.mirror + other.mirror,
            self.emission + other.emission,
        )


def _rgb(value) -> np.ndarray:
    v = np.asarray(tuple(value), np.float64).ravel()
    return np.full(3, float(v[0])) if v.size == 1 else v[:3].copy()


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


class NodeEvaluator:
    """Evaluates a shader node tree's output into a Closure, collecting what it approximates."""

    def __init__(self) -> None:
        self.notes: list[str] = []

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    # ---- constant inputs ---------------------------------------------------------------------
    def value(self, node, name: str, default=0.0):
        """The constant value of input `name`: its own value, or an RGB/Value node's output.

        Anything else that drives it (textures, math, light paths) is not modelled; the socket's
        unlinked value stands in for it and a note says so."""
        sock = node.inputs.get(name)
        if sock is None:
            return default
        link = active_link(sock)
        if link is None:
            return sock.default_value
        src = link.from_node
        if src.bl_idname in ("ShaderNodeRGB", "ShaderNodeValue"):
            return link.from_socket.default_value
        self.note(
            f"{node.name} input '{name}' driven by {src.bl_label} is not modelled "
            "(its own value is used)"
        )
        return sock.default_value

    def colour(self, node, name: str, default=DEFAULT_GREY) -> np.ndarray:
        return _rgb(self.value(node, name, default))

    def scalar(self, node, name: str, default=0.0) -> float:
        v = self.value(node, name, default)
        return float(v if np.isscalar(v) else tuple(v)[0])

    # ---- closures ----------------------------------------------------------------------------
    def surface(self, socket, depth: int = 0) -> Closure:
        """Closure arriving at a shader input socket (black when nothing is connected)."""
        link = active_link(socket)
        if link is None or depth > MAX_DEPTH:
            return Closure()
        node = link.from_node
        if node.mute:
            self.note(f"muted node {node.name} renders nothing")
            return Closure()
        handler = _HANDLERS.get(node.bl_idname, NodeEvaluator._other)
        return handler(self, node, depth)

    def _diffuse(self, node, depth: int) -> Closure:
        if self.scalar(node, "Roughness") > 0:
            self.note("Diffuse BSDF roughness (Oren-Nayar) approximated as Lambertian")
        return Closure(diffuse=self.colour(node, "Color"))

    def _emission(self, node, depth: int) -> Closure:
        return Closure(emission=self.colour(node, "Color") * self.scalar(node, "Strength", 1.0))

    def _glossy(self, node, depth: int) -> Closure:
        key = "Color" if "Color" in node.inputs else "Base Color"
        return self._specular(node, self.colour(node, key), self.scalar(node, "Roughness"))

    def _specular(self, node, colour: np.ndarray, roughness: float) -> Closure:
        """A metal or glossy lobe: an ideal mirror when (nearly) smooth, else diffuse."""
        if roughness <= 0.0:
            return Closure(mirror=colour)
        if roughness <= MIRROR_ROUGHNESS:
            self.note(f"{node.bl_label} roughness {roughness:.3g} approximated as a mirror")
            return Closure(mirror=colour)
        self.note(f"{node.bl_label} roughness {roughness:.3g} approximated as diffuse")
        return Closure(diffuse=colour)

    def _principled(self, node, depth: int) -> Closure:
        """Principled BSDF (Cycles closure/bsdf_principled): metallic, transmission and
        dielectric base; emission colour x strength. Coat, sheen, SSS and the dielectric
        specular layer are not modelled."""
        base = self.colour(node, "Base Color")
        metallic = float(np.clip(self.scalar(node, "Metallic"), 0.0, 1.0))
        transmission = float(np.clip(self.scalar(node, "Transmission Weight"), 0.0, 1.0))
        roughness = self.scalar(node, "Roughness", 0.5)
        out = Closure(
            emission=self.colour(node, "Emission Color", (0, 0, 0))
            * self.scalar(node, "Emission Strength")
        )
        if metallic > 0:
            out = out + self._specular(node, base, roughness).scaled(metallic)
        dielectric = 1.0 - metallic
        if dielectric > 0 and transmission > 0:
            self.note("Principled BSDF transmission (glass) approximated as diffuse")
        if dielectric > 0:
            out = out + Closure(diffuse=base * dielectric)
            # IOR 1 or a zero specular level has no dielectric reflection to lose.
            specular = self.scalar(node, "Specular IOR Level", 0.5)
            if specular > 0 and self.scalar(node, "IOR", 1.5) != 1.0:
                self.note("Principled BSDF specular layer not modelled (diffuse base only)")
        for name, what in (
            ("Coat Weight", "coat"),
            ("Sheen Weight", "sheen"),
            ("Subsurface Weight", "subsurface scattering"),
        ):
            if self.scalar(node, name) > 0:
                self.note(f"Principled BSDF {what} not modelled")
        if self.scalar(node, "Alpha", 1.0) < 1.0:
            self.note("Principled BSDF alpha (transparency) not modelled: rendered opaque")
        return out

    def _mix(self, node, depth: int) -> Closure:
        fac = float(np.clip(self.scalar(node, "Fac", 0.5), 0.0, 1.0))
        a = self.surface(node.inputs[1], depth + 1)
        b = self.surface(node.inputs[2], depth + 1)
        return a.scaled(1.0 - fac) + b.scaled(fac)

    def _add(self, node, depth: int) -> Closure:
        return self.surface(node.inputs[0], depth + 1) + self.surface(node.inputs[1], depth + 1)

    def _holdout(self, node, depth: int) -> Closure:
        self.note("Holdout not modelled: rendered black")
        return Closure()

    def _other(self, node, depth: int) -> Closure:
        """Any other shader: a diffuse surface of its colour (or grey 0.8)."""
        for key in ("Color", "Base Color"):
            if key in node.inputs and node.inputs[key].type == "RGBA":
                colour = self.colour(node, key)
                break
        else:
            colour = np.array(DEFAULT_GREY)
        self.note(f"{node.bl_label} approximated as diffuse")
        return Closure(diffuse=colour)


_HANDLERS = {
    "ShaderNodeBsdfDiffuse": NodeEvaluator._diffuse,
    "ShaderNodeEmission": NodeEvaluator._emission,
    "ShaderNodeBsdfPrincipled": NodeEvaluator._principled,
    "ShaderNodeBsdfAnisotropic": NodeEvaluator._glossy,  # the Glossy BSDF since 4.0
    "ShaderNodeBsdfGlossy": NodeEvaluator._glossy,
    "ShaderNodeBsdfMetallic": NodeEvaluator._glossy,
    "ShaderNodeMixShader": NodeEvaluator._mix,
    "ShaderNodeAddShader": NodeEvaluator._add,
    "ShaderNodeHoldout": NodeEvaluator._holdout,
}


def uses_node_tree(idblock) -> bool:
    """Whether a material or world renders through its node tree (always, from Blender 5.0:
    `use_nodes` is deprecated there and reading it warns)."""
    if idblock.node_tree is None:
        return False
    if bpy.app.version >= (5, 0, 0):
        return True
    return bool(idblock.use_nodes)


def evaluate_material(material) -> tuple[int, np.ndarray, np.ndarray, list[str]]:
    """(kind, albedo (3,), emission (3,), notes) for one Blender material."""
    ev = NodeEvaluator()
    if not uses_node_tree(material):
        closure = Closure(diffuse=_rgb(material.diffuse_color))
    else:
        # A node tree without an output, or with nothing in Surface, renders black in Cycles
        # (checked with bpy 5.3), not as diffuse_color.
        output = material.node_tree.get_output_node("CYCLES")
        surface = None if output is None else output.inputs["Surface"]
        if surface is None or active_link(surface) is None:
            ev.note(_no_surface_note(output))
            closure = Closure()
        else:
            closure = ev.surface(surface)
    kind, albedo = _single_lobe(closure, ev)
    emission = np.maximum(closure.emission, 0.0)
    if not np.isfinite(emission).all():
        ev.note("non-finite emission set to black")
        emission = np.where(np.isfinite(emission), emission, 0.0)
    return kind, albedo, emission, ev.notes


def _no_surface_note(output) -> str:
    """What a material without a surface shader looks like in Ember, and in Cycles: black
    either way, unless a volume shader is connected; Cycles then makes the surface
    transparent and renders the volume (checked with bpy 5.3), which Ember does not model."""
    volume = None if output is None else output.inputs.get("Volume")
    if volume is not None and active_link(volume) is not None:
        return (
            "volume shaders are not modelled: renders as an opaque black surface "
            "(Cycles renders the volume behind a transparent surface)"
        )
    return "no surface shader connected: renders black, as in Cycles"


def _single_lobe(closure: Closure, ev: NodeEvaluator) -> tuple[int, np.ndarray]:
    """The kernel has one lobe per material: keep the heavier one, fold the other's albedo in
    (reflected energy is preserved; the lobe shape of the lighter one is lost)."""
    diffuse = np.maximum(np.nan_to_num(closure.diffuse), 0.0)
    mirror = np.maximum(np.nan_to_num(closure.mirror), 0.0)
    kind = MATERIAL_MIRROR if mirror.sum() > diffuse.sum() else MATERIAL_DIFFUSE
    if diffuse.sum() > 0 and mirror.sum() > 0:
        name = "a mirror" if kind == MATERIAL_MIRROR else "diffuse"
        ev.note(f"mix of diffuse and mirror lobes approximated as {name}")
    albedo = diffuse + mirror
    if (albedo > 1.0).any():
        ev.note(f"albedo {np.round(albedo, 3).tolist()} clamped to [0, 1]")
        albedo = np.minimum(albedo, 1.0)
    return kind, albedo


class MaterialTable:
    """Rows of the kernel's material table, one per distinct Blender material used."""

    def __init__(self, warnings: ExportWarnings) -> None:
        self.warnings = warnings
        self.kind: list[int] = []
        self.albedo: list[np.ndarray] = []
        self.emission: list[np.ndarray] = []
        self.names: list[str] = []
        self.notes: list[list[str]] = []
        self._rows: dict[int, int] = {}

    def _append(self, name: str, kind: int, albedo, emission, notes: list[str]) -> int:
        self.kind.append(kind)
        self.albedo.append(np.asarray(albedo, np.float64))
        self.emission.append(np.asarray(emission, np.float64))
        self.names.append(name)
        self.notes.append(notes)
        return len(self.kind) - 1

    def row(self, material) -> int:
        """Row of a Blender material (None -> the default grey surface)."""
        key = 0 if material is None else material.original.as_pointer()
        if key not in self._rows:
            if material is None:
                self._rows[key] = self._append(
                    DEFAULT_NAME, MATERIAL_DIFFUSE, DEFAULT_GREY, (0, 0, 0), []
                )
            else:
                kind, albedo, emission, notes = evaluate_material(material)
                self._rows[key] = self._append(material.name, kind, albedo, emission, notes)
        return self._rows[key]

    def used_by(self, rows, user: str) -> None:
        """Record that object `user` renders with material rows `rows` (for the warnings)."""
        for r in rows:
            for note in self.notes[r]:
                self.warnings.add_material_note(note, self.names[r], user)

    def build(self) -> Materials:
        if not self.kind:
            self.row(None)  # the kernel wants a non-empty table even for a scene without meshes
        return Materials(
            np.array(self.kind, np.int8),
            np.array(self.albedo),
            np.array(self.emission),
            tuple(self.names),
        )
