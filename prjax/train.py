"""Training and validation of PR-Net (flax ``examples/imagenet`` style).

    state = create_train_state(config, rng, model, tx, (H, W))
    state, metrics = train_step(state, batch, ...)     # pure; pmap'd or jit'd once
    per_image     = eval_step(state, batch, ...)
    summary       = train_and_evaluate(config, workdir)

The paper's recipe (sec. 4.1): Adam, lr 1e-3, betas (0.9, 0.999), weight decay
1e-6 *added to the gradient* (PyTorch ``Adam(weight_decay=...)``, not AdamW),
lr x0.2 every 5 epochs, 20 epochs. Planes are computed inside the compiled
step from the batch's sparse depth (``pr.make_planes``), never baked in.

Data parallelism (``config.parallel``):

* ``"pmap"`` (default): the step is ``jax.pmap``'d over the local devices; the
  global batch is split into one slice per device; gradients, the updated
  BatchNorm statistics and the logged metrics are averaged with
  ``lax.pmean``. The model's BatchNorm normalises with *per-device* batch
  statistics (as PyTorch ``DataParallel``/DDP without SyncBN, which the paper's
  4-GPU runs used): the step equals the average of the per-device-slice
  gradients, not the gradient on the whole batch at once.
* ``"sharding"``: the step is ``jax.jit``'d with the batch sharded over a 1-D
  device mesh (``NamedSharding``) and the train state replicated; XLA inserts
  the collectives, BatchNorm statistics are those of the global batch, and the
  step equals the single-device step on the same batch (to float tolerance).

Multi-process (multi-host): ``jax.distributed.initialize`` runs first
(:func:`maybe_initialize_distributed`: config.distributed, the environment, or
JAX's cluster auto-detection). Every process reads its own shard of the data
(``BatchIterator(shard_index=process_index, shard_count=process_count)``:
disjoint, together the whole epoch, a function of the seed only) with
``batch_size / process_count`` rows per step and feeds them to its local
devices; the steps above then average over *all* devices of all processes
(``pmap``'s ``pmean`` spans every process's devices; in ``"sharding"`` mode
the batch is one global array built with
``jax.make_array_from_process_local_data`` and the state is a global
replicated array). All processes call the checkpoint save/restore (orbax
coordinates them: the state is host numpy, identical on every process, and
process 0 writes it); only process 0 writes config.json, the JSONL logs,
plots and pictures. The work directory must be on a filesystem shared by all
processes; resume with the same number of processes.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import json
import logging
import math
import os
import signal
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from flax import jax_utils, serialization
from flax.training import train_state
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from tqdm import tqdm

from prjax import checkpoint as ckpt_lib
from prjax import metrics as metrics_lib
from prjax import model as model_lib
from prjax import pr, viz
from prjax.config import config_to_dict, validate_config
from prjax.data import pipeline
from prjax.errors import ConfigError, DataError, Interrupted, NonFiniteLossError, OutputError, StopSignals
from prjax.paths import absolute

log = logging.getLogger("prjax.train")

AXIS = "batch"                     # pmap axis name / mesh axis name
# The host runs at most this many steps ahead of the device: enough to keep the device busy,
# without holding an unbounded queue of batches (no per-step host sync: metrics stay on the
# device until the next log step).
MAX_STEPS_AHEAD = 2

# How often each step function has been traced (a retrace means a recompile;
# tests assert it stays at one per built task).
TRACE_COUNTS: collections.Counter = collections.Counter()


class TrainState(train_state.TrainState):
    """params, opt_state, step (from flax) + BatchNorm statistics + the run's base PRNG key."""
    batch_stats: Any
    rng: jax.Array


# Environment variables read by :func:`maybe_initialize_distributed` (first found wins).
ENV_COORDINATOR = ("PRJAX_COORDINATOR_ADDRESS", "JAX_COORDINATOR_ADDRESS")
ENV_NUM_PROCESSES = ("PRJAX_NUM_PROCESSES", "JAX_NUM_PROCESSES")
ENV_PROCESS_ID = ("PRJAX_PROCESS_ID", "JAX_PROCESS_ID")
ENV_ENABLE = "PRJAX_DISTRIBUTED"         # "1": join a multi-process run, JAX auto-detects the cluster


def _env(names, default=""):
    for n in names:
        v = os.environ.get(n, "").strip()
        if v:
            return v
    return default


def distributed_arguments(config) -> dict | None:
    """The ``jax.distributed.initialize`` keyword arguments this run asks for, or ``None`` (one process).

    A multi-process run is requested by ``config.distributed.enabled``, by
    ``PRJAX_DISTRIBUTED=1``, or by a coordinator address in the environment
    (``PRJAX_COORDINATOR_ADDRESS`` or JAX's own ``JAX_COORDINATOR_ADDRESS``).
    Each of address, process count and process id comes from the config when
    set (non-empty / > 0 / >= 0), else from ``PRJAX_*`` / ``JAX_*`` variables
    (``*_COORDINATOR_ADDRESS``, ``*_NUM_PROCESSES``, ``*_PROCESS_ID``); what
    is still missing is left to JAX's cluster auto-detection (SLURM, Open MPI,
    Cloud TPU, Kubernetes...), so ``{}`` means "auto-detect everything".
    """
    dcfg = config.distributed
    flag = os.environ.get(ENV_ENABLE, "").strip().lower()
    if flag in ("0", "false", "no", "off") and not dcfg.enabled:
        return None
    if not (dcfg.enabled or flag in ("1", "true", "yes", "on") or _env(ENV_COORDINATOR)):
        return None
    try:
        addr = dcfg.coordinator_address or _env(ENV_COORDINATOR)
        nproc = int(dcfg.num_processes) if dcfg.num_processes > 0 else int(_env(ENV_NUM_PROCESSES, "0"))
        pid = int(dcfg.process_id) if dcfg.process_id >= 0 else int(_env(ENV_PROCESS_ID, "-1"))
    except ValueError as e:
        raise ConfigError(f"bad {'/'.join(ENV_NUM_PROCESSES + ENV_PROCESS_ID)} environment value: {e}") from e
    kwargs = {}
    if addr:
        kwargs["coordinator_address"] = addr
    if nproc > 0:
        kwargs["num_processes"] = nproc
    if pid >= 0:
        kwargs["process_id"] = pid
    if nproc > 0 and pid >= nproc:
        raise ConfigError(f"distributed.process_id={pid} must be < distributed.num_processes={nproc}")
    return kwargs


