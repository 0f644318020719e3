"""The learned windows on SGM's volume, compiled, in the (H, W, D) layout of the fused pass.

:func:`stereo_edu.ref.classical.fused.ad_census_sgm_volume` leaves SGM's aggregated cost in the (H, W, D)
layout where each pixel's D costs are contiguous; OpenCV's box filter takes that as an image of
D channels.  The two passes here stay in it: each proposal's confidence (best cost and margin,
:func:`stereo_edu.ref.network.windows.confidence`), then the guidance-weighted sum of the proposals with
both views' winner-take-all and the subpixel offset of :mod:`.fused`, row by row, so that the
fused volume is never written.  The classical-cost networks (``census+two-stream``) keep the
(D, H, W) layout of their cost, whose compiled boxes and guided filters are the fastest there:
:func:`confidence_dhw` and :func:`fuse_soft_argmin_dhw` are the same two passes in it, the second
read by the local soft-argmin those networks end with.
"""

from __future__ import annotations

import numba
import numpy as np

from .disparity import local_soft_argmin_row
from .fused import wta_row

_jit = numba.njit(cache=True, nogil=True, fastmath={"nnan", "nsz"})


@numba.njit(cache=True, parallel=True, nogil=True)
def confidence_hwd(proposals, margin_scale):
    """``(2 G, H, W)`` float32: each proposal's ``min_d P`` and ``margin_scale * (m2 - m1)``, ``m2`` the
    lowest cost at least 2 hypotheses from the (first) arg-min, 0 where there is none; ``proposals``
    ``(G, H, W, D)``."""
    G, H, W, D = proposals.shape
    out = np.zeros((2 * G, H, W), np.float32)
    for y in numba.prange(H):
        for g in range(G):
            for x in range(W):
                p = proposals[g, y, x]
                best, arg = p[0], 0
                for d in range(1, D):
                    if p[d] < best:
                        best, arg = p[d], d
                second = np.inf
                for d in range(D):
                    if abs(d - arg) >= 2 and p[d] < second:
                        second = p[d]
                out[g, y, x] = best
                if second < np.inf:
                    out[G + g, y, x] = margin_scale * (second - best)
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def confidence_dhw(proposals, margin_scale):
    """:func:`confidence_hwd` of ``proposals``, a (G, D, H, W) array or a tuple of G (D, H, W) ones, in one
    read of each: down the hypotheses of an image row, the inner loop along x.

    The margin's ``m2`` (the lowest cost at least 2 hypotheses from the first arg-min) is kept as the
    scan goes: where a hypothesis ``d`` becomes the best, ``m2`` is the minimum up to ``d - 2``, which
    a running minimum two hypotheses behind holds; where it does not, it enters ``m2`` if it lies 2 or
    more past the best.  The same minima as two passes take, so the same numbers.
    """
    G = len(proposals)
    D, H, W = proposals[0].shape
    out = np.zeros((2 * G, H, W), np.float32)
    for y in numba.prange(H):
        best, second = np.empty(W, np.float32), np.empty(W, np.float32)
        lag1, lag2 = np.empty(W, np.float32), np.empty(W, np.float32)   # minima up to d - 1, d - 2
        arg = np.empty(W, np.int64)
        for g in range(G):
            P = proposals[g]
            best[:] = P[0, y]
            lag1[:] = P[0, y]
            lag2[:] = np.inf
            second[:] = np.inf
            arg[:] = 0
            for d in range(1, D):
                row = P[d, y]
                for x in range(W):
                    c = row[x]
                    if c < best[x]:                     # strictly: ties keep the first
                        best[x], arg[x], second[x] = c, d, lag2[x]
                    elif d - arg[x] >= 2 and c < second[x]:
                        second[x] = c
                    lag2[x] = lag1[x]
                    if c < lag1[x]:
                        lag1[x] = c
            for x in range(W):
                out[g, y, x] = best[x]
                if second[x] < np.inf:
                    out[G + g, y, x] = (second[x] - best[x]) * margin_scale
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def fuse_soft_argmin_dhw(proposals, weights, scale, radius):
    """The local soft-argmin (``radius``) of ``scale * sum_g weights[g] * P_g``: each row's sum made in a
    (D, W) scratch, one proposal after another, and read there, so that no fused volume is written.

    Parameters
    ----------
    proposals : (G, D, H, W) float32 ndarray, or a tuple of G (D, H, W) ones
    weights : (G, H, W) float32 ndarray
        The guidance's weight of each proposal at each pixel.
    scale : float32
        The factor of the weighted sum.
    radius : int
        Of the local soft-argmin (:func:`.disparity.local_soft_argmin_row`).

    Returns
    -------
    disp : (H, W) float32 ndarray
    """
    G = len(proposals)
    D, H, W = proposals[0].shape
    out = np.empty((H, W), np.float32)
    for y in numba.prange(H):
        acc = np.empty((D, W), np.float32)
        for d in range(D):
            a, p, w = acc[d], proposals[0][d, y], weights[0, y]
            for x in range(W):
                a[x] = p[x] * w[x]
            for g in range(1, G):
                p, w = proposals[g][d, y], weights[g, y]
                for x in range(W):
                    a[x] += p[x] * w[x]
            for x in range(W):
                a[x] *= scale
        local_soft_argmin_row(acc, radius, out[y])
    return out


