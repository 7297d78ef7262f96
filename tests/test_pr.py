"""Tests for prjax.pr (paper eq. 1): plane setups, encode/decode, sparse inputs."""
import jax
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prjax import pr

H, W = 4, 8
FAST = settings(max_examples=25, deadline=None)


def _sparse(rng, lo, hi, n_valid=6, batch=1):
    s = np.zeros((batch, H, W, 1), np.float32)
    for b in range(batch):
        idx = rng.choice(H * W, size=n_valid, replace=False)
        vals = rng.uniform(lo, hi, size=n_valid)
        vals[0], vals[1] = lo, hi  # the range ends are present
        s[b].reshape(-1)[idx] = vals
    return s


def _ref_cell(d, planes):
    """Independent numpy reference: p with d in [d_p - below/2, d_p + above/2) (float64)."""
    planes = np.asarray(planes, np.float64)
    D = len(planes)
    d = min(max(d, planes[0]), planes[-1])
    for p in range(D):
        below = planes[p] - planes[p - 1] if p > 0 else 0.0
        above = planes[p + 1] - planes[p] if p < D - 1 else np.inf
        if planes[p] - below / 2 <= d < planes[p] + above / 2 or (p == D - 1 and d == planes[p]):
            return p
    raise AssertionError


DS = (2, 5, 37, 128)  # D from 2 to 128; a fixed set keeps the jit cache warm


@st.composite
def plane_case(draw, ds=DS):
    setup = draw(st.sampled_from(pr.SETUPS))
    D = draw(st.sampled_from(ds))
    lo = draw(st.floats(0.05, 50.0))
    ratio = draw(st.floats(1.5, 200.0))
    seed = draw(st.integers(0, 2**31 - 1))
    return setup, D, lo, lo * ratio, seed


_make_planes = jax.jit(pr.make_planes, static_argnums=(1, 2))


@jax.jit
def _round_trip(depth, planes):
    idx, r = pr.encode(depth, planes)
    return idx, r, pr.decode(idx, r, planes)


def _planes_for(setup, D, lo, hi, rng):
    sparse = _sparse(rng, lo, hi)
    return np.asarray(_make_planes(sparse, D, setup, lo, hi)), sparse


@settings(max_examples=30, deadline=None)
@given(plane_case())
def test_round_trip_and_residual_bounds(case):
    setup, D, lo, hi, seed = case
    rng = np.random.default_rng(seed)
    planes, _ = _planes_for(setup, D, lo, hi, rng)
    assert planes.shape == (1, D) and planes.dtype == np.float32
    assert np.all(np.diff(planes[0].astype(np.float64)) > 0)
    # every plane, every midpoint, both ends, then random depths in range
    p64 = planes[0].astype(np.float64)
    mids = 0.5 * (p64[1:] + p64[:-1])
    n = 16 * 32
    vals = np.concatenate([p64, mids, rng.uniform(p64[0], p64[-1], n - 2 * D + 1)])
    vals = np.clip(vals.astype(np.float32), planes[0, 0], planes[0, -1])
    depth = vals.reshape(1, 16, 32, 1)
    idx, r, dec = (np.asarray(a) for a in _round_trip(depth, planes))
    assert idx.dtype == np.int32 and r.dtype == np.float32
    np.testing.assert_allclose(dec, depth, rtol=1e-5, atol=0)
    assert np.all(r >= -0.5) and np.all(r < 0.5)
    assert np.all(idx >= 0) and np.all(idx <= D - 1)
    assert np.all(r[idx == 0] >= 0)
    assert np.all(r[idx == D - 1] <= 0)
    d64, p_, r_ = depth.reshape(-1).astype(np.float64), idx.reshape(-1), r.reshape(-1)
    # the cell agrees with the numpy reference (away from fp-ambiguous cell edges)
    for d, p, rr in zip(d64[:: 4], p_[:: 4], r_[:: 4]):
        if abs(abs(rr) - 0.5) > 1e-4:
            assert p == _ref_cell(float(d), planes[0])
    # reference residual from eq. 1 with an independently computed step
    step = np.where(r_ >= 0, np.diff(p64, append=np.nan)[p_], np.diff(p64, prepend=np.nan)[p_])
    ok = np.isfinite(step)
    np.testing.assert_allclose(r_[ok], ((d64 - p64[p_]) / step)[ok], atol=1e-3)
    if setup in ("UR", "UA"):  # uniform spacing: the cell is the nearest plane
        dist = np.abs(d64[:, None] - p64[None, :])
        assert np.all(dist[np.arange(len(p_)), p_] <= dist.min(axis=1) + 1e-5 * p64[-1])


