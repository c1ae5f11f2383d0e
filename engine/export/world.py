"""Blender world -> the kernel's world: a uniform radiance, an environment image, or both.

Cycles (blender/shader.cpp, sync_world) renders the active output's Surface: a Background node
gives radiance Color x Strength in every direction; a world without nodes uses `world.color`; no
world, or a tree without an output, is black. Three routes, chosen per world:

- constant graphs (Background, Emission, Mix and Add Shader, RGB and Value nodes): one uniform
  radiance, exact;
- a Background fed by an Environment Texture, optionally through a Mapping node of Texture
  Coordinate > Generated (the ray direction, in a world): the image itself, sampled by the
  kernel in proportion to its radiance (kernel/environment.py);
- any other graph (Sky Texture, gradients, mixes of textures, node groups): Cycles renders it
  once to an equirectangular map (world_bake.py), which then lights the scene as an image.
"""

from __future__ import annotations

from dataclasses import dataclass

import mathutils
import numpy as np

from ...kernel import Environment
from .images import image_rgb
from .materials import active_link, uses_node_tree
from .report import ExportWarnings
from .world_bake import bake_world

MAX_DEPTH = 64
EMITTERS = ("ShaderNodeBackground", "ShaderNodeEmission")
# Cycles' image interpolation names -> the kernel's (Smart is Cubic on Cycles' CPU kernels).
INTERPOLATION = {"Closest": "closest", "Linear": "linear", "Cubic": "cubic", "Smart": "cubic"}
PROJECTION = {"EQUIRECTANGULAR": "equirectangular", "MIRROR_BALL": "mirror_ball"}
MAGENTA = (1.0, 0.0, 1.0)  # what Cycles renders for an image it cannot read


@dataclass(frozen=True)
class WorldLight:
    radiance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    environment: Environment | None = None


class NotConstant(Exception):
    """The graph has a node a constant evaluation cannot follow."""


def export_world(
    scene, warnings: ExportWarnings, map_resolution: int = 1024, should_stop=None
) -> WorldLight:
    """The scene's world in the kernel's terms (module docstring); `map_resolution` is the
    width of a baked map, `should_stop` a callable that cancels a bake."""
    world = scene.world
    if world is None:
        return WorldLight()
    if not uses_node_tree(world):
        return WorldLight(_clean(world.color))
    output = world.node_tree.get_output_node("CYCLES")
    if output is None:
        return WorldLight()  # a node tree without an output is black in Cycles (bpy 5.3)
    surface = output.inputs["Surface"]
    notes: list[str] = []
    try:
        radiance = _constant(surface, notes, 0)
    except NotConstant:
        radiance = None
    for note in notes:
        warnings.add(f"World '{world.name}': {note}")
    if radiance is not None:
        return WorldLight(_clean(radiance))
    env = _environment_texture(surface, world, warnings)
    if env is not None:
        return env
    baked = bake_world(world, map_resolution, warnings, should_stop)
    return WorldLight(environment=baked) if baked is not None else WorldLight()


def _clean(rgb) -> tuple[float, float, float]:
    rgb = np.asarray(tuple(rgb), np.float64)[:3]
    rgb = np.where(np.isfinite(rgb), np.maximum(rgb, 0.0), 0.0)
    return tuple(float(x) for x in rgb)


# ---- constant graphs ---------------------------------------------------------------------------


def _constant(socket, notes: list[str], depth: int) -> np.ndarray:
    """(3,) radiance of the shader arriving at `socket`; raises NotConstant."""
    link = active_link(socket)
    if link is None:
        return np.zeros(3)
    node = link.from_node
    if depth > MAX_DEPTH or node.mute:
        raise NotConstant
    kind = node.bl_idname
    if kind in EMITTERS:
        return _input_colour(node, "Color") * _input_scalar(node, "Strength")
    if kind == "ShaderNodeAddShader":
        return _constant(node.inputs[0], notes, depth + 1) + _constant(
            node.inputs[1], notes, depth + 1
        )
    if kind == "ShaderNodeMixShader":
        f = min(max(_input_scalar(node, "Fac"), 0.0), 1.0)
        a = _constant(node.inputs[1], notes, depth + 1)
        b = _constant(node.inputs[2], notes, depth + 1)
        return (1 - f) * a + f * b
    if kind.startswith("ShaderNodeBsdf") or kind in ("ShaderNodeHoldout",):
        note = "surface shaders in a world emit nothing"
        if note not in notes:
            notes.append(note)
        return np.zeros(3)
    raise NotConstant


