"""AD-Census, SGM and winner-take-all of both views as one compiled pass, for 8-bit images.

The best classical pipeline (:data:`stereo_edu.pipeline.BEST_CLASSICAL`) runs
:func:`~stereo_edu.ref.cost.ad_census`, :func:`~stereo_edu.ref.classical.sgm.sgm` and
:func:`~stereo_edu.ref.disparity.wta_both_views` one after the other, each
reading and writing whole (D, H, W) volumes.  :func:`ad_census_sgm` computes the
same disparities without any of those volumes (:mod:`stereo_edu.ref._compiled.fused`
says how), and ``se.match`` takes it where it applies.

One thing differs, the rounding of the cost.  On 8-bit images the AD term is
``s / (255 C)`` for an integer ``s = sum_c |l_c - r_c|`` and the census term a
Hamming distance ``k / n_bits``, so each robust term ``1 - exp(-c / lambda)``
is looked up in a table computed once in float64; the stages one by one compute
the AD term in float32 and may round it differently in its last bit
(:func:`ad_census_8bit` gives the fused cost as a volume: the tests hold it
within 2.5e-7 of :func:`~stereo_edu.ref.cost.ad_census` for the default
lambdas, within 1e-6 for large ones, where the float32 ``1 - exp`` of the stages
loses digits, and :func:`ad_census_sgm` equal to the stages run on it).  A
disparity can therefore differ where two hypotheses tie to float32 precision:
on Motorcycle one pixel of 370,500 does.

Its speed, and the whole best pipeline's as a multiple of OpenCV's SGBM + fill:
``python bench/classical.py`` (the README has the figures).
"""

from __future__ import annotations

import threading

import numpy as np

from ...checks import check_bool, check_census_radius, check_max_disp, check_number, check_pair
from .. import cost as _cost
from ..disparity import lr_check as lr_check_maps
from ..disparity import subpixel_fit, wta_both_views
from ..impl import available
from . import sgm as _sgm

__all__ = ["eight_bit", "ad_census_8bit", "ad_census_sgm", "ad_census_sgm_select", "ad_census_sgm_volume",
           "PIPELINE_SGM", "pipeline_sgm_volume", "pipeline_sgm_cost"]

#: The cost and the SGM of the best classical pipeline (:data:`stereo_edu.pipeline.BEST_CLASSICAL`;
#: ``tests/test_sgm_windows.py`` holds them equal): the cost ``"ad-census+sgm"`` of
#: :class:`stereo_edu.ref.network.model.ModelConfig`, on which the learned windows of ``sgm+two-stream`` work.
PIPELINE_SGM = {"radius": 3, "lambda_census": 0.15, "lambda_ad": 0.5, "p1": 0.819, "p2": 7.8312,
                "adaptive_p2": True, "outside": "mean"}


def eight_bit(image: np.ndarray) -> np.ndarray | None:
    """The 8-bit levels (uint8, same shape) of a checked float image, or None if a value is off that grid.

    ``image`` as :func:`stereo_edu.checks.as_image` returns it: a uint8 image becomes
    ``k / 255`` there, so its levels come back exactly.
    """
    levels = np.rint(image * np.float32(255))
    if not np.array_equal(levels / np.float32(255), image):
        return None
    return levels.astype(np.uint8)


def _inputs(left, right, max_disp, radius, lambda_census, lambda_ad, outside):
    """Checked pair as (float32, uint8 levels) of each view, and the cost's tables and ``outside`` rule."""
    outside = _cost.check_outside(outside)
    lambda_census = check_number("lambda_census", lambda_census, 0)
    lambda_ad = check_number("lambda_ad", lambda_ad, 0)
    raw = (left, right)
    left, right = check_pair(left, right)
    levels = [np.asarray(r).reshape(c.shape) if getattr(r, "dtype", None) == np.uint8 else eight_bit(c)
              for r, c in zip(raw, (left, right), strict=True)]
    for name, lv in zip(("left", "right"), levels, strict=True):
        if lv is None:
            raise ValueError(f"{name} must be an 8-bit image (uint8, or float with values k / 255) for "
                             "the fused path; run the stages one by one (se.match(..., fuse=False))")
    H, W, C = left.shape
    max_disp = check_max_disp("max_disp", max_disp, W)
    radius = check_census_radius("radius", radius, (H, W))
    words = _cost.census_words([_cost.to_grey(left), _cost.to_grey(right)], radius, "compiled")
    n_bits = len(_cost.window_offsets(radius))
    rho_census = _cost.hamming_table(n_bits, np.float32)
    _cost.rho(rho_census, lambda_census)
    rho_ad = (1 - np.exp(-np.arange(255 * C + 1) / (255.0 * C) / lambda_ad)).astype(np.float32)
    scale = np.float32(1 / ((1 - np.exp(-1 / lambda_census)) + (1 - np.exp(-1 / lambda_ad))))
    table = np.minimum((rho_census[:, None] + rho_ad) * scale, np.float32(1))   # as ad_census, in float32
    return left, right, max_disp, (*words, *levels), (table, np.float32(_cost.INVALID), outside == "mean")


