"""Procedural scenes shared by tests, benchmarks and examples.

Z is up, as in Blender. `cornell_box` follows the seed renderer's two test cases: a light that
covers almost the whole ceiling (where NEE alone is noisy) and several small cube lights of the
same total power (where BSDF sampling alone is noisy). `furnace` is a closed emitting diffuse
enclosure whose radiance has a closed form, Le / (1 - rho) (Le (1 - rho^(n+2)) / (1 - rho) with
max_bounces = n).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .scene import MATERIAL_DIFFUSE, Camera, Materials, Mesh, Scene


class MeshBuilder:
    """Accumulates quads and boxes into one triangle list with material ids."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.triangles: list[np.ndarray] = []
        self.materials: list[np.ndarray] = []
        self._count = 0

    def add(self, vertices, triangles, material: int) -> None:
        v = np.asarray(vertices, np.float64)
        t = np.asarray(triangles, np.int64) + self._count
        self.vertices.append(v)
        self.triangles.append(t)
        self.materials.append(np.full(t.shape[0], material))
        self._count += v.shape[0]

    def quad(self, a, b, c, d, material: int) -> None:
        """Quad a-b-c-d (counter-clockwise seen from the side its normal points to)."""
        self.add([a, b, c, d], [[0, 1, 2], [0, 2, 3]], material)

    def box(self, lo, hi, material: int, rotate_z: float = 0.0) -> None:
        """Axis-aligned box [lo, hi] rotated about its vertical axis, outward normals."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        corners = np.array(
            [[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])]
        )
        centre = 0.5 * (lo + hi)
        c, s = np.cos(rotate_z), np.sin(rotate_z)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        corners = (corners - centre) @ rot.T + centre
        faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
        tris = [[f[0], f[1], f[2]] for f in faces] + [[f[0], f[2], f[3]] for f in faces]
        self.add(corners, tris, material)

    def mesh(self) -> Mesh:
        return Mesh(
            np.concatenate(self.vertices),
            np.concatenate(self.triangles).astype(np.int32),
            np.concatenate(self.materials).astype(np.int32),
        )


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """world_from_camera for a camera at `eye` looking at `target` (camera -Z forward, +Y up)."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, back, eye
    return m


def fitted_window(width: int, height: int, half: float) -> tuple[float, float, float, float]:
    """Screen window at depth 1 whose shorter side spans [-half, half] (Blender's sensor fit
    AUTO keeps the larger side's field of view; here the shorter one is kept, so the box fits)."""
    aspect = width / height
    return (
        -half * max(aspect, 1),
        half * max(aspect, 1),
        -half / min(aspect, 1),
        half / min(aspect, 1),
    )


def _resolution(resolution) -> tuple[int, int]:
    if isinstance(resolution, int):
        return resolution, resolution
    return int(resolution[0]), int(resolution[1])


WHITE, RED, GREEN = (0.725, 0.71, 0.68), (0.63, 0.065, 0.05), (0.14, 0.45, 0.091)
LIGHT_COLOUR = np.array([1.0, 0.85, 0.6])


