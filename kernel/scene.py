"""The kernel's only input: a frozen scene description of numpy arrays, validated on construction.

Conventions (converted from Blender's exactly once, in ``engine/export``):
- world space, metres, float64 positions; the camera looks down its local -Z with +Y up (Blender);
- image rows run top to bottom (row 0 is the top row), columns left to right;
- radiance in W/(m^2 sr) per RGB channel, intensities in W/sr, irradiance in W/m^2
  (Blender light units -> these happen in the engine, engine/export/lights.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

MATERIAL_DIFFUSE = 0
MATERIAL_MIRROR = 1
MATERIAL_CLOSURES = 2  # a weighted list of closures (the `Closures` table)
MATERIAL_KINDS = (MATERIAL_DIFFUSE, MATERIAL_MIRROR, MATERIAL_CLOSURES)

# Closure kinds (Cycles' closure types; kernel/closures.py evaluates them).
CLOSURE_DIFFUSE = 0  # Lambertian reflection
CLOSURE_TRANSLUCENT = 1  # Lambertian transmission (Translucent BSDF)
CLOSURE_GLOSSY = 2  # GGX reflection
CLOSURE_GLASS = 3  # GGX reflection and refraction, chosen by Fresnel
CLOSURE_REFRACTION = 4  # GGX refraction only (Refraction BSDF)
CLOSURE_TRANSPARENT = 5  # straight pass-through (Transparent BSDF, Principled Alpha)
CLOSURE_HOLDOUT = 6  # cut-out: alpha 0 where camera rays meet it
CLOSURE_KINDS = tuple(range(7))
# Fresnel terms of microfacet closures (kernel/microfacet.py).
FRESNEL_NONE = 0  # white (Glossy BSDF: the colour is the weight)
FRESNEL_DIELECTRIC = 1  # exact dielectric of index `ior` (Principled coat)
FRESNEL_SCHLICK_IOR = 2  # f0..1 following the dielectric curve of `ior` (Principled, Glass)
FRESNEL_F82 = 3  # F82-tint conductor: f0 = `f0`, tint = `f82`
FRESNEL_CONDUCTOR = 4  # conductor of complex index `f0` + i `f82`
FRESNEL_KINDS = tuple(range(5))
# View-dependent factors of a closure's weight (Mix Shader factors from Fresnel and Layer Weight
# nodes), and 1 minus each (the first input of a Mix takes 1 - factor).
VIEW_NONE, VIEW_FRESNEL, VIEW_LAYER_FRESNEL, VIEW_LAYER_FACING = 0, 1, 2, 3
VIEW_INVERT = 4  # added to a kind: the factor is 1 - f
VIEW_SLOTS = 2


class SceneError(ValueError):
    """Invalid scene input; the message names the offending part."""


def _array(name: str, value, dtype, shape: tuple[int | None, ...]) -> np.ndarray:
    """Return `value` as a C-contiguous array of `dtype`, checking its shape (None = any size)."""
    try:
        src = np.asarray(value)
        with np.errstate(invalid="ignore"):
            arr = np.ascontiguousarray(src, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise SceneError(f"{name}: not convertible to {np.dtype(dtype).name} ({exc})") from None
    # A cast to an integer type truncates fractions and wraps large values without a word.
    if np.issubdtype(arr.dtype, np.integer) and src.shape == arr.shape and (arr != src).any():
        raise SceneError(f"{name}: values are not integers in the {np.dtype(dtype).name} range")
    if arr.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise SceneError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def _require_finite(name: str, arr: np.ndarray) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        raise SceneError(f"{name}: {int(bad.sum())} non-finite values (NaN or Inf)")


# Largest coordinate magnitude accepted (metres). The exact furnace is tested to 1e20 m
# (tests/extremes); rays are at most 1e30 m long (lights.DISTANT), and squared distances of
# far larger numbers overflow float64 (issue 5).
MAX_COORDINATE = 1e20


def _require_position(name: str, arr: np.ndarray) -> None:
    """Finite coordinates within +-MAX_COORDINATE."""
    _require_finite(name, arr)
    far = np.abs(arr) > MAX_COORDINATE
    if far.any():
        raise SceneError(
            f"{name}: {int(far.sum())} coordinates beyond +-{MAX_COORDINATE:g} m "
            f"(largest {float(np.abs(arr).max()):.3g} m)"
        )


def _require_pixels(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise SceneError(f"{name}: resolution must be an integer, got {value!r}")


# Largest radiance, intensity or irradiance accepted. A sample's square is accumulated in float64
# (film.py): radiance 1e200 overflowed sum_sq to inf, 1e308 the mean itself, and a light whose
# power weight overflowed silently left the alias table empty (issue 5). 1e30 leaves 70 decades
# for path throughput and 1/pdf below the integrator's per-sample cap (integrator.MAX_SAMPLE).
MAX_RADIANCE = 1e30


def _require_radiance(name: str, arr: np.ndarray) -> None:
    """Finite, non-negative and at most MAX_RADIANCE."""
    _require_nonnegative(name, arr)
    if arr.size and arr.max() > MAX_RADIANCE:
        raise SceneError(
            f"{name}: {int((arr > MAX_RADIANCE).sum())} values above {MAX_RADIANCE:g} "
            f"(largest {float(arr.max()):.3g})"
        )


def _require_nonnegative(name: str, arr: np.ndarray) -> None:
    # Two reductions decide the common case (NaN fails both comparisons); the counting checks
    # run only to name what is wrong.
    if arr.size == 0 or (arr.min() >= 0 and np.isfinite(arr.max())):
        return
    _require_finite(name, arr)
    if (arr < 0).any():
        raise SceneError(f"{name}: negative values are not physical")


@dataclass(frozen=True)
class Camera:
    """A pinhole or thin-lens camera in Blender's conventions.

    world_from_camera: (4, 4) float64 rigid transform (scale is removed by the engine).
    screen_window: (x_min, x_max, y_min, y_max) of the full frame on the image plane at depth 1
        (perspective) or in camera-space units (orthographic); shift is already folded in.
    crop: (x0, y0, w, h) pixel window of the full frame that is rendered (render border);
        y0 counts from the top. None renders the full frame.
    """

    world_from_camera: np.ndarray
    width: int
    height: int
    projection: Literal["perspective", "orthographic"] = "perspective"
    screen_window: tuple[float, float, float, float] = (-0.5, 0.5, -0.5, 0.5)
    clip_start: float = 1e-3
    clip_end: float = 1e30
    aperture_radius: float = 0.0
    focus_distance: float = 1.0
    crop: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        m = _array("camera.world_from_camera", self.world_from_camera, np.float64, (4, 4))
        _require_finite("camera.world_from_camera", m)
        _require_position("camera.world_from_camera", m[:3, 3])
        # A zero or collapsed axis would give NaN or coplanar ray directions (camera.py
        # normalises them), a silently black or garbled image.
        axes = np.linalg.norm(m[:3, :3], axis=0)
        if not abs(np.linalg.det(m[:3, :3])) > 1e-12 * np.prod(axes):
            raise SceneError(
                "camera.world_from_camera: singular rotation (an axis has zero scale or two "
                "axes are parallel)"
            )
        object.__setattr__(self, "world_from_camera", m)
        _require_pixels("camera.width", self.width)
        _require_pixels("camera.height", self.height)
        if self.width < 1 or self.height < 1:
            raise SceneError(f"camera: resolution {self.width}x{self.height} has no pixels")
        if self.projection not in ("perspective", "orthographic"):
            raise SceneError(f"camera: unknown projection {self.projection!r}")
        x0, x1, y0, y1 = self.screen_window
        if not (np.isfinite([x0, x1, y0, y1]).all() and x1 > x0 and y1 > y0):
            raise SceneError(f"camera: degenerate screen window {self.screen_window}")
        if not (0 <= self.clip_start < self.clip_end):
            raise SceneError(f"camera: clip range [{self.clip_start}, {self.clip_end}] is empty")
        # Written so that NaN fails too.
        if not (self.aperture_radius >= 0 and 0 < self.focus_distance < np.inf):
            raise SceneError("camera: aperture must be >= 0 and focus distance > 0")
        if self.crop is not None:
            cx, cy, cw, ch = self.crop
            if (
                cw < 1
                or ch < 1
                or cx < 0
                or cy < 0
                or cx + cw > self.width
                or cy + ch > self.height
            ):
                raise SceneError(
                    f"camera: crop {self.crop} lies outside {self.width}x{self.height}"
                )

    @property
    def film_shape(self) -> tuple[int, int]:
        """(rows, columns) of the rendered film: the crop window, or the full frame."""
        if self.crop is None:
            return self.height, self.width
        return self.crop[3], self.crop[2]

    def frame_pixel(self, pixel: np.ndarray) -> np.ndarray:
        """(N,) int64 full-frame pixel index (row-major, row 0 at the top) of film pixels
        `pixel` (N,) (row-major in the crop window): what keys a pixel's random numbers, so
        a render border or a tile gives each pixel the samples the full frame gives it."""
        if self.crop is None:
            return pixel
        x0, y0, w, _ = self.crop
        return (y0 + pixel // w) * self.width + x0 + pixel % w


_CLOSURE_DEFAULTS = {
    "alpha": (0.0, 0.0),
    "ior": 1.5,
    "fresnel": FRESNEL_NONE,
    "f0": (1.0, 1.0, 1.0),
    "f82": (1.0, 1.0, 1.0),
    "reflection_tint": (1.0, 1.0, 1.0),
    "transmission_tint": (1.0, 1.0, 1.0),
    "multiscatter": False,
    "layer": 0,
    "layer_weight": 1.0,
    "layer_tint": (1.0, 1.0, 1.0),
    "view_kind": (VIEW_NONE,) * VIEW_SLOTS,
    "view_param": (0.0,) * VIEW_SLOTS,
    "rotation": 0.0,
    "texture": -1,
    "roughness_texture": -1,
    "normal_texture": -1,
}


# Closure fields that name texture programs (Materials.textures), -1 for none.
TEXTURE_FIELDS = ("texture", "roughness_texture", "normal_texture")


@dataclass(frozen=True)
class Closures:
    """The closures of MATERIAL_CLOSURES materials, one row each (C rows), in Cycles' terms.

    A material's closures are consecutive rows, top layer first. Its BSDF is the sum of its
    closures, weight x lobe; one of them (chosen in proportion to its albedo) is sampled and the
    mixture's pdf combines all (Cycles' surface_shader.h).
    material: (C,) int32 material row; kind: (C,) int8 CLOSURE_*; weight: (C, 3) float64 >= 0.
    alpha: (C, 2) GGX widths (alpha_x, alpha_y) along the tangent and bitangent, Blender's
        roughness squared; 0 is a smooth (delta) lobe. rotation: (C,) tangent rotation, turns.
    ior: (C,) index of refraction of the medium behind the front face (or of the coat, or the
        Principled specular's IOR-level-adjusted index); fresnel: (C,) int8 FRESNEL_*;
        f0, f82: (C, 3) the Fresnel parameters FRESNEL_* names; reflection_tint,
        transmission_tint: (C, 3) colours of a glass closure's two lobes.
    multiscatter: (C,) bool, Cycles' Multiscatter GGX: energy compensation (ggx_tables.py).
    layer: (C,) int16, the number of following closures of the same material this one
        attenuates by its estimated reflectance (the Principled BSDF's coat and dielectric
        specular layers); layer_weight: (C,) the closure's own share in that estimate (the coat
        weight; 1 for the specular layer); layer_tint: (C, 3) a coat's tint over what it covers.
    view_kind, view_param: (C, 2) view-dependent factors of the weight (VIEW_*, with their
        IOR or blend), from Mix Shader factors driven by Fresnel or Layer Weight nodes.
    texture: (C,) int32 program of `Materials.textures` whose colour multiplies the weight at
        each shading point (a textured Base Color), or -1.
    roughness_texture: (C,) int32 program whose value (first channel, clamped to [0, 1]) is
        the closure's roughness at each shading point (isotropic: alpha = r^2), or -1.
    normal_texture: (C,) int32 program computing the closure's shading normal (a Normal Map
        or Bump on its Normal input), or -1.
    """

    material: np.ndarray
    kind: np.ndarray
    weight: np.ndarray
    alpha: np.ndarray
    ior: np.ndarray
    fresnel: np.ndarray
    f0: np.ndarray
    f82: np.ndarray
    reflection_tint: np.ndarray
    transmission_tint: np.ndarray
    multiscatter: np.ndarray
    layer: np.ndarray
    layer_weight: np.ndarray
    layer_tint: np.ndarray
    view_kind: np.ndarray
    view_param: np.ndarray
    rotation: np.ndarray
    texture: np.ndarray | None = None
    roughness_texture: np.ndarray | None = None
    normal_texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        material = _array("closures.material", self.material, np.int32, (None,))
        c = material.shape[0]
        spec = {
            "kind": (np.int8, (c,)), "weight": (np.float64, (c, 3)),
            "alpha": (np.float64, (c, 2)), "ior": (np.float64, (c,)),
            "fresnel": (np.int8, (c,)), "f0": (np.float64, (c, 3)), "f82": (np.float64, (c, 3)),
            "reflection_tint": (np.float64, (c, 3)), "transmission_tint": (np.float64, (c, 3)),
            "multiscatter": (bool, (c,)), "layer": (np.int16, (c,)),
            "layer_weight": (np.float64, (c,)), "layer_tint": (np.float64, (c, 3)),
            "view_kind": (np.int8, (c, VIEW_SLOTS)), "view_param": (np.float64, (c, VIEW_SLOTS)),
            "rotation": (np.float64, (c,)),
            "texture": (np.int32, (c,)),
            "roughness_texture": (np.int32, (c,)),
            "normal_texture": (np.int32, (c,)),
        }  # fmt: skip
        for name in TEXTURE_FIELDS:
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(c, -1, np.int32))
        values = {"material": material}
        for name, (dtype, shape) in spec.items():
            arr = _array(f"closures.{name}", getattr(self, name), dtype, shape)
            if arr.dtype.kind == "f":
                _require_finite(f"closures.{name}", arr)
            values[name] = arr
        _validate_closures(values)
        for name, arr in values.items():
            object.__setattr__(self, name, arr)

    @property
    def size(self) -> int:
        return self.material.shape[0]

    @staticmethod
    def from_rows(rows: list[dict]) -> Closures:
        """A table from one dict per closure: `material`, `kind`, `weight` and any other field
        (defaults: smooth, IOR 1.5, no Fresnel, single scattering, no layer, no view factor)."""
        fields_ = ["material", "kind", "weight", *_CLOSURE_DEFAULTS]
        cols = {f: [row.get(f, _CLOSURE_DEFAULTS.get(f)) for row in rows] for f in fields_}
        if not rows:
            cols = {f: np.zeros((0,) + np.shape(_CLOSURE_DEFAULTS.get(f, 0))) for f in fields_}
            cols["weight"] = np.zeros((0, 3))
        return Closures(**cols)


def _validate_closures(v: dict) -> None:
    c = v["material"].shape[0]
    if c and (np.diff(v["material"]) < 0).any():
        raise SceneError("closures.material: a material's closures must be consecutive rows")
    bad = [k for k in np.unique(v["kind"]).tolist() if k not in CLOSURE_KINDS]
    if bad:
        raise SceneError(f"closures.kind: unknown kinds {bad}")
    bad = [k for k in np.unique(v["fresnel"]).tolist() if k not in FRESNEL_KINDS]
    if bad:
        raise SceneError(f"closures.fresnel: unknown Fresnel terms {bad}")
    for name in ("weight", "alpha", "f0", "f82", "reflection_tint", "transmission_tint",
                 "layer_weight", "layer_tint"):  # fmt: skip
        _require_nonnegative(f"closures.{name}", v[name])
    if (v["ior"] <= 0).any():
        raise SceneError("closures.ior: indices of refraction must be positive")
    if (v["weight"] > MAX_RADIANCE).any():
        raise SceneError(f"closures.weight: values above {MAX_RADIANCE:g}")
    if (v["layer"] < 0).any():
        raise SceneError("closures.layer: negative layer span")
    # A layer covers closures of its own material only.
    last = np.arange(c) + v["layer"].astype(np.int64)
    if c and ((last >= c).any() or (v["material"][np.minimum(last, c - 1)] != v["material"]).any()):
        raise SceneError("closures.layer: a layer reaches past its material's closures")
    view = v["view_kind"] % VIEW_INVERT
    if (view > VIEW_LAYER_FACING).any() or (v["view_kind"] >= 2 * VIEW_INVERT).any():
        raise SceneError("closures.view_kind: unknown view factor")


@dataclass(frozen=True)
class Materials:
    """Material table, one row per material.

    kind: (M,) int8, MATERIAL_DIFFUSE (Lambertian), MATERIAL_MIRROR (ideal specular: delta) or
        MATERIAL_CLOSURES (the material's rows of `closures`; none: a black surface).
    albedo: (M, 3) float64 in [0, 1]: diffuse reflectance, or the mirror's reflectance (unused
        by MATERIAL_CLOSURES rows).
    emission: (M, 3) float64 radiance emitted from both faces (like Blender mesh emission).
    closures: the closure table of MATERIAL_CLOSURES rows (None when there are none).
    textures: texture node programs (kernel/texture_nodes.py) closures refer to.
    emission_texture: (M,) int32 program whose colour multiplies `emission` at each point of
        the material's surface (a textured emitter), or -1; None: none textured.
    """

    kind: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray
    names: tuple[str, ...] = ()
    closures: Closures | None = None
    textures: tuple = ()
    emission_texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        kind = _array("materials.kind", self.kind, np.int8, (None,))
        m = kind.shape[0]
        albedo = _array("materials.albedo", self.albedo, np.float64, (m, 3))
        emission = _array("materials.emission", self.emission, np.float64, (m, 3))
        if m == 0:
            raise SceneError("materials: the table is empty")
        if not np.isin(kind, MATERIAL_KINDS).all():
            raise SceneError(
                f"materials.kind: unknown kinds {sorted(set(kind.tolist()) - set(MATERIAL_KINDS))}"
            )
        _require_nonnegative("materials.albedo", albedo)
        if (albedo > 1).any():
            raise SceneError("materials.albedo: values above 1 create energy")
        _require_radiance("materials.emission", emission)
        names = tuple(self.names) or tuple(f"material {i}" for i in range(m))
        if len(names) != m:
            raise SceneError(f"materials.names: {len(names)} names for {m} materials")
        if self.closures is not None:
            owner = self.closures.material
            if owner.size and (owner.min() < 0 or owner.max() >= m):
                raise SceneError("closures.material: rows outside the material table")
            if (kind[owner] != MATERIAL_CLOSURES).any():
                raise SceneError("closures.material: closures of a material not MATERIAL_CLOSURES")
            for name in TEXTURE_FIELDS:
                index = getattr(self.closures, name)
                if index.size and (index.min() < -1 or index.max() >= len(self.textures)):
                    raise SceneError(f"closures.{name}: programs outside materials.textures")
        object.__setattr__(self, "textures", tuple(_texture_program(p) for p in self.textures))
        lit = np.full(m, -1) if self.emission_texture is None else self.emission_texture
        lit = _array("materials.emission_texture", lit, np.int32, (m,))
        if lit.size and (lit.min() < -1 or lit.max() >= len(self.textures)):
            raise SceneError("materials.emission_texture: programs outside materials.textures")
        object.__setattr__(self, "emission_texture", lit)
        for key, val in (
            ("kind", kind),
            ("albedo", albedo),
            ("emission", emission),
            ("names", names),
        ):
            object.__setattr__(self, key, val)

    @staticmethod
    def single(
        albedo=(0.8, 0.8, 0.8), emission=(0.0, 0.0, 0.0), kind=MATERIAL_DIFFUSE
    ) -> Materials:
        return Materials(np.array([kind]), np.array([albedo]), np.array([emission]))


@dataclass(frozen=True)
class Mesh:
    """All scene triangles in world space.

    vertices: (V, 3) float64; triangles: (T, 3) int32 vertex indices;
    material_ids: (T,) int32 rows of the material table;
    corner_normals: (T, 3, 3) float32 unit shading normals per triangle corner, or None (flat).
    corner_tangents: (T, 3, 3) float32 tangents per triangle corner (the direction anisotropic
        closures stretch along), or None.
    attributes: name -> (T, 3, k) float32 values per triangle corner (k = 1..4) that texture
        programs read: "uv:<map>" (k = 2), "color:<attribute>" (RGBA), "generated" and
        "object" coordinates (k = 3). Only those some material reads are exported.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    material_ids: np.ndarray
    corner_normals: np.ndarray | None = None
    corner_tangents: np.ndarray | None = None
    attributes: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = _array("mesh.vertices", self.vertices, np.float64, (None, 3))
        tri = _array("mesh.triangles", self.triangles, np.int32, (None, 3))
        t = tri.shape[0]
        mat = _array("mesh.material_ids", self.material_ids, np.int32, (t,))
        _require_position("mesh.vertices", v)
        if t and (tri.min() < 0 or tri.max() >= v.shape[0]):
            raise SceneError(f"mesh.triangles: indices outside [0, {v.shape[0]})")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", tri)
        object.__setattr__(self, "material_ids", mat)
        if self.corner_normals is not None:
            n = _array("mesh.corner_normals", self.corner_normals, np.float32, (t, 3, 3))
            _require_finite("mesh.corner_normals", n)
            object.__setattr__(self, "corner_normals", n)
        if self.corner_tangents is not None:
            tan = _array("mesh.corner_tangents", self.corner_tangents, np.float32, (t, 3, 3))
            _require_finite("mesh.corner_tangents", tan)
            object.__setattr__(self, "corner_tangents", tan)
        attributes = {}
        for name, values in dict(self.attributes).items():
            arr = _array(f"mesh.attributes[{name!r}]", values, np.float32, (t, 3, None))
            if not 1 <= arr.shape[2] <= 4:
                raise SceneError(f"mesh.attributes[{name!r}]: 1 to 4 values a corner")
            _require_finite(f"mesh.attributes[{name!r}]", arr)
            attributes[str(name)] = arr
        object.__setattr__(self, "attributes", attributes)

    @staticmethod
    def empty() -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.int32))


