"""The checkpoints shipped in data/checkpoints: safe to load, and better than the classical baselines."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

import stereo_edu as se
from stereo_edu.learned import (
    AD_CENSUS_CHECKPOINT,
    CENSUS_CHECKPOINT,
    CENSUS_PAPER_CHECKPOINT,
    DEFAULT_CHECKPOINT,
    FINETUNED_CHECKPOINT,
    LONG_CHECKPOINT,
    LONG_FINETUNED_CHECKPOINT,
    MAX_CHECKPOINT,
    NONE_CHECKPOINT,
    SYNTHETIC_CHECKPOINT,
    WISE_CHECKPOINT,
)
from stereo_edu.nn.network.model import load_checkpoint
from stereo_edu.pipeline import BEST_LEARNED
from stereo_edu.train import TrainConfig, interpolate_weights, validate, validation_pairs

SHIPPED = {"two-stream": DEFAULT_CHECKPOINT, "long": LONG_CHECKPOINT,
           "long-fine-tuned": LONG_FINETUNED_CHECKPOINT,
           "wise": WISE_CHECKPOINT, "fine-tuned": FINETUNED_CHECKPOINT, "synthetic": SYNTHETIC_CHECKPOINT,
           "census": CENSUS_CHECKPOINT, "ad-census": AD_CENSUS_CHECKPOINT,
           "census-paper": CENSUS_PAPER_CHECKPOINT, "max": MAX_CHECKPOINT, "none": NONE_CHECKPOINT}
#: The checkpoints trained on synthetic pairs only; the others also on ../shared/real-train.
SYNTHETIC_ONLY = {"synthetic", "long", "census-paper", "max", "none"}
pytestmark = pytest.mark.skipif(not all(p.is_file() for p in SHIPPED.values()),
                                reason="no shipped checkpoints in this checkout")


@pytest.fixture(scope="module")
def moto():
    return se.load_sample("motorcycle")


@pytest.fixture(scope="module")
def box_bad2(moto):
    return se.evaluate(se.match(moto.left, moto.right, moto.max_disp, method="box"), moto.disp_gt,
                       valid=moto.valid)["bad2"]


def _bad2(moto, max_disp=None, **kw) -> float:
    disp = se.match(moto.left, moto.right, max_disp or moto.max_disp, **kw)
    return se.evaluate(disp, moto.disp_gt, valid=moto.valid)["bad2"]


@pytest.mark.parametrize("name, path", SHIPPED.items(), ids=SHIPPED.keys())
def test_shipped_checkpoints_are_small_model_files_read_with_weights_only(name, path, monkeypatch):
    assert path.stat().st_size < 5e6
    calls = []
    real = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **kw: calls.append(kw) or real(*a, **kw))
    model, ckpt = load_checkpoint(path)
    assert calls and all(kw.get("weights_only") is True for kw in calls)
    assert "optimizer" not in ckpt and not model.training
    train = ckpt["extra"]["train"]
    if name in SYNTHETIC_ONLY:
        assert train["real"] is None                                                 # synthetic data only
    else:                                 # the training pool, never the evaluation samples
        folders = [train["real"]] if isinstance(train["real"], str) else train["real"]
        assert all("/real-train" in f and "stereo-samples" not in f for f in folders), folders
    if "interpolation" not in ckpt["extra"]:            # a blend of two files: see below
        step, history = ckpt["extra"]["step"], json.loads(ckpt["extra"]["history"])
        assert history[-1]["step"] == step <= train["steps"]   # a finished run, or its best.pt
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_two_stream_beats_box_aggregation_on_motorcycle(moto, box_bad2):
    m = se.evaluate(se.match(moto.left, moto.right, moto.max_disp, method="two-stream"), moto.disp_gt,
                    valid=moto.valid)
    assert m["bad2"] < box_bad2 and m["density"] == 100
    assert m["bad2"] < 20 and m["epe"] < 2.5


def test_two_stream_beats_the_same_network_trained_without_aggregation(moto):
    """On Motorcycle (never trained on): both through se.match, both
    trained on synthetic pairs only by one recipe."""
    assert (_bad2(moto, method="two-stream", checkpoint=SYNTHETIC_CHECKPOINT)
            < _bad2(moto, method="two-stream", checkpoint=NONE_CHECKPOINT))


@pytest.mark.parametrize("path", [SYNTHETIC_CHECKPOINT, FINETUNED_CHECKPOINT, LONG_FINETUNED_CHECKPOINT,
                                  CENSUS_CHECKPOINT, AD_CENSUS_CHECKPOINT],
                         ids=["synthetic", "real", "long-real", "census", "ad-census"])
def test_the_two_stream_files_are_their_runs_best_validation(path):
    """best.pt of each run: the step of the lowest held-out synthetic EPE, chosen without Motorcycle."""
    _, ckpt = load_checkpoint(path)
    history = json.loads(ckpt["extra"]["history"])
    epes = [row["val_epe"] for row in history]
    assert history[int(np.argmin(epes))]["step"] == ckpt["extra"]["step"] == history[-1]["step"]


FAMILIES = {"long": (DEFAULT_CHECKPOINT, LONG_CHECKPOINT, LONG_FINETUNED_CHECKPOINT),
            "short": (WISE_CHECKPOINT, SYNTHETIC_CHECKPOINT, FINETUNED_CHECKPOINT)}
#: bench/default_network.py: the candidates for the default on the held-out synthetic and bundled pairs.
CANDIDATES = json.loads((DEFAULT_CHECKPOINT.parent / "default_network.json").read_text())


@pytest.mark.parametrize("family", FAMILIES)
def test_the_fine_tuned_network_descends_from_the_synthetic_one(family):
    """Its lineage names the synthetic file by its SHA-256 (and by its name, or the run's ``best.pt``, which
    the fine-tuning started from before it was copied here); the network is the same, read at radius 3."""
    import dataclasses

    _, synthetic, fine_tuned = FAMILIES[family]
    model, ckpt = load_checkpoint(fine_tuned)
    parent, _ = load_checkpoint(synthetic)
    lineage = ckpt["extra"]["init"]
    assert lineage["file"] in (synthetic.name, "best.pt")
    assert lineage["sha256"] == hashlib.sha256(synthetic.read_bytes()).hexdigest()
    assert dataclasses.replace(model.config, soft_argmin_radius=0) == parent.config
    assert model.config.soft_argmin_radius == 3


@pytest.mark.parametrize("family", FAMILIES)
def test_each_blend_is_its_shipped_pair_interpolated(family):
    """Weight by weight, (1 - alpha) synthetic + alpha fine-tuned, for the alpha of the grid with the lowest
    held-out synthetic EPE; both parents named by their SHA-256."""
    blend, synthetic, fine_tuned = FAMILIES[family]
    model, ckpt = load_checkpoint(blend)
    record = ckpt["extra"]["interpolation"]
    for key, path in (("parent", synthetic), ("child", fine_tuned)):
        assert record[key]["file"] == path.name
        assert record[key]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    epes = [row["epe"] for row in record["scores"]]
    assert record["alpha"] == record["scores"][epes.index(min(epes))]["alpha"]
    assert 0 < record["alpha"] < 1                               # better than either end
    parent, child = load_checkpoint(synthetic)[0], load_checkpoint(fine_tuned)[0]
    want = interpolate_weights(parent, child, record["alpha"])
    state = model.state_dict()
    assert all(torch.equal(state[k], v) for k, v in want.state_dict().items())


def test_the_long_run_is_the_recipe_of_the_synthetic_network_run_longer():
    """The same recipe but the length (and the validation interval); synthetic pairs only."""
    long, synthetic = (TrainConfig.from_dict(load_checkpoint(p)[1]["extra"]["train"]).to_dict()
                       for p in (LONG_CHECKPOINT, SYNTHETIC_CHECKPOINT))
    # jitter acts on real crops only, and neither run has any; the older file predates the field
    assert {k for k in long if long[k] != synthetic[k]} <= {"steps", "val_every", "jitter"}
    assert (synthetic["steps"], long["steps"]) == (8000, 55000) and long["real"] is None


def test_the_long_parent_is_one_of_the_two_networks_its_run_leaves():
    """The run's best.pt (the lowest held-out synthetic EPE) or its last step."""
    _, ckpt = load_checkpoint(LONG_CHECKPOINT)
    history = json.loads(ckpt["extra"]["history"])
    best = history[int(np.argmin([row["val_epe"] for row in history]))]["step"]
    assert ckpt["extra"]["step"] == history[-1]["step"] in (best, ckpt["extra"]["train"]["steps"])


