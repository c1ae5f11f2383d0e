"""Texture node programs (kernel/texture_nodes.py): each operation against Blender's definition
computed by hand, and a textured plane rendered through the kernel."""

from __future__ import annotations

from statistics import NormalDist

import numpy as np
import pytest

from ember.kernel import texture_nodes as tn
from ember.kernel.scene import CLOSURE_DIFFUSE, MATERIAL_CLOSURES, Closures, Materials, Mesh


def run(ops, output=None, attributes=None, n=None, images=()):
    attributes = attributes or {}
    n = n or next(iter(attributes.values())).shape[1]
    program = {
        "ops": ops,
        "images": list(images),
        "output": len(ops) - 1 if output is None else output,
    }
    return tn.Evaluator(attributes.get, n).run(program)


def test_checker_alternates_by_cell_and_is_nudged_off_integers():
    p = np.array(
        [[0.5, 1.5, 0.5, 1.5, 1.0], [0.5, 0.5, 1.5, 1.5, 0.0], [0, 0, 0, 0, 0]], np.float32
    )
    ops = [("attribute", "p"), ("const", (1, 1, 1)), ("const", (0, 0, 0)), ("const", (1.0,)),
           ("checker", 0, 1, 2, 3)]  # fmt: skip
    out = run(ops, attributes={"p": p})[0]
    # Colour 1 where (x cell even == y cell even) equals (z cell odd): cells (1,0,0) and
    # (0,1,0) here; (0,0,0) and (1,1,0) are colour 2. In float32, as Cycles computes it, the
    # nudge (x + 1e-6) * 0.999999 puts x = 1.0 just below 1: cell 0, colour 2.
    np.testing.assert_array_equal(out, [0, 1, 1, 0, 0])


def test_checker_scale_and_negative_coordinates():
    p = np.array([[-0.25, -0.75], [0.1, 0.1], [0.1, 0.1]], np.float32)
    ops = [("attribute", "p"), ("const", (1, 1, 1)), ("const", (0, 0, 0)), ("const", (2.0,)),
           ("checker", 0, 1, 2, 3)]  # fmt: skip
    # x * 2 = -0.5 -> floor -1 -> |-1| % 2 = 1 (colour 1); -1.5 -> floor -2 -> 0. y, z in 0.
    np.testing.assert_array_equal(run(ops, attributes={"p": p})[0], [1, 0])


@pytest.mark.parametrize("kind", ["POINT", "TEXTURE", "VECTOR", "NORMAL"])
def test_mapping_matches_its_definition(kind):
    rng = np.random.default_rng(1)
    v = rng.normal(size=(3, 5)).astype(np.float32)
    loc, rot, scale = (0.3, -1.0, 2.0), (0.4, -0.7, 1.1), (2.0, 0.5, -3.0)
    ops = [("attribute", "v"), ("const", loc), ("const", rot), ("const", scale),
           ("mapping", kind, 0, 1, 2, 3)]  # fmt: skip
    got = run(ops, attributes={"v": v})
    cx, cy, cz = np.cos(rot)
    sx, sy, sz = np.sin(rot)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    r = rz @ ry @ rx
    t, s = np.array(loc)[:, None], np.array(scale)[:, None]
    want = {
        "POINT": r @ (v * s) + t,
        "TEXTURE": (r.T @ (v - t)) / s,
        "VECTOR": r @ (v * s),
        "NORMAL": (r @ (v / s)) / np.linalg.norm(r @ (v / s), axis=0),
    }[kind]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_math_and_mix_and_conversions():
    a = np.array([[0.2, -1.0, 3.0]], np.float32)
    b = np.array([[0.5, 0.0, 2.0]], np.float32)
    attrs = {"a": np.repeat(a, 3, 0), "b": np.repeat(b, 3, 0)}
    ops = [("attribute", "a"), ("attribute", "b"), ("average", 0), ("average", 1),
           ("math", "DIVIDE", 2, 3, 3, False)]  # fmt: skip
    np.testing.assert_allclose(run(ops, attributes=attrs)[0], [0.4, 0.0, 1.5], rtol=1e-6)
    ops[-1] = ("math", "POWER", 2, 3, 3, True)
    np.testing.assert_allclose(run(ops, attributes=attrs)[0], [0.2**0.5, 1.0, 1.0], rtol=1e-6)
    red, blue = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    mix = [("const", (0.25,)), ("const", red), ("const", blue), ("mix", "MIX", 0, 1, 2, False)]
    np.testing.assert_allclose(run(mix, n=1)[:, 0], [0.75, 0.0, 0.25])
    mult = mix[:3] + [("mix", "MULTIPLY", 0, 1, 2, False)]
    np.testing.assert_allclose(run(mult, n=1)[:, 0], [0.75, 0.0, 0.0])
    lum = [("const", (0.2, 0.4, 0.6)), ("luminance", 0), ("grey", 1)]
    want = 0.2126 * 0.2 + 0.7152 * 0.4 + 0.0722 * 0.6
    np.testing.assert_allclose(run(lum, n=2), np.full((3, 2), want), rtol=1e-6)


