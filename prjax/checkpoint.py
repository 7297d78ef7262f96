"""Checkpoints of a training run (orbax ``CheckpointManager``), resumable and crash-safe.

Layout of a work directory::

    workdir/config.json          the run's config (checked on resume)
    workdir/checkpoints/<step>/  the last ``keep`` checkpoints (periodic + epoch end)
    workdir/best/<step>/         the one checkpoint with the lowest validation RMSE

Each checkpoint holds two items:

* ``state`` -- ``flax.serialization.to_state_dict(TrainState)``: step, params,
  opt_state, batch_stats, rng, as host numpy arrays (one replica);
* ``data``  -- JSON: the training ``BatchIterator.state()`` (so a resumed run
  sees the same batches), the epoch, and the best validation RMSE so far.
  In a multi-process run orbax writes it from process 0; the state
  ``{"epoch", "position"}`` is the same on every process (all shards have
  the same number of batches per epoch), so each process restores it into
  its own shard's iterator. The work directory must be on a shared filesystem.

Saves are asynchronous (orbax writes in a background thread after copying the
arrays to host memory) and atomic: orbax writes to a temporary directory and
renames it when complete, so a run killed with SIGKILL leaves at most an
unfinished temporary directory, which is ignored (and cleaned up) on resume.
A checkpoint that is present but unreadable (corrupt files, wrong structure,
non-finite values) is skipped with a :class:`CheckpointWarning` and the
previous one is restored instead.
"""
from __future__ import annotations

import json
import logging
import math
import pathlib
import warnings

import jax
import numpy as np
import orbax.checkpoint as ocp

log = logging.getLogger("prjax.checkpoint")

CONFIG_FILE = "config.json"
# config.model fields that may differ between a checkpoint and the resuming run
# (they do not change the parameters or what the outputs mean).
COMPATIBLE_MODEL_FIELDS = ("dtype",)


class CheckpointWarning(UserWarning):
    """A checkpoint could not be restored and was skipped."""


class IncompatibleCheckpointError(ValueError):
    """The work directory holds a run with a different model config."""


def _warn(msg: str) -> None:
    log.warning(msg)
    warnings.warn(msg, CheckpointWarning, stacklevel=3)


def _manager(directory: pathlib.Path, *, max_to_keep: int, best: bool) -> ocp.CheckpointManager:
    opts = dict(
        max_to_keep=max_to_keep,
        create=True,
        cleanup_tmp_directories=True,
        enable_async_checkpointing=True,
    )
    if best:
        opts.update(best_fn=lambda m: float(m["rmse"]), best_mode="min",
                    keep_checkpoints_without_metrics=False)
    return ocp.CheckpointManager(directory, item_names=("state", "data"),
                                 options=ocp.CheckpointManagerOptions(**opts))


def _host_copy(tree):
    """A host numpy copy (never a view: the device buffers may be donated to the next step)."""
    return jax.tree.map(lambda x: np.array(x), tree)


def _check_like(restored, template, where: str) -> None:
    """Same tree structure, shapes and dtypes as ``template``; all floating values finite."""
    t_leaves, t_def = jax.tree.flatten(template)
    r_leaves, r_def = jax.tree.flatten(restored)
    if t_def != r_def:
        raise ValueError(f"{where}: tree structure differs from the model's")
    for t, r in zip(t_leaves, r_leaves):
        if np.shape(t) != np.shape(r):
            raise ValueError(f"{where}: array of shape {np.shape(r)}, expected {np.shape(t)}")
        r = np.asarray(r)
        if np.issubdtype(r.dtype, np.floating) and not np.isfinite(r).all():
            raise ValueError(f"{where}: non-finite values")


