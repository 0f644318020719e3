from pathlib import Path

import numpy as np
import pytest

from stereo_edu.data.samples import BUNDLED


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def bundled_samples() -> Path:
    """The real pairs of data/samples/ (MiddEval3 Motorcycle Q, KITTI 2015 and 2012, Tsukuba),
    in the datasets' own folder layouts; every clone has them."""
    assert BUNDLED.is_dir(), f"{BUNDLED}: the bundled samples are missing from this checkout"
    return BUNDLED
