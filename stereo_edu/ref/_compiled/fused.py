"""AD-Census, SGM and winner-take-all of both views in one compiled pass.

The kernels of :mod:`stereo_edu.ref.classical.fused`.

The stages of the best classical pipeline, run one by one, hand each other
(D, H, W) float32 volumes of 90 MiB on Motorcycle: the cost, then four paths'
sums per half of SGM, then their total, which winner-take-all reads once more.
Here every row lives in a (W, D) layout, where the D costs of a pixel are
contiguous (as in OpenCV's SGBM), and the two halves of SGM run on two threads,
the forward one from the top row down and the backward one from the bottom up.
Each computes its rows' costs itself, from the census words and the 8-bit
images through one table, runs its four paths along them, and stores their sum
until the two meet in the middle row.  Past it, each row's other half is
already stored, so the row's total and both views' argmin are taken at once:
one volume of storage where the stages use four, and no pass over a total.
The SGM arithmetic is that of :mod:`.sgm`, in the same order, so on the same
cost the disparities are equal to the bit (the tests hold them so).
"""

from __future__ import annotations

import numba
import numpy as np

from .cost import popcount
from .sgm import DX, p2_row

#: As in :mod:`.sgm`: no NaN reaches these loops; ``min`` may become vector instructions.
_jit = numba.njit(cache=True, nogil=True, fastmath={"nnan", "nsz"})


@_jit
def _row_inputs(words, image, y, wt, it, reverse):
    """Row ``y`` of (H, W, n_words) census ``words`` and (H, W, C) uint8 ``image`` into (n_words, W)
    ``wt`` and (C, W) int16 ``it``, reversed along x if ``reverse`` (then ``t[W - 1 - x'] = row[x']``,
    so that ``row[x - d]`` is ``t[W - 1 - x + d]``, a read forward in d)."""
    H, W, n_words = words.shape
    C = image.shape[2]
    for x in range(W):
        xt = W - 1 - x if reverse else x
        for k in range(n_words):
            wt[k, xt] = words[y, x, k]
        for c in range(C):
            it[c, xt] = image[y, x, c]


@_jit
def _cost_row(wl, wr, il, ir, table, invalid, mean_outside, hamming, total, out):
    """``out[x, d]`` (W, D): AD-Census of one row, ``invalid`` where ``x < d`` (with ``mean_outside``,
    the mean of ``out[x, 0 .. x]`` there, summed in that order: :func:`stereo_edu.ref.cost.outside_mean`).

    ``wl`` (n_words, W) and ``il`` (C, W) hold the left row, ``wr`` and ``ir`` the right one
    reversed (:func:`_row_inputs`); the Hamming distance ``h`` and the AD sum ``s = sum_c |l - r|``
    are integers, and the cost is ``table[h, s]``; ``hamming``, ``total`` (D,) int16 scratch.
    The right row is read at ``start + d``, unsigned: a signed index may be negative for all
    the compiler knows, and wrapping it around at every read would cost more than the work.
    """
    W, D = out.shape
    n_words, C = wl.shape[0], il.shape[0]
    flat, stride = table.ravel(), table.shape[1]
    for x in range(W):
        n, start = min(D, x + 1), np.uint64(W - 1 - x)
        a = wl[0, x]
        for d in range(n):
            hamming[d] = np.int16(popcount(a ^ wr[0, start + np.uint64(d)]))
        for k in range(1, n_words):
            a = wl[k, x]
            for d in range(n):
                hamming[d] += np.int16(popcount(a ^ wr[k, start + np.uint64(d)]))
        if C == 3:                                  # colour: the three channels in one loop
            a0, a1, a2 = il[0, x], il[1, x], il[2, x]
            for d in range(n):
                j = start + np.uint64(d)
                total[d] = abs(a0 - ir[0, j]) + abs(a1 - ir[1, j]) + abs(a2 - ir[2, j])
        else:                                       # grey (images have 1 or 3 channels)
            a = il[0, x]
            for d in range(n):
                total[d] = abs(a - ir[0, start + np.uint64(d)])
        for d in range(n):
            out[x, d] = flat[np.int32(hamming[d]) * stride + np.int32(total[d])]
        fill = invalid
        if mean_outside and n < D:
            acc = np.float32(0)
            for d in range(n):
                acc += out[x, d]
            fill = acc / np.float32(n)
        for d in range(n, D):
            out[x, d] = fill