def test_colour_ramp_linear_and_constant():
    t = np.array([-1.0, 0.25, 0.5, 0.75, 2.0])
    pos, col = [0.25, 0.75], [(0, 0, 0), (1, 0.5, 0)]
    lin = tn.colour_ramp(t, pos, col, "LINEAR")
    np.testing.assert_allclose(lin[0], [0, 0, 0.5, 1, 1])
    const = tn.colour_ramp(t, pos, col, "CONSTANT")
    np.testing.assert_allclose(const[1], [0, 0, 0, 0.5, 0.5])


def test_image_texture_reads_at_uv_and_decodes_srgb():
    image = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [[0.5, 0.5, 0.5], [0.25, 0.25, 0.25]]],
                     np.float32)  # fmt: skip
    uv = np.array([[0.25, 0.75, 0.25], [0.25, 0.25, 0.75], [0, 0, 0]], np.float32)
    tex = {"image": image, "interpolation": "closest", "extension": "repeat", "encoding": "srgb"}
    out = run([("attribute", "uv"), ("image", 0, 0)], attributes={"uv": uv}, images=[tex])
    srgb = lambda x: ((x + 0.055) / 1.055) ** 2.4  # noqa: E731 (0.04045 < every x > 0 here)
    np.testing.assert_allclose(out[0], [0.0, 1.0, srgb(0.5)], rtol=1e-5)


def test_scene_textures_interpolate_corner_attributes():
    uv = np.array([[[0, 0], [1, 0], [0, 1]]], np.float32)  # one triangle
    program = {"ops": [("attribute", "uv:UVMap")], "images": [], "output": 0}
    textures = tn.SceneTextures((program,), {"uv:UVMap": uv})
    b1, b2 = np.array([0.25, 0.5], np.float32), np.array([0.5, 0.25], np.float32)
    out = textures.colours(np.array([0, -1]), np.array([0, 0]), b1, b2)
    np.testing.assert_allclose(out[:, 0], [0.25, 0.5, 0.0])
    np.testing.assert_allclose(out[:, 1], [1.0, 1.0, 1.0])  # untextured entries are white


def checker_plane_scene():
    from ember.kernel import Camera, Scene

    size = 50.0
    v = np.array([[-size, -size, 0], [size, -size, 0], [size, size, 0], [-size, size, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    obj = v[tris].astype(np.float32)  # object coordinates = world here
    mesh = Mesh(v, tris, np.zeros(2, np.int32), attributes={"object": obj})
    checker = {"ops": [("attribute", "object"), ("const", (0.8, 0.8, 0.8)),
                       ("const", (0.1, 0.1, 0.1)), ("const", (1.0,)), ("checker", 0, 1, 2, 3)],
               "images": [], "output": 4}  # fmt: skip
    closures = Closures.from_rows(
        [{"material": 0, "kind": CLOSURE_DIFFUSE, "weight": (1.0, 1.0, 1.0), "texture": 0}]
    )
    mats = Materials(np.array([MATERIAL_CLOSURES]), np.ones((1, 3)), np.zeros((1, 3)),
                     closures=closures, textures=(checker,))  # fmt: skip
    world = np.eye(4)
    world[:3, 3] = (0.5, 0.5, 4.0)  # looking straight down (Blender cameras look along -Z)
    half = float(np.tan(np.radians(15.0)))
    cam = Camera(world, 16, 16, screen_window=(-half, half, -half, half))
    return Scene(mesh=mesh, materials=mats, camera=cam, world_radiance=np.ones(3))


def test_a_checker_textured_plane_under_a_white_sky_reflects_its_albedo():
    """An infinite-looking plane under a uniform white world reflects albedo x 1 at every
    point: the image is the checker of the two colours, within noise."""
    from ember.kernel import RenderSettings, render

    scene = checker_plane_scene()
    half = float(np.tan(np.radians(15.0)))
    film = render(scene, RenderSettings(samples=64, seed=3, pixel_filter="box", filter_width=1.0))
    img = film.mean()[..., 0]
    centres = (np.arange(16) + 0.5) / 16 * 2 - 1
    x = 0.5 + centres * 4.0 * half
    y = 0.5 - centres * 4.0 * half  # row 0 is the top of the image
    odd_x, odd_y = np.floor(x)[None, :] % 2, np.floor(y)[:, None] % 2
    want = np.where(odd_x != odd_y, 0.8, 0.1)  # z = 0: colour 1 where the parities differ
    border = (np.abs(x - np.round(x))[None, :] < 0.1) | (np.abs(y - np.round(y))[:, None] < 0.1)
    assert (np.abs(img - want) < 0.1)[~border].all(), img


def test_textured_scenes_survive_the_wire_and_worker_processes():
    from ember.kernel import RenderSettings, render
    from ember.kernel.workers import scene_from_wire, scene_to_wire

    scene = checker_plane_scene()
    back = scene_from_wire(scene_to_wire(scene))
    assert back.materials.textures == scene.materials.textures
    np.testing.assert_array_equal(back.mesh.attributes["object"], scene.mesh.attributes["object"])
    settings = RenderSettings(samples=8, seed=1, threads=2)
    threads = render(scene, settings)
    processes = render(scene, RenderSettings(samples=8, seed=1, threads=2, workers="processes"))
    np.testing.assert_array_equal(threads.mean(), processes.mean())


def textured_emitter_scene(size: int = 16):
    """A diffuse floor under a checker-textured emissive ceiling (bright and dim squares), seen
    from below the ceiling: each floor point's light depends on where the texture is bright."""
    from ember.kernel import Camera, Scene

    floor = [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]
    ceiling = [[-1, -1, 1.0], [1, -1, 1.0], [1, 1, 1.0], [-1, 1, 1.0]]
    v = np.array(floor + ceiling, float)
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]], np.int32)
    mats_ids = np.array([0, 0, 1, 1], np.int32)
    mesh = Mesh(v, tris, mats_ids, attributes={"object": v[tris].astype(np.float32)})
    checker = {"ops": [("attribute", "object"), ("const", (4.0, 3.0, 2.0)),
                       ("const", (0.2, 0.2, 0.3)), ("const", (1.5,)), ("checker", 0, 1, 2, 3)],
               "images": [], "output": 4}  # fmt: skip
    mats = Materials(
        np.array([0, 0]), np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]]),
        np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]), textures=(checker,),
        emission_texture=np.array([-1, 0]),
    )  # fmt: skip
    world = np.eye(4)
    world[:3, 3] = (0.0, 0.0, 0.9)
    cam = Camera(world, size, size, screen_window=(-1.5, 1.5, -1.5, 1.5))
    return Scene(mesh=mesh, materials=mats, camera=cam)


