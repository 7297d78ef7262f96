"""Work directories and checkpoints: saving and resuming a run, loading a trained network.

Everything about the files of a run lives here (docs/design.md). Layout of a work directory::

    workdir/config.json          the run's config (checked on resume, used to rebuild the network)
    workdir/config_changes.jsonl the fields a resumed run changed, with the step it resumed from
    workdir/checkpoints/<step>/  the last ``keep`` checkpoints (periodic + epoch end)
    workdir/best/<step>/         the one checkpoint with the lowest validation RMSE
    workdir/train.lock           held by the running training (:class:`WorkdirLock`; names its process)

Each checkpoint holds two items:

* ``state`` -- ``flax.serialization.to_state_dict(TrainState)``: step, params,
  opt_state, batch_stats, rng, as host numpy arrays (one replica);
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
"""
from __future__ import annotations

import copy
import dataclasses
import errno
import hashlib
import json
import logging
import math
import os
import pathlib
import re
import socket
import sys
import time
import warnings
from typing import Any, Sequence

import jax
import numpy as np
import orbax.checkpoint as ocp
from jax.experimental import multihost_utils

from prjax import model as model_lib
from prjax.config import (apply_overrides, check_inference_overrides, config_from_dict, config_to_dict, flatten_dict,
                          load_config_file)
from prjax.errors import (CheckpointError, CheckpointSaveError, ConfigError, IncompatibleCheckpointError, OutputError,
                          PRJaxWarning, WorkdirBusyError)
from prjax.paths import absolute, not_found, write_text_atomic

log = logging.getLogger("prjax.checkpoint")

CONFIG_FILE = "config.json"
STEP_FOLDERS = ("checkpoints", "best")
# Shipped weights (pretrained/<name>/: config.json + checkpoints/<step>/ with params and batch_stats only):
# ``--checkpoint pretrained/indoor`` or just ``--checkpoint indoor`` finds them from any directory.


def _pretrained_dir() -> pathlib.Path:
    """Where the shipped models are: the package data ``prjax/pretrained/`` of a regular install or wheel
    (pyproject.toml maps the repository's ``pretrained/`` there), else ``<repository>/pretrained/`` when prjax
    runs from its source tree (a checkout or an editable install)."""
    package = pathlib.Path(__file__).resolve().parent
    installed, source = package / "pretrained", package.parent / "pretrained"
    if installed.is_dir() or not (package.parent / "pyproject.toml").is_file():
        return installed
    return source


PRETRAINED_DIR = _pretrained_dir()
# config.model fields that may differ between a checkpoint and the resuming run or the
# evaluating config (they do not change the parameters or what the outputs mean).
COMPATIBLE_MODEL_FIELDS = ("dtype", "prior_fill", "inference_max_side")
# Model fields that add a part to a network: config.init_from may start a network with it from one without
# it (the new part's parameters start from their initialisation; checkpoint.load_init_variables).
ADDED_MODEL_FIELDS = ("prior_gate",)
# Fields a resumed run may not change: the saved data-iterator position counts batches of this
# size in the order this seed draws (other changes are allowed and recorded with their step).
RESUME_FIXED_FIELDS = ("batch_size", "seed")
CONFIG_CHANGES_FILE = "config_changes.jsonl"


class CheckpointWarning(PRJaxWarning):
    """A checkpoint could not be restored and was skipped."""


def _warn(msg: str) -> None:
    """One warning per skipped checkpoint (the command lines print it as one line: prjax.cli)."""
    log.debug(msg)
    warnings.warn(msg, CheckpointWarning, stacklevel=3)


def _closed_loop_filter(previous):
    def hook(unraisable):
        e = unraisable.exc_value
        if isinstance(e, RuntimeError) and str(e) == "Event loop is closed":
            log.debug("dropped an orbax/tensorstore report after a failed read: %r", e)
            return
        previous(unraisable)
    hook.prjax_closed_loop_filter = True
    return hook


