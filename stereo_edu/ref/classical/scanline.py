"""Mei et al.'s scanline optimisation, and their whole aggregation: crosses, then scanlines.

SGM (:mod:`.sgm`) pays ``P1`` for a one-pixel change of disparity along a path and ``P2`` for a
larger jump, the same everywhere (or ``P2`` lowered at an edge of the left image).  Mei et al.
(2011, Sec. 2.3) let both penalties follow the colour of *both* views: a jump between ``p - r``
and ``p`` is cheap where the left image has an edge there, and also where the right image has
one between the two pixels that ``p - r`` and ``p`` match at disparity ``d``.  With
``D1 = Dc(p, p - r)`` in the left image, ``D2 = Dc(p - d, p - d - r)`` in the right one
(``Dc`` the largest difference over the colour channels) and ``tau_so``:

====================================  ===============  ================
edges (``D >= tau_so``)               P1               P2
====================================  ===============  ================
neither                               ``pi1``          ``pi2``
one of the two                        ``pi1 / 4``      ``pi2 / 4``
both                                  ``pi1 / 10``     ``pi2 / 10``
====================================  ===============  ================

The paths are the four of the image axes, and the aggregated cost is their mean.
:func:`cross_scanline` is Mei et al.'s aggregation whole: cross-based aggregation with their arm
rules (:func:`~stereo_edu.ref.classical.cross.cross`, ``two_thresholds=True``, four iterations),
then :func:`scanline`.  ``impl="compiled"`` runs :mod:`stereo_edu.ref._compiled.scanline`, the
same recursion in Numba; the tests hold the two equal.
"""

from __future__ import annotations

import numpy as np

from ...checks import check_cost_images, check_number
from ..impl import resolve
from .cross import cross

__all__ = ["scanline", "cross_scanline", "penalty_level", "SCANLINE_DIRECTIONS", "PI1", "PI2", "TAU_SO",
           "LEVEL_FACTORS"]

#: The four paths ``r = (dy, dx)`` (the step from ``p - r`` to ``p``): along rows, then along columns.
SCANLINE_DIRECTIONS = ((0, 1), (0, -1), (1, 0), (-1, 0))
#: Mei et al.'s ``Pi1 = 1.0`` and ``Pi2 = 3.0`` are for their AD-Census, two robust terms each below 1;
#: halved for a cost in [0, 1].  On :func:`~stereo_edu.ref.cost.ad_census`, which is theirs times
#: ``ad_census_scale(lambda_census, lambda_ad)``, the exact equivalents are Pi times that factor
#: (the ``mei-ad-census`` preset's 0.534 and 1.601).
PI1 = 0.5
PI2 = 1.5
#: Their ``tau_SO = 15`` grey levels, for images in [0, 1].
TAU_SO = 15 / 255
#: The penalties' factor when 0, 1 or 2 of ``D1``, ``D2`` reach ``tau_so``.
LEVEL_FACTORS = (1.0, 1 / 4, 1 / 10)


def colour_steps(image: np.ndarray, r) -> np.ndarray:
    """``Dc(p, p - r)`` (H, W): the largest difference over the channels of (H, W, C) ``image``
    between each pixel and its predecessor on the path ``r``; 0 where ``p - r`` is outside."""
    H, W, _ = image.shape
    dy, dx = r
    steps = np.zeros((H, W), np.float32)
    ys, yp = slice(max(dy, 0), H + min(dy, 0)), slice(max(-dy, 0), H + min(-dy, 0))
    xs, xp = slice(max(dx, 0), W + min(dx, 0)), slice(max(-dx, 0), W + min(-dx, 0))
    steps[ys, xs] = np.abs(image[ys, xs] - image[yp, xp]).max(axis=2)
    return steps


