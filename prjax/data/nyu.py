"""NYU Depth V2 in the h5 layout of sparse-to-dense / NLSPN.

Layout under ``root``::

    train/<scene>/<NNNNN>.h5      (any depth of folders under train/)
    val/official/<NNNNN>.h5

each file holding ``rgb`` uint8 (3, 480, 640) and ``depth`` float32 (480, 640) in
metres (0 = no reading; raw Kinect depth with holes is fine).

Preprocessing (the paper's, after sparse-to-dense): resize by
s0 = max(H / 456, W / 608) of the output (H, W) - 0.5, i.e. 640x480 -> 320x240,
for the paper's 304x228 - with area interpolation for RGB and nearest neighbour
for depth (holes and edges are not blended), then a centre crop of (H, W). A size
larger than the frame (which this scale would reach by enlarging image and ground
truth) is refused with a :class:`DataError`.
Ground truth is valid where depth > 0; the sparse input is ``num_sparse`` (500)
uniform random valid pixels of the (transformed) ground truth.

Training augmentation (each switchable, the sparse-to-dense recipe): random scale
s in [1, 1.5] (depth divided by s), rotation in [-5, 5] degrees, horizontal flip,
colour jitter (brightness, contrast, saturation 0.4).  Scale and rotation are one
affine warp about the image centre (bilinear for RGB, nearest for depth), applied
identically to RGB and depth; the sparse points are drawn afterwards from the
warped depth, so they stay aligned.  K follows the resize, the crop, the scale and
the flip; the small in-plane rotation is not representable in K and is ignored
(fx, fy unchanged by it; the principal point is moved with the warp).

Determinism: training draws (augmentation and sparse points) come from
SeedSequence([seed, 3, index, epoch]); validation has no augmentation and its
sparse points come from ``eval_rng(index, seed)``.
"""
from __future__ import annotations


import cv2
import h5py
import numpy as np

from prjax.data.io import (check_metres, check_same_size, color_jitter, flip_intrinsics, make_sample,
                           scale_intrinsics, scale_rotate_crop)
from prjax.errors import DataError
from prjax.paths import absolute, not_found
from prjax.data.sparse import eval_rng, uniform_sparse

# NYU Depth V2 Kinect colour camera, 640x480 (MANIFEST; NYU toolbox values).
KINECT_K = np.array([[518.8579, 0.0, 325.5824], [0.0, 519.4696, 253.7362], [0.0, 0.0, 1.0]], np.float32)


