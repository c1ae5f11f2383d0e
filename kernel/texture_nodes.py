"""Texture node programs: a material input driven by Blender texture and utility nodes,
evaluated at N shading points at once.

A program is plain data (it travels to worker processes and cluster workers as it is): a list
of operations in evaluation order, each writing one register, and the register its result is
read from. A register is a (k, N) float32 array, k = 1 (a value) or 3 (a colour or vector);
operands are register indices. The exporter (engine/export/texture_graph.py) builds programs
from node trees; the definitions follow Blender's own nodes as Cycles evaluates them (re-derived
from intern/cycles/kernel/svm: svm_checker.h, svm_mapping.h / mapping_util.h, svm_math_util.h,
svm_color_util.h, svm_ramp.h, svm_image.h), with Blender's implicit socket conversions (a colour
read as a value is its luminance, a vector's is its mean; a value read as a colour is grey).

Operations (name, *arguments):
    ("const", values)                        -> k = len(values)
    ("attribute", name)                      the mesh's per-corner attribute `name`
                                             (Mesh.attributes), interpolated; 0 where absent
    ("image", image, vector)                 Image Texture (flat projection) at vector.xy;
                                             `image` indexes the program's images
    ("checker", vector, colour1, colour2, scale)
    ("mapping", kind, vector, location, rotation, scale)   kind POINT|TEXTURE|VECTOR|NORMAL
    ("noise", vector, scale, detail, roughness, lacunarity, distortion, normalize, output)
                                             Noise Texture (fBM, 3D; noise.py), `detail` a
                                             number, output "fac" or "color"
    ("voronoi", vector, scale, randomness, output)   Voronoi Texture (F1, Euclidean, 3D),
                                             output "distance", "color" or "position"
    ("gradient", vector, kind)               Gradient Texture (svm/gradient.h), a value
    ("mix", blend, factor, a, b, clamp)      Mix (colour) / MixRGB
    ("hsv", colour, factor, hue, saturation, value)   Hue/Saturation/Value (svm/hsv.h)
    ("bright_contrast", colour, bright, contrast)     Brightness/Contrast
    ("vector_math", op, a, b, c, scale, output)       Vector Math, output "vector" | "value"
    ("math", op, a, b, c, clamp)             Math (values)
    ("invert", factor, colour)
    ("ramp", factor, positions, colours, interpolation)    Color Ramp (CONSTANT | LINEAR)
    ("gamma", colour, gamma)
    ("separate", vector, axis)               Separate XYZ / RGB (one component)
    ("combine", x, y, z)                     Combine XYZ / RGB
    ("luminance", colour)  ("average", vector)  ("grey", value)   implicit conversions
    ("normal_map", colour, strength, tangent)  Normal Map, tangent space: the shading normal
                                             perturbed by 2 colour - 1 in the frame of the
                                             per-corner tangent attribute `tangent` (xyz, sign)
    ("bump", height, strength, distance, invert, normal)   Bump: `height` a program of its own,
                                             evaluated at the point and at two nearby points
                                             of its triangle; `normal` a register or -1 (the
                                             shading normal)

Attributes named with "@" are the shading point's own: "@normal" its shading normal, "@edges"
its triangle's two edges (6, N), in the kernel's frame.
"""

from __future__ import annotations

import numpy as np

from . import noise
from .geometry import barycentrics_of
from .textures import lookup, srgb_to_linear

F32 = np.float32
# Rec. 709 luminance, Blender's default scene-linear coefficients (colour -> value sockets).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], F32).reshape(3, 1)


# Bump's finite differences step this fraction of a triangle's longest edge along the surface:
# small enough that a smooth height's difference quotient is its gradient (Cycles steps by the
# ray's footprint, which tends to the same limit), large enough for float32 differences.
BUMP_STEP = 1e-3


