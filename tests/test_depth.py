"""Tests for prjax.depth.predict_depth (eq. 4, 6, 7); expected values worked out by hand."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prjax import depth as dp

_predict = jax.jit(dp.predict_depth)


def _logits(probs):
    # softmax(log p) = p when p sums to 1
    return np.log(np.asarray(probs, np.float64)).astype(np.float32)


def test_hand_computed_nonuniform_planes():
    planes = np.array([[1.0, 2.0, 4.0]], np.float32)       # steps: 1 between 1-2, 2 between 2-4
    probs = np.array([[[0.7, 0.2, 0.1], [0.1, 0.6, 0.3]],
                      [[0.1, 0.6, 0.3], [0.2, 0.2, 0.6]]])[None]
    r = np.array([[0.3, 0.25], [-0.25, 0.1]], np.float32)[None, ..., None]
    # (0,0): E = .7*1 + .2*2 + .1*4 = 1.5 ; p^=1st plane, r>=0 -> step 2-1=1 -> 1.5 + .3 = 1.8
    # (0,1): E = .1 + 1.2 + 1.2 = 2.5 ; p^=2nd, r>=0 -> step 4-2=2 -> 2.5 + .5 = 3.0
    # (1,0): E = 2.5 ; p^=2nd, r<0 -> step 2-1=1 -> 2.5 - .25 = 2.25
    # (1,1): E = .2 + .4 + 2.4 = 3.0 ; p^=last, r>=0 -> edge: one existing step 4-2=2 -> 3.0 + .2 = 3.2
    out = _predict(_logits(probs), r, planes)
    np.testing.assert_allclose(np.asarray(out["depth"])[0, ..., 0], [[1.8, 3.0], [2.25, 3.2]], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out["confidence"])[0, ..., 0], [[0.7, 0.6], [0.6, 0.6]], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out["plane_index"])[0, ..., 0], [[0, 1], [1, 2]])
    np.testing.assert_allclose(np.asarray(out["probabilities"]), probs, rtol=1e-6)
    assert out["plane_index"].dtype == jnp.int32
    assert out["depth"].shape == (1, 2, 2, 1) and out["probabilities"].shape == (1, 2, 2, 3)


def test_hand_computed_edges_and_batch():
    # sample 0: disparity-like planes [1, 1.25, 5/3, 2.5, 5] ; sample 1: uniform [1, 2, 3, 4, 5]
    planes = np.array([[1.0, 1.25, 5 / 3, 2.5, 5.0], [1.0, 2.0, 3.0, 4.0, 5.0]], np.float32)
    probs = np.array([
        [[[0.6, 0.1, 0.1, 0.1, 0.1], [0.1, 0.1, 0.1, 0.1, 0.6]],
         [[0.1, 0.1, 0.6, 0.1, 0.1], [0.1, 0.1, 0.6, 0.1, 0.1]]],
        [[[0.6, 0.1, 0.1, 0.1, 0.1], [0.1, 0.1, 0.1, 0.1, 0.6]],
         [[0.1, 0.1, 0.6, 0.1, 0.1], [0.1, 0.1, 0.6, 0.1, 0.1]]]])
    r = np.array([[[-0.4, 0.2], [0.5, -0.5]], [[-0.4, 0.2], [0.5, -0.5]]], np.float32)[..., None]
    # sample 0, sum of planes S = 1 + 1.25 + 1.6667 + 2.5 + 5 = 11.41667
    #  (0,0) E = .1 S + .5*1 = 1.641667 ; p^=first, r<0 -> edge: step d2-d1 = .25 -> - .1 -> 1.541667
    #  (0,1) E = .1 S + .5*5 = 3.641667 ; p^=last, r>0 -> edge: step d5-d4 = 2.5 -> +.5 -> 4.141667
    #  (1,0) E = .1 S + .5*5/3 = 1.975 ; p^=3rd, r>=0 -> step 2.5-5/3 = .8333 -> +.416667 -> 2.391667
    #  (1,1) E = 1.975 ; r<0 -> step 5/3-1.25 = .416667 -> -.208333 -> 1.766667
    # sample 1, S = 15 ; all steps 1
    #  (0,0) 1.5+.5 = 2.0 - .4 = 1.6 ; (0,1) 1.5+2.5 = 4.0 + .2 = 4.2
    #  (1,0) 1.5+1.5 = 3.0 + .5 = 3.5 ; (1,1) 3.0 - .5 = 2.5
    want = np.array([[[1.541667, 4.141667], [2.391667, 1.766667]], [[1.6, 4.2], [3.5, 2.5]]])
    out = _predict(_logits(probs), r, planes)
    np.testing.assert_allclose(np.asarray(out["depth"])[..., 0], want, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(out["plane_index"])[..., 0], [[[0, 4], [2, 2]]] * 2)
    np.testing.assert_allclose(np.asarray(out["confidence"]), 0.6, rtol=1e-6)


def test_bf16_logits_softmax_in_float32():
    planes = np.array([[1.0, 2.0, 4.0]], np.float32)
    logits = np.array([0.5, 1.25, -2.0], np.float32).reshape(1, 1, 1, 3)  # exact in bf16
    r = np.zeros((1, 1, 1, 1), np.float32)
    out = _predict(jnp.asarray(logits, jnp.bfloat16), r, planes)
    e = np.exp(logits.astype(np.float64))
    p = e / e.sum()
    assert out["probabilities"].dtype == jnp.float32 and out["depth"].dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out["probabilities"]).reshape(-1), p.reshape(-1), rtol=1e-6)
    np.testing.assert_allclose(float(out["depth"].reshape(())), (p.reshape(-1) * [1, 2, 4]).sum(), rtol=1e-6)


def test_eager_jit_vmap_agree():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(2, 3, 4, 6)).astype(np.float32)
    r = rng.uniform(-0.5, 0.5, (2, 3, 4, 1)).astype(np.float32)
    planes = np.cumsum(rng.uniform(0.1, 1, (2, 6)), axis=1).astype(np.float32)
    e = dp.predict_depth(logits, r, planes)
    j = _predict(logits, r, planes)
    v = jax.vmap(dp.predict_depth)(logits[:, None], r[:, None], planes[:, None])
    for k in ("depth", "probabilities", "confidence", "plane_index"):
        np.testing.assert_allclose(np.asarray(j[k]), np.asarray(e[k]), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(v[k])[:, 0], np.asarray(e[k]), rtol=1e-6)


def test_shape_errors():
    planes = np.array([[1.0, 2.0, 4.0]], np.float32)
    with pytest.raises(ValueError, match="planes"):
        dp.predict_depth(np.zeros((1, 2, 2, 4)), np.zeros((1, 2, 2, 1)), planes)
    with pytest.raises(ValueError, match="residual"):
        dp.predict_depth(np.zeros((1, 2, 2, 3)), np.zeros((1, 2, 2, 3)), planes)
    with pytest.raises(ValueError, match="rank 4"):
        dp.predict_depth(np.zeros((2, 2, 3)), np.zeros((1, 2, 2, 1)), planes)


def test_points_beyond_the_range_keep_their_measured_values():
    """Issue 22, item 3 (the decision in prjax/depth.py): at a sparse point the read-out cannot reach the
    output is the measured value; every other pixel, its neighbours included, keeps the read-out."""
    planes = np.arange(1.0, 9.0, dtype=np.float32)[None]             # d_1 = 1, d_D = 8, step 1
    lo, hi = (float(np.asarray(x)[0]) for x in dp.model_range(planes))
    assert (lo, hi) == (0.5, 8.5)
    sparse = np.zeros((1, 4, 5, 1), np.float32)
    sparse[0, 1, 1] = 20.0                                             # far beyond
    sparse[0, 2, 3] = 0.2                                              # nearer than d_1 / 2
    sparse[0, 3, 0] = 8.4                                              # within half a step of d_D: reachable
    sparse[0, 0, 4] = 5.0
    depth = np.full((1, 4, 5, 1), 7.9, np.float32)
    out = np.asarray(dp.keep_measured(depth, sparse, planes))[0, ..., 0]
    expect = np.full((4, 5), 7.9, np.float32)
    expect[1, 1], expect[2, 3] = 20.0, 0.2
    np.testing.assert_array_equal(out, expect)
    (rec,) = dp.beyond_range(sparse, planes)
    assert rec == {"points": 2, "of": 4, "share": 0.5, "range_m": [0.5, 8.5], "planes_m": [1.0, 8.0]}
    assert dp.describe_beyond_range(rec).startswith(
        "2 of 4 sparse points (50.0 %) lie beyond the model's range 0.50-8.50 m (its depth planes span 1.00-8.00 m)")
