"""Blender world -> the kernel's uniform environment radiance.

Cycles (blender/shader.cpp, sync_world): the active output's Surface, typically a Background
node, gives radiance Color x Strength in every direction; a world without nodes uses
`world.color`; no world is black. Mix/Add of backgrounds combine linearly (the same evaluator as
materials, where Background counts as emission). Textures (HDRIs, sky) are not modelled: the
socket's own colour stands in and a warning says so.
"""

from __future__ import annotations

import numpy as np

from .materials import NodeEvaluator, uses_node_tree
from .report import ExportWarnings
from .shader_graph import ShaderSum, resolve


class WorldEvaluator(NodeEvaluator):
    """Background nodes emit; any BSDF in a world shader contributes nothing."""

    def surface(self, socket, groups: tuple = (), depth: int = 0) -> ShaderSum:
        link, inner, _ = resolve(socket, groups)
        if link is not None and link.from_node.bl_idname == "ShaderNodeBackground":
            node = link.from_node
            strength = self.scalar(node, "Strength", inner, 1.0)
            return ShaderSum(emission=self.colour(node, "Color", inner) * strength)
        return super().surface(socket, groups, depth)


def world_radiance(scene, warnings: ExportWarnings) -> tuple[float, float, float]:
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0)
    if not uses_node_tree(world):
        rgb = np.asarray(tuple(world.color), np.float64)[:3]
    elif world.node_tree.get_output_node("CYCLES") is None:
        rgb = np.zeros(3)  # a node tree without an output is black in Cycles (bpy 5.3)
    else:
        output = world.node_tree.get_output_node("CYCLES")
        ev = WorldEvaluator()
        closure = ev.surface(output.inputs["Surface"])
        rgb = closure.emission
        if closure.rows:
            ev.note("surface shaders in a world emit nothing")
        for note in ev.notes:
            warnings.add(f"World '{world.name}': {note}")
    rgb = np.where(np.isfinite(rgb), np.maximum(rgb, 0.0), 0.0)
    return tuple(float(x) for x in rgb)
