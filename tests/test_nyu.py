"""NYU Depth V2 h5 loader: real frames, preprocessing, augmentation, bad input."""
import h5py
import numpy as np
import pytest

from prjax.errors import DataError
from prjax.data.nyu import KINECT_K, NYUDataset, read_nyu_h5
from prjax.data.synthetic import render_frame


def _write_h5(path, rgb_chw, depth, keys=("rgb", "depth")):
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        if "rgb" in keys:
            f["rgb"] = rgb_chw
        if "depth" in keys:
            f["depth"] = depth


def _synthetic_nyu(root, n=2, split="val"):
    """A tiny NYU tree from synthetic 640x480 frames (rgb (3,480,640) uint8, depth metres)."""
    for i in range(n):
        rgb, depth, _ = render_frame("indoor", 480, 640, seed=9, index=i)
        sub = root / "val" / "official" if split == "val" else root / "train" / f"scene_{i % 2}"
        _write_h5(sub / f"{i:05d}.h5", (np.transpose(rgb, (2, 0, 1)) * 255).astype(np.uint8), depth)
    return root


def test_real_frames_shapes_units_crop(realdata):
    ds = NYUDataset(realdata / "nyu", split="val")
    assert len(ds) == 4
    for i in range(len(ds)):
        s = ds.get(i)
        assert s["rgb"].shape == (228, 304, 3) and s["gt"].shape == (228, 304, 1)
        assert s["sparse"].shape == (228, 304, 1)
        g = s["gt"][s["gt"] > 0]
        assert 1.0 < np.median(g) < 10.0, "metres"
        assert 0.5 < (s["gt"] > 0).mean() < 0.95, "raw Kinect depth has holes"
        assert int((s["sparse"] > 0).sum()) == 500
        np.testing.assert_array_equal(s["sparse"][s["sparse"] > 0], s["gt"][s["sparse"] > 0])
        assert s["name"] == f"nyu/val/official/{i:05d}"
    K = ds.get(0)["K"]
    np.testing.assert_allclose(K[0, 0], KINECT_K[0, 0] / 2, rtol=1e-6)
    np.testing.assert_allclose(K[0, 2], (KINECT_K[0, 2] + 0.5) / 2 - 0.5 - 8, rtol=1e-6)
    np.testing.assert_allclose(K[1, 2], (KINECT_K[1, 2] + 0.5) / 2 - 0.5 - 6, rtol=1e-6)


def test_real_crop_equals_nearest_resize_centre_crop(realdata):
    rgb, depth = read_nyu_h5(realdata / "nyu" / "val" / "official" / "00001.h5")
    s = NYUDataset(realdata / "nyu", split="val").get(1)
    # nearest-neighbour halving then crop (8, 6): depth values are original values, never blended
    vals = set(np.unique(depth).tolist())
    assert set(np.unique(s["gt"]).tolist()) <= vals


def test_eval_sparse_identical_across_instances(realdata):
    a = NYUDataset(realdata / "nyu", split="val").get(2, epoch=0)
    b = NYUDataset(realdata / "nyu", split="val").get(2, epoch=5)
    np.testing.assert_array_equal(a["sparse"], b["sparse"])
    np.testing.assert_array_equal(a["rgb"], b["rgb"])


