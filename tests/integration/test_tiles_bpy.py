"""Tiled renders through Blender: one begin_result per tile, equal to the untiled render.

Oracle: the same scene rendered in one tile. A pixel's samples are keyed by its full-frame
index, so any tiling (and a render border) traces the same paths for it; the passes Blender
holds (Combined with alpha, Depth, Normal, Noise, read back from an uncompressed 32-bit
multilayer EXR) must agree to float32 precision. Then the stopping rules over tiles (samples,
the shared time limit, the noise target per tile), a cancel keeping the finished tiles, and
the error for a render that would not fit in memory.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import read_uncompressed_exr  # noqa: E402

from ember.engine import final, memory  # noqa: E402
from ember.examples import cornell_box  # noqa: E402

W, H, SPP = 40, 24, 8
PASSES = ("Combined", "Depth", "Normal", "Noise")


def cornell(tile_size: int, samples: int = SPP):
    """The Cornell box at W x H with every pass and a transparent film (alpha kept)."""
    scene = cornell_box.build(resolution=(W, H), samples=samples)
    scene.ember.tile_size = tile_size
    # The raw image: tiles must not change a pixel of it (a border's denoised image differs
    # from the full frame's, whose denoiser sees beyond the border; test_denoise_bpy.py has
    # the denoised tiles).
    scene.ember.use_denoising = False
    scene.render.film_transparent = True
    layer = scene.view_layers[0]
    layer.use_pass_z = layer.use_pass_normal = True
    layer.ember.use_pass_noise = True
    settings = scene.render.image_settings
    settings.media_type = "MULTI_LAYER_IMAGE"
    settings.exr_codec, settings.color_depth = "NONE", "32"
    return scene


def render_passes(scene, path) -> dict[str, np.ndarray]:
    """Pass name -> (H, W, C) as Blender wrote it (row 0 at the top)."""
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    channels = read_uncompressed_exr(path.with_name(path.name + ".exr"))
    layer = scene.view_layers[0].name
    by_pass: dict[str, list] = {}
    for name in sorted(channels):  # ViewLayer.Pass.Channel
        _, pass_name, channel = name.split(".")
        by_pass.setdefault(pass_name, []).append((channel, channels[name]))
    order = {"Combined": "RGBA", "Depth": "Z", "Normal": "XYZ", "Noise": "RGB"}
    return {
        p: np.stack([dict(by_pass[p])[c] for c in order[p]], axis=-1)
        for p in PASSES
        if f"{layer}.{p}.{order[p][0]}" in channels
    }


@pytest.fixture(scope="module")
def untiled(tmp_path_factory) -> dict[str, np.ndarray]:
    """One tile (2048 px: the whole 40 x 24 frame)."""
    import ember

    if not hasattr(bpy.types.Scene, "ember"):
        ember.register()
    scene = cornell(2048)
    passes = render_passes(scene, tmp_path_factory.mktemp("untiled") / "full")
    assert final.last_stats["tiles"] == 1
    return passes


def assert_equal_passes(tiled: dict, untiled: dict, rows=slice(None), cols=slice(None)) -> None:
    assert set(tiled) == set(PASSES)
    for name in PASSES:
        expected = untiled[name][rows, cols]
        # float32 pixels of float64 sums whose batches group differently: a few ulps at most.
        np.testing.assert_allclose(tiled[name][rows, cols], expected, rtol=1e-6, err_msg=name)


def test_tiled_render_equals_the_untiled_one(ember_engine, untiled, tmp_path) -> None:
    scene = cornell(16)  # 3 x 2 tiles, the last column 8 px wide, the last row 8 px high
    tiled = render_passes(scene, tmp_path / "tiled")
    s = final.last_stats
    assert s["tiles"] == s["tiles_traced"] == 6 and s["stop_reason"] == "samples"
    assert s["samples_per_pixel"] == SPP and s["image_samples_min"] == SPP
    assert "Tile 6/6" in s["status"]
    assert_equal_passes(tiled, untiled)
    assert untiled["Noise"].max() > 0 and untiled["Combined"][..., 3].max() == 1


@pytest.mark.parametrize("crop_to_border", [False, True])
def test_tiles_of_a_render_border_equal_the_full_render(
    ember_engine, untiled, tmp_path, crop_to_border
) -> None:
    scene = cornell(8)
    r = scene.render
    r.use_border, r.use_crop_to_border = True, crop_to_border
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.1, 0.85, 0.2, 0.9
    tiled = render_passes(scene, tmp_path / "border")
    # Columns 4-33, rows 4-20 from the bottom: rows 3-19 from the top (30 x 17 px, 4 x 3 tiles).
    rows, cols = slice(3, 20), slice(4, 34)
    assert final.last_stats["tiles"] == 12
    if crop_to_border:
        assert tiled["Combined"].shape == (17, 30, 4)
        assert_equal_passes(tiled, cropped(untiled, rows, cols))
        return
    assert_equal_passes(tiled, untiled, rows, cols)
    outside = np.ones((H, W), bool)
    outside[rows, cols] = False
    assert (tiled["Combined"][outside] == 0).all()


def cropped(passes: dict, rows: slice, cols: slice) -> dict:
    return {name: image[rows, cols] for name, image in passes.items()}


def test_the_noise_target_is_met_tile_by_tile(ember_engine, tmp_path) -> None:
    scene = cornell(16, samples=512)
    target = 0.1
    scene.ember.noise_target, scene.ember.adaptive_min_samples = target, 8
    render_passes(scene, tmp_path / "adaptive")
    s = final.last_stats
    assert s["stop_reason"] == "noise_target" and s["tiles_traced"] == 6
    assert s["rel_rmse_estimate"] <= target and s["image_samples_max"] > 8


def test_the_time_limit_is_shared_by_the_tiles(ember_engine, tmp_path) -> None:
    scene = cornell(16, samples=100_000)  # hours without the limit
    limit = 2.0
    scene.ember.time_limit, scene.ember.batch_size = limit, 2048
    passes = render_passes(scene, tmp_path / "limit")
    s = final.last_stats
    print(f"time limit {limit} s over 6 tiles: traced {s['trace_seconds']:.3f} s")
    assert s["stop_reason"] == "time_limit" and s["tiles_traced"] == 6
    assert s["image_samples_min"] >= 1  # every tile was traced
    assert np.isfinite(passes["Combined"]).all()
    # Each tile drops its batches in flight at its deadline; the last deadline is the limit.
    assert s["trace_seconds"] < limit + 0.5


def test_a_cancel_keeps_the_finished_tiles(ember_engine, untiled, tmp_path, monkeypatch) -> None:
    """Cancelled after the first batch of the second of 3 x 2 tiles: the first holds every
    sample (equal to the untiled render), the second one batch, the last four stay black."""
    scene = cornell(16)
    scene.ember.batch_size = 1024  # 4 samples of a 16 x 16 tile a batch (the minimum size)
    scene.render.threads_mode, scene.render.threads = "FIXED", 1
    tiles_seen = []
    update = final.Status.update

    def spy(self, tile, film):
        tiles_seen.append(tile.index)
        update(self, tile, film)

    monkeypatch.setattr(final.Status, "update", spy)
    monkeypatch.setattr(final, "cancel_requested", lambda engine: 1 in tiles_seen)
    tiled = render_passes(scene, tmp_path / "cancel")
    s = final.last_stats
    assert s["cancelled"] and s["stop_reason"] == "cancelled" and s["tiles_traced"] == 2
    assert s["samples"] == 256 * SPP + 256 * 4
    first = (slice(0, 16), slice(0, 16))
    for name in PASSES:
        np.testing.assert_allclose(tiled[name][first], untiled[name][first], rtol=1e-6)
    assert tiled["Combined"][0:16, 16:32, :3].max() > 0
    assert (tiled["Combined"][16:, :] == 0).all() and (tiled["Combined"][:16, 32:] == 0).all()


def test_a_render_that_cannot_fit_stops_with_one_error(ember_engine, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(memory, "available_bytes", lambda: 1e6)
    scene = cornell(16)
    scene.render.filepath = str(tmp_path / "too_big")
    with pytest.raises(RuntimeError, match=r"a 40x24 render needs about \d+\.\d GB of memory"):
        bpy.ops.render.render(write_still=True)  # and Blender survives (a result was merged)
    monkeypatch.undo()
    bpy.ops.render.render()  # the next render works


def test_the_memory_estimate_grows_with_the_tile_not_the_image(ember_engine) -> None:
    """Ember's part (film, buffers) is the tile's; Blender's the image's: 16 bytes a pixel of
    Combined (4 float32 channels) over the frame, plus the tile's own result."""
    from ember.kernel import RenderSettings, TiledRender, scenes
    from ember.kernel.film import FilmLayout

    layout = FilmLayout(alpha=False, depth=False, normal=False, cost=False, moments="estimate")
    st = RenderSettings(samples=1)
    big = scenes.cornell_box(resolution=(7680, 4320))
    parts = {
        size: memory.estimate(TiledRender(big, st, size, layout), st, 4) for size in (1024, 2048)
    }
    for size, part in parts.items():
        assert part.film == layout.bytes_per_pixel(size, size) * size**2 < 33 * size**2
    assert parts[2048].buffers == 4 * parts[1024].buffers == 16 * 2048**2
    assert parts[2048].blender == 16 * (7680 * 4320 + 2048**2)
    assert parts[2048].total < 2e9
