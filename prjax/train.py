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
import functools
import json
import logging
import math
import os
import pathlib
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from flax import serialization
from flax.training import train_state
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from prjax import checkpoint as ckpt_lib

log = logging.getLogger("prjax.train")

AXIS = "batch"                     # pmap axis name / mesh axis name
MODEL_NAMES = ("prnet", "regression")
DATASETS = ("synthetic", "nyu", "kitti", "folder")
SPARSE_MODES = ("uniform", "lidar", "given")
PARALLEL_MODES = ("pmap", "sharding")
PLANE_SETUPS = ("UR", "UA", "DR", "DA")   # prjax.pr.SETUPS (checked equal in validate_config)
DTYPES = ("float32", "bfloat16", "float16")

# How often each step function has been traced (a retrace means a recompile;
# tests assert it stays at one per built task).
TRACE_COUNTS: collections.Counter = collections.Counter()


class TrainState(train_state.TrainState):
    """params, opt_state, step (from flax) + BatchNorm statistics + the run's base PRNG key."""
    batch_stats: Any
    rng: jax.Array


class ConfigError(ValueError):
    """An invalid config, reported by :func:`validate_config` before anything compiles."""


class NonFiniteLossError(FloatingPointError):
    """The training loss became NaN/inf; the run stopped without saving that state."""


