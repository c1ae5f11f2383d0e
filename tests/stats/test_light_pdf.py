"""Sample/pdf consistency of light sampling (issue 2, criterion 3; pbrt-v4's light-sampler
`PdfMethod` test).

MIS is unbiased only if the pdf NEE reports when it samples a light point equals the pdf the BSDF
strategy looks up when its ray hits that same point. With the same stored area, normal and pmf,
the two must agree to a few float32 ulp (the kernel shades in float32); through Embree (float32
hit distance, spawned origin) to float32 precision. Also: every soft-sun sample lies inside its
cone with the pdf the escaped-ray lookup returns, the world pdf matches the integrator's lookup,
and sliver emitters keep areas computed in float64.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import (
    MATERIAL_DIFFUSE,
    AreaLights,
    Camera,
    Materials,
    Mesh,
    PointLights,
    RenderSettings,
    Scene,
    SunLights,
    scenes,
)
from ember.kernel.geometry import spawn
from ember.kernel.lights import (
    KIND_POINT,
    KIND_RECTANGLE,
    KIND_SUN,
    KIND_TRIANGLE,
    KIND_WORLD,
    TriangleEmitters,
)
from ember.kernel.prepare import PreparedScene
from ember.kernel.rectangles import RectangleEmitters
from ember.kernel.vec import dot, gather

N = 200_000
ULP_RTOL = 8 * np.finfo(np.float32).eps  # "about one ulp": a few roundings of the same formula
SLIVER_HEIGHT = 1e-6  # a 1 m x 1 um triangle: aspect ratio 1e6


def light_scene(offset: float = 0.0) -> Scene:
    """A receiver under mesh emitters (two-sided: a quad, a tilted triangle, a sliver) and
    one-sided area lights, plus a point light, a soft sun and a dim world, so that every kind of
    light shares the alias table."""
    b = scenes.MeshBuilder()
    b.quad([-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0], 0)
    b.quad([-1.5, -1.5, 1.5], [-1.5, -0.5, 1.5], [-0.5, -0.5, 1.5], [-0.5, -1.5, 1.5], 1)
    b.add([[0.5, -1.5, 1.0], [1.5, -1.2, 1.6], [0.8, -0.4, 1.9]], [[0, 1, 2]], 1)
    b.add([[-1.0, 1.0, 1.2], [0.0, 1.0, 1.2], [-0.5, 1.0 + SLIVER_HEIGHT, 1.2]], [[0, 1, 2]], 2)
    m = b.mesh()
    o = np.array([offset, -0.5 * offset, 0.25 * offset])
    mesh = Mesh(m.vertices + o, m.triangles, m.material_ids)
    materials = Materials(
        kind=np.full(3, MATERIAL_DIFFUSE),
        albedo=np.array([[0.5] * 3, [0.0] * 3, [0.2] * 3]),
        emission=np.array([[0.0] * 3, [3.0, 2.0, 1.0], [1e5, 1e5, 1e5]]),
    )
    area = AreaLights(
        np.array(
            [
                [[0.5, 0.5, 2.0], [0.5, 1.5, 2.0], [1.5, 0.5, 2.0]],  # faces down
                [[1.8, 0.0, 0.5], [1.8, 1.0, 0.5], [1.8, 0.5, 1.5]],  # faces -x
            ]
        )
        + o,
        np.array([[5.0, 5.0, 5.0], [1.0, 4.0, 2.0]]),
    )
    points = PointLights(np.array([[0.0, 0.0, 1.0]]) + o, np.array([[2.0, 2.0, 2.0]]))
    suns = SunLights(
        np.array([[0.3, 0.2, 1.0], [-0.5, 0.1, 0.8]]),
        np.array([[0.3, 0.3, 0.3], [0.1, 0.1, 0.1]]),
        np.array([0.5 * np.radians(0.533), 0.3]),
    )
    cam = Camera(scenes.look_at(o + [0, -5, 3], o), 8, 8)
    return Scene(cam, mesh, materials, area, points, suns, world_radiance=(0.1, 0.1, 0.1))


@pytest.fixture(
    scope="module",
    params=[(0.0, "solid_angle"), (1e5, "solid_angle"), (0.0, "area"), (1e5, "area")],
    ids=lambda p: f"{p[0]:g}-{p[1]}",
)
def prepared(request) -> PreparedScene:
    offset, mode = request.param
    ps = PreparedScene(light_scene(offset), RenderSettings(strategy="mis", light_sampling=mode))
    yield ps
    ps.close()


def receiver_points(ps: PreparedScene, n: int, seed: int) -> np.ndarray:
    """(3, n) kernel-frame points on the receiver (triangles 0 and 1 of the mesh)."""
    rng = np.random.default_rng(seed)
    prim = rng.integers(0, 2, n)
    u = rng.random((2, n)).astype(np.float32)
    fold = u.sum(axis=0) > 1
    u[:, fold] = 1 - u[:, fold]
    t = ps.tris
    return gather(t.p0, prim) + u[0] * gather(t.e1, prim) + u[1] * gather(t.e2, prim)


def draw(ps: PreparedScene, seed: int):
    rng = np.random.default_rng(seed)
    p = receiver_points(ps, N, seed)
    u_pick, u = rng.random(N), rng.random((2, N)).astype(np.float32)
    ls = ps.lights.sample(p, u, u_pick)
    entry = ps.lights.table.sample(u_pick)  # the entry `sample` picked with the same uniform
    return p, ls, entry


def test_triangle_sample_pdf_equals_lookup_pdf(prepared: PreparedScene) -> None:
    """Same point, same stored numbers: the emission lookup's pdf(entry, p, |q - p|, cos_l)
    equals the sampled pdf."""
    lights = prepared.lights
    p, ls, entry = draw(prepared, 1)
    is_tri = (lights.kind[entry] == KIND_TRIANGLE) & ls.valid
    assert is_tri.mean() > 0.1
    idx = lights.local[entry[is_tri]]
    # The integrator's cosine (dot with the stored normal, the same rounding as the sampler's).
    ng = gather(lights.triangles.table[TriangleEmitters.NG], idx)
    cos_l = -dot(ls.wi[:, is_tri], ng)
    lookup = lights.triangles.pdf(idx, p[:, is_tri], ls.dist[is_tri], cos_l)
    np.testing.assert_allclose(lookup, ls.pdf[is_tri], rtol=ULP_RTOL, atol=0)
    # Every emitter, the sliver included, was sampled.
    assert np.unique(idx).size == lights.triangles.size


def test_lanes_kept_to_area_sampling_have_the_area_pdf_in_sample_and_lookup(
    prepared: PreparedScene,
) -> None:
    """Deep vertices (lights.SOLID_ANGLE_MAX_BOUNCE) sample triangles by area: with half the
    lanes not solid_angle_ok, sample and lookup still agree lane by lane, those lanes' pdf is
    the area pdf pmf d^2 / (|cos_l| A), and the other lanes' samples are unchanged."""
    lights = prepared.lights
    rng = np.random.default_rng(5)
    p = receiver_points(prepared, N, 5)
    u_pick, u = rng.random(N), rng.random((2, N)).astype(np.float32)
    ok = rng.random(N) < 0.5
    ls = lights.sample(p, u, u_pick, ok)
    free = lights.sample(p, u, u_pick)
    entry = lights.table.sample(u_pick)
    is_tri = (lights.kind[entry] == KIND_TRIANGLE) & ls.valid
    idx = lights.local[entry[is_tri]]
    tri = lights.triangles
    cos_l = -dot(ls.wi[:, is_tri], gather(tri.table[TriangleEmitters.NG], idx))
    lookup = tri.pdf(idx, p[:, is_tri], ls.dist[is_tri], cos_l, ok[is_tri])
    np.testing.assert_allclose(lookup, ls.pdf[is_tri], rtol=ULP_RTOL, atol=0)
    area = tri.pmf32[idx] * ls.dist[is_tri] ** 2 / (np.abs(cos_l) * tri.area[idx])
    kept = ~ok[is_tri]
    np.testing.assert_allclose(ls.pdf[is_tri][kept], area[kept], rtol=1e-5)
    mine = ok & free.valid
    np.testing.assert_array_equal(ls.wi[:, mine], free.wi[:, mine])
    if prepared.settings.light_sampling == "solid_angle":  # the case is exercised
        by_angle = np.abs(free.pdf[is_tri] / area - 1) > 1e-3
        assert (by_angle & kept).sum() > 100 and (by_angle & ~kept).sum() > 100


