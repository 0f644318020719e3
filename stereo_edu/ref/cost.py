"""Matching costs: from a rectified pair to a cost volume ``(D, H, W)``.

``cost[d, y, x]`` compares the left pixel ``(y, x)`` with the right pixel
``(y, x - d)``; lower is better.  Where ``x - d < 0`` the right pixel does not
exist: each cost documents the value it holds there (its upper bound, so that
winner-take-all never picks it while a valid hypothesis is left).

Every cost here is scaled to [0, 1] and holds :data:`INVALID` (1.0) there:
``ad`` (absolute difference), ``tad_grad`` (truncated colour and gradient
differences), ``census`` (Hamming distance of census bit strings) and ``zncc``
(zero-mean normalised cross-correlation).  The window costs work on the grey
image, the mean over the colour channels.
"""

from __future__ import annotations

import numbers

import cv2
import numpy as np

from ..checks import (
    as_image,
    check_bool,
    check_census_radius,
    check_max_disp,
    check_number,
    check_pair,
    check_radius,
)
from .impl import resolve
from .network.volume import feature_volume  # the deep pipeline's cost stage, the feature volume

__all__ = ["COSTS", "AD_INVALID", "INVALID", "ZNCC_EPS", "AD_CENSUS_LAMBDAS", "ad", "tad_grad",
           "census_transform", "census", "zncc", "ad_census", "ad_census_scale", "feature_volume",
           "to_grey", "window_offsets", "census_words", "hamming_table", "rho", "ad_volume", "census_volume",
           "ad_census_volume", "OUTSIDE", "check_outside", "outside_mean"]

#: Cost of AD where ``x - d < 0``: the largest AD of images in [0, 1].
AD_INVALID = 1.0

#: Cost of every cost of this module where ``x - d < 0``: the upper bound of its range [0, 1].
INVALID = 1.0

#: What a volume handed to aggregation holds where ``x - d < 0`` (``se.match(..., outside=)``):
#: ``"worst"``, :data:`INVALID`, as every cost gives it; ``"mean"``, the mean of the pixel's
#: hypotheses whose right pixel exists (:func:`outside_mean`).
OUTSIDE = ("worst", "mean")

#: A window whose grey variance (mean of squares minus squared mean) is at most this is flat
#: for :func:`zncc`: a standard deviation under 0.0032, about 0.8 grey levels of an 8-bit image.
ZNCC_EPS = 1e-5

#: The default ``(lambda_census, lambda_ad)`` of :func:`ad_census` (its Notes say why these).
AD_CENSUS_LAMBDAS = (0.3, 0.1)


def to_grey(image: np.ndarray, dtype=None) -> np.ndarray:
    """(H, W, C) float -> (H, W), the mean over the channels in ``dtype`` (the image's by default).

    The channels added in order, then divided by C: what ``image.mean(axis=2, dtype=dtype)``
    computes for C <= 3, to the bit, without its strided reduction.
    """
    dtype = np.dtype(dtype or image.dtype)
    total = image[:, :, 0].astype(dtype)
    for c in range(1, image.shape[2]):
        total += image[:, :, c]
    total /= dtype.type(image.shape[2])
    return total


def ad(left: np.ndarray, right: np.ndarray, max_disp: int, *, impl: str = "auto") -> np.ndarray:
    """Absolute-difference cost, averaged over the colour channels.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``.
    impl : {"auto", "compiled", "numpy"}
        The NumPy loop below, or the same arithmetic compiled (equal to the bit); ``"auto"``
        is compiled where Numba is installed.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        ``cost[d, y, x] = mean_c |left[y, x, c] - right[y, x - d, c]|``, in [0, 1];
        ``AD_INVALID`` (1.0) where ``x - d < 0``.

    Notes
    -----
    The simplest pixel-wise cost (Scharstein and Szeliski 2002, Sec. 3.1).  The
    loop runs over disparities and channels, each a whole-plane operation
    written in place on contiguous rows rather than ``np.mean`` over the
    interleaved channel axis (``bench/foundation.py`` times it against OpenCV).

    References
    ----------
    D. Scharstein and R. Szeliski, "A taxonomy and evaluation of dense
    two-frame stereo correspondence algorithms", IJCV 47, 2002.

    Examples
    --------
    >>> left = np.array([[0, 0, 255, 0]], np.uint8)
    >>> right = np.array([[0, 255, 0, 0]], np.uint8)   # the bright pixel moved by 1
    >>> ad(left, right, 3)[:, 0, 2]                    # best at d = 1
    array([1., 0., 0.], dtype=float32)
    >>> ad(left, right, 3)[2, 0, :2]                   # x - d < 0: invalid
    array([1., 1.], dtype=float32)
    """
    left, right = check_pair(left, right)
    return ad_volume(left, right, max_disp, impl)


