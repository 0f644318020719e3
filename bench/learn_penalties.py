"""Learn SGM's penalties per pixel on the pool's tuning part: the guidance network of ``sgm-learned``.

    python bench/learn_penalties.py [--pool ../shared/real-train] [--seed 0] [--steps 1000]
                                    [--out runs/penalties] [--resume] [--save FILE]

The split is ``bench/tune_classical.py``'s (the same seed, by scene, a third held back), so the
network learns on the pairs that chose ``best-classical`` and never sees the held-back ones.  Each
step takes one random crop from each dataset of the tuning part (ETH3D, Middlebury 2014, KITTI),
its AD-Census cost as ``best-classical`` computes it (:data:`stereo_edu.ref.classical.fused.PIPELINE_SGM`),
runs :class:`stereo_edu.nn.network.penalties.PenaltyNet` on the left crop and SGM with the
network's penalties (adaptive P2 as in the pipeline, eight paths), and scores SGM's output by the
cross-entropy of ``softmax(-S / tau)`` at the true disparity (its two nearest integers, weighted
linearly; ``tau`` is learned beside the network).  The three datasets weigh alike.

The loss weighs a pixel 1 where ``best-classical``'s left-right check keeps it (run once on the
whole pair) and ``dropped_weight`` where the check drops it: the pipeline fills those from their
neighbours, so there SGM's answer matters less than where it is the pipeline's answer.  (Weighed
alike, the network learned to raise P2 about fivefold, which lowered winner-take-all's errors and
raised the whole pipeline's on KITTI and Middlebury: it fixed pixels that filling fixes anyway.)
The crops are wide (96 x 512) so that the horizontal paths run about as far as on a whole frame.

Every ``--every`` steps a row goes to ``history.csv`` in ``--out`` (the mean loss and winner-take-all
bad-2 of the crops since the last row, beside the same crops' loss under the hand-tuned penalties)
and ``last.pt`` is written; ``--resume`` goes on from it, to the same result as a run without a stop.
``--save`` writes the final network as a checkpoint of :func:`stereo_edu.nn.network.penalties.save`.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cli import training_arguments  # noqa: E402
from tune_classical import load_pool  # noqa: E402

from stereo_edu.checks import check_pair  # noqa: E402
from stereo_edu.nn.classical.sgm import sgm  # noqa: E402
from stereo_edu.nn.network.penalties import PenaltyNet  # noqa: E402
from stereo_edu.pipeline import BEST_CLASSICAL  # noqa: E402
from stereo_edu.ref.classical.fused import PIPELINE_SGM, ad_census_8bit, ad_census_sgm_select  # noqa: E402

#: The run: crop, steps, optimiser, and the network's width.
RECIPE = dict(crop=(96, 512), steps=1000, lr=1e-3, schedule="cosine", width=16, tau=0.3, every=50,
              dropped_weight=0.2)
COLUMNS = ("step", "seconds", "lr", "tau", "loss", "loss_hand", "bad2", "bad2_hand")


def prepare(sample, max_disp: int) -> dict:
    """A pair of the tuning part as the steps read it: cost (H, W, D), left (3, H, W), truth, and the
    pixels that ``best-classical``'s left-right check keeps (on the whole pair, as the pipeline runs)."""
    left, right = check_pair(sample.left, sample.right)
    p = PIPELINE_SGM
    cost_args = {k: p[k] for k in ("radius", "lambda_census", "lambda_ad", "outside")}
    cost = ad_census_8bit(left, right, max_disp, **cost_args)
    params = BEST_CLASSICAL["params"]
    checked = ad_census_sgm_select(left, right, max_disp, **cost_args, p1=p["p1"], p2=p["p2"],
                                   adaptive_p2=p["adaptive_p2"], lr_check=True,
                                   lr_threshold=params["lr_threshold"])
    gt = np.where(sample.valid, sample.disp_gt, np.nan).astype(np.float32)
    return {"cost": np.ascontiguousarray(cost.transpose(1, 2, 0)), "left": left.transpose(2, 0, 1).copy(),
            "gt": gt, "kept": np.isfinite(checked)}


def crop(pair: dict, size, rng: np.random.Generator):
    """A random crop (at most ``size``) with some ground truth: cost (1, D, h, w), left (1, 3, h, w), the
    truth and the pixels best-classical keeps (h, w)."""
    H, W, _ = pair["cost"].shape
    h, w = min(size[0], H), min(size[1], W)
    for _ in range(20):
        y, x = int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))
        gt = pair["gt"][y:y + h, x:x + w]
        if np.isfinite(gt).mean() > 0.2:
            break
    cost = torch.from_numpy(np.ascontiguousarray(pair["cost"][y:y + h, x:x + w])).permute(2, 0, 1)[None]
    left = torch.from_numpy(np.ascontiguousarray(pair["left"][:, y:y + h, x:x + w]))[None]
    kept = torch.from_numpy(np.ascontiguousarray(pair["kept"][y:y + h, x:x + w]))
    return cost, left, torch.from_numpy(np.ascontiguousarray(gt)), kept


