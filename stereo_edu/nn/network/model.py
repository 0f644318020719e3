"""The whole network of Yu et al. (2018) in torch: :class:`StereoNet`, its config, and checkpoints.

``StereoNet(config)`` maps a rectified pair ``(B, 3, H, W)`` in [0, 1] to a
disparity ``(B, H, W)``: Siamese features (Table 1), the feature volume
(Eq. (1)), the 3D encoder-decoder (Table 2) to the initial cost C0, an
aggregation (the two-stream network of Algorithm 1, one of its ablations, none,
or a classical filter), and soft-argmin (Eq. (6)).  With ``config.cost`` ``"ad"``,
``"census"`` or ``"ad-census"`` a classical cost (:mod:`stereo_edu.nn.cost`) times one learned
scale replaces the features and the 3D network, so that only the aggregation
is learned on top of it.  :class:`ModelConfig` lives
in :mod:`stereo_edu.ref.network.model` (plain Python, shared with the NumPy twin
:func:`stereo_edu.ref.network.model.forward`) and is re-exported here.
:func:`save_checkpoint` / :func:`load_checkpoint` store a model with its config.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import re
import tempfile
from pathlib import Path

import torch
from torch import nn

from ...checks import check_max_disp
from ...ref.impl import available
from ...ref.network.model import FILTERS as REF_FILTERS
from ...ref.network.model import (
    INITIAL_COST_SCALE,
    NETWORK_AGGREGATIONS,
    NETWORK_COSTS,
    TWO_STREAM_MODES,
    ModelConfig,
    as_config,
)
from ..checks import check_pair
from ..classical.aggregate import box, guided
from ..cost import ad, ad_census, census, pipeline_sgm
from ..disparity import local_soft_argmin, soft_argmin
from .cost_net import CostNet
from .features import FeatureExtractor
from .two_stream import TwoStream
from .windows import WindowStream

__all__ = ["NETWORK_AGGREGATIONS", "NETWORK_COSTS", "FILTERS", "FORMAT", "ModelConfig", "StereoNet",
           "kernel_threads", "save_checkpoint", "load_checkpoint", "write_small_network",
           "read_small_network"]

#: Twin of :data:`stereo_edu.ref.network.model.FILTERS`: the fixed filters of C0, batched.
FILTERS = {
    "none": lambda cost, left, config: cost,
    "box": lambda cost, left, config: box(cost, radius=config.box_radius),
    "guided": lambda cost, left, config: guided(cost, left, radius=config.guided_radius,
                                                eps=config.guided_eps),
}
assert FILTERS.keys() == REF_FILTERS.keys(), \
    "nn.network.model.FILTERS and ref.network.model.FILTERS name the same filters"

#: The ``"format"`` entry of a checkpoint written by :func:`save_checkpoint`.
FORMAT = "stereo_edu.checkpoint/1"


class StereoNet(nn.Module):
    """The deep stereo network of Yu et al. (2018) with a switchable cost aggregation.

    Parameters
    ----------
    config : ModelConfig, optional
        Sizes, cost and aggregation; None gives the paper's network at our
        defaults: F = 32 (the paper's), G = 8 and D = 192 (the paper gives
        neither: G is our choice, 192 GC-Net's range), learned cost, two-stream.

    Notes
    -----
    Children: ``features`` (:class:`~stereo_edu.nn.network.features.FeatureExtractor`,
    one module for both views: the Siamese branches share their weights),
    ``cost_net`` (:class:`~stereo_edu.nn.network.cost_net.CostNet`) and, for the
    two-stream modes, ``aggregation``
    (:class:`~stereo_edu.nn.network.two_stream.TwoStream`); ``aggregation`` is None
    for ``"none"``, ``"box"`` and ``"guided"``, which have no learned
    aggregation.  At the default sizes it has 2,849,585 parameters: 160,192 in the
    features, 2,685,217 in the 3D network and 4,176 in the two streams.

    With a classical cost (``config.cost`` ``"ad"`` or ``"census"``)
    ``features`` and ``cost_net`` are None and C0 is
    ``exp(log_scale) * cost(left, right)``, by :func:`stereo_edu.nn.cost.ad` or
    :func:`stereo_edu.nn.cost.census` (``radius=config.census_radius``);
    ``log_scale`` is a scalar parameter, initialised to
    ``log(INITIAL_COST_SCALE)`` (why a scale: :class:`ModelConfig`), and the
    proposal stream starts as the identity
    (:meth:`~stereo_edu.nn.network.two_stream.ProposalStream.reset_identity`): from a
    random filter of the scaled cost soft-argmin saturates and the training
    stalls (Motorcycle bad-2 89 % after 500 steps, against 34 % for census
    winner-take-all).  The
    parameters are ``log_scale`` and those of ``aggregation``: 4,177 for
    G = 8 and a guidance width of 16 with the two streams, 1 for ``"none"``,
    ``"box"`` and ``"guided"``.  The census cost has no gradient (its bits
    come from comparisons), the AD cost has one; neither has weights.

    In training mode each view's features take their own batch statistics (one
    call each), as :class:`~stereo_edu.nn.network.features.FeatureExtractor` documents.
    :func:`stereo_edu.ref.network.model.forward` is the NumPy twin of ``eval()`` mode.

    References
    ----------
    L. Yu, Y. Wang, Y. Wu and Y. Jia, "Deep stereo matching with explicit cost
    aggregation sub-architecture", AAAI 2018, Fig. 2, Tables 1 and 2, Algorithm 1, Eq. (6).

    Examples
    --------
    >>> net = StereoNet(ModelConfig(features=2, proposals=2, max_disp=4)).eval()
    >>> net(torch.rand(1, 3, 6, 9), torch.rand(1, 3, 6, 9)).shape
    torch.Size([1, 6, 9])
    >>> sum(p.numel() for p in StereoNet().parameters())
    2849585
    >>> census_net = StereoNet(ModelConfig(max_disp=16, cost="census"))
    >>> census_net.features is None, sum(p.numel() for p in census_net.parameters())
    (True, 4177)
    """

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        config = ModelConfig() if config is None else config
        if not isinstance(config, ModelConfig):
            raise ValueError(f"config must be a ModelConfig or None, got {type(config).__name__} "
                             "(use ModelConfig.from_dict for a dict)")
        self.config = config
        if config.cost == "learned":
            self.features = FeatureExtractor(config.features)
            self.cost_net = CostNet(config.features)
        else:
            self.features = self.cost_net = None
            self.log_scale = nn.Parameter(torch.tensor(math.log(INITIAL_COST_SCALE)))
        if config.proposal_stream == "windows":
            self.aggregation = WindowStream(config.windows, config.guidance_width)
        elif config.aggregation in TWO_STREAM_MODES:
            self.aggregation = TwoStream(config.proposals, config.guidance_width, config.aggregation,
                                         config.fusion)
            if (config.cost != "learned" or config.fusion == "sum") and config.aggregation != "no-proposals":
                self.aggregation.proposal.reset_identity()   # start from the cost C0 itself
        else:
            self.aggregation = None

    def with_max_disp(self, max_disp: int) -> StereoNet:
        """This network, or a copy of it that searches ``max_disp`` disparities: the weights do not
        depend on the range, so a network trained at one ``max_disp`` runs at any other."""
        if self.config.max_disp == max_disp:
            return self
        param = next(self.parameters())
        resized = StereoNet(dataclasses.replace(self.config, max_disp=max_disp)).to(param.device, param.dtype)
        resized.load_state_dict(self.state_dict())
        return resized.train(self.training)

    def extra_repr(self) -> str:
        return f"config={self.config}"

    def _aggregate(self, cost: torch.Tensor, left: torch.Tensor, streams: bool) -> tuple[torch.Tensor, dict]:
        """The aggregated cost, and (two-stream modes, if ``streams``) the two streams."""
        cfg = self.config
        if self.aggregation is not None and streams:
            aggregated, proposals, guidance = self.aggregation(cost, left, return_streams=True)
            return aggregated, {"proposals": proposals, "guidance": guidance}
        if self.aggregation is not None:
            return self.aggregation(cost, left), {}
        return FILTERS[cfg.aggregation](cost, left, cfg), {}

    def _classical_cost(self, left: torch.Tensor, right: torch.Tensor, max_disp: int) -> torch.Tensor:
        """The unscaled classical cost ``(B, D, H, W)`` in [0, 1], 1.0 where ``x - d < 0``."""
        if self.config.cost == "ad":
            return ad(left, right, max_disp)
        if self.config.cost == "ad-census":
            return ad_census(left, right, max_disp, radius=self.config.census_radius)
        if self.config.cost == "ad-census+sgm":
            return pipeline_sgm(left, right, max_disp)
        return census(left, right, max_disp, radius=self.config.census_radius)

    def forward(self, left: torch.Tensor, right: torch.Tensor, *, return_volumes: bool = False):
        """Disparity of the left view.

        Parameters
        ----------
        left, right : (B, 3, H, W) float tensor
            The rectified pair in [0, 1], in the dtype and on the device of the
            parameters; ``max_disp <= W``.
        return_volumes : bool
            Also return the intermediate volumes.

        Returns
        -------
        disp : (B, H, W) tensor
            Sub-pixel disparity in ``[0, max_disp - 1]``; differentiable.
        volumes : dict, with ``return_volumes``
            ``"disp"`` (B, H, W), ``"cost"`` (B, D, H, W) (C0; for a classical
            cost the scaled one, ``exp(log_scale) * cost``), ``"aggregated"``
            (B, D, H, W); for the two-stream modes also ``"proposals"``
            (B, G, D, H, W) and ``"guidance"`` (B, G, H, W), None where the
            ablation drops that stream.
        """
        if torch.is_grad_enabled():      # training as it always ran: a resumed run takes the same steps
            return self._forward(left, right, return_volumes)
        with kernel_threads():
            return self._forward(left, right, return_volumes)

    def _forward(self, left, right, return_volumes):
        check_pair(left, right)
        B, C, H, W = left.shape
        max_disp = check_max_disp("max_disp", self.config.max_disp, W)
        if self.config.cost == "learned":
            feat_left, feat_right = self.features(left), self.features(right)    # (B, F, H2, W2) each
            size = (max_disp, H, W)
            if not return_volumes and isinstance(self.aggregation, TwoStream) \
                    and self.cost_net.inferring(feat_left) and self.aggregation.filters_by_pixel(feat_left):
                # Inference: the sum fusion reads C0 as layer 37's eight phases, never interleaved
                phases = self.cost_net.phases(feat_left, feat_right, max_disp // 2, size)
                del feat_left, feat_right
                aggregated, streams = self.aggregation.from_phases(phases, left, size), {}
            else:
                # C0 (B, D, H, W) of the volume (B, 2F, D/2, H2, W2), which inference never builds
                cost = self.cost_net.from_features(feat_left, feat_right, max_disp // 2, size=size)
                del feat_left, feat_right
                aggregated, streams = self._aggregate(cost, left, return_volumes)  # (B, D, H, W)
        else:
            raw = self._classical_cost(left, right, max_disp)               # (B, D, H, W) in [0, 1]
            scale = self.log_scale.exp()
            radius = self.config.soft_argmin_radius
            if self.config.proposal_stream == "windows" and not return_volumes and radius \
                    and not self.training and self.aggregation.infers_by_the_references(raw):
                # Inference: the same windows, sum, scale and soft-argmin, without the fused volume
                return self.aggregation.disparity(raw, left, scale, radius)
            cost = raw * scale                                               # C0
            if self.config.proposal_stream == "windows":
                # The windows are linear in C0: filter the unscaled cost, whose confidence does
                # not depend on the learned scale, then scale (the NumPy twin does the same).
                aggregated, streams = self._aggregate(raw, left, return_volumes)
                aggregated = aggregated * scale
            else:
                aggregated, streams = self._aggregate(cost, left, return_volumes)
        if aggregated.dtype in (torch.bfloat16, torch.float16):              # under autocast: a bf16
            aggregated = aggregated.float()                                  # disparity is 0.25 px coarse
        with torch.autocast(aggregated.device.type, enabled=False):
            if self.config.soft_argmin_radius and not self.training:
                disp = local_soft_argmin(aggregated, radius=self.config.soft_argmin_radius)
            else:
                disp = soft_argmin(aggregated)                               # (B, H, W)
        if not return_volumes:
            return disp
        return {"disp": disp, "cost": cost, "aggregated": aggregated, **streams}


@contextlib.contextmanager
def kernel_threads():
    """Run the Numba kernels a network calls on torch's threads, and leave torch's count as it was.

    Numba's OpenMP threading layer and torch load one ``libgomp``: a parallel kernel sets OpenMP's
    thread count to Numba's (every core) in the calling thread as it starts, and torch reads the same
    setting, so one kernel call would undo ``torch.set_num_threads(1)``, and two such processes on
    two cores would each run two spinning threads.  Inside, Numba takes torch's count; on the way
    out torch's count is set back.  :meth:`StereoNet.forward` runs in it without autograd (inference
    and validation, where the compiled soft-argmin and the sum fusion's filter run); a training step
    is left as it was, since setting Numba's count there made a resumed run differ from an unbroken
    one in the last bits (``tests/test_train.py``), and a classical cost's SGM in a training step
    still resets torch's count.
    """
    threads = torch.get_num_threads()
    numba, before = None, None
    if available():
        import numba

        if threads < numba.config.NUMBA_NUM_THREADS:      # else Numba's count is torch's already
            before = numba.get_num_threads()
            numba.set_num_threads(threads)
    try:
        yield
    finally:
        if before is not None:
            numba.set_num_threads(before)
        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)


def save_checkpoint(path, model: StereoNet, *, optimizer: torch.optim.Optimizer | None = None,
                    extra: dict | None = None) -> Path:
    """Write ``model`` (and optionally its optimizer) with its config to ``path``, atomically.

    Parameters
    ----------
    path : str or Path
        The file to (over)write; its folder must exist.
    model : StereoNet
    optimizer : torch.optim.Optimizer, optional
        Its ``state_dict()`` is stored under ``"optimizer"``.
    extra : dict, optional
        Stored under ``"extra"`` (epoch, metrics, ...): plain values and tensors
        only, since :func:`load_checkpoint` unpickles nothing else.

    Returns
    -------
    path : Path

    Notes
    -----
    The file is a ``torch.save`` of ``{"format": FORMAT, "config":
    model.config.to_dict(), "model": model.state_dict(), ["optimizer": ...,
    "extra": ...]}``, written to a temporary file in the same folder and moved
    over ``path`` with ``os.replace``: a crash mid-write never leaves a
    truncated checkpoint under the name.
    """
    if not isinstance(model, StereoNet):
        raise ValueError(f"model must be a StereoNet, got {type(model).__name__}")
    if extra is not None and not isinstance(extra, dict):
        raise ValueError(f"extra must be a dict or None, got {type(extra).__name__}")
    payload = {"format": FORMAT, "config": model.config.to_dict(), "model": model.state_dict()}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    if extra is not None:
        payload["extra"] = extra
    return _save_atomically(Path(path), payload)


def _save_atomically(path: Path, payload: dict) -> Path:
    """``torch.save(payload)`` into a temporary file beside ``path``, then moved over it."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)                           # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _load_file(path: Path, map_location):
    """What ``torch.load(path, weights_only=True)`` reads, its refusals said in one line naming ``path``."""
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    if not path.is_file():
        raise ValueError(f"checkpoint {path} is not a file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as err:                          # truncated zip, garbage, a forbidden pickle global, ...
        # torch words it "Unsupported global: GLOBAL x" or, for a module it blocks, "unsupported GLOBAL x".
        blocked = re.search(r"unsupported (?:global:? )?GLOBAL ([\w.]+)", str(err), re.IGNORECASE)
        if blocked:
            raise ValueError(f"{path} was refused: unpickling it would load the Python object "
                             f"{blocked[1]}, and checkpoints are read with weights_only=True, which never "
                             "runs code from a file (save the model with save_checkpoint)") from None
        first = str(err).splitlines()[0][:200] if str(err) else ""
        if "weights_only" in first:                   # torch's advice to load it unsafely is not ours
            first = "torch's weights-only reader refused it"
        raise ValueError(f"{path} is not a readable checkpoint ({type(err).__name__}: {first})") from err
    return ckpt


def _read(path: Path, map_location) -> dict:
    """The checkpoint dict at ``path``, read without unpickling anything but tensors and plain data."""
    ckpt = _load_file(path, map_location)
    if not isinstance(ckpt, dict) or "format" not in ckpt:
        raise ValueError(f"{path} is not a stereo_edu checkpoint: a torch file without a 'format' entry "
                         f"(got {type(ckpt).__name__}; write checkpoints with save_checkpoint)")
    if ckpt["format"] != FORMAT:
        raise ValueError(f"{path} has checkpoint format {ckpt['format']!r}; this version reads {FORMAT!r}")
    for key in ("config", "model"):
        if not isinstance(ckpt.get(key), dict):
            raise ValueError(f"{path} is a damaged stereo_edu checkpoint: its {key!r} entry is missing "
                             f"or not a dict")
    return ckpt


def _check_state(path: Path, model: StereoNet, state: dict) -> None:
    """Name the keys and shapes where ``state`` does not fit ``model``."""
    want = model.state_dict()
    missing, unexpected = sorted(set(want) - set(state)), sorted(set(state) - set(want))
    wrong = [f"{k} {tuple(getattr(state[k], 'shape', ()))} (model {tuple(want[k].shape)})"
             for k in sorted(set(want) & set(state))
             if not isinstance(state[k], torch.Tensor) or state[k].shape != want[k].shape]
    problems = [f"{what}: {', '.join(keys[:5])}{' ...' if len(keys) > 5 else ''}"
                for what, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong))
                if keys]
    if problems:
        raise ValueError(f"{path}: the stored state dict does not fit StereoNet({model.config}): "
                         + "; ".join(problems))


