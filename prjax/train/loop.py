"""The training loop (:class:`Run`: :class:`~prjax.train.setup.RunSetup` + the steps) and
:func:`train_and_evaluate`, the one call that trains a config in a work directory."""
from __future__ import annotations

import logging
import math
import signal
import sys
import time

import jax
import ml_collections
import numpy as np
from flax import serialization
from jax.experimental import multihost_utils
from tqdm import tqdm

from prjax import checkpoint as ckpt_lib
from prjax.config import validate_config
from prjax.errors import Interrupted, NonFiniteLossError, OutputError, StopSignals
from prjax.paths import absolute
from prjax.train.distributed import maybe_initialize_distributed
from prjax.train.logs import Window, fmt_time, train_line, train_record, val_line
from prjax.train.plots import make_plots, save_val_pictures
from prjax.train.setup import RunSetup
from prjax.train.steps import TRACE_COUNTS
from prjax.train.validation import evaluate, flat_val_record

__all__ = ["MAX_STEPS_AHEAD", "Run", "train_and_evaluate"]

log = logging.getLogger("prjax.train")

# The host runs at most this many steps ahead of the device: enough to keep the device busy,
# without holding an unbounded queue of batches (no per-step host sync: metrics stay on the
# device until the next log step).
MAX_STEPS_AHEAD = 2

_StopSignals = StopSignals          # finish the step, save, raise Interrupted (prjax.errors.StopSignals)


def train_and_evaluate(config: ml_collections.ConfigDict, workdir) -> dict:
    """Train on ``config.data`` with validation every ``eval_every_epochs``; resumes from ``workdir``.

    The loop is :class:`Run`: restore or initialise, then per step the compiled train step,
    the periodic log (metrics fetched from the device every ``log_every_steps``, checked for
    NaN/inf there and before every save), the periodic validation and the checkpoints.

    Returns a summary dict: ``step``, ``epoch``, last ``train`` metrics, last
    ``val`` metrics (main variant) and ``val_variants``, ``best_rmse``,
    ``resumed_from`` (step or None), ``compile_seconds`` and ``seconds``.
    Raises :class:`~prjax.errors.ConfigError` for config errors (before any compilation),
    :class:`~prjax.errors.WorkdirBusyError` when another training holds ``workdir``'s lock
    (:class:`prjax.checkpoint.WorkdirLock`), :class:`~prjax.errors.IncompatibleCheckpointError` when
    ``workdir`` holds a run of a different model, :class:`~prjax.errors.NonFiniteLossError` on a NaN/inf loss and
    :class:`~prjax.errors.CheckpointSaveError` when a checkpoint cannot be written.
    """
    t_start = time.time()
    maybe_initialize_distributed(config)
    validate_config(config)
    run = Run(config, absolute(workdir), t_start)
    try:
        run.restore_or_init()
        run.loop()
    except BaseException:
        run.close(quiet=True)
        raise
    run.close()
    return run.summary()


