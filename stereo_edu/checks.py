"""Input validation shared by every public entry point.

Each helper raises a ``ValueError`` that names the argument, says what was
expected and shows what came, so that a user can fix the call without reading
the library.  NumPy only: :mod:`stereo_edu.ref` depends on it.
"""

from __future__ import annotations

import contextlib
import contextvars
import numbers
import os
from pathlib import Path

import numpy as np

__all__ = ["existing_file", "describe", "as_image", "check_pair", "check_max_disp",
           "check_volume", "check_disp", "check_mask", "check_radius", "check_cost_images",
           "check_number", "check_int", "check_positive_int", "check_bool", "check_choice",
           "work_dtype", "made_here", "finite", "check_path", "check_writable_folder"]


def describe(x) -> str:
    """``x`` in a few words for an error message: an array by its shape and dtype, else its repr."""
    if isinstance(x, np.ndarray):
        return f"an array of shape {x.shape} and dtype {x.dtype}"
    return f"{type(x).__name__} {x!r}"[:120]


def as_image(image, name: str = "image") -> np.ndarray:
    """Return ``image`` as float32 ``(H, W, C)`` in [0, 1], C in {1, 3}.

    uint8 is divided by 255, uint16 by 65535; float images must already lie
    in [0, 1] and be finite.  A ``(H, W)`` grey image gains a channel axis.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a NumPy array (H, W) or (H, W, 3), got {describe(image)}")
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3):
        raise ValueError(
            f"{name} must have shape (H, W) or (H, W, 3) (grey or RGB), got shape {image.shape}"
        )
    if min(image.shape[:2]) < 1:
        raise ValueError(f"{name} is empty: shape {image.shape}")
    if image.dtype == np.uint8:
        return image.astype(np.float32) / np.float32(255)
    if image.dtype == np.uint16:
        return image.astype(np.float32) / np.float32(65535)
    if not np.issubdtype(image.dtype, np.floating):
        raise ValueError(f"{name} must be uint8, uint16 or float in [0, 1], got dtype {image.dtype}")
    if not np.isfinite(image).all():
        raise ValueError(f"{name} holds NaN or infinite values; images must be finite")
    lo, hi = float(image.min()), float(image.max())
    if lo < 0 or hi > 1:
        raise ValueError(
            f"{name} is a float image with values in [{lo:g}, {hi:g}]; expected [0, 1] "
            "(divide 8-bit data by 255, or pass it as uint8)"
        )
    return image.astype(np.float32, copy=False)


def check_pair(left, right) -> tuple[np.ndarray, np.ndarray]:
    """Validate a stereo pair; return both as float32 ``(H, W, C)`` in [0, 1]."""
    left, right = as_image(left, "left"), as_image(right, "right")
    if left.shape != right.shape:
        raise ValueError(
            f"left and right must have the same shape, got left {left.shape} and right {right.shape}"
        )
    return left, right


def check_max_disp(name: str, value, width: int) -> int:
    """A number of disparities: an int with ``1 <= value <= width``.

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : int
        The number of disparities to check; a bool is refused.
    width : int
        The image width in px: the largest allowed ``value``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be a positive integer, got {describe(value)}")
    if not 1 <= value <= width:
        raise ValueError(
            f"{name} must be in 1..{width} (the image width), got {value}; "
            f"disparities 0 .. {name} - 1 are searched"
        )
    return int(value)


#: True inside :func:`made_here`: the volumes are the library's own, made from checked inputs.
_MADE_HERE = contextvars.ContextVar("stereo_edu_volumes_made_here", default=False)


@contextlib.contextmanager
def made_here():
    """Inside this block :func:`check_volume` checks shape and dtype but does not scan the volume for
    NaN: for a pipeline that makes its volumes itself from checked images (``se.match``), so that a
    cost volume is not read once more by each stage it passes through."""
    token = _MADE_HERE.set(True)
    try:
        yield
    finally:
        _MADE_HERE.reset(token)


def finite(x: np.ndarray) -> bool:
    """No NaN or infinity in ``x``: one pass over it."""
    return bool(np.isfinite(x).all())


