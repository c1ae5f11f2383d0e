"""Blender lights -> kernel area, point/spot and sun lights in Cycles' units.

Power P = colour x temperature colour x energy x 2^exposure (blender/light.cpp), times the
light node tree's emission (its Emission node's colour x strength, 1 by default). Radiance and
intensity follow Cycles' scene/light.cpp (`eval_fac = invarea / pi`, `Light::area`):
- area (square, rectangle, disk, ellipse): L = P / (pi A) with A = |u| |v| (x pi/4 for round
  shapes) including object scale, or P / pi when `normalize` is off; one-sided along local -Z.
  Round shapes are fans whose radius is scaled so the polygon has exactly the true area.
- point/spot, radius 0: I = P / (4 pi) (Light::area returns 4 for radius 0), or P / pi.
- point/spot, radius r: radiance P / (4 pi^2 r^2) (or P / pi), the kernel's intensity I with
  I / (pi r^2) = that radiance; a sphere, or with Soft Falloff (Blender's default) a disk of
  radius r facing each shading point (Cycles' light/point.h), which the kernel models as such.
- spot cone (kernel/light/spot.h): smoothstep((cos - cos_half) / ((1 - cos_half) * blend)).
- sun: irradiance S at normal incidence for any angle (eval_fac = 1 / (pi sin^2(angle/2)) for
  the disk radiance), or S pi sin^2(angle/2) when `normalize` is off; half angle = angle / 2.
"""

from __future__ import annotations

import numpy as np

from ...kernel import AreaLights, PointLights, SunLights
from .materials import NodeEvaluator, active_link, uses_node_tree
from .report import ExportWarnings

DISK_SEGMENTS = 64
SPREAD_FULL = np.pi - 1e-6  # Blender stores the 180 degree default as float32(pi)


def light_power(light) -> np.ndarray:
    """(3,) Cycles strength: colour x temperature colour x energy x 2^exposure."""
    colour = np.asarray(tuple(light.color), np.float64)
    if getattr(light, "use_temperature", False):
        colour = colour * np.asarray(tuple(light.temperature_color), np.float64)
    return colour * light.energy * 2.0**light.exposure


