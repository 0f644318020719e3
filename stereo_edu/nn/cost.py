"""Matching costs in torch: batched twins of :mod:`stereo_edu.ref.cost`.

``cost[b, d, y, x]`` compares the left pixel ``(y, x)`` of pair ``b`` with the
right pixel ``(y, x - d)``; lower is better, and where ``x - d < 0`` the cost
is :data:`~stereo_edu.ref.cost.INVALID` (1.0), as in the references.  Inputs
are float tensors ``(B, C, H, W)`` in [0, 1] with C in {1, 3}; the output has
their dtype and device.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..checks import check_max_disp, check_number, check_radius
from ..ref import cost as ref_cost
from ..ref.cost import AD_CENSUS_LAMBDAS, INVALID, ad_census_scale, window_offsets
from ..ref.impl import available
from .checks import check_pair
from .network.volume import feature_volume  # the deep pipeline's cost stage, the feature volume

__all__ = ["ad", "census", "ad_census", "pipeline_sgm", "feature_volume"]


def ad(left: torch.Tensor, right: torch.Tensor, max_disp: int) -> torch.Tensor:
    """Absolute-difference cost, averaged over the colour channels; differentiable.

    Parameters
    ----------
    left, right : (B, C, H, W) float tensor
        Rectified pairs in [0, 1], C in {1, 3}; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``, at most W.

    Returns
    -------
    cost : (B, D, H, W) tensor
        ``mean_c |left[b, c, y, x] - right[b, c, y, x - d]|``; 1.0 where ``x - d < 0``.
        Dtype and device of ``left``; gradients flow to both views.

    Notes
    -----
    Twin of :func:`stereo_edu.ref.cost.ad` (Scharstein and Szeliski 2002).

    Examples
    --------
    >>> left = torch.tensor([[[[0.0, 0.0, 1.0, 0.0]]]])    # (B=1, C=1, H=1, W=4)
    >>> right = torch.tensor([[[[0.0, 1.0, 0.0, 0.0]]]])   # the bright pixel moved by 1
    >>> ad(left, right, 3)[0, :, 0, 2]                     # best at d = 1
    tensor([1., 0., 0.])
    """
    check_pair(left, right, channels=(1, 3))
    W = left.shape[-1]
    max_disp = check_max_disp("max_disp", max_disp, W)
    slices = [
        F.pad((left[..., d:] - right[..., : W - d]).abs().mean(dim=1), (d, 0), value=INVALID)
        for d in range(max_disp)
    ]                                                            # D tensors (B, H, W)
    return torch.stack(slices, dim=1)                            # (B, D, H, W)


def _inferring(left: torch.Tensor, right: torch.Tensor) -> bool:
    """Whether the compiled NumPy references can serve: float32 tensors on the CPU, Numba installed,
    and no gradient asked of the images (inference, or a training step, whose images need none)."""
    return (left.device.type == "cpu" and left.dtype == torch.float32 and right.dtype == torch.float32
            and available() and not (torch.is_grad_enabled() and (left.requires_grad or right.requires_grad)))


def _by_the_reference(cost, left: torch.Tensor, right: torch.Tensor, max_disp: int, **params) -> torch.Tensor:
    """``cost`` (a :mod:`stereo_edu.ref.cost` function) of each pair of the batch, as ``(B, D, H, W)``."""
    images = [np.ascontiguousarray(t.detach().permute(0, 2, 3, 1).numpy()) for t in (left, right)]
    volumes = [cost(lt, rt, max_disp, **params) for lt, rt in zip(*images, strict=True)]
    return torch.from_numpy(np.stack(volumes))


def _census_bits(image: torch.Tensor, radius: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, n_bits, H, W) uint8 of 0/1: bit k of offset k, as ``ref.cost.census_transform``."""
    H, W = image.shape[-2:]
    r = radius
    grey = image.mean(dim=1)                                     # (B, H, W)
    padded = F.pad(grey, (r, r, r, r), value=float("inf"))      # (B, H + 2r, W + 2r): out of image, bit 0
    return torch.stack(
        [padded[:, r + dy: r + dy + H, r + dx: r + dx + W] < grey for dy, dx in window_offsets(r)], dim=1
    ).to(torch.uint8)


