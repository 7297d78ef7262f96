"""The procedural RGB-D generator: determinism, ranges, intrinsics, sky, LiDAR density, rate."""
import time

import numpy as np
import pytest

from prjax.data.synthetic import KITTI_K, NYU_K, SyntheticDataset, render_frame, synthetic_intrinsics


def _check_sample(s, h, w):
    assert s["rgb"].shape == (h, w, 3) and s["rgb"].dtype == np.float32
    assert s["sparse"].shape == (h, w, 1) and s["gt"].shape == (h, w, 1)
    assert s["K"].shape == (3, 3) and s["K"].dtype == np.float32
    assert 0.0 <= s["rgb"].min() and s["rgb"].max() <= 1.0
    sp, gt = s["sparse"], s["gt"]
    assert np.all(sp[sp > 0] == gt[sp > 0]), "sparse points must be ground-truth values"


def test_determinism_per_seed_and_index():
    a = SyntheticDataset("indoor", 8, 96, 128, seed=3)
    b = SyntheticDataset("indoor", 8, 96, 128, seed=3)
    s1, s2 = a.get(5), b.get(5)
    for k in ("rgb", "sparse", "gt", "K"):
        np.testing.assert_array_equal(s1[k], s2[k])
    assert s1["name"] == s2["name"]
    assert not np.array_equal(a.get(4)["rgb"], s1["rgb"])
    c = SyntheticDataset("indoor", 8, 96, 128, seed=4)
    assert not np.array_equal(c.get(5)["gt"], s1["gt"])


def test_train_sparse_changes_with_epoch_val_does_not():
    tr = SyntheticDataset("indoor", 4, 96, 128, seed=0, split="train")
    e0, e1 = tr.get(1, epoch=0), tr.get(1, epoch=1)
    np.testing.assert_array_equal(e0["gt"], e1["gt"])
    assert not np.array_equal(e0["sparse"], e1["sparse"])
    va = SyntheticDataset("indoor", 4, 96, 128, seed=0, split="val")
    np.testing.assert_array_equal(va.get(1, epoch=0)["sparse"], va.get(1, epoch=7)["sparse"])
    va2 = SyntheticDataset("indoor", 4, 96, 128, seed=0, split="val")
    np.testing.assert_array_equal(va.get(2)["sparse"], va2.get(2)["sparse"])


def test_train_and_val_scenes_differ():
    tr = SyntheticDataset("indoor", 4, 96, 128, seed=0, split="train")
    va = SyntheticDataset("indoor", 4, 96, 128, seed=0, split="val")
    for i in range(4):
        assert not np.array_equal(tr.get(i)["gt"], va.get(i)["gt"])


def test_indoor_ranges_and_sparse_count():
    ds = SyntheticDataset("indoor", 6, 228, 304, seed=1, num_sparse=500)
    for i in range(6):
        s = ds.get(i)
        _check_sample(s, 228, 304)
        gt = s["gt"][s["gt"] > 0]
        assert gt.size > 0.9 * 228 * 304
        assert gt.min() >= 0.5 and gt.max() <= 10.0
        assert int((s["sparse"] > 0).sum()) == 500
        assert s["rgb"].std() > 0.03  # textured, shaded, not flat


