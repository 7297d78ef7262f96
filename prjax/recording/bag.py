"""ROS bags in: camera images, point clouds, camera_info and /tf_static from a ROS 1 ``.bag``, a ROS 2 sqlite3
or a ROS 2 MCAP bag, through ``rosbags`` (pure Python, no ROS install; the optional extra ``recording``).

:func:`read_bag` reads the bag once for what the rest of the tool needs before it writes anything: the topics
(each optional when the bag has exactly one of its type), the first ``CameraInfo``, the LiDAR-to-camera
transform from ``/tf_static``, and the pairing of each image with the cloud nearest in time.
:meth:`BagRecording.frames` then reads the bag again and streams the paired frames, one image and one cloud
at a time (memory bounded: never all clouds in memory).

Conventions (as the ROS message specifications define them, not as a sample bag happens to look):

- **Times are the messages' header stamps** (``header.stamp``: sec + nanosec), the capture times the drivers
  set, never the bag's receive times (which carry the transport's delays). A topic whose messages share a
  header stamp (a driver that leaves it unset) is an error, since it cannot be paired.
- **Pairing**: each image with the cloud whose header stamp is nearest (the earlier one on a tie), if within
  ``max_dt`` seconds; images with none are listed in ``unpaired``, not silently skipped. ``dt`` is
  ``t_cloud - t_image``. A cloud may pair with several images (a camera faster than the LiDAR).
- **Images** (``sensor_msgs/Image``): ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` (alpha dropped), ``mono8`` and
  ``mono16`` (scaled to 8 bit as round(v / 257), so 65535 -> 255), read through ``step`` (row padding) and
  ``is_bigendian``; the result is (H, W, 3) uint8 RGB. ``sensor_msgs/CompressedImage``: the bytes decoded by
  OpenCV; its channels are in the order the format string's "compressed <encoding>" names (image_transport
  writes ``bgr8``), OpenCV's BGR when it names none; 16-bit images scaled as ``mono16``. ``compressedDepth``
  is a depth image, not a camera image: an error.
- **Clouds** (``sensor_msgs/PointCloud2``): x, y, z (FLOAT32 or FLOAT64) read at their offsets through
  ``point_step`` and ``row_step`` (``row_step`` only when ``height > 1``), in the byte order ``is_bigendian``
  says; other fields, of any type, are ignored; an organised cloud is flattened row by row. NaN / inf points are
  kept (the projection counts and drops them). The points stay in the cloud's own frame.
- **camera_info**: K (row-major 9), D, distortion_model, width, height of the first message (also P (3x4), R
  (3x3), frame_id, binning and roi); a K of all zeros (the specification's "uncalibrated camera") counts as no camera_info.
  With several CameraInfo topics and none named, the one beside the image topic (``/cam/camera_info`` for
  ``/cam/image_raw`` or ``/cam/image_raw/compressed``) is taken.
- **/tf_static** (``tf2_msgs/TFMessage``): each ``TransformStamped`` maps its ``child_frame_id`` into its
  ``header.frame_id`` (p_parent = R(q) p_child + t, quaternion x y z w); a later transform of a child replaces
  the earlier one, as in tf2. ``T_cam_lidar`` (p_cam = T p_lidar) chains the tree as it is, between the
  images' and the clouds' ``header.frame_id`` (e.g. ``lidar -> base_link <- camera_optical``), inverting edges
  where the path runs against them, adding no rotation of its own; frame ids compared without a leading '/'.
  None when there is no chain (then the transform must come from elsewhere, e.g. ``--T_cam_lidar``).

Errors are one line naming the bag and the fix: :class:`~prjax.errors.UsageError` for a topic choice,
:class:`~prjax.errors.DataError` for a missing, corrupt or malformed bag or message.
"""
from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import pathlib
from typing import Iterator

import numpy as np

from prjax.errors import DataError, PRJaxError, UsageError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CLOUD = "sensor_msgs/msg/PointCloud2"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
INSTALL_HINT = "pip install 'prjax[recording]'"

