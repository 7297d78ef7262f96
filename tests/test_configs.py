"""The shipped configs: they load, validate, carry the paper's settings, and the command
line accepts overrides (and rejects unknown fields)."""
import pathlib
import subprocess
import sys

import ml_collections
import pytest

from conftest import call_main

from prjax.checkpoint.schema import read_model
from prjax.config import base_config, load_config_file, validate_config
from prjax.tools import evaluate as evaluate_cli
from prjax.tools import train as train_cli

REPO = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = ("synthetic_tiny", "synthetic", "synthetic_outdoor", "nyu", "kitti")


def test_the_outdoor_recipe_configs_validate_and_agree():
    """pretrained/recipe_outdoor.sh's two stages: each validates on the PandaSet folder, and stage 2 (init_from)
    has stage 1's network (init_from checks every model field), the same PandaSet split, scans alone."""
    stage1, stage2 = load_config_file("pretrain_outdoor"), load_config_file("finetune_lidar")
    if not pathlib.Path(stage2.data.path).is_dir():
        pytest.skip(f"no PandaSet frames at {stage2.data.path} (../shared/realdata)")
    for c in (stage1, stage2):
        assert c.is_locked and validate_config(c) is None
    assert stage1.data.mix_path == stage2.data.path
    assert stage1.model.to_dict() == stage2.model.to_dict()
    assert (stage1.data.mix_frames, stage2.data.train_frames, stage2.data.val_frames) == (
        ("00000-00020",), ("00000-00020",), ("00021-00027",))
    assert stage2.data.holdout_fraction == 0.2 and stage2.init_from == "pretrained/outdoor"


def test_the_outdoor_recipe_ships_the_shipped_read_out(tmp_path, capsys):
    """pretrained/recipe_outdoor.sh's ship command, run on pretrained/outdoor's weights without their inference
    settings (as a training run saves them), writes pretrained/outdoor's model settings, its read-out included."""
    import json
    import shlex

    from prjax.tools import ship

    shipped, run = REPO / "pretrained" / "outdoor", tmp_path / "run"
    assert call_main(ship.main, ["--checkpoint", str(shipped), "--which", "latest", "--out", str(run),
                                 "--config.model.inference_scales=()", "--config.model.inference_flat_spread=0"],
                     capsys)[0] == 0
    words = shlex.split((REPO / "pretrained" / "recipe_outdoor.sh").read_text().replace("\\\n", " "), comments=True)
    argv = words[words.index("prjax.tools.ship") + 1:]
    argv[argv.index("--checkpoint") + 1] = str(run)
    argv[argv.index("--out") + 1] = str(tmp_path / "out")
    assert call_main(ship.main, argv, capsys)[0] == 0
    # read through the schema, as a checkpoint's settings are: a field added after the shipped model counts as its default
    got, want = (read_model(json.loads((d / "config.json").read_text())) for d in (tmp_path / "out", shipped))
    assert got == want and want["inference_scales"] and want["inference_flat_spread"] > 0


@pytest.mark.parametrize("name", CONFIGS)
def test_config_loads_locked_with_the_full_schema(name, tmp_path):
    c = load_config_file(name)
    assert isinstance(c, ml_collections.ConfigDict) and c.is_locked
    # same fields as the schema (nothing added or lost)
    def keys(d, prefix=""):
        out = set()
        for k, v in d.items():
            out |= keys(v, f"{prefix}{k}.") if isinstance(v, ml_collections.ConfigDict) else {prefix + k}
        return out
    assert keys(c) == keys(base_config())
    with pytest.raises(AttributeError):
        c.optim.learnin_rate = 1e-3
    if c.data.dataset in ("nyu", "kitti"):
        c.data.path = str(tmp_path)
    validate_config(c)


@pytest.mark.parametrize("name", CONFIGS)
def test_paper_optimiser(name):
    o = load_config_file(name).optim
    assert (o.lr, o.b1, o.b2, o.weight_decay) == (1e-3, 0.9, 0.999, 1e-6)
    assert (o.decay_factor, o.decay_every_epochs) == (0.2, 5)
    assert load_config_file(name).num_epochs == 20


def test_nyu_is_the_paper_setting():
    c = load_config_file("nyu")
    assert (c.data.dataset, c.data.height, c.data.width) == ("nyu", 228, 304)
    assert (c.data.sparse, c.data.num_sparse) == ("uniform", 500)
    assert c.batch_size == 32
    assert (c.model.name, c.model.num_planes, c.model.plane_setup) == ("prnet", 8, "UR")
    assert c.model.guided_filter and c.loss.use_confidence and c.loss.ce_weight == 0.7


def test_kitti_is_the_paper_setting():
    c = load_config_file("kitti")
    assert (c.data.dataset, c.data.height, c.data.width, c.data.sparse) == ("kitti", 256, 1216, "given")
    assert c.batch_size == 8
    assert (c.model.name, c.model.num_planes, c.model.plane_setup) == ("prnet", 64, "UR")
    assert 80 <= c.model.max_depth <= 100
    assert c.model.guided_filter and c.loss.use_confidence