# ============================================================================ config
def validate_config(config: ml_collections.ConfigDict, *, num_devices: int | None = None,
                    num_processes: int | None = None) -> None:
    """Raise :class:`ConfigError` (a ``ValueError``) naming the field(s) of every config error.

    Checks value ranges and names (model, plane setup, dataset, sparse mode,
    parallel mode, dtype), that the global batch splits evenly over processes
    and devices, and that a real dataset's ``data.path`` exists. Unknown
    fields are already rejected by the locked ConfigDict.
    """
    from prjax import pr  # noqa: PLC0415 -- the single source of plane setups

    errors = []

    def need(cond, msg):
        if not cond:
            errors.append(msg)

    m, d, o = config.model, config.data, config.optim
    need(m.name in MODEL_NAMES, f"model.name={m.name!r}: unknown model; expected one of {MODEL_NAMES}")
    need(m.plane_setup in tuple(pr.SETUPS),
         f"model.plane_setup={m.plane_setup!r}: unknown plane setup; expected one of {tuple(pr.SETUPS)}")
    need(isinstance(m.num_planes, int) and m.num_planes >= 2,
         f"model.num_planes={m.num_planes!r}: need an int >= 2")
    need(0 <= m.min_depth < m.max_depth,
         f"model.min_depth={m.min_depth}, model.max_depth={m.max_depth}: need 0 <= min_depth < max_depth")
    need(m.plane_setup not in ("DR", "DA") or m.min_depth > 0,
         f"model.min_depth={m.min_depth}: disparity setups need min_depth > 0")
    need(m.dtype in DTYPES, f"model.dtype={m.dtype!r}: expected one of {DTYPES}")
    need(isinstance(m.gf_radius, int) and m.gf_radius >= 1, f"model.gf_radius={m.gf_radius!r}: need an int >= 1")
    need(m.gf_eps > 0, f"model.gf_eps={m.gf_eps}: need > 0")
    need(0 <= config.loss.ce_weight, f"loss.ce_weight={config.loss.ce_weight}: need >= 0")

    need(d.dataset in DATASETS, f"data.dataset={d.dataset!r}: unknown dataset; expected one of {DATASETS}")
    need(d.sparse in SPARSE_MODES, f"data.sparse={d.sparse!r}: expected one of {SPARSE_MODES}")
    need(d.height > 0 and d.width > 0, f"data.height/width={d.height}x{d.width}: need positive sizes")
    need(d.num_sparse > 0 or d.sparse == "given", f"data.num_sparse={d.num_sparse}: need > 0")
    need(d.prefetch >= 0 and d.num_workers >= 1,
         f"data.prefetch={d.prefetch}, data.num_workers={d.num_workers}: need prefetch >= 0, num_workers >= 1")
    if d.dataset == "synthetic":
        need(d.scene in ("indoor", "outdoor"), f"data.scene={d.scene!r}: expected 'indoor' or 'outdoor'")
        need(d.train_size > 0, f"data.train_size={d.train_size}: need > 0 for synthetic data")
        need(d.val_size > 0, f"data.val_size={d.val_size}: need > 0 for synthetic data")
        need(d.sparse != "given", "data.sparse='given' needs a dataset with sparse input on disk, not synthetic")
    elif d.dataset in DATASETS:
        if not d.path:
            errors.append(f"data.path is empty: {d.dataset} needs its dataset root, "
                          f"e.g. --config.data.path=/path/to/{d.dataset}")
        elif not os.path.isdir(os.path.expanduser(d.path)):
            errors.append(f"data.path={d.path!r}: no such directory (dataset {d.dataset})")

    need(o.lr > 0, f"optim.lr={o.lr}: need > 0")
    need(0 <= o.b1 < 1 and 0 <= o.b2 < 1, f"optim.b1={o.b1}, optim.b2={o.b2}: need values in [0, 1)")
    need(o.weight_decay >= 0, f"optim.weight_decay={o.weight_decay}: need >= 0")
    need(0 < o.decay_factor <= 1, f"optim.decay_factor={o.decay_factor}: need 0 < factor <= 1")
    need(o.decay_every_epochs >= 1, f"optim.decay_every_epochs={o.decay_every_epochs}: need >= 1")

    need(config.num_epochs >= 1, f"num_epochs={config.num_epochs}: need >= 1")
    need(config.max_steps >= 0, f"max_steps={config.max_steps}: need >= 0 (0 = no limit)")
    need(config.log_every_steps >= 1, f"log_every_steps={config.log_every_steps}: need >= 1")
    need(config.checkpoint_every_steps >= 0,
         f"checkpoint_every_steps={config.checkpoint_every_steps}: need >= 0 (0 = epoch ends only)")
    need(config.keep_checkpoints >= 1, f"keep_checkpoints={config.keep_checkpoints}: need >= 1")
    need(config.eval_every_epochs >= 1, f"eval_every_epochs={config.eval_every_epochs}: need >= 1")
    need(config.num_val_pictures >= 0, f"num_val_pictures={config.num_val_pictures}: need >= 0")
    need(config.eval_max_depth >= 0, f"eval_max_depth={config.eval_max_depth}: need >= 0 (0 = no cap)")
    need(config.parallel in PARALLEL_MODES,
         f"parallel={config.parallel!r}: expected one of {PARALLEL_MODES}")

    n_proc = jax.process_count() if num_processes is None else num_processes
    n_dev = jax.device_count() if num_devices is None else num_devices
    if config.batch_size < 1:
        errors.append(f"batch_size={config.batch_size}: need >= 1")
    elif config.batch_size % n_dev or config.batch_size % n_proc:
        errors.append(
            f"batch_size={config.batch_size} cannot be split evenly over {n_dev} device(s) in "
            f"{n_proc} process(es); use a multiple of {n_dev} (e.g. --config.batch_size={n_dev * max(1, config.batch_size // n_dev)})")
    if config.distributed.enabled:
        dd = config.distributed
        need(dd.num_processes >= 0, f"distributed.num_processes={dd.num_processes}: need >= 0 (0 = from env)")
        need(dd.process_id >= -1, f"distributed.process_id={dd.process_id}: need >= -1 (-1 = from env)")
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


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
def compute_planes(sparse, model_config):
    from prjax import pr  # noqa: PLC0415
    return pr.make_planes(sparse, int(model_config.num_planes), model_config.plane_setup,
                          float(model_config.min_depth), float(model_config.max_depth))


def create_train_state(config, rng, model, tx, image_size) -> TrainState:
    """Initialise params and BatchNorm statistics on a dummy batch of ``image_size`` (H, W)."""
    h, w = image_size
    rgb = jnp.zeros((1, h, w, 3), jnp.float32)
    sparse = jnp.zeros((1, h, w, 1), jnp.float32)
    init_rng, state_rng = jax.random.split(rng)

    @jax.jit
    def init(key):
        planes = compute_planes(sparse, config.model)
        return model.init({"params": key}, rgb, sparse, planes, train=False)

    variables = init(init_rng)
    return TrainState.create(apply_fn=model.apply, params=variables["params"], tx=tx,
                             batch_stats=variables.get("batch_stats", {}), rng=state_rng)


