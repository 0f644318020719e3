"""The user's pipeline: cost volume, aggregation, disparity, refinement.

``match`` = :func:`cost_volume` -> :func:`aggregate` -> winner-take-all ->
optional subpixel, left-right check, speckle removal and hole filling; for
AD-Census + SGM on 8-bit pairs the first three run as one compiled pass
(:mod:`stereo_edu.ref.classical.fused`, ``fuse=False`` to run them one by one).  Every
stage is picked by name through :mod:`stereo_edu.registry`, so a student swaps
``method="box"`` for ``method="cross"`` and nothing else changes.
"""

from __future__ import annotations

import inspect

import numpy as np

from . import memory, registry
from .checks import check_cost_images, check_int, check_max_disp, check_number, check_pair, made_here
from .ref import cost as ref_cost
from .ref import disparity as ref_disparity
from .ref import mei as ref_mei
from .ref.classical import aggregate as ref_aggregate
from .ref.classical import fused
from .ref.classical import patchmatch as ref_patchmatch
from .ref.impl import available as numba_available

__all__ = ["cost_volume", "aggregate", "match", "select", "refine", "learned_pipeline", "BEST_CLASSICAL",
           "BEST_LEARNED", "SGM_LEARNED", "sgm_learned", "best_learned",
           "best_learned_windows", "best_classical_band"]

for _name, _fn in ref_cost.COSTS.items():
    registry.register_cost(_name)(_fn)


@registry.register_aggregation("wta", peak=(1.25, 6), chapters=("02_cost_aggregation", "07_evaluation"))
def _no_aggregation(cost, left, right):
    """No aggregation: winner-take-all on the raw cost."""
    return cost


for _name, _row in ref_aggregate.METHODS.items():
    registry.register_aggregation(_name, peak=_row.peak, probe=_row.probe, chapters=_row.chapters)(_row.fn)

#: Named settings of the classical pipeline, each a method of the registry, chosen by
#: ``python bench/tune_classical.py`` on the training pool ``../shared/real-train`` (ETH3D,
#: Middlebury 2014, KITTI), never on the evaluation pairs; ``data/presets/tune_classical.json``
#: holds that search, its split and its held-back scores (chapter 02 reads them).
_DEFAULT = {
    "cost": "ad-census", "method": "sgm",
    "cost_params": {"radius": 3, "lambda_census": 0.15, "lambda_ad": 0.5},
    "params": {"p1": 0.819, "p2": 7.8312, "adaptive_p2": True, "outside": "mean", "subpixel": "equiangular",
               "lr_threshold": 1.0, "speckles": 100, "median_radius": 9, "lr_check": True, "fill": True},
}
#: Mei et al.'s cost at their values, and the factor that maps it to [0, 1] (their penalties' scale).
_MEI_COST = {"radius": (3, 4), "lambda_census": 30 / 62, "lambda_ad": 10 / 255}
_MEI_SCALE = ref_cost.ad_census_scale(_MEI_COST["lambda_census"], _MEI_COST["lambda_ad"])
PRESETS = {
    "best-classical": _DEFAULT,
    # At any speed, no setting the search scored had a lower mean ratio than the default's: the
    # slower families (cross + SGM, cross, guided, bilateral) trail it, so the choice is the same.
    "best-classical:accurate": _DEFAULT,
    "best-classical:eth3d": {
        "cost": "ad-census", "method": "cross-sgm",
        "cost_params": {"radius": 2, "lambda_census": 0.6, "lambda_ad": 1.0},
        "params": {"tau": 0.11765, "arm": 25, "p1": 0.2124, "p2": 2.2154, "adaptive_p2": False,
                   "outside": "mean", "subpixel": "parabola", "lr_threshold": 3.0, "speckles": 400,
                   "median_radius": 5, "lr_check": True, "fill": True},
    },
    "best-classical:middlebury": {
        **_DEFAULT, "params": {**_DEFAULT["params"], "p1": 0.4095},
    },
    "best-classical:kitti": {
        **_DEFAULT, "cost_params": {**_DEFAULT["cost_params"], "lambda_census": 0.6},
        "params": {**_DEFAULT["params"], "lr_threshold": 2.0, "speckles": 200},
    },
    # Mei et al.'s whole AD-Census system at their published values, nothing chosen here: the cost
    # (their 9 x 7 census window, 62 bits, lambda_census 30 of them, lambda_AD 10 grey levels), their
    # crosses and scanline optimisation (``cross-scanline``'s defaults, but for Pi1 = 1 and Pi2 = 3
    # scaled as the cost is: their AD-Census is ours over ``ad_census_scale``) and all five steps of
    # their refinement, which leave no hole.
    "mei-ad-census": {
        "cost": "ad-census", "method": "cross-scanline", "cost_params": _MEI_COST,
        "params": {"outside": "mean", "pi1": 1.0 * _MEI_SCALE, "pi2": 3.0 * _MEI_SCALE, "mei": True},
    },
}
#: The robust default: ``se.match(..., method="best-classical")``.
BEST_CLASSICAL = PRESETS["best-classical"]


