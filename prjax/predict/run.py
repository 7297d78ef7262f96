"""The prediction run of :mod:`prjax.predict`: every frame through the network, its files written and
recorded in ``predictions.json`` as it goes (so that an interrupted run can continue)."""
from __future__ import annotations

import concurrent.futures
import contextlib
import pathlib
import signal
import sys
import time

import jax
import ml_collections
import numpy as np

from prjax import baselines as bl
from prjax import depth as depth_lib
from prjax import viz
from prjax.checkpoint import folder_lock
from prjax.data.pipeline import Holdout
from prjax.data.sparse import holdout_unscored
from prjax.errors import Interrupted, OutputError, StopSignals, UsageError
from prjax.paths import absolute, atomic_path, write_failure
from prjax.predict.frames import (check_min_confidence, check_ply, check_user_frames, load_user_frame,
                                  read_frame_intrinsics)
from prjax.predict.outdir import PNG_MARK, PREDICTIONS_FILE, check_out_dir, finished_earlier, output_names, write_json
from prjax.predict.ply import depth_to_points, write_ply
from prjax.readout import INFERENCE_KEYS, read_out

__all__ = ["predict_frames"]

_WARM: dict[int, set] = {}   # frame sizes each cached read-out has been compiled for


def predict_frames(ck, frames, out_dir, *, depth_scale: float = 256.0, kitti_submission: bool = False,
                   panels: bool = True, min_confidence: float | None = None, overwrite: bool = False,
                   holdout: float = 0.0, verbose: bool = True, ply: bool = False, intrinsics=None,
                   pipeline: bool = False) -> list[dict]:
    """Run the network of ``ck`` (a :class:`prjax.checkpoint.Checkpoint`) on path triples, write the outputs.

    Every frame is read and checked before the first prediction, and the output folder too
    (:func:`check_out_dir`: no input file in it, no file predict did not write replaced unless
    ``overwrite``), so bad input stops the run before anything is written. Returns one record per
    frame (also in predictions.json). ``min_confidence``: see the module docstring (PR-Net only;
    a UsageError otherwise). ``holdout`` > 0: a seeded fraction of each frame's points is held out of
    its input and scores the prediction (:class:`prjax.data.pipeline.Holdout`, the rule of evaluate's
    ``--holdout``), for sparse data without ground truth. ``ply``: a coloured point cloud ``<name>.ply`` per
    frame (:mod:`prjax.predict.ply`) with K from ``intrinsics`` (:func:`read_frame_intrinsics`), pixels under
    ``min_confidence`` left out.

    Each frame is read again when it is predicted, so only the frame being predicted (and with ``pipeline`` the
    next) is in memory, however many frames there are. ``pipeline``: frame i+1 is read and its read-out's host
    work done (:meth:`prjax.readout.ReadOut.prepare`: the linear fills, the resizes, the flat weights) in a
    background thread while the network runs on frame i; the same files as without. Not the default: on
    2 cores, where the network's threads use both, it was 1.3x slower (bench/RESULTS.md, 2026-12-25).
    """
    say = print if verbose else (lambda *a, **k: None)
    check_ply(ply, intrinsics, kitti_submission)
    min_confidence = check_min_confidence(min_confidence, ck)
    if min_confidence is not None and kitti_submission:
        raise UsageError("--min_confidence leaves pixels empty, but the KITTI benchmark expects a dense depth map "
                         "for every pixel: drop one of --min_confidence and --kitti_submission")
    out = absolute(out_dir)
    outputs = output_names(frames, kitti_submission=kitti_submission, panels=panels, ply=ply)
    names = _frame_names(outputs)
    out_args = dict(kitti_submission=kitti_submission, panels=panels, overwrite=overwrite, ply=ply)
    check_out_dir(frames, out, **out_args)             # before reading the frames: a bad --out stops at once
    stats, read = _check_frames(frames, depth_scale, holdout)
    ks = read_frame_intrinsics(intrinsics, frames) if ply else [None] * len(frames)
    head = {"checkpoint": str(ck.path), "step": ck.step, "depth_png_scale": 256.0, "min_confidence": min_confidence,
            "depth_scale": float(depth_scale), "holdout": float(holdout) or None,
            "intrinsics": str(absolute(intrinsics)) if ply else None}
    ro = read_out(ml_collections.FrozenConfigDict(ck.config.model), INFERENCE_KEYS)
    options = dict(is_pr=ck.name == "prnet", kitti_submission=kitti_submission, panels=panels,
                   min_confidence=min_confidence, holdout=holdout, say=say)
    with _locked(out):       # one predict per folder; checked again under the lock (a run that finished meanwhile)
        earlier = check_out_dir(frames, out, **out_args)
        done = {} if kitti_submission else finished_earlier(out, head, frames, names, outputs, say)
        listing = _Listing(out, head, kitti_submission, records=[done[n] for n in names if n in done],
                           written=set(earlier) | {f for fs, n in zip(outputs, names) if n in done for f in fs})

        def prepare(i):      # the host's work before the network (in the background thread when pipelined)
            t0 = time.perf_counter()
            s = read(i)
            t1 = time.perf_counter()
            prep = ro.prepare(s["rgb"][None], s["sparse"][None])
            return s, prep, time.perf_counter() - t1, t1 - t0

        def predict(i, prepared):
            return _predict_frame(ck, ro, _WARM.setdefault(id(ro), set()), frames[i], prepared, stats[i], names[i],
                                  out, listing.written.add, K=ks[i], **options)

        todo = [i for i, n in enumerate(names) if n not in done]
        stopped = _predict_all(listing, outputs, names, predict, _prefetched(todo, prepare, pipeline))
    if stopped is not None:
        n_rec = len(listing.records)
        where = (f"{PREDICTIONS_FILE} in {out} lists the {n_rec} frame(s) written; run the same command to "
                 f"continue with the other {len(names) - n_rec}") if not kitti_submission else (
                 f"their PNGs are in {out}; the same command predicts all frames again")
        if n_rec == len(names):      # the signal came during the last frame, which was finished
            where = f"the signal came during the last frame, which was finished: all are written to {out}"
        raise Interrupted(f"{signal.Signals(stopped).name} after {n_rec} of {len(names)} frames: {where}",
                          exit_code=128 + int(stopped))
    say(f"wrote {len(listing.records) - len(done)} frame(s) to {out}")
    return listing.records


