"""Calibration readers: a camera (intrinsics, lens model, image size) and the LiDAR-to-camera transform.

A :class:`Rig` is what the projection needs: ``camera`` (a :class:`Camera`) and ``T_cam_lidar``, the 4x4 rigid
transform with ``p_cam = T_cam_lidar @ p_lidar`` (camera axes x right, y down, z forward; metres), or None when
the calibration file does not hold one (then ``--T_cam_lidar`` must). Formats (:func:`read_calibration`):

- **KITTI raw**: a folder (or its ``calib_cam_to_cam.txt``) with ``calib_cam_to_cam.txt`` and
  ``calib_velo_to_cam.txt``; camera ``02`` (left colour) or ``03``, rectified: ``P_rect_0c``, ``R_rect_00``,
  ``R``/``T`` of the Velodyne, image size ``S_rect_0c``.
- **KITTI object** (``calib/NNNNNN.txt``): ``P2`` (or ``P3``), ``R0_rect``, ``Tr_velo_to_cam``; no image size.
  KITTI's projection ``[u z, v z, z] = P · R_rect · Tr · [x, y, z, 1]`` is kept exactly: ``K`` is P's left 3x3
  block and P's fourth column (a few millimetres) goes into ``T_cam_lidar`` as ``K^-1 P[:, 3]``.
- **ROS camera_info YAML**: the ``camera_calibration`` layout (``image_width``, ``image_height``,
  ``camera_matrix: {rows, cols, data}``, ``distortion_model``, ``distortion_coefficients: {rows, cols, data}``) or
  the flat message layout (``width``, ``height``, ``K: [9]``, ``D: [n]``, ``distortion_model``). No transform.
- **A rig file** (YAML or JSON): the ``camera_calibration`` keys above (``camera_matrix`` and
  ``distortion_coefficients`` as a flat list or ``{rows, cols, data}``) plus ``T_cam_lidar`` (16 numbers row by
  row, flat or ``{rows: 4, cols: 4, data}``).

Lens models (``distortion_model``; :data:`DISTORTION_MODELS`): ``none``; ``plumb_bob`` (also
``rational_polynomial``) with k1 k2 p1 p2 [k3 [k4 k5 k6]], 4, 5 or 8 values as OpenCV takes them;
``equidistant`` (also ``fisheye``, OpenCV's ``cv2.fisheye``) with k1..k4.

A transform file (:func:`read_transforms`, ``--T_cam_lidar``): 16 numbers row by row for every frame, or one line of
16 numbers per cloud file (in sorted stem order), or a folder of ``<stem>.txt`` files of 16 numbers. With
``invert`` the file holds the other direction (``p_lidar = T p_cam``, e.g. camera-to-world poses of a cloud
stored in the world frame) and its inverse is used.
"""
from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass, field, replace

import numpy as np

from prjax.errors import DataError, UsageError

DISTORTION_MODELS = {"none": "none", "": "none", "plumb_bob": "plumb_bob", "rational_polynomial": "plumb_bob",
                     "radtan": "plumb_bob", "equidistant": "fisheye", "fisheye": "fisheye"}
