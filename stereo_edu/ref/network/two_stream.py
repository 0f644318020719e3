"""The learned two-stream cost aggregation of Yu et al. (2018) in NumPy, one sample at a time.

Twin of :mod:`stereo_edu.nn.network.two_stream`: the functions read ``params``, the
state dict of :class:`stereo_edu.nn.network.two_stream.TwoStream` as NumPy arrays
(``proposal.conv_d.weight``, ``guidance.conv1.weight`` ...), and follow the
cost's dtype.  Cost ``(D, H, W)``, image ``(H, W, 3)`` in [0, 1], proposals
``(G, D, H, W)``, guidance ``(G, H, W)``.
"""

from __future__ import annotations

import numpy as np

from ...checks import as_image, check_volume, describe
from .layers import conv2d, conv3d, relu

__all__ = ["MODES", "FUSIONS", "proposals", "guidance", "fuse", "pixel_filter", "from_phases", "phase_filter",
           "two_stream"]

#: The full model and the two ablations of the paper's Table 3 (Scene Flow).
MODES = ("two-stream", "no-guidance", "no-proposals")

#: How the guidance selects among the proposals: ``"max"``, Eq. (5) as the paper writes it
#: (``max_g P_g * G_g``), or ``"sum"``, the guidance-weighted mixture ``sum_g P_g * G_g``.
FUSIONS = ("max", "sum")