def census(left: torch.Tensor, right: torch.Tensor, max_disp: int, *, radius: int = 3) -> torch.Tensor:
    """Census cost: Hamming distance of the census bit strings, per bit.

    Parameters
    ----------
    left, right : (B, C, H, W) float tensor
        Rectified pairs in [0, 1], C in {1, 3}; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``, at most W.
    radius : int
        Census window radius r, ``1 <= r < min(H, W)``; ``n_bits = (2r+1)^2 - 1``.

    Returns
    -------
    cost : (B, D, H, W) tensor
        In [0, 1], 1.0 where ``x - d < 0``; dtype and device of ``left``.  Not
        differentiable: the bits come from comparisons, so no gradient flows.

    Notes
    -----
    Twin of :func:`stereo_edu.ref.cost.census` (Zabih and Woodfill 1994):
    ``C(p, d) = Hamming(S_L(y, x), S_R(y, x - d)) / n_bits``, bit ``k`` of
    ``S(p)`` being ``I(p + o_k) < I(p)`` on the grey image, 0 out of the image.
    torch has no population count, so the bits stay unpacked, one uint8 each,
    and the distance sums their XOR in uint8 (in int32 past 255 bits) rather than
    summing booleans, which torch widens to int64.  On float32 images on the CPU, where
    nothing asks for a gradient (this cost carries none anyway), the compiled reference
    computes it instead, with the bits packed in words and a population count: equal to
    the bit, and several times faster.

    Examples
    --------
    >>> right = torch.rand(1, 1, 3, 10, generator=torch.Generator().manual_seed(0))
    >>> left = torch.roll(right, 2, dims=-1)                # left[x] = right[x - 2]
    >>> census(left, right, 4, radius=1)[0, :, 1, 5].argmin().item()
    2
    """
    check_pair(left, right, channels=(1, 3))
    H, W = left.shape[-2:]
    max_disp = check_max_disp("max_disp", max_disp, W)
    radius = check_radius("radius", radius, (H, W))
    if _inferring(left, right):                 # the compiled reference: packed words and a popcount
        return _by_the_reference(ref_cost.census, left, right, max_disp, radius=radius)
    bits_left, bits_right = _census_bits(left, radius), _census_bits(right, radius)   # (B, n_bits, H, W)
    n_bits = bits_left.shape[1]
    count_dtype = torch.uint8 if n_bits < 256 else torch.int32
    slices = []
    for d in range(max_disp):
        differ = (bits_left[..., d:] ^ bits_right[..., : W - d]).sum(dim=1, dtype=count_dtype)   # (B, H, W-d)
        slices.append(F.pad(differ.to(left.dtype) / n_bits, (d, 0), value=INVALID))          # (B, H, W)
    return torch.stack(slices, dim=1)                            # (B, D, H, W)


