"""The Noise pass (per-pixel standard error of Combined), the noise estimate on the status line,
and the noise-target and time-limit stopping rules, through Blender.

Oracles: the kernel's Film.standard_error of the same film and of a direct kernel render of
the same scene and seed; a closed form on a world-lit plane seen with BSDF sampling, where a
sample is exactly rho W (hit) or W (escaped; 0 with a transparent film), so a pixel's standard
error is |difference| sqrt(a (1 - a) / (n - 1)) for hit fraction a; and a z-test across two
seeds, E[(x_a - x_b)^2] = sigma_a^2 + sigma_b^2 with each sigma^2 estimated by the pass.
The pass reaches the compositor (a Render Layers socket routed to the output, read back from
EXR) and multilayer EXR (ViewLayer.Noise.R/G/B, values read back from the file).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import scenes_bpy  # noqa: E402
from render_bpy import exr_channels, load_pixels, read_uncompressed_exr  # noqa: E402

from ember.engine import final  # noqa: E402
from ember.examples import cornell_box  # noqa: E402
from ember.kernel import RenderSettings, render, scenes  # noqa: E402

WORLD = np.array([0.3, 0.5, 0.7])
ALBEDO = 0.5


def assert_is_standard_error(noise: np.ndarray, film) -> None:
    """The pass equals film.standard_error() up to float32 rounding and the cancellation in
    sum_sq - n mean^2, which both compute in their own order: an absolute error up to about
    sqrt(float64 eps) times the radiance where the true variance is 0 (an emitter's pixels)."""
    atol = np.sqrt(np.finfo(np.float64).eps) * film.mean().max()
    np.testing.assert_allclose(noise, film.standard_error(), rtol=2e-7, atol=atol)


def cornell_with_noise_pass(size: int, spp: int, seed: int = 0):
    scene = cornell_box.build(resolution=size, samples=spp)
    scenes_bpy.box_filter(scene)  # compared pixel by pixel with box-filtered kernel renders
    scene.ember.seed = seed
    scene.view_layers[0].ember.use_pass_noise = True
    return scene


# ---- the pass's values ---------------------------------------------------------------------
def test_noise_pass_is_the_kernels_standard_error(ember_engine, captured) -> None:
    size, spp = 16, 8
    cornell_with_noise_pass(size, spp)
    bpy.ops.render.render()
    noise, film = captured["Noise"], captured["film"]
    assert noise.shape == (size, size, 3)
    # The film Ember rendered: equal up to float32 rounding (the rect is float32).
    assert_is_standard_error(noise, film)
    # A direct kernel render of the same scene and seed: the .blend holds the box's vertices in
    # float32, so paths agree up to that rounding.
    kernel = render(scenes.cornell_box(resolution=size), RenderSettings(samples=spp, seed=0))
    np.testing.assert_allclose(noise, kernel.standard_error(), rtol=1e-4, atol=1e-5)
    assert noise.max() > 0


def diagonal_plane(scene, size: int, spp: int, transparent: bool):
    """Camera 3 m above z = 0 looking down; a diffuse triangle whose hypotenuse crosses pixels
    at an irrational slope (so many pixels are partly covered); a uniform world; BSDF sampling,
    so every camera ray that hits carries exactly ALBEDO * WORLD (cosine-sampled bounce, which
    escapes with weight 1) and every one that misses exactly WORLD (0 with a transparent film)."""
    mat = scenes_bpy.diffuse_material("grey", (ALBEDO,) * 3)
    verts = [(-30.0, -30.0 * np.sqrt(2) / 2 - 0.1, 0.0), (30.0, 30.0 * np.sqrt(2) / 2, 0.0)]
    scenes_bpy.mesh_object("tri", [*verts, (-30.0, 30.0, 0.0)], [(0, 1, 2)], mat)
    cam = scenes_bpy.camera(scene, eye=(0, 0, 3.0), target=(0, 0, 0), lens=30.0)
    cam.rotation_euler = (0.0, 0.0, 0.0)
    scenes_bpy.set_world(scene, tuple(WORLD))
    scene.render.engine = "EMBER"
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = transparent
    scene.ember.samples, scene.ember.strategy = spp, "BSDF"
    scene.view_layers[0].ember.use_pass_noise = True


@pytest.mark.parametrize("transparent", [False, True])
def test_noise_pass_closed_form_at_coverage_edges(ember_engine, captured, transparent) -> None:
    size, spp = 16, 16
    diagonal_plane(ember_engine, size, spp, transparent)
    bpy.ops.render.render()
    noise, film = captured["Noise"], captured["film"]
    hit, miss = ALBEDO * WORLD, (0.0 if transparent else 1.0) * WORLD
    # The fraction a of this pixel's camera rays that hit the plane: the film's alpha, which an
    # opaque film does not keep; there Combined = a hit + (1 - a) miss gives it.
    if transparent:
        a = film.alpha()[..., None]
    else:
        # Combined is float32; a is hits / spp, so rounding to a multiple of 1 / spp is exact.
        a = ((captured["Combined"][..., :3] - miss) / (hit - miss)).mean(axis=2)[..., None]
        a = np.round(a * spp) / spp
    expected = np.abs(hit - miss) * np.sqrt(a * (1 - a) / (spp - 1))
    assert ((a > 0) & (a < 1)).sum() >= size, "the edge should cross many pixels"
    np.testing.assert_allclose(noise, expected, rtol=1e-5, atol=1e-6)
    if transparent:  # and Combined is premultiplied the same way: rho W a
        np.testing.assert_allclose(captured["Combined"][..., :3], hit * a, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("pattern", ["INDEPENDENT", "SOBOL"])
def test_noise_pass_predicts_the_spread_between_seeds(ember_engine, captured, pattern) -> None:
    """Two seeds: per pixel d = sum_c [(x_a - x_b)^2 - (N_a^2 + N_b^2)] has mean 0 when N^2
    is an unbiased estimate of each mean's variance. Pixels are independent: z-test on mean d.
    A pass off by the factor sqrt(n) (sample deviation instead of standard error), or by a
    factor 2 in variance, gives z in the tens. That holds for independent samples; with Sobol
    a pixel's mean converges faster than the sample variance says, and the pass is an upper
    bound (measured: the spread is 0.2x the predicted variance here)."""
    size, spp = 32, 16
    runs = []
    for seed in (1, 2):
        scene = cornell_with_noise_pass(size, spp, seed)
        scene.ember.sampling_pattern = pattern
        bpy.ops.render.render()
        runs.append((captured["Combined"][..., :3].astype(float), captured["Noise"]))
    (xa, na), (xb, nb) = runs
    d = ((xa - xb) ** 2 - (na.astype(float) ** 2 + nb**2)).sum(axis=2).ravel()
    z = d.mean() / (d.std(ddof=1) / np.sqrt(d.size))
    ratio = ((xa - xb) ** 2).sum() / (na.astype(float) ** 2 + nb**2).sum()
    print(f"{pattern}: spread / predicted = {ratio:.3f}, z = {z:.2f}")
    if pattern == "INDEPENDENT":
        assert abs(z) < 4.5, (z, ratio)
    else:
        assert z < 0 and ratio < 1, (z, ratio)


# ---- compositor and EXR ------------------------------------------------------------------------
def compositor_with_render_layers(scene):
    """A compositing node group with a Render Layers node and a Group Output 'Image' (5.x)."""
    tree = bpy.data.node_groups.new("Compositing", "CompositorNodeTree")
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    scene.compositing_node_group = tree
    return tree, tree.nodes.new("CompositorNodeRLayers"), tree.nodes.new("NodeGroupOutput")


def render_composited(scene, tree, layers, output, pass_name: str, tmp_path) -> np.ndarray:
    """Render with pass `pass_name` of the Render Layers node as the composited image, written
    to a 32-bit EXR; its pixels, read back."""
    tree.links.new(layers.outputs[pass_name], output.inputs["Image"])
    settings = scene.render.image_settings
    settings.file_format, settings.color_depth = "OPEN_EXR", "32"
    scene.render.filepath = str(tmp_path / "composited")
    bpy.ops.render.render(write_still=True)
    return load_pixels(tmp_path / "composited.exr")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # compositing_node_group, until 6.0
def test_noise_reaches_the_compositor(ember_engine, captured, tmp_path) -> None:
    scene = cornell_box.build(resolution=16, samples=8)
    scenes_bpy.box_filter(scene)  # compared pixel by pixel with box-filtered kernel renders
    tree, layers, output = compositor_with_render_layers(scene)
    assert "Noise" not in [s.name for s in layers.outputs if s.enabled]
    scene.view_layers[0].ember.use_pass_noise = True  # its update re-declares the passes
    assert "Noise" in [s.name for s in layers.outputs if s.enabled]
    image = render_composited(scene, tree, layers, output, "Noise", tmp_path)
    np.testing.assert_allclose(image[..., :3], captured["film"].standard_error(), rtol=2e-7)
    assert image[..., :3].max() > 0


def test_multilayer_exr_holds_the_noise_pass(ember_engine, captured, tmp_path) -> None:
    scene = cornell_with_noise_pass(16, 8)
    scene.ember.use_denoising = False  # Combined is compared with the kernel's raw mean too
    scene.view_layers.new("Second")  # Noise off there
    settings = scene.render.image_settings
    settings.media_type = "MULTI_LAYER_IMAGE"
    settings.exr_codec, settings.color_depth = "NONE", "32"
    scene.render.filepath = str(tmp_path / "layers")
    bpy.ops.render.render(write_still=True)
    path = tmp_path / "layers.exr"
    first = scene.view_layers[0].name
    assert {f"{first}.Noise.{c}" for c in "RGB"} <= exr_channels(path)
    assert not any(name.startswith("Second.Noise") for name in exr_channels(path))
    channels = read_uncompressed_exr(path)
    noise = np.stack([channels[f"{first}.Noise.{c}"] for c in "RGB"], axis=-1)
    # The last film rendered is the second layer's: compare with the first layer's own render.
    film = render(scenes.cornell_box(resolution=16), RenderSettings(samples=8, seed=0))
    np.testing.assert_allclose(noise, film.standard_error(), rtol=1e-4, atol=1e-5)
    combined = np.stack([channels[f"{first}.Combined.{c}"] for c in "RGB"], axis=-1)
    np.testing.assert_allclose(combined, film.mean(), rtol=1e-4, atol=1e-5)


# ---- status line and stopping rules --------------------------------------------------------
def test_status_line_shows_the_noise_estimate(ember_engine, captured, monkeypatch) -> None:
    """Every batch (throttle opened up): once each pixel has 2 samples the status line shows
    the image's estimated relative RMSE, and the final line and last_stats carry the film's."""
    monkeypatch.setattr(final, "NOISE_MIN_INTERVAL", 0.0)
    monkeypatch.setattr(final, "NOISE_BUDGET", 1.0)
    texts = []
    text = final.Status.text

    def spy(self, figures, noise, seconds=None):
        # One batch is one sample of every pixel: samples per pixel is each pixel's count.
        texts.append((figures["samples_per_pixel"], noise, text(self, figures, noise, seconds)))
        return texts[-1][2]

    monkeypatch.setattr(final.Status, "text", spy)
    size = 24
    scene = cornell_box.build(resolution=size, samples=8)
    scenes_bpy.box_filter(scene)  # compared pixel by pixel with box-filtered kernel renders
    scene.ember.batch_size = size * size
    scene.render.threads_mode, scene.render.threads = "FIXED", 1  # one sample per pixel each
    bpy.ops.render.render()
    during = [(n, noise, t) for n, noise, t in texts[:-1]]
    assert all("noise" not in t for n, _, t in during if n < 2)
    shown = [noise for n, noise, t in during if n >= 2]
    assert shown and all(np.isfinite(shown))
    assert all(f"noise {final.format_percent(x)}" in t for n, x, t in during if n >= 2)
    # Relative MSE falls as 1/n: from 2 to 8 samples the estimate roughly halves.
    assert shown[-1] < 0.75 * shown[0], shown
    s, film = final.last_stats, captured["film"]
    assert s["rel_rmse_estimate"] == pytest.approx(film.relative_rmse_estimate())
    assert f"noise {final.format_percent(s['rel_rmse_estimate'])}" in s["status"]
    assert s["stop_reason"] == "samples"


def test_noise_target_samples_adaptively_and_stops(ember_engine, captured) -> None:
    size, target = 24, 0.08
    scene = cornell_with_noise_pass(size, 1024)
    scene.ember.noise_target, scene.ember.adaptive_min_samples = target, 8
    bpy.ops.render.render()
    s, film = final.last_stats, captured["film"]
    counts = film.sample_counts()
    print(f"image samples {counts.min():.0f}..{counts.max():.0f}, {s['status']}")
    assert s["stop_reason"] == "noise_target" and not s["cancelled"]
    assert s["image_samples_min"] == counts.min() >= 8 and counts.max() == s["image_samples_max"]
    assert counts.max() <= 1024 and counts.mean() > 8  # more than the pilot was needed
    # The kernel stopped on its estimate of the image's error, the one the status line shows.
    assert film.stats["noise_target_met"] and s["rel_rmse_estimate"] <= target
    assert s["adaptive_shrinkage"] == film.stats["adaptive_shrinkage"]
    assert f"(target {final.format_percent(target)})" in s["status"]
    assert_is_standard_error(captured["Noise"], film)


def test_time_limit_ends_the_render_near_the_limit(ember_engine, captured) -> None:
    limit = 1.5
    scene = cornell_box.build(resolution=32, samples=100_000)  # hours without the limit
    scene.ember.time_limit = limit
    t0 = time.perf_counter()
    bpy.ops.render.render()
    wall = time.perf_counter() - t0
    s = final.last_stats
    print(f"time limit {limit} s: traced {s['trace_seconds']:.3f} s, render.render {wall:.3f} s")
    assert s["stop_reason"] == "time_limit" and not s["cancelled"]
    assert 0 < s["samples_per_pixel"] < 100_000 and np.isfinite(captured["Combined"]).all()
    # The engine drops the batches in flight at the limit: tracing ends within one 50 ms poll
    # (generous bound for a loaded machine); export, preparation and the write come on top.
    assert limit <= s["trace_seconds"] < limit + 0.5
    assert wall < limit + 3.0


def test_panel_greys_min_samples_without_a_noise_target(ember_engine) -> None:
    from test_engine import RecordingLayout  # noqa: PLC0415 - the shared stand-in layout

    states = {}

    class Layout(RecordingLayout):
        def prop(self, data, name, **kwargs):
            super().prop(data, name, **kwargs)
            states[name] = (self.active, kwargs.get("text"))

        def column(self, **kwargs):
            return Layout(self.drawn)

        row = column

    from ember.engine import ui  # noqa: PLC0415

    context = type("C", (), {"engine": "EMBER", "scene": ember_engine})()
    for target, active, label in ((0.0, False, "Samples"), (0.05, True, "Max Samples")):
        ember_engine.ember.noise_target = target
        ui.EMBER_RENDER_PT_sampling.draw(type("P", (), {"layout": Layout([])})(), context)
        assert states["adaptive_min_samples"][0] is active
        assert states["samples"][1] == label
