"""prjax.prior.pyramid_fill (push-pull interpolation), the prior input of PRNet and the positive depth
floor of prjax.depth: hand-made cases and properties."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prjax import depth as depth_lib
from prjax import losses, pr
from prjax import prior as prior_lib

fill = jax.jit(prior_lib.pyramid_fill)


def _sparse(h, w, points):
    s = np.zeros((1, h, w, 1), np.float32)
    for (y, x), v in points.items():
        s[0, y, x, 0] = v
    return s


def test_measured_pixels_exact_and_values_in_range():
    rng = np.random.default_rng(0)
    s = np.where(rng.random((2, 37, 51, 1)) < 0.03, rng.uniform(0.5, 9.0, (2, 37, 51, 1)), 0).astype(np.float32)
    d, support = (np.asarray(a) for a in fill(s))
    m = s > 0
    np.testing.assert_array_equal(d[m], s[m])
    for b in range(2):
        v = s[b][s[b] > 0]
        assert d[b].min() >= v.min() - 1e-5 and d[b].max() <= v.max() + 1e-5
    assert (support[m] == 0).all() and (support[~m] > 0).all() and support.max() <= 1


def test_one_point_fills_everything_and_no_point_gives_zero():
    d, support = fill(_sparse(20, 30, {(3, 7): 2.5}))
    np.testing.assert_allclose(np.asarray(d), 2.5, rtol=1e-6)
    d, support = fill(np.zeros((1, 20, 30, 1), np.float32))
    assert float(jnp.abs(d).max()) == 0.0 and float(support.min()) == 1.0


def test_samples_are_independent():
    a = _sparse(16, 16, {(2, 2): 1.0, (12, 12): 3.0})
    b = _sparse(16, 16, {(5, 9): 7.0})
    both = np.concatenate([a, b])
    np.testing.assert_allclose(np.asarray(fill(both)[0][0]), np.asarray(fill(a)[0][0]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(fill(both)[0][1]), 7.0, rtol=1e-6)


def test_a_plane_sampled_on_a_grid_is_interpolated_closely():
    h, w = 48, 64
    yy, xx = np.mgrid[0:h, 0:w]
    ramp = (1.0 + 0.05 * xx + 0.02 * yy).astype(np.float32)
    s = np.zeros((1, h, w, 1), np.float32)
    s[0, ::6, ::6, 0] = ramp[::6, ::6]
    d = np.asarray(fill(s)[0])[0, ..., 0]
    inside = (slice(0, 43), slice(0, 61))            # within the hull of the samples
    err = np.abs(d[inside] - ramp[inside])
    # the push-pull blend is not exactly linear, but close: 5 % of the ramp's 4 m span
    assert err.max() < 0.2 and err.mean() < 0.05, (err.max(), err.mean())


def test_num_levels():
    assert prior_lib.num_levels(1, 1) == 0
    assert prior_lib.num_levels(2, 3) == 2          # 3 -> 2 -> 1
    assert prior_lib.num_levels(480, 640) == 10


# ------------------------------------------------------------------ the positive floor of the read-out
@settings(max_examples=60, deadline=None)
@given(d1=st.floats(0.01, 20.0), span=st.floats(0.05, 80.0), n=st.integers(2, 16), seed=st.integers(0, 1000))
def test_depth_is_positive_and_bounded(d1, span, n, seed):
    rng = np.random.default_rng(seed)
    planes = np.linspace(d1, d1 + span, n, dtype=np.float32)[None]
    logits = rng.normal(0, 4, (1, 3, 5, n)).astype(np.float32)
    r = rng.uniform(-0.5, 0.5, (1, 3, 5, 1)).astype(np.float32)
    out = depth_lib.predict_depth(logits, r, planes)
    d = np.asarray(out["depth"])
    step = float(planes[0, 1] - planes[0, 0])
    assert (d > 0).all() and (d >= 0.5 * d1 * (1 - 1e-6)).all()
    assert (d <= planes[0, -1] + 0.5 * step + 1e-4 * planes[0, -1]).all()
    raw = np.asarray(out["plane_depth"] + r * out["d_step"])
    above = raw >= d1
    np.testing.assert_allclose(d[above], raw[above], rtol=1e-5)       # the paper's value where it is plausible


def test_below_the_floor_every_output_still_gets_gradient():
    """Planes 0.5..10 m (UR, 8 planes: d_step 1.36 m > d_1): argmax at the first plane with r = -0.5 reads
    out below zero; the floor keeps the depth positive and the residual and logits still get gradient."""
    planes = jnp.linspace(0.5, 10.0, 8)[None].astype(jnp.float32)
    logits = jnp.zeros((1, 1, 2, 8)).at[..., 0].set(8.0)
    r = jnp.full((1, 1, 2, 1), -0.5)
    gt = jnp.full((1, 1, 2, 1), 0.7)

    def loss(logits, r):
        out = depth_lib.predict_depth(logits, r, planes)
        outputs = dict(out, logits=logits, refined_logits=logits, residual=r)
        return losses.pr_loss(outputs, gt, planes, num_planes=8)[0]

    out = depth_lib.predict_depth(logits, r, planes)
    assert float(out["plane_depth"][0, 0, 0, 0] + r[0, 0, 0, 0] * out["d_step"][0, 0, 0, 0]) < 0
    assert float(out["depth"].min()) >= 0.25 * (1 - 1e-6)         # the floor d_1 / 2 (float32: not above it)
    g_logits, g_r = jax.grad(loss, argnums=(0, 1))(logits, r)
    assert np.all(np.abs(np.asarray(g_r)) > 0) and np.all(np.isfinite(np.asarray(g_r)))
    assert np.abs(np.asarray(g_logits)).sum() > 0


def test_reachable_gating_keeps_the_loss_value_and_stops_the_far_pull():
    """loss.residual_from_depth='reachable': same loss value; L_D no longer pushes the residual of a pixel
    whose planes-only depth is more than half a step off."""
    planes = jnp.asarray([[1.0, 2.0, 3.0]])
    logits = jnp.zeros((1, 1, 2, 3)).at[0, 0, 0, 0].set(6.0).at[0, 0, 1, 1].set(6.0)
    r = jnp.zeros((1, 1, 2, 1))
    gt = jnp.asarray([[[[2.9], [2.1]]]])    # pixel 0: E ~ 1 m, 1.9 m off (unreachable); pixel 1: E ~ 2 m, reachable

    def loss(r, mode, use_confidence=False):
        out = dict(depth_lib.predict_depth(logits, r, planes), logits=logits, refined_logits=logits, residual=r)
        return losses.pr_loss(out, gt, planes, num_planes=3, use_confidence=use_confidence,
                              residual_from_depth=mode)[0]

    assert float(loss(r, "all")) == pytest.approx(float(loss(r, "reachable")), rel=1e-6)
    g_all = np.asarray(jax.grad(loss)(r, "all"))[0, 0, :, 0]
    g_reach = np.asarray(jax.grad(loss)(r, "reachable"))[0, 0, :, 0]
    # pixel 0: only L_R's pull remains (|r_gt - r| / D / num_valid: r_gt of 2.9 m is -0.1 -> +1/3/2 sign)
    assert abs(g_reach[0]) < abs(g_all[0]) and g_reach[0] == pytest.approx(1 / 3 / 2, rel=1e-3)
    assert g_reach[1] == pytest.approx(g_all[1], rel=1e-5)         # the reachable pixel is untouched
    with pytest.raises(ValueError, match="residual_from_depth"):
        loss(r, "some")


def test_prior_inputs_are_a_pr_encoding_of_the_fill():
    from prjax.model import prior_inputs

    s = _sparse(16, 24, {(2, 3): 1.0, (10, 20): 4.0, (14, 5): 2.5})
    planes = pr.make_planes(s, 4, "UR")
    x = np.asarray(jax.jit(prior_inputs)(jnp.asarray(s), planes))
    assert x.shape == (1, 16, 24, 4 + 2)
    np.testing.assert_allclose(x[..., :4].sum(-1), 1.0)            # one plane per pixel (the fill is dense)
    dense = np.asarray(fill(s)[0])
    np.testing.assert_allclose(np.asarray(pr.decode(np.argmax(x[..., :4], -1)[..., None], x[..., 4:5], planes)),
                               dense, rtol=1e-5)
