"""A guidance network for SGM: per-pixel penalties P1 and P2 learned from the reference image.

The paper's guidance stream (Yu et al., Algorithm 1) turns the image into per-pixel aggregation
weights for a learned filter.  Here the same idea steers the best classical aggregation: a small
2-D network reads the left image and says, at every pixel, how much to scale SGM's two penalties,

    P1(p) = p1 exp(2 tanh(a(p))),    P2(p) = p2 exp(2 tanh(b(p))),

each factor within [e^-2, e^2], and 1 where the network's last layer is zero (as it starts): the
untrained network *is* the hand-tuned pipeline.  SGM then runs as before, adaptive P2 included
(:func:`stereo_edu.nn.classical.sgm.p2_maps`), and the training sends the loss through SGM
into the two maps (:mod:`stereo_edu.ref.classical.sgm_vjp`).

The network works at a quarter of the resolution: a 2x2 mean of the image, four 3x3 convolutions
(the second of stride 2), a 1x1 convolution to the two log-factors, and a bilinear upsampling.
:func:`stereo_edu.ref.network.penalties.penalties` is its NumPy twin.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ..checks import check_image
from .model import read_small_network, write_small_network

__all__ = ["PenaltyNet", "SCALE_RANGE", "KIND", "save", "load"]

#: The log-factors are ``SCALE_RANGE * tanh(.)``: each penalty moves by at most e^2 either way.
SCALE_RANGE = 2.0


class PenaltyNet(nn.Module):
    """The left image (B, 3, H, W) in [0, 1] -> the factors of P1 and P2, (B, 2, H, W).

    Parameters
    ----------
    width : int
        Channels of the hidden layers.
    """

    def __init__(self, width: int = 16):
        super().__init__()
        self.width = int(width)
        w = self.width
        self.convs = nn.ModuleList([nn.Conv2d(3, w, 3, padding=1), nn.Conv2d(w, w, 3, stride=2, padding=1),
                                    nn.Conv2d(w, w, 3, padding=1), nn.Conv2d(w, w, 3, padding=1)])
        self.head = nn.Conv2d(w, 2, 1)
        nn.init.zeros_(self.head.weight)                  # factors of 1: the hand-tuned pipeline
        nn.init.zeros_(self.head.bias)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        check_image(image, "image")
        H, W = image.shape[2:]
        x = F.avg_pool2d(image, 2, ceil_mode=True)
        for conv in self.convs:
            x = F.relu(conv(x))
        x = SCALE_RANGE * torch.tanh(self.head(x))
        x = F.interpolate(x, size=(H, W), mode="bilinear", align_corners=False)
        return torch.exp(x)


#: The ``kind`` a checkpoint of :func:`save` carries, so that :func:`load` refuses other files.
KIND = "sgm-penalties"


def save(path, net: PenaltyNet, *, recipe: dict, history=None) -> Path:
    """Write ``net`` with its training ``recipe`` (and the text of its ``history`` CSV) to ``path``.

    :func:`stereo_edu.nn.network.model.write_small_network` with this module's :data:`KIND`; refused
    (FileExistsError) if ``path`` exists.

    Parameters
    ----------
    path : str or Path
        The file to write.
    net : PenaltyNet
        The network.
    recipe : dict
        How it was trained (numbers and strings), kept in the file.
    history : str or Path, optional
        A CSV of the run whose text goes into the file.

    Returns
    -------
    Path
        ``path``.
    """
    return write_small_network(path, net, KIND, recipe=recipe, history=history)


def load(path) -> tuple[PenaltyNet, dict]:
    """The network of a :func:`save` file, in eval mode, and the file's other entries."""
    return read_small_network(path, KIND, PenaltyNet)