def _preset_matcher(name: str):
    preset = PRESETS[name]

    def run(left, right, max_disp: int) -> np.ndarray:
        return match(left, right, max_disp, cost=preset["cost"], method=preset["method"],
                     cost_params=preset["cost_params"] or None, **preset["params"])

    run.__name__ = run.__qualname__ = name.replace("-", "_").replace(":", "_")
    run.__doc__ = (f"The ``{name}`` preset of :data:`PRESETS` as one method: "
                   f"``se.match(..., method={name!r})``.")
    return run


#: The peak of ``se.match`` with a preset, by the method it runs (the fused pass where that is SGM),
#: refinements included, as ``python bench/memory.py`` measures it (its own ``se.match`` checks the
#: memory of the method it runs, so the row of a preset is for ``stereo_edu.memory`` alone).
_PRESET_PEAK = {"fused": (1.0, 30), "cross-sgm": (4.0, 21), "cross-scanline": (3.0, 16)}

#: The chapters that print a checked row of a preset: chapter 02 those of the search.
_PRESET_CHAPTERS = {"best-classical": ("02_cost_aggregation", "07_evaluation"),
                    "mei-ad-census": ("03_disparity_computation",)}

for _name, _preset in PRESETS.items():
    registry.register_matcher(
        _name, cost=_preset["cost"], preset=True,
        chapters=_PRESET_CHAPTERS.get(_name, ("02_cost_aggregation",)),
        peak=_PRESET_PEAK["fused" if _preset["method"] == "sgm" else _preset["method"]],
        # Mei's first step is a left-right check too; se.match refuses a second one.
        lr_checked=bool(_preset["params"].get("lr_check") or _preset["params"].get("mei")),
    )(_preset_matcher(_name))

#: PatchMatch Stereo (slanted support windows): its own cost, search, left-right check and filling.
#: No volume: both views' planes, costs and colours in float64; NumPy's peak as traced is 76.6-78.1
#: planes at 120x180 (16), 200x300 (24), 250x370 (32), 420x640 (48) and 500x741 (64), with 2 more for
#: view propagation's (H, W) int64 matches, which Numba allocates outside tracemalloc.
registry.register_matcher("patchmatch", peak=(0.0, 80), cost="tad-grad-planes", lr_checked=True,
                          probe={"iterations": 1, "radius": 3})(ref_patchmatch.patchmatch)

#: The learned windows of the census cost (``census+two-stream``, :mod:`stereo_edu.learned`) with
#: the refinements of the hand-tuned best-classical that chapter 05 put them in: the left-right
#: check, speckles of 100 pixels and filling.
BEST_LEARNED = {"method": "census+two-stream", "params": {"lr_check": True, "speckles": 100, "fill": True}}


@registry.register_matcher("best-learned:windows", peak=(8.0, 140), cost="census", measured="resident",
                           lr_checked=True, chapters=("05b_beyond_the_paper",))
def best_learned_windows(left, right, max_disp: int, *, checkpoint=None, device: str = "cpu") -> np.ndarray:
    """The :data:`BEST_LEARNED` pipeline as one method: ``se.match(..., method="best-learned:windows")``.

    ``census+two-stream`` (``checkpoint`` and ``device`` go to it), then the refinements of
    ``best-classical``: the left-right check (the network run a second time on the mirrored,
    swapped pair), speckle removal and hole filling.  Dense.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    checkpoint : str or Path, optional
        The census windows' network; by default :data:`stereo_edu.learned.CENSUS_CHECKPOINT`.
    device : str
        Where the network runs (``"cpu"``, ``"cuda"``).

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense.
    """
    return match(left, right, max_disp, method=BEST_LEARNED["method"], checkpoint=checkpoint, device=device,
                 **BEST_LEARNED["params"])


