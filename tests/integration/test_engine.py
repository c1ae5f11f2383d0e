"""The RenderEngine inside bpy: registration, F12-equivalent renders, errors and warnings.

Renders are small (24-32 px, 8-16 spp, fixed seeds). The oracle for "the image is right" is the
kernel itself: the Cornell box .blend built by examples/cornell_box.py is the kernel's
`scenes.cornell_box`, so the image Blender writes must agree with a direct kernel render
within the film's own noise (z-test on the image mean, sigma from the kernel film's variance).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from render_bpy import render_still  # noqa: E402

import ember  # noqa: E402
from ember.engine import final, properties, ui  # noqa: E402
from ember.examples import cornell_box  # noqa: E402
from ember.kernel import RenderSettings, render, scenes  # noqa: E402


def is_registered() -> bool:
    return hasattr(bpy.types.Scene, "ember")


# ---- registration --------------------------------------------------------------------------
PANELS_JOINED = (
    "RENDER_PT_output",
    "RENDER_PT_format",
    "RENDER_PT_color_management",
    "DATA_PT_lens",
    "DATA_PT_camera",
    "DATA_PT_EEVEE_light",
    "DATA_PT_spot",
    "DATA_PT_camera_dof",
    "EEVEE_MATERIAL_PT_surface",
    "EEVEE_WORLD_PT_surface",
    "MATERIAL_PT_preview",  # Ember renders the thumbnails (bl_use_preview)
    "DATA_PT_preview",
)


def compat_snapshot() -> dict[str, frozenset]:
    return {
        p.__name__: frozenset(p.COMPAT_ENGINES)
        for p in ui._all_panels()
        if hasattr(p, "COMPAT_ENGINES")
    }


def test_register_unregister_twice(scene) -> None:
    if is_registered():
        ember.unregister()
    before = compat_snapshot()
    try:
        for _ in range(2):
            ember.register()
            scene.render.engine = "EMBER"  # raises TypeError if the engine is unknown
            assert scene.ember.samples == 64 and scene.ember.strategy == "MIS"
            assert hasattr(bpy.types, "EMBER_RENDER_PT_sampling")
            for name in PANELS_JOINED:
                assert "EMBER" in getattr(bpy.types, name).COMPAT_ENGINES, name
            assert "EMBER" not in bpy.types.DATA_PT_light.COMPAT_ENGINES  # type-only panel
            scene.render.engine = "BLENDER_EEVEE"
            ember.unregister()
            assert not is_registered()
            assert not hasattr(bpy.types, "EMBER_RENDER_PT_sampling")
            with pytest.raises(TypeError):
                scene.render.engine = "EMBER"
            assert compat_snapshot() == before  # every opt-in was removed, nothing else
    finally:
        if not is_registered():
            ember.register()


def test_importing_the_package_loads_no_blender_module() -> None:
    code = "import sys, ember; assert 'bpy' not in sys.modules, 'bpy imported'; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_render_settings_follow_scene_properties(ember_engine) -> None:
    props = ember_engine.ember
    props.samples, props.max_bounces, props.strategy, props.heuristic = 5, 3, "NEE", "BALANCE"
    props.beta, props.seed, props.use_russian_roulette = 3.0, 7, False
    props.batch_size, props.time_limit = 4096, 2.5
    ember_engine.render.threads_mode, ember_engine.render.threads = "FIXED", 3
    props.noise_target, props.adaptive_min_samples = 0.03125, 12  # float32-exact
    props.sampling_pattern, props.pixel_filter_type, props.filter_width = (
        "INDEPENDENT",
        "GAUSSIAN",
        2.0,
    )
    st = properties.render_settings(ember_engine, frame=10)
    assert st == RenderSettings(
        samples=5,
        max_bounces=3,
        strategy="nee",
        heuristic="balance",
        mis_power=3.0,
        seed=7,
        russian_roulette=False,
        batch_size=4096,
        threads=3,
        time_limit=2.5,
        noise_target=0.03125,
        adaptive_min_samples=12,
        sampler="independent",
        pixel_filter="gaussian",
        filter_width=2.0,
        clamp_indirect=10.0,
    )
    props.use_animated_seed = True
    assert properties.render_settings(ember_engine, frame=10).seed == 17
    ember_engine.render.threads_mode = "AUTO"  # what `blender -t 0` and new files use
    assert properties.render_settings(ember_engine).threads == ember_engine.render.threads >= 1


@pytest.mark.parametrize(
    "legacy, mode_before, expected",
    [(3, "AUTO", ("FIXED", 3)), (0, "AUTO", ("AUTO", None)), (3, "FIXED", ("FIXED", 5))],
)
def test_files_with_embers_old_threads_setting_load_and_keep_it(
    ember_engine, tmp_path, legacy, mode_before, expected
) -> None:
    """Ember's own Threads (0 = all cores) was replaced by Blender's render threads. A file
    saved with it still loads; a fixed count moves to Blender's setting once, unless the file
    already fixed Blender's own (5 here), and the stale value is dropped."""
    ember_engine.render.threads_mode, ember_engine.render.threads = mode_before, 5
    ember_engine.ember["threads"] = legacy  # what the removed IntProperty stored
    path = tmp_path / "old.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene = bpy.context.scene
    assert "threads" not in scene.ember.keys()
    mode, threads = expected
    assert scene.render.threads_mode == mode
    if threads is not None:
        assert scene.render.threads == threads
    assert properties.render_settings(scene).threads == scene.render.threads