def check_mode(mode) -> str:
    """``mode`` is one of :data:`MODES`."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(map(repr, MODES))}, got {mode!r}")
    return mode


def check_fusion(fusion) -> str:
    """``fusion`` is one of :data:`FUSIONS`."""
    if not isinstance(fusion, str) or fusion not in FUSIONS:
        raise ValueError(f"fusion must be one of {', '.join(map(repr, FUSIONS))}, got {fusion!r}")
    return fusion


def _get(params, key: str) -> np.ndarray:
    if not isinstance(params, dict) or key not in params:
        raise ValueError(f"params must hold {key!r} (a TwoStream state dict as NumPy arrays)")
    return params[key]


def _conv(conv, params, prefix: str, x: np.ndarray, padding) -> np.ndarray:
    return conv(x, _get(params, prefix + "weight"), _get(params, prefix + "bias"), padding=padding)


def as_rgb(image, dtype) -> np.ndarray:
    """An RGB image (H, W, 3) in [0, 1], as ``dtype`` (float64 for a float64 image if None)."""
    checked = as_image(image, "image")    # validates; returns float32
    if checked.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3) (RGB), got shape {image.shape}")
    if dtype is None:
        dtype = np.float64 if image.dtype == np.float64 else np.float32
    return (image if np.issubdtype(image.dtype, np.floating) else checked).astype(dtype, copy=False)


def proposals(params: dict[str, np.ndarray], cost: np.ndarray, *, prefix: str = "proposal.") -> np.ndarray:
    """The proposal stream: G separable linear filters of the cost (Algorithm 1, steps 1-4).

    Parameters
    ----------
    params : dict of str to ndarray
        Holds ``<prefix>conv_d.weight`` ``(G, 1, 3, 1, 1)``, ``<prefix>conv_h.weight``
        ``(G, G, 1, 3, 1)``, ``<prefix>conv_w.weight`` ``(G, G, 1, 1, 3)``,
        ``<prefix>conv_g.weight`` ``(G, G, 1, 1, 1)`` and their biases ``(G,)``.
    cost : (D, H, W) float ndarray
        The matching cost ``C0``.
    prefix : str
        Key prefix of the stream in ``params``.

    Returns
    -------
    proposals : (G, D, H, W) ndarray
        In the dtype of ``cost``.

    Notes
    -----
    Twin of :class:`stereo_edu.nn.network.two_stream.ProposalStream`: four convolutions
    with bias, along D, H, W and across G, zero "same" padding, no batch norm
    and no ReLU (the paper's Eq. (4) writes each step as a convolution of the cost).

    Examples
    --------
    >>> G = 2
    >>> p = {"conv_d.weight": np.ones((G, 1, 3, 1, 1)), "conv_d.bias": np.zeros(G)}
    >>> for k, shape in (("h", (1, 3, 1)), ("w", (1, 1, 3)), ("g", (1, 1, 1))):
    ...     p[f"conv_{k}.weight"] = np.zeros((G, G) + shape); p[f"conv_{k}.bias"] = np.arange(G) * 1.0
    >>> proposals(p, np.ones((3, 4, 5)), prefix="")[:, 0, 0, 0]      # the last layer's bias
    array([0., 1.])
    """
    cost = check_volume("cost", cost)
    x = _conv(conv3d, params, prefix + "conv_d.", cost[None], (1, 0, 0))          # (G, D, H, W)
    x = _conv(conv3d, params, prefix + "conv_h.", x, (0, 1, 0))
    x = _conv(conv3d, params, prefix + "conv_w.", x, (0, 0, 1))
    return _conv(conv3d, params, prefix + "conv_g.", x, 0)


def guidance(params: dict[str, np.ndarray], image: np.ndarray, *, prefix: str = "guidance.",
             dtype=None, extra: np.ndarray | None = None) -> np.ndarray:
    """The guidance stream: per-pixel weights over the G proposals (Algorithm 1, steps 5-7).

    Parameters
    ----------
    params : dict of str to ndarray
        Holds ``<prefix>conv1.weight`` ``(width, 3, 5, 5)``, ``<prefix>conv2.weight``
        ``(width, width, 3, 3)``, ``<prefix>conv3.weight`` ``(G, width, 1, 1)`` and
        their biases.
    image : (H, W, 3) ndarray
        The left image, uint8 or float in [0, 1].
    prefix : str
        Key prefix of the stream in ``params``.
    dtype : numpy dtype, optional
        Computation dtype; float64 for a float64 image, float32 otherwise.
    extra : (E, H, W) ndarray, optional
        More input channels, stacked after the image's three (``conv1.weight`` then has
        ``3 + E`` input channels): the proposals' confidence in :mod:`stereo_edu.ref.network.windows`.

    Returns
    -------
    guidance : (G, H, W) ndarray
        Softmax over G: non-negative, summing to 1 at each pixel.

    Notes
    -----
    Twin of :class:`stereo_edu.nn.network.two_stream.GuidanceStream`:
    ``softmax_G(conv3(relu(conv2(relu(conv1(I - 0.5))))))``.

    Examples
    --------
    >>> p = {"conv1.weight": np.zeros((2, 3, 5, 5)), "conv2.weight": np.zeros((2, 2, 3, 3)),
    ...      "conv3.weight": np.zeros((4, 2, 1, 1)), "conv1.bias": np.zeros(2),
    ...      "conv2.bias": np.zeros(2), "conv3.bias": np.zeros(4)}
    >>> guidance(p, np.zeros((3, 5, 3)), prefix="")[:, 0, 0]        # equal logits: uniform
    array([0.25, 0.25, 0.25, 0.25])
    """
    image = as_rgb(image, dtype)
    x = np.ascontiguousarray((image - image.dtype.type(0.5)).transpose(2, 0, 1))  # (3, H, W)
    if extra is not None:
        if not isinstance(extra, np.ndarray) or extra.ndim != 3 or extra.shape[1:] != x.shape[1:]:
            raise ValueError(f"extra must be an (E, H, W) = (E, {x.shape[1]}, {x.shape[2]}) array to match "
                             f"image, got {describe(extra)}")
        x = np.concatenate([x, extra.astype(x.dtype, copy=False)])               # (3 + E, H, W)
    x = relu(_conv(conv2d, params, prefix + "conv1.", x, 2))                      # (width, H, W)
    x = relu(_conv(conv2d, params, prefix + "conv2.", x, 1))
    z = _conv(conv2d, params, prefix + "conv3.", x, 0)                            # (G, H, W)
    z = np.exp(z - z.max(axis=0, keepdims=True))                                  # stable softmax over G
    return z / z.sum(axis=0, keepdims=True)


def fuse(proposals: np.ndarray, guidance: np.ndarray, fusion: str = "max") -> np.ndarray:
    """Fusion of the two streams at each cost cell (Algorithm 1, steps 8-9).

    Parameters
    ----------
    proposals : (G, D, H, W) float ndarray
    guidance : (G, H, W) float ndarray
    fusion : {"max", "sum"}
        ``"max"``: the largest guided proposal, Eq. (5) as written; ``"sum"``: the
        guidance-weighted sum of the proposals.

    Returns
    -------
    cost : (D, H, W) ndarray
        ``C_a(d, h, w) = max_g P(g, d, h, w) * G(g, h, w)`` (``"max"``) or
        ``sum_g P(g, d, h, w) * G(g, h, w)`` (``"sum"``).

    Notes
    -----
    See :func:`stereo_edu.nn.network.two_stream.fuse` for the sign question of the
    max (it keeps the largest weighted cost, which soft-argmin then reads as
    the worst) and for why the sum is the better-posed reading.

    Examples
    --------
    >>> P = np.array([1.0, -4.0]).reshape(2, 1, 1, 1)
    >>> fuse(P, np.full((2, 1, 1), 0.5)).ravel(), fuse(P, np.full((2, 1, 1), 0.5), "sum").ravel()
    (array([0.5]), array([-1.5]))
    """
    fusion = check_fusion(fusion)
    if not isinstance(proposals, np.ndarray) or proposals.ndim != 4:
        raise ValueError(f"proposals must be a (G, D, H, W) array, got {describe(proposals)}")
    G, D, H, W = proposals.shape
    if not isinstance(guidance, np.ndarray) or guidance.shape != (G, H, W):
        raise ValueError(f"guidance must be a (G, H, W) = ({G}, {H}, {W}) array to match proposals, "
                         f"got {describe(guidance)}")
    weighted = proposals * guidance[:, None]                                      # (G, D, H, W)
    return weighted.max(axis=0) if fusion == "max" else weighted.sum(axis=0)      # (D, H, W)


def _check_filters(kernels, bias, H: int, W: int, dtype, against: str):
    """``(kernels, bias)`` of a per-pixel filter checked against an (H, W) image, in ``dtype``; no bias: 0."""
    if not isinstance(kernels, np.ndarray) or kernels.shape != (3, 3, 3, H, W):
        raise ValueError(f"kernels must be a (3, 3, 3, H, W) = (3, 3, 3, {H}, {W}) array to match {against}, "
                         f"got {describe(kernels)}")
    bias = np.zeros((H, W), dtype) if bias is None else bias
    if not isinstance(bias, np.ndarray) or bias.shape != (H, W):
        raise ValueError(f"bias must be an (H, W) = ({H}, {W}) array to match {against}, "
                         f"got {describe(bias)}")
    return kernels.astype(dtype, copy=False), bias.astype(dtype, copy=False)


def pixel_filter(cost: np.ndarray, kernels: np.ndarray, bias: np.ndarray | None = None, *,
                 impl: str = "auto") -> np.ndarray:
    """A 3x3x3 filter of the cost whose taps change from pixel to pixel, zero-padded.

    With the sum fusion, ``C_a = sum_g G_g (K_g * C0 + b_g)`` where each proposal is one 3x3x3
    filter ``K_g`` of the cost (the proposal stream is linear; :meth:`ProposalStream.kernel
    <stereo_edu.nn.network.two_stream.ProposalStream.kernel>`) and ``G_g`` does not depend on ``d``.  So the
    fused cost is one filter per pixel, ``sum_g G_g(y, x) K_g``, applied once: 27 multiply-adds a
    cost cell instead of the proposals' ``27 G`` and their sum.  It is how inference runs the sum
    fusion (:class:`stereo_edu.nn.network.two_stream.TwoStream`), equal to the proposals made and summed to
    rounding.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
    kernels : (3, 3, 3, H, W) float ndarray
        ``kernels[a, b, c, y, x]`` weighs ``cost[d + a - 1, y + b - 1, x + c - 1]`` in the output at
        ``(d, y, x)``; zero outside the cost.  The dtype of ``cost``.
    bias : (H, W) float ndarray, optional
        Added at every disparity; zeros if None.
    impl : {"auto", "compiled", "numpy"}
        ``"numpy"``: 27 shifted products of the whole volume; ``"compiled"``: one pass
        (:mod:`stereo_edu.ref.impl`).

    Returns
    -------
    out : (D, H, W) ndarray, the dtype of ``cost``

    Examples
    --------
    >>> cost = np.arange(24.0).reshape(2, 3, 4)
    >>> centre = np.zeros((3, 3, 3, 3, 4)); centre[1, 1, 1] = 2.0           # 2 x the cell itself
    >>> bool(np.array_equal(pixel_filter(cost, centre, impl="numpy"), 2 * cost))
    True
    """
    from ..impl import resolve

    impl = resolve(impl)
    cost = check_volume("cost", cost)
    D, H, W = cost.shape
    kernels, bias = _check_filters(kernels, bias, H, W, cost.dtype, "cost")
    if impl == "compiled":
        from .._compiled.two_stream import pixel_filter as compiled

        return compiled(np.ascontiguousarray(cost), np.ascontiguousarray(kernels), np.ascontiguousarray(bias))
    padded = np.pad(cost, 1)
    out = np.broadcast_to(bias, cost.shape).copy()
    for a in range(3):
        for b in range(3):
            for c in range(3):
                out += kernels[a, b, c] * padded[a:a + D, b:b + H, c:c + W]
    return out


def _check_phases(phases, size) -> None:
    """``phases`` is a float ``(e_D, e_H, e_W, 8)`` array that holds a cost of ``size`` ``(D, H, W)``."""
    if not isinstance(phases, np.ndarray) or phases.ndim != 4 or phases.shape[3] != 8 \
            or phases.dtype not in (np.float32, np.float64) \
            or any(e < n // 2 + 1 for e, n in zip(phases.shape, size, strict=False)):
        raise ValueError(f"phases must be a float (e_D, e_H, e_W, 8) array with each e >= n // 2 + 1 of "
                         f"size {tuple(size)}, got {describe(phases)}")


def from_phases(phases: np.ndarray, size: tuple[int, int, int]) -> np.ndarray:
    """The cost ``(D, H, W)`` whose eight phases ``(d, y, x) mod 2`` ``phases`` holds side by side.

    ``cost[d, y, x] = phases[(d + 1) // 2, (y + 1) // 2, (x + 1) // 2, ((d % 2) 2 + y % 2) 2 + x % 2]``:
    the layout in which the network's last layer, a transposed convolution of stride 2, computes
    its output by phase (:func:`stereo_edu.nn.network.cost_net.phase_weight`, channels last), read
    by :func:`phase_filter` without the cost being made.

    Parameters
    ----------
    phases : (e_D, e_H, e_W, 8) ndarray
        ``e_D >= D // 2 + 1``, and the same for H and W.
    size : (int, int, int)
        ``(D, H, W)``.

    Returns
    -------
    cost : (D, H, W) ndarray

    Examples
    --------
    >>> phases = np.zeros((2, 2, 2, 8)); phases[0, 0, 1, 1] = 5.0      # phase (0, 0, 1), index 1 in x
    >>> from_phases(phases, (2, 2, 2))[0, 0]
    array([0., 5.])
    """
    _check_phases(phases, size)
    d, y, x = np.ix_(*(np.arange(n) for n in size))
    return phases[(d + 1) // 2, (y + 1) // 2, (x + 1) // 2, ((d % 2) * 2 + y % 2) * 2 + x % 2]


def phase_filter(phases: np.ndarray, size: tuple[int, int, int], kernels: np.ndarray,
                 bias: np.ndarray | None = None, *, impl: str = "auto") -> np.ndarray:
    """:func:`pixel_filter` of the cost :func:`from_phases` would make, without making it.

    How inference runs the sum fusion on the network's cost: its last layer leaves the cost as
    eight phases, which the compiled filter reads in place of the cost interleaved.

    Parameters
    ----------
    phases : (e_D, e_H, e_W, 8) float ndarray
        As :func:`from_phases` takes them.
    size : (int, int, int)
        The cost's ``(D, H, W)``.
    kernels : (3, 3, 3, H, W) float ndarray
        As :func:`pixel_filter` takes them.
    bias : (H, W) float ndarray, optional
        Added at every disparity; zeros if None.
    impl : {"auto", "compiled", "numpy"}
        ``"numpy"``: the cost made, then :func:`pixel_filter`.

    Returns
    -------
    out : (D, H, W) ndarray, the dtype of ``phases``

    Examples
    --------
    >>> phases = np.random.default_rng(0).random((3, 3, 4, 8))
    >>> centre = np.zeros((3, 3, 3, 4, 6)); centre[1, 1, 1] = 1.0
    >>> bool(np.array_equal(phase_filter(phases, (4, 4, 6), centre, impl="numpy"),
    ...                     from_phases(phases, (4, 4, 6))))
    True
    """
    from ..impl import resolve

    impl = resolve(impl)
    if impl == "numpy":
        return pixel_filter(from_phases(phases, size), kernels, bias, impl="numpy")
    _check_phases(phases, size)
    D, H, W = (int(n) for n in size)
    kernels, bias = _check_filters(kernels, bias, H, W, phases.dtype, "size")
    from .._compiled.two_stream import phase_filter as compiled

    as_array = (np.ascontiguousarray(a, dtype=phases.dtype) for a in (phases, kernels, bias))
    return compiled(next(as_array), D, H, W, next(as_array), next(as_array))


def two_stream(params: dict[str, np.ndarray], cost: np.ndarray, image: np.ndarray, *,
               mode: str = "two-stream", fusion: str = "max", prefix: str = "") -> np.ndarray:
    """Learned two-stream aggregation of a cost volume (Algorithm 1).

    Parameters
    ----------
    params : dict of str to ndarray
        A :class:`stereo_edu.nn.network.two_stream.TwoStream` state dict as NumPy arrays.
    cost : (D, H, W) float ndarray
        The matching cost ``C0``.
    image : (H, W, 3) ndarray
        The left image, uint8 or float in [0, 1].
    mode : {"two-stream", "no-guidance", "no-proposals"}
        As :class:`stereo_edu.nn.network.two_stream.TwoStream`.
    fusion : {"max", "sum"}
        As :func:`fuse`.
    prefix : str
        Key prefix of the module in ``params`` (e.g. ``"aggregation."`` in a full model).

    Returns
    -------
    cost : (D, H, W) ndarray
        The aggregated cost, in the dtype of ``cost``.

    Notes
    -----
    ``"two-stream"``: ``fuse(proposals(C0), guidance(I), fusion)`` (Eq. (5));
    ``"no-guidance"``: ``max_g P_g`` (``"max"``) or ``mean_g P_g`` (``"sum"``,
    the uniform guidance); ``"no-proposals"``: ``fuse`` of G copies of ``C0``.

    Examples
    --------
    >>> G = 2
    >>> p = {f"proposal.conv_{k}.{n}": np.zeros((G, 1 if k == "d" else G, 1, 1, 1) if n == "weight" else G)
    ...      for k in "dhwg" for n in ("weight", "bias")}
    >>> p["proposal.conv_d.weight"] = np.zeros((G, 1, 3, 1, 1)); p["proposal.conv_g.bias"] = np.ones(G)
    >>> p["proposal.conv_h.weight"] = np.zeros((G, G, 1, 3, 1))
    >>> p["proposal.conv_w.weight"] = np.zeros((G, G, 1, 1, 3))
    >>> two_stream(p, np.zeros((3, 4, 5)), np.zeros((4, 5, 3)), mode="no-guidance")[:, 0, 0]
    array([1., 1., 1.])
    """
    mode, fusion = check_mode(mode), check_fusion(fusion)
    cost = check_volume("cost", cost)
    image = as_rgb(image, cost.dtype)
    if image.shape != cost.shape[1:] + (3,):
        raise ValueError(f"image must have shape (H, W, 3) = {cost.shape[1:] + (3,)} to match cost, "
                         f"got {image.shape}")
    if mode != "no-guidance":
        g = guidance(params, image, prefix=prefix + "guidance.")                 # (G, H, W)
    if mode == "no-proposals":
        return fuse(np.broadcast_to(cost, (g.shape[0],) + cost.shape), g, fusion)
    P = proposals(params, cost, prefix=prefix + "proposal.")                      # (G, D, H, W)
    if mode == "no-guidance":
        return P.max(axis=0) if fusion == "max" else P.mean(axis=0)
    return fuse(P, g, fusion)
