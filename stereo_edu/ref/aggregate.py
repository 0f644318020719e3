"""Classical cost aggregation: a cost volume ``(D, H, W)`` in, one of the same shape out.

Each method averages every disparity slice over a support region around the
pixel, so a constant cost stays constant.  Windows are cut at the image border
and averaged over their in-image part.  Methods take ``(cost, left, right=None,
*, options...)`` with the images float32 ``(H, W, C)`` in [0, 1]; the result is
float64 if ``cost`` is, float32 otherwise.
"""

from __future__ import annotations

import numbers

import cv2
import numpy as np

from .._checks import as_image, check_radius, check_volume
from ._numba import resolve

__all__ = ["BOX_IMPLS", "GUIDED_IMPLS", "window_count", "box_sum", "box", "guided", "bilateral", "cross",
           "cross_sgm", "sgm"]

BOX_IMPLS = ("integral", "running", "opencv")
#: The implementations of :func:`guided`; "auto" is "compiled" where Numba imports, else "fast".
GUIDED_IMPLS = ("auto", "compiled", "fast", "plain")


def _check_eps(eps) -> float:
    if isinstance(eps, bool) or not isinstance(eps, numbers.Real) or not 0 < eps < np.inf:
        raise ValueError(f"eps must be a positive finite number (a variance, e.g. 1e-4), got {eps!r}")
    return float(eps)


def _check_impl(impl, known: tuple[str, ...]) -> str:
    if impl not in known:
        raise ValueError(f"impl must be one of {', '.join(map(repr, known))}, got {impl!r}")
    return impl


def _work_dtype(x: np.ndarray) -> type:
    return np.float64 if x.dtype == np.float64 else np.float32


def window_count(size: tuple[int, int], radius: int) -> np.ndarray:
    """Number of in-image pixels in the ``(2 r + 1)``-square window of each pixel.

    Parameters
    ----------
    size : (int, int)
        The image size ``(H, W)``.
    radius : int
        Half-width ``r`` of the window.

    Returns
    -------
    count : (H, W) float64 ndarray
        ``(rows inside) * (columns inside)``; ``(2 r + 1)**2`` away from the border.

    Examples
    --------
    >>> window_count((3, 4), 1)
    array([[4., 6., 6., 4.],
           [6., 9., 9., 6.],
           [4., 6., 6., 4.]])
    """
    rows, cols = (np.minimum(np.arange(n) + radius, n - 1) - np.maximum(np.arange(n) - radius, 0) + 1
                  for n in size)
    return np.outer(rows, cols).astype(np.float64)


def _cv_box(image: np.ndarray, radius: int, dst: np.ndarray | None = None) -> np.ndarray:
    """Window sums of a ``(H, W)`` or ``(H, W, k)`` image (k <= 512), zeros outside."""
    k = 2 * radius + 1
    sums = cv2.boxFilter(image, -1, (k, k), dst=dst, normalize=False, borderType=cv2.BORDER_CONSTANT)
    return sums.reshape(image.shape)                       # OpenCV drops a single channel axis


def _integral_sum(x: np.ndarray, radius: int) -> np.ndarray:
    D, H, W = x.shape
    sat = np.zeros((D, H + 1, W + 1))                      # sat[:, i, j] = sum of x[:, :i, :j]
    np.cumsum(np.cumsum(x, axis=1, dtype=np.float64), axis=2, out=sat[:, 1:, 1:])
    y0, x0 = np.maximum(np.arange(H) - radius, 0), np.maximum(np.arange(W) - radius, 0)
    y1, x1 = np.minimum(np.arange(H) + radius + 1, H), np.minimum(np.arange(W) + radius + 1, W)
    y0, y1 = y0[:, None], y1[:, None]                      # (H, 1) by (W,): the corners of every window
    return sat[:, y1, x1] - sat[:, y0, x1] - sat[:, y1, x0] + sat[:, y0, x0]


def _running_sum(x: np.ndarray, radius: int, axis: int) -> np.ndarray:
    n, pad = x.shape[axis], [(0, 0)] * x.ndim
    pad[axis] = (1, 0)
    run = np.pad(np.cumsum(x, axis=axis, dtype=np.float64), pad)      # run[i] = sum of x[:i]
    lo, hi = np.maximum(np.arange(n) - radius, 0), np.minimum(np.arange(n) + radius + 1, n)
    return np.take(run, hi, axis=axis) - np.take(run, lo, axis=axis)


