"""Synthetic environment images shared by the environment tests.

Importable as `environments` from any test (tests/conftest.py puts this folder on sys.path).
"""

from __future__ import annotations

import numpy as np

from ember.kernel import Environment
from ember.kernel.scenes import sky_with_sun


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
