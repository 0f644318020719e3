"""NumPy twin of :class:`stereo_edu.nn.network.penalties.PenaltyNet`: SGM's penalty factors from the image.

:func:`penalties` runs the same layers on one (H, W, 3) image from the network's parameters (its
``state_dict`` as NumPy arrays): a 2x2 mean (the last row and column averaged over what the image
has, as torch's ``avg_pool2d(..., ceil_mode=True)``), four 3x3 convolutions with ReLU (the second
of stride 2), a 1x1 convolution, ``exp(2 tanh(.))`` and a bilinear upsampling to (H, W)
(:func:`upsample`, ``align_corners=False``, as torch's ``interpolate``).
"""

from __future__ import annotations

import numpy as np

from ...checks import as_image
from .layers import conv2d, get_param, relu

__all__ = ["penalties", "upsample", "mean_pool2"]

#: As :data:`stereo_edu.nn.network.penalties.SCALE_RANGE`.
SCALE_RANGE = 2.0


def mean_pool2(x: np.ndarray) -> np.ndarray:
    """(C, H, W) -> (C, ceil(H / 2), ceil(W / 2)): means of 2x2 blocks, the last ones over what is inside."""
    C, H, W = x.shape
    h, w = -(-H // 2), -(-W // 2)
    padded = np.zeros((C, 2 * h, 2 * w), x.dtype)
    padded[:, :H, :W] = x
    count = np.zeros((2 * h, 2 * w), x.dtype)
    count[:H, :W] = 1
    blocks = padded.reshape(C, h, 2, w, 2).sum(axis=(2, 4))
    return blocks / count.reshape(h, 2, w, 2).sum(axis=(1, 3))


def _axis(n_out: int, n_in: int):
    """Indices and weights of a bilinear resize along one axis, ``align_corners=False``."""
    src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    src = np.maximum(src, 0)
    i0 = np.minimum(np.floor(src).astype(int), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, src - i0


def upsample(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(C, h, w) -> (C, H, W), bilinear, as ``torch.nn.functional.interpolate(..., align_corners=False)``."""
    y0, y1, wy = _axis(size[0], x.shape[1])
    x0, x1, wx = _axis(size[1], x.shape[2])
    rows = x[:, y0] * (1 - wy)[:, None] + x[:, y1] * wy[:, None]
    return rows[:, :, x0] * (1 - wx) + rows[:, :, x1] * wx


def penalties(params: dict[str, np.ndarray], image: np.ndarray) -> np.ndarray:
    """The factors of P1 and P2 at each pixel of ``image``, (2, H, W), each in [e^-2, e^2].

    Parameters
    ----------
    params : dict of str -> ndarray
        ``PenaltyNet.state_dict()`` as NumPy arrays (``convs.0.weight``, ..., ``head.bias``).
    image : (H, W, 3) ndarray
        The left view, uint8 or float in [0, 1].

    Returns
    -------
    (2, H, W) ndarray, float64 for float64 parameters
        The factor of P1, then that of P2.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> params = {f"convs.{i}.weight": rng.normal(0, 0.1, (4, 3 if i == 0 else 4, 3, 3)) for i in range(4)}
    >>> params.update({f"convs.{i}.bias": np.zeros(4) for i in range(4)})
    >>> params.update({"head.weight": np.zeros((2, 4, 1, 1)), "head.bias": np.zeros(2)})
    >>> float(penalties(params, rng.random((5, 7, 3))).max())     # a zero head: factors of 1
    1.0
    """
    shape = np.shape(image)
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"image must be an RGB image (H, W, 3), got shape {shape}")
    image = as_image(image, "image")
    dtype = get_param(params, "head.weight").dtype
    H, W = image.shape[:2]
    x = mean_pool2(image.transpose(2, 0, 1).astype(dtype))
    for i in range(4):
        x = relu(conv2d(x, get_param(params, f"convs.{i}.weight"), get_param(params, f"convs.{i}.bias"),
                        stride=2 if i == 1 else 1, padding=1))
    x = conv2d(x, get_param(params, "head.weight"), get_param(params, "head.bias"))
    return np.exp(upsample(SCALE_RANGE * np.tanh(x), (H, W)))
