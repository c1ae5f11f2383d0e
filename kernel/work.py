"""What a render traces: ranges of sample indices of film pixels, and the batches they make.

A path's random numbers depend only on (pixel, sample index, dimension, seed) (sampler.py), so
any set of (pixel, sample) pairs can be traced apart and the films summed: the range
[start, stop) of sample indices of every pixel (`SampleRange`: a uniform render, or one
worker's share of it), or a range per pixel (`PixelRanges`: an adaptive round, or a chunk of
one). Pixels are flat film indices (row-major from the top); samples are int64.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

Batch = tuple[np.ndarray, np.ndarray]  # (N,) pixels and (N,) sample indices, int64


@dataclass(frozen=True)
class SampleRange:
    """Sample indices [start, stop) of each of `pixels` film pixels, walked sample-major (every
    pixel's sample s, then every pixel's s + 1), as the uniform render walks them."""

    pixels: int
    start: int
    stop: int

    def __post_init__(self) -> None:
        if not (0 <= self.start <= self.stop) or self.pixels < 0:
            raise ValueError(f"not a sample range: {self}")

    @property
    def total(self) -> int:
        return self.pixels * (self.stop - self.start)

    @property
    def window(self) -> tuple[int, int]:
        """The film pixels [lo, hi) it touches: all of them."""
        return 0, self.pixels

    def counts(self, film_pixels: int) -> np.ndarray:
        """(film_pixels,) samples each pixel gets (film_pixels == pixels)."""
        return np.full(film_pixels, self.stop - self.start, np.int64)

    def batches(self, batch: int) -> Iterator[Batch]:
        """(pixel, sample) pairs in batches of `batch` (the last one shorter)."""
        n = self.pixels
        first, end = self.start * n, self.stop * n
        for b0 in range(first, end, batch):
            b1 = min(b0 + batch, end)
            s0 = b0 // n
            if b1 <= (s0 + 1) * n:  # one sample index: no int64 division per pair
                pixel = np.arange(b0 - s0 * n, b1 - s0 * n, dtype=np.int64)
                yield pixel, np.full(b1 - b0, s0, np.int64)
                continue
            flat = np.arange(b0, b1, dtype=np.int64)
            yield flat % n, flat // n

    def split(self, parts: int) -> list[SampleRange]:
        """At most `parts` consecutive sub-ranges of whole sample indices, sizes within one."""
        samples = self.stop - self.start
        parts = max(1, min(parts, samples))
        edges = [self.start + samples * k // parts for k in range(parts + 1)]
        return [SampleRange(self.pixels, a, b) for a, b in pairwise(edges) if b > a]


@dataclass(frozen=True)
class PixelRanges:
    """Sample indices [start[i], start[i] + count[i]) of film pixel pixels[i]; pixels (K,)
    strictly increasing, start and count (K,), all int64. Walked pixel by pixel."""

    pixels: np.ndarray
    start: np.ndarray
    count: np.ndarray

    @property
    def total(self) -> int:
        return int(self.count.sum())

    @property
    def window(self) -> tuple[int, int]:
        """The film pixels [lo, hi) it touches (empty ranges: (0, 0))."""
        if self.pixels.size == 0:
            return 0, 0
        return int(self.pixels[0]), int(self.pixels[-1]) + 1

    def counts(self, film_pixels: int) -> np.ndarray:
        """(film_pixels,) samples each pixel gets."""
        out = np.zeros(film_pixels, np.int64)
        out[self.pixels] = self.count
        return out

    def batches(self, batch: int) -> Iterator[Batch]:
        """(pixel, sample) pairs in batches of `batch`: each pixel's samples consecutively."""
        end = np.cumsum(self.count)
        total = int(end[-1]) if end.size else 0
        for b0 in range(0, total, batch):
            flat = np.arange(b0, min(b0 + batch, total), dtype=np.int64)
            owner = np.searchsorted(end, flat, side="right")
            first_of_owner = end[owner] - self.count[owner]
            yield self.pixels[owner], self.start[owner] + (flat - first_of_owner)

    def split(self, parts: int) -> list[PixelRanges]:
        """At most `parts` runs of consecutive entries with about equal sample totals (a run
        ends where the running total first reaches its share), so each covers a narrow window
        of the film."""
        end = np.cumsum(self.count)
        total = int(end[-1]) if end.size else 0
        if total == 0:
            return []
        shares = [total * k // parts for k in range(1, parts)]
        cuts = np.unique(np.searchsorted(end, shares, side="left") + 1)
        cuts = cuts[(cuts > 0) & (cuts < self.pixels.size)]
        bounds = [0, *cuts.tolist(), self.pixels.size]
        return [
            PixelRanges(self.pixels[a:b], self.start[a:b], self.count[a:b])
            for a, b in pairwise(bounds)
            if b > a
        ]


Work = SampleRange | PixelRanges
