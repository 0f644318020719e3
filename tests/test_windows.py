"""Classical windows as the proposals of the learned aggregation: NumPy == torch, gradients,
properties, the local soft-argmin, the config and its errors."""

import numpy as np
import pytest
import torch

import stereo_edu as se
from stereo_edu.nn import disparity as nn_disparity
from stereo_edu.nn.network import windows as nn_windows
from stereo_edu.nn.network.model import ModelConfig, StereoNet, load_checkpoint, save_checkpoint
from stereo_edu.nn.network.two_stream import GuidanceStream, fuse
from stereo_edu.ref import disparity as ref_disparity
from stereo_edu.ref.network import windows as ref_windows
from stereo_edu.ref.network.model import forward
from tests.helpers import as_batch, one_training_step, state

WINDOWS = ("box:1", "box:3", "guided:2", "guided:40")       # guided:40 is cut to the image
SMALL = dict(max_disp=8, guidance_width=6, aggregation="two-stream", fusion="sum", proposal_stream="windows",
             windows=WINDOWS)


def _pair(rng, H=20, W=30):
    """A random float64 pair, exact in float32."""
    return [rng.random((H, W, 3)).astype(np.float32).astype(np.float64) for _ in range(2)]


def _stream(seed=0, windows=WINDOWS, width=6, dtype=torch.float64):
    torch.manual_seed(seed)
    net = nn_windows.WindowStream(windows, width).to(dtype)
    with torch.no_grad():
        net.guidance.conv3.weight.mul_(20)                   # far from uniform weights: the test has teeth
    return net


# ---- NumPy == torch


def test_proposals_and_confidence_numpy_equal_torch_float64(rng):
    cost = rng.random((7, 20, 30))
    image = rng.random((20, 30, 3)).astype(np.float32).astype(np.float64)   # the guided guide is float32
    want = ref_windows.window_proposals(cost, image, WINDOWS)
    got = nn_windows.window_proposals(torch.from_numpy(cost)[None], as_batch(image), WINDOWS)[0].numpy()
    assert want.shape == (4, 7, 20, 30) and want.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    conf = ref_windows.confidence(want)
    np.testing.assert_allclose(nn_windows.confidence(torch.from_numpy(want)[None])[0].numpy(), conf,
                               rtol=0, atol=1e-12)
    assert conf.shape == (8, 20, 30) and (conf[4:] >= 0).all() and conf[4:].std() > 0


def test_inference_by_the_compiled_references_equals_the_torch_twins(rng):
    cost = torch.from_numpy(rng.random((2, 6, 20, 30)).astype(np.float32))
    image = torch.from_numpy(rng.random((2, 3, 20, 30)).astype(np.float32))
    slow = nn_windows.window_proposals(cost.clone().requires_grad_(), image, WINDOWS)     # torch's ops
    fast = nn_windows.window_proposals(cost, image, WINDOWS)                 # no gradient asked for
    assert slow.requires_grad and not fast.requires_grad
    torch.testing.assert_close(fast, slow, rtol=0, atol=1e-5)


def _quantised(rng, shape):
    """Float32 costs on a coarse grid of levels: ties at the minimum and next to it are common."""
    return (rng.integers(0, 5, shape) / 4).astype(np.float32)


@pytest.mark.parametrize("D", [1, 2, 3, 9])
def test_the_one_pass_confidence_equals_the_numpy_reference(rng, D):
    P = _quantised(rng, (3, D, 6, 11))
    P[0, :, 0, 0] = [0.0] * D                                    # every hypothesis ties
    want = ref_windows.confidence(P)
    assert np.array_equal(ref_windows.confidence_dhw(P), want)                        # compiled, one pass
    assert np.array_equal(ref_windows.confidence_dhw(list(P)), want)                  # the planes apart
    torch_loop = nn_windows.confidence(torch.from_numpy(P.astype(np.float64))[None])[0].numpy()
    np.testing.assert_array_equal(torch_loop.astype(np.float32), want)
    if D >= 3:
        assert (want[3:] > 0).any()