def penalty_level(left: np.ndarray, right: np.ndarray, r, max_disp: int,
                  tau_so: float = TAU_SO) -> np.ndarray:
    """How many of ``D1``, ``D2`` reach ``tau_so`` at each ``(d, y, x)`` on the path ``r``.

    Parameters
    ----------
    left, right : (H, W, C) float ndarray
        The checked pair (:func:`~stereo_edu.checks.as_image`).
    r : (int, int)
        The path's step ``(dy, dx)`` from ``p - r`` to ``p``.
    max_disp : int
        The number of disparities D.
    tau_so : float
        The colour step from which a view has an edge.

    Returns
    -------
    level : (D, H, W) int8 ndarray
        0, 1 or 2: ``D1`` is the left image's step into ``p = (y, x)``, ``D2`` the right image's
        step into ``(y, x - d)``; where ``x - d`` is outside the right image, only ``D1`` counts.
    """
    H, W, _ = left.shape
    edge_left = colour_steps(left, r) >= tau_so
    edge_right = colour_steps(right, r) >= tau_so
    level = np.empty((max_disp, H, W), np.int8)
    for d in range(max_disp):
        level[d] = edge_left
        level[d, :, d:] += edge_right[:, :W - d]
    return level


def _step(prev, cost, p1, p2) -> np.ndarray:
    """One step of the recursion on a line: ``prev`` L_r(p - r, .), ``cost`` C(p, .), ``p1`` and ``p2``
    the penalties at (p, .), all (D, N)."""
    m = prev.min(axis=0)                                            # (N,) min_k L_r(p - r, k)
    lower = np.full_like(prev, np.inf)
    lower[1:] = prev[:-1] + p1[1:]                                  # from d - 1
    upper = np.full_like(prev, np.inf)
    upper[:-1] = prev[1:] + p1[:-1]                                 # from d + 1
    return cost + np.minimum(np.minimum(prev, m + p2), np.minimum(lower, upper)) - m


def _path(cost, level, r, p1s, p2s) -> np.ndarray:
    """L_r over the (D, H, W) volume, one line at a time; ``p1s``, ``p2s`` the penalties by level."""
    D, H, W = cost.shape
    dy, dx = r
    L = cost.copy()                                                 # a path starts where p - r is outside
    if dy == 0:                                                     # along rows: the lines are columns
        for x in (range(1, W) if dx > 0 else range(W - 2, -1, -1)):
            n = level[:, :, x]                                      # (D, H) levels of the line
            L[:, :, x] = _step(L[:, :, x - dx], cost[:, :, x], p1s[n], p2s[n])
    else:                                                           # along columns: the lines are rows
        for y in (range(1, H) if dy > 0 else range(H - 2, -1, -1)):
            n = level[:, y]
            L[:, y] = _step(L[:, y - dy], cost[:, y], p1s[n], p2s[n])
    return L


def _check_scanline_options(pi1, pi2, tau_so):
    pi1 = check_number("pi1", pi1, 0.0, lo_open=False)
    pi2 = check_number("pi2", pi2, pi1, lo_open=False, hint=" (pi2 >= pi1)")
    return pi1, pi2, check_number("tau_so", tau_so, 0.0)


