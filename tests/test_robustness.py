"""prjax/robustness.py: every protocol on a hand-made case (density cap, patterns, rings of a synthetic
scan with known elevations, exact outlier fraction, depth-proportional noise, sparsification / AUSE and
the reliability diagram by hand), the ring finder on the real KITTI scans of ../shared/realdata, and the
report end to end on the session's tiny checkpoint (two runs give identical numbers; the command line;
a regression network skips the calibration part).

Compile budget: the network runs at the tiny checkpoint's 32x48 only.
"""
import copy
import dataclasses
import json
import math

import numpy as np
import pytest

from conftest import call_main

from prjax import robustness as rb
from prjax.robustness import run as rb_run
from prjax.checkpoint import load_checkpoint
from prjax.data.io import read_depth_png, read_intrinsics_txt, read_kitti_calib
from prjax.data.sparse import PATTERNS, uniform_sparse
from prjax.errors import UsageError
from prjax.tools import robustness as rb_cli

KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.8540], [0.0, 0.0, 1.0]])
KITTI_SHAPE = (375, 1242)


# ============================================================================ seeding
def test_protocol_rng_depends_only_on_its_key():
    a = rb.protocol_rng(3, 7, "density", 500).random(5)
    assert np.array_equal(a, rb.protocol_rng(3, 7, "density", 500).random(5))
    for other in (rb.protocol_rng(4, 7, "density", 500), rb.protocol_rng(3, 8, "density", 500),
                  rb.protocol_rng(3, 7, "outliers", 500), rb.protocol_rng(3, 7, "density", 50)):
        assert not np.array_equal(a, other.random(5))
    with pytest.raises(ValueError, match="protocol"):
        rb.protocol_rng(0, 0, "no_such_protocol")


def test_select_frames_is_a_seeded_sorted_subset():
    a = rb.select_frames(100, 10, seed=1)
    assert a == rb.select_frames(100, 10, seed=1) and a == sorted(a) and len(set(a)) == 10
    assert all(0 <= i < 100 for i in a) and a != rb.select_frames(100, 10, seed=2)
    assert rb.select_frames(4, 10) == [0, 1, 2, 3] and rb.select_frames(4, 0) == [0, 1, 2, 3]


# ============================================================================ 1, 2: draws
def holey_gt(shape=(20, 30), valid=None, seed=0):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(1.0, 9.0, shape).astype(np.float32)
    if valid is not None:
        keep = np.zeros(gt.size, bool)
        keep[rng.choice(gt.size, valid, replace=False)] = True
        gt[~keep.reshape(shape)] = 0
    return gt[..., None]


def test_density_draw_is_capped_at_the_valid_pixels():
    gt = holey_gt(valid=37)
    for num, want in ((5, 5), (37, 37), (50, 37), (20000, 37)):
        sp = uniform_sparse(gt, num, rb.protocol_rng(0, 0, "density", num))
        assert int((sp > 0).sum()) == want
        assert np.array_equal(sp[sp > 0], gt[sp > 0])          # points are ground-truth pixels


def test_patterns_draw_the_same_count_of_valid_points():
    gt = holey_gt((60, 80), valid=3000)
    rgb = np.random.default_rng(1).random((60, 80, 3)).astype(np.float32)
    counts = {}
    for k, p in enumerate(PATTERNS):
        sp = rb.pattern_sparse(p, gt, rgb, 200, rb.protocol_rng(0, 0, "patterns", k))
        on = sp[..., 0] > 0
        assert np.array_equal(sp[on], gt[on]) and (gt[on] > 0).all()
        counts[p] = int(on.sum())
        if p == "scanlines":                                   # points on a few rows only
            assert 0 < on.any(axis=1).sum() <= round(math.sqrt(200 * 60 / 80)) + 1
    assert counts["uniform"] == counts["keypoints"] == 200
    assert 100 <= counts["scanlines"] <= 300
    with pytest.raises(UsageError, match="pattern"):
        rb.pattern_sparse("spiral", gt, rgb, 10, np.random.default_rng(0))