def test_the_default_beats_every_other_candidate_on_the_held_out_synthetic_pairs():
    """The lowest held-out synthetic EPE: below the default it replaced, below both of its parents,
    and below the blend of the long run's other candidate parent (default_network.json)."""
    model, ckpt = load_checkpoint(DEFAULT_CHECKPOINT)
    pairs = validation_pairs(TrainConfig.from_dict(ckpt["extra"]["train"]))
    default = validate(model, pairs)["epe"]
    assert default == pytest.approx(min(row["epe"] for row in ckpt["extra"]["interpolation"]["scores"]),
                                    rel=1e-4)
    assert default < validate(load_checkpoint(WISE_CHECKPOINT)[0], pairs)["epe"] - 0.1
    rows = [r for r in CANDIDATES["rows"] if "sha256" in r]
    assert min(rows, key=lambda r: r["synthetic_epe"])["name"] == DEFAULT_CHECKPOINT.name
    assert next(r for r in rows if r["name"] == DEFAULT_CHECKPOINT.name)["synthetic_epe"] == pytest.approx(
        default, rel=1e-4)


def test_the_default_beats_the_one_it_replaced_on_each_bundled_pair():
    """As default_network.json scored them: each pair by its benchmark's measure."""
    row = {r["name"]: r["scores"] for r in CANDIDATES["rows"]}
    for pair in CANDIDATES["pairs"]:
        assert row[DEFAULT_CHECKPOINT.name][pair["sample"]] < row[WISE_CHECKPOINT.name][pair["sample"]], pair