# ---- F12 -----------------------------------------------------------------------------------
def test_f12_render_matches_the_kernel_within_noise(ember_engine, tmp_path) -> None:
    size, spp = 24, 16
    scene = cornell_box.build(resolution=size, samples=spp)
    assert scene.render.engine == "EMBER"
    image = render_still(scene, tmp_path / "f12")
    assert image.shape == (size, size, 4)
    assert np.isfinite(image).all()
    assert image[..., :3].max() > 0 and np.all(image[..., 3] == 1.0)
    assert final.last_stats["samples_per_pixel"] == spp and not final.last_stats["cancelled"]
    # Same scene straight through the kernel, another seed: image means agree within noise.
    film = render(scenes.cornell_box(resolution=size), RenderSettings(samples=spp, seed=99))
    sigma = np.sqrt(2 * film.variance().sum(axis=(0, 1))) / size**2
    z = (image[..., :3].mean(axis=(0, 1)) - film.mean().mean(axis=(0, 1))) / sigma
    assert np.all(np.abs(z) < 4.5), z


def test_png_output_through_the_view_transform(ember_engine, tmp_path) -> None:
    scene = cornell_box.build(resolution=16, samples=4)
    image = render_still(scene, tmp_path / "still", "PNG")
    assert image.shape[:2] == (16, 16) and image[..., :3].max() > 0.2


def test_strategies_and_heuristics_render(ember_engine, tmp_path) -> None:
    """Every enum value reaches the kernel (a wrong mapping raises in RenderSettings)."""
    scene = cornell_box.build(resolution=8, samples=2)
    for strategy in ("MIS", "NEE", "BSDF"):
        for heuristic in ("POWER", "BALANCE"):
            scene.ember.strategy, scene.ember.heuristic = strategy, heuristic
            bpy.ops.render.render()
            assert final.last_stats["samples_per_pixel"] == 2, (strategy, heuristic)


# ---- errors and warnings -------------------------------------------------------------------
ERROR_SCRIPT = textwrap.dedent(
    """
    import bpy, ember
    from ember.examples import cornell_box
    ember.register()
    scene = cornell_box.build(resolution=8, samples=1)
    scene.camera.data.clip_start, scene.camera.data.clip_end = 5.0, 1.0  # Blender allows it
    scene.render.filepath = {path!r}
    try:
        bpy.ops.render.render(write_still=True)
    except RuntimeError as exc:
        print("RAISED:", exc)
    """
)


def test_scene_error_raises_runtime_error_without_crashing(tmp_path) -> None:
    """A scene the kernel rejects (an empty clip range, which Blender accepts) reaches the user
    through self.report({'ERROR'}), which makes render.render raise; the result is still
    merged, so write_still does not segfault (exit 139). In a subprocess, so a
    crash cannot take the test run with it."""
    script = ERROR_SCRIPT.format(path=str(tmp_path / "out"))
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stdout + out.stderr
    raised = [line for line in out.stdout.splitlines() if line.startswith("RAISED:")]
    assert raised and "Ember: camera: clip range" in raised[0], out.stdout


def test_internal_error_is_reported_not_swallowed(ember_engine, monkeypatch) -> None:
    """Blender prints and swallows exceptions from render(); Ember reports them instead."""

    def broken_export(*args, **kwargs):
        raise ZeroDivisionError("simulated exporter bug")

    monkeypatch.setattr(final, "export_scene", broken_export)
    cornell_box.build(resolution=8, samples=1)
    with pytest.raises(RuntimeError, match="internal error: ZeroDivisionError: simulated"):
        bpy.ops.render.render()


