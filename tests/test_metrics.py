"""Tests for prjax.metrics; expected values worked out by hand in the comments."""
import jax
import numpy as np
import pytest

from prjax import metrics as M

# image 0: gt [1, 2, 4, 0(invalid)], pred [1.1, 1.8, 5, 7]
# image 1: no valid gt at all
# image 2: gt [2, 2, 2, 2], pred [2, 0, 2, 2]  (pred 0 -> clipped to PRED_EPS in inverse metrics)
GT = np.array([[1, 2, 4, 0], [0, 0, 0, 0], [2, 2, 2, 2]], np.float32).reshape(3, 2, 2, 1)
PRED = np.array([[1.1, 1.8, 5, 7], [3, 3, 3, 3], [2, 0, 2, 2]], np.float32).reshape(3, 2, 2, 1)

# image 0: errors .1, -.2, 1 ; inverse errors 1/1.1 - 1, 1/1.8 - 1/2, 1/5 - 1/4 ; ratios 1.1, 1.111, 1.25
I0_INV = np.array([1 / 1.1 - 1, 1 / 1.8 - 0.5, 0.2 - 0.25])
IMG0 = dict(rmse=np.sqrt((0.01 + 0.04 + 1.0) / 3), mae=1.3 / 3,
            irmse=np.sqrt(np.mean(I0_INV ** 2)), imae=np.mean(np.abs(I0_INV)),
            rel=(0.1 / 1 + 0.2 / 2 + 1.0 / 4) / 3,
            delta1=2 / 3,   # 1.25 itself is not < 1.25
            delta2=1.0, delta3=1.0)
# image 2: one error of -2 ; inverse error 1/1e-3 - 1/2 = 999.5 ; ratio 2/1e-3 = 2000
IMG2 = dict(rmse=1.0, mae=0.5, irmse=np.sqrt(999.5 ** 2 / 4), imae=999.5 / 4, rel=0.25,
            delta1=0.75, delta2=0.75, delta3=0.75)


def test_per_image_hand_computed():
    out = jax.jit(M.depth_metrics)(PRED, GT)
    np.testing.assert_array_equal(np.asarray(out["num_valid"]), [3, 0, 4])
    for k in M.METRIC_KEYS:
        v = np.asarray(out[k])
        assert v.shape == (3,) and np.all(np.isfinite(v)), k
        np.testing.assert_allclose(v[0], IMG0[k], rtol=2e-5, err_msg=k)
        assert v[1] == 0.0, k
        np.testing.assert_allclose(v[2], IMG2[k], rtol=2e-5, err_msg=k)


def test_max_depth_excludes_far_gt():
    out = M.depth_metrics(PRED[:1], GT[:1], max_depth=3.0)
    # gt 4 dropped: errors .1, -.2
    assert int(out["num_valid"][0]) == 2
    np.testing.assert_allclose(float(out["mae"][0]), 0.15, rtol=1e-5)
    np.testing.assert_allclose(float(out["rmse"][0]), np.sqrt(0.025), rtol=1e-5)


def test_vmap_matches():
    out = M.depth_metrics(PRED, GT)
    v = jax.vmap(M.depth_metrics)(PRED[:, None], GT[:, None])
    for k in out:
        np.testing.assert_allclose(np.asarray(v[k])[:, 0], np.asarray(out[k]), rtol=1e-6)


def test_accumulator_mean_over_images_streaming():
    acc = M.MetricAccumulator()
    acc.update(M.depth_metrics(PRED[:2], GT[:2]))   # image 0 + the empty image
    acc.update(M.depth_metrics(PRED[2:], GT[2:]))
    assert acc.count == 2
    res = acc.result()
    for k in M.METRIC_KEYS:
        np.testing.assert_allclose(res[k], (IMG0[k] + IMG2[k]) / 2, rtol=2e-5, err_msg=k)
        assert np.isfinite(res[k])
    other = M.MetricAccumulator()
    other.update(M.depth_metrics(PRED[:1], GT[:1]))
    acc.merge(other)
    assert acc.count == 3
    np.testing.assert_allclose(acc.result()["mae"], (2 * IMG0["mae"] + IMG2["mae"]) / 3, rtol=2e-5)


def test_accumulator_only_empty_images():
    acc = M.MetricAccumulator()
    acc.update(M.depth_metrics(PRED[1:2], GT[1:2]))
    assert acc.count == 0
    assert all(np.isnan(v) for v in acc.result().values())


def test_units():
    m = {"rmse": 1.5, "mae": 0.25, "irmse": 0.004, "imae": 0.002, "rel": 0.1,
         "delta1": 0.9, "delta2": 0.95, "delta3": 0.99}
    k = M.to_kitti_units(m)
    assert k["rmse"] == pytest.approx(1500.0) and k["mae"] == pytest.approx(250.0)   # mm
    assert k["irmse"] == pytest.approx(4.0) and k["imae"] == pytest.approx(2.0)     # 1/km
    assert k["rel"] == 0.1 and k["delta1"] == 0.9
    n = M.to_nyu_units(m)
    assert n["rmse"] == 1.5 and n["rel"] == 0.1
    assert n["delta1"] == pytest.approx(90.0) and n["delta3"] == pytest.approx(99.0)
    assert m["rmse"] == 1.5  # inputs untouched


def test_shape_error():
    with pytest.raises(ValueError):
        M.depth_metrics(PRED, GT[:2])
