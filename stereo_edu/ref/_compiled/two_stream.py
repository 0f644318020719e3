"""The sum fusion of the two streams as one filter per pixel, compiled (inference only).

:func:`stereo_edu.ref.network.two_stream.pixel_filter` says why: with the sum fusion the guidance-weighted
proposals are one 3x3x3 filter per pixel.  The loops run image rows in parallel and, within a row,
every disparity one after another, so that the row's 27 filter taps (a few kB a row) stay in the
cache while the disparities pass; within a disparity the taps are added one neighbouring cost row at
a time over the whole row, a contiguous multiply-add that the compiler vectorises.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _add_row(acc, src, k0, k1, k2):
    """``acc[x] += k0[x] src[x - 1] + k1[x] src[x] + k2[x] src[x + 1]``, zero outside ``src``; the two
    end columns apart so that the inner loop has no branch (and vectorises)."""
    W = acc.shape[0]
    if W == 1:
        acc[0] += k1[0] * src[0]
        return
    acc[0] += k1[0] * src[0] + k2[0] * src[1]
    for x in range(1, W - 1):
        acc[x] += k0[x] * src[x - 1] + k1[x] * src[x] + k2[x] * src[x + 1]
    acc[W - 1] += k0[W - 1] * src[W - 2] + k1[W - 1] * src[W - 1]


@numba.njit(cache=True, parallel=True, nogil=True, fastmath=True)
def pixel_filter(cost, kernels, bias):
    """``out[d, y, x] = bias[y, x] + sum_abc kernels[a, b, c, y, x] cost[d + a - 1, y + b - 1, x + c - 1]``,
    zero outside ``cost``; ``cost (D, H, W)``, ``kernels (3, 3, 3, H, W)``, ``bias (H, W)``, one dtype.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        The cost to filter; not changed.
    kernels : (3, 3, 3, H, W) ndarray
        Each pixel's 3x3x3 filter over ``(d, y, x)``, in the cost's dtype.
    bias : (H, W) ndarray
        Each pixel's bias, in the cost's dtype.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``cost``
        A new array.
    """
    D, H, W = cost.shape
    out = np.empty_like(cost)
    for y in numba.prange(H):
        for d in range(D):
            acc = out[d, y]
            acc[:] = bias[y]
            for a in range(max(0, 1 - d), min(3, D + 1 - d)):
                for b in range(max(0, 1 - y), min(3, H + 1 - y)):
                    _add_row(acc, cost[d + a - 1, y + b - 1], kernels[a, b, 0, y], kernels[a, b, 1, y],
                             kernels[a, b, 2, y])
    return out
