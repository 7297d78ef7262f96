"""Shared readers, checks and geometric helpers for the data sources.

Every reader validates what it reads and raises :class:`DataError` (a
``ValueError``) naming the offending file: missing or unreadable files, RGB and
depth of different sizes, an h5 without ``rgb``/``depth``, depth maps that are
clearly in millimetres where metres are expected, 8-bit depth PNGs, empty
folders.  Nothing here imports JAX.
"""
from __future__ import annotations

import os
import pathlib
import warnings

import cv2
import numpy as np

from prjax.errors import DataError
from prjax.paths import absolute, not_found

# OpenCV's own threads fight with the pipeline's worker threads; one each.
cv2.setNumThreads(1)

PathLike = str | os.PathLike

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".ppm", ".bmp")

# Decoded depth above this many metres means a wrong unit / scale (mm as m). A 16-bit PNG read with
# a scale >= 219 never gets there (65535 / 256 = 256 m): prjax.data.units has the checks that fire then.
MAX_PLAUSIBLE_DEPTH = 300.0
# Median valid depth above this (metres) means millimetres (NYU, .npy inputs).
MAX_PLAUSIBLE_MEDIAN = 200.0
# What a .npy depth map may hold (metres): floating point or integer numbers; bool (a mask read as 1 m),
# complex, strings and objects are refused.
NPY_DEPTH_DTYPES = "float16/32/64 or (u)int8-64"


def _require_file(path: PathLike) -> pathlib.Path:
    p = absolute(path)
    if not p.is_file():
        raise DataError(not_found(p))
    return p


def read_rgb(path: PathLike) -> np.ndarray:
    """An 8-bit colour image as (H, W, 3) uint8 RGB (grey images are expanded)."""
    p = _require_file(path)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"cannot read image (corrupt or unsupported format): {p}")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise DataError(f"unsupported image dtype {img.dtype}: {p}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DataError(f"image with {img.shape[2]} channels: {p}")
    return img


def check_metres(depth: np.ndarray, path: PathLike, *, max_depth: float = MAX_PLAUSIBLE_DEPTH,
                 max_median: float = MAX_PLAUSIBLE_MEDIAN) -> np.ndarray:
    """Raise DataError when a depth map in metres looks like millimetres."""
    if not np.all(np.isfinite(depth)):
        raise DataError(f"depth map contains NaN or inf: {path}")
    valid = depth[depth > 0]
    if valid.size:
        med = float(np.median(valid))
        mx = float(valid.max())
        if med > max_median or mx > max_depth:
            raise DataError(
                f"depth looks like millimetres, not metres (median {med:.1f}, max {mx:.1f} after "
                f"decoding; expected metres, max {max_depth:g}); check the unit / depth_scale: {path}")
    if np.any(depth < 0):
        raise DataError(f"negative depth values: {path}")
    return depth


def read_depth_png(path: PathLike, scale: float = 256.0, *,
                   max_depth: float = MAX_PLAUSIBLE_DEPTH) -> np.ndarray:
    """A 16-bit depth PNG as (H, W) float32 metres = value / scale, 0 = invalid."""
    p = _require_file(path)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"cannot read depth image (corrupt or unsupported format): {p}")
    if raw.ndim != 2:
        raise DataError(f"depth PNG must have one channel, got shape {raw.shape}: {p}")
    if raw.dtype != np.uint16:
        raise DataError(f"depth PNG must be 16-bit (uint16, metres x {scale:g}), got {raw.dtype}: {p}")
    depth = raw.astype(np.float32) / np.float32(scale)
    return check_metres(depth, p, max_depth=max_depth, max_median=max_depth)


def read_depth_npy(path: PathLike) -> np.ndarray:
    """A .npy depth map in metres, (H, W) or (H, W, 1), float or integer (:data:`NPY_DEPTH_DTYPES`; a bool
    mask is refused), as (H, W) float32; NaN / inf read as 0 (no measurement; :func:`read_depth_counted`
    says how many there were)."""
    return _read_depth_npy(path)[0]