def loss_and_grads(state: TrainState, batch, *, model_config, loss_config):
    """Loss, its terms, the updated BatchNorm statistics and d loss / d params on ``batch`` (train mode)."""
    from prjax import losses  # noqa: PLC0415

    rng = jax.random.fold_in(state.rng, state.step)  # for stochastic layers; unused by PR-Net now
    planes = compute_planes(batch["sparse"], model_config)

    def loss_fn(params):
        outputs, new_vars = state.apply_fn(
            {"params": params, "batch_stats": state.batch_stats},
            batch["rgb"], batch["sparse"], planes, train=True,
            mutable=["batch_stats"], rngs={"dropout": rng})
        loss, terms = losses.compute_loss(outputs, batch["gt"], planes, loss_config, model_config)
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
    the hard eq.-1 decode of (argmax plane, residual), and ``mean_sparse`` the
    reference of predicting each image's mean sparse depth everywhere. The
    regression baseline reports ``regression`` and ``mean_sparse``.
    """
    TRACE_COUNTS["eval_step"] += 1
    from prjax import metrics as metrics_lib, pr  # noqa: PLC0415

    planes = compute_planes(batch["sparse"], model_config)
    outputs = state.apply_fn({"params": state.params, "batch_stats": state.batch_stats},
                             batch["rgb"], batch["sparse"], planes, train=False)
    gt, sparse = batch["gt"], batch["sparse"]
    depth = outputs["depth"].astype(jnp.float32)
    preds = {}
    if model_config.name == "prnet":
        preds["pr"] = depth
        preds["plane_expectation"] = jnp.sum(
            outputs["probabilities"] * planes[:, None, None, :], axis=-1, keepdims=True)
        preds["argmax_decode"] = pr.decode(outputs["plane_index"], outputs["residual"], planes)
    else:
        preds["regression"] = depth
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

    Built once per combination and cached (``build_task``), so several runs in
    one process (tests, resume) share the compiled executables.
    """

    def __init__(self, config, steps_per_epoch: int):
        from prjax import model as model_lib  # noqa: PLC0415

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
            from flax import jax_utils  # noqa: PLC0415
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
        arrays = {k: np.asarray(batch[k], np.float32) for k in ("rgb", "sparse", "gt")}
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
        if self.parallel == "pmap":
            return {k: float(np.asarray(v)[0]) for k, v in metrics.items()}
        return {k: float(np.asarray(v.addressable_data(0))) for k, v in metrics.items()}


_TASKS: dict = {}


def _task_key(config, steps_per_epoch: int) -> str:
    keep = {k: config[k].to_dict() for k in ("model", "loss", "optim")}
    keep.update(num_epochs=config.num_epochs, parallel=config.parallel, steps_per_epoch=steps_per_epoch,
                eval_max_depth=config.eval_max_depth, height=config.data.height, width=config.data.width,
                devices=[d.id for d in jax.devices()])
    return json.dumps(keep, sort_keys=True, default=str)


def build_task(config, steps_per_epoch: int) -> Task:
    key = _task_key(config, steps_per_epoch)
    if key not in _TASKS:
        _TASKS[key] = Task(config, steps_per_epoch)
    return _TASKS[key]


# ========================================================================== logging
class JsonlWriter:
    """Appends one JSON object per line (process 0 only); ``truncate_after(step)`` on resume."""

    def __init__(self, path: pathlib.Path, enabled: bool):
        self.path = path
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
        self.path.write_text("".join(l + "\n" for l in keep))

    def write(self, record: dict) -> None:
        if not self.enabled:
            return
        with open(self.path, "a") as f:
            f.write(json.dumps(record, default=float) + "\n")


