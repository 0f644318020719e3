import itertools

import numpy as np
import pytest
import torch

from stereo_edu.nn import cost as nn_cost
from stereo_edu.ref import cost as ref_cost

COSTS = {"ad": ref_cost.ad, "tad_grad": ref_cost.tad_grad, "census": ref_cost.census, "zncc": ref_cost.zncc}


def _shifted_pair(rng, k, H=7, W=15, C=3):
    right = rng.integers(0, 256, (H, W, C), dtype=np.uint8)
    left = np.roll(right, k, axis=1)                   # left[x] = right[x - k]
    return left, right


def _random_pair(rng, H=5, W=7, C=3):
    return rng.random((H, W, C), dtype=np.float32), rng.random((H, W, C), dtype=np.float32)


# ---- direct formulas, one pixel at a time -------------------------------------------------------

def _tad_grad_loop(left, right, D, alpha, tau_color, tau_grad):
    H, W, _ = left.shape

    def gradient(image):
        grey = image.astype(np.float64).mean(axis=2)
        out = np.empty((H, W))
        for x in range(W):
            lo, hi = max(x - 1, 0), min(x + 1, W - 1)              # central inside, one-sided at the ends
            out[:, x] = (grey[:, hi] - grey[:, lo]) / (hi - lo)
        return out

    grad_left, grad_right = gradient(left), gradient(right)
    bound = (1 - alpha) * tau_color + alpha * tau_grad
    cost = np.ones((D, H, W))
    for d, y, x in itertools.product(range(D), range(H), range(W)):
        if x >= d:
            colour = np.abs(left[y, x].astype(np.float64) - right[y, x - d]).mean()
            grad = abs(grad_left[y, x] - grad_right[y, x - d])
            cost[d, y, x] = ((1 - alpha) * min(colour, tau_color) + alpha * min(grad, tau_grad)) / bound
    return cost


def _census_bits_loop(grey, r):
    H, W = grey.shape
    ry, rx = (r, r) if isinstance(r, int) else r
    bits = np.zeros((H, W, (2 * ry + 1) * (2 * rx + 1) - 1), bool)
    for y, x in itertools.product(range(H), range(W)):
        offsets = [(dy, dx) for dy in range(-ry, ry + 1) for dx in range(-rx, rx + 1) if (dy, dx) != (0, 0)]
        for k, (dy, dx) in enumerate(offsets):
            if 0 <= y + dy < H and 0 <= x + dx < W:
                bits[y, x, k] = grey[y + dy, x + dx] < grey[y, x]
    return bits


def _census_loop(left, right, D, r):
    # the grey image as the reference computes it, so that the comparisons are the same
    bits_left = _census_bits_loop(left.mean(axis=2, dtype=np.float32), r)
    bits_right = _census_bits_loop(right.mean(axis=2, dtype=np.float32), r)
    H, W, n_bits = bits_left.shape
    cost = np.ones((D, H, W))
    for d, y, x in itertools.product(range(D), range(H), range(W)):
        if x >= d:
            cost[d, y, x] = (bits_left[y, x] != bits_right[y, x - d]).sum() / n_bits
    return cost


def _zncc_loop(left, right, D, r, eps=ref_cost.ZNCC_EPS):
    grey_left, grey_right = left.astype(np.float64).mean(axis=2), right.astype(np.float64).mean(axis=2)
    H, W = grey_left.shape
    cost = np.ones((D, H, W))
    for d, y, x in itertools.product(range(D), range(H), range(W)):
        if x < d:
            continue
        pairs = [(grey_left[y + dy, x + dx], grey_right[y + dy, x - d + dx])
                 for dy in range(-r, r + 1) for dx in range(-r, r + 1)
                 if 0 <= y + dy < H and 0 <= x + dx < W and 0 <= x - d + dx]   # both pixels in the image
        a, b = np.array(pairs).T
        var_a, var_b = a.var(), b.var()
        cov = ((a - a.mean()) * (b - b.mean())).mean()
        rho = 0.0 if min(var_a, var_b) <= eps else cov / np.sqrt(var_a * var_b)
        cost[d, y, x] = (1 - rho) / 2
    return cost


