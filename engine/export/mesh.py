"""Evaluated Blender geometry -> one world-space kernel `Mesh`.

Each mesh datablock is triangulated and read once, with bulk `foreach_get` reads into buffers of
the attribute's own dtype (reads with a mismatched dtype were 4-5x slower; 1M triangles in well
under a second), and cached by the
evaluated datablock, so every further instance only costs a matrix product. Shading normals
follow `Mesh.normals_domain` (POINT: vertex normals, CORNER: split/custom normals, FACE: flat,
stored as None). World normals use the inverse transpose; a mirroring transform (det < 0)
reverses the winding so the geometric normal keeps facing the shading normal's side, as Cycles
does (scene/mesh.cpp, `transform_negative_scale`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...kernel import Mesh
from ...kernel.scene import MAX_COORDINATE
from . import surface_bake
from .materials import MaterialTable
from .surface_bake import ATTRIBUTE_PREFIX, BakeJob


@dataclass(frozen=True)
class MeshData:
    """Local-space triangles of one datablock, shared by all its instances."""

    positions: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) int32 vertex indices
    slots: np.ndarray  # (T,) int32 material slot of each triangle (>= 0)
    used_slots: np.ndarray  # (S,) int32 distinct entries of `slots`
    # Shading normals, None when all flat: (N, 3) float32 unit vectors (per vertex or per
    # corner) and the (T, 3) int32 index of each triangle corner's normal. Instances transform
    # the N normals, then gather: cheaper than transforming T x 3 corner normals.
    normals: np.ndarray | None
    normal_index: np.ndarray | None
    corners: np.ndarray | None = None  # (T, 3) int32 loop (corner) of each triangle corner

    @property
    def triangle_count(self) -> int:
        return self.triangles.shape[0]


def read_mesh(mesh) -> MeshData:
    """Triangulated arrays of an evaluated `bpy.types.Mesh` (one bulk read per attribute)."""
    n_vert = len(mesh.vertices)
    positions = np.empty(n_vert * 3, np.float32)
    if n_vert:  # a mesh without vertices has no "position" attribute at all (KeyError)
        mesh.attributes["position"].data.foreach_get("vector", positions)
    positions = positions.reshape(n_vert, 3)
    corner_vert = np.empty(len(mesh.loops), np.int32)
    if corner_vert.size == 0:  # no vertices, or loose ones and edges only: nothing to render
        empty = np.zeros((0, 3), np.int32)
        return MeshData(positions, empty, np.zeros(0, np.int32), np.zeros(0, np.int32), None, None)
    mesh.attributes[".corner_vert"].data.foreach_get("value", corner_vert)
    corners, face_of_tri = triangulate(mesh, positions, corner_vert)
    triangles = corner_vert[corners]

    slots = np.zeros(triangles.shape[0], np.int32)
    mat_attr = mesh.attributes.get("material_index")
    if mat_attr is not None and mat_attr.domain == "FACE" and triangles.shape[0]:
        per_face = np.empty(len(mesh.polygons), np.int32)
        mat_attr.data.foreach_get("value", per_face)
        # Blender clamps indices into the slot range when rendering; negatives become 0 here.
        slots = np.maximum(per_face[face_of_tri], 0)

    normals, normal_index = None, None
    domain = mesh.normals_domain
    if domain == "POINT" and triangles.shape[0]:
        normals = np.empty(n_vert * 3, np.float32)
        mesh.vertex_normals.foreach_get("vector", normals)
        normals, normal_index = normals.reshape(n_vert, 3), triangles
    elif domain == "CORNER" and triangles.shape[0]:  # sharp edges, custom split normals
        normals = np.empty(len(mesh.loops) * 3, np.float32)
        mesh.corner_normals.foreach_get("vector", normals)
        normals, normal_index = normals.reshape(-1, 3), corners
    # FACE: flat everywhere, the kernel uses the geometric normal.
    return MeshData(positions, triangles, slots, np.unique(slots), normals, normal_index, corners)


def read_attributes(mesh, data: MeshData, names: set[str]) -> dict[str, np.ndarray]:
    """(T, 3, k) float32 per-corner values of the attributes texture programs read (names as
    kernel.Mesh.attributes has them; "any:<name>" is a UV map, a colour attribute or a
    vector attribute of that name). One a mesh lacks is left out: the kernel reads 0, as
    Cycles does for a missing attribute."""
    out = {}
    for name in sorted(names):
        values = _corner_values(mesh, data, name)
        if values is not None:
            values = np.nan_to_num(np.asarray(values, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            out[name] = np.ascontiguousarray(values)
    return out


def _corner_values(mesh, data: MeshData, name: str) -> np.ndarray | None:
    kind, _, label = name.partition(":")
    if name == "object":
        return data.positions[data.triangles]
    if name == "generated":  # Cycles' mesh_texture_space: (co - loc) / size * 0.5 + 0.5
        loc = np.asarray(mesh.texspace_location, np.float64)
        size = np.asarray(mesh.texspace_size, np.float64)
        inv = np.where(size != 0, 0.5 / np.where(size != 0, size, 1), 0)
        return (data.positions[data.triangles] - loc) * inv + 0.5
    if kind == "tangent":
        return _tangents(mesh, data, label)
    if kind in ("uv", "any"):
        layer = _uv_layer(mesh, label, kind == "uv")
        if layer is not None:
            uv = np.empty(len(mesh.loops) * 2, np.float32)
            layer.uv.foreach_get("vector", uv)
            return uv.reshape(-1, 2)[data.corners]
    if kind in ("color", "any"):
        attr = _colour_attribute(mesh, label, kind == "color")
        if attr is not None:
            rgba = np.empty(len(attr.data) * 4, np.float32)
            attr.data.foreach_get("color", rgba)  # scene linear, byte colours decoded
            index = data.corners if attr.domain == "CORNER" else data.triangles
            return rgba.reshape(-1, 4)[index]
    return None


def _tangents(mesh, data: MeshData, label: str) -> np.ndarray | None:
    """(T, 3, 4) MikkTSpace tangents (xyz, bitangent sign) of UV map `label` (the render one
    when empty), as Cycles computes them for a Normal Map; None without that map, or for
    n-gons (Blender computes tangents of triangles and quads only)."""
    layer = _uv_layer(mesh, label, True)
    if layer is None:
        return None
    try:
        mesh.calc_tangents(uvmap=layer.name)
    except RuntimeError:
        return None
    n = len(mesh.loops)
    tangent, sign = np.empty(n * 3, np.float32), np.empty(n, np.float32)
    mesh.loops.foreach_get("tangent", tangent)
    mesh.loops.foreach_get("bitangent_sign", sign)
    mesh.free_tangents()
    values = np.concatenate([tangent.reshape(n, 3), sign[:, None]], axis=1)
    return values[data.corners]


def _uv_layer(mesh, label: str, default_to_render: bool):
    if label:
        return mesh.uv_layers.get(label)
    if not default_to_render:
        return None
    return next((layer for layer in mesh.uv_layers if layer.active_render), None)


def _colour_attribute(mesh, label: str, default_to_render: bool):
    attrs = mesh.color_attributes
    if label:
        attr = attrs.get(label)
    elif default_to_render and 0 <= attrs.render_color_index < len(attrs):
        attr = attrs[attrs.render_color_index]
    else:
        attr = None
    return attr if attr is not None and attr.domain in ("POINT", "CORNER") else None


def triangulate(mesh, positions: np.ndarray, corner_vert: np.ndarray):
    """(T, 3) int32 corner (loop) indices of Blender's loop triangles and (T,) int32 face of each.

    Meshes of triangles and quads are split here in numpy, as Blender's tessellation does
    (blenkernel mesh_tessellate.cc: a quad is cut along corners 0-2 unless
    is_quad_flip_v3_first_third_fast says that diagonal lies outside it, then along 1-3; Blender
    uses a variant of that test with the face normal when normals are cached, which agrees for
    planar quads), because reading
    `loop_triangles` goes through per-item RNA and costs ~5x more. Meshes with n-gons read
    Blender's own triangles (polyfill)."""
    n_face = len(mesh.polygons)
    start = np.empty(n_face, np.int32)
    mesh.polygons.foreach_get("loop_start", start)
    total = np.diff(np.append(start, np.int32(corner_vert.shape[0])))
    if n_face == 0 or total.min() < 3 or total.max() > 4:
        n_tri = len(mesh.loop_triangles)
        corners = np.empty(n_tri * 3, np.int32)
        mesh.loop_triangles.foreach_get("loops", corners)
        face_of_tri = np.empty(n_tri, np.int32)
        mesh.loop_triangle_polygons.foreach_get("value", face_of_tri)
        return corners.reshape(n_tri, 3), face_of_tri
    is_quad = total == 4
    quads = start[is_quad]
    p = [positions[corner_vert[quads + k]] for k in range(4)]
    d_13 = p[2] - p[0]
    # Broken (NaN/Inf) vertices give NaN here; their triangles are dropped later with a warning.
    with np.errstate(invalid="ignore", over="ignore"):
        flip = np.einsum("ij,ij->i", np.cross(p[1] - p[0], d_13), np.cross(p[3] - p[0], d_13)) > 0
    # Two triangles per quad, one per triangle face, in face order (Blender's order).
    tri_per_face = np.where(is_quad, 2, 1)
    first = np.cumsum(tri_per_face) - tri_per_face
    corners = np.empty((int(tri_per_face.sum()), 3), np.int32)
    tris = ~is_quad
    corners[first[tris]] = start[tris, None] + np.arange(3, dtype=np.int32)
    # (0, 1, 2) + (0, 2, 3), or flipped "out of the degenerate 0-2 state": (0, 1, 3) + (1, 2, 3).
    a = np.where(flip[:, None], [0, 1, 3], [0, 1, 2]).astype(np.int32)
    b = np.where(flip[:, None], [1, 2, 3], [0, 2, 3]).astype(np.int32)
    corners[first[is_quad]] = quads[:, None] + a
    corners[first[is_quad] + 1] = quads[:, None] + b
    face_of_tri = np.repeat(np.arange(n_face, dtype=np.int32), tri_per_face)
    return corners, face_of_tri


