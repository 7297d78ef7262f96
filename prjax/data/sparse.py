"""Sparse depth inputs drawn from ground truth.

``uniform_sparse`` is the NYU protocol (N = 500 random valid pixels, as
sparse-to-dense / NLSPN / PR-Net).  ``lidar_sparse`` simulates a spinning
64-beam scanner (Velodyne HDL-64E as in KITTI) mounted beside the camera and
keeps, for every (beam, azimuth step) cell, the nearest ground-truth point whose
ray from the LiDAR origin falls on that beam: curved scan lines like KITTI's
``velodyne_raw`` (4-5 % valid pixels at 1216x352 with the defaults).
``scanline_sparse`` keeps about N valid pixels on evenly spaced image rows (a
line scanner seen from the camera), ``keypoint_sparse`` about N valid pixels at
strong image corners (``cv2.goodFeaturesToTrack``: the points an SfM / visual
odometry front end would triangulate, clustered on texture). :data:`PATTERNS`
names the patterns a training config can mix (``config.data.sparse_patterns``).

:func:`training_count` and :func:`draw_training_sparse` are the one place a training frame's
sparse input is drawn from its ground truth (synthetic and folder data alike): a point count
from a density range (or the fixed ``num_sparse``) and a pattern picked per frame;
:func:`pattern_sparse` draws one named pattern.

Evaluation draws use ``eval_rng(index, seed)`` so that every evaluation (and
every dataset instance) sees the same sparse input for a given frame.
"""
from __future__ import annotations

import cv2
import numpy as np

from prjax.errors import UsageError

PATTERNS = ("uniform", "scanlines", "keypoints")
_EVAL_TAG = 0x5EA1  # separates evaluation streams from the training streams


