"""Sparse input draws: uniform N points, simulated LiDAR, evaluation seeding."""
import numpy as np

from prjax.data.sparse import eval_rng, hdl64e_elevations, lidar_sparse, uniform_sparse
from prjax.data.synthetic import render_frame


def test_uniform_count_values_and_shape():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 10, size=(48, 64, 1)).astype(np.float32)
    gt[:10] = 0
    sp = uniform_sparse(gt, 500, rng)
    assert sp.shape == gt.shape and sp.dtype == np.float32
    m = sp > 0
    assert m.sum() == 500
    np.testing.assert_array_equal(sp[m], gt[m])
    assert not m[:10].any(), "only valid pixels are drawn"


def test_uniform_fewer_valid_than_requested_takes_all():
    gt = np.zeros((20, 20), np.float32)
    gt[3, 4] = 2.0
    gt[7, 1] = 3.0
    sp = uniform_sparse(gt, 500, np.random.default_rng(0))
    np.testing.assert_array_equal(sp, gt)
    assert uniform_sparse(np.zeros((5, 5), np.float32), 10, np.random.default_rng(0)).sum() == 0


def test_eval_rng_depends_on_index_and_seed_only():
    a = eval_rng(7, 0).random(5)
    np.testing.assert_array_equal(a, eval_rng(7, 0).random(5))
    assert not np.array_equal(a, eval_rng(8, 0).random(5))
    assert not np.array_equal(a, eval_rng(7, 1).random(5))


def test_hdl64e_layout():
    el = hdl64e_elevations()
    assert el.size == 64
    assert np.isclose(el[0], 2.0) and np.isclose(el[-1], -24.9)
    assert np.all(np.diff(el) < 0)
    assert np.diff(el)[:31].mean() > np.diff(el)[33:].mean()  # upper block denser


def test_lidar_scan_lines_on_synthetic_outdoor():
    rgb, gt, K = render_frame("outdoor", 352, 1216, seed=1, index=0)
    sp = lidar_sparse(gt, K, np.random.default_rng(0))
    assert sp.shape == gt.shape
    m = sp > 0
    np.testing.assert_array_equal(sp[m], gt[m])
    assert 0.035 < m.mean() < 0.055, m.mean()
    # scan lines: the bottom rows hold points at a regular vertical spacing, not noise
    col_counts = m[200:].sum(0)
    assert np.median(col_counts) >= 5
    sp2 = lidar_sparse(gt, K, np.random.default_rng(0))
    np.testing.assert_array_equal(sp, sp2)
    # finer azimuth steps give more points
    dense = lidar_sparse(gt, K, np.random.default_rng(0), azimuth_resolution=0.08)
    assert (dense > 0).sum() > 1.5 * m.sum()


def test_lidar_empty_input():
    gt = np.zeros((30, 40, 1), np.float32)
    K = np.array([[40, 0, 20], [0, 40, 15], [0, 0, 1]], np.float32)
    assert lidar_sparse(gt, K, np.random.default_rng(0)).sum() == 0