@pytest.mark.parametrize("options", [{}, {"alpha": 0.3, "tau_color": 0.4, "tau_grad": 0.1},
                                     {"alpha": 0.0, "tau_color": 0.5}, {"alpha": 1.0, "tau_grad": 0.3}])
def test_tad_grad_matches_its_definition(rng, options):
    left, right = _random_pair(rng)
    full = {"alpha": 0.89, "tau_color": 7 / 255, "tau_grad": 2 / 255, **options}
    want = _tad_grad_loop(left, right, 5, full["alpha"], full["tau_color"], full["tau_grad"])
    np.testing.assert_allclose(ref_cost.tad_grad(left, right, 5, **options), want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("radius, shape", [(1, (5, 7)), (2, (7, 9)), (4, (9, 9)),      # r = 4: two words
                                           ((1, 2), (5, 7)), ((3, 4), (8, 11))])     # Mei et al.'s 9 x 7
def test_census_matches_its_definition(rng, radius, shape):
    left, right = _random_pair(rng, *shape)
    want = _census_loop(left, right, 6, radius)
    np.testing.assert_allclose(ref_cost.census(left, right, 6, radius=radius), want, rtol=1e-7)


@pytest.mark.parametrize("radius, n_words, n_bits", [(1, 1, 8), (3, 1, 48), (4, 2, 80), ((3, 4), 1, 62),
                                                     ((4, 1), 1, 26)])
def test_census_transform_packs_the_bits(rng, radius, n_words, n_bits):
    image = rng.integers(0, 256, (9, 9, 3), dtype=np.uint8)
    words = ref_cost.census_transform(image, radius=radius)
    assert words.shape == (9, 9, n_words) and words.dtype == np.uint64
    assert len(ref_cost.window_offsets(radius)) == n_bits
    bits = np.unpackbits(words.view(np.uint8), axis=-1, bitorder="little")[..., :n_bits]
    grey = (image.astype(np.float32) / np.float32(255)).mean(axis=2, dtype=np.float32)
    np.testing.assert_array_equal(bits, _census_bits_loop(grey, radius))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape, D, radius", [((9, 23, 3), 7, 1), ((9, 23, 3), 7, 3), ((9, 23, 3), 7, 4),
                                              ((9, 23, 3), 7, (3, 4)), ((5, 6, 1), 6, (1, 3)),
                                              ((5, 6, 1), 6, 3), ((1, 4, 3), 1, None), ((3, 1, 3), 1, None)])
def test_compiled_census_and_ad_equal_numpy_to_the_bit(rng, dtype, shape, D, radius):
    """Radius 1, 3, 4: 8, 48 and 80 bits (one and two words); None: no census window fits, AD only."""
    left, right = rng.random(shape).astype(dtype), rng.random(shape).astype(dtype)

    def each(impl):
        out = [ref_cost.ad_volume(left, right, D, impl)]
        if radius:
            out += [ref_cost.census_volume(left, right, D, radius, impl),
                    ref_cost.census_transform(left, radius=radius, impl=impl),
                    ref_cost.ad_census(left, right, D, radius=radius, impl=impl),
                    ref_cost.ad_census(left, right, D, radius=radius, lambda_census=0.05, lambda_ad=2.0,
                                       impl=impl)]
        return out

    for got, want in zip(each("compiled"), each("numpy"), strict=True):
        assert got.dtype == want.dtype and got.dtype in (dtype, np.float32, np.uint64)
        np.testing.assert_array_equal(got, want)


def test_compiled_ad_census_equals_numpy_on_motorcycle():
    import stereo_edu as se

    s = se.load_sample("motorcycle")
    left, right = s.left[::2, ::2], s.right[::2, ::2]
    np.testing.assert_array_equal(ref_cost.ad_census(left, right, 32, impl="compiled"),
                                  ref_cost.ad_census(left, right, 32, impl="numpy"))


def test_ad_census_holds_invalid_only_where_x_minus_d_is_outside():
    """A census string that differs in every bit is a valid cost, not the invalid region's 1.0."""
    left, right = np.full((3, 3), 1.0), np.zeros((3, 3))
    left[1, 1] = right[1, 1] = 0.5                      # same grey (AD 0), neighbours on opposite sides
    rho_census = 1 - np.exp(-1 / 0.3)                   # all 8 bits differ: the census cost is 1
    want = rho_census / (rho_census + 1 - np.exp(-1 / 0.1))
    for impl in ("compiled", "numpy"):
        cost = ref_cost.ad_census(left, right, 2, radius=1, impl=impl)
        assert cost[0, 1, 1] == pytest.approx(want, rel=1e-6) and want < 0.5
        assert (cost[1, :, 0] == ref_cost.INVALID).all()


