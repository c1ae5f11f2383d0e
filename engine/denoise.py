"""Denoising with Intel Open Image Denoise, the library Blender itself ships for Cycles.

Every Blender (4.2+, all platforms) and the bpy module carry libOpenImageDenoise: Cycles links it,
so it is loaded in Blender's process already. Ember calls its C API through ctypes: no wheel to
bundle, the same code inside Blender, in `blender -b` and under bpy. OIDN's "RT" filter takes the
noisy colour (HDR, scene-linear), and optionally the albedo and the normal of the first
non-specular hit (Denoising Albedo / Denoising Normal, as Cycles defines them), which it needs to
keep texture and edges: at a few samples per pixel they matter more than anything else.
API: https://www.openimagedenoise.org/documentation.html (OIDN 2.x C API).
"""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np

OIDN_DEVICE_TYPE_CPU = 1
OIDN_FORMAT_FLOAT3 = 3
OIDN_ERROR_NONE = 0
OIDN_QUALITY_HIGH = 6  # Cycles' default denoising quality (OIDN 2.x oidn.h)
# Cycles' Prefilter setting (denoiser_oidn.cpp): ACCURATE denoises the albedo and normal guides
# first, each with its own RT filter, then tells the colour filter they are clean (cleanAux);
# FAST hands the noisy guides to the colour filter, which then expects them noisy; NONE hands
# them over as clean.
PREFILTERS = ("ACCURATE", "FAST", "NONE")

_NAMES = {
    "linux": ["libOpenImageDenoise.so.2", "libOpenImageDenoise.so"],
    "darwin": ["libOpenImageDenoise.2.dylib", "libOpenImageDenoise.dylib"],
    "win32": ["OpenImageDenoise.dll"],
}
_library: ctypes.CDLL | None = None


class DenoiserUnavailable(RuntimeError):
    """Blender's Open Image Denoise library could not be found or used."""


def _candidates() -> list[str]:
    """The library by name (found among the libraries Blender loaded), then by path in the
    folders Blender and the bpy module keep it in."""
    names = _NAMES.get(sys.platform if sys.platform != "linux2" else "linux", _NAMES["linux"])
    dirs = []
    try:
        import bpy

        binary = Path(bpy.app.binary_path) if bpy.app.binary_path else None
        if binary is not None:
            dirs += [binary.parent / "lib", binary.parent, binary.parent.parent / "Resources/lib"]
        dirs.append(Path(bpy.__file__).resolve().parent / "lib")
    except ImportError:
        pass
    return names + [str(d / n) for d in dirs for n in names]


def library() -> ctypes.CDLL:
    """Blender's libOpenImageDenoise, loaded once (DenoiserUnavailable if there is none)."""
    global _library
    if _library is not None:
        return _library
    for candidate in _candidates():
        try:
            lib = ctypes.CDLL(candidate)
        except OSError:
            continue
        _declare(lib)
        _library = lib
        return lib
    raise DenoiserUnavailable("Open Image Denoise was not found in this Blender")


def _declare(lib: ctypes.CDLL) -> None:
    p, c, sz = ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t
    lib.oidnNewDevice.restype, lib.oidnNewDevice.argtypes = p, [ctypes.c_int]
    lib.oidnCommitDevice.argtypes = [p]
    lib.oidnNewFilter.restype, lib.oidnNewFilter.argtypes = p, [p, c]
    lib.oidnSetSharedFilterImage.argtypes = [p, c, p, ctypes.c_int, sz, sz, sz, sz, sz]
    lib.oidnSetFilterBool.argtypes = [p, c, ctypes.c_bool]
    lib.oidnSetFilterInt.argtypes = [p, c, ctypes.c_int]
    lib.oidnSetDeviceInt.argtypes = [p, c, ctypes.c_int]
    lib.oidnCommitFilter.argtypes = [p]
    lib.oidnExecuteFilter.argtypes = [p]
    lib.oidnGetDeviceError.restype = ctypes.c_int
    lib.oidnGetDeviceError.argtypes = [p, ctypes.POINTER(ctypes.c_char_p)]
    lib.oidnReleaseFilter.argtypes = [p]
    lib.oidnReleaseDevice.argtypes = [p]


def _check(lib, device) -> None:
    message = ctypes.c_char_p()
    if lib.oidnGetDeviceError(device, ctypes.byref(message)) != OIDN_ERROR_NONE:
        text = message.value.decode(errors="replace") if message.value else "unknown error"
        raise DenoiserUnavailable(f"Open Image Denoise: {text}")


def denoise(
    color: np.ndarray,
    albedo: np.ndarray | None = None,
    normal: np.ndarray | None = None,
    threads: int = 0,
    prefilter: str = "ACCURATE",
) -> np.ndarray:
    """The denoised (H, W, 3) float32 image of an HDR scene-linear `color`, with the optional
    (H, W, 3) first-hit `albedo` and `normal` guides (OIDN wants both or albedo alone), the
    guides prefiltered as Cycles' `prefilter` setting (PREFILTERS). Row order does not matter
    as long as all three share it. threads: OIDN's worker threads (0: all cores)."""
    if prefilter not in PREFILTERS:
        raise ValueError(f"prefilter must be one of {PREFILTERS}, not {prefilter!r}")
    lib = library()
    h, w = color.shape[:2]
    guides = {"albedo": albedo, "normal": normal if albedo is not None else None}
    guides = {k: np.array(v, np.float32, order="C") for k, v in guides.items() if v is not None}
    output = np.empty((h, w, 3), np.float32)
    device = lib.oidnNewDevice(OIDN_DEVICE_TYPE_CPU)
    if not device:
        raise DenoiserUnavailable("Open Image Denoise: no CPU device")
    try:
        if threads:
            lib.oidnSetDeviceInt(device, b"numThreads", int(threads))
        lib.oidnCommitDevice(device)
        _check(lib, device)
        if prefilter == "ACCURATE":
            for name, guide in guides.items():  # in place: the guides are copies already
                _run_filter(lib, device, {name: guide, "output": guide}, {})
        images = {"color": np.ascontiguousarray(color, np.float32), **guides, "output": output}
        flags = {"hdr": True, "cleanAux": prefilter != "FAST" and bool(guides)}
        _run_filter(lib, device, images, flags)
    finally:
        lib.oidnReleaseDevice(device)
    return output


def _run_filter(lib, device, images: dict[str, np.ndarray], flags: dict[str, bool]) -> None:
    """One OIDN "RT" filter over (H, W, 3) float32 C-contiguous `images` by OIDN name (color,
    albedo, normal, output), with boolean parameters `flags`, at Cycles' quality."""
    flt = lib.oidnNewFilter(device, b"RT")
    _check(lib, device)
    try:
        for name, buf in images.items():
            h, w = buf.shape[:2]
            lib.oidnSetSharedFilterImage(
                flt, name.encode(), buf.ctypes.data, OIDN_FORMAT_FLOAT3, w, h, 0, 12, 12 * w
            )
        for name, value in flags.items():
            lib.oidnSetFilterBool(flt, name.encode(), value)
        lib.oidnSetFilterInt(flt, b"quality", OIDN_QUALITY_HIGH)
        lib.oidnCommitFilter(flt)
        lib.oidnExecuteFilter(flt)
        _check(lib, device)
    finally:
        lib.oidnReleaseFilter(flt)
