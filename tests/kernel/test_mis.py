"""MIS weights stay finite and partition unity for any pdf pair (issue 2, criterion 5).

Oracle: the power heuristic w(a, b) = a^beta / (a^beta + b^beta) (Veach 1997, section 9.2.4) is a
partition of unity, w(a, b) + w(b, a) = 1 whenever a + b > 0, with w = 0 when technique a cannot
produce the sample (a = 0) and w = 1 when the other cannot (b = 0). The direct form overflows in
float32 above ~1e19 and gives NaN when both pdfs underflow; the kernel's
ratio form must not. Where the direct form is representable it is the reference value.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ember.kernel.mis import mis_weight

PDFS = [
    0.0,
    np.nextafter(0.0, 1.0),  # smallest float64 subnormal
    1e-45,  # float32 subnormal range
    1e-38,
    1e-30,
    1e-19,
    1e-10,
    0.3,
    1.0,
    7.0,
    1e10,
    1e19,
    1e20,
    1e30,
    3e38,
    1e300,
    np.finfo(np.float64).max,
    np.inf,
]
BETAS = [1.0, 2.0, 3.0]


def all_pairs() -> tuple[np.ndarray, np.ndarray]:
    a, b = np.array(list(itertools.product(PDFS, PDFS))).T
    return a, b


@pytest.mark.parametrize("beta", BETAS)
def test_weights_are_finite_and_in_unit_interval(beta: float) -> None:
    a, b = all_pairs()
    w = mis_weight(a, b, beta)
    assert np.isfinite(w).all()
    assert ((w >= 0) & (w <= 1)).all()


@pytest.mark.parametrize("beta", BETAS)
def test_weights_sum_to_one(beta: float) -> None:
    a, b = all_pairs()
    both = (a > 0) | (b > 0)  # a + b > 0 (without overflowing)
    total = mis_weight(a, b, beta) + mis_weight(b, a, beta)
    np.testing.assert_allclose(total[both], 1.0, rtol=0, atol=4 * np.finfo(np.float64).eps)


@pytest.mark.parametrize("beta", BETAS)
def test_impossible_and_certain_techniques(beta: float) -> None:
    b = np.array(PDFS)
    zero = np.zeros_like(b)
    assert (mis_weight(zero, b, beta) == 0).all()  # a = 0 never contributes, even against b = 0
    positive = b > 0
    assert (mis_weight(b[positive], zero[positive], beta) == 1).all()
    assert mis_weight(np.inf, np.inf, beta) == 0.5
    assert (mis_weight(np.array([-1.0, -np.inf]), np.array([1.0, 1.0]), beta) == 0).all()


@pytest.mark.parametrize("beta", BETAS)
def test_weights_match_the_direct_form_where_it_is_representable(beta: float) -> None:
    """Against a^beta / (a^beta + b^beta) in float64 for pdfs in [1e-30, 1e30]."""
    a, b = all_pairs()
    ok = (a >= 1e-30) & (a <= 1e30) & (b >= 1e-30) & (b <= 1e30)
    a, b = a[ok], b[ok]
    direct = a**beta / (a**beta + b**beta)
    np.testing.assert_allclose(mis_weight(a, b, beta), direct, rtol=1e-14, atol=1e-300)


def test_float32_inputs_that_overflow_the_direct_form() -> None:
    """pdfs arriving as float32 (e.g. from Embree distances) near float32's limits."""
    a = np.array([1e20, 3e38, 1e-38, 1e-45], np.float32)
    b = np.array([3e38, 1e20, 1e-45, 1e-38], np.float32)
    for beta in BETAS:
        w = mis_weight(a, b, beta)
        assert np.isfinite(w).all() and ((w >= 0) & (w <= 1)).all()
        np.testing.assert_allclose(w + mis_weight(b, a, beta), 1.0, atol=1e-15)


def test_balance_and_power_heuristics_order() -> None:
    """For a > b the power heuristic favours a more than the balance heuristic (Veach 9.2.4)."""
    a, b = np.array([2.0, 10.0, 1e3]), np.array([1.0, 1.0, 1.0])
    w1, w2, w3 = (mis_weight(a, b, beta) for beta in BETAS)
    assert (0.5 < w1).all() and (w1 < w2).all() and (w2 < w3).all()
    np.testing.assert_allclose(w1, a / (a + b), rtol=1e-15)


pdf_values = st.one_of(
    st.floats(min_value=0.0, max_value=np.inf, allow_nan=False),
    st.sampled_from([0.0, np.inf, 1e-38, 3e38]),
)


@given(pdf_values, pdf_values, st.sampled_from([0.5, 1.0, 2.0, 3.0, 16.0]))
def test_partition_of_unity_property(a: float, b: float, beta: float) -> None:
    w_ab = float(mis_weight(np.array([a]), np.array([b]), beta)[0])
    w_ba = float(mis_weight(np.array([b]), np.array([a]), beta)[0])
    assert np.isfinite(w_ab) and 0.0 <= w_ab <= 1.0
    if a + b > 0:
        assert abs(w_ab + w_ba - 1.0) <= 4 * np.finfo(np.float64).eps
    if a == 0:
        assert w_ab == 0.0
