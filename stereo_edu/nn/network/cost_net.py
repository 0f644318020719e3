"""The 3D encoder-decoder of Table 2 in torch: a batched, trainable twin of the NumPy reference.

The reference is :mod:`stereo_edu.ref.network.cost_net`.  :class:`CostNet` maps a half-resolution
feature volume ``(B, 2F, D2, H2, W2)`` (:func:`stereo_edu.nn.network.volume.feature_volume`) to the
initial cost C0 ``(B, D, H, W)`` at full resolution.  Its attributes are named after the rows of
Table 2, so the state dict reads like the paper: ``layer21.conv.weight``,
``layer33.bn.running_var``, ``layer37.bias``.
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from torch import nn

from ...checks import check_max_disp
from ...ref.network.cost_net import check_features, check_size, cost_net_flops, padded_size
from .features import ConvBN, DeconvBN, folded
from .volume import check_feature_maps, feature_volume, volume_slices

__all__ = ["CostNet", "PhaseConvTranspose3d", "conv3d", "phase_weight", "interleave", "volume_conv",
           "cost_net_flops"]

#: Torch's CPU convolutions take oneDNN's kernel for a float32 volume above this batch x channels x
#: depth x height (and a slower direct kernel below it).
_ONEDNN_MIN = 20480


class CostNet(nn.Module):
    """Layers 19-37 of Table 2: 3D convolutions down to 1/32 scale and transposed ones back up.

    Parameters
    ----------
    features : int
        F, the channels of the 2D features (32 in the paper); the volume has
        2F channels, the encoder 2F and 4F.

    Notes
    -----
    Yu et al. (2018), Table 2, which follows GC-Net (Kendall et al. 2017,
    their Table 1); Table 2 lists the layers and the decoder's additions but
    not what each encoder layer reads, so the wiring is GC-Net's:

    - layers 19-20: ConvBN(2F, F), ConvBN(F, F) on the volume, at 1/2 scale;
    - down units: a stride-2 ConvBN (21, 24, 27, 30) that reads the previous
      unit's stride-2 layer (layer 21 reads the volume, 2F -> 2F), then two
      stride-1 ConvBN (22-23, 25-26, 28-29, 31-32); 2F channels, 4F from 30;
    - up units: DeconvBN 33 (4F -> 2F) + layer 29, 34 (2F -> 2F) + layer 26,
      35 (2F -> 2F) + layer 23, 36 (2F -> F) + layer 20: each added after the
      unit's own BN and ReLU, as GC-Net does, and no ReLU after the sum;
    - layer 37: ``ConvTranspose3d(F, 1, 3, stride=2)`` with a bias and no BN
      or ReLU, to full resolution (computed by output phase,
      :class:`PhaseConvTranspose3d`).

    GC-Net's wiring is the one that reproduces the counts measured on a plain
    implementation of the paper's Tables 1 and 2 at F = 32 (the paper itself
    gives no counts): 2.845 M parameters for the features and this network,
    and 21.7 GFLOP for layers 21-23 at 128x256, D = 64; layer 21 reading
    layer 20 (F channels) would give 2.79 M parameters and 18.1 GFLOP.

    The volume is zero-padded at the far end of each axis to a multiple of 16
    (four stride-2 layers) and the output cropped back, as
    :func:`stereo_edu.ref.network.cost_net.cost_net` does.  In eval mode the network runs in the
    channels-last layout (``torch.channels_last_3d``), in which oneDNN's 3-D convolutions are
    faster on a CPU; training keeps the default layout, whose steps the stored runs took.

    References
    ----------
    L. Yu, Y. Wang, Y. Wu and Y. Jia, "Deep stereo matching with explicit cost
    aggregation sub-architecture", AAAI 2018, Table 2.  A. Kendall et al.,
    "End-to-end learning of geometry and context for deep stereo
    regression", ICCV 2017.

    Examples
    --------
    >>> net = CostNet(2).eval()
    >>> net(torch.zeros(1, 4, 3, 5, 8), size=(6, 9, 16)).shape        # (B, 2F, D2, H2, W2) -> (B, D, H, W)
    torch.Size([1, 6, 9, 16])
    >>> sum(p.numel() for p in CostNet(32).parameters())
    2685217
    """

    def __init__(self, features: int = 32):
        super().__init__()
        c = self.features = check_features(features)
        self.layer19 = ConvBN(2 * c, c, dims=3)
        self.layer20 = ConvBN(c, c, dims=3)
        self.layer21 = ConvBN(2 * c, 2 * c, stride=2, dims=3)
        self.layer22 = ConvBN(2 * c, 2 * c, dims=3)
        self.layer23 = ConvBN(2 * c, 2 * c, dims=3)
        self.layer24 = ConvBN(2 * c, 2 * c, stride=2, dims=3)
        self.layer25 = ConvBN(2 * c, 2 * c, dims=3)
        self.layer26 = ConvBN(2 * c, 2 * c, dims=3)
        self.layer27 = ConvBN(2 * c, 2 * c, stride=2, dims=3)
        self.layer28 = ConvBN(2 * c, 2 * c, dims=3)
        self.layer29 = ConvBN(2 * c, 2 * c, dims=3)
        self.layer30 = ConvBN(2 * c, 4 * c, stride=2, dims=3)
        self.layer31 = ConvBN(4 * c, 4 * c, dims=3)
        self.layer32 = ConvBN(4 * c, 4 * c, dims=3)
        self.layer33 = DeconvBN(4 * c, 2 * c)
        self.layer34 = DeconvBN(2 * c, 2 * c)
        self.layer35 = DeconvBN(2 * c, 2 * c)
        self.layer36 = DeconvBN(2 * c, c)
        self.layer37 = PhaseConvTranspose3d(c, 1)

    def extra_repr(self) -> str:
        return f"features={self.features}"

    def _check_volume(self, volume) -> None:
        if not isinstance(volume, torch.Tensor):
            raise ValueError(f"volume must be a torch tensor (B, 2F, D2, H2, W2), "
                             f"got {type(volume).__name__}")
        if volume.ndim != 5 or not volume.is_floating_point():
            raise ValueError(f"volume must be a float tensor (B, 2F, D2, H2, W2), got shape "
                             f"{tuple(volume.shape)} and dtype {volume.dtype}")
        if volume.shape[1] != 2 * self.features:
            raise ValueError(f"volume must have 2 * features = {2 * self.features} channels for "
                             f"CostNet(features={self.features}), got {volume.shape[1]} "
                             f"(volume shape {tuple(volume.shape)})")

    def forward(self, volume: torch.Tensor, size: tuple[int, int, int] | None = None) -> torch.Tensor:
        """The initial cost C0.

        Parameters
        ----------
        volume : (B, 2F, D2, H2, W2) float tensor
            Feature volume at half resolution, in the dtype and on the device
            of the module's parameters.
        size : (int, int, int), optional
            The full-resolution ``(D, H, W)``, each ``2 n - 1`` or ``2 n`` of
            ``(D2, H2, W2)``; None gives ``(2 D2, 2 H2, 2 W2)``.

        Returns
        -------
        cost : (B, D, H, W) tensor
            Dtype and device of ``volume``; differentiable.
        """
        self._check_volume(volume)
        B, C, D2, H2, W2 = volume.shape
        D, H, W = check_size(size, (D2, H2, W2))
        if self.inferring(volume):
            x = volume.contiguous(memory_format=torch.channels_last_3d)
            return self._infer(x, (D2, H2, W2), (D, H, W))
        pd, ph, pw = (p - n for p, n in zip(padded_size((D2, H2, W2)), (D2, H2, W2), strict=True))
        if self.training:
            x = F.pad(volume, (0, pw, 0, ph, 0, pd)) if pd or ph or pw else volume  # (B, 2F, D2', H2', W2')
        else:
            # Inference in the channels-last 3-D layout, where oneDNN's kernels run faster on a CPU
            # (the same numbers): the padded copy is made in that layout, once.
            x = torch.empty((B, C, D2 + pd, H2 + ph, W2 + pw), dtype=volume.dtype, device=volume.device,
                            memory_format=torch.channels_last_3d)
            if pd or ph or pw:
                x.zero_()
            x[:, :, :D2, :H2, :W2] = volume
        x20 = self.layer20(self.layer19(x))                          # (B, F, D2', H2', W2')
        x21 = self.layer21(x)                                        # (B, 2F, D2'/2, ...): from the volume
        x23 = self.layer23(self.layer22(x21))
        x24 = self.layer24(x21)                                      # (B, 2F, D2'/4, ...)
        x26 = self.layer26(self.layer25(x24))
        x27 = self.layer27(x24)                                      # (B, 2F, D2'/8, ...)
        x29 = self.layer29(self.layer28(x27))
        x = self.layer32(self.layer31(self.layer30(x27)))            # (B, 4F, D2'/16, ...)
        x = self.layer33(x) + x29                                    # (B, 2F, D2'/8, ...)
        x = self.layer34(x) + x26
        x = self.layer35(x) + x23
        x = self.layer36(x) + x20                                    # (B, F, D2', H2', W2')
        cost = self.layer37(x)[:, 0]                                 # (B, 2 D2', 2 H2', 2 W2')
        return cost[:, :D, :H, :W]                                   # (B, D, H, W)

    def from_features(self, feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int,
                      size: tuple[int, int, int] | None = None) -> torch.Tensor:
        """The initial cost C0 of the features' volume: ``self(feature_volume(feat_left, feat_right,
        max_disp), size)``.

        Parameters
        ----------
        feat_left, feat_right : (B, F, H2, W2) float tensor
            The half-resolution features of the left and right views, in the dtype and on the
            device of the module's parameters.
        max_disp : int
            D2, the volume's disparities at half resolution, ``1 <= D2 <= W2``.
        size : (int, int, int), optional
            As :meth:`forward` takes it.

        Returns
        -------
        cost : (B, D, H, W) tensor
            Differentiable where autograd is on.  Without autograd on a CPU, in eval mode, the
            volume is never built: layers 19 and 21, the two that read it, are computed from the
            features (:func:`volume_conv`), the same numbers to rounding.
        """
        check_feature_maps(feat_left, feat_right)
        if not self.inferring(feat_left):
            return self(feature_volume(feat_left, feat_right, max_disp), size=size)
        max_disp, half = self._check_features(feat_left, max_disp)
        return self._infer((feat_left, feat_right, max_disp), half, check_size(size, half))

    def _check_features(self, feat_left: torch.Tensor, max_disp) -> tuple[int, tuple[int, int, int]]:
        """``(D2, (D2, H2, W2))`` of features that :meth:`_infer` reads without their volume."""
        if feat_left.shape[1] != self.features:
            raise ValueError(f"feat_left must have features = {self.features} channels for "
                             f"CostNet(features={self.features}), got shape {tuple(feat_left.shape)}")
        max_disp = check_max_disp("max_disp", max_disp, feat_left.shape[-1])
        return max_disp, (max_disp, *feat_left.shape[2:])

    def inferring(self, x: torch.Tensor) -> bool:
        """Whether :meth:`forward` and :meth:`from_features` take the inference path (eval mode, no
        autograd, a CPU) for an input like ``x``."""
        return not self.training and not torch.is_grad_enabled() and x.device.type == "cpu"

    def _layers_19_20(self, x, half, need, padded) -> torch.Tensor:
        """Layers 19-20 of :meth:`_infer` on the volume ``x`` (see :func:`_volume_unit`), over ``[0, e)``
        (``e`` = ``need``)."""
        pads = [max(1, e + 2 - n) for e, n in zip(need, half, strict=True)]   # layer 19: [1 - p, n + p - 1)
        x19 = _volume_unit(self.layer19, x, 1, pads)
        for axis, (p, n, P) in enumerate(zip(pads, half, padded, strict=True)):
            x19.narrow(2 + axis, 0, p - 1).zero_()                       # index -1 (and -2): zero padding
            if n + p - 1 > P:
                x19.narrow(2 + axis, p - 1 + P, n + p - 1 - P).zero_()   # beyond the padded volume
        x20 = _unit(self.layer20, x19)
        return x20[:, :, pads[0] - 1:pads[0] - 1 + need[0], pads[1] - 1:pads[1] - 1 + need[1],
                   pads[2] - 1:pads[2] - 1 + need[2]]                     # index 0 first

    def _layer_21(self, x, half, padded) -> torch.Tensor:
        """Layer 21 of :meth:`_infer` on the volume ``x`` (see :func:`_volume_unit`): its output at the
        padded size, channels last."""
        p21 = [1 if n % 2 else 3 for n in half]            # 3 where n is even: one more output, in front
        y = _volume_unit(self.layer21, x, 2, p21)[:, :, p21[0] // 2:, p21[1] // 2:, p21[2] // 2:]
        B = y.shape[0]
        keep = [min(n // 2 + 1, P // 2) for n, P in zip(half, padded, strict=True)]
        out = torch.empty((B, y.shape[1], *(P // 2 for P in padded)), dtype=y.dtype,
                          memory_format=torch.channels_last_3d)
        _, shift = folded(self.layer21.conv.weight, self.layer21.bn, 0)
        fill = torch.relu(shift).view(1, -1, 1, 1, 1)                      # the unit's output on zeros
        out[:, :, keep[0]:] = fill
        out[:, :, :keep[0], keep[1]:] = fill
        out[:, :, :keep[0], :keep[1], keep[2]:] = fill
        out[:, :, :keep[0], :keep[1], :keep[2]] = y[:, :, :keep[0], :keep[1], :keep[2]]
        return out

    def phases(self, feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int,
               size: tuple[int, int, int]) -> torch.Tensor:
        """C0 of :meth:`from_features` as layer 37 computes it, by output phase, not interleaved.

        Inference only (eval mode, no autograd, a CPU): a reader of C0 that can take its eight
        phases (:func:`stereo_edu.ref.network.two_stream.phase_filter`) saves the interleaving's
        pass over the full-resolution cost.

        Parameters
        ----------
        feat_left, feat_right : (B, F, H2, W2) float tensor
        max_disp : int
            D2, as :meth:`from_features` takes it.
        size : (int, int, int)
            The full-resolution ``(D, H, W)``.

        Returns
        -------
        phases : (B, e_D, e_H, e_W, 8) tensor
            A view: ``C0[b, d, y, x] = phases[b, (d + 1) // 2, (y + 1) // 2, (x + 1) // 2,
            ((d % 2) 2 + y % 2) 2 + x % 2]``
            (:func:`stereo_edu.ref.network.two_stream.from_phases`), ``e >= n // 2 + 1``.
        """
        check_feature_maps(feat_left, feat_right)
        if not self.inferring(feat_left):
            raise ValueError("CostNet.phases runs in eval mode, without autograd, on a CPU only")
        max_disp, half = self._check_features(feat_left, max_disp)
        y = self._infer((feat_left, feat_right, max_disp), half, check_size(size, half), interleaved=False)
        return y.permute(0, 2, 3, 4, 1)                                 # (B, e_D, e_H, e_W, 8)

    def _infer(self, volume, half: tuple[int, int, int], size: tuple[int, int, int],
               interleaved: bool = True) -> torch.Tensor:
        """:meth:`forward` without autograd on a CPU: the same numbers to rounding, with less work.

        The padded network is run only where the kept output depends on it.  Per axis, with n the
        volume's size, P its padded size and N the full one: layer 37 reads its input on
        ``[0, e)``, ``e = min(N // 2 + 1, P)``, so layers 19-20 run on the volume itself, zero
        beyond it as the padding is, over ``[0, e]`` and no further (layer 19's output at index -1,
        which layer 20 must read as zero, is set to zero).  Layer 21 runs on the volume too; the
        padding's share of its output, which reads zeros only, is its ReLU'd bias.  The transposed
        layers 33-37 run as ordinary convolutions by output phase (:func:`phase_weight`),
        interleaved (:func:`interleave`) where torch's transposed kernel would be the slow one, and
        every convolution in float32 takes oneDNN's kernel (:func:`conv3d`), which torch's
        heuristic passes over for the small volumes of layers 24-35.  ``volume`` is the volume
        ``(B, 2F, D2, H2, W2)``, channels last, or the ``(feat_left, feat_right, D2)`` of one
        that :meth:`from_features` does not build; ``half`` is ``(D2, H2, W2)``.
        """
        padded = padded_size(tuple(half))
        need = [min(N // 2 + 1, P) for N, P in zip(size, padded, strict=True)]   # layer 37 reads [0, e)
        x20 = self._layers_19_20(volume, half, need, padded)                   # (B, F, e_D, e_H, e_W)
        x21 = self._layer_21(volume, half, padded)                             # (B, 2F, D2'/2, ...)
        B = x21.shape[0]
        x23 = _unit(self.layer23, _unit(self.layer22, x21))
        x24 = _unit(self.layer24, x21, 2)
        x26 = _unit(self.layer26, _unit(self.layer25, x24))
        x27 = _unit(self.layer27, x24, 2)
        x29 = _unit(self.layer29, _unit(self.layer28, x27))
        x = _unit(self.layer32, _unit(self.layer31, _unit(self.layer30, x27, 2)))
        x = _up_unit(self.layer33, x, x29)
        x = _up_unit(self.layer34, x, x26)
        x = _up_unit(self.layer35, x, x23)
        x = _up_unit(self.layer36, x, x20, need)                       # (B, F, e_D, e_H, e_W)
        layer = self.layer37
        bias = None if layer.bias is None else layer.bias.to(x.dtype).repeat(8)
        y = conv3d(x, phase_weight(layer.weight.to(x.dtype)), bias, 1, 1)   # (B, 8, e_D + 1, ...)
        if not interleaved:
            return y
        cost = y.new_empty((B, 1, *size))                               # (B, 1, D, H, W), contiguous
        return interleave(y, cost)[:, 0]                                # (B, D, H, W)


class PhaseConvTranspose3d(nn.ConvTranspose3d):
    """``ConvTranspose3d(in_ch, out_ch, 3, stride=2, padding=1, output_padding=1)``, computed by output phase.

    A transposed convolution of stride 2 writes each output voxel from at most two input voxels
    per axis: along one axis, ``out[2i] = w[1] x[i]`` and ``out[2i + 1] = w[2] x[i] + w[0] x[i + 1]``.
    So the eight phases ``(d, h, w) mod 2`` of the output are one ordinary 2x2x2 convolution of
    ``x`` (padded by one at the far end) with ``8 out_ch`` output channels, interleaved afterwards:
    the same numbers to rounding, the weights and their names the layer's own.  It is layer 37
    (one output channel), where oneDNN's transposed kernel is slow: forward and backward take
    about two thirds of its time on a CPU (for layers 33-36, with 2F or F outputs, the
    transposed kernel is the faster, and they keep it).

    Examples
    --------
    >>> up = PhaseConvTranspose3d(4, 1)
    >>> x = torch.rand(1, 4, 2, 3, 5)
    >>> plain = nn.ConvTranspose3d.forward(up, x)
    >>> up(x).shape, bool(torch.allclose(up(x), plain, atol=1e-6))
    (torch.Size([1, 1, 4, 6, 10]), True)
    """

    def __init__(self, in_ch: int, out_ch: int, bias: bool = True):
        super().__init__(in_ch, out_ch, 3, stride=2, padding=1, output_padding=1, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, D, H, W) -> (B, O, 2D, 2H, 2W)
        taps = x.new_zeros(2, 2, 3)                 # [phase, input offset, kernel tap], as above
        taps[0, 0, 1] = taps[1, 0, 2] = taps[1, 1, 0] = 1.0
        out = self.out_channels
        w = torch.einsum("adk,beh,cfl,iokhl->abcoidef", taps, taps, taps, self.weight.to(x.dtype))
        bias = None if self.bias is None else self.bias.to(x.dtype).repeat(8)
        padded = F.pad(x, (0, 1, 0, 1, 0, 1))                                  # x at i + 1 on every axis
        y = F.conv3d(padded, w.reshape(8 * out, -1, 2, 2, 2), bias)              # (B, 8 out, D, H, W)
        B, _, D, H, W = y.shape
        y = y.view(B, 2, 2, 2, out, D, H, W).permute(0, 4, 5, 1, 6, 2, 7, 3)      # (B, out, D, 2, H, 2, W, 2)
        return y.reshape(B, out, 2 * D, 2 * H, 2 * W)


def conv3d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride=1,
           padding=0) -> torch.Tensor:
    """``F.conv3d(x, weight, bias, stride, padding)``, by oneDNN's kernel wherever it has one.

    For a float32 volume on a CPU, torch's convolution picks oneDNN only above a size (batch x
    channels x depth x height > 20480), and below it takes a direct kernel that is 10-20 times
    slower on the half- to 1/8-scale volumes of :class:`CostNet`; this calls oneDNN for every
    size, without autograd.  Other dtypes and devices go through ``F.conv3d``.  The output keeps
    the input's memory layout (channels last in, channels last out).

    Parameters
    ----------
    x : (B, C, D, H, W) float tensor
    weight : (O, C, kD, kH, kW) tensor
        Dtype of ``x``.
    bias : (O,) tensor or None
    stride : int or (int, int, int)
        Default 1.
    padding : int or (int, int, int)
        Zero padding along (D, H, W); default 0.

    Returns
    -------
    out : (B, O, D', H', W') tensor
    """
    stride = [stride] * 3 if isinstance(stride, int) else list(stride)
    padding = [padding] * 3 if isinstance(padding, int) else list(padding)
    if x.dtype == torch.float32 and x.device.type == "cpu" and torch.backends.mkldnn.is_available() \
            and torch.backends.mkldnn.enabled:
        return torch.ops.aten.mkldnn_convolution(x, weight, bias, padding, stride, [1, 1, 1], 1)
    return F.conv3d(x, weight, bias, stride, padding)


def phase_weight(weight: torch.Tensor) -> torch.Tensor:
    """The 2x2x2 convolution ``(8 out, in, 2, 2, 2)`` whose output channels are the eight phases of
    ``ConvTranspose3d(in, out, 3, stride=2, padding=1, output_padding=1)`` with ``weight``
    ``(in, out, 3, 3, 3)``, when it runs with padding 1.

    Along one axis the transposed convolution writes ``out[2i] = w[1] x[i]`` and
    ``out[2i + 1] = w[2] x[i] + w[0] x[i + 1]``; a 2-tap convolution with padding 1 reads
    ``x[j - 1], x[j]`` at its output ``j``: the even phase is its output ``i`` with taps
    ``(0, w[1])``, the odd phase its output ``i + 1`` with taps ``(w[2], w[0])``.  Channel
    ``((a * 2 + b) * 2 + c) * out + o`` is phase ``(a, b, c)`` (depth, height, width) of output
    channel ``o``; :func:`interleave` puts the phases in place.
    """
    taps = weight.new_zeros(2, 2, 3)                     # [phase, conv tap, transposed tap]
    taps[0, 1, 1] = taps[1, 0, 2] = taps[1, 1, 0] = 1.0
    w = torch.einsum("adk,beh,cfl,iokhl->abcoidef", taps, taps, taps, weight)
    return w.reshape(8 * weight.shape[1], weight.shape[0], 2, 2, 2)


def interleave(y: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """Write the phases ``y`` of :func:`phase_weight`'s convolution in place, into ``out``.

    ``out[b, k, z, v, u] = y[b, phase * K + k, z // 2 + z % 2, v // 2 + v % 2, u // 2 + u % 2]``
    with ``phase = (z % 2, v % 2, u % 2)`` read as a binary number and ``K = out.shape[1]``:
    ``out`` ``(B, K, N_D, N_H, N_W)`` of any strides, each N at most twice ``y``'s size less one.
    Each axis is read as pairs ``(i, phase)`` and, where N is odd, its last (even) index alone:
    at most eight strided copies, one pass over ``out`` in all.

    Returns
    -------
    out : tensor
    """
    B, K = out.shape[:2]
    ys, os_ = y.stride(), out.stride()
    pieces = []                             # per axis: (sizes, strides in y, strides in out, offsets)
    for axis in range(3):
        N, sy, so = out.shape[2 + axis], ys[2 + axis], os_[2 + axis]
        odd = sy + (4, 2, 1)[axis] * K * ys[1]       # the odd phase: the next index, 4, 2 or 1 K channels on
        e = N // 2
        axis_pieces = [((e, 2), (sy, odd), (2 * so, so), (0, 0))] if e else []
        if N % 2:
            axis_pieces.append(((1, 1), (sy, odd), (so, so), (e * sy, 2 * e * so)))
        pieces.append(axis_pieces)
    for parts in itertools.product(*pieces):
        sizes = [B, K, *(n for p in parts for n in p[0])]
        src = y.as_strided(sizes, [ys[0], ys[1], *(s for p in parts for s in p[1])],
                           y.storage_offset() + sum(p[3][0] for p in parts))
        dst = out.as_strided(sizes, [os_[0], os_[1], *(s for p in parts for s in p[2])],
                             out.storage_offset() + sum(p[3][1] for p in parts))
        dst.copy_(src)
    return out


def _unit(unit: ConvBN, x: torch.Tensor, stride: int = 1, padding=(1, 1, 1)) -> torch.Tensor:
    """A 3-D :class:`ConvBN` in eval mode, batch norm folded, by :func:`conv3d`, with ``padding``."""
    weight, bias = folded(unit.conv.weight, unit.bn, 0)
    x = conv3d(x, weight.to(x.dtype), bias.to(x.dtype), stride, list(padding))
    return torch.relu_(x) if unit.relu else x


def _volume_unit(unit: ConvBN, volume, stride: int, padding) -> torch.Tensor:
    """:func:`_unit` on the volume: a tensor, or the ``(feat_left, feat_right, D2)`` of
    :func:`volume_conv`."""
    if isinstance(volume, torch.Tensor):
        return _unit(unit, volume, stride, padding)
    feat_left, feat_right, max_disp = volume
    weight, bias = folded(unit.conv.weight, unit.bn, 0)
    dtype = feat_left.dtype
    return volume_conv(feat_left, feat_right, max_disp, weight.to(dtype), bias.to(dtype), stride, padding,
                       relu=unit.relu)


def _up_unit(unit: DeconvBN, x: torch.Tensor, skip: torch.Tensor, size=None) -> torch.Tensor:
    """``unit(x) + skip`` in eval mode, over ``[0, size)`` (None: all of ``2 x``), channels last.

    Where torch's transposed convolution takes oneDNN's kernel (batch x channels x depth x height
    above 20480, the rule of :func:`conv3d`), it runs on the part of ``x`` that the kept output
    reads; below it, as a convolution by output phase, interleaved (:func:`phase_weight`).
    """
    weight, bias = folded(unit.conv.weight, unit.bn, 1)                # (in, out, 3, 3, 3), (out,)
    weight, bias = weight.to(x.dtype), bias.to(x.dtype)
    B, C, *n = x.shape
    size = [2 * k for k in n] if size is None else list(size)
    if B * C * n[0] * n[1] > _ONEDNN_MIN:
        reads = [min(N // 2 + 1, k) for N, k in zip(size, n, strict=True)]   # out[o] reads x[<= o/2 + 1/2]
        c = unit.conv
        y = F.conv_transpose3d(x[:, :, :reads[0], :reads[1], :reads[2]], weight, bias, c.stride, c.padding,
                               c.output_padding)
        y = torch.relu_(y) if unit.relu else y
        return torch.add(y[:, :, :size[0], :size[1], :size[2]], skip)
    y = conv3d(x, phase_weight(weight), bias.repeat(8), 1, 1)
    if unit.relu:
        y = torch.relu_(y)
    out = torch.empty((B, weight.shape[1], *size), dtype=y.dtype, memory_format=torch.channels_last_3d)
    return interleave(y, out).add_(skip)


def volume_conv(feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int, weight: torch.Tensor,
                bias: torch.Tensor | None, stride: int = 1, padding=(1, 1, 1), *,
                relu: bool = False) -> torch.Tensor:
    """``conv3d(feature_volume(feat_left, feat_right, max_disp), weight, bias, stride, padding)``, without
    building the volume, and without autograd.

    Parameters
    ----------
    feat_left, feat_right : (B, C, H, W) float tensor
        The feature maps of :func:`stereo_edu.nn.network.volume.feature_volume` (``wrap=False``).
    max_disp : int
        D, the volume's slices, ``1 <= D <= W``.
    weight : (O, 2C, 3, 3, 3) tensor
        The 3x3x3 kernel; dtype of the features.
    bias : (O,) tensor or None
    stride : int
        Along every axis: 1 or 2.
    padding : (int, int, int)
        Zero padding along (D, H, W), at least 1 each.
    relu : bool
        Apply a ReLU to the output.

    Returns
    -------
    out : (B, O, D', H', W') tensor
        Channels last, the convolution's output size.

    Notes
    -----
    The volume's slice d is ``[feat_left(x); feat_right(x - d)]`` for ``d <= x < W``, zero elsewhere.
    Where a tap reads slices ``d_in = s o_d - p_D + k_d`` and columns ``x_in = s o_x - p_W + k_x``, the
    left half's taps that see no zero are those with ``k_x - k_d >= s (o_d - o_x) + p_W - p_D``, and
    the right half reads ``feat_right`` at ``x_in - d_in = s (o_x - o_d) - p_W + p_D + k_x - k_d``: a
    function of ``o_x - o_d`` alone.  So on an output plane whose three slices are all in the volume,
    the output is a 2-D convolution of ``feat_left`` (its 3x3x3 kernel summed over ``k_d``: a 3x3 one)
    at ``o_x`` plus one of ``feat_right`` (a 3x5 kernel, ``k_x - k_d`` its column) at ``o_x - o_d``,
    one add per output voxel instead of ``27 * 2C * O`` multiply-adds.  The few columns where a
    tap meets the volume's zeros (``x_in < d_in`` in the left half, ``x_in >= W`` in the right
    half) take the same 2-D convolutions with those taps dropped from the kernel, and the planes
    whose taps leave the volume along D the 3-D convolution of the slices they read
    (:func:`stereo_edu.nn.network.volume.volume_slices`): the same numbers to rounding.
    """
    B, C, H, W = feat_left.shape
    s, (pD, pH, pW) = stride, padding
    nD, nH, nW = ((N + 2 * p - 3) // s + 1 for N, p in zip((max_disp, H, W), padding, strict=True))
    out = torch.empty((B, weight.shape[0], nD, nH, nW), dtype=feat_left.dtype, device=feat_left.device,
                      memory_format=torch.channels_last_3d)
    lo = min(max(-(-pD // s), 0), nD)                              # planes [lo, hi): all three slices in
    hi = min(max((max_disp - 3 + pD) // s + 1, lo), nD)
    z0 = min(max(-(-(pD - 2) // s), 0), nD)                        # planes [z0, z1): any slice in
    z1 = min(max((max_disp - 1 + pD) // s + 1, z0), nD)
    if hi == lo:
        lo = hi = z1
    bias = weight.new_zeros(weight.shape[0]) if bias is None else bias
    fill = (torch.relu(bias) if relu else bias).view(1, -1, 1, 1)
    for a, b in ((0, z0), (z1, nD)):
        out[:, :, a:b] = fill.unsqueeze(2)                         # reads zero padding only
    for a, b in ((z0, lo), (hi, z1)):
        if b > a:                                                  # planes that meet the padding along D
            slab = volume_slices(feat_left, feat_right, max_disp, s * a - pD, s * (b - 1) - pD + 3)
            y = conv3d(slab, weight, bias, s, [0, pH, pW])
            out[:, :, a:b] = torch.relu_(y) if relu else y
    if hi > lo:
        _interior_planes(out, feat_left, feat_right, weight, bias, s, (pD, pH, pW), lo, hi, relu)
    return out


def _interior_planes(out, feat_left, feat_right, weight, bias, s: int, padding, lo: int, hi: int,
                     relu: bool) -> None:
    """Planes ``[lo, hi)`` of :func:`volume_conv`'s ``out``, whose three slices are in the volume."""
    B, C, H, W = feat_left.shape
    pD, pH, pW = padding
    nW = out.shape[-1]
    q = pW - pD
    k = torch.arange(3)
    j = k.view(1, 3) - k.view(3, 1)                                # j[k_d, k_x] = k_x - k_d
    wl, wr = weight[:, :C], weight[:, C:]                          # (O, C, 3, 3, 3) each
    left = feat_left.contiguous(memory_format=torch.channels_last)
    lefts = {}                                                     # taps k_x - k_d >= delta: (B, O, H', W')
    for delta in range(-2, 3):
        kernel = torch.einsum("ocdyx,dx->ocyx", wl, (j >= delta).to(wl.dtype))
        lefts[delta] = F.conv2d(left, kernel, bias, s, (pH, pW))
    v0 = -(hi - 1)                                                 # o_x - o_d from v0 to nW - 1 - lo
    nV = nW - lo + hi - 1
    P = s * (hi - 1) + q + 2                                       # map column t reads s t - P + j'
    right = F.pad(feat_right, (P, max(0, s * (nV - 1) - P + 5 - W)))
    right = right.contiguous(memory_format=torch.channels_last)
    rights = {}                                                    # taps k_x <= m: (B, O, H', nV)
    onehot = (j.unsqueeze(-1) + 2 == torch.arange(5)).to(wr.dtype)  # (k_d, k_x, 5)
    for m in (2, 1, 0):
        kernel = torch.einsum("ocdyx,dxj->ocyj", wr, onehot * (k <= m).to(wr.dtype).view(1, 3, 1))
        rights[m] = F.conv2d(right, kernel, None, s, (pH, 0))[..., :nV]
    fill = bias.view(1, -1, 1, 1)
    b0 = min(max((W + pW - 3) // s + 1, 0), nW)                    # columns [b0, b1): some right taps
    b1 = min(max(-(-(W + pW) // s), b0), nW)                       # beyond W; [b1, nW): all of them
    for o in range(lo, hi):
        a0 = min(max((s * o + q - 3) // s + 1, 0), nW)             # columns [0, a0): no left tap
        a1 = min(max(-(-(s * o + q + 2) // s), a0), nW)            # [a0, a1): some; [a1, nW): all
        cuts = sorted({0, nW, *range(a0, a1 + 1), *range(b0, b1 + 1)})
        plane = out[:, :, o]                                       # (B, O, H', W')
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
            delta, m = s * (o - c0) + q, W + pW - s * c0 - 1
            seg = plane[..., c0:c1]
            if delta >= 3:                                         # no tap in the volume
                seg.copy_(fill.expand_as(seg))
            elif m < 0:                                            # no right tap in the volume
                seg.copy_(lefts[max(delta, -2)][..., c0:c1])
            else:
                torch.add(lefts[max(delta, -2)][..., c0:c1],
                          rights[min(m, 2)][..., c0 - o - v0:c1 - o - v0], out=seg)
        if relu:
            plane.relu_()