# sensor_msgs/Image encodings: channels, sample type, the channels that give R, G, B (None: grey)
ENCODINGS = {"rgb8": (3, "u1", (0, 1, 2)), "bgr8": (3, "u1", (2, 1, 0)), "rgba8": (4, "u1", (0, 1, 2)),
             "bgra8": (4, "u1", (2, 1, 0)), "mono8": (1, "u1", None), "mono16": (1, "u2", None)}
# sensor_msgs/PointField datatypes -> numpy sample types
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
POINTFIELD_NAMES = {1: "INT8", 2: "UINT8", 3: "INT16", 4: "UINT16", 5: "INT32", 6: "UINT32", 7: "FLOAT32",
                    8: "FLOAT64"}


@dataclasses.dataclass(frozen=True)
class BagPair:
    """One image and the cloud nearest to it in time (header stamps, seconds); ``dt = t_cloud - t_image``."""
    name: str
    t_image: float
    t_cloud: float
    dt: float


@dataclasses.dataclass
class BagFrame:
    """A paired frame: the image (H, W, 3) uint8 RGB and the cloud's x, y, z (N, 3) float64 in its own frame."""
    pair: BagPair
    image: np.ndarray
    xyz: np.ndarray


@dataclasses.dataclass
class BagRecording:
    """What :func:`read_bag` found; :meth:`frames` streams the paired frames."""
    path: pathlib.Path
    image_topic: str
    cloud_topic: str
    camera_info_topic: str | None
    camera_info: dict | None
    T_cam_lidar: np.ndarray | None
    image_frame: str
    cloud_frame: str
    pairs: list[BagPair]
    unpaired: list[float]
    # per pair: the ordinal of its image / cloud among its topic's messages in the bag's order
    image_index: list[int] = dataclasses.field(default_factory=list, repr=False)
    cloud_index: list[int] = dataclasses.field(default_factory=list, repr=False)

    def frames(self) -> Iterator[BagFrame]:
        """The paired frames in :attr:`pairs`' order, reading the bag again; a message is decoded when the bag
        reaches it and kept only until its pairs are given out."""
        want_image = {i: k for k, i in enumerate(self.image_index)}
        cloud_uses = collections.Counter(self.cloud_index)
        images: dict[int, np.ndarray] = {}
        clouds: dict[int, np.ndarray] = {}
        seen = {self.image_topic: 0, self.cloud_topic: 0}
        k = 0
        with _open(self.path) as reader:
            for topic, msgtype, msg in _messages(reader, [self.image_topic, self.cloud_topic], self.path):
                i = seen[topic]
                seen[topic] += 1
                where = f"bag {self.path}, topic {topic}, message {i}"
                if topic == self.image_topic and i in want_image:
                    images[want_image[i]] = decode_image(msg, msgtype, where)
                if topic == self.cloud_topic and i in cloud_uses:
                    clouds[i] = decode_cloud(msg, where)
                while k < len(self.pairs) and k in images and self.cloud_index[k] in clouds:
                    c = self.cloud_index[k]
                    yield BagFrame(self.pairs[k], images.pop(k), clouds[c])
                    cloud_uses[c] -= 1
                    if not cloud_uses[c]:
                        del clouds[c]
                    k += 1
        if k < len(self.pairs):
            raise DataError(f"bag {self.path}: changed while it was read ({len(self.pairs) - k} of "
                            f"{len(self.pairs)} paired frames not found again); read it again")


