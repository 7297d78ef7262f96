"""Depth from the PR network outputs (paper eq. 4, 6 and 7).

    D_pred = sum_p d_p sigma(l)_p + r_pred * d_step(p_hat, r_pred),   p_hat = argmax_p sigma(l)_p   (eq. 4 / 6)
    c      = max_p sigma(l)_p                                                                        (eq. 7)

``logits`` are the (refined, eq. 6) classification logits. ``d_step`` follows
``prjax.pr.d_step`` (eq. 1), so non-uniform planes (DR/DA) use the step on the
side ``r_pred`` points to; at the edge planes (``p_hat = 1`` with ``r < 0``,
``p_hat = D`` with ``r >= 0``) the one existing neighbour step is used.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from prjax import pr


def predict_depth(logits, residual, planes):
    """Eq. 4/6 depth and eq. 7 confidence from logits ``(B,H,W,D)`` and residual ``(B,H,W,1)``.

    Returns a dict: ``depth`` (B,H,W,1) float32, ``probabilities`` (B,H,W,D)
    float32 (softmax taken in float32 whatever the logits' dtype),
    ``confidence`` (B,H,W,1) = max probability, ``plane_index`` (B,H,W,1)
    int32 = argmax (0-based).
    """
    if np.ndim(logits) != 4:
        raise ValueError(f"logits must have rank 4 (B, H, W, D), got shape {np.shape(logits)}")
    b, h, w, d = np.shape(logits)
    if np.shape(residual) != (b, h, w, 1):
        raise ValueError(f"residual must have shape {(b, h, w, 1)}, got {np.shape(residual)}")
    pr._check_planes(planes, b)
    if np.shape(planes)[1] != d:
        raise ValueError(f"logits have {d} channels but there are {np.shape(planes)[1]} planes")
    return _predict_depth(jnp.asarray(logits), jnp.asarray(residual), jnp.asarray(planes, jnp.float32))


@jax.jit
def _predict_depth(logits, residual, planes):
    probs = jax.nn.softmax(logits.astype(jnp.float32), axis=-1)
    residual = residual.astype(jnp.float32)
    expected = jnp.sum(probs * planes[:, None, None, :], axis=-1, keepdims=True)
    p_hat = jnp.argmax(probs, axis=-1)[..., None].astype(jnp.int32)
    step = pr._d_step(p_hat, residual, planes)
    return {
        "depth": expected + residual * step,
        "probabilities": probs,
        "confidence": jnp.max(probs, axis=-1, keepdims=True),
        "plane_index": p_hat,
    }
