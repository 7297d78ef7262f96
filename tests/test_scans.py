"""Learning from scans alone (issue 28): a folder of rgb/ + sparse/ and no gt/ trains on held-out points
(data.holdout_fraction, data.mix_holdout_fraction; prjax/data/pipeline.py Holdout and _scan_targets)."""
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from conftest import call_main, small_config
from prjax import baselines as bl
from prjax import losses
from prjax import train as train_lib
from prjax.config import base_config, validate_config
from prjax.data.folder import FolderDataset
from prjax.data.pipeline import BatchIterator, Holdout, make_dataset, validation_split, validation_targets
from prjax.data.synthetic import render_frame
from prjax.errors import ConfigError, DataError
from test_folder import _write

H, W = 64, 96


def _scans(root, n=5, gt=False):
    """rgb/ + sparse/ (uint16 millimetre PNGs; points on every 4th row, as a LiDAR's scan lines) + K.txt;
    gt/ (the dense depth, a second sensor) only with ``gt``."""
    K = None
    for i in range(n):
        rgb, depth, K = render_frame("indoor", H, W, seed=3, index=i)
        lines = (np.arange(H) % 4 == 0)[:, None] & (np.random.default_rng(i).random((H, W)) < 0.6)
        sparse = np.where(lines, depth, 0).astype(np.float32)
        _write(root, f"{i:05d}", (rgb * 255).astype(np.uint8), sparse, depth if gt else None, rgb_dir="rgb",
               scale=1000.0)
    np.savetxt(root / "K.txt", K.reshape(1, 9))
    return root


def _data(root, **fields):
    """A data config of the scan folder: 32x48 training windows of the 64x96 frames, 4 train + 1 val frame."""
    c = base_config()
    c.data.update_from_flattened_dict({
        "dataset": "folder", "path": str(root), "depth_scale": 1000.0, "sparse": "given", "height": 32,
        "width": 48, "train_frames": ("00000-00003",), "val_frames": ("00004",), "val_size": 0,
        "holdout_fraction": 0.2, **fields})
    return c


def _n(x):
    return int((np.asarray(x) > 0).sum())


def test_training_samples_hold_out_a_fraction_of_their_window(tmp_path):
    """(1) the split, after the crop / flip: input and target disjoint, their union the window's points, the
    target round(f * n) of them; a folder with gt/ (a second sensor) trains on gt/ at f = 0, on the held-out
    points at f > 0."""
    root = _scans(tmp_path / "scans")
    ds = make_dataset(_data(root).data, "train", 0)
    assert isinstance(ds, Holdout) and ds.per_epoch
    for index, epoch in ((0, 0), (2, 3)):
        s, window = ds.get(index, epoch), ds.dataset.get(index, epoch)      # the augmented window, all its points
        assert s["sparse"].shape == (32, 48, 1) and _n(window["sparse"]) > 100
        assert not ((s["sparse"] > 0) & (s["gt"] > 0)).any()
        np.testing.assert_array_equal(s["sparse"] + s["gt"], window["sparse"])
        assert _n(s["gt"]) == round(0.2 * _n(window["sparse"]))
    both = _scans(tmp_path / "two_lidars", gt=True)
    s = make_dataset(_data(both, holdout_fraction=0.0).data, "train", 0).get(1, 0)
    assert _n(s["gt"]) > 5 * _n(s["sparse"])                                # gt/ is the target, as before
    s = make_dataset(_data(both).data, "train", 0).get(1, 0)
    assert 0 < _n(s["gt"]) < _n(s["sparse"]) and not ((s["sparse"] > 0) & (s["gt"] > 0)).any()