def ad_volume(left: np.ndarray, right: np.ndarray, max_disp: int, impl: str = "auto") -> np.ndarray:
    """:func:`ad` of a checked pair ``(H, W, C)`` in [0, 1], computed and returned in the pair's dtype.

    :func:`ad` passes float32; :func:`stereo_edu.ref.network.model.forward` passes a float64 pair as it
    is, to stay the float64 twin of the torch model.

    Parameters
    ----------
    left, right : (H, W, C) float ndarray
        Checked pair (:func:`stereo_edu.checks.check_pair`) in [0, 1], of one shape and dtype.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``; checked here against W.
    impl : {"auto", "compiled", "numpy"}
        As :func:`ad`: the NumPy loop over disparities and channels, or the same arithmetic
        compiled; ``"auto"`` is compiled where Numba is installed.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``left``
        ``mean_c |left[y, x, c] - right[y, x - d, c]|``; :data:`AD_INVALID` where ``x - d < 0``.
    """
    H, W, C = left.shape
    max_disp = check_max_disp("max_disp", max_disp, W)
    dtype = left.dtype.type
    left_planes = np.ascontiguousarray(left.transpose(2, 0, 1))     # (C, H, W): rows stay contiguous
    right_planes = np.ascontiguousarray(right.transpose(2, 0, 1))
    cost = np.full((max_disp, H, W), AD_INVALID, dtype=dtype)
    if resolve(impl) == "compiled":                 # the same arithmetic, compiled (equal to the bit)
        from ._compiled.cost import ad_cost

        ad_cost(left_planes, right_planes, cost, dtype(1 / C))
        return cost
    scratch = np.empty((H, W), dtype=dtype)
    for d in range(max_disp):
        out, tmp = cost[d, :, d:], scratch[:, : W - d]              # (H, W - d)
        for c in range(C):
            target = out if c == 0 else tmp
            np.subtract(left_planes[c, :, d:], right_planes[c, :, : W - d], out=target)
            np.abs(target, out=target)
            if c:
                out += tmp
        out *= dtype(1 / C)
    return cost


def _x_gradient(grey: np.ndarray) -> np.ndarray:
    """(H, W) -> (H, W) horizontal derivative: ``(g[x+1] - g[x-1]) / 2``, one-sided at the ends."""
    if grey.shape[1] == 1:
        return np.zeros_like(grey)                  # np.gradient needs two columns
    return np.gradient(grey, axis=1).astype(np.float32, copy=False)


