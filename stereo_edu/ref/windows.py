"""Learned aggregation with the support of real windows, in NumPy: classical windows as proposals.

The paper's proposal stream (:mod:`stereo_edu.ref.two_stream`) filters the cost
with a 3x1x1, a 1x3x1 and a 1x1x3 convolution, so each proposal sees a 3x3x3
neighbourhood: after the paper's deep 3D network that is enough, on a raw
classical cost it is no aggregation at all (chapter 05 draws it).  Here the
proposals are classical aggregation windows of the cost -- boxes of several
sizes and guided filters, 3x3 to 33x33 pixels -- and what is learned is
the guidance stream that weighs them at every pixel, from the image and from
how confident each proposal is there.  So the learned part chooses, per pixel,
how large a window and whether to follow the image edges: what the
adaptive-window methods of chapter 02 hand-design.

Twin of :mod:`stereo_edu.nn.windows`.  Cost ``(D, H, W)``, image ``(H, W, 3)``
in [0, 1], proposals ``(G, D, H, W)``, confidence ``(2 G, H, W)``, guidance
``(G, H, W)``.
"""

from __future__ import annotations

import numpy as np

from ..checks import check_volume, describe
from .box import box
from .guided import guided
from .two_stream import as_rgb, fuse, guidance

__all__ = ["WINDOWS", "GUIDED_EPS", "MARGIN_SCALE", "parse_windows", "window_proposals", "confidence",
           "window_stream"]

#: The default proposals: boxes of 3 to 33 pixels and guided filters of 9 x 9 and 19 x 19 (radius 4 and 9).
#: Chosen by measurement on the census cost of Motorcycle (chapter 05): the best of these per pixel,
#: chosen by hindsight, would score 8.35 % bad-2, the best single one (guided:9) 11.41 %.
WINDOWS = ("box:1", "box:2", "box:4", "box:8", "box:16", "guided:4", "guided:9")

#: The guided filter's regulariser in the proposals: the library's default (a variance of the guide).
GUIDED_EPS = 1e-4

#: The margin of a proposal (its second-best cost minus its best) is multiplied by this before the
#: guidance sees it: on census costs margins are 0.01-0.1, the image and the best cost about 0.5.
MARGIN_SCALE = 10.0

_KINDS = ("box", "guided")


def parse_windows(windows) -> tuple[tuple[str, int], ...]:
    """``("box:4", "guided:9")`` as ``(("box", 4), ("guided", 9))``, checked.

    Examples
    --------
    >>> parse_windows(["box:1", "guided:9"])
    (('box', 1), ('guided', 9))
    >>> parse_windows(["cross:3"])
    Traceback (most recent call last):
    ...
    ValueError: windows must be 'box:R' or 'guided:R' with R an int >= 1, got 'cross:3'
    """
    if isinstance(windows, str) or not isinstance(windows, (tuple, list)) or not windows:
        raise ValueError(f"windows must be a non-empty list of 'box:R' / 'guided:R', "
                         f"got {describe(windows)}")
    out = []
    for spec in windows:
        kind, _, radius = str(spec).partition(":") if isinstance(spec, str) else ("", "", "")
        if kind not in _KINDS or not radius.isdigit() or int(radius) < 1:
            raise ValueError(f"windows must be 'box:R' or 'guided:R' with R an int >= 1, got {spec!r}")
        out.append((kind, int(radius)))
    if len(set(out)) != len(out):
        raise ValueError(f"windows must not repeat a window, got {list(windows)!r}")
    return tuple(out)


def window_proposals(cost: np.ndarray, image: np.ndarray, windows=WINDOWS) -> np.ndarray:
    """The proposals: each window of ``windows`` applied to the cost.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        The matching cost ``C0``; lower is better.
    image : (H, W, 3) ndarray
        The left image (the guided filter's guide), uint8 or float in [0, 1].
    windows : sequence of str
        ``"box:R"`` (:func:`stereo_edu.ref.aggregate.box`, radius R) and ``"guided:R"``
        (:func:`stereo_edu.ref.aggregate.guided`, radius R, eps :data:`GUIDED_EPS`).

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
    cost = check_volume(cost)
    specs = parse_windows(windows)
    image = as_rgb(image, np.float64)
    if image.shape[:2] != cost.shape[1:]:
        raise ValueError(f"image must have size (H, W) = {cost.shape[1:]} to match cost, "
                         f"got {image.shape[:2]}")
    limit = min(cost.shape[1:]) - 1
    out = []
    for kind, radius in specs:
        r = max(1, min(radius, limit))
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
        A :class:`stereo_edu.nn.windows.WindowStream` state dict as NumPy arrays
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
    (:func:`stereo_edu.ref.two_stream.fuse` with ``"sum"``: with fixed costs, the paper's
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
    cost = check_volume(cost)
    image = as_rgb(image, cost.dtype)
    if image.shape != cost.shape[1:] + (3,):
        raise ValueError(f"image must have shape (H, W, 3) = {cost.shape[1:] + (3,)} to match cost, "
                         f"got {image.shape}")
    P = window_proposals(cost, image, windows)                                 # (G, D, H, W)
    g = guidance(params, image, prefix=prefix + "guidance.", extra=confidence(P))   # (G, H, W)
    if g.shape[0] != P.shape[0]:
        raise ValueError(f"params give {g.shape[0]} guidance channels for {P.shape[0]} windows")
    return fuse(P, g, "sum")
