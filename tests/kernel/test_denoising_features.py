"""Denoising features (kernel/denoising.py): the albedo and camera-space normal of each path's
first non-specular hit, averaged over samples, kept only when the film layout asks for them.

Oracles: on the Cornell box every camera ray through the middle of the back wall hits it, so
that pixel's albedo is the wall's exactly and its normal faces the camera, (0, 0, -1) in
Cycles' camera space; a wall seen through an ideal mirror of reflectance m has the features of
the wall with albedo m * albedo (Cycles multiplies the feature throughput by the specular
albedo), and the normal of the wall, not of the mirror.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ember.kernel import FilmLayout, RenderSettings, render, scenes
from ember.kernel.integrator import trace_batch
from ember.kernel.prepare import PreparedScene
from ember.kernel.scene import MATERIAL_MIRROR, Materials, Mesh
from ember.kernel.scenes import WHITE

FEATURES = FilmLayout(cost=False, denoising=True)
SETTINGS = RenderSettings(samples=8, threads=1)


def test_features_are_off_unless_asked_for() -> None:
    scene = scenes.cornell_box("large", 16)
    film = render(scene, SETTINGS, layout=FilmLayout(cost=False))
    assert film.albedo_sum is None and "albedo_sum" not in film.accumulators()
    extra = FilmLayout(denoising=True).bytes_per_pixel(8, 8) - FilmLayout().bytes_per_pixel(8, 8)
    assert extra == 48  # two sums of 3 float64
    res = trace_batch(PreparedScene(scene, SETTINGS), np.arange(4), np.zeros(4, np.int64))
    assert res.albedo is None and res.feature_normal is None


def test_features_do_not_change_the_image() -> None:
    scene = scenes.cornell_box("large", 24)
    plain = render(scene, SETTINGS, layout=FilmLayout(cost=False))
    guided = render(scene, SETTINGS, layout=FEATURES)
    np.testing.assert_array_equal(plain.sum, guided.sum)


def test_back_wall_albedo_and_normal() -> None:
    film = render(scenes.cornell_box("large", 32), SETTINGS, layout=FEATURES)
    np.testing.assert_allclose(film.denoising_albedo()[10, 16], WHITE, rtol=1e-12)
    np.testing.assert_allclose(film.denoising_normal()[10, 16], (0, 0, -1), atol=1e-6)
    # The ceiling light is a pure emitter (black, no BSDF lobe): 0, as in Cycles.
    assert not film.denoising_albedo()[4, 16].any() and not film.denoising_normal()[4, 16].any()


def with_mirror_back_wall(scene, reflectance: float):
    """The Cornell box with its back wall (the second quad: triangles 2 and 3) an ideal mirror."""
    m = scene.materials
    materials = Materials(
        kind=np.append(m.kind, MATERIAL_MIRROR),
        albedo=np.vstack([m.albedo, np.full(3, reflectance)]),
        emission=np.vstack([m.emission, np.zeros(3)]),
        names=(*m.names, "mirror"),
    )
    ids = m.kind.size
    material_ids = scene.mesh.material_ids.copy()
    material_ids[2:4] = ids
    mesh = Mesh(scene.mesh.vertices, scene.mesh.triangles, material_ids)
    return replace(scene, mesh=mesh, materials=materials)


def test_features_pass_through_a_mirror() -> None:
    scene = scenes.cornell_box("large", 32)
    mirrored = with_mirror_back_wall(scene, 0.5)
    film = render(mirrored, SETTINGS, layout=FEATURES)
    albedo, normal = film.denoising_albedo(), film.denoising_normal()
    # The mirror's middle reflects the box's open front: the rays escape, no features.
    assert not albedo[11, 15].any() and not normal[11, 15].any()
    # Near its left edge it reflects the left (red) wall, whose normal is +x (camera right).
    red = scene.materials.albedo[1]
    np.testing.assert_allclose(albedo[11, 8], 0.5 * red, rtol=1e-12)
    np.testing.assert_allclose(normal[11, 8], (1, 0, 0), atol=1e-6)


def test_worker_processes_trace_the_same_features() -> None:
    scene = scenes.cornell_box("large", 16)
    threads = render(scene, SETTINGS, layout=FEATURES)
    processes = render(scene, replace(SETTINGS, workers="processes", threads=2), layout=FEATURES)
    np.testing.assert_allclose(threads.albedo_sum, processes.albedo_sum, rtol=1e-12)
    np.testing.assert_allclose(
        threads.feature_normal_sum, processes.feature_normal_sum, rtol=1e-9, atol=1e-9
    )


def with_closure_back_wall(scene, row: dict):
    """The Cornell box with its back wall a MATERIAL_CLOSURES material of one closure row."""
    from ember.kernel.scene import MATERIAL_CLOSURES, Closures

    m = scene.materials
    index = m.kind.size
    materials = Materials(
        kind=np.append(m.kind, MATERIAL_CLOSURES),
        albedo=np.vstack([m.albedo, np.zeros(3)]),
        emission=np.vstack([m.emission, np.zeros(3)]),
        names=(*m.names, "closures"),
        closures=Closures.from_rows([{**row, "material": index}]),
    )
    material_ids = scene.mesh.material_ids.copy()
    material_ids[2:4] = index
    mesh = Mesh(scene.mesh.vertices, scene.mesh.triangles, material_ids)
    return replace(scene, mesh=mesh, materials=materials)


def test_a_diffuse_closure_writes_its_colour() -> None:
    from ember.kernel.scene import CLOSURE_DIFFUSE

    colour = (0.6, 0.3, 0.2)
    scene = with_closure_back_wall(
        scenes.cornell_box("large", 32), {"kind": CLOSURE_DIFFUSE, "weight": colour}
    )
    film = render(scene, SETTINGS, layout=FEATURES)
    np.testing.assert_allclose(film.denoising_albedo()[10, 16], colour, rtol=1e-9)
    np.testing.assert_allclose(film.denoising_normal()[10, 16], (0, 0, -1), atol=1e-6)


def test_features_pass_through_a_smooth_glossy_closure() -> None:
    """A Glossy BSDF of roughness 0.05 (alpha 0.0025 <= 0.075: specular-like) behaves as the
    mirror: the left wall's features, times the closure's albedo (its colour, Fresnel 1)."""
    from ember.kernel.shaders import glossy

    scene = scenes.cornell_box("large", 32)
    shiny = with_closure_back_wall(scene, glossy((0.5, 0.5, 0.5), 0.05, multiscatter=False)[0])
    film = render(shiny, SETTINGS, layout=FEATURES)
    red = scene.materials.albedo[1]
    np.testing.assert_allclose(film.denoising_albedo()[11, 8], 0.5 * red, rtol=0.05)
    np.testing.assert_allclose(film.denoising_normal()[11, 8], (1, 0, 0), atol=0.05)