def _quiet_failed_reads() -> None:
    """After a failed read, tensorstore callbacks still pending post to the asyncio loop orbax already
    closed; Python reports each as an unraisable ``RuntimeError: Event loop is closed`` traceback
    (hundreds while a resume skips checkpoints). Those reports are noise; drop only them."""
    if not getattr(sys.unraisablehook, "prjax_closed_loop_filter", False):
        sys.unraisablehook = _closed_loop_filter(sys.unraisablehook)


# ============================================================================ one training per work directory
LOCK_FILE = "train.lock"


class WorkdirLock:
    """An exclusive lock on a work directory, held by the training that writes it (process 0 of a run).

    ``fcntl.flock`` on ``workdir/train.lock``: the kernel releases it when the holder exits in any way
    (``kill -9`` included), so a lock left behind by a dead process never blocks a later run. The holder
    writes its pid, host, start time and command line into the file; a second training is refused with a
    :class:`~prjax.errors.WorkdirBusyError` naming them. On a filesystem without locks (or without
    ``fcntl``) the run goes on unlocked, with a warning.
    """

    def __init__(self, workdir):
        self.path = absolute(workdir) / LOCK_FILE
        self._fd: int | None = None

    def holder(self) -> str:
        """The holder as written in the lock file ('another process' when unreadable)."""
        try:
            h = json.loads(self.path.read_text())
            return f"pid {h['pid']} on {h['host']}, started {h['started']}: {h['command']}"
        except (OSError, ValueError, KeyError, TypeError):
            return "another process"

    def acquire(self) -> "WorkdirLock":
        try:
            import fcntl  # noqa: PLC0415 -- POSIX only
        except ImportError:
            _warn_unlocked(self.path, "no fcntl on this platform")
            return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise OutputError(f"cannot create the lock file {self.path} in the work directory: {e}") from e
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise WorkdirBusyError(
                    f"the work directory {self.path.parent} is in use by another training ({self.holder()}); "
                    "wait for it to finish or stop it, or use another --workdir") from None
            _warn_unlocked(self.path, str(e))
            return self
        self._fd = fd
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": " ".join(sys.argv)[:300]}
        try:
            os.ftruncate(fd, 0)
            os.write(fd, (json.dumps(info) + "\n").encode())
        except OSError as e:
            log.debug("cannot write the holder into %s: %s", self.path, e)
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        import fcntl  # noqa: PLC0415

        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)            # no stale holder text once the run is over
            fcntl.flock(fd, fcntl.LOCK_UN)
        except OSError as e:
            log.debug("releasing %s: %s", self.path, e)
        finally:
            os.close(fd)


def _warn_unlocked(path, why: str) -> None:
    warnings.warn(f"cannot lock {path} ({why}): a second training in this work directory would not be refused",
                  PRJaxWarning, stacklevel=3)


# ============================================================================ checks
def _path_str(path) -> str:
    return "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)


def check_tree(got, expected, where: str, hint: str = "") -> None:
    """Raise :class:`CheckpointError` unless ``got`` has the arrays of ``expected`` (same paths and shapes)
    and every floating value is finite. ``expected`` may hold ``jax.ShapeDtypeStruct`` leaves."""
    exp = {_path_str(p): tuple(np.shape(x)) for p, x in jax.tree_util.tree_leaves_with_path(expected)}
    have = {_path_str(p): x for p, x in jax.tree_util.tree_leaves_with_path(got)}
    missing, extra = sorted(set(exp) - set(have)), sorted(set(have) - set(exp))
    if missing or extra:
        raise CheckpointError(f"{where} does not fit the network: "
                              + (f"missing {missing[:4]}{' ...' if len(missing) > 4 else ''}; " if missing else "")
                              + (f"unexpected {extra[:4]}{' ...' if len(extra) > 4 else ''}." if extra else "")
                              + hint)
    bad = [(k, tuple(np.shape(have[k])), exp[k]) for k in sorted(exp) if tuple(np.shape(have[k])) != exp[k]]
    if bad:
        k, g, e = bad[0]
        raise CheckpointError(f"{where} does not fit the network: {k} has shape {g} in the checkpoint, "
                              f"the network expects {e} ({len(bad)} mismatching arrays)." + hint)
    for k, x in have.items():
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            raise CheckpointError(f"{where}: {k} holds non-finite values")


