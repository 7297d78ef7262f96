"""Sensor effects for rendered frames: what a real RGB-D frame has and a ray-cast one does not.

* :func:`structured_light` turns exact rendered depth into the depth of a Kinect-like
  structured-light sensor (the kind of NYU Depth V2's raw ground truth): axial noise that grows
  with the square of the distance (Kinect v1: sigma = 1.2 mm + 1.9 mm (z - 0.4 m)^2, Nguyen,
  Izadi and Lovell, 3DIMPVT 2012), disparity quantisation (a depth step of 2.85e-3 z^2 m),
  holes along depth edges (the projector's shadow beside an occluding edge), on dark surfaces
  and in random blobs (specular / absorbing / out-of-range patches), and the working range
  (0.4 m to ``max_range``). The sparse input is then drawn from this depth, as on NYU, where
  the sparse points are a subset of the raw depth.
* :func:`photometric` is a camera model for training only: gamma, colour jitter, blur, sensor
  noise and JPEG compression (three of the four shared NYU frames are JPEGs).

Both are deterministic in their ``rng`` and cost a few milliseconds per frame at 304x228.
"""
from __future__ import annotations

import cv2
import numpy as np

from prjax.data.io import color_jitter


def structured_light(depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator, *,
                     min_range: float = 0.4, max_range: float = 10.0) -> np.ndarray:
    """Kinect-like depth (H, W) float32 metres, 0 = no reading, from exact depth (H, W) and rgb (H, W, 3)."""
    d = np.asarray(depth, np.float32).copy()
    h, w = d.shape
    valid = d > 0
    z = np.where(valid, d, 1.0)
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    noisy = z + sigma * rng.standard_normal((h, w), dtype=np.float32)
    q = np.float32(2.85e-3) * noisy ** 2
    noisy = np.round(noisy / q) * q
    out = np.where(valid, noisy, 0).astype(np.float32)

    hole = np.zeros((h, w), bool)
    # depth edges: a band on the far side of every jump of more than ~4 % of the depth
    gy, gx = np.gradient(z)
    jump = np.hypot(gx, gy) > rng.uniform(0.03, 0.06) * z
    width = int(rng.integers(1, 1 + max(1, round(w / 160))))
    hole |= cv2.dilate(jump.astype(np.uint8), np.ones((2 * width + 1, 2 * width + 1), np.uint8)) > 0
    # dark (absorbing) surfaces
    lum = np.asarray(rgb, np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    hole |= (lum < rng.uniform(0.02, 0.1)) & (rng.random((h, w)) < 0.8)
    # specular / out-of-range blobs
    for _ in range(int(rng.poisson(1.5))):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(0.02, 0.12) * h, rng.uniform(0.02, 0.12) * w
        yy, xx = np.ogrid[:h, :w]
        hole |= ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1
    # scattered single-pixel dropouts
    hole |= rng.random((h, w)) < rng.uniform(0.0, 0.03)
    out[hole | (out < min_range) | (out > max_range)] = 0
    return out


def photometric(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random camera effects on rgb (H, W, 3) float32 in [0, 1] -> the same shape and range."""
    out = np.clip(np.asarray(rgb, np.float32), 0, 1) ** np.float32(rng.uniform(0.7, 1.4))
    out = color_jitter(out, rng)
    if rng.random() < 0.5:
        s = rng.uniform(0.3, 1.2)
        out = cv2.GaussianBlur(out, (0, 0), sigmaX=s, sigmaY=s)
    out = out + np.float32(rng.uniform(0.0, 0.03)) * rng.standard_normal(out.shape, dtype=np.float32)
    out = np.clip(out, 0, 1)
    if rng.random() < 0.5:
        ok, buf = cv2.imencode(".jpg", (out * 255 + 0.5).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY,
                                                                             int(rng.integers(30, 96))])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(out, np.float32)
