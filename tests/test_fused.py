"""The fused AD-Census + SGM + winner-take-all pass against the stages run one by one."""

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu.checks import check_pair
from stereo_edu.pipeline import BEST_CLASSICAL, select
from stereo_edu.ref.classical import fused
from stereo_edu.ref.classical.sgm import sgm
from stereo_edu.ref.cost import INVALID, ad_census, outside_mean
from stereo_edu.ref.disparity import wta_both_views

pytest.importorskip("numba")


def _pair(rng, shape, shift=3):
    right = rng.integers(0, 256, shape, dtype=np.uint8)
    return np.roll(right, shift, axis=1), right


def _stages(left, right, max_disp, cost_params, sgm_params):
    """The stages one by one on the fused pass's own cost."""
    volume = fused.ad_census_8bit(left, right, max_disp, **cost_params)
    return wta_both_views(sgm(volume, check_pair(left, right)[0], **sgm_params, impl="compiled"))


@pytest.mark.parametrize("shape, max_disp, radius", [((9, 14, 3), 5, 1), ((7, 23), 8, 2),
                                                     ((9, 14, 3), 5, (3, 4)), ((11, 17, 3), 17, 4),
                                                     ((2, 6, 3), 6, 1), ((6, 2, 3), 1, 1)])
@pytest.mark.parametrize("lambdas", [(0.3, 0.1), (30.0, 10.0)])
def test_table_cost_is_ad_census_to_float32_rounding(rng, shape, max_disp, radius, lambdas):
    """Within 1e-6: the stages compute ``1 - exp(-AD / lambda)`` in float32, which loses digits
    when ``AD / lambda`` is small (lambda 10: up to 8e-7), the table computes it in float64."""
    left, right = _pair(rng, shape)
    kw = dict(radius=radius, lambda_census=lambdas[0], lambda_ad=lambdas[1])
    got = fused.ad_census_8bit(left, right, max_disp, **kw)
    want = ad_census(left, right, max_disp, **kw)
    assert got.shape == want.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 if lambdas[1] > 1 else 2.5e-7)
    for d in range(max_disp):                                   # the same invalid region, exactly
        assert np.all(got[d, :, :d] == INVALID)


SGM_OPTIONS = [dict(p1=0.2, p2=10.0, adaptive_p2=True), dict(p1=0.05, p2=0.5), dict(p1=0.1, p2=1.0, paths=4),
               dict(p1=0.1, p2=2.0, paths=[(0, 1)], adaptive_p2=True), dict(paths=[(-1, 0), (1, 1)])]


@pytest.mark.parametrize("shape, max_disp", [((12, 19, 3), 6), ((9, 8), 8), ((2, 7, 3), 4), ((5, 2, 3), 1),
                                             ((4, 3), 3)])
@pytest.mark.parametrize("sgm_params", SGM_OPTIONS)
def test_fused_equals_the_stages_on_its_cost(rng, shape, max_disp, sgm_params):
    left, right = _pair(rng, shape, shift=2)
    got = fused.ad_census_sgm(left, right, max_disp, radius=1, **sgm_params)
    want = _stages(left, right, max_disp, dict(radius=1), sgm_params)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == np.float32
        np.testing.assert_array_equal(g, w)


def test_fused_equals_the_stages_on_motorcycle():
    s = se.load_sample("motorcycle")
    p = BEST_CLASSICAL["params"]
    sgm_params = dict(p1=p["p1"], p2=p["p2"], adaptive_p2=p["adaptive_p2"])
    got = fused.ad_census_sgm(s.left, s.right, s.max_disp, **sgm_params)
    for g, w in zip(got, _stages(s.left, s.right, s.max_disp, {}, sgm_params), strict=True):
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("subpixel", [None, "parabola", "equiangular"])
@pytest.mark.parametrize("lr", [dict(lr_check=False), dict(lr_check=True),
                                dict(lr_check=True, lr_threshold=0.0)])
