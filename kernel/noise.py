"""Blender's Noise and Voronoi textures (3D), vectorised, as Cycles defines them.

Noise: gradient noise (Perlin 2002, "Improving Noise": quintic fade, 12 gradient directions
picked by a hash of the lattice point) with the lattice hashed by Bob Jenkins' lookup3 (as
Cycles' util/hash.h), scaled to [-1, 1] by Open Shading Language's constant 0.9820 and repeated
every 1e5 units; fractal Brownian motion over octaves (Musgrave, "Texturing and Modeling", ch.
16), optional domain distortion, and a colour from two more copies at random offsets
(intern/cycles/kernel/svm/noise.h, fractal_noise.h, noisetex.h).

Voronoi: Worley's cellular texture (Worley 1996, "A Cellular Texture Basis Function"), F1 with
the Euclidean metric: one feature point per unit cell, jittered by `randomness` with a PCG hash
of the cell (Jarzynski & Olano 2020, "Hash Functions for GPU Rendering", JCGT 9(3)), the
nearest of the 27 around the point (intern/cycles/kernel/svm/voronoi.h).

Integer arithmetic wraps modulo 2^32 as in C: numpy's uint32 / int32 arrays do the same.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32
U32 = np.uint32
NOISE_REPEAT = F32(100000.0)
NOISE_SCALE_3D = F32(0.9820)
_JENKINS_INIT = {n: U32((0xDEADBEEF + (n << 2) + 13) & 0xFFFFFFFF) for n in (1, 2, 3)}


def _rot(x: np.ndarray, k: int) -> np.ndarray:
    return (x << U32(k)) | (x >> U32(32 - k))


def _final(a, b, c):
    """lookup3's final mix of three 32-bit words."""
    c ^= b
    c -= _rot(b, 14)
    a ^= c
    a -= _rot(c, 11)
    b ^= a
    b -= _rot(a, 25)
    c ^= b
    c -= _rot(b, 16)
    a ^= c
    a -= _rot(c, 4)
    b ^= a
    b -= _rot(a, 14)
    c ^= b
    c -= _rot(b, 24)
    return c


def hash_uint3(x, y, z) -> np.ndarray:
    shape = np.broadcast(x, y, z).shape
    a = np.full(shape, _JENKINS_INIT[3], U32)
    b, c = a.copy(), a.copy()
    with np.errstate(over="ignore"):
        c += np.asarray(z).astype(U32)
        b += np.asarray(y).astype(U32)
        a += np.asarray(x).astype(U32)
        return _final(a, b, c)


def hash_uint2(x, y) -> np.ndarray:
    shape = np.broadcast(x, y).shape
    a = np.full(shape, _JENKINS_INIT[2], U32)
    b, c = a.copy(), a.copy()
    with np.errstate(over="ignore"):
        b += np.asarray(y).astype(U32)
        a += np.asarray(x).astype(U32)
        return _final(a, b, c)


def hash_float2_to_float(x: float, y: float) -> float:
    """A float in [0, 1] from the bits of two floats (Cycles' hash_float2_to_float)."""
    bits = np.array([x, y], F32).view(U32)
    h = hash_uint2(bits[0:1], bits[1:2])[0]
    return float(F32(h) * F32(1.0 / 4294967295.0))


def random_offset(seed: float) -> np.ndarray:
    """(3, 1) float32 offset in [100, 200]^3 that seeds a copy of the noise."""
    return np.array(
        [[100.0 + hash_float2_to_float(seed, k) * 100.0] for k in range(3)], F32
    )  # fmt: skip


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * F32(6) - F32(15)) + F32(10))


def _grad3(h: np.ndarray, x, y, z) -> np.ndarray:
    h = h & U32(15)
    u = np.where(h < 8, x, y)
    v = np.where(h < 4, y, np.where((h == 12) | (h == 14), x, z))
    return np.where(h & U32(1), -u, u) + np.where(h & U32(2), -v, v)


def perlin_3d(p: np.ndarray) -> np.ndarray:
    """(N,) gradient noise at (3, N) float32 points."""
    cell = np.floor(p)
    f = (p - cell).astype(F32)
    i = cell.astype(np.int64).astype(np.int32)
    w = _fade(f)
    corners = []
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                h = hash_uint3(i[0] + dx, i[1] + dy, i[2] + dz)
                corners.append(_grad3(h, f[0] - dx, f[1] - dy, f[2] - dz))
    x1, y1, z1 = 1 - w[0], 1 - w[1], 1 - w[2]
    c = [corners[k] * x1 + corners[k + 1] * w[0] for k in range(0, 8, 2)]
    return (z1 * (y1 * c[0] + w[1] * c[1]) + w[2] * (y1 * c[2] + w[1] * c[3])).astype(F32)


