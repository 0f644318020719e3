import os
import pickle
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

import stereo_edu as se
from stereo_edu.checks import as_image
from stereo_edu.nn.network.model import FORMAT, ModelConfig, StereoNet, load_checkpoint, save_checkpoint
from stereo_edu.ref.network.model import NETWORK_AGGREGATIONS, forward
from tests.helpers import as_batch, one_training_step, random_net, state

TINY = dict(features=4, proposals=4, max_disp=16)


def _pair(rng, H, W):
    """A random pair in float64 whose values are exact in float32 (the NumPy guided filter's guide is)."""
    return [rng.random((H, W, 3)).astype(np.float32).astype(np.float64) for _ in range(2)]


# ---- NumPy == torch


def test_numpy_forward_equals_the_torch_network_in_float64(rng):
    cfg = ModelConfig(**TINY, aggregation="two-stream")
    net = random_net(rng, cfg)
    left, right = _pair(rng, 32, 64)
    with torch.no_grad():
        disp = net(as_batch(left), as_batch(right))[0].numpy()
    want = forward(state(net), cfg, left, right)
    assert disp.shape == want.shape == (32, 64) and want.dtype == np.float64
    assert np.abs(disp - want).max() < 1e-6
    np.testing.assert_allclose(disp, want, rtol=1e-7, atol=1e-9)
    assert disp.std() > 0.1                                          # not a flat map: the test has teeth


@pytest.mark.parametrize("aggregation, fusion", [(a, "max") for a in NETWORK_AGGREGATIONS]
                         + [("two-stream", "sum"), ("no-guidance", "sum")])
def test_numpy_equals_torch_every_aggregation_odd_size(rng, aggregation, fusion):
    cfg = ModelConfig(**TINY, aggregation=aggregation, fusion=fusion)
    net = random_net(rng, cfg)
    left, right = _pair(rng, 17, 27)
    with torch.no_grad():
        out = net(as_batch(left), as_batch(right), return_volumes=True)
    want = forward(state(net), cfg.to_dict(), left, right)         # a config dict works too
    np.testing.assert_allclose(out["disp"][0].numpy(), want, rtol=1e-7, atol=1e-9)
    assert out["aggregated"].std() > 0.05


def test_numpy_equals_torch_float32_on_motorcycle(rng):
    sample = se.load_sample("motorcycle")
    left, right = sample.left[200:264, 300:428], sample.right[200:264, 300:428]       # uint8 (64, 128, 3)
    cfg = ModelConfig(**TINY)
    net = random_net(rng, cfg, torch.float32)
    with torch.no_grad():
        disp = net(as_batch(as_image(left)), as_batch(as_image(right)))[0].numpy()
    want = forward(state(net), cfg, left, right)
    assert want.dtype == np.float32 and disp.dtype == np.float32
    assert np.abs(disp - want).max() < 0.01
    assert disp.std() > 0.1


# ---- the torch model


def test_return_volumes_keys_and_shapes(rng):
    net = random_net(rng, ModelConfig(**TINY))
    left, right = torch.rand(2, 2, 3, 9, 20, dtype=torch.float64)
    out = net(left, right, return_volumes=True)
    assert sorted(out) == ["aggregated", "cost", "disp", "guidance", "proposals"]
    assert out["disp"].shape == (2, 9, 20)
    assert out["cost"].shape == out["aggregated"].shape == (2, 16, 9, 20)
    assert out["proposals"].shape == (2, 4, 16, 9, 20) and out["guidance"].shape == (2, 4, 9, 20)
    assert torch.equal(out["disp"], net(left, right))
    plain = StereoNet(ModelConfig(**TINY, aggregation="none")).double().eval()
    out = plain(left, right, return_volumes=True)
    assert sorted(out) == ["aggregated", "cost", "disp"] and out["aggregated"] is out["cost"]
    assert plain.aggregation is None


@pytest.mark.parametrize("aggregation", ["no-guidance", "no-proposals"])
def test_ablations_drop_one_stream(aggregation):
    net = StereoNet(ModelConfig(**TINY, aggregation=aggregation)).eval()
    out = net(*torch.rand(2, 1, 3, 8, 16), return_volumes=True)
    dropped = "guidance" if aggregation == "no-guidance" else "proposals"
    assert out[dropped] is None and not any(k.startswith(f"aggregation.{dropped}.") for k in net.state_dict())


