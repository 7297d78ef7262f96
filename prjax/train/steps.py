"""The pure, compiled pieces of training: the train state, the optimiser and its schedule (the paper's
recipe), and the train and eval steps (``(state, batch) -> (state, metrics)``; planes computed inside
from the batch's sparse input)."""
from __future__ import annotations

import collections
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training import train_state

from prjax import metrics as metrics_lib
from prjax import model as model_lib
from prjax import pr

__all__ = ["TRACE_COUNTS", "TrainState", "VARIANTS_PR", "VARIANTS_REGRESSION", "create_train_state", "eval_step",
           "loss_and_grads", "make_init", "make_optimizer", "make_schedule", "train_step"]

# How often each step function has been traced (a retrace means a recompile;
# tests assert it stays at one per built task).
TRACE_COUNTS: collections.Counter = collections.Counter()


class TrainState(train_state.TrainState):
    """params, opt_state, step (from flax) + BatchNorm statistics + the run's base PRNG key + ``ema``: the
    moving average of ``{"params", "batch_stats"}`` with ``optim.ema_decay`` > 0, else ``{}``."""
    batch_stats: Any
    rng: jax.Array
    ema: Any = struct.field(default_factory=dict)

    def with_ema_start(self, ema_decay: float) -> "TrainState":
        """This state with its moving average (re)started at its current variables (``{}`` when off)."""
        return self.replace(ema={"params": self.params, "batch_stats": self.batch_stats} if ema_decay else {})

    def averaged(self) -> "TrainState":
        """The state to evaluate: its moving average in place of the live variables (itself without one)."""
        if not self.ema:
            return self
        return self.replace(params=self.ema["params"], batch_stats=self.ema["batch_stats"])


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
# XLA's backend (LLVM) optimisation level for the init function: it runs once, and is mostly random-number
# generation for 14.6 M parameters, whose code generation at the default level takes 2x as long (bench/RESULTS.md).
INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}


def make_init(config, model, image_size):
    """The compiled ``key -> variables`` of ``model`` on a dummy batch of ``image_size`` (H, W), compiled on
    first call with :data:`INIT_COMPILER_OPTIONS` (the same values; plain ``jax.jit`` on a backend that
    refuses the option)."""
    h, w = image_size
    rgb = jnp.zeros((1, h, w, 3), jnp.float32)
    sparse = jnp.zeros((1, h, w, 1), jnp.float32)

    @jax.jit
    def init(key):
        planes = model_lib.planes_for(sparse, config.model)
        return model.init({"params": key}, rgb, sparse, planes, train=False,
                          **model_lib.init_extras(config.model, sparse))

    compiled = []

    def call(key):
        if not compiled:
            lowered = init.lower(key)
            try:
                compiled.append(lowered.compile(compiler_options=INIT_COMPILER_OPTIONS))
            except Exception:  # noqa: BLE001 -- a backend without the option: its default compilation
                compiled.append(lowered.compile())
        return compiled[0](key)
    return call


def create_train_state(config, rng, model, tx, image_size, init=None) -> TrainState:
    """Initialise params and BatchNorm statistics on a dummy batch of ``image_size`` (H, W) (with ``init``
    from :func:`make_init` when given: a :class:`~prjax.train.task.Task` compiles it once)."""
    init_rng, state_rng = jax.random.split(rng)
    variables = (init or make_init(config, model, image_size))(init_rng)
    state = TrainState.create(apply_fn=model.apply, params=variables["params"], tx=tx,
                              batch_stats=variables.get("batch_stats", {}), rng=state_rng)
    return state.with_ema_start(config.optim.get("ema_decay", 0.0))


class _Applied:
    """``model_lib.forward`` needs a module with ``apply``; the train state carries only its apply_fn."""

    def __init__(self, apply_fn):
        self.apply = apply_fn


def loss_and_grads(state: TrainState, batch, *, model_config, loss_config):
    """Loss, its terms, the updated BatchNorm statistics and d loss / d params on ``batch`` (train mode)."""
    def loss_fn(params):
        outputs, new_vars = model_lib.forward(
            _Applied(state.apply_fn), model_config, {"params": params, "batch_stats": state.batch_stats},
            batch["rgb"], batch["sparse"], train=True, mutable=["batch_stats"], prior_dense=batch.get("prior"),
            prior_spread=batch.get("spread"))
        if "flat_weight" in batch:     # loss.flat_spread: the final depth as the read-out pulls it to the prior
            outputs = dict(outputs, depth=batch["prior"] + batch["flat_weight"] * (outputs["depth"] - batch["prior"]))
        loss, terms = model_lib.compute_loss(outputs, batch["gt"], outputs.get("planes"), loss_config, model_config)
        return loss, (terms, new_vars.get("batch_stats", {}))

    (loss, (terms, batch_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    return loss, terms, batch_stats, grads


def train_step(state: TrainState, batch, *, model_config, loss_config, schedule, ema_decay: float = 0.0,
               axis_name: str | None = None):
    """One optimiser step on ``batch`` -> (new state, metrics dict of scalars).

    ``ema_decay`` > 0: the state's moving average moves towards the new variables,
    ``ema <- decay ema + (1 - decay) new`` (``optax.incremental_update``).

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
    if ema_decay:
        new_state = new_state.replace(ema=optax.incremental_update(
            {"params": new_state.params, "batch_stats": new_state.batch_stats}, state.ema, 1.0 - ema_decay))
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
                                batch["rgb"], batch["sparse"], prior_dense=batch.get("prior"),
                                prior_spread=batch.get("spread"))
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
        extra["planes"] = outputs["planes"]          # the plane depths, for the planes tile of the pictures
    return per_image, extra