def light_shader_factor(light, warnings: ExportWarnings, user: str) -> np.ndarray:
    """(3,) factor of the light's node tree: Cycles evaluates the light shader's emission
    (default: an Emission node of white x 1) and scales the light by it; a tree with nothing
    connected emits nothing (Light::has_contribution)."""
    if not uses_node_tree(light):
        return np.ones(3)
    output = light.node_tree.get_output_node("CYCLES")
    surface = None if output is None else output.inputs.get("Surface")
    if surface is None or active_link(surface) is None:
        warnings.add(f"Light '{light.name}': its node tree emits nothing (renders dark)", user)
        return np.zeros(3)
    ev = NodeEvaluator()
    emission = ev.surface(surface).emission
    for note in ev.notes:
        warnings.add(f"Light '{light.name}': {note}", user)
    return np.maximum(np.nan_to_num(emission), 0.0)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def _fan(centre: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """(K, 3, 3) triangles joining `centre` to consecutive points of the closed `ring`."""
    nxt = np.roll(ring, -1, axis=0)
    return np.stack([np.broadcast_to(centre, ring.shape), ring, nxt], axis=1)


def _orient(tris: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Reverse triangles whose right-hand normal points away from `direction`."""
    ng = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    flip = ng @ direction < 0
    tris = tris.copy()
    tris[flip] = tris[flip][:, ::-1]
    return tris


def area_light_triangles(light, world: np.ndarray) -> tuple[np.ndarray, float]:
    """(K, 3, 3) world triangles of an area light facing its local -Z, and its true area."""
    size_x = light.size
    size_y = light.size_y if light.shape in ("RECTANGLE", "ELLIPSE") else light.size
    eu = world[:3, 0] * size_x  # full extents along the light's axes, object scale included
    ev = world[:3, 1] * size_y
    centre = world[:3, 3]
    direction = _unit(-world[:3, 2])
    area = float(np.linalg.norm(eu) * np.linalg.norm(ev))
    if light.shape in ("DISK", "ELLIPSE"):
        area *= np.pi / 4.0
        n = DISK_SEGMENTS
        theta = 2.0 * np.pi * np.arange(n) / n
        # An inscribed n-gon has (n/2) sin(2 pi/n) / pi of the ellipse's area: enlarge it.
        grow = np.sqrt(np.pi / (0.5 * n * np.sin(2.0 * np.pi / n)))
        ring = centre + grow * 0.5 * (np.cos(theta)[:, None] * eu + np.sin(theta)[:, None] * ev)
        tris = _fan(centre, ring)
    else:
        c = [
            centre + sx * 0.5 * eu + sy * 0.5 * ev
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
        tris = np.array([[c[0], c[1], c[2]], [c[0], c[2], c[3]]])
    return _orient(tris, direction), area


class LightCollector:
    """Accumulates Blender light instances into the kernel's three light tables."""

    def __init__(self, warnings: ExportWarnings) -> None:
        self.warnings = warnings
        self.area_tris: list[np.ndarray] = []
        self.area_radiance: list[np.ndarray] = []
        self.area_visible: list[np.ndarray] = []
        self.point_pos: list[np.ndarray] = []
        self.point_intensity: list[np.ndarray] = []
        self.spot_dir: list[np.ndarray] = []
        self.spot_cos: list[float] = []
        self.spot_smooth: list[float] = []
        self.point_radius: list[float] = []
        self.point_soft: list[bool] = []
        self.point_visible: list[bool] = []
        self.sun_dir: list[np.ndarray] = []
        self.sun_irradiance: list[np.ndarray] = []
        self.sun_half: list[float] = []
        self.sun_visible: list[bool] = []
        self.count = 0
        self._visible = False

    def add(self, light, world: np.ndarray, user: str, visible_camera: bool = False) -> None:
        """Add one light instance; `visible_camera` is the object's camera ray visibility
        (off by default for Blender lights: camera rays pass through them, as in Cycles)."""
        self._visible = bool(visible_camera)
        power = light_power(light) * light_shader_factor(light, self.warnings, user)
        if np.isfinite(power).all() and power.min() < 0:
            # Cycles subtracts light for negative power (measured with bpy 5.3: -10 W took a
            # floor from 0.16 to -0.14); the kernel's emitters are physical (issue 5).
            self.warnings.add(
                f"Light '{light.name}': negative power ({light.energy:g} W) is not supported, "
                "treated as 0 (Cycles would subtract light)",
                user,
            )
            power = np.maximum(power, 0.0)
        if not (np.isfinite(power).all() and power.max() > 0):
            return  # black or invalid: contributes nothing, as Cycles skips it
        kind = light.type
        if kind == "AREA":
            self._area(light, world, power, user)
        elif kind in ("POINT", "SPOT"):
            self._point(light, world, power, user)
        elif kind == "SUN":
            self._sun(light, world, power, user)
        else:
            self.warnings.add(f"Light '{light.name}': type {kind} not supported, skipped", user)
            return
        self.count += 1
        if not light.use_shadow:
            self.warnings.add(f"Light '{light.name}': shadows off not modelled", user)

    def _area(self, light, world, power, user) -> None:
        tris, area = area_light_triangles(light, world)
        if not area > 0:
            return  # Cycles disables a zero-size area light
        radiance = power / (np.pi * area) if light.normalize else power / np.pi
        if light.spread < SPREAD_FULL:
            self.warnings.add(f"Light '{light.name}': spread not modelled (full 180 degrees)", user)
        self._add_area(tris, radiance)

    def _add_area(self, tris: np.ndarray, radiance: np.ndarray) -> None:
        self.area_tris.append(tris)
        self.area_radiance.append(np.tile(radiance, (tris.shape[0], 1)))
        self.area_visible.append(np.full(tris.shape[0], self._visible))

    def _point(self, light, world, power, user) -> None:
        radius = max(float(light.shadow_soft_size), 0.0)
        self.point_pos.append(world[:3, 3].copy())
        if light.normalize:
            intensity = power / (4.0 * np.pi)
        else:  # Cycles: radiance P / pi for radius > 0, intensity P / pi for radius 0
            intensity = power * radius * radius if radius > 0 else power / np.pi
        self.point_intensity.append(intensity)
        self.point_radius.append(radius)
        self.point_soft.append(bool(light.use_soft_falloff))
        self.point_visible.append(self._visible)
        if light.type == "SPOT":
            cos_half = float(np.cos(0.5 * light.spot_size))
            self.spot_dir.append(_unit(-world[:3, 2]))
            self.spot_cos.append(cos_half)
            self.spot_smooth.append((1.0 - cos_half) * float(light.spot_blend))
            scales = np.linalg.norm(world[:3, :3], axis=0)
            if np.ptp(scales) > 1e-4 * scales.max():
                self.warnings.add(
                    f"Light '{light.name}': non-uniform scale of a spot cone not modelled", user
                )
        else:
            self.spot_dir.append(np.array([0.0, 0.0, -1.0]))
            self.spot_cos.append(-1.0)
            self.spot_smooth.append(0.0)

    def _sun(self, light, world, power, user) -> None:
        half = 0.5 * float(light.angle)
        limit = 0.5 * np.pi - 1e-4
        if half > limit:
            self.warnings.add(f"Light '{light.name}': sun angle clamped below 180 degrees", user)
            half = limit
        irradiance = power if light.normalize or half == 0 else power * np.pi * np.sin(half) ** 2
        self.sun_dir.append(_unit(world[:3, 2]))
        self.sun_irradiance.append(irradiance)
        self.sun_half.append(half)
        self.sun_visible.append(self._visible)

    def build(self) -> tuple[AreaLights, PointLights, SunLights]:
        area = (
            AreaLights(
                np.concatenate(self.area_tris),
                np.concatenate(self.area_radiance),
                np.concatenate(self.area_visible),
            )
            if self.area_tris
            else AreaLights()
        )
        points = (
            PointLights(
                np.array(self.point_pos),
                np.array(self.point_intensity),
                np.array(self.spot_dir),
                np.array(self.spot_cos),
                np.array(self.spot_smooth),
                np.array(self.point_radius),
                np.array(self.point_soft),
                np.array(self.point_visible),
            )
            if self.point_pos
            else PointLights()
        )
        suns = (
            SunLights(
                np.array(self.sun_dir),
                np.array(self.sun_irradiance),
                np.array(self.sun_half),
                np.array(self.sun_visible),
            )
            if self.sun_dir
            else SunLights()
        )
        return area, points, suns
