"""Tests for prjax.losses (sec. 3.5); expected values worked out by hand in the comments."""
import functools

import jax
import numpy as np
import pytest

from prjax import losses
from prjax import model as model_lib
from prjax.config import base_config

PLANES = np.array([[1.0, 2.0, 3.0]], np.float32)  # uniform, d_step = 1
# gt 2x2: 1.2 -> (plane 0, r .2) ; 2.6 -> (plane 2, r -.4) ; 0 invalid ; 3.0 -> (plane 2, r 0)
GT = np.array([[1.2, 2.6], [0.0, 3.0]], np.float32).reshape(1, 2, 2, 1)


def _log(p):
    return np.log(np.asarray(p, np.float64)).astype(np.float32).reshape(1, 2, 2, 3)


def _outputs():
    return {
        # |err| at valid pixels: .2, .6, .5 (invalid pixel: huge error, must be ignored)
        "depth": np.array([[1.0, 2.0], [50.0, 3.5]], np.float32).reshape(1, 2, 2, 1),
        # CE at the targets: -ln .5, -ln .5, -ln .8  -> sum ln 5
        "logits": _log([[0.5, 0.25, 0.25], [0.2, 0.3, 0.5], [1e-6, 0.5, 0.5 - 1e-6], [0.1, 0.1, 0.8]]),
        # CE: -ln .8, -ln .5, -ln .4 -> sum ln(1.25 * 2 * 2.5) = ln 6.25 ; confidence .8, .5, .5
        "refined_logits": _log([[0.8, 0.1, 0.1], [0.25, 0.25, 0.5], [1e-6, 0.5, 0.5 - 1e-6],
                                [0.1, 0.5, 0.4]]),
        # |r_gt - r_pred|: |.2 - 0| = .2, |-.4 + .1| = .3, |0 - .25| = .25
        "residual": np.array([[0.0, -0.1], [0.4, 0.25]], np.float32).reshape(1, 2, 2, 1),
    }


WANT_DEPTH = (0.2 + 0.6 + 0.5) / 3
WANT_CE = np.log(5.0) / 3
WANT_CE_REF = np.log(6.25) / 3
WANT_RES_CONF = (0.8 * 0.2 + 0.5 * 0.3 + 0.5 * 0.25) / 3   # confidence of the refined volume
WANT_RES_PLAIN = (0.2 + 0.3 + 0.25) / 3


@pytest.mark.parametrize("use_confidence", [True, False])
def test_pr_loss_hand_computed(use_confidence):
    fn = jax.jit(functools.partial(losses.pr_loss, num_planes=3, ce_weight=0.7,
                                   use_confidence=use_confidence))
    loss, terms = fn(_outputs(), GT, PLANES)
    want_res = WANT_RES_CONF if use_confidence else WANT_RES_PLAIN
    np.testing.assert_allclose(float(terms["depth_l1"]), WANT_DEPTH, rtol=1e-5)
    np.testing.assert_allclose(float(terms["ce"]), WANT_CE, rtol=1e-5)
    np.testing.assert_allclose(float(terms["ce_refined"]), WANT_CE_REF, rtol=1e-5)
    np.testing.assert_allclose(float(terms["residual"]), want_res, rtol=1e-5)
    want = WANT_DEPTH + 0.7 * WANT_CE + WANT_CE_REF + want_res / 3
    np.testing.assert_allclose(float(loss), want, rtol=1e-5)
    np.testing.assert_allclose(float(terms["loss"]), want, rtol=1e-5)
    assert set(terms) == {"loss", "depth_l1", "ce", "ce_refined", "residual"}


def test_ce_weight_is_lambda():
    _, t1 = losses.pr_loss(_outputs(), GT, PLANES, num_planes=3, ce_weight=0.0)
    l2, _ = losses.pr_loss(_outputs(), GT, PLANES, num_planes=3, ce_weight=2.0)
    np.testing.assert_allclose(float(l2) - float(t1["loss"]), 2.0 * WANT_CE, rtol=1e-5)


def test_no_valid_pixel_is_finite_zero():
    gt = np.zeros_like(GT)
    fn = functools.partial(losses.pr_loss, num_planes=3)
    loss, terms = jax.jit(fn)(_outputs(), gt, PLANES)
    for k, v in terms.items():
        assert float(v) == 0.0, k
    grads = jax.jit(jax.grad(lambda o: fn(o, gt, PLANES)[0]))(_outputs())
    for k, g in grads.items():
        assert np.all(np.isfinite(g)) and np.all(np.asarray(g) == 0), k
    l, t = jax.jit(losses.regression_loss)({"depth": _outputs()["depth"]}, gt)
    assert float(l) == 0.0
    g = jax.grad(lambda d: losses.regression_loss({"depth": d}, gt)[0])(_outputs()["depth"])
    assert np.all(np.isfinite(g))


def test_confidence_passes_no_gradient():
    fn = functools.partial(losses.pr_loss, num_planes=3, use_confidence=True)

    def residual_term(refined, residual):
        o = dict(_outputs(), refined_logits=refined, residual=residual)
        return fn(o, GT, PLANES)[1]["residual"]

    o = _outputs()
    g_logits, g_res = jax.grad(residual_term, argnums=(0, 1))(o["refined_logits"], o["residual"])
    assert np.all(np.asarray(g_logits) == 0.0)      # stop_gradient on c
    # dL_R/dr_pred = c * sign(r_pred - r_gt) / N_valid: pixel (0,0): .8 * (-1) / 3
    np.testing.assert_allclose(np.asarray(g_res)[0, 0, 0, 0], -0.8 / 3, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(g_res)[0, 1, 0, 0], 0.0)  # invalid pixel


def test_regression_loss_hand_computed():
    loss, terms = jax.jit(losses.regression_loss)({"depth": _outputs()["depth"]}, GT)
    np.testing.assert_allclose(float(loss), WANT_DEPTH, rtol=1e-5)
    assert set(terms) == {"loss", "depth_l1"}


def test_compute_loss_dispatch():
    cfg = base_config()
    cfg.unlock()
    cfg.model.num_planes = 3
    cfg.loss.ce_weight = 0.5
    cfg.loss.use_confidence = False
    loss, terms = model_lib.compute_loss(_outputs(), GT, PLANES, cfg.loss, cfg.model)
    np.testing.assert_allclose(float(loss), WANT_DEPTH + 0.5 * WANT_CE + WANT_CE_REF + WANT_RES_PLAIN / 3,
                               rtol=1e-5)
    jitted = jax.jit(lambda o, g, p: model_lib.compute_loss(o, g, p, cfg.loss, cfg.model))
    np.testing.assert_allclose(float(jitted(_outputs(), GT, PLANES)[0]), float(loss), rtol=1e-6)
    cfg.model.name = "regression"
    loss, terms = model_lib.compute_loss({"depth": _outputs()["depth"]}, GT, PLANES, cfg.loss, cfg.model)
    np.testing.assert_allclose(float(loss), WANT_DEPTH, rtol=1e-5)
    cfg.model.name = "nope"
    with pytest.raises(ValueError, match="nope"):
        model_lib.compute_loss(_outputs(), GT, PLANES, cfg.loss, cfg.model)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="num_planes"):
        losses.pr_loss(_outputs(), GT, PLANES, num_planes=4)
    with pytest.raises(ValueError, match="gt"):
        losses.pr_loss(_outputs(), GT[0], PLANES, num_planes=3)
    bad = dict(_outputs(), residual=np.zeros((1, 2, 2, 2), np.float32))
    with pytest.raises(ValueError, match="residual"):
        losses.pr_loss(bad, GT, PLANES, num_planes=3)