# ============================================================================ 3: LiDAR rings
def _rotation(roll, pitch):
    """The module's documented convention: rotate by roll about z, then by pitch about x (degrees)."""
    r, p = np.radians(roll), np.radians(pitch)
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return rx @ rz


def synthetic_scan(elevations, *, roll=0.0, pitch=0.0, height=0.0, seed=0):
    """A projected scan of a LiDAR with beams at ``elevations`` (deg, descending), one return per
    0.17 deg of azimuth at a random range of 6-60 m, the LiDAR at KITTI_LIDAR_OFFSET raised by
    ``height`` and rotated by roll / pitch; nearest point per pixel. -> (sparse (H, W), true ring (H, W))."""
    h, w = KITTI_SHAPE
    rng = np.random.default_rng(seed)
    el = np.radians(np.asarray(elevations, np.float64))[:, None]
    az = np.radians(np.arange(-45.0, 45.0, 0.17))[None, :]
    r = rng.uniform(6.0, 60.0, (el.shape[0], az.shape[1]))
    lidar = np.stack([r * np.cos(el) * np.sin(az), -r * np.sin(el) * np.ones_like(az), r * np.cos(el) * np.cos(az)],
                     axis=-1).reshape(-1, 3)
    origin = np.asarray(rb.KITTI_LIDAR_OFFSET) - np.array([0.0, height, 0.0])
    cam = lidar @ _rotation(roll, pitch) + origin                # inverse of p_l = R (p_c - origin)
    ring = np.repeat(np.arange(el.shape[0]), az.shape[1])
    u = np.round(KITTI_K[0, 0] * cam[:, 0] / cam[:, 2] + KITTI_K[0, 2]).astype(int)
    v = np.round(KITTI_K[1, 1] * cam[:, 1] / cam[:, 2] + KITTI_K[1, 2]).astype(int)
    ok = (cam[:, 2] > 0.5) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix, z, ring = v[ok] * w + u[ok], cam[ok, 2], ring[ok]
    order = np.lexsort((z, pix))                                 # per pixel, nearest first
    first = np.ones(order.size, bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    keep = order[first]
    sparse = np.zeros(h * w, np.float32)
    true = np.full(h * w, -1)
    sparse[pix[keep]], true[pix[keep]] = z[keep], ring[keep]
    return sparse.reshape(h, w), true.reshape(h, w)


# an HDL-64E-like layout, all inside the KITTI image: 20 beams 0.35 deg apart, 14 beams 0.5 deg apart
ELEVATIONS = np.concatenate([2.0 - 0.35 * np.arange(20), 2.0 - 0.35 * 19 - 0.5 * np.arange(1, 15)])


def test_rings_of_a_synthetic_scan_with_known_elevations():
    sparse, true = synthetic_scan(ELEVATIONS)
    rs = rb.find_rings(sparse, KITTI_K)
    assert rs.num_rings == len(ELEVATIONS) == 34
    assert np.array_equal(rs.ring, true)                          # every point in its own ring, numbered from the top
    assert np.abs(rs.elevations - ELEVATIONS).max() < 0.05
    assert abs(rs.alignment.roll) < 0.1 and abs(rs.alignment.height) < 0.03
    assert rs.ring.shape == sparse.shape and rs.ring.dtype == np.int32
    half = rb.reduce_beams(sparse, rs, 2)
    assert np.array_equal(half > 0, (true >= 0) & (true % 2 == 0))  # exactly the even rings
    assert np.array_equal(half[half > 0], sparse[half > 0])
    assert np.array_equal(rb.reduce_beams(sparse, rs, 1), sparse)
    with pytest.raises(UsageError):
        rb.reduce_beams(sparse, rs, 0)


def test_alignment_recovers_a_tilted_lidar_with_a_raised_origin():
    sparse, true = synthetic_scan(ELEVATIONS, roll=0.6, pitch=0.5, height=0.2, seed=1)
    raw = rb.find_rings(sparse, KITTI_K, align=False)
    assert not np.array_equal(raw.ring, true)                     # the tilt smears the rings: labels go wrong
    rs = rb.find_rings(sparse, KITTI_K)
    a = rs.alignment
    assert abs(a.roll - 0.6) <= 0.06 and abs(a.pitch - 0.5) <= 0.2 and abs(a.height - 0.2) <= 0.03, a
    assert rs.num_rings == 34 and np.array_equal(rs.ring, true)
    assert math.isnan(rb.align_lidar(np.zeros((4, 4)), KITTI_K).sharpness)  # too few points: no alignment


def _calibration_roll_pitch(calib):
    """Roll and pitch (deg) of the LiDAR against the rectified camera, in the module's convention."""
    m = read_kitti_calib(calib)
    rect_from_velo = m["R0_rect"].reshape(3, 3) @ m["Tr_velo_to_cam"].reshape(3, 4)[:, :3]
    axes = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]])         # velodyne (x fwd, y left, z up) -> (right, down, fwd)
    row = (axes @ rect_from_velo.T)[1]                           # = (cos p sin r, cos p cos r, -sin p)
    pitch = -np.degrees(np.arcsin(row[2]))
    return np.degrees(np.arcsin(row[0] / np.cos(np.radians(pitch)))), pitch


