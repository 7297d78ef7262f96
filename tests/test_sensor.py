"""prjax.data.sensor (structured-light depth, camera effects) and the sparse patterns of prjax.data.sparse."""
import numpy as np

from prjax.data import sensor
from prjax.data.sparse import keypoint_sparse, scanline_sparse, uniform_sparse


def _plane(z, h=60, w=80):
    return np.full((h, w), z, np.float32)


def test_noise_grows_with_distance_and_values_stay_in_range():
    rgb = np.full((60, 80, 3), 0.5, np.float32)
    stds = []
    for z in (1.0, 4.0):
        outs = [sensor.structured_light(_plane(z), rgb, np.random.default_rng(i)) for i in range(4)]
        v = np.concatenate([o[o > 0] for o in outs])
        assert v.size > 0.5 * 4 * 60 * 80 and abs(np.median(v) - z) < 0.02 * z
        stds.append(v.std())
    # Kinect v1 axial noise: 1.2 mm + 1.9 mm (z - 0.4)^2, plus the z^2 quantisation step
    assert stds[1] > 5 * stds[0] and 0.01 < stds[1] < 0.1, stds


def test_holes_along_depth_edges_and_on_dark_surfaces():
    d = _plane(2.0)
    d[:, 40:] = 4.0                                    # a depth edge at column 40
    rgb = np.full((60, 80, 3), 0.5, np.float32)
    rgb[:10, :10] = 0.0                                 # a black patch
    out = sensor.structured_light(d, rgb, np.random.default_rng(0))
    assert (out[:, 39:41] == 0).all()                   # the edge is a hole
    assert (out[:10, :10] == 0).mean() > 0.6            # the black patch mostly too
    flat = [(sensor.structured_light(d, rgb, np.random.default_rng(i))[20:, 10:30] > 0).mean() for i in range(8)]
    assert np.mean(flat) > 0.8, flat                    # a flat grey region mostly is not (blobs aside)
    out2 = sensor.structured_light(d, rgb, np.random.default_rng(0))
    np.testing.assert_array_equal(out, out2)
    far = sensor.structured_light(_plane(12.0), rgb, np.random.default_rng(0), max_range=10.0)
    assert (far == 0).all()                             # beyond the working range


def test_photometric_keeps_shape_and_range():
    rgb = np.random.default_rng(0).random((40, 50, 3)).astype(np.float32)
    out = sensor.photometric(rgb, np.random.default_rng(1))
    assert out.shape == rgb.shape and out.dtype == np.float32 and 0 <= out.min() and out.max() <= 1
    assert not np.array_equal(out, rgb)
    np.testing.assert_array_equal(out, sensor.photometric(rgb, np.random.default_rng(1)))


def test_scanlines_lie_on_few_rows_with_about_the_asked_count():
    gt = np.random.default_rng(0).uniform(1, 5, (96, 128, 1)).astype(np.float32)
    s = scanline_sparse(gt, 400, np.random.default_rng(0))
    m = s[..., 0] > 0
    assert 300 <= m.sum() <= 520, m.sum()
    rows = np.flatnonzero(m.any(axis=1))
    assert len(rows) == round(np.sqrt(400 * 96 / 128))
    np.testing.assert_array_equal(s[m], gt[m])


def test_keypoints_sit_on_corners_and_count_matches():
    h, w = 64, 64
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.repeat((((yy // 16) + (xx // 16)) % 2).astype(np.float32)[..., None], 3, axis=2)   # a checkerboard
    gt = np.full((h, w, 1), 3.0, np.float32)
    s = keypoint_sparse(gt, rgb, 9, np.random.default_rng(0))
    v, u = np.nonzero(s[..., 0] > 0)
    assert len(v) == 9
    # Shi-Tomasi corners of a checkerboard: the inner crossings at multiples of 16 px
    d = np.maximum(np.abs(v[:, None] - np.arange(16, 64, 16)[None]).min(1),
                   np.abs(u[:, None] - np.arange(16, 64, 16)[None]).min(1))
    assert (d <= 2).mean() >= 0.8
    flat = keypoint_sparse(gt, np.full((h, w, 3), 0.5, np.float32), 20, np.random.default_rng(0))
    assert int((flat > 0).sum()) == 20                  # no corners: uniform points make up the count
    assert int((uniform_sparse(gt, 20, np.random.default_rng(0)) > 0).sum()) == 20
