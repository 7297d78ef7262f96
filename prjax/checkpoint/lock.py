"""One training per work directory: :class:`WorkdirLock` (``workdir/train.lock``, naming its holder); one writer per
output folder: :func:`folder_lock` (predict's ``--out``)."""
from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import socket
import sys
import time
import warnings

from prjax.errors import FolderBusyError, OutputError, PRJaxWarning, WorkdirBusyError
from prjax.paths import absolute

log = logging.getLogger(__name__)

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


@contextlib.contextmanager
def folder_lock(folder, busy: str):
    """Within: an exclusive ``fcntl.flock`` on the folder itself (nothing is written into it; the kernel
    releases it when the process exits in any way). Held by another process: :class:`FolderBusyError` with
    the message ``busy``. Without ``fcntl`` or on a filesystem without locks: unlocked, with a warning."""
    path = absolute(folder)
    try:
        import fcntl  # noqa: PLC0415 -- POSIX only
        fd = os.open(path, os.O_RDONLY)
    except (ImportError, OSError) as e:
        warnings.warn(f"cannot lock {path} ({e}): a second run writing this folder would not be refused",
                      PRJaxWarning, stacklevel=3)
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderBusyError(busy) from None
            warnings.warn(f"cannot lock {path} ({e}): a second run writing this folder would not be refused",
                          PRJaxWarning, stacklevel=3)
        yield
    finally:
        os.close(fd)               # releases the lock
