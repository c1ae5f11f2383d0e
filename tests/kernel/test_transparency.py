"""Transparency, holdouts and bounce limits per type, against closed forms.

- A straight pass through a white Transparent BSDF shows the world exactly, with alpha 0
  where the film is transparent; grey alpha a blends surface and world; stacked passes stop at
  transparent_max_bounces as in Cycles (the surface after the last allowed pass ends the path).
- Shadows pass transparent surfaces attenuated by their transparency: a floor under an alpha
  a card receives (1 - a) of the sun, with light sampling and BSDF sampling alike.
- A holdout covering the view gives alpha 0 and no light where it covers.
- Per-type limits count as Cycles: a diffuse furnace with diffuse_bounces d < max_bounces
  gives the closed form of d bounces; a mirror furnace the same with glossy_bounces.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ember.kernel import RenderSettings, render, scenes, shaders
from ember.kernel.scene import (
    MATERIAL_CLOSURES,
    MATERIAL_DIFFUSE,
    MATERIAL_MIRROR,
    Camera,
    Closures,
    Materials,
    Scene,
    SunLights,
)
from ember.kernel.scenes import MeshBuilder, look_at

WORLD = (0.3, 0.5, 0.7)


def stage(material_rows: list[list[dict]], cards: int = 1, floor: bool = False,
          sun: bool = False, world=WORLD, resolution: int = 8) -> Scene:  # fmt: skip
    """`cards` parallel 2x2 cards (z = 1, 1.1, ...) of the closure materials (card k gets
    material k mod M) filling an orthographic view from above, over an optional white floor."""
    b = MeshBuilder()
    for k in range(cards):
        z = 1.0 + 0.1 * k
        b.quad([-1, -1, z], [1, -1, z], [1, 1, z], [-1, 1, z], k % len(material_rows))
    m = len(material_rows)
    rows = [{**r, "material": i} for i, rs in enumerate(material_rows) for r in rs]
    kind, albedo = [MATERIAL_CLOSURES] * m, [(0, 0, 0)] * m
    if floor:
        b.quad([-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0], m)
        kind, albedo = [*kind, MATERIAL_DIFFUSE], [*albedo, (0.8, 0.8, 0.8)]
    mats = Materials(np.array(kind), np.array(albedo, float), np.zeros((len(kind), 3)),
                     closures=Closures.from_rows(rows))  # fmt: skip
    cam = Camera(look_at([0, 0, 5], [0, 0, 0], (0, 1, 0)), resolution, resolution,
                 projection="orthographic", screen_window=(-0.9, 0.9, -0.9, 0.9))  # fmt: skip
    suns = SunLights(np.array([[0.0, 0.0, 1.0]]), np.array([[2.0, 2.0, 2.0]])) if sun else None
    return Scene(camera=cam, mesh=b.mesh(), materials=mats, world_radiance=world,
                 sun_lights=suns or SunLights())  # fmt: skip


EXACT = {"strategy": "bsdf", "russian_roulette": False, "samples": 8}


def test_white_transparency_shows_the_world_exactly() -> None:
    film = render(stage([shaders.transparent((1, 1, 1))]), RenderSettings(**EXACT))
    np.testing.assert_allclose(film.mean(), np.broadcast_to(WORLD, film.mean().shape), rtol=1e-12)
    assert (film.alpha() == 0).all()  # camera paths that pass through and escape


@pytest.mark.parametrize("limit", [0, 1, 3])
def test_stacked_passes_stop_at_the_transparent_limit(limit: int) -> None:
    """White transparent cards: max(limit, 1) of them pass (Cycles: the pass that reaches the
    limit ends the path at the next surface; measured with bpy 5.3, limits 0, 1 and 2), one
    more and the path ends black (alpha 1)."""
    passes = max(limit, 1)
    for cards, shows in ((passes, 1.0), (passes + 1, 0.0)):
        scene = stage([shaders.transparent((1, 1, 1))], cards=cards)
        film = render(scene, RenderSettings(**EXACT, transparent_max_bounces=limit))
        np.testing.assert_allclose(film.mean()[..., 0], shows * WORLD[0], rtol=1e-12)
        np.testing.assert_allclose(film.alpha(), 1 - shows)


@pytest.mark.parametrize("strategy", ["bsdf", "mis"])
def test_alpha_blends_surface_and_world(strategy: str) -> None:
    """Principled alpha 0.3 over the world, no lights: the surface is lit by the world through
    itself, so compare with the same card at alpha 1 (its surface term) and the world."""
    half = stage([shaders.principled((0.5, 0.5, 0.5), roughness=0.8, alpha=0.3)[0]])
    solid = stage([shaders.principled((0.5, 0.5, 0.5), roughness=0.8)[0]])
    st = RenderSettings(samples=512, strategy=strategy, seed=4)
    f_half, f_solid = render(half, st), render(solid, st)
    np.testing.assert_allclose(f_half.alpha().mean(), 0.3, atol=0.03)
    expected = 0.3 * f_solid.mean()[..., 0].mean() + 0.7 * WORLD[0]
    sigma = np.sqrt(f_half.variance()[..., 0].sum() + 0.09 * f_solid.variance()[..., 0].sum())
    assert abs(f_half.mean()[..., 0].mean() - expected) < 5 * sigma / 64


@pytest.mark.parametrize("strategy", ["nee", "mis", "bsdf"])
def test_shadows_pass_transparent_cards(strategy: str) -> None:
    """A white floor (albedo 0.8) under a card of alpha 0.4 in a sun of 2 W/m^2 from above:
    seen through the card, the floor's radiance is 0.8 (0.6 x 2) / pi, times the 0.6 the view
    passes. The card's own shading (base 0) adds nothing; the world is black."""
    rows = shaders.principled((0, 0, 0), roughness=1.0, alpha=0.4, specular_ior_level=0.0)[0]
    scene = stage([rows], floor=True, sun=True, world=(0, 0, 0))
    film = render(scene, RenderSettings(samples=256, strategy=strategy, seed=5, max_bounces=1))
    expected = 0.6 * 0.8 * 0.6 * 2.0 / np.pi
    mean = film.mean()[..., 0]
    sigma = np.sqrt(film.variance()[..., 0].sum()) / mean.size
    # Noiseless here (one sun, a pass of fixed weight): float32 weights round at 1e-7.
    assert abs(mean.mean() - expected) < 5 * sigma + 1e-6 * expected, (mean.mean(), expected)


