"""Where the project's own files lie: ``data/`` of a clone, or the copy an installed wheel carries.

A clone reads ``data/`` beside the package.  A wheel carries a part of it inside the package, as
``stereo_edu/assets/`` (``setup.py`` copies it there when it builds one): the checkpoints of the
default methods and the bundled sample pairs, :data:`WHEEL_FILES`.  The other checkpoints (the
book's comparisons, the Figure 1 runs) live in the repository only.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["DATA", "INSTALLED", "WHEEL_FILES", "missing_file"]

_PACKAGE = Path(__file__).resolve().parent
#: The copy of the shipped files inside an installed package; absent in a clone.
INSTALLED = _PACKAGE / "assets"
#: Where the project's files are read from: :data:`INSTALLED` where it exists, else ``data/`` of the clone.
DATA = INSTALLED if INSTALLED.is_dir() else _PACKAGE.parent / "data"
#: The files (glob patterns below ``data/``) that a wheel carries; ``setup.py`` holds the same list.
WHEEL_FILES = ("checkpoints/two_stream_long_wise.pt", "checkpoints/census_windows.pt",
               "checkpoints/ad_census_windows.pt", "checkpoints/sgm_windows.pt",
               "checkpoints/sgm_penalties.pt", "checkpoints/band.pt", "samples/**/*")


def missing_file(path: Path) -> str:
    """What to say of a file of ``data/`` that is not there: which file, and how to get it."""
    path = Path(path)
    if not path.is_relative_to(DATA):
        return f"{path} is not there"
    rel = path.relative_to(DATA).as_posix()
    if DATA == INSTALLED:
        return (f"data/{rel} is not in the installed package, which carries only the files of the default "
                "methods; the project's repository has it under data/: run from a clone of it")
    return f"data/{rel} is missing from this clone ({path}): git checkout -- data/{rel} restores it"