#: Memory: the fused pass of ``best-classical`` (its row in :data:`stereo_edu.pipeline`) and the
#: penalty network's activations at a quarter of the resolution, with the two maps in float64.
@registry.register_matcher("sgm-learned", peak=(1.0, 40), cost="ad-census", lr_checked=True,
                           chapters=("05b_beyond_the_paper",))
def sgm_learned(left, right, max_disp: int, *, checkpoint=None) -> np.ndarray:
    """``best-classical`` with SGM's penalties set at each pixel by a network: learned aggregation.

    The pipeline of :data:`stereo_edu.pipeline.BEST_CLASSICAL`, every step and setting kept (the
    AD-Census cost, SGM's eight paths with adaptive P2 in the fused pass, the subpixel fit, the
    left-right check, speckle removal and filling), but for P1 and P2, which the penalty network
    of ``checkpoint`` scales pixel by pixel from the left image
    (:func:`stereo_edu.learned.penalty_maps`): :func:`match` runs the preset with the two maps in
    place of its numbers.  An untrained network (factors of 1) gives ``best-classical`` to the bit.

    Parameters
    ----------
    left, right : (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    checkpoint : str or Path, optional
        A penalty network (:func:`stereo_edu.nn.network.penalties.save`); by default
        :data:`stereo_edu.learned.PENALTIES_CHECKPOINT`.

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense.

    Notes
    -----
    Yu et al.'s guidance stream turns the image into the weights of a learned filter (Algorithm 1).
    Here the guidance steers SGM: how much a path pays for a step of one disparity (P1) and for
    a jump (P2), which is what SGM's aggregation weighs.  The network is trained through SGM
    (:mod:`stereo_edu.ref.classical.sgm_vjp`) by ``python bench/learn_penalties.py``.
    """
    from .learned import penalty_maps

    checked = check_pair(left, right)[0]
    check_max_disp("max_disp", max_disp, checked.shape[1])          # before the network runs
    p1, p2 = penalty_maps(left, checkpoint=checkpoint)
    preset = BEST_CLASSICAL
    return match(left, right, max_disp, cost=preset["cost"], method=preset["method"],
                 cost_params=preset["cost_params"], **{**preset["params"], "p1": p1, "p2": p2})


def best_classical_band(left, right, max_disp: int) -> dict:
    """``best-classical``'s answer with what ``best-learned`` reads beside it, from one pass.

    Parameters
    ----------
    left, right : (H, W, 3) or (H, W) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.

    Returns
    -------
    dict
        ``disp``: (H, W) float32, ``se.match(..., method="best-classical")``'s map; ``holes``: (H, W) bool,
        where filling gave it (the left-right check's holes and the speckles); ``band``:
        (2 R + 1, H, W) float32, SGM's aggregated costs at the disparities nearest ``disp``
        (:func:`stereo_edu.ref.network.band.gather_band`); ``left``: the checked left image.
    """
    from .ref.network.band import gather_band

    checked = check_pair(left, right)[0]
    max_disp = check_max_disp("max_disp", max_disp, checked.shape[1])
    preset = BEST_CLASSICAL
    p = preset["params"]
    sgm_params = {k: p[k] for k in ("p1", "p2", "adaptive_p2")}
    choice = {"subpixel": p["subpixel"], "lr_check": True, "lr_threshold": p["lr_threshold"]}
    if _fusable((left, right), preset["cost"], preset["method"], preset["cost_params"], sgm_params):
        _check_memory("fused", checked.shape[:2], max_disp)
        # the pass's (H, W, D) scratch, read below before any other pass can reuse it
        disp, volume = fused.ad_census_sgm_select(left, right, max_disp, outside=p["outside"],
                                                  with_volume=True, **choice, **preset["cost_params"],
                                                  **sgm_params)
        axis = 2
    else:                                   # not 8-bit: the stages one by one, as best-classical runs them
        _check_memory("sgm", checked.shape[:2], max_disp)
        volume = aggregate(cost_volume(left, right, max_disp, cost=preset["cost"], outside=p["outside"],
                                       **preset["cost_params"]), checked, method="sgm", **sgm_params)
        disp, axis = select(volume, **choice), 0
    disp = refine(disp, checked, speckles=p["speckles"])
    holes = np.isnan(disp)
    disp = refine(disp, checked, fill=True, median_radius=p["median_radius"])
    return {"disp": disp, "holes": holes, "band": gather_band(volume, disp, axis=axis), "left": checked}


