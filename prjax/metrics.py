"""Depth-completion metrics: per image on device, aggregated over a dataset on the host.

Per image (over pixels with valid gt: ``gt > 0`` and, if given, ``gt <= max_depth``):
    rmse  = sqrt(mean((pred - gt)^2))            m
    mae   = mean(|pred - gt|)                    m
    irmse = sqrt(mean((1/pred - 1/gt)^2))        1/m
    imae  = mean(|1/pred - 1/gt|)                1/m
    rel   = mean(|pred - gt| / gt)
    delta_k = fraction with max(pred/gt, gt/pred) < 1.25^k,  k = 1, 2, 3
Inverse metrics and the delta ratios use ``max(pred, PRED_EPS)`` (1 mm), so a
prediction <= 0 gives a large but finite error instead of inf/NaN.
An image with no valid pixel gets ``num_valid = 0`` and 0 for every metric;
``MetricAccumulator`` leaves such images out. Dataset numbers are the mean of
the per-image values (the KITTI devkit convention).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

PRED_EPS = 1e-3  # metres; floor for pred in the inverse metrics and delta ratios
METRIC_KEYS = ("rmse", "mae", "irmse", "imae", "rel", "delta1", "delta2", "delta3")


def depth_metrics(pred, gt, max_depth=None):
    """Per-image metrics, each a ``(B,)`` float32 array in SI units, plus ``num_valid`` (pixel count).

    ``pred`` and ``gt`` are ``(B,H,W,1)`` depth in metres; jit-able.
    """
    if np.ndim(pred) != 4 or np.shape(pred) != np.shape(gt):
        raise ValueError(f"pred {np.shape(pred)} and gt {np.shape(gt)} must be equal (B,H,W,1) shapes")
    md = jnp.asarray(np.inf if max_depth is None else max_depth, jnp.float32)
    return _depth_metrics(jnp.asarray(pred, jnp.float32), jnp.asarray(gt, jnp.float32), md)


@jax.jit
def _depth_metrics(pred, gt, max_depth):
    b = pred.shape[0]
    valid = (gt > 0) & (gt <= max_depth)
    valid = valid.reshape(b, -1)
    pred = pred.reshape(b, -1)
    gt = gt.reshape(b, -1)
    n = jnp.sum(valid, axis=1)
    denom = jnp.maximum(n, 1).astype(jnp.float32)

    def mean(x):
        return jnp.sum(jnp.where(valid, x, 0.0), axis=1) / denom

    safe_gt = jnp.where(valid, gt, 1.0)
    safe_pred = jnp.maximum(pred, PRED_EPS)
    err = pred - gt
    ierr = 1.0 / safe_pred - 1.0 / safe_gt
    ratio = jnp.maximum(safe_pred / safe_gt, safe_gt / safe_pred)
    out = {
        "rmse": jnp.sqrt(mean(err * err)),
        "mae": mean(jnp.abs(err)),
        "irmse": jnp.sqrt(mean(ierr * ierr)),
        "imae": mean(jnp.abs(ierr)),
        "rel": mean(jnp.abs(err) / safe_gt),
        "delta1": mean((ratio < 1.25).astype(jnp.float32)),
        "delta2": mean((ratio < 1.25 ** 2).astype(jnp.float32)),
        "delta3": mean((ratio < 1.25 ** 3).astype(jnp.float32)),
        "num_valid": n.astype(jnp.int32),
    }
    return out


class MetricAccumulator:
    """Streaming (sum, count) of per-image metrics on the host; images with ``num_valid == 0`` are skipped.

    ``update(depth_metrics(...))`` per batch, ``result()`` -> dict of the
    per-image means (NaN for every key while ``count == 0``).
    """

    def __init__(self):
        self.sums: dict[str, float] = {}
        self.count = 0

    def update(self, per_image: dict) -> None:
        nv = np.asarray(per_image["num_valid"]).reshape(-1)
        keep = nv > 0
        for k, v in per_image.items():
            if k == "num_valid":
                continue
            v = np.asarray(v, np.float64).reshape(-1)
            if v.shape != nv.shape:
                raise ValueError(f"metric {k!r} has {v.shape[0]} values for {nv.shape[0]} images")
            self.sums[k] = self.sums.get(k, 0.0) + float(v[keep].sum())
        self.count += int(keep.sum())

    def merge(self, other: "MetricAccumulator") -> None:
        """Add another accumulator's sums and count (e.g. from another process)."""
        for k, v in other.sums.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += other.count

    def result(self) -> dict:
        if self.count == 0:
            return {k: float("nan") for k in (self.sums or dict.fromkeys(METRIC_KEYS))}
        return {k: v / self.count for k, v in self.sums.items()}


def to_kitti_units(metrics: dict) -> dict:
    """KITTI table units: rmse/mae in mm, irmse/imae in 1/km; other keys unchanged."""
    out = dict(metrics)
    for k in ("rmse", "mae", "irmse", "imae"):
        if k in out:
            out[k] = out[k] * 1000.0
    return out


def to_nyu_units(metrics: dict) -> dict:
    """NYU table units: rmse/mae in m, rel as a fraction, deltas in %; other keys unchanged."""
    out = dict(metrics)
    for k in ("delta1", "delta2", "delta3"):
        if k in out:
            out[k] = out[k] * 100.0
    return out
