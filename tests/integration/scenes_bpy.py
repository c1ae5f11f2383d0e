"""Test scenes built with bpy, shared by the export, parity and engine tests.

Geometry mirrors kernel.scenes.cornell_box (a 2 m box, floor z = 0, open towards -y, Z up) so the
same box can be compared inside and outside Blender. Materials are Diffuse BSDF and Emission
only, which Ember models exactly; every builder returns the objects it made by role.
"""

from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix, Vector

WHITE, RED, GREEN = (0.725, 0.71, 0.68), (0.63, 0.065, 0.05), (0.14, 0.45, 0.091)
LIGHT_COLOUR = (1.0, 0.85, 0.6)
# kernel.scenes.cornell_box's view: half-extent 0.42 at depth 1 = 0.5 * 36 mm / lens.
CORNELL_LENS = 18.0 / 0.42
CORNELL_EYE = (0.0, -3.6, 1.0)


# ---- materials -------------------------------------------------------------------------------
def _material(name: str):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    for node in list(nodes):
        if node.bl_idname != "ShaderNodeOutputMaterial":
            nodes.remove(node)
    return mat, nodes.get("Material Output") or nodes.new("ShaderNodeOutputMaterial")


def diffuse_material(name: str, colour) -> bpy.types.Material:
    """A material whose surface is one Diffuse BSDF of `colour` (roughness 0: Lambertian)."""
    mat, out = _material(name)
    bsdf = mat.node_tree.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.0
    mat.node_tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def emission_material(name: str, colour, strength: float = 1.0) -> bpy.types.Material:
    """A material whose surface is one Emission shader: radiance colour x strength."""
    mat, out = _material(name)
    em = mat.node_tree.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*colour, 1.0)
    em.inputs["Strength"].default_value = strength
    mat.node_tree.links.new(em.outputs[0], out.inputs["Surface"])
    return mat


def node_material(name: str, node_type: str, **inputs) -> bpy.types.Material:
    """A material with a single shader node of `node_type`, inputs set by name."""
    mat, out = _material(name)
    node = mat.node_tree.nodes.new(node_type)
    for key, value in inputs.items():
        node.inputs[key.replace("_", " ")].default_value = value
    mat.node_tree.links.new(node.outputs[0], out.inputs["Surface"])
    return mat


# ---- geometry --------------------------------------------------------------------------------
def mesh_object(name: str, vertices, faces, material=None, collection=None) -> bpy.types.Object:
    """An object with a mesh made from vertices and polygons (each a vertex index list)."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in vertices], [], [list(f) for f in faces])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    if material is not None:
        mesh.materials.append(material)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def quad(name: str, a, b, c, d, material=None) -> bpy.types.Object:
    """Quad a-b-c-d, counter-clockwise seen from the side its normal points to."""
    return mesh_object(name, [a, b, c, d], [(0, 1, 2, 3)], material)


def box(name: str, lo, hi, material=None, rotate_z: float = 0.0) -> bpy.types.Object:
    """Box [lo, hi] turned by rotate_z about its vertical axis through its centre."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    verts = [(x, y, z) for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)]
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    obj = mesh_object(name, [np.multiply(v, half) for v in verts], faces, material)
    obj.location = Vector(centre)
    obj.rotation_euler = (0.0, 0.0, rotate_z)
    return obj


def look_at(obj, eye, target, up=(0.0, 0.0, 1.0)) -> None:
    """Place obj at eye with its -Z towards target and +Y up (cameras, lights)."""
    eye, target = Vector(eye), Vector(target)
    forward = (target - eye).normalized()
    obj.matrix_world = (
        Matrix.Translation(eye) @ forward.to_track_quat("-Z", "Y").to_matrix().to_4x4()
    )


def camera(scene, eye=CORNELL_EYE, target=(0.0, 0.0, 1.0), lens=CORNELL_LENS, name="Camera"):
    """A perspective camera (36 mm sensor, AUTO fit) made the scene camera."""
    data = bpy.data.cameras.new(name)
    data.lens = lens
    data.sensor_width = 36.0
    data.clip_start = 0.01
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    look_at(obj, eye, target)
    scene.camera = obj
    return obj


def light(scene, kind: str, name: str, energy: float, location, **props) -> bpy.types.Object:
    """A light object of `kind` with energy (W, or W/m^2 for a sun) and data properties."""
    data = bpy.data.lights.new(name, kind)
    data.energy = energy
    for key, value in props.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    scene.collection.objects.link(obj)
    return obj