#: Memory: the fused pass's volume, which the band is read from, and the refinements, the band, the
#: features and the network's activations (16 channels) at full resolution: the growth of the resident
#: size over ``se.match`` on Motorcycle (500x741, D = 64: 239 MiB) and the KITTI 2015 frame (375x1242,
#: D = 192: 583 MiB), fitted by (volumes, planes).
@registry.register_matcher("best-learned", peak=(1.25, 90), cost="ad-census", lr_checked=True,
                           measured="resident", chapters=("05b_beyond_the_paper", "07_evaluation"))
def best_learned(left, right, max_disp: int, *, checkpoint=None) -> np.ndarray:
    """``best-classical``, then a learned look at SGM's costs around its answer: the best pipeline.

    :func:`best_classical_band` runs ``best-classical`` whole and keeps, at every pixel, SGM's
    aggregated costs at the seven disparities nearest its answer.  The band network of
    ``checkpoint`` (:class:`stereo_edu.nn.network.band.BandNet`, trained by
    ``python bench/learn_band.py``) reads them with the answer's local shape, the image's gradient
    and the filled pixels, and corrects the answer by at most 1.5 px.  An untrained network
    (a zero head) gives ``best-classical`` itself.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    checkpoint : str or Path, optional
        A band network (:func:`stereo_edu.nn.network.band.save`); by default
        :data:`stereo_edu.learned.BAND_CHECKPOINT`.

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense.
    """
    from .learned import band_correction
    from .ref.network.band import features

    parts = best_classical_band(left, right, max_disp)
    x = features(parts["disp"], parts["holes"], parts["band"], parts["left"])
    return parts["disp"] + band_correction(x, checkpoint=checkpoint)


#: The learned windows on SGM's volume inside the best pipeline: ``sgm+two-stream`` read by
#: winner-take-all with ``best-classical``'s subpixel fit and left-right check (on the same fused
#: volume: one pass gives both views; a pixel that SGM's own check drops is dropped too), then its
#: speckle removal and filling.  ``bench/tune_learned.py`` scores it on the training pool.
SGM_LEARNED = {"select": {"subpixel": "equiangular", "lr_check": True, "lr_threshold": 1.0,
                          "sgm_check": True},
               "refine": {"speckles": 100, "fill": True, "median_radius": 9}}


def learned_pipeline(left, right, max_disp: int, *, checkpoint=None) -> np.ndarray:
    """:data:`SGM_LEARNED`: the learned windows on the best pipeline's SGM, with its refinements.

    ``checkpoint`` goes to :func:`stereo_edu.learned.sgm_windows_select` (by default
    :data:`stereo_edu.learned.SGM_CHECKPOINT`).  Dense.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``, at most W.
    checkpoint : str or Path, optional
        A file of :func:`stereo_edu.nn.network.model.save_checkpoint` for
        :func:`stereo_edu.learned.sgm_windows_select`; by default
        :data:`stereo_edu.learned.SGM_CHECKPOINT`.

    Returns
    -------
    disp : (H, W) float32 ndarray
        Disparity in pixels of the left view, after :data:`SGM_LEARNED`'s selection and
        refinements.

    Raises
    ------
    MemoryError
        Before any work, when the machine lacks the memory the run would need
        (:func:`stereo_edu.memory.check`).
    """
    from .learned import sgm_windows_select

    checked = check_pair(left, right)[0]
    _check_memory("sgm+two-stream", checked.shape[:2], check_max_disp("max_disp", max_disp, checked.shape[1]))
    disp = sgm_windows_select(left, right, max_disp, checkpoint=checkpoint, **SGM_LEARNED["select"])
    return refine(disp, checked, **SGM_LEARNED["refine"])