def check_volume(name: str, value) -> np.ndarray:
    """A cost volume is a finite float ``(D, H, W)`` array (finite taken on trust in :func:`made_here`)."""
    if not isinstance(value, np.ndarray) or value.ndim != 3:
        raise ValueError(f"{name} must be a (D, H, W) array, got {describe(value)}")
    if not np.issubdtype(value.dtype, np.floating):
        raise ValueError(f"{name} must be a float array, got dtype {value.dtype}")
    if not _MADE_HERE.get() and not finite(value):
        raise ValueError(f"{name} holds NaN or infinite values")
    return value


def check_disp(disp, name: str = "disp", shape: tuple[int, int] | None = None) -> np.ndarray:
    """A disparity map is a real ``(H, W)`` array (NaN = no estimate), of ``shape`` if given.

    Parameters
    ----------
    disp : (H, W) ndarray
        The disparity map to check: float or integer dtype.
    name : str, default "disp"
        The argument's name, as the error message shows it.
    shape : (int, int), optional
        The ``(H, W)`` that ``disp`` must have; ``None`` (default) accepts any.
    """
    if not isinstance(disp, np.ndarray) or disp.ndim != 2:
        raise ValueError(f"{name} must be a (H, W) array, got {describe(disp)}")
    if not (np.issubdtype(disp.dtype, np.floating) or np.issubdtype(disp.dtype, np.integer)):
        raise ValueError(f"{name} must be a real-valued array, got dtype {disp.dtype}")
    if shape is not None and disp.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {disp.shape}")
    return disp


