"""prjax/predict.py: dense depth for the user's own frames (real NYU and KITTI frames), the KITTI
submission layout, and bad input (message + exit 2, never a trace).

Compile budget: the network runs at two sizes, 228x304 for the real frames (NYU's evaluation crop;
the KITTI frames are cut to a 304x228 bottom-centre window of the 1216x352 crop) and 32x48 for the
hand-made ones (the tiny checkpoint's frame size, compiled already by tests/test_evaluate.py). The
checkpoint is the session's tiny run (tests/conftest.py).
"""
import json
import math
import os
import pathlib
import shutil
import subprocess
import sys

import cv2
import jax
import ml_collections
import numpy as np
import pytest

from conftest import call_main

from prjax import predict, readout
from prjax.data.io import read_depth_png
from prjax.errors import UsageError
from prjax.predict import run as predict_run
from prjax.readout import inference_fn
from prjax.tools import predict as predict_cli

REPO = pathlib.Path(__file__).resolve().parents[1]
H, W = 228, 304


def run_main(argv, capsys):
    return call_main(predict_cli.main, argv, capsys)


def write_png16(path, depth_m, scale=256.0):
    path.parent.mkdir(parents=True, exist_ok=True)
    v = np.clip(np.round(np.asarray(depth_m, np.float64) * scale), 0, 65535).astype(np.uint16)
    assert cv2.imwrite(str(path), v)


def write_rgb(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        a = np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)
    assert cv2.imwrite(str(path), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))


@pytest.fixture(scope="session")
def nyu_frames(realdata, tmp_path_factory):
    """The real NYU frames at their evaluation crop (304x228, 500 points), as PNG + .npy files."""
    from prjax.data.nyu import NYUDataset

    root = tmp_path_factory.mktemp("nyu_frames")
    ds = NYUDataset(realdata / "nyu", split="val")
    for i in range(2):
        s = ds.get(i)
        stem = f"nyu_{i:02d}"
        write_rgb(root / "rgb" / f"{stem}.png", s["rgb"])
        for folder, key in (("sparse", "sparse"), ("gt", "gt")):
            (root / folder).mkdir(exist_ok=True)
            np.save(root / folder / f"{stem}.npy", s[key][..., 0])
    return root


@pytest.fixture(scope="session")
def kitti_frames(realdata, tmp_path_factory):
    """The KITTI selected-validation frames, bottom-centre 304x228 window, official file names."""
    root = tmp_path_factory.mktemp("kitti_frames")
    src = realdata / "kitti" / "depth_selection" / "val_selection_cropped"
    for sp in sorted((src / "velodyne_raw").glob("*.png"))[:2]:
        img = src / "image" / sp.name.replace("_velodyne_raw_", "_image_")
        gt = src / "groundtruth_depth" / sp.name.replace("_velodyne_raw_", "_groundtruth_depth_")
        rgb = cv2.imread(str(img), cv2.IMREAD_UNCHANGED)
        h, w = rgb.shape[:2]
        y0, x0 = h - H, (w - W) // 2
        cut = (slice(y0, y0 + H), slice(x0, x0 + W))
        (root / "image").mkdir(exist_ok=True)
        assert cv2.imwrite(str(root / "image" / img.name), rgb[cut])
        for folder, f in (("velodyne_raw", sp), ("groundtruth_depth", gt)):
            (root / folder).mkdir(exist_ok=True)
            assert cv2.imwrite(str(root / folder / f.name), cv2.imread(str(f), cv2.IMREAD_UNCHANGED)[cut])
    return root


def check_outputs(out, stems, sparse_dir):
    for stem in stems:
        png = read_depth_png(out / f"{stem}.png", 256.0)
        npy = np.load(out / f"{stem}.npy")
        assert png.shape == npy.shape == (H, W)
        assert npy.dtype == np.float32 and np.isfinite(npy).all() and (npy > 0).all()
        assert np.abs(png - npy).max() <= 0.5 / 256 + 1e-6          # PNG = round(m x 256)
        panel = cv2.imread(str(out / f"{stem}_panel.png"))
        assert panel is not None and panel.shape[0] >= H and panel.shape[1] >= W
    rec = json.loads((out / "predictions.json").read_text())
    assert [f["name"] for f in rec["frames"]] == stems
    return rec


