"""KITTI Depth Completion in its official layouts.

``split`` = "train" | "val" (the official training / full validation drives)::

    <velodyne_root>/{train,val}/<drive>/proj_depth/velodyne_raw/image_0{2,3}/<frame>.png   sparse input
    <annotated_root>/{train,val}/<drive>/proj_depth/groundtruth/image_0{2,3}/<frame>.png   ground truth
    <raw_root>/<date>/<drive>/image_0{2,3}/data/<frame>.png                                  colour image
    <raw_root>/<date>/calib_cam_to_cam.txt                                                   K (P_rect_02/03)

with defaults ``velodyne_root = root/data_depth_velodyne``, ``annotated_root =
root/data_depth_annotated``, ``raw_root = root`` (or ``root/raw`` when that folder
exists); ``<date>`` is the first 10 characters of ``<drive>``.  Both cameras are
used.  Without the calibration file K is the documented default ``DEFAULT_K``
(2011_09_26 P_rect_02, fx = 721.5377).

``split`` = "selval": ``root/depth_selection/val_selection_cropped/`` (or that
folder itself) with ``image/``, ``velodyne_raw/``, ``groundtruth_depth/`` and
``intrinsics/`` (1216x352, names ``..._velodyne_raw_<frame>_image_02.png`` etc.).

``split`` = "lidar": ``root/lidar_frames/`` (image/, velodyne_raw/, intrinsics/;
no ground truth, ``gt`` all zeros), read with :class:`FolderDataset` rules.

Depth PNGs are 16-bit, metres = value / 256, 0 = invalid.  The sparse input is
read from disk (velodyne_raw), not drawn.  Crops: training takes the bottom
``height`` (256) rows and ``width`` (1216) columns at a random horizontal offset
(drawn from (seed, index, epoch)) when the frame is wider; evaluation splits take
the bottom-centre ``height`` x ``width`` (352 x 1216; a no-op for selval).  K is
shifted with the crop.  Training augmentation: horizontal flip and colour jitter
(``aug_flip`` / ``aug_color``); scale and rotation are not used on KITTI (they
would break the LiDAR geometry), as in the usual KITTI recipes.
"""
from __future__ import annotations

import pathlib

import numpy as np

from prjax.data.folder import FolderDataset
from prjax.data.io import (check_same_size, color_jitter, crop_intrinsics, crop_offsets,
                           flip_intrinsics, make_sample, read_depth_png, read_intrinsics_txt, read_kitti_calib,
                           read_rgb)
from prjax.errors import DataError
from prjax.paths import absolute

# 2011_09_26 P_rect_02 (left colour camera, 1242x375): the default K without calib files.
DEFAULT_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.8540], [0.0, 0.0, 1.0]], np.float32)
SPLITS = ("train", "val", "selval", "lidar")
CAMERAS = ("image_02", "image_03")