@pytest.mark.parametrize("aggregation", NETWORK_AGGREGATIONS)
def test_one_training_step_every_aggregation(rng, aggregation):
    net, before = one_training_step(rng, ModelConfig(features=4, proposals=4, max_disp=8,
                                                     aggregation=aggregation))
    assert not torch.equal(before["features.stem.conv.weight"], net.features.stem.conv.weight)
    if net.aggregation is not None:
        changed = [k for k, p in net.aggregation.named_parameters()
                   if not torch.equal(before[f"aggregation.{k}"], p)]
        assert changed


def test_sum_fusion_starts_as_the_network_without_aggregation(rng):
    """fusion="sum" starts the proposals as copies of C0, and weights summing to 1 leave them C0."""
    torch.manual_seed(0)
    streams = StereoNet(ModelConfig(**TINY, fusion="sum")).eval()
    plain = StereoNet(ModelConfig(**TINY, aggregation="none")).eval()
    plain.load_state_dict({k: v for k, v in streams.state_dict().items() if not k.startswith("aggregation.")})
    left, right = torch.rand(2, 1, 3, 12, 20)
    with torch.no_grad():
        torch.testing.assert_close(streams(left, right), plain(left, right))


def test_gradcheck_through_the_whole_network(rng):
    net = random_net(rng, ModelConfig(features=2, proposals=2, max_disp=4))
    left = torch.from_numpy(rng.random((1, 3, 6, 7))).requires_grad_()
    right = torch.from_numpy(rng.random((1, 3, 6, 7)))
    assert torch.autograd.gradcheck(lambda x: net(x, right), (left,), eps=1e-6, atol=1e-5)