@pytest.mark.slow(reason="full-size real frames")
def test_predict_real_nyu_and_kitti_frames(tiny_workdir, nyu_frames, kitti_frames, tmp_path, capsys):
    out = tmp_path / "nyu"
    code, stdout, err = run_main(["--checkpoint", tiny_workdir, "--rgb", nyu_frames / "rgb",
                                  "--sparse", nyu_frames / "sparse", "--gt", nyu_frames / "gt", "--out", out], capsys)
    assert code == 0, err
    rec = check_outputs(out, ["nyu_00", "nyu_01"], nyu_frames / "sparse")
    assert all(f["sparse_points"] == 500 and np.isfinite(f["rmse"]) for f in rec["frames"])
    # the learning-free baselines are scored on the same frames (linear interpolation is the bar)
    for f in rec["frames"]:
        assert set(f["baselines"]) == {"linear", "classical", "nearest", "mean_sparse"}
        assert f["baselines"]["linear"]["rmse"] < f["baselines"]["mean_sparse"]["rmse"]
    assert "linear interpolation: RMSE" in stdout

    out = tmp_path / "kitti"
    code, stdout, err = run_main(["--checkpoint", tiny_workdir, "--rgb", kitti_frames / "image",
                                  "--sparse", kitti_frames / "velodyne_raw", "--gt", kitti_frames / "groundtruth_depth",
                                  "--out", out], capsys)
    assert code == 0, err
    stems = sorted(p.stem for p in (kitti_frames / "image").glob("*.png"))
    rec = check_outputs(out, stems, kitti_frames / "velodyne_raw")
    assert "compiled" not in stdout          # same frame size as the NYU run: no second compile

    # a single frame given as files, with a millimetre-style depth scale on the way in
    one = tmp_path / "one"
    sp = np.load(nyu_frames / "sparse" / "nyu_00.npy")
    write_png16(tmp_path / "sparse_mm.png", sp, scale=1000.0)
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", nyu_frames / "rgb" / "nyu_00.png",
                             "--sparse", tmp_path / "sparse_mm.png", "--depth_scale", "1000", "--out", one], capsys)
    assert code == 0, err
    a, b = np.load(one / "nyu_00.npy"), np.load(out.parent / "nyu" / "nyu_00.npy")
    assert np.abs(a - b).max() < 0.05        # same input up to 1 mm quantisation


@pytest.mark.slow(reason="full-size KITTI frames")
def test_kitti_submission_layout(tiny_workdir, kitti_frames, tmp_path, capsys):
    out = tmp_path / "submission"
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", kitti_frames / "image",
                             "--sparse", kitti_frames / "velodyne_raw", "--out", out, "--kitti_submission"], capsys)
    assert code == 0, err
    want = sorted(p.name for p in (kitti_frames / "velodyne_raw").glob("*.png"))
    assert sorted(p.name for p in out.iterdir()) == want       # exactly one PNG per input, same name
    for name in want:
        v = cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED)
        assert v.dtype == np.uint16 and v.shape == (H, W) and (v > 0).all()


# ------------------------------------------------------------------ bad input
@pytest.fixture()
def small_frame(tmp_path):
    root = tmp_path / "in"
    write_rgb(root / "rgb.png", np.full((32, 48, 3), 0.5, np.float32))
    sp = np.zeros((32, 48), np.float32)
    sp[::7, ::7] = 2.0
    write_png16(root / "sparse.png", sp)
    return root


def test_nonpositive_depth_is_reported(tiny_workdir, small_frame, tmp_path, capsys, monkeypatch):
    class Shifted(readout.ReadOut):          # the network, with its top row read out 1 km too close
        def finish(self, prep, outs):
            res = dict(super().finish(prep, outs))
            res["depth"] = jax.numpy.asarray(res["depth"]).at[:, 0].add(-1000.0)
            return res

    monkeypatch.setattr(predict_run, "read_out", Shifted)
    out = tmp_path / "o"
    code, stdout, err = run_main(["--checkpoint", tiny_workdir, "--rgb", small_frame / "rgb.png",
                                  "--sparse", small_frame / "sparse.png", "--out", out], capsys)
    assert code == 0, err
    assert "48 pixel(s) have predicted depth <= 0" in stdout + err
    rec = json.loads((out / "predictions.json").read_text())["frames"][0]
    assert rec["nonpositive_pixels"] == 48
    png = cv2.imread(str(out / "rgb.png"), cv2.IMREAD_UNCHANGED)
    assert (png[0] == 0).all() and (png[1:] > 0).all()          # 0 = invalid in the KITTI format


def test_a_checkpoint_that_predicts_nan_is_an_error_in_predict_evaluate_and_robustness(tiny_workdir, small_frame,
                                                                                       tmp_path, capsys):
    # a network that overflows (finite weights of 1e38): one line, no table or file
    import dataclasses
    import jax
    from prjax import checkpoint as ckpt_lib
    from prjax.tools import evaluate as evaluate_cli

    ck = ckpt_lib.load_checkpoint(tiny_workdir)
    huge = jax.tree.map(lambda x: np.full_like(np.asarray(x), 1e38), ck.variables["params"])
    broken = ckpt_lib.save_inference_checkpoint(dataclasses.replace(ck, variables={**ck.variables, "params": huge}),
                                                tmp_path / "broken")
    out = tmp_path / "o"
    code, _, err = run_main(["--checkpoint", broken, "--rgb", small_frame / "rgb.png",
                             "--sparse", small_frame / "sparse.png", "--out", out], capsys)
    assert code == 2 and "the network produced non-finite depth (NaN or inf) at 1536 of 1536 pixels" in err, err
    assert not (out / "rgb.png").exists()
    code, _, err = call_main(evaluate_cli.main, ["--checkpoint", str(broken), "--out", str(tmp_path / "e")], capsys)
    assert code == 2 and "non-finite depth" in err and "of frame " in err, err
    assert not (tmp_path / "e" / "metrics.json").exists()
    from prjax.errors import DataError
    from prjax.robustness import run_robustness
    with pytest.raises(DataError, match="non-finite depth .* of frame "):
        run_robustness(ckpt_lib.load_checkpoint(broken), tmp_path / "r", dataset="synthetic", quick=True, verbose=False)
    # a negative BatchNorm variance (an extrapolation between checkpoints made one) is caught when it loads
    stats = jax.tree_util.tree_map_with_path(
        lambda p, x: -np.asarray(x) if jax.tree_util.keystr(p).endswith("['var']") else x, ck.variables["batch_stats"])
    negative = ckpt_lib.save_inference_checkpoint(
        dataclasses.replace(ck, variables={**ck.variables, "batch_stats": stats}), tmp_path / "negative")
    code, _, err = run_main(["--checkpoint", negative, "--rgb", small_frame / "rgb.png",
                             "--sparse", small_frame / "sparse.png", "--out", out], capsys)
    assert code == 2 and "/var holds negative values (a BatchNorm variance)" in err, err