@dataclass(frozen=True)
class AreaLights:
    """One-sided emitting triangles that are not scene geometry (Blender area and sphere lights).

    They are hit by BSDF rays (and by camera rays where `camera_visible`) but never block shadow
    rays, as in Cycles.
    triangles: (K, 3, 3) float64 corners; light leaves the side of (v1 - v0) x (v2 - v0).
    radiance: (K, 3) float64.
    camera_visible: (K,) bool, whether camera rays see the light (Blender's `visible_camera`,
        off by default for lights); None = all visible.
    """

    triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    radiance: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    camera_visible: np.ndarray | None = None

    def __post_init__(self) -> None:
        tri = _array("area_lights.triangles", self.triangles, np.float64, (None, 3, 3))
        k = tri.shape[0]
        rad = _array("area_lights.radiance", self.radiance, np.float64, (k, 3))
        vis = np.ones(k, bool) if self.camera_visible is None else self.camera_visible
        vis = _array("area_lights.camera_visible", vis, bool, (k,))
        _require_position("area_lights.triangles", tri)
        _require_radiance("area_lights.radiance", rad)
        object.__setattr__(self, "triangles", tri)
        object.__setattr__(self, "radiance", rad)
        object.__setattr__(self, "camera_visible", vis)


@dataclass(frozen=True)
class PointLights:
    """Point and spot lights: delta lights of radius 0, or spheres / disks of radius r.

    position: (P, 3) float64; intensity: (P, 3) float64 W/sr (Blender: power / (4 pi)).
    spot_direction: (P, 3) unit axis of the cone (ignored where cos_half_angle <= -1).
    cos_half_angle: (P,) cosine of the half cone angle, -1 for a point light.
    spot_smooth: (P,) width of the smoothstep edge in cosine units (Cycles: (1 - cos_half) * blend).
    radius: (P,) metres, 0 for a delta light. A light of radius r has radiance I / (pi r^2), the
        same far-field intensity I (Cycles' point light: P / (4 pi^2 r^2)).
    soft_falloff: (P,) bool: as Blender's Soft Falloff (its default), the light is a disk of
        radius r facing each shading point (irradiance I / (d^2 + r^2) on its axis) rather than
        a sphere (I / d^2 at any d > r).
    camera_visible: (P,) bool, whether camera rays see a light of radius > 0 (Blender's
        `visible_camera`, off by default for lights); None = all visible.
    """

    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    intensity: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    spot_direction: np.ndarray | None = None
    cos_half_angle: np.ndarray | None = None
    spot_smooth: np.ndarray | None = None
    radius: np.ndarray | None = None
    soft_falloff: np.ndarray | None = None
    camera_visible: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos = _array("point_lights.position", self.position, np.float64, (None, 3))
        p = pos.shape[0]
        inten = _array("point_lights.intensity", self.intensity, np.float64, (p, 3))

        def optional(name, value, default, dtype, shape):
            return _array(f"point_lights.{name}", default if value is None else value, dtype, shape)

        axis = optional(
            "spot_direction", self.spot_direction, np.tile([0.0, 0, -1], (p, 1)), np.float64, (p, 3)
        )
        cos_half = optional(
            "cos_half_angle", self.cos_half_angle, np.full(p, -1.0), np.float64, (p,)
        )
        smooth = optional("spot_smooth", self.spot_smooth, np.zeros(p), np.float64, (p,))
        radius = optional("radius", self.radius, np.zeros(p), np.float64, (p,))
        soft = optional("soft_falloff", self.soft_falloff, np.zeros(p, bool), bool, (p,))
        vis = optional("camera_visible", self.camera_visible, np.ones(p, bool), bool, (p,))
        _require_position("point_lights.position", pos)
        _require_radiance("point_lights.intensity", inten)
        _require_finite("point_lights.spot_direction", axis)
        _require_finite("point_lights.cos_half_angle", cos_half)
        _require_position("point_lights.radius", radius)
        _require_nonnegative("point_lights.radius", radius)
        is_spot = cos_half > -1.0
        axis_len = np.linalg.norm(axis, axis=1)
        if (is_spot & ~(axis_len > 1e-12)).any():
            raise SceneError("point_lights.spot_direction: zero-length direction of a spot light")
        axis = np.where(is_spot[:, None], axis / np.where(is_spot, axis_len, 1.0)[:, None], axis)
        _require_nonnegative("point_lights.spot_smooth", smooth)
        for key, val in (
            ("position", pos),
            ("intensity", inten),
            ("spot_direction", axis),
            ("cos_half_angle", cos_half),
            ("spot_smooth", smooth),
            ("radius", radius),
            ("soft_falloff", soft),
            ("camera_visible", vis),
        ):
            object.__setattr__(self, key, val)