def set_world(scene, colour, strength: float = 1.0) -> bpy.types.World:
    """A world whose Background node emits colour x strength (uniform)."""
    world = bpy.data.worlds.new("World")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    nodes = world.node_tree.nodes
    bg = nodes.get("Background") or nodes.new("ShaderNodeBackground")
    bg.inputs["Color"].default_value = (*colour, 1.0)
    bg.inputs["Strength"].default_value = strength
    out = nodes.get("World Output") or nodes.new("ShaderNodeOutputWorld")
    world.node_tree.links.new(bg.outputs[0], out.inputs["Surface"])
    scene.world = world
    return world


def black_world(scene) -> None:
    set_world(scene, (0.0, 0.0, 0.0), 0.0)


def float_image(name: str, rgb: np.ndarray, colorspace: str = "Linear Rec.709"):
    """A packed float image of (H, W, 3) values (row 0 at the bottom, Blender's order) in
    `colorspace`, as an HDRI packed into a .blend is."""
    h, w, _ = rgb.shape
    img = bpy.data.images.new(name, w, h, float_buffer=True)
    img.colorspace_settings.name = colorspace
    rgba = np.concatenate([rgb, np.ones((h, w, 1))], axis=2).astype(np.float32)
    img.pixels.foreach_set(rgba.ravel())
    img.update()
    img.pack()
    return img


def byte_image_file(name: str, rgb: np.ndarray, path) -> bpy.types.Image:
    """A PNG of (H, W, 3) sRGB-encoded values in [0, 1] (row 0 at the bottom), loaded back as
    an image of source FILE, as a user's 8-bit texture is."""
    h, w, _ = rgb.shape
    img = bpy.data.images.new(name, w, h)
    rgba = np.concatenate([rgb, np.ones((h, w, 1))], axis=2).astype(np.float32)
    img.pixels.foreach_set(rgba.ravel())
    img.update()
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)
    return bpy.data.images.load(str(path))


def environment_world(
    scene, image, strength: float = 1.0, rotation_z: float = 0.0, interpolation: str = "Linear"
) -> bpy.types.World:
    """Texture Coordinate > Generated -> Mapping (rotation about Z) -> Environment Texture ->
    Background: how users rotate an HDRI."""
    world = set_world(scene, (0.0, 0.0, 0.0), strength)
    nodes, links = world.node_tree.nodes, world.node_tree.links
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, rotation_z)
    env = nodes.new("ShaderNodeTexEnvironment")
    env.image = image
    env.interpolation = interpolation
    links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    links.new(env.outputs["Color"], nodes["Background"].inputs["Color"])
    return world


def sky_world(scene, elevation_degrees: float = 35.0, strength: float = 0.2) -> bpy.types.World:
    """Blender's default Sky Texture (with its sun disc) feeding the Background."""
    world = set_world(scene, (0.0, 0.0, 0.0), strength)
    nodes = world.node_tree.nodes
    sky = nodes.new("ShaderNodeTexSky")
    sky.sun_elevation = math.radians(elevation_degrees)
    sky.sun_rotation = math.radians(60.0)
    world.node_tree.links.new(sky.outputs["Color"], nodes["Background"].inputs["Color"])
    return world


# ---- scenes ----------------------------------------------------------------------------------
def cornell_box(scene, light_kind: str = "emissive", resolution=(48, 48)) -> dict:
    """kernel.scenes.cornell_box in Blender, lit by one of:

    "emissive": an Emission quad filling 95% x 95% of the ceiling, radiance LIGHT_COLOUR;
    "area": a 0.6 m square area light just under the ceiling, 60 W, colour LIGHT_COLOUR;
    "none": no light (for the caller to add one).
    """
    white = diffuse_material("white", WHITE)
    red = diffuse_material("red", RED)
    green = diffuse_material("green", GREEN)
    objs = {
        "floor": quad("floor", (-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), white),
        "back": quad("back", (-1, 1, 0), (1, 1, 0), (1, 1, 2), (-1, 1, 2), white),
        "left": quad("left", (-1, -1, 0), (-1, 1, 0), (-1, 1, 2), (-1, -1, 2), red),
        "right": quad("right", (1, -1, 0), (1, -1, 2), (1, 1, 2), (1, 1, 0), green),
        "tall": box("tall", (-0.65, -0.1, 0), (-0.05, 0.5, 1.2), white, rotate_z=0.3),
        "short": box("short", (0.05, -0.6, 0), (0.65, 0.0, 0.6), white, rotate_z=-0.3),
    }
    # Ceiling (normal -z): a frame around a flush light opening of half-width h, as the kernel
    # scene has it (no surface just behind the light); h = 0 leaves two plain halves.
    h = 0.95 if light_kind == "emissive" else 0.0
    frame = (((-1, -1), (-h, 1)), ((h, -1), (1, 1)), ((-h, -1), (h, -h)), ((-h, h), (h, 1)))
    for i, (a, c) in enumerate(frame):
        if a[0] < c[0] and a[1] < c[1]:
            objs[f"ceiling{i}"] = quad(
                f"ceiling{i}",
                (a[0], a[1], 2),
                (a[0], c[1], 2),
                (c[0], c[1], 2),
                (c[0], a[1], 2),
                white,
            )
    if light_kind == "emissive":
        emit = emission_material("light", LIGHT_COLOUR, 1.0)
        objs["light"] = quad("light", (-h, -h, 2), (-h, h, 2), (h, h, 2), (h, -h, 2), emit)
    elif light_kind == "area":
        objs["light"] = light(
            scene, "AREA", "Area", 60.0, (0.0, 0.0, 1.98), size=0.6, color=LIGHT_COLOUR
        )
    elif light_kind != "none":
        raise ValueError(f"unknown light_kind {light_kind!r}")
    objs["camera"] = camera(scene)
    black_world(scene)
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    return objs