def snoise_3d(p: np.ndarray) -> np.ndarray:
    """Signed noise in about [-1, 1], repeating every NOISE_REPEAT (float precision)."""
    value = NOISE_SCALE_3D * perlin_3d(np.fmod(p, NOISE_REPEAT).astype(F32))
    return np.where(np.isfinite(value), value, 0).astype(F32)


def noise_fbm(p, detail: float, roughness, lacunarity, normalize: bool) -> np.ndarray:
    """Fractal Brownian motion of snoise_3d: octaves 0..floor(detail) and a fractional one."""
    fscale, amp = F32(1), np.ones(p.shape[1], F32)
    maxamp = np.zeros(p.shape[1], F32)
    total = np.zeros(p.shape[1], F32)
    for _ in range(int(detail) + 1):
        total += snoise_3d(fscale * p) * amp
        maxamp += amp
        amp = amp * roughness
        fscale = fscale * lacunarity
    rmd = F32(detail - np.floor(detail))
    if rmd == 0:
        return (F32(0.5) * total / maxamp + F32(0.5)) if normalize else total
    total2 = total + snoise_3d(fscale * p) * amp
    if normalize:
        a = F32(0.5) * total / maxamp + F32(0.5)
        b = F32(0.5) * total2 / (maxamp + amp) + F32(0.5)
        return a + (b - a) * rmd
    return total + (total2 - total) * rmd


def noise_texture(p, detail, roughness, lacunarity, distortion, normalize, colour: bool):
    """(value (N,), colour (3, N) or None) of Blender's Noise Texture (fBM, 3D) at p (already
    times Scale)."""
    detail = float(np.clip(detail, 0.0, 15.0))
    roughness = np.maximum(roughness, F32(0))
    if np.any(distortion != 0):
        p = p + np.stack([snoise_3d(p + random_offset(float(k))) for k in range(3)]) * distortion
    value = noise_fbm(p, detail, roughness, lacunarity, normalize)
    if not colour:
        return value, None
    others = [noise_fbm(p + random_offset(float(k)), detail, roughness, lacunarity, normalize)
              for k in (3, 4)]  # fmt: skip
    return value, np.stack([value, *others]).astype(F32)


def hash_int3_to_float3(cell: np.ndarray) -> np.ndarray:
    """(3, N) floats in [0, 1] from (3, N) int32 cells (PCG 3D, signed, as Cycles)."""
    with np.errstate(over="ignore"):
        v = cell.astype(np.int32) * np.int32(1664525) + np.int32(1013904223)
        x, y, z = v[0].copy(), v[1].copy(), v[2].copy()
        for step in range(2):
            x += y * z
            y += z * x
            z += x * y
            if step == 0:
                x ^= x >> 16
                y ^= y >> 16
                z ^= z >> 16
    h = np.stack([x, y, z]) & np.int32(0x7FFFFFFF)
    return h.astype(F32) * F32(1.0 / 2147483647.0)


def voronoi_f1(p: np.ndarray, randomness):
    """(distance (N,), colour (3, N), position (3, N)) of the nearest feature point to (3, N)
    points p (already times Scale), Euclidean."""
    cell_f = np.floor(p)
    local = (p - cell_f).astype(F32)
    cell = cell_f.astype(np.int64).astype(np.int32)
    best = np.full(p.shape[1], np.inf, F32)
    target = np.zeros((3, p.shape[1]), F32)
    offset = np.zeros((3, p.shape[1]), np.int32)
    for k in (-1, 0, 1):
        for j in (-1, 0, 1):
            for i in (-1, 0, 1):
                o = np.array([[i], [j], [k]], np.int32)
                point = o.astype(F32) + hash_int3_to_float3(cell + o) * randomness
                d = ((point - local) ** 2).sum(axis=0)
                closer = d < best
                best = np.where(closer, d, best)
                target = np.where(closer, point, target)
                offset = np.where(closer, o, offset)
    distance = np.sqrt(((target - local) ** 2).sum(axis=0)).astype(F32)
    return distance, hash_int3_to_float3(cell + offset), (target + cell_f).astype(F32)