@dataclass(frozen=True)
class SunLights:
    """Distant lights. direction: (S, 3) unit vectors towards the light; irradiance: (S, 3) W/m^2
    at normal incidence; half_angle: (S,) radians, 0 for a delta light (Blender: angle / 2);
    camera_visible: (S,) bool, whether camera rays see a soft sun's disk; None = all visible."""

    direction: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    irradiance: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half_angle: np.ndarray | None = None
    camera_visible: np.ndarray | None = None

    def __post_init__(self) -> None:
        d = _array("sun_lights.direction", self.direction, np.float64, (None, 3))
        s = d.shape[0]
        e = _array("sun_lights.irradiance", self.irradiance, np.float64, (s, 3))
        half = self.half_angle if self.half_angle is not None else np.zeros(s)
        half = _array("sun_lights.half_angle", half, np.float64, (s,))
        vis = np.ones(s, bool) if self.camera_visible is None else self.camera_visible
        vis = _array("sun_lights.camera_visible", vis, bool, (s,))
        _require_finite("sun_lights.direction", d)
        _require_radiance("sun_lights.irradiance", e)
        _require_nonnegative("sun_lights.half_angle", half)
        if (half >= np.pi / 2).any():
            raise SceneError("sun_lights.half_angle: must be below 90 degrees")
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        if s and (norm < 1e-12).any():
            raise SceneError("sun_lights.direction: zero-length direction")
        object.__setattr__(self, "direction", d / np.where(norm > 0, norm, 1))
        object.__setattr__(self, "irradiance", e)
        object.__setattr__(self, "half_angle", half)
        object.__setattr__(self, "camera_visible", vis)


