"""prjax.recording.accumulate / poses and prjax.accumulate: a frame's target from its window's sweeps."""
from __future__ import annotations

import numpy as np
import pytest

from prjax.errors import DataError, UsageError
from prjax.recording.accumulate import AccumulateSettings, accumulate_maps, confirmations
from prjax.recording.layout import read_frames_txt
from prjax.recording.poses import lidar_to_world, oxts_pose, read_tum
from prjax.tools.accumulate import main as accumulate_main

K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


def test_confirmation_and_moving_filter_by_hand():
    a = np.zeros((8, 8), np.float32)
    b, c = a.copy(), a.copy()
    a[2, 2], b[2, 3], c[5, 5] = 10.0, 10.1, 10.0     # b confirms a (neighbour, 1 %); c is alone
    b[6, 6] = 4.0                                     # only in b
    conf = confirmations([a, b, c], 0.03)
    assert conf[0][2, 2] == 1 and conf[1][2, 3] == 1 and conf[2][5, 5] == 0 and conf[1][6, 6] == 0
    acc = accumulate_maps([a, b, c], own=2, settings=AccumulateSettings(1, 1, 0.03, None), depth_scale=256.0)
    # the own sweep (c) is kept unconfirmed; a and b's shared point survive; b's lone point does not
    assert acc.depth[5, 5] == 10.0 and acc.depth[2, 2] == 10.0 and acc.depth[2, 3] == pytest.approx(10.1)
    assert acc.depth[6, 6] == 0 and acc.counts["moving_removed"] == 1
    assert acc.source[2, 2] == -2 and acc.source[5, 5] == 0
    none = accumulate_maps([a, b, c], own=2, settings=AccumulateSettings(1, 0, 0.03, None), depth_scale=256.0)
    assert none.depth[6, 6] == 4.0 and none.counts["pixels"] == 4


def test_nearest_wins_across_sweeps():
    a = np.zeros((4, 4), np.float32)
    b = a.copy()
    a[1, 1], b[1, 1] = 9.0, 5.0
    acc = accumulate_maps([a, b], own=0, settings=AccumulateSettings(1, 0, 0.03, None), depth_scale=1000.0)
    assert acc.encoded[1, 1] == 5000 and acc.source[1, 1] == 1


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_tum_interpolation_by_hand(tmp_path):
    from scipy.spatial.transform import Rotation
    q0, q1 = Rotation.from_matrix(np.eye(3)).as_quat(), Rotation.from_matrix(_rz(0.4)).as_quat()
    (tmp_path / "traj.txt").write_text(f"# t tx ty tz qx qy qz qw\n0.0 0 0 0 {' '.join(map(str, q0))}\n"
                                       f"1.0 2 4 -2 {' '.join(map(str, q1))}\n")
    P = read_tum(tmp_path / "traj.txt", np.array([0.25, 0.5]))
    np.testing.assert_allclose(P[0, :3, 3], [0.5, 1.0, -0.5])
    np.testing.assert_allclose(P[1, :3, :3], _rz(0.2), atol=1e-12)
    with pytest.raises(DataError, match="outside it"):
        read_tum(tmp_path / "traj.txt", np.array([1.5]))


def test_oxts_devkit_formula():
    # one record at lat 49 deg: tx = s r lon, ty = s r ln(tan((90 + lat) pi / 360)), s = cos(lat)
    v = np.array([49.0, 8.4, 110.0, 0.0, 0.0, np.pi / 2])
    P = oxts_pose(v, np.cos(np.radians(49.0)))
    s = np.cos(np.radians(49.0))
    assert P[0, 3] == pytest.approx(s * 6378137.0 * np.radians(8.4))
    assert P[1, 3] == pytest.approx(s * 6378137.0 * np.log(np.tan(np.radians(139.0) / 2)))
    np.testing.assert_allclose(P[:3, :3], _rz(np.pi / 2), atol=1e-12)


