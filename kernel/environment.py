"""An environment image as a light: its radiance in any direction and importance sampling.

Projections follow Cycles (kernel/camera/projection.h): equirectangular u = (pi - atan2(y, x)) /
2 pi, v = 1 - theta / pi with theta the angle from +Z, so dw = 2 pi^2 sin(theta) du dv; mirror
ball: (u, v) on the disk of an orthographic photo of a mirror ball, whose reflection doubles
each normal's angle to the view axis, so dw = 4 dA = 16 du dv inside the disk (dA = sin a cos a
da dphi on the disk, dw = sin 2a d(2a) dphi).

Sampling is PBRT 4th ed. section 12.5.2's: a piecewise-constant 2D distribution over cells of
the image, each weighted by the integral of the filtered image over it (textures.cell_weights)
times the solid angle a unit of (u, v) spans at its centre, inverted through the marginal
distribution of rows and each row's conditional distribution of columns. The inversion is
continuous in the uniforms, so the sampler's stratification carries over to directions. Images
wider than MAX_CELLS_WIDE are summed into coarser cells (exact sums: only the shape of the
density changes, never its correctness).

Directions go through the Mapping node's linear map M: a world direction d looks up
c = M d / |M d|, whose solid angle changes by |det M| / |M d|^3 (the Jacobian of d -> c), so
pdf_world(d) = pdf_texture(c) |det M| / |M d|^3.
"""

from __future__ import annotations

import numpy as np

from .sampling import INV_4PI, INV_PI, square_to_uniform_sphere
from .scene import Environment
from .textures import cell_weights, lookup, srgb_to_linear
from .vec import F32, normalize

DISTANT = 1e30  # lights.DISTANT: shadow rays toward lights at infinity
MAX_CELLS_WIDE = 4096  # at most 4096 x 2048 cells: 8.4 M, 67 MB of float64 cumulative sums
MIN_SIN_THETA = 1e-7  # the poles' pdf stays finite (a direction exactly there has weight ~0)


