"""Denoising a final render's whole frame, whatever its tiles: Render > Sampling > Denoise.

The denoiser sees the full frame at once, as Cycles denoises a tiled render only once every
tile is done (it reads the tiles back and denoises the full buffer): a denoiser run per tile
would make seams where its neighbourhoods end at the tile's edge. Each tile is written raw when
it is traced, as always; its Combined colour and the guides (Denoising Albedo / Normal, from the
film) are copied into frame-sized float32 images (36 bytes a pixel). With one tile, the frame
is denoised and Combined rewritten before the tile's result ends; with several, every tile's
pass buffers are kept (the size of Blender's own render result), and after the last tile each
tile's result is begun again and its passes sent with Combined denoised. Cancelled renders
stay raw. The Noise pass keeps describing the raw image. If Open Image Denoise cannot be
loaded, one warning, and the image stays raw.
"""

from __future__ import annotations

import time

import numpy as np

from ..kernel import Film
from ..kernel.tiles import Crop
from . import denoise
from .result import ResultWriter


class FrameDenoiser:
    """Collects the tiles of one view layer's result, then denoises its Combined colour.

    width, height, origin: the result's size and its top-left full-frame pixel (ResultTiles').
    guides: "RGB", "RGB_ALBEDO" or "RGB_ALBEDO_NORMAL" (scene.ember.denoising_input_passes)."""

    def __init__(
        self, width: int, height: int, origin, guides: str, prefilter: str, threads: int
    ) -> None:
        self.origin, self.guides = origin, guides
        self.prefilter, self.threads = prefilter, threads
        self.colour = np.zeros((height, width, 3), np.float32)
        self.albedo = np.zeros_like(self.colour) if guides != "RGB" else None
        self.normal = np.zeros_like(self.colour) if guides == "RGB_ALBEDO_NORMAL" else None
        self.tiles: list[tuple[Crop, ResultWriter]] = []
        self.seconds = 0.0
        self.denoised = False

    def _window(self, crop: Crop) -> tuple[slice, slice]:
        x, y, w, h = crop
        x0, y0 = x - self.origin[0], y - self.origin[1]
        return slice(y0, y0 + h), slice(x0, x0 + w)

    def add(self, crop: Crop, writer: ResultWriter, film: Film) -> None:
        """A tile written raw by `writer` from `film`: copy what the denoiser reads."""
        combined = writer.image("Combined")
        if combined is None:
            return  # the layer has no Combined pass: nothing to denoise
        rows, cols = self._window(crop)
        self.colour[rows, cols] = combined[..., :3]
        if self.albedo is not None:
            self.albedo[rows, cols] = film.denoising_albedo()
        if self.normal is not None:
            self.normal[rows, cols] = film.denoising_normal()
        self.tiles.append((crop, writer))

    def run(self) -> bool:
        """Denoise the frame; False (and the image stays raw) when the library is missing."""
        if not self.tiles:
            return False
        t0 = time.perf_counter()
        out = denoise.denoise(
            self.colour, self.albedo, self.normal, self.threads, prefilter=self.prefilter
        )
        for crop, writer in self.tiles:
            rows, cols = self._window(crop)
            writer.image("Combined")[..., :3] = out[rows, cols]
        self.seconds = time.perf_counter() - t0
        self.denoised = True
        return True