def load_checkpoint(path, *, config: ModelConfig | None = None,
                    map_location="cpu") -> tuple[StereoNet, dict]:
    """Read a checkpoint of :func:`save_checkpoint`: the model, rebuilt from its stored config.

    Parameters
    ----------
    path : str or Path
    config : ModelConfig or dict, optional
        The config the caller expects; a ValueError names the fields where the stored one differs.
    map_location : str, torch.device or callable
        Passed to ``torch.load``; a str or device also moves the model there.

    Returns
    -------
    model : StereoNet
        In ``eval()`` mode, in the dtype of the stored weights.
    checkpoint : dict
        The whole stored dict (``"format"``, ``"config"``, ``"model"``, and
        ``"optimizer"`` / ``"extra"`` when saved).

    Notes
    -----
    Read with ``torch.load(path, weights_only=True)`` only: a file that asks to
    run code while unpickling (any global other than tensors and plain
    containers) is refused, never executed.  A missing file raises
    FileNotFoundError; anything else that is wrong raises ValueError with the path.
    """
    path = Path(path)
    ckpt = _read(path, map_location)
    try:
        stored = ModelConfig.from_dict(ckpt["config"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path} holds an invalid config: {err}") from err
    if config is not None:
        asked = as_config(config)
        diff = [f"{k} = {v!r} (checkpoint) vs {asked.to_dict()[k]!r} (asked)"
                for k, v in stored.to_dict().items() if asked.to_dict()[k] != v]
        if diff:
            raise ValueError(f"{path} was saved with a different config: {'; '.join(diff)}")
    model = StereoNet(stored)
    state = ckpt["model"]
    _check_state(path, model, state)
    bad = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise ValueError(f"{path}: the weights hold NaN or infinite values ({', '.join(bad[:3])}"
                         f"{' ...' if len(bad) > 3 else ''}); the network would return no disparity")
    dtype = next((v.dtype for v in state.values() if v.is_floating_point()), torch.float32)
    model.to(dtype).load_state_dict(state)
    if isinstance(map_location, str | torch.device):
        model.to(torch.device(map_location))
    return model.eval(), ckpt


def write_small_network(path, net: nn.Module, kind: str, *, recipe: dict, history=None) -> Path:
    """Write a small network of a ``width`` (the penalty and band networks) as a ``kind`` checkpoint.

    A plain dict of tensors, numbers and strings, read back with ``weights_only=True``; written
    as :func:`save_checkpoint` writes, to a temporary file first and then moved to the name, so that
    a stop never leaves half a file.

    Parameters
    ----------
    path : str or Path
        The file to write; refused (FileExistsError) if it exists.  Its folder is made.
    net : nn.Module
        The network; it has a ``width``, the one argument that builds it.
    kind : str
        What the file holds, which :func:`read_small_network` checks.
    recipe : dict
        How it was trained (numbers and strings), kept in the file.
    history : str or Path, optional
        A CSV of the run whose text goes into the file.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists: give another path or remove it")
    state = {"kind": kind, "width": net.width, "state_dict": net.state_dict(), "recipe": dict(recipe),
             "history": Path(history).read_text() if history else ""}
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save_atomically(path, state)


def read_small_network(path, kind: str, build) -> tuple[nn.Module, dict]:
    """The network of a :func:`write_small_network` file of ``kind``, in eval mode, and the file's entries.

    A missing, truncated or foreign file is refused by name, as :func:`load_checkpoint` refuses it.

    Parameters
    ----------
    path : str or Path
        The file.
    kind : str
        What it must hold.
    build : callable
        ``build(width)`` makes the network that the file's weights go into.

    Returns
    -------
    net, info : nn.Module, dict
        The network, and the file's other entries (its kind, width, recipe and history).
    """
    path = Path(path)
    state = _load_file(path, "cpu")
    if not isinstance(state, dict) or state.get("kind") != kind:
        raise ValueError(f"{path} is not a {kind!r} checkpoint of {build.__module__}.save")
    net = build(state["width"])
    net.load_state_dict(state["state_dict"])
    net.eval()
    return net, {k: v for k, v in state.items() if k != "state_dict"}
