import numpy as np
import pytest
import torch

from stereo_edu.nn.network import volume as nn_volume
from stereo_edu.ref.network.volume import feature_volume


def _loops(left, right, max_disp, wrap):
    """The definition, one element at a time."""
    C, H, W = left.shape
    out = np.zeros((2 * C, max_disp, H, W))
    for d in range(max_disp):
        for y in range(H):
            for x in range(W):
                if x - d >= 0 or wrap:
                    out[:C, d, y, x] = left[:, y, x]
                    out[C:, d, y, x] = right[:, y, (x - d) % W]
    return out


def _pair(rng, C=3, H=5, W=9, dtype=np.float64):
    return rng.standard_normal((C, H, W)).astype(dtype), rng.standard_normal((C, H, W)).astype(dtype)


@pytest.mark.parametrize("wrap", [False, True])
@pytest.mark.parametrize("max_disp", [1, 4, 9])
def test_ref_matches_the_loop_formula(rng, max_disp, wrap):
    left, right = _pair(rng)
    out = feature_volume(left, right, max_disp, wrap=wrap)
    assert out.shape == (6, max_disp, 5, 9) and out.dtype == np.float64
    np.testing.assert_array_equal(out, _loops(left, right, max_disp, wrap))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ref_keeps_the_dtype(rng, dtype):
    assert feature_volume(*_pair(rng, dtype=dtype), 3).dtype == dtype


def test_zero_region_is_zero_in_both_halves_and_only_there(rng):
    left, right = _pair(rng, C=2, H=4, W=7)
    out = feature_volume(left, right, 5)
    for d in range(5):
        np.testing.assert_array_equal(out[:, d, :, :d], 0)           # x - d < 0: no match, both halves
        assert np.all(out[:, d, :, d:] != 0)                         # random normal features: never 0


@pytest.mark.parametrize("k", [0, 2, 3])
def test_a_shifted_pair_gives_equal_halves_at_slice_k(rng, k):
    C, H, W = 3, 5, 11
    right = rng.standard_normal((C, H, W))
    left = np.roll(right, k, axis=-1)                                # left[x] = right[x - k]
    out = feature_volume(left, right, 5)
    np.testing.assert_array_equal(out[:C, k, :, k:], out[C:, k, :, k:])
    for d in set(range(5)) - {k}:                                    # the other slices pair other pixels
        assert not np.allclose(out[:C, d, :, max(d, k):], out[C:, d, :, max(d, k):])


def test_identical_views_pair_left_x_with_left_x_minus_d(rng):
    left = rng.standard_normal((2, 4, 8))
    out = feature_volume(left, left, 4)
    for d in range(4):
        np.testing.assert_array_equal(out[2:, d, :, d:], left[:, :, : 8 - d])
        np.testing.assert_array_equal(out[:2, d, :, d:], left[:, :, d:])


def test_wrap_and_zero_padding_differ_exactly_where_x_minus_d_is_negative(rng):
    left, right = _pair(rng, C=2, H=4, W=7)
    zero, wrap = feature_volume(left, right, 6), feature_volume(left, right, 6, wrap=True)
    x, d = np.arange(7), np.arange(6)[:, None]
    outside = np.broadcast_to((x < d)[None, :, None, :], zero.shape)     # (2C, D, H, W)
    np.testing.assert_array_equal(zero[~outside], wrap[~outside])
    assert np.all(zero[outside] == 0) and np.all(wrap[outside] != 0)
    np.testing.assert_array_equal(wrap[2:, 3, :, :3], right[:, :, 4:])   # x < d: right[W - d + x]


def test_wrap_is_the_papers_formula_on_mirrored_features(rng):
    left, right = _pair(rng, C=2, H=3, W=6)
    mirrored = feature_volume(left[..., ::-1], right[..., ::-1], 4, wrap=True)[..., ::-1]
    C, H, W = left.shape
    for d in range(4):                                               # Eq. (1): B(h, w) + S(h, (w + d) mod W)
        np.testing.assert_array_equal(mirrored[:C, d], left)
        np.testing.assert_array_equal(mirrored[C:, d], right[:, :, (np.arange(W) + d) % W])


# ---- torch twin


