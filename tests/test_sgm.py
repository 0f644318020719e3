import numpy as np
import pytest

from stereo_edu.ref import impl as impl_module
from stereo_edu.ref.classical import sgm as sgm_module
from stereo_edu.ref.classical.sgm import DIRECTIONS_4, DIRECTIONS_8, sgm
from stereo_edu.ref.cost import ad
from stereo_edu.ref.disparity import wta

IMPLS = ("compiled", "fast", "plain")


def _path_by_loops(cost, r, p1, p2map):
    """Eq. 13 of Hirschmüller 2008, one pixel and one disparity at a time."""
    D, H, W = cost.shape
    dy, dx = r
    L = np.zeros_like(cost)
    for y in range(H) if dy >= 0 else range(H - 1, -1, -1):
        for x in range(W) if dx >= 0 else range(W - 1, -1, -1):
            yp, xp = y - dy, x - dx
            if not (0 <= yp < H and 0 <= xp < W):
                L[:, y, x] = cost[:, y, x]
                continue
            prev = L[:, yp, xp]
            m = prev.min()
            for d in range(D):
                options = [prev[d], m + p2map[y, x]]
                options += [prev[d - 1] + p1] if d > 0 else []
                options += [prev[d + 1] + p1] if d < D - 1 else []
                L[d, y, x] = cost[d, y, x] + min(options) - m
    return L


def _p2_by_definition(left, r, p1, p2):
    grey = left.mean(axis=2) * 255
    H, W = grey.shape
    out = np.full((H, W), p2)
    for y in range(H):
        for x in range(W):
            yp, xp = y - r[0], x - r[1]
            if 0 <= yp < H and 0 <= xp < W:
                out[y, x] = max(p1, p2 / max(1.0, abs(grey[y, x] - grey[yp, xp])))
    return out


@pytest.mark.parametrize("r", DIRECTIONS_8)
@pytest.mark.parametrize("adaptive", [False, True])
def test_one_path_equals_the_loops(rng, r, adaptive):
    cost = rng.random((4, 5, 7))
    left = rng.random((5, 7, 3)).astype(np.float32)        # as sgm sees it after as_image
    p2map = _p2_by_definition(left.astype(np.float64), r, 0.1, 0.4) if adaptive else np.full((5, 7), 0.4)
    want = _path_by_loops(cost, r, 0.1, p2map)
    for impl in IMPLS:
        got = sgm(cost, left, p1=0.1, p2=0.4, paths=[r], adaptive_p2=adaptive, impl=impl)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("paths, dirs", [(4, DIRECTIONS_4), (8, DIRECTIONS_8)])