def test_bad_input_messages(small_frame, tmp_path, capsys):
    fake_ckpt = tmp_path / "no_run"
    # missing file (checked before the checkpoint is even looked at)
    code, _, err = run_main(["--checkpoint", fake_ckpt, "--rgb", small_frame / "missing.png",
                             "--sparse", small_frame / "sparse.png", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "file or folder not found" in err and "missing.png" in err
    # file + folder mix
    code, _, err = run_main(["--checkpoint", fake_ckpt, "--rgb", small_frame / "rgb.png", "--sparse", small_frame,
                             "--out", tmp_path / "o"], capsys)
    assert code == 2 and "--sparse must be a file" in err
    # folders whose frames do not match
    (tmp_path / "imgs").mkdir()
    (tmp_path / "sps").mkdir()
    write_rgb(tmp_path / "imgs" / "x.png", np.zeros((8, 8, 3), np.uint8))
    write_png16(tmp_path / "sps" / "y.png", np.ones((8, 8)))
    code, _, err = run_main(["--checkpoint", fake_ckpt, "--rgb", tmp_path / "imgs", "--sparse", tmp_path / "sps",
                             "--out", tmp_path / "o"], capsys)
    assert code == 2 and "no sparse depth for x.png" in err
    # missing checkpoint
    code, _, err = run_main(["--checkpoint", fake_ckpt, "--rgb", small_frame / "rgb.png",
                             "--sparse", small_frame / "sparse.png", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "checkpoint not found" in err
    # a scale that is not a positive, finite number (issue 22, item 10), before the checkpoint is looked at
    for bad in ("inf", "nan", "0"):
        code, _, err = run_main(["--checkpoint", fake_ckpt, "--rgb", small_frame / "rgb.png", "--depth_scale", bad,
                                 "--sparse", small_frame / "sparse.png", "--out", tmp_path / "o"], capsys)
        assert code == 2 and "--depth_scale must be a positive, finite number" in err, err


@pytest.mark.slow(reason="compiles the network at several frame sizes")
def test_bad_frames_with_a_checkpoint(tiny_workdir, small_frame, tmp_path, capsys):
    out = tmp_path / "o"
    # RGB and sparse of different sizes
    write_png16(small_frame / "sparse_small.png", np.ones((30, 48)))
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", small_frame / "rgb.png",
                             "--sparse", small_frame / "sparse_small.png", "--out", out], capsys)
    assert code == 2 and "sparse_small.png" in err and "size" in err
    # an all-zero sparse map
    write_png16(small_frame / "zero.png", np.zeros((32, 48)))
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", small_frame / "rgb.png",
                             "--sparse", small_frame / "zero.png", "--out", out], capsys)
    assert code == 2 and "no valid (> 0) point" in err
    # an 8-bit PNG as sparse depth
    cv2.imwrite(str(small_frame / "eight.png"), np.ones((32, 48), np.uint8))
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", small_frame / "rgb.png",
                             "--sparse", small_frame / "eight.png", "--out", out], capsys)
    assert code == 2 and "16-bit" in err
    assert not out.exists() or not any(out.iterdir())            # nothing written for bad input


