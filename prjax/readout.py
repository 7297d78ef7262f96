"""The read-out of a trained network on the host: what inference does around the compiled forward pass.

One way down: ``predict`` / ``evaluate`` / ``robustness`` / the study / the reports call
:func:`inference_fn` here, which builds the network (:func:`prjax.model.build_model`) and compiles its
forward pass (:func:`prjax.model.forward`) once per input shape; everything around it is here, and
:mod:`prjax.model` calls nothing of this module. Here live the inference-time settings of ``config.model``
(they do not change the parameters):

* the prior fills computed on the host (``model.prior_fill="linear"``: :func:`prior_dense_for`,
  ``model.gate_spread``: :func:`prior_spread_for`; :func:`host_inputs` names them for the data pipeline);
* the working size of large frames (``model.inference_max_side``: :func:`resize_inputs` /
  :func:`resize_outputs`);
* the multi-size read-out (``model.inference_scales`` / ``inference_flat_spread``, RESEARCH.md O36:
  :func:`multiscale_settings`, :func:`multiscale_depth`, :func:`single_size`);
* the measured points beyond the model's range kept at their pixels (:func:`inference_outputs`, also the
  read-out of the exported function, :mod:`prjax.export`).
"""
from __future__ import annotations

import functools
from typing import Callable, Sequence

import cv2
import jax
import ml_collections
import numpy as np

from prjax import depth as depth_lib
from prjax.baselines import flat_weight, linear_fill, spread_feature
from prjax.data.io import resize_points, working_size
from prjax.errors import ConfigError
from prjax.model import build_model, forward

INFERENCE_KEYS = ("depth", "plane_index", "confidence", "planes")


PRIOR_FILLS = ("pushpull", "linear")


def host_inputs(model_config) -> tuple[str, ...]:
    """The batch keys (:data:`prjax.data.OPTIONAL_KEYS`) computed on the host that the network of
    ``model_config`` takes besides rgb and sparse: ``prior`` with ``model.prior_fill="linear"`` (and a prior),
    ``spread`` with ``model.gate_spread`` too."""
    if model_config.get("prior_fill", "pushpull") != "linear" or model_config.get("prior", "none") != "pyramid":
        return ()
    return ("prior", "spread") if model_config.get("gate_spread", False) else ("prior",)


def _per_sample(sparse, fill, empty: float) -> np.ndarray:
    """``fill`` (an (H, W, 1) map of one sample's points) of each sample of ``sparse`` (B, H, W, 1), on the host,
    float32; ``empty`` everywhere for a sample without points (a padded batch row)."""
    sp = np.asarray(sparse, np.float32)
    return np.stack([fill(s) if (s > 0).any() else np.full_like(s, empty) for s in sp]).astype(np.float32)


def prior_dense_for(sparse) -> np.ndarray:
    """``model.prior_fill="linear"``: the Delaunay linear interpolation of each sample's points
    (:func:`prjax.baselines.linear_fill`, on the host), (B, H, W, 1) float32; zeros for a sample
    without points (a padded batch row)."""
    return _per_sample(sparse, linear_fill, 0.0)


def prior_spread_for(sparse) -> np.ndarray:
    """``model.gate_spread``'s input: :func:`prjax.baselines.spread_feature` of each sample's points (on the
    host), (B, H, W, 1) float32; ones for a sample without points (a padded batch row)."""
    return _per_sample(sparse, spread_feature, 1.0)


def resize_inputs(rgb, sparse, size):
    """(B, H, W, 3) RGB (area average) and (B, H, W, 1) sparse points (each point to the working pixel
    it falls in, points sharing a pixel averaged: no point is invented; :func:`prjax.data.io.resize_points`)
    at ``size`` = (h, w)."""
    h, w = size
    small_rgb = np.stack([cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in np.asarray(rgb, np.float32)])
    small = np.stack([resize_points(s[..., 0], (h, w)) for s in np.asarray(sparse, np.float32)])
    return small_rgb, small[..., None]


