"""KITTI Depth Completion loaders: selected validation (real), lidar frames (real),
the official train/val tree (built in tmp_path from synthetic frames), bad input."""
import cv2
import numpy as np
import pytest

from prjax.errors import DataError
from prjax.data.kitti import DEFAULT_K, KITTIDataset
from prjax.data.synthetic import render_frame

DRIVE = "2011_09_26_drive_0001_sync"


def _png16(path, depth):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.round(depth * 256).astype(np.uint16))


def _rgb(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor((rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))


def _tree(root, calib=True, frames=("0000000005",), splits=("train", "val")):
    """The official layout with 375x1242 synthetic frames, both cameras."""
    rgb, depth, _ = render_frame("outdoor", 375, 1242, seed=0, index=0)
    sparse = np.where(np.random.default_rng(0).random(depth.shape) < 0.05, depth, 0)
    for split in splits:
        for cam in ("image_02", "image_03"):
            for fr in frames:
                _png16(root / "data_depth_velodyne" / split / DRIVE / "proj_depth" / "velodyne_raw" / cam / f"{fr}.png",
                       sparse)
                _png16(root / "data_depth_annotated" / split / DRIVE / "proj_depth" / "groundtruth" / cam / f"{fr}.png",
                       depth)
                _rgb(root / "2011_09_26" / DRIVE / cam / "data" / f"{fr}.png", rgb)
    if calib:
        P2 = "7.0e+02 0 6.0e+02 4.5e+01 0 7.0e+02 1.7e+02 -0.3 0 0 1 0.003"
        P3 = "7.0e+02 0 6.1e+02 -3.3e+02 0 7.0e+02 1.7e+02 2.0 0 0 1 0.003"
        (root / "2011_09_26" / "calib_cam_to_cam.txt").write_text(
            f"calib_time: 09-Jan-2012 13:57:47\nP_rect_02: {P2}\nP_rect_03: {P3}\n")
    return root


def test_selval_real_frames(realdata):
    ds = KITTIDataset(realdata / "kitti", split="selval")
    assert len(ds) == 3
    for i in range(3):
        s = ds.get(i)
        assert s["rgb"].shape == (352, 1216, 3) and s["gt"].shape == (352, 1216, 1)
        gt = s["gt"][s["gt"] > 0]
        assert 0.15 < (s["gt"] > 0).mean() < 0.3
        assert gt.max() < 100.0 and gt.min() > 1.0, "metres"
        assert 0.035 < (s["sparse"] > 0).mean() < 0.05
        np.testing.assert_allclose(s["K"][0, 2], 596.5593, atol=1e-3)
        np.testing.assert_allclose(s["K"][1, 2], 149.854, atol=1e-3)
        assert "0000000" in s["name"]
    a = KITTIDataset(realdata / "kitti", split="selval").get(1)
    b = KITTIDataset(realdata / "kitti", split="selval").get(1, epoch=3)
    np.testing.assert_array_equal(a["sparse"], b["sparse"])


def test_lidar_frames_real_no_gt(realdata):
    ds = KITTIDataset(realdata / "kitti", split="lidar")
    assert len(ds) == 3
    s = ds.get(0)  # 1224x370 frame: bottom-centre 1216x352 crop
    assert s["rgb"].shape == (352, 1216, 3)
    assert s["gt"].max() == 0
    assert 0.04 < (s["sparse"] > 0).mean() < 0.05
    assert s["sparse"].max() < 100
    np.testing.assert_allclose(s["K"][0, 0], 707.0493, atol=1e-3)
    np.testing.assert_allclose(s["K"][0, 2], 604.0814 - 4, atol=1e-3)
    np.testing.assert_allclose(s["K"][1, 2], 180.5066 - 18, atol=1e-3)


def test_official_tree_train_and_val(tmp_path):
    root = _tree(tmp_path / "kitti")
    tr = KITTIDataset(root, split="train", aug_color=False)
    assert len(tr) == 2, "both cameras"
    s = tr.get(0)
    assert s["rgb"].shape == (256, 1216, 3) and s["sparse"].shape == (256, 1216, 1)
    np.testing.assert_allclose(s["K"][0, 0], 700.0)
    offsets = {float(tr.get(0, e)["K"][1, 2]) for e in range(4)}
    assert offsets == {170.0 - 119}, "bottom crop"
    xs = set()
    for e in range(8):
        k = tr.get(0, e)["K"][0, 2]
        xs.add(round(float(k), 3))
    assert len(xs) > 2, "random horizontal offset (and flips) per epoch"
    va = KITTIDataset(root, split="val")
    assert len(va) == 2
    v = va.get(1)
    assert v["rgb"].shape == (352, 1216, 3)
    np.testing.assert_allclose(v["K"][0, 2], 610.0 - 13)
    np.testing.assert_allclose(v["K"][1, 2], 170.0 - 23)
    assert v["gt"].max() <= 80.0
    np.testing.assert_array_equal(va.get(1)["rgb"], KITTIDataset(root, split="val").get(1, epoch=9)["rgb"])


def test_default_intrinsics_without_calib(tmp_path):
    root = _tree(tmp_path / "kitti", calib=False, splits=("val",))
    s = KITTIDataset(root, split="val").get(0)
    np.testing.assert_allclose(s["K"][0, 0], DEFAULT_K[0, 0])
    np.testing.assert_allclose(s["K"][0, 2], DEFAULT_K[0, 2] - 13, rtol=1e-6)


def test_separate_roots(tmp_path):
    root = _tree(tmp_path / "kitti", splits=("val",))
    ds = KITTIDataset(tmp_path, split="val", velodyne_root=root / "data_depth_velodyne",
                      annotated_root=root / "data_depth_annotated", raw_root=root)
    assert ds.get(0)["rgb"].shape == (352, 1216, 3)


def test_bad_missing_gt_and_rgb(tmp_path):
    root = _tree(tmp_path / "kitti", splits=("val",))
    gt = root / "data_depth_annotated" / "val" / DRIVE / "proj_depth" / "groundtruth" / "image_02" / "0000000005.png"
    gt.unlink()
    ds = KITTIDataset(root, split="val")
    with pytest.raises(DataError, match="not found.*groundtruth.*0000000005.png"):
        ds.get(0)
    (root / "2011_09_26" / DRIVE / "image_03" / "data" / "0000000005.png").unlink()
    with pytest.raises(DataError, match="not found.*image_03"):
        ds.get(1)


def test_bad_sizes_8bit_and_corrupt(tmp_path):
    root = _tree(tmp_path / "kitti", splits=("val",))
    vel = root / "data_depth_velodyne" / "val" / DRIVE / "proj_depth" / "velodyne_raw"
    _png16(vel / "image_02" / "0000000005.png", np.ones((370, 1224), np.float32))
    ds = KITTIDataset(root, split="val")
    with pytest.raises(DataError, match="different sizes.*0000000005.png"):
        ds.get(0)
    cv2.imwrite(str(vel / "image_02" / "0000000005.png"), np.ones((375, 1242), np.uint8))
    with pytest.raises(DataError, match="16-bit.*0000000005.png"):
        ds.get(0)
    (vel / "image_03" / "0000000005.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(DataError, match="cannot read.*image_03"):
        ds.get(1)


def test_bad_empty(tmp_path):
    (tmp_path / "data_depth_velodyne" / "train").mkdir(parents=True)
    with pytest.raises(DataError, match="empty"):
        KITTIDataset(tmp_path, split="train")
    with pytest.raises(DataError, match="not found"):
        KITTIDataset(tmp_path, split="val")
    sel = tmp_path / "depth_selection" / "val_selection_cropped" / "velodyne_raw"
    sel.mkdir(parents=True)
    with pytest.raises(DataError, match="empty"):
        KITTIDataset(tmp_path, split="selval")
