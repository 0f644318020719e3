"""Choose the settings of the best classical pipeline on a training pool, and check them on a held-back part.

    python bench/tune_classical.py [--pool ../shared/real-train] [--trials 48] [--seed 0] [--json OUT]

The pool's ETH3D, Middlebury 2014 and KITTI pairs are split, per dataset and by scene (ETH3D's
``_1l`` and ``_1s`` views of one scene stay together), into a tuning part and a held-back third.
Each dataset is scored by its own benchmark's metric (ETH3D bad-1, Middlebury bad-2, KITTI D1,
over every pixel with ground truth), and every score is divided by that of OpenCV's SGBM + the
same fill on the same pairs in the same run, so that the datasets weigh alike: a ratio below 1
beats SGBM.

1. **the search**: seeded random settings of AD-Census + SGM (the fused pass) and of
   AD-Census + cross + SGM (Mei et al.'s chain, ``cross-sgm``) with their refinements (P1, P2
   and its adaptation, census window, the AD/census balance, the crosses' tau and arm, the
   cost outside the image, subpixel fit, left-right tolerance, speckle size, median window),
   and other aggregations (cross, guided, bilateral) with fixed refinements; each run by
   ``se.match`` as a user would, on the tuning part.
2. **the choices**: ``best-classical``, of the settings within the speed target (:func:`fast`)
   the one with the lowest mean ratio, refined by coordinate sweeps (one option changed at a
   time, ``--sweeps``) that stay within it; ``best-classical:accurate``, the lowest mean ratio of everything
   scored, at any speed; ``best-classical:DATASET``, where some setting beats the default on
   that dataset by more than 0.02, the best there refined by one sweep on that dataset alone.

Then every choice is scored on the held-back part beside SGBM + fill, with its time as a
ratio to SGBM + fill's.  ``--json`` writes all of it (refused if the file exists); the presets
of :mod:`stereo_edu.pipeline` are the ones it chose (``tests/test_tune_classical.py`` holds them equal).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import time
from pathlib import Path

import numpy as np
from _cli import refuse_existing

import stereo_edu as se
from stereo_edu.data.samples import dataset_pairs

#: dataset -> (folders of the pool, headline metric, max_disp; None: the scene's calib ndisp).
DATASETS = {
    "eth3d": (("eth3d",), "bad1", 64),
    "middlebury": (("middlebury2014",), "bad2", None),
    "kitti": (("kitti2012", "kitti2015"), "d1", 192),
}
HOLD_BACK = 1 / 3

#: The refinements every trial keeps: the check, then a dense map.
DENSE = {"lr_check": True, "fill": True}


def scene_group(name: str) -> str:
    """The scene a pair shows: ETH3D's ``delivery_area_1l`` and ``delivery_area_1s`` are one."""
    stem = Path(name).name
    return re.sub(r"_(\d+)[ls]$", r"_\1", stem)


def split(names: list[str], seed: int) -> tuple[list[str], list[str]]:
    """``(tune, held_back)``: a seeded third of the scene groups held back (at least one)."""
    groups = sorted({scene_group(n) for n in names})
    order = np.random.default_rng(seed).permutation(len(groups))
    held = {groups[i] for i in order[:max(1, math.ceil(HOLD_BACK * len(groups)))]}
    return [n for n in names if scene_group(n) not in held], [n for n in names if scene_group(n) in held]


def load_pool(pool: Path, seed: int) -> dict[str, dict[str, list]]:
    """``{dataset: {"tune": [...], "held": [...]}}`` of ``(name, sample, max_disp)``; stops (SystemExit)
    where ``pool`` holds none of the datasets."""
    out = {}
    for dataset, (folders, _, max_disp) in DATASETS.items():
        pairs = [pair for f in folders if (pool / f).is_dir() for pair in dataset_pairs(pool / f)]
        if not pairs:
            continue
        tune, held = split([n for n, _ in pairs], seed)
        loaded = {}
        for name, load in pairs:
            s = load()
            loaded[name] = (Path(name).name if "kitti" not in name else s.name, s, max_disp or s.max_disp)
        out[dataset] = {"tune": [loaded[n] for n in tune], "held": [loaded[n] for n in held]}
    if not out:
        raise SystemExit(f"{pool}: no ETH3D, Middlebury 2014 or KITTI pairs")
    return out