def test_rings_of_real_kitti_scans(realdata):
    root = realdata / "kitti" / "lidar_frames"
    lines = []
    for scan in sorted((root / "velodyne_raw").glob("*.png")):
        sparse = read_depth_png(scan, 256.0)
        K = read_intrinsics_txt(root / "intrinsics" / f"{scan.stem}.txt")
        rs = rb.find_rings(sparse, K)
        n = int((sparse > 0).sum())
        kept = [int((rb.reduce_beams(sparse, rs, k) > 0).sum()) / n for k in (2, 4, 8)]
        roll, pitch = _calibration_roll_pitch(root / "calib" / f"{scan.stem}.txt")
        a = rs.alignment
        # one laser sweeps each azimuth once: a right ring has about one point per image column
        v, u = np.nonzero(rs.ring >= 0)
        per_col = np.bincount(rs.ring[v, u] * sparse.shape[1] + u)
        doubles = float((per_col > 1).sum() / (per_col > 0).sum())
        lines.append(f"{scan.stem}: {rs.num_rings} rings, {n} points, keep every 2nd/4th/8th ring: "
                     f"{kept[0]:.3f}/{kept[1]:.3f}/{kept[2]:.3f} of the points; alignment roll {a.roll:.2f} "
                     f"(calib {roll:.2f}), pitch {a.pitch:.2f} (calib {pitch:.2f}), height {a.height:.3f} m; "
                     f"{100 * doubles:.2f} % of ring-columns with 2+ points")
        assert 40 <= rs.num_rings <= 64                              # 46 measured: the rings inside the image
        assert 0.45 <= kept[0] <= 0.55 and 0.2 <= kept[1] <= 0.3
        assert abs(a.roll - roll) < 0.1 and abs(a.pitch - pitch) < 0.25
        assert doubles < 0.02
        assert np.all(np.diff(rs.elevations) < 0)                   # numbered from the top
    print("\n" + "\n".join(lines))


# ============================================================================ 4: outliers, noise
def test_outliers_replace_an_exact_fraction_of_the_points():
    gt = holey_gt((40, 50), valid=1500, seed=2)
    sp = uniform_sparse(gt, 200, np.random.default_rng(0))
    lo, hi = gt[gt > 0].min(), gt[gt > 0].max()
    assert [rb.outlier_count(50, f) for f in (0.01, 0.05, 0.07, 0.1)] == [1, 3, 4, 5]   # 0.5 and 3.5 round up
    for f, want in ((0.01, 2), (0.05, 10), (0.10, 20), (0.123, 25), (1.0, 200)):
        out = rb.add_outliers(sp, gt, f, rb.protocol_rng(0, 0, "outliers", 1))
        assert out.shape == sp.shape and np.array_equal(out > 0, sp > 0)     # same pixels
        changed = out != sp
        assert int(changed.sum()) == want
        assert (out[changed] >= lo).all() and (out[changed] <= hi).all()
    assert np.array_equal(rb.add_outliers(sp, gt, 0.0, np.random.default_rng(0)), sp)
    with pytest.raises(UsageError):
        rb.add_outliers(sp, gt, 1.5, np.random.default_rng(0))


