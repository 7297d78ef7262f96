"""The model settings a checkpoint was trained with: the copy in its data item (:func:`model_settings`), which
``model.*`` differences change the network (:func:`model_differences`), what a resumed run may change."""
from __future__ import annotations

from prjax.checkpoint.layout import load_config_dict
from prjax.config import config_from_dict, config_to_dict, flatten_dict
from prjax.errors import IncompatibleCheckpointError

# config.model fields that may differ between a checkpoint and the resuming run or the
# evaluating config (they do not change the parameters or what the outputs mean).
COMPATIBLE_MODEL_FIELDS = ("dtype", "prior_fill", "inference_max_side", "inference_scales", "inference_flat_spread")
# Model fields that add a part to a network: config.init_from may start a network with it from one without
# it (the new part's parameters start from their initialisation; checkpoint.load_init_variables).
ADDED_MODEL_FIELDS = ("prior_gate", "gate_spread")
# Fields a resumed run may not change: the saved data-iterator position counts batches of this
# size in the order this seed draws (other changes are allowed and recorded with their step).
RESUME_FIXED_FIELDS = ("batch_size", "seed")


MODEL_KEY = "model"       # the data item's copy of config.model


def model_settings(config) -> dict:
    """``config.model`` as saved in every checkpoint's data item (:data:`MODEL_KEY`)."""
    return config_to_dict(config)["model"]


def read_model(d: dict) -> dict:
    """The ``model`` part of a saved config dict ``d`` read through the schema
    (:func:`prjax.config.config_from_dict`): a field added to prjax after ``d`` was saved has its default."""
    return model_settings(config_from_dict({"model": d.get("model", {})}))


def config_differences(old: dict, new: dict) -> dict:
    """``{field: (old, new)}`` for every dotted field whose value differs."""
    a, b = flatten_dict(old), flatten_dict(new)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def model_differences(old: dict, new: dict) -> dict:
    """The ``model.*`` differences that change the network (all but :data:`COMPATIBLE_MODEL_FIELDS`). Both sides
    are read through the schema first (:func:`prjax.config.config_from_dict`), so a field added to prjax
    after a checkpoint was saved counts with its default, not as a difference."""
    return {k: v for k, v in config_differences({"model": read_model(old)}, {"model": read_model(new)}).items()
            if k.startswith("model.") and k[len("model."):] not in COMPATIBLE_MODEL_FIELDS}


def check_resume_compatible(workdir, config) -> dict:
    """Raise :class:`IncompatibleCheckpointError` if ``workdir``'s saved model config differs.

    Returns the other (allowed) differences, e.g. a new learning rate or max_steps.
    """
    old = load_config_dict(workdir)
    if old is None:
        return {}
    new = config_to_dict(config)
    model_diffs = model_differences(old, new)
    if model_diffs:
        lines = "\n".join(f"  {k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in model_diffs.items())
        raise IncompatibleCheckpointError(
            f"cannot resume from {workdir}: its checkpoints were trained with a different model "
            f"config:\n{lines}\nUse a new --workdir, or the same model settings.")
    # read through the schema, as model_differences does: a field added after the run counts with its default
    saved = config_to_dict(config_from_dict(old))
    diffs = config_differences(saved, new)
    fixed = {k: v for k, v in diffs.items() if k in RESUME_FIXED_FIELDS}
    if fixed:
        lines = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in fixed.items())
        raise IncompatibleCheckpointError(
            f"cannot resume {workdir} with {lines}: the saved data position depends on "
            f"{' and '.join(RESUME_FIXED_FIELDS)}. Use a new --workdir, or the run's values.")
    was = float(saved["optim"]["ema_decay"])      # 0 for a run from before the average
    if bool(was) != bool(new["optim"]["ema_decay"]):
        raise IncompatibleCheckpointError(
            f"cannot resume {workdir} with optim.ema_decay {was!r} -> {new['optim']['ema_decay']!r}: its checkpoints "
            f"{'hold' if was else 'do not hold'} a moving average of the parameters. Use a new --workdir (with "
            "--config.init_from to start from this run), or a decay that is "
            f"{'> 0' if was else '0'}.")
    return diffs
