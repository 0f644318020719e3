"""The learned two-stream cost aggregation of Yu et al. (2018), in torch.

A proposal stream turns the matching cost ``C0 (B, D, H, W)`` into G
aggregation proposals ``(B, G, D, H, W)``; a guidance stream turns the left
image into G per-pixel weights ``(B, G, H, W)`` that sum to 1 over G; the fusion
keeps, at each cost cell, the largest weighted proposal (Algorithm 1, Eqs. (4)-(5)),
or, with ``fusion="sum"``, their guidance-weighted sum.
The NumPy twin is :mod:`stereo_edu.ref.network.two_stream`, fed with the state dict of
:class:`TwoStream`.  Outputs follow the input's dtype and device.
"""

from __future__ import annotations

import torch
from torch import nn

from ...checks import check_positive_int, made_here
from ...ref.impl import available
from ...ref.network.two_stream import FUSIONS, MODES, check_fusion, check_mode, phase_filter, pixel_filter
from ..checks import check_cost, check_image

__all__ = ["ProposalStream", "GuidanceStream", "TwoStream", "fuse", "guided_sum", "MODES", "FUSIONS"]


def check_cost_image(cost, image) -> None:
    """A cost ``(B, D, H, W)`` and the image ``(B, 3, H, W)`` that guides its aggregation."""
    check_cost(cost)
    check_image(image)
    B, D, H, W = cost.shape
    if image.shape[0] != B or image.shape[2:] != (H, W):
        raise ValueError(f"image must have shape (B, 3, H, W) = ({B}, 3, {H}, {W}) to match cost, "
                         f"got {tuple(image.shape)}")

#: Under torch.no_grad, TwoStream runs its proposals a chunk of disparities at a time once they
#: would exceed this many bytes (the result is the same; the peak memory is not).
INFERENCE_CHUNK_BYTES = 256 << 20


