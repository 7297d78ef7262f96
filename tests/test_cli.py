"""Every command from a fresh working directory with relative paths only (a new user's first
commands), config overrides on the command line, and a checkpoint save that fails mid-run
(a work directory that becomes read-only) giving one clean error.

The training runs use ``tests/test_train.py``'s ``small_config`` shapes (32x48, batch 4,
8 steps per epoch), so the subprocesses load the session's compiled steps from the
persistent cache instead of compiling again.
"""
import json
import math
import os
import pathlib
import shutil
import signal
import stat
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from conftest import call_main

from prjax import checkpoint as ckpt_lib
from prjax import cli
from prjax import errors
from prjax.config import apply_overrides, base_config
from prjax.errors import ConfigError, PRJaxError
from prjax.tools import evaluate as evaluate_cli
from prjax.tools import export as export_cli
from prjax.tools import predict as predict_cli

REPO = pathlib.Path(__file__).resolve().parents[1]
CACHE = os.environ.get("PRJAX_JAX_CACHE", str(REPO / ".jax_cache"))
# configs/synthetic_tiny.py (the default) shrunk to test_train.small_config's shapes
SMALL = ["--config.data.height=32", "--config.data.width=48", "--config.data.num_sparse=40",
         "--config.data.train_size=32", "--config.data.val_size=8", "--config.batch_size=4",
         "--config.num_epochs=8", "--config.optim.decay_every_epochs=4", "--config.log_every_steps=1",
         "--config.eval_every_epochs=4", "--config.num_val_pictures=2", "--config.progress_bar=False"]


def _env():
    return dict(os.environ, PRJAX_JAX_CACHE=CACHE, PYTHONUNBUFFERED="1")


def _train(cwd, *args, timeout=900):
    return subprocess.run([sys.executable, str(REPO / "train.py"), *SMALL, *args], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------ overrides
def test_overrides_are_parsed_by_field_type():
    rest, ov = cli.split_overrides(["--checkpoint", "w", "--config.batch_size=8", "--config.model.dtype",
                                    "bfloat16", "--config.optim.lr=2e-4", "--config.data.augment=false"])
    assert rest == ["--checkpoint", "w"]
    cfg = apply_overrides(base_config(), ov)
    assert (cfg.batch_size, cfg.model.dtype, cfg.optim.lr, cfg.data.augment) == (8, "bfloat16", 2e-4, False)
    assert isinstance(apply_overrides(base_config(), ["optim.lr=1"]).optim.lr, float)
    with pytest.raises(ConfigError, match="unknown config field 'optim.learning_rate'"):
        apply_overrides(base_config(), ["optim.learning_rate=1"])
    with pytest.raises(ConfigError, match="batch_size"):
        apply_overrides(base_config(), ["batch_size=eight"])
    with pytest.raises(ConfigError, match="must look like"):
        apply_overrides(base_config(), ["batch_size"])
    with pytest.raises(PRJaxError, match="needs a value"):
        cli.split_overrides(["--config.batch_size"])


def test_path_arguments_are_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = predict_cli.build_parser().parse_args(["--checkpoint", "runs/x", "--rgb", "a.png", "--sparse",
                                                  "../b.png", "--out", "~/o"])
    assert args.checkpoint == tmp_path / "runs" / "x" and args.sparse == tmp_path.parent / "b.png"
    assert args.out == pathlib.Path.home() / "o"
    assert all(p.is_absolute() for p in (args.checkpoint, args.rgb, args.sparse, args.out))


# ------------------------------------------------------------------ every command, relative paths
def _frames(root: pathlib.Path, n: int = 2):
    rng = np.random.default_rng(0)
    for d in ("rgb", "sparse", "gt"):
        (root / d).mkdir(parents=True, exist_ok=True)
    for i in range(n):
        gt = np.tile(np.linspace(1.0, 4.0, 48, dtype=np.float32), (32, 1))
        sparse = np.where(rng.random(gt.shape) < 0.05, gt, 0).astype(np.float32)
        cv2.imwrite(str(root / "rgb" / f"f{i}.png"), rng.integers(0, 255, (32, 48, 3), dtype=np.uint8))
        np.save(root / "sparse" / f"f{i}.npy", sparse)
        np.save(root / "gt" / f"f{i}.npy", gt)


@pytest.mark.slow(reason="every command in its own Python process")
def test_every_command_with_relative_paths(tmp_path, monkeypatch, capsys):
    """train.py with its default work directory runs/<config name>, then evaluate, predict and export,
    all from a new working directory and with relative paths only."""
    r = _train(tmp_path, "--config.max_steps=4", "--config.checkpoint_every_steps=2")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    wd = tmp_path / "runs" / "synthetic_tiny"
    assert ckpt_lib.finished_steps(wd / "checkpoints") == [2, 4]
    val = [json.loads(line) for line in (wd / "val.jsonl").read_text().splitlines()]
    assert val and math.isfinite(val[-1]["rmse"])
    assert "Traceback" not in r.stderr

    monkeypatch.chdir(tmp_path)
    _frames(tmp_path / "frames")
    code, out, err = call_main(evaluate_cli.main, ["--checkpoint", "runs/synthetic_tiny", "--out", "eval_rel",
                                                   "--quiet"], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "eval_rel" / "metrics.json").read_text())["num_images"] == 8
    code, out, err = call_main(evaluate_cli.main, ["--baselines_only", "--dataset", "folder", "--data_path",
                                                   "frames", "--out", "eval_folder", "--quiet"], capsys)
    assert code == 0, err
    code, out, err = call_main(predict_cli.main, ["--checkpoint", "runs/synthetic_tiny/checkpoints/4",
                                                  "--rgb", "frames/rgb", "--sparse", "frames/sparse", "--gt",
                                                  "frames/gt", "--out", "pred", "--quiet"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "pred").glob("*.npy")) == ["f0.npy", "f1.npy"]
    code, out, err = call_main(export_cli.main, ["--checkpoint", "runs/synthetic_tiny", "--out",
                                                 "exp/model.jaxexport", "--height", "32", "--width", "48"], capsys)
    assert code == 0, err
    assert (tmp_path / "exp" / "model.jaxexport").stat().st_size > 1000


