"""bench/tune_classical.py, the search that chose the presets: its split, its sweeps, a whole run on
a pool of small pairs, and the presets of the library equal to the choices it wrote."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import stereo_edu as se
from stereo_edu.data.io import write_kitti_disp, write_pfm
from stereo_edu.pipeline import PRESETS
from tests.helpers import bench_script

ROOT = Path(__file__).resolve().parents[1]
SEARCH = ROOT / "data" / "presets" / "tune_classical.json"


@pytest.fixture(scope="module")
def tune():
    return bench_script("tune_classical")


def test_scene_groups_keep_the_views_of_one_scene_together(tune):
    assert tune.scene_group("../x/eth3d/delivery_area_1l") == tune.scene_group("delivery_area_1s") \
        == "delivery_area_1"
    assert tune.scene_group("Adirondack-Q") == "Adirondack-Q"
    assert tune.scene_group("kitti2015/training/000002_10") == "000002_10"


def test_split_is_seeded_grouped_and_holds_back_a_third(tune):
    names = [f"s_{i}{v}" for i in range(9) for v in "ls"]
    tune_part, held = tune.split(names, 0)
    assert tune.split(names, 0) == (tune_part, held) and tune.split(names, 1) != (tune_part, held)
    assert sorted(tune_part + held) == sorted(names)
    assert {tune.scene_group(n) for n in tune_part}.isdisjoint({tune.scene_group(n) for n in held})
    assert len({tune.scene_group(n) for n in held}) == 3
    assert tune.split(["only"], 0) == ([], ["only"])


def test_the_default_is_searched_within_the_speed_target(tune):
    assert tune.fast(tune.MOTORCYCLE)
    assert tune.fast({"method": "sgm", "cost_params": {"radius": 3}})
    assert not tune.fast({"method": "sgm", "cost_params": {"radius": 4}})
    assert not tune.fast({"method": "cross-sgm", "cost_params": {}})


def test_neighbours_change_one_option(tune):
    setting = {"cost": "ad-census", "method": "sgm", "cost_params": {"radius": 3},
               "params": {"p1": 0.1, "p2": 0.15, "speckles": 100, "outside": "worst", "fill": True}}
    out = tune.neighbours(setting)
    for other in out:
        changed = [(part, k) for part in ("cost_params", "params") for k in setting[part]
                   if other[part][k] != setting[part][k]]
        assert len(changed) == 1
    assert {"radius": 2} in [o["cost_params"] for o in out]
    p = [(o["params"]["p1"], o["params"]["p2"]) for o in out if o["params"]["speckles"] == 100]
    assert (0.05, 0.15) in p and (0.1, 0.3) in p and (0.1, 0.075) not in p     # P2 stays >= P1
    assert (0.2, 0.15) not in p
    assert [o["params"]["outside"] for o in out].count("mean") == 1


def _pool(root: Path, rng) -> Path:
    """ETH3D (grey, ndisp = width), Middlebury and KITTI pairs of a shifted texture, in their layouts."""
    def texture(H, W, grey=False):
        t = rng.integers(0, 256, (H, W + 8, 1 if grey else 3), dtype=np.uint8)
        return np.repeat(t, 3, axis=2) if grey else t

    def scene(folder, H, W, shift, ndisp, grey):
        folder.mkdir(parents=True)
        t = texture(H, W, grey)
        Image.fromarray(t[:, 8 - shift:W + 8 - shift]).save(folder / "im0.png")
        Image.fromarray(t[:, 8:W + 8]).save(folder / "im1.png")
        write_pfm(folder / "disp0GT.pfm", np.full((H, W), float(shift), np.float32))
        (folder / "calib.txt").write_text(f"cam0=[100 0 5; 0 100 5; 0 0 1]\ncam1=[100 0 5; 0 100 5; 0 0 1]\n"
                                          f"doffs=0\nbaseline=50\nwidth={W}\nheight={H}\nndisp={ndisp}\n")

    for name in ("a_1l", "a_1s", "b_1s", "c_1s"):
        scene(root / "eth3d" / name, 14, 72, 3, 72, True)
    for name in ("P-Q", "R-Q", "S-Q"):
        scene(root / "middlebury2014" / name, 14, 40, 4, 12, False)
    training = root / "kitti2015" / "training"
    for d in ("image_2", "image_3", "disp_occ_0"):
        (training / d).mkdir(parents=True)
    for frame in ("000001_10", "000002_10"):
        t = texture(12, 256)
        Image.fromarray(t[:, 3:259]).save(training / "image_2" / f"{frame}.png")
        Image.fromarray(t[:, 8:264]).save(training / "image_3" / f"{frame}.png")
        write_kitti_disp(training / "disp_occ_0" / f"{frame}.png", np.full((12, 256), 5.0, np.float32))
    return root


def test_a_whole_search_on_a_small_pool(tune, tmp_path, rng, monkeypatch, capsys):
    pool = _pool(tmp_path / "pool", rng)
    out = tmp_path / "search.json"
    monkeypatch.setattr(sys, "argv", ["tune_classical.py", "--pool", str(pool), "--trials", "2",
                                      "--cross-trials", "1", "--sweeps", "1", "--skip-alternatives",
                                      "--json", str(out)])
    tune.main()
    result = json.loads(out.read_text())
    assert set(result["split"]) == {"eth3d", "middlebury", "kitti"}
    assert result["split"]["eth3d"]["held"] and result["split"]["kitti"]["held"] == ["kitti2015/000001_10"] \
        or result["split"]["kitti"]["held"] == ["kitti2015/000002_10"]
    assert result["trials"][0]["setting"] == tune.MOTORCYCLE
    assert result["trials"][1]["setting"] == tune.FIRST_SEARCH          # the search starts from it
    chosen = result["chosen"]
    assert {"best-classical", "best-classical:accurate"} <= set(chosen)
    assert tune.fast(chosen["best-classical"]["setting"])
    assert set(result["before"]["held_ratio"]) == {"eth3d", "middlebury", "kitti"}
    for row in chosen.values():
        assert set(row["held_ratio"]) == {"eth3d", "middlebury", "kitti"}
    assert "held back" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="exists"):
        tune.main()                                             # never overwrites a result


def test_presets_are_the_choices_of_the_search():
    """Every best-classical preset that bench/tune_mei.py kept as chosen (one it replaced is held by
    tests/test_tune_mei.py); ``mei-ad-census`` holds published values, and tune_mei.py scores it."""
    search = json.loads(SEARCH.read_text())
    searched = {name: p for name, p in PRESETS.items() if name.startswith("best-classical")}
    assert set(searched) == set(search["chosen"]) and set(PRESETS) - set(searched) == {"mei-ad-census"}
    mei_sweep = ROOT / "data" / "presets" / "tune_mei.json"
    kept = json.loads(mei_sweep.read_text())["chosen"] if mei_sweep.is_file() else {}
    for name, preset in searched.items():
        if kept.get(name, "as chosen") != "as chosen":
            continue
        setting = search["chosen"][name]["setting"]
        assert preset == {"cost_params": {}, **setting}, name


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_each_preset_is_a_dense_method(rng, name):
    right = rng.integers(0, 256, (20, 48, 3), dtype=np.uint8)
    left = np.roll(right, 3, axis=1)
    disp = se.match(left, right, 8, method=name)
    preset = PRESETS[name]
    want = se.match(left, right, 8, cost=preset["cost"], method=preset["method"],
                    cost_params=preset["cost_params"] or None, **preset["params"])
    np.testing.assert_array_equal(disp, want)
    assert np.isfinite(disp).all()
    np.testing.assert_allclose(disp[4:-4, 12:-4], 3, atol=0.5)
    with pytest.raises(ValueError, match=f"method {name!r} runs its own left-right check"):
        se.match(left, right, 8, method=name, lr_check=True)