def _refinements(rng: np.random.Generator) -> dict:
    return {"outside": str(rng.choice(["worst", "mean"])),
            "subpixel": str(rng.choice(["parabola", "equiangular"])),
            "lr_threshold": float(rng.choice([1.0, 2.0, 3.0])),
            "speckles": int(rng.choice([0, 50, 100, 200, 400])),
            "median_radius": int(rng.choice([5, 9, 13])), **DENSE}


def _sgm_params(rng: np.random.Generator) -> dict:
    p1 = float(np.exp(rng.uniform(np.log(0.01), np.log(0.5))))
    return {"p1": round(p1, 4), "p2": round(p1 * float(np.exp(rng.uniform(np.log(2), np.log(60)))), 4),
            "adaptive_p2": bool(rng.integers(2))}


def _cost_params(rng: np.random.Generator) -> dict:
    return {"radius": int(rng.choice([2, 3, 4])), "lambda_census": float(rng.choice([0.15, 0.3, 0.6])),
            "lambda_ad": float(rng.choice([0.05, 0.1, 0.2, 0.5, 1.0]))}


#: The first trial: ``best-classical`` as it was before this search, tuned by hand on Motorcycle.
MOTORCYCLE = {"cost": "ad-census", "method": "sgm",
              "params": {"p1": 0.2, "p2": 10.0, "adaptive_p2": True, "outside": "worst", "lr_check": True,
                         "speckles": 100, "fill": True}}


#: The second: the default that the first run of this search chose (before ``outside`` was an option),
#: so that the search starts from it and can only improve on it.
FIRST_SEARCH = {"cost": "ad-census", "method": "sgm",
                "cost_params": {"radius": 3, "lambda_census": 0.15, "lambda_ad": 0.5},
                "params": {"p1": 0.819, "p2": 7.8312, "adaptive_p2": True, "outside": "worst",
                           "subpixel": "equiangular", "lr_threshold": 2.0, "speckles": 100,
                           "median_radius": 9, "lr_check": True, "fill": True}}


def trial(rng: np.random.Generator, method: str) -> dict:
    """One random setting of AD-Census + ``method`` (``"sgm"``, the fused pass, or ``"cross-sgm"``,
    Mei et al.'s chain) + the refinements, as ``se.match`` keywords."""
    params = {**_sgm_params(rng), **_refinements(rng)}
    if method == "cross-sgm":
        params = {"tau": round(float(rng.choice([10, 20, 30])) / 255, 5), "arm": int(rng.choice([9, 17, 25])),
                  **params}
    return {"cost": "ad-census", "method": method, "cost_params": _cost_params(rng), "params": params}


def run(setting: dict, sample, max_disp: int) -> tuple[np.ndarray, float]:
    """The disparity of one setting on one pair and its seconds."""
    t = time.perf_counter()
    disp = se.match(sample.left, sample.right, max_disp, method=setting["method"], cost=setting.get("cost"),
                    cost_params=setting.get("cost_params"), **setting["params"])
    return disp, time.perf_counter() - t


SGBM = {"method": "opencv-sgbm", "params": {"fill": True}}


def score(setting: dict, pool: dict, part: str) -> dict:
    """Per dataset: the mean metric and the summed seconds over the pairs of ``part``."""
    out = {}
    for dataset, parts in pool.items():
        metric = DATASETS[dataset][1]
        values, seconds = [], 0.0
        for _, s, max_disp in parts[part]:
            disp, t = run(setting, s, max_disp)
            values.append(se.evaluate(disp, s.disp_gt, valid=s.valid)[metric])
            seconds += t
        out[dataset] = {metric: float(np.mean(values)), "seconds": seconds, "per_pair": values}
    return out


def ratios(result: dict, baseline: dict) -> dict[str, float]:
    """Each dataset's metric over SGBM + fill's (a perfect SGBM counts as 0.001 %)."""
    return {d: result[d][DATASETS[d][1]] / max(baseline[d][DATASETS[d][1]], 1e-3) for d in result}


