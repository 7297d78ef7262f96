"""Training losses (paper sec. 3.5).

    L   = L_D + L_P + L_R / D
    L_D = |D_gt - D_pred|                                          (L1 on depth)
    L_P = lambda H(P_gt, l) + H(P_gt, l_refined)                   (cross-entropy, lambda = ce_weight)
    L_R = c * |r_gt - r_pred|                                      (confidence-weighted L1 on the residual)

(prjax's option ``model.prior_gate`` adds ``L_G``, an L1 on the gated depth: :func:`add_gate_loss`.)

``(P_gt, r_gt) = prjax.pr.encode(gt, planes)``. Every term is a mean over the
pixels with valid ground truth (``gt > 0``); a batch without any valid pixel
gives 0 for every term (finite, with finite zero gradients), not NaN.

Confidence (eq. 7): ``c = max_p softmax(refined_logits)_p``, i.e. taken from
the final probability volume (the one the depth and the model's
``"confidence"`` output are computed from), recomputed here from
``outputs["refined_logits"]``. It is wrapped in ``stop_gradient``: the paper
uses ``c`` as a per-pixel *weight* and says nothing about differentiating it;
letting gradients through would let the network lower ``L_R`` simply by
becoming less confident (flattening the softmax), which works directly
against ``L_P``. With ``stop_gradient``, ``L_R`` has no gradient wrt the
logits. ``use_confidence=False`` gives the plain L1 residual loss (ablation).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from prjax import depth as depth_lib
from prjax import pr

RESIDUAL_FROM_DEPTH = ("all", "reachable")
RESIDUAL_TARGETS = ("nearest_plane", "readout")
# the readout target is kept inside the open range of r_pred = tanh(.) / 2, so that L1 never pushes
# the tanh towards its asymptote
_TARGET_BOUND = 0.49


def _valid(gt):
    if np.ndim(gt) != 4 or np.shape(gt)[-1] != 1:
        raise ValueError(f"gt must have shape (B, H, W, 1), got {np.shape(gt)}")
    return jnp.asarray(gt, jnp.float32)


def _masked_mean(x, valid, denom):
    return jnp.sum(jnp.where(valid > 0, x, 0.0)) / denom


def _check_same(name, x, shape):
    if np.shape(x) != tuple(shape):
        raise ValueError(f"outputs[{name!r}] must have shape {tuple(shape)}, got {np.shape(x)}")


def _cross_entropy(logits, target):
    """Per-pixel H(P_gt, l) = -log softmax(l)[target], (B,H,W,1); float32."""
    logp = jax.nn.log_softmax(jnp.asarray(logits).astype(jnp.float32), axis=-1)
    return -jnp.take_along_axis(logp, target, axis=-1)


def pr_loss(outputs: dict, gt, planes, *, num_planes: int, ce_weight: float = 0.7,
            use_confidence: bool = True, residual_from_depth: str = "all", residual_target: str = "nearest_plane"):
    """PR-Net loss ``L = L_D + ce_weight*CE(l) + CE(l_refined) + L_R / D`` (sec. 3.5).

    ``outputs`` needs ``depth`` (B,H,W,1), ``logits`` and ``refined_logits``
    (B,H,W,D; ``logits`` stands in when ``refined_logits`` is absent) and
    ``residual`` (B,H,W,1). Returns ``(loss, terms)``; ``terms`` holds the
    unweighted means ``depth_l1``, ``ce`` (initial logits), ``ce_refined``,
    ``residual`` (L_R) and ``loss``.

    ``residual_from_depth`` chooses which pixels' depth loss L_D trains the residual branch:
    ``"all"`` (the paper) or ``"reachable"`` (prjax's option): only where the planes-only depth
    ``E = sum_p d_p sigma_p`` is within half a plane step of the ground truth, i.e. where some
    residual in (-1/2, 1/2) can make the depth right. Elsewhere L_D's pull on ``r_pred`` is
    ``d_step * sign(error)`` towards a bound the residual cannot pass, which drives its ``tanh``
    into saturation (``pretrained/RESEARCH.md``); there the plane classification has to move
    instead. The loss value is the same either way (``outputs`` then also needs
    ``plane_depth`` and ``d_step``, as :func:`prjax.depth.predict_depth` gives them).

    ``residual_target`` is what L_R pulls ``r_pred`` towards: ``"nearest_plane"`` (the paper's
    ``r_gt`` of ``encode(gt)``, relative to the nearest plane) or ``"readout"`` (prjax's option): the
    residual that makes the paper's read-out exact, ``(gt - E) / d_step(p_hat)`` (clipped to
    +-0.49, E and d_step without gradient). The read-out adds ``r_pred * d_step`` to the soft
    expectation ``E``, not to ``d_p_hat``; wherever the softmax is not one-hot the two targets
    differ, and L_D and the paper's L_R then pull the residual towards different values
    (``pretrained/RESEARCH.md``). With ``"readout"`` both agree.
    """
    if residual_from_depth not in RESIDUAL_FROM_DEPTH:
        raise ValueError(f"residual_from_depth must be one of {RESIDUAL_FROM_DEPTH}, got {residual_from_depth!r}")
    if residual_target not in RESIDUAL_TARGETS:
        raise ValueError(f"residual_target must be one of {RESIDUAL_TARGETS}, got {residual_target!r}")
    gt = _valid(gt)
    b, h, w, _ = gt.shape
    pr._check_planes(planes, b)
    if num_planes != np.shape(planes)[1]:
        raise ValueError(f"num_planes={num_planes} but planes has D={np.shape(planes)[1]}")
    logits = outputs["logits"]
    refined = outputs.get("refined_logits", logits)
    _check_same("depth", outputs["depth"], (b, h, w, 1))
    _check_same("residual", outputs["residual"], (b, h, w, 1))
    _check_same("logits", logits, (b, h, w, num_planes))
    _check_same("refined_logits", refined, (b, h, w, num_planes))
    depth = jnp.asarray(outputs["depth"])
    r_target = None
    if residual_from_depth == "reachable" or residual_target == "readout":
        for k in ("plane_depth", "d_step"):
            _check_same(k, outputs[k], (b, h, w, 1))
        e = jax.lax.stop_gradient(jnp.asarray(outputs["plane_depth"], jnp.float32))
        step = jax.lax.stop_gradient(jnp.asarray(outputs["d_step"], jnp.float32))
        if residual_target == "readout":
            r_target = jnp.clip((gt - e) / step, -_TARGET_BOUND, _TARGET_BOUND)
        if residual_from_depth == "reachable":
            r = jnp.asarray(outputs["residual"], jnp.float32)
            reachable = jnp.abs(gt - e) < 0.5 * step
            depth = depth_lib.read_out(jnp.asarray(outputs["plane_depth"], jnp.float32),
                                       jnp.where(reachable, r, jax.lax.stop_gradient(r)), step,
                                       jnp.asarray(planes, jnp.float32))
    return _pr_loss(depth, jnp.asarray(logits), jnp.asarray(refined),
                    jnp.asarray(outputs["residual"]), gt, jnp.asarray(planes, jnp.float32),
                    jnp.asarray(ce_weight, jnp.float32), r_target, int(num_planes), bool(use_confidence))


@functools.partial(jax.jit, static_argnums=(8, 9))
def _pr_loss(depth, logits, refined, r_pred, gt, planes, ce_weight, r_target, num_planes, use_confidence):
    valid = (gt > 0).astype(jnp.float32)
    denom = jnp.maximum(jnp.sum(valid), 1.0)
    p_gt, r_gt = pr._encode(gt, planes)
    if r_target is not None:
        r_gt = r_target
    depth = depth.astype(jnp.float32)
    r_pred = r_pred.astype(jnp.float32)

    depth_l1 = _masked_mean(jnp.abs(gt - depth), valid, denom)
    ce = _masked_mean(_cross_entropy(logits, p_gt), valid, denom)
    ce_refined = _masked_mean(_cross_entropy(refined, p_gt), valid, denom)
    res_err = jnp.abs(r_gt - r_pred)
    if use_confidence:
        probs = jax.nn.softmax(jnp.asarray(refined).astype(jnp.float32), axis=-1)
        conf = jax.lax.stop_gradient(jnp.max(probs, axis=-1, keepdims=True))
        res_err = conf * res_err
    residual = _masked_mean(res_err, valid, denom)

    loss = depth_l1 + ce_weight * ce + ce_refined + residual / num_planes
    terms = {"loss": loss, "depth_l1": depth_l1, "ce": ce, "ce_refined": ce_refined,
             "residual": residual}
    return loss, terms


def add_gate_loss(loss, terms: dict, depth, gt):
    """``model.prior_gate`` (prjax's option): ``loss + L_G``, ``L_G = |D_gt - D|`` on the gated depth
    ``D = prior + g (D_pred - prior)`` (the paper's loss above trains the PR read-out ``D_pred`` itself; L_G
    trains the per-pixel blend ``g``, and through it the read-out where ``g`` > 0). ``terms`` gains
    ``gate_l1`` and the new ``loss``."""
    gate_l1 = regression_loss({"depth": depth}, gt)[0]
    total = loss + gate_l1
    return total, dict(terms, gate_l1=gate_l1, loss=total)


def regression_loss(outputs: dict, gt):
    """Direct-regression baseline: masked L1 on depth, mean over valid gt. Returns ``(loss, terms)``."""
    gt = _valid(gt)
    _check_same("depth", outputs["depth"], gt.shape)
    return _regression_loss(jnp.asarray(outputs["depth"]), gt)


@jax.jit
def _regression_loss(depth, gt):
    valid = (gt > 0).astype(jnp.float32)
    denom = jnp.maximum(jnp.sum(valid), 1.0)
    l1 = _masked_mean(jnp.abs(gt - depth.astype(jnp.float32)), valid, denom)
    return l1, {"loss": l1, "depth_l1": l1}