def test_popcount_table_agrees_with_numpy(rng):
    words = rng.integers(0, 2**63, (5, 7, 2), dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    np.testing.assert_array_equal(ref_cost.popcount_table(words), np.bitwise_count(words))


@pytest.mark.parametrize("radius, shape, D", [(1, (5, 7), 7), (2, (7, 9), 6), (3, (7, 8), 4)])
def test_zncc_matches_its_definition(rng, radius, shape, D):
    left, right = _random_pair(rng, *shape)
    want = _zncc_loop(left, right, D, radius)
    np.testing.assert_allclose(ref_cost.zncc(left, right, D, radius=radius), want, atol=1e-5)


def test_zncc_of_flat_windows_is_one_half(rng):
    left = np.full((5, 7), 0.4, np.float32)
    right = rng.random((5, 7), dtype=np.float32)
    cost = ref_cost.zncc(left, right, 4, radius=1)
    for d in range(4):
        np.testing.assert_array_equal(cost[d, :, d:], 0.5)


# ---- properties shared by every cost ------------------------------------------------------------

@pytest.mark.parametrize("name", COSTS)
@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_range_and_invalid_region(rng, name, dtype):
    left, right = _random_pair(rng, 7, 9)
    if dtype == np.uint8:
        left, right = (left * 255).astype(np.uint8), (right * 255).astype(np.uint8)
    cost = COSTS[name](left, right, 6)
    assert cost.shape == (6, 7, 9) and cost.dtype == np.float32
    assert cost.min() >= 0 and cost.max() <= 1
    for d in range(6):
        np.testing.assert_array_equal(cost[d, :, :d], 1.0)
    assert (cost[:, :, 5:] < 1).any()


@pytest.mark.parametrize("name", COSTS)
@pytest.mark.parametrize("k", [0, 1, 3, 5])
def test_shift_by_k_gives_k(rng, name, k):
    left, right = _shifted_pair(rng, k)
    disp = COSTS[name](left, right, 6).argmin(axis=0)
    # away from the wrapped columns and from the right border, where the default 7x7 windows differ
    np.testing.assert_array_equal(disp[:, k + 3: -3], k)


@pytest.mark.parametrize("name, options", [("census", {"radius": 1}), ("zncc", {"radius": 1}),
                                           ("tad_grad", {})])
def test_grey_and_colour_agree(rng, name, options):
    left, right = _random_pair(rng, 5, 7, 1)
    grey = COSTS[name](left, right, 4, **options)
    colour = COSTS[name](np.dstack([left] * 3), np.dstack([right] * 3), 4, **options)
    np.testing.assert_allclose(colour, grey, atol=1e-5)     # the mean of three equal values rounds


def test_census_and_zncc_ignore_gain_and_offset_but_ad_does_not(rng):
    # a grey pair on the 8-bit grid: the affine change keeps the order of every two pixels in float32
    left, right = _shifted_pair(rng, 2, C=1)
    left, right = left.astype(np.float32) / 255, right.astype(np.float32) / 255
    changed = np.float32(0.8) * right + np.float32(0.1)
    np.testing.assert_array_equal(ref_cost.census(left, changed, 6), ref_cost.census(left, right, 6))
    np.testing.assert_allclose(ref_cost.zncc(left, changed, 6), ref_cost.zncc(left, right, 6), atol=1e-5)
    assert np.abs(ref_cost.ad(left, changed, 6) - ref_cost.ad(left, right, 6)).max() > 0.05


# ---- torch twins --------------------------------------------------------------------------------

def _batch(rng, dtype, C, B=2, H=9, W=11):
    if dtype == torch.float64:
        # on the 1/256 grid the float32 reference rounds only its final scaling, so 1e-7 holds
        return [rng.integers(0, 257, (B, H, W, C)) / 256 for _ in range(2)]
    return [rng.random((B, H, W, C), dtype=np.float32) for _ in range(2)]


def _to_torch(images, dtype):
    return torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))).to(dtype)   # (B, C, H, W)


