"""SGM with its vector-Jacobian product: what a network needs to learn SGM's penalties.

:func:`forward` is :func:`stereo_edu.ref.classical.sgm.sgm` with per-pixel P1 and per-direction,
per-pixel P2, and it records, for every pixel, disparity and path, which branch of Eq. 13 won.
:func:`backward` takes the gradient of a loss with respect to SGM's output and walks each path
in reverse, sending it to the entry of the previous pixel that the branch read: the cost gets
every pixel's gradient, P1 the share of the branches that changed disparity by one, P2 that of
the jumps.  SGM is piecewise linear in its inputs, so this is its exact gradient wherever no two
branches tie (at a tie, one of them is a valid subgradient).

Both run compiled (:mod:`stereo_edu.ref._compiled.sgm_vjp`), in an (H, W, D) layout; the torch
autograd of :func:`stereo_edu.nn.classical.sgm.sgm` (``impl="eager"``) is the readable twin, and
the tests hold the two equal, values and gradients.
"""

from __future__ import annotations

import numpy as np

from ...checks import check_volume
from .sgm import check_paths

__all__ = ["forward", "backward"]


def _penalty(value: np.ndarray, name: str, shape: tuple, dtype) -> np.ndarray:
    value = np.asarray(value)
    if value.shape != shape or not np.issubdtype(value.dtype, np.floating):
        raise ValueError(f"{name} must be a float array of shape {shape}, got shape {value.shape} "
                         f"and dtype {value.dtype}")
    if not np.isfinite(value).all() or (value < 0).any():
        raise ValueError(f"{name} must be finite and non-negative everywhere")
    return np.ascontiguousarray(value, dtype)


def forward(cost: np.ndarray, p1: np.ndarray, p2: np.ndarray, paths=8) -> tuple[np.ndarray, tuple]:
    """SGM of an (H, W, D) volume with penalty maps, and the record :func:`backward` needs.

    Parameters
    ----------
    cost : (H, W, D) float32 or float64 ndarray
        Matching cost, the D hypotheses of a pixel contiguous.
    p1 : (H, W) float ndarray
        P1 at each pixel, non-negative.
    p2 : (n, H, W) float ndarray
        The P2 of each of the ``n`` directions of ``paths`` at each pixel, non-negative (the
        caller applies any adaptive rule, e.g. :func:`stereo_edu.nn.classical.sgm.p2_maps`).
    paths : {8, 4} or sequence of (dy, dx)
        As in :func:`stereo_edu.ref.classical.sgm.sgm`.

    Returns
    -------
    total : (H, W, D) ndarray, the cost's dtype
        ``(1 / n) sum_r L_r``.
    record : tuple
        The directions, each path's branch codes (n, H, W, D) uint8 and argmins (n, H, W) int32.
    """
    from .._compiled import sgm_vjp as _compiled

    cost = check_volume("cost", cost)
    if cost.dtype not in (np.float32, np.float64):
        cost = cost.astype(np.float32)
    cost = np.ascontiguousarray(cost)
    H, W, D = cost.shape
    dirs = check_paths(paths)
    p1 = _penalty(p1, "p1", (H, W), cost.dtype)
    p2 = _penalty(p2, "p2", (len(dirs), H, W), cost.dtype)
    total = np.zeros_like(cost)
    L = np.empty_like(cost)
    choice = np.empty((len(dirs), H, W, D), np.uint8)
    argm = np.empty((len(dirs), H, W), np.int32)
    scale = cost.dtype.type(1 / len(dirs))
    for i, (dy, dx) in enumerate(dirs):
        _compiled.forward(cost, p1, p2[i], dy, dx, scale, total, L, choice[i], argm[i])
    return total, (dirs, choice, argm)


def backward(grad: np.ndarray, record: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gradients of a loss with respect to :func:`forward`'s cost, P1 and P2, from ``dLoss/dtotal``.

    Parameters
    ----------
    grad : (H, W, D) float ndarray
        The gradient with respect to ``total``.
    record : tuple
        :func:`forward`'s record of the same call.

    Returns
    -------
    grad_cost : (H, W, D) ndarray
    grad_p1 : (H, W) ndarray
    grad_p2 : (n, H, W) ndarray
        In ``grad``'s dtype.
    """
    from .._compiled import sgm_vjp as _compiled

    dirs, choice, argm = record
    grad = np.ascontiguousarray(grad)
    n, H, W, D = choice.shape
    if grad.shape != (H, W, D):
        raise ValueError(f"grad must have the shape of the forward's total {(H, W, D)}, got {grad.shape}")
    scale = grad.dtype.type(1 / n)
    g_cost = np.zeros_like(grad)
    g_p1 = np.zeros((H, W), grad.dtype)
    g_p2 = np.zeros((n, H, W), grad.dtype)
    A = np.empty_like(grad)
    for i, (dy, dx) in enumerate(dirs):
        np.multiply(grad, scale, out=A)
        _compiled.backward(A, choice[i], argm[i], dy, dx, g_cost, g_p1, g_p2[i])
    return g_cost, g_p1, g_p2