def test_encode_hand_values_nonuniform():
    planes = np.array([[1.0, 2.0, 4.0, 8.0]], np.float32)
    # 2.9: cell of plane 2 is [1.5, 3): r = 0.9/2 = 0.45 ; 3.0 -> plane 4 (idx 2), r = -1/2 = -0.5
    # 1.2 -> idx 0, r=0.2 ; 7.0 -> idx 3, r = -1/4 ; 5.0 -> idx 2, r = 1/4 ; 9 -> clipped to 8, idx 3, r 0
    # 0.5 -> clipped to 1, idx 0, r 0 ; 0 -> invalid (0, 0)
    d = np.array([2.9, 3.0, 1.2, 7.0, 5.0, 9.0, 0.5, 0.0], np.float32).reshape(1, 2, 4, 1)
    idx, r = pr.encode(d, planes)
    np.testing.assert_array_equal(np.asarray(idx).reshape(-1), [1, 2, 0, 3, 2, 3, 0, 0])
    np.testing.assert_allclose(np.asarray(r).reshape(-1), [0.45, -0.5, 0.2, -0.25, 0.25, 0, 0, 0],
                               atol=1e-6)


def test_d_step_hand_values_and_edges():
    planes = np.array([[1.0, 2.0, 4.0, 8.0]], np.float32)
    idx = np.array([0, 0, 1, 1, 2, 2, 3, 3], np.int32).reshape(1, 2, 4, 1)
    r = np.array([0.3, -0.2, 0.1, -0.1, 0.0, -0.4, 0.2, -0.3], np.float32).reshape(1, 2, 4, 1)
    # p=0: r>=0 -> 2-1=1 ; r<0 -> edge, uses the one neighbour step 1
    # p=1: r>=0 -> 4-2=2 ; r<0 -> 2-1=1 ; p=2: r>=0 (0 counts) -> 8-4=4 ; r<0 -> 2
    # p=3: r>=0 -> edge, 8-4=4 ; r<0 -> 4
    np.testing.assert_allclose(np.asarray(pr.d_step(idx, r, planes)).reshape(-1),
                               [1, 1, 2, 1, 4, 2, 4, 4])


def test_out_of_range_clips_to_end_planes():
    rng = np.random.default_rng(0)
    planes = np.asarray(pr.make_planes(_sparse(rng, 2.0, 6.0), 5, "UR"))
    d = np.full((1, H, W, 1), 100.0, np.float32)
    d[0, 0] = 1.0
    idx, r = pr.encode(d, planes)
    idx, r = np.asarray(idx), np.asarray(r)
    assert np.all(idx[0, 1:] == 4) and np.all(r[0, 1:] == 0)
    assert np.all(idx[0, 0] == 0) and np.all(r[0, 0] == 0)


def test_invalid_stays_invalid():
    planes = np.array([[1.0, 2.0, 3.0]], np.float32)
    d = np.zeros((1, H, W, 1), np.float32)
    d[0, 1, 2] = 2.2
    idx, r = pr.encode(d, planes)
    idx, r = np.asarray(idx), np.asarray(r)
    mask = d > 0
    assert np.all(idx[~mask] == 0) and np.all(r[~mask] == 0)
    dec = np.asarray(pr.decode(idx, r, planes, valid=mask))
    assert np.all(dec[~mask] == 0)
    np.testing.assert_allclose(dec[mask], [2.2], rtol=1e-6)


