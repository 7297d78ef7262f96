"""Point-cloud readers: one file -> an (N, 3) float64 array of x, y, z in the sensor's frame (metres).

Formats, by file extension (:data:`CLOUD_EXTS`):

- ``.bin``: KITTI's raw float32 records, ``bin_fields`` values per point (4: x, y, z, reflectance, as KITTI;
  5 for nuScenes-style x, y, z, intensity, ring); the first three are x, y, z.
- ``.pcd``: PCL's format, ``DATA ascii``, ``binary`` and ``binary_compressed`` (``pypcd4``).
- ``.ply``: ASCII or binary, a ``vertex`` element with ``x``, ``y``, ``z`` properties (``plyfile``).
- ``.las`` / ``.laz``: ASPRS LAS, scaled and offset coordinates (``laspy``; ``.laz`` needs its ``lazrs``
  back-end).
- ``.npy`` / ``.npz``: an (N, >= 3) array whose first three columns are x, y, z; in an ``.npz`` the array named
  ``xyz``, ``points`` or ``pts``, or the only array in it.

The optional readers come with ``pip install 'prjax[recording]'``; a missing one is a one-line hint. NaN / inf
points are kept here: the projection drops and counts them (:mod:`prjax.recording.projection`).
"""
from __future__ import annotations

import pathlib

import numpy as np

from prjax.errors import DataError, UsageError

CLOUD_EXTS = (".bin", ".pcd", ".ply", ".las", ".laz", ".npy", ".npz")
NPZ_KEYS = ("xyz", "points", "pts")
_HINT = "pip install 'prjax[recording]'"


def _optional(module: str, fmt: str):
    """Import an optional reader, or say in one line how to install it."""
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise UsageError(f"reading {fmt} point clouds needs the package '{module.split('.')[0]}' "
                         f"({e}); install it with: {_HINT}") from None


def _xyz(arr, path) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3 or not np.issubdtype(arr.dtype, np.number):
        raise DataError(f"{path}: expected an (N, 3+) numeric array of x, y, z, got shape {arr.shape} "
                        f"dtype {arr.dtype}")
    return np.ascontiguousarray(arr[:, :3], dtype=np.float64)


def _read_bin(path: pathlib.Path, bin_fields: int) -> np.ndarray:
    if bin_fields < 3:
        raise UsageError(f"--bin_fields {bin_fields}: a .bin record needs at least x, y, z (3 or more)")
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % bin_fields:
        raise DataError(f"{path}: {raw.size} float32 values do not split into records of {bin_fields} "
                        f"(--bin_fields; KITTI's .bin has 4, nuScenes' 5)")
    return _xyz(raw.reshape(-1, bin_fields), path)


def _named_xyz(fields, get, path, what: str) -> np.ndarray:
    missing = [f for f in "xyz" if f not in fields]
    if missing:
        raise DataError(f"{path}: the {what} has no field(s) {', '.join(missing)} (its fields: "
                        f"{', '.join(map(str, fields)) or 'none'}); a point cloud needs x, y and z")
    return np.stack([np.asarray(get(f), dtype=np.float64).reshape(-1) for f in "xyz"], axis=1)


def _read_pcd(path: pathlib.Path) -> np.ndarray:
    pypcd4 = _optional("pypcd4", ".pcd")
    try:
        pc = pypcd4.PointCloud.from_path(path)
    except Exception as e:  # pypcd4 raises bare exceptions of several kinds on a bad header or body
        raise DataError(f"{path}: not a readable PCD file ({type(e).__name__}: {e})") from None
    fields = list(pc.fields)
    return _named_xyz(fields, lambda f: pc.numpy((f,)), path, "PCD")


def _read_ply(path: pathlib.Path) -> np.ndarray:
    plyfile = _optional("plyfile", ".ply")
    try:
        ply = plyfile.PlyData.read(str(path))
    except Exception as e:  # plyfile raises PlyParseError, ValueError, ...
        raise DataError(f"{path}: not a readable PLY file ({type(e).__name__}: {e})") from None
    names = [el.name for el in ply.elements]
    if "vertex" not in names:
        raise DataError(f"{path}: the PLY file has no 'vertex' element (its elements: {', '.join(names)})")
    vertex = ply["vertex"]
    return _named_xyz([p.name for p in vertex.properties], lambda f: vertex[f], path, "PLY vertex element")


def _read_las(path: pathlib.Path) -> np.ndarray:
    laspy = _optional("laspy", ".las/.laz")
    try:
        las = laspy.read(str(path))
    except Exception as e:  # laspy.errors.LaspyException, or no LAZ back-end
        hint = f"; .laz needs a LAZ back-end: {_HINT}" if path.suffix.lower() == ".laz" else ""
        raise DataError(f"{path}: not a readable LAS/LAZ file ({type(e).__name__}: {e}){hint}") from None
    return np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1).astype(np.float64)


def _read_numpy(path: pathlib.Path) -> np.ndarray:
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:  # ValueError (pickled), OSError / zipfile.BadZipFile (corrupt)
        raise DataError(f"{path}: not a readable numpy file ({type(e).__name__}: {e})") from None
    if isinstance(data, np.ndarray):
        return _xyz(data, path)
    with data:
        keys = list(data.keys())
        key = next((k for k in NPZ_KEYS if k in keys), keys[0] if len(keys) == 1 else None)
        if key is None:
            raise DataError(f"{path}: no array named {', '.join(NPZ_KEYS)} and {len(keys)} arrays "
                            f"({', '.join(keys)}): which one holds the points is not known")
        return _xyz(data[key], path)


def read_cloud(path, bin_fields: int = 4) -> np.ndarray:
    """The x, y, z of every point of one cloud file, (N, 3) float64, in the file's own frame and unit."""
    path = pathlib.Path(path)
    ext = path.suffix.lower()
    if not path.is_file():
        raise DataError(f"point cloud {path} does not exist or is not a file")
    if ext == ".bin":
        xyz = _read_bin(path, bin_fields)
    elif ext == ".pcd":
        xyz = _read_pcd(path)
    elif ext == ".ply":
        xyz = _read_ply(path)
    elif ext in (".las", ".laz"):
        xyz = _read_las(path)
    elif ext in (".npy", ".npz"):
        xyz = _read_numpy(path)
    else:
        raise DataError(f"{path}: unknown point-cloud format '{ext}' (known: {', '.join(CLOUD_EXTS)})")
    if len(xyz) == 0:
        raise DataError(f"{path}: the point cloud is empty (0 points)")
    return xyz
