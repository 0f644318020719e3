"""Learned aggregation with the support of real windows, in NumPy: classical windows as proposals.

The paper's proposal stream (:mod:`stereo_edu.ref.network.two_stream`) filters the cost
with a 3x1x1, a 1x3x1 and a 1x1x3 convolution, so each proposal sees a 3x3x3
neighbourhood: after the paper's deep 3D network that is enough, on a raw
classical cost it is no aggregation at all (chapter 05 draws it).  Here the
proposals are classical aggregation windows of the cost -- boxes of several
sizes and guided filters, 3x3 to 33x33 pixels -- and what is learned is
the guidance stream that weighs them at every pixel, from the image and from
how confident each proposal is there.  So the learned part chooses, per pixel,
how large a window and whether to follow the image edges: what the
adaptive-window methods of chapter 02 hand-design.

Twin of :mod:`stereo_edu.nn.network.windows`.  Cost ``(D, H, W)``, image ``(H, W, 3)``
in [0, 1], proposals ``(G, D, H, W)``, confidence ``(2 G, H, W)``, guidance
``(G, H, W)``.
"""

from __future__ import annotations

import math

import numpy as np

from ...checks import check_volume, describe
from ..classical.box import box
from ..classical.guided import guided
from .two_stream import as_rgb, fuse, guidance

__all__ = ["WINDOWS", "GUIDED_EPS", "MARGIN_SCALE", "parse_windows", "window_name", "slant", "slant_shifts",
           "window_proposals", "confidence", "window_stream", "proposals_hwd", "confidence_hwd",
           "fuse_wta_hwd", "confidence_dhw", "fuse_soft_argmin", "choice_loss"]

#: The default proposals: boxes of 3 to 33 pixels and guided filters of 9 x 9 and 19 x 19 (radius 4 and 9).
#: Chosen by measurement on the census cost of Motorcycle (chapter 05): the best of these per pixel,
#: chosen by hindsight, would score 8.35 % bad-2, the best single one (guided:9) 11.41 %.
WINDOWS = ("box:1", "box:2", "box:4", "box:8", "box:16", "guided:4", "guided:9")

#: The guided filter's regulariser in the proposals: the library's default (a variance of the guide).
GUIDED_EPS = 1e-4

#: The margin of a proposal (its second-best cost minus its best) is multiplied by this before the
#: guidance sees it: on census costs margins are 0.01-0.1, the image and the best cost about 0.5.
MARGIN_SCALE = 10.0

_KINDS = ("box", "guided", "slant")

#: The most channels OpenCV's Python binding passes to a filter in one image.
_CV_CHANNELS = 128


_WINDOW_HELP = "'box:R' (R >= 0), 'guided:R' (R >= 1) or 'slant:R:G' (|G| <= 4)"


def parse_windows(windows) -> tuple[tuple, ...]:
    """``("box:4", "slant:4:0.5")`` as ``(("box", 4, 0.0), ("slant", 4, 0.5))``: ``(kind, radius, gradient)``.

    Each window checked; the gradient is 0 but for ``"slant"``.

    Examples
    --------
    >>> parse_windows(["box:1", "guided:9", "slant:4:0.5"])
    (('box', 1, 0.0), ('guided', 9, 0.0), ('slant', 4, 0.5))
    >>> parse_windows(["cross:3"])
    Traceback (most recent call last):
    ...
    ValueError: windows must be 'box:R' (R >= 0), 'guided:R' (R >= 1) or 'slant:R:G' (|G| <= 4), got 'cross:3'
    """
    if isinstance(windows, str) or not isinstance(windows, (tuple, list)) or not windows:
        raise ValueError(f"windows must be a non-empty list of 'box:R' / 'guided:R' / 'slant:R:G', "
                         f"got {describe(windows)}")
    out = []
    for spec in windows:
        parts = str(spec).split(":") if isinstance(spec, str) else []
        kind = parts[0] if parts else ""
        ok = kind in _KINDS and len(parts) == (3 if kind == "slant" else 2) and parts[1].isdigit()
        gradient = 0.0
        if ok and kind == "slant":
            try:
                gradient = float(parts[2])
            except ValueError:
                ok = False
            ok = ok and math.isfinite(gradient) and abs(gradient) <= 4
        if not ok or int(parts[1]) < (0 if kind == "box" else 1):
            raise ValueError(f"windows must be {_WINDOW_HELP}, got {spec!r}")
        out.append((kind, int(parts[1]), gradient))
    if len(set(out)) != len(out):
        raise ValueError(f"windows must not repeat a window, got {list(windows)!r}")
    return tuple(out)


