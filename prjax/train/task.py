"""The parallel machinery of training: :class:`Task` holds the model, the optimiser and the compiled steps
(``pmap`` or ``jit`` with shardings) for one config, places states and batches on the devices and fetches
results back; :func:`build_task` builds it once per (relevant config, steps per epoch, devices)."""
from __future__ import annotations

import functools

import jax
import ml_collections
import numpy as np
from flax import jax_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from prjax import model as model_lib
from prjax.data import OPTIONAL_KEYS
from prjax.train.steps import (TrainState, create_train_state, eval_step, make_init, make_optimizer, make_schedule,
                               train_step)

__all__ = ["AXIS", "Task", "build_task"]

AXIS = "batch"                     # pmap axis name / mesh axis name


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
        self._init = None                  # make_init's function, compiled on first use
        self.local_devices = jax.local_devices()
        self.num_local = jax.local_device_count()
        max_depth = float(config.eval_max_depth) or None
        tstep = functools.partial(train_step, model_config=config.model, loss_config=config.loss,
                                  schedule=self.schedule, ema_decay=float(config.optim.get("ema_decay", 0.0)))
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
        """A fresh state; the init function is compiled once per task (every run of the task reuses it)."""
        if self._init is None:
            self._init = make_init(self.config, self.model, (self.config.data.height, self.config.data.width))
        return create_train_state(self.config, rng, self.model, self.tx, None, init=self._init)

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
        arrays = {k: np.asarray(batch[k], np.float32) for k in ("rgb", "sparse", "gt") + OPTIONAL_KEYS if k in batch}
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