def test_a_textured_emitter_agrees_under_every_strategy():
    """NEE evaluates the texture at the point it samples, BSDF sampling where its ray lands:
    per-pixel z-tests between the three strategies (Sidak over all pixel-channels)."""
    from ember.kernel import RenderSettings, render

    scene = textured_emitter_scene()
    films = {s: render(scene, RenderSettings(samples=1024, strategy=s, seed=5, max_bounces=1))
             for s in ("bsdf", "nee", "mis")}  # fmt: skip
    zc = NormalDist().inv_cdf(1 - (1 - (1 - 0.01) ** (1 / (16 * 16 * 3))) / 2)  # Sidak
    for a, b in (("bsdf", "nee"), ("bsdf", "mis"), ("nee", "mis")):
        fa, fb = films[a], films[b]
        z = np.abs(fa.mean() - fb.mean()) / np.sqrt(fa.variance() + fb.variance() + 1e-30)
        assert (z < zc).mean() >= 0.99, (a, b, float((z < zc).mean()))
    # The texture shows: the floor is not uniformly lit by a uniform emitter.
    lum = films["mis"].mean().mean(axis=2)
    assert lum.max() > 2 * lum.min()


def test_an_emitters_selection_weight_is_its_mean_texture():
    from ember.kernel import RenderSettings
    from ember.kernel.prepare import PreparedScene

    ps = PreparedScene(textured_emitter_scene(), RenderSettings())
    tri = ps.lights.triangles
    mean = tri.power / (np.pi * tri.area * 2.0)  # two-sided mesh emitters, unit emission
    assert np.all(mean > 3 * 0.2) and np.all(mean < 3 * 4.0)  # between the two colours' sums


def test_noise_is_continuous_and_normalised():
    from ember.kernel import noise

    rng = np.random.default_rng(2)
    p = rng.uniform(-50, 50, (3, 2000)).astype(np.float32)
    s = noise.snoise_3d(p)
    assert np.abs(s).max() <= 1.0 and s.std() > 0.1
    # Continuous: a tiny step changes it by at most its gradient bound times the step.
    step = noise.snoise_3d(p + np.float32(1e-3)) - s
    assert np.abs(step).max() < 0.02
    value, colour = noise.noise_texture(p, 2.0, 0.5, 2.0, 0.0, True, True)
    assert 0 <= value.min() and value.max() <= 1 and colour.shape == (3, 2000)
    np.testing.assert_array_equal(colour[0], value)
    # Lattice points are zeros of gradient noise.
    lattice = np.floor(p)
    np.testing.assert_allclose(noise.perlin_3d(lattice), 0.0, atol=1e-6)


def test_voronoi_finds_the_nearest_feature_point():
    from ember.kernel import noise

    rng = np.random.default_rng(4)
    p = rng.uniform(-5, 5, (3, 500)).astype(np.float32)
    distance, colour, position = noise.voronoi_f1(p, 1.0)
    np.testing.assert_allclose(np.linalg.norm(position - p, axis=0), distance, atol=1e-5)
    # Brute force over the 5^3 cells around each point finds nothing nearer.
    cells = np.floor(p).astype(np.int32)
    best = np.full(500, np.inf)
    for o in np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3), -1).reshape(-1, 3):
        c = cells + o[:, None]
        point = c + noise.hash_int3_to_float3(c)
        best = np.minimum(best, np.linalg.norm(point - p, axis=0))
    np.testing.assert_allclose(distance, best, atol=1e-5)
    assert ((0 <= colour) & (colour <= 1)).all()
