"""The shipped outdoor model (pretrained/outdoor): found by name from any directory, its inference settings in its
config.json, within the size budget, documented (MODEL.md: the recipe and the git revision), and scored on the
PandaSet validation frames of ../shared/realdata against linear interpolation (skipped without them)."""
import json

import numpy as np
import pytest

from conftest import call_main
from prjax import checkpoint as ckpt_lib
from prjax.paths import absolute
from prjax.tools import evaluate as evaluate_cmd

SHIPPED = ckpt_lib.PRETRAINED_DIR / "outdoor"


@pytest.fixture(autouse=True)
def _shipped():
    if not (SHIPPED / "config.json").is_file():
        pytest.skip(f"no shipped model at {SHIPPED}")


def test_found_by_name_with_its_inference_settings(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("outdoor", "pretrained/outdoor"):
        ck = ckpt_lib.load_for_inference(absolute(name))
        assert ck.path == SHIPPED / "checkpoints" / str(ck.step) and ck.workdir == SHIPPED
    cfg = ck.config.model
    assert (cfg.num_planes, cfg.max_depth, cfg.prior_fill, cfg.prior_gate) == (16, 90.0, "linear", True)
    assert cfg.inference_max_side == 0                 # native resolution: trained on crops of native frames
    # the read-out of RESEARCH.md O36: also at 0.75x and 1.25x, pulled to linear on flat triangles
    assert tuple(cfg.inference_scales) == (0.75, 1.25) and cfg.inference_flat_spread == 0.2
    info = (SHIPPED / "MODEL.md").read_text()
    assert "pretrained/recipe_outdoor.sh" in info and "git revision" in info
    assert sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file()) < 60e6
    assert "outdoor" in ckpt_lib.pretrained_names() and ckpt_lib.is_shipped(SHIPPED)


@pytest.mark.slow(reason="the shipped model on 7 real 960x540 frames")
def test_on_the_pandaset_validation_frames(realdata, tmp_path, monkeypatch, capsys):
    """Frames 00021-00027 were never trained on (configs/pretrain_outdoor.py); the spinning LiDAR in, the forward
    LiDAR scored. The bar it was shipped at: RMSE below linear interpolation's, MAE within 1 % of it."""
    if not (realdata / "pandaset").is_dir():
        pytest.skip(f"no PandaSet frames under {realdata}")
    monkeypatch.chdir(tmp_path)
    code, out, err = call_main(evaluate_cmd.main, [
        "--checkpoint", "outdoor", "--dataset", "folder", "--data_path", realdata / "pandaset", "--depth_scale",
        "1000", "--config.data.val_frames=00021-00027", "--baselines", "linear", "--quiet", "--out", "ev"], capsys)
    assert code == 0, err
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())["methods"]
    net, lin = m["prnet"]["aggregate"], m["linear"]["aggregate"]
    assert np.isfinite(net["rmse"]) and net["rmse"] < lin["rmse"] and net["mae"] < 1.01 * lin["mae"], (net, lin)