def _border_strips(H: int, W: int, radius: int):
    """The pixels closer than ``radius`` to the border, as four disjoint ``(rows, columns)`` slices."""
    top, bottom = slice(0, min(radius, H)), slice(max(H - radius, min(radius, H)), H)
    left, right = slice(0, min(radius, W)), slice(max(W - radius, min(radius, W)), W)
    middle = slice(top.stop, bottom.start)
    return (top, slice(None)), (bottom, slice(None)), (middle, left), (middle, right)


def _opencv_sum(x: np.ndarray, radius: int, mean: bool = False) -> np.ndarray:
    """``cv2.boxFilter`` on each slice; with ``mean``, divided by the in-image count."""
    dtype, (D, H, W), k = _work_dtype(x), x.shape, 2 * radius + 1
    # OpenCV divides by k^2; rescale only the windows cut by the border, while the slice is in cache
    fix = (k * k / window_count((H, W), radius)).astype(dtype)
    strips = [(rows, cols, fix[rows, cols]) for rows, cols in _border_strips(H, W, radius)] if mean else []
    out = np.empty(x.shape, dtype)
    for d in range(D):
        cv2.boxFilter(np.ascontiguousarray(x[d], dtype), -1, (k, k), dst=out[d], normalize=mean,
                      borderType=cv2.BORDER_CONSTANT)
        for rows, cols, f in strips:
            out[d, rows, cols] *= f
    return out


def box_sum(x: np.ndarray, radius: int, *, impl: str = "opencv") -> np.ndarray:
    """Sum over the ``(2 r + 1)``-square window of each pixel, zeros outside the image.

    Parameters
    ----------
    x : (H, W) or (D, H, W) float ndarray
        An image, or a stack of slices summed one by one.
    radius : int
        Half-width ``r`` of the window; ``1 <= r < min(H, W)``.
    impl : {"opencv", "integral", "running"}
        ``"integral"``: a summed-area table; ``"running"``: running sums along
        x, then along y; ``"opencv"``: ``cv2.boxFilter`` on each slice.

    Returns
    -------
    sums : ndarray, the shape of ``x``
        float64, except ``"opencv"`` on float32 input: float32.

    Notes
    -----
    With the summed-area table ``S(y, x) = sum_{y' <= y, x' <= x} c(y', x')``
    (Crow 1984; Viola and Jones 2001), the sum over rows ``y1..y2`` and columns
    ``x1..x2`` is ``S(y2, x2) - S(y1 - 1, x2) - S(y2, x1 - 1) + S(y1 - 1, x1 - 1)``:
    four look-ups whatever the window.  The tables are built in float64: in
    float32 the table of a 500 x 741 slice is off by up to 0.1.

    References
    ----------
    F. C. Crow, "Summed-area tables for texture mapping", SIGGRAPH 1984.
    P. Viola and M. Jones, "Rapid object detection using a boosted cascade of
    simple features", CVPR 2001.

    Examples
    --------
    >>> box_sum(np.ones((3, 4)), 1, impl="integral")
    array([[4., 6., 6., 4.],
           [6., 9., 9., 6.],
           [4., 6., 6., 4.]])
    """
    if not isinstance(x, np.ndarray) or x.ndim not in (2, 3):
        raise ValueError(f"x must be an (H, W) or (D, H, W) array, got {type(x).__name__} "
                         f"of shape {np.shape(x)}")
    volume = check_volume(x[None] if x.ndim == 2 else x, "x")         # (D, H, W)
    radius = check_radius(radius, volume.shape[1:])
    impl = _check_impl(impl, BOX_IMPLS)
    if impl == "integral":
        sums = _integral_sum(volume, radius)
    elif impl == "running":
        sums = _running_sum(_running_sum(volume, radius, axis=2), radius, axis=1)
    else:
        sums = _opencv_sum(volume, radius)
    return sums[0] if x.ndim == 2 else sums