class KITTIDataset:
    """KITTI Depth Completion frames (dataset protocol len / get(index, epoch))."""

    def __init__(self, root, split: str = "train", height: int | None = None, width: int = 1216, seed: int = 0,
                 augment: bool = True, aug_color: bool = True, aug_flip: bool = True, max_samples: int = 0,
                 raw_root=None, velodyne_root=None, annotated_root=None, cameras=CAMERAS):
        if split not in SPLITS:
            raise ValueError(f"KITTI split must be one of {SPLITS}, got {split!r}")
        self.root = absolute(root)
        if not self.root.is_dir():
            raise DataError(f"KITTI root is not a folder: {self.root}")
        self.split, self.seed = split, int(seed)
        self.height = int(height) if height else (256 if split == "train" else 352)
        self.width = int(width)
        self.augment = bool(augment) and split == "train"
        self.aug_color, self.aug_flip = bool(aug_color), bool(aug_flip)
        self._calib = {}
        self._folder = None
        if split == "lidar":
            base = self.root / "lidar_frames" if (self.root / "lidar_frames").is_dir() else self.root
            self._folder = FolderDataset(base, 256.0, max_samples=max_samples)
            self.frames = self._folder.frames
            return
        if split == "selval":
            base = self.root / "depth_selection" / "val_selection_cropped"
            if not base.is_dir() and (self.root / "velodyne_raw").is_dir():
                base = self.root
            sp_dir = base / "velodyne_raw"
            if not sp_dir.is_dir():
                raise DataError(f"KITTI selected validation folder not found: {sp_dir}")
            frames = []
            for sp in sorted(sp_dir.glob("*.png")):
                img_name = sp.name.replace("_velodyne_raw_", "_image_")
                frames.append((base / "image" / img_name, sp,
                               base / "groundtruth_depth" / sp.name.replace("_velodyne_raw_", "_groundtruth_depth_"),
                               base / "intrinsics" / (pathlib.Path(img_name).stem + ".txt")))
            if not frames:
                raise DataError(f"empty folder: no velodyne_raw PNGs in {sp_dir}")
        else:
            vel = absolute(velodyne_root) if velodyne_root else self.root / "data_depth_velodyne"
            ann = absolute(annotated_root) if annotated_root else self.root / "data_depth_annotated"
            if raw_root:
                raw = absolute(raw_root)
            else:
                raw = self.root / "raw" if (self.root / "raw").is_dir() else self.root
            split_dir = vel / split
            if not split_dir.is_dir():
                raise DataError(f"KITTI velodyne folder not found: {split_dir} (expected "
                                f"data_depth_velodyne/{split}/<drive>/proj_depth/velodyne_raw/image_0X/*.png)")
            frames = []
            for cam in cameras:
                for sp in sorted(split_dir.glob(f"*/proj_depth/velodyne_raw/{cam}/*.png")):
                    drive = sp.parts[-5]
                    gt = ann / split / drive / "proj_depth" / "groundtruth" / cam / sp.name
                    img = raw / drive[:10] / drive / cam / "data" / sp.name
                    frames.append((img, sp, gt, ("calib", raw / drive[:10] / "calib_cam_to_cam.txt", cam)))
            frames.sort(key=lambda f: str(f[1]))
            if not frames:
                raise DataError(f"empty folder: no velodyne_raw PNGs under {split_dir}")
        if max_samples and max_samples > 0:
            frames = frames[:max_samples]
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    def _intrinsics(self, src) -> np.ndarray:
        if isinstance(src, tuple):
            _, path, cam = src
            key = (str(path), cam)
            if key not in self._calib:
                if path.is_file():
                    calib = read_kitti_calib(path)
                    P = calib.get("P_rect_" + cam[-2:])
                    if P is None or P.size != 12:
                        raise DataError(f"calibration lacks P_rect_{cam[-2:]}: {path}")
                    self._calib[key] = P.reshape(3, 4)[:, :3].astype(np.float32)
                else:
                    self._calib[key] = DEFAULT_K
            return self._calib[key]
        return read_intrinsics_txt(src)

    def name(self, index: int) -> str:
        img, sp = self.frames[index][:2]
        if self.split in ("train", "val"):
            return f"kitti/{self.split}/{sp.parts[-5]}/{sp.parts[-2]}/{sp.stem}"
        return f"kitti/{self.split}/{pathlib.Path(img).stem}"

    def get(self, index: int, epoch: int = 0) -> dict:
        img, sp, gt, ksrc = self.frames[index]
        if self._folder is not None:
            s = self._folder.get(index)
            rgb, sparse, gtd, K = s["rgb"], s["sparse"][..., 0], s["gt"][..., 0], s["K"]
        else:
            rgb = read_rgb(img)
            sparse = read_depth_png(sp, 256.0)
            check_same_size(rgb, sparse, "velodyne_raw depth", sp)
            gtd = read_depth_png(gt, 256.0)
            check_same_size(rgb, gtd, "ground-truth depth", gt)
            K = self._intrinsics(ksrc)
        h, w = rgb.shape[:2]
        H, W = self.height, self.width
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 4, int(index), int(epoch)]))
        y0, x0 = crop_offsets(h, w, H, W, "bottom", sp)
        if self.split == "train" and w > W:
            x0 = int(rng.integers(0, w - W + 1))
        sl = (slice(y0, y0 + H), slice(x0, x0 + W))
        rgb, sparse, gtd = rgb[sl], sparse[sl], gtd[sl]
        K = crop_intrinsics(K, x0, y0)
        if rgb.dtype == np.uint8:
            rgb = rgb.astype(np.float32) * np.float32(1 / 255.0)
        if self.augment:
            if self.aug_flip and rng.random() < 0.5:
                rgb, sparse, gtd = rgb[:, ::-1], sparse[:, ::-1], gtd[:, ::-1]
                K = flip_intrinsics(K, W)
            if self.aug_color:
                rgb = color_jitter(rgb, rng)
        return make_sample(rgb, sparse, gtd, K, self.name(index))

    def __getitem__(self, index: int) -> dict:
        return self.get(index)