def test_command_line_exit_code_without_traceback(small_frame, tmp_path):
    r = subprocess.run([sys.executable, "-m", "prjax.predict", "--checkpoint", str(tmp_path / "none"),
                        "--rgb", str(small_frame / "nope.png"), "--sparse", str(small_frame / "sparse.png"),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2
    assert "nope.png" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------ --min_confidence
@pytest.mark.slow(reason="full-size frames")
def test_min_confidence_leaves_unconfident_pixels_invalid(tiny_workdir, small_frame, tmp_path, capsys):
    from prjax.checkpoint import load_checkpoint
    from prjax.data.folder import load_frame

    ck = load_checkpoint(tiny_workdir)
    s = load_frame(small_frame / "rgb.png", small_frame / "sparse.png")
    res = inference_fn(ck.config.model)(ck.variables, s["rgb"][None], s["sparse"][None])
    conf = np.asarray(res["confidence"][0, ..., 0])
    c = float(np.median(conf))                        # about half of the pixels are below it
    out = tmp_path / "o"
    code, stdout, err = run_main(["--checkpoint", tiny_workdir, "--rgb", small_frame / "rgb.png",
                                  "--sparse", small_frame / "sparse.png", "--out", out, "--min_confidence", c],
                                 capsys)
    assert code == 0, err
    keep = conf >= c
    assert 0 < keep.sum() < keep.size
    png = cv2.imread(str(out / "rgb.png"), cv2.IMREAD_UNCHANGED)
    npy = np.load(out / "rgb.npy")
    assert np.array_equal(png > 0, keep & (npy > 1 / 512))    # left invalid exactly where confidence < C
    assert (npy > 0).all() and npy.shape == conf.shape         # the .npy stays dense
    rec = json.loads((out / "predictions.json").read_text())
    assert rec["min_confidence"] == c
    assert rec["frames"][0]["kept_fraction"] == pytest.approx(float(keep.mean()))
    assert "% of the pixels kept" in stdout


def test_min_confidence_bad_values(small_frame, tmp_path, capsys):
    for bad in ("1.5", "-0.1", "nan"):
        code, _, err = run_main(["--checkpoint", tmp_path / "no_run", "--rgb", small_frame / "rgb.png",
                                 "--sparse", small_frame / "sparse.png", "--out", tmp_path / "o",
                                 "--min_confidence", bad], capsys)
        assert code == 2 and "--min_confidence must be in [0, 1]" in err, (bad, err)
    assert predict.check_min_confidence(None) is None and predict.check_min_confidence(0) == 0.0


@pytest.mark.slow(reason="trains a regression network")
def test_min_confidence_needs_a_prnet_and_no_kitti_submission(tiny_workdir, small_frame, tmp_path):
    import copy
    import dataclasses

    from prjax.checkpoint import load_checkpoint
    from prjax.errors import UsageError

    ck = load_checkpoint(tiny_workdir)
    cfg = copy.deepcopy(ck.config)
    cfg.model.name = "regression"
    frames = predict.match_frames(small_frame / "rgb.png", small_frame / "sparse.png")
    with pytest.raises(UsageError, match="'regression' network, which has none"):
        predict.predict_frames(dataclasses.replace(ck, config=cfg), frames, tmp_path / "o", min_confidence=0.5)
    with pytest.raises(UsageError, match="KITTI benchmark"):
        predict.predict_frames(ck, frames, tmp_path / "o", min_confidence=0.5, kitti_submission=True)
    assert not (tmp_path / "o").exists()                        # nothing written


# ------------------------------------------------------------------ the output folder: never the inputs
def small_frames(root, n=2):
    """n 32x48 frames (the size of ``small_frame`` and of the tiny checkpoint's frames: one compile) as
    rgb/<f>.png + sparse/<f>.npy metres."""
    from prjax.data.synthetic import render_frame

    for i in range(n):
        rgb, depth, _ = render_frame("indoor", 32, 48, seed=1, index=i)
        write_rgb(root / "rgb" / f"f{i}.png", rgb)
        sp = np.where(np.random.default_rng(i).random(depth.shape) < 0.1, depth, 0).astype(np.float32)
        (root / "sparse").mkdir(parents=True, exist_ok=True)
        np.save(root / "sparse" / f"f{i}.npy", sp)
        write_png16(root / "sparse_png" / f"f{i}.png", sp)
    return root


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_out_folder_holding_inputs_is_refused(tmp_path, capsys):
    """Refused before the checkpoint is looked at, with or without --overwrite."""
    root = small_frames(tmp_path / "in")
    before = {d: snapshot(root / d) for d in ("rgb", "sparse", "sparse_png")}
    none = tmp_path / "no_run"
    cases = [["--rgb", root / "rgb", "--sparse", root / "sparse", "--out", root / "rgb"],
             ["--rgb", root / "rgb", "--sparse", root / "sparse_png", "--out", root / "sparse_png",
              "--kitti_submission"],
             ["--rgb", root / "rgb", "--sparse", root / "sparse", "--gt", root / "sparse_png", "--out",
              root / "sparse_png"],
             ["--rgb", root / "rgb" / "f0.png", "--sparse", root / "sparse" / "f0.npy", "--out", root / "sparse"]]
    for argv in cases:
        for extra in ([], ["--overwrite"]):
            code, _, err = run_main(["--checkpoint", none, *argv, *extra], capsys)
            assert code == 2 and "holds input files" in err and "another folder" in err, (argv, err)
            assert "Traceback" not in err
    assert {d: snapshot(root / d) for d in before} == before
    # a link to an input file counts as the input
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "f0.npy").symlink_to(root / "sparse" / "f0.npy")
    with pytest.raises(UsageError, match="link to\\) the input file"):
        predict.check_out_dir(predict.match_frames(root / "rgb", root / "sparse"), tmp_path / "o", overwrite=True)


def test_nonfinite_sparse_pixels_are_counted(tiny_workdir, tmp_path, capsys):
    root = small_frames(tmp_path / "in")
    sp = np.load(root / "sparse" / "f0.npy")
    sp[0, :2] = [np.nan, np.inf]                   # NaN / inf: read as "no measurement", and counted
    np.save(root / "sparse" / "f0.npy", sp)
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse",
                             "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 0, err
    assert [line for line in err.splitlines() if "NaN" in line] == [
        "warning: 2 NaN/inf pixel(s) in 1 sparse .npy file(s) (f0.npy: 2), read as 0 (no measurement)"]
    rec = json.loads((tmp_path / "out" / "predictions.json").read_text())
    assert [f["sparse_nonfinite"] for f in rec["frames"]] == [2, 0]


def test_files_prjax_did_not_write_are_kept_unless_overwrite(tiny_workdir, tmp_path, capsys):
    root = small_frames(tmp_path / "in")
    out = tmp_path / "out"
    args = ["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse", "--out", out]
    code, _, err = run_main(args, capsys)
    assert code == 0, err
    rec = json.loads((out / "predictions.json").read_text())
    assert set(rec["files"]) == {"predictions.json", "f0.png", "f0.npy", "f0_panel.png", "f1.png", "f1.npy",
                                 "f1_panel.png"}
    # predict's own folder: a re-run needs no --overwrite, also one that writes only some of the frames
    code, _, err = run_main(args, capsys)
    assert code == 0, err
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "rgb" / "f1.png", "--sparse",
                             root / "sparse" / "f1.npy", "--out", out, "--quiet"], capsys)
    assert code == 0, err
    assert "f0.npy" in json.loads((out / "predictions.json").read_text())["files"]     # still known as predict's
    code, _, err = run_main(args, capsys)
    assert code == 0, err

    # someone else's files where predict would write: refused (nothing written), then --overwrite
    other = tmp_path / "other"
    other.mkdir()
    np.save(other / "f1.npy", np.ones((3, 3)))
    (other / "predictions.json").write_text('{"mine": true}')
    write_png16(other / "f0.png", np.ones((32, 48)))
    before = snapshot(other)
    args[-1] = other
    code, _, err = run_main(args, capsys)
    assert code == 2 and "already holds 3 file(s) that prjax predict did not write" in err, err
    assert "f0.png" in err and "--overwrite" in err
    assert snapshot(other) == before
    code, _, err = run_main(args + ["--overwrite"], capsys)
    assert code == 0, err
    code, _, err = run_main(args, capsys)          # predict's now
    assert code == 0, err

    # the KITTI layout has no predictions.json: its PNGs carry predict's mark
    sub = tmp_path / "submission"
    kargs = ["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse_png", "--out", sub,
             "--kitti_submission", "--quiet"]
    for _ in range(2):
        code, _, err = run_main(kargs, capsys)
        assert code == 0, err
    assert sorted(p.name for p in sub.iterdir()) == ["f0.png", "f1.png"]
    write_png16(sub / "f1.png", np.ones((32, 48)))  # replaced by another tool's PNG
    code, _, err = run_main(kargs, capsys)
    assert code == 2 and "did not write (f1.png)" in err, err


