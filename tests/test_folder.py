"""The user's own frames: folder layout, single-file pairs, units, bad input."""
import cv2
import numpy as np
import pytest

from prjax.data.folder import FolderDataset, default_intrinsics, load_frame
from prjax.errors import DataError
from prjax.data.synthetic import render_frame


def _frame(h=64, w=96, index=0):
    rgb, depth, K = render_frame("outdoor", h, w, seed=3, index=index)
    sparse = np.where(np.random.default_rng(index).random(depth.shape) < 0.1, depth, 0).astype(np.float32)
    return (rgb * 255).astype(np.uint8), sparse, depth, K


def _write(root, stem, rgb, sparse=None, gt=None, npy=False, ext=".png", rgb_dir="image", scale=256.0):
    (root / rgb_dir).mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / rgb_dir / f"{stem}{ext}"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    for sub, d in (("sparse", sparse), ("gt", gt)):
        if d is None:
            continue
        (root / sub).mkdir(exist_ok=True)
        if npy:
            np.save(root / sub / f"{stem}.npy", d)
        else:
            cv2.imwrite(str(root / sub / f"{stem}.png"), np.round(d * scale).astype(np.uint16))


def test_folder_png_with_gt_and_intrinsics(tmp_path):
    frames = [_frame(index=i) for i in range(3)]
    for i, (rgb, sp, gt, K) in enumerate(frames):
        _write(tmp_path, f"f{i}", rgb, sp, gt)
    rgb, sp, gt, K = frames[1]
    (tmp_path / "intrinsics").mkdir()
    np.savetxt(tmp_path / "intrinsics" / "f1.txt", K.reshape(1, 9))
    ds = FolderDataset(tmp_path)
    assert len(ds) == 3 and ds.has_gt
    s = ds.get(1)
    assert s["name"] == "f1"
    assert s["rgb"].shape == (64, 96, 3) and s["sparse"].shape == (64, 96, 1)
    np.testing.assert_allclose(s["gt"][..., 0], np.round(gt * 256) / 256, atol=1e-6)
    np.testing.assert_allclose(s["K"], K, rtol=1e-5)
    np.testing.assert_allclose(ds.get(0)["K"], default_intrinsics(64, 96))
    c = FolderDataset(tmp_path, height=48, width=80, crop="bottom").get(1)
    assert c["rgb"].shape == (48, 80, 3)
    np.testing.assert_allclose(c["K"][0, 2], K[0, 2] - 8, rtol=1e-5)
    np.testing.assert_allclose(c["K"][1, 2], K[1, 2] - 16, rtol=1e-5)


def test_folder_npy_metres_rgb_dir_jpg_no_gt(tmp_path):
    rgb, sp, gt, K = _frame()
    _write(tmp_path, "a", rgb, sp, None, npy=True, ext=".jpg", rgb_dir="rgb")
    np.savetxt(tmp_path / "K.txt", K)
    ds = FolderDataset(tmp_path)
    s = ds.get(0)
    np.testing.assert_array_equal(s["sparse"][..., 0], sp)
    assert s["gt"].max() == 0 and not ds.has_gt
    np.testing.assert_allclose(s["K"], K, rtol=1e-5)


def test_lidar_frames_read_as_a_folder(realdata):
    ds = FolderDataset(realdata / "kitti" / "lidar_frames")
    s = ds.get(2)
    assert s["rgb"].shape == (375, 1242, 3)
    assert 0.04 < (s["sparse"] > 0).mean() < 0.05
    np.testing.assert_allclose(s["K"][0, 0], 721.5377, atol=1e-3)


