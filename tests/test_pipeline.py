import numpy as np
import pytest

import stereo_edu as se
from stereo_edu.ref.cost import AD_INVALID, ad
from stereo_edu.ref.cost import outside_mean as ref_outside_mean
from stereo_edu.ref.disparity import wta
from stereo_edu.registry import get_matcher


def _shifted_pair(rng, k, H=7, W=15, C=3):
    right = rng.integers(0, 256, (H, W, C), dtype=np.uint8)
    left = np.roll(right, k, axis=1)                   # left[x] = right[x - k]
    return left, right


def test_ad_matches_its_definition(rng):
    left = rng.random((5, 8, 3)).astype(np.float32)
    right = rng.random((5, 8, 3)).astype(np.float32)
    cost = ad(left, right, 4)
    for d in range(4):
        for x in range(8):
            want = np.abs(left[:, x] - right[:, x - d]).mean(axis=-1) if x >= d else AD_INVALID
            np.testing.assert_allclose(cost[d, :, x], want, rtol=1e-6)


def test_ad_grey_and_colour_agree(rng):
    grey = rng.integers(0, 256, (5, 8), dtype=np.uint8)
    colour = np.dstack([grey] * 3)
    np.testing.assert_allclose(ad(grey, grey, 3), ad(colour, colour, 3), rtol=1e-6)


@pytest.mark.parametrize("k", [0, 1, 3, 5])
def test_shift_by_k_gives_k(rng, k):
    left, right = _shifted_pair(rng, k)
    disp = se.match(left, right, 6, method="wta")
    assert disp.dtype == np.float32 and disp.shape == (7, 15)
    np.testing.assert_array_equal(disp[:, k:], k)


CLASSICAL = [m for m in se.methods() if get_matcher(m) is None]


@pytest.mark.parametrize("method", CLASSICAL)
@pytest.mark.parametrize("cost", se.costs())
def test_every_method_and_cost_recovers_a_shift(rng, method, cost):
    k = 3
    left, right = _shifted_pair(rng, k, H=28, W=40)
    disp = se.match(left, right, 8, method=method, cost=cost)
    inner = disp[10:-10, k + 10:-10]                   # away from the wrapped columns and borders
    np.testing.assert_array_equal(inner, k)


def test_refinements_keep_a_clean_shift(rng):
    left, right = _shifted_pair(rng, 2, H=20, W=30)
    disp = se.match(left, right, 6, method="box", radius=2, subpixel=True, lr_check=True, speckles=4,
                    fill=True)
    assert not np.isnan(disp).any()
    np.testing.assert_allclose(disp[3:-3, 6:-3], 2, atol=0.05)   # subpixel: near, not exactly, 2


def test_wta_picks_lowest_and_breaks_ties_low():
    cost = np.array([[[1.0, 0.0]], [[0.0, 0.0]], [[0.0, 1.0]]])
    np.testing.assert_array_equal(wta(cost), [[1, 0]])


def test_cost_volume_and_aggregate_by_name(rng):
    left, right = _shifted_pair(rng, 2)
    cost = se.cost_volume(left, right, 4, cost="ad")
    assert cost.shape == (4, 7, 15) and cost.dtype == np.float32
    np.testing.assert_array_equal(se.aggregate(cost, left, right, method="wta"), cost)


def test_registry_lists_names():
    assert "wta" in se.methods() and "ad" in se.costs()


@pytest.mark.parametrize("call, match", [
    (lambda left, right: se.match(left, right, 4, method="nope"),
     "unknown method 'nope'; known methods: .*wta"),
    (lambda left, right: se.match(left, right, 4, cost="nope"), "unknown cost 'nope'; known costs: ad"),
    (lambda left, right: se.match(left, right, 4, method="wta", radius=3),
     r"method 'wta' got unknown parameter 'radius'"),
    (lambda left, right: se.match(left, right[:, :-1], 4), "left and right must have the same shape"),
    (lambda left, right: se.match(left, right, 0), r"max_disp must be in 1\.\.15"),
    (lambda left, right: se.match(left, right, 16), r"max_disp must be in 1\.\.15"),
    (lambda left, right: se.match(left[..., :2], right[..., :2], 4),
     r"left must have shape \(H, W\) or \(H, W, 3\)"),
    (lambda left, right: se.match(left / 1.0, right, 4), r"left is a float image with values in \[0, 255\]"),
    (lambda left, right: se.aggregate(np.zeros((4, 7, 14)), left), r"left has size \(7, 15\) but cost has"),
    (lambda left, right: se.aggregate(np.full((4, 7, 15), np.nan), left), "cost holds NaN"),
])
def test_bad_inputs(rng, call, match):
    left, right = _shifted_pair(rng, 1)
    with pytest.raises(ValueError, match=match):
        call(left, right)