def tad_grad(left: np.ndarray, right: np.ndarray, max_disp: int, *, alpha: float = 0.89,
             tau_color: float = 7 / 255, tau_grad: float = 2 / 255) -> np.ndarray:
    """Truncated colour difference mixed with truncated gradient difference.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``.
    alpha : float
        Weight of the gradient term, in [0, 1].
    tau_color, tau_grad : float
        Truncation thresholds (> 0) of the colour and of the gradient difference,
        in units of the [0, 1] intensity scale.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        In [0, 1]; :data:`INVALID` (1.0) where ``x - d < 0``.

    Notes
    -----
    The stereo cost of Rhemann et al. (2011) and Hosni et al. (2013), for the
    left pixel ``p = (y, x)`` and its match ``q = (y, x - d)``::

        C(p, d) = [(1 - alpha) * min(M(p, q), tau_color) + alpha * min(G(p, q), tau_grad)] / b
        M(p, q) = mean_c |I_L(p, c) - I_R(q, c)|
        G(p, q) = |dI_L/dx(p) - dI_R/dx(q)|
        b = (1 - alpha) * tau_color + alpha * tau_grad

    ``d/dx`` is taken on the grey image (mean over the channels) with the
    central kernel ``[-1/2, 0, 1/2]``, one-sided (``g[1] - g[0]``,
    ``g[W-1] - g[W-2]``, as ``np.gradient``) at the first and last columns, 0
    for a one-column image.  The papers do not divide by the upper bound ``b``;
    it maps the cost onto [0, 1] and changes neither winner-take-all nor a
    filter that normalises by its weights.  Truncation bounds the cost of
    occluded pixels; the gradient term resists a brightness offset.

    References
    ----------
    C. Rhemann, A. Hosni, M. Bleyer, C. Rother and M. Gelautz, "Fast cost-volume
    filtering for visual correspondence and beyond", CVPR 2011.
    A. Hosni, C. Rhemann, M. Bleyer, C. Rother and M. Gelautz, "Fast cost-volume
    filtering for visual correspondence and beyond", IEEE TPAMI 35(2), 2013.

    Examples
    --------
    >>> left = np.array([[0, 0, 255, 0, 0]], np.uint8)
    >>> right = np.array([[0, 255, 0, 0, 0]], np.uint8)    # the bright pixel moved by 1
    >>> tad_grad(left, right, 3)[:, 0, 2]                  # best at d = 1
    array([1., 0., 1.], dtype=float32)
    >>> tad_grad(left, right, 3)[2, 0, :2]                 # x - d < 0: invalid
    array([1., 1.], dtype=float32)
    """
    left, right = check_pair(left, right)
    W = left.shape[1]
    max_disp = check_max_disp("max_disp", max_disp, W)
    alpha = check_number("alpha", alpha, 0.0, 1.0, lo_open=False)
    tau_color = np.float32(check_number("tau_color", tau_color, 0.0))
    tau_grad = np.float32(check_number("tau_grad", tau_grad, 0.0))
    w_color, w_grad = np.float32(1 - alpha), np.float32(alpha)
    # the bound by the same float32 operations as a saturated pixel, which then divides to exactly 1
    bound = w_color * tau_color + w_grad * tau_grad
    grad_left, grad_right = _x_gradient(to_grey(left)), _x_gradient(to_grey(right))    # (H, W)
    cost = ad(left, right, max_disp)            # (D, H, W): M(p, q), already INVALID where x - d < 0
    scratch = np.empty_like(grad_left)
    for d in range(max_disp):
        out, tmp = cost[d, :, d:], scratch[:, : W - d]                            # (H, W - d)
        np.minimum(out, tau_color, out=out)
        out *= w_color
        np.subtract(grad_left[:, d:], grad_right[:, : W - d], out=tmp)
        np.abs(tmp, out=tmp)
        np.minimum(tmp, tau_grad, out=tmp)
        tmp *= w_grad
        out += tmp
        out /= bound
    return cost


def window_radii(radius) -> tuple[int, int]:
    """``(ry, rx)`` of a census radius: ``(r, r)`` for an int ``r``, else the pair itself."""
    return (radius, radius) if isinstance(radius, numbers.Integral) else (int(radius[0]), int(radius[1]))


def window_offsets(radius) -> list[tuple[int, int]]:
    """The (dy, dx) of a (2r+1)^2 window (or, for ``radius = (ry, rx)``, a (2 ry + 1) x (2 rx + 1)
    one), row by row, without the centre: bit k is offset k."""
    ry, rx = window_radii(radius)
    return [(dy, dx) for dy in range(-ry, ry + 1) for dx in range(-rx, rx + 1) if (dy, dx) != (0, 0)]


def census_transform(image: np.ndarray, *, radius: int = 3, impl: str = "auto") -> np.ndarray:
    """Census bit string of every pixel, packed into 64-bit words.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
        uint8 or float in [0, 1]; the transform works on the grey image.
    radius : int or (int, int)
        Window radius r: a (2r+1) x (2r+1) window, ``n_bits = (2r+1)^2 - 1``; or ``(ry, rx)``, a
        window of ``2 ry + 1`` rows and ``2 rx + 1`` columns (Mei et al.'s 9 x 7: ``(3, 4)``).
    impl : {"auto", "compiled", "numpy"}
        A loop over the window's offsets, each a whole-image NumPy comparison, or the same
        comparisons compiled; ``"auto"`` is compiled where Numba is installed.

    Returns
    -------
    words : (H, W, n_words) uint64 ndarray
        ``n_words = ceil(n_bits / 64)`` (1 for r <= 3).  Bit ``k`` (bit ``k % 64``
        of word ``k // 64``) belongs to the k-th window offset ``(dy, dx)``,
        taken row by row with the centre left out.

    Notes
    -----
    Zabih and Woodfill (1994): the bit of neighbour ``q`` of pixel ``p`` is
    ``xi(p, q) = 1 if I(q) < I(p) else 0``.  A neighbour outside the image
    compares as equal to the centre, so its bit is 0 in every view.  The
    string keeps only the order of the intensities, so any increasing change
    of brightness leaves it unchanged.  Unpack with
    ``np.unpackbits(words.view(np.uint8), axis=-1, bitorder="little")[..., :n_bits]``.

    References
    ----------
    R. Zabih and J. Woodfill, "Non-parametric local transforms for computing
    visual correspondence", ECCV 1994.

    Examples
    --------
    >>> image = np.array([[10, 20, 30], [40, 50, 60], [70, 80, 90]], np.uint8)
    >>> census_transform(image, radius=1)[1, 1]     # 10, 20, 30, 40 (bits 0-3) are below 50
    array([15], dtype=uint64)
    """
    image = as_image(image)
    H, W, _ = image.shape
    radius = check_census_radius("radius", radius, (H, W))
    return census_words([to_grey(image)], radius, impl)[0]