def _read_depth_npy(path: PathLike) -> tuple[np.ndarray, int]:
    p = _require_file(path)
    try:
        d = np.load(p, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any failure is an unreadable file
        raise DataError(f"cannot read .npy depth ({e}): {p}") from e
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise DataError(f".npy depth must be (H, W), got shape {d.shape}: {p}")
    if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
        raise DataError(f".npy depth must hold metres as {NPY_DEPTH_DTYPES}, got dtype {d.dtype} "
                        f"(a {'mask, not depth' if d.dtype == bool else 'non-numeric array'}): {p}")
    d = d.astype(np.float32)
    nonfinite = int(d.size - np.count_nonzero(np.isfinite(d)))
    d = np.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0)
    return check_metres(d, p), nonfinite


def read_depth(path: PathLike, scale: float = 256.0) -> np.ndarray:
    """Depth from a 16-bit PNG (value / scale) or a .npy in metres."""
    return read_depth_counted(path, scale)[0]


def read_depth_counted(path: PathLike, scale: float = 256.0) -> tuple[np.ndarray, int]:
    """(:func:`read_depth`, the number of NaN / inf pixels read as 0); a PNG has none."""
    if str(path).lower().endswith(".npy"):
        return _read_depth_npy(path)
    return read_depth_png(path, scale), 0


def read_intrinsics_txt(path: PathLike) -> np.ndarray:
    """A text file with K as (3, 3) float32: 3 rows of 3 numbers, the 9 numbers on one line (or one a line), or a
    3x4 projection matrix (3 rows of 4, or 12 numbers on one line), whose left 3x3 is K. Any other layout (an
    empty file, K with an extra row) is a DataError naming the file and what it holds."""
    p = _require_file(path)
    try:
        with warnings.catch_warnings():         # numpy's "input contained no data": said below, in one line
            warnings.simplefilter("ignore")
            a = np.loadtxt(p, dtype=np.float64, ndmin=2)
    except Exception as e:  # noqa: BLE001
        raise DataError(f"cannot parse intrinsics ({e}): {p}") from e
    if a.size == 0:
        raise DataError(f"intrinsics file is empty: {p} (need the 9 numbers of K, row by row)")
    if a.shape in ((1, 12), (3, 4)):             # a 3x4 projection matrix
        a = a.reshape(3, 4)[:, :3]
    if a.shape not in ((3, 3), (1, 9), (9, 1)):
        raise DataError(f"intrinsics file must hold K as 3 rows of 3 numbers (or its 9 numbers on one line, or a 3x4 "
                        f"projection), got {a.shape[0]} row(s) of {a.shape[1]}: {p}")
    return a.reshape(3, 3).astype(np.float32)


def read_kitti_calib(path: PathLike) -> dict:
    """A KITTI calibration text file (``key: numbers`` lines) as a dict of float64 arrays."""
    p = _require_file(path)
    out = {}
    with open(p) as f:
        for line in f:
            if ":" not in line:
                continue
            k, v = line.split(":", 1)
            try:
                out[k.strip()] = np.array(v.split(), dtype=np.float64)
            except ValueError:
                continue  # e.g. calib_time
    return out


