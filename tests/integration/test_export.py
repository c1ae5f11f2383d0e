"""engine/export checked array by array on scenes built with bpy.

Every expected value is computed independently of the exporter: triangle areas against
kernel.scenes.cornell_box (the same box built without Blender), instance vertices from the
instancing matrices, normals from Blender's own normal arrays, light radiance and intensity from
Cycles' light units (engine/export/lights.py), screen windows from `Camera.view_frame()` and
render borders from Cycles' own cropped render.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy as sb  # noqa: E402  (needs bpy; conftest puts this folder on sys.path)
from mathutils import Matrix  # noqa: E402

from ember.engine.export import ExportResult, NoCameraError, export_scene  # noqa: E402
from ember.engine.export.camera import camera_from_view  # noqa: E402
from ember.kernel import MATERIAL_DIFFUSE, MATERIAL_MIRROR, SceneError, scenes  # noqa: E402
from ember.kernel.scene import (  # noqa: E402
    CLOSURE_DIFFUSE,
    CLOSURE_GLOSSY,
    FRESNEL_F82,
    FRESNEL_SCHLICK_IOR,
    MATERIAL_CLOSURES,
)


def export(**kwargs) -> ExportResult:
    return export_scene(sb.depsgraph(), **kwargs)


def tri_areas(mesh) -> np.ndarray:
    c = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)


def geometric_normals(corners: np.ndarray) -> np.ndarray:
    ng = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    return ng / np.linalg.norm(ng, axis=1, keepdims=True)


def sorted_rows(a: np.ndarray) -> np.ndarray:
    a = np.round(np.asarray(a, np.float64), 5)
    return a[np.lexsort(a.T[::-1])]


def cube(name: str, size: float = 1.0, material=None, collection=None):
    h = size / 2
    verts = [(x, y, z) for z in (-h, h) for y in (-h, h) for x in (-h, h)]
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return sb.mesh_object(name, verts, faces, material, collection)


# ---- meshes and materials ------------------------------------------------------------------
def test_cornell_box_matches_the_kernel_scene_triangle_by_material(scene):
    sb.cornell_box(scene, "emissive")
    res = export()
    ref = scenes.cornell_box("large", resolution=48)
    got = res.scene
    assert got.mesh.triangles.shape == ref.mesh.triangles.shape
    assert res.stats["triangles"] == ref.mesh.triangles.shape[0]
    assert set(got.materials.names) == {"white", "red", "green", "light"}
    # Area per material: checks every object transform (the boxes are rotated) and material id.
    for row, name in enumerate(ref.materials.names):
        mine = got.materials.names.index(name)
        area_ref = tri_areas(ref.mesh)[ref.mesh.material_ids == row].sum()
        area_got = tri_areas(got.mesh)[got.mesh.material_ids == mine].sum()
        assert area_got == pytest.approx(area_ref, rel=1e-6), name
        assert np.allclose(got.materials.albedo[mine], ref.materials.albedo[row], atol=1e-6)
        assert np.allclose(got.materials.emission[mine], ref.materials.emission[row], atol=1e-6)
    assert (got.materials.kind == MATERIAL_DIFFUSE).all()
    assert sorted_rows(got.mesh.vertices[got.mesh.triangles].reshape(-1, 3)).tolist() == (
        sorted_rows(ref.mesh.vertices[ref.mesh.triangles].reshape(-1, 3)).tolist()
    )
    assert got.mesh.corner_normals is None  # everything is flat
    assert res.warnings == []
    # The camera is the kernel scene's: same view at depth 1 and the same eye.
    assert np.allclose(got.camera.screen_window, ref.camera.screen_window, atol=1e-6)
    assert np.allclose(got.camera.world_from_camera, ref.camera.world_from_camera, atol=1e-6)


def test_multi_material_mesh_ids_slots_and_fallbacks(scene):
    red = sb.diffuse_material("red", (0.9, 0.1, 0.1))
    blue = sb.diffuse_material("blue", (0.1, 0.1, 0.9))
    verts = [(i, 0, 0) for i in range(5)] + [(i, 1, 0) for i in range(5)]
    faces = [(0, 1, 6, 5), (1, 2, 7, 6), (2, 3, 8, 7), (3, 4, 9, 8)]
    obj = sb.mesh_object("strip", verts, faces)
    obj.data.materials.append(red)
    obj.data.materials.append(None)  # empty slot -> the default grey surface
    obj.data.materials.append(blue)
    # Face 3's index 7 is past the last slot: Blender renders it with the last slot.
    obj.data.polygons.foreach_set("material_index", [0, 1, 2, 7])
    obj.data.update()
    twin = bpy.data.objects.new("twin", obj.data)  # same mesh, object-linked first slot
    scene.collection.objects.link(twin)
    twin.location = (0, 5, 0)
    twin.material_slots[0].link = "OBJECT"
    twin.material_slots[0].material = blue
    sb.camera(scene)
    res = export()
    m = res.scene.materials
    ids = res.scene.mesh.material_ids
    names = [m.names[i] for i in ids]
    centres = res.scene.mesh.vertices[res.scene.mesh.triangles].mean(axis=1)
    strip = centres[:, 1] < 2
    # Two triangles per quad, in face order; x of the centre tells the face.
    face = np.floor(centres[:, 0]).astype(int)
    expect_strip = {0: "red", 1: "Default surface", 2: "blue", 3: "blue"}
    expect_twin = {0: "blue", 1: "Default surface", 2: "blue", 3: "blue"}
    for f in range(4):
        assert {names[i] for i in np.flatnonzero(strip & (face == f))} == {expect_strip[f]}
        assert {names[i] for i in np.flatnonzero(~strip & (face == f))} == {expect_twin[f]}
    grey = m.names.index("Default surface")
    assert np.allclose(m.albedo[grey], 0.8) and not m.emission[grey].any()
    assert res.stats["meshes"] == 1 and res.stats["objects"] == 2 and res.stats["instances"] == 2


def test_collection_instances_with_negative_scale_keep_outward_winding(scene):
    coll = bpy.data.collections.new("Parts")  # not linked to the scene: only its instances render
    src = cube("part", 1.0, collection=coll)
    src.location = (0.25, 0.0, 0.0)  # offset inside the collection
    matrices = [
        Matrix.Translation((3, 0, 0)),
        Matrix.Translation((0, 4, 1)) @ Matrix.Rotation(0.7, 4, "Z"),
        Matrix.Translation((-3, 0, 0)) @ Matrix.Diagonal((-1.0, 2.0, 0.5, 1.0)),  # mirrored
    ]
    for i, mat in enumerate(matrices):
        empty = bpy.data.objects.new(f"inst{i}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = coll
        empty.matrix_world = mat
        scene.collection.objects.link(empty)
    sb.camera(scene)
    res = export()
    mesh = res.scene.mesh
    assert mesh.triangles.shape[0] == 12 * 3
    assert res.stats == res.stats | {"instances": 3, "meshes": 1, "objects": 1}
    local = np.array([v.co for v in src.data.vertices]) + (0.25, 0, 0)
    expect = np.concatenate([local @ np.array(m)[:3, :3].T + np.array(m)[:3, 3] for m in matrices])
    assert np.allclose(sorted_rows(mesh.vertices), sorted_rows(expect), atol=1e-5)
    # Each cube's geometric normals point away from its own centre (outward), mirrored too.
    corners = mesh.vertices[mesh.triangles]
    centres = np.array([np.array(m) @ (0.25, 0, 0, 1) for m in matrices])[:, :3]
    owner = np.argmin(np.linalg.norm(corners.mean(axis=1)[:, None] - centres[None], axis=2), axis=1)
    outward = corners.mean(axis=1) - centres[owner]
    assert (np.einsum("ij,ij->i", geometric_normals(corners), outward) > 0).all()


def test_vertex_instancing_places_a_copy_on_every_vertex(scene):
    points = [(0, 0, 0), (2, 0, 0), (0, 3, 0), (1, 1, 2)]
    parent = sb.mesh_object("dots", points, [])  # vertices only: nothing of its own to render
    parent.location = (10, 0, 0)
    child = cube("child", 0.5)
    child.parent = parent
    parent.instance_type = "VERTS"
    sb.camera(scene)
    res = export()
    mesh = res.scene.mesh
    assert mesh.triangles.shape[0] == 12 * len(points)  # the child itself is not rendered
    centres = sorted_rows(mesh.vertices.reshape(-1, 8, 3).mean(axis=1))
    assert np.allclose(centres, sorted_rows(np.array(points) + (10, 0, 0)), atol=1e-5)


def test_geometry_nodes_instance_on_points(scene):
    src = cube("src", 0.2)
    src.hide_render = True  # the source is not rendered; its instances are
    plane = sb.mesh_object("grid", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3)])
    plane.location = (0, 0, 3)
    plane.rotation_euler = (0, 0, math.radians(30))
    group = bpy.data.node_groups.new("scatter", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    g_in, g_out = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    on_points = group.nodes.new("GeometryNodeInstanceOnPoints")
    info = group.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = src
    group.links.new(g_in.outputs[0], on_points.inputs["Points"])
    group.links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
    group.links.new(on_points.outputs[0], g_out.inputs[0])
    plane.modifiers.new("scatter", "NODES").node_group = group
    sb.camera(scene)
    res = export()
    mesh = res.scene.mesh
    assert mesh.triangles.shape[0] == 12 * 4
    assert res.stats == res.stats | {"instances": 4, "meshes": 1, "objects": 1}
    world = np.array(plane.matrix_world)
    expect = np.array([(-1, -1, 0, 1), (1, -1, 0, 1), (1, 1, 0, 1), (-1, 1, 0, 1)]) @ world.T
    centres = mesh.vertices.reshape(-1, 8, 3).mean(axis=1)
    assert np.allclose(sorted_rows(centres), sorted_rows(expect[:, :3]), atol=1e-5)


@pytest.mark.parametrize("with_ngon", [False, True])
def test_triangulation_is_blenders_loop_triangles(scene, with_ngon):
    """The numpy split of triangles and quads gives Blender's loop triangles exactly, in order,
    including a dart whose 0-2 diagonal lies outside it (Blender cuts it along 1-3)."""
    from ember.engine.export.mesh import read_mesh

    verts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]  # convex quad
    verts += [(3, 0, 0), (4, 0, 0), (3.2, 0.2, 0), (3, 1, 0)]  # dart, reflex corner 2: 0-2 inside
    verts += [(5, 0, 0), (6, 0, 0.5), (6, 1, 0), (5, 1, 0.7)]  # non-planar quad
    verts += [(7, 0, 0), (8, 0, 0), (7.5, 1, 0)]  # triangle
    verts += [(9, 0, 0), (9.6, 0.1, 0), (10, 0, 0), (10, 1, 0)]  # dart, reflex corner 1: flips
    faces = [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11), (12, 13, 14), (15, 16, 17, 18)]
    if with_ngon:
        verts += [(11, 0, 0), (12, 0, 0), (12.5, 0.5, 0), (12, 1, 0), (11.5, 0.3, 0), (11, 1, 0)]
        faces.append(tuple(range(19, 25)))
    obj = sb.mesh_object("tess", verts, faces)
    me = obj.evaluated_get(sb.depsgraph()).data
    expect = np.array([t.vertices[:] for t in me.loop_triangles])
    got = read_mesh(me)
    assert np.array_equal(got.triangles, expect)
    assert [15, 16, 18] in expect.tolist()  # the flip really happened


def test_smooth_custom_and_flat_normals_in_world_space(scene):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6)
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    sphere.scale = (2.0, 1.0, 0.5)  # non-uniform: normals need the inverse transpose
    sphere.rotation_euler = (0.3, 0.0, 0.9)
    bpy.ops.mesh.primitive_cube_add(location=(5, 0, 0))  # flat
    bpy.ops.mesh.primitive_cylinder_add(vertices=8, location=(-5, 0, 0))
    cyl = bpy.context.object
    bpy.ops.object.shade_smooth()
    # Custom split normals: every corner tilted its own way (normals domain CORNER).
    rng = np.random.default_rng(1)
    custom = rng.normal(size=(len(cyl.data.loops), 3)) * 0.3 + (0.0, 0.0, 1.0)
    custom /= np.linalg.norm(custom, axis=1, keepdims=True)
    cyl.data.normals_split_custom_set([tuple(n) for n in custom])
    sb.camera(scene)
    dg = sb.depsgraph()
    res = export_scene(dg)
    mesh = res.scene.mesh
    assert mesh.corner_normals is not None and mesh.corner_normals.shape == (
        mesh.triangles.shape[0],
        3,
        3,
    )
    assert np.allclose(np.linalg.norm(mesh.corner_normals, axis=2), 1.0, atol=1e-5)
    corners = mesh.vertices[mesh.triangles]
    centre_x = corners.mean(axis=1)[:, 0]

    # Sphere: Blender's vertex normals through the inverse transpose, then normalised.
    me = sphere.evaluated_get(dg).data
    assert me.normals_domain == "POINT"
    vn = np.array([v.vector for v in me.vertex_normals])
    tri = np.array([t.vertices[:] for t in me.loop_triangles])
    m3 = np.array(sphere.matrix_world)[:3, :3]
    expect = vn[tri] @ np.linalg.inv(m3)
    expect /= np.linalg.norm(expect, axis=2, keepdims=True)
    got = mesh.corner_normals[np.abs(centre_x) < 3]
    assert np.allclose(
        sorted_rows(got.reshape(-1, 3)), sorted_rows(expect.reshape(-1, 3)), atol=1e-4
    )

    # Flat cube beside smooth meshes: every corner carries the geometric normal.
    cube_sel = centre_x > 3
    ng = geometric_normals(corners[cube_sel])
    assert np.allclose(mesh.corner_normals[cube_sel], ng[:, None, :], atol=1e-6)

    # Cylinder with custom normals: Blender's corner_normals, translated (no rotation).
    me = cyl.evaluated_get(dg).data
    assert me.normals_domain == "CORNER"
    loops = np.array([t.loops[:] for t in me.loop_triangles])
    cn = np.array([c.vector for c in me.corner_normals])[loops]
    got = mesh.corner_normals[centre_x < -3]
    assert np.allclose(sorted_rows(got.reshape(-1, 3)), sorted_rows(cn.reshape(-1, 3)), atol=1e-5)


def test_curves_text_surfaces_and_metaballs_render_once(scene):
    """They reach the exporter as mesh instances of their evaluated geometry (Cycles' rule);
    the triangle count must equal to_mesh()'s, not twice it."""
    bpy.ops.curve.primitive_bezier_circle_add(location=(0, 0, 0))
    circle = bpy.context.object
    circle.data.bevel_depth = 0.05  # a tube
    bpy.ops.object.text_add(location=(3, 0, 0))
    text = bpy.context.object
    bpy.ops.object.metaball_add(type="BALL", location=(-3, 0, 0))
    ball = bpy.context.object
    bpy.ops.surface.primitive_nurbs_surface_sphere_add(location=(0, 3, 0))
    surface = bpy.context.object
    bpy.ops.curve.primitive_bezier_curve_add(location=(0, -3, 0))  # no bevel: no geometry
    sb.camera(scene)
    dg = sb.depsgraph()
    expect = 0
    for obj in (circle, text, ball, surface):
        me = obj.evaluated_get(dg).to_mesh()
        assert len(me.loop_triangles) > 0, obj.name
        expect += len(me.loop_triangles)
        obj.evaluated_get(dg).to_mesh_clear()
    res = export_scene(dg)
    assert res.scene.mesh.triangles.shape[0] == expect
    assert res.stats["objects"] == 4


def test_hidden_and_non_renderable_objects_are_skipped(scene):
    keep = cube("keep")
    hidden = cube("hidden")
    hidden.hide_render = True
    ghost = cube("ghost")
    for name in (
        "visible_camera",
        "visible_diffuse",
        "visible_glossy",
        "visible_transmission",
        "visible_volume_scatter",
        "visible_shadow",
    ):
        setattr(ghost, name, False)
    scene.collection.objects.link(bpy.data.objects.new("empty", None))
    bpy.data.objects.new("unlinked", keep.data)  # in the file, not in the scene
    off = sb.light(scene, "POINT", "off_light", 100.0, (0, 0, 3))
    off.hide_render = True
    sb.camera(scene)
    res = export()
    assert res.scene.mesh.triangles.shape[0] == 12
    assert res.stats["objects"] == 1 and res.stats["lights"] == 0
    assert res.scene.point_lights.position.shape[0] == 0


def test_no_camera_raises_a_clear_scene_error(scene):
    cube("lonely")
    with pytest.raises(NoCameraError, match="no camera") as info:
        export()
    assert isinstance(info.value, SceneError)


def test_unsupported_nodes_give_one_warning_per_problem(scene):
    toon = sb.node_material("Toon", "ShaderNodeBsdfToon")
    for i in range(3):
        cube(f"toon{i}", material=toon).location = (2 * i, 0, 0)
    tex = sb.diffuse_material("Textured", (0.5, 0.5, 0.5))
    noise = tex.node_tree.nodes.new("ShaderNodeTexMagic")  # not modelled: baked by Cycles
    diffuse = tex.node_tree.nodes["Diffuse BSDF"]
    tex.node_tree.links.new(noise.outputs["Color"], diffuse.inputs["Color"])
    cube("textured", material=tex).location = (0, 3, 0)
    # Two 0.8 diffuse lobes added: albedo 1.6 is clamped.
    hot = sb.diffuse_material("Hot", (0.8, 0.8, 0.8))
    add = hot.node_tree.nodes.new("ShaderNodeAddShader")
    d2 = hot.node_tree.nodes.new("ShaderNodeBsdfDiffuse")
    d2.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1)
    out = hot.node_tree.nodes["Material Output"]
    hot.node_tree.links.new(hot.node_tree.nodes["Diffuse BSDF"].outputs[0], add.inputs[0])
    hot.node_tree.links.new(d2.outputs[0], add.inputs[1])
    hot.node_tree.links.new(add.outputs[0], out.inputs["Surface"])
    cube("hot", material=hot).location = (0, 6, 0)
    sb.camera(scene)
    sb.set_world(scene, (1.0, 1.0, 1.0))
    res = export()
    toon_lines = [w for w in res.warnings if w.startswith("Material 'Toon'")]
    assert toon_lines == ["Material 'Toon': Toon BSDF approximated as diffuse (3 objects)"]
    assert any("Textured" in w and "Magic Texture" in w and "baked" in w for w in res.warnings)
    assert any(w.startswith("Material 'Hot': albedo") and "clamped" in w for w in res.warnings)
    assert len(res.warnings) == len(set(res.warnings)) == 3
    m = res.scene.materials
    assert np.allclose(m.albedo[m.names.index("Hot")], 1.0)
    textured = m.names.index("Textured")  # its colour baked to the cube's corners
    assert (m.closures.texture[m.closures.material == textured] >= 0).all()
    assert np.allclose(m.albedo[m.names.index("Toon")], 0.8)  # Toon BSDF's colour