def window_name(spec: tuple) -> str:
    """The text of one parsed window: ``("slant", 4, 0.5)`` as ``"slant:4:0.5"``, ``("box", 2, 0.0)`` as
    ``"box:2"``."""
    kind, radius, gradient = spec
    return f"{kind}:{radius}:{gradient:g}" if kind == "slant" else f"{kind}:{radius}"


def slant_shifts(radius: int, gradient: float) -> list[tuple[int, int]]:
    """``(dy, s)`` for the rows ``dy = -R .. R`` of a slanted window: row ``y + dy`` is read at
    disparity ``d + s``, ``s = round(G dy)`` (half away from zero)."""
    return [(dy, int(math.copysign(math.floor(abs(gradient * dy) + 0.5), gradient * dy)))
            for dy in range(-radius, radius + 1)]


def slant(cost: np.ndarray, radius: int, gradient: float) -> np.ndarray:
    """The box of radius R over a plane whose disparity grows by G per row: a window that is not
    fronto-parallel.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
    radius : int
        The window is ``(2 R + 1)`` pixels square.
    gradient : float
        G, the disparity change per row down the image (a road seen by a level camera: about 0.5-1
        px a row on KITTI near the car); 0 gives :func:`stereo_edu.ref.classical.aggregate.box`.

    Returns
    -------
    cost : (D, H, W) ndarray, the dtype of ``cost``
        ``out[d, y, x] = mean over the window of cost[d + round(G dy), y + dy, x + dx]``, the
        mean of the pixels that lie in the image and in the range ``0 .. D - 1``.

    Notes
    -----
    A fronto-parallel box adds, for hypothesis d, the costs of d at every pixel of the window;
    on a slanted surface the true disparity differs from row to row, so the box blurs the
    minimum, and on KITTI's road, whose disparity grows by nearly a pixel a row, a window of
    19 rows misses it by several.  This window reads each row at its own disparity (Bleyer et
    al.'s slanted support windows, for one vertical slant): first the mean along the row, then
    the rows added at their shifts.  A constant cost stays constant.

    Examples
    --------
    >>> cost = np.ones((4, 3, 2))
    >>> cost[1, 0], cost[2, 1], cost[3, 2] = 0, 0, 0            # d = 1, 2, 3 on rows 0, 1, 2
    >>> slant(cost, 1, 1.0)[:, 1, 0].argmin(), slant(cost, 1, 0.0)[:, 1, 0].argmin()
    (np.int64(2), np.int64(1))
    """
    cost = check_volume("cost", cost)
    D, H, W = cost.shape
    k = min(radius, W - 1)
    csum = np.concatenate([np.zeros((D, H, 1), cost.dtype), np.cumsum(cost, axis=2, dtype=cost.dtype)],
                          axis=2)
    x = np.arange(W)
    lo, hi = np.maximum(x - k, 0), np.minimum(x + k, W - 1) + 1
    row_mean = (csum[:, :, hi] - csum[:, :, lo]) / (hi - lo).astype(cost.dtype)          # (D, H, W)
    total = np.zeros_like(row_mean)
    count = np.zeros((D, H, 1), cost.dtype)
    for dy, shift in slant_shifts(radius, gradient):
        y0, y1 = max(0, -dy), min(H, H - dy)                                  # rows y with y + dy inside
        d0, d1 = max(0, -shift), min(D, D - shift)                            # hypotheses with d + s inside
        if y0 >= y1 or d0 >= d1:
            continue
        total[d0:d1, y0:y1] += row_mean[d0 + shift:d1 + shift, y0 + dy:y1 + dy]
        count[d0:d1, y0:y1] += 1
    return total / count


