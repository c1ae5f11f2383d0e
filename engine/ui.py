"""Ember's panels, and Ember's opt-in to the built-in panels that apply to it.

Ember's own settings (scene.ember) get Render Properties panels; its passes get a View Layer
panel. Built-in panels show for an engine listed in their COMPAT_ENGINES: Ember joins the
generic set (the panels marked 'BLENDER_RENDER': output, format, colour management, camera
lens, object visibility, light preview...), as Cycles and Blender's render-engine template do,
minus the ones that do not apply, plus the EEVEE panels for data Ember reads (material and world
surface, light settings, camera depth of field) and the material preview.
"""

from __future__ import annotations

import bpy

ENGINE = "EMBER"

# Generic panels that do not apply: the light panels that only show the light type
# (DATA_PT_EEVEE_light below shows it with the values Ember reads).
EXCLUDED_GENERIC_PANELS = frozenset({"DATA_PT_light", "NODE_DATA_PT_light"})
# EEVEE panels showing exactly the data Ember exports, and the material preview (Ember renders
# the thumbnails: bl_use_preview).
EEVEE_PANELS = frozenset(
    {
        "MATERIAL_PT_preview",
        "EEVEE_MATERIAL_PT_context_material",
        "EEVEE_MATERIAL_PT_surface",
        "EEVEE_WORLD_PT_surface",
        "DATA_PT_EEVEE_light",
        "NODE_DATA_PT_EEVEE_light",
        "DATA_PT_camera_dof",
        "DATA_PT_camera_dof_aperture",
    }
)


def split(layout):
    """`layout` in Blender's property-split style, without animation dots (as Cycles' panels)."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


class EmberPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"
    COMPAT_ENGINES = {ENGINE}

    @classmethod
    def poll(cls, context) -> bool:
        return context.engine in cls.COMPAT_ENGINES


class EMBER_RENDER_PT_sampling(EmberPanel, bpy.types.Panel):
    bl_label = "Sampling"

    def draw(self, context) -> None:
        layout = split(self.layout)
        props = context.scene.ember
        adaptive = props.noise_target > 0
        # As Cycles' Sampling panel: the noise target, its minimum, then the limits; with a
        # target the sample count is a per-pixel maximum, so it says so.
        col = layout.column(align=True)
        col.prop(props, "noise_target")
        sub = col.column(align=True)
        sub.active = adaptive
        sub.prop(props, "adaptive_min_samples")
        col = layout.column(align=True)
        col.prop(props, "samples", text="Max Samples" if adaptive else "Samples")
        col.prop(props, "time_limit")
        layout.prop(props, "viewport_samples")
        col = layout.column(align=True)
        col.prop(props, "seed")
        col.prop(props, "use_animated_seed")
        col.prop(props, "sampling_pattern")


class EMBER_RENDER_PT_sampling_denoise(EmberPanel, bpy.types.Panel):
    """Final-render denoising, where Cycles has its Render > Sampling > Denoise panel."""

    bl_label = "Denoise"
    bl_parent_id = "EMBER_RENDER_PT_sampling"

    def draw_header(self, context) -> None:
        self.layout.prop(context.scene.ember, "use_denoising", text="")

    def draw(self, context) -> None:
        layout = split(self.layout)
        props = context.scene.ember
        col = layout.column()
        col.active = props.use_denoising
        col.prop(props, "denoising_input_passes", text="Passes")
        sub = col.column()
        sub.active = props.use_denoising and props.denoising_input_passes != "RGB"
        sub.prop(props, "denoising_prefilter", text="Prefilter")


class EMBER_RENDER_PT_light_paths(EmberPanel, bpy.types.Panel):
    bl_label = "Light Paths"

    def draw(self, context) -> None:
        layout = split(self.layout)
        props = context.scene.ember
        col = layout.column(align=True)
        col.prop(props, "max_bounces", text="Total")
        for name in ("diffuse_bounces", "glossy_bounces", "transmission_bounces",
                     "transparent_max_bounces"):  # fmt: skip
            col.prop(props, name)
        col = layout.column()
        col.prop(props, "use_russian_roulette")


class EMBER_RENDER_PT_light_paths_clamping(EmberPanel, bpy.types.Panel):
    bl_label = "Clamping"
    bl_parent_id = "EMBER_RENDER_PT_light_paths"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        layout = split(self.layout)
        props = context.scene.ember
        col = layout.column(align=True)
        col.prop(props, "clamp_direct")
        col.prop(props, "clamp_indirect")


class EMBER_RENDER_PT_light_paths_strategy(EmberPanel, bpy.types.Panel):
    """The estimator's research controls: how each bounce finds light."""

    bl_label = "Sampling Strategy"
    bl_parent_id = "EMBER_RENDER_PT_light_paths"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        layout = split(self.layout)
        props = context.scene.ember
        col = layout.column()
        col.prop(props, "strategy")
        sub = col.column()
        sub.active = props.strategy == "MIS"
        sub.prop(props, "heuristic")
        row = sub.row()
        row.active = props.strategy == "MIS" and props.heuristic == "POWER"
        row.prop(props, "beta")


