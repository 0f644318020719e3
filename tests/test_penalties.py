"""The penalty network (stereo_edu.nn.network.penalties) and its NumPy twin (ref.network.penalties)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_edu.checks import as_image
from stereo_edu.nn.network.penalties import SCALE_RANGE, PenaltyNet, load, save
from stereo_edu.ref.network import penalties as ref


def _net(seed=0, width=6, dtype=torch.float64) -> PenaltyNet:
    torch.manual_seed(seed)
    net = PenaltyNet(width).to(dtype)
    for p in net.parameters():
        torch.nn.init.normal_(p, 0, 0.3)
    return net


def _params(net):
    return {k: v.detach().numpy() for k, v in net.state_dict().items()}


@pytest.mark.parametrize("shape", [(16, 32), (17, 23), (9, 5), (1, 1)])
def test_torch_equals_the_numpy_twin_in_float64(shape):
    net = _net()
    image = as_image(np.random.default_rng(1).integers(0, 256, (*shape, 3)).astype(np.uint8), "image")
    out = net(torch.from_numpy(image.transpose(2, 0, 1).copy()).double()[None])[0].detach().numpy()
    np.testing.assert_allclose(out, ref.penalties(_params(net), image), rtol=1e-12, atol=0)


def test_float32_agrees_loosely():
    net = _net(2, dtype=torch.float32)
    image = np.random.default_rng(2).random((20, 31, 3)).astype(np.float32)
    out = net(torch.from_numpy(image.transpose(2, 0, 1).copy())[None])[0].detach().numpy()
    np.testing.assert_allclose(out, ref.penalties(_params(net), image), rtol=1e-5, atol=0)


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
        ref.penalties(_params(_net()), image)


def test_the_network_refuses_images_that_are_not_rgb_tensors():
    with pytest.raises(ValueError, match=r"image must have shape \(B, 3, H, W\) \(RGB\)"):
        PenaltyNet()(torch.zeros(1, 1, 4, 4))
