import numpy as np
import pytest
import torch

from stereo_edu.nn.images import to_batch
from stereo_edu.nn.network import two_stream as nts
from stereo_edu.ref.network import two_stream as ts

TIGHT = dict(rtol=1e-7, atol=1e-9)      # float64 references against torch
LOOSE = dict(rtol=1e-4, atol=1e-5)      # float32
D, H, W = 6, 7, 9


def _randomise(module: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Non-trivial weights and biases, so that every term of every layer counts."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype) * 0.5)
    return module


def _params(module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy() for k, v in module.state_dict().items()}


def _inputs(rng, dtype=np.float64):
    cost = rng.standard_normal((D, H, W)).astype(dtype)
    image = rng.random((H, W, 3)).astype(dtype)
    return cost, image


def _t_cost(cost):
    return torch.from_numpy(np.ascontiguousarray(cost))[None]                   # (1, D, H, W)


def _max_loops(P, G):
    """max_g P(g, d, h, w) * G(g, h, w), cell by cell."""
    n_g, n_d, n_h, n_w = P.shape
    out = np.empty((n_d, n_h, n_w))
    for d in range(n_d):
        for y in range(n_h):
            for x in range(n_w):
                out[d, y, x] = max(P[g, d, y, x] * G[g, y, x] for g in range(n_g))
    return out


# ---- NumPy against torch with copied weights


@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_proposal_stream_matches_numpy(rng, dtype, tol):
    net = _randomise(nts.ProposalStream(3)).to(dtype)
    cost, _ = _inputs(rng, np.float64 if dtype == torch.float64 else np.float32)
    got = net(_t_cost(cost))[0].detach().numpy()
    want = ts.proposals(_params(net), cost, prefix="")
    assert got.shape == want.shape == (3, D, H, W) and want.dtype == cost.dtype
    np.testing.assert_allclose(got, want, **tol)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_guidance_stream_matches_numpy_and_sums_to_one(rng, dtype, tol):
    net = _randomise(nts.GuidanceStream(4, 5)).to(dtype)
    _, image = _inputs(rng, np.float64 if dtype == torch.float64 else np.float32)
    got = net(to_batch(image))[0].detach().numpy()
    want = ts.guidance(_params(net), image, prefix="")
    assert got.shape == want.shape == (4, H, W) and want.dtype == image.dtype
    np.testing.assert_allclose(got, want, **tol)
    np.testing.assert_allclose(got.sum(axis=0), 1, rtol=1e-6)
    np.testing.assert_allclose(want.sum(axis=0), 1, rtol=1e-6)
    assert (want >= 0).all() and np.ptp(want) > 0.05               # not uniform: the weights matter


def test_guidance_reads_uint8_like_its_float_image(rng):
    net = _randomise(nts.GuidanceStream(3, 4)).double()
    image8 = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    np.testing.assert_allclose(ts.guidance(_params(net), image8, prefix=""),
                               ts.guidance(_params(net), image8 / np.float32(255), prefix=""), rtol=1e-6)


def test_fuse_is_the_max_of_the_weighted_proposals(rng):
    P, G = rng.standard_normal((4, D, H, W)), rng.random((4, H, W))
    want = _max_loops(P, G)
    np.testing.assert_allclose(ts.fuse(P, G), want, rtol=1e-15)
    got = nts.fuse(torch.from_numpy(P)[None], torch.from_numpy(G)[None])[0].numpy()
    np.testing.assert_allclose(got, want, rtol=1e-15)
    got32 = nts.fuse(torch.from_numpy(P).float()[None], torch.from_numpy(G).float()[None])[0].numpy()
    np.testing.assert_allclose(got32, want, **LOOSE)


def test_fuse_sum_is_the_guidance_weighted_sum(rng):
    P, G = rng.standard_normal((4, D, H, W)), rng.random((4, H, W))
    want = sum(P[g] * G[g] for g in range(4))
    np.testing.assert_allclose(ts.fuse(P, G, "sum"), want, rtol=1e-13)
    got = nts.fuse(torch.from_numpy(P)[None], torch.from_numpy(G)[None], "sum")[0].numpy()
    np.testing.assert_allclose(got, want, rtol=1e-13)


def test_fuse_sum_of_copies_is_the_copy_whatever_the_guidance(rng):
    """Weights that sum to 1 over G leave G identical proposals as they are: the start of fusion="sum"."""
    cost, image = _inputs(rng)
    net = _randomise(nts.TwoStream(3, 4, fusion="sum")).double()
    net.proposal.reset_identity()
    torch.testing.assert_close(net(_t_cost(cost), to_batch(image)), _t_cost(cost))
    max_net = _randomise(nts.TwoStream(3, 4)).double()
    max_net.proposal.reset_identity()                    # the max of the same copies scales them
    assert not torch.allclose(max_net(_t_cost(cost), to_batch(image)), _t_cost(cost))


@pytest.mark.parametrize("fusion", ts.FUSIONS)
@pytest.mark.parametrize("mode", ts.MODES)
@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_two_stream_matches_numpy_in_every_mode(rng, mode, fusion, dtype, tol):
    net = _randomise(nts.TwoStream(3, 4, mode=mode, fusion=fusion)).to(dtype)
    cost, image = _inputs(rng, np.float64 if dtype == torch.float64 else np.float32)
    got = net(_t_cost(cost), to_batch(image))[0].detach().numpy()
    want = ts.two_stream(_params(net), cost, image, mode=mode, fusion=fusion)
    assert want.shape == (D, H, W) and want.dtype == cost.dtype
    np.testing.assert_allclose(got, want, **tol)


def test_two_stream_prefix_reads_a_nested_state_dict(rng):
    outer = torch.nn.Module()
    outer.aggregation = _randomise(nts.TwoStream(3, 4)).double()
    cost, image = _inputs(rng)
    want = outer.aggregation(_t_cost(cost), to_batch(image))[0].detach().numpy()
    got = ts.two_stream(_params(outer), cost, image, prefix="aggregation.")
    np.testing.assert_allclose(got, want, **TIGHT)


def test_modes_and_streams(rng):
    cost, image = _inputs(rng)
    c, i = _t_cost(cost), to_batch(image)
    net = _randomise(nts.TwoStream(3, 4)).double()
    out, P, Gw = net(c, i, return_streams=True)
    assert P.shape == (1, 3, D, H, W) and Gw.shape == (1, 3, H, W)
    torch.testing.assert_close(out, nts.fuse(P, Gw))
    torch.testing.assert_close(P, net.proposal(c))
    no_g = nts.TwoStream(3, 4, mode="no-guidance").double()
    out, P, Gw = no_g(c, i, return_streams=True)
    assert Gw is None and not hasattr(no_g, "guidance")
    torch.testing.assert_close(out, P.amax(dim=1))
    no_p = nts.TwoStream(3, 4, mode="no-proposals").double()
    out, P, Gw = no_p(c, i, return_streams=True)
    assert P is None and not hasattr(no_p, "proposal")
    want = torch.where(c >= 0, c * Gw.amax(dim=1), c * Gw.amin(dim=1))
    torch.testing.assert_close(out, want)
    out, P, _ = nts.TwoStream(3, 4, mode="no-guidance", fusion="sum").double()(c, i, return_streams=True)
    torch.testing.assert_close(out, P.mean(dim=1))
    out, _, _ = nts.TwoStream(3, 4, mode="no-proposals", fusion="sum").double()(c, i, return_streams=True)
    torch.testing.assert_close(out, c)                   # weights summing to 1 over copies of C0


@pytest.mark.parametrize("fusion", ts.FUSIONS)
@pytest.mark.parametrize("mode", ts.MODES)
def test_every_mode_runs_forward_and_backward_batched(rng, mode, fusion):
    net = nts.TwoStream(4, 4, mode=mode, fusion=fusion)
    cost = torch.randn(2, 5, 7, 9, requires_grad=True)
    image = torch.rand(2, 3, 7, 9)
    out = net(cost, image)
    assert out.shape == (2, 5, 7, 9) and out.dtype == torch.float32
    out.sum().backward()
    assert cost.grad is not None and torch.isfinite(cost.grad).all()
    assert all(p.grad is not None for p in net.parameters())


def test_parameter_counts():
    assert sum(p.numel() for p in nts.ProposalStream(8).parameters()) == 7 * 8**2 + 7 * 8
    assert sum(p.numel() for p in nts.GuidanceStream(8, 16).parameters()) == 3672
    assert sum(p.numel() for p in nts.TwoStream(8, 16).parameters()) == 4176
    assert sum(p.numel() for p in nts.TwoStream(8, 16, mode="no-guidance").parameters()) == 504
    assert sorted(nts.TwoStream(2, 2).state_dict())[:2] == ["guidance.conv1.bias", "guidance.conv1.weight"]


# ---- gradients


def test_gradcheck_proposal_stream():
    net = _randomise(nts.ProposalStream(3)).double()
    cost = torch.randn(1, 4, 5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(net, (cost,))


def test_gradcheck_proposal_stream_weights():
    """The composed filter and the bias field carry the gradient back to all four layers."""
    net = _randomise(nts.ProposalStream(2)).double()
    cost = torch.randn(1, 4, 5, 6, dtype=torch.float64)
    names = [name for name, _ in net.named_parameters()]

    def proposals(*params):
        return torch.func.functional_call(net, dict(zip(names, params, strict=True)), (cost,))

    params = tuple(p.detach().clone().requires_grad_() for p in net.parameters())
    assert torch.autograd.gradcheck(proposals, params)


@pytest.mark.parametrize("shape", [(2, 6, 5, 7), (1, 1, 1, 1), (1, 3, 1, 8), (1, 2, 9, 1)])
def test_proposal_stream_composed_equals_its_layers(shape):
    """forward (one 3x3x3 filter per proposal and the bias field) is the four layers in a row,
    borders included, and so are the gradients."""
    net = _randomise(nts.ProposalStream(3)).double()
    cost = torch.randn(*shape, dtype=torch.float64, requires_grad=True)
    fast, slow = net(cost), net.layers(cost)
    torch.testing.assert_close(fast, slow, **TIGHT)
    weight = torch.randn_like(fast)
    grads = [torch.autograd.grad((out * weight).sum(), (cost, *net.parameters())) for out in (fast, slow)]
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, **TIGHT)


def test_proposal_stream_of_zero_cost_is_its_biases_cut_at_the_border():
    net = _randomise(nts.ProposalStream(2)).double()
    P = net(torch.zeros(1, 3, 5, 6, dtype=torch.float64))[0]               # (G, D, H, W)
    torch.testing.assert_close(P, net.layers(torch.zeros(1, 3, 5, 6, dtype=torch.float64))[0], **TIGHT)
    torch.testing.assert_close(P, P[:, :1].expand_as(P), **TIGHT)           # the same at every d
    weight, bias = net.kernel()
    inside = bias + weight[:, 3].sum(dim=(1, 2))                            # every tap on the ones
    torch.testing.assert_close(P[:, 0, 2, 3], inside, **TIGHT)
    assert not torch.allclose(P[:, 0, 0, 0], P[:, 0, 2, 3])                # the border differs


def test_gradcheck_guidance_stream():
    net = _randomise(nts.GuidanceStream(3, 3)).double()
    image = torch.rand(1, 3, 5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(net, (image,))


def test_gradcheck_fuse_away_from_ties():
    gen = torch.Generator().manual_seed(0)
    G = 3
    offset = 10.0 * torch.arange(G, dtype=torch.float64).view(1, G, 1, 1, 1)     # no two proposals tie
    P = (torch.rand(1, G, 4, 5, 6, generator=gen, dtype=torch.float64) + offset).requires_grad_()
    Gw = (torch.rand(1, G, 5, 6, generator=gen, dtype=torch.float64) * 0.1 + 0.9).requires_grad_()
    assert torch.autograd.gradcheck(nts.fuse, (P, Gw))


def test_gradcheck_two_stream_sum():
    net = _randomise(nts.TwoStream(3, 3, fusion="sum")).double()
    cost = torch.rand(1, 4, 5, 6, dtype=torch.float64, requires_grad=True)
    image = torch.rand(1, 3, 5, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(net, (cost, image))


def test_gradcheck_two_stream_away_from_ties():
    net = _randomise(nts.TwoStream(3, 3)).double()
    with torch.no_grad():   # proposal g: 10 g + 1 + a small filter: distinct maxima
        net.proposal.conv_g.weight.mul_(0.01)
        net.proposal.conv_g.bias.copy_(10.0 * torch.arange(3) + 1)
    cost = torch.rand(1, 4, 5, 6, dtype=torch.float64, requires_grad=True)
    image = torch.rand(1, 3, 5, 6, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        P, Gw = net.proposal(cost), net.guidance(image)
        top2 = (P * Gw[:, :, None]).topk(2, dim=1).values
        assert (top2[:, 0] - top2[:, 1]).min() > 1e-3
    assert torch.autograd.gradcheck(net, (cost, image))


# ---- errors


def test_constructor_errors():
    with pytest.raises(ValueError, match="proposals must be a positive integer, got 0"):
        nts.ProposalStream(0)
    with pytest.raises(ValueError, match="width must be a positive integer, got 0"):
        nts.GuidanceStream(4, 0)
    with pytest.raises(ValueError, match="proposals must be a positive integer, got True"):
        nts.TwoStream(True)
    with pytest.raises(ValueError, match=r"mode must be one of 'two-stream', 'no-guidance', "
                                         r"'no-proposals', got 'both'"):
        nts.TwoStream(mode="both")
    with pytest.raises(ValueError, match="fusion must be one of 'max', 'sum', got 'mean'"):
        nts.TwoStream(fusion="mean")


def test_forward_errors():
    net = nts.TwoStream(2, 2)
    cost, image = torch.zeros(1, 4, 5, 6), torch.zeros(1, 3, 5, 6)
    with pytest.raises(ValueError, match=r"cost must be a float tensor \(B, D, H, W\), got shape \(4, 5,"):
        net(cost[0], image)
    with pytest.raises(ValueError, match="cost must be a torch tensor"):
        net(cost.numpy(), image)
    with pytest.raises(ValueError, match=r"image must have shape \(B, 3, H, W\) \(RGB\), got shape \(1, 1,"):
        net(cost, image[:, :1])
    with pytest.raises(ValueError, match=r"image must have shape \(B, 3, H, W\) = \(1, 3, 5, 6\) to match "
                                         r"cost, got \(1, 3, 5, 7\)"):
        net(cost, torch.zeros(1, 3, 5, 7))
    with pytest.raises(ValueError, match=r"image must have shape .* got \(2, 3, 5, 6\)"):
        net(cost, torch.zeros(2, 3, 5, 6))
    with pytest.raises(ValueError, match=r"proposals must be a float tensor \(B, G, D, H, W\), got \(1, 2,"):
        nts.fuse(torch.zeros(1, 2, 4), torch.zeros(1, 2, 5, 6))
    with pytest.raises(ValueError, match=r"guidance must be a float tensor \(B, G, H, W\) = \(1, 2, 5, 6\) "
                                         r"to match proposals, got \(1, 3, 5, 6\)"):
        nts.fuse(torch.zeros(1, 2, 4, 5, 6), torch.zeros(1, 3, 5, 6))


def test_numpy_errors(rng):
    net = nts.TwoStream(2, 2).double()
    params = _params(net)
    cost, image = _inputs(rng)
    with pytest.raises(ValueError, match=r"mode must be one of .*got 'x'"):
        ts.two_stream(params, cost, image, mode="x")
    with pytest.raises(ValueError, match=r"cost must be a \(D, H, W\) array"):
        ts.two_stream(params, cost[0], image)
    with pytest.raises(ValueError, match=r"image must have shape \(H, W, 3\) = \(7, 9, 3\) to match cost, "
                                         r"got \(7, 8, 3\)"):
        ts.two_stream(params, cost, image[:, :8])
    with pytest.raises(ValueError, match=r"image must have shape \(H, W, 3\) \(RGB\), got shape \(7, 9\)"):
        ts.guidance(params, image[:, :, 0])
    with pytest.raises(ValueError, match=r"image is a float image with values in \[2, 2\]"):
        ts.guidance(params, image * 0 + 2)
    with pytest.raises(ValueError, match="params must hold 'proposal.conv_d.weight'"):
        ts.proposals({}, cost)
    with pytest.raises(ValueError, match=r"proposals must be a \(G, D, H, W\) array"):
        ts.fuse(cost, image)
    with pytest.raises(ValueError, match=r"guidance must be a \(G, H, W\) = \(2, 7, 9\) array to match"):
        ts.fuse(np.zeros((2, D, H, W)), np.zeros((3, H, W)))


def test_ref_does_not_import_torch():
    import subprocess
    import sys
    code = "import sys, stereo_edu.ref.network.two_stream; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("fusion", ["max", "sum"])
@pytest.mark.parametrize("mode", ["two-stream", "no-guidance", "no-proposals"])
def test_inference_in_disparity_chunks_equals_the_whole_volume(rng, monkeypatch, mode, fusion):
    import stereo_edu.nn.network.two_stream as ts

    torch.manual_seed(0)
    net = _randomise(ts.TwoStream(3, 4, mode=mode, fusion=fusion).double().eval())
    cost = torch.from_numpy(rng.standard_normal((2, 9, 5, 7)))
    image = torch.from_numpy(rng.random((2, 3, 5, 7)))
    monkeypatch.setattr(ts, "available", lambda: False)    # the sum fusion by proposals, not pixel filters
    with torch.no_grad():
        whole = net(cost, image)
        slice_bytes = 2 * 3 * 5 * 7 * 8
        for chunk in (1, 2, 4):                          # chunks of 1, 2 and 4 disparities
            monkeypatch.setattr(ts, "INFERENCE_CHUNK_BYTES", chunk * slice_bytes)
            torch.testing.assert_close(net(cost, image), whole, rtol=0, atol=1e-12)


def test_guidance_logits_are_the_scores_before_the_softmax():
    torch.manual_seed(0)
    stream = nts.GuidanceStream(3, 4)
    image = torch.rand(2, 3, 5, 7)
    logits = stream.logits(image)
    assert logits.shape == (2, 3, 5, 7)
    assert torch.allclose(torch.softmax(logits, dim=1), stream(image))
    assert torch.allclose(stream(image).mean(dim=1), torch.full((2, 5, 7), 1 / 3))   # why Fig. 4 needs logits


def test_reset_identity_makes_every_proposal_a_copy_of_the_cost():
    stream = nts.ProposalStream(3).reset_identity()
    cost = torch.rand(2, 5, 4, 6)
    P = stream(cost)
    assert P.shape == (2, 3, 5, 4, 6)
    assert all(torch.allclose(P[:, g], cost) for g in range(3))


# ---- the sum fusion from the proposal stream's parts, as TwoStream computes it

@pytest.mark.parametrize("G", [1, 3, 4, 8])
@pytest.mark.parametrize("shape", [(2, 6, 5, 7), (1, 1, 1, 1), (1, 3, 4, 1), (1, 5, 2, 3)])
def test_guided_sum_of_the_parts_equals_the_fusion_of_the_proposals(rng, shape, G):
    B, D_, H_, W_ = shape
    stream = _randomise(nts.ProposalStream(G).double())
    cost = torch.from_numpy(rng.standard_normal(shape))
    guidance = torch.softmax(torch.from_numpy(rng.standard_normal((B, G, H_, W_))), dim=1)
    filtered, biases = stream.parts(cost)
    k = max(1, 8 // G)
    assert filtered.shape == (B, -(-D_ // k), H_, W_, k, G) and biases.shape == (1, G, H_, W_)
    layers = stream.layers(cost)
    torch.testing.assert_close(stream.assemble(filtered, biases, D_), layers, rtol=1e-12, atol=1e-12)
    want = nts.fuse(layers, guidance, "sum")
    torch.testing.assert_close(nts.guided_sum(filtered, guidance, biases, D_), want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_gradcheck_guided_sum(rng, k):
    filtered = torch.from_numpy(rng.standard_normal((2, 3, 4, 5, k, 3))).requires_grad_()
    guidance = torch.from_numpy(rng.random((2, 3, 4, 5))).requires_grad_()
    biases = torch.from_numpy(rng.standard_normal((1, 3, 4, 5))).requires_grad_()
    depth = 3 * k - 1
    def fusion(f, g, b):
        return nts.guided_sum(f, g, b, depth)

    assert torch.autograd.gradcheck(fusion, (filtered, guidance, biases))


def test_sum_fusion_gradients_equal_those_of_the_proposals_fused(rng):
    """The weights' gradients through guided_sum are those of the four layers, then fuse."""
    net = _randomise(nts.TwoStream(3, 4, fusion="sum").double())
    cost = torch.from_numpy(rng.standard_normal((2, 6, 5, 7))).requires_grad_()
    image = torch.from_numpy(rng.random((2, 3, 5, 7)))
    grads = []
    for aggregate in (lambda: net(cost, image),
                      lambda: nts.fuse(net.proposal.layers(cost), net.guidance(image), "sum")):
        net.zero_grad()
        cost.grad = None
        (aggregate() ** 2).sum().backward()
        grads.append([cost.grad.clone()] + [p.grad.clone() for p in net.parameters()])
    for got, want in zip(*grads, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


def test_sum_fusion_keeps_the_proposals_only_when_asked(rng):
    net = _randomise(nts.TwoStream(3, 4, fusion="sum").double())
    cost = torch.from_numpy(rng.standard_normal((1, 6, 5, 7)))
    image = torch.from_numpy(rng.random((1, 3, 5, 7)))
    out, P, Gw = net(cost, image, return_streams=True)
    torch.testing.assert_close(P, net.proposal(cost), rtol=0, atol=0)
    torch.testing.assert_close(net(cost, image), out, rtol=0, atol=0)


@pytest.mark.parametrize("shape", [(6, 7, 9), (1, 1, 1), (2, 1, 5), (3, 4, 2)])
@pytest.mark.parametrize("dtype, tol", [(np.float64, TIGHT), (np.float32, LOOSE)])
def test_pixel_filter_compiled_equals_numpy(rng, shape, dtype, tol):
    cost = rng.standard_normal(shape).astype(dtype)
    kernels = rng.standard_normal((3, 3, 3, *shape[1:])).astype(dtype)
    bias = rng.standard_normal(shape[1:]).astype(dtype)
    want = ts.pixel_filter(cost, kernels, bias, impl="numpy")
    got = ts.pixel_filter(cost, kernels, bias, impl="compiled")
    assert got.dtype == want.dtype == dtype
    np.testing.assert_allclose(got, want, **tol)
    # Each output cell by its definition: the 27 taps inside the volume, zero outside.
    d, y, x = (n - 1 for n in shape)
    taps = [(a, b, c) for a in range(3) for b in range(3) for c in range(3)
            if all(0 <= i + t - 1 < n for i, t, n in zip((d, y, x), (a, b, c), shape, strict=True))]
    by_hand = bias[y, x] + sum(kernels[a, b, c, y, x] * cost[d + a - 1, y + b - 1, x + c - 1]
                               for a, b, c in taps)
    np.testing.assert_allclose(want[d, y, x], by_hand, **tol)


def test_pixel_filter_of_one_tap_shifts_and_of_a_mean_keeps_a_constant(rng):
    cost = rng.standard_normal((4, 5, 6))
    right = np.zeros((3, 3, 3, 5, 6))
    right[1, 1, 2] = 1.0                                          # the cell at x + 1
    np.testing.assert_array_equal(ts.pixel_filter(cost, right)[:, :, :-1], cost[:, :, 1:])
    mean = np.full((3, 3, 3, 5, 6), 1 / 27)
    inner = ts.pixel_filter(np.full((4, 5, 6), 2.5), mean)[1:-1, 1:-1, 1:-1]
    np.testing.assert_allclose(inner, 2.5, rtol=1e-12)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_sum_fusion_at_inference_by_pixel_filters_equals_the_proposals_fused(rng, dtype, tol):
    net = _randomise(nts.TwoStream(3, 4, fusion="sum").to(dtype).eval())
    cost = torch.from_numpy(rng.standard_normal((2, 9, 5, 7))).to(dtype)
    image = torch.from_numpy(rng.random((2, 3, 5, 7))).to(dtype)
    with torch.no_grad():
        by_filters = net(cost, image)
        by_proposals, P, Gw = net(cost, image, return_streams=True)
    torch.testing.assert_close(by_filters, by_proposals, **tol)
    torch.testing.assert_close(by_filters, nts.fuse(P, Gw, "sum"), **tol)


def test_pixel_filter_errors(rng):
    cost = rng.standard_normal((2, 3, 4))
    with pytest.raises(ValueError, match=r"cost must be a \(D, H, W\) array"):
        ts.pixel_filter(cost[0], np.zeros((3, 3, 3, 3, 4)))
    with pytest.raises(ValueError, match=r"kernels must be a \(3, 3, 3, H, W\) = \(3, 3, 3, 3, 4\) array "
                                         r"to match cost, got"):
        ts.pixel_filter(cost, np.zeros((3, 3, 3, 4, 3)))
    with pytest.raises(ValueError, match=r"bias must be an \(H, W\) = \(3, 4\) array to match cost, got"):
        ts.pixel_filter(cost, np.zeros((3, 3, 3, 3, 4)), np.zeros(4))
    with pytest.raises(ValueError, match=r"impl must be one of 'auto', 'compiled', 'numpy', got 'x'"):
        ts.pixel_filter(cost, np.zeros((3, 3, 3, 3, 4)), impl="x")


# ---- the sum fusion of a cost given as its eight phases (layer 37's output, not interleaved)


def _phases_of(rng, size, dtype):
    """Phases that hold a cost of ``size``, one index more than needed on each axis, as layer 37 gives."""
    return rng.standard_normal((*(n // 2 + 2 for n in size), 8)).astype(dtype)


@pytest.mark.parametrize("size", [(6, 7, 9), (1, 1, 1), (2, 1, 5), (5, 4, 2), (7, 3, 8)])
@pytest.mark.parametrize("dtype, tol", [(np.float64, TIGHT), (np.float32, LOOSE)])
def test_phase_filter_equals_the_pixel_filter_of_the_cost_interleaved(rng, size, dtype, tol):
    phases = _phases_of(rng, size, dtype)
    kernels = rng.standard_normal((3, 3, 3, *size[1:])).astype(dtype)
    bias = rng.standard_normal(size[1:]).astype(dtype)
    cost = ts.from_phases(phases, size)
    d, y, x = (n - 1 for n in size)                  # the last cell by the definition
    assert cost[d, y, x] == phases[(d + 1) // 2, (y + 1) // 2, (x + 1) // 2, (d % 2 * 2 + y % 2) * 2 + x % 2]
    want = ts.pixel_filter(cost, kernels, bias, impl="compiled")
    got = ts.phase_filter(phases, size, kernels, bias, impl="compiled")
    assert got.shape == size and got.dtype == dtype
    np.testing.assert_array_equal(got, want)          # the same loop on the same numbers
    np.testing.assert_allclose(ts.phase_filter(phases, size, kernels, bias, impl="numpy"), want, **tol)


def test_phase_filter_errors(rng):
    phases = _phases_of(rng, (4, 5, 6), np.float64)
    with pytest.raises(ValueError, match=r"phases must be a float \(e_D, e_H, e_W, 8\) array"):
        ts.phase_filter(phases[:2], (4, 5, 6), np.zeros((3, 3, 3, 5, 6)))
    with pytest.raises(ValueError, match=r"phases must be a float"):
        ts.from_phases(phases.astype(int), (4, 5, 6))
    with pytest.raises(ValueError, match=r"kernels must be a \(3, 3, 3, H, W\) = \(3, 3, 3, 5, 6\) array"):
        ts.phase_filter(phases, (4, 5, 6), np.zeros((3, 3, 3, 5, 5)))
    with pytest.raises(ValueError, match=r"bias must be an \(H, W\) = \(5, 6\) array"):
        ts.phase_filter(phases, (4, 5, 6), np.zeros((3, 3, 3, 5, 6)), np.zeros(6))


@pytest.mark.parametrize("dtype, tol", [(torch.float64, TIGHT), (torch.float32, LOOSE)])
def test_sum_fusion_from_phases_equals_the_fusion_of_the_cost(rng, dtype, tol):
    net = _randomise(nts.TwoStream(3, 4, fusion="sum").to(dtype).eval())
    size = (9, 5, 7)
    phases = torch.from_numpy(np.stack([_phases_of(rng, size, np.float64) for _ in range(2)])).to(dtype)
    image = torch.from_numpy(rng.random((2, 3, 5, 7))).to(dtype)
    cost = torch.stack([torch.from_numpy(ts.from_phases(p, size)) for p in phases.numpy()])
    with torch.no_grad():
        got = net.from_phases(phases, image, size)
        by_proposals, P, Gw = net(cost, image, return_streams=True)
    assert got.shape == (2, *size) and got.dtype == dtype
    torch.testing.assert_close(got, by_proposals, **tol)
    with torch.no_grad(), pytest.raises(ValueError, match="needs the sum fusion"):
        nts.TwoStream(3, 4).eval().from_phases(phases, image, size)
