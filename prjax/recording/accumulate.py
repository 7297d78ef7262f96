"""Ground truth from the drive itself: the sweeps of frames i-k..i+k moved into frame i's camera, checked.

For frame i, every sweep j of its window is moved into camera i with the poses
(``p_cam_i = T_cam_lidar_i · L_i^-1 · L_j · p_j``, L the LiDAR-to-world poses; clouds stored in one world frame
have L = I and a per-frame T_cam_lidar) and projected with the conventions of
:mod:`prjax.recording.projection` (one z-buffered map per sweep). Then, in this order:

1. **Moving objects** (``min_confirm``): a point of another sweep (j != i) is kept only if at least
   ``min_confirm`` other sweeps of the window have a point within ``confirm_margin`` of its depth (relative) at
   its pixel or one of its 8 neighbours. A static surface is seen again, at the same place, by the sweeps near in
   time; a moving car's points land somewhere else in each sweep and are not confirmed. The frame's own sweep is
   always kept: it shows where things are at frame i's time.
2. **z-buffer**: the nearest kept point wins each pixel.
3. **Show-through** (``occlusion``, :mod:`prjax.recording.occlusion`): points hidden behind nearer ones, which
   sweeps taken from other places put into the map far more often than a single sweep does.

The result is a semi-dense target (``gt/``) beside the frame's own sweep (``sparse/``, the input). Its measured
density and error are in pretrained/RESEARCH.md ("Accumulated targets").
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prjax.errors import UsageError
from prjax.recording.occlusion import OcclusionFilter, show_through
from prjax.recording.projection import UINT16_MAX, project


@dataclass(frozen=True)
class AccumulateSettings:
    window: int = 5                       # frames before and after
    min_confirm: int = 2                  # other sweeps that must see a point of another sweep
    confirm_margin: float = 0.03          # relative depth agreement for a confirmation
    occlusion: OcclusionFilter | None = OcclusionFilter()

    def __post_init__(self):
        if int(self.window) != self.window or self.window < 0:
            raise UsageError(f"--window {self.window}: a whole number of frames >= 0")
        if int(self.min_confirm) != self.min_confirm or self.min_confirm < 0:
            raise UsageError(f"--min_confirm {self.min_confirm}: a whole number >= 0 (0 = no moving-object filter)")
        if not 0 < self.confirm_margin < 1:
            raise UsageError(f"--confirm_margin {self.confirm_margin}: a fraction of depth in (0, 1)")


@dataclass
class Accumulated:
    encoded: np.ndarray                   # uint16, the target
    depth: np.ndarray                     # metres
    counts: dict = field(default_factory=dict)
    source: np.ndarray | None = None      # (H, W) int: the window offset j - i of each pixel's point (-999 = none)


def _neighbourhood_hit(other: np.ndarray, z: np.ndarray, margin: float) -> np.ndarray:
    """Per pixel: does ``other`` (metres, 0 = none) have a value within ``margin`` of ``z`` at the pixel or one of
    its 8 neighbours?"""
    H, W = z.shape
    pad = np.pad(other, 1)
    hit = np.zeros(z.shape, bool)
    tol = margin * z
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            o = pad[dv:dv + H, du:du + W]
            hit |= (o > 0) & (np.abs(o - z) <= tol)
    return hit


def confirmations(maps: list[np.ndarray], margin: float) -> list[np.ndarray]:
    """For each sweep's map, per pixel the number of *other* sweeps that confirm its point (0 where none)."""
    out = []
    for j, d in enumerate(maps):
        n = np.zeros(d.shape, np.int32)
        if d.any():
            for jj, other in enumerate(maps):
                if jj != j:
                    n += _neighbourhood_hit(other, d, margin)
        out.append(np.where(d > 0, n, 0))
    return out


def accumulate_maps(maps: list[np.ndarray], own: int, settings: AccumulateSettings,
                    depth_scale: float) -> Accumulated:
    """The target of one frame from the z-buffered maps (metres) of its window's sweeps; ``own`` indexes the
    frame's own sweep in ``maps``."""
    H, W = maps[own].shape
    counts = {"window_points": int(sum(np.count_nonzero(m) for m in maps)), "moving_removed": 0,
              "show_through_removed": 0}
    kept = []
    if settings.min_confirm > 0 and len(maps) > 1:
        conf = confirmations(maps, settings.confirm_margin)
        for j, (d, c) in enumerate(zip(maps, conf)):
            if j == own:
                kept.append(d)
                continue
            bad = (d > 0) & (c < settings.min_confirm)
            counts["moving_removed"] += int(bad.sum())
            kept.append(np.where(bad, 0, d))
    else:
        kept = list(maps)
    stack = np.stack([np.where(k > 0, k, np.inf) for k in kept])
    best = stack.argmin(axis=0)
    depth = np.take_along_axis(stack, best[None], axis=0)[0]
    valid = np.isfinite(depth)
    depth = np.where(valid, depth, 0.0)
    source = np.where(valid, best - own, -999)
    if settings.occlusion is not None:
        hidden = show_through(depth, settings.occlusion)
        counts["show_through_removed"] = int(hidden.sum())
        depth[hidden] = 0
        source[hidden] = -999
    code = np.round(depth * depth_scale)
    encoded = np.where((code >= 1) & (code <= UINT16_MAX), code, 0).astype(np.uint16)
    counts["pixels"] = int(np.count_nonzero(encoded))
    counts["own_pixels"] = int(np.count_nonzero(maps[own]))
    return Accumulated(encoded, depth, counts, source)


def sweep_map(xyz: np.ndarray, T_cam_i_from_cloud: np.ndarray, K: np.ndarray, height: int, width: int, *,
              depth_scale: float, min_depth: float) -> np.ndarray:
    """One sweep moved into camera i and z-buffered (metres, 0 = none)."""
    p = project(xyz, T_cam_i_from_cloud, K, height, width, depth_scale=depth_scale, min_depth=min_depth)
    return p.depth.astype(np.float32)


def window_indices(i: int, n: int, k: int) -> list[int]:
    return list(range(max(0, i - k), min(n, i + k + 1)))
