"""prjax.recording.bag: ROS 1 / ROS 2 (sqlite3, MCAP) bags written here with rosbags' writers, read back.

Expected values come from the data the bags were written from (the pixels, the points, transforms composed
by hand with scipy's rotations), never from the reader itself."""
import importlib.util
import sys
import types

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from prjax.errors import DataError, UsageError
from prjax.recording import bag
from bag_fixtures import (CAMERA_INFO, CLOUD, COMPRESSED, IMAGE, KITTI_TOPICS, NS, TF, VERSIONS, bag_path,
                          camera_info_msg, cloud_msg, compressed_msg, image_msg, kitti_calibration, kitti_frames,
                          tf_msg, write_bag, write_kitti_bag, xyz_cloud_msg)

requires_rosbags = pytest.mark.skipif(importlib.util.find_spec("rosbags") is None,
                                      reason="rosbags not installed (pip install 'prjax[recording]')")
T0 = 1_700_000_000 * NS
RNG = np.random.default_rng(49)
RGB = RNG.integers(0, 256, (4, 5, 3), dtype=np.uint8)


def as_msg(fields):
    """A message-like object (attributes) from a fields dict, for the decoders called without a bag."""
    if isinstance(fields, dict):
        return types.SimpleNamespace(**{k: as_msg(v) for k, v in fields.items()})
    return [as_msg(v) for v in fields] if isinstance(fields, list) else fields


