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

import dataclasses
import functools
from typing import Any, Callable, Sequence

import cv2
import jax
import ml_collections
import numpy as np

from prjax import depth as depth_lib
from prjax.baselines import flat_weight, flat_weight_of, linear_fill, linear_fill_and_spread, spread_feature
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
def network_fn(model_config: ml_collections.FrozenConfigDict, keys: tuple) -> Callable:
    """The compiled network pass of ``model_config`` (one per config and keys, cached; compiled once per input
    shape and ``keep``): ``f(variables, rgb, sparse, prior_dense=None, prior_spread=None, keep=True)``, the outputs
    ``keys`` (+ ``planes``) of :func:`prjax.model.forward`, with ``keep`` the measured points kept
    (:func:`inference_outputs`)."""
    model = build_model(model_config)

    @functools.partial(jax.jit, static_argnames="keep")
    def infer(variables, rgb, sparse, prior_dense=None, prior_spread=None, keep=True):
        out = forward(model, model_config, variables, rgb, sparse, prior_dense=prior_dense, prior_spread=prior_spread)
        if keep:
            return inference_outputs(out, sparse, keys)
        return {k: out[k] for k in keys + ("planes",) if k in out}

    return infer


@dataclasses.dataclass
class NetworkPass:
    """One pass of the network in a read-out: its inputs at working ``size`` and how its outputs come back:
    ``back`` None (at the frame's size already), ``"all"`` (every output resized to the frame) or ``"depth"``
    (only the depth: the other sizes of the multi-size read-out)."""
    size: tuple
    rgb: Any
    sparse: Any
    prior: Any = None
    spread: Any = None
    keep: bool = True
    back: str | None = None


@dataclasses.dataclass
class Prepared:
    """The host's work on one batch before the network (:meth:`ReadOut.prepare`): the frame's size and points,
    the inputs of every network pass (the working size first), and for the multi-size read-out the linear fill
    at the frame's size and the flat weights (None where off)."""
    frame_size: tuple
    sparse: Any
    passes: list
    multiscale: bool = False
    linear: Any = None
    weights: Any = None


class ReadOut:
    """The read-out of ``model_config`` in three steps, so that a pipeline can do the host's work of one frame
    while the network runs on another (:mod:`prjax.predict.run`): :meth:`prepare` (host: the working sizes, the
    resized inputs, the linear prior fills, the flat weights), :meth:`network` (the compiled passes, dispatched
    without waiting) and :meth:`finish` (host: outputs back at the frame's size, the multi-size mean and blend,
    the measured points kept). ``readout(variables, rgb, sparse)`` is the three in a row: the function
    :func:`inference_fn` returns for a config with inference-time settings."""

    def __init__(self, model_config: ml_collections.FrozenConfigDict, keys: tuple):
        self.keys, self.infer = keys, network_fn(model_config, keys)
        inputs = host_inputs(model_config)
        self.linear, self.gate_spread = "prior" in inputs, "spread" in inputs
        self.max_side = int(model_config.get("inference_max_side", 0) or 0)
        self.scales, self.flat = multiscale_settings(model_config)
        self.host = bool(self.linear or self.max_side or self.scales or self.flat)

    def _pass(self, rgb, sparse, size, keep, back, prior=None) -> NetworkPass:
        """The network's inputs at working ``size`` (its prior there: ``prior``, if given, at the frame's size)."""
        if size == tuple(np.shape(rgb)[1:3]):
            if self.linear and prior is None:
                prior = prior_dense_for(sparse)
            return NetworkPass(size, rgb, sparse, prior if self.linear else None, self._spread(sparse), keep)
        small_rgb, small_sparse = resize_inputs(rgb, sparse, size)
        return NetworkPass(size, small_rgb, small_sparse, prior_dense_for(small_sparse) if self.linear else None,
                           self._spread(small_sparse), False, back)

    def _spread(self, sparse):
        return prior_spread_for(sparse) if self.gate_spread else None

    def prepare(self, rgb, sparse) -> Prepared:
        """Everything the host computes before the network, for a batch (B, H, W, 3) / (B, H, W, 1)."""
        h, w = np.shape(rgb)[1:3]
        if not self.host:
            return Prepared((h, w), sparse, [NetworkPass((h, w), rgb, sparse)])
        gh, gw = working_size(h, w, self.max_side)
        if (not self.scales and not self.flat) or "depth" not in self.keys:
            return Prepared((h, w), sparse, [self._pass(rgb, sparse, (gh, gw), True, "all")])
        # one linear fill at the frame's size for the prior (when the network runs there) and the blend, whose
        # flat weights come from the same triangulation
        lin, weights = (prior_dense_and_flat_weights(sparse, self.flat) if self.flat else
                        (prior_dense_for(sparse) if self.linear and (gh, gw) == (h, w) else None, None))
        passes = [self._pass(rgb, sparse, (gh, gw), False, "all", lin)] + [
            self._pass(rgb, sparse, (max(4, round(gh * f)), max(4, round(gw * f))), False, "depth")
            for f in self.scales]
        return Prepared((h, w), sparse, passes, True, lin, weights)

    def network(self, variables, prep: Prepared) -> list:
        """The network's outputs of every pass of ``prep`` (device arrays, dispatched: not waited for)."""
        return [self.infer(variables, p.rgb, p.sparse, p.prior, p.spread, keep=p.keep) for p in prep.passes]

    def finish(self, prep: Prepared, outs: list) -> dict:
        """The outputs at the frame's size from the network's (:meth:`network`) and the host's (:meth:`prepare`)."""
        back = [out if p.back is None else resize_outputs(out if p.back == "all" else {"depth": out["depth"]},
                                                          prep.frame_size)
                for p, out in zip(prep.passes, outs)]
        if not prep.multiscale:
            if prep.passes[0].back is None:
                return back[0]
            out = back[0]
        else:
            out = {k: np.asarray(v) for k, v in back[0].items()}
            out["depth"] = multiscale_depth(out["depth"], [b["depth"] for b in back[1:]], prep.sparse, self.flat,
                                            prep.linear, prep.weights)
        # the measured points beyond the range at the frame's own pixels (not smeared by the resize)
        return {k: np.asarray(v) for k, v in inference_outputs(out, prep.sparse, self.keys).items()}

    def __call__(self, variables, rgb, sparse) -> dict:
        prep = self.prepare(rgb, sparse)
        return self.finish(prep, self.network(variables, prep))