def test_torch_confidence_of_float32_equals_its_own_loop(rng, monkeypatch):
    P = torch.from_numpy(_quantised(rng, (2, 4, 7, 6, 9)))
    fast = nn_windows.confidence(P)                              # the compiled pass
    monkeypatch.setattr(nn_windows, "available", lambda: False)
    torch.testing.assert_close(fast, nn_windows.confidence(P), rtol=0, atol=0)


def test_the_fused_soft_argmin_equals_the_fused_volume_read_by_the_local_soft_argmin(rng, monkeypatch):
    G, D, H, W = 4, 9, 7, 12
    P = rng.random((G, D, H, W)).astype(np.float32)
    weights = torch.softmax(torch.from_numpy(rng.normal(0, 3, (G, H, W)).astype(np.float32)), dim=0)
    fused = fuse(torch.from_numpy(P)[None], weights[None], "sum") * torch.tensor(7.5)
    want = nn_disparity.local_soft_argmin(fused.requires_grad_(), radius=2)[0].detach().numpy()   # torch's
    got = ref_windows.fuse_soft_argmin(P, weights.numpy(), 7.5, 2)
    assert got.shape == (H, W) and got.dtype == np.float32 and got.std() > 0.5
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    monkeypatch.setattr("stereo_edu.ref.impl.available", lambda: False)                  # the NumPy route
    np.testing.assert_allclose(ref_windows.fuse_soft_argmin(list(P), weights.numpy(), 7.5, 2), got,
                               rtol=0, atol=1e-5)


def test_a_windows_network_reads_its_disparity_without_the_fused_volume(rng):
    """Inference on float32 (the compiled passes, no fused volume) is the stages' answer to float32 rounding
    (the sum over the proposals in another order than torch's reduction may take)."""
    windows = ("box:0", "box:2", "guided:3", "slant:2:0.5")
    cfg = ModelConfig(**{**SMALL, "windows": windows}, cost="census", soft_argmin_radius=2)
    torch.manual_seed(0)
    net = StereoNet(cfg).eval()
    with torch.no_grad():
        net.aggregation.guidance.conv3.weight.mul_(20)
        net.log_scale.fill_(2.0)
    left, right = (torch.from_numpy(rng.random((2, 3, 18, 26)).astype(np.float32)) for _ in range(2))
    assert net.aggregation.infers_by_the_references(left)
    with torch.no_grad():
        fast = net(left, right)
        stages = net(left, right, return_volumes=True)["disp"]
    assert fast.shape == (2, 18, 26) and stages.std() > 0.5
    torch.testing.assert_close(fast, stages, rtol=0, atol=1e-5)