class Run(RunSetup):
    """One training run: data, compiled task, checkpoints and logs (set up by :class:`RunSetup`), and the
    loop over steps."""

    def loop(self) -> None:
        """The steps, each followed by the periodic log, validation and checkpoint; stops between two steps
        on SIGINT / SIGTERM (:class:`_StopSignals`), saves that step and raises :class:`Interrupted`."""
        config = self.config
        if self.primary and config.progress_bar and sys.stderr.isatty():
            self.pbar = tqdm(total=self.total_steps, initial=self.start_step, unit="step", dynamic_ncols=True,
                             file=sys.stderr, smoothing=0.1)
        self.window = Window()
        self.t_loop, self.loop_start = time.time(), self.start_step
        it = iter(self.train_iter)
        try:
            with _StopSignals() as stop:
                while self.step < self.total_steps:
                    if self._stop_requested(stop):
                        self.stop(stop.signum)
                    self.train_one_step(next(it))
                    epoch_end = self.step % self.steps_per_epoch == 0
                    final = self.step == self.total_steps
                    if self.step % config.log_every_steps == 0 or final:
                        self.log_train()
                    if (epoch_end and (self.step // self.steps_per_epoch) % config.eval_every_epochs == 0) or final:
                        self.validate()
                    every = config.checkpoint_every_steps       # 0: at every epoch end
                    if final or (self.step % every == 0 if every else epoch_end):
                        self.save_checkpoint()
        finally:
            if self.pbar:
                self.pbar.close()
                self.pbar = None

    def _stop_requested(self, stop: "_StopSignals") -> bool:
        """Whether to stop before the next step. One process: a signal arrived. Several: they agree at
        the log steps (one tiny all-gather there), so every process stops after the same step."""
        if self.nproc == 1:
            return stop.signum is not None
        if self.step % self.config.log_every_steps:
            return False
        flags = multihost_utils.process_allgather(np.int32(stop.signum or 0))
        stop.signum = stop.signum or int(np.max(flags)) or None
        return stop.signum is not None

    def stop(self, signum: int) -> None:
        """Save a consistent checkpoint of the finished steps and raise :class:`Interrupted`."""
        name = signal.Signals(signum).name
        if self.window.device:
            self.log_train()
        if self.step > self.start_step:
            self.save_checkpoint()
        self.ckpts.wait()
        saved = self.ckpts.latest_step()
        where = (f"checkpoint {saved} in {self.workdir}/checkpoints" if saved is not None
                 else "no checkpoint yet")
        raise Interrupted(f"{name} at step {self.step}/{self.total_steps}: stopped after a finished step; "
                          f"{where}. Run the same command to resume.", exit_code=128 + int(signum))

    def train_one_step(self, batch) -> None:
        t0 = time.time()
        self.state, metrics = self.task.p_train_step(self.state, self.task.place_batch(batch))
        self.step += 1
        self.window.device.append((self.step, metrics))
        if self.compile_seconds is None:   # first step: tracing + compilation (or a cache load)
            jax.block_until_ready(metrics)
            self.compile_seconds = time.time() - t0
            self.t_loop, self.loop_start = time.time(), self.step
            self.window.t0 = self.t_loop
            if not self.pbar:
                self.say(f"first step (compile) took {self.compile_seconds:.1f}s")
        elif len(self.window.device) > MAX_STEPS_AHEAD:   # bound the host's lead (no transfer)
            jax.block_until_ready(self.window.device[-1 - MAX_STEPS_AHEAD][1])
        if self.pbar:
            self.pbar.update(1)

    def fetch_metrics(self) -> None:
        """Move the window's device metrics to the host (one transfer); stop on a non-finite value."""
        if not self.window.device:
            return
        steps = [s for s, _ in self.window.device]
        values = self.task.fetch_many([m for _, m in self.window.device])
        self.window.device.clear()
        for step, m in zip(steps, values):
            bad = {k: v for k, v in m.items() if not math.isfinite(v)}
            if bad:
                self.ckpts.wait()
                good = self.ckpts.latest_step()
                raise NonFiniteLossError(
                    f"non-finite training {', '.join(sorted(bad))} at step {step} (epoch "
                    f"{(step - 1) // self.steps_per_epoch}, lr {m.get('lr', float('nan')):.2e}): {bad}. "
                    f"This state was not saved; the last good checkpoint is "
                    f"{'step ' + str(good) if good is not None else 'none'} in {self.workdir}/checkpoints.")
            self.window.host.append((step, m))

    def log_train(self) -> None:
        self.fetch_metrics()
        self.ckpts.check()               # a failed asynchronous save stops the run here
        w = self.window
        if not w.host:
            return
        now = time.time()
        rec = train_record(w, self.step, self.steps_per_epoch, now)
        self.train_log.write(rec)
        last = self.last_train = w.host[-1][1]
        if self.pbar:
            self.pbar.set_postfix(loss=f"{rec['loss']:.4f}", lr=f"{last['lr']:.1e}",
                                  epoch=f"{self.step / self.steps_per_epoch:.1f}", refresh=False)
        else:
            done = self.step - self.loop_start
            rate = (now - self.t_loop) / done if done > 0 else rec["step_time"]
            self.say(train_line(rec, self.total_steps, self.steps_per_epoch, rate * (self.total_steps - self.step)))
        self.window = Window(t0=now)

    def _data_item(self) -> dict:
        return {"train_iterator": self.train_iter.state(), "step": self.step,
                "epoch": self.step // self.steps_per_epoch,
                "best_rmse": self.best_rmse if math.isfinite(self.best_rmse) else None,
                ckpt_lib.MODEL_KEY: ckpt_lib.model_settings(self.config)}

    def _host_state_dict(self):
        return serialization.to_state_dict(self.task.host_state(self.state))

    def save_checkpoint(self) -> None:
        self.fetch_metrics()             # never save a state whose loss went non-finite
        self.ckpts.save(self.step, self._host_state_dict(), self._data_item())

    def validate(self) -> None:
        self.fetch_metrics()
        t0 = time.time()
        with self.make_val_iter() as val_iter:
            results, pictures = evaluate(self.task, self.state.averaged(), val_iter, self.num_val_batches,
                                         self.val_rows, self.val_shape, self.config.num_val_pictures)
        epoch = math.ceil(self.step / self.steps_per_epoch)
        rec = flat_val_record(self.step, epoch, results, self.main_variant)
        rec["seconds"] = time.time() - t0
        self.val_log.write(rec)
        v = self.last_val = results[self.main_variant]
        self.val_variants = results
        self.say(val_line(self.step, epoch, results, self.main_variant))
        if math.isfinite(v["rmse"]) and v["rmse"] < self.best_rmse:
            self.best_rmse = v["rmse"]
            self.ckpts.save_best(self.step, self._host_state_dict(), self._data_item(), self.best_rmse)
        if self.primary and pictures:
            num_planes = self.config.model.num_planes if self.config.model.name == "prnet" else None
            try:
                save_val_pictures(self.workdir / "samples" / f"val_step{self.step:07d}.png", pictures, num_planes)
            except OSError as e:
                raise OutputError(f"cannot write the validation pictures in {self.workdir}/samples: {e}") from e
            self._plots()

    _plotted: tuple = (None, [])   # (step, paths) of the last plots

    def _plots(self) -> list:
        try:
            paths = make_plots(self.workdir)
        except Exception as e:  # noqa: BLE001 -- plots never stop a run
            log.warning("plotting failed: %s", e)
            return []
        self._plotted = (self.step, paths)
        return paths

    # ------------------------------------------------------------------ the end
    def close(self, quiet: bool = False) -> None:
        """Wait for the checkpoint saves, stop the data threads (``quiet``: while another error propagates)."""
        try:
            if self.ckpts is not None:
                self.ckpts.close(quiet=quiet)
        finally:
            try:
                if self.train_iter is not None:
                    self.train_iter.close()
            finally:
                if self.lock is not None:      # after the last save has finished
                    self.lock.release()

    def summary(self) -> dict:
        if self.primary:   # the final validation has just drawn the logs as they end: not drawn twice
            step, paths = self._plotted
            for p in (paths if step == self.step else self._plots()):
                self.say(f"wrote {p}")
        seconds = time.time() - self.t_start
        self.say(f"done: {self.step} steps in {fmt_time(seconds)}; best val rmse {self.best_rmse:.4f}; "
                 f"checkpoints in {self.workdir}/checkpoints, best in {self.workdir}/best")
        return {"step": self.step, "epoch": self.step / self.steps_per_epoch, "train": self.last_train,
                "val": self.last_val, "val_variants": self.val_variants, "best_rmse": self.best_rmse,
                "resumed_from": self.resumed_from, "compile_seconds": self.compile_seconds, "seconds": seconds,
                "train_traces": TRACE_COUNTS["train_step"] - self.traces_before,
                "steps_per_epoch": self.steps_per_epoch, "total_steps": self.total_steps}
