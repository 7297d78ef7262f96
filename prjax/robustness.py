"""Robustness of a trained network next to the learning-free baselines: one report.

    python -m prjax.robustness --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2 --out robust/nyu
    python -m prjax.robustness --checkpoint runs/kitti --dataset kitti --data_path /data/kitti --out robust/kitti
    python -m prjax.robustness --checkpoint runs/synthetic_tiny --dataset synthetic --quick --out robust/quick

:func:`run_robustness` scores the network (PR-Net or the direct-regression baseline) and every
learning-free baseline of :data:`prjax.baselines.BASELINES` on the same frames of the evaluation
split and on the same sparse inputs, under changed inputs, and writes ``robustness.md``,
``robustness.json`` and PNG plots into one folder. Numbers are means of the per-frame metrics
(:func:`prjax.metrics.depth_metrics`, the KITTI devkit convention), over the pixels with valid
ground truth (``gt > 0`` and ``<= eval_max_depth`` when set).

Protocols (one pure function each, so each can be tested on a hand-made case):

1. **Density** (the sparsity sweeps of OGNI-DC, Zuo & Deng 2024): ``N`` = 5, 50, 100, 200, 500,
   1000, 5000, 20000 uniform random points of the valid ground truth
   (:func:`prjax.data.sparse.uniform_sparse`), all valid pixels when fewer are valid (the
   report gives the mean number actually drawn).
2. **Patterns** (OMNI-DC's Robust-DC sparse patterns, Zuo et al. 2024): the same point count
   (:data:`Settings.pattern_points`, capped at the valid pixels) as uniform points, as scan
   lines (:func:`prjax.data.sparse.scanline_sparse`) and at image corners, clustered on
   texture like the keypoints of SfM / visual odometry (:func:`prjax.data.sparse.keypoint_sparse`).
3. **Fewer LiDAR beams** (OGNI-DC's 64 -> 32 / 16 / 8-line sweep), when the standard sparse input
   is a LiDAR scan (KITTI's velodyne_raw; synthetic outdoor LiDAR): :func:`find_rings` sorts the
   scan's points into rings and :func:`reduce_beams` keeps every k-th ring (k = 2, 4, 8). The
   ring method, its approximations and what it measures on real KITTI scans are below.
4. **Outliers and noise** (OMNI-DC's Robust-DC noisy inputs): :func:`add_outliers` replaces
   1 / 5 / 10 % of the standard input points (:func:`outlier_count`: rounded, halves up) by
   depths drawn uniformly in [min, max] of the frame's valid ground truth; :func:`add_depth_noise`
   multiplies each point by ``1 + sigma * n``, ``n ~ N(0, 1)``, sigma = 1 / 5 / 10 % (floored at
   1 % of the true depth, so that no point turns into "no measurement").
5. **Confidence calibration** (PR-Net only; its ``confidence`` is the maximum softmax
   probability over the depth planes, eq. 7): sparsification curves and AUSE as in Ilg et al.,
   "Uncertainty Estimates and Multi-Hypotheses Networks for Optical Flow" (ECCV 2018), and a
   reliability diagram, on the standard input (see below). The direct-regression network has
   no confidence; its report says so and skips this part.

The "standard input" is each frame's own sparse input from the dataset (the seeded evaluation
draw of NYU / synthetic frames, KITTI's velodyne_raw); it is also the 0 % row of the outlier and
noise sweeps, and the input of protocols 3-5.

**Seeding.** The frames are a seeded subset of the evaluation split (:func:`select_frames`);
every random input is drawn from :func:`protocol_rng` (``SeedSequence`` of seed, frame index,
protocol and setting), so all methods see the same input and two runs give identical numbers.

**Rings of a projected LiDAR scan** (:func:`find_rings`). A projected scan keeps, per pixel,
only its depth, so the laser (ring) of each point is recovered from geometry:

1. Back-project every point with K (pixel u, v, depth z -> camera x = (u - cx) z / fx,
   y = (v - cy) z / fy, z; y points down) and move it to an approximate LiDAR origin: KITTI's
   HDL-64E sits about 8 cm above and 27 cm behind the colour camera, i.e. at camera coordinates
   ``offset = (0, -0.08, -0.27)`` (:data:`KITTI_LIDAR_OFFSET`), axes parallel to the camera's.
2. Elevation of each point, seen from there: ``atan2(-y, hypot(x, z))``.
3. That frame is only approximate: the rectified KITTI camera is rolled by 0.6-0.75 deg and
   pitched by -0.3 to +0.6 deg against the LiDAR (``R0_rect`` and ``Tr_velo_to_cam`` of the three
   frames below), and the rings are straightest when seen from 0.17-0.2 m above the origin of
   KITTI's velodyne coordinates (measured below: the lasers do not sit at that origin), so the
   elevation of one ring drifts with azimuth (roll, pitch) and with 1 / range (height) by up to
   ~1 deg - more than the 0.33 deg between two rings of the HDL-64E's upper block. So
   :func:`align_lidar` first refines that frame by **maximising the sharpness of the elevation
   histogram** (sum of squared bin probabilities, 0.02 deg bins, Gaussian-smoothed): a grid
   search over roll (+-1.5 deg), height (-0.1..0.4 m), then pitch (+-2 deg), then a local
   refinement. The frame is rotated by roll (about the camera's z axis) and pitch (about x) and
   the origin raised by the height. No calibration file is needed.
4. Rings = peaks of the smoothed elevation histogram (``scipy.signal.find_peaks``; peaks at
   least ``max(0.2 deg, 1.5 pixel rows)`` apart, with a prominence of at least 10 % of the
   median peak height, and at least 5 points); every point goes to the peak between the two
   histogram minima around it. Rings are numbered from the top (0 = highest elevation) and
   :func:`reduce_beams` keeps the rings whose number is a multiple of k.

Measured on the three real KITTI scans of ``../shared/realdata/kitti/lidar_frames`` (HDL-64E
scans projected into the left colour image; ``tests/test_robustness.py``): 46, 46 and 46
rings; without step 3 the histogram is smeared and its peaks are not the rings. 46 of 64 is
what the camera sees: 32 rings about 0.34 deg apart (the upper block, +1.8 to -8.9 deg here) and 14
about 0.5 deg apart (-9.6 to -16.5 deg); the rest of the lower block (to about -25 deg) hits the
road below the image. The roll and pitch found by
step 3 agree with the frames' calibration files (``R0_rect`` and ``Tr_velo_to_cam``) within 0.05 deg
(roll) and 0.15 deg (pitch), each ring holds about one point per image column, and keeping every
second ring keeps 50-51 % of the points. Approximations: one origin and one rigid frame for all
lasers (their individual offsets are ignored; the elevation error they cause grows as 1 / range,
so near points are the first to land in a neighbouring ring), rings closer than 1.5 pixel rows
(low-resolution frames) are not separated, and "every k-th ring" thins the real sensor's
uneven laser pattern, not 64 evenly spaced beams.

**Sparsification and AUSE.** Over the valid pixels of a frame, with per-pixel error ``e =
pred - gt``: remove the fraction ``f`` = 0, 0.01, ..., 0.99 of the pixels the network is least
confident about (the lowest ``confidence`` first) and take the RMSE of the rest; the oracle
removes the largest ``|e|`` first, the random order is a seeded permutation. Curves are divided
by the RMSE of all pixels (their value at ``f = 0``) so that they start at 1. **AUSE** = the area
between the network's curve and the oracle's over [0, 1), as the left Riemann sum with step 0.01:
``AUSE = 0.01 * sum_f (curve(f) - oracle(f))`` (0 = the confidence orders the pixels exactly as
their true errors; the report also gives it in the table unit, without the normalisation).
**AURG** = the same area between the random curve and the network's (> 0: better than random).
Both are per frame, then averaged (the same as the area of the averaged curves).
**Reliability diagram**: the pixels binned by confidence (10 equal bins over [0, 1]); per bin the
fraction whose predicted plane is right, i.e. ``plane_index`` equals the plane of the ground
truth (:func:`prjax.pr.encode` of gt with the frame's planes); ECE = the pixel-weighted mean of
|accuracy - mean confidence| over the bins.

Bad input (no selected frame with ground truth and a sparse input, unknown baselines or
settings, a negative frame count) raises a :class:`~prjax.errors.PRJaxError`; the command line
(:mod:`prjax.tools.robustness`) prints it and exits with status 2.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
import sys
import time
from typing import Mapping, Sequence

import jax.numpy as jnp
import numpy as np
import scipy.ndimage
import scipy.signal

from prjax import baselines as bl
from prjax import evaluate as ev
from prjax import metrics as metrics_lib
from prjax import pr, viz
from prjax.checkpoint import Checkpoint, load_checkpoint
from prjax.data.sparse import PATTERNS, pattern_sparse, uniform_sparse
from prjax.errors import DataError, OutputError, UsageError
from prjax.model import inference_fn
from prjax.paths import absolute

__all__ = [
    "FULL", "KITTI_LIDAR_OFFSET", "QUICK", "LidarAlignment", "RingScan", "Settings", "add_depth_noise",
    "add_outliers", "align_lidar", "ause", "calibration_frame", "find_rings", "lidar_elevations", "outlier_count",
    "pattern_sparse", "protocol_rng", "reduce_beams", "reliability", "render_markdown", "run_robustness",
    "select_frames", "sparsification_curve", "sparsification_fractions", "write_report",
]

KITTI_LIDAR_OFFSET = (0.0, -0.08, -0.27)   # HDL-64E origin in camera coordinates (x right, y down, z forward), m
REPORT_METRICS = (("rmse", "RMSE"), ("mae", "MAE"), ("rel", "REL"))
PROTOCOLS = ("frames", "standard", "density", "patterns", "beams", "outliers", "noise", "calibration")
_TAG = 0x0B57  # separates the robustness streams from the training / evaluation streams


@dataclasses.dataclass(frozen=True)
class Settings:
    """The settings of every protocol (:data:`FULL`, or :data:`QUICK` for a smoke run)."""
    densities: tuple[int, ...] = (5, 50, 100, 200, 500, 1000, 5000, 20000)
    patterns: tuple[str, ...] = PATTERNS
    pattern_points: int = 500
    beam_steps: tuple[int, ...] = (2, 4, 8)            # keep every k-th ring: 64 -> 32 / 16 / 8 beams
    outlier_fractions: tuple[float, ...] = (0.01, 0.05, 0.10)
    noise_sigmas: tuple[float, ...] = (0.01, 0.05, 0.10)
    sparsification_steps: int = 100                    # fractions 0, 1/steps, ..., (steps-1)/steps
    reliability_bins: int = 10
    max_frames: int = 10

    def check(self) -> "Settings":
        if any(int(n) < 1 for n in self.densities):
            raise UsageError(f"densities must be >= 1 point, got {self.densities}")
        if not set(self.patterns) <= set(PATTERNS):
            raise UsageError(f"patterns must be some of {PATTERNS}, got {self.patterns}")
        if any(int(k) < 2 for k in self.beam_steps):
            raise UsageError(f"beam steps (keep every k-th ring) must be >= 2, got {self.beam_steps}")
        if any(not 0 < f <= 1 for f in self.outlier_fractions):
            raise UsageError(f"outlier fractions must be in (0, 1], got {self.outlier_fractions}")
        if any(not s > 0 for s in self.noise_sigmas):
            raise UsageError(f"noise sigmas must be > 0, got {self.noise_sigmas}")
        if self.sparsification_steps < 2 or self.reliability_bins < 1:
            raise UsageError("sparsification_steps must be >= 2 and reliability_bins >= 1")
        return self


FULL = Settings()
QUICK = Settings(densities=(5, 50, 500, 5000), beam_steps=(2, 4), outlier_fractions=(0.05,), noise_sigmas=(0.05,),
                 max_frames=2)


# ============================================================================ seeding
def protocol_rng(seed: int, index: int, protocol: str, setting: int = 0) -> np.random.Generator:
    """The generator of one random input: depends only on (seed, frame index, protocol, setting)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    return np.random.default_rng(np.random.SeedSequence(
        [int(seed), _TAG, int(index), PROTOCOLS.index(protocol), int(setting)]))


