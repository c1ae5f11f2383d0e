"""Material inputs the texture programs do not model, baked by Cycles to the mesh's corners.

When a node behind a Base Color, Color, Roughness or Emission input is outside what
texture_graph.py translates (a Wave or Magic texture, say), that input is not dropped: Cycles
bakes it. Per object, a separate Blender process (as world_bake.py renders world maps) builds the
object's exported triangles as a mesh, with its UV maps and colour attributes on the same
corners, gives it a copy of the material whose output is an Emission shader of that input, and
bakes EMIT to a float colour attribute on the corners (`bpy.ops.object.bake(target=
'VERTEX_COLORS')`). The kernel then reads those colours as a per-corner attribute, interpolated
across each triangle: detail finer than the mesh is lost, and the export says so once.

Inputs inside node groups are not baked (the socket's own value is used, with a note).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field

import bpy
import numpy as np

from .world_bake import BakeFailed, _command, _run

BAKE_SAMPLES = 16  # antialiasing samples per corner: emission needs no light transport
ATTRIBUTE_PREFIX = "bake:"
_SCRIPT = r"""
import json, sys
import numpy as np
import bpy
args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
library, spec_path, arrays_path, out, samples = args
bpy.ops.wm.read_factory_settings(use_empty=True)
spec = json.load(open(spec_path))
arrays = np.load(arrays_path)
with bpy.data.libraries.load(library) as (source, target):
    target.materials = sorted({job["material"] for job in spec})
materials = {m.name: m for m in target.materials}
scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = int(samples)
results = {}
for i, job in enumerate(spec):
    positions, triangles = arrays[f"p{i}"], arrays[f"t{i}"]
    mesh = bpy.data.meshes.new("ember_bake")
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    for name in job["uv"]:
        layer = mesh.uv_layers.new(name=name)
        layer.uv.foreach_set("vector", arrays[f"uv{i}:{name}"].ravel())
    if job["uv"]:
        mesh.uv_layers[job["uv"][0]].active_render = True
    for name in job["color"]:
        attr = mesh.color_attributes.new(name, "FLOAT_COLOR", "CORNER")
        attr.data.foreach_set("color", arrays[f"color{i}:{name}"].ravel())
    if job["color"]:
        mesh.color_attributes.render_color_index = mesh.color_attributes.find(job["color"][0])
    mesh.use_auto_texspace = False  # Generated coordinates as on the original mesh
    mesh.texspace_location = job["texspace"][0]
    mesh.texspace_size = job["texspace"][1]
    material = materials[job["material"]].copy()
    tree = material.node_tree
    socket = next(s for s in tree.nodes[job["node"]].inputs if s.identifier == job["input"])
    source = socket.links[0].from_socket
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(source, emission.inputs["Color"])
    tree.links.new(emission.outputs[0], tree.get_output_node("CYCLES").inputs["Surface"])
    mesh.materials.append(material)
    baked = mesh.color_attributes.new("ember_bake", "FLOAT_COLOR", "CORNER")
    mesh.color_attributes.active_color = baked
    obj = bpy.data.objects.new("ember_bake", mesh)
    scene.collection.objects.link(obj)
    for other in scene.objects:
        other.select_set(other is obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.bake(type="EMIT", target="VERTEX_COLORS")
    rgba = np.empty(len(mesh.loops) * 4, np.float32)
    baked.data.foreach_get("color", rgba)
    results[f"r{i}"] = rgba.reshape(-1, 3, 4)
    bpy.data.objects.remove(obj)
np.savez(out, **results)
"""


@dataclass
class BakeJob:
    """One input of one material, baked on one placed mesh."""

    material: object  # bpy.types.Material
    node: str
    input: str  # the input socket's identifier
    name: str  # the attribute the program reads
    positions: np.ndarray  # (V, 3) float32 object-space
    triangles: np.ndarray  # (T, 3) int32
    uv: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (T, 3, 2)
    color: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (T, 3, 4)
    texspace: tuple = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def attribute_name(material_name: str, node_name: str, identifier: str) -> str:
    return f"{ATTRIBUTE_PREFIX}{material_name}/{node_name}/{identifier}"


def bake(jobs: list[BakeJob], should_stop=None) -> list[np.ndarray] | None:
    """(T, 3, 4) corner colours of each job, in order; None when cancelled; BakeFailed when
    Blender could not bake them."""
    if not jobs:
        return []
    with tempfile.TemporaryDirectory(prefix="ember-bake-") as tmp:
        library = os.path.join(tmp, "materials.blend")
        bpy.data.libraries.write(library, {j.material.original for j in jobs},
                                 path_remap="ABSOLUTE", fake_user=True)  # fmt: skip
        spec, arrays = [], {}
        for i, job in enumerate(jobs):
            # Each triangle corner its own vertex: the baked corners are the exported ones.
            corners = job.positions[job.triangles].reshape(-1, 3)
            arrays[f"p{i}"] = corners
            arrays[f"t{i}"] = np.arange(corners.shape[0], dtype=np.int32).reshape(-1, 3)
            for kind in ("uv", "color"):
                for name, values in getattr(job, kind).items():
                    arrays[f"{kind}{i}:{name}"] = values.reshape(-1, values.shape[2])
            spec.append({"material": job.material.original.name, "node": job.node,
                         "input": job.input, "uv": list(job.uv), "color": list(job.color),
                         "texspace": [list(job.texspace[0]), list(job.texspace[1])]})  # fmt: skip
        spec_path, arrays_path = os.path.join(tmp, "spec.json"), os.path.join(tmp, "arrays.npz")
        with open(spec_path, "w") as f:
            json.dump(spec, f)
        np.savez(arrays_path, **arrays)
        out = os.path.join(tmp, "baked.npz")
        args = [library, spec_path, arrays_path, out, str(BAKE_SAMPLES)]
        if not _run(_command(args, _SCRIPT), os.path.join(tmp, "log.txt"), should_stop):
            return None
        with np.load(out) as baked:
            return [np.nan_to_num(baked[f"r{i}"]) for i in range(len(jobs))]


__all__ = ["BakeFailed", "BakeJob", "attribute_name", "bake"]