def cost_volume(left, right, max_disp: int, *, cost: str = "ad", outside: str = "worst",
                **params) -> np.ndarray:
    """Matching cost of a rectified pair, by cost name.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``, at most W.
    cost : str
        A name from :func:`stereo_edu.costs`.
    outside : {"worst", "mean"}
        What the hypotheses whose right pixel ``x - d`` lies outside the image cost: ``"worst"``,
        1.0, as the costs give them; ``"mean"``, the mean of the pixel's other hypotheses
        (:func:`stereo_edu.ref.cost.outside_mean`: near the left border aggregation then
        carries the surface in from the image instead of a wrong match).
    **params
        Options of that cost.

    Returns
    -------
    cost : (D, H, W) float32 ndarray
        In [0, 1], lower is better; where ``x - d < 0``, 1.0 or the mean (``outside``).

    Examples
    --------
    >>> left = np.zeros((2, 5), np.uint8)
    >>> cost_volume(left, left, 3).shape
    (3, 2, 5)
    """
    fn = registry.get_cost(cost)
    registry.check_params(fn, "cost", cost, params, skip=3)
    outside = ref_cost.check_outside(outside)
    left, right = check_pair(left, right)
    volume = fn(left, right, max_disp, **params)
    if outside == "mean":           # the library's costs return a new volume; a registered one might not
        volume = ref_cost.outside_mean(volume, inplace=fn in ref_cost.COSTS.values())
    return volume


def aggregate(cost, left, right=None, *, method: str = "box", **params) -> np.ndarray:
    """Aggregate a cost volume with a registered method.

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        Matching cost; lower is better.
    left : (H, W) or (H, W, 3) ndarray
        The reference image, which guides edge-aware methods.
    right : (H, W) or (H, W, 3) ndarray, optional
        The other view, for methods that weigh both windows (bilateral, cross).
    method : str
        A name from :func:`stereo_edu.methods`.
    **params
        Options of that method (``radius=``, ``eps=``, ``p1=``, ...).

    Returns
    -------
    cost : (D, H, W) float ndarray
        The aggregated cost, same shape; lower is better.

    Examples
    --------
    >>> cost = np.full((4, 12, 13), 0.25, np.float32)
    >>> image = np.zeros((12, 13), np.uint8)
    >>> [float(aggregate(cost, image, method=m).max()) for m in ("box", "guided", "sgm")]
    [0.25, 0.25, 0.25]
    """
    cost, left, right = check_cost_images(cost, left, right)
    return _aggregate_made(cost, left, right, method, params)


def _aggregate_made(volume: np.ndarray, left: np.ndarray, right: np.ndarray, method: str,
                    params: dict) -> np.ndarray:
    """:func:`aggregate` of a checked volume and pair (or one :func:`match` has just made from its
    checked pair, of the pair's size by construction)."""
    fn = registry.get_aggregation(method)
    registry.check_params(fn, "method", method, params, skip=3)
    return fn(volume, left, right, **params)


