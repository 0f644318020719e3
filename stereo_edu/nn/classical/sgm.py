"""Semi-global matching in torch: a batched, differentiable twin of :func:`stereo_edu.ref.classical.sgm.sgm`.

Each path runs Hirschmüller's recursion (his Eq. 13) one line of pixels at a time, the line a
``(B, D, N)`` slice of the volume, so autograd sees a few whole-line operations per step.  The
penalties may be per-pixel maps, and both they and the cost receive gradients: through each
``min``, the branch that won (a disparity kept, changed by one for P1, or a jump for P2) is the
one that learns.  That is what lets a network learn SGM's penalties from the image
(:mod:`stereo_edu.nn.network.penalties`).

Where the previous pixel ``p - r`` lies outside the image the path starts, ``L_r = C``; here that
is a previous line of zeros: ``min(0, 0 + P1, 0 + P2) - 0 = 0`` for non-negative penalties.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ...ref.classical import sgm_vjp
from ...ref.classical.sgm import DEFAULT_P1, DEFAULT_P2, check_paths
from ...ref.impl import resolve
from ..checks import check_cost

__all__ = ["sgm", "p2_maps", "grey_levels"]


def grey_levels(image: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) in [0, 1] -> (B, H, W) grey levels 0..255, the channel mean."""
    total = image[:, 0]
    for c in range(1, image.shape[1]):
        total = total + image[:, c]
    return total / image.shape[1] * 255


def _as_map(value, name: str, cost: torch.Tensor) -> torch.Tensor:
    B, _, H, W = cost.shape
    if isinstance(value, torch.Tensor):
        if value.shape != (B, H, W) or not value.is_floating_point():
            raise ValueError(f"{name} must be a float or a float tensor (B, H, W) = ({B}, {H}, {W}) to match "
                             f"cost, got shape {tuple(value.shape)} and dtype {value.dtype}")
        if not bool(torch.isfinite(value).all()) or bool((value < 0).any()):
            raise ValueError(f"{name} must be finite and non-negative everywhere")
        return value.to(cost.dtype)
    value = float(value)
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    return cost.new_full((B, H, W), value)


def p2_maps(p1: torch.Tensor, p2: torch.Tensor, grey, dirs) -> list[torch.Tensor]:
    """Per direction ``r`` of ``dirs``, the (B, H, W) P2 that the steps pay:

    ``P2(p, r) = max(P1(p), P2(p) / max(1, |I(p) - I(p - r)|))``.

    Where ``p - r`` is outside the image the difference counts as 1 (the path starts there; P2 is
    unused there).

    Parameters
    ----------
    p1, p2 : (B, H, W) float tensor
        P1 and the P2 before the adaptive rule, at each pixel.
    grey : (B, H, W) float tensor or None
        Grey levels 0..255 of the reference image (:func:`grey_levels`); None: ``max(P1, P2)`` for
        every direction.
    dirs : sequence of (dy, dx)
        The path directions.

    Returns
    -------
    list of (B, H, W) tensor
        One map per direction of ``dirs``, differentiable in ``p1`` and ``p2``.
    """
    if grey is None:
        p2 = torch.maximum(p1, p2)
        return [p2] * len(dirs)
    H, W = grey.shape[1:]
    out = []
    for dy, dx in dirs:
        diff = torch.ones_like(grey)
        ys, yp = slice(max(dy, 0), H + min(dy, 0)), slice(max(-dy, 0), H + min(-dy, 0))
        xs, xp = slice(max(dx, 0), W + min(dx, 0)), slice(max(-dx, 0), W + min(-dx, 0))
        diff[:, ys, xs] = (grey[:, ys, xs] - grey[:, yp, xp]).abs()
        out.append(torch.maximum(p1, p2 / diff.clamp(min=1.0)))
    return out


def _step(prev: torch.Tensor, cost: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor) -> torch.Tensor:
    """Eq. 13 for one line: ``prev`` L_r(p - r, .), ``cost`` C(p, .), (B, D, N); ``p1``, ``p2`` (B, 1, N)."""
    m = prev.amin(dim=1, keepdim=True)
    padded = F.pad(prev, (0, 0, 1, 1), value=float("inf"))
    near = torch.minimum(padded[:, :-2], padded[:, 2:]) + p1        # from d - 1 or d + 1
    return cost + torch.minimum(torch.minimum(prev, m + p2), near) - m


def _path(cost: torch.Tensor, r, p1: torch.Tensor, p2: torch.Tensor) -> torch.Tensor:
    """L_r of a (B, D, H, W) volume; ``p1``, ``p2`` (B, H, W)."""
    B, D, H, W = cost.shape
    dy, dx = r
    if dy == 0:                                   # horizontal: the lines are columns
        xs = range(W) if dx > 0 else range(W - 1, -1, -1)
        prev = cost.new_zeros((B, D, H))
        cols = [None] * W
        for x in xs:
            prev = _step(prev, cost[..., x], p1[:, None, :, x], p2[:, None, :, x])
            cols[x] = prev
        return torch.stack(cols, dim=-1)
    ys = range(H) if dy > 0 else range(H - 1, -1, -1)
    prev = cost.new_zeros((B, D, W))
    rows = [None] * H
    for y in ys:
        if dx:                                    # prev[x] holds L_r(x - dx); zeros where outside
            prev = F.pad(prev[..., :-1], (1, 0)) if dx > 0 else F.pad(prev[..., 1:], (0, 1))
        prev = _step(prev, cost[:, :, y], p1[:, None, y], p2[:, None, y])
        rows[y] = prev
    return torch.stack(rows, dim=2)