PLUMB_BOB_COUNTS = (4, 5, 8)
FISHEYE_COUNT = 4
ROTATION_TOL = 1e-3
KITTI_RAW_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt")


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``K`` (3x3), lens ``model`` ('none' | 'plumb_bob' | 'fisheye') with coefficients ``D``, and the
    image size the calibration was made for (None where the format does not say)."""
    K: np.ndarray
    model: str = "none"
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    width: int | None = None
    height: int | None = None

    @property
    def distorted(self) -> bool:
        return self.model != "none" and bool(np.any(self.D != 0))


@dataclass(frozen=True)
class Rig:
    camera: Camera
    T_cam_lidar: np.ndarray | None = None
    source: str = ""


def check_rigid(T, where: str) -> np.ndarray:
    """``T`` as a 4x4 float64 rigid transform, or a one-line DataError naming ``where`` and what is wrong."""
    T = np.asarray(T, dtype=np.float64)
    if T.size != 16:
        raise DataError(f"{where}: a LiDAR-to-camera transform is 16 numbers (4x4, row by row), got {T.size}")
    T = T.reshape(4, 4)
    if not np.all(np.isfinite(T)):
        raise DataError(f"{where}: the transform holds NaN or inf")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise DataError(f"{where}: the transform's last row is {T[3].tolist()}, not [0, 0, 0, 1]: give the 4x4 "
                        f"p_cam = T p_lidar row by row")
    R = T[:3, :3]
    err, det = float(np.abs(R.T @ R - np.eye(3)).max()), float(np.linalg.det(R))
    if err > ROTATION_TOL or det < 0:
        raise DataError(f"{where}: the transform's 3x3 block is not a rotation (|R^T R - I| = {err:.3g}, det = "
                        f"{det:.3g}): it must be rigid, p_cam = R p_lidar + t, with numbers row by row")
    return T


def _matrix(value, shape, where: str, name: str) -> np.ndarray:
    """A flat list or ``{rows, cols, data}`` (ROS camera_calibration) as a float64 array of ``shape``."""
    if isinstance(value, dict):
        if "data" not in value:
            raise DataError(f"{where}: '{name}' is a mapping without 'data' (expected {{rows, cols, data}})")
        value = value["data"]
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if shape is not None and arr.size != int(np.prod(shape)):
        raise DataError(f"{where}: '{name}' has {arr.size} numbers, expected {int(np.prod(shape))}")
    return arr.reshape(shape) if shape is not None else arr


def check_camera(camera: Camera, where: str) -> Camera:
    K = np.asarray(camera.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise DataError(f"{where}: K must be 9 finite numbers (3x3), got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise DataError(f"{where}: K = {K.reshape(-1).tolist()} is not an intrinsic matrix "
                        f"([fx s cx; 0 fy cy; 0 0 1] with fx, fy > 0)")
    model = DISTORTION_MODELS.get(str(camera.model).strip().lower())
    if model is None:
        raise DataError(f"{where}: unknown distortion_model '{camera.model}' (known: none, plumb_bob, "
                        f"rational_polynomial, equidistant, fisheye)")
    D = np.asarray(camera.D, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(D)):
        raise DataError(f"{where}: the distortion coefficients hold NaN or inf")
    if model == "none" and np.any(D != 0):
        raise DataError(f"{where}: distortion_model 'none' with non-zero coefficients {D.tolist()}: name the model")
    if model == "plumb_bob" and D.size not in PLUMB_BOB_COUNTS + (0,):
        raise DataError(f"{where}: plumb_bob takes 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {D.size}")
    if model == "fisheye" and D.size not in (FISHEYE_COUNT, 0):
        raise DataError(f"{where}: the fisheye (equidistant) model takes 4 coefficients k1..k4, got {D.size}")
    for name, v in (("width", camera.width), ("height", camera.height)):
        if v is not None and (int(v) != v or v <= 0):
            raise DataError(f"{where}: image {name} {v} is not a positive whole number")
    size = (None if camera.width is None else int(camera.width), None if camera.height is None else int(camera.height))
    return replace(camera, K=K, model=model, D=D, width=size[0], height=size[1])


def _key_values(path: pathlib.Path) -> dict:
    """A KITTI calibration text file: ``key: numbers`` per line (non-numeric values, such as calib_time, kept
    as text)."""
    out = {}
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"calibration {path}: cannot be read ({e})") from None
    for line in lines:
        if ":" not in line:
            continue
        key, value = line.split(":", 1)
        try:
            out[key.strip()] = np.array(value.split(), dtype=np.float64)
        except ValueError:
            out[key.strip()] = value.strip()
    return out


def _need(kv: dict, key: str, n: int, path) -> np.ndarray:
    v = kv.get(key)
    if not isinstance(v, np.ndarray) or v.size != n:
        got = "missing" if v is None else f"{getattr(v, 'size', 'text')} values"
        raise DataError(f"calibration {path}: '{key}' must hold {n} numbers ({got})")
    return v


def _homogeneous(R, t=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R).reshape(3, 3)
    if t is not None:
        T[:3, 3] = np.asarray(t).reshape(3)
    return T


def _from_projection(P: np.ndarray, T_rect_lidar: np.ndarray, size, where: str) -> Rig:
    """A rectified projection matrix P (3x4) after ``T_rect_lidar``: K = P[:, :3], P's 4th column into T."""
    P = P.reshape(3, 4)
    K = P[:, :3].copy()
    camera = check_camera(Camera(K=K, width=size[0], height=size[1]), where)
    shift = _homogeneous(np.eye(3), np.linalg.solve(K, P[:, 3]))
    return Rig(camera, check_rigid(shift @ T_rect_lidar, where), where)