@contextlib.contextmanager
def _locked(out: pathlib.Path):
    """Within: ``out`` exists and is locked (:func:`prjax.checkpoint.folder_lock`); another predict writing it:
    :class:`~prjax.errors.FolderBusyError`, one line."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the output folder {out}: {e}") from e
    with folder_lock(out, f"the output folder {out} is in use by another prjax predict: wait for it to finish, "
                          "or choose another --out"):
        yield


def _frame_names(outputs) -> list[str]:
    """Each frame's output name (its first file without ".png"); a UsageError when two frames share one."""
    names = [files[0][:-len(".png")] for files in outputs]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise UsageError(f"several input frames share the output name(s) {dup[:3]}; rename them")
    return names


def _check_frames(frames, depth_scale: float, holdout: float):
    """(stats of every frame, ``read(i)`` -> frame i's sample): every frame read and checked here, before any
    prediction, and read again by ``read`` when it is predicted (so that memory holds one frame, not all); with
    ``holdout`` the held-out points are its ground truth."""
    held = None
    if holdout:
        held = Holdout(None, holdout)
        if any(g is not None for _, _, g in frames):
            raise UsageError("--holdout scores on held-out sparse points instead of the ground truth: drop --gt")
    stats = check_user_frames(frames, depth_scale)

    def read(i: int) -> dict:
        s = load_user_frame(*frames[i], depth_scale)
        return s if held is None else held.apply(s, i)
    return stats, read


def _prefetched(todo, prepare, pipeline: bool):
    """``(i, prepare(i))`` for each frame ``i`` of ``todo`` in turn; with ``pipeline``, ``prepare`` of the next frame
    runs in a background thread while the caller works on this one. Closing the generator (a stopped run)
    cancels what was not begun and waits for what was."""
    if not pipeline:
        for i in todo:
            yield i, prepare(i)
        return
    pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="prjax-predict-prefetch")
    try:
        nxt = pool.submit(prepare, todo[0]) if todo else None
        for k, i in enumerate(todo):
            cur, nxt = nxt, pool.submit(prepare, todo[k + 1]) if k + 1 < len(todo) else None
            yield i, cur.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


