"""Blender images -> float arrays for the kernel's textures, with their encoding.

`Image.pixels` holds a float image (EXR, HDR) converted to scene-linear values and a byte image
(PNG, JPEG) as the file's encoded values. Cycles interpolates images in the sRGB colour space
as sRGB-encoded values and decodes the result (svm_image.h), so those are handed to the kernel
encoded ("srgb"): a byte image as it is, a float one re-encoded from Blender's linear values
(kernel/textures.py, exactly invertible). Data colour spaces (Non-Color, the linear ones) are
used as they are; any other colour space is treated as sRGB and said so.

Images are read with `pixels.foreach_get` (one copy into numpy; `pixels[:]` builds a Python
list, 100x slower), freed from Blender's memory at once if Blender had not loaded them before,
then cleaned and compacted strip by strip (textures.clean_texels: no second float32 copy), and
kept in a small cache keyed by what determines their pixels (not `Image.size`, whose reading
decodes the file), so the viewport's re-exports do not read an 8K HDRI again.

Not done: decoding a file with the `imbuf` module and reading its buffer without the copy.
Under bpy 5.3 its float values differ from `Image.pixels` for the same file depending on the
image's colour space and the file's metadata (Blender converts on load in ways the Python API
does not expose), so the one copy stays: an 8K HDRI briefly holds Blender's buffer and ours.
"""

from __future__ import annotations

import os
from collections import OrderedDict

import numpy as np

from ...kernel.textures import clean_texels, linear_to_srgb, over_strips
from .report import ExportWarnings

# Colour spaces whose values are used as they are (Blender 4.x / 5.x OCIO config names).
LINEAR_SPACES = {
    "Non-Color",
    "Raw",
    "Linear",
    "Linear Rec.709",
    "Linear CIE-XYZ E",
    "Linear CIE-XYZ D65",
    "Linear FilmLight E-Gamut",
    "Linear Rec.2020",
    "Linear DCI-P3 D65",
    "ACEScg",
    "ACES2065-1",
}
SRGB_SPACES = {"sRGB", "sRGB 2.1"}
CACHE_IMAGES = 4  # decoded images kept for re-exports (an 8K HDRI is 200 MB as float16)
FAULT_CHUNK = 1 << 22  # float32 values a thread touches at once (16 MB)
_cache: OrderedDict = OrderedDict()


def image_rgb(image, warnings: ExportWarnings, user: str) -> tuple[np.ndarray, str] | None:
    """((H, W, 3) RGB of a Blender image, row 0 at the bottom, compacted (textures.compact),
    and its encoding, "linear" or "srgb"); None, with a warning naming `user`, when it has no
    pixels."""
    key = _cache_key(image)
    if key is not None and key in _cache:
        _cache.move_to_end(key)
        return _cache[key]
    rgb = _read(image, warnings, user)
    if rgb is not None and key is not None:
        _cache[key] = rgb
        while len(_cache) > CACHE_IMAGES:
            _cache.popitem(last=False)
    return rgb


def _cache_key(image):
    """What an image's pixels depend on; None for images edited in memory (never cached). Not
    `image.size`: reading it decodes the file."""
    if image.is_dirty or image.source not in ("FILE", "GENERATED"):
        return None
    packed = image.packed_file
    if image.source == "GENERATED":
        origin = (image.generated_type, image.generated_width, image.generated_height,
                  tuple(image.generated_color), image.use_generated_float)  # fmt: skip
    elif packed is not None:
        origin = ("packed", packed.size)
    else:
        origin = _file_stamp(image)
    return (image.name_full, image.filepath_raw, image.colorspace_settings.name, origin)


def _file_stamp(image) -> tuple | None:
    try:
        stat = os.stat(_abspath(image))
    except OSError:
        return None
    return (stat.st_size, stat.st_mtime_ns)


def _abspath(image) -> str:
    import bpy

    return bpy.path.abspath(image.filepath_raw, library=image.library)


def _read(image, warnings: ExportWarnings, user: str) -> tuple[np.ndarray, str] | None:
    was_loaded = image.has_data
    width, height = image.size
    channels = image.channels
    if width <= 0 or height <= 0 or channels <= 0:
        warnings.add(f"Image '{image.name}' has no pixels (missing file?): rendered magenta", user)
        return None
    is_float = image.is_float
    flat = _faulted_buffer(width * height * channels)
    image.pixels.foreach_get(flat)
    if not was_loaded:
        image.buffers_free()  # before cleaning: Blender's copy and ours never meet a third
    pixels = flat.reshape(height, width, channels)
    space = image.colorspace_settings.name
    if space in LINEAR_SPACES:
        return clean_texels(pixels), "linear"
    if space not in SRGB_SPACES:
        warnings.add(f"Image '{image.name}': colour space '{space}' is read as sRGB", user)
    return clean_texels(pixels, linear_to_srgb if is_float else None), "srgb"


def _faulted_buffer(size: int) -> np.ndarray:
    """(size,) float32, its pages already in memory: touched on every core, since the operating
    system zeroes a fresh page on the thread that first writes it, and foreach_get is one
    thread (an 8K RGBA image: 537 MB, measured 0.17 s to read into fresh pages, 0.12 s so)."""
    flat = np.empty(size, np.float32)
    over_strips(lambda i: flat[i : i + FAULT_CHUNK].fill(0.0), range(0, size, FAULT_CHUNK))
    return flat
