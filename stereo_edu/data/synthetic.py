"""Procedural stereo pairs with exact disparity and occlusion masks, in the spirit of FlyingThings.

A scene is a slanted background plane and a few foreground objects (convex polygons, ellipses,
thin bars), each on its own slanted plane ``d(x, y) = a x + b y + c`` (``x, y`` in left-image
pixels) and each with its own texture: a crop of one of the natural images scikit-image ships,
a procedural texture (noise, stripes, checkers) or a constant colour.  Shape and texture are
functions of the left-image coordinates of the surface point, so they travel with the surface.

Both views are rendered directly, with a z-buffer on disparity (nearer = larger ``d`` wins):

* left pixel ``(y, x)`` of a surface shows its texture at ``(y, x)``, at disparity ``d(x, y)``;
* right pixel ``(y, x_r)`` shows the surface point whose left column solves ``x_r = x - d(x, y)``,
  i.e. ``x = (x_r + b y + c) / (1 - a)``, its texture sampled there (linear along the row).

So occlusions are exact, and a left pixel is visible in the right view (``nonocc``) when the
surface the right view's z-buffer holds at its continuous match ``x - d`` is its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy import ndimage

from .samples import StereoSample

__all__ = ["make_pair"]

# Natural images that scikit-image ships inside its wheel (no download needed).
_NATURAL = ("astronaut", "coffee", "chelsea", "rocket", "coins", "camera", "brick", "grass", "gravel",
            "moon", "page", "text", "hubble_deep_field", "immunohistochemistry")


@cache
def _natural(name: str) -> np.ndarray:
    """A shipped scikit-image picture as float32 RGB in [0, 1] (grey repeated over channels)."""
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3].astype(np.float32) / 255.0
    img.setflags(write=False)
    return img


# --------------------------------------------------------------------------------------- textures

def _colour(rng) -> np.ndarray:
    return rng.uniform(0.05, 0.95, 3).astype(np.float32)


def _texture(rng, kind: str, H: int, Wt: int) -> np.ndarray:
    """(H, Wt, 3) float32 texture in [0, 1], indexed by left-image ``[y, x]``."""
    if kind == "constant":
        return np.broadcast_to(_colour(rng), (H, Wt, 3)).astype(np.float32)
    yy, xx = np.mgrid[0:H, 0:Wt].astype(np.float32)
    phi = rng.uniform(0, np.pi)
    u = xx * np.cos(phi) + yy * np.sin(phi)
    v = -xx * np.sin(phi) + yy * np.cos(phi)
    if kind == "natural":
        img = _natural(str(rng.choice(_NATURAL)))
        ih, iw = img.shape[:2]
        scale = max(rng.uniform(0.6, 1.6), H / ih, Wt / iw)          # output px per image px
        ch, cw = min(ih, int(np.ceil(H / scale)) + 1), min(iw, int(np.ceil(Wt / scale)) + 1)
        y0, x0 = rng.integers(0, ih - ch + 1), rng.integers(0, iw - cw + 1)
        crop = img[y0:y0 + ch, x0:x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        if scale < 1:                                                 # anti-alias a shrink
            crop = ndimage.gaussian_filter(crop, (0.5 / scale, 0.5 / scale, 0))
        zy, zx = (H - 1) / max(ch - 1, 1), (Wt - 1) / max(cw - 1, 1)
        tex = np.stack([ndimage.map_coordinates(crop[..., ch], [yy / zy, xx / zx], order=1, mode="nearest")
                        for ch in range(3)], axis=2)
        if rng.random() < 0.3:                                        # tint
            tex = tex * rng.uniform(0.6, 1.2, 3)
    elif kind == "noise":
        sigma = rng.uniform(0.7, 4.0)
        n = ndimage.gaussian_filter(rng.standard_normal((H, Wt, 3)).astype(np.float32), (sigma, sigma, 0))
        n = n / (n.std(axis=(0, 1)) + 1e-8)
        mix = rng.uniform(0.0, 1.0)                                   # 0 = grey-ish, 1 = colourful
        n = mix * n + (1 - mix) * n.mean(axis=2, keepdims=True)
        tex = _colour(rng) + rng.uniform(0.1, 0.25) * n
    elif kind == "stripes":
        period = rng.uniform(4.0, 24.0)
        w = 0.5 + 0.5 * np.sin(2 * np.pi * u / period + rng.uniform(0, 2 * np.pi))
        if rng.random() < 0.5:
            w = (w > 0.5).astype(np.float32)
        tex = w[..., None] * _colour(rng) + (1 - w[..., None]) * _colour(rng)
    elif kind == "checkers":
        cell = rng.uniform(4.0, 20.0)
        w = ((np.floor(u / cell) + np.floor(v / cell)) % 2).astype(np.float32)
        tex = w[..., None] * _colour(rng) + (1 - w[..., None]) * _colour(rng)
    else:
        raise ValueError(f"unknown texture kind {kind!r}")
    # A little optical blur: no texture is sharper than the camera (and than linear resampling).
    tex = ndimage.gaussian_filter(np.asarray(tex, np.float32), (0.7, 0.7, 0))
    return np.clip(tex, 0.0, 1.0).astype(np.float32)


# ---------------------------------------------------------------------------------------- shapes

@dataclass
class _Surface:
    kind: str                       # "background", "ellipse", "polygon", "bar"
    plane: tuple[float, float, float]
    texture: np.ndarray             # (H, Wt, 3) float32
    params: dict

    def disp(self, x, y):
        a, b, c = self.plane
        return a * x + b * y + c

    def mask(self, x, y) -> np.ndarray:
        """Whether left-image point(s) ``(x, y)`` (floats) lie on this surface."""
        p = self.params
        if self.kind == "background":
            return np.ones(np.broadcast(x, y).shape, bool)
        dx, dy = x - p["cx"], y - p["cy"]
        cos, sin = np.cos(p["theta"]), np.sin(p["theta"])
        u, v = dx * cos + dy * sin, -dx * sin + dy * cos
        if self.kind == "ellipse":
            return (u / p["rx"]) ** 2 + (v / p["ry"]) ** 2 <= 1.0
        if self.kind == "bar":
            return (np.abs(u) <= p["length"] / 2) & (np.abs(v) <= p["width"] / 2)
        if self.kind == "polygon":                 # counter-clockwise vertices in (u, v)
            pu, pv = p["u"], p["v"]
            inside = np.ones(np.broadcast(x, y).shape, bool)
            for i in range(len(pu)):
                j = (i + 1) % len(pu)
                inside &= (pu[j] - pu[i]) * (v - pv[i]) - (pv[j] - pv[i]) * (u - pu[i]) >= 0
            return inside
        raise ValueError(self.kind)


def _shape(rng, H: int, W: int) -> tuple[str, dict, float, float]:
    """A random object shape; returns kind, params and its bounding half-extents (hx, hy)."""
    kind = str(rng.choice(["polygon", "ellipse", "bar"], p=[0.4, 0.35, 0.25]))
    p = {"cx": rng.uniform(0, W), "cy": rng.uniform(0, H), "theta": rng.uniform(0, np.pi)}
    cos, sin = abs(np.cos(p["theta"])), abs(np.sin(p["theta"]))
    m = min(H, W)
    if kind == "bar":
        p["length"], p["width"] = rng.uniform(0.3, 0.9) * max(H, W), rng.uniform(2.0, 6.0)
        hu, hv = p["length"] / 2, p["width"] / 2
        return kind, p, hu * cos + hv * sin, hu * sin + hv * cos
    rx, ry = rng.uniform(0.08, 0.3) * m, rng.uniform(0.08, 0.3) * m
    if kind == "ellipse":
        p["rx"], p["ry"] = rx, ry
        return kind, p, np.hypot(rx * cos, ry * sin), np.hypot(rx * sin, ry * cos)
    t = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 9))))  # points on an ellipse, in order:
    p["u"], p["v"] = rx * np.cos(t), ry * np.sin(t)                   # a convex, CCW polygon
    x = p["u"] * np.cos(p["theta"]) - p["v"] * np.sin(p["theta"])
    y = p["u"] * np.sin(p["theta"]) + p["v"] * np.cos(p["theta"])
    hx, hy = np.abs(x).max(), np.abs(y).max()
    return kind, p, hx, hy


def _plane(rng, cx, cy, hx, hy, lo, hi, max_slope):
    """A plane ``(a, b, c)`` whose disparity stays within [lo, hi] over the box cx ± hx, cy ± hy."""
    d0 = rng.uniform(lo, hi)
    margin = min(d0 - lo, hi - d0)
    share = rng.uniform(0, 1)
    a = min(max_slope, share * margin / max(hx, 1e-6)) * rng.choice([-1.0, 1.0]) * rng.uniform(0, 1)
    b = min(max_slope, (1 - share) * margin / max(hy, 1e-6)) * rng.choice([-1.0, 1.0]) * rng.uniform(0, 1)
    return float(a), float(b), float(d0 - a * cx - b * cy)


# -------------------------------------------------------------------------------------- rendering

def _sample_row(tex, x, y):
    """``tex[y, x]`` with linear interpolation along the row (``x`` float, ``y`` int), (N, 3)."""
    Wt = tex.shape[1]
    x = np.clip(x, 0, Wt - 1)
    x0 = np.minimum(np.floor(x).astype(np.intp), Wt - 2)
    f = (x - x0)[:, None].astype(np.float32)
    return tex[y, x0] * (1 - f) + tex[y, x0 + 1] * f


def _photometric(img, rng):
    """Brightness, contrast, per-channel gain, gamma and Gaussian noise, all drawn from ``rng``."""
    gain = rng.uniform(0.95, 1.05, 3) * rng.uniform(0.85, 1.15)
    out = (img - 0.5) * rng.uniform(0.8, 1.2) + 0.5
    out = np.clip(out * gain + rng.uniform(-0.06, 0.06), 0, 1)
    out = out ** np.exp(rng.uniform(np.log(0.8), np.log(1.25)))
    out = out + rng.normal(0, rng.uniform(0.0, 0.02), out.shape)
    return np.clip(out, 0, 1)


def _to_uint8(img) -> np.ndarray:
    return np.round(np.clip(img, 0, 1) * 255).astype(np.uint8)


def make_pair(seed: int, *, size=(128, 256), max_disp: int = 64, n_objects=(3, 8),
              photometric: bool = True, background: float = 0.4) -> StereoSample:
    """A random synthetic stereo pair with dense, exact left-view disparity and occlusions.

    Parameters
    ----------
    seed : int
        Seeds ``np.random.default_rng``; the same seed gives identical arrays.  The scene and the
        photometric changes use separate streams, so ``photometric`` never changes the geometry.
    size : (H, W)
    max_disp : int
        Disparities lie in ``[0, max_disp - 1]``: the background plane in
        ``[1, background * max_disp]``, every object nearer than the background behind it
        (its plane starts above the background's largest disparity over the object's box),
        up to ``max_disp - 1``.
    n_objects : (int, int)
        Inclusive range of the number of foreground objects.
    photometric : bool
        Apply independent brightness, contrast, gain, gamma and noise to each view.
    background : float
        Upper end of the background's disparity range as a fraction of ``max_disp``, in
        (0, 0.95]: 0.4 leaves most pixels below 0.4 ``max_disp``; 0.9 spreads them over the
        whole range, as in real scenes with a near floor or wall (Motorcycle: median 39 of 64).

    Returns
    -------
    StereoSample
        ``left``, ``right`` (H, W, 3) uint8; ``disp_gt`` (H, W) float32, dense;
        ``valid`` all True; ``nonocc`` True where the left pixel is seen in the right
        view (its match ``x - d`` lies in the image, at or right of column -0.5, and no
        nearer surface covers it there); ``calib`` None; name ``"synthetic-<seed>"``.

    Examples
    --------
    >>> s = make_pair(0)
    >>> s.left.shape, s.left.dtype, s.disp_gt.dtype, s.max_disp
    ((128, 256, 3), dtype('uint8'), dtype('float32'), 64)
    >>> bool(0 <= s.disp_gt.min() and s.disp_gt.max() <= 63 and s.valid.all())
    True
    """
    H, W = (int(s) for s in size)
    if H < 8 or W < 8:
        raise ValueError(f"size must be at least 8x8, got {size}")
    if max_disp < 8:
        raise ValueError(f"max_disp must be at least 8, got {max_disp}")
    if not 0 < background <= 0.95:
        raise ValueError(f"background must be in (0, 0.95], got {background!r}")
    lo_n, hi_n = n_objects
    if not 0 <= lo_n <= hi_n:
        raise ValueError(f"n_objects must be (low, high) with 0 <= low <= high, got {n_objects}")
    scene_ss, photo_ss = np.random.SeedSequence(seed).spawn(2)
    rng, prng = np.random.default_rng(scene_ss), np.random.default_rng(photo_ss)
    surfaces = _scene(rng, H, W, max_disp, background, n_objects)
    left, zl, idl = _left_view(surfaces, H, W)
    right = _right_view(surfaces, H, W, W + max_disp + 1)
    nonocc = _visible(surfaces, zl, idl)
    if photometric:
        left, right = _photometric(left, prng), _photometric(right, prng)
    return StereoSample(f"synthetic-{seed}", _to_uint8(left), _to_uint8(right), zl.astype(np.float32),
                        np.ones((H, W), bool), nonocc, int(max_disp), None)


def _scene(rng, H: int, W: int, max_disp: int, background: float, n_objects) -> list[_Surface]:
    """The background plane and the objects in front of it, each with its texture, drawn from ``rng``."""
    Wt = W + max_disp + 1                   # texture columns: the right view sees up to x + d
    bg_hi, fg_hi = max(background * max_disp, 2.0), max_disp - 1.0
    bg_kind = str(rng.choice(["natural", "noise", "stripes", "checkers"], p=[0.6, 0.2, 0.1, 0.1]))
    surfaces = [_Surface("background",
                         _plane(rng, (Wt - 1) / 2, (H - 1) / 2, (Wt - 1) / 2, (H - 1) / 2, 1.0, bg_hi, 0.2),
                         _texture(rng, bg_kind, H, Wt), {})]
    lo_n, hi_n = n_objects
    for _ in range(int(rng.integers(lo_n, hi_n + 1))):
        kind, params, hx, hy = _shape(rng, H, W)
        # the box the footprint can occupy, clipped to the texture domain
        x0, x1 = max(params["cx"] - hx, 0.0), min(params["cx"] + hx, Wt - 1.0)
        y0, y1 = max(params["cy"] - hy, 0.0), min(params["cy"] + hy, H - 1.0)
        a, b, c = surfaces[0].plane                                   # nearer than the background there
        fg_lo = min(max(a * x + b * y + c for x in (x0, x1) for y in (y0, y1)) + 1.0, fg_hi - 1.0)
        plane = _plane(rng, (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2, fg_lo, fg_hi, 0.3)
        tex_kind = str(rng.choice(["natural", "noise", "stripes", "checkers", "constant"],
                                  p=[0.4, 0.15, 0.1, 0.1, 0.25]))
        surfaces.append(_Surface(kind, plane, _texture(rng, tex_kind, H, Wt), params))
    return surfaces


def _left_view(surfaces, H: int, W: int):
    """The left image (float32), its disparity and which surface each pixel shows: a z-buffer on
    disparity, the nearest surface wins."""
    Y, X = np.mgrid[0:H, 0:W]
    Xf, Yf = X.astype(np.float64), Y.astype(np.float64)
    zl = np.full((H, W), -np.inf)
    idl = np.full((H, W), -1, np.intp)
    for k, s in enumerate(surfaces):
        d = s.disp(Xf, Yf)
        hit = s.mask(Xf, Yf) & (d > zl)
        zl[hit], idl[hit] = d[hit], k
    left = np.empty((H, W, 3), np.float32)
    for k, s in enumerate(surfaces):
        m = idl == k
        left[m] = s.texture[Y[m], X[m]]
    return left, zl, idl


def _right_view(surfaces, H: int, W: int, Wt: int) -> np.ndarray:
    """The right image: right pixel (y, x_r) shows the nearest point with x - d(x, y) = x_r."""
    Y, X = np.mgrid[0:H, 0:W]
    Xf, Yf = X.astype(np.float64), Y.astype(np.float64)
    zr = np.full((H, W), -np.inf)
    idr = np.full((H, W), -1, np.intp)
    xsrc = np.zeros((H, W))
    for k, s in enumerate(surfaces):
        a, b, c = s.plane
        xs = (Xf + b * Yf + c) / (1 - a)
        d = xs - Xf
        hit = s.mask(xs, Yf) & (d > zr) & (xs <= Wt - 1)
        zr[hit], idr[hit], xsrc[hit] = d[hit], k, xs[hit]
    right = np.empty((H, W, 3), np.float32)
    for k, s in enumerate(surfaces):
        m = idr == k
        right[m] = _sample_row(s.texture, xsrc[m], Y[m])
    return right


def _visible(surfaces, zl: np.ndarray, idl: np.ndarray) -> np.ndarray:
    """Where the left pixel is seen in the right view: its continuous match ``x - d`` is at or right of
    column -0.5 and no nearer surface covers it there."""
    H, W = zl.shape
    Y, X = np.mgrid[0:H, 0:W]
    Xf, Yf = X.astype(np.float64), Y.astype(np.float64)
    xr = Xf - zl
    nonocc = xr >= -0.5
    for k, s in enumerate(surfaces):
        a, b, c = s.plane
        xs = (xr + b * Yf + c) / (1 - a)
        covers = s.mask(xs, Yf) & (xs - xr > zl + 1e-9) & (idl != k)
        nonocc &= ~covers
    return nonocc
