"""The shipped model (pretrained/indoor): found by name from any directory, intact (its checksum), never
written to by a command, and better than linear interpolation on the shared real NYU frames at both
resolutions of issue 14 (the bar it was shipped for; skipped without ../shared/realdata), and part of
a regular (not editable) install."""
import json
import os
import pathlib

import jax
import numpy as np
import pytest

from conftest import call_main
from prjax import checkpoint as ckpt_lib
from prjax.paths import absolute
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
        ck = ckpt_lib.load_for_inference(absolute(name))
        assert ck.path == SHIPPED / "checkpoints" / str(ck.step) and ck.workdir == SHIPPED
    assert ckpt_lib.is_shipped(SHIPPED) and not ckpt_lib.is_shipped(tmp_path)
    cfg = ck.config.model
    assert (cfg.prior, cfg.prior_skip, cfg.prior_fill, cfg.inference_max_side) == ("pyramid", True, "linear", 256)
    info = (SHIPPED / "MODEL.md").read_text()
    assert "configs/pretrain_indoor.py" in info and "git revision" in info
    assert sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file()) < 60e6


@pytest.mark.slow(reason="the shipped model on full-size real frames")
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


@pytest.mark.slow(reason="builds and installs a wheel")
def test_a_regular_install_finds_the_shipped_model_from_any_folder(tmp_path):
    """``pip install .`` (not editable, the wheel pip builds from the source tree) into a fresh virtual
    environment ships pretrained/ as package data: from another folder ``prjax-predict --checkpoint indoor``
    finds and runs the installed copy, an unknown name lists the shipped models, a local folder of that name
    still wins, and the installed model is not written to. prjax's dependencies are borrowed from this test's
    environment (a .pth line), so that only prjax itself is installed (no download but pip's build backend)."""
    import site
    import subprocess
    import sys
    import textwrap

    import cv2

    repo = pathlib.Path(__file__).resolve().parents[1]
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", venv], check=True, timeout=300)
    py = venv / "bin" / "python"
    purelib = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], check=True,
                             capture_output=True, text=True).stdout.strip()
    (pathlib.Path(purelib) / "_prjax_test_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    r = subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check", repo],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    installed = pathlib.Path(purelib) / "prjax" / "pretrained" / "indoor"
    assert (installed / "config.json").is_file() and (installed / "MODEL.md").is_file()
    assert sum(p.stat().st_size for p in installed.rglob("*") if p.is_file()) > 50e6          # the weights

    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "rgb").mkdir(parents=True)
    (elsewhere / "sparse").mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(elsewhere / "rgb" / "f0.png"), rng.integers(0, 255, (32, 48, 3), dtype=np.uint8))
    np.save(elsewhere / "sparse" / "f0.npy", np.where(rng.random((32, 48)) < 0.1, rng.uniform(1, 5, (32, 48)), 0)
            .astype(np.float32))
    env = {**os.environ, "PRJAX_JAX_CACHE": str(repo / ".jax_cache")}
    before = sorted((p.relative_to(installed), p.stat().st_mtime_ns) for p in installed.rglob("*"))

    def run(*argv):
        return subprocess.run([str(a) for a in argv], cwd=elsewhere, env=env, capture_output=True, text=True,
                              timeout=900)

    shipped = ckpt_lib.pretrained_names()              # every model of the source tree's pretrained/ is installed
    assert "indoor" in shipped and "outdoor" in shipped
    where = run(py, "-c", textwrap.dedent("""
        import prjax, prjax.checkpoint as c
        from prjax.paths import absolute
        ck = c.load_for_inference(absolute("indoor"))
        print(prjax.__file__, c.PRETRAINED_DIR, ",".join(c.pretrained_names()), ck.workdir, c.is_shipped(ck.path))"""))
    assert where.returncode == 0, where.stderr[-3000:]
    assert where.stdout.split() == [str(pathlib.Path(purelib) / "prjax" / "__init__.py"), str(installed.parent),
                                    ",".join(shipped), str(installed), "True"]
    predict = [venv / "bin" / "prjax-predict", "--rgb", "rgb", "--sparse", "sparse", "--no_panels", "--quiet"]
    r = run(*predict, "--checkpoint", "indoor", "--out", "pred")
    assert r.returncode == 0, r.stderr[-3000:]
    assert (elsewhere / "pred" / "f0.npy").is_file() and (np.load(elsewhere / "pred" / "f0.npy") > 0).all()
    r = run(*predict, "--checkpoint", "nosuchmodel", "--out", "pred2")
    assert r.returncode == 2 and (f"checkpoint not found: {elsewhere / 'nosuchmodel'} (shipped models: "
                                  f"{', '.join(shipped)})") in r.stderr, r.stderr
    (elsewhere / "indoor").mkdir()                                     # a local folder of that name wins
    r = run(*predict, "--checkpoint", "indoor", "--out", "pred3")
    assert r.returncode == 2 and f"{elsewhere / 'indoor'} is not a prjax checkpoint" in r.stderr, r.stderr
    assert sorted((p.relative_to(installed), p.stat().st_mtime_ns) for p in installed.rglob("*")) == before

    # the configs are package data too (issue 53, item 3): found by name, or spelt configs/NAME.py, from here
    configs = pathlib.Path(purelib) / "prjax" / "configs"
    assert {p.name for p in (repo / "configs").glob("*.py")} <= {p.name for p in configs.glob("*.py")}
    r = run(py, "-c", "from prjax.config import CONFIG_DIR, load_config_file as l; "
                      "print(CONFIG_DIR, l('synthetic_tiny').data.height, l('configs/nyu.py').data.dataset)")
    assert r.returncode == 0 and r.stdout.split() == [str(configs), "64", "nyu"], r.stdout + r.stderr[-3000:]
    r = run(venv / "bin" / "prjax-train", "--config.data.no_such_field=1")          # the default config, loaded
    assert r.returncode == 2 and "no_such_field" in r.stderr and "not found" not in r.stderr, r.stderr
    r = run(venv / "bin" / "prjax-train", "--config", "configs/nyu.py", "--workdir", "w")
    assert r.returncode == 2 and "data.path is empty" in r.stderr, r.stderr
    r = run(py, "-m", "prjax.study", "--quick", "--steps", "-1")                     # configs/study.py, loaded
    assert r.returncode == 2 and "--steps must be >= 0 (0 = configs/study.py's" in r.stderr, r.stderr
