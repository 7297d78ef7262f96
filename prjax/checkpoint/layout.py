"""The files of a work directory: its config.json and config_changes.jsonl, the finished steps of
``checkpoints/`` and ``best/``, a path -> the step directory it means (:func:`resolve_checkpoint`), and the
shipped models found by name (:data:`PRETRAINED_DIR`)."""
from __future__ import annotations

import json
import pathlib

from prjax.config import config_to_dict
from prjax.errors import CheckpointError, OutputError
from prjax.paths import absolute, not_found, write_text_atomic

CONFIG_FILE = "config.json"
STEP_FOLDERS = ("checkpoints", "best")
# Shipped weights (pretrained/<name>/: config.json + checkpoints/<step>/ with params and batch_stats only):
# ``--checkpoint pretrained/indoor`` or just ``--checkpoint indoor`` finds them from any directory.


def _pretrained_dir() -> pathlib.Path:
    """Where the shipped models are: the package data ``prjax/pretrained/`` of a regular install or wheel
    (pyproject.toml maps the repository's ``pretrained/`` there), else ``<repository>/pretrained/`` when prjax
    runs from its source tree (a checkout or an editable install)."""
    package = pathlib.Path(__file__).resolve().parents[1]          # prjax/ (this file is prjax/checkpoint/layout.py)
    installed, source = package / "pretrained", package.parent / "pretrained"
    if installed.is_dir() or not (package.parent / "pyproject.toml").is_file():
        return installed
    return source


PRETRAINED_DIR = _pretrained_dir()
CONFIG_CHANGES_FILE = "config_changes.jsonl"


def finished_steps(folder) -> list[int]:
    """Steps of the complete checkpoints in ``folder`` (``<step>/state`` exists; orbax's temporary
    directories of unfinished saves are not steps)."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        return []
    return sorted(int(c.name) for c in d.iterdir() if c.name.isdigit() and (c / "state").is_dir())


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