def box(cost: np.ndarray, left: np.ndarray | None = None, right: np.ndarray | None = None, *,
        radius: int = 4, impl: str = "opencv") -> np.ndarray:
    """Box-filter aggregation: the mean cost over a square window.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost; lower is better.
    left, right : ndarray, optional
        Ignored (a box does not look at the images); there for the shared signature.
    radius : int
        Half-width ``r`` of the ``(2 r + 1) x (2 r + 1)`` window; ``1 <= r < min(H, W)``.
    impl : {"opencv", "integral", "running"}
        How the window sums are taken (see :func:`box_sum`); all agree.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        Each slice averaged over the in-image part of each window (float64 if ``cost`` is).

    Notes
    -----
    ``C'(d, y, x) = (1 / |N(y, x)|) sum_{(y', x') in N(y, x)} C(d, y', x')`` with
    ``N`` the window cut at the border (the square window of Scharstein and
    Szeliski 2002, Sec. 3.2).  It assumes one disparity over the whole window,
    so it fattens foreground objects at depth edges.

    References
    ----------
    D. Scharstein and R. Szeliski, "A taxonomy and evaluation of dense
    two-frame stereo correspondence algorithms", IJCV 47, 2002.

    Examples
    --------
    >>> cost = np.zeros((2, 3, 3), np.float32)
    >>> cost[0, 1, 1] = 9.0                       # one bad pixel at d = 0
    >>> box(cost, radius=1)[0]
    array([[2.25, 1.5 , 2.25],
           [1.5 , 1.  , 1.5 ],
           [2.25, 1.5 , 2.25]], dtype=float32)
    """
    cost = check_volume(cost)
    radius = check_radius(radius, cost.shape[1:])
    if _check_impl(impl, BOX_IMPLS) == "opencv":
        return _opencv_sum(cost, radius, mean=True)
    return (box_sum(cost, radius, impl=impl) / window_count(cost.shape[1:], radius)).astype(_work_dtype(cost))


def _pairs(C: int) -> list[tuple[int, int]]:
    """The upper triangle ``i <= j`` of a (C, C) matrix, row by row."""
    return [(i, j) for i in range(C) for j in range(i, C)]


def _inv_sym(sig: np.ndarray, scale, work: np.ndarray) -> np.ndarray:
    """``scale * inv(Sigma)`` at each pixel by the adjugate, for C in {1, 3}, into ``work[:-2]``.

    A symmetric (C, C) matrix per pixel travels as its upper triangle
    ``(P, H, W)`` in the order of :func:`_pairs`.
    """
    inv, tmp, w = work[:-2], work[-2], work[-1]
    if len(sig) == 1:
        return np.divide(scale, sig, out=inv)
    a, b, c, d, e, f = sig
    for out, (x, y, u, v) in zip(inv, [(d, f, e, e), (c, e, b, f), (b, e, c, d),
                                       (a, f, c, c), (b, c, a, e), (a, d, b, b)], strict=True):
        np.subtract(np.multiply(x, y, out=out), np.multiply(u, v, out=tmp), out=out)   # cofactors
    np.multiply(a, inv[0], out=w)
    w += np.multiply(b, inv[1], out=tmp)
    w += np.multiply(c, inv[2], out=tmp)                              # det > 0: Sigma + eps U is SPD
    inv *= np.divide(scale, w, out=w)
    return inv


def _guide_stats(img: np.ndarray, radius: int, eps: float, scaled: bool = False):
    """``1 / |w|`` (H, W), ``mu`` (C, H, W), the upper triangle (P, H, W) of ``inv(Sigma + eps U)``.

    The inverse is divided by ``|w|`` if ``scaled``.  The sums are taken in
    float64: in float32, ``mean(I I^T) - mu mu^T`` loses about 1e-8 to
    cancellation, which the inverse scales by up to ``1 / eps``.  The planes
    live in one block: two live 3 MB temporaries cost 2 ms here (glibc maps
    and unmaps them each time), ten times the arithmetic.
    """
    (C, H, W), pairs = img.shape, _pairs(img.shape[0])
    P, inv_n = len(pairs), 1 / window_count((H, W), radius)
    block = np.empty((C + 2 * P + 2, H, W))
    mu, sig, work, tmp = block[:C], block[C:C + P], block[C + P:], block[-1]   # tmp: scratch of work
    for g, m in zip(img, mu, strict=True):
        np.multiply(_cv_box(g, radius, dst=m), inv_n, out=m)
    for (i, j), s in zip(pairs, sig, strict=True):
        np.multiply(_cv_box(np.multiply(img[i], img[j], out=tmp), radius, dst=s), inv_n, out=s)
        s -= np.multiply(mu[i], mu[j], out=tmp)
        if i == j:
            s += eps
    return inv_n, mu, _inv_sym(sig, inv_n if scaled else 1.0, work)


