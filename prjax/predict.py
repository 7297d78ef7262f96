"""Dense depth for your own frames with a trained PR-Net.

    python -m prjax.predict --checkpoint runs/nyu --rgb frame.png --sparse frame_sparse.png --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb image/ --sparse velodyne_raw/ --gt groundtruth_depth/ \\
        --out pred/
    python -m prjax.predict --checkpoint runs/kitti --rgb test/image --sparse test/velodyne_raw \\
        --out submission/ --kitti_submission

Inputs: ``--rgb`` and ``--sparse`` (and optional ``--gt``) are single files or folders. In
folders, frames are matched by file stem (KITTI's ``..._image_...`` / ``..._velodyne_raw_...``
/ ``..._groundtruth_depth_...`` names are matched too), with the folder dataset's rule
(:class:`prjax.data.folder.DepthFiles`): two depth files for one frame (``f0.png`` and
``f0.npy``) are an error naming both. Depth files are 16-bit PNGs with metres = value /
``--depth_scale`` (default 256, the KITTI convention; 1000 for millimetre PNGs) or ``.npy``
arrays in metres; 0 = no measurement. NaN / inf in a ``.npy`` read as 0 too: one
``warning:`` line on stderr counts them, and ``predictions.json`` per frame
(``sparse_nonfinite``, ``gt_nonfinite``). Any image size works (the network pads internally);
the network is compiled once per distinct frame size.

Scale check (:mod:`prjax.data.units`, the rules in full): a wrong ``--depth_scale`` is caught
where the evidence allows. With ``--gt``, sparse points and ground truth must agree where both
exist (median ratio within 1.5x; millimetres read with 256 give 3.91): an error otherwise,
naming the scale that fits. A depth PNG whose median point lies beyond 80 m is an error
(millimetres: ``--depth_scale 1000``). Without ground truth, sparse PNGs that look like
millimetres read with 256 (median >= 5 m while nothing lies beyond 12 m as millimetres, or a
median of 40-80 m) give one ``warning:`` line on stderr, also with ``--quiet``.

Outputs in ``--out``, per frame (named by the RGB file's stem):

* ``<stem>.png``       dense depth, 16-bit PNG, value = round(metres x 256) (KITTI convention);
* ``<stem>.npy``       dense depth, float32 (H, W) metres;
* ``<stem>_panel.png`` RGB, sparse points, predicted depth, plane-index map, confidence map,
                       and ground truth + error map when ``--gt`` is given;
* ``predictions.json`` per-frame sizes, seconds, ``beyond_range`` (PR-Net: the sparse points beyond the
                       model's range, whose measured values the output keeps at their pixels, with
                       the range; a ``warning:`` line on stderr when there are any: :mod:`prjax.depth`)
                       and (with ``--gt``) RMSE / MAE of the network and
                       of the learning-free baselines (linear interpolation, classical fill,
                       nearest neighbour, mean sparse depth) on the same frame, NaN / inf
                       input pixels read as 0; ``files``: every file predict wrote in ``--out``.

``--min_confidence C`` (PR-Net only, 0 <= C <= 1): pixels whose confidence (PR-Net's maximum
softmax probability over the depth planes, eq. 7) is below C are left invalid (0) in the 16-bit
PNG; the ``.npy`` stays dense. ``predictions.json`` records ``min_confidence`` and, per frame,
``kept_fraction`` (the fraction of the frame's pixels kept in the PNG) and, with ``--gt``,
``kept_rmse`` / ``kept_mae`` over the kept pixels with ground truth. How well the confidence
ranks the errors is measured by :mod:`prjax.robustness` (sparsification curves, AUSE).

``--kitti_submission`` writes only what the KITTI depth-completion benchmark expects: one
16-bit PNG per input, named like the **sparse** input file (``velodyne_raw``), directly
in ``--out`` (zip the folder's contents to submit).

The output folder (:func:`check_out_dir`, before the network is loaded): ``--out`` must not hold
any input file (rgb, sparse, gt; a link to one counts): refused, whatever the options. A file
there that predict would replace but did not write is refused too, unless ``--overwrite``.
Predict knows its own files by two marks: ``predictions.json`` lists (``"files"``) everything
it wrote in the folder (each frame's files before they are written, carried over from earlier runs), and
every PNG it writes carries the tEXt chunk ``Software: prjax predict`` (ignored by image
readers; the KITTI layout has no predictions.json). Re-running into an earlier output folder
needs no ``--overwrite``.

Interruptions: SIGINT / SIGTERM (:class:`~prjax.errors.StopSignals`) finish the frame being predicted,
then ``predictions.json`` lists exactly the frames and files written (``"complete": false``) and the
run stops with one line and exit status 128 + signal (:class:`~prjax.errors.Interrupted`). A second
signal stops at once: ``predictions.json`` then lists the frames finished and every file begun. It is
rewritten before each frame, listing that frame's files too, so even after ``kill -9`` a rerun replaces
them without ``--overwrite``. The same command on an interrupted run's folder (same checkpoint and step,
``--depth_scale`` and ``--min_confidence``) continues: frames recorded with the same input files and
whose outputs are all there are kept, the others predicted. A finished run's folder is predicted again
in full.

Bad input (missing file, RGB and sparse of different sizes, an all-zero sparse map, a wrong
depth scale, an output folder that holds inputs, a checkpoint that does not fit its config)
raises a :class:`~prjax.errors.PRJaxError`; the command line (:mod:`prjax.tools.predict`)
prints it and exits with status 2.
"""
from __future__ import annotations

