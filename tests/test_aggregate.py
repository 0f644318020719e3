import numpy as np
import pytest
import torch

from stereo_edu.nn import aggregate as nn_agg
from stereo_edu.ref import aggregate as agg
from stereo_edu.ref.cost import ad

TIGHT = dict(rtol=1e-7, atol=1e-9)      # float64 references against torch
LOOSE = dict(rtol=1e-4, atol=1e-5)      # float32


def _window(y, x, r, H, W):
    return slice(max(y - r, 0), min(y + r + 1, H)), slice(max(x - r, 0), min(x + r + 1, W))


def _box_loops(cost, r):
    """The mean over each cut window, pixel by pixel."""
    D, H, W = cost.shape
    out = np.empty(cost.shape)
    for y in range(H):
        for x in range(W):
            ys, xs = _window(y, x, r, H, W)
            out[:, y, x] = cost[:, ys, xs].mean(axis=(1, 2))
    return out


def _guided_loops(p, guide, r, eps):
    """He et al.'s formulas for one slice p (H, W), pixel by pixel: a solve per window."""
    H, W, C = guide.shape
    a, b = np.empty((H, W, C)), np.empty((H, W))
    for y in range(H):
        for x in range(W):
            ys, xs = _window(y, x, r, H, W)
            I_k, p_k = guide[ys, xs].reshape(-1, C).astype(np.float64), p[ys, xs].reshape(-1)
            mu, p_bar = I_k.mean(axis=0), p_k.mean()
            sigma = (I_k - mu).T @ (I_k - mu) / len(p_k)                # biased covariance
            a[y, x] = np.linalg.solve(sigma + eps * np.eye(C), (I_k * p_k[:, None]).mean(axis=0) - mu * p_bar)
            b[y, x] = p_bar - a[y, x] @ mu
    q = np.empty((H, W))
    for y in range(H):
        for x in range(W):
            ys, xs = _window(y, x, r, H, W)
            q[y, x] = a[ys, xs].reshape(-1, C).mean(axis=0) @ guide[y, x] + b[ys, xs].mean()
    return q


def _guide(rng, H, W, C):
    return rng.random((H, W, C)).astype(np.float32)


def _to_torch(x, dtype):
    return torch.from_numpy(np.ascontiguousarray(x)).to(dtype)


def _batch(image):
    """(H, W, C) ndarray -> (1, C, H, W) tensor."""
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))[None]


# ---- box


def test_window_count_counts_in_image_pixels():
    count = agg.window_count((5, 7), 2)
    assert count[2, 3] == 25 and count[0, 0] == 9 and count[0, 3] == 15
    ones = np.ones((5, 7))
    np.testing.assert_array_equal(count, [[ones[_window(y, x, 2, 5, 7)].sum() for x in range(7)]
                                          for y in range(5)])


@pytest.mark.parametrize("radius", [1, 2, 4, 6])
@pytest.mark.parametrize("impl", agg.BOX_IMPLS)
def test_box_impls_match_a_loop_over_windows(rng, impl, radius):
    cost = rng.random((5, 7, 9))                                    # (D, H, W), float64
    want = _box_loops(cost, radius)
    np.testing.assert_allclose(agg.box(cost, radius=radius, impl=impl), want, rtol=1e-12)
    sums = agg.box_sum(cost, radius, impl=impl)
    np.testing.assert_allclose(sums, want * agg.window_count((7, 9), radius), rtol=1e-12)
    out32 = agg.box(cost.astype(np.float32), radius=radius, impl=impl)
    assert out32.dtype == np.float32 and out32.shape == cost.shape
    np.testing.assert_allclose(out32, want, rtol=1e-6, atol=1e-7)


def test_box_sum_takes_a_single_image(rng):
    image = rng.random((6, 8))
    for impl in agg.BOX_IMPLS:
        np.testing.assert_allclose(agg.box_sum(image, 1, impl=impl), agg.box_sum(image[None], 1)[0])


@pytest.mark.parametrize("impl", agg.BOX_IMPLS)
def test_box_keeps_a_constant_constant(impl):
    cost = np.full((4, 7, 9), 0.3, np.float32)
    out = agg.box(cost, radius=3, impl=impl)
    np.testing.assert_allclose(out, 0.3, rtol=1e-6)
    np.testing.assert_allclose(nn_agg.box(torch.from_numpy(cost)[None], radius=3), 0.3, rtol=1e-6)


# ---- guided