@pytest.mark.parametrize("kw, match", [({"method": ["box"]}, "method must be a method name"),
                                       ({"cost": ["ad"]}, "unknown cost"), ({"method": 3}, "got 3")])
def test_names_of_the_wrong_type_are_named(kw, match):
    pair = [np.zeros((8, 16), np.uint8)] * 2
    with pytest.raises(ValueError, match=match):
        se.match(*pair, 4, **kw)


@pytest.mark.parametrize("flag", ["lr_check", "fill", "fuse"])
@pytest.mark.parametrize("value", ["no", "false", 1, None])
def test_switches_must_be_booleans(flag, value):
    pair = [np.zeros((8, 16), np.uint8)] * 2
    with pytest.raises(ValueError, match=f"{flag} must be True or False, got {value!r}"):
        se.match(*pair, 4, **{flag: value})


@pytest.mark.parametrize("value", ["no", "Parabola", 1, None])
def test_subpixel_is_a_switch_or_a_fit(value):
    pair = [np.zeros((8, 16), np.uint8)] * 2
    with pytest.raises(ValueError, match=f"subpixel must be True, False or one of 'parabola', 'equiangular', "
                                         f"got {value!r}"):
        se.match(*pair, 4, subpixel=value)


@pytest.mark.parametrize("fit", [True, "parabola", "equiangular"])
def test_subpixel_after_the_check_keeps_the_checked_pixels(rng, fit):
    """The left-right check runs on the integer winners; the subpixel offset only moves the kept ones."""
    right = rng.integers(0, 256, (16, 40, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    left[5:10, 12:20] = rng.integers(0, 256, (5, 8, 3))
    for method in ("box", "sgm"):
        integer = se.match(left, right, 8, method=method, lr_check=True)
        refined = se.match(left, right, 8, method=method, lr_check=True, subpixel=fit)
        np.testing.assert_array_equal(np.isnan(refined), np.isnan(integer))
        assert np.nanmax(np.abs(refined - integer)) <= 0.5


@pytest.mark.parametrize("speckles", [-5, 2.5, "100", True])
def test_speckles_is_named(speckles):
    pair = [np.zeros((8, 16), np.uint8)] * 2
    with pytest.raises(ValueError, match=f"speckles must be a patch size in pixels >= 0 .*got {speckles!r}"):
        se.match(*pair, 4, speckles=speckles)


# ---- the left-right check of a matcher: a second run on the mirrored, swapped pair


@pytest.fixture
def box_matcher():
    """A matcher that is box aggregation of the AD cost with winner-take-all, registered for one test."""
    from stereo_edu import registry

    def matcher(left, right, max_disp, *, radius=2):
        calls.append(left)
        return se.match(left, right, max_disp, method="box", radius=radius)

    calls = []
    registry.register_matcher("box-matcher")(matcher)
    yield calls
    registry.unregister_method("box-matcher")


def test_matcher_lr_check_equals_the_volume_check_inside(rng, box_matcher):
    """Mirrored, the right view's box costs are the left volume's read at x + d: inside the
    image both checks keep and drop the same pixels with the same disparities."""
    right = rng.integers(0, 256, (30, 48, 3), dtype=np.uint8)
    left = right.copy()
    left[:, 8:] = right[:, 4:-4]                        # d = 4 left of column 24, 6 right of it
    left[:, 24:] = right[:, 18:-6]
    by_matcher = se.match(left, right, 10, method="box-matcher", lr_check=True)
    by_volume = se.match(left, right, 10, method="box", radius=2, lr_check=True)
    assert len(box_matcher) == 2 and box_matcher[1].base is None       # the second run got a copy
    np.testing.assert_array_equal(box_matcher[1], right[:, ::-1])
    inner = (slice(3, -3), slice(12, -12))
    np.testing.assert_array_equal(by_matcher[inner], by_volume[inner])
    assert np.isnan(by_matcher[inner]).any() and not np.isnan(by_matcher[inner]).all()   # it drops some


def test_matcher_lr_check_keeps_a_clean_shift_and_is_refused_where_it_runs_already(rng, box_matcher):
    left, right = _shifted_pair(rng, 3, H=20, W=40)
    disp = se.match(left, right, 8, method="box-matcher", lr_check=True)
    np.testing.assert_array_equal(disp[3:-3, 6:-3], 3)
    with pytest.raises(ValueError, match="'best-classical' runs its own left-right check"):
        se.match(left, right, 8, method="best-classical", lr_check=True)
    with pytest.raises(ValueError, match="so subpixel does not apply .lr_check, speckles and fill do"):
        se.match(left, right, 8, method="box-matcher", subpixel=True)


@pytest.mark.parametrize("cost", ["ad", "census", "ad-census"])
def test_cost_volume_outside_mean_is_outside_mean_of_the_cost(rng, cost):
    left, right = rng.random((6, 20, 3)), rng.random((6, 20, 3))
    worst = se.cost_volume(left, right, 9, cost=cost)
    np.testing.assert_array_equal(se.cost_volume(left, right, 9, cost=cost, outside="mean"),
                                  ref_outside_mean(worst))


def test_cost_volume_outside_mean_leaves_a_registered_costs_array_alone(rng):
    """A cost someone registers may hand back an array it keeps: the rule fills a copy of it."""
    from stereo_edu import registry

    kept = rng.random((4, 5, 8)).astype(np.float32)
    before = kept.copy()
    registry.register_cost("kept")(lambda left, right, max_disp: kept)
    try:
        got = se.cost_volume(np.zeros((5, 8)), np.zeros((5, 8)), 4, cost="kept", outside="mean")
    finally:
        registry.unregister_cost("kept")
    np.testing.assert_array_equal(kept, before)
    np.testing.assert_array_equal(got, ref_outside_mean(before))


def test_mei_steps_run_on_the_aggregated_volume_as_mei_refine_does(rng):
    from stereo_edu.ref import mei as ref_mei
    from stereo_edu.ref.disparity import wta_both_views

    right = rng.integers(0, 256, (20, 40, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    steps = ("outliers", "voting", "interpolation")
    got = se.match(left, right, 8, method="box", cost="census", mei=steps, radius=2)
    volume = se.aggregate(se.cost_volume(left, right, 8, cost="census"), left, right, method="box", radius=2)
    want = ref_mei.mei_refine(*wta_both_views(volume), volume, left, adjustment=False, subpixel=False)
    np.testing.assert_array_equal(got, want)
    assert not np.isnan(got).any() and np.all(got[:, 8:] == 3)


def test_a_subpixel_fit_refines_the_map_mei_leaves(rng):
    from stereo_edu.ref.disparity import subpixel

    right = rng.integers(0, 256, (20, 40, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    whole = se.match(left, right, 8, method="box", cost="census", mei=("outliers", "voting"))
    fitted = se.match(left, right, 8, method="box", cost="census", mei=("outliers", "voting"),
                      subpixel="equiangular")
    volume = se.aggregate(se.cost_volume(left, right, 8, cost="census"), left, right, method="box")
    np.testing.assert_array_equal(fitted, subpixel(volume, whole, fit="equiangular"))
    assert np.all(whole == np.round(whole)) and not np.all(fitted == np.round(fitted))


def test_mei_after_the_fused_pass_equals_it_after_the_stages(rng):
    right = rng.integers(0, 256, (20, 40, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    options = dict(cost="ad-census", method="sgm", mei=True, cost_params={"radius": 2})
    np.testing.assert_allclose(se.match(left, right, 8, **options),
                               se.match(left, right, 8, fuse=False, **options), atol=1e-5)


@pytest.mark.parametrize("kw, match", [
    ({"mei": ("voting", "smoothing")}, "mei: unknown step 'smoothing'; the steps are outliers, voting"),
    ({"mei": "voting"}, "mei must be True, False or a sequence of step names"),
    ({"mei": [1]}, "mei must be True, False or a sequence of step names"),
    ({"mei": ("outliers",), "lr_check": True}, "mei detects the outliers itself .* give lr_check=False"),
    ({"mei": True, "subpixel": "parabola"}, "mei's 'subpixel' step is the parabola .* give subpixel=False"),
    ({"method": "opencv-sgbm", "mei": True}, "computes its own cost volume, so mei does not apply"),
])
def test_mei_refuses_what_it_cannot_do(rng, kw, match):
    left = rng.integers(0, 256, (12, 30, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=match):
        se.match(left, left, 4, **{"method": "box", **kw})


def _penalty_file(tmp_path, seed=None):
    """A penalty network saved to a file: untrained (factors of 1), or with seeded random weights."""
    import torch

    from stereo_edu.nn.network.penalties import PenaltyNet, save

    net = PenaltyNet(4)
    if seed is not None:
        torch.manual_seed(seed)
        for p in net.parameters():
            torch.nn.init.normal_(p, 0, 0.5)
    return save(tmp_path / f"penalties_{seed}.pt", net, recipe={}), net


def test_sgm_learned_with_an_untrained_network_is_best_classical_to_the_bit(tmp_path):
    pytest.importorskip("numba")
    path, _ = _penalty_file(tmp_path)
    s = se.load_sample("motorcycle")
    left, right = s.left[:120, :200], s.right[:120, :200]
    np.testing.assert_array_equal(se.match(left, right, 32, method="sgm-learned", checkpoint=path),
                                  se.match(left, right, 32, method="best-classical"))


def test_sgm_learned_runs_the_penalties_of_the_numpy_twin_in_the_best_pipeline(tmp_path):
    pytest.importorskip("numba")
    from stereo_edu.checks import check_pair
    from stereo_edu.pipeline import BEST_CLASSICAL, refine
    from stereo_edu.ref.classical.fused import PIPELINE_SGM, ad_census_sgm_select
    from stereo_edu.ref.network.penalties import penalties

    path, net = _penalty_file(tmp_path, seed=1)
    s = se.load_sample("motorcycle")
    left, right = s.left[100:220, 300:500], s.right[100:220, 300:500]
    factors = penalties({k: v.numpy() for k, v in net.state_dict().items()}, left)
    assert factors.std() > 0.05                                     # the maps differ from pixel to pixel
    refinements = ("speckles", "fill", "median_radius")
    params = {k: v for k, v in BEST_CLASSICAL["params"].items() if k not in refinements}
    params.update(p1=PIPELINE_SGM["p1"] * factors[0], p2=PIPELINE_SGM["p2"] * factors[1])
    disp = ad_census_sgm_select(left, right, 32, **BEST_CLASSICAL["cost_params"], **params)
    want = refine(disp, check_pair(left, right)[0], speckles=100, fill=True, median_radius=9)
    got = se.match(left, right, 32, method="sgm-learned", checkpoint=path)
    assert np.isfinite(got).all()
    # float32 factors in torch against float64 ones here: a tie may fall the other way at a few pixels
    assert (np.abs(got - want) > 1e-3).mean() < 0.002
    assert (np.abs(got - se.match(left, right, 32, method="best-classical")) > 1).mean() > 0.01


def test_sgm_learned_refuses_what_it_cannot_run(tmp_path):
    path, _ = _penalty_file(tmp_path)
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (12, 20), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"needs an RGB left image \(H, W, 3\), got shape \(12, 20\)"):
        se.match(grey, grey, 8, method="sgm-learned", checkpoint=path)
    left = rng.integers(0, 256, (12, 20, 3), dtype=np.uint8)
    with pytest.raises(FileNotFoundError, match="nothing.pt: no such checkpoint"):
        se.match(left, left, 8, method="sgm-learned", checkpoint=tmp_path / "nothing.pt")
    (tmp_path / "other.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="other.pt is not a readable checkpoint"):
        se.match(left, left, 8, method="sgm-learned", checkpoint=tmp_path / "other.pt")
    with pytest.raises(ValueError, match="'sgm-learned' runs its own left-right check"):
        se.match(left, left, 8, method="sgm-learned", checkpoint=path, lr_check=True)
    with pytest.raises(ValueError, match="checkpoint must be the path of a file, got 3"):
        se.match(left, left, 8, method="sgm-learned", checkpoint=3)
