"""The user's own frames: a folder of RGB images with sparse depth beside them.

Layout (frames matched by file stem; the first folder name found of each row is used)::

    <path>/
      image/ | rgb/                        <stem>.png | .jpg | .jpeg    colour image
      sparse/ | velodyne_raw/              <stem>.png | .npy            sparse depth (required)
      gt/ | groundtruth/ | groundtruth_depth/   <stem>.png | .npy       ground truth (optional)
      intrinsics/                          <stem>.txt                   9 numbers of K, row by row (optional)
      K.txt | intrinsics.txt               one K for every frame (optional)

Depth PNGs are 16-bit, metres = value / ``depth_scale`` (256 as KITTI; 1000 for
millimetre PNGs); ``.npy`` files hold float metres (NaN / inf read as 0).  0 = no
measurement.  When a ``gt`` folder exists every frame must have its ground truth; without
one ``gt`` is all zeros (no metric can be computed, prediction still works).  Without
intrinsics K is a placeholder: fx = fy = W, principal point at the image centre.

Matching (one rule for this dataset and ``prjax.predict``, :class:`DepthFiles`): the depth
file of an image has its stem, or its stem with KITTI's folder infix (``_image_`` /
``_velodyne_raw_`` / ``_groundtruth_depth_``) removed on both sides; two candidates (say
``f0.png`` and ``f0.npy``) are refused with a DataError naming both, never guessed.

Units (:mod:`prjax.data.units`): every frame read is checked against its ground truth and
for implausible depths (DataError); the dataset reads up to ``UNIT_CHECK_FRAMES`` frames,
spread over the folder, when it is built, so a wrong ``depth_scale`` stops or warns before
anything runs.

KITTI's ``lidar_frames`` (image/, velodyne_raw/, intrinsics/) reads as such a
folder.  ``load_frame`` reads one (rgb, sparse[, gt]) triple by file names.
With ``height`` / ``width`` set, frames are cropped to that size (``crop`` =
"center" | "bottom"; K shifted accordingly).
"""
from __future__ import annotations

import pathlib

import numpy as np

from prjax.data import units
from prjax.data.io import (IMAGE_EXTS, check_same_size, crop_intrinsics, crop_offsets, make_sample,
                           read_depth_counted, read_intrinsics_txt, read_rgb)
from prjax.errors import DataError
from prjax.paths import absolute

RGB_DIRS = ("image", "rgb")
SPARSE_DIRS = ("sparse", "velodyne_raw")
GT_DIRS = ("gt", "groundtruth", "groundtruth_depth")
DEPTH_EXTS = (".png", ".npy")
KITTI_INFIXES = ("_groundtruth_depth_", "_velodyne_raw_", "_image_")
UNIT_CHECK_FRAMES = 8      # frames a FolderDataset reads when it is built (prjax.data.units)


def frame_key(stem: str) -> str:
    """``stem`` with KITTI's folder infix removed, so image / velodyne_raw / groundtruth names match."""
    for tag in KITTI_INFIXES:
        if tag in stem:
            return stem.replace(tag, "_", 1)
    return stem


class DepthFiles:
    """The depth files (.png / .npy) of one folder, found by an image's stem (see the module docstring)."""

    def __init__(self, folder):
        self.folder = pathlib.Path(folder)
        self.by_stem: dict[str, list[pathlib.Path]] = {}
        self.by_key: dict[str, list[pathlib.Path]] = {}
        for f in sorted(self.folder.iterdir()):
            if f.suffix.lower() in DEPTH_EXTS and f.is_file():
                self.by_stem.setdefault(f.stem, []).append(f)
                self.by_key.setdefault(frame_key(f.stem), []).append(f)

    def find(self, stem: str) -> pathlib.Path | None:
        """The one depth file of the frame ``stem`` (None when there is none; DataError when two)."""
        found = self.by_stem.get(stem) or self.by_key.get(frame_key(stem)) or []
        if len(found) > 1:
            raise DataError(f"{len(found)} depth files for frame {stem} in {self.folder}: "
                            f"{', '.join(f.name for f in found)}; keep one (prjax does not guess which you mean)")
        return found[0] if found else None


def default_intrinsics(height: int, width: int) -> np.ndarray:
    """Placeholder K when none is given: fx = fy = width, centred principal point."""
    return np.array([[width, 0, (width - 1) / 2], [0, width, (height - 1) / 2], [0, 0, 1]], np.float32)


def _crop(sample_parts, height, width, crop, name):
    rgb, sparse, gt, K = sample_parts
    if not height and not width:
        return rgb, sparse, gt, K
    h, w = rgb.shape[:2]
    height, width = height or h, width or w
    y0, x0 = crop_offsets(h, w, height, width, crop, name)
    sl = (slice(y0, y0 + height), slice(x0, x0 + width))
    return rgb[sl], sparse[sl], gt[sl], crop_intrinsics(K, x0, y0)