def window_proposals(cost: np.ndarray, image: np.ndarray, windows=WINDOWS) -> np.ndarray:
    """The proposals: each window of ``windows`` applied to the cost.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        The matching cost ``C0``; lower is better.
    image : (H, W, 3) ndarray
        The left image (the guided filter's guide), uint8 or float in [0, 1].
    windows : sequence of str
        ``"box:R"`` (:func:`stereo_edu.ref.classical.aggregate.box`, radius R; ``"box:0"`` is the cost
        itself, for a cost that is already aggregated) and ``"guided:R"``
        (:func:`stereo_edu.ref.classical.aggregate.guided`, radius R, eps :data:`GUIDED_EPS`).

    Returns
    -------
    proposals : (G, D, H, W) ndarray
        ``G = len(windows)``, in the dtype of ``cost``.

    Notes
    -----
    A radius that reaches past the image, ``R >= min(H, W)``, is cut to ``min(H, W) - 1``:
    every window then already holds the whole image along that side, so nothing changes.
    Both windows are linear in the cost and keep a constant cost constant, so every
    proposal, and any convex mixture of them, does too.

    Examples
    --------
    >>> P = window_proposals(np.full((2, 5, 6), 0.5), np.zeros((5, 6, 3)), ["box:1", "guided:40"])
    >>> P.shape, float(np.abs(P - 0.5).max()) < 1e-12
    ((2, 2, 5, 6), True)
    """
    cost = check_volume("cost", cost)
    specs = parse_windows(windows)
    image = as_rgb(image, np.float64)
    if image.shape[:2] != cost.shape[1:]:
        raise ValueError(f"image must have size (H, W) = {cost.shape[1:]} to match cost, "
                         f"got {image.shape[:2]}")
    limit = min(cost.shape[1:]) - 1
    out = []
    for kind, radius, gradient in specs:
        r = max(1, min(radius, limit))
        if kind == "box" and radius == 0:
            out.append(cost)
        elif kind == "slant":
            out.append(slant(cost, radius, gradient))
        else:
            out.append(box(cost, radius=r) if kind == "box"
                       else guided(cost, image, radius=r, eps=GUIDED_EPS, impl="plain"))
    return np.stack(out).astype(cost.dtype, copy=False)


def confidence(proposals: np.ndarray) -> np.ndarray:
    """What the guidance learns from besides the image: each proposal's best cost and its margin.

    Parameters
    ----------
    proposals : (G, D, H, W) float ndarray

    Returns
    -------
    features : (2 G, H, W) ndarray
        Channels ``0 .. G-1``: ``m1 = min_d P_g``, how well proposal g matches at its best;
        channels ``G .. 2G-1``: ``MARGIN_SCALE * (m2 - m1)``, with ``m2`` the lowest cost of
        ``P_g`` at least 2 disparities away from its arg-min (the first, if several): how
        clearly the best hypothesis stands out of the rest.  0 where ``D < 3`` leaves no such
        hypothesis.

    Notes
    -----
    A small window matches the fine structure, but on a textureless patch its best cost
    hardly stands out (a small margin); a large window has a clear margin there and blurs
    depth edges.  The two numbers per proposal are the classic confidence measures of
    the matching literature (the matching cost and the peak ratio, in a difference form):
    with them, a learned selection can prefer, at each pixel, the proposal that is sure.
    They depend on the range only through the hypotheses it adds.

    Examples
    --------
    >>> P = np.array([3.0, 0.0, 1.0, 2.0, 0.5]).reshape(1, 5, 1, 1)
    >>> confidence(P).ravel()              # best 0 at d = 1; best at |d - 1| >= 2: 0.5 at d = 4
    array([0., 5.])
    """
    if not isinstance(proposals, np.ndarray) or proposals.ndim != 4:
        raise ValueError(f"proposals must be a (G, D, H, W) array, got {describe(proposals)}")
    G, D, H, W = proposals.shape
    best = proposals.argmin(axis=1)                                            # (G, H, W)
    m1 = np.take_along_axis(proposals, best[:, None], axis=1)[:, 0]            # (G, H, W)
    d = np.arange(D).reshape(1, D, 1, 1)
    far = np.abs(d - best[:, None]) >= 2                                       # (G, D, H, W)
    m2 = np.where(far, proposals, np.inf).min(axis=1)
    margin = np.where(np.isfinite(m2), m2 - m1, 0.0)
    return np.concatenate([m1, margin * MARGIN_SCALE]).astype(proposals.dtype, copy=False)


