"""Candidates for the default network, side by side on the held-out synthetic pairs and the bundled pairs.

    python bench/default_network.py --json data/checkpoints/default_network.json CKPT [CKPT ...]

Each checkpoint runs as ``se.match(method="two-stream", checkpoint=CKPT)`` on the four bundled pairs
(``data/samples/``) and scikit-image's full-size Motorcycle, each scored by its benchmark's measure
(Middlebury bad-2, KITTI D1, over every pixel with ground truth), and by
:func:`stereo_edu.train.validate` on the 16 held-out synthetic pairs, the measure by which the
project chooses a run's saved step and a blend's alpha.  OpenCV SGBM + fill and ``best-classical``
are scored beside them in the same run.  The bundled pairs choose nothing: they are reported.

The file records each checkpoint's name and SHA-256, so that ``tests/test_shipped.py`` can hold
the rows of the shipped files to the files themselves (and re-score one pair).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

#: The pairs scored: (sample name of ``se.load_sample``, heading, measure).
PAIRS = (("middlebury2014-motorcycle-q", "MiddEval3 Motorcycle Q", "bad2"),
         ("kitti2012-000000", "KITTI 2012 000000_10", "d1"),
         ("kitti2015-000046", "KITTI 2015 000046_10", "d1"),
         ("middlebury2001-tsukuba", "Middlebury 2001 Tsukuba", "bad2"),
         ("motorcycle", "Motorcycle (scikit-image, full size)", "bad2"))
#: The peers scored beside the checkpoints: (row name, se.match options).
PEERS = (("opencv-sgbm --fill", {"method": "opencv-sgbm", "fill": True}),
         ("best-classical", {"method": "best-classical"}))


def score(options: dict, samples: dict) -> tuple[dict, dict]:
    """``(scores, seconds)`` of one method on every pair, keyed by sample name."""
    import stereo_edu as se

    scores, seconds = {}, {}
    for name, _, measure in PAIRS:
        s = samples[name]
        t = time.perf_counter()
        disp = se.match(s.left, s.right, s.max_disp, **options)
        seconds[name] = round(time.perf_counter() - t, 3)
        scores[name] = float(se.evaluate(disp, s.disp_gt, valid=s.valid)[measure])
    return scores, seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help="two-stream checkpoints to score")
    p.add_argument("--json", type=Path, help="write the rows here (an existing file only with --force)")
    p.add_argument("--force", action="store_true", help="replace the --json file")
    args = p.parse_args()
    if args.json is not None and args.json.exists() and not args.force:
        raise SystemExit(f"--json {args.json} exists; add --force to replace it")
    for path in args.checkpoints:
        if not path.is_file():
            raise SystemExit(f"checkpoint {path} is not a file")

    import torch

    import stereo_edu as se
    from stereo_edu.nn.network.model import load_checkpoint
    from stereo_edu.train import TrainConfig, validate, validation_pairs

    samples = {name: se.load_sample(name) for name, _, _ in PAIRS}
    rows, pairs = [], None
    for path in args.checkpoints:
        model, ckpt = load_checkpoint(path)
        if pairs is None:                             # one set for every run (validation_pairs)
            pairs = validation_pairs(TrainConfig.from_dict(ckpt["extra"]["train"]))
        synthetic = validate(model, pairs)
        scores, seconds = score({"method": "two-stream", "checkpoint": path}, samples)
        extra = ckpt["extra"]
        row = {"name": path.name, "path": path.as_posix(),
               "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
               "step": extra.get("step"), "steps": extra["train"]["steps"],
               "init": (extra.get("init") or {}).get("sha256"),
               "synthetic_epe": synthetic["epe"], "synthetic_bad2": synthetic["bad2"],
               "scores": scores, "seconds": seconds}
        if extra.get("interpolation"):                   # a blend: its parents and its choice of alpha
            record = extra["interpolation"]
            row["interpolation"] = {
                "alpha": record["alpha"], "rule": record["rule"],
                **{key: {"sha256": record[key]["sha256"], "step": record[key]["step"]}
                   for key in ("parent", "child")},
                "scores": [{k: r[k] for k in ("alpha", "epe", "bad2")} for r in record["scores"]]}
        rows.append(row)
        print(f"{path.name}: synthetic EPE {synthetic['epe']:.3f} px, "
              + ", ".join(f"{n} {v:.2f}" for n, v in scores.items()), flush=True)
    for name, options in PEERS:
        scores, seconds = score(options, samples)
        rows.append({"name": name, "scores": scores, "seconds": seconds})
        print(f"{name}: " + ", ".join(f"{n} {v:.2f}" for n, v in scores.items()), flush=True)
    if args.json is not None:
        command = ("python bench/default_network.py --json " + args.json.as_posix() + " "
                   + " ".join(p.as_posix() for p in args.checkpoints))
        data = {"command": command, "threads": torch.get_num_threads(), "val_pairs": len(pairs),
                "pairs": [{"sample": n, "heading": h, "measure": m} for n, h, m in PAIRS], "rows": rows}
        args.json.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()