def ad_census(left: torch.Tensor, right: torch.Tensor, max_disp: int, *, radius: int = 3,
              lambda_census: float = AD_CENSUS_LAMBDAS[0],
              lambda_ad: float = AD_CENSUS_LAMBDAS[1]) -> torch.Tensor:
    """AD-Census: census and absolute difference, each through ``1 - exp(-c / lambda)``, summed.

    Parameters
    ----------
    left, right : (B, C, H, W) float tensor
        Rectified pairs in [0, 1], C in {1, 3}; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``, at most W.
    radius : int
        Census window radius.
    lambda_census, lambda_ad : float
        Scales of the two terms (> 0), on the [0, 1] scales of :func:`census` and :func:`ad`.

    Returns
    -------
    cost : (B, D, H, W) tensor
        In [0, 1], 1.0 where ``x - d < 0``; dtype and device of ``left``.  The AD term
        carries a gradient to both views, the census term none.

    Notes
    -----
    Twin of :func:`stereo_edu.ref.cost.ad_census` (Mei et al. 2011, Eq. 2), divided by its
    largest value so that it lies in [0, 1].  On float32 images on the CPU that no gradient
    is asked of (inference, and the steps of a classical-cost network, whose images need none)
    the compiled reference computes it, equal to float32 rounding (the tests hold both ways
    within 1e-6) and an order of magnitude faster on a KITTI frame.

    Examples
    --------
    >>> right = torch.rand(1, 3, 5, 12, generator=torch.Generator().manual_seed(0))
    >>> left = torch.roll(right, 2, dims=-1)                # left[x] = right[x - 2]
    >>> cost = ad_census(left, right, 4, radius=1)
    >>> cost[0, :, 2, 3:10].argmin(dim=0).tolist(), cost[0, 3, 2, 0].item()
    ([2, 2, 2, 2, 2, 2, 2], 1.0)
    """
    lambda_census = check_number("lambda_census", lambda_census, 0)     # the reference's checks
    lambda_ad = check_number("lambda_ad", lambda_ad, 0)
    check_pair(left, right, channels=(1, 3))
    max_disp = check_max_disp("max_disp", max_disp, left.shape[-1])
    radius = check_radius("radius", radius, tuple(left.shape[-2:]))
    if _inferring(left, right):                 # no gradient to carry: the compiled reference
        return _by_the_reference(ref_cost.ad_census, left, right, max_disp, radius=radius,
                                 lambda_census=lambda_census, lambda_ad=lambda_ad)
    census_term = census(left, right, max_disp, radius=radius)
    ad_term = ad(left, right, max_disp)
    cost = (1 - torch.exp(-census_term / lambda_census)) + (1 - torch.exp(-ad_term / lambda_ad))
    cost = cost * ad_census_scale(lambda_census, lambda_ad)
    D, W = cost.shape[1], cost.shape[-1]
    invalid = torch.arange(W, device=cost.device) < torch.arange(D, device=cost.device)[:, None]   # (D, W)
    return torch.where(invalid[:, None, :], INVALID, cost.clamp(max=1.0))


def pipeline_sgm(left: torch.Tensor, right: torch.Tensor, max_disp: int) -> torch.Tensor:
    """The best classical pipeline's AD-Census after its SGM, ``(B, D, H, W)``; no gradient.

    Parameters
    ----------
    left, right : (B, 3, H, W) float tensor
        Rectified pairs in [0, 1].
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``, at most W.

    Returns
    -------
    cost : (B, D, H, W) tensor
        :func:`stereo_edu.ref.classical.fused.pipeline_sgm_cost` of each pair
        (:data:`~stereo_edu.ref.classical.fused.PIPELINE_SGM`, divided by its bound ``1 + P2``: in [0, 1]),
        in the dtype and on the device of ``left``.

    Notes
    -----
    Not a torch twin but the NumPy reference itself, pair by pair: SGM's minimum over
    hypotheses has no useful gradient, and what learns on top of it (the windows' guidance)
    needs none through it, so the compiled classical pass serves training and inference alike.

    Examples
    --------
    >>> right = torch.rand(1, 3, 5, 12, generator=torch.Generator().manual_seed(0))
    >>> left = torch.roll(right, 2, dims=-1)                # left[x] = right[x - 2]
    >>> pipeline_sgm(left, right, 4)[0, :, 2, 3:10].argmin(dim=0).tolist()
    [2, 2, 2, 2, 2, 2, 2]
    """
    from ..ref.classical.fused import pipeline_sgm_cost

    check_pair(left, right)
    max_disp = check_max_disp("max_disp", max_disp, left.shape[-1])
    def as_image(t: torch.Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().permute(1, 2, 0).cpu().numpy())

    volumes = [pipeline_sgm_cost(as_image(lt), as_image(rt), max_disp)
               for lt, rt in zip(left, right, strict=True)]
    return torch.from_numpy(np.stack(volumes)).to(dtype=left.dtype, device=left.device)
