"""Rectified two-view geometry: disparity, depth and occlusion.

After rectification the two cameras differ by a horizontal baseline ``B``;
a scene point at depth ``Z`` appears in the left view at column ``x`` and in
the right view at ``x - d`` on the same row, with ``d = f * B / Z - doffs``
(``doffs`` = the difference of the principal points, zero for KITTI).
"""

from __future__ import annotations

import numpy as np

from .checks import as_image, check_disp

__all__ = ["disparity_to_depth", "occlusion_mask", "point_cloud"]


def disparity_to_depth(disp, focal: float, baseline: float, *, doffs: float = 0.0) -> np.ndarray:
    """Depth from disparity, ``Z = f * B / (d + doffs)``.

    Parameters
    ----------
    disp : (H, W) float ndarray
        Disparity in pixels; NaN where unknown.
    focal : float
        Focal length in pixels.
    baseline : float
        Baseline; the depth comes in the same unit (Middlebury: mm, KITTI: m).
    doffs : float
        ``cx_right - cx_left`` in pixels (Middlebury's ``doffs``; 0 for KITTI).

    Returns
    -------
    depth : (H, W) float32 ndarray
        NaN where ``disp`` is unknown or ``d + doffs <= 0`` (a point at infinity).

    Examples
    --------
    >>> disparity_to_depth(np.array([[10.0, 0.0, np.nan]]), 1000.0, 0.5)
    array([[50., nan, nan]], dtype=float32)
    """
    disp = check_disp(disp).astype(np.float64)
    denom = disp + doffs
    depth = np.full(disp.shape, np.nan)
    ok = np.isfinite(denom) & (denom > 0)
    depth[ok] = focal * baseline / denom[ok]
    return depth.astype(np.float32)


def occlusion_mask(disp_gt, *, tolerance: float = 0.0) -> np.ndarray:
    """Left pixels hidden in the right view, from the left ground truth alone.

    Parameters
    ----------
    disp_gt : (H, W) float ndarray
        Left-view disparity; NaN where unknown (such pixels occlude nothing).
    tolerance : float
        How far (px) a nearer point must land past a pixel's match to hide it.
        The default 0 agrees with MiddEval3's ``mask0nocc.png`` (made with
        both views' ground truth) on 96.9 % of the Motorcycle (Q) pixels.

    Returns
    -------
    occluded : (H, W) bool ndarray
        True where the pixel has no match: its right-view position ``x - d``
        lies outside the image, or a pixel further right in the left view
        with a larger disparity lands at or left of it (``x' - d' <= x - d -
        tolerance`` for some ``x' > x``), so a nearer surface covers it.

    Notes
    -----
    A left pixel can only be hidden by a point to its right: a point to its
    left with a larger disparity moves further left still.  So one running
    minimum of ``x - d`` from the right end of each row decides every pixel.

    Examples
    --------
    >>> d = np.array([[1, 1, 1, 1, 3, 3, 3, 3.0]])     # a near object from x = 4 on
    >>> occlusion_mask(d).astype(int)
    array([[1, 0, 1, 1, 0, 0, 0, 0]])
    """
    disp_gt = check_disp(disp_gt, "disp_gt").astype(np.float64)
    H, W = disp_gt.shape
    target = np.arange(W) - disp_gt                            # (H, W) right-view column
    target_or_inf = np.where(np.isfinite(target), target, np.inf)
    # smallest target among the pixels strictly to the right of x
    suffix_min = np.minimum.accumulate(target_or_inf[:, ::-1], axis=1)[:, ::-1]
    right_of = np.concatenate([suffix_min[:, 1:], np.full((H, 1), np.inf)], axis=1)
    hidden = right_of <= target - tolerance
    outside = target < -0.5
    return np.isfinite(target) & (hidden | outside)


def point_cloud(disp, calib, *, image=None) -> tuple[np.ndarray, np.ndarray | None]:
    """3-D points of a disparity map, in the left camera's frame.

    Parameters
    ----------
    disp : (H, W) float ndarray
        Left-view disparity; NaN where unknown (no point).
    calib : object with ``cam0`` (3x3), ``baseline`` and ``doffs``
        A :class:`stereo_edu.data.io.Calib`, for instance.
    image : (H, W, 3) ndarray, optional
        Colours of the points: uint8, or uint16 / float in [0, 1] (made 8-bit).

    Returns
    -------
    points : (N, 3) float32 ndarray
        ``X = (x - cx) Z / f``, ``Y = (y - cy) Z / f``, ``Z = f B / (d + doffs)``, in the
        unit of the baseline (Middlebury: mm), for the pixels with a finite depth.
    colors : (N, 3) uint8 ndarray or None

    Examples
    --------
    >>> class C: cam0 = np.array([[100.0, 0, 1], [0, 100.0, 0], [0, 0, 1]]); baseline = 2.0; doffs = 0.0
    >>> point_cloud(np.array([[np.nan, 10.0]]), C())[0]          # pixel (0, 1): on the axis, Z = 20
    array([[ 0.,  0., 20.]], dtype=float32)
    """
    disp = check_disp(disp)
    f, cx, cy = float(calib.cam0[0, 0]), float(calib.cam0[0, 2]), float(calib.cam0[1, 2])
    depth = disparity_to_depth(disp, f, float(calib.baseline), doffs=float(calib.doffs)).astype(np.float64)
    y, x = np.nonzero(np.isfinite(depth))
    z = depth[y, x]
    points = np.stack([(x - cx) * z / f, (y - cy) * z / f, z], axis=1).astype(np.float32)   # (N, 3)
    if image is None:
        return points, None
    image = np.asarray(image)
    if image.shape[:2] != disp.shape or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) with (H, W) = {disp.shape}, got {image.shape}")
    if image.dtype != np.uint8:                        # uint16 or float in [0, 1]: 8-bit colours
        image = np.round(as_image(image, "image") * 255).astype(np.uint8)
    return points, np.ascontiguousarray(image[y, x])