def test_train_augmentation_consistent(tmp_path):
    root = tmp_path / "nyu"
    (root / "train" / "s").mkdir(parents=True)
    x = np.arange(640, dtype=np.float32)[None, :].repeat(480, 0)
    depth = 1.0 + x / 640 * 4.0                                    # left-to-right ramp, 1..5 m
    rgb = np.stack([x / 640 * 255, np.full_like(x, 128), 255 - x / 640 * 255]).astype(np.uint8)
    _write_h5(root / "train" / "s" / "00000.h5", rgb, depth)
    ds = NYUDataset(root, split="train", aug_color=False)
    seen_flip = set()
    for epoch in range(6):
        s = ds.get(0, epoch)
        gt, r = s["gt"][..., 0], s["rgb"][..., 0]
        m = gt > 0
        corr = np.corrcoef(r[m], gt[m])[0, 1]
        assert corr > 0.97, "rgb and depth get the same warp and flip"
        seen_flip.add(bool(gt[100, 10] > gt[100, 290]))
        # scale s in [1, 1.5] divides depth: values stay within [1/1.5, 5]
        assert gt[m].min() >= 1.0 / 1.5 - 1e-3 and gt[m].max() <= 5.0 + 1e-3
        np.testing.assert_array_equal(s["sparse"][s["sparse"] > 0], s["gt"][s["sparse"] > 0])
        # K follows the flip: the principal point stays near the centre, fx grows with the scale
        assert 259.4 <= s["K"][0, 0] <= 1.5 * 259.5 + 1e-3
    assert seen_flip == {True, False}
    a, b = ds.get(0, 1), ds.get(0, 1)
    np.testing.assert_array_equal(a["gt"], b["gt"])
    assert not np.array_equal(ds.get(0, 1)["sparse"], ds.get(0, 2)["sparse"])
    off = NYUDataset(root, split="train", augment=False)
    g = off.get(0)["gt"][..., 0]
    assert g.min() >= 1.0 and np.all(np.diff(g[50]) >= 0), "no augmentation: plain crop, no flip"


def test_train_layout_recursive(tmp_path):
    root = _synthetic_nyu(tmp_path / "nyu", n=3, split="train")
    ds = NYUDataset(root, split="train")
    assert len(ds) == 3
    assert ds.get(2)["rgb"].shape == (228, 304, 3)
    assert len(NYUDataset(root, split="train", max_samples=2)) == 2


def test_bad_h5_without_depth(tmp_path):
    p = tmp_path / "nyu" / "val" / "official" / "00000.h5"
    _write_h5(p, np.zeros((3, 48, 64), np.uint8), None, keys=("rgb",))
    with pytest.raises(DataError, match="00000.h5") as e:
        NYUDataset(tmp_path / "nyu", split="val").get(0)
    assert "depth" in str(e.value)
    _write_h5(p, None, np.ones((48, 64), np.float32), keys=("depth",))
    with pytest.raises(DataError, match=r"\['rgb'\].*00000.h5"):
        NYUDataset(tmp_path / "nyu", split="val").get(0)


def test_bad_sizes(tmp_path):
    p = tmp_path / "nyu" / "val" / "official" / "00000.h5"
    _write_h5(p, np.zeros((3, 48, 64), np.uint8), np.ones((40, 64), np.float32))
    with pytest.raises(DataError, match="different sizes.*00000.h5"):
        NYUDataset(tmp_path / "nyu", split="val").get(0)


def test_bad_millimetres(tmp_path):
    rgb, depth, _ = render_frame("indoor", 96, 128, seed=0, index=0)
    p = tmp_path / "nyu" / "val" / "official" / "00000.h5"
    _write_h5(p, (np.transpose(rgb, (2, 0, 1)) * 255).astype(np.uint8), depth * 1000.0)
    with pytest.raises(DataError, match="millimetres.*00000.h5"):
        NYUDataset(tmp_path / "nyu", split="val").get(0)


def test_bad_unreadable_and_missing(tmp_path):
    d = tmp_path / "nyu" / "val" / "official"
    d.mkdir(parents=True)
    (d / "00000.h5").write_bytes(b"not an h5 file")
    ds = NYUDataset(tmp_path / "nyu", split="val")
    with pytest.raises(DataError, match="cannot read h5.*00000.h5"):
        ds.get(0)
    (d / "00000.h5").unlink()
    with pytest.raises(DataError, match="not found.*00000.h5"):
        ds.get(0)


def test_bad_empty_or_missing_folder(tmp_path):
    (tmp_path / "nyu" / "val" / "official").mkdir(parents=True)
    with pytest.raises(DataError, match="no .h5"):
        NYUDataset(tmp_path / "nyu", split="val")
    with pytest.raises(DataError, match="train"):
        NYUDataset(tmp_path / "nyu", split="train")
    with pytest.raises(DataError):
        NYUDataset(tmp_path / "nowhere", split="val")
