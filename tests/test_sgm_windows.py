"""The learned windows on the best classical pipeline's SGM volume: the volume of the compiled pass,
the identity and slanted windows, the (H, W, D) inference path against the stages, and the refusals."""

from pathlib import Path

import numpy as np
import pytest
import torch

import stereo_edu as se
from stereo_edu.learned import sgm_windows_select
from stereo_edu.nn.images import to_batch
from stereo_edu.nn.network import windows as nn_windows
from stereo_edu.nn.network.model import ModelConfig, StereoNet, save_checkpoint
from stereo_edu.pipeline import BEST_CLASSICAL, select
from stereo_edu.ref.classical import fused
from stereo_edu.ref.classical.aggregate import box
from stereo_edu.ref.classical.sgm import sgm
from stereo_edu.ref.cost import ad_census_volume, outside_mean
from stereo_edu.ref.network import windows as ref_windows
from stereo_edu.ref.network.model import forward
from tests.helpers import randomize, state

WINDOWS = ("box:0", "box:2", "guided:3", "slant:3:0.5", "slant:2:-1")
SMALL = dict(max_disp=12, guidance_width=6, aggregation="two-stream", fusion="sum", proposal_stream="windows",
             windows=WINDOWS, cost="ad-census+sgm")


def _pair(rng, H=24, W=40, shift=3):
    """An 8-bit pair with texture, the left view the right one shifted by ``shift``."""
    right = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return np.roll(right, shift, axis=1), right


def test_the_pipeline_sgm_is_best_classicals():
    p = fused.PIPELINE_SGM
    assert {k: p[k] for k in ("radius", "lambda_census", "lambda_ad")} == BEST_CLASSICAL["cost_params"]
    assert BEST_CLASSICAL["cost"] == "ad-census" and BEST_CLASSICAL["method"] == "sgm"
    assert all(BEST_CLASSICAL["params"][k] == p[k] for k in ("p1", "p2", "adaptive_p2", "outside"))


def test_the_kept_volume_is_sgm_of_the_cost_and_gives_the_passes_disparities(rng):
    left, right = _pair(rng)
    p = fused.PIPELINE_SGM
    cost_args = dict(radius=p["radius"], lambda_census=p["lambda_census"], lambda_ad=p["lambda_ad"])
    sgm_args = dict(p1=p["p1"], p2=p["p2"], adaptive_p2=p["adaptive_p2"])
    volume = fused.ad_census_sgm_volume(left, right, 12, outside="mean", **cost_args, **sgm_args)
    cost = fused.ad_census_8bit(left, right, 12, outside="mean", **cost_args)
    stages = sgm(outside_mean(cost), left, **sgm_args)
    assert volume.shape == (12, 24, 40) and volume.dtype == np.float32
    np.testing.assert_allclose(volume, stages, rtol=0, atol=2e-5)
    hwd = fused.ad_census_sgm_volume(left, right, 12, outside="mean", layout="hwd", **cost_args, **sgm_args)
    np.testing.assert_array_equal(hwd.transpose(2, 0, 1), volume)
    disp, _ = fused.ad_census_sgm(left, right, 12, outside="mean", **cost_args, **sgm_args)
    np.testing.assert_array_equal(volume.argmin(axis=0), disp)
    with pytest.raises(ValueError, match="layout must be 'dhw' or 'hwd', got 'whd'"):
        fused.ad_census_sgm_volume(left, right, 12, layout="whd")


