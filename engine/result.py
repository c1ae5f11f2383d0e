"""Film -> Blender RenderResult passes: the table of passes Ember writes, and the writer.

Conventions converted here, once: the kernel's images have row 0 at the top, a RenderPass rect
has row 0 at the bottom (rows are flipped while copying); pixels go in with
`rect.foreach_set` of a flat float32 array (assigning `rect` is 1000x slower: 4.6 s against
4.7 ms at 1080p).
Depth is Blender's Z pass: camera-space depth along the view axis (Cycles' camera_z_depth in
kernel/camera/camera.h), 1e10 where the camera ray escaped (Cycles' background depth).
Noise is the standard error of each pixel's Combined colour (Film.standard_error, in the same
units as Combined, premultiplied like it with a transparent film), of the raw image also when
Combined is denoised. Denoising Albedo and Denoising Normal are Cycles' passes of those names
(kernel/denoising.py): the denoiser's guides, camera-space normals as Cycles writes them.
Adding a pass is one row of PASSES: its Blender name, channels, kind, fill function and switch.
The passes a view layer enables decide which accumulators the film keeps (`film_layout`), and
every fill works in bands of rows, so writing a pass adds no full-size temporary.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..kernel import Film, FilmLayout, Scene
from ..kernel.film import variance_of_mean

# Cycles writes this depth where a camera ray hits nothing (the background).
BACKGROUND_DEPTH = 1e10


@dataclass(frozen=True)
class PassContext:
    """What the pass functions need besides the film, fixed for one render."""

    scene: Scene
    transparent: bool  # scene.render.film_transparent


@dataclass(frozen=True)
class PassSpec:
    """One render pass. `fill(film, ctx, out)` writes it into `out`, an (H, W, len(channels))
    float32 view with row 0 at the top; `enabled(view_layer)` says whether the view layer asks
    for it; progressive passes are refreshed during the render, the others only at the end."""

    name: str
    channels: str
    kind: str  # register_pass type: 'COLOR' | 'VALUE' | 'VECTOR'
    fill: Callable[[Film, PassContext, np.ndarray], None]
    enabled: Callable[[object], bool]
    progressive: bool = False


def row_bands(height: int) -> list[slice]:
    """Image rows in bands of BAND_ROWS: each band's float64 temporaries stay in cache and the
    whole pass never holds a full-size one."""
    return [slice(r0, min(r0 + BAND_ROWS, height)) for r0 in range(0, height, BAND_ROWS)]


def fill_combined(film: Film, ctx: PassContext, out: np.ndarray) -> None:
    """RGBA = mean radiance, alpha 1 but where holdouts cut the image out. With a transparent
    film, camera rays that escape carry no colour and alpha 0: the kernel adds the world
    radiance W to every escaped camera path with its throughput e (1 for a camera ray; a
    straight pass through a grey transparent surface keeps it 1; no MIS at the camera vertex),
    so those samples add exactly W (sum of e, `escaped_weight`) to a pixel's sum; removing it
    leaves the premultiplied surface colour. (A coloured Transparent BSDF seen against the world
    leaves W (e_rgb - avg e) there: the film's alpha is one number, as Cycles'.)

    Refreshed during the render, so it reads the film's accumulators directly instead of
    film.mean(), in bands (measured 3-10x faster at 1080p than whole-image temporaries)."""
    shape = (film.height, film.width)
    count, total = film.count.reshape(shape), film.sum.reshape(*shape, 3)
    alpha_sum = film.alpha_sum.reshape(shape) if ctx.transparent else None
    holdout = None if film.holdout_sum is None else film.holdout_sum.reshape(shape)
    world = np.asarray(ctx.scene.world_radiance) if ctx.transparent else np.zeros(3)
    for rows in row_bands(film.height):
        inv_n = 1.0 / np.maximum(count[rows], 1)
        escaped = escaped_weight(count, alpha_sum, holdout, rows) if world.any() else None
        for c in range(3):
            if escaped is None or world[c] == 0:
                np.multiply(total[rows, :, c], inv_n, out=out[rows, :, c], casting="same_kind")
            else:
                # Clamp: the subtraction is exact up to rounding, which can leave -1e-17.
                colour = np.maximum(total[rows, :, c] - world[c] * escaped, 0.0)
                np.multiply(colour, inv_n, out=out[rows, :, c], casting="same_kind")
        if alpha_sum is not None:
            np.multiply(alpha_sum[rows], inv_n, out=out[rows, :, 3], casting="same_kind")
        elif holdout is not None:  # holdouts cut out any film (Cycles writes their alpha)
            out[rows, :, 3] = 1.0 - holdout[rows] * inv_n
        else:
            out[rows, :, 3] = 1.0


def escaped_weight(count, alpha_sum, holdout, rows) -> np.ndarray:
    """The summed throughput of camera paths that escaped to the world, for image rows
    `rows`: 1 - alpha of a sample is its escapes plus its holdouts (kernel/surface.py), and
    only escapes carried the world's radiance."""
    escaped = count[rows] - alpha_sum[rows]
    return escaped if holdout is None else escaped - holdout[rows]


