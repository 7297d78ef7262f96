"""prjax/evaluate.py and evaluate.py: metrics table + JSON on a tiny trained checkpoint, determinism,
checkpoint resolution, baselines on the real NYU / KITTI frames, the regression row, bad input.

Compile budget: the session fixture ``tiny_workdir`` trains PR-Net for 2 steps at 32x48
(the train and eval steps of tests/test_train.py's reference run); every test here then shares one
compilation of the eval forward pass (32x48, batch 1; ``prjax.evaluate.inference_fn`` is
cached per model config). The regression row adds one small compile. The fixture is also
used by tests/test_predict.py and tests/test_export.py (one training run per session).
"""
import json
import math
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import TINY_H, TINY_W, call_main, tiny_config

from prjax import checkpoint as ckpt_lib
from prjax import evaluate as ev
from prjax.tools import evaluate as evaluate_cli

REPO = pathlib.Path(__file__).resolve().parents[1]


def run_main(argv, capsys):
    return call_main(evaluate_cli.main, argv, capsys)


def metric_rows(result):
    return {m: [{k: v for k, v in r.items()} for r in d["per_image"]] for m, d in result["methods"].items()}


# ------------------------------------------------------------------ the table on a trained checkpoint
@pytest.mark.slow(reason="evaluates every method on full-size frames")
def test_metrics_table_and_json(tiny_workdir, tmp_path, capsys):
    out = tmp_path / "eval"
    code, stdout, err = run_main(["--checkpoint", str(tiny_workdir), "--out", str(out)], capsys)
    assert code == 0, err
    for text in ("PR-Net (step 2)", "linear interpolation", "classical fill", "nearest neighbour", "mean sparse",
                 "RMSE [m]", "MAE [m]", "REL", "d1 [%]", "ms/image"):
        assert text in stdout, text
    res = json.loads((out / "metrics.json").read_text())
    assert (out / "metrics.txt").read_text().strip() == res["table"].strip()
    assert res["units"] == "nyu" and res["num_images"] == 4 and res["step"] == 2
    assert list(res["methods"]) == ["prnet", "linear", "classical", "nearest", "mean_sparse"]
    for name, m in res["methods"].items():
        assert len(m["per_image"]) == 4
        agg = m["aggregate"]
        for k in ("rmse", "mae", "rel", "delta1", "delta2", "delta3", "irmse", "imae"):
            assert math.isfinite(agg[k]), (name, k)
        assert 0 <= agg["delta1"] <= agg["delta2"] <= agg["delta3"] <= 100  # percent
        assert agg["rmse"] == pytest.approx(m["aggregate_si"]["rmse"])      # metres stay metres
        assert agg["delta1"] == pytest.approx(100 * m["aggregate_si"]["delta1"])
        assert np.mean([r["rmse"] for r in m["per_image"]]) == pytest.approx(agg["rmse"])
        assert m["seconds_per_image"]["mean"] > 0
    # the network's numbers equal prjax.train's validation on the same frames
    val = [json.loads(l) for l in (tiny_workdir / "val.jsonl").read_text().splitlines()][-1]
    assert res["methods"]["prnet"]["aggregate"]["rmse"] == pytest.approx(val["rmse"], rel=1e-4)
    assert res["methods"]["mean_sparse"]["aggregate"]["rmse"] == pytest.approx(
        val["baseline_mean_sparse_rmse"], rel=1e-4)


@pytest.mark.slow(reason="two full evaluations")
def test_two_runs_give_identical_numbers(tiny_workdir, tmp_path):
    ck = ckpt_lib.load_checkpoint(tiny_workdir)
    a = ev.evaluate(ck.config, ck, out_dir=tmp_path / "a", verbose=False)
    ck2 = ckpt_lib.load_checkpoint(tiny_workdir / "checkpoints" / "2")      # a step dir, same weights
    b = ev.evaluate(ck2.config, ck2, out_dir=tmp_path / "b", verbose=False)
    assert metric_rows(a) == metric_rows(b)


