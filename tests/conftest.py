"""Shared test set-up: JAX's persistent compilation cache and data locations."""
import os
import pathlib

import jax
import pytest

import prjax
from prjax.config import load_config_file

REPO = pathlib.Path(__file__).resolve().parents[1]
prjax.enable_compilation_cache()  # $PRJAX_JAX_CACHE or <repo>/.jax_cache
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# The real frames live beside the repository (never copied into it).
REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))


@pytest.fixture(scope="session")
def realdata():
    """Path of ../shared/realdata; skips the test with a clear reason when absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real test frames not found at {REALDATA} (set PRJAX_REALDATA)")
    return REALDATA


def config_with(base, fields: dict):
    """``configs/<base>.py`` (or the ConfigDict ``base``) with the dotted ``fields`` set
    (``ConfigDict.update_from_flattened_dict``): every test config shrinks a shipped one this way."""
    c = load_config_file(base) if isinstance(base, str) else base
    c.update_from_flattened_dict(dict(fields))
    return c


def small_config(**overrides):
    """configs/synthetic_tiny.py shrunk for tests: 32x48 frames, 8 steps/epoch, 8 epochs = 64 steps.

    Every test that trains PR-Net in this process starts from it (``tiny_config`` too), changing only
    fields the compiled step does not depend on (``prjax.train.task._task_key``: not the model, loss,
    optimiser, frame size, epochs or steps per epoch), so one train step and one eval step are compiled
    per session; subprocesses with the same shapes load them from the persistent cache."""
    return config_with("synthetic_tiny", {
        "data.height": 32, "data.width": 48, "data.num_sparse": 40, "data.train_size": 32, "data.val_size": 8,
        "batch_size": 4, "num_epochs": 8, "optim.decay_every_epochs": 4, "log_every_steps": 1,
        "checkpoint_every_steps": 4, "keep_checkpoints": 3, "eval_every_epochs": 4, "num_val_pictures": 2,
        "progress_bar": False, "data.prefetch": 2, **overrides})


TINY_H, TINY_W = 32, 48  # frame size of the tiny trained checkpoint shared by the evaluate/predict/export tests


def tiny_config():
    """small_config() stopped after 2 steps (validated and saved at step 2), 4 validation frames."""
    return small_config(**{"data.val_size": 4, "max_steps": 2, "checkpoint_every_steps": 0,
                           "eval_every_epochs": 1, "num_val_pictures": 1})


@pytest.fixture(scope="session")
def tiny_workdir(tmp_path_factory):
    """A workdir trained once per test session with ``tiny_config()`` (train_and_evaluate): 2 steps of the
    compiled step that tests/test_train.py's reference run uses."""
    from prjax import train as train_lib

    wd = tmp_path_factory.mktemp("tiny_prnet")
    train_lib.train_and_evaluate(tiny_config(), str(wd))
    return wd


def call_main(main, argv, capsys):
    """A command line's ``main(argv)`` in-process -> (exit code, stdout, stderr)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err
