"""Compiled loops (Numba) behind the ``impl="compiled"`` paths of :mod:`stereo_edu.ref`.

:func:`sgm` is the recursion of :func:`stereo_edu.ref.sgm.sgm`, written once
more so that a compiler can keep the working set in registers and cache: all
four forward paths in one pass from the top row down, the four backward ones
in a pass from the bottom up, the two passes on two threads.  :func:`census_cost`
and :func:`ad_cost` fill the census and AD volumes row by row on all threads,
with the arithmetic of their NumPy twins in the same order.  :func:`argmin_d`
is winner-take-all for either view (:func:`stereo_edu.ref.disparity.wta`,
:func:`~stereo_edu.ref.disparity.right_disparity`) in one pass over the
volume, row by row on all threads.  The tests hold each equal to its NumPy
twin.  :mod:`stereo_edu.ref.sgm` imports this
module only when the compiled path runs, so ``import stereo_edu`` compiles
nothing; the first call compiles (a few seconds) and caches the machine code
on disk (``__pycache__``), so later processes start at once.

Why Numba (a dependency, where the rest of :mod:`stereo_edu.ref` is NumPy):
each SGM step depends on the previous pixel of its path, so NumPy must loop in
Python over the scanline positions and pass the volume through memory ten
times per step; compiled, the whole line's update stays in registers.
"""

from __future__ import annotations

import numba
import numpy as np

#: Order of the eight SGM directions (dy, dx) in the ``p2`` stack the kernels take:
#: the forward pass (top row first) runs the first four, the backward pass the others.
ORDER = ((0, 1), (1, -1), (1, 0), (1, 1), (0, -1), (-1, 1), (-1, 0), (-1, -1))
_DX = np.array([dx for _, dx in ORDER])

#: No NaN reaches these loops (the public functions check their inputs), which lets the
#: compiler turn ``min`` into vector instructions; additions keep their order.  Every inner
#: loop runs ``for i in range(n)`` over 1-D views cut beforehand: with an index that may be
#: negative, Numba wraps it around at every access and the loop does not vectorise.
_jit = numba.njit(cache=True, nogil=True, fastmath={"nnan", "nsz"})


@_jit
def _step(out, cost, prev, lower, upper, m, p2, p1):
    """Eq. 13 on n values: ``out = cost + min(prev, m + p2, min(lower, upper) + p1) - m``."""
    for i in range(out.size):
        out[i] = cost[i] + min(min(prev[i], m[i] + p2[i]), min(lower[i], upper[i]) + p1) - m[i]


#: Rows whose horizontal paths run side by side, one per vector lane: along x each pixel
#: needs the whole previous one, so a single row would leave the vector units waiting.
ROWS = 8


@_jit
def _horizontal(cost, out, y0, p1, p2, forward, lh, tmp, m, mn, jump):
    """The path along x of rows ``y0 .. y0 + ROWS - 1`` (those inside), added into ``out``.

    ``lh`` and ``tmp`` are (W, D + 2, ROWS) buffers: ``tmp[x, d + 1, r]`` the cost of row
    ``y0 + r``, ``lh`` its L_r, with infinite guards at ``d = 0`` and ``D + 1`` so that
    the neighbours ``d - 1`` and ``d + 1`` need no test at the ends; ``m``, ``mn`` and
    ``jump`` are (ROWS,) scratch.
    """
    D, H, W = cost.shape
    R = min(ROWS, H - y0)
    for d in range(D):                              # (D, R, W) -> (W, D, R)
        for r in range(R):
            cd = cost[d, y0 + r]
            for x in range(W):
                tmp[x, d + 1, r] = cd[x]
    x0, x1, step = (0, W, 1) if forward else (W - 1, -1, -1)
    lh[x0] = tmp[x0]
    inf = tmp[x0, 0, 0]                             # the guard, in the volume's dtype
    m[:] = inf
    for d in range(D):
        cd = tmp[x0, d + 1]
        for r in range(ROWS):
            m[r] = min(m[r], cd[r])
    for x in range(x0 + step, x1, step):
        prev, cur, cx = lh[x - step], lh[x], tmp[x]
        for r in range(R):
            jump[r] = m[r] + p2[y0 + r, x]
        mn[:] = inf
        for d in range(1, D + 1):
            same, lower, upper, cd, od = prev[d], prev[d - 1], prev[d + 1], cx[d], cur[d]
            for r in range(ROWS):
                v = cd[r] + min(min(same[r], jump[r]), min(lower[r], upper[r]) + p1) - m[r]
                od[r] = v
                mn[r] = min(mn[r], v)
        m[:] = mn
    for d in range(D):
        for r in range(R):
            od = out[d, y0 + r]
            for x in range(W):
                od[x] += lh[x, d + 1, r]


