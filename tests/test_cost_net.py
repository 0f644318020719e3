import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from stereo_edu.nn.network.cost_net import (
    CostNet,
    PhaseConvTranspose3d,
    conv3d,
    cost_net_flops,
    interleave,
    phase_weight,
    volume_conv,
)
from stereo_edu.nn.network.volume import feature_volume
from stereo_edu.ref.network.cost_net import GROUPS, MULTIPLE, cost_net, table2
from tests.helpers import randomize_batch_norms

TIGHT = dict(rtol=1e-7, atol=1e-9)
LOOSE = dict(rtol=1e-4, atol=1e-5)


def _net(rng, features=4, dtype=torch.float64):
    """A CostNet in eval mode with random weights and random, non-trivial batch-norm statistics."""
    torch.manual_seed(int(rng.integers(1 << 31)))
    net = CostNet(features).to(dtype).eval()
    randomize_batch_norms(net, rng)
    with torch.no_grad():
        net.layer37.bias.fill_(0.3)
    return net


def _params(net):
    return {k: v.detach().numpy() for k, v in net.state_dict().items()}


# ---- NumPy == torch


SIZES = [((4, 8, 16), (8, 16, 32)),       # half-res (D2, H2, W2) and full (D, H, W): pads every axis
         ((5, 9, 15), (10, 18, 30)),       # odd half-res sizes
         ((4, 9, 15), (8, 17, 29))]        # odd full H, W: ceil(n / 2) at half resolution


@pytest.mark.parametrize("half, size", SIZES)
def test_numpy_equals_torch_float64(rng, half, size):
    net = _net(rng)
    volume = rng.standard_normal((2, 8, *half))                      # (B, 2F, D2, H2, W2)
    out = net(torch.from_numpy(volume), size=size)
    assert out.shape == (2, *size) and out.dtype == torch.float64
    params = _params(net)
    for b in range(2):
        want = cost_net(params, volume[b], size=size)
        assert want.shape == size and want.dtype == np.float64
        np.testing.assert_allclose(out[b].detach().numpy(), want, **TIGHT)
    assert out.std() > 0.05                                          # not a constant: the test has teeth


def test_numpy_equals_torch_float32(rng):
    net = _net(rng, dtype=torch.float32)
    volume = rng.standard_normal((1, 8, 5, 9, 15)).astype(np.float32)
    out = net(torch.from_numpy(volume), size=(10, 18, 30))
    want = cost_net(_params(net), volume[0], size=(10, 18, 30))
    assert out.dtype == torch.float32 and want.dtype == np.float32
    np.testing.assert_allclose(out[0].detach().numpy(), want, **LOOSE)


def test_numpy_follows_the_volume_dtype(rng):
    params = _params(_net(rng))                                      # float64 weights, cast to the volume's
    volume = rng.standard_normal((8, 2, 3, 4))
    assert cost_net(params, volume).dtype == np.float64
    assert cost_net(params, volume.astype(np.float32)).dtype == np.float32


def test_default_size_doubles_every_axis(rng):
    net = _net(rng, features=2)
    volume = torch.from_numpy(rng.standard_normal((1, 4, 3, 5, 7)))
    assert net(volume).shape == (1, 6, 10, 14)
    assert cost_net(_params(net), volume[0].numpy()).shape == (6, 10, 14)


def test_padding_is_zeros_at_the_far_end(rng):
    net = _net(rng, features=2)
    volume = torch.from_numpy(rng.standard_normal((1, 4, 3, 5, 7)))
    padded = torch.zeros(1, 4, MULTIPLE, MULTIPLE, MULTIPLE, dtype=torch.float64)
    padded[:, :, :3, :5, :7] = volume                                # zeros after the data on every axis
    want = net(padded)                                               # already a multiple: no padding inside
    assert want.shape == (1, 32, 32, 32)
    torch.testing.assert_close(net(volume, size=(6, 9, 13)), want[:, :6, :9, :13], rtol=1e-12, atol=1e-12)
    front = torch.zeros_like(padded)
    front[:, :, -3:, -5:, -7:] = volume                              # padding first would move the data
    assert not torch.allclose(net(front)[:, -6:, -10:, -14:], net(volume))