def scanline(cost: np.ndarray, left: np.ndarray, right: np.ndarray | None = None, *, pi1: float = PI1,
             pi2: float = PI2, tau_so: float = TAU_SO, impl: str = "auto") -> np.ndarray:
    """Scanline optimisation with penalties that follow the colour of both views (Mei et al.).

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost, lower is better (AD-Census in [0, 1] for the default penalties).
    left, right : (H, W) or (H, W, 3) ndarray
        The rectified pair, uint8 or float in [0, 1]; ``right`` is needed (None is refused: the
        contract of :data:`~stereo_edu.ref.classical.aggregate.METHODS` gives it a default).
    pi1, pi2 : float
        The penalties of a one-pixel change and of a larger jump away from edges
        (``0 <= pi1 <= pi2``); divided by 4 where one view has an edge, by 10 where both do.
    tau_so : float
        The colour step (images in [0, 1]) from which a view has an edge there.
    impl : {"auto", "compiled", "numpy"}
        ``"compiled"`` runs the Numba twin; ``"auto"`` picks it where Numba imports.

    Returns
    -------
    cost : (D, H, W) ndarray, float64 if ``cost`` is, else float32
        ``(1 / 4) sum_r L_r(p, d)`` over the four paths of :data:`SCANLINE_DIRECTIONS`.

    Notes
    -----
    On each path ``L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d +- 1) + P1,
    min_k L_r(p - r, k) + P2) - min_k L_r(p - r, k)`` (Hirschmüller's Eq. 13), with ``P1`` and
    ``P2`` those of :func:`penalty_level`'s level at ``(p, d)``.  Mei et al. leave the right
    view's step undefined where ``p - d`` has no right pixel; here only the left one counts there.

    References
    ----------
    X. Mei, X. Sun, M. Zhou, S. Jiao, H. Wang and X. Zhang, "On building an accurate stereo
    matching system on graphics hardware", ICCV Workshops 2011, Sec. 2.3.

    Examples
    --------
    >>> cost = np.full((3, 4, 5), 0.25, np.float32)
    >>> image = np.zeros((4, 5), np.uint8)
    >>> float(scanline(cost, image, image).max())           # a constant cost stays constant
    0.25
    """
    cost, left, right = check_cost_images(cost, left, right)
    if right is None:
        raise ValueError("scanline needs the right image too: pass right (H, W) or (H, W, 3)")
    if cost.dtype not in (np.float32, np.float64):
        cost = cost.astype(np.float32)
    pi1, pi2, tau_so = _check_scanline_options(pi1, pi2, tau_so)
    dtype = cost.dtype.type
    p1s = np.array([dtype(pi1 * f) for f in LEVEL_FACTORS])
    p2s = np.array([dtype(pi2 * f) for f in LEVEL_FACTORS])
    if resolve(impl) == "compiled":
        from .._compiled import scanline as _compiled

        D = cost.shape[0]
        edges = [np.stack([colour_steps(image, r) >= tau_so for r in SCANLINE_DIRECTIONS]).astype(np.uint8)
                 for image in (left, right)]                                # (4, H, W) each
        right_padded = np.pad(edges[1], ((0, 0), (0, 0), (D, 0)))       # its step into x - d at x - d + D
        return _compiled.scanline(np.ascontiguousarray(cost), edges[0], right_padded, p1s, p2s)
    total = np.zeros_like(cost)
    for r in SCANLINE_DIRECTIONS:
        total += _path(cost, penalty_level(left, right, r, cost.shape[0], tau_so), r, p1s, p2s)
    total *= dtype(1 / len(SCANLINE_DIRECTIONS))
    return total


def cross_scanline(cost: np.ndarray, left: np.ndarray, right: np.ndarray | None = None, *,
                   tau: float = 20 / 255, arm: int = 17, tau2: float = 6 / 255, arm2: int = 34,
                   iterations: int = 4, pi1: float = PI1, pi2: float = PI2, tau_so: float = TAU_SO,
                   impl: str = "auto") -> np.ndarray:
    """Mei et al.'s aggregation: their crosses, then :func:`scanline`.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost in [0, 1]; lower is better.
    left, right : (H, W) or (H, W, 3) ndarray
        The rectified pair; ``right`` is needed (the crosses of both views, the right view's steps).
    tau, arm, tau2, arm2, iterations
        The crosses' rules (:func:`~stereo_edu.ref.classical.cross.cross` with ``two_thresholds``):
        Mei et al.'s ``tau1 = 20``, ``L2 = 17``, ``tau2 = 6``, ``L1 = 34`` and four iterations.
    pi1, pi2, tau_so
        :func:`scanline`'s.
    impl : {"auto", "compiled", "numpy"}
        For both stages.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        ``scanline(cross(cost, left, right, ...), left, right, ...)``.

    Examples
    --------
    >>> cost = np.full((4, 12, 13), 0.5, np.float32)
    >>> image = np.zeros((12, 13), np.uint8)
    >>> float(cross_scanline(cost, image, image).max())
    0.5
    """
    cost, left, right = check_cost_images(cost, left, right)
    if right is None:
        raise ValueError("cross-scanline needs the right image too: pass right (H, W) or (H, W, 3)")
    _check_scanline_options(pi1, pi2, tau_so)
    aggregated = cross(cost, left, right, tau=tau, arm=arm, two_thresholds=True, tau2=tau2, arm2=arm2,
                       iterations=iterations, impl=impl)
    return scanline(aggregated, left, right, pi1=pi1, pi2=pi2, tau_so=tau_so, impl=impl)
