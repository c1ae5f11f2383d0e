"""EmberRenderEngine: Blender's entry point. A thin class: flags, then delegation.

Final renders and preview thumbnails go to engine/final.py, the Rendered viewport to
engine/viewport.py, pass declarations to engine/result.py.
"""

from __future__ import annotations

import bpy

from . import final, result, viewport


class EmberRenderEngine(bpy.types.RenderEngine):
    bl_idname = "EMBER"
    bl_label = "Ember"
    # Material, light and world thumbnails render with Ember, with preview settings (final.py).
    bl_use_preview = True
    # Run Blender's compositor and sequencer on Ember's result. The default is already on
    # (whatever the docs say), but a render engine should say so itself.
    bl_use_postprocess = True
    # False: show the Cycles/EEVEE shader nodes (Principled, Diffuse, Emission...) that Ember's
    # exporter reads. The default True would hide them for a custom node system.
    bl_use_shading_nodes_custom = False
    # Material Preview shading in the viewport uses EEVEE, as for Cycles; Rendered shading is
    # Ember's (view_update / view_draw).
    bl_use_eevee_viewport = True

    def __init__(self, *args, **kwargs) -> None:
        # RenderEngine needs its own __init__ called with Blender's arguments: without
        # it every render fails with a TypeError while bpy.ops.render.render() still FINISHES.
        super().__init__(*args, **kwargs)
        # One engine instance renders every view layer of a frame: warn once per message.
        self.reported_warnings: set[str] = set()
        self.ember_viewport: viewport.ViewportState | None = None  # made by the first view_update

    def __del__(self) -> None:
        # Blender frees the engine when Rendered shading ends or the viewport closes: stop the
        # viewport's threads (Cycles frees its session here too).
        try:
            viewport.free(self)
        except ReferenceError:
            pass  # the Blender side is already gone, and with it any viewport state

    def render(self, depsgraph) -> None:
        final.render(self, depsgraph)

    def view_update(self, context, depsgraph) -> None:
        viewport.view_update(self, context, depsgraph)

    def view_draw(self, context, depsgraph) -> None:
        viewport.view_draw(self, context, depsgraph)

    def update_render_passes(self, scene=None, renderlayer=None) -> None:
        result.register_passes(self, scene, renderlayer)

    def warn_once(self, message: str) -> None:
        """One warning per distinct message and render. In the UI it goes to the status bar
        and the Info log through report(). In background mode (`blender -b`, the bpy module)
        Blender prints an engine's reports only when the render operator returns, after its
        "Saved:" line, so it is printed now instead, in the same "Warning: " form."""
        if message in self.reported_warnings:
            return
        self.reported_warnings.add(message)
        if bpy.app.background:
            print(f"Warning: {message}", flush=True)
        else:
            self.report({"WARNING"}, message)


def register() -> None:
    bpy.utils.register_class(EmberRenderEngine)


def unregister() -> None:
    bpy.utils.unregister_class(EmberRenderEngine)