def test_depth_noise_is_proportional_to_depth():
    sp = np.zeros((200, 200, 1), np.float32)
    sp[::2, :, 0] = 10.0
    sp[1::2, :, 0] = 40.0
    assert np.array_equal(rb.add_depth_noise(sp, 0.0, np.random.default_rng(0)), sp)
    out = rb.add_depth_noise(sp, 0.05, np.random.default_rng(0))
    assert np.array_equal(out > 0, sp > 0)
    for d in (10.0, 40.0):
        ratio = out[sp == d] / d - 1.0
        assert abs(ratio.std() - 0.05) < 0.002 and abs(ratio.mean()) < 0.002    # 20000 points each
    big = rb.add_depth_noise(sp, 2.0, np.random.default_rng(0))
    assert (big[sp > 0] >= 0.01 * sp[sp > 0] - 1e-6).all()                  # floored, never "no point"


# ============================================================================ 5: calibration
def test_sparsification_curve_by_hand():
    err = np.array([1.0, -2.0, 3.0, -4.0])
    f = np.array([0.0, 0.25, 0.5, 0.75])
    oracle = rb.sparsification_curve(err, -np.abs(err), f)
    np.testing.assert_allclose(oracle, [math.sqrt(30 / 4), math.sqrt(14 / 3), math.sqrt(5 / 2), 1.0])
    conf = np.array([0.9, 0.1, 0.5, 0.8])          # removed first: pixel 1 (|e| 2), then 2 (3), then 3 (4)
    model = rb.sparsification_curve(err, conf, f)
    np.testing.assert_allclose(model, [math.sqrt(30 / 4), math.sqrt(26 / 3), math.sqrt(17 / 2), 1.0])
    want = 0.25 * float(np.sum(model - oracle))
    assert rb.ause(model, oracle, f) == pytest.approx(want) and want > 0
    assert len(rb.sparsification_curve(err, conf)) == 100   # default fractions 0, 0.01, ..., 0.99


def test_ause_is_zero_for_the_oracle_order_and_positive_otherwise():
    rng = np.random.default_rng(0)
    err = rng.normal(0, 1, 5000)
    f = rb.sparsification_fractions(100)
    oracle = rb.sparsification_curve(err, -np.abs(err), f)
    same_order = rb.sparsification_curve(err, np.exp(-3 * np.abs(err)), f)     # any decreasing map of |e|
    assert rb.ause(same_order, oracle, f) == 0.0
    worst = rb.sparsification_curve(err, np.abs(err), f)
    rand = rb.sparsification_curve(err, rng.permutation(err.size), f)
    assert rb.ause(worst, oracle, f) > rb.ause(rand, oracle, f) > 0
    assert np.all(np.diff(oracle) <= 1e-12)                                  # the oracle only improves


def test_reliability_diagram_by_hand():
    conf = np.array([0.05, 0.15, 0.15, 0.95, 1.0])
    correct = np.array([False, True, False, True, True])
    r = rb.reliability(conf, correct, bins=10)
    assert r["count"] == [1, 2, 0, 0, 0, 0, 0, 0, 0, 2]
    assert r["accuracy"][1] == 0.5 and r["accuracy"][9] == 1.0 and r["accuracy"][2] is None
    assert r["confidence"][9] == pytest.approx(0.975)
    assert r["ece"] == pytest.approx((0.05 + 2 * 0.35 + 2 * 0.025) / 5)
    assert r["accuracy_all"] == pytest.approx(0.6)