def test_the_sgm_cost_lies_in_0_1_by_either_route(rng):
    left, right = (im / np.float32(255) for im in _pair(rng))
    p = fused.PIPELINE_SGM
    sgm_args = dict(p1=p["p1"], p2=p["p2"], adaptive_p2=p["adaptive_p2"])
    fast = fused.pipeline_sgm_cost(left, right, 12)                         # 8-bit float32: the pass
    l64, r64 = left.astype(np.float64), right.astype(np.float64)
    slow = fused.pipeline_sgm_cost(l64, r64, 12)                           # float64: the stages
    assert fast.dtype == np.float32 and slow.dtype == np.float64
    for volume in (fast, slow):
        assert 0 <= volume.min() and volume.max() <= 1
    cost = ad_census_volume(l64, r64, 12, p["radius"], p["lambda_census"], p["lambda_ad"])
    stages = sgm(outside_mean(cost), l64, **sgm_args) / (1 + p["p2"])
    np.testing.assert_allclose(slow, stages, rtol=0, atol=1e-12)
    passed = fused.ad_census_sgm_volume(left, right, 12, radius=p["radius"], lambda_census=p["lambda_census"],
                                        lambda_ad=p["lambda_ad"], outside="mean", **sgm_args)
    np.testing.assert_allclose(fast, passed / np.float32(1 + p["p2"]), rtol=1e-6, atol=0)
    hwd = fused.pipeline_sgm_cost(left, right, 12, layout="hwd")
    np.testing.assert_array_equal(hwd.transpose(2, 0, 1), fast)


# ---- the identity and the slanted windows


def test_box_0_is_the_cost_itself(rng):
    cost = rng.random((5, 9, 11))
    P = ref_windows.window_proposals(cost, np.zeros((9, 11, 3)), ["box:0"])
    np.testing.assert_array_equal(P[0], cost)
    P = nn_windows.window_proposals(torch.from_numpy(cost)[None], torch.zeros(1, 3, 9, 11), ["box:0"])
    np.testing.assert_array_equal(P[0, 0].numpy(), cost)


def test_a_level_slant_is_the_box_and_a_constant_stays_constant(rng):
    cost = rng.random((6, 10, 13))
    np.testing.assert_allclose(ref_windows.slant(cost, 2, 0.0), box(cost, radius=2), rtol=0, atol=1e-12)
    flat = np.full((6, 10, 13), 0.3)
    np.testing.assert_allclose(ref_windows.slant(flat, 3, 0.7), 0.3, rtol=0, atol=1e-12)


def test_the_slant_follows_a_slanted_surface_where_the_box_does_not():
    D, H, W = 24, 16, 12
    cost = np.ones((D, H, W))
    for y in range(H):
        cost[4 + y, y] = 0.0                                 # the truth grows by one pixel a row
    cost[:, 8] = 0.5                                         # row 8 itself says nothing
    assert (ref_windows.slant(cost, 3, 1.0)[:, 8].argmin(axis=0) == 12).all()
    assert not (box(cost, radius=3)[:, 8].argmin(axis=0) == 12).all()


def test_slant_numpy_equals_torch_and_has_gradients(rng):
    cost = rng.random((7, 9, 11))
    out = nn_windows.slant(torch.from_numpy(cost)[None], 3, -0.7)[0].numpy()
    np.testing.assert_allclose(out, ref_windows.slant(cost, 3, -0.7), rtol=1e-12, atol=1e-12)
    x = torch.rand(1, 4, 5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: nn_windows.slant(c, 2, 0.5), (x,))


@pytest.mark.parametrize("D", [9, 140])                       # > 128 channels: OpenCV in parts
def test_the_hwd_proposals_equal_the_references(rng, D):
    cost = rng.random((14, 20, D)).astype(np.float32)
    image = rng.random((14, 20, 3))
    P = ref_windows.proposals_hwd(cost, image, WINDOWS)
    R = ref_windows.window_proposals(np.ascontiguousarray(cost.transpose(2, 0, 1)), image, WINDOWS)
    assert P.shape == (len(WINDOWS), 14, 20, D)
    np.testing.assert_allclose(P.transpose(0, 3, 1, 2), R, rtol=0, atol=2e-6)


@pytest.mark.parametrize("compiled", [True, False])
def test_the_compiled_confidence_and_fusion_equal_the_references(rng, monkeypatch, compiled):
    if not compiled:
        monkeypatch.setattr("stereo_edu.ref.impl.available", lambda: False)
    P = rng.random((3, 8, 10, 9)).astype(np.float32)                            # (G, H, W, D)
    weights = rng.dirichlet(np.ones(3), size=(8, 10)).transpose(2, 0, 1).astype(np.float32)
    dhw = np.ascontiguousarray(P.transpose(0, 3, 1, 2))                         # (G, D, H, W)
    np.testing.assert_allclose(ref_windows.confidence_hwd(P), ref_windows.confidence(dhw), rtol=0, atol=1e-5)
    fused_cost = (weights[:, None] * dhw).sum(axis=0)
    disp, disp_right, offset = ref_windows.fuse_wta_hwd(P, weights, "equiangular")
    expected = select(fused_cost, subpixel="equiangular")
    np.testing.assert_allclose(disp + offset, expected, rtol=0, atol=1e-4)
    checked = select(fused_cost, lr_check=True)
    np.testing.assert_array_equal(np.isnan(se.ref.disparity.lr_check(disp, disp_right)), np.isnan(checked))