@pytest.mark.slow(reason="two full evaluations")
def test_explicit_config_and_which_latest(tiny_workdir, tmp_path, capsys):
    # the shipped config has the same model settings as the run (only data sizes differ)
    code, stdout, err = run_main(["--checkpoint", str(tiny_workdir), "--which", "latest",
                                  "--config", str(REPO / "configs" / "synthetic_tiny.py"),
                                  "--config.data.height=32", "--config.data.width=48",
                                  "--config.data.val_size=2", "--out", str(tmp_path), "--quiet"], capsys)
    assert code == 0, err
    res = json.loads((tmp_path / "metrics.json").read_text())
    assert res["num_images"] == 2 and res["checkpoint"].endswith("checkpoints/2")
    # without --config, overrides change the run's saved config (outdoor scenes -> KITTI units) ...
    code, stdout, err = run_main(["--checkpoint", str(tiny_workdir), "--config.data.scene=outdoor",
                                  "--config.data.val_size", "2", "--out", str(tmp_path / "outdoor")], capsys)
    assert code == 0, err
    assert "RMSE [mm]" in stdout and "iRMSE [1/km]" in stdout
    res = json.loads((tmp_path / "outdoor" / "metrics.json").read_text())
    assert res["units"] == "kitti" and res["num_images"] == 2
    agg, si = res["methods"]["prnet"]["aggregate"], res["methods"]["prnet"]["aggregate_si"]
    assert agg["rmse"] == pytest.approx(1000 * si["rmse"]) and agg["irmse"] == pytest.approx(1000 * si["irmse"])
    # ... but not its model
    code, _, err = run_main(["--checkpoint", str(tiny_workdir), "--config.model.num_planes=16"], capsys)
    assert code == 2 and "cannot be overridden" in err


