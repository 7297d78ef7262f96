"""Protocol 5 of the robustness report: the calibration of PR-Net's confidence (its maximum softmax
probability over the depth planes, eq. 7).

**Sparsification and AUSE.** Over the valid pixels of a frame, with per-pixel error ``e =
pred - gt``: remove the fraction ``f`` = 0, 0.01, ..., 0.99 of the pixels the network is least
confident about (the lowest ``confidence`` first) and take the RMSE of the rest; the oracle
removes the largest ``|e|`` first, the random order is a seeded permutation. Curves are divided
by the RMSE of all pixels (their value at ``f = 0``) so that they start at 1. **AUSE** = the area
between the network's curve and the oracle's over [0, 1), as the left Riemann sum with step 0.01:
``AUSE = 0.01 * sum_f (curve(f) - oracle(f))`` (0 = the confidence orders the pixels exactly as
their true errors; the report also gives it in the table unit, without the normalisation).
**AURG** = the same area between the random curve and the network's (> 0: better than random).
Both are per frame, then averaged (the same as the area of the averaged curves).
**Reliability diagram**: the pixels binned by confidence (10 equal bins over [0, 1]); per bin the
fraction whose predicted plane is right, i.e. ``plane_index`` equals the plane of the ground
truth (:func:`prjax.pr.encode` of gt with the frame's planes); ECE = the pixel-weighted mean of
|accuracy - mean confidence| over the bins.

"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from prjax import pr

__all__ = ["ause", "calibration_frame", "calibration_summary", "reliability", "sparsification_curve",
           "sparsification_fractions"]

def sparsification_fractions(steps: int = 100) -> np.ndarray:
    """0, 1/steps, ..., (steps - 1)/steps: the removed fractions of a sparsification curve."""
    return np.arange(int(steps)) / float(steps)


def sparsification_curve(errors, scores, fractions=None) -> np.ndarray:
    """RMSE of the pixels left after removing the fraction ``f`` with the lowest ``scores``, per ``f``.

    ``errors`` and ``scores`` are 1-D over the same pixels; ties are broken by position (stable
    sort), and at least one pixel is always kept. The oracle curve is ``scores = -|errors|``.
    """
    e = np.asarray(errors, np.float64).reshape(-1)
    s = np.asarray(scores, np.float64).reshape(-1)
    if e.size == 0 or e.shape != s.shape:
        raise ValueError(f"errors {e.shape} and scores {s.shape} must be equal, non-empty 1-D arrays")
    f = sparsification_fractions() if fractions is None else np.asarray(fractions, np.float64)
    order = np.argsort(-s, kind="stable")                       # most confident first
    cum = np.cumsum(e[order] ** 2)
    keep = np.maximum(1, e.size - np.floor(f * e.size + 1e-9).astype(np.int64))
    return np.sqrt(cum[keep - 1] / keep)


def ause(curve, oracle, fractions=None) -> float:
    """Area between a sparsification curve and the oracle's over [0, 1): the left Riemann sum
    ``sum_i (f_{i+1} - f_i) (curve_i - oracle_i)`` with ``f_n = 1``."""
    c, o = np.asarray(curve, np.float64), np.asarray(oracle, np.float64)
    f = sparsification_fractions(c.size) if fractions is None else np.asarray(fractions, np.float64)
    width = np.diff(np.append(f, 1.0))
    return float(np.sum(width * (c - o)))


def reliability(confidence, correct, bins: int = 10) -> dict:
    """Reliability diagram: ``bins`` equal confidence bins over [0, 1] (the last one closed).

    Returns ``edges`` (bins + 1), per bin ``count``, ``confidence`` (mean) and ``accuracy``
    (fraction correct; None for empty bins), and ``ece`` = sum_b n_b / N |accuracy_b - confidence_b|.
    """
    c = np.asarray(confidence, np.float64).reshape(-1)
    ok = np.asarray(correct, bool).reshape(-1)
    if c.shape != ok.shape:
        raise ValueError(f"confidence {c.shape} and correct {ok.shape} must have the same size")
    edges = np.linspace(0.0, 1.0, int(bins) + 1)
    b = np.clip(np.floor(c * bins).astype(np.int64), 0, bins - 1)
    n = np.bincount(b, minlength=bins)
    csum = np.bincount(b, weights=c, minlength=bins)
    asum = np.bincount(b, weights=ok.astype(np.float64), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf, acc = csum / n, asum / n
    filled = n > 0
    ece = float(np.sum(n[filled] * np.abs(acc[filled] - conf[filled])) / max(1, n.sum()))
    return {"edges": edges.tolist(), "count": n.tolist(),
            "confidence": [float(x) if f else None for x, f in zip(conf, filled)],
            "accuracy": [float(x) if f else None for x, f in zip(acc, filled)],
            "ece": ece, "accuracy_all": float(ok.mean()) if ok.size else None,
            "mean_confidence": float(c.mean()) if c.size else None}


def calibration_frame(pred, gt, confidence, plane_index, planes, rng: np.random.Generator, *,
                      fractions, bins: int = 10, max_depth: float | None = None) -> dict:
    """Sparsification curves (model, oracle, random; absolute and normalised), AUSE, AURG and the
    per-pixel data of the reliability diagram of one frame (all (H, W[, 1]) maps, metres)."""
    g = np.asarray(gt, np.float32).reshape(-1)
    valid = g > 0
    if max_depth:
        valid &= g <= max_depth
    if not valid.any():
        return {}
    err = (np.asarray(pred, np.float32).reshape(-1) - g)[valid]
    conf = np.asarray(confidence, np.float32).reshape(-1)[valid]
    curves = {"model": sparsification_curve(err, conf, fractions),
              "oracle": sparsification_curve(err, -np.abs(err), fractions),
              "random": sparsification_curve(err, rng.permutation(err.size), fractions)}
    full = float(curves["model"][0])
    norm = {k: v / full if full > 0 else np.zeros_like(v) for k, v in curves.items()}
    gt_plane = np.asarray(pr.encode(jnp.asarray(np.asarray(gt, np.float32).reshape(1, *np.shape(gt)[:2], 1)),
                                    jnp.asarray(np.asarray(planes, np.float32).reshape(1, -1)))[0])
    correct = (gt_plane.reshape(-1) == np.asarray(plane_index).reshape(-1))[valid]
    return {"curves": curves, "curves_normalised": norm, "rmse": full,
            "ause": ause(norm["model"], norm["oracle"], fractions),
            "ause_abs": ause(curves["model"], curves["oracle"], fractions),
            "aurg": ause(norm["random"], norm["model"], fractions),
            "confidence": conf, "correct": correct}


def calibration_summary(frames: list[dict], fractions: np.ndarray, bins: int) -> dict:
    conf = np.concatenate([f["confidence"] for f in frames])
    correct = np.concatenate([f["correct"] for f in frames])

    def mean_curve(key, k):
        return np.mean([f[key][k] for f in frames], axis=0).tolist()

    return {
        "fractions": fractions.tolist(),
        "curves_normalised": {k: mean_curve("curves_normalised", k) for k in ("model", "oracle", "random")},
        "curves": {k: mean_curve("curves", k) for k in ("model", "oracle", "random")},
        "ause": float(np.mean([f["ause"] for f in frames])),
        "ause_abs": float(np.mean([f["ause_abs"] for f in frames])),
        "aurg": float(np.mean([f["aurg"] for f in frames])),
        "per_frame": [{"frame": f["frame"], "rmse": f["rmse"], "ause": f["ause"], "ause_abs": f["ause_abs"],
                       "aurg": f["aurg"], "pixels": int(f["confidence"].size)} for f in frames],
        "reliability": reliability(conf, correct, bins),
        "definition": "sparsification by confidence (lowest removed first) vs oracle (largest |error| first) and "
                      "random; curves normalised by the all-pixel RMSE; AUSE = left Riemann sum of "
                      "(model - oracle) over removed fractions [0, 1) in steps of 1/steps; AURG = the same of "
                      "(random - model); per frame, then averaged",
    }
