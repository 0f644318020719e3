"""The paper's Table 3 at our scale: the two streams and their ablations, trained alike, side by side.

    python bench/ablation.py --out runs/ablation [--steps 1500] [--json FILE]

Trains ``two-stream``, ``no-guidance``, ``no-proposals`` and ``none`` (Eq. (5)'s max fusion, as the
paper), and ``two-stream-sum`` (the two streams with the guidance-weighted sum, ``fusion="sum"``),
with the recipe of the shipped checkpoint (``data/checkpoints/README.md``: F = 8, G = 4, D = 64,
64x160 synthetic crops in batches of 2, Adam 1e-3 with a cosine decay over the run, seed 0) but
fewer steps (1500 by default, against the shipped 8000), each into ``OUT/<name>`` (a run already
there is resumed or, when finished, reused), then reads the last validation of each: the 16 held-out
synthetic 128x256 pairs and the Motorcycle sample (full size, D = 64; never
trained on).  Prints a Markdown table with the paper's Scene Flow figures beside, and writes
it as JSON with ``--json``.  The five runs of 1500 steps take 35-60 min on 2 CPU cores (0.3-0.8 s a
step, depending on the day's machine).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from stereo_edu.train import CHECKPOINT, TrainConfig, train

#: Name -> the TrainConfig fields that make the variant.
VARIANTS = {"two-stream": {"aggregation": "two-stream"}, "no-guidance": {"aggregation": "no-guidance"},
            "no-proposals": {"aggregation": "no-proposals"}, "none": {"aggregation": "none"},
            "two-stream-sum": {"aggregation": "two-stream", "fusion": "sum"}}
ABLATIONS = tuple(VARIANTS)
#: Table 3 of Yu et al. (2018), Scene Flow test set: >1 px %, >3 px %, MAE px, time (the paper heads
#: that column T(ms), but its values, about 1, match the seconds of its KITTI Tables 4-5).
PAPER = {"two-stream": (8.93, 5.62, 1.75, 1.12), "no-guidance": (12.3, 7.2, 2.15, 0.93),
         "no-proposals": (10.81, 6.8, 1.83, 0.85), "none": (13.8, 7.5, 2.71, 0.95)}
RECIPE = dict(features=8, proposals=4, max_disp=64, crop=(64, 160), batch=2, background=0.9, optimizer="adam",
              lr=1e-3, schedule="cosine", seed=0, val_every=500)


def run(name: str, steps: int, out: Path) -> dict:
    folder = out / name
    cfg = TrainConfig(steps=steps, **VARIANTS[name], **RECIPE)
    result = train(cfg, folder, resume=(folder / CHECKPOINT).exists())
    last = result["history"][-1]
    return {"aggregation": name, "steps": last["step"], "train_minutes": last["seconds"] / 60,
            **{f"{prefix}_{k}": last[f"{prefix}_{k}"] for prefix in ("val", "motorcycle")
               for k in ("bad1", "bad2", "bad3", "epe", "d1", "seconds")}}


def table(rows: list[dict]) -> str:
    head = ("| aggregation | synthetic >1 px % | >3 px % | EPE px | Motorcycle >1 px % | >2 px % | >3 px % "
            "| EPE px | s / pair | train min | paper (Scene Flow) >1 px, >3 px, MAE, s |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        paper = ", ".join(str(v) for v in PAPER[r["aggregation"]]) if r["aggregation"] in PAPER else "-"
        m = {k[len("motorcycle_"):]: v for k, v in r.items() if k.startswith("motorcycle_")}
        lines.append(f"| {r['aggregation']} | {r['val_bad1']:.1f} | {r['val_bad3']:.1f} | {r['val_epe']:.2f} "
                     f"| {m['bad1']:.1f} | {m['bad2']:.1f} | {m['bad3']:.1f} | {m['epe']:.2f} "
                     f"| {m['seconds']:.1f} | {r['train_minutes']:.0f} | {paper} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="folder of the four runs")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--only", nargs="+", choices=ABLATIONS, default=ABLATIONS, help="a subset")
    parser.add_argument("--json", type=Path, help="also write the rows here (rows of the variants not run "
                                                  "this time are kept from the file if its recipe matches)")
    args = parser.parse_args()
    rows = [run(a, args.steps, args.out) for a in args.only]
    print(table(rows))
    if args.json:
        recipe = {**RECIPE, "crop": list(RECIPE["crop"]), "steps": args.steps}
        kept = []
        if args.json.is_file():
            old = json.loads(args.json.read_text())
            if old.get("recipe") == recipe:
                kept = [r for r in old["rows"] if r["aggregation"] not in args.only]
        order = {name: k for k, name in enumerate(ABLATIONS)}
        rows = sorted(kept + rows, key=lambda r: order.get(r["aggregation"], len(order)))
        args.json.write_text(json.dumps({"recipe": recipe, "paper": PAPER, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
