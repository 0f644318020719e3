"""Mei et al.'s scanline optimisation (:func:`stereo_edu.ref.classical.scanline.scanline`), compiled.

The same recursion in the same order of additions, so that it equals the NumPy reference to the
bit: the paths along rows run one row per thread, each row's disparities in a (W, D + 2) buffer
(contiguous in d, as each step needs all of the previous pixel's); the paths along columns run
one block of columns per thread, a row of the block at a time, contiguous in x.
"""

from __future__ import annotations

import numba
import numpy as np

#: Columns a thread takes at once on the paths along columns.
BLOCK = 32


@numba.njit(cache=True, parallel=True, nogil=True, fastmath={"nnan", "nsz"})
def _along_rows(cost, out, left, right, k, dx, p1s, p2s):
    D, H, W = cost.shape
    for y in numba.prange(H):
        ct = np.empty((W, D), cost.dtype)                      # the row's cost, (W, D)
        for d in range(D):
            for x in range(W):
                ct[x, d] = cost[d, y, x]
        lt = np.full((W, D + 2), np.inf, cost.dtype)          # L_r of the row, guards at 0 and D + 1
        p1, p2 = np.empty(D, cost.dtype), np.empty(D, cost.dtype)
        x0, x1 = (0, W) if dx > 0 else (W - 1, -1)
        m = lt[0, 0]
        for d in range(D):
            lt[x0, d + 1] = ct[x0, d]
            m = min(m, ct[x0, d])
        el, er = left[k, y], right[k, y]
        for x in range(x0 + dx, x1, dx):
            for d in range(D):                                 # right's step into x - d, padded by D
                n = el[x] + er[x - d + D]
                p1[d], p2[d] = p1s[n], p2s[n]
            prev, cur, cx = lt[x - dx], lt[x], ct[x]
            mn = lt[0, 0]
            for d in range(D):
                v = cx[d] + min(min(prev[d + 1], m + p2[d]), min(prev[d], prev[d + 2]) + p1[d]) - m
                cur[d + 1] = v
                mn = min(mn, v)
            m = mn
        for d in range(D):
            od = out[d, y]
            for x in range(W):
                od[x] += lt[x, d + 1]


@numba.njit(cache=True, parallel=True, nogil=True, fastmath={"nnan", "nsz"})
def _along_columns(cost, out, left, right, k, dy, p1s, p2s):
    D, H, W = cost.shape
    for b in numba.prange((W + BLOCK - 1) // BLOCK):
        a, e = b * BLOCK, min(b * BLOCK + BLOCK, W)
        n_x = e - a
        prev = np.full((D + 2, n_x), np.inf, cost.dtype)
        cur = np.full((D + 2, n_x), np.inf, cost.dtype)
        m = np.full(n_x, np.inf, cost.dtype)
        mn = np.empty(n_x, cost.dtype)
        p1, p2 = np.empty(n_x, cost.dtype), np.empty(n_x, cost.dtype)
        y0, y1 = (0, H) if dy > 0 else (H - 1, -1)
        for d in range(D):
            c, pd, od = cost[d, y0, a:e], prev[d + 1], out[d, y0, a:e]
            for i in range(n_x):
                pd[i] = c[i]
                m[i] = min(m[i], c[i])
                od[i] += c[i]
        for y in range(y0 + dy, y1, dy):
            mn[:] = np.inf
            el = left[k, y, a:e]
            for d in range(D):
                er = right[k, y, a - d + D:e - d + D]          # right's step into x - d, padded by D
                for i in range(n_x):
                    n = el[i] + er[i]
                    p1[i], p2[i] = p1s[n], p2s[n]
                c, od, cd = cost[d, y, a:e], out[d, y, a:e], cur[d + 1]
                pl, pc, pu = prev[d], prev[d + 1], prev[d + 2]
                for i in range(n_x):
                    v = c[i] + min(min(pc[i], m[i] + p2[i]), min(pl[i], pu[i]) + p1[i]) - m[i]
                    cd[i] = v
                    mn[i] = min(mn[i], v)
                    od[i] += v
            prev, cur = cur, prev
            m, mn = mn, m


def scanline(cost: np.ndarray, left: np.ndarray, right: np.ndarray, p1s: np.ndarray,
             p2s: np.ndarray) -> np.ndarray:
    """``(1 / 4) sum_r L_r`` over :data:`~stereo_edu.ref.classical.scanline.SCANLINE_DIRECTIONS`.

    Parameters
    ----------
    cost : (D, H, W) float32 or float64 ndarray
        Checked, contiguous, without NaN; not changed.
    left : (4, H, W) uint8 ndarray
        1 where the left image's colour step into the pixel along each of the four paths reaches
        ``tau_so``, else 0.
    right : (4, H, D + W) uint8 ndarray
        The same of the right image at ``x - D`` (``right[k, y, x - d + D]`` is its step into
        ``(y, x - d)``), 0 where ``x - D < 0``.
    p1s, p2s : (3,) ndarray of the cost's dtype
        The penalties when 0, 1 or 2 of the two steps are edges.

    Returns
    -------
    cost : (D, H, W) ndarray, the cost's dtype
        A new array.
    """
    out = np.zeros_like(cost)
    _along_rows(cost, out, left, right, 0, 1, p1s, p2s)
    _along_rows(cost, out, left, right, 1, -1, p1s, p2s)
    _along_columns(cost, out, left, right, 2, 1, p1s, p2s)
    _along_columns(cost, out, left, right, 3, -1, p1s, p2s)
    out *= cost.dtype.type(0.25)
    return out
