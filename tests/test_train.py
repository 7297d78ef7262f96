"""Training loop: end to end on tiny synthetic data, schedule, exact resume, checkpoint
fallback, NaN guard, config validation, and 2-device data parallelism (subprocess).

The end-to-end tests share one compiled network (``prjax.train.build_task`` caches
the compiled steps per config), trained once by the session fixture ``base_run``.
"""
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import jax

from conftest import config_with, small_config  # noqa: F401 -- small_config: also for the scripts below
from prjax import checkpoint as ckpt_lib
from prjax.checkpoint import inference as ckpt_inference, reports as ckpt_reports   # their private helpers
from prjax import train as train_lib
from prjax.train import setup as train_setup   # where Run looks up build_task
from prjax.config import apply_overrides, base_config, load_config_file, validate_config

REPO = pathlib.Path(__file__).resolve().parents[1]


def losses_by_step(workdir) -> dict:
    return {r["step"]: r["loss"] for r in train_lib.read_jsonl(pathlib.Path(workdir) / "train.jsonl")}


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def base_run(tmp_path_factory):
    """The uninterrupted reference run (64 steps); compiles the network once for the session."""
    workdir = tmp_path_factory.mktemp("base")
    before = dict(train_lib.TRACE_COUNTS)
    summary = train_lib.train_and_evaluate(small_config(), str(workdir))
    traces = {k: train_lib.TRACE_COUNTS[k] - before.get(k, 0) for k in ("train_step", "eval_step")}
    return workdir, summary, traces


# ------------------------------------------------------------------------- end to end
@pytest.mark.slow(reason="trains until the loss improves")
def test_trains_end_to_end(base_run):
    workdir, summary, traces = base_run
    assert summary["step"] == summary["total_steps"] == 64
    # compiled at most once (none if an earlier test of the session compiled the same task, as the tiny
    # checkpoint of conftest does): no retracing over 64 steps and 2 validations
    assert traces["train_step"] <= 1 and traces["eval_step"] <= 1, traces

    train = train_lib.read_jsonl(workdir / "train.jsonl")
    assert [r["step"] for r in train] == list(range(1, 65))
    for key in ("loss", "depth_l1", "ce", "ce_refined", "residual", "lr", "step_time", "grad_norm"):
        assert all(math.isfinite(r[key]) for r in train), key
    first = np.mean([r["loss"] for r in train[:8]])
    last = np.mean([r["loss"] for r in train[-8:]])
    assert last < 0.8 * first, (first, last)

    val = train_lib.read_jsonl(workdir / "val.jsonl")
    assert [r["epoch"] for r in val] == [4, 8]
    end = val[-1]
    for key in ("rmse", "mae", "rel", "delta1", "delta2", "delta3", "irmse", "imae",
                "plane_expectation/rmse", "argmax_decode/rmse", "mean_sparse/rmse"):
        assert math.isfinite(end[key]), key
    assert end["rmse"] < end["baseline_mean_sparse_rmse"], end
    assert summary["best_rmse"] == pytest.approx(min(r["rmse"] for r in val))

    # artefacts
    assert json.loads((workdir / "config.json").read_text())["model"]["num_planes"] == 8
    for png in ("plots/train.png", "plots/val.png"):
        assert (workdir / png).stat().st_size > 1000, png
    assert sorted(p.name for p in (workdir / "samples").glob("*.png")) == [
        "val_step0000032.png", "val_step0000064.png"]
    # last k=3 checkpoints (every 4 steps and the last) and the best one
    assert ckpt_lib.finished_steps(workdir / "checkpoints") == [56, 60, 64]
    best = ckpt_lib.finished_steps(workdir / "best")
    best_step = min(val, key=lambda r: r["rmse"])["step"]
    assert best == [best_step]


@pytest.mark.slow(reason="the command in its own Python process")
def test_plots_only_command(base_run, tmp_path):
    workdir, _, _ = base_run
    (workdir / "plots" / "train.png").unlink()
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--workdir", str(workdir), "--plots_only"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (workdir / "plots" / "train.png").is_file()


KILLED_RUN = textwrap.dedent(r"""
    import sys
    import jax
    jax.config.update("jax_compilation_cache_dir", sys.argv[2])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    sys.path.insert(0, sys.argv[3])
    from test_train import small_config
    from prjax import train
    train.train_and_evaluate(small_config(max_steps=16), sys.argv[1])
""")


@pytest.mark.slow(reason="trains, is killed, resumes")
def test_sigkill_exact_resume_and_checkpoint_fallback(base_run, tmp_path):
    """A run SIGKILLed after its step-8 checkpoint resumes (from 8 or later) to step 16 with
    the same losses as the uninterrupted run; then a corrupt latest checkpoint (16) falls
    back to 12 with a warning and re-trains 13..16 exactly."""
    import signal
    import time

    base_dir, _, _ = base_run
    reference = losses_by_step(base_dir)
    workdir = tmp_path / "run"
    cache = jax.config.jax_compilation_cache_dir or str(REPO / ".jax_cache")
    with open(tmp_path / "killed.log", "w") as out:
        proc = subprocess.Popen([sys.executable, "-c", KILLED_RUN, str(workdir), cache, str(REPO / "tests")],
                                stdout=out, stderr=subprocess.STDOUT)
        try:
            deadline = time.time() + 400
            while not (workdir / "checkpoints" / "8").is_dir():   # appears when committed (atomic rename)
                assert proc.poll() is None, (tmp_path / "killed.log").read_text()[-3000:]
                assert time.time() < deadline, "no checkpoint 8"
                time.sleep(0.05)
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    done = ckpt_lib.finished_steps(workdir / "checkpoints")
    assert 8 <= max(done) < 16

    s2 = train_lib.train_and_evaluate(small_config(max_steps=16), str(workdir))
    assert s2["resumed_from"] == max(done) and s2["step"] == 16
    assert s2["train_traces"] == 0            # the compiled step is shared, never retraced
    got = losses_by_step(workdir)
    assert sorted(got) == list(range(1, 17))
    for step in range(1, 17):
        assert got[step] == pytest.approx(reference[step], rel=1e-6, abs=1e-6), step

    # corrupt every file of the latest checkpoint (16): resume must fall back to 12
    latest = workdir / "checkpoints" / "16"
    assert latest.is_dir()
    for p in latest.rglob("*"):
        if p.is_file():
            p.write_bytes(b"\0garbage")
    with pytest.warns(ckpt_lib.CheckpointWarning, match="checkpoints/16"):
        s3 = train_lib.train_and_evaluate(small_config(max_steps=16), str(workdir))
    assert s3["resumed_from"] == 12 and s3["step"] == 16
    assert (workdir / "corrupt_checkpoints" / "checkpoints_16").is_dir()   # kept aside, not deleted
    assert (workdir / "checkpoints" / "16" / "state").is_dir()              # re-saved, readable
    got = losses_by_step(workdir)
    assert sorted(got) == list(range(1, 17))  # records after step 12 were replaced, not duplicated
    for step in range(13, 17):
        assert got[step] == pytest.approx(reference[step], rel=1e-6, abs=1e-6), step


