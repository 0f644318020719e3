"""The census and AD volumes of :mod:`stereo_edu.ref.cost`, compiled.

Row by row on all threads, with the arithmetic of the NumPy twins in the same
order, so that the results are equal to the bit.
"""

from __future__ import annotations

import numba
import numpy as np

_M1, _M2, _M4 = np.uint64(0x5555555555555555), np.uint64(0x3333333333333333), np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)
_ONE, _TWO, _FOUR, _56 = np.uint64(1), np.uint64(2), np.uint64(4), np.uint64(56)


@numba.njit(cache=True, nogil=True)
def popcount(v):
    """Set bits of a uint64 (the SWAR count; LLVM turns it into one popcnt)."""
    v = v - ((v >> _ONE) & _M1)
    v = (v & _M2) + ((v >> _TWO) & _M2)
    v = (v + (v >> _FOUR)) & _M4
    return (v * _H01) >> _56


@numba.njit(cache=True, nogil=True)
def _hamming_row(words_left, words_right, d, table, out):
    """``out[x] = table[Hamming(left[x], right[x - d])]`` for x >= d, on one row's (W, n_words) words."""
    W, n_words = words_left.shape
    o, a, b = out[d:], words_left[d:], words_right[: W - d]
    for i in range(W - d):
        count = np.uint64(0)
        for k in range(n_words):
            count += popcount(a[i, k] ^ b[i, k])
        o[i] = table[count]


@numba.njit(cache=True, nogil=True)
def _ad_row(left_planes, right_planes, y, d, inv_channels, out):
    """``out[x] = mean_c |left[c, y, x] - right[c, y, x - d]|`` for x >= d: the channels added in
    order, then the sum scaled by ``inv_channels``, as :func:`stereo_edu.ref.cost.ad_volume` does."""
    C, H, W = left_planes.shape
    o, n = out[d:], W - d
    lp, rp = left_planes[0, y, d:], right_planes[0, y, :n]
    for i in range(n):
        o[i] = abs(lp[i] - rp[i])
    for c in range(1, C):
        lp, rp = left_planes[c, y, d:], right_planes[c, y, :n]
        for i in range(n):
            o[i] += abs(lp[i] - rp[i])
    for i in range(n):
        o[i] *= inv_channels


@numba.njit(cache=True, parallel=True, nogil=True)
def census_cost(words_left, words_right, out, table):
    """Fill ``out[d, y, x]`` (x >= d) with ``table[Hamming(left[y, x], right[y, x - d])]``.

    ``words_*`` (H, W, n_words) uint64 census strings; ``out`` (D, H, W), prefilled with the
    invalid cost; ``table`` (n_bits + 1,) in ``out``'s dtype: ``k / n_bits`` as
    :func:`stereo_edu.ref.cost.census_volume` rounds it, so the result equals NumPy's to the bit.

    Parameters
    ----------
    words_left, words_right : (H, W, n_words) uint64 ndarray
        Census strings of the two views.
    out : (D, H, W) float ndarray
        Written in place for x >= d; the columns x < d are left as they are.
    table : (n_bits + 1,) ndarray
        The cost of each Hamming distance, in ``out``'s dtype.
    """
    D, H, W = out.shape
    for y in numba.prange(H):
        for d in range(D):
            _hamming_row(words_left[y], words_right[y], d, table, out[d, y])


@numba.njit(cache=True, parallel=True, nogil=True)
def ad_cost(left_planes, right_planes, out, inv_channels):
    """Fill ``out[d, y, x]`` (x >= d) with the mean over channels of ``|left - right(x - d)|``,
    ``*_planes`` (C, H, W), equal to :func:`stereo_edu.ref.cost.ad_volume` to the bit.

    Parameters
    ----------
    left_planes, right_planes : (C, H, W) float ndarray
        The two views, channels first, contiguous.
    out : (D, H, W) float ndarray
        Written in place for x >= d; the columns x < d are left as they are.
    inv_channels : float
        ``1 / C`` in ``out``'s dtype.
    """
    D, H, W = out.shape
    for y in numba.prange(H):
        for d in range(D):
            _ad_row(left_planes, right_planes, y, d, inv_channels, out[d, y])