# ---- the network and the method


def test_the_model_numpy_equals_torch_float64(rng):
    cfg = ModelConfig(**SMALL)
    net = randomize(StereoNet(cfg).double(), rng)
    left, right = (im.astype(np.float64) / 255 for im in _pair(rng))
    with torch.no_grad():
        expected = net(to_batch(left, dtype=torch.float64), to_batch(right, dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(forward(state(net), cfg, left, right), expected, rtol=1e-7, atol=1e-9)


@pytest.fixture
def checkpoint(tmp_path, rng):
    torch.manual_seed(0)
    net = StereoNet(ModelConfig(**SMALL))
    with torch.no_grad():
        net.aggregation.guidance.conv3.weight.mul_(20)       # far from uniform weights: the test has teeth
    return save_checkpoint(tmp_path / "sgm.pt", net)


def test_the_hwd_path_equals_the_stages(checkpoint, rng):
    from stereo_edu.nn.network.model import load_checkpoint

    left, right = _pair(rng, H=30, W=48)
    net = load_checkpoint(checkpoint)[0].eval()
    with torch.no_grad():
        aggregated = net(to_batch(left), to_batch(right), return_volumes=True)["aggregated"][0].numpy()
    for lr_check in (False, True):
        expected = select(aggregated, subpixel="equiangular", lr_check=lr_check)
        disp = sgm_windows_select(left, right, 12, checkpoint=checkpoint, lr_check=lr_check)
        assert disp.dtype == np.float32
        np.testing.assert_array_equal(np.isnan(disp), np.isnan(expected))
        close = np.abs(disp - expected)[~np.isnan(expected)] < 1e-3
        assert close.mean() > 0.995
    both = sgm_windows_select(left, right, 12, checkpoint=checkpoint, lr_check=True, sgm_check=True)
    sgm_only = fused.ad_census_sgm_select(left, right, 12, lr_check=True, **fused.PIPELINE_SGM)
    expected = np.where(np.isnan(sgm_only), np.nan, sgm_windows_select(left, right, 12, checkpoint=checkpoint,
                                                                        lr_check=True))
    np.testing.assert_array_equal(both, expected)
    dense = se.match(left, right, 12, method="sgm+two-stream", checkpoint=checkpoint)
    np.testing.assert_array_equal(dense, sgm_windows_select(left, right, 12, checkpoint=checkpoint))


def test_a_shift_by_k_gives_k(checkpoint, rng):
    left, right = _pair(rng, H=30, W=48, shift=4)
    disp = sgm_windows_select(left, right, 12, checkpoint=checkpoint)
    assert np.abs(disp[4:-4, 8:-4] - 4).max() < 0.5


def test_refusals(tmp_path, checkpoint, rng):
    left, right = _pair(rng)
    census = save_checkpoint(tmp_path / "c.pt", StereoNet(ModelConfig(**{**SMALL, "cost": "census"})))
    with pytest.raises(ValueError, match="trained on the 'ad-census\\+sgm' cost.*cost='census'"):
        sgm_windows_select(left, right, 12, checkpoint=census)
    paper = save_checkpoint(tmp_path / "p.pt", StereoNet(ModelConfig(max_disp=12, fusion="sum",
                                                                     cost="ad-census+sgm", proposals=2)))
    with pytest.raises(ValueError, match="proposal_stream='windows'.*got proposal_stream='paper'"):
        sgm_windows_select(left, right, 12, checkpoint=paper)
    with pytest.raises(ValueError, match="needs RGB images"):
        sgm_windows_select(left[..., 0], right[..., 0], 12, checkpoint=checkpoint)
    with pytest.raises(ValueError, match="lr_check must be True or False"):
        sgm_windows_select(left, right, 12, checkpoint=checkpoint, lr_check="yes")
    with pytest.raises(ValueError, match="max_disp"):
        sgm_windows_select(left, right, 41, checkpoint=checkpoint)
    with pytest.raises(ValueError, match="cost must be a float32 \\(H, W, D\\) array"):
        ref_windows.proposals_hwd(np.zeros((4, 5, 6)), np.zeros((4, 5, 3)))


@pytest.mark.parametrize("spec", ["slant:4", "slant:4:9", "slant:0:1", "slant:2:nan", "guided:0", "box:-1"])
def test_bad_windows(spec):
    with pytest.raises(ValueError, match="windows must be 'box:R' \\(R >= 0\\), 'guided:R' \\(R >= 1\\) "
                                         "or 'slant:R:G'"):
        ModelConfig(**{**SMALL, "windows": [spec]})


def test_the_references_path_of_the_torch_proposals_equals_the_torch_twins(rng):
    cost = torch.from_numpy(rng.random((2, 9, 14, 20)).astype(np.float32))
    image = torch.from_numpy(rng.random((2, 3, 14, 20)).astype(np.float32))
    by_references = nn_windows.window_proposals(cost, image, WINDOWS)          # float32, no gradient
    by_torch = nn_windows.window_proposals(cost.double(), image.double(), WINDOWS)
    np.testing.assert_allclose(by_references.numpy(), by_torch.numpy(), rtol=0, atol=2e-6)


# ---- the choice loss


def test_choice_loss_numpy_equals_torch_and_moves_weight_to_the_right_window(rng):
    P = rng.random((2, 3, 6, 7, 8))                                             # (B, G, D, H, W)
    logits = torch.from_numpy(rng.normal(size=(2, 3, 7, 8))).requires_grad_()
    gt = torch.from_numpy(rng.uniform(0, 6, (2, 7, 8)))
    gt[0, 0, 0] = float("nan")
    weights = torch.softmax(logits, dim=1)
    loss = nn_windows.choice_loss(torch.from_numpy(P), weights, gt)
    numpy = [ref_windows.choice_loss(P[b], weights[b].detach().numpy(), gt[b].numpy()) for b in range(2)]
    informative = [((np.abs(P[b].argmin(axis=1) - gt[b].numpy()) < 1).any(0)
                    & ~(np.abs(P[b].argmin(axis=1) - gt[b].numpy()) < 1).all(0)).sum() for b in range(2)]
    assert loss.item() == pytest.approx(np.average(numpy, weights=informative), rel=1e-12)
    loss.backward()
    right = torch.from_numpy(np.abs(P.argmin(axis=2) - gt.numpy()[:, None]) < 1)
    step = logits.detach() - 10 * logits.grad
    assert (torch.softmax(step, 1) * right).sum(1).mean() > (weights.detach() * right).sum(1).mean()


def test_choice_loss_is_zero_without_an_informative_pixel():
    P = torch.zeros(1, 2, 4, 3, 3)                                              # every winner is d = 0
    weights = torch.full((1, 2, 3, 3), 0.5, requires_grad=True)
    loss = nn_windows.choice_loss(P, weights, torch.zeros(1, 3, 3))
    loss.backward()
    assert loss.item() == 0 and weights.grad.abs().max() == 0
    assert ref_windows.choice_loss(P[0].numpy(), weights[0].detach().numpy(), np.zeros((3, 3))) == 0.0


def test_choice_loss_refusals():
    from stereo_edu.train import TrainConfig

    with pytest.raises(ValueError, match="proposals must be a \\(B, G, D, H, W\\) tensor"):
        nn_windows.choice_loss(torch.zeros(2, 4, 3, 3), torch.zeros(1, 2, 3, 3), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="guidance must be a \\(B, G, H, W\\) = \\(1, 2, 3, 3\\) tensor"):
        nn_windows.choice_loss(torch.zeros(1, 2, 4, 3, 3), torch.zeros(1, 3, 3, 3), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="disp_gt must have shape"):
        ref_windows.choice_loss(np.zeros((2, 4, 3, 3)), np.zeros((2, 3, 3)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="loss='choice' trains the choice among fixed windows"):
        TrainConfig(loss="choice")


def test_a_run_with_the_choice_loss_on_sgms_volume(tmp_path):
    from stereo_edu.nn.network.model import load_checkpoint
    from stereo_edu.train import TrainConfig, train

    cfg = TrainConfig(steps=3, crop=(32, 64), max_disp=16, cost="ad-census+sgm", fusion="sum",
                      proposal_stream="windows", windows=["box:0", "box:2", "slant:2:1"],
                      soft_argmin_radius=2,
                      loss="choice", optimizer="adam", lr=1e-2, val_every=0, val_pairs=1, val_size=(32, 64),
                      val_motorcycle=False)
    train(cfg, tmp_path / "one", progress=False, stop_after=1)                  # the same run, cut at step 1
    after_one, _ = load_checkpoint(tmp_path / "one" / "checkpoint.pt")
    result = train(cfg, tmp_path / "run", progress=False)
    model, _ = load_checkpoint(result["model"])
    assert model.config.cost == "ad-census+sgm" and model.config.windows == ("box:0", "box:2", "slant:2:1")
    assert all(np.isfinite(row["loss"]) for row in result["history"])
    one, three = state(after_one), state(model)
    assert any(not np.allclose(one[k], three[k]) for k in one if k.startswith("aggregation.guidance."))


# ---- the shipped network and the figures the documents quote


ROOT = Path(__file__).resolve().parents[1]
CARD_ROWS = {("tuning", "`learned_pipeline`"): ("tune", "learned"),
             ("tuning", "`best-classical`"): ("tune", "best-classical"),
             ("held back", "`learned_pipeline`"): ("held", "learned"),
             ("held back", "`best-classical`"): ("held", "best-classical")}


def _table_rows(text: str, first: str) -> list[list[str]]:
    return [[c.strip().strip("*") for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith(f"| {first}")]


def test_the_model_card_holds_the_scores_of_its_json():
    import json

    scores = json.loads((ROOT / "data" / "checkpoints" / "sgm_windows.json").read_text())
    card = (ROOT / "data" / "checkpoints" / "README.md").read_text()
    start = card.index("## `sgm_windows.pt`")
    section = card[start:card.index("\n## ", start)]
    seen = 0
    for row in _table_rows(section, "tuning") + _table_rows(section, "held back"):
        if (row[0], row[1]) not in CARD_ROWS:
            continue
        part, method = CARD_ROWS[row[0], row[1]]
        columns = [("eth3d", "bad1"), ("middlebury", "bad2"), ("kitti", "d1")]
        for cell, (dataset, metric) in zip(row[2:], columns, strict=True):
            value, ratio = cell.replace("*", "").replace("(", "").replace(")", "").split()
            entry = scores[part][method]
            assert float(value) == round(entry["scores"][dataset][metric], 2)
            assert float(ratio) == round(entry["ratio"][dataset], 3)
        seen += 1
    assert seen == 4


def test_the_shipped_network_is_the_recipes_and_scores_tsukuba_as_its_row():
    import json
    import sys

    from stereo_edu.data.samples import iter_dataset
    from stereo_edu.learned import SGM_CHECKPOINT
    from stereo_edu.nn.network.model import load_checkpoint
    from stereo_edu.pipeline import learned_pipeline

    sys.path.insert(0, str(ROOT / "bench"))
    from tune_learned import RECIPE

    model, ckpt = load_checkpoint(SGM_CHECKPOINT)
    train = ckpt["extra"]["train"]
    for key, value in RECIPE.items():
        assert train[key] == (list(value) if isinstance(value, tuple) else value), key
    assert model.config.cost == "ad-census+sgm" and model.config.proposal_stream == "windows"
    pair = next(s for s in iter_dataset(ROOT / "data" / "samples") if s.name == "middlebury2001/tsukuba")
    rows = json.loads((ROOT / "data" / "checkpoints" / "best_pipelines.json").read_text())
    row = next(r for r in rows if r["pair"] == pair.name and r["method"] == "sgm+two-stream pipeline")
    disp = learned_pipeline(pair.left, pair.right, pair.max_disp)
    assert round(se.evaluate(disp, pair.disp_gt, valid=pair.valid)["bad2"], 2) == row["value"]
