"""Degenerate and invalid kernel input (issue 5): every case renders correctly or raises one
SceneError naming the field and the problem; no NaN or Inf ever reaches the film.

Oracles: the furnace and Lambert closed forms (zero-area and sliver triangles must not change
them), exact zeros (no light, zero power, a camera inside a closed box with every light outside),
exact world radiance (empty mesh), mirror symmetry (a mirrored scene renders the mirrored image,
within 5 sigma of the difference), and the text of the SceneError.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from direct_scenes import (
    ALBEDO,
    Emitter,
    View,
    assert_finite_film,
    check_image,
    direct_scene,
    expected_direct,
    image_mean_z,
)
from oracles import furnace_radiance

from ember.kernel import (
    MATERIAL_DIFFUSE,
    AreaLights,
    Camera,
    Materials,
    Mesh,
    PointLights,
    RenderSettings,
    Scene,
    SceneError,
    SunLights,
    render,
    scenes,
)
from ember.kernel.prepare import PreparedScene

LE, RHO = 0.5, 0.8


def exact(strategy: str = "bsdf", samples: int = 4, bounces: int = 8) -> RenderSettings:
    return RenderSettings(
        samples=samples, max_bounces=bounces, diffuse_bounces=bounces, strategy=strategy,
        russian_roulette=False,
    )  # fmt: skip


# ---- zero-area and sliver triangles ----------------------------------------------------------


def furnace_with(extra_vertices, extra_triangles, shape: str = "sphere") -> Scene:
    """The furnace plus extra triangles of the same emissive material."""
    base = scenes.furnace(RHO, LE, resolution=8, shape=shape, subdivisions=3)
    v = np.concatenate([base.mesh.vertices, np.asarray(extra_vertices, np.float64)])
    n = base.mesh.vertices.shape[0]
    t = np.concatenate([base.mesh.triangles, np.asarray(extra_triangles, np.int32) + n])
    mesh = Mesh(v, t, np.zeros(t.shape[0], np.int32))
    return Scene(base.camera, mesh, base.materials)


# Inside the unit sphere: coincident corners, collinear corners, and a triangle on one point.
ZERO_AREA_VERTICES = [
    [0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [0.4, -0.2, 0.1],
    [-0.3, 0.0, 0.0], [0.0, 0.1, 0.0], [0.3, 0.2, 0.0],
    [0.2, 0.2, -0.2],
]  # fmt: skip
ZERO_AREA_TRIANGLES = [[0, 1, 2], [3, 4, 5], [6, 6, 6]]


def test_zero_area_triangles_leave_the_exact_furnace_exact() -> None:
    scene = furnace_with(ZERO_AREA_VERTICES, ZERO_AREA_TRIANGLES)
    film = render(scene, exact())
    np.testing.assert_allclose(film.mean(), furnace_radiance(LE, RHO, 8), rtol=1e-12, atol=0)
    ps = PreparedScene(scene, RenderSettings())
    # The kernel gives them area 0, hence pmf 0: never NEE-sampled, no division by their area.
    assert (ps.lights.triangles.area[-3:] == 0).all() and (ps.lights.triangles.pmf[-3:] == 0).all()
    assert np.isfinite(ps.lights.triangles.pmf).all()
    ps.close()


@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_zero_area_emitters_leave_the_nee_and_mis_furnace_unbiased(strategy: str) -> None:
    film = render(
        furnace_with(ZERO_AREA_VERTICES, ZERO_AREA_TRIANGLES),
        RenderSettings(samples=256, max_bounces=3, strategy=strategy, seed=31),
    )
    assert film.stats["rejected_samples"] == 0
    assert abs(image_mean_z(film, furnace_radiance(LE, RHO, 3))) <= 5.0


def test_zero_area_emitters_alone_render_black() -> None:
    """The only light has no area: every power weight is 0, NEE is off, nothing is NaN."""
    mesh = Mesh(
        np.array(ZERO_AREA_VERTICES) + [0.0, 0.0, -2.0],
        np.array(ZERO_AREA_TRIANGLES, np.int32),
        np.zeros(3, np.int32),
    )
    scene = Scene(Camera(np.eye(4), 8, 8), mesh, Materials.single((0.5,) * 3, (10.0,) * 3))
    for strategy in ("bsdf", "nee", "mis"):
        film = render(scene, exact(strategy))
        assert_finite_film(film)
        assert (film.mean() == 0).all() and film.stats["rays"]["shadow"] == 0


def sliver_cube(aspect: float) -> Scene:
    """The furnace cube with every face split into four triangles around an interior point
    1 / aspect from the middle of one edge: one triangle per face is a 2 x 1/aspect sliver
    (aspect ratio ~2 x aspect). Cube edges are unchanged, so the mesh stays watertight."""
    b = scenes.MeshBuilder()
    ref = scenes.furnace(RHO, LE, resolution=8, shape="cube")
    corners = ref.mesh.vertices[ref.mesh.triangles]
    for k in range(6):  # MeshBuilder.box: face k is triangles (f0 f1 f2) k and (f0 f2 f3) k + 6
        t1, t2 = corners[k], corners[k + 6]
        quad = [t1[0], t1[1], t1[2], t2[2]]
        centre = np.mean(quad, axis=0)
        mid = 0.5 * (quad[0] + quad[1])
        p = mid + (centre - mid) / np.linalg.norm(centre - mid) / aspect
        verts = [*quad, p]
        b.add(verts, [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], 0)
    return Scene(ref.camera, b.mesh(), ref.materials)


@pytest.mark.parametrize("aspect", [1e3, 1e6])
def test_sliver_triangles_keep_the_furnace_exact(aspect: float) -> None:
    scene = sliver_cube(aspect)
    ps = PreparedScene(scene, RenderSettings())
    area = ps.tris.area
    assert area.min() == pytest.approx(1.0 / aspect, rel=1e-6)  # float64: 2 x (1 / aspect) / 2
    assert area.sum() == pytest.approx(24.0, rel=1e-12)
    ps.close()
    film = render(scene, exact())
    np.testing.assert_allclose(film.mean(), furnace_radiance(LE, RHO, 8), rtol=1e-12, atol=0)
    assert (film.alpha() == 1).all()


@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_sliver_emitters_nee_and_mis_furnace(strategy: str) -> None:
    """NEE samples slivers by their float64 area: the mean stays unbiased (the cube's edges
    make the NEE estimator heavy-tailed, so 3 bounces and the image mean only)."""
    film = render(
        sliver_cube(1e6), RenderSettings(samples=256, max_bounces=1, strategy=strategy, seed=32)
    )
    assert film.stats["rejected_samples"] == 0
    assert abs(image_mean_z(film, furnace_radiance(LE, RHO, 1))) <= 5.0


@pytest.mark.parametrize("strategy", ["nee", "mis"])
def test_sliver_light_matches_lambert(strategy: str) -> None:
    """A 1 m x 1 um (aspect 1e6) area light at height 0.5: E from Lambert's formula."""
    sliver = np.array([[-0.5, 0.0, 0.5], [0.5, 1e-6, 0.5], [0.5, 0.0, 0.5]])
    assert np.cross(sliver[1] - sliver[0], sliver[2] - sliver[0])[2] < 0  # faces down
    emitters = [Emitter(sliver, np.array([1e6, 8e5, 6e5]))]
    view = View(res_x=8, res_y=8)
    film = render(
        direct_scene(emitters, view),
        RenderSettings(samples=256, max_bounces=0, strategy=strategy, seed=33),
    )
    check_image(film, expected_direct(emitters, view))


