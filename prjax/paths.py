"""Paths a user gives (command-line flags, config fields, library arguments), made absolute once.

Every entry point resolves the paths it receives with :func:`absolute` against the current
directory, so no library below it (orbax, which refuses relative paths; h5py; OpenCV; the JSONL
writer) ever sees a relative path, and messages name the full path.
"""
from __future__ import annotations

import contextlib
import errno
import os
import pathlib
import shutil

from prjax.errors import OutputError


def absolute(path) -> pathlib.Path:
    """``path`` with ``~`` expanded, made absolute against the current directory and normalised
    (``..`` removed); symbolic links are kept as they are."""
    return pathlib.Path(os.path.abspath(os.path.expanduser(os.fspath(path))))


def not_found(path, what: str = "file") -> str:
    """The message for a ``path`` that is not there: ``<what> not found: <path>``, or, for a symbolic link whose
    target does not exist, that it is a dangling link and to what (a missing file it is not)."""
    p = pathlib.Path(path)
    if p.is_symlink() and not p.exists():
        return f"{what} {p} is a dangling symbolic link to {os.readlink(p)} (that target does not exist)"
    return f"{what} not found: {p}"


def is_dangling(path) -> bool:
    p = pathlib.Path(path)
    return p.is_symlink() and not p.exists()


def absolute_or_none(path) -> pathlib.Path | None:
    return None if path is None or path == "" else absolute(path)


def write_failure(e: OSError, path) -> str:
    """What a failed write of ``path`` means, in words: ``<path>: <cause>``. A full disk or quota: "No space
    left on device"; a file past the file-size limit (``ulimit -f``): "File too large" with the limit. A short
    write without an errno (numpy's ``51200 requested and 51168 written``) is told apart by that limit and the
    free space."""
    limit = _file_size_limit()
    code = getattr(e, "errno", None)
    if code is None and "requested and" in str(e):          # numpy's short write: no errno to read
        if limit is not None:
            code = errno.EFBIG
        elif _free_bytes(path) < 1 << 20:
            code = errno.ENOSPC
    if code in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        cause = f"{os.strerror(code)} (free some space, or write elsewhere)"
    elif code == errno.EFBIG:
        cause = os.strerror(code) + (f" (the file-size limit, ulimit -f, is {limit} bytes)" if limit else "")
    else:
        cause = getattr(e, "strerror", None) or str(e)
    return f"{path}: {cause}"


def _file_size_limit() -> int | None:
    try:
        import resource  # noqa: PLC0415 -- POSIX only
        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):
        return None
    return None if soft == resource.RLIM_INFINITY else int(soft)


def _free_bytes(path) -> int:
    try:
        return shutil.disk_usage(pathlib.Path(path).parent).free
    except OSError:
        return 1 << 62


@contextlib.contextmanager
def atomic_path(path):
    """Within: a sibling temporary path to write ``path``'s new content to (``<stem>.tmp<suffix>``: the suffix
    kept for writers that choose the format by it, OpenCV's PNG, ``np.save``'s .npy); renamed over ``path``
    when the block ends, removed on any failure (a full disk, Ctrl-C), so neither a truncated ``path`` nor a
    temporary file stays; an earlier file at ``path`` stays as it was. A failed write is an
    :class:`~prjax.errors.OutputError` naming ``path`` and the cause (:func:`write_failure`)."""
    p = absolute(path)
    tmp = p.with_name(f"{p.stem}.tmp{p.suffix}")
    try:
        yield tmp
        tmp.replace(p)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            raise OutputError(write_failure(e, p)) from e
        raise


def write_text_atomic(path, text: str) -> pathlib.Path:
    """Write ``text`` to ``path`` through :func:`atomic_path`: a reader never sees a half-written file and a
    failed write leaves no temporary one (OSError propagates; the caller names what failed)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return absolute(path)
