"""The inference timings the results page shows are the rows bench/inference.py --shipped wrote."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_inference_file_is_a_bench_run_of_the_shipped_network():
    data = json.loads((ROOT / "data" / "inference.json").read_text())
    assert data["threads"] == 2 and data["repeat"] >= 3
    assert data["command"].startswith("python bench/inference.py --shipped")
    for row in data["rows"]:
        rounds = {m: np.array(v) for m, v in row["rounds"].items()}
        assert all(len(v) == data["repeat"] for v in rounds.values())
        for m, v in rounds.items():                                  # the medians of the rounds
            assert row["seconds"][m] == pytest.approx(float(np.median(v)), abs=0.0051), (row["pair"], m)
        for peer in ("opencv-sgbm", "best-classical"):               # the median of the per-round ratios
            ratio = float(np.median(rounds["two-stream"] / rounds[peer]))
            assert row["ratio"][peer] == pytest.approx(ratio, abs=0.051), (row["pair"], peer)
