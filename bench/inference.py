"""Full-size inference on a CPU: the paper-size network's time and memory, or the shipped one beside peers.

    python bench/inference.py [--features F] [--skip-kitti]
    python bench/inference.py --shipped [--repeat 3] [--threads 2] [--json data/inference.json]

Without ``--shipped``: random weights (time and memory do not depend on them), the Motorcycle
pair (500x741, max_disp 64) and a KITTI-sized pair (375x1242, max_disp 192, random images of that
size, so nothing needs downloading).  Each case runs in a fresh process so that its peak resident
memory is its own.

With ``--shipped``: ``se.match(method="two-stream")`` (the shipped default network, F = 8) on the
bundled Motorcycle Q pair and KITTI 2015 frame at their own ``max_disp`` (70 and 192), beside
OpenCV SGBM and ``best-classical`` in the same run: each method warm (one call first: the network
loaded, Numba's kernels compiled), then ``--repeat`` rounds that time the three one after another,
so that a slow minute of a shared machine slows all three; the table gives the median seconds and
the median per-round ratios, and ``--json`` keeps them with every round's seconds (the results page's
table is held to that file).
"""

from __future__ import annotations

import argparse
import functools
import json
import resource
import subprocess
import sys
import time
from pathlib import Path


def run_case(features: int, H: int, W: int, max_disp: int) -> dict:
    import torch

    from stereo_edu.nn.network.model import ModelConfig, StereoNet

    torch.manual_seed(0)
    net = StereoNet(ModelConfig(features=features, max_disp=max_disp)).eval()
    left, right = torch.rand(2, 1, 3, H, W)
    with torch.no_grad():
        t = time.perf_counter()
        disp = net(left, right)
        seconds = time.perf_counter() - t
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"size": f"{W}x{H}", "max_disp": max_disp, "seconds": round(seconds, 2),
            "peak_MiB": round(peak_mib), "finite": bool(torch.isfinite(disp).all())}


#: The bundled pairs that --shipped times: (name of the pair in data/samples/, heading).
SHIPPED_PAIRS = (("Motorcycle", "Motorcycle Q"), ("kitti2015/000046_10", "KITTI 2015 000046"))
#: The methods that --shipped times, the learned one first.
SHIPPED_METHODS = ("two-stream", "opencv-sgbm", "best-classical")


def shipped(repeat: int, out=None) -> None:
    import json

    import numpy as np
    import torch

    import stereo_edu as se
    from stereo_edu.data.samples import BUNDLED, iter_dataset

    pairs = {s.name: s for s in iter_dataset(BUNDLED)}
    rows = []
    print(f"se.match, warm, median of {repeat} rounds, {torch.get_num_threads()} torch threads")
    print("| pair | size, max_disp | " + " | ".join(f"{m} s" for m in SHIPPED_METHODS)
          + " | two-stream / opencv-sgbm | two-stream / best-classical |")
    print("|---|---|" + "---|" * (len(SHIPPED_METHODS) + 2))
    for name, heading in SHIPPED_PAIRS:
        s = pairs[name]
        runs = {m: functools.partial(se.match, s.left, s.right, max_disp=s.max_disp, method=m)
                for m in SHIPPED_METHODS}
        for run in runs.values():
            run()                                                     # warm
        times = {m: [] for m in runs}
        for _ in range(repeat):
            for m, run in runs.items():
                t = time.perf_counter()
                run()
                times[m].append(time.perf_counter() - t)
        t = {m: np.round(np.array(v), 4) for m, v in times.items()}       # as the file keeps them
        ratio = [float(np.median(t["two-stream"] / t[m])) for m in ("opencv-sgbm", "best-classical")]
        H, W = s.left.shape[:2]
        print(f"| {heading} | {W}x{H}, {s.max_disp} | "
              + " | ".join(f"{np.median(t[m]):.2f}" for m in SHIPPED_METHODS)
              + f" | {ratio[0]:.1f} | {ratio[1]:.1f} |", flush=True)
        rows.append({"pair": name, "heading": heading, "size": [W, H], "max_disp": s.max_disp,
                     "seconds": {m: round(float(np.median(t[m])), 2) for m in SHIPPED_METHODS},
                     "rounds": {m: t[m].tolist() for m in SHIPPED_METHODS},
                     "ratio": {"opencv-sgbm": round(ratio[0], 1), "best-classical": round(ratio[1], 1)}})
    if out is not None:
        command = f"python bench/inference.py --shipped --repeat {repeat} --json {out}"
        data = {"command": command, "threads": torch.get_num_threads(), "repeat": repeat, "rows": rows}
        out.write_text(json.dumps(data, indent=1) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shipped", action="store_true", help="the shipped default network beside its peers")
    p.add_argument("--repeat", type=int, default=3, help="with --shipped: timed rounds")
    p.add_argument("--threads", type=int, help="with --shipped: torch threads (default: torch's own)")
    p.add_argument("--json", type=Path, help="with --shipped: write the timings to this file")
    p.add_argument("--features", type=int, default=32)
    p.add_argument("--skip-kitti", action="store_true")
    p.add_argument("--case", nargs=3, type=int, metavar=("H", "W", "D"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.shipped:
        if args.threads:
            import torch

            torch.set_num_threads(args.threads)
        shipped(args.repeat, args.json)
        return
    if args.case:                                    # the child process
        print(json.dumps(run_case(args.features, *args.case)))
        return
    cases = [(500, 741, 64)] + ([] if args.skip_kitti else [(375, 1242, 192)])
    print(f"StereoNet(features={args.features}), batch 1, torch.no_grad, CPU")
    for H, W, D in cases:
        done = subprocess.run([sys.executable, __file__, "--features", str(args.features), "--case",
                               str(H), str(W), str(D)], capture_output=True, text=True)
        if done.returncode:
            print(f"{W}x{H}, D = {D}: failed: {done.stderr.strip().splitlines()[-1]}")
            continue
        r = json.loads(done.stdout)
        print(f"{r['size']:>9s}, D = {r['max_disp']:3d}: {r['seconds']:6.1f} s, peak {r['peak_MiB']:6d} MiB "
              f"(finite: {r['finite']})")


if __name__ == "__main__":
    main()
