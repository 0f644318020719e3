import numpy as np

import stereo_edu as se
from stereo_edu.viz import ERROR_BINS, colorize_disp, error_image, plot_panel


def test_colorize_fixed_range():
    rgb = colorize_disp(np.array([[0.0, 32.0, 64.0, 100.0, np.nan]]), 64)
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 5, 3)
    np.testing.assert_array_equal(rgb[0, 2], rgb[0, 3])      # clipped at the top of the range
    np.testing.assert_array_equal(rgb[0, 4], 0)
    assert not np.array_equal(rgb[0, 0], rgb[0, 1])


def test_error_image_bins():
    gt = np.array([[10.0, 10.0, 10.0, 100.0, 10.0, np.nan]])
    est = np.array([[10.0, 13.5, 40.0, 104.0, np.nan, 3.0]])
    rgb = error_image(est, gt)
    # normalised errors: 0; min(3.5/3, 7) = 1.17; 10; min(4/3, 0.8) = 0.8; missing; no gt
    np.testing.assert_array_equal(rgb[0, 0], ERROR_BINS[0][2])
    np.testing.assert_array_equal(rgb[0, 1], ERROR_BINS[5][2])
    np.testing.assert_array_equal(rgb[0, 2], ERROR_BINS[8][2])
    np.testing.assert_array_equal(rgb[0, 3], ERROR_BINS[4][2])
    np.testing.assert_array_equal(rgb[0, 4], ERROR_BINS[9][2])
    np.testing.assert_array_equal(rgb[0, 5], 0)
    dim = error_image(est, gt, nonocc=np.array([[False] + [True] * 5]))
    np.testing.assert_array_equal(dim[0, 0], np.array(ERROR_BINS[0][2]) // 2)


def test_panel_saves(tmp_path):
    s = se.load_sample("motorcycle")
    small = (slice(0, 60), slice(0, 90))
    disp = s.disp_gt[small] + 0.7
    fig = plot_panel(s.left[small], s.disp_gt[small], {"a": disp, "b": disp}, 64, nonocc=s.nonocc[small])
    assert len([ax for ax in fig.axes if ax.images]) == 6
    fig.savefig(tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_the_pipeline_names_importable_modules_and_draws_every_stage():
    import importlib

    from stereo_edu.viz import PIPELINE, plot_pipeline

    for stage, paper, chapter, torch_name, numpy_name in PIPELINE:
        for dotted in (torch_name, numpy_name):
            module, attr = dotted.rsplit(".", 1)
            assert callable(getattr(importlib.import_module(module), attr)), dotted
        assert numpy_name.replace(".ref.", ".nn.").rsplit(".", 1)[0] == torch_name.rsplit(".", 1)[0], stage
        assert chapter in range(9) and ("Eq." in paper or "Table" in paper or "Alg. 1" in paper)
    texts = [t.get_text() for t in plot_pipeline().axes[0].texts]
    for stage, paper, chapter, torch_name, _ in PIPELINE:
        assert stage in texts and paper in texts
        assert f"ch. {chapter}: {torch_name.removeprefix('stereo_edu.')}" in texts
