"""Texture storage and the cell integrals importance sampling is built from (kernel/textures.py).

`cell_weights` is checked against its definition, not against a second copy of its algorithm:
the integral over each cell of the image as `lookup` reconstructs it, by the midpoint rule on a
grid fine enough that the rule's error (O(1 / m^2) on the smooth pieces) is below the
tolerance."""

from __future__ import annotations

import numpy as np
import pytest

from ember.kernel.textures import (
    EXTENSIONS,
    HALF_ABOVE_TEXELS,
    INTERPOLATIONS,
    cell_weights,
    clean_texels,
    compact,
    linear_to_srgb,
    lookup,
    srgb_to_linear,
)

SUBSAMPLES = 24  # midpoint-rule points per texel and axis


def integral_by_lookup(image, interpolation, extension, factor, weights, decode=None):
    """(H / factor, W / factor) integrals of the weighted channel sum of lookup(), in texel
    areas, by the midpoint rule."""
    h, w, _ = image.shape
    m = SUBSAMPLES
    u = (np.arange(w * m) + 0.5) / (w * m)
    v = (np.arange(h * m) + 0.5) / (h * m)
    uu, vv = np.meshgrid(u, v)
    values = lookup(image, uu.ravel(), vv.ravel(), interpolation, extension)
    if decode is not None:
        values = decode(values)
    weighted = (np.asarray(weights)[:, None] * values.astype(np.float64)).sum(0)
    per_point = weighted.reshape(h * m, w * m) / (m * m)
    return per_point.reshape(h // factor, factor * m, w // factor, factor * m).sum(axis=(1, 3))


@pytest.mark.parametrize("interpolation", INTERPOLATIONS)
@pytest.mark.parametrize("extension", EXTENSIONS)
@pytest.mark.parametrize("factor", [1, 2, 3])
def test_cell_weights_are_the_integrals_of_the_lookup(interpolation, extension, factor):
    rng = np.random.default_rng(7)
    image = rng.exponential(1.0, (6, 12, 3)).astype(np.float32)
    image[2, 5] = 500.0  # a sun beside dim texels: every neighbour's weight must stay right
    weights = np.array([0.2, 0.7, 0.1])
    got = cell_weights(image, interpolation, extension, factor, weights)
    want = integral_by_lookup(image, interpolation, extension, factor, weights)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-4)
    assert (got > 0).all()  # positive wherever the lookup can be


def test_cell_weights_decode_before_weighting():
    rng = np.random.default_rng(8)
    encoded = rng.uniform(0, 1, (4, 8, 3)).astype(np.float32)
    got = cell_weights(encoded, "closest", "repeat", 2, None, srgb_to_linear)
    want = integral_by_lookup(encoded, "closest", "repeat", 2, np.ones(3), srgb_to_linear)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_cell_weights_of_a_large_strip_wise_image_match_one_pass():
    """Strips and bands (STRIP_ROWS) meet without seams: an image taller and wider than one
    strip gives the same cells as the lookup integral's total and its rows."""
    rng = np.random.default_rng(9)
    image = rng.exponential(1.0, (600, 1200, 3)).astype(np.float16)
    cells = cell_weights(image, "linear", "repeat", 2)
    # Repeat-extended filtering conserves the total: the integral is the texel sum.
    np.testing.assert_allclose(cells.sum(), image.astype(np.float64).sum(), rtol=1e-5)
    small = cell_weights(image[:300], "closest", "extend", 3)
    want = image[:300].astype(np.float64).sum(2).reshape(100, 3, 400, 3).sum(axis=(1, 3))
    np.testing.assert_allclose(small, want, rtol=1e-5)


def test_clean_texels_zeroes_what_is_not_light_and_compacts():
    pixels = np.array(
        [[[1.0, np.nan, -2.0, 0.5], [np.inf, -np.inf, 3.0, 1.0]]], np.float32
    )  # fmt: skip
    out = clean_texels(pixels)
    assert out.dtype == np.float32 and out.shape == (1, 2, 3)
    np.testing.assert_array_equal(out, [[[1.0, 0.0, 0.0], [0.0, 0.0, 3.0]]])


def test_clean_texels_stores_large_images_as_half_unless_they_overflow():
    side = int(np.sqrt(HALF_ABOVE_TEXELS)) + 1
    rng = np.random.default_rng(10)
    pixels = rng.uniform(0, 100, (side, side, 4)).astype(np.float32)
    half = clean_texels(pixels)
    assert half.dtype == np.float16
    np.testing.assert_allclose(half, pixels[..., :3], rtol=2**-11, atol=2**-24)  # subnormals
    pixels[-1, -1, 0] = 1e6  # beyond float16: the whole image stays float32
    full = clean_texels(pixels)
    assert full.dtype == np.float32
    np.testing.assert_array_equal(full, pixels[..., :3])


def test_clean_texels_encodes_after_cleaning():
    pixels = np.array([[[0.5, -1.0, np.nan]]], np.float32)
    out = clean_texels(pixels, encode=lambda x: x * 2)
    np.testing.assert_array_equal(out, [[[1.0, 0.0, 0.0]]])


def test_compact_keeps_small_images_float32():
    image = np.ones((4, 4, 3), np.float64)
    assert compact(image).dtype == np.float32


def test_half_precision_transfer_functions_are_the_float32_ones():
    every = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16)
    finite = every[np.isfinite(every) & (every >= 0)]
    for fn in (srgb_to_linear, linear_to_srgb):
        np.testing.assert_array_equal(fn(finite), fn(finite.astype(np.float32)))
