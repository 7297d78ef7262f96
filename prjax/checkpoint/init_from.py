"""``config.init_from``: the variables to fine-tune from (:func:`load_init_variables`), put in place in a new
network's initial variables (:func:`merge_variables`)."""
from __future__ import annotations

import copy

import jax

from prjax.checkpoint.inference import Checkpoint, load_checkpoint
from prjax.checkpoint.layout import load_config_dict, resolve_checkpoint
from prjax.checkpoint.schema import ADDED_MODEL_FIELDS, model_differences
from prjax.config import config_to_dict
from prjax.errors import CheckpointError, ConfigError


def load_init_variables(path, config) -> tuple[dict, Checkpoint, tuple]:
    """``config.init_from``: the parameters and BatchNorm statistics to fine-tune from -> (variables as host
    arrays, the :class:`Checkpoint` they came from, the :data:`ADDED_MODEL_FIELDS` this config switches on).
    ``path`` is a work directory (its best checkpoint, or its latest without best/), a step directory or a
    shipped model's name. The network must be the one ``config.model`` describes: a field that differs (other
    than :data:`COMPATIBLE_MODEL_FIELDS`) is one :class:`ConfigError` line naming it, except a part of
    :data:`ADDED_MODEL_FIELDS` the checkpoint lacks and the config adds (its parameters start from their
    initialisation, :func:`merge_variables`); shapes are checked too (:func:`check_tree`)."""
    step_dir, workdir, _ = resolve_checkpoint(path)
    saved = load_config_dict(workdir) if workdir is not None else None
    source, added = config, ()
    if saved is not None:
        diffs = model_differences({"model": saved.get("model", {})}, {"model": config_to_dict(config)["model"]})
        added = tuple(k for k, (a, b) in diffs.items() if k[len("model."):] in ADDED_MODEL_FIELDS and not a and b)
        diffs = {k: v for k, v in diffs.items() if k not in added}
        if diffs:
            lines = "; ".join(f"{k} is {a!r} there and {b!r} here" for k, (a, b) in diffs.items())
            raise ConfigError(f"init_from={path}: fine-tuning starts from that network, but {lines}; set the "
                              f"same value{'s' if len(diffs) > 1 else ''} (--config.{next(iter(diffs))}=...) or "
                              "train from scratch (init_from='')")
        if added:
            source = copy.deepcopy(config)
            for k in added:
                source.model[k[len("model."):]] = False
    try:
        ck = load_checkpoint(step_dir, source)
    except CheckpointError as e:
        raise ConfigError(f"init_from={path}: {e}") from e
    return jax.device_get(ck.variables), ck, added


def merge_variables(fresh, loaded):
    """``fresh`` (a network's initial variables) with every array of ``loaded`` put in its place (same path,
    same shape: :func:`check_tree` has checked the rest); arrays only ``fresh`` has keep their initial values
    (the parts :data:`ADDED_MODEL_FIELDS` add)."""
    if not isinstance(fresh, dict):
        return loaded
    out = dict(fresh)
    for k, v in loaded.items():
        if k not in fresh:
            raise CheckpointError(f"init_from: the checkpoint has a part {k!r} this network lacks")
        out[k] = merge_variables(fresh[k], v)
    return out
