"""User depth files that must not pass silently (prjax/data/units.py): a wrong --depth_scale caught
where the user's depth files come in (load_frame, FolderDataset and so evaluate, predict), correct
frames passing quietly; NaN / inf in .npy inputs counted.

No network here: evaluate runs --baselines_only, predict is exercised up to its frame loading
(tests/test_predict.py runs the network on the same checks).
"""
import cv2
import numpy as np
import pytest

from conftest import call_main

from prjax import predict
from prjax.data.folder import FolderDataset, load_frame
from prjax.data.synthetic import render_frame
from prjax.errors import DataError
from prjax.tools import evaluate as evaluate_cli

H, W = 40, 50


def scene(kind="indoor", index=0, density=0.1):
    """(rgb uint8, sparse m, gt m) of a small synthetic frame; the sparse points are drawn from gt."""
    rgb, depth, _ = render_frame(kind, H, W, seed=5, index=index)
    sparse = np.where(np.random.default_rng(index).random(depth.shape) < density, depth, 0).astype(np.float32)
    return (rgb * 255).astype(np.uint8), sparse, depth.astype(np.float32)


def write_depth(path, depth_m, scale=None):
    """A .npy in metres (scale None) or a 16-bit PNG of round(m x scale)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if scale is None:
        np.save(path.with_suffix(".npy"), depth_m)
        return path.with_suffix(".npy")
    p = path.with_suffix(".png")
    assert cv2.imwrite(str(p), np.clip(np.round(depth_m * scale), 0, 65535).astype(np.uint16))
    return p


def write_folder(root, n=3, kind="indoor", sparse_scale=1000.0, gt_scale=1000.0):
    """An image/ sparse/ gt/ folder of n frames (scale None = .npy metres; gt_scale False = no gt/)."""
    for i in range(n):
        rgb, sp, gt = scene(kind, i)
        (root / "image").mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(root / "image" / f"f{i}.png"), rgb)
        write_depth(root / "sparse" / f"f{i}", sp, sparse_scale)
        if gt_scale is not False:
            write_depth(root / "gt" / f"f{i}", gt, gt_scale)
    return root


def warnings_in(err):
    return [line for line in err.splitlines() if line.startswith("warning:")]


# ------------------------------------------------------------------ rule 1: ground truth vs sparse
def test_ground_truth_in_other_units_than_the_sparse_input_is_an_error(tmp_path):
    rgb, sp, gt = scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    sp_npy = write_depth(tmp_path / "sp", sp)                      # metres
    gt_mm = write_depth(tmp_path / "gt_mm", gt, 1000.0)            # millimetres, read with the default 256
    with pytest.raises(DataError, match=r"factor 3\.9.*\(= 1000/256\).*--depth_scale 1000 .*gt_mm\.png"):
        load_frame(tmp_path / "rgb.png", sp_npy, gt_mm)
    assert load_frame(tmp_path / "rgb.png", sp_npy, gt_mm, depth_scale=1000.0)["gt"].max() > 0
    # a millimetre sparse PNG against a .npy ground truth in metres
    sp_mm = write_depth(tmp_path / "sp_mm", sp, 1000.0)
    gt_npy = write_depth(tmp_path / "gt", gt)
    with pytest.raises(DataError, match=r"sparse PNG reads right with --depth_scale 1000"):
        load_frame(tmp_path / "rgb.png", sp_mm, gt_npy)
    # two PNGs of different scales: one --depth_scale cannot read both
    gt_256 = write_depth(tmp_path / "gt_256", gt, 256.0)
    with pytest.raises(DataError, match=r"factor 0\.256 \(= 256/1000\).*different scales"):
        load_frame(tmp_path / "rgb.png", sp_mm, gt_256, depth_scale=1000.0)


def test_folder_dataset_refuses_mixed_units_when_built(tmp_path):
    root = write_folder(tmp_path / "frames", sparse_scale=None, gt_scale=1000.0)
    with pytest.raises(DataError, match=r"disagree by a factor 3\.9"):
        FolderDataset(root)                                         # before any frame is asked for
    assert len(FolderDataset(root, depth_scale=1000.0)) == 3


# ------------------------------------------------------------------ rule 2: implausibly far
def test_far_millimetre_png_read_with_256_is_an_error(tmp_path):
    rgb, sp, _ = scene("outdoor")
    far = np.where(sp > 0, 25.0 + sp, 0).astype(np.float32)       # every point 30-60 m away, in millimetres
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    p = write_depth(tmp_path / "far", far, 1000.0)
    with pytest.raises(DataError, match=r"median point \d+ m away.*pass --depth_scale 1000 .*far\.png"):
        load_frame(tmp_path / "rgb.png", p)
    assert load_frame(tmp_path / "rgb.png", p, depth_scale=1000.0)["sparse"].max() < 66


# ------------------------------------------------------------------ rule 3: no ground truth, a warning
def test_indoor_millimetres_read_with_256_warn_in_evaluate(tmp_path, capsys):
    """The reported case: millimetre PNGs (sparse and gt alike) read with the default scale gave
    depths 3.9x too large and an RMSE 3.9x too large, without a word."""
    root = write_folder(tmp_path / "frames", sparse_scale=1000.0, gt_scale=1000.0)
    code, _, err = call_main(evaluate_cli.main, ["--baselines_only", "--dataset", "folder", "--data_path", root,
                                                 "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 0, err
    lines = warnings_in(err)
    assert len(lines) == 1, err
    assert "3 of 3 sparse depth PNG(s) look like millimetres read with --depth_scale 256" in lines[0]
    assert "pass --depth_scale 1000" in lines[0]
    code, _, err = call_main(evaluate_cli.main, ["--baselines_only", "--dataset", "folder", "--data_path", root,
                                                 "--out", tmp_path / "o2", "--quiet", "--depth_scale", "1000"], capsys)
    assert code == 0 and not warnings_in(err), err


def test_indoor_millimetres_read_with_256_warn_in_predict(tmp_path, capsys):
    root = write_folder(tmp_path / "frames", n=4, sparse_scale=1000.0, gt_scale=False)
    frames = predict.match_frames(root / "image", root / "sparse")
    samples, stats = predict.load_user_frames(frames)
    lines = warnings_in(capsys.readouterr().err)
    assert len(lines) == 1 and "4 of 4 sparse depth PNG(s)" in lines[0] and "--depth_scale 1000" in lines[0]
    assert all(st["units"] for st in stats)
    predict.load_user_frames(frames, depth_scale=1000.0)
    assert not warnings_in(capsys.readouterr().err)


def test_correct_frames_pass_quietly(tmp_path, capsys):
    for kind, scale in (("indoor", 256.0), ("outdoor", 256.0), ("indoor", 1000.0), ("indoor", None)):
        root = write_folder(tmp_path / f"{kind}_{scale}", kind=kind, sparse_scale=scale, gt_scale=scale)
        ds = FolderDataset(root, depth_scale=scale or 256.0)
        ds.get(0)
        frames = predict.match_frames(root / "image", root / "sparse", root / "gt")
        predict.load_user_frames(frames, depth_scale=scale or 256.0)
    assert not warnings_in(capsys.readouterr().err)


def test_real_kitti_frames_pass_quietly(realdata, capsys):
    FolderDataset(realdata / "kitti" / "lidar_frames")
    sel = FolderDataset(realdata / "kitti" / "depth_selection" / "val_selection_cropped", check_depth_units=False)
    assert sel.has_gt and len(sel) == 3                            # KITTI's infixed names match, as in predict
    from prjax.data.folder import check_units
    check_units(sel.frames)                                        # velodyne_raw agrees with groundtruth_depth
    assert not warnings_in(capsys.readouterr().err)


def test_the_rules_on_numbers():
    """The documented thresholds, on plain arrays (no files)."""
    from prjax.data import units

    d = np.zeros((10, 10), np.float32)
    d[::2, ::2] = np.linspace(6.0, 60.0, 25).reshape(5, 5)      # median 33 m, deepest 60 m: 15 m as mm
    assert units.frame_evidence(d, "a.png", 256.0) is None
    assert units.frame_evidence(d * 0.25, "a.png", 256.0)        # median 8.3 m, deepest 15 m: 3.8 m as mm
    assert units.frame_evidence(d * 0.25, "a.npy", 256.0) is None  # .npy is metres by definition
    assert units.frame_evidence(d * 0.25, "a.png", 1000.0) is None
    assert "far for a depth sensor" in units.frame_evidence(d * 2.2, "a.png", 256.0)   # median 73 m
    with pytest.raises(DataError, match="median point"):
        units.check_frame(d * 2.5, None, sparse_path="a.png")                         # median 83 m
    units.check_frame(d * 2.5, None, sparse_path="a.npy")         # (.npy: io.check_metres' job)
    units.check_frame(d, d * 1.2, sparse_path="a.png", gt_path="b.png")                # within 1.5x
    with pytest.raises(DataError, match="factor 1.6"):
        units.check_frame(d, d * 1.6, sparse_path="a.png", gt_path="b.png")
    few = np.zeros_like(d)
    few[0, :5] = 1.0
    units.check_frame(few, few * 4, sparse_path="a.png", gt_path="b.png")             # < 20 common points


# ------------------------------------------------------------------ NaN / inf in .npy inputs
def test_nonfinite_npy_pixels_are_counted(tmp_path, capsys):
    rgb, sp, _ = scene()
    sp[0, :3] = [np.nan, np.inf, -np.inf]
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    p = write_depth(tmp_path / "sp", sp)
    st = {}
    s = load_frame(tmp_path / "rgb.png", p, stats=st)
    assert st["sparse_nonfinite"] == 3 and st["gt_nonfinite"] == 0
    assert (s["sparse"][0, :3] == 0).all()
    _, stats = predict.load_user_frames(predict.match_frames(tmp_path / "rgb.png", p))
    lines = warnings_in(capsys.readouterr().err)
    assert len(lines) == 1 and "3 NaN/inf pixel(s) in 1 sparse .npy file(s) (sp.npy: 3)" in lines[0], lines
    assert stats[0]["sparse_nonfinite"] == 3


def test_boolean_npy_sparse_map_is_refused_naming_the_accepted_dtypes(tmp_path, capsys):
    """A bool .npy (a mask, not depth) was read as 1 m at every True pixel; it is refused (issue 22, item 6)."""
    rgb, sp, _ = scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    np.save(tmp_path / "sp.npy", sp > 0)
    with pytest.raises(DataError, match=r"dtype bool.*sp\.npy") as info:
        load_frame(tmp_path / "rgb.png", tmp_path / "sp.npy")
    assert "float16/32/64 or (u)int8-64" in str(info.value)
    np.save(tmp_path / "sp.npy", np.round(sp).astype(np.uint8))           # integer metres: still read
    assert load_frame(tmp_path / "rgb.png", tmp_path / "sp.npy")["sparse"].max() > 0
