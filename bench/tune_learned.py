"""Train the learned windows on SGM's volume on the pool's tuning part, and score them on its held-back part.

    python bench/tune_learned.py [--pool ../shared/real-train] [--seed 0] [--out runs/sgm_windows]
                                 [--checkpoint FILE | --penalties FILE | --band FILE] [--json OUT]

The split is ``bench/tune_classical.py``'s (the same seed, by scene, a third held back), so the
learned pipeline is chosen and trained on the pairs that chose ``best-classical`` and judged on the
pairs neither saw.  The tuning part is laid out as symbolic links in a temporary folder (the
ETH3D and Middlebury scenes, the KITTI frames file by file), and ``stereo_edu.train`` reads it as
three folders, each an equal share of the real crops: ETH3D, Middlebury 2014, KITTI 2015.

1. **training** (skipped with ``--checkpoint``): :data:`RECIPE`, into ``--out``; the network is the
   run's ``best.pt`` (the lowest held-out synthetic EPE).
2. **scoring**: on both parts, each dataset by its benchmark's metric over every pixel with ground
   truth, the learned pipeline (``sgm+two-stream`` with the left-right check on its own volume,
   then speckles and filling: ``stereo_edu.pipeline.learned_pipeline``), ``best-classical`` and
   OpenCV's SGBM + fill, with the ratios of the first two to the third.

``--penalties FILE`` scores ``sgm-learned`` instead (``best-classical`` with SGM's penalties set per
pixel by the network in FILE, :func:`stereo_edu.pipeline.sgm_learned`), which
``bench/learn_penalties.py`` trains on the same tuning part.  ``--band FILE`` scores ``best-learned``
(``best-classical``, then the band network in FILE, :func:`stereo_edu.pipeline.best_learned`), which
``bench/learn_band.py`` trains on the same tuning part.

``--json`` writes the split, the recipe and every score (refused if the file exists).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cli import refuse_existing, write_json  # noqa: E402
from tune_classical import DATASETS, SGBM, load_pool, ratios, run  # noqa: E402

import stereo_edu as se  # noqa: E402
from stereo_edu.pipeline import learned_pipeline  # noqa: E402
from stereo_edu.train import TrainConfig, train  # noqa: E402

#: The training run: the guidance stream (width 32) over SGM's volume itself (``box:0``), boxes and
#: guided filters of it, on the ``ad-census+sgm`` cost; real crops of the tuning part and synthetic pairs
#: half and half; the choice loss (:func:`stereo_edu.ref.network.windows.choice_loss`: the pipeline reads the
#: winner, and the guidance must learn which window's winner to trust).
RECIPE = dict(steps=800, batch=4, crop=(128, 256), max_disp=64, cost="ad-census+sgm",
              aggregation="two-stream", fusion="sum", proposal_stream="windows", guidance_width=32,
              windows=("box:0", "box:1", "box:2", "box:4", "box:8", "guided:4", "guided:9"),
              soft_argmin_radius=2, loss="choice", optimizer="adam", lr=1e-3, schedule="cosine",
              val_every=200)


def tuning_view(pool_dir: Path, split: dict, dest: Path) -> list[str]:
    """The tuning part of the pool as symbolic links under ``dest``: a folder per dataset, for ``--real``."""
    folders = []
    for dataset, sub in (("eth3d", "eth3d"), ("middlebury", "middlebury2014")):
        if dataset not in split:
            continue
        (dest / sub).mkdir(parents=True)
        for name in split[dataset]["tune"]:
            (dest / sub / name).symlink_to((pool_dir / sub / name).resolve())
        folders.append(str(dest / sub))
    frames = [n.split("/")[1] for n in split.get("kitti", {}).get("tune", []) if n.startswith("kitti2015/")]
    if frames:
        source = pool_dir / "kitti2015" / "training"
        for layer in source.iterdir():
            (dest / "kitti2015" / "training" / layer.name).mkdir(parents=True)
            for f in layer.iterdir():
                if f.stem in frames:
                    (dest / "kitti2015" / "training" / layer.name / f.name).symlink_to(f.resolve())
        folders.append(str(dest / "kitti2015" / "training"))
    return folders


def score(pool: dict, part: str, checkpoint: Path, learned_method: str | None = None) -> dict:
    """Per dataset and method: the mean metric, the summed seconds and the per-pair values.

    "learned" is the windows' pipeline of ``checkpoint``, or ``learned_method`` (``"sgm-learned"``,
    ``"best-learned"``) with it.
    """
    if learned_method:
        def learned(s, md):
            return se.match(s.left, s.right, md, method=learned_method, checkpoint=checkpoint)
    else:
        def learned(s, md):
            return learned_pipeline(s.left, s.right, md, checkpoint=checkpoint)
    methods = {"learned": learned,
               "best-classical": lambda s, md: se.match(s.left, s.right, md, method="best-classical"),
               "sgbm-fill": lambda s, md: run(SGBM, s, md)[0]}
    out = {m: {} for m in methods}
    for dataset, parts in pool.items():
        metric = DATASETS[dataset][1]
        for method, fn in methods.items():
            values, seconds = [], 0.0
            for _, s, max_disp in parts[part]:
                t = time.perf_counter()
                disp = fn(s, max_disp)
                seconds += time.perf_counter() - t
                values.append(se.evaluate(disp, s.disp_gt, valid=s.valid)[metric])
            out[method][dataset] = {metric: float(np.mean(values)), "seconds": seconds, "per_pair": values}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pool", default="../shared/real-train", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sgm_windows", type=Path, help="the training run's folder")
    p.add_argument("--checkpoint", type=Path, help="score this network instead of training one")
    p.add_argument("--penalties", type=Path, help="score sgm-learned with this penalty network instead")
    p.add_argument("--band", type=Path, help="score best-learned with this band network instead")
    p.add_argument("--json", type=Path, help="write the scores here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.json, "--json")
    pool = load_pool(args.pool, args.seed)
    split = {d: {k: [n for n, _, _ in v] for k, v in parts.items()} for d, parts in pool.items()}
    given = [(flag, v) for flag, v in (("--checkpoint", args.checkpoint), ("--penalties", args.penalties),
                                       ("--band", args.band)) if v is not None]
    if len(given) > 1:
        raise SystemExit("give one of --checkpoint (the windows), --penalties (sgm-learned) and --band "
                         f"(best-learned), not {' and '.join(f for f, _ in given)}")
    checkpoint = given[0][1] if given else None
    method = {"--penalties": "sgm-learned", "--band": "best-learned"}.get(given[0][0]) if given else None
    if checkpoint is None:
        with tempfile.TemporaryDirectory() as tmp:
            real = tuning_view(args.pool, split, Path(tmp))
            cfg = TrainConfig(**RECIPE, seed=args.seed, real=tuple(real))
            train(cfg, args.out)
        checkpoint = args.out / "best.pt"
    recipe = RECIPE
    if method == "sgm-learned":
        from stereo_edu.nn.network.penalties import load

        recipe = load(args.penalties)[1]["recipe"]
    elif method == "best-learned":
        from stereo_edu.nn.network.band import load

        recipe = load(args.band)[1]["recipe"]
    command = f" {given[0][0]} {given[0][1]}" if given else f" --seed {args.seed}"
    report = {"command": "python bench/tune_learned.py" + command, "recipe": recipe, "split": split}
    for part in ("tune", "held"):
        scores = score(pool, part, checkpoint, learned_method=method)
        base = scores["sgbm-fill"]
        report[part] = {m: {"scores": v, "ratio": ratios(v, base)} for m, v in scores.items()}
        print(f"{part}:")
        for m, v in report[part].items():
            print(f"  {m:15s} " + " ".join(f"{d} {v['scores'][d][DATASETS[d][1]]:.2f} ({v['ratio'][d]:.3f})"
                                           for d in v["scores"]), flush=True)
    if args.json:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
