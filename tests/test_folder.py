"""The user's own frames: folder layout, single-file pairs, units, bad input."""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prjax.data.folder import FolderDataset, default_intrinsics, load_frame
from prjax.errors import DataError, UsageError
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


# ============================================================ RGB-D recordings: rgb/ + gt/, no sparse/
def _holey(depth, index):
    """Stripe-shaped holes like a reprojected depth sensor's (every 4th column block), as on the HoloLens."""
    d = depth.copy()
    d[:, (np.arange(d.shape[1]) // 3) % 4 == index % 4] = 0
    return d


def _recording(root, n=6, h=64, w=96, scale=1000.0):
    """rgb/ + gt/ (millimetre PNGs with holes) + one K.txt: an RGB-D recording as a user has it."""
    K = None
    for i in range(n):
        rgb, _, depth, K = _frame(h, w, index=i)
        depth = np.minimum(_holey(depth, i), 60.0)
        _write(root, f"{i:05d}", rgb, None, depth, rgb_dir="rgb", scale=scale)
    np.savetxt(root / "K.txt", K.reshape(1, 9))
    return K


def _rec_ds(root, **kw):
    args = dict(depth_scale=1000.0, sparse="uniform", num_sparse=50)
    args.update(kw)
    return FolderDataset(root, **args)


def test_recording_draws_points_from_its_ground_truth(tmp_path):
    K = _recording(tmp_path)
    tr = _rec_ds(tmp_path, train=True, seed=3, density_range=(0.01, 0.05), patterns=("uniform", "scanlines"))
    assert len(tr) == 6 and tr.has_gt and tr.sparse_source == "patterns"
    a, b, c = tr.get(2, 0), tr.get(2, 0), tr.get(2, 1)
    np.testing.assert_array_equal(a["sparse"], b["sparse"])             # deterministic per (frame, epoch)
    assert not np.array_equal(a["sparse"], c["sparse"])                  # a new draw each epoch
    np.testing.assert_array_equal(_rec_ds(tmp_path, train=True, seed=3, density_range=(0.01, 0.05),
                                          patterns=("uniform", "scanlines")).get(2, 1)["sparse"], c["sparse"])
    for s in (a, c):
        on = s["sparse"] > 0
        assert on.sum() >= 8 and np.array_equal(s["sparse"][on], s["gt"][on])  # points only where gt has a value
    n = [int((tr.get(i, e)["sparse"] > 0).sum()) for i in range(6) for e in range(3)]
    assert min(n) >= 8 and max(n) <= 0.05 * 64 * 96 * 1.01 and len(set(n)) > 3          # densities vary
    np.testing.assert_allclose(a["K"], K, rtol=1e-5)                     # K.txt is every frame's K
    va = _rec_ds(tmp_path)                                               # evaluation draws: fixed, num_sparse
    np.testing.assert_array_equal(va.get(1, 0)["sparse"], va.get(1, 7)["sparse"])
    assert int((va.get(1)["sparse"] > 0).sum()) == 50
    assert va.get(1)["gt"].max() <= 60.0 and (va.get(1)["gt"] == 0).mean() > 0.2       # millimetres, holes kept
    lines = _rec_ds(tmp_path, eval_pattern="scanlines").get(1)["sparse"][..., 0] > 0
    assert lines.any(axis=1).sum() < 15                                  # a line-like evaluation pattern


def test_recording_split_by_name(tmp_path):
    _recording(tmp_path, n=8)
    names = lambda ds: [ds.name(i) for i in range(len(ds))]              # noqa: E731
    assert names(_rec_ds(tmp_path, frames=("00001-00003",))) == ["00001", "00002", "00003"]
    assert names(_rec_ds(tmp_path, frames=("00000", "0000[67]"))) == ["00000", "00006", "00007"]
    assert names(_rec_ds(tmp_path, exclude=("00002-00007",))) == ["00000", "00001"]
    with pytest.raises(DataError, match="'00009-00012' matches no frame"):
        _rec_ds(tmp_path, frames=("00009-00012",))
    from prjax.config import base_config
    from prjax.data.pipeline import make_dataset
    c = base_config()
    c.data.update_from_flattened_dict({"dataset": "folder", "path": str(tmp_path), "depth_scale": 1000.0,
                                       "train_frames": ("00000-00004",), "height": 0, "width": 0})
    assert names(make_dataset(c.data, "train", 0)) == ["00000", "00001", "00002", "00003", "00004"]
    assert names(make_dataset(c.data, "val", 0)) == ["00005", "00006", "00007"]     # the rest
    c.data.val_frames = ("00007",)
    assert names(make_dataset(c.data, "val", 0)) == ["00007"]
    assert len(make_dataset(c.data, "train", 0)) == 5


def test_recording_augmentation_and_working_size(tmp_path):
    K = _recording(tmp_path, h=72, w=108)
    ds = _rec_ds(tmp_path, train=True, augment=True, height=40, width=48, long_side=96)
    seen_zoom = False
    for e in range(6):
        s = ds.get(0, e)
        assert s["rgb"].shape == (40, 48, 3) and s["gt"].shape == (40, 48, 1)
        assert 0 <= s["rgb"].min() and s["rgb"].max() <= 1
        f = 96 / 108                                                     # the working size: 64x96
        seen_zoom |= s["K"][0, 0] > K[0, 0] * f * 1.02                   # zoomed in: fx grows with s
        assert K[0, 0] * f * 0.99 <= s["K"][0, 0] <= K[0, 0] * f * 1.51
        on = s["sparse"] > 0
        assert np.array_equal(s["sparse"][on], s["gt"][on])              # points follow the warped depth
    assert seen_zoom
    flips = _rec_ds(tmp_path, train=True, augment=True, long_side=96, aug_scale=False, aug_rotate=False,
                    aug_color=False)                                    # the window is the whole frame
    ref = _rec_ds(tmp_path, long_side=96).get(0)
    kinds = set()
    for e in range(8):
        s = flips.get(0, e)
        if np.array_equal(s["gt"], ref["gt"]):
            kinds.add("same")
        elif np.array_equal(s["gt"], ref["gt"][:, ::-1]):
            kinds.add("mirrored")
            np.testing.assert_allclose(s["K"][0, 2], 95 - ref["K"][0, 2], rtol=1e-5)
            np.testing.assert_allclose(s["rgb"], ref["rgb"][:, ::-1])
    assert kinds == {"same", "mirrored"}
    plain = _rec_ds(tmp_path, train=True, augment=False, height=40, width=48, long_side=96).get(0, 0)
    assert plain["gt"].shape == (40, 48, 1)
    full = _rec_ds(tmp_path, long_side=96).get(0)
    assert full["rgb"].shape == (64, 96, 3)                              # long side 96, aspect kept
    np.testing.assert_allclose(full["K"][0, 0], K[0, 0] * 96 / 108, rtol=1e-5)


def test_recording_unit_checks_fire(tmp_path, capsys):
    _recording(tmp_path)                                                 # millimetre PNGs ...
    FolderDataset(tmp_path, sparse="uniform")                            # ... read with the default 256
    err = capsys.readouterr().err
    assert "warning: 6 of 6 depth PNG(s) look like millimetres" in err and "--depth_scale 1000" in err
    _rec_ds(tmp_path)
    assert "warning" not in capsys.readouterr().err
    far = tmp_path / "far"
    rgb, _, depth, _ = _frame()
    _write(far, "a", rgb, None, np.full_like(depth, 200.0), rgb_dir="rgb", scale=256.0)
    with pytest.raises(DataError, match="median point 200 m away"):
        FolderDataset(far)


def test_holdout_scores_on_held_out_points():
    from prjax.data.pipeline import Holdout
    from prjax.data.sparse import holdout_split

    sp = np.zeros((40, 50, 1), np.float32)
    idx = np.random.default_rng(0).choice(2000, 300, replace=False)
    sp.reshape(-1)[idx] = np.linspace(1, 5, 300)
    rest, held = holdout_split(sp, 0.2, np.random.default_rng(1))
    assert int((held > 0).sum()) == 60 and int((rest > 0).sum()) == 240
    assert not ((rest > 0) & (held > 0)).any()
    np.testing.assert_array_equal(rest + held, sp)
    one = np.zeros_like(sp)
    one[3, 4] = 2.0
    assert (holdout_split(one, 0.9, np.random.default_rng(0))[0] > 0).sum() == 1   # one point stays an input

    class One:
        def __len__(self):
            return 2

        def get(self, i, epoch=0):
            return {"rgb": np.zeros((40, 50, 3), np.float32), "sparse": sp, "gt": np.zeros_like(sp),
                    "K": np.eye(3, dtype=np.float32), "name": str(i)}
    h = Holdout(One(), 0.25, seed=4)
    a, b = h.get(0), h.get(1)
    assert int((a["gt"] > 0).sum()) == 75 and np.array_equal(h.get(0)["gt"], a["gt"])
    assert not np.array_equal(a["gt"], b["gt"])                           # seeded by frame
    with pytest.raises(ValueError, match="--holdout must be a fraction"):
        Holdout(One(), 1.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), fraction=st.floats(0.05, 0.9), h=st.integers(2, 90))
def test_row_holdout_takes_whole_bands_of_rows_and_partitions_the_points(seed, fraction, h):
    from prjax.data.sparse import HOLDOUT_BAND_ROWS, holdout_rows_split

    rng = np.random.default_rng(seed)
    sp = np.where(rng.random((h, 30, 1)) < 0.1, rng.uniform(1, 60, (h, 30, 1)), 0).astype(np.float32)
    rest, held = holdout_rows_split(sp, fraction, np.random.default_rng(seed + 1))
    np.testing.assert_array_equal(rest + held, sp)                       # every point in exactly one of them
    assert not ((rest > 0) & (held > 0)).any()
    rows = (held > 0).any(axis=(1, 2))
    assert not ((rest > 0).any(axis=(1, 2)) & rows).any()                # a held-out row keeps no input point
    if (sp > 0).any():
        assert (rest > 0).any()                                          # at least one point stays an input
    if (sp > 0).sum() > 1 and h >= 2 * HOLDOUT_BAND_ROWS[1]:
        assert rows.any()                                                # some band is held out
    again = holdout_rows_split(sp, fraction, np.random.default_rng(seed + 1))
    np.testing.assert_array_equal(again[1], held)                        # seeded


def test_training_holdout_patterns_are_drawn_by_the_config():
    from prjax.data.pipeline import Holdout
    from prjax.data.sparse import holdout_draw

    sp = np.zeros((64, 40, 1), np.float32)
    sp[::3] = np.linspace(2, 9, 40)[None, :, None]                      # scan lines every 3rd row
    rest, held = holdout_draw(sp, 0.2, np.random.default_rng(0), "points")
    assert (held > 0).sum() == round(0.2 * (sp > 0).sum())
    kinds = set()
    for seed in range(12):                                               # "mixed": both kinds, per sample
        _, held = holdout_draw(sp, 0.3, np.random.default_rng(seed), "mixed")
        lines = (held > 0).any(axis=(1, 2))
        kinds.add(bool(((held > 0).sum(axis=(1, 2))[lines] == 40).all()))
    assert kinds == {True, False}

    class One:
        def __len__(self):
            return 1

        def get(self, i, epoch=0):
            return {"rgb": np.zeros((64, 40, 3), np.float32), "sparse": sp, "gt": np.zeros_like(sp), "name": "a"}
    h = Holdout(One(), 0.3, seed=2, per_epoch=True, pattern="rows")
    a = h.get(0, epoch=1)
    lines = (a["gt"] > 0).any(axis=(1, 2))
    assert lines.any() and ((a["gt"] > 0).sum(axis=(1, 2))[lines] == 40).all()   # whole scan lines held out
    np.testing.assert_array_equal(h.get(0, epoch=1)["gt"], a["gt"])      # resumable: same (frame, epoch) draw
    with pytest.raises(UsageError, match="holdout pattern 'lines'"):
        holdout_draw(sp, 0.2, np.random.default_rng(0), "lines")


@pytest.mark.parametrize("npy", [False, True])
def test_a_frame_whose_ground_truth_has_another_size_is_found_when_the_folder_is_opened(tmp_path, npy):
    """Issue 30: found by training only when drawn; now one DataError naming the frame when the dataset is built,
    from the file headers (PNG IHDR, .npy shape), for the ground truth and for the sparse depth."""
    _recording(tmp_path, n=4)
    bad = tmp_path / "gt" / "00002.png"
    bad.unlink()
    depth = np.full((30, 40), 2.0, np.float32)
    if npy:
        np.save(tmp_path / "gt" / "00002.npy", depth)
    else:
        cv2.imwrite(str(bad), (depth * 1000).astype(np.uint16))
    with pytest.raises(DataError) as e:
        FolderDataset(tmp_path, depth_scale=1000.0, sparse="uniform", check_depth_units=False)
    assert str(e.value) == (f"frame 00002: RGB and ground truth have different sizes: rgb 96x64, ground truth 40x30 "
                            f"(W x H): {tmp_path / 'gt' / ('00002.npy' if npy else '00002.png')}")


def test_image_size_reads_headers_only(tmp_path):
    from prjax.data.io import image_size

    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".jpg", ".bmp"):
        cv2.imwrite(str(tmp_path / f"a{ext}"), img)
        assert image_size(tmp_path / f"a{ext}") == (37, 53)
    cv2.imwrite(str(tmp_path / "d.png"), np.zeros((37, 53), np.uint16))
    np.save(tmp_path / "d.npy", np.zeros((37, 53, 1), np.float32))
    assert image_size(tmp_path / "d.png") == image_size(tmp_path / "d.npy") == (37, 53)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    assert image_size(tmp_path / "junk.png") is None