# ---- NaN, Inf and out-of-range input: one clear SceneError -----------------------------------

V3 = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, -1.0]])
CAM = Camera(np.eye(4), 4, 4)


def with_value(arr, value, index=(0, 0)) -> np.ndarray:
    out = np.array(arr, np.float64, copy=True)
    out[index] = value
    return out


INVALID = {
    "nan-vertex": (lambda v: Mesh(with_value(V3, v), [[0, 1, 2]], [0]), "mesh.vertices"),
    "nan-normal": (
        lambda v: Mesh(V3, [[0, 1, 2]], [0], with_value(np.ones((1, 3, 3)), v, (0, 1, 2))),
        "mesh.corner_normals",
    ),
    "nan-area-light": (
        lambda v: AreaLights(with_value(V3, v)[None], [[1.0, 1.0, 1.0]]),
        "area_lights.triangles",
    ),
    "nan-radiance": (lambda v: AreaLights(V3[None], [[v, 1.0, 1.0]]), "area_lights.radiance"),
    "nan-emission": (lambda v: Materials.single(emission=(v, 0, 0)), "materials.emission"),
    "nan-albedo": (lambda v: Materials.single(albedo=(v, 0, 0)), "materials.albedo"),
    "nan-point": (lambda v: PointLights([[v, 0, 0]], [[1, 1, 1]]), "point_lights.position"),
    "nan-intensity": (lambda v: PointLights([[0, 0, 0]], [[v, 1, 1]]), "point_lights.intensity"),
    "nan-spot-cone": (
        lambda v: PointLights([[0, 0, 0]], [[1, 1, 1]], [[0, 0, -1]], [v], [0.1]),
        "point_lights.cos_half_angle",
    ),
    "nan-sun": (lambda v: SunLights([[0, 0, v]], [[1, 1, 1]]), "sun_lights.direction"),
    "nan-sun-irradiance": (lambda v: SunLights([[0, 0, 1]], [[v, 1, 1]]), "sun_lights.irradiance"),
    "nan-camera": (lambda v: Camera(with_value(np.eye(4), v, (0, 3)), 4, 4), "camera.world"),
    "nan-world": (
        lambda v: Scene(CAM, Mesh.empty(), Materials.single(), world_radiance=(v, 0, 0)),
        "world_radiance",
    ),
}


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("case", list(INVALID))
def test_non_finite_input_names_the_field(case: str, value: float) -> None:
    build, field = INVALID[case]
    with pytest.raises(SceneError, match=re.escape(field)) as err:
        build(value)
    text = str(err.value)
    # One line saying what is wrong: non-finite (or, for -inf in a non-negative field, negative).
    assert "non-finite" in text or "negative" in text or "zero-length" in text, text