@_jit
def _vertical(cost, out, y, prev, cur, m, p1, p2, dx, first):
    """Row ``y`` of a path with dy != 0, added into ``out[:, y]``.

    ``prev``, ``cur`` are (D + 2, W) rows of L_r with infinite guard rows 0 and D + 1;
    ``m`` (W,) holds the minimum over d of ``prev`` on entry and of ``cur`` on return.
    """
    D, H, W = cost.shape
    lo, hi = (W, W) if first else (max(dx, 0), W + min(dx, 0))   # pixels whose p - r is inside
    a, b = lo - dx, hi - dx                                     # their p - r
    for d in range(D):
        cd, od = cost[d, y], cur[d + 1]
        od[:lo] = cd[:lo]                           # a path starts where p - r is outside
        od[hi:] = cd[hi:]
        _step(od[lo:hi], cd[lo:hi], prev[d + 1, a:b], prev[d, a:b], prev[d + 2, a:b], m[a:b],
              p2[y, lo:hi], p1)
    m[:] = cur[1]
    for d in range(D):
        od, acc = cur[d + 1], out[d, y]
        for x in range(W):
            m[x] = min(m[x], od[x])
            acc[x] += od[x]


@_jit
def _pass(cost, out, use, p1, p2, backward):
    """Sum of four paths' L_r into ``out`` (zeroed here): ORDER[0:4] top down, ORDER[4:8] bottom up.

    Blocks of ROWS rows, in the pass's order: the block's horizontal paths first, then the
    three others row by row, while the block's cost and sums are still in cache.
    """
    D, H, W = cost.shape
    k0 = 4 if backward else 0
    lh = np.full((W, D + 2, ROWS), np.inf, cost.dtype)
    tmp = np.full((W, D + 2, ROWS), np.inf, cost.dtype)
    tmp[:, 1:D + 1] = 0                             # rows past the image stay finite
    scratch = np.empty((3, ROWS), cost.dtype)
    rows = np.full((2, 3, D + 2, W), np.inf, cost.dtype)
    m = np.empty((3, W), cost.dtype)
    n_blocks = (H + ROWS - 1) // ROWS
    i = 0
    for b in range(n_blocks):
        y0 = (n_blocks - 1 - b if backward else b) * ROWS
        for y in range(y0, min(y0 + ROWS, H)):
            for d in range(D):
                out[d, y] = 0
        if use[k0]:
            _horizontal(cost, out, y0, p1, p2[k0], not backward, lh, tmp, scratch[0], scratch[1], scratch[2])
        ys = range(min(y0 + ROWS, H) - 1, y0 - 1, -1) if backward else range(y0, min(y0 + ROWS, H))
        for y in ys:
            prev, cur = rows[i % 2], rows[1 - i % 2]
            for j in range(3):
                k = k0 + 1 + j
                if use[k]:
                    _vertical(cost, out, y, prev[j], cur[j], m[j], p1, p2[k], _DX[k], i == 0)
            i += 1


@numba.njit(cache=True, parallel=True, nogil=True)
def sgm8(cost, use, p1, p2):
    """``sum_r L_r`` over the directions of ORDER that ``use`` (8,) marks; ``p2`` (8, H, W)."""
    halves = np.empty((2,) + cost.shape, cost.dtype)
    for h in numba.prange(2):
        _pass(cost, halves[h], use, p1, p2, h == 1)
    return halves[0] + halves[1]


def sgm(cost: np.ndarray, dirs, p1: float, p2maps: dict) -> np.ndarray:
    """``sum_r L_r`` over ``dirs``: the caller's checked C-contiguous float32/float64 ``cost`` (D, H, W).

    ``p2maps`` maps a direction to its (H, W) P2 map, and None to the scalar P2 of the others.
    """
    D, H, W = cost.shape
    p2 = np.empty((len(ORDER), H, W), cost.dtype)
    for k, r in enumerate(ORDER):
        p2[k] = p2maps.get(r, p2maps[None])
    use = np.array([r in dirs for r in ORDER])
    return sgm8(np.ascontiguousarray(cost), use, cost.dtype.type(p1), p2)


