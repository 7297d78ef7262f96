"""Tests for prjax.baselines: hand-made inputs with known answers, then real frames."""
import glob
import pathlib

import cv2
import numpy as np
import pytest

from prjax import baselines
from prjax.baselines import classical_fill, diamond_kernel, fill_batch, nearest_fill

FILLS = [classical_fill, nearest_fill]


# ----------------------------------------------------------------------------- known answers
def test_diamond_kernel():
    k = diamond_kernel(5)
    assert k.shape == (5, 5) and k.dtype == np.uint8
    assert k.sum() == 13 and k[2].all() and k[:, 2].all() and k[0, 0] == 0
    with pytest.raises(ValueError):
        diamond_kernel(4)


def test_nearest_fill_two_points_voronoi():
    h, w = 20, 41
    s = np.zeros((h, w), np.float32)
    s[10, 5], s[10, 35] = 2.0, 7.0
    out = nearest_fill(s)
    assert out.shape == (h, w, 1) and out.dtype == np.float32
    assert set(np.unique(out)) == {2.0, 7.0}
    yy, xx = np.mgrid[:h, :w]
    d1 = np.hypot(yy - 10, xx - 5)
    d2 = np.hypot(yy - 10, xx - 35)
    # Away from the bisector (x = 20) the split is exact; OpenCV's 5x5 distance
    # mask is an approximation, so allow a small band around it.
    clear1 = d1 < d2 - 1.0
    clear2 = d2 < d1 - 1.0
    assert (out[..., 0][clear1] == 2.0).all()
    assert (out[..., 0][clear2] == 7.0).all()
    assert (out[..., 0][:, :19] == 2.0).all() and (out[..., 0][:, 22:] == 7.0).all()


def test_nearest_fill_keeps_inputs_and_is_exact_on_a_single_point():
    rng = np.random.default_rng(0)
    s = np.zeros((30, 40, 1), np.float32)
    idx = rng.choice(s.size, 25, replace=False)
    s.flat[idx] = rng.uniform(0.5, 10.0, 25).astype(np.float32)
    out = nearest_fill(s)
    valid = s > 0
    np.testing.assert_array_equal(out[valid], s[valid])
    one = np.zeros((7, 9), np.float32)
    one[3, 4] = 4.25
    np.testing.assert_array_equal(nearest_fill(one), np.full((7, 9, 1), 4.25, np.float32))


def test_nearest_fill_dense_input_is_identity():
    s = np.random.default_rng(1).uniform(1, 5, (8, 8, 1)).astype(np.float32)
    np.testing.assert_array_equal(nearest_fill(s), s)


@pytest.mark.parametrize("extrapolate", [True, False])
@pytest.mark.parametrize("blur", ["bilateral", "gaussian", None])
def test_classical_fill_constant(extrapolate, blur):
    rng = np.random.default_rng(2)
    s = np.zeros((60, 80), np.float32)
    s.flat[rng.choice(s.size, 40, replace=False)] = 3.5
    out = classical_fill(s, extrapolate=extrapolate, blur=blur)
    assert out.shape == (60, 80, 1) and out.dtype == np.float32
    np.testing.assert_allclose(out, 3.5, rtol=0, atol=1e-5)


def test_classical_fill_prefers_near_points_at_edges():
    # A near object (2 m) in front of a far wall (20 m): the inverted-depth
    # dilation lets the near value win where both reach.
    s = np.zeros((40, 40), np.float32)
    s[::4, ::4] = 20.0
    s[16:24:2, 16:24:2] = 2.0
    out = classical_fill(s, blur=None, median=False)[..., 0]
    assert out[20, 20] == pytest.approx(2.0)
    assert out[2, 2] == pytest.approx(20.0)


def test_classical_fill_very_sparse_uses_fallback():
    # 3 points in a 200x300 map: the 31x31 large fill cannot reach every pixel.
    s = np.zeros((200, 300), np.float32)
    s[20, 20], s[100, 150], s[180, 280] = 1.0, 5.0, 9.0
    out = classical_fill(s, extrapolate=False)
    assert (out > 0).all() and np.isfinite(out).all()
    assert out.min() >= 1.0 - 1e-6 and out.max() <= 9.0 + 1e-6
    with pytest.raises(ValueError, match="left empty"):
        classical_fill(s, extrapolate=False, fallback="none")


def test_output_within_input_range():
    rng = np.random.default_rng(3)
    s = np.zeros((50, 70, 1), np.float32)
    s.flat[rng.choice(s.size, 200, replace=False)] = rng.uniform(0.5, 10.0, 200)
    lo, hi = s[s > 0].min(), s[s > 0].max()
    for fn in FILLS:
        out = fn(s)
        assert out.shape == (50, 70, 1) and out.dtype == np.float32
        assert (out > 0).all() and out.min() >= lo - 1e-5 and out.max() <= hi + 1e-5


