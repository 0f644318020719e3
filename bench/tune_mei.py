"""Mei et al.'s refinement steps as an option of the chosen presets, on the training pool's two parts.

    python bench/tune_mei.py [--pool ../shared/real-train] [--seed 0] [--search N] [--patchmatch]
                             [--reuse OLD] [--json OUT]

A coordinate sweep of one more option from each setting ``bench/tune_classical.py`` chose (the
presets of :data:`stereo_edu.pipeline.PRESETS`): ``mei=`` of ``se.match``, Mei et al.'s steps on the
preset's own volume in place of its left-right check (and, with Mei's subpixel step, of its
subpixel fit), its speckles and filling after them.  Each variant is scored as the search scores a
setting (the same split, each dataset by its benchmark's metric over every pixel with ground truth,
as a ratio to OpenCV's SGBM + fill on the same pairs): on the tuning part, where a variant replaces
the preset only if it lowers the preset's objective (the mean ratio for ``best-classical``, the
dataset's ratio for ``best-classical:DATASET``, scored on that dataset alone), and on the held-back
part, for the report.
Mei et al.'s whole system (the ``mei-ad-census`` preset, scored first, on every dataset) and its
variants are candidates of every other preset too, and so are ``--search N`` seeded random settings of
the same system (its census window and lambdas, its crosses' thresholds, arms and iterations, the
scanline penalties and edge threshold, and its refinements: one of Mei's variants or the presets' check,
speckles and filling): where one lowers a preset's objective on the tuning part, it replaces that preset.
``--patchmatch`` also scores ``method="patchmatch"`` at its defaults (minutes a pair).  ``--json``
writes every score (refused if the file exists); ``--reuse OLD`` takes the scores of OpenCV and of
every setting that a sweep of the same pool and seed wrote into OLD from there (the scores are
deterministic, the seconds are those of that run) and computes only the others.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cli import refuse_existing  # noqa: E402
from tune_classical import DATASETS, SGBM, load_pool, ratios, score, time_ratios  # noqa: E402

from stereo_edu.pipeline import PRESETS  # noqa: E402

#: Mei et al.'s whole system at their published values: a preset, and a candidate of the others.
SYSTEM = "mei-ad-census"

#: label -> the Mei steps a variant runs; with "subpixel" among them the preset's own fit is dropped.
VARIANTS = {
    "outliers, voting, interpolation": ("outliers", "voting", "interpolation"),
    "+ adjustment": ("outliers", "voting", "interpolation", "adjustment"),
    "+ Mei's subpixel (no adjustment)": ("outliers", "voting", "interpolation", "subpixel"),
    "all five": True,
}


#: The refinements of a searched setting of the system besides Mei's variants: best-classical's own.
PRESET_REFINEMENTS = {"subpixel": "equiangular", "lr_check": True, "lr_threshold": 1.0, "speckles": 100,
                      "median_radius": 9, "fill": True}


def system_trial(rng: np.random.Generator) -> dict:
    """One random setting of Mei et al.'s system (``cross-scanline`` on AD-Census), as ``se.match``
    keywords: penalties log-uniform (``pi2`` 2-20 times ``pi1``), the rest from a few values each."""
    pick = lambda values: values[int(rng.integers(len(values)))]                       # noqa: E731
    cost_params = {"radius": pick([2, 3, (3, 4), 4]), "lambda_census": pick([0.15, 0.3, 30 / 62, 0.6]),
                   "lambda_ad": pick([10 / 255, 0.1, 0.2, 0.5, 1.0])}
    pi1 = float(np.exp(rng.uniform(np.log(0.02), np.log(0.8))))
    arm = pick([9, 17, 25])
    params = {"tau": pick([10, 20, 30]) / 255, "arm": arm, "tau2": pick([3, 6, 10]) / 255,
              "arm2": arm + pick([8, 17, 34]), "iterations": pick([2, 4]), "pi1": round(pi1, 4),
              "pi2": round(pi1 * float(np.exp(rng.uniform(np.log(2), np.log(20)))), 4),
              "tau_so": pick([5, 10, 15, 20, 30]) / 255, "outside": "mean"}
    refine = pick([*VARIANTS.values(), None])
    params.update(PRESET_REFINEMENTS if refine is None else {"mei": refine})
    return {"cost": "ad-census", "method": "cross-scanline", "cost_params": cost_params, "params": params}


def with_mei(setting: dict, steps) -> dict:
    """``setting`` with Mei's ``steps`` in place of the left-right check (and of the subpixel fit
    when Mei's own subpixel step is among them)."""
    params = {**setting["params"], "lr_check": False, "mei": steps}
    if steps is True or "subpixel" in steps:
        params["subpixel"] = False
    return {**setting, "params": params}