def test_train_mode_runs_and_gives_the_shape(rng):
    net = _net(rng, features=2).train()
    out = net(torch.from_numpy(rng.standard_normal((2, 4, 2, 3, 4))), size=(4, 5, 8))
    assert out.shape == (2, 4, 5, 8)


def test_gradcheck_of_a_tiny_cost_net(rng):
    net = _net(rng, features=1)
    volume = torch.from_numpy(rng.standard_normal((1, 2, 2, 2, 3))).requires_grad_()
    names = ("layer37.weight", "layer19.bn.weight")                  # the last conv and the first BN scale
    weights = [dict(net.named_parameters())[k].detach().clone().requires_grad_() for k in names]

    def forward(v, *ws):
        params = dict(net.named_parameters(), **dict(zip(names, ws, strict=True)))
        return torch.func.functional_call(net, params, (v,), {"size": (4, 4, 5)})

    assert torch.autograd.gradcheck(forward, (volume, *weights))


# ---- architecture and arithmetic


def test_state_dict_reads_like_table2():
    net = CostNet(4)
    shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    for name, c_in, c_out, _, transposed in table2(4):
        key = f"{name}.weight" if name == "layer37" else f"{name}.conv.weight"
        assert shapes[key] == ((c_in, c_out) if transposed else (c_out, c_in)) + (3, 3, 3)
    assert shapes["layer21.conv.weight"] == (8, 8, 3, 3, 3)         # GC-Net: layer 21 reads the volume
    assert shapes["layer37.bias"] == (1,) and "layer37.bn.weight" not in shapes
    assert {k.split(".")[0] for k in shapes} == {f"layer{i}" for i in range(19, 38)}


def test_parameter_count_of_the_paper_width():
    assert sum(p.numel() for p in CostNet(32).parameters()) == 2_685_217


def test_flops_reproduce_the_paper_network_at_128x256():
    gflop = {k: round(v / 1e9, 1) for k, v in cost_net_flops(32, 64, 128, 256).items()}
    assert gflop == {"19-20": 43.5, "21-23": 21.7, "24-32": 3.2, "33-37": 5.1, "total": 73.6}


def _hooked_flops(net, volume, size):
    """2 x multiply-adds of every conv, counted from the tensors that really flow through the module."""
    counts = {}

    def hook(module, inputs, output):
        conv = getattr(module, "conv", module)        # a unit (its conv runs folded with its BN) or layer 37
        coarse = output if isinstance(conv, nn.Conv3d) else inputs[0]
        other = conv.in_channels if isinstance(conv, nn.Conv3d) else conv.out_channels
        counts[module] = 2 * 27 * coarse.numel() * other
    convs = {m: n for n, m in net.named_children()}
    handles = [m.register_forward_hook(hook) for m in convs]
    net(volume, size=size)
    for h in handles:
        h.remove()
    return {int(convs[m].split(".")[0][5:]): v for m, v in counts.items()}


@pytest.mark.parametrize("half, size", [((4, 8, 16), (8, 16, 32)), ((5, 9, 15), (10, 17, 30)),
                                        ((17, 3, 2), (34, 5, 4))])
def test_flops_match_the_module(rng, half, size):
    net = CostNet(2).eval()
    by_layer = _hooked_flops(net, torch.zeros(1, 4, *half), size)
    assert sorted(by_layer) == list(range(19, 38))
    want = {g: sum(by_layer[i] for i in indices) for g, indices in GROUPS.items()}
    want["total"] = sum(by_layer.values())
    assert cost_net_flops(2, *size) == want


# ---- errors


@pytest.mark.parametrize("features", [0, -2, 2.0, True, "32"])
def test_bad_features(features):
    with pytest.raises(ValueError, match=rf"features must be a positive integer .*got {features!r}"):
        CostNet(features)
    with pytest.raises(ValueError, match="features must be a positive integer"):
        cost_net_flops(features, 64, 128, 256)


