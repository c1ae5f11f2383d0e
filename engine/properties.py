"""Ember's settings on Blender datablocks: `scene.ember` (EmberSceneSettings) and
`view_layer.ember` (EmberViewLayerSettings: Ember's own passes).

One PropertyGroup per datablock, as Cycles does. Tooltips say in a line or two what each setting
trades (time against noise, or bias against speed); docs/settings.md says how and why.
`render_settings()` maps them onto the kernel's RenderSettings; it is the only place that knows
both sides.
"""

from __future__ import annotations

from dataclasses import replace

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..kernel import RenderSettings
from ..kernel.settings import BOUNCE_LIMITS

# Tooltips are one or two short lines, as Cycles' are; docs/settings.md has the details.
STRATEGIES = (
    (
        "MIS",
        "Multiple Importance",
        "Light and BSDF sampling combined: robust under small and large lights",
    ),
    ("NEE", "Light Sampling", "Sample only the lights: noisy under large lights. For comparison"),
    (
        "BSDF",
        "BSDF Sampling",
        "Follow only BSDF rays: very noisy under small lights. For comparison",
    ),
)

PATTERNS = (
    (
        "SOBOL",
        "Sobol",
        "Owen-scrambled Sobol: stratified samples, less noise per sample (Cycles' default kind)",
    ),
    (
        "INDEPENDENT",
        "Independent",
        "Independent random samples: more noise; the Noise pass and estimate are then exact",
    ),
)

PIXEL_FILTERS = (
    ("BOX", "Box", "Each sample lands uniformly within its pixel: sharpest, most aliased"),
    ("GAUSSIAN", "Gaussian", "A Gaussian bell: smooth, slightly soft"),
    (
        "BLACKMAN_HARRIS",
        "Blackman-Harris",
        "Cycles' default: smooth edges, little blur",
    ),
)

# As Cycles' denoising_input_passes and denoising_prefilter (the same identifiers and defaults).
DENOISING_INPUT_PASSES = (
    ("RGB", "None", "Denoise the colour alone: fast to trace, blurs texture and fine edges"),
    ("RGB_ALBEDO", "Albedo", "Guide the denoiser by the albedo of the first diffuse surface"),
    (
        "RGB_ALBEDO_NORMAL",
        "Albedo and Normal",
        "Guide the denoiser by the albedo and normal of the first diffuse surface: keeps the most",
    ),
)

DENOISING_PREFILTERS = (
    ("NONE", "None", "Trust the guides as noise-free: best when they have no noise"),
    ("FAST", "Fast", "Let the denoiser expect noisy guides: quicker, a little less detail"),
    (
        "ACCURATE",
        "Accurate",
        "Denoise the guides first, then the image: the most detail, takes a little longer",
    ),
)

HEURISTICS = (
    ("POWER", "Power", "Weights proportional to pdf to the power Beta (Veach's choice: 2)"),
    ("BALANCE", "Balance", "Weights proportional to each technique's pdf (Power, Beta = 1)"),
)