@pytest.mark.parametrize("call, match", [
    (lambda: ref_windows.confidence_dhw(np.zeros((2, 3, 4, 5))), "proposals must be a float32 .* float64"),
    (lambda: ref_windows.confidence_dhw(np.zeros((3, 4, 5), np.float32)),
     r"proposals must be a float32 .* shape \(3, 4, 5\)"),
    (lambda: ref_windows.confidence_dhw([np.zeros((3, 4, 5), np.float32), np.zeros((3, 4, 6), np.float32)]),
     "of one shape"),
    (lambda: ref_windows.confidence_dhw([]), "proposals must be"),
    (lambda: ref_windows.fuse_soft_argmin(np.zeros((2, 3, 4, 5), np.float32), np.zeros((2, 4, 4), np.float32),
                                          1.0, 2), r"weights must be float32 of shape \(2, 4, 5\)"),
    (lambda: ref_windows.fuse_soft_argmin(np.zeros((2, 3, 4, 5), np.float32), np.zeros((2, 4, 5)), 1.0, 2),
     "weights must be float32"),
    (lambda: ref_windows.fuse_soft_argmin(np.zeros((2, 3, 4, 5), np.float32), np.zeros((2, 4, 5), np.float32),
                                          1.0, 0), "radius must be an int >= 1"),
])
def test_the_compiled_passes_refuse_bad_inputs_by_name(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_chunks_give_the_same_proposals(rng, monkeypatch):
    cost = torch.from_numpy(rng.random((1, 6, 20, 30)))
    image = torch.from_numpy(rng.random((1, 3, 20, 30)))
    whole = nn_windows.window_proposals(cost.requires_grad_(), image, WINDOWS).detach()
    monkeypatch.setattr(nn_windows, "WINDOW_CHUNK_BYTES", 20 * 30 * 8 * 4)           # 4 slices a chunk
    with torch.no_grad():
        chunked = nn_windows.window_proposals(cost, image, WINDOWS)                    # float64: chunks
    assert nn_windows.WINDOW_CHUNK_BYTES < 6 * 20 * 30 * 8
    torch.testing.assert_close(chunked, whole, rtol=0, atol=1e-12)


def test_stream_numpy_equals_torch(rng):
    cost = rng.random((7, 20, 30))
    image = rng.random((20, 30, 3)).astype(np.float32).astype(np.float64)   # the guided guide is float32
    net = _stream()
    params = {f"aggregation.{k}": v for k, v in state(net).items()}
    want = ref_windows.window_stream(params, cost, image, windows=WINDOWS, prefix="aggregation.")
    with torch.no_grad():
        out, P, Gw = net(torch.from_numpy(cost)[None], as_batch(image), return_streams=True)
    np.testing.assert_allclose(out[0].numpy(), want, rtol=0, atol=1e-12)
    assert Gw.max(dim=1).values.mean() > 0.3 and Gw.std() > 0.05     # not uniform (1 / G = 0.25)
    net32 = _stream(dtype=torch.float32)                        # float32: loose
    with torch.no_grad():
        out32 = net32(torch.from_numpy(cost).float()[None], as_batch(image).float())
    np.testing.assert_allclose(out32[0].numpy(), want, rtol=0, atol=1e-4)


@pytest.mark.parametrize("cost", ["census", "ad", "ad-census", "learned"])
def test_model_numpy_equals_torch_float64(rng, cost):
    cfg = ModelConfig(**SMALL, cost=cost, features=2, soft_argmin_radius=2)
    torch.manual_seed(0)
    net = StereoNet(cfg).double().eval()
    with torch.no_grad():
        net.aggregation.guidance.conv3.weight.mul_(20)
    left, right = _pair(rng)
    with torch.no_grad():
        out = net(as_batch(left), as_batch(right), return_volumes=True)
    want = forward(state(net), cfg, left, right)
    assert want.dtype == np.float64 and out["disp"].std() > 0.1
    assert np.abs(out["disp"][0].numpy() - want).max() < 1e-6
    assert set(out) == {"disp", "cost", "aggregated", "proposals", "guidance"}


# ---- gradients and properties


def test_gradcheck_through_the_guidance_and_the_proposals(rng):
    """The learned weights get exact gradients; the cost gets those of the proposals.

    The confidence is an input of the guidance, as the image is (no gradient flows back through
    the arg-min it reads), so the cost's gradient is checked with the confidence held fixed.
    """
    from torch.func import functional_call

    net = _stream(windows=("box:1", "guided:1"), width=2)
    cost = torch.from_numpy(rng.random((1, 3, 5, 6))).requires_grad_()
    image = torch.from_numpy(rng.random((1, 3, 5, 6)))
    names = [k for k, _ in net.named_parameters()]
    weights = tuple(p.detach().clone().requires_grad_() for p in net.parameters())
    fn = lambda *w: functional_call(net, dict(zip(names, w, strict=True)), (cost.detach(), image))   # noqa: E731
    assert torch.autograd.gradcheck(fn, weights)
    conf = nn_windows.confidence(nn_windows.window_proposals(cost.detach(), image, net.windows))

    def with_fixed_confidence(c):
        P = nn_windows.window_proposals(c, image, net.windows)
        return nn_windows.fuse(P, net.guidance(image, conf), "sum")

    assert torch.autograd.gradcheck(with_fixed_confidence, (cost,))
    torch.testing.assert_close(with_fixed_confidence(cost), net(cost, image))


def test_a_constant_cost_stays_constant(rng):
    image = rng.random((20, 30, 3)).astype(np.float32).astype(np.float64)   # the guided guide is float32
    net = _stream()
    with torch.no_grad():
        out = net(torch.full((1, 5, 20, 30), 0.375, dtype=torch.float64), as_batch(image))
    assert (out - 0.375).abs().max() < 1e-12


def test_a_shift_by_k_gives_k(rng):
    """On a random texture shifted by 3 px, census + windows + the local soft-argmin give 3."""
    right = rng.integers(0, 256, (24, 48, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    cfg = ModelConfig(**{**SMALL, "max_disp": 12}, cost="census", soft_argmin_radius=1)
    torch.manual_seed(0)
    net = StereoNet(cfg).eval()
    with torch.no_grad():
        disp = net(as_batch(left).float() / 255, as_batch(right).float() / 255)[0].numpy()
    assert np.abs(disp[4:-4, 8:-4] - 3).max() < 0.05


def test_local_soft_argmin_numpy_equals_torch_and_ignores_far_hypotheses(rng):
    cost = rng.random((9, 6, 7))
    want = ref_disparity.local_soft_argmin(cost, radius=2)
    got = nn_disparity.local_soft_argmin(torch.from_numpy(cost)[None], radius=2)[0].numpy()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    best = cost.argmin(axis=0)
    assert np.abs(want - best).max() <= 2
    wider = np.concatenate([cost, np.full((20, 6, 7), cost.min() + 0.5)])   # more hypotheses, none better
    wider[9:] = np.maximum(wider[9:], cost.min(axis=0) + 0.5)
    inside = best + 2 < 9                                        # windows that do not reach the new ones
    assert inside.mean() > 0.5
    np.testing.assert_allclose(ref_disparity.local_soft_argmin(wider, radius=2)[inside], want[inside],
                               atol=1e-12)
    assert np.abs(ref_disparity.soft_argmin(wider) - ref_disparity.soft_argmin(cost)).max() > 1


def test_local_soft_argmin_at_the_ends_of_the_range_and_its_gradient(rng):
    cost = rng.random((2, 7, 5, 6))
    cost[0, 0] -= 2                                              # best at d = 0: the window is cut below
    cost[1, -1] -= 2                                             # best at d = D - 1: cut above
    want = np.stack([ref_disparity.local_soft_argmin(c, radius=3) for c in cost])
    x = torch.from_numpy(cost).requires_grad_()
    got = nn_disparity.local_soft_argmin(x, radius=3)
    np.testing.assert_allclose(got.detach().numpy(), want, rtol=0, atol=1e-12)
    assert torch.autograd.gradcheck(lambda c: nn_disparity.local_soft_argmin(c, radius=3), (x,))
    got.sum().backward()
    far = np.abs(np.arange(7)[None, :, None, None] - cost.argmin(axis=1)[:, None]) > 3
    assert far.any() and (x.grad.numpy()[far] == 0).all()        # hypotheses outside the window: no gradient


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-12), (np.float32, 1e-5)])
def test_local_soft_argmin_compiled_equals_numpy_and_torch_at_inference(rng, dtype, atol):
    cost = rng.random((2, 9, 6, 7)).astype(dtype)
    cost[0, 0, :2] -= 2                                          # windows cut at d = 0 ...
    cost[1, -1, :2] -= 2                                         # ... and at d = D - 1
    cost[0, 3, 4] = cost[0, 6, 4] = -5                           # a tie: the first minimum wins
    for c in cost:
        want = ref_disparity.local_soft_argmin(c, radius=3, impl="numpy")
        got = ref_disparity.local_soft_argmin(c, radius=3, impl="compiled")
        assert got.dtype == want.dtype == dtype
        np.testing.assert_allclose(got, want, rtol=0, atol=atol)
    x = torch.from_numpy(cost)
    with torch.no_grad():                                         # the compiled twin
        fast = nn_disparity.local_soft_argmin(x, radius=3)
    grad = nn_disparity.local_soft_argmin(x.clone().requires_grad_(), radius=3)   # the gathered window
    assert grad.requires_grad and not fast.requires_grad
    torch.testing.assert_close(fast, grad.detach(), rtol=0, atol=atol)


