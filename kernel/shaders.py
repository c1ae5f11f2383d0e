"""Blender's shader nodes as closure rows, the way Cycles sets them up (kernel/svm/closure.h,
Blender 4.x/5.x): one function per node, from its input values to rows of a
scene.Closures table (`material` left for the caller). The exporter reads the node inputs and
calls these; tests and procedural scenes build materials with them too.

Blender's roughness r gives GGX alpha = r^2. Multiscatter GGX (Blender's default distribution)
sets each lobe's energy compensation. The Principled BSDF stacks, top first: transparency
(1 - alpha), a coat (attenuating and tinting all below it), emission, a metal (F82-tint), a
transmission lobe (rough glass, transmission tinted by sqrt(base colour)), a dielectric
specular layer of index ior (its reflectance scaled by 2 x Specular IOR Level and tinted by
Specular Tint) attenuating the diffuse base under it.
"""

from __future__ import annotations

import numpy as np

from .microfacet import f0_from_ior, ior_from_f0
from .scene import (
    CLOSURE_DIFFUSE,
    CLOSURE_GLASS,
    CLOSURE_GLOSSY,
    CLOSURE_HOLDOUT,
    CLOSURE_REFRACTION,
    CLOSURE_TRANSLUCENT,
    CLOSURE_TRANSPARENT,
    FRESNEL_CONDUCTOR,
    FRESNEL_DIELECTRIC,
    FRESNEL_F82,
    FRESNEL_NONE,
    FRESNEL_SCHLICK_IOR,
)

# Cycles allocates no closure below this weight (closure/alloc.h, CLOSURE_WEIGHT_CUTOFF).
WEIGHT_CUTOFF = 1e-5


def _rgb(v) -> tuple[float, float, float]:
    a = np.broadcast_to(np.asarray(v, np.float64), (3,))
    return tuple(float(x) for x in a)


def _sat(x: float) -> float:
    return float(min(max(x, 0.0), 1.0))


def diffuse(colour) -> list[dict]:
    return [{"kind": CLOSURE_DIFFUSE, "weight": _rgb(colour)}]


def translucent(colour) -> list[dict]:
    return [{"kind": CLOSURE_TRANSLUCENT, "weight": _rgb(colour)}]


def transparent(colour) -> list[dict]:
    return [{"kind": CLOSURE_TRANSPARENT, "weight": _rgb(colour)}]


def holdout(weight: float = 1.0) -> list[dict]:
    return [{"kind": CLOSURE_HOLDOUT, "weight": _rgb(weight)}]


def glossy(colour, roughness: float, anisotropy: float = 0.0, rotation: float = 0.0,
           multiscatter: bool = True) -> list[dict]:  # fmt: skip
    """Glossy BSDF: GGX of weight `colour`, alpha = r^2 stretched by anisotropy a in
    (-0.99, 0.99): alpha_x = alpha (1 - a), alpha_y = alpha / (1 - a) for a >= 0 (their
    inverses for a < 0). Multiscatter compensates with the colour as mean Fresnel."""
    alpha = _sat(roughness) ** 2
    a = float(np.clip(anisotropy, -0.99, 0.99))
    if abs(a) <= 1e-4:
        ax = ay = alpha
    elif a < 0:
        ax, ay = alpha / (1 + a), alpha * (1 + a)
    else:
        ax, ay = alpha * (1 - a), alpha / (1 - a)
    return [{"kind": CLOSURE_GLOSSY, "weight": _rgb(colour), "alpha": (ax, ay),
             "fresnel": FRESNEL_NONE, "f0": _rgb(colour), "multiscatter": multiscatter,
             "rotation": rotation}]  # fmt: skip


def _stretched(roughness: float, anisotropic: float) -> tuple[float, float]:
    """The Principled and Metallic BSDFs' anisotropy: aspect sqrt(1 - 0.9 a)."""
    alpha = _sat(roughness) ** 2
    aspect = np.sqrt(1 - 0.9 * _sat(anisotropic))
    return alpha / aspect, alpha * aspect


def metal_f82(base, edge_tint, roughness: float, anisotropy: float = 0.0, rotation: float = 0.0,
              multiscatter: bool = True, weight=1.0) -> list[dict]:  # fmt: skip
    """A conductor with the F82-tint Fresnel: f0 = base colour, the tint at ~82 degrees."""
    return [{"kind": CLOSURE_GLOSSY, "weight": _rgb(weight),
             "alpha": _stretched(roughness, anisotropy), "ior": 1.0, "fresnel": FRESNEL_F82,
             "f0": _rgb(np.clip(base, 0, 1)), "f82": _rgb(np.clip(edge_tint, 0, 1)),
             "multiscatter": multiscatter, "rotation": rotation}]  # fmt: skip


def conductor(n, k, roughness: float, anisotropy: float = 0.0, rotation: float = 0.0,
              multiscatter: bool = True) -> list[dict]:  # fmt: skip
    """A conductor of complex index n + ik (the Metallic BSDF's Physical Conductor)."""
    return [{"kind": CLOSURE_GLOSSY, "weight": (1.0, 1.0, 1.0),
             "alpha": _stretched(roughness, anisotropy), "ior": 1.0,
             "fresnel": FRESNEL_CONDUCTOR, "f0": _rgb(np.maximum(n, 0)),
             "f82": _rgb(np.maximum(k, 0)), "multiscatter": multiscatter,
             "rotation": rotation}]  # fmt: skip


