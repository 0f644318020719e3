"""bench/tune_mei.py, the sweep of Mei et al.'s steps from the chosen presets: its variants, its
objective, and the presets of the library equal to the choices it wrote."""

import json
from pathlib import Path

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu.pipeline import PRESETS
from tests.helpers import bench_script

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ROOT / "data" / "presets" / "tune_mei.json"


@pytest.fixture(scope="module")
def sweep():
    return bench_script("tune_mei")


def test_a_variant_trades_the_left_right_check_and_the_fit_its_steps_replace(sweep):
    preset = PRESETS["best-classical"]
    ovi = sweep.with_mei(preset, ("outliers", "voting", "interpolation"))
    assert ovi["params"]["lr_check"] is False and ovi["params"]["subpixel"] == preset["params"]["subpixel"]
    every = sweep.with_mei(preset, True)
    assert every["params"]["subpixel"] is False and every["params"]["mei"] is True
    assert preset["params"]["lr_check"] is True and "mei" not in preset["params"]      # left as it was


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_variant_of_every_preset_runs_through_se_match(sweep, rng, name):
    right = rng.integers(0, 256, (24, 48, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    for steps in sweep.VARIANTS.values():
        setting = sweep.with_mei(PRESETS[name], steps)
        disp = se.match(left, right, 8, method=setting["method"], cost=setting["cost"],
                        cost_params=setting["cost_params"], **setting["params"])
        assert disp.shape == (24, 48) and not np.isnan(disp).any()


def test_the_objective_is_the_searchs(sweep):
    ratio = {"eth3d": 0.5, "middlebury": 0.7, "kitti": 0.6}
    assert sweep.objective("best-classical", ratio) == pytest.approx(0.6)
    assert sweep.objective("best-classical:kitti", ratio) == 0.6


@pytest.mark.skipif(not SWEEP.is_file(), reason="data/presets/tune_mei.json is written by bench/tune_mei.py")
def test_the_presets_are_the_sweeps_choices(sweep):
    done = json.loads(SWEEP.read_text())
    assert set(done["chosen"]) == set(PRESETS) - {"best-classical:accurate"}
    for name, variant in done["chosen"].items():
        source, label = name, variant                        # a variant of the preset, or of Mei's system
        if variant.startswith(f"{sweep.SYSTEM}: "):
            source, label = sweep.SYSTEM, variant.partition(": ")[2]
        tuned = [r for r in done["rows"] if r["preset"] == source and r["variant"] == label]
        assert len(tuned) == 1, (name, variant)
        assert sweep.key(PRESETS[name]) == sweep.key(tuned[0]["setting"]), name


def test_a_reused_setting_is_found_whatever_json_made_of_its_tuples(sweep):
    setting = sweep.with_mei(PRESETS["best-classical"], ("outliers", "voting"))
    assert sweep.key(json.loads(json.dumps(setting))) == sweep.key(setting)


def test_the_searched_settings_of_mei_s_system_run_and_repeat(sweep, rng):
    right = rng.integers(0, 256, (24, 48, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    draws = [sweep.system_trial(np.random.default_rng(0)) for _ in range(2)]
    assert draws[0] == draws[1]                                           # seeded: the same settings
    trials = [sweep.system_trial(r) for r in [np.random.default_rng(1)] for _ in range(6)]
    for setting in trials:
        assert setting["method"] == "cross-scanline" and setting["params"]["arm2"] > setting["params"]["arm"]
        assert setting["params"]["pi2"] >= setting["params"]["pi1"]
        disp = se.match(left, right, 8, method=setting["method"], cost=setting["cost"],
                        cost_params=setting["cost_params"], **setting["params"])
        assert disp.shape == (24, 48) and not np.isnan(disp).any()