def test_one_approximation_in_many_materials_is_one_line(scene):
    """Five Principled BSDFs with sheen (on six objects) make one line naming three and
    counting the rest, not five lines every render; default Principled BSDFs, all modelled,
    make none."""
    for i in range(5):
        mat = bpy.data.materials.new(f"velvet{i}")  # a default Principled BSDF tree (5.x)
        mat.node_tree.nodes["Principled BSDF"].inputs["Sheen Weight"].default_value = 0.5
        cube(f"c{i}", material=mat).location = (2 * i, 0, 0)
    cube("c5", material=bpy.data.materials["velvet0"]).location = (0, 3, 0)
    cube("c6", material=bpy.data.materials.new("paint")).location = (0, 6, 0)
    sb.camera(scene)
    sb.set_world(scene, (1.0, 1.0, 1.0))
    assert export().warnings == [
        "Materials 'velvet0', 'velvet1', 'velvet2' and 2 more: Principled BSDF sheen, "
        "subsurface scattering, thin film and thin walls are approximated (sheen and thin film "
        "left out, subsurface scattering as diffuse, thin walls as solid) (6 objects)"
    ]


def test_materials_without_a_surface_say_what_cycles_does(scene):
    """Black both in Ember and in Cycles without any shader; with a volume shader only, Cycles
    renders the volume behind a transparent surface (checked with bpy 5.3), Ember an opaque
    black surface: the warning must not claim Cycles agrees."""
    empty, _ = sb._material("Empty")
    fog, out = sb._material("Fog")
    volume = fog.node_tree.nodes.new("ShaderNodeVolumePrincipled")
    fog.node_tree.links.new(volume.outputs[0], out.inputs["Volume"])
    cube("empty", material=empty)
    cube("fog", material=fog).location = (3, 0, 0)
    sb.camera(scene)
    sb.set_world(scene, (1.0, 1.0, 1.0))
    warnings = export().warnings
    assert "Material 'Empty': no surface shader connected: renders black, as in Cycles" in (
        w.removesuffix(" (object 'empty')") for w in warnings
    )
    fog_lines = [w for w in warnings if w.startswith("Material 'Fog'")]
    assert len(fog_lines) == 1 and "volume" in fog_lines[0], warnings
    assert "as in Cycles" not in fog_lines[0] and "Cycles renders the volume" in fog_lines[0]