def test_an_older_predictions_json_still_marks_its_files(tmp_path):
    """A folder written before predictions.json had its "files" list: the frames' names count."""
    root = small_frames(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    for name in ("f0.png", "f0_panel.png", "f1.png"):
        write_png16(out / name, np.ones((4, 4)))    # no tEXt mark
    np.save(out / "f0.npy", np.ones((4, 4)))
    (out / "predictions.json").write_text(json.dumps({"checkpoint": "x", "step": 1, "depth_png_scale": 256.0,
                                                      "frames": [{"name": "f0"}]}))
    frames = predict.match_frames(root / "rgb", root / "sparse")
    with pytest.raises(UsageError, match=r"already holds 1 file\(s\).*\(f1\.png\)"):
        predict.check_out_dir(frames, out)
    assert predict.check_out_dir(frames[:1], out) >= {"f0.png", "f0.npy", "predictions.json"}


@pytest.mark.slow(reason="full-size frames")
def test_sparse_points_beyond_the_models_range_are_reported_and_kept(tiny_workdir, tmp_path, capsys):
    """Issue 22, item 3: points at 20 m (all equal, so the UR planes fall back to 0.1-10 m) were squashed to
    <= 10.07 m without a word. Predict and evaluate warn with the share and the range, record the same figure
    (predictions.json, metrics.json, the table's note), and the output keeps the measured 20 m at the points."""
    from prjax.tools import evaluate as evaluate_cli

    root = tmp_path / "in"
    write_rgb(root / "image" / "f.png", np.full((32, 48, 3), 0.5, np.float32))
    sp = np.zeros((32, 48), np.float32)
    sp[::7, ::7] = 20.0
    for d in ("sparse", "gt"):                                  # .npy metres: no unit heuristics involved
        (root / d).mkdir()
    np.save(root / "sparse" / "f.npy", sp)
    np.save(root / "gt" / "f.npy", np.full((32, 48), 20.0, np.float32))
    n = int((sp > 0).sum())
    out = tmp_path / "o"
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "image", "--sparse", root / "sparse",
                             "--out", out, "--no_panels"], capsys)
    assert code == 0, err
    warn = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warn) == 1 and f"f: {n} of {n} sparse points (100.0 %) lie beyond the model's range 0.05-10.71 m" \
        in warn[0], err
    rec = json.loads((out / "predictions.json").read_text())["frames"][0]
    assert rec["beyond_range"] == {"points": n, "of": n, "share": 1.0, "range_m": [0.05, 10.7071],
                                   "planes_m": [0.1, 10.0]}
    d = np.load(out / "f.npy")
    assert (d[sp > 0] == 20.0).all() and d[sp == 0].max() <= 10.7072
    code, stdout, err = call_main(evaluate_cli.main, ["--checkpoint", tiny_workdir, "--dataset", "folder",
                                                      "--data_path", root, "--baselines", "", "--out", tmp_path / "e"],
                                  capsys)
    assert code == 0, err
    assert f"in 1 of 1 frames {n} of {n} sparse points (100.0 %) lie beyond the model's range" in err, err
    assert f"note: PR-Net (step 2): in 1 of 1 frames {n} of {n} sparse points" in stdout
    res = json.loads((tmp_path / "e" / "metrics.json").read_text())["methods"]["prnet"]
    assert res["sparse_beyond_range"]["points"] == n and res["per_image"][0]["sparse_beyond_range"] == n
    # points in the range: nothing to say, and the figure is 0
    np.save(root / "sparse" / "f.npy", np.where(sp > 0, np.linspace(1, 5, sp.size).reshape(sp.shape), 0))
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "image", "--sparse", root / "sparse",
                             "--out", out, "--no_panels"], capsys)
    assert code == 0 and "beyond" not in err, err
    assert json.loads((out / "predictions.json").read_text())["frames"][0]["beyond_range"]["points"] == 0


