"""Pearson chi^2 goodness-of-fit harness shared by the sampler and BSDF tests.

Method of Mitsuba 3's `mitsuba.chi2` and pbrt-v4's sampling tests: samples are histogrammed on an
equal-area grid; expected counts are the sampler's own pdf integrated over each cell (midpoint
sub-sampling); cells expecting fewer than 5 samples are pooled; the statistic's p-value
(regularised upper incomplete gamma, Numerical Recipes 3rd ed. 6.2) is compared with a
Sidak-corrected significance by each test file. Directions use (cos theta, phi) cells over a
spherical cap z >= c0 (c0 = -1 is the whole sphere).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MIN_EXPECTED = 5.0
IRES = 16  # sub-samples per cell side for the expected counts


def sidak(alpha: float, cases: int) -> float:
    """Per-case significance that keeps the family-wise false-failure rate at alpha."""
    return 1.0 - (1.0 - alpha) ** (1.0 / cases)


def gamma_q(a: float, x: float) -> float:
    """Regularised upper incomplete gamma Q(a, x) (Numerical Recipes 3rd ed., section 6.2:
    series for x < a + 1, Lentz's continued fraction otherwise)."""
    if x <= 0:
        return 1.0
    log_prefix = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1:
        term = total = 1.0 / a
        ap = a
        while abs(term) > abs(total) * 1e-16:
            ap += 1.0
            term *= x / ap
            total += term
        return max(0.0, 1.0 - total * math.exp(log_prefix))
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    i = 1
    while True:
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        i += 1
        if abs(delta - 1.0) < 1e-16:
            return math.exp(log_prefix) * h


@dataclass(frozen=True)
class Chi2Result:
    statistic: float
    dof: int
    p_value: float
    cells: int


def pearson_chi2(observed: np.ndarray, expected: np.ndarray) -> Chi2Result:
    """Pearson's chi^2 after pooling the cells expecting < 5 samples (Mitsuba's ChiSquareTest):
    the pool is one cell if it expects >= 5, else it joins the smallest remaining cell."""
    observed = np.asarray(observed, np.float64).ravel()
    expected = np.asarray(expected, np.float64).ravel()
    # A sample where the pdf is exactly zero is an outright failure, whatever chi^2 says.
    impossible = observed[expected == 0].sum()
    assert impossible == 0, f"{impossible:.0f} samples fell where the pdf is 0"
    small = expected < MIN_EXPECTED
    obs, exp = list(observed[~small]), list(expected[~small])
    pool_o, pool_e = observed[small].sum(), expected[small].sum()
    if pool_e >= MIN_EXPECTED:
        obs.append(pool_o)
        exp.append(pool_e)
    elif pool_e > 0 or pool_o > 0:
        k = int(np.argmin(exp))
        obs[k] += pool_o
        exp[k] += pool_e
    o, e = np.array(obs), np.array(exp)
    stat = float(((o - e) ** 2 / e).sum())
    dof = o.size - 1
    return Chi2Result(stat, dof, gamma_q(0.5 * dof, 0.5 * stat), o.size)


# ---- spherical binning -----------------------------------------------------------------------


@dataclass(frozen=True)
class Cap:
    """The spherical cap z >= c0 mapped to the unit square equal-area: x = (1 - z) / (1 - c0),
    y = phi / 2 pi, so d omega = 2 pi (1 - c0) dx dy."""

    c0: float

    @property
    def span(self) -> float:
        return 1.0 - self.c0

    def to_square(self, w: np.ndarray) -> np.ndarray:
        # 1 - z = (x^2 + y^2) / (1 + z) keeps its relative precision in narrow caps.
        rho2 = w[:, 0] ** 2 + w[:, 1] ** 2
        one_minus_z = np.where(w[:, 2] > 0, rho2 / (1.0 + np.abs(w[:, 2])), 1.0 - w[:, 2])
        phi = np.arctan2(w[:, 1], w[:, 0]) % (2 * np.pi)
        return np.column_stack([one_minus_z / self.span, phi / (2 * np.pi)])

    def from_square(self, xy: np.ndarray) -> np.ndarray:
        one_minus_z = xy[:, 0] * self.span
        z = 1.0 - one_minus_z
        r = np.sqrt(np.maximum(0.0, one_minus_z * (2.0 - one_minus_z)))
        phi = 2 * np.pi * xy[:, 1]
        return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def histogram(xy: np.ndarray, nx: int, ny: int) -> tuple[np.ndarray, int]:
    """(nx, ny) counts of points in [0, 1)^2 and the number of points outside it."""
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < 1) & (xy[:, 1] >= 0) & (xy[:, 1] < 1)
    ix = np.minimum((xy[inside, 0] * nx).astype(np.int64), nx - 1)
    iy = np.minimum((xy[inside, 1] * ny).astype(np.int64), ny - 1)
    counts = np.bincount(ix * ny + iy, minlength=nx * ny).reshape(nx, ny)
    return counts, int((~inside).sum())


