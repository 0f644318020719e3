"""The learned pipelines beside the best classical one and OpenCV's SGBM + fill, on the bundled pairs.

    python bench/best_pipelines.py [--samples DIR] [--repeat 3] [--json OUT]

For the Motorcycle sample and every pair of ``--samples`` (by default the four real pairs bundled in
``data/samples/``, which no method was trained or tuned on), each method is run once cold (its first
call in this process: loading the network, and Numba's kernels from their cache on disk, or
compiling them where the cache is empty) and then ``--repeat`` times warm, in one process, one
method after the other on the same pair, so that the seconds compare.  Middlebury by bad-2, KITTI
by D1, every pixel with ground truth counted (a missing estimate is an error).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import stereo_edu as se
from stereo_edu.data.samples import iter_dataset
from stereo_edu.pipeline import learned_pipeline

ROOT = Path(__file__).resolve().parents[1]
#: label -> the call on one pair (the learned windows on SGM's volume in the best pipeline beside the
#: shipped ``best-learned``).
METHODS = {
    "best-learned": lambda s: se.match(s.left, s.right, s.max_disp, method="best-learned"),
    "sgm+two-stream pipeline": lambda s: learned_pipeline(s.left, s.right, s.max_disp),
    "best-classical": lambda s: se.match(s.left, s.right, s.max_disp, method="best-classical"),
    "opencv-sgbm + fill": lambda s: se.match(s.left, s.right, s.max_disp, method="opencv-sgbm", fill=True),
}


def _metric(name: str) -> str:
    return "d1" if name.lower().startswith("kitti") else "bad2"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", default=str(ROOT / "data" / "samples"))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", type=Path, help="write the rows here (refused if it exists)")
    args = p.parse_args()
    if args.json and args.json.exists():
        raise SystemExit(f"{args.json} exists: give another --json path or remove it")
    pairs = [se.load_sample("motorcycle"), *iter_dataset(args.samples)]
    rows, cold = [], set()
    for s in pairs:
        for label, run in METHODS.items():
            seconds = []
            for _ in range(args.repeat + (label not in cold)):
                t = time.perf_counter()
                disp = run(s)
                seconds.append(time.perf_counter() - t)
            first = seconds.pop(0) if label not in cold else None
            cold.add(label)
            m = se.evaluate(disp, s.disp_gt, valid=s.valid)
            key = _metric(s.name)
            rows.append({"pair": s.name, "method": label, "metric": key, "value": round(m[key], 2),
                         "warm_seconds": round(float(np.median(seconds)), 3),
                         "cold_seconds": None if first is None else round(first, 3)})
            r = rows[-1]
            print(f"{s.name:28s} {label:20s} {key} {r['value']:6.2f}  warm {r['warm_seconds']:6.3f} s"
                  + (f"  cold {r['cold_seconds']:.3f} s" if first is not None else ""), flush=True)
        warm = {r["method"]: r["warm_seconds"] for r in rows if r["pair"] == s.name}
        print(f"{'':28s} over best-classical, warm: " + ", ".join(
            f"{m} {warm[m] / warm['best-classical']:.1f}x" for m in warm if m != "best-classical"),
              flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
