"""Protocol 3 of the robustness report, fewer LiDAR beams: the rings of a projected scan.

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

"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.ndimage
import scipy.signal

from prjax.errors import UsageError

__all__ = ["KITTI_LIDAR_OFFSET", "LidarAlignment", "RingScan", "align_lidar", "find_rings", "lidar_elevations",
           "reduce_beams"]

KITTI_LIDAR_OFFSET = (0.0, -0.08, -0.27)   # HDL-64E origin in camera coordinates (x right, y down, z forward), m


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
