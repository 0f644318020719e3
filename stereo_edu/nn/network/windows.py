"""Learned aggregation with the support of real windows, in torch: classical windows as proposals.

The paper's proposal stream sees a 3x3x3 neighbourhood of the cost; this one
offers the guidance stream boxes of 3 to 33 pixels and guided filters, and
learns only which of them to trust at each pixel (from the image and from each
proposal's confidence).  The NumPy twin, and the reasons, are in
:mod:`stereo_edu.ref.network.windows`; the state dict names (``guidance.conv1.weight``
...) are those :func:`stereo_edu.ref.network.windows.window_stream` reads.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ...checks import describe
from ...ref.impl import available
from ...ref.network.windows import (
    GUIDED_EPS,
    MARGIN_SCALE,
    WINDOWS,
    confidence_dhw,
    fuse_soft_argmin,
    parse_windows,
    slant_shifts,
    window_name,
)
from ..classical.aggregate import box, guided
from .two_stream import GuidanceStream, check_cost_image, fuse

__all__ = ["WindowStream", "window_proposals", "confidence", "slant", "choice_loss", "WINDOWS"]

#: Under torch.no_grad the windows filter this many bytes of cost at a time at most (the guided
#: filter holds several volumes of the chunk's size); the result is the same.
WINDOW_CHUNK_BYTES = 128 << 20


def window_proposals(cost: torch.Tensor, image: torch.Tensor, windows=WINDOWS) -> torch.Tensor:
    """Each window of ``windows`` applied to ``cost (B, D, H, W)``: proposals ``(B, G, D, H, W)``.

    Twin of :func:`stereo_edu.ref.network.windows.window_proposals` (a radius past the image is cut
    to ``min(H, W) - 1``, which changes nothing); differentiable in the cost and the image.
    When no gradient is asked for (``torch.no_grad``, or a classical cost, which needs none in
    training either) a float32 cost on a CPU is filtered by the library's compiled classical
    kernels (:func:`_proposals_by_the_references`), and any other large cost a chunk of
    disparities at a time (each window filters every slice on its own, so the result is the
    same).

    Parameters
    ----------
    cost : (B, D, H, W) float tensor
        The matching cost ``C0``; lower is better.
    image : (B, 3, H, W) float tensor
        The left image in [0, 1], the guided filters' guide; same dtype and device as ``cost``.
    windows : sequence of str
        ``"box:R"`` (``"box:0"`` is the cost itself), ``"guided:R"`` (eps
        :data:`stereo_edu.ref.network.windows.GUIDED_EPS`) and ``"slant:R:G"`` (:func:`slant`), as
        :func:`stereo_edu.ref.network.windows.parse_windows` reads them;
        :data:`stereo_edu.ref.network.windows.WINDOWS` by default.

    Returns
    -------
    proposals : (B, G, D, H, W) tensor
        ``G = len(windows)``, in the dtype and on the device of ``cost``.

    Examples
    --------
    >>> P = window_proposals(torch.full((1, 2, 5, 6), 0.5), torch.zeros(1, 3, 5, 6), ["box:1", "guided:9"])
    >>> P.shape, bool((P - 0.5).abs().max() < 1e-6)
    (torch.Size([1, 2, 2, 5, 6]), True)
    """
    check_cost_image(cost, image)
    specs = parse_windows(windows)
    B, D, H, W = cost.shape
    limit = min(H, W) - 1
    needs_grad = torch.is_grad_enabled() and (cost.requires_grad or image.requires_grad)
    if not needs_grad and cost.device.type == "cpu" and cost.dtype == torch.float32:
        return _proposals_by_the_references(cost, image, specs, limit)
    chunk = D
    if not needs_grad:
        chunk = max(1, WINDOW_CHUNK_BYTES // max(1, B * H * W * cost.element_size()))
    out = cost.new_empty(B, len(specs), D, H, W) if chunk < D else None
    planes = []
    for g, (kind, radius, gradient) in enumerate(specs):
        r = max(1, min(radius, limit))
        apply = (lambda c, r=r: box(c, radius=r)) if kind == "box" else (
            lambda c, r=r: guided(c, image, radius=r, eps=GUIDED_EPS))
        if kind == "box" and radius == 0:                       # box:0, the cost itself
            apply = torch.clone
        elif kind == "slant":
            apply = lambda c, r=radius, s=gradient: slant(c, r, s)          # noqa: E731
        if out is None:
            planes.append(apply(cost))
            continue
        for d0 in range(0, D, chunk):
            out[:, g, d0:d0 + chunk] = apply(cost[:, d0:d0 + chunk])
    return out if out is not None else torch.stack(planes, dim=1)


def slant(cost: torch.Tensor, radius: int, gradient: float) -> torch.Tensor:
    """The slanted box of :func:`stereo_edu.ref.network.windows.slant` on ``(B, D, H, W)``; differentiable.

    Parameters
    ----------
    cost : (B, D, H, W) float tensor
        Not checked here (:func:`window_proposals` checks it).
    radius : int
        R: the window is ``(2 R + 1)`` pixels square, its width cut to the image's.
    gradient : float
        G, the disparity change per row down the image: row ``y + dy`` is read at disparity
        ``d + round(G dy)``; 0 gives the box.

    Returns
    -------
    cost : (B, D, H, W) tensor
        The mean over the window of the pixels that lie in the image and in ``0 .. D - 1``, in
        the dtype and on the device of ``cost``.

    Examples
    --------
    >>> bool((slant(torch.full((1, 3, 4, 5), 0.5), 1, 0.5) - 0.5).abs().max() < 1e-6)
    True
    """
    B, D, H, W = cost.shape
    k = min(radius, W - 1)
    rows = torch.nn.functional.avg_pool2d(cost, (1, 2 * k + 1), stride=1, padding=(0, k),
                                          count_include_pad=False)
    total = torch.zeros_like(rows)
    count = cost.new_zeros(1, D, H, 1)
    for dy, shift in slant_shifts(radius, gradient):
        y0, y1 = max(0, -dy), min(H, H - dy)
        d0, d1 = max(0, -shift), min(D, D - shift)
        if y0 >= y1 or d0 >= d1:
            continue
        total[:, d0:d1, y0:y1] = total[:, d0:d1, y0:y1] + rows[:, d0 + shift:d1 + shift, y0 + dy:y1 + dy]
        count[:, d0:d1, y0:y1] += 1
    return total / count


def _proposals_by_the_references(cost: torch.Tensor, image: torch.Tensor, specs, limit: int) -> torch.Tensor:
    """The same proposals by :mod:`stereo_edu.ref.classical.aggregate`'s compiled box and guided filters.

    Where nothing needs a gradient the library's classical kernels serve, several times faster
    than torch's pooling.  They agree to float32 rounding (the tests hold them within 1e-5).
    """
    out = torch.empty(cost.shape[0], len(specs), *cost.shape[1:], dtype=cost.dtype)
    for b, (c, im) in enumerate(zip(cost, image, strict=True)):
        for g, plane in enumerate(_planes(c, im, specs, limit)):
            out[b, g] = torch.from_numpy(plane)
    return out


def _planes(cost: torch.Tensor, image: torch.Tensor, specs, limit: int) -> list[np.ndarray]:
    """The proposals of one ``cost (D, H, W)``, float32 on the CPU, as G NumPy arrays ``(D, H, W)``, by
    the compiled classical kernels (``box:0`` is the cost itself, not a copy)."""
    from ...ref.classical.aggregate import box as ref_box
    from ...ref.classical.aggregate import guided as ref_guided
    from ...ref.network.windows import proposals_hwd

    costs = cost.numpy()
    guide = image.permute(1, 2, 0).contiguous().numpy()
    planes = []
    for kind, radius, gradient in specs:
        r = max(1, min(radius, limit))
        if kind == "box" and radius == 0:
            planes.append(costs)
        elif kind == "slant":                           # the (H, W, D) kernel: a transpose is cheaper
            hwd = np.ascontiguousarray(costs.transpose(1, 2, 0))
            plane = proposals_hwd(hwd, guide, [window_name((kind, radius, gradient))])[0]
            planes.append(np.ascontiguousarray(plane.transpose(2, 0, 1)))
        else:
            planes.append(ref_box(costs, radius=r) if kind == "box"
                          else ref_guided(costs, guide, radius=r, eps=GUIDED_EPS))
    return planes


def confidence(proposals: torch.Tensor) -> torch.Tensor:
    """Each proposal's best cost and its margin, ``(B, 2 G, H, W)``; constants of the graph.

    Twin of :func:`stereo_edu.ref.network.windows.confidence`: ``min_d P_g``, then
    ``MARGIN_SCALE * (m2 - m1)`` with ``m2`` the lowest cost at least 2 disparities away from
    the (first) arg-min; 0 where no such disparity exists.  Computed without gradient: the
    guidance reads them as inputs, as it reads the image.  Float32 proposals on the CPU go through
    the compiled pass of :func:`stereo_edu.ref.network.windows.confidence_dhw`.

    Examples
    --------
    >>> confidence(torch.tensor([3.0, 0.0, 1.0, 2.0, 0.5]).view(1, 1, 5, 1, 1)).flatten()
    tensor([0., 5.])
    """
    with torch.no_grad():
        if proposals.device.type == "cpu" and proposals.dtype == torch.float32 and available():
            # one compiled pass a proposal, equal to the loop below (the same float32 operations)
            return torch.stack([torch.from_numpy(confidence_dhw(p.numpy())) for p in proposals])
        B, G, D, H, W = proposals.shape
        best, margins = [], []
        for g in range(G):                          # one proposal at a time: one volume of scratch
            P = proposals[:, g].clone()                                        # (B, D, H, W)
            m1, arg = P.min(dim=1)                                             # (B, H, W) each
            for step in (-1, 0, 1):                 # hide d* - 1 .. d* + 1 (cut at the ends)
                P.scatter_(1, (arg + step).clamp(0, D - 1)[:, None], torch.inf)
            m2 = P.amin(dim=1)
            best.append(m1)
            margins.append(torch.where(torch.isfinite(m2), m2 - m1, torch.zeros_like(m1)) * MARGIN_SCALE)
        return torch.stack(best + margins, dim=1)


class WindowStream(nn.Module):
    """Learned per-pixel choice among classical windows of the cost (the paper's guidance, real support).

    Parameters
    ----------
    windows : sequence of str
        The proposals, ``"box:R"`` and ``"guided:R"`` (:data:`stereo_edu.ref.network.windows.WINDOWS`
        by default); G is their number.
    width : int
        Hidden channels of the guidance stream.

    Notes
    -----
    ``forward(C0, I) = sum_g softmax_g(guidance(I, confidence(P)))_g * P_g`` with
    ``P = window_proposals(C0, I)``: no weights in the proposals, the paper's guidance
    stream (:class:`~stereo_edu.nn.network.two_stream.GuidanceStream`) with ``2 G`` more input
    channels, the guidance-weighted sum as the fusion.  Parameters: those of the guidance,
    ``25 (3 + 2 G) width + 9 width^2 + G width`` weights and ``2 width + G`` biases
    (9,255 for the default G = 7 and width 16).

    Examples
    --------
    >>> net = WindowStream(["box:1", "box:4"], width=4)
    >>> net(torch.rand(2, 6, 8, 9), torch.rand(2, 3, 8, 9)).shape
    torch.Size([2, 6, 8, 9])
    >>> sum(p.numel() for p in WindowStream().parameters())
    9255
    """

    def __init__(self, windows=WINDOWS, width: int = 16):
        super().__init__()
        self.windows = tuple(window_name(spec) for spec in parse_windows(windows))
        G = len(self.windows)
        self.guidance = GuidanceStream(G, width, extra=2 * G)

    def extra_repr(self) -> str:
        return f"windows={list(self.windows)}"

    def forward(self, cost: torch.Tensor, image: torch.Tensor, *, return_streams: bool = False):
        # cost: (B, D, H, W), image: (B, 3, H, W) -> aggregated (B, D, H, W)
        check_cost_image(cost, image)
        P = window_proposals(cost, image, self.windows)                        # (B, G, D, H, W)
        Gw = self.guidance(image, confidence(P))                               # (B, G, H, W)
        out = fuse(P, Gw, "sum")
        return (out, P, Gw) if return_streams else out

    def infers_by_the_references(self, cost: torch.Tensor) -> bool:
        """Whether :meth:`disparity` serves ``cost``: no gradient asked for, float32 on the CPU, Numba."""
        return (not (torch.is_grad_enabled() and cost.requires_grad) and cost.device.type == "cpu"
                and cost.dtype == torch.float32 and available())

    def disparity(self, cost: torch.Tensor, image: torch.Tensor, scale: torch.Tensor,
                  radius: int) -> torch.Tensor:
        """The local soft-argmin (``radius``) of ``scale * forward(cost, image)``, ``(B, H, W)``: inference.

        The proposals, their confidence and the guidance as :meth:`forward` makes them, pair by pair
        and each proposal its own array (no stacked copy of them); then the weighted sum, the scale
        and the soft-argmin one image row at a time
        (:func:`stereo_edu.ref.network.windows.fuse_soft_argmin`), so that the fused volume is never
        written.  For :meth:`infers_by_the_references` costs; the tests hold it to
        :meth:`forward` and :func:`stereo_edu.nn.disparity.local_soft_argmin`.
        """
        check_cost_image(cost, image)
        specs, limit = parse_windows(self.windows), min(cost.shape[-2:]) - 1
        out = []
        for c, im in zip(cost, image, strict=True):
            planes = _planes(c, im, specs, limit)                             # G arrays (D, H, W)
            features = torch.from_numpy(confidence_dhw(planes))[None]        # (1, 2 G, H, W)
            weights = self.guidance(im[None], features)[0].contiguous().numpy()          # (G, H, W)
            out.append(torch.from_numpy(fuse_soft_argmin(planes, weights, float(scale), radius)))
        return torch.stack(out)                                                # (B, H, W)


def choice_loss(proposals: torch.Tensor, guidance: torch.Tensor, disp_gt: torch.Tensor,
                tolerance: float = 1.0) -> torch.Tensor:
    """The guidance's weight off the proposals whose winner is right, batched; differentiable in ``guidance``.

    Twin of :func:`stereo_edu.ref.network.windows.choice_loss` (which says why): ``proposals``
    ``(B, G, D, H, W)``, ``guidance`` ``(B, G, H, W)`` (the softmax), ``disp_gt`` ``(B, H, W)``; the mean
    over the informative pixels of the whole batch, 0 (with a zero gradient) where there is none.

    Parameters
    ----------
    proposals : (B, G, D, H, W) float tensor
        The windows of the cost (:func:`window_proposals`); read without gradient.
    guidance : (B, G, H, W) float tensor
        The guidance's softmax over the proposals.
    disp_gt : (B, H, W) tensor
        Ground truth; NaN, infinite, negative or ``>= D`` values mark pixels without one.
    tolerance : float
        A proposal is right at a pixel where its winner-take-all disparity lies within this
        (in pixels, 1.0 by default) of the truth.

    Returns
    -------
    loss : 0-d tensor
        The mean of ``-log sum_g w_g [g is right]`` over the informative pixels (some
        proposals right, some not), in the dtype of ``guidance``.

    Raises
    ------
    ValueError
        When an argument is not a tensor of its shape: ``(B, G, D, H, W)``, ``(B, G, H, W)`` and
        ``(B, H, W)``, with the sizes of ``proposals``.

    Examples
    --------
    >>> P = torch.ones(1, 2, 3, 1, 2)
    >>> P[0, 0, 1], P[0, 1, 2] = 0, 0
    >>> round(choice_loss(P, torch.full((1, 2, 1, 2), 0.5), torch.tensor([[[1.0, 2.0]]])).item(), 4)
    0.6931
    """
    if not isinstance(proposals, torch.Tensor) or proposals.ndim != 5:
        raise ValueError(f"proposals must be a (B, G, D, H, W) tensor, got {describe(proposals)}")
    B, G, D, H, W = proposals.shape
    if not isinstance(guidance, torch.Tensor) or tuple(guidance.shape) != (B, G, H, W):
        raise ValueError(f"guidance must be a (B, G, H, W) = {(B, G, H, W)} tensor, got {describe(guidance)}")
    if not isinstance(disp_gt, torch.Tensor) or tuple(disp_gt.shape) != (B, H, W):
        raise ValueError(f"disp_gt must be a (B, H, W) = {(B, H, W)} tensor, got {describe(disp_gt)}")
    with torch.no_grad():
        gt = disp_gt.to(torch.float64)
        valid = torch.isfinite(gt) & (gt >= 0) & (gt < D)
        winners = proposals.argmin(dim=2).to(torch.float64)                     # (B, G, H, W)
        right = (winners - torch.where(valid, gt, torch.zeros_like(gt))[:, None]).abs() < tolerance
        informative = valid & right.any(dim=1) & ~right.all(dim=1)
    if not informative.any():
        return guidance.sum() * 0
    mass = (guidance * right.to(guidance.dtype)).sum(dim=1)[informative]
    return -torch.log(mass.clamp_min(1e-12)).mean()
