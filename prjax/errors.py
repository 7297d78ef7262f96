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


class CheckpointSaveError(OutputError):
    """A checkpoint could not be saved (orbax failed, often in its background thread)."""


class NonFiniteLossError(PRJaxError, FloatingPointError):
    """The training loss became NaN/inf; the run stopped without saving that state."""


class Interrupted(PRJaxError):
    """Training stopped by SIGINT / SIGTERM after a finished step, which was saved; exit status 128 + signal."""

    def __init__(self, message: str, exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code


class PRJaxWarning(UserWarning):
    """Base class of prjax's warnings (e.g. a skipped checkpoint); the command lines print each as one line."""