def time_ratios(result: dict, baseline: dict) -> dict[str, float]:
    """Each dataset's seconds over SGBM + fill's on the same pairs."""
    return {d: result[d]["seconds"] / baseline[d]["seconds"] for d in result}


def mean_ratio(row: dict) -> float:
    """The objective of the default and of ``:accurate``: the mean over datasets of the ratios."""
    return float(np.mean(list(row["ratio"].values())))


#: The values a coordinate sweep tries for each option (``p1``, ``p2``: x0.5 and x2 instead).
CHOICES = {
    ("cost_params", "radius"): [2, 3, 4, 5], ("cost_params", "lambda_census"): [0.15, 0.3, 0.6, 1.2],
    ("cost_params", "lambda_ad"): [0.05, 0.1, 0.2, 0.5, 1.0, 2.0], ("params", "adaptive_p2"): [False, True],
    ("params", "outside"): ["worst", "mean"],
    ("params", "subpixel"): ["parabola", "equiangular"], ("params", "lr_threshold"): [1.0, 2.0, 3.0],
    ("params", "speckles"): [0, 50, 100, 200, 400, 800], ("params", "median_radius"): [5, 9, 13],
    ("params", "tau"): [round(t / 255, 5) for t in (10, 20, 30)], ("params", "arm"): [9, 17, 25],
}


def neighbours(setting: dict) -> list[dict]:
    """The settings one option away from ``setting``: each other value of :data:`CHOICES` it has (an
    option it leaves out keeps its default and is not swept), and P1 and P2 halved and doubled (P2
    kept >= P1)."""
    out = []
    for (part, key), values in CHOICES.items():
        if key in setting.get(part, {}):
            for v in values:
                if v != setting[part][key]:
                    out.append({**setting, part: {**setting[part], key: v}})
    for key in ("p1", "p2"):
        for factor in (0.5, 2.0):
            params = {**setting["params"], key: round(setting["params"][key] * factor, 4)}
            if params["p2"] >= params["p1"]:
                out.append({**setting, "params": params})
    return out


def evaluate_row(setting: dict, pool: dict, base: dict, label: str) -> dict:
    result = score(setting, pool, "tune")
    row = {"setting": setting, "tune": result, "ratio": ratios(result, base),
           "time_ratio": time_ratios(result, base)}
    slowest = max(row["time_ratio"].values())
    print(f"{label:>12s} {setting['method']:9s} {slowest:4.1f}x mean {mean_ratio(row):.3f} "
          + " ".join(f"{d} {v:.3f}" for d, v in row["ratio"].items()), flush=True)
    return row


def fast(setting: dict) -> bool:
    """Within the pipeline's speed target: the fused AD-Census + SGM pass with a census window of one
    64-bit word (radius <= 3).  Radius 4 needs two words, and on Motorcycle puts the pipeline at
    about 6x OpenCV's SGBM + fill (``bench/classical.py``), past the target of 5x."""
    return setting["method"] == "sgm" and setting.get("cost_params", {}).get("radius", 3) <= 3


def sweep(row: dict, pool: dict, base: dict, objective, sweeps: int, rows: list, allowed=None) -> dict:
    """Coordinate descent from ``row``: each sweep tries every neighbour (that ``allowed`` allows)
    and moves to the best one if it improves ``objective``; the rows it scores are appended to
    ``rows``."""
    for k in range(sweeps):
        tried = [evaluate_row(s, pool, base, f"sweep {k}") for s in neighbours(row["setting"])
                 if allowed is None or allowed(s)]
        rows += tried
        best = min(tried, key=objective)
        if objective(best) >= objective(row):
            break
        row = best
    return row


