"""SGM's recursion (:func:`stereo_edu.ref.classical.sgm.sgm`), compiled.

Written once more so that a compiler can keep the working set in registers and
cache: all four forward paths in one pass from the top row down, the four
backward ones in a pass from the bottom up, the two passes on two threads.
Each SGM step depends on the previous pixel of its path, so NumPy must loop in
Python over the scanline positions and pass the volume through memory ten
times per step; compiled, the paths that enter a row from the previous one
update it one disparity plane at a time, vectorised over x, and the horizontal
path runs along a transposed copy of the row, vectorised over d.  (The fused
pass of :mod:`.fused` keeps its rows in that (W, D) layout throughout; its
kernels take the minimum over d on the bit patterns of non-negative costs,
which these, open to any cost volume, cannot.)
"""

from __future__ import annotations

import numba
import numpy as np

#: Order of the eight SGM directions (dy, dx) in the ``p2`` stack the kernels take:
#: the forward pass (top row first) runs the first four, the backward pass the others.
ORDER = ((0, 1), (1, -1), (1, 0), (1, 1), (0, -1), (-1, 1), (-1, 0), (-1, -1))
#: The column step dx of each direction of :data:`ORDER`.
DX = np.array([dx for _, dx in ORDER])

#: No NaN reaches these loops (the public functions check their inputs), which lets the
#: compiler turn ``min`` into vector instructions; additions keep their order.  The inner
#: loops run ``for i in range(n)`` over 1-D views of contiguous rows: a 2-D view has
#: strides the compiler cannot see, and an index that may be negative is wrapped around at
#: every access, so in either case the loop would not vectorise.
_jit = numba.njit(cache=True, nogil=True, fastmath={"nnan", "nsz"})

@_jit
def _step(out, cost, prev, lower, upper, m, p2, p1):
    """Eq. 13 on n values: ``out = cost + min(prev, m + p2, min(lower, upper) + p1) - m``, all (n,)."""
    for i in range(out.size):
        out[i] = cost[i] + min(min(prev[i], m[i] + p2[i]), min(lower[i], upper[i]) + p1[i]) - m[i]


#: Rows per block of a pass: the block's horizontal paths run first, then the others, while
#: the block's cost and sums are still in cache.
ROWS = 8


@_jit
def _horizontal(cost, out, y, p1, p2, forward, lt, ct):
    """The path along x of row ``y``, added into ``out[:, y]``; ``p1`` (H, W) and ``p2`` (H, W) the
    penalties of each pixel.

    ``ct`` and ``lt`` are (W, D + 2) buffers: ``ct[x, d + 1]`` the row's cost, ``lt`` its L_r,
    with infinite guards at ``d = 0`` and ``D + 1`` so that the neighbours ``d - 1`` and
    ``d + 1`` need no test at the ends.  Along x each pixel needs the whole previous one, so
    the loop runs over d, contiguous here, and the row is transposed in and out (190 KB at
    D = 64, W = 741: it stays in cache).
    """
    D, H, W = cost.shape
    for d in range(D):                              # (D, W) -> (W, D)
        cd = cost[d, y]
        for x in range(W):
            ct[x, d + 1] = cd[x]
    x0, x1, step = (0, W, 1) if forward else (W - 1, -1, -1)
    inf = ct[x0, 0]                                 # the guard, in the volume's dtype
    first, cfirst = lt[x0], ct[x0]
    m = inf
    for d in range(1, D + 1):
        first[d] = cfirst[d]
        m = min(m, cfirst[d])
    p1y, p2y = p1[y], p2[y]
    for x in range(x0 + step, x1, step):
        prev, cur, cx = lt[x - step], lt[x], ct[x]
        jump, p1x = m + p2y[x], p1y[x]
        mn = inf
        for d in range(1, D + 1):
            v = cx[d] + min(min(prev[d], jump), min(prev[d - 1], prev[d + 1]) + p1x) - m
            cur[d] = v
            mn = min(mn, v)
        m = mn
    for d in range(D):
        od = out[d, y]
        for x in range(W):
            od[x] += lt[x, d + 1]