def test_principled_mix_and_mirror_materials(scene):
    cases = {
        "plastic": sb.node_material(
            "plastic",
            "ShaderNodeBsdfPrincipled",
            Base_Color=(0.2, 0.4, 0.6, 1.0),
            Emission_Color=(1.0, 0.5, 0.25, 1.0),
            Emission_Strength=2.0,
        ),
        "chrome": sb.node_material(
            "chrome",
            "ShaderNodeBsdfPrincipled",
            Base_Color=(0.9, 0.8, 0.7, 1.0),
            Metallic=1.0,
            Roughness=0.0,
        ),
        "mirror": sb.node_material(
            "mirror", "ShaderNodeBsdfAnisotropic", Color=(0.5, 0.6, 0.7, 1.0), Roughness=0.0
        ),
    }
    glow = sb.diffuse_material("glow", (0.6, 0.6, 0.6))  # Mix(diffuse, emission, 0.25)
    em = glow.node_tree.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (1.0, 1.0, 0.0, 1.0)
    em.inputs["Strength"].default_value = 4.0
    mix = glow.node_tree.nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = 0.25
    glow.node_tree.links.new(glow.node_tree.nodes["Diffuse BSDF"].outputs[0], mix.inputs[1])
    glow.node_tree.links.new(em.outputs[0], mix.inputs[2])
    glow.node_tree.links.new(mix.outputs[0], glow.node_tree.nodes["Material Output"].inputs[0])
    cases["glow"] = glow
    for i, mat in enumerate(cases.values()):
        cube(mat.name, material=mat).location = (2 * i, 0, 0)
    sb.camera(scene)
    res = export()
    m = res.scene.materials
    c = m.closures

    def row(name):
        return m.names.index(name)

    def closures_of(name):
        sel = c.material == row(name)
        return c.kind[sel], c.weight[sel], c.fresnel[sel]

    # The Principled BSDF: a dielectric specular layer over its diffuse base, and emission.
    assert m.kind[row("plastic")] == MATERIAL_CLOSURES
    kinds, weights, fresnel = closures_of("plastic")
    assert kinds.tolist() == [CLOSURE_GLOSSY, CLOSURE_DIFFUSE]
    assert fresnel[0] == FRESNEL_SCHLICK_IOR and np.allclose(weights[1], (0.2, 0.4, 0.6))
    assert c.layer[c.material == row("plastic")].tolist() == [1, 0]
    assert np.allclose(m.emission[row("plastic")], (2.0, 1.0, 0.5))
    # A smooth metal: one F82-tint lobe whose f0 is the base colour.
    kinds, weights, fresnel = closures_of("chrome")
    assert kinds.tolist() == [CLOSURE_GLOSSY] and fresnel[0] == FRESNEL_F82
    assert np.allclose(c.f0[c.material == row("chrome")][0], (0.9, 0.8, 0.7))
    # A Glossy BSDF of roughness 0 is the kernel's mirror; Mix of Lambertian and emission a
    # plain diffuse row.
    assert m.kind[row("mirror")] == MATERIAL_MIRROR
    assert np.allclose(m.albedo[row("mirror")], (0.5, 0.6, 0.7))
    assert m.kind[row("glow")] == MATERIAL_DIFFUSE
    assert np.allclose(m.albedo[row("glow")], 0.75 * 0.6)
    assert np.allclose(m.emission[row("glow")], (1.0, 1.0, 0.0))
    assert res.warnings == []  # everything here is modelled