def window_stream(params: dict[str, np.ndarray], cost: np.ndarray, image: np.ndarray, *,
                  windows=WINDOWS, prefix: str = "") -> np.ndarray:
    """Learned aggregation over classical windows: ``sum_g G_g * window_g(C0)``.

    Parameters
    ----------
    params : dict of str to ndarray
        A :class:`stereo_edu.nn.network.windows.WindowStream` state dict as NumPy arrays
        (``guidance.conv1.weight`` ``(width, 3 + 2 G, 5, 5)`` ...).
    cost : (D, H, W) float ndarray
        The matching cost ``C0``.
    image : (H, W, 3) ndarray
        The left image, uint8 or float in [0, 1].
    windows : sequence of str
        The proposals, as :func:`window_proposals`.
    prefix : str
        Key prefix of the module in ``params`` (``"aggregation."`` in a full model).

    Returns
    -------
    cost : (D, H, W) ndarray
        The aggregated cost, in the dtype of ``cost``.

    Notes
    -----
    Algorithm 1 of the paper with its step 1-4 replaced: the proposals are
    :func:`window_proposals`, fixed; the guidance stream is the paper's (steps 5-7: a 5x5,
    a 3x3 and a 1x1 convolution, a softmax over G), fed with the image and
    :func:`confidence` of the proposals; the fusion is the guidance-weighted sum
    (:func:`stereo_edu.ref.network.two_stream.fuse` with ``"sum"``: with fixed costs, the paper's
    max would pick the worst-looking proposal).  The result is a per-pixel convex mixture
    of windows, so a constant cost stays constant.

    Examples
    --------
    >>> G, w = 2, 2
    >>> p = {"guidance.conv1.weight": np.zeros((w, 3 + 2 * G, 5, 5)), "guidance.conv1.bias": np.zeros(w),
    ...      "guidance.conv2.weight": np.zeros((w, w, 3, 3)), "guidance.conv2.bias": np.zeros(w),
    ...      "guidance.conv3.weight": np.zeros((G, w, 1, 1)), "guidance.conv3.bias": np.zeros(G)}
    >>> out = window_stream(p, np.full((3, 4, 5), 0.25), np.zeros((4, 5, 3)), windows=["box:1", "box:2"])
    >>> out.shape, float(np.abs(out - 0.25).max()) < 1e-12
    ((3, 4, 5), True)
    """
    cost = check_volume("cost", cost)
    image = as_rgb(image, cost.dtype)
    if image.shape != cost.shape[1:] + (3,):
        raise ValueError(f"image must have shape (H, W, 3) = {cost.shape[1:] + (3,)} to match cost, "
                         f"got {image.shape}")
    P = window_proposals(cost, image, windows)                                 # (G, D, H, W)
    g = guidance(params, image, prefix=prefix + "guidance.", extra=confidence(P))   # (G, H, W)
    if g.shape[0] != P.shape[0]:
        raise ValueError(f"params give {g.shape[0]} guidance channels for {P.shape[0]} windows")
    return fuse(P, g, "sum")