def eval_rng(index: int, seed: int = 0) -> np.random.Generator:
    """The generator for evaluation draws of sample ``index``: depends only on (seed, index)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), _EVAL_TAG, int(index)]))


def uniform_sparse(gt: np.ndarray, num: int, rng: np.random.Generator) -> np.ndarray:
    """``num`` distinct random valid (> 0) pixels of ``gt``, all of them when fewer are valid.

    ``gt`` is (H, W) or (H, W, 1); the result has the same shape, 0 elsewhere.
    """
    flat = gt.reshape(-1)
    valid = np.flatnonzero(flat > 0)
    out = np.zeros_like(flat, dtype=np.float32)
    if valid.size <= num:
        keep = valid
    else:
        keep = valid[rng.choice(valid.size, size=int(num), replace=False)]
    out[keep] = flat[keep]
    return out.reshape(gt.shape)


def hdl64e_elevations(beams: int = 64, top: float = 2.0, bottom: float = -24.9) -> np.ndarray:
    """Beam elevations (degrees, descending) laid out like the HDL-64E: an upper block of
    beams/2 lasers over the top 38.5 % of the range (~1/3 deg apart) and a lower block of
    the rest (~1/2 deg apart)."""
    n_up = beams // 2
    n_lo = beams - n_up
    split = top - 0.385 * (top - bottom)
    up = np.linspace(top, split, n_up)
    step_lo = (split - bottom) / max(n_lo, 1)
    lo = np.linspace(split - step_lo, bottom, n_lo) if n_lo else np.zeros(0)
    return np.concatenate([up, lo])


def lidar_sparse(gt: np.ndarray, K: np.ndarray, rng: np.random.Generator, *, beams: int = 64,
                 elevation_top: float = 2.0, elevation_bottom: float = -24.9,
                 azimuth_resolution: float = 0.17, offset=(0.0, -0.08, -0.27),
                 elevation_tolerance: float | None = None, beam_jitter: float = 0.02,
                 dropout: float = 0.0) -> np.ndarray:
    """A simulated spinning-LiDAR scan of ``gt`` (depth along the camera axis, metres).

    The scanner sits at ``offset`` (x right, y down, z forward, metres) in camera
    coordinates, its spin axis along the camera's y axis (KITTI: 8 cm above and
    27 cm behind the colour camera).  For every valid pixel the 3-D point is
    back-projected with ``K`` and its elevation / azimuth from the scanner origin
    computed; pixels within ``elevation_tolerance`` degrees of a beam (default:
    0.6 of a pixel's angular height) are candidates, and each (beam, azimuth
    step of ``azimuth_resolution`` degrees) cell keeps its nearest point (z-buffer).
    ``rng`` draws the azimuth phase, a per-beam elevation jitter (``beam_jitter``
    degrees) and the optional random ``dropout`` of returns.

    ``gt`` is (H, W) or (H, W, 1); the result has the same shape, 0 = no point.
    """
    shape = gt.shape
    d = gt.reshape(shape[0], shape[1]).astype(np.float32)
    h, w = d.shape
    K = np.asarray(K, np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    valid = np.flatnonzero(d.reshape(-1) > 0)
    out = np.zeros(h * w, np.float32)
    if valid.size == 0:
        return out.reshape(shape)
    v, u = np.divmod(valid, w)
    z = d.reshape(-1)[valid]
    x = (u - cx) / fx * z - offset[0]
    y = (v - cy) / fy * z - offset[1]
    zz = z - offset[2]
    horiz = np.sqrt(x * x + zz * zz)
    elev = np.degrees(np.arctan2(-y, horiz))
    azim = np.degrees(np.arctan2(x, zz))

    el = hdl64e_elevations(beams, elevation_top, elevation_bottom)
    el = el + rng.uniform(-beam_jitter, beam_jitter, size=el.size)
    order = np.argsort(el)
    el_sorted = el[order]
    j = np.clip(np.searchsorted(el_sorted, elev), 1, el_sorted.size - 1)
    lower, upper = el_sorted[j - 1], el_sorted[j]
    nearest = np.where(elev - lower < upper - elev, j - 1, j)
    dist = np.abs(elev - el_sorted[nearest])
    if elevation_tolerance is None:
        elevation_tolerance = 0.6 * np.degrees(np.arctan(1.0 / fy))
    cand = dist <= elevation_tolerance
    if dropout > 0:
        cand &= rng.random(cand.size) >= dropout
    if not np.any(cand):
        return out.reshape(shape)
    phase = rng.uniform(0.0, azimuth_resolution)
    az_cell = np.floor((azim[cand] + 180.0 + phase) / azimuth_resolution).astype(np.int64)
    n_az = int(np.ceil(360.0 / azimuth_resolution)) + 2
    cell = nearest[cand].astype(np.int64) * n_az + az_cell
    rng_m = np.sqrt(horiz[cand] ** 2 + y[cand] ** 2)
    idx = valid[cand]
    srt = np.lexsort((rng_m, cell))  # by cell, then nearest range first
    cell_s = cell[srt]
    first = np.ones(srt.size, bool)
    first[1:] = cell_s[1:] != cell_s[:-1]
    keep = idx[srt[first]]
    out[keep] = d.reshape(-1)[keep]
    return out.reshape(shape)


def scanline_sparse(gt: np.ndarray, num: int, rng: np.random.Generator, rows: int | None = None) -> np.ndarray:
    """About ``num`` valid pixels of ``gt`` on ``rows`` evenly spaced image rows (random offset; default
    ``rows`` ~ sqrt(num * H / W) so that the spacing along and across the rows is similar), each row
    sampled at an even horizontal step with a random phase. Same shape as ``gt``, 0 elsewhere."""
    shape = gt.shape
    d = gt.reshape(shape[0], shape[1])
    h, w = d.shape
    out = np.zeros_like(d, dtype=np.float32)
    if num <= 0:
        return out.reshape(shape)
    rows = int(np.clip(rows or round(np.sqrt(num * h / w)), 1, h))
    gap = h / rows
    ys = np.minimum(h - 1, (rng.uniform(0, gap) + gap * np.arange(rows)).astype(np.int64))
    valid_frac = max(float((d[ys] > 0).mean()), 1e-6)
    step = max(1.0, w * rows * valid_frac / num)
    for y in ys:
        xs = (rng.uniform(0, step) + step * np.arange(int(np.ceil(w / step)))).astype(np.int64)
        xs = xs[xs < w]
        out[y, xs] = d[y, xs]
    return out.reshape(shape)


def keypoint_sparse(gt: np.ndarray, rgb: np.ndarray, num: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``num`` valid pixels of ``gt`` at the strongest corners of ``rgb`` (Shi-Tomasi,
    ``cv2.goodFeaturesToTrack``, min distance 2 px); if the image has fewer corners with valid depth,
    uniform valid pixels make up the rest, so the count matches :func:`uniform_sparse`."""
    shape = gt.shape
    d = gt.reshape(shape[0], shape[1])
    grey = cv2.cvtColor(np.clip(np.asarray(rgb, np.float32), 0, 1), cv2.COLOR_RGB2GRAY)
    out = np.zeros_like(d, dtype=np.float32)
    if num <= 0:
        return out.reshape(shape)
    corners = cv2.goodFeaturesToTrack(grey, maxCorners=int(2 * num), qualityLevel=0.001, minDistance=2)
    if corners is not None:
        xy = np.round(corners.reshape(-1, 2)).astype(np.int64)
        x, y = np.clip(xy[:, 0], 0, d.shape[1] - 1), np.clip(xy[:, 1], 0, d.shape[0] - 1)
        ok = d[y, x] > 0
        x, y = x[ok][:num], y[ok][:num]
        out[y, x] = d[y, x]
    missing = int(num) - int((out > 0).sum())
    if missing > 0:
        rest = np.where(out > 0, 0, d).astype(np.float32)
        out += uniform_sparse(rest, missing, rng)
    return out.reshape(shape)