def read_nyu_h5(path) -> tuple[np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 m) from one sparse-to-dense h5 file."""
    p = absolute(path)
    if not p.is_file():
        raise DataError(not_found(p))
    try:
        with h5py.File(p, "r") as f:
            missing = [k for k in ("rgb", "depth") if k not in f]
            if missing:
                raise DataError(f"h5 file lacks dataset(s) {missing} (needs 'rgb' and 'depth'; has "
                                f"{sorted(f.keys())}): {p}")
            rgb = f["rgb"][()]
            depth = f["depth"][()]
    except DataError:
        raise
    except Exception as e:  # noqa: BLE001 - h5py raises OSError and others for bad files
        raise DataError(f"cannot read h5 file ({e}): {p}") from e
    if rgb.ndim == 3 and rgb.shape[0] == 3 and rgb.shape[2] != 3:
        rgb = np.transpose(rgb, (1, 2, 0))
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DataError(f"h5 'rgb' must be (3, H, W), got shape {rgb.shape}: {p}")
    if rgb.dtype != np.uint8:
        if np.issubdtype(rgb.dtype, np.floating) and rgb.max() <= 1.0:
            rgb = rgb * 255.0
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    if depth.ndim == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.ndim != 2:
        raise DataError(f"h5 'depth' must be (H, W), got shape {depth.shape}: {p}")
    check_same_size(rgb, depth, "depth", p)
    depth = np.nan_to_num(depth.astype(np.float32), nan=0.0)
    check_metres(depth, p)
    return np.ascontiguousarray(rgb), depth


class NYUDataset:
    """NYU Depth V2 frames (dataset protocol: len, get(index, epoch))."""

    def __init__(self, root, split: str = "train", height: int = 228, width: int = 304, seed: int = 0,
                 num_sparse: int = 500, augment: bool = True, aug_scale: bool = True, aug_rotate: bool = True,
                 aug_color: bool = True, aug_flip: bool = True, max_samples: int = 0,
                 K: np.ndarray | None = None):
        if split not in ("train", "val"):
            raise ValueError(f"NYU split must be 'train' or 'val', got {split!r}")
        self.root = absolute(root)
        if not self.root.is_dir():
            raise DataError(f"NYU root is not a folder: {self.root}")
        sub = self.root / split
        if split == "val" and (sub / "official").is_dir():
            sub = sub / "official"
        if not sub.is_dir():
            raise DataError(f"NYU {split} folder not found: {sub} (expected train/<scene>/*.h5, "
                            f"val/official/*.h5)")
        self.files = sorted(sub.rglob("*.h5"))
        if not self.files:
            raise DataError(f"no .h5 files under {sub}")
        if max_samples and max_samples > 0:
            self.files = self.files[:max_samples]
        self.split, self.height, self.width, self.seed = split, int(height), int(width), int(seed)
        self.num_sparse = int(num_sparse)
        self.augment = bool(augment) and split == "train"
        self.aug_scale, self.aug_rotate = bool(aug_scale), bool(aug_rotate)
        self.aug_color, self.aug_flip = bool(aug_color), bool(aug_flip)
        self.K0 = KINECT_K if K is None else np.asarray(K, np.float32)

    def __len__(self) -> int:
        return len(self.files)

    def name(self, index: int) -> str:
        return "nyu/" + self.files[index].relative_to(self.root).with_suffix("").as_posix()

    def get(self, index: int, epoch: int = 0) -> dict:
        path = self.files[index]
        rgb, depth = read_nyu_h5(path)
        h0, w0 = depth.shape
        H, W = self.height, self.width
        if H > h0 or W > w0:       # the scale below would upsample the frame (and its ground truth)
            raise DataError(f"the size {W}x{H} (W x H) is larger than the frame {w0}x{h0}: {path}; NYU frames are "
                            f"cropped (after a scale of at most 1/0.95, the paper's protocol), never enlarged: use "
                            f"a size up to {w0}x{h0}")
        s0 = max(H / (0.95 * h0), W / (0.95 * w0))  # 0.5 for 480x640 -> 228x304
        rw, rh = int(round(w0 * s0)), int(round(h0 * s0))
        if rh < H or rw < W:
            rw, rh = max(rw, W), max(rh, H)
        rgb = cv2.resize(rgb, (rw, rh), interpolation=cv2.INTER_AREA if s0 < 1 else cv2.INTER_LINEAR)
        depth = cv2.resize(depth, (rw, rh), interpolation=cv2.INTER_NEAREST)
        K = scale_intrinsics(self.K0, rw / w0, rh / h0)

        if self.augment:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 3, int(index), int(epoch)]))
            s = rng.uniform(1.0, 1.5) if self.aug_scale else 1.0
            angle = rng.uniform(-5.0, 5.0) if self.aug_rotate else 0.0
            flip = bool(rng.random() < 0.5) if self.aug_flip else False
        else:
            rng = eval_rng(index, self.seed)
            s, angle, flip = 1.0, 0.0, False

        rgb, depth, K = scale_rotate_crop(rgb, depth, K, (H, W), s, angle)
        rgb = rgb.astype(np.float32) * np.float32(1 / 255.0)
        if flip:
            rgb = rgb[:, ::-1]
            depth = depth[:, ::-1]
            K = flip_intrinsics(K, W)
        if self.augment and self.aug_color:
            rgb = color_jitter(rgb, rng)
        depth = np.ascontiguousarray(depth, np.float32)
        sparse = uniform_sparse(depth, self.num_sparse, rng)
        return make_sample(rgb, sparse, depth, K, self.name(index))

    def __getitem__(self, index: int) -> dict:
        return self.get(index)
