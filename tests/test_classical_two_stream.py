"""The two-stream aggregation learned on a classical cost (config.cost "ad" / "census" / "ad-census")."""

import math

import numpy as np
import pytest
import torch

import stereo_edu as se
from stereo_edu.nn.network.model import ModelConfig, StereoNet, load_checkpoint, save_checkpoint
from stereo_edu.nn.network.two_stream import TwoStream
from stereo_edu.ref.network.model import (
    INITIAL_COST_SCALE,
    NETWORK_AGGREGATIONS,
    NETWORK_COSTS,
    TWO_STREAM_MODES,
    forward,
)
from tests.helpers import as_batch, assert_runs_the_network, one_training_step, state

SMALL = dict(proposals=4, guidance_width=8, max_disp=8)


def _net(config: ModelConfig, seed: int = 0, dtype=torch.float64) -> StereoNet:
    """Random weights in eval mode; the proposals' last layer scaled so that the disparity varies."""
    torch.manual_seed(seed)
    net = StereoNet(config).to(dtype).eval()
    if net.aggregation is not None and hasattr(net.aggregation, "proposal"):
        with torch.no_grad():
            net.aggregation.proposal.conv_g.weight.mul_(10)
    return net


def _pair(rng, H=24, W=40):
    """A random float64 pair, exact in float32 (the NumPy guided filter's guide is float32)."""
    return [rng.random((H, W, 3)).astype(np.float32).astype(np.float64) for _ in range(2)]


