"""The shading stage's bookkeeping: bounce limits per type, transparent passes, shadow rays
through transparent surfaces and holdouts (Cycles' kernel/integrator/path_state.h,
shade_surface.h, intersect_shadow.h).

- Every scatter advances the path's counters by its label: bounce and its own type (diffuse,
  glossy, transmission), or only the transparent counter for a straight pass. A vertex past
  any bounce limit only collects emission, but may still pass through a transparent surface
  (Cycles' PATH_RAY_TERMINATE_AFTER_TRANSPARENT keeps the transparent closure alone); once the
  transparent limit is reached the next surface ends the path (TERMINATE_ON_NEXT_SURFACE).
- A straight pass keeps the previous vertex's MIS state (its point, pdf and delta flag), as
  Cycles does: the pass is no scattering event, lights found beyond it are weighed against
  light sampling from that vertex, whose shadow rays pass the same surfaces. The distance of a
  light from that vertex is then the path travelled through the passes plus the last segment.
- Shadow rays pass transparent surfaces, attenuated by their transparency, up to the transparent
  bounces the path has left; any other surface blocks them (glass included, as in Cycles).
- A holdout on a camera path (no scatter yet but straight passes) makes that part of the pixel
  transparent: its weight times the throughput leaves the pixel's alpha.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from . import closures
from .closures import LABEL_DIFFUSE, LABEL_GLOSSY, LABEL_TRANSMIT, LABEL_TRANSPARENT
from .geometry import spawn
from .scene import MATERIAL_CLOSURES
from .state import (
    BOUNCE,
    COUNT_BITS,
    COUNT_MASK,
    DIFFUSE,
    GLOSSY,
    TERMINATE,
    THROUGH,
    TRANSMISSION,
    TRANSPARENT,
    count_of,
)
from .vec import dot, gather, normalize

# What each label adds to the packed counters.
INCREMENT = np.zeros(4, np.int64)
INCREMENT[LABEL_DIFFUSE] = 1 << (COUNT_BITS * BOUNCE) | 1 << (COUNT_BITS * DIFFUSE)
INCREMENT[LABEL_GLOSSY] = 1 << (COUNT_BITS * BOUNCE) | 1 << (COUNT_BITS * GLOSSY)
INCREMENT[LABEL_TRANSMIT] = 1 << (COUNT_BITS * BOUNCE) | 1 << (COUNT_BITS * TRANSMISSION)
INCREMENT[LABEL_TRANSPARENT] = 1 << (COUNT_BITS * TRANSPARENT)
FLAGS = THROUGH | TERMINATE


def within_limits(st, counts: np.ndarray) -> np.ndarray:
    """(N,) bool: vertices with these counters get light sampling and a BSDF sample (Cycles:
    a counter past its limit + 1 stops the path after the next surface's emission)."""
    ok = count_of(counts, BOUNCE) <= st.max_bounces
    ok &= count_of(counts, DIFFUSE) <= st.diffuse_bounces
    ok &= count_of(counts, GLOSSY) <= st.glossy_bounces
    ok &= count_of(counts, TRANSMISSION) <= st.transmission_bounces
    return ok & ((counts & TERMINATE) == 0)


def limits_for(st, kinds_present, has_closures: bool):
    """The scene's within_limits: where every scatter is diffuse (or every one a mirror), the
    type counter equals the bounce counter and one comparison does."""
    from .scene import MATERIAL_DIFFUSE, MATERIAL_MIRROR

    if not has_closures and list(kinds_present) in ([MATERIAL_DIFFUSE], [MATERIAL_MIRROR]):
        typed = st.diffuse_bounces if kinds_present[0] == MATERIAL_DIFFUSE else st.glossy_bounces
        limit = min(st.max_bounces, typed)
        return lambda counts: (counts & COUNT_MASK) <= limit
    return lambda counts: within_limits(st, counts)


def next_counts(st, counts: np.ndarray, label) -> np.ndarray:
    """(N,) the counters after scattering with `label` (an int or (N,) labels): THROUGH set
    for straight passes, TERMINATE once they reach transparent_max_bounces."""
    out = (counts & ~FLAGS) + INCREMENT[label]
    passes = np.asarray(label) == LABEL_TRANSPARENT
    if not np.any(passes):
        return out
    ended = count_of(out, TRANSPARENT) >= st.transparent_max_bounces
    return out | np.where(passes, THROUGH, 0) | np.where(passes & ended, TERMINATE, 0)


def is_camera_path(counts: np.ndarray) -> np.ndarray:
    """(N,) bool: no scatter since the camera but straight passes (Cycles' PATH_RAY_CAMERA)."""
    return count_of(counts, BOUNCE) == 0


def travelled(paths) -> np.ndarray:
    """(N,) float32 distance from the previous scattering vertex to each ray's origin for rays
    continuing straight passes (0 for the others): a light's distance from that vertex is this
    plus its distance along the ray."""
    through = (paths.counts & THROUGH) != 0
    if not through.any():
        return np.zeros(paths.size, np.float32)
    d = paths.o - paths.prev_p
    return np.where(through, np.sqrt(dot(d, d)), 0).astype(np.float32)


def shading_of(ps, si, lanes: np.ndarray | None = None) -> closures.Shading | None:
    """The closure Shading of si's MATERIAL_CLOSURES lanes (or of `lanes` among them)."""
    if ps.closures is None or si.size == 0:
        return None
    sel = np.flatnonzero(si.kind == MATERIAL_CLOSURES) if lanes is None else lanes
    if sel.size == 0:
        return None
    return closures.setup(ps.closures, si, sel, ps.normals is not None, ps.textures)


def add_holdouts(ps, si, out) -> None:
    """Holdout weight times throughput leaves the alpha of camera paths that meet holdouts
    (Cycles' integrate_surface_holdout); the holdout itself adds no light."""
    if not ps.has_holdout or si.size == 0:
        return
    lanes = np.flatnonzero(ps.holdout_material[si.mat] & is_camera_path(si.counts))
    if lanes.size == 0:
        return
    sh = shading_of(ps, si, lanes)
    transparent = (sh.holdout * gather(si.beta, lanes)).mean(axis=0)
    out.alpha[si.item[lanes]] -= transparent
    out.holdout[si.item[lanes]] += transparent


def shadow_transmittance(ps, origin, direction, tmax, counts, usable) -> np.ndarray:
    """(3, N) float64 what reaches each light sample through transparent surfaces (0 where an
    opaque surface blocks it), tracing closest hits up to the transparent bounces left."""
    n = origin.shape[1]
    through = np.where(usable, 1.0, 0.0)[None] * np.ones((3, 1))
    alive = np.flatnonzero(usable)
    budget = ps.settings.transparent_max_bounces - count_of(counts, TRANSPARENT)
    o, remaining = origin.copy(), np.array(tmax, np.float32)
    while alive.size:
        prim, t, _, _ = ps.accel.intersect(o[:, alive], direction[:, alive], remaining[alive])
        hit = prim >= 0
        alive, prim, t = alive[hit], prim[hit], t[hit]
        if alive.size == 0:
            break
        transparency = _transparency(ps, prim, direction[:, alive], budget[alive] > 0)
        through[:, alive] *= transparency
        keep = transparency.max(axis=0) > 0
        alive, prim, t = alive[keep], prim[keep], t[keep]
        tri = gather(ps.tri_table, prim)
        p = o[:, alive] + direction[:, alive] * t
        moved = spawn(p, tri[9:12], tri[12], direction[:, alive])
        step = np.sqrt(dot(moved - o[:, alive], moved - o[:, alive]))
        o[:, alive] = moved
        remaining[alive] = np.maximum(remaining[alive] - step, 0)
        budget[alive] -= 1
    return np.where(np.isfinite(through), through, 0) if n else through


def _transparency(ps, prim, d, allowed) -> np.ndarray:
    """(3, K) transparency of the surfaces shadow rays along d hit (0: opaque, or no
    transparent bounce left)."""
    k = prim.shape[0]
    out = np.zeros((3, k))
    mat = gather(ps.material, prim)
    lanes = np.flatnonzero(ps.transparent_material[mat] & allowed)
    if lanes.size == 0:
        return out
    tri = gather(ps.tri_table, prim[lanes])
    wo = -d[:, lanes]
    ng = tri[9:12]
    front = dot(ng, wo) > 0
    ng = np.where(front, ng, -ng)
    hit = SimpleNamespace(mat=mat[lanes], ng=ng, ns=ng, wo=wo, front=front, tangent=None)
    sh = closures.setup(ps.closures, hit, np.arange(lanes.size), False)
    out[:, lanes] = sh.transparent
    return out


def pass_through(si, sh: closures.Shading | None, lanes: np.ndarray):
    """(wi, weight) of vertices past their bounce limits that may still pass straight through
    their transparency (Cycles keeps only the transparent closure there): weight T, no pdf."""
    wi = -gather(si.wo, lanes)
    weight = np.zeros((3, lanes.size))
    if sh is not None:
        pos = np.searchsorted(sh.sel, lanes)
        ok = (pos < sh.size) & (sh.sel[np.minimum(pos, sh.size - 1)] == lanes)
        weight[:, ok] = gather(sh.transparent, pos[ok])
    return normalize(wi)[0], weight
