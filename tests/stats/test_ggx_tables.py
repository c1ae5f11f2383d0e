"""The GGX albedo tables (kernel/ggx_tables.npz) are the integrals they claim to be:
single-scattering GGX loses what the tables say.

- Entries recomputed by the generator's own quadrature (tools/ggx_tables.py) match the stored
  file: the averages (E_avg) exactly, as `./ember python tools/ggx_tables.py --only ...`
  wrote them; the E tables within 5e-4, the accuracy of their quadrature (they were computed
  by an earlier revision of the generator, differing from today's by at most 4.2e-4 at the
  entries tested; recomputing them all takes about 40 minutes on one core).
- Entries match an independent quadrature of f cos over the sphere of incident directions, in
  (cos theta, phi), from D and G2 alone (no visible-normal sampling), where the lobe is broad
  enough for such a grid.
- The averages E_avg = 2 int E(mu) mu dmu agree with their E tables.
- The kernel's sampled single-scattering albedo (closures.sample, what renders) matches the
  tables' interpolated values off the grid nodes.
"""

from __future__ import annotations

import numpy as np
import pytest
from bsdf_cases import albedo, glass, glossy

from ember.kernel import ggx_tables
from ember.kernel.microfacet import fresnel_dielectric, ggx_d, ggx_lambda

TABLES = ggx_tables.tables()


def spherical_albedo(rough: float, mu: float, eta: float | None = None, n: int = 1500) -> float:
    """int f cos d omega for a GGX reflection (eta None) or a rough dielectric (Walter 2007,
    eq. 21, no radiance factor) by the midpoint rule in (cos theta, phi)."""
    a = rough * rough
    c = np.concatenate([(np.arange(n) + 0.5) / n, -(np.arange(n) + 0.5) / n])
    phi = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * np.pi
    cc, pp = np.meshgrid(c, phi, indexing="ij")
    s = np.sqrt(1 - cc * cc)
    wi = np.stack([s * np.cos(pp), s * np.sin(pp), cc]).reshape(3, -1)
    wo = np.repeat(np.array([[np.sqrt(1 - mu * mu)], [0.0], [mu]]), wi.shape[1], axis=1)
    g2 = 1 / (1 + ggx_lambda(wo, a, a) + ggx_lambda(wi, a, a))
    up = wi[2] > 0
    h = np.where(up, wo + wi, -(wo + (eta or 1) * wi))
    h = h * np.sign(h[2]) / np.linalg.norm(h, axis=0)
    d = ggx_d(h, a, a)
    co, ci = (wo * h).sum(axis=0), (wi * h).sum(axis=0)
    f = np.ones_like(co) if eta is None else fresnel_dielectric(co, np.full_like(co, eta))[0]
    refl = f * d * g2 / (4 * mu)
    jac = (eta or 1) ** 2 * np.abs(co * ci) / np.maximum((co + (eta or 1) * ci) ** 2, 1e-30)
    trans = (1 - f) * d * g2 * jac / mu * ((co > 0) & (ci < 0))
    value = np.where(up, refl, 0 if eta is None else trans)
    return float(value.mean() * 4 * np.pi)  # the grid spans the sphere, cos in [-1, 1]


