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


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _read_row(row, phases, d, y):
    """Row ``(d, y)`` of the cost whose eight phases ``phases`` holds (:func:`phase_filter`), into ``row``."""
    src = phases[(d + 1) // 2, (y + 1) // 2]                       # (e_W, 8)
    p = ((d % 2) * 2 + y % 2) * 2                                  # the even x's phase; the odd's is p + 1
    W = row.shape[0]
    for i in range(W // 2):
        row[2 * i] = src[i, p]
        row[2 * i + 1] = src[i + 1, p + 1]
    if W % 2:
        row[W - 1] = src[W // 2, p]


@numba.njit(cache=True, parallel=True, nogil=True, fastmath=True)
def phase_filter(phases, D, H, W, kernels, bias):
    """:func:`pixel_filter` of the ``(D, H, W)`` cost whose eight phases ``phases (e_D, e_H, e_W, 8)`` holds:
    ``cost[d, y, x] = phases[(d + 1) // 2, (y + 1) // 2, (x + 1) // 2, ((d % 2) 2 + y % 2) 2 + x % 2]``.

    The cost is never made: each image row keeps the three cost rows around it of the three
    disparities around the one it filters, read from the phases as the disparities pass.

    Parameters
    ----------
    phases : (e_D, e_H, e_W, 8) float ndarray
        ``e_D >= D // 2 + 1``, and so on.
    D, H, W : int
        The cost's size.
    kernels : (3, 3, 3, H, W) ndarray
        As :func:`pixel_filter` takes them, in the dtype of ``phases``.
    bias : (H, W) ndarray

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``phases``
    """
    out = np.empty((D, H, W), phases.dtype)
    for y in numba.prange(H):
        rows = np.empty((3, 3, W), phases.dtype)                   # [d % 3, y + b - 1]
        for d in range(D):
            for dd in range(0 if d == 0 else d + 1, min(d + 2, D)):  # the disparities new to this one
                for b in range(max(0, 1 - y), min(3, H + 1 - y)):
                    _read_row(rows[dd % 3, b], phases, dd, y + b - 1)
            acc = out[d, y]
            acc[:] = bias[y]
            for a in range(max(0, 1 - d), min(3, D + 1 - d)):
                for b in range(max(0, 1 - y), min(3, H + 1 - y)):
                    _add_row(acc, rows[(d + a - 1) % 3, b], kernels[a, b, 0, y], kernels[a, b, 1, y],
                             kernels[a, b, 2, y])
    return out