def _drop_privilege(cmd):
    """Root ignores permission bits: run ``cmd`` without CAP_DAC_OVERRIDE so that a read-only
    directory is read-only for it too."""
    if os.geteuid() != 0:
        return cmd
    if shutil.which("setpriv") is None:
        pytest.skip("running as root and setpriv (util-linux) is missing: cannot make a directory read-only")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--inh-caps=-all", "--", *cmd]


@pytest.mark.slow(reason="a training command in its own Python process")
def test_checkpoint_save_failure_is_one_clean_error(tmp_path):
    """The work directory becomes read-only after the first checkpoint: the run stops with one message
    naming the work directory and the cause, and the last good checkpoint stays readable."""
    wd = tmp_path / "run"
    cmd = _drop_privilege([sys.executable, str(REPO / "train.py"), *SMALL, "--workdir", "run",
                           "--config.checkpoint_every_steps=2"])
    with open(tmp_path / "stdout", "w") as out, open(tmp_path / "stderr", "w") as err:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=out, stderr=err)
        try:
            deadline = time.time() + 600
            while not ckpt_lib.finished_steps(wd / "checkpoints") and proc.poll() is None:
                assert time.time() < deadline, "no first checkpoint"
                time.sleep(0.05)
            assert proc.poll() is None, (tmp_path / "stderr").read_text()[-3000:]
            ro = stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP
            for d in (wd, wd / "checkpoints", wd / "best"):
                d.chmod(ro)
            code = proc.wait(timeout=600)
        finally:
            if proc.poll() is None:
                proc.kill()
            for d in (wd, wd / "checkpoints", wd / "best"):
                d.chmod(stat.S_IRWXU)
    stderr = (tmp_path / "stderr").read_text()
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2, stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith("error: cannot save"), stderr[-3000:]
    assert str(wd) in lines[0] and "Permission denied" in lines[0] and "last good checkpoint is step" in lines[0]
    good = ckpt_lib.finished_steps(wd / "checkpoints")
    assert good and f"step {good[-1]}" in lines[0]
    ck = ckpt_lib.load_checkpoint(wd, which="latest")          # the last good checkpoint is intact
    assert ck.step == good[-1]
    # once the directory is writable again the same command resumes from it
    r = _train(tmp_path, "--workdir", "run", "--config.checkpoint_every_steps=2", f"--config.max_steps={good[-1] + 2}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"resumed from {wd}/checkpoints/{good[-1]}" in r.stdout


# ------------------------------------------------------------------ signals
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_print_the_same_one_line(signum, capsys, sigint_default):
    """Issue 22, item 11: outside training's loop both stop a command with 'interrupted' and 128 + signal."""
    def body(args, overrides):
        os.kill(os.getpid(), signum)
        time.sleep(5)                      # the handler interrupts this
        raise AssertionError("not interrupted")

    handler = signal.getsignal(signal.SIGTERM)
    assert cli.run(body, cli.parser("x", "x"), []) == 128 + signum
    assert capsys.readouterr().err == "interrupted\n"
    assert signal.getsignal(signal.SIGTERM) == handler          # restored


@pytest.fixture
def sigint_ignored():
    """SIGINT ignored, as in a background job of a non-interactive shell or under nohup; restored after."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    yield
    signal.signal(signal.SIGINT, previous)


def test_stop_signals_leave_an_ignored_sigint_ignored(sigint_ignored):
    """Issue 30: an ignored SIGINT stays ignored under StopSignals (training, predict), SIGTERM is still taken."""
    term = signal.getsignal(signal.SIGTERM)
    with errors.StopSignals() as stop:
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGINT)           # ignored: not recorded
        assert stop.signum is None
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN and signal.getsignal(signal.SIGTERM) == term


def test_stop_signals_take_sigint_when_it_is_handled(sigint_default):
    with errors.StopSignals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.signum == signal.SIGINT
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_ignored_sigint_does_not_stop_a_command(sigint_ignored, capsys):
    def body(args, overrides):
        os.kill(os.getpid(), signal.SIGINT)
        return 0

    assert cli.run(body, cli.parser("x", "x"), []) == 0
    assert capsys.readouterr().err == ""


def test_sigterm_stops_evaluate_with_one_line(tmp_path):
    """A real evaluate run (baselines on synthetic frames) sent SIGTERM once it has started."""
    cmd = [sys.executable, "-u", str(REPO / "evaluate.py"), "--baselines_only", "--config.data.val_size=400",
           "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("prjax evaluate:")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143 and err == "interrupted\n", err[-2000:]