@pytest.mark.parametrize("fn", FILLS, ids=lambda f: f.__name__)
def test_errors(fn):
    with pytest.raises(ValueError, match="no valid"):
        fn(np.zeros((10, 10), np.float32))
    bad = np.ones((10, 10), np.float32)
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fn(bad)
    bad[3, 3] = np.inf
    with pytest.raises(ValueError, match="inf"):
        fn(bad)
    bad[3, 3] = -1.0
    with pytest.raises(ValueError, match="negative"):
        fn(bad)
    for shape in [(10,), (1, 10, 10, 1), (10, 10, 3)]:
        with pytest.raises(ValueError, match="shape"):
            fn(np.ones(shape, np.float32))


def test_classical_fill_max_depth_check():
    s = np.zeros((10, 10), np.float32)
    s[5, 5] = 120.0
    with pytest.raises(ValueError, match="max_depth"):
        classical_fill(s)
    assert classical_fill(s, max_depth=200.0).min() == pytest.approx(120.0)
    with pytest.raises(ValueError):
        classical_fill(s, max_depth=200.0, blur="box")


def test_fill_batch():
    rng = np.random.default_rng(4)
    s = np.zeros((3, 24, 32, 1), np.float32)
    for b in range(3):
        s[b].flat[rng.choice(24 * 32, 30, replace=False)] = rng.uniform(1, 8, 30)
    for method in baselines.BASELINES:
        out = fill_batch(s, method)
        assert out.shape == s.shape and out.dtype == np.float32 and (out > 0).all()
        np.testing.assert_array_equal(out[1], baselines.BASELINES[method](s[1]))
    with pytest.raises(ValueError, match="B, H, W, 1"):
        fill_batch(s[0])
    with pytest.raises(ValueError, match="unknown baseline"):
        fill_batch(s, "bicubic")
    s[2] = 0
    with pytest.raises(ValueError, match="batch item 2"):
        fill_batch(s, "nearest")


# ----------------------------------------------------------------------------- real frames
def _rmse(pred, gt):
    m = gt > 0
    return float(np.sqrt(np.mean((pred[..., 0][m] - gt[m]) ** 2)))


def _nyu_frames(root):
    h5py = pytest.importorskip("h5py")
    files = sorted(glob.glob(str(root / "nyu" / "val" / "official" / "*.h5")))
    if not files:
        pytest.skip(f"no NYU h5 files under {root}")
    out = []
    for i, f in enumerate(files):
        with h5py.File(f, "r") as h:
            depth = np.asarray(h["depth"][()], np.float32)
        # 640x480 -> 320x240 (nearest, so invalid pixels stay 0) -> centre crop 304x228.
        depth = cv2.resize(depth, (320, 240), interpolation=cv2.INTER_NEAREST)
        top, left = (240 - 228) // 2, (320 - 304) // 2
        gt = depth[top : top + 228, left : left + 304]
        rng = np.random.default_rng(1000 + i)
        idx = rng.choice(np.flatnonzero(gt > 0), 500, replace=False)
        sparse = np.zeros_like(gt)
        sparse.flat[idx] = gt.flat[idx]
        out.append((pathlib.Path(f).name, sparse, gt))
    return out


def _check_real(name, sparse, gt, preds):
    const = np.full(gt.shape + (1,), sparse[sparse > 0].mean(), np.float32)
    r_const = _rmse(const, gt)
    line = [f"{name}: const {r_const:.3f} m"]
    for method, pred in preds.items():
        assert pred.shape == gt.shape + (1,) and pred.dtype == np.float32
        assert (pred > 0).all() and np.isfinite(pred).all(), method
        r = _rmse(pred, gt)
        line.append(f"{method} {r:.3f} m ({r / r_const:.2f}x)")
        assert np.isfinite(r) and r < 0.6 * r_const, (method, r, r_const)
    print("  ".join(line))


def test_real_nyu(realdata):
    """Both baselines on the real NYU frames (real Kinect depth as gt; 500 uniform
    random points drawn from it as the sparse input, fixed seeds), 304x228 as in
    the paper's NYU setting.

    ``classical_fill`` runs with ``extrapolate=False``: its "extend the top-most
    value of each column to the top of the frame" step models a LiDAR's limited
    vertical field of view; uniformly drawn points cover the whole frame, and the
    step only copies values up through holes. (With it on, measured RMSE is
    higher: see the report.)
    """
    for name, sparse, gt in _nyu_frames(realdata):
        preds = {
            "classical": classical_fill(sparse, max_depth=100.0, extrapolate=False),
            "nearest": nearest_fill(sparse),
        }
        _check_real(f"NYU {name}", sparse, gt, preds)
        with_ext = _rmse(classical_fill(sparse), gt)
        print(f"  (classical with extrapolate=True: {with_ext:.3f} m)")


