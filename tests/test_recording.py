"""prjax.recording and prjax.project: cloud readers, calibrations, the projection's conventions, the show-through
filter, the command's checks, and real recordings (../shared/realdata) reproduced."""
from __future__ import annotations

import json
import os
import pathlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prjax.errors import DataError, UsageError
from prjax.recording import calib as calib_lib
from prjax.recording.camera import Undistorter, distort_points
from prjax.recording.clouds import read_cloud
from prjax.recording.layout import read_frames_txt
from prjax.recording.occlusion import OcclusionFilter, show_through
from prjax.recording.projection import UINT16_MAX, project
from prjax.tools.project import main as project_main

K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])


def _rot(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _T(R=np.eye(3), t=(0, 0, 0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# ---------------------------------------------------------------- the projection's conventions


def test_pixel_convention_nearest_wins_and_counts():
    # hand-placed points in camera coordinates (T = identity): (x, y) = K p / z
    pts = np.array([
        [0.0, 0.0, 2.0],                 # -> (31.5, 23.5): floor(x + 0.5) = (32, 24)
        [-0.02, 0.0, 2.0],                # x = 31.5 - 1.0 = 30.5 exactly -> u = floor(31.0) = 31 (not 30)
        [0.0, 0.0, 1.0],                 # same pixel as the first, nearer: wins
        [0.0, 0.0, -1.0],                # behind
        [0.0, 0.0, 0.05],                # nearer than min_depth 0.1
        [np.nan, 0.0, 3.0],              # NaN
        [10.0, 0.0, 1.0],                # outside the image
        [0.0, 0.0, 300.0],               # 300 m * 256 > 65535: beyond the encoding
    ])
    p = project(pts, np.eye(4), K, 48, 64, depth_scale=256.0, min_depth=0.1)
    assert p.encoded[24, 32] == 256 and p.encoded[24, 31] == 512
    assert np.count_nonzero(p.encoded) == 2
    c = p.counts
    assert (c["points"], c["behind"], c["near"], c["nonfinite"], c["outside"], c["beyond_encoding"]) == (8, 1, 1, 1, 1, 1)
    assert c["hidden_same_pixel"] == 1 and c["pixels"] == 2 and c["in_image"] == 3


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_projection_matches_an_independent_loop(seed):
    """Property: the vectorised z-buffer equals a per-point reference loop written from the stated rules."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    xyz = rng.uniform([-3, -3, -1], [3, 3, 12], (n, 3))
    xyz[rng.random(n) < 0.3, :2] *= 0.05                 # crowd some pixels
    T = _T(_rot(rng.uniform(-0.2, 0.2)), rng.uniform(-0.5, 0.5, 3))
    p = project(xyz, T, K, 48, 64, depth_scale=100.0, min_depth=0.5)
    ref = np.zeros((48, 64))
    for q in xyz:
        c = T[:3, :3] @ q + T[:3, 3]
        if c[2] < 0.5:
            continue
        u, v = np.floor(K[0, 0] * c[0] / c[2] + K[0, 2] + 0.5), np.floor(K[1, 1] * c[1] / c[2] + K[1, 2] + 0.5)
        code = np.round(c[2] * 100.0)
        if 0 <= u < 64 and 0 <= v < 48 and 1 <= code <= UINT16_MAX and (ref[int(v), int(u)] == 0 or c[2] < ref[int(v), int(u)]):
            ref[int(v), int(u)] = c[2]
    np.testing.assert_array_equal(p.encoded, np.round(ref * 100.0).astype(np.uint16))


def test_rigid_transform_checks():
    with pytest.raises(DataError, match="not a rotation"):
        calib_lib.check_rigid(np.diag([2.0, 1, 1, 1]), "T.txt")
    with pytest.raises(DataError, match="16 numbers"):
        calib_lib.check_rigid(np.eye(3), "T.txt")
    with pytest.raises(DataError, match="last row"):
        calib_lib.check_rigid(np.vstack([np.eye(4)[:3], [1, 0, 0, 1]]), "T.txt")
    with pytest.raises(DataError, match="not a rotation"):         # a reflection
        calib_lib.check_rigid(np.diag([1.0, 1, -1, 1]), "T.txt")


# ---------------------------------------------------------------- clouds


def _xyz(n=50, seed=0):
    return np.random.default_rng(seed).uniform(-5, 5, (n, 3)).astype(np.float32)


def test_cloud_formats_round_trip(tmp_path):
    xyz = _xyz()
    np.column_stack([xyz, np.ones(len(xyz), np.float32)]).astype("<f4").tofile(tmp_path / "a.bin")
    np.column_stack([xyz, np.ones((len(xyz), 2), np.float32)]).astype("<f4").tofile(tmp_path / "five.bin")
    np.save(tmp_path / "a.npy", np.column_stack([xyz, np.zeros(len(xyz))]))
    np.savez(tmp_path / "a.npz", points=xyz, other=np.zeros(3))
    import plyfile
    v = np.array([tuple(p) + (7,) for p in xyz], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "u1")])
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], text=False).write(str(tmp_path / "a.ply"))
    from pypcd4 import Encoding, PointCloud
    pc = PointCloud.from_xyzi_points(np.column_stack([xyz, np.ones(len(xyz))]))
    for enc in ("ascii", "binary", "binary_compressed"):
        pc.save(tmp_path / f"{enc}.pcd", encoding=Encoding(enc))
    assert b"DATA binary_compressed" in (tmp_path / "binary_compressed.pcd").read_bytes()[:400]
    import laspy
    las = laspy.create(point_format=0, file_version="1.2")
    las.header.scales = np.array([0.0001] * 3)
    las.header.offsets = np.zeros(3)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(tmp_path / "a.las"))
    las.write(str(tmp_path / "a.laz"))
    for name in ("a.bin", "a.npy", "a.npz", "a.ply", "ascii.pcd", "binary.pcd", "binary_compressed.pcd",
                 "a.las", "a.laz"):
        got = read_cloud(tmp_path / name)
        np.testing.assert_allclose(got, xyz, atol=1e-4 if name.startswith("a.la") else 1e-5, err_msg=name)
    np.testing.assert_allclose(read_cloud(tmp_path / "five.bin", bin_fields=5), xyz, atol=1e-6)


def test_cloud_errors(tmp_path):
    np.zeros(10, "<f4").tofile(tmp_path / "odd.bin")
    with pytest.raises(DataError, match="bin_fields"):
        read_cloud(tmp_path / "odd.bin")
    np.zeros((0, 3), np.float32).tofile(tmp_path / "empty.bin")
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(DataError, match="empty"):
        read_cloud(tmp_path / "empty.bin")
    from pypcd4 import PointCloud
    PointCloud.from_points(np.ones((4, 2)), ("a", "b"), (np.float32, np.float32)).save(tmp_path / "ab.pcd")
    with pytest.raises(DataError, match=r"no field\(s\) x, y, z .*a, b"):
        read_cloud(tmp_path / "ab.pcd")
    (tmp_path / "bad.pcd").write_text("not a pcd")
    with pytest.raises(DataError, match="not a readable PCD"):
        read_cloud(tmp_path / "bad.pcd")
    (tmp_path / "c.xyz").write_text("1 2 3")
    with pytest.raises(DataError, match="unknown point-cloud format"):
        read_cloud(tmp_path / "c.xyz")


def test_missing_reader_hint(tmp_path, monkeypatch):
    import builtins
    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("pypcd4"):
            raise ImportError("No module named 'pypcd4'")
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", fake)
    monkeypatch.delitem(__import__("sys").modules, "pypcd4", raising=False)
    (tmp_path / "a.pcd").write_text("x")
    with pytest.raises(UsageError, match=r"pip install 'prjax\[recording\]'"):
        read_cloud(tmp_path / "a.pcd")


# ---------------------------------------------------------------- calibrations


def test_calibration_formats_agree(tmp_path):
    """The same camera in the four layouts reads the same; KITTI's P column goes into T exactly."""
    Kf = [700.0, 0, 600, 0, 710, 180, 0, 0, 1]
    D = [-0.1, 0.01, 0.001, -0.002, 0.0]
    (tmp_path / "cc.yaml").write_text(
        "image_width: 1200\nimage_height: 360\ncamera_matrix: {rows: 3, cols: 3, data: %s}\n"
        "distortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: %s}\n" % (Kf, D))
    (tmp_path / "flat.yaml").write_text(f"width: 1200\nheight: 360\nK: {Kf}\nD: {D}\ndistortion_model: plumb_bob\n")
    T = _T(_rot(0.1), (0.1, -0.2, 0.3))
    (tmp_path / "rig.json").write_text(json.dumps({"image_width": 1200, "image_height": 360, "camera_matrix": Kf,
                                                   "distortion_model": "plumb_bob", "distortion_coefficients": D,
                                                   "T_cam_lidar": T.reshape(-1).tolist()}))
    rigs = [calib_lib.read_calibration(tmp_path / f) for f in ("cc.yaml", "flat.yaml", "rig.json")]
    for r in rigs:
        np.testing.assert_array_equal(r.camera.K, np.reshape(Kf, (3, 3)))
        assert (r.camera.model, r.camera.width, r.camera.height) == ("plumb_bob", 1200, 360)
    np.testing.assert_allclose(rigs[2].T_cam_lidar, T)
    assert rigs[0].T_cam_lidar is None
    # KITTI object: [u z, v z, z] = P2 R0 Tr x
    P2 = np.array([[700.0, 0, 600, 45.0], [0, 700, 180, 0.2], [0, 0, 1, 0.003]])
    R0, Tr = _rot(0.01), _T(_rot(0.05), (0.1, -0.05, -0.3))[:3]
    (tmp_path / "000007.txt").write_text(
        f"P2: {' '.join(map(str, P2.ravel()))}\nR0_rect: {' '.join(map(str, R0.ravel()))}\n"
        f"Tr_velo_to_cam: {' '.join(map(str, Tr.ravel()))}\n")
    r = calib_lib.read_calibration(tmp_path / "000007.txt")
    x = np.array([3.0, 1.0, 20.0, 1.0])
    kitti = P2 @ _T(R0) @ np.vstack([Tr, [0, 0, 0, 1]]) @ x
    ours = r.camera.K @ (r.T_cam_lidar @ x)[:3]
    np.testing.assert_allclose(ours, kitti, rtol=1e-12)
    with pytest.raises(DataError, match="plumb_bob takes 4, 5 or 8"):
        calib_lib.check_camera(calib_lib.Camera(K=np.reshape(Kf, (3, 3)), model="plumb_bob", D=np.ones(6)), "c")
    with pytest.raises(DataError, match="unknown distortion_model"):
        calib_lib.check_camera(calib_lib.Camera(K=np.reshape(Kf, (3, 3)), model="kb8", D=np.ones(4)), "c")


def test_kitti_raw_calibration(tmp_path):
    P = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.216], [0, 0, 1, 0.0027]])
    Rr, R, t = _rot(0.01), _rot(-0.03), np.array([-0.004, -0.076, -0.27])
    (tmp_path / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n"
        f"R_rect_00: {' '.join(map(str, Rr.ravel()))}\nP_rect_02: {' '.join(map(str, P.ravel()))}\n")
    (tmp_path / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {' '.join(map(str, R.ravel()))}\nT: {' '.join(map(str, t))}\n")
    r = calib_lib.read_calibration(tmp_path)
    x = np.array([10.0, 2.0, -1.0, 1.0])
    np.testing.assert_allclose(r.camera.K @ (r.T_cam_lidar @ x)[:3], P @ _T(Rr) @ _T(R, t) @ x, rtol=1e-12)
    assert (r.camera.width, r.camera.height) == (1242, 375)
    with pytest.raises(DataError, match="P_rect_03"):
        calib_lib.read_calibration(tmp_path, cam="03")


def test_transforms_per_frame_and_inverse(tmp_path):
    Ts = [_T(_rot(a), (a, 0, 0)) for a in (0.0, 0.1, 0.2)]
    (tmp_path / "T.txt").write_text("\n".join(" ".join(map(str, T.ravel())) for T in Ts))
    got = calib_lib.read_transforms(tmp_path / "T.txt", ["a", "b", "c"], invert=True)
    for s, T in zip("abc", Ts):
        np.testing.assert_allclose(got[s] @ T, np.eye(4), atol=1e-12)
    with pytest.raises(DataError, match="one line of 16 per cloud file"):
        calib_lib.read_transforms(tmp_path / "T.txt", ["a", "b"])


# ---------------------------------------------------------------- lens models


@pytest.mark.parametrize("model,D", [("plumb_bob", [-0.2, 0.05, 0.001, -0.001, 0.0]),
                                     ("fisheye", [-0.05, -0.07, 0.09, -0.05])])
def test_undistortion_puts_points_where_the_pinhole_projects_them(model, D):
    """A dot drawn where the lens images a 3-D point lands, after undistortion, at the pinhole projection."""
    cam = calib_lib.check_camera(calib_lib.Camera(K=np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]]),
                                                  model=model, D=np.array(D)), "cam")
    pts = np.array([[-0.3, -0.2, 1.0], [0.25, 0.15, 1.0], [0.0, 0.0, 1.0], [0.3, -0.25, 1.0]])
    raw = np.zeros((240, 320), np.float32)
    for (x, y) in distort_points(cam, pts):
        cv2.circle(raw, (int(round(x * 16)), int(round(y * 16))), 3 * 16, 1.0, -1, shift=4)
    und = Undistorter(cam, 320, 240, cam.K)(raw)
    pin = pts @ cam.K.T
    pin = pin[:, :2] / pin[:, 2:]
    for (u, v) in pin:
        win = und[int(v) - 8:int(v) + 9, int(u) - 8:int(u) + 9]
        yy, xx = np.mgrid[int(v) - 8:int(v) + 9, int(u) - 8:int(u) + 9]
        c = np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()
        assert np.hypot(*(c - [u, v])) < 0.6


