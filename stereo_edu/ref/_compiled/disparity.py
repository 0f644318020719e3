"""Winner-take-all and the map refinements of :mod:`stereo_edu.ref.disparity`, compiled."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _argmin_step(src, best, arg, d):
    """Where ``src < best`` (strictly: ties keep the smaller d), ``best <- src`` and ``arg <- d``."""
    df = np.float32(d)
    for i in range(src.size):
        if src[i] < best[i]:
            best[i] = src[i]
            arg[i] = df


@numba.njit(cache=True, parallel=True, nogil=True)
def argmin_d(cost, left, right):
    """(H, W) float32 maps, (0, 0) where not asked for: ``argmin_d cost[d, y, x]`` (``left``), and
    ``argmin_d cost[d, y, x' + d]`` over ``x' + d < W`` (``right``); ties go to the smallest d,
    as ``np.argmin`` and the NumPy twins.  Both views from one read of each row of the volume.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Contiguous; lower is better.
    left : bool
        Make the left view's map.
    right : bool
        Make the right view's map.

    Returns
    -------
    disp_left, disp_right : (H, W) float32 ndarray
        Integer disparities; an empty ``(0, 0)`` array for a view not asked for.
    """
    D, H, W = cost.shape
    out_left = np.zeros((H, W) if left else (0, 0), np.float32)
    out_right = np.zeros((H, W) if right else (0, 0), np.float32)
    for y in numba.prange(H):
        best_left, best_right = cost[0, y].copy(), cost[0, y].copy()
        for d in range(1, D):
            if left:
                _argmin_step(cost[d, y], best_left, out_left[y], d)
            if right and d < W:
                _argmin_step(cost[d, y, d:], best_right[: W - d], out_right[y, : W - d], d)
    return out_left, out_right


@numba.njit(cache=True, nogil=True)
def speckles(disp, max_size, max_diff):
    """(H, W) bool: the known pixels of ``disp`` whose 4-connected patch has at most ``max_size`` pixels.

    Neighbours are connected where both are known (finite) and differ by at most ``max_diff``,
    the graph of :func:`stereo_edu.ref.refine.remove_speckles`; each patch is found by a
    breadth-first flood fill whose queue is one array of pixel indices.

    Parameters
    ----------
    disp : (H, W) float ndarray
        Disparity; NaN (or inf) where there is no estimate.
    max_size : int
        The largest patch, in pixels, that is marked.
    max_diff : float
        In ``disp``'s dtype: the largest difference between two connected neighbours, in pixels.

    Returns
    -------
    drop : (H, W) bool ndarray
        True on the pixels of the patches of at most ``max_size`` pixels.
    """
    H, W = disp.shape
    seen = np.zeros((H, W), np.bool_)
    drop = np.zeros((H, W), np.bool_)
    queue = np.empty(H * W, np.int64)
    for y0 in range(H):
        for x0 in range(W):
            if seen[y0, x0] or not np.isfinite(disp[y0, x0]):
                continue
            seen[y0, x0] = True
            queue[0] = y0 * W + x0
            head, tail = 0, 1
            while head < tail:
                y, x = divmod(queue[head], W)
                head += 1
                v = disp[y, x]
                for ny, nx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
                    if 0 <= ny < H and 0 <= nx < W and not seen[ny, nx]:
                        u = disp[ny, nx]
                        if np.isfinite(u) and abs(u - v) <= max_diff:
                            seen[ny, nx] = True
                            queue[tail] = ny * W + nx
                            tail += 1
            if tail <= max_size:
                for k in range(tail):
                    y, x = divmod(queue[k], W)
                    drop[y, x] = True
    return drop


@numba.njit(cache=True, parallel=True, nogil=True)
def fill_lines(disp, known):
    """Each row of (H, W) ``disp`` filled where not ``known`` (a copy), as ``refine._fill_lines``:
    an interior run takes the smaller of its two known neighbours, a border run the nearest
    known value; a row without a known pixel becomes all NaN.
    """
    H, W = disp.shape
    out = np.empty_like(disp)
    for y in numba.prange(H):
        row, ok, o = disp[y], known[y], out[y]
        last = -1
        for x in range(W):
            if ok[x]:
                o[x] = row[x]
                fill = row[x] if last < 0 else min(row[last], row[x])
                for k in range(last + 1, x):
                    o[k] = fill
                last = x
        end = np.nan if last < 0 else row[last]
        for k in range(last + 1, W):
            o[k] = end
    return out


#: Cephes' ``expf``: ``exp(x) = 2^k e^r`` with ``k = round(x / ln 2)``, ``r = x - k ln 2`` (ln 2 in two
#: parts, so that ``r`` is exact) and a degree-7 polynomial for ``e^r`` on ``|r| <= ln(2) / 2``:
#: within 1 ulp of the correctly rounded value (NumPy's own float32 exp: within 2).  Below
#: ``2^-126`` the result is a subnormal, as NumPy's: ``2^k`` is applied as ``2^(k + 24) 2^-24``.
_LOG2E = np.float32(1.44269504088896341)
_LN2_HI, _LN2_LO = np.float32(0.693359375), np.float32(-2.12194440e-4)
_P = tuple(np.float32(v) for v in (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2,
                                   1.6666665459e-1, 5.0000001201e-1))
_EXP_MIN = np.float32(-103.97)       # below: under half the smallest subnormal, 0
_TINY = np.float32(2.0**-24)


@numba.njit(cache=True, nogil=True)
def _exp(x, out, powers, n):
    """``out[:n] = exp(x[:n])`` for float32 ``x <= 0``, in loops that vectorise (a call to ``exp``
    per value does not); ``powers`` (n,) int32 scratch holds the bits of ``2^k``."""
    scale = powers.view(np.float32)
    for i in range(n):
        v = max(x[i], _EXP_MIN)
        k = np.floor(v * _LOG2E + np.float32(0.5))
        r = (v - k * _LN2_HI) - k * _LN2_LO
        p = ((((_P[0] * r + _P[1]) * r + _P[2]) * r + _P[3]) * r + _P[4]) * r + _P[5]
        out[i] = p * (r * r) + r + np.float32(1)
        ki = np.int32(k)
        powers[i] = (ki + np.int32(24 if ki < -126 else 0) + np.int32(127)) << np.int32(23)
    for i in range(n):
        k = np.floor(max(x[i], _EXP_MIN) * _LOG2E + np.float32(0.5))      # as above
        e = out[i] * scale[i]
        e = e * _TINY if k < np.float32(-126) else e
        out[i] = e if x[i] >= _EXP_MIN else np.float32(0)


@numba.njit(cache=True, nogil=True)
def _votes(bins, planes, y, x, r, spatial, colour_factor, exponent, powers, weight, vote):
    """The window of the pixel whose window corner is ``(y, x)`` in the padded arrays, offset by
    offset in raster order: ``vote`` (k^2,) its bins, ``weight`` (k^2,) ``exp(colour_factor
    |I(p) - I(q)|^2) * spatial``; ``exponent``, ``powers`` (k^2,) scratch.  Indices unsigned and
    no slices: a slice costs an atomic reference count, more than its row's arithmetic, and a
    signed index a wrap-around test at every read.
    """
    C = planes.shape[0]
    k = 2 * r + 1
    for oy in range(k):
        yy, row = np.uint64(y + oy), oy * k
        for ox in range(k):
            vote[row + ox] = bins[yy, np.uint64(x + ox)]
        if C == 3:                                  # one loop for the three channels
            c0, c1, c2 = planes[0, y + r, x + r], planes[1, y + r, x + r], planes[2, y + r, x + r]
            for ox in range(k):
                xx = np.uint64(x + ox)
                t0, t1, t2 = planes[0, yy, xx] - c0, planes[1, yy, xx] - c1, planes[2, yy, xx] - c2
                exponent[row + ox] = (t0 * t0 + t1 * t1) + t2 * t2
        else:
            for ox in range(k):
                exponent[row + ox] = 0
            for c in range(C):
                centre = planes[c, y + r, x + r]
                for ox in range(k):
                    t = planes[c, yy, np.uint64(x + ox)] - centre
                    exponent[row + ox] += t * t
    for o in range(k * k):
        exponent[o] *= colour_factor
    _exp(exponent, weight, powers, k * k)
    for o in range(k * k):
        weight[o] *= spatial[o]


@numba.njit(cache=True, nogil=True)
def _median_bin(hist):
    """The first bin whose cumulative weight reaches half the total; -1 for an empty histogram."""
    total = np.float32(0)
    for b in range(hist.size):
        total += hist[b]
    half, cum = total / np.float32(2), np.float32(0)
    if total > 0:
        for b in range(hist.size):
            cum += hist[b]
            if cum >= half:
                return b
    return -1


#: Pixels whose histograms are filled side by side: a window's votes often fall into one bin,
#: and each vote's addition waits for the previous one; four independent pixels keep four such
#: chains in flight.  Each pixel's votes are still added in raster order.
LANES = 4


@numba.njit(cache=True, parallel=True, nogil=True)
def weighted_median(bins, planes, ty, tx, r, spatial, colour_factor, n_bins):
    """(n,) int64: the weighted-median bin of each pixel ``(ty, tx)``, -1 where no pixel votes.

    ``bins`` (H + 2r, W + 2r) the disparity bins padded with -1 (no vote), ``planes`` (C, H + 2r,
    W + 2r) the guide padded with 0, ``spatial`` (2r + 1, 2r + 1) float32 the spatial weights,
    ``colour_factor`` ``-1 / gamma_c^2``.  The votes of the window are added into the histogram
    offset by offset, row by row, as :func:`stereo_edu.ref.refine._weighted_histogram` adds
    them; the weights come first, through :func:`_exp` (not NumPy's exp, so a weight may
    differ in its last bit).

    Parameters
    ----------
    bins : (H + 2r, W + 2r) int ndarray
        Each pixel's disparity bin, ``0 .. n_bins - 1``; -1 (no vote) where unknown and in the
        padding.
    planes : (C, H + 2r, W + 2r) float ndarray
        The guide, channels first, padded with 0.
    ty, tx : (n,) int ndarray
        The pixels to filter, in the unpadded image's coordinates.
    r : int
        The window's radius.
    spatial : (2r + 1, 2r + 1) float32 ndarray
        The spatial weight of each window offset.
    colour_factor : float32
        ``-1 / gamma_c^2``.
    n_bins : int
        The number of disparity bins.

    Returns
    -------
    median : (n,) int64 ndarray
        The bin of each pixel's weighted median; -1 where no pixel of its window votes.
    """
    n = ty.size
    k2 = (2 * r + 1) ** 2
    spatial = spatial.ravel()
    chunk = 256
    out = np.empty(n, np.int64)
    for c0 in numba.prange((n + chunk - 1) // chunk):
        hist = np.empty((LANES, n_bins), np.float32)
        exponent, powers = np.empty(k2, np.float32), np.empty(k2, np.int32)
        weight, vote = np.empty((LANES, k2), np.float32), np.empty((LANES, k2), np.int64)
        for i0 in range(c0 * chunk, min(n, (c0 + 1) * chunk), LANES):
            lanes = min(LANES, n - i0)
            hist[:] = 0
            vote[:] = -1                                  # missing lanes vote nowhere
            for j in range(lanes):
                _votes(bins, planes, ty[i0 + j], tx[i0 + j], r, spatial, colour_factor, exponent, powers,
                       weight[j], vote[j])
            for o in range(k2):
                for j in range(LANES):                    # unrolled: four independent chains
                    b = vote[j, o]
                    if b >= 0:
                        hist[j, b] += weight[j, o]
            for j in range(lanes):
                out[i0 + j] = _median_bin(hist[j])
    return out


@numba.njit(cache=True, nogil=True)
def local_soft_argmin_row(rows, radius, out):
    """``out[x]``: the soft-argmin over the ``2 radius + 1`` hypotheses around the first arg-min of
    column ``x`` of ``rows``, in float64 sums.

    Parameters
    ----------
    rows : (D, W) float ndarray
        One image row's costs, hypotheses first (a view of a (D, H, W) volume, or a scratch row).
    radius : int
        Hypotheses on either side of the arg-min.
    out : (W,) ndarray
        Written in place.
    """
    D, W = rows.shape
    best = rows[0].copy()
    arg = np.zeros(W, np.float32)
    for d in range(1, D):
        _argmin_step(rows[d], best, arg, d)
    for x in range(W):
        centre = int(arg[x])
        lo, hi = max(centre - radius, 0), min(centre + radius + 1, D)
        total, moment = 0.0, 0.0
        for d in range(lo, hi):
            p = np.exp(np.float64(best[x]) - np.float64(rows[d, x]))            # the largest is exp(0)
            total += p
            moment += p * d
        out[x] = moment / total


@numba.njit(cache=True, parallel=True, nogil=True)
def local_soft_argmin(cost, radius):
    """``(H, W)`` of the cost's dtype: soft-argmin over the ``2 radius + 1`` hypotheses around the
    first arg-min of each pixel, in float64 sums; one pass over the volume for the arg-min (row by
    row, the inner loop along x) and ``2 radius + 1`` reads a pixel for the softmax."""
    D, H, W = cost.shape
    out = np.empty((H, W), cost.dtype)
    for y in numba.prange(H):
        local_soft_argmin_row(cost[:, y], radius, out[y])
    return out