@_jit
def _vertical(cost, out, y, prev, cur, m, p1, p2, dx, first):
    """Row ``y`` of a path with dy != 0, added into ``out[:, y]``.

    ``prev``, ``cur`` are (D + 2, W) rows of L_r with infinite guard rows 0 and D + 1;
    ``m`` (W,) holds the minimum over d of ``prev`` on entry and of ``cur`` on return; ``p1`` (H, W)
    and ``p2`` (H, W) the penalties of each pixel.
    """
    D, H, W = cost.shape
    lo, hi = (W, W) if first else (max(dx, 0), W + min(dx, 0))   # pixels whose p - r is inside
    a, b = lo - dx, hi - dx                                     # their p - r
    for d in range(D):
        cd, od = cost[d, y], cur[d + 1]
        od[:lo] = cd[:lo]                           # a path starts where p - r is outside
        od[hi:] = cd[hi:]
        _step(od[lo:hi], cd[lo:hi], prev[d + 1, a:b], prev[d, a:b], prev[d + 2, a:b], m[a:b],
              p2[y, lo:hi], p1[y, lo:hi])
    m[:] = cur[1]
    for d in range(D):
        od, acc = cur[d + 1], out[d, y]
        for x in range(W):
            m[x] = min(m[x], od[x])
            acc[x] += od[x]


@_jit
def _pass(cost, out, use, p1, p2, backward):
    """Sum of four paths' L_r into ``out`` (written here): ORDER[0:4] top down, ORDER[4:8] bottom up.

    Blocks of ROWS rows, in the pass's order: the block's horizontal paths first, then the
    three others row by row, while the block's cost and sums are still in cache.
    """
    D, H, W = cost.shape
    k0 = 4 if backward else 0
    lt = np.full((W, D + 2), np.inf, cost.dtype)
    ct = np.full((W, D + 2), np.inf, cost.dtype)
    rows = np.full((2, 3, D + 2, W), np.inf, cost.dtype)
    m = np.empty((3, W), cost.dtype)
    n_blocks = (H + ROWS - 1) // ROWS
    i = 0
    for b in range(n_blocks):
        y0 = (n_blocks - 1 - b if backward else b) * ROWS
        for d in range(D):
            for y in range(y0, min(y0 + ROWS, H)):
                od = out[d, y]
                for x in range(W):
                    od[x] = 0
        if use[k0]:
            for y in range(y0, min(y0 + ROWS, H)):
                _horizontal(cost, out, y, p1, p2[k0], not backward, lt, ct)
        ys = range(min(y0 + ROWS, H) - 1, y0 - 1, -1) if backward else range(y0, min(y0 + ROWS, H))
        for y in ys:
            prev, cur = rows[i % 2], rows[1 - i % 2]
            for j in range(3):
                k = k0 + 1 + j
                if use[k]:
                    _vertical(cost, out, y, prev[j], cur[j], m[j], p1, p2[k], DX[k], i == 0)
            i += 1


@numba.njit(cache=True, parallel=True, nogil=True)
def sgm8(cost, use, p1, p2, scale):
    """``scale * sum_r L_r`` over the directions of ORDER that ``use`` (8,) marks; ``p1`` (H, W),
    ``p2`` (8, H, W).

    Parameters
    ----------
    cost : (D, H, W) float32 or float64 ndarray
        Contiguous, without NaN; not changed.
    use : (8,) bool ndarray
        Which directions of :data:`ORDER` to run.
    p1 : (H, W) ndarray
        The penalty of a 1 px change into each pixel, in the cost's dtype.
    p2 : (8, H, W) ndarray
        The penalty of a larger change, per direction of :data:`ORDER` and pixel, in the
        cost's dtype.
    scale : float
        The factor of the sum (``1 / number of paths``), in the cost's dtype.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``cost``
        A new array.
    """
    D, H, W = cost.shape
    total, backward = np.empty_like(cost), np.empty_like(cost)
    for h in numba.prange(2):
        if h == 0:
            _pass(cost, total, use, p1, p2, False)
        else:
            _pass(cost, backward, use, p1, p2, True)
    for y in numba.prange(H):
        for d in range(D):
            t, u = total[d, y], backward[d, y]
            for x in range(W):
                t[x] = (t[x] + u[x]) * scale
    return total


def penalty_array(penalty) -> np.ndarray:
    """A checked penalty as :func:`p2_row` reads it: a number as a (1, 1) float64 array, which
    broadcasts as NumPy would, a map as its (H, W) float64 self (one compiled version for both)."""
    return np.full((1, 1), penalty) if np.ndim(penalty) == 0 else np.ascontiguousarray(penalty, np.float64)