def test_the_draw_is_seeded_by_frame_and_epoch_and_validation_by_frame(tmp_path):
    """(2) same (frame, epoch): same draw (a new dataset too); another epoch or frame: another draw. Without
    augmentation the window is the same in every epoch, so only the hold-out can differ. Validation
    (validation_targets: --holdout's protocol) draws the same points in every epoch."""
    root = _scans(tmp_path)
    c = _data(root, augment=False)
    ds = make_dataset(c.data, "train", 7)
    a = ds.get(1, 2)
    np.testing.assert_array_equal(make_dataset(c.data, "train", 7).get(1, 2)["gt"], a["gt"])
    b = ds.get(1, 3)
    np.testing.assert_array_equal(a["sparse"] + a["gt"], b["sparse"] + b["gt"])     # the same window ...
    assert not np.array_equal(a["gt"], b["gt"]) and _n(a["gt"]) == _n(b["gt"])       # ... another draw
    assert not np.array_equal(make_dataset(c.data, "train", 8).get(1, 2)["gt"], a["gt"])   # the seed
    val = validation_targets(c.data, make_dataset(c.data, "val", 7))
    assert isinstance(val, Holdout) and not val.per_epoch
    v0, v5 = val.get(0, 0), val.get(0, 5)
    np.testing.assert_array_equal(v0["gt"], v5["gt"])
    assert _n(v0["gt"]) == round(0.2 * _n(v0["sparse"] + v0["gt"])) > 0
    with_gt = _scans(tmp_path / "with_gt", gt=True)                  # a folder with gt/ validates on gt/
    vds = make_dataset(_data(with_gt).data, "val", 7)
    assert validation_targets(_data(with_gt).data, vds) is vds


def test_evaluation_scores_the_same_points_whatever_the_run_seed(tmp_path):
    """evaluate --holdout (make_eval_dataset) and a scans run's validation draw the same held-out points as each
    other, and for checkpoints trained with different seeds: their scores compare."""
    from prjax.evaluate import make_eval_dataset
    c = _data(_scans(tmp_path), augment=False)
    draws = []
    for seed in (0, 7):
        c.seed = seed
        draws += [make_eval_dataset(c, holdout=0.2).get(0)["gt"],
                  validation_targets(c.data, make_dataset(c.data, "val", seed)).get(0, 3)["gt"]]
    assert _n(draws[0]) == round(0.2 * _n(make_dataset(c.data, "val", 0).get(0)["sparse"])) > 0
    for d in draws[1:]:
        np.testing.assert_array_equal(d, draws[0])


def test_whole_frame_validation_is_evaluates_split(tmp_path):
    """data.val_whole_frames: the validation split is the whole frames with --holdout's points (the frames and
    points evaluate.py scores), not centre windows; frames of two sizes are one DataError naming both; only
    folder data has it."""
    from prjax.evaluate import make_eval_dataset, prepare_data_config
    root = _scans(tmp_path / "scans")
    c = _data(root, augment=False, val_whole_frames=True)
    v = validation_split(c.data, 3).get(0)
    assert v["sparse"].shape == (H, W, 1)
    assert validation_split(_data(root).data, 3).get(0)["sparse"].shape == (32, 48, 1)
    e = make_eval_dataset(prepare_data_config(c, data_path=str(root)), holdout=0.2).get(0)   # evaluate.py's split
    assert e["name"] == v["name"] == "00004" and _n(v["gt"]) > 0
    for k in ("rgb", "sparse", "gt"):
        np.testing.assert_array_equal(v[k], e[k])
    rgb, depth, _ = render_frame("indoor", H + 8, W, seed=3, index=9)
    _write(root, "00005", (rgb * 255).astype(np.uint8), depth, rgb_dir="rgb", scale=1000.0)
    with pytest.raises(DataError, match=r"data.val_whole_frames: the frames have different sizes \(00004 96x64, "
                                         r"00005 96x72, W x H\)"):
        validation_split(_data(root, val_whole_frames=True, val_frames=("00004-00005",)).data, 3)
    with pytest.raises(ConfigError, match="data.val_whole_frames .* needs data.dataset='folder', not 'synthetic'"):
        validate_config(small_config(**{"data.val_whole_frames": True}))


