"""Orbax's noise and failures: the one-line warning of a skipped checkpoint, the unraisable reports a failed
read leaves behind, orbax's error logs of a failed save moved to the debug log, the telling cause of an exception."""
from __future__ import annotations

import logging
import os
import sys
import warnings

from prjax.errors import PRJaxWarning

log = logging.getLogger(__name__)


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
