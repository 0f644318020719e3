"""PatchMatch Stereo: the compiled search equals the NumPy reference, shifts and slants are found."""

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu.checks import check_pair
from stereo_edu.ref._compiled import patchmatch as cpm
from stereo_edu.ref.classical import patchmatch as pm


def _texture(rng, H, W, pad=20):
    """A smooth random texture (a sum of sinusoids): linear interpolation reads it almost exactly."""
    y, x = np.mgrid[0:H, -pad:W + pad].astype(np.float64)
    img = np.zeros((H, W + 2 * pad, 3))
    for _ in range(12):
        fx, fy = rng.uniform(0.15, 0.9), rng.uniform(0.05, 0.5)
        phase, amp = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.0, 3)
        img += amp * np.sin(fx * x + fy * y + phase)[..., None]
    img = (img - img.min()) / (img.max() - img.min())
    return img, pad


def _warped_pair(rng, H, W, plane):
    """``right`` the texture, ``left(x, y) = right(x - d(x, y))`` with ``d = a x + b y + c``."""
    tex, pad = _texture(rng, H, W)
    a, b, c = plane
    Y, X = np.mgrid[0:H, 0:W].astype(np.float64)
    disp = a * X + b * Y + c
    right = tex[:, pad:pad + W]
    src = X - disp + pad                                        # column in the padded texture
    x0 = np.floor(src).astype(int)
    t = (src - x0)[..., None]
    rows = np.arange(H)[:, None]
    left = (1 - t) * tex[rows, x0] + t * tex[rows, x0 + 1]
    return left.astype(np.float32), right.astype(np.float32), disp


@pytest.mark.parametrize("case", range(4))
def test_compiled_equals_the_reference(case):
    rng = np.random.default_rng(case)
    H, W = [(7, 13), (9, 16), (8, 11), (9, 15)][case]
    if case % 2:
        left, right, _ = _warped_pair(rng, H, W, (0.05 * case, -0.03, 2.0))
    else:
        right = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        left = np.roll(right, 1 + case // 2, axis=1)
    if case == 2:
        left, right = left[..., 0], right[..., 0]               # grey: one channel
    kw = dict(radius=1 + case, iterations=1 + case % 3, seed=case, plane_fill=case % 2 == 0)
    ref = pm.patchmatch(left, right, 5, impl="numpy", **kw)
    out = pm.patchmatch(left, right, 5, impl="compiled", **kw)
    np.testing.assert_array_equal(np.isnan(ref), np.isnan(out))
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-5, equal_nan=True)


def test_compiled_search_planes_and_costs_equal_the_reference():
    rng = np.random.default_rng(7)
    left, right, _ = _warped_pair(rng, 8, 12, (0.1, 0.05, 2.5))
    views = pm._views(*check_pair(left, right))
    planes, costs = pm._search(views, 6, 2, 10.0, (0.9, 10.0, 2.0), 2, 3)
    planes_c, costs_c = cpm.search(views[0][0], views[0][1], views[1][0], views[1][1], 6, 2, 10.0, 0.9,
                                   10.0, 2.0, 2, 3, pm.REFINE_DRAW)
    np.testing.assert_allclose(planes_c, planes, rtol=0, atol=1e-9)
    np.testing.assert_allclose(costs_c, costs, rtol=1e-9, atol=1e-9)


def test_the_random_numbers_are_the_same_in_both():
    for coords in [(0, 0, 0, 0, 0, 0), (3, 1, 2, 5, 7, 9), (2**40, 1, 4, 3000, 4000, 63)]:
        u = pm.uniform(*coords)
        assert 0 <= u < 1 and u == cpm.uniform(*coords)
    draws = [pm.uniform(0, 0, 0, y, x, 0) for y in range(30) for x in range(30)]
    assert 0.45 < np.mean(draws) < 0.55 and len(set(draws)) == len(draws)