#: The loops below index whole 2-D arrays, never slices: taking a view is cheap, but its reference
#: count is an atomic operation, which at every pixel costs more than the pixel's arithmetic.

@_jit
def _step(c, x, prev, xp, cur, jump, p1, m, acc, add):
    """Eq. 13 at pixel ``x`` of a row: ``cur[x, d + 1] = c[x, d] + min(prev[xp, d + 1], jump,
    min(prev[xp, d], prev[xp, d + 2]) + p1) - m``, rows of ``prev``, ``cur`` with guards at both
    ends; the values added into ``acc[x]`` (or written, if not ``add``)."""
    if add:
        for d in range(c.shape[1]):
            v = c[x, d] + min(min(prev[xp, d + 1], jump), min(prev[xp, d], prev[xp, d + 2]) + p1) - m
            cur[x, d + 1] = v
            acc[x, d] += v
    else:
        for d in range(c.shape[1]):
            v = c[x, d] + min(min(prev[xp, d + 1], jump), min(prev[xp, d], prev[xp, d + 2]) + p1) - m
            cur[x, d + 1] = v
            acc[x, d] = v


@_jit
def _start(c, x, cur, acc, add):
    """``cur[x, d + 1] = c[x, d]``: a path starts at pixel x; added into ``acc[x]`` as by :func:`_step`."""
    for d in range(c.shape[1]):
        cur[x, d + 1] = c[x, d]
        acc[x, d] = acc[x, d] + c[x, d] if add else c[x, d]


@_jit
def _min_at(bits, x):
    """Minimum over row ``x`` of (W, D + 2) ``bits``: non-negative float32 seen as int32, which order
    them alike (a float min reduction does not vectorise, an integer one does)."""
    mn = bits[x, 0]
    for d in range(1, bits.shape[1]):
        mn = min(mn, bits[x, d])
    return mn


@_jit
def _horizontal(cost, L, p2row, p1row, forward, acc, add, scratch):
    """The path along the row (W, D) ``cost``: ``L`` (W, D + 2) with infinite guard columns;
    ``acc`` (W, D) gets L_r added (or assigned, if not ``add``); ``p2row``, ``p1row`` (W,) the row's
    penalties.  ``scratch`` (1,) float32."""
    W, D = cost.shape
    bits, mb = L.view(np.int32), scratch.view(np.int32)
    x0, x1, step = (0, W, 1) if forward else (W - 1, -1, -1)
    _start(cost, x0, L, acc, add)
    mb[0] = _min_at(bits, x0)
    for x in range(x0 + step, x1, step):
        m = scratch[0]
        _step(cost, x, L, x - step, L, m + p2row[x], p1row[x], m, acc, add)
        mb[0] = _min_at(bits, x)


@_jit
def _vertical(cost, prev, cur, m_prev, m_cur, p2row, p1row, dx, first, acc, add):
    """A path entering the row from ``(y - dy, x - dx)``: ``prev``, ``cur`` (W, D + 2) its L_r on the
    previous and this row (infinite guard columns), ``m_prev``, ``m_cur`` (W,) their minima over d;
    ``p2row``, ``p1row`` (W,) the row's penalties."""
    W, D = cost.shape
    bits, m_bits = cur.view(np.int32), m_cur.view(np.int32)
    for x in range(W):
        xp = x - dx
        if first or xp < 0 or xp >= W:              # a path starts where p - r is outside
            _start(cost, x, cur, acc, add)
        else:
            m = m_prev[xp]
            _step(cost, x, prev, xp, cur, m + p2row[x], p1row[x], m, acc, add)
        m_bits[x] = _min_at(bits, x)