class ProposalStream(nn.Module):
    """The proposal stream: G learned, separable linear filters of the cost (Algorithm 1, steps 1-4).

    Parameters
    ----------
    proposals : int
        Number G of aggregation proposals (8 by default, our choice: the paper gives no value); >= 1.

    Notes
    -----
    ``conv_d``: Conv3d(1, G, (3, 1, 1)) along D; ``conv_h``: Conv3d(G, G, (1, 3, 1))
    along H; ``conv_w``: Conv3d(G, G, (1, 1, 3)) along W; ``conv_g``: Conv3d(G, G, 1)
    across the proposals; each with a bias, zero ("same") padding, and no batch
    norm or ReLU between them.  Algorithm 1 and Eq. (4) of the paper describe each
    step as a convolution of the cost, so each proposal is a learned linear
    aggregation filter of ``C0``, separable along D, H and W; the nonlinearity
    of the stream is the max selection of the fusion (:func:`fuse`); there is
    no batch norm.

    Being linear, the four layers compose into one 2-D convolution over
    (h, w) (:meth:`kernel`), and that is how :meth:`forward` computes them: its
    input channels are the cost at ``d - 1, d, d + 1`` (of a few neighbouring
    disparities at once, :meth:`parts`), and the biases, which the zero padding
    trims at the border, come from the same filter applied to an image of ones.
    The numbers are those of the four layers run one after the other
    (:meth:`layers`; the NumPy twin does the same), to rounding; a CPU computes
    them several times faster, because the stream's G-channel volumes are made
    once instead of four times (chapter 05).  :class:`TwoStream` with the
    sum fusion makes no proposal volume at all (:func:`guided_sum`).

    References
    ----------
    L. Yu, Y. Wang, Y. Wu and Y. Jia, "Deep stereo matching with explicit cost
    aggregation sub-architecture", AAAI 2018, Sec. "Cost Aggregation", Algorithm 1.

    Examples
    --------
    >>> ProposalStream(4)(torch.zeros(2, 6, 5, 7)).shape
    torch.Size([2, 4, 6, 5, 7])
    >>> sum(p.numel() for p in ProposalStream(8).parameters())     # 7 G^2 + 7 G
    504
    """

    def __init__(self, proposals: int = 8):
        super().__init__()
        G = check_positive_int("proposals", proposals)
        self.conv_d = nn.Conv3d(1, G, (3, 1, 1), padding=(1, 0, 0))
        self.conv_h = nn.Conv3d(G, G, (1, 3, 1), padding=(0, 1, 0))
        self.conv_w = nn.Conv3d(G, G, (1, 1, 3), padding=(0, 0, 1))
        self.conv_g = nn.Conv3d(G, G, 1)

    @torch.no_grad()
    def reset_identity(self) -> ProposalStream:
        """Set every layer to pass its input through: each proposal starts as a copy of the cost.

        The start :class:`~stereo_edu.nn.network.model.StereoNet` uses on a classical cost, whose
        scaled values are large: from a random linear filter of them, soft-argmin's softmax
        saturates and the gradients all but vanish.
        """
        for conv, centre in ((self.conv_d, (1, 0, 0)), (self.conv_h, (0, 1, 0)), (self.conv_w, (0, 0, 1)),
                             (self.conv_g, (0, 0, 0))):
            conv.weight.zero_()
            conv.bias.zero_()
            for g in range(conv.out_channels):
                conv.weight[(g, min(g, conv.in_channels - 1), *centre)] = 1.0
        return self

    def forward(self, cost: torch.Tensor) -> torch.Tensor:
        # cost: (B, D, H, W) -> proposals (B, G, D, H, W)
        return self.assemble(*self.parts(cost), depth=cost.shape[1])

    def parts(self, cost: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The proposals in two parts: the filtered cost and the biases ``(1, G, H, W)``.

        The filtered cost is ``(B, ceil(D / k), H, W, k, G)``: the convolution takes ``k``
        disparities in one row, its input channels the cost at ``k d - 1, ..., k d + k`` and its
        output channels the ``k`` disparities' ``G`` proposals, so that it has at least 8 of them
        (``k = max(1, 8 // G)``): oneDNN's kernel fills its registers, which one disparity a row
        does not at G = 4, forward and backward.  The proposals are the two parts'
        sum (:meth:`assemble`); the biases do not depend on ``d``, so a fusion that is linear in
        the proposals (the sum) adds them after it, one plane per proposal instead of a volume
        (:func:`guided_sum`).
        """
        check_cost(cost)
        B, D, H, W = cost.shape
        weight, bias = (t.to(cost.dtype) for t in self.kernel())
        G = weight.shape[0]
        k = max(1, 8 // G)
        rows = -(-D // k)
        x = torch.nn.functional.pad(cost, (0, 0, 0, 0, 1, 1 + rows * k - D))   # (B, rows k + 2, H, W)
        taps = x.unfold(1, k + 2, k).reshape(B * rows, H, W, k + 2)          # cost at k j - 1 ... k j + k
        taps = taps.permute(0, 3, 1, 2)                                 # (B rows, k + 2, H, W), channels last
        packed = torch.stack([torch.nn.functional.pad(weight[:, :3], (0, 0, 0, 0, r, k - 1 - r))
                              for r in range(k)])                           # (k, G, k + 2, 3, 3)
        out = torch.nn.functional.conv2d(taps, packed.flatten(0, 1), padding=1)   # (B rows, k G, H, W)
        ones = cost.new_ones(1, 1, H, W)                                    # the biases, the same at every d
        biases = torch.nn.functional.conv2d(ones, weight[:, 3:], bias, padding=1)   # (1, G, H, W)
        return out.permute(0, 2, 3, 1).view(B, rows, H, W, k, G), biases

    @staticmethod
    def assemble(filtered: torch.Tensor, biases: torch.Tensor, depth: int) -> torch.Tensor:
        """The proposals ``(B, G, depth, H, W)`` from the :meth:`parts` of a cost of ``depth`` disparities."""
        B, rows, H, W, k, G = filtered.shape
        P = filtered.permute(0, 5, 1, 4, 2, 3).reshape(B, G, rows * k, H, W)[:, :, :depth]
        return P + biases[:, :, None]

    def layers(self, cost: torch.Tensor) -> torch.Tensor:
        """The same proposals as :meth:`forward`, by the four layers one after another, as
        Algorithm 1 writes them: the slower way, kept to read beside the paper and to test against."""
        check_cost(cost)
        x = cost[..., None]                                              # (B, D, H, W, 1)
        x = _axis_conv(x, self.conv_d.weight[:, :, :, 0, 0], self.conv_d.bias, axis=1)
        x = _axis_conv(x, self.conv_h.weight[:, :, 0, :, 0], self.conv_h.bias, axis=2)
        x = _axis_conv(x, self.conv_w.weight[:, :, 0, 0, :], self.conv_w.bias, axis=3)
        x = _matmul_channels(x, self.conv_g.weight[:, :, 0, 0, 0].t(), self.conv_g.bias)
        return x.permute(0, 4, 1, 2, 3)                                  # (B, G, D, H, W)

    def kernel(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The four layers as one 2-D convolution over (h, w): ``(weight (G, 4, 3, 3), bias (G,))``.

        Input channels 0-2 are the cost at ``d - 1, d, d + 1``: the weights composed,
        ``sum wg[g, c] ww[c, b, x] wh[b, a, y] wd[a, k]``, one 3x3x3 filter per proposal.
        Channel 3 applies to an image of ones (zero outside, as the padding is): through it pass
        ``conv_d``'s and ``conv_h``'s biases, which the later layers' zero padding cuts off
        within one pixel of the border; ``conv_w``'s and ``conv_g``'s reach every pixel
        whole, and are the bias.
        """
        wd, bd = self.conv_d.weight[:, 0, :, 0, 0], self.conv_d.bias         # (G, 3): [a, k]
        wh, bh = self.conv_h.weight[:, :, 0, :, 0], self.conv_h.bias         # [b, a, y]
        ww, bw = self.conv_w.weight[:, :, 0, 0, :], self.conv_w.bias         # [c, b, x]
        wg, bg = self.conv_g.weight[:, :, 0, 0, 0], self.conv_g.bias         # [o, c]
        gw = torch.einsum("oc,cbx->obx", wg, ww)                             # conv_g after conv_w
        cost = torch.einsum("obx,bay,ak->okyx", gw, wh, wd)                   # (G, 3, 3, 3)
        ones = torch.einsum("obx,bay,a->oyx", gw, wh, bd)                     # conv_d's bias, cut twice
        row = torch.einsum("obx,b->ox", gw, bh)                               # conv_h's, cut along w only
        ones = ones + torch.stack([torch.zeros_like(row), row, torch.zeros_like(row)], dim=1)
        return torch.cat([cost, ones[:, None]], dim=1), bg + wg @ bw


def _matmul_channels(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x (..., Cin) @ weight (Cin, Cout) + bias``: a 1x1x1 convolution in channels-last layout."""
    out = torch.addmm(bias.to(x.dtype), x.reshape(-1, x.shape[-1]), weight.to(x.dtype))
    return out.view(*x.shape[:-1], weight.shape[1])


def _axis_conv(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, axis: int) -> torch.Tensor:
    """A 3-tap convolution along one spatial ``axis`` of ``x (B, D, H, W, Cin)``, zero-padded.

    The same numbers as ``Conv3d`` with a 3x1x1, 1x3x1 or 1x1x3 kernel (``weight (Cout, Cin, 3)``),
    computed as one matrix product of the three shifted copies stacked on the channel axis.
    """
    n = x.shape[axis]
    padded = torch.nn.functional.pad(x, [0, 0] + [0, 0] * (3 - axis) + [1, 1])
    taps = torch.cat([padded.narrow(axis, k, n) for k in range(3)], dim=-1)    # (..., 3 Cin): k Cin + i
    return _matmul_channels(taps, weight.permute(2, 1, 0).reshape(-1, weight.shape[0]), bias)


class GuidanceStream(nn.Module):
    """The guidance stream: per-pixel weights over the G proposals from the image (steps 5-7).

    Parameters
    ----------
    proposals : int
        Number G of proposals to weigh; >= 1.
    width : int
        Channels of the two hidden layers; >= 1.
    extra : int
        Input channels beside the image's three, passed to :meth:`forward` as ``extra``
        (0 in the paper; the proposals' confidence in :class:`stereo_edu.nn.network.windows.WindowStream`).

    Notes
    -----
    ``conv1``: Conv2d(3 + extra, width, 5, padding=2), ReLU; ``conv2``: Conv2d(width,
    width, 3, padding=1), ReLU; ``conv3``: Conv2d(width, G, 1); then a softmax
    over G: "the guidance is converted into probability value using the softmax
    method along the dimension of G".  The image, in [0, 1] at full resolution,
    is shifted by -0.5 first, as in :class:`stereo_edu.nn.network.features.FeatureExtractor`.

    References
    ----------
    L. Yu et al., AAAI 2018, Sec. "Cost Aggregation", Algorithm 1.

    Examples
    --------
    >>> guide = GuidanceStream(3, 4)(torch.rand(1, 3, 5, 7))
    >>> guide.shape, bool(torch.allclose(guide.sum(dim=1), torch.ones(1, 5, 7)))
    (torch.Size([1, 3, 5, 7]), True)
    """

    def __init__(self, proposals: int = 8, width: int = 16, extra: int = 0):
        super().__init__()
        G, width = check_positive_int("proposals", proposals), check_positive_int("width", width)
        if isinstance(extra, bool) or not isinstance(extra, int) or extra < 0:
            raise ValueError(f"extra must be an int >= 0 (more input channels), got {extra!r}")
        self.extra = extra
        self.conv1 = nn.Conv2d(3 + extra, width, 5, padding=2)
        self.conv2 = nn.Conv2d(width, width, 3, padding=1)
        self.conv3 = nn.Conv2d(width, G, 1)

    def logits(self, image: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """The guidance before the softmax, ``(B, G, H, W)``: what shows the image's structure.

        The softmax output sums to 1 over G, so its mean over G is ``1 / G`` at every pixel;
        the paper's Fig. 4 ("averaging the output of the guidance stream along the dimension G")
        can only show structure if it averages these scores.
        """
        check_image(image)
        x = image - 0.5
        want = (image.shape[0], self.extra, *image.shape[2:])
        if (extra is None) != (self.extra == 0) or (extra is not None and tuple(extra.shape) != want):
            got = None if extra is None else tuple(extra.shape)
            what = f"a (B, {self.extra}, H, W) tensor" if self.extra else "None"
            raise ValueError(f"extra must be {what} to match image {tuple(image.shape)}, got {got}")
        if extra is not None:
            x = torch.cat([x, extra.to(x.dtype)], dim=1)                 # (B, 3 + extra, H, W)
        x = torch.relu(self.conv1(x))                                    # (B, width, H, W)
        x = torch.relu(self.conv2(x))
        return self.conv3(x)                                             # (B, G, H, W)

    def forward(self, image: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        # image: (B, 3, H, W), extra: (B, E, H, W) or None -> guidance (B, G, H, W)
        return torch.softmax(self.logits(image, extra), dim=1)


def fuse(proposals: torch.Tensor, guidance: torch.Tensor, fusion: str = "max") -> torch.Tensor:
    """Fusion of the two streams at each cost cell (steps 8-9).

    Parameters
    ----------
    proposals : (B, G, D, H, W) float tensor
    guidance : (B, G, H, W) float tensor
        Weights over G (a softmax in :class:`GuidanceStream`).
    fusion : {"max", "sum"}
        ``"max"``: the largest guided proposal, Eq. (5) as the paper writes it;
        ``"sum"``: the guidance-weighted sum of the proposals.

    Returns
    -------
    cost : (B, D, H, W) tensor
        ``C_a(d, h, w) = max_g P(g, d, h, w) * G(g, h, w)`` (``"max"``) or
        ``sum_g P(g, d, h, w) * G(g, h, w)`` (``"sum"``).

    Notes
    -----
    Both are differentiable (the max almost everywhere).  What each does in training -- the max
    clips the best (negative) costs once the guidance is one-hot and sends the gradient to one
    proposal; the sum is the expectation under the softmax, an image-guided mixture of linear
    filters of the cost -- is chapter 05's section "A better-posed fusion".

    Examples
    --------
    >>> P = torch.tensor([1.0, -4.0]).view(1, 2, 1, 1, 1)
    >>> w = torch.tensor([0.5, 0.5]).view(1, 2, 1, 1)
    >>> fuse(P, w).flatten(), fuse(P, w, "sum").flatten()
    (tensor([0.5000]), tensor([-1.5000]))
    """
    fusion = check_fusion(fusion)
    if not isinstance(proposals, torch.Tensor) or proposals.ndim != 5 or not proposals.is_floating_point():
        got = tuple(proposals.shape) if isinstance(proposals, torch.Tensor) else type(proposals).__name__
        raise ValueError(f"proposals must be a float tensor (B, G, D, H, W), got {got}")
    B, G, D, H, W = proposals.shape
    if (not isinstance(guidance, torch.Tensor) or not guidance.is_floating_point()
            or tuple(guidance.shape) != (B, G, H, W)):
        got = tuple(guidance.shape) if isinstance(guidance, torch.Tensor) else type(guidance).__name__
        raise ValueError(f"guidance must be a float tensor (B, G, H, W) = ({B}, {G}, {H}, {W}) to match "
                         f"proposals, got {got}")
    weighted = proposals * guidance[:, :, None]                             # (B, G, D, H, W)
    return weighted.sum(dim=1) if fusion == "sum" else weighted.amax(dim=1)  # (B, D, H, W)


class _WeightedSum(torch.autograd.Function):
    """``out[b, k j + r, h, w] = sum_g x[b, j, h, w, r, g] * w[b, 0, h, w, g]``, by hand.

    For ``x (B, rows, H, W, k, G)`` (:meth:`ProposalStream.parts`) and ``w (B, 1, H, W, G)``, the
    product summed over g with fewer passes over the volume than autograd makes: the forward
    adds one proposal at a time (no G-channel product is made), the backward makes the gradient
    of ``x`` in ``x``'s own layout (no copy before the convolution's backward) and that of ``w``
    as one product summed over the disparities.
    """

    @staticmethod
    def forward(ctx, x, w):
        ctx.save_for_backward(x, w)
        B, rows, H, W, k, G = x.shape
        out = x.new_empty((B, rows, k, H, W), dtype=torch.result_type(x, w))
        for r in range(k):
            o = torch.mul(x[..., r, 0], w[..., 0], out=out[:, :, r])
            for g in range(1, G):
                o.addcmul_(x[..., r, g], w[..., g])
        return out.view(B, rows * k, H, W)

    @staticmethod
    def backward(ctx, grad):
        x, w = ctx.saved_tensors
        B, rows, H, W, k, G = x.shape
        grad = grad.reshape(B, rows, k, H, W).permute(0, 1, 3, 4, 2)[..., None]   # (B, rows, H, W, k, 1)
        grad_x = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.empty_like(x, dtype=grad.dtype)                  # in x's layout
            grad_x = torch.mul(grad, w[:, :, :, :, None], out=grad_x).to(x.dtype)
        if ctx.needs_input_grad[1]:
            grad_w = (grad * x).sum(dim=(1, 4)).to(w.dtype)[:, None]                # (B, 1, H, W, G)
        return grad_x, grad_w


def guided_sum(filtered: torch.Tensor, guidance: torch.Tensor, biases: torch.Tensor,
               depth: int) -> torch.Tensor:
    """The sum fusion computed from the proposal stream's parts (:meth:`ProposalStream.parts`).

    ``fuse(ProposalStream.assemble(filtered, biases, depth), guidance, "sum")`` to rounding:
    ``sum_g G_g (F_g + b_g) = sum_g G_g F_g + sum_g G_g b_g``, the second term one plane.  This is
    how :class:`TwoStream` computes the sum fusion; in a training step it took about half the
    time of the proposals made and then summed, when the project measured the two (chapter 05).

    Parameters
    ----------
    filtered : (B, rows, H, W, k, G) float tensor
        ``rows k >= depth``.
    guidance : (B, G, H, W) float tensor
    biases : (1 or B, G, H, W) float tensor
    depth : int
        D, the disparities of the cost.

    Returns
    -------
    cost : (B, depth, H, W) tensor
    """
    weights = guidance.permute(0, 2, 3, 1)[:, None].contiguous()           # (B, 1, H, W, G), small
    out = _WeightedSum.apply(filtered, weights)[:, :depth]                   # (B, depth, H, W)
    return out + (guidance * biases).sum(dim=1, keepdim=True)


class TwoStream(nn.Module):
    """Learned cost aggregation: proposal stream, guidance stream and their fusion (Algorithm 1).

    Parameters
    ----------
    proposals : int
        Number G of proposals; >= 1.
    width : int
        Hidden channels of the guidance stream; >= 1.
    mode : {"two-stream", "no-guidance", "no-proposals"}
        The full model or one of the ablations of Table 3 (Scene Flow).
    fusion : {"max", "sum"}
        How the guidance selects among the proposals (:func:`fuse`).

    Notes
    -----
    ``"two-stream"``: ``fuse(proposal(C0), guidance(I), fusion)``.  ``"no-guidance"``: no
    ``guidance`` child, the max over g of the proposals, unweighted (their mean with
    ``fusion="sum"``, the sum under uniform weights).
    ``"no-proposals"``: no ``proposal`` child; we read it as the fusion of G
    copies of ``C0`` with the guidance, ``max_g C0 * G_g``, which equals
    ``C0 * max_g G`` where ``C0 >= 0`` and ``C0 * min_g G`` where ``C0 < 0``: a
    learned per-pixel scale of the cost, with no aggregation over neighbours.
    The state dict names (``proposal.conv_d.weight``, ``guidance.conv1.weight``
    ...) are those that :func:`stereo_edu.ref.network.two_stream.two_stream` reads.

    References
    ----------
    L. Yu et al., AAAI 2018, Sec. "Cost Aggregation", Algorithm 1, Eqs. (4)-(5).

    Examples
    --------
    >>> net = TwoStream(4, 8)
    >>> net(torch.rand(2, 6, 5, 7), torch.rand(2, 3, 5, 7)).shape
    torch.Size([2, 6, 5, 7])
    >>> sum(p.numel() for p in TwoStream(8, 16).parameters())
    4176
    """

    def __init__(self, proposals: int = 8, width: int = 16, mode: str = "two-stream", fusion: str = "max"):
        super().__init__()
        self.mode = check_mode(mode)
        self.fusion = check_fusion(fusion)
        self.proposals = check_positive_int("proposals", proposals)
        width = check_positive_int("width", width)
        if mode != "no-proposals":
            self.proposal = ProposalStream(proposals)
        if mode != "no-guidance":
            self.guidance = GuidanceStream(proposals, width)

    def forward(self, cost: torch.Tensor, image: torch.Tensor, *, return_streams: bool = False):
        # cost: (B, D, H, W), image: (B, 3, H, W) -> aggregated (B, D, H, W)
        check_cost_image(cost, image)
        B, D, H, W = cost.shape
        Gw = self.guidance(image) if self.mode != "no-guidance" else None          # (B, G, H, W)
        inference = not return_streams and not torch.is_grad_enabled()
        if inference and self.filters_by_pixel(cost):
            return self._sum_by_pixel_filters(cost, Gw)
        slice_bytes = B * self.proposals * H * W * cost.element_size()
        if inference and D * slice_bytes > INFERENCE_CHUNK_BYTES:
            return self._select_in_chunks(cost, Gw, max(1, INFERENCE_CHUNK_BYTES // slice_bytes))
        out, P = self.aggregate(cost, Gw, keep=return_streams)                # P: (B, G, D, H, W)
        return (out, P, Gw) if return_streams else out

    def aggregate(self, cost, Gw, keep: bool = True):
        """The proposals and their fusion of a cost ``(B, D, H, W)`` under the guidance ``Gw``
        ``(B, G, H, W)`` (None with ``"no-guidance"``): ``(C_a, P)``, ``C_a`` ``(B, D, H, W)`` and the
        proposals ``P`` ``(B, G, D, H, W)``, None unless ``keep`` (or the mode needs them)."""
        if self.mode == "two-stream" and self.fusion == "sum":               # linear: no proposal volume
            D = cost.shape[1]
            filtered, biases = self.proposal.parts(cost)
            out = guided_sum(filtered, Gw, biases, D)
            return out, (self.proposal.assemble(filtered, biases, D) if keep else None)
        P = self.proposal(cost) if self.mode != "no-proposals" else None
        return self.select(cost, P, Gw), P

    def select(self, cost, P, Gw):
        """Steps 8-9 for this mode: the proposals ``P`` ``(B, G, D, H, W)`` (or G copies of the cost)
        weighted by ``Gw``, then fused over G (:func:`fuse`): ``(B, D, H, W)``."""
        if self.mode == "two-stream":
            return fuse(P, Gw, self.fusion)
        if self.mode == "no-guidance":
            return P.amax(dim=1) if self.fusion == "max" else P.mean(dim=1)
        B, D, H, W = cost.shape
        return fuse(cost[:, None].expand(B, self.proposals, D, H, W), Gw, self.fusion)

    def filters_by_pixel(self, cost: torch.Tensor) -> bool:
        """Whether the aggregation of ``cost`` without autograd runs as one compiled filter per pixel
        (:meth:`from_phases`): the sum fusion of the full model, on a CPU, float32 or float64."""
        return self.mode == "two-stream" and self.fusion == "sum" and cost.device.type == "cpu" \
            and cost.dtype in (torch.float32, torch.float64) and available()

    @torch.no_grad()
    def from_phases(self, phases: torch.Tensor, image: torch.Tensor,
                    size: tuple[int, int, int]) -> torch.Tensor:
        """The aggregated cost of the C0 whose phases :meth:`CostNet.phases
        <stereo_edu.nn.network.cost_net.CostNet.phases>` gives, without C0 interleaved (inference).

        Parameters
        ----------
        phases : (B, e_D, e_H, e_W, 8) float tensor
            As :func:`stereo_edu.ref.network.two_stream.from_phases` reads them, one sample at a time.
        image : (B, 3, H, W) float tensor
            The left image.
        size : (int, int, int)
            C0's ``(D, H, W)``.

        Returns
        -------
        cost : (B, D, H, W) tensor
            ``self(C0, image)`` to rounding, where :meth:`filters_by_pixel` holds.
        """
        check_image(image)
        if not self.filters_by_pixel(phases):
            raise ValueError("TwoStream.from_phases needs the sum fusion of the full model on a CPU, "
                             f"float32 or float64, got mode {self.mode!r}, fusion {self.fusion!r}, "
                             f"{phases.dtype} on {phases.device}")
        kernels, planes = self._pixel_kernels(self.guidance(image), phases.dtype)
        with made_here():
            out = [torch.from_numpy(phase_filter(p, size, k, b, impl="compiled"))
                   for p, k, b in zip(phases.numpy(), kernels, planes, strict=True)]
        return out[0][None] if len(out) == 1 else torch.stack(out)                 # (B, D, H, W)

    def _pixel_kernels(self, Gw, dtype) -> tuple[list, list]:
        """Each pixel's filter of the sum fusion, ``sum_g G_g K_g``, and bias, ``sum_g G_g b_g``: per
        sample a ``(3, 3, 3, H, W)`` and an ``(H, W)`` array."""
        weight, bias = (t.to(dtype) for t in self.proposal.kernel())               # (G, 4, 3, 3), (G,)
        B, G, H, W = Gw.shape
        kernels = torch.einsum("gaij,bghw->baijhw", weight[:, :3], Gw.to(dtype))   # (B, 3, 3, 3, H, W)
        ones = Gw.new_ones(1, 1, H, W, dtype=dtype)
        biases = torch.nn.functional.conv2d(ones, weight[:, 3:], bias, padding=1)   # (1, G, H, W)
        planes = (Gw.to(dtype) * biases).sum(dim=1)                                 # (B, H, W)
        return [t.detach().contiguous().numpy() for t in (kernels, planes)]

    def _sum_by_pixel_filters(self, cost, Gw):
        """The sum fusion at inference as one 3x3x3 filter per pixel, compiled
        (:func:`stereo_edu.ref.network.two_stream.pixel_filter`): ``sum_g G_g (K_g * C0 + b_g) =
        (sum_g G_g K_g) * C0 + sum_g G_g b_g``, no proposal volume."""
        kernels, planes = self._pixel_kernels(Gw, cost.dtype)
        with made_here():
            out = [torch.from_numpy(pixel_filter(c, k, b, impl="compiled"))
                   for c, k, b in zip(cost.detach().contiguous().numpy(), kernels, planes, strict=True)]
        return out[0][None] if len(out) == 1 else torch.stack(out)                 # (B, D, H, W)

    def _select_in_chunks(self, cost, Gw, chunk: int):
        """The same as the whole-volume path, ``chunk`` disparities at a time (inference only).

        The proposals are G full-resolution volumes: at a KITTI frame with D = 192 and G = 8 each
        of the stream's tensors holds 2.9 GB.  Only ``conv_d`` (3x1x1) mixes disparities, so a
        chunk needs one more slice on either side; the outputs of those halo slices are dropped.
        """
        B, D, H, W = cost.shape
        out = cost.new_empty(B, D, H, W)
        for d0 in range(0, D, chunk):
            d1 = min(d0 + chunk, D)
            lo, hi = max(d0 - 1, 0), min(d1 + 1, D)                                 # with the halo
            out[:, d0:d1] = self.aggregate(cost[:, lo:hi], Gw, keep=False)[0][:, d0 - lo: d1 - lo]
        return out
