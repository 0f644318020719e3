"""Train best-learned's band network on the pool's tuning part: a learned look at SGM's costs near the answer.

    python bench/learn_band.py [--pool ../shared/real-train] [--seed 0] [--steps 3000]
                               [--out runs/band] [--resume] [--save FILE]

The split is ``bench/tune_classical.py``'s (the same seed, by scene, a third held back), so the
network learns on the pairs that chose ``best-classical`` and never sees the held-back ones.  Each
pair of the tuning part is run once through ``best-classical``
(:func:`stereo_edu.pipeline.best_classical_band`: its answer, its filled pixels and SGM's costs at
the seven disparities nearest the answer), and :func:`stereo_edu.ref.network.band.features` turns
that into the network's input, as ``best-learned`` does at run time.

Each step takes one random crop (``RECIPE["crop"]``) from each dataset (ETH3D, Middlebury 2014,
KITTI), runs :class:`stereo_edu.nn.network.band.BandNet` on it and scores the corrected answer by
its absolute error at the pixels with ground truth, capped at ``RECIPE["cap"]`` pixels (a pixel
that far off is a wrong match, which a correction of at most 1.5 px cannot mend, and it should not
pull the others) and divided by the dataset's threshold (1 px for ETH3D, 2 for Middlebury, 3 for
KITTI), so that each dataset weighs by its own metric.  A crop's position depends on the seed and
the step alone, so a resumed run takes the same crops as one without a stop.

Every ``--every`` steps a row goes to ``history.csv`` in ``--out`` (the mean loss of the steps since
the last row, beside the same crops' loss without correction, i.e. ``best-classical``'s) and
``last.pt`` is written; ``--resume`` goes on from it.  ``--save`` writes the final network as a
checkpoint of :func:`stereo_edu.nn.network.band.save`.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cli import training_arguments  # noqa: E402
from tune_classical import DATASETS, load_pool  # noqa: E402

from stereo_edu.nn.network.band import BandNet, save  # noqa: E402
from stereo_edu.pipeline import best_classical_band  # noqa: E402
from stereo_edu.ref.network.band import features  # noqa: E402

#: The run: steps, crop, optimiser, the loss's cap and the network's width.
RECIPE = dict(steps=3000, crop=(128, 320), lr=1e-3, schedule="cosine", width=16, cap=3.0, every=100)
#: The pixel error each dataset's metric counts as wrong; the loss divides by it.
THRESHOLD = {"bad1": 1.0, "bad2": 2.0, "d1": 3.0}
COLUMNS = ("step", "seconds", "lr", "loss", "loss_before")


def prepare(sample, max_disp: int) -> dict:
    """A pair of the tuning part as the steps read it: the features, best-classical's answer and the truth."""
    parts = best_classical_band(sample.left, sample.right, max_disp)
    gt = np.where(sample.valid, sample.disp_gt, np.nan).astype(np.float32)
    return {"x": features(parts["disp"], parts["holes"], parts["band"], parts["left"]), "disp": parts["disp"],
            "gt": gt}


def crop(pair: dict, size, rng: np.random.Generator):
    """A random crop (at most ``size``): features (1, C, h, w), answer and truth (h, w) as tensors."""
    H, W = pair["disp"].shape
    h, w = min(size[0], H), min(size[1], W)
    y, x = int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))
    cut = (slice(y, y + h), slice(x, x + w))
    return (torch.from_numpy(np.ascontiguousarray(pair["x"][:, cut[0], cut[1]]))[None],
            torch.from_numpy(np.ascontiguousarray(pair["disp"][cut])),
            torch.from_numpy(np.ascontiguousarray(pair["gt"][cut])))


def step_loss(net: BandNet, batch: list, seed: int, step: int) -> tuple[torch.Tensor, float]:
    """The step's loss over one crop of each dataset, and the same crops' loss without correction."""
    rng = np.random.default_rng([seed, step])
    loss, before = torch.zeros(()), 0.0
    for metric, pairs in batch:
        pair = pairs[int(rng.integers(0, len(pairs)))]
        x, disp, gt = crop(pair, RECIPE["crop"], rng)
        known = torch.isfinite(gt)
        if known.sum() < 50:
            continue
        err = (disp + net(x)[0] - gt)[known].abs()
        loss = loss + err.clamp(max=RECIPE["cap"]).mean() / THRESHOLD[metric]
        before += float((disp - gt)[known].abs().clamp(max=RECIPE["cap"]).mean()) / THRESHOLD[metric]
    return loss, before


def main() -> None:
    args = training_arguments(__doc__, RECIPE["steps"], "runs/band")
    history = args.out / "history.csv"
    pool = load_pool(args.pool, args.seed)
    torch.manual_seed(args.seed)
    batch = [(DATASETS[d][1], [prepare(s, md) for _, s, md in parts["tune"]]) for d, parts in pool.items()]
    print("prepared", ", ".join(f"{len(pairs)} {metric}" for metric, pairs in batch), flush=True)
    net = BandNet(RECIPE["width"])
    opt = torch.optim.Adam(net.parameters(), lr=RECIPE["lr"])
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.steps)
    start, seconds = 0, 0.0
    if args.resume and (args.out / "last.pt").exists():
        state = torch.load(args.out / "last.pt", weights_only=True)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        start, seconds = int(state["step"]), float(state["seconds"])
    args.out.mkdir(parents=True, exist_ok=True)
    if not history.exists():
        history.write_text(",".join(COLUMNS) + "\n")
    rows, t = [], time.perf_counter()
    for step in range(start, args.steps):
        loss, before = step_loss(net, batch, args.seed, step)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        rows.append((float(loss.detach()), before))
        if (step + 1) % RECIPE["every"] == 0 or step + 1 == args.steps:
            seconds += time.perf_counter() - t
            t = time.perf_counter()
            mean = np.mean(rows, axis=0)
            with history.open("a", newline="") as f:
                csv.writer(f).writerow([step + 1, f"{seconds:.1f}", f"{sched.get_last_lr()[0]:.3g}",
                                        f"{mean[0]:.5f}", f"{mean[1]:.5f}"])
            rows = []
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                        "step": step + 1, "seconds": seconds}, args.out / "last.tmp")
            (args.out / "last.tmp").replace(args.out / "last.pt")
            print(f"step {step + 1}: loss {mean[0]:.4f} (best-classical {mean[1]:.4f}), {seconds:.0f} s",
                  flush=True)
    if args.save:
        save(args.save, net, recipe={**RECIPE, "steps": args.steps, "seed": args.seed}, history=history)
        print(f"wrote {args.save}")


if __name__ == "__main__":
    main()
