"""Where the learned windows' time goes, stage by stage, beside ``best-classical`` in the same run.

    python bench/windows_stages.py [--samples DIR] [--repeat 3] [--json OUT]

For the Motorcycle sample and every pair of ``--samples`` (by default the four real pairs bundled in
``data/samples/``), ``census+two-stream``'s inference with the shipped network
(:meth:`stereo_edu.nn.network.windows.WindowStream.disparity`) is timed stage by stage, warm: the census
cost, each of its seven windows, their confidence, the guidance stream, and the weighted sum read by the
local soft-argmin; beside them the whole
``se.match`` of ``census+two-stream`` and of ``best-classical``.  Each figure is the median of ``--repeat``
rounds, and each is also given as a multiple of ``best-classical``'s time in the same round.  The stages
are those the method runs, and their answer is checked equal to the method's.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from _cli import refuse_existing, write_json

import stereo_edu as se
from stereo_edu.checks import check_pair
from stereo_edu.data.samples import iter_dataset
from stereo_edu.learned import CENSUS_CHECKPOINT
from stereo_edu.nn.cost import census
from stereo_edu.nn.images import to_batch
from stereo_edu.nn.network.model import kernel_threads, load_checkpoint
from stereo_edu.ref.classical.aggregate import box, guided
from stereo_edu.ref.network.windows import GUIDED_EPS, confidence_dhw, fuse_soft_argmin, parse_windows

ROOT = Path(__file__).resolve().parents[1]


def stages(model, s) -> tuple[dict, np.ndarray]:
    """Seconds of each stage of ``model``'s inference on the pair ``s``, and its disparity."""
    left, right = check_pair(s.left, s.right)
    net = model.with_max_disp(s.max_disp).eval()
    batch = to_batch(left), to_batch(right)
    seconds = {}

    def timed(name, fn):
        t = time.perf_counter()
        out = fn()
        seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t
        return out

    with torch.no_grad(), kernel_threads():
        raw = timed("cost", lambda: census(*batch, s.max_disp, radius=net.config.census_radius))[0].numpy()
        limit = min(raw.shape[1:]) - 1
        planes = []
        for kind, radius, _ in parse_windows(net.aggregation.windows):
            if kind not in ("box", "guided") or radius == 0:
                raise SystemExit(f"{CENSUS_CHECKPOINT} has a window {kind}:{radius}, which this script "
                                 "does not time; it times boxes and guided filters")
            rr = min(radius, limit)
            window = ((lambda rr=rr: box(raw, radius=rr)) if kind == "box"
                      else (lambda rr=rr: guided(raw, left, radius=rr, eps=GUIDED_EPS)))
            planes.append(timed(f"{kind}:{radius}", window))
        features = timed("confidence", lambda: torch.from_numpy(confidence_dhw(planes))[None])
        weights = timed("guidance", lambda: net.aggregation.guidance(batch[0], features)[0])
        weights = weights.contiguous().numpy()
        scale = float(net.log_scale.exp())
        disp = timed("sum + soft-argmin", lambda: fuse_soft_argmin(planes, weights, scale,
                                                                      net.config.soft_argmin_radius))
    return seconds, disp


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", default=str(ROOT / "data" / "samples"))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", type=Path, help="write the rows here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    model = load_checkpoint(CENSUS_CHECKPOINT)[0].eval()
    rows = []
    for s in [se.load_sample("motorcycle"), *iter_dataset(args.samples)]:
        whole = {m: lambda s=s, m=m: se.match(s.left, s.right, s.max_disp, method=m)
                 for m in ("census+two-stream", "best-classical")}
        for run in whole.values():                                   # warm: kernels and network loaded
            run()
        stages(model, s)
        rounds = []
        for _ in range(args.repeat):
            seconds, disp = stages(model, s)
            for name, run in whole.items():
                t = time.perf_counter()
                answer = run()
                seconds[name] = time.perf_counter() - t
                if name == "census+two-stream":
                    np.testing.assert_allclose(disp, answer, rtol=0, atol=1e-5)      # the method's stages
            rounds.append(seconds)
        for name in rounds[0]:
            values = np.array([r[name] for r in rounds])
            ratio = np.median(values / np.array([r["best-classical"] for r in rounds]))
            rows.append({"pair": s.name, "stage": name, "seconds": round(float(np.median(values)), 3),
                         "over_best_classical": round(float(ratio), 2)})
            r = rows[-1]
            print(f"{s.name:24s} {name:20s} {r['seconds']:7.3f} s  "
                  f"({r['over_best_classical']:5.2f}x best-classical)", flush=True)
    if args.json:
        write_json(args.json, rows)


if __name__ == "__main__":
    main()