@pytest.mark.slow(reason="predict's command in its own Python process, interrupted")
def test_an_interrupted_predict_keeps_its_records_and_continues(tiny_workdir, tmp_path, capsys, monkeypatch,
                                                               sigint_default):
    """Issue 22, item 5: SIGTERM / SIGINT after frame k of n left predictions.json with "frames": [] and every
    planned file. The frame being predicted is finished, predictions.json lists exactly the frames and files
    written, the same command continues with the missing frames, and a second signal (stop at once) leaves
    the files begun listed but not their frame."""
    import os
    import signal as sig

    root = tmp_path / "in"
    for i in range(4):
        write_rgb(root / "rgb" / f"f{i}.png", np.full((32, 48, 3), 0.2 * i, np.float32))
        sp = np.zeros((32, 48), np.float32)
        sp[i::7, ::6] = 1.0 + i
        write_png16(root / "sparse" / f"f{i}.png", sp)
    out = tmp_path / "o"
    argv = ["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse", "--out", out]
    real = predict_run._predict_frame
    calls = []

    def signal_during(k, signum=None, raise_=None):
        def wrapped(*a, **k2):
            calls.append(a[6])
            if len(calls) == k and signum is not None:
                os.kill(os.getpid(), signum)             # recorded; the frame is finished first
            rec = real(*a, **k2)
            if len(calls) == k and raise_ is not None:
                raise raise_
            return rec
        monkeypatch.setattr(predict_run, "_predict_frame", wrapped)

    def listing():
        return json.loads((out / "predictions.json").read_text())

    for signum in (sig.SIGTERM, sig.SIGINT):
        calls.clear()
        signal_during(2, signum)
        code, _, err = run_main(argv, capsys)
        lines = err.strip().splitlines()
        assert code == 128 + signum and len(lines) == 1, err
        assert lines[0] == (f"error: {sig.Signals(signum).name} after 2 of 4 frames: predictions.json in {out} lists "
                            "the 2 frame(s) written; run the same command to continue with the other 2"), err
        rec = listing()
        files = ["f0.npy", "f0.png", "f0_panel.png", "f1.npy", "f1.png", "f1_panel.png", "predictions.json"]
        assert [f["name"] for f in rec["frames"]] == ["f0", "f1"] and rec["complete"] is False
        assert rec["files"] == files and sorted(os.listdir(out)) == files
        # the same command continues with the two missing frames
        calls.clear()
        monkeypatch.setattr(predict_run, "_predict_frame", real)
        signal_during(0)
        code, stdout, err = run_main(argv, capsys)
        assert code == 0, err
        assert calls == ["f2", "f3"] and "2 of 4 frame(s) are done, predicting the other 2" in stdout
        rec = listing()
        assert [f["name"] for f in rec["frames"]] == ["f0", "f1", "f2", "f3"] and rec["complete"] is True
        assert len(rec["files"]) == 13 and sorted(os.listdir(out)) == rec["files"]
        shutil.rmtree(out)
    # a second signal stops inside a frame (KeyboardInterrupt): the files begun are listed, the frame is not
    calls.clear()
    signal_during(2, raise_=KeyboardInterrupt())
    code, _, err = run_main(argv, capsys)
    assert code == 130 and err == "interrupted\n", err
    rec = listing()
    assert [f["name"] for f in rec["frames"]] == ["f0"] and {"f1.png", "f1.npy"} <= set(rec["files"])
    # a finished run is predicted again in full (as before)
    calls.clear()
    signal_during(0)
    assert run_main(argv, capsys)[0] == 0 and calls == ["f1", "f2", "f3"]
    calls.clear()
    assert run_main(argv, capsys)[0] == 0 and calls == ["f0", "f1", "f2", "f3"]


@pytest.mark.parametrize("n,reason", [
    (2, "not scored: --holdout 0.2 of its 2 sparse points is 0.4, which rounds to no held-out point"),
    (1, "not scored: 1 sparse point, and at least one must stay in the input (nothing to hold out)")])
def test_a_holdout_frame_with_too_few_points_says_it_was_not_scored(n, reason):
    """Issue 30: predict's record and frame line of a frame --holdout 0.2 could hold no point out of."""
    from prjax.data.pipeline import Holdout

    sp = np.zeros((8, 8, 1), np.float32)
    sp.flat[:n] = 2.0
    s = Holdout(None, 0.2).apply({"sparse": sp, "gt": np.zeros_like(sp), "rgb": np.zeros((8, 8, 3))}, 0)
    assert not (s["gt"] > 0).any()
    rec = {"width": 8, "height": 8, "sparse_points": n, "seconds": 0.01}
    predict_run._score(rec, s, np.ones((8, 8), np.float32), s["gt"][..., 0], None, None, 0.2)
    assert rec["not_scored"] == reason and "rmse" not in rec
    assert predict_run._frame_line(rec, "f0", None, 0.2) == f"f0: 8x8, {n} sparse points, 10 ms, {reason}"


