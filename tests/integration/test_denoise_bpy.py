"""Denoising through Blender: Render > Sampling > Denoise and the Denoising Data passes.

Oracles: the kernel's own film of the same render (the Denoising Albedo / Normal passes are
its features; the Noise pass stays its raw standard error); Combined with Denoise off (the raw
mean: denoised Combined keeps its image mean within 1% and is smoother); the same render in
one tile and in four (the frame is denoised whole, so the tiles change nothing); Open Image
Denoise itself called on the raw image and guides (engine/denoise.py). The passes reach the
compositor (a Render Layers socket routed to the output) and multilayer EXR
(ViewLayer.Denoising Albedo.R/G/B, ViewLayer.Denoising Normal.X/Y/Z). The acceptance figures:
at 16 spp on the Cornell box, relative RMSE against a converged reference >= 3x lower.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import exr_channels, read_uncompressed_exr  # noqa: E402
from test_noise_pass import compositor_with_render_layers, render_composited  # noqa: E402

from ember.benchmarks import denoise as bench  # noqa: E402
from ember.engine import denoise, final  # noqa: E402
from ember.examples import cornell_box  # noqa: E402

SIZE, SPP = 32, 16


def cornell(size: int = SIZE, spp: int = SPP, denoising: bool = True, data: bool = True):
    scene = cornell_box.build(resolution=size, samples=spp)
    scene.ember.use_denoising = denoising
    scene.view_layers[0].ember.use_pass_denoising_data = data
    scene.view_layers[0].ember.use_pass_noise = True
    return scene


def combined(captured) -> np.ndarray:
    """Combined as the render result holds it at the end (the spy reads the last write)."""
    return captured["Combined"][..., :3].astype(np.float64)


def result_passes(scene, tmp_path, name: str = "layers") -> dict[str, np.ndarray]:
    """F12 into an uncompressed multilayer EXR; its channels read back (row 0 at the top)."""
    settings = scene.render.image_settings
    settings.media_type = "MULTI_LAYER_IMAGE"
    settings.exr_codec, settings.color_depth = "NONE", "32"
    scene.render.filepath = str(tmp_path / name)
    bpy.ops.render.render(write_still=True)
    return read_uncompressed_exr(tmp_path / f"{name}.exr")


def stack(channels: dict, layer: str, name: str, suffixes: str) -> np.ndarray:
    return np.stack([channels[f"{layer}.{name}.{c}"] for c in suffixes], axis=-1)


def test_the_final_render_is_denoised_and_noise_describes_the_raw_image(
    ember_engine, captured, tmp_path
) -> None:
    scene = cornell(data=True)
    channels = result_passes(scene, tmp_path)
    film, layer = captured["film"], scene.view_layers[0].name
    assert final.last_stats["denoised"] and final.last_stats["denoise_seconds"] > 0
    assert {f"{layer}.Denoising Albedo.{c}" for c in "RGB"} <= exr_channels(tmp_path / "layers.exr")
    albedo = stack(channels, layer, "Denoising Albedo", "RGB")
    normal = stack(channels, layer, "Denoising Normal", "XYZ")
    np.testing.assert_allclose(albedo, film.denoising_albedo(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(normal, film.denoising_normal(), rtol=1e-6, atol=1e-7)
    # Combined is OIDN's output for the raw mean and these guides, the Noise pass the raw one's.
    raw = film.mean().astype(np.float32)
    expected = denoise.denoise(raw, albedo, normal, prefilter="ACCURATE")
    denoised = stack(channels, layer, "Combined", "RGB")
    np.testing.assert_allclose(denoised, expected, rtol=1e-4, atol=1e-5)
    noise = stack(channels, layer, "Noise", "RGB")
    np.testing.assert_allclose(noise, film.standard_error(), rtol=1e-5, atol=1e-6)
    assert abs(denoised.mean() / raw.mean() - 1) < 0.01
    # Smoother: the pixel-to-pixel differences on the back wall (above the boxes) shrink.
    wall = (slice(8, 14), slice(10, 22))
    steps = [np.abs(np.diff(image[wall], axis=1)).mean() for image in (denoised, raw)]
    assert steps[0] < 0.5 * steps[1], steps


def test_denoise_off_leaves_the_raw_image_and_keeps_no_guides(ember_engine, captured) -> None:
    cornell(denoising=False, data=False)
    bpy.ops.render.render()
    film = captured["film"]
    assert film.albedo_sum is None  # scenes that do not ask pay nothing
    assert not final.last_stats["denoised"]
    np.testing.assert_allclose(combined(captured), film.mean(), rtol=1e-6, atol=1e-7)


def test_tiles_are_denoised_as_one_frame(ember_engine, captured, tmp_path) -> None:
    scene = cornell(size=48)
    whole = result_passes(scene, tmp_path, "whole")
    scene.ember.tile_size = 24  # four tiles
    tiled = result_passes(scene, tmp_path, "tiled")
    assert final.last_stats["tiles"] == 4 and final.last_stats["denoised"]
    layer = scene.view_layers[0].name
    for name, suffixes in (("Combined", "RGBA"), ("Noise", "RGB"), ("Denoising Normal", "XYZ")):
        np.testing.assert_allclose(
            stack(tiled, layer, name, suffixes), stack(whole, layer, name, suffixes),
            rtol=1e-4, atol=1e-5, err_msg=name,
        )  # fmt: skip


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # compositing_node_group, until 6.0
def test_denoising_data_reaches_the_compositor(ember_engine, captured, tmp_path) -> None:
    scene = cornell(data=False)
    tree, layers, output = compositor_with_render_layers(scene)
    assert "Denoising Albedo" not in [s.name for s in layers.outputs if s.enabled]
    scene.view_layers[0].ember.use_pass_denoising_data = True  # re-declares the passes
    enabled = [s.name for s in layers.outputs if s.enabled]
    assert {"Denoising Albedo", "Denoising Normal"} <= set(enabled)
    image = render_composited(scene, tree, layers, output, "Denoising Albedo", tmp_path)
    np.testing.assert_allclose(image[..., :3], captured["film"].denoising_albedo(), rtol=1e-6)
    assert image[..., :3].max() > 0.5


def test_without_open_image_denoise_one_warning_and_the_raw_image(
    ember_engine, captured, monkeypatch, capfd
) -> None:
    def missing():
        raise denoise.DenoiserUnavailable("Open Image Denoise was not found in this Blender")

    monkeypatch.setattr(denoise, "library", missing)
    cornell(data=False)
    scene = bpy.context.scene
    scene.view_layers.new("Second")  # two layers, one engine: still one warning
    bpy.ops.render.render()
    out = capfd.readouterr().out
    assert out.count("not found in this Blender; the image is not denoised") == 1, out
    assert not final.last_stats["denoised"]
    np.testing.assert_allclose(combined(captured), captured["film"].mean(), rtol=1e-6, atol=1e-7)


def test_denoising_lowers_the_error_threefold_at_16_spp() -> None:
    """The acceptance figures, as benchmarks/denoise.py measures them but against a reference
    of 128 independent samples a pixel (a 1024-sample one takes minutes): its own variance is
    subtracted from the squared errors, which leaves their mean unbiased, and over 65536 pixels
    the subtraction adds an error ~1% of the denoised image's relative MSE. At 128 x 128 the
    denoiser gains less (2.8x: fewer pixels share each feature), hence the full size."""
    size = 256
    ref = bench.reference(size, 128, cache=None)
    figures = bench.measure(bench.noisy_film(size, SPP), ref)
    print(figures)
    assert figures.gain >= 3.0, figures
    assert abs(figures.denoised_mean - 1) < 0.01 and abs(figures.raw_mean - 1) < 0.01, figures