import contextlib
import json
import os
import pathlib
import signal
import sys
import time

import jax
import numpy as np

from prjax import baselines as bl
from prjax import depth as depth_lib
from prjax import viz
from prjax.data import units
from prjax.data.folder import DepthFiles, load_frame
from prjax.data.io import IMAGE_EXTS
from prjax.data.pipeline import Holdout
from prjax.errors import DataError, Interrupted, OutputError, StopSignals, UsageError
from prjax.model import inference_fn
from prjax.paths import absolute, write_text_atomic

__all__ = ["check_depth_scale", "check_min_confidence", "check_out_dir", "load_user_frames", "match_frames", "output_names",
           "predict_frames"]

PREDICTIONS_FILE = "predictions.json"
PNG_MARK = {"Software": "prjax predict"}     # tEXt chunk in every PNG predict writes
_WARM: dict[int, set] = {}   # frame sizes each cached inference function has been compiled for


def _list(folder: pathlib.Path, exts) -> list[pathlib.Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in exts)


def match_frames(rgb, sparse, gt=None) -> list[tuple[pathlib.Path, pathlib.Path, pathlib.Path | None]]:
    """(rgb, sparse, gt or None) path triples from files or folders (matched by stem with
    :class:`prjax.data.folder.DepthFiles`, the rule of the folder dataset)."""
    rgb, sparse = absolute(rgb), absolute(sparse)
    gt = None if gt is None else absolute(gt)
    for what, p in (("--rgb", rgb), ("--sparse", sparse), ("--gt", gt)):
        if p is not None and not p.exists():
            raise DataError(f"{what}: file or folder not found: {p}")
    if rgb.is_file():
        if not sparse.is_file():
            raise DataError(f"--rgb is a file, so --sparse must be a file too (got folder {sparse})")
        if gt is not None and not gt.is_file():
            raise DataError(f"--rgb is a file, so --gt must be a file too (got folder {gt})")
        return [(rgb, sparse, gt)]
    if not sparse.is_dir():
        raise DataError(f"--rgb is a folder, so --sparse must be a folder too (got file {sparse})")
    if gt is not None and not gt.is_dir():
        raise DataError(f"--rgb is a folder, so --gt must be a folder too (got file {gt})")
    images = _list(rgb, IMAGE_EXTS)
    if not images:
        raise DataError(f"no images ({'/'.join(IMAGE_EXTS)}) in {rgb}")
    sp_files = DepthFiles(sparse)
    gt_files = DepthFiles(gt) if gt is not None else None
    frames, missing = [], []
    for img in images:
        sp = sp_files.find(img.stem)
        if sp is None:
            missing.append(f"no sparse depth for {img.name} in {sparse} (expected {img.stem}.png or .npy)")
            continue
        g = None
        if gt_files is not None:
            g = gt_files.find(img.stem)
            if g is None:
                missing.append(f"no ground truth for {img.name} in {gt}")
                continue
        frames.append((img, sp, g))
    if missing:
        more = f" (and {len(missing) - 3} more)" if len(missing) > 3 else ""
        raise DataError("; ".join(missing[:3]) + more)
    return frames


# ------------------------------------------------------------------ the output folder
def output_names(frames, *, kitti_submission: bool = False, panels: bool = True) -> list[list[str]]:
    """Per frame, the file names predict writes for it in ``--out`` (the frame's name first, +".png")."""
    out = []
    for r, s_path, _ in frames:
        name = pathlib.Path(s_path if kitti_submission else r).stem
        files = [f"{name}.png"]
        if not kitti_submission:
            files += [f"{name}.npy"] + ([f"{name}_panel.png"] if panels else [])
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
                  overwrite: bool = False) -> set[str]:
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
    planned = [f for files in output_names(frames, kitti_submission=kitti_submission, panels=panels) for f in files]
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


