"""Lens models: a distorted camera's image undistorted to a pinhole camera, whose K then projects the points.

prjax's network, its K.txt and every tool after this one assume a pinhole camera. A camera with a lens model
(:class:`prjax.recording.calib.Camera`, plumb_bob or fisheye) is therefore written undistorted: each output pixel
of the pinhole camera ``K_new`` samples the raw image where the lens put that ray (OpenCV's remap, bilinear,
black outside the raw image), and the LiDAR points are projected with ``K_new`` itself, so points and pixels
agree exactly. ``K_new`` is the calibration's K (``alpha`` None, the default: the centre keeps its scale), or
OpenCV's new camera matrix for ``alpha`` in [0, 1] (0: only valid pixels, 1: every raw pixel kept; the fisheye
model's ``balance``).
"""
from __future__ import annotations

import cv2
import numpy as np

from prjax.errors import UsageError
from prjax.recording.calib import Camera


def pinhole_K(camera: Camera, width: int, height: int, alpha: float | None = None) -> np.ndarray:
    """The K of the pinhole camera the frames are written in (3x3 float64)."""
    if alpha is None or not camera.distorted:
        return np.asarray(camera.K, dtype=np.float64).copy()
    if not 0.0 <= alpha <= 1.0:
        raise UsageError(f"--alpha {alpha}: must be in [0, 1] (0 keeps only valid pixels, 1 every raw pixel)")
    size = (int(width), int(height))
    if camera.model == "fisheye":
        return cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            camera.K, camera.D, size, np.eye(3), balance=float(alpha)).astype(np.float64)
    K_new, _ = cv2.getOptimalNewCameraMatrix(camera.K, camera.D, size, float(alpha), size)
    return K_new.astype(np.float64)


class Undistorter:
    """The remap tables of one camera and image size (computed once, used for every frame)."""

    def __init__(self, camera: Camera, width: int, height: int, K_new: np.ndarray):
        self.camera, self.K_new = camera, K_new
        self.size = (int(width), int(height))
        if not camera.distorted:
            self.maps = None
        elif camera.model == "fisheye":
            self.maps = cv2.fisheye.initUndistortRectifyMap(camera.K, camera.D, np.eye(3), K_new, self.size,
                                                            cv2.CV_32FC1)
        else:
            self.maps = cv2.initUndistortRectifyMap(camera.K, camera.D, np.eye(3), K_new, self.size, cv2.CV_32FC1)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if self.maps is None:
            return image
        return cv2.remap(image, self.maps[0], self.maps[1], interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def distort_points(camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """Where the raw (distorted) image sees camera-frame points: (N, 2) pixel coordinates. For checks against
    the raw image (the inverse of what :class:`Undistorter` undoes)."""
    pts = np.ascontiguousarray(points_cam, dtype=np.float64).reshape(-1, 1, 3)
    rvec = tvec = np.zeros(3)
    if camera.model == "fisheye":
        uv, _ = cv2.fisheye.projectPoints(pts, rvec, tvec, camera.K, camera.D)
    else:
        uv, _ = cv2.projectPoints(pts, rvec, tvec, camera.K, camera.D if camera.distorted else None)
    return uv.reshape(-1, 2)
