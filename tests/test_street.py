"""The synthetic street world (prjax/data/street.py): rigs, LiDAR scans from the LiDAR's own mount, returns."""
import numpy as np
import pytest

from prjax.data import street, synthetic
from prjax.data.pipeline import make_dataset
from prjax.config import base_config

H, W = 96, 160


def _grey(c=0.6):
    return synthetic.Material([c, c, c], [c, c, c], "solid", 1.0, 0.0, np.zeros((32, 32), np.float32))


def _scene(prims):
    """A level camera 1.6 m above the world origin, looking along +z, in front of ``prims``."""
    origin, R = synthetic._camera(None, [0.0, 1.6, 0.0], 0.0, 0.0, 0.0)
    return dict(prims=prims, origin=origin, R=R, light=None, sun=np.array([0.0, 1.0, 0.0]), ambient=0.5,
                sky=True, fog=0.0)


def _K():
    return np.array([[120.0, 0, W / 2], [0, 120.0, H / 2], [0, 0, 1]], np.float32)


def _lidar(mount):
    """A test LiDAR: beams every 0.5 deg over +-25 deg, 1 deg azimuth steps (2 pixels, as KITTI's 0.17 deg at
    fx 721), a fixed mount."""
    return street.Lidar(tuple(np.arange(25.0, -25.0, -0.5)), 1.0, tuple((m, m) for m in mount))


def _wall_and_post():
    wall = synthetic.Box([0.0, 1.6, 30.0], [40.0, 10.0, 0.5], 0.0, _grey())        # far wall, 29.5 m
    post = synthetic.Box([0.0, 1.6, 6.0], [0.4, 10.0, 0.4], 0.0, _grey(0.8))       # near post, 5.6 m
    return [wall, post]


def _render_and_scan(prims, mount, seed=0):
    sc = _scene(prims)
    rgb, depth = synthetic.render(sc, _K(), H, W, np.random.default_rng(seed))
    sparse = street.scan(sc, _K(), H, W, "kitti", np.random.default_rng(seed), lidar=_lidar(mount))
    return depth, sparse


def test_scan_from_the_camera_centre_agrees_with_the_render():
    depth, sparse = _render_and_scan(_wall_and_post(), (0.0, 0.0, 0.0))
    pts = sparse > 0
    assert pts.sum() > 500
    assert np.mean(depth[pts] > 0) > 0.98                   # a point at the wall's top edge may see the sky
    both = pts & (depth > 0)
    err = np.abs(sparse[both] - depth[both])
    # a point projects to the pixel nearest it: at the post's edges its pixel may see the wall behind
    assert np.median(err) < 0.05 and np.mean(err < 0.2) > 0.97


def test_a_lidar_beside_the_camera_shows_far_points_through_near_edges():
    """Mounted 0.8 m to the side, the LiDAR sees wall behind the post's edge that the camera does not: those
    points land on post pixels with the wall's depth (what real projected scans have), none from the centre."""
    depth, sparse = _render_and_scan(_wall_and_post(), (0.8, 0.0, 0.0))
    _, centred = _render_and_scan(_wall_and_post(), (0.0, 0.0, 0.0))
    post = (depth > 0) & (depth < 10)
    through = post & (sparse > depth + 10)
    assert through.sum() >= 5
    assert (post & (centred > depth + 10)).sum() <= 2          # at most a pixel-rounding edge point


def test_no_returns_from_the_sky_from_glass_or_beyond_80_m():
    glass = synthetic.Box([0.0, 1.6, 8.0], [1.5, 1.0, 0.3], 0.0, _grey())
    glass.lidar_return = 0.0
    far = synthetic.Box([0.0, 1.6, 95.0], [200.0, 3.0, 1.0], 0.0, _grey())          # a wall at 94 m
    depth, sparse = _render_and_scan([glass, far], (0.0, -0.1, -0.3))
    assert not np.any(sparse[depth == 0] > 0)                                      # sky and beyond 80 m
    assert not np.any(sparse > 0)                                                  # the glass returns nothing


