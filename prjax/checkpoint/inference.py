"""Inference side: a path -> :class:`Checkpoint` (config, module, variables) checked against the network its
config describes (:func:`load_checkpoint`, :func:`load_for_inference`); the slim inference checkpoint."""
from __future__ import annotations

import dataclasses
import functools
import pathlib
from typing import Any, Sequence

import jax
import ml_collections
import numpy as np
import orbax.checkpoint as ocp

from prjax import model as model_lib
from prjax.checkpoint.integrity import check_tree, verify_checksum, with_checksum
from prjax.checkpoint.layout import CONFIG_FILE, load_config_dict, resolve_checkpoint, save_config
from prjax.checkpoint.reports import _cause, _quiet_failed_reads
from prjax.checkpoint.schema import COMPATIBLE_MODEL_FIELDS, MODEL_KEY, model_differences, model_settings
from prjax.config import (apply_overrides, check_inference_overrides, config_from_dict, config_to_dict,
                          load_config_file)
from prjax.errors import CheckpointError, OutputError
from prjax.paths import absolute


@dataclasses.dataclass
class Checkpoint:
    """A restored network: the step directory, its config, the module and its variables."""
    path: pathlib.Path
    workdir: pathlib.Path | None
    step: int
    config: Any
    model: Any
    variables: dict

    @property
    def name(self) -> str:
        return self.config.model.name

    @property
    def label(self) -> str:
        base = "PR-Net" if self.name == "prnet" else "direct regression"
        return f"{base} (step {self.step})"


def saved_model_settings(step_dir) -> dict | None:
    """The ``config.model`` a checkpoint was saved with (its data item), or None for checkpoints without it."""
    d = pathlib.Path(step_dir) / "data"
    if not d.is_dir():
        return None
    _quiet_failed_reads()
    try:
        data = ocp.Checkpointer(ocp.JsonCheckpointHandler()).restore(d)
    except Exception as e:  # noqa: BLE001 -- orbax raises many kinds; all mean "unreadable"
        raise CheckpointError(f"cannot read the data item of checkpoint {step_dir}: {type(e).__name__}: {e}") from e
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {step_dir}: its data item is not a JSON object")
    model = verify_checksum(data, f"checkpoint {step_dir}", json_item=True).get(MODEL_KEY)
    return model if isinstance(model, dict) else None


def save_inference_checkpoint(ck: "Checkpoint", out) -> pathlib.Path:
    """Write the network of ``ck`` as a slim work directory ``out`` (``config.json`` and
    ``checkpoints/<step>/`` holding only ``params``, ``batch_stats`` and ``step``: no optimiser state,
    a third of a training checkpoint), loadable by :func:`load_checkpoint` like any work directory."""
    out = absolute(out)
    step_dir = out / "checkpoints" / str(int(ck.step))
    if step_dir.exists():
        raise OutputError(f"{step_dir} exists already; choose a new folder (shipped weights are never overwritten)")
    save_config(out, ck.config)
    tree = {"params": jax.device_get(ck.variables["params"]), "step": np.int64(ck.step)}
    if "batch_stats" in ck.variables:
        tree["batch_stats"] = jax.device_get(ck.variables["batch_stats"])
    try:
        with ocp.StandardCheckpointer() as c:
            c.save(step_dir / "state", with_checksum(tree))
        ocp.Checkpointer(ocp.JsonCheckpointHandler()).save(
            step_dir / "data", with_checksum({MODEL_KEY: model_settings(ck.config)}, json_item=True))
    except Exception as e:  # noqa: BLE001 -- orbax raises many kinds
        raise OutputError(f"cannot write the checkpoint {step_dir}: {_cause(e)}") from e
    return out


def _restore_state(step_dir: pathlib.Path) -> dict:
    _quiet_failed_reads()
    try:
        state = ocp.StandardCheckpointer().restore(step_dir / "state")
    except Exception as e:  # noqa: BLE001 -- orbax raises many kinds; all mean "unreadable"
        raise CheckpointError(f"cannot read checkpoint {step_dir}: {type(e).__name__}: {str(e)[:300]}") from e
    if not isinstance(state, dict) or "params" not in state:
        raise CheckpointError(f"checkpoint {step_dir} holds no network parameters ('params')")
    return verify_checksum(state, f"checkpoint {step_dir}")


def abstract_variables(model, model_config, h: int = 32, w: int = 32):
    """Parameter and statistics shapes of ``model`` (no compilation: ``jax.eval_shape``)."""
    d = int(model_config.num_planes)
    args = (jax.ShapeDtypeStruct((1, h, w, 3), np.float32), jax.ShapeDtypeStruct((1, h, w, 1), np.float32),
            jax.ShapeDtypeStruct((1, d), np.float32))
    return jax.eval_shape(lambda *a: model.init(jax.random.PRNGKey(0), *a, train=False,
                                                **model_lib.init_extras(model_config, a[1])), *args)


