"""Paths a user gives (command-line flags, config fields, library arguments), made absolute once.

Every entry point resolves the paths it receives with :func:`absolute` against the current
directory, so no library below it (orbax, which refuses relative paths; h5py; OpenCV; the JSONL
writer) ever sees a relative path, and messages name the full path.
"""
from __future__ import annotations

import os
import pathlib


def absolute(path) -> pathlib.Path:
    """``path`` with ``~`` expanded, made absolute against the current directory and normalised
    (``..`` removed); symbolic links are kept as they are."""
    return pathlib.Path(os.path.abspath(os.path.expanduser(os.fspath(path))))


def absolute_or_none(path) -> pathlib.Path | None:
    return None if path is None or path == "" else absolute(path)


def write_text_atomic(path, text: str) -> pathlib.Path:
    """Write ``text`` to ``path`` through a sibling ``<name>.tmp`` renamed over it: a reader never sees
    a half-written file (OSError propagates; the caller names what failed)."""
    p = absolute(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(p)
    return p