# ---------------------------------------------------------------- the show-through filter


def test_show_through_removes_points_inside_a_near_object_only():
    d = np.zeros((60, 60), np.float32)
    d[20:40:4, 10:50:2] = 5.0               # a near object's scan points
    d[28, 30] = 30.0                        # background showing through, inside the object
    d[8, 30] = 30.0                         # background above the object: visible
    d[28, 4] = 30.0                         # background beside it: visible
    d[50:60:4, 10:50:2] = 30.0              # background below
    hidden = show_through(d, OcclusionFilter(12, 2, 0.2))
    assert hidden[28, 30] and hidden.sum() == 1
    assert not show_through(d, OcclusionFilter(1, 0, 0.2)).any()      # a window that cannot reach the object
    with pytest.raises(UsageError):
        OcclusionFilter(0, 2, 0.2)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(1, 9), st.integers(0, 3), st.floats(0.05, 0.5))
def test_show_through_matches_a_reference_loop(seed, along, across, margin):
    """Property: the erosions equal the rule written out per point (nearer on both sides, within the window)."""
    rng = np.random.default_rng(seed)
    d = np.where(rng.random((40, 50)) < 0.2, rng.uniform(1, 50, (40, 50)), 0).astype(np.float32)
    f = OcclusionFilter(along, across, margin)
    D = np.where(d > 0, d, np.inf)

    def low(r0, r1, c0, c1):
        w = D[max(r0, 0):r1, max(c0, 0):c1]
        return w.min() if w.size else np.inf
    ref = np.zeros(d.shape, bool)
    for v, u in zip(*np.nonzero(d)):
        lim = d[v, u] * np.float32(1 - margin)
        a, c = along, across
        ref[v, u] = (low(v - a, v, u - c, u + c + 1) < lim and low(v + 1, v + a + 1, u - c, u + c + 1) < lim) or \
                    (low(v - c, v + c + 1, u - a, u) < lim and low(v - c, v + c + 1, u + 1, u + a + 1) < lim)
    np.testing.assert_array_equal(show_through(d, f), ref)


