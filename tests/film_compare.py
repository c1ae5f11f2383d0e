"""Film equality up to the order of float64 additions, for films of the same samples summed in
different groupings (batches, tiles, tasks on a cluster).

Counts must be equal exactly. Every other accumulator is a sum of non-negative terms except the
normal sums, so each entry must match to `rtol` of itself; a normal sum's terms are at most 1 in
size, so it must match to `rtol` times its pixel's sample count (it can cancel to near 0, where
a relative test of the entry would measure only the cancellation).
"""

from __future__ import annotations

import numpy as np

INTEGER = ("count", "depth_count")


def film_differences(film, reference) -> dict[str, float]:
    """Per accumulator: the largest difference in units of its bound (<= 1 is `rtol`-equal at
    rtol = 1), and 0 for equal integer counts (inf when they differ)."""
    mine, ref = film.accumulators(), reference.accumulators()
    assert mine.keys() == ref.keys(), (sorted(mine), sorted(ref))
    out = {}
    for name, r in ref.items():
        a = mine[name]
        if name in INTEGER:
            out[name] = 0.0 if np.array_equal(a, r) else float("inf")
            continue
        scale = np.abs(r.astype(np.float64))
        if name == "normal_sum":
            scale = np.broadcast_to(reference.count[:, None].astype(np.float64), r.shape)
        diff = np.abs(a.astype(np.float64) - r)
        out[name] = float((diff / np.maximum(scale, 1e-300)).max()) if diff.size else 0.0
    return out


def assert_films_equal(film, reference, rtol: float = 1e-12) -> None:
    """Every accumulator equal (counts exactly) up to rtol (module docstring)."""
    worst = film_differences(film, reference)
    assert all(v <= rtol for v in worst.values()), worst
