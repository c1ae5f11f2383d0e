"""Ray spawning never re-hits its own surface, and thin walls do not leak (issue 2, criterion 6).

embreex has no tnear: a ray starting on a surface hits it at t = 0 unless its origin is moved off (a
fixed 1e-4 offset self-intersected 50% of the time at 1e4 m). geometry.spawn offsets along the
geometric normal by a bound on the float32 rounding of the triangle (SPAWN_RELATIVE_OFFSET x its
largest coordinate); hit points are float32 from barycentrics, as the integrator computes them;
PreparedScene re-centres and scales the scene in float64 first. Oracles: a ray leaving a triangle
can never hit that triangle, nor any triangle of the same plane, nor (leaving outwards) any facet of
a convex closed mesh; and a closed slab between the lights and a floor lets exactly zero light
through."""

from __future__ import annotations

import numpy as np
import pytest
from shared_scenes import SLAB_HALF, slab_scene

from ember.kernel import (
    AreaLights,
    Camera,
    Materials,
    Mesh,
    RenderSettings,
    Scene,
    render,
    scenes,
)
from ember.kernel.accel import Accel
from ember.kernel.geometry import Triangles, spawn
from ember.kernel.prepare import PreparedScene
from ember.kernel.vec import dot, gather

RAYS = 20_000  # the criterion asks for 1000; Embree makes 20x that cheap


def build_mesh(offset: np.ndarray) -> tuple[Mesh, np.ndarray]:
    """A ground quad (two coplanar triangles), a closed unit icosphere, a rotated box and two
    slivers, none touching; returns the mesh and the mask of the convex sphere's triangles."""
    b = scenes.MeshBuilder()
    b.quad([-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0], 0)
    v, t = scenes.icosphere(2)
    b.add(v + [0.0, 0.0, 1.5], t, 0)
    b.box([1.5, -2.5, 0.2], [2.5, -1.5, 1.0], 0, rotate_z=0.4)
    b.add([[-2.0, 2.0, 0.5], [-1.0, 2.0, 0.5], [-1.5, 2.0, 0.5 + 1e-5]], [[0, 1, 2]], 0)
    b.add([[-2.5, -2.0, 1.0], [-2.5 + 1e-4, -1.0, 1.0], [-2.5, -2.0, 2.0]], [[0, 1, 2]], 0)
    m = b.mesh()
    sphere = np.zeros(m.triangles.shape[0], bool)
    sphere[2 : 2 + t.shape[0]] = True
    return Mesh(m.vertices + offset, m.triangles, m.material_ids), sphere


def random_rays(tris: Triangles, seed: int):
    """Origins on random triangles (a quarter near edges and corners), computed in float32 from
    barycentrics as the integrator does; directions uniform on the sphere (both sides), a quarter
    of them grazing the surface at 1e-6..1e-2 rad. Points and directions are (3, N)."""
    rng = np.random.default_rng(seed)
    n = RAYS
    prim = rng.integers(0, tris.size, n)
    u = rng.random((n, 2))
    near_edge = rng.random(n) < 0.25
    u[near_edge] = np.clip(rng.choice([0.0, 1.0], (near_edge.sum(), 2)), 1e-7, 1 - 1e-7)
    u[near_edge] += rng.uniform(-1e-7, 1e-7, (near_edge.sum(), 2))
    fold = u.sum(axis=1) > 1
    u[fold] = 1 - u[fold]
    u = np.clip(u, 0.0, 1.0).astype(np.float32)
    p = tris.point(prim, u[:, 0], u[:, 1])
    ng = gather(tris.ng, prim).T.astype(np.float64)
    w = rng.normal(size=(n, 3))
    grazing = rng.random(n) < 0.25
    tangent = w[grazing] - (w[grazing] * ng[grazing]).sum(axis=1)[:, None] * ng[grazing]
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    angle = 10.0 ** rng.uniform(-6, -2, grazing.sum()) * rng.choice([-1.0, 1.0], grazing.sum())
    w[grazing] = np.cos(angle)[:, None] * tangent + np.sin(angle)[:, None] * ng[grazing]
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    return prim, p, w.T.astype(np.float32)


