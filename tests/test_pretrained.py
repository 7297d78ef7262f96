"""The shipped model (pretrained/indoor): found by name from any directory, intact (its checksum), never
written to by a command, and better than linear interpolation on the shared real NYU frames at both
resolutions of issue 14 (the bar it was shipped for; skipped without ../shared/realdata)."""
import json

import jax
import numpy as np
import pytest

from conftest import call_main
from prjax import checkpoint as ckpt_lib
from prjax.tools import evaluate as evaluate_cmd

SHIPPED = ckpt_lib.PRETRAINED_DIR / "indoor"


@pytest.fixture(autouse=True)
def _shipped():
    if not (SHIPPED / "config.json").is_file():
        pytest.skip(f"no shipped model at {SHIPPED}")


def _tree_files():
    return sorted((p.relative_to(SHIPPED), p.stat().st_mtime_ns) for p in SHIPPED.rglob("*"))


def test_found_by_name_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("indoor", "pretrained/indoor", str(tmp_path / "pretrained" / "indoor")):
        ck = ckpt_lib.load_for_inference(ckpt_lib.absolute(name))
        assert ck.path == SHIPPED / "checkpoints" / str(ck.step) and ck.workdir == SHIPPED
    assert ckpt_lib.is_shipped(SHIPPED) and not ckpt_lib.is_shipped(tmp_path)
    cfg = ck.config.model
    assert (cfg.prior, cfg.prior_skip, cfg.prior_fill, cfg.inference_max_side) == ("pyramid", True, "linear", 256)
    info = (SHIPPED / "MODEL.md").read_text()
    assert "configs/pretrain_indoor.py" in info and "git revision" in info
    assert sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file()) < 60e6


@pytest.mark.slow
@pytest.mark.parametrize("height,width", [(228, 304), (480, 640)])
def test_beats_linear_interpolation_on_the_real_nyu_frames(realdata, tmp_path, monkeypatch, capsys, height, width):
    monkeypatch.chdir(tmp_path)
    before = _tree_files()
    code, out, err = call_main(evaluate_cmd.main, ["--checkpoint", "pretrained/indoor", "--dataset", "nyu",
                                                   "--data_path", realdata / "nyu", "--height", height,
                                                   "--width", width, "--quiet"], capsys)
    assert code == 0, err
    m = json.loads((tmp_path / "eval" / "nyu" / "metrics.json").read_text())["methods"]
    net, lin = m["prnet"]["aggregate"], m["linear"]["aggregate"]
    assert np.isfinite(net["rmse"]) and net["rmse"] < lin["rmse"], (net, lin)
    assert net["delta1"] > lin["delta1"]
    assert _tree_files() == before                    # the shipped folder is never written to


def test_ship_writes_a_slim_loadable_copy_and_never_overwrites(tiny_workdir, tmp_path, capsys):
    from prjax.tools import ship

    out = tmp_path / "model"
    argv = ["--checkpoint", tiny_workdir, "--which", "latest", "--out", out, "--command", "python train.py (tiny)",
            "--config.model.inference_max_side=48"]
    code, _, err = call_main(ship.main, argv, capsys)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["MODEL.md", "checkpoints", "config.json", "train.jsonl",
                                                     "val.jsonl"]
    info = (out / "MODEL.md").read_text()
    assert "python train.py (tiny)" in info and "git revision" in info
    orig = ckpt_lib.load_checkpoint(tiny_workdir, which="latest")
    slim = ckpt_lib.load_checkpoint(out)
    assert slim.step == orig.step and slim.config.model.inference_max_side == 48
    assert ckpt_lib.saved_model_settings(slim.path)["plane_setup"] == orig.config.model.plane_setup   # issue 22
    for a, b in zip(*(jax.tree.leaves(c.variables) for c in (orig, slim))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    size = lambda d: sum(p.stat().st_size for p in d.rglob("*") if p.is_file())   # noqa: E731
    assert size(out / "checkpoints") < 0.5 * size(orig.path)          # no optimiser state
    code, _, err = call_main(ship.main, argv, capsys)
    assert code == 2 and "never overwritten" in err