PROJECTIONS = ("equirectangular", "mirror_ball")


@dataclass(frozen=True)
class Environment:
    """An image around the scene (Blender's Environment Texture in the world): the radiance
    arriving from direction d is strength x image(projection(normalize(texture_from_world d))).

    image: (H, W, 3) scene-linear RGB radiance, float16 or float32 (textures.compact), row 0 at
        the bottom (Blender's pixel order); non-negative, at most MAX_RADIANCE.
    projection: "equirectangular" (Cycles': u = (pi - atan2(y, x)) / 2 pi, so the image's
        middle column looks along +X; v = 1 - theta / pi from the zenith +Z) or "mirror_ball"
        (an orthographic photo of a mirror ball, seen from -Y).
    interpolation / extension: textures.py's; Cycles reads environment images with "repeat".
    encoding: "linear", or "srgb" for values stored sRGB-encoded and decoded after each lookup
        (textures.py: Cycles' treatment of 8-bit colour images).
    texture_from_world: (3, 3) invertible linear map of directions (the Mapping node's rotation
        and scale).
    strength: (3,) the Background's strength and colour factor, non-negative.
    """

    image: np.ndarray
    projection: Literal["equirectangular", "mirror_ball"] = "equirectangular"
    interpolation: Literal["closest", "linear", "cubic"] = "linear"
    extension: Literal["repeat", "extend", "clip", "mirror"] = "repeat"
    encoding: Literal["linear", "srgb"] = "linear"
    texture_from_world: np.ndarray = field(default_factory=lambda: np.eye(3))
    strength: np.ndarray = field(default_factory=lambda: np.ones(3))

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.dtype not in (np.float16, np.float32):
            img = _array("environment.image", img, np.float32, (None, None, 3))
        img = np.ascontiguousarray(img)
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
            raise SceneError(f"environment.image: expected shape (H, W, 3), got {img.shape}")
        # float16 stops at 65504, far below MAX_RADIANCE: only its sign and finiteness matter,
        # and both are in the bits: below 0x7C00 is finite and positive (IEEE 754 binary16).
        if img.dtype != np.float16:
            _require_radiance("environment.image", img)
        elif img.size and not img.view(np.uint16).max() < 0x7C00:
            _require_nonnegative("environment.image", img)
        for name, value, choices in (
            ("projection", self.projection, PROJECTIONS),
            ("interpolation", self.interpolation, ("closest", "linear", "cubic")),
            ("extension", self.extension, ("repeat", "extend", "clip", "mirror")),
            ("encoding", self.encoding, ("linear", "srgb")),
        ):
            if value not in choices:
                raise SceneError(f"environment.{name}: {value!r} is not one of {choices}")
        m = _array("environment.texture_from_world", self.texture_from_world, np.float64, (3, 3))
        _require_finite("environment.texture_from_world", m)
        if not abs(np.linalg.det(m)) > 1e-12 * max(float(np.abs(m).max()), 1e-300) ** 3:
            raise SceneError("environment.texture_from_world: singular (a zero scale?)")
        strength = _array("environment.strength", self.strength, np.float64, (3,))
        _require_radiance("environment.strength", strength)
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "texture_from_world", m)
        object.__setattr__(self, "strength", strength)