def test_the_weighted_median_equals_the_reference():
    rng = np.random.default_rng(1)
    disp = rng.uniform(0, 8, (9, 12))
    disp[rng.random((9, 12)) < 0.1] = np.nan
    colour = rng.uniform(0, 255, (9, 12, 3))
    holes = rng.random((9, 12)) < 0.3
    holes &= np.isfinite(disp)
    np.testing.assert_array_equal(cpm.weighted_median(disp, colour, holes, 2, 10.0),
                                  pm._weighted_median(disp, colour, holes, 2, 10.0))


def test_a_shift_by_k_gives_k():
    rng = np.random.default_rng(0)
    for k in (2, 5):
        left, right, _ = _warped_pair(rng, 24, 48, (0.0, 0.0, float(k)))
        disp = pm.patchmatch(left, right, 8, radius=4, impl="compiled")
        inner = disp[:, 8:]
        assert np.mean(np.abs(inner - k) < 0.5) > 0.97, k
        assert np.median(np.abs(inner - k)) < 0.05


def test_a_slanted_plane_is_recovered():
    rng = np.random.default_rng(2)
    plane = (0.08, -0.05, 5.0)
    left, right, disp_gt = _warped_pair(rng, 40, 64, plane)
    views = pm._views(*check_pair(left, right))
    planes, _ = cpm.search(views[0][0], views[0][1], views[1][0], views[1][1], 12, 12, 10.0, 0.9, 10.0,
                           2.0, 3, 0, pm.REFINE_DRAW)
    inner = (slice(6, -6), slice(16, -6))
    err = np.abs(pm.plane_disparity(planes)[0] - disp_gt)[inner]
    assert np.mean(err) < 0.1 and np.mean(err < 0.1) > 0.9
    normal = np.stack([-planes[0][..., 0], -planes[0][..., 1], np.ones(disp_gt.shape)], axis=-1)[inner]
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    truth = np.array([-plane[0], -plane[1], 1.0]) / np.linalg.norm([plane[0], plane[1], 1.0])
    angle = np.degrees(np.arccos(np.clip(normal @ truth, -1, 1)))
    assert np.median(angle) < 1.0                              # degrees between the normals
    disp = pm.patchmatch(left, right, 12, radius=12, impl="compiled")
    assert np.mean(np.abs(disp - disp_gt)[inner]) < 0.1


def test_fronto_parallel_planes_stay_flat_and_equal_the_reference():
    rng = np.random.default_rng(5)
    left, right, _ = _warped_pair(rng, 8, 12, (0.1, 0.05, 2.5))
    views = pm._views(*check_pair(left, right))
    planes, costs = pm._search(views, 6, 2, 10.0, (0.9, 10.0, 2.0), 2, 3, slant=0.0)
    planes_c, costs_c = cpm.search(views[0][0], views[0][1], views[1][0], views[1][1], 6, 2, 10.0, 0.9,
                                   10.0, 2.0, 2, 3, pm.REFINE_DRAW, 0.0)
    assert np.all(planes[..., :2] == 0) and np.all(planes_c[..., :2] == 0)       # a = b = 0 everywhere
    # Flat planes tie where every match falls outside the other view (the right view's last 6 columns
    # at max_disp 6), and a tie goes either way with the sums' rounding: compared where they do not.
    for view, cols in ((0, slice(None)), (1, slice(0, -6))):
        np.testing.assert_allclose(planes_c[view][:, cols], planes[view][:, cols], rtol=0, atol=1e-9)
        np.testing.assert_allclose(costs_c[view][:, cols], costs[view][:, cols], rtol=1e-9, atol=1e-9)
    kw = dict(radius=2, iterations=2, slanted=False)
    np.testing.assert_allclose(pm.patchmatch(left, right, 6, impl="compiled", **kw),
                               pm.patchmatch(left, right, 6, impl="numpy", **kw), rtol=0, atol=1e-5)


def test_a_slant_costs_fronto_parallel_windows_what_planes_recover():
    rng = np.random.default_rng(2)
    left, right, disp_gt = _warped_pair(rng, 40, 64, (0.15, 0.0, 3.0))     # 0.15 px more per column
    inner = (slice(6, -6), slice(16, -6))
    err = {s: np.abs(pm.patchmatch(left, right, 16, radius=8, slanted=s) - disp_gt)[inner].mean()
           for s in (True, False)}
    assert err[True] < 0.1 < err[False]


