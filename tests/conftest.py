"""Shared test set-up: JAX's persistent compilation cache and data locations."""
import os
import pathlib

import jax
import pytest

import prjax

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


def tiny_config():
    """configs/synthetic_tiny.py at 64x64: 4 training frames, batch 2, 2 steps; 4 validation frames."""
    from prjax.config import load_config_file

    c = load_config_file("synthetic_tiny")
    c.data.height = c.data.width = TINY
    c.data.num_sparse = 60
    c.data.train_size = 4
    c.data.val_size = 4
    c.batch_size = 2
    c.num_epochs = 1
    c.max_steps = 2
    c.log_every_steps = 1
    c.checkpoint_every_steps = 0
    c.eval_every_epochs = 1
    c.num_val_pictures = 1
    c.progress_bar = False
    return c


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