@pytest.mark.slow(reason="trains and evaluates a second network")
def test_regression_checkpoint_row(tiny_workdir, tmp_path, capsys):
    """A direct-regression run (written with prjax.checkpoint, untrained weights) adds its row."""
    import jax
    import jax.numpy as jnp
    from prjax import model as model_lib

    cfg = tiny_config()
    cfg.model.name = "regression"
    net = model_lib.build_model(cfg.model)
    shapes = jax.eval_shape(lambda: net.init(jax.random.PRNGKey(0), jnp.zeros((1, TINY_H, TINY_W, 3)),
                                             jnp.zeros((1, TINY_H, TINY_W, 1)), None, train=False))
    rng = np.random.default_rng(0)
    variables = jax.tree.map(lambda s: (0.02 * rng.standard_normal(s.shape)).astype(np.float32), shapes)
    variables["batch_stats"] = jax.tree.map(np.abs, variables["batch_stats"])
    wd = tmp_path / "regression_run"
    ckpt_lib.save_config(wd, cfg)
    ckpts = ckpt_lib.Checkpoints(wd)
    ckpts.save(1, {"step": np.int32(1), "params": variables["params"],
                   "batch_stats": variables["batch_stats"]}, {"step": 1})
    ckpts.close()

    out = tmp_path / "eval"
    code, stdout, err = run_main(["--checkpoint", str(tiny_workdir), "--regression_checkpoint", str(wd),
                                  "--max_images", "2", "--out", str(out)], capsys)
    assert code == 0, err
    assert "direct regression (step 1)" in stdout
    res = json.loads((out / "metrics.json").read_text())
    assert list(res["methods"]) == ["prnet", "regression", "linear", "classical", "nearest", "mean_sparse"]
    assert math.isfinite(res["methods"]["regression"]["aggregate"]["rmse"])

    # a PR-Net run given as --regression_checkpoint is refused
    code, _, err = run_main(["--checkpoint", str(tiny_workdir), "--regression_checkpoint", str(tiny_workdir),
                             "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "not the direct-regression baseline" in err


# ------------------------------------------------------------------ baselines on the real frames
def _gt_mean_rmse(ds_cfg, n):
    """Mean per-frame RMSE of predicting the frame's mean ground-truth depth everywhere (a constant)."""
    ds = ev.make_eval_dataset(ds_cfg, n)
    vals = []
    for i in range(len(ds)):
        g = ds.get(i)["gt"]
        v = g[g > 0]
        vals.append(float(np.sqrt(np.mean((v - v.mean()) ** 2))))
    return float(np.mean(vals))


@pytest.mark.parametrize("dataset, sub, n, units", [("nyu", "nyu", 4, "nyu"), ("kitti", "kitti", 3, "kitti")])
def test_baselines_on_real_frames(realdata, tmp_path, capsys, dataset, sub, n, units):
    out = tmp_path / dataset
    code, stdout, err = run_main(["--baselines_only", "--dataset", dataset, "--data_path", str(realdata / sub),
                                  "--out", str(out)], capsys)
    assert code == 0, err
    res = json.loads((out / "metrics.json").read_text())
    assert res["num_images"] == n and res["units"] == units
    assert ("RMSE [mm]" in stdout) == (units == "kitti")
    from prjax.config import base_config
    cfg = ev.prepare_data_config(base_config(), dataset, str(realdata / sub))
    const = _gt_mean_rmse(cfg, n)                                # metres
    for m in ("linear", "classical", "nearest"):
        rmse = res["methods"][m]["aggregate_si"]["rmse"]
        assert math.isfinite(rmse)
        assert rmse < 0.6 * const, (m, rmse, const)      # NYU classical: 0.66 m vs 1.27 m


# ------------------------------------------------------------------ bad input: message + exit 2
def test_missing_checkpoint_and_arguments(tmp_path, capsys):
    code, _, err = run_main(["--checkpoint", str(tmp_path / "nope")], capsys)
    assert code == 2 and "checkpoint not found" in err
    code, _, err = run_main([], capsys)
    assert code == 2 and "--checkpoint is required" in err
    (tmp_path / "empty").mkdir()
    code, _, err = run_main(["--checkpoint", str(tmp_path / "empty")], capsys)
    assert code == 2 and "not a prjax checkpoint" in err
    code, _, err = run_main(["--baselines_only", "--dataset", "nyu", "--data_path", str(tmp_path / "nyu")], capsys)
    assert code == 2 and "data path not found" in err
    code, _, err = run_main(["--baselines_only", "--dataset", "nyu"], capsys)
    assert code == 2 and "--data_path is required" in err


@pytest.mark.slow(reason="a full evaluation")
def test_config_that_does_not_match_the_checkpoint(tiny_workdir, tmp_path, capsys):
    # an explicit config with another D than the run's saved config
    code, _, err = run_main(["--checkpoint", str(tiny_workdir), "--config", str(REPO / "configs" / "synthetic_tiny.py"),
                             "--config.model.num_planes=16"], capsys)
    assert code == 2 and "model.num_planes: checkpoint 8 vs config 16" in err
    # a saved config that lies about D: the parameter shapes do not fit (caught before any apply)
    wd = tmp_path / "copy"
    shutil.copytree(tiny_workdir / "checkpoints", wd / "checkpoints")
    saved = json.loads((tiny_workdir / "config.json").read_text())
    saved["model"]["num_planes"] = 16
    (wd / "config.json").write_text(json.dumps(saved))
    code, _, err = run_main(["--checkpoint", str(wd)], capsys)     # the settings saved in the checkpoint say 8
    assert code == 2 and "model.num_planes=8 in the checkpoint, 16 in" in err
    for step_dir in (wd / "checkpoints").iterdir():                 # a checkpoint saved without them: the shapes
        shutil.rmtree(step_dir / "data", ignore_errors=True)
    code, _, err = run_main(["--checkpoint", str(wd)], capsys)
    assert code == 2 and "does not fit the network" in err and "num_planes=16" in err
    # a config override of a field that does not exist
    code, _, err = run_main(["--checkpoint", str(tiny_workdir), "--config", str(REPO / "configs" / "synthetic_tiny.py"),
                             "--config.model.planes=16"], capsys)
    assert code == 2 and "unknown config field" in err


def test_frame_without_sparse_points_is_an_error(tmp_path, capsys):
    import cv2

    root = tmp_path / "frames"
    for d in ("image", "sparse", "gt"):
        (root / d).mkdir(parents=True)
    cv2.imwrite(str(root / "image" / "a.png"), np.full((16, 16, 3), 100, np.uint8))
    cv2.imwrite(str(root / "sparse" / "a.png"), np.zeros((16, 16), np.uint16))
    cv2.imwrite(str(root / "gt" / "a.png"), np.full((16, 16), 512, np.uint16))
    code, _, err = run_main(["--baselines_only", "--dataset", "folder", "--data_path", str(root),
                             "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "no valid (> 0) point" in err and "a" in err
    # frames without any ground truth: nothing to evaluate (not a table of n/a)
    shutil.rmtree(root / "gt")
    cv2.imwrite(str(root / "sparse" / "a.png"), np.full((16, 16), 512, np.uint16))
    code, _, err = run_main(["--baselines_only", "--dataset", "folder", "--data_path", str(root),
                             "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "has ground truth" in err and "prjax.predict" in err


def test_holdout_says_which_frames_were_not_scored_and_why(tmp_path, capsys):
    """Issue 30: --holdout 0.2 on frames of 1 or 2 points holds nothing out; each such frame is said (stderr and
    metrics.json), and when no frame is left the error says why."""
    import cv2

    root = tmp_path / "frames"
    for d in ("image", "sparse"):
        (root / d).mkdir(parents=True)
    for name, n in (("a", 40), ("b", 2), ("c", 1)):
        sp = np.zeros((16, 16), np.uint16)
        sp.flat[np.linspace(0, 255, n).astype(int)] = 512 + np.arange(n)
        cv2.imwrite(str(root / "image" / f"{name}.png"), np.full((16, 16, 3), 100, np.uint8))
        cv2.imwrite(str(root / "sparse" / f"{name}.png"), sp)
    args = ["--baselines_only", "--dataset", "folder", "--data_path", str(root), "--holdout", "0.2",
            "--baselines", "linear,nearest"]
    code, out, err = run_main(args + ["--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    assert ("warning: frame b: not scored: --holdout 0.2 of its 2 sparse points is 0.4, which rounds to no held-out "
            "point") in err
    assert "warning: frame c: not scored: 1 sparse point, and at least one must stay in the input" in err
    assert "mean over 1 frames with ground truth" in out and "2 frame(s) not scored" in out
    res = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert res["holdout"] == 0.2 and [r["name"] for r in res["holdout_not_scored"]] == ["b", "c"]
    assert res["holdout_not_scored"][0]["reason"].startswith("not scored: --holdout 0.2 of its 2 sparse points")
    (root / "image" / "a.png").unlink()
    (root / "sparse" / "a.png").unlink()
    code, _, err = run_main(args, capsys)
    assert code == 2 and "error: none of the 2 evaluation frames could be scored with --holdout 0.2 (frame b: " in err


def test_an_unwritable_out_is_refused_before_the_evaluation(tmp_path, capsys, monkeypatch):
    """Issue 30: --out was checked only when the results were written, after the whole evaluation."""
    doc = tmp_path / "notes.txt"
    doc.write_text("mine")

    def no_evaluation(*a, **k):
        raise AssertionError("evaluated before --out was checked")

    monkeypatch.setattr(ev, "_iter_batches", no_evaluation)
    for out, why in ((doc / "eval", f"{doc} is a file, not a folder"), (doc, f"{doc} is a file, not a folder")):
        code, _, err = run_main(["--baselines_only", "--config.data.val_size=2", "--out", str(out)], capsys)
        assert code == 2 and err == f"error: cannot write the evaluation results in {out}: {why}\n", err
    assert doc.read_text() == "mine"


def test_command_line_exit_code_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "evaluate.py"), "--checkpoint", str(tmp_path / "missing")],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2
    assert "checkpoint not found" in r.stderr and "Traceback" not in r.stderr


def _tiny_folder(root):
    import cv2

    for d in ("image", "sparse", "gt"):
        (root / d).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    cv2.imwrite(str(root / "image" / "a.png"), rng.integers(0, 255, (16, 16, 3), dtype=np.uint8))
    cv2.imwrite(str(root / "sparse" / "a.png"), np.where(rng.random((16, 16)) < 0.3, 512, 0).astype(np.uint16))
    cv2.imwrite(str(root / "gt" / "a.png"), np.full((16, 16), 512, np.uint16))
    return root


@pytest.mark.parametrize("args, message", [
    (["--height", "-5"], "--height must be a positive number of pixels (0 = the dataset's size), got -5"),
    (["--width", "-1"], "--width must be a positive number of pixels (0 = the dataset's size), got -1"),
    (["--depth_scale", "inf"], "--depth_scale must be a positive, finite number"),
    (["--depth_scale", "nan"], "--depth_scale must be a positive, finite number"),
    (["--depth_scale", "-256"], "--depth_scale must be a positive, finite number"),
    (["--max_images", "-1"], "--max_images must be >= 0 (0 = all frames), got -1"),
], ids=["height", "width", "scale inf", "scale nan", "scale negative", "max_images"])
def test_bad_numeric_arguments_are_refused(tmp_path, capsys, args, message):
    """Issue 22, items 10 and 12: the argument checks export has (positive, finite), before any frame is read."""
    root = _tiny_folder(tmp_path / "frames")
    code, _, err = run_main(["--baselines_only", "--dataset", "folder", "--data_path", str(root),
                             "--out", str(tmp_path / "o"), *args], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {message}"), err
    assert not (tmp_path / "o").exists()


def test_a_size_larger_than_the_nyu_frame_is_refused(realdata, tmp_path, capsys):
    """Issue 22, item 7: --height 1000 --width 2000 on 640x480 frames enlarged image and ground truth and
    scored at 2000x1000; it is refused, and a size up to the frame still works."""
    base = ["--baselines_only", "--dataset", "nyu", "--data_path", str(realdata / "nyu"), "--max_images", "1",
            "--baselines", "nearest", "--out", str(tmp_path / "o")]
    code, _, err = run_main(base + ["--height", "1000", "--width", "2000"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "2000x1000 (W x H) is larger than the frame 640x480" in lines[0] and "up to 640x480" in lines[0], err
    code, _, err = run_main(base + ["--height", "480", "--width", "640"], capsys)
    assert code == 0, err


@pytest.mark.slow(reason="a full evaluation")
def test_a_checkpoint_without_config_json_refuses_other_model_settings(tiny_workdir, tmp_path, capsys):
    """Issue 22, item 4: a checkpoint copied away from its config.json, evaluated with a --config whose
    plane setup differs (same array shapes), gave wrong numbers silently. Every checkpoint now carries
    its model settings; a disagreement is one line. Checkpoints saved without them still load."""
    step = ckpt_lib.finished_steps(tiny_workdir / "checkpoints")[-1]
    bare = tmp_path / "bare" / str(step)
    shutil.copytree(tiny_workdir / "checkpoints" / str(step), bare)
    cfg_file = REPO / "configs" / "synthetic_tiny.py"
    assert ckpt_lib.saved_model_settings(bare)["plane_setup"] == "UR"
    for override, field in (("model.plane_setup=UA", "model.plane_setup='UR' in the checkpoint, 'UA' in --config"),
                            ("model.gf_radius=2", "model.gf_radius=4 in the checkpoint, 2 in --config"),
                            ("model.max_depth=80.0", "model.max_depth=10.0 in the checkpoint, 80.0 in --config")):
        code, _, err = run_main(["--checkpoint", bare, "--config", cfg_file, f"--config.{override}",
                                 "--out", tmp_path / "o"], capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and field in lines[0], err
        assert lines[0].startswith(f"error: checkpoint {bare} was trained with other model settings"), err
    # an inference-time setting may differ; the settings that match load
    ck = ckpt_lib.load_for_inference(bare, cfg_file, ["model.dtype=bfloat16"])
    assert ck.config.model.plane_setup == "UR"
    # a config.json that was edited after training is caught the same way
    wd = tmp_path / "edited"
    shutil.copytree(tiny_workdir / "checkpoints", wd / "checkpoints")
    saved = json.loads((tiny_workdir / "config.json").read_text())
    saved["model"]["plane_setup"] = "DA"
    (wd / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ckpt_lib.CheckpointError, match=r"model.plane_setup='UR' in the checkpoint, 'DA' in .*config.json"):
        ckpt_lib.load_checkpoint(wd)
    # a checkpoint saved before the settings were (the shipped one has none): loads unchecked
    shutil.rmtree(bare / "data")
    assert ckpt_lib.saved_model_settings(bare) is None
    assert ckpt_lib.load_for_inference(bare, cfg_file, ["model.plane_setup=UA"]).config.model.plane_setup == "UA"


def test_holdout_on_real_lidar_scans(realdata, tmp_path, capsys):
    """evaluate --holdout on the real KITTI scans (no ground truth): 20 % of each scan's points score the
    baselines' completion of the other 80 %; linear interpolation's figure is recomputed here."""
    from prjax import baselines as bl
    from prjax.data.folder import FolderDataset
    from prjax.data.pipeline import Holdout

    code, out, err = run_main(["--baselines_only", "--dataset", "folder", "--data_path",
                               realdata / "kitti" / "lidar_frames", "--holdout", 0.2, "--baselines", "linear,nearest",
                               "--units", "kitti", "--out", tmp_path / "ev"], capsys)
    assert code == 0, err
    res = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert res["holdout"] == 0.2 and "20% of each frame's points, held out" in out
    ds = Holdout(FolderDataset(realdata / "kitti" / "lidar_frames"), 0.2)
    s = ds.get(1)
    n = int((FolderDataset(realdata / "kitti" / "lidar_frames").get(1)["sparse"] > 0).sum())
    assert int((s["gt"] > 0).sum()) == round(0.2 * n)
    lin, g = bl.linear_fill(s["sparse"])[..., 0], s["gt"][..., 0]
    expect = 1000 * float(np.sqrt(np.mean((lin[g > 0] - g[g > 0]) ** 2)))
    assert res["methods"]["linear"]["per_image"][1]["rmse"] == pytest.approx(expect, rel=1e-4)
    assert res["methods"]["nearest"]["aggregate"]["rmse"] > res["methods"]["linear"]["aggregate"]["rmse"]


def test_a_repeated_baseline_or_no_method_at_all_is_refused(tmp_path, capsys):
    """Issue 53, items 7-8: --baselines linear,linear scored every frame twice (6 frames said for 3); no method at
    all blamed the frames' ground truth. Both are one line before any frame is read; 3 distinct frames count 3."""
    import cv2

    root = tmp_path / "frames"
    for d in ("image", "sparse", "gt"):
        (root / d).mkdir(parents=True)
    rng = np.random.default_rng(0)
    for name in ("a", "b", "c"):
        cv2.imwrite(str(root / "image" / f"{name}.png"), rng.integers(0, 255, (16, 16, 3), np.uint8))
        cv2.imwrite(str(root / "sparse" / f"{name}.png"),
                    np.where(rng.random((16, 16)) < 0.3, 512, 0).astype(np.uint16))
        cv2.imwrite(str(root / "gt" / f"{name}.png"), np.full((16, 16), 512, np.uint16))
    args = ["--baselines_only", "--dataset", "folder", "--data_path", str(root), "--out", str(tmp_path / "o")]
    code, _, err = run_main(args + ["--baselines", "linear,nearest,linear"], capsys)
    assert code == 2 and err == "error: --baselines names linear more than once; name each baseline once\n", err
    code, _, err = run_main(args + ["--baselines", ""], capsys)
    assert code == 2 and err.startswith("error: no method to evaluate: name a network") and "ground truth" not in err
    assert not (tmp_path / "o").exists()
    code, out, err = run_main(args + ["--baselines", "linear"], capsys)
    assert code == 0, err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["methods"]["linear"]
    assert m["num_images_with_gt"] == 3 and [r["name"] for r in m["per_image"]] == ["a", "b", "c"]
