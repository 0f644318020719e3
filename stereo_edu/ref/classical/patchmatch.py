"""PatchMatch Stereo: a slanted plane per pixel, found by random search and propagation.

Every other window of the book assumes that the disparity is constant over the support
(fronto-parallel).  PatchMatch Stereo (Bleyer, Rhemann and Rother, 2011) gives each pixel a
plane ``d = a x + b y + c`` (Eq. (1)) and scores it over a window whose pixels each take the
plane's own disparity, so a slanted wall or floor is matched by its slant.  The planes are found
the way PatchMatch (Barnes et al. 2009) finds correspondences: start at random, then repeatedly

1. *spatial propagation*: try the planes of the neighbours already visited (left and above in
   even iterations, right and below in odd ones, the scan order reversed);
2. *view propagation*: try the plane of the right view's pixel that matches this one;
3. *plane refinement*: try random changes of the plane's disparity and normal, the ranges halved
   step by step;

keeping a candidate when it lowers the cost.  Both views are computed (the right view's planes
match ``x + d``); the left-right check drops the pixels where they disagree, and each dropped
pixel takes the plane of its nearer valid neighbour along the row that gives the lower disparity
(the background: occlusions belong to it), smoothed by a weighted median.

:func:`patchmatch` is the reference, a loop over pixels in NumPy for small images;
``impl="compiled"`` runs :mod:`stereo_edu.ref._compiled.patchmatch`, the same search in Numba.
Both draw their random numbers from :func:`uniform`, a hash of the draw's coordinates, so a seed
gives the same planes in either.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from ...checks import check_int, check_max_disp, check_number, check_pair
from ..cost import to_grey
from ..disparity import lr_check
from ..impl import resolve

__all__ = ["patchmatch", "uniform", "window_weights", "plane_cost", "plane_from_normal", "from_other_view",
           "refinement_steps", "plane_disparity", "fill_planes"]

_MASK = 2**64 - 1
#: The odd multipliers that spread a draw's coordinates over 64 bits, then splitmix64's finaliser.
HASH_KEYS = (0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93,
             0xA24BAED4963EE407, 0x9FB21C651E98DF25)
_MIX = (0xBF58476D1CE4E5B9, 0x94D049BB133111EB)
#: The counter ``k`` of a refinement step's first draw (0..2 are the initial plane's).
REFINE_DRAW = 8


def uniform(seed: int, view: int, iteration: int, y: int, x: int, k: int) -> float:
    """A number in [0, 1) that depends only on its coordinates: a counter-based generator.

    ``(seed, view, iteration, y, x, k)`` are mixed into 64 bits and hashed by splitmix64's
    finaliser; the top 53 bits are the fraction.  A pixel's draws so do not depend on the order
    the pixels are visited in, and the compiled search draws the same numbers.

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

    >>> uniform(0, 0, 0, 3, 4, 0) == uniform(0, 0, 0, 3, 4, 0) != uniform(0, 0, 0, 3, 4, 1)
    True
    """
    z = 0
    for key, v in zip(HASH_KEYS, (seed, view, iteration, y, x, k), strict=True):
        z = (z + key * v) & _MASK
    z = ((z ^ (z >> 30)) * _MIX[0]) & _MASK
    z = ((z ^ (z >> 27)) * _MIX[1]) & _MASK
    z ^= z >> 31
    return (z >> 11) * 2.0**-53


def refinement_steps(max_disp: int) -> int:
    """How many times plane refinement halves its ranges: from ``max_disp / 2`` while above 0.1 px.

    >>> refinement_steps(64)                # 32, 16, ..., 0.125
    9
    """
    dz, n = max_disp / 2, 0
    while dz >= 0.1:
        dz, n = dz / 2, n + 1
    return n


def _views(left: np.ndarray, right: np.ndarray):
    """Colour on 0..255 and the grey x-gradient of both views, float64: ``(colour, grad)`` pairs."""
    out = []
    for image in (left, right):
        colour = image.astype(np.float64) * 255                  # (H, W, C) the paper's scale
        grey = to_grey(colour)
        grad = np.gradient(grey, axis=1) if grey.shape[1] > 1 else np.zeros_like(grey)
        out.append((np.ascontiguousarray(colour), np.ascontiguousarray(grad)))
    return out


def window_weights(colour: np.ndarray, y: int, x: int, radius: int, gamma: float):
    """The adaptive support weights of Eq. (3) over the window of ``(y, x)``, cut at the border:
    ``w(p, q) = exp(-||I_p - I_q||_1 / gamma)``, with the window's rows and columns.

    Parameters
    ----------
    colour : (H, W, C) float ndarray
        The view's colours, on 0..255 as :func:`patchmatch` scales them.
    y, x : int
        The window's centre pixel ``p``.
    radius : int
        The window is ``(2 radius + 1)^2`` pixels before the cut at the border.
    gamma : float
        The colour scale of the weights.

    >>> w, ys, xs = window_weights(np.array([[[0.0], [10.0], [0.0]]]), 0, 0, 1, 10.0)
    >>> np.round(w, 3), xs
    (array([[1.   , 0.368]]), array([0, 1]))
    """
    H, W = colour.shape[:2]
    ys = np.arange(max(0, y - radius), min(H, y + radius + 1))
    xs = np.arange(max(0, x - radius), min(W, x + radius + 1))
    diff = np.abs(colour[ys[:, None], xs[None, :]] - colour[y, x]).sum(axis=2)     # (h, w)
    return np.exp(-diff / gamma), ys, xs


def plane_cost(plane, weights, ys, xs, self_view, other_view, sign: int, params) -> float:
    """Eq. (2): ``m(p, f) = sum_q w(p, q) rho(q, q')`` with ``q' = q - sign * d_f(q)`` in the other
    view, read by linear interpolation; Eq. (4): ``rho = (1 - alpha) min(||I_q - I_q'||_1, tau_col)
    + alpha min(|grad I_q - grad I_q'|, tau_grad)``, and its largest value where ``q'`` is outside.

    Parameters
    ----------
    plane : (float, float, float)
        The plane ``(a, b, c)`` of ``d = a x + b y + c``, in px.
    weights : (h, w) ndarray
        The window's weights, as :func:`window_weights` returns them.
    ys, xs : (h,) and (w,) int ndarray
        The window's rows and columns, as :func:`window_weights` returns them.
    self_view, other_view : (ndarray, ndarray)
        Each a pair ``(colour, grad)``: the ``(H, W, C)`` colours on 0..255 and the ``(H, W)`` grey
        x-gradient of this view and of the other one.
    sign : int
        1 when this is the left view (the match is at ``x - d``), -1 when it is the right (``x + d``).
    params : (float, float, float)
        ``(alpha, tau_col, tau_grad)`` of Eq. (4): the gradient term's weight and the truncations of
        the colour and gradient differences.

    >>> view = (np.zeros((1, 4, 1)), np.zeros((1, 4)))
    >>> plane_cost((0.0, 0.0, 1.0), np.ones((1, 2)), np.array([0]), np.array([0, 1]), view, view, 1,
    ...            (0.9, 10.0, 2.0))                  # x = 0 has no match: rho's largest, 2.8
    2.8
    """
    alpha, tau_col, tau_grad = params
    (colour, grad), (colour_o, grad_o) = self_view, other_view
    W = colour.shape[1]
    a, b, c = plane
    xq = xs[None, :] - sign * (a * xs[None, :] + b * ys[:, None] + c)       # (h, w) matches
    inside = (xq >= 0) & (xq <= W - 1)
    x0 = np.clip(np.floor(xq), 0, W - 1).astype(np.int64)
    x1 = np.minimum(x0 + 1, W - 1)
    t = np.where(inside, xq - x0, 0.0)
    rows = np.broadcast_to(ys[:, None], xq.shape)
    col_o = (1 - t)[..., None] * colour_o[rows, x0] + t[..., None] * colour_o[rows, x1]
    grad_q = (1 - t) * grad_o[rows, x0] + t * grad_o[rows, x1]
    d_col = np.abs(colour[ys[:, None], xs[None, :]] - col_o).sum(axis=2)
    d_grad = np.abs(grad[ys[:, None], xs[None, :]] - grad_q)
    rho = (1 - alpha) * np.minimum(d_col, tau_col) + alpha * np.minimum(d_grad, tau_grad)
    rho = np.where(inside, rho, (1 - alpha) * tau_col + alpha * tau_grad)
    return float((weights * rho).sum())



def plane_from_normal(x, y, z, nx, ny, nz):
    """The plane ``(a, b, c)`` through ``(x, y, z)`` with normal ``(nx, ny, nz)``, ``nz > 0``:
    ``a = -nx / nz``, ``b = -ny / nz``, ``c = (nx x + ny y + nz z) / nz``.

    Parameters
    ----------
    x, y : float
        The pixel the plane passes through.
    z : float
        The plane's disparity at that pixel, in px.
    nx, ny, nz : float
        The plane's normal; ``nz > 0``.

    >>> plane_from_normal(2.0, 0.0, 5.0, 0.0, 0.0, 1.0)       # fronto-parallel at d = 5
    (-0.0, -0.0, 5.0)
    """
    return -nx / nz, -ny / nz, (nx * x + ny * y + nz * z) / nz


def from_other_view(plane, view: int):
    """The other view's plane in the coordinates of ``view`` (0 left, 1 right), or None when it is
    too slanted to map: with ``s = 1 - 2 view``, ``x = x_o + s d`` in ``d = a_o x_o + b_o y + c_o``
    gives ``d (1 + s a_o) = a_o x + b_o y + c_o``.

    >>> from_other_view((0.0, 0.5, 3.0), 0)                  # no slope along x: the same plane
    (0.0, 0.5, 3.0)
    """
    a, b, c = plane
    k = 1 + (1 - 2 * view) * a
    return (a / k, b / k, c / k) if k > 0.1 else None


def _initial_planes(H: int, W: int, max_disp: int, seed: int, view: int, slant: float = 1.0) -> np.ndarray:
    """A random plane per pixel: its disparity uniform in ``[0, max_disp - 1]`` and its slopes
    ``a, b`` uniform in ``[-1, 1]`` (the normal ``(-a, -b, 1)``; the paper draws a random unit
    normal, this bound on the slant is our choice), times ``slant`` (0: fronto-parallel)."""
    planes = np.empty((H, W, 3))                                   # (H, W, [a, b, c])
    for y in range(H):
        for x in range(W):
            u = [uniform(seed, view, 0, y, x, k) for k in range(3)]
            planes[y, x] = plane_from_normal(x, y, u[0] * (max_disp - 1), (2 * u[1] - 1) * slant,
                                             (2 * u[2] - 1) * slant, 1.0)
    return planes


def _view_matches(planes_o: np.ndarray, costs_o: np.ndarray, view: int) -> np.ndarray:
    """View propagation's source: for each pixel of ``view``, the column of the other view's pixel
    that has it as its match (``x = round(x_o + s d_o)``), the one of lowest cost where several
    do, -1 where none does."""
    H, W = costs_o.shape
    s = 1 - 2 * view
    best, best_cost = np.full((H, W), -1, np.int64), np.full((H, W), np.inf)
    for y in range(H):
        for xo in range(W):
            a, b, c = planes_o[y, xo]
            x = math.floor(xo + s * (a * xo + b * y + c) + 0.5)
            if 0 <= x < W and costs_o[y, xo] < best_cost[y, x]:
                best[y, x], best_cost[y, x] = xo, costs_o[y, xo]
    return best


class _Pixel:
    """One pixel's search: its window's weights (computed once), its best plane and cost."""

    def __init__(self, state, view: int, y: int, x: int):
        self.s, self.view, self.y, self.x = state, view, y, x
        self.weights, self.ys, self.xs = window_weights(state.views[view][0], y, x, state.radius, state.gamma)
        self.plane, self.cost = tuple(state.planes[view][y, x]), state.costs[view][y, x]

    def cost_of(self, plane) -> float:
        s = self.s
        return plane_cost(plane, self.weights, self.ys, self.xs, s.views[self.view], s.views[1 - self.view],
                          1 - 2 * self.view, s.params)

    def consider(self, plane) -> None:
        """Keep ``plane`` if its disparity here is in range and it lowers the cost."""
        if plane is None:
            return
        a, b, c = plane
        if not 0 <= a * self.x + b * self.y + c <= self.s.max_disp - 1:
            return
        cost = self.cost_of(plane)
        if cost < self.cost:
            self.plane, self.cost = (a, b, c), cost

    def refine(self, iteration: int) -> None:
        """Plane refinement: ``z0 + dz`` and ``n + dn`` with ``dz, dn`` uniform in ``[-dz_max, dz_max]``
        and ``[-dn_max, dn_max]^3``, from ``max_disp / 2`` and 1 (0 for fronto-parallel planes: the
        normal stays ``(0, 0, 1)``), halved at each step."""
        s, x, y = self.s, self.x, self.y
        dz, dn = s.max_disp / 2, s.slant
        for step in range(s.steps):
            a, b, c = self.plane
            z, norm = a * x + b * y + c, math.sqrt(a * a + b * b + 1)
            u = [uniform(s.seed, self.view, iteration + 1, y, x, REFINE_DRAW + 4 * step + j)
                 for j in range(4)]
            nx = -a / norm + (2 * u[1] - 1) * dn
            ny = -b / norm + (2 * u[2] - 1) * dn
            nz = 1 / norm + (2 * u[3] - 1) * dn
            size = math.sqrt(nx * nx + ny * ny + nz * nz)
            if nz / size > 0.1:                                    # slopes below 10 px per px
                z_new = z + (2 * u[0] - 1) * dz
                self.consider(plane_from_normal(x, y, z_new, nx / size, ny / size, nz / size))
            dz, dn = dz / 2, dn / 2


def _search(views, max_disp: int, radius: int, gamma: float, params, iterations: int, seed: int,
            slant: float = 1.0):
    """The planes of both views, ``(2, H, W, 3)``, and their costs ``(2, H, W)``: a loop over pixels."""
    H, W = views[0][1].shape
    state = SimpleNamespace(views=views, max_disp=max_disp, radius=radius, gamma=gamma, params=params,
                            seed=seed, steps=refinement_steps(max_disp), slant=slant)
    state.planes = np.stack([_initial_planes(H, W, max_disp, seed, view, slant) for view in (0, 1)])
    state.costs = np.zeros((2, H, W))
    for view in (0, 1):
        for y in range(H):
            for x in range(W):
                state.costs[view, y, x] = _Pixel(state, view, y, x).cost_of(state.planes[view, y, x])
    for iteration in range(iterations):
        step = 1 if iteration % 2 == 0 else -1            # even: from the top left; odd: reversed
        for view in (0, 1):
            matches = _view_matches(state.planes[1 - view], state.costs[1 - view], view)
            for y in range(H)[::step]:
                for x in range(W)[::step]:
                    p = _Pixel(state, view, y, x)
                    for yn, xn in ((y, x - step), (y - step, x)):          # spatial propagation
                        if 0 <= yn < H and 0 <= xn < W:
                            p.consider(tuple(state.planes[view, yn, xn]))
                    if matches[y, x] >= 0:                                 # view propagation
                        p.consider(from_other_view(state.planes[1 - view, y, matches[y, x]], view))
                    p.refine(iteration)
                    state.planes[view, y, x], state.costs[view, y, x] = p.plane, p.cost
    return state.planes, state.costs


def plane_disparity(planes: np.ndarray) -> np.ndarray:
    """``(..., H, W, 3)`` planes -> ``(..., H, W)`` disparities ``a x + b y + c`` at each pixel.

    >>> plane_disparity(np.tile([0.5, 1.0, 2.0], (2, 3, 1)))
    array([[2. , 2.5, 3. ],
           [3. , 3.5, 4. ]])
    """
    H, W = planes.shape[-3:-1]
    Y, X = np.mgrid[0:H, 0:W].astype(np.float64)
    return planes[..., 0] * X + planes[..., 1] * Y + planes[..., 2]


def fill_planes(disp: np.ndarray, planes: np.ndarray, max_disp: int) -> np.ndarray:
    """Fill the pixels the left-right check dropped from the planes of their neighbours.

    Parameters
    ----------
    disp : (H, W) float ndarray
        Disparity, NaN where dropped.
    planes : (H, W, 3) float ndarray
        The plane ``(a, b, c)`` of each pixel.
    max_disp : int

    Returns
    -------
    disp : (H, W) float64 ndarray
        Each NaN pixel ``p`` gets ``min(f_l(p), f_r(p))``, ``f_l`` and ``f_r`` the planes of the
        nearest valid pixels left and right of it on its row (one alone where the other is
        missing), clipped to ``[0, max_disp - 1]``; a row without a valid pixel stays NaN.

    Notes
    -----
    Section 3 of the paper: an invalidated pixel is mostly occluded, and an occluded pixel
    belongs to the background, whose plane gives the lower disparity of the two.

    Examples
    --------
    >>> planes = np.zeros((1, 4, 3))
    >>> planes[0, 0], planes[0, 3] = (0, 0, 2.0), (1.0, 0, 5.0)   # d = 2; d = x + 5
    >>> fill_planes(np.array([[2.0, np.nan, np.nan, 8.0]]), planes, 9)
    array([[2., 2., 2., 8.]])
    """
    H, W = disp.shape
    valid = np.isfinite(disp)
    cols = np.broadcast_to(np.arange(W), (H, W))
    left_of = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)               # (H, W)
    right_of = np.minimum.accumulate(np.where(valid, cols, W)[:, ::-1], axis=1)[:, ::-1]
    Y, X = np.mgrid[0:H, 0:W].astype(np.float64)
    guesses = []
    for source in (left_of, right_of):
        ok = (source >= 0) & (source < W)
        plane = planes[np.arange(H)[:, None], np.clip(source, 0, W - 1)]             # (H, W, 3)
        guesses.append(np.where(ok, plane[..., 0] * X + plane[..., 1] * Y + plane[..., 2], np.inf))
    guess = np.minimum(*guesses)
    holes = ~valid & np.isfinite(guess)
    out = disp.astype(np.float64)
    out[holes] = np.clip(guess[holes], 0, max_disp - 1)
    return out


def _weighted_median(disp, colour, holes, radius: int, gamma: float) -> np.ndarray:
    """At each hole, the median of the window's disparities weighted by Eq. (3): the smallest value
    whose cumulative weight (values in ascending order) reaches half the total."""
    out = disp.copy()
    for y, x in zip(*np.nonzero(holes), strict=True):
        weights, ys, xs = window_weights(colour, y, x, radius, gamma)
        values = disp[ys[:, None], xs[None, :]]
        known = np.isfinite(values)
        values, weights = values[known], weights[known]
        order = np.argsort(values, kind="stable")
        cum = np.cumsum(weights[order])
        out[y, x] = values[order][np.searchsorted(cum, cum[-1] / 2)]
    return out


def _check(max_disp, W, radius, alpha, gamma, tau_col, tau_grad, iterations, seed, lr_tolerance):
    check_max_disp("max_disp", max_disp, W)
    check_int("radius", radius, 0, 2**10, "a window radius in pixels, an integer in 0..1024")
    check_number("alpha", alpha, 0, 1, lo_open=False, hint=" (the gradient term's weight)")
    for name, value in (("gamma", gamma), ("tau_col", tau_col), ("tau_grad", tau_grad)):
        check_number(name, value, 0, hint=" (on the 0..255 scale of the colours)")
    check_int("iterations", iterations, 0, 1000, "an integer in 0..1000")
    check_int("seed", seed, 0, 2**63 - 1, "an integer in 0..2**63 - 1")
    check_number("lr_tolerance", lr_tolerance, 0, lo_open=False, hint=" (pixels)")


def patchmatch(left, right, max_disp: int, *, radius: int = 17, alpha: float = 0.9, gamma: float = 10.0,
               tau_col: float = 10.0, tau_grad: float = 2.0, iterations: int = 3, seed: int = 0,
               lr_tolerance: float = 1.0, plane_fill: bool = True, slanted: bool = True,
               impl: str = "auto") -> np.ndarray:
    """PatchMatch Stereo: the disparity of a slanted plane per pixel, left-right checked and filled.

    Parameters
    ----------
    left, right : (H, W) or (H, W, C) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Disparities in ``[0, max_disp - 1]``; a plane is tried at a pixel only where its disparity
        there lies in that range.
    radius : int
        The support window is ``(2 radius + 1)^2``: 35x35 as in the paper by default.
    alpha, gamma, tau_col, tau_grad : float
        Eqs. (3)-(4), on colours of 0..255: the gradient term's weight (0.9), the weights' colour
        scale (10) and the truncations of the colour (10) and gradient (2) differences.
    iterations : int
        Rounds of propagation and refinement over both views (3).
    seed : int
        Seeds :func:`uniform`: the same seed gives the same map, in either ``impl``.
    lr_tolerance : float
        The left-right check keeps a pixel whose views disagree by at most this (1 px).
    plane_fill : bool
        Fill the dropped pixels (:func:`fill_planes`) and smooth them by a weighted median with the
        weights of Eq. (3) over the same window; False leaves them NaN.  Both are named apart from
        :func:`stereo_edu.match`'s ``lr_threshold`` and ``fill``, which act on a matcher's output.
    slanted : bool
        True (the method): planes of any slant.  False keeps every plane fronto-parallel
        (``a = b = 0``): the same search, windows and refinements with the assumption of every other
        window of the book, to see what the slant alone buys.
    impl : {"auto", "compiled", "numpy"}
        ``"numpy"``: the reference loop over pixels (small images); ``"compiled"``: the Numba
        search, the pixels of each anti-diagonal in parallel (each depends only on its left and
        upper neighbours, so the result is the scan order's); ``"auto"``: compiled with Numba.

    Returns
    -------
    disp : (H, W) float32 ndarray
        ``a x + b y + c`` of each pixel's plane; NaN where the check drops it and ``plane_fill`` is
        off.

    Notes
    -----
    Eq. (1) ``d_p = a_f p_x + b_f p_y + c_f``; Eq. (2) ``m(p, f) = sum_{q in W_p} w(p, q)
    rho(q, q - d_f(q))`` (:func:`plane_cost`); Eq. (3) ``w(p, q) = exp(-||I_p - I_q||_1 / gamma)``;
    Eq. (4) ``rho`` the truncated colour and gradient differences, the gradient the grey image's
    along x, the right image read by linear interpolation.  Our choices where the paper leaves
    them open: the initial slopes are bounded by 1 px per px, refinement keeps slopes below 10, a
    match outside the other image costs ``rho``'s largest value, and view propagation tries, of the
    other view's pixels that match this one, the one of lowest cost.

    References
    ----------
    M. Bleyer, C. Rhemann and C. Rother, PatchMatch Stereo - Stereo matching with slanted support
    windows, BMVC 2011.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (7, 14, 3), dtype=np.uint8)
    >>> left = np.roll(right, 2, axis=1)                  # left[x] = right[x - 2]
    >>> disp = patchmatch(left, right, 4, radius=2, impl="numpy")
    >>> round(float(np.median(disp[1:-1, 3:-1])), 2), float(np.mean(np.rint(disp[1:-1, 3:-1]) == 2))
    (2.0, 0.96)
    """
    left, right = check_pair(left, right)
    _check(max_disp, left.shape[1], radius, alpha, gamma, tau_col, tau_grad, iterations, seed,
           lr_tolerance)
    for name, value in (("plane_fill", plane_fill), ("slanted", slanted)):
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{name} must be True or False, got {value!r}")
    slant = 1.0 if slanted else 0.0
    impl = resolve(impl)
    views = _views(left, right)
    params = (float(alpha), float(tau_col), float(tau_grad))
    if impl == "compiled":
        from .._compiled.patchmatch import search, weighted_median

        planes, _ = search(views[0][0], views[0][1], views[1][0], views[1][1], max_disp, radius,
                           float(gamma), *params, iterations, seed, REFINE_DRAW, slant)
    else:
        planes, _ = _search(views, max_disp, radius, float(gamma), params, iterations, seed, slant)
    disp_left, disp_right = plane_disparity(planes)
    disp = lr_check(disp_left, disp_right, threshold=lr_tolerance)
    if plane_fill:
        holes = ~np.isfinite(disp)
        disp = fill_planes(disp, planes[0], max_disp)
        holes &= np.isfinite(disp)
        if impl == "compiled":
            disp = weighted_median(disp, views[0][0], holes, radius, float(gamma))
        else:
            disp = _weighted_median(disp, views[0][0], holes, radius, float(gamma))
    return disp.astype(np.float32)