class _Listing:
    """``predictions.json`` of a run: the header, the finished frames' records and every file written in
    the folder (rewritten before each frame, so that it lists that frame's files before they exist)."""

    def __init__(self, out: pathlib.Path, head: dict, kitti_submission: bool, records: list, written: set):
        self.out, self.head, self.kitti = out, head, kitti_submission
        self.records, self.written = records, written
        if not kitti_submission:
            self.written.add(PREDICTIONS_FILE)

    def write(self, pending=(), complete: bool = False) -> None:
        """predictions.json: the finished frames and the files written (+ ``pending``: those about to be)."""
        if not self.kitti:
            write_json(self.out / PREDICTIONS_FILE, {**self.head, "complete": complete, "frames": self.records,
                                                     "files": sorted(self.written | set(pending))})


def _predict_all(listing: _Listing, outputs, names, predict, prepared) -> int | None:
    """Predict the frames ``prepared`` yields (``(i, its host work)`` each in turn; ``predict(i, host work)`` ->
    record) under :class:`StopSignals`; returns the signal that stopped the run between two frames or came
    during the last one, or None. predictions.json says what was written, whatever happens (a second signal, a
    failed write)."""
    try:
        try:
            listing.out.mkdir(parents=True, exist_ok=True)
            with StopSignals() as stop, contextlib.closing(prepared):   # SIGINT / SIGTERM: finish the frame,
                for i, pre in prepared:                                      # record, stop
                    if stop.signum is not None:
                        break
                    # this frame's files are listed before the first is written (a SIGKILL leaves them
                    # listed: see check_out_dir); its record once all are written
                    listing.write(pending=outputs[i])
                    listing.records.append(predict(i, pre))
                stopped = stop.signum      # also one that came during the last frame: said, not swallowed
            listing.records.sort(key=lambda r: names.index(r["name"]))
            listing.write(complete=len(listing.records) == len(names))
        except BaseException:      # a second signal, a failed write: predictions.json says what was written
            with contextlib.suppress(OSError):
                listing.write()
            raise
    except OSError as e:
        why = str(e) if isinstance(e, OutputError) else write_failure(e, e.filename or listing.out)
        raise OutputError(f"cannot write the predictions in {listing.out}: {why}") from e
    return stopped


def _predict_frame(ck, ro, seen, frame, prepared, st, name, out, begin, *, is_pr, kitti_submission, panels,
                   min_confidence, holdout, say, K=None) -> dict:
    """Predict one frame (``prepared``: its sample, its read-out's host work and their seconds), write its files
    (``begin(file name)`` before each) and return its record."""
    rgb_path, sp_path, gt_path = frame
    s, prep, prep_s, read_s = prepared
    res, depth, dt = _run_network(ck, ro, seen, prep, rgb_path, say)
    shape = tuple(s["rgb"].shape[:2])
    rec = {"name": name, "rgb": str(rgb_path), "sparse": str(sp_path), "height": shape[0], "width": shape[1],
           "seconds": dt + prep_s, "read_seconds": read_s, "sparse_points": int((s["sparse"] > 0).sum()),
           "sparse_nonfinite": st["sparse_nonfinite"],
           "depth_min": float(depth.min()), "depth_max": float(depth.max())}
    if gt_path is not None:
        rec["gt_nonfinite"] = st["gt_nonfinite"]
    _check_depth(rec, s, res, depth, name, is_pr, say)
    png_depth, keep = depth, None
    if min_confidence is not None:
        keep = np.asarray(res["confidence"][0, ..., 0]) >= min_confidence
        png_depth = np.where(keep, depth, np.float32(0))
        rec["kept_fraction"] = float(keep.mean())
    begin(f"{name}.png")
    with atomic_path(out / f"{name}.png") as tmp:     # a full disk leaves no truncated file (nor the temporary)
        viz.save_depth_png16(tmp, png_depth, text=PNG_MARK)
    if not kitti_submission:
        begin(f"{name}.npy")
        with atomic_path(out / f"{name}.npy") as tmp:
            np.save(tmp, depth)
        gt = s["gt"][..., 0] if gt_path is not None or holdout else None
        if gt is not None:
            _score(rec, s, depth, gt, keep, gt_path, holdout)
        if panels:
            panel = viz.prediction_panel(
                s["rgb"], s["sparse"], depth,
                plane_index=np.asarray(res["plane_index"][0]) if is_pr else None,
                confidence=np.asarray(res["confidence"][0]) if is_pr else None,
                gt=gt, num_planes=int(ck.config.model.num_planes) if is_pr else None,
                planes=np.asarray(res["planes"][0]) if is_pr else None)
            begin(f"{name}_panel.png")
            with atomic_path(out / f"{name}_panel.png") as tmp:
                viz.save_png(tmp, panel, text=PNG_MARK)
        if K is not None:
            begin(f"{name}.ply")
            cloud = depth_to_points(depth, K, s["rgb"], keep=keep,
                                    confidence=np.asarray(res["confidence"][0, ..., 0]) if is_pr else None)
            write_ply(out / f"{name}.ply", cloud)
            rec["ply_points"] = int(len(cloud["xyz"]))
    say(_frame_line(rec, name, min_confidence, holdout))
    return rec


