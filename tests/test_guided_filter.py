"""Tests for prjax.guided_filter (sec. 3.3, eq. 5; He et al. 2010)."""
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prjax import guided_filter as gf


def _ref_box(x, r):
    """Direct window mean, window clipped to the image (float64)."""
    B, H, W, C = x.shape
    out = np.zeros(x.shape, np.float64)
    for i in range(H):
        for j in range(W):
            win = x[:, max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1, :].astype(np.float64)
            out[:, i, j, :] = win.mean(axis=(1, 2))
    return out


def _ref_guided(I, p, r, eps):
    """He et al. 2010 guided filter, explicit loops over windows, one channel, float64.

    For every window w_k: a_k = (mean_k(I p) - mu_k pbar_k) / (sigma_k^2 + eps), b_k = pbar_k - a_k mu_k;
    q_i = mean over the windows k that contain i of (a_k I_i + b_k).
    """
    I = I.astype(np.float64)
    p = p.astype(np.float64)
    H, W = I.shape
    a = np.zeros((H, W))
    b = np.zeros((H, W))
    for ki in range(H):
        for kj in range(W):
            sl = (slice(max(ki - r, 0), ki + r + 1), slice(max(kj - r, 0), kj + r + 1))
            wi, wp = I[sl], p[sl]
            mu, pbar = wi.mean(), wp.mean()
            var = ((wi - mu) ** 2).mean()
            cov = ((wi - mu) * (wp - pbar)).mean()
            a[ki, kj] = cov / (var + eps)
            b[ki, kj] = pbar - a[ki, kj] * mu
    q = np.zeros((H, W))
    for i in range(H):
        for j in range(W):
            acc, n = 0.0, 0
            for ki in range(max(i - r, 0), min(i + r, H - 1) + 1):      # windows containing i
                for kj in range(max(j - r, 0), min(j + r, W - 1) + 1):
                    acc += a[ki, kj] * I[i, j] + b[ki, kj]
                    n += 1
            q[i, j] = acc / n
    return q


_box = jax.jit(gf.box_filter, static_argnums=1)
_gf = jax.jit(gf.guided_filter, static_argnums=(2, 3))


@pytest.mark.parametrize("r", [0, 1, 3, 10])
def test_box_filter_matches_direct_window_mean(r):
    rng = np.random.default_rng(r)
    x = rng.normal(size=(2, 9, 13, 3)).astype(np.float32) + 5.0
    np.testing.assert_allclose(np.asarray(_box(x, r)), _ref_box(x, r), rtol=1e-5, atol=1e-5)


def test_box_filter_matches_cv2_inside():
    rng = np.random.default_rng(0)
    r = 4
    x = rng.uniform(size=(1, 40, 57, 2)).astype(np.float32)
    ours = np.asarray(_box(x, r))
    for c in range(2):
        ref = cv2.boxFilter(x[0, :, :, c], -1, (2 * r + 1, 2 * r + 1), normalize=True,
                            borderType=cv2.BORDER_REFLECT_101)
        np.testing.assert_allclose(ours[0, r:-r, r:-r, c], ref[r:-r, r:-r], atol=1e-5)


def test_box_filter_eager_jit_vmap():
    x = np.random.default_rng(1).normal(size=(2, 6, 7, 2)).astype(np.float32)
    e = np.asarray(gf.box_filter(x, 2))
    np.testing.assert_allclose(np.asarray(_box(x, 2)), e, rtol=1e-6, atol=1e-6)
    v = jax.vmap(lambda y: gf.box_filter(y, 2))(x[:, None])
    np.testing.assert_allclose(np.asarray(v)[:, 0], e, rtol=1e-6, atol=1e-6)


def test_box_filter_compiles_fast_at_kitti_size():
    """1216 x 352 x 64 must not be constant-folded (a reduce_window over ones took seconds)."""
    prev = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # measure a real compile
    try:
        spec = jax.ShapeDtypeStruct((1, 352, 1216, 64), jnp.float32)
        t0 = time.perf_counter()
        jax.jit(lambda x: gf.box_filter(x, 4)).lower(spec).compile()
        assert time.perf_counter() - t0 < 10.0
    finally:
        jax.config.update("jax_enable_compilation_cache", prev)


@pytest.mark.parametrize("r,eps", [(1, 1e-2), (2, 1e-3), (3, 0.1)])
def test_guided_filter_matches_he_2010_loops(r, eps):
    rng = np.random.default_rng(10 * r)
    B, H, W, C = 2, 8, 11, 2
    guide = rng.uniform(size=(B, H, W, C)).astype(np.float32)
    src = (rng.normal(size=(B, H, W, C)) + 2 * guide).astype(np.float32)
    ours = np.asarray(_gf(guide, src, r, eps))
    for b in range(B):
        for c in range(C):  # channel c of src filtered with channel c of the guide
            ref = _ref_guided(guide[b, :, :, c], src[b, :, :, c], r, eps)
            np.testing.assert_allclose(ours[b, :, :, c], ref, rtol=1e-5, atol=2e-5)


def test_guided_filter_is_channel_wise():
    rng = np.random.default_rng(3)
    guide = rng.uniform(size=(1, 6, 7, 3)).astype(np.float32)
    src = rng.normal(size=(1, 6, 7, 3)).astype(np.float32)
    full = np.asarray(_gf(guide, src, 2, 1e-2))
    g2, s2 = guide.copy(), src.copy()
    g2[..., 1] = rng.uniform(size=(1, 6, 7))   # change channel 1 only
    s2[..., 1] = rng.normal(size=(1, 6, 7))
    other = np.asarray(_gf(g2, s2, 2, 1e-2))
    np.testing.assert_array_equal(other[..., [0, 2]], full[..., [0, 2]])
    assert np.abs(other[..., 1] - full[..., 1]).max() > 1e-3


def test_constant_guide_gives_double_box_filter():
    # constant I: var = cov = 0 -> a = 0, b = mean(p) -> q = box(b) = box(box(p))
    rng = np.random.default_rng(4)
    src = rng.normal(size=(1, 9, 10, 2)).astype(np.float32)
    guide = np.full_like(src, 0.7)
    r = 2
    np.testing.assert_allclose(np.asarray(_gf(guide, src, r, 1e-2)), _ref_box(_ref_box(src, r), r),
                               rtol=1e-5, atol=1e-5)


def test_guided_filter_gradients_finite():
    rng = np.random.default_rng(5)
    guide = rng.uniform(size=(1, 8, 8, 2)).astype(np.float32)
    src = rng.normal(size=(1, 8, 8, 2)).astype(np.float32)
    grad = jax.jit(jax.grad(lambda g, s: jnp.sum(gf.guided_filter(g, s, 2, 1e-2) ** 2), argnums=(0, 1)))
    g_guide, g_src = grad(guide, src)
    assert np.all(np.isfinite(g_guide)) and np.all(np.isfinite(g_src))
    assert np.abs(g_src).sum() > 0 and np.abs(g_guide).sum() > 0
    # also with a constant guide (var = 0 everywhere)
    g2 = grad(np.ones_like(guide), src)
    assert all(np.all(np.isfinite(g)) for g in g2)


def test_bad_arguments_raise():
    x = np.zeros((1, 4, 4, 2), np.float32)
    with pytest.raises(ValueError, match="rank 4"):
        gf.box_filter(x[0], 1)
    with pytest.raises(ValueError, match="radius"):
        gf.box_filter(x, -1)
    with pytest.raises(ValueError, match="same shape"):
        gf.guided_filter(x, x[..., :1], 1, 1e-2)
