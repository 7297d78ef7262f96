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

Where things are (a package, one file per job): :mod:`prjax.train.steps` (train state, optimiser,
schedule, the pure train / eval steps), :mod:`prjax.train.task` (:class:`Task`: the compiled steps and
device placement, :func:`build_task`), :mod:`prjax.train.setup` (how a run starts: data, work
directory, resume), :mod:`prjax.train.loop` (:class:`Run`, :func:`train_and_evaluate`),
:mod:`prjax.train.validation` (the validation pass), :mod:`prjax.train.logs` (JSONL logs and printed
lines), :mod:`prjax.train.plots` (plots and validation pictures), :mod:`prjax.train.distributed`
(``jax.distributed`` set-up). Every public name is importable from ``prjax.train``.
"""
from prjax.errors import ConfigError, DataError, Interrupted, NonFiniteLossError, OutputError
from prjax.train.distributed import (ENV_COORDINATOR, ENV_ENABLE, ENV_NUM_PROCESSES, ENV_PROCESS_ID,
                                     distributed_arguments, maybe_initialize_distributed)
from prjax.train.logs import JsonlWriter, Window, fmt_time, read_jsonl
from prjax.train.loop import MAX_STEPS_AHEAD, Run, train_and_evaluate
from prjax.train.plots import TRAIN_PLOT_KEYS, VAL_PLOT_KEYS, make_plots, save_val_pictures
from prjax.train.setup import RunSetup
from prjax.train.steps import (TRACE_COUNTS, VARIANTS_PR, VARIANTS_REGRESSION, TrainState, create_train_state,
                               eval_step, loss_and_grads, make_init, make_optimizer, make_schedule, train_step)
from prjax.train.task import AXIS, Task, build_task
from prjax.train.validation import evaluate, flat_val_record

__all__ = [
    "AXIS", "ENV_COORDINATOR", "ENV_ENABLE", "ENV_NUM_PROCESSES", "ENV_PROCESS_ID", "MAX_STEPS_AHEAD",
    "TRACE_COUNTS", "TRAIN_PLOT_KEYS", "VAL_PLOT_KEYS", "VARIANTS_PR", "VARIANTS_REGRESSION", "JsonlWriter", "Run",
    "RunSetup", "Task", "TrainState", "Window", "build_task", "create_train_state", "distributed_arguments",
    "eval_step", "evaluate", "flat_val_record", "fmt_time", "loss_and_grads", "make_init", "make_optimizer", "make_plots",
    "make_schedule", "maybe_initialize_distributed", "read_jsonl", "save_val_pictures", "train_and_evaluate",
    "train_step",
    # the errors a training raises, importable from here as before
    "ConfigError", "DataError", "Interrupted", "NonFiniteLossError", "OutputError",
]