def load_frame(rgb_path, sparse_path, gt_path=None, depth_scale: float = 256.0, K=None,
               height: int | None = None, width: int | None = None, crop: str = "center",
               name: str | None = None, stats: dict | None = None) -> dict:
    """One Sample from files: RGB image, sparse depth (16-bit PNG / depth_scale or .npy metres),
    optional ground truth, optional K (3x3 array or a path to a 9-number text file).

    The depth maps pass the unit checks of :func:`prjax.data.units.check_frame` (DataError).
    ``stats``, when given, receives ``sparse_nonfinite`` / ``gt_nonfinite`` (NaN / inf pixels
    of a .npy, read as 0) and ``units`` (:func:`prjax.data.units.frame_evidence`, None = fine).
    """
    rgb = read_rgb(rgb_path)
    sparse, sparse_nonfinite = read_depth_counted(sparse_path, depth_scale)
    check_same_size(rgb, sparse, "sparse depth", sparse_path)
    gt_nonfinite = 0
    if gt_path is not None:
        gt, gt_nonfinite = read_depth_counted(gt_path, depth_scale)
        check_same_size(rgb, gt, "ground truth", gt_path)
        units.check_frame(sparse, gt, sparse_path=sparse_path, gt_path=gt_path, scale=depth_scale)
    else:
        units.check_frame(sparse, None, sparse_path=sparse_path, scale=depth_scale)
        gt = np.zeros_like(sparse)
    if stats is not None:
        stats.update(sparse_nonfinite=sparse_nonfinite, gt_nonfinite=gt_nonfinite,
                     units=units.frame_evidence(sparse, sparse_path, depth_scale))
    if K is None:
        K = default_intrinsics(*rgb.shape[:2])
    elif isinstance(K, (str, pathlib.Path)):
        K = read_intrinsics_txt(K)
    K = np.asarray(K, np.float32).reshape(3, 3)
    name = name or pathlib.Path(rgb_path).stem
    rgb, sparse, gt, K = _crop((rgb, sparse, gt, K), height, width, crop, rgb_path)
    return make_sample(rgb, sparse, gt, K, name)


def _first_dir(root: pathlib.Path, names) -> pathlib.Path | None:
    for n in names:
        if (root / n).is_dir():
            return root / n
    return None


def _find(folder: pathlib.Path, stem: str, exts) -> pathlib.Path | None:
    for e in exts:
        p = folder / (stem + e)
        if p.is_file():
            return p
    return None


def check_units(frames, depth_scale: float = 256.0, max_frames: int = UNIT_CHECK_FRAMES) -> None:
    """Read up to ``max_frames`` (rgb, sparse, gt) triples spread over ``frames`` and apply the unit
    rules of :mod:`prjax.data.units`: DataError when one frame is clearly wrong, one warning line
    on stderr when some look like millimetres read with a smaller scale."""
    if not frames:
        return
    idx = sorted({int(i) for i in np.round(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))))})
    evidence = []
    for i in idx:
        rgb, sp, gt = frames[i][:3]
        st: dict = {}
        load_frame(rgb, sp, gt, depth_scale, K=np.eye(3), stats=st)
        evidence.append(st["units"])
    units.warn_units(evidence, depth_scale)


class FolderDataset:
    """Frames of a folder (see the module docstring); dataset protocol len / get(index, epoch).

    ``check_depth_units``: read a few frames now for the unit rules (:func:`check_units`); every
    frame read later still gets the per-frame checks of :func:`load_frame`.
    """

    def __init__(self, path, depth_scale: float = 256.0, height: int | None = None, width: int | None = None,
                 crop: str = "center", K=None, max_samples: int = 0, require_gt: bool = False,
                 check_depth_units: bool = True):
        self.root = absolute(path)
        if not self.root.is_dir():
            raise DataError(f"folder not found: {self.root}")
        rgb_dir = _first_dir(self.root, RGB_DIRS)
        sparse_dir = _first_dir(self.root, SPARSE_DIRS)
        if rgb_dir is None or sparse_dir is None:
            raise DataError(f"folder {self.root} needs an image/ (or rgb/) and a sparse/ (or velodyne_raw/) "
                            f"sub-folder with frames matched by file stem")
        gt_dir = _first_dir(self.root, GT_DIRS)
        if require_gt and gt_dir is None:
            raise DataError(f"folder {self.root} has no gt/ sub-folder but ground truth is required")
        k_dir = self.root / "intrinsics" if (self.root / "intrinsics").is_dir() else None
        k_all = next((self.root / n for n in ("K.txt", "intrinsics.txt") if (self.root / n).is_file()), None)
        images = sorted(p for p in rgb_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.is_file())
        if not images:
            raise DataError(f"empty folder: no images ({'/'.join(IMAGE_EXTS)}) in {rgb_dir}")
        self.frames = []
        sparse_files = DepthFiles(sparse_dir)
        gt_files = DepthFiles(gt_dir) if gt_dir is not None else None
        for img in images:
            sp = sparse_files.find(img.stem)
            if sp is None:
                raise DataError(f"no sparse depth for {img.name}: expected {sparse_dir / (img.stem + '.png')} "
                                f"or .npy")
            gt = None
            if gt_files is not None:
                gt = gt_files.find(img.stem)
                if gt is None:
                    raise DataError(f"no ground truth for {img.name}: expected {gt_dir / (img.stem + '.png')} "
                                    f"or .npy")
            kf = _find(k_dir, img.stem, (".txt",)) if k_dir is not None else None
            self.frames.append((img, sp, gt, kf or k_all))
        if max_samples and max_samples > 0:
            self.frames = self.frames[:max_samples]
        self.depth_scale = float(depth_scale)
        self.height, self.width, self.crop = height, width, crop
        self.K = None if K is None else np.asarray(K, np.float32)
        self.has_gt = gt_dir is not None
        if check_depth_units:
            check_units(self.frames, self.depth_scale)

    def __len__(self) -> int:
        return len(self.frames)

    def get(self, index: int, epoch: int = 0) -> dict:
        img, sp, gt, kf = self.frames[index]
        K = self.K if self.K is not None else kf
        return load_frame(img, sp, gt, self.depth_scale, K, self.height, self.width, self.crop, name=img.stem)

    def __getitem__(self, index: int) -> dict:
        return self.get(index)