def integrate_cells(
    density: Callable[[np.ndarray], np.ndarray], nx: int, ny: int, ires: int = IRES
) -> np.ndarray:
    """(nx, ny) integrals of a density on [0, 1]^2 by ires x ires midpoints per cell."""
    sub = (np.arange(ires) + 0.5) / ires
    gx = ((np.arange(nx)[:, None] + sub[None, :]) / nx).ravel()
    gy = ((np.arange(ny)[:, None] + sub[None, :]) / ny).ravel()
    out = np.empty((nx, ny))
    for i in range(nx):  # one row of cells at a time bounds memory
        x = gx[i * ires : (i + 1) * ires]
        xx, yy = np.meshgrid(x, gy, indexing="ij")
        f = density(np.column_stack([xx.ravel(), yy.ravel()])).reshape(ires, ny, ires)
        out[i] = f.mean(axis=(0, 2)) / (nx * ny)
    return out


@dataclass(frozen=True)
class ThetaCap:
    """The cap within angle theta_max of +z mapped to the unit square by angle: theta =
    theta_max g(x), y = phi / 2 pi, so d omega = 2 pi theta_max g'(x) sin(theta) dx dy
    (`weight`). g(x) = x ("linear") keeps cells small in angle at both poles (an equal-area grid
    puts the peak of a narrow lobe at a pole into one cell); x^2 ("square") makes them finer
    still about +z, 3x^2 - 2x^3 ("smooth") about both poles, where lobes' peaks are."""

    theta_max: float
    mapping: str = "linear"

    def _g(self, x):
        if self.mapping == "square":
            return x * x, 2 * x
        if self.mapping == "smooth":
            return x * x * (3 - 2 * x), 6 * x * (1 - x)
        return x, np.ones_like(x)

    def to_square(self, w: np.ndarray) -> np.ndarray:
        t = np.clip(np.arctan2(np.hypot(w[:, 0], w[:, 1]), w[:, 2]) / self.theta_max, 0, None)
        if self.mapping == "square":
            x = np.sqrt(t)
        elif self.mapping == "smooth":  # the inverse of smoothstep
            x = 0.5 - np.sin(np.arcsin(np.clip(1 - 2 * t, -1, 1)) / 3)
        else:
            x = t
        phi = np.arctan2(w[:, 1], w[:, 0]) % (2 * np.pi)
        return np.column_stack([x, phi / (2 * np.pi)])

    def from_square(self, xy: np.ndarray) -> np.ndarray:
        theta = self.theta_max * self._g(xy[:, 0])[0]
        phi = 2 * np.pi * xy[:, 1]
        s = np.sin(theta)
        return np.column_stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)])

    def weight(self, xy: np.ndarray) -> np.ndarray:
        g, dg = self._g(xy[:, 0])
        return 2 * np.pi * self.theta_max * dg * np.sin(self.theta_max * g)