@functools.lru_cache(maxsize=16)
def _abstract_variables_of(model_config: ml_collections.FrozenConfigDict):
    """:func:`abstract_variables` of the network ``model_config`` describes, traced once per process and config
    (loading several checkpoints of one network checks them against the same shapes)."""
    return abstract_variables(model_lib.build_model(model_config), model_config)


def load_checkpoint(path, config=None, which: str = "best") -> Checkpoint:
    """Restore a network for inference.

    Args:
      path: a training work directory, its ``checkpoints/`` or ``best/`` folder, or a step dir.
      config: an explicit config (ConfigDict) or None for the ``config.json`` saved by training.
        When both exist their model settings must agree (``model.dtype`` may differ), and so must the
        settings saved in the checkpoint itself (:func:`saved_model_settings`), with or without config.json.
      which: "best" (lowest validation RMSE, the default) or "latest" for a work directory.

    Raises:
      CheckpointError: no checkpoint, no config, a config that differs from the saved one, or
        parameters whose shapes do not fit the network the config describes.
    """
    step_dir, workdir, step = resolve_checkpoint(path, which)
    saved = load_config_dict(workdir) if workdir is not None else None
    if config is None and saved is None:
        raise CheckpointError(f"no config.json beside checkpoint {step_dir}; pass --config (the config it was "
                              "trained with)")
    if config is not None and saved is not None:
        diffs = model_differences({"model": saved.get("model", {})}, {"model": config_to_dict(config)["model"]})
        if diffs:
            lines = "; ".join(f"{k}: checkpoint {a!r} vs config {b!r}" for k, (a, b) in diffs.items())
            raise CheckpointError(f"--config does not match the config checkpoint {step_dir} was trained with "
                                  f"({workdir / CONFIG_FILE}): {lines}. Omit --config to use the saved one.")
    cfg = config if config is not None else config_from_dict(saved)
    trained = saved_model_settings(step_dir)
    if trained is not None:
        diffs = model_differences({"model": trained}, {"model": model_settings(cfg)})
        if diffs:
            source = "--config" if config is not None else str(workdir / CONFIG_FILE)
            lines = "; ".join(f"{k}={a!r} in the checkpoint, {b!r} in {source}" for k, (a, b) in diffs.items())
            raise CheckpointError(f"checkpoint {step_dir} was trained with other model settings than its config "
                                  f"describes: {lines}. Use the config it was trained with.")
    try:
        model = model_lib.build_model(cfg.model)
    except ValueError as e:
        raise CheckpointError(f"bad model config for {step_dir}: {e}") from e
    state = _restore_state(step_dir)
    trained = state.get("ema") or state   # a run with optim.ema_decay: its moving average is the trained network
    variables = {"params": trained["params"]}
    if trained.get("batch_stats"):
        variables["batch_stats"] = trained["batch_stats"]
    m = cfg.model
    hint = (f" The config describes model.name={m.name!r}, num_planes={m.num_planes}, "
            f"guided_filter={m.guided_filter}; use the config the checkpoint was trained with "
            "(omit --config to use the run's config.json).")
    check_tree(variables, dict(_abstract_variables_of(ml_collections.FrozenConfigDict(m))), f"checkpoint {step_dir}",
               hint)
    if step < 0 and "step" in state:
        step = int(np.asarray(state["step"]))
    variables = jax.tree.map(jax.numpy.asarray, variables)
    return Checkpoint(path=step_dir, workdir=workdir, step=int(step), config=cfg, model=model, variables=variables)


def load_for_inference(checkpoint, config_path=None, overrides: Sequence[str] = (),
                       which: str = "best") -> Checkpoint:
    """:func:`load_checkpoint` with the command-line config: ``--config FILE`` plus ``--config.x=v``
    overrides, or else the run's saved config plus overrides.

    Without ``--config`` the overrides change the saved config; they may not change the model
    (``model.*`` other than :data:`COMPATIBLE_MODEL_FIELDS`), which the checkpoint fixes.
    """
    if config_path:
        return load_checkpoint(checkpoint, apply_overrides(load_config_file(absolute(config_path)), overrides),
                               which)
    check_inference_overrides(overrides, COMPATIBLE_MODEL_FIELDS)
    ck = load_checkpoint(checkpoint, None, which)
    if overrides:
        apply_overrides(ck.config, overrides)
        ck.model = model_lib.build_model(ck.config.model)
    return ck