@pytest.mark.parametrize("wrap", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_torch_equals_reference(rng, dtype, wrap):
    left, right = rng.standard_normal((2, 2, 3, 5, 7))                # (B=2, C=3, H=5, W=7) each
    out = nn_volume.feature_volume(torch.from_numpy(left).to(dtype), torch.from_numpy(right).to(dtype), 6,
                                   wrap=wrap)
    assert out.shape == (2, 6, 6, 5, 7) and out.dtype == dtype
    np_dtype = np.float32 if dtype == torch.float32 else np.float64
    for b in range(2):                                               # a copy, so equal to the bit
        want = feature_volume(left[b].astype(np_dtype), right[b].astype(np_dtype), 6, wrap=wrap)
        np.testing.assert_array_equal(out[b].numpy(), want)


@pytest.mark.parametrize("wrap", [False, True])
def test_torch_gradcheck(rng, wrap):
    left, right = (torch.tensor(rng.standard_normal((1, 2, 3, 5)), requires_grad=True) for _ in range(2))
    assert torch.autograd.gradcheck(lambda a, b: nn_volume.feature_volume(a, b, 3, wrap=wrap), (left, right))


def test_torch_gradient_of_the_zero_region_is_zero():
    left, right = torch.ones(1, 1, 2, 4, requires_grad=True), torch.ones(1, 1, 2, 4, requires_grad=True)
    nn_volume.feature_volume(left, right, 3).sum().backward()
    torch.testing.assert_close(left.grad[0, 0, 0], torch.tensor([1.0, 2.0, 3.0, 3.0]))   # used by d <= x
    torch.testing.assert_close(right.grad[0, 0, 0], torch.tensor([3.0, 3.0, 2.0, 1.0]))  # by d <= W-1-x


# ---- errors


@pytest.mark.parametrize("max_disp, got", [(0, "got 0"), (10, "got 10"), (2.0, "got float 2.0"),
                                           (True, "got bool True")])
def test_bad_max_disp(rng, max_disp, got):
    left, right = _pair(rng)
    batched = (torch.from_numpy(left)[None], torch.from_numpy(right)[None])
    for fn, args in ((feature_volume, (left, right)), (nn_volume.feature_volume, batched)):
        with pytest.raises(ValueError, match=f"max_disp must be (in 1..9|a positive integer).*{got}"):
            fn(*args, max_disp)


def test_bad_wrap(rng):
    left, right = _pair(rng)
    with pytest.raises(ValueError, match="wrap must be True or False, got 'yes'"):
        feature_volume(left, right, 2, wrap="yes")
    with pytest.raises(ValueError, match="wrap must be True or False, got 1"):
        nn_volume.feature_volume(torch.from_numpy(left)[None], torch.from_numpy(right)[None], 2, wrap=1)


@pytest.mark.parametrize("args, match", [
    ((np.zeros((3, 5, 9)), np.zeros((3, 5, 8))),
     r"feat_left and feat_right must have the same shape, got feat_left \(3, 5, 9\) and "
     r"feat_right \(3, 5, 8\)"),
    ((np.zeros((1, 3, 5, 9)), np.zeros((1, 3, 5, 9))),
     r"feat_left must be a \(C, H, W\) array, got an array of shape \(1, 3, 5, 9\)"),
    ((np.zeros((3, 5, 9)), [[0.0]]), r"feat_right must be a \(C, H, W\) array, got list"),
    ((np.zeros((3, 5, 9), int), np.zeros((3, 5, 9))), "feat_left must be a float array, got dtype int64"),
])
def test_ref_bad_features(args, match):
    with pytest.raises(ValueError, match=match):
        feature_volume(*args, 2)


@pytest.mark.parametrize("args, match", [
    ((torch.zeros(1, 3, 5, 9), torch.zeros(2, 3, 5, 9)),
     r"same shape, got feat_left \(1, 3, 5, 9\) and feat_right \(2, 3, 5, 9\)"),
    ((torch.zeros(3, 5, 9), torch.zeros(3, 5, 9)),
     r"feat_left must be a float tensor \(B, C, H, W\), got shape \(3, 5, 9\)"),
    ((torch.zeros(1, 3, 5, 9), torch.zeros(1, 3, 5, 9, dtype=torch.int64)),
     r"feat_right must be a float tensor \(B, C, H, W\), got shape \(1, 3, 5, 9\) and dtype torch.int64"),
    ((torch.zeros(1, 3, 5, 9), np.zeros((1, 3, 5, 9))), "feat_right must be a torch tensor"),
    ((torch.zeros(1, 3, 5, 9), torch.zeros(1, 3, 5, 9, dtype=torch.float64)),
     "feat_left and feat_right must share dtype and device, got torch.float32 on cpu and torch.float64"),
])
def test_torch_bad_features(args, match):
    with pytest.raises(ValueError, match=match):
        nn_volume.feature_volume(*args, 2)


@pytest.mark.parametrize("wrap", [False, True])
def test_torch_without_autograd_is_the_same_volume_channels_last(rng, wrap):
    left, right = (torch.from_numpy(a) for a in rng.standard_normal((2, 2, 3, 5, 7)))
    want = nn_volume.feature_volume(left, right, 6, wrap=wrap)                # autograd on: the plain layout
    with torch.no_grad():
        got = nn_volume.feature_volume(left, right, 6, wrap=wrap)
    assert got.is_contiguous(memory_format=torch.channels_last_3d) and want.is_contiguous()
    assert torch.equal(got, want)


def test_torch_volume_slices_are_the_volumes_slices_zero_outside(rng):
    left, right = (torch.from_numpy(a) for a in rng.standard_normal((2, 2, 3, 5, 7)))
    volume = nn_volume.feature_volume(left, right, 6)
    with torch.no_grad():
        got = nn_volume.volume_slices(left, right, 6, -2, 9)           # (B, 2C, 11, H, W)
    assert got.shape == (2, 6, 11, 5, 7) and got.is_contiguous(memory_format=torch.channels_last_3d)
    assert torch.equal(got[:, :, 2:8], volume)
    assert not got[:, :, :2].any() and not got[:, :, 8:].any()
    assert torch.equal(nn_volume.volume_slices(left, right, 6, 3, 4), volume[:, :, 3:4])
