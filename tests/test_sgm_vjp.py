"""SGM in torch (stereo_edu.nn.classical.sgm) and its compiled gradient (stereo_edu.ref.classical.sgm_vjp)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_edu.nn.classical.sgm import p2_maps
from stereo_edu.nn.classical.sgm import sgm as torch_sgm
from stereo_edu.ref.classical import sgm_vjp
from stereo_edu.ref.classical.sgm import DIRECTIONS_8
from stereo_edu.ref.classical.sgm import sgm as ref_sgm

pytest.importorskip("numba")


def _pair(seed=0, B=2, D=7, H=9, W=13, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    cost = torch.rand(B, D, H, W, generator=g, dtype=dtype)
    image = (torch.randint(0, 256, (B, 3, H, W), generator=g) / 255).to(torch.float32).to(dtype)
    return cost, image


@pytest.mark.parametrize("impl", ["eager", "compiled"])
@pytest.mark.parametrize("paths", [4, 8, [(1, -1)], [(-1, 1), (0, -1)]])
@pytest.mark.parametrize("adaptive", [False, True])
def test_scalar_penalties_equal_the_numpy_reference_in_float64(impl, paths, adaptive):
    cost, image = _pair()
    out = torch_sgm(cost, image, p1=0.1, p2=0.7, paths=paths, adaptive_p2=adaptive, impl=impl)
    for b in range(cost.shape[0]):
        ref = ref_sgm(cost[b].numpy(), image[b].permute(1, 2, 0).numpy(), p1=0.1, p2=0.7, paths=paths,
                      adaptive_p2=adaptive, impl="plain")
        np.testing.assert_allclose(out[b].numpy(), ref, rtol=0, atol=1e-12)


def test_float32_agrees_with_the_reference_loosely():
    cost, image = _pair(1, dtype=torch.float32)
    out = torch_sgm(cost, image, p1=0.05, p2=0.5, adaptive_p2=True)
    ref = ref_sgm(cost[0].numpy(), image[0].permute(1, 2, 0).numpy(), p1=0.05, p2=0.5, adaptive_p2=True,
                  impl="plain")
    np.testing.assert_allclose(out[0].numpy(), ref, rtol=0, atol=1e-5)


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
def test_compiled_values_and_gradients_equal_autograd_of_the_eager_recursion(dtype, atol):
    cost, image = _pair(2, dtype=dtype)
    g = torch.Generator().manual_seed(3)
    p1 = 0.05 + 0.2 * torch.rand(cost.shape[0], *cost.shape[2:], generator=g, dtype=dtype)
    p2 = 0.4 + torch.rand(p1.shape, generator=g, dtype=dtype)
    weight = torch.randn(cost.shape, generator=g, dtype=dtype)
    results = []
    for impl in ("eager", "compiled"):
        c, a, b = (t.clone().requires_grad_() for t in (cost, p1, p2))
        out = torch_sgm(c, image, p1=a, p2=b, adaptive_p2=True, impl=impl)
        (out * weight).sum().backward()
        results.append((out.detach(), c.grad, a.grad, b.grad))
    for eager, compiled in zip(*results, strict=True):
        torch.testing.assert_close(compiled, eager, rtol=0, atol=atol)


def test_compiled_gradient_passes_gradcheck():
    cost, image = _pair(4, B=1, D=5, H=5, W=6)
    g = torch.Generator().manual_seed(5)
    p1 = (0.05 + 0.2 * torch.rand(1, 5, 6, generator=g, dtype=torch.float64)).requires_grad_()
    p2 = (0.4 + torch.rand(1, 5, 6, generator=g, dtype=torch.float64)).requires_grad_()
    cost.requires_grad_()
    # piecewise linear: finite differences agree wherever no two branches of Eq. 13 tie (random inputs)
    assert torch.autograd.gradcheck(lambda c, a, b: torch_sgm(c, image, p1=a, p2=b, adaptive_p2=True,
                                                              impl="compiled"),
                                    (cost, p1, p2), eps=1e-7, atol=1e-6)


def test_a_constant_cost_stays_constant_and_a_shift_gives_its_disparity():
    const = torch.full((1, 6, 7, 9), 0.4, dtype=torch.float64)
    out = torch_sgm(const, p1=torch.full((1, 7, 9), 0.2, dtype=torch.float64), p2=1.0)
    torch.testing.assert_close(out, const)
    rng = np.random.default_rng(0)
    right = rng.random((12, 30))
    left = np.roll(right, 3, axis=1)
    volume = np.stack([np.abs(left - np.roll(right, d, axis=1)) for d in range(6)])
    out = torch_sgm(torch.from_numpy(volume)[None], p1=0.05, p2=0.5)[0]
    assert (out.argmin(dim=0)[:, 6:] == 3).all()


def test_gradients_reach_p1_where_paths_change_disparity_by_one():
    cost = torch.full((1, 4, 1, 6), 1.0, dtype=torch.float64)
    cost[0, 1, 0, :3] = 0.0
    cost[0, 2, 0, 3:] = 0.0                                     # a step of one disparity at x = 3
    p1 = torch.full((1, 1, 6), 0.1, dtype=torch.float64, requires_grad=True)
    out = torch_sgm(cost, p1=p1, p2=5.0, paths=[(0, 1)])
    out[0, 2, 0, 3].backward()
    assert p1.grad[0, 0, 3] == 1.0 and p1.grad.sum() == 1.0     # the one step that paid P1


def test_p2_maps_take_the_larger_of_p1_and_the_adaptive_p2():
    grey = torch.tensor([[[0.0, 100.0, 100.0]]], dtype=torch.float64)
    p1 = torch.full((1, 1, 3), 0.5, dtype=torch.float64)
    p2 = torch.full((1, 1, 3), 8.0, dtype=torch.float64)
    (right,) = p2_maps(p1, p2, grey, [(0, 1)])
    torch.testing.assert_close(right[0, 0], torch.tensor([8.0, 0.5, 8.0], dtype=torch.float64))


@pytest.mark.parametrize("kwargs, match", [
    ({"p1": -0.1}, r"p1 must be a finite number >= 0, got -0.1"),
    ({"p2": float("nan")}, r"p2 must be a finite number >= 0, got nan"),
    ({"p1": torch.zeros(1, 4, 5)}, r"p1 must be a float or a float tensor \(B, H, W\) = \(1, 3, 4\)"),
    ({"p2": torch.full((1, 3, 4), float("inf"))}, r"p2 must be finite and non-negative everywhere"),
    ({"adaptive_p2": True}, r"adaptive_p2=True needs left, a tensor \(B, C, H, W\)"),
    ({"impl": "fast"}, r"impl must be one of 'auto', 'compiled', 'eager', got 'fast'"),
    ({"paths": 3}, r"paths must be 4, 8 or a sequence"),
])
def test_bad_arguments_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        torch_sgm(torch.zeros(1, 2, 3, 4), **kwargs)


def test_the_vjp_refuses_bad_maps_and_a_gradient_of_another_shape():
    cost = np.zeros((3, 4, 2), np.float32)
    with pytest.raises(ValueError, match=r"p1 must be a float array of shape \(3, 4\), got shape \(4, 3\)"):
        sgm_vjp.forward(cost, np.zeros((4, 3)), np.zeros((8, 3, 4)))
    with pytest.raises(ValueError, match=r"p2 must be finite and non-negative everywhere"):
        sgm_vjp.forward(cost, np.zeros((3, 4)), np.full((8, 3, 4), -1.0))
    _, record = sgm_vjp.forward(cost, np.zeros((3, 4)), np.zeros((len(DIRECTIONS_8), 3, 4)))
    with pytest.raises(ValueError, match=r"grad must have the shape of the forward's total \(3, 4, 2\)"):
        sgm_vjp.backward(np.zeros((3, 4, 3), np.float32), record)
