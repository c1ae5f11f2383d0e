"""Film: per-pixel accumulators of radiance, its square, and auxiliary passes.

The mean is sum / n; the variance of the mean is the unbiased sample variance divided by n.
Samples are splatted with np.bincount, never `acc[idx] += v` (fancy-index += drops duplicates).
A film keeps only the accumulators its `FilmLayout` asks for (the passes and stopping rules in
use): radiance sums and counts always, the rest by need.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .vec import is_run

Moments = Literal["all", "estimate", "none"]

# The status line's noise estimate reads every k-th row with its 3x3 neighbourhoods, k chosen
# so it reads about this many pixels: the whole image up to 256x256, every 32nd row at 1080p
# (tens of ms instead of ~0.3 s for the whole image).
NOISE_PIXELS = 1 << 16


def noise_row_step(height: int, width: int) -> int:
    """Every how many rows the progressive noise estimate reads (NOISE_PIXELS)."""
    return max(1, round(height * width / NOISE_PIXELS))


def estimate_rows(height: int, row_step: int) -> range:
    """The centre rows an estimate from every row_step-th row averages over."""
    return range(min(row_step // 2, max(height - 1, 0)), height, row_step)


def moment_rows(height: int, row_step: int) -> np.ndarray:
    """Sorted rows whose second moment an estimate from every row_step-th row reads: each
    centre row with its neighbours above and below (the 3x3 neighbourhoods)."""
    centres = np.asarray(estimate_rows(height, row_step), np.int64)
    rows = np.concatenate([centres - 1, centres, centres + 1]) if centres.size else centres
    return np.unique(rows[(rows >= 0) & (rows < height)])


@dataclass(frozen=True)
class FilmLayout:
    """Which accumulators a film keeps, beyond the radiance sum (3 float64) and the sample
    count (uint32) every film has: 28 bytes a pixel at the least.

    alpha: the fraction of camera rays that hit (a transparent film's alpha; also what
        removes the world from its colour). float32: alpha is 0 or 1 per sample but behind
        transparent surfaces and holdouts, so the sum is exact up to 2^24 samples of a pixel,
        beyond the sampler's 2^20 (sampler.py), or within float32 rounding of it.
    depth: the Depth pass (float64 sum, uint32 count of hits). normal: the Normal pass
        (float64). cost: rays per sample, which adaptive sampling reads (float64).
    denoising: the denoiser's guides, Denoising Albedo and Denoising Normal (denoising.py;
        2 x 3 float64). Off unless asked for: tracing them costs a little on every bounce.
    moments: the second moment (sum of squares, 3 float64) of every pixel ("all": the Noise
        pass, adaptive sampling, `variance`), of only the rows the progressive noise estimate
        reads ("estimate": every noise_row_step-th row with its neighbours, so
        `relative_rmse_estimate()` is that estimate; at 1080p 3 rows in 32, 2.3 bytes a pixel),
        or none.
    """

    alpha: bool = True
    depth: bool = True
    normal: bool = True
    cost: bool = True
    moments: Moments = "all"
    denoising: bool = False

    def __post_init__(self) -> None:
        if self.moments not in ("all", "estimate", "none"):
            raise ValueError(f"moments must be 'all', 'estimate' or 'none', not {self.moments!r}")

    def moment_row_step(self, height: int, width: int) -> int:
        """1 when every row's second moment is kept, k when every k-th row's (with its
        neighbours), 0 when none."""
        if self.moments == "none":
            return 0
        return 1 if self.moments == "all" else noise_row_step(height, width)

    def bytes_per_pixel(self, height: int, width: int) -> float:
        """Bytes a pixel of a height x width film takes."""
        size = 24 + 4 + 4 * self.alpha + 12 * self.depth + 24 * self.normal + 8 * self.cost
        size += 48 * self.denoising
        step = self.moment_row_step(height, width)
        if step and height > 0:
            size += 24 * moment_rows(height, step).size / height
        return float(size)


# Every pass but the denoising features: what the kernel's own callers (tests, benchmarks,
# render()) get by default.
FULL_LAYOUT = FilmLayout()


@dataclass
class Film:
    height: int
    width: int
    layout: FilmLayout = FULL_LAYOUT
    stats: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n, lay = self.height * self.width, self.layout
        self.sum = np.zeros((n, 3))
        self.count = np.zeros(n, np.uint32)
        self.alpha_sum = np.zeros(n, np.float32) if lay.alpha else None
        self.depth_sum = np.zeros(n) if lay.depth else None
        self.depth_count = np.zeros(n, np.uint32) if lay.depth else None
        self.normal_sum = np.zeros((n, 3)) if lay.normal else None
        self.cost_sum = np.zeros(n) if lay.cost else None  # rays cast, when splat gets costs
        # Alpha that holdouts take (part of 1 - alpha_sum / count, but not escapes to the world:
        # a transparent film removes the world from those only, engine/result.py). Allocated by
        # the first batch of a scene with holdouts.
        self.holdout_sum: np.ndarray | None = None
        self.albedo_sum = np.zeros((n, 3)) if lay.denoising else None
        self.feature_normal_sum = np.zeros((n, 3)) if lay.denoising else None
        # Second moment: of every pixel, or of the rows `moment_rows` lists (slot r of
        # `_moment_slot` is row r's place among them, -1 for rows not kept), or none.
        self.moment_row_step = lay.moment_row_step(self.height, self.width)
        self._moment_slot = np.full(self.height, -1, np.int64)
        if self.moment_row_step == 1:
            self._moment_slot[:] = np.arange(self.height)
            self.sum_sq = np.zeros((n, 3))
        elif self.moment_row_step > 1:
            kept = moment_rows(self.height, self.moment_row_step)
            self._moment_slot[kept] = np.arange(kept.size)
            self.sum_sq = np.zeros((kept.size * self.width, 3))
        else:
            self.sum_sq = None
        self._splat_scratch: list[np.ndarray] = []  # splat's all-or-nothing copies, reused
        # Every figure a caller may read exists before the first sample: a render stopped
        # before its first batch finished reads zeros, not a KeyError.
        self.stats = {
            "samples": 0,
            "samples_per_pixel": 0.0,
            "samples_per_second": 0.0,
            "rays": {},
            "rays_total": 0,
            "rays_per_second": 0.0,
            "seconds": 0.0,
            "rejected_samples": 0,
            "passes": 0,
            **self.stats,
        }

    def accumulators(self) -> dict[str, np.ndarray]:
        """The accumulators this film keeps, by name (sum, count, sum_sq, alpha_sum, ...)."""
        names = ("sum", "count", "sum_sq", "alpha_sum", "depth_sum", "depth_count")
        names += ("normal_sum", "cost_sum", "holdout_sum", "albedo_sum", "feature_normal_sum")
        return {k: getattr(self, k) for k in names if getattr(self, k) is not None}

    def window(self, lo: int, hi: int) -> dict[str, np.ndarray]:
        """The accumulators of film pixels [lo, hi), by name, as views: what a worker that
        traced only those pixels sends back. A film keeping the second moment of some rows only
        has no per-pixel window of it: then only the whole film (0, P) is a window."""
        if (lo, hi) == (0, self.count.size):
            return self.accumulators()
        if self.moment_row_step > 1:
            raise ValueError("a film keeping some rows' second moment has no pixel window")
        return {k: v[lo:hi] for k, v in self.accumulators().items()}

    def add(self, parts: dict[str, np.ndarray], lo: int = 0) -> None:
        """Add another film's `window(lo, hi)` (same size and layout), all or nothing. Every
        accumulator is a sum over samples, so films of disjoint samples add up to the film
        of all of them (float64 sums up to the order of additions). The holdout alpha is
        allocated on a film's first holdout (splat), so either side may lack it."""
        if "holdout_sum" in parts and self.holdout_sum is None:
            self.holdout_sum = np.zeros(self.height * self.width)
        mine = self.accumulators()
        if "holdout_sum" not in parts:
            mine.pop("holdout_sum", None)
        if parts.keys() != mine.keys():
            raise ValueError(f"films differ in layout: {sorted(parts)} vs {sorted(mine)}")
        increments = []
        for name, part in parts.items():
            where = slice(lo, lo + len(part)) if len(part) != len(mine[name]) else slice(None)
            increments.append((mine[name], where, part))
        _add_all_or_nothing(increments)

    @property
    def has_all_moments(self) -> bool:
        return self.moment_row_step == 1

    def splat(
        self,
        pixel: np.ndarray,
        radiance: np.ndarray,
        alpha: np.ndarray,
        depth: np.ndarray,
        normal: np.ndarray,
        cost: np.ndarray | None = None,
        holdout: np.ndarray | None = None,
        albedo: np.ndarray | None = None,
        feature_normal: np.ndarray | None = None,
    ) -> None:
        """Add one sample per entry: pixel (N,) int, radiance (N, 3), alpha (N,),
        depth (N,) (inf where the camera ray missed), normal (N, 3), optionally the rays each
        cast and the alpha holdouts took (N,), and the denoising features albedo and
        feature_normal (N, 3). What the layout does not keep is ignored."""
        if pixel.size == 0:
            return
        where, local, n = _footprint(pixel)
        per_pixel = _PerPixel(local, n)
        per_channel, total = per_pixel.channels, per_pixel.total
        increments = [
            (self.sum, where, per_channel(radiance)),
            (self.count, where, total(None)),
        ]
        if self.alpha_sum is not None:
            increments.append((self.alpha_sum, where, total(alpha)))
        if self.depth_sum is not None:
            hit = np.isfinite(depth)
            increments.append((self.depth_sum, where, total(np.where(hit, depth, 0.0))))
            increments.append((self.depth_count, where, total(hit)))
        if self.normal_sum is not None:
            increments.append((self.normal_sum, where, per_channel(normal)))
        if self.cost_sum is not None and cost is not None:
            increments.append((self.cost_sum, where, total(cost)))
        if holdout is not None:
            if self.holdout_sum is None:
                self.holdout_sum = np.zeros(self.height * self.width)
            increments.append((self.holdout_sum, where, total(holdout)))
        if self.albedo_sum is not None and albedo is not None:
            increments.append((self.albedo_sum, where, per_channel(albedo)))
            increments.append((self.feature_normal_sum, where, per_channel(feature_normal)))
        if self.has_all_moments:
            increments.append((self.sum_sq, where, per_channel(radiance * radiance)))
        elif self.sum_sq is not None:
            increments.extend(self._row_moment_increment(pixel, radiance))
        _add_all_or_nothing(increments, self._splat_scratch)

    def _row_moment_increment(self, pixel: np.ndarray, radiance: np.ndarray) -> list:
        """The sum-of-squares increment of the samples that land in the kept rows."""
        slot = self._moment_slot[pixel // self.width]
        kept = slot >= 0
        if not kept.any():
            return []
        index = slot[kept] * self.width + pixel[kept] % self.width
        where, local, n = _footprint(index)
        sq = radiance[kept] * radiance[kept]
        return [(self.sum_sq, where, _PerPixel(local, n).channels(sq))]

    def _moments_of_rows(self, lo: int, hi: int) -> np.ndarray:
        """(hi - lo, W, 3) sums of squares of rows [lo, hi), which must all be kept (kept rows
        are stored in order, so consecutive kept rows are consecutive slots)."""
        slots = self._moment_slot[lo:hi]
        if self.sum_sq is None or (slots < 0).any():
            raise ValueError(
                f"this film keeps no second moment of rows {lo}..{hi - 1} "
                f"(FilmLayout.moments = {self.layout.moments!r})"
            )
        w = self.width
        return self.sum_sq[slots[0] * w : (slots[0] + hi - lo) * w].reshape(hi - lo, w, 3)

    def _require(self, accumulator, what: str):
        if accumulator is None:
            raise ValueError(f"this film does not keep {what} (see its FilmLayout)")
        return accumulator

    def _image(self, flat: np.ndarray) -> np.ndarray:
        return flat.reshape(self.height, self.width, *flat.shape[1:])

    def _rows(self, flat: np.ndarray, rows: slice) -> np.ndarray:
        """Image rows `rows` of a per-pixel accumulator, as a view."""
        return self._image(flat)[rows]

    def mean(self) -> np.ndarray:
        """(H, W, 3) mean radiance; 0 where no sample landed yet."""
        n = np.maximum(self.count, 1)[:, None]
        return self._image(self.sum / n)

    def variance(self) -> np.ndarray:
        """(H, W, 3) variance of the mean (sample variance / n); inf where n < 2."""
        sum_sq = self._moments_of_rows(0, self.height).reshape(-1, 3)
        var = variance_of_mean(self.count[:, None], self.sum, sum_sq, few=np.inf)
        return self._image(var)

    def sample_counts(self) -> np.ndarray:
        return self._image(self.count)

    def alpha(self, rows: slice = slice(None)) -> np.ndarray:
        """(H, W) fraction of camera rays that hit something (film_transparent), of `rows`."""
        alpha_sum = self._require(self.alpha_sum, "alpha")
        n = np.maximum(self._rows(self.count, rows), 1)
        return self._rows(alpha_sum, rows) / n

    def depth(self, rows: slice = slice(None)) -> np.ndarray:
        """(H, W) mean camera-space depth (along the view axis: Blender's Z pass) of the samples
        that hit; inf where none did. Of image rows `rows`."""
        total = self._rows(self._require(self.depth_sum, "depth"), rows)
        hits = self._rows(self.depth_count, rows)
        return np.where(hits > 0, total / np.maximum(hits, 1), np.inf)

    def normal(self, rows: slice = slice(None)) -> np.ndarray:
        """(H, W, 3) mean world-space shading normal at the camera hit (0 where rays missed),
        of image rows `rows`."""
        total = self._rows(self._require(self.normal_sum, "normals"), rows)
        return total / np.maximum(self._rows(self.count, rows), 1)[..., None]

    def denoising_albedo(self, rows: slice = slice(None)) -> np.ndarray:
        """(H, W, 3) mean albedo at each path's first non-specular hit (denoising.py), of
        image rows `rows`."""
        total = self._rows(self._require(self.albedo_sum, "denoising features"), rows)
        return total / np.maximum(self._rows(self.count, rows), 1)[..., None]

    def denoising_normal(self, rows: slice = slice(None)) -> np.ndarray:
        """(H, W, 3) mean camera-space shading normal at each path's first non-specular hit
        (denoising.py; not renormalised, 0 where paths escaped), of image rows `rows`."""
        total = self._rows(self._require(self.feature_normal_sum, "denoising features"), rows)
        return total / np.maximum(self._rows(self.count, rows), 1)[..., None]

    def standard_error(self) -> np.ndarray:
        """(H, W, 3) standard error of each pixel's mean (the 'Noise' pass); 0 where n < 2."""
        var = self.variance()
        return np.sqrt(np.where(np.isfinite(var), var, 0.0))

    def relative_rmse_estimate(self, row_step: int | None = None) -> float:
        """Estimated relative RMSE of the image, sqrt(mean(var / (mu^2 + eps))), from the film's
        own sample variance (no reference needed); see `local_mean_square` for mu^2. inf while
        a pixel has fewer than 2 samples, or when the film keeps no second moment. Computed in
        bands of rows so the temporaries stay in cache (2-3x faster than whole-image arrays at
        1080p). row_step > 1 averages over every row_step-th row only, each with its full 3x3
        neighbourhood: about row_step times cheaper, for progressive displays (the mean over a
        systematic sample of rows). The default is every row, or on a film that keeps only
        the progressive estimate's rows (FilmLayout.moments "estimate") those rows."""
        if self.count.size == 0 or self.count.min() < 2 or self.sum_sq is None:
            return float("inf")
        step = self.moment_row_step if row_step is None else row_step
        h = self.height
        if step <= 1:
            bands = [(a, min(a + ESTIMATE_BAND_ROWS, h)) for a in range(0, h, ESTIMATE_BAND_ROWS)]
        else:
            bands = [(r, r + 1) for r in estimate_rows(h, step)]
        total = sum(self._relative_mse_sum(a, b) for a, b in bands)
        rel = float(np.sqrt(total / (3 * self.width * sum(b - a for a, b in bands))))
        return rel if np.isfinite(rel) else float("inf")

    def relative_variance_per_sample(self) -> np.ndarray:
        """(P,) each pixel's relative variance per sample, mean over channels of
        s^2 / (mu^2 + eps) (0 where fewer than 2 samples): the terms of relative_rmse_estimate,
        which is sqrt(mean(this / count)). In bands of rows, as that estimate."""
        h, w = self.height, self.width
        out = np.empty(h * w)
        count = self.count.reshape(h, w, 1)
        for a in range(0, h, ESTIMATE_BAND_ROWS):
            b = min(a + ESTIMATE_BAND_ROWS, h)
            out[a * w : b * w] = (self._relative_terms(a, b) * count[a:b]).mean(axis=2).ravel()
        return out

    def _relative_mse_sum(self, a: int, b: int) -> float:
        """Sum of var / (mu^2 + eps) over rows [a, b) and channels (every count >= 2)."""
        return float(self._relative_terms(a, b).sum())

    def _relative_terms(self, a: int, b: int) -> np.ndarray:
        """(b - a, W, 3) var / (mu^2 + eps) of rows [a, b), var the variance of the mean (0
        where n < 2), computed from rows a-1 .. b with the image's edge rows repeated, as box3
        pads them."""
        h, w = self.height, self.width
        lo, hi = max(a - 1, 0), min(b + 1, h)
        n = self.count.reshape(h, w)[lo:hi, :, None]
        s = self.sum.reshape(h, w, 3)[lo:hi]
        mean = s / np.maximum(n, 1)
        var = variance_of_mean(n, s, self._moments_of_rows(lo, hi))
        edges = ((int(lo == a), int(hi == b)), (0, 0), (0, 0))
        mean, var = np.pad(mean, edges, mode="edge"), np.pad(var, edges, mode="edge")
        mu2 = local_mean_square(mean, var)[1:-1]  # rows a..b-1 with their true neighbours
        return var[1:-1] / (mu2 + REL_EPS)


def _footprint(pixel: np.ndarray) -> tuple[slice | np.ndarray, np.ndarray | None, int]:
    """(where, local, n): the accumulator entries a batch touches, each sample's index among
    them (None for a run: pixels lo, lo + 1, ... once each, the samples' own order), and how
    many. Only those entries are accumulated, not the whole film: a batch covers a run of
    consecutive pixels (render.py), and bincount over all 2M pixels of a 1080p film cost ~90 ms
    per batch. Scattered batches fall back to their unique pixels."""
    # A uniform render's batches are runs: one pass tells (min and max would take two more).
    if is_run(pixel):
        first = int(pixel[0])
        return slice(first, first + pixel.size), None, pixel.size
    lo, hi = int(pixel.min()), int(pixel.max()) + 1
    if hi - lo <= 4 * pixel.size:
        return slice(lo, hi), pixel - lo, hi - lo
    where, local = np.unique(pixel, return_inverse=True)
    return where, local, where.size


class _PerPixel:
    """Sums of a batch's per-sample values over the pixels of its footprint (local indices in
    [0, n); None: a run, one sample each of the n pixels in order, whose sums are the values
    themselves, without a bincount per channel)."""

    def __init__(self, local: np.ndarray | None, n: int) -> None:
        self.local, self.n = local, n
        self.run = local is None

    def total(self, values: np.ndarray | None) -> np.ndarray:
        """(n,) sums of (N,) values (None: of ones, the sample counts)."""
        if self.run:
            return np.ones(self.n, np.uint32) if values is None else values
        return np.bincount(self.local, values, self.n)

    def channels(self, values: np.ndarray) -> np.ndarray:
        """(n, 3) sums of (N, 3) values."""
        if self.run:
            return values
        return np.stack([np.bincount(self.local, values[:, c], self.n) for c in range(3)], axis=1)


def _add_all_or_nothing(increments: list, scratch: list | None = None) -> None:
    """acc[where] += inc for each (acc, where, inc), in the accumulator's own type, all or
    nothing: under bpy a Ctrl-C raises KeyboardInterrupt between any two bytecodes, and a batch
    half added (sums without counts) biased the partial image the render keeps (measured 9
    sigma bright; tests/integration/test_engine_cancel.py). `scratch`: buffers kept between
    calls for the entries' copies (fresh ones cost page faults: 2.7 ms of a 3.4 ms splat)."""
    saved = [_saved(acc[where], scratch, i) for i, (acc, where, _) in enumerate(increments)]
    try:
        for acc, where, inc in increments:
            acc[where] += inc.astype(acc.dtype, copy=False)
    except BaseException:
        for (acc, where, _), old in zip(increments, saved, strict=True):
            acc[where] = old
        raise


def _saved(entries: np.ndarray, scratch: list | None, i: int) -> np.ndarray:
    """A copy of `entries`, in scratch[i] when there is a scratch list (grown as needed)."""
    if scratch is None:
        return entries.copy()
    while len(scratch) <= i:
        scratch.append(np.empty(0))
    buf = scratch[i]
    if buf.dtype != entries.dtype or buf.size < entries.size:
        buf = scratch[i] = np.empty(entries.size, entries.dtype)
    copy = buf[: entries.size].reshape(entries.shape)
    np.copyto(copy, entries)
    return copy


# Rows per band of relative_rmse_estimate (32 rows of 1920 px: about 1.5 MB per temporary).
ESTIMATE_BAND_ROWS = 32


# The relMSE denominator's epsilon: mean((x - r)^2 / (r^2 + 1e-2)) is the relative MSE of pbrt-v4's
# imgtool and of Mitsuba's test suite; it keeps near-black pixels from dominating.
REL_EPS = 1e-2


def box3(img: np.ndarray) -> np.ndarray:
    """3x3 box average of an (H, W, ...) image, edges clamped."""
    h, w = img.shape[:2]
    pad = np.pad(img, ((1, 1), (1, 1)) + ((0, 0),) * (img.ndim - 2), mode="edge")
    return sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3)) / 9.0


