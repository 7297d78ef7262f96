"""The user's own frames: a folder of RGB images with sparse depth and / or ground truth beside them.

Layout (frames matched by file stem; the first folder name found of each row is used)::

    <path>/
      image/ | rgb/                        <stem>.png | .jpg | .jpeg    colour image
      sparse/ | velodyne_raw/              <stem>.png | .npy            sparse depth (or drawn from gt/, below)
      gt/ | groundtruth/ | groundtruth_depth/   <stem>.png | .npy       ground truth (optional with sparse/)
      intrinsics/                          <stem>.txt                   9 numbers of K, row by row (optional)
      K.txt | intrinsics.txt               one K for every frame (optional)

The sparse input: a folder's ``sparse/`` when it has one; a folder without one (an RGB-D
recording: RGB plus a dense or semi-dense depth map) has its points drawn from ``gt/``
(``sparse``, ``config.data.sparse``: ``"lidar"`` simulates a scan of ``gt/`` with K, anything
else draws the patterns below). The draws are those of the synthetic data (:func:`prjax.data.sparse.draw_training_sparse`):
training frames get ``num_sparse`` points, or a density from ``density_range``, in a pattern of
``patterns``, seeded by (seed, frame, epoch), so a resumed run sees the same draws; validation
frames get ``num_sparse`` points in ``eval_pattern`` from :func:`prjax.data.sparse.eval_rng`
(seed, frame), the same in every evaluation. Holes (0) in the ground truth are no measurement:
no point is drawn there and no loss or metric counts them.

Learning from scans alone (``config.data.holdout_fraction`` = F > 0, or ``mix_holdout_fraction`` for a
mixed-in folder; :func:`prjax.data.pipeline._scan_targets`): a folder of ``rgb/`` + ``sparse/`` and no
``gt/`` (LiDAR scans) trains on its own points. Every training sample, after its crop and flip, holds
out a seeded F of its sparse points as its target and feeds the rest as its input, drawn anew per
(seed, frame, epoch) (:class:`prjax.data.pipeline.Holdout`); the loss counts only the target's
pixels (gt = 0 counts for nothing). A folder with ``gt/`` (a second sensor) trains on gt/ when F = 0
and on the held-out points when F > 0; a folder without gt/ and F = 0 cannot train (a DataError naming
the setting). Validation without gt/ is ``--holdout F``'s protocol (seeded by the frame alone, the same
points every time and for every run), and so is the linear interpolation it reports. What this
supervision cannot teach: the held-out points lie on the same scan lines as the input, so the network is never scored
between scan lines or where the LiDAR never reaches (sky, the top of the frame), and a scan's own
errors (background points showing through near edges, seen from the LiDAR's other viewpoint) are
targets too.

A split by name (``frames`` / ``exclude``; ``config.data.train_frames`` / ``val_frames``): each
entry is a frame name (file stem), a range ``first-last`` (inclusive, in sorted-name order; numbers
of one width sort as numbers) or a glob (``seq1_*``); an entry that matches no frame is an error.

Training augmentation (``augment``, the paper's NYU recipe after sparse-to-dense,
:func:`prjax.data.io.scale_rotate_crop`): zoom s in [1, 1.5] (depth / s), rotation in [-5, 5] deg,
a random window of (height, width), horizontal flip, colour jitter; each switchable. With a given
``sparse/`` map only the flip and an integer crop apply (a resampled map would invent points).
``long_side`` > 0 first resizes every frame so its long side has that many pixels (RGB area,
ground truth nearest, each sparse point to the pixel it falls in, K scaled), e.g. to train at the working
size of ``model.inference_max_side``. ``zoom_range=(lo, hi)`` (training with ``augment``) then resizes each
frame by a factor drawn log-uniform in [lo, hi] per (frame, epoch), the same way: the focal length times the
factor, depth unchanged, a scan's points kept, so a zoom below 1 makes the input denser (another rig's
camera and LiDAR resolution).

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
anything runs (without ``sparse/`` the ground-truth PNGs are what the millimetre rule looks at).

KITTI's ``lidar_frames`` (image/, velodyne_raw/, intrinsics/) reads as such a
folder.  ``load_frame`` reads one (rgb, sparse[, gt]) triple by file names.
With ``height`` / ``width`` set, frames are cropped to that size (``crop`` =
"center" | "bottom"; K shifted accordingly).
"""
from __future__ import annotations

import fnmatch
import math
import pathlib

import numpy as np

