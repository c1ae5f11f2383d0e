"""Image texture lookups, as Cycles filters images (intern/cycles/kernel/device/cpu/image.h).

An image is an (H, W, C) array, row 0 at the bottom (Blender's pixel order: v = 0 is the bottom
edge), texel (i, j) centred at u = (j + 0.5) / W, v = (i + 0.5) / H. Values are scene-linear
(the engine converts colour spaces when it exports) and stored as float32, or float16 for large
images (`compact`); lookups return float32.

Images in the sRGB encoding (8-bit colour textures, mostly) are interpolated as encoded and
decoded after the lookup, as Cycles does (svm_image.h, NODE_IMAGE_COMPRESS_AS_SRGB): between a
dark and a bright texel the result is darker than interpolating decoded values.

Interpolation: "closest" (the texel under the point), "linear" (bilinear between the four
nearest texel centres) or "cubic" (the uniform cubic B-spline over 4 x 4 texels, Cycles' Cubic:
smooth, never negative, slightly blurring). Extension: "repeat" (periodic), "extend" (edge texels
continue), "clip" (black and transparent outside [0, 1)), "mirror" (reflected repeats).

`cell_weights` gives, for importance sampling, the integral of the reconstructed image over each
texel cell: the interpolation kernel convolved with the cell's box. Sampled at the integer
offsets that is [1] (closest), the quadratic B-spline [1, 6, 1] / 8 (linear) and the quartic
B-spline [1, 76, 230, 76, 1] / 384 (cubic), per axis (the B-spline of degree n convolved with a
box is the one of degree n + 1; de Boor, "A Practical Guide to Splines", ch. IX). A cell's
weight is positive wherever the lookup can be, so a distribution built from it covers every
direction that carries light.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

INTERPOLATIONS = ("closest", "linear", "cubic")
EXTENSIONS = ("repeat", "extend", "clip", "mirror")
HALF_MAX = 65504.0  # largest finite float16
FLOAT32_MAX = np.float32(np.finfo(np.float32).max)
HALF_ABOVE_TEXELS = 1 << 22  # images larger than 2048 x 2048 are stored as float16
HALF_MAX_BITS = 0x7BFF  # HALF_MAX's bit pattern; 0x7C00 is infinity (IEEE 754 binary16)
FLOAT32_INF_BITS = 0x7F800000
STRIP_ROWS = 16  # rows cell_weights filters at once: 0.8 MB of an 8K float16 image, in cache
BAND_COLUMNS = 128  # columns of those rows it then filters at once (2 MB for 8K)
CLEAN_ROWS = 32  # rows clean_texels converts at once: 4 MB of an 8K image's RGBA, in cache
_CELL_KERNELS = {
    "closest": np.array([1.0]),
    "linear": np.array([1.0, 6.0, 1.0]) / 8.0,
    "cubic": np.array([1.0, 76.0, 230.0, 76.0, 1.0]) / 384.0,
}


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """The sRGB electro-optical transfer function (IEC 61966-2-1), extended past 1 by its
    power law as OpenColorIO's sRGB transform is; float32. float16 input is looked up in a
    table of all 65536 values (the same numbers, 10x faster than the power)."""
    if isinstance(x, np.ndarray) and x.dtype == np.float16:
        return _half_table("decode")[x.view(np.uint16)]
    return _srgb_to_linear(x)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """The inverse of srgb_to_linear; float32 (float16 input by table, as srgb_to_linear)."""
    if isinstance(x, np.ndarray) and x.dtype == np.float16:
        return _half_table("encode")[x.view(np.uint16)]
    return _linear_to_srgb(x)


def _srgb_to_linear(x) -> np.ndarray:
    x = np.asarray(x, np.float32)
    return np.where(
        x <= np.float32(0.04045),
        x * np.float32(1 / 12.92),
        ((np.maximum(x, 0) + np.float32(0.055)) * np.float32(1 / 1.055)) ** np.float32(2.4),
    ).astype(np.float32)


def _linear_to_srgb(x) -> np.ndarray:
    x = np.asarray(x, np.float32)
    return np.where(
        x <= np.float32(0.0031308),
        x * np.float32(12.92),
        np.float32(1.055) * np.maximum(x, 0) ** np.float32(1 / 2.4) - np.float32(0.055),
    ).astype(np.float32)


_HALF_TABLES: dict[str, np.ndarray] = {}


def _half_table(kind: str) -> np.ndarray:
    """(65536,) float32: the transfer function of every float16 bit pattern."""
    if kind not in _HALF_TABLES:
        every = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16)
        with np.errstate(invalid="ignore", over="ignore"):
            fn = _srgb_to_linear if kind == "decode" else _linear_to_srgb
            _HALF_TABLES[kind] = fn(every.astype(np.float32))
    return _HALF_TABLES[kind]


def compact(image: np.ndarray) -> np.ndarray:
    """The image as stored for lookups, contiguous, shape unchanged: float32 up to
    HALF_ABOVE_TEXELS texels (at most 48 MB of RGB), float16 above when every value fits
    (relative error <= 2^-12, half a 10-bit mantissa's step: invisible, and half the memory of
    an 8K HDRI), else float32."""
    image = np.asarray(image)
    if image.dtype == np.float16:
        return np.ascontiguousarray(image)
    texels = image.shape[0] * image.shape[1] if image.ndim >= 2 else image.size
    peak = float(np.abs(image).max()) if image.size else 0.0
    dtype = np.float16 if texels > HALF_ABOVE_TEXELS and peak <= HALF_MAX else np.float32
    return np.ascontiguousarray(image, dtype=dtype)


def image_peak(image: np.ndarray) -> float:
    """The largest value of a non-empty, non-negative image (an Environment's). float16 by its
    bits: for non-negative IEEE floats the bit patterns sort as the values do (-0.0 is a
    negative integer), and numpy's integer reduction is 20x faster than its float16 one."""
    if image.dtype == np.float16:
        return float(np.array(image.view(np.int16).max()).view(np.float16))
    return float(image.max())


def clean_texels(pixels: np.ndarray, encode=None) -> np.ndarray:
    """The (H, W, 3) texels of (H, W, C) pixels as stored for lookups (`compact`'s types), with
    NaN, infinities and negative values set to 0 (no light), then `encode`d (e.g.
    linear_to_srgb). One channel is grey; a fourth (alpha) is dropped. Done in strips of rows,
    so an 8K image needs no full-size float32 copy beside its output."""
    h, w, _ = pixels.shape
    if h * w > HALF_ABOVE_TEXELS:
        half = _clean_into(np.empty((h, w, 3), np.float16), pixels, encode)
        if half is not None:
            return half
    return _clean_into(np.empty((h, w, 3), np.float32), pixels, encode)


def _clean_into(out: np.ndarray, pixels: np.ndarray, encode) -> np.ndarray | None:
    """clean_texels into `out`; None if `out` is float16 and a value exceeds its range."""
    starts = range(0, pixels.shape[0], CLEAN_ROWS)
    fits = over_strips(lambda r0: _clean_strip(out, pixels, encode, r0), starts)
    return out if all(fits) else None


def _clean_strip(out: np.ndarray, pixels: np.ndarray, encode, r0: int) -> bool:
    """Clean rows [r0, r0 + CLEAN_ROWS) into `out`; False if they do not fit its type."""
    strip = pixels[r0 : r0 + CLEAN_ROWS]
    if pixels.shape[2] >= 3:
        rgb = strip[..., :3]
    else:
        rgb = np.broadcast_to(strip[..., :1], (*strip.shape[:2], 3))
    dst = out[r0 : r0 + CLEAN_ROWS]
    # NaN and negatives -> 0, rounded straight into the stored type: numpy converts in small
    # buffers, so no float32 strip is written and read again. A value beyond float16 becomes
    # infinity here, which _may_not_fit sees.
    with np.errstate(over="ignore"):
        np.fmax(rgb, np.float32(0.0), out=dst, dtype=np.float32)
    if _may_not_fit(dst) and not _clean_exactly(dst, rgb):
        return False
    if encode is not None:
        # Encoded from the stored precision: for float16 that is a table lookup (encode
        # functions take float16 that way), and the result rounds to the same texels.
        dst[...] = encode(dst)
    return True


def _may_not_fit(dst: np.ndarray) -> bool:
    """Whether the cleaned `dst` holds an infinity or, as float16, its largest finite value
    (float32 values up to 65520 round to it): one integer reduction over the bits, as values
    are non-negative here (-0.0 is a negative integer)."""
    if dst.dtype == np.float16:
        return bool(dst.view(np.int16).max() >= HALF_MAX_BITS)
    return bool(dst.view(np.int32).max() >= FLOAT32_INF_BITS)


def _clean_exactly(dst: np.ndarray, rgb: np.ndarray) -> bool:
    """The rare strip again through a float32 copy: infinities -> 0; False if a finite value
    exceeds float16's range (the image is then stored as float32)."""
    full = np.fmax(rgb, np.float32(0.0), dtype=np.float32)
    full[full > FLOAT32_MAX] = 0.0
    if dst.dtype == np.float16 and (full > HALF_MAX).any():
        return False
    dst[...] = full
    return True


def over_strips(fn, starts) -> list:
    """[fn(start) for start in starts], on every core at once when there is more than one
    start (numpy releases Python's lock in its loops)."""
    if len(starts) <= 1:
        return [fn(start) for start in starts]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        return list(pool.map(fn, starts))


def lookup(
    image: np.ndarray, u: np.ndarray, v: np.ndarray, interpolation: str, extension: str
) -> np.ndarray:
    """(C, N) float32 values of the (H, W, C) image at (N,) texture coordinates u, v."""
    h, w, c = image.shape
    texels = image.reshape(h * w, c)
    x = np.asarray(u, np.float64) * w
    y = np.asarray(v, np.float64) * h
    if interpolation == "closest":
        ix, iy = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        return _fetch(texels, w, h, ix, iy, extension).T
    x, y = x - 0.5, y - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    if interpolation == "linear":
        offsets, wx, wy = (0, 1), _linear_weights(fx), _linear_weights(fy)
    else:
        offsets, wx, wy = (-1, 0, 1, 2), _bspline_weights(fx), _bspline_weights(fy)
    out = np.zeros((x0.size, c), np.float32)
    for a, dy in enumerate(offsets):
        row = np.zeros((x0.size, c), np.float32)
        for b, dx in enumerate(offsets):
            row += wx[b][:, None] * _fetch(texels, w, h, x0 + dx, y0 + dy, extension)
        out += wy[a][:, None] * row
    return out.T


def _linear_weights(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return 1 - t, t


def _bspline_weights(t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Uniform cubic B-spline weights of the 4 texels around a point t in [0, 1) past the
    second one (Cycles' cubic interpolation, the same spline)."""
    t2 = t * t
    t3 = t2 * t
    w3 = t3 / 6
    w0 = (1 - t) ** 3 / 6
    w1 = (3 * t3 - 6 * t2 + 4) / 6
    return w0, w1, 1 - w0 - w1 - w3, w3


def _fetch(texels, w: int, h: int, ix, iy, extension: str) -> np.ndarray:
    """(N, C) float32 texels at integer coordinates, wrapped by the extension rule."""
    if extension == "clip":
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        vals = texels[np.clip(iy, 0, h - 1) * w + np.clip(ix, 0, w - 1)].astype(np.float32)
        vals[~inside] = 0
        return vals
    ix, iy = _wrap(ix, w, extension), _wrap(iy, h, extension)
    return texels[iy * w + ix].astype(np.float32)


def _wrap(i: np.ndarray, n: int, extension: str) -> np.ndarray:
    if extension == "repeat":
        return np.mod(i, n)
    if extension == "mirror":
        period = np.mod(i, 2 * n)
        return np.where(period < n, period, 2 * n - 1 - period)
    return np.clip(i, 0, n - 1)  # extend


def cell_weights(
    image: np.ndarray,
    interpolation: str,
    extension: str,
    factor: int = 1,
    channel_weights: np.ndarray | None = None,
    decode=None,
) -> np.ndarray:
    """(H / factor, W / factor) float64 integrals of the reconstructed weighted channel sum
    (`channel_weights`, default all 1) of the (H, W, C) image over cells of factor x factor
    texels, in texel areas (module docstring). `decode` maps stored values to the values the
    weights are of (srgb_to_linear for sRGB-encoded images).
    Exact for any factor dividing H and W: filtering and summing along one axis commute with
    the other axis's. Rows are filtered in strips and columns in bands, in float32 (every term
    is non-negative, so sums lose no precision to cancellation): an 8K image needs no
    full-size copy."""
    h, w, c = image.shape
    if h % factor or w % factor:
        raise ValueError(f"cell_weights: factor {factor} does not divide {h} x {w}")
    kernel = _CELL_KERNELS[interpolation]
    weights = np.ones(c) if channel_weights is None else np.asarray(channel_weights, np.float64)
    weights = weights.astype(np.float32)
    rows = np.empty((h, w // factor), np.float32)

    def filter_rows(r0: int) -> None:
        strip = image[r0 : r0 + STRIP_ROWS]
        strip = strip if decode is None else decode(strip)
        channel_sum = strip.astype(np.float32, copy=False) @ weights
        rows[r0 : r0 + STRIP_ROWS] = _filtered_block_sums(channel_sum, kernel, factor, 1, extension)

    cells = np.empty((h // factor, w // factor), np.float64)

    def filter_columns(c0: int) -> None:
        band = rows[:, c0 : c0 + BAND_COLUMNS]
        cells[:, c0 : c0 + BAND_COLUMNS] = _filtered_block_sums(band, kernel, factor, 0, extension)

    over_strips(filter_rows, range(0, h, STRIP_ROWS))
    over_strips(filter_columns, range(0, w // factor, BAND_COLUMNS))
    return cells


def _filtered_block_sums(
    a: np.ndarray, kernel: np.ndarray, factor: int, axis: int, extension: str
) -> np.ndarray:
    """Sums over consecutive blocks of `factor` samples along `axis` (0 or 1) of the 2D `a`
    convolved with the odd, centred `kernel`. Summing a block of the convolution is summing
    shifted blocks of the input, one per tap: sum_i (k * a)[i] = sum_j k_j sum_i a[i + j].
    So no full-resolution convolution is ever formed. A shift by j + factor is the shift by j's
    next block, so only `factor` shifts are summed (each the same additions, in the same order)."""
    reach = kernel.size // 2
    n = a.shape[axis]
    blocks = n // factor
    padded = _pad(a, reach, axis, extension)
    length = padded.shape[axis]
    shifts = [
        _block_sum(_slice(padded, r, r + (length - r) // factor * factor, axis), factor, axis)
        for r in range(min(factor, kernel.size))
    ]
    out = None
    term = None
    for j, weight in enumerate(kernel):
        q, r = divmod(j, factor)
        part = _slice(shifts[r], q, q + blocks, axis)
        if out is None:
            out = part * a.dtype.type(weight)
            term = np.empty_like(out)
        else:
            out += np.multiply(a.dtype.type(weight), part, out=term)
    return out


def _slice(a: np.ndarray, start: int, stop: int, axis: int) -> np.ndarray:
    return a[start:stop] if axis == 0 else a[:, start:stop]


def _pad(a: np.ndarray, reach: int, axis: int, extension: str) -> np.ndarray:
    """`a` with `reach` samples more at both ends of `axis`, continued by the extension rule
    (zeros for clip)."""
    if reach == 0:
        return a
    n = a.shape[axis]
    ends = np.concatenate([np.arange(-reach, 0), np.arange(n, n + reach)])
    outside = np.take(a, _wrap(ends, n, "extend" if extension == "clip" else extension), axis)
    if extension == "clip":  # black outside the image
        outside = np.zeros_like(outside)
    left, right = np.split(outside, 2, axis=axis)
    return np.concatenate([left, a, right], axis=axis)


def _block_sum(a: np.ndarray, factor: int, axis: int) -> np.ndarray:
    """Sums of consecutive blocks of `factor` samples along `axis`: as `factor` strided slices
    added (a reduction over a short axis is ~20x slower in numpy)."""
    if factor == 1:
        return a
    first = a[0::factor] if axis == 0 else a[:, 0::factor]
    out = first.copy()
    for k in range(1, factor):
        out += a[k::factor] if axis == 0 else a[:, k::factor]
    return out