class EmberSceneSettings(bpy.types.PropertyGroup):
    """Render settings of one scene (`scene.ember`)."""

    samples: IntProperty(
        name="Samples",
        description=(
            "Samples per pixel; with a Noise Target, the most any pixel gets. Four times "
            "the samples halve the noise"
        ),
        default=64,
        min=1,
        soft_max=4096,
    )
    viewport_samples: IntProperty(
        name="Viewport Samples",
        description="Samples per pixel of the Rendered viewport, after its coarse first images",
        default=32,
        min=1,
        soft_max=4096,
    )
    time_limit: FloatProperty(
        name="Time Limit",
        description="Stop tracing after this many seconds, even if samples remain (0 = no limit)",
        default=0.0,
        min=0.0,
        soft_max=3600.0,
        subtype="TIME_ABSOLUTE",
        unit="TIME_ABSOLUTE",
    )
    noise_target: FloatProperty(
        name="Noise Target",
        description=(
            "Stop when the image's estimated relative error reaches this (0.02 = 2%; 0 = "
            "off). Samples then go where they lower the error most"
        ),
        default=0.0,
        min=0.0,
        max=1.0,
        soft_max=0.2,
        step=0.1,
        precision=3,
    )
    adaptive_min_samples: IntProperty(
        name="Min Samples",
        description=(
            "With a Noise Target: samples every pixel gets before adaptive sampling "
            "decides where the rest go"
        ),
        default=16,
        min=4,
        soft_max=256,
    )
    seed: IntProperty(
        name="Seed",
        description=(
            "Seed of the random numbers: another seed gives another, equally valid noise pattern"
        ),
        default=0,
        min=0,
    )
    sampling_pattern: EnumProperty(
        name="Pattern",
        description="Where in each pixel and direction samples go",
        items=PATTERNS,
        default="SOBOL",
    )
    pixel_filter_type: EnumProperty(
        name="Pixel Filter",
        description="How samples around a pixel make its value (as Cycles' Film > Pixel Filter)",
        items=PIXEL_FILTERS,
        default="BLACKMAN_HARRIS",
    )
    filter_width: FloatProperty(
        name="Width",
        description="Pixel filter width in pixels: smaller is crisper, larger softer",
        default=1.5,
        min=0.01,
        max=10.0,
        soft_max=3.0,
        subtype="PIXEL",
    )
    use_animated_seed: BoolProperty(
        name="Animated Seed",
        description=(
            "Add the frame number to the seed, so the noise pattern changes from frame to frame"
        ),
        default=False,
    )
    max_bounces: IntProperty(
        name="Max Bounces",
        description=(
            "Total bounces after the first hit, counted as in Cycles (0 = direct light "
            "only). Fewer: faster but darker"
        ),
        default=12,
        min=0,
        soft_max=64,
        max=1024,
    )
    diffuse_bounces: IntProperty(
        name="Diffuse",
        description="Diffuse reflections allowed, within Max Bounces (Cycles' default 4)",
        default=4,
        min=0,
        soft_max=64,
        max=1024,
    )
    glossy_bounces: IntProperty(
        name="Glossy",
        description="Glossy and mirror reflections allowed, within Max Bounces",
        default=4,
        min=0,
        soft_max=64,
        max=1024,
    )
    transmission_bounces: IntProperty(
        name="Transmission",
        description="Refractions and translucent passes allowed, within Max Bounces",
        default=12,
        min=0,
        soft_max=64,
        max=1024,
    )
    transparent_max_bounces: IntProperty(
        name="Transparent",
        description=(
            "Passes through transparent surfaces, counted apart from the others. Too few "
            "show stacked cut-outs as black"
        ),
        default=8,
        min=0,
        soft_max=64,
        max=1024,
    )
    use_russian_roulette: BoolProperty(
        name="Russian Roulette",
        description=(
            "End dim paths at random and reweight the others: cheaper samples, the same "
            "mean, a little more noise"
        ),
        default=True,
    )
    clamp_direct: FloatProperty(
        name="Direct Light",
        description=(
            "Limit the direct light of each sample (0 = off). Biased: fewer fireflies, less light"
        ),
        default=0.0,
        min=0.0,
        soft_max=100.0,
    )
    clamp_indirect: FloatProperty(
        name="Indirect Light",
        description=(
            "Limit the indirect light of each sample (0 = off). Biased: fewer fireflies, less light"
        ),
        default=10.0,
        min=0.0,
        soft_max=100.0,
    )
    strategy: EnumProperty(
        name="Strategy",
        description="How each bounce finds light (Multiple Importance is the robust choice)",
        items=STRATEGIES,
        default="MIS",
    )
    heuristic: EnumProperty(
        name="Heuristic",
        description="How Multiple Importance weights its two techniques",
        items=HEURISTICS,
        default="POWER",
    )
    beta: FloatProperty(
        name="Beta",
        description="Exponent of the Power heuristic: 1 = Balance, 2 = Veach's choice",
        default=2.0,
        min=0.1,
        max=16.0,
        soft_min=1.0,
        soft_max=4.0,
    )
    batch_size: IntProperty(
        name="Batch Size",
        description=(
            "Paths traced together, about 0.2 kB each, per thread. Larger: less overhead; "
            "smaller: sooner refresh, less memory"
        ),
        default=1 << 16,
        min=1024,
        soft_max=1 << 20,
        max=1 << 24,
    )
    # Cycles' Performance > Memory > Tile Size: the same name, default and range.
    tile_size: IntProperty(
        name="Tile Size",
        description=(
            "Render in square tiles of this many pixels a side: memory grows with the tile, "
            "not the image. The image does not depend on it"
        ),
        default=2048,
        min=8,
        max=8192,
    )
    # Cycles' Render > Sampling > Denoise, with its default for final renders: on.
    use_denoising: BoolProperty(
        name="Denoise",
        description=(
            "Denoise the final render with Open Image Denoise. The Noise pass still describes "
            "the raw image"
        ),
        default=True,
    )
    denoising_input_passes: EnumProperty(
        name="Passes",
        description="What guides the denoiser besides the noisy colour",
        items=DENOISING_INPUT_PASSES,
        default="RGB_ALBEDO_NORMAL",
    )
    denoising_prefilter: EnumProperty(
        name="Prefilter",
        description="How the noise of the guiding passes is handled",
        items=DENOISING_PREFILTERS,
        default="ACCURATE",
    )
    scheduler: StringProperty(
        name="Scheduler",
        description=(
            "Render on a Dask cluster: tcp://HOST:PORT of its scheduler, or local:N for N "
            "worker processes here (empty = this process)"
        ),
        default="",
    )


