"""PatchMatch Stereo's search (:func:`stereo_edu.ref.classical.patchmatch.patchmatch`), compiled.

The same steps as the NumPy reference, in the same order and arithmetic, with two changes that
do not change the result:

- a pass visits the anti-diagonals ``x + y = k`` one after the other and the pixels of each in
  parallel: a pixel reads only its left and upper neighbours (right and lower in a reversed
  pass), both on the previous diagonal, and the other view, which the pass does not change, so
  the planes are those of the scan order;
- a candidate's cost stops being summed once it reaches the pixel's best (every term is
  >= 0), which rejects it as the full sum would; the window's rows are summed from the centre
  out, where the weights are largest, so that a bad candidate stops soonest; and a candidate
  equal to the pixel's plane is not scored again (its cost would be the same, not lower).

The window's weights (Eq. (3)) are computed once per pixel and pass, for all its candidates.  The
random numbers are the reference's counter-based hash, in uint64 arithmetic.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
_pjit = numba.njit(cache=True, nogil=True, error_model="numpy", parallel=True)

_KEYS = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93,
                  0xA24BAED4963EE407, 0x9FB21C651E98DF25], np.uint64)
_MIX0, _MIX1 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


@_jit
def uniform(seed, view, iteration, y, x, k):
    """:func:`stereo_edu.ref.classical.patchmatch.uniform` in uint64 arithmetic (it wraps as the reference
    masks).

    Parameters
    ----------
    seed : int
        The search's seed, ``0 <= seed < 2**63`` as :func:`patchmatch` accepts it.
    view : int
        0 for the left view, 1 for the right.
    iteration : int
        0 for the initial planes; ``i + 1`` for plane refinement in round ``i``.
    y, x : int
        The pixel.
    k : int
        The draw's counter at that pixel: 0..2 for the initial plane, ``REFINE_DRAW + 4 step + j``
        for draw ``j`` of refinement step ``step``.
    """
    z = np.uint64(0)
    z += _KEYS[0] * np.uint64(seed)
    z += _KEYS[1] * np.uint64(view)
    z += _KEYS[2] * np.uint64(iteration)
    z += _KEYS[3] * np.uint64(y)
    z += _KEYS[4] * np.uint64(x)
    z += _KEYS[5] * np.uint64(k)
    z = (z ^ (z >> np.uint64(30))) * _MIX0
    z = (z ^ (z >> np.uint64(27))) * _MIX1
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * 2.0**-53


@_jit
def _weights(colour, y, x, r, gamma, out):
    """Eq. (3) over the window of ``(y, x)`` cut at the border, into ``out[:h, :w]``; its bounds."""
    H, W, C = colour.shape
    y0, y1, x0, x1 = max(0, y - r), min(H, y + r + 1), max(0, x - r), min(W, x + r + 1)
    for i in range(y1 - y0):
        for j in range(x1 - x0):
            s = 0.0
            for ch in range(C):
                s += abs(colour[y0 + i, x0 + j, ch] - colour[y, x, ch])
            out[i, j] = math.exp(-s / gamma)
    return y0, y1, x0, x1


@_jit
def _cost(a, b, c, wts, yc, y0, y1, x0, x1, feat, feat_o, sign, alpha, tau_col, tau_grad, bound):
    """Eqs. (2) and (4) of the plane ``(a, b, c)``; stops early once the sum reaches ``bound``, the
    rows taken from the centre out (where the weights are largest, so a bad plane is dropped soonest).

    ``feat`` and ``feat_o`` are ``(H, W + 1, C + 1)``: the colours, then the gradient, and the last
    column repeated, so that the interpolation at ``x = W - 1`` (weight 0 on the next column)
    reads inside the array."""
    W, C = feat.shape[1] - 1, feat.shape[2] - 1
    worst = (1 - alpha) * tau_col + alpha * tau_grad
    acc = 0.0
    for k in range(2 * max(yc - y0, y1 - 1 - yc) + 1):
        yq = yc + ((k + 1) // 2 if k % 2 else -(k // 2))      # yc, yc + 1, yc - 1, yc + 2, ...
        if yq < y0 or yq >= y1:
            continue
        row, row_o, w_row = feat[yq], feat_o[yq], wts[yq - y0]
        for xq in range(x0, x1):
            xm = xq - sign * (a * xq + b * yq + c)
            if xm >= 0 and xm <= W - 1:
                i0 = int(xm)                                   # floor, xm >= 0
                t = xm - i0
                p, q0, q1 = row[xq], row_o[i0], row_o[i0 + 1]
                dc = 0.0
                for ch in range(C):
                    dc += abs(p[ch] - ((1 - t) * q0[ch] + t * q1[ch]))
                dg = abs(p[C] - ((1 - t) * q0[C] + t * q1[C]))
                rho = (1 - alpha) * min(dc, tau_col) + alpha * min(dg, tau_grad)
            else:
                rho = worst
            acc += w_row[xq - x0] * rho
        if acc >= bound:
            return acc
    return acc


@_jit
def _plane_from_normal(x, y, z, nx, ny, nz):
    return -nx / nz, -ny / nz, (nx * x + ny * y + nz * z) / nz


@_jit
def _consider(best, a, b, c, y, x, wts, box, views, view, max_disp, params):
    """Keep ``(a, b, c)`` in ``best`` = [a, b, c, cost] if in range at ``(y, x)`` and cheaper."""
    if not (0 <= a * x + b * y + c <= max_disp - 1):
        return
    if a == best[0] and b == best[1] and c == best[2]:           # the same plane, the same cost: kept out
        return
    alpha, tau_col, tau_grad = params
    cost = _cost(a, b, c, wts, y, box[0], box[1], box[2], box[3], views[1][view], views[1][1 - view],
                 1 - 2 * view, alpha, tau_col, tau_grad, best[3])
    if cost < best[3]:
        best[0], best[1], best[2], best[3] = a, b, c, cost


@_jit
def _improve(planes, costs, matches, views, view, y, x, iteration, seed, max_disp, steps, r, gamma, params,
             draw0, slant):
    """Spatial propagation, view propagation and plane refinement at one pixel (the reference's order)."""
    H, W = costs.shape[1], costs.shape[2]
    wts = np.empty((2 * r + 1, 2 * r + 1))
    y0, y1, x0, x1 = _weights(views[0][view], y, x, r, gamma, wts)
    box = (y0, y1, x0, x1)
    best = np.empty(4)
    best[:3] = planes[view, y, x]
    best[3] = costs[view, y, x]
    step = 1 if iteration % 2 == 0 else -1
    for yn, xn in ((y, x - step), (y - step, x)):
        if 0 <= yn < H and 0 <= xn < W:
            p = planes[view, yn, xn]
            _consider(best, p[0], p[1], p[2], y, x, wts, box, views, view, max_disp, params)
    xo = matches[y, x]
    if xo >= 0:
        p = planes[1 - view, y, xo]
        k = 1 + (1 - 2 * view) * p[0]
        if k > 0.1:
            _consider(best, p[0] / k, p[1] / k, p[2] / k, y, x, wts, box, views, view, max_disp, params)
    dz, dn = max_disp / 2, slant                      # slant 0: the normal stays (0, 0, 1)
    for s in range(steps):
        a, b, c = best[0], best[1], best[2]
        z, norm = a * x + b * y + c, math.sqrt(a * a + b * b + 1)
        base = draw0 + 4 * s
        u0 = uniform(seed, view, iteration + 1, y, x, base)
        nx = -a / norm + (2 * uniform(seed, view, iteration + 1, y, x, base + 1) - 1) * dn
        ny = -b / norm + (2 * uniform(seed, view, iteration + 1, y, x, base + 2) - 1) * dn
        nz = 1 / norm + (2 * uniform(seed, view, iteration + 1, y, x, base + 3) - 1) * dn
        size = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nz / size > 0.1:
            z_new = z + (2 * u0 - 1) * dz
            a2, b2, c2 = _plane_from_normal(x, y, z_new, nx / size, ny / size, nz / size)
            _consider(best, a2, b2, c2, y, x, wts, box, views, view, max_disp, params)
        dz, dn = dz / 2, dn / 2
    planes[view, y, x] = best[:3]
    costs[view, y, x] = best[3]


@_pjit
def _initial(planes, costs, views, max_disp, seed, r, gamma, params, slant):
    """Random planes (the reference's draws) and their costs, every pixel of both views."""
    _, H, W, _ = planes.shape
    alpha, tau_col, tau_grad = params
    colours, feats = views
    for view in range(2):
        for y in numba.prange(H):
            wts = np.empty((2 * r + 1, 2 * r + 1))
            for x in range(W):
                u0 = uniform(seed, view, 0, y, x, 0)
                u1 = uniform(seed, view, 0, y, x, 1)
                u2 = uniform(seed, view, 0, y, x, 2)
                a, b, c = _plane_from_normal(x, y, u0 * (max_disp - 1), (2 * u1 - 1) * slant,
                                             (2 * u2 - 1) * slant, 1.0)
                planes[view, y, x, 0], planes[view, y, x, 1], planes[view, y, x, 2] = a, b, c
                y0, y1, x0, x1 = _weights(colours[view], y, x, r, gamma, wts)
                costs[view, y, x] = _cost(a, b, c, wts, y, y0, y1, x0, x1, feats[view], feats[1 - view],
                                          1 - 2 * view, alpha, tau_col, tau_grad, np.inf)


@_jit
def _view_matches(planes_o, costs_o, view):
    """The reference's ``_view_matches``: the other view's cheapest pixel matching each pixel."""
    H, W = costs_o.shape
    s = 1 - 2 * view
    best = np.full((H, W), -1, np.int64)
    best_cost = np.full((H, W), np.inf)
    for y in range(H):
        for xo in range(W):
            a, b, c = planes_o[y, xo, 0], planes_o[y, xo, 1], planes_o[y, xo, 2]
            x = int(math.floor(xo + s * (a * xo + b * y + c) + 0.5))
            if 0 <= x < W and costs_o[y, xo] < best_cost[y, x]:
                best[y, x] = xo
                best_cost[y, x] = costs_o[y, xo]
    return best


@_pjit
def _pass(planes, costs, matches, views, view, iteration, seed, max_disp, steps, r, gamma, params, draw0,
          slant):
    """One view's pass, an anti-diagonal at a time (reversed in odd iterations), its pixels in parallel."""
    H, W = costs.shape[1], costs.shape[2]
    for k in range(H + W - 1):
        diag = k if iteration % 2 == 0 else H + W - 2 - k
        ylo, yhi = max(0, diag - W + 1), min(H - 1, diag)
        for i in numba.prange(yhi - ylo + 1):
            y = ylo + i
            _improve(planes, costs, matches, views, view, y, diag - y, iteration, seed, max_disp, steps, r,
                     gamma, params, draw0, slant)


def search(colour_l, grad_l, colour_r, grad_r, max_disp, radius, gamma, alpha, tau_col, tau_grad,
           iterations, seed, draw0, slant=1.0):
    """The planes ``(2, H, W, 3)`` and costs ``(2, H, W)`` of both views, as the reference's ``_search``.

    Parameters
    ----------
    colour_l, colour_r : (H, W, C) float64 ndarray
        The left and right colours, on 0..255.
    grad_l, grad_r : (H, W) float64 ndarray
        The grey x-gradients of the left and right views.
    max_disp : int
        A plane is kept at a pixel only where its disparity there lies in ``[0, max_disp - 1]``;
        the refinement's first disparity range is ``max_disp / 2``.
    radius : int
        The support window is ``(2 radius + 1)^2``.
    gamma : float
        The colour scale of the weights of Eq. (3).
    alpha, tau_col, tau_grad : float
        Eq. (4): the gradient term's weight and the truncations of the colour and gradient differences.
    iterations : int
        Rounds of propagation and refinement over both views.
    seed : int
        Seeds :func:`uniform`.
    draw0 : int
        The counter ``k`` of a refinement step's first draw (the reference's ``REFINE_DRAW``).
    slant : float
        1 for slanted planes; 0 keeps every normal at ``(0, 0, 1)`` (fronto-parallel windows).
    """
    H, W = grad_l.shape
    colours = np.stack([colour_l, colour_r])                                  # (2, H, W, C)
    feats = np.concatenate([colours, np.stack([grad_l, grad_r])[..., None]], axis=3)
    feats = np.ascontiguousarray(np.concatenate([feats, feats[:, :, -1:]], axis=2))   # (2, H, W + 1, C + 1)
    views = (colours, feats)
    params = (alpha, tau_col, tau_grad)
    steps, dz = 0, max_disp / 2
    while dz >= 0.1:
        dz, steps = dz / 2, steps + 1
    planes, costs = np.empty((2, H, W, 3)), np.empty((2, H, W))
    _initial(planes, costs, views, max_disp, seed, radius, gamma, params, float(slant))
    for iteration in range(iterations):
        for view in range(2):
            matches = _view_matches(planes[1 - view], costs[1 - view], view)
            _pass(planes, costs, matches, views, view, iteration, seed, max_disp, steps, radius, gamma,
                  params, draw0, float(slant))
    return planes, costs


@_pjit
def _median_at(disp, colour, ys, xs, r, gamma, out):
    n = ys.shape[0]
    for i in numba.prange(n):
        y, x = ys[i], xs[i]
        wts = np.empty((2 * r + 1, 2 * r + 1))
        y0, y1, x0, x1 = _weights(colour, y, x, r, gamma, wts)
        values = np.empty((y1 - y0) * (x1 - x0))
        weights = np.empty_like(values)
        m = 0
        for yy in range(y0, y1):
            for xx in range(x0, x1):
                v = disp[yy, xx]
                if np.isfinite(v):
                    values[m], weights[m] = v, wts[yy - y0, xx - x0]
                    m += 1
        order = np.argsort(values[:m], kind="mergesort")
        cum = np.empty(m)
        total = 0.0
        for j in range(m):
            total += weights[order[j]]
            cum[j] = total
        half = cum[m - 1] / 2
        j = 0
        while cum[j] < half:
            j += 1
        out[i] = values[order[j]]


def weighted_median(disp, colour, holes, radius, gamma):
    """The reference's ``_weighted_median``: each hole's Eq. (3)-weighted median over its window.

    Parameters
    ----------
    disp : (H, W) float ndarray
        Disparity, NaN where unknown; the window's finite values are the median's.
    colour : (H, W, C) float ndarray
        The left view's colours, on 0..255, for the weights.
    holes : (H, W) bool ndarray
        The pixels to replace; the others are copied.
    radius : int
        The window is ``(2 radius + 1)^2`` pixels before the cut at the border.
    gamma : float
        The colour scale of the weights.
    """
    ys, xs = np.nonzero(holes)
    values = np.empty(ys.shape[0])
    _median_at(disp, colour, ys.astype(np.int64), xs.astype(np.int64), radius, gamma, values)
    out = disp.copy()
    out[ys, xs] = values
    return out
