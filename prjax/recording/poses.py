"""Poses of a recording: each cloud's LiDAR-to-world transform ``L`` (4x4), from the formats users have.

- ``matrix``: a 4x4 per cloud, 16 numbers row by row, one line per cloud file in sorted stem order (or one
  ``<stem>.txt`` per cloud in a folder), mapping the LiDAR (``pose_frame="lidar"``) or the camera
  (``pose_frame="camera"``: then ``L = P · T_cam_lidar``) to the world.
- ``tum``: a TUM trajectory, lines ``timestamp tx ty tz qx qy qz qw`` (the sensor-to-world pose at that time;
  ``#`` comments), interpolated at each cloud's time (``timestamps``: one time per cloud, in sorted stem order):
  position linearly, rotation by spherical interpolation (scipy's Slerp). A time outside the trajectory is an error.
- ``oxts``: KITTI raw's ``oxts/data/NNNNNNNNNN.txt`` (a folder, one file per cloud, matched by stem), the IMU's
  GPS/INS pose (lat, lon, alt, roll, pitch, yaw) as the KITTI devkit turns it into a metric pose (Mercator scale
  of the first frame), moved to the LiDAR with ``calib_imu_to_velo.txt`` (``imu_to_velo``).

Without poses (None), the clouds are taken to be in one common world frame already (as PandaSet's sweeps), and
each frame's ``T_cam_lidar`` maps that frame into its camera.
"""
from __future__ import annotations

import pathlib

import numpy as np

from prjax.errors import DataError, UsageError
from prjax.recording.calib import _homogeneous, _key_values, _need, check_rigid, read_transforms

POSE_FORMATS = ("matrix", "tum", "oxts")
EARTH_RADIUS = 6378137.0


def read_tum(path, times: np.ndarray) -> np.ndarray:
    """(N, 4, 4) sensor-to-world poses interpolated at ``times`` from a TUM trajectory file."""
    from scipy.spatial.transform import Rotation, Slerp
    rows = []
    for n, line in enumerate(pathlib.Path(path).read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if line:
            vals = line.replace(",", " ").split()
            if len(vals) != 8:
                raise DataError(f"TUM trajectory {path}, line {n}: {len(vals)} values, expected 8 "
                                f"(timestamp tx ty tz qx qy qz qw)")
            rows.append([float(v) for v in vals])
    if len(rows) < 2:
        raise DataError(f"TUM trajectory {path}: {len(rows)} poses; need at least 2 to interpolate")
    a = np.array(rows)
    a = a[np.argsort(a[:, 0], kind="stable")]
    t = a[:, 0]
    if np.any(np.diff(t) <= 0):
        raise DataError(f"TUM trajectory {path}: two poses share a timestamp")
    out_of = (times < t[0]) | (times > t[-1])
    if out_of.any():
        raise DataError(f"TUM trajectory {path} covers {t[0]:.6f}-{t[-1]:.6f} s; {int(out_of.sum())} cloud times lie "
                        f"outside it (first {times[out_of][0]:.6f}): check --timestamps and the clock")
    norms = np.linalg.norm(a[:, 4:8], axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        raise DataError(f"TUM trajectory {path}: a quaternion is not unit length (norm {norms.min():.4f}-"
                        f"{norms.max():.4f}); the order is qx qy qz qw")
    slerp = Slerp(t, Rotation.from_quat(a[:, 4:8]))           # scipy's order: x, y, z, w (TUM's)
    R = slerp(times).as_matrix()
    pos = np.stack([np.interp(times, t, a[:, k]) for k in (1, 2, 3)], axis=1)
    P = np.tile(np.eye(4), (len(times), 1, 1))
    P[:, :3, :3], P[:, :3, 3] = R, pos
    return P


def oxts_pose(values: np.ndarray, scale: float) -> np.ndarray:
    """The KITTI devkit's convertOxtsToPose for one record: IMU-to-world (metres, Mercator)."""
    lat, lon, alt, roll, pitch, yaw = values[:6]
    tx = scale * EARTH_RADIUS * np.radians(lon)
    ty = scale * EARTH_RADIUS * np.log(np.tan(np.radians(90 + lat) / 2))
    cx, sx, cy, sy, cz, sz = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return _homogeneous(Rz @ Ry @ Rx, (tx, ty, alt))


def read_oxts(folder, stems: list[str], imu_to_velo) -> dict[str, np.ndarray]:
    folder = pathlib.Path(folder)
    if imu_to_velo is None:
        raise UsageError("--pose_format oxts needs --imu_to_velo (KITTI raw's calib_imu_to_velo.txt)")
    kv = _key_values(pathlib.Path(imu_to_velo))
    T_velo_imu = check_rigid(_homogeneous(_need(kv, "R", 9, imu_to_velo), _need(kv, "T", 3, imu_to_velo)),
                             str(imu_to_velo))
    vals = {}
    for s in stems:
        f = folder / f"{s}.txt"
        if not f.is_file():
            raise DataError(f"OXTS folder {folder}: no {s}.txt for cloud {s}")
        v = np.array(f.read_text().split(), dtype=np.float64)
        if v.size < 6:
            raise DataError(f"OXTS file {f}: {v.size} values, expected 30 (lat lon alt roll pitch yaw ...)")
        vals[s] = v
    scale = np.cos(np.radians(vals[stems[0]][0]))
    imu = {s: oxts_pose(v, scale) for s, v in vals.items()}
    origin = np.linalg.inv(imu[stems[0]])                   # the first frame at the origin, as the devkit
    return {s: origin @ P @ np.linalg.inv(T_velo_imu) for s, P in imu.items()}


def read_timestamps(path, stems: list[str]) -> np.ndarray:
    vals = [l.split("#", 1)[0].split() for l in pathlib.Path(path).read_text().splitlines()]
    vals = [v for v in vals if v]
    if len(vals) != len(stems):
        raise DataError(f"--timestamps {path}: {len(vals)} times for {len(stems)} clouds (one per cloud, in "
                        f"sorted stem order)")
    try:
        return np.array([float(v[-1]) for v in vals])
    except ValueError as e:
        raise DataError(f"--timestamps {path}: not numbers ({e})") from None


def lidar_to_world(stems: list[str], poses=None, pose_format: str = "matrix", pose_frame: str = "lidar",
                   T_cam_lidar: dict | None = None, timestamps=None, imu_to_velo=None) -> dict[str, np.ndarray]:
    """Every cloud's ``L`` (module docstring)."""
    if poses is None:
        return {s: np.eye(4) for s in stems}
    if pose_format not in POSE_FORMATS:
        raise UsageError(f"--pose_format {pose_format}: one of {', '.join(POSE_FORMATS)}")
    if pose_format == "oxts":
        return read_oxts(poses, stems, imu_to_velo)
    if pose_format == "tum":
        if timestamps is None:
            raise UsageError("--pose_format tum needs --timestamps (each cloud's time, to interpolate the trajectory)")
        P = dict(zip(stems, read_tum(poses, read_timestamps(timestamps, stems))))
    else:
        P = read_transforms(poses, stems)
    if pose_frame == "camera":
        if T_cam_lidar is None:
            raise UsageError("--pose_frame camera needs each cloud's T_cam_lidar (--T_cam_lidar or the calibration)")
        return {s: P[s] @ T_cam_lidar[s] for s in stems}
    return P