def pattern_sparse(pattern: str, gt: np.ndarray, rgb: np.ndarray, num: int, rng: np.random.Generator) -> np.ndarray:
    """About ``num`` points of the valid ``gt`` in one of :data:`PATTERNS` (uniform, scanlines, keypoints)."""
    if pattern == "uniform":
        return uniform_sparse(gt, num, rng)
    if pattern == "scanlines":
        return scanline_sparse(gt, num, rng)
    if pattern == "keypoints":
        return keypoint_sparse(gt, rgb, num, rng)
    raise UsageError(f"sparse pattern must be one of {PATTERNS}, got {pattern!r}")


def training_count(rng: np.random.Generator, num: int, density_range, num_pixels: int) -> int:
    """Points of one training frame: ``num``, or with ``density_range = (lo, hi)``, hi > 0, a density
    log-uniform in [lo, hi] points per pixel times ``num_pixels`` (at least 8)."""
    lo, hi = (float(x) for x in density_range)
    if hi <= 0:
        return int(num)
    density = np.exp(rng.uniform(np.log(lo), np.log(hi)))
    return max(8, int(round(density * num_pixels)))


def draw_training_sparse(gt: np.ndarray, rgb: np.ndarray, rng: np.random.Generator, *, num: int,
                         density_range=(0.0, 0.0), patterns=("uniform",)) -> np.ndarray:
    """The sparse input of one training frame drawn from its ground truth: :func:`training_count` points
    in a pattern picked uniformly from ``patterns`` (every draw from ``rng``, in that order)."""
    count = training_count(rng, num, density_range, int(gt.shape[0]) * int(gt.shape[1]))
    pattern = patterns[int(rng.integers(len(patterns)))]
    return pattern_sparse(pattern, gt, rgb, count, rng)


def holdout_count(n: int, fraction: float) -> int:
    """How many of a frame's ``n`` valid points :func:`holdout_split` holds out: ``round(fraction * n)``, leaving
    at least one in the input."""
    return min(int(round(float(fraction) * n)), max(int(n) - 1, 0))


