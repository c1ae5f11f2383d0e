"""Pearson chi^2 tests of the closures' sampling against their own pdfs.

Every sampling routine behind closures.sample: GGX visible normals (roughness 0.02, 0.3 and 1,
and anisotropic), rough dielectric reflection plus refraction from either side (total internal
reflection included), the Refraction BSDF, Lambertian translucency, and the lobe selection of
mixtures (the Principled BSDF's dielectric specular over diffuse, with metal and coat), each at
a normal and a grazing view. Samples are binned on an equal-area spherical grid (tests/chi2.py,
the method of Mitsuba 3 and pbrt-v4), expected counts are the mixture's evaluated pdf
(closures.eval_pdf) integrated per cell; samples that fail (a reflection under the surface)
and samples outside the grid's cap pool into one cell expecting N (1 - integral over the cap).
The sampled directions come from the warps (sample_vndf, refraction, the cosine hemisphere),
the pdfs from the closed forms of D, Lambda and the Jacobians: independent code. Sharp lobes
(roughness 0.02) are binned in a cap around their mirror direction, sized to the lobe. The
family-wise significance is 0.01 (Sidak over the cases).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from bsdf_cases import glass, glossy, point, principled, view
from chi2 import ThetaCap, histogram, integrate_cells, pearson_chi2, sidak

from ember.kernel import closures
from ember.kernel.scene import CLOSURE_DIFFUSE, CLOSURE_REFRACTION, CLOSURE_TRANSLUCENT
from ember.kernel.vec import frame

ALPHA = 0.01


@dataclass(frozen=True)
class Budget:
    samples: int
    bins: tuple[int, int]
    ires: int  # sub-samples per cell side for the expected counts


FAST = Budget(400_000, (41, 82), 12)
SLOW = Budget(2_000_000, (81, 162), 16)

REFRACTION = {"kind": CLOSURE_REFRACTION, "weight": (1, 1, 1), "alpha": (0.09, 0.09),
              "ior": 1.45, "fresnel": 0}  # fmt: skip
HALF_DIFFUSE = {"kind": CLOSURE_DIFFUSE, "weight": (0.4, 0.4, 0.4)}
HALF_TRANSLUCENT = {"kind": CLOSURE_TRANSLUCENT, "weight": (0.5, 0.3, 0.2)}

# name -> (closure rows, view cosine, front face, binning: None for the whole sphere about the
# normal, "refraction" for the whole sphere about the refracted direction (the peak of glass at
# normal incidence), else the lobe's width alpha for a cap about the mirror direction)
CASES = {
    "ggx-0.02-normal": ([glossy(0.02)], 1.0, True, 0.02**2),
    "ggx-0.02-grazing": ([glossy(0.02)], 0.15, True, 0.02**2),
    "ggx-0.3-normal": ([glossy(0.3)], 1.0, True, None),
    "ggx-0.3-grazing": ([glossy(0.3)], 0.1, True, None),
    "ggx-1-normal": ([glossy(1.0)], 1.0, True, None),
    "ggx-1-grazing": ([glossy(1.0)], 0.1, True, None),
    "ggx-anisotropic": ([glossy(0, anisotropy=(0.5, 0.2))], 0.6, True, None),
    "ggx-multiscatter": ([glossy(0.6, multiscatter=True)], 0.4, True, None),
    "glass-0.3-normal": ([glass(0.3)], 1.0, True, "refraction"),
    "glass-0.3-grazing": ([glass(0.3)], 0.1, True, None),
    "glass-0.3-inside": ([glass(0.3)], 0.8, False, None),
    "glass-0.3-inside-tir": ([glass(0.3)], 0.5, False, None),
    "refraction-0.3": ([REFRACTION], 0.7, True, None),
    "diffuse-translucent-mix": ([HALF_DIFFUSE, HALF_TRANSLUCENT], 0.5, True, None),
    "principled-default": (principled(), 0.7, True, None),
    "principled-default-grazing": (principled(), 0.1, True, None),
    # A rough coat: a sharp one's peak needs a cap of its own (the 0.02 cases test sharp lobes).
    "principled-metal-coat": (
        principled(roughness=0.3, metallic=0.5, coat=0.5, coat_roughness=0.2),
        0.3,
        True,
        None,
    ),
}
ALPHA_PER_CASE = sidak(ALPHA, len(CASES))


def _sharp(spec) -> bool:
    return spec[3] is not None and spec[3] != "refraction"


def cap_frame(mu: float, binning):
    """(rotation (3, 3) from world to the binning frame, cap): for sharp lobes z along the
    mirror direction of the view, in a cap of angle 50 alpha about it (97% of a GGX lobe's
    samples); else the whole sphere about the normal, or about -z (`refraction`), with cells
    finest at the centre."""
    if binning is None:
        return np.eye(3), ThetaCap(np.pi, "square")
    if binning == "refraction":  # the refraction's peak at -z, the reflection's at +z
        return np.eye(3), ThetaCap(np.pi, "smooth")
    wo = view(mu).astype(np.float64)
    mirror = 2 * wo[2] * np.array([0.0, 0.0, 1.0]) - wo
    s, t = frame(mirror[:, None])
    return np.stack([s[:, 0], t[:, 0], mirror]), ThetaCap(50 * binning, "square")


def sample_case(case: str, seed: int, n: int):
    rows, mu, front, _ = CASES[case]
    _, sh = point(rows, mu, n, front)
    u = np.random.default_rng(seed).random((3, n)).astype(np.float32)
    s = closures.sample(sh, u)
    assert np.isfinite(s.weight).all() and (s.weight >= 0).all()
    valid = s.weight.max(axis=0) > 0
    assert not s.is_delta[valid].any()
    return s.wi[:, valid].T.astype(np.float64), s


def density(case: str, rotation: np.ndarray, cap: ThetaCap):
    """The mixture pdf over the cap's unit square (per unit area of the square)."""
    rows, mu, front, _ = CASES[case]

    def pdf(xy: np.ndarray) -> np.ndarray:
        w = cap.from_square(xy) @ rotation  # binning frame -> world
        _, sh = point(rows, mu, w.shape[0], front)
        _, p, _ = closures.eval_pdf(sh, w.T.astype(np.float32))
        return p * cap.weight(xy)

    return pdf


