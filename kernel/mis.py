"""Multiple importance sampling weights (Veach 1997, section 9.2; PBRT 4th ed. section 2.2.3).

The power heuristic w_a = a^beta / (a^beta + b^beta) is evaluated as 1 / (1 + (b/a)^beta), which
stays finite and in [0, 1] for pdfs from 1e-38 to 3e38, zero and infinity (the direct form gives
NaN when a^beta overflows or both underflow). beta = 1 is the balance
heuristic.
"""

from __future__ import annotations

import numpy as np


def mis_weight(pdf_a: np.ndarray, pdf_b: np.ndarray, beta: float) -> np.ndarray:
    """Weight of the technique with density pdf_a against one with pdf_b, elementwise, in the
    inputs' precision (float32 in the integrator)."""
    a, b = np.asarray(pdf_a), np.asarray(pdf_b)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = b / a
        power = ratio * ratio if beta == 2 else ratio**beta
        w = 1 / (1 + power)
    # inf/inf: both techniques are equally certain; a <= 0: technique a cannot produce the sample.
    w = np.where(np.isnan(ratio), 0.5, w)
    return np.where(a > 0, w, 0).astype(w.dtype, copy=False)
