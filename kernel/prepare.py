"""A Scene made ready to trace: the kernel frame, triangle tables, BVHs, materials and lights.

The kernel frame is the scene re-centred on its bounding box (all meshes, area lights and point
lights) in float64 and scaled by a power of two so its largest coordinate lies in [1, 2). Only
then is anything rounded to float32, so the absolute position and the size of a scene do not
matter (float32 spacing is 7.8 mm at 1e5 m, but ~1e-7 of the scene's size in this frame), and
Embree's float32 arithmetic works on unit-sized numbers. Scaling by a power of two changes
exponents only. Radiometry in the frame: radiance, irradiance and pdf ratios are unchanged;
point-light intensity I becomes I scale^2 (E = I / d^2); everything emitted is divided by the
scene's radiance scale (a power of two at least the largest emission), so float32 products stay
far from overflow; the film multiplies it back.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import numpy as np

from .accel import Accel
from .camera import PixelFilter, generate_rays
from .closures import ClosureTable
from .environment import EnvironmentEmitter
from .geometry import Triangles, scene_bounds, unit_scale
from .lights import LightSampler, PointEmitters, SunEmitters, TriangleEmitters, WorldEmitter
from .rectangles import RectangleEmitters, pair_rectangles, rectangle_frames
from .sampler import Sampler
from .scene import CLOSURE_HOLDOUT, CLOSURE_TRANSPARENT, MATERIAL_CLOSURES, MATERIAL_MIRROR, Scene
from .settings import RenderSettings
from .surface import limits_for
from .texture_nodes import SceneTextures
from .textures import image_peak, srgb_to_linear
from .vec import F32, max3


@dataclass(frozen=True)
class Frame:
    """kernel position = (world position - centre) * scale."""

    centre: np.ndarray
    scale: float
    radius: float  # half the bounding box's diagonal, in the frame (light power weights)


def scene_frame(scene: Scene) -> Frame:
    pts = scene.point_lights
    lo, hi = scene_bounds(
        scene.mesh.vertices, scene.area_lights.triangles, pts.position - pts.radius[:, None],
        pts.position + pts.radius[:, None],
    )  # fmt: skip
    centre = 0.5 * (lo + hi)
    peak = float(np.abs(np.concatenate([lo - centre, hi - centre])).max())
    scale = unit_scale(peak)
    return Frame(centre, scale, float(0.5 * np.linalg.norm(hi - lo)) * scale)


def radiance_scale(scene: Scene, frame: Frame) -> float:
    """A power of two >= every emitted quantity in the kernel frame (1 for an unlit scene)."""
    pts = scene.point_lights
    areal = np.where(pts.radius > 0, np.pi * pts.radius**2, 0)
    point_le = pts.intensity / np.where(areal > 0, areal, frame.scale**-2)[:, None]
    suns = scene.sun_lights
    sin2 = np.sin(suns.half_angle) ** 2
    sun_le = suns.irradiance / np.where(sin2 > 0, np.pi * sin2, 1)[:, None]
    values = [
        scene.materials.emission,
        scene.area_lights.radiance,
        point_le,
        suns.irradiance,
        sun_le,
        np.asarray(scene.world_radiance)[None],
    ]
    env = scene.environment
    if env is not None:
        top = image_peak(env.image)
        top = float(srgb_to_linear(np.float32(top))) if env.encoding == "srgb" else top
        values.append(env.strength * top)
    peak = max((float(v.max()) for v in values if v.size), default=0.0)
    if not (np.isfinite(peak) and peak > 0):
        return 1.0
    return float(2.0 ** np.ceil(np.log2(peak)))


class PreparedScene:
    """A Scene in the kernel frame with its BVHs, material tables and light sampler."""

    def __init__(self, scene: Scene, settings: RenderSettings) -> None:
        self.scene = scene
        self.settings = settings
        self.sampler = Sampler(settings.sampler, settings.seed, settings.samples)
        self.mis_power = settings.mis_exponent
        self.has_lens = scene.camera.aperture_radius > 0
        self.pixel_filter = PixelFilter(settings.pixel_filter, settings.filter_width)
        self.frame = frame = scene_frame(scene)
        self.radiance_scale = r_scale = radiance_scale(scene, frame)
        mesh, mats = scene.mesh, scene.materials
        corners = (mesh.vertices[mesh.triangles] - frame.centre) * frame.scale
        self.tris = tris = Triangles.from_corners(corners)
        # What a hit reads, gathered by one call: p0, e1, e2, ng, spawn offset (13, T).
        self.tri_table = np.concatenate([tris.p0, tris.e1, tris.e2, tris.ng, tris.offset[None]])
        self.accel = Accel(corners)
        self.material = mesh.material_ids.astype(np.int64)
        self.normals = (
            None
            if mesh.corner_normals is None
            else np.ascontiguousarray(mesh.corner_normals.reshape(-1, 9).T, F32)
        )
        self.kind = mats.kind.astype(np.int64)
        self.albedo = np.ascontiguousarray(mats.albedo.T)
        self.emission = np.ascontiguousarray(mats.emission.T) / r_scale
        used = np.unique(self.material) if self.material.size else np.zeros(0, np.int64)
        self.kinds_present = sorted({int(k) for k in self.kind[used]}) or [0]
        self.has_mirror = MATERIAL_MIRROR in self.kinds_present
        self._prepare_closures(mats)
        self.reflects = max3(self.albedo) > 0  # per material: not a black surface
        self.emission_texture = mats.emission_texture.astype(np.int64)
        textured_closures = self.closures is not None and self.closures.textured
        textured_emission = bool((self.emission_texture[used] >= 0).any()) if used.size else False
        self.textures = (
            SceneTextures(mats.textures, mesh.attributes, self.tri_table, frame.scale)
            if mats.textures and (textured_closures or textured_emission)
            else None
        )
        self.within_limits = limits_for(settings, self.kinds_present, self.closures is not None)

        area = scene.area_lights
        light_corners = (area.triangles - frame.centre) * frame.scale
        self.light_tris = Triangles.from_corners(light_corners)
        self.light_accel = Accel(light_corners) if light_corners.shape[0] else None
        self.light_radiance = np.ascontiguousarray(area.radiance.T) / r_scale
        self.light_camera_visible = area.camera_visible
        self._prepare_lights(corners, light_corners)
        self.nothing_to_trace = self._nothing_to_trace()

    def _prepare_closures(self, mats) -> None:
        """The closure table, and which materials pass light (transparency) or cut out the
        image (holdout): the stages that need them run only when a scene has them."""
        m = mats.kind.shape[0]
        c = mats.closures
        self.closures = None if c is None or c.size == 0 else ClosureTable(c, m)
        self.transparent_material = np.zeros(m, bool)
        self.holdout_material = np.zeros(m, bool)
        self.tangents = None
        if self.closures is None:
            self.has_transparency = self.has_holdout = False
            return
        weighted = c.weight.max(axis=1) > 0
        for flag, kind in ((self.transparent_material, CLOSURE_TRANSPARENT),
                           (self.holdout_material, CLOSURE_HOLDOUT)):  # fmt: skip
            flag[np.unique(c.material[(c.kind == kind) & weighted])] = True
        used = np.zeros(m, bool)
        used[np.unique(self.material)] = True
        self.has_transparency = bool((self.transparent_material & used).any())
        self.has_holdout = bool((self.holdout_material & used).any())
        # The "black surface" test reads albedo: a closure material is black when no closure
        # reflects, transmits or cuts out anything.
        live = np.bincount(c.material, weighted, minlength=m) > 0
        closure_rows = mats.kind == MATERIAL_CLOSURES
        self.albedo[:, closure_rows] = live[closure_rows].astype(np.float64)
        tangents = self.scene.mesh.corner_tangents
        if tangents is not None and self.closures.anisotropic:
            self.tangents = np.ascontiguousarray(tangents.reshape(-1, 9).T, F32)

    def _emitter_textures(self, mesh_emitters: np.ndarray, area_count: int):
        """(textures, program of each emitter entry, its mesh triangle) for textured mesh
        emitters (area lights are never textured), or None."""
        if self.textures is None:
            return None
        program = self.emission_texture[self.material[mesh_emitters]]
        if not (program >= 0).any():
            return None
        pad = np.full(area_count, -1, np.int64)
        return self.textures, np.concatenate([program, pad]), np.concatenate([mesh_emitters, pad])

    def _prepare_lights(self, corners: np.ndarray, light_corners: np.ndarray) -> None:
        scene, frame, r_scale, st = self.scene, self.frame, self.radiance_scale, self.settings
        emissive = (self.emission > 0).any(axis=0)
        mesh_emitters = np.flatnonzero(emissive[self.material])
        emitter_corners = np.concatenate([corners[mesh_emitters], light_corners])
        radiance = np.concatenate(
            [self.emission[:, self.material[mesh_emitters]].T, self.light_radiance.T]
        )
        two_sided = np.concatenate([np.ones(mesh_emitters.size), np.zeros(light_corners.shape[0])])
        textured = self._emitter_textures(mesh_emitters, light_corners.shape[0])
        pairs = pair_rectangles(emitter_corners, _emitter_groups(radiance, two_sided, textured))
        singles, entry_of_emitter = _emitter_entries(emitter_corners.shape[0], pairs)
        emitters = Triangles.from_corners(emitter_corners)
        solid_angle = st.light_sampling == "solid_angle"
        rectangles = RectangleEmitters(
            rectangle_frames(emitter_corners, pairs), radiance[pairs[:, 0]],
            two_sided[pairs[:, 0]], emitters.offset[pairs].max(axis=1, initial=0), solid_angle,
        )  # fmt: skip
        if textured is not None:
            textured = (textured[0], textured[1][singles], textured[2][singles])
        pts = scene.point_lights
        points = replace(
            pts,
            position=(pts.position - frame.centre) * frame.scale,
            radius=pts.radius * frame.scale,
            intensity=pts.intensity * frame.scale**2 / r_scale,
        )
        suns = replace(scene.sun_lights, irradiance=scene.sun_lights.irradiance / r_scale)
        environment = None
        if scene.environment is not None:
            importance = st.environment_sampling == "importance"
            environment = EnvironmentEmitter(scene.environment, r_scale, frame.radius, importance)
            environment = environment if environment.present else None
        self.environment = environment
        self.lights = LightSampler(
            TriangleEmitters(
                emitters.take(singles), radiance[singles], two_sided[singles], solid_angle, textured
            ),
            rectangles,
            PointEmitters(points),
            SunEmitters(suns, frame.radius),
            WorldEmitter(np.asarray(scene.world_radiance) / r_scale, frame.radius),
            environment,
            include_area=st.strategy != "bsdf",
        )
        # Emitter entry of each main-BVH and light-BVH triangle, for the MIS pdf lookup.
        self.entry_of_prim = np.full(self.tris.size, -1, np.int64)
        self.entry_of_prim[mesh_emitters] = entry_of_emitter[: mesh_emitters.size]
        self.entry_of_light_prim = entry_of_emitter[mesh_emitters.size :]
        self.has_mesh_emitters = bool(mesh_emitters.size)
        # Can a path go on from an emitter's surface (one that reflects or passes light)? If
        # not, emission is only looked for among the paths that end at a vertex.
        goes_on = self.reflects | self.transparent_material
        self.emitters_go_on = bool(goes_on[self.material[mesh_emitters]].any())
        self.world = self.lights.world
        self.soft_suns = np.flatnonzero(self.lights.suns.soft)
        self.areal_points = self.lights.points.areal
        self.do_nee = not self.lights.empty

    def _nothing_to_trace(self) -> bool:
        """No camera ray can meet anything that is not black: no surface, no light it may see,
        a black world. Every sample would be exactly 0 with alpha 0 (a camera-only scene)."""
        pts, suns = self.scene.point_lights, self.scene.sun_lights
        return (
            self.tris.size == 0
            and not self.light_camera_visible.any()
            and not (pts.camera_visible & (pts.radius > 0)).any()
            and not self.world.present
            and self.environment is None
            and not suns.camera_visible[self.soft_suns].any()
        )

    def with_camera(self, camera) -> PreparedScene:
        """The same prepared geometry, lights and BVHs seen through another camera, so a view
        change or another resolution needs no rebuild (the viewport): nothing here depends on
        the camera but `scene.camera` (the kernel frame is fitted to the geometry alone)."""
        view = copy.copy(self)
        view.scene = replace(self.scene, camera=camera)
        view.has_lens = camera.aperture_radius > 0
        return view

    def camera_rays(self, pixel: np.ndarray, u_pixel: np.ndarray, u_lens: np.ndarray | None):
        return generate_rays(
            self.scene.camera, self.frame, pixel, u_pixel, u_lens, self.pixel_filter
        )

    def close(self) -> None:
        """Nothing to release explicitly (kept for callers)."""


def _emitter_groups(radiance: np.ndarray, two_sided: np.ndarray, textured) -> np.ndarray:
    """(E,) emitters that may share a rectangle have equal groups: the same radiance and
    sidedness, untextured (textured ones: -1, never paired: their radiance varies over them)."""
    if radiance.shape[0] == 0:
        return np.zeros(0, np.int64)
    key = np.column_stack([radiance, two_sided])
    group = np.unique(key, axis=0, return_inverse=True)[1].ravel()
    if textured is not None:
        group = np.where(textured[1] >= 0, -1, group)
    return group


def _emitter_entries(count: int, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the emitter triangles in no pair, the light entry of each of `count` emitters): the
    single triangles' entries come first, then one per rectangle (LightSampler.surface_pdf)."""
    single = np.ones(count, bool)
    single[pairs.ravel()] = False
    singles = np.flatnonzero(single)
    entry = np.empty(count, np.int64)
    entry[singles] = np.arange(singles.size)
    entry[pairs.T] = singles.size + np.arange(pairs.shape[0])
    return singles, entry
