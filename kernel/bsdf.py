"""The BSDF layer: every material kind behind one vectorised interface.

    sample(si, sel, u)   -> BSDFSample(wi, weight = f cos / pdf, pdf, is_delta, label)
    eval_pdf(si, sel, wi) -> (f cos, pdf)  (f: the BSDF, cos: |wi . ns|; Mitsuba's convention;
                                           pdf: the solid-angle pdf of `sample` producing wi)

over the lanes `sel` (a slice or an index array) of a SurfaceInteraction. NEE evaluates
eval_pdf at the light's direction, BSDF sampling calls sample; both go through here, and the
pdf MIS weighs with is the one `sample` draws from. Materials made of closures (closures.py:
GGX, glass, mixes, Principled) are set up once per bounce into a Shading, which by_kind hands
out for their lanes. Directions are (3, N) float32 unit vectors,
leaving the surface; values are float64. Sources: PBRT 4th ed. sections 9.2 (Lambertian) and 9.3
(specular reflection); a shading normal on ng's side, light below the geometric surface is
blocked (no leaks through it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import closures
from .closures import LABEL_DIFFUSE, LABEL_GLOSSY
from .sampling import INV_PI, square_to_cosine_hemisphere
from .scene import MATERIAL_CLOSURES, MATERIAL_DIFFUSE, MATERIAL_MIRROR
from .vec import ALL, dot, select, to_world


@dataclass
class BSDFSample:
    wi: np.ndarray  # (3, N) float32 sampled direction
    weight: np.ndarray  # (3, N) float64 f cos / pdf (0 where the sample failed)
    pdf: np.ndarray  # (N,) float32 solid-angle pdf (0 for delta lobes)
    is_delta: np.ndarray | bool  # (N,) the lane sampled a delta lobe (or one value for all)
    label: np.ndarray | int  # (N,) closures.LABEL_* kind of scatter, for the bounce counters


class Lambertian:
    """f = albedo / pi, sampled by the cosine-weighted hemisphere about ns."""

    is_delta = False

    def sample(self, si, sel, u: np.ndarray) -> BSDFSample:
        ns = select(si.ns, sel)
        wi = to_world(square_to_cosine_hemisphere(u), ns)
        cos = dot(wi, ns)
        # f cos / pdf = albedo exactly; a direction under the geometric surface is blocked.
        above = (cos if si.ns is si.ng else dot(wi, select(si.ng, sel))) > 0
        return BSDFSample(wi, select(si.albedo, sel) * above, cos * INV_PI, False, LABEL_DIFFUSE)

    def eval_pdf(self, si, sel, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cos = dot(wi, select(si.ns, sel))
        pdf = np.maximum(cos, 0) * INV_PI
        above = (cos if si.ns is si.ng else dot(wi, select(si.ng, sel))) > 0
        f = select(si.albedo, sel) * (pdf * above)
        return f, pdf


class Mirror:
    """Ideal specular reflection, wi = 2 (wo . ns) ns - wo (PBRT 4e eq. 9.1), reflectance
    albedo: a delta lobe (eval and pdf are 0 for any given direction)."""

    is_delta = True

    def sample(self, si, sel, u: np.ndarray) -> BSDFSample:
        ns, wo = select(si.ns, sel), select(si.wo, sel)
        wi = 2 * dot(wo, ns) * ns - wo
        above = dot(wi, select(si.ng, sel)) > 0
        zero = np.zeros(wi.shape[1], wi.dtype)
        return BSDFSample(wi, select(si.albedo, sel) * above, zero, True, LABEL_GLOSSY)

    def eval_pdf(self, si, sel, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(wi.shape), np.zeros(wi.shape[1], wi.dtype)


class ClosureMix:
    """The closures of a bounce's MATERIAL_CLOSURES lanes (a closures.Shading set up once for
    light and BSDF sampling alike)."""

    is_delta = False

    def __init__(self, shading: closures.Shading) -> None:
        self.shading = shading

    def sample(self, si, sel, u: np.ndarray) -> BSDFSample:
        s = closures.sample(self.shading, u)
        return BSDFSample(s.wi, s.weight, s.pdf, s.is_delta, s.label)

    def eval_pdf(self, si, sel, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, pdf, _ = closures.eval_pdf(self.shading, wi)
        return f, pdf.astype(np.float32)


BSDFS = {MATERIAL_DIFFUSE: Lambertian(), MATERIAL_MIRROR: Mirror()}


def by_kind(kinds_present, si, shading: closures.Shading | None = None):
    """(bsdf, sel) for each material kind among the hits: all lanes at once when the scene has
    one kind (no partition, no gather), else the lanes of each kind; MATERIAL_CLOSURES lanes
    are those the bounce's `shading` covers."""
    if len(kinds_present) == 1 and kinds_present[0] != MATERIAL_CLOSURES:
        yield BSDFS[kinds_present[0]], ALL
        return
    for k in kinds_present:
        if k == MATERIAL_CLOSURES:
            if shading is not None and shading.size:
                yield ClosureMix(shading), shading.sel
            continue
        sel = np.flatnonzero(si.kind == k)
        if sel.size:
            yield BSDFS[k], sel