def test_camera_poses_become_lidar_poses(tmp_path):
    C = np.eye(4)
    C[:3, 3] = (1, 2, 3)
    T = np.eye(4)
    T[:3, 3] = (0, -0.5, 0)
    (tmp_path / "c2w.txt").write_text(" ".join(map(str, C.ravel())))
    L = lidar_to_world(["a"], tmp_path / "c2w.txt", "matrix", "camera", {"a": T})
    np.testing.assert_allclose(L["a"], C @ T)
    with pytest.raises(UsageError, match="--timestamps"):
        lidar_to_world(["a"], tmp_path / "c2w.txt", "tum")


def _drive(tmp_path, n=5):
    """A LiDAR (= camera) moving 0.5 m forward per frame towards a static wall at z = 10 m (world), and a box
    that moves 1 m sideways per frame: the wall must accumulate, the box must not."""
    import cv2
    for d in ("img", "pc"):
        (tmp_path / d).mkdir()
    yy, xx = np.mgrid[-3:3:0.6, -4:4:0.6]               # a sparse scan of the wall, shifted each frame
    poses = []
    for t in range(n):
        origin = np.array([0.0, 0.0, 0.5 * t])
        wall = np.column_stack([xx.ravel() + 0.2 * t, yy.ravel() + 0.1 * t, np.full(xx.size, 10.0)])
        by, bx = np.mgrid[-0.5:0.5:0.1, -0.5:0.5:0.1]
        box = np.column_stack([bx.ravel() + (t - 2) * 1.0, by.ravel(), np.full(bx.size, 6.0)])
        np.save(tmp_path / "pc" / f"{t:03d}.npy", np.vstack([wall, box]) - origin)   # LiDAR frame
        cv2.imwrite(str(tmp_path / "img" / f"{t:03d}.png"), np.zeros((48, 64, 3), np.uint8))
        P = np.eye(4)
        P[:3, 3] = origin
        poses.append(" ".join(map(str, P.ravel())))
    (tmp_path / "poses.txt").write_text("\n".join(poses))
    (tmp_path / "cam.yaml").write_text(f"width: 64\nheight: 48\nK: {K.ravel().tolist()}\nD: []\n"
                                       f"distortion_model: none\nT_cam_lidar: {np.eye(4).ravel().tolist()}\n")
    return tmp_path


def test_accumulate_command_on_a_drive(tmp_path):
    import cv2
    s = _drive(tmp_path)
    args = ["--images", str(s / "img"), "--clouds", str(s / "pc"), "--calib", str(s / "cam.yaml"),
            "--poses", str(s / "poses.txt"), "--window", "2", "--quiet"]
    assert accumulate_main(args + ["--out", str(s / "o"), "--target_occlusion_filter", "off"]) == 0
    assert accumulate_main(args + ["--out", str(s / "raw"), "--min_confirm", "0", "--target_occlusion_filter", "off"]) == 0
    assert [r["name"] for r in read_frames_txt(s / "o" / "frames.txt")] == [f"{t:03d}" for t in range(5)]
    gt = cv2.imread(str(s / "o" / "gt" / "002.png"), cv2.IMREAD_UNCHANGED) / 256.0
    raw = cv2.imread(str(s / "raw" / "gt" / "002.png"), cv2.IMREAD_UNCHANGED) / 256.0
    sp = cv2.imread(str(s / "o" / "sparse" / "002.png"), cv2.IMREAD_UNCHANGED) / 256.0
    # frame 2's camera is at z = 1: the wall at depth 9 m, the box (own sweep, centred) at 5 m
    wall_own = np.count_nonzero(np.isclose(sp, 9.0, atol=0.01))
    assert np.count_nonzero(np.isclose(gt, 9.0, atol=0.01)) > 2 * wall_own          # the wall accumulates
    box = lambda d: np.count_nonzero((d > 4.0) & (d < 6.5))
    # the box's points of other sweeps land beside it, unconfirmed: only its own sweep's remain
    assert box(raw) > box(sp) and box(gt) == box(sp)