from prjax.data import units
from prjax.data.io import (IMAGE_EXTS, check_same_size, color_jitter, crop_intrinsics, crop_offsets, draw_zoom,
                           flip_intrinsics, image_size, make_sample, read_depth, read_depth_counted, read_intrinsics_txt,
                           read_rgb, resize_frame, scale_rotate_crop, working_size, zoom_range_of)
from prjax.data.sparse import PATTERNS, draw_training_sparse, eval_rng, lidar_sparse, pattern_sparse
from prjax.data.sensor import photometric
from prjax.errors import DataError
from prjax.paths import absolute, is_dangling, not_found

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


def list_files(folder, exts) -> list[pathlib.Path]:
    """The files of ``folder`` whose suffix is one of ``exts``, sorted; a dangling symbolic link among them is a
    DataError naming its target (skipping it would lose a frame without a word)."""
    found = sorted(p for p in pathlib.Path(folder).iterdir() if p.suffix.lower() in exts)
    for p in found:
        if is_dangling(p):
            raise DataError(not_found(p))
    return [p for p in found if p.is_file()]


class DepthFiles:
    """The depth files (.png / .npy) of one folder, found by an image's stem (see the module docstring)."""

    def __init__(self, folder):
        self.folder = pathlib.Path(folder)
        self.by_stem: dict[str, list[pathlib.Path]] = {}
        self.by_key: dict[str, list[pathlib.Path]] = {}
        for f in list_files(self.folder, DEPTH_EXTS):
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
               name: str | None = None, stats: dict | None = None, scale_flag: str = units.DEFAULT_FLAG) -> dict:
    """One Sample from files: RGB image, sparse depth (16-bit PNG / depth_scale or .npy metres),
    optional ground truth, optional K (3x3 array or a path to a 9-number text file).

    The depth maps pass the unit checks of :func:`prjax.data.units.check_frame` (DataError; its advice names
    ``scale_flag``, the option of the command that sets ``depth_scale``).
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
        units.check_frame(sparse, gt, sparse_path=sparse_path, gt_path=gt_path, scale=depth_scale, flag=scale_flag)
    else:
        units.check_frame(sparse, None, sparse_path=sparse_path, scale=depth_scale, flag=scale_flag)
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


def _range_key(name: str):
    """Sort key of a frame name in ranges: numbers of one width compare as numbers, the rest as text."""
    return (0, int(name), "") if name.isdigit() else (1, 0, name)


def select_frames(stems, spec, what: str = "frames") -> set:
    """The names of ``stems`` that ``spec`` selects (module docstring: names, ``first-last`` ranges,
    globs); DataError for an entry that selects nothing (a typo would otherwise empty a split)."""
    stems = list(stems)
    chosen: set = set()
    for item in spec:
        item = str(item).strip()
        if not item:
            continue
        if item in stems:
            hit = {item}
        elif any(ch in item for ch in "*?["):
            hit = set(fnmatch.filter(stems, item))
        elif item.count("-") == 1:
            lo, hi = (_range_key(x.strip()) for x in item.split("-"))
            hit = {n for n in stems if lo <= _range_key(n) <= hi}
        else:
            hit = set()
        if not hit:
            raise DataError(f"{what}: {item!r} matches no frame (names such as {', '.join(stems[:3])}; a range "
                            "is first-last, inclusive)")
        chosen |= hit
    return chosen


def check_units(frames, depth_scale: float = 256.0, max_frames: int = UNIT_CHECK_FRAMES,
                scale_flag: str = units.DEFAULT_FLAG) -> None:
    """Read up to ``max_frames`` (rgb, sparse, gt) triples spread over ``frames`` and apply the unit
    rules of :mod:`prjax.data.units`: DataError when one frame is clearly wrong, one warning line
    on stderr when some look like millimetres read with a smaller scale (``sparse`` None: the
    ground truth is looked at instead)."""
    if not frames:
        return
    idx = sorted({int(i) for i in np.round(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))))})
    evidence = []
    for i in idx:
        rgb, sp, gt = frames[i][:3]
        if sp is None:
            depth = read_depth(gt, depth_scale)
            units.check_frame(None, depth, sparse_path=None, gt_path=gt, scale=depth_scale, flag=scale_flag)
            evidence.append(units.frame_evidence(depth, gt, depth_scale))
            continue
        st: dict = {}
        load_frame(rgb, sp, gt, depth_scale, K=np.eye(3), stats=st, scale_flag=scale_flag)
        evidence.append(st["units"])
    units.warn_units(evidence, depth_scale, what="depth" if frames[idx[0]][1] is None else "sparse depth",
                     flag=scale_flag)


def _match_files(images, sparse_dir, gt_dir, k_dir, k_all) -> list[tuple]:
    """(image, sparse or None, gt or None, K file or None) per image, matched by stem; DataError for a missing one."""
    sparse_files = DepthFiles(sparse_dir) if sparse_dir is not None else None
    gt_files = DepthFiles(gt_dir) if gt_dir is not None else None
    frames = []
    for img in images:
        sp = None
        if sparse_files is not None:
            sp = sparse_files.find(img.stem)
            if sp is None:
                raise DataError(f"no sparse depth for {img.name}: expected {sparse_dir / (img.stem + '.png')} or .npy")
        gt = None
        if gt_files is not None:
            gt = gt_files.find(img.stem)
            if gt is None:
                raise DataError(f"no ground truth for {img.name}: expected {gt_dir / (img.stem + '.png')} or .npy")
        kf = _find(k_dir, img.stem, (".txt",)) if k_dir is not None else None
        frames.append((img, sp, gt, kf or k_all))
    return frames


def check_sizes(frames) -> list:
    """Every frame's sparse depth and ground truth have its image's size, read from the file headers
    (:func:`prjax.data.io.image_size`: no decoding, so every frame is checked when the dataset is built, not
    when training first draws it); one DataError naming the first frame that differs. Returns each frame's
    image (H, W), None where the header is not read."""
    sizes = []
    for img, sp, gt, *_ in frames:
        size = image_size(img)
        sizes.append(size)
        if size is None:
            continue
        for what, path in (("sparse depth", sp), ("ground truth", gt)):
            other = image_size(path) if path is not None else None
            if other is not None and other != size:
                raise DataError(f"frame {img.stem}: RGB and {what} have different sizes: rgb {size[1]}x{size[0]}, "
                                f"{what} {other[1]}x{other[0]} (W x H): {path}")
    return sizes


def check_one_size(frames, sizes, field: str) -> None:
    """Every frame's image has one size (``sizes``, :func:`check_sizes`'s): frames batched whole, for ``field``;
    one DataError naming two frames that differ."""
    first = None
    for (img, *_), size in zip(frames, sizes):
        if size is None:
            continue
        if first is None:
            first = (img.stem, size)
        elif size != first[1]:
            raise DataError(f"{field}: the frames have different sizes ({first[0]} {first[1][1]}x{first[1][0]}, "
                            f"{img.stem} {size[1]}x{size[0]}, W x H) and are batched whole; name frames of one size "
                            f"or set {field}=False")


SPARSE_SOURCES = ("given", "uniform", "lidar")
AUG_SCALE = (1.0, 1.5)      # the NYU recipe: zoom range, rotation (deg), colour jitter strength
AUG_ROTATE = 5.0


class FolderDataset:
    """Frames of a folder (see the module docstring); dataset protocol len / get(index, epoch).

    ``check_depth_units``: read a few frames now for the unit rules (:func:`check_units`); every
    frame read later still gets the per-frame checks of :func:`load_frame`. ``train``: the
    training split (new sparse draws and augmentation every epoch); otherwise evaluation draws.
    """

    def __init__(self, path, depth_scale: float = 256.0, height: int | None = None, width: int | None = None,
                 crop: str = "center", K=None, max_samples: int = 0, require_gt: bool = False,
                 check_depth_units: bool = True, *, frames=(), exclude=(), train: bool = False, seed: int = 0,
                 sparse: str = "given", num_sparse: int = 500, density_range=(0.0, 0.0), patterns=("uniform",),
                 eval_pattern: str = "uniform", long_side: int = 0, augment: bool = False,
                 aug_scale: bool = True, aug_rotate: bool = True, aug_flip: bool = True, aug_color: bool = True,
                 zoom_range=(1.0, 1.0), appearance: bool = False, scale_flag: str = units.DEFAULT_FLAG):
        self.root = absolute(path)
        if not self.root.is_dir():
            raise DataError(not_found(self.root, "folder"))
        if sparse not in SPARSE_SOURCES:
            raise DataError(f"sparse input {sparse!r}: expected one of {SPARSE_SOURCES}")
        if not (depth_scale > 0 and np.isfinite(depth_scale)):
            raise DataError(f"depth_scale must be a positive number (16-bit PNG value per metre), got {depth_scale}")
        rgb_dir = _first_dir(self.root, RGB_DIRS)
        sparse_dir = _first_dir(self.root, SPARSE_DIRS)
        gt_dir = _first_dir(self.root, GT_DIRS)
        if rgb_dir is None or (sparse_dir is None and gt_dir is None):
            raise DataError(f"folder {self.root} needs an image/ (or rgb/) sub-folder and a sparse/ (or "
                            f"velodyne_raw/) or a gt/ one (the points are then drawn from it), with frames "
                            "matched by file stem")
        if require_gt and gt_dir is None:
            raise DataError(f"folder {self.root} has no gt/ sub-folder but ground truth is required")
        self.draw = sparse_dir is None
        k_dir = self.root / "intrinsics" if (self.root / "intrinsics").is_dir() else None
        k_all = next((self.root / n for n in ("K.txt", "intrinsics.txt") if (self.root / n).is_file()), None)
        images = list_files(rgb_dir, IMAGE_EXTS)
        if not images:
            raise DataError(f"empty folder: no images ({'/'.join(IMAGE_EXTS)}) in {rgb_dir}")
        stems = [p.stem for p in images]
        if frames or exclude:
            keep = select_frames(stems, frames, "frames") if frames else set(stems)
            keep -= select_frames(stems, exclude, "excluded frames") if exclude else set()
            images = [p for p in images if p.stem in keep]
            if not images:
                raise DataError(f"no frame of {rgb_dir} is left by the selection frames={tuple(frames)} "
                                f"exclude={tuple(exclude)}")
        self.frames = _match_files(images, None if self.draw else sparse_dir, gt_dir, k_dir, k_all)
        if max_samples and max_samples > 0:
            self.frames = self.frames[:max_samples]
        self.image_sizes = check_sizes(self.frames)     # (H, W) per frame, from the file headers
        self.depth_scale, self.scale_flag = float(depth_scale), scale_flag
        self.height, self.width, self.crop = height, width, crop
        self.K = None if K is None else np.asarray(K, np.float32)
        self.has_gt = gt_dir is not None
        self.sparse_source = "given" if not self.draw else ("lidar" if sparse == "lidar" else "patterns")
        self.train, self.seed, self.num_sparse = bool(train), int(seed), int(num_sparse)
        self.density_range, self.patterns = tuple(float(x) for x in density_range), tuple(patterns)
        bad = [p for p in self.patterns + (eval_pattern,) if p not in PATTERNS]
        if bad or not self.patterns:
            raise DataError(f"sparse patterns must be a non-empty subset of {PATTERNS}, got {self.patterns} / "
                            f"{eval_pattern!r}")
        self.eval_pattern, self.long_side = eval_pattern, int(long_side or 0)
        self.augment = bool(augment) and self.train
        self.aug = dict(scale=bool(aug_scale), rotate=bool(aug_rotate), flip=bool(aug_flip), color=bool(aug_color),
                        appearance=bool(appearance))
        self.zoom_range = zoom_range_of(zoom_range)
        if self.draw and self.num_sparse <= 0 and not (self.train and self.density_range[1] > 0):
            raise DataError(f"drawing the sparse input needs num_sparse > 0, got {num_sparse}")
        if self.augment and self.height and self.width:
            self._check_crop_fits()
        if check_depth_units:
            check_units(self.frames, self.depth_scale, scale_flag=scale_flag)

    def _check_crop_fits(self) -> None:
        """Training windows: every frame, at the smallest zoom of ``zoom_range`` (after ``long_side``), holds the
        crop; else one DataError now (not at the step that first draws that zoom, which a seeded resume repeats)."""
        H, W = int(self.height), int(self.width)
        lo = self.zoom_range[0] if self.zoom_range != (1.0, 1.0) else 1.0
        for (img, *_), size in zip(self.frames, self.image_sizes):
            if size is None:
                continue
            h, w = working_size(*size, self.long_side) if self.long_side else size
            zh, zw = (max(1, int(round(n * lo))) for n in (h, w))
            if zh >= H and zw >= W:
                continue
            need = math.ceil(100 * max((H - 0.5) / h, (W - 0.5) / w)) / 100
            at = f" is {zw}x{zh} at the smallest zoom of data.zoom_range={self.zoom_range}," if lo != 1.0 else " is"
            fix = (f"raise data.zoom_range's low end to at least {need:.2f} (its frames need a zoom >= {need:.2f}), "
                   if need <= self.zoom_range[1] and lo != 1.0 else "")
            raise DataError(f"frame {img.stem} ({w}x{h}){at} smaller than the training crop {W}x{H} (W x H): "
                            f"{fix}set data.height/data.width to at most {zh}/{zw}, or leave the frame out")

    def __len__(self) -> int:
        return len(self.frames)

    def name(self, index: int) -> str:
        return self.frames[index][0].stem

    def _read(self, index: int):
        img, sp, gt, kf = self.frames[index]
        K = self.K if self.K is not None else kf
        if sp is not None:
            s = load_frame(img, sp, gt, self.depth_scale, K, name=img.stem, scale_flag=self.scale_flag)
            return s["rgb"], s["sparse"][..., 0], s["gt"][..., 0], s["K"]
        rgb = read_rgb(img)
        depth = read_depth(gt, self.depth_scale)
        check_same_size(rgb, depth, "ground truth", gt)
        units.check_frame(None, depth, sparse_path=None, gt_path=gt, scale=self.depth_scale, flag=self.scale_flag)
        if K is None:
            K = default_intrinsics(*rgb.shape[:2])
        elif isinstance(K, (str, pathlib.Path)):
            K = read_intrinsics_txt(K)
        return rgb.astype(np.float32) * np.float32(1 / 255.0), None, depth, np.asarray(K, np.float32).reshape(3, 3)

    def get(self, index: int, epoch: int = 0) -> dict:
        rgb, sparse, gt, K = self._read(index)
        name = self.name(index)
        if self.long_side:
            size = working_size(*gt.shape, self.long_side)
            rgb, gt, sparse, K = resize_frame(rgb, gt, K, size, sparse)
        zoomed = ""
        if self.train and self.augment and self.zoom_range != (1.0, 1.0):
            zoom = draw_zoom(self.zoom_range, self.seed, 6, index, epoch)
            size = tuple(max(1, int(round(n * zoom))) for n in gt.shape)
            rgb, gt, sparse, K = resize_frame(rgb, gt, K, size, sparse)
            zoomed = f" after a zoom of {zoom:.2f} (data.zoom_range={self.zoom_range})"
        h, w = gt.shape
        H, W = int(self.height or h), int(self.width or w)
        if self.train:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 5, int(index), int(epoch)]))
        else:
            rng = eval_rng(index, self.seed)
        if self.augment:
            given = sparse is not None
            s = rng.uniform(*AUG_SCALE) if self.aug["scale"] and not given else 1.0
            angle = rng.uniform(-AUG_ROTATE, AUG_ROTATE) if self.aug["rotate"] and not given else 0.0
            flip = bool(rng.random() < 0.5) if self.aug["flip"] else False
            if H > h or W > w:
                raise DataError(f"frame {name} ({w}x{h}{zoomed}) is smaller than the training crop {W}x{H} (W x H)")
            hw, ww = (H - 1) / (2 * s), (W - 1) / (2 * s)        # half the window, in source pixels
            centre = (rng.uniform(ww, max(ww, w - 1 - ww)), rng.uniform(hw, max(hw, h - 1 - hw)))
            rgb_c, gt_c, K_c = scale_rotate_crop(rgb, gt, K, (H, W), s, angle, centre)
            if given:
                sparse = scale_rotate_crop(rgb, sparse, K, (H, W), 1.0, 0.0, centre)[1]
            rgb, gt, K = rgb_c, gt_c, K_c
            if flip:
                rgb, gt, K = rgb[:, ::-1], gt[:, ::-1], flip_intrinsics(K, W)
                sparse = None if sparse is None else sparse[:, ::-1]
            if self.aug["appearance"]:      # camera effects (gamma, jitter, blur, noise, JPEG): another camera
                rgb = photometric(rgb, rng)
            elif self.aug["color"]:
                rgb = color_jitter(rgb, rng)
        elif (H, W) != (h, w):
            rgb, sp_c, gt, K = _crop((rgb, gt if sparse is None else sparse, gt, K), H, W, self.crop,
                                     self.frames[index][0])
            sparse = None if sparse is None else sp_c
        gt = np.ascontiguousarray(gt, np.float32)
        if sparse is None:
            if self.sparse_source == "lidar":
                sparse = lidar_sparse(gt, K, rng)
            elif self.train:
                sparse = draw_training_sparse(gt, rgb, rng, num=self.num_sparse, density_range=self.density_range,
                                              patterns=self.patterns)
            else:
                sparse = pattern_sparse(self.eval_pattern, gt, rgb, self.num_sparse, rng)
        return make_sample(rgb, sparse, gt, K, name)

    def __getitem__(self, index: int) -> dict:
        return self.get(index)