class _Compiled(torch.autograd.Function):
    """SGM by the compiled kernels of :mod:`stereo_edu.ref.classical.sgm_vjp`, item by item of the batch."""

    @staticmethod
    def forward(ctx, cost, p1, p2, dirs):
        totals, ctx.records = [], []
        for b in range(cost.shape[0]):
            total, record = sgm_vjp.forward(cost[b].detach().permute(1, 2, 0).cpu().numpy(),
                                            p1[b].detach().cpu().numpy(), p2[b].detach().cpu().numpy(), dirs)
            totals.append(torch.from_numpy(total).permute(2, 0, 1))
            ctx.records.append(record)
        return torch.stack(totals).to(cost.device)

    @staticmethod
    def backward(ctx, grad):
        g_cost, g_p1, g_p2 = [], [], []
        for b, record in enumerate(ctx.records):
            gc, g1, g2 = sgm_vjp.backward(grad[b].permute(1, 2, 0).cpu().numpy(), record)
            g_cost.append(torch.from_numpy(gc).permute(2, 0, 1))
            g_p1.append(torch.from_numpy(g1))
            g_p2.append(torch.from_numpy(g2))
        device = grad.device
        return (torch.stack(g_cost).to(device), torch.stack(g_p1).to(device), torch.stack(g_p2).to(device),
                None)


#: The implementations of :func:`sgm`: "auto" is "compiled" where Numba imports, else "eager".
SGM_IMPLS = ("auto", "compiled", "eager")


def sgm(cost: torch.Tensor, left: torch.Tensor | None = None, *, p1=DEFAULT_P1, p2=DEFAULT_P2, paths=8,
        adaptive_p2: bool = False, impl: str = "auto") -> torch.Tensor:
    """Semi-global matching of a batch of cost volumes: ``(1 / n) sum_r L_r``; differentiable.

    Parameters
    ----------
    cost : (B, D, H, W) float tensor
        Matching cost, lower is better (in [0, 1] for the defaults' scale).
    left : (B, C, H, W) float tensor, optional
        The reference images in [0, 1]; needed only with ``adaptive_p2``.
    p1, p2 : float or (B, H, W) float tensor
        The penalties for a change of one pixel and for a larger jump, as numbers or as
        per-pixel maps (non-negative); gradients flow into tensors.
    paths : {8, 4} or sequence of (dy, dx)
        As in :func:`stereo_edu.ref.classical.sgm.sgm`.
    adaptive_p2 : bool
        ``P2(p, r) = max(P1(p), P2(p) / max(1, |I(p) - I(p - r)|))`` with ``I`` the grey levels
        0..255 of ``left``; else ``max(P1, P2)``.
    impl : {"auto", "compiled", "eager"}
        ``"eager"``: the recursion in torch, line by line, differentiated by autograd (the
        readable version); ``"compiled"``: the kernels of :mod:`stereo_edu.ref.classical.sgm_vjp`,
        which record each step's branch and send the gradient back along them (about fifty
        times faster); ``"auto"`` is ``"compiled"`` where Numba imports.

    Returns
    -------
    (B, D, H, W) tensor
        The mean over the paths of L_r, in the cost's dtype.

    Notes
    -----
    The rule of the reference: on the same volume and penalties, float64 agrees with
    :func:`stereo_edu.ref.classical.sgm.sgm` to rounding (``tests/test_sgm.py``).  Every step is a
    few operations on a whole line, so a 128 x 256 crop is about 1300 steps over the eight paths;
    the compiled passes of :mod:`stereo_edu.ref.classical.fused` run the same rule for inference.

    Examples
    --------
    >>> c = torch.full((1, 3, 2, 4), 0.5, dtype=torch.float64)
    >>> c[0, 1, :, 1] = 0.0
    >>> sgm(c, p1=0.1, p2=1.0, paths=[(0, 1)])[0].argmin(dim=0).tolist()
    [[0, 1, 1, 1], [0, 1, 1, 1]]
    """
    check_cost(cost)
    dirs = check_paths(paths)
    p1 = _as_map(p1, "p1", cost)
    p2 = _as_map(p2, "p2", cost)
    grey = None
    if adaptive_p2:
        if not isinstance(left, torch.Tensor) or left.ndim != 4 or left.shape[0] != cost.shape[0] \
                or left.shape[2:] != cost.shape[2:] or left.shape[1] not in (1, 3):
            got = tuple(left.shape) if isinstance(left, torch.Tensor) else type(left).__name__
            raise ValueError(f"adaptive_p2=True needs left, a tensor (B, C, H, W) = ({cost.shape[0]}, C, "
                             f"{cost.shape[2]}, {cost.shape[3]}) with C = 1 or 3, got {got}")
        grey = grey_levels(left.to(cost.dtype))
    jumps = p2_maps(p1, p2, grey, dirs)
    if resolve(impl, SGM_IMPLS, fallback="eager") == "compiled":
        return _Compiled.apply(cost, p1, torch.stack(jumps, dim=1), dirs)
    total = sum(_path(cost, r, p1, jump) for r, jump in zip(dirs, jumps, strict=True))
    return total / len(dirs)