def proposals_hwd(cost: np.ndarray, image: np.ndarray, windows=WINDOWS) -> np.ndarray:
    """:func:`window_proposals` of a cost in the ``(H, W, D)`` layout, as ``(G, H, W, D)`` float32.

    The layout of :func:`stereo_edu.ref.classical.fused.ad_census_sgm_volume`: OpenCV's box filter takes a
    float32 ``(H, W, D)`` array as an image of D channels (up to 128 a call), so each box is one
    call per 128 hypotheses, with the windows cut by the border divided by their in-image count,
    as :func:`stereo_edu.ref.classical.box.box`.  A guided filter goes through the ``(D, H, W)`` layout
    (:func:`stereo_edu.ref.classical.guided.guided`).  Equal to :func:`window_proposals` to float32 rounding.

    Parameters
    ----------
    cost : (H, W, D) float32 ndarray
        The matching cost ``C0`` with the hypotheses last; lower is better.
    image : (H, W, 3) ndarray
        The left image, uint8 or float in [0, 1]: the guided filters' guide (only they read it).
    windows : sequence of str
        The proposals, ``"box:R"``, ``"guided:R"`` and ``"slant:R:G"``, as
        :func:`parse_windows` reads them; :data:`WINDOWS` by default.

    Returns
    -------
    proposals : (G, H, W, D) float32 ndarray
        ``G = len(windows)``.

    Examples
    --------
    >>> P = proposals_hwd(np.full((5, 6, 2), 0.5, np.float32), np.zeros((5, 6, 3)), ["box:0", "box:1"])
    >>> P.shape, float(np.abs(P - 0.5).max()) < 1e-6
    ((2, 5, 6, 2), True)
    """
    from ..classical.box import window_count

    if not isinstance(cost, np.ndarray) or cost.ndim != 3 or cost.dtype != np.float32:
        raise ValueError(f"cost must be a float32 (H, W, D) array, got {describe(cost)}")
    H, W, D = cost.shape
    specs = parse_windows(windows)
    limit = min(H, W) - 1
    out = np.empty((len(specs), H, W, D), np.float32)
    dhw = None                                         # one transpose serves every guided filter
    for g, (kind, radius, gradient) in enumerate(specs):
        r = max(1, min(radius, limit))
        if kind == "box" and radius == 0:
            out[g] = cost
        elif kind == "slant":
            _slant_hwd(cost, radius, gradient, out[g])
        elif kind == "box":
            _mean_hwd(cost, (r, r), (1 / window_count((H, W), r)).astype(np.float32)[..., None], out[g])
        else:
            dhw = np.ascontiguousarray(cost.transpose(2, 0, 1)) if dhw is None else dhw
            out[g] = guided(dhw, image, radius=r, eps=GUIDED_EPS).transpose(1, 2, 0)
    return out


def _mean_hwd(cost: np.ndarray, radii: tuple[int, int], inv_count: np.ndarray, out: np.ndarray) -> None:
    """The window sums of an ``(H, W, D)`` float32 cost over ``(2 ry + 1) x (2 rx + 1)``, zeros outside,
    times ``inv_count`` (broadcast over D), into ``out``: OpenCV's box filter, 128 channels a call
    (the most its Python binding passes)."""
    import cv2

    H, W, D = cost.shape
    ry, rx = radii
    for d0 in range(0, D, _CV_CHANNELS):
        part = cost if D <= _CV_CHANNELS else np.ascontiguousarray(cost[:, :, d0:d0 + _CV_CHANNELS])
        summed = cv2.boxFilter(part, -1, (2 * rx + 1, 2 * ry + 1), normalize=False,
                               borderType=cv2.BORDER_CONSTANT)
        np.multiply(summed.reshape(H, W, -1), inv_count, out=out[:, :, d0:d0 + _CV_CHANNELS])