def _sync(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils  # noqa: PLC0415
        multihost_utils.sync_global_devices(name)


class Checkpoints:
    """The ``checkpoints/`` (last k) and ``best/`` (lowest val RMSE) managers of one run."""

    def __init__(self, workdir, keep: int = 3, primary: bool = True):
        self.workdir = pathlib.Path(workdir)
        self.primary = primary
        self.latest = _manager(self.workdir / "checkpoints", max_to_keep=max(1, int(keep)), best=False)
        self.best = _manager(self.workdir / "best", max_to_keep=1, best=True)

    # ------------------------------------------------------------------ save
    def save(self, step: int, state_dict, data: dict) -> None:
        """Asynchronously save ``state_dict`` (host numpy) and the JSON ``data`` at ``step``."""
        if step in self.latest.all_steps():
            return
        self.latest.save(int(step), args=ocp.args.Composite(
            state=ocp.args.StandardSave(_host_copy(state_dict)),
            data=ocp.args.JsonSave(dict(data))))

    def best_rmse(self) -> float:
        step = self.best.best_step()
        if step is None:
            return math.inf
        try:
            return float(self.best.metrics(step)["rmse"])
        except Exception:  # metrics file unreadable: any new result counts as better
            return math.inf

    def save_best(self, step: int, state_dict, data: dict, rmse: float) -> bool:
        """Save to ``best/`` if ``rmse`` beats the best so far; returns whether it did."""
        if not math.isfinite(rmse) or rmse >= self.best_rmse() or step in self.best.all_steps():
            return False
        self.best.save(int(step), args=ocp.args.Composite(
            state=ocp.args.StandardSave(_host_copy(state_dict)),
            data=ocp.args.JsonSave(dict(data))), metrics={"rmse": float(rmse)})
        return True

    # --------------------------------------------------------------- restore
    def latest_step(self):
        return self.latest.latest_step()

    def restore(self, template_state_dict, manager=None):
        """Restore the newest readable checkpoint -> ``(step, state_dict, data)`` or ``None``.

        Tries the steps newest first; one that fails to load or does not match
        ``template_state_dict`` (structure, shapes, finiteness) is skipped with
        a :class:`CheckpointWarning`.
        """
        mngr = self.latest if manager is None else manager
        mngr.reload()
        steps = sorted(mngr.all_steps(), reverse=True)
        for step in steps:
            where = f"checkpoint {mngr.directory}/{step}"
            try:
                r = mngr.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(),
                    data=ocp.args.JsonRestore()))
                state, data = r.state, r.data
                if not isinstance(data, dict):
                    raise ValueError(f"{where}: data item is not a JSON object")
                _check_like(state, template_state_dict, where)
            except Exception as e:  # noqa: BLE001 -- any failure means "try the previous one"
                moved = self._quarantine(mngr, step)
                _warn(f"{where} is unreadable ({type(e).__name__}: {str(e)[:300]}); "
                      f"falling back to the previous checkpoint (moved it to {moved})")
                continue
            return int(step), state, data
        return None

    def _quarantine(self, mngr, step: int) -> pathlib.Path:
        """Move an unreadable step out of the manager's directory (so it can be re-saved)."""
        src = pathlib.Path(str(mngr.directory)) / str(step)
        dst = self.workdir / "corrupt_checkpoints" / f"{src.parent.name}_{step}"
        if self.primary and src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            n = 0
            while dst.exists():
                n += 1
                dst = dst.with_name(f"{src.parent.name}_{step}.{n}")
            src.rename(dst)
        _sync("prjax_quarantine")
        mngr.reload()
        return dst

    # ------------------------------------------------------------ lifecycle
    def wait(self) -> None:
        self.latest.wait_until_finished()
        self.best.wait_until_finished()

    def close(self) -> None:
        for m in (self.latest, self.best):
            try:
                m.wait_until_finished()
            finally:
                m.close()


# ------------------------------------------------------------------ config file
def config_to_dict(config) -> dict:
    return json.loads(config.to_json_best_effort())


def save_config(workdir, config) -> pathlib.Path:
    p = pathlib.Path(workdir) / CONFIG_FILE
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(config_to_dict(config), indent=2, sort_keys=True))
    tmp.replace(p)
    return p


def load_config_dict(workdir) -> dict | None:
    p = pathlib.Path(workdir) / CONFIG_FILE
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(old: dict, new: dict) -> dict:
    """``{field: (old, new)}`` for every dotted field whose value differs."""
    a, b = _flatten(old), _flatten(new)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def check_resume_compatible(workdir, config) -> dict:
    """Raise :class:`IncompatibleCheckpointError` if ``workdir``'s saved model config differs.

    Returns the other (allowed) differences, e.g. a new learning rate or max_steps.
    """
    old = load_config_dict(workdir)
    if old is None:
        return {}
    diffs = config_differences(old, config_to_dict(config))
    model_diffs = {k: v for k, v in diffs.items()
                   if k.startswith("model.") and k[len("model."):] not in COMPATIBLE_MODEL_FIELDS}
    if model_diffs:
        lines = "\n".join(f"  {k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in model_diffs.items())
        raise IncompatibleCheckpointError(
            f"cannot resume from {workdir}: its checkpoints were trained with a different model "
            f"config:\n{lines}\nUse a new --workdir, or the same model settings.")
    return diffs