@pytest.mark.parametrize("name, options", [("ad", {}), ("census", {}), ("census", {"radius": 1}),
                                           ("census", {"radius": 8})])              # 288 bits: int32 counts
@pytest.mark.parametrize("C", [1, 3])
@pytest.mark.parametrize("dtype, tol", [(torch.float64, {"rtol": 1e-7, "atol": 1e-9}),
                                        (torch.float32, {"rtol": 1e-4, "atol": 1e-5})])
def test_torch_twins_equal_numpy(rng, name, options, C, dtype, tol):
    left, right = _batch(rng, dtype, C)
    got = getattr(nn_cost, name)(_to_torch(left, dtype), _to_torch(right, dtype), 5, **options)
    assert got.shape == (2, 5, 9, 11) and got.dtype == dtype
    want = np.stack([COSTS[name](left[b], right[b], 5, **options) for b in range(2)])
    np.testing.assert_allclose(got.numpy(), want, **tol)


def test_torch_ad_gradcheck(rng):
    left, right = (torch.tensor(rng.random((1, 3, 3, 5)), requires_grad=True) for _ in range(2))
    assert torch.autograd.gradcheck(lambda a, b: nn_cost.ad(a, b, 3), (left, right))


@pytest.mark.parametrize("C", [1, 3])
def test_torch_ad_census_equals_numpy(rng, C):
    """float64: the twin of the pair-dtype reference, tight; float32: of the library's cost, loose."""
    left, right = _batch(rng, torch.float64, C)
    got = nn_cost.ad_census(_to_torch(left, torch.float64), _to_torch(right, torch.float64), 5, radius=2)
    want = np.stack([ref_cost.ad_census_volume(left[b], right[b], 5, 2) for b in range(2)])
    assert got.dtype == torch.float64 and want.dtype == np.float64
    np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=1e-12)
    left, right = _batch(rng, torch.float32, C)
    got = nn_cost.ad_census(_to_torch(left, torch.float32), _to_torch(right, torch.float32), 5,
                            lambda_census=0.5, lambda_ad=0.05)
    want = np.stack([ref_cost.ad_census(left[b], right[b], 5, lambda_census=0.5, lambda_ad=0.05)
                     for b in range(2)])
    np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=1e-6)
    assert float(got[:, 4, :, :4].min()) == 1.0 and float(got[:, :, :, 4:].max()) < 1.0   # 1.0 only at x < d


def test_torch_ad_census_gradient_is_the_ad_terms(rng):
    left, right = (torch.tensor(rng.random((1, 3, 4, 6)), requires_grad=True) for _ in range(2))
    assert torch.autograd.gradcheck(lambda a, b: nn_cost.ad_census(a, b, 3, radius=1), (left, right))
    assert torch.autograd.grad(nn_cost.ad_census(left, right, 3, radius=1).sum(), left)[0].abs().sum() > 0


@pytest.mark.parametrize("name, value", [("lambda_census", 0), ("lambda_ad", -0.1),
                                         ("lambda_ad", float("nan")), ("lambda_census", True)])
def test_torch_ad_census_refuses_bad_scales(name, value):
    left = right = torch.zeros(1, 3, 5, 7)
    with pytest.raises(ValueError, match=f"{name} must be a number > 0, got {value!r}"):
        nn_cost.ad_census(left, right, 4, **{name: value})


def test_torch_census_carries_no_gradient(rng):
    left, right = (torch.tensor(rng.random((1, 1, 5, 7)), requires_grad=True) for _ in range(2))
    cost = nn_cost.census(left, right, 3, radius=1)
    assert not cost.requires_grad and cost.dtype == torch.float64