def _slant_hwd(cost: np.ndarray, radius: int, gradient: float, out: np.ndarray) -> None:
    """:func:`slant` of an ``(H, W, D)`` float32 cost into ``out`` of its shape."""
    from ..classical.box import window_count
    from ..impl import available

    H, W, D = cost.shape
    k = min(radius, W - 1)
    rows = np.empty_like(cost)                                                    # the means along each row
    _mean_hwd(cost, (0, k), (1 / window_count((1, W), k)).astype(np.float32).reshape(1, W, 1), rows)

    if available():
        from .._compiled.windows import slant_rows_hwd

        dys, shifts = (np.array(v, np.int64) for v in zip(*slant_shifts(radius, gradient), strict=True))
        slant_rows_hwd(rows, dys, shifts, out)
        return
    out[:] = 0
    count = np.zeros((H, 1, D), np.float32)
    for dy, shift in slant_shifts(radius, gradient):
        y0, y1 = max(0, -dy), min(H, H - dy)
        d0, d1 = max(0, -shift), min(D, D - shift)
        if y0 >= y1 or d0 >= d1:
            continue
        out[y0:y1, :, d0:d1] += rows[y0 + dy:y1 + dy, :, d0 + shift:d1 + shift]
        count[y0:y1, :, d0:d1] += 1
    out /= count


def confidence_hwd(proposals: np.ndarray) -> np.ndarray:
    """:func:`confidence` of proposals in the ``(G, H, W, D)`` layout of :func:`proposals_hwd`:
    ``(2 G, H, W)`` float32, by a compiled pass where Numba is installed.

    Examples
    --------
    >>> confidence_hwd(np.array([3.0, 0.0, 1.0, 2.0, 0.5], np.float32).reshape(1, 1, 1, 5)).ravel()
    array([0., 5.], dtype=float32)
    """
    from ..impl import available

    if not isinstance(proposals, np.ndarray) or proposals.ndim != 4 or proposals.dtype != np.float32:
        raise ValueError(f"proposals must be a float32 (G, H, W, D) array, got {describe(proposals)}")
    if available():
        from .._compiled.windows import confidence_hwd as compiled

        return compiled(proposals, np.float32(MARGIN_SCALE))
    return confidence(np.ascontiguousarray(proposals.transpose(0, 3, 1, 2))).astype(np.float32)


def _dhw_proposals(proposals) -> tuple:
    """``proposals`` as the compiled passes take them: a tuple of G contiguous (D, H, W) float32 arrays
    of one shape, from a (G, D, H, W) array or a sequence of (D, H, W) ones (refused by name otherwise)."""
    planes = tuple(proposals) if isinstance(proposals, np.ndarray | list | tuple) else ()
    ok = (isinstance(proposals, np.ndarray) and proposals.ndim == 4) or not isinstance(proposals, np.ndarray)
    ok = ok and len(planes) > 0 and all(isinstance(p, np.ndarray) and p.ndim == 3 and p.dtype == np.float32
                                        and p.shape == planes[0].shape for p in planes)
    if not ok:
        raise ValueError(f"proposals must be a float32 (G, D, H, W) array or a sequence of G float32 "
                         f"(D, H, W) arrays of one shape, got {describe(proposals)}")
    return tuple(np.ascontiguousarray(p) for p in planes)


def confidence_dhw(proposals) -> np.ndarray:
    """:func:`confidence` of float32 proposals, ``(G, D, H, W)`` or G ``(D, H, W)`` arrays, by one compiled
    pass over each where Numba is installed (equal to it: the same minima and float32 differences).

    Examples
    --------
    >>> confidence_dhw([np.array([3.0, 0.0, 1.0, 2.0, 0.5], np.float32).reshape(5, 1, 1)]).ravel()
    array([0., 5.], dtype=float32)
    """
    from ..impl import available

    planes = _dhw_proposals(proposals)
    if available():
        from .._compiled.windows import confidence_dhw as compiled

        return compiled(planes, np.float32(MARGIN_SCALE))
    return confidence(np.stack(planes))


