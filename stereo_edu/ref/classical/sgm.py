"""Semi-global matching: a cost volume aggregated along straight 1D paths.

Each path ``r`` runs a dynamic programme along its scanlines that pays ``P1``
for a disparity change of one pixel and ``P2`` for any larger jump, either one
number or a penalty map of one per pixel; the paths are summed.  The fast
implementation steps through each path one whole line at a time, in a layout
where that line is a block of contiguous rows, and writes into preallocated
buffers; ``impl="plain"`` is the same recursion written for reading;
``impl="compiled"`` runs it as a Numba loop (:mod:`stereo_edu.ref._compiled.sgm`);
the tests hold the three equal, and ``bench/classical.py`` times them.
"""

from __future__ import annotations

import numbers

import numpy as np

from ...checks import as_image, check_bool, check_number, check_volume, describe
from ..cost import to_grey
from ..impl import resolve

__all__ = ["sgm", "DIRECTIONS_4", "DIRECTIONS_8", "DEFAULT_P1", "DEFAULT_P2"]

#: Path directions ``r = (dy, dx)``: the step from the previous pixel ``p - r`` to ``p``.
DIRECTIONS_4 = ((0, 1), (0, -1), (1, 0), (-1, 0))
DIRECTIONS_8 = DIRECTIONS_4 + ((1, 1), (1, -1), (-1, 1), (-1, -1))

#: Defaults for costs in [0, 1], chosen on Motorcycle (8 paths, winner-take-all bad-2) as the best
#: compromise between AD (best alone at 0.03 / 0.3) and census 7x7 / 48 bits (best alone at 0.24 / 1.2).
DEFAULT_P1 = 0.04
DEFAULT_P2 = 0.5


#: The implementations of :func:`sgm`; "auto" is "compiled" where Numba imports, else "fast".
SGM_IMPLS = ("auto", "compiled", "fast", "plain")


def check_paths(paths) -> tuple[tuple[int, int], ...]:
    """SGM's ``paths``: 4, 8 or distinct directions ``(dy, dx)`` of :data:`DIRECTIONS_8`, as directions."""
    if isinstance(paths, numbers.Integral) and not isinstance(paths, bool) and paths in (4, 8):
        return DIRECTIONS_4 if paths == 4 else DIRECTIONS_8
    try:
        dirs = tuple((int(dy), int(dx)) for dy, dx in paths)
    except (TypeError, ValueError):
        dirs = ()
    if not dirs or len(set(dirs)) != len(dirs) or not set(dirs) <= set(DIRECTIONS_8):
        raise ValueError(f"paths must be 4, 8 or a sequence of distinct directions (dy, dx) from "
                         f"{DIRECTIONS_8}, got {paths!r}")
    return dirs