def objective(name: str, ratio: dict) -> float:
    """What the search minimised for the preset ``name``: the mean ratio, or its dataset's."""
    dataset = name.partition(":")[2]
    return ratio[dataset] if dataset in ratio else float(np.mean(list(ratio.values())))


def key(setting: dict) -> str:
    """A setting as one string, equal for equal settings whether read back from JSON or not."""
    return json.dumps(setting, sort_keys=True, default=list)


#: ``key(setting) -> {part: result}`` of an earlier sweep (``--reuse``).
REUSED: dict[str, dict] = {}


def scored(setting: dict, pool: dict, base: dict, label: str) -> dict:
    out = {}
    for part in ("tune", "held"):
        stored = REUSED.get(key(setting), {}).get(part)
        result = ({d: stored[d] for d in pool} if stored and set(pool) <= set(stored)
                  else score(setting, pool, part))
        out[part] = {"result": result, "ratio": ratios(result, base[part]),
                     "time_ratio": time_ratios(result, base[part])}
    shown = {part: " ".join(f"{d} {r:.3f}" for d, r in out[part]["ratio"].items()) for part in out}
    print(f"{label:52s} " + "  ".join(f"{part} {text}" for part, text in shown.items()), flush=True)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pool", default="../shared/real-train", type=Path)
    p.add_argument("--seed", type=int, default=0, help="the split's seed, as tune_classical.py's (0)")
    p.add_argument("--search", type=int, default=0, help="random settings of Mei's system (default 0)")
    p.add_argument("--patchmatch", action="store_true", help="also score patchmatch (minutes a pair)")
    p.add_argument("--reuse", type=Path,
                   help="an earlier sweep's JSON (same pool and seed) to take scores from")
    p.add_argument("--json", type=Path, help="write every score here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    pool = load_pool(args.pool, args.seed)
    old = json.loads(args.reuse.read_text()) if args.reuse else None
    if old and old["seed"] != args.seed:
        raise SystemExit(f"--reuse {args.reuse}: its seed is {old['seed']}, not {args.seed}")
    for row in old["rows"] if old else []:
        REUSED.setdefault(key(row["setting"]), {}).update({p: row[p]["result"] for p in ("tune", "held")})
    base = old["sgbm_fill"] if old else {part: score(SGBM, pool, part) for part in ("tune", "held")}
    rows, chosen = [], {}
    names = [SYSTEM] + [n for n in PRESETS if n not in (SYSTEM, "best-classical:accurate")]
    for name in names:                            # :accurate is the default's setting
        preset = PRESETS[name]
        dataset = name.partition(":")[2]
        part_pool = {dataset: pool[dataset]} if dataset in pool else pool    # a dataset's preset: its own
        part_base = {k: {d: v[d] for d in part_pool} for k, v in base.items()}
        own = scored(preset, part_pool, part_base, name)
        rows.append({"preset": name, "variant": "as chosen", "setting": preset, **own})
        best = ("as chosen", own)
        candidates = []
        for label, steps in VARIANTS.items():
            if steps is True and preset["params"].get("mei") is True:
                continue                              # all five is the preset as chosen
            row = scored(with_mei(preset, steps), part_pool, part_base, f"{name} {label}")
            rows.append({"preset": name, "variant": label, "setting": with_mei(preset, steps), **row})
            candidates.append((label, row))
        if name != SYSTEM:                            # the system's rows, scored on every dataset
            candidates += [(f"{SYSTEM}: {r['variant']}", r) for r in rows if r["preset"] == SYSTEM]
        for label, row in candidates:
            if objective(name, row["tune"]["ratio"]) < objective(name, best[1]["tune"]["ratio"]):
                best = (label, row)
        chosen[name] = best[0]
        print(f"{name}: {best[0]}", flush=True)
        if name == SYSTEM:                        # the searched settings: candidates of the others
            rng = np.random.default_rng(args.seed)
            for k in range(args.search):
                setting = system_trial(rng)
                rows.append({"preset": SYSTEM, "variant": f"search {k}", "setting": setting,
                             **scored(setting, pool, base, f"{SYSTEM} search {k}")})
    if args.patchmatch:
        setting = {"method": "patchmatch", "params": {}}
        rows.append({"preset": None, "variant": "patchmatch", "setting": setting,
                     **scored(setting, pool, base, "patchmatch")})
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        command = ("python bench/tune_mei.py" + (f" --search {args.search}" if args.search else "")
                   + (" --patchmatch" if args.patchmatch else ""))
        metrics = {d: DATASETS[d][1] for d in pool}
        args.json.write_text(json.dumps({"command": command, "seed": args.seed, "metrics": metrics,
                                         "sgbm_fill": base, "rows": rows, "chosen": chosen},
                                        indent=1, default=list) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