#: The pass's scratch of path sums, kept for the next call of the same thread if at most this large.
KEEP_BYTES = 512 * 2**20
_kept = threading.local()


def _scratch(shape) -> np.ndarray:
    """A float32 array of ``shape``: the calling thread's from its last call when the shape repeats.

    Fresh memory costs a page fault per page at its first write, a large part of the pass when
    the sums are allocated anew at every call.  OpenCV's SGBM keeps its buffer between calls
    alike.  Scratch over :data:`KEEP_BYTES` is not kept.
    """
    store = getattr(_kept, "store", None)
    if store is None or store.shape != tuple(shape):
        _kept.store = None                                      # free the old one first
        store = np.empty(shape, np.float32)
        if store.nbytes <= KEEP_BYTES:
            _kept.store = store
    return store


def _need_numba() -> None:
    if not available():
        raise ModuleNotFoundError("the fused AD-Census + SGM pass needs Numba (pip install numba); "
                                  "se.match(..., fuse=False) runs the stages without it")


def ad_census_8bit(left, right, max_disp: int, *, radius: int = 3, lambda_census: float = 0.3,
                   lambda_ad: float = 0.1, outside: str = "worst") -> np.ndarray:
    """The AD-Census volume as :func:`ad_census_sgm` computes it, by table (8-bit images only).

    Same parameters and result as :func:`stereo_edu.ref.cost.ad_census`, to float32 rounding;
    with ``outside="mean"``, as :func:`stereo_edu.ref.cost.outside_mean` of it.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        An 8-bit rectified pair: uint8, or float whose values are all ``k / 255``.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    radius : int
        Census window radius r, ``1 <= r < min(H, W)``.
    lambda_census, lambda_ad : float
        Scales of the two robust terms, as in :func:`stereo_edu.ref.cost.ad_census`.
    outside : {"worst", "mean"}
        The cost where ``x - d < 0``: :data:`~stereo_edu.ref.cost.INVALID`, or the mean of the
        pixel's other hypotheses (:func:`stereo_edu.ref.cost.outside_mean`).

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        In [0, 1]; lower is better.

    Raises
    ------
    ModuleNotFoundError
        Where Numba is not installed.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (6, 20, 3), dtype=np.uint8)
    >>> left = np.roll(right, 3, axis=1)
    >>> exact = _cost.ad_census(left, right, 8, radius=1)
    >>> bool(np.abs(ad_census_8bit(left, right, 8, radius=1) - exact).max() < 2e-7)
    True
    """
    _need_numba()
    from .._compiled.fused import ad_census_volume

    left, right, max_disp, inputs, tables = _inputs(left, right, max_disp, radius, lambda_census, lambda_ad,
                                                    outside)
    H, W, _ = left.shape
    out = np.empty((max_disp, H, W), np.float32)
    ad_census_volume(*inputs, *tables, out)
    return out


def ad_census_sgm(left, right, max_disp: int, *, radius: int = 3, lambda_census: float = 0.3,
                  lambda_ad: float = 0.1, p1: float | np.ndarray = _sgm.DEFAULT_P1,
                  p2: float | np.ndarray = _sgm.DEFAULT_P2, paths=8, adaptive_p2: bool = False,
                  outside: str = "worst") -> tuple[np.ndarray, np.ndarray]:
    """Winner-take-all disparities of both views after AD-Census and SGM, in one compiled pass.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        An 8-bit rectified pair: uint8, or float whose values are all ``k / 255``.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    radius, lambda_census, lambda_ad
        The cost's, as in :func:`stereo_edu.ref.cost.ad_census`.
    outside : {"worst", "mean"}
        The cost where ``x - d < 0``: :data:`~stereo_edu.ref.cost.INVALID`, or the mean of the
        pixel's other hypotheses (:func:`stereo_edu.ref.cost.outside_mean`).
    p1, p2, paths, adaptive_p2
        SGM's, as in :func:`stereo_edu.ref.classical.sgm.sgm`: ``p1`` and ``p2`` numbers or
        (H, W) penalty maps.

    Returns
    -------
    disp_left, disp_right : (H, W) float32 ndarray
        ``wta_both_views(sgm(ad_census(left, right, ...), left, ...))`` (with ``outside="mean"``,
        of :func:`~stereo_edu.ref.cost.outside_mean` of the cost): integer disparities of the left
        and of the right view (ties to the smaller d).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (9, 24, 3), dtype=np.uint8)
    >>> left = np.roll(right, 3, axis=1)          # left[x] = right[x - 3]
    >>> disp, disp_right = ad_census_sgm(left, right, 6, radius=1)
    >>> disp[:, 3:].min(), disp[:, 3:].max()
    (np.float32(3.0), np.float32(3.0))
    """
    disp_left, disp_right, _ = _sgm_wta(left, right, max_disp, None, radius, lambda_census, lambda_ad,
                                        p1, p2, paths, adaptive_p2, outside)
    return disp_left, disp_right