def _guided_plain(cost, img, radius, eps):
    """He et al.'s formulas on each slice, in float64, as the paper writes them."""
    inv_n, mu, upper = _guide_stats(img, radius, eps)
    C = len(img)
    inv_sigma = dict(zip(_pairs(C), upper, strict=True))

    def mean(x):
        return _cv_box(x, radius) * inv_n

    out = np.empty(cost.shape, _work_dtype(cost))
    for d, p in enumerate(cost.astype(np.float64)):
        p_bar = mean(p)
        cov_Ip = [mean(g * p) - m * p_bar for g, m in zip(img, mu, strict=True)]
        a = [sum(inv_sigma[min(i, j), max(i, j)] * cov_Ip[j] for j in range(C)) for i in range(C)]
        b = p_bar - sum(a_c * m for a_c, m in zip(a, mu, strict=True))
        out[d] = sum(mean(a_c) * g for a_c, g in zip(a, img, strict=True)) + mean(b)
    return out


def _guided_fast(cost, img, radius, eps):
    """The same sums in the cost's precision, on (H, W) planes, in place.

    The loop is memory-bound, so it keeps few planes: OpenCV sums a 4-channel
    image in twice the time of one plane, so ``[p, I p]`` and ``[a, b]`` are
    merged for the boxes and split back (numpy is 3x slower on strided
    channels), and ``cv2.accumulateProduct(x, y, acc)``, ``acc += x * y``,
    costs one pass, as a product does.
    """
    dtype, (D, H, W), C = _work_dtype(cost), cost.shape, len(img)
    # 1/|w| goes into M = inv(Sigma + eps U) / |w|, so the raw window sums need no division
    inv_n, mu, upper = _guide_stats(img, radius, eps, scaled=True)
    M = dict(zip(_pairs(C), upper.astype(dtype), strict=True))
    img, neg_mu, inv_n = img.astype(dtype), (-mu).astype(dtype), inv_n.astype(dtype)
    packed = np.empty((H, W, C + 1), dtype)
    s = [np.empty((H, W), dtype) for _ in range(C + 1)]                 # the split window sums
    ab = [np.empty((H, W), dtype) for _ in range(C + 1)]                # a_0 .. a_C-1, then b
    out = np.empty((D, H, W), dtype)
    for d in range(D):
        p, q, b = np.ascontiguousarray(cost[d], dtype), out[d], ab[C]
        for c in range(C):
            np.multiply(img[c], p, out=ab[c])
        cv2.merge([p, *ab[:C]], dst=packed)                             # (H, W, C + 1): [p, I p]
        cv2.split(_cv_box(packed, radius, dst=packed), s)               # |w| [p_bar, mean(I p)]
        for j in range(C):                                              # |w| (mean(I p) - mu p_bar)
            cv2.accumulateProduct(neg_mu[j], s[0], s[1 + j])
        np.multiply(s[0], inv_n, out=b)                                 # b = p_bar - a . mu
        for i in range(C):                                              # a = inv(Sigma + eps U) cov
            np.multiply(M[0, i], s[1], out=ab[i])
            for j in range(1, C):
                cv2.accumulateProduct(M[min(i, j), max(i, j)], s[1 + j], ab[i])
            cv2.accumulateProduct(ab[i], neg_mu[i], b)
        cv2.merge(ab, dst=packed)
        cv2.split(_cv_box(packed, radius, dst=packed), s)               # |w| [a_bar, b_bar]
        np.multiply(s[0], img[0], out=q)                                # q = (a_bar . I + b_bar) / |w|
        for c in range(1, C):
            cv2.accumulateProduct(s[c], img[c], q)
        q += s[C]
        q *= inv_n
    return out


