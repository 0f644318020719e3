"""From a cost volume ``(D, H, W)`` to a disparity map ``(H, W)``, and the refinements after it.

Selection: :func:`wta`, :func:`soft_argmin`, :func:`subpixel`; the other view:
:func:`right_disparity`, :func:`lr_check`; small unreliable patches:
:func:`remove_speckles`; filling the pixels left without an
estimate: :func:`fill_holes`, :func:`weighted_median`.  A disparity map is
float32 (float64 stays float64) with NaN where there is no estimate.
"""

from __future__ import annotations

import numbers

import numpy as np

from .._checks import as_image, check_disp, check_mask, check_volume
from ._numba import available as _numba_available

__all__ = ["wta", "soft_argmin", "subpixel", "right_disparity", "lr_check", "remove_speckles", "fill_holes",
           "weighted_median", "disparity_loss"]


def _positive(value, name: str, *, zero: bool = False) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or value < 0 or (value == 0 and not zero):
        raise ValueError(f"{name} must be a finite real number {'>= 0' if zero else '> 0'}, got {value!r}")
    return float(value)


#: The implementations of :func:`wta` and :func:`right_disparity`: "auto" is "compiled" where
#: Numba imports, else "numpy".
ARGMIN_IMPLS = ("auto", "compiled", "numpy")


def _compiled_argmin(cost: np.ndarray, impl, right: bool) -> np.ndarray | None:
    """The compiled winner-take-all of ``cost`` when ``impl`` asks for it (and can), else None."""
    if impl not in ARGMIN_IMPLS:
        raise ValueError(f"impl must be one of {', '.join(map(repr, ARGMIN_IMPLS))}, got {impl!r}")
    if impl == "numpy" or (impl == "auto" and not _numba_available()):
        return None
    from . import _compiled

    if cost.dtype not in (np.float32, np.float64):
        cost = cost.astype(np.float32)
    return _compiled.argmin_d(np.ascontiguousarray(cost), right)


def _float(a: np.ndarray) -> np.dtype:
    """float64 stays float64; everything else computes in float32."""
    return np.dtype(np.float64) if a.dtype == np.float64 else np.dtype(np.float32)


def wta(cost: np.ndarray, *, impl: str = "auto") -> np.ndarray:
    """Winner-take-all: the disparity of the lowest cost at each pixel.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost; lower is better.
    impl : {"auto", "compiled", "numpy"}
        ``"numpy"``: ``cost.argmin(axis=0)``, which walks the volume with a stride of
        ``H * W``; ``"compiled"``: a Numba loop that reads it row by row, in one pass on all
        threads (the same result, about 5x faster on Motorcycle); ``"auto"``: compiled
        where Numba is installed.

    Returns
    -------
    disp : (H, W) float32 ndarray
        ``argmin_d cost[d, y, x]``; ties go to the smallest ``d``.

    Examples
    --------
    >>> cost = np.array([[[3.0, 0.0]], [[1.0, 2.0]], [[2.0, 5.0]]])   # (D=3, H=1, W=2)
    >>> wta(cost)
    array([[1., 0.]], dtype=float32)
    """
    cost = check_volume(cost)
    fast = _compiled_argmin(cost, impl, right=False)
    return cost.argmin(axis=0).astype(np.float32) if fast is None else fast