def ad_census_sgm_volume(left, right, max_disp: int, *, radius: int = 3, lambda_census: float = 0.3,
                         lambda_ad: float = 0.1, p1: float | np.ndarray = _sgm.DEFAULT_P1,
                         p2: float | np.ndarray = _sgm.DEFAULT_P2, paths=8, adaptive_p2: bool = False,
                         outside: str = "worst", layout: str = "dhw", winners: bool = False):
    """The aggregated volume of AD-Census and SGM by the compiled pass (8-bit images only).

    ``layout`` ``"dhw"`` gives the library's ``(D, H, W)``,
    ``"hwd"`` the pass's own ``(H, W, D)`` (a transpose less: OpenCV's filters take it as an
    image of D channels); with ``winners``, both views' winners too, which the pass takes anyway.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        An 8-bit rectified pair: uint8, or float whose values are all ``k / 255``.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    radius, lambda_census, lambda_ad
        The cost's, as in :func:`stereo_edu.ref.cost.ad_census`.
    p1, p2, paths, adaptive_p2
        SGM's, as in :func:`stereo_edu.ref.classical.sgm.sgm`: ``p1`` and ``p2`` numbers or
        (H, W) penalty maps.
    outside : {"worst", "mean"}
        The cost where ``x - d < 0``, as in :func:`ad_census_sgm`.
    layout : {"dhw", "hwd"}
        ``"dhw"``: a ``(D, H, W)`` copy.  ``"hwd"``: the pass's ``(H, W, D)`` scratch itself,
        which the same thread's next call at the same sizes overwrites when it is at most
        :data:`KEEP_BYTES` (copy it to keep it).
    winners : bool
        Also return both views' winner-take-all disparities.

    Returns
    -------
    cost : (D, H, W) or (H, W, D) float32 ndarray
        ``sgm(ad_census(left, right, ...), left, ...)`` (with ``outside="mean"``, of
        :func:`~stereo_edu.ref.cost.outside_mean` of the cost) to float32 rounding: the pass sums
        the paths in its own order.
    disp_left, disp_right : (H, W) float32 ndarray, with ``winners``
        As :func:`ad_census_sgm` gives them.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (9, 24, 3), dtype=np.uint8)
    >>> left = np.roll(right, 3, axis=1)          # left[x] = right[x - 3]
    >>> cost = ad_census_sgm_volume(left, right, 6, radius=1)
    >>> cost.shape, bool((cost.argmin(axis=0)[:, 3:] == 3).all())
    ((6, 9, 24), True)
    """
    if layout not in ("dhw", "hwd"):
        raise ValueError(f"layout must be 'dhw' or 'hwd', got {layout!r}")
    disp_left, disp_right, _, store = _sgm_wta(left, right, max_disp, None, radius, lambda_census, lambda_ad,
                                               p1, p2, paths, adaptive_p2, outside, keep=True)
    volume = np.ascontiguousarray(store.transpose(2, 0, 1)) if layout == "dhw" else store
    return (volume, disp_left, disp_right) if winners else volume