def census_words(greys, radius: int, impl: str = "auto") -> list[np.ndarray]:
    """:func:`census_transform` of grey images ``(H, W)`` of one shape and any float dtype, radius
    checked: a list of (H, W, n_words) arrays.  Compiled, all images in one parallel pass (each
    launch of a parallel loop may first have to wake its threads).

    Parameters
    ----------
    greys : sequence of (H, W) float ndarray
        Grey images (:func:`to_grey`) of one shape; not checked.
    radius : int or (int, int)
        Census window radius, already checked (:func:`~stereo_edu.checks.check_census_radius`).
    impl : {"auto", "compiled", "numpy"}
        As :func:`census_transform`: one whole-image comparison per window offset, or the same
        comparisons compiled; ``"auto"`` is compiled where Numba is installed.

    Returns
    -------
    words : list of (H, W, n_words) uint64 ndarray
        One per image of ``greys``, packed as :func:`census_transform` packs them.
    """
    (H, W), (ry, rx) = greys[0].shape, window_radii(radius)
    offsets = window_offsets(radius)
    n_words = -(-len(offsets) // 64)
    pad = ((ry, ry), (rx, rx))                            # inf is never below the centre
    if resolve(impl) == "compiled":                      # the same comparisons, compiled
        from ._compiled.cost import census_words as compiled_words

        padded = np.stack([np.pad(g, pad, constant_values=np.inf) for g in greys])
        words = np.zeros((len(greys), H, W, n_words), np.uint64)
        compiled_words(padded, np.array(offsets, np.int64), words)
        return list(words)
    out = []
    for grey in greys:
        padded = np.pad(grey, pad, constant_values=np.inf)                   # (H + 2 ry, W + 2 rx)
        words = np.zeros((n_words, H, W), np.uint64)                          # (n_words, H, W)
        for k, (dy, dx) in enumerate(offsets):
            bit = (padded[ry + dy: ry + dy + H, rx + dx: rx + dx + W] < grey).astype(np.uint64)
            bit <<= np.uint64(k % 64)
            words[k // 64] |= bit
        out.append(np.ascontiguousarray(words.transpose(1, 2, 0)))            # (H, W, n_words)
    return out


_BYTE_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)


def popcount_table(words: np.ndarray) -> np.ndarray:
    """Set bits of each uint64 word, as uint8, by a table of the 256 bytes (NumPy < 2.0)."""
    as_bytes = np.ascontiguousarray(words).view(np.uint8).reshape(*words.shape, 8)
    return _BYTE_POPCOUNT[as_bytes].sum(axis=-1, dtype=np.uint8)


_popcount = getattr(np, "bitwise_count", popcount_table)


def census(left: np.ndarray, right: np.ndarray, max_disp: int, *, radius: int = 3,
           impl: str = "auto") -> np.ndarray:
    """Census cost: Hamming distance of the census bit strings, per bit.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``.
    radius : int or (int, int)
        Census window radius r, ``1 <= r < min(H, W)``; ``n_bits = (2r+1)^2 - 1``; or ``(ry, rx)``
        as :func:`census_transform` takes it.
    impl : {"auto", "compiled", "numpy"}
        As :func:`census_transform`, for the transform and the Hamming distances.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        In [0, 1]; :data:`INVALID` (1.0) where ``x - d < 0``.

    Notes
    -----
    With ``S(p)`` the census string of :func:`census_transform` (Zabih and
    Woodfill 1994)::

        C(p, d) = Hamming(S_L(y, x), S_R(y, x - d)) / n_bits

    The Hamming distance is the population count of the XOR of the packed
    words.  Only the order of the intensities counts, so a brighter or more
    contrasted view changes nothing (the most robust cost in the tests of
    Hirschmüller and Scharstein 2009).

    References
    ----------
    R. Zabih and J. Woodfill, "Non-parametric local transforms for computing
    visual correspondence", ECCV 1994.
    H. Hirschmüller and D. Scharstein, "Evaluation of stereo matching costs on
    images with radiometric differences", IEEE TPAMI 31(9), 2009.

    Examples
    --------
    >>> right = np.random.default_rng(0).integers(0, 256, (3, 10), dtype=np.uint8)
    >>> left = np.roll(right, 2, axis=1)                 # left[x] = right[x - 2]
    >>> census(left, right, 4, radius=1)[:, 1, 5]        # 8 bits; all agree at d = 2
    array([0.5  , 0.375, 0.   , 0.5  ], dtype=float32)
    """
    left, right = check_pair(left, right)
    return census_volume(left, right, max_disp, radius, impl)


def census_volume(left: np.ndarray, right: np.ndarray, max_disp: int, radius: int,
            impl: str = "auto") -> np.ndarray:
    """:func:`census` of a checked pair ``(H, W, C)``: grey image and cost in the pair's dtype.

    :func:`census` passes float32; :func:`stereo_edu.ref.network.model.forward` passes a float64 pair as
    it is, to stay the float64 twin of the torch model.

    Parameters
    ----------
    left, right : (H, W, C) float ndarray
        Checked pair (:func:`stereo_edu.checks.check_pair`) in [0, 1], of one shape and dtype.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``; checked here against W.
    radius : int or (int, int)
        Census window radius, as :func:`census` takes it; checked here.
    impl : {"auto", "compiled", "numpy"}
        As :func:`census`, for the transform and the Hamming distances; ``"auto"`` is compiled
        where Numba is installed.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``left``
        The Hamming distance over ``n_bits``; :data:`INVALID` where ``x - d < 0``.
    """
    H, W, _ = left.shape
    max_disp = check_max_disp("max_disp", max_disp, W)
    radius = check_census_radius("radius", radius, (H, W))
    words_left, words_right = census_words([to_grey(left), to_grey(right)], radius, impl)  # (H, W, n_words)
    dtype = left.dtype.type
    n_bits = dtype(len(window_offsets(radius)))
    cost = np.full((max_disp, H, W), INVALID, dtype=dtype)
    if resolve(impl) == "compiled":                 # the same arithmetic, compiled (equal to the bit)
        from ._compiled.cost import census_cost

        census_cost(words_left, words_right, cost, hamming_table(len(window_offsets(radius)), dtype))
        return cost
    for d in range(max_disp):
        differ = _popcount(words_left[:, d:] ^ words_right[:, : W - d])    # (H, W - d, n_words) uint8
        np.divide(differ.sum(axis=2, dtype=np.uint16), n_bits, out=cost[d, :, d:])
    return cost


def hamming_table(n_bits: int, dtype) -> np.ndarray:
    """``k / n_bits`` for the ``n_bits + 1`` Hamming distances ``k``, rounded to ``dtype`` as
    :func:`census_volume` rounds its division."""
    return (np.arange(n_bits + 1) / float(n_bits)).astype(dtype)


def _box_sum(plane: np.ndarray, radius: int) -> np.ndarray:
    """Sum over each (2r+1)^2 window; pixels outside the plane count as 0."""
    k = 2 * radius + 1
    return cv2.boxFilter(plane, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)


def _in_image_count(n: int, radius: int) -> np.ndarray:
    """(n,) float32: how many of the indices i - r .. i + r lie in 0 .. n - 1."""
    i = np.arange(n)
    return (np.minimum(i, radius) + np.minimum(n - 1 - i, radius) + 1).astype(np.float32)


def _zncc_cost(a: np.ndarray, b: np.ndarray, radius: int) -> np.ndarray:
    """(h, w) aligned grey planes -> (h, w) cost ``(1 - zncc) / 2``, windows clipped to the planes."""
    h, w = a.shape
    inv_n = 1 / np.outer(_in_image_count(h, radius), _in_image_count(w, radius))   # (h, w)
    mean_a, mean_b = _box_sum(a, radius) * inv_n, _box_sum(b, radius) * inv_n
    var_a = _box_sum(a * a, radius) * inv_n - mean_a * mean_a
    var_b = _box_sum(b * b, radius) * inv_n - mean_b * mean_b
    cov = _box_sum(a * b, radius) * inv_n - mean_a * mean_b
    flat = (var_a <= ZNCC_EPS) | (var_b <= ZNCC_EPS)
    rho = cov / np.sqrt(np.where(flat, np.float32(1), var_a * var_b))
    rho[flat] = 0                                   # no texture, no evidence: cost 0.5
    return np.clip(0.5 - 0.5 * rho, 0, 1)            # rounding may put |rho| an ulp above 1


def zncc(left: np.ndarray, right: np.ndarray, max_disp: int, *, radius: int = 3) -> np.ndarray:
    """Zero-mean normalised cross-correlation of grey windows, as a cost.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``.
    radius : int
        Window radius r, ``1 <= r < min(H, W)``: a (2r+1) x (2r+1) window.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        ``(1 - zncc) / 2`` in [0, 1]: 0 for windows equal up to gain and offset,
        0.5 for uncorrelated or flat windows, 1 for inverted ones;
        :data:`INVALID` (1.0) where ``x - d < 0``.

    Notes
    -----
    With ``N(p, d)`` the window offsets ``o`` for which both ``L = I_L(p + o)``
    and ``R = I_R(p - (0, d) + o)`` lie inside their images, ``n = |N|``, and
    the means, variances and covariance taken over ``N``::

        zncc(p, d) = cov(L, R) / sqrt(var(L) * var(R))
        C(p, d) = (1 - zncc(p, d)) / 2

    Near the border the window shrinks to its in-image part.  Where ``var(L)``
    or ``var(R)`` is at most :data:`ZNCC_EPS` (1e-5: a standard deviation of
    0.8 grey levels; the float32 box sums give variances to about 1e-7) the
    window is flat, the correlation undefined, and ``zncc`` is set to 0.  The
    cost does not change under ``I_R -> a * I_R + b`` with ``a > 0``.

    References
    ----------
    H. Hirschmüller and D. Scharstein, "Evaluation of stereo matching costs on
    images with radiometric differences", IEEE TPAMI 31(9), 2009.

    Examples
    --------
    >>> right = np.random.default_rng(0).random((3, 10))
    >>> left = np.roll(right, 2, axis=1)                 # left[x] = right[x - 2]
    >>> cost = zncc(left, right, 4, radius=1)
    >>> cost.argmin(axis=0)[1, 3:]
    array([2, 2, 2, 2, 2, 2, 2])
    >>> dimmer = zncc(left, 0.8 * right + 0.1, 4, radius=1)   # gain and offset on the right view
    >>> bool(np.abs(dimmer - cost).max() < 1e-5)
    True
    """
    left, right = check_pair(left, right)
    H, W, _ = left.shape
    max_disp = check_max_disp("max_disp", max_disp, W)
    radius = check_radius("radius", radius, (H, W))
    grey_left, grey_right = to_grey(left), to_grey(right)                      # (H, W)
    cost = np.full((max_disp, H, W), INVALID, dtype=np.float32)
    for d in range(max_disp):
        # column j pairs left x = j + d with right x = j, so the planes' borders are the images' borders
        cost[d, :, d:] = _zncc_cost(grey_left[:, d:], grey_right[:, : W - d], radius)
    return cost


def ad_census(left: np.ndarray, right: np.ndarray, max_disp: int, *, radius: int = 3,
              lambda_census: float = AD_CENSUS_LAMBDAS[0], lambda_ad: float = AD_CENSUS_LAMBDAS[1],
              impl: str = "auto") -> np.ndarray:
    """AD-Census: census and absolute difference, each passed through a robust ``1 - exp(-c / lambda)``.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) ndarray
        Rectified pair, uint8 or float in [0, 1].
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``.
    radius : int or (int, int)
        Census window ``(2 radius + 1)^2``, or ``(ry, rx)`` as :func:`census_transform` takes it.
    lambda_census, lambda_ad : float
        Scales of the two terms, on the [0, 1] scales of :func:`census` and :func:`ad`.
    impl : {"auto", "compiled", "numpy"}
        ``"numpy"``: the two volumes, then whole-volume NumPy steps; ``"compiled"``: both
        terms in one pass over the volume and the sum in another (the same result to the
        bit, faster); ``"auto"``: compiled where Numba is installed.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        In [0, 1]; :data:`INVALID` where ``x - d < 0``.

    Notes
    -----
    Mei et al. (2011), Eq. 2: ``C = rho(C_census, lambda_census) + rho(C_AD, lambda_AD)``
    with ``rho(c, lambda) = 1 - exp(-c / lambda)``.  Census is robust to gain and offset but
    blind inside flat windows; AD sees small colour differences census misses; ``rho``
    caps either term's influence.  Here the sum is divided by its largest value
    (both costs at 1) so that it lies in [0, 1].  Their ``lambda_census = 30`` bits of a
    9x7 window and ``lambda_AD = 10`` grey levels read about 0.5 and 0.04 on our scales;
    the defaults 0.3 and 0.1 did better on Motorcycle with SGM (chapter 02).

    References
    ----------
    X. Mei, X. Sun, M. Zhou, S. Jiao, H. Wang, X. Zhang, "On building an accurate
    stereo matching system on graphics hardware", ICCV Workshops 2011.

    Examples
    --------
    >>> right = np.random.default_rng(0).random((5, 12))
    >>> left = np.roll(right, 2, axis=1)
    >>> cost = ad_census(left, right, 4, radius=1)
    >>> cost.argmin(axis=0)[2, 3:10]
    array([2, 2, 2, 2, 2, 2, 2])
    >>> float(cost.min()), float(cost.max())
    (0.0, 1.0)
    """
    lambda_census = check_number("lambda_census", lambda_census, 0)
    lambda_ad = check_number("lambda_ad", lambda_ad, 0)
    left, right = check_pair(left, right)
    H, W, C = left.shape
    max_disp = check_max_disp("max_disp", max_disp, W)
    radius = check_census_radius("radius", radius, (H, W))
    if resolve(impl) == "compiled":
        scale = np.float32(ad_census_scale(lambda_census, lambda_ad))
        return _ad_census_compiled(left, right, max_disp, radius, lambda_census, lambda_ad, scale)
    return ad_census_volume(left, right, max_disp, radius, lambda_census, lambda_ad, impl="numpy")


def ad_census_scale(lambda_census: float, lambda_ad: float) -> float:
    """The factor that maps AD-Census to [0, 1]: one over its largest value, both terms at 1.

    Examples
    --------
    >>> round(ad_census_scale(0.3, 0.1), 4)
    0.5091
    """
    return float(1 / ((1 - np.exp(-1 / lambda_census)) + (1 - np.exp(-1 / lambda_ad))))


def ad_census_volume(left: np.ndarray, right: np.ndarray, max_disp: int, radius: int,
               lambda_census: float = AD_CENSUS_LAMBDAS[0], lambda_ad: float = AD_CENSUS_LAMBDAS[1],
               impl: str = "auto") -> np.ndarray:
    """:func:`ad_census` of a checked pair ``(H, W, C)`` by whole-volume steps, in the pair's dtype.

    :func:`ad_census` runs it on float32 (``impl="numpy"``); :func:`stereo_edu.ref.network.model.forward`
    passes a float64 pair, to stay the float64 twin of :func:`stereo_edu.nn.cost.ad_census`.

    Parameters
    ----------
    left, right : (H, W, C) float ndarray
        Checked pair (:func:`stereo_edu.checks.check_pair`) in [0, 1], of one shape and dtype.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``; checked against W by
        :func:`census_volume`.
    radius : int
        Census window radius r; checked by :func:`census_volume`.
    lambda_census, lambda_ad : float
        Scales of the two terms, as :func:`ad_census` (:data:`AD_CENSUS_LAMBDAS` by default);
        not checked here.
    impl : {"auto", "compiled", "numpy"}
        Passed to :func:`census_volume` and :func:`ad_volume`, which make the two volumes; the
        ``rho``, the sum, the scale and the clip are NumPy steps whatever it says.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``left``
        In [0, 1]; :data:`INVALID` where ``x - d < 0``.
    """
    dtype = left.dtype.type
    cost = census_volume(left, right, max_disp, radius, impl)
    ad_term = ad_volume(left, right, max_disp, impl)
    rho(cost, lambda_census)
    rho(ad_term, lambda_ad)
    cost += ad_term
    cost *= dtype(ad_census_scale(lambda_census, lambda_ad))
    np.minimum(cost, dtype(1), out=cost)
    for d in range(1, max_disp):
        cost[d, :, :d] = INVALID
    return cost


def rho(cost: np.ndarray, lam: float) -> None:
    """``cost <- 1 - exp(-cost / lam)`` in place, in the cost's dtype."""
    dtype = cost.dtype.type
    cost *= dtype(-1 / lam)
    np.exp(cost, out=cost)
    np.subtract(dtype(1), cost, out=cost)


def _ad_census_compiled(left, right, max_disp, radius, lambda_census, lambda_ad, scale) -> np.ndarray:
    """:func:`ad_census` by two compiled passes around NumPy's ``exp``, equal to the NumPy path to the bit.

    The census term takes one of ``n_bits + 1`` values, so ``rho`` of each is looked up from
    a table that NumPy computes; the AD term's exponent is written by the first pass, NumPy's
    ``exp`` (whose rounding a compiled ``exp`` would not reproduce) runs over it in place,
    and the second pass sums, scales and clips.  Blocks of rows at a time, so that the AD
    term lives in one small buffer that stays in cache instead of a second volume.
    """
    from ._compiled.cost import ad_census_first, ad_census_second

    H, W, C = left.shape
    words = census_words([to_grey(left), to_grey(right)], radius, "compiled")
    n_bits = len(window_offsets(radius))
    rho_census = hamming_table(n_bits, np.float32)
    rho(rho_census, lambda_census)
    planes = [np.ascontiguousarray(image.transpose(2, 0, 1)) for image in (left, right)]
    cost = np.empty((max_disp, H, W), np.float32)
    rows = max(1, min(H, 2**20 // (max_disp * W)))                  # a block of about 4 MiB
    block = np.empty((max_disp, rows, W), np.float32)
    ad_factor = np.float32(-1 / lambda_ad)
    for y0 in range(0, H, rows):
        exponent = block[:, : min(rows, H - y0)]
        if exponent.shape[1] < rows:
            exponent = np.ascontiguousarray(exponent)
        ad_census_first(*words, *planes, rho_census, np.float32(1 / C), ad_factor, cost, exponent, y0)
        np.exp(exponent, out=exponent)
        ad_census_second(cost, exponent, scale, np.float32(INVALID), y0)
    return cost




def check_outside(outside) -> str:
    """``outside`` if it is one of :data:`OUTSIDE`, else a ValueError that names them."""
    if not isinstance(outside, str) or outside not in OUTSIDE:
        raise ValueError(f"outside must be one of {', '.join(map(repr, OUTSIDE))}, got {outside!r}")
    return outside


def outside_mean(cost: np.ndarray, *, inplace: bool = False) -> np.ndarray:
    """The volume with each hypothesis that has no right pixel (x - d < 0) at the mean of the pixel's others.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        A matching cost, ``cost[d, y, x]`` for the right pixel ``(y, x - d)``.
    inplace : bool
        Write into ``cost`` itself instead of a copy (no second volume): for a volume just
        made, as ``se.cost_volume`` does with the library's own costs.

    Returns
    -------
    cost : (D, H, W) ndarray, the same dtype (a new array, or ``cost`` with ``inplace``)
        ``cost[d, y, x]`` for ``d > x`` replaced by the mean of ``cost[0 .. x, y, x]``, the
        hypotheses of that pixel that do have a right pixel.

    Notes
    -----
    Near the left border a pixel whose true disparity exceeds ``x`` has its match outside
    the right image.  At :data:`INVALID`, the largest cost, those hypotheses never win, so
    the pixel takes the best of the wrong ones, ``d <= x``, and aggregation carries that
    into its neighbours; the left-right check often keeps the result, since the right view
    agrees with a consistent mistake.  At the mean of the pixel's visible hypotheses they
    are neither favoured nor ruled out: where a clear match exists (a cost well below the
    mean) it still wins, elsewhere the neighbours decide.  SGM then carries the surface's
    disparity in from the image; the pixel's right match does not exist, so the left-right
    check drops it and filling gives it its neighbour's.  On Motorcycle the best pipeline's errors
    in that strip fall from 92 to 1 % this way, and its bad-2 from 9.4 to 5.8 % (chapter 02,
    section 6, which draws both maps).

    The mean is summed in the volume's dtype one hypothesis after another, ``d = 0, 1, ...``,
    as the fused pass (:mod:`stereo_edu.ref.classical.fused`) sums it, so both give the same bits.

    Examples
    --------
    >>> cost = np.ones((3, 1, 4), np.float32)
    >>> cost[:, 0, 0] = [0.5, 1.0, 1.0]               # x = 0: only d = 0 is visible
    >>> cost[:, 0, 1] = [0.2, 0.4, 1.0]               # x = 1: d = 0 and 1
    >>> outside_mean(cost)[:, 0, :2]
    array([[0.5, 0.2],
           [0.5, 0.4],
           [0.5, 0.3]], dtype=float32)
    """
    if not isinstance(cost, np.ndarray) or cost.ndim != 3 or cost.dtype.kind != "f":
        raise ValueError(f"cost must be a (D, H, W) float ndarray, got {getattr(cost, 'shape', type(cost))} "
                         f"{getattr(cost, 'dtype', '')}".rstrip())
    out = cost if check_bool("inplace", inplace) else cost.copy()
    D, H, W = out.shape
    n = min(W, D - 1)                       # the columns x < D - 1 have hypotheses d > x
    if n <= 0:
        return out
    total = np.zeros((H, n), out.dtype)
    for d in range(n):                      # column x gets d = 0 .. x, in that order
        total[:, d:] += out[d, :, d:n]
    mean = total / np.arange(1, n + 1, dtype=out.dtype)
    for x in range(n):
        out[x + 1:, :, x] = mean[:, x]
    return out


#: Every matching cost, by the name the registry, the CLI and the chapters use, in the order the
#: book introduces them.
COSTS = {"ad": ad, "tad-grad": tad_grad, "census": census, "zncc": zncc, "ad-census": ad_census}
