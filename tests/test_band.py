"""best-learned's band network (stereo_edu.nn.network.band), its NumPy twin and features
(ref.network.band), and the pipeline that runs them (stereo_edu.pipeline.best_learned)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import stereo_edu as se
from stereo_edu.data.synthetic import make_pair
from stereo_edu.nn.network.band import BandNet, load, save
from stereo_edu.pipeline import best_classical_band
from stereo_edu.ref.network import band as ref
from tests.helpers import check_pool_search_scores, state


def _net(seed=0, width=6, dtype=torch.float64) -> BandNet:
    torch.manual_seed(seed)
    net = BandNet(width).to(dtype)
    for p in net.parameters():
        torch.nn.init.normal_(p, 0, 0.3)
    return net


def _features(rng, H, W):
    return rng.random((ref.CHANNELS, H, W))


@pytest.mark.parametrize("shape", [(16, 32), (17, 23), (9, 5), (1, 1)])
def test_torch_equals_the_numpy_twin_in_float64(shape):
    net = _net()
    x = _features(np.random.default_rng(1), *shape)
    out = net(torch.from_numpy(x)[None])[0].detach().numpy()
    np.testing.assert_allclose(out, ref.band_net(state(net), x), rtol=1e-12, atol=1e-14)


def test_float32_agrees_loosely():
    net = _net(2, dtype=torch.float32)
    x = _features(np.random.default_rng(2), 20, 31).astype(np.float32)
    out = net(torch.from_numpy(x)[None])[0].detach().numpy()
    np.testing.assert_allclose(out, ref.band_net(state(net), x), rtol=1e-4, atol=1e-5)


def test_an_untrained_network_corrects_nothing_and_any_stays_within_its_range():
    x = torch.rand(2, ref.CHANNELS, 13, 18)
    assert torch.equal(BandNet()(x), torch.zeros(2, 13, 18))
    out = _net(3, dtype=torch.float32)(x * 50)
    assert out.abs().max() <= ref.RANGE and out.abs().max() > 0.5


def test_gradients_reach_every_parameter():
    net = _net(5, dtype=torch.float64)
    net(torch.rand(1, ref.CHANNELS, 12, 16, dtype=torch.float64)).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())


def test_the_band_is_the_volume_around_the_rounded_answer_clipped_at_its_ends(rng):
    volume = rng.random((6, 4, 5))
    disp = rng.uniform(-1, 7, (4, 5))
    band = ref.gather_band(volume, disp, radius=2)
    for k in range(5):
        for y in range(4):
            for x in range(5):
                d = int(np.clip(np.rint(disp[y, x]) + k - 2, 0, 5))
                assert band[k, y, x] == volume[d, y, x]


@pytest.mark.parametrize("size", [1, 3, 5, 11])
def test_the_box_mean_is_the_mean_of_the_window_inside_the_map(rng, size):
    x = rng.random((7, 9))
    r = size // 2
    want = np.array([[x[max(0, i - r):i + r + 1, max(0, j - r):j + r + 1].mean() for j in range(9)]
                     for i in range(7)])
    np.testing.assert_allclose(ref.box_mean(x, size), want, rtol=1e-12)


def test_the_features_of_a_flat_answer_on_a_constant_band(rng):
    H, W = 9, 12
    disp = np.full((H, W), 7.25)
    band = np.full((2 * ref.RADIUS + 1, H, W), 0.4)
    holes = np.zeros((H, W), bool)
    holes[2, 3] = True
    x = ref.features(disp, holes, band, np.full((H, W, 3), 128, np.uint8))
    assert x.shape == (ref.CHANNELS, H, W) and x.dtype == np.float32
    n = 2 * ref.RADIUS + 1
    assert not x[:n].any()                                   # the band less its smallest cost
    np.testing.assert_allclose(x[n], 0.25, rtol=1e-6)         # the subpixel part
    assert np.abs(x[n + 1:n + 4]).max() < 1e-6               # no deviation, no gradient
    assert x[n + 4].sum() == 1 and x[n + 4, 2, 3] == 1


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="disp must be dense"):
        ref.gather_band(np.zeros((3, 2, 2)), np.array([[0.0, np.nan], [1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"volume must be \(D, H, W\)"):
        ref.gather_band(np.zeros((3, 2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="band must be"):
        ref.features(np.zeros((4, 5)), np.zeros((4, 5), bool), np.zeros((3, 4, 5)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="left must be 5x4"):
        ref.features(np.zeros((4, 5)), np.zeros((4, 5), bool), np.zeros((7, 4, 5)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="features of features"):
        ref.band_net(state(_net()), np.zeros((3, 4, 5)))
    with pytest.raises(ValueError, match=r"x must be \(B, 12, H, W\)"):
        BandNet()(torch.zeros(1, 3, 4, 5))


def test_save_and_load_round_trip_and_refuse_what_is_not_theirs(tmp_path):
    net = _net(6, dtype=torch.float32)
    path = save(tmp_path / "band.pt", net, recipe={"steps": 3})
    back, info = load(path)
    x = torch.rand(1, ref.CHANNELS, 6, 7)
    assert torch.equal(back(x), net.eval()(x)) and info["recipe"] == {"steps": 3} and info["width"] == 6
    with pytest.raises(FileExistsError, match="exists"):
        save(path, net, recipe={})
    torch.save({"kind": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a 'band-net' checkpoint"):
        load(tmp_path / "other.pt")
    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load(tmp_path / "cut.pt")
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "none.pt")


@pytest.fixture(scope="module")
def pair():
    return make_pair(11, size=(48, 96), max_disp=16)


def test_the_band_pass_gives_best_classical_to_the_bit(pair):
    parts = best_classical_band(pair.left, pair.right, 16)
    want = se.match(pair.left, pair.right, 16, method="best-classical")
    np.testing.assert_array_equal(parts["disp"], want)
    preset = se.pipeline.BEST_CLASSICAL
    cost = se.cost_volume(pair.left, pair.right, 16, cost="ad-census", outside="mean",
                          **preset["cost_params"])
    volume = se.aggregate(cost, pair.left, method="sgm",
                          **{k: preset["params"][k] for k in ("p1", "p2", "adaptive_p2")})
    np.testing.assert_allclose(parts["band"], ref.gather_band(volume, want), rtol=1e-5, atol=1e-6)
    assert parts["holes"].any() and not parts["holes"].all()


def test_best_learned_with_an_untrained_network_is_best_classical(tmp_path, pair):
    path = save(tmp_path / "zero.pt", BandNet(4), recipe={})
    got = se.match(pair.left, pair.right, 16, method="best-learned", checkpoint=path)
    base = se.match(pair.left, pair.right, 16, method="best-classical")
    np.testing.assert_array_equal(got, base)
    moved = save(tmp_path / "moved.pt", _net(7, width=4, dtype=torch.float32), recipe={})
    out = se.match(pair.left, pair.right, 16, method="best-learned", checkpoint=moved)
    assert 0 < np.abs(out - base).max() <= ref.RANGE + 1e-6


def test_on_a_pair_that_is_not_8_bit_the_stages_run_one_by_one_and_still_give_best_classical(tmp_path, pair):
    rng = np.random.default_rng(12)
    left, right = (np.clip(im / 255 + rng.normal(0, 1e-3, im.shape), 0, 1) for im in (pair.left, pair.right))
    zero = save(tmp_path / "zero.pt", BandNet(4), recipe={})
    got = se.match(left, right, 16, method="best-learned", checkpoint=zero)
    np.testing.assert_array_equal(got, se.match(left, right, 16, method="best-classical"))
    parts = best_classical_band(left, right, 16)
    assert parts["band"].shape == (2 * ref.RADIUS + 1, *got.shape) and np.isfinite(parts["band"]).all()


def test_best_learned_refuses_what_the_pipeline_refuses(pair):
    with pytest.raises(ValueError, match="max_disp"):
        se.match(pair.left, pair.right, 500, method="best-learned")
    with pytest.raises(ValueError, match="runs its own left-right check"):
        se.match(pair.left, pair.right, 16, method="best-learned", lr_check=True)
    with pytest.raises(ValueError, match="checkpoint must be the path of a file"):
        se.match(pair.left, pair.right, 16, method="best-learned", checkpoint=3)


# ---- the shipped network of best-learned (data/checkpoints/band.pt) and its files ----

def _shipped():
    from stereo_edu.learned import BAND_CHECKPOINT

    if not BAND_CHECKPOINT.is_file():
        pytest.skip("no shipped band network in this checkout")
    return BAND_CHECKPOINT


def _json(name):
    import json

    from tests.helpers import ROOT

    return json.loads((ROOT / "data" / "checkpoints" / name).read_text())


def test_the_shipped_network_loads_with_weights_only_and_holds_the_run_that_made_it(monkeypatch):
    import sys

    from tests.helpers import ROOT, check_shipped_small_network

    sys.path.insert(0, str(ROOT / "bench"))
    from learn_band import RECIPE

    info = check_shipped_small_network(_shipped(), load, RECIPE, monkeypatch)
    assert float(info["rows"][-1]["loss"]) < float(info["rows"][-1]["loss_before"])   # it corrects its crops


def test_the_pool_search_scores_the_shipped_network_by_its_recipe():
    path = _shipped()
    report = _json("band.json")
    assert report["command"] == "python bench/tune_learned.py --band data/checkpoints/band.pt"
    assert report["recipe"] == json_round_trip(load(path)[1]["recipe"])
    assert report["split"] == _json("sgm_penalties.json")["split"]        # the split of every pool search
    check_pool_search_scores(report)
    held = report["held"]
    ratios = held["learned"]["ratio"]
    assert all(ratios[d] < held["best-classical"]["ratio"][d] for d in ("eth3d", "middlebury", "kitti"))


def json_round_trip(value):
    import json

    return json.loads(json.dumps(value))


def test_a_held_back_score_of_the_pool_search_is_recomputed_where_the_pool_is_present():
    from pathlib import Path

    from stereo_edu.data.samples import dataset_pairs
    from tests.helpers import ROOT

    _shipped()
    pool = ROOT.parent / "shared" / "real-train" / "eth3d"
    if not pool.is_dir():
        pytest.skip("no training pool beside the project")
    report = _json("band.json")
    names = report["split"]["eth3d"]["held"]
    name = names[-1]
    s = {Path(n).name: load_pair for n, load_pair in dataset_pairs(pool)}[name]()
    disp = se.match(s.left, s.right, 64, method="best-learned")
    want = report["held"]["learned"]["scores"]["eth3d"]["per_pair"][names.index(name)]
    assert se.evaluate(disp, s.disp_gt, valid=s.valid)["bad1"] == pytest.approx(want, abs=1e-9)


def test_the_bench_rows_of_best_learned_hold():
    from stereo_edu.data.samples import iter_dataset
    from tests.helpers import ROOT

    _shipped()
    rows = _json("best_pipelines.json")
    pair = next(s for s in iter_dataset(ROOT / "data" / "samples") if s.name == "middlebury2001/tsukuba")
    row = next(r for r in rows if r["pair"] == pair.name and r["method"] == "best-learned")
    disp = se.match(pair.left, pair.right, pair.max_disp, method="best-learned")
    assert round(se.evaluate(disp, pair.disp_gt, valid=pair.valid)["bad2"], 2) == row["value"]
    motorcycle = next(r for r in rows if r["pair"] == "motorcycle" and r["method"] == "best-learned")
    assert motorcycle["cold_seconds"] is not None and motorcycle["over_best_classical"] > 0


def test_the_model_card_holds_the_scores_of_its_json():
    from tests.helpers import card_score_rows

    assert card_score_rows("## `band.pt`", _json("band.json"), "`best-learned`") == 4