def object_materials(obj, data) -> list:
    """Effective material of each slot: the evaluated object's slots (object- or data-linked),
    or the mesh's own list when the object has fewer slots (geometry-nodes instances)."""
    slots = [s.material for s in obj.material_slots]
    own = list(getattr(data, "materials", []))
    return slots if len(slots) >= len(own) and slots else own


class MeshCache:
    """MeshData of evaluated meshes, each read once. Keyed by the evaluated datablock's address,
    which every instance of one mesh shares while the depsgraph lives: enough for one export.
    `reads` counts the meshes read from Blender (the expensive part of an export)."""

    def __init__(self) -> None:
        self.entries: dict = {}
        self.attribute_entries: dict = {}
        self.reads = 0

    def key(self, obj):
        return obj.data.as_pointer()

    def get(self, obj) -> MeshData:
        """The MeshData of an evaluated object's mesh, read on first use."""
        key = self.key(obj)
        data = self.entries.get(key)
        if data is None:
            data = self.entries[key] = read_mesh(obj.data)
            self.reads += 1
        return data

    def attributes(self, obj, names: set[str], baker=None) -> dict[str, np.ndarray]:
        """The per-corner attributes `names` of an evaluated object's mesh, read once; those
        named "bake:..." baked by `baker` (MeshCollector.bake)."""
        key = (self.key(obj), frozenset(names))
        values = self.attribute_entries.get(key)
        if values is None:
            data = self.get(obj)
            values = read_attributes(obj.data, data, names)
            baked = sorted(n for n in names if n.startswith(ATTRIBUTE_PREFIX))
            if baked and baker is not None:
                values.update(baker(obj, data, baked))
            self.attribute_entries[key] = values
        return values

    def keep_only(self, keys: set) -> None:
        """Drop the entries the last export did not use (deleted or hidden objects)."""
        self.entries = {k: v for k, v in self.entries.items() if k in keys}
        self.attribute_entries = {k: v for k, v in self.attribute_entries.items() if k[0] in keys}


