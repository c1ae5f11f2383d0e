"""vec.choose is np.where, bit for bit: the same values (NaN payloads and -0.0 included), the
same result type under numpy's promotion of Python scalars, below and above CHOOSE_MIN."""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel import vec
from ember.kernel.vec import choose

F32 = np.float32


@pytest.mark.parametrize("lanes", [5, vec.CHOOSE_MIN + 3])
def test_choose_is_np_where_bit_for_bit(lanes: int) -> None:
    rng = np.random.default_rng(7)
    cond = rng.random(lanes) < 0.5
    f32, g32 = rng.random(lanes).astype(F32), rng.random(lanes).astype(F32)
    f64, i64 = rng.random(lanes), rng.integers(-9, 9, lanes)
    rows = rng.random((3, lanes)).astype(F32)
    odd = np.resize(np.array([np.nan, -0.0, np.inf, 1e-45], F32), lanes)
    odd.view(np.uint32)[0] |= 0x12345  # a NaN with a payload
    pairs = [(f32, g32), (f32, 0), (f32, 1e30), (F32(1), f32), (0, f32), (f64, 1), (i64, -1),
             (i64, f64), (f32, f64), (rows, -rows), (rows, 0.0), (rows, f32), (odd, g32),
             (1.0, 0.0), (cond.astype(np.int8), 3)]  # fmt: skip
    for a, b in pairs:
        got, want = choose(cond, a, b), np.where(cond, a, b)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.ascontiguousarray(got).tobytes() == np.ascontiguousarray(want).tobytes()