@functools.lru_cache(maxsize=None)
def read_out(model_config: ml_collections.FrozenConfigDict, keys: tuple) -> ReadOut:
    """The :class:`ReadOut` of ``model_config`` (cached per config and keys; its network is :func:`network_fn`'s)."""
    return ReadOut(model_config, keys)


def _inference_fn(model_config: ml_collections.FrozenConfigDict, keys: tuple) -> Callable:
    ro = read_out(model_config, keys)
    return ro if ro.host else ro.infer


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


def prior_dense_and_flat_weights(sparse, flat: float) -> tuple[np.ndarray, list]:
    """(:func:`prior_dense_for`, the weights of :func:`multiscale_depth`'s blend: :func:`prjax.baselines.flat_weight`
    per sample, None for one without points) of ``sparse`` (B, H, W, 1), ``flat`` > 0, from one Delaunay
    triangulation per sample (:func:`prjax.baselines.linear_fill_and_spread`): the same arrays as separate calls."""
    lins, weights = [], []
    for s in np.asarray(sparse, np.float32):
        if (s > 0).any():
            lin, spread = linear_fill_and_spread(s)
            lins.append(lin)
            weights.append(flat_weight_of(spread, flat))
        else:
            lins.append(np.full_like(s, 0.0))
            weights.append(None)
    return np.stack(lins).astype(np.float32), weights


def multiscale_depth(depth, extra, sparse, flat: float, linear=None, weights=None) -> np.ndarray:
    """The inference-time read-out of ``model.inference_scales`` / ``inference_flat_spread`` (RESEARCH.md O36):
    the mean of the network's ``depth`` (B, H, W, 1) at the working size and its depths at the other scales
    (``extra``, each resized back to (H, W)); with ``flat`` > 0, pulled towards the linear interpolation of the
    points where their Delaunay triangle is flat: ``linear + min(1, spread / flat) (mean - linear)``
    (:func:`prjax.baselines.triangle_spread`; outside the points' hull the mean is kept). ``linear``: that
    interpolation (B, H, W, 1) if already computed (:func:`prior_dense_for`); ``weights``: the blend's weights
    if already computed (:func:`prior_dense_and_flat_weights`)."""
    mean = np.mean([np.asarray(depth, np.float32)] + [np.asarray(d, np.float32) for d in extra], axis=0)
    if not flat:
        return mean
    sp = np.asarray(sparse, np.float32)
    for i, s in enumerate(sp):
        if (s > 0).any():
            lin = linear_fill(s) if linear is None else np.asarray(linear[i], np.float32)
            w = flat_weight(s, flat) if weights is None else weights[i]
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