# Where in the loop the signal arrives: (Run method, the value of run.step when it is called).
SIGNAL_POINTS = [("train_one_step", 5), ("fetch_metrics", 6), ("validate", 8), ("save_checkpoint", 4)]
SIGNAL_RUN_STEPS = 10   # past every point (validation at the epoch end, step 8); the resumed run goes on to it


@pytest.mark.slow(reason="trains, is interrupted at four points, resumes")
@pytest.mark.parametrize("point,signum", [(p, s) for p, s in zip(
    SIGNAL_POINTS, [signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGTERM])], ids=lambda v: str(v))
def test_signal_saves_a_consistent_checkpoint_and_resumes_exactly(base_run, tmp_path, monkeypatch, point, signum,
                                                                  sigint_default):
    """SIGINT / SIGTERM at several points of the loop (inside a step, while metrics are fetched, during
    validation, during a save): the run finishes the step, saves it under its own label, raises one
    Interrupted error (exit 128 + signal), and the resumed run matches the uninterrupted one."""
    base_dir, _, _ = base_run
    reference = losses_by_step(base_dir)
    method, at = point
    original = getattr(train_lib.Run, method)
    sent = []

    def wrapped(self, *a, **k):
        if self.step == at and not sent:
            sent.append(self.step)
            os.kill(os.getpid(), signum)      # handled by the loop: only recorded
        return original(self, *a, **k)

    monkeypatch.setattr(train_lib.Run, method, wrapped)
    cfg = small_config(max_steps=SIGNAL_RUN_STEPS, eval_every_epochs=1)
    workdir = tmp_path / "run"
    handlers = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]
    with pytest.raises(train_lib.Interrupted, match=signal.Signals(signum).name) as info:
        train_lib.train_and_evaluate(cfg, str(workdir))
    assert sent and info.value.exit_code == 128 + signum
    monkeypatch.setattr(train_lib.Run, method, original)
    saved = ckpt_lib.finished_steps(workdir / "checkpoints")
    stopped = saved[-1]
    assert stopped in (at, at + 1)                  # the step that was running when the signal came
    state = ckpt_inference._restore_state(workdir / "checkpoints" / str(stopped))
    assert int(np.asarray(state["step"])) == stopped   # the label is the content's step
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == handlers   # restored

    s2 = train_lib.train_and_evaluate(cfg, str(workdir))
    assert s2["resumed_from"] == stopped and s2["step"] == SIGNAL_RUN_STEPS
    got = losses_by_step(workdir)
    assert sorted(got) == list(range(1, SIGNAL_RUN_STEPS + 1))
    for step in range(1, SIGNAL_RUN_STEPS + 1):
        assert got[step] == pytest.approx(reference[step], rel=1e-6, abs=1e-6), step


def test_interrupted_command_prints_one_line(tmp_path, capsys):
    """The command line turns Interrupted into one line and its exit status; a bare Ctrl-C outside the
    loop into 'interrupted' and 130, with no traceback."""
    from prjax import cli

    def interrupted(args, overrides):
        raise train_lib.Interrupted("SIGTERM at step 3/9: stopped", exit_code=143)

    def ctrl_c(args, overrides):
        raise KeyboardInterrupt

    assert cli.run(interrupted, cli.parser("x", "x"), []) == 143
    assert capsys.readouterr().err == "error: SIGTERM at step 3/9: stopped\n"
    assert cli.run(ctrl_c, cli.parser("x", "x"), []) == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_partial_checkpoint_is_ignored(tmp_path):
    """A save cut by SIGKILL leaves only an orbax temporary directory: it is not a checkpoint,
    the previous one is restored and the temporary one is cleaned up."""
    state = {"step": np.asarray(4), "params": {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}}
    c = ckpt_lib.Checkpoints(tmp_path, keep=3)
    try:
        c.save(4, state, {"train_iterator": {"epoch": 0, "position": 4}})
    finally:
        c.close()
    tmp = tmp_path / "checkpoints" / "8.orbax-checkpoint-tmp-1234"
    (tmp / "state").mkdir(parents=True)
    (tmp / "state" / "junk").write_bytes(b"partial")
    c = ckpt_lib.Checkpoints(tmp_path, keep=3)
    try:
        assert c.latest_step() == 4
        step, restored, data = c.restore(state)
        assert step == 4 and data["train_iterator"]["position"] == 4
        np.testing.assert_array_equal(restored["params"]["w"], state["params"]["w"])
    finally:
        c.close()
    assert not tmp.exists()