def glass(colour, roughness: float, ior: float, multiscatter: bool = True) -> list[dict]:
    """Glass BSDF: rough dielectric reflection and refraction of index ior, both tinted by the
    colour (the exact dielectric Fresnel: f0 = F0(ior), f90 = 1)."""
    ior = max(ior, 1e-5)
    return [{"kind": CLOSURE_GLASS, "weight": (1.0, 1.0, 1.0), "alpha": (_sat(roughness) ** 2,) * 2,
             "ior": ior, "fresnel": FRESNEL_SCHLICK_IOR, "f0": (f0_from_ior(ior),) * 3,
             "reflection_tint": _rgb(colour), "transmission_tint": _rgb(colour),
             "multiscatter": multiscatter}]  # fmt: skip


def refraction(colour, roughness: float, ior: float) -> list[dict]:
    """Refraction BSDF: refraction alone, no Fresnel, nothing under total internal reflection."""
    return [{"kind": CLOSURE_REFRACTION, "weight": _rgb(colour), "alpha": (roughness**2,) * 2,
             "ior": max(ior, 1e-5), "fresnel": FRESNEL_NONE}]  # fmt: skip


def principled(
    base_color=(0.8, 0.8, 0.8), metallic=0.0, roughness=0.5, ior=1.5, alpha=1.0,
    specular_ior_level=0.5, specular_tint=(1.0, 1.0, 1.0), anisotropic=0.0,
    anisotropic_rotation=0.0, transmission=0.0, coat_weight=0.0, coat_roughness=0.03,
    coat_ior=1.5, coat_tint=(1.0, 1.0, 1.0), emission=(0.0, 0.0, 0.0), multiscatter=True,
) -> tuple[list[dict], np.ndarray]:  # fmt: skip
    """(rows, emission) of a Principled BSDF (sheen, subsurface scattering and thin film are
    the caller's to approximate). The emission is attenuated by a coat as at normal incidence."""
    base = np.maximum(np.asarray(base_color, np.float64), 0)
    clamped = np.minimum(base, 1)
    tint = np.maximum(np.asarray(specular_tint, np.float64), 0)
    roughness, metallic, alpha = _sat(roughness), _sat(metallic), _sat(alpha)
    transmission, ior = _sat(transmission), max(ior, 1e-5)
    rows: list[dict] = []
    weight = 1.0
    if alpha < 1:
        rows += transparent(1 - alpha)
        weight *= alpha
    coat = max(coat_weight, 0.0)
    emission = np.asarray(emission, np.float64) * weight
    coat_row = None
    if coat > WEIGHT_CUTOFF:
        coat_row = len(rows)
        rows += _coat(coat, weight, coat_roughness, coat_ior, coat_tint)
        emission = emission * _coat_through(coat, coat_ior, coat_tint)
    if metallic > WEIGHT_CUTOFF:
        rows += metal_f82(clamped, np.minimum(tint, 1), roughness, anisotropic,
                          anisotropic_rotation, multiscatter, metallic * weight)  # fmt: skip
        weight *= 1 - metallic
    if transmission > WEIGHT_CUTOFF:
        lobe = glass((1, 1, 1), roughness, ior, multiscatter)[0]
        lobe.update(weight=_rgb(transmission * weight), f0=_rgb(f0_from_ior(ior) * tint),
                    transmission_tint=_rgb(np.sqrt(clamped)))  # fmt: skip
        rows.append(lobe)
        weight *= 1 - transmission
    rows += _specular(weight, roughness, ior, specular_ior_level, tint, anisotropic,
                      anisotropic_rotation, multiscatter)  # fmt: skip
    rows += diffuse(base * weight)
    if coat_row is not None:  # the coat covers everything after it
        rows[coat_row]["layer"] = len(rows) - 1 - coat_row
    return rows, emission


def _coat(coat, weight, roughness, ior, tint) -> list[dict]:
    """The coat: GGX with the exact dielectric Fresnel of its own index, always energy-
    compensated in Cycles, attenuating and tinting every closure under it."""
    return [{"kind": CLOSURE_GLOSSY, "weight": _rgb(coat * weight),
             "alpha": (_sat(roughness) ** 2,) * 2, "ior": max(ior, 1.0),
             "fresnel": FRESNEL_DIELECTRIC, "multiscatter": True, "layer_weight": coat,
             "layer_tint": _rgb(np.maximum(tint, 0))}]  # fmt: skip


def _coat_through(coat, ior, tint) -> np.ndarray:
    """What a coat lets through looking straight down: 1 - coat F0, times its tint."""
    f0 = f0_from_ior(max(ior, 1.0))
    return max(0.0, 1 - coat * f0) * (1 + coat * (np.maximum(tint, 0) - 1))


def _specular(weight, roughness, ior, level, tint, anisotropic, rotation,
              multiscatter) -> list[dict]:  # fmt: skip
    """The dielectric specular layer: F0 of ior scaled by 2 x level (Cycles' "IOR adjustment":
    the index then follows from the scaled F0), tinted; none where the index is 1."""
    eta, f0 = ior, f0_from_ior(ior)
    if level != 0.5:
        f0 *= 2 * max(level, 0.0)
        eta = float(ior_from_f0(f0))
        eta = 1 / eta if ior < 1 else eta
    if eta == 1:
        return []
    return [{"kind": CLOSURE_GLOSSY, "weight": _rgb(weight),
             "alpha": _stretched(roughness, anisotropic), "ior": eta,
             "fresnel": FRESNEL_SCHLICK_IOR, "f0": _rgb(f0 * tint), "multiscatter": multiscatter,
             "layer": 1, "rotation": rotation}]  # fmt: skip
