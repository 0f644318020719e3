"""Where the best pipeline's errors lie: what its left-right check kept wrong, what filling made wrong.

    python bench/error_budget.py [--pool ../shared/real-train] [--seed 0] [--json OUT]

On both parts of ``bench/tune_classical.py``'s split of the training pool (the same seed), for
``best-classical`` and ``sgm-learned`` (its penalties set per pixel by the network of
:data:`stereo_edu.learned.PENALTIES_CHECKPOINT`), each dataset by its benchmark's metric (ETH3D
bad-1, Middlebury bad-2, KITTI D1) over every pixel with ground truth, the script splits the
pipeline's error in two: the pixels the left-right check kept with a wrong disparity, and the
pixels filling gave a wrong one (the check's holes and the speckles), each by the size of the
error (one to two thresholds, two to four, more).  It scores two other maps of the same pass:

- ``wta``: winner-take-all with the subpixel fit and no check, no filling;
- ``oracle``: the check replaced by one that knows the truth, dropping every pixel whose
  disparity is wrong (and, where there is no truth, what the left-right check drops); the
  speckle removal and filling as before.  No method can reach it; it says how much a better
  keep-or-drop decision could gain, and how much is left to the filling.

The pipeline's maps are rebuilt from the fused pass (the winners of both views and the subpixel
map) and checked equal to ``se.match(..., method=...)`` on every pair, so the budget is the
pipeline's own.  ``--json`` writes every number (refused if the file exists).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cli import refuse_existing, write_json  # noqa: E402
from tune_classical import DATASETS, load_pool  # noqa: E402

import stereo_edu as se  # noqa: E402
from stereo_edu.checks import check_pair  # noqa: E402
from stereo_edu.learned import penalty_maps  # noqa: E402
from stereo_edu.pipeline import BEST_CLASSICAL, refine  # noqa: E402
from stereo_edu.ref.classical.fused import ad_census_sgm, ad_census_sgm_select  # noqa: E402
from stereo_edu.ref.disparity import lr_check  # noqa: E402

#: The pixel error each benchmark's metric counts as wrong: more than this many pixels (KITTI's D1
#: also more than 5 % of the truth).
THRESHOLD = {"bad1": 1.0, "bad2": 2.0, "d1": 3.0}
#: The error sizes of the budget, in thresholds: (1, 2], (2, 4], more.
BINS = ((1, 2), (2, 4), (4, np.inf))
METHODS = ("best-classical", "sgm-learned")


def wrong(disp: np.ndarray, gt: np.ndarray, valid: np.ndarray, metric: str) -> np.ndarray:
    """Where ``disp`` is wrong by ``metric`` (a pixel without estimate is wrong), over ``valid``."""
    err = np.abs(np.nan_to_num(disp, nan=np.inf) - gt)
    out = err > THRESHOLD[metric]
    if metric == "d1":
        out &= err > 0.05 * gt
    return out & valid


def maps(sample, max_disp: int, method: str) -> dict:
    """The pass's maps of one pair: the subpixel map without check, the left-right check's map, the
    pipeline's output."""
    p = dict(BEST_CLASSICAL["params"])
    cost = {**BEST_CLASSICAL["cost_params"], "outside": p["outside"], "adaptive_p2": p["adaptive_p2"]}
    p1, p2 = penalty_maps(sample.left) if method == "sgm-learned" else (p["p1"], p["p2"])
    disp = ad_census_sgm_select(sample.left, sample.right, max_disp, subpixel=p["subpixel"], p1=p1, p2=p2,
                                **cost)
    views = ad_census_sgm(sample.left, sample.right, max_disp, p1=p1, p2=p2, **cost)
    checked = np.where(np.isfinite(lr_check(*views, threshold=p["lr_threshold"])), disp, np.nan)
    left = check_pair(sample.left, sample.right)[0]
    out = refine(checked, left, speckles=p["speckles"], fill=True, median_radius=p["median_radius"])
    if not np.array_equal(out, se.match(sample.left, sample.right, max_disp, method=method), equal_nan=True):
        raise AssertionError(f"{sample.name}: the rebuilt {method} differs from se.match's")
    return {"wta": disp, "checked": checked, "out": out, "left": left}


def budget(sample, max_disp: int, method: str, metric: str) -> dict:
    """One pair's budget: percentages of the pixels with ground truth."""
    m = maps(sample, max_disp, method)
    gt, valid = sample.disp_gt, sample.valid
    n = valid.sum()
    err = np.abs(m["out"] - gt) / THRESHOLD[metric]
    bad = wrong(m["out"], gt, valid, metric)
    kept = np.isfinite(m["checked"])
    row = {"score": float(se.evaluate(m["out"], gt, valid=valid)[metric]),
           "wta": float(se.evaluate(m["wta"], gt, valid=valid)[metric]),
           "kept": float(100 * (kept & valid).sum() / n)}
    for where, mask in (("kept", kept), ("filled", ~kept)):
        for lo, hi in BINS:
            key = f"{where}_wrong_{lo}-{hi if np.isfinite(hi) else 'more'}"
            row[key] = float(100 * (bad & mask & (err > lo) & (err <= hi)).sum() / n)
    drop = wrong(m["wta"], gt, valid, metric) | (~valid & ~kept)
    oracle = refine(np.where(drop, np.nan, m["wta"]).astype(np.float32), m["left"],
                    speckles=BEST_CLASSICAL["params"]["speckles"], fill=True,
                    median_radius=BEST_CLASSICAL["params"]["median_radius"])
    row["oracle"] = float(se.evaluate(oracle, gt, valid=valid)[metric])
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pool", default="../shared/real-train", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, help="write the budget here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    pool = load_pool(args.pool, args.seed)
    report = {"command": f"python bench/error_budget.py --seed {args.seed}", "thresholds": THRESHOLD,
              "split": {d: {k: [n for n, _, _ in v] for k, v in parts.items()} for d, parts in pool.items()}}
    for part in ("tune", "held"):
        report[part] = {}
        for method in METHODS:
            report[part][method] = {}
            for dataset, parts in pool.items():
                metric = DATASETS[dataset][1]
                rows = [budget(s, max_disp, method, metric) for _, s, max_disp in parts[part]]
                mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
                report[part][method][dataset] = {"metric": metric, **mean, "per_pair": rows}
                kept = " ".join(f"{mean[k]:.2f}" for k in mean if k.startswith("kept_wrong"))
                filled = " ".join(f"{mean[k]:.2f}" for k in mean if k.startswith("filled_wrong"))
                print(f"{part:5s} {method:15s} {dataset:11s} {metric} {mean['score']:6.2f}  "
                      f"wta {mean['wta']:6.2f}  oracle {mean['oracle']:6.2f}  kept wrong {kept}  "
                      f"filled wrong {filled}", flush=True)
    if args.json:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