def soft_argmin(cost: np.ndarray, *, temperature: float = 1.0) -> np.ndarray:
    """Sub-pixel disparity as the expectation of ``d`` under ``softmax(-cost / temperature)``.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost; lower is better.
    temperature : float
        > 0; towards 0 the result tends to :func:`wta`, large values pull it to ``(D - 1) / 2``.

    Returns
    -------
    disp : (H, W) ndarray, float32 (float64 for a float64 cost)

    Notes
    -----
    Eq. (3) of Yu et al. (2018), after Kendall et al. (2017):
    ``D(y, x) = sum_d d * softmax_d(-C(d, y, x) / T)``.  The largest exponent is
    subtracted first, so no ``exp`` overflows.  The expectation is biased where the
    distribution has two modes: two equal minima at ``d1`` and ``d2`` give their
    midpoint, a disparity that neither supports.

    References
    ----------
    A. Kendall et al., "End-to-end learning of geometry and context for deep
    stereo regression", ICCV 2017.  L. Yu, Y. Wang, Y. Wu and Y. Jia, "Deep stereo
    matching with explicit cost aggregation sub-architecture", AAAI 2018.

    Examples
    --------
    >>> cost = np.array([[[0.0]], [[5.0]], [[0.0]]])          # two equal minima, d = 0 and 2
    >>> soft_argmin(cost)
    array([[1.]])
    >>> soft_argmin(np.array([[[0.0]], [[1.0]], [[9.0]]]), temperature=0.01).round(6)   # ~ argmin
    array([[0.]])
    """
    cost = check_volume(cost)
    temperature = _positive(temperature, "temperature")
    z = cost.astype(_float(cost)) * (-1 / temperature)              # (D, H, W) logits
    z -= z.max(axis=0, keepdims=True)                               # stable: the largest exponent is 0
    prob = np.exp(z, out=z)
    prob /= prob.sum(axis=0, keepdims=True)
    d = np.arange(cost.shape[0], dtype=prob.dtype)[:, None, None]
    return (prob * d).sum(axis=0)