def holdout_unscored(n: int, fraction: float) -> str | None:
    """Why a frame with ``n`` valid points cannot be scored on held-out points (None when some are held out)."""
    if holdout_count(n, fraction) > 0:
        return None
    if n <= 1:
        return (f"not scored: {n} sparse point{'' if n == 1 else 's'}, and at least one must stay in the input "
                "(nothing to hold out)")
    return (f"not scored: --holdout {float(fraction):g} of its {n} sparse points is {float(fraction) * n:.2g}, "
            "which rounds to no held-out point")


def holdout_split(sparse: np.ndarray, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(input, held out) of a sparse map: ``round(fraction * n)`` of its ``n`` valid points, drawn without
    replacement from ``rng``, become the held-out ground truth and leave the input (at least one point
    stays in the input). Both have the shape of ``sparse``; 0 = no point. Evaluation without ground
    truth (``--holdout``): the held-out points score a completion of the rest."""
    flat = np.asarray(sparse, np.float32).reshape(-1)
    valid = np.flatnonzero(flat > 0)
    k = holdout_count(valid.size, fraction)
    held = np.zeros_like(flat)
    if k > 0:
        pick = valid[rng.choice(valid.size, size=k, replace=False)]
        held[pick] = flat[pick]
    rest = np.where(held > 0, 0.0, flat).astype(np.float32)
    return rest.reshape(np.shape(sparse)), held.reshape(np.shape(sparse))


HOLDOUT_PATTERNS = ("points", "rows", "mixed")
HOLDOUT_BAND_ROWS = (4, 16)     # the row bands of the "rows" pattern: heights drawn in [4, 16] pixel rows


def holdout_rows_split(sparse: np.ndarray, fraction: float, rng: np.random.Generator,
                       band_rows=HOLDOUT_BAND_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """(input, held out) of a sparse map, whole bands of image rows held out: the rows are cut into bands of one
    height drawn in ``band_rows`` (a random phase), each band is held out with probability ``fraction`` (at least
    one band when the map has two or more), and every point of a held-out band leaves the input. A scan's lines
    run across the image, so the targets lie *between* the input's remaining scan lines, where
    :func:`holdout_split`'s random points never do (they share their neighbours' lines). At least one point
    stays in the input: a draw that would hold out every point keeps the input's band with the most points."""
    sp = np.asarray(sparse, np.float32)
    h = sp.shape[0]
    height = int(rng.integers(int(band_rows[0]), int(band_rows[1]) + 1))
    band = (np.arange(h) + int(rng.integers(height))) // height
    n_bands = int(band[-1]) + 1
    pick = rng.random(n_bands) < float(fraction)
    if n_bands > 1 and not pick.any():
        pick[int(rng.integers(n_bands))] = True
    held_rows = pick[band].reshape((h,) + (1,) * (sp.ndim - 1))
    valid = sp > 0
    if valid.any() and not (valid & ~held_rows).any():      # every point in a held-out band: keep one band
        per_band = np.bincount(band, weights=valid.reshape(h, -1).sum(1), minlength=n_bands)
        pick[int(np.argmax(per_band))] = False
        held_rows = pick[band].reshape(held_rows.shape)
    held = np.where(held_rows, sp, 0.0).astype(np.float32)
    rest = np.where(held_rows, 0.0, sp).astype(np.float32)
    return rest, held


def holdout_draw(sparse: np.ndarray, fraction: float, rng: np.random.Generator,
                 pattern: str = "points") -> tuple[np.ndarray, np.ndarray]:
    """A training sample's held-out target (``data.holdout_pattern``): ``points`` (:func:`holdout_split`, the
    protocol of ``--holdout``), ``rows`` (:func:`holdout_rows_split`) or ``mixed`` (either, with probability 1/2
    per sample; the choice is the first draw from ``rng``)."""
    if pattern not in HOLDOUT_PATTERNS:
        raise UsageError(f"holdout pattern {pattern!r}: expected one of {HOLDOUT_PATTERNS}")
    if pattern == "mixed":
        pattern = HOLDOUT_PATTERNS[int(rng.integers(2))]
    return (holdout_rows_split if pattern == "rows" else holdout_split)(sparse, fraction, rng)