def read_bag(path, *, image_topic=None, cloud_topic=None, camera_info_topic=None, max_dt=0.05) -> BagRecording:
    """Read a ROS 1 ``.bag``, or a ROS 2 bag (its folder with ``metadata.yaml``, or its ``.db3`` / ``.mcap``
    file): the topics, the first CameraInfo, T_cam_lidar from /tf_static, and the pairing of each image with the
    cloud whose **header stamp** (not the bag's receive time) is nearest, within ``max_dt`` seconds. Each topic
    may be left out when the bag has exactly one of its type (image: Image or CompressedImage)."""
    if not (isinstance(max_dt, (int, float)) and math.isfinite(max_dt) and max_dt > 0):
        raise UsageError(f"--max_dt {max_dt}: must be a positive number of seconds (default 0.05)")
    path = _bag_path(path)
    with _open(path) as reader:
        topics = _topics(reader, path)
        image_topic = _choose(topics, (IMAGE, COMPRESSED), image_topic, "--image_topic", "image", path)
        cloud_topic = _choose(topics, (CLOUD,), cloud_topic, "--cloud_topic", "point cloud", path)
        camera_info_topic = _choose_camera_info(topics, camera_info_topic, image_topic, path)
        tf_topics = [t for t, ty in topics.items() if ty in TF_TYPES and t.rstrip("/").split("/")[-1] == "tf_static"]
        scan = _scan(reader, path, image_topic, cloud_topic, camera_info_topic, tf_topics)
    pairs, image_index, cloud_index, unpaired = pair_by_time(scan["image"][0], scan["cloud"][0], max_dt)
    image_frame, cloud_frame = scan["image"][1], scan["cloud"][1]
    T = transform_chain(scan["tf"], image_frame, cloud_frame, f"bag {path} (/tf_static)")
    return BagRecording(path, image_topic, cloud_topic, camera_info_topic, scan["camera_info"], T, image_frame,
                        cloud_frame, pairs, unpaired, image_index, cloud_index)


# ---- the bag: opening, topics, reading -----------------------------------------------------------------------

def _rosbags():
    """rosbags' AnyReader and a ROS 2 typestore (for ROS 2 bags that carry no message definitions)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise UsageError(f"reading ROS bags needs the optional package rosbags: {INSTALL_HINT}") from None
    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def _bag_path(path) -> pathlib.Path:
    path = pathlib.Path(path)
    if not path.exists():
        raise DataError(f"bag {path}: does not exist (give a ROS 1 .bag file, or a ROS 2 bag: its folder with "
                        f"metadata.yaml, or its .db3 / .mcap file)")
    if path.is_file() and path.suffix in (".db3", ".mcap", ".zstd") and (path.parent / "metadata.yaml").is_file():
        return path.parent   # the whole ROS 2 bag (it may be split over several files)
    return path


def _bag_error(path, e: Exception) -> DataError:
    text = " ".join(str(e).split())[:300]
    return DataError(f"bag {path}: cannot be read as a ROS bag ({type(e).__name__}: {text}); give a ROS 1 .bag "
                     f"file or a ROS 2 bag folder (metadata.yaml + .db3 / .mcap), written completely")


@contextlib.contextmanager
def _open(path: pathlib.Path):
    """An open rosbags AnyReader; any failure of rosbags (a corrupt or truncated bag) is one DataError line."""
    AnyReader, typestore = _rosbags()
    try:
        reader = AnyReader([path], default_typestore=typestore)
        reader.open()
    except Exception as e:  # rosbags' ReaderError, AnyReaderError, sqlite3 / OSError / struct errors, ...
        raise _bag_error(path, e) from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _topics(reader, path) -> dict[str, str]:
    try:
        return {t: _msgtype(info.msgtype or "") for t, info in reader.topics.items()}
    except Exception as e:
        raise _bag_error(path, e) from None


def _msgtype(name: str) -> str:
    """``pkg/Type`` (ROS 1 style) as ``pkg/msg/Type``."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _messages(reader, topics, path):
    """(topic, msgtype, message) of the given topics in the bag's order, deserialised; rosbags' failures on a
    corrupt bag as one DataError line."""
    conns = [c for c in reader.connections if c.topic in set(topics)]
    if not conns:
        return
    it = reader.messages(connections=conns)
    while True:
        try:
            conn, _, raw = next(it)
            msgtype = _msgtype(conn.msgtype)
            msg = reader.deserialize(raw, conn.msgtype)
        except StopIteration:
            return
        except PRJaxError:
            raise
        except Exception as e:
            raise _bag_error(path, e) from None
        yield conn.topic, msgtype, msg