def test_rectangle_sample_pdf_equals_lookup_pdf(prepared: PreparedScene) -> None:
    """The scene's emitting quad is sampled as a rectangle: the lookup's pdf equals the sampled
    one, and every sampled point lies on the rectangle."""
    lights = prepared.lights
    p, ls, entry = draw(prepared, 3)
    is_rect = (lights.kind[entry] == KIND_RECTANGLE) & ls.valid
    assert lights.rectangles.size == 1 and is_rect.mean() > 0.02
    idx = lights.local[entry[is_rect]]
    rect = lights.rectangles
    g = gather(rect.table, idx)
    cos_l = -dot(ls.wi[:, is_rect], g[RectangleEmitters.Z])
    lookup = rect.pdf(idx, p[:, is_rect], ls.dist[is_rect], cos_l)
    np.testing.assert_allclose(lookup, ls.pdf[is_rect], rtol=ULP_RTOL, atol=0)
    q = p[:, is_rect] + ls.wi[:, is_rect] * ls.dist[is_rect] - g[RectangleEmitters.CORNER]
    for axis, length in ((RectangleEmitters.X, RectangleEmitters.LEN_X),
                         (RectangleEmitters.Y, RectangleEmitters.LEN_Y)):  # fmt: skip
        s = dot(q, g[axis]) / g[length]
        assert (s > -1e-4).all() and (s < 1 + 1e-4).all()
    assert np.abs(dot(q, g[RectangleEmitters.Z])).max() < 1e-4