NEGATIVE = {
    "radiance": lambda: AreaLights(V3[None], [[-1.0, 1.0, 1.0]]),
    "emission": lambda: Materials.single(emission=(-0.1, 0, 0)),
    "intensity": lambda: PointLights([[0, 0, 0]], [[-5.0, 0, 0]]),
    "irradiance": lambda: SunLights([[0, 0, 1]], [[-1.0, 0, 0]]),
    "world": lambda: Scene(CAM, Mesh.empty(), Materials.single(), world_radiance=(0, -1, 0)),
}


@pytest.mark.parametrize("case", list(NEGATIVE))
def test_negative_light_power_is_rejected_by_the_kernel(case: str) -> None:
    """The kernel's emitters are physical (the alias table needs weights >= 0). Blender's
    negative light energy is handled in engine/export (tests/integration/test_extremes_bpy.py)."""
    with pytest.raises(SceneError, match="negative values are not physical"):
        NEGATIVE[case]()


def test_out_of_range_input_names_the_limit() -> None:
    with pytest.raises(SceneError, match=r"mesh.vertices: 5 coordinates beyond \+-1e\+20 m"):
        Mesh(V3 * 1e21, [[0, 1, 2]], [0])
    with pytest.raises(SceneError, match=r"area_lights.radiance: 1 values above 1e\+30"):
        AreaLights(V3[None], [[1e31, 1.0, 1.0]])
    with pytest.raises(SceneError, match=r"mesh.triangles: indices outside \[0, 3\)"):
        Mesh(V3, [[0, 1, 3]], [0])
    with pytest.raises(SceneError, match="mesh.material_ids: indices outside"):
        Scene(CAM, Mesh(V3, [[0, 1, 2]], [1]), Materials.single())
    with pytest.raises(SceneError, match="singular rotation"):
        Camera(np.diag([1.0, 1.0, 0.0, 1.0]), 4, 4)
    with pytest.raises(SceneError, match="resolution 0x4 has no pixels"):
        Camera(np.eye(4), 0, 4)
    with pytest.raises(SceneError, match="resolution must be an integer"):
        Camera(np.eye(4), 2.5, 4)


@pytest.mark.parametrize("missing", ["camera", "mesh", "materials"])
def test_missing_scene_parts_raise_scene_error(missing: str) -> None:
    parts = {"camera": CAM, "mesh": Mesh.empty(), "materials": Materials.single()}
    parts[missing] = None
    with pytest.raises(SceneError, match=f"scene: {missing} is missing"):
        Scene(**parts)


# ---- empty, unlit and black scenes -----------------------------------------------------------


def test_empty_mesh_sees_the_world_exactly() -> None:
    world = (0.3, 0.2, 0.1)
    scene = Scene(CAM, Mesh.empty(), Materials.single(), world_radiance=world)
    for strategy in ("bsdf", "nee", "mis"):
        film = render(scene, exact(strategy))
        assert (film.mean() == np.array(world)).all() and (film.alpha() == 0).all()
        assert np.isinf(film.depth()).all()


