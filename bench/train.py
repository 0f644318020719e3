"""Speed of one training step of StereoNet, fp32 vs bf16, against a conv3d roofline measured in the same run.

    python bench/train.py [--repeat N]

A step is what ``stereo_edu.train`` does: forward, the L1 loss, backward and an Adam update, on a
batch of one 128x256 pair at D = 64, for the paper's F = 32 with our G = 8 (the paper gives no G) and
for the shipped F = 8, G = 4.  Its FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` over the
forward and backward (convolutions and matrix products; the element-wise work is left out), and
the roofline is the forward + backward rate of a 64 -> 64, 3x3x3 conv3d in the same precision.
"""

from __future__ import annotations

import argparse
import contextlib

import torch
from _timing import median_seconds
from deep import conv3d_rate
from torch.utils.flop_counter import FlopCounterMode

from stereo_edu.nn.disparity import disparity_loss
from stereo_edu.nn.model import ModelConfig, StereoNet

SIZE, MAX_DISP = (128, 256), 64
CONFIGS = {"paper F=32 G=8": ModelConfig(features=32, proposals=8, max_disp=MAX_DISP),
           "shipped F=8 G=4": ModelConfig(features=8, proposals=4, max_disp=MAX_DISP)}


def step_fn(config: ModelConfig, bf16: bool):
    torch.manual_seed(0)
    net = StereoNet(config).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    left, right = torch.rand(2, 1, 3, *SIZE).unbind(0)
    gt = torch.rand(1, *SIZE) * (MAX_DISP - 1)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    def step():
        with autocast:
            disp = net(left, right)
        loss = disparity_loss(disp.float(), gt, MAX_DISP)
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step, net, (left, right, gt, autocast)


def step_flops(config: ModelConfig) -> float:
    step, *_ = step_fn(config, bf16=False)
    counter = FlopCounterMode(display=False)
    with counter:
        step()
    return counter.get_total_flops()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; batch 1, "
          f"{SIZE[0]}x{SIZE[1]}, D = {MAX_DISP}; median of {args.repeat} steps after a warm-up")
    roof = {bf16: conv3d_rate(args.repeat, backward=True, channels_last=bf16, bf16=bf16)
            for bf16 in (False, True)}
    print(f"roofline: conv3d 64->64 forward + backward {roof[False]:.0f} GFLOP/s fp32 (NCDHW), "
          f"{roof[True]:.0f} GFLOP/s bf16 (channels_last_3d)")
    print(f"{'network':18s} {'params':>9s} {'GFLOP/step':>11s} {'precision':>9s} {'s/step':>7s} "
          f"{'GFLOP/s':>8s} {'% roofline':>10s}")
    for name, config in CONFIGS.items():
        flop = step_flops(config)
        params = sum(p.numel() for p in StereoNet(config).parameters())
        for bf16 in (False, True):
            step, *_ = step_fn(config, bf16)
            seconds = median_seconds(step, args.repeat)
            rate = flop / seconds / 1e9
            print(f"{name:18s} {params:9,d} {flop / 1e9:11.1f} {'bf16' if bf16 else 'fp32':>9s} "
                  f"{seconds:7.2f} {rate:8.0f} {100 * rate / roof[bf16]:9.0f} %")


if __name__ == "__main__":
    main()