def test_load_frame_single_files(tmp_path, realdata):
    rgb, sp, gt, K = _frame()
    sp, gt = np.minimum(sp, 60.0), np.minimum(gt, 60.0)  # uint16 millimetres stop at 65.5 m
    _write(tmp_path, "x", rgb, sp, gt, scale=1000.0)
    s = load_frame(tmp_path / "image" / "x.png", tmp_path / "sparse" / "x.png", tmp_path / "gt" / "x.png",
                   depth_scale=1000.0, K=K)
    np.testing.assert_allclose(s["gt"][..., 0], np.round(gt * 1000) / 1000, atol=1e-6)
    sel = realdata / "kitti" / "depth_selection" / "val_selection_cropped"
    r = load_frame(sel / "image" / "2011_09_26_drive_0000_sync_image_0000000005_image_02.png",
                   sel / "velodyne_raw" / "2011_09_26_drive_0000_sync_velodyne_raw_0000000005_image_02.png",
                   sel / "groundtruth_depth" / "2011_09_26_drive_0000_sync_groundtruth_depth_0000000005_image_02.png",
                   K=sel / "intrinsics" / "2011_09_26_drive_0000_sync_image_0000000005_image_02.txt")
    assert r["gt"].max() < 100 and r["rgb"].shape == (352, 1216, 3)


def test_bad_empty_folder(tmp_path):
    (tmp_path / "image").mkdir()
    (tmp_path / "sparse").mkdir()
    with pytest.raises(DataError, match="empty folder"):
        FolderDataset(tmp_path)
    with pytest.raises(DataError, match="image/"):
        FolderDataset(tmp_path / "image")
    with pytest.raises(DataError, match="not found"):
        FolderDataset(tmp_path / "nope")


def test_bad_missing_sparse_or_gt(tmp_path):
    rgb, sp, gt, K = _frame()
    _write(tmp_path, "a", rgb, sp, gt)
    _write(tmp_path, "b", rgb, None, None)
    with pytest.raises(DataError, match="no sparse depth for b.png"):
        FolderDataset(tmp_path)
    _write(tmp_path, "b", rgb, sp, None)
    with pytest.raises(DataError, match="no ground truth for b.png"):
        FolderDataset(tmp_path)
    with pytest.raises(DataError, match="not found.*missing.png"):
        load_frame(tmp_path / "image" / "a.png", tmp_path / "sparse" / "missing.png")


def test_bad_sizes(tmp_path):
    rgb, sp, gt, K = _frame()
    _write(tmp_path, "a", rgb, sp[:50], None)
    with pytest.raises(DataError, match="different sizes.*a.png"):
        FolderDataset(tmp_path).get(0)


def test_bad_millimetres(tmp_path):
    rgb, sp, gt, K = _frame()
    _write(tmp_path, "a", rgb, sp * 1000.0, None, npy=True)   # .npy must be metres
    with pytest.raises(DataError, match="millimetres.*a.npy"):
        FolderDataset(tmp_path).get(0)
    t2 = tmp_path / "png"
    sp = np.minimum(sp, 60.0)
    _write(t2, "a", rgb, sp, None, scale=1000.0)               # mm PNG read with scale 1 -> > 300 m
    with pytest.raises(DataError, match="millimetres.*a.png"):
        FolderDataset(t2, depth_scale=1.0).get(0)
    assert FolderDataset(t2, depth_scale=1000.0).get(0)["sparse"].max() <= 60.0


def test_bad_unreadable_image(tmp_path):
    rgb, sp, gt, K = _frame()
    _write(tmp_path, "a", rgb, sp, None)
    (tmp_path / "image" / "a.png").write_bytes(b"garbage")
    with pytest.raises(DataError, match="cannot read image.*a.png"):
        FolderDataset(tmp_path).get(0)


def test_two_depth_files_for_one_frame_are_refused(tmp_path):
    """f0.png and f0.npy: the folder dataset and predict's matching share one rule and refuse to guess."""
    from prjax.predict import match_frames

    rgb, sp, gt, K = _frame()
    _write(tmp_path, "f0", rgb, sp, gt)
    _write(tmp_path, "f0", rgb, sp, None, npy=True)
    with pytest.raises(DataError, match=r"2 depth files for frame f0 in .*sparse: f0\.npy, f0\.png; keep one"):
        FolderDataset(tmp_path)
    with pytest.raises(DataError, match=r"2 depth files for frame f0 in .*sparse: f0\.npy, f0\.png; keep one"):
        match_frames(tmp_path / "image", tmp_path / "sparse", tmp_path / "gt")
    (tmp_path / "sparse" / "f0.png").unlink()
    assert FolderDataset(tmp_path).frames[0][1].name == "f0.npy"
    assert match_frames(tmp_path / "image", tmp_path / "sparse")[0][1].name == "f0.npy"
