import numpy as np
import pytest

from stereo_edu.data.io import read_nonocc_mask, read_pfm
from stereo_edu.geometry import disparity_to_depth, occlusion_mask


def test_depth_formula():
    disp = np.array([[8.0, 18.0, -2.0, np.nan]])
    depth = disparity_to_depth(disp, 1000.0, 0.2, doffs=2.0)
    np.testing.assert_allclose(depth[0, :2], [1000 * 0.2 / 10, 1000 * 0.2 / 20], rtol=1e-6)
    assert np.isnan(depth[0, 2:]).all()                # at or beyond infinity; unknown


def test_occlusion_behind_a_near_object():
    # background at d = 2, an object at d = 6 from x = 10 on: the object's left edge
    # hides the 4 background pixels whose matches it covers, x = 6..9
    disp = np.full((1, 20), 2.0)
    disp[0, 10:] = 6
    occ = occlusion_mask(disp)
    assert occ[0, :2].all()                             # x - d < 0: outside the right view
    np.testing.assert_array_equal(np.flatnonzero(occ[0, 2:]) + 2, [6, 7, 8, 9])


def test_fronto_parallel_plane_is_visible():
    assert not occlusion_mask(np.full((3, 10), 3.0))[:, 3:].any()


def test_agrees_with_middeval3_mask(bundled_samples):
    scene = bundled_samples / "MiddEval3/trainingQ/Motorcycle"
    disp = read_pfm(scene / "disp0GT.pfm")
    disp[np.isinf(disp)] = np.nan
    known = np.isfinite(disp)
    nonocc = read_nonocc_mask(scene / "mask0nocc.png")
    agree = (~occlusion_mask(disp) == nonocc)[known].mean()
    assert agree == pytest.approx(0.969, abs=0.005)


def test_point_cloud_on_the_motorcycle_calibration(tmp_path):
    import stereo_edu as se
    from stereo_edu.data.io import write_ply
    from stereo_edu.geometry import point_cloud

    s = se.load_sample("motorcycle")
    c = s.calib
    points, colors = point_cloud(s.disp_gt, c, image=s.left)
    assert len(points) == s.valid.sum() and colors.shape == points.shape and colors.dtype == np.uint8
    y, x = 250, 370
    k = np.flatnonzero(np.isfinite(s.disp_gt).ravel()).tolist().index(y * s.disp_gt.shape[1] + x)
    z = c.focal * c.baseline / (s.disp_gt[y, x] + c.doffs)
    np.testing.assert_allclose(points[k], [(x - c.cam0[0, 2]) * z / c.focal, (y - c.cam0[1, 2]) * z / c.focal,
                                           z], rtol=1e-5)
    assert 2000 < np.median(points[:, 2]) < 5000                    # the scene is 2-5 m away (mm)
    write_ply(tmp_path / "m.ply", points, colors)
    data = (tmp_path / "m.ply").read_bytes()
    header, body = data.split(b"end_header\n")
    assert f"element vertex {len(points)}".encode() in header and len(body) == len(points) * 15
    vertex = np.frombuffer(body, dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)])
    np.testing.assert_array_equal(vertex["xyz"], points)
    np.testing.assert_array_equal(vertex["rgb"], colors)
    # float images in [0, 1] (a 16-bit pair read by read_pair) give the same 8-bit colours, not 0 and 1
    _, from_float = point_cloud(s.disp_gt, c, image=s.left.astype(np.float32) / 255)
    np.testing.assert_array_equal(from_float, colors)


def test_write_ply_rejects_bad_arrays(tmp_path):
    from stereo_edu.data.io import write_ply

    with pytest.raises(ValueError, match=r"points must be a numeric \(N, 3\) array"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match="colors must be uint8 of shape"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 3)), np.zeros((4, 3)))
    assert not list(tmp_path.iterdir())