def open_stage(scene, resolution=(48, 48)) -> dict:
    """A grey floor with a red box and a white sphere-ish block, seen from above at an angle,
    with no walls: for sun, point and world lighting."""
    white = diffuse_material("white", WHITE)
    red = diffuse_material("red", RED)
    objs = {
        "floor": quad("floor", (-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0), white),
        "block": box("block", (-0.9, -0.4, 0), (-0.1, 0.4, 0.8), red, rotate_z=0.4),
        "pillar": box("pillar", (0.3, -0.2, 0), (0.7, 0.2, 1.4), white, rotate_z=-0.2),
    }
    objs["camera"] = camera(scene, eye=(0.0, -4.5, 3.0), target=(0.0, 0.0, 0.5), lens=32.0)
    black_world(scene)
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    return objs


def point_and_sun(scene, resolution=(48, 48)) -> dict:
    """open_stage lit by a radius-0 point light (300 W) and a 5 degree sun (2 W/m^2)."""
    objs = open_stage(scene, resolution)
    objs["point"] = light(
        scene,
        "POINT",
        "Point",
        300.0,
        (1.5, -1.0, 2.5),
        shadow_soft_size=0.0,
        color=(1.0, 0.9, 0.8),
    )
    sun = light(scene, "SUN", "Sun", 2.0, (0, 0, 5), angle=math.radians(5.0), color=(0.8, 0.9, 1))
    sun.rotation_euler = (math.radians(40.0), 0.0, math.radians(-30.0))
    objs["sun"] = sun
    return objs


def world_only(scene, colour=(0.4, 0.55, 0.8), strength: float = 1.0, resolution=(48, 48)):
    """open_stage lit only by a uniform world of colour x strength."""
    objs = open_stage(scene, resolution)
    objs["world"] = set_world(scene, colour, strength)
    return objs


def hdri_stage(scene, image, resolution=(48, 48)) -> dict:
    """open_stage under an HDRI (rotated 0.6 rad about Z by a Mapping node)."""
    objs = open_stage(scene, resolution)
    objs["world"] = environment_world(scene, image, strength=1.0, rotation_z=0.6)
    return objs


def sky_stage(scene, resolution=(48, 48)) -> dict:
    """open_stage under Blender's Sky Texture."""
    objs = open_stage(scene, resolution)
    objs["world"] = sky_world(scene)
    return objs


def box_filter(scene) -> None:
    """The kernel's defaults where Ember's follow Cycles': the box pixel filter of width 1
    (Cycles: Blackman-Harris 1.5) and no clamping (Cycles: Clamp Indirect 10), so renders through
    Blender compare with the kernel's, pixel by pixel."""
    e = scene.ember
    e.pixel_filter_type, e.filter_width = "BOX", 1.0
    e.clamp_direct = e.clamp_indirect = 0.0


def depsgraph():
    """The evaluated depsgraph of the current view layer (a viewport-mode depsgraph)."""
    return bpy.context.evaluated_depsgraph_get()


# ---- materials -------------------------------------------------------------------------------
def principled_material(name: str, **inputs) -> bpy.types.Material:
    """A material with one Principled BSDF; `distribution` sets its distribution, the other
    keywords its inputs (underscores for spaces)."""
    distribution = inputs.pop("distribution", None)
    mat = node_material(name, "ShaderNodeBsdfPrincipled", **inputs)
    if distribution is not None:
        mat.node_tree.nodes["Principled BSDF"].distribution = distribution
    return mat