def fill_depth(film: Film, ctx: PassContext, out: np.ndarray) -> None:
    """Z: the kernel's depth is already camera-space depth along the view axis."""
    for rows in row_bands(film.height):
        depth = film.depth(rows)
        out[rows, :, 0] = np.where(np.isfinite(depth), depth, BACKGROUND_DEPTH)


def fill_normal(film: Film, ctx: PassContext, out: np.ndarray) -> None:
    """XYZ: mean world-space shading normal at the camera hit, facing the camera; 0 where rays
    escaped (as Cycles' Normal pass, which also averages without renormalising)."""
    for rows in row_bands(film.height):
        out[rows] = film.normal(rows)


def fill_noise(film: Film, ctx: PassContext, out: np.ndarray) -> None:
    """RGB standard error of the Combined colour: sqrt(s^2 / n), s^2 the unbiased sample
    variance of the pixel's n samples; 0 where n < 2 (as Film.standard_error). With a
    transparent film Combined's per-sample colour is L - W e (e = 1 for an escaped camera ray,
    which carries exactly W, see fill_combined), so its sums are sum - W E and, as L e = W e,
    sum_sq - W^2 E (E = escaped samples).

    Written at the end of every render, cancelled ones included, so it works in bands of rows
    whose temporaries stay in cache (1080p: ~95 ms against ~130 ms with whole-image
    temporaries, measured interleaved on the shared 2-core machine)."""
    h, w = film.height, film.width
    if not film.has_all_moments:
        raise ValueError("the Noise pass needs a film with every pixel's second moment")
    count = film.count.reshape(h, w)
    total = film.sum.reshape(h, w, 3)
    total_sq = film.sum_sq.reshape(h, w, 3)
    alpha_sum = film.alpha_sum.reshape(h, w) if ctx.transparent else None
    holdout = None if film.holdout_sum is None else film.holdout_sum.reshape(h, w)
    world = np.asarray(ctx.scene.world_radiance) if ctx.transparent else np.zeros(3)
    for rows in row_bands(h):
        n = count[rows]
        escaped = escaped_weight(count, alpha_sum, holdout, rows) if world.any() else None
        for c in range(3):
            s, q = total[rows, :, c], total_sq[rows, :, c]
            if world[c] != 0:
                s = s - world[c] * escaped
                q = q - world[c] ** 2 * escaped
            np.sqrt(variance_of_mean(n, s, q), out=out[rows, :, c], casting="same_kind")


def _denoising_data(view_layer) -> bool:
    return use_pass_denoising(view_layer)  # defined below, with use_pass_noise


def fill_denoising_albedo(film: Film, ctx: PassContext, out: np.ndarray) -> None:
    """RGB: mean albedo at each path's first non-specular hit (0 where rays escaped)."""
    for rows in row_bands(film.height):
        out[rows] = film.denoising_albedo(rows)


def fill_denoising_normal(film: Film, ctx: PassContext, out: np.ndarray) -> None:
    """XYZ: mean camera-space normal there (x right, y up, z along the view, as Cycles')."""
    for rows in row_bands(film.height):
        out[rows] = film.denoising_normal(rows)


# Rows per band of fill_noise: 32 rows of 1920 px make 0.5 MB float64 temporaries.
BAND_ROWS = 32


