"""A 2-D network that reads the band of SGM's costs around the pipeline's answer and corrects the answer.

The learned stage of ``best-learned`` (:func:`stereo_edu.pipeline.best_learned`): the features of
:func:`stereo_edu.ref.network.band.features` (SGM's aggregated costs at the seven disparities nearest
``best-classical``'s answer, the answer's local shape, the image's gradient, the filled pixels) in,
a correction of at most :data:`~stereo_edu.ref.network.band.RANGE` pixels out.  It aggregates the
band over the image as the paper's guidance stream aggregates the cost volume (Algorithm 1), but on
the pipeline's own output, after its check and filling.  The head starts at zero, so the untrained
network corrects nothing: ``best-learned`` is then ``best-classical``.
:func:`stereo_edu.ref.network.band.band_net` is its NumPy twin.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ...ref.network.band import CHANNELS, RANGE
from .model import read_small_network, write_small_network

__all__ = ["BandNet", "BAND_KIND", "save", "load"]


class BandNet(nn.Module):
    """Features (B, CHANNELS, H, W) -> the correction (B, H, W), in pixels.

    Parameters
    ----------
    width : int
        Channels of the hidden layers.
    """

    def __init__(self, width: int = 16):
        super().__init__()
        self.width = w = int(width)
        self.fine = nn.ModuleList([nn.Conv2d(CHANNELS, w, 3, padding=1), nn.Conv2d(w, w, 3, padding=1)])
        self.coarse = nn.ModuleList([nn.Conv2d(w, w, 3, padding=1) for _ in range(3)])
        self.last = nn.Conv2d(w, w, 3, padding=1)
        self.head = nn.Conv2d(w, 1, 1)
        nn.init.zeros_(self.head.weight)                  # no correction: best-classical itself
        nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != CHANNELS:
            raise ValueError(f"x must be (B, {CHANNELS}, H, W) features, got shape {tuple(x.shape)}")
        H, W = x.shape[2:]
        for conv in self.fine:
            x = F.relu(conv(x))
        y = F.avg_pool2d(x, 2, ceil_mode=True)
        for conv in self.coarse:
            y = F.relu(conv(y))
        x = F.relu(self.last(x + F.interpolate(y, size=(H, W), mode="bilinear", align_corners=False)))
        return RANGE * torch.tanh(self.head(x))[:, 0]


#: The ``kind`` a checkpoint of :func:`save` carries, so that :func:`load` refuses other files.
BAND_KIND = "band-net"


def save(path, net: BandNet, *, recipe: dict, history=None) -> Path:
    """Write ``net`` with its training ``recipe`` (and the text of its ``history`` CSV) to ``path``.

    :func:`stereo_edu.nn.network.model.write_small_network` with this module's :data:`BAND_KIND`;
    refused (FileExistsError) if ``path`` exists.

    Parameters
    ----------
    path : str or Path
        The file to write.
    net : BandNet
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
    return write_small_network(path, net, BAND_KIND, recipe=recipe, history=history)


def load(path) -> tuple[BandNet, dict]:
    """The network of a :func:`save` file, in eval mode, and the file's other entries."""
    return read_small_network(path, BAND_KIND, BandNet)