def _write_json(path: pathlib.Path, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2))


def check_depth_scale(depth_scale) -> float:
    """``--depth_scale`` as a positive, finite float (a UsageError otherwise)."""
    if not (float(depth_scale) > 0 and np.isfinite(float(depth_scale))):
        raise UsageError(f"--depth_scale must be a positive, finite number (16-bit PNG value per metre), "
                         f"got {depth_scale}")
    return float(depth_scale)


def load_user_frame(rgb_path, sparse_path, gt_path=None, depth_scale: float = 256.0,
                    stats: dict | None = None) -> dict:
    """One Sample (prjax.data conventions) with clear errors for size mismatches, empty sparse maps and
    wrong units (:mod:`prjax.data.units`); ``stats``: see :func:`prjax.data.folder.load_frame`."""
    check_depth_scale(depth_scale)
    s = load_frame(rgb_path, sparse_path, gt_path, depth_scale=depth_scale, stats=stats)
    if not (s["sparse"] > 0).any():
        raise DataError(f"the sparse depth map {sparse_path} has no valid (> 0) point: nothing to complete "
                        "(wrong file, or wrong --depth_scale?)")
    return s


def load_user_frames(frames, depth_scale: float = 256.0) -> tuple[list[dict], list[dict]]:
    """(samples, stats) of every frame, checked; prints to stderr one ``warning:`` line for frames that
    look like millimetres read with a smaller scale and one for NaN / inf read as "no measurement"."""
    samples, stats = [], []
    for r, s_path, g in frames:
        st: dict = {}
        samples.append(load_user_frame(r, s_path, g, depth_scale, stats=st))
        stats.append(st)
    units.warn_units([st["units"] for st in stats], depth_scale)
    bad = [(pathlib.Path(f[1]).name, st["sparse_nonfinite"]) for f, st in zip(frames, stats) if st["sparse_nonfinite"]]
    bad_gt = sum(st["gt_nonfinite"] for st in stats)
    if bad or bad_gt:
        parts = []
        if bad:
            ex = ", ".join(f"{n}: {c}" for n, c in bad[:3]) + (", ..." if len(bad) > 3 else "")
            parts.append(f"{sum(c for _, c in bad)} NaN/inf pixel(s) in {len(bad)} sparse .npy file(s) ({ex})")
        if bad_gt:
            parts.append(f"{bad_gt} NaN/inf pixel(s) in the ground truth")
        print(f"warning: {' and '.join(parts)}, read as 0 (no measurement)", file=sys.stderr, flush=True)
    return samples, stats


def check_min_confidence(min_confidence, ck=None) -> float | None:
    """``min_confidence`` as a float in [0, 1] (None = off); a PR-Net ``ck`` is required when it is set."""
    if min_confidence is None:
        return None
    c = float(min_confidence)
    if not 0.0 <= c <= 1.0:        # also rejects NaN
        raise UsageError(f"--min_confidence must be in [0, 1] (a max softmax probability), got {min_confidence}")
    if ck is not None and ck.name != "prnet":
        raise UsageError(f"--min_confidence needs PR-Net's per-pixel confidence, but {ck.path} holds a "
                         f"{ck.name!r} network, which has none")
    return c