@numba.njit(cache=True, parallel=True, nogil=True)
def fuse_wta_hwd(proposals, weights, scale, fit):
    """Both views' winners and the left one's subpixel offsets of ``scale * sum_g weights[g] * P_g``.

    ``proposals`` ``(G, H, W, D)`` float32, ``weights`` ``(G, H, W)`` float32; ``fit`` as
    :data:`.fused.FITS`.  Each row's sum is made in a (W, D) scratch and read there by
    :func:`.fused.wta_row`, so no fused volume is written.

    Parameters
    ----------
    proposals : (G, H, W, D) float32 ndarray
        The proposals, hypotheses last.
    weights : (G, H, W) float32 ndarray
        The guidance's weight of each proposal at each pixel.
    scale : float32
        The factor of the weighted sum.
    fit : int
        A code of :data:`.fused.FITS` (0: no subpixel offset).

    Returns
    -------
    disp_l, disp_r, offset : (H, W) float32 ndarray
        The left and the right view's winners, and the left view's subpixel offsets (zeros
        where ``fit`` is 0).
    """
    G, H, W, D = proposals.shape
    disp_l, disp_r = np.zeros((H, W), np.float32), np.zeros((H, W), np.float32)
    offset = np.zeros((H, W), np.float32)
    for y in numba.prange(H):
        acc, zero = np.zeros((W, D), np.float32), np.zeros((W, D), np.float32)
        s, best_r, arg_r = np.empty(D, np.float32), np.empty(W, np.float32), np.empty(W, np.int32)
        for g in range(G):
            for x in range(W):
                w = weights[g, y, x]
                for d in range(D):
                    acc[x, d] += w * proposals[g, y, x, d]
        wta_row(acc, zero, scale, y, s, best_r, arg_r, disp_l, disp_r, offset, fit, False)
    return disp_l, disp_r, offset


@numba.njit(cache=True, parallel=True, nogil=True)
def slant_rows_hwd(rows, dys, shifts, out):
    """``out[y, x, d]`` = the mean over ``k`` of ``rows[y + dys[k], x, d + shifts[k]]``, over the ``k`` whose
    row and hypothesis lie inside: the vertical half of :func:`stereo_edu.ref.network.windows.slant`, whose
    row means ``rows`` (H, W, D) are taken before.

    Parameters
    ----------
    rows : (H, W, D) float32 ndarray
        The cost's means along each row of the window.
    dys, shifts : (n,) int64 ndarray
        The window's row offsets and the disparity shift of each
        (:func:`stereo_edu.ref.network.windows.slant_shifts`).
    out : (H, W, D) float32 ndarray
        Written in place.
    """
    H, W, D = rows.shape
    for y in numba.prange(H):
        count = np.zeros(D, np.float32)
        for x in range(W):
            out[y, x, :] = 0
        for k in range(len(dys)):
            yy, s = y + dys[k], shifts[k]
            if yy < 0 or yy >= H:
                continue
            d0, d1 = max(0, -s), min(D, D - s)
            for d in range(d0, d1):
                count[d] += 1
            for x in range(W):
                for d in range(d0, d1):
                    out[y, x, d] += rows[yy, x, d + s]
        for d in range(D):
            count[d] = 1 / count[d]
        for x in range(W):
            for d in range(D):
                out[y, x, d] *= count[d]
