"""se.compare and stereo-edu compare: one pair, several methods, one scoreboard, one figure."""

from __future__ import annotations

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu.cli import main
from stereo_edu.compare import benchmark_metrics, compare, scoreboard


@pytest.fixture(scope="module")
def tsukuba():
    return se.load_sample("middlebury2001-tsukuba")


def test_compare_equals_one_match_per_method(tsukuba, tmp_path):
    result = compare(tsukuba, "box,sgm,opencv-sgbm", cost="census", out=tmp_path / "c.png")
    assert [r["method"] for r in result["rows"]] == ["box", "sgm", "opencv-sgbm"]
    assert [r["cost"] for r in result["rows"]] == ["census", "census", None]
    for row in result["rows"]:
        options = {"cost": "census"} if row["cost"] else {}
        disp = se.match(tsukuba.left, tsukuba.right, 16, method=row["method"], **options)
        np.testing.assert_array_equal(result["estimates"][row["method"]], disp)
        assert row["bad1"] == se.evaluate(disp, tsukuba.disp_gt, valid=tsukuba.valid)["bad1"]
        assert row["seconds"] > 0
    assert result["metrics"] == ("bad1", "bad2", "epe") and result["figure"] == tmp_path / "c.png"
    assert (tmp_path / "c.png").stat().st_size > 10_000
    table = scoreboard(result)
    assert table.splitlines()[0].split() == ["method", "cost", "bad1", "bad2", "epe", "density", "seconds"]
    assert "opencv-sgbm  own" in table


def test_fill_applies_to_every_method(tsukuba):
    result = compare(tsukuba, ["opencv-sgbm", "box"], fill=True)
    assert all(r["density"] == 100 for r in result["rows"]) and result["fill"] is True
    np.testing.assert_array_equal(result["estimates"]["opencv-sgbm"],
                                  se.match(tsukuba.left, tsukuba.right, 16, method="opencv-sgbm", fill=True))
    with pytest.raises(ValueError, match="fill must be True or False"):
        compare(tsukuba, ["box"], fill="yes")


def test_compare_never_replaces_a_file(tsukuba, tmp_path):
    (tmp_path / "c.png").write_bytes(b"mine")
    with pytest.raises(FileExistsError, match="compare never replaces a file"):
        compare(tsukuba, ["box"], out=tmp_path / "c.png")
    assert (tmp_path / "c.png").read_bytes() == b"mine"


@pytest.mark.parametrize("methods, match", [
    ("", "methods must be a list"), (["box", 3], "methods must be a list"),
    ("box,mean", "unknown method 'mean'"), ("box,box", "each method once"),
])
def test_compare_bad_methods(tsukuba, methods, match):
    with pytest.raises(ValueError, match=match):
        compare(tsukuba, methods)


def test_compare_bad_cost_and_figure_name(tsukuba, tmp_path):
    with pytest.raises(ValueError, match="unknown cost 'sad'"):
        compare(tsukuba, ["box"], cost="sad")
    with pytest.raises(ValueError, match=r"expected a \.png, \.pdf or \.svg"):
        compare(tsukuba, ["box"], out=tmp_path / "c.txt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        compare(tsukuba, ["box"], out=tmp_path / "no" / "c.png")


def test_benchmark_metrics():
    assert benchmark_metrics("kitti2015-000046")[0] == "d1"
    assert benchmark_metrics("middlebury2001-tsukuba")[0] == "bad1"
    assert benchmark_metrics("middlebury2014-motorcycle-q")[0] == "bad2"


def test_cli_compare_on_a_kitti_sample(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "stereo-edu-compare-kitti2015-000046.png").write_bytes(b"taken")
    assert main(["compare", "kitti2015-000046", "--methods", "box,sgm", "--max-disp", "96"]) == 0
    out = capsys.readouterr().out
    assert "kitti2015-000046: max_disp 96" in out and "the benchmark's metrics: d1, bad3, epe" in out
    assert "stereo-edu-compare-kitti2015-000046-1.png" in out
    assert (tmp_path / "stereo-edu-compare-kitti2015-000046.png").read_bytes() == b"taken"
    assert main(["compare", "kitti2015-000046", "--methods", "box,nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