def predict_frames(ck, frames, out_dir, *, depth_scale: float = 256.0, kitti_submission: bool = False,
                   panels: bool = True, min_confidence: float | None = None, overwrite: bool = False,
                   holdout: float = 0.0, verbose: bool = True) -> list[dict]:
    """Run the network of ``ck`` (a :class:`prjax.checkpoint.Checkpoint`) on path triples, write the outputs.

    Every frame is read and checked before the first prediction, and the output folder too
    (:func:`check_out_dir`: no input file in it, no file predict did not write replaced unless
    ``overwrite``), so bad input stops the run before anything is written. Returns one record per
    frame (also in predictions.json). ``min_confidence``: see the module docstring (PR-Net only;
    a UsageError otherwise). ``holdout`` > 0: a seeded fraction of each frame's points is held out of
    its input and scores the prediction (:class:`prjax.data.pipeline.Holdout`, the rule of evaluate's
    ``--holdout``), for sparse data without ground truth.
    """
    say = print if verbose else (lambda *a, **k: None)
    min_confidence = check_min_confidence(min_confidence, ck)
    if min_confidence is not None and kitti_submission:
        raise UsageError("--min_confidence leaves pixels empty, but the KITTI benchmark expects a dense depth map "
                         "for every pixel: drop one of --min_confidence and --kitti_submission")
    out = absolute(out_dir)
    outputs = output_names(frames, kitti_submission=kitti_submission, panels=panels)
    names = [files[0][:-len(".png")] for files in outputs]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise UsageError(f"several input frames share the output name(s) {dup[:3]}; rename them")
    earlier = check_out_dir(frames, out, kitti_submission=kitti_submission, panels=panels, overwrite=overwrite)
    held = None
    if holdout:
        held = Holdout(None, holdout)
        if any(g is not None for _, _, g in frames):
            raise UsageError("--holdout scores on held-out sparse points instead of the ground truth: drop --gt")
    samples, stats = load_user_frames(frames, depth_scale)
    if held is not None:
        samples = [held.apply(s, i) for i, s in enumerate(samples)]
    head = {"checkpoint": str(ck.path), "step": ck.step, "depth_png_scale": 256.0, "min_confidence": min_confidence,
            "depth_scale": float(depth_scale), "holdout": float(holdout) or None}
    done = {} if kitti_submission else _finished_earlier(out, head, frames, names, outputs, say)
    records = [done[n] for n in names if n in done]
    written = set(earlier) | {f for fs, n in zip(outputs, names) if n in done for f in fs}   # prjax's files in out
    if not kitti_submission:
        written.add(PREDICTIONS_FILE)

    def record(pending=(), complete=False):
        """predictions.json: the finished frames and the files written (+ ``pending``: those about to be)."""
        if not kitti_submission:
            _write_json(out / PREDICTIONS_FILE, {**head, "complete": complete, "frames": records,
                                                 "files": sorted(written | set(pending))})

    fn = inference_fn(ck.config.model)
    is_pr = ck.name == "prnet"
    seen = _WARM.setdefault(id(fn), set())
    todo = [i for i, n in enumerate(names) if n not in done]
    stopped = None
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
            with StopSignals() as stop:        # SIGINT / SIGTERM: finish the frame, record, stop
                for i in todo:
                    if stop.signum is not None:
                        stopped = stop.signum
                        break
                    # this frame's files are listed before the first is written (a SIGKILL leaves them
                    # listed: see check_out_dir); its record once all are written
                    record(pending=outputs[i])
                    records.append(_predict_frame(ck, fn, seen, frames[i], samples[i], stats[i], names[i], out,
                                                  written.add, is_pr=is_pr, kitti_submission=kitti_submission,
                                                  panels=panels, min_confidence=min_confidence, holdout=holdout,
                                                  say=say))
            records.sort(key=lambda r: names.index(r["name"]))
            record(complete=stopped is None)
        except BaseException:      # a second signal, a failed write: predictions.json says what was written
            with contextlib.suppress(OSError):
                record()
            raise
    except OSError as e:
        raise OutputError(f"cannot write the predictions in {out}: {e}") from e
    if stopped is not None:
        where = (f"{PREDICTIONS_FILE} in {out} lists the {len(records)} frame(s) written; run the same command to "
                 f"continue with the other {len(names) - len(records)}") if not kitti_submission else (
                 f"their PNGs are in {out}; the same command predicts all frames again")
        raise Interrupted(f"{signal.Signals(stopped).name} after {len(records)} of {len(names)} frames: {where}",
                          exit_code=128 + int(stopped))
    say(f"wrote {len(records) - len(done)} frame(s) to {out}")
    return records


def _finished_earlier(out: pathlib.Path, head: dict, frames, names, outputs, say) -> dict:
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