def test_fill_takes_the_lower_of_the_two_neighbours_planes():
    planes = np.zeros((2, 6, 3))
    planes[:, 0] = (0.0, 0.0, 3.0)               # left neighbour: d = 3
    planes[:, 5] = (0.5, 0.0, 0.0)               # right neighbour: d = x / 2, 2.5 at x = 5
    disp = np.full((2, 6), np.nan)
    disp[:, 0], disp[:, 5] = 3.0, 2.5
    disp[1, 0] = np.nan                          # row 1: the right neighbour alone
    out = pm.fill_planes(disp, planes, 10)
    np.testing.assert_allclose(out[0], [3, 0.5, 1, 1.5, 2, 2.5])
    np.testing.assert_allclose(out[1], [0, 0.5, 1, 1.5, 2, 2.5])


def test_lr_check_without_fill_leaves_the_occluded_strip_empty():
    rng = np.random.default_rng(3)
    left, right, _ = _warped_pair(rng, 16, 40, (0.0, 0.0, 4.0))
    disp = pm.patchmatch(left, right, 8, radius=3, plane_fill=False, impl="compiled")
    assert np.isnan(disp[:, :3]).all()           # their matches x - 4 fall outside the right view
    assert np.isfinite(disp[:, 10:]).mean() > 0.95


def test_registered_as_a_method():
    assert "patchmatch" in se.methods()
    rng = np.random.default_rng(0)
    left, right, _ = _warped_pair(rng, 20, 40, (0.0, 0.0, 3.0))
    disp = se.match(left, right, 6, method="patchmatch", radius=3)
    assert disp.dtype == np.float32 and disp.shape == (20, 40)
    assert np.median(np.abs(disp[:, 6:] - 3)) < 0.05
    with pytest.raises(ValueError, match="runs its own left-right check"):
        se.match(left, right, 6, method="patchmatch", lr_check=True)
    holes = se.match(left, right, 6, method="patchmatch", radius=3, plane_fill=False)
    assert np.isnan(holes[:, :2]).mean() > 0.9 and np.isfinite(holes[:, 6:]).mean() > 0.9


_PAIR = np.zeros((6, 10, 3), np.uint8)


@pytest.mark.parametrize("kw, match", [
    (dict(max_disp=0), r"max_disp must be in 1..10 \(the image width\), got 0"),
    (dict(max_disp=2.5), "max_disp must be a positive integer, got"),
    (dict(radius=-1), "radius must be a window radius in pixels, an integer in 0..1024, got -1"),
    (dict(alpha=1.5), r"alpha must be a number >= 0 and <= 1 \(the gradient term's weight\), got 1.5"),
    (dict(gamma=0), r"gamma must be a number > 0 \(on the 0..255 scale of the colours\), got 0"),
    (dict(tau_col=-1.0), "tau_col must be a number > 0 .*got -1.0"),
    (dict(tau_grad="2"), "tau_grad must be a number > 0 .*got '2'"),
    (dict(iterations=-1), "iterations must be an integer in 0..1000, got -1"),
    (dict(seed=-3), r"seed must be an integer in 0..2\*\*63 - 1, got -3"),
    (dict(lr_tolerance=-1), r"lr_tolerance must be a number >= 0 \(pixels\), got -1"),
    (dict(plane_fill="yes"), "plane_fill must be True or False, got 'yes'"),
    (dict(slanted=1), "slanted must be True or False, got 1"),
    (dict(impl="fast"), "impl must be one of 'auto', 'compiled', 'numpy', got 'fast'"),
])
def test_bad_inputs_are_named(kw, match):
    kw = {"max_disp": 4, **kw}
    with pytest.raises(ValueError, match=match):
        pm.patchmatch(_PAIR, _PAIR, **kw)


def test_a_pair_of_two_shapes_is_refused():
    with pytest.raises(ValueError, match=r"left and right must have the same shape"):
        pm.patchmatch(_PAIR, _PAIR[:, :8], 4)