def guided(cost: np.ndarray, left: np.ndarray, right: np.ndarray | None = None, *,
           radius: int = 9, eps: float = 1e-4, impl: str = "auto") -> np.ndarray:
    """Guided-filter aggregation: each cost slice filtered with the left image as guide.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost; lower is better.
    left : (H, W) or (H, W, 3) ndarray
        The guide, uint8 or float in [0, 1]; colour uses the 3 x 3 covariance, grey the variance.
    right : ndarray, optional
        Ignored; there for the shared signature of aggregation methods.
    radius : int
        Half-width ``r`` of the boxes; ``1 <= r < min(H, W)``.
    eps : float
        A variance of the guide (intensities in [0, 1]): edges of the guide with
        a local variance well above ``eps`` are kept, flatter patches smoothed.
    impl : {"auto", "compiled", "fast", "plain"}
        ``"plain"`` is the teaching version: the formulas slice by slice in
        float64; ``"fast"`` the same sums in the precision of ``cost``, fused, in
        place, with OpenCV's box filter; ``"compiled"`` a Numba loop that filters
        each slice in one pass down its rows, the slices shared out among the
        cores (:mod:`stereo_edu.ref._compiled.guided`); ``"auto"`` (the default)
        is ``"compiled"`` where Numba is installed, else ``"fast"``.  The tests
        hold ``"compiled"`` to ``"plain"`` and ``"fast"`` as they hold ``"fast"``
        to ``"plain"``: within 1e-5 + 1e-4 |q| on float32 costs (measured: up to
        6e-6 with a colour guide and r = 1, 2.5e-6 on Motorcycle), and within
        1e-13 + 1e-11 |q| on float64 ones.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        The filtered cost (float64 if ``cost`` is); a constant cost stays constant.

    Notes
    -----
    He et al. (2013) on each slice ``p = cost[d]``, guide ``I``, with means over
    the in-image windows ``w_k``: ``a_k = (Sigma_k + eps U)^-1 (mean_k(I p) -
    mu_k pbar_k)``, ``b_k = pbar_k - a_k . mu_k``, ``q_i = mean_i(a) . I_i +
    mean_i(b)``, with ``mu_k`` and ``Sigma_k`` the mean and C x C covariance of
    ``I`` in ``w_k``; Hosni et al. (2013) filter cost volumes so.  The guide
    statistics are computed once, in float64.  ``q`` is linear in ``p`` and
    reaches ``2 r`` away; as ``eps`` grows, ``q`` tends to a box of a box.  On
    the Motorcycle AD volume (D = 64, 500 x 741) with r = 9, on 2 cores,
    ``"fast"`` took 0.71 s and ``"compiled"`` 0.20 s (30 ms of it the guide
    statistics), 12-14x and 3.6-4.0x a 9 x 9 ``cv2.boxFilter`` per slice (51-57 ms).

    References
    ----------
    K. He, J. Sun and X. Tang, "Guided image filtering", ECCV 2010; TPAMI 35(6), 2013.
    A. Hosni, C. Rhemann, M. Bleyer, C. Rother and M. Gelautz, "Fast cost-volume
    filtering for visual correspondence and beyond", TPAMI 35(2), 2013.

    Examples
    --------
    >>> left = np.zeros((5, 6), np.float32)
    >>> left[:, 3:] = 1.0                                  # a vertical edge in the guide
    >>> cost = np.broadcast_to(left, (1, 5, 6))            # a cost step on the same edge
    >>> np.round(guided(cost, left, radius=1)[0, 2], 3)    # kept, not blurred
    array([0., 0., 0., 1., 1., 1.], dtype=float32)
    """
    cost = check_volume(cost)
    guide = as_image(left, "left")
    if guide.shape[:2] != cost.shape[1:]:
        raise ValueError(f"left has size {guide.shape[:2]} but cost has (H, W) = {cost.shape[1:]}")
    radius, eps = check_radius(radius, cost.shape[1:]), _check_eps(eps)
    impl = resolve(impl, GUIDED_IMPLS, fallback="fast")
    img = np.ascontiguousarray(guide.transpose(2, 0, 1), np.float64)   # (C, H, W)
    if impl == "compiled":
        from ._compiled import guided as _compiled

        return _compiled.guided(cost, img, radius, eps)
    return (_guided_fast if impl == "fast" else _guided_plain)(cost, img, radius, eps)


# The edge-aware and global methods live in their own modules; this is their public home.
from .bilateral import bilateral  # noqa: E402
from .cross import cross  # noqa: E402
from .cross_sgm import cross_sgm  # noqa: E402
from .sgm import sgm  # noqa: E402