# ---- lights -------------------------------------------------------------------------------
def light_scene(scene):
    sb.camera(scene)
    cube("floor")


@pytest.mark.parametrize(
    "shape, size, size_y, scale, normalize",
    [
        ("SQUARE", 0.5, 0.5, (1, 1, 1), True),
        ("RECTANGLE", 0.5, 1.5, (2, 1, 1), True),
        ("DISK", 0.8, 0.8, (1, 1, 1), True),
        ("ELLIPSE", 0.4, 1.0, (1, 3, 1), True),
        ("RECTANGLE", 0.5, 1.5, (1, 1, 1), False),
    ],
)
def test_area_light_radiance_area_and_orientation(scene, shape, size, size_y, scale, normalize):
    light_scene(scene)
    obj = sb.light(
        scene,
        "AREA",
        "Area",
        120.0,
        (0.5, -0.2, 2.0),
        shape=shape,
        size=size,
        size_y=size_y,
        color=(1.0, 0.5, 0.25),
        exposure=1.0,
        normalize=normalize,
    )
    obj.rotation_euler = (0.4, -0.3, 1.0)
    obj.scale = scale
    res = export()
    al = res.scene.area_lights
    world = np.array(obj.matrix_world)
    u, v = world[:3, 0] * size, world[:3, 1] * (size if shape in ("SQUARE", "DISK") else size_y)
    area = (
        np.linalg.norm(u) * np.linalg.norm(v) * (np.pi / 4 if shape in ("DISK", "ELLIPSE") else 1)
    )
    # |u x v| vs |u||v|: the float32 matrix is orthogonal to ~1e-7 only.
    assert tri_areas_of(al.triangles).sum() == pytest.approx(area, rel=1e-6)
    power = 120.0 * 2.0 * np.array([1.0, 0.5, 0.25])  # energy x 2^exposure x colour
    expect = power / (np.pi * area) if normalize else power / np.pi
    assert np.allclose(al.radiance, expect, rtol=1e-6)
    down = -world[:3, 2] / np.linalg.norm(world[:3, 2])
    assert np.allclose(geometric_normals(al.triangles), down, atol=1e-9)  # emits along local -Z
    assert np.allclose(al.triangles.reshape(-1, 3).mean(axis=0), world[:3, 3], atol=1e-9)
    assert not al.camera_visible.any()  # Blender lights are hidden from camera rays by default


