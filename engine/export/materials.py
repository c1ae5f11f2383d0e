"""Blender materials -> the kernel's material table: closures plus two-sided emission.

The active Cycles output's Surface is evaluated into closures the way Cycles builds them
(shader_graph.py, kernel/shaders.py). A material of Lambertian lobes only is a plain
MATERIAL_DIFFUSE row (the mix of Lambertian lobes is one Lambertian lobe of the summed albedo)
and a white smooth mirror a MATERIAL_MIRROR one: scenes made of them run the kernel's fast
paths; everything else is a MATERIAL_CLOSURES row with its closures. Fallbacks follow Cycles
(blender/shader.cpp): no node tree -> `diffuse_color`, an empty slot -> the default surface, a
grey 0.8 diffuse. What the kernel cannot model becomes its closest modelled equivalent and one
note per feature, which the export's warnings gather into one line naming the materials.
"""

from __future__ import annotations

import bpy
import numpy as np

from ...kernel import MATERIAL_DIFFUSE, MATERIAL_MIRROR, Materials
from ...kernel.lobes import SINGULAR_ALPHA2
from ...kernel.scene import (
    CLOSURE_DIFFUSE,
    CLOSURE_GLOSSY,
    FRESNEL_NONE,
    MATERIAL_CLOSURES,
    VIEW_NONE,
    Closures,
)
from ...kernel.shaders import WEIGHT_CUTOFF
from ...kernel.texture_nodes import attribute_names
from .report import ExportWarnings
from .shader_graph import DEFAULT_GREY, NodeEvaluator, ShaderSum, _rgb, active_link

__all__ = ["MaterialTable", "NodeEvaluator", "active_link", "evaluate_material", "uses_node_tree"]

DEFAULT_NAME = "Default surface"
# Texture programs a closure row carries (shader_graph.py) -> the Closures field naming them.
PROGRAM_FIELDS = {
    "program": "texture",
    "roughness_program": "roughness_texture",
    "normal_program": "normal_texture",
}


def uses_node_tree(idblock) -> bool:
    """Whether a material or world renders through its node tree (always, from Blender 5.0:
    `use_nodes` is deprecated there and reading it warns)."""
    if idblock.node_tree is None:
        return False
    if bpy.app.version >= (5, 0, 0):
        return True
    return bool(idblock.use_nodes)


def evaluate_material(material, bake_inputs: bool = True) -> tuple:
    """(kind, albedo (3,), emission (3,), closure rows, notes, emission program or None) for
    one Blender material (`bake_inputs`: see export_scene)."""
    ev = NodeEvaluator(material, bake_inputs)
    if not uses_node_tree(material):
        shader = ShaderSum(emission=np.zeros(3))
        kind, albedo = MATERIAL_DIFFUSE, np.clip(_rgb(material.diffuse_color), 0, 1)
        return kind, albedo, shader.emission, [], ev.notes, None
    # A node tree without an output, or with nothing in Surface, renders black in Cycles
    # (checked with bpy 5.3), not as diffuse_color.
    output = material.node_tree.get_output_node("CYCLES")
    surface = None if output is None else output.inputs["Surface"]
    if surface is None or active_link(surface) is None:
        ev.note(_no_surface_note(output))
        shader = ShaderSum()
    else:
        shader = ev.surface(surface)
    emission = np.maximum(np.nan_to_num(shader.emission, nan=0.0, posinf=0.0), 0.0)
    if not np.isfinite(shader.emission).all():
        ev.note("non-finite emission set to black")
    kind, albedo, rows = _classify(shader.rows, ev)
    lit = shader.emission_program if emission.any() else None
    return kind, albedo, emission, rows, ev.notes, lit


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


def _plain(r: dict) -> bool:
    return all(k == VIEW_NONE for k in r["view_kind"])


def _classify(rows: list[dict], ev: NodeEvaluator) -> tuple[int, np.ndarray, list[dict]]:
    """(kind, albedo, rows): Lambertian lobes only -> MATERIAL_DIFFUSE of their summed albedo
    (clamped to 1, which a sum of lobes may exceed), one white smooth mirror ->
    MATERIAL_MIRROR, anything else MATERIAL_CLOSURES with its rows."""
    rows = _drop_empty([{**r, "weight": np.maximum(np.nan_to_num(r["weight"]), 0.0)}
                        for r in rows])  # fmt: skip
    textured = any(key in r for r in rows for key in PROGRAM_FIELDS)
    if not textured and all(r["kind"] == CLOSURE_DIFFUSE and _plain(r) for r in rows):
        albedo = sum((r["weight"] for r in rows), np.zeros(3))
        if (albedo > 1.0).any():
            ev.note(f"albedo {np.round(albedo, 3).tolist()} clamped to [0, 1]")
            albedo = np.minimum(albedo, 1.0)
        return MATERIAL_DIFFUSE, albedo, []
    if not textured and len(rows) == 1 and _is_mirror(rows[0]):
        return MATERIAL_MIRROR, np.minimum(rows[0]["weight"], 1.0), []
    return MATERIAL_CLOSURES, np.zeros(3), rows


