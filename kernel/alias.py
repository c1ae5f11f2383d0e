"""Walker's alias method built with Vose's algorithm (Vose 1991; PBRT 4th ed. section A.1).

Built in float64 so weights spanning 1e-30 .. 1e30 keep non-zero probabilities; sampling is O(1)
per draw with one uniform. The pmf returned is the stored normalised weight, the same number
MIS looks up later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .vec import choose


@dataclass(frozen=True)
class AliasTable:
    prob: np.ndarray  # (n,) float64 acceptance probability of column i
    alias: np.ndarray  # (n,) int64 fallback index of column i
    pmf: np.ndarray  # (n,) float64 normalised weights

    @staticmethod
    def build(weights: np.ndarray) -> AliasTable:
        """Table for (n,) non-negative finite weights with a positive sum."""
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or w.size == 0:
            raise ValueError("alias table: need a non-empty 1-D weight array")
        if not np.isfinite(w).all() or (w < 0).any():
            raise ValueError("alias table: weights must be finite and non-negative")
        # Scale by the largest weight first: the sum of many 1e300 weights would overflow.
        peak = w.max()
        if peak <= 0:
            raise ValueError("alias table: all weights are zero")
        w = w / peak
        pmf = w / w.sum()
        n = w.size
        scaled = pmf * n
        prob = np.ones(n)
        alias = np.arange(n, dtype=np.int64)
        small = [i for i in range(n) if scaled[i] < 1.0]
        large = [i for i in range(n) if scaled[i] >= 1.0]
        while small and large:
            s, g = small.pop(), large.pop()
            prob[s] = scaled[s]
            alias[s] = g
            scaled[g] = (scaled[g] + scaled[s]) - 1.0
            (small if scaled[g] < 1.0 else large).append(g)
        # Leftovers are 1 up to rounding: they always accept (Vose's fix for float drift).
        return AliasTable(prob=prob, alias=alias, pmf=pmf)

    def sample(self, u: np.ndarray) -> np.ndarray:
        """(N,) uniforms in [0, 1) -> (N,) int64 indices distributed as `pmf`."""
        n = self.prob.size
        x = u * n
        # Clamp: u just below 1 can round to x == n.
        col = np.minimum(x.astype(np.int64), n - 1)
        frac = x - col
        return choose(frac < self.prob[col], col, self.alias[col])