PASSES: tuple[PassSpec, ...] = (
    PassSpec("Combined", "RGBA", "COLOR", fill_combined, lambda vl: True, progressive=True),
    PassSpec("Depth", "Z", "VALUE", fill_depth, lambda vl: vl.use_pass_z),
    PassSpec("Normal", "XYZ", "VECTOR", fill_normal, lambda vl: vl.use_pass_normal),
    PassSpec("Noise", "RGB", "COLOR", fill_noise, lambda vl: use_pass_noise(vl)),
    PassSpec("Denoising Albedo", "RGB", "COLOR", fill_denoising_albedo, _denoising_data),
    PassSpec("Denoising Normal", "XYZ", "VECTOR", fill_denoising_normal, _denoising_data),
)


def use_pass_noise(view_layer) -> bool:
    """view_layer.ember.use_pass_noise (False on a layer without Ember's settings)."""
    settings = getattr(view_layer, "ember", None)
    return bool(settings is not None and settings.use_pass_noise)


def use_pass_denoising(view_layer) -> bool:
    """view_layer.ember.use_pass_denoising_data (False on a layer without Ember's settings)."""
    settings = getattr(view_layer, "ember", None)
    return bool(settings is not None and settings.use_pass_denoising_data)


def film_layout(view_layer, transparent: bool, guides: bool = False) -> FilmLayout:
    """The accumulators this view layer's passes read: alpha for a transparent film, depth and
    normals for their passes, every pixel's second moment for the Noise pass, else only the
    rows the status line's noise estimate reads (a few percent of them); the denoising features
    for their passes or when the denoiser reads them (`guides`). The kernel adds what adaptive
    sampling needs."""
    return FilmLayout(
        denoising=guides or use_pass_denoising(view_layer),
        alpha=transparent,
        depth=bool(view_layer.use_pass_z),
        normal=bool(view_layer.use_pass_normal),
        cost=False,
        moments="all" if use_pass_noise(view_layer) else "estimate",
    )


def pass_channels(view_layer) -> int:
    """Float channels of the passes this view layer receives (Combined's 4 included)."""
    return sum(len(spec.channels) for spec in PASSES if spec.enabled(view_layer))


def register_passes(engine, scene, view_layer) -> None:
    """RenderEngine.update_render_passes: declare the passes this view layer will receive."""
    for spec in PASSES:
        if spec.enabled(view_layer):
            engine.register_pass(
                scene, view_layer, spec.name, len(spec.channels), spec.channels, spec.kind
            )


class ResultWriter:
    """Copies a film into one RenderResult layer's passes.

    Each pass has a float32 buffer in RenderPass.rect order (row 0 at the bottom); the fill
    functions write through a row-reversed view of it, so the flip costs nothing and the
    buffer goes to `rect.foreach_set` as is."""

    def __init__(self, engine, result, scene: Scene, transparent: bool) -> None:
        self.engine = engine
        self.result = result
        rows, cols = scene.camera.film_shape
        layer = result.layers[0]
        self.targets = []
        for spec in PASSES:
            render_pass = layer.passes.find_by_name(spec.name, "")
            if render_pass is not None:
                # np.full touches every page now (np.zeros would fault them in during the
                # first refresh, tripling its cost at 1080p).
                buffer = np.full((rows, cols, len(spec.channels)), 0.0, np.float32)
                self.targets.append((spec, render_pass, buffer))
        self.context = PassContext(scene, transparent)

    def image(self, name: str) -> np.ndarray | None:
        """The pass `name` as last written, (H, W, C) with row 0 at the top (a view of its
        buffer: writing into it changes what `push` sends), or None if it is not written."""
        for spec, _, buffer in self.targets:
            if spec.name == name:
                return buffer[::-1]
        return None

    def push(self, result=None) -> None:
        """Send every pass's buffer as it is, to `result` (another RenderResult of the same
        tile, begun after this writer's one ended) or to this writer's own."""
        if result is not None:
            layer = result.layers[0]
            self.result = result
            self.targets = [
                (spec, layer.passes.find_by_name(spec.name, ""), buffer)
                for spec, _, buffer in self.targets
            ]
        for _, render_pass, buffer in self.targets:
            if render_pass is not None:
                render_pass.rect.foreach_set(buffer.reshape(-1))
        self.engine.update_result(self.result)

    def write(self, film: Film, progressive_only: bool = False) -> None:
        """Write every pass (or only the progressive ones), then show them."""
        for spec, render_pass, buffer in self.targets:
            if progressive_only and not spec.progressive:
                continue
            spec.fill(film, self.context, buffer[::-1])
            render_pass.rect.foreach_set(buffer.reshape(-1))
        self.engine.update_result(self.result)