def _scan(reader, path, image_topic, cloud_topic, camera_info_topic, tf_topics) -> dict:
    """One pass: header stamps and frame ids of the images and clouds (each message checked without decoding
    its pixels or points), the first CameraInfo, every /tf_static transform."""
    stamps = {image_topic: [], cloud_topic: []}
    frames = {image_topic: None, cloud_topic: None}
    camera_info, tf = None, []
    wanted = [image_topic, cloud_topic] + ([camera_info_topic] if camera_info_topic else []) + tf_topics
    for topic, msgtype, msg in _messages(reader, wanted, path):
        where = f"bag {path}, topic {topic}, message {len(stamps.get(topic, ()))}"
        if topic in stamps:
            if topic == image_topic:
                check_image(msg, msgtype, where)
            else:
                cloud_layout(msg, where)
            frame = _frame_id(msg.header.frame_id)
            if frames[topic] is None:
                frames[topic] = frame
            elif frame != frames[topic]:
                raise DataError(f"{where}: header.frame_id changes from {frames[topic]!r} to {frame!r}; one topic "
                                f"must keep one frame (split the bag, or name another topic)")
            stamps[topic].append(_stamp_ns(msg.header.stamp))
        elif topic == camera_info_topic:
            if camera_info is None:
                camera_info = read_camera_info(msg, where)
        else:
            tf.extend(msg.transforms)
    for topic, what in ((image_topic, "image"), (cloud_topic, "point cloud")):
        _check_stamps(stamps[topic], topic, what, path)
    return {"image": (np.array(stamps[image_topic], np.int64), frames[image_topic]),
            "cloud": (np.array(stamps[cloud_topic], np.int64), frames[cloud_topic]),
            "camera_info": camera_info, "tf": tf}


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _frame_id(frame: str) -> str:
    return frame.lstrip("/")


def _check_stamps(stamps: list[int], topic, what, path) -> None:
    if not stamps:
        raise DataError(f"bag {path}: the {what} topic {topic} has no messages; name another topic")
    values, counts = np.unique(np.array(stamps, np.int64), return_counts=True)
    if (counts > 1).any():
        t = values[counts > 1][0]
        raise DataError(f"bag {path}: {int((counts > 1).sum())} header stamps of the {what} topic {topic} are "
                        f"shared by several messages (e.g. {t / 1e9:.9f} s): pairing needs each message's capture "
                        f"time in header.stamp (a driver that does not set it?)")


# ---- topic choice --------------------------------------------------------------------------------------------

def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"


def _choose(topics, types, name, flag, what, path) -> str:
    """The topic named (checked) or, unnamed, the bag's one topic of these types."""
    kinds = " or ".join(t.replace("/msg/", "/") for t in types)
    if name is not None:
        found = name if name in topics else ("/" + name.lstrip("/") if "/" + name.lstrip("/") in topics else None)
        if found is None:
            raise UsageError(f"bag {path}: no topic {name} ({flag}); the bag's topics: {_listing(topics)}")
        if topics[found] not in types:
            raise UsageError(f"bag {path}: {flag} {found} is a {topics[found]}, not a {kinds}; the bag's topics: "
                             f"{_listing(topics)}")
        return found
    candidates = sorted(t for t, ty in topics.items() if ty in types)
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise UsageError(f"bag {path}: no {what} topic ({kinds}); the bag's topics: {_listing(topics)}")
    raise UsageError(f"bag {path}: {len(candidates)} {what} topics ({', '.join(candidates)}); pass {flag} with one "
                     f"of them; the bag's topics: {_listing(topics)}")


def _choose_camera_info(topics, name, image_topic, path) -> str | None:
    """The CameraInfo topic named, the bag's only one, the one beside the image topic, or None (the bag has
    none)."""
    candidates = [t for t, ty in topics.items() if ty == CAMERA_INFO]
    if name is None and not candidates:
        return None
    if name is None and len(candidates) > 1:
        parts = image_topic.rstrip("/").split("/")[:-1]
        while parts:
            if (beside := "/".join(parts + ["camera_info"])) in candidates:
                return beside
            parts = parts[:-1]
    return _choose(topics, (CAMERA_INFO,), name, "--camera_info_topic", "camera_info", path)