def same_plane(tris: Triangles, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) bool: triangles a and b lie in one plane (parallel normals, coincident offsets)."""
    na, nb = gather(tris.ng, a).astype(np.float64), gather(tris.ng, b).astype(np.float64)
    parallel = np.abs(dot(na, nb)) > 1 - 1e-6
    pa, pb = gather(tris.p0, a).astype(np.float64), gather(tris.p0, b).astype(np.float64)
    gap = np.abs(dot(na, pb - pa))
    return parallel & (gap < 1e-6 * (1 + np.abs(pa).max(axis=0)))


def assert_no_self_hits(tris: Triangles, accel: Accel, sphere: np.ndarray, seed: int) -> dict:
    prim, p, w = random_rays(tris, seed)
    ng = gather(tris.ng, prim)
    o = spawn(p, ng, tris.offset.take(prim), w)
    hit, t, _, _ = accel.intersect(o, w, np.full(prim.size, np.inf))
    got = hit >= 0
    own = got & (hit == prim)
    coplanar = got & same_plane(tris, prim, np.maximum(hit, 0))
    outward = sphere[prim] & (dot(w, ng) > 0)
    sphere_again = outward & got & sphere[np.maximum(hit, 0)]
    stats = {
        "own": int(own.sum()),
        "coplanar": int(coplanar.sum()),
        "sphere_again": int(sphere_again.sum()),
        "hit_fraction": float(got.mean()),
    }
    assert stats["own"] == stats["coplanar"] == stats["sphere_again"] == 0, stats
    assert 0.2 < stats["hit_fraction"] < 0.95, stats  # the rays do meet geometry
    return stats


@pytest.mark.parametrize("offset", [0.0, 1e4, 1e5, 1e6])
def test_raw_float32_geometry_far_from_origin(offset: float) -> None:
    """No re-centring: float32 corners at `offset` m (ulp 7.8 mm at 1e5 m) and the spawn offset
    computed from those real coordinates."""
    mesh, sphere = build_mesh(np.array([offset, -0.6 * offset, 0.3 * offset]))
    corners = mesh.vertices[mesh.triangles]
    tris = Triangles.from_corners(corners)
    assert_no_self_hits(tris, Accel(corners), sphere, seed=1)


def test_zero_offset_does_self_intersect() -> None:
    """The same rays without the offset re-hit their own triangle often at 1e5 m: the test above
    has the power to see the failure it guards against."""
    mesh, _ = build_mesh(np.array([1e5, -0.6e5, 0.3e5]))
    corners = mesh.vertices[mesh.triangles]
    tris = Triangles.from_corners(corners)
    prim, p, w = random_rays(tris, seed=1)
    hit, _, _, _ = Accel(corners).intersect(p, w, np.full(prim.size, np.inf))
    assert (hit == prim).mean() > 0.1


@pytest.mark.parametrize("offset", [0.0, 1e5, 1e6])
def test_prepared_scene_far_from_origin(offset: float) -> None:
    """The integrator's path: PreparedScene re-centres, then spawns with its own offsets."""
    mesh, sphere = build_mesh(np.array([offset, 0.8 * offset, -0.2 * offset]))
    scene = Scene(
        Camera(np.eye(4), 4, 4),
        mesh,
        Materials.single(),
        area_lights=AreaLights(),
    )
    ps = PreparedScene(scene, RenderSettings())
    assert_no_self_hits(ps.tris, ps.accel, sphere, seed=2)


# ---- thin-slab leak --------------------------------------------------------------------------

TRANSLATIONS = {
    "origin": np.zeros(3),
    "1e4m": np.array([1e4, 2e3, -3e3]),
    "1e5m": np.array([-1e5, 1e5, 5e4]),
    "1e6m": np.array([1e6, -1e6, 1e6]),
}


@pytest.mark.parametrize("relative_thickness", [1e-3, 1e-5])
@pytest.mark.parametrize("translation", list(TRANSLATIONS))
@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
def test_thin_slab_does_not_leak(strategy: str, translation: str, relative_thickness: float):
    thickness = relative_thickness * 2 * SLAB_HALF
    scene = slab_scene(thickness, TRANSLATIONS[translation])
    settings = RenderSettings(samples=64, max_bounces=4, strategy=strategy, seed=9)
    film = render(scene, settings)
    assert film.stats["rejected_samples"] == 0
    assert (film.alpha() == 1).all()  # every camera ray found the floor
    assert film.stats["rays"]["shadow"] > 0  # delta lights are sampled by every strategy
    assert (film.mean() == 0).all(), float(film.mean().max())


@pytest.mark.parametrize("strategy", ["bsdf", "nee", "mis"])
def test_floor_is_lit_without_the_slab(strategy: str) -> None:
    """Control: without the slab the same floor is lit in every pixel."""
    film = render(
        slab_scene(0.0, np.zeros(3), with_slab=False),
        RenderSettings(samples=64, max_bounces=4, strategy=strategy, seed=9),
    )
    assert (film.mean() > 0).mean() > 0.99
