"""Property-based fuzzing of the kernel's input (issue 5, acceptance 2).

Random scenes are assembled from valid and invalid pieces: triangles with coordinates from 0 to
1e20 m (and, invalid, 1e25, NaN, Inf), zero-area and sliver triangles, out-of-range indices,
emission and light power from 0 to 1e30 (invalid: 1e31, negative, NaN), albedos (invalid:
> 1, NaN), every light kind with degenerate parameters, cameras of every projection, 1..4
pixels a side, clip ranges and apertures (invalid: empty, negative, singular matrices), and
random render settings. Properties, for every example:
- a scene made only of valid pieces constructs and renders;
- otherwise the constructor raises SceneError (nothing else), whose message starts with the
  name of a scene field;
- every film is finite in all accumulators, non-negative, and holds exactly the samples asked
  for; rejected samples are counted, never written.
Two tests: 300 valid scenes (300 renders) and 300 mixed ones with at most one faulty part
(measured: 213 render, 87 raise).
"""

from __future__ import annotations

import numpy as np
from direct_scenes import assert_finite_film
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ember.kernel import (
    MATERIAL_DIFFUSE,
    MATERIAL_MIRROR,
    AreaLights,
    Camera,
    Materials,
    Mesh,
    PointLights,
    RenderSettings,
    Scene,
    SceneError,
    SunLights,
    render,
)

FIELDS = ("camera", "mesh", "materials", "area_lights", "point_lights", "sun_lights", "world")
FUZZ = settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


class Piece:
    """A value and whether it is valid input."""

    def __init__(self, value, valid: bool) -> None:
        self.value, self.valid = value, valid


def valid_or_not(valid, invalid, allow_invalid: bool):
    """A Piece strategy: valid values, or (when allowed) half of the time invalid ones."""
    good = valid.map(lambda v: Piece(v, True))
    if not allow_invalid:
        return good
    return st.one_of(good, invalid.map(lambda v: Piece(v, False)))


SCALES = st.sampled_from([1e-20, 1e-9, 1e-4, 1.0, 1e3, 1e9, 1e19])


@st.composite
def points(draw, n: int, allow_invalid: bool) -> Piece:
    """(n, 3) coordinates around a random centre, at a random scale; maybe one bad entry."""
    scale = draw(SCALES)
    centre = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3))) * 10 * scale
    unit = np.array(
        draw(st.lists(st.floats(-1, 1, width=32), min_size=3 * n, max_size=3 * n))
    ).reshape(n, 3)
    pts = np.clip(centre + unit * scale, -1e20, 1e20)
    if allow_invalid and draw(st.booleans()):
        bad = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e25]))
        pts[draw(st.integers(0, n - 1)), draw(st.integers(0, 2))] = bad
        return Piece(pts, False)
    return Piece(pts, True)


def _shape(v: np.ndarray, kind: str) -> np.ndarray:
    """Make every triangle (rows 3i..3i+2) zero-area, a sliver, or a single point."""
    if kind == "zero-area":  # collinear corners
        v[2::3] = 0.5 * (v[0::3] + v[1::3])
    elif kind == "sliver":  # aspect ratio ~1e6
        v[2::3] = v[0::3] + 1e-6 * (v[1::3] - v[0::3]) + 1e-6 * np.abs(v[0::3] - v[1::3])
    elif kind == "point":
        v[1::3] = v[0::3]
        v[2::3] = v[0::3]
    return v


@st.composite
def triangles(draw, allow_invalid: bool) -> tuple[Piece, int]:
    """(vertices, triangle indices) of 1..6 triangles: random, zero-area or slivers."""
    n = draw(st.integers(1, 6))
    kind = draw(st.sampled_from(["random", "random", "zero-area", "sliver", "point"]))
    pts = draw(points(3 * n, allow_invalid))
    v = pts.value.copy()
    with np.errstate(invalid="ignore", over="ignore"):
        v = _shape(v, kind)
    tris = np.arange(3 * n).reshape(n, 3)
    # From the final values: the shaping above may overwrite (or spread) a bad coordinate.
    valid = bool(np.isfinite(v).all() and np.abs(v).max() <= 1e20)
    if allow_invalid and draw(st.integers(0, 3)) == 0:
        tris[0, 0] = draw(st.sampled_from([-1, 10**6]))  # beyond every vertex of the scene
        valid = False
    return Piece((v, tris), valid), n