def read_jsonl(path) -> list[dict]:
    p = pathlib.Path(path)
    if not p.is_file():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def _fmt_time(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _progress_bar(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm  # noqa: PLC0415
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, file=sys.stderr,
                smoothing=0.1)


# ========================================================================== plots
TRAIN_PLOT_KEYS = ("loss", "depth_l1", "ce", "ce_refined", "residual", "lr", "grad_norm")
VAL_PLOT_KEYS = ("rmse", "mae", "rel", "delta1", "plane_expectation/rmse", "argmax_decode/rmse",
                 "mean_sparse/rmse")


def make_plots(workdir) -> list[pathlib.Path]:
    """PNG plots of ``train.jsonl`` (loss terms, lr) and ``val.jsonl`` (metrics) in ``workdir/plots``."""
    from prjax import viz  # noqa: PLC0415

    workdir = pathlib.Path(workdir)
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


def save_val_pictures(path, pictures: dict, num_planes: int | None) -> pathlib.Path | None:
    """A column of prediction panels (RGB, sparse, prediction, planes, confidence, GT, error)."""
    from prjax import viz  # noqa: PLC0415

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
def _pad_batch(batch: dict | None, rows: int, image_shape) -> tuple[dict, int]:
    """A host batch padded to ``rows`` with empty frames (gt = 0 -> num_valid = 0 -> ignored)."""
    h, w = image_shape
    n = 0 if batch is None else len(batch["rgb"])
    out = {}
    for k, c in (("rgb", 3), ("sparse", 1), ("gt", 1)):
        v = np.zeros((0, h, w, c), np.float32) if n == 0 else np.asarray(batch[k], np.float32)
        if n < rows:
            v = np.concatenate([v, np.zeros((rows - n, h, w, c), np.float32)])
        out[k] = v
    return out, n


def evaluate(task: Task, placed_state, val_iter, num_batches: int, local_batch: int,
             image_shape: tuple[int, int], num_pictures: int):
    """Stream the validation split -> (metrics per variant dict, pictures dict)."""
    from prjax import metrics as metrics_lib  # noqa: PLC0415

    accs: dict[str, Any] = {}
    pictures: dict[str, list] = collections.defaultdict(list)
    it = iter(val_iter)
    for _ in range(num_batches):
        host = next(it, None)
        padded, n_real = _pad_batch(host, local_batch, image_shape)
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
    from jax.experimental import multihost_utils  # noqa: PLC0415
    from prjax import metrics as metrics_lib  # noqa: PLC0415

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


# ================================================================ train_and_evaluate
def _make_data(config, shard_index: int, shard_count: int):
    """Datasets, the (infinite, resumable) training iterator and a factory of one-pass val iterators."""
    from prjax.data import pipeline  # noqa: PLC0415

    local_batch = config.batch_size // shard_count
    train_ds = pipeline.make_dataset(config.data, "train", config.seed)
    val_ds = pipeline.make_dataset(config.data, "val", config.seed)
    common = dict(prefetch=config.data.prefetch, num_workers=config.data.num_workers,
                  shard_index=shard_index, shard_count=shard_count)
    train_iter = pipeline.BatchIterator(train_ds, local_batch, seed=config.seed, shuffle=True,
                                        drop_last=True, **common)

    def val_iter():
        return pipeline.BatchIterator(val_ds, local_batch, seed=config.seed, shuffle=False,
                                      drop_last=False, num_epochs=1, **common)
    return train_ds, val_ds, train_iter, val_iter, local_batch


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


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str) -> dict:
    """Train on ``config.data`` with validation every ``eval_every_epochs``; resumes from ``workdir``.

    Returns a summary dict: ``step``, ``epoch``, last ``train`` metrics, last
    ``val`` metrics (main variant) and ``val_variants``, ``best_rmse``,
    ``resumed_from`` (step or None), ``compile_seconds`` and ``seconds``.
    Raises ``ValueError`` for config errors (before any compilation),
    :class:`checkpoint.IncompatibleCheckpointError` when ``workdir`` holds a
    run of a different model, :class:`NonFiniteLossError` on a NaN/inf loss.
    """
    t_start = time.time()
    maybe_initialize_distributed(config)
    validate_config(config)
    workdir = pathlib.Path(workdir).expanduser()
    proc, nproc = jax.process_index(), jax.process_count()
    primary = proc == 0
    workdir.mkdir(parents=True, exist_ok=True)

    say = (lambda *a: print(*a, flush=True)) if primary else (lambda *a: None)
    ckpts = ckpt_lib.Checkpoints(workdir, keep=config.keep_checkpoints, primary=primary)
    try:
        return _run(config, workdir, ckpts, primary=primary, proc=proc, nproc=nproc, say=say,
                    t_start=t_start)
    finally:
        ckpts.close()        # waits for the asynchronous saves