def test_outdoor_sky_has_no_depth_and_range():
    ds = SyntheticDataset("outdoor", 4, 88, 304, seed=2, sparse="lidar")
    for i in range(4):
        s = ds.get(i)
        _check_sample(s, 88, 304)
        gt = s["gt"][..., 0]
        assert gt.max() <= 80.0
        top = gt[: 88 // 5]
        assert (top == 0).mean() > 0.05, "sky (no depth) expected near the top"
        assert (gt[-10:] > 0).all(), "ground in front of the car"
        # depth grows upwards on the ground: bottom row nearer than the middle
        assert np.median(gt[-1]) < np.median(gt[60][gt[60] > 0])


def test_intrinsics_match_the_paper_crops():
    K = synthetic_intrinsics("indoor", 228, 304)
    np.testing.assert_allclose(K[0, 0], NYU_K[0, 0] / 2, rtol=1e-6)
    np.testing.assert_allclose(K[1, 1], NYU_K[1, 1] / 2, rtol=1e-6)
    np.testing.assert_allclose(K[0, 2], (NYU_K[0, 2] + 0.5) / 2 - 0.5 - 8, rtol=1e-6)
    np.testing.assert_allclose(K[1, 2], (NYU_K[1, 2] + 0.5) / 2 - 0.5 - 6, rtol=1e-6)
    for h in (256, 352):
        K = synthetic_intrinsics("outdoor", h, 1216)
        np.testing.assert_allclose(K[0, 0], 721.5377, rtol=1e-6)
        np.testing.assert_allclose(K[0, 2], KITTI_K[0, 2] - 13, rtol=1e-6)
        np.testing.assert_allclose(K[1, 2], KITTI_K[1, 2] - (375 - h), rtol=1e-6)


def test_depth_consistent_with_intrinsics():
    # the road seen through K: back-projected bottom rows lie ~1.65 m below the camera
    for index in range(3):
        rgb, depth, K = render_frame("outdoor", 64, 216, seed=5, index=index)
        v = np.arange(56, 64)[:, None]
        y = (v - K[1, 2]) / K[1, 1] * depth[56:64]
        assert 1.45 < np.median(y[depth[56:64] > 0]) < 1.85


def test_lidar_density_like_kitti():
    """A simulated HDL-64E scan: 4-5 % valid pixels at 1216x352 (KITTI velodyne_raw ~4-5 %)."""
    ds = SyntheticDataset("outdoor", 3, 352, 1216, seed=0, sparse="lidar")
    dens = [float((ds.get(i)["sparse"] > 0).mean()) for i in range(2)]
    assert all(0.035 <= d <= 0.055 for d in dens), dens
    s = ds.get(0)
    rows = (s["sparse"][..., 0] > 0).sum(1)
    assert rows[:60].sum() == 0, "no LiDAR points above the top beam (+2 deg)"


def test_rate_soft_bound():
    ds = SyntheticDataset("indoor", 32, 228, 304, seed=0)
    ds.get(0)
    t, c = time.perf_counter(), time.process_time()
    n = 10
    for i in range(n):
        ds.get(i)
    wall = n / (time.perf_counter() - t)
    cpu = n / max(time.process_time() - c, 1e-9)  # one-core rate, robust to a loaded machine
    assert max(wall, cpu) >= 5.0, f"{wall:.1f} samples/s wall, {cpu:.1f} per CPU second"


def test_bad_arguments():
    with pytest.raises(ValueError):
        SyntheticDataset("moon")
    with pytest.raises(ValueError):
        SyntheticDataset(split="test")
    with pytest.raises(ValueError):
        SyntheticDataset(sparse="given")
    with pytest.raises(IndexError):
        SyntheticDataset(size=2).get(2)


# ------------------------------------------------------------------ options that make frames more like real ones
REAL = dict(density_range=(0.002, 0.05), patterns=("uniform", "scanlines", "keypoints"), sensor=True,
            appearance=True, clutter=True)


def test_realism_options_train_and_val():
    tr = SyntheticDataset("indoor", 12, 96, 128, seed=0, num_sparse=89, **REAL)
    counts = []
    for i in range(12):
        s = tr.get(i)
        _check_sample(s, 96, 128)
        n = int((s["sparse"] > 0).sum())
        counts.append(n)
        assert n <= 0.05 * 96 * 128 + 1
        assert 0.3 < float((s["gt"] > 0).mean()) < 1.0       # sensor holes, but mostly valid
    assert len(set(counts)) > 6 and min(counts) >= 8, counts  # a density per frame
    assert tr.get(3, epoch=0)["rgb"].tobytes() != tr.get(3, epoch=1)["rgb"].tobytes()   # camera effects vary
    np.testing.assert_array_equal(tr.get(3, epoch=1)["gt"], tr.get(3, epoch=1)["gt"])     # deterministic
    va = SyntheticDataset("indoor", 4, 96, 128, seed=0, split="val", num_sparse=89, **REAL)
    for i in range(4):
        s = va.get(i)
        assert int((s["sparse"] > 0).sum()) == 89                   # validation: num_sparse uniform points
        np.testing.assert_array_equal(s["gt"], va.get(i, epoch=5)["gt"])
    with pytest.raises(ValueError, match="patterns"):
        SyntheticDataset(patterns=("spiral",))
    with pytest.raises(ValueError, match="density_range"):
        SyntheticDataset(density_range=(0.0, 0.1))


def test_clutter_rooms_are_deeper_and_fuller():
    def stats(clutter):
        ds = SyntheticDataset("indoor", 24, 48, 64, seed=1, split="val", clutter=clutter)
        far = [float(ds.get(i)["gt"].max()) for i in range(24)]
        return np.percentile(far, 90), np.percentile(far, 10)
    (hi_c, lo_c), (hi_b, lo_b) = stats(True), stats(False)
    assert hi_c > hi_b and lo_c < lo_b + 0.5, (hi_c, hi_b, lo_c, lo_b)