@dataclass(frozen=True)
class Scene:
    """Everything the kernel renders. The world is `world_radiance`, a uniform environment
    (Blender's world colour x strength; black means no environment light and costs nothing),
    plus `environment`, an image around the scene, when there is one."""

    camera: Camera
    mesh: Mesh
    materials: Materials
    area_lights: AreaLights = field(default_factory=AreaLights)
    point_lights: PointLights = field(default_factory=PointLights)
    sun_lights: SunLights = field(default_factory=SunLights)
    world_radiance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    environment: Environment | None = None

    def __post_init__(self) -> None:
        for name, value, kind in (
            ("camera", self.camera, Camera),
            ("mesh", self.mesh, Mesh),
            ("materials", self.materials, Materials),
            ("area_lights", self.area_lights, AreaLights),
            ("point_lights", self.point_lights, PointLights),
            ("sun_lights", self.sun_lights, SunLights),
        ):
            if not isinstance(value, kind):
                what = "missing" if value is None else f"a {type(value).__name__}"
                raise SceneError(f"scene: {name} is {what}, expected a {kind.__name__}")
        if self.environment is not None and not isinstance(self.environment, Environment):
            raise SceneError(
                f"scene: environment is a {type(self.environment).__name__}, expected an "
                "Environment or None"
            )
        mat_ids = self.mesh.material_ids
        if mat_ids.size and (mat_ids.min() < 0 or mat_ids.max() >= self.materials.kind.shape[0]):
            raise SceneError("mesh.material_ids: indices outside the material table")
        world = _array("world_radiance", self.world_radiance, np.float64, (3,))
        _require_radiance("world_radiance", world)
        object.__setattr__(self, "world_radiance", tuple(float(x) for x in world))