class EMBER_RENDER_PT_film(EmberPanel, bpy.types.Panel):
    bl_label = "Film"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        layout = split(self.layout)
        props = context.scene.ember
        col = layout.column()
        col.prop(props, "pixel_filter_type", text="Pixel Filter")
        sub = col.column()
        sub.active = props.pixel_filter_type != "BOX" or props.filter_width != 1.0
        sub.prop(props, "filter_width")
        col.prop(context.scene.render, "film_transparent", text="Transparent")


class EMBER_RENDER_PT_performance(EmberPanel, bpy.types.Panel):
    bl_label = "Performance"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        pass  # everything is in the sub-panels, as in Cycles


class EMBER_RENDER_PT_performance_threads(EmberPanel, bpy.types.Panel):
    """Blender's own render threads, drawn as Cycles' Performance > Threads panel draws them
    (Blender has no engine-independent panel for them: only Cycles' own draws them)."""

    bl_label = "Threads"
    bl_parent_id = "EMBER_RENDER_PT_performance"

    def draw(self, context) -> None:
        layout = split(self.layout)
        render = context.scene.render
        col = layout.column()
        col.prop(render, "threads_mode")
        sub = col.column(align=True)
        sub.enabled = render.threads_mode == "FIXED"
        sub.prop(render, "threads")


class EMBER_RENDER_PT_performance_memory(EmberPanel, bpy.types.Panel):
    bl_label = "Memory"
    bl_parent_id = "EMBER_RENDER_PT_performance"

    def draw(self, context) -> None:
        layout = split(self.layout)
        layout.prop(context.scene.ember, "batch_size")
        layout.prop(context.scene.ember, "tile_size")  # where Cycles shows its Tile Size


class EMBER_RENDER_PT_performance_distributed(EmberPanel, bpy.types.Panel):
    """Final renders on a Dask cluster (engine/distributed.py)."""

    bl_label = "Distributed"
    bl_parent_id = "EMBER_RENDER_PT_performance"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context) -> None:
        layout = split(self.layout)
        layout.prop(context.scene.ember, "scheduler")


class EMBER_RENDER_PT_performance_viewport(EmberPanel, bpy.types.Panel):
    bl_label = "Viewport"
    bl_parent_id = "EMBER_RENDER_PT_performance"

    def draw(self, context) -> None:
        layout = split(self.layout)
        layout.prop(context.scene.render, "preview_pixel_size", text="Pixel Size")


class EMBER_VIEW_LAYER_PT_passes(EmberPanel, bpy.types.Panel):
    bl_label = "Passes"
    bl_context = "view_layer"

    def draw(self, context) -> None:
        layout = split(self.layout)
        view_layer = context.view_layer
        col = layout.column(heading="Include", align=True)
        col.prop(view_layer, "use_pass_combined")
        col.prop(view_layer, "use_pass_z")
        col.prop(view_layer, "use_pass_normal")
        col.prop(view_layer.ember, "use_pass_noise")
        col.prop(view_layer.ember, "use_pass_denoising_data")


class EMBER_WORLD_PT_settings(EmberPanel, bpy.types.Panel):
    bl_label = "Settings"
    bl_context = "world"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context) -> bool:
        return context.engine in cls.COMPAT_ENGINES and context.world is not None

    def draw(self, context) -> None:
        layout = split(self.layout)
        layout.prop(context.world.ember, "map_resolution")


CLASSES = (
    EMBER_RENDER_PT_sampling,
    EMBER_RENDER_PT_sampling_denoise,
    EMBER_RENDER_PT_light_paths,
    EMBER_RENDER_PT_light_paths_clamping,
    EMBER_RENDER_PT_light_paths_strategy,
    EMBER_RENDER_PT_film,
    EMBER_RENDER_PT_performance,
    EMBER_RENDER_PT_performance_threads,
    EMBER_RENDER_PT_performance_memory,
    EMBER_RENDER_PT_performance_distributed,
    EMBER_RENDER_PT_performance_viewport,
    EMBER_VIEW_LAYER_PT_passes,
    EMBER_WORLD_PT_settings,
)


def _all_panels() -> list[type]:
    """Every registered Panel class (subclasses of subclasses included)."""
    found, todo = [], list(bpy.types.Panel.__subclasses__())
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return found


def builtin_panels() -> list[type]:
    """The built-in panels Ember opts into."""
    chosen = []
    for panel in _all_panels():
        engines = getattr(panel, "COMPAT_ENGINES", None)
        if engines is None or panel in CLASSES:
            continue
        name = panel.__name__
        if ("BLENDER_RENDER" in engines and name not in EXCLUDED_GENERIC_PANELS) or (
            name in EEVEE_PANELS
        ):
            chosen.append(panel)
    return chosen


# The COMPAT_ENGINES sets Ember was added to, so unregister() removes exactly those entries.
_joined: list[set] = []


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    for panel in builtin_panels():
        engines = panel.COMPAT_ENGINES
        # Several panels can share one set through a mixin: add and record it once.
        if ENGINE not in engines:
            engines.add(ENGINE)
            _joined.append(engines)


def unregister() -> None:
    for engines in _joined:
        engines.discard(ENGINE)
    _joined.clear()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