def test_holdout_scores_on_held_out_points(tiny_workdir, tmp_path, capsys):
    """--holdout F (no ground truth): a seeded F of each frame's points is the ground truth, the rest the input;
    the network and the baselines are scored on those points, the same ones in every run."""
    from prjax import baselines as bl
    from prjax.data.pipeline import Holdout

    root = small_frames(tmp_path / "in")
    args = ["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse", "--holdout", 0.25,
            "--no_panels", "--quiet"]
    code, _, err = run_main(args + ["--out", tmp_path / "a"], capsys)
    assert code == 0, err
    rec = json.loads((tmp_path / "a" / "predictions.json").read_text())
    assert rec["holdout"] == 0.25
    sp = np.load(root / "sparse" / "f1.npy")[..., None]
    held = Holdout(None, 0.25).apply({"sparse": sp, "gt": np.zeros_like(sp)}, 1)
    n = int((sp > 0).sum())
    assert int((held["gt"] > 0).sum()) == round(0.25 * n) and rec["frames"][1]["sparse_points"] == n - round(0.25 * n)
    lin = bl.linear_fill(held["sparse"])[..., 0]
    g = held["gt"][..., 0]
    expect = float(np.sqrt(np.mean((lin[g > 0] - g[g > 0]) ** 2)))
    assert rec["frames"][1]["baselines"]["linear"]["rmse"] == pytest.approx(expect, rel=1e-5)
    assert rec["frames"][1]["gt"] == "holdout 0.25 of the sparse points" and math.isfinite(rec["frames"][1]["rmse"])
    code, _, _ = run_main(args + ["--out", tmp_path / "b"], capsys)
    again = json.loads((tmp_path / "b" / "predictions.json").read_text())
    assert [f["rmse"] for f in again["frames"]] == [f["rmse"] for f in rec["frames"]]
    code, _, err = run_main(args + ["--out", tmp_path / "c", "--gt", root / "sparse"], capsys)
    assert code == 2 and "drop --gt" in err
    code, _, err = run_main(args[:-4] + ["--holdout", "1.5", "--out", tmp_path / "d"], capsys)
    assert code == 2 and "--holdout must be a fraction in (0, 1)" in err


def test_a_full_disk_leaves_no_truncated_frame_file_nor_temporary(tiny_workdir, tmp_path, capsys, monkeypatch):
    """Issue 30: the disk fills up while frame f1's PNG is written (half of it on disk) and then while
    predictions.json is rewritten: one error line, and in --out neither a truncated f1.png nor a temporary file."""
    import errno

    from prjax import viz

    root = small_frames(tmp_path / "in")
    real = viz._write_png
    calls = []

    def full_disk(p, a, text):
        calls.append(p.name)
        if len(calls) == 3:                    # f0.png, f0_panel.png, then f1.png: half written, disk full
            p.write_bytes(b"\x89PNG\r\n\x1a\n half")
            raise OSError(errno.ENOSPC, "No space left on device", str(p))
        return real(p, a, text)

    monkeypatch.setattr(viz, "_write_png", full_disk)
    out = tmp_path / "o"
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse",
                             "--out", out], capsys)
    assert code == 2 and err.count("\n") == 1 and "No space left on device" in err, err
    assert calls[2] == "f1.tmp.png"
    assert sorted(p.name for p in out.iterdir()) == ["f0.npy", "f0.png", "f0_panel.png", "predictions.json"]
    assert [f["name"] for f in json.loads((out / "predictions.json").read_text())["frames"]] == ["f0"]


def test_write_text_atomic_leaves_no_temporary_on_failure(tmp_path, monkeypatch):
    import pathlib

    from prjax.paths import write_text_atomic

    target = tmp_path / "predictions.json"
    target.write_text("earlier")

    def full(self, text, *a, **k):
        open(self, "w").close()                # a 0-byte temporary, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_text", full)
    with pytest.raises(OSError):
        write_text_atomic(target, "{}")
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["predictions.json"] and target.read_text() == "earlier"


def test_the_pipelined_prediction_writes_the_same_files_as_the_sequential_one(tiny_workdir, tmp_path):
    """Issue 51: frame i+1 read and its read-out's host work done in a background thread while the network runs
    on frame i (the default) gives byte-identical files and the same records as predicting frame after frame;
    with the multi-size read-out (resizes, linear fills, flat weights on the host) and two frame sizes."""
    from prjax.checkpoint import load_for_inference

    root = tmp_path / "in"
    rng = np.random.default_rng(0)
    for i in range(5):
        h, w = (32, 48) if i % 2 else (40, 56)
        write_rgb(root / "rgb" / f"f{i}.png", rng.uniform(0, 1, (h, w, 3)).astype(np.float32))
        sp = np.zeros((h, w), np.float32)
        m = rng.random((h, w)) < 0.15
        sp[m] = rng.uniform(1.0, 8.0, int(m.sum()))
        write_png16(root / "sparse" / f"f{i}.png", sp)
    ck = load_for_inference(tiny_workdir, None, ["model.inference_scales=(0.5,)", "model.inference_flat_spread=0.3"])
    frames = predict.match_frames(root / "rgb", root / "sparse")
    recs = {p: predict.predict_frames(ck, frames, tmp_path / str(p), verbose=False, pipeline=p) for p in (True, False)}
    names = sorted(f.name for f in (tmp_path / "True").iterdir())
    assert names == sorted(f.name for f in (tmp_path / "False").iterdir()) and len(names) == 5 * 3 + 1
    for n in names:
        if n != "predictions.json":
            assert (tmp_path / "True" / n).read_bytes() == (tmp_path / "False" / n).read_bytes(), n
    timing = ("seconds", "read_seconds")
    assert [{k: v for k, v in r.items() if k not in timing} for r in recs[True]] == [
        {k: v for k, v in r.items() if k not in timing} for r in recs[False]]
    # the files are the read-out's: the depth of each frame is what the read-out gives on it alone
    s = predict.load_user_frame(*frames[3])
    ref = readout.inference_fn(ck.config.model)(ck.variables, s["rgb"][None], s["sparse"][None])["depth"][0, ..., 0]
    np.testing.assert_array_equal(np.load(tmp_path / "True" / "f3.npy"), ref)
    # compiled once per pass and frame size (2 passes x 2 sizes), not per frame nor per run
    ro = readout.read_out(ml_collections.FrozenConfigDict(ck.config.model), readout.INFERENCE_KEYS)
    assert ro.infer._cache_size() == 4