def maybe_initialize_distributed(config) -> bool:
    """``jax.distributed.initialize`` for multi-process runs; must run before devices are touched.

    Does nothing for a single-process run (see :func:`distributed_arguments`
    for what asks for a multi-process one) or when JAX's distributed runtime
    is already up. Returns whether this process is part of a multi-process run.
    """
    kwargs = distributed_arguments(config)
    if kwargs is None:
        return jax.distributed.is_initialized()
    if jax.distributed.is_initialized():
        return True
    from jax._src import xla_bridge  # noqa: PLC0415

    if xla_bridge.backends_are_initialized():
        raise RuntimeError(
            "a multi-process run was requested, but JAX's devices were already used in this process; "
            "maybe_initialize_distributed() (jax.distributed.initialize) must run before anything touches "
            "a device (jax.devices(), an array, a jit call)")
    log.info("jax.distributed.initialize(%s)", kwargs)
    jax.distributed.initialize(**kwargs)
    return True


# ========================================================================= optimiser
def make_schedule(optim_config, steps_per_epoch: int, num_epochs: int) -> optax.Schedule:
    """lr x decay_factor every ``decay_every_epochs`` epochs (boundaries at multiples of 5 * steps/epoch)."""
    every = int(optim_config.decay_every_epochs) * int(steps_per_epoch)
    boundaries = {k * every: float(optim_config.decay_factor)
                  for k in range(1, max(1, int(num_epochs)) // int(optim_config.decay_every_epochs) + 1)
                  if k * every > 0}
    return optax.piecewise_constant_schedule(float(optim_config.lr), boundaries)


def make_optimizer(optim_config, schedule: optax.Schedule) -> optax.GradientTransformation:
    """PyTorch ``Adam(lr, betas, weight_decay)``: L2 added to the gradient, then Adam, then -lr(step)."""
    return optax.chain(
        optax.add_decayed_weights(float(optim_config.weight_decay)),
        optax.scale_by_adam(b1=float(optim_config.b1), b2=float(optim_config.b2), eps=1e-8),
        optax.scale_by_schedule(lambda count: -schedule(count)),
    )


# ========================================================================= the steps
def create_train_state(config, rng, model, tx, image_size) -> TrainState:
    """Initialise params and BatchNorm statistics on a dummy batch of ``image_size`` (H, W)."""
    h, w = image_size
    rgb = jnp.zeros((1, h, w, 3), jnp.float32)
    sparse = jnp.zeros((1, h, w, 1), jnp.float32)
    init_rng, state_rng = jax.random.split(rng)

    @jax.jit
    def init(key):
        planes = model_lib.planes_for(sparse, config.model)
        return model.init({"params": key}, rgb, sparse, planes, train=False)

    variables = init(init_rng)
    return TrainState.create(apply_fn=model.apply, params=variables["params"], tx=tx,
                             batch_stats=variables.get("batch_stats", {}), rng=state_rng)


class _Applied:
    """``model_lib.forward`` needs a module with ``apply``; the train state carries only its apply_fn."""

    def __init__(self, apply_fn):
        self.apply = apply_fn


def loss_and_grads(state: TrainState, batch, *, model_config, loss_config):
    """Loss, its terms, the updated BatchNorm statistics and d loss / d params on ``batch`` (train mode)."""
    def loss_fn(params):
        outputs, new_vars = model_lib.forward(
            _Applied(state.apply_fn), model_config, {"params": params, "batch_stats": state.batch_stats},
            batch["rgb"], batch["sparse"], train=True, mutable=["batch_stats"], prior_dense=batch.get("prior"))
        loss, terms = model_lib.compute_loss(outputs, batch["gt"], outputs.get("planes"), loss_config, model_config)
        return loss, (terms, new_vars.get("batch_stats", {}))

    (loss, (terms, batch_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    return loss, terms, batch_stats, grads


def train_step(state: TrainState, batch, *, model_config, loss_config, schedule,
               axis_name: str | None = None):
    """One optimiser step on ``batch`` -> (new state, metrics dict of scalars).

    ``axis_name`` set (pmap): gradients, BatchNorm statistics and metrics are
    averaged over that device axis. The metrics hold every loss term, the
    learning rate used for this update and the gradient's global norm.
    """
    TRACE_COUNTS["train_step"] += 1
    loss, terms, batch_stats, grads = loss_and_grads(state, batch, model_config=model_config,
                                                     loss_config=loss_config)
    if axis_name is not None:
        grads = jax.lax.pmean(grads, axis_name)
        batch_stats = jax.lax.pmean(batch_stats, axis_name)
    metrics = {k: jnp.asarray(v, jnp.float32) for k, v in terms.items()}
    metrics["lr"] = jnp.asarray(schedule(state.step), jnp.float32)
    metrics["grad_norm"] = optax.tree.norm(grads)
    if axis_name is not None:
        metrics = jax.lax.pmean(metrics, axis_name)
    new_state = state.apply_gradients(grads=grads, batch_stats=batch_stats)
    return new_state, metrics


VARIANTS_PR = ("pr", "plane_expectation", "argmax_decode", "mean_sparse")
VARIANTS_REGRESSION = ("regression", "mean_sparse")


def eval_step(state: TrainState, batch, *, model_config, max_depth=None):
    """Eval-mode forward pass -> (per-image metrics per variant, predicted depth).

    Variants: ``pr`` the network's depth (eq. 6), ``plane_expectation`` the
    probability-weighted plane depth without the residual, ``argmax_decode``
    the hard eq.-1 decode of (argmax plane, residual), ``mean_sparse`` the
    reference of predicting each image's mean sparse depth everywhere, and with a batch ``prior``
    (``model.prior_fill="linear"``) ``linear_prior``, the linear interpolation the network is fed. The
    regression baseline reports ``regression`` and ``mean_sparse``.
    """
    TRACE_COUNTS["eval_step"] += 1
    outputs = model_lib.forward(_Applied(state.apply_fn), model_config,
                                {"params": state.params, "batch_stats": state.batch_stats},
                                batch["rgb"], batch["sparse"], prior_dense=batch.get("prior"))
    gt, sparse = batch["gt"], batch["sparse"]
    depth = outputs["depth"].astype(jnp.float32)
    preds = {}
    if model_config.name == "prnet":
        planes = outputs["planes"]
        preds["pr"] = depth
        preds["plane_expectation"] = jnp.sum(
            outputs["probabilities"] * planes[:, None, None, :], axis=-1, keepdims=True)
        preds["argmax_decode"] = pr.decode(outputs["plane_index"], outputs["residual"], planes)
    else:
        preds["regression"] = depth
    if "pr_depth" in outputs:     # model.prior_gate: the read-out before the blend with the prior
        preds["pr_ungated"] = outputs["pr_depth"].astype(jnp.float32)
    if "prior" in batch:     # model.prior_fill="linear": the linear interpolation the network starts from
        preds["linear_prior"] = batch["prior"]
    valid = sparse > 0
    mean_sparse = (jnp.sum(jnp.where(valid, sparse, 0.0), axis=(1, 2, 3))
                   / jnp.maximum(jnp.sum(valid, axis=(1, 2, 3)), 1))
    preds["mean_sparse"] = jnp.broadcast_to(mean_sparse[:, None, None, None], gt.shape)
    per_image = {k: metrics_lib.depth_metrics(v, gt, max_depth) for k, v in preds.items()}
    extra = {"depth": depth}
    if "plane_index" in outputs:
        extra["plane_index"] = outputs["plane_index"]
        extra["confidence"] = outputs["confidence"]
    return per_image, extra


# ============================================================ the parallel machinery
class Task:
    """Model, optimiser and compiled steps for one (config, steps_per_epoch, devices) combination.

    Built once per combination and cached (:func:`build_task`), so several runs in
    one process (tests, resume) share the compiled executables.
    """

    def __init__(self, config, steps_per_epoch: int):
        self.config = config
        self.parallel = config.parallel
        self.model = model_lib.build_model(config.model)
        self.schedule = make_schedule(config.optim, steps_per_epoch, config.num_epochs)
        self.tx = make_optimizer(config.optim, self.schedule)
        self.local_devices = jax.local_devices()
        self.num_local = jax.local_device_count()
        max_depth = float(config.eval_max_depth) or None
        tstep = functools.partial(train_step, model_config=config.model, loss_config=config.loss,
                                  schedule=self.schedule)
        estep = functools.partial(eval_step, model_config=config.model, max_depth=max_depth)
        donate = (0,) if jax.default_backend() != "cpu" else ()
        if self.parallel == "pmap":
            self.p_train_step = jax.pmap(functools.partial(tstep, axis_name=AXIS), axis_name=AXIS,
                                         donate_argnums=donate)
            self.p_eval_step = jax.pmap(estep, axis_name=AXIS)
        else:
            self.mesh = Mesh(np.asarray(jax.devices()), (AXIS,))
            self.replicated = NamedSharding(self.mesh, P())
            self.data_sharding = NamedSharding(self.mesh, P(AXIS))
            self.p_train_step = jax.jit(tstep, in_shardings=(self.replicated, self.data_sharding),
                                        out_shardings=(self.replicated, self.replicated),
                                        donate_argnums=donate)
            self.p_eval_step = jax.jit(estep, in_shardings=(self.replicated, self.data_sharding),
                                       out_shardings=self.data_sharding)

    # -- state placement ---------------------------------------------------
    def init_state(self, rng) -> TrainState:
        h, w = self.config.data.height, self.config.data.width
        return create_train_state(self.config, rng, self.model, self.tx, (h, w))

    def place_state(self, state: TrainState):
        """Host/single-device state -> the layout the compiled step expects."""
        if self.parallel == "pmap":
            return jax_utils.replicate(state, self.local_devices, axis_name=AXIS)
        if jax.process_count() == 1:
            return jax.device_put(state, self.replicated)
        # Multi-process: the same host values on every process become one global
        # replicated array (each process fills only its addressable devices).
        def to_global(x):
            if not hasattr(x, "shape"):
                return x
            x = np.asarray(jax.device_get(x))
            return jax.make_array_from_callback(x.shape, self.replicated, lambda idx: x[idx])
        return jax.tree.map(to_global, state)

    def host_state(self, placed) -> TrainState:
        """One replica of the placed state as host numpy arrays (a copy)."""
        if self.parallel == "pmap":
            return jax.tree.map(lambda x: np.array(x[0]) if hasattr(x, "shape") else x, placed)
        return jax.tree.map(lambda x: np.array(x.addressable_data(0)) if hasattr(x, "shape") else x, placed)

    # -- batch placement ---------------------------------------------------
    def place_batch(self, batch: dict):
        """Host batch (this process's rows) -> device arrays for the step."""
        arrays = {k: np.asarray(batch[k], np.float32) for k in ("rgb", "sparse", "gt", "prior") if k in batch}
        if self.parallel == "pmap":
            n = self.num_local
            return {k: v.reshape((n, v.shape[0] // n) + v.shape[1:]) for k, v in arrays.items()}
        return {k: jax.make_array_from_process_local_data(self.data_sharding, v) for k, v in arrays.items()}

    def fetch(self, tree):
        """Batch-shaped step outputs -> host numpy rows of *this process* (in local batch order)."""
        if self.parallel == "pmap":  # (local devices, per device, ...) -> (local batch, ...)
            return jax.tree.map(lambda x: np.asarray(x).reshape((-1,) + np.shape(x)[2:]), tree)

        def local_rows(x):
            shards = sorted(x.addressable_shards, key=lambda s: s.index[0].start or 0)
            return np.concatenate([np.asarray(s.data) for s in shards])
        return jax.tree.map(local_rows, tree)

    def fetch_metrics(self, metrics) -> dict:
        """One step's (replicated) scalar metrics -> host floats."""
        return self.fetch_many([metrics])[0]

    def fetch_many(self, metrics_list) -> list[dict]:
        """Several steps' metrics -> host floats, in one transfer."""
        if self.parallel == "pmap":
            first = [jax.tree.map(lambda x: x[0], m) for m in metrics_list]
        else:
            first = [jax.tree.map(lambda x: x.addressable_data(0), m) for m in metrics_list]
        return [{k: float(v) for k, v in m.items()} for m in jax.device_get(first)]


def _task_key(config) -> ml_collections.FrozenConfigDict:
    """The config fields a :class:`Task` depends on (runs that differ elsewhere share its compiled steps)."""
    keep = {k: config[k].to_dict() for k in ("model", "loss", "optim")}
    keep.update(num_epochs=config.num_epochs, parallel=config.parallel, eval_max_depth=config.eval_max_depth,
                data={"height": config.data.height, "width": config.data.width})
    return ml_collections.FrozenConfigDict(keep)


@functools.lru_cache(maxsize=None)
def _cached_task(key: ml_collections.FrozenConfigDict, steps_per_epoch: int, devices: tuple) -> Task:
    return Task(key, steps_per_epoch)


def build_task(config, steps_per_epoch: int) -> Task:
    """The :class:`Task` of ``config``, built once per (relevant config, steps per epoch, devices)."""
    return _cached_task(_task_key(config), int(steps_per_epoch), tuple(d.id for d in jax.devices()))


# ========================================================================== logging
class JsonlWriter:
    """Appends one JSON object per line (process 0 only); ``truncate_after(step)`` on resume."""

    def __init__(self, path, enabled: bool):
        self.path = absolute(path)
        self.enabled = enabled

    def truncate_after(self, step: int) -> None:
        """Drop records with step > ``step`` (written after the checkpoint we resume from)."""
        if not (self.enabled and self.path.is_file()):
            return
        keep = []
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill
            if rec.get("step", 0) <= step:
                keep.append(line)
        self._write("".join(l + "\n" for l in keep), "w")

    def write(self, record: dict) -> None:
        if self.enabled:
            self._write(json.dumps(record, default=float) + "\n", "a")

    def _write(self, text: str, mode: str) -> None:
        try:
            with open(self.path, mode) as f:
                f.write(text)
        except OSError as e:
            raise OutputError(f"cannot write the training log {self.path}: {e}") from e


def read_jsonl(path) -> list[dict]:
    """The records of a JSONL log (missing file: none; lines cut by a kill are skipped)."""
    p = absolute(path)
    if not p.is_file():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def fmt_time(seconds: float | None) -> str:
    """``1h02m03s`` / ``2m03s`` / ``3s`` (``n/a`` for None)."""
    if seconds is None:
        return "n/a"
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


# ========================================================================== plots
TRAIN_PLOT_KEYS = ("loss", "depth_l1", "ce", "ce_refined", "residual", "lr", "grad_norm")
VAL_PLOT_KEYS = ("rmse", "mae", "rel", "delta1", "plane_expectation/rmse", "argmax_decode/rmse",
                 "mean_sparse/rmse")


def make_plots(workdir) -> list:
    """PNG plots of ``train.jsonl`` (loss terms, lr) and ``val.jsonl`` (metrics) in ``workdir/plots``."""
    workdir = absolute(workdir)
    out = []
    train = read_jsonl(workdir / "train.jsonl")
    if train:
        keys = [k for k in TRAIN_PLOT_KEYS if any(k in r for r in train)]
        out.append(viz.plot_curves(train, workdir / "plots" / "train.png", keys=keys, logy=False))
    val = read_jsonl(workdir / "val.jsonl")
    if val:
        keys = [k for k in VAL_PLOT_KEYS if any(k in r for r in val)]
        out.append(viz.plot_curves(val, workdir / "plots" / "val.png", keys=keys))
    return out


def save_val_pictures(path, pictures: dict, num_planes: int | None):
    """A column of prediction panels (RGB, sparse, prediction, planes, confidence, GT, error)."""
    n = len(pictures.get("rgb", []))
    if n == 0:
        return None
    panels = []
    for i in range(n):
        panels.append(viz.prediction_panel(
            pictures["rgb"][i], pictures["sparse"][i], pictures["depth"][i],
            plane_index=pictures["plane_index"][i] if "plane_index" in pictures else None,
            confidence=pictures["confidence"][i] if "confidence" in pictures else None,
            gt=pictures["gt"][i], num_planes=num_planes))
    w = max(p.shape[1] for p in panels)
    panels = [np.pad(p, ((0, 0), (0, w - p.shape[1]), (0, 0))) for p in panels]
    return viz.save_png(path, viz.tile_images(panels, ncols=1, pad=6))


# ======================================================================= validation
def evaluate(task: Task, placed_state, val_iter, num_batches: int, local_batch: int,
             image_shape: tuple[int, int], num_pictures: int):
    """Stream the validation split -> (metrics per variant dict, pictures dict)."""
    accs: dict[str, Any] = {}
    pictures: dict[str, list] = collections.defaultdict(list)
    it = iter(val_iter)
    for _ in range(num_batches):
        host = next(it, None)
        padded, n_real = pipeline.pad_batch(host, local_batch, image_shape,
                                            with_prior=task.config.model.get("prior_fill") == "linear")
        per_image, extra = task.p_eval_step(placed_state, task.place_batch(padded))
        mask = np.zeros((local_batch,), bool)
        mask[:n_real] = True
        per_image = task.fetch(per_image)
        for variant, mets in per_image.items():
            mets = dict(mets)
            mets["num_valid"] = np.where(mask, mets["num_valid"], 0)
            accs.setdefault(variant, metrics_lib.MetricAccumulator()).update(mets)
        need = num_pictures - len(pictures["rgb"])
        if need > 0 and n_real > 0:
            extra_host = task.fetch(extra)
            k = min(need, n_real)
            for key in ("rgb", "sparse", "gt"):
                pictures[key].extend(np.asarray(host[key][:k]))
            for key, v in extra_host.items():
                pictures[key].extend(v[:k])
    if jax.process_count() > 1:
        accs = _merge_across_processes(accs)
    return {k: a.result() for k, a in accs.items()}, {k: v for k, v in pictures.items()}


def _merge_across_processes(accs: dict) -> dict:
    """Sum the host accumulators of all processes (each evaluates its own shard)."""
    out = {}
    for variant in sorted(accs):
        a = accs[variant]
        keys = sorted(a.sums)
        vec = np.asarray([a.sums[k] for k in keys] + [a.count], np.float64)
        allv = np.asarray(multihost_utils.process_allgather(vec)).reshape(-1, len(vec)).sum(0)
        m = metrics_lib.MetricAccumulator()
        m.sums = {k: float(v) for k, v in zip(keys, allv[:-1])}
        m.count = int(allv[-1])
        out[variant] = m
    return out


def _flat_val_record(step: int, epoch: int, results: dict, main_variant: str) -> dict:
    rec = {"split": "val", "step": step, "epoch": epoch}
    rec.update({k: v for k, v in results[main_variant].items()})
    for variant, mets in results.items():
        if variant == main_variant:
            continue
        for k, v in mets.items():
            rec[f"{variant}/{k}"] = v
    rec["baseline_mean_sparse_rmse"] = results["mean_sparse"]["rmse"]
    return rec


# ================================================================ train_and_evaluate
def _make_data(config, shard_index: int, shard_count: int):
    """Datasets, the (infinite, resumable) training iterator and a factory of one-pass val iterators."""
    local_batch = config.batch_size // shard_count
    train_ds = pipeline.make_dataset(config.data, "train", config.seed)
    val_ds = pipeline.make_dataset(config.data, "val", config.seed)
    if config.model.get("prior_fill", "pushpull") == "linear":    # the host's linear prior, as at inference
        train_ds, val_ds = pipeline.LinearPrior(train_ds), pipeline.LinearPrior(val_ds)
    common = dict(prefetch=config.data.prefetch, num_workers=config.data.num_workers,
                  shard_index=shard_index, shard_count=shard_count)
    train_iter = pipeline.BatchIterator(train_ds, local_batch, seed=config.seed, shuffle=True,
                                        drop_last=True, **common)

    def val_iter():
        return pipeline.BatchIterator(val_ds, local_batch, seed=config.seed, shuffle=False,
                                      drop_last=False, num_epochs=1, **common)
    return train_ds, val_ds, train_iter, val_iter, local_batch


def train_and_evaluate(config: ml_collections.ConfigDict, workdir) -> dict:
    """Train on ``config.data`` with validation every ``eval_every_epochs``; resumes from ``workdir``.

    The loop is :class:`Run`: restore or initialise, then per step the compiled train step,
    the periodic log (metrics fetched from the device every ``log_every_steps``, checked for
    NaN/inf there and before every save), the periodic validation and the checkpoints.

    Returns a summary dict: ``step``, ``epoch``, last ``train`` metrics, last
    ``val`` metrics (main variant) and ``val_variants``, ``best_rmse``,
    ``resumed_from`` (step or None), ``compile_seconds`` and ``seconds``.
    Raises :class:`~prjax.errors.ConfigError` for config errors (before any compilation),
    :class:`~prjax.errors.WorkdirBusyError` when another training holds ``workdir``'s lock
    (:class:`prjax.checkpoint.WorkdirLock`), :class:`~prjax.errors.IncompatibleCheckpointError` when
    ``workdir`` holds a run of a different model, :class:`~prjax.errors.NonFiniteLossError` on a NaN/inf loss and
    :class:`~prjax.errors.CheckpointSaveError` when a checkpoint cannot be written.
    """
    t_start = time.time()
    maybe_initialize_distributed(config)
    validate_config(config)
    run = Run(config, absolute(workdir), t_start)
    try:
        run.restore_or_init()
        run.loop()
    except BaseException:
        run.close(quiet=True)
        raise
    run.close()
    return run.summary()


_StopSignals = StopSignals          # finish the step, save, raise Interrupted (prjax.errors.StopSignals)


@dataclasses.dataclass
class _Window:
    """Metrics of the steps since the last log: device arrays not yet fetched, host values fetched."""
    device: list = dataclasses.field(default_factory=list)     # (step, metrics on the device)
    host: list = dataclasses.field(default_factory=list)       # (step, metrics dict of floats)
    t0: float = dataclasses.field(default_factory=time.time)


class Run:
    """One training run: data, compiled task, checkpoints and logs, and the loop over steps."""

    def __init__(self, config, workdir, t_start: float):
        self.config, self.workdir, self.t_start = config, workdir, t_start
        self.proc, self.nproc = jax.process_index(), jax.process_count()
        self.primary = self.proc == 0
        self.ckpts = self.train_iter = self.pbar = self.lock = None

    def say(self, *a) -> None:
        if self.primary:
            (self.pbar.write if self.pbar else print)(" ".join(map(str, a)))
            sys.stdout.flush()

    # ------------------------------------------------------------------ set-up
    def restore_or_init(self) -> None:
        config, workdir = self.config, self.workdir
        train_ds, val_ds, self.train_iter, self.make_val_iter, self.local_batch = _make_data(
            config, self.proc, self.nproc)      # bad data fails here, before orbax starts any thread
        try:
            workdir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"cannot create the work directory {workdir}: {e}") from e
        if self.primary:               # one training per work directory (released by close())
            self.lock = ckpt_lib.WorkdirLock(workdir).acquire()
        self.ckpts = ckpt_lib.Checkpoints(workdir, keep=config.keep_checkpoints, primary=self.primary)
        resuming = self.ckpts.latest_step() is not None
        changes = {}
        if resuming:
            diffs = ckpt_lib.check_resume_compatible(workdir, config)
            changes = {k: v for k, v in diffs.items() if not k.startswith("distributed.")}
            if changes:
                self.say("resuming with config changes: "
                         + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changes.items()))
        if self.primary:
            ckpt_lib.save_config(workdir, config)
        shared = pipeline.shared_frames(val_ds, train_ds)
        if shared:
            self.say(f"note: {shared} of the {len(val_ds)} validation frames are training frames too (data.train_frames "
                     "/ data.val_frames); name a split to validate on frames the network does not train on")
        self.val_shape = tuple(np.shape(val_ds.get(0)["rgb"])[:2])   # KITTI validates on taller crops
        self.steps_per_epoch = int(self.train_iter.steps_per_epoch)
        if self.steps_per_epoch < 1:
            raise DataError(f"the training split ({len(train_ds)} samples) is smaller than one batch "
                            f"({config.batch_size}); lower batch_size or raise data.train_size")
        self.total_steps = self.steps_per_epoch * config.num_epochs
        if config.max_steps:
            self.total_steps = min(self.total_steps, config.max_steps)
        # every process runs the same number of eval steps (padding its own shard)
        self.num_val_batches = max(1, math.ceil(math.ceil(len(val_ds) / self.nproc) / self.local_batch))

        init_vars = None
        if config.init_from and not resuming:      # checked before anything compiles
            init_vars = self.load_init_from()
        self.task = build_task(config, self.steps_per_epoch)
        self.traces_before = TRACE_COUNTS["train_step"]
        host_state = self.task.init_state(jax.random.PRNGKey(config.seed))
        template = jax.device_get(serialization.to_state_dict(host_state))
        self.start_step, self.best_rmse, self.resumed_from = 0, math.inf, None
        if resuming:
            restored = self.ckpts.restore(template)
            if restored is not None:
                self.start_step, sd, data = restored
                host_state = serialization.from_state_dict(host_state, sd)
                self.train_iter.restore(data["train_iterator"])
                self.best_rmse = math.inf if data.get("best_rmse") is None else float(data["best_rmse"])
                self.resumed_from = self.start_step
                self.say(f"resumed from {workdir}/checkpoints/{self.start_step} "
                         f"(epoch {self.start_step // self.steps_per_epoch})")
                if changes and self.primary:
                    ckpt_lib.record_config_changes(workdir, self.start_step, changes)
            else:
                self.say(f"no readable checkpoint in {workdir}/checkpoints; starting from scratch")
        if self.resumed_from is None and config.init_from:
            init_vars = init_vars or self.load_init_from()
            host_state = host_state.replace(
                params=ckpt_lib.merge_variables(host_state.params, init_vars["params"]),
                batch_stats=ckpt_lib.merge_variables(host_state.batch_stats, init_vars.get("batch_stats", {})))
        self.best_rmse = min(self.best_rmse, self.ckpts.best_rmse())
        self.train_log = JsonlWriter(workdir / "train.jsonl", self.primary)
        self.val_log = JsonlWriter(workdir / "val.jsonl", self.primary)
        self.train_log.truncate_after(self.start_step)
        self.val_log.truncate_after(self.start_step)
        self.state = self.task.place_state(host_state)
        self.step = self.start_step
        self.main_variant = "pr" if config.model.name == "prnet" else "regression"
        self.last_train, self.last_val, self.val_variants = {}, {}, {}
        self.compile_seconds = None
        n_params = sum(int(np.size(x)) for x in jax.tree.leaves(host_state.params))
        m, d = config.model, config.data
        self.say(f"prjax train: {m.name} D={m.num_planes} {m.plane_setup} gf={m.guided_filter} | {d.dataset} "
                 f"{d.height}x{d.width} train={len(train_ds)} val={len(val_ds)} | batch {config.batch_size} on "
                 f"{jax.device_count()} {jax.default_backend()} device(s) ({config.parallel}), {self.nproc} "
                 f"process(es) | {n_params / 1e6:.2f}M params | {self.steps_per_epoch} steps/epoch, "
                 f"{self.total_steps} steps | workdir {workdir}")

    def load_init_from(self) -> dict:
        """``config.init_from``: the parameters and BatchNorm statistics of a trained or shipped model to start
        from; the optimiser state, the step and the schedule start fresh (fine-tuning)."""
        variables, ck, added = ckpt_lib.load_init_variables(self.config.init_from, self.config)
        self.say(f"initialised from {ck.path} (step {ck.step}): parameters and BatchNorm statistics; "
                 "fresh optimiser and schedule" + (f"; new parts ({', '.join(added)}) from their initialisation"
                                                   if added else ""))
        return variables

    # ------------------------------------------------------------------ the loop
    def loop(self) -> None:
        """The steps, each followed by the periodic log, validation and checkpoint; stops between two steps
        on SIGINT / SIGTERM (:class:`_StopSignals`), saves that step and raises :class:`Interrupted`."""
        config = self.config
        if self.primary and config.progress_bar and sys.stderr.isatty():
            self.pbar = tqdm(total=self.total_steps, initial=self.start_step, unit="step", dynamic_ncols=True,
                             file=sys.stderr, smoothing=0.1)
        self.window = _Window()
        self.t_loop, self.loop_start = time.time(), self.start_step
        it = iter(self.train_iter)
        try:
            with _StopSignals() as stop:
                while self.step < self.total_steps:
                    if self._stop_requested(stop):
                        self.stop(stop.signum)
                    self.train_one_step(next(it))
                    epoch_end = self.step % self.steps_per_epoch == 0
                    final = self.step == self.total_steps
                    if self.step % config.log_every_steps == 0 or final:
                        self.log_train()
                    if (epoch_end and (self.step // self.steps_per_epoch) % config.eval_every_epochs == 0) or final:
                        self.validate()
                    if epoch_end or final or (config.checkpoint_every_steps
                                              and self.step % config.checkpoint_every_steps == 0):
                        self.save_checkpoint()
        finally:
            if self.pbar:
                self.pbar.close()
                self.pbar = None

    def _stop_requested(self, stop: "_StopSignals") -> bool:
        """Whether to stop before the next step. One process: a signal arrived. Several: they agree at
        the log steps (one tiny all-gather there), so every process stops after the same step."""
        if self.nproc == 1:
            return stop.signum is not None
        if self.step % self.config.log_every_steps:
            return False
        flags = multihost_utils.process_allgather(np.int32(stop.signum or 0))
        stop.signum = stop.signum or int(np.max(flags)) or None
        return stop.signum is not None

    def stop(self, signum: int) -> None:
        """Save a consistent checkpoint of the finished steps and raise :class:`Interrupted`."""
        name = signal.Signals(signum).name
        if self.window.device:
            self.log_train()
        if self.step > self.start_step:
            self.save_checkpoint()
        self.ckpts.wait()
        saved = self.ckpts.latest_step()
        where = (f"checkpoint {saved} in {self.workdir}/checkpoints" if saved is not None
                 else "no checkpoint yet")
        raise Interrupted(f"{name} at step {self.step}/{self.total_steps}: stopped after a finished step; "
                          f"{where}. Run the same command to resume.", exit_code=128 + int(signum))

    def train_one_step(self, batch) -> None:
        t0 = time.time()
        self.state, metrics = self.task.p_train_step(self.state, self.task.place_batch(batch))
        self.step += 1
        self.window.device.append((self.step, metrics))
        if self.compile_seconds is None:   # first step: tracing + compilation (or a cache load)
            jax.block_until_ready(metrics)
            self.compile_seconds = time.time() - t0
            self.t_loop, self.loop_start = time.time(), self.step
            self.window.t0 = self.t_loop
            if not self.pbar:
                self.say(f"first step (compile) took {self.compile_seconds:.1f}s")
        elif len(self.window.device) > MAX_STEPS_AHEAD:   # bound the host's lead (no transfer)
            jax.block_until_ready(self.window.device[-1 - MAX_STEPS_AHEAD][1])
        if self.pbar:
            self.pbar.update(1)

    def fetch_metrics(self) -> None:
        """Move the window's device metrics to the host (one transfer); stop on a non-finite value."""
        if not self.window.device:
            return
        steps = [s for s, _ in self.window.device]
        values = self.task.fetch_many([m for _, m in self.window.device])
        self.window.device.clear()
        for step, m in zip(steps, values):
            bad = {k: v for k, v in m.items() if not math.isfinite(v)}
            if bad:
                self.ckpts.wait()
                good = self.ckpts.latest_step()
                raise NonFiniteLossError(
                    f"non-finite training {', '.join(sorted(bad))} at step {step} (epoch "
                    f"{(step - 1) // self.steps_per_epoch}, lr {m.get('lr', float('nan')):.2e}): {bad}. "
                    f"This state was not saved; the last good checkpoint is "
                    f"{'step ' + str(good) if good is not None else 'none'} in {self.workdir}/checkpoints.")
            self.window.host.append((step, m))

    def log_train(self) -> None:
        self.fetch_metrics()
        self.ckpts.check()               # a failed asynchronous save stops the run here
        w = self.window
        if not w.host:
            return
        now = time.time()
        n = len(w.host)
        last = w.host[-1][1]
        rec = {"step": self.step, "epoch": self.step / self.steps_per_epoch}
        rec.update({k: float(np.mean([m[k] for _, m in w.host])) for k in last})
        rec["lr"] = last["lr"]                     # lr of this step, not the mean
        rec["step_time"] = (now - w.t0) / max(1, n)
        rec["num_steps"] = n
        self.train_log.write(rec)
        self.last_train = last
        if self.pbar:
            self.pbar.set_postfix(loss=f"{rec['loss']:.4f}", lr=f"{last['lr']:.1e}",
                                  epoch=f"{self.step / self.steps_per_epoch:.1f}", refresh=False)
        else:
            done = self.step - self.loop_start
            rate = (now - self.t_loop) / done if done > 0 else rec["step_time"]
            terms = " ".join(f"{k} {rec[k]:.4f}" for k in ("depth_l1", "ce", "ce_refined", "residual") if k in rec)
            self.say(f"train step {self.step}/{self.total_steps} epoch {self.step / self.steps_per_epoch:.2f}: "
                     f"loss {rec['loss']:.4f} {terms} lr {last['lr']:.1e} | {rec['step_time']:.2f} s/step, "
                     f"ETA {fmt_time(rate * (self.total_steps - self.step))}")
        self.window = _Window(t0=now)

    def _data_item(self) -> dict:
        return {"train_iterator": self.train_iter.state(), "step": self.step,
                "epoch": self.step // self.steps_per_epoch,
                "best_rmse": self.best_rmse if math.isfinite(self.best_rmse) else None,
                ckpt_lib.MODEL_KEY: ckpt_lib.model_settings(self.config)}

    def _host_state_dict(self):
        return serialization.to_state_dict(self.task.host_state(self.state))

    def save_checkpoint(self) -> None:
        self.fetch_metrics()             # never save a state whose loss went non-finite
        self.ckpts.save(self.step, self._host_state_dict(), self._data_item())

    def validate(self) -> None:
        self.fetch_metrics()
        t0 = time.time()
        with self.make_val_iter() as val_iter:
            results, pictures = evaluate(self.task, self.state, val_iter, self.num_val_batches, self.local_batch,
                                         self.val_shape, self.config.num_val_pictures)
        epoch = math.ceil(self.step / self.steps_per_epoch)
        rec = _flat_val_record(self.step, epoch, results, self.main_variant)
        rec["seconds"] = time.time() - t0
        self.val_log.write(rec)
        v = self.last_val = results[self.main_variant]
        self.val_variants = results
        msg = (f"val   step {self.step} epoch {epoch}: rmse {v['rmse']:.4f} mae {v['mae']:.4f} "
               f"rel {v['rel']:.4f} d1 {v['delta1']:.3f} | mean-sparse rmse {results['mean_sparse']['rmse']:.4f}")
        if "linear_prior" in results:
            msg += (f" | linear rmse {results['linear_prior']['rmse']:.4f} "
                    f"mae {results['linear_prior']['mae']:.4f}")
        if "plane_expectation" in results:
            msg += (f" | planes-only rmse {results['plane_expectation']['rmse']:.4f}"
                    f", argmax-decode rmse {results['argmax_decode']['rmse']:.4f}")
        self.say(msg)
        if math.isfinite(v["rmse"]) and v["rmse"] < self.best_rmse:
            self.best_rmse = v["rmse"]
            self.ckpts.save_best(self.step, self._host_state_dict(), self._data_item(), self.best_rmse)
        if self.primary and pictures:
            num_planes = self.config.model.num_planes if self.config.model.name == "prnet" else None
            try:
                save_val_pictures(self.workdir / "samples" / f"val_step{self.step:07d}.png", pictures, num_planes)
            except OSError as e:
                raise OutputError(f"cannot write the validation pictures in {self.workdir}/samples: {e}") from e
            self._plots()

    def _plots(self) -> list:
        try:
            return make_plots(self.workdir)
        except Exception as e:  # noqa: BLE001 -- plots never stop a run
            log.warning("plotting failed: %s", e)
            return []

    # ------------------------------------------------------------------ the end
    def close(self, quiet: bool = False) -> None:
        """Wait for the checkpoint saves, stop the data threads (``quiet``: while another error propagates)."""
        try:
            if self.ckpts is not None:
                self.ckpts.close(quiet=quiet)
        finally:
            try:
                if self.train_iter is not None:
                    self.train_iter.close()
            finally:
                if self.lock is not None:      # after the last save has finished
                    self.lock.release()

    def summary(self) -> dict:
        if self.primary:
            for p in self._plots():
                self.say(f"wrote {p}")
        seconds = time.time() - self.t_start
        self.say(f"done: {self.step} steps in {fmt_time(seconds)}; best val rmse {self.best_rmse:.4f}; "
                 f"checkpoints in {self.workdir}/checkpoints, best in {self.workdir}/best")
        return {"step": self.step, "epoch": self.step / self.steps_per_epoch, "train": self.last_train,
                "val": self.last_val, "val_variants": self.val_variants, "best_rmse": self.best_rmse,
                "resumed_from": self.resumed_from, "compile_seconds": self.compile_seconds, "seconds": seconds,
                "train_traces": TRACE_COUNTS["train_step"] - self.traces_before,
                "steps_per_epoch": self.steps_per_epoch, "total_steps": self.total_steps}