def cornell_box(light: Literal["large", "small"] = "large", resolution=256) -> Scene:
    """The Cornell box (2 m cube, floor z = 0, open towards -y) lit from the ceiling.

    light="large": one emitter covering 95% x 95% of the ceiling, radiance LIGHT_COLOUR.
    light="small": four 10 cm emitting cubes whose outward power equals the large light's.
    """
    width, height = _resolution(resolution)
    b = MeshBuilder()
    white, red, green, emit = 0, 1, 2, 3
    b.quad([-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], white)  # floor
    b.quad([-1, 1, 0], [1, 1, 0], [1, 1, 2], [-1, 1, 2], white)  # back wall
    b.quad([-1, -1, 0], [-1, 1, 0], [-1, 1, 2], [-1, -1, 2], red)  # left wall
    b.quad([1, -1, 0], [1, -1, 2], [1, 1, 2], [1, 1, 0], green)  # right wall
    b.box([-0.65, -0.1, 0], [-0.05, 0.5, 1.2], white, rotate_z=0.3)  # tall box
    b.box([0.05, -0.6, 0], [0.65, 0.0, 0.6], white, rotate_z=-0.3)  # short box
    large_half = 0.95
    large_area = (2 * large_half) ** 2
    h = large_half if light == "large" else 0.0
    # Ceiling (normal -z): a frame around a flush light opening of half-width h, so no surface
    # sits just behind the light (a near-contact gap would dominate the variance).
    for a, c in (((-1, -1), (-h, 1)), ((h, -1), (1, 1)), ((-h, -1), (h, -h)), ((-h, h), (h, 1))):
        if a[0] < c[0] and a[1] < c[1]:
            b.quad([a[0], a[1], 2], [a[0], c[1], 2], [c[0], c[1], 2], [c[0], a[1], 2], white)
    if light == "large":
        b.quad([-h, -h, 2], [-h, h, 2], [h, h, 2], [h, -h, 2], emit)
        radiance = LIGHT_COLOUR
    elif light == "small":
        side = 0.1
        for x, y in ((-0.5, -0.3), (0.5, -0.3), (-0.5, 0.5), (0.5, 0.5)):
            b.box([x - side / 2, y - side / 2, 1.7], [x + side / 2, y + side / 2, 1.7 + side], emit)
        # Same outward power as the large light: L_small * A_cubes = L_large * A_large.
        radiance = LIGHT_COLOUR * large_area / (4 * 6 * side * side)
    else:
        raise ValueError(f"light must be 'large' or 'small', not {light!r}")
    materials = Materials(
        kind=np.full(4, MATERIAL_DIFFUSE),
        albedo=np.array([WHITE, RED, GREEN, (0.0, 0.0, 0.0)]),
        emission=np.array([(0, 0, 0), (0, 0, 0), (0, 0, 0), radiance], dtype=np.float64),
        names=("white", "red", "green", "light"),
    )
    window = fitted_window(width, height, 0.42)
    camera = Camera(look_at([0, -3.6, 1.0], [0, 0, 1.0]), width, height, screen_window=window)
    return Scene(camera=camera, mesh=b.mesh(), materials=materials)


def furnace(
    albedo: float = 0.5,
    emission: float = 0.5,
    resolution=16,
    offset=(0.0, 0.0, 0.0),
    scale: float = 1.0,
    shape: Literal["cube", "sphere"] = "cube",
    subdivisions: int = 2,
) -> Scene:
    """A camera inside a closed diffuse enclosure where every surface has albedo `albedo` and
    emits `emission`: radiance Le / (1 - rho) everywhere, Le (1 - rho^(n+2)) / (1 - rho) with
    max_bounces = n. `offset` and `scale` move and size the whole scene (camera included)."""
    width, height = _resolution(resolution)
    b = MeshBuilder()
    if shape == "cube":
        b.box([-1, -1, -1], [1, 1, 1], 0)
    else:
        v, t = icosphere(subdivisions)
        b.add(v, t, 0)
    mesh = b.mesh()
    verts = mesh.vertices * scale + np.asarray(offset, np.float64)
    mesh = Mesh(verts, mesh.triangles, mesh.material_ids)
    materials = Materials.single((albedo,) * 3, (emission,) * 3)
    cam = look_at([0, 0, 0], [0.3, 1.0, 0.2])
    cam[:3, 3] = np.asarray(offset, np.float64)
    camera = Camera(
        cam, width, height, screen_window=(-1.2, 1.2, -1.2, 1.2), clip_start=1e-3 * scale
    )
    return Scene(camera=camera, mesh=mesh, materials=materials)