def test_local_soft_argmin_is_only_at_inference(rng):
    cfg = ModelConfig(**SMALL, cost="census", soft_argmin_radius=2)
    torch.manual_seed(0)
    net = StereoNet(cfg)
    left, right = torch.rand(2, 1, 3, 16, 24, dtype=torch.float32)
    with torch.no_grad():
        train_disp, eval_disp = net.train()(left, right), net.eval()(left, right)
        out = net(left, right, return_volumes=True)
    agg = out["aggregated"]
    torch.testing.assert_close(train_disp, nn_disparity.soft_argmin(agg))
    torch.testing.assert_close(eval_disp, nn_disparity.local_soft_argmin(agg, radius=2))


def test_one_training_step_moves_the_guidance(rng):
    net, before = one_training_step(rng, ModelConfig(**SMALL, cost="census"))
    moved = [k for k, v in net.state_dict().items() if not torch.equal(v, before[k])]
    assert "log_scale" in moved and "aggregation.guidance.conv1.weight" in moved


def test_checkpoint_round_trip(tmp_path):
    cfg = ModelConfig(**SMALL, cost="census", soft_argmin_radius=2)
    net = StereoNet(cfg)
    save_checkpoint(tmp_path / "w.pt", net)
    loaded, ckpt = load_checkpoint(tmp_path / "w.pt")
    assert loaded.config == cfg and ckpt["config"]["windows"] == list(WINDOWS)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg


