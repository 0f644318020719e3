"""Argument handling shared by the benchmark scripts: outputs that are never overwritten, the JSON
they write, and the arguments of the training runs (``learn_band.py``, ``learn_penalties.py``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def refuse_existing(path: Path | None, flag: str) -> None:
    """Stop (SystemExit) before any work where the output ``path`` of ``flag`` exists already."""
    if path is not None and Path(path).exists():
        raise SystemExit(f"{path} exists: give another {flag} path or remove it")


def write_json(path: Path, data) -> None:
    """``data`` as indented JSON at ``path`` (its folder made), and say so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {path}")


def training_arguments(doc: str, steps: int, out: str) -> argparse.Namespace:
    """The command line of a training run on the pool: ``--pool --seed --steps --out --resume --save``.

    A run folder that holds a ``history.csv`` is refused unless ``--resume`` is given, and an
    existing ``--save`` file always is.
    """
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--pool", default="../shared/real-train", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--out", default=out, type=Path)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--save", type=Path, help="write the final network here (refused if it exists)")
    args = p.parse_args()
    refuse_existing(args.save, "--save")
    if (args.out / "history.csv").exists() and not args.resume:
        raise SystemExit(f"{args.out} holds a run: --resume it or give another --out")
    return args