def check_chi2(case: str, budget: Budget) -> None:
    n = budget.samples
    wi, _ = sample_case(case, list(CASES).index(case), n)
    rotation, cap = cap_frame(CASES[case][1], CASES[case][3])
    counts, _ = histogram(cap.to_square(wi @ rotation.T), *budget.bins)
    cells = integrate_cells(density(case, rotation, cap), *budget.bins, ires=budget.ires)
    expected = n * cells
    pooled = n - counts.sum()  # outside the cap, and failed samples
    result = pearson_chi2(
        np.append(counts.ravel(), pooled), np.append(expected.ravel(), n - expected.sum())
    )
    assert result.p_value > ALPHA_PER_CASE, result


@pytest.mark.parametrize("case", list(CASES))
def test_closure_sampling_chi2(case: str) -> None:
    check_chi2(case, FAST)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_closure_sampling_chi2_many_samples(case: str) -> None:
    """5x the samples on a 4x finer grid."""
    check_chi2(case, SLOW)


@pytest.mark.parametrize("case", [c for c, spec in CASES.items() if not _sharp(spec)])
def test_pdf_integrates_to_the_valid_fraction(case: str) -> None:
    """The pdf over the whole sphere (a fine grid) equals the fraction of samples that do not
    fail, within 2e-3: a chi^2 test at 1e6 samples misses a ~1% normalisation error."""
    _, s = sample_case(case, 100 + list(CASES).index(case), 400_000)
    valid = float((s.weight.max(axis=0) > 0).mean())
    # Uniform in angle, so cells stay small where a broad lobe meets the horizon (finer at the
    # poles for glass at normal incidence).
    mapping = "smooth" if CASES[case][3] == "refraction" else "linear"
    cap = ThetaCap(np.pi, mapping)
    total = integrate_cells(density(case, np.eye(3), cap), 81, 162, ires=8).sum()
    assert abs(total - valid) < 2e-3, (total, valid)


def test_sampled_pdf_is_the_evaluated_pdf() -> None:
    """The pdf a sample reports is the one light sampling's MIS evaluates for that direction,
    bit for bit (both come from closures.eval_pdf): MIS weights rely on it."""
    for rows, mu, front, _ in CASES.values():
        _, sh = point(rows, mu, 4096, front)
        u = np.random.default_rng(5).random((3, 4096)).astype(np.float32)
        s = closures.sample(sh, u)
        _, pdf, _ = closures.eval_pdf(sh, s.wi)
        ok = s.weight.max(axis=0) > 0
        np.testing.assert_array_equal(s.pdf[ok], pdf.astype(np.float32)[ok])