def test_paths_are_averaged(rng, paths, dirs):
    cost = rng.random((5, 7, 9))
    single = [sgm(cost, p1=0.05, p2=0.3, paths=[r]) for r in dirs]
    np.testing.assert_allclose(sgm(cost, p1=0.05, p2=0.3, paths=paths), np.mean(single, axis=0), rtol=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("paths", [4, 8, [(1, -1), (0, -1), (-1, 1)]])
@pytest.mark.parametrize("adaptive", [False, True])
@pytest.mark.parametrize("shape", [(6, 9, 8), (1, 17, 5), (3, 8, 1), (5, 1, 11)])
def test_compiled_and_fast_equal_plain(rng, dtype, paths, adaptive, shape):
    """Shapes: two row blocks of the compiled kernel (8 rows each), one disparity, one column, one row."""
    D, H, W = shape
    cost = rng.random(shape).astype(dtype)
    left = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    plain = sgm(cost, left, paths=paths, adaptive_p2=adaptive, impl="plain")
    tol = dict(rtol=1e-4, atol=1e-5) if dtype == np.float32 else dict(rtol=1e-12, atol=1e-12)
    for impl in ("compiled", "fast"):
        got = sgm(cost, left, paths=paths, adaptive_p2=adaptive, impl=impl)
        assert got.dtype == plain.dtype == dtype and got.shape == cost.shape
        np.testing.assert_allclose(got, plain, **tol)


def test_auto_is_compiled_with_numba_and_fast_without(rng, monkeypatch):
    cost = rng.random((4, 10, 12)).astype(np.float32)
    calls = []
    real = sgm_module._sgm_fast
    monkeypatch.setattr(sgm_module, "_sgm_fast", lambda *a: calls.append(1) or real(*a))
    auto = sgm(cost)
    assert not calls                                        # numba is a dependency: compiled
    monkeypatch.setattr(impl_module, "available", lambda: False)                   # as without numba
    np.testing.assert_allclose(sgm(cost), auto, rtol=1e-5, atol=1e-6)
    assert calls == [1]



def test_compiled_without_numba_says_so_and_names_the_numpy_version(monkeypatch):
    monkeypatch.setattr(impl_module, "available", lambda: False)
    with pytest.raises(ModuleNotFoundError, match="needs Numba .* impl='fast' runs without it"):
        sgm(np.zeros((2, 3, 4), np.float32), impl="compiled")

def test_compiled_reads_a_non_contiguous_volume(rng):
    cost = rng.random((5, 12, 9)).transpose(0, 2, 1)         # (5, 9, 12), not C-contiguous
    np.testing.assert_allclose(sgm(cost, impl="compiled"), sgm(cost, impl="plain"), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("paths", [4, 8])
@pytest.mark.parametrize("impl", IMPLS)
def test_constant_cost_stays_constant(rng, paths, impl):
    cost = np.full((5, 7, 9), 0.3, np.float32)
    left = rng.random((7, 9, 3))
    out = sgm(cost, left, paths=paths, adaptive_p2=True, impl=impl)
    np.testing.assert_allclose(out, 0.3, rtol=1e-6)


def test_zero_penalties_leave_the_cost_unchanged(rng):
    # P1 = P2 = 0: the min in Hirschmüller's Eq. 13 is min_k L_r(p - r, k), which cancels, so every L_r = C.
    cost = rng.random((5, 7, 9))
    np.testing.assert_allclose(sgm(cost, p1=0, p2=0), cost, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("r, axis", [((0, 1), 2), ((0, -1), -2), ((1, 0), 1), ((-1, 0), -1)])
def test_huge_penalties_sum_the_cost_along_the_path(rng, r, axis):
    # No change of disparity is ever worth P1 = P2 = 100 here: L_r(p, .) is the cost summed along
    # the path up to p, less a constant per pixel.
    cost = rng.random((4, 5, 7))
    flip = (slice(None),) * abs(axis) + (slice(None, None, -1),)
    want = np.cumsum(cost[flip], axis=abs(axis))[flip] if axis < 0 else np.cumsum(cost, axis=axis)
    got = sgm(cost, p1=100, p2=100, paths=[r])
    np.testing.assert_allclose(got - got.min(axis=0), want - want.min(axis=0), atol=1e-9)


@pytest.mark.parametrize("k", [0, 1, 3])
@pytest.mark.parametrize("paths", [4, 8])
def test_shifted_texture_gives_k(rng, k, paths):
    right = rng.integers(0, 256, (7, 15, 3), dtype=np.uint8)
    left = np.roll(right, k, axis=1)                   # left[x] = right[x - k]
    disp = wta(sgm(ad(left, right, 6), left, paths=paths))
    np.testing.assert_array_equal(disp[:, k + 1:], k)


def test_smooths_a_noisy_plane(rng):
    # A fronto-parallel scene at d = 2 seen through noise: SGM recovers more of it than WTA alone.
    cost = rng.random((6, 9, 9)) * 0.5
    cost[2] -= 0.2
    assert (wta(sgm(cost)) == 2).mean() > (wta(cost) == 2).mean() + 0.1


def test_dtypes_and_one_disparity(rng):
    cost = rng.random((1, 5, 6)).astype(np.float16)
    out = sgm(cost)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, cost.astype(np.float32), rtol=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(p1=-0.1), r"p1 must be a number >= 0, got -0\.1"),
    (dict(p1="a"), r"p1 must be a number >= 0, got 'a'"),
    (dict(p1=True), r"p1 must be a number >= 0, got True"),
    (dict(p1=0.2, p2=0.1), r"p2 must be a number >= 0\.2, got 0\.1"),
    (dict(p2=np.inf), r"p2 must be a number >= 0\.04, got inf"),
    (dict(paths=6), r"paths must be 4, 8 or a sequence of distinct directions .*, got 6"),
    (dict(paths=[(2, 0)]), r"paths must be 4, 8 or .*, got \[\(2, 0\)\]"),
    (dict(paths=[(0, 1), (0, 1)]), r"paths must be 4, 8 or .*distinct"),
    (dict(paths=[]), r"paths must be 4, 8 or .*, got \[\]"),
    (dict(impl="cuda"), r"impl must be one of 'auto', 'compiled', 'fast', 'plain', got 'cuda'"),
    (dict(adaptive_p2=True), r"adaptive_p2=True needs the left image"),
    (dict(adaptive_p2=True, left=np.zeros((5, 6))),
     r"left has size \(5, 6\) but cost has \(H, W\) = \(5, 7\)"),
    (dict(adaptive_p2=True, left=np.full((5, 7), 2.0)), r"left is a float image with values in \[2, 2\]"),
])
def test_bad_options(rng, kwargs, match):
    cost = rng.random((4, 5, 7))
    with pytest.raises(ValueError, match=match):
        sgm(cost, **kwargs)