def tri_areas_of(tris: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)


@pytest.mark.parametrize("normalize", [True, False])
def test_point_light_intensity(scene, normalize):
    light_scene(scene)
    sb.light(
        scene,
        "POINT",
        "Point",
        250.0,
        (1, 2, 3),
        shadow_soft_size=0.0,
        color=(0.2, 0.4, 1.0),
        exposure=-1.0,
        normalize=normalize,
    )
    pl = export().scene.point_lights
    power = 250.0 * 0.5 * np.array([0.2, 0.4, 1.0])
    assert np.allclose(pl.position, [(1, 2, 3)])
    assert np.allclose(pl.intensity, [power / (4 * np.pi) if normalize else power / np.pi])
    assert (pl.cos_half_angle == -1).all()


def test_light_node_tree_emission_scales_the_light(scene):
    """Cycles scales a light by its node tree's emission (an Emission node, white x 1 default)."""
    light_scene(scene)
    obj = sb.light(scene, "POINT", "Tinted", 100.0, (0, 0, 3), shadow_soft_size=0.0)
    if obj.data.node_tree is None:
        pytest.skip("lights have no node tree by default before Blender 5.0")
    emission = next(n for n in obj.data.node_tree.nodes if n.bl_idname == "ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 3.0
    emission.inputs["Color"].default_value = (1.0, 0.5, 0.25, 1.0)
    res = export()
    assert np.allclose(
        res.scene.point_lights.intensity, [300 / (4 * np.pi) * np.array([1, 0.5, 0.25])]
    )
    assert res.warnings == []


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("soft", [True, False])
def test_point_light_of_radius_keeps_its_shape(scene, soft, normalize):
    """Radius and Soft Falloff reach the kernel as such (no tessellation, no approximation):
    radiance P / (4 pi^2 r^2) (P / pi without Normalize, as Cycles), written as the intensity
    I with I / (pi r^2) = that radiance."""
    light_scene(scene)
    obj = sb.light(
        scene, "POINT", "Bulb", 100.0, (0, 0, 3), shadow_soft_size=0.25, use_soft_falloff=soft
    )
    obj.data.normalize = normalize
    res = export()
    pl, r = res.scene.point_lights, 0.25
    assert res.scene.area_lights.triangles.shape[0] == 0
    assert pl.radius.tolist() == [r] and pl.soft_falloff.tolist() == [soft]
    radiance = 100.0 / (4 * np.pi**2 * r * r) if normalize else 100.0 / np.pi
    np.testing.assert_allclose(pl.intensity / (np.pi * r * r), radiance, rtol=1e-12)
    assert not pl.camera_visible.any()  # Blender lights: camera rays pass through them
    assert res.warnings == []


def test_spot_light_cone_as_cycles(scene):
    light_scene(scene)
    spot = sb.light(
        scene,
        "SPOT",
        "Spot",
        400.0,
        (0, 0, 4),
        shadow_soft_size=0.0,
        spot_size=math.radians(50.0),
        spot_blend=0.3,
    )
    spot.rotation_euler = (math.radians(20), 0, 0)
    pl = export().scene.point_lights
    cos_half = math.cos(math.radians(25.0))
    assert np.allclose(pl.intensity, 400.0 / (4 * np.pi))  # no renormalisation to the cone
    assert pl.cos_half_angle[0] == pytest.approx(cos_half)
    assert pl.spot_smooth[0] == pytest.approx((1 - cos_half) * 0.3)  # scene/light.cpp
    axis = -np.array(spot.matrix_world)[:3, 2]
    assert np.allclose(pl.spot_direction[0], axis / np.linalg.norm(axis))


@pytest.mark.parametrize("normalize", [True, False])
def test_sun_irradiance_direction_and_angle(scene, normalize):
    light_scene(scene)
    sun = sb.light(
        scene,
        "SUN",
        "Sun",
        3.0,
        (0, 0, 9),
        angle=math.radians(10.0),
        color=(1.0, 0.8, 0.6),
        normalize=normalize,
    )
    sun.rotation_euler = (0.5, 0.2, 0.0)
    sl = export().scene.sun_lights
    half = math.radians(5.0)
    irr = 3.0 * np.array([1.0, 0.8, 0.6]) * (1 if normalize else np.pi * math.sin(half) ** 2)
    assert np.allclose(sl.irradiance, [irr])
    assert sl.half_angle[0] == pytest.approx(half)
    towards = np.array(sun.matrix_world)[:3, 2]
    assert np.allclose(sl.direction[0], towards / np.linalg.norm(towards))


def test_world_colour_times_strength(scene):
    light_scene(scene)
    sb.set_world(scene, (0.2, 0.3, 0.4), 2.5)
    assert np.allclose(export().scene.world_radiance, (0.5, 0.75, 1.0))
    scene.world.node_tree.nodes.clear()  # a node tree without an output is black in Cycles
    assert export().scene.world_radiance == (0.0, 0.0, 0.0)
    scene.world = None
    assert export().scene.world_radiance == (0.0, 0.0, 0.0)


# ---- camera ------------------------------------------------------------------------------------
CAMERA_CASES = [
    # (type, fit, W, H, pixel aspect, shift)
    ("PERSP", "AUTO", 64, 48, (1, 1), (0, 0)),
    ("PERSP", "AUTO", 48, 64, (1, 1), (0.1, -0.2)),
    ("PERSP", "HORIZONTAL", 48, 64, (1, 1), (0, 0.3)),
    ("PERSP", "VERTICAL", 64, 48, (2, 1), (-0.25, 0)),
    ("PERSP", "AUTO", 60, 50, (1, 1.5), (0.2, 0.1)),
    ("ORTHO", "AUTO", 64, 48, (1, 1), (0.1, 0.2)),
    ("ORTHO", "VERTICAL", 40, 64, (1, 2), (0, -0.1)),
    ("ORTHO", "HORIZONTAL", 64, 40, (3, 1), (0.3, 0)),
]


@pytest.mark.parametrize("kind, fit, width, height, aspect, shift", CAMERA_CASES)
def test_screen_window_matches_view_frame(scene, kind, fit, width, height, aspect, shift):
    cam = sb.camera(scene, eye=(1, -5, 2), target=(0, 0, 0.5), lens=35.0)
    cam.data.type = kind
    cam.data.sensor_fit = fit
    cam.data.sensor_width, cam.data.sensor_height = 32.0, 18.0
    cam.data.ortho_scale = 5.0
    cam.data.shift_x, cam.data.shift_y = shift
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x, r.pixel_aspect_y = aspect
    got = export().scene.camera
    frame = np.array([tuple(v) for v in cam.data.view_frame(scene=scene)])
    if kind == "PERSP":
        xy = frame[:, :2] / -frame[:, 2:3]  # the frame at depth 1
    else:
        xy = frame[:, :2]
    expect = (xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max())
    assert np.allclose(got.screen_window, expect, atol=1e-6)
    assert got.projection == ("orthographic" if kind == "ORTHO" else "perspective")
    assert (got.width, got.height) == (width, height)


@pytest.mark.parametrize("kind, fit, width, height, aspect, shift", CAMERA_CASES)
def test_viewport_camera_from_the_regions_matrices(scene, kind, fit, width, height, aspect, shift):
    """The Rendered viewport reads a region's view and window matrices. A camera's own
    projection (Object.calc_matrix_camera, what the viewport draws in camera view without
    zoom) must give the camera the exporter builds from its settings."""
    cam = sb.camera(scene, eye=(1, -5, 2), target=(0, 0, 0.5), lens=35.0)
    cam.data.type, cam.data.sensor_fit = kind, fit
    cam.data.sensor_width, cam.data.sensor_height = 32.0, 18.0
    cam.data.ortho_scale = 5.0
    cam.data.shift_x, cam.data.shift_y = shift
    cam.data.clip_start, cam.data.clip_end = 0.2, 50.0
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.pixel_aspect_x, r.pixel_aspect_y = aspect
    expected = export().scene.camera
    depsgraph = bpy.context.evaluated_depsgraph_get()
    window = cam.calc_matrix_camera(
        depsgraph, x=width, y=height, scale_x=aspect[0], scale_y=aspect[1]
    )
    view = np.linalg.inv(np.array(cam.matrix_world))
    got = camera_from_view(view, np.array(window), width, height)
    assert got.projection == expected.projection and (got.width, got.height) == (width, height)
    assert np.allclose(got.screen_window, expected.screen_window, rtol=1e-5, atol=1e-6)
    assert np.allclose(got.world_from_camera, expected.world_from_camera, atol=1e-9)
    assert np.isclose(got.clip_start, 0.2, rtol=1e-5) and np.isclose(got.clip_end, 50.0, rtol=1e-5)


def test_orthographic_viewport_clipping_behind_the_eye_moves_the_origin_back(scene):
    """Blender's orthographic views clip from a negative depth; the kernel clips from 0, so
    the camera moves back to the near plane: the same pixel's ray covers the same line."""
    near, far, half = -4.0, 6.0, 2.0
    window = np.array(
        [
            [1 / half, 0, 0, 0],
            [0, 1 / half, 0, 0],
            [0, 0, -2 / (far - near), -(far + near) / (far - near)],
            [0, 0, 0, 1],
        ]
    )
    view = np.linalg.inv(np.array(Matrix.Translation((1.0, 2.0, 3.0))))
    got = camera_from_view(view, window, 8, 8)
    assert got.projection == "orthographic" and got.screen_window == (-2.0, 2.0, -2.0, 2.0)
    assert (got.clip_start, got.clip_end) == (0.0, far - near)
    assert np.allclose(got.world_from_camera[:3, 3], (1.0, 2.0, 3.0 - near))


def test_camera_matrix_clip_dof_and_percentage(scene):
    target = bpy.data.objects.new("focus", None)
    target.location = (0.3, 2.0, 0.9)
    scene.collection.objects.link(target)
    cam = sb.camera(scene, eye=(0, -3, 1), target=(0, 0, 1), lens=40.0)
    cam.scale = (2.0, 2.0, 2.0)  # scale is removed, as Cycles does
    cam.data.clip_start, cam.data.clip_end = 0.05, 80.0
    cam.data.dof.use_dof = True
    cam.data.dof.aperture_fstop = 2.0
    cam.data.dof.focus_object = target
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 101, 75, 50
    got = export().scene.camera
    assert (got.width, got.height) == (50, 37)  # integer division, as Blender
    m = np.array(cam.matrix_world)
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0)
    assert np.allclose(got.world_from_camera, m, atol=1e-6)
    assert (got.clip_start, got.clip_end) == pytest.approx((0.05, 80.0))
    assert got.aperture_radius == pytest.approx(40.0e-3 / (2 * 2.0))
    assert got.focus_distance == pytest.approx(5.0, rel=1e-6)  # depth along the view axis
    cam.data.dof.focus_object = None
    cam.data.dof.focus_distance = 3.5
    assert export().scene.camera.focus_distance == pytest.approx(3.5)