def test_unsupported_node_warns_once_over_view_layers(ember_engine, capfd) -> None:
    scene = cornell_box.build(resolution=8, samples=1)
    tree = bpy.data.materials["white"].node_tree
    node = tree.nodes.new("ShaderNodeBsdfToon")  # a node Ember approximates
    tree.links.new(node.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
    scene.view_layers.new("Second")
    capfd.readouterr()
    bpy.ops.render.render()
    printed = capfd.readouterr().out.splitlines()
    warnings = [line for line in printed if line.startswith("Warning: Ember:")]
    assert len(warnings) == 1, printed
    assert "Toon BSDF" in warnings[0] and "white" in warnings[0], warnings


WARNING_ORDER_SCRIPT = textwrap.dedent(
    """
    import bpy, ember
    from ember.examples import cornell_box
    ember.register()
    scene = cornell_box.build(resolution=8, samples=1)
    tree = bpy.data.materials["white"].node_tree
    toon = tree.nodes.new("ShaderNodeBsdfToon")
    tree.links.new(toon.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
    scene.render.filepath = {path!r}
    bpy.ops.render.render(write_still=True)
    """
)


def test_warnings_are_printed_before_blenders_saved_line(tmp_path) -> None:
    """Blender prints an engine's reports when the render operator returns, after "Saved:";
    Ember prints its warnings while rendering, so a log reads in order. A fresh process:
    Blender's own lines go to the file descriptor, not through pytest's capture."""
    script = WARNING_ORDER_SCRIPT.format(path=str(tmp_path / "out"))
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    warned = [i for i, line in enumerate(lines) if line.startswith("Warning: Ember:")]
    saved = [i for i, line in enumerate(lines) if "Saved:" in line]
    assert len(warned) == 1 and "Toon BSDF" in lines[warned[0]], lines
    assert len(saved) == 1 and warned[0] < saved[0], lines


# ---- tooltips ------------------------------------------------------------------------------
# Cycles' tooltips are a line or two; Blender wraps them at about 60-70 characters a line.
TOOLTIP_MAX_CHARS = 130
SETTINGS_DOC = Path(__file__).resolve().parents[2] / "docs" / "settings.md"


def ember_properties():
    """The RNA property of every setting Ember defines."""
    groups = (
        properties.EmberSceneSettings,
        properties.EmberViewLayerSettings,
        properties.EmberWorldSettings,
    )
    for group in groups:
        for prop in group.bl_rna.properties:
            if prop.identifier not in ("rna_type", "name"):
                yield prop


def test_tooltips_are_short_and_every_setting_is_documented(ember_engine) -> None:
    doc = SETTINGS_DOC.read_text()
    for prop in ember_properties():
        texts = [prop.description]
        if prop.type == "ENUM":
            texts += [item.description for item in prop.enum_items]
        for text in texts:
            assert text and len(text) <= TOOLTIP_MAX_CHARS, (prop.identifier, len(text), text)
            assert text.count(". ") <= 1, (prop.identifier, text)  # at most two sentences
        # The docs page names every setting, by its label and its Python name.
        assert f"**{prop.name}** (`{prop.identifier}`" in doc, prop.identifier
        if prop.type == "ENUM":
            for item in prop.enum_items:
                assert f"*{item.name}*" in doc, (prop.identifier, item.name)


# ---- panels --------------------------------------------------------------------------------
class RecordingLayout:
    """Stands in for UILayout (none exists without a window): records every prop() drawn and
    fails on a property the data does not have, which Blender would only print at draw time."""

    def __init__(self, drawn: list) -> None:
        self.drawn = drawn
        self.use_property_split = self.use_property_decorate = False
        self.active = self.enabled = True

    def prop(self, data, name: str, **kwargs) -> None:
        assert name in data.bl_rna.properties, f"{data.bl_rna.identifier}.{name}"
        self.drawn.append(name)

    def column(self, **kwargs) -> RecordingLayout:
        return self

    row = column


def test_ember_panels_draw_existing_properties(ember_engine) -> None:
    drawn: list[str] = []
    import bpy

    context = SimpleNamespace(
        engine="EMBER",
        scene=ember_engine,
        view_layer=ember_engine.view_layers[0],
        world=bpy.data.worlds.new("World"),
    )
    for panel_class in ui.CLASSES:
        assert panel_class.poll(context)
        # draw() only uses self.layout: call it on a stand-in (a Panel needs a window).
        stand_in = SimpleNamespace(layout=RecordingLayout(drawn))
        panel_class.draw(stand_in, context)
        if hasattr(panel_class, "draw_header"):  # a checkbox in the panel's header
            panel_class.draw_header(stand_in, context)
    names = set(properties.EmberSceneSettings.__annotations__)
    names |= set(properties.EmberViewLayerSettings.__annotations__)
    names |= set(properties.EmberWorldSettings.__annotations__)
    assert names <= set(drawn), names - set(drawn)  # every setting is reachable in the UI
    assert {"film_transparent", "use_pass_z", "use_pass_normal", "use_pass_noise"} <= set(drawn)
    assert {"threads_mode", "threads"} <= set(drawn)  # Blender's own, in Performance > Threads
    context.engine = "CYCLES"
    assert not any(panel_class.poll(context) for panel_class in ui.CLASSES)