def fuse_soft_argmin(proposals, weights: np.ndarray, scale: float, radius: int) -> np.ndarray:
    """The local soft-argmin of ``scale`` times the guidance-weighted sum of the proposals.

    What a classical-cost windows network (:func:`stereo_edu.ref.network.model.forward`) computes from
    its proposals and guidance to its disparity, without writing the fused volume where Numba is
    installed (a row of it at a time, :func:`stereo_edu.ref._compiled.windows.fuse_soft_argmin_dhw`).

    Parameters
    ----------
    proposals : (G, D, H, W) float32 ndarray, or a sequence of G (D, H, W) ones
    weights : (G, H, W) float32 ndarray
        The guidance, ``softmax`` over G at each pixel.
    scale : float
        The network's cost scale, ``exp(log_scale)``, applied to the sum.
    radius : int
        Of :func:`stereo_edu.ref.disparity.local_soft_argmin`.

    Returns
    -------
    disp : (H, W) float32 ndarray

    Examples
    --------
    >>> P = np.zeros((2, 4, 1, 1), np.float32)
    >>> P[0, :, 0, 0], P[1, :, 0, 0] = [5, 0, 5, 5], [5, 5, 5, 0]
    >>> float(fuse_soft_argmin(P, np.array([0.9, 0.1], np.float32).reshape(2, 1, 1), 4.0, 1)[0, 0])
    1.0...
    """
    from ..disparity import check_window_radius, local_soft_argmin
    from ..impl import available

    planes = _dhw_proposals(proposals)
    G, (H, W) = len(planes), planes[0].shape[1:]
    if (not isinstance(weights, np.ndarray) or weights.shape != (G, H, W)
            or weights.dtype != np.float32):
        raise ValueError(f"weights must be float32 of shape {(G, H, W)}, got {describe(weights)}")
    radius = check_window_radius(radius)
    scale = np.float32(scale)
    if available():
        from .._compiled.windows import fuse_soft_argmin_dhw as compiled

        return compiled(planes, np.ascontiguousarray(weights), scale, radius)
    fused = planes[0] * weights[0]
    for p, w in zip(planes[1:], weights[1:], strict=True):
        fused += p * w
    return local_soft_argmin(fused * scale, radius=radius)


def fuse_wta_hwd(proposals: np.ndarray, weights: np.ndarray, fit: str | None = None):
    """Both views' winners of the guidance-weighted sum of ``(G, H, W, D)`` proposals, and subpixel offsets.

    Parameters
    ----------
    proposals : (G, H, W, D) float32 ndarray
    weights : (G, H, W) float32 ndarray
        The guidance, ``softmax`` over G at each pixel.
    fit : {None, "parabola", "equiangular"}
        The subpixel curve of :func:`stereo_edu.ref.disparity.subpixel`.

    Returns
    -------
    disp_left, disp_right, offset : (H, W) float32 ndarrays
        What :func:`stereo_edu.ref.disparity.wta_both_views` and the subpixel offset give on
        ``sum_g weights[g] * P_g``; by a compiled pass that makes each row's sum and reads it at
        once (no fused volume is written) where Numba is installed.

    Examples
    --------
    >>> P = np.ones((2, 1, 3, 4), np.float32)
    >>> P[0, 0, :, 1] = 0                                    # proposal 0 says d = 1, proposal 1 d = 2
    >>> P[1, 0, :, 2] = 0
    >>> w = np.array([0.8, 0.2], np.float32).reshape(2, 1, 1) * np.ones((2, 1, 3), np.float32)
    >>> fuse_wta_hwd(P, w)[0]
    array([[0., 1., 1.]], dtype=float32)
    """
    from ..disparity import subpixel, subpixel_fit, wta_both_views
    from ..impl import available

    fit = None if fit is None else subpixel_fit(fit)
    if not isinstance(proposals, np.ndarray) or proposals.ndim != 4 or proposals.dtype != np.float32:
        raise ValueError(f"proposals must be a float32 (G, H, W, D) array, got {describe(proposals)}")
    if (not isinstance(weights, np.ndarray) or weights.shape != proposals.shape[:3]
            or weights.dtype != np.float32):
        raise ValueError(f"weights must be float32 of shape {proposals.shape[:3]}, got {describe(weights)}")
    if available():
        from .._compiled.fused import FITS as CODES
        from .._compiled.windows import fuse_wta_hwd as compiled

        return compiled(proposals, weights, np.float32(1), CODES[fit])
    fused = np.einsum("ghwd,ghw->dhw", proposals, weights).astype(np.float32)
    disp, disp_right = wta_both_views(fused)
    offset = subpixel(fused, disp, fit=fit) - disp if fit else np.zeros_like(disp)
    return disp, disp_right, offset.astype(np.float32)