@pytest.mark.parametrize("cost, match", [
    (np.zeros((5, 7)), r"cost must be a \(D, H, W\) array, got an array of shape \(5, 7\)"),
    (np.full((3, 5, 7), np.nan), "cost holds NaN or infinite values"),
    (np.zeros((3, 5, 7), np.int32), "cost must be a float array, got dtype int32"),
])
def test_bad_cost(cost, match):
    with pytest.raises(ValueError, match=match):
        sgm(cost)


# Penalty maps: P1 and P2 per pixel -----------------------------------------------------------------

def _maps(rng, H, W):
    """Random penalty maps on the scale of the defaults, P2's base below P1 at some pixels."""
    return rng.uniform(0.0, 0.2, (H, W)), rng.uniform(0.0, 1.5, (H, W))


def _p2_map_by_definition(left, r, p1, p2, adaptive):
    """``max(P1(p), P2base(p) / max(1, |I(p) - I(p - r)|))``, the diff 1 where ``p - r`` is outside."""
    grey = left.mean(axis=2) * 255
    H, W = grey.shape
    out = np.maximum(p1, p2)
    for y in range(H):
        for x in range(W):
            yp, xp = y - r[0], x - r[1]
            if adaptive and 0 <= yp < H and 0 <= xp < W:
                out[y, x] = max(p1[y, x], p2[y, x] / max(1.0, abs(grey[y, x] - grey[yp, xp])))
    return out


def _path_by_loops_with_maps(cost, r, p1, p2map):
    """:func:`_path_by_loops` with P1 read at the current pixel ``p``."""
    D, H, W = cost.shape
    dy, dx = r
    L = cost.copy()
    for y in range(H) if dy >= 0 else range(H - 1, -1, -1):
        for x in range(W) if dx >= 0 else range(W - 1, -1, -1):
            yp, xp = y - dy, x - dx
            if 0 <= yp < H and 0 <= xp < W:
                prev = L[:, yp, xp]
                m = prev.min()
                near = np.minimum(np.r_[np.inf, prev[:-1]], np.r_[prev[1:], np.inf]) + p1[y, x]
                L[:, y, x] = cost[:, y, x] + np.minimum(np.minimum(prev, m + p2map[y, x]), near) - m
    return L


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("paths", [4, 8])
@pytest.mark.parametrize("adaptive", [False, True])
@pytest.mark.parametrize("impl", IMPLS)
def test_constant_maps_equal_the_numbers_to_the_bit(rng, dtype, paths, adaptive, impl):
    cost = rng.random((6, 9, 8)).astype(dtype)
    left = rng.integers(0, 256, (9, 8, 3), dtype=np.uint8)
    kw = dict(paths=paths, adaptive_p2=adaptive, impl=impl)
    want = sgm(cost, left, p1=0.1, p2=0.7, **kw)
    for p1, p2 in [(np.full((9, 8), 0.1), 0.7), (0.1, np.full((9, 8), 0.7)),
                   (np.full((9, 8), 0.1), np.full((9, 8), 0.7))]:
        got = sgm(cost, left, p1=p1, p2=p2, **kw)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("r", DIRECTIONS_8)