def test_surface_pdf_through_the_integrator_path(prepared: PreparedScene) -> None:
    """The integrator's lookup: a BSDF ray along wi from the spawned origin finds the sampled
    emitter, triangle or rectangle (main BVH for mesh emitters, light BVH for area lights), and
    evaluates its pdf at Embree's float32 hit distance and the hit triangle's stored normal.
    Agreement is then limited by float32 t and the origin offset (both ~1e-7 relative), not by
    any mismatch of areas, normals, pmfs or emitter ids."""
    ps, lights = prepared, prepared.lights
    p, ls, entry = draw(prepared, 2)
    kind = lights.kind[entry]
    is_tri = ((kind == KIND_TRIANGLE) | (kind == KIND_RECTANGLE)) & ls.valid & (ls.wi[2] > 0)
    # Surface entries number the triangles, then the rectangles.
    surface_entry = lights.local[entry] + np.where(kind == KIND_RECTANGLE, lights.triangles.size, 0)
    p, wi, pdf, want = p[:, is_tri], ls.wi[:, is_tri], ls.pdf[is_tri], surface_entry[is_tri]
    assert np.unique(want).size == lights.triangles.size + lights.rectangles.size
    n = p.shape[1]
    ng = np.tile(np.float32([[0], [0], [1]]), (1, n))
    o = spawn(p, ng, np.full(n, ps.tris.offset[0]), wi)
    prim, t, _, _ = ps.accel.intersect(o, wi, np.full(n, 1e30))
    lprim, lt, _, _ = ps.light_accel.intersect(p, wi, np.where(prim >= 0, t, 1e30))
    on_light = lprim >= 0
    got = np.where(on_light, ps.entry_of_light_prim[np.maximum(lprim, 0)], -1)
    mesh_hit = ~on_light & (prim >= 0)
    got[mesh_hit] = ps.entry_of_prim[prim[mesh_hit]]
    same = got == want
    # Only occlusion by another emitter may change the hit (the scene is built so it is rare),
    # except on the 1 um sliver, which Embree's float32 ray test misses most of the time.
    sliver = want == int(np.argmin(lights.triangles.area))
    assert same[~sliver].mean() > 0.995, same[~sliver].mean()
    hit_ng = np.where(
        on_light,
        gather(ps.light_tris.ng, np.maximum(lprim, 0)),
        gather(ps.tris.ng, np.maximum(prim, 0)),
    )
    dist = np.where(on_light, lt, t)[same]
    cos = -dot(hit_ng, wi)[same]
    # The integrator passes the vertex the ray left from (unoffset), as the sampler saw it.
    lookup = lights.surface_pdf(got[same], p[:, same], dist, cos)
    rel = np.abs(lookup / pdf[same] - 1)
    # A mesh emitter's ray starts `offset` off the surface along ng, so it meets the emitter's
    # plane offset (ng . n_l) / cos_l before q: pdf ~ t^2 shifts by 2 offset / (t |cos_l|).
    # Float32 t and q add a few 1e-7. This only perturbs MIS weights (a relative bias ~1e-6).
    offset = float(ps.tris.offset[0])
    bound = 2.0 * offset / (dist * np.abs(cos)) * (1 + 1e-3) + 2e-6
    assert (rel <= bound).all(), (rel / bound).max()
    assert np.median(rel) < 1e-5