def mix_material(name: str, fac: float, first, second) -> bpy.types.Material:
    """Mix Shader of two single-node shaders, each given as (node type, {input: value})."""
    mat, out = _material(name)
    nt = mat.node_tree
    mix = nt.nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = fac
    for slot, (node_type, inputs) in ((1, first), (2, second)):
        node = nt.nodes.new(node_type)
        for key, value in inputs.items():
            if key == "distribution":
                node.distribution = value
            else:
                node.inputs[key].default_value = value
        nt.links.new(node.outputs[0], mix.inputs[slot])
    nt.links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


def sphere(name: str, material, centre=(0.0, 0.0, 0.8), radius: float = 0.8):
    """A smooth-shaded UV sphere (48 x 24 segments) with `material`."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=radius,
                                         location=centre)  # fmt: skip
    obj = bpy.context.active_object
    obj.name = name
    bpy.ops.object.shade_smooth()
    obj.data.materials.append(material)
    return obj


def material_stage(scene, material, resolution=(32, 32), shape: str = "sphere") -> dict:
    """`material` on a sphere (or a 1.6 m square facing the camera: shape="card") over a grey
    floor, lit by a 2 m area light and a dim grey world: every lobe sees a light to reflect,
    a surface to show through and a sky."""
    grey = diffuse_material("floor", (0.5, 0.5, 0.5))
    objs = {"floor": quad("floor", (-4, -4, 0), (4, -4, 0), (4, 4, 0), (-4, 4, 0), grey)}
    backdrop = diffuse_material("backdrop", (0.7, 0.3, 0.2))
    objs["backdrop"] = quad("backdrop", (-4, 2, 0), (4, 2, 0), (4, 2, 4), (-4, 2, 4), backdrop)
    if shape == "sphere":
        objs["object"] = sphere("object", material)
    else:
        objs["object"] = quad("object", (-0.8, 0, 0.1), (0.8, 0, 0.1), (0.8, 0, 1.7),
                              (-0.8, 0, 1.7), material)  # fmt: skip
    light_obj = light(scene, "AREA", "Area", 400.0, (1.5, -1.5, 3.0), size=2.0)
    look_at(light_obj, (1.5, -1.5, 3.0), (0.0, 0.0, 0.5))
    objs["light"] = light_obj
    objs["camera"] = camera(scene, eye=(0.0, -3.6, 1.4), target=(0.0, 0.0, 0.8), lens=40.0)
    objs["world"] = set_world(scene, (0.2, 0.22, 0.25), 1.0)
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    return objs


def veach_plates(scene, resolution=(48, 32), multiscatter: bool = False,
                 lights_visible: bool = True) -> dict:  # fmt: skip
    """kernel.scenes.veach_plates in Blender: Glossy BSDF plates and four sphere lights
    (point lights of radius r with soft falloff off: radiance P / (4 pi^2 r^2)), seen by the
    camera unless lights_visible is False."""
    from ember.kernel import scenes

    objs = {}
    for i, (corners, rough) in enumerate(
        zip(scenes.veach_plate_corners(), scenes.VEACH_ROUGHNESS, strict=True)
    ):
        inputs = {"Color": (0.7, 0.7, 0.7, 1.0), "Roughness": rough,
                  "distribution": "MULTI_GGX" if multiscatter else "GGX"}  # fmt: skip
        mat, out = _material(f"plate{i}")
        node = mat.node_tree.nodes.new("ShaderNodeBsdfGlossy")
        node.distribution = inputs.pop("distribution")
        for key, value in inputs.items():
            node.inputs[key].default_value = value
        mat.node_tree.links.new(node.outputs[0], out.inputs["Surface"])
        objs[f"plate{i}"] = quad(f"plate{i}", *corners, mat)
    for j, (x, r, radiance) in enumerate(scenes.VEACH_LIGHTS):
        obj = light(scene, "POINT", f"lamp{j}", radiance * 4 * math.pi**2 * r * r, (x, 0, 0),
                    shadow_soft_size=r, use_soft_falloff=False)  # fmt: skip
        obj.visible_camera = lights_visible
        objs[f"lamp{j}"] = obj
    cam = camera(scene, eye=scenes.VEACH_EYE, target=scenes.VEACH_TARGET, lens=18.0)
    # The kernel scene's camera, +Y up (look_at above keeps Blender's +Z up).
    m = scenes.look_at(scenes.VEACH_EYE, scenes.VEACH_TARGET, (0.0, 1.0, 0.0))
    cam.matrix_world = Matrix([list(r) for r in m])
    # Field of view VEACH_FOV across the shorter side (the kernel scene's fitted window).
    w, h = resolution
    cam.data.sensor_fit = "VERTICAL" if w >= h else "HORIZONTAL"
    cam.data.sensor_height = cam.data.sensor_width = 36.0
    cam.data.lens = 18.0 / math.tan(math.radians(scenes.VEACH_FOV) / 2)
    objs["camera"] = cam
    black_world(scene)
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    return objs
