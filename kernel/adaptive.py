"""Adaptive sampling's decisions: where a noise target's samples go.

The aim is the allocation that minimises the image's relative MSE, mean_i(v_i / n_i), for a
given cost sum_i(c_i n_i), with v_i a pixel's relative variance per sample and c_i its rays
per sample: n_i = k sqrt(v_i / c_i) (Lagrange; the same optimum as Neyman allocation in
stratified sampling, Cochran, "Sampling Techniques", 3rd ed., section 5.5). Its shape
sqrt(v_i / c_i) is estimated once, from a uniform pilot; later rounds only raise the global k
until the image's estimated error meets the target (render.py).

Unbiasedness. A pixel's shape is computed from its *neighbours'* pilot samples only, never from
its own (`neighbour_mean` leaves the centre out and never repeats a border pixel). Its sample
count is then a function of other pixels' samples and of image-wide sums (the shrinkage below,
k, the stopping test) to which it contributes 1/P of P pixels, the same dependence that stopping
any render at a noise target has. So given its count, a pixel's mean is an average of i.i.d.
samples and every sample reaches the image; none is spent on decisions alone.
(Deciding from a pixel's own samples, even from a separate half shown in the image as Cycles
does, correlates its count with its own noise: a firefly buys more samples that dilute it.)

Robustness. A variance estimated from a few samples is heavy-tailed, and an allocation that
follows noise is worse than uniform (the neighbour shape unshrunk, from a 16-spp pilot, on the
small-light Cornell box at 64 px: 0.68-1.09x uniform's efficiency in rays, mostly below 1).
So the shape is shrunk toward uniform by a factor chosen by cross-validation: the pilot is
split into two halves by sample index; the shape from one half is scored by the other half's
per-pixel variances (independent of it, so the score is an unbiased estimate of the relMSE
that shape would give), and the shrinkage with the best score is applied to the full pilot's
shape. Where the estimates carry no signal, uniform sampling scores best and is kept.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .film import REL_EPS, Film, noise_corrected_square, sample_variance

# Candidate amounts by which the shape follows the estimated relative variance: 1 = as
# estimated, 0 = not at all (n_i proportional to 1 / sqrt(c_i): only the costs differ).
# Uniform sampling (n_i equal) is always a candidate too.
SHRINKAGES = (0.0, 0.25, 0.5, 0.75, 1.0)
SHAPE_FLOOR = 0.1  # no pixel's share falls below this fraction of the mean share
# Cross-validation scores are means over pixels: over ~2^18 of them (every k-th) they are as
# good as over all 2M of a 1080p frame, at an eighth of the time.
SCORE_PIXELS = 1 << 18


class DecisionCancelled(Exception):
    """A stop request arrived while the allocation was being computed."""


@dataclass(frozen=True)
class Moments:
    """Per-pixel sample count, sum and sum of squares of a set of samples, (P,) and (P, 3)."""

    count: np.ndarray
    sum: np.ndarray
    sum_sq: np.ndarray

    @staticmethod
    def of(film: Film) -> Moments:
        """A view of the film's accumulators (decisions are made while nothing is splatting)."""
        return Moments(film.count, film.sum, film.sum_sq)

    def rows(self, a: int, b: int, width: int) -> Moments:
        """Image rows [a, b): a contiguous run of pixels, as views."""
        flat = slice(a * width, b * width)
        return Moments(self.count[flat], self.sum[flat], self.sum_sq[flat])

    def __sub__(self, other: Moments) -> Moments:
        return Moments(self.count - other.count, self.sum - other.sum, self.sum_sq - other.sum_sq)

    def mean_and_variance(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) mean and unbiased sample variance per sample (0 where fewer than 2 samples)."""
        n = self.count[:, None]
        return self.sum / np.maximum(n, 1), sample_variance(n, self.sum, self.sum_sq)


def neighbour_mean(img: np.ndarray) -> np.ndarray:
    """Mean over each pixel's up to 8 neighbours inside the image, the pixel itself excluded,
    of an (H, W, ...) array; the image mean where a pixel has no neighbour (a 1x1 image)."""
    h, w = img.shape[:2]
    # Zeros outside, so borders are not repeated; the centre is left out of the sum, not
    # subtracted from it (a subtraction would leak rounding of the pixel's own value).
    pad = np.pad(img, ((1, 1), (1, 1)) + ((0, 0),) * (img.ndim - 2))
    band = pad[:-2] + pad[1:-1]  # 3-row sums, in place: at 1080p each temporary is 150 MB
    band += pad[2:]
    total = band[:, :-2] + band[:, 2:]
    total += pad[:-2, 1:-1]
    total += pad[2:, 1:-1]
    # Neighbours inside the image: (pixels in the 3-row band) x (in the 3-column band) - 1.
    in_rows = np.minimum(np.arange(h), 1) + np.minimum(h - 1 - np.arange(h), 1) + 1
    in_cols = np.minimum(np.arange(w), 1) + np.minimum(w - 1 - np.arange(w), 1) + 1
    count = (in_rows[:, None] * in_cols[None, :] - 1).reshape(h, w, *([1] * (img.ndim - 2)))
    if count.max() == 0:
        return np.broadcast_to(img.mean(axis=(0, 1)), img.shape).copy()
    total /= count
    return total


# Rows per band of relative_variances: whole-image temporaries at 1080p are 150 MB each, and
# first-touching fresh memory for them cost more than the arithmetic (the whole 1080p decision,
# allocation_from_pilot: 5.9 s with whole-image arrays, 2.4 s in bands).
BAND_ROWS = 32


def relative_variances(
    m: Moments,
    h: int,
    w: int,
    minus: Moments | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(P,) relative variances per sample, s^2 / (mu^2 + eps) averaged over channels, with mu^2
    from the neighbours' means (noise-corrected as in film.local_mean_square): with s^2 the mean
    of the neighbours' sample variances (the allocation's estimate), and with the pixel's own
    (the cross-validation's score). Of the samples of m, less those of `minus` if given.
    Computed in bands of rows, each with its neighbour rows; should_stop() is polled between
    bands (raises DecisionCancelled), so a cancel never waits for a whole 1080p pass."""
    from_neighbours, own = np.empty(h * w), np.empty(h * w)
    for a in range(0, h, BAND_ROWS):
        if should_stop is not None and should_stop():
            raise DecisionCancelled
        b = min(a + BAND_ROWS, h)
        lo, hi = max(a - 1, 0), min(b + 1, h)
        rows = m.rows(lo, hi, w) if minus is None else m.rows(lo, hi, w) - minus.rows(lo, hi, w)
        nb, ow = _relative_variances_of_rows(rows, hi - lo, w)
        # A neighbour row that is not the image's border was treated as one: it is cut off.
        keep = slice((a - lo) * w, (b - lo) * w)
        from_neighbours[a * w : b * w], own[a * w : b * w] = nb[keep], ow[keep]
    return from_neighbours, own