def sample_variance(count, total, total_sq, few: float = 0.0) -> np.ndarray:
    """Unbiased sample variance s^2 of each pixel's samples from their count, sum and sum of
    squares: (sum_sq - sum^2 / n) / (n - 1), clamped at 0 (the subtraction cancels to slightly
    below 0 for near-constant samples); `few` where n < 2. `count` broadcasts against `total`."""
    n = np.asarray(count, np.float64)
    spread = np.maximum(total_sq - total * total / np.maximum(n, 1), 0.0)
    return np.where(n >= 2, spread / np.maximum(n - 1, 1), few)


def variance_of_mean(count, total, total_sq, few: float = 0.0) -> np.ndarray:
    """Variance of each pixel's mean, s^2 / n (sample_variance); `few` where n < 2."""
    n = np.asarray(count, np.float64)
    return np.where(n >= 2, sample_variance(n, total, total_sq) / np.maximum(n, 1), few)


def noise_corrected_square(local_mean: np.ndarray, local_var: np.ndarray, k) -> np.ndarray:
    """An estimate of mu^2 not inflated by noise, from the mean m of k pixel means and the mean
    of their variances: E[m^2] = mu^2 + mean(var) / k, so subtract that (clamped at 0)."""
    return np.maximum(local_mean * local_mean - local_var / k, 0.0)


def local_mean_square(mean: np.ndarray, var_of_mean: np.ndarray) -> np.ndarray:
    """mu^2 per pixel from its 3x3 neighbourhood (itself included): a pixel's own x^2
    overestimates mu^2 by var (E[x^2] = mu^2 + var), badly so at a few samples (measured: keeps
    the relative-RMSE estimate within 15% of the truth at 4 spp on both Cornell boxes, where x^2
    gave -54%)."""
    return noise_corrected_square(box3(mean), box3(var_of_mean), 9)