@numba.njit(cache=True, parallel=True, nogil=True)
def argmin_d(cost, right):
    """(H, W) float32: ``argmin_d cost[d, y, x]`` (left view), or ``argmin_d cost[d, y, x' + d]``
    over ``x' + d < W`` (``right``); ties go to the smallest d, as ``np.argmin`` and the NumPy twins.
    """
    D, H, W = cost.shape
    out = np.zeros((H, W), np.float32)
    for y in numba.prange(H):
        best = cost[0, y].copy()
        arg = out[y]
        for d in range(1, D):
            n = W - d if right else W
            src = cost[d, y, d:] if right else cost[d, y]
            b, a = best[:n], arg[:n]
            df = np.float32(d)
            for i in range(n):
                if src[i] < b[i]:
                    b[i] = src[i]
                    a[i] = df
    return out


_M1, _M2, _M4 = np.uint64(0x5555555555555555), np.uint64(0x3333333333333333), np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)
_ONE, _TWO, _FOUR, _56 = np.uint64(1), np.uint64(2), np.uint64(4), np.uint64(56)


@numba.njit(cache=True, nogil=True)
def _popcount(v):
    """Set bits of a uint64 (the SWAR count; LLVM turns it into one popcnt)."""
    v = v - ((v >> _ONE) & _M1)
    v = (v & _M2) + ((v >> _TWO) & _M2)
    v = (v + (v >> _FOUR)) & _M4
    return (v * _H01) >> _56


@numba.njit(cache=True, parallel=True, nogil=True)
def census_cost(words_left, words_right, out, n_bits):
    """Fill ``out[d, y, x]`` (x >= d) with ``Hamming(left[y, x], right[y, x - d]) / n_bits``.

    ``words_*`` (H, W, n_words) uint64 census strings; ``out`` (D, H, W), prefilled with the
    invalid cost; ``n_bits`` a float.  The count divided in float64 and stored in a float32
    ``out`` rounds as one float32 division would (53 >= 2 * 24 + 2 bits), so the result equals
    NumPy's to the bit.
    """
    D, H, W = out.shape
    n_words = words_left.shape[2]
    for y in numba.prange(H):
        wl, wr = words_left[y], words_right[y]
        for d in range(D):
            o = out[d, y, d:]
            a, b = wl[d:], wr[: W - d]
            for i in range(W - d):
                count = np.uint64(0)
                for k in range(n_words):
                    count += _popcount(a[i, k] ^ b[i, k])
                o[i] = np.float64(count) / n_bits


@numba.njit(cache=True, parallel=True, nogil=True)
def ad_cost(left_planes, right_planes, out, inv_channels):
    """Fill ``out[d, y, x]`` (x >= d) with the mean over channels of ``|left - right(x - d)|``.

    ``*_planes`` (C, H, W); the channels are added in order and the sum then scaled by
    ``inv_channels``, as :func:`stereo_edu.ref.cost._ad` does, so the result equals it to the bit.
    """
    C, H, W = left_planes.shape
    D = out.shape[0]
    for y in numba.prange(H):
        for d in range(D):
            o = out[d, y, d:]
            n = W - d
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
def census_words(padded, offsets, out):
    """Fill ``out (H, W, n_words)`` (zeroed) with the census bits of the centre of ``padded``.

    ``padded`` (H + 2r, W + 2r): the grey image with ``r`` rows and columns of +inf around it;
    ``offsets`` (n_bits, 2): the window's (dy, dx), bit k of word k // 64 for offset k.  The
    same comparisons as :func:`stereo_edu.ref.cost._census_words`, so the same bits.
    """
    H, W, _ = out.shape
    r = (padded.shape[0] - H) // 2
    for y in numba.prange(H):
        centre = padded[r + y, r: r + W]
        for k in range(offsets.shape[0]):
            row = padded[r + y + offsets[k, 0], r + offsets[k, 1]: r + offsets[k, 1] + W]
            bit = np.uint64(1) << np.uint64(k % 64)
            word = k // 64
            o = out[y]
            for x in range(W):
                if row[x] < centre[x]:
                    o[x, word] |= bit