_sparse_inputs = jax.jit(pr.sparse_to_inputs)
_encode = jax.jit(pr.encode)


@FAST
@given(plane_case(ds=(2, 5, 32)), st.integers(0, H * W))
def test_sparse_to_inputs(case, n_valid):
    setup, D, lo, hi, seed = case
    rng = np.random.default_rng(seed)
    sparse = np.zeros((1, H, W, 1), np.float32)
    sel = rng.choice(H * W, n_valid, replace=False)
    sparse.reshape(-1)[sel] = rng.uniform(lo, hi, n_valid)
    planes = _make_planes(sparse, D, setup, lo, hi)
    mask, res = _sparse_inputs(sparse, planes)
    mask, res = np.asarray(mask), np.asarray(res)
    assert mask.shape == (1, H, W, D) and res.shape == (1, H, W, 1)
    valid = sparse[..., 0] > 0
    sums = mask.sum(-1)
    assert np.all(sums[valid] == 1.0) and np.all(sums[~valid] == 0.0)
    assert set(np.unique(mask)) <= {0.0, 1.0}
    assert np.all(res[~valid] == 0)
    idx, r = _encode(sparse, planes)
    np.testing.assert_array_equal(mask.argmax(-1)[valid], np.asarray(idx)[..., 0][valid])
    np.testing.assert_array_equal(res, np.where(valid[..., None], np.asarray(r), 0))


@pytest.mark.parametrize("setup", pr.SETUPS)
def test_relative_planes_hit_sparse_range(setup):
    rng = np.random.default_rng(1)
    sparse = _sparse(rng, 1.0, 30.0, batch=2)
    sparse[1] *= 0.5
    planes = np.asarray(pr.make_planes(sparse, 16, setup, min_depth=0.1, max_depth=80.0))
    for b in range(2):
        v = sparse[b][sparse[b] > 0]
        lo, hi = (v.min(), v.max()) if setup in ("UR", "DR") else (np.float32(0.1), np.float32(80.0))
        assert planes[b, 0] == lo and planes[b, -1] == hi
        if setup[0] == "U":
            np.testing.assert_allclose(np.diff(planes[b]), (hi - lo) / 15, rtol=1e-4)
        else:  # uniform in disparity
            np.testing.assert_allclose(np.diff(1.0 / planes[b].astype(np.float64)),
                                       (1 / hi - 1 / lo) / 15, rtol=1e-4)


@pytest.mark.parametrize("setup", ["UR", "DR"])
@pytest.mark.parametrize("n_valid", [0, 1, 3])
def test_fallback_to_absolute_range(setup, n_valid):
    sparse = np.zeros((1, H, W, 1), np.float32)
    sparse.reshape(-1)[:n_valid] = 4.0  # n_valid points, all the same depth
    planes = np.asarray(pr.make_planes(sparse, 8, setup, min_depth=0.5, max_depth=20.0))
    assert np.all(np.isfinite(planes)) and np.all(np.diff(planes) > 0)
    assert planes[0, 0] == np.float32(0.5) and planes[0, -1] == np.float32(20.0)