def read_kitti_object(path: pathlib.Path, cam: str = "02") -> Rig:
    kv = _key_values(path)
    P = _need(kv, f"P{int(cam)}", 12, path)
    R0 = _need(kv, "R0_rect", 9, path)
    Tr = _need(kv, "Tr_velo_to_cam", 12, path)
    Tr4 = np.vstack([Tr.reshape(3, 4), [0, 0, 0, 1]])
    return _from_projection(P, _homogeneous(R0) @ check_rigid(Tr4, f"{path} (Tr_velo_to_cam)"), (None, None),
                            str(path))


def read_kitti_raw(folder: pathlib.Path, cam: str = "02") -> Rig:
    c2c, v2c = (folder / f for f in KITTI_RAW_FILES)
    for f in (c2c, v2c):
        if not f.is_file():
            raise DataError(f"KITTI raw calibration: {f} is missing (a KITTI raw calibration is the date folder's "
                            f"{' and '.join(KITTI_RAW_FILES)})")
    kc, kv = _key_values(c2c), _key_values(v2c)
    c = f"{int(cam):02d}"
    P = _need(kc, f"P_rect_{c}", 12, c2c)
    R_rect = _need(kc, "R_rect_00", 9, c2c)
    size = _need(kc, f"S_rect_{c}", 2, c2c)
    T_velo = check_rigid(_homogeneous(_need(kv, "R", 9, v2c), _need(kv, "T", 3, v2c)), f"{v2c} (R, T)")
    return _from_projection(P, _homogeneous(R_rect) @ T_velo, (int(round(size[0])), int(round(size[1]))),
                            f"{c2c} + {v2c.name} (camera {c})")


def _read_mapping(path: pathlib.Path) -> dict:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"calibration {path}: cannot be read ({e})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml
            if text.startswith("%YAML"):   # OpenCV FileStorage's header, which PyYAML does not take
                text = text.split("\n", 1)[1] if "\n" in text else ""
            data = yaml.safe_load(text.replace("!!opencv-matrix", ""))
    except Exception as e:  # yaml.YAMLError, json.JSONDecodeError
        raise DataError(f"calibration {path}: not valid {path.suffix[1:].upper()} ({type(e).__name__}: "
                        f"{str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise DataError(f"calibration {path}: expected a mapping of keys (camera_matrix, ...), got "
                        f"{type(data).__name__}")
    return data