@pytest.mark.parametrize("path", [DEFAULT_CHECKPOINT, WISE_CHECKPOINT], ids=["default", "wise"])
def test_the_candidates_file_holds_the_shipped_files_and_their_scores(path):
    """Each shipped row names its file by its SHA-256, and Tsukuba scores as its row says."""
    row = next(r for r in CANDIDATES["rows"] if r["name"] == path.name)
    assert row["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    s = se.load_sample("middlebury2001-tsukuba")
    bad2 = se.evaluate(se.match(s.left, s.right, s.max_disp, method="two-stream", checkpoint=path), s.disp_gt,
                       valid=s.valid)["bad2"]
    assert bad2 == pytest.approx(row["scores"]["middlebury2001-tsukuba"], abs=0.05)


def test_fine_tuning_beats_the_synthetic_network_on_motorcycle(moto):
    """On the one real pair of the project's tests (never trained on)."""
    synthetic = _bad2(moto, method="two-stream", checkpoint=SYNTHETIC_CHECKPOINT)
    assert _bad2(moto, method="two-stream") < synthetic - 1


def test_the_three_networks_share_one_recipe_but_the_aggregation():
    trains = {name: TrainConfig.from_dict(load_checkpoint(SHIPPED[name])[1]["extra"]["train"]).to_dict()
              for name in ("synthetic", "max", "none")}             # older runs stored no fusion: "max"
    configs = {name: load_checkpoint(SHIPPED[name])[0].config for name in trains}
    assert (configs["synthetic"].fusion, configs["max"].fusion) == ("sum", "max")
    assert configs["none"].aggregation == "none"
    differ = {k for t in trains.values() for k, v in t.items() if v != trains["synthetic"][k]}
    assert differ == {"fusion", "aggregation"}


def test_census_two_stream_beats_census_without_aggregation(moto):
    """The paper's claim for "pipelines without cost aggregation": census + WTA is one (not census + box)."""
    assert _bad2(moto, method="census+two-stream") < _bad2(moto, method="wta", cost="census") - 5


def test_the_shipped_network_runs_at_another_disparity_range(moto):
    crop = (slice(100, 228), slice(300, 556))
    disp = se.match(moto.left[crop], moto.right[crop], 96, method="two-stream")
    assert disp.shape == (128, 256) and np.isfinite(disp).all() and 0 <= disp.min() and disp.max() <= 95


def test_census_windows_beat_every_classical_window_on_the_same_cost(moto):
    """On Motorcycle (never trained on): below box, guided and SGM on the census cost."""
    learned = _bad2(moto, method="census+two-stream")
    for method in ("box", "guided", "sgm"):
        assert learned < _bad2(moto, method=method, cost="census"), method
    assert learned < _bad2(moto, method="census+two-stream", checkpoint=CENSUS_PAPER_CHECKPOINT) - 5


def test_census_windows_do_not_fall_as_the_range_grows(moto):
    """A wider max_disp than the scene needs costs the windows little."""
    at = {D: _bad2(moto, method="census+two-stream", max_disp=D) for D in (64, 128)}
    assert at[128] < at[64] + 1.0


def test_the_learned_windows_take_the_place_of_sgm_in_the_best_pipeline(moto):
    """On Motorcycle (never trained on): after the learned windows of the census cost, the
    refinements of best-learned (left-right check, speckles, filling) beat SGM on the same cost in the
    same pipeline.  (They no longer beat ``best-classical``, 6.1 against 5.8 % bad-2, since its
    search gave it ``outside="mean"``.)"""
    pipeline = BEST_LEARNED["params"]
    learned = _bad2(moto, method="census+two-stream", **pipeline)
    assert learned < _bad2(moto, method="sgm", cost="census", **pipeline) - 0.5


def test_ad_census_windows_beat_the_box_and_sgm_on_the_same_cost(moto):
    learned = _bad2(moto, method="ad-census+two-stream")
    for method in ("box", "sgm"):
        assert learned < _bad2(moto, method=method, cost="ad-census"), method


FIGURE1 = json.loads((DEFAULT_CHECKPOINT.parent / "ablation.json").read_text())["figure1"]
ROOT = DEFAULT_CHECKPOINT.parents[2]


@pytest.mark.parametrize("row", FIGURE1["rows"], ids=lambda r: f"{r['variant']}-seed{r['seed']}")
def test_each_figure1_row_ships_the_network_it_scored(row):
    path = ROOT / row["checkpoint"]
    assert path.parent.name == "figure1" and path.stat().st_size < 1.5e6
    assert hashlib.sha256(path.read_bytes()).hexdigest() == row["sha256"]
    model, ckpt = load_checkpoint(path)
    train = ckpt["extra"]["train"]
    recipe = FIGURE1["recipe"]
    assert {k: train[k] for k in recipe} == recipe and train["real"] is None        # one recipe for all
    assert (train["aggregation"], train["seed"]) == (row["aggregation"], row["seed"])
    assert (train["fusion"] if row["aggregation"] == "two-stream" else None) == row["fusion"]
    assert ckpt["extra"]["step"] == row["steps"] == recipe["steps"]


@pytest.mark.parametrize("variant", dict.fromkeys(r["variant"] for r in FIGURE1["rows"]))
def test_a_figure1_network_scores_motorcycle_as_its_row_says(moto, variant):
    row = next(r for r in FIGURE1["rows"] if r["variant"] == variant)           # its first seed
    path = ROOT / row["checkpoint"]
    disp = se.match(moto.left, moto.right, moto.max_disp, method="two-stream", checkpoint=path)
    bad2 = se.evaluate(disp, moto.disp_gt, valid=moto.valid)["bad2"]
    assert bad2 == pytest.approx(row["motorcycle_bad2"], abs=0.02)


def test_the_default_card_holds_the_scores_of_its_json():
    """The table of the default's card in data/checkpoints/README.md is default_network.json, rounded."""
    card = (ROOT / "data" / "checkpoints" / "README.md").read_text()
    section = card[card.index("## `two_stream_long_wise.pt`"):card.index("## `two_stream_long_real.pt`")]
    section = section[section.index("| pair |"):]                                    # the table of scores
    lines = [line for line in section.splitlines() if line.startswith("| ")]
    header = lines[0]
    columns = [c.strip() for c in header.strip("|").split("|")][1:]
    names = {"the last step, fine-tuned": "wise55kL.pt"}
    rows = {r["name"]: r for r in CANDIDATES["rows"]}
    keys = [names.get(c, c.split("`")[1] if "`" in c else c) for c in columns]
    headings = {p["heading"].split(" (")[0]: p["sample"] for p in CANDIDATES["pairs"]}
    seen = 0
    for line in lines:
        cells = [c.strip().strip("*") for c in line.strip("|").split("|")]
        label = cells[0].rsplit(",", 1)[0]
        if label.startswith("held-out synthetic"):
            want = [rows[k].get("synthetic_epe") for k in keys]
            digits = 3
        elif label.split(" (")[0] in headings:
            want = [rows[k]["scores"][headings[label.split(" (")[0]]] for k in keys]
            digits = 2
        else:
            continue
        for cell, value in zip(cells[1:], want, strict=True):
            assert (cell == "" and value is None) or float(cell) == round(value, digits), (label, cell, value)
        seen += 1
    assert seen == len(CANDIDATES["pairs"]) + 1


def test_the_default_card_holds_the_alphas_of_its_file():
    """The card's table of alphas is the interpolation record of the default, rounded."""
    card = (ROOT / "data" / "checkpoints" / "README.md").read_text()
    section = card[card.index("## `two_stream_long_wise.pt`"):card.index("**How the parent was chosen.**")]
    rows = {line.split("|")[1].strip(): [c.strip().strip("*") for c in line.strip().strip("|").split("|")[1:]]
            for line in section.splitlines() if line.startswith(("| held-out", "| bad-2"))}
    scores = load_checkpoint(DEFAULT_CHECKPOINT)[1]["extra"]["interpolation"]["scores"]
    assert [float(c) for c in rows["held-out synthetic EPE px"]] == [round(r["epe"], 3) for r in scores]
    assert [float(c) for c in rows["bad-2 %"]] == [round(r["bad2"], 2) for r in scores]