def loss_of(volume: torch.Tensor, gt: torch.Tensor, log_tau: torch.Tensor, kept: torch.Tensor):
    """Cross-entropy of softmax(-S / tau) at the truth (linear between its two integers), weighted 1 where
    best-classical's check keeps the pixel and ``dropped_weight`` where the pipeline fills it; and the
    winner-take-all bad-2 (%) of the kept pixels."""
    D = volume.shape[1]
    keep = torch.isfinite(gt) & (gt >= 0) & (gt <= D - 1)
    logp = torch.log_softmax(-volume[0] / torch.exp(log_tau), dim=0)        # (D, h, w)
    g = torch.where(keep, gt, torch.zeros_like(gt))
    lo = g.floor().long().clamp(max=D - 2)
    w = g - lo
    nll = -((1 - w) * logp.gather(0, lo[None])[0] + w * logp.gather(0, (lo + 1)[None])[0])
    weight = torch.where(kept, 1.0, RECIPE["dropped_weight"]).to(nll.dtype)[keep]
    loss = (nll[keep] * weight).sum() / weight.sum()
    wta = volume[0].detach().argmin(dim=0).float()
    bad2 = float(((wta - gt).abs() > 2)[keep & kept].float().mean() * 100)
    return loss, bad2


def main() -> None:
    args = training_arguments(__doc__, RECIPE["steps"], "runs/penalties")
    history = args.out / "history.csv"
    pool = load_pool(args.pool, args.seed)
    t0 = time.perf_counter()
    data = {name: [prepare(s, md) for _, s, md in parts["tune"]] for name, parts in pool.items()}
    print(f"prepared {sum(map(len, data.values()))} pairs in {time.perf_counter() - t0:.0f} s", flush=True)

    torch.manual_seed(args.seed)
    net = PenaltyNet(RECIPE["width"])
    log_tau = torch.nn.Parameter(torch.tensor(math.log(RECIPE["tau"])))
    opt = torch.optim.Adam([*net.parameters(), log_tau], lr=RECIPE["lr"])
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, args.steps)
                                                                                  / args.steps)))
    rng = np.random.default_rng(args.seed)
    step, seconds = 0, 0.0
    last = args.out / "last.pt"
    if args.resume and last.exists():
        state = torch.load(last, weights_only=False)
        net.load_state_dict(state["net"])
        log_tau.data.copy_(state["log_tau"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        step, seconds = state["step"], state["seconds"]
        print(f"resumed at step {step}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    if not history.exists():
        with history.open("w", newline="") as f:
            csv.writer(f).writerow(COLUMNS)
    sums = np.zeros(4)
    count = 0
    s1, s2 = PIPELINE_SGM["p1"], PIPELINE_SGM["p2"]
    while step < args.steps:
        t = time.perf_counter()
        opt.zero_grad()
        for name in data:
            pair = data[name][int(rng.integers(len(data[name])))]
            cost, left, gt, kept = crop(pair, RECIPE["crop"], rng)
            factors = net(left)
            volume = sgm(cost, left, p1=s1 * factors[:, 0], p2=s2 * factors[:, 1], adaptive_p2=True)
            loss, bad2 = loss_of(volume, gt, log_tau, kept)
            (loss / len(data)).backward()
            with torch.no_grad():
                hand = sgm(cost, left, p1=s1, p2=s2, adaptive_p2=True)
                loss_hand, bad2_hand = loss_of(hand, gt, log_tau, kept)
            sums += (loss.item(), loss_hand.item(), bad2, bad2_hand)
            count += 1
        opt.step()
        sched.step()
        step += 1
        seconds += time.perf_counter() - t
        if step % RECIPE["every"] == 0 or step == args.steps:
            m = sums / count
            tau = float(torch.exp(log_tau))
            row = (step, round(seconds, 1), f"{sched.get_last_lr()[0]:.6g}", f"{tau:.4f}",
                   *(f"{v:.5f}" for v in m[:2]), *(f"{v:.3f}" for v in m[2:]))
            with history.open("a", newline="") as f:
                csv.writer(f).writerow(row)
            print(" ".join(map(str, row)), flush=True)
            sums[:] = 0
            count = 0
            tmp = last.with_suffix(".tmp")
            torch.save({"net": net.state_dict(), "log_tau": log_tau.data, "opt": opt.state_dict(),
                        "sched": sched.state_dict(), "rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state(), "step": step, "seconds": seconds,
                        "recipe": RECIPE, "width": RECIPE["width"]}, tmp)
            tmp.replace(last)
    if args.save:
        from stereo_edu.nn.network.penalties import save

        save(args.save, net, recipe={**RECIPE, "steps": args.steps, "seed": args.seed}, history=history)
        print(f"wrote {args.save}")


if __name__ == "__main__":
    main()