def test_holdout_cuts_the_image_out() -> None:
    film = render(stage([shaders.holdout()]), RenderSettings(**EXACT))
    assert (film.alpha() == 0).all() and (film.mean() == 0).all()
    np.testing.assert_allclose(film.holdout_sum, film.count)
    # Half a holdout, half a white pass: alpha 0, half the world.
    mix = [{**r, "weight": (0.5,) * 3} for r in shaders.holdout() + shaders.transparent(1)]
    film = render(stage([mix]), RenderSettings(**EXACT))
    np.testing.assert_allclose(film.alpha(), 0.0, atol=1e-12)
    np.testing.assert_allclose(film.mean()[..., 2], 0.5 * WORLD[2], rtol=1e-12)


@pytest.mark.parametrize(("kind", "limit"), [(MATERIAL_DIFFUSE, "diffuse_bounces"),
                                             (MATERIAL_MIRROR, "glossy_bounces")])  # fmt: skip
def test_per_type_limits_count_as_cycles(kind: int, limit: str) -> None:
    """A closed furnace (albedo 0.8, emission 0.5) of diffuse or mirror walls: with
    max_bounces 8 and the type's limit 2, every sample is the closed form of 2 bounces,
    Le (1 - rho^4) / (1 - rho); the other type's limit does not matter."""
    scene = scenes.furnace(0.8, 0.5, resolution=4, shape="sphere", subdivisions=2)
    scene = replace(scene, materials=replace(scene.materials, kind=np.array([kind])))
    other = "glossy_bounces" if limit == "diffuse_bounces" else "diffuse_bounces"
    st = RenderSettings(**EXACT, max_bounces=8, **{limit: 2, other: 0})
    film = render(scene, st)
    np.testing.assert_allclose(film.mean(), 0.5 * (1 - 0.8**4) / (1 - 0.8), rtol=1e-12)
