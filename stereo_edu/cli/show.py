"""``compare``, ``demo`` and ``list``: several methods side by side, and the names to choose among."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..data.checkpoint_file import check_checkpoint_file
from ..data.samples import load_sample, sample_names
from ..metrics import evaluate
from ..pipeline import PRESETS, match
from ..registry import costs, get_matcher, methods
from .outputs import check_writable, table, write_figure

__all__ = ["add_compare", "add_demo", "add_list"]


def _timed(run):
    """``run()``'s wall-clock seconds and its result."""
    t = time.perf_counter()
    out = run()
    return time.perf_counter() - t, out


def _demo_runs(s, args) -> dict:
    """The rows of ``demo``: each a name and the call that matches the sample ``s``."""
    from ..learned import BAND_CHECKPOINT, CENSUS_CHECKPOINT, DEFAULT_CHECKPOINT
    from ..peers import opencv_sgbm

    runs = {f"{m} ({args.cost})": (lambda m=m: match(s.left, s.right, s.max_disp, method=m, cost=args.cost))
            for m in methods() if not get_matcher(m)}
    checkpoint = (check_checkpoint_file(args.checkpoint, "--checkpoint") if args.checkpoint is not None
                  else DEFAULT_CHECKPOINT if DEFAULT_CHECKPOINT.is_file() else None)
    if checkpoint is not None:
        runs["two-stream (learned)"] = lambda: match(s.left, s.right, s.max_disp, method="two-stream",
                                                     checkpoint=checkpoint)
    if CENSUS_CHECKPOINT.is_file():
        runs["census+two-stream (learned)"] = lambda: match(s.left, s.right, s.max_disp,
                                                            method="census+two-stream")
    runs["best classical"] = lambda: match(s.left, s.right, s.max_disp, method="best-classical")
    if BAND_CHECKPOINT.is_file():
        runs["best learned"] = lambda: match(s.left, s.right, s.max_disp, method="best-learned")
    runs["opencv-sgbm"] = lambda: opencv_sgbm(s.left, s.right, s.max_disp)
    runs["opencv-sgbm + fill"] = lambda: match(s.left, s.right, s.max_disp, method="opencv-sgbm", fill=True)
    return runs


def cmd_demo(args) -> int:
    from ..checks import check_path
    from ..viz import check_figure_path

    if args.out is not None:
        check_path("--out", args.out, "a figure file name")         # Path('') would be the folder '.'
    out = None if args.out is None else check_figure_path(args.out, "--out", "the demo",
                                                          (".png", ".pdf", ".svg", ".jpg"))
    if out is not None:
        check_writable("--out", out)
    s = load_sample(args.sample)
    print(f"{s.name}: {s.disp_gt.shape[1]}x{s.disp_gt.shape[0]}, max_disp {s.max_disp}, "
          f"missing estimates count as errors")
    runs = _demo_runs(s, args)
    from tqdm.auto import tqdm

    from ..kernels import watch_compiles

    watch = watch_compiles()
    watch.write = lambda text: tqdm.write(text, file=sys.stderr)
    rows, estimates, compiled = [], {}, {}
    try:
        for name, run in (bar := tqdm(runs.items(), desc="demo", unit="method", leave=False)):
            bar.set_postfix_str(name)
            before = watch.seconds
            seconds, disp = _timed(run)
            if watch.seconds > before:      # the first call compiled kernels: time a warm second call
                compiled[name] = watch.seconds - before
                seconds, disp = _timed(run)
            m = evaluate(disp, s.disp_gt, valid=s.valid)
            estimates[name] = disp
            rows.append([name] + [f"{m[k]:.2f}" for k in ("bad1", "bad2", "bad3", "epe", "d1", "density")]
                        + [f"{seconds:.2f}"])
    finally:
        watch.write = None
    print(table(["method", "bad1 %", "bad2 %", "bad3 %", "EPE px", "D1 %", "density %", "seconds"], rows))
    if compiled:
        print(f"seconds are warm calls; the first calls also compiled Numba kernels for "
              f"{sum(compiled.values()):.0f} s ({', '.join(f'{k} {v:.0f} s' for k, v in compiled.items())}), "
              "once: they are cached on disk")
    best = PRESETS["best-classical"]
    options = ", ".join(f"{k}={v}" for k, v in {**best["cost_params"], **best["params"]}.items())
    print(f"best classical = cost {best['cost']}, method {best['method']}, {options}; "
          "best learned = best classical, then the band network's correction from SGM's costs near it; "
          "opencv-sgbm: StereoSGBM 3-way, block 5, with and without the same hole filling")
    from ..viz import plot_comparison

    fig = plot_comparison(s.left, s.disp_gt, estimates, s.max_disp, nonocc=s.nonocc, valid=s.valid,
                          zoom="auto")
    print(f"figure: {write_figure(fig, out, Path('stereo-edu-demo.png'), 80)}")
    return 0


