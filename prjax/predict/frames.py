"""The user's frames for :mod:`prjax.predict`: path triples matched by stem, read and checked.

Matching is the folder dataset's rule (:class:`prjax.data.folder.DepthFiles`); the checks are
:mod:`prjax.data.units` (a wrong ``--depth_scale``), an empty sparse map, and NaN / inf in ``.npy``
inputs (read as "no measurement", counted and reported).
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np

from prjax.data import units
from prjax.data.folder import DepthFiles, list_files, load_frame
from prjax.data.io import IMAGE_EXTS, read_intrinsics_txt
from prjax.errors import DataError, UsageError
from prjax.paths import absolute, not_found

__all__ = ["check_depth_scale", "check_min_confidence", "check_ply", "check_user_frames", "load_user_frame",
           "load_user_frames", "match_frames", "read_frame_intrinsics"]


def _list(folder: pathlib.Path, exts) -> list[pathlib.Path]:
    return list_files(folder, exts)


def match_frames(rgb, sparse, gt=None) -> list[tuple[pathlib.Path, pathlib.Path, pathlib.Path | None]]:
    """(rgb, sparse, gt or None) path triples from files or folders (matched by stem with
    :class:`prjax.data.folder.DepthFiles`, the rule of the folder dataset)."""
    rgb, sparse = absolute(rgb), absolute(sparse)
    gt = None if gt is None else absolute(gt)
    for what, p in (("--rgb", rgb), ("--sparse", sparse), ("--gt", gt)):
        if p is not None and not p.exists():
            raise DataError(f"{what}: {not_found(p, 'file or folder')}")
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
    samples: list[dict] = []
    return samples, _read_frames(frames, depth_scale, samples.append)


def check_user_frames(frames, depth_scale: float = 256.0) -> list[dict]:
    """The stats of every frame, read and checked as :func:`load_user_frames` does (the same ``warning:``
    lines), without keeping the frames: memory stays one frame's, however many frames there are."""
    return _read_frames(frames, depth_scale, lambda s: None)


def _read_frames(frames, depth_scale: float, keep) -> list[dict]:
    """Read and check every frame (``keep(sample)`` each), warn once per kind of problem; their stats."""
    stats = []
    for r, s_path, g in frames:
        st: dict = {}
        keep(load_user_frame(r, s_path, g, depth_scale, stats=st))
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
    return stats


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


def check_ply(ply: bool, intrinsics, kitti_submission: bool = False) -> None:
    """``--ply`` needs ``--intrinsics`` (the point cloud is K^-1 (u, v, 1) times depth) and is no part of the
    KITTI layout; ``--intrinsics`` is read for ``--ply`` only. A UsageError otherwise, before any work."""
    if ply and intrinsics is None:
        raise UsageError("--ply needs the camera intrinsics K: pass --intrinsics FILE (the 9 numbers of K, row by "
                         "row) or --intrinsics FOLDER (one <stem>.txt per frame)")
    if ply and kitti_submission:
        raise UsageError("--kitti_submission writes only the benchmark's PNGs: drop --ply (or --kitti_submission)")
    if intrinsics is not None and not ply:
        raise UsageError("--intrinsics is read for the point clouds of --ply only: add --ply, or drop --intrinsics")


def read_frame_intrinsics(intrinsics, frames) -> list[np.ndarray]:
    """K (3x3 float32, at the frame's resolution) of every frame from ``--intrinsics``: one file of the 9
    numbers (:func:`prjax.data.io.read_intrinsics_txt`, also a 3x4 projection) for all frames, or a folder of
    one ``<stem>.txt`` per frame, named by the RGB file's stem (the folder dataset's ``intrinsics/``)."""
    p = absolute(intrinsics)
    if p.is_file():
        ks = [read_intrinsics_txt(p)] * len(frames)
    elif p.is_dir():
        missing = [pathlib.Path(r).stem + ".txt" for r, _, _ in frames
                   if not (p / (pathlib.Path(r).stem + ".txt")).is_file()]
        if missing:
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise DataError(f"--intrinsics {p}: no {', '.join(missing[:3])}{more} (one <stem>.txt per frame)")
        ks = [read_intrinsics_txt(p / (pathlib.Path(r).stem + ".txt")) for r, _, _ in frames]
    else:
        raise DataError(f"--intrinsics: file or folder not found: {p}")
    for (r, _, _), k in zip(frames, ks):
        if not (np.isfinite(k).all() and k[0, 0] > 0 and k[1, 1] > 0 and np.allclose(k[2], (0, 0, 1))):
            raise DataError(f"--intrinsics for {pathlib.Path(r).name}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                            f"with fx, fy > 0, got {k.tolist()}")
    return ks
