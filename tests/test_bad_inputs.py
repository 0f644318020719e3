"""Bad inputs, table by table: through the command (a fresh process each: exit status 2, one line,
the argument or file named, the user's files intact) and through the API (our own ValueError or
MemoryError, never one from deep inside NumPy or torch)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import stereo_edu as se
from tests.helpers import CALIB


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A folder of the user's files: a pair, a pair of another size, a broken image, a calibration with
    a negative baseline, a checkpoint with NaN weights, an empty folder, an unrelated text file."""
    d = tmp_path_factory.mktemp("user")
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (40, 64, 3), dtype=np.uint8)
    Image.fromarray(image).save(d / "left.png")
    Image.fromarray(np.roll(image, -3, axis=1)).save(d / "right.png")
    Image.fromarray(image[:30]).save(d / "short.png")
    (d / "broken.png").write_bytes((d / "left.png").read_bytes()[:60])
    (d / "calib.txt").write_text(CALIB.replace("baseline=193.001", "baseline=-1")
                                 .replace("width=741", "width=64").replace("height=497", "height=40"))
    (d / "notes.txt").write_text("my notes\n")
    (d / "empty").mkdir()
    from stereo_edu.learned import SYNTHETIC_CHECKPOINT
    if SYNTHETIC_CHECKPOINT.is_file():
        ckpt = torch.load(SYNTHETIC_CHECKPOINT, weights_only=True)
        key = next(iter(ckpt["model"]))
        ckpt["model"][key] = torch.full_like(ckpt["model"][key], float("inf"))
        torch.save(ckpt, d / "inf.pt")
    return d


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir() if p.is_file()}


CLI = [  # (argv with {d} for the user's folder, what the one line must say)
    ("match {d}/left.png {d}/short.png --max-disp 8 -o {d}/o.pfm", "left and right must have the same shape"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/left.png --force", "left.png"),
    ("match {d}/left.png {d}/right.png --max-disp 0 -o {d}/o.pfm", "max_disp must be in 1..64"),
    ("match {d}/left.png {d}/right.png --max-disp 65 -o {d}/o.pfm", "max_disp must be in 1..64"),
    ("match {d}/left.png {d}/right.png --max-disp eight -o {d}/o.pfm", "--max-disp: invalid int value"),
    ("match {d}/broken.png {d}/right.png --max-disp 8 -o {d}/o.pfm", "broken.png: not a readable image"),
    ("match {d}/empty {d}/right.png --max-disp 8 -o {d}/o.pfm", "empty"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.txt", "the suffix picks the format"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.pfm --calib {d}/calib.txt --ply {d}/c.ply",
     "baseline must be > 0"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.pfm --method sgm -p adaptive_p2=maybe",
     "adaptive_p2 must be True or False, got 'maybe'"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.pfm --method box -p radius=-3", "radius"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.pfm --method mean", "method"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.pfm --method two-stream --checkpoint {d}/inf.pt",
     "inf.pt: the weights hold NaN or infinite values"),
    ("match {d}/left.png {d}/right.png --max-disp 8 -o {d}/o.pfm --method two-stream --checkpoint "
     "{d}/notes.txt", "notes.txt"),
    ("eval {d}/empty --method box", "no stereo pairs with ground truth here"),
    ("eval {d}/left.png --method box", "left.png is a file; eval takes a sample name"),
    ("train --out {d}/run --crop 10x10 --steps 1", "crop"),
    ("train --out {d}/run --device cuda:7 --steps 1", "cuda"),
    ("interpolate {d}/nothing.pt {d}/inf.pt --alpha 0.5 -o {d}/x.pt", "nothing.pt"),
    ("download middlebury1999 --dest {d}/ds", "unknown dataset 'middlebury1999'"),
]


@pytest.mark.parametrize("argv, says", CLI, ids=[f"{i}-{a.split()[0]}" for i, (a, _) in enumerate(CLI)])
def test_the_command_refuses_in_one_line(files, argv, says):
    if "inf.pt" in argv and not (files / "inf.pt").is_file():
        pytest.skip("no shipped checkpoint to damage")
    before = _digests(files)
    done = subprocess.run([sys.executable, "-m", "stereo_edu", *argv.format(d=files).split()],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert says in lines[0], lines[0]
    assert _digests(files) == before                                 # nothing of the user's changed
    assert not (files / "o.pfm").exists() and not (files / "run").exists()


def test_the_command_refuses_what_memory_cannot_hold(files):
    before = _digests(files)
    done = subprocess.run([sys.executable, "-m", "stereo_edu", "match", str(files / "left.png"),
                           str(files / "right.png"), "--max-disp", "64", "-o", str(files / "o.pfm"),
                           "--method", "guided"], capture_output=True, text=True,
                          env={**os.environ, "STEREO_EDU_MEMORY": "8M"}, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "method guided on a 64x40 pair at max_disp 64 needs about" in done.stderr
    assert _digests(files) == before


L8 = np.zeros((12, 20, 3), np.uint8)
API = [  # (keyword arguments of se.match over the left/right below, what the ValueError must say)
    (dict(right=L8[:10]), "must have the same shape, got left (12, 20, 3) and right (10, 20, 3)"),
    (dict(left=np.full((12, 20), np.nan, np.float32), right=np.zeros((12, 20), np.float32)),
     "left holds NaN or infinite values"),
    (dict(left=np.full((12, 20), 2.0), right=np.zeros((12, 20))), "expected [0, 1]"),
    (dict(left=L8.astype(np.int32), right=L8.astype(np.int32)), "must be uint8, uint16 or float"),
    (dict(left=L8[..., :2], right=L8[..., :2]), "must have shape (H, W) or (H, W, 3)"),
    (dict(max_disp=2.5), "max_disp must be a positive integer"),
    (dict(max_disp=21), "max_disp must be in 1..20"),
    (dict(method=["box"]), "method"),
    (dict(subpixel="no"), "subpixel must be True, False or one of 'parabola', 'equiangular', got 'no'"),
    (dict(subpixel=1), "subpixel must be True, False or one of"),
    (dict(lr_threshold=-1), "lr_threshold must be a number >= 0 (pixels), got -1"),
    (dict(lr_threshold=float("nan")), "lr_threshold must be a number >= 0"),
    (dict(median_radius=2.5), "median_radius must be a window radius in pixels >= 0, got 2.5"),
    (dict(method="cross-sgm", cost="ad-census", p2=-1.0), "p2"),
    (dict(method="sgm", adaptive_p2="no"), "adaptive_p2 must be True or False, got 'no'"),
    (dict(method="sgm", cost="ad-census", adaptive_p2="no"), "adaptive_p2 must be True or False"),
    (dict(method="box", radius=2.5), "radius"),
    (dict(speckles=-5), "speckles must be a patch size in pixels >= 0"),
    (dict(method="two-stream", checkpoint=123), "checkpoint"),
    (dict(method="box", cost="zncc", cost_params={"radius": 0}), "radius"),
]


@pytest.mark.parametrize("kw, says", API, ids=[str(i) for i in range(len(API))])
def test_the_api_names_the_argument(kw, says):
    kw = {"left": L8, "right": L8, "max_disp": 8, **kw}
    left, right, max_disp = kw.pop("left"), kw.pop("right"), kw.pop("max_disp")
    with pytest.raises(ValueError) as err:
        se.match(left, right, max_disp, **kw)
    assert says in str(err.value), str(err.value)
    assert not any(frame.filename.startswith((np.__path__[0], torch.__path__[0]))
                   for frame in __import__("traceback").extract_tb(err.value.__traceback__)[-1:])