@pytest.mark.parametrize("C", [1, 3])
def test_torch_census_and_ad_census_without_gradient_are_the_compiled_references(rng, C):
    """float32 images that no gradient is asked of take the compiled references; the torch code they
    stand in for (images that ask for one) agrees: census to the bit, AD-Census to float32 rounding."""
    left, right = (_to_torch(im, torch.float32) for im in _batch(rng, torch.float32, C, H=12, W=20))
    for name, options, atol in (("census", {"radius": 2}, 0), ("ad_census", {"radius": 2}, 1e-6)):
        fn = getattr(nn_cost, name)
        fast = fn(left, right, 6, **options)
        slow = fn(left.clone().requires_grad_(), right, 6, **options)
        assert fast.dtype == torch.float32 and not fast.requires_grad
        want = np.stack([getattr(ref_cost, name)(lt, rt, 6, **options) for lt, rt in
                         zip(*(t.permute(0, 2, 3, 1).numpy() for t in (left, right)), strict=True)])
        np.testing.assert_array_equal(fast.numpy(), want)
        np.testing.assert_allclose(slow.detach().numpy(), want, rtol=0, atol=atol)


# ---- errors -------------------------------------------------------------------------------------

RADIUS_5x7 = r"radius must be a positive integer smaller than the image \(H, W\) = \(5, 7\), got "
RADIUS_PAIR = r"radius must be a positive integer or \(ry, rx\) below the image \(H, W\) = \(5, 7\), got "


@pytest.mark.parametrize("call, match", [
    (lambda a, b: ref_cost.tad_grad(a, b, 4, alpha=1.5), r"alpha must be a number >= 0 and <= 1, got 1\.5"),
    (lambda a, b: ref_cost.tad_grad(a, b, 4, alpha="0.5"), r"alpha must be .* got '0\.5'"),
    (lambda a, b: ref_cost.tad_grad(a, b, 4, tau_color=0), "tau_color must be a number > 0, got 0"),
    (lambda a, b: ref_cost.tad_grad(a, b, 4, tau_grad=-1.0), "tau_grad must be a number > 0, got -1.0"),
    (lambda a, b: ref_cost.tad_grad(a, b, 4, tau_grad=np.inf), "tau_grad must be a number > 0, got inf"),
    (lambda a, b: ref_cost.tad_grad(a, b, 8), r"max_disp must be in 1\.\.7"),
    (lambda a, b: ref_cost.census(a, b, 4, radius=0), RADIUS_5x7 + "0"),
    (lambda a, b: ref_cost.census(a, b, 4, radius=5), RADIUS_5x7 + "5"),
    (lambda a, b: ref_cost.census(a, b, 4, radius=1.0), RADIUS_5x7 + r"1\.0"),
    (lambda a, b: ref_cost.census(a, b[:, :-1], 4), "left and right must have the same shape"),
    (lambda a, b: ref_cost.census_transform(a, radius=-1), RADIUS_5x7 + "-1"),
    (lambda a, b: ref_cost.census(a, b, 4, radius=(0, 2)), RADIUS_PAIR + r"\(0, 2\)"),
    (lambda a, b: ref_cost.ad_census(a, b, 4, radius=(1, 7)), RADIUS_PAIR + r"\(1, 7\)"),
    (lambda a, b: ref_cost.census(a, b, 4, radius=(1, 2.0)), RADIUS_PAIR + r"\(1, 2\.0\)"),
    (lambda a, b: ref_cost.census(a, b, 4, radius=(1,)), RADIUS_5x7 + r"\(1,\)"),
    (lambda a, b: ref_cost.zncc(a, b, 4, radius=True), RADIUS_5x7 + "True"),
    (lambda a, b: ref_cost.zncc(a, b, 0), r"max_disp must be in 1\.\.7"),
])
def test_numpy_errors(rng, call, match):
    left, right = _random_pair(rng)
    with pytest.raises(ValueError, match=match):
        call(left, right)


SHAPE = r"must have shape \(B, C, H, W\) with C = 1 or 3, got shape "


@pytest.mark.parametrize("fn", [nn_cost.ad, nn_cost.census, nn_cost.ad_census])
@pytest.mark.parametrize("change, match", [
    (lambda a, b: (a.numpy(), b), "left must be a torch tensor .*, got ndarray"),
    (lambda a, b: (a[0], b[0]), "left " + SHAPE + r"\(3, 5, 7\)"),
    (lambda a, b: (a, b[:, :2]), "right " + SHAPE + r"\(2, 2, 5, 7\)"),
    (lambda a, b: ((a * 255).to(torch.uint8), b),
     r"left must be a float tensor with values in \[0, 1\], got dtype torch.uint8"),
    (lambda a, b: (a, b[..., :-1]), r"left and right must have the same shape, got left \(2, 3, 5, 7\)"),
    (lambda a, b: (a, b.double()), "left and right must share dtype and device, got torch.float32 on cpu"),
])
def test_torch_errors(fn, change, match):
    left, right = (torch.rand(2, 3, 5, 7, generator=torch.Generator().manual_seed(0)) for _ in range(2))
    with pytest.raises(ValueError, match=match):
        fn(*change(left, right), 4)