def _check_penalty(name: str, value, lo: float, shape: tuple[int, int]):
    """One penalty: a number ``>= lo`` (a float), or an (H, W) map of finite values ``>= 0`` (float64)."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]                                       # a NumPy scalar
    if not isinstance(value, np.ndarray):
        if isinstance(value, list | tuple):
            raise ValueError(f"{name} must be a number >= {lo:g} or an (H, W) = {shape} ndarray (a penalty "
                             f"map), got a {type(value).__name__}: pass np.asarray({name})")
        return check_number(name, value, lo, lo_open=False)
    if value.shape != tuple(shape) or value.dtype.kind not in "fiu":
        raise ValueError(f"{name} as a penalty map must be a float ndarray of the cost's (H, W) = {shape}, "
                         f"got {describe(value)}")
    value = value.astype(np.float64)                            # a copy: the caller's map stays theirs
    if not np.isfinite(value).all():
        raise ValueError(f"{name} as a penalty map must hold finite values >= 0, got "
                         f"{np.count_nonzero(~np.isfinite(value))} NaN or infinite values")
    if value.min() < 0:
        raise ValueError(f"{name} as a penalty map must hold finite values >= 0, got a minimum of "
                         f"{value.min():g}")
    return value


def check_penalties(p1, p2, shape: tuple[int, int]) -> tuple:
    """SGM's ``p1`` and ``p2``, each a number ``>= 0`` or an (H, W) penalty map of them.

    Two numbers also need ``p2 >= p1``; with a map the rule ``P2 = max(P1, ...)`` of
    :func:`sgm` takes care of that pixel by pixel.  Returns floats, and maps as new
    (H, W) float64 arrays.
    """
    p1 = _check_penalty("p1", p1, 0.0, shape)
    p2 = _check_penalty("p2", p2, p1 if np.ndim(p1) == 0 else 0.0, shape)
    return p1, p2


def _at(penalty, index):
    """A penalty at ``index``: itself if a number, else that part of its map."""
    return penalty if np.ndim(penalty) == 0 else penalty[index]


def grey_levels(left: np.ndarray) -> np.ndarray:
    """The (H, W) float64 intensity that adaptive P2 compares: the channel mean of a checked
    (H, W, C) image, in grey levels 0..255 (every implementation of SGM takes it from here)."""
    return to_grey(left, np.float64) * 255


def _p2_maps(left, dirs, p1, p2, H: int, W: int) -> dict:
    """Per direction, ``P2(p) = max(P1(p), P2(p) / max(1, |I(p) - I(p - r)|))`` as an (H, W) map
    (``p1``, ``p2`` numbers or (H, W) maps; ``I`` in grey levels)."""
    grey = grey_levels(left)
    maps = {}
    for dy, dx in dirs:
        diff = np.ones((H, W))                     # where p - r is outside, P2 is never used
        ys, yp = slice(max(dy, 0), H + min(dy, 0)), slice(max(-dy, 0), H + min(-dy, 0))
        xs, xp = slice(max(dx, 0), W + min(dx, 0)), slice(max(-dx, 0), W + min(-dx, 0))
        diff[ys, xs] = np.abs(grey[ys, xs] - grey[yp, xp])
        maps[dy, dx] = np.maximum(p1, p2 / np.maximum(diff, 1.0))
    return maps


def _step_plain(prev: np.ndarray, cost: np.ndarray, p1, p2) -> np.ndarray:
    """Hirschmüller's Eq. 13 for one line: ``prev`` is L_r(p - r, .) and ``cost`` C(p, .), both (D, N);
    ``p1``, ``p2`` numbers or the line's (N,) penalties."""
    m = prev.min(axis=0)                                            # (N,) min_k L_r(p - r, k)
    lower = np.full_like(prev, np.inf)
    lower[1:] = prev[:-1] + p1                                      # from d - 1
    upper = np.full_like(prev, np.inf)
    upper[:-1] = prev[1:] + p1                                      # from d + 1
    jump = np.broadcast_to(m + p2, prev.shape)
    return cost + np.minimum(np.minimum(prev, jump), np.minimum(lower, upper)) - m


def _path_plain(cost: np.ndarray, r, p1, p2) -> np.ndarray:
    """L_r over the whole (D, H, W) volume, one line of pixels at a time in the natural layout."""
    D, H, W = cost.shape
    dy, dx = r
    p2 = np.broadcast_to(p2, (H, W))
    L = cost.copy()                                 # a path starts where p - r is outside: L = C
    if dy == 0:                                     # horizontal: the lines are columns
        xs = range(1, W) if dx > 0 else range(W - 2, -1, -1)
        for x in xs:
            L[:, :, x] = _step_plain(L[:, :, x - dx], cost[:, :, x], _at(p1, np.s_[:, x]), p2[:, x])
        return L
    xs, xp = slice(max(dx, 0), W + min(dx, 0)), slice(max(-dx, 0), W + min(-dx, 0))
    ys = range(1, H) if dy > 0 else range(H - 2, -1, -1)
    for y in ys:                                    # vertical or diagonal: the lines are rows
        L[:, y, xs] = _step_plain(L[:, y - dy, xp], cost[:, y, xs], _at(p1, np.s_[y, xs]), p2[y, xs])
    return L