def test_resume_draws_the_same_batches(tmp_path):
    """(3) BatchIterator.restore continues with the very batches (inputs and held-out targets) of an
    uninterrupted run."""
    ds = make_dataset(_data(_scans(tmp_path)).data, "train", 1)
    with BatchIterator(ds, 2, seed=1, num_workers=2) as ref_it:
        ref = [next(ref_it) for _ in range(6)]
    it = BatchIterator(ds, 2, seed=1, num_workers=1)
    for _ in range(3):
        next(it)
    state = it.state()
    it.close()
    with BatchIterator(ds, 2, seed=1, num_workers=2) as res:
        res.restore(state)
        for want in ref[3:]:
            got = next(res)
            assert got["name"] == want["name"] and _n(got["gt"]) > 0
            for k in ("rgb", "sparse", "gt"):
                np.testing.assert_array_equal(got[k], want[k])


def test_the_loss_counts_only_the_held_out_points():
    """prjax/losses.py masks every term with gt > 0: the outputs at pixels that are not targets change nothing,
    at a target they do."""
    rng = np.random.default_rng(0)
    gt = np.zeros((1, 8, 8, 1), np.float32)
    gt[0, ::3, ::2, 0] = rng.uniform(1, 5, gt[0, ::3, ::2, 0].shape)
    planes = jnp.asarray([[1.0, 2.0, 3.0, 4.0, 5.0]])
    out = {"depth": rng.uniform(1, 5, gt.shape), "logits": rng.normal(size=(1, 8, 8, 5)),
           "refined_logits": rng.normal(size=(1, 8, 8, 5)), "residual": rng.uniform(-0.4, 0.4, gt.shape)}
    off = {k: np.where(gt > 0, v, v + 3.0) for k, v in out.items()}                 # changed where gt = 0
    on = {k: np.where(gt > 0, v + 3.0, v) for k, v in out.items()}
    loss = [float(losses.pr_loss({k: jnp.asarray(v, jnp.float32) for k, v in o.items()}, gt, planes,
                                 num_planes=5)[0]) for o in (out, off, on)]
    assert loss[0] == pytest.approx(loss[1], rel=1e-6) and abs(loss[2] - loss[0]) > 1e-3
    reg = [float(losses.regression_loss({"depth": jnp.asarray(o["depth"], jnp.float32)}, gt)[0])
           for o in (out, off, on)]
    assert reg[0] == pytest.approx(reg[1], rel=1e-6) and reg[2] != pytest.approx(reg[0])


def test_a_folder_without_gt_is_refused_without_a_fraction(tmp_path):
    """(5) no gt/ and holdout_fraction = 0: one line naming --config.data.holdout_fraction=0.2 (the mixed-in
    folder: mix_holdout_fraction); the fractions' ranges and scope are config errors."""
    root = _scans(tmp_path)
    with pytest.raises(DataError, match=r"no gt/ to train on.*--config\.data\.holdout_fraction=0\.2") as e:
        make_dataset(_data(root, holdout_fraction=0.0).data, "train", 0)
    assert "\n" not in str(e.value)
    assert make_dataset(_data(root, holdout_fraction=0.0).data, "val", 0).get(0)["gt"].max() == 0   # evaluate's
    c = base_config()
    c.data.update_from_flattened_dict({"height": 32, "width": 48, "train_size": 6, "mix_path": str(root),
                                       "mix_depth_scale": 1000.0, "mix_fraction": 0.25})
    with pytest.raises(DataError, match=r"--config\.data\.mix_holdout_fraction=0\.2"):
        make_dataset(c.data, "train", 0)
    for fields, match in (({"holdout_fraction": 1.0}, r"data\.holdout_fraction=1\.0: need a fraction in \[0, 1\)"),
                          ({"mix_holdout_fraction": -0.1}, "data.mix_holdout_fraction=-0.1: need a fraction"),
                          ({"dataset": "synthetic"}, "it needs data.dataset='folder'"),
                          ({"holdout_pattern": "lines"}, "data.holdout_pattern='lines': expected one of")):
        bad = _data(root, **fields)
        with pytest.raises(ConfigError, match=match):
            validate_config(bad)
    validate_config(_data(root))


