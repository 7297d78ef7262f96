"""Writing small ROS bags in tests (rosbags' writers and typestores): message builders, ``write_bag`` for the
three storages, and ``write_kitti_bag`` (the real KITTI object frames as a ROS bag, for the bag tests and the
bag-route-equals-folder-route test of prjax.recording).

Messages are built as plain dicts of fields and turned into the typestore's classes here, so one builder
serves ROS 1 (``K``/``D``, Header with ``seq``) and ROS 2 (``k``/``d``).
"""
from __future__ import annotations

import dataclasses
import pathlib

import cv2
import numpy as np

VERSIONS = ("ros1", "sqlite3", "mcap")   # a ROS 1 .bag; a ROS 2 bag with sqlite3 or MCAP storage
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CLOUD = "sensor_msgs/msg/PointCloud2"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
NS = 1_000_000_000


def typestore(version: str):
    """rosbags' ROS 1 Noetic or ROS 2 Humble typestore; for ROS 1 with tf2_msgs/TFMessage added (Noetic's store
    lacks it), from its ROS 1 definition."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.ROS1_NOETIC if version == "ros1" else Stores.ROS2_HUMBLE)
    if TF not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    return ts


def bag_path(folder: pathlib.Path, name: str, version: str) -> pathlib.Path:
    """Where a bag of this version goes: ``name.bag`` for ROS 1, the folder ``name`` for ROS 2."""
    return folder / (f"{name}.bag" if version == "ros1" else name)


def _build(ts, msgtype: str, fields: dict):
    """The typestore's message from a dict of fields (nested dicts for nested messages), by the type's field
    definitions; the ROS 1 names (K, D, R, P) from their lower-case keys, Header.seq 0."""
    out = {}
    for name, (kind, info) in ts.fielddefs[msgtype][1]:
        key = name if name in fields else name.lower()
        if key not in fields and name == "seq":
            out[name] = 0
            continue
        value = fields[key]
        if kind.name == "NAME":
            value = _build(ts, info, value)
        elif kind.name in ("ARRAY", "SEQUENCE") and info[0][0].name == "NAME":
            value = [_build(ts, info[0][1], v) for v in value]
        out[name] = value
    return ts.types[msgtype](**out)


def header(t_ns: int, frame: str) -> dict:
    return {"stamp": {"sec": t_ns // NS, "nanosec": t_ns % NS}, "frame_id": frame}


def image_msg(t_ns: int, frame: str, pixels: np.ndarray, encoding: str, *, pad: int = 0,
              bigendian: bool = False) -> dict:
    """sensor_msgs/Image fields: ``pixels`` (H, W[, C]) as they are laid out in that encoding, each row
    followed by ``pad`` bytes."""
    h, w = pixels.shape[:2]
    sample = pixels.astype(pixels.dtype.newbyteorder(">" if bigendian else "<"))
    rows = sample.reshape(h, -1).view(np.uint8).reshape(h, -1)
    step = rows.shape[1] + pad
    data = np.zeros((h, step), np.uint8)
    data[:, :rows.shape[1]] = rows
    data[:, rows.shape[1]:] = 0xAB
    return {"header": header(t_ns, frame), "height": h, "width": w, "encoding": encoding,
            "is_bigendian": int(bigendian), "step": step, "data": data.reshape(-1)}


def compressed_msg(t_ns: int, frame: str, image: np.ndarray, fmt: str, ext: str = ".png") -> dict:
    """sensor_msgs/CompressedImage fields: ``image`` encoded by OpenCV as it is (OpenCV reads it as BGR)."""
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return {"header": header(t_ns, frame), "format": fmt, "data": buf.reshape(-1).astype(np.uint8)}


def cloud_msg(t_ns: int, frame: str, points: np.ndarray, fields, *, height: int = 1, row_pad: int = 0,
              bigendian: bool = False) -> dict:
    """sensor_msgs/PointCloud2 fields from a numpy structured array ``points`` (its dtype's offsets and
    itemsize are the layout); ``fields`` are (name, PointField datatype) in the dtype's order; rows of
    ``width = len(points) / height`` points, each followed by ``row_pad`` bytes."""
    dtype = points.dtype.newbyteorder(">" if bigendian else "<")
    raw = points.astype(dtype).view(np.uint8).reshape(height, -1)
    width = len(points) // height
    data = np.zeros((height, raw.shape[1] + row_pad), np.uint8)
    data[:, :raw.shape[1]] = raw
    pf = [{"name": n, "offset": dtype.fields[n][1], "datatype": d, "count": 1} for n, d in fields]
    return {"header": header(t_ns, frame), "height": height, "width": width, "fields": pf,
            "is_bigendian": bool(bigendian), "point_step": dtype.itemsize, "row_step": data.shape[1],
            "data": data.reshape(-1), "is_dense": False}


def xyz_cloud_msg(t_ns: int, frame: str, xyz: np.ndarray, extra: np.ndarray | None = None) -> dict:
    """The usual LiDAR layout: float32 x, y, z, intensity, point_step 16."""
    dt = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12],
                   "itemsize": 16})
    pts = np.zeros(len(xyz), dt)
    pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    pts["intensity"] = 0 if extra is None else extra
    return cloud_msg(t_ns, frame, pts, [("x", 7), ("y", 7), ("z", 7), ("intensity", 7)])


def camera_info_msg(t_ns: int, frame: str, width: int, height: int, K, D=(), model: str = "plumb_bob",
                    P=None) -> dict:
    K = np.asarray(K, np.float64).reshape(9)
    P = np.hstack([K.reshape(3, 3), np.zeros((3, 1))]).reshape(12) if P is None else np.asarray(P).reshape(12)
    return {"header": header(t_ns, frame), "height": height, "width": width, "distortion_model": model,
            "d": np.asarray(D, np.float64), "k": K, "r": np.eye(3).reshape(9), "p": np.asarray(P, np.float64),
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def quaternion(R: np.ndarray) -> np.ndarray:
    """x, y, z, w of a rotation matrix (scipy: an implementation independent of prjax's)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_quat()


def tf_msg(t_ns: int, edges) -> dict:
    """tf2_msgs/TFMessage fields from (parent, child, 4x4 T_parent_child) edges."""
    transforms = []
    for parent, child, T in edges:
        q = quaternion(np.asarray(T)[:3, :3])
        transforms.append({"header": header(t_ns, parent), "child_frame_id": child, "transform": {
            "translation": dict(zip("xyz", map(float, np.asarray(T)[:3, 3]))),
            "rotation": dict(zip("xyzw", map(float, q)))}})
    return {"transforms": transforms}


def write_bag(path: pathlib.Path, version: str, messages, compression: str | None = None) -> pathlib.Path:
    """A bag of (topic, msgtype, receive time ns, fields dict) messages in the given order; returns its path.
    ``compression``: ROS 1 chunks ``"lz4"`` or ``"bz2"``; ROS 2 zstd per ``"file"`` or per ``"message"``."""
    ts = typestore(version)
    if version == "ros1":
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
        if compression:
            writer.set_compression(Writer.CompressionFormat[compression.upper()])
    else:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3 if version == "sqlite3"
                        else StoragePlugin.MCAP)
        if compression:
            writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with writer:
        conns = {}
        for topic, msgtype, t_ns, fields in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            msg = _build(ts, msgtype, fields)
            data = ts.serialize_ros1(msg, msgtype) if version == "ros1" else ts.serialize_cdr(msg, msgtype)
            writer.write(conns[topic], t_ns, data)
    return path