# ============================================================================ integrity
CHECKSUM_KEY = "sha256"    # a leaf of every saved state tree: the SHA-256 of all the other leaves


def tree_checksum(tree) -> np.ndarray:
    """SHA-256 (32 uint8) of a tree's leaves in path order: path, dtype, shape and bytes of each
    (the :data:`CHECKSUM_KEY` leaf itself excluded)."""
    h = hashlib.sha256()
    leaves = sorted((_path_str(p), x) for p, x in jax.tree_util.tree_leaves_with_path(tree))
    for path, x in leaves:
        if path == CHECKSUM_KEY:
            continue
        a = np.ascontiguousarray(np.asarray(x))
        h.update(f"{path}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), np.uint8).copy()


def _json_checksum(data: dict) -> str:
    rest = {k: v for k, v in data.items() if k != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


def with_checksum(tree: dict, json_item: bool = False) -> dict:
    """``tree`` plus its SHA-256 under :data:`CHECKSUM_KEY`, written at save time: of the arrays
    (:func:`tree_checksum`) of a state tree, or (``json_item``) of the JSON text of a data item."""
    return {**tree, CHECKSUM_KEY: _json_checksum(tree) if json_item else tree_checksum(tree)}


def verify_checksum(tree: dict, where: str, json_item: bool = False) -> dict:
    """``tree`` without its checksum; :class:`CheckpointError` when it does not match the contents (a bit
    flip, a truncated or partly overwritten file). Trees saved before prjax wrote checksums pass unchecked."""
    tree = dict(tree)
    saved = tree.pop(CHECKSUM_KEY, None)
    if saved is None:
        return tree
    ok = (saved == _json_checksum(tree) if json_item
          else np.array_equal(np.asarray(saved, np.uint8).ravel(), tree_checksum(tree)))
    if not ok:
        raise CheckpointError(f"{where} is corrupt: its {'data item' if json_item else 'arrays'} do not match "
                              "the SHA-256 checksum written when it was saved")
    return tree


# ============================================================================ saving errors
class _OrbaxErrorFilter(logging.Filter):
    """Moves orbax's error reports (a traceback per thread of a failed save) from the console to the debug
    log and remembers the first message; the failure itself reaches the caller as one exception."""

    def __init__(self):
        super().__init__()
        self.first: str | None = None

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.ERROR and f"{os.sep}orbax{os.sep}" in record.pathname:
            if self.first is None:
                self.first = record.getMessage()
            log.debug("orbax: %s", record.getMessage(), exc_info=record.exc_info)
            return False
        return True


def _cause(e: BaseException) -> str:
    """The most telling exception in ``e``'s chain: the innermost OSError, else the innermost one."""
    chain, seen = [], set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        chain.append(e)
        e = e.__cause__ or e.__context__
    pick = next((x for x in reversed(chain) if isinstance(x, OSError)), chain[-1])
    return f"{type(pick).__name__}: {' '.join(str(pick).split())}"     # in full, on one line


def finished_steps(folder) -> list[int]:
    """Steps of the complete checkpoints in ``folder`` (``<step>/state`` exists; orbax's temporary
    directories of unfinished saves are not steps)."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        return []
    return sorted(int(c.name) for c in d.iterdir() if c.name.isdigit() and (c / "state").is_dir())


# ============================================================================ training side
def _manager(directory: pathlib.Path, *, max_to_keep: int, best: bool) -> ocp.CheckpointManager:
    opts = dict(max_to_keep=max_to_keep, create=True, cleanup_tmp_directories=True,
                enable_async_checkpointing=True)
    if best:
        opts.update(best_fn=lambda m: float(m["rmse"]), best_mode="min", keep_checkpoints_without_metrics=False)
    return ocp.CheckpointManager(directory, item_names=("state", "data"),
                                 options=ocp.CheckpointManagerOptions(**opts))


def _host_copy(tree):
    """A host numpy copy (never a view: the device buffers may be donated to the next step)."""
    return jax.tree.map(lambda x: np.array(x), tree)


def _sync(name: str) -> None:
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


class Checkpoints:
    """The ``checkpoints/`` (last k) and ``best/`` (lowest val RMSE) managers of one run."""

    def __init__(self, workdir, keep: int = 3, primary: bool = True):
        self.workdir = absolute(workdir)
        self.primary = primary
        self._filter = _OrbaxErrorFilter()
        logging.getLogger("absl").addFilter(self._filter)
        self._pending: list[tuple[str, int]] = []    # (folder, step) of saves that may still fail
        _quiet_failed_reads()            # a failed write leaves tensorstore reports, as a failed read does
        try:
            self.latest = _manager(self.workdir / "checkpoints", max_to_keep=max(1, int(keep)), best=False)
            self.best = _manager(self.workdir / "best", max_to_keep=1, best=True)
        except Exception as e:
            logging.getLogger("absl").removeFilter(self._filter)
            raise self._error(e, "open the checkpoint folders") from e

    # ------------------------------------------------------------------ errors
    def _error(self, e: BaseException, what: str) -> CheckpointSaveError:
        good = finished_steps(self.workdir / "checkpoints")
        last = f"step {good[-1]} in {self.workdir / 'checkpoints'}" if good else "none"
        cause = _cause(e)
        first = self._filter.first
        if first:           # orbax's thread report, without its "[process=0][thread=...] ... raised an exception: "
            first = re.sub(r"^(\[[^\]]*\])+\s*[^:]*raised an exception:\s*", "", first)
            if first not in cause and cause.split(": ", 1)[-1] not in first:
                cause += f" (orbax: {first})"
        return CheckpointSaveError(f"cannot {what} in the work directory {self.workdir}: {cause}. The run stopped; "
                                   f"the last good checkpoint is {last}.")

    def _unfinished(self) -> list[int]:
        """The steps asked to be saved that are not complete on disk (the ones a failure really lost)."""
        done = {folder: set(finished_steps(self.workdir / folder)) for folder in STEP_FOLDERS}
        return sorted({step for folder, step in self._pending if step not in done[folder]})

    def _guard(self, what: str, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except CheckpointSaveError:
            raise
        except Exception as e:  # noqa: BLE001 -- orbax raises many kinds; all mean "this save failed"
            steps = ", ".join(map(str, self._unfinished())) or "?"
            raise self._error(e, f"{what} (step(s) {steps})") from e

    # ------------------------------------------------------------------ save
    def save(self, step: int, state_dict, data: dict) -> None:
        """Asynchronously save ``state_dict`` (host numpy) and the JSON ``data`` at ``step``."""
        if step in self.latest.all_steps():
            return
        self._pending.append(("checkpoints", int(step)))
        self._guard("save a checkpoint", self.latest.save, int(step), args=ocp.args.Composite(
            state=ocp.args.StandardSave(with_checksum(_host_copy(state_dict))),
            data=ocp.args.JsonSave(with_checksum(dict(data), json_item=True))))

    def best_rmse(self) -> float:
        step = self.best.best_step()
        if step is None:
            return math.inf
        try:
            return float(self.best.metrics(step)["rmse"])
        except Exception:  # noqa: BLE001 -- metrics file unreadable: any new result counts as better
            return math.inf

    def save_best(self, step: int, state_dict, data: dict, rmse: float) -> bool:
        """Save to ``best/`` if ``rmse`` beats the best so far; returns whether it did."""
        if not math.isfinite(rmse) or rmse >= self.best_rmse() or step in self.best.all_steps():
            return False
        self._pending.append(("best", int(step)))
        self._guard("save the best checkpoint", self.best.save, int(step), args=ocp.args.Composite(
            state=ocp.args.StandardSave(with_checksum(_host_copy(state_dict))),
            data=ocp.args.JsonSave(with_checksum(dict(data), json_item=True))),
            metrics={"rmse": float(rmse)})
        return True

    def check(self) -> None:
        """Raise :class:`CheckpointSaveError` if an asynchronous save has failed (does not wait)."""
        self._guard("save a checkpoint", self.latest.check_for_errors)
        self._guard("save the best checkpoint", self.best.check_for_errors)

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
        _quiet_failed_reads()
        mngr.reload()
        for step in sorted(mngr.all_steps(), reverse=True):
            where = f"checkpoint {mngr.directory}/{step}"
            try:
                r = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                               data=ocp.args.JsonRestore()))
                if not isinstance(r.data, dict):
                    raise ValueError(f"{where}: data item is not a JSON object")
                state = verify_checksum(r.state, where)
                data = verify_checksum(r.data, where, json_item=True)
                check_tree(state, template_state_dict, where)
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
        """Wait for the asynchronous saves; raise :class:`CheckpointSaveError` if one failed."""
        self._guard("save a checkpoint", self.latest.wait_until_finished)
        self._guard("save the best checkpoint", self.best.wait_until_finished)
        self._pending.clear()

    def close(self, quiet: bool = False) -> None:
        """Wait for the saves and release the managers; ``quiet`` (while another error propagates) logs a
        failed save instead of raising it."""
        try:
            try:
                self.wait()
            except CheckpointSaveError as e:
                if not quiet:
                    raise
                log.debug("while closing: %s", e)
            finally:
                for m in (self.latest, self.best):
                    try:
                        m.close()
                    except Exception as e:  # noqa: BLE001 -- the failure was reported by wait()
                        log.debug("closing %s: %s", m.directory, e)
        finally:
            logging.getLogger("absl").removeFilter(self._filter)


# ============================================================================ config file
def save_config(workdir, config) -> pathlib.Path:
    p = absolute(workdir) / CONFIG_FILE
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(p, json.dumps(config_to_dict(config), indent=2, sort_keys=True))
    except OSError as e:
        raise OutputError(f"cannot write {p} in the work directory: {e}") from e
    return p


def load_config_dict(workdir) -> dict | None:
    p = absolute(workdir) / CONFIG_FILE
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"cannot read the run's config {p}: {e}") from e


def config_differences(old: dict, new: dict) -> dict:
    """``{field: (old, new)}`` for every dotted field whose value differs."""
    a, b = flatten_dict(old), flatten_dict(new)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def model_differences(old: dict, new: dict) -> dict:
    """The ``model.*`` differences that change the network (all but :data:`COMPATIBLE_MODEL_FIELDS`). Both sides
    are read through the schema first (:func:`prjax.config.config_from_dict`), so a field added to prjax
    after a checkpoint was saved counts with its default, not as a difference."""
    def schema(d):
        return {"model": config_to_dict(config_from_dict({"model": d.get("model", {})}))["model"]}
    return {k: v for k, v in config_differences(schema(old), schema(new)).items()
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
    diffs = config_differences(old, new)
    fixed = {k: v for k, v in diffs.items() if k in RESUME_FIXED_FIELDS}
    if fixed:
        lines = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in fixed.items())
        raise IncompatibleCheckpointError(
            f"cannot resume {workdir} with {lines}: the saved data position depends on "
            f"{' and '.join(RESUME_FIXED_FIELDS)}. Use a new --workdir, or the run's values.")
    return diffs


def record_config_changes(workdir, step: int, diffs: dict) -> pathlib.Path:
    """Append ``{"step", "changes": {field: [old, new]}}`` to the work directory's
    ``config_changes.jsonl`` (config.json then holds the newest values; this file says from when)."""
    p = absolute(workdir) / CONFIG_CHANGES_FILE
    try:
        with open(p, "a") as f:
            f.write(json.dumps({"step": int(step), "changes": {k: list(v) for k, v in diffs.items()}}) + "\n")
    except OSError as e:
        raise OutputError(f"cannot write {p} in the work directory: {e}") from e
    return p


# ============================================================================ inference side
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


def resolve_checkpoint(path, which: str = "best") -> tuple[pathlib.Path, pathlib.Path | None, int]:
    """(step directory, work directory or None, step) of a workdir / checkpoints dir / step dir."""
    if which not in ("best", "latest"):
        raise CheckpointError(f"--which must be 'best' or 'latest', got {which!r}")
    p = absolute(path)
    if not p.exists():
        shipped = _shipped(path)
        if shipped is None:
            raise CheckpointError(not_found(p, "checkpoint") + (
                f" (shipped models: {', '.join(pretrained_names())})" if pretrained_names() else ""))
        p = shipped

    def workdir_of(wd):
        return wd if (wd / CONFIG_FILE).is_file() else None

    if p.is_dir() and (p / "state").is_dir():
        return p, workdir_of(p.parent.parent), (int(p.name) if p.name.isdigit() else -1)
    if p.is_dir() and p.name in STEP_FOLDERS and finished_steps(p):
        s = finished_steps(p)[-1]
        return p / str(s), workdir_of(p.parent), s
    if p.is_dir() and any((p / sub).is_dir() for sub in STEP_FOLDERS):
        for sub in (STEP_FOLDERS[::-1] if which == "best" else STEP_FOLDERS):
            steps = finished_steps(p / sub)
            if steps:
                return p / sub / str(steps[-1]), workdir_of(p), steps[-1]
        raise CheckpointError(f"no finished checkpoint in {p}/checkpoints or {p}/best (was the run killed "
                              "before its first save?)")
    raise CheckpointError(f"{p} is not a prjax checkpoint: expected a training work directory (with "
                          "checkpoints/ and config.json), its checkpoints/ folder or a step directory "
                          "checkpoints/<step>/")


def pretrained_names() -> list[str]:
    """The names of the shipped models (the folders of :data:`PRETRAINED_DIR` with a config.json)."""
    if not PRETRAINED_DIR.is_dir():
        return []
    return sorted(d.name for d in PRETRAINED_DIR.iterdir() if (d / CONFIG_FILE).is_file())


def is_shipped(path) -> bool:
    """Whether ``path`` lies in the shipped models' folder :data:`PRETRAINED_DIR` (never written to by a command)."""
    try:
        absolute(path).resolve().relative_to(PRETRAINED_DIR)
        return True
    except ValueError:
        return False


def _shipped(path) -> pathlib.Path | None:
    """``pretrained/<name>`` or ``<name>`` (relative, not found from here) -> the shipped model folder.
    An absolute path below the current directory counts by its relative spelling (the command lines
    make every path absolute against the current directory where it comes in)."""
    rel = pathlib.PurePath(path)
    if rel.is_absolute():
        try:
            rel = rel.relative_to(absolute("."))
        except ValueError:
            return None
    parts = rel.parts[1:] if rel.parts[:1] == ("pretrained",) else rel.parts
    cand = PRETRAINED_DIR.joinpath(*parts) if parts else None
    return cand if cand is not None and cand.exists() else None


MODEL_KEY = "model"       # the data item's copy of config.model


def model_settings(config) -> dict:
    """``config.model`` as saved in every checkpoint's data item (:data:`MODEL_KEY`)."""
    return config_to_dict(config)["model"]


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
    return jax.eval_shape(lambda *a: model.init(jax.random.PRNGKey(0), *a, train=False), *args)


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
    variables = {"params": state["params"]}
    if state.get("batch_stats"):
        variables["batch_stats"] = state["batch_stats"]
    m = cfg.model
    hint = (f" The config describes model.name={m.name!r}, num_planes={m.num_planes}, "
            f"guided_filter={m.guided_filter}; use the config the checkpoint was trained with "
            "(omit --config to use the run's config.json).")
    check_tree(variables, dict(abstract_variables(model, m)), f"checkpoint {step_dir}", hint)
    if step < 0 and "step" in state:
        step = int(np.asarray(state["step"]))
    variables = jax.tree.map(jax.numpy.asarray, variables)
    return Checkpoint(path=step_dir, workdir=workdir, step=int(step), config=cfg, model=model, variables=variables)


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