def test_fused_select_equals_select_on_its_cost(rng, subpixel, lr):
    """The check on both views' integer winners, then the subpixel offset: as ``se.select`` does on
    the volume SGM makes of the fused pass's own cost, to the bit."""
    right = rng.integers(0, 256, (13, 21, 3), dtype=np.uint8)
    left = np.roll(right, 2, axis=1)
    left[4:9, 6:12] = rng.integers(0, 256, (5, 6, 3))             # a patch the right view lacks
    sgm_params = dict(p1=0.1, p2=1.5, adaptive_p2=True)
    got = fused.ad_census_sgm_select(left, right, 7, radius=1, subpixel=subpixel, **lr, **sgm_params)
    volume = sgm(fused.ad_census_8bit(left, right, 7, radius=1), check_pair(left, right)[0], **sgm_params)
    want = select(volume, subpixel=subpixel or False, **lr)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, want)
    if subpixel:
        assert np.any(got != np.round(got))
    if lr["lr_check"]:
        assert np.isnan(got).any()


@pytest.mark.parametrize("shape, max_disp", [((9, 14, 3), 5), ((7, 6), 6), ((6, 11, 3), 1)])
def test_fused_cost_outside_the_image_is_the_mean_of_the_rest(rng, shape, max_disp):
    left, right = _pair(rng, shape)
    worst = fused.ad_census_8bit(left, right, max_disp, radius=1)
    np.testing.assert_array_equal(fused.ad_census_8bit(left, right, max_disp, radius=1, outside="mean"),
                                  outside_mean(worst))


@pytest.mark.parametrize("subpixel, lr", [(None, False), ("equiangular", True)])
def test_fused_select_with_the_mean_outside_equals_the_stages(rng, subpixel, lr):
    """To the bit: the stages on :func:`outside_mean` of the fused pass's own cost."""
    right = rng.integers(0, 256, (13, 21, 3), dtype=np.uint8)
    left = np.roll(right, 4, axis=1)
    sgm_params = dict(p1=0.1, p2=1.5, adaptive_p2=True)
    got = fused.ad_census_sgm_select(left, right, 9, radius=1, subpixel=subpixel, lr_check=lr,
                                     outside="mean", **sgm_params)
    volume = outside_mean(fused.ad_census_8bit(left, right, 9, radius=1))
    want = select(sgm(volume, check_pair(left, right)[0], **sgm_params), subpixel=subpixel or False,
                  lr_check=lr)
    np.testing.assert_array_equal(got, want)
    worst = fused.ad_census_sgm_select(left, right, 9, radius=1, subpixel=subpixel, lr_check=lr, **sgm_params)
    assert np.any((got != worst) & ~np.isnan(worst))          # the rule does change the border


def test_match_outside_mean_carries_the_surface_to_the_left_border(rng):
    """A pair shifted by 6 whose 16 leftmost right-image columns are flat: the left strip x < 6
    has no match, and x < 22 no texture.  With the worst cost outside, the strip takes d <= x
    and SGM drags the flat part after it; with the mean, the 6 of the textured part is carried
    in across both.  Fused and staged agree to the bit either way."""
    right = rng.integers(0, 256, (16, 40, 3), dtype=np.uint8)
    right[:, :16] = 128
    left = np.roll(right, 6, axis=1)
    left[:, :6] = 128                                         # what the right camera does not see
    kw = dict(cost="ad-census", method="sgm", cost_params=dict(radius=1))
    maps = {o: se.match(left, right, 10, outside=o, **kw) for o in ("worst", "mean")}
    for o, disp in maps.items():
        np.testing.assert_array_equal(disp, se.match(left, right, 10, outside=o, fuse=False, **kw))
    assert np.all(maps["mean"][:, :22] == 6)
    assert np.all(maps["worst"][:, :6] <= np.arange(6)) and np.mean(maps["worst"][:, 6:22] == 6) < 0.5
    np.testing.assert_array_equal(maps["mean"][:, 24:], maps["worst"][:, 24:])


def test_match_refuses_outside_for_a_matcher_and_a_bad_name(rng):
    left, right = _pair(rng, (6, 12, 3))
    with pytest.raises(ValueError, match="computes its own cost volume, so outside does not apply"):
        se.match(left, right, 4, method="opencv-sgbm", outside="mean")
    with pytest.raises(ValueError, match="outside must be one of 'worst', 'mean', got 'zero'"):
        se.match(left, right, 4, method="box", outside="zero")