def match(left, right, max_disp: int, *, method: str = "box", cost: str | None = None,
          subpixel: bool | str = False, lr_check: bool = False, lr_threshold: float = 1.0, speckles: int = 0,
          fill: bool = False, median_radius: int = 9, cost_params: dict | None = None, outside: str = "worst",
          fuse: bool = True, mei=(), **params) -> np.ndarray:
    """Disparity map of a rectified pair.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1]; the left image is the reference.
    max_disp : int
        Number of disparity hypotheses ``0 .. max_disp - 1``.
    method : str
        A name from :func:`stereo_edu.methods`: an aggregation (``"wta"`` aggregates
        nothing), a learned matcher (``"two-stream"``, with ``checkpoint=FILE``), or a
        baseline that makes its own disparity (``"opencv-sgbm"``, ``"best-classical"``:
        :data:`BEST_CLASSICAL`).
    cost : str, optional
        Cost name from :func:`stereo_edu.costs` for the classical methods; ``"ad"`` by
        default.  Learned methods compute their own and take none.
    subpixel : bool or {"parabola", "equiangular"}
        Refine winner-take-all by a curve through the costs at ``d - 1, d, d + 1``
        (:func:`stereo_edu.ref.disparity.subpixel`); True is the parabola.
    lr_check : bool
        Drop pixels whose right-view disparity disagrees by more than ``lr_threshold``: from
        the same volume for an aggregation, from a second run on the mirrored, swapped pair
        for a matcher.
    lr_threshold : float
        The largest disagreement the left-right check keeps, in pixels (1 by default).
    speckles : int
        Drop connected patches of at most this many pixels (0: keep all).
    fill : bool
        Fill pixels without estimate by background interpolation (KITTI devkit), then a
        weighted median over the filled pixels.
    median_radius : int
        The radius of that weighted median's window.
    cost_params : dict, optional
        Options of the cost.
    outside : {"worst", "mean"}
        The cost of hypotheses whose right pixel lies outside the image, as in
        :func:`cost_volume`; ``"mean"`` lets aggregation decide them near the left border
        (the presets of :data:`PRESETS` use it).
    fuse : bool
        Where one compiled pass computes what the stages would (cost ``"ad-census"``,
        method ``"sgm"``, uint8 images, Numba installed), run it:
        :func:`stereo_edu.ref.classical.fused.ad_census_sgm`, several times faster, with the
        same disparities but where two hypotheses tie to float32 rounding.  False
        runs the stages one by one, as the chapters show them.
    mei : bool or sequence of str
        Steps of Mei et al.'s multi-step refinement (:func:`stereo_edu.ref.mei.mei_refine`) to run
        on the aggregated volume, by name from :data:`stereo_edu.ref.mei.MEI_STEPS`
        (``"outliers"``, ``"voting"``, ``"interpolation"``, ``"adjustment"``, ``"subpixel"``), each
        on its own; True runs all five.  ``"outliers"`` is the left-right check (its
        ``lr_threshold``) and ``"subpixel"`` the parabola with a 3x3 median, so they replace
        ``lr_check`` and ``subpixel``, which must then be off (without the ``"subpixel"`` step,
        ``subpixel`` fits the map Mei's steps leave); ``speckles`` and ``fill`` run after it.
        Aggregations only (a matcher gives no volume).  Empty (the default): none.
    **params
        Options of the method.

    Returns
    -------
    disp : (H, W) float32 ndarray
        Disparity in pixels of the left view; NaN where there is no estimate.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = rng.integers(0, 256, (9, 16, 3), dtype=np.uint8)
    >>> left = np.roll(right, 2, axis=1)          # left[x] = right[x - 2]
    >>> match(left, right, 4, method="box", radius=1)[1:-1, 4:-1]
    array([[2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.],
           [2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.],
           [2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.],
           [2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.],
           [2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.],
           [2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.],
           [2., 2., 2., 2., 2., 2., 2., 2., 2., 2., 2.]], dtype=float32)
    """
    registry.check_method(method)             # fail on a bad name before any work
    for flag, value in (("fuse", fuse), ("lr_check", lr_check), ("fill", fill)):
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{flag} must be True or False, got {value!r}")
    fit = ref_disparity.subpixel_fit(subpixel)
    speckles = check_int("speckles", speckles, 0, 2**31 - 1,
                         "a patch size in pixels >= 0 (0: keep every patch)")
    lr_threshold = check_number("lr_threshold", lr_threshold, 0, lo_open=False, hint=" (pixels)")
    median_radius = check_int("median_radius", median_radius, 0, 2**15, "a window radius in pixels >= 0")
    outside = ref_cost.check_outside(outside)
    if cost_params is not None and not isinstance(cost_params, dict):
        raise ValueError(f"cost_params must be a dict of the cost's options, e.g. {{'radius': 3}}, "
                         f"got {type(cost_params).__name__} {cost_params!r}")
    steps = _mei_steps(mei, lr_check, fit)
    raw = (left, right)
    left, right = check_pair(left, right)     # convert once; later checks are cheap on float32
    matcher = registry.get_matcher(method)
    fusable = matcher is None and fuse and _fusable(raw, cost, method, cost_params or {}, params)
    max_disp = check_max_disp("max_disp", max_disp, left.shape[1])
    row = registry.method_row(method)
    if not row.preset and row.peak is not None:     # a preset's own match checks the method it runs;
        _check_memory("fused" if fusable and not steps else method, left.shape[:2], max_disp)
    if matcher is not None:
        given = [name for name, v in [("cost", cost), ("cost_params", cost_params), ("subpixel", fit),
                                      ("outside", outside != "worst"), ("mei", steps)] if v]
        if given:
            raise ValueError(f"method {method!r} computes its own cost volume, so {', '.join(given)} "
                             "does not apply (lr_check, speckles and fill do)")
        if lr_check and row.lr_checked:
            raise ValueError(f"method {method!r} runs its own left-right check; lr_check does not apply")
        registry.check_params(matcher, "method", method, params, skip=3)
        disp = matcher(*raw, max_disp, **params)    # as given: best-classical's fused pass wants uint8
        if lr_check:
            disp = ref_disparity.lr_check(disp, _right_view(matcher, raw, max_disp, params),
                                          threshold=lr_threshold)
    elif fusable and not steps:
        disp = fused.ad_census_sgm_select(*raw, max_disp, subpixel=fit, lr_check=lr_check,
                                          lr_threshold=lr_threshold, outside=outside, **(cost_params or {}),
                                          **params)
    elif fusable:
        volume, *winners = fused.ad_census_sgm_volume(*raw, max_disp, outside=outside, winners=True,
                                                      **(cost_params or {}), **params)
        disp = _mei(winners, volume, left, lr_threshold, steps, fit)
    else:
        with made_here():                   # the volumes below are made here, from the checked pair
            volume = cost_volume(left, right, max_disp, cost=cost or "ad", outside=outside,
                                 **(cost_params or {}))
            volume = _aggregate_made(volume, left, right, method, params)
            if steps:
                disp = _mei(ref_disparity.wta_both_views(volume), volume, left, lr_threshold, steps, fit)
            else:
                disp = select(volume, subpixel=fit or False, lr_check=lr_check, lr_threshold=lr_threshold)
    return refine(disp, left, speckles=speckles, fill=fill, median_radius=median_radius)