@pytest.mark.parametrize("adaptive", [False, True])
def test_one_path_with_maps_equals_the_loops(rng, r, adaptive):
    cost = rng.random((4, 5, 7))
    left = rng.random((5, 7, 3)).astype(np.float32)
    p1, p2 = _maps(rng, 5, 7)
    want = _path_by_loops_with_maps(cost, r, p1, _p2_map_by_definition(left.astype(np.float64), r, p1, p2,
                                                                        adaptive))
    for impl in IMPLS:
        got = sgm(cost, left, p1=p1, p2=p2, paths=[r], adaptive_p2=adaptive, impl=impl)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("paths", [4, 8, [(1, -1), (0, -1), (-1, 1)]])
@pytest.mark.parametrize("adaptive", [False, True])
@pytest.mark.parametrize("shape", [(6, 9, 8), (1, 17, 5), (3, 8, 1), (5, 1, 11)])
def test_compiled_and_fast_equal_plain_with_maps(rng, dtype, paths, adaptive, shape):
    D, H, W = shape
    cost = rng.random(shape).astype(dtype)
    left = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    p1, p2 = _maps(rng, H, W)
    kw = dict(p1=p1, p2=p2, paths=paths, adaptive_p2=adaptive)
    plain = sgm(cost, left, **kw, impl="plain")
    tol = dict(rtol=1e-5, atol=1e-5) if dtype == np.float32 else dict(rtol=1e-12, atol=1e-12)
    for impl in ("compiled", "fast"):
        got = sgm(cost, left, **kw, impl=impl)
        assert got.dtype == plain.dtype == dtype
        np.testing.assert_allclose(got, plain, **tol)
    if min(D, H, W) > 1:                                               # the maps do matter
        assert not np.allclose(plain, sgm(cost, left, p1=0.1, p2=0.75, paths=paths, adaptive_p2=adaptive))


@pytest.mark.parametrize("r", [(0, 1), (1, 1), (-1, 0)])
@pytest.mark.parametrize("impl", IMPLS)
def test_a_huge_penalty_keeps_the_disparity_of_the_previous_pixel(rng, r, impl):
    """P1(p) = 1e6 with P2's base 0.4 < P1 there: P2 = max(P1, ...) too, so no change of d into
    ``p`` pays off and ``L_r(p, d) = C(p, d) + L_r(p - r, d) - min_k L_r(p - r, k)``."""
    cost = rng.random((5, 6, 7))
    left = rng.random((6, 7, 3))
    p1 = np.full((6, 7), 0.05)
    p1[3, 4] = 1e6
    L = sgm(cost, left, p1=p1, p2=0.4, paths=[r], adaptive_p2=True, impl=impl)
    prev = L[:, 3 - r[0], 4 - r[1]]
    np.testing.assert_allclose(L[:, 3, 4], cost[:, 3, 4] + prev - prev.min(), rtol=1e-12)
    free = sgm(cost, left, p1=0.05, p2=0.4, paths=[r], adaptive_p2=True, impl=impl)[:, 3, 4]
    assert not np.allclose(free, L[:, 3, 4])                          # the scalar P1 lets d change


