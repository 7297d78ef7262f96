"""How a training run starts (:class:`RunSetup`, the first half of :class:`prjax.train.loop.Run`): the data
and its iterators, the work directory and its lock, the checkpoints, the compiled task, and the state,
restored from the latest checkpoint, initialised from ``config.init_from`` or from scratch."""
from __future__ import annotations

import math
import sys

import jax
import numpy as np
from flax import serialization

from prjax import checkpoint as ckpt_lib
from prjax import readout
from prjax.config import run_config
from prjax.data import pipeline
from prjax.errors import DataError, OutputError
from prjax.train.logs import JsonlWriter, fmt_percent
from prjax.train.steps import TRACE_COUNTS
from prjax.train.task import build_task

__all__ = ["RunSetup"]


def _make_data(config, shard_index: int, shard_count: int):
    """Datasets, the (infinite, resumable) training iterator and a factory of one-pass val iterators."""
    local_batch = config.batch_size // shard_count
    train_ds = pipeline.make_dataset(config.data, "train", config.seed)
    val_ds = pipeline.validation_split(config.data, config.seed)   # scans alone: --holdout's points
    # the host's linear prior, as at inference, from the input points (after any hold-out: wrapped outside it)
    inputs = readout.host_inputs(config.model)
    if "prior" in inputs:
        flat = config.loss.get("flat_spread", 0.0)      # the training loss's pull to the prior (not validation's)
        spread = "spread" in inputs                     # the gate's input (model.gate_spread)
        train_ds, val_ds = pipeline.LinearPrior(train_ds, flat, spread), pipeline.LinearPrior(val_ds, spread=spread)
    common = dict(prefetch=config.data.prefetch, num_workers=config.data.num_workers,
                  shard_index=shard_index, shard_count=shard_count)
    train_iter = pipeline.BatchIterator(train_ds, local_batch, seed=config.seed, shuffle=True,
                                        drop_last=True, **common)

    def val_iter():
        return pipeline.BatchIterator(val_ds, _val_rows(config, local_batch), seed=config.seed, shuffle=False,
                                      drop_last=False, num_epochs=1, **common)
    return train_ds, val_ds, train_iter, val_iter, local_batch


def _val_rows(config, local_batch: int) -> int:
    """Validation frames per compiled call on this process: whole frames (``data.val_whole_frames``) one per
    local device, to bound memory; otherwise the training batch."""
    return jax.local_device_count() if config.data.get("val_whole_frames", False) else local_batch


