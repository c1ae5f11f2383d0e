"""Lanes keep the order their paths started in, so their work items ascend.

integrator.Outputs counts the rays of batches traced together by finding each batch's lanes
as one slice of ascending items (state.py): every stage must keep that order. Checked bounce by
bounce on scenes with closures, transparent passes, holdouts, a sun and a world, and by the
rays each batch of three traced together counts against the batch traced alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import RenderSettings, integrator, scenes, shaders
from ember.kernel.prepare import PreparedScene
from ember.kernel.scene import (
    MATERIAL_CLOSURES,
    MATERIAL_DIFFUSE,
    Camera,
    Closures,
    Materials,
    Scene,
    SunLights,
)
from ember.kernel.scenes import MeshBuilder, look_at
from ember.kernel.settings import every_bounce_limit

SIZE = 24


def cards_over_floor() -> Scene:
    """Two closure cards (a transparent and holdout mix, a half-alpha principled) over a
    white floor, in a sun and a world: paths pass, are held out, escape and bounce."""
    b = MeshBuilder()
    b.quad([-1, -1, 1.0], [0, -1, 1.0], [0, 1, 1.0], [-1, 1, 1.0], 0)
    b.quad([0, -1, 1.2], [1, -1, 1.2], [1, 1, 1.2], [0, 1, 1.2], 1)
    b.quad([-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0], 2)
    mix = [{**r, "weight": (0.5,) * 3} for r in shaders.holdout() + shaders.transparent(1)]
    half = shaders.principled((0.5, 0.4, 0.3), roughness=0.5, alpha=0.5)[0]
    rows = [{**r, "material": m} for m, rs in enumerate((mix, half)) for r in rs]
    kind = [MATERIAL_CLOSURES, MATERIAL_CLOSURES, MATERIAL_DIFFUSE]
    materials = Materials(np.array(kind), np.array([(0, 0, 0)] * 2 + [(0.8,) * 3]),
                          np.zeros((3, 3)), closures=Closures.from_rows(rows))  # fmt: skip
    camera = Camera(look_at([0.3, -0.4, 5], [0, 0, 0]), SIZE, SIZE)
    sun = SunLights(np.array([[0.3, 0.2, 1.0]]), np.array([[2.0, 2.0, 2.0]]))
    return Scene(camera=camera, mesh=b.mesh(), materials=materials,
                 world_radiance=(0.2, 0.3, 0.4), sun_lights=sun)  # fmt: skip


@pytest.mark.parametrize("make", [lambda: scenes.cornell_box("large", SIZE), cards_over_floor,
                                  lambda: scenes.veach_plates((SIZE, SIZE))])  # fmt: skip
def test_lanes_keep_the_order_their_paths_started(make, monkeypatch) -> None:
    ps = PreparedScene(make(), RenderSettings(samples=4, **every_bounce_limit(16)))
    bounce, checked = integrator.bounce, []

    def ordered_bounce(ps_, paths, out):
        after = bounce(ps_, paths, out)
        for state in (paths, after):
            assert (np.diff(state.item) > 0).all()
        checked.append(after.size)
        return after

    monkeypatch.setattr(integrator, "bounce", ordered_bounce)
    monkeypatch.setattr(integrator, "LANES", 128)
    n = SIZE * SIZE
    work = [(np.arange(n), np.full(n, s, np.int64)) for s in range(3)]
    together = integrator.trace_batches(ps, work)
    assert len(checked) > 10 and max(checked) > 0
    monkeypatch.setattr(integrator, "bounce", bounce)
    for (pixel, sample), mine in zip(work, together, strict=True):
        alone = integrator.trace_batch(ps, pixel, sample)
        assert mine.rays == alone.rays
        np.testing.assert_array_equal(mine.radiance, alone.radiance)