class Evaluator:
    """Evaluates programs at N points given the interpolated attributes the program reads."""

    def __init__(self, attributes, n: int, shifted=None, length_scale: float = 1.0) -> None:
        self.attributes = attributes  # callable: name -> (k, N) float32 or None
        self.n = n
        # shifted(db1, db2) -> an Evaluator of the points moved by those barycentrics (Bump).
        self.shifted = shifted
        self.length_scale = length_scale  # kernel units per scene metre (Bump distances)

    def run(self, program: dict) -> np.ndarray:
        """(3, N) float32 result of a program."""
        regs: list[np.ndarray] = []
        for op in program["ops"]:
            regs.append(self._op(op, regs, program))
        out = regs[program["output"]]
        return np.broadcast_to(out, (3, self.n)) if out.shape[0] == 1 else out

    def _op(self, op, regs, program) -> np.ndarray:
        name, *args = op
        return getattr(self, "_" + name)(regs, program, *args)

    # ---- sources ------------------------------------------------------------------------------
    def _const(self, regs, program, values):
        return np.broadcast_to(np.asarray(values, F32).reshape(-1, 1), (len(values), self.n))

    def _attribute(self, regs, program, name):
        value = self.attributes(name)
        return np.zeros((3, self.n), F32) if value is None else value

    # ---- textures -----------------------------------------------------------------------------
    def _image(self, regs, program, image, vector):
        tex = program["images"][image]
        v = regs[vector]
        rgb = lookup(tex["image"], v[0], v[1], tex["interpolation"], tex["extension"])
        return srgb_to_linear(rgb) if tex["encoding"] == "srgb" else rgb

    def _checker(self, regs, program, vector, colour1, colour2, scale):
        # svm_checker.h: nudged coordinates avoid flicker exactly on integer boundaries.
        p = (regs[vector] * regs[scale][0] + F32(0.000001)) * F32(0.999999)
        i = np.abs(np.floor(p).astype(np.int64)) % 2
        on = (i[0] == i[1]) == (i[2] == 1)
        return np.where(on, regs[colour1], regs[colour2]).astype(F32)

    def _mapping(self, regs, program, kind, vector, location, rotation, scale):
        """mapping_util.h: POINT  R (v s) + t;  TEXTURE  R^T (v - t) / s;  VECTOR  R (v s);
        NORMAL  normalize(R (v / s)); R the Euler XYZ rotation Rz Ry Rx."""
        v, t, s = regs[vector], regs[location], regs[scale]
        r = euler_matrices(regs[rotation])
        if kind == "TEXTURE":
            out = np.einsum("jin,jn->in", r, v - t)
            return _safe_divide(out, s)
        if kind == "NORMAL":
            out = np.einsum("ijn,jn->in", r, _safe_divide(v, s))
            length = np.sqrt((out * out).sum(axis=0))
            return np.where(length > 0, out / np.where(length > 0, length, 1), 0).astype(F32)
        out = np.einsum("ijn,jn->in", r, v * s)
        return (out + t if kind == "POINT" else out).astype(F32)

    def _noise(self, regs, program, vector, scale, detail, roughness, lacunarity, distortion,
               normalize, output):  # fmt: skip
        p = regs[vector] * regs[scale][0]
        value, colour = noise.noise_texture(
            p, detail, regs[roughness][0], regs[lacunarity][0], regs[distortion][0], normalize,
            output == "color",
        )  # fmt: skip
        return colour if output == "color" else value[None]

    def _voronoi(self, regs, program, vector, scale, randomness, output):
        s = regs[scale][0]
        randomness = np.clip(regs[randomness][0], 0, 1)
        distance, colour, position = noise.voronoi_f1(regs[vector] * s, randomness)
        if output == "distance":
            return distance[None]
        if output == "color":
            return colour
        return _safe_divide(position, np.broadcast_to(s, position.shape))

    def _gradient(self, regs, program, vector, kind):
        return np.clip(gradient(kind, regs[vector]), 0, 1)[None].astype(F32)

    # ---- colour and value utilities -----------------------------------------------------------
    def _hsv(self, regs, program, colour, factor, hue, saturation, value):
        c = regs[colour]
        h, s, v = rgb_to_hsv(c)
        h = np.mod(h + regs[hue][0] + F32(0.5), 1)  # fractf
        s = np.clip(s * regs[saturation][0], 0, 1)
        out = hsv_to_rgb(h, s, v * regs[value][0])
        t = regs[factor][0]
        return np.maximum(t * out + (1 - t) * c, 0).astype(F32)

    def _bright_contrast(self, regs, program, colour, bright, contrast):
        a = 1 + regs[contrast][0]
        b = regs[bright][0] - regs[contrast][0] * F32(0.5)
        return np.maximum(a * regs[colour] + b, 0).astype(F32)

    def _vector_math(self, regs, program, op, a, b, c, scale, output):
        out = vector_math(op, regs[a], regs[b], regs[c], regs[scale][0])
        return out.astype(F32) if output == "vector" or out.shape[0] == 1 else out[:1]

    def _mix(self, regs, program, blend, factor, a, b, clamp):
        t = np.clip(regs[factor][0], 0, 1)
        out = mix_colours(blend, t, regs[a], regs[b])
        return np.clip(out, 0, 1) if clamp else out

    def _math(self, regs, program, op, a, b, c, clamp):
        out = math_op(op, regs[a][0], regs[b][0], regs[c][0])[None]
        return np.clip(out, 0, 1).astype(F32) if clamp else out.astype(F32)

    def _invert(self, regs, program, factor, colour):
        t = regs[factor][0]
        c = regs[colour]
        return ((1 - t) * c + t * (1 - c)).astype(F32)

    def _ramp(self, regs, program, factor, positions, colours, interpolation):
        return colour_ramp(regs[factor][0], positions, colours, interpolation)

    def _gamma(self, regs, program, colour, gamma):
        c, g = regs[colour], regs[gamma][0]
        with np.errstate(invalid="ignore", over="ignore"):
            out = np.where(c > 0, np.power(np.maximum(c, 0), g), c)
        return np.nan_to_num(out, nan=0.0, posinf=0.0).astype(F32)

    def _normal_map(self, regs, program, colour, strength, tangent):
        """Cycles' svm_node_normal_map (tangent space): N = normalize(c.x T + c.y B + c.z n),
        B = sign (n x T), then blended towards n by strength."""
        n = self.attributes("@normal")
        t4 = self.attributes(tangent)
        c = 2 * regs[colour] - 1
        if t4 is None:  # no UV map: Cycles leaves the normal unchanged
            return n
        t, sign = t4[:3], t4[3] if t4.shape[0] > 3 else np.ones(self.n, F32)
        b = sign * np.cross(n, t, axis=0)
        out = _normalized(c[0] * t + c[1] * b + c[2] * n, n)
        k = np.maximum(regs[strength][0], 0)
        return _normalized(n + (out - n) * k, n)

    def _bump(self, regs, program, height, strength, distance, invert, normal):
        """Cycles' svm_node_set_bump, by finite differences of `height` along two surface
        tangents dPdx, dPdy: N = normalize(|det| n - d sign(det) surfgrad), blended by
        strength; det = dPdx . (dPdy x n), surfgrad = (h_x - h_c) (dPdy x n) + (h_y - h_c)
        (n x dPdx)."""
        n = self.attributes("@normal") if normal < 0 else regs[normal]
        edges = self.attributes("@edges")
        e1, e2 = edges[:3].astype(np.float64), edges[3:].astype(np.float64)
        n64 = n.astype(np.float64)
        t1 = e1 - (e1 * n64).sum(0) * n64
        t1 = t1 / np.maximum(np.sqrt((t1 * t1).sum(0)), 1e-30)
        t2 = np.cross(n64, t1, axis=0)
        step = BUMP_STEP * np.sqrt(np.maximum((e1 * e1).sum(0), (e2 * e2).sum(0)))
        dpdx, dpdy = t1 * step, t2 * step
        h_c = self.shifted(None).run_value(height)
        h_x = self.shifted(barycentrics_of(dpdx, e1, e2)).run_value(height)
        h_y = self.shifted(barycentrics_of(dpdy, e1, e2)).run_value(height)
        rx, ry = np.cross(dpdy, n64, axis=0), np.cross(n64, dpdx, axis=0)
        det = (dpdx * rx).sum(0)
        surfgrad = (h_x - h_c) * rx + (h_y - h_c) * ry
        d = regs[distance][0].astype(np.float64) * self.length_scale * (-1 if invert else 1)
        out = _normalized(np.abs(det) * n64 - d * np.sign(det) * surfgrad, n64)
        k = np.maximum(regs[strength][0], 0)
        return _normalized(k * out + (1 - k) * n64, n64).astype(F32)

    def run_value(self, program: dict) -> np.ndarray:
        """(N,) float64 first channel of a program (a Bump height)."""
        return self.run(program)[0].astype(np.float64)

    def _separate(self, regs, program, vector, axis):
        return regs[vector][axis : axis + 1]

    def _combine(self, regs, program, x, y, z):
        return np.concatenate([regs[x][:1], regs[y][:1], regs[z][:1]]).astype(F32)

    def _luminance(self, regs, program, colour):
        return (LUMINANCE * regs[colour]).sum(axis=0, keepdims=True)

    def _average(self, regs, program, vector):
        return regs[vector].mean(axis=0, keepdims=True)

    def _grey(self, regs, program, value):
        return np.broadcast_to(regs[value][:1], (3, self.n))