def test_channel_mismatch(rng):
    net = _net(rng, features=2)
    with pytest.raises(ValueError, match=r"volume must have 2 \* features = 4 channels for "
                                         r"CostNet\(features=2\), got 6 \(volume shape \(1, 6, 2, 3, 4\)\)"):
        net(torch.zeros(1, 6, 2, 3, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"volume must have 2 F = 4 channels for params with F = 2, got 6"):
        cost_net(_params(net), np.zeros((6, 2, 3, 4)))


@pytest.mark.parametrize("size, got", [((9, 6, 8), r"got \(9, 6, 8\)"), ((4, 4, 8), r"got \(4, 4, 8\)"),
                                       ((4, 6), r"got \(4, 6\)"), ((4.0, 6, 8), r"got \(4.0, 6, 8\)"),
                                       ([4, 6, 9], r"got \[4, 6, 9\]")])
def test_bad_size(rng, size, got):
    net = _net(rng, features=2)
    match = (r"size must be the full-resolution \(D, H, W\), each 2 n - 1 or 2 n of the volume's "
             rf"\(D2, H2, W2\) = \(2, 3, 4\): D in 3..4, H in 5..6, W in 7..8; {got}")
    with pytest.raises(ValueError, match=match):
        net(torch.zeros(1, 4, 2, 3, 4, dtype=torch.float64), size=size)
    with pytest.raises(ValueError, match=match):
        cost_net(_params(net), np.zeros((4, 2, 3, 4)), size=size)


@pytest.mark.parametrize("volume, match", [
    (torch.zeros(4, 2, 3, 4),
     r"volume must be a float tensor \(B, 2F, D2, H2, W2\), got shape \(4, 2, 3, 4\)"),
    (torch.zeros(1, 4, 2, 3, 4, dtype=torch.int64), "got shape \\(1, 4, 2, 3, 4\\) and dtype torch.int64"),
    (np.zeros((1, 4, 2, 3, 4)), "volume must be a torch tensor"),
])
def test_torch_bad_volume(volume, match):
    with pytest.raises(ValueError, match=match):
        CostNet(2)(volume)


def test_numpy_bad_inputs(rng):
    params = _params(_net(rng, features=2))
    with pytest.raises(ValueError, match=r"volume must be a float \(2F, D2, H2, W2\) array, got an array of "
                                         r"shape \(1, 4, 2, 3, 4\)"):
        cost_net(params, np.zeros((1, 4, 2, 3, 4)))
    with pytest.raises(ValueError, match="params must be the state dict of a CostNet as NumPy arrays"):
        cost_net({"layer20.conv.weight": np.zeros((2, 2, 3, 3, 3))}, np.zeros((4, 2, 3, 4)))
    with pytest.raises(ValueError, match=r"params\['layer19.conv.weight'\] must have shape "
                                         r"\(F, 2F, 3, 3, 3\), got \(2, 3, 3, 3, 3\)"):
        cost_net({"layer19.conv.weight": np.zeros((2, 3, 3, 3, 3))}, np.zeros((4, 2, 3, 4)))
    for key in ("layer30.conv.weight", "layer37.weight"):
        incomplete = {k: v for k, v in params.items() if k != key}
        with pytest.raises(ValueError, match=f"params has no '{key}'"):
            cost_net(incomplete, np.zeros((4, 2, 3, 4)))


@pytest.mark.parametrize("args, match", [((32, 0, 128, 256), "max_disp must be a positive integer, got 0"),
                                         ((32, 64, 0, 256), "H must be a positive integer, got 0"),
                                         ((32, 64, 128, 2.5), "W must be a positive integer, got 2.5")])
def test_flops_bad_sizes(args, match):
    with pytest.raises(ValueError, match=match):
        cost_net_flops(*args)


def test_odd_max_disp_is_refused(rng):
    net = _net(rng, features=2)
    volume = torch.zeros(1, 4, 4, 5, 6, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"max_disp \(size\[0\]\) must be even, got 7"):
        net(volume, size=(7, 10, 12))
    params = _params(net)
    with pytest.raises(ValueError, match="must be even, got 7"):
        cost_net(params, volume[0].numpy(), size=(7, 10, 12))


# ---- layer 37 by output phase

@pytest.mark.parametrize("out_ch, bias", [(1, True), (3, False)])
@pytest.mark.parametrize("shape", [(2, 4, 3, 5, 8), (1, 4, 1, 1, 1), (1, 4, 2, 7, 1)])
def test_phase_transposed_conv_equals_the_transposed_conv(rng, shape, out_ch, bias):
    up = PhaseConvTranspose3d(shape[1], out_ch, bias=bias).double()
    x = torch.from_numpy(rng.standard_normal(shape)).requires_grad_()
    got, want = up(x), nn.ConvTranspose3d.forward(up, x)
    assert got.shape == (shape[0], out_ch, *(2 * n for n in shape[2:]))
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    g = torch.from_numpy(rng.standard_normal(tuple(got.shape)))
    grads = [torch.autograd.grad(y, [x, *up.parameters()], g) for y in (got, want)]
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_phase_transposed_conv_channels_last_float32(rng):
    up = PhaseConvTranspose3d(8, 1)
    x = torch.from_numpy(rng.standard_normal((2, 8, 4, 6, 10)).astype(np.float32))
    x = x.contiguous(memory_format=torch.channels_last_3d)
    torch.testing.assert_close(up(x), nn.ConvTranspose3d.forward(up, x), rtol=1e-5, atol=1e-5)


def test_gradcheck_phase_transposed_conv(rng):
    up = PhaseConvTranspose3d(2, 1).double()
    x = torch.from_numpy(rng.standard_normal((1, 2, 2, 3, 2))).requires_grad_()
    assert torch.autograd.gradcheck(up, (x,))


# ---- inference without autograd on a CPU (CostNet._infer)

INFER_SIZES = [(2, (4, 8, 16), (8, 16, 32)),        # (B, half-res (D2, H2, W2), full (D, H, W))
               (2, (5, 9, 15), (10, 17, 29)),        # odd sizes: padded on every axis, odd full H, W
               (1, (16, 5, 7), (32, 9, 14)),         # D2 already a multiple of 16: no padding along D
               (1, (17, 3, 2), (34, 5, 4)),
               (3, (1, 1, 1), (2, 1, 2))]


def _with_and_without_autograd(net, volume, size):
    with torch.no_grad():
        fast = net(volume, size=size)
    return fast, net(volume, size=size)                              # autograd on: the layers one by one


@pytest.mark.parametrize("B, half, size", INFER_SIZES)
def test_inference_equals_the_layers_float64(rng, B, half, size):
    net = _net(rng, features=2)
    volume = torch.from_numpy(rng.standard_normal((B, 4, *half)))
    fast, want = _with_and_without_autograd(net, volume, size)
    assert fast.shape == (B, *size) and fast.dtype == torch.float64 and fast.is_contiguous()
    torch.testing.assert_close(fast, want, **TIGHT)
    params = _params(net)
    np.testing.assert_allclose(fast[0].numpy(), cost_net(params, volume[0].numpy(), size=size), **TIGHT)
    padded = torch.zeros(B, 4, *(-(-n // MULTIPLE) * MULTIPLE for n in half), dtype=torch.float64)
    padded[:, :, :half[0], :half[1], :half[2]] = volume              # the padding made by hand: train layout
    net.train()
    for m in net.modules():
        if isinstance(m, nn.BatchNorm3d):
            m.eval()                                                 # running statistics, plain layout
    plain = net(padded)[:, :size[0], :size[1], :size[2]]
    torch.testing.assert_close(fast, plain, **TIGHT)


@pytest.mark.parametrize("B, half, size", INFER_SIZES[:3])
def test_inference_equals_the_layers_float32(rng, B, half, size):
    net = _net(rng, features=2, dtype=torch.float32)
    volume = torch.from_numpy(rng.standard_normal((B, 4, *half)).astype(np.float32))
    fast, want = _with_and_without_autograd(net, volume, size)
    assert fast.dtype == torch.float32
    torch.testing.assert_close(fast, want, **LOOSE)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_inference_by_the_transposed_kernel_equals_the_layers(rng, monkeypatch, dtype, tol):
    from stereo_edu.nn.network import cost_net as module

    monkeypatch.setattr(module, "_ONEDNN_MIN", 0)                   # layers 33-36 by conv_transpose3d
    net = _net(rng, features=2, dtype=dtype)
    volume = torch.from_numpy(rng.standard_normal((2, 4, 5, 9, 15))).to(dtype)
    fast, want = _with_and_without_autograd(net, volume, (10, 17, 29))
    torch.testing.assert_close(fast, want, **tol)


def test_inference_leaves_the_weights_and_the_volume_as_they_were(rng):
    net = _net(rng, features=2, dtype=torch.float32)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    volume = torch.from_numpy(rng.standard_normal((1, 4, 5, 9, 15)).astype(np.float32))
    kept = volume.clone()
    with torch.no_grad():
        net(volume, size=(10, 17, 29))
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    assert torch.equal(volume, kept) and not net.training


@pytest.mark.parametrize("size", [(8, 12, 14), (7, 11, 13), (1, 2, 1)])
def test_phase_weight_and_interleave_equal_the_transposed_conv(rng, size):
    x = torch.from_numpy(rng.standard_normal((2, 3, 4, 6, 7)))
    weight = torch.from_numpy(rng.standard_normal((3, 2, 3, 3, 3)))
    y = F.conv3d(x, phase_weight(weight), padding=1)                 # (2, 16, 5, 7, 8)
    want = F.conv_transpose3d(x, weight, stride=2, padding=1, output_padding=1)[:, :, :size[0], :size[1],
                                                                                 :size[2]]
    out = interleave(y, torch.empty(2, 2, *size, dtype=torch.float64))
    torch.testing.assert_close(out, want, **TIGHT)
    strided = torch.empty(2, 2, *size, dtype=torch.float64).contiguous(memory_format=torch.channels_last_3d)
    assert torch.equal(interleave(y, strided), out)                  # the same copy, into other strides


@pytest.mark.parametrize("stride, padding", [(1, 1), (2, (3, 1, 3)), (1, (3, 2, 2))])
def test_conv3d_by_onednn_equals_conv3d(rng, stride, padding):
    x = torch.from_numpy(rng.standard_normal((2, 4, 5, 6, 7)).astype(np.float32))
    x = x.contiguous(memory_format=torch.channels_last_3d)
    weight = torch.from_numpy(rng.standard_normal((3, 4, 3, 3, 3)).astype(np.float32))
    bias = torch.from_numpy(rng.standard_normal(3).astype(np.float32))
    got = conv3d(x, weight, bias, stride, padding)
    torch.testing.assert_close(got, F.conv3d(x, weight, bias, stride, padding), **LOOSE)
    assert got.is_contiguous(memory_format=torch.channels_last_3d)


# ---- layers 19 and 21 from the features (volume_conv, CostNet.from_features)

CONV_CASES = [(2, 5, 9, 4), (2, 5, 9, 9),        # (B, H, W, D): odd sizes, D from small to W
              (1, 6, 12, 11), (3, 3, 7, 1), (1, 4, 8, 2), (2, 7, 13, 6)]


@pytest.mark.parametrize("B, H, W, D", CONV_CASES)
@pytest.mark.parametrize("stride, padding", [(1, (1, 1, 1)), (1, (3, 2, 2)), (1, (3, 3, 2)), (1, (2, 1, 3)),
                                             (2, (1, 1, 1)), (2, (3, 3, 3)), (2, (3, 1, 3)), (2, (1, 3, 1))])
@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_volume_conv_equals_the_conv_of_the_volume(rng, B, H, W, D, stride, padding, dtype, tol):
    feat_left, feat_right = torch.from_numpy(rng.standard_normal((2, B, 3, H, W))).to(dtype)
    weight = torch.from_numpy(rng.standard_normal((5, 6, 3, 3, 3))).to(dtype)
    bias = torch.from_numpy(rng.standard_normal(5)).to(dtype)
    with torch.no_grad():
        want = F.conv3d(feature_volume(feat_left, feat_right, D), weight, bias, stride, padding)
        got = volume_conv(feat_left, feat_right, D, weight, bias, stride, padding)
        assert got.shape == want.shape and got.is_contiguous(memory_format=torch.channels_last_3d)
        torch.testing.assert_close(got, want, **tol)
        relu = volume_conv(feat_left, feat_right, D, weight, None, stride, padding, relu=True)
        torch.testing.assert_close(relu, torch.relu(want - bias.view(1, -1, 1, 1, 1)), **tol)
    x = min(D, W - 1)
    assert want[:, :, :, :, :x].std() > 0.1             # the border columns x < d are in the comparison


FEATURE_SIZES = [c for c in INFER_SIZES if c[1][0] <= c[1][2]] + [(2, (7, 5, 7), (14, 9, 13)),   # D2 = W2
                                                                   (1, (9, 3, 12), (18, 6, 23))]


@pytest.mark.parametrize("B, half, size", FEATURE_SIZES)
@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_from_features_equals_the_layers_on_the_volume(rng, B, half, size, dtype, tol):
    net = _net(rng, features=2, dtype=dtype)
    D2, H2, W2 = half
    feat_left, feat_right = torch.from_numpy(rng.standard_normal((2, B, 2, H2, W2))).to(dtype)
    with torch.no_grad():
        fast = net.from_features(feat_left, feat_right, D2, size)
        built = net(feature_volume(feat_left, feat_right, D2), size=size)
    want = net(feature_volume(feat_left, feat_right, D2), size=size)     # autograd on: the layers one by one
    assert fast.shape == (B, *size) and fast.dtype == dtype
    torch.testing.assert_close(fast, want, **tol)
    torch.testing.assert_close(fast, built, **tol)


def test_from_features_with_autograd_is_the_volume_path_bit_for_bit(rng):
    net = _net(rng, features=2, dtype=torch.float32).train()
    feat_left, feat_right = torch.from_numpy(rng.standard_normal((2, 2, 2, 5, 9)).astype(np.float32))
    torch.manual_seed(0)
    got = net.from_features(feat_left, feat_right, 4, (8, 10, 18))
    torch.manual_seed(0)
    want = net(feature_volume(feat_left, feat_right, 4), size=(8, 10, 18))
    assert torch.equal(got, want) and got.requires_grad


def test_from_features_refuses_bad_features(rng):
    net = _net(rng, features=2)
    feat = torch.zeros(1, 3, 4, 6, dtype=torch.float64)
    with torch.no_grad(), pytest.raises(ValueError, match="features = 2 channels"):
        net.from_features(feat, feat, 2)
    with torch.no_grad(), pytest.raises(ValueError, match="feat_right"):
        net.from_features(feat[:, :2], feat[:, :2, :3], 2)
    with torch.no_grad(), pytest.raises(ValueError, match="max_disp"):
        net.from_features(feat[:, :2], feat[:, :2], 7)


@pytest.mark.parametrize("B, half, size", FEATURE_SIZES)
@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_phases_interleaved_are_the_cost_of_the_features(rng, B, half, size, dtype, tol):
    from stereo_edu.ref.network.two_stream import from_phases

    net = _net(rng, features=2, dtype=dtype)
    D2, H2, W2 = half
    feat_left, feat_right = torch.from_numpy(rng.standard_normal((2, B, 2, H2, W2))).to(dtype)
    with torch.no_grad():
        phases = net.phases(feat_left, feat_right, D2, size)
        fast = net.from_features(feat_left, feat_right, D2, size)
    want = net(feature_volume(feat_left, feat_right, D2), size=size)     # autograd on: the layers one by one
    assert phases.shape[0] == B and phases.shape[-1] == 8 and phases.dtype == dtype
    got = torch.stack([torch.from_numpy(from_phases(p, size)) for p in phases.numpy()])
    torch.testing.assert_close(got, fast, rtol=0, atol=0)
    torch.testing.assert_close(got, want.detach(), **tol)
    with pytest.raises(ValueError, match="eval mode, without autograd"):
        net.phases(feat_left, feat_right, D2, size)
