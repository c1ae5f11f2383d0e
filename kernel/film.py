"""Film: per-pixel float64 accumulators of radiance, its square, and auxiliary passes.

The mean is sum / n; the variance of the mean is the unbiased sample variance divided by n.
Samples are splatted with np.bincount, never `acc[idx] += v` (fancy-index += drops duplicates).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Film:
    height: int
    width: int
    stats: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.height * self.width
        self.sum = np.zeros((n, 3))
        self.sum_sq = np.zeros((n, 3))
        self.count = np.zeros(n)
        self.alpha_sum = np.zeros(n)
        self.depth_sum = np.zeros(n)
        self.depth_count = np.zeros(n)
        self.normal_sum = np.zeros((n, 3))
        self.cost_sum = np.zeros(n)  # rays cast, filled when splat is given costs
        # Alpha taken by holdouts (part of 1 - alpha_sum / count): a transparent film removes
        # the world radiance from camera escapes only (engine/result.py).
        self.holdout_sum = np.zeros(n)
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

    def splat(
        self,
        pixel: np.ndarray,
        radiance: np.ndarray,
        alpha: np.ndarray,
        depth: np.ndarray,
        normal: np.ndarray,
        cost: np.ndarray | None = None,
        holdout: np.ndarray | None = None,
    ) -> None:
        """Add one sample per entry: pixel (N,) int, radiance (N, 3), alpha (N,),
        depth (N,) (inf where the camera ray missed), normal (N, 3), and optionally the rays
        each cast (N,) and the alpha holdouts took (N,)."""
        if pixel.size == 0:
            return
        # Accumulate over the pixels this batch touches only, not the whole film: a batch covers
        # a run of consecutive pixels (render.py), and bincount over all 2M pixels of a 1080p
        # film cost ~90 ms per batch. Scattered batches fall back to their unique pixels.
        lo, hi = int(pixel.min()), int(pixel.max()) + 1
        if hi - lo <= 4 * pixel.size:
            where, local, n = slice(lo, hi), pixel - lo, hi - lo
        else:
            where, local = np.unique(pixel, return_inverse=True)
            n = where.size

        def per_channel(values: np.ndarray) -> np.ndarray:
            return np.stack([np.bincount(local, values[:, c], n) for c in range(3)], axis=1)

        hit = np.isfinite(depth)
        increments = [
            (self.sum, per_channel(radiance)),
            (self.sum_sq, per_channel(radiance * radiance)),
            (self.normal_sum, per_channel(normal)),
            (self.count, np.bincount(local, None, n)),
            (self.alpha_sum, np.bincount(local, alpha, n)),
            (self.depth_sum, np.bincount(local[hit], depth[hit], n)),
            (self.depth_count, np.bincount(local[hit], None, n)),
        ]
        if cost is not None:
            increments.append((self.cost_sum, np.bincount(local, cost, n)))
        if holdout is not None:
            increments.append((self.holdout_sum, np.bincount(local, holdout, n)))
        # All or nothing: under bpy a Ctrl-C raises KeyboardInterrupt between any two bytecodes,
        # and a batch half added (sums without counts) biased the partial image the render keeps
        # (measured 9 sigma bright; tests/integration/test_engine_cancel.py).
        saved = [acc[where].copy() for acc, _ in increments]
        try:
            for acc, inc in increments:
                acc[where] += inc
        except BaseException:
            for (acc, _), old in zip(increments, saved, strict=True):
                acc[where] = old
            raise

    def _image(self, flat: np.ndarray) -> np.ndarray:
        return flat.reshape(self.height, self.width, *flat.shape[1:])

    def mean(self) -> np.ndarray:
        """(H, W, 3) mean radiance; 0 where no sample landed yet."""
        n = np.maximum(self.count, 1)[:, None]
        return self._image(self.sum / n)

    def variance(self) -> np.ndarray:
        """(H, W, 3) variance of the mean (sample variance / n); inf where n < 2."""
        var = variance_of_mean(self.count[:, None], self.sum, self.sum_sq, few=np.inf)
        return self._image(var)

    def sample_counts(self) -> np.ndarray:
        return self._image(self.count)

    def alpha(self) -> np.ndarray:
        """(H, W) fraction of camera rays that hit something (film_transparent)."""
        return self._image(self.alpha_sum / np.maximum(self.count, 1))

    def depth(self) -> np.ndarray:
        """(H, W) mean camera-space depth (along the view axis: Blender's Z pass) of the samples
        that hit; inf where none did."""
        d = np.where(self.depth_count > 0, self.depth_sum / np.maximum(self.depth_count, 1), np.inf)
        return self._image(d)

    def normal(self) -> np.ndarray:
        """(H, W, 3) mean world-space shading normal at the camera hit (0 where rays missed)."""
        return self._image(self.normal_sum / np.maximum(self.count, 1)[:, None])

    def standard_error(self) -> np.ndarray:
        """(H, W, 3) standard error of each pixel's mean (the 'Noise' pass); 0 where n < 2."""
        var = self.variance()
        return np.sqrt(np.where(np.isfinite(var), var, 0.0))

    def relative_rmse_estimate(self, row_step: int = 1) -> float:
        """Estimated relative RMSE of the image, sqrt(mean(var / (mu^2 + eps))), from the film's
        own sample variance (no reference needed); see `local_mean_square` for mu^2. inf while
        a pixel has fewer than 2 samples. Computed in bands of rows so the temporaries stay in
        cache (2-3x faster than whole-image arrays at 1080p). row_step > 1 averages over every
        row_step-th row only, each with its full 3x3 neighbourhood: about row_step times
        cheaper, for progressive displays (the mean over a systematic sample of rows)."""
        if self.count.size == 0 or self.count.min() < 2:
            return float("inf")
        h = self.height
        if row_step <= 1:
            bands = [(a, min(a + ESTIMATE_BAND_ROWS, h)) for a in range(0, h, ESTIMATE_BAND_ROWS)]
        else:
            bands = [(r, r + 1) for r in range(min(row_step // 2, h - 1), h, row_step)]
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
        var = variance_of_mean(n, s, self.sum_sq.reshape(h, w, 3)[lo:hi])
        edges = ((int(lo == a), int(hi == b)), (0, 0), (0, 0))
        mean, var = np.pad(mean, edges, mode="edge"), np.pad(var, edges, mode="edge")
        mu2 = local_mean_square(mean, var)[1:-1]  # rows a..b-1 with their true neighbours
        return var[1:-1] / (mu2 + REL_EPS)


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