def test_camera_override_and_resolution_arguments(scene):
    sb.cornell_box(scene, "emissive")
    other = sb.camera(scene, eye=(0, -2, 1.5), target=(0, 0, 1), lens=20.0, name="Other")
    scene.camera = bpy.data.objects["Camera"]
    got = export(camera_object=other, resolution=(30, 20)).scene.camera
    assert np.allclose(got.world_from_camera[:3, 3], (0, -2, 1.5), atol=1e-6)
    assert (got.width, got.height) == (30, 20)


@pytest.mark.parametrize(
    "border", [(0.25, 0.75, 0.1, 0.6), (0.0, 0.33, 0.5, 1.0), (0.1, 0.9, 0.01, 0.99)]
)
def test_border_crop_is_the_pixels_cycles_renders(scene, tmp_path, border):
    """Cycles renders the full frame and the bordered frame with the same per-pixel samples
    (its sampling is keyed on full-frame pixels), so the bordered image must be exactly the
    crop window of the full one."""
    sb.cornell_box(scene, "emissive", resolution=(40, 30))
    r = scene.render
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 2
    scene.cycles.use_denoising = False
    r.image_settings.file_format = "OPEN_EXR"
    full = render_exr(scene, tmp_path / "full.exr")
    r.use_border, r.use_crop_to_border = True, True
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = border
    cropped = render_exr(scene, tmp_path / "crop.exr")
    crop = export().scene.camera.crop
    assert crop is not None
    x0, y0, w, h = crop
    assert cropped.shape[:2] == (h, w)
    assert np.array_equal(cropped, full[y0 : y0 + h, x0 : x0 + w])
    assert export(border=border).scene.camera.crop == crop