@pytest.mark.parametrize("r", [(0, 1), (0, -1), (1, 0), (-1, 0)])
@pytest.mark.parametrize("impl", IMPLS)
def test_zero_penalties_on_a_line_cut_the_path_there(rng, r, impl):
    """P1 = P2 = 0 on one line across the path: there ``L_r = C`` (Eq. 13's min is
    ``min_k L_r(p - r, k)``, which cancels), so from it on the path is the one that starts on it."""
    cost = rng.random((5, 8, 9))
    p1, p2 = _maps(rng, 8, 9)
    axis, at = (1, 4) if r[0] == 0 else (0, 3)                 # column 4 across x, row 3 across y
    line, rest = [slice(None)] * 2, [slice(None)] * 2
    line[axis] = at
    rest[axis] = slice(at, None) if max(r) > 0 else slice(0, at + 1)
    line, rest = tuple(line), tuple(rest)
    p1[line] = p2[line] = 0
    got = sgm(cost, p1=p1, p2=p2, paths=[r], impl=impl)
    np.testing.assert_allclose(got[(slice(None), *line)], cost[(slice(None), *line)], rtol=1e-12, atol=1e-12)
    alone = sgm(cost[(slice(None), *rest)], p1=p1[rest], p2=p2[rest], paths=[r], impl=impl)
    np.testing.assert_allclose(got[(slice(None), *rest)], alone, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["p1", "p2"])
@pytest.mark.parametrize("value, match", [
    (np.full((5, 6), 0.1), r"as a penalty map must be a float ndarray of the cost's \(H, W\) = \(5, 7\), "
                           r"got an array of shape \(5, 6\) and dtype float64"),
    (np.full((1, 5, 7), 0.1), r"\(H, W\) = \(5, 7\), got an array of shape \(1, 5, 7\)"),
    (np.full((5, 7), True), r"must be a float ndarray .*, got an array of shape \(5, 7\) and dtype bool"),
    (np.full((5, 7), "a"), r"must be a float ndarray .*dtype <U1"),
    (np.where(np.eye(5, 7) > 0, np.nan, 0.1), r"must hold finite values >= 0, got 5 NaN or infinite values"),
    (np.full((5, 7), np.inf), r"must hold finite values >= 0, got 35 NaN or infinite values"),
    (np.full((5, 7), -0.25), r"must hold finite values >= 0, got a minimum of -0\.25"),
    ([[0.1] * 7] * 5, r"must be a number >= 0.* or an \(H, W\) = \(5, 7\) ndarray \(a penalty map\), "
                      r"got a list: pass np\.asarray"),
])
@pytest.mark.parametrize("impl", IMPLS)
def test_bad_penalty_maps(rng, name, value, match, impl):
    cost = rng.random((4, 5, 7))
    with pytest.raises(ValueError, match=f"^{name} .*" + match):
        sgm(cost, **{name: value}, impl=impl)


def test_a_map_needs_no_order_of_p1_and_p2_and_a_0d_array_is_a_number(rng):
    cost = rng.random((4, 5, 7))
    sgm(cost, p1=np.full((5, 7), 0.5), p2=0.1)                         # P2 = max(P1, 0.1) = 0.5
    np.testing.assert_array_equal(sgm(cost, p1=np.full((5, 7), 0.5), p2=0.1), sgm(cost, p1=0.5, p2=0.5))
    np.testing.assert_array_equal(sgm(cost, p1=np.array(0.1), p2=np.float32(0.5)), sgm(cost, p1=0.1, p2=0.5))
    with pytest.raises(ValueError, match=r"p2 must be a number >= 0\.2, got 0\.1"):
        sgm(cost, p1=np.array(0.2), p2=0.1)


def test_maps_are_not_changed(rng):
    cost = rng.random((4, 5, 7)).astype(np.float32)
    p1, p2 = _maps(rng, 5, 7)
    kept = p1.copy(), p2.copy()
    for impl in IMPLS:
        sgm(cost, rng.random((5, 7)), p1=p1, p2=p2, adaptive_p2=True, impl=impl)
    np.testing.assert_array_equal(p1, kept[0])
    np.testing.assert_array_equal(p2, kept[1])