class PersistentMeshCache(MeshCache):
    """A MeshCache that outlives one export (the viewport's): only objects whose geometry
    changed are read again. An evaluated mesh's address alone is not a safe key across
    evaluations (a freed mesh's address is reused), so the original object's name joins it:
    an object re-evaluated with new geometry is reported by the depsgraph and `invalidate`d,
    and any other object reusing an address has another name."""

    def key(self, obj):
        return obj.original.name_full, obj.data.as_pointer()

    def invalidate(self, object_names: set[str]) -> None:
        """Forget the meshes of these original objects (their geometry changed)."""
        self.entries = {k: v for k, v in self.entries.items() if k[0] not in object_names}
        self.attribute_entries = {k: v for k, v in self.attribute_entries.items()
                                  if k[0][0] not in object_names}  # fmt: skip


class MeshCollector:
    """Accumulates instances of cached datablocks into world-space arrays."""

    def __init__(self, materials: MaterialTable, cache: MeshCache | None = None) -> None:
        self.materials = materials
        self.cache = MeshCache() if cache is None else cache
        self.used_keys: set = set()  # the cache entries this export placed
        self.vertices: list[np.ndarray] = []
        self.triangles: list[np.ndarray] = []
        self.material_ids: list[np.ndarray] = []
        self.normals: list[np.ndarray | None] = []
        self.attributes: list[dict[str, np.ndarray]] = []
        self.vertex_count = 0
        self.placements = 0

    def geometry(self, obj) -> MeshData:
        """MeshData of an evaluated object's mesh, from the cache (read on first use)."""
        self.used_keys.add(self.cache.key(obj))
        return self.cache.get(obj)

    def bake(self, obj, data: MeshData, names: list[str]) -> dict[str, np.ndarray]:
        """Corner colours of the baked inputs `names` on this mesh (surface_bake.py); where
        baking fails, the inputs' own values, with a warning."""
        mesh = obj.data
        uv = {
            layer.name: _corner_values(mesh, data, "uv:" + layer.name) for layer in mesh.uv_layers
        }
        colours = {a.name: _corner_values(mesh, data, "color:" + a.name)
                   for a in mesh.color_attributes}  # fmt: skip
        texspace = (tuple(mesh.texspace_location), tuple(mesh.texspace_size))
        specs = [self.materials.bake_spec(n) for n in names]
        jobs = [
            BakeJob(
                spec["material"],
                spec["node"],
                spec["input"],
                name,
                data.positions,
                data.triangles,
                {k: v for k, v in uv.items() if v is not None},
                {k: v for k, v in colours.items() if v is not None},
                texspace,
            )  # fmt: skip
            for name, spec in zip(names, specs, strict=True)
            if spec is not None
        ]
        try:
            baked = surface_bake.bake(jobs)
        except (surface_bake.BakeFailed, OSError, RuntimeError) as exc:  # never stops the export
            self.materials.warnings.add(
                f"Object '{obj.name}': material inputs could not be baked ({exc}): their own "
                "values are used", obj.name,
            )  # fmt: skip
            baked = None
        out = {}
        for job, spec, values in zip(jobs, [s for s in specs if s is not None],
                                     baked or [None] * len(jobs), strict=True):  # fmt: skip
            if values is None:
                values = np.broadcast_to(
                    np.append(spec["default"], 1.0), (data.triangle_count, 3, 4)
                )
            out[job.name] = np.ascontiguousarray(values, np.float32)
        return out

    @property
    def mesh_count(self) -> int:
        """Distinct meshes with triangles that this export placed."""
        return sum(1 for k in self.used_keys if self.cache.entries[k].triangle_count)

    def add(self, data: MeshData, world: np.ndarray, materials: list, user: str,
            obj=None) -> None:  # fmt: skip
        """Place `data` (of evaluated object `obj`, whose attributes textures may read) with
        the (4, 4) float64 object-to-world matrix `world`."""
        if data.triangle_count == 0:
            return
        m3 = world[:3, :3]
        det = float(np.linalg.det(m3))
        if not np.isfinite(world).all():
            self.materials.warnings.add(
                f"Object '{user}': transform has NaN or Inf values, not rendered", user
            )
            return
        if abs(det) < 1e-300:
            return  # zero scale: the object has no area, Cycles renders nothing either
        rows = np.array([self.materials.row(m) for m in materials] or [self.materials.row(None)])
        self.materials.used_by(set(rows[np.minimum(data.used_slots, rows.size - 1)]), user)
        mat_ids = rows[np.minimum(data.slots, rows.size - 1)].astype(np.int32)
        names = self.materials.attribute_names(set(mat_ids.tolist())) if obj is not None else ()
        attributes = dict(self.cache.attributes(obj, names, self.bake)) if names else {}
        for name, values in attributes.items():
            if name.startswith("tangent:"):  # directions, transformed as Cycles: as normals
                xyz = _transform_normals(values[..., :3].reshape(-1, 3), m3).reshape(-1, 3, 3)
                attributes[name] = np.concatenate([xyz, values[..., 3:]], axis=2)

        # float64 world positions; the identity (a single big mesh, typically) is just a cast.
        verts = data.positions.astype(np.float64)
        if not np.array_equal(m3, np.eye(3)):
            verts = verts @ m3.T
        verts += world[:3, 3]
        tris = data.triangles + self.vertex_count if self.vertex_count else data.triangles
        normals = None
        if data.normals is not None:
            normals = _transform_normals(data.normals, m3)[data.normal_index]
        if det < 0:
            tris = tris[:, ::-1]
            normals = None if normals is None else normals[:, ::-1]
            attributes = {k: v[:, ::-1] for k, v in attributes.items()}
        verts, tris, mat_ids, normals, attributes = self._drop_invalid(
            verts, tris, mat_ids, normals, attributes, user
        )
        self.attributes.append(attributes)
        self.vertices.append(verts)
        self.triangles.append(np.ascontiguousarray(tris, np.int32))
        self.material_ids.append(mat_ids)
        self.normals.append(normals)
        self.vertex_count += verts.shape[0]
        self.placements += 1

    def _drop_invalid(self, verts, tris, mat_ids, normals, attributes, user: str):
        """Skip triangles with a NaN, Inf or beyond-1e20-m corner (a broken import, an overflowing
        transform): the kernel would refuse the whole scene (issue 5: a broken object should not
        stop a render). Says how many, per object. Zero-area triangles are kept: the kernel gives
        them area 0 and they are never hit or sampled. NaN shading normals (Blender's normals of
        faces next to a NaN vertex) fall back to flat shading. One isfinite pass when all is well.
        """
        if np.isfinite(verts).all() and np.abs(verts).max(initial=0.0) <= MAX_COORDINATE:
            bad_vertex = None
        else:
            bad_vertex = ~(np.isfinite(verts) & (np.abs(verts) <= MAX_COORDINATE)).all(axis=1)
        if bad_vertex is not None:
            local = tris - self.vertex_count  # the triangles index this instance's vertices
            keep = ~bad_vertex[local].any(axis=1)
            dropped = int((~keep).sum())
            self.materials.warnings.add(
                f"Object '{user}': skipped {dropped} of {keep.size} triangles with NaN, Inf or "
                f"out-of-range (beyond {MAX_COORDINATE:g} m) coordinates",
                user,
            )
            verts = np.where(bad_vertex[:, None], 0.0, verts)  # unreferenced now; kept finite
            tris, mat_ids = tris[keep], mat_ids[keep]
            normals = None if normals is None else normals[keep]
            attributes = {k: v[keep] for k, v in attributes.items()}
        if normals is not None and not np.isfinite(normals).all():
            bad = ~np.isfinite(normals).all(axis=(1, 2))
            normals = normals.copy()
            normals[bad] = _flat_normals(verts[tris[bad] - self.vertex_count])
            self.materials.warnings.add(
                f"Object '{user}': {int(bad.sum())} triangles with NaN shading normals shaded flat",
                user,
            )
        return verts, tris, mat_ids, normals, attributes

    @property
    def triangle_count(self) -> int:
        return sum(t.shape[0] for t in self.triangles)

    def build(self) -> Mesh:
        if not self.triangles:
            return Mesh.empty()
        vertices = _join(self.vertices)
        triangles = _join(self.triangles)
        material_ids = _join(self.material_ids)
        normals = None
        if any(n is not None for n in self.normals):
            # One array for all triangles: flat instances get their geometric normal.
            parts = []
            for verts_tri, n in zip(self.triangles, self.normals, strict=True):
                parts.append(n if n is not None else _flat_normals(vertices[verts_tri]))
            normals = _join(parts)
        return Mesh(
            vertices, triangles, material_ids, normals, attributes=self._joined_attributes()
        )

    def _joined_attributes(self) -> dict[str, np.ndarray]:
        """Each attribute over all triangles: zeros on instances that lack it."""
        names = set().union(*self.attributes)
        out = {}
        for name in sorted(names):
            k = next(a[name].shape[2] for a in self.attributes if name in a)
            parts = [a.get(name, np.zeros((t.shape[0], 3, k), np.float32))
                     for a, t in zip(self.attributes, self.triangles, strict=True)]  # fmt: skip
            out[name] = _join(parts)
        return out


def _join(parts: list[np.ndarray]) -> np.ndarray:
    """Concatenate, without copying a single part (a scene of one big mesh)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _transform_normals(normals: np.ndarray, m3: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit normals through the inverse transpose of m3 (PBRT 4e section 3.10.3),
    renormalised; a rotation with uniform scale only needs the rotation."""
    gram = m3.T @ m3
    scale2 = gram[0, 0]
    if np.allclose(gram, scale2 * np.eye(3), rtol=1e-6, atol=0.0):
        if np.allclose(m3, np.eye(3) * np.sqrt(scale2), rtol=1e-7, atol=0.0):
            return normals  # identity up to scale: already world normals
        return normals @ (m3 / np.sqrt(scale2)).T.astype(np.float32)
    out = normals @ np.linalg.inv(m3).astype(np.float32)  # n @ M^-1 = (M^-T n^T)^T
    length = np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]
    return out / np.where(length > 0, length, 1.0)


def _flat_normals(corners: np.ndarray) -> np.ndarray:
    """(T, 3, 3) corner normals equal to each triangle's unit geometric normal."""
    ng = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(ng, axis=1, keepdims=True)
    ng = np.where(length > 0, ng / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    return np.repeat(ng[:, None, :], 3, axis=1).astype(np.float32)