def alternatives() -> list[dict]:
    """Other aggregations with the refinements, for ``best-classical:accurate`` (the cost outside the
    image at the mean, which takes the SGM default's error down on every dataset of the tuning part)."""
    refine = {"outside": "mean", "subpixel": "equiangular", "speckles": 100, **DENSE}
    return [
        {"cost": "ad-census", "method": "cross", "cost_params": {}, "params": dict(refine)},
        {"cost": "ad-census", "method": "guided", "cost_params": {}, "params": dict(refine)},
        {"cost": "census", "method": "bilateral", "cost_params": {}, "params": dict(refine)},
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pool", default="../shared/real-train", type=Path)
    p.add_argument("--trials", type=int, default=32, help="random AD-Census + SGM settings (default 32)")
    p.add_argument("--cross-trials", type=int, default=8,
                   help="random AD-Census + cross + SGM settings (default 8; each ~5x slower)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sweeps", type=int, default=2, help="coordinate sweeps from the default (default 2)")
    p.add_argument("--skip-alternatives", action="store_true", help="no cross, guided, bilateral (minutes)")
    p.add_argument("--json", type=Path, help="write the search and its choices here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    pool = load_pool(args.pool, args.seed)
    for d, parts in pool.items():
        print(f"{d}: tune {[n for n, _, _ in parts['tune']]}\n{' ' * len(d)}  held back "
              f"{[n for n, _, _ in parts['held']]}")
    base = score(SGBM, pool, "tune")
    print("opencv-sgbm + fill on the tuning part:",
          {d: round(v[DATASETS[d][1]], 2) for d, v in base.items()}, flush=True)

    rng = np.random.default_rng(args.seed)
    settings = [MOTORCYCLE, FIRST_SEARCH] + [trial(rng, "sgm") for _ in range(args.trials)]
    settings += [trial(rng, "cross-sgm") for _ in range(args.cross_trials)]
    rows = [evaluate_row(setting, pool, base, f"trial {i}") for i, setting in enumerate(settings)]
    if not args.skip_alternatives:
        rows += [evaluate_row(setting, pool, base, "alternative") for setting in alternatives()]

    # the default: within the speed target, by the mean ratio
    start = min([row for row in rows if fast(row["setting"])], key=mean_ratio)
    chosen = {"best-classical": sweep(start, pool, base, mean_ratio, args.sweeps, rows, allowed=fast)}
    whole = [row for row in rows if len(row["ratio"]) == len(pool)]
    chosen["best-classical:accurate"] = min(whole, key=mean_ratio)
    for d in pool:                             # one sweep on the dataset alone, where it pays
        if min(row["ratio"][d] for row in whole) < chosen["best-classical"]["ratio"][d] - 0.02:
            start = min(whole, key=lambda row, d=d: row["ratio"][d])
            chosen[f"best-classical:{d}"] = sweep(start, {d: pool[d]}, {d: base[d]},
                                                  lambda row, d=d: row["ratio"][d], 1, rows)

    held_base = score(SGBM, pool, "held")
    report = {}
    print("\nheld back, metric (ratio to opencv-sgbm + fill; time ratio):")
    print("  opencv-sgbm + fill", {d: round(v[DATASETS[d][1]], 2) for d, v in held_base.items()})
    for name, row in chosen.items():
        held = score(row["setting"], pool, "held")
        report[name] = {"setting": row["setting"], "tune_ratio": row["ratio"], "held": held,
                        "held_ratio": ratios(held, held_base), "time_ratio": time_ratios(held, held_base)}
        r, t = report[name]["held_ratio"], report[name]["time_ratio"]
        print(f"  {name}: " + " ".join(f"{d} {held[d][DATASETS[d][1]]:.2f} ({r[d]:.3f}; {t[d]:.1f}x)"
                                        for d in held), flush=True)
    before = score(MOTORCYCLE, pool, "held")
    r, t = ratios(before, held_base), time_ratios(before, held_base)
    print("  best-classical before this search (MOTORCYCLE): " + " ".join(
        f"{d} {before[d][DATASETS[d][1]]:.2f} ({r[d]:.3f}; {t[d]:.1f}x)" for d in before), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        splits = {d: {k: [n for n, _, _ in v] for k, v in parts.items()} for d, parts in pool.items()}
        args.json.write_text(json.dumps({
            "command": f"python bench/tune_classical.py --trials {args.trials} --cross-trials "
                       f"{args.cross_trials} --sweeps {args.sweeps} --seed {args.seed}",
            "split": splits, "sgbm_fill": {"tune": base, "held": held_base},
            "trials": rows, "chosen": report,
            "before": {"setting": MOTORCYCLE, "held": before, "held_ratio": r, "time_ratio": t}},
            indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
