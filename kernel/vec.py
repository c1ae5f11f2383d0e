"""Vectors as structure-of-arrays: a (3, N) array holds N vectors as rows x, y, z.

Rows are contiguous, so every operation is a plain ufunc over N numbers (on (N, 3) columns the
same operations stride through memory: 2-9x slower at wavefront sizes). Shading runs in float32
(twice the numbers per cache line and SIMD lane of float64); positions are in the kernel frame
(prepare.py), where the scene spans about [-2, 2], so float32 keeps ~1e-7 of the scene's size.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) row-wise dot products of (3, N) arrays."""
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, N) row-wise cross products, written in place row by row (no stacking copy)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(a[i], b[j], out=out[k])
        out[k] -= a[j] * b[i]
    return out


def length(a: np.ndarray) -> np.ndarray:
    return np.sqrt(dot(a, a))


def normalize(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit vectors, lengths); zero vectors stay zero."""
    n = length(a)
    return a * (1 / np.where(n > 0, n, 1)), n


def frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (s, t) with (s, t, n) right-handed orthonormal, for (3, N) unit n
    (Duff et al. 2017, "Building an Orthonormal Basis, Revisited", JCGT 6(1))."""
    sign = np.where(n[2] >= 0, 1, -1).astype(n.dtype)
    a = -1 / (sign + n[2])
    b = n[0] * n[1] * a
    s = np.stack([1 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])
    t = np.stack([b, sign + n[1] * n[1] * a, -n[1]])
    return s, t


def to_world(local: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(3, N) local directions (z along the unit normal n) rotated into world space: x s +
    y t + z n with frame's (s, t), row by row (no (3, N) temporaries: 1.4-2.4x faster at 32k
    lanes than building the frame's vectors first)."""
    x, y, z = local
    sign = np.where(n[2] >= 0, 1, -1).astype(n.dtype)
    a = -1 / (sign + n[2])
    b = n[0] * n[1] * a
    out = np.empty(np.broadcast_shapes(local.shape, n.shape), np.result_type(local, n))
    # The same products and sums as frame() and x s + y t + z n, in the same order.
    np.multiply(x, 1 + sign * n[0] * n[0] * a, out=out[0])
    out[0] += y * b
    out[0] += z * n[0]
    np.multiply(x, sign * b, out=out[1])
    out[1] += y * (sign + n[1] * n[1] * a)
    out[1] += z * n[1]
    np.multiply(x, -sign * n[0], out=out[2])
    out[2] += y * -n[1]
    out[2] += z * n[2]
    return out


def gather(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Columns `index` of a (k, T) table, (k, N), or elements of a (T,) one. Row by row, with
    mode="wrap" (no bounds check: every index is a valid column here): on 2-D float32 arrays
    np.take(axis=-1) was 2x and a[:, index] 6x slower than the rows' 1-D takes (numpy 2.5)."""
    if table.ndim == 1:
        return table.take(index, mode="wrap")
    out = np.empty(table.shape[:-1] + index.shape, table.dtype)
    for k in range(table.shape[0]):
        table[k].take(index, out=out[k], mode="wrap")
    return out


def columns(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """gather for tables that are read, not written: a one-column table (a scene with one light)
    is broadcast to the lanes as a read-only view instead of copied row by row."""
    if table.shape[-1] == 1:
        return spread(table, index.shape[0])
    return gather(table, index)


def spread(column: np.ndarray, n: int) -> np.ndarray:
    """A (..., 1) array as a read-only (..., n) view of its one column, as np.broadcast_to
    gives it, in a third of the time (a few microseconds: it runs several times a bounce)."""
    if not column.flags.c_contiguous:
        return np.broadcast_to(column, column.shape[:-1] + (n,))
    view = np.ndarray(column.shape[:-1] + (n,), column.dtype, column, 0,
                      column.strides[:-1] + (0,))  # fmt: skip
    view.flags.writeable = False
    return view


def is_run(a: np.ndarray) -> bool:
    """Is the (N,) integer array a[0], a[0] + 1, ...? The first two and the last element
    rule most arrays out before the one pass that decides: n strictly increasing integers
    from a[0] to a[0] + n - 1 are that run (a comparison, not an int64 array of differences)."""
    first, n = a[0], a.shape[0]
    if n == 1:
        return True
    return bool(a[1] - first == 1 and a[-1] - first == n - 1) and bool((a[1:] > a[:-1]).all())


ALL = slice(None)  # every lane: `select` and `scatter` then neither copy nor index


def select(a: np.ndarray, lanes) -> np.ndarray:
    """The lanes `lanes` (an index array, or ALL) of a (k, N) or (N,) array. Lanes of a
    broadcast column (columns() of a one-light table) are a broadcast view too, not a copy."""
    if lanes is ALL:
        return a
    if a.strides[-1] == 0 and a.shape[-1]:
        return spread(a[..., :1], lanes.shape[0])
    return gather(a, lanes)


def scatter(dst: np.ndarray, lanes, src) -> None:
    """dst[..., lanes] = src, row by row (3x faster than 2-D fancy assignment)."""
    if dst.ndim == 1 or lanes is ALL:
        dst[..., lanes] = src
        return
    src = np.broadcast_to(src, dst.shape[:-1] + (np.shape(lanes)[0],))
    for k in range(dst.shape[0]):
        dst[k][lanes] = src[k]


def scatter_add(dst: np.ndarray, lanes: np.ndarray, src: np.ndarray) -> None:
    """dst[..., lanes] += src, row by row, with np.add.at: 1.5-2.3 ns an element at 4-32k lanes
    against 3.4-3.9 for fancy += (numpy 2.5), the same sums for distinct lanes (callers pass
    each lane once; add.at would also add repeated ones, where += keeps one)."""
    if dst.ndim == 1:
        np.add.at(dst, lanes, src)
        return
    for k in range(dst.shape[0]):
        np.add.at(dst[k], lanes, src[k])


def choose(cond: np.ndarray, a, b) -> np.ndarray:
    """np.where(cond, a, b) for an (N,) cond, bit for bit, without a branch per element.
    np.where branches, and on a mask that changes from lane to lane (a sampled choice, a blocked
    shadow ray) it mispredicts about every other element: 3.9 ns an element at 32k lanes,
    against 0.6 for these bitwise passes (numpy 2.5; on a mask of long runs np.where is 0.5).
    Below CHOOSE_MIN lanes, or for other than 4- or 8-byte numbers, np.where is used: the
    passes' fixed cost (a few microseconds) is more than its mispredictions there."""
    if cond.shape[0] < CHOOSE_MIN:
        return np.where(cond, a, b)
    dtype = np.result_type(a, b)  # before asarray: Python scalars take the arrays' type
    if dtype.itemsize not in (4, 8) or dtype.kind not in "fiu":
        return np.where(cond, a, b)
    bits = np.dtype(f"u{dtype.itemsize}")
    a_bits = np.asarray(a, dtype).view(bits)
    b_bits = np.asarray(b, dtype).view(bits)
    mask = cond.astype(bits)
    np.negative(mask, out=mask)  # 1 -> all ones (unsigned wrap-around), 0 -> 0
    out = np.bitwise_xor(a_bits, b_bits)  # (N,) or (k, N): cond broadcasts along N
    out &= mask
    out ^= b_bits
    return out.view(dtype)


CHOOSE_MIN = 4096


def max3(a: np.ndarray) -> np.ndarray:
    """(N,) largest of the three rows."""
    return np.maximum(np.maximum(a[0], a[1]), a[2])
