"""The feature volume in torch: a batched, differentiable twin of :mod:`stereo_edu.ref.network.volume`.

Feature maps come as float tensors ``(B, C, H, W)``; the volume leaves as
``(B, 2C, D, H, W)`` in their dtype and on their device.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ...checks import check_bool, check_max_disp
from ..checks import check_alike

__all__ = ["check_feature_maps", "feature_volume", "volume_slices"]


def check_feature_maps(feat_left, feat_right) -> None:
    """Raise ValueError unless both maps are float tensors ``(B, C, H, W)`` of one shape, dtype and device."""
    for name, feat in (("feat_left", feat_left), ("feat_right", feat_right)):
        if not isinstance(feat, torch.Tensor):
            raise ValueError(f"{name} must be a torch tensor (B, C, H, W), got {type(feat).__name__}")
        if feat.ndim != 4 or not feat.is_floating_point():
            raise ValueError(f"{name} must be a float tensor (B, C, H, W), got shape {tuple(feat.shape)} "
                             f"and dtype {feat.dtype}")
    check_alike(feat_left, feat_right, ("feat_left", "feat_right"))


def feature_volume(feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int, *,
                   wrap: bool = False) -> torch.Tensor:
    """Shift-and-concatenate feature volume: left features beside right features shifted by ``d``.

    Parameters
    ----------
    feat_left, feat_right : (B, C, H, W) float tensor
        Feature maps of the left (reference) and right views; one shape, dtype
        and device.
    max_disp : int
        Number of slices D, disparities ``0 .. D - 1`` at the features'
        resolution; ``1 <= D <= W``.
    wrap : bool
        False (default): zeros in both halves where ``x - d < 0``.  True:
        ``right[..., (x - d) mod W]`` there instead.

    Returns
    -------
    volume : (B, 2C, D, H, W) tensor
        ``volume[:, :C, d, y, x] = feat_left[:, :, y, x]`` and
        ``volume[:, C:, d, y, x] = feat_right[:, :, y, x - d]``; dtype and device
        of the inputs, differentiable with respect to both.

    Notes
    -----
    Twin of :func:`stereo_edu.ref.network.volume.feature_volume`, whose Notes compare
    the zero-padded volume, the circular one and the paper's Eq. (1),
    ``F(d, h, w) = B(h, w) ⊕ S(d, h, (w + d) mod W)`` (whose ``+ d`` points to
    the wrong side for our disparity sign).  One slice per ``d``, each a whole
    batch at once: the loop runs D times, not ``D * H * W``.

    Examples
    --------
    >>> left = torch.tensor([[[[1.0, 2.0, 3.0]]]])            # (B=1, C=1, H=1, W=3)
    >>> right = torch.tensor([[[[10.0, 20.0, 30.0]]]])
    >>> feature_volume(left, right, 2)[0, :, 1, 0]            # slice d = 1: x = 0 has no match
    tensor([[ 0.,  2.,  3.],
            [ 0., 10., 20.]])
    """
    check_feature_maps(feat_left, feat_right)
    B, C, H, W = feat_left.shape
    max_disp = check_max_disp("max_disp", max_disp, W)
    wrap = check_bool("wrap", wrap)
    if torch.is_grad_enabled() and (feat_left.requires_grad or feat_right.requires_grad):
        # For autograd, slices stacked: writing 2 D slices into one tensor in place would make each
        # of their backward steps copy the whole volume's gradient.
        slices = []
        for d in range(max_disp):
            if wrap:
                pair = torch.cat([feat_left, torch.roll(feat_right, d, dims=-1)], dim=1)   # (B, 2C, H, W)
            else:
                pair = torch.cat([feat_left[..., d:], feat_right[..., : W - d]], dim=1)  # (B, 2C, H, W - d)
                pair = F.pad(pair, (d, 0))                                               # (B, 2C, H, W)
            slices.append(pair)
        return torch.stack(slices, dim=2)                                                # (B, 2C, D, H, W)
    if not torch.is_grad_enabled():
        return _channels_last_volume(feat_left, feat_right, max_disp, wrap)
    volume = feat_left.new_zeros(B, 2 * C, max_disp, H, W)             # inference: written once, in place
    for d in range(max_disp):
        if wrap:
            volume[:, :C, d] = feat_left
            volume[:, C:, d] = torch.roll(feat_right, d, dims=-1)
        else:
            volume[:, :C, d, :, d:] = feat_left[..., d:]
            volume[:, C:, d, :, d:] = feat_right[..., : W - d]
    return volume                                                                        # (B, 2C, D, H, W)


def _channels_last_volume(feat_left, feat_right, max_disp: int, wrap: bool) -> torch.Tensor:
    """The volume without autograd, in the channels-last 3-D layout that the 3D network reads: the
    same values, each ``(x, 2C)`` row written once and no whole-volume zero fill first."""
    B, C, H, W = feat_left.shape
    left = feat_left.permute(0, 2, 3, 1).contiguous()                  # (B, H, W, C)
    right = feat_right.permute(0, 2, 3, 1).contiguous()
    volume = left.new_empty(B, max_disp, H, W, 2 * C)                  # (B, D, H, W, 2C)
    for d in range(max_disp):
        if wrap:
            volume[:, d, :, :, :C] = left
            volume[:, d, :, :, C:] = torch.roll(right, d, dims=2)
        else:
            volume[:, d, :, :d] = 0
            volume[:, d, :, d:, :C] = left[:, :, d:]
            volume[:, d, :, d:, C:] = right[:, :, : W - d]
    return volume.permute(0, 4, 1, 2, 3)                               # (B, 2C, D, H, W), channels last


def volume_slices(feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int, start: int,
                  stop: int) -> torch.Tensor:
    """Slices ``d = start .. stop - 1`` of :func:`feature_volume` (``wrap=False``), channels last, without
    autograd: zeros where ``d < 0`` or ``d >= max_disp``, as a zero-padded volume has there.

    Parameters
    ----------
    feat_left, feat_right : (B, C, H, W) float tensor
        Checked feature maps, as :func:`feature_volume` takes them.
    max_disp : int
        D, the volume's number of slices.
    start, stop : int
        The slices, any integers with ``start <= stop`` (outside ``[0, D)``: zero slices).

    Returns
    -------
    volume : (B, 2C, stop - start, H, W) tensor
        In the channels-last 3-D layout.
    """
    B, C, H, W = feat_left.shape
    left = feat_left.permute(0, 2, 3, 1)                               # (B, H, W, C)
    right = feat_right.permute(0, 2, 3, 1)
    volume = feat_left.new_zeros(B, stop - start, H, W, 2 * C)         # (B, n, H, W, 2C)
    for d in range(max(start, 0), min(stop, max_disp)):
        volume[:, d - start, :, d:, :C] = left[:, :, d:]
        volume[:, d - start, :, d:, C:] = right[:, :, : W - d]
    return volume.permute(0, 4, 1, 2, 3)                               # (B, 2C, n, H, W), channels last
