"""Shared test set-up: JAX's persistent compilation cache, data locations, and the pytest-xdist workers
(pyproject's ``-n auto --dist loadfile``: each test file runs whole on one worker, the heaviest first)."""
import os
import pathlib
import shutil
import signal

import jax
import pytest
from filelock import FileLock

import prjax
from prjax.config import load_config_file

REPO = pathlib.Path(__file__).resolve().parents[1]
prjax.enable_compilation_cache()  # $PRJAX_JAX_CACHE or <repo>/.jax_cache
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# The real frames live beside the repository (never copied into it).
REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))


# Test files by measured cost, heaviest first (docs/install.md, "The test suite"). Under pytest-xdist a file runs whole on one
# worker (its module and session fixtures are built once there), and handing out the long files first keeps
# both workers busy to the end (longest processing time first). Files not named keep their order, after these.
HEAVY_FIRST = ("test_study.py", "test_train.py", "test_distributed.py", "test_cli.py", "test_model.py",
               "test_onnx.py", "test_inference_settings.py", "test_finetune.py", "test_conv.py", "test_predict.py",
               "test_pretrained.py", "test_evaluate.py", "test_layers.py", "test_prior.py")


# The fast tier compiles with XLA's backend (LLVM) optimisation off: its tests are bound by compilation (small
# frames, a few steps), which this halves, while the compiled code runs 2-4x slower. The slow tier (training
# runs, full-size frames) keeps XLA's default. Subprocesses of a test inherit the setting. An XLA_FLAGS that
# already sets the level is left as it is.
FAST_TIER_XLA_FLAG = "--xla_backend_optimization_level=0"


def pytest_configure(config):
    flags = os.environ.get("XLA_FLAGS", "")
    if config.getoption("markexpr", "").strip() == "not slow" and "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {FAST_TIER_XLA_FLAG}".strip()


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: in-file order kept


@pytest.hookimpl(optionalhook=True)   # pytest-xdist's hook: no error when it is not installed
def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker per available core, at most 4 (past that the longest file sets the time, and
    every worker is a JAX process with its own compiled steps). With $PYTEST_XDIST_AUTO_NUM_WORKERS set,
    None: pytest-xdist's own hook (called after this one) reads it."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    return max(1, min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


def shared_tmp(tmp_path_factory) -> pathlib.Path:
    """The session's temporary root, shared by all pytest-xdist workers (each has its own basetemp in it)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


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
    compiled step that tests/test_train.py's reference run uses. The first pytest-xdist worker to need it
    trains it (under a file lock); the others wait and read the same folder. Tests only read it."""
    from prjax import train as train_lib

    root = shared_tmp(tmp_path_factory)
    wd, done = root / "tiny_prnet", root / "tiny_prnet.done"
    with FileLock(str(root / "tiny_prnet.lock")):
        if not done.is_file():
            shutil.rmtree(wd, ignore_errors=True)   # a half-trained folder of a worker that crashed
            train_lib.train_and_evaluate(tiny_config(), str(wd))
            done.touch()
    return wd


def call_main(main, argv, capsys):
    """A command line's ``main(argv)`` in-process -> (exit code, stdout, stderr)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def sigint_default():
    """SIGINT handled as in an interactive start (Python's KeyboardInterrupt) for one test, restored after: a
    suite started as a background job of a non-interactive shell or under nohup inherits SIGINT ignored, and a
    test that sends itself SIGINT must not depend on how the suite was started (issue 29, item 2)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)