def test_calibration_frame_planes_and_ause():
    planes = np.array([1.0, 2.0, 3.0, 4.0], np.float32)
    gt = np.array([[1.1, 2.2, 2.9, 3.8], [0.0, 1.9, 3.2, 4.0]], np.float32)[..., None]   # planes 0 1 2 3 / - 1 2 3
    plane_index = np.array([[0, 1, 1, 3], [0, 2, 2, 0]])[..., None]                      # 4 of the 7 valid right
    pred = gt + np.array([[0.1, -0.5, 0.3, 0.2], [9.0, 0.4, -0.6, 0.05]], np.float32)[..., None]
    conf = -np.abs(pred - gt)                                                         # the oracle order
    c = rb.calibration_frame(pred, gt, conf, plane_index, planes, np.random.default_rng(0),
                             fractions=rb.sparsification_fractions(100))
    assert c["confidence"].size == 7                                                # gt 0 is left out
    assert c["correct"].tolist() == [True, True, False, True, False, True, False]
    assert c["ause"] == 0.0 and c["ause_abs"] == 0.0 and c["curves_normalised"]["model"][0] == 1.0
    err = (pred - gt)[gt > 0]
    assert c["rmse"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-6)


# ============================================================================ the report
def _numbers(res):
    """The result dict without what may differ between two runs (time, output folder)."""
    return {k: v for k, v in json.loads(json.dumps(res, default=str)).items() if k not in ("seconds", "command")}


@pytest.mark.slow(reason="the whole report, twice")
def test_report_end_to_end_and_deterministic(tiny_workdir, tmp_path):
    ck = load_checkpoint(tiny_workdir)
    a = rb.run_robustness(ck, tmp_path / "a", dataset="synthetic", quick=True, verbose=False)
    b = rb.run_robustness(ck, tmp_path / "b", dataset="synthetic", quick=True, verbose=False)
    assert _numbers(a) == _numbers(b)                                # same frames, same draws, same numbers
    files = {p.name for p in (tmp_path / "a").iterdir()}
    assert {"robustness.md", "robustness.json", "density.png", "patterns.png", "noise.png", "sparsification.png",
            "reliability.png"} <= files and "beams.png" not in files  # indoor: no LiDAR input
    saved = json.loads((tmp_path / "a" / "robustness.json").read_text())
    assert _numbers(saved) == _numbers(a)
    P = a["protocols"]
    assert len(a["frames"]) == rb.QUICK.max_frames and a["methods"].keys() == {"prnet", "linear", "classical",
                                                                              "nearest", "mean_sparse"}
    dens = {r["setting"]: r for r in P["density"]["settings"]}
    assert list(dens) == list(rb.QUICK.densities)
    assert dens[5]["points"] == [5, 5] and dens[5000]["capped_frames"] == 2    # 32x48 = 1536 pixels at most
    assert max(dens[5000]["points"]) <= 32 * 48
    n0 = P["standard"]["settings"][0]["points"]
    out5 = P["outliers"]["settings"][1]
    assert out5["setting"] == 0.05 and out5["replaced"] == [rb.outlier_count(n, 0.05) for n in n0]
    assert P["outliers"]["settings"][0]["metrics"] == P["standard"]["settings"][0]["metrics"]
    assert "skipped" in P["beams"] and "not a LiDAR scan" in P["beams"]["skipped"]
    cal = P["calibration"]
    assert len(cal["fractions"]) == 100 and cal["curves_normalised"]["model"][0] == pytest.approx(1.0)
    assert cal["ause"] >= 0 and math.isfinite(cal["aurg"])
    assert sum(cal["reliability"]["count"]) == sum(f["pixels"] for f in cal["per_frame"])
    for r in P["density"]["settings"] + P["patterns"]["settings"]:
        assert all(v["rmse"] is not None and math.isfinite(v["rmse"]) for v in r["metrics"].values())
    md = (tmp_path / "a" / "robustness.md").read_text()
    for head in ("## 1. Density", "## 2. Patterns", "## 3. Fewer LiDAR beams", "## 4. Outliers and noise",
                 "## 5. Confidence calibration", "AUSE (normalised)", "![density](density.png)"):
        assert head in md
    assert "(capped on 2 of 2 frames)" in md