def _run_network(ck, ro, seen: set, prep, rgb_path, say):
    """(outputs, depth (H, W) float32 m, seconds) of the network and the rest of the read-out on one frame
    (``prep``: :meth:`prjax.readout.ReadOut.prepare`'s); the first call at a frame size compiles each pass
    (timed apart, so that the seconds are the prediction's)."""
    shape = tuple(prep.frame_size)
    if shape not in seen:
        t0 = time.perf_counter()
        jax.block_until_ready(ro.network(ck.variables, prep))
        say(f"compiled for {shape[1]}x{shape[0]} (WxH) in {time.perf_counter() - t0:.1f} s")
        seen.add(shape)
    t0 = time.perf_counter()
    res = jax.block_until_ready(ro.finish(prep, ro.network(ck.variables, prep)))
    dt = time.perf_counter() - t0
    depth = np.asarray(res["depth"][0, ..., 0], np.float32)
    depth_lib.check_finite(depth, str(rgb_path))
    return res, depth, dt


def _check_depth(rec: dict, s: dict, res, depth: np.ndarray, name: str, is_pr: bool, say) -> None:
    """Record and report what the 16-bit PNG cannot hold and the sparse points beyond the model's range."""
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


def _score(rec: dict, s: dict, depth: np.ndarray, gt: np.ndarray, keep, gt_path, holdout: float) -> None:
    """RMSE / MAE of the network and the baselines on the frame's ground truth (or held-out points)."""
    rec.update(_errors(depth, gt))
    if "rmse" in rec:
        rec["baselines"] = {k: _errors(fill(s["sparse"])[..., 0], gt) for k, fill in bl.BASELINES.items()}
    if keep is not None:
        rec.update({f"kept_{k}": v for k, v in _errors(depth, np.where(keep, gt, 0)).items()})
    rec["gt"] = str(gt_path) if gt_path is not None else f"holdout {holdout:g} of the sparse points"
    if holdout and "rmse" not in rec:     # too few points to hold any out: said per frame, not silent
        rec["not_scored"] = holdout_unscored(int((s["sparse"] > 0).sum()), holdout)


def _frame_line(rec: dict, name: str, min_confidence, holdout: float) -> str:
    msg = f"{name}: {rec['width']}x{rec['height']}, {rec['sparse_points']} sparse points, {rec['seconds'] * 1e3:.0f} ms"
    if "kept_fraction" in rec:
        msg += f", {100 * rec['kept_fraction']:.1f} % of the pixels kept (confidence >= {min_confidence:g})"
    if "rmse" in rec:
        msg += (f", RMSE {rec['rmse']:.3f} m, MAE {rec['mae']:.3f} m (linear interpolation: RMSE "
                f"{rec['baselines']['linear']['rmse']:.3f} m)" + (" on held-out points" if holdout else ""))
    elif rec.get("not_scored"):
        msg += f", {rec['not_scored']}"
    return msg


def _errors(depth: np.ndarray, gt: np.ndarray) -> dict:
    """RMSE and MAE (m) of ``depth`` over the valid (> 0) ground truth ({} when there is none)."""
    valid = gt > 0
    if not valid.any():
        return {}
    err = depth[valid] - gt[valid]
    return {"rmse": float(np.sqrt(np.mean(err ** 2))), "mae": float(np.mean(np.abs(err)))}