def render_exr(scene, path) -> np.ndarray:
    """Render with the scene's engine to an EXR and read it back, row 0 = top."""
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(str(path))
    try:
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[::-1]


def test_empty_border_is_a_scene_error(scene):
    sb.cornell_box(scene, "emissive", resolution=(40, 30))
    with pytest.raises(SceneError, match="border"):
        export(border=(0.5, 0.51, 0.2, 0.8))


# ---- speed ---------------------------------------------------------------------------------------
def test_one_million_triangles_export_time(scene):
    """Acceptance 4: 1M triangles export in well under 2 s. Reports the figure (the machine is
    shared, so a timing assert would test the neighbours); asserts only a gross bound."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=709, y_subdivisions=709, size=10)
    grid = bpy.context.object
    bpy.ops.object.shade_smooth()
    sb.camera(scene, eye=(0, -20, 10), target=(0, 0, 0))
    dg = sb.depsgraph()
    tris = len(grid.evaluated_get(dg).data.loop_triangles)
    assert tris >= 1_000_000
    first = export_scene(dg)
    second = export_scene(dg)
    print(
        f"\nexport of {tris} smooth triangles: {first.stats['seconds']:.3f} s first, "
        f"{second.stats['seconds']:.3f} s again"
    )
    assert first.scene.mesh.triangles.shape[0] == tris
    assert first.scene.mesh.corner_normals is not None
    assert min(first.stats["seconds"], second.stats["seconds"]) < 10.0