@pytest.mark.parametrize("C", [3, 1])
@pytest.mark.parametrize("impl", agg.GUIDED_IMPLS)
def test_guided_matches_per_pixel_formulas(rng, impl, C):
    H, W, r, eps = 6, 7, 2, 1e-3
    cost, guide = rng.random((3, H, W)), _guide(rng, H, W, C)
    out = agg.guided(cost, guide, radius=r, eps=eps, impl=impl)
    assert out.dtype == np.float64
    for d in range(3):
        np.testing.assert_allclose(out[d], _guided_loops(cost[d], guide, r, eps), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("C", [3, 1])
def test_guided_fast_float32_equals_plain(rng, C):
    cost, guide = rng.random((5, 9, 8)).astype(np.float32), _guide(rng, 9, 8, C)
    fast = agg.guided(cost, guide, radius=2, eps=1e-4)
    assert fast.dtype == np.float32
    np.testing.assert_allclose(fast, agg.guided(cost, guide, radius=2, eps=1e-4, impl="plain"), **LOOSE)


@pytest.mark.parametrize("C", [3, 1])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("impl", agg.GUIDED_IMPLS)
def test_guided_keeps_a_constant_constant(rng, impl, dtype, C):
    guide = _guide(rng, 7, 9, C)
    guide[:, :4] = 0.5                                              # a flat patch: Sigma ~ 0, inv ~ 1 / eps
    cost = np.full((4, 7, 9), 0.7, dtype)
    out = agg.guided(cost, guide, radius=3, impl=impl)
    np.testing.assert_allclose(out, 0.7, rtol=1e-5 if dtype == np.float32 else 1e-10)
    out = nn_agg.guided(torch.from_numpy(cost)[None], _batch(guide), radius=3)
    np.testing.assert_allclose(out[0].numpy(), 0.7, rtol=1e-5 if dtype == np.float32 else 1e-10)


def test_guided_takes_uint8_and_grey_guides(rng):
    cost = rng.random((3, 7, 9)).astype(np.float32)
    left = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    np.testing.assert_allclose(agg.guided(cost, left, radius=2), agg.guided(cost, left / 255.0, radius=2),
                               rtol=1e-6, atol=1e-7)
    grey = left[..., 0]
    np.testing.assert_array_equal(agg.guided(cost, grey, radius=2),
                                  agg.guided(cost, grey[..., None], radius=2))


def test_torch_guided_follows_the_cost_dtype(rng):
    cost, guide = torch.rand(1, 3, 6, 7, dtype=torch.float32), torch.rand(1, 3, 6, 7, dtype=torch.float64)
    assert nn_agg.guided(cost, guide, radius=2).dtype == torch.float32
    assert nn_agg.guided(cost.double(), guide.float(), radius=2).dtype == torch.float64


def test_guided_with_huge_eps_is_a_box_of_a_box(rng):
    cost, guide = rng.random((4, 7, 9)), _guide(rng, 7, 9, 3)
    # a -> 0 and b -> p_bar, so q -> mean(p_bar): two boxes, not one
    want = agg.box(agg.box(cost, radius=2), radius=2)
    for impl in agg.GUIDED_IMPLS:
        np.testing.assert_allclose(agg.guided(cost, guide, radius=2, eps=1e8, impl=impl), want, atol=1e-8)


def test_guided_keeps_a_cost_edge_that_the_box_blurs():
    guide = np.zeros((7, 9), np.float32)
    guide[:, 5:] = 1.0
    cost = np.broadcast_to(guide, (2, 7, 9)).copy()
    assert np.abs(agg.guided(cost, guide, radius=2) - cost).max() < 1e-3
    assert np.abs(agg.box(cost, radius=2) - cost).max() > 0.3


# ---- shifted pair


def _shifted_pair(rng, k, H=9, W=24):
    right = rng.random((H, W, 3)).astype(np.float32)
    return np.roll(right, k, axis=1), right                         # left[x] = right[x - k]


@pytest.mark.parametrize("k", [0, 2, 3])
def test_shifted_pair_gives_k_after_each_method(rng, k):
    left, right = _shifted_pair(rng, k)
    cost = ad(left, right, 6)
    r = 2
    for impl in agg.BOX_IMPLS:                                      # a box reaches r, the guided filter 2r
        np.testing.assert_array_equal(agg.box(cost, radius=r, impl=impl).argmin(axis=0)[:, k + r:], k)
    for impl in agg.GUIDED_IMPLS:
        out = agg.guided(cost, left, radius=r, impl=impl)
        np.testing.assert_array_equal(out.argmin(axis=0)[:, k + 2 * r:], k)
    out = nn_agg.guided(torch.from_numpy(cost)[None], _batch(left), radius=r)
    np.testing.assert_array_equal(out[0].argmin(dim=0)[:, k + 2 * r:].numpy(), k)


# ---- torch twins


@pytest.mark.parametrize("radius", [1, 3])
def test_torch_box_equals_reference(rng, radius):
    cost = rng.random((2, 5, 7, 9))                                 # (B, D, H, W)
    for dtype, tol in ((torch.float64, TIGHT), (torch.float32, LOOSE)):
        out = nn_agg.box(_to_torch(cost, dtype), radius=radius)
        assert out.dtype == dtype and out.shape == cost.shape
        for b in range(2):
            ref = agg.box(cost[b].astype(np.float64 if dtype == torch.float64 else np.float32), radius=radius)
            np.testing.assert_allclose(out[b].numpy(), ref, **tol)


@pytest.mark.parametrize("C", [3, 1])
@pytest.mark.parametrize("radius", [1, 2])
def test_torch_guided_equals_reference(rng, radius, C):
    cost, guide = rng.random((2, 4, 7, 9)), np.stack([_guide(rng, 7, 9, C) for _ in range(2)])
    for dtype, np_dtype, tol in ((torch.float64, np.float64, TIGHT), (torch.float32, np.float32, LOOSE)):
        out = nn_agg.guided(_to_torch(cost, dtype), _to_torch(guide.transpose(0, 3, 1, 2), dtype),
                            radius=radius, eps=1e-3)
        assert out.dtype == dtype and out.shape == cost.shape
        for b in range(2):
            ref = agg.guided(cost[b].astype(np_dtype), guide[b], radius=radius, eps=1e-3)
            np.testing.assert_allclose(out[b].numpy(), ref, **tol)


def test_torch_box_gradcheck(rng):
    cost = _to_torch(rng.random((1, 2, 5, 6)), torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(lambda c: nn_agg.box(c, radius=1), (cost,))


@pytest.mark.parametrize("C", [3, 1])
def test_torch_guided_gradcheck(rng, C):
    cost = _to_torch(rng.random((1, 2, 5, 5)), torch.float64).requires_grad_()
    guide = _to_torch(rng.random((1, C, 5, 5)), torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(lambda c, g: nn_agg.guided(c, g, radius=1, eps=1e-2), (cost, guide))


# ---- errors


SIZE = r"smaller than the image \(H, W\) = \(5, 7\)"


@pytest.mark.parametrize("radius", [0, -1, 5, 2.0, True])
def test_bad_radius(rng, radius):
    cost, guide = rng.random((3, 5, 7)), _guide(rng, 5, 7, 3)
    match = rf"radius must be a positive integer {SIZE}, got {radius!r}"
    for call in (lambda: agg.box(cost, radius=radius), lambda: agg.box_sum(cost, radius),
                 lambda: agg.guided(cost, guide, radius=radius),
                 lambda: nn_agg.box(torch.from_numpy(cost)[None], radius=radius),
                 lambda: nn_agg.guided(torch.from_numpy(cost)[None], _batch(guide), radius=radius)):
        with pytest.raises(ValueError, match=match):
            call()


@pytest.mark.parametrize("eps", [0, -1e-4, float("inf"), "1e-4"])
def test_bad_eps(rng, eps):
    cost, guide = rng.random((3, 5, 7)), _guide(rng, 5, 7, 3)
    match = r"eps must be a positive finite number \(a variance, e.g. 1e-4\), got"
    with pytest.raises(ValueError, match=match):
        agg.guided(cost, guide, radius=1, eps=eps)
    with pytest.raises(ValueError, match=match):
        nn_agg.guided(torch.from_numpy(cost)[None], _batch(guide), radius=1, eps=eps)


@pytest.mark.parametrize("call, match", [
    (lambda c: agg.box(c, impl="fft"), r"impl must be one of 'integral', 'running', 'opencv', got 'fft'"),
    (lambda c: agg.box_sum(c, 1, impl="fft"), r"impl must be one of 'integral', 'running', 'opencv'"),
    (lambda c: agg.guided(c, np.zeros((5, 7)), radius=1, impl="opencv"),
     r"impl must be one of 'auto', 'compiled', 'fast', 'plain', got 'opencv'"),
    (lambda c: agg.guided(c, np.zeros((5, 8, 3)), radius=1),
     r"left has size \(5, 8\) but cost has \(H, W\) = \(5, 7\)"),
    (lambda c: agg.guided(c, np.zeros((5, 7, 2)), radius=1), r"left must have shape \(H, W\) or \(H, W, 3\)"),
    (lambda c: agg.box(c[0], radius=1), r"cost must be a \(D, H, W\) array"),
    (lambda c: agg.box_sum(c[0, 0], 1),
     r"x must be an \(H, W\) or \(D, H, W\) array, got ndarray of shape \(7,\)"),
    (lambda c: agg.box(np.full_like(c, np.nan), radius=1), "cost holds NaN"),
    (lambda c: nn_agg.box(torch.from_numpy(c), radius=1), r"cost must be a float tensor \(B, D, H, W\), got "
     r"shape \(3, 5, 7\)"),
    (lambda c: nn_agg.box(c[None], radius=1), "cost must be a torch tensor"),
    (lambda c: nn_agg.guided(torch.from_numpy(c)[None], torch.zeros(1, 3, 5, 8), radius=1),
     r"guide must be a float tensor \(B, C, H, W\) = \(1, C, 5, 7\) with C = 1 or 3 to match cost, "
     r"got shape \(1, 3, 5, 8\)"),
    (lambda c: nn_agg.guided(torch.from_numpy(c)[None], torch.zeros(1, 2, 5, 7), radius=1),
     r"with C = 1 or 3 to match cost, got shape \(1, 2, 5, 7\)"),
    (lambda c: nn_agg.guided(torch.from_numpy(c)[None], torch.zeros(2, 3, 5, 7), radius=1),
     r"got shape \(2, 3, 5, 7\)"),
    (lambda c: nn_agg.guided(torch.from_numpy(c)[None], np.zeros((1, 3, 5, 7)), radius=1),
     "guide must be a torch tensor"),
])
def test_bad_inputs(rng, call, match):
    with pytest.raises(ValueError, match=match):
        call(rng.random((3, 5, 7)))
