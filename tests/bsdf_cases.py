"""Closure materials at a single shading point, for the BSDF tests (chi^2, furnace, pdf).

`point(rows, mu)` sets up N identical lanes of one material (closure rows as
scene.Closures.from_rows takes them) seen from view cosine mu in the x-z plane, on a surface
whose normal is +z, through the kernel's own closures.setup. `principled(...)` builds the
Principled BSDF's closures the way the exporter does. Importable as `bsdf_cases` from any test.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ember.kernel import closures
from ember.kernel.scene import (
    CLOSURE_DIFFUSE,
    CLOSURE_GLASS,
    CLOSURE_GLOSSY,
    FRESNEL_F82,
    FRESNEL_NONE,
    FRESNEL_SCHLICK_IOR,
    Closures,
)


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
    """A Glossy BSDF closure of the given roughness (alpha = roughness^2), or anisotropic
    widths (roughness_x, roughness_y)."""
    rx, ry = anisotropy if anisotropy is not None else (roughness, roughness)
    return {
        "kind": CLOSURE_GLOSSY, "weight": colour, "alpha": (rx * rx, ry * ry),
        "fresnel": FRESNEL_NONE, "f0": colour, "multiscatter": multiscatter,
    }  # fmt: skip


def glass(roughness: float, ior: float = 1.5, multiscatter: bool = False, colour=(1, 1, 1)):
    f0 = ((ior - 1) / (ior + 1)) ** 2
    return {
        "kind": CLOSURE_GLASS, "weight": (1, 1, 1), "alpha": (roughness**2,) * 2, "ior": ior,
        "fresnel": FRESNEL_SCHLICK_IOR, "f0": (f0,) * 3, "reflection_tint": colour,
        "transmission_tint": colour, "multiscatter": multiscatter,
    }  # fmt: skip


def principled(base=(0.8, 0.8, 0.8), roughness=0.5, metallic=0.0, ior=1.5, coat=0.0,
               coat_roughness=0.03, multiscatter=True) -> list[dict]:  # fmt: skip
    """The Principled BSDF's closures (dielectric specular over diffuse, a metal share, an
    optional coat), as engine/export/materials.py writes them (Cycles' svm/closure.h)."""

    a = roughness * roughness
    rows, weight = [], 1.0
    if coat > 0:
        rows.append({
            "kind": CLOSURE_GLOSSY, "weight": (coat,) * 3, "alpha": (coat_roughness**2,) * 2,
            "ior": 1.5, "fresnel": 1, "multiscatter": True, "layer_weight": coat,
            "layer": -1,
        })  # fmt: skip
    if metallic > 0:
        rows.append({
            "kind": CLOSURE_GLOSSY, "weight": (metallic,) * 3, "alpha": (a, a),
            "fresnel": FRESNEL_F82, "f0": base, "f82": (1, 1, 1), "multiscatter": multiscatter,
        })  # fmt: skip
        weight = 1 - metallic
    f0 = ((ior - 1) / (ior + 1)) ** 2
    rows.append({
        "kind": CLOSURE_GLOSSY, "weight": (weight,) * 3, "alpha": (a, a), "ior": ior,
        "fresnel": FRESNEL_SCHLICK_IOR, "f0": (f0,) * 3, "multiscatter": multiscatter,
        "layer": 1,
    })  # fmt: skip
    rows.append({"kind": CLOSURE_DIFFUSE, "weight": tuple(weight * b for b in base)})
    if coat > 0:
        rows[0]["layer"] = len(rows) - 1
    return rows


def albedo(rows: list[dict], mu: float, n: int = 1_000_000, seed: int = 0):
    """(mean, standard error) of the sampled weight f cos / pdf: the closures' albedo."""
    _, sh = point(rows, mu, n)
    u = np.random.default_rng(seed).random((3, n)).astype(np.float32)
    w = closures.sample(sh, u).weight.mean(axis=0)
    return float(w.mean()), float(w.std() / np.sqrt(n))