def resize_outputs(out: dict, size) -> dict:
    """The network's outputs back at the frame's ``size``: every (B, h, w, C) output bilinear (depth,
    confidence, logits, ...), the plane index nearest (``planes`` unchanged)."""
    h, w = size
    res = {}
    for k, v in out.items():
        a = np.asarray(v)
        if a.ndim != 4:
            res[k] = a
            continue
        interp = cv2.INTER_NEAREST if k == "plane_index" else cv2.INTER_LINEAR
        up = [np.stack([cv2.resize(x[..., c].astype(np.float32), (w, h), interpolation=interp)
                        for c in range(a.shape[-1])], axis=-1) for x in a]     # any channel count (logits)
        res[k] = np.stack(up).astype(a.dtype)
    return res


def inference_outputs(out: dict, sparse, keys: Sequence[str]) -> dict:
    """The outputs ``keys`` of :func:`forward`, the depth with the measured value at every sparse point
    beyond the model's range (:func:`prjax.depth.keep_measured`; PR-Net only: the regression net has no planes).
    The one read-out of inference (``inference_fn``) and of the exported function (``prjax.export``)."""
    out = dict(out)
    if "planes" in out and "depth" in out:
        out["depth"] = depth_lib.keep_measured(out["depth"], sparse, out["planes"])
    return {k: out[k] for k in keys if k in out}


@functools.lru_cache(maxsize=None)
def _inference_fn(model_config: ml_collections.FrozenConfigDict, keys: tuple) -> Callable:
    model = build_model(model_config)

    @functools.partial(jax.jit, static_argnames="keep")
    def infer(variables, rgb, sparse, prior_dense=None, prior_spread=None, keep=True):
        out = forward(model, model_config, variables, rgb, sparse, prior_dense=prior_dense, prior_spread=prior_spread)
        if keep:
            return inference_outputs(out, sparse, keys)
        return {k: out[k] for k in keys + ("planes",) if k in out}

    inputs = host_inputs(model_config)
    linear, gate_spread = "prior" in inputs, "spread" in inputs
    max_side = int(model_config.get("inference_max_side", 0) or 0)
    scales, flat = multiscale_settings(model_config)
    if not linear and not max_side and not scales and not flat:
        return infer

    def spread_for(sparse):
        return prior_spread_for(sparse) if gate_spread else None

    def at_size(variables, rgb, sparse, size, keep, prior=None):
        """The network at working ``size`` (its prior there: ``prior``, if given, at the frame's size), the outputs
        back at the frame's size."""
        if size == tuple(np.shape(rgb)[1:3]):
            if linear and prior is None:
                prior = prior_dense_for(sparse)
            return infer(variables, rgb, sparse, prior if linear else None, spread_for(sparse), keep=keep)
        small_rgb, small_sparse = resize_inputs(rgb, sparse, size)
        return resize_outputs(infer(variables, small_rgb, small_sparse, prior_dense_for(small_sparse) if linear
                                    else None, spread_for(small_sparse), keep=False), np.shape(rgb)[1:3])

    def infer_host(variables, rgb, sparse):
        h, w = np.shape(rgb)[1:3]
        gh, gw = working_size(h, w, max_side)
        if (not scales and not flat) or "depth" not in keys:
            out = at_size(variables, rgb, sparse, (gh, gw), keep=True)
            if (gh, gw) == (h, w):
                return out
        else:
            # one linear fill at the frame's size for the prior (when the network runs there) and the blend
            lin = prior_dense_for(sparse) if flat or (linear and (gh, gw) == (h, w)) else None
            out = {k: np.asarray(v) for k, v in at_size(variables, rgb, sparse, (gh, gw), False, lin).items()}
            out["depth"] = multiscale_depth(out["depth"], [
                at_size(variables, rgb, sparse, (max(4, round(gh * f)), max(4, round(gw * f))), keep=False)["depth"]
                for f in scales], sparse, flat, lin)
        # the measured points beyond the range at the frame's own pixels (not smeared by the resize)
        return {k: np.asarray(v) for k, v in inference_outputs(out, sparse, keys).items()}

    return infer_host


