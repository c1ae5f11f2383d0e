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
    ("mix", blend, factor, a, b, clamp)      Mix (colour) / MixRGB
    ("math", op, a, b, c, clamp)             Math (values)
    ("invert", factor, colour)
    ("ramp", factor, positions, colours, interpolation)    Color Ramp (CONSTANT | LINEAR)
    ("gamma", colour, gamma)
    ("separate", vector, axis)               Separate XYZ / RGB (one component)
    ("combine", x, y, z)                     Combine XYZ / RGB
    ("luminance", colour)  ("average", vector)  ("grey", value)   implicit conversions
"""

from __future__ import annotations

import numpy as np

from .textures import lookup, srgb_to_linear

F32 = np.float32
# Rec. 709 luminance, Blender's default scene-linear coefficients (colour -> value sockets).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], F32).reshape(3, 1)


class Evaluator:
    """Evaluates programs at N points given the interpolated attributes the program reads."""

    def __init__(self, attributes, n: int) -> None:
        self.attributes = attributes  # name -> (k, N) float32, or a callable name -> array
        self.n = n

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

    # ---- colour and value utilities -----------------------------------------------------------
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
            return np.where(b != 0, a / np.where(b != 0, b, 1), 0)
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
    """The mesh attributes a program reads."""
    return {op[1] for op in program["ops"] if op[0] == "attribute"}


class SceneTextures:
    """A scene's texture programs and the per-corner attribute tables they read, prepared once
    (tables (k * 3, T) float32, so a hit's three corners are one gather)."""

    def __init__(self, programs: tuple, mesh_attributes: dict) -> None:
        self.programs = programs
        names = set().union(*(attribute_names(p) for p in programs))
        self.tables = {
            name: (values.shape[2], np.ascontiguousarray(values.reshape(values.shape[0], -1).T))
            for name, values in mesh_attributes.items()
            if name in names
        }

    def colours(self, program, prim, b1, b2) -> np.ndarray:
        """(3, E) float32 results of program[e] (-1: white) at E points on triangles prim at
        barycentrics (b1, b2)."""
        out = np.ones((3, program.shape[0]), F32)
        for index in np.unique(program[program >= 0]):
            sel = np.flatnonzero(program == index)
            out[:, sel] = self._run(self.programs[index], prim[sel], b1[sel], b2[sel])
        return out

    def _run(self, program: dict, prim, b1, b2) -> np.ndarray:
        def attribute(name: str):
            entry = self.tables.get(name)
            if entry is None:
                return None
            k, table = entry
            c = table[:, prim]
            value = (1 - b1 - b2) * c[0:k] + b1 * c[k : 2 * k] + b2 * c[2 * k : 3 * k]
            if k < 3:  # UV maps: (u, v, 0), as Cycles' UV output
                value = np.concatenate([value, np.zeros((3 - k, prim.shape[0]), F32)])
            return value[:3].astype(F32)

        return Evaluator(attribute, prim.shape[0]).run(program)