def test_tiny_is_the_full_network_on_small_frames():
    c = load_config_file("synthetic_tiny")
    assert c.data.dataset == "synthetic" and c.data.height * c.data.width <= 96 * 128
    assert (c.model.name, c.model.num_planes, c.model.plane_setup) == ("prnet", 8, "UR")
    assert c.model.guided_filter and c.loss.use_confidence and c.loss.ce_weight == 0.7
    steps = (c.data.train_size // c.batch_size) * c.num_epochs
    assert 150 <= steps <= 300, steps
    assert c.batch_size <= 8


def test_synthetic_is_nyu_sized():
    c = load_config_file("synthetic")
    assert (c.data.height, c.data.width, c.data.num_sparse, c.batch_size) == (228, 304, 500, 32)


def test_nyu_without_path_fails_validation():
    with pytest.raises(ValueError, match="data.path"):
        validate_config(load_config_file("nyu"))


def test_a_mix_path_without_a_mix_fraction_is_refused(tmp_path):
    """Issue 30: data.mix_path alone trained with no mixing and said nothing."""
    c = load_config_file("synthetic_tiny")
    c.data.mix_path = str(tmp_path)
    with pytest.raises(ValueError) as e:
        validate_config(c)
    assert str(e.value).splitlines()[1].strip() == (
        f"data.mix_path={str(tmp_path)!r} without data.mix_fraction (0: no mixing): set the share of every epoch its "
        "frames take, e.g. --config.data.mix_fraction=0.5, or leave data.mix_path empty")
    c.data.mix_fraction = 0.5
    validate_config(c)


def test_command_line_overrides_and_errors(tmp_path, capsys):
    """``--config.<field>=...`` reaches the config; bad fields / paths fail before training."""
    code, _, err = call_main(train_cli.main, ["--config", REPO / "configs" / "nyu.py", "--config.batch_size=16",
                                              "--workdir", tmp_path / "w"], capsys)
    assert code != 0
    assert "data.path is empty" in err, err[-2000:]
    assert not (tmp_path / "w" / "checkpoints").exists()
    # the script itself, from another directory
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--config.model.num_planez=4"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode != 0 and "num_planez" in r.stderr


@pytest.mark.parametrize("body,problem", [
    ("def get_config():\n    return {'batch_size': 4}\n", "get_config() returned a dict, not an ml_collections.ConfigDict"),
    ("from prjax.config import base_config\n\ndef get_config():\n    c = base_config()\n"
     "    c.batch_size = c.data.no_such_field\n    return c\n", "get_config() failed: AttributeError"),
], ids=["wrong type", "missing field"])
def test_a_broken_config_file_is_one_line_naming_the_file(tmp_path, capsys, body, problem):
    """get_config() returning the wrong type or reading a missing field: one error line, exit 2 (issue 22, item 9)."""
    f = tmp_path / "mine.py"
    f.write_text(body)
    for main, args in ((train_cli.main, ["--config", f, "--workdir", tmp_path / "w"]),
                       (evaluate_cli.main, ["--baselines_only", "--config", f])):
        code, _, err = call_main(main, args, capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1, err
        assert lines[0].startswith(f"error: config file {f}: {problem}"), err
    assert not (tmp_path / "w").exists()


def test_a_shipped_config_is_found_by_name_from_any_folder(tmp_path, capsys, monkeypatch):
    """Issue 53, item 3: ``--config nyu``, ``nyu.py`` or ``configs/nyu.py`` from a folder that has no configs/
    is the shipped file (a regular install: the package data prjax/configs/); a local file of that name wins; an
    unknown name is one line listing the shipped configs."""
    from prjax import config as config_lib
    monkeypatch.chdir(tmp_path)
    shipped = config_lib.CONFIG_DIR / "nyu.py"
    assert shipped == REPO / "configs" / "nyu.py"                   # the source tree: its own configs/
    for spelling in ("nyu", "nyu.py", "configs/nyu.py", tmp_path / "configs" / "nyu.py"):
        assert config_lib.resolve_config_path(spelling) == shipped, spelling
    assert load_config_file(tmp_path / "nyu").data.dataset == "nyu"
    assert set(CONFIGS) | {"study", "finetune_lidar"} <= set(config_lib.config_names())
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "nyu.py").write_text("from configs_of_mine import nothing\n")
    assert config_lib.resolve_config_path("configs/nyu.py") == tmp_path / "configs" / "nyu.py"   # a local file wins
    code, _, err = call_main(train_cli.main, ["--config", "nosuch", "--workdir", "w"], capsys)
    assert code == 2 and err.startswith(f"error: config file not found: {tmp_path / 'nosuch'} (shipped configs: ")
    assert "synthetic_tiny" in err and err.count("\n") == 1 and not (tmp_path / "w").exists()
    code, _, err = call_main(train_cli.main, ["--config", "nyu", "--workdir", "w"], capsys)
    assert code == 2 and "data.path is empty" in err                  # the shipped nyu.py, loaded and validated