def test_follows_dtype_and_matches_across_the_batch(rng):
    net = random_net(rng, ModelConfig(**TINY), torch.float32)
    left, right = torch.rand(2, 2, 3, 9, 18)
    disp = net(left, right)
    assert disp.dtype == torch.float32 and disp.device == left.device
    torch.testing.assert_close(disp[1:], net(left[1:], right[1:]), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("H, W, max_disp", [(17, 27, 16), (9, 23, 22), (12, 20, 20)])
def test_inference_never_builds_the_volume_and_gives_the_same_disparity(rng, monkeypatch, H, W, max_disp):
    from stereo_edu.nn.network import cost_net

    net = random_net(rng, ModelConfig(**{**TINY, "max_disp": max_disp}))
    left, right = (torch.from_numpy(rng.random((2, 3, H, W))) for _ in range(2))
    want = net(left, right, return_volumes=True)                   # autograd on: the volume, the layers
    monkeypatch.setattr(cost_net, "feature_volume", None)          # inference must not call it
    with torch.no_grad():
        got = net(left, right, return_volumes=True)
    for key in ("disp", "cost", "aggregated"):
        torch.testing.assert_close(got[key], want[key], rtol=1e-7, atol=1e-9)


def test_parameter_count_of_the_paper_network():
    net = StereoNet()
    count = sum(p.numel() for p in net.parameters())
    assert count == 2_849_585 and 2.84e6 <= count <= 2.87e6
    assert sum(p.numel() for p in net.features.parameters()) == 160_192
    assert sum(p.numel() for p in net.cost_net.parameters()) == 2_685_217
    assert sum(p.numel() for p in net.aggregation.parameters()) == 4_176
    assert net.config == ModelConfig(features=32, proposals=8, max_disp=192, aggregation="two-stream")


def test_ref_model_never_imports_torch():
    code = "import sys, stereo_edu.ref.network.model; assert 'torch' not in sys.modules, 'torch was imported'"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


# ---- the config


def test_config_round_trip_and_defaults():
    cfg = ModelConfig(features=np.int64(4), max_disp=16, aggregation="guided", guided_eps=1)
    assert type(cfg.features) is int and type(cfg.guided_eps) is float
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert ModelConfig.from_dict({"features": 4}) == ModelConfig(features=4)
    assert ModelConfig().to_dict() == {"features": 32, "proposals": 8, "max_disp": 192,
                                       "aggregation": "two-stream", "guidance_width": 16, "box_radius": 2,
                                       "guided_radius": 4, "guided_eps": 1e-2, "cost": "learned",
                                       "census_radius": 3, "fusion": "max", "proposal_stream": "paper",
                                       "windows": ["box:1", "box:2", "box:4", "box:8", "box:16", "guided:4",
                                                   "guided:9"],
                                       "soft_argmin_radius": 0}


@pytest.mark.parametrize("field, value, match", [
    ("max_disp", 7, r"max_disp must be even \(the half-resolution volume holds max_disp / 2 disparities\), "
                    "got 7"),
    ("max_disp", 0, "max_disp must be a positive integer"),
    ("max_disp", 16.0, "max_disp must be a positive integer"),
    ("features", 0, r"features must be a positive integer \(F = 32"),
    ("features", True, "features must be a positive integer"),
    ("proposals", -1, r"proposals must be a positive integer \(G = 8"),
    ("guidance_width", "16", "guidance_width must be a positive integer"),
    ("box_radius", 0, "box_radius must be a positive integer"),
    ("guided_radius", 2.5, "guided_radius must be a positive integer"),
    ("guided_eps", 0.0, "guided_eps must be a positive finite number"),
    ("guided_eps", float("inf"), "guided_eps must be a positive finite number"),
    ("aggregation", "sgm", "aggregation must be one of 'two-stream', 'none', 'no-guidance', 'no-proposals', "
                           "'box', 'guided', got 'sgm'"),
    ("cost", "zncc", "cost must be one of 'learned', 'ad', 'census', 'ad-census', 'ad-census\\+sgm', "
                     "got 'zncc'"),
    ("census_radius", 0, "census_radius must be a positive integer"),
    ("fusion", "mean", "fusion must be one of 'max', 'sum', got 'mean'"),
])
def test_config_rejects_bad_fields(field, value, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**{field: value})


def test_config_from_dict_rejects_unknown_keys_and_non_dicts():
    with pytest.raises(ValueError, match=r"unknown keys 'width'; known: features, proposals"):
        ModelConfig.from_dict({"features": 4, "width": 3})
    with pytest.raises(ValueError, match="config must be a dict of ModelConfig fields, got list"):
        ModelConfig.from_dict([("features", 4)])
    with pytest.raises(ValueError, match="config must be a ModelConfig or None, got dict"):
        StereoNet({"features": 4})
    with pytest.raises(ValueError, match="config must be a ModelConfig or a dict of its fields, got int"):
        forward({}, 3, np.zeros((4, 4, 3)), np.zeros((4, 4, 3)))


# ---- bad inputs


def test_bad_pairs_are_refused_in_torch():
    net = StereoNet(ModelConfig(**TINY))
    x = torch.rand(1, 3, 8, 32)
    with pytest.raises(ValueError, match=r"left and right must have the same shape, got left "
                                         r"\(1, 3, 8, 32\) and right \(1, 3, 8, 30\)"):
        net(x, x[..., :30])
    with pytest.raises(ValueError, match=r"max_disp must be in 1..12 \(the image width\), got 16"):
        net(x[..., :12], x[..., :12])
    with pytest.raises(ValueError, match=r"right must have shape \(B, 3, H, W\) \(RGB\), got shape "
                                         r"\(1, 1, 8, 32\)"):
        net(x, x[:, :1])
    with pytest.raises(ValueError, match="left must be a float tensor with values in \\[0, 1\\], got dtype "
                                         "torch.uint8"):
        net((x * 255).to(torch.uint8), x)
    with pytest.raises(ValueError, match="left must be a torch tensor"):
        net(x.numpy(), x)


def test_bad_pairs_are_refused_in_numpy(rng):
    params = state(StereoNet(ModelConfig(**TINY)))
    cfg = ModelConfig(**TINY)
    left = rng.random((8, 32, 3))
    with pytest.raises(ValueError, match=r"left and right must have the same shape, got left \(8, 32, 3\) "
                                         r"and right \(8, 30, 3\)"):
        forward(params, cfg, left, left[:, :30])
    with pytest.raises(ValueError, match=r"max_disp must be in 1..12 \(the image width\), got 16"):
        forward(params, cfg, left[:, :12], left[:, :12])
    with pytest.raises(ValueError, match=r"must be RGB images \(H, W, 3\), got shape \(8, 32\)"):
        forward(params, cfg, left[..., 0], left[..., 0])
    with pytest.raises(ValueError, match=r"left is a float image with values in \[0.*, 1.99.*\]; "
                                         r"expected \[0, 1\]"):
        forward(params, cfg, 2 * left, left)
    with pytest.raises(ValueError, match="features is 8 but params\\['stem.conv.weight'\\] has F = 4"):
        forward(params, ModelConfig(features=8, max_disp=16), left, left)
    with pytest.raises(ValueError, match="params must be the StereoNet state dict as NumPy arrays"):
        forward([1], cfg, left, left)


# ---- checkpoints


def test_checkpoint_round_trip(rng, tmp_path):
    cfg = ModelConfig(**TINY, aggregation="no-proposals")
    net = random_net(rng, cfg, torch.float32)
    optimizer = torch.optim.Adam(net.parameters())
    net(*torch.rand(2, 1, 3, 8, 16)).mean().backward()
    optimizer.step()
    path = save_checkpoint(tmp_path / "model.pt", net, optimizer=optimizer, extra={"epoch": 3, "epe": 1.5})
    assert sorted(os.listdir(tmp_path)) == ["model.pt"]                  # no temporary file left
    loaded, ckpt = load_checkpoint(str(path), config=cfg)
    assert loaded.config == cfg and not loaded.training
    assert ckpt["format"] == FORMAT and ckpt["config"] == cfg.to_dict() and ckpt["extra"]["epoch"] == 3
    torch.optim.Adam(loaded.parameters()).load_state_dict(ckpt["optimizer"])
    left, right = torch.rand(2, 1, 3, 9, 18)
    with torch.no_grad():
        assert torch.equal(net.eval()(left, right), loaded(left, right))
    save_checkpoint(path, net.double())                                  # overwrite; dtype comes back
    assert next(load_checkpoint(path)[0].parameters()).dtype == torch.float64


def test_save_refuses_what_it_cannot_store(tmp_path):
    with pytest.raises(ValueError, match="model must be a StereoNet, got Linear"):
        save_checkpoint(tmp_path / "m.pt", nn.Linear(2, 2))
    with pytest.raises(ValueError, match="extra must be a dict or None, got list"):
        save_checkpoint(tmp_path / "m.pt", StereoNet(ModelConfig(**TINY)), extra=[1])
    assert os.listdir(tmp_path) == []


@pytest.fixture
def saved(tmp_path):
    cfg = ModelConfig(**TINY)
    return save_checkpoint(tmp_path / "good.pt", StereoNet(cfg)), cfg


def test_load_refuses_truncated_and_garbage_files(saved, tmp_path, rng):
    path, _ = saved
    data = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "noise.pt").write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    (tmp_path / "empty.pt").write_bytes(b"")
    for name in ("cut.pt", "noise.pt", "empty.pt"):
        with pytest.raises(ValueError, match=rf"{name} is not a readable checkpoint"):
            load_checkpoint(tmp_path / name)
    with pytest.raises(FileNotFoundError, match="missing.pt does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="is not a file"):
        load_checkpoint(tmp_path)


def test_load_refuses_weights_that_are_not_finite(saved, tmp_path):
    """A network with a NaN weight returns a map of NaN: refused at loading, with the tensor named."""
    path, cfg = saved
    ckpt = torch.load(path, weights_only=True)
    key = next(k for k, v in ckpt["model"].items() if v.is_floating_point())
    ckpt["model"][key] = ckpt["model"][key].clone().fill_(float("nan"))
    torch.save(ckpt, tmp_path / "nan.pt")
    want = rf"nan\.pt: the weights hold NaN or infinite values \({re.escape(key)}"
    with pytest.raises(ValueError, match=want):
        load_checkpoint(tmp_path / "nan.pt")


def test_load_refuses_torch_files_that_are_not_ours(saved, tmp_path):
    path, cfg = saved
    torch.save({"weight": torch.zeros(3)}, tmp_path / "other.pt")
    torch.save([torch.zeros(3)], tmp_path / "list.pt")
    for name in ("other.pt", "list.pt"):
        with pytest.raises(ValueError, match=rf"{name} is not a stereo_edu checkpoint"):
            load_checkpoint(tmp_path / name)
    ckpt = torch.load(path, weights_only=True)
    torch.save({**ckpt, "format": "stereo_edu.checkpoint/0"}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="has checkpoint format 'stereo_edu.checkpoint/0'"):
        load_checkpoint(tmp_path / "old.pt")
    torch.save({**ckpt, "config": {**ckpt["config"], "max_disp": 7}}, tmp_path / "badcfg.pt")
    with pytest.raises(ValueError, match="badcfg.pt holds an invalid config: max_disp must be even"):
        load_checkpoint(tmp_path / "badcfg.pt")
    state = dict(ckpt["model"])
    del state["features.head.bias"]
    state["cost_net.layer37.bias"] = torch.zeros(2)
    torch.save({**ckpt, "model": state}, tmp_path / "state.pt")
    with pytest.raises(ValueError, match=r"state.pt: the stored state dict does not fit StereoNet.*"
                                         r"missing: features.head.bias; wrong shape: cost_net.layer37.bias "
                                         r"\(2,\) \(model \(1,\)\)"):
        load_checkpoint(tmp_path / "state.pt")


def test_load_names_the_fields_of_a_different_config(saved):
    path, cfg = saved
    with pytest.raises(ValueError, match=r"different config: proposals = 4 \(checkpoint\) vs 8 \(asked\); "
                                         r"max_disp = 16 \(checkpoint\) vs 32 \(asked\)"):
        load_checkpoint(path, config=ModelConfig(features=4, max_disp=32))
    assert load_checkpoint(path, config=cfg.to_dict())[0].config == cfg


class _Payload:
    """Unpickling this runs ``open(marker, "w")``: what a malicious checkpoint would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


class _System:
    """Unpickling this runs ``os.system(command)``."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def test_load_never_runs_a_pickle_payload(saved, tmp_path):
    path, _ = saved
    marker = tmp_path / "pwned"
    ckpt = torch.load(path, weights_only=True)
    torch.save({**ckpt, "extra": _Payload(marker)}, tmp_path / "evil.pt")      # in a good-looking checkpoint
    with open(tmp_path / "evil.pkl", "wb") as f:
        pickle.dump(_Payload(marker), f, protocol=2)                                 # a bare pickle
    for name in ("evil.pt", "evil.pkl"):
        with pytest.raises(ValueError, match=rf"{name} was refused: unpickling it would load the Python "
                                             r"object (io|builtins)\.open, and checkpoints are read with "
                                             r"weights_only=True") as err:
            load_checkpoint(tmp_path / name)
        assert "weights_only=False" not in str(err.value)
    assert not marker.exists()
    torch.save({**ckpt, "extra": _System("true")}, tmp_path / "system.pt")       # a module torch blocks
    with pytest.raises(ValueError, match=r"system.pt was refused: unpickling it would load the Python "
                                         r"object (posix|nt)\.system") as err:
        load_checkpoint(tmp_path / "system.pt")
    assert "weights_only=False" not in str(err.value)
    torch.load(tmp_path / "evil.pt", weights_only=False).get("extra").close()   # the payload has teeth
    assert marker.exists()


def test_the_networks_kernels_leave_torchs_thread_count_as_it_was():
    # Numba's OpenMP layer shares libgomp with torch: a kernel started from the network's path
    # (the shipped network's compiled soft-argmin and sum-fusion filter) must not reset torch's count.
    left = np.random.default_rng(0).integers(0, 256, (48, 96, 3), dtype=np.uint8)
    right = np.roll(left, -4, axis=1)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        se.match(left, right, 16, method="two-stream")
        se.match(left, right, 16, method="sgm+two-stream")
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, dict(rtol=1e-7, atol=1e-9)),
                                        (torch.float32, dict(rtol=1e-5, atol=1e-5))])
def test_inference_from_layer_37_phases_equals_the_cost_path(rng, dtype, tol):
    net = random_net(rng, ModelConfig(**TINY, fusion="sum"), dtype=dtype)
    left, right = (torch.from_numpy(rng.random((2, 3, 19, 37))).to(dtype) for _ in range(2))
    with torch.no_grad():
        fast = net(left, right)                                  # the sum fusion reads layer 37's phases
        volumes = net(left, right, return_volumes=True)          # C0 interleaved, then the fusion
    assert fast.shape == (2, 19, 37) and fast.dtype == dtype and fast.std() > 0.1
    torch.testing.assert_close(fast, volumes["disp"], **tol)