def check_mask(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    """A mask is a boolean array of ``shape``.

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : (H, W) bool ndarray
        The mask to check; dtype must be ``bool``.
    shape : (int, int)
        The shape that ``value`` must have.
    """
    if not isinstance(value, np.ndarray) or value.dtype != bool:
        raise ValueError(f"{name} must be a boolean array of shape {tuple(shape)}, got {describe(value)}")
    if value.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {value.shape}")
    return value


def check_radius(name: str, value, size: tuple[int, int]) -> int:
    """A window radius ``1 <= value < min(H, W)``: every window holds an in-image neighbour.

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : int
        The radius in px to check; a bool is refused.
    size : (int, int)
        The image size ``(H, W)``.
    """
    H, W = size
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 1 <= value < min(H, W):
        raise ValueError(
            f"{name} must be a positive integer smaller than the image (H, W) = ({H}, {W}), got {value!r}"
        )
    return int(value)


def check_census_radius(name: str, value, size: tuple[int, int]):
    """A census window's radius: an int as :func:`check_radius` takes it, or ``(ry, rx)`` for a
    ``(2 ry + 1) x (2 rx + 1)`` window (rows x columns), each ``1 <= r`` and below the image's side.

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : int or (int, int)
        The radius in px, or the radii along y and x.
    size : (int, int)
        The image size ``(H, W)``.

    Returns
    -------
    int or (int, int)
        ``value``, as Python ints.
    """
    if isinstance(value, tuple | list) and len(value) == 2:
        H, W = size
        ry, rx = value
        if all(not isinstance(v, bool) and isinstance(v, numbers.Integral) for v in value) and \
                1 <= ry < H and 1 <= rx < W:
            return int(ry), int(rx)
        raise ValueError(f"{name} must be a positive integer or (ry, rx) below the image "
                         f"(H, W) = ({H}, {W}), got {value!r}")
    return check_radius(name, value, size)


def check_cost_images(cost, left, right=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """An aggregation's inputs: a cost volume and the image(s) of its size, as float32 (H, W, C).

    Parameters
    ----------
    cost : (D, H, W) float ndarray
        The cost volume, checked by :func:`check_volume`.
    left : (H, W) or (H, W, 3) ndarray
        The reference image, checked by :func:`as_image`; its ``(H, W)`` must be the cost's.
    right : (H, W) or (H, W, 3) ndarray, optional
        The other image, checked with ``left`` by :func:`check_pair`; ``None`` (default) is
        returned as ``None``.
    """
    cost = check_volume("cost", cost)
    left = as_image(left, "left")
    if left.shape[:2] != cost.shape[1:]:
        raise ValueError(f"left has size {left.shape[:2]} but cost has (H, W) = {cost.shape[1:]}")
    if right is not None:
        left, right = check_pair(left, right)
    return cost, left, right


def check_number(name: str, value, lo: float, hi: float = np.inf, lo_open: bool = True,
                 hint: str = "") -> float:
    """A finite real ``value`` with ``lo < value <= hi`` (``lo <= value`` when not ``lo_open``).

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : float
        The number to check; a bool is refused.
    lo : float
        The lower bound.
    hi : float, default inf
        The upper bound, included.
    lo_open : bool, default True
        Exclude ``lo`` (``value > lo``); False includes it (``value >= lo``).
    hint : str, default ""
        Text appended to the expected bound in the error message.
    """
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and np.isfinite(value)
    ok = ok and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bound = f"{'>' if lo_open else '>='} {lo:g}" + (f" and <= {hi:g}" if np.isfinite(hi) else "")
        raise ValueError(f"{name} must be a number {bound}{hint}, got {value!r}")
    return float(value)


def check_bool(name: str, value) -> bool:
    """``value`` must be True or False (a NumPy bool too): text such as ``"no"`` would count as True."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_int(name: str, value, lo: int, hi: int, what: str) -> int:
    """An integer ``lo <= value <= hi``; ``what`` says in words what is expected.

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : int
        The integer to check; a bool is refused.
    lo, hi : int
        The bounds, both included.
    what : str
        What is expected, in words, for the error message ("must be {what}").
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return int(value)


def check_positive_int(name: str, value, hint: str = "") -> int:
    """An integer ``>= 1`` (a width, a count, a size); ``hint`` follows "a positive integer".

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : int
        The integer to check; a bool is refused.
    hint : str, default ""
        Text appended to "a positive integer" in the error message.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer{hint}, got {value!r}")
    return int(value)


def check_choice(name: str, value, known: tuple[str, ...]) -> str:
    """``value`` must be one of the names ``known`` (an ``impl=``, a mode, a method).

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : str
        The name to check.
    known : tuple of str
        The accepted names.
    """
    if not isinstance(value, str) or value not in known:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, known))}, got {value!r}")
    return value


def work_dtype(x: np.ndarray) -> np.dtype:
    """The dtype a stage computes in: float64 stays float64, everything else is float32."""
    return np.dtype(np.float64) if x.dtype == np.float64 else np.dtype(np.float32)


def check_path(name: str, value, what: str) -> Path:
    """``value`` (a str or Path) as a Path, refused when empty: ``Path("")`` is the current folder, which
    a command would otherwise read or write in without a word.  ``what`` says what is expected.

    Parameters
    ----------
    name : str
        The argument's name, as the error message shows it.
    value : str or os.PathLike
        The path to check; empty or blank text is refused.
    what : str
        What is expected, in words, for the error message (e.g. "a folder name").

    >>> check_path("-o", "", "a folder name")
    Traceback (most recent call last):
    ...
    ValueError: -o '' is empty; expected a folder name
    """
    if not isinstance(value, str | os.PathLike):
        raise ValueError(f"{name} must be {what} (str or Path), got {type(value).__name__} {value!r}")
    if not str(value).strip():
        raise ValueError(f"{name} {value!r} is empty; expected {what}")
    return Path(value)


def check_writable_folder(name: str, value, folder) -> Path:
    """``value``, the output ``name`` names, as a Path, refused when ``folder`` (where it is to be
    written, or made) takes no new file (read-only, another user's): found before the work, and said
    of ``name`` and ``value``, never of a hidden temporary file.

    Parameters
    ----------
    name : str
        The option's or argument's name, as the error message shows it.
    value : str or os.PathLike
        The output path, returned as a Path; not itself written.
    folder : str or os.PathLike
        The folder to probe, by creating and removing a temporary file in it.
    """
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".stereo-edu.", suffix=".probe"):
            pass
    except OSError as e:
        raise type(e)(f"{name} {value}: cannot write in folder {folder} ({e.strerror})") from None
    return Path(value)


def existing_file(name: str, value) -> Path:
    """``value`` as a Path to a regular file that exists, or an error that says what it is instead."""
    if not isinstance(value, str | os.PathLike) or not str(value):
        raise ValueError(f"{name} must be a file name (str or Path), got {type(value).__name__} {value!r}")
    path = Path(value)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file")
    if path.exists() and not path.is_file():
        raise ValueError(f"{path} is not a regular file (a device or a pipe); expected an image or data file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return path