# ---- the real KITTI object frames as a bag ----------------------------------------------------------------

@dataclasses.dataclass
class KittiFrame:
    name: str
    image: pathlib.Path       # image/NNNNNN.png (left colour camera 02)
    velodyne: pathlib.Path    # velodyne/NNNNNN.bin (float32 x, y, z, reflectance)
    calib: pathlib.Path       # calib/NNNNNN.txt (P2, R0_rect, Tr_velo_to_cam)


def kitti_frames(folder: pathlib.Path) -> list[KittiFrame]:
    """The frames of a KITTI object folder (``realdata/kitti/lidar_frames``)."""
    return [KittiFrame(p.stem, p, folder / "velodyne" / f"{p.stem}.bin", folder / "calib" / f"{p.stem}.txt")
            for p in sorted((folder / "image").glob("*.png"))]


def kitti_calibration(calib: pathlib.Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P2 (3x4), K = P2's left 3x3, T_cam_velo (4x4)) of a KITTI object calib file, where T_cam_velo is
    shift(P2) @ R0_rect @ Tr_velo_to_cam: the camera 02 frame whose pinhole is K (P2's 4th column, the offset
    of camera 02 from the rectified camera 00, folded into the translation as prjax.recording.calib does)."""
    kv = {}
    for line in calib.read_text().splitlines():
        if ":" in line:
            k, v = line.split(":", 1)
            kv[k.strip()] = np.array(v.split(), np.float64)
    P2 = kv["P2"].reshape(3, 4)
    K = P2[:, :3].copy()
    R0 = np.eye(4)
    R0[:3, :3] = kv["R0_rect"].reshape(3, 3)
    Tr = np.vstack([kv["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    shift = np.eye(4)
    shift[:3, 3] = np.linalg.solve(K, P2[:, 3])
    return P2, K, shift @ R0 @ Tr


KITTI_TOPICS = {"image": "/kitti/camera_color_left/image_raw", "camera_info": "/kitti/camera_color_left/camera_info",
                "cloud": "/kitti/velo/pointcloud"}
KITTI_T0 = 1_317_000_000 * NS        # header stamps: frame k at T0 + k * 0.1 s, its cloud 0.01 s later
KITTI_BASE_VELO = np.array([[1, 0, 0, 0.81], [0, 1, 0, -0.32], [0, 0, 1, 0.80], [0, 0, 0, 1]], np.float64)


def write_kitti_bag(frames: list[KittiFrame], path: pathlib.Path, version: str) -> pathlib.Path:
    """The KITTI frames as a bag (as kitti2bag lays one out): rgb8 images, camera_info (K = P2's left 3x3, no
    distortion, P = P2), float32 x, y, z, intensity clouds, and /tf_static base_link -> velo_link and
    base_link -> camera_color_left, so T_cam_velo (``kitti_calibration``) is chained through base_link. Uses the
    first frame's calibration for all (the three shared frames are from one drive). Receive times lag the
    header stamps by 30 ms (clouds) and 20 ms (images)."""
    _, K, T_cam_velo = kitti_calibration(frames[0].calib)
    P2 = kitti_calibration(frames[0].calib)[0]
    T_base_cam = KITTI_BASE_VELO @ np.linalg.inv(T_cam_velo)
    messages = [("/tf_static", TF, KITTI_T0, tf_msg(KITTI_T0, [("base_link", "velo_link", KITTI_BASE_VELO),
                                                               ("base_link", "camera_color_left", T_base_cam)]))]
    for k, f in enumerate(frames):
        t = KITTI_T0 + k * NS // 10
        rgb = cv2.cvtColor(cv2.imread(str(f.image), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        pts = np.fromfile(f.velodyne, np.float32).reshape(-1, 4)
        messages += [
            (KITTI_TOPICS["camera_info"], CAMERA_INFO, t + 20_000_000,
             camera_info_msg(t, "camera_color_left", w, h, K, np.zeros(5), "plumb_bob", P2)),
            (KITTI_TOPICS["image"], IMAGE, t + 20_000_000, image_msg(t, "camera_color_left", rgb, "rgb8")),
            (KITTI_TOPICS["cloud"], CLOUD, t + 10_000_000 + 30_000_000,
             xyz_cloud_msg(t + 10_000_000, "velo_link", pts[:, :3], pts[:, 3]))]
    return write_bag(path, version, messages)