def test_old_configs_read_as_the_paper():
    d = ModelConfig().to_dict()
    for key in ("proposal_stream", "windows", "soft_argmin_radius"):
        d.pop(key)
    cfg = ModelConfig.from_dict(d)
    assert cfg.proposal_stream == "paper" and cfg.soft_argmin_radius == 0


def test_train_config_carries_the_windows(tmp_path):
    from stereo_edu.train import TrainConfig, train

    cfg = TrainConfig(steps=2, crop=(32, 48), max_disp=16, cost="census", fusion="sum",
                      proposal_stream="windows",
                      windows=["box:1", "guided:2"], soft_argmin_radius=2, loss="likelihood", val_every=0,
                      val_pairs=1,
                      val_size=(32, 48), val_motorcycle=False)
    assert cfg.windows == ("box:1", "guided:2")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    result = train(cfg, tmp_path / "run", progress=False)
    model, _ = load_checkpoint(result["model"])
    assert model.config.windows == ("box:1", "guided:2") and model.config.soft_argmin_radius == 2
    assert result["history"][-1]["loss"] > 0
    with pytest.raises(ValueError, match="loss must be one of l1, likelihood, choice"):
        TrainConfig(loss="l2")


# ---- bad input


@pytest.mark.parametrize("windows, match", [
    (["cross:3"], r"windows must be 'box:R' \(R >= 0"),
    (["guided:0"], r"'guided:R' \(R >= 1\) or 'slant:R:G'"),
    ("box:1", "non-empty list"),
    ([], "non-empty list"),
    (["box:1", "box:1"], "must not repeat"),
])
def test_bad_windows(windows, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**{**SMALL, "windows": windows})


def test_windows_need_two_stream_and_sum():
    with pytest.raises(ValueError, match="fusion='sum'"):
        ModelConfig(**{**SMALL, "fusion": "max"})
    with pytest.raises(ValueError, match="aggregation='two-stream'"):
        ModelConfig(**{**SMALL, "aggregation": "none"})
    with pytest.raises(ValueError, match="proposal_stream must be one of"):
        ModelConfig(**{**SMALL, "proposal_stream": "big"})
    with pytest.raises(ValueError, match="soft_argmin_radius must be an int >= 0"):
        ModelConfig(soft_argmin_radius=-1)


def test_bad_radius_and_extra_channels():
    with pytest.raises(ValueError, match="radius must be an int >= 1"):
        ref_disparity.local_soft_argmin(np.zeros((3, 2, 2)), radius=0)
    with pytest.raises(ValueError, match="radius must be an int >= 1"):
        nn_disparity.local_soft_argmin(torch.zeros(1, 3, 2, 2), radius=1.5)
    with pytest.raises(ValueError, match=r"extra must be a \(B, 4, H, W\) tensor"):
        GuidanceStream(2, 4, extra=4)(torch.rand(1, 3, 5, 5), torch.rand(1, 3, 5, 5))
    with pytest.raises(ValueError, match="extra must be None"):
        GuidanceStream(2, 4)(torch.rand(1, 3, 5, 5), torch.rand(1, 3, 5, 5))
    with pytest.raises(ValueError, match="image must have size"):
        ref_windows.window_proposals(np.zeros((2, 5, 6)), np.zeros((5, 7, 3)))