def _normalized(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    length = np.sqrt((v * v).sum(axis=0))
    return np.where(length > 1e-30, v / np.where(length > 1e-30, length, 1), fallback)


def gradient(kind: str, p: np.ndarray) -> np.ndarray:
    """(N,) Gradient Texture before clamping (svm/gradient.h)."""
    x, y, z = p
    if kind == "LINEAR":
        return x
    if kind == "QUADRATIC":
        return np.maximum(x, 0) ** 2
    if kind == "EASING":
        r = np.clip(x, 0, 1)
        t = r * r
        return 3 * t - 2 * t * r
    if kind == "DIAGONAL":
        return (x + y) * F32(0.5)
    if kind == "RADIAL":
        return np.arctan2(y, x) / F32(2 * np.pi) + F32(0.5)
    # Biased so that unit vectors give exactly 0 (as Cycles).
    r = np.maximum(F32(0.999999) - np.sqrt(x * x + y * y + z * z), 0)
    if kind == "QUADRATIC_SPHERE":
        return r * r
    if kind == "SPHERICAL":
        return r
    raise ValueError(f"gradient type {kind!r} is not supported")


GRADIENT_KINDS = ("LINEAR", "QUADRATIC", "EASING", "DIAGONAL", "RADIAL", "QUADRATIC_SPHERE",
                  "SPHERICAL")  # fmt: skip


def rgb_to_hsv(c: np.ndarray):
    """Hue, saturation, value of (3, N) colours (Smith 1978, "Color Gamut Transform Pairs";
    Cycles' util/color.h)."""
    cmax, cmin = c.max(axis=0), c.min(axis=0)
    delta = cmax - cmin
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(cmax != 0, delta / np.where(cmax != 0, cmax, 1), 0)
        k = (cmax - c) / np.where(delta != 0, delta, 1)
    h = np.where(
        c[0] == cmax, k[2] - k[1], np.where(c[1] == cmax, 2 + k[0] - k[2], 4 + k[1] - k[0])
    )
    h = h / 6
    h = np.where(h < 0, h + 1, h)
    return np.where(s != 0, h, 0), s, cmax


def hsv_to_rgb(h, s, v) -> np.ndarray:
    h = np.where(h == 1, 0, h) * 6
    i = np.floor(h)
    f = h - i
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    choices = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = np.stack(choices[5])
    for k in range(4, -1, -1):
        out = np.where(i == k, np.stack(choices[k]), out)
    return np.where(s != 0, out, np.stack([v, v, v]))


def vector_math(op: str, a, b, c, scale) -> np.ndarray:
    """(3, N) or (1, N) Vector Math (svm/math_util.h, svm_math_vector), common operations."""
    with np.errstate(all="ignore"):
        if op in ("ADD", "SUBTRACT", "MULTIPLY", "MINIMUM", "MAXIMUM"):
            fn = {"ADD": np.add, "SUBTRACT": np.subtract, "MULTIPLY": np.multiply,
                  "MINIMUM": np.minimum, "MAXIMUM": np.maximum}[op]  # fmt: skip
            return fn(a, b)
        if op == "DIVIDE":
            return _safe_divide(a, b)
        if op == "MULTIPLY_ADD":
            return a * b + c
        if op == "CROSS_PRODUCT":
            return np.cross(a, b, axis=0)
        if op == "SCALE":
            return a * scale
        if op == "NORMALIZE":
            return _normalized(a, np.zeros_like(a))
        if op == "ABSOLUTE":
            return np.abs(a)
        if op == "FLOOR":
            return np.floor(a)
        if op == "FRACTION":
            return a - np.floor(a)
        if op == "DOT_PRODUCT":
            return (a * b).sum(axis=0, keepdims=True)
        if op == "LENGTH":
            return np.sqrt((a * a).sum(axis=0, keepdims=True))
        if op == "DISTANCE":
            return np.sqrt(((a - b) ** 2).sum(axis=0, keepdims=True))
    raise ValueError(f"vector math operation {op!r} is not supported")


VECTOR_MATH_OPS = ("ADD", "SUBTRACT", "MULTIPLY", "MINIMUM", "MAXIMUM", "DIVIDE", "MULTIPLY_ADD",
                   "CROSS_PRODUCT", "SCALE", "NORMALIZE", "ABSOLUTE", "FLOOR", "FRACTION",
                   "DOT_PRODUCT", "LENGTH", "DISTANCE")  # fmt: skip


def euler_matrices(euler: np.ndarray) -> np.ndarray:
    """(3, 3, N) rotation matrices Rz Ry Rx of (3, N) Euler XYZ angles (Cycles'
    euler_to_transform)."""
    cx, cy, cz = np.cos(euler)
    sx, sy, sz = np.sin(euler)
    return np.array(
        [
            [cy * cz, sy * sx * cz - cx * sz, sy * cx * cz + sx * sz],
            [cy * sz, sy * sx * sz + cx * cz, sy * cx * sz - sx * cz],
            [-sy, cy * sx, cy * cx],
        ],
        F32,
    )


def _safe_divide(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.where(b != 0, a / np.where(b != 0, b, 1), 0).astype(F32)


def mix_colours(blend: str, t: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """svm_color_util.h's blend modes (the common ones), t in [0, 1]."""
    if blend == "MIX":
        return (1 - t) * a + t * b
    if blend == "ADD":
        return a + t * b
    if blend == "MULTIPLY":
        return a * ((1 - t) + t * b)
    if blend == "SUBTRACT":
        return a - t * b
    if blend == "SCREEN":
        return 1 - ((1 - t) + t * (1 - b)) * (1 - a)
    if blend == "DIFFERENCE":
        return (1 - t) * a + t * np.abs(a - b)
    if blend == "DARKEN":
        return (1 - t) * a + t * np.minimum(a, b)
    if blend == "LIGHTEN":
        return (1 - t) * a + t * np.maximum(a, b)
    raise ValueError(f"mix blend {blend!r} is not supported")


MIX_BLENDS = ("MIX", "ADD", "MULTIPLY", "SUBTRACT", "SCREEN", "DIFFERENCE", "DARKEN", "LIGHTEN")


def math_op(op: str, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """svm_math_util.h's svm_math, the common operations (Blender's safe variants: a division
    by zero, a negative base's fractional power and log of a non-positive give 0)."""
    with np.errstate(all="ignore"):
        if op == "ADD":
            return a + b
        if op == "SUBTRACT":
            return a - b
        if op == "MULTIPLY":
            return a * b
        if op == "DIVIDE":
            return _safe_divide(a, b)
        if op == "MULTIPLY_ADD":
            return a * b + c
        if op == "POWER":
            whole = np.floor(b) == b
            ok = (a >= 0) | whole
            return np.where(ok, np.power(np.where(ok, a, 1), b), 0)
        if op == "MINIMUM":
            return np.minimum(a, b)
        if op == "MAXIMUM":
            return np.maximum(a, b)
        if op == "LESS_THAN":
            return (a < b).astype(F32)
        if op == "GREATER_THAN":
            return (a > b).astype(F32)
        if op == "ABSOLUTE":
            return np.abs(a)
        if op == "FLOOR":
            return np.floor(a)
        if op == "FRACT":
            return a - np.floor(a)
        if op == "MODULO":  # C fmod, sign of a (Blender's "Truncated Modulo")
            return np.where(b != 0, np.fmod(a, np.where(b != 0, b, 1)), 0)
        if op == "SQRT":
            return np.where(a > 0, np.sqrt(np.maximum(a, 0)), 0)
        if op == "SINE":
            return np.sin(a)
        if op == "COSINE":
            return np.cos(a)
    raise ValueError(f"math operation {op!r} is not supported")


MATH_OPS = ("ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "POWER", "MINIMUM",
            "MAXIMUM", "LESS_THAN", "GREATER_THAN", "ABSOLUTE", "FLOOR", "FRACT", "MODULO",
            "SQRT", "SINE", "COSINE")  # fmt: skip


def colour_ramp(t: np.ndarray, positions, colours, interpolation: str) -> np.ndarray:
    """(3, N) Color Ramp at factors t (Blender's colorband: below the first stop its colour,
    above the last the last's; LINEAR blends neighbours, CONSTANT holds the stop at or below t).
    `positions` ascending (S,), `colours` (S, 3)."""
    pos = np.asarray(positions, np.float64)
    col = np.asarray(colours, np.float64)
    t = np.asarray(t, np.float64)
    if interpolation == "CONSTANT":
        i = np.clip(np.searchsorted(pos, t, side="right") - 1, 0, pos.size - 1)
        return col[i].T.astype(F32)
    return np.stack([np.interp(t, pos, col[:, k]) for k in range(3)]).astype(F32)


RAMP_INTERPOLATIONS = ("LINEAR", "CONSTANT")


def attribute_names(program: dict) -> set[str]:
    """The mesh attributes a program (and the height programs of its Bump nodes) reads."""
    names = set()
    for op in program["ops"]:
        if op[0] == "attribute" and not op[1].startswith("@"):
            names.add(op[1])
        elif op[0] == "normal_map":
            names.add(op[3])
        elif op[0] == "bump":
            names |= attribute_names(op[1])
    return names


class SceneTextures:
    """A scene's texture programs and the per-corner attribute tables they read, prepared once
    (tables (k * 3, T) float32, so a hit's three corners are one gather)."""

    def __init__(self, programs: tuple, mesh_attributes: dict, tri_table=None,
                 length_scale: float = 1.0) -> None:  # fmt: skip
        self.programs = programs
        self.tri_table = tri_table  # (13, T) p0, e1, e2, ng, offset: edges for Bump
        self.length_scale = length_scale
        names = set().union(*(attribute_names(p) for p in programs))
        self.tables = {
            name: (values.shape[2], np.ascontiguousarray(values.reshape(values.shape[0], -1).T))
            for name, values in mesh_attributes.items()
            if name in names
        }

    def colours(self, program, prim, b1, b2, normal=None, default=1.0) -> np.ndarray:
        """(3, E) float32 results of program[e] (-1: `default`) at E points on triangles prim
        at barycentrics (b1, b2), with shading normals `normal` (3, E) for normal programs."""
        out = np.full((3, program.shape[0]), default, F32)
        if normal is not None:
            out[:] = normal
        for index in np.unique(program[program >= 0]):
            sel = np.flatnonzero(program == index)
            n = None if normal is None else normal[:, sel]
            out[:, sel] = self._evaluator(prim[sel], b1[sel], b2[sel], n).run(self.programs[index])
        return out

    def _evaluator(self, prim, b1, b2, normal) -> Evaluator:
        def attribute(name: str):
            if name == "@normal":
                return normal
            if name == "@edges":
                return self.tri_table[3:9, prim]
            entry = self.tables.get(name)
            if entry is None:
                return None
            k, table = entry
            c = table[:, prim]
            value = (1 - b1 - b2) * c[0:k] + b1 * c[k : 2 * k] + b2 * c[2 * k : 3 * k]
            if k < 3:  # UV maps: (u, v, 0), as Cycles' UV output
                value = np.concatenate([value, np.zeros((3 - k, prim.shape[0]), F32)])
            keep = 4 if name.startswith("tangent:") else 3  # a tangent carries its sign
            return value[:keep].astype(F32)

        def shifted(step):
            if step is None:
                return self._evaluator(prim, b1, b2, normal)
            return self._evaluator(prim, b1 + step[0], b2 + step[1], normal)

        return Evaluator(attribute, prim.shape[0], shifted, self.length_scale)
