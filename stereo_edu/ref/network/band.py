"""The band of SGM's costs around the pipeline's answer, and a small network that reads it: NumPy references.

``best-learned`` runs ``best-classical`` whole (AD-Census, SGM, the subpixel fit, the left-right
check, speckle removal and filling) and then a learned second look at its answer.  At every pixel it
takes SGM's aggregated costs at the ``2 R + 1`` disparities nearest the answer (:func:`gather_band`),
the answer's local shape (its subpixel part and its deviation from the means of a 5x5 and an 11x11
window), the image's gradient and whether the pixel was filled (:func:`features`), and a 2-D
network aggregates them over the image into a correction of at most :data:`RANGE` pixels
(:func:`band_net`, the twin of :class:`stereo_edu.nn.network.band.BandNet`).  The network sees no
image intensity, only gradients: trained with the intensity it learned the pool's lighting and
lost on a held-back scene.

The features are computed here, in NumPy, for the training (``bench/learn_band.py``) and for the
pipeline alike, so the two can never differ.
"""

from __future__ import annotations

import numpy as np

from ...checks import as_image
from .layers import conv2d, get_param, relu
from .penalties import mean_pool2, upsample

__all__ = ["RADIUS", "RANGE", "CHANNELS", "gather_band", "box_mean", "features", "band_net"]

#: The band's half-width: the costs at ``rint(d) - RADIUS .. rint(d) + RADIUS``.
RADIUS = 3
#: The largest correction the network makes, in pixels: ``RANGE * tanh(.)``.
RANGE = 1.5
#: The feature planes: the band's ``2 RADIUS + 1``, then five of the map and the image.
CHANNELS = 2 * RADIUS + 1 + 5


def gather_band(volume: np.ndarray, disp: np.ndarray, radius: int = RADIUS, *, axis: int = 0) -> np.ndarray:
    """The costs of ``volume`` at the ``2 radius + 1`` whole disparities nearest ``disp``.

    Disparities outside ``0 .. D - 1`` read the nearest end of the volume.

    Parameters
    ----------
    volume : (D, H, W) float ndarray
        An aggregated cost volume; lower is better.  With ``axis=2``, (H, W, D): the layout of the
        compiled pass (:func:`stereo_edu.ref.classical.fused.ad_census_sgm_select`), whose costs of
        one pixel lie side by side.
    disp : (H, W) float ndarray
        A dense disparity map (no NaN), in pixels.
    radius : int
        The band's half-width.
    axis : {0, 2}
        The disparity axis of ``volume``.

    Returns
    -------
    (2 radius + 1, H, W) ndarray of ``volume``'s dtype
        ``band[k, y, x] = volume[clip(rint(disp[y, x]) + k - radius), y, x]``.

    Examples
    --------
    >>> volume = np.arange(5.0)[:, None, None] * np.ones((5, 1, 2))
    >>> gather_band(volume, np.array([[0.2, 3.6]]), radius=1)[:, 0].tolist()
    [[0.0, 3.0], [0.0, 4.0], [1.0, 4.0]]
    """
    volume, disp = np.asarray(volume), np.asarray(disp)
    if axis not in (0, 2):
        raise ValueError(f"axis must be 0 (a (D, H, W) volume) or 2 ((H, W, D)), got {axis!r}")
    if volume.ndim == 3:
        volume = np.moveaxis(volume, axis, 2)                    # (H, W, D): a view
    if volume.ndim != 3 or disp.shape != volume.shape[:2]:
        raise ValueError(f"volume must be {'(D, H, W)' if axis == 0 else '(H, W, D)'} and disp (H, W) of the "
                         f"same H, W, got {np.shape(volume)} and {disp.shape}")
    if not np.isfinite(disp).all():
        raise ValueError("disp must be dense (no NaN or inf): the band is read around every pixel's answer")
    D = volume.shape[2]
    nearest = np.rint(disp).astype(np.int64)[..., None] + np.arange(-radius, radius + 1)
    band = np.take_along_axis(volume, np.clip(nearest, 0, D - 1), axis=2)     # (H, W, 2 radius + 1)
    return np.ascontiguousarray(band.transpose(2, 0, 1))


def box_mean(x: np.ndarray, size: int) -> np.ndarray:
    """Means over ``size x size`` windows of a (H, W) map, each over the part of the window inside the map.

    Examples
    --------
    >>> box_mean(np.array([[1.0, 2.0, 3.0]]), 3).tolist()
    [[1.5, 2.0, 2.5]]
    """
    from scipy import ndimage

    x = np.asarray(x, np.float64)
    inside = ndimage.uniform_filter(np.ones_like(x), size, mode="constant")
    return ndimage.uniform_filter(x, size, mode="constant") / inside


