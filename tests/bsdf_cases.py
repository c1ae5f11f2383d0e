"""Closure materials at a single shading point, for the BSDF tests (chi^2, furnace, pdf).

`point(rows, mu)` sets up N identical lanes of one material (closure rows as
scene.Closures.from_rows takes them) seen from view cosine mu in the x-z plane, on a surface
whose normal is +z, through the kernel's own closures.setup. The closures come from
kernel/shaders.py, as the exporter makes them. Importable as `bsdf_cases` from any test.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ember.kernel import closures, shaders
from ember.kernel.scene import Closures


def view(mu: float) -> np.ndarray:
    return np.array([np.sqrt(max(0.0, 1 - mu * mu)), 0.0, mu], np.float32)


def point(rows: list[dict], mu: float, n: int = 1, front: bool = True):
    """(table, shading) of n lanes of one material at view cosine mu."""
    rows = [{"material": 0, **r} for r in rows]
    table = closures.ClosureTable(Closures.from_rows(rows), 1)
    z = np.tile(np.array([[0.0], [0.0], [1.0]], np.float32), (1, n))
    wo = np.tile(view(mu)[:, None], (1, n))
    si = SimpleNamespace(
        mat=np.zeros(n, np.int64), ng=z, ns=z, wo=wo, front=np.full(n, front), tangent=None
    )
    return table, closures.setup(table, si, np.arange(n), False)


def glossy(roughness: float, multiscatter: bool = False, anisotropy=None, colour=(1, 1, 1)):
    """A Glossy BSDF's closure (alpha = roughness^2), or one of anisotropic widths
    (roughness_x, roughness_y) about the shading frame's tangents."""
    if anisotropy is None:
        return shaders.glossy(colour, roughness, multiscatter=multiscatter)[0]
    (rx, ry), row = anisotropy, shaders.glossy(colour, 0.0, multiscatter=multiscatter)[0]
    return {**row, "alpha": (rx * rx, ry * ry)}


def glass(roughness: float, ior: float = 1.5, multiscatter: bool = False, colour=(1, 1, 1)):
    return shaders.glass(colour, roughness, ior, multiscatter)[0]


def principled(base=(0.8, 0.8, 0.8), roughness=0.5, metallic=0.0, ior=1.5, coat=0.0,
               coat_roughness=0.03, multiscatter=True) -> list[dict]:  # fmt: skip
    """The Principled BSDF's closures, as the exporter makes them (kernel/shaders.py)."""
    rows, _ = shaders.principled(
        base, metallic, roughness, ior, coat_weight=coat, coat_roughness=coat_roughness,
        multiscatter=multiscatter,
    )  # fmt: skip
    return rows


def albedo(rows: list[dict], mu: float, n: int = 1_000_000, seed: int = 0):
    """(mean, standard error) of the sampled weight f cos / pdf: the closures' albedo."""
    _, sh = point(rows, mu, n)
    u = np.random.default_rng(seed).random((3, n)).astype(np.float32)
    w = closures.sample(sh, u).weight.mean(axis=0)
    return float(w.mean()), float(w.std() / np.sqrt(n))
