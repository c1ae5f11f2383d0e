"""Sample patterns: which uniform numbers each stage of a path draws, and where they come from.

One place names the dimension layout. A path draws its numbers in *sets* of up to four
dimensions: the camera set (pixel filter 2D, lens 2D), then per bounce a light set (point 2D,
pick), a BSDF set (direction 2D, lobe, one spare for later lobes) and a roulette set (1D). A value
depends only on (pixel, sample index, set, dimension, seed): batch size, threads, compaction,
strategy and adaptive sampling do not change the image, and any range of sample indices can be
rendered apart and summed.

Two patterns:
- "sobol" (default): Owen-scrambled Sobol in the reversed-bit domain with a per-set shuffle of
  the sample index, as in Burley 2020, "Practical Hash-based Owen Scrambling", JCGT 9(4)
  (Cycles' sobol_burley.h uses it). Each set takes Sobol dimensions 0..3 (Joe & Kuo 2008
  direction numbers) of its own shuffled index, so sets are decorrelated; pixels by hashing.
  The shuffled index is masked to the next power of two of the sample count, so the first 2^k
  samples of a pixel are always a (0, k, 2)-net in a set's dimensions 0 and 1 (where the stages
  put their 2D choices) and stratified in each dimension alone.
- "independent": a hash of (pixel, sample, set, dimension): plain Monte Carlo, for comparison.

All arithmetic is uint32 on 1-D arrays (the lanes of a wavefront); numbers come out as float32
in [0, 1) with 24 bits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Pattern = Literal["sobol", "independent"]

# ---- the dimension layout ------------------------------------------------------------------
SET_CAMERA = 0  # (filter x, filter y, lens u, lens v)
SETS_PER_BOUNCE = 3
LIGHT, BSDF, ROULETTE = 0, 1, 2  # offsets of a bounce's sets
# Dimensions of each set as the stages read them.
CAMERA_FILTER, CAMERA_LENS = slice(0, 2), slice(2, 4)
# The first two dimensions of a Sobol set are the best stratified: they go to the 2D choices
# (Cycles does the same), and a stage that needs no pick or lobe draws only those.
LIGHT_POINT, LIGHT_PICK = slice(0, 2), 2
BSDF_DIRECTION, BSDF_LOBE = slice(0, 2), 2
DIMS = {SET_CAMERA: 4, LIGHT: 3, BSDF: 3, ROULETTE: 1}


def bounce_set(depth: np.ndarray | int, which: int) -> np.ndarray | int:
    """Set id of `which` (LIGHT, BSDF, ROULETTE) at vertex `depth` (0 = the camera hit)."""
    return 1 + SETS_PER_BOUNCE * depth + which


# ---- uint32 hashing ------------------------------------------------------------------------
_U = np.uint32


def hash32(x: np.ndarray) -> np.ndarray:
    """A bijective uint32 mixer ("lowbias32", C. Wellons' hash prospector, bias 0.17)."""
    x = x ^ (x >> _U(16))
    x *= _U(0x7FEB352D)
    x ^= x >> _U(15)
    x *= _U(0x846CA68B)
    x ^= x >> _U(16)
    return x


def hash_combine(seed: np.ndarray, v) -> np.ndarray:
    """boost::hash_combine for uint32 (Cycles' hash_combine)."""
    return seed ^ (_U(v) + _U(0x9E3779B9) + (seed << _U(6)) + (seed >> _U(2)))


def owen_reversed(x: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Base-2 Owen scrambling of bit-reversed numbers: each bit is flipped by a hash of the bits
    below it (a nested uniform scramble, most significant digit first). The Laine-Karras form
    with Vegard Nossum's constants, "Building a better LK hash" (psychopath.io, 2021), which
    Cycles uses (reversed_bit_owen)."""
    x = x ^ (x * _U(0x3D20ADEA))
    x += seed
    x *= (seed >> _U(16)) | _U(1)
    x ^= x * _U(0x05526C56)
    x ^= x * _U(0x53A22864)
    return x


def _reverse_table(bits: int) -> np.ndarray:
    """(2^bits,) the bit-reversed `bits`-bit integers."""
    v = np.arange(1 << bits, dtype=np.int64)
    r = np.zeros_like(v)
    for b in range(bits):
        r |= ((v >> b) & 1) << (bits - 1 - b)
    return r


# Lookup tables for bit reversal (numpy has none): 16 bits, as indices and as the float32
# values of the reversed bits below the binary point.
_REV16 = _reverse_table(16)
_REV16_UNIT = (_REV16 * 2.0**-16).astype(np.float32)


def _take(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    # mode="wrap" skips the bounds check that makes the default take ~1.5x slower; every index
    # here is masked into range first.
    return np.take(table, index, mode="wrap")


def reverse_bits(x: np.ndarray) -> np.ndarray:
    """Bit-reversed uint32 (two 16-bit lookups; for tables, tests and seeds)."""
    x = x.astype(np.uint32)
    low = _take(_REV16, (x & _U(0xFFFF)).astype(np.intp)).astype(np.uint32) << _U(16)
    return low | _take(_REV16, (x >> _U(16)).astype(np.intp)).astype(np.uint32)


# ---- Sobol ---------------------------------------------------------------------------------
# Joe & Kuo 2008 (new-joe-kuo-6.21201), dimensions 2-4: (degree s, coefficients a, m_1..m_s);
# dimension 1 is van der Corput.
_JOE_KUO = ((1, 0, (1,)), (2, 1, (1, 3)), (3, 1, (1, 3, 1)))


def sobol_directions(bits: int = 32) -> np.ndarray:
    """(4, bits) uint32 direction numbers of Sobol dimensions 0..3 (Bratley & Fox 1988)."""
    v = np.zeros((4, bits), np.uint64)
    v[0] = [1 << (31 - k) for k in range(bits)]
    for d, (s, a, m) in enumerate(_JOE_KUO, start=1):
        for k in range(bits):
            if k < s:
                v[d, k] = m[k] << (31 - k)
            else:
                x = v[d, k - s] ^ (v[d, k - s] >> np.uint64(s))
                for j in range(1, s):
                    if (a >> (s - 1 - j)) & 1:
                        x ^= v[d, k - j]
                v[d, k] = x
    return v.astype(np.uint32)


def sobol_table(index_bits: int) -> np.ndarray:
    """(4, 2^index_bits) uint32: Sobol dimensions 0..3, bit-reversed (the domain the scramble
    works in), of index reverse(j) for entry j: the table is looked up by the top index_bits
    of a bit-reversed index, which is how `Sampler.draw` holds its shuffled indices. Built by
    doubling: the points of indices [2^b, 2^(b+1)) are those of [0, 2^b) xor direction b."""
    directions = sobol_directions()
    table = np.zeros((4, 1 << index_bits), np.uint32)
    for b in range(index_bits):
        half = 1 << b
        table[:, half : 2 * half] = table[:, :half] ^ directions[:, b : b + 1]
    j = np.arange(1 << index_bits, dtype=np.uint32)
    by_reversed_index = (reverse_bits(j) >> _U(32 - index_bits)) if index_bits else j
    return np.stack([reverse_bits(row) for row in table])[:, by_reversed_index]


# Sets shuffle their index and scramble each dimension with seeds derived by these constants.
_INDEX_SALT = _U(0xBFF95BFE)
# Sobol tables of 2^20 entries take 16 MB; beyond that many samples per pixel (Cycles allows
# 2^24), the table would have to be built per bit.
MAX_INDEX_BITS = 20
_DIM_SALTS = np.array([0xF8ADE99A, 0x8A0F40A6, 0xCE7CDC33, 0x1C46C3F4], np.uint32)


@dataclass(frozen=True)
class Sampler:
    """The numbers of one render: pattern, seed and the number of sample indices it spans.

    max_samples: the largest sample index + 1 any pixel will use (the Sobol index mask).
    """

    pattern: Pattern = "sobol"
    seed: int = 0
    max_samples: int = 1

    def __post_init__(self) -> None:
        if self.pattern not in ("sobol", "independent"):
            raise ValueError(f"pattern must be 'sobol' or 'independent', not {self.pattern!r}")
        bits = max(0, int(np.ceil(np.log2(max(self.max_samples, 1)))))
        if bits > MAX_INDEX_BITS:
            raise ValueError(
                f"at most 2^{MAX_INDEX_BITS} samples per pixel, not {self.max_samples}"
            )
        object.__setattr__(self, "index_bits", bits)
        if self.pattern == "sobol":
            object.__setattr__(self, "table", _cached_table(bits))

    def pixel_seeds(self, pixel: np.ndarray) -> np.ndarray:
        """(N,) uint32 per-pixel seeds (pixels are decorrelated by hashing)."""
        base = hash32(np.array([self.seed & 0xFFFFFFFF], np.uint32))
        return hash32(pixel.astype(np.uint32) ^ base)

    def reversed_samples(self, sample: np.ndarray) -> np.ndarray:
        """(N,) uint32 bit-reversed sample indices: what `draw` takes (paths keep them)."""
        return reverse_bits(sample)

    def draw(
        self,
        pixel_seed: np.ndarray,
        rev_sample: np.ndarray,
        set_id: np.ndarray | int,
        dims: int,
    ) -> np.ndarray:
        """(dims, N) float32 uniforms of set `set_id` (an int, or (N,) ints per lane) for paths
        with these pixel seeds and bit-reversed sample indices."""
        return unit_f32(self.draw_bits(pixel_seed, rev_sample, set_id, dims))

    def draw_bits(
        self,
        pixel_seed: np.ndarray,
        rev_sample: np.ndarray,
        set_id: np.ndarray | int,
        dims: int,
    ) -> np.ndarray:
        """(dims, N) uint32: the same numbers as `draw`, as 32 bit-reversed bits each, for the
        caller to convert (unit_f32, or unit_f64 where 24 bits are too few: picking one of a
        million lights)."""
        # As Cycles: the set's hash xor the pixel's seed (sobol_burley_sample_*D).
        seed = pixel_seed.astype(np.uint32, copy=False) ^ _set_hash(set_id)
        rev_sample = rev_sample.astype(np.uint32, copy=False)
        out = np.empty((dims, rev_sample.shape[0]), np.uint32)
        if self.pattern == "independent":
            key = hash32(seed ^ rev_sample)
            for d in range(dims):
                out[d] = hash32(key + _DIM_SALTS[d])
            return out
        # The shuffled index: an Owen scramble of the sample index (Burley 2020, section 4),
        # kept bit-reversed; its top index_bits select the Sobol point (sobol_table).
        y = owen_reversed(rev_sample, seed ^ _INDEX_SALT)
        index = (y >> _U(32 - self.index_bits)).astype(np.intp) if self.index_bits else 0 * y
        for d in range(dims):
            np.take(self.table[d], index, out=out[d], mode="wrap")
        return owen_reversed(out, seed ^ _DIM_SALTS[:dims, None])  # every dimension at once


def unit_f32(bits: np.ndarray) -> np.ndarray:
    """float32 uniforms in [0, 1) of bit-reversed uint32s, 24 bits. The top 16 are reverse(y)'s,
    by one table lookup: the scrambled Sobol point's digits to 2^-16. The next 8 are y's bits
    16..23 as they are, not reversed (one lookup instead of two): digits below the sample
    index's are independent fair bits under Owen scrambling, and a fixed reordering keeps them
    so. Only a pixel with over 2^16 samples loses something: its digits 17 and on stay uniform
    but are no longer stratified. Both parts are exact in float32, their sum at most 1 - 2^-24:
    never 1."""
    u = _take(_REV16_UNIT, (bits & _U(0xFFFF)).astype(np.intp))
    u += ((bits >> _U(16)) & _U(0xFF)).astype(np.float32) * np.float32(2.0**-24)
    return u


def unit_f64(bits: np.ndarray) -> np.ndarray:
    """float64 uniforms in [0, 1) of bit-reversed uint32s, all 32 bits."""
    return reverse_bits(bits).astype(np.float64) * 2.0**-32


# Hashes of the set ids, looked up (a path's sets follow its depth: per-lane ids).
_SET_HASHES = hash32(np.arange(1 << 12, dtype=np.uint32))


def _set_hash(set_id: np.ndarray | int) -> np.ndarray:
    return _take(_SET_HASHES, np.asarray(set_id, np.intp))


_TABLES: dict[int, np.ndarray] = {}


def _cached_table(bits: int) -> np.ndarray:
    """Sobol tables are shared by every render with the same index range (4 MB at 2^18)."""
    if bits not in _TABLES:
        _TABLES[bits] = sobol_table(bits)
    return _TABLES[bits]
