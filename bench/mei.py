"""Mei et al.'s multi-step refinement after the best-classical volume, step by step, on Tsukuba.

    python bench/mei.py [--json OUT]

The staged pipeline of ``best-classical`` (``stereo_edu.pipeline.BEST_CLASSICAL``: its ad-census
cost, SGM with its options, both views' winners from the one volume by
``ref.disparity.wta_both_views``), then ``ref.mei.mei_refine`` in place of the preset's left-right
check, speckle removal and filling, at the paper's values (no option is chosen on this pair, which
is an evaluation pair).  Prints bad-1 (percent, a missing estimate counts as an error) over the
non-occluded pixels, all pixels with ground truth and those near discontinuities, for the preset's
own refinements, for each of Mei's steps added one by one, for each step left out of the chain,
and with the subpixel step on and off.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _cli import refuse_existing, write_json

import stereo_edu as se
from stereo_edu.pipeline import BEST_CLASSICAL, refine, select
from stereo_edu.ref.disparity import wta_both_views
from stereo_edu.ref.mei import MEI_STEPS, MISMATCH, OCCLUSION, classify_outliers, mei_refine

SAMPLE = "middlebury2001-tsukuba"
#: The preset's options that select and refine a map, not those of SGM.
SELECT_REFINE = ("outside", "subpixel", "lr_threshold", "speckles", "median_radius", "lr_check", "fill")
#: label -> the switches of mei_refine (every step off unless named).
CONFIGS = {
    "wta (no refinement)": {},
    "+ outlier detection": dict(outliers=True),
    "+ region voting": dict(outliers=True, voting=True),
    "+ proper interpolation": dict(outliers=True, voting=True, interpolation=True),
    "+ discontinuity adjustment": dict(outliers=True, voting=True, interpolation=True, adjustment=True),
    "+ subpixel enhancement (all)": {s: True for s in MEI_STEPS},
    "all, subpixel without median": {**{s: True for s in MEI_STEPS}, "median": False},
    "all but region voting": {**{s: True for s in MEI_STEPS}, "voting": False},
    "all but proper interpolation": {**{s: True for s in MEI_STEPS}, "interpolation": False},
    "all but discontinuity adjustment": {**{s: True for s in MEI_STEPS}, "adjustment": False},
    "wta + subpixel enhancement only": dict(subpixel=True),
}


def volume_and_views(s):
    """The preset's aggregated volume of the sample, and both views' winner-take-all maps."""
    params = BEST_CLASSICAL["params"]
    volume = se.cost_volume(s.left, s.right, s.max_disp, cost=BEST_CLASSICAL["cost"],
                            outside=params["outside"], **BEST_CLASSICAL["cost_params"])
    sgm = {k: v for k, v in params.items() if k not in SELECT_REFINE}
    volume = se.aggregate(volume, s.left, s.right, method=BEST_CLASSICAL["method"], **sgm)
    return volume, *wta_both_views(volume)


def preset_refinement(volume, s):
    """The preset's own selection and refinements on the same volume (the staged best-classical)."""
    p = BEST_CLASSICAL["params"]
    disp = select(volume, subpixel=p["subpixel"], lr_check=p["lr_check"], lr_threshold=p["lr_threshold"])
    return refine(disp, s.left, speckles=p["speckles"], fill=p["fill"], median_radius=p["median_radius"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, help="write the rows here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    s = se.load_sample(SAMPLE)
    regions = se.metrics.sample_regions(s)
    volume, disp_left, disp_right = volume_and_views(s)
    labels = classify_outliers(disp_left, disp_right)
    print(f"{SAMPLE}: D = {volume.shape[0]}, outliers {100 * (labels != 0).mean():.2f} % "
          f"(occlusions {100 * (labels == OCCLUSION).mean():.2f} %, mismatches "
          f"{100 * (labels == MISMATCH).mean():.2f} %)")
    runs = {"best-classical (its lr_check, speckles, fill)": preset_refinement(volume, s)}
    for label, switches in CONFIGS.items():
        on = {step: switches.get(step, False) for step in MEI_STEPS}
        runs[label] = mei_refine(disp_left, disp_right, volume, s.left, median=switches.get("median", True),
                                 **on)
    rows = []
    print(f"{'bad-1 (%)':48s} {'nonocc':>7s} {'all':>7s} {'disc':>7s}")
    for label, disp in runs.items():
        m = se.evaluate(disp, s.disp_gt, valid=s.valid, **regions)
        row = {"config": label, "nonocc": round(m["nonocc_bad1"], 2), "all": round(m["bad1"], 2),
               "disc": round(m["disc_bad1"], 2), "density": round(float(np.isfinite(disp).mean() * 100), 2)}
        rows.append(row)
        print(f"{label:48s} {row['nonocc']:7.2f} {row['all']:7.2f} {row['disc']:7.2f}", flush=True)
    if args.json:
        write_json(args.json, {"sample": SAMPLE, "rows": rows})


if __name__ == "__main__":
    main()