def test_empty_mesh_with_lights_only() -> None:
    """No surface: a camera-visible area light is seen directly, hidden lights are not."""
    light = np.array([[[-1, -1, -1], [1, -1, -1], [0, 1, -1]]], np.float64)  # faces +z: the camera
    for visible, expected in ((True, 2.0), (False, 0.0)):
        scene = Scene(
            Camera(np.eye(4), 8, 8, screen_window=(-0.1, 0.1, -0.1, 0.1)),
            Mesh.empty(),
            Materials.single(),
            AreaLights(light, [[2.0, 2.0, 2.0]], [visible]),
            PointLights([[0, 0, -3]], [[5, 5, 5]]),
        )
        film = render(scene, exact("mis"))
        assert_finite_film(film)
        np.testing.assert_array_equal(film.mean(), expected)


def unlit_box(**lights) -> Scene:
    b = scenes.MeshBuilder()
    b.quad([-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0], 0)
    b.box([-1, -1, 0], [1, 1, 1], 0)
    camera = Camera(scenes.look_at([0, -8, 3], [0, 0, 0.5]), 8, 8)
    return Scene(camera, b.mesh(), Materials.single(), **lights)


ZERO_POWER = {
    "no-lights": {},
    "black-world": {"world_radiance": (0.0, 0.0, 0.0)},
    "zero-area-light": {"area_lights": AreaLights(np.zeros((1, 3, 3)) + [0, 0, 3], [[5, 5, 5]])},
    "zero-radiance": {
        "area_lights": AreaLights(np.array([[[0, 0, 3], [1, 0, 3], [0, 1, 3]]]), [[0, 0, 0]])
    },
    "zero-point": {"point_lights": PointLights([[0, 0, 3]], [[0, 0, 0]])},
    "zero-spot": {"point_lights": PointLights([[0, 0, 3]], [[0, 0, 0]], [[0, 0, -1]], [0.5])},
    "zero-sun": {"sun_lights": SunLights([[0, 0, 1]], [[0, 0, 0]], [0.1])},
    "all-zero": {
        "area_lights": AreaLights(np.array([[[0, 0, 3], [1, 0, 3], [0, 1, 3]]]), [[0, 0, 0]]),
        "point_lights": PointLights([[0, 0, 3]], [[0, 0, 0]]),
        "sun_lights": SunLights([[0, 0, 1]], [[0, 0, 0]]),
        "world_radiance": (0.0, 0.0, 0.0),
    },
}


@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
@pytest.mark.parametrize("case", list(ZERO_POWER))
def test_scenes_without_light_render_exactly_black(case: str, strategy: str) -> None:
    film = render(unlit_box(**ZERO_POWER[case]), exact(strategy))
    assert_finite_film(film)
    assert (film.mean() == 0).all() and film.stats["rejected_samples"] == 0
    assert film.stats["rays"]["shadow"] == 0  # nothing to sample: NEE is off
    assert film.alpha().max() == 1.0  # the geometry is still there


# ---- camera inside a closed object ------------------------------------------------------------


@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
def test_camera_inside_a_closed_box_sees_black(strategy: str) -> None:
    """Every kind of light outside a closed box: not one photon gets in."""
    b = scenes.MeshBuilder()
    b.box([-1, -1, -1], [1, 1, 1], 0)
    scene = Scene(
        Camera(scenes.look_at([0, 0, 0], [0.3, 1, 0.2]), 8, 8, screen_window=(-1, 1, -1, 1)),
        b.mesh(),
        Materials.single(),
        AreaLights(np.array([[[-1, -1, 3], [1, -1, 3], [0, 1, 3]]]), [[50, 50, 50]]),
        PointLights([[0, 0, 2]], [[10, 10, 10]]),
        SunLights([[0.2, 0.1, 1.0]], [[5, 5, 5]], [0.05]),
        world_radiance=(1.0, 1.0, 1.0),
    )
    film = render(scene, exact(strategy, samples=16, bounces=4))
    assert_finite_film(film)
    assert (film.alpha() == 1).all() and (film.mean() == 0).all()
    assert film.stats["rays"]["shadow"] > 0 or strategy == "bsdf"


# ---- mirrored geometry (the kernel side of negative object scale) -----------------------------


