"""Training side: :class:`Checkpoints`, the ``checkpoints/`` (last k) and ``best/`` managers of one run;
asynchronous atomic saves, one error for a failed save, resume from the newest readable step."""
from __future__ import annotations

import logging
import math
import pathlib
import re

import jax
import numpy as np
import orbax.checkpoint as ocp
from jax.experimental import multihost_utils

from prjax.checkpoint.integrity import check_tree, verify_checksum, with_checksum
from prjax.checkpoint.layout import STEP_FOLDERS, finished_steps
from prjax.checkpoint.reports import _cause, _OrbaxErrorFilter, _quiet_failed_reads, _warn
from prjax.errors import CheckpointSaveError
from prjax.paths import absolute

log = logging.getLogger(__name__)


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