def features(disp: np.ndarray, holes: np.ndarray, band: np.ndarray, left: np.ndarray) -> np.ndarray:
    """The network's input at every pixel, (:data:`CHANNELS`, H, W) float32.

    Parameters
    ----------
    disp : (H, W) float ndarray
        The pipeline's dense answer.
    holes : (H, W) bool ndarray
        Where filling gave it (the left-right check's holes and the speckles).
    band : (2 RADIUS + 1, H, W) float ndarray
        :func:`gather_band` of SGM's aggregated volume around ``disp``.
    left : (H, W, 3) or (H, W) ndarray
        The reference image, uint8 or float in [0, 1]; only its gradient is read.

    Returns
    -------
    (CHANNELS, H, W) float32 ndarray
        The band less its smallest cost, times 4 and clipped to [0, 2]; the subpixel part
        ``disp - rint(disp)``; ``disp`` less its 5x5 mean, over 4 and clipped to [-2, 2]; less its 11x11
        mean, over 8, clipped likewise; the grey image's absolute forward differences summed, times 4,
        clipped to [0, 2]; and ``holes`` as 0 or 1.
    """
    disp = np.asarray(disp, np.float64)
    H, W = disp.shape
    band = np.asarray(band)
    if band.shape != (2 * RADIUS + 1, H, W) or np.shape(holes) != (H, W):
        raise ValueError(f"band must be ({2 * RADIUS + 1}, {H}, {W}) and holes ({H}, {W}) for a {W}x{H} "
                         f"disp, got {band.shape} and {np.shape(holes)}")
    grey = as_image(left, "left")
    grey = grey.mean(axis=2) if grey.ndim == 3 else grey
    if grey.shape != (H, W):
        raise ValueError(f"left must be {W}x{H} as disp is, got {grey.shape[1]}x{grey.shape[0]}")
    out = np.empty((CHANNELS, H, W), np.float32)
    n = 2 * RADIUS + 1
    np.clip((band - band.min(axis=0)) * 4, 0, 2, out=out[:n], casting="unsafe")
    out[n] = disp - np.rint(disp)
    out[n + 1] = np.clip(disp - box_mean(disp, 5), -8, 8) / 4
    out[n + 2] = np.clip(disp - box_mean(disp, 11), -16, 16) / 8
    gradient = np.abs(np.diff(grey, axis=1, append=grey[:, -1:]))
    gradient += np.abs(np.diff(grey, axis=0, append=grey[-1:]))
    out[n + 3] = np.clip(gradient, 0, 0.5) * 4
    out[n + 4] = holes
    return out


def band_net(params: dict[str, np.ndarray], x: np.ndarray) -> np.ndarray:
    """The correction of :class:`stereo_edu.nn.network.band.BandNet` at each pixel, (H, W), within ``RANGE``.

    Two 3x3 convolutions at full resolution; a 2x2 mean and three 3x3 convolutions at half of it,
    upsampled bilinearly and added; one more 3x3 convolution, a 1x1 head and ``RANGE tanh``.  ReLU
    after every convolution but the head.

    Parameters
    ----------
    params : dict of str -> ndarray
        ``BandNet.state_dict()`` as NumPy arrays.
    x : (CHANNELS, H, W) float ndarray
        :func:`features`.

    Returns
    -------
    (H, W) ndarray, float64 for float64 parameters

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> names = ["fine.0", "fine.1", "coarse.0", "coarse.1", "coarse.2", "last"]
    >>> params = {f"{n}.weight": rng.normal(0, 0.1, (4, CHANNELS if n == "fine.0" else 4, 3, 3))
    ...           for n in names}
    >>> params.update({f"{n}.bias": np.zeros(4) for n in names})
    >>> params.update({"head.weight": np.zeros((1, 4, 1, 1)), "head.bias": np.zeros(1)})
    >>> float(np.abs(band_net(params, rng.random((CHANNELS, 5, 7)))).max())     # a zero head corrects nothing
    0.0
    """
    x = np.asarray(x)
    if x.ndim != 3 or x.shape[0] != CHANNELS:
        raise ValueError(f"x must be the ({CHANNELS}, H, W) features of features(), got shape {x.shape}")
    dtype = get_param(params, "head.weight").dtype
    H, W = x.shape[1:]

    def conv(name, y):
        weight, bias = get_param(params, f"{name}.weight"), get_param(params, f"{name}.bias")
        return relu(conv2d(y, weight, bias, padding=1))

    full = conv("fine.1", conv("fine.0", x.astype(dtype)))
    half = mean_pool2(full)
    for i in range(3):
        half = conv(f"coarse.{i}", half)
    y = conv("last", full + upsample(half, (H, W)))
    return RANGE * np.tanh(conv2d(y, get_param(params, "head.weight"), get_param(params, "head.bias"))[0])