def test_mixed_in_scans_train_on_held_out_points(tmp_path):
    """data.mix_holdout_fraction: the mixed-in frames of a scan folder hold out their points, per pass."""
    c = base_config()
    c.data.update_from_flattened_dict({"height": 32, "width": 48, "train_size": 6, "mix_path": str(_scans(tmp_path)),
                                       "mix_depth_scale": 1000.0, "mix_fraction": 0.25, "mix_holdout_fraction": 0.3})
    validate_config(c)
    ds = make_dataset(c.data, "train", 0)
    assert len(ds) == 8 and isinstance(ds.extra, Holdout)
    s, window = ds.get(7, 1), ds.extra.dataset.get(3, 0)     # 2 of 5 frames per epoch: epoch 1's 2nd is frame 3
    np.testing.assert_array_equal(s["sparse"] + s["gt"], window["sparse"])
    assert _n(s["gt"]) == round(0.3 * _n(window["sparse"])) and not ((s["sparse"] > 0) & (s["gt"] > 0)).any()
    assert ds.get(0)["name"].startswith("synthetic/")
    c.data.holdout_pattern = "rows"                    # data.holdout_pattern reaches the mixed-in folder's targets
    assert make_dataset(c.data, "train", 0).extra.pattern == "rows"
    assert make_dataset(_data(tmp_path, holdout_pattern="rows").data, "train", 0).pattern == "rows"


def test_the_linear_prior_is_interpolated_from_the_input_points_only(tmp_path):
    """(6) model.prior_fill="linear": LinearPrior wraps the hold-out (train and val), so the prior, and the linear
    baseline validation scores, see the input points, never the held-out targets."""
    from prjax.train.setup import _make_data

    cfg = small_config(**{"model.prior": "pyramid", "model.prior_fill": "linear"})
    cfg.data.update_from_flattened_dict(_data(_scans(tmp_path)).data.to_dict())
    train_ds, val_ds, train_iter, val_iter, _ = _make_data(cfg, 0, 1)
    train_iter.close()
    for s in (train_ds.get(1, 2), val_ds.get(0)):
        assert _n(s["gt"]) > 0 and not ((s["sparse"] > 0) & (s["gt"] > 0)).any()
        np.testing.assert_allclose(s["prior"], bl.linear_fill(s["sparse"]).reshape(s["sparse"].shape), atol=1e-6)
        everything = bl.linear_fill(s["sparse"] + s["gt"]).reshape(s["gt"].shape)
        on = s["gt"] > 0
        assert np.abs(s["prior"][on] - s["gt"][on]).mean() > np.abs(everything[on] - s["gt"][on]).mean() + 1e-3


def _scored_on_held_out_points(val_ds):
    """The mean-sparse reference's RMSE, per frame averaged, on the held-out points of ``val_ds``."""
    rmse = []
    for i in range(len(val_ds)):
        s = val_ds.get(i)
        on = s["gt"] > 0
        rmse.append(math.sqrt(float(np.mean((s["sparse"][s["sparse"] > 0].mean() - s["gt"][on]) ** 2))))
    return float(np.mean(rmse))


