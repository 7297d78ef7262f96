"""Depth from the PR network outputs (paper eq. 4, 6 and 7).

    D_pred = sum_p d_p sigma(l)_p + r_pred * d_step(p_hat, r_pred),   p_hat = argmax_p sigma(l)_p   (eq. 4 / 6)
    c      = max_p sigma(l)_p                                                                        (eq. 7)

Physical range (prjax's addition): the read-out above can go below zero near the first
plane (``E ~ d_1`` and ``r_pred * d_step ~ -d_step / 2 > d_1``, e.g. UR planes from 0.5 m to
10 m). :func:`read_out` therefore passes it through a smooth floor at ``f = d_1 / 2``,

    D = f + tau * softplus((D_pred - f) / tau),   tau = f / 20,

which is positive, leaves every value above ``d_1`` unchanged to within ``5e-6 d_1`` (the
read-out of a plausible depth is ``>= d_1 - d_step / 2``), and has a non-zero gradient
everywhere (``sigmoid``, not a clip). So the depth always lies in
``(d_1 / 2, d_D + d_step(D) / 2]`` (``r_pred`` is bounded by ``tanh``); ``d_1`` is clamped to
at least :data:`MIN_FLOOR_PLANE` metres.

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


MIN_FLOOR_PLANE = 1e-3   # metres: the floor is at least half of this


def read_out(plane_depth, residual, step, planes):
    """``plane_depth + residual * step`` (eq. 6) through the smooth positive floor of the module docstring."""
    f = 0.5 * jnp.maximum(planes[:, :1, None, None], MIN_FLOOR_PLANE)
    tau = f / 20.0
    return f + tau * jax.nn.softplus((plane_depth + residual * step - f) / tau)


def predict_depth(logits, residual, planes):
    """Eq. 4/6 depth and eq. 7 confidence from logits ``(B,H,W,D)`` and residual ``(B,H,W,1)``.

    Returns a dict: ``depth`` (B,H,W,1) float32 (:func:`read_out`), ``probabilities`` (B,H,W,D)
    float32 (softmax taken in float32 whatever the logits' dtype),
    ``confidence`` (B,H,W,1) = max probability, ``plane_index`` (B,H,W,1)
    int32 = argmax (0-based), ``plane_depth`` (B,H,W,1) = sum_p d_p sigma_p (the planes-only
    read-out) and ``d_step`` (B,H,W,1) = d_step(p_hat, r_pred).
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
        "depth": read_out(expected, residual, step, planes),
        "probabilities": probs,
        "confidence": jnp.max(probs, axis=-1, keepdims=True),
        "plane_index": p_hat,
        "plane_depth": expected,
        "d_step": step,
    }
