"""Synthetic environment images shared by the environment tests.

Importable as `environments` from any test (tests/conftest.py puts this folder on sys.path).
"""

from __future__ import annotations

import numpy as np

from ember.kernel import Environment
from ember.kernel.environment import equirectangular_direction


def sky_with_sun(
    width: int = 64, sun_radiance: float = 2000.0, sun_theta: float = 0.7, sun_phi: float = 0.5
) -> np.ndarray:
    """(width / 2, width, 3) float32 equirectangular HDR: a blue-to-white sky gradient over a
    darker ground, and a sun of a few texels (Gaussian falloff) at polar angle sun_theta from
    +Z, azimuth sun_phi from +X."""
    h = width // 2
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    d = equirectangular_direction(uu.ravel(), vv.ravel()).reshape(3, h, width)
    up = np.clip(d[2], 0, 1)
    sky = np.stack([0.4 + 0.6 * (1 - up), 0.6 + 0.4 * (1 - up), np.ones_like(up)], axis=-1)
    ground = np.array([0.15, 0.12, 0.1])
    image = np.where((d[2] > 0)[..., None], sky, ground)
    sun = np.array(
        [
            np.sin(sun_theta) * np.cos(sun_phi),
            np.sin(sun_theta) * np.sin(sun_phi),
            np.cos(sun_theta),
        ]
    )
    cos_to_sun = np.einsum("k,khw->hw", sun, d)
    texel = np.pi / h
    blob = np.exp(-((np.arccos(np.clip(cos_to_sun, -1, 1)) / texel) ** 2))
    image = image + sun_radiance * blob[..., None] * np.array([1.0, 0.9, 0.7])
    return image.astype(np.float32)


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def environment_cases(sun_radiance: float = 2000.0) -> dict[str, Environment]:
    """Environments covering the projections, interpolations and a non-rigid mapping."""
    sky = sky_with_sun(sun_radiance=sun_radiance)
    stretch = rotation_z(0.8) @ np.diag([1.0, 1.6, 0.7])
    return {
        "equirect_linear": Environment(sky),
        "equirect_closest": Environment(sky, interpolation="closest"),
        "equirect_cubic_rotated": Environment(
            sky, interpolation="cubic", texture_from_world=rotation_z(1.1)
        ),
        "equirect_stretched": Environment(sky, texture_from_world=stretch),
        "mirror_ball": Environment(sky[:, :32].copy(), projection="mirror_ball"),
        "odd_size_clip": Environment(sky[:7, :13].copy(), extension="clip"),
    }