@pytest.mark.slow(reason="trains a regression network")
def test_regression_network_skips_the_calibration(tiny_workdir, tmp_path, monkeypatch):
    ck = load_checkpoint(tiny_workdir)
    cfg = copy.deepcopy(ck.config)
    cfg.model.name = "regression"
    reg = dataclasses.replace(ck, config=cfg)

    def depth_only(model_config):           # a regression network's outputs: depth and nothing else
        assert model_config.name == "regression"
        return lambda variables, rgb, sparse: {"depth": np.full(sparse.shape, 2.0, np.float32)}

    monkeypatch.setattr(rb_run, "inference_fn", depth_only)
    res = rb.run_robustness(reg, tmp_path, dataset="synthetic", quick=True, verbose=False)
    assert "regression network: it has no per-pixel confidence" in res["protocols"]["calibration"]["skipped"]
    assert "regression" in res["methods"] and "sparsification.png" not in {p.name for p in tmp_path.iterdir()}
    assert "Not measured: the checkpoint is a regression network" in (tmp_path / "robustness.md").read_text()


@pytest.mark.slow(reason="the command in its own Python process")
def test_command_line(tiny_workdir, tmp_path, capsys):
    out = tmp_path / "cli"
    code, stdout, err = call_main(rb_cli.main, ["--checkpoint", tiny_workdir, "--dataset", "synthetic", "--quick",
                                                "--max_frames", "1", "--out", out], capsys)
    assert code == 0, err
    res = json.loads((out / "robustness.json").read_text())
    assert len(res["frames"]) == 1 and res["command"].startswith("python -m prjax.robustness")
    assert "wrote" in stdout
    code, _, err = call_main(rb_cli.main, ["--checkpoint", tiny_workdir, "--max_frames", "-1", "--out", out], capsys)
    assert code == 2 and "--max_frames" in err
    code, _, err = call_main(rb_cli.main, ["--checkpoint", tmp_path / "none", "--out", out], capsys)
    assert code == 2 and "checkpoint not found" in err


@pytest.mark.slow(reason="compiles the network at a folder's size")
def test_frames_without_ground_truth_are_an_error(tiny_workdir, realdata, tmp_path, capsys):
    code, _, err = call_main(rb_cli.main, ["--checkpoint", tiny_workdir, "--dataset", "folder", "--data_path",
                                           realdata / "kitti" / "lidar_frames", "--out", tmp_path], capsys)
    assert code == 2 and "has ground truth" in err and "Traceback" not in err


def test_out_is_checked_before_the_sweep_and_foreign_files_are_kept(tmp_path):
    """Issue 53, item 5: an --out that is a file (or lies under one), or that holds report files prjax robustness
    did not write, is refused before the checkpoint is even read; its own report is replaced, and --overwrite
    replaces the others."""
    from prjax.errors import CheckpointError, UsageError
    none = tmp_path / "no_checkpoint"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "robustness.json").write_text('{"my": "numbers"}')
    (mine / "noise.png").write_bytes(b"my plot")
    with pytest.raises(UsageError, match=r"already holds robustness.json, noise.png, not written by prjax "
                                         r"robustness: pass --overwrite"):
        rb.run_robustness(none, mine)
    assert (mine / "robustness.json").read_text() == '{"my": "numbers"}'
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(UsageError, match=r"a_file is a file: give a folder"):
        rb.run_robustness(none, tmp_path / "a_file")
    with pytest.raises(UsageError, match=r"lies under the file .*a_file"):
        rb.run_robustness(none, tmp_path / "a_file" / "sub")
    with pytest.raises(CheckpointError):                       # past the check: --overwrite
        rb.run_robustness(none, mine, overwrite=True)
    ours = tmp_path / "ours"
    ours.mkdir()
    (ours / "robustness.json").write_text(json.dumps({"protocols": {}, "settings": {}}))
    (ours / "noise.png").write_bytes(b"an earlier run's plot")
    with pytest.raises(CheckpointError):                       # past the check: an earlier robustness report
        rb.run_robustness(none, ours)