def multiscale_settings(model_config) -> tuple[tuple[float, ...], float]:
    """``model.inference_scales`` (factors > 0) and ``model.inference_flat_spread`` (>= 0) of a config, checked
    (a ConfigError line otherwise)."""
    raw = model_config.get("inference_scales", ()) or ()
    raw = (raw,) if isinstance(raw, (int, float)) else tuple(raw)
    try:
        scales = tuple(float(f) for f in raw)
        flat = float(model_config.get("inference_flat_spread", 0.0) or 0.0)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"model.inference_scales={raw!r} / model.inference_flat_spread: expected numbers ({e})") from e
    if not all(np.isfinite(f) and f > 0 for f in scales):
        raise ConfigError(f"model.inference_scales={raw!r}: every factor must be finite and > 0")
    if not (np.isfinite(flat) and flat >= 0):
        raise ConfigError(f"model.inference_flat_spread={flat!r}: must be finite and >= 0 (0 = off)")
    return scales, flat


def single_size(model_config) -> ml_collections.ConfigDict:
    """A copy of ``model_config`` with the multi-size read-out off (``inference_scales=()``,
    ``inference_flat_spread=0``): the network at its working size alone."""
    mc = ml_collections.ConfigDict(model_config.to_dict() if hasattr(model_config, "to_dict") else dict(model_config))
    mc.inference_scales, mc.inference_flat_spread = (), 0.0
    return mc


def multiscale_depth(depth, extra, sparse, flat: float, linear=None) -> np.ndarray:
    """The inference-time read-out of ``model.inference_scales`` / ``inference_flat_spread`` (RESEARCH.md O36):
    the mean of the network's ``depth`` (B, H, W, 1) at the working size and its depths at the other scales
    (``extra``, each resized back to (H, W)); with ``flat`` > 0, pulled towards the linear interpolation of the
    points where their Delaunay triangle is flat: ``linear + min(1, spread / flat) (mean - linear)``
    (:func:`prjax.baselines.triangle_spread`; outside the points' hull the mean is kept). ``linear``: that
    interpolation (B, H, W, 1) if already computed (:func:`prior_dense_for`)."""
    mean = np.mean([np.asarray(depth, np.float32)] + [np.asarray(d, np.float32) for d in extra], axis=0)
    if not flat:
        return mean
    sp = np.asarray(sparse, np.float32)
    for i, s in enumerate(sp):
        if (s > 0).any():
            lin = linear_fill(s) if linear is None else np.asarray(linear[i], np.float32)
            w = flat_weight(s, flat)
            mean[i] = lin + w * (mean[i] - lin)
    return mean


def inference_fn(model_config, keys: Sequence[str] = INFERENCE_KEYS) -> Callable:
    """``f(variables, rgb (B,H,W,3), sparse (B,H,W,1)) -> dict``, eval mode.

    PR-Net: ``depth``, ``plane_index``, ``confidence`` (B,H,W,1) and ``planes`` (B,D); the regression
    baseline: ``depth`` (``keys``: other outputs of :func:`forward`, e.g. ``plane_depth``, ``residual``).
    One function per model config (cached), compiled once per input shape; the variables are an
    argument, so every checkpoint of one config shares it.

    Inference-time settings of ``config.model`` (they do not change the parameters):
    ``prior_fill="linear"`` feeds the prior branch the Delaunay linear interpolation of the points
    (computed on the host) instead of the in-graph push-pull; ``inference_max_side=N`` runs frames whose
    long side exceeds N at that size (points kept, RGB area-averaged) and resizes the outputs back, so
    the network sees scenes at about the scale it was trained at (pretrained/RESEARCH.md);
    ``inference_scales`` also runs it at the working size times each factor and averages the depths, and
    ``inference_flat_spread`` pulls the depth to linear interpolation on flat triangles
    (:func:`multiscale_depth`; the other outputs are the working size's). With any of them, the function is
    a host wrapper around the compiled network (NumPy outputs).

    At a sparse point beyond the model's range the depth is the measured value (:func:`inference_outputs`,
    the decision documented in :mod:`prjax.depth`), at the frame's own resolution.
    """
    return _inference_fn(ml_collections.FrozenConfigDict(model_config), tuple(keys))
