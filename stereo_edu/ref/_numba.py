"""Whether the compiled fast paths of :mod:`stereo_edu.ref` can run: Numba imports here."""

from __future__ import annotations

import functools


@functools.cache
def available() -> bool:
    """True when ``import numba`` works (it is a dependency; a platform without wheels may lack it)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True