def ad_census_sgm_select(left, right, max_disp: int, *, subpixel: bool | str | None = False,
                         lr_check: bool = False, lr_threshold: float = 1.0, radius: int = 3,
                         lambda_census: float = 0.3, lambda_ad: float = 0.1,
                         p1: float | np.ndarray = _sgm.DEFAULT_P1, p2: float | np.ndarray = _sgm.DEFAULT_P2,
                         paths=8, adaptive_p2: bool = False,
                         outside: str = "worst", with_volume: bool = False):
    """The left view's disparity after AD-Census, SGM and the selection of ``stereo_edu.select``.

    Winner-take-all, then the left-right check on the integer winners of both views (with
    ``lr_check``: NaN where they disagree by more than ``lr_threshold``), then the subpixel
    offset by the curve ``subpixel`` (True or ``"parabola"``, ``"equiangular"``; False or None:
    none) through the
    aggregated costs: what :func:`stereo_edu.pipeline.select` gives on the volume of
    :func:`ad_census_8bit` after :func:`stereo_edu.ref.classical.sgm.sgm`, without either volume.
    The other parameters are :func:`ad_census_sgm`'s.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        An 8-bit rectified pair: uint8, or float whose values are all ``k / 255``.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    subpixel : bool, str or None
        The subpixel curve: True or ``"parabola"``, ``"equiangular"``; False or None (the
        default) for integer disparities.
    lr_check : bool
        Mark NaN where the integer winners of the two views disagree by more than
        ``lr_threshold``.
    lr_threshold : float
        The left-right check's tolerance in pixels (1.0 by default).
    radius, lambda_census, lambda_ad
        The cost's, as in :func:`stereo_edu.ref.cost.ad_census`.
    p1, p2, paths, adaptive_p2
        SGM's, as in :func:`stereo_edu.ref.classical.sgm.sgm`: ``p1`` and ``p2`` numbers or
        (H, W) penalty maps.
    outside : {"worst", "mean"}
        The cost where ``x - d < 0``, as in :func:`ad_census_sgm`.
    with_volume : bool
        Also return the aggregated volume the pass selected from, as
        :func:`ad_census_sgm_volume` gives it with ``layout="hwd"`` (the pass's own scratch, which the
        same thread's next call at the same sizes may overwrite).

    Returns
    -------
    disp : (H, W) float32 ndarray
        The left view's disparity; NaN where the left-right check refused it.
    volume : (H, W, D) float32 ndarray, with ``with_volume``

    Examples
    --------
    >>> d = np.arange(24.0)
    >>> right = np.tile((128 + 100 * np.sin(d)).astype(np.uint8), (9, 1))
    >>> left = np.roll(right, 3, axis=1)          # left[x] = right[x - 3]
    >>> disp = ad_census_sgm_select(left, right, 6, radius=1, subpixel="equiangular", lr_check=True)
    >>> bool(np.abs(disp[:, 4:-1] - 3).max() < 0.5)
    True
    """
    fit = None if subpixel is None else subpixel_fit(subpixel)
    lr_check = check_bool("lr_check", lr_check)
    with_volume = check_bool("with_volume", with_volume)
    disp, disp_right, offset, *store = _sgm_wta(left, right, max_disp, fit, radius, lambda_census, lambda_ad,
                                                p1, p2, paths, adaptive_p2, outside, keep=with_volume)
    if lr_check:
        disp = lr_check_maps(disp, disp_right, threshold=lr_threshold)
    disp = disp + offset if fit else disp
    return (disp, store[0]) if with_volume else disp


def pipeline_sgm_volume(left: np.ndarray, right: np.ndarray, max_disp: int, *, layout: str = "dhw",
                        winners: bool = False):
    """The best classical pipeline's aggregated cost, :data:`PIPELINE_SGM`, of a checked pair.

    By the compiled pass (:func:`ad_census_sgm_volume`) where the pair is 8-bit float32 and Numba
    is installed, else by the stages in the pair's dtype (float64 stays float64, as
    :func:`stereo_edu.ref.network.model.forward` needs to be the torch model's float64 twin).  On a float64
    pair a census bit can differ from the pass's where two grey levels tie in one precision and not
    in the other; on the same float32 pair both routes agree to float32 rounding.

    Parameters
    ----------
    left, right : (H, W, C) float ndarray
        A pair as :func:`stereo_edu.checks.check_pair` returns it.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    layout : {"dhw", "hwd"}
        ``(D, H, W)``, or ``(H, W, D)`` (the compiled pass's own, without a transpose).
    winners : bool
        Also return both views' winner-take-all disparities (:func:`stereo_edu.ref.disparity.wta_both_views`
        of the volume): the compiled pass takes them on its way, the stages by one more pass.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (9, 24, 3)) / 255.0
    >>> left = np.roll(right, 3, axis=1)          # left[x] = right[x - 3]
    >>> cost = pipeline_sgm_volume(left, right, 6)
    >>> cost.dtype, bool((cost.argmin(axis=0)[:, 3:] == 3).all())
    (dtype('float64'), True)
    """
    if layout not in ("dhw", "hwd"):
        raise ValueError(f"layout must be 'dhw' or 'hwd', got {layout!r}")
    p = PIPELINE_SGM
    cost_args = {k: p[k] for k in ("lambda_census", "lambda_ad")}
    sgm_args = {k: p[k] for k in ("p1", "p2", "adaptive_p2")}
    if (left.dtype == np.float32 and right.dtype == np.float32 and available()
            and eight_bit(left) is not None and eight_bit(right) is not None):
        return ad_census_sgm_volume(left, right, max_disp, radius=p["radius"], outside=p["outside"],
                                    layout=layout, winners=winners, **cost_args, **sgm_args)
    volume = _cost.ad_census_volume(left, right, max_disp, p["radius"], **cost_args)
    if p["outside"] == "mean":
        volume = _cost.outside_mean(volume, inplace=True)
    volume = _sgm.sgm(volume, left, **sgm_args)
    views = wta_both_views(volume) if winners else ()
    volume = np.ascontiguousarray(volume.transpose(1, 2, 0)) if layout == "hwd" else volume
    return (volume, *views) if winners else volume