def choice_loss(proposals: np.ndarray, guidance: np.ndarray, disp_gt: np.ndarray,
                tolerance: float = 1.0) -> float:
    """How little of the guidance's weight lies on the proposals whose winner is right: a loss for the choice.

    Parameters
    ----------
    proposals : (G, D, H, W) float ndarray
        The windows of the cost (:func:`window_proposals`).
    guidance : (G, H, W) float ndarray
        The guidance's softmax over them (:func:`stereo_edu.ref.network.two_stream.guidance`).
    disp_gt : (H, W) ndarray
        Ground truth; NaN, infinite, negative or ``>= D`` values mark pixels without one.
    tolerance : float
        A proposal is right at a pixel where its winner-take-all disparity lies within this of the truth.

    Returns
    -------
    loss : float
        The mean over the pixels where some proposals are right and some are not of
        ``-log sum_g w_g [g is right]``; 0.0 where there is no such pixel.

    Notes
    -----
    The pipeline reads the winner of the fused cost, and its refinements then judge it; what the
    guidance must learn is which window to trust at each pixel, not the shape of a distribution
    over disparities.  The likelihood loss rewards the smoothest proposal nearly everywhere (on SGM's
    volume the guidance trained by it gives the guided filter of radius 9 71 % of the weight, and
    KITTI's road loses: ``data/checkpoints/README.md``); this one asks the guidance to put its
    weight where a proposal is right, and is silent where all or none are.

    Examples
    --------
    >>> P = np.ones((2, 3, 1, 2))
    >>> P[0, 1], P[1, 2] = 0, 0                        # proposal 0 says d = 1, proposal 1 d = 2
    >>> w = np.full((2, 1, 2), 0.5)
    >>> round(choice_loss(P, w, np.array([[1.0, 2.0]])), 4)      # -log 0.5 at both pixels
    0.6931
    """
    if not isinstance(proposals, np.ndarray) or proposals.ndim != 4:
        raise ValueError(f"proposals must be a (G, D, H, W) array, got {describe(proposals)}")
    G, D, H, W = proposals.shape
    if not isinstance(guidance, np.ndarray) or guidance.shape != (G, H, W):
        raise ValueError(f"guidance must be a (G, H, W) = {(G, H, W)} array, got {describe(guidance)}")
    gt = np.asarray(disp_gt, np.float64)
    if gt.shape != (H, W):
        raise ValueError(f"disp_gt must have shape (H, W) = {(H, W)}, got {gt.shape}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt >= 0) & (gt < D)
        right = np.abs(proposals.argmin(axis=1) - gt) < tolerance                 # (G, H, W)
    informative = valid & right.any(axis=0) & ~right.all(axis=0)
    if not informative.any():
        return 0.0
    mass = (guidance * right).sum(axis=0)[informative]
    return float(-np.log(np.maximum(mass, 1e-12)).mean())