def _update_render_passes(self, context) -> None:
    """A pass switched on or off: let Blender ask the engine for its passes again, so the
    compositor's Render Layers node gains or loses the socket (as Cycles' pass toggles do).
    The owning view layer is looked up, not taken from the context: scripts set any layer."""
    for view_layer in self.id_data.view_layers:
        if view_layer.ember.as_pointer() == self.as_pointer():
            view_layer.update_render_passes()


class EmberViewLayerSettings(bpy.types.PropertyGroup):
    """Ember's passes of one view layer (`view_layer.ember`); Blender's own cover the rest."""

    use_pass_noise: BoolProperty(
        name="Noise",
        description=(
            "Per-pixel standard error of Combined, in its units: where the image is still noisy"
        ),
        default=False,
        update=_update_render_passes,
    )
    use_pass_denoising_data: BoolProperty(
        name="Denoising Data",
        description=(
            "Denoising Albedo and Denoising Normal passes, for denoising in the compositor"
        ),
        default=False,
        update=_update_render_passes,
    )


class EmberWorldSettings(bpy.types.PropertyGroup):
    """Ember's settings of one world (`world.ember`)."""

    map_resolution: IntProperty(
        name="Map Resolution",
        description=(
            "Width of the map a Sky Texture or other world graph is rendered to before it "
            "lights the scene"
        ),
        default=1024,
        min=64,
        soft_max=4096,
        max=16384,
    )


def render_threads(render) -> int:
    """Blender's own render threads (Render Properties > Performance > Threads), which
    `blender -t N` sets: `render.threads` is the fixed count in FIXED mode and the detected
    (or -t) count in AUTO mode."""
    return max(1, int(render.threads))


# Material, light and world thumbnails (32 and 128 px): few samples and bounces and small
# batches, so a 128 px thumbnail takes well under a second on two cores and refreshes as it goes.
PREVIEW_SAMPLES = 16
PREVIEW_MAX_BOUNCES = 2
PREVIEW_BATCH_SIZE = 1 << 14