@numba.njit(cache=True, parallel=True, nogil=True)
def census_words(padded, offsets, out):
    """Fill ``out (n, H, W, n_words)`` (zeroed) with the census bits of the centres of ``padded``.

    ``padded`` (n, H + 2 ry, W + 2 rx): grey images with ``ry`` rows and ``rx`` columns of +inf
    around them;
    ``offsets`` (n_bits, 2): the window's (dy, dx), bit k of word k // 64 for offset k.  The
    same comparisons as :func:`stereo_edu.ref.cost.census_words`, so the same bits.

    Parameters
    ----------
    padded : (n, H + 2 ry, W + 2 rx) float ndarray
        The n grey images, each padded by ry rows and rx columns of +inf.
    offsets : (n_bits, 2) int64 ndarray
        The window's ``(dy, dx)``, in bit order.
    out : (n, H, W, n_words) uint64 ndarray
        Zeroed; the bits are OR-ed into it in place.
    """
    n, H, W, _ = out.shape
    ry, rx = (padded.shape[1] - H) // 2, (padded.shape[2] - W) // 2
    for t in numba.prange(n * H):
        i, y = t // H, t % H
        centre, o = padded[i, ry + y, rx: rx + W], out[i, y]
        for k in range(offsets.shape[0]):
            row = padded[i, ry + y + offsets[k, 0], rx + offsets[k, 1]: rx + offsets[k, 1] + W]
            bit = np.uint64(1) << np.uint64(k % 64)
            word = k // 64
            for x in range(W):
                if row[x] < centre[x]:
                    o[x, word] |= bit


@numba.njit(cache=True, parallel=True, nogil=True)
def ad_census_first(words_left, words_right, left_planes, right_planes, rho_census, inv_channels,
                    ad_factor, cost, exponent, y0):
    """Rows ``y0 .. y0 + n - 1`` of the (D, H, W) ``cost`` for an (D, n, W) ``exponent`` block.

    For x >= d: ``cost`` <- the census term ``rho_census[Hamming]``, ``exponent`` <- the AD
    term's ``-AD / lambda_AD`` (the AD of :func:`ad_cost` times ``ad_factor``); for x < d both
    hold 0.

    Parameters
    ----------
    words_left, words_right : (H, W, n_words) uint64 ndarray
        Census strings of the two views.
    left_planes, right_planes : (C, H, W) float32 ndarray
        The two views, channels first.
    rho_census : (n_bits + 1,) float32 ndarray
        The census term of each Hamming distance, ``rho`` already applied.
    inv_channels : float32
        ``1 / C``.
    ad_factor : float32
        ``-1 / lambda_AD``.
    cost : (D, H, W) float32 ndarray
        Its rows ``y0 .. y0 + n - 1`` are written in place.
    exponent : (D, n, W) float32 ndarray
        The block the AD term's exponent is written to, in place.
    y0 : int
        The first row of the block.
    """
    D, H, W = cost.shape
    for r in numba.prange(exponent.shape[1]):
        y = y0 + r
        for d in range(D):
            c, e = cost[d, y], exponent[d, r]
            for i in range(d):
                c[i] = 0
                e[i] = 0
            _hamming_row(words_left[y], words_right[y], d, rho_census, c)
            _ad_row(left_planes, right_planes, y, d, inv_channels, e)
            for i in range(d, W):
                e[i] *= ad_factor


@numba.njit(cache=True, parallel=True, nogil=True)
def ad_census_second(cost, exp_ad, scale, invalid, y0):
    """Rows ``y0 ..`` of ``cost`` <- ``min((cost + (1 - exp_ad)) * scale, 1)`` for x >= d, ``invalid``
    for x < d; ``exp_ad`` the (D, n, W) block of those rows.

    Parameters
    ----------
    cost : (D, H, W) float32 ndarray
        The census term from :func:`ad_census_first`; its rows ``y0 .. y0 + n - 1`` are
        overwritten in place.
    exp_ad : (D, n, W) float32 ndarray
        ``exp`` of the AD term's exponent for those rows.
    scale : float32
        The factor that maps the sum to [0, 1] (:func:`stereo_edu.ref.cost.ad_census_scale`).
    invalid : float32
        The cost where ``x - d < 0``.
    y0 : int
        The first row of the block.
    """
    D, H, W = cost.shape
    one = np.float32(1)
    for r in numba.prange(exp_ad.shape[1]):
        for d in range(D):
            c, e = cost[d, y0 + r], exp_ad[d, r]
            for i in range(d):
                c[i] = invalid
            for i in range(d, W):
                c[i] = min((c[i] + (one - e[i])) * scale, one)