def _input_value(node, name: str):
    sock = node.inputs[name]
    link = active_link(sock)
    if link is None:
        return sock.default_value
    if link.from_node.bl_idname in ("ShaderNodeRGB", "ShaderNodeValue") and not link.from_node.mute:
        return link.from_socket.default_value
    raise NotConstant


def _input_colour(node, name: str) -> np.ndarray:
    v = np.asarray(tuple(np.atleast_1d(_input_value(node, name))), np.float64)
    return np.full(3, v[0]) if v.size == 1 else v[:3]


def _input_scalar(node, name: str) -> float:
    v = _input_value(node, name)
    return float(v if np.isscalar(v) else tuple(v)[0])


# ---- environment textures ----------------------------------------------------------------------


def _environment_texture(surface, world, warnings: ExportWarnings) -> WorldLight | None:
    """The world as an image, when the graph is Background(Environment Texture) with a
    constant strength and at most a Mapping of the ray direction; None otherwise."""
    link = active_link(surface)
    if link is None or link.from_node.bl_idname != "ShaderNodeBackground":
        return None
    background = link.from_node
    try:
        strength = _input_scalar(background, "Strength")
    except NotConstant:
        return None
    colour_link = active_link(background.inputs["Color"])
    if colour_link is None or colour_link.from_node.bl_idname != "ShaderNodeTexEnvironment":
        return None
    tex = colour_link.from_node
    if tex.mute or colour_link.from_socket.name != "Color" or tex.image is None:
        return None
    if tex.image.source not in ("FILE", "GENERATED") or not _identity(tex.texture_mapping):
        return None  # sequences, movies, tiles, hidden mappings: Cycles bakes them right
    matrix = _direction_mapping(tex.inputs["Vector"])
    if matrix is None:
        return None
    user = f"World '{world.name}'"
    read = image_rgb(tex.image, warnings, user)
    if read is None:
        return WorldLight(tuple(strength * c for c in MAGENTA))
    rgb, encoding = read
    env = Environment(
        rgb,
        encoding=encoding,
        projection=PROJECTION.get(tex.projection, "equirectangular"),
        interpolation=INTERPOLATION.get(tex.interpolation, "linear"),
        extension="repeat",
        texture_from_world=matrix,
        strength=np.full(3, max(strength, 0.0) if np.isfinite(strength) else 0.0),
    )
    return WorldLight(environment=env)


def _identity(mapping) -> bool:
    """A node's built-in TexMapping (hidden in the UI since 2.8) leaves coordinates alone."""
    return (
        tuple(mapping.translation) == (0.0, 0.0, 0.0)
        and tuple(mapping.rotation) == (0.0, 0.0, 0.0)
        and tuple(mapping.scale) == (1.0, 1.0, 1.0)
        and not mapping.use_min
        and not mapping.use_max
    )


def _direction_mapping(vector_socket) -> np.ndarray | None:
    """(3, 3) linear map of the ray direction feeding an Environment Texture's Vector: the
    identity when unlinked (Cycles uses the direction), a Mapping node's rotation and scale
    (Cycles' svm_mapping, rotation Euler XYZ) of Generated coordinates; None for anything
    else, or a location, which no linear map of directions expresses."""
    link = active_link(vector_socket)
    if link is None:
        return np.eye(3)
    node = link.from_node
    if node.bl_idname == "ShaderNodeTexCoord" and link.from_socket.name == "Generated":
        return np.eye(3)
    if node.bl_idname != "ShaderNodeMapping" or node.mute:
        return None
    source = active_link(node.inputs["Vector"])
    if source is not None and not (
        source.from_node.bl_idname == "ShaderNodeTexCoord"
        and source.from_socket.name == "Generated"
    ):
        return None
    sockets = {name: node.inputs.get(name) for name in ("Location", "Rotation", "Scale")}
    if any(s is not None and active_link(s) is not None for s in sockets.values()):
        return None
    kind = node.vector_type
    location = (
        np.zeros(3) if sockets["Location"] is None else np.array(sockets["Location"].default_value)
    )
    if kind in ("POINT", "TEXTURE") and location.any():
        return None
    rotation = np.array(
        mathutils.Euler(tuple(sockets["Rotation"].default_value), "XYZ").to_matrix()
    )
    scale = np.array(sockets["Scale"].default_value, np.float64)
    if not np.all(np.abs(scale) > 0):
        return None
    if kind in ("POINT", "VECTOR"):
        return rotation @ np.diag(scale)
    if kind == "NORMAL":
        return rotation @ np.diag(1 / scale)
    return np.diag(1 / scale) @ rotation.T  # TEXTURE: the inverse transform