@pytest.mark.parametrize("call, match", [
    (lambda a, b: nn_cost.ad(a, b, 0), r"max_disp must be in 1\.\.7"),
    (lambda a, b: nn_cost.census(a, b, 8), r"max_disp must be in 1\.\.7"),
    (lambda a, b: nn_cost.census(a, b, 4, radius=5), RADIUS_5x7 + "5"),
])
def test_torch_option_errors(call, match):
    left = right = torch.zeros(2, 3, 5, 7)
    with pytest.raises(ValueError, match=match):
        call(left, right)


@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_grey_is_the_channel_mean_to_the_bit(rng, channels, dtype):
    from stereo_edu.ref.cost import to_grey

    image = rng.random((31, 47, channels), dtype=np.float32)
    np.testing.assert_array_equal(to_grey(image, dtype), image.mean(axis=2, dtype=dtype))
    assert to_grey(image).dtype == np.float32


# ---- hypotheses whose right pixel is outside the image -------------------------------------------

@pytest.mark.parametrize("D, W", [(5, 9), (9, 5), (1, 4), (4, 1), (6, 6)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_outside_mean_is_the_mean_of_the_visible_hypotheses(rng, D, W, dtype):
    cost = rng.random((D, 3, W)).astype(dtype)
    got = ref_cost.outside_mean(cost)
    assert got.dtype == dtype and got is not cost
    for x in range(W):
        for d in range(D):
            want = cost[:x + 1, :, x].mean(axis=0) if d > x else cost[d, :, x]
            np.testing.assert_allclose(got[d, :, x], want, rtol=1e-6)
    assert not np.shares_memory(got, cost)


def test_outside_mean_leaves_its_input_and_a_constant_volume_alone(rng):
    cost = np.full((6, 4, 8), 0.25, np.float32)
    before = cost.copy()
    np.testing.assert_array_equal(ref_cost.outside_mean(cost), before)
    np.testing.assert_array_equal(cost, before)


def test_outside_mean_sums_in_order_as_the_fused_pass_does(rng):
    """float32, d = 0, 1, ... one after another: the same bits as a sequential float32 sum."""
    cost = rng.random((40, 2, 50), dtype=np.float32)
    got = ref_cost.outside_mean(cost)
    for x in (0, 7, 38):
        acc = np.zeros(2, np.float32)
        for d in range(x + 1):
            acc = acc + cost[d, :, x]
        np.testing.assert_array_equal(got[x + 1, :, x], acc / np.float32(x + 1))


@pytest.mark.parametrize("bad, says", [("max", "outside must be one of 'worst', 'mean', got 'max'"),
                                       (None, "outside must be one of 'worst', 'mean', got None")])
def test_outside_refuses_other_names(bad, says):
    with pytest.raises(ValueError, match=says):
        ref_cost.check_outside(bad)


def test_outside_mean_refuses_what_is_not_a_volume():
    with pytest.raises(ValueError, match=r"cost must be a \(D, H, W\) float ndarray, got \(3, 4\) float64"):
        ref_cost.outside_mean(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"cost must be a \(D, H, W\) float ndarray, got \(2, 3, 4\) uint8"):
        ref_cost.outside_mean(np.zeros((2, 3, 4), np.uint8))


def test_outside_mean_inplace_writes_into_the_volume_itself(rng):
    cost = rng.random((5, 3, 7)).astype(np.float32)
    want = ref_cost.outside_mean(cost)
    assert ref_cost.outside_mean(cost, inplace=True) is cost
    np.testing.assert_array_equal(cost, want)
    with pytest.raises(ValueError, match="inplace must be True or False, got 'yes'"):
        ref_cost.outside_mean(cost, inplace="yes")
