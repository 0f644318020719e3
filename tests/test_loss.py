import numpy as np
import pytest
import torch

from stereo_edu.nn.disparity import disparity_loss as nn_loss
from stereo_edu.ref.disparity import disparity_loss as ref_loss

NAN, INF = float("nan"), float("inf")
# 2 x 3 crop, max_disp = 4: three valid pixels, errors 0.5, 1 and 2.5 -> mean 4 / 3
DISP = [[1.0, 2.0, 3.0], [0.5, 3.5, 2.0]]
DISP_GT = [[1.5, NAN, 4.0], [3.0, 2.5, -1.0]]   # NaN, 4.0 (>= max_disp) and -1 are invalid
WANT = (0.5 + 2.5 + 1.0) / 3


def test_numpy_loss_by_hand():
    assert ref_loss(np.array(DISP), np.array(DISP_GT), 4) == pytest.approx(WANT, rel=1e-15)
    assert ref_loss(np.array(DISP, np.float32), np.array(DISP_GT, np.float32), 5) == pytest.approx(
        (0.5 + 1.0 + 2.5 + 1.0) / 4)                                          # 4.0 is valid below 5
    assert ref_loss(np.array(DISP), np.full((2, 3), -1.0), 4) == 0.0


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_torch_loss_by_hand_and_equals_numpy(dtype):
    disp = torch.tensor([DISP, DISP], dtype=dtype, requires_grad=True)         # (2, 2, 3)
    gt = torch.tensor([DISP_GT, DISP_GT], dtype=dtype)
    loss = nn_loss(disp, gt, 4)
    assert loss.shape == () and loss.dtype == dtype
    assert loss.item() == pytest.approx(WANT, rel=1e-6)
    assert loss.item() == pytest.approx(ref_loss(np.array(DISP), np.array(DISP_GT), 4), rel=1e-6)
    loss.backward()
    want = torch.tensor([[-1, 0, 0], [-1, 1, 0]], dtype=dtype) / 6           # sign(d - gt) / n_valid
    torch.testing.assert_close(disp.grad, torch.stack([want, want]))


def test_mean_over_the_batch_is_over_valid_pixels_not_samples():
    disp = torch.zeros(2, 1, 4, dtype=torch.float64)
    gt = torch.tensor([[[1.0, NAN, NAN, NAN]], [[2.0, 2.0, 2.0, 2.0]]], dtype=torch.float64)
    assert nn_loss(disp, gt, 8).item() == pytest.approx(9 / 5)


def test_all_invalid_gives_zero_with_a_finite_gradient():
    disp = torch.rand(1, 3, 4, dtype=torch.float64, requires_grad=True)
    gt = torch.full((1, 3, 4), NAN, dtype=torch.float64)
    gt[0, 0] = 9.0                                                           # out of range
    loss = nn_loss(disp, gt, 4)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(disp.grad, torch.zeros_like(disp))


def test_nan_ground_truth_sends_no_nan_into_the_gradient():
    disp = torch.rand(1, 2, 3, dtype=torch.float64, requires_grad=True)
    gt = torch.tensor([[[NAN, 1.0, INF], [-INF, 2.0, NAN]]], dtype=torch.float64)
    nn_loss(disp, gt, 4).backward()
    assert torch.isfinite(disp.grad).all() and (disp.grad[0, :, 1] != 0).all()


def test_gradcheck_loss(rng):
    disp = torch.from_numpy(rng.random((2, 3, 5)) * 4).requires_grad_()
    gt = disp.detach() + torch.from_numpy(rng.choice([-1.0, 1.0], (2, 3, 5)) * (0.1 + rng.random((2, 3, 5))))
    gt[0, 0, 0], gt[1, 2, 4] = NAN, 7.0
    assert torch.autograd.gradcheck(lambda d: nn_loss(d, gt, 6), (disp,))