@pytest.mark.parametrize("cost", ["ad", "census", "ad-census"])
@pytest.mark.parametrize("aggregation", ["two-stream", "no-guidance", "no-proposals"])
def test_numpy_equals_torch_float64(rng, cost, aggregation):
    cfg = ModelConfig(**SMALL, cost=cost, aggregation=aggregation)
    net = _net(cfg)
    left, right = _pair(rng)
    with torch.no_grad():
        out = net(as_batch(left), as_batch(right), return_volumes=True)
    want = forward(state(net), cfg, left, right)
    assert want.shape == (24, 40) and want.dtype == np.float64
    assert np.abs(out["disp"][0].numpy() - want).max() < 1e-6
    assert out["disp"].std() > 0.1                                  # not a flat map: the test has teeth
    raw = (se.cost_volume(left, right, 8, cost=cost)).astype(np.float64)
    np.testing.assert_allclose(out["cost"][0].numpy(), INITIAL_COST_SCALE * raw, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("cost", ["ad", "census", "ad-census"])
@pytest.mark.parametrize("aggregation", ["none", "box", "guided"])
def test_classical_aggregations_learn_only_the_scale(rng, cost, aggregation):
    cfg = ModelConfig(**SMALL, cost=cost, aggregation=aggregation)
    net = _net(cfg)
    assert net.features is None and net.cost_net is None and net.aggregation is None
    assert [k for k, _ in net.named_parameters()] == ["log_scale"]
    left, right = _pair(rng)
    with torch.no_grad():
        disp = net(as_batch(left), as_batch(right))[0].numpy()
    want = forward(state(net), cfg.to_dict(), left, right)
    assert np.abs(disp - want).max() < 1e-6 and disp.std() > 0.1


def test_the_learned_scale_finds_a_shifted_pair(rng):
    right = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    left = np.roll(right, 1, axis=1)                                 # left[x] = right[x - 1]
    cfg = ModelConfig(max_disp=7, aggregation="none", cost="census")    # odd: no half-size volume
    errors = {}
    for scale in (1.0, INITIAL_COST_SCALE):
        disp = forward({"log_scale": np.float32(math.log(scale))}, cfg, left, right)
        errors[scale] = np.abs(disp - 1)[3:-3, 10:-3]                # away from the wrapped columns
    assert np.median(errors[INITIAL_COST_SCALE]) < 1e-3 and errors[INITIAL_COST_SCALE].mean() < 0.05
    assert errors[1.0].mean() > 1.5                                  # scale 1: soft-argmin near the mean 3


@pytest.mark.parametrize("cost", ["ad", "census", "ad-census"])
def test_one_training_step(rng, cost):
    net, before = one_training_step(rng, ModelConfig(**SMALL, cost=cost))
    changed = [k for k, v in net.state_dict().items() if not torch.equal(before[k], v)]
    assert "log_scale" in changed and any(k.startswith("aggregation.proposal.") for k in changed)
    assert any(k.startswith("aggregation.guidance.") for k in changed)


@pytest.mark.parametrize("cost", ["ad", "census", "ad-census"])
@pytest.mark.parametrize("aggregation", TWO_STREAM_MODES)
def test_parameter_count_is_the_aggregation_and_one_scale(cost, aggregation):
    net = StereoNet(ModelConfig(max_disp=16, cost=cost, aggregation=aggregation))
    alone = sum(p.numel() for p in TwoStream(8, 16, aggregation).parameters())
    assert sum(p.numel() for p in net.parameters()) == alone + 1
    assert not any(k.startswith(("features.", "cost_net.")) for k in net.state_dict())
    assert net.log_scale.shape == () and math.isclose(net.log_scale.exp().item(), INITIAL_COST_SCALE,
                                                      rel_tol=1e-6)


def test_paper_count_unchanged_and_learned_state_names_kept():
    net = StereoNet(ModelConfig(features=4, max_disp=16))
    assert "log_scale" not in net.state_dict()
    assert {k.split(".")[0] for k in net.state_dict()} == {"features", "cost_net", "aggregation"}
    assert sum(p.numel() for p in StereoNet().aggregation.parameters()) == 4_176
    assert sum(p.numel() for p in StereoNet(ModelConfig(cost="census")).parameters()) == 4_177


def test_return_volumes(rng):
    net = _net(ModelConfig(**SMALL, cost="census"))
    with torch.no_grad():
        out = net(*torch.rand(2, 2, 3, 9, 20, dtype=torch.float64), return_volumes=True)
    assert sorted(out) == ["aggregated", "cost", "disp", "guidance", "proposals"]
    assert out["cost"].shape == out["aggregated"].shape == (2, 8, 9, 20)
    assert out["proposals"].shape == (2, 4, 8, 9, 20) and out["guidance"].shape == (2, 4, 9, 20)
    assert float(out["cost"].max()) == pytest.approx(INITIAL_COST_SCALE)    # INVALID (1.0) times the scale
    plain = StereoNet(ModelConfig(**SMALL, cost="ad", aggregation="none")).double()
    out = plain(*torch.rand(2, 1, 3, 9, 20, dtype=torch.float64), return_volumes=True)
    assert sorted(out) == ["aggregated", "cost", "disp"] and out["aggregated"] is out["cost"]


@pytest.mark.parametrize("cost", ["ad", "census", "ad-census"])
def test_checkpoint_round_trip(tmp_path, cost):
    cfg = ModelConfig(**SMALL, cost=cost, census_radius=2)
    net = _net(cfg, dtype=torch.float32)
    with torch.no_grad():
        net.log_scale.fill_(3.0)
    path = save_checkpoint(tmp_path / "model.pt", net)
    loaded, ckpt = load_checkpoint(path, config=cfg)
    assert loaded.config == cfg and ckpt["config"]["cost"] == cost and ckpt["config"]["census_radius"] == 2
    assert loaded.features is None and loaded.log_scale.item() == 3.0
    left, right = torch.rand(2, 1, 3, 9, 18)
    with torch.no_grad():
        assert torch.equal(net(left, right), loaded(left, right))


def test_old_checkpoints_without_the_cost_keys_still_load(tmp_path):
    cfg = ModelConfig(features=4, proposals=2, max_disp=16)
    path = save_checkpoint(tmp_path / "old.pt", StereoNet(cfg))
    ckpt = torch.load(path, weights_only=True)
    old = {k: v for k, v in ckpt["config"].items() if k not in ("cost", "census_radius")}
    torch.save({**ckpt, "config": old}, tmp_path / "old.pt")
    loaded, _ = load_checkpoint(tmp_path / "old.pt")
    assert loaded.config == cfg and loaded.config.cost == "learned" and loaded.config.census_radius == 3


def test_config_fields():
    assert NETWORK_COSTS == ("learned", "ad", "census", "ad-census", "ad-census+sgm")
    assert set(NETWORK_AGGREGATIONS) >= set(TWO_STREAM_MODES)
    for aggregation in NETWORK_AGGREGATIONS:                         # every aggregation with every cost
        for cost in NETWORK_COSTS:
            ModelConfig(max_disp=16, cost=cost, aggregation=aggregation)
    assert ModelConfig(max_disp=7, cost="ad").max_disp == 7          # odd: only the learned cost is half-size
    cfg = ModelConfig(cost="census", census_radius=np.int64(2))
    assert type(cfg.census_radius) is int and ModelConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("fields, match", [
    (dict(cost="zncc"), "cost must be one of 'learned', 'ad', 'census', 'ad-census', 'ad-census\\+sgm', "
                        "got 'zncc'"),
    (dict(cost=None), "cost must be one of 'learned', 'ad', 'census', 'ad-census', 'ad-census\\+sgm', "
                      "got None"),
    (dict(census_radius=0, cost="census"), r"census_radius must be a positive integer \(3 gives a 7 x 7"),
    (dict(max_disp=7), "max_disp must be even"),
])
def test_config_errors(fields, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**fields)


def test_numpy_names_a_missing_scale(rng):
    left, right = _pair(rng, 8, 16)
    with pytest.raises(ValueError, match=r"params must hold 'log_scale' \(the learned scale of the 'ad'"):
        forward({}, ModelConfig(max_disp=4, cost="ad", aggregation="none"), left, right)


# ---- the registry method "census+two-stream"


@pytest.fixture
def pair(rng):
    right = rng.integers(0, 256, (32, 64, 3), dtype=np.uint8)
    return np.roll(right, 3, axis=1), right


@pytest.fixture
def census_checkpoint(tmp_path):
    model = _net(ModelConfig(proposals=2, guidance_width=4, max_disp=16, cost="census"), dtype=torch.float32)
    return save_checkpoint(tmp_path / "census.pt", model), model


def test_census_two_stream_runs_a_checkpoint(census_checkpoint, pair):
    path, model = census_checkpoint
    disp = se.match(*pair, 16, method="census+two-stream", checkpoint=path)
    assert_runs_the_network(disp, model, pair)
    odd = se.match(*pair, 15, method="census+two-stream", checkpoint=str(path))   # any range, odd too
    assert odd.shape == (32, 64) and 0 <= odd.min() and odd.max() <= 14
    generic = se.match(*pair, 16, method="two-stream", checkpoint=path)          # its config decides the cost
    np.testing.assert_array_equal(generic, disp)


def test_ad_census_two_stream_runs_only_ad_census_checkpoints(tmp_path, pair):
    cfg = ModelConfig(proposals=2, guidance_width=4, max_disp=16, cost="ad-census")
    model = _net(cfg, dtype=torch.float32)
    path = save_checkpoint(tmp_path / "ad_census.pt", model)
    assert_runs_the_network(se.match(*pair, 16, method="ad-census+two-stream", checkpoint=path), model, pair)
    census = save_checkpoint(tmp_path / "census.pt", StereoNet(ModelConfig(proposals=2, max_disp=16,
                                                                           cost="census")))
    with pytest.raises(ValueError, match=r"'ad-census\+two-stream' runs a network trained on the 'ad-census' "
                                         r"cost, but checkpoint .*census.pt holds one with cost='census'"):
        se.match(*pair, 16, method="ad-census+two-stream", checkpoint=census)


def test_best_learned_is_the_census_windows_with_the_best_pipelines_refinements(census_checkpoint, pair):
    from stereo_edu.pipeline import BEST_LEARNED

    path = census_checkpoint[0]
    assert BEST_LEARNED["params"] == {"lr_check": True, "speckles": 100, "fill": True}
    best = se.match(*pair, 16, method="best-learned:windows", checkpoint=path)
    want = se.match(*pair, 16, method="census+two-stream", checkpoint=path, lr_check=True,
                    speckles=100, fill=True)
    np.testing.assert_array_equal(best, want)
    assert np.isfinite(best).all()
    with pytest.raises(ValueError, match="'best-learned:windows' runs its own left-right check"):
        se.match(*pair, 16, method="best-learned:windows", checkpoint=path, lr_check=True)


def test_census_two_stream_refuses_other_costs(tmp_path, pair):
    for cost in ("learned", "ad", "ad-census"):
        path = save_checkpoint(tmp_path / f"{cost}.pt", StereoNet(ModelConfig(features=2, proposals=2,
                                                                              max_disp=16, cost=cost)))
        with pytest.raises(ValueError, match=rf"method 'census\+two-stream' runs a network trained on the "
                                             rf"'census' cost, but checkpoint .*{cost}.pt holds one with "
                                             rf"cost='{cost}'; run it with method='two-stream'"):
            se.match(*pair, 15, method="census+two-stream", checkpoint=path)        # refused before max_disp
        assert np.isfinite(se.match(*pair, 16, method="two-stream", checkpoint=path)).all()


def test_census_two_stream_without_a_checkpoint(pair, monkeypatch, tmp_path):
    import stereo_edu.learned as learned

    assert learned.CENSUS_CHECKPOINT.name == "census_windows.pt"
    assert learned.CENSUS_PAPER_CHECKPOINT.name == "census_two_stream.pt"
    folder = learned.DEFAULT_CHECKPOINT.parent
    assert learned.CENSUS_CHECKPOINT.parent == learned.CENSUS_PAPER_CHECKPOINT.parent == folder
    monkeypatch.setattr(learned, "CENSUS_CHECKPOINT", tmp_path / "absent.pt")
    with pytest.raises(ValueError, match=r"method 'census\+two-stream' needs a trained network: "
                                         r".*absent.pt is not there; "
                                         r"or pass checkpoint=FILE \(--checkpoint FILE\)"):
        se.match(*pair, 16, method="census+two-stream")
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        se.match(*pair, 16, method="census+two-stream", checkpoint=tmp_path / "none.pt")


def test_census_two_stream_is_listed_after_two_stream(census_checkpoint, pair):
    names = se.methods()
    assert names.index("census+two-stream") == names.index("two-stream") + 1
    with pytest.raises(ValueError, match="computes its own cost volume, so cost does not apply"):
        se.match(*pair, 16, method="census+two-stream", checkpoint=census_checkpoint[0], cost="ad")
