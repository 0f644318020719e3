"""Classical cost aggregation: a cost volume ``(D, H, W)`` in, one of the same shape out.

Each method averages every disparity slice over a support region around the pixel, so a
constant cost stays constant; each lives in its own module of :mod:`stereo_edu.ref`, and
:data:`METHODS` is the one table of them, from which the registry (:mod:`stereo_edu.registry`),
the CLI and the chapters read the names.  Windows are cut at the image border and averaged
over their in-image part.  Methods take ``(cost, left, right=None, *, options...)`` with the
images float32 ``(H, W, C)`` in [0, 1]; the result is float64 if ``cost`` is, float32
otherwise, but for :func:`bilateral`, :func:`cross`, :func:`cross_sgm` and :func:`cross_scanline`, which
compute in float32 and return float32 whatever the cost's dtype.  A new method: its own module here, its
row in :data:`METHODS` and its test (``CONTRIBUTING.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from .bilateral import bilateral
from .box import BOX_IMPLS, box, box_sum, window_count
from .cross import cross
from .cross_sgm import cross_sgm
from .guided import GUIDED_IMPLS, guided
from .scanline import cross_scanline, scanline
from .sgm import sgm

__all__ = ["METHODS", "Aggregation", "BOX_IMPLS", "GUIDED_IMPLS", "window_count", "box_sum", "box", "guided",
           "bilateral", "cross", "cross_sgm", "scanline", "cross_scanline", "sgm"]


class Aggregation(NamedTuple):
    """One row of :data:`METHODS`: what the registry (:class:`stereo_edu.registry.Method`) needs
    of a classical aggregation beside its function."""

    fn: Callable
    #: The peak memory of ``se.match`` with it, as ``(volumes, planes)`` of float32 ``D x H x W``
    #: volumes and ``H x W`` planes, measured by ``bench/memory.py`` on crops of Motorcycle
    #: (``stereo_edu.memory`` says how) and held within 30 % by ``tests/test_memory.py``.
    peak: tuple[float, float]
    #: The options of ``se.match`` that measurement runs it with (the cost, ...).
    probe: dict
    #: The chapters (notebook stems) that print a checked row of it.
    chapters: tuple[str, ...]


_BOOK = ("02_cost_aggregation", "07_evaluation")

#: Every classical aggregation, by the name the registry, the CLI and the chapters use, in the
#: order the book introduces them: one row each, all that the rest of the project reads of it.
METHODS = {
    "box": Aggregation(box, (2.0, 8), {"cost": "census"}, _BOOK),
    "bilateral": Aggregation(bilateral, (2.35, 101), {}, _BOOK),
    "cross": Aggregation(cross, (2.0, 25), {}, _BOOK),
    "guided": Aggregation(guided, (2.0, 64), {}, _BOOK),
    "sgm": Aggregation(sgm, (3.0, 17), {"lr_check": True}, _BOOK),
    "cross-sgm": Aggregation(cross_sgm, (4.0, 17), {"cost": "ad-census"}, ("07_evaluation",)),
    "scanline": Aggregation(scanline, (2.0, 10), {"cost": "ad-census"}, ()),
    "cross-scanline": Aggregation(cross_scanline, (3.0, 10), {"cost": "ad-census"}, ()),
}