def subpixel(cost: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Refine integer disparities by the vertex of the parabola through three costs.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        The cost volume that ``disp`` was selected from.
    disp : (H, W) ndarray
        Integer disparities in ``0 .. D - 1`` (as from :func:`wta`), NaN where none.

    Returns
    -------
    disp : (H, W) ndarray, float32 (float64 for a float64 cost)
        ``d + delta``; unchanged at ``d = 0``, ``d = D - 1``, NaN, and where the three
        costs are not strictly convex.

    Notes
    -----
    With ``c-, c0, c+`` the costs at ``d - 1, d, d + 1``, the parabola through them
    has its vertex at ``delta = (c- - c+) / (2 (c- - 2 c0 + c+))``, clipped to
    ``[-0.5, 0.5]`` so that the refined value stays in the winner's pixel.

    References
    ----------
    D. Scharstein and R. Szeliski, "A taxonomy and evaluation of dense
    two-frame stereo correspondence algorithms", IJCV 47, 2002, Sec. 5.

    Examples
    --------
    >>> d = np.arange(4.0)
    >>> cost = ((d - 1.3) ** 2)[:, None, None]                 # a parabola with vertex 1.3
    >>> subpixel(cost, wta(cost))
    array([[1.3]])
    """
    cost = check_volume(cost)
    D, H, W = cost.shape
    disp = check_disp(disp, "disp", shape=(H, W))
    known = np.isfinite(disp)
    bad = known & ((disp != np.round(disp)) | (disp < 0) | (disp > D - 1))
    if bad.any():
        y, x = np.argwhere(bad)[0]
        raise ValueError(f"disp must hold integer disparities in 0..{D - 1} (as from wta) or NaN, "
                         f"got {float(disp[y, x]):g} at (y, x) = ({y}, {x})")
    d = np.where(known, disp, 0).astype(np.intp)[None]              # (1, H, W)
    c_lo, c_0, c_hi = (np.take_along_axis(cost, np.clip(d + k, 0, D - 1), axis=0)[0].astype(_float(cost))
                       for k in (-1, 0, 1))
    curvature = c_lo - 2 * c_0 + c_hi
    inner = known & (d[0] > 0) & (d[0] < D - 1) & (curvature > 0)
    delta = np.divide(c_lo - c_hi, 2 * curvature, out=np.zeros_like(curvature), where=inner)
    return disp.astype(_float(cost)) + np.clip(delta, -0.5, 0.5)


def right_disparity(cost: np.ndarray, *, impl: str = "auto") -> np.ndarray:
    """The right view's disparity from the left view's volume, without a second matching.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Left-view cost: ``cost[d, y, x]`` compares left ``(y, x)`` with right ``(y, x - d)``.
    impl : {"auto", "compiled", "numpy"}
        As :func:`wta`: the NumPy loop over disparities, or a compiled one.

    Returns
    -------
    disp_right : (H, W) float32 ndarray
        ``argmin_d cost[d, y, x' + d]`` for the right pixel ``(y, x')``; hypotheses
        with ``x' + d >= W`` (no left pixel) are left out; ties go to the smallest ``d``.

    Notes
    -----
    The right pixel ``(y, x')`` is seen by the left pixel ``(y, x' + d)`` at
    disparity ``d``, so its costs lie on a diagonal of the left volume
    (Hirschmüller 2008, Sec. 3.4: ``D_mr(y, x') = argmin_d C(d, y, x' + d)``).

    References
    ----------
    H. Hirschmüller, "Stereo processing by semiglobal matching and mutual
    information", IEEE TPAMI 30(2), 2008.

    Examples
    --------
    >>> cost = np.ones((2, 1, 3))
    >>> cost[1, 0, 2] = 0.0                     # left x = 2 matches right x' = 1 at d = 1
    >>> right_disparity(cost)
    array([[0., 1., 0.]], dtype=float32)
    """
    cost = check_volume(cost)
    fast = _compiled_argmin(cost, impl, right=True)
    if fast is not None:
        return fast
    D, H, W = cost.shape
    best = cost[0].copy()                                           # (H, W) lowest cost so far
    arg = np.zeros((H, W), np.float32)
    for d in range(1, min(D, W)):                                   # d >= W: no left pixel at all
        diagonal = cost[d, :, d:]                                   # (H, W - d): right x' = 0 .. W - d - 1
        better = diagonal < best[:, : W - d]
        np.copyto(best[:, : W - d], diagonal, where=better)
        np.copyto(arg[:, : W - d], d, where=better)
    return arg


def lr_check(disp_left: np.ndarray, disp_right: np.ndarray, *, threshold: float = 1.0) -> np.ndarray:
    """Left-right consistency: keep the left disparities that the right view agrees with.

    Parameters
    ----------
    disp_left, disp_right : (H, W) ndarray
        Disparities of the left and of the right view (NaN where none).
    threshold : float
        >= 0; the largest disagreement kept, in pixels.

    Returns
    -------
    disp : (H, W) ndarray, float32 (float64 for a float64 ``disp_left``)
        ``d_L(y, x)`` where ``|d_L(y, x) - d_R(y, x - round(d_L(y, x)))| <= threshold``;
        NaN elsewhere, where the right pixel falls outside the image, or where either is NaN.

    Notes
    -----
    A pixel seen in both views gets the same disparity from both; occluded and
    mismatched pixels usually do not (Hirschmüller 2008, Eq. 16, threshold 1).
    ``round`` is ``np.rint``, halves to even.

    References
    ----------
    H. Hirschmüller, "Stereo processing by semiglobal matching and mutual
    information", IEEE TPAMI 30(2), 2008.

    Examples
    --------
    >>> disp_left = np.array([[0.0, 1.0, 1.0, 3.0]])
    >>> disp_right = np.array([[1.0, 1.0, 1.0, 0.0]])
    >>> lr_check(disp_left, disp_right)         # x = 0: 0 vs 1 ok; x = 3: right x' = 0 says 1
    array([[ 0.,  1.,  1., nan]])
    """
    disp_left = check_disp(disp_left, "disp_left")
    disp_right = check_disp(disp_right, "disp_right", shape=disp_left.shape)
    threshold = _positive(threshold, "threshold", zero=True)
    H, W = disp_left.shape
    dl = disp_left.astype(_float(disp_left))
    xr = np.arange(W) - np.rint(dl)                                 # (H, W) right column, NaN stays NaN
    inside = np.isfinite(xr) & (xr >= 0) & (xr < W)
    xr = np.where(inside, xr, 0).astype(np.intp)
    seen = disp_right[np.arange(H)[:, None], xr]
    with np.errstate(invalid="ignore"):
        keep = inside & (np.abs(dl - seen) <= threshold)
    return np.where(keep, dl, np.nan).astype(dl.dtype)


def remove_speckles(disp: np.ndarray, *, max_size: int = 100, max_diff: float = 2.0) -> np.ndarray:
    """Drop small connected patches of disparity (speckles): likely mismatches.

    Parameters
    ----------
    disp : (H, W) float ndarray
        NaN where there is no estimate.
    max_size : int
        Patches of at most this many pixels become NaN; 0 keeps everything.
    max_diff : float
        4-neighbours whose disparities differ by at most this (px) are in one patch.

    Returns
    -------
    disp : (H, W) ndarray
        A copy with the speckles set to NaN.

    Notes
    -----
    The segmentation of Hirschmüller (2008, Sec. 4.3 "peak filtering") and of
    OpenCV's ``filterSpeckles``: a graph with an edge between 4-neighbours whose
    disparities differ by at most ``max_diff``, its connected components, and every
    component of at most ``max_size`` pixels removed.  Vectorised with SciPy's sparse
    connected components instead of a flood fill; ``tests/test_disparity.py``
    checks it against ``cv2.filterSpeckles``.

    Examples
    --------
    >>> d = np.full((4, 6), 5.0)
    >>> d[1:3, 2:4] = 40.0                          # a 4-pixel island
    >>> np.isnan(remove_speckles(d, max_size=4)).sum()
    np.int64(4)
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    disp = check_disp(disp)
    if isinstance(max_size, bool) or not isinstance(max_size, numbers.Integral) or max_size < 0:
        raise ValueError(f"max_size must be an integer >= 0, got {max_size!r}")
    max_diff = _positive(max_diff, "max_diff", zero=True)
    out = disp.astype(_float(disp), copy=True)
    if max_size == 0:
        return out
    H, W = disp.shape
    known = np.isfinite(out)
    index = np.arange(H * W).reshape(H, W)
    across = known[:, :-1] & known[:, 1:] & (np.abs(out[:, 1:] - out[:, :-1]) <= max_diff)  # (H, W-1)
    down = known[:-1] & known[1:] & (np.abs(out[1:] - out[:-1]) <= max_diff)                # (H-1, W)
    src = np.concatenate([index[:, :-1][across], index[:-1][down]])
    dst = np.concatenate([index[:, 1:][across], index[1:][down]])
    graph = coo_matrix((np.ones(src.size, np.int8), (src, dst)), shape=(H * W, H * W))
    _, label = connected_components(graph, directed=False)
    size = np.bincount(label)[label].reshape(H, W)
    out[known & (size <= max_size)] = np.nan
    return out


def _fill_lines(disp: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill each row of (H, W) ``disp`` where not ``known``: an interior run takes the smaller of
    its two known neighbours, a run at the border the nearest known value; empty rows stay NaN."""
    H, W = disp.shape
    x = np.arange(W)
    before = np.maximum.accumulate(np.where(known, x, -1), axis=1)         # last known at or left of x
    after = np.minimum.accumulate(np.where(known, x, W)[:, ::-1], axis=1)[:, ::-1]   # first at or right
    rows = np.arange(H)[:, None]
    d_before = np.where(before >= 0, disp[rows, np.maximum(before, 0)], np.inf)
    d_after = np.where(after < W, disp[rows, np.minimum(after, W - 1)], np.inf)
    nearest = np.where(before >= 0, d_before, d_after)                    # a border run, or one side
    filled = np.where((before >= 0) & (after < W), np.minimum(d_before, d_after), nearest)
    return np.where(known, disp, np.where(np.isfinite(filled), filled, np.nan))


def fill_holes(disp: np.ndarray) -> np.ndarray:
    """Fill missing disparities by background interpolation, as the KITTI devkit scores a map.

    Parameters
    ----------
    disp : (H, W) ndarray
        Disparity; NaN (or inf) where there is no estimate.

    Returns
    -------
    disp : (H, W) ndarray, float32 (float64 for float64 input)
        No NaN left unless ``disp`` had no estimate at all.

    Notes
    -----
    The order of ``DisparityImage::interpolateBackground`` in the KITTI stereo
    devkit (``io_disp.h``):

    1. in each row, a run of missing pixels between two known ones takes the
       smaller of the two: the farther surface, since holes are mostly occlusions
       of the background;
    2. in the same row, the pixels left of the first known one take its value,
       those right of the last known one take that one's;
    3. then, per column, the rows above the first row with an estimate take its
       value, and the rows below the last one take that one's.

    The devkit leaves an empty row *between* two rows with estimates missing; here
    it takes the smaller of the values above and below, step 1 turned vertical,
    so the result is dense.  The devkit marks a missing value by ``d < 0``; here it
    is NaN or inf.

    References
    ----------
    A. Geiger, P. Lenz and R. Urtasun, "Are we ready for autonomous driving? The
    KITTI vision benchmark suite", CVPR 2012 (stereo devkit, ``io_disp.h``).

    Examples
    --------
    >>> nan = np.nan
    >>> fill_holes(np.array([[nan, 5.0, nan, nan, 2.0, nan],
    ...                      [nan, nan, nan, nan, nan, nan],
    ...                      [1.0, nan, 3.0, 3.0, 3.0, 3.0]]))
    array([[5., 5., 2., 2., 2., 2.],
           [1., 1., 2., 2., 2., 2.],
           [1., 1., 3., 3., 3., 3.]])
    """
    disp = check_disp(disp, "disp")
    out = disp.astype(_float(disp))
    known = np.isfinite(out)
    out = _fill_lines(out, known)                                          # steps 1 and 2
    full_rows = np.broadcast_to(known.any(axis=1), out.T.shape)            # (W, H) rows with estimates
    return np.ascontiguousarray(_fill_lines(out.T, full_rows).T)          # step 3, on the columns


def weighted_median(disp: np.ndarray, guide: np.ndarray, *, radius: int = 9, gamma_c: float = 0.1,
                    gamma_s: float = 9.0, mask: np.ndarray | None = None, step: float = 1.0) -> np.ndarray:
    """Weighted median filter with bilateral weights from a colour guide.

    Parameters
    ----------
    disp : (H, W) ndarray
        Disparity; NaN where none (such pixels give no vote).
    guide : (H, W) or (H, W, 3) ndarray
        The reference image, uint8 or float in [0, 1].
    radius : int
        Window ``(2 radius + 1)^2``; > 0.
    gamma_c, gamma_s : float
        > 0; colour distance (guide in [0, 1]) and spatial distance (pixels) scales.
    mask : (H, W) bool ndarray, optional
        Replace only these pixels (for instance the holes just filled); all by default.
    step : float
        > 0; disparities are rounded to the nearest multiple of ``step`` to be counted.

    Returns
    -------
    disp : (H, W) ndarray, float32 (float64 for float64 input)
        At each replaced pixel, the weighted median (a multiple of ``step``); pixels
        whose window holds no estimate keep their value.

    Notes
    -----
    ``w(p, q) = exp(-|I(p) - I(q)|^2 / gamma_c^2 - |p - q|^2 / gamma_s^2)`` with
    ``|I(p) - I(q)|`` the Euclidean distance of the RGB vectors, and the median the
    smallest bin ``h`` where ``sum_{q: d(q) <= h} w(p, q) >= sum_q w(p, q) / 2``.
    As in Ma et al. (2013), the votes are gathered in a weighted histogram over
    disparity bins (``n_bins x n`` float32 for ``n`` replaced pixels); here it is
    filled by a loop over the window's offsets, each step one vectorised operation
    over all replaced pixels, so the cost grows with ``radius^2``.  Used to clean up
    filled holes and occlusions by Rhemann et al. (2011) and Hosni et al. (2013).

    References
    ----------
    Z. Ma, K. He, Y. Wei, J. Sun and E. Wu, "Constant time weighted median
    filtering for stereo matching and beyond", ICCV 2013.  C. Rhemann et al.,
    "Fast cost-volume filtering for visual correspondence and beyond", CVPR 2011.
    A. Hosni et al., IEEE TPAMI 35(2), 2013.

    Examples
    --------
    >>> disp = np.array([[2.0, 2.0, 7.0, 2.0, 2.0]])             # one outlier
    >>> guide = np.zeros((1, 5), np.uint8)
    >>> weighted_median(disp, guide, radius=2)
    array([[2., 2., 2., 2., 2.]])
    """
    disp = check_disp(disp, "disp")
    guide = as_image(guide, "guide")
    H, W = disp.shape
    if guide.shape[:2] != (H, W):
        raise ValueError(f"guide has size {guide.shape[:2]} but disp has (H, W) = {(H, W)}")
    if isinstance(radius, bool) or not isinstance(radius, numbers.Integral) or radius < 1:
        raise ValueError(f"radius must be a positive integer, got {radius!r}")
    gamma_c, gamma_s = _positive(gamma_c, "gamma_c"), _positive(gamma_s, "gamma_s")
    step = _positive(step, "step")
    target = np.ones((H, W), bool) if mask is None else check_mask(mask, "mask", (H, W))
    out = disp.astype(_float(disp))
    known = np.isfinite(out)
    if not known.any() or not target.any():
        return out
    bins = np.where(known, np.rint(out / step), 0).astype(np.intp)
    lo = bins[known].min()
    bins = np.where(known, bins - lo, -1)                           # -1: no vote
    ty, tx = np.nonzero(target)                                     # (n,) the pixels to replace
    hist = _weighted_histogram(bins, guide, ty, tx, int(radius), gamma_c, gamma_s)
    cum = np.cumsum(hist, axis=0, out=hist)
    total = cum[-1]
    median = np.argmax(cum >= total / 2, axis=0)                    # (n,) first bin past half
    voted = total > 0
    out[ty[voted], tx[voted]] = (median[voted] + lo) * step
    return out


def _weighted_histogram(bins, guide, ty, tx, r: int, gamma_c: float, gamma_s: float) -> np.ndarray:
    """(n_bins, n): ``hist[k, i]`` sums ``w(p_i, q)`` over the window's pixels ``q`` in bin ``k``."""
    pad, Wp = ((r, r), (r, r)), bins.shape[1] + 2 * r
    bins_p = np.pad(bins, pad, constant_values=-1).ravel()          # outside the image: no vote
    planes = [np.pad(guide[:, :, c], pad).ravel() for c in range(guide.shape[2])]
    here = (ty + r) * Wp + (tx + r)                                 # (n,) index in the padded arrays
    guide_here = [plane.take(here) for plane in planes]
    n, n_bins = here.size, int(bins.max()) + 1
    hist = np.zeros(n_bins * n, np.float32)                         # (n_bins * n,) flat
    cols = np.arange(n)
    dist, tmp = np.empty(n, np.float32), np.empty(n, np.float32)
    for oy in range(-r, r + 1):
        for ox in range(-r, r + 1):
            there = here + (oy * Wp + ox)
            dist.fill(0)
            for plane, g in zip(planes, guide_here, strict=True):
                np.subtract(plane.take(there), g, out=tmp)
                dist += tmp * tmp
            spatial = np.float32(np.exp(-(oy**2 + ox**2) / gamma_s**2))
            w = np.exp(dist * np.float32(-1 / gamma_c**2)) * spatial
            b = bins_p.take(there)
            w[b < 0] = 0
            hist[np.maximum(b, 0) * n + cols] += w                  # one bin per pixel: no collisions
    return hist.reshape(n_bins, n)




def disparity_loss(disp: np.ndarray, disp_gt: np.ndarray, max_disp: int) -> float:
    """Mean absolute disparity error over the pixels with a usable ground truth.

    Parameters
    ----------
    disp : (H, W) ndarray
        Predicted disparity.
    disp_gt : (H, W) ndarray
        Ground truth; NaN, infinite, negative or ``>= max_disp`` values mark pixels without one.
    max_disp : int
        > 0; the number D of disparities searched: ``0 <= disp_gt < max_disp`` is valid.

    Returns
    -------
    loss : float
        ``mean over valid pixels of |disp - disp_gt|``; 0.0 where no pixel is valid.

    Notes
    -----
    Twin of :func:`stereo_edu.nn.disparity.disparity_loss`: Eq. 4 of Yu et al.
    (2018), ``L = sum_n |d_n - d_n^gt|``, averaged over the valid pixels instead
    of summed, so that its scale does not depend on the crop size.

    Examples
    --------
    >>> disparity_loss(np.array([[1.0, 2.0, 3.0]]), np.array([[1.5, np.nan, 9.0]]), 4)
    0.5
    """
    disp = check_disp(disp, "disp")
    disp_gt = check_disp(disp_gt, "disp_gt", disp.shape)
    if isinstance(max_disp, bool) or not isinstance(max_disp, numbers.Integral) or max_disp < 1:
        raise ValueError(f"max_disp must be a positive integer, got {max_disp!r}")
    gt = disp_gt.astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt >= 0) & (gt < max_disp)
    if not valid.any():
        return 0.0
    return float(np.abs(disp.astype(np.float64)[valid] - gt[valid]).mean())
