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

Measured points beyond the model's range (prjax's decision, issue 22). The read-out above can only
produce depths in the *range* of a frame's planes,

    [max(d_1 - s_1 / 2, d_1 / 2),  d_D + s_D / 2],   s_1 = d_2 - d_1,  s_D = d_D - d_{D-1}

(:func:`model_range`), and a sparse point outside ``[d_1, d_D]`` enters the network clipped to the end
plane (``pr.encode``). With UR/DR planes (from each frame's own points) every point is in range; with
UA/DA, or a UR/DR frame whose points give no usable range (one distinct depth: the fallback
``min_depth..max_depth``), points beyond it cannot be reached - the shipped indoor model turned 500
points at 20 m into <= 10.07 m. prjax then trusts the measurement where the model cannot follow it:

* **at** a valid sparse point beyond the range, the output depth is the measured value
  (:func:`keep_measured`, applied by :func:`prjax.readout.inference_fn` - predict, evaluate, robustness -
  and by the exported function; not in training, whose loss needs the network's own read-out);
* **near** it (every other pixel, neighbours included) the output stays the network's read-out, inside
  the range: prjax does not extrapolate a value the network cannot represent to pixels nobody measured.

The commands say so: a ``warning:`` line with the share of the points beyond the range and the range
itself (predict per frame, evaluate over the split), the same figures in ``predictions.json``
(``beyond_range`` per frame) and in evaluate's ``metrics.json`` and table (:func:`beyond_range`).
Plane depth, confidence and plane index are not changed.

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
from prjax.errors import DataError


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


# ============================================================================ a broken network's output
def check_finite(depth, where: str) -> None:
    """Raise a one-line :class:`DataError` if the host array ``depth`` holds NaN or inf (a broken checkpoint:
    its numbers must never reach a table or a file as if they were depths). ``where``: the frame, for the message."""
    bad = int(np.size(depth) - np.count_nonzero(np.isfinite(depth)))
    if bad:
        raise DataError(f"the network produced non-finite depth (NaN or inf) at {bad} of {np.size(depth)} pixels "
                        f"of {where} (a broken checkpoint?)")


# ============================================================================ points beyond the range
def model_range(planes):
    """``(lo, hi)``, each (B,): the depths the read-out can produce for planes ``(B, D)`` (module docstring)."""
    planes = jnp.asarray(planes, jnp.float32)
    lo = jnp.maximum(planes[:, 0] - 0.5 * (planes[:, 1] - planes[:, 0]), 0.5 * planes[:, 0])
    hi = planes[:, -1] + 0.5 * (planes[:, -1] - planes[:, -2])
    return lo, hi


def beyond_range_mask(sparse, planes):
    """(B, H, W, 1) bool: the valid (> 0) sparse points outside :func:`model_range`."""
    sparse = jnp.asarray(sparse, jnp.float32)
    lo, hi = model_range(planes)
    return (sparse > 0) & ((sparse < lo[:, None, None, None]) | (sparse > hi[:, None, None, None]))


def keep_measured(depth, sparse, planes):
    """``depth`` (B, H, W, 1) with the measured value at every sparse point beyond the model's range
    (and the network's read-out everywhere else; module docstring)."""
    return jnp.where(beyond_range_mask(sparse, planes), jnp.asarray(sparse, jnp.float32), depth)


def beyond_range(sparse, planes) -> list[dict]:
    """Per sample (host numbers): ``points`` beyond the range, ``of`` (valid points), ``share`` and
    ``range_m`` ([lo, hi] of :func:`model_range`) and ``planes_m`` ([d_1, d_D])."""
    mask = np.asarray(beyond_range_mask(sparse, planes))
    valid = np.asarray(sparse) > 0
    lo, hi = (np.asarray(x) for x in model_range(planes))
    p = np.asarray(planes, np.float64)
    out = []
    for i in range(mask.shape[0]):
        n, of = int(mask[i].sum()), int(valid[i].sum())
        out.append({"points": n, "of": of, "share": n / of if of else 0.0,
                    "range_m": [round(float(lo[i]), 4), round(float(hi[i]), 4)],
                    "planes_m": [round(float(p[i, 0]), 4), round(float(p[i, -1]), 4)]})
    return out


def describe_beyond_range(rec: dict) -> str:
    """'500 of 500 sparse points (100.0 %) lie beyond the model's range 0.05-10.71 m (...)' for one record
    of :func:`beyond_range` (or a sum of several with ``range_m`` of one of them)."""
    lo, hi = rec["range_m"]
    d1, dd = rec["planes_m"]
    return (f"{rec['points']} of {rec['of']} sparse points ({100 * rec['share']:.1f} %) lie beyond the model's "
            f"range {lo:.2f}-{hi:.2f} m (its depth planes span {d1:.2f}-{dd:.2f} m); the output keeps their "
            "measured values at those pixels")