def test_match_takes_the_fused_pass_with_subpixel(rng, monkeypatch):
    """``se.match`` with ``subpixel`` still runs the fused pass, and the stages agree with it."""
    left, right = _pair(rng, (12, 30, 3), shift=3)
    calls = []
    real = fused.ad_census_sgm_select
    monkeypatch.setattr(fused, "ad_census_sgm_select", lambda *a, **k: calls.append(k) or real(*a, **k))
    kw = dict(cost="ad-census", method="sgm", cost_params=dict(radius=1), subpixel="equiangular",
              lr_check=True)
    got = se.match(left, right, 6, **kw)
    assert calls and calls[0]["subpixel"] == "equiangular"
    np.testing.assert_allclose(got, se.match(left, right, 6, fuse=False, **kw), atol=1e-6, equal_nan=True)


def test_fused_select_bad_options(rng):
    left, right = _pair(rng, (6, 12, 3))
    with pytest.raises(ValueError, match="subpixel must be True, False or one of 'parabola', 'equiangular', "
                                         "got 'cubic'"):
        fused.ad_census_sgm_select(left, right, 4, subpixel="cubic")
    with pytest.raises(ValueError, match="lr_check must be True or False, got 'yes'"):
        fused.ad_census_sgm_select(left, right, 4, lr_check="yes")
    with pytest.raises(ValueError, match="threshold must be"):
        fused.ad_census_sgm_select(left, right, 4, lr_check=True, lr_threshold=-1.0)


@pytest.mark.parametrize("k", [0, 2, 5])
def test_shifted_texture_gives_k(rng, k):
    left, right = _pair(rng, (16, 40, 3), shift=k)
    disp, disp_right = fused.ad_census_sgm(left, right, 8, radius=1)
    assert np.all(disp[:, 8:] == k)
    assert np.all(disp_right[:, 1:-8] == k)             # x = 0: its census window leaves the image


def test_eight_bit_levels():
    image = np.arange(256, dtype=np.uint8).reshape(16, 16)
    checked = check_pair(image, image)[0]
    np.testing.assert_array_equal(fused.eight_bit(checked)[:, :, 0], image)
    off_grid = checked.copy()
    off_grid[3, 4, 0] += np.float32(1e-3)
    assert fused.eight_bit(off_grid) is None