def test_dark_paint_returns_fewer_points():
    cars = [synthetic.car(np.random.default_rng(k), np.zeros((32, 32), np.float32), 0.0, 8.0) for k in range(40)]
    share = np.array([c[0].lidar_return for c in cars])
    lum = np.array([float(c[0].material.c1 @ np.array([0.299, 0.587, 0.114])) for c in cars])
    order = np.argsort(lum)
    assert np.all(np.diff(share[order]) >= 0) and share[lum < 0.3].mean() < 0.9 * share[lum > 0.5].mean()
    assert share.min() >= 0.15 and all(c[1].lidar_return < 0.2 for c in cars)      # glass cabins


def test_beam_layouts():
    p = street.pandar64_elevations()
    assert p.size == 64 and np.all(np.diff(p) < 0) and p[0] == 15.0 and p[-1] == -25.0
    fine = p[(p <= 2.0) & (p >= -6.0)]
    assert fine.size >= 48 and np.allclose(np.diff(fine[1:]), -1 / 6, atol=0.01)
    for lidar in street.LIDARS.values():
        assert len(lidar.elevations) == 64


@pytest.mark.parametrize("camera", ["kitti", "pandaset"])
def test_windows_are_deterministic_and_move_every_epoch(camera):
    ds = street.StreetDataset(4, 64, 128, seed=3, cameras=(camera,))
    a, b, c = ds.get(1, 0), ds.get(1, 0), ds.get(1, 1)
    for k in ("rgb", "sparse", "gt", "K"):
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["K"], c["K"])                   # another window of the same street
    assert a["sparse"].shape == (64, 128, 1) and (a["sparse"] > 0).any()
    val = street.StreetDataset(4, 64, 128, seed=3, split="val", cameras=(camera,))
    Hf, Wf = street.CAMERAS[camera].size
    K = street.CAMERAS[camera].K
    np.testing.assert_allclose(val.get(1)["K"][:2, 2], [K[0, 2] - (Wf - 128) // 2, K[1, 2] - (Hf - 64)], atol=1e-4)


def test_street_cameras_config():
    c = base_config()
    c.data.scene, c.data.street_cameras, c.data.height, c.data.width, c.data.sparse = "outdoor", ("pandaset",), 64, 96, "lidar"
    c.data.train_size, c.data.val_size = 2, 2
    ds = make_dataset(c.data, "train", 0)
    assert isinstance(ds, street.StreetDataset) and ds.get(0)["name"].startswith("street/pandaset/train")
    with pytest.raises(ValueError, match="does not fit"):
        street.StreetDataset(2, 600, 96, cameras=("pandaset",))


def test_scan_is_the_z_buffered_projection_of_lidar_points():
    """``scan`` projects :func:`street.lidar_points`' camera points (its output was checked bit for bit against
    the code before the split on 12 windows of both rigs); the world points are the same points moved by the
    camera's pose, each with the primitive it hit; an independent projection of the world points gives the map."""
    from prjax.recording.projection import project

    sc, mount = _scene(_wall_and_post()), (0.3, -0.1, -0.2)
    sparse = street.scan(sc, _K(), H, W, "kitti", np.random.default_rng(3), lidar=_lidar(mount))
    rng = np.random.default_rng(3)
    lid = _lidar(mount)
    m = np.array([rng.uniform(lo, hi) for lo, hi in lid.mount])
    pts = street.lidar_points(sc, _K(), H, W, lid, m, rng)
    np.testing.assert_allclose(pts.world, sc["origin"] + pts.camera @ sc["R"].T, atol=1e-4)
    post_z = pts.world[pts.prim == 1, 2]                          # the post's faces, 5.6-6.4 m ahead
    assert post_z.size > 50 and post_z.min() > 5.5 and post_z.max() < 6.5
    assert np.all(pts.world[pts.prim == 0, 2] > 29.4)              # the wall's front face at 29.5 m
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = sc["R"].T, -sc["R"].T @ sc["origin"]    # world -> camera
    ref = project(pts.world, T, _K(), H, W, depth_scale=1000.0, min_depth=0.5).depth
    assert np.array_equal(ref > 0, sparse > 0)
    np.testing.assert_allclose(ref, sparse, atol=1e-4)