#: ``fit`` codes of :func:`sgm_wta`: none, or the curves of :func:`stereo_edu.ref.disparity.subpixel`.
FITS = {None: 0, "parabola": 1, "equiangular": 2}


@_jit
def _vertex(c_lo, c_0, c_hi, fit):
    """The subpixel offset of :func:`stereo_edu.ref.disparity.subpixel`, in its float32 arithmetic."""
    two, half = np.float32(2), np.float32(0.5)
    curvature = c_lo - two * c_0 + c_hi
    if not curvature > 0:
        return np.float32(0)
    denominator = two * curvature if fit == 1 else two * (max(c_lo, c_hi) - c_0)
    return min(max((c_lo - c_hi) / denominator, -half), half)


@_jit
def wta_row(acc, other, scale, y, s, best_r, arg_r, disp_l, disp_r, offset, fit, keep):
    """Row ``y`` of both views' argmin of ``(acc + other) * scale``: the two halves' sums of a row.

    ``s`` (D,) float32, ``best_r`` (W,) float32, ``arg_r`` (W,) int32 scratch; ties go to the
    smallest d, as ``np.argmin``.  The sums are non-negative, so their int32 bit patterns order
    them alike and the minimum over d is an integer reduction, which vectorises.  With ``fit``
    (:data:`FITS`), ``offset[y, x]`` gets the subpixel offset of the left view's winner: the
    vertex of that curve through its neighbours' sums.  With ``keep`` the row's total goes back
    into ``other`` (the stored row), so that the whole aggregated volume is left in the store.

    Parameters
    ----------
    acc : (W, D) float32 ndarray
        This pass's sum of its paths on row ``y``.
    other : (W, D) float32 ndarray
        The other pass's sum on that row (its row of the store); overwritten with the total
        where ``keep``.
    scale : float32
        The factor of the total (``1 / number of paths``).
    y : int
        The row.
    s : (D,) float32 ndarray
        Scratch.
    best_r : (W,) float32 ndarray
        Scratch.
    arg_r : (W,) int32 ndarray
        Scratch.
    disp_l, disp_r : (H, W) float32 ndarray
        Their row ``y`` gets the left and the right view's winners.
    offset : (H, W) float32 ndarray
        Its row ``y`` gets the subpixel offsets where ``fit`` is not 0 (pixels whose winner is
        0 or D - 1 are left as they are).
    fit : int
        A code of :data:`FITS`.
    keep : bool
        Write the row's total into ``other``.
    """
    W, D = acc.shape
    bits = s.view(np.int32)
    best_r[:] = np.inf                              # the right view, reversed along x:
    arg_r[:] = 0                                    # [W - 1 - x'] for the right pixel x'
    for x in range(W):
        for d in range(D):
            s[d] = (acc[x, d] + other[x, d]) * scale
        if keep:
            other[x, :] = s
        mn = bits[0]
        for d in range(1, D):
            mn = min(mn, bits[d])
        for d in range(D):                          # the first minimum
            if bits[d] == mn:
                disp_l[y, x] = d
                if fit != 0 and 0 < d < D - 1:
                    offset[y, x] = _vertex(s[d - 1], s[d], s[d + 1], fit)
                break
        start = np.uint64(W - 1 - x)                # right pixel x - d is [start + d]
        for d in range(min(D, x + 1)):
            j = start + np.uint64(d)
            v, b = s[d], best_r[j]
            arg_r[j] = np.int32(d) if v < b else arg_r[j]           # strictly: ties keep the smaller d
            best_r[j] = min(v, b)
    for x in range(W):
        disp_r[y, x] = arg_r[W - 1 - x]