def read_yaml_or_json(path: pathlib.Path) -> Rig:
    """A ROS camera_info (either layout) or a rig file with ``T_cam_lidar``."""
    d = _read_mapping(path)
    where = str(path)
    K = next((d[k] for k in ("camera_matrix", "K", "k") if k in d), None)
    if K is None:
        raise DataError(f"calibration {path}: no 'camera_matrix' (camera_calibration layout) or 'K' (camera_info) "
                        f"key; its keys: {', '.join(map(str, d))}")
    D = next((d[k] for k in ("distortion_coefficients", "D", "d") if k in d), [])
    model = d.get("distortion_model", "plumb_bob" if np.any(_matrix(D, None, where, "D")) else "none")
    w = next((d[k] for k in ("image_width", "width") if k in d), None)
    h = next((d[k] for k in ("image_height", "height") if k in d), None)
    camera = check_camera(Camera(K=_matrix(K, (3, 3), where, "camera_matrix"), model=model,
                                 D=_matrix(D, None, where, "distortion_coefficients"),
                                 width=None if not w else w, height=None if not h else h), where)
    T = d.get("T_cam_lidar")
    return Rig(camera, None if T is None else check_rigid(_matrix(T, (4, 4), where, "T_cam_lidar"), where), where)


def read_calibration(path, cam: str = "02") -> Rig:
    """One calibration file (or a KITTI raw date folder), the format told by its name and keys."""
    path = pathlib.Path(path)
    if path.is_dir() or path.name in KITTI_RAW_FILES:
        return read_kitti_raw(path if path.is_dir() else path.parent, cam)
    if not path.is_file():
        raise DataError(f"calibration {path} does not exist")
    if path.suffix.lower() in (".yaml", ".yml", ".json"):
        return read_yaml_or_json(path)
    kv = _key_values(path)
    if "Tr_velo_to_cam" in kv or "R0_rect" in kv:
        return read_kitti_object(path, cam)
    raise DataError(f"calibration {path}: not a known format (KITTI object P2/R0_rect/Tr_velo_to_cam, KITTI raw "
                    f"calib_cam_to_cam.txt, a camera_info or rig YAML/JSON); its keys: {', '.join(kv) or 'none'}")


def _numbers(path: pathlib.Path) -> list[np.ndarray]:
    try:
        lines = [l.split("#", 1)[0].replace(",", " ").split() for l in path.read_text().splitlines()]
        return [np.array(l, dtype=np.float64) for l in lines if l]
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise DataError(f"transform file {path}: cannot be read as numbers ({e})") from None


def read_transforms(path, stems: list[str], invert: bool = False) -> dict[str, np.ndarray]:
    """``--T_cam_lidar``: stem -> 4x4 ``p_cam = T p_lidar`` for every cloud stem (see the module docstring)."""
    path = pathlib.Path(path)
    if path.is_dir():
        missing = [s for s in stems if not (path / f"{s}.txt").is_file()]
        if missing:
            raise DataError(f"transform folder {path}: no {missing[0]}.txt ({len(missing)} of {len(stems)} clouds "
                            f"have no transform file)")
        rows = {s: np.concatenate(_numbers(path / f"{s}.txt")) for s in stems}
        per_frame = True
    elif path.is_file():
        lines = _numbers(path)
        flat = np.concatenate(lines) if lines else np.zeros(0)
        per_frame = flat.size != 16
        if not per_frame:
            rows = {s: flat for s in stems}
        elif len(lines) == len(stems) and all(l.size == 16 for l in lines):
            rows = dict(zip(stems, lines))
        else:
            raise DataError(f"transform file {path}: {flat.size} numbers on {len(lines)} lines; expected 16 "
                            f"(one 4x4 for all) or one line of 16 per cloud file ({len(stems)} clouds)")
    else:
        raise DataError(f"transform file {path} does not exist")
    out = {}
    for s, r in rows.items():
        T = check_rigid(r, f"{path} ({s})" if per_frame else str(path))
        out[s] = np.linalg.inv(T) if invert else T
    return out


def require_transform(rig: Rig, where: str) -> None:
    if rig.T_cam_lidar is None:
        raise UsageError(f"{where} holds no LiDAR-to-camera transform: pass --T_cam_lidar FILE (16 numbers, "
                         f"p_cam = T p_lidar)")