def _flip_low_bits(step_dir: pathlib.Path, flips: int = 22) -> None:
    """XOR the low bit of ``flips`` 4-byte words in the middle of the largest array file (orbax still
    decodes such a file: the values change silently)."""
    big = max((p for p in (step_dir / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    b = bytearray(big.read_bytes())
    for i in range(flips):
        j = len(b) // 2 + i * 4099
        b[j:j + 4] = bytes(x ^ 0x01 for x in b[j:j + 4])
    big.write_bytes(bytes(b))


def test_bit_flipped_checkpoint_is_refused_and_training_falls_back(tmp_path):
    """A checksum written at save time and verified at load: a bit-flipped checkpoint is refused with one
    line (inference) and skipped with one warning (training resume, which restores the previous one)."""
    import warnings
    import orbax.checkpoint as ocp

    from prjax import cli

    rng = np.random.default_rng(0)

    def state(step):
        return {"step": np.asarray(step), "params": {"w": rng.normal(size=(1000, 1000)).astype(np.float32)}}

    c = ckpt_lib.Checkpoints(tmp_path, keep=3)
    try:
        for step in (4, 8):
            c.save(step, state(step), {"train_iterator": {"epoch": 0, "position": step}})
    finally:
        c.close()
    step_dir = tmp_path / "checkpoints" / "8"
    _flip_low_bits(step_dir)
    raw = ocp.StandardCheckpointer().restore(step_dir / "state")    # orbax alone does not notice
    assert raw["params"]["w"].shape == (1000, 1000)
    with pytest.raises(ckpt_lib.CheckpointError, match=r"checkpoints/8 is corrupt: .*SHA-256"):
        ckpt_inference._restore_state(step_dir)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = ckpt_lib.Checkpoints(tmp_path, keep=3)
        try:
            step, restored, data = c.restore(state(0))
        finally:
            c.close()
    assert step == 4 and data == {"train_iterator": {"epoch": 0, "position": 4}}
    assert "sha256" not in restored
    assert len(caught) == 1 and issubclass(caught[0].category, ckpt_lib.CheckpointWarning)
    with cli.one_line_warnings():          # as the command lines print it
        w = caught[0]
        text = warnings.formatwarning(w.message, w.category, w.filename, w.lineno)
    assert text.startswith("warning: checkpoint ") and "corrupt" in text and text.count("\n") == 1, text


def test_checksum_covers_every_leaf_and_the_data_item():
    tree = {"step": np.asarray(3), "params": {"a": np.ones((2, 3), np.float32), "b": np.zeros(4, np.int32)}}
    saved = ckpt_lib.with_checksum(tree)
    assert ckpt_lib.verify_checksum(saved, "x").keys() == tree.keys()
    for change in ({"step": np.asarray(4)}, {"params": {"a": np.ones((3, 2), np.float32), "b": tree["params"]["b"]}},
                   {"params": {"a": tree["params"]["a"], "b": np.zeros(4, np.int64)}}):
        with pytest.raises(ckpt_lib.CheckpointError, match="corrupt"):
            ckpt_lib.verify_checksum({**saved, **change}, "x")
    data = ckpt_lib.with_checksum({"train_iterator": {"epoch": 1, "position": 8}, "best_rmse": 0.5}, json_item=True)
    assert ckpt_lib.verify_checksum(data, "x", json_item=True)["best_rmse"] == 0.5
    with pytest.raises(ckpt_lib.CheckpointError, match="data item"):
        ckpt_lib.verify_checksum({**data, "best_rmse": 0.25}, "x", json_item=True)
    assert ckpt_lib.verify_checksum(tree, "x") == tree          # saved before checksums: unchecked


def test_closed_event_loop_reports_are_dropped(capsys):
    """The unraisable 'Event loop is closed' reports tensorstore leaves after a failed read are dropped;
    every other unraisable report still reaches the previous hook."""
    import sys
    import types

    seen = []
    hook = ckpt_reports._closed_loop_filter(seen.append)
    hook(types.SimpleNamespace(exc_value=RuntimeError("Event loop is closed")))
    other = types.SimpleNamespace(exc_value=RuntimeError("something else"))
    hook(other)
    assert seen == [other]
    ckpt_reports._quiet_failed_reads()
    ckpt_reports._quiet_failed_reads()
    assert sys.unraisablehook.prjax_closed_loop_filter


@pytest.mark.slow(reason="trains a second network")
def test_refuses_incompatible_model(base_run, monkeypatch):
    workdir, _, _ = base_run
    monkeypatch.setattr(train_setup, "build_task", lambda *a, **k: pytest.fail("compiled before the check"))
    with pytest.raises(ckpt_lib.IncompatibleCheckpointError, match="model.num_planes"):
        train_lib.train_and_evaluate(small_config(**{"model.num_planes": 16}), str(workdir))


@pytest.mark.slow(reason="trains to a NaN")
def test_nan_guard_stops_and_keeps_last_good_checkpoint(base_run, tmp_path, monkeypatch):
    """An inf in the 3rd batch's RGB makes the loss NaN at step 3: the run stops naming the
    step, and the checkpoint of step 2 stays the latest (the bad state is never saved)."""
    from prjax.data import pipeline

    cfg = small_config(checkpoint_every_steps=2, max_steps=6)
    ref_iter = pipeline.BatchIterator(pipeline.make_dataset(cfg.data, "train", cfg.seed), cfg.batch_size,
                                      seed=cfg.seed, shuffle=True, drop_last=True)
    bad = {int(i) for i in ref_iter.epoch_indices(0)[8:12]}    # the samples of step 3
    real_make = pipeline.make_dataset

    class Poisoned:
        def __init__(self, ds):
            self.ds = ds

        def __len__(self):
            return len(self.ds)

        def get(self, index, epoch=0):
            s = self.ds.get(index, epoch)
            if epoch == 0 and index in bad:
                s = dict(s, rgb=np.full_like(s["rgb"], np.inf))
            return s

    def make(data_config, split, seed):
        ds = real_make(data_config, split, seed)
        return Poisoned(ds) if split == "train" else ds

    monkeypatch.setattr(pipeline, "make_dataset", make)
    workdir = tmp_path / "run"
    with pytest.raises(train_lib.NonFiniteLossError, match=r"at step 3 .*last good checkpoint is step 2"):
        train_lib.train_and_evaluate(cfg, str(workdir))
    assert ckpt_lib.finished_steps(workdir / "checkpoints") == [2]
    assert max(losses_by_step(workdir)) == 2


# ------------------------------------------------------------------------- schedule
def test_schedule_matches_paper():
    """lr 1e-3, x0.2 every 5 epochs, 20 epochs: 1e-3, 2e-4, 4e-5, 8e-6 (boundaries by hand)."""
    c = load_config_file("nyu")
    spe = 1500                                   # ~48K NYU frames / batch 32
    sched = train_lib.make_schedule(c.optim, spe, c.num_epochs)
    expected = {0: 1e-3, 5 * spe - 1: 1e-3, 5 * spe: 2e-4, 7 * spe: 2e-4, 10 * spe - 1: 2e-4,
                10 * spe: 4e-5, 15 * spe - 1: 4e-5, 15 * spe: 8e-6, 20 * spe - 1: 8e-6}
    for step, lr in expected.items():
        assert float(sched(step)) == pytest.approx(lr, rel=1e-6), step


def test_optimizer_is_torch_adam_with_l2():
    """weight decay is added to the gradient before Adam (torch.optim.Adam), not decoupled."""
    import jax.numpy as jnp

    c = base_config()
    c.optim.weight_decay = 0.1                   # large, to be visible
    sched = train_lib.make_schedule(c.optim, 10, 20)
    tx = train_lib.make_optimizer(c.optim, sched)
    p = jnp.array([1.0, -2.0])
    opt = tx.init(p)
    lr, b1, b2, eps, wd = 1e-3, 0.9, 0.999, 1e-8, 0.1
    m = v = np.zeros(2)
    pn = np.array([1.0, -2.0])
    for t in range(1, 4):
        g = np.array([0.5, 0.25]) * t
        upd, opt = tx.update(jnp.asarray(g), opt, p)
        p = p + upd
        gg = g + wd * pn
        m = b1 * m + (1 - b1) * gg
        v = b2 * v + (1 - b2) * gg ** 2
        pn = pn - lr * (m / (1 - b1 ** t)) / (np.sqrt(v / (1 - b2 ** t)) + eps)
    np.testing.assert_allclose(np.asarray(p), pn, rtol=1e-6)


# ---------------------------------------------------------------------- validation
def test_validate_config_accepts_shipped_configs(tmp_path):
    for name in ("synthetic_tiny", "synthetic", "synthetic_outdoor", "pretrain_indoor"):
        validate_config(load_config_file(name))
    c = load_config_file("finetune_hololens")
    c.data.path = str(tmp_path)
    validate_config(c)
    for name in ("nyu", "kitti"):
        c = load_config_file(name)
        c.data.path = str(tmp_path)
        validate_config(c)


@pytest.mark.parametrize("field,value,match", [
    ("model.plane_setup", "XX", "unknown plane setup"),
    ("model.name", "unet", "unknown model"),
    ("model.num_planes", 1, "num_planes"),
    ("model.max_depth", 0.05, "min_depth < max_depth"),
    ("data.dataset", "imagenet", "unknown dataset"),
    ("parallel", "dp", "parallel"),
    ("batch_size", 0, "batch_size"),
    ("optim.lr", -1.0, "optim.lr"),
    ("data.eval_pattern", "spiral", "data.eval_pattern"),
    ("data.depth_scale", 0.0, "data.depth_scale"),
    ("model.prior_fill", "linear", "needs model.prior='pyramid'"),
    ("model.inference_max_side", 256, "an inference-time setting"),
])
def test_validate_config_errors(field, value, match):
    c = small_config(**{field: value})
    with pytest.raises(ValueError, match=match):
        validate_config(c)


def test_validate_config_batch_split_and_paths(tmp_path):
    c = small_config(batch_size=3)
    with pytest.raises(ValueError, match="cannot be split evenly over 2 device"):
        validate_config(c, num_devices=2)
    validate_config(small_config(batch_size=4), num_devices=2)
    c = load_config_file("nyu")                       # no data.path
    with pytest.raises(ValueError, match="data.path is empty"):
        validate_config(c)
    c.data.path = str(tmp_path / "missing")
    with pytest.raises(ValueError, match="no such directory"):
        validate_config(c)


def test_unknown_config_field_is_an_error(tmp_path):
    """An unknown field is one line naming the closest valid fields; no work directory is created."""
    c = small_config()
    with pytest.raises(AttributeError):
        c.optim.learning_rate = 1.0              # locked ConfigDict
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--config.optim.learning_rate=1",
                        "--workdir", str(tmp_path / "w")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "optim.learning_rate" in r.stderr and "did you mean" in r.stderr and "optim.lr" in r.stderr
    assert not (tmp_path / "w").exists()
    with pytest.raises(train_lib.ConfigError, match=r"did you mean model\.num_planes"):
        apply_overrides(base_config(), ["model.num_plane=4"])


def test_batch_larger_than_the_data_leaves_no_work_directory(tmp_path):
    with pytest.raises(train_lib.DataError, match="no batch of 64"):
        train_lib.train_and_evaluate(small_config(batch_size=64), str(tmp_path / "w"))
    assert not (tmp_path / "w").exists()


@pytest.mark.slow(reason="compiles the step at a second batch size")
def test_resume_refuses_a_new_batch_size_and_records_other_changes(base_run, tmp_path, monkeypatch):
    workdir = tmp_path / "run"
    train_lib.train_and_evaluate(small_config(max_steps=4), str(workdir))
    real_build = train_setup.build_task
    monkeypatch.setattr(train_setup, "build_task", lambda *a, **k: pytest.fail("compiled before the check"))
    with pytest.raises(ckpt_lib.IncompatibleCheckpointError, match=r"batch_size 4 -> 8"):
        train_lib.train_and_evaluate(small_config(max_steps=8, batch_size=8), str(workdir))
    assert json.loads((workdir / "config.json").read_text())["batch_size"] == 4    # untouched
    monkeypatch.setattr(train_setup, "build_task", real_build)
    s = train_lib.train_and_evaluate(small_config(max_steps=6), str(workdir))
    assert s["resumed_from"] == 4 and s["step"] == 6
    records = train_lib.read_jsonl(workdir / ckpt_lib.CONFIG_CHANGES_FILE)
    assert records == [{"step": 4, "changes": {"max_steps": [4, 6]}}]


def test_corrupt_config_json_is_named(tmp_path):
    (tmp_path / "checkpoints" / "4" / "state").mkdir(parents=True)
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ckpt_lib.CheckpointError, match=r"config\.json"):
        ckpt_lib.check_resume_compatible(tmp_path, small_config())


def test_config_error_is_reported_before_compiling(tmp_path, monkeypatch):
    monkeypatch.setattr(train_setup, "build_task", lambda *a, **k: pytest.fail("compiled"))
    with pytest.raises(ValueError, match="plane setup"):
        train_lib.train_and_evaluate(small_config(**{"model.plane_setup": "ZZ"}), str(tmp_path / "w"))
    assert not (tmp_path / "w" / "checkpoints").exists()


# ------------------------------------------------------------------- data parallel
TWO_DEVICE_SCRIPT = textwrap.dedent(r'''
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import jax, jax.numpy as jnp, numpy as np
    import flax.linen as nn
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    assert jax.device_count() == 2, jax.devices()
    from prjax import train, pr, depth, model as model_lib
    from prjax.data import pipeline
    sys.path.insert(0, sys.argv[2])
    from test_train import small_config

    from small_net import use_small_model
    use_small_model()          # the 2-conv + BatchNorm stand-in with PR-Net's interface
    cfg = small_config(**{"data.height": 32, "data.width": 32})
    ds = pipeline.make_dataset(cfg.data, "train", 0)
    batch = pipeline.stack_samples([ds.get(i) for i in range(4)])
    batch = {k: batch[k] for k in ("rgb", "sparse", "gt")}

    # 1-device reference: the plain jit'd step on the whole batch
    cfg.parallel = "sharding"
    ref_task = train.Task(cfg, 8)
    state0 = ref_task.init_state(jax.random.PRNGKey(0))
    dev0 = jax.devices()[0]
    one = jax.jit(lambda s, b: train.train_step(s, b, model_config=cfg.model, loss_config=cfg.loss,
                                               schedule=ref_task.schedule))
    put = lambda t: jax.device_put(t, dev0)
    ref_state, ref_m = one(put(state0), put(batch))
    ref = jax.device_get(ref_state)

    def close(a, b, name, tol=2e-5):
        for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=tol, atol=tol,
                                       err_msg=name + jax.tree_util.keystr(path))

    # sharding: batch split over a 2-device mesh, global BatchNorm statistics -> equal to 1 device
    sh = train.Task(cfg, 8)
    s_state, s_m = sh.p_train_step(sh.place_state(state0), sh.place_batch(batch))
    s_host = sh.host_state(s_state)
    close(s_host.params, ref.params, "sharding params")
    close(s_host.batch_stats, ref.batch_stats, "sharding batch_stats")
    close(s_host.opt_state, ref.opt_state, "sharding opt_state")
    np.testing.assert_allclose(sh.fetch_metrics(s_m)["loss"], float(ref_m["loss"]), rtol=1e-5)
    assert int(s_host.step) == 1

    # pmap: per-device BatchNorm -> equals averaging the per-half gradients and BN statistics
    cfg.parallel = "pmap"
    pm = train.Task(cfg, 8)
    p_state, p_m = pm.p_train_step(pm.place_state(state0), pm.place_batch(batch))
    p_host = pm.host_state(p_state)
    lg = jax.jit(lambda s, b: train.loss_and_grads(s, b, model_config=cfg.model, loss_config=cfg.loss))
    halves = [lg(put(state0), put({k: v[i * 2:(i + 1) * 2] for k, v in batch.items()})) for i in range(2)]
    mean = lambda *xs: jax.tree.map(lambda *a: sum(a) / len(a), *xs)
    grads = mean(halves[0][3], halves[1][3])
    bstats = mean(halves[0][2], halves[1][2])
    emu = jax.device_get(put(state0).apply_gradients(grads=grads, batch_stats=bstats))
    close(p_host.params, emu.params, "pmap params")
    close(p_host.batch_stats, emu.batch_stats, "pmap batch_stats")
    close(p_host.opt_state, emu.opt_state, "pmap opt_state")
    np.testing.assert_allclose(pm.fetch_metrics(p_m)["loss"], float((halves[0][0] + halves[1][0]) / 2), rtol=1e-5)
    # ... and is *not* the global-batch step: per-device BN statistics give other gradients
    mu = lambda st: np.concatenate([np.ravel(x) for x in jax.tree.leaves(st.opt_state[1].mu)])
    rel = np.max(np.abs(mu(p_host) - mu(ref))) / np.max(np.abs(mu(ref)))
    print("pmap vs global-batch relative gradient difference", rel)
    assert rel > 1e-3, rel
    # replicas stay identical
    for x in jax.tree.leaves(p_state.params):
        np.testing.assert_array_equal(np.asarray(x[0]), np.asarray(x[1]))
    # a second step does not retrace either mode
    n = dict(train.TRACE_COUNTS)
    pm.p_train_step(p_state, pm.place_batch(batch))
    sh.p_train_step(s_state, sh.place_batch(batch))
    assert dict(train.TRACE_COUNTS) == n, (n, train.TRACE_COUNTS)
    print("TWO-DEVICE OK")
''')


@pytest.mark.slow(reason="compiles the step for two devices in a subprocess (about a minute)")
def test_two_devices_match_one_device(tmp_path):
    script = tmp_path / "two_devices.py"
    script.write_text(TWO_DEVICE_SCRIPT)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    cache = os.environ.get("PRJAX_JAX_CACHE", str(REPO / ".jax_cache"))
    r = subprocess.run([sys.executable, str(script), cache, str(REPO / "tests")], env=env,
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0 and "TWO-DEVICE OK" in r.stdout, (r.stdout[-3000:] + r.stderr[-5000:])


@pytest.mark.slow(reason="trains with a transfer guard")
def test_metrics_stay_on_the_device_between_log_steps(base_run, tmp_path, monkeypatch):
    """With log_every_steps=8 the loop fetches metrics from the device once per 8 steps (and before the
    epoch-end checkpoints, which fall on the same steps), not after every step; the logged means equal
    the per-step values of the reference run. The plots are drawn once, at the final validation."""
    calls = []
    real = train_lib.Task.fetch_many

    def counting(self, metrics_list):
        calls.append(len(metrics_list))
        return real(self, metrics_list)

    monkeypatch.setattr(train_lib.Task, "fetch_many", counting)
    from prjax.train import loop  # noqa: PLC0415 -- where Run looks up make_plots
    plotted = []
    monkeypatch.setattr(loop, "make_plots", lambda wd: plotted.append(1) or train_lib.make_plots(wd))
    cfg = small_config(log_every_steps=8, checkpoint_every_steps=0, max_steps=16)
    train_lib.train_and_evaluate(cfg, str(tmp_path / "run"))
    assert sum(calls) == 16 and len(calls) <= 16 // 8 + 1, calls
    # one validation (the last step): its plots are the run's final ones, not drawn again at the end
    assert len(plotted) == 1 and (tmp_path / "run" / "plots" / "val.png").is_file()
    logged = train_lib.read_jsonl(tmp_path / "run" / "train.jsonl")
    assert [r["step"] for r in logged] == [8, 16]
    ref = losses_by_step(base_run[0])
    for r in logged:
        assert r["loss"] == pytest.approx(np.mean([ref[s] for s in range(r["step"] - 7, r["step"] + 1)]), rel=1e-4)
    assert ckpt_lib.finished_steps(tmp_path / "run" / "checkpoints") == [8, 16]   # checkpoint_every_steps=0: epoch ends


@pytest.mark.slow(reason="trains 12 steps")
def test_checkpoints_every_n_steps_and_the_last_not_every_epoch_end(tmp_path):
    """checkpoint_every_steps=5 with epochs of 8 steps: steps 5, 10 and the last (12), not the epoch end 8 (an
    epoch of a few frames is a few steps long: the 21-frame fine-tune saved its 176 MB state every 2 steps)."""
    cfg = small_config(checkpoint_every_steps=5, keep_checkpoints=10, max_steps=12, eval_every_epochs=100)
    train_lib.train_and_evaluate(cfg, str(tmp_path / "run"))
    assert ckpt_lib.finished_steps(tmp_path / "run" / "checkpoints") == [5, 10, 12]


# ---------------------------------------------------------------------- fine-tuning (config.init_from)
def _params(path, which="best"):
    return jax.tree.leaves(ckpt_lib.load_checkpoint(path, which=which).variables["params"])


@pytest.mark.slow(reason="trains two runs")
def test_init_from_starts_from_the_checkpoint_with_a_fresh_optimiser(base_run, tmp_path, capsys):
    """Two steps from base_run's best checkpoint (the same compiled step): every parameter moves by at most
    a few Adam steps of lr from the source, the step count and the schedule start at 0."""
    base, _, _ = base_run
    wd = tmp_path / "ft"
    summary = train_lib.train_and_evaluate(small_config(init_from=str(base), max_steps=2), str(wd))
    assert f"initialised from {base}/best/" in capsys.readouterr().out
    assert summary["step"] == 2 and summary["train_traces"] == 0          # base_run's compiled step
    src, got = _params(base), _params(wd, "latest")
    lr = small_config().optim.lr
    deltas = [float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(src, got)]
    assert max(deltas) <= 3 * lr and max(deltas) > 0, max(deltas)        # 2 Adam steps of lr 1e-3 at most
    train = train_lib.read_jsonl(wd / "train.jsonl")
    assert [r["step"] for r in train] == [1, 2] and train[0]["lr"] == pytest.approx(lr)   # a fresh schedule
    assert json.loads((wd / "config.json").read_text())["init_from"] == str(base)


def test_init_from_refuses_another_network(tiny_workdir, monkeypatch, tmp_path):
    base = tiny_workdir
    monkeypatch.setattr(train_setup, "build_task", lambda *a, **k: pytest.fail("compiled before the check"))
    with pytest.raises(ckpt_lib.ConfigError, match=r"init_from=.*model\.num_planes is 8 there and 16 here"):
        train_lib.train_and_evaluate(small_config(init_from=str(base), **{"model.num_planes": 16}), str(tmp_path))
    with pytest.raises(ckpt_lib.CheckpointError, match="checkpoint not found"):
        train_lib.train_and_evaluate(small_config(init_from=str(tmp_path / "nope")), str(tmp_path / "w"))


HOLD_LOCK = """
import sys, time
sys.path.insert(0, sys.argv[2])
from prjax.checkpoint import WorkdirLock
WorkdirLock(sys.argv[1]).acquire()
print("locked", flush=True)
time.sleep(120)
"""


def test_a_second_training_in_one_work_directory_is_refused(tmp_path, capsys):
    """Issue 22, item 1: a training is refused while another one holds the work directory, with one line
    naming that process, and touches none of its files; once the holder is killed (-9, its lock file
    left behind) the next run takes the directory."""
    from conftest import call_main
    from prjax.errors import WorkdirBusyError
    from prjax.tools import train as train_cli

    wd = tmp_path / "run"
    wd.mkdir()
    (wd / "train.jsonl").write_text('{"step": 1, "loss": 1.0}\n')
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(wd), str(REPO)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(WorkdirBusyError, match=f"in use by another training \\(pid {holder.pid} on "):
            train_lib.train_and_evaluate(small_config(max_steps=2), str(wd))
        code, _, err = call_main(train_cli.main, ["--workdir", wd, "--config.data.height=32",
                                                  "--config.data.width=48", "--config.progress_bar=False"], capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and f"pid {holder.pid}" in lines[0], err
        assert lines[0].startswith(f"error: the work directory {wd} is in use by another training"), err
        assert (wd / "train.jsonl").read_text() == '{"step": 1, "loss": 1.0}\n'
        assert not (wd / "checkpoints").exists() and not (wd / "config.json").exists()
    finally:
        holder.kill()
        holder.wait(timeout=30)
    assert (wd / "train.lock").is_file()                    # left behind by the dead process
    lock = ckpt_lib.WorkdirLock(wd).acquire()               # ... and it does not block
    assert json.loads((wd / "train.lock").read_text())["pid"] == os.getpid()
    with pytest.raises(WorkdirBusyError, match=f"pid {os.getpid()}"):
        ckpt_lib.WorkdirLock(wd).acquire()                  # another open file description conflicts
    lock.release()
    assert (wd / "train.lock").read_text() == ""
    ckpt_lib.WorkdirLock(wd).acquire().release()


@pytest.fixture()
def small_disk(tmp_path):
    """A 2 MB tmpfs (needs root with CAP_SYS_ADMIN; skipped otherwise), unmounted afterwards."""
    d = tmp_path / "disk"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs to fill up ({r.stderr.strip() or r.returncode}): needs root")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_disk_full_during_a_save_is_one_line_with_the_os_error_and_the_lost_steps(small_disk, capfd):
    """Issue 22, item 8: a disk that fills up during a save gives one error naming the OS error in full and
    only the steps that were really lost, and none of tensorstore's 'Event loop is closed' reports."""
    small = {"step": np.asarray(2), "params": {"w": np.ones((64, 64), np.float32)}}
    big = {"step": np.asarray(4),                               # 4 MB of noise (no compression) > the disk
           "params": {"w": np.random.default_rng(0).random((1024, 1024), np.float32)}}
    c = ckpt_lib.Checkpoints(small_disk, keep=3)
    try:
        c.save(2, small, {"train_iterator": {"epoch": 0, "position": 2}})
        c.wait()
        c.save(4, big, {"train_iterator": {"epoch": 0, "position": 4}})
        with pytest.raises(ckpt_lib.CheckpointSaveError) as info:
            c.wait()
    finally:
        c.close(quiet=True)
    msg = str(info.value)
    assert "\n" not in msg and "No space left on device" in msg, msg
    assert "(step(s) 4)" in msg and "last good checkpoint is step 2" in msg, msg
    import gc
    gc.collect()
    err = capfd.readouterr().err
    assert "Event loop is closed" not in err and "Traceback" not in err, err[-3000:]
    assert ckpt_lib.finished_steps(small_disk / "checkpoints") == [2]


def test_save_errors_are_not_cut_and_name_only_unfinished_steps(tmp_path):
    long = "Failed writing: " + "/x" * 300 + ": Failed to write 10817536 bytes to file 12: No space left on device"
    assert ckpt_reports._cause(ValueError(long)).endswith("No space left on device")      # was cut at 400 characters
    c = ckpt_lib.Checkpoints(tmp_path, keep=3)
    try:
        c.save(2, {"step": np.asarray(2), "params": {"w": np.ones(3, np.float32)}}, {"p": 2})
        c.wait()
        c._pending = [("checkpoints", 2), ("checkpoints", 4), ("best", 2)]
        assert c._unfinished() == [2, 4]                # 2 is saved in checkpoints/, not in best/
        c._pending = [("checkpoints", 2), ("checkpoints", 4)]
        err = c._error(OSError(28, "No space left on device"), f"save a checkpoint (step(s) {c._unfinished()})")
        assert "[4]" in str(err) and "last good checkpoint is step 2" in str(err)
    finally:
        c._pending = []
        c.close()


def test_resuming_with_a_changed_init_from_says_it_is_ignored(tiny_workdir, tmp_path, capsys):
    """Issue 30: init_from only starts a run; a resume with a new one says in one line that it is ignored."""
    import shutil

    from conftest import tiny_config

    wd = tmp_path / "run"
    shutil.copytree(tiny_workdir, wd, ignore=shutil.ignore_patterns("train.lock"))
    cfg = tiny_config()
    cfg.init_from = str(tiny_workdir)
    summary = train_lib.train_and_evaluate(cfg, str(wd))
    assert summary["resumed_from"] == 2
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if "is ignored" in ln]
    assert lines == [f"note: init_from={str(tiny_workdir)!r} is ignored: this run resumes from its own checkpoint 2 "
                     "(init_from only starts a new run; it was ''); use a new --workdir to start from it"], out


class _TinyNet:
    """What make_init needs of a network: ``init(rngs, rgb, sparse, planes, train=)``; one random layer."""

    def init(self, rngs, rgb, sparse, planes, train):
        import flax.linen as nn
        return nn.Dense(3).init(rngs, rgb.reshape(rgb.shape[0], -1))


def test_make_init_compiles_with_its_options_and_falls_back_without_them(monkeypatch):
    """The init function is compiled at XLA's lowest back-end optimisation level (it runs once) with the values
    of a plain jit; a backend that refuses the option gets its default compilation, with the same values."""
    from prjax.train import steps

    c = small_config()
    key = jax.random.PRNGKey(3)
    ref = jax.jit(lambda k: _TinyNet().init({"params": k}, jax.numpy.zeros((1, 4, 6, 3)), None, None, False))(key)
    seen = []
    real_compile = jax.stages.Lowered.compile

    def compile_(self, compiler_options=None):
        seen.append(compiler_options)
        if compiler_options is not None and refuse:
            raise RuntimeError("INVALID_ARGUMENT: unknown option")
        return real_compile(self, compiler_options=compiler_options)

    monkeypatch.setattr(jax.stages.Lowered, "compile", compile_)
    for refuse in (False, True):
        seen.clear()
        got = steps.make_init(c, _TinyNet(), (4, 6))(key)
        assert seen == ([steps.INIT_COMPILER_OPTIONS] if not refuse else [steps.INIT_COMPILER_OPTIONS, None])
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------- the moving average of the parameters (optim.ema_decay)
def _state_of(workdir, step):
    return ckpt_inference._restore_state(pathlib.Path(workdir) / "checkpoints" / str(step))


@pytest.mark.slow(reason="compiles the train step with a moving average and trains two runs")
def test_ema_moves_by_its_decay_every_step_resumes_and_is_what_loads(tiny_workdir, tmp_path, capsys):
    """From tiny_workdir (init_from: the average starts at its variables p0), one step gives live p1 and
    ema = d p0 + (1 - d) p1; a resumed second step gives ema = d ema1 + (1 - d) p2 (the average was restored,
    not restarted); load_checkpoint returns the average, not the live variables; best/ holds it too."""
    d = 0.75
    wd = tmp_path / "ema"
    cfg = small_config(**{"init_from": str(tiny_workdir), "max_steps": 1, "optim.ema_decay": d,
                          "checkpoint_every_steps": 1, "eval_every_epochs": 1})
    train_lib.train_and_evaluate(cfg, str(wd))
    assert "moving average of the weights (optim.ema_decay=0.75)" in capsys.readouterr().out
    p0 = ckpt_lib.load_checkpoint(tiny_workdir).variables         # what init_from loads: its best
    s1 = _state_of(wd, 1)
    cfg.max_steps = 2
    assert train_lib.train_and_evaluate(cfg, str(wd))["resumed_from"] == 1
    s2 = _state_of(wd, 2)
    for part in ("params", "batch_stats"):
        want1 = jax.tree.map(lambda a, b: d * np.asarray(a) + (1 - d) * b, p0[part], s1[part])
        want2 = jax.tree.map(lambda a, b: d * a + (1 - d) * b, s1["ema"][part], s2[part])
        for want, got in ((want1, s1["ema"][part]), (want2, s2["ema"][part])):
            np.testing.assert_allclose(np.concatenate([np.ravel(x) for x in jax.tree.leaves(got)]),
                                       np.concatenate([np.ravel(x) for x in jax.tree.leaves(want)]),
                                       rtol=1e-5, atol=1e-7)
    assert not np.allclose(jax.tree.leaves(s2["ema"]["params"])[0], jax.tree.leaves(s2["params"])[0])
    for which in ("latest", "best"):     # best/: a copy of one step's state; its average loads, not its live variables
        loaded = ckpt_lib.load_checkpoint(wd, which=which)
        saved = ckpt_inference._restore_state(loaded.path)
        for a, b in zip(jax.tree.leaves(loaded.variables["params"]), jax.tree.leaves(saved["ema"]["params"])):
            np.testing.assert_array_equal(np.asarray(a), b)


def test_resume_refuses_switching_the_moving_average_and_an_older_run_resumes(tmp_path):
    """optim.ema_decay 0 <-> > 0 changes what a checkpoint holds: a resume refuses it in one line, before any
    checkpoint is read (so none is mistaken for a corrupt one); a new decay > 0 is a recorded change, and the
    config.json of a run from before the field existed is no change at all."""
    base = small_config(**{"optim.ema_decay": 0.9})
    ckpt_lib.save_config(tmp_path, base)
    with pytest.raises(ckpt_lib.IncompatibleCheckpointError,
                       match=r"optim\.ema_decay 0\.9 -> 0\.0: its checkpoints hold"):
        ckpt_lib.check_resume_compatible(tmp_path, small_config())
    assert ckpt_lib.check_resume_compatible(tmp_path, small_config(**{"optim.ema_decay": 0.99})) == {
        "optim.ema_decay": (0.9, 0.99)}
    old = json.loads((tmp_path / ckpt_lib.CONFIG_FILE).read_text())
    del old["optim"]["ema_decay"]
    (tmp_path / ckpt_lib.CONFIG_FILE).write_text(json.dumps(old))
    assert ckpt_lib.check_resume_compatible(tmp_path, small_config()) == {}
    with pytest.raises(ckpt_lib.IncompatibleCheckpointError, match=r"0\.0 -> 0\.5: its checkpoints do not hold"):
        ckpt_lib.check_resume_compatible(tmp_path, small_config(**{"optim.ema_decay": 0.5}))
