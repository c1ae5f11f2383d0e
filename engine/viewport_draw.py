"""Drawing the Rendered viewport's image with Blender's gpu module, as Blender's RenderEngine
template does: a GPUTexture of the image, drawn over the region with the image shader while the
engine's display-space shader (view transform, look, exposure) is bound.

`gpu` is imported inside the functions only: in background mode (`blender -b`, the bpy module)
there is no GPU context unless `gpu.init()` made one, and nothing here runs there anyway.
"""

from __future__ import annotations

from .viewport_session import ViewImage


class ImageDrawer:
    """Holds the texture of the last image drawn; uploads a new one only when it changed."""

    def __init__(self) -> None:
        self.texture = None
        self.version: int | None = None

    def draw(self, image: ViewImage, width: int, height: int) -> None:
        """Draw `image` over (0, 0)-(width, height) of the bound framebuffer, in the region's
        pixel coordinates; a coarse image is stretched over the whole region."""
        import gpu
        from gpu_extras.presets import draw_texture_2d

        if image.version != self.version:
            rows, cols = image.pixels.shape[:2]
            # float32 keeps radiance above half-float range (65504) finite.
            data = gpu.types.Buffer("FLOAT", rows * cols * 4, image.pixels.reshape(-1))
            self.texture = gpu.types.GPUTexture((cols, rows), format="RGBA32F", data=data)
            self.version = image.version
        draw_texture_2d(self.texture, (0, 0), width, height)


def draw(engine, drawer: ImageDrawer, image: ViewImage, scene, width: int, height: int) -> None:
    """view_draw's drawing: premultiplied alpha over the viewport, through the scene's colour
    management (bind_display_space_shader), as Blender's RenderEngine template draws."""
    import gpu

    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(scene)
    try:
        drawer.draw(image, width, height)
    finally:
        engine.unbind_display_space_shader()
        gpu.state.blend_set("NONE")
