"""Fine-tuning the shipped model on an RGB-D recording (issue 21): a folder of rgb/ + gt/ (no sparse/),
points drawn from the ground truth, the linear prior fed in training as at inference, config.init_from."""
import json
import math

import numpy as np
import pytest

from conftest import config_with
from prjax import baselines as bl
from prjax import train as train_lib
from prjax.data.pipeline import LinearPrior, make_dataset, pad_batch, stack_samples
from test_folder import _recording


def _ft_config(root, **fields):
    """configs/finetune_hololens.py shrunk: 32x48 windows of 48x72 frames, batch 2, 2 steps."""
    return config_with("finetune_hololens", {
        "data.path": str(root), "data.train_frames": ("00000-00005",), "data.val_frames": ("00006-00007",),
        "data.resize_long_side": 72, "data.height": 32, "data.width": 48, "data.num_sparse": 30,
        "data.val_size": 0, "data.num_workers": 1, "batch_size": 2, "num_epochs": 1, "max_steps": 2,
        "log_every_steps": 1, "checkpoint_every_steps": 0, "eval_every_epochs": 1, "num_val_pictures": 1,
        "progress_bar": False, **fields})


def test_linear_prior_samples_carry_the_linear_interpolation(tmp_path):
    _recording(tmp_path, n=8, h=48, w=72)
    ds = LinearPrior(make_dataset(_ft_config(tmp_path).data, "val", 0))
    s = ds.get(1)
    np.testing.assert_allclose(s["prior"], bl.linear_fill(s["sparse"]).reshape(s["sparse"].shape), atol=1e-6)
    b = stack_samples([ds.get(0), ds.get(1)])
    assert b["prior"].shape == (2, 32, 48, 1)
    padded, n = pad_batch(b, 4, (32, 48))
    assert n == 2 and padded["prior"].shape == (4, 32, 48, 1) and not padded["prior"][2:].any()
    assert "prior" in pad_batch(None, 2, (32, 48), optional=("prior",))[0]


@pytest.mark.slow(reason="fine-tunes the 14 M-parameter shipped model")
def test_fine_tune_the_shipped_model_on_a_recording(tmp_path, capsys):
    _recording(tmp_path / "rec", n=8, h=48, w=72)
    wd = tmp_path / "run"
    summary = train_lib.train_and_evaluate(_ft_config(tmp_path / "rec"), str(wd))
    out = capsys.readouterr().out
    assert "initialised from" in out and "pretrained/indoor/checkpoints/600" in out
    assert summary["step"] == 2 and math.isfinite(summary["best_rmse"])
    val = train_lib.read_jsonl(wd / "val.jsonl")[-1]
    # the linear prior the network is fed, scored in validation, equals linear interpolation computed here
    vds = make_dataset(_ft_config(tmp_path / "rec").data, "val", 0)
    rmse = []
    for i in range(len(vds)):
        s = vds.get(i)
        p, g = bl.linear_fill(s["sparse"]).reshape(s["gt"].shape), s["gt"]
        m = g > 0
        rmse.append(math.sqrt(float(np.mean((p[m] - g[m]) ** 2))))
    assert val["linear_prior/rmse"] == pytest.approx(np.mean(rmse), rel=1e-4)
    # the shipped model starts from that prior: two small steps keep it close to linear interpolation
    assert val["rmse"] < 2 * val["linear_prior/rmse"]
    cfg = json.loads((wd / "config.json").read_text())
    assert cfg["init_from"] == "pretrained/indoor" and cfg["model"]["prior_fill"] == "linear"


def test_a_run_trained_at_a_working_size_predicts_at_it(tmp_path, capsys):
    """Issue 30: configs/finetune_hololens.py trains at data.resize_long_side=256; its config.json must say
    model.inference_max_side=256 so that evaluate, predict, ship and export (all read config.json through
    checkpoint.load_checkpoint) run at that size by default; one note line says so."""
    from conftest import small_config
    from prjax.config import config_from_dict, run_config
    from prjax.train.setup import RunSetup

    cfg = small_config(**{"data.resize_long_side": 64})
    setup = RunSetup(cfg, tmp_path / "run", 0.0)
    try:
        assert setup._open_workdir() is None
    finally:
        setup.ckpts.close()
        setup.lock.release()
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["model"]["inference_max_side"] == 64 and cfg.model.inference_max_side == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and out.startswith("note: config.json saves model.inference_max_side=64 "
                                                   "(data.resize_long_side=64, the size this run trains at)")
    mixed = small_config(**{"data.mix_fraction": 0.5, "data.mix_resize_long_side": 256})
    assert run_config(mixed)[0].model.inference_max_side == 256
    assert run_config(small_config())[1] is None             # native size: nothing to save
    ft = config_from_dict(saved)
    assert run_config(ft)[1] is None                         # set already: kept, no note