def _sweep(vol, out, forward: bool, shift: int, p1, p2) -> None:
    """Add one path's L_r into ``out``; both (D, A, B), stepping over A, previous pixel at b - shift.

    ``p1`` and ``p2`` are each a scalar or an (A, B) map.  Ten whole-line NumPy calls per step,
    all in place on (D, B) buffers that stay in cache.
    """
    D, A, B = vol.shape
    n = B - abs(shift)
    src = slice(0, n) if shift > 0 else slice(B - n, B)     # in the previous line
    dst = slice(B - n, B) if shift > 0 else slice(0, n)     # in the current line
    start = 0 if shift > 0 else B - 1                       # the one pixel whose path starts here
    prev, cur = np.empty((D, B), vol.dtype), np.empty((D, B), vol.dtype)
    best, near = np.empty((D, n), vol.dtype), np.full((D, n), np.inf, vol.dtype)
    m, jump = np.empty(n, vol.dtype), np.empty(n, vol.dtype)
    order = range(A) if forward else range(A - 1, -1, -1)
    prev[:] = vol[:, order[0]]
    out[:, order[0]] += prev
    for a in order[1:]:
        lp = prev[:, src]                                   # (D, n) L_r(p - r, .)
        np.min(lp, axis=0, out=m)
        np.add(m, _at(p2, np.s_[a, dst]), out=jump)
        if D > 1:                                           # else near stays inf
            np.minimum(lp[:-2], lp[2:], out=near[1:-1])     # best of d - 1 and d + 1
            near[0], near[-1] = lp[1], lp[-2]
            near += _at(p1, np.s_[a, dst])
        np.minimum(lp, jump, out=best)
        np.minimum(best, near, out=best)
        best -= m
        np.add(vol[:, a, dst], best, out=cur[:, dst])
        if shift:
            cur[:, start] = vol[:, a, start]
        out[:, a] += cur
        prev, cur = cur, prev


def _sgm_fast(cost, dirs, p1, p2maps) -> np.ndarray:
    out = np.zeros_like(cost)
    rows = [r for r in dirs if r[0] != 0]
    cols = [r for r in dirs if r[0] == 0]
    for dy, dx in rows:                             # lines are rows of the (D, H, W) volume
        _sweep(cost, out, dy > 0, dx, p1, p2maps.get((dy, dx), p2maps[None]))
    if cols:                                        # lines are rows of the (D, W, H) volume
        vol_t = np.ascontiguousarray(cost.transpose(0, 2, 1))          # (D, W, H)
        out_t = np.zeros_like(vol_t)
        p1_t = p1 if np.ndim(p1) == 0 else p1.T
        for dy, dx in cols:
            p2 = p2maps.get((dy, dx), p2maps[None])
            _sweep(vol_t, out_t, dx > 0, 0, p1_t, p2 if np.ndim(p2) == 0 else p2.T)
        out += out_t.transpose(0, 2, 1)
    return out