def _jpeg_size(f) -> tuple[int, int] | None:
    """(height, width) from a JPEG's start-of-frame marker (walking the marker segments), None if not found."""
    f.seek(2)
    while True:
        b = f.read(1)
        while b == b"\xff":
            b = f.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:      # no length field
            continue
        head = f.read(2)
        if len(head) < 2:
            return None
        length = int.from_bytes(head, "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            sof = f.read(5)
            return (int.from_bytes(sof[1:3], "big"), int.from_bytes(sof[3:5], "big")) if len(sof) == 5 else None
        f.seek(length - 2, 1)


def image_size(path: PathLike) -> tuple[int, int] | None:
    """(height, width) of an image or depth file from its header alone (PNG IHDR, JPEG SOF, BMP; a .npy's shape
    through ``mmap_mode="r"``), without decoding it; None when the format is not one of these or the header
    cannot be read (the file is then checked when it is read)."""
    p = str(path)
    try:
        if p.lower().endswith(".npy"):
            shape = np.load(p, mmap_mode="r", allow_pickle=False).shape
            return (int(shape[0]), int(shape[1])) if len(shape) >= 2 else None
        with open(p, "rb") as f:
            head = f.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
            if head[:2] == b"\xff\xd8":
                return _jpeg_size(f)
            if head[:2] == b"BM" and len(head) >= 26:
                return abs(int.from_bytes(head[22:26], "little", signed=True)), int.from_bytes(head[18:22], "little")
    except (OSError, ValueError):
        return None
    return None


def check_same_size(rgb: np.ndarray, depth: np.ndarray, what: str, path: PathLike) -> None:
    if rgb.shape[:2] != depth.shape[:2]:
        raise DataError(
            f"RGB and {what} have different sizes: rgb {rgb.shape[1]}x{rgb.shape[0]}, "
            f"{what} {depth.shape[1]}x{depth.shape[0]} (W x H): {path}")


# ----------------------------------------------------------------------------- geometry

def crop_intrinsics(K: np.ndarray, x0: float, y0: float) -> np.ndarray:
    K = np.array(K, np.float32, copy=True)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def scale_intrinsics(K: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """K of an image resized by (sx, sy), with pixel-centre alignment (as cv2.resize)."""
    sy = sx if sy is None else sy
    K = np.array(K, np.float32, copy=True)
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 1] *= sx
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    K = np.array(K, np.float32, copy=True)
    K[0, 2] = (width - 1) - K[0, 2]
    return K


def crop_offsets(h: int, w: int, height: int, width: int, mode: str = "center",
                 path: PathLike = "") -> tuple[int, int]:
    """(y0, x0) of a height x width crop of an h x w image; mode "center" | "bottom"."""
    if height > h or width > w:
        raise DataError(f"frame {w}x{h} is smaller than the crop {width}x{height} (W x H): {path}")
    x0 = (w - width) // 2
    y0 = h - height if mode == "bottom" else (h - height) // 2
    return y0, x0


def working_size(h: int, w: int, max_side: int) -> tuple[int, int]:
    """The size an (h, w) frame is worked on when its long side may have at most ``max_side`` pixels
    (``model.inference_max_side``, ``data.resize_long_side``): its own, or scaled so its long side is
    ``max_side`` (the aspect kept, multiples of 4)."""
    if not max_side or max(h, w) <= max_side:
        return h, w
    f = max_side / max(h, w)
    return max(4, int(round(h * f / 4)) * 4), max(4, int(round(w * f / 4)) * 4)


def zoom_range_of(zoom_range) -> tuple[float, float]:
    """A training zoom range (``data.zoom_range``) as (lo, hi) floats; a DataError unless 0 < lo <= hi."""
    z = tuple(float(x) for x in zoom_range)
    if not (len(z) == 2 and 0 < z[0] <= z[1]):
        raise DataError(f"zoom_range={tuple(zoom_range)}: need (lo, hi) with 0 < lo <= hi")
    return z


def draw_zoom(zoom_range, seed: int, stream: int, index: int, epoch: int) -> float:
    """A training sample's zoom factor, log-uniform in ``zoom_range``, seeded by (seed, stream, index, epoch)
    alone (resumable; ``stream`` keeps it apart from the sample's other draws)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(stream), int(index), int(epoch)]))
    return float(np.exp(rng.uniform(np.log(zoom_range[0]), np.log(zoom_range[1]))))


def resize_points(sparse: np.ndarray, size) -> np.ndarray:
    """An (H, W) map of sparse points at ``size`` = (h, w): each point to the pixel it falls in, points
    sharing a pixel averaged. No point is lost or invented (a nearest-neighbour resize drops the points
    between its samples: shrinking a scan would keep its density instead of raising it)."""
    sp = np.asarray(sparse, np.float32)
    H, W = sp.shape
    h, w = int(size[0]), int(size[1])
    cell = ((np.arange(H) * h // H)[:, None] * w + (np.arange(W) * w // W)[None, :]).ravel()
    valid = sp.ravel() > 0
    total = np.bincount(cell[valid], weights=sp.ravel()[valid], minlength=h * w)
    count = np.bincount(cell[valid], minlength=h * w)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0).reshape(h, w).astype(np.float32)


def resize_frame(rgb: np.ndarray, gt: np.ndarray, K: np.ndarray, size, sparse=None) -> tuple:
    """(rgb, gt, sparse, K) resized to ``size`` = (h, w): RGB area-averaged when shrinking (bilinear when
    growing), the ground truth nearest neighbour (holes and edges are not blended), the sparse points
    (None: none) each to the pixel it falls in (:func:`resize_points`), K scaled (pixel centres)."""
    h0, w0 = rgb.shape[:2]
    h, w = int(size[0]), int(size[1])
    if (h, w) == (h0, w0):
        return rgb, gt, sparse, K
    shrink = h * w < h0 * w0
    rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    gt = cv2.resize(gt, (w, h), interpolation=cv2.INTER_NEAREST)
    sparse = None if sparse is None else resize_points(sparse, (h, w))
    return rgb, gt, sparse, scale_intrinsics(K, w / w0, h / h0)


def scale_rotate_crop(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, size, scale: float = 1.0,
                      angle: float = 0.0, centre=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (H, W) = ``size`` window of ``rgb`` / ``depth`` centred on ``centre`` (x, y in source pixels;
    default the image centre) after a zoom by ``scale`` and a rotation by ``angle`` degrees about that
    centre: the augmentation of sparse-to-dense / PR-Net on NYU (one affine warp, bilinear for RGB,
    nearest for depth, 0 outside). Depth is divided by ``scale`` (a zoom by s looks like a scene s times
    closer); K follows the zoom and the window (the small rotation is not representable in K: fx, fy
    are unchanged by it, the principal point moves with the warp). Without zoom and rotation the
    window is an exact crop (no resampling) at the integer offset nearest the centre."""
    H, W = int(size[0]), int(size[1])
    h, w = depth.shape[:2]
    if scale == 1.0 and angle == 0.0:
        if centre is None:
            y0, x0 = (h - H) // 2, (w - W) // 2
        else:
            x0 = int(np.clip(round(centre[0] - (W - 1) / 2), 0, w - W))
            y0 = int(np.clip(round(centre[1] - (H - 1) / 2), 0, h - H))
        return rgb[y0:y0 + H, x0:x0 + W], depth[y0:y0 + H, x0:x0 + W], crop_intrinsics(K, x0, y0)
    c = ((w - 1) / 2.0, (h - 1) / 2.0) if centre is None else (float(centre[0]), float(centre[1]))
    M = cv2.getRotationMatrix2D(c, angle, scale)
    M[0, 2] += (W - 1) / 2.0 - c[0]
    M[1, 2] += (H - 1) / 2.0 - c[1]
    rgb = cv2.warpAffine(rgb, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    depth = cv2.warpAffine(depth, M, (W, H), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=0) / np.float32(scale)
    pp = M @ np.array([K[0, 2], K[1, 2], 1.0])
    K = np.array(K, np.float32, copy=True)
    K[0, 0] *= scale
    K[1, 1] *= scale
    K[0, 2], K[1, 2] = pp
    return rgb, depth, K


def make_sample(rgb: np.ndarray, sparse: np.ndarray, gt: np.ndarray, K: np.ndarray, name: str) -> dict:
    """Assemble a Sample dict (rgb uint8 or float -> float32 [0, 1]; depth maps -> (H, W, 1))."""
    if rgb.dtype == np.uint8:
        rgb = rgb.astype(np.float32) * np.float32(1.0 / 255.0)
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    sparse = np.ascontiguousarray(sparse, dtype=np.float32)
    gt = np.ascontiguousarray(gt, dtype=np.float32)
    if sparse.ndim == 2:
        sparse = sparse[:, :, None]
    if gt.ndim == 2:
        gt = gt[:, :, None]
    return {"rgb": rgb, "sparse": sparse, "gt": gt, "K": np.asarray(K, np.float32), "name": name}


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, strength: float = 0.4) -> np.ndarray:
    """Brightness, contrast and saturation jitter (factors in [1-s, 1+s], random order as
    torchvision's ColorJitter(0.4, 0.4, 0.4) in sparse-to-dense); rgb float32 in [0, 1]."""
    grey_w = np.array([0.299, 0.587, 0.114], np.float32)
    out = rgb.astype(np.float32, copy=True)
    factors = rng.uniform(1 - strength, 1 + strength, size=3).astype(np.float32)
    for op in rng.permutation(3):
        f = factors[op]
        if op == 0:
            out = out * f
        elif op == 1:
            mean = np.float32((out @ grey_w).mean())
            out = (out - mean) * f + mean
        else:
            grey = (out @ grey_w)[..., None]
            out = (out - grey) * f + grey
        np.clip(out, 0.0, 1.0, out=out)
    return out
