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


TINY = 64  # frame size of the tiny trained checkpoint shared by the evaluate/predict/export tests


def config_with(base, fields: dict):
    """``configs/<base>.py`` (or the ConfigDict ``base``) with the dotted ``fields`` set
    (``ConfigDict.update_from_flattened_dict``): every test config shrinks a shipped one this way."""
    c = load_config_file(base) if isinstance(base, str) else base
    c.update_from_flattened_dict(dict(fields))
    return c


def tiny_config():
    """configs/synthetic_tiny.py at 64x64: 4 training frames, batch 2, 2 steps; 4 validation frames."""
    return config_with("synthetic_tiny", {
        "data.height": TINY, "data.width": TINY, "data.num_sparse": 60, "data.train_size": 4, "data.val_size": 4,
        "batch_size": 2, "num_epochs": 1, "max_steps": 2, "log_every_steps": 1, "checkpoint_every_steps": 0,
        "eval_every_epochs": 1, "num_val_pictures": 1, "progress_bar": False})


@pytest.fixture(scope="session")
def tiny_workdir(tmp_path_factory):
    """A workdir trained once per test session with ``tiny_config()`` (train_and_evaluate)."""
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