def test_real_kitti_val_selection(realdata):
    """Both baselines on the KITTI val_selection_cropped frames (1216x352).

    The ground truth is real (KITTI annotated depth), but the ``velodyne_raw``
    input there is SIMULATED from that ground truth (a scan-line subset of it;
    see realdata/MANIFEST.md): every input point equals the gt at its pixel and
    there is no LiDAR noise, so the numbers are optimistic and say nothing about
    accuracy on real scans. This test checks the pipeline runs on real-sized
    frames and beats a constant prediction by a wide margin.
    """
    base = realdata / "kitti" / "depth_selection" / "val_selection_cropped"
    files = sorted((base / "velodyne_raw").glob("*.png"))
    if not files:
        pytest.skip(f"no velodyne_raw PNGs under {base}")
    for f in files:
        gt_path = base / "groundtruth_depth" / f.name.replace("velodyne_raw", "groundtruth_depth")
        sparse = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
        gt = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
        assert sparse.shape == gt.shape == (352, 1216)
        preds = {"classical": classical_fill(sparse), "nearest": nearest_fill(sparse)}
        _check_real(f"KITTI {f.name[-25:-13]} (simulated input)", sparse, gt, preds)


def test_real_kitti_lidar_frames_fill_everything(realdata):
    """Real HDL-64E scans (no ground truth): both baselines fill every pixel, in range."""
    files = sorted((realdata / "kitti" / "lidar_frames" / "velodyne_raw").glob("*.png"))
    if not files:
        pytest.skip("no lidar_frames")
    for f in files:
        sparse = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
        lo, hi = sparse[sparse > 0].min(), sparse[sparse > 0].max()
        for fn in FILLS:
            out = fn(sparse)
            assert out.shape == sparse.shape + (1,)
            assert (out > 0).all() and out.min() >= lo - 1e-4 and out.max() <= hi + 1e-4


# ----------------------------------------------------------------------------- linear interpolation
def test_linear_fill_hand_computed_triangle():
    s = np.zeros((6, 6), np.float32)
    s[0, 0], s[0, 4], s[4, 0] = 1.0, 2.0, 3.0              # (v, u): depth = 1 + u / 4 + 2 v / 4
    out = baselines.linear_fill(s)[..., 0]
    assert out[1, 1] == pytest.approx(1.75) and out[2, 2] == pytest.approx(2.5) and out[0, 2] == pytest.approx(1.5)
    assert out[5, 5] == 2.0 or out[5, 5] == 3.0              # outside the triangle: a nearest point


def test_linear_fill_agrees_with_matplotlib_on_a_lidar_scan():
    """On a simulated street scan (scan lines: long thin triangles), against matplotlib's independent
    barycentric interpolation over the same triangles, wherever matplotlib finds a triangle."""
    import matplotlib.tri
    import scipy.spatial
    from prjax.data.street import StreetDataset

    s = StreetDataset(1, 128, 256, cameras=("kitti",), split="val").get(0)["sparse"][..., 0]
    v, u = np.nonzero(s > 0)
    tri = scipy.spatial.Delaunay(np.stack([u, v], 1).astype(np.float64))
    mt = matplotlib.tri.Triangulation(u.astype(float), v.astype(float), tri.simplices)
    gy, gx = np.mgrid[0:s.shape[0], 0:s.shape[1]]
    ref = matplotlib.tri.LinearTriInterpolator(mt, s[v, u].astype(float))(gx.astype(float), gy.astype(float))
    inside = ~np.ma.getmaskarray(ref)
    assert inside.mean() > 0.3
    out = baselines.linear_fill(s)[..., 0]
    np.testing.assert_allclose(out[inside], np.asarray(ref)[inside], rtol=1e-5, atol=1e-4)


def test_linear_fill_runs_its_lapack_calls_on_one_thread(monkeypatch):
    """OpenBLAS's threads made one LiDAR frame take 10-30 s on a busy machine (bench/RESULTS.md): the
    interpolation must run with one BLAS thread, whatever the process's setting."""
    import scipy.interpolate
    import threadpoolctl

    seen = []
    real = scipy.interpolate.LinearNDInterpolator

    def spy(*a, **k):
        seen.append([i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"])
        return real(*a, **k)

    monkeypatch.setattr(scipy.interpolate, "LinearNDInterpolator", spy)
    s = np.zeros((20, 20), np.float32)
    s[2, 2], s[2, 17], s[17, 9], s[10, 10] = 1.0, 2.0, 3.0, 2.5
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        baselines.linear_fill(s)
    assert seen and all(n == 1 for n in seen[0])


@pytest.mark.parametrize("n", [0, 1, 2, 3, 40, 400])
def test_linear_fill_and_spread_is_the_two_calls(n):
    """One triangulation for both (the read-out's flat blend): the same arrays as linear_fill and triangle_spread,
    for too few points, collinear points (n = 3 on one row) and scattered ones."""
    rng = np.random.default_rng(n)
    d = np.zeros((30, 40, 1), np.float32)
    if n == 3:
        d[10, [3, 17, 30], 0] = (2.0, 3.0, 4.0)
    elif n:
        d[rng.integers(0, 30, n), rng.integers(0, 40, n), 0] = rng.uniform(1.0, 20.0, n)
    if n == 0:
        with pytest.raises(ValueError):
            baselines.linear_fill_and_spread(d)
        return
    lin, spread = baselines.linear_fill_and_spread(d)
    np.testing.assert_array_equal(lin, baselines.linear_fill(d))
    np.testing.assert_array_equal(spread, baselines.triangle_spread(d))
    assert lin.dtype == baselines.linear_fill(d).dtype and spread.dtype == np.float32
