"""The output folder of :mod:`prjax.predict`: which files predict writes there, which of them are its own,
and the frames an interrupted earlier run finished (``predictions.json``).

Predict knows its own files by two marks: ``predictions.json`` lists (``"files"``) everything it wrote
in the folder, and every PNG it writes carries the tEXt chunk ``Software: prjax predict``
(:data:`PNG_MARK`).
"""
from __future__ import annotations

import json
import os
import pathlib

from prjax import viz
from prjax.errors import OutputError, UsageError
from prjax.paths import absolute, write_text_atomic

__all__ = ["PNG_MARK", "PREDICTIONS_FILE", "check_out_dir", "finished_earlier", "output_names", "write_json"]

PREDICTIONS_FILE = "predictions.json"
PNG_MARK = {"Software": "prjax predict"}     # tEXt chunk in every PNG predict writes


def output_names(frames, *, kitti_submission: bool = False, panels: bool = True,
                 ply: bool = False) -> list[list[str]]:
    """Per frame, the file names predict writes for it in ``--out`` (the frame's name first, +".png")."""
    out = []
    for r, s_path, _ in frames:
        name = pathlib.Path(s_path if kitti_submission else r).stem
        files = [f"{name}.png"]
        if not kitti_submission:
            files += [f"{name}.npy"] + ([f"{name}_panel.png"] if panels else []) + ([f"{name}.ply"] if ply else [])
        out.append(files)
    return out


def _listed_files(out: pathlib.Path) -> set[str] | None:
    """The files ``out/predictions.json`` says predict wrote (None when that file is not predict's)."""
    try:
        rec = json.loads((out / PREDICTIONS_FILE).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not (isinstance(rec, dict) and isinstance(rec.get("frames"), list) and "depth_png_scale" in rec):
        return None
    files = rec.get("files")
    if not isinstance(files, list):        # written before the "files" list existed: the frames' names
        files = [f"{f['name']}{ext}" for f in rec["frames"] if isinstance(f, dict) and isinstance(f.get("name"), str)
                 for ext in (".png", ".npy", "_panel.png")]
    return {f for f in files if isinstance(f, str) and f and "/" not in f and "\\" not in f} | {PREDICTIONS_FILE}


def _same_dir(a: pathlib.Path, b: pathlib.Path) -> bool:
    return a == b or os.path.realpath(a) == os.path.realpath(b)


def check_out_dir(frames, out_dir, *, kitti_submission: bool = False, panels: bool = True,
                  overwrite: bool = False, ply: bool = False) -> set[str]:
    """Refuse an output folder that holds an input file (always) or a file predict did not write that
    it would replace (unless ``overwrite``); returns the files there that predict wrote earlier.

    Predict's own files: those listed in ``predictions.json`` (``"files"``) and PNGs carrying the
    tEXt chunk ``Software: prjax predict`` (the KITTI layout has no predictions.json).
    """
    out = absolute(out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file: give a folder for the predictions")
    inputs = [pathlib.Path(p) for frame in frames for p in frame if p is not None]
    inside = [p for p in inputs if _same_dir(p.parent, out) or _same_dir(pathlib.Path(os.path.realpath(p)).parent, out)]
    if inside:
        more = f" and {len(inside) - 3} more" if len(inside) > 3 else ""
        raise UsageError(f"--out {out} holds input files ({', '.join(p.name for p in inside[:3])}{more}) that the "
                         "predictions could replace: write them to another folder (--overwrite does not lift this)")
    if not out.is_dir():
        return set()
    planned = [f for files in output_names(frames, kitti_submission=kitti_submission, panels=panels, ply=ply)
               for f in files]
    if not kitti_submission:
        planned.append(PREDICTIONS_FILE)
    listed = _listed_files(out) or set()
    real_inputs = {os.path.realpath(p) for p in inputs}
    ours, foreign = set(), []
    try:
        present = set(os.listdir(out))
    except OSError as e:
        raise OutputError(f"cannot read the output folder {out}: {e}") from e
    for f in planned:
        p = out / f
        if f not in present:
            continue
        if os.path.realpath(p) in real_inputs:
            raise UsageError(f"{p} is (a link to) the input file {os.path.realpath(p)}: write the predictions to "
                             "another folder")
        if f in listed or (f.lower().endswith(".png") and viz.png_text(p).get("Software") == PNG_MARK["Software"]):
            ours.add(f)
        else:
            foreign.append(f)
    if foreign and not overwrite:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise UsageError(f"--out {out} already holds {len(foreign)} file(s) that prjax predict did not write "
                         f"({', '.join(foreign[:3])}{more}): pass --overwrite to replace them, or choose another "
                         "folder")
    return ours | (listed & present)


def write_json(path: pathlib.Path, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2))


def finished_earlier(out: pathlib.Path, head: dict, frames, names, outputs, say) -> dict:
    """Records of the frames an interrupted earlier run with the same settings finished (their files all
    present), by name; {} when there was none, or it finished (then every frame is predicted again)."""
    try:
        rec = json.loads((out / PREDICTIONS_FILE).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return {}
    if not isinstance(rec, dict) or rec.get("complete", True) is not False or not isinstance(rec.get("frames"), list):
        return {}
    differ = [k for k in head if rec.get(k) != head[k]]
    if differ:
        say(f"{PREDICTIONS_FILE} in {out} is from an interrupted run with another {', '.join(differ)}: "
            f"predicting all {len(names)} frame(s) again")
        return {}
    present = set(os.listdir(out))
    by_name = {r.get("name"): r for r in rec["frames"] if isinstance(r, dict)}
    done = {}
    for (r, s_path, g), name, files in zip(frames, names, outputs):
        old = by_name.get(name)
        if (old and old.get("rgb") == str(r) and old.get("sparse") == str(s_path) and old.get("gt") == (
                None if g is None else str(g)) and set(files) <= present):
            done[name] = old
    if done:
        say(f"continuing the interrupted run in {out}: {len(done)} of {len(names)} frame(s) are done, predicting "
            f"the other {len(names) - len(done)}")
    return done