def cmd_compare(args) -> int:
    from ..checks import check_path
    from ..compare import compare, scoreboard
    from ..viz import check_figure_path, plot_comparison

    if args.out is not None:
        check_path("--out", args.out, "a figure file name")         # Path('') would be the folder '.'
        check_writable("--out", check_figure_path(args.out, "--out", "compare"))
    sample = load_sample(args.sample)
    checkpoint = None if args.checkpoint is None else check_checkpoint_file(args.checkpoint, "--checkpoint")
    result = compare(sample, args.methods, cost=args.cost, max_disp=args.max_disp, fill=args.fill,
                     checkpoint=checkpoint)
    fig = plot_comparison(sample.left, sample.disp_gt, result["estimates"], result["max_disp"],
                          nonocc=sample.nonocc, metric=result["metrics"][0], valid=sample.valid)
    result["figure"] = write_figure(fig, None if args.out is None else Path(args.out),
                                     Path(f"stereo-edu-compare-{Path(args.sample).name}.png"), 90)
    print(f"{result['sample']}: max_disp {result['max_disp']}, missing estimates count as errors; "
          f"the benchmark's metrics: {', '.join(result['metrics'])}")
    print(scoreboard(result))
    print(f"figure: {result['figure']}")
    return 0


def cmd_list(args) -> int:
    print("methods:", ", ".join(methods()))
    print("costs:  ", ", ".join(costs()))
    print("samples:", ", ".join(sample_names()))
    return 0


def add_compare(sub) -> None:
    """``compare``: several methods on one pair, a scoreboard and a figure."""
    c = sub.add_parser("compare", help="several methods on one pair: a scoreboard and a figure")
    c.add_argument("sample", help="a sample name (stereo-edu list) or a scene folder")
    c.add_argument("--methods", required=True, metavar="LIST",
                   help="comma-separated method names, e.g. box,guided,sgm,two-stream")
    c.add_argument("--cost", help="cost of the classical methods; default ad")
    c.add_argument("--max-disp", type=int, help="default: the sample's own")
    c.add_argument("--fill", action="store_true", help="fill every method's holes alike before scoring")
    c.add_argument("--checkpoint", help="network for the two-stream rows (default: the shipped one)")
    c.add_argument("--out", help="figure path (default: stereo-edu-compare-SAMPLE.png, never overwritten)")
    c.set_defaults(run=cmd_compare)


def add_demo(sub) -> None:
    """``demo``: every method on the Motorcycle pair, with OpenCV SGBM beside."""
    d = sub.add_parser("demo", help="every method on the Motorcycle pair, with OpenCV SGBM beside")
    d.add_argument("--sample", default="motorcycle")
    d.add_argument("--cost", default="ad", help="cost of the classical rows; default ad")
    d.add_argument("--checkpoint", help="a trained network for a two-stream row")
    d.add_argument("--out", help="figure path (default: stereo-edu-demo.png, never overwritten)")
    d.set_defaults(run=cmd_demo)


def add_list(sub) -> None:
    """``list``: the method, cost and sample names."""
    ls = sub.add_parser("list", help="the method, cost and sample names")
    ls.set_defaults(run=cmd_list)