def test_sliver_emitter_area_in_float64(prepared: PreparedScene) -> None:
    """A 1 m x 1 um emitter keeps its area to ~1e-9 (a float32 cross product would lose ~0.3%);
    the float32 copy pdfs read is that area rounded once."""
    tri = prepared.lights.triangles
    k = int(np.argmin(tri.area))
    sliver = 0.5 * SLIVER_HEIGHT * prepared.frame.scale**2
    assert tri.area[k] == pytest.approx(sliver, rel=1e-9)
    assert tri.table[TriangleEmitters.AREA, k] == pytest.approx(sliver, rel=1e-7)


def test_soft_sun_samples_match_sun_pdf(prepared: PreparedScene) -> None:
    lights = prepared.lights
    _, ls, entry = draw(prepared, 3)
    for s in range(lights.suns.size):
        sel = (lights.kind[entry] == KIND_SUN) & (lights.local[entry] == s)
        assert sel.sum() > 100
        inside, looked_up = lights.suns.escaped(s, ls.wi[:, sel])
        assert inside.all()  # every sample lies inside its own cone
        np.testing.assert_allclose(looked_up, ls.pdf[sel], rtol=ULP_RTOL, atol=0)
        assert not ls.is_delta[sel].any()


def test_world_and_point_pdfs(prepared: PreparedScene) -> None:
    lights = prepared.lights
    _, ls, entry = draw(prepared, 4)
    world = lights.kind[entry] == KIND_WORLD
    assert world.any()
    # integrator.add_escaped looks the world pdf up as WorldEmitter.pdf().
    np.testing.assert_allclose(ls.pdf[world], lights.world.pdf(), rtol=ULP_RTOL)
    point = lights.kind[entry] == KIND_POINT
    assert point.any() and ls.is_delta[point].all()
    np.testing.assert_allclose(ls.pdf[point], lights.pmf[entry[point]], rtol=ULP_RTOL)


def test_light_pmf_is_normalised(prepared: PreparedScene) -> None:
    pmf = prepared.lights.pmf
    assert (pmf > 0).all()
    assert pmf.sum() == pytest.approx(1.0, abs=1e-14)
