"""A depth map as a coloured point cloud: binary little-endian PLY (``python -m prjax.predict --ply``).

Points are in metres in the camera frame (x right, y down, z forward: OpenCV's convention): the pixel at
column u, row v with depth z is ``X = z K^-1 (u, v, 1)``, i.e. ``X = (u - cx) z / fx``, ``Y = (v - cy) z / fy``,
``Z = z`` for a K without skew. Each vertex carries ``float x, y, z``, ``uchar red, green, blue`` (the RGB
frame's colour at its pixel) and, when the network gives one, ``float confidence`` (PR-Net's max softmax
probability). Pixels without depth (<= 0, not finite) and those a ``keep`` mask leaves out are not written.
MeshLab, CloudCompare, Open3D and Blender open these files. numpy only (a structured array, ``tofile``).
"""
from __future__ import annotations

import os
import pathlib

import numpy as np

__all__ = ["depth_to_points", "write_ply"]


def depth_to_points(depth, K, rgb, confidence=None, keep=None) -> dict:
    """The point cloud of one frame: ``{"xyz": (N, 3) float32 m, "rgb": (N, 3) uint8[, "confidence": (N,)
    float32]}``, pixels in row-major order. ``depth`` (H, W) metres; ``K`` the 3x3 intrinsics of that
    resolution; ``rgb`` (H, W, 3) uint8 or float in [0, 1]; ``confidence`` (H, W) or None; ``keep`` an (H, W)
    bool mask of the pixels to write (None = every pixel with depth)."""
    z = np.asarray(depth, np.float64).reshape(np.shape(depth)[:2])
    h, w = z.shape
    valid = np.isfinite(z) & (z > 0)
    if keep is not None:
        valid &= np.asarray(keep, bool).reshape(h, w)
    v, u = np.nonzero(valid)
    rays = np.linalg.inv(np.asarray(K, np.float64).reshape(3, 3)) @ np.stack([u, v, np.ones_like(u)]).astype(
        np.float64)
    out = {"xyz": (rays * z[v, u]).T.astype(np.float32), "rgb": _rgb_uint8(rgb, (h, w))[v, u]}
    if confidence is not None:
        out["confidence"] = np.asarray(confidence, np.float32).reshape(h, w)[v, u]
    return out


def _rgb_uint8(rgb, hw) -> np.ndarray:
    a = np.asarray(rgb)
    if a.shape[:2] != hw or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb is {a.shape}, the depth map {hw}")
    if a.dtype == np.uint8:
        return a
    return np.round(np.clip(a.astype(np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def write_ply(path, points: dict) -> pathlib.Path:
    """Write ``points`` (:func:`depth_to_points`) as a binary little-endian PLY at ``path``, through a sibling
    ``<name>.tmp`` renamed over it (a reader never sees a half-written file; OSError propagates)."""
    p = pathlib.Path(path)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    has_conf = "confidence" in points
    if has_conf:
        fields.append(("confidence", "<f4"))
    xyz = np.asarray(points["xyz"], np.float32).reshape(-1, 3)
    vertex = np.empty(len(xyz), dtype=fields)
    for k, name in enumerate("xyz"):
        vertex[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        vertex[name] = np.asarray(points["rgb"], np.uint8).reshape(-1, 3)[:, k]
    if has_conf:
        vertex["confidence"] = np.asarray(points["confidence"], np.float32).reshape(-1)
    kinds = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment prjax predict: metres, camera frame "
              "(x right, y down, z forward)", f"element vertex {len(vertex)}"]
    header += [f"property {kinds[t]} {name}" for name, t in fields] + ["end_header"]
    tmp = p.with_name(p.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            vertex.tofile(f)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)        # no half-written file left behind (a full disk, a second signal)
        raise
    return p