# ---- messages ------------------------------------------------------------------------------------------------

def _compressed_format(fmt: str) -> tuple[bool, bool]:
    """(is compressedDepth, decoded channels are RGB) from a CompressedImage format string such as ``jpeg``
    or ``bgr8; jpeg compressed bgr8``."""
    f = fmt.lower()
    target = f.split("compressed", 1)[1].strip() if "compressed " in f else ""
    return "compresseddepth" in f.replace(" ", ""), target.startswith("rgb")


def check_image(msg, msgtype: str, where: str) -> None:
    """The image message's encoding / format and sizes are readable (without decoding it)."""
    if msgtype == COMPRESSED:
        if _compressed_format(msg.format)[0]:
            raise DataError(f"{where}: CompressedImage format {msg.format!r} is a compressed depth image, not a "
                            f"camera image; name the camera's image topic (--image_topic)")
        return
    _raw_layout(msg, where)


def _raw_layout(msg, where: str):
    encoding = msg.encoding.strip().lower()
    if encoding not in ENCODINGS:
        raise DataError(f"{where}: image encoding {msg.encoding!r} is not supported (supported: "
                        f"{', '.join(ENCODINGS)}); convert the topic (e.g. image_proc / a republisher) first")
    channels, sample, order = ENCODINGS[encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    size = np.dtype(sample).itemsize
    row = w * channels * size
    if h <= 0 or w <= 0 or step < row or len(msg.data) < step * (h - 1) + row:
        raise DataError(f"{where}: a {w}x{h} {encoding} image needs step >= {row} and at least "
                        f"{max(step, row) * (h - 1) + row} bytes; it has step {step} and {len(msg.data)} bytes "
                        f"(a truncated or malformed message)")
    dtype = np.dtype(sample).newbyteorder(">" if msg.is_bigendian else "<")
    return (h, w, channels), dtype, (step, channels * size, size), order


def _to_rgb8(a: np.ndarray, order) -> np.ndarray:
    """(H, W, C) samples -> (H, W, 3) uint8 RGB (``order``: the channels that give R, G, B): 16-bit scaled by
    255/65535, grey repeated, alpha dropped."""
    if a.dtype.itemsize == 2:
        a = np.round(a.astype(np.float32) / 257.0).astype(np.uint8)
    if a.shape[2] == 1:
        return np.repeat(a, 3, axis=2)
    return np.ascontiguousarray(a[:, :, list(order)], dtype=np.uint8)


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """A sensor_msgs Image or CompressedImage -> (H, W, 3) uint8 RGB."""
    check_image(msg, msgtype, where)
    if msgtype == COMPRESSED:
        import cv2
        img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype not in (np.uint8, np.uint16):
            raise DataError(f"{where}: CompressedImage ({msg.format!r}, {len(msg.data)} bytes) cannot be decoded "
                            f"by OpenCV (corrupt, or a format it does not read)")
        img = img[:, :, None] if img.ndim == 2 else img
        if img.shape[2] not in (1, 3, 4):
            raise DataError(f"{where}: CompressedImage with {img.shape[2]} channels; expected 1, 3 or 4")
        return _to_rgb8(img, (0, 1, 2) if _compressed_format(msg.format)[1] else (2, 1, 0))
    shape, dtype, strides, order = _raw_layout(msg, where)
    a = np.ndarray(shape, dtype=dtype, buffer=_buffer(msg.data), strides=strides)
    return _to_rgb8(a.astype(dtype.newbyteorder("=")), order)


def _buffer(data) -> np.ndarray:
    """A message's ``data`` (rosbags gives a uint8 array; bytes also taken) as a contiguous uint8 array."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, np.uint8)
    return np.ascontiguousarray(data, dtype=np.uint8)


def cloud_layout(msg, where: str):
    """Where x, y, z lie in a PointCloud2: (shape (H, W), [(dtype, offset)] for x, y, z, strides), checked."""
    fields = {}
    for f in msg.fields:
        fields.setdefault(f.name, f)
    names = ", ".join(f.name for f in msg.fields) or "none"
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise DataError(f"{where}: the PointCloud2 has no field {'/'.join(missing)} (its fields: {names}); name "
                        f"the LiDAR's point cloud topic (--cloud_topic)")
    h, w, ps, rs = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    order = ">" if msg.is_bigendian else "<"
    xyz = []
    for n in "xyz":
        f = fields[n]
        if f.datatype not in (7, 8):
            raise DataError(f"{where}: PointCloud2 field {n} is {POINTFIELD_NAMES.get(f.datatype, f.datatype)}; "
                            f"x, y, z must be FLOAT32 or FLOAT64 (sensor_msgs/PointField)")
        dtype = np.dtype(POINTFIELD_TYPES[f.datatype]).newbyteorder(order)
        if f.offset + dtype.itemsize > ps:
            raise DataError(f"{where}: PointCloud2 field {n} at offset {f.offset} does not fit the point_step {ps}")
        xyz.append((dtype, int(f.offset)))
    row = rs if h > 1 else w * ps
    if h > 1 and rs < w * ps:
        raise DataError(f"{where}: PointCloud2 row_step {rs} is less than width {w} x point_step {ps}")
    need = 0 if h * w == 0 else (h - 1) * row + w * ps
    if len(msg.data) < need:
        raise DataError(f"{where}: a {w}x{h} PointCloud2 (point_step {ps}, row_step {rs}) needs {need} bytes; it "
                        f"has {len(msg.data)} (a truncated or malformed message)")
    return (h, w), xyz, (row, ps)


def decode_cloud(msg, where: str) -> np.ndarray:
    """A sensor_msgs PointCloud2 -> (N, 3) float64 x, y, z in its own frame (rows in order; NaN / inf kept)."""
    shape, xyz, strides = cloud_layout(msg, where)
    if shape[0] * shape[1] == 0:
        return np.zeros((0, 3), np.float64)
    data = _buffer(msg.data)
    out = np.empty((shape[0] * shape[1], 3), np.float64)
    for j, (dtype, offset) in enumerate(xyz):
        out[:, j] = np.ndarray(shape, dtype=dtype, buffer=data, offset=offset, strides=strides).reshape(-1)
    return out


def _field(msg, where, *names):
    """A field under its ROS 2 name or its ROS 1 one (``k`` / ``K``)."""
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise DataError(f"{where}: the CameraInfo has none of the fields {', '.join(names)}")


def read_camera_info(msg, where: str) -> dict | None:
    """A sensor_msgs CameraInfo -> {width, height, K (3,3), D (n,), distortion_model, P (3,4), R (3,3),
    frame_id, binning (x, y), roi (x_offset, y_offset, width, height)}; None for a K of all zeros (an uncalibrated
    camera). K, width and height are those of the calibration; binning > 1 or a ROI (not all zeros) means the
    images are a reduced view of that camera (smaller than width x height)."""
    K = np.asarray(_field(msg, where, "k", "K"), np.float64)
    P = np.asarray(_field(msg, where, "p", "P"), np.float64)
    R = np.asarray(_field(msg, where, "r", "R"), np.float64)
    if K.size != 9 or P.size != 12 or R.size != 9:
        raise DataError(f"{where}: CameraInfo K, R, P have {K.size}, {R.size}, {P.size} numbers, not 9, 9, 12")
    if not K.any():
        return None
    return {"width": int(msg.width), "height": int(msg.height), "K": K.reshape(3, 3),
            "D": np.asarray(_field(msg, where, "d", "D"), np.float64).reshape(-1),
            "distortion_model": str(msg.distortion_model), "P": P.reshape(3, 4), "R": R.reshape(3, 3),
            "frame_id": _frame_id(msg.header.frame_id), "binning": (int(msg.binning_x), int(msg.binning_y)),
            "roi": (int(msg.roi.x_offset), int(msg.roi.y_offset), int(msg.roi.width), int(msg.roi.height))}


# ---- pairing and the transform tree --------------------------------------------------------------------------

def pair_by_time(t_image_ns: np.ndarray, t_cloud_ns: np.ndarray, max_dt: float):
    """Each image (in time order) with the nearest cloud (the earlier on a tie) within max_dt seconds.

    The stamps are integer nanoseconds in the topics' message order. Returns (pairs, the image ordinal of each
    pair, the cloud ordinal of each pair, the unpaired image stamps in seconds)."""
    if not len(t_cloud_ns):
        return [], [], [], sorted(float(t) / 1e9 for t in t_image_ns)
    order_i = np.argsort(t_image_ns, kind="stable")
    order_c = np.argsort(t_cloud_ns, kind="stable")
    tc = t_cloud_ns[order_c]
    ti = t_image_ns[order_i]
    j = np.searchsorted(tc, ti)                          # tc[j-1] < ti <= tc[j]
    before = np.clip(j - 1, 0, len(tc) - 1)
    after = np.clip(j, 0, len(tc) - 1)
    d_before = np.abs(ti - tc[before])
    d_after = np.abs(tc[after] - ti)
    best = np.where(d_after < d_before, after, before)
    dt_ns = tc[best] - ti
    ok = np.abs(dt_ns) <= int(round(max_dt * 1e9))
    pairs, image_index, cloud_index = [], [], []
    for k, i in enumerate(np.flatnonzero(ok)):
        pairs.append(BagPair(f"{k:06d}", float(ti[i]) / 1e9, float(tc[best[i]]) / 1e9, float(dt_ns[i]) / 1e9))
        image_index.append(int(order_i[i]))
        cloud_index.append(int(order_c[best[i]]))
    return pairs, image_index, cloud_index, [float(t) / 1e9 for t in ti[~ok]]


def _rigid(tf, where: str) -> np.ndarray:
    """geometry_msgs/Transform -> 4x4 (p_parent = R(q) p_child + t)."""
    q = np.array([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w], np.float64)
    t = np.array([tf.translation.x, tf.translation.y, tf.translation.z], np.float64)
    n2 = float(q @ q)
    if not (np.isfinite(q).all() and np.isfinite(t).all()) or abs(n2 - 1.0) > 0.01:
        raise DataError(f"{where}: the quaternion {q.tolist()} (x y z w) is not a unit quaternion or the "
                        f"translation is not finite; fix the transform, or pass --T_cam_lidar")
    x, y, z, w = q / math.sqrt(n2)
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = t
    return T


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_chain(transforms, target: str, source: str, where: str) -> np.ndarray | None:
    """T_target_source (p_target = T p_source) through the tree of geometry_msgs/TransformStamped, each edge used
    as stored or inverted; None when the frames are not connected (or a frame id is empty)."""
    if not target or not source:
        return None
    if target == source:
        return np.eye(4)
    edges = {}   # child -> (parent, transform); a later transform of a child replaces the earlier, as in tf2
    for ts in transforms:
        edges[_frame_id(ts.child_frame_id)] = (_frame_id(ts.header.frame_id), ts.transform)
    links = collections.defaultdict(list)   # frame -> [(neighbour, child, parent)]
    for child, (parent, _) in edges.items():
        links[child].append((parent, child, parent))
        links[parent].append((child, child, parent))
    came = {source: None}
    queue = collections.deque([source])
    while queue and target not in came:
        f = queue.popleft()
        for g, child, parent in links[f]:
            if g not in came:
                came[g] = (f, child, parent)
                queue.append(g)
    if target not in came:
        return None
    T = np.eye(4)   # walk back from the target: T_target_source = T_target_a @ T_a_b @ ... @ T_n_source
    f = target
    while came[f] is not None:
        prev, child, parent = came[f]
        E = _rigid(edges[child][1], f"{where}: transform {parent} <- {child}")   # p_parent = E p_child
        T = T @ (E if f == parent else _inverse(E))
        f = prev
    return T