def preview_settings(scene) -> RenderSettings:
    """The kernel's RenderSettings for a preview thumbnail: fixed ones, not the scene's (the
    preview scene is Blender's own, whatever the user's render settings are)."""
    return RenderSettings(
        samples=PREVIEW_SAMPLES,
        max_bounces=PREVIEW_MAX_BOUNCES,
        batch_size=PREVIEW_BATCH_SIZE,
        threads=render_threads(scene.render),
        workers="threads",  # a thumbnail cannot wait for worker processes to start
    )


def viewport_settings(scene) -> RenderSettings:
    """The scene's settings for the Rendered viewport: its own sample count, no time limit and
    no noise target (the viewport refines until Viewport Samples; a new view restarts it)."""
    settings = render_settings(scene, scene.frame_current)
    # Threads: the view's renders share one prepared scene and restart on every edit, which
    # worker processes (each with its own copy of the scene) would have to rebuild.
    return replace(
        settings,
        samples=scene.ember.viewport_samples,
        time_limit=0.0,
        noise_target=0.0,
        workers="threads",
    )


def viewport_pixel_size(render, preferences) -> int:
    """Blender's viewport Pixel Size (render.preview_pixel_size, shown under Performance):
    screen pixels per rendered pixel; Automatic follows the interface's resolution scale."""
    if render.preview_pixel_size == "AUTO":
        return max(1, round(preferences.system.pixel_size))
    return int(render.preview_pixel_size)


def render_settings(scene, frame: int = 0) -> RenderSettings:
    """The kernel's RenderSettings for `scene.ember` at `frame` (the frame only moves the seed,
    and only with use_animated_seed), with Blender's render threads."""
    props = scene.ember
    seed = props.seed + (frame if props.use_animated_seed else 0)
    return RenderSettings(
        samples=props.samples,
        **{name: getattr(props, name) for name in BOUNCE_LIMITS},
        strategy=props.strategy.lower(),
        heuristic=props.heuristic.lower(),
        mis_power=props.beta,
        seed=max(seed, 0),
        sampler=props.sampling_pattern.lower(),
        pixel_filter=props.pixel_filter_type.lower(),
        filter_width=props.filter_width,
        clamp_direct=props.clamp_direct,
        clamp_indirect=props.clamp_indirect,
        russian_roulette=props.use_russian_roulette,
        batch_size=props.batch_size,
        threads=render_threads(scene.render),
        time_limit=props.time_limit,
        noise_target=props.noise_target,
        adaptive_min_samples=props.adaptive_min_samples,
    )


@bpy.app.handlers.persistent
def move_legacy_threads(*args) -> None:
    """Files saved before Ember used Blender's render threads keep Ember's old Threads value
    (0 = all cores) in scene.ember; the setting is gone, so the value is moved once, on load:
    a fixed count becomes Blender's fixed thread count, unless the file already fixed Blender's
    own. A load_post handler, so nothing changes while rendering."""
    for scene in bpy.data.scenes:
        group = scene.ember  # its stored values include those no property defines any more
        if "threads" not in group.keys():
            continue
        threads = int(group["threads"])
        del group["threads"]
        if threads > 0 and scene.render.threads_mode == "AUTO":
            scene.render.threads_mode, scene.render.threads = "FIXED", threads
            print(
                f"Ember: scene '{scene.name}': Ember's own Threads ({threads}) is now Blender's "
                "Performance > Threads (fixed)",
                flush=True,
            )


CLASSES = (EmberSceneSettings, EmberViewLayerSettings, EmberWorldSettings)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.ember = PointerProperty(type=EmberSceneSettings, name="Ember")
    bpy.types.ViewLayer.ember = PointerProperty(type=EmberViewLayerSettings, name="Ember")
    bpy.types.World.ember = PointerProperty(type=EmberWorldSettings, name="Ember")
    bpy.app.handlers.load_post.append(move_legacy_threads)


def unregister() -> None:
    if move_legacy_threads in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(move_legacy_threads)
    del bpy.types.World.ember
    del bpy.types.ViewLayer.ember
    del bpy.types.Scene.ember
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