def rigid(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def one_frame(tmp_path, version, image, cloud=None, extra=(), name="b"):
    """A bag of one image message (fields dict, msgtype) and one cloud at the same stamp."""
    cloud = cloud or xyz_cloud_msg(T0, "lidar", np.array([[1.0, 2.0, 3.0]]))
    return write_bag(bag_path(tmp_path, name, version), version,
                     [("/cam/image", image[1], T0, image[0]), ("/lidar/points", CLOUD, T0, cloud), *extra])


def the_frame(path, **kw):
    rec = bag.read_bag(path, **kw)
    frames = list(rec.frames())
    assert len(frames) == 1
    return rec, frames[0]


# ---- images ----------------------------------------------------------------------------------------------------

MONO16 = RNG.integers(0, 65536, (4, 5), dtype=np.uint16)
RAW_CASES = {   # encoding: (pixels as laid out, the RGB expected, row padding, big-endian)
    "rgb8": (RGB, RGB, 3, False),
    "bgr8": (RGB[:, :, ::-1], RGB, 0, False),
    "rgba8": (np.dstack([RGB, np.full((4, 5), 7, np.uint8)]), RGB, 1, False),
    "bgra8": (np.dstack([RGB[:, :, ::-1], np.full((4, 5), 7, np.uint8)]), RGB, 0, False),
    "mono8": (RGB[:, :, 0], np.repeat(RGB[:, :, :1], 3, 2), 2, False),
    "mono16": (MONO16, np.repeat((MONO16.astype(np.float64) * 255 / 65535).round().astype(np.uint8)[..., None],
                                 3, 2), 6, False),
    "mono16-be": (MONO16, None, 2, True),
}


@requires_rosbags
@pytest.mark.parametrize("case", list(RAW_CASES))
def test_raw_image_round_trip(tmp_path, case):
    pixels, expected, pad, big = RAW_CASES[case]
    expected = RAW_CASES["mono16"][1] if expected is None else expected
    version = VERSIONS[list(RAW_CASES).index(case) % 3]
    msg = image_msg(T0, "cam", pixels, case.split("-")[0], pad=pad, bigendian=big)
    _, frame = the_frame(one_frame(tmp_path, version, (msg, IMAGE)))
    assert frame.image.dtype == np.uint8 and frame.image.shape == (4, 5, 3)
    np.testing.assert_array_equal(frame.image, expected)


def test_mono16_scaling_ends():
    msg = as_msg(image_msg(0, "c", np.array([[0, 128, 65535, 257]], np.uint16), "mono16"))
    np.testing.assert_array_equal(bag.decode_image(msg, IMAGE, "m")[0, :, 0], [0, 0, 255, 1])


@requires_rosbags
@pytest.mark.parametrize("version", VERSIONS)
def test_compressed_images(tmp_path, version):
    """PNG (lossless: exact) with image_transport's format strings, an RGB-ordered PNG, mono, and JPEG."""
    yy, xx = np.mgrid[0:32, 0:48]
    smooth = np.dstack([xx * 5, yy * 7, np.full_like(xx, 60)]).astype(np.uint8)   # R, G, B far apart
    cases = [(compressed_msg(T0, "cam", RGB[:, :, ::-1], "bgr8; png compressed bgr8"), RGB),
             (compressed_msg(T0, "cam", RGB[:, :, ::-1], "png"), RGB),
             (compressed_msg(T0, "cam", RGB, "rgb8; png compressed rgb8"), RGB),
             (compressed_msg(T0, "cam", RGB[:, :, 1], "mono8; png compressed mono8"), np.repeat(RGB[:, :, 1:2], 3, 2)),
             (compressed_msg(T0, "cam", smooth[:, :, ::-1], "rgb8; jpeg compressed bgr8", ".jpg"), smooth)]
    for k, (msg, expected) in enumerate(cases):
        _, frame = the_frame(one_frame(tmp_path, version, (msg, COMPRESSED), name=f"c{k}"))
        if k < 4:
            np.testing.assert_array_equal(frame.image, expected)
        else:   # lossy: near the original, and channels not swapped
            assert np.abs(frame.image.astype(int) - expected).mean() < 4
            assert np.abs(frame.image.astype(int) - expected[:, :, ::-1]).mean() > 3 * np.abs(
                frame.image.astype(int) - expected).mean()


@requires_rosbags
def test_compressed_depth_and_undecodable_are_errors(tmp_path):
    depth = compressed_msg(T0, "cam", RGB, "16UC1; compressedDepth png")
    with pytest.raises(DataError, match="compressed depth image"):
        bag.read_bag(one_frame(tmp_path, "mcap", (depth, COMPRESSED), name="d"))
    junk = {"header": depth["header"], "format": "jpeg", "data": np.arange(50, dtype=np.uint8)}
    rec = bag.read_bag(one_frame(tmp_path, "mcap", (junk, COMPRESSED), name="j"))
    with pytest.raises(DataError, match="cannot be decoded"):
        list(rec.frames())


@requires_rosbags
def test_unknown_encoding_and_short_image_are_one_line_errors(tmp_path):
    msg = image_msg(T0, "cam", RGB[:, :, :2].copy(), "yuv422")
    with pytest.raises(DataError, match="'yuv422' is not supported") as e:
        bag.read_bag(one_frame(tmp_path, "ros1", (msg, IMAGE), name="y"))
    assert "\n" not in str(e.value) and "/cam/image" in str(e.value)
    short = image_msg(T0, "cam", RGB, "rgb8")
    short["data"] = short["data"][:-1]
    with pytest.raises(DataError, match="truncated or malformed"):
        bag.read_bag(one_frame(tmp_path, "sqlite3", (short, IMAGE), name="s"))


# ---- point clouds ----------------------------------------------------------------------------------------------

ODD = np.dtype({"names": ["ring", "x", "intensity", "y", "z"], "formats": ["u2", "f4", "u1", "f8", "f4"],
                "offsets": [0, 2, 6, 7, 15], "itemsize": 23})
ODD_FIELDS = [("ring", 4), ("x", 7), ("intensity", 2), ("y", 8), ("z", 7)]


def odd_points(n):
    p = np.zeros(n, ODD)
    xyz = RNG.normal(0, 10, (n, 3))
    p["x"], p["y"], p["z"] = xyz.T
    p["ring"], p["intensity"] = RNG.integers(0, 64, n), RNG.integers(0, 255, n)
    return p


def expected_xyz(p):
    return np.stack([p["x"].astype(np.float64), p["y"], p["z"].astype(np.float64)], 1)


@requires_rosbags
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("bigendian", [False, True])
def test_cloud_odd_offsets_and_extra_fields(tmp_path, version, bigendian):
    """x float32 at offset 2, y float64 at 7, z float32 at 15, point_step 23, a uint16 ring and uint8 intensity."""
    p = odd_points(11)
    cloud = cloud_msg(T0, "lidar", p, ODD_FIELDS, bigendian=bigendian)
    _, frame = the_frame(one_frame(tmp_path, version, (image_msg(T0, "cam", RGB, "rgb8"), IMAGE), cloud))
    assert frame.xyz.dtype == np.float64
    np.testing.assert_array_equal(frame.xyz, expected_xyz(p))


@requires_rosbags
@pytest.mark.parametrize("version", VERSIONS)
def test_organised_cloud_with_row_padding_and_nans(tmp_path, version):
    p = odd_points(3 * 7)
    p["x"][[0, 9]] = np.nan
    p["y"][4] = np.inf
    cloud = cloud_msg(T0, "lidar", p, ODD_FIELDS, height=3, row_pad=5)
    assert cloud["row_step"] == 7 * 23 + 5
    _, frame = the_frame(one_frame(tmp_path, version, (image_msg(T0, "cam", RGB, "rgb8"), IMAGE), cloud))
    np.testing.assert_array_equal(frame.xyz, expected_xyz(p))   # NaN / inf kept, rows in order
    assert np.isnan(frame.xyz[[0, 9], 0]).all() and np.isinf(frame.xyz[4, 1])


def test_empty_cloud_is_zero_points():
    m = as_msg(cloud_msg(0, "l", odd_points(0), ODD_FIELDS))
    assert bag.decode_cloud(m, "m").shape == (0, 3)


@pytest.mark.parametrize("change, match", [
    (lambda m: m["fields"].pop(3), "no field y"),
    (lambda m: m["fields"][1].update(datatype=3), "field x is INT16"),
    (lambda m: m["fields"][4].update(offset=20), "does not fit the point_step"),
    (lambda m: m.update(data=m["data"][:-1]), "truncated or malformed"),
    (lambda m: m.update(height=2, width=2, row_step=30), "row_step 30 is less than"),
])
def test_malformed_clouds(change, match):
    m = cloud_msg(0, "l", odd_points(4), ODD_FIELDS)
    change(m)
    with pytest.raises(DataError, match=match):
        bag.decode_cloud(as_msg(m), "bag b, topic /c, message 0")


# ---- camera_info and /tf_static --------------------------------------------------------------------------------

@requires_rosbags
@pytest.mark.parametrize("version", VERSIONS)
def test_camera_info_and_tf_static_chain(tmp_path, version):
    """lidar -> mount -> base_link <- camera_link <- camera_optical (an optical frame's usual rotation), split
    over two /tf_static messages, frames with and without a leading '/', and an unrelated branch."""
    K = [[500.0, 0, 2.4], [0, 510.0, 1.9], [0, 0, 1]]
    D = [0.1, -0.05, 0.001, 0.002, 0.01]
    T_base_mount = rigid([0, 0, 0.3], [1.2, 0.0, 1.6])
    T_mount_lidar = rigid([0.01, -0.02, 0.5], [0.0, 0.1, 0.05])
    T_base_cl = rigid([0.0, 0.05, -0.1], [1.5, -0.2, 1.3])
    T_cl_co = rigid([0, 0, 0], [0, 0, 0])
    T_cl_co[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]   # camera_link (x fwd) <- optical (z fwd)
    info = camera_info_msg(T0, "camera_optical", 5, 4, K, D, "plumb_bob")
    extra = [("/tf_static", TF, T0, tf_msg(T0, [("base_link", "mount", T_base_mount),
                                                ("/mount", "/lidar", T_mount_lidar),
                                                ("base_link", "imu", rigid([1, 2, 3], [4, 5, 6]))])),
             ("/cam/camera_info", CAMERA_INFO, T0, info),
             ("/tf_static", TF, T0 + 1, tf_msg(T0, [("/base_link", "camera_link", T_base_cl),
                                                    ("camera_link", "camera_optical", T_cl_co)]))]
    image = image_msg(T0, "/camera_optical", RGB, "rgb8")
    rec = bag.read_bag(one_frame(tmp_path, version, (image, IMAGE), extra=extra))
    assert (rec.image_frame, rec.cloud_frame, rec.camera_info_topic) == ("camera_optical", "lidar", "/cam/camera_info")
    ci = rec.camera_info
    assert (ci["width"], ci["height"], ci["distortion_model"]) == (5, 4, "plumb_bob")
    assert ci["binning"] == (0, 0) and ci["roi"] == (0, 0, 0, 0) and ci["frame_id"] == "camera_optical"
    np.testing.assert_array_equal(ci["K"], K)
    np.testing.assert_array_equal(ci["D"], D)
    expected = np.linalg.inv(T_base_cl @ T_cl_co) @ T_base_mount @ T_mount_lidar
    np.testing.assert_allclose(rec.T_cam_lidar, expected, atol=1e-12)
    p_lidar = np.array([3.0, -1.0, 0.5, 1.0])   # the same point, both ways round the tree
    np.testing.assert_allclose(T_base_cl @ T_cl_co @ rec.T_cam_lidar @ p_lidar, T_base_mount @ T_mount_lidar @ p_lidar)


@requires_rosbags
def test_no_tf_chain_and_no_camera_info_give_none(tmp_path):
    image = (image_msg(T0, "cam", RGB, "rgb8"), IMAGE)
    extra = [("/tf_static", TF, T0, tf_msg(T0, [("base_link", "lidar", np.eye(4)), ("odom", "cam", np.eye(4))]))]
    rec = bag.read_bag(one_frame(tmp_path, "ros1", image, extra=extra))
    assert rec.T_cam_lidar is None and rec.camera_info is None and rec.camera_info_topic is None
    uncalibrated = [("/cam/camera_info", CAMERA_INFO, T0, camera_info_msg(T0, "cam", 5, 4, np.zeros((3, 3))))]
    rec = bag.read_bag(one_frame(tmp_path, "sqlite3", image, extra=uncalibrated, name="u"))
    assert rec.camera_info_topic == "/cam/camera_info" and rec.camera_info is None   # K all 0: uncalibrated


def test_bad_quaternion_on_the_path_is_an_error():
    ts = tf_msg(0, [("base", "lidar", np.eye(4))])["transforms"][0]
    ts["transform"]["rotation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0}
    with pytest.raises(DataError, match="not a unit quaternion"):
        bag.transform_chain([as_msg(ts)], "base", "lidar", "bag b")
    assert bag.transform_chain([as_msg(ts)], "base", "other", "bag b") is None


# ---- pairing ---------------------------------------------------------------------------------------------------

def test_pair_by_time_hand_computed():
    ms = 1_000_000
    images = np.array([300, 0, 100, 200, 400], np.int64) * ms + T0        # not in time order
    clouds = np.array([10, 95, 260, 405, 150], np.int64) * ms + T0       # not in time order either
    pairs, ii, ci, unpaired = bag.pair_by_time(images, clouds, 0.05)
    # image 0 -> cloud 10 (+10 ms); 100 -> 95 (-5; 150 is 50 away); 200 -> 150 (-50, at the limit: kept; 260
    # is 60 away); 300 -> 260 (-40); 400 -> 405 (+5)
    got = [(p.name, round((p.t_image - T0 / NS) * 1000), round((p.t_cloud - T0 / NS) * 1000), round(p.dt * 1000))
           for p in pairs]
    assert got == [("000000", 0, 10, 10), ("000001", 100, 95, -5), ("000002", 200, 150, -50),
                   ("000003", 300, 260, -40), ("000004", 400, 405, 5)]
    assert ii == [1, 2, 3, 0, 4] and ci == [0, 1, 4, 2, 3] and unpaired == []
    pairs, _, _, unpaired = bag.pair_by_time(images, clouds, 0.039)
    assert [round(p.t_image * 1000 - T0 / ms) for p in pairs] == [0, 100, 400]
    assert [round(t * 1000 - T0 / ms) for t in unpaired] == [200, 300]
    tie = bag.pair_by_time(np.array([100]) * ms, np.array([90, 110]) * ms, 0.05)
    assert tie[2] == [0]   # equidistant: the earlier cloud


@requires_rosbags
@pytest.mark.parametrize("version", VERSIONS)
def test_pairing_uses_header_stamps_and_streams_the_right_clouds(tmp_path, version):
    """Images every 100 ms, clouds 20 ms after, received 0.35 s late (so pairing by receive time would be wrong)
    and out of stamp order; one image has no cloud; cloud k carries x = k, image k is all k."""
    ms = 1_000_000
    msgs = []
    for k in range(5):
        t = T0 + k * 100 * ms
        msgs.append(("/cam/image", IMAGE, t, image_msg(t, "cam", np.full((4, 5, 3), k, np.uint8), "rgb8")))
        if k != 3:
            tc = t + 20 * ms
            msgs.append(("/lidar/points", CLOUD, tc + 350 * ms - (k % 2) * 200 * ms,
                         xyz_cloud_msg(tc, "lidar", np.full((k + 1, 3), float(k)))))
    extra_img = T0 + 250 * ms   # an image 30 ms after cloud 2: cloud 2 pairs with two images
    msgs.append(("/cam/image", IMAGE, extra_img, image_msg(extra_img, "cam", np.full((4, 5, 3), 9, np.uint8),
                                                           "rgb8")))
    path = write_bag(bag_path(tmp_path, "p", version), version, sorted(msgs, key=lambda m: m[2]))
    rec = bag.read_bag(path, max_dt=0.05)
    assert [(round(p.t_image * 1000 - T0 / ms), round(p.dt * 1000)) for p in rec.pairs] == [
        (0, 20), (100, 20), (200, 20), (250, -30), (400, 20)]
    assert [round(t * 1000 - T0 / ms) for t in rec.unpaired] == [300]
    got = [(f.pair.name, int(f.image[0, 0, 0]), f.xyz.shape[0], float(f.xyz[0, 0])) for f in rec.frames()]
    assert got == [("000000", 0, 1, 0.0), ("000001", 1, 2, 1.0), ("000002", 2, 3, 2.0), ("000003", 9, 3, 2.0),
                   ("000004", 4, 5, 4.0)]


@requires_rosbags
def test_frame_id_change_and_shared_stamps_are_errors(tmp_path):
    img = lambda t, f: ("/cam/image", IMAGE, t, image_msg(t, f, RGB, "rgb8"))  # noqa: E731
    cloud = ("/lidar/points", CLOUD, T0, xyz_cloud_msg(T0, "lidar", np.ones((1, 3))))
    path = write_bag(bag_path(tmp_path, "f", "mcap"), "mcap", [img(T0, "cam"), cloud, img(T0 + NS, "cam2")])
    with pytest.raises(DataError, match="frame_id changes from 'cam' to 'cam2'"):
        bag.read_bag(path)
    path = write_bag(bag_path(tmp_path, "z", "mcap"), "mcap", [img(0, "cam"), cloud, img(0, "cam")])
    with pytest.raises(DataError, match="shared by several messages"):
        bag.read_bag(path)


# ---- topics and files ------------------------------------------------------------------------------------------

@requires_rosbags
def test_topic_choice(tmp_path):
    t = T0
    msgs = [("/left/image_raw", IMAGE, t, image_msg(t, "left", RGB, "rgb8")),
            ("/right/image_raw/compressed", COMPRESSED, t, compressed_msg(t, "right", RGB, "png")),
            ("/left/camera_info", CAMERA_INFO, t, camera_info_msg(t, "left", 5, 4, np.eye(3))),
            ("/right/camera_info", CAMERA_INFO, t, camera_info_msg(t, "right", 5, 4, 2 * np.eye(3))),
            ("/velodyne_points", CLOUD, t, xyz_cloud_msg(t, "velodyne", np.ones((2, 3))))]
    path = write_bag(bag_path(tmp_path, "t", "ros1"), "ros1", msgs)
    with pytest.raises(UsageError) as e:
        bag.read_bag(path)
    text = str(e.value)
    assert "2 image topics" in text and "--image_topic" in text and "\n" not in text
    assert "/velodyne_points (sensor_msgs/msg/PointCloud2)" in text and "/left/image_raw (sensor_msgs/msg/Image)" in text
    rec = bag.read_bag(path, image_topic="/right/image_raw/compressed")
    assert (rec.cloud_topic, rec.camera_info_topic) == ("/velodyne_points", "/right/camera_info")   # beside it
    assert rec.camera_info["K"][0, 0] == 2
    rec = bag.read_bag(path, image_topic="left/image_raw", camera_info_topic="/right/camera_info")
    assert rec.image_topic == "/left/image_raw" and rec.camera_info_topic == "/right/camera_info"
    with pytest.raises(UsageError, match=r"no topic /nope \(--cloud_topic\); the bag's topics: /left/camera_info"):
        bag.read_bag(path, image_topic="/left/image_raw", cloud_topic="/nope")
    with pytest.raises(UsageError, match="--cloud_topic /left/image_raw is a sensor_msgs/msg/Image, not a"):
        bag.read_bag(path, image_topic="/left/image_raw", cloud_topic="/left/image_raw")
    no_cloud = write_bag(bag_path(tmp_path, "n", "sqlite3"), "sqlite3", msgs[:1])
    with pytest.raises(UsageError, match=r"no point cloud topic \(sensor_msgs/PointCloud2\); the bag's topics: "
                                         r"/left/image_raw \(sensor_msgs/msg/Image\)"):
        bag.read_bag(no_cloud)
    with pytest.raises(UsageError, match="--max_dt"):
        bag.read_bag(path, max_dt=0)


@requires_rosbags
def test_missing_and_corrupt_bags_are_one_line_errors(tmp_path):
    good = one_frame(tmp_path, "ros1", (image_msg(T0, "cam", RGB, "rgb8"), IMAGE))
    with pytest.raises(DataError, match="does not exist"):
        bag.read_bag(tmp_path / "missing.bag")
    data = good.read_bytes()
    cases = {"half.bag": data[: len(data) // 2], "junk.bag": b"not a bag" * 50, "empty.bag": b""}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(DataError, match="cannot be read as a ROS bag") as e:
            bag.read_bag(tmp_path / name)
        assert "\n" not in str(e.value) and name in str(e.value)
    m = one_frame(tmp_path, "mcap", (image_msg(T0, "cam", RGB, "rgb8"), IMAGE), name="m")
    mcap = m / "m.mcap"
    assert bag.read_bag(mcap).path == m   # the file inside a ROS 2 bag folder: the bag
    mcap.write_bytes(mcap.read_bytes()[:-40])
    with pytest.raises(DataError, match="cannot be read as a ROS bag"):
        bag.read_bag(m)
    with pytest.raises(DataError, match="cannot be read as a ROS bag"):
        bag.read_bag(tmp_path)   # a folder without metadata.yaml


@requires_rosbags
@pytest.mark.parametrize("version, compression", [("ros1", "lz4"), ("ros1", "bz2"), ("sqlite3", "file"),
                                                  ("mcap", "message")])
def test_compressed_bags(tmp_path, version, compression):
    """Chunk-compressed ROS 1 bags (rosbag record --lz4 / --bz2) and zstd-compressed ROS 2 bags."""
    p = odd_points(9)
    msgs = [("/cam/image", IMAGE, T0, image_msg(T0, "cam", RGB, "rgb8")),
            ("/lidar/points", CLOUD, T0, cloud_msg(T0, "lidar", p, ODD_FIELDS))]
    path = write_bag(bag_path(tmp_path, "z", version), version, msgs, compression)
    if compression == "file":   # the compressed file itself names the bag too
        path = path / "z.db3.zstd"
    _, frame = the_frame(path)
    np.testing.assert_array_equal(frame.image, RGB)
    np.testing.assert_array_equal(frame.xyz, expected_xyz(p))


@requires_rosbags
def test_ros2_bag_without_message_definitions(tmp_path):
    """Bags of ROS 2 Humble and before carry no message definitions: the reader falls back to ROS 2's types."""
    import sqlite3
    path = one_frame(tmp_path, "sqlite3", (image_msg(T0, "cam", RGB, "bgr8"), IMAGE))
    with sqlite3.connect(path / "b.db3") as db:
        assert db.execute("SELECT COUNT(*) FROM message_definitions").fetchone()[0] > 0
        db.execute("DELETE FROM message_definitions")
    _, frame = the_frame(path)
    np.testing.assert_array_equal(frame.image, RGB[:, :, ::-1])
    np.testing.assert_array_equal(frame.xyz, [[1.0, 2.0, 3.0]])


def test_missing_rosbags_is_a_one_line_hint(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)   # import rosbags.highlevel -> ImportError
    (tmp_path / "x.bag").write_bytes(b"")
    with pytest.raises(UsageError, match=r"pip install 'prjax\[recording\]'") as e:
        bag.read_bag(tmp_path / "x.bag")
    assert "\n" not in str(e.value)


# ---- the real KITTI frames -------------------------------------------------------------------------------------

@requires_rosbags
@pytest.mark.parametrize("version", ["ros1", "mcap"])
def test_kitti_frames_through_a_bag(tmp_path, realdata, version):
    """The three KITTI object frames written as a ROS 1 / ROS 2 bag come back exactly: images, clouds (float32
    x, y, z of the .bin), camera_info K = P2's left 3x3, and T_cam_velo chained through base_link."""
    frames = kitti_frames(realdata / "kitti" / "lidar_frames")
    assert len(frames) == 3
    path = write_kitti_bag(frames, bag_path(tmp_path, "kitti", version), version)
    rec = bag.read_bag(path)
    assert (rec.image_topic, rec.cloud_topic, rec.camera_info_topic) == tuple(
        KITTI_TOPICS[k] for k in ("image", "cloud", "camera_info"))
    assert len(rec.pairs) == 3 and rec.unpaired == [] and all(abs(p.dt - 0.01) < 1e-9 for p in rec.pairs)
    P2, K, T = kitti_calibration(frames[0].calib)
    np.testing.assert_array_equal(rec.camera_info["K"], K)
    assert not rec.camera_info["D"].any()
    np.testing.assert_allclose(rec.T_cam_lidar, T, atol=1e-6)
    for frame, f in zip(rec.frames(), frames, strict=True):
        np.testing.assert_array_equal(frame.image, cv2.imread(str(f.image))[:, :, ::-1])
        np.testing.assert_array_equal(frame.xyz, np.fromfile(f.velodyne, np.float32).reshape(-1, 4)[:, :3])
        assert frame.xyz.dtype == np.float64