@pytest.mark.parametrize(
    ("name", "index"),
    [("ggx_E", (31, 31)), ("ggx_E", (5, 12)), ("ggx_E", (20, 3)), ("ggx_Eavg", (17,)),
     ("ggx_glass_E", (8, 15, 9)), ("ggx_glass_inv_E", (8, 4, 11)), ("ggx_glass_Eavg", (6, 10)),
     ("ggx_gen_schlick_ior_s", (9, 3, 7)), ("ggx_gen_schlick_s", (8, 6, 12))],
)  # fmt: skip
def test_stored_entries_are_the_generators(name: str, index: tuple) -> None:
    """Recompute an entry as tools/ggx_tables.py does; the file stores float32 (module
    docstring: the E tables to their quadrature's accuracy)."""
    shape, n = ggx_tables.SHAPES[name], ggx_tables.RESOLUTION[name]
    rough = ggx_tables.grid_values(shape[-1])[index[-1]]
    if name == "ggx_E":
        value = ggx_tables.integrate_reflection(rough, ggx_tables.grid_values(32)[index[0]], n=n)
    elif name == "ggx_Eavg":
        value = ggx_tables.average_over_mu(
            lambda mu: ggx_tables.integrate_reflection(rough, mu, n=n),
            ggx_tables.AVERAGE_NODES[name],
        )
    else:
        z = float(np.clip(index[0] / (shape[0] - 1), 1e-4, 0.99))
        eta = float(ggx_tables.ior_of_node(z))
        value = ggx_tables._slice(name, eta, z, np.array([rough]), n)
        value = value[0] if name.endswith("Eavg") else value[index[1], 0]
    tolerance = 2e-7 if name.endswith("Eavg") else 5e-4
    assert TABLES[name][index] == pytest.approx(value, abs=tolerance)


# One case of each quadrature runs by default (each takes seconds); the rest with -m slow.
SLOW = pytest.mark.slow


@pytest.mark.parametrize(("rough", "mu"), [(0.5, 0.5), pytest.param(0.3, 1.0, marks=SLOW),
                                           pytest.param(0.7, 0.2, marks=SLOW),
                                           pytest.param(1.0, 1.0, marks=SLOW)])  # fmt: skip
def test_reflection_albedo_against_a_spherical_quadrature(rough: float, mu: float) -> None:
    e = ggx_tables.integrate_reflection(rough, mu)
    assert e == pytest.approx(spherical_albedo(rough, mu), abs=2e-4)


@pytest.mark.parametrize(
    ("rough", "mu", "eta"), [(0.8, 0.4, 1 / 1.33), pytest.param(0.5, 0.7, 1.5, marks=SLOW)]
)
def test_glass_albedo_against_a_spherical_quadrature(rough, mu, eta) -> None:
    e = ggx_tables.integrate_glass(rough, mu, eta)
    assert e == pytest.approx(spherical_albedo(rough, mu, eta), abs=1e-3)


def test_averages_agree_with_their_tables() -> None:
    """E_avg from the E table by the trapezoid rule over its 32 view nodes."""
    mu = ggx_tables.grid_values(32)
    e = TABLES["ggx_E"]
    trapezoid = (2 * mu[:, None] * e).T
    avg = ((trapezoid[:, 1:] + trapezoid[:, :-1]) * np.diff(mu) / 2).sum(axis=1)
    np.testing.assert_allclose(TABLES["ggx_Eavg"], avg, atol=3e-3)


@pytest.mark.parametrize(("rough", "mu"), [(0.05, 0.5), (0.3, 0.1), (0.45, 0.77), (0.6, 1.0),
                                           (0.83, 0.33), (1.0, 0.15)])  # fmt: skip
def test_sampled_single_scattering_loses_what_the_table_says(rough: float, mu: float) -> None:
    """Single-scattering GGX (white Fresnel) at a view between the table's nodes: the kernel's
    sampled albedo, 1 - its loss, agrees with the table's interpolated E within 4 sigma plus
    the interpolation error (2e-3 between nodes)."""
    mean, se = albedo([glossy(rough)], mu, 1_000_000, seed=int(1000 * rough + 10 * mu))
    table = float(ggx_tables.lookup("ggx_E", np.array([mu]), np.array([rough]))[0])
    assert abs(mean - table) < 4 * se + 2e-3, (mean, table)
    quadrature = ggx_tables.integrate_reflection(rough, mu)
    assert abs(mean - quadrature) < 4 * se + 3e-4, (mean, quadrature)


def test_sampled_glass_albedo_matches_its_table() -> None:
    mean, se = albedo([glass(0.5, 1.45)], 0.6, 1_000_000, seed=3)
    z = ggx_tables.ior_axis(np.array([1.45]))
    table = float(ggx_tables.lookup("ggx_glass_E", z, np.array([0.6]), np.array([0.5]))[0])
    assert abs(mean - table) < 4 * se + 3e-3, (mean, table)