def _mei_steps(mei, lr_check: bool, fit) -> dict:
    """The switches of :func:`stereo_edu.ref.mei.mei_refine` that ``mei`` names (empty: none), refusing
    a name it does not know and the refinements its steps replace."""
    if isinstance(mei, bool | np.bool_):
        names = ref_mei.MEI_STEPS if mei else ()
    elif isinstance(mei, str) or not all(isinstance(n, str) for n in _iterable(mei)):
        raise ValueError(f"mei must be True, False or a sequence of step names from "
                         f"{', '.join(ref_mei.MEI_STEPS)}, got {mei!r}")
    else:
        names = tuple(mei)
    unknown = [n for n in names if n not in ref_mei.MEI_STEPS]
    if unknown:
        raise ValueError(f"mei: unknown step {unknown[0]!r}; the steps are {', '.join(ref_mei.MEI_STEPS)}")
    if names and lr_check:
        raise ValueError("mei detects the outliers itself (its 'outliers' step is the left-right check, "
                         "lr_threshold its tolerance): give lr_check=False with it")
    if "subpixel" in names and fit:
        raise ValueError("mei's 'subpixel' step is the parabola and a 3x3 median: "
                         "give subpixel=False with it")
    return {step: step in names for step in ref_mei.MEI_STEPS} if names else {}


def _mei(winners, volume, left, lr_threshold: float, steps: dict, fit) -> np.ndarray:
    """Mei et al.'s ``steps`` on both views' ``winners`` of ``volume``, then the subpixel ``fit`` where
    its own subpixel step is off (the map it leaves holds whole disparities)."""
    disp = ref_mei.mei_refine(*winners, volume, left, threshold=lr_threshold, **steps)
    return ref_disparity.subpixel(volume, disp, fit=fit) if fit else disp


def _iterable(value) -> tuple:
    try:
        return tuple(value)
    except TypeError:
        return (None,)


def _right_view(matcher, raw, max_disp: int, params: dict) -> np.ndarray:
    """The right view's disparity by a matcher that gives the left view's: the same matcher run on
    the mirrored pair with the views swapped, mirrored back.

    Mirrored, the right image is a left image (its matches lie at ``x - d`` of the mirrored left),
    so any matcher serves, learned ones too; it costs a second run.
    """
    left, right = (np.ascontiguousarray(image[:, ::-1]) for image in raw)
    return np.ascontiguousarray(matcher(right, left, max_disp, **params)[:, ::-1])


def _check_memory(kind: str, shape: tuple[int, int], max_disp: int) -> None:
    """Refuse, before any work, a match that would need more memory than the machine has."""
    H, W = shape

    def fits(room: int) -> str:
        fit = memory.largest_max_disp(kind, H, W, room)
        shrink = "a pair downscaled by 2 (and max_disp halved) needs about 1/8 of it"
        text = f"max_disp {fit} or less would fit, or {shrink}" if fit >= 2 else shrink
        if kind not in ("fused", "opencv-sgbm"):
            text += "; opencv-sgbm and sgm on the ad-census cost need the least"
        return text

    memory.check(memory.match_bytes(kind, H, W, max_disp),
                 f"method {kind if kind != 'fused' else 'sgm (ad-census)'} on a {W}x{H} pair at "
                 f"max_disp {max_disp}", fits)