def _predict_frame(ck, fn, seen, frame, s, st, name, out, begin, *, is_pr, kitti_submission, panels,
                   min_confidence, holdout, say) -> dict:
    """Predict one frame, write its files (``begin(file name)`` before each) and return its record."""
    rgb_path, sp_path, gt_path = frame
    rgb = jax.numpy.asarray(s["rgb"][None])
    sparse = jax.numpy.asarray(s["sparse"][None])
    shape = tuple(s["rgb"].shape[:2])
    first = shape not in seen
    if first:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(ck.variables, rgb, sparse))
        say(f"compiled for {shape[1]}x{shape[0]} (WxH) in {time.perf_counter() - t0:.1f} s")
        seen.add(shape)
    t0 = time.perf_counter()
    res = jax.block_until_ready(fn(ck.variables, rgb, sparse))
    dt = time.perf_counter() - t0
    depth = np.asarray(res["depth"][0, ..., 0], np.float32)
    if not np.isfinite(depth).all():
        raise DataError(f"the network produced non-finite depth for {rgb_path} (a broken checkpoint?)")
    rec = {"name": name, "rgb": str(rgb_path), "sparse": str(sp_path), "height": shape[0], "width": shape[1],
           "seconds": dt, "sparse_points": int((s["sparse"] > 0).sum()),
           "sparse_nonfinite": st["sparse_nonfinite"],
           "depth_min": float(depth.min()), "depth_max": float(depth.max())}
    if gt_path is not None:
        rec["gt_nonfinite"] = st["gt_nonfinite"]
    if is_pr:       # sparse points the model cannot reach keep their measured values (prjax.depth)
        rec["beyond_range"] = depth_lib.beyond_range(s["sparse"][None], np.asarray(res["planes"]))[0]
        if rec["beyond_range"]["points"]:
            print(f"warning: {name}: {depth_lib.describe_beyond_range(rec['beyond_range'])}",
                  file=sys.stderr, flush=True)
    if depth.max() > 65535 / 256.0:
        say(f"warning: {name}: depth up to {depth.max():.1f} m is clipped to 255.996 m in the 16-bit PNG")
    if (nonpos := int((depth <= 0).sum())):
        rec["nonpositive_pixels"] = nonpos
        say(f"warning: {name}: {nonpos} pixel(s) have predicted depth <= 0 (down to {depth.min():.2f} m: "
            "the network reads out below its nearest plane - is the input far outside its training range?); "
            "they are 0 (= invalid) in the 16-bit PNG")
    png_depth = depth
    if min_confidence is not None:
        keep = np.asarray(res["confidence"][0, ..., 0]) >= min_confidence
        png_depth = np.where(keep, depth, np.float32(0))
        rec["kept_fraction"] = float(keep.mean())
    begin(f"{name}.png")
    viz.save_depth_png16(out / f"{name}.png", png_depth, text=PNG_MARK)
    if not kitti_submission:
        begin(f"{name}.npy")
        np.save(out / f"{name}.npy", depth)
        gt = s["gt"][..., 0] if gt_path is not None or holdout else None
        if gt is not None:
            rec.update(_errors(depth, gt))
            if "rmse" in rec:
                rec["baselines"] = {k: _errors(fill(s["sparse"])[..., 0], gt) for k, fill in bl.BASELINES.items()}
            if min_confidence is not None:
                rec.update({f"kept_{k}": v for k, v in _errors(depth, np.where(keep, gt, 0)).items()})
            rec["gt"] = str(gt_path) if gt_path is not None else f"holdout {holdout:g} of the sparse points"
        if panels:
            panel = viz.prediction_panel(
                s["rgb"], s["sparse"], depth,
                plane_index=np.asarray(res["plane_index"][0]) if is_pr else None,
                confidence=np.asarray(res["confidence"][0]) if is_pr else None,
                gt=gt, num_planes=int(ck.config.model.num_planes) if is_pr else None)
            begin(f"{name}_panel.png")
            viz.save_png(out / f"{name}_panel.png", panel, text=PNG_MARK)
    msg = f"{name}: {shape[1]}x{shape[0]}, {rec['sparse_points']} sparse points, {dt * 1e3:.0f} ms"
    if "kept_fraction" in rec:
        msg += f", {100 * rec['kept_fraction']:.1f} % of the pixels kept (confidence >= {min_confidence:g})"
    if "rmse" in rec:
        msg += (f", RMSE {rec['rmse']:.3f} m, MAE {rec['mae']:.3f} m (linear interpolation: RMSE "
                f"{rec['baselines']['linear']['rmse']:.3f} m)" + (" on held-out points" if holdout else ""))
    say(msg)
    return rec


def _errors(depth: np.ndarray, gt: np.ndarray) -> dict:
    """RMSE and MAE (m) of ``depth`` over the valid (> 0) ground truth ({} when there is none)."""
    valid = gt > 0
    if not valid.any():
        return {}
    err = depth[valid] - gt[valid]
    return {"rmse": float(np.sqrt(np.mean(err ** 2))), "mae": float(np.mean(np.abs(err)))}


if __name__ == "__main__":
    from prjax.tools.predict import main  # noqa: PLC0415 -- python -m prjax.predict; tools imports this module

    sys.exit(main())
