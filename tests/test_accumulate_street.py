"""Accumulated targets where the truth is known: a small synthetic drive (prjax/data/drive.py) with one oncoming
car, accumulated with prjax.recording.accumulate and compared to the centre frame's depth render."""
import numpy as np
import pytest

from prjax.data import drive as drive_lib
from prjax.data import street, synthetic
from prjax.recording.accumulate import AccumulateSettings, accumulate_maps, sweep_map
from prjax.recording.occlusion import OcclusionFilter

H, W, K_WIN = 96, 160, 3
K = np.array([[120.0, 0, W / 2], [0, 120.0, 30.0], [0, 0, 1]], np.float64)
LIDAR = street.Lidar(tuple(np.arange(10.0, -25.0, -0.5)), 0.5, ((0.0, 0.0),) * 3)
MOUNT = (0.0, -0.1, -0.27)


def _grey(c):
    return synthetic.Material([c, c, c], [c, c, c], "solid", 1.0, 0.0, np.zeros((32, 32), np.float32))


def _drive(car_speed: float) -> drive_lib.Drive:
    """Ground, a wall 40 m ahead, posts beside the road, a car 15 m ahead in the oncoming lane (index 8, 9)."""
    noise = np.zeros((32, 32), np.float32)
    prims = [synthetic.Ground(0.0, 8.0, 2.0, np.random.default_rng(0), noise),
             synthetic.Box([0.0, 5.0, 40.5], [30.0, 5.0, 0.5], 0.0, _grey(0.7))]
    prims += [synthetic.Box([s * 4.5, 2.0, z], [0.2, 2.0, 0.2], 0.0, _grey(0.5)) for s in (-1, 1)
              for z in (8.0, 14.0, 20.0)]
    car = synthetic.car(np.random.default_rng(1), noise, -2.2, 15.0)
    for box in car:
        box.lidar_return = 1.0                       # every pulse returns: the counts do not hang on chance
    origin, R = synthetic._camera(None, [0.0, 1.6, 0.0], 0.0, 0.0, 0.0)
    scene = dict(prims=prims + car, origin=origin, R=R, light=None, sun=np.array([0.0, 1.0, 0.0]), ambient=0.5,
                 sky=True, fog=0.0)
    return drive_lib.Drive(scene, [drive_lib.Mover((8, 9), (0.0, 0.0, car_speed))], (0.0, 0.0, 10.0), 0.1)


def _maps(drive):
    """The sweeps of frames -3..3 in the centre camera, and per sweep its pixels whose point is on the car."""
    rng = np.random.default_rng(0)
    T = np.linalg.inv(drive.camera_to_world(0))
    maps, on_car = [], []
    for t in range(-K_WIN, K_WIN + 1):
        pts = drive_lib.sweep(drive, t, K, H, W, LIDAR, MOUNT, rng)
        maps.append(sweep_map(pts.world, T, K, H, W, depth_scale=256.0, min_depth=0.1))
        car = sweep_map(pts.world[pts.prim >= 8], T, K, H, W, depth_scale=256.0, min_depth=0.1)
        on_car.append((car > 0) & (car == maps[-1]))
    _, truth = synthetic.render(drive.scene_at(0), K.astype(np.float32), H, W, rng)
    return maps, on_car, truth


@pytest.fixture(scope="module")
def moving():
    return _maps(_drive(-10.0))


def _errors(target, truth):
    """|target - render| on the pixels both have."""
    both = (target > 0) & (truth > 0)
    return np.abs(target[both] - truth[both])


def test_the_drive_moves_the_camera_and_the_car_and_nothing_else():
    d = _drive(-10.0)
    s = d.scene_at(2)                                               # 0.2 s later
    np.testing.assert_allclose(s["origin"], d.scene["origin"] + [0.0, 0.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(s["prims"][8].c, d.scene["prims"][8].c + [0.0, 0.0, -2.0], atol=1e-6)
    assert s["prims"][1] is d.scene["prims"][1] and d.scene["prims"][8].c[2] == pytest.approx(15.0)


def test_the_moving_filter_removes_most_of_the_moving_cars_points_of_other_sweeps(moving):
    maps, on_car, _ = moving
    own = K_WIN
    others = sum(int(c.sum()) for j, c in enumerate(on_car) if j != own)
    assert others > 100                                             # the car is in every sweep
    acc = accumulate_maps(maps, own, AccumulateSettings(K_WIN, min_confirm=2, occlusion=None), 256.0)
    kept = sum(int(((acc.source == j - own) & c).sum()) for j, c in enumerate(on_car) if j != own)
    assert kept < 0.2 * others
    mine = maps[own] > 0                                            # the frame's own sweep is never removed:
    assert np.all((acc.depth[mine] > 0) & (acc.depth[mine] <= maps[own][mine]))   # a nearer point may win


def test_both_filters_bring_the_target_closer_to_the_render(moving):
    maps, _, truth = moving
    raw = accumulate_maps(maps, K_WIN, AccumulateSettings(K_WIN, min_confirm=0, occlusion=None), 256.0)
    both = accumulate_maps(maps, K_WIN, AccumulateSettings(K_WIN, min_confirm=2, occlusion=OcclusionFilter()), 256.0)
    e_raw, e_both = _errors(raw.depth, truth), _errors(both.depth, truth)
    assert e_both.mean() < 0.8 * e_raw.mean()
    assert np.mean(e_both > 1.0) < 0.5 * np.mean(e_raw > 1.0)       # the car's trail and the show-through
    assert np.count_nonzero(both.depth) > 1.2 * np.count_nonzero(maps[K_WIN])   # still denser than one sweep


def test_a_parked_car_is_confirmed_by_the_other_sweeps():
    """The same drive with the car standing still: the moving filter keeps nearly all of its points."""
    maps, on_car, truth = _maps(_drive(0.0))
    own = K_WIN
    acc = accumulate_maps(maps, own, AccumulateSettings(K_WIN, min_confirm=2, occlusion=None), 256.0)
    raw = accumulate_maps(maps, own, AccumulateSettings(K_WIN, min_confirm=0, occlusion=None), 256.0)
    car_raw = sum(int(((raw.source == j - own) & c).sum()) for j, c in enumerate(on_car) if j != own)
    car_kept = sum(int(((acc.source == j - own) & c).sum()) for j, c in enumerate(on_car) if j != own)
    assert car_raw > 100 and car_kept > 0.8 * car_raw
    e = _errors(raw.depth, truth)                                   # a static world accumulates onto the render:
    assert np.median(e) < 0.05 and np.mean(e > 1.0) < 0.05          # 2 cm noise; some show-through from afar