def pipeline_sgm_cost(left: np.ndarray, right: np.ndarray, max_disp: int, *, layout: str = "dhw",
                      winners: bool = False):
    """:func:`pipeline_sgm_volume` divided by ``1 + P2``, its bound: a cost in [0, 1] as the others
    (``layout`` and ``winners`` as there).

    Each path's ``L_r`` is at most ``max C + P2`` (:func:`stereo_edu.ref.classical.sgm.sgm`) and the costs
    are at most 1, so their mean over the paths lies in ``[0, 1 + P2]``.  Dividing by that bound
    moves no minimum and gives the learned windows' guidance
    (:func:`stereo_edu.ref.network.windows.confidence`)
    best costs and margins on the scale of the raw costs; at SGM's own scale its inputs are ten
    times larger and the softmax over the windows saturates.

    Parameters
    ----------
    left, right : (H, W, C) float ndarray
        A pair as :func:`stereo_edu.checks.check_pair` returns it.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    layout : {"dhw", "hwd"}
        ``(D, H, W)``, or ``(H, W, D)``, as in :func:`pipeline_sgm_volume`.
    winners : bool
        Also return both views' winner-take-all disparities, as in :func:`pipeline_sgm_volume`.

    Returns
    -------
    cost : (D, H, W) or (H, W, D) ndarray
        :func:`pipeline_sgm_volume` times ``1 / (1 + P2)``, in its dtype (scaled in place).
    disp_left, disp_right : (H, W) float32 ndarray, with ``winners``
        The winners of :func:`pipeline_sgm_volume`, which the scale does not move.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (9, 24, 3)) / 255.0
    >>> cost = pipeline_sgm_cost(np.roll(right, 3, axis=1), right, 6)
    >>> bool(0 <= cost.min() and cost.max() <= 1)
    True
    """
    out = pipeline_sgm_volume(left, right, max_disp, layout=layout, winners=winners)
    volume = out[0] if winners else out
    volume *= volume.dtype.type(1 / (1 + PIPELINE_SGM["p2"]))
    return out


def _sgm_wta(left, right, max_disp, fit, radius, lambda_census, lambda_ad, p1, p2, paths, adaptive_p2,
             outside, keep=False):
    """Both views' winners and the left one's subpixel offsets (zeros without ``fit``), checked inputs;
    with ``keep`` also the aggregated volume, (H, W, D), as a fourth value."""
    _need_numba()
    from .._compiled.fused import FITS, sgm_wta
    from .._compiled.sgm import ORDER, penalty_array

    left, right, max_disp, inputs, tables = _inputs(left, right, max_disp, radius, lambda_census, lambda_ad,
                                                    outside)
    H, W, _ = left.shape
    p1, p2 = _sgm.check_penalties(p1, p2, (H, W))
    adaptive = check_bool("adaptive_p2", adaptive_p2)
    dirs = _sgm.check_paths(paths)
    grey = _sgm.grey_levels(left)                                # for adaptive P2
    use = np.array([r in dirs for r in ORDER])
    store = _scratch((H, W, max_disp))
    out = sgm_wta(*inputs, *tables, use, penalty_array(p1), penalty_array(p2), grey, adaptive,
                  np.float32(1 / len(dirs)), store, FITS[fit], keep)
    return (*out, store) if keep else out