def test_the_census_method_runs_a_windows_checkpoint(tmp_path, rng):
    cfg = ModelConfig(**SMALL, cost="census", soft_argmin_radius=2)
    path = save_checkpoint(tmp_path / "c.pt", StereoNet(cfg))
    left, right = (rng.integers(0, 256, (20, 30, 3), dtype=np.uint8) for _ in range(2))
    disp = se.match(left, right, 8, method="census+two-stream", checkpoint=path)
    assert disp.shape == (20, 30) and np.isfinite(disp).all()


# ---- the speed of the shipped windows (bench/windows_stages.py)


def test_the_stage_bench_times_the_stages_the_method_runs():
    from types import SimpleNamespace

    from stereo_edu.learned import CENSUS_CHECKPOINT
    from tests.helpers import bench_script

    s = se.load_sample("motorcycle")
    pair = SimpleNamespace(left=s.left[100:160, 200:300], right=s.right[100:160, 200:300], max_disp=24)
    seconds, disp = bench_script("windows_stages").stages(load_checkpoint(CENSUS_CHECKPOINT)[0], pair)
    assert list(seconds) == ["cost", "box:1", "box:2", "box:4", "box:8", "box:16", "guided:4", "guided:9",
                             "confidence", "guidance", "sum + soft-argmin"]
    assert all(v > 0 for v in seconds.values())
    want = se.match(pair.left, pair.right, 24, method="census+two-stream")
    np.testing.assert_allclose(disp, want, rtol=0, atol=1e-5)


def test_the_model_card_gives_the_speed_of_its_json():
    import json

    from tests.helpers import ROOT

    data = ROOT / "data" / "checkpoints"
    stages = {(r["pair"], r["stage"]): r for r in json.loads((data / "windows_stages.json").read_text())}
    bench = {(r["pair"], r["method"]): r for r in json.loads((data / "best_pipelines.json").read_text())}
    card = (data / "README.md").read_text()
    start = card.index("**Speed.**", card.index("## `census_windows.pt`"))
    speed = " ".join(card[start:card.index("\n\n", start)].split())
    kitti = {k[1]: v["seconds"] for k, v in stages.items() if k[0] == "kitti2015/000046_10"}
    guided, boxes = kitti["guided:4"] + kitti["guided:9"], sum(kitti[f"box:{r}"] for r in (1, 2, 4, 8, 16))
    k_method = stages["kitti2015/000046_10", "census+two-stream"]
    said = (f"takes {k_method['seconds']:.2f} s, {k_method['over_best_classical']:.2f}x `best-classical`'s "
            f"{kitti['best-classical']:.2f} s: the two colour guided filters {guided:.2f} s between them, "
            f"the five boxes {boxes:.2f} s, the confidence {kitti['confidence']:.2f} s, the sum and "
            f"soft-argmin {kitti['sum + soft-argmin']:.2f} s, the guidance stream {kitti['guidance']:.2f} s "
            f"and the cost {kitti['cost']:.2f} s")
    assert said in speed
    others = (("Motorcycle", "MiddEval3 Motorcycle Q it takes"), ("middlebury2001/tsukuba", "Tsukuba"))
    for pair, words in others:
        r = stages[pair, "census+two-stream"]
        assert f"{words} {r['seconds']:.2f} s ({r['over_best_classical']:.2f}x)" in speed, pair
    assert round(guided / kitti["best-classical"]) == 4 and "guided filters alone take four times" in speed
    piped = " ".join(card[card.index("### In the best pipeline: `best-learned:windows`"):].split())
    named = (("kitti2015/000046_10", "the KITTI 2015 frame"), ("Motorcycle", "MiddEval3 Motorcycle Q"))
    for pair, name in named:
        r = bench[pair, "best-learned:windows"]
        assert f"{r['warm_seconds']:.2f} s on {name}, {r['over_best_classical']:.2f}x" in piped, name