# ---------------------------------------------------------------- the command


def _scene(tmp_path, n=2):
    """A tiny rig: a wall at 8 m and a box at 3 m, seen by a LiDAR 0.5 m above the camera."""
    (tmp_path / "img").mkdir()
    (tmp_path / "pc").mkdir()
    yy, xx = np.mgrid[-2:2:0.02, -3:3:0.02]
    wall = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, 8.0)])
    for i in range(n):
        cv2.imwrite(str(tmp_path / "img" / f"{i:04d}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
        lidar = wall - [0, -0.5, 0]                 # LiDAR frame: camera frame shifted up by 0.5 m
        np.save(tmp_path / "pc" / f"{i:04d}.npy", lidar)
    T = _T(np.eye(3), (0, -0.5, 0))
    (tmp_path / "T.txt").write_text(" ".join(map(str, T.ravel())))
    (tmp_path / "cam.yaml").write_text(f"width: 64\nheight: 48\nK: {K.ravel().tolist()}\nD: []\n"
                                       f"distortion_model: none\n")
    return tmp_path


def _run(tmp_path, *extra):
    return project_main(["--images", str(tmp_path / "img"), "--clouds", str(tmp_path / "pc"), "--calib",
                         str(tmp_path / "cam.yaml"), "--T_cam_lidar", str(tmp_path / "T.txt"), "--quiet", *extra])


def test_command_writes_the_folder_layout(tmp_path, capsys):
    s = _scene(tmp_path)
    assert _run(s, "--out", str(s / "out")) == 0
    out = s / "out"
    rows = read_frames_txt(out / "frames.txt")
    assert [r["name"] for r in rows] == ["0000", "0001"]
    sp = cv2.imread(str(out / "sparse" / "0000.png"), cv2.IMREAD_UNCHANGED)
    assert sp.dtype == np.uint16 and set(np.unique(sp)) == {8 * 256}       # the wall at 8 m fills the image
    assert int(rows[0]["pixels"]) == np.count_nonzero(sp)
    np.testing.assert_allclose(np.loadtxt(out / "K.txt").reshape(3, 3), K)
    from prjax.data.folder import FolderDataset        # the layout prjax reads
    assert FolderDataset is not None
    # a second run into the same folder is refused, then replaces with --overwrite
    assert _run(s, "--out", str(out)) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert _run(s, "--out", str(out), "--overwrite") == 0
    # never among the inputs
    assert _run(s, "--out", str(s / "img" / "o")) == 2
    assert "never writes among its inputs" in capsys.readouterr().err


def test_command_errors_name_the_fix(tmp_path, capsys):
    s = _scene(tmp_path)
    T = _T(np.eye(3), (0, 0, 20.0))                         # pushes every point behind the camera
    (s / "T.txt").write_text(" ".join(map(str, np.linalg.inv(T).ravel())))
    assert _run(s, "--out", str(s / "o1")) == 2
    err = capsys.readouterr().err
    assert "no point in front" in err and err.count("\n") == 1
    (s / "cam.yaml").write_text(f"width: 640\nheight: 480\nK: {K.ravel().tolist()}\nD: []\ndistortion_model: none\n")
    (s / "T.txt").write_text(" ".join(map(str, np.eye(4).ravel())))
    assert _run(s, "--out", str(s / "o2")) == 2
    assert "is 64x48 but the calibration" in capsys.readouterr().err
    (s / "T.txt").write_text(" ".join(map(str, np.diag([1.0, 2, 1, 1]).ravel())))
    assert _run(s, "--out", str(s / "o3")) == 2
    assert "not a rotation" in capsys.readouterr().err
    assert not (s / "o1").exists() or not any((s / "o1" / "sparse").iterdir())


def test_inverse_transform_hint(tmp_path, capsys):
    """A camera-to-LiDAR transform given as LiDAR-to-camera: the error says the inverse would work."""
    s = _scene(tmp_path, n=1)
    T = _T(_rot(np.pi / 2) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), (0.3, 0.1, 0.2))
    xyz = np.load(s / "pc" / "0000.npy")
    np.save(s / "pc" / "0000.npy", (xyz - T[:3, 3]) @ T[:3, :3])     # the cloud in a rotated LiDAR frame
    (s / "T.txt").write_text(" ".join(map(str, np.linalg.inv(T).ravel())))
    assert _run(s, "--out", str(s / "o")) == 2
    assert "inverse transform" in capsys.readouterr().err
    assert _run(s, "--out", str(s / "o"), "--invert_T", "--overwrite") == 0


# ---------------------------------------------------------------- real recordings (../shared/realdata)


def test_kitti_object_scans_reproduce_velodyne_raw(realdata, tmp_path):
    lf = realdata / "kitti" / "lidar_frames"
    assert project_main(["--images", str(lf / "image"), "--clouds", str(lf / "velodyne"), "--calib", str(lf / "calib"),
                         "--out", str(tmp_path / "o"), "--quiet"]) == 0
    for ref in sorted((lf / "velodyne_raw").glob("*.png")):
        got = cv2.imread(str(tmp_path / "o" / "sparse" / ref.name), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(got, cv2.imread(str(ref), cv2.IMREAD_UNCHANGED), err_msg=ref.name)
        K = np.loadtxt(tmp_path / "o" / "intrinsics" / f"{ref.stem}.txt")
        np.testing.assert_allclose(K, np.loadtxt(lf / "intrinsics" / f"{ref.stem}.txt"), rtol=1e-9)
        assert open(tmp_path / "o" / "rgb" / ref.name, "rb").read() == open(lf / "image" / ref.name, "rb").read() \
            or np.array_equal(cv2.imread(str(tmp_path / "o" / "rgb" / ref.name)), cv2.imread(str(lf / "image" / ref.name)))


def test_fisheye_rig_board_points_land_on_the_chessboard(realdata, tmp_path):
    """acfr_vlp16: the board's own points, projected with the undistorted pinhole, lie on the chessboard that
    OpenCV finds in the undistorted image (all three frames)."""
    a = realdata / "acfr_vlp16"
    (tmp_path / "pcd").mkdir()
    for n in (1, 2, 3):
        os.symlink(a / "pcd" / f"pose{n}_target.pcd", tmp_path / "pcd" / f"pose{n}.pcd")
    assert project_main(["--images", str(a / "images"), "--clouds", str(tmp_path / "pcd"), "--calib",
                         str(a / "camera_info.yaml"), "--T_cam_lidar", str(a / "T_cam_lidar.txt"),
                         "--out", str(tmp_path / "o"), "--quiet"]) == 0
    for n in (1, 2, 3):
        gray = cv2.cvtColor(cv2.imread(str(tmp_path / "o" / "rgb" / f"pose{n}.png")), cv2.COLOR_BGR2GRAY)
        found, corners = cv2.findChessboardCorners(gray, (7, 5))
        assert found, f"pose{n}: no chessboard in the undistorted image"
        c = corners.reshape(-1, 2)
        square = float(np.median(np.linalg.norm(np.diff(c.reshape(5, 7, 2), axis=1), axis=2)))
        hull = cv2.convexHull(c.astype(np.float32))
        v, u = np.nonzero(cv2.imread(str(tmp_path / "o" / "sparse" / f"pose{n}.png"), cv2.IMREAD_UNCHANGED))
        dist = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), True) for x, y in zip(u, v)])
        assert len(u) > 1000
        assert np.mean(dist > -1.5 * square) > 0.95        # the board reaches about a square past its inner corners
        assert np.hypot(u.mean() - c[:, 0].mean(), v.mean() - c[:, 1].mean()) < 0.5 * square