@pytest.mark.slow(reason="trains on a folder of scans")
def test_train_on_scans_alone_end_to_end(tmp_path, capsys):
    """(4) 2 steps on a folder of scans (32 training + 4 validation frames of 64x96, rgb/ + sparse/, millimetre
    PNGs; conftest's small config, so the session's compiled train step is reused), validated on the whole
    frames (data.val_whole_frames): it trains, validates on the held-out points (the mean-sparse reference
    validation reports is the one computed here on --holdout's draws), and its validation of the last step
    is what evaluate.py --holdout 0.2 reports for that checkpoint."""
    from prjax.tools import evaluate as evaluate_cli
    root = _scans(tmp_path / "scans", n=36)
    cfg = small_config(**{"max_steps": 2, "checkpoint_every_steps": 0, "eval_every_epochs": 1,
                          "num_val_pictures": 1})
    cfg.data.update_from_flattened_dict(_data(root, train_frames=("00000-00031",), val_frames=("00032-00035",),
                                              num_workers=1, val_whole_frames=True).data.to_dict())
    wd = tmp_path / "run"
    summary = train_lib.train_and_evaluate(cfg, str(wd))
    out = capsys.readouterr().out
    assert "20% of the points of every training frame held out" in out and "validation on held-out points" in out
    assert "val=4 (whole 96x64 frames)" in out
    val = train_lib.read_jsonl(wd / "val.jsonl")[-1]
    assert summary["step"] == 2 and math.isfinite(val["rmse"]) and val["rmse"] > 0
    vds = Holdout(FolderDataset(root, depth_scale=1000.0, frames=("00032-00035",)), 0.2, 0)
    assert val["mean_sparse/rmse"] == pytest.approx(_scored_on_held_out_points(vds), rel=1e-4)
    code, _, err = call_main(evaluate_cli.main, ["--checkpoint", wd, "--which", "latest", "--dataset", "folder",
                                                  "--data_path", root, "--depth_scale", "1000", "--holdout", "0.2",
                                                  "--baselines", "", "--units", "nyu", "--out", tmp_path / "ev"],
                             capsys)
    assert code == 0, err
    got = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert got["num_images"] == 4
    for k in ("rmse", "mae"):
        assert got["methods"]["prnet"]["aggregate"][k] == pytest.approx(val[k], rel=1e-4)


def test_flat_spread_pulls_the_training_depth_to_the_prior_on_flat_triangles(tmp_path, monkeypatch):
    """loss.flat_spread (RESEARCH.md O38): the training samples carry flat_weight = min(1, spread / s) of their
    input points (validation's do not), and the loss sees prior + w (depth - prior): at w = 0 the depth's
    gradient is 0 and the loss is the prior's error, at w = 1/2 half the gradient."""
    from types import SimpleNamespace

    from prjax import model as model_lib
    from prjax.train.setup import _make_data

    sp = np.zeros((20, 20), np.float32)                          # one triangle, corners 1, 1, 1.1 m: spread 0.1
    sp[2, 2], sp[2, 17], sp[17, 2] = 1.0, 1.0, 1.1
    w = bl.flat_weight(sp, 0.2)[..., 0]
    assert w[5, 5] == pytest.approx(0.5, rel=1e-5) and w[16, 16] == 1.0 and (bl.flat_weight(sp, 0.0) == 1).all()

    cfg = small_config(**{"model.prior": "pyramid", "model.prior_fill": "linear", "loss.flat_spread": 0.2})
    cfg.data.update_from_flattened_dict(_data(_scans(tmp_path)).data.to_dict())
    validate_config(cfg)
    train_ds, val_ds, train_iter, _, _ = _make_data(cfg, 0, 1)
    batch = next(iter(train_iter))
    train_iter.close()
    s = train_ds.get(1, 2)
    np.testing.assert_array_equal(s["flat_weight"], bl.flat_weight(s["sparse"], 0.2).reshape(s["sparse"].shape))
    assert 0 < s["flat_weight"].mean() < 1 and "flat_weight" in batch and "flat_weight" not in val_ds.get(0)
    for fields, match in (({"loss.flat_spread": -1.0}, r"loss\.flat_spread=-1\.0: must be finite and >= 0"),
                          ({"model.prior_fill": "pushpull"}, r"it needs model\.prior_fill='linear'")):
        bad = cfg.copy_and_resolve_references()
        bad.update_from_flattened_dict(fields)
        with pytest.raises(ConfigError, match=match):
            validate_config(bad)

    # the step's loss on a stand-in network whose depth is its one parameter (the regression net's L1 loss)
    monkeypatch.setattr(model_lib, "forward", lambda model, mc, v, *a, **k: ({"depth": v["params"]["d"]}, {}))
    mc = small_config(**{"model.name": "regression"}).model
    gt = np.array([3.0, 3.0, 3.0, 0.0], np.float32).reshape(1, 1, 4, 1)
    b = {"rgb": np.zeros((1, 1, 4, 3), np.float32), "sparse": np.zeros((1, 1, 4, 1), np.float32), "gt": gt,
         "prior": np.full((1, 1, 4, 1), 2.0, np.float32),
         "flat_weight": np.array([0.0, 0.5, 1.0, 1.0], np.float32).reshape(1, 1, 4, 1)}
    state = SimpleNamespace(params={"d": jnp.full((1, 1, 4, 1), 5.0)}, batch_stats={}, apply_fn=None)
    loss, _, _, grads = train_lib.loss_and_grads(state, b, model_config=mc, loss_config=cfg.loss)
    assert float(loss) == pytest.approx((1.0 + 0.5 + 2.0) / 3, rel=1e-6)      # |2-3|, |3.5-3|, |5-3| over 3 targets
    np.testing.assert_allclose(np.ravel(grads["d"]), [0.0, 0.5 / 3, 1 / 3, 0.0], rtol=1e-6)
    del b["flat_weight"]                                        # loss.flat_spread = 0: the depth itself
    assert float(train_lib.loss_and_grads(state, b, model_config=mc, loss_config=cfg.loss)[0]) == pytest.approx(2.0)


