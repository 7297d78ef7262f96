"""Work directories and checkpoints: saving and resuming a run, loading a trained network.

Everything about the files of a run lives here (docs/design.md). Layout of a work directory::

    workdir/config.json          the run's config (checked on resume, used to rebuild the network)
    workdir/config_changes.jsonl the fields a resumed run changed, with the step it resumed from
    workdir/checkpoints/<step>/  the last ``keep`` checkpoints (every checkpoint_every_steps, or epoch ends)
    workdir/best/<step>/         the one checkpoint with the lowest validation RMSE
    workdir/train.lock           held by the running training (:class:`WorkdirLock`; names its process)

Each checkpoint holds two items:

* ``state`` -- ``flax.serialization.to_state_dict(TrainState)``: step, params,
  opt_state, batch_stats, rng and ema (``{}``, or with ``optim.ema_decay`` the moving average's params and
  batch_stats, which :func:`load_checkpoint` then loads), as host numpy arrays (one replica);
* ``data``  -- JSON: the training ``BatchIterator.state()`` (so a resumed run
  sees the same batches), the epoch, the best validation RMSE so far, and
  ``model``: the run's ``config.model`` (:func:`model_settings`). The settings
  that do not show in the array shapes (plane setup, depth range, guided-filter
  radius and eps, ...) thus travel with every checkpoint, also one copied away
  from its ``config.json``; :func:`load_checkpoint` refuses a config that
  disagrees with them. Slim inference checkpoints carry the same ``data`` item
  (``model`` only); checkpoints saved before it existed load unchecked.
  In a multi-process run orbax writes it from process 0; the state
  ``{"epoch", "position"}`` is the same on every process (all shards have
  the same number of batches per epoch), so each process restores it into
  its own shard's iterator. The work directory must be on a shared filesystem.

Training side (:class:`Checkpoints`): saves are asynchronous (orbax writes in a
background thread after copying the arrays to host memory) and atomic: orbax
writes to a temporary directory and renames it when complete, so a run killed
with SIGKILL leaves at most an unfinished temporary directory, which is ignored
(and cleaned up) on resume. A checkpoint that is present but unreadable (corrupt
files, wrong structure, non-finite values) is skipped with a
:class:`CheckpointWarning` and the previous one is restored instead. A save that
fails (disk full, permission denied, a path problem) raises one
:class:`~prjax.errors.CheckpointSaveError` naming the work directory, the cause
and the last good checkpoint, which stays as it was; orbax's own reports of the
failure (hundreds of traceback lines from its threads) go to the debug log.

Inference side (:func:`load_checkpoint`): a work directory, its ``checkpoints/`` or
``best/`` folder, or one step directory -> a :class:`Checkpoint` with the config,
the Flax module and its variables, checked against the network the config describes.

One module per job (docs/design.md); every public name is importable from ``prjax.checkpoint``:

* :mod:`~prjax.checkpoint.layout`    -- the files of a work directory, config.json, step folders, shipped models;
* :mod:`~prjax.checkpoint.lock`      -- :class:`WorkdirLock`, one training per work directory; :func:`folder_lock`,
  one writer per output folder (predict's ``--out``);
* :mod:`~prjax.checkpoint.integrity` -- :func:`check_tree`, the SHA-256 checksums;
* :mod:`~prjax.checkpoint.schema`    -- the model settings of a checkpoint, :func:`model_differences`,
  what a resumed run may change;
* :mod:`~prjax.checkpoint.reports`   -- :class:`CheckpointWarning`, orbax's noise and failure reports;
* :mod:`~prjax.checkpoint.training`  -- :class:`Checkpoints` (saving and resuming a run);
* :mod:`~prjax.checkpoint.inference` -- :class:`Checkpoint`, :func:`load_checkpoint`, :func:`load_for_inference`;
* :mod:`~prjax.checkpoint.init_from` -- ``config.init_from``: :func:`load_init_variables`, :func:`merge_variables`.

A submodule imports its siblings, never this package (no import runs back up).
"""
from prjax.checkpoint.inference import (Checkpoint, abstract_variables, load_checkpoint, load_for_inference,
                                       save_inference_checkpoint, saved_model_settings)
from prjax.checkpoint.init_from import load_init_variables, merge_variables
from prjax.checkpoint.integrity import CHECKSUM_KEY, check_tree, tree_checksum, verify_checksum, with_checksum
from prjax.checkpoint.layout import (CONFIG_CHANGES_FILE, CONFIG_FILE, PRETRAINED_DIR, STEP_FOLDERS, finished_steps,
                                    is_shipped, load_config_dict, pretrained_names, record_config_changes,
                                    resolve_checkpoint, save_config)
from prjax.checkpoint.lock import LOCK_FILE, WorkdirLock, folder_lock
from prjax.checkpoint.reports import CheckpointWarning
from prjax.checkpoint.schema import (ADDED_MODEL_FIELDS, COMPATIBLE_MODEL_FIELDS, MODEL_KEY, RESUME_FIXED_FIELDS,
                                    check_resume_compatible, config_differences, model_differences, model_settings)
from prjax.checkpoint.training import Checkpoints
from prjax.errors import CheckpointError, CheckpointSaveError, ConfigError, IncompatibleCheckpointError

__all__ = [
    # layout
    "CONFIG_FILE", "CONFIG_CHANGES_FILE", "PRETRAINED_DIR", "STEP_FOLDERS", "finished_steps", "is_shipped",
    "load_config_dict", "pretrained_names", "record_config_changes", "resolve_checkpoint", "save_config",
    # lock
    "LOCK_FILE", "WorkdirLock", "folder_lock",
    # integrity
    "CHECKSUM_KEY", "check_tree", "tree_checksum", "verify_checksum", "with_checksum",
    # schema
    "ADDED_MODEL_FIELDS", "COMPATIBLE_MODEL_FIELDS", "MODEL_KEY", "RESUME_FIXED_FIELDS", "check_resume_compatible",
    "config_differences", "model_differences", "model_settings",
    # reports, training, inference, init_from
    "CheckpointWarning", "Checkpoints", "Checkpoint", "abstract_variables", "load_checkpoint", "load_for_inference",
    "save_inference_checkpoint", "saved_model_settings", "load_init_variables", "merge_variables",
    # the errors raised here, importable from here as before
    "CheckpointError", "CheckpointSaveError", "ConfigError", "IncompatibleCheckpointError",
]