def _keywords(fn) -> set[str]:
    return {p.name for p in inspect.signature(fn).parameters.values() if p.kind is p.KEYWORD_ONLY}


#: The options of the cost and of SGM that the fused pass takes too (``impl``, for one, it does not).
_FUSED_COST = _keywords(fused.ad_census_sgm) & _keywords(ref_cost.ad_census)
_FUSED_SGM = _keywords(fused.ad_census_sgm) & _keywords(ref_aggregate.sgm)


def _fusable(raw, cost, method, cost_params, params) -> bool:
    """Whether :func:`stereo_edu.ref.classical.fused.ad_census_sgm` gives what the stages would (else they
    run, and report any bad option)."""
    return (cost == "ad-census" and method == "sgm" and numba_available()
            and all(getattr(image, "dtype", None) == np.uint8 for image in raw)
            and set(cost_params) <= _FUSED_COST and set(params) <= _FUSED_SGM)


def select(volume: np.ndarray, *, subpixel: bool | str = False, lr_check: bool = False,
           lr_threshold: float = 1.0) -> np.ndarray:
    """Winner-take-all on an aggregated volume, with the volume-based refinements of :func:`match`.

    The left-right check compares the integer winners of both views (the right view's are
    integers), and the subpixel offset is added after it to the pixels it keeps.

    Parameters
    ----------
    volume : (D, H, W) float ndarray
        Aggregated cost; lower is better.
    subpixel : bool or {"parabola", "equiangular"}
        Refine winner-take-all by a curve through the costs at ``d - 1, d, d + 1``
        (:func:`stereo_edu.ref.disparity.subpixel`); True is the parabola, False (the default)
        keeps integer disparities.
    lr_check : bool
        Set NaN where the left view's winner and the right view's (from the same volume)
        disagree by more than ``lr_threshold``.
    lr_threshold : float
        The largest disagreement the left-right check keeps, in pixels (1 by default).

    Returns
    -------
    disp : (H, W) float ndarray
        Disparity in pixels of the left view; NaN where the left-right check dropped it.
    """
    fit = ref_disparity.subpixel_fit(subpixel)
    if lr_check:
        disp, disp_right = ref_disparity.wta_both_views(volume)      # one pass over the volume
        disp = ref_disparity.lr_check(disp, disp_right, threshold=lr_threshold)
    else:
        disp = ref_disparity.wta(volume)
    return ref_disparity.subpixel(volume, disp, fit=fit) if fit else disp


def refine(disp: np.ndarray, left: np.ndarray, *, speckles: int = 0, fill: bool = False,
           median_radius: int = 9) -> np.ndarray:
    """The map-based refinements of :func:`match`: speckle removal, then hole filling.

    Parameters
    ----------
    disp : (H, W) float ndarray
        Disparity of the left view; NaN where there is no estimate.
    left : (H, W) or (H, W, 3) ndarray
        The reference image, uint8 or float in [0, 1]: the guide of the weighted median.
    speckles : int
        Drop connected patches of at most this many pixels
        (:func:`stereo_edu.ref.disparity.remove_speckles`); 0 (the default) keeps all.
    fill : bool
        Fill the pixels without estimate by background interpolation
        (:func:`stereo_edu.ref.disparity.fill_holes`), then replace them by a weighted median
        (:func:`stereo_edu.ref.disparity.weighted_median`) guided by ``left``.
    median_radius : int
        The radius of that weighted median's window (9 by default).

    Returns
    -------
    disp : (H, W) float32 ndarray
        The refined map; NaN left only where ``fill`` is False (or no pixel had an estimate).
    """
    if speckles:
        disp = ref_disparity.remove_speckles(disp, max_size=speckles)
    if fill:
        holes = np.isnan(disp)
        if holes.any():
            disp = ref_disparity.fill_holes(disp)
            disp = ref_disparity.weighted_median(disp, left, mask=holes, radius=median_radius)
    return disp.astype(np.float32, copy=False)