@_jit
def p2_row(grey, y, k, p1, p2, adaptive, out):
    """Row ``y`` of the P2 map of direction ``ORDER[k]`` into ``out`` (W,): ``max(p1, p2)``, or if
    ``adaptive`` ``max(p1, p2 / max(1, |grey(p) - grey(p - r)|))`` from (H, W) float64 ``grey``, in
    float64 as :func:`stereo_edu.ref.classical.sgm._p2_maps` computes it (``max(p1, p2)`` where
    ``p - r`` is outside), ``p1`` and ``p2`` read at ``p``.

    Parameters
    ----------
    grey : (H, W) float64 ndarray
        Grey levels 0..255 of the left view (:func:`stereo_edu.ref.classical.sgm.grey_levels`).
    y : int
        The row.
    k : int
        The direction, an index of :data:`ORDER`.
    p1, p2 : (1, 1) or (H, W) float64 ndarray
        SGM's penalties (P2's base) as :func:`penalty_array` makes them: one value for every
        pixel, or one per pixel.
    adaptive : bool
        Lower P2 across intensity edges; else ``max(p1, p2)`` everywhere.
    out : (W,) float ndarray
        Written in place, in its own dtype.
    """
    H, W = grey.shape
    dy, dx = ORDER[k]
    row1, row2 = p1[y] if p1.shape[0] > 1 else p1[0], p2[y] if p2.shape[0] > 1 else p2[0]
    map1, map2 = p1.shape[1] > 1, p2.shape[1] > 1
    for x in range(W):
        diff = 1.0
        if adaptive and 0 <= y - dy < H and 0 <= x - dx < W:
            diff = abs(grey[y, x] - grey[y - dy, x - dx])
        out[x] = max(row1[x if map1 else 0], row2[x if map2 else 0] / max(diff, 1.0))


@numba.njit(cache=True, parallel=True, nogil=True)
def _p2_maps(grey, p1, p2, use, out):
    """``out[k]`` (8, H, W): :func:`p2_row` of every row, adaptive for the directions ``use`` marks;
    ``p1``, ``p2`` as :func:`penalty_array` makes them."""
    n, H, W = out.shape
    for y in numba.prange(H):
        for k in range(n):
            p2_row(grey, y, k, p1, p2, use[k], out[k, y])


def p2_stack(grey, dirs, p1, p2, shape, dtype) -> np.ndarray:
    """(8, H, W) P2 of each direction of ORDER: ``max(p1, p2)`` everywhere, or with ``grey``
    (:func:`stereo_edu.ref.classical.sgm.grey_levels`) the adaptive P2 on the directions ``dirs``.

    Parameters
    ----------
    grey : (H, W) float64 ndarray or None
        Grey levels 0..255 of the left view, for the adaptive P2; None for a constant P2.
    dirs : sequence of (dy, dx)
        The directions that run (:func:`stereo_edu.ref.classical.sgm.check_paths`); the others get
        ``max(p1, p2)``.
    p1, p2 : float or (H, W) float64 ndarray
        SGM's checked penalties (:func:`stereo_edu.ref.classical.sgm.check_penalties`): numbers,
        or maps of one per pixel.
    shape : (int, int)
        ``(H, W)``.
    dtype : numpy dtype
        The cost's dtype.

    Returns
    -------
    p2 : (8, H, W) ndarray of ``dtype``
    """
    out = np.empty((len(ORDER), *shape), dtype)
    if grey is None:
        out[:] = np.maximum(p1, p2)                 # two numbers: p2, which is >= p1
    else:
        _p2_maps(grey, penalty_array(p1), penalty_array(p2), np.array([r in dirs for r in ORDER]), out)
    return out


def sgm(cost: np.ndarray, dirs, p1, p2: np.ndarray) -> np.ndarray:
    """``(1 / n) sum_r L_r`` over the ``n`` directions ``dirs`` of the caller's checked float32 or
    float64 ``cost`` (D, H, W), with :func:`p2_stack`'s ``p2`` (8, H, W) in the cost's dtype.

    Parameters
    ----------
    cost : (D, H, W) float32 or float64 ndarray
        Checked matching cost; lower is better.
    dirs : sequence of (dy, dx)
        The directions of :data:`ORDER` to run.
    p1 : float or (H, W) ndarray
        The penalty of a 1 px change: one for every pixel, or a map of one per pixel.
    p2 : (8, H, W) ndarray
        :func:`p2_stack` in the cost's dtype.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``cost``
        The aggregated cost, a new array.
    """
    use = np.array([r in dirs for r in ORDER])
    dtype = cost.dtype.type
    p1 = np.ascontiguousarray(np.broadcast_to(np.asarray(p1, dtype), cost.shape[1:]))     # (H, W)
    return sgm8(np.ascontiguousarray(cost), use, p1, p2, dtype(1 / len(dirs)))
