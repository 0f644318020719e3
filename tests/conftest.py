from pathlib import Path

import numpy as np
import pytest
import torch

from stereo_edu.data.samples import BUNDLED

# The float32 tolerances of the tests are those of IEEE float32: no TensorFloat-32 on a GPU that has it.
torch.backends.cuda.matmul.allow_tf32 = False
torch.backends.cudnn.allow_tf32 = False


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def bundled_samples() -> Path:
    """The real pairs of data/samples/ (MiddEval3 Motorcycle Q, KITTI 2015 and 2012, Tsukuba),
    in the datasets' own folder layouts; every clone has them."""
    assert BUNDLED.is_dir(), f"{BUNDLED}: the bundled samples are missing from this checkout"
    return BUNDLED