def test_jit_and_vmap_match_eager():
    rng = np.random.default_rng(2)
    sparse = _sparse(rng, 1.0, 9.0, batch=3)
    depth = rng.uniform(0.5, 10.0, (3, H, W, 1)).astype(np.float32)
    depth[:, 0, 0] = 0
    for setup in pr.SETUPS:
        planes = pr.make_planes(sparse, 8, setup)
        pj = _make_planes(sparse, 8, setup, 0.1, 10.0)
        np.testing.assert_allclose(np.asarray(planes), np.asarray(pj), rtol=1e-6)
    planes = pr.make_planes(sparse, 8, "DR")
    vp = jax.vmap(lambda s: pr.make_planes(s, 8, "DR"))(sparse[:, None])
    np.testing.assert_allclose(np.asarray(vp)[:, 0], np.asarray(planes), rtol=1e-6)
    # non-uniform planes for the rest
    e_idx, e_r = pr.encode(depth, planes)
    j_idx, j_r = _encode(depth, planes)
    np.testing.assert_array_equal(np.asarray(e_idx), np.asarray(j_idx))
    np.testing.assert_allclose(np.asarray(e_r), np.asarray(j_r), atol=1e-6)
    # vmap over a leading axis of batches of one
    v_idx, v_r = jax.vmap(pr.encode)(depth[:, None], planes[:, None])
    np.testing.assert_array_equal(np.asarray(v_idx)[:, 0], np.asarray(e_idx))
    np.testing.assert_allclose(np.asarray(v_r)[:, 0], np.asarray(e_r), atol=1e-6)
    dec = jax.jit(pr.decode)(e_idx, e_r, planes)
    np.testing.assert_allclose(np.asarray(dec), np.asarray(pr.decode(e_idx, e_r, planes)), rtol=1e-6)
    st_ = jax.jit(pr.d_step)(e_idx, e_r, planes)
    np.testing.assert_allclose(np.asarray(st_), np.asarray(pr.d_step(e_idx, e_r, planes)), rtol=1e-6)
    m, r = _sparse_inputs(sparse, planes)
    m2, r2 = pr.sparse_to_inputs(sparse, planes)
    np.testing.assert_array_equal(np.asarray(m), np.asarray(m2))
    np.testing.assert_allclose(np.asarray(r), np.asarray(r2), atol=1e-6)


def test_bad_arguments_raise():
    planes = np.array([[1.0, 2.0, 3.0]], np.float32)
    d = np.ones((1, H, W, 1), np.float32)
    with pytest.raises(ValueError, match="at least 2"):
        pr.encode(d, planes[:, :1])
    with pytest.raises(ValueError, match="at least 2"):
        pr.make_planes(d, 1)
    with pytest.raises(ValueError, match="rank 4"):
        pr.encode(d[0], planes)
    with pytest.raises(ValueError, match="rank 2"):
        pr.encode(d, planes[0])
    with pytest.raises(ValueError, match="batch"):
        pr.encode(np.ones((2, H, W, 1), np.float32), planes)
    with pytest.raises(ValueError, match="increasing"):
        pr.encode(d, np.array([[1.0, 3.0, 2.0]], np.float32))
    with pytest.raises(ValueError, match="increasing"):
        pr.decode(np.zeros((1, H, W, 1), np.int32), d, np.array([[1.0, 1.0, 2.0]], np.float32))
    with pytest.raises(ValueError, match="NaN"):
        pr.encode(np.full((1, H, W, 1), np.nan, np.float32), planes)
    with pytest.raises(ValueError, match="NaN"):
        pr.make_planes(np.full((1, H, W, 1), np.nan, np.float32), 4)
    with pytest.raises(ValueError, match="NaN"):
        pr.encode(d, np.array([[1.0, np.nan, 3.0]], np.float32))
    with pytest.raises(ValueError, match="setup"):
        pr.make_planes(d, 4, "XX")
    with pytest.raises(ValueError, match="channel"):
        pr.sparse_to_inputs(np.ones((1, H, W, 2), np.float32), planes)
    with pytest.raises(ValueError, match="min_depth"):
        pr.make_planes(d, 4, "DA", min_depth=0.0)
    with pytest.raises(ValueError, match="min_depth"):
        pr.make_planes(d, 4, "UA", min_depth=5.0, max_depth=1.0)
    # static checks still fire under jit
    with pytest.raises(ValueError, match="batch"):
        jax.jit(pr.encode)(np.ones((2, H, W, 1), np.float32), planes)
    with pytest.raises(ValueError, match="at least 2"):
        jax.jit(pr.decode)(np.zeros((1, H, W, 1), np.int32), d, planes[:, :1])