def test_a_dangling_symlink_is_named_as_one(tmp_path):
    """Issue 30: a dangling symbolic link was reported as a missing file (or, in a folder, skipped)."""
    from prjax.data.io import read_rgb
    from prjax.paths import not_found

    link = tmp_path / "a.png"
    link.symlink_to(tmp_path / "moved" / "a.png")
    msg = f"file {link} is a dangling symbolic link to {tmp_path / 'moved' / 'a.png'} (that target does not exist)"
    assert not_found(link) == msg and not_found(tmp_path / "b.png") == f"file not found: {tmp_path / 'b.png'}"
    with pytest.raises(DataError) as e:
        read_rgb(link)
    assert str(e.value) == msg
    _recording(tmp_path / "rec", n=3)
    gt = tmp_path / "rec" / "gt" / "00001.png"
    gt.unlink()
    gt.symlink_to(tmp_path / "gone.png")
    with pytest.raises(DataError, match=f"file {gt} is a dangling symbolic link to {tmp_path / 'gone.png'}"):
        FolderDataset(tmp_path / "rec", depth_scale=1000.0, sparse="uniform")


# ============================================================ resizing and zooming a folder of scans
def _points_at(sparse, size):
    """An independent per-point reference of prjax.data.io.resize_points: each point to its cell, averaged."""
    H, W = sparse.shape
    cells = {}
    for y, x in zip(*np.nonzero(sparse)):
        cells.setdefault((y * size[0] // H, x * size[1] // W), []).append(sparse[y, x])
    out = np.zeros(size, np.float32)
    for (y, x), v in cells.items():
        out[y, x] = np.mean(v)
    return out


def test_a_scan_keeps_its_points_when_its_frame_is_resized_or_zoomed(tmp_path):
    rgb, sparse, depth, _ = _frame(80, 120)
    _write(tmp_path, "f0", rgb, sparse, depth)
    K = FolderDataset(tmp_path).get(0)["K"]                              # no K.txt: the default
    sparse = np.round(sparse * 256) / 256                                # as stored
    small = _points_at(sparse, (40, 60))
    nearest = cv2.resize(sparse, (60, 40), interpolation=cv2.INTER_NEAREST)
    assert (small > 0).sum() > 2 * (nearest > 0).sum()                   # shrinking makes a scan denser
    got = FolderDataset(tmp_path, long_side=60).get(0)
    np.testing.assert_allclose(got["sparse"][..., 0], small, rtol=1e-6)
    np.testing.assert_allclose(got["K"][0, 0], K[0, 0] / 2, rtol=1e-5)
    # a zoom of 0.5 with a window of the whole zoomed frame: the same frame, drawn for training
    args = dict(train=True, augment=True, aug_flip=False, aug_color=False, height=40, width=60)
    z = FolderDataset(tmp_path, zoom_range=(0.5, 0.5), **args).get(0, 3)
    np.testing.assert_allclose(z["sparse"][..., 0], small, rtol=1e-6)
    np.testing.assert_allclose(z["K"], got["K"], rtol=1e-6)
    np.testing.assert_array_equal(z["gt"][..., 0], cv2.resize(np.round(depth * 256) / 256, (60, 40),
                                                              interpolation=cv2.INTER_NEAREST))   # depth unchanged
    ds = FolderDataset(tmp_path, zoom_range=(0.5, 1.0), **args)
    fx = [ds.get(0, e)["K"][0, 0] for e in range(6)]
    assert ds.get(0, 2)["K"][0, 0] == fx[2] and len(set(fx)) > 3        # per (frame, epoch), resumable
    assert K[0, 0] * 0.49 <= min(fx) and max(fx) <= K[0, 0] * 1.01
    assert FolderDataset(tmp_path, zoom_range=(0.5, 1.0), **dict(args, augment=False)).get(0, 2)["K"][0, 0] \
        == FolderDataset(tmp_path, **dict(args, augment=False)).get(0, 2)["K"][0, 0]   # no augmentation: no zoom
    # a frame that the smallest zoom makes smaller than the crop: refused when the folder is opened (issue 53,
    # item 4), naming the zoom the frames need (40/80 -> 0.50 rounded up) and the crop that fits
    with pytest.raises(DataError, match=r"frame f0 \(120x80\) is 30x20 at the smallest zoom of "
                                         r"data.zoom_range=\(0.25, 0.25\), smaller than the training crop 60x40 "
                                         r"\(W x H\): set data.height/data.width to at most 20/30"):
        FolderDataset(tmp_path, zoom_range=(0.25, 0.25), **args)
    with pytest.raises(DataError, match=r"\(0.25, 1.0\), smaller than the training crop 60x40 \(W x H\): raise "
                                         r"data.zoom_range's low end to at least 0.50"):
        FolderDataset(tmp_path, zoom_range=(0.25, 1.0), **args)
    with pytest.raises(DataError, match=r"frame f0 \(120x80\) is smaller than the training crop 200x40"):
        FolderDataset(tmp_path, **dict(args, width=200))
    with pytest.raises(DataError, match=r"zoom_range=\(1.0, 0.5\)"):
        FolderDataset(tmp_path, zoom_range=(1.0, 0.5))
    from prjax.config import base_config
    from prjax.data.pipeline import make_dataset
    c = base_config()
    c.data.update_from_flattened_dict({"dataset": "folder", "path": str(tmp_path), "train_frames": ("f0",),
                                       "val_frames": ("f0",), "height": 40, "width": 60, "aug_flip": False,
                                       "aug_color": False, "zoom_range": (0.5, 0.5)})
    np.testing.assert_allclose(make_dataset(c.data, "train", 0).get(0, 0)["K"], got["K"], rtol=1e-6)


def test_camera_effects_change_only_the_training_rgb_of_a_folder(tmp_path):
    """data.appearance_aug on a folder: the training RGB gets prjax.data.sensor.photometric (seeded per frame and
    epoch), the points, depth and K stay as without it; evaluation frames and the frames mixed in are untouched."""
    from prjax.config import base_config
    from prjax.data.pipeline import make_dataset
    rgb, sparse, depth, _ = _frame(80, 120)
    _write(tmp_path, "f0", rgb, sparse, depth)
    args = dict(train=True, augment=True, height=40, width=60)
    plain, cam = FolderDataset(tmp_path, **args), FolderDataset(tmp_path, appearance=True, **args)
    a, b = plain.get(0, 1), cam.get(0, 1)
    for k in ("sparse", "gt", "K"):
        np.testing.assert_array_equal(a[k], b[k])
    assert np.abs(a["rgb"] - b["rgb"]).mean() > 1e-3 and 0.0 <= b["rgb"].min() and b["rgb"].max() <= 1.0
    np.testing.assert_array_equal(cam.get(0, 1)["rgb"], b["rgb"])                       # resumable
    assert not np.array_equal(cam.get(0, 2)["rgb"], b["rgb"])                           # new effects every epoch
    np.testing.assert_array_equal(FolderDataset(tmp_path, appearance=True).get(0)["rgb"],
                                  FolderDataset(tmp_path).get(0)["rgb"])                # evaluation: none
    c = base_config()
    c.data.update_from_flattened_dict({"dataset": "folder", "path": str(tmp_path), "train_frames": ("f0",),
                                       "val_frames": ("f0",), "height": 40, "width": 60, "appearance_aug": True})
    np.testing.assert_array_equal(make_dataset(c.data, "train", 0).get(0, 1)["rgb"], b["rgb"])
    from prjax.data.pipeline import _mix_folder
    c.data.update_from_flattened_dict({"dataset": "synthetic", "mix_path": str(tmp_path), "mix_frames": ("f0",)})
    np.testing.assert_array_equal(_mix_folder(c.data, 0).get(0, 1)["rgb"], a["rgb"])    # the mix keeps its camera


def test_finetune_lidar_refuses_frames_its_smallest_zoom_makes_smaller_than_the_crop(tmp_path):
    """Issue 53, item 4: configs/finetune_lidar.py (128x256 windows, zoom 0.5-1.5) on 400x200 frames is refused
    when the training folder is opened, not at the step that first draws a small zoom (where a resume, seeded,
    dies again); the line names both fixes. 600x300 frames fit (0.5 x 300 = 150 >= 128)."""
    from conftest import config_with
    from prjax.data.pipeline import make_dataset
    for i in range(2):
        rgb, sparse, depth, _ = _frame(200, 400, index=i)
        _write(tmp_path / "small", f"{i:05d}", rgb, sparse, depth, scale=1000.0)
        rgb, sparse, depth, _ = _frame(300, 600, index=i)
        _write(tmp_path / "large", f"{i:05d}", rgb, sparse, depth, scale=1000.0)
    fields = {"data.train_frames": ("00000",), "data.val_frames": ("00001",)}
    c = config_with("finetune_lidar", {**fields, "data.path": str(tmp_path / "small")})
    with pytest.raises(DataError, match=r"frame 00000 \(400x200\) is 200x100 at the smallest zoom of "
                                         r"data.zoom_range=\(0.5, 1.5\), smaller than the training crop 256x128 "
                                         r"\(W x H\): raise data.zoom_range's low end to at least 0.64 .*set "
                                         r"data.height/data.width to at most 100/200"):
        make_dataset(c.data, "train", 0)
    c = config_with("finetune_lidar", {**fields, "data.path": str(tmp_path / "large")})
    assert make_dataset(c.data, "train", 0).get(0, 0)["rgb"].shape[:2] == (128, 256)