def _run(config, workdir: pathlib.Path, ckpts, *, primary: bool, proc: int, nproc: int, say,
         t_start: float) -> dict:
    resuming = ckpts.latest_step() is not None
    if resuming:
        diffs = ckpt_lib.check_resume_compatible(workdir, config)
        other = {k: v for k, v in diffs.items() if not k.startswith(("model.", "distributed."))}
        if other:
            say("resuming with config changes: " + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in other.items()))
    if primary:
        ckpt_lib.save_config(workdir, config)

    train_ds, val_ds, train_iter, make_val_iter, local_batch = _make_data(config, proc, nproc)
    val_shape = tuple(np.shape(val_ds.get(0)["rgb"])[:2])   # KITTI validates on taller crops
    steps_per_epoch = int(train_iter.steps_per_epoch)
    if steps_per_epoch < 1:
        raise ValueError(f"the training split ({len(train_ds)} samples) is smaller than one batch "
                         f"({config.batch_size}); lower batch_size or raise data.train_size")
    total_steps = steps_per_epoch * config.num_epochs
    if config.max_steps:
        total_steps = min(total_steps, config.max_steps)
    # every process runs the same number of eval steps (padding its own shard)
    num_val_batches = max(1, math.ceil(math.ceil(len(val_ds) / nproc) / local_batch))

    task = build_task(config, steps_per_epoch)
    traces_before = TRACE_COUNTS["train_step"]
    host_state = task.init_state(jax.random.PRNGKey(config.seed))
    template = jax.device_get(serialization.to_state_dict(host_state))

    start_step, best_rmse, resumed_from = 0, math.inf, None
    if resuming:
        restored = ckpts.restore(template)
        if restored is not None:
            start_step, sd, data = restored
            host_state = serialization.from_state_dict(host_state, sd)
            train_iter.restore(data["train_iterator"])
            best_rmse = math.inf if data.get("best_rmse") is None else float(data["best_rmse"])
            resumed_from = start_step
            say(f"resumed from {workdir}/checkpoints/{start_step} (epoch {start_step // steps_per_epoch})")
        else:
            say(f"no readable checkpoint in {workdir}/checkpoints; starting from scratch")
    best_rmse = min(best_rmse, ckpts.best_rmse())
    train_log = JsonlWriter(workdir / "train.jsonl", primary)
    val_log = JsonlWriter(workdir / "val.jsonl", primary)
    train_log.truncate_after(start_step)
    val_log.truncate_after(start_step)

    state = task.place_state(host_state)
    n_params = sum(int(np.size(x)) for x in jax.tree.leaves(host_state.params))
    main_variant = "pr" if config.model.name == "prnet" else "regression"
    say(f"prjax train: {config.model.name} D={config.model.num_planes} {config.model.plane_setup} "
        f"gf={config.model.guided_filter} | {config.data.dataset} {config.data.height}x{config.data.width} "
        f"train={len(train_ds)} val={len(val_ds)} | batch {config.batch_size} on {jax.device_count()} "
        f"{jax.default_backend()} device(s) ({config.parallel}), {nproc} process(es) | "
        f"{n_params / 1e6:.2f}M params | {steps_per_epoch} steps/epoch, {total_steps} steps | workdir {workdir}")

    pbar = _progress_bar(total_steps, start_step,
                         enabled=primary and bool(config.progress_bar) and sys.stderr.isatty())
    step = start_step
    last_train: dict = {}
    last_val: dict = {}
    val_variants: dict = {}
    compile_seconds = None
    window: dict[str, list] = collections.defaultdict(list)
    t_window = time.time()
    t_loop, loop_start = time.time(), start_step
    it = iter(train_iter)

    def data_item(at_step: int) -> dict:
        return {"train_iterator": train_iter.state(), "step": at_step,
                "epoch": at_step // steps_per_epoch, "best_rmse": best_rmse if math.isfinite(best_rmse) else None}

    def run_eval(at_step: int) -> None:
        nonlocal best_rmse, last_val, val_variants
        t0 = time.time()
        with make_val_iter() as val_iter:
            results, pictures = evaluate(task, state, val_iter, num_val_batches, local_batch,
                                         val_shape, config.num_val_pictures)
        epoch = math.ceil(at_step / steps_per_epoch)
        rec = _flat_val_record(at_step, epoch, results, main_variant)
        rec["seconds"] = time.time() - t0
        val_log.write(rec)
        last_val, val_variants = results[main_variant], results
        msg = (f"val   step {at_step} epoch {epoch}: rmse {last_val['rmse']:.4f} mae {last_val['mae']:.4f} "
               f"rel {last_val['rel']:.4f} d1 {last_val['delta1']:.3f} | mean-sparse rmse "
               f"{results['mean_sparse']['rmse']:.4f}")
        if "plane_expectation" in results:
            msg += (f" | planes-only rmse {results['plane_expectation']['rmse']:.4f}"
                    f", argmax-decode rmse {results['argmax_decode']['rmse']:.4f}")
        (pbar.write if pbar else say)(msg) if primary else None
        if math.isfinite(last_val["rmse"]) and last_val["rmse"] < best_rmse:
            best_rmse = last_val["rmse"]
            ckpts.save_best(at_step, serialization.to_state_dict(task.host_state(state)),
                            data_item(at_step), best_rmse)
        if primary and pictures:
            save_val_pictures(workdir / "samples" / f"val_step{at_step:07d}.png", pictures,
                              config.model.num_planes if config.model.name == "prnet" else None)
            try:
                make_plots(workdir)
            except Exception as e:  # plots never stop a run
                log.warning("plotting failed: %s", e)

    try:
        while step < total_steps:
            batch = next(it)                       # infinite, epoch after epoch
            t0 = time.time()
            state, metrics = task.p_train_step(state, task.place_batch(batch))
            m = task.fetch_metrics(metrics)        # blocks: one scalar fetch per step
            if compile_seconds is None:      # first step: tracing + compilation (or cache load)
                compile_seconds = time.time() - t0
                t_loop, loop_start = time.time(), step + 1
                if not pbar:
                    say(f"first step (compile) took {compile_seconds:.1f}s")
            if not all(math.isfinite(v) for v in m.values()):
                bad = {k: v for k, v in m.items() if not math.isfinite(v)}
                ckpts.wait()
                last_good = ckpts.latest_step()
                raise NonFiniteLossError(
                    f"non-finite training {', '.join(sorted(bad))} at step {step + 1} (epoch "
                    f"{step // steps_per_epoch}, lr {m.get('lr', float('nan')):.2e}): {bad}. "
                    f"This state was not saved; the last good checkpoint is "
                    f"{'step ' + str(last_good) if last_good is not None else 'none'} in {workdir}/checkpoints.")
            step += 1
            last_train = m
            for k, v in m.items():
                window[k].append(v)
            if pbar:
                pbar.set_postfix(loss=f"{m['loss']:.4f}", lr=f"{m['lr']:.1e}",
                                 epoch=f"{step / steps_per_epoch:.1f}", refresh=False)
                pbar.update(1)
            if step % config.log_every_steps == 0 or step == total_steps:
                now = time.time()
                n = len(window["loss"])
                rec = {"step": step, "epoch": step / steps_per_epoch}
                rec.update({k: float(np.mean(v)) for k, v in window.items()})
                rec["lr"] = m["lr"]                     # lr of this step, not the mean
                rec["step_time"] = (now - t_window) / max(1, n)
                rec["num_steps"] = n
                train_log.write(rec)
                if not pbar and primary:
                    rate = (now - t_loop) / max(1, step - loop_start) if step > loop_start else rec["step_time"]
                    say(f"train step {step}/{total_steps} epoch {step / steps_per_epoch:.2f}: loss "
                        f"{rec['loss']:.4f} " + " ".join(f"{k} {rec[k]:.4f}" for k in ("depth_l1", "ce", "ce_refined", "residual") if k in rec)
                        + f" lr {m['lr']:.1e} | {rec['step_time']:.2f} s/step, ETA {_fmt_time(rate * (total_steps - step))}")
                window.clear()
                t_window = now
            epoch_end = step % steps_per_epoch == 0
            final = step == total_steps
            epoch_idx = step // steps_per_epoch
            if (epoch_end and epoch_idx % config.eval_every_epochs == 0) or final:
                run_eval(step)
            if epoch_end or final or (config.checkpoint_every_steps and step % config.checkpoint_every_steps == 0):
                ckpts.save(step, serialization.to_state_dict(task.host_state(state)), data_item(step))
    except KeyboardInterrupt:
        say(f"interrupted at step {step}; saving a checkpoint")
        if step > start_step and step not in ckpts.latest.all_steps():
            ckpts.save(step, serialization.to_state_dict(task.host_state(state)), data_item(step))
        raise
    finally:
        if pbar:
            pbar.close()
        ckpts.wait()
        train_iter.close()

    if primary:
        try:
            for p in make_plots(workdir):
                say(f"wrote {p}")
        except Exception as e:  # noqa: BLE001
            log.warning("plotting failed: %s", e)
    seconds = time.time() - t_start
    say(f"done: {step} steps in {_fmt_time(seconds)}; best val rmse {best_rmse:.4f}; "
        f"checkpoints in {workdir}/checkpoints, best in {workdir}/best")
    return {"step": step, "epoch": step / steps_per_epoch, "train": last_train, "val": last_val,
            "val_variants": val_variants, "best_rmse": best_rmse, "resumed_from": resumed_from,
            "compile_seconds": compile_seconds, "seconds": seconds,
            "train_traces": TRACE_COUNTS["train_step"] - traces_before,
            "steps_per_epoch": steps_per_epoch, "total_steps": total_steps}