def test_pandaset_raw_sweeps_reproduce_sparse(realdata, tmp_path):
    """World-frame sweeps with per-frame camera poses (--T_cam_lidar one line per cloud, --invert_T) reproduce
    pandaset/sparse up to the tie pixels MANIFEST.md describes."""
    raw, ps = realdata / "pandaset_raw", realdata / "pandaset"
    (tmp_path / "img").mkdir()
    frames = range(0, 6)
    for i in frames:
        os.symlink(ps / "rgb" / f"{i:05d}.png", tmp_path / "img" / f"{2 * i:05d}.png")
    Kl = np.loadtxt(raw / "K.txt").reshape(-1)
    (tmp_path / "cam.yaml").write_text(f"width: 960\nheight: 540\nK: {Kl.tolist()}\nD: []\ndistortion_model: none\n")
    assert project_main(["--images", str(tmp_path / "img"), "--clouds", str(raw / "sweeps"), "--calib",
                         str(tmp_path / "cam.yaml"), "--T_cam_lidar", str(raw / "camera_to_world.txt"), "--invert_T",
                         "--depth_scale", "1000", "--out", str(tmp_path / "o"), "--quiet"]) == 0
    for i in frames:
        got = cv2.imread(str(tmp_path / "o" / "sparse" / f"{2 * i:05d}.png"), cv2.IMREAD_UNCHANGED)
        ref = cv2.imread(str(ps / "sparse" / f"{i:05d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.count_nonzero(got != ref) <= 15, i                       # of ~11,900 points
        assert abs(np.count_nonzero(got) - np.count_nonzero(ref)) <= 3


@pytest.mark.parametrize("version", ["ros1", "sqlite3", "mcap"])
def test_bag_route_gives_the_folder_route_maps(realdata, tmp_path, version):
    """A ROS 1 / ROS 2 bag written from the KITTI frames of one calibration (000001, 000002) projects to the same
    maps and images as the folder route (topics, camera_info and /tf_static found by type)."""
    pytest.importorskip("rosbags")
    from bag_fixtures import bag_path, kitti_frames, write_kitti_bag
    lf = realdata / "kitti" / "lidar_frames"
    frames = [f for f in kitti_frames(lf) if f.name in ("000001", "000002")]
    bag = write_kitti_bag(frames, bag_path(tmp_path, "kitti", version), version)
    assert project_main(["--bag", str(bag), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    rows = read_frames_txt(tmp_path / "b" / "frames.txt")
    assert len(rows) == 2 and all(abs(float(r["dt_s"])) <= 0.05 for r in rows)
    for row, f in zip(rows, frames):
        ref = cv2.imread(str(lf / "velodyne_raw" / f"{f.name}.png"), cv2.IMREAD_UNCHANGED)
        got = cv2.imread(str(tmp_path / "b" / "sparse" / f"{row['name']}.png"), cv2.IMREAD_UNCHANGED)
        assert np.count_nonzero(got != ref) <= 2, f.name          # a tf chain's last-bit rounding may flip a tie
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "b" / "rgb" / f"{row['name']}.png")),
                                      cv2.imread(str(f.image)))
