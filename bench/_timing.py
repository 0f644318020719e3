"""Timing helpers shared by the benchmark scripts."""

from __future__ import annotations

import time

import numpy as np


def median_seconds(fn, repeat: int) -> float:
    """Median wall time of ``repeat`` calls, after one warm-up call (caches, lazy imports)."""
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def once_seconds(fn) -> float:
    """Wall time of one call, for stages too slow to repeat."""
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def paired_ratio(fn, peer, repeat: int) -> tuple[float, float, float]:
    """``(median ratio, median seconds of fn, of peer)`` over ``repeat`` back-to-back pairs.

    Each pair times ``fn`` then ``peer`` (after one warm-up call of each), so a slow minute
    of a shared machine slows both sides of a pair; the median of the per-pair ratios is
    steadier than the ratio of two medians taken minutes apart.
    """
    fn()
    peer()
    ours, theirs = [], []
    for _ in range(repeat):
        for f, times in ((fn, ours), (peer, theirs)):
            t = time.perf_counter()
            f()
            times.append(time.perf_counter() - t)
    ratios = np.array(ours) / np.array(theirs)
    return float(np.median(ratios)), float(np.median(ours)), float(np.median(theirs))