def equirectangular_uv(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of (3, N) unit directions."""
    u = (np.pi - np.arctan2(c[1], c[0])) * (0.5 * INV_PI)
    v = 1 - np.arccos(np.clip(c[2], -1, 1)) * INV_PI
    return u, v


def equirectangular_direction(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    phi = np.pi - 2 * np.pi * u
    theta = np.pi * (1 - v)
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)])


def mirror_ball_uv(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of (3, N) unit directions: the ball's normal halfway between c and the view
    direction -Y (Cycles' direction_to_mirrorball)."""
    h = np.stack([c[0], c[1] - 1, c[2]])
    div = 2 * np.sqrt(np.maximum(-0.5 * h[1], 0))
    h = h / np.where(div > 0, div, 1)
    return 0.5 * (h[0] + 1), 0.5 * (h[2] + 1)


def mirror_ball_direction(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(directions, inside the disk) of (u, v); outside the disk directions are (0, 0, 0)."""
    x, z = 2 * u - 1, 2 * v - 1
    r2 = x * x + z * z
    inside = r2 <= 1
    n = np.stack([x, -np.sqrt(np.maximum(1 - r2, 0)), z])
    # Reflect I = (0, -1, 0) about the normal: 2 (n . I) n - I.
    d = 2 * (-n[1]) * n
    d[1] += 1
    return np.where(inside, d, 0), inside


class EnvironmentEmitter:
    """Radiance lookups, sampling and pdfs of one Environment, in the kernel's radiance units
    (divided by `radiance_scale`). `pmf` is its light-selection probability (lights.py)."""

    def __init__(
        self,
        env: Environment,
        radiance_scale: float,
        scene_radius: float,
        importance: bool = True,
    ) -> None:
        self.env = env
        self.importance = importance  # False: NEE samples the sphere uniformly
        self.strength = (env.strength / radiance_scale).reshape(3, 1)
        self.m = env.texture_from_world
        self.m_inv = np.linalg.inv(self.m)
        self.det = abs(float(np.linalg.det(self.m)))
        self.mirror = env.projection == "mirror_ball"
        self.decode = srgb_to_linear if env.encoding == "srgb" else None
        self._build_distribution()
        # Power of a distant emitter seen by the scene's bounding sphere: pi R^2 times the
        # radiance integrated over directions (channel sums, as every light's weight).
        self.power = np.pi * max(scene_radius, 1e-30) ** 2 * self.integral
        self.present = self.power > 0
        self.pmf = 0.0

    def _build_distribution(self) -> None:
        env = self.env
        h, w, _ = env.image.shape
        factor = _cell_factor(h, w)
        cells = cell_weights(
            env.image, env.interpolation, env.extension, factor, self.strength.ravel(),
            self.decode,
        )  # fmt: skip
        rows, cols = cells.shape
        self.rows, self.cols = rows, cols
        centre_u = (np.arange(cols) + 0.5) / cols
        centre_v = (np.arange(rows) + 0.5) / rows
        if self.mirror:
            # 16 du dv inside the disk; a cell counts if any of it is inside (nearest point).
            du = np.maximum(np.abs(centre_u - 0.5) - 0.5 / cols, 0)
            dv = np.maximum(np.abs(centre_v - 0.5) - 0.5 / rows, 0)
            jacobian = 16.0 * ((du[None, :] ** 2 + dv[:, None] ** 2) <= 0.25)
        else:
            jacobian = 2 * np.pi**2 * np.sin(np.pi * (1 - centre_v))[:, None]
        # Texel areas -> (u, v) areas: cells of the radiance integral over directions. In place:
        # an 8K image has 8 M cells, 64 MB an array.
        weight = cells
        weight *= jacobian / (h * w)
        cdf = np.empty(weight.size + 1)
        cdf[0] = 0.0
        np.cumsum(weight.ravel(), out=cdf[1:])
        total = float(cdf[-1])
        self.integral = total
        if total > 0:
            cdf[1:] /= total
            weight *= rows * cols / total
        self.cdf = cdf if total > 0 else np.zeros(1)
        self.row_cdf = self.cdf[::cols]  # cdf at each row's start, and 1 at the end
        self.cell_pdf = weight.ravel()

    # ---- lookups ----------------------------------------------------------------------------
    def texture_direction(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(c, |M d|): the unit direction the image is looked up in, for (3, N) unit d."""
        md = np.einsum("ij,jn->in", self.m, d.astype(np.float64))
        return normalize(md)

    def uv(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return mirror_ball_uv(c) if self.mirror else equirectangular_uv(c)

    def radiance(self, d: np.ndarray) -> np.ndarray:
        """(3, N) float64 radiance arriving from (3, N) unit directions d (toward the sky)."""
        c, _ = self.texture_direction(d)
        u, v = self.uv(c)
        env = self.env
        rgb = lookup(env.image, u, v, env.interpolation, env.extension)
        if self.decode is not None:
            rgb = self.decode(rgb)
        return rgb * self.strength

    def pdf(self, d: np.ndarray) -> np.ndarray:
        """(N,) float32 solid-angle pdf of sampling d, selection probability included."""
        if not self.importance:
            return np.full(d.shape[1], F32(self.pmf * INV_4PI))
        c, md_len = self.texture_direction(d)
        u, v = self.uv(c)
        cell = self._cell(u, v)
        with np.errstate(divide="ignore", over="ignore"):
            pdf_uv = self.cell_pdf[cell]
            pdf_c = pdf_uv / self._uv_jacobian(c)
            pdf = self.pmf * pdf_c * self.det / md_len**3
        return np.where(np.isfinite(pdf), pdf, 0).astype(F32)

    def _cell(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        col = np.clip((u * self.cols).astype(np.int64), 0, self.cols - 1)
        row = np.clip((v * self.rows).astype(np.int64), 0, self.rows - 1)
        return row * self.cols + col

    def _uv_jacobian(self, c: np.ndarray) -> np.ndarray:
        """dw / (du dv) at unit texture directions c."""
        if self.mirror:
            return np.full(c.shape[1], 16.0)
        sin_theta = np.sqrt(np.maximum(1 - c[2].astype(np.float64) ** 2, 0))
        return 2 * np.pi**2 * np.maximum(sin_theta, MIN_SIN_THETA)

    # ---- sampling ---------------------------------------------------------------------------
    def sample(self, out, sel, p: np.ndarray, idx: np.ndarray, u: np.ndarray) -> None:
        """NEE samples for lanes `sel` (lights.LightSampler's interface; p and idx unused: the
        environment looks the same from every point)."""
        d, pdf = self.sample_directions(u)
        valid = pdf > 0  # not outside a mirror ball's disk
        out.put(sel, d, DISTANT, self.radiance(d), np.where(valid, pdf, F32(1)), valid)

    def sample_directions(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(directions (3, N) float32, pdf (N,) float32 incl. selection) for (2, N) uniforms.
        A sample outside a mirror ball's disk gets pdf 0 (no light)."""
        if not self.importance:
            d = square_to_uniform_sphere(u)
            return d, self.pdf(d)
        u0 = u[0].astype(np.float64)
        u1 = u[1].astype(np.float64)
        row = np.clip(np.searchsorted(self.row_cdf, u0, side="right") - 1, 0, self.rows - 1)
        r0, r1 = self.row_cdf[row], self.row_cdf[row + 1]
        fv = (u0 - r0) / np.where(r1 > r0, r1 - r0, 1)
        # Within the row: the same global cdf, searched between the row's bounds.
        target = r0 + u1 * (r1 - r0)
        cell = np.searchsorted(self.cdf, target, side="right") - 1
        cell = np.clip(cell, row * self.cols, row * self.cols + self.cols - 1)
        c0, c1 = self.cdf[cell], self.cdf[cell + 1]
        fu = (target - c0) / np.where(c1 > c0, c1 - c0, 1)
        col = cell - row * self.cols
        uu = (col + np.clip(fu, 0, 1)) / self.cols
        vv = (row + np.clip(fv, 0, 1)) / self.rows
        if self.mirror:
            c, inside = mirror_ball_direction(uu, vv)
        else:
            c, inside = equirectangular_direction(uu, vv), np.ones(uu.size, bool)
        d, _ = normalize(np.einsum("ij,jn->in", self.m_inv, c))
        pdf = self.pdf(d.astype(F32)) * inside
        return d.astype(F32), pdf.astype(F32)


def _cell_factor(h: int, w: int) -> int:
    """The smallest number of texels a cell spans per axis that keeps it at most
    MAX_CELLS_WIDE cells wide and divides both sides (1 if none does)."""
    g = np.gcd(h, w)
    for k in range(-(-w // MAX_CELLS_WIDE), g + 1):
        if g % k == 0:
            return k
    return 1