def _relative_variances_of_rows(m: Moments, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    mean, s2 = m.mean_and_variance()
    mean, s2 = mean.reshape(h, w, 3), s2.reshape(h, w, 3)
    n = np.maximum(m.count, 1).reshape(h, w, 1)
    # One pass over the stacked channels: neighbours' mean, var of the mean, and s^2.
    nb = neighbour_mean(np.concatenate([mean, s2 / n, s2], axis=2))
    # The neighbours' mean over about 8 of them (fewer at borders: the correction is approximate
    # there, as it only keeps noise from inflating mu^2).
    inv = 1.0 / (noise_corrected_square(nb[..., 0:3], nb[..., 3:6], 8) + REL_EPS)
    return (nb[..., 6:9] * inv).mean(axis=2).ravel(), (s2 * inv).mean(axis=2).ravel()


def relmse_score(shape: np.ndarray, cost: np.ndarray, v: np.ndarray) -> float:
    """mean(v / n) with n proportional to `shape` at the cost of one sample per pixel,
    sum(c n) = sum(c); uniform sampling scores mean(v)."""
    n = shape * (cost.sum() / max(float((shape * cost).sum()), 1e-300))
    return float((v / np.maximum(n, 1e-300)).mean())


def shrink(rel: np.ndarray, amount: float) -> np.ndarray:
    return rel.mean() + amount * (rel - rel.mean())


def floored_shape(rel: np.ndarray, cost: np.ndarray) -> np.ndarray:
    shape = np.sqrt(np.maximum(rel, 0.0) / cost)
    return np.maximum(shape, SHAPE_FLOOR * shape.mean())


@dataclass(frozen=True)
class Allocation:
    shape: np.ndarray  # (P,) samples per pixel are k * shape for the image-wide k
    shrinkage: float  # the cross-validated amount; -1 = uniform sampling was the best
    predicted_gain: float  # cross-validated relMSE of uniform / of this shape, equal cost


def allocation_from_pilot(
    pilot: Moments,
    half: Moments,
    cost: np.ndarray,
    h: int,
    w: int,
    should_stop: Callable[[], bool] | None = None,
) -> Allocation:
    """The shape of the sample allocation, from a pilot and one half of it (module docstring).
    cost: (P,) rays per sample of each pixel's pilot samples."""
    cost_nb = np.maximum(neighbour_mean(cost.reshape(h, w)), 1.0).ravel()
    full = relative_variances(pilot, h, w, should_stop=should_stop)[0]
    if min(half.count.min(), (pilot.count - half.count).min()) < 2:
        return Allocation(np.ones_like(cost_nb), -1.0, 1.0)  # too few samples to tell
    nb_a, own_a = relative_variances(half, h, w, should_stop=should_stop)
    nb_b, own_b = relative_variances(pilot, h, w, minus=half, should_stop=should_stop)
    # (shape estimate from one half, the other half's own per-pixel variance to score it by),
    # on every k-th pixel.
    every = slice(None, None, max(1, cost_nb.size // SCORE_PIXELS))
    halves = [(nb_a[every], own_b[every]), (nb_b[every], own_a[every])]
    cost_scored = cost_nb[every]

    def shape(rel: np.ndarray, amount: float, cost: np.ndarray) -> np.ndarray:
        return floored_shape(shrink(rel, amount), cost)

    uniform = np.ones_like(cost_scored)
    base = sum(relmse_score(uniform, cost_scored, v) for _, v in halves)
    scores = [
        sum(relmse_score(shape(r, s, cost_scored), cost_scored, v) for r, v in halves)
        for s in SHRINKAGES
    ]
    best = int(np.argmin(scores))
    if not scores[best] < base:  # ties go to uniform sampling
        return Allocation(np.ones_like(cost_nb), -1.0, 1.0)
    amount = SHRINKAGES[best]
    return Allocation(shape(full, amount, cost_nb), amount, base / scores[best])


def samples_to_add(
    shape: np.ndarray,
    done: np.ndarray,
    rel_var: np.ndarray,
    target: float,
    cap: int,
    growth: float,
) -> np.ndarray:
    """(P,) samples to add so that the predicted relMSE, mean(rel_var / n), reaches target^2,
    with n = max(done, ceil(k shape)) <= cap for the smallest such k; the image's total
    samples grow at most `growth`-fold in one call. Zeros when nothing can be added."""

    def counts(k: float) -> np.ndarray:
        return np.clip(np.ceil(k * shape), done, cap)

    def predicted(k: float) -> float:
        return float((rel_var / np.maximum(counts(k), 1)).mean())

    def total(k: float) -> float:
        return float(counts(k).sum())

    live = shape > 0
    if not live.any():
        return np.zeros_like(done)
    k_lo = float((done[live] / shape[live]).min())
    k_hi = float((cap / shape[live]).max())
    budget = growth * max(float(done.sum()), 1.0)
    goal = target * target
    if predicted(k_hi) <= goal:
        k_hi = _bisect(lambda k: predicted(k) <= goal, k_lo, k_hi)
    if total(k_hi) > budget:
        k_hi = _bisect(lambda k: total(k) > budget, k_lo, k_hi, want_last_false=True)
    return (counts(k_hi) - done).astype(np.int64)


def _bisect(pred, lo: float, hi: float, want_last_false: bool = False) -> float:
    """For a monotone predicate false at lo and true at hi: the smallest k found true, or with
    want_last_false the largest found false, to 1e-4 relative (counts to 0.01%; each step
    costs a pass over every pixel, so a 1080p round stays in tens of milliseconds)."""
    lo = max(lo, 1e-300)
    for _ in range(60):
        mid = float(np.sqrt(lo * hi))
        if pred(mid):
            hi = mid
        else:
            lo = mid
        if hi <= lo * (1 + 1e-4):
            break
    return lo if want_last_false else hi