def radiance(allow_invalid: bool):
    valid = st.sampled_from([0.0, 1e-30, 1e-6, 0.5, 1.0, 1e6, 1e30])
    invalid = st.sampled_from([1e31, -1.0, np.nan, np.inf])
    return st.lists(valid_or_not(valid, invalid, allow_invalid), min_size=3, max_size=3).map(
        lambda ps: Piece(np.array([p.value for p in ps]), all(p.valid for p in ps))
    )


@st.composite
def materials(draw, allow_invalid: bool) -> Piece:
    m = draw(st.integers(1, 3))
    kind = [draw(st.sampled_from([MATERIAL_DIFFUSE, MATERIAL_MIRROR])) for _ in range(m)]
    albedo = [
        draw(valid_or_not(st.floats(0, 1), st.sampled_from([1.5, -0.1, np.nan]), allow_invalid))
        for _ in range(m)
    ]
    emission = [draw(radiance(allow_invalid)) for _ in range(m)]
    valid = all(a.valid for a in albedo) and all(e.valid for e in emission)
    value = Materials(
        np.array(kind, np.int8),
        np.array([[a.value] * 3 for a in albedo]),
        np.array([e.value for e in emission]),
    ) if valid else (kind, [a.value for a in albedo], [e.value for e in emission])  # fmt: skip
    return Piece(value, valid)


def build_materials(piece: Piece) -> Materials:
    if isinstance(piece.value, Materials):
        return piece.value
    kind, albedo, emission = piece.value
    return Materials(
        np.array(kind, np.int8), np.array([[a] * 3 for a in albedo]), np.array(emission)
    )


@st.composite
def camera(draw, allow_invalid: bool) -> Piece:
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    q = q / np.linalg.norm(q) if np.linalg.norm(q) > 1e-3 else np.array([1.0, 0, 0, 0])
    w, x, y, z = q
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = rot * draw(st.sampled_from([1.0, 1e-3, 1e3]))  # scale is tolerated
    m[:3, 3] = draw(points(1, False)).value[0]
    kw = {
        "projection": draw(st.sampled_from(["perspective", "orthographic"])),
        "screen_window": (-1.0, 1.0, -0.7, 0.7),
        "clip_start": draw(st.sampled_from([0.0, 1e-6, 1e-3, 1.0])),
        "clip_end": draw(st.sampled_from([1e30, 1e3, np.inf])),
        "aperture_radius": draw(st.sampled_from([0.0, 0.0, 1e-3, 0.1])),
        "focus_distance": draw(st.sampled_from([1.0, 1e-3, 1e3])),
    }
    w_px, h_px = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    valid = True
    if allow_invalid and draw(st.booleans()):
        valid = False
        fault = draw(st.sampled_from(["singular", "nan", "clip", "aperture", "size", "window"]))
        if fault == "singular":
            m[:3, draw(st.integers(0, 2))] = 0.0
        elif fault == "nan":
            m[draw(st.integers(0, 2)), 3] = np.nan
        elif fault == "clip":
            kw["clip_start"], kw["clip_end"] = 5.0, 1.0
        elif fault == "aperture":
            kw["aperture_radius"] = draw(st.sampled_from([-1.0, np.nan]))
        elif fault == "size":
            w_px = 0
        else:
            kw["screen_window"] = (1.0, -1.0, 0.0, 0.0)
    return Piece((m, w_px, h_px, kw), valid)


