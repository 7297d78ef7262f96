"""LiDAR points -> a sparse depth map in a pinhole camera, with every dropped point counted.

The conventions (tested in tests/test_recording.py, stated in docs/lidar.md):

- ``p_cam = T_cam_lidar @ [x, y, z, 1]``; depth is the camera's z (along the optical axis), metres.
- Pixel ``(u, v) = floor(x + 0.5)`` of the projected coordinates ``(x, y) = (K p_cam)[:2] / z``: pixel centres
  at whole numbers, 0-based, as the KITTI devkit rounds.
- Points with NaN / inf coordinates are dropped (``nonfinite``); points behind the camera or nearer than
  ``min_depth`` (camera z, 0.1 m by default) are dropped (``behind``, ``near``); points outside the image
  (``outside``); points whose depth the encoding cannot hold (``round(z * depth_scale)`` above 65535, or 0) are
  dropped, never clipped (``beyond_encoding``).
- The nearest point wins a pixel (``pixels`` counts the pixels with a point; ``hidden_same_pixel`` the points
  that lost one to a nearer point); among equal depths the first in the file wins.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

UINT16_MAX = 65535
COUNT_KEYS = ("points", "nonfinite", "behind", "near", "outside", "beyond_encoding", "hidden_same_pixel",
              "in_image", "pixels")


@dataclass
class Projection:
    """The encoded map (uint16, value = round(z * depth_scale), 0 = no point), the same depths in metres, and
    the counts of :data:`COUNT_KEYS`."""
    encoded: np.ndarray
    depth: np.ndarray
    counts: dict = field(default_factory=dict)


def to_camera(xyz: np.ndarray, T_cam_lidar: np.ndarray) -> np.ndarray:
    xyz = np.asarray(xyz, dtype=np.float64)
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    return xyz @ T[:3, :3].T + T[:3, 3]


def pixel_coords(p_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) integer pixels, floor(x + 0.5), of camera points with z > 0."""
    q = p_cam @ np.asarray(K, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
    return np.floor(x + 0.5), np.floor(y + 0.5)


def count_in_image(xyz, T_cam_lidar, K, height, width, min_depth: float = 0.1) -> int:
    """How many points land in the image in front of the camera (for the "inverse transform?" check): the
    projection's own count, before the encoding's limits."""
    c = project(xyz, T_cam_lidar, K, height, width, min_depth=min_depth).counts
    return c["in_image"] + c["beyond_encoding"]


def project(xyz: np.ndarray, T_cam_lidar: np.ndarray, K: np.ndarray, height: int, width: int, *,
            depth_scale: float = 256.0, min_depth: float = 0.1) -> Projection:
    """The sparse depth map of one cloud (see the module docstring for every rule)."""
    p = to_camera(xyz, T_cam_lidar)
    counts = dict.fromkeys(COUNT_KEYS, 0)
    counts["points"] = len(p)
    finite = np.all(np.isfinite(p), axis=1)
    counts["nonfinite"] = int(np.count_nonzero(~finite))
    p = p[finite]
    z = p[:, 2]
    counts["behind"] = int(np.count_nonzero(z <= 0))
    counts["near"] = int(np.count_nonzero((z > 0) & (z < min_depth)))
    p = p[z >= max(min_depth, np.finfo(np.float64).tiny)]
    u, v = pixel_coords(p, K)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    counts["outside"] = int(np.count_nonzero(~inside))
    p, u, v = p[inside], u[inside].astype(np.int64), v[inside].astype(np.int64)
    code = np.round(p[:, 2] * depth_scale)
    fits = (code >= 1) & (code <= UINT16_MAX)
    counts["beyond_encoding"] = int(np.count_nonzero(~fits))
    z, code, u, v = p[fits, 2], code[fits], u[fits], v[fits]
    counts["in_image"] = len(z)
    flat = v * width + u
    order = np.lexsort((np.arange(len(z)), z))           # nearest first, then file order
    first = np.unique(flat[order], return_index=True)[1]
    win = order[first]
    counts["pixels"] = len(win)
    counts["hidden_same_pixel"] = len(z) - len(win)
    encoded = np.zeros(height * width, np.uint16)
    depth = np.zeros(height * width, np.float64)
    encoded[flat[win]] = code[win].astype(np.uint16)
    depth[flat[win]] = z[win]
    return Projection(encoded.reshape(height, width), depth.reshape(height, width), counts)
