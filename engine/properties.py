"""Ember's settings on Blender datablocks: `scene.ember` (EmberSceneSettings) and
`view_layer.ember` (EmberViewLayerSettings: Ember's own passes).

One PropertyGroup per datablock, as Cycles does. Tooltips say what each setting trades: time
against noise, or bias against speed. `render_settings()` maps them onto the kernel's
RenderSettings; it is the only place that knows both sides.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty

from ..kernel import RenderSettings

STRATEGIES = (
    (
        "MIS",
        "Multiple Importance",
        "Combine light sampling and BSDF sampling with multiple importance sampling (Veach 1997, "
        "ch. 9). Robust for small and large lights alike; each bounce costs one shadow ray more "
        "than BSDF sampling",
    ),
    (
        "NEE",
        "Light Sampling",
        "Sample only the lights (next-event estimation). Low noise under small lights, but noisy "
        "under large lights (such as a ceiling-sized panel). For comparison and measurement",
    ),
    (
        "BSDF",
        "BSDF Sampling",
        "Only follow BSDF rays and count the emitters they hit (point and sun lights are still "
        "sampled: no ray can hit them). Cheapest per sample, very noisy under small lights. For "
        "comparison and measurement",
    ),
)

HEURISTICS = (
    (
        "POWER",
        "Power",
        "Power heuristic with exponent Beta (Veach's recommendation, Beta = 2): leans towards "
        "whichever technique is locally better, usually the lower-noise choice",
    ),
    (
        "BALANCE",
        "Balance",
        "Balance heuristic (the power heuristic with Beta = 1): weights proportional to each "
        "technique's pdf. Provably never much worse than the best single technique",
    ),
)


class EmberSceneSettings(bpy.types.PropertyGroup):
    """Render settings of one scene (`scene.ember`)."""

    samples: IntProperty(
        name="Samples",
        description=(
            "Samples per pixel. Noise (standard error) falls as 1/sqrt(samples): four times the "
            "samples halve the noise and take four times as long. With a Noise Target this is "
            "the most any pixel gets"
        ),
        default=64,
        min=1,
        soft_max=4096,
    )
    time_limit: FloatProperty(
        name="Time Limit",
        description=(
            "Stop tracing after this many seconds even if samples remain (0 = no limit). The "
            "stopped image is unbiased, only noisier; batches still tracing at the limit are "
            "dropped, so the render ends within a fraction of a second of it (scene export and "
            "preparation come before the clock starts)"
        ),
        default=0.0,
        min=0.0,
        soft_max=3600.0,
        subtype="TIME_ABSOLUTE",
        unit="TIME_ABSOLUTE",
    )
    noise_target: FloatProperty(
        name="Noise Target",
        description=(
            "Stop when the image's estimated relative error (relative RMSE: noise divided by "
            "brightness, over the whole image; 0.02 = 2%) reaches this (0 = off). Samples then "
            "go adaptively where the noise is still high, and Samples becomes the per-pixel "
            "maximum. Lower targets look cleaner and take longer: halving the target takes "
            "about four times the samples. The status line shows the current estimate. The "
            "image stays unbiased: a pixel's share is decided from its neighbours' samples, "
            "never from its own"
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
            "With a Noise Target: samples every pixel gets before the first adaptive decision "
            "(at most Samples). More make the noise estimate that guides sampling more "
            "reliable, so fewer noisy pixels are missed, but leave less to save on easy ones"
        ),
        default=16,
        min=4,
        soft_max=256,
    )
    seed: IntProperty(
        name="Seed",
        description=(
            "Seed of the random numbers. The same seed and settings give the same image whatever "
            "the thread count or batch size; another seed gives another, equally valid noise "
            "pattern"
        ),
        default=0,
        min=0,
    )
    use_animated_seed: BoolProperty(
        name="Animated Seed",
        description=(
            "Add the frame number to the seed, so noise changes from frame to frame instead of "
            "staying fixed on the image (better for animations that will be denoised or viewed "
            "in motion)"
        ),
        default=False,
    )
    max_bounces: IntProperty(
        name="Max Bounces",
        description=(
            "Reflections after the first hit, counted as in Cycles (0 = direct light only). "
            "Fewer bounces render faster but lose the indirect light beyond the limit, which "
            "darkens the image (a bias, not noise)"
        ),
        default=8,
        min=0,
        soft_max=64,
        max=1024,
    )
    use_russian_roulette: BoolProperty(
        name="Russian Roulette",
        description=(
            "End low-contribution paths at random after a few bounces and reweight the "
            "survivors, so the mean is unchanged (unbiased). Each sample is cheaper, at the cost "
            "of slightly more noise per sample"
        ),
        default=True,
    )
    strategy: EnumProperty(
        name="Strategy",
        description="How each bounce finds light",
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
        description=(
            "Exponent of the power heuristic. 1 equals the balance heuristic; 2 is Veach's "
            "choice; larger values approach picking the single best technique per sample"
        ),
        default=2.0,
        min=0.1,
        max=16.0,
        soft_min=1.0,
        soft_max=4.0,
    )
    batch_size: IntProperty(
        name="Batch Size",
        description=(
            "Paths traced together (about 1 kB of memory each, per thread). Larger batches "
            "amortise per-batch overhead (adding a batch to the image costs about the same "
            "whatever its size); smaller ones refresh the image sooner and use less memory. "
            "Cancelling does not wait for a batch. The image does not depend on it"
        ),
        default=1 << 16,
        min=1024,
        soft_max=1 << 20,
        max=1 << 24,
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
            "Per-pixel standard error of the Combined colour (RGB, same units): how far each "
            "pixel's value is likely to be from the converged image, one sigma. Shows where "
            "the noise is; four times the samples halve it"
        ),
        default=False,
        update=_update_render_passes,
    )


def render_threads(render) -> int:
    """Blender's own render threads (Render Properties > Performance > Threads), which
    `blender -t N` sets: `render.threads` is the fixed count in FIXED mode and the detected
    (or -t) count in AUTO mode."""
    return max(1, int(render.threads))


def render_settings(scene, frame: int = 0) -> RenderSettings:
    """The kernel's RenderSettings for `scene.ember` at `frame` (the frame only moves the seed,
    and only with use_animated_seed), with Blender's render threads."""
    props = scene.ember
    seed = props.seed + (frame if props.use_animated_seed else 0)
    return RenderSettings(
        samples=props.samples,
        max_bounces=props.max_bounces,
        strategy=props.strategy.lower(),
        heuristic=props.heuristic.lower(),
        beta=props.beta,
        seed=max(seed, 0),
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


CLASSES = (EmberSceneSettings, EmberViewLayerSettings)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.ember = PointerProperty(type=EmberSceneSettings, name="Ember")
    bpy.types.ViewLayer.ember = PointerProperty(type=EmberViewLayerSettings, name="Ember")
    bpy.app.handlers.load_post.append(move_legacy_threads)


def unregister() -> None:
    if move_legacy_threads in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(move_legacy_threads)
    del bpy.types.ViewLayer.ember
    del bpy.types.Scene.ember
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
