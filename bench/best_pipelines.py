"""The learned pipelines beside the best classical one and OpenCV's SGBM + fill, on the bundled pairs.

    python bench/best_pipelines.py [--samples DIR] [--repeat 5] [--json OUT]

For the Motorcycle sample and every pair of ``--samples`` (by default the four real pairs bundled in
``data/samples/``, which no method was trained or tuned on), each method is run once cold (its first
call in this process: loading the network, and Numba's kernels from their cache on disk, or
compiling them where the cache is empty), then ``--repeat`` rounds warm, each round every method
once, one after the other on the same pair, so that the seconds compare.  Each row keeps its rounds'
seconds and the median over the rounds of its time divided by ``best-classical``'s in the same
round.  Middlebury by bad-2, KITTI by D1, every pixel with ground truth counted (a missing estimate
is an error).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _cli import refuse_existing, write_json

import stereo_edu as se
from stereo_edu.data.samples import iter_dataset
from stereo_edu.pipeline import learned_pipeline

ROOT = Path(__file__).resolve().parents[1]
#: label -> the call on one pair: ``best-learned`` (``best-classical`` and the band network), the learned
#: windows in the pipeline in place of SGM (``best-learned:windows``), alone on the census and AD-Census
#: costs, and on SGM's volume, and ``best-classical`` with learned penalties (``sgm-learned``).
METHODS = {
    "best-learned": lambda s: se.match(s.left, s.right, s.max_disp, method="best-learned"),
    "best-learned:windows": lambda s: se.match(s.left, s.right, s.max_disp, method="best-learned:windows"),
    "census+two-stream": lambda s: se.match(s.left, s.right, s.max_disp, method="census+two-stream"),
    "ad-census+two-stream": lambda s: se.match(s.left, s.right, s.max_disp, method="ad-census+two-stream"),
    "sgm-learned": lambda s: se.match(s.left, s.right, s.max_disp, method="sgm-learned"),
    "sgm+two-stream pipeline": lambda s: learned_pipeline(s.left, s.right, s.max_disp),
    "best-classical": lambda s: se.match(s.left, s.right, s.max_disp, method="best-classical"),
    "opencv-sgbm + fill": lambda s: se.match(s.left, s.right, s.max_disp, method="opencv-sgbm", fill=True),
}


def _metric(name: str) -> str:
    return "d1" if name.lower().startswith("kitti") else "bad2"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", default=str(ROOT / "data" / "samples"))
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--json", type=Path, help="write the rows here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    pairs = [se.load_sample("motorcycle"), *iter_dataset(args.samples)]
    rows, cold = [], {}
    for s in pairs:
        disps, rounds = {}, {label: [] for label in METHODS}
        if s is pairs[0]:                                           # each method's first call of the process
            for label, run in METHODS.items():
                t = time.perf_counter()
                run(s)
                cold[label] = time.perf_counter() - t
        for _ in range(args.repeat):
            for label, run in METHODS.items():
                t = time.perf_counter()
                disps[label] = run(s)
                rounds[label].append(time.perf_counter() - t)
        key = _metric(s.name)
        for label in METHODS:
            m = se.evaluate(disps[label], s.disp_gt, valid=s.valid)
            ratio = np.median(np.array(rounds[label]) / np.array(rounds["best-classical"]))
            rows.append({"pair": s.name, "method": label, "metric": key, "value": round(m[key], 2),
                         "warm_seconds": round(float(np.median(rounds[label])), 3),
                         "over_best_classical": round(float(ratio), 2),
                         "rounds": [round(x, 4) for x in rounds[label]],
                         "cold_seconds": round(cold[label], 3) if s is pairs[0] else None})
            r = rows[-1]
            print(f"{s.name:24s} {label:24s} {key} {r['value']:6.2f}  warm {r['warm_seconds']:7.3f} s "
                  f"({r['over_best_classical']:.2f}x best-classical)"
                  + ("" if r["cold_seconds"] is None else f"  cold {r['cold_seconds']:.3f} s"), flush=True)
    if args.json:
        write_json(args.json, rows)


if __name__ == "__main__":
    main()