class RunSetup:
    """One training run up to its first step: :meth:`restore_or_init` in named steps (see the module
    docstring); the loop is :class:`prjax.train.loop.Run`."""

    def __init__(self, config, workdir, t_start: float):
        self.config, self.workdir, self.t_start = config, workdir, t_start
        self.proc, self.nproc = jax.process_index(), jax.process_count()
        self.primary = self.proc == 0
        self.ckpts = self.train_iter = self.pbar = self.lock = None

    def say(self, *a) -> None:
        if self.primary:
            (self.pbar.write if self.pbar else print)(" ".join(map(str, a)))
            sys.stdout.flush()

    def restore_or_init(self) -> None:
        train_ds, val_ds, self.train_iter, self.make_val_iter, self.local_batch = _make_data(
            self.config, self.proc, self.nproc)      # bad data fails here, before orbax starts any thread
        changes = self._open_workdir()
        resuming = changes is not None
        shared = pipeline.shared_frames(val_ds, train_ds)
        if shared:
            self.say(f"note: {shared} of the {len(val_ds)} validation frames are training frames too (data.train_frames "
                     "/ data.val_frames); name a split to validate on frames the network does not train on")
        self._count_steps(train_ds, val_ds)
        init_vars = None
        if self.config.init_from and not resuming:      # checked before anything compiles
            init_vars = self.load_init_from()
        self.task = build_task(self.config, self.steps_per_epoch)
        self.traces_before = TRACE_COUNTS["train_step"]
        host_state = self._initial_state(resuming, changes or {}, init_vars)
        self._open_logs()
        self.state = self.task.place_state(host_state)
        self.step = self.start_step
        self.main_variant = "pr" if self.config.model.name == "prnet" else "regression"
        self.last_train, self.last_val, self.val_variants = {}, {}, {}
        self.compile_seconds = None
        self._announce(host_state, train_ds, val_ds)

    def _open_workdir(self) -> dict | None:
        """Create the work directory, take its lock, open the checkpoints, check a resume against the run
        there and save config.json -> the config changes of a resume ({} if none), None for a new run."""
        config, workdir = self.config, self.workdir
        try:
            workdir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"cannot create the work directory {workdir}: {e}") from e
        if self.primary:               # one training per work directory (released by close())
            self.lock = ckpt_lib.WorkdirLock(workdir).acquire()
        self.ckpts = ckpt_lib.Checkpoints(workdir, keep=config.keep_checkpoints, primary=self.primary)
        changes = None
        saved, note = run_config(config)      # a run trained at a working size predicts at it (config.json)
        if note:
            self.say(note)
        if self.ckpts.latest_step() is not None:
            diffs = ckpt_lib.check_resume_compatible(workdir, saved)
            changes = {k: v for k, v in diffs.items() if not k.startswith("distributed.")}
            if changes:
                self.say("resuming with config changes: "
                         + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changes.items()))
        if self.primary:
            ckpt_lib.save_config(workdir, saved)
        return changes

    def _count_steps(self, train_ds, val_ds) -> None:
        """Steps per epoch, total steps, validation batches and the validation frame size."""
        config = self.config
        self.val_shape = tuple(np.shape(val_ds.get(0)["rgb"])[:2])   # KITTI validates on taller crops
        self.steps_per_epoch = int(self.train_iter.steps_per_epoch)
        if self.steps_per_epoch < 1:
            raise DataError(f"the training split ({len(train_ds)} samples) is smaller than one batch "
                            f"({config.batch_size}); lower batch_size or raise data.train_size")
        self.total_steps = self.steps_per_epoch * config.num_epochs
        if config.max_steps:
            self.total_steps = min(self.total_steps, config.max_steps)
        # every process runs the same number of eval steps (padding its own shard)
        self.val_rows = _val_rows(config, self.local_batch)
        self.num_val_batches = max(1, math.ceil(math.ceil(len(val_ds) / self.nproc) / self.val_rows))

    def _initial_state(self, resuming: bool, changes: dict, init_vars):
        """The host state to start from: the latest readable checkpoint, else ``config.init_from``'s
        variables, else the fresh initialisation; sets ``start_step``, ``best_rmse``, ``resumed_from``."""
        config, workdir = self.config, self.workdir
        host_state = self.task.init_state(jax.random.PRNGKey(config.seed))
        template = jax.device_get(serialization.to_state_dict(host_state))
        self.start_step, self.best_rmse, self.resumed_from = 0, math.inf, None
        if resuming:
            restored = self.ckpts.restore(template)
            if restored is not None:
                self.start_step, sd, data = restored
                sd.setdefault("ema", {})        # a checkpoint saved before the moving average existed
                host_state = serialization.from_state_dict(host_state, sd)
                self.train_iter.restore(data["train_iterator"])
                self.best_rmse = math.inf if data.get("best_rmse") is None else float(data["best_rmse"])
                self.resumed_from = self.start_step
                self.say(f"resumed from {workdir}/checkpoints/{self.start_step} "
                         f"(epoch {self.start_step // self.steps_per_epoch})")
                if changes and self.primary:
                    ckpt_lib.record_config_changes(workdir, self.start_step, changes)
                if "init_from" in changes:
                    self.say(f"note: init_from={changes['init_from'][1]!r} is ignored: this run resumes from its own "
                             f"checkpoint {self.start_step} (init_from only starts a new run; it was "
                             f"{changes['init_from'][0]!r}); use a new --workdir to start from it")
            else:
                self.say(f"no readable checkpoint in {workdir}/checkpoints; starting from scratch")
        if self.resumed_from is None and config.init_from:
            init_vars = init_vars or self.load_init_from()
            host_state = host_state.replace(
                params=ckpt_lib.merge_variables(host_state.params, init_vars["params"]),
                batch_stats=ckpt_lib.merge_variables(host_state.batch_stats, init_vars.get("batch_stats", {}))
            ).with_ema_start(config.optim.ema_decay)
        self.best_rmse = min(self.best_rmse, self.ckpts.best_rmse())
        return host_state

    def _open_logs(self) -> None:
        """train.jsonl and val.jsonl, without the records written after the step we start from."""
        self.train_log = JsonlWriter(self.workdir / "train.jsonl", self.primary)
        self.val_log = JsonlWriter(self.workdir / "val.jsonl", self.primary)
        self.train_log.truncate_after(self.start_step)
        self.val_log.truncate_after(self.start_step)

    def _announce(self, host_state, train_ds, val_ds) -> None:
        config = self.config
        n_params = sum(int(np.size(x)) for x in jax.tree.leaves(host_state.params))
        m, d = config.model, config.data
        self.say(f"prjax train: {m.name} D={m.num_planes} {m.plane_setup} gf={m.guided_filter} | {d.dataset} "
                 f"{d.height}x{d.width} train={len(train_ds)} val={len(val_ds)}"
                 + (f" (whole {self.val_shape[1]}x{self.val_shape[0]} frames)" if d.get("val_whole_frames") else "")
                 + f" | batch {config.batch_size} on "
                 f"{jax.device_count()} {jax.default_backend()} device(s) ({config.parallel}), {self.nproc} "
                 f"process(es) | {n_params / 1e6:.2f}M params | {self.steps_per_epoch} steps/epoch, "
                 f"{self.total_steps} steps | workdir {self.workdir}")
        if config.optim.ema_decay:
            self.say(f"moving average of the weights (optim.ema_decay={config.optim.ema_decay}): validated, kept in "
                     "best/ and loaded from every checkpoint in place of the live weights")
        held_val = any(isinstance(x, pipeline.Holdout) for x in pipeline.layers(val_ds))
        for field, frames in (("holdout_fraction", "training frame"), ("mix_holdout_fraction", "mixed-in frame")):
            if d.get(field, 0.0):
                self.say(f"learning from scans: a seeded {fmt_percent(d[field])} of the points of every {frames} held out "
                         f"as its target (data.{field})"
                         + ("; validation on held-out points, as --holdout" if held_val else ""))

    def load_init_from(self) -> dict:
        """``config.init_from``: the parameters and BatchNorm statistics of a trained or shipped model to start
        from; the optimiser state, the step and the schedule start fresh (fine-tuning)."""
        variables, ck, added = ckpt_lib.load_init_variables(self.config.init_from, self.config)
        self.say(f"initialised from {ck.path} (step {ck.step}): parameters and BatchNorm statistics; "
                 "fresh optimiser and schedule" + (f"; new parts ({', '.join(added)}) from their initialisation"
                                                   if added else ""))
        return variables