def test_float_images_on_the_8_bit_grid_give_the_uint8_result(rng):
    left, right = _pair(rng, (10, 20, 3))
    from_uint8 = fused.ad_census_sgm(left, right, 5, radius=1)
    from_float = fused.ad_census_sgm(left / np.float32(255), right / np.float32(255), 5, radius=1)
    for a, b in zip(from_uint8, from_float, strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_inputs(rng):
    left, right = _pair(rng, (8, 12, 3))
    with pytest.raises(ValueError, match="left must be an 8-bit image"):
        fused.ad_census_sgm(left / 255.0 * 0.999, right, 4)
    with pytest.raises(ValueError, match="same shape"):
        fused.ad_census_sgm(left[:, :10], right, 4)
    with pytest.raises(ValueError, match="max_disp must be in 1..12"):
        fused.ad_census_sgm(left, right, 13)
    with pytest.raises(ValueError, match="radius"):
        fused.ad_census_sgm(left, right, 4, radius=0)
    with pytest.raises(ValueError, match="p2 must be a number >= 0.5"):
        fused.ad_census_sgm(left, right, 4, p1=0.5, p2=0.1)
    with pytest.raises(ValueError, match="paths must be 4, 8"):
        fused.ad_census_sgm(left, right, 4, paths=3)
    with pytest.raises(ValueError, match="lambda_ad"):
        fused.ad_census_8bit(left, right, 4, lambda_ad=0)


# se.match ---------------------------------------------------------------------------------------

def test_match_fuses_the_best_pipeline_and_agrees_with_the_stages(monkeypatch):
    """On Motorcycle the fused and the staged pipeline differ where two hypotheses tie to the
    float32 rounding of the AD term (a few pixels of 370,500), and by that rounding in the
    subpixel offsets; their bad-2 agrees to 1e-3 %."""
    s = se.load_sample("motorcycle")
    kw = dict(cost=BEST_CLASSICAL["cost"], method=BEST_CLASSICAL["method"],
              cost_params=BEST_CLASSICAL.get("cost_params"), **BEST_CLASSICAL["params"])
    calls = []
    real = fused.ad_census_sgm_select
    monkeypatch.setattr(fused, "ad_census_sgm_select", lambda *a, **k: calls.append(1) or real(*a, **k))
    fast = se.match(s.left, s.right, s.max_disp, **kw)
    assert calls, "se.match did not take the fused pass"
    staged = se.match(s.left, s.right, s.max_disp, fuse=False, **kw)
    assert len(calls) == 1
    same = (np.abs(fast - staged) < 1e-3) | (np.isnan(fast) & np.isnan(staged))
    assert (~same).sum() <= 20
    bad2 = [se.evaluate(d, s.disp_gt, valid=s.valid)["bad2"] for d in (fast, staged)]
    assert abs(bad2[0] - bad2[1]) < 1e-3


@pytest.mark.parametrize("kwargs", [dict(cost="census"), dict(method="box"),
                                    dict(impl="fast"), dict(cost_params={"impl": "numpy"})])
def test_match_runs_the_stages_where_fusing_does_not_apply(rng, monkeypatch, kwargs):
    monkeypatch.setattr(fused, "ad_census_sgm_select",
                        lambda *a, **k: pytest.fail("fused where it does not apply"))
    left, right = _pair(rng, (10, 16, 3))
    base = dict(cost="ad-census", method="sgm")
    se.match(left, right, 4, **{**base, **kwargs})
    se.match(left / np.float32(255), right / np.float32(255), 4, **base)      # float images: the stages


def test_match_fuse_must_be_a_bool(rng):
    left, right = _pair(rng, (6, 9, 3))
    with pytest.raises(ValueError, match="fuse must be True or False, got 'yes'"):
        se.match(left, right, 4, cost="ad-census", method="sgm", fuse="yes")


def test_scratch_is_kept_per_thread_and_shape(monkeypatch):
    a = fused._scratch((4, 5, 6))
    assert fused._scratch((4, 5, 6)) is a                   # the same shape again: kept
    assert fused._scratch((4, 5, 7)) is not a               # another shape: a new one, kept instead
    monkeypatch.setattr(fused, "KEEP_BYTES", 100)
    big = fused._scratch((10, 10, 10))
    assert fused._scratch((10, 10, 10)) is not big          # over KEEP_BYTES: never kept


def test_threads_calling_at_once_get_their_own_results(rng):
    """Two Python threads, two pairs: each thread has its own scratch, so neither sees the other's sums."""
    from concurrent.futures import ThreadPoolExecutor

    import numba

    pairs = [_pair(rng, (40, 60, 3), shift=k) for k in (2, 5)]
    alone = [fused.ad_census_sgm(*p, 8, radius=1) for p in pairs]
    if numba.threading_layer() == "workqueue":              # not safe from several threads at once
        pytest.skip("Numba's workqueue threading layer takes one calling thread at a time")
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(lambda p: fused.ad_census_sgm(*p, 8, radius=1), pairs * 3))
    for got, want in zip(together, alone * 3, strict=True):
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)


# Penalty maps: P1 and P2 per pixel --------------------------------------------------------------

MAP_OPTIONS = [dict(paths=8, adaptive_p2=True), dict(paths=8, adaptive_p2=False),
               dict(paths=4, adaptive_p2=True), dict(paths=4, adaptive_p2=False)]


@pytest.mark.parametrize("sgm_params", MAP_OPTIONS)
@pytest.mark.parametrize("outside", ["worst", "mean"])
def test_fused_constant_maps_equal_the_numbers_to_the_bit(rng, sgm_params, outside):
    left, right = _pair(rng, (12, 19, 3), shift=2)
    kw = dict(radius=1, outside=outside, **sgm_params)
    scalars = dict(p1=0.1, p2=1.5)
    for maps in [dict(p1=np.full((12, 19), 0.1), p2=1.5), dict(p1=0.1, p2=np.full((12, 19), 1.5)),
                 dict(p1=np.full((12, 19), 0.1), p2=np.full((12, 19), 1.5))]:
        for g, w in zip(fused.ad_census_sgm(left, right, 7, **kw, **maps),
                        fused.ad_census_sgm(left, right, 7, **kw, **scalars), strict=True):
            np.testing.assert_array_equal(g, w)
        kw_volume = dict(kw, winners=True)
        for g, w in zip(fused.ad_census_sgm_volume(left, right, 7, **kw_volume, **maps),
                        fused.ad_census_sgm_volume(left, right, 7, **kw_volume, **scalars), strict=True):
            np.testing.assert_array_equal(g, w)
        sel = dict(subpixel="equiangular", lr_check=True)
        np.testing.assert_array_equal(fused.ad_census_sgm_select(left, right, 7, **sel, **kw, **maps),
                                      fused.ad_census_sgm_select(left, right, 7, **sel, **kw, **scalars))