_TEXTURE_OPS = {"const", "attribute", "image", "checker", "mapping", "mix", "math", "invert",
                "ramp", "gamma", "separate", "combine", "luminance", "average", "grey",
                "normal_map", "bump", "noise", "voronoi", "gradient", "hsv", "bright_contrast",
                "vector_math"}  # fmt: skip


def _texture_program(program: dict) -> dict:
    """A texture program (kernel/texture_nodes.py) checked for what would fail at render time:
    unknown operations, an output that is not a register, images that are not (H, W, 3)
    arrays of finite non-negative values."""
    ops = [tuple(op) for op in program["ops"]]
    images = []
    for i, tex in enumerate(program.get("images", ())):
        img = np.ascontiguousarray(tex["image"])
        if img.dtype not in (np.float16, np.float32) or img.ndim != 3 or img.shape[2] != 3:
            raise SceneError(f"texture image {i}: expected (H, W, 3) float16 or float32")
        _require_nonnegative(f"texture image {i}", img)
        images.append({**tex, "image": img})
    for op in ops:
        if op[0] not in _TEXTURE_OPS:
            raise SceneError(f"texture program: unknown operation {op[0]!r}")
    out = int(program["output"])
    if not 0 <= out < len(ops):
        raise SceneError("texture program: output is not a register")
    return {"ops": ops, "images": images, "output": out}
