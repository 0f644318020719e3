"""Memory estimates against measured peaks, and the refusal before a job that cannot fit."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu import memory, registry
from stereo_edu.cli import main


@pytest.fixture(scope="module")
def moto():
    return se.load_sample("motorcycle")


def _crop(s, h, w):
    return np.ascontiguousarray(s.left[:h, :w]), np.ascontiguousarray(s.right[:h, :w])


# sizes other than the two the table was fitted on (250x370 at 32, 500x741 at 64)
SIZES = [(200, 300, 24), (420, 640, 48)]


#: What each traced kind runs: every row of the registry measured by tracemalloc, with its probe
#: options, and the fused AD-Census + SGM pass.
TRACED = [("fused", {"method": "sgm", "cost": "ad-census"}),
          *((r.name, {"method": r.name, **r.probe}) for r in registry.rows() if r.measured == "traced")]


@pytest.mark.parametrize("kind, kw", TRACED, ids=[kind for kind, _ in TRACED])
def test_classical_estimates_are_within_30_percent_of_the_measured_peak(moto, kind, kw):
    if kind == "fused" and not se.ref.impl.available():
        pytest.skip("the fused pass needs Numba")
    for h, w, D in SIZES:
        left, right = _crop(moto, h, w)
        se.match(left[:40, :80], right[:40, :80], 8, **kw)            # compile, import, cache
        tracemalloc.start()
        try:
            se.match(left, right, D, **kw)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        estimate = memory.match_bytes(kind, h, w, D) - memory._FIXED   # NumPy's share, as traced
        assert abs(estimate - peak) <= 0.3 * peak, (kind, (h, w, D), estimate, peak)


_RSS = textwrap.dedent("""
    import sys, numpy as np, torch, stereo_edu as se
    torch.set_num_threads(2)
    h, w, D = map(int, sys.argv[1:4])
    s = se.load_sample("motorcycle")
    left, right = np.ascontiguousarray(s.left[:h, :w]), np.ascontiguousarray(s.right[:h, :w])
    se.match(left[:32, :64], right[:32, :64], 16, method="two-stream")      # load the network

    def status(key):                       # kB of /proc/self/status: VmRSS now, VmHWM the peak
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) * 1024

    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")                       # the peak so far := the size now
    base = status("VmRSS:")
    se.match(left, right, D, method="two-stream")
    print(status("VmHWM:") - base)
""")


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux's /proc/self/clear_refs")
def test_the_network_estimate_is_within_30_percent_of_the_measured_peak():
    """The growth of the peak resident size over the match, in a fresh interpreter (torch allocates
    outside tracemalloc); the peak is reset just before it."""
    for h, w, D in [(420, 640, 48), (500, 741, 64)]:
        done = subprocess.run([sys.executable, "-c", _RSS, str(h), str(w), str(D)], capture_output=True,
                              text=True, check=True)
        peak = int(done.stdout.split()[-1])
        estimate = memory.match_bytes("two-stream", h, w, D) - memory._FIXED
        assert abs(estimate - peak) <= 0.3 * peak, ((h, w, D), estimate, peak)


def test_a_match_that_cannot_fit_is_refused_before_it_starts(moto, monkeypatch):
    monkeypatch.setenv("STEREO_EDU_MEMORY", "100M")
    with pytest.raises(MemoryError, match=r"method box on a 741x500 pair at max_disp 64 needs about 256 MiB "
                                          r"and STEREO_EDU_MEMORY=100M allows 100 MiB; "
                                          r"max_disp (\d+) or less"):
        se.match(moto.left, moto.right, 64, method="box")
    fit = memory.largest_max_disp("box", 500, 741, memory.available_bytes())
    need = lambda d: memory.match_bytes("box", 500, 741, d)  # noqa: E731
    assert need(fit) <= 100 * 2**20 < need(fit + 1)
    assert se.match(moto.left, moto.right, fit, method="box").shape == (500, 741)   # what it offers fits
    with pytest.raises(MemoryError, match=r"method two-stream .* needs about 5\d\d MiB"):
        se.match(moto.left, moto.right, 64, method="two-stream")


def test_a_3000x4000_pair_at_256_is_refused_on_a_24_gib_machine(monkeypatch):
    """A phone-camera pair at 256 disparities: the volumes alone are 11.4 GiB each."""
    monkeypatch.setenv("STEREO_EDU_MEMORY", "24G")
    big = np.zeros((3000, 4000, 3), np.uint8)
    with pytest.raises(MemoryError, match=r"sgm on a 4000x3000 pair at max_disp 256 needs about \d+\.\d GiB"):
        se.match(big, big, 256, method="sgm")


def test_the_cli_refuses_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("STEREO_EDU_MEMORY", "64M")
    for argv in (["match", "motorcycle", "--method", "guided", "-o", str(tmp_path / "d.pfm")],
                 ["eval", "motorcycle", "--method", "guided"],
                 ["train", "--out", str(tmp_path / "run"), "--steps", "1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "needs about" in err, err
        assert "STEREO_EDU_MEMORY=64M allows 64 MiB" in err, err
    assert not (tmp_path / "d.pfm").exists() and not (tmp_path / "run").exists()


def test_train_estimate(monkeypatch):
    from stereo_edu.train import TrainConfig, train

    need = memory.train_bytes((128, 256), 2, 64)
    assert 1.0 * 2**30 < need < 1.4 * 2**30          # 62 volumes of 2 x 64 x 128 x 256 floats, and 234 MiB
    assert memory.train_bytes((128, 256), 2, 64, features=16) > need
    monkeypatch.setenv("STEREO_EDU_MEMORY", "1G")
    with pytest.raises(MemoryError, match=r"2 crop\(s\) of 128x256 at max_disp 64 with F = 8 .* a smaller "
                                          r"--crop, --batch or --max-disp would fit"):
        train(TrainConfig(crop=(128, 256), steps=1), "unused-folder", progress=False)


@pytest.mark.parametrize("text, expect", [("4G", 4 * 2**30), ("512M", 512 * 2**20), ("1000", 1000),
                                          ("1.5GiB", int(1.5 * 2**30))])
def test_the_budget_variable(monkeypatch, text, expect):
    monkeypatch.setenv("STEREO_EDU_MEMORY", text)
    assert memory.available_bytes() == expect


def test_a_bad_budget_variable_is_named(monkeypatch):
    monkeypatch.setenv("STEREO_EDU_MEMORY", "lots")
    with pytest.raises(ValueError, match="STEREO_EDU_MEMORY must be a size such as 4G, 512M or 1000000, "
                                         "got 'lots'"):
        memory.available_bytes()


def test_the_machine_reports_some_memory(monkeypatch):
    monkeypatch.delenv("STEREO_EDU_MEMORY", raising=False)
    assert memory.available_bytes() > 2**20


def test_a_budget_of_nothing_names_the_variable(moto, monkeypatch):
    monkeypatch.setenv("STEREO_EDU_MEMORY", "0")
    with pytest.raises(MemoryError, match=r"needs about \d+ MiB and STEREO_EDU_MEMORY=0 allows 0 MiB"):
        se.match(moto.left, moto.right, 16, method="box")
