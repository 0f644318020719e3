"""Learned methods in the registry: the network of Yu et al. (2018), run from a checkpoint.

``se.match(left, right, max_disp, method="two-stream", checkpoint=FILE)`` runs the
:class:`stereo_edu.nn.network.model.StereoNet` stored in ``FILE`` (its config says which
cost and which aggregation it was trained with: the learned cost or a classical
one, the two streams or an ablation).  ``method="census+two-stream"`` runs only
checkpoints whose cost is the census transform: the paper's aggregation learned
on top of a classical cost, "pipelines without cost aggregation".  Torch is
imported only when a method runs, so ``import stereo_edu`` stays light.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from . import registry
from .checks import check_max_disp, check_pair
from .paths import DATA, missing_file

__all__ = ["AD_CENSUS_CHECKPOINT", "CENSUS_CHECKPOINT", "CENSUS_PAPER_CHECKPOINT",
           "DEFAULT_CHECKPOINT", "FINETUNED_CHECKPOINT", "LONG_CHECKPOINT", "LONG_FINETUNED_CHECKPOINT",
           "MAX_CHECKPOINT", "NONE_CHECKPOINT", "SGM_CHECKPOINT", "SYNTHETIC_CHECKPOINT", "WISE_CHECKPOINT",
           "ad_census_two_stream", "census_two_stream", "penalty_maps", "sgm_two_stream",
           "sgm_windows_select", "two_stream", "PENALTIES_CHECKPOINT",
           "BAND_CHECKPOINT", "band_correction"]

#: The default of ``"two-stream"`` (``data/checkpoints/`` of the repository): the weights of the
#: long run's network :data:`LONG_CHECKPOINT` and of its fine-tuned copy
#: :data:`LONG_FINETUNED_CHECKPOINT`, interpolated (the blend with the lowest held-out synthetic EPE:
#: :func:`stereo_edu.train.interpolate`), read by soft-argmin around the best disparity
#: (``soft_argmin_radius=3``).
DEFAULT_CHECKPOINT = DATA / "checkpoints" / "two_stream_long_wise.pt"

#: The synthetic recipe of :data:`SYNTHETIC_CHECKPOINT` run for 55,000 steps instead of 8000
#: (synthetic pairs only): the parent of the default.
LONG_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("two_stream_long.pt")

#: :data:`LONG_CHECKPOINT` fine-tuned on real pairs as well (``../shared/real-train``, never the
#: evaluation samples), by the recipe of :data:`FINETUNED_CHECKPOINT`: the default's other parent.
LONG_FINETUNED_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("two_stream_long_real.pt")

#: The default before the long run: :data:`SYNTHETIC_CHECKPOINT` and :data:`FINETUNED_CHECKPOINT`
#: interpolated (``0.3 * synthetic + 0.7 * fine-tuned``), read at ``soft_argmin_radius=3``.
WISE_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("two_stream_wise.pt")

#: The synthetic network fine-tuned on real pairs as well (``../shared/real-train``, never the
#: evaluation samples): one parent of :data:`WISE_CHECKPOINT`.
FINETUNED_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("two_stream_real.pt")

#: The whole network trained on synthetic pairs only (F = 8, G = 4, sum fusion, 8000 steps): the
#: parent of :data:`FINETUNED_CHECKPOINT`, and the one the book's comparisons of fusions and
#: ablations use (:data:`MAX_CHECKPOINT` and :data:`NONE_CHECKPOINT` share its recipe).
SYNTHETIC_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("two_stream.pt")

#: The default checkpoint of ``"census+two-stream"`` (a config with ``cost="census"``): the guidance
#: stream choosing among classical windows of the census cost (``proposal_stream="windows"``).
CENSUS_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("census_windows.pt")

#: The default checkpoint of ``"ad-census+two-stream"``: the same guidance stream and windows as
#: :data:`CENSUS_CHECKPOINT`, trained by the same recipe on the AD-Census cost.
AD_CENSUS_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("ad_census_windows.pt")

#: The default checkpoint of ``"sgm+two-stream"`` and of :func:`stereo_edu.pipeline.learned_pipeline`: the
#: guidance stream choosing, per pixel, between the best classical pipeline's SGM volume itself and
#: windows of it (``cost="ad-census+sgm"``, ``proposal_stream="windows"``; ``data/checkpoints/README.md``).
SGM_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("sgm_windows.pt")

#: The paper's proposal stream (3x3x3 support) learned on the census cost: the default of
#: ``"census+two-stream"`` until the windows replaced it; ``checkpoint=CENSUS_PAPER_CHECKPOINT`` runs it.
CENSUS_PAPER_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("census_two_stream.pt")

#: The same network and recipe as the synthetic one with the paper's max fusion (Eq. (5) as written):
#: chapter 05 reads it, ``method="two-stream", checkpoint=MAX_CHECKPOINT`` runs it.
MAX_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("two_stream_max.pt")

#: The synthetic recipe trained with ``aggregation="none"``: the baseline the streams must beat.
NONE_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("none.pt")
#: The penalty network of ``sgm-learned`` (:func:`stereo_edu.pipeline.sgm_learned`;
#: :mod:`stereo_edu.nn.network.penalties`): SGM's P1 and P2 per pixel, learned on the tuning part of
#: ``../shared/real-train`` by ``python bench/learn_penalties.py``.
PENALTIES_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("sgm_penalties.pt")
#: The default of ``best-learned``'s band network (:func:`band_correction`): ``python bench/learn_band.py``.
BAND_CHECKPOINT = DEFAULT_CHECKPOINT.with_name("band.pt")


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime: float, max_disp: int | None):
    """The checkpoint's network with ``max_disp`` hypotheses (None: as stored), in eval mode.

    Cached per file version; the resized network reuses the cached stored one.
    """
    from .data.checkpoint_file import check_checkpoint_file
    from .nn.network.model import load_checkpoint

    if max_disp is None:
        return load_checkpoint(check_checkpoint_file(path, "checkpoint"))[0].eval()
    return _load(path, mtime, None).with_max_disp(max_disp).eval()


def _checkpoint_path(method: str, checkpoint, default: Path) -> Path:
    """The file of ``checkpoint`` (``default`` if None), refused by name when it is not there."""
    if checkpoint is not None and not isinstance(checkpoint, str | os.PathLike):
        raise ValueError(f"checkpoint must be the path of a file, got {checkpoint!r}")
    path = Path(checkpoint) if checkpoint is not None else default
    if checkpoint is None and not path.is_file():
        raise ValueError(f"method {method!r} needs a trained network: {missing_file(path)}; "
                         "or pass checkpoint=FILE (--checkpoint FILE)")
    if not path.is_file():
        if path.is_relative_to(DATA):                  # one of the project's own, absent from this copy
            raise FileNotFoundError(f"checkpoint {missing_file(path)}")
        raise FileNotFoundError(f"{path}: no such checkpoint")
    return path


def _model(method: str, checkpoint, default: Path, cost: str | None, max_disp: int, device: str):
    """The network of ``checkpoint`` (``default`` if None), whose cost must be ``cost``, at ``max_disp``."""
    path = _checkpoint_path(method, checkpoint, default)
    mtime = path.stat().st_mtime
    stored = _load(str(path), mtime, None).config.cost
    if cost is not None and stored != cost:
        raise ValueError(f"method {method!r} runs a network trained on the {cost!r} cost, but checkpoint "
                         f"{path} holds one with cost={stored!r}; run it with method='two-stream'")
    return _load(str(path), mtime, max_disp).to(device)


def _run(method: str, left, right, max_disp: int, checkpoint, default: Path, device: str,
         cost: str | None = None) -> np.ndarray:
    """The disparity of the network in ``checkpoint`` (``default`` if None), whose cost must be ``cost``."""
    import torch

    from .nn.checks import check_device
    from .nn.images import to_batch

    left, right = check_pair(left, right)
    H, W, C = left.shape
    if C != 3:
        raise ValueError(f"method {method!r} needs RGB images (H, W, 3), got {left.shape}")
    max_disp = check_max_disp("max_disp", max_disp, W)
    device = check_device(device)
    model = _model(method, checkpoint, default, cost, max_disp, device)
    dtype = next(model.parameters()).dtype
    left, right = (to_batch(im, dtype=dtype, device=device) for im in (left, right))
    with torch.no_grad():
        disp = model(left, right)[0]                                        # (H, W)
    return disp.float().cpu().numpy()


#: Memory: at inference (the sum fusion as one filter per pixel, the 3-D network in the channels-last
#: layout, layers 19 and 21 from the features without the feature volume, C0 read as layer 37's
#: phases) the resident size's growth as tests/test_memory.py measures it, 270, 318, 432 and 820
#: planes at 420x640 (max_disp 48), 500x741 (64 and 96) and 300x741 (192), fitted within 8 %, above.
@registry.register_matcher("two-stream", peak=(3.8, 100), cost="learned", measured="resident",
                           chapters=("07_evaluation",))
def two_stream(left, right, max_disp: int, *, checkpoint=None, device: str = "cpu") -> np.ndarray:
    """Disparity by the learned network of a checkpoint, whatever its cost.

    Parameters
    ----------
    left, right : (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1].
    max_disp : int
        Disparities ``0 .. max_disp - 1``; even for a learned cost (the network's
        half-resolution volume holds ``max_disp / 2``).  It may differ from the one
        the network was trained with.
    checkpoint : str or Path, optional
        A file of :func:`stereo_edu.nn.network.model.save_checkpoint`; by default
        :data:`DEFAULT_CHECKPOINT`.  Its config decides the cost (``"learned"``,
        ``"ad"`` or ``"census"``) and the aggregation (the two streams or an ablation).
    device : str
        Torch device to run on ("cpu", "cuda").

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense; soft-argmin (Eq. (6) of the paper) over all D, or around the arg-min where the
        checkpoint's ``soft_argmin_radius`` says so (the default checkpoint: 3).
    """
    return _run("two-stream", left, right, max_disp, checkpoint, DEFAULT_CHECKPOINT, device)


#: Memory (and that of ``ad-census+two-stream`` and ``best-learned:windows``): the cost, its seven windows,
#: and one image row of the fused cost at a time; the growth of the peak resident size over the match, on
#: Motorcycle (500x741, D = 64: 9.4 volumes, 9.9 for ad-census) and the KITTI 2015 frame (375x1242,
#: D = 192: 8.5), fitted by (volumes, planes) within 8 %, above.
@registry.register_matcher("census+two-stream", peak=(8.0, 140), cost="census", measured="resident",
                           chapters=("07_evaluation",))
def census_two_stream(left, right, max_disp: int, *, checkpoint=None, device: str = "cpu") -> np.ndarray:
    """Disparity by the two-stream aggregation learned on top of the census cost.

    Parameters
    ----------
    left, right : (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1].
    max_disp : int
        Disparities ``0 .. max_disp - 1``, any number up to the width (the census
        cost has no half-resolution volume); it may differ from the one the
        network was trained with.
    checkpoint : str or Path, optional
        A file of :func:`stereo_edu.nn.network.model.save_checkpoint` whose config has
        ``cost="census"`` (any other is refused); by default :data:`CENSUS_CHECKPOINT`.
    device : str
        Torch device to run on ("cpu", "cuda").

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense; soft-argmin (Eq. (6) of the paper) over all D, or around the arg-min where the
        checkpoint's ``soft_argmin_radius`` says so (the default checkpoint: 2).

    Notes
    -----
    The default checkpoint offers the guidance stream classical windows of the cost --
    boxes of 3 to 33 pixels and the guided filter -- and has learned which to trust at each
    pixel (:mod:`stereo_edu.ref.network.windows`); :data:`CENSUS_PAPER_CHECKPOINT` holds the
    paper's proposal stream learned on the same cost.  C0 is the census cost
    (:func:`stereo_edu.nn.cost.census`, window radius ``config.census_radius``) times one
    learned scale, and only the aggregation of the config is learned: a few thousand
    parameters, against 2.8 million for the whole network.  This tests the paper's claim
    that its aggregation helps "pipelines without cost aggregation".
    """
    return _run("census+two-stream", left, right, max_disp, checkpoint, CENSUS_CHECKPOINT, device,
                cost="census")


@registry.register_matcher("ad-census+two-stream", peak=(8.0, 140), cost="ad-census", measured="resident")
def ad_census_two_stream(left, right, max_disp: int, *, checkpoint=None, device: str = "cpu") -> np.ndarray:
    """Disparity by the learned choice among classical windows of the AD-Census cost.

    Parameters
    ----------
    left, right : (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1].
    max_disp : int
        Disparities ``0 .. max_disp - 1``, any number up to the width.
    checkpoint : str or Path, optional
        A file of :func:`stereo_edu.nn.network.model.save_checkpoint` whose config has
        ``cost="ad-census"`` (any other is refused); by default :data:`AD_CENSUS_CHECKPOINT`.
    device : str
        Torch device to run on ("cpu", "cuda").

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense; soft-argmin around the arg-min (the default checkpoint: radius 2).

    Notes
    -----
    :func:`census_two_stream` on the cost of the best classical pipeline
    (:func:`stereo_edu.nn.cost.ad_census`): with ``lr_check=True, speckles=100, fill=True``
    in :func:`stereo_edu.match` the learned windows take the place of SGM in it.
    """
    return _run("ad-census+two-stream", left, right, max_disp, checkpoint, AD_CENSUS_CHECKPOINT, device,
                cost="ad-census")


def sgm_windows_select(left, right, max_disp: int, *, checkpoint=None, subpixel="equiangular",
                       lr_check: bool = False, lr_threshold: float = 1.0,
                       sgm_check: bool = False) -> np.ndarray:
    """The learned windows on SGM's volume, read by winner-take-all: ``"sgm+two-stream"``'s core.

    Parameters
    ----------
    left, right : (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1].
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    checkpoint : str or Path, optional
        A :func:`stereo_edu.nn.network.model.save_checkpoint` file with ``cost="ad-census+sgm"`` and
        ``proposal_stream="windows"``; by default :data:`SGM_CHECKPOINT`.
    subpixel : {"equiangular", "parabola", None}
        The subpixel fit through the fused costs around the winner (:func:`stereo_edu.pipeline.select`).
    lr_check, lr_threshold
        The left-right check on the same fused volume: the right view's winners are read from it
        (one pass gives both), no second run.
    sgm_check : bool
        With ``lr_check``, also drop the pixels that the same check drops on SGM's volume alone (the
        best classical pipeline's own check): occlusions that the windows smooth into a consistent
        mistake, which the fused volume's check keeps.  SGM's winners come from the pass that makes
        its volume, so this costs nothing more.

    Returns
    -------
    disp : (H, W) float32 ndarray
        NaN where the check drops a pixel.

    Notes
    -----
    What :func:`stereo_edu.ref.network.model.forward` computes up to the aggregated cost, then
    :func:`stereo_edu.pipeline.select`, in the (H, W, D) layout of the compiled SGM pass: SGM's
    volume (:func:`stereo_edu.ref.classical.fused.pipeline_sgm_cost`), the windows by OpenCV
    (:func:`stereo_edu.ref.network.windows.proposals_hwd`), their confidence, the guidance stream in
    torch, then the guidance-weighted sum and both views' winners row by row
    (:mod:`stereo_edu.ref._compiled.windows`), so that the fused volume is never written.
    The tests hold it equal to the stages.
    """
    import torch

    from .checks import check_bool, check_number
    from .nn.network.model import kernel_threads
    from .ref.classical.fused import pipeline_sgm_cost
    from .ref.disparity import lr_check as lr_check_maps
    from .ref.disparity import subpixel_fit
    from .ref.network.windows import confidence_hwd, fuse_wta_hwd, proposals_hwd

    fit = subpixel_fit(subpixel) if subpixel is not None else None
    lr_check = check_bool("lr_check", lr_check)
    sgm_check = check_bool("sgm_check", sgm_check)
    lr_threshold = check_number("lr_threshold", lr_threshold, 0, lo_open=False, hint=" (pixels)")
    left, right = check_pair(left, right)
    if left.shape[2] != 3:
        raise ValueError(f"method 'sgm+two-stream' needs RGB images (H, W, 3), got {left.shape}")
    max_disp = check_max_disp("max_disp", max_disp, left.shape[1])
    model = _model("sgm+two-stream", checkpoint, SGM_CHECKPOINT, "ad-census+sgm", max_disp, "cpu")
    config = model.config
    if config.proposal_stream != "windows":
        raise ValueError(f"method 'sgm+two-stream' runs windows checkpoints (proposal_stream='windows'), "
                         f"got proposal_stream={config.proposal_stream!r}")
    with kernel_threads():                     # Numba's kernels on torch's threads
        # SGM's volume (H, W, D) and its own winners of both views, which the compiled pass takes anyway
        volume, sgm_left, sgm_right = pipeline_sgm_cost(left, right, max_disp, layout="hwd", winners=True)
        proposals = proposals_hwd(volume, left, config.windows)                              # (G, H, W, D)
        del volume
        features = confidence_hwd(proposals)                                                 # (2G, H, W)
        dtype = next(model.parameters()).dtype
        with torch.no_grad():
            image = torch.from_numpy(np.ascontiguousarray(left.transpose(2, 0, 1)))[None].to(dtype)
            weights = model.aggregation.guidance(image, torch.from_numpy(features)[None].to(dtype))[0]
        weights = np.ascontiguousarray(weights.float().numpy())
        disp, disp_right, offset = fuse_wta_hwd(proposals, weights, fit)
        if lr_check:
            disp = lr_check_maps(disp, disp_right, threshold=lr_threshold)
            if sgm_check:                                           # what SGM's own check drops too
                disp[np.isnan(lr_check_maps(sgm_left, sgm_right, threshold=lr_threshold))] = np.nan
        return disp + offset if fit else disp


#: Memory (and that of :func:`stereo_edu.pipeline.learned_pipeline`): SGM's volume and its 7 windows in
#: the (H, W, D) layout, and one (D, H, W) copy for the guided filters; NumPy's peak as traced is 10.0
#: volumes + 67 planes at 250x370 (32), 500x741 (64), 200x300 (24) and 420x640 (48), within 1 %; the
#: planes raised to 120 for the guidance stream's activations in torch, which tracemalloc does not see.
@registry.register_matcher("sgm+two-stream", peak=(10.0, 120), cost="ad-census+sgm")
def sgm_two_stream(left, right, max_disp: int, *, checkpoint=None) -> np.ndarray:
    """Disparity by the learned windows on the best classical pipeline's SGM volume.

    Parameters
    ----------
    left, right : (H, W, 3) ndarray
        Rectified pair, uint8 or float in [0, 1].
    max_disp : int
        Disparities ``0 .. max_disp - 1``.
    checkpoint : str or Path, optional
        A windows checkpoint with ``cost="ad-census+sgm"``; by default :data:`SGM_CHECKPOINT`.

    Returns
    -------
    disp : (H, W) float32 ndarray
        Dense: winner-take-all on the guidance-weighted sum of the windows, with the equiangular
        subpixel fit (:func:`sgm_windows_select`); :func:`stereo_edu.pipeline.learned_pipeline` adds
        ``best-classical``'s refinements.

    Notes
    -----
    The guidance stream of Yu et al. (Algorithm 1; Eq. (5) with the guidance-weighted sum) choosing,
    at each pixel, between SGM's aggregated cost itself (``box:0``) and boxes and guided filters
    of it: SGM's paths decide along its scan lines, the windows add the 2-D support that its
    streaks lack, and the guidance learns where each helps from the image and from each
    proposal's confidence.
    """
    return sgm_windows_select(left, right, max_disp, checkpoint=checkpoint)


@functools.lru_cache(maxsize=8)
def _small_net(kind: str, path: str, mtime: float):
    """The small network of a file version, ``kind`` ``"penalties"`` or ``"band"``, in eval mode (cached, as
    :func:`_load` caches networks).  The band network's weights are laid out channels-last: on a CPU its
    full-resolution convolutions then run about twice as fast."""
    import torch

    from .nn.network import band, penalties

    if kind == "band":
        return band.load(path)[0].to(memory_format=torch.channels_last)
    return penalties.load(path)[0]


def penalty_maps(left, *, checkpoint=None) -> tuple[np.ndarray, np.ndarray]:
    """SGM's P1 and P2 at each pixel of ``left``, as the penalty network of ``checkpoint`` sets them.

    Parameters
    ----------
    left : (H, W, 3) ndarray
        The reference view, uint8 or float in [0, 1].
    checkpoint : str or Path, optional
        A :func:`stereo_edu.nn.network.penalties.save` file; by default :data:`PENALTIES_CHECKPOINT`.

    Returns
    -------
    p1, p2 : (H, W) float64 ndarray
        :data:`stereo_edu.pipeline.BEST_CLASSICAL`'s P1 and P2 times the network's factors; SGM
        applies its adaptive rule to P2 as before.
    """
    import torch

    from .checks import as_image
    from .nn.network.model import kernel_threads
    from .ref.classical.fused import PIPELINE_SGM

    path = _checkpoint_path("sgm-learned", checkpoint, PENALTIES_CHECKPOINT)
    net = _small_net("penalties", str(path), path.stat().st_mtime)
    shape = np.shape(left)
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"the penalty network needs an RGB left image (H, W, 3), got shape {shape}")
    image = torch.from_numpy(np.ascontiguousarray(as_image(left, "left").transpose(2, 0, 1)))[None]
    with kernel_threads(), torch.no_grad():
        factors = net(image)[0].double().numpy()
    return PIPELINE_SGM["p1"] * factors[0], PIPELINE_SGM["p2"] * factors[1]


def band_correction(features, *, checkpoint=None) -> np.ndarray:
    """The correction of ``best-learned``'s band network at each pixel, in pixels.

    Parameters
    ----------
    features : (C, H, W) ndarray
        :func:`stereo_edu.ref.network.band.features` of ``best-classical``'s answer.
    checkpoint : str or Path, optional
        A :func:`stereo_edu.nn.network.band.save` file; by default :data:`BAND_CHECKPOINT`.

    Returns
    -------
    (H, W) float32 ndarray
        Within ``[-RANGE, RANGE]`` (:data:`stereo_edu.ref.network.band.RANGE`).
    """
    import torch

    from .nn.network.model import kernel_threads

    path = _checkpoint_path("best-learned", checkpoint, BAND_CHECKPOINT)
    net = _small_net("band", str(path), path.stat().st_mtime)
    x = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))[None]
    with kernel_threads(), torch.inference_mode():
        return np.ascontiguousarray(net(x.contiguous(memory_format=torch.channels_last))[0].numpy())