def test_gate_spread_samples_carry_the_spread_of_their_input_points(tmp_path):
    """model.gate_spread: training and validation samples carry spread = spread_feature of their input points
    (after the hold-out), what inference computes for the gate (prjax.readout.prior_spread_for)."""
    from prjax.train.setup import _make_data

    cfg = small_config(**{"model.prior": "pyramid", "model.prior_fill": "linear", "model.prior_gate": True,
                          "model.gate_spread": True})
    cfg.data.update_from_flattened_dict(_data(_scans(tmp_path)).data.to_dict())
    validate_config(cfg)
    train_ds, val_ds, train_iter, _, _ = _make_data(cfg, 0, 1)
    batch = next(iter(train_iter))
    train_iter.close()
    for s in (train_ds.get(1, 2), val_ds.get(0)):
        np.testing.assert_array_equal(s["spread"], bl.spread_feature(s["sparse"]).reshape(s["sparse"].shape))
        assert 0 < s["spread"].mean() < 1
    assert batch["spread"].shape == batch["sparse"].shape and "flat_weight" not in batch
    from prjax.data.pipeline import pad_batch      # validation pads the batch it feeds the eval step
    padded, n = pad_batch(batch, len(batch["rgb"]) + 2, batch["rgb"].shape[1:3])
    assert n == len(batch["rgb"]) and padded["spread"].shape[0] == n + 2 and "spread" in pad_batch(
        None, 2, batch["rgb"].shape[1:3], optional=("spread",))[0]


def test_a_frame_without_points_is_said_and_a_share_is_not_rounded_away(tmp_path):
    """Issue 53, item 13: a training frame whose scan has no point trained on nothing and said nothing: it is said
    (a warning naming the frame, once per frame); data.holdout_fraction=0.999 was announced as "100%"."""
    import warnings

    import cv2

    from prjax.data.pipeline import make_dataset
    from prjax.errors import PRJaxWarning
    from prjax.train.logs import fmt_percent
    root = _scans(tmp_path / "scans", n=5)
    cv2.imwrite(str(root / "sparse" / "00001.png"), np.zeros((H, W), np.uint16))
    ds = make_dataset(_data(root).data, "train", 0)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert _n(ds.get(0, 0)["gt"]) > 0 and not seen                 # a frame with points: nothing said
        assert _n(ds.get(1, 0)["gt"]) == 0
    assert [str(w.message) for w in seen] == [
        "training frame 00001 has no sparse point (> 0) in its sample: no input and no held-out target, it counts "
        "for nothing (a frame without points can be left out of data.train_frames)"]
    assert issubclass(seen[0].category, PRJaxWarning)
    assert [fmt_percent(f) for f in (0.2, 0.999, 0.0005, 0.125)] == ["20%", "99.9%", "0.05%", "12.5%"]