def _setting_id(value: float) -> int:
    """An integer id of a fractional setting (1e-4 resolution) for :func:`protocol_rng`."""
    return int(round(float(value) * 10000))


def _ordinal(k: int) -> str:
    k = int(k)
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"


def select_frames(num_available: int, num: int, seed: int = 0) -> list[int]:
    """``num`` distinct frame indices out of ``num_available`` (seeded, sorted); all when ``num`` is 0 or
    at least ``num_available``."""
    if num <= 0 or num >= num_available:
        return list(range(num_available))
    rng = protocol_rng(seed, num_available, "frames")
    return sorted(int(i) for i in rng.choice(num_available, size=int(num), replace=False))


# ============================================================================ protocols 1, 2: draws
# ============================================================================ protocol 3: LiDAR rings
@dataclasses.dataclass(frozen=True)
class LidarAlignment:
    """Refinement of the approximate LiDAR frame: rotation by ``roll`` (deg, about the camera's z axis)
    and ``pitch`` (deg, about x), origin raised by ``height`` (m); ``sharpness`` of its elevations."""
    roll: float = 0.0
    pitch: float = 0.0
    height: float = 0.0
    sharpness: float = float("nan")

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else float(v))
                for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class RingScan:
    """The rings of a projected scan: ``ring`` (H, W) int32 ring number from the top (0 = highest
    elevation), -1 = no point; ``elevations`` (R,) deg, ring centres in the same order."""
    ring: np.ndarray
    elevations: np.ndarray
    alignment: LidarAlignment

    @property
    def num_rings(self) -> int:
        return int(self.elevations.size)

    def points_per_ring(self) -> np.ndarray:
        return np.bincount(self.ring[self.ring >= 0], minlength=self.num_rings)


