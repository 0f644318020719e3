"""The penalty network (stereo_edu.nn.network.penalties) and its NumPy twin (ref.network.penalties)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_edu.checks import as_image
from stereo_edu.nn.network.penalties import SCALE_RANGE, PenaltyNet, load, save
from stereo_edu.ref.network import penalties as ref
from tests.helpers import check_pool_search_scores, state


def _net(seed=0, width=6, dtype=torch.float64) -> PenaltyNet:
    torch.manual_seed(seed)
    net = PenaltyNet(width).to(dtype)
    for p in net.parameters():
        torch.nn.init.normal_(p, 0, 0.3)
    return net


@pytest.mark.parametrize("shape", [(16, 32), (17, 23), (9, 5), (1, 1)])
def test_torch_equals_the_numpy_twin_in_float64(shape):
    net = _net()
    image = as_image(np.random.default_rng(1).integers(0, 256, (*shape, 3)).astype(np.uint8), "image")
    out = net(torch.from_numpy(image.transpose(2, 0, 1).copy()).double()[None])[0].detach().numpy()
    np.testing.assert_allclose(out, ref.penalties(state(net), image), rtol=1e-12, atol=0)


def test_float32_agrees_loosely():
    net = _net(2, dtype=torch.float32)
    image = np.random.default_rng(2).random((20, 31, 3)).astype(np.float32)
    out = net(torch.from_numpy(image.transpose(2, 0, 1).copy())[None])[0].detach().numpy()
    np.testing.assert_allclose(out, ref.penalties(state(net), image), rtol=1e-5, atol=0)


def test_an_untrained_network_leaves_the_hand_tuned_penalties_and_any_stays_within_its_range():
    image = torch.rand(2, 3, 13, 18)
    assert torch.equal(PenaltyNet()(image), torch.ones(2, 2, 13, 18))
    out = _net(3, dtype=torch.float32)(image * 50)
    assert out.min() >= np.exp(-SCALE_RANGE) and out.max() <= np.exp(SCALE_RANGE)


def test_the_pool_and_the_upsampling_equal_torch():
    x = np.random.default_rng(4).random((2, 7, 9))
    pooled = torch.nn.functional.avg_pool2d(torch.from_numpy(x)[None], 2, ceil_mode=True)[0].numpy()
    np.testing.assert_allclose(ref.mean_pool2(x), pooled, rtol=1e-12)
    up = torch.nn.functional.interpolate(torch.from_numpy(x)[None], size=(15, 20), mode="bilinear",
                                         align_corners=False)[0].numpy()
    np.testing.assert_allclose(ref.upsample(x, (15, 20)), up, rtol=1e-12)


def test_gradients_reach_every_parameter():
    net = _net(5, dtype=torch.float64)
    net(torch.rand(1, 3, 12, 16, dtype=torch.float64)).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())


def test_save_and_load_round_trip_and_refuse_what_is_not_theirs(tmp_path):
    net = _net(6, dtype=torch.float32)
    path = save(tmp_path / "p.pt", net, recipe={"steps": 3})
    back, info = load(path)
    image = torch.rand(1, 3, 10, 12)
    assert torch.equal(back(image), net(image)) and info["recipe"] == {"steps": 3}
    with pytest.raises(FileExistsError, match="exists: give another path"):
        save(path, net, recipe={})
    (tmp_path / "bad.pt").write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="bad.pt is not a readable checkpoint"):
        load(tmp_path / "bad.pt")
    torch.save({"kind": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a 'sgm-penalties' checkpoint"):
        load(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load(tmp_path / "none.pt")


@pytest.mark.parametrize("image, match", [
    (np.zeros((5, 6)), r"image must be an RGB image \(H, W, 3\), got shape \(5, 6\)"),
    (np.zeros((5, 6, 1)), r"image must be an RGB image \(H, W, 3\), got shape \(5, 6, 1\)"),
])
def test_the_twin_refuses_images_that_are_not_rgb(image, match):
    with pytest.raises(ValueError, match=match):
        ref.penalties(state(_net()), image)


def test_the_network_refuses_images_that_are_not_rgb_tensors():
    with pytest.raises(ValueError, match=r"image must have shape \(B, 3, H, W\) \(RGB\)"):
        PenaltyNet()(torch.zeros(1, 1, 4, 4))


# ---- the shipped network of sgm-learned (data/checkpoints/sgm_penalties.pt) and its files ----

def _shipped():
    from stereo_edu.learned import PENALTIES_CHECKPOINT

    if not PENALTIES_CHECKPOINT.is_file():
        pytest.skip("no shipped penalty network in this checkout")
    return PENALTIES_CHECKPOINT


def test_the_shipped_network_loads_with_weights_only_and_holds_the_run_that_made_it(monkeypatch):
    import sys

    from tests.helpers import ROOT, check_shipped_small_network

    sys.path.insert(0, str(ROOT / "bench"))
    from learn_penalties import RECIPE

    check_shipped_small_network(_shipped(), load, RECIPE, monkeypatch)


def test_the_bench_rows_of_sgm_learned_hold():
    import json

    from stereo_edu.data.samples import iter_dataset
    from tests.helpers import ROOT

    _shipped()
    rows = json.loads((ROOT / "data" / "checkpoints" / "best_pipelines.json").read_text())
    pair = next(s for s in iter_dataset(ROOT / "data" / "samples") if s.name == "middlebury2001/tsukuba")
    row = next(r for r in rows if r["pair"] == pair.name and r["method"] == "sgm-learned")
    import stereo_edu as se

    disp = se.match(pair.left, pair.right, pair.max_disp, method="sgm-learned")
    assert round(se.evaluate(disp, pair.disp_gt, valid=pair.valid)["bad2"], 2) == row["value"]


def test_the_pool_search_scores_the_shipped_network_by_its_recipe():
    import json

    from tests.helpers import ROOT

    path = _shipped()
    report = json.loads((ROOT / "data" / "checkpoints" / "sgm_penalties.json").read_text())
    assert report["command"] == "python bench/tune_learned.py --penalties data/checkpoints/sgm_penalties.pt"
    assert report["recipe"] == json.loads(json.dumps(load(path)[1]["recipe"]))
    check_pool_search_scores(report)


def test_a_held_back_score_of_the_pool_search_is_recomputed_where_the_pool_is_present():
    import json

    import stereo_edu as se
    from stereo_edu.data.samples import dataset_pairs
    from tests.helpers import ROOT

    _shipped()
    pool = ROOT.parent / "shared" / "real-train" / "eth3d"
    if not pool.is_dir():
        pytest.skip("no training pool beside the project")
    report = json.loads((ROOT / "data" / "checkpoints" / "sgm_penalties.json").read_text())
    names = report["split"]["eth3d"]["held"]
    name = names[-1]
    from pathlib import Path

    load_pair = {Path(n).name: load for n, load in dataset_pairs(pool)}[name]
    s = load_pair()
    disp = se.match(s.left, s.right, 64, method="sgm-learned")
    want = report["held"]["learned"]["scores"]["eth3d"]["per_pair"][names.index(name)]
    assert se.evaluate(disp, s.disp_gt, valid=s.valid)["bad1"] == pytest.approx(want, abs=1e-9)


def test_the_model_card_holds_the_scores_of_its_json():
    import json

    from tests.helpers import ROOT, card_score_rows

    scores = json.loads((ROOT / "data" / "checkpoints" / "sgm_penalties.json").read_text())
    assert card_score_rows("## `sgm_penalties.pt`", scores, "`sgm-learned`") == 4
