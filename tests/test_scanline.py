"""Mei et al.'s scanline optimisation and their whole aggregation (crosses, then scanlines)."""

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu.checks import as_image
from stereo_edu.ref.classical.cross import cross
from stereo_edu.ref.classical.scanline import (
    LEVEL_FACTORS,
    PI1,
    PI2,
    colour_steps,
    cross_scanline,
    penalty_level,
    scanline,
)
from stereo_edu.ref.classical.sgm import sgm


def _pair(rng, h=11, w=16):
    return (rng.integers(0, 256, (h, w, 3), dtype=np.uint8), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_and_compiled_are_equal_to_the_bit(rng, dtype):
    pytest.importorskip("numba")
    cost = rng.random((7, 11, 16)).astype(dtype)
    left, right = _pair(rng)
    want = scanline(cost, left, right, tau_so=0.3, impl="numpy")
    got = scanline(cost, left, right, tau_so=0.3, impl="compiled")
    assert got.dtype == want.dtype == dtype
    np.testing.assert_array_equal(got, want)


def test_without_edges_it_is_sgm_on_the_four_axis_paths(rng):
    cost = rng.random((6, 9, 13))
    left, right = _pair(rng, 9, 13)
    got = scanline(cost, left, right, pi1=0.1, pi2=0.7, tau_so=1.0 + 1e-9, impl="numpy")  # no step reaches it
    want = sgm(cost, p1=0.1, p2=0.7, paths=4, impl="plain")
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_penalty_level_counts_the_edges_of_both_views():
    left = np.zeros((2, 8), np.uint8)
    left[:, 5:] = 255                                   # the left image steps into x = 5
    right = np.zeros((2, 8), np.uint8)
    right[:, 3:] = 255                                  # the right image steps into x = 3
    level = penalty_level(as_image(left), as_image(right), (0, 1), 4)
    assert level.dtype == np.int8 and level.shape == (4, 2, 8)
    assert np.all(level[:, :, 5].T == [1, 1, 2, 1])     # at d = 2, x - d = 3: both views step
    assert np.all(level[2, :, 3:5] == 0) and np.all(level[0, :, 3] == 1)
    assert colour_steps(as_image(left), (0, 1))[0, 0] == 0    # no predecessor: no step


def test_an_edge_in_one_view_quarters_the_penalties(rng):
    cost = rng.random((5, 8, 10))
    y, x = np.mgrid[:8, :10]
    edges = np.where((x + y) % 2, 255, 0).astype(np.uint8)         # every step along each path is an edge
    flat = np.zeros((8, 10), np.uint8)
    got = scanline(cost, edges, flat, pi1=0.2, pi2=0.8, impl="numpy")
    want = sgm(cost, p1=0.2 * LEVEL_FACTORS[1], p2=0.8 * LEVEL_FACTORS[1], paths=4, impl="plain")
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert LEVEL_FACTORS == (1.0, 0.25, 0.1)


def test_constant_cost_stays_constant(rng):
    left, right = _pair(rng)
    for impl in ("numpy", "auto"):
        out = scanline(np.full((4, 11, 16), 0.375, np.float32), left, right, impl=impl)
        np.testing.assert_allclose(out, 0.375, rtol=0, atol=1e-6)
        out = cross_scanline(np.full((4, 11, 16), 0.375, np.float32), left, right, impl=impl)
        np.testing.assert_allclose(out, 0.375, rtol=0, atol=1e-6)


def test_cross_scanline_is_scanline_of_mei_s_crosses(rng):
    cost = rng.random((5, 11, 16)).astype(np.float32)
    left, right = _pair(rng)
    got = cross_scanline(cost, left, right, arm=4, arm2=8, iterations=2, pi1=0.2, pi2=0.9)
    crosses = cross(cost, left, right, arm=4, two_thresholds=True, arm2=8, iterations=2)
    np.testing.assert_array_equal(got, scanline(crosses, left, right, pi1=0.2, pi2=0.9))
    assert (PI1, PI2) == (0.5, 1.5)


@pytest.mark.parametrize("k", [0, 3, 5])
def test_shift_by_k_gives_k(rng, k):
    right = rng.integers(0, 256, (14, 40, 3), dtype=np.uint8)
    left = np.roll(right, k, axis=1)
    for method in ("scanline", "cross-scanline"):
        disp = se.match(left, right, 8, cost="ad-census", method=method, cost_params=dict(radius=1))
        assert np.all(disp[2:-2, 8:-2] == k), method


def test_bad_inputs_name_the_argument(rng):
    cost = rng.random((3, 6, 7)).astype(np.float32)
    left, right = _pair(rng, 6, 7)
    with pytest.raises(ValueError, match="right"):
        scanline(cost, left, None)
    with pytest.raises(ValueError, match="right"):
        cross_scanline(cost, left)
    with pytest.raises(ValueError, match="pi2"):
        scanline(cost, left, right, pi1=0.5, pi2=0.1)
    with pytest.raises(ValueError, match="pi1"):
        cross_scanline(cost, left, right, pi1=-0.1)
    with pytest.raises(ValueError, match="tau_so"):
        scanline(cost, left, right, tau_so=0.0)
    with pytest.raises(ValueError, match="right"):
        scanline(cost, left, right[:, :5])
    with pytest.raises(ValueError, match="cost"):
        scanline(np.full((3, 6, 7), np.nan), left, right)


def test_the_mei_preset_is_the_papers_values_on_this_books_scale():
    from stereo_edu.pipeline import PRESETS
    from stereo_edu.ref.cost import ad_census_scale, window_offsets

    preset = PRESETS["mei-ad-census"]
    cost = preset["cost_params"]
    assert len(window_offsets(cost["radius"])) == 62                    # their 9 x 7 census window
    assert cost["lambda_census"] * 62 == pytest.approx(30) and cost["lambda_ad"] * 255 == pytest.approx(10)
    scale = ad_census_scale(cost["lambda_census"], cost["lambda_ad"])   # theirs -> ours
    assert preset["params"]["pi1"] == pytest.approx(1.0 * scale)
    assert preset["params"]["pi2"] == pytest.approx(3.0 * scale)
    assert preset["method"] == "cross-scanline" and preset["params"]["mei"] is True