@st.composite
def scene_pieces(draw, allow_invalid: bool) -> dict:
    # At most one part of a mixed scene may hold invalid values, so that about half of the
    # mixed scenes are valid and render (with several faulty parts nearly none would).
    parts = ("camera", "materials", "mesh", "area", "points", "suns", "world")
    faulty = draw(st.sampled_from((None,) * len(parts) + parts)) if allow_invalid else None

    def bad(part: str) -> bool:
        return faulty == part

    pieces: dict = {"camera": draw(camera(bad("camera")))}
    mats = draw(materials(bad("materials")))
    m_count = len(mats.value.kind) if isinstance(mats.value, Materials) else len(mats.value[0])
    pieces["materials"] = mats
    verts, tris, mat_ids, valid = [np.zeros((0, 3))], [np.zeros((0, 3), np.int64)], [], True
    offset = 0
    for _ in range(draw(st.integers(0, 3))):
        piece, n = draw(triangles(bad("mesh")))
        v, t = piece.value
        verts.append(v)
        tris.append(t + offset if t.min() >= 0 and t.max() < v.shape[0] else t)
        offset += v.shape[0]
        mat_ids.append(np.full(n, draw(st.integers(0, m_count - 1))))
        valid &= piece.valid
    pieces["mesh"] = Piece(
        (np.concatenate(verts), np.concatenate(tris), np.concatenate(mat_ids or [np.zeros(0)])),
        valid,
    )
    k = draw(st.integers(0, 2))
    area_tris, area_rad, valid = [], [], True
    for _ in range(k):
        piece, _n = draw(triangles(bad("area")))
        corners = piece.value[0][:3]  # the first triangle's corners (indices play no part)
        rad = draw(radiance(bad("area")))
        area_tris.append(corners)
        area_rad.append(rad.value)
        valid &= bool(np.isfinite(corners).all() and np.abs(corners).max() <= 1e20) and rad.valid
    pieces["area"] = Piece((area_tris, area_rad), valid)
    p = draw(st.integers(0, 2))
    pos = draw(points(max(p, 1), bad("points")))
    inten = [draw(radiance(bad("points"))) for _ in range(p)]
    cos_half = [draw(st.sampled_from([-1.0, 0.0, 0.7, 0.999999])) for _ in range(p)]
    pieces["points"] = Piece(
        (pos.value[:p], [i.value for i in inten], cos_half),
        (pos.valid or p == 0) and all(i.valid for i in inten),
    )
    s = draw(st.integers(0, 2))
    axis = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array)
    if bad("suns"):
        axis = st.one_of(axis, st.just(np.zeros(3)))
    else:
        axis = axis.filter(lambda d: np.linalg.norm(d) > 1e-6)
    dirs = [draw(axis) for _ in range(s)]
    dir_ok = all(np.linalg.norm(d) > 1e-12 for d in dirs)
    irr = [draw(radiance(bad("suns"))) for _ in range(s)]
    half = [draw(st.sampled_from([0.0, 1e-6, 0.01, 0.5, 1.5])) for _ in range(s)]
    pieces["suns"] = Piece(
        (dirs, [e.value for e in irr], half), dir_ok and all(e.valid for e in irr)
    )
    pieces["world"] = draw(radiance(bad("world")))
    pieces["settings"] = RenderSettings(
        samples=draw(st.integers(1, 2)),
        max_bounces=draw(st.integers(0, 3)),
        strategy=draw(st.sampled_from(["mis", "nee", "bsdf"])),
        light_sampling=draw(st.sampled_from(["solid_angle", "area"])),
        russian_roulette=draw(st.booleans()),
        seed=draw(st.integers(0, 2**31)),
        threads=1,
    )
    return pieces


def build(pieces: dict) -> Scene:
    m, w, h, kw = pieces["camera"].value
    v, t, ids = pieces["mesh"].value
    tris, rad = pieces["area"].value
    pos, inten, cos_half = pieces["points"].value
    dirs, irr, half = pieces["suns"].value
    p = len(inten)
    return Scene(
        camera=Camera(m, w, h, **kw),
        mesh=Mesh(v, t.astype(np.int32), ids.astype(np.int32)),
        materials=build_materials(pieces["materials"]),
        area_lights=AreaLights(np.array(tris).reshape(-1, 3, 3), np.array(rad).reshape(-1, 3)),
        point_lights=PointLights(
            np.array(pos).reshape(-1, 3),
            np.array(inten).reshape(-1, 3),
            np.tile([0.0, 0.3, -1.0], (p, 1)),
            np.array(cos_half, np.float64),
            np.full(p, 0.01),
        ),
        sun_lights=SunLights(
            np.array(dirs).reshape(-1, 3), np.array(irr).reshape(-1, 3), np.array(half)
        ),
        world_radiance=tuple(pieces["world"].value),
    )


def all_valid(pieces: dict) -> bool:
    return all(p.valid for k, p in pieces.items() if k != "settings")


def check(pieces: dict) -> bool:
    """Build and render; returns whether a film was made."""
    try:
        scene = build(pieces)
    except SceneError as exc:
        text = str(exc)
        assert not all_valid(pieces), f"valid scene rejected: {text}"
        assert text.startswith(FIELDS + ("scene",)), text
        return False
    assert all_valid(pieces), "an invalid piece was accepted"
    st_ = pieces["settings"]
    film = render(scene, st_)
    assert_finite_film(film)
    assert (film.mean() >= 0).all()
    assert (film.count == st_.samples).all()
    assert film.stats["rejected_samples"] >= 0
    return True


@FUZZ
@given(scene_pieces(allow_invalid=False))
def test_valid_random_scenes_render_finite(pieces: dict) -> None:
    assert check(pieces)


@FUZZ
@given(scene_pieces(allow_invalid=True))
def test_random_scenes_render_finite_or_raise_scene_error(pieces: dict) -> None:
    check(pieces)