@_jit
def _pass(words_l, words_r, image_l, image_r, table, invalid, mean_outside, use, p1, p2, grey, adaptive,
          backward, i0, i1, rows, m, store, scale, disp_l, disp_r, offset, fit, keep):
    """Steps ``i0 .. i1 - 1`` of a pass (step i at row ``i``, or ``H - 1 - i`` for the backward one):
    the sum of four paths' L_r, ORDER[0:4] top down or ORDER[4:8] bottom up.

    ``rows`` (2, 3, W, D + 2) and ``m`` (2, 3, W) carry the vertical paths from one call to the
    next.  ``p1``, ``p2`` are (1, 1) or (H, W) float64, as :func:`.sgm.p2_row` takes them to make each
    row's P2 (from the (H, W) ``grey`` if ``adaptive``); the steps take each pixel's ``p1`` in float32.
    In the first half of a pass (``store`` row not yet written by the other pass) a row's sum goes to
    ``store[y]``; in the second, where the other pass stored it, the two are added and both
    views' argmin taken into ``disp_l``, ``disp_r``.
    """
    H, W, D = store.shape
    n_words, C = words_l.shape[2], image_l.shape[2]
    k0 = 4 if backward else 0
    wl, wr = np.empty((n_words, W), np.uint64), np.empty((n_words, W), np.uint64)
    il, ir = np.empty((C, W), np.int16), np.empty((C, W), np.int16)
    hamming, total = np.empty(D, np.int16), np.empty(D, np.int16)
    cost, own = np.empty((W, D), np.float32), np.empty((W, D), np.float32)
    L = np.full((W, D + 2), np.inf, np.float32)
    scratch, s = np.empty(1, np.float32), np.empty(D, np.float32)
    best_r, arg_r = np.empty(W, np.float32), np.empty(W, np.int32)
    p2rows, p1row = np.empty((4, W), np.float32), np.empty(W, np.float32)
    for i in range(i0, i1):
        y = H - 1 - i if backward else i
        row1, map1 = p1[y] if p1.shape[0] > 1 else p1[0], p1.shape[1] > 1
        for x in range(W):
            p1row[x] = np.float32(row1[x if map1 else 0])
        _row_inputs(words_l, image_l, y, wl, il, False)
        _row_inputs(words_r, image_r, y, wr, ir, True)
        _cost_row(wl, wr, il, ir, table, invalid, mean_outside, hamming, total, cost)
        for j in range(4):
            if use[k0 + j]:
                p2_row(grey, y, k0 + j, p1, p2, adaptive, p2rows[j])
        combine = (y < H // 2) == backward           # the other pass stored this row already
        acc = own if combine else store[y]
        add = False
        if use[k0]:
            _horizontal(cost, L, p2rows[0], p1row, not backward, acc, add, scratch)
            add = True
        for j in range(3):
            k = k0 + 1 + j
            if use[k]:
                _vertical(cost, rows[i % 2, j], rows[1 - i % 2, j], m[i % 2, j], m[1 - i % 2, j],
                          p2rows[1 + j], p1row, DX[k], i == 0, acc, add)
                add = True
        if not add:                                 # no path of this half is used
            acc[:] = 0
        if combine:
            wta_row(acc, store[y], scale, y, s, best_r, arg_r, disp_l, disp_r, offset, fit, keep)


@numba.njit(cache=True, parallel=True, nogil=True)
def sgm_wta(words_l, words_r, image_l, image_r, table, invalid, mean_outside, use, p1, p2, grey, adaptive,
            scale, store, fit, keep):
    """Winner-take-all disparities of both views, (H, W) float32 each, of ``scale * sum_r L_r``, and
    the subpixel offsets of the left view's by ``fit`` ((H, W) float32; :data:`FITS`, 0: zeros).
    With ``keep``, ``store`` holds ``scale * sum_r L_r`` itself at the end, (H, W, D).

    The forward pass (top down) and the backward one (bottom up) run on two threads, each
    first to the middle row, storing its rows' sums into the (H, W, D) float32 ``store`` (the
    caller's, so that NumPy's allocator gives it huge pages): rows above the middle hold the
    forward sums, rows below the backward ones.  Then each goes on through the other's half,
    where each row's total is complete as soon as it is computed: no total volume is written
    and no pass over it is needed.

    Parameters
    ----------
    words_l, words_r : (H, W, n_words) uint64 ndarray
        Census strings of the two views.
    image_l, image_r : (H, W, C) uint8 ndarray
        The two views' 8-bit levels, C = 1 or 3.
    table : (n_bits + 1, 255 C + 1) float32 ndarray
        The AD-Census cost of each Hamming distance and sum of absolute level differences.
    invalid : float32
        The cost where ``x - d < 0``.
    mean_outside : bool
        There, the mean of the pixel's other hypotheses instead of ``invalid``.
    use : (8,) bool ndarray
        Which directions of :data:`.sgm.ORDER` to run.
    p1, p2 : (1, 1) or (H, W) float64 ndarray
        SGM's penalties (P2's base), one for every pixel or one per pixel
        (:func:`.sgm.penalty_array`).
    grey : (H, W) float64 ndarray
        The left view's grey levels, for the adaptive P2.
    adaptive : bool
        Lower P2 across intensity edges of ``grey``.
    scale : float32
        The factor of the total (``1 / number of paths``).
    store : (H, W, D) float32 ndarray
        Scratch for the halves' sums, written in place; the aggregated volume where ``keep``.
    fit : int
        A code of :data:`FITS`.
    keep : bool
        Leave ``scale * sum_r L_r`` in ``store``.

    Returns
    -------
    disp_l, disp_r, offset : (H, W) float32 ndarray
        The left and the right view's winners, and the left view's subpixel offsets.
    """
    H, W, D = store.shape
    disp_l, disp_r = np.zeros((H, W), np.float32), np.zeros((H, W), np.float32)
    offset = np.zeros((H, W), np.float32)
    rows = np.full((2, 2, 3, W, D + 2), np.inf, np.float32)        # each pass's vertical paths
    m = np.empty((2, 2, 3, W), np.float32)
    middle = (H // 2, H - H // 2)                                  # steps of each pass to the middle
    for part in range(2):
        for h in numba.prange(2):
            i0, i1 = (0, middle[h]) if part == 0 else (middle[h], H)
            _pass(words_l, words_r, image_l, image_r, table, invalid, mean_outside, use, p1, p2, grey,
                  adaptive, h == 1, i0, i1, rows[h], m[h], store, scale, disp_l, disp_r, offset, fit, keep)
    return disp_l, disp_r, offset


@numba.njit(cache=True, parallel=True, nogil=True)
def ad_census_volume(words_l, words_r, image_l, image_r, table, invalid, mean_outside, out):
    """The cost :func:`sgm_wta` computes, written into a (D, H, W) ``out``: the tests' reference.

    Parameters
    ----------
    words_l, words_r, image_l, image_r, table, invalid, mean_outside
        As :func:`sgm_wta` takes them.
    out : (D, H, W) float32 ndarray
        Written in place.
    """
    D, H, W = out.shape
    n_words, C = words_l.shape[2], image_l.shape[2]
    for y in numba.prange(H):
        wl, wr = np.empty((n_words, W), np.uint64), np.empty((n_words, W), np.uint64)
        il, ir = np.empty((C, W), np.int16), np.empty((C, W), np.int16)
        hamming, total = np.empty(D, np.int16), np.empty(D, np.int16)
        cost = np.empty((W, D), np.float32)
        _row_inputs(words_l, image_l, y, wl, il, False)
        _row_inputs(words_r, image_r, y, wr, ir, True)
        _cost_row(wl, wr, il, ir, table, invalid, mean_outside, hamming, total, cost)
        for d in range(D):
            for x in range(W):
                out[d, y, x] = cost[x, d]