def sgm(cost: np.ndarray, left: np.ndarray | None = None, right: np.ndarray | None = None, *,
        p1: float | np.ndarray = DEFAULT_P1, p2: float | np.ndarray = DEFAULT_P2, paths=8,
        adaptive_p2: bool = False, impl: str = "auto") -> np.ndarray:
    """Semi-global matching: the cost summed along 4 or 8 path directions.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost in [0, 1] (the scale of the defaults); lower is better.
    left : (H, W) or (H, W, 3) ndarray, optional
        The reference image; needed only with ``adaptive_p2``.
    right : ndarray, optional
        Unused; accepted so that SGM has the signature of every aggregation.
    p1 : float or (H, W) float ndarray
        Penalty for a disparity change of 1 px between neighbours on a path: one number
        ``>= 0``, or a penalty map of finite values ``>= 0``, ``p1[y, x]`` at pixel ``(y, x)``.
    p2 : float or (H, W) float ndarray
        Penalty for a larger change (the base of P2 with ``adaptive_p2``): one number,
        at least ``p1`` when ``p1`` is a number too, or a penalty map of finite values ``>= 0``;
        P2 is never below P1 at a pixel (Notes).
    paths : {8, 4} or sequence of (dy, dx)
        8: horizontal, vertical and diagonal paths, both ways (``DIRECTIONS_8``);
        4: horizontal and vertical only; or any distinct directions of ``DIRECTIONS_8``,
        ``(0, 1)`` being the path that runs from left to right.
    adaptive_p2 : bool
        Lower P2 across intensity edges of ``left``, where disparity jumps are likely.
    impl : {"auto", "compiled", "fast", "plain"}
        ``"plain"`` is the readable version, one path at a time in the natural layout;
        ``"fast"`` the same recursion in whole-line NumPy steps; ``"compiled"`` a Numba
        loop over both halves of the paths on two threads; ``"auto"`` (the default) is
        ``"compiled"`` where Numba is installed, else ``"fast"``.

    Returns
    -------
    cost : (D, H, W) ndarray, dtype of ``cost`` (float16 becomes float32)
        ``(1 / n) sum_r L_r(p, d)`` over the ``n`` paths; lower is better.

    Notes
    -----
    Eq. 13 of Hirschmüller (2008), for each path direction ``r``::

        L_r(p, d) = C(p, d) + min(L_r(p - r, d), L_r(p - r, d - 1) + P1, L_r(p - r, d + 1) + P1,
                                  min_i L_r(p - r, i) + P2) - min_k L_r(p - r, k)

    with ``L_r(p, d) = C(p, d)`` where ``p - r`` lies outside the image.  Hirschmüller
    sums the paths (his Eq. 14); dividing the sum by the number of paths instead keeps
    the scale of the cost, so that a constant cost ``c`` stays ``c`` (each ``L_r`` is
    then ``c``) and P1, P2 mean the same for 4 and 8 paths.  Subtracting the minimum
    bounds ``L_r`` by ``max C + max P2`` without moving its argmin.

    The penalties of the step into pixel ``p`` (from ``p - r``) are those of ``p``:
    ``P1(p)`` is ``p1`` or ``p1[p]``, ``P2base(p)`` is ``p2`` or ``p2[p]``, and::

        P2(p, r) = max(P1(p), P2base(p) / max(1, |I(p) - I(p - r)|))    with adaptive_p2
        P2(p, r) = max(P1(p), P2base(p))                                without

    with ``I`` the mean of the colour channels of ``left`` in grey levels 0..255
    (Hirschmüller's ``P2'/|I_p - I_q|``, bounded by P2 where the image is flat; the
    difference counts as 1 where ``p - r`` lies outside, where no step uses P2).  With
    two numbers ``p2 >= p1`` makes the second rule ``P2 = p2``.  The speed of each
    version against OpenCV's box filter: ``python bench/classical.py``.

    References
    ----------
    H. Hirschmüller, "Stereo processing by semiglobal matching and mutual
    information", IEEE TPAMI 30(2), 2008.

    Examples
    --------
    >>> cost = np.full((3, 2, 4), 0.5, np.float32)
    >>> cost[1, :, 1] = 0.0                      # one confident pixel per row
    >>> out = sgm(cost, p1=0.1, p2=1.0, paths=[(0, 1)])
    >>> out.argmin(axis=0)                       # the left-to-right path carries d = 1 on
    array([[0, 1, 1, 1],
           [0, 1, 1, 1]])
    >>> float(sgm(np.full((3, 2, 4), 0.5), paths=4).max())    # a constant stays constant
    0.5
    >>> p1 = np.full((2, 4), 0.1)                # a penalty map: P1 per pixel
    >>> p1[:, 2] = 0.6                           # no change into column 2 below 0.6
    >>> sgm(cost, p1=p1, p2=1.0, paths=[(0, 1)])[:, 0, 2]    # 0.6, 0.5, 0.6 with p1=0.1
    array([1. , 0.5, 1. ], dtype=float32)
    """
    cost = check_volume("cost", cost)
    if cost.dtype not in (np.float32, np.float64):
        cost = cost.astype(np.float32)
    D, H, W = cost.shape
    p1, p2 = check_penalties(p1, p2, (H, W))
    dirs = check_paths(paths)
    impl = resolve(impl, SGM_IMPLS, fallback="fast")
    if check_bool("adaptive_p2", adaptive_p2):
        if left is None:
            raise ValueError("adaptive_p2=True needs the left image: pass left (H, W) or (H, W, 3)")
        left = as_image(left, "left")
        if left.shape[:2] != (H, W):
            raise ValueError(f"left has size {left.shape[:2]} but cost has (H, W) = {(H, W)}")
    if impl == "compiled":
        from .._compiled import sgm as _compiled

        p2_stack = _compiled.p2_stack(grey_levels(left) if adaptive_p2 else None, dirs, p1, p2, (H, W),
                                      cost.dtype)
        return _compiled.sgm(cost, dirs, p1, p2_stack)                # divided by len(dirs) there
    p2maps = {None: p2}
    if np.ndim(p1) or np.ndim(p2):                  # P2 = max(P1, P2base), made in float64 as compiled
        # and then added as a number p2 is: by "plain" in float64, by "fast" in the cost's dtype
        p2maps[None] = np.maximum(p1, p2) if impl == "plain" else np.maximum(p1, p2).astype(cost.dtype)
    if adaptive_p2:
        p2maps.update({r: m.astype(cost.dtype) for r, m in _p2_maps(left, dirs, p1, p2, H, W).items()})
    p1 = p1 if np.ndim(p1) == 0 else p1.astype(cost.dtype)
    if impl == "plain":
        total = sum(_path_plain(cost, r, p1, p2maps.get(r, p2maps[None])) for r in dirs)
    else:
        total = _sgm_fast(cost, dirs, p1, p2maps)
    total *= cost.dtype.type(1 / len(dirs))
    return total