HOLD_FOLDER = """
import sys, time
sys.path.insert(0, sys.argv[2])
from prjax.checkpoint import folder_lock
with folder_lock(sys.argv[1], "busy"):
    print("locked", flush=True)
    time.sleep(120)
"""


def test_a_second_predict_into_one_folder_is_refused(tiny_workdir, tmp_path, capsys):
    """Issue 53, item 6: while another predict writes --out (its folder lock held), a second one is refused in
    one line and writes nothing there; once the holder has died, the folder is free."""
    root = small_frames(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    args = ["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse", "--out", out, "--quiet"]
    holder = subprocess.Popen([sys.executable, "-c", HOLD_FOLDER, str(out), str(REPO)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        code, _, err = run_main(args, capsys)
        assert code == 2 and err.count("\n") == 1, err
        assert err.startswith(f"error: the output folder {out} is in use by another prjax predict"), err
        assert list(out.iterdir()) == []
    finally:
        holder.kill()
        holder.wait(timeout=30)
    code, _, err = run_main(args, capsys)
    assert code == 0, err
    assert len(json.loads((out / "predictions.json").read_text())["frames"]) == 2


def test_a_signal_during_the_last_frame_is_said(tiny_workdir, tmp_path, capsys, monkeypatch):
    """Issue 53, item 11: SIGTERM while the only frame is predicted (compiled) was swallowed (exit 0, no line). The
    frame is finished and recorded, and the run says it saw the stop, with the README's exit status (143)."""
    import os
    import signal as sig

    root = small_frames(tmp_path / "in", n=1)
    out = tmp_path / "out"
    real = predict_run._predict_frame

    def signalled(*a, **k):
        os.kill(os.getpid(), sig.SIGTERM)                # recorded by StopSignals; the frame goes on
        return real(*a, **k)

    monkeypatch.setattr(predict_run, "_predict_frame", signalled)
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse",
                             "--out", out, "--quiet"], capsys)
    assert code == 143 and err == (f"error: SIGTERM after 1 of 1 frames: the signal came during the last frame, "
                                   f"which was finished: all are written to {out}\n"), err
    rec = json.loads((out / "predictions.json").read_text())
    assert [f["name"] for f in rec["frames"]] == ["f0"] and rec["complete"] is True and (out / "f0.npy").is_file()


FILE_SIZE_LIMIT = """
import resource, sys
import numpy as np
from prjax.errors import OutputError
from prjax.paths import atomic_path
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
out = sys.argv[1]
for name, write in (("a.npy", lambda t: np.save(t, np.zeros(10000, np.float32))),
                    ("b.bin", lambda t: t.write_bytes(bytes(10000)))):
    try:
        with atomic_path(f"{out}/{name}") as tmp:
            write(tmp)
    except OutputError as e:
        print(e)
"""


def test_a_file_past_the_size_limit_or_a_full_disk_names_the_file_and_the_cause(tiny_workdir, tmp_path, capsys,
                                                                             monkeypatch):
    """Issue 53, item 14: a write cut short by the file-size limit (ulimit -f) or a full disk said "51200 requested
    and 51168 written" (numpy's short write, no errno); the line names the file and the cause, and no truncated
    file or temporary is left (as before)."""
    import errno

    out = tmp_path / "lim"
    out.mkdir()
    r = subprocess.run([sys.executable, "-c", FILE_SIZE_LIMIT, str(out)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    limit = "File too large (the file-size limit, ulimit -f, is 4096 bytes)"
    assert r.stdout.splitlines() == [f"{out / 'a.npy'}: {limit}", f"{out / 'b.bin'}: {limit}"], r.stdout
    assert list(out.iterdir()) == []
    # predict, the disk full while f0.npy is written (numpy's message, no errno): one line naming the file
    root = small_frames(tmp_path / "in", n=1)

    def short_write(file, arr, **k):
        pathlib.Path(file).write_bytes(b"\x93NUMPY half")
        raise OSError("51200 requested and 51168 written")

    monkeypatch.setattr(predict_run.np, "save", short_write)
    monkeypatch.setattr("prjax.paths._free_bytes", lambda path: 0)
    o = tmp_path / "o"
    code, _, err = run_main(["--checkpoint", tiny_workdir, "--rgb", root / "rgb", "--sparse", root / "sparse",
                             "--out", o, "--quiet"], capsys)
    assert code == 2 and err == (f"error: cannot write the predictions in {o}: {o / 'f0.npy'}: "
                                 f"{os.strerror(errno.ENOSPC)} (free some space, or write elsewhere)\n"), err
    assert sorted(p.name for p in o.iterdir()) == ["f0.png", "predictions.json"]
    assert json.loads((o / "predictions.json").read_text())["frames"] == []