def test_torch_loss_errors():
    disp = torch.zeros(1, 2, 3)
    with pytest.raises(ValueError, match=r"disp must be a \(B, H, W\) tensor, got \(2, 3\)"):
        nn_loss(disp[0], disp[0], 4)
    with pytest.raises(ValueError, match=r"disp_gt must be a \(B, H, W\) tensor, got ndarray"):
        nn_loss(disp, np.zeros((1, 2, 3)), 4)
    with pytest.raises(ValueError, match="disp must be a float tensor, got dtype torch.int64"):
        nn_loss(disp.long(), disp, 4)
    with pytest.raises(ValueError, match=r"disp_gt must have the shape of disp \(1, 2, 3\), got \(1, 3, 2\)"):
        nn_loss(disp, torch.zeros(1, 3, 2), 4)
    with pytest.raises(ValueError, match="max_disp must be a positive integer, got 0"):
        nn_loss(disp, disp, 0)
    with pytest.raises(ValueError, match="max_disp must be a positive integer, got 4.0"):
        nn_loss(disp, disp, 4.0)


def test_numpy_loss_errors():
    disp = np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"disp must be a \(H, W\) array"):
        ref_loss(disp[None], disp, 4)
    with pytest.raises(ValueError, match=r"disp_gt must have shape \(2, 3\), got \(3, 2\)"):
        ref_loss(disp, disp.T, 4)
    with pytest.raises(ValueError, match="max_disp must be a positive integer, got True"):
        ref_loss(disp, disp, True)


# ---- the likelihood loss


def test_likelihood_loss_numpy_equals_torch(rng):
    from stereo_edu.nn.disparity import likelihood_loss as nn_loss
    from stereo_edu.ref.disparity import likelihood_loss as ref_loss

    cost = rng.normal(size=(6, 5, 7)) * 3
    gt = rng.uniform(-1, 6.5, (5, 7))                                 # some out of range
    gt[0, :3] = np.nan
    want = ref_loss(cost, gt, 6)
    got = nn_loss(torch.from_numpy(cost)[None], torch.from_numpy(gt)[None], 6)
    assert abs(got.item() - want) < 1e-12 and want > 0


def test_likelihood_loss_is_smallest_at_the_truth_and_has_gradients():
    from stereo_edu.nn.disparity import likelihood_loss, soft_argmin

    gt = torch.full((1, 1, 1), 2.25)
    peaked = torch.full((1, 6, 1, 1), 20.0)
    peaked[0, 2], peaked[0, 3] = 0.0, 1.0986                         # p(2) : p(3) = 3 : 1
    wrong = torch.full((1, 6, 1, 1), 20.0)
    wrong[0, 0], wrong[0, 5] = 0.0, 0.0                               # two peaks whose mean is 2.5
    assert likelihood_loss(peaked, gt, 6) < 1 < likelihood_loss(wrong, gt, 6)
    assert abs(soft_argmin(peaked).item() - 2.25) < 1e-3
    cost = torch.rand(2, 6, 3, 4, dtype=torch.float64, requires_grad=True)
    gt = torch.rand(2, 3, 4, dtype=torch.float64) * 5
    assert torch.autograd.gradcheck(lambda c: likelihood_loss(c, gt, 6), (cost,))


def test_likelihood_loss_errors_and_no_valid_pixel():
    from stereo_edu.nn.disparity import likelihood_loss

    cost = torch.zeros(1, 4, 2, 2, requires_grad=True)
    loss = likelihood_loss(cost, torch.full((1, 2, 2), float("nan")), 4)
    loss.backward()
    assert loss.item() == 0 and torch.isfinite(cost.grad).all()
    with pytest.raises(ValueError, match="max_disp must be the cost's D = 4"):
        likelihood_loss(cost, torch.zeros(1, 2, 2), 5)
    with pytest.raises(ValueError, match=r"disp_gt must be a \(B, H, W\) = \(1, 2, 2\) tensor"):
        likelihood_loss(cost, torch.zeros(2, 2), 4)
