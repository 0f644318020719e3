"""bench/error_budget.py, where the best pipeline's errors lie: its metric's mask, a budget on a
synthetic pair that adds up to the pipeline's score, and the shipped budget held to the pool search."""

import json

import numpy as np
import pytest

from stereo_edu.data.synthetic import make_pair
from tests.helpers import ROOT, bench_script

BUDGET = ROOT / "data" / "checkpoints" / "error_budget.json"
SEARCH = ROOT / "data" / "checkpoints" / "sgm_penalties.json"


@pytest.fixture(scope="module")
def script():
    return bench_script("error_budget")


def _bins(row: dict) -> float:
    return sum(v for k, v in row.items() if "_wrong_" in k)


def test_wrong_is_each_benchmarks_rule(script):
    gt = np.array([[10.0, 100.0, 10.0, 10.0]])
    valid = np.array([[True, True, True, False]])
    disp = np.array([[13.5, 104.0, np.nan, 0.0]])
    assert script.wrong(disp, gt, valid, "d1").tolist() == [[True, False, True, False]]   # 4 px < 5 % of 100
    assert script.wrong(disp, gt, valid, "bad2").tolist() == [[True, True, True, False]]
    assert script.wrong(disp + 0.0, gt, valid, "bad1").sum() == 3


def test_a_budget_adds_up_to_the_pipelines_score(script):
    pair = make_pair(3, size=(48, 96), max_disp=16)
    for method in script.METHODS:
        row = script.budget(pair, 16, method, "bad2")
        assert _bins(row) == pytest.approx(row["score"], abs=1e-9)
        assert 0 < row["kept"] <= 100 and row["oracle"] <= row["score"]


def test_the_shipped_budget_is_the_pool_searchs_pipelines_on_its_pairs():
    budget, search = json.loads(BUDGET.read_text()), json.loads(SEARCH.read_text())
    assert budget["command"] == "python bench/error_budget.py --seed 0"
    assert budget["split"] == search["split"]
    names = {"best-classical": "best-classical", "sgm-learned": "learned"}
    for part in ("tune", "held"):
        for method, row in budget[part].items():
            for dataset, entry in row.items():
                metric = entry["metric"]
                scores = [r["score"] for r in entry["per_pair"]]
                want = search[part][names[method]]["scores"][dataset]["per_pair"]
                assert scores == pytest.approx(want, abs=1e-9)
                assert entry["score"] == pytest.approx(np.mean(scores))
                assert metric == next(k for k in search[part]["sgbm-fill"]["scores"][dataset]
                                      if k not in ("seconds", "per_pair"))
                for r in entry["per_pair"]:
                    assert _bins(r) == pytest.approx(r["score"], abs=1e-6)
                    assert r["oracle"] < r["score"]


def test_the_model_card_holds_the_numbers_of_the_budget():
    import re

    budget = json.loads(BUDGET.read_text())["held"]
    card = (ROOT / "data" / "checkpoints" / "README.md").read_text()
    start = card.index("**Where the error lies**")
    paragraph = card[start:card.index("\n\n", start)]
    known = set()
    for row in budget.values():
        for entry in row.values():
            kept = sum(v for k, v in entry.items() if k.startswith("kept_wrong"))
            filled = sum(v for k, v in entry.items() if k.startswith("filled_wrong"))
            known |= {f"{v:.2f}" for v in (entry["score"], entry["oracle"], kept, filled)}
    numbers = re.findall(r"\b\d+\.\d\d\b", paragraph)
    assert len(numbers) >= 10 and set(numbers) <= known, set(numbers) - known
