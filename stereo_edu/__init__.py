"""stereo_edu: stereo matching from classical cost aggregation to learned two-stream aggregation.

>>> import stereo_edu as se
>>> s = se.load_sample("motorcycle")
>>> disp = se.match(s.left, s.right, s.max_disp, method="wta", cost="ad")
>>> round(se.evaluate(disp, s.disp_gt)["bad2"], 1)
63.6
"""

from . import learned, peers, viz  # noqa: F401  (learned and peers register their methods)
from .compare import compare
from .data.samples import StereoSample, load_sample
from .data.samples import sample_names as samples
from .metrics import evaluate
from .pipeline import aggregate, cost_volume, match
from .registry import costs, methods

__version__ = "0.1.0"

__all__ = [
    "StereoSample", "load_sample", "samples", "cost_volume", "aggregate", "match", "evaluate", "compare",
    "methods", "costs", "viz", "__version__",
]