def _drop_empty(rows: list[dict]) -> list[dict]:
    """The rows Cycles would allocate (weight at least WEIGHT_CUTOFF somewhere), each layer's
    span counted again over the kept rows it covered (a dropped layer covers nothing)."""
    keep = [r["weight"].max() >= WEIGHT_CUTOFF for r in rows]
    out = []
    for i, r in enumerate(rows):
        if not keep[i]:
            continue
        span = r.get("layer", 0)
        if span:
            r = {**r, "layer": sum(keep[i + 1 : i + 1 + span])}
        out.append(r)
    return out


def _is_mirror(r: dict) -> bool:
    """A Glossy BSDF of roughness 0: Fresnel 1, a delta lobe (its compensation is 1 there)."""
    alpha = r.get("alpha", (0.0, 0.0))
    return (r["kind"] == CLOSURE_GLOSSY and r.get("fresnel", FRESNEL_NONE) == FRESNEL_NONE
            and alpha[0] * alpha[1] <= SINGULAR_ALPHA2 and _plain(r)
            and (r["weight"] <= 1).all())  # fmt: skip


class MaterialTable:
    """Rows of the kernel's material table, one per distinct Blender material used."""

    def __init__(self, warnings: ExportWarnings, bake_inputs: bool = True) -> None:
        self.warnings = warnings
        self.bake_inputs = bake_inputs  # may inputs be baked by Cycles (export_scene)
        self.kind: list[int] = []
        self.albedo: list[np.ndarray] = []
        self.emission: list[np.ndarray] = []
        self.closures: list[dict] = []
        self.names: list[str] = []
        self.notes: list[list[str]] = []
        self._rows: dict[int, int] = {}
        self.programs: list[dict] = []  # texture programs (kernel/texture_nodes.py)
        self.emission_texture: list[int] = []  # program of each material's emission, or -1

    def _program_index(self, program: dict) -> int:
        for i, known in enumerate(self.programs):
            if known is program:  # one program per textured input; Mix copies share it
                return i
        self.programs.append(program)
        return len(self.programs) - 1

    def bake_spec(self, name: str) -> dict | None:
        """What attribute `name` bakes (shader_graph.NodeEvaluator._bake_program), or None."""
        for program in self.programs:
            spec = program.get("bake")
            if spec is not None and program["ops"][0][1] == name:
                return spec
        return None

    def attribute_names(self, rows) -> set[str]:
        """The mesh attributes the texture programs of material rows `rows` read."""
        used = {int(c[key]) for c in self.closures for key in PROGRAM_FIELDS.values()
                if c.get(key, -1) >= 0 and c["material"] in rows}  # fmt: skip
        used |= {self.emission_texture[r] for r in rows if self.emission_texture[r] >= 0}
        return set().union(*(attribute_names(self.programs[i]) for i in used))

    def _append(self, name: str, kind: int, albedo, emission, rows, notes: list[str],
                lit: dict | None = None) -> int:  # fmt: skip
        index = len(self.kind)
        self.kind.append(kind)
        self.albedo.append(np.asarray(albedo, np.float64))
        self.emission.append(np.asarray(emission, np.float64))
        for r in rows:
            r = {**r, "material": index}
            for key, field in PROGRAM_FIELDS.items():
                program = r.pop(key, None)
                if program is not None:
                    r[field] = self._program_index(program)
            self.closures.append(r)
        self.names.append(name)
        self.notes.append(notes)
        self.emission_texture.append(-1 if lit is None else self._program_index(lit))
        return index

    def row(self, material) -> int:
        """Row of a Blender material (None -> the default grey surface)."""
        key = 0 if material is None else material.original.as_pointer()
        if key not in self._rows:
            if material is None:
                self._rows[key] = self._append(
                    DEFAULT_NAME, MATERIAL_DIFFUSE, DEFAULT_GREY, (0, 0, 0), [], []
                )
            else:
                result = evaluate_material(material, self.bake_inputs)
                self._rows[key] = self._append(material.name, *result)
        return self._rows[key]

    def used_by(self, rows, user: str) -> None:
        """Record that object `user` renders with material rows `rows` (for the warnings)."""
        for r in rows:
            for note in self.notes[r]:
                self.warnings.add_material_note(note, self.names[r], user)

    def build(self) -> Materials:
        if not self.kind:
            self.row(None)  # the kernel wants a non-empty table even for a scene without meshes
        closures = Closures.from_rows(self.closures) if self.closures else None
        return Materials(
            np.array(self.kind, np.int8),
            np.array(self.albedo),
            np.array(self.emission),
            tuple(self.names),
            closures,
            tuple(self.programs),
            np.array(self.emission_texture, np.int32),
        )