@pytest.mark.parametrize("sgm_params", MAP_OPTIONS + [dict(paths=[(0, -1), (1, 1)], adaptive_p2=True)])
@pytest.mark.parametrize("outside", ["worst", "mean"])
@pytest.mark.parametrize("shape, max_disp", [((12, 19, 3), 6), ((9, 8), 8)])
def test_fused_with_maps_equals_the_stages(rng, sgm_params, outside, shape, max_disp):
    """Random maps, P2's base below P1 at some pixels.  To the bit against the compiled SGM (the same
    arithmetic in the same order); against the plain one, which sums the paths in another order,
    the volume to float32 rounding and the winners exactly (no two hypotheses tie that closely here)."""
    left, right = _pair(rng, shape, shift=2)
    H, W = shape[:2]
    params = dict(p1=rng.uniform(0, 0.3, (H, W)), p2=rng.uniform(0, 2.0, (H, W)), **sgm_params)
    volume, *views = fused.ad_census_sgm_volume(left, right, max_disp, radius=1, outside=outside,
                                                winners=True, **params)
    cost = fused.ad_census_8bit(left, right, max_disp, radius=1, outside=outside)
    grey = check_pair(left, right)[0]
    compiled = sgm(cost, grey, **params, impl="compiled")
    plain = sgm(cost, grey, **params, impl="plain")
    np.testing.assert_array_equal(volume, compiled)
    np.testing.assert_allclose(volume, plain, rtol=1e-5, atol=1e-5)
    for got, want, want_plain in zip(views, wta_both_views(compiled), wta_both_views(plain), strict=True):
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got, want_plain)
    for g, w in zip(fused.ad_census_sgm(left, right, max_disp, radius=1, outside=outside, **params), views,
                    strict=True):
        np.testing.assert_array_equal(g, w)
    assert not np.allclose(volume, sgm(cost, grey, p1=0.15, p2=1.0, **sgm_params))     # the maps do matter


def test_fused_select_with_maps_equals_select_on_its_cost(rng):
    right = rng.integers(0, 256, (13, 21, 3), dtype=np.uint8)
    left = np.roll(right, 2, axis=1)
    left[4:9, 6:12] = rng.integers(0, 256, (5, 6, 3))             # a patch the right view lacks
    params = dict(p1=rng.uniform(0, 0.3, (13, 21)), p2=rng.uniform(0, 2.0, (13, 21)), adaptive_p2=True)
    got = fused.ad_census_sgm_select(left, right, 7, radius=1, subpixel="parabola", lr_check=True, **params)
    volume = sgm(fused.ad_census_8bit(left, right, 7, radius=1), check_pair(left, right)[0], **params)
    np.testing.assert_array_equal(got, select(volume, subpixel="parabola", lr_check=True))


@pytest.mark.parametrize("name", ["p1", "p2"])
@pytest.mark.parametrize("value, match", [
    (np.full((8, 11), 0.1), r"as a penalty map must be a float ndarray of the cost's \(H, W\) = \(8, 12\), "
                            r"got an array of shape \(8, 11\)"),
    (np.full((8, 12), np.nan), r"must hold finite values >= 0, got 96 NaN or infinite values"),
    (np.full((8, 12), -1.0), r"must hold finite values >= 0, got a minimum of -1"),
    (np.full((8, 12), 1 + 0j), r"must be a float ndarray .*dtype complex128"),
    ([[0.1] * 12] * 8, r"or an \(H, W\) = \(8, 12\) ndarray \(a penalty map\), got a list"),
])
def test_fused_bad_penalty_maps(rng, name, value, match):
    left, right = _pair(rng, (8, 12, 3))
    for run in (fused.ad_census_sgm, fused.ad_census_sgm_volume, fused.ad_census_sgm_select):
        with pytest.raises(ValueError, match=f"^{name} .*" + match):
            run(left, right, 4, **{name: value})
