"""The errors prjax reports to its users (one home for all of them).

Every error that means "your input, your files or your environment is not right" (a
config field, a data file, a checkpoint, a work directory that cannot be written) is a
:class:`PRJaxError`. The command lines print its message on one line and exit with
status 2 (``--traceback`` shows the trace); any other exception is a bug in prjax and
keeps its traceback.

Each subclass also derives from the built-in exception a library user would expect
(``ValueError`` for bad values, ``OSError`` for file-system failures), so
``except ValueError`` keeps working around library calls.
"""
from __future__ import annotations

import signal
import threading

EXIT_USER_ERROR = 2


class PRJaxError(Exception):
    """Base class of every user-facing prjax error; the command lines print it and exit 2."""


class ConfigError(PRJaxError, ValueError):
    """An invalid config (unknown value, a batch that does not split over the devices, a missing path)."""


class DataError(PRJaxError, ValueError):
    """Bad or missing input data (file, folder, frame); the message names the file."""


class CheckpointError(PRJaxError, ValueError):
    """A checkpoint that is missing, unreadable or does not fit the network its config describes."""


class IncompatibleCheckpointError(CheckpointError):
    """The work directory holds a run with a different model config."""


class UsageError(PRJaxError, ValueError):
    """A bad command-line argument or option value."""


class ExportError(PRJaxError, ValueError):
    """A network that cannot be exported in the asked format: an op the converter has no conversion for
    (named), a graph the runtime rejects, or the format's optional packages not installed."""


class OutputError(PRJaxError, OSError):
    """A run output (log, picture, prediction) could not be written: disk full, permission denied, a bad path."""


class FolderBusyError(PRJaxError, OSError):
    """An output folder is being written by another running command (predict's ``--out``)."""


class WorkdirBusyError(PRJaxError, OSError):
    """The work directory is in use by another running training (its lock names the process)."""


class CheckpointSaveError(OutputError):
    """A checkpoint could not be saved (orbax failed, often in its background thread)."""


class NonFiniteLossError(PRJaxError, FloatingPointError):
    """The training loss became NaN/inf; the run stopped without saving that state."""


class RunsFailedError(PRJaxError, RuntimeError):
    """Some runs of a study failed; their report was written aside (never over a good one)."""


class CoordinatorError(PRJaxError, ConnectionError):
    """A multi-process run could not start: the coordinator's port is taken, or the coordinator (or the other
    processes) did not answer within ``--coordinator_timeout``, or a signal stopped the wait. ``exit_now``: JAX's
    start-up is still blocked in a thread of this process, which the command ends at once (``os._exit``) after
    its one line, so that no C++ abort or shutdown log follows it."""

    def __init__(self, message: str, exit_code: int = EXIT_USER_ERROR, exit_now: bool = False):
        super().__init__(message)
        self.exit_code, self.exit_now = exit_code, exit_now


class Interrupted(PRJaxError):
    """Stopped by SIGINT / SIGTERM after a finished unit of work (a training step, which was saved; a
    predicted frame, which was recorded); exit status 128 + signal."""

    def __init__(self, message: str, exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code


class StopSignals:
    """While active: SIGINT (Ctrl-C) and SIGTERM (what schedulers send) only record the signal, so a loop
    finishes its current unit of work (a training step, a predicted frame), writes what it must and raises
    :class:`Interrupted` (training: ``prjax.train.Run.stop``; predict: ``prjax.predict.predict_frames``).
    A second signal stops at once with ``KeyboardInterrupt``. A signal ignored when it starts (``SIG_IGN``:
    SIGINT in a background job of a non-interactive shell or under ``nohup``) stays ignored; SIGTERM still
    stops cleanly there. Outside the main thread (signals cannot be caught there) it does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = int(signum)

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS
                              if signal.getsignal(s) is not signal.SIG_IGN}
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


class PRJaxWarning(UserWarning):
    """Base class of prjax's warnings (e.g. a skipped checkpoint); the command lines print each as one line."""
