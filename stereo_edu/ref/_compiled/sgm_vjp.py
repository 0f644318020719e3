"""SGM's paths with their branches recorded, and the gradient sent back along them, compiled.

The kernels of :mod:`stereo_edu.ref.classical.sgm_vjp`.  Volumes are (H, W, D), so that the D
values of a pixel are contiguous.  The forward kernel runs one path direction, adds its ``L_r``
times ``scale`` into the total and records, per pixel and disparity, which branch of Eq. 13 won
(:data:`KEEP`, :data:`FROM_BELOW`, :data:`FROM_ABOVE`, :data:`JUMP`) and, per pixel, where
``L_r(p, .)`` is smallest.  The backward kernel walks the same path in reverse order and sends
each pixel's gradient to the predecessor entry that its branch read.
"""

from __future__ import annotations

import numba
import numpy as np

#: The branch codes of Eq. 13: ``L_r(p - r, d)``, ``L_r(p - r, d - 1) + P1``, ``L_r(p - r, d + 1) + P1``,
#: ``min_k L_r(p - r, k) + P2``; :data:`START` where ``p - r`` is outside (``L_r = C``).
KEEP, FROM_BELOW, FROM_ABOVE, JUMP, START = 0, 1, 2, 3, 4

_jit = numba.njit(cache=True, nogil=True)


@_jit
def _forward_pixel(C, P1, P2, L, choice, argm, y, x, yp, xp, scale, total):
    """Eq. 13 at pixel (y, x) from (yp, xp) (outside where yp < 0): L, the branches and the argmin."""
    D = C.shape[2]
    c, lc = C[y, x], L[y, x]
    if yp < 0:
        for d in range(D):
            lc[d] = c[d]
            choice[y, x, d] = START
    else:
        prev = L[yp, xp]
        m = prev[argm[yp, xp]]
        p1, jump = P1[y, x], m + P2[y, x]
        for d in range(D):
            best, code = prev[d], KEEP
            if jump < best:
                best, code = jump, JUMP
            if d > 0 and prev[d - 1] + p1 < best:
                best, code = prev[d - 1] + p1, FROM_BELOW
            if d + 1 < D and prev[d + 1] + p1 < best:
                best, code = prev[d + 1] + p1, FROM_ABOVE
            lc[d] = c[d] + best - m
            choice[y, x, d] = code
    k = 0
    for d in range(1, D):
        if lc[d] < lc[k]:
            k = d
    argm[y, x] = k
    t = total[y, x]
    for d in range(D):
        t[d] += lc[d] * scale


@numba.njit(cache=True, nogil=True, parallel=True)
def forward(C, P1, P2, dy, dx, scale, total, L, choice, argm):
    """One path ``(dy, dx)``: ``total += scale * L_r``, with the branches and argmins recorded.

    Horizontal paths run each row on its own thread; the others step from row to row, the
    pixels of a row in parallel.

    Parameters
    ----------
    C : (H, W, D) float ndarray
        The cost.
    P1, P2 : (H, W) float ndarray
        The penalties at each pixel (P2 this direction's).
    dy, dx : int
        The direction.
    scale : float
        The factor of ``L_r`` in the total.
    total : (H, W, D) float ndarray
        Added to in place.
    L : (H, W, D) float ndarray
        Scratch, written: ``L_r``.
    choice : (H, W, D) uint8 ndarray
        Written: the branch codes.
    argm : (H, W) int32 ndarray
        Written: the argmin over d of ``L_r`` at each pixel.
    """
    H, W, D = C.shape
    if dy == 0:
        for row in numba.prange(H):
            y = np.int64(row)                       # a signed row: -1 marks "outside"
            for i in range(W):
                x = i if dx > 0 else W - 1 - i
                _forward_pixel(C, P1, P2, L, choice, argm, y, x, y if i > 0 else np.int64(-1), x - dx,
                               scale, total)
    else:
        for i in range(H):
            y = i if dy > 0 else H - 1 - i
            for col in numba.prange(W):
                x = np.int64(col)
                inside = i > 0 and 0 <= x - dx < W
                _forward_pixel(C, P1, P2, L, choice, argm, y, x, y - dy if inside else np.int64(-1), x - dx,
                               scale, total)


@_jit
def _backward_pixel(A, choice, argm, gC, gP1, gP2, y, x, yp, xp):
    """Pixel (y, x)'s gradient ``A[y, x]`` into the cost, the penalties and its predecessor (yp, xp)."""
    D = A.shape[2]
    a, g = A[y, x], gC[y, x]
    for d in range(D):
        g[d] += a[d]
    if yp < 0:
        return
    q, k = A[yp, xp], argm[yp, xp]
    g1 = g2 = s = 0.0
    for d in range(D):
        v, code = a[d], choice[y, x, d]
        s += v
        if code == KEEP:
            q[d] += v
        elif code == FROM_BELOW:
            q[d - 1] += v
            g1 += v
        elif code == FROM_ABOVE:
            q[d + 1] += v
            g1 += v
        else:
            q[k] += v
            g2 += v
    q[k] -= s                                           # the - min_k L_r(p - r, k) of every d
    gP1[y, x] += g1
    gP2[y, x] += g2


@numba.njit(cache=True, nogil=True, parallel=True)
def backward(A, choice, argm, dy, dx, gC, gP1, gP2):
    """The reverse walk of :func:`forward`'s path, adding its gradient into ``gC``, ``gP1``, ``gP2``.

    Parameters
    ----------
    A : (H, W, D) float ndarray
        ``scale * dLoss/dtotal`` on entry (each pixel's own share); the walk adds the gradient that
        reaches each pixel from its successors on the path.
    choice, argm : ndarray
        :func:`forward`'s record of this direction.
    dy, dx : int
        The direction.
    gC : (H, W, D) float ndarray
        The cost's gradient, added to.
    gP1, gP2 : (H, W) float ndarray
        P1's and this direction's P2's gradients, added to.
    """
    H, W, D = A.shape
    if dy == 0:
        for row in numba.prange(H):
            y = np.int64(row)
            for i in range(W - 1, -1, -1):
                x = i if dx > 0 else W - 1 - i
                _backward_pixel(A, choice, argm, gC, gP1, gP2, y, x, y if i > 0 else np.int64(-1), x - dx)
    else:
        for i in range(H - 1, -1, -1):
            y = i if dy > 0 else H - 1 - i
            for col in numba.prange(W):
                x = np.int64(col)
                inside = i > 0 and 0 <= x - dx < W
                _backward_pixel(A, choice, argm, gC, gP1, gP2, y, x, y - dy if inside else np.int64(-1),
                                x - dx)