def _points(sparse: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(flat indices of the valid points, (N, 3) camera coordinates back-projected with K)."""
    d = np.asarray(sparse, np.float64)
    d = d.reshape(d.shape[0], d.shape[1])
    flat = np.flatnonzero(d.reshape(-1) > 0)
    v, u = np.divmod(flat, d.shape[1])
    z = d.reshape(-1)[flat]
    K = np.asarray(K, np.float64)
    xyz = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    return flat, xyz


def _rotation(roll_deg: float, pitch_deg: float) -> np.ndarray:
    r, p = math.radians(roll_deg), math.radians(pitch_deg)
    rz = np.array([[math.cos(r), -math.sin(r), 0.0], [math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(p), -math.sin(p)], [0.0, math.sin(p), math.cos(p)]])
    return rx @ rz


def _elevations(xyz: np.ndarray, offset, roll: float = 0.0, pitch: float = 0.0, height: float = 0.0) -> np.ndarray:
    """Elevation (deg) of camera points seen from ``offset`` raised by ``height``, frame rotated by roll, pitch."""
    origin = np.asarray(offset, np.float64) - np.array([0.0, height, 0.0])
    p = (xyz - origin) @ _rotation(roll, pitch).T
    return np.degrees(np.arctan2(-p[:, 1], np.hypot(p[:, 0], p[:, 2])))


def lidar_elevations(sparse, K, offset=KITTI_LIDAR_OFFSET, alignment: LidarAlignment | None = None) -> np.ndarray:
    """Elevation (deg, > 0 above the horizon) of every valid point of ``sparse``, in row-major pixel order,
    seen from the LiDAR origin ``offset`` (camera coordinates, m), refined by ``alignment``."""
    a = alignment or LidarAlignment()
    return _elevations(_points(sparse, K)[1], offset, a.roll, a.pitch, a.height)


BIN_DEG = 0.02          # elevation histogram bin
SMOOTH_DEG = 0.03       # its Gaussian smoothing (sigma)


def _histogram(elev: np.ndarray, smooth_deg: float = SMOOTH_DEG) -> tuple[np.ndarray, float]:
    """(Gaussian-smoothed counts in BIN_DEG bins, elevation of the left edge of bin 0)."""
    pad = 10 + int(4 * smooth_deg / BIN_DEG)
    lo = math.floor(float(elev.min()) / BIN_DEG) * BIN_DEG - pad * BIN_DEG
    idx = np.floor((elev - lo) / BIN_DEG).astype(np.int64)
    counts = np.bincount(idx, minlength=int(idx.max()) + pad + 1).astype(np.float64)
    return scipy.ndimage.gaussian_filter1d(counts, smooth_deg / BIN_DEG, mode="constant"), lo


def _sharpness(elev: np.ndarray) -> float:
    h, _ = _histogram(elev)
    p = h / h.sum()
    return float(np.sum(p * p))


def align_lidar(sparse, K, offset=KITTI_LIDAR_OFFSET, *, roll_range: float = 1.5, pitch_range: float = 2.0,
                height_range: tuple[float, float] = (-0.1, 0.4), min_points: int = 200) -> LidarAlignment:
    """The roll, pitch and origin height that make the rings sharpest (module docstring, step 3).

    Grid search, maximising the sum of squared probabilities of the smoothed elevation histogram:
    roll (0.1 deg steps) x height (0.05 m) at pitch 0, then pitch (0.25 deg), then a local grid
    (0.05 deg, 0.1 deg, 0.025 m) around the best. Scans with fewer than ``min_points`` points are
    too thin to align: the identity alignment is returned.
    """
    xyz = _points(sparse, K)[1]
    if xyz.shape[0] < min_points:
        return LidarAlignment()

    def score(r, p, h):
        return _sharpness(_elevations(xyz, offset, r, p, h))

    def search(rolls, pitches, heights, best):
        for r in rolls:
            for p in pitches:
                for h in heights:
                    s = score(r, p, h)
                    if s > best[0]:
                        best = (s, (float(r), float(p), float(h)))
        return best

    best = (score(0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    rolls = np.round(np.arange(-roll_range, roll_range + 1e-9, 0.1), 4)
    heights = np.round(np.arange(height_range[0], height_range[1] + 1e-9, 0.05), 4)
    best = search(rolls, [0.0], heights, best)
    r0, _, h0 = best[1]
    best = search([r0], np.round(np.arange(-pitch_range, pitch_range + 1e-9, 0.25), 4), [h0], best)
    r0, p0, h0 = best[1]
    best = search(np.round(r0 + np.arange(-3, 4) * 0.05, 4), np.round(p0 + np.arange(-2, 3) * 0.1, 4),
                  np.round(np.clip(h0 + np.arange(-2, 3) * 0.025, *height_range), 4), best)
    r, p, h = best[1]
    return LidarAlignment(roll=r, pitch=p, height=h, sharpness=best[0])


def _ring_peaks(elev: np.ndarray, min_separation: float, min_prominence: float, min_points: int):
    """(ring centres ascending, boundaries between them) of the elevation histogram."""
    h, lo = _histogram(elev)

    def centre(i):
        return lo + (np.asarray(i) + 0.5) * BIN_DEG

    dist = max(1, int(round(min_separation / BIN_DEG)))
    cand, _ = scipy.signal.find_peaks(h, distance=dist)
    if cand.size == 0:
        return np.array([float(np.median(elev))]), np.zeros(0)
    peaks, _ = scipy.signal.find_peaks(h, distance=dist, prominence=min_prominence * float(np.median(h[cand])))
    if peaks.size == 0:
        peaks = cand[[int(np.argmax(h[cand]))]]
    while True:
        bounds = np.array([a + int(np.argmin(h[a:b + 1])) for a, b in zip(peaks[:-1], peaks[1:])], np.int64)
        edges = centre(bounds)
        counts = np.bincount(np.searchsorted(edges, elev), minlength=peaks.size)
        if peaks.size == 1 or counts.min() >= min_points:
            return centre(peaks), edges
        peaks = np.delete(peaks, int(np.argmin(counts)))


def find_rings(sparse, K, offset=KITTI_LIDAR_OFFSET, *, align: bool = True, alignment: LidarAlignment | None = None,
               min_separation: float = 0.2, min_prominence: float = 0.1, min_points: int = 5) -> RingScan:
    """Sort the points of a projected LiDAR scan into rings (module docstring: the ring method).

    Args:
      sparse: (H, W) or (H, W, 1) depth in metres, 0 = no point (e.g. KITTI's velodyne_raw).
      K: (3, 3) intrinsics of that image.
      offset: approximate LiDAR origin in camera coordinates (x right, y down, z forward), metres.
      align: refine that frame with :func:`align_lidar` (ignored when ``alignment`` is given).
      min_separation: rings closer than this (deg) or than 1.5 pixel rows are one ring.
      min_prominence: a histogram peak must stand out by this fraction of the median peak height.
      min_points: rings with fewer points are merged into a neighbour.
    """
    d = np.asarray(sparse)
    d = d.reshape(d.shape[0], d.shape[1])
    if alignment is None:
        alignment = align_lidar(d, K, offset) if align else LidarAlignment()
    flat, xyz = _points(d, K)
    ring = np.full(d.shape, -1, np.int32)
    if flat.size == 0:
        return RingScan(ring, np.zeros(0), alignment)
    elev = _elevations(xyz, offset, alignment.roll, alignment.pitch, alignment.height)
    row_deg = math.degrees(math.atan(1.0 / float(np.asarray(K)[1, 1])))
    centres, edges = _ring_peaks(elev, max(min_separation, 1.5 * row_deg), min_prominence, min_points)
    label = np.searchsorted(edges, elev)                 # 0 = lowest ring
    ring.reshape(-1)[flat] = (centres.size - 1 - label).astype(np.int32)
    return RingScan(ring, centres[::-1].copy(), alignment)


def reduce_beams(sparse, rings: RingScan, keep_every: int) -> np.ndarray:
    """``sparse`` with only the rings whose number (from the top) is a multiple of ``keep_every``."""
    if int(keep_every) < 1:
        raise UsageError(f"keep_every must be >= 1, got {keep_every}")
    d = np.asarray(sparse, np.float32)
    keep = (rings.ring >= 0) & (rings.ring % int(keep_every) == 0)
    return np.where(keep.reshape(d.shape), d, np.float32(0)).astype(np.float32)


# ============================================================================ protocol 4: outliers, noise
def outlier_count(num_points: int, fraction: float) -> int:
    """How many of ``num_points`` input points :func:`add_outliers` replaces: ``fraction * num_points``
    rounded to the nearest integer (halves up)."""
    return int(math.floor(float(fraction) * int(num_points) + 0.5))


def add_outliers(sparse, gt, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """``sparse`` with :func:`outlier_count` of its ``n`` points (drawn without replacement) replaced by
    depths uniform in [min, max] of the valid ``gt`` (of ``sparse`` when ``gt`` has no valid pixel)."""
    if not 0 <= fraction <= 1:
        raise UsageError(f"the outlier fraction must be in [0, 1], got {fraction}")
    d = np.array(sparse, np.float32, copy=True)
    flat = d.reshape(-1)
    pts = np.flatnonzero(flat > 0)
    m = outlier_count(pts.size, fraction)
    if m == 0:
        return d
    ref = np.asarray(gt).reshape(-1)
    ref = ref[ref > 0] if (ref > 0).any() else flat[pts]
    lo, hi = float(ref.min()), float(ref.max())
    pick = rng.choice(pts, size=m, replace=False)
    flat[pick] = rng.uniform(lo, hi, size=m).astype(np.float32)
    return d


def add_depth_noise(sparse, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Each point of ``sparse`` times ``1 + sigma * n``, ``n ~ N(0, 1)`` (depth-proportional noise), floored
    at 1 % of its depth so that it stays a measurement (> 0)."""
    if not sigma >= 0:
        raise UsageError(f"the noise sigma must be >= 0, got {sigma}")
    d = np.array(sparse, np.float32, copy=True)
    flat = d.reshape(-1)
    pts = np.flatnonzero(flat > 0)
    noisy = flat[pts] * (1.0 + sigma * rng.standard_normal(pts.size))
    flat[pts] = np.maximum(noisy, 0.01 * flat[pts]).astype(np.float32)
    return d


# ============================================================================ protocol 5: calibration
def sparsification_fractions(steps: int = 100) -> np.ndarray:
    """0, 1/steps, ..., (steps - 1)/steps: the removed fractions of a sparsification curve."""
    return np.arange(int(steps)) / float(steps)


def sparsification_curve(errors, scores, fractions=None) -> np.ndarray:
    """RMSE of the pixels left after removing the fraction ``f`` with the lowest ``scores``, per ``f``.

    ``errors`` and ``scores`` are 1-D over the same pixels; ties are broken by position (stable
    sort), and at least one pixel is always kept. The oracle curve is ``scores = -|errors|``.
    """
    e = np.asarray(errors, np.float64).reshape(-1)
    s = np.asarray(scores, np.float64).reshape(-1)
    if e.size == 0 or e.shape != s.shape:
        raise ValueError(f"errors {e.shape} and scores {s.shape} must be equal, non-empty 1-D arrays")
    f = sparsification_fractions() if fractions is None else np.asarray(fractions, np.float64)
    order = np.argsort(-s, kind="stable")                       # most confident first
    cum = np.cumsum(e[order] ** 2)
    keep = np.maximum(1, e.size - np.floor(f * e.size + 1e-9).astype(np.int64))
    return np.sqrt(cum[keep - 1] / keep)


def ause(curve, oracle, fractions=None) -> float:
    """Area between a sparsification curve and the oracle's over [0, 1): the left Riemann sum
    ``sum_i (f_{i+1} - f_i) (curve_i - oracle_i)`` with ``f_n = 1``."""
    c, o = np.asarray(curve, np.float64), np.asarray(oracle, np.float64)
    f = sparsification_fractions(c.size) if fractions is None else np.asarray(fractions, np.float64)
    width = np.diff(np.append(f, 1.0))
    return float(np.sum(width * (c - o)))


def reliability(confidence, correct, bins: int = 10) -> dict:
    """Reliability diagram: ``bins`` equal confidence bins over [0, 1] (the last one closed).

    Returns ``edges`` (bins + 1), per bin ``count``, ``confidence`` (mean) and ``accuracy``
    (fraction correct; None for empty bins), and ``ece`` = sum_b n_b / N |accuracy_b - confidence_b|.
    """
    c = np.asarray(confidence, np.float64).reshape(-1)
    ok = np.asarray(correct, bool).reshape(-1)
    if c.shape != ok.shape:
        raise ValueError(f"confidence {c.shape} and correct {ok.shape} must have the same size")
    edges = np.linspace(0.0, 1.0, int(bins) + 1)
    b = np.clip(np.floor(c * bins).astype(np.int64), 0, bins - 1)
    n = np.bincount(b, minlength=bins)
    csum = np.bincount(b, weights=c, minlength=bins)
    asum = np.bincount(b, weights=ok.astype(np.float64), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf, acc = csum / n, asum / n
    filled = n > 0
    ece = float(np.sum(n[filled] * np.abs(acc[filled] - conf[filled])) / max(1, n.sum()))
    return {"edges": edges.tolist(), "count": n.tolist(),
            "confidence": [float(x) if f else None for x, f in zip(conf, filled)],
            "accuracy": [float(x) if f else None for x, f in zip(acc, filled)],
            "ece": ece, "accuracy_all": float(ok.mean()) if ok.size else None,
            "mean_confidence": float(c.mean()) if c.size else None}


def calibration_frame(pred, gt, confidence, plane_index, planes, rng: np.random.Generator, *,
                      fractions, bins: int = 10, max_depth: float | None = None) -> dict:
    """Sparsification curves (model, oracle, random; absolute and normalised), AUSE, AURG and the
    per-pixel data of the reliability diagram of one frame (all (H, W[, 1]) maps, metres)."""
    g = np.asarray(gt, np.float32).reshape(-1)
    valid = g > 0
    if max_depth:
        valid &= g <= max_depth
    if not valid.any():
        return {}
    err = (np.asarray(pred, np.float32).reshape(-1) - g)[valid]
    conf = np.asarray(confidence, np.float32).reshape(-1)[valid]
    curves = {"model": sparsification_curve(err, conf, fractions),
              "oracle": sparsification_curve(err, -np.abs(err), fractions),
              "random": sparsification_curve(err, rng.permutation(err.size), fractions)}
    full = float(curves["model"][0])
    norm = {k: v / full if full > 0 else np.zeros_like(v) for k, v in curves.items()}
    gt_plane = np.asarray(pr.encode(jnp.asarray(np.asarray(gt, np.float32).reshape(1, *np.shape(gt)[:2], 1)),
                                    jnp.asarray(np.asarray(planes, np.float32).reshape(1, -1)))[0])
    correct = (gt_plane.reshape(-1) == np.asarray(plane_index).reshape(-1))[valid]
    return {"curves": curves, "curves_normalised": norm, "rmse": full,
            "ause": ause(norm["model"], norm["oracle"], fractions),
            "ause_abs": ause(curves["model"], curves["oracle"], fractions),
            "aurg": ause(norm["random"], norm["model"], fractions),
            "confidence": conf, "correct": correct}


# ============================================================================ the run
def _lidar_input(cfg, lidar: str) -> tuple[bool, str]:
    """(is the standard sparse input a LiDAR scan, why) for ``lidar`` = auto | yes | no."""
    d = cfg.data
    if lidar == "yes":
        return True, "--lidar yes"
    if lidar == "no":
        return False, "--lidar no"
    if lidar != "auto":
        raise UsageError(f"--lidar must be auto, yes or no, got {lidar!r}")
    if d.dataset == "kitti":
        return True, "KITTI velodyne_raw"
    if d.dataset == "synthetic" and d.scene == "outdoor" and d.sparse in ("lidar", "given"):
        return True, "synthetic outdoor LiDAR (prjax.data.sparse.lidar_sparse)"
    what = {"nyu": "NYU: uniform random points", "folder": "folder data (pass --lidar yes for LiDAR scans)",
            "synthetic": f"synthetic {d.scene}: {d.sparse} points"}.get(d.dataset, d.dataset)
    return False, f"the standard input is not a LiDAR scan ({what})"


class _Scorer:
    """The network and the baselines on one frame and one sparse input -> per-method SI metrics."""

    def __init__(self, ck: Checkpoint, baselines: Sequence[str], max_depth):
        self.ck, self.baselines, self.max_depth = ck, tuple(baselines), max_depth
        self.fn = inference_fn(ck.config.model)
        self.net = "prnet" if ck.name == "prnet" else "regression"
        self.methods = (self.net,) + self.baselines
        self.labels = {self.net: ck.label, **{b: bl.LABELS[b] for b in self.baselines}}

    def __call__(self, sample: dict, sparse: np.ndarray, keep_outputs: bool = False):
        gt = sample["gt"][None]
        out = self.fn(self.ck.variables, jnp.asarray(sample["rgb"][None]), jnp.asarray(sparse[None]))
        preds = {self.net: np.asarray(out["depth"][0], np.float32)}
        for b in self.baselines:
            preds[b] = bl.BASELINES[b](sparse)
        scores = {}
        for m, p in preds.items():
            host = {k: float(np.asarray(v)[0]) for k, v in
                    metrics_lib.depth_metrics(p[None], gt, self.max_depth).items()}
            scores[m] = host
        if keep_outputs:
            return scores, {k: np.asarray(v[0]) for k, v in out.items()}
        return scores


def _mean(rows: Sequence[dict]) -> dict:
    rows = [r for r in rows if r.get("num_valid", 0) > 0]
    if not rows:
        return {k: None for k in metrics_lib.METRIC_KEYS}
    return {k: float(np.mean([r[k] for r in rows])) for k in metrics_lib.METRIC_KEYS}


class _Sweep:
    """One protocol's settings: per setting, per method, the per-frame metrics and input sizes."""

    def __init__(self, name: str, methods: Sequence[str]):
        self.name, self.methods = name, tuple(methods)
        self.settings: dict = {}

    def add(self, key, label: str, frame: str, points: int, scores: dict, info: Mapping | None = None,
            **per_frame):
        """One frame's scores of setting ``key``; ``info`` describes the setting, ``per_frame`` values
        (e.g. ``capped=True``) are collected into one list per name."""
        s = self.settings.setdefault(key, {"setting": key, "label": label, **(info or {}), "frames": [],
                                           "points": [], "per_frame": {m: [] for m in self.methods}})
        s["frames"].append(frame)
        s["points"].append(int(points))
        for k, v in per_frame.items():
            s.setdefault(k, []).append(v)
        for m in self.methods:
            s["per_frame"][m].append(scores[m])

    def result(self) -> dict:
        out = []
        for s in self.settings.values():
            row = {k: v for k, v in s.items() if k != "per_frame"}
            row["mean_points"] = float(np.mean(s["points"])) if s["points"] else 0.0
            if "capped" in s:
                row["capped_frames"] = int(sum(s["capped"]))
            row["metrics"] = {m: _mean(s["per_frame"][m]) for m in self.methods}
            row["per_frame_rmse"] = {m: [r["rmse"] for r in s["per_frame"][m]] for m in self.methods}
            out.append(row)
        return {"settings": out}


def run_robustness(checkpoint, out_dir, *, dataset: str | None = None, data_path=None, height: int = 0,
                   width: int = 0, quick: bool = False, settings: Settings | None = None,
                   max_frames: int | None = None, seed: int = 0, lidar: str = "auto",
                   baselines: Sequence[str] = ev.BASELINE_METHODS, depth_scale: float | None = None,
                   command: str | None = None, verbose: bool = True) -> dict:
    """Run every protocol on ``checkpoint`` (a :class:`~prjax.checkpoint.Checkpoint` or a path) and write
    ``robustness.md``, ``robustness.json`` and the plots into ``out_dir``; returns the JSON dict.

    ``dataset`` / ``data_path`` / ``height`` / ``width`` select the evaluation data as in
    :func:`prjax.evaluate.prepare_data_config` (default: the checkpoint's config). ``settings``
    (default :data:`FULL`, or :data:`QUICK` with ``quick``); ``max_frames`` overrides its frame
    count (0 = every frame of the split). ``lidar``: whether the standard input is a LiDAR scan
    (auto | yes | no; runs protocol 3).
    """
    t_start = time.perf_counter()
    say = print if verbose else (lambda *a, **k: None)
    st = (settings or (QUICK if quick else FULL)).check()
    unknown = [b for b in baselines if b not in bl.BASELINES]
    if unknown:
        raise UsageError(f"unknown baselines {unknown}; expected some of {tuple(bl.BASELINES)}")
    ck = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    cfg = ev.prepare_data_config(copy.deepcopy(ck.config), dataset, data_path, height, width,
                                 depth_scale=depth_scale)
    n_frames = st.max_frames if max_frames is None else int(max_frames)
    if n_frames < 0:
        raise UsageError(f"--max_frames must be >= 0 (0 = all frames), got {n_frames}")
    is_lidar, lidar_reason = _lidar_input(cfg, lidar)
    units = ev.table_units(cfg.data, cfg.model)
    max_depth = float(cfg.get("eval_max_depth", 0.0) or 0.0) or None
    out = absolute(out_dir)
    ds = ev.make_eval_dataset(cfg)
    indices = select_frames(len(ds), n_frames, seed)
    scorer = _Scorer(ck, baselines, max_depth)
    methods = scorer.methods
    say(f"prjax robustness: {ck.label} on {cfg.data.dataset}, {len(indices)} of {len(ds)} frames, "
        f"methods: {', '.join(scorer.labels[m] for m in methods)}")

    sweeps = {p: _Sweep(p, methods) for p in ("standard", "density", "patterns", "beams", "outliers", "noise")}
    rings_info, calib_frames, used, skipped = [], [], [], []
    fractions = sparsification_fractions(st.sparsification_steps)
    do_calibration = ck.name == "prnet"
    for n_done, i in enumerate(indices):
        s = ds.get(i)
        name = str(s["name"])
        gt, base = s["gt"], s["sparse"]
        n_valid = int((gt > 0).sum())
        if n_valid == 0:
            skipped.append({"frame": name, "reason": "no valid ground truth"})
            continue
        if not (base > 0).any():
            skipped.append({"frame": name, "reason": "the standard sparse input has no point"})
            continue
        used.append(name)
        t0 = time.perf_counter()
        n_base = int((base > 0).sum())
        scores, outputs = scorer(s, base, keep_outputs=True)
        sweeps["standard"].add("standard", "standard input", name, n_base, scores)
        for level_sweep, zero_label in (("outliers", "0 % (standard input)"), ("noise", "0 % (standard input)")):
            sweeps[level_sweep].add(0.0, zero_label, name, n_base, scores)
        for num in st.densities:
            sp = uniform_sparse(gt, int(num), protocol_rng(seed, i, "density", int(num)))
            sweeps["density"].add(int(num), f"{num} points", name, int((sp > 0).sum()), scorer(s, sp),
                                  {"requested": int(num)}, capped=n_valid < int(num))
        for pattern in st.patterns:
            num = min(int(st.pattern_points), n_valid)
            sp = pattern_sparse(pattern, gt, s["rgb"], num, protocol_rng(seed, i, "patterns", PATTERNS.index(pattern)))
            sweeps["patterns"].add(pattern, pattern, name, int((sp > 0).sum()), scorer(s, sp),
                                   {"requested": int(st.pattern_points)}, capped=n_valid < int(st.pattern_points))
        if is_lidar:
            rs = find_rings(base, s["K"])
            rings_info.append({"frame": name, "num_rings": rs.num_rings, "points": n_base,
                               "alignment": rs.alignment.to_dict(),
                               "elevations": [round(float(e), 3) for e in rs.elevations],
                               "points_per_ring": rs.points_per_ring().tolist()})
            sweeps["beams"].add(1, "all rings", name, n_base, scores, {"keep_every": 1})
            for k in st.beam_steps:
                sp = reduce_beams(base, rs, k)
                if not (sp > 0).any():
                    continue
                sweeps["beams"].add(int(k), f"every {_ordinal(k)} ring", name, int((sp > 0).sum()), scorer(s, sp),
                                    {"keep_every": int(k)})
        for f in st.outlier_fractions:
            sp = add_outliers(base, gt, f, protocol_rng(seed, i, "outliers", _setting_id(f)))
            sweeps["outliers"].add(float(f), f"{100 * f:g} % outliers", name, int((sp > 0).sum()), scorer(s, sp),
                                   replaced=outlier_count(n_base, f))
        for sg in st.noise_sigmas:
            sp = add_depth_noise(base, sg, protocol_rng(seed, i, "noise", _setting_id(sg)))
            sweeps["noise"].add(float(sg), f"sigma {100 * sg:g} %", name, int((sp > 0).sum()), scorer(s, sp))
        if do_calibration:
            c = calibration_frame(outputs["depth"], gt, outputs["confidence"], outputs["plane_index"],
                                  outputs["planes"], protocol_rng(seed, i, "calibration"), fractions=fractions,
                                  bins=st.reliability_bins, max_depth=max_depth)
            if c:
                c["frame"] = name
                calib_frames.append(c)
        say(f"  {n_done + 1}/{len(indices)} {name}: {time.perf_counter() - t0:.1f} s")
    if not used:
        raise DataError(f"none of the {len(indices)} selected {cfg.data.dataset} frames has ground truth and a "
                        f"sparse input ({'; '.join(x['frame'] + ': ' + x['reason'] for x in skipped[:3])}): "
                        "nothing to measure")

    protocols = {k: v.result() for k, v in sweeps.items()}
    if is_lidar:
        protocols["beams"].update({"source": lidar_reason, "rings": rings_info,
                                   "method": "elevation histogram peaks after self-alignment (prjax.robustness)"})
    else:
        protocols["beams"] = {"skipped": lidar_reason}
    if not do_calibration:
        protocols["calibration"] = {"skipped": f"the checkpoint is a {ck.name} network: it has no per-pixel "
                                               "confidence (only PR-Net's max softmax probability is measured)"}
    elif not calib_frames:
        protocols["calibration"] = {"skipped": "no frame with valid ground truth"}
    else:
        protocols["calibration"] = _calibration_summary(calib_frames, fractions, st.reliability_bins)

    results = {
        "checkpoint": str(ck.path), "step": ck.step, "model": ck.name, "label": ck.label,
        "dataset": cfg.data.dataset, "scene": cfg.data.scene if cfg.data.dataset == "synthetic" else None,
        "data_path": cfg.data.path or None, "seed": int(seed), "quick": bool(quick),
        "settings": dataclasses.asdict(st), "units": units, "eval_max_depth": max_depth,
        "frame_indices": indices, "frames": used, "skipped_frames": skipped,
        "methods": {m: scorer.labels[m] for m in methods}, "protocols": protocols,
        "command": command,
    }
    results["seconds"] = time.perf_counter() - t_start
    write_report(results, out)
    say(f"wrote {out / 'robustness.md'} and {out / 'robustness.json'} ({results['seconds']:.0f} s)")
    return results


def _calibration_summary(frames: list[dict], fractions: np.ndarray, bins: int) -> dict:
    conf = np.concatenate([f["confidence"] for f in frames])
    correct = np.concatenate([f["correct"] for f in frames])

    def mean_curve(key, k):
        return np.mean([f[key][k] for f in frames], axis=0).tolist()

    return {
        "fractions": fractions.tolist(),
        "curves_normalised": {k: mean_curve("curves_normalised", k) for k in ("model", "oracle", "random")},
        "curves": {k: mean_curve("curves", k) for k in ("model", "oracle", "random")},
        "ause": float(np.mean([f["ause"] for f in frames])),
        "ause_abs": float(np.mean([f["ause_abs"] for f in frames])),
        "aurg": float(np.mean([f["aurg"] for f in frames])),
        "per_frame": [{"frame": f["frame"], "rmse": f["rmse"], "ause": f["ause"], "ause_abs": f["ause_abs"],
                       "aurg": f["aurg"], "pixels": int(f["confidence"].size)} for f in frames],
        "reliability": reliability(conf, correct, bins),
        "definition": "sparsification by confidence (lowest removed first) vs oracle (largest |error| first) and "
                      "random; curves normalised by the all-pixel RMSE; AUSE = left Riemann sum of "
                      "(model - oracle) over removed fractions [0, 1) in steps of 1/steps; AURG = the same of "
                      "(random - model); per frame, then averaged",
    }


# ============================================================================ report
def _scale(units: str) -> tuple[float, str]:
    """(factor from metres, unit name) of RMSE / MAE in the table units."""
    return (1000.0, "mm") if units == "kitti" else (1.0, "m")


def _fmt(v, metric: str, units: str) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if metric == "rel":
        return f"{v:.4f}"
    f, _ = _scale(units)
    return f"{v * f:.1f}" if units == "kitti" else f"{v * f:.4f}"


def _row_label(r: dict) -> str:
    capped = r.get("capped_frames", 0)
    return r["label"] + (f" (capped on {capped} of {len(r['frames'])} frames)" if capped else "")


def _bold_best(vals: list, metric: str, units: str) -> list[str]:
    finite = [v for v in vals if v is not None and math.isfinite(v)]
    best = min(finite) if finite else None
    return [(f"**{_fmt(v, metric, units)}**" if v is not None and v == best else _fmt(v, metric, units)) for v in vals]


def _metric_table(rows: list[dict], methods: Mapping[str, str], metric: str, units: str, first: str) -> list[str]:
    head = f"| {first} | points (mean) | " + " | ".join(methods.values()) + " |"
    lines = [head, "|" + "---|" * (len(methods) + 2)]
    for r in rows:
        cells = _bold_best([r["metrics"][m][metric] for m in methods], metric, units)
        lines.append(f"| {_row_label(r)} | {r['mean_points']:.0f} | " + " | ".join(cells) + " |")
    return lines


def _method_table(row: dict, methods: Mapping[str, str], units: str) -> list[str]:
    """One input, one line per method, RMSE / MAE / REL columns."""
    _, u = _scale(units)
    lines = [f"| method | RMSE [{u}] | MAE [{u}] | REL |", "|---|---|---|---|"]
    cols = {metric: _bold_best([row["metrics"][m][metric] for m in methods], metric, units)
            for metric, _ in REPORT_METRICS}
    for j, label in enumerate(methods.values()):
        lines.append(f"| {label} | " + " | ".join(cols[metric][j] for metric, _ in REPORT_METRICS) + " |")
    return lines


def _line_plot(ax, xs, rows, methods, metric, units, xlabel, log=False):
    f, u = _scale(units)
    for m, label in methods.items():
        ys = [r["metrics"][m][metric] for r in rows]
        ys = [np.nan if y is None else (y if metric == "rel" else y * f) for y in ys]
        ax.plot(xs, ys, marker="o", ms=4, lw=1.5, label=label)
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("REL" if metric == "rel" else f"{metric.upper()} [{u}]")
    ax.grid(True, alpha=0.3)


def plot_density(res: dict, path) -> None:
    rows = res["protocols"]["density"]["settings"]
    fig = viz.figure(14, 4)
    for k, (metric, _) in enumerate(REPORT_METRICS):
        ax = fig.add_subplot(1, 3, k + 1)
        _line_plot(ax, [r["mean_points"] for r in rows], rows, res["methods"], metric, res["units"],
                   "sparse points (mean over frames, log scale)", log=True)
        if k == 0:
            ax.legend(fontsize=7)
    fig.suptitle("density sweep (uniform points of the ground truth)")
    fig.tight_layout()
    fig.savefig(str(path))


def plot_patterns(res: dict, path) -> None:
    rows = res["protocols"]["patterns"]["settings"]
    f, u = _scale(res["units"])
    fig = viz.figure(8, 4)
    ax = fig.add_subplot(1, 1, 1)
    methods = list(res["methods"].items())
    w = 0.8 / max(1, len(methods))
    for j, (m, label) in enumerate(methods):
        ys = [np.nan if r["metrics"][m]["rmse"] is None else r["metrics"][m]["rmse"] * f for r in rows]
        ax.bar(np.arange(len(rows)) + (j - (len(methods) - 1) / 2) * w, ys, width=w, label=label)
    ax.set_xticks(np.arange(len(rows)))
    ax.set_xticklabels([f"{r['label']}\n({r['mean_points']:.0f} pts)" for r in rows])
    ax.set_ylabel(f"RMSE [{u}]")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("sparse patterns, same point count")
    fig.tight_layout()
    fig.savefig(str(path))


def plot_beams(res: dict, path) -> None:
    rows = res["protocols"]["beams"]["settings"]
    fig = viz.figure(7, 4)
    ax = fig.add_subplot(1, 1, 1)
    xs = np.arange(len(rows))
    _line_plot(ax, xs, rows, res["methods"], "rmse", res["units"], "rings kept (mean points per frame)")
    ax.set_xticks(xs)
    ax.set_xticklabels([f"{r['label']}\n({r['mean_points']:.0f})" for r in rows], fontsize=8)
    ax.legend(fontsize=7)
    ax.set_title("fewer LiDAR beams")
    fig.tight_layout()
    fig.savefig(str(path))


def plot_noise(res: dict, path) -> None:
    fig = viz.figure(12, 4)
    for k, (key, xlabel) in enumerate((("outliers", "outliers [% of the input points]"),
                                       ("noise", "relative depth noise sigma [%]"))):
        rows = res["protocols"][key]["settings"]
        ax = fig.add_subplot(1, 2, k + 1)
        _line_plot(ax, [100 * r["setting"] for r in rows], rows, res["methods"], "rmse", res["units"], xlabel)
        if k == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(str(path))


def plot_sparsification(cal: dict, path) -> None:
    fig = viz.figure(6.5, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    f = np.asarray(cal["fractions"])
    for k, style in (("model", "-"), ("oracle", "--"), ("random", ":")):
        ax.plot(f, cal["curves_normalised"][k], style, lw=1.8,
                label={"model": "by confidence", "oracle": "oracle (true error)", "random": "random"}[k])
    ax.fill_between(f, cal["curves_normalised"]["oracle"], cal["curves_normalised"]["model"], alpha=0.15)
    ax.set_xlabel("fraction of pixels removed")
    ax.set_ylabel("RMSE of the rest / RMSE of all")
    ax.set_title(f"sparsification (AUSE {cal['ause']:.4f}, AURG {cal['aurg']:.4f})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))


def plot_reliability(rel: dict, path) -> None:
    fig = viz.figure(6.5, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    e = np.asarray(rel["edges"])
    mids, width = 0.5 * (e[:-1] + e[1:]), np.diff(e)
    acc = [np.nan if a is None else a for a in rel["accuracy"]]
    ax.bar(mids, acc, width=width * 0.9, color="tab:blue", alpha=0.8, label="fraction with the right plane")
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
    conf = [np.nan if c is None else c for c in rel["confidence"]]
    ax.plot(conf, acc, "o", color="tab:red", ms=4, label="bin mean confidence")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("confidence (max softmax probability)")
    ax.set_ylabel("accuracy of the plane index")
    ax.set_title(f"reliability (ECE {rel['ece']:.3f})")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(str(path))


def render_markdown(res: dict) -> str:
    """robustness.md from the result dict (pure: no JAX)."""
    units, methods, P = res["units"], res["methods"], res["protocols"]
    _, u = _scale(units)
    L = [f"# Robustness report: {res['label']}", ""]
    if res.get("command"):
        L += [f"`{res['command']}`", ""]
    scene = f" ({res['scene']})" if res.get("scene") else ""
    L += [f"- checkpoint: `{res['checkpoint']}` (step {res['step']}, model `{res['model']}`)",
          f"- data: {res['dataset']}{scene}" + (f", `{res['data_path']}`" if res.get("data_path") else ""),
          f"- frames: {len(res['frames'])} (seed {res['seed']}, indices {res['frame_indices']})"
          + (f"; skipped {len(res['skipped_frames'])}: "
             + "; ".join(f"{x['frame']} ({x['reason']})" for x in res["skipped_frames"]) if res["skipped_frames"]
             else ""),
          f"- settings: {'quick (a subset, for a smoke run)' if res['quick'] else 'full'}; RMSE and MAE in {u}, "
          "REL as a ratio; means of the per-frame metrics over the valid ground truth"
          + (f" (<= {res['eval_max_depth']:g} m)" if res.get("eval_max_depth") else "")
          + "; the best value of each row in bold",
          f"- methods: {', '.join(methods.values())}; every method sees the same frames and the same sparse "
          "inputs (seeded per frame, protocol and setting: two runs give the same numbers)",
          f"- run time: {res['seconds']:.0f} s", ""]
    std = P["standard"]["settings"][0]
    L += ["## Standard input", "",
          f"Each frame's own sparse input (the dataset's seeded evaluation draw, or KITTI's velodyne_raw; "
          f"{std['mean_points']:.0f} points per frame on average).", ""]
    L += _method_table(std, methods, units) + [""]

    L += ["## 1. Density", "",
          "Uniform random points of the valid ground truth (OGNI-DC's sparsity sweep), capped at the number of "
          "valid pixels; `points` is the mean number actually drawn.", "",
          "![density](density.png)", ""]
    for metric, name in REPORT_METRICS:
        L += [f"{name}:", ""] + _metric_table(P["density"]["settings"], methods, metric, units, "requested") + [""]

    L += ["## 2. Patterns", "",
          "The same number of points (capped at the valid pixels) uniformly at random, on scan lines "
          "(`prjax.data.sparse.scanline_sparse`) and at image corners clustered on texture "
          "(`keypoint_sparse`, Shi-Tomasi), as OMNI-DC's Robust-DC patterns.", "",
          "![patterns](patterns.png)", ""]
    for metric, name in REPORT_METRICS:
        L += [f"{name}:", ""] + _metric_table(P["patterns"]["settings"], methods, metric, units, "pattern") + [""]

    L += ["## 3. Fewer LiDAR beams", ""]
    if "skipped" in P["beams"]:
        L += [f"Not measured: {P['beams']['skipped']}.", ""]
    else:
        L += [f"Source: {P['beams']['source']}. The points of the standard input are sorted into rings by their "
              "elevation from an approximate LiDAR origin (8 cm above, 27 cm behind the camera), after a "
              "self-alignment of roll, pitch and origin height that makes the elevation histogram sharpest; rings "
              "are the histogram's peaks (method and approximations: `prjax/robustness.py`). Keeping every k-th "
              "ring turns the scan into one of about 64 / k beams.", "",
              "| frame | rings found | points | roll [deg] | pitch [deg] | height [m] |", "|---|---|---|---|---|---|"]
        for r in P["beams"]["rings"]:
            a = r["alignment"]
            L.append(f"| {r['frame']} | {r['num_rings']} | {r['points']} | {a['roll']:.2f} | {a['pitch']:.2f} | "
                     f"{a['height']:.3f} |")
        L += ["", "![beams](beams.png)", ""]
        for metric, name in REPORT_METRICS:
            L += [f"{name}:", ""] + _metric_table(P["beams"]["settings"], methods, metric, units, "rings") + [""]

    L += ["## 4. Outliers and noise", "",
          "Outliers: the given fraction of the standard input's points (rounded) replaced by depths uniform in "
          "[min, max] of the frame's valid ground truth. Noise: every point times 1 + sigma n, n ~ N(0, 1) "
          "(OMNI-DC's Robust-DC noisy inputs).", "", "![outliers and noise](noise.png)", ""]
    for key, first in (("outliers", "outliers"), ("noise", "noise")):
        for metric, name in REPORT_METRICS[:2]:
            L += [f"{name}, {key}:", ""] + _metric_table(P[key]["settings"], methods, metric, units, first) + [""]

    L += ["## 5. Confidence calibration", ""]
    cal = P["calibration"]
    if "skipped" in cal:
        L += [f"Not measured: {cal['skipped']}.", ""]
    else:
        f, _ = _scale(units)
        rel = cal["reliability"]
        L += ["On the standard input. Sparsification (Ilg et al. 2018): remove the least confident pixels first and "
              "take the RMSE of the rest, against the oracle order (largest true error first) and a seeded random "
              "order; curves divided by the all-pixel RMSE. AUSE = area between the confidence curve and the "
              "oracle's over removed fractions [0, 1) (left Riemann sum, step "
              f"{1 / len(cal['fractions']):g}); 0 = the confidence ranks the pixels exactly by their error. "
              "AURG = area between the random curve and the confidence curve (> 0: better than random).", "",
              f"- AUSE (normalised): **{cal['ause']:.4f}**; in {u}: {cal['ause_abs'] * f:.4g}",
              f"- AURG (normalised): {cal['aurg']:.4f}",
              f"- plane index right on {100 * rel['accuracy_all']:.1f} % of the pixels, mean confidence "
              f"{rel['mean_confidence']:.3f}, ECE {rel['ece']:.3f}", "",
              "![sparsification](sparsification.png) ![reliability](reliability.png)", "",
              "| frame | pixels | RMSE [" + u + "] | AUSE | AURG |", "|---|---|---|---|---|"]
        for r in cal["per_frame"]:
            L.append(f"| {r['frame']} | {r['pixels']} | {_fmt(r['rmse'], 'rmse', units)} | {r['ause']:.4f} | "
                     f"{r['aurg']:.4f} |")
        L += ["", "Reliability diagram (pixels binned by confidence; accuracy = plane index equals the ground "
              "truth's plane, `prjax.pr.encode`):", "",
              "| confidence bin | pixels | mean confidence | accuracy |", "|---|---|---|---|"]
        e = rel["edges"]
        for b in range(len(e) - 1):
            if rel["count"][b]:
                L.append(f"| {e[b]:.1f}-{e[b + 1]:.1f} | {rel['count'][b]} | {rel['confidence'][b]:.3f} | "
                         f"{rel['accuracy'][b]:.3f} |")
        L.append("")
    return "\n".join(L)


def write_report(res: dict, out) -> None:
    """``robustness.json``, the plots and ``robustness.md`` in ``out``."""
    out = absolute(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "robustness.json").write_text(json.dumps(res, indent=2, default=ev.json_default))
        plot_density(res, out / "density.png")
        plot_patterns(res, out / "patterns.png")
        if "skipped" not in res["protocols"]["beams"]:
            plot_beams(res, out / "beams.png")
        plot_noise(res, out / "noise.png")
        cal = res["protocols"]["calibration"]
        if "skipped" not in cal:
            plot_sparsification(cal, out / "sparsification.png")
            plot_reliability(cal["reliability"], out / "reliability.png")
        (out / "robustness.md").write_text(render_markdown(res) + "\n")
    except OSError as e:
        raise OutputError(f"cannot write the robustness report in {out}: {e}") from e


if __name__ == "__main__":
    from prjax.tools.robustness import main  # noqa: PLC0415 -- python -m prjax.robustness; tools imports this module

    sys.exit(main())