def icosphere(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere (outward, counter-clockwise triangles) subdivided `subdivisions` times."""
    phi = (1 + 5**0.5) / 2
    v = [
        [-1, phi, 0],
        [1, phi, 0],
        [-1, -phi, 0],
        [1, -phi, 0],
        [0, -1, phi],
        [0, 1, phi],
        [0, -1, -phi],
        [0, 1, -phi],
        [phi, 0, -1],
        [phi, 0, 1],
        [-phi, 0, -1],
        [-phi, 0, 1],
    ]
    f = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = f
    # One midpoint cache for all levels: an edge split at one level never reappears later.
    cache: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in cache:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            cache[key] = len(verts) - 1
        return cache[key]

    for _ in range(subdivisions):
        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    return np.array(verts), np.array(faces)


def sunlit_shelter(resolution=64) -> Scene:
    """An outdoor scene whose noise is heterogeneous, as in real scenes (for adaptive sampling).

    A sun (soft, 0.03 rad half-angle) and a uniform sky light a grey ground plane, a red box and
    an open shelter (roof, back and side walls, open towards the camera) with a sphere inside.
    About 40% of the frame sees the sky: camera rays that miss return the world radiance exactly,
    so those pixels have zero variance. The sunlit ground is moderately noisy (sky and bounce
    light), and the shelter's inside, lit only by light entering through its open side, has about
    10x the ground's relative variance. With per-pixel relative variances v_i, the allocation
    n_i proportional to sqrt(v_i) beats uniform sampling by mean(v) / mean(sqrt(v))^2, about 2x
    here against about 1.4x on the Cornell boxes (measured at 64 px).
    """
    from .scene import SunLights  # local: appended function, the module's imports stay as they are

    width, height = _resolution(resolution)
    b = MeshBuilder()
    ground, white, red = 0, 1, 2
    b.quad([-12, -12, 0], [12, -12, 0], [12, 12, 0], [-12, 12, 0], ground)
    x0, x1, y0, y1, top = -1.6, 0.6, -0.6, 1.2, 1.3
    b.box([x0, y0, top], [x1, y1, top + 0.08], white)  # roof
    b.box([x0, y1, 0], [x1, y1 + 0.08, top], white)  # back wall
    b.box([x0 - 0.08, y0, 0], [x0, y1, top], white)  # left wall
    b.box([x1, y0 + 0.5, 0], [x1 + 0.08, y1, top], white)  # right wall, partial
    b.box([1.3, 0.3, 0], [1.9, 0.9, 0.9], red, rotate_z=0.5)
    v, t = icosphere(2)
    b.add(v * 0.3 + np.array([-0.6, 0.5, 0.3]), t, white)
    materials = Materials(
        kind=np.full(3, MATERIAL_DIFFUSE),
        albedo=np.array([(0.5, 0.5, 0.5), (0.8, 0.8, 0.8), (0.7, 0.2, 0.15)]),
        emission=np.zeros((3, 3)),
        names=("ground", "white", "red"),
    )
    sun = SunLights(
        direction=np.array([[0.55, -0.45, 0.7]]),
        irradiance=np.array([[3.0, 2.8, 2.5]]),
        half_angle=np.array([0.03]),
    )
    window = fitted_window(width, height, 0.5)
    camera = Camera(look_at([0.0, -4.5, 1.2], [0, 0, 0.9]), width, height, screen_window=window)
    return Scene(
        camera=camera,
        mesh=b.mesh(),
        materials=materials,
        sun_lights=sun,
        world_radiance=(0.05, 0.07, 0.12),
    )


def emissive_room(resolution=64, albedo: float = 0.5, emission: float = 0.5) -> Scene:
    """A closed room whose every wall reflects `albedo` and emits `emission`, with a
    non-emitting diffuse sphere (albedo 0.8) on the floor: furnace-like (light everywhere,
    every path long), a stress test of throughput and of sampling at deep bounces. Without
    the sphere the radiance would be Le / (1 - rho) everywhere."""
    width, height = _resolution(resolution)
    b = MeshBuilder()
    b.box([-1, -1, 0], [1, 1, 2], 0)
    v, t = icosphere(3)
    b.add(v * 0.45 + np.array([0.2, 0.1, 0.45]), t, 1)
    materials = Materials(
        kind=np.full(2, MATERIAL_DIFFUSE),
        albedo=np.array([(albedo,) * 3, (0.8, 0.8, 0.8)]),
        emission=np.array([(emission,) * 3, (0.0, 0.0, 0.0)]),
        names=("walls", "sphere"),
    )
    window = fitted_window(width, height, 0.55)
    camera = Camera(
        look_at([-0.3, -0.95, 1.3], [0.2, 0.1, 0.45]), width, height, screen_window=window
    )
    return Scene(camera=camera, mesh=b.mesh(), materials=materials)


# Veach's MIS scene (thesis, section 9.3.4; the layout of Bitterli's "veach-mis" rendering
# resources): four sphere lights of equal power, radii 0.0333, 0.1, 0.3 and 0.9 with radiances
# 901.803, 100, 11.1111 and 1.23457 (L r^2 = 1), over four glossy plates of increasing
# roughness, each tilted to mirror the row of lights into the camera.
VEACH_LIGHTS = ((-3.75, 0.0333, 901.803), (-1.25, 0.1, 100.0), (1.25, 0.3, 11.1111),
                (3.75, 0.9, 1.23457))  # fmt: skip
VEACH_ROUGHNESS = (0.02, 0.05, 0.1, 0.3)  # farthest plate to nearest
VEACH_EYE, VEACH_TARGET, VEACH_FOV = (0.0, 2.0, 15.0), (0.0, -2.0, 2.5), 28.0
# Plate centres, chosen so the four plates fill the view one above the other.
VEACH_CENTRES = ((0.0, -0.85, 0.8), (0.0, -1.86, 2.4), (0.0, -2.61, 4.0), (0.0, -3.07, 5.6))


def veach_plate_corners() -> list[np.ndarray]:
    """(4, 3) corners of each plate (counter-clockwise seen from the camera), farthest first:
    9 m wide, 1.4 m deep, the normal halfway between the directions to the camera and to the
    lights' centre, so the plate mirrors the lights into the view."""
    eye, lights = np.array(VEACH_EYE), np.array([0.0, 0.0, 0.0])
    out = []
    for centre in map(np.array, VEACH_CENTRES):
        to_eye = (eye - centre) / np.linalg.norm(eye - centre)
        to_light = (lights - centre) / np.linalg.norm(lights - centre)
        n = (to_eye + to_light) / np.linalg.norm(to_eye + to_light)
        x = np.array([1.0, 0.0, 0.0])
        t = np.cross(n, x)
        half_w, half_d = 4.5, 0.7
        quad = [centre - half_w * x - half_d * t, centre + half_w * x - half_d * t,
                centre + half_w * x + half_d * t, centre - half_w * x + half_d * t]  # fmt: skip
        if np.dot(np.cross(quad[1] - quad[0], quad[2] - quad[0]), n) < 0:
            quad = quad[::-1]
        out.append(np.array(quad))
    return out


def veach_plates(resolution=(96, 64), multiscatter: bool = False,
                 roughness=VEACH_ROUGHNESS, lights=VEACH_LIGHTS) -> Scene:  # fmt: skip
    """Veach's four plates under four sphere lights (Glossy BSDF plates, colour 0.7, GGX
    roughness 0.02 to 0.3, or `roughness`; `lights`: (x, radius, radiance) of each; a black
    world)."""
    from .scene import MATERIAL_CLOSURES, Closures, PointLights
    from .shaders import glossy

    width, height = _resolution(resolution)
    b = MeshBuilder()
    for i, quad in enumerate(veach_plate_corners()):
        b.quad(*quad, material=i)
    rows = [{**glossy((0.7,) * 3, r, multiscatter=multiscatter)[0], "material": i}
            for i, r in enumerate(roughness)]  # fmt: skip
    materials = Materials(
        kind=np.full(4, MATERIAL_CLOSURES), albedo=np.zeros((4, 3)), emission=np.zeros((4, 3)),
        names=tuple(f"plate {r}" for r in roughness), closures=Closures.from_rows(rows),
    )  # fmt: skip
    x, r, radiance = (np.array(c) for c in zip(*lights, strict=True))
    spheres = PointLights(
        position=np.stack([x, np.zeros(4), np.zeros(4)], axis=1),
        intensity=np.repeat((radiance * np.pi * r * r)[:, None], 3, axis=1),
        radius=r, soft_falloff=np.zeros(4, bool), camera_visible=np.ones(4, bool),
    )  # fmt: skip
    half = np.tan(np.radians(VEACH_FOV) / 2)
    camera = Camera(look_at(VEACH_EYE, VEACH_TARGET, (0, 1, 0)), width, height,
                    screen_window=fitted_window(width, height, half))  # fmt: skip
    return Scene(camera=camera, mesh=b.mesh(), materials=materials, point_lights=spheres)


def glossy_sphere(rows: list[dict], resolution=32) -> Scene:
    """A sphere (smooth normals) of the given closure rows on a grey floor, lit by a 1 m
    square light and a dim sky: every lobe sees a light, a surface and the world."""
    from .scene import MATERIAL_CLOSURES, AreaLights, Closures

    width, height = _resolution(resolution)
    v, t = icosphere(4)
    b = MeshBuilder()
    b.quad([-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0], 1)
    b.add(v * 0.7 + np.array([0.0, 0.0, 0.7]), t, 0)
    mesh = b.mesh()
    normals = np.zeros((mesh.triangles.shape[0], 3, 3), np.float32)
    normals[:2] = (0, 0, 1)
    normals[2:] = v[t]
    mesh = Mesh(mesh.vertices, mesh.triangles, mesh.material_ids, normals)
    materials = Materials(
        kind=np.array([MATERIAL_CLOSURES, 0]), albedo=np.array([(0, 0, 0), (0.5, 0.5, 0.5)]),
        emission=np.zeros((2, 3)), names=("sphere", "floor"),
        closures=Closures.from_rows([{**r, "material": 0} for r in rows]),
    )  # fmt: skip
    light = np.array([[[0.5, -1.5, 2.5], [1.5, -1.5, 2.5], [1.5, -0.5, 2.5]],
                      [[0.5, -1.5, 2.5], [1.5, -0.5, 2.5], [0.5, -0.5, 2.5]]])  # fmt: skip
    lights = AreaLights(light[:, ::-1].copy(), np.full((2, 3), 20.0))  # facing down
    window = fitted_window(width, height, 0.4)
    camera = Camera(look_at([0, -3.2, 1.4], [0, 0, 0.7]), width, height, screen_window=window)
    return Scene(camera=camera, mesh=mesh, materials=materials, area_lights=lights,
                 world_radiance=(0.1, 0.12, 0.15))  # fmt: skip


def sky_with_sun(
    width: int = 64,
    sun_radiance: float = 2000.0,
    sun_theta: float = 0.7,
    sun_phi: float = 0.5,
    channels: int = 3,
) -> np.ndarray:
    """(width / 2, width, channels) float32 equirectangular HDR environment (row 0 at the
    bottom, environment.py's convention): a blue-to-white sky over a darker ground and a sun
    of about a texel (Gaussian falloff, `sun_radiance` at its centre) at polar angle sun_theta
    from +Z, azimuth sun_phi from +X. A fourth channel, when asked for, is alpha 1. Built in
    strips of rows, so an 8K image needs no float64 copy of itself."""
    h = width // 2
    out = np.empty((h, width, channels), np.float32)
    if channels == 4:
        out[..., 3] = 1.0
    phi = np.pi - 2 * np.pi * (np.arange(width) + 0.5) / width
    sun = np.array(
        [np.sin(sun_theta) * np.cos(sun_phi), np.sin(sun_theta) * np.sin(sun_phi)]
        + [np.cos(sun_theta)]
    )
    texel = np.pi / h
    for r0 in range(0, h, 256):
        rows = np.arange(r0, min(r0 + 256, h))
        theta = np.pi * (1 - (rows + 0.5) / h)
        st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
        d = (st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (rows.size, width)))
        up = np.clip(d[2], 0, 1)
        sky = (0.4 + 0.6 * (1 - up), 0.6 + 0.4 * (1 - up), np.ones_like(up))
        angle = np.arccos(np.clip(sun[0] * d[0] + sun[1] * d[1] + sun[2] * d[2], -1, 1))
        blob = sun_radiance * np.exp(-((angle / texel) ** 2))
        colours = zip(sky, (0.15, 0.12, 0.1), (1.0, 0.9, 0.7), strict=True)
        for c, (sky_c, ground_c, sun_c) in enumerate(colours):
            out[rows, :, c] = np.where(d[2] > 0, sky_c, ground_c) + sun_c * blob
    return out