def mirror_pair(flip_winding: bool) -> tuple[Scene, Scene]:
    """A lit scene and its mirror image in x (winding reversed too when flip_winding, as the
    exporter does for negative-determinant transforms; kept when not, to show the kernel does
    not depend on winding for two-sided surfaces)."""
    b = scenes.MeshBuilder()
    b.quad([-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0], 0)
    b.box([0.3, -0.5, 0], [1.1, 0.3, 0.9], 0, rotate_z=0.5)  # off-centre: the image is asymmetric
    b.add([[-1.2, 0.5, 0.6], [-0.4, 0.7, 1.3], [-0.9, -0.4, 1.0]], [[0, 1, 2]], 1)  # emitter
    m = b.mesh()
    mats = Materials(
        np.full(2, MATERIAL_DIFFUSE), np.array([[0.7] * 3, [0.0] * 3]), np.array([[0] * 3, [8] * 3])
    )
    light = np.array([[[0.5, -1.0, 2.5], [0.5, 1.0, 2.5], [1.5, 0.0, 2.5]]])  # faces down

    def build(sign: float) -> Scene:
        s = np.array([sign, 1.0, 1.0])
        tris = m.triangles[:, ::-1] if (sign < 0 and flip_winding) else m.triangles
        lt = light * s
        lt = lt[:, ::-1] if sign < 0 else lt  # keep the area light facing down
        cam = scenes.look_at([0.0, -5.0, 3.0], [0.0, 0.0, 0.4])
        return Scene(
            Camera(cam, 16, 16, screen_window=(-0.5, 0.5, -0.5, 0.5)),
            Mesh(m.vertices * s, np.ascontiguousarray(tris), m.material_ids),
            mats,
            AreaLights(lt, [[20.0, 20.0, 20.0]]),
        )

    return build(1.0), build(-1.0)


@pytest.mark.parametrize("flip_winding", [True, False])
def test_mirrored_scene_renders_the_mirrored_image(flip_winding: bool) -> None:
    a, b = mirror_pair(flip_winding)
    st = RenderSettings(samples=128, max_bounces=3, strategy="mis", seed=34)
    fa, fb = render(a, st), render(b, st)
    ma, va = fa.mean(), fa.variance()
    mb, vb = fb.mean()[:, ::-1], fb.variance()[:, ::-1]
    z = np.abs(ma - mb) / np.sqrt(va + vb + 1e-300)
    assert (z <= 5).mean() >= 0.99, float(z.max())
    sigma_mean = np.sqrt((va + vb).sum(axis=(0, 1))) / ma[..., 0].size
    assert np.all(np.abs(ma.mean(axis=(0, 1)) - mb.mean(axis=(0, 1))) <= 5 * sigma_mean)
    assert ma.max() > 0.05  # the scene is lit


def test_area_light_winding_decides_its_side() -> None:
    """One-sided area lights emit from the side of (v1 - v0) x (v2 - v0): reversed, the same
    light faces away from the floor and lights nothing (engine/export orients Blender lights)."""
    down = np.array([[-0.5, -0.5, 1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.5, -0.5, 1.0]])
    view = View(res_x=4, res_y=4)
    lit = render(direct_scene([Emitter(down, np.ones(3))], view), exact("mis", 16, 0))
    dark = render(direct_scene([Emitter(down[::-1], np.ones(3))], view), exact("mis", 16, 0))
    assert lit.mean().min() > 0.05 * ALBEDO.min() and (dark.mean() == 0).all()


# ---- extreme resolution ----------------------------------------------------------------------


def test_one_pixel_furnace_is_exact() -> None:
    film = render(scenes.furnace(RHO, LE, resolution=1), exact(samples=64))
    assert film.mean().shape == (1, 1, 3)
    np.testing.assert_allclose(film.mean(), furnace_radiance(LE, RHO, 8), rtol=1e-12)


def test_one_pixel_cornell_box_is_finite() -> None:
    film = render(scenes.cornell_box(resolution=1), RenderSettings(samples=64, seed=35))
    assert_finite_film(film)
    assert film.mean().shape == (1, 1, 3) and film.mean().min() > 0


@pytest.mark.slow
def test_8k_with_one_sample() -> None:
    """7680 x 4320 (33 Mpx) with 1 sample: every pixel gets exactly one finite sample; the
    film's accumulators take 104 bytes a pixel (3.4 GB)."""
    scene = scenes.cornell_box(resolution=(7680, 4320))
    film = render(scene, RenderSettings(samples=1, max_bounces=1, seed=36, batch_size=1 << 18))
    assert film.mean().shape == (4320, 7680, 3)
    assert (film.count == 1).all()
    assert_finite_film(film)
    assert film.mean().mean() > 0
