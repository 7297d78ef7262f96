"""The show-through filter: remove LiDAR points that the camera cannot see because a nearer surface covers them.

A LiDAR sits away from its camera, so it sees background that the camera does not: just past the edge of a
near object, seen from the LiDAR's place. Projected into the camera, those background points land *inside*
the near object's image (the "show-through" points of KITTI's ``velodyne_raw``), where the camera sees the
object. A depth completion fed them fills part of the object with the background.

The rule (:func:`show_through`), on a projected sparse map: a point is hidden when nearer points, nearer by
more than ``margin`` of its depth (relative), lie on *both* sides of it: above and below (within ``along``
rows, and ``across`` columns of its own), or left and right (within ``along`` columns and ``across`` rows).
Inside a near object's image the object's own points surround a show-through point; a visible background
point beside an edge has the near object on one side only, and is kept. ``along`` spans the parallax band:
about f * baseline / z_near pixels (KITTI's LiDAR is 8 cm above its camera: 12 px at 5 m; 27 cm behind it, which
shifts points sideways by (u - cx) * 0.27 / z: up to 30 px at the image's sides at 5 m); ``across`` is about
the scan's point spacing. The measured effect
of the filter on the synthetic street world (where the truth is known) and on real frames is in
pretrained/RESEARCH.md ("Show-through filter").
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from prjax.errors import UsageError


@dataclass(frozen=True)
class OcclusionFilter:
    """The filter's settings (module docstring): window half-sizes in pixels and the relative depth margin."""
    along: int = 12
    across: int = 2
    margin: float = 0.2

    def __post_init__(self):
        if int(self.along) != self.along or int(self.across) != self.across or self.along < 1 or self.across < 0:
            raise UsageError(f"show-through filter window along={self.along} across={self.across}: along >= 1 "
                             f"and across >= 0, whole pixels")
        if not 0.0 < self.margin < 1.0:
            raise UsageError(f"show-through filter margin {self.margin}: must be in (0, 1) (a fraction of depth)")


def _side_min(d: np.ndarray, along: int, across: int, axis: int, sign: int) -> np.ndarray:
    """Per pixel, the minimum of ``d`` over the pixels 1..``along`` steps to one side (``sign``) along ``axis``
    (0: rows, 1: columns), within ``across`` pixels across it: one erosion with a one-sided kernel (the pixel's
    own line is a zero row of the kernel; cv2's default border never wins a minimum)."""
    k = np.ones((along + 1, 2 * across + 1), np.uint8)
    k[0 if sign > 0 else along] = 0                   # the pixel's own row; the rest lies to one side
    anchor_row = 0 if sign > 0 else along
    if axis == 1:
        k, anchor = k.T.copy(), (anchor_row, across)  # cv2 anchors are (x, y)
    else:
        anchor = (across, anchor_row)
    return cv2.erode(d, k, anchor=anchor)


def show_through(depth: np.ndarray, settings: OcclusionFilter = OcclusionFilter()) -> np.ndarray:
    """Boolean (H, W): the points of the sparse map ``depth`` (metres, 0 = none) that the filter removes."""
    depth = np.asarray(depth, np.float32)
    valid = depth > 0
    d = np.where(valid, depth, np.inf).astype(np.float32)
    limit = depth * np.float32(1.0 - settings.margin)
    hidden = np.zeros(depth.shape, bool)
    for axis in (0, 1):
        lo = _side_min(d, settings.along, settings.across, axis, -1) < limit
        hi = _side_min(d, settings.along, settings.across, axis, +1) < limit
        hidden |= lo & hi
    return hidden & valid


def remove_show_through(depth: np.ndarray, settings: OcclusionFilter = OcclusionFilter()) -> tuple[np.ndarray, int]:
    """(the map without its show-through points, how many were removed); the input's dtype is kept."""
    hidden = show_through(depth, settings)
    out = np.array(depth, copy=True)
    out[hidden] = 0
    return out, int(hidden.sum())
