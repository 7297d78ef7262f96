"""Where to trust linear interpolation: the network's correction scaled by the local spread of the scan (O36).

    python pretrained/experiments/spread_blend.py [CHECKPOINT]      # default pretrained/outdoor

The shipped model is about even with linear interpolation and behind it in MAE on KITTI (RESEARCH.md O6: its
corrections there are as often wrong as right). Linear interpolation is exact on a plane, and a Delaunay
triangle whose three corners agree in depth lies on one surface more often than not. This scores, on
report_outdoor.py's three real sets and on the PandaSet validation frames with 20 % of their own scan held
out (``pandaset_val_holdout``: the same sensor as target, the set the blend is chosen on), read-outs of one
checkpoint that need no training:

* ``net``, ``linear``: the network's single-size read-out (the checkpoint's ``model.inference_scales`` and
  ``inference_flat_spread`` are switched off: pretrained/outdoor has this O36's read-out in its config.json), and
  linear interpolation of the same points;
* ``oracle``: per pixel the better of the two (a bound on choosing per pixel between them, not on averaging them;
  not a method);
* ``spread<s>``: linear + w (net - linear), ``w = min(1, spread / s)``, where ``spread`` is the relative depth
  range (max - min) / min of the corners of the pixel's Delaunay triangle (w = 1 outside the hull);
* ``dist<k>``: the same with ``w = min(1, distance to the nearest point / k px)``;
* ``scale<f>``: the network run on the frame resized by f (points kept, ``prjax.readout.resize_inputs``), its
  depth resized back; ``tta_scales``: the mean of the scales 0.75, 1 and 1.25 (training zoomed by 0.5-1.5);
  ``tta_corr``: linear interpolation at the frame's size plus the mean of the three scales' corrections to
  their own linear interpolation (each resized back), and ``tta_corr_spread<s>`` that mean gated as ``spread<s>``;
  ``tta_spread<s>``: ``tta_scales`` gated towards linear as ``spread<s>``; ``tta_edges<s>``: the same towards ``net``
  (the scales' mean where the triangle spans an edge, the native network on flat triangles);
* ``tta<set>_spread0.2``: ``tta_spread0.2`` with other sets of scales (one of 0.75 / 1.25, or 0.5-1.5), and
  ``tta_flip_spread0.2`` with the horizontally flipped frame added to 0.75, 1, 1.25.

Prints RMSE / MAE [m] (means over frames) and the ratios to linear. Nothing here changes the shipped model.
"""
from __future__ import annotations

import pathlib
import sys

import cv2
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import report_outdoor as ro  # noqa: E402

from prjax import baselines as bl, enable_compilation_cache, evaluate as ev  # noqa: E402
from prjax.checkpoint import load_checkpoint  # noqa: E402
from prjax.metrics import depth_metrics  # noqa: E402
from prjax.readout import inference_fn, resize_inputs, resize_outputs, single_size  # noqa: E402

SPREADS = (0.01, 0.02, 0.05, 0.1, 0.2)
DISTS = (2, 4, 8)
SCALES = (0.75, 1.25)
MORE_SCALES = (0.5, 1.5)
SETS_OF_SCALES = {"0.75": (0.75,), "1.25": (1.25,), "0.5-1.5": (0.5, 0.75, 1.25, 1.5)}
SETS = dict(ro.SETS, pandaset_val_holdout=dict(ro.SETS["pandaset_val"], holdout=0.2))


def variants(fn, variables, s) -> dict:
    sp = s["sparse"]
    net = np.asarray(fn(variables, s["rgb"][None], sp[None])["depth"][0, ..., 0])
    lin = bl.linear_fill(sp)[..., 0]
    gt = s["gt"][..., 0]
    out = {"net": net, "linear": lin,
           "oracle": np.where(np.abs(net - gt) < np.abs(lin - gt), net, lin)}
    spread = bl.triangle_spread(sp)[..., 0]
    dist = cv2.distanceTransform((sp[..., 0] <= 0).astype(np.uint8), cv2.DIST_L2, 5)
    for k in SPREADS:
        out[f"spread{k}"] = lin + np.minimum(1.0, spread / k) * (net - lin)
    for k in DISTS:
        out[f"dist{k}"] = lin + np.minimum(1.0, dist / k) * (net - lin)
    h, w = net.shape
    corr = [net - lin]
    for f in SCALES:
        rgb_f, sp_f = resize_inputs(s["rgb"][None], sp[None], (round(h * f), round(w * f)))
        d_f = np.asarray(fn(variables, rgb_f, sp_f)["depth"][0])
        up = resize_outputs({"depth": d_f[None], "corr": (d_f - bl.linear_fill(sp_f[0]))[None]}, (h, w))
        out[f"scale{f}"] = up["depth"][0, ..., 0]
        corr.append(up["corr"][0, ..., 0])
    out["tta_scales"] = (net + sum(out[f"scale{f}"] for f in SCALES)) / (1 + len(SCALES))
    out["tta_corr"] = lin + np.mean(corr, axis=0)
    for k in (0.05, 0.2):
        out[f"tta_corr_spread{k}"] = lin + np.minimum(1.0, spread / k) * np.mean(corr, axis=0)
    for k in (0.05, 0.2, 0.5):
        g = np.minimum(1.0, spread / k)
        out[f"tta_spread{k}"] = lin + g * (out["tta_scales"] - lin)
        out[f"tta_edges{k}"] = net + g * (out["tta_scales"] - net)
    at = {1.0: net, **{f: out[f"scale{f}"] for f in SCALES}}
    for f in MORE_SCALES:
        rgb_f, sp_f = resize_inputs(s["rgb"][None], sp[None], (round(h * f), round(w * f)))
        at[f] = resize_outputs(fn(variables, rgb_f, sp_f), (h, w))["depth"][0, ..., 0]
    flip = np.asarray(fn(variables, s["rgb"][None, :, ::-1], sp[None, :, ::-1])["depth"][0, :, ::-1, 0])
    g = np.minimum(1.0, spread / 0.2)
    for name, fs in SETS_OF_SCALES.items():
        out[f"tta{name}_spread0.2"] = lin + g * (np.mean([at[1.0]] + [at[f] for f in fs], axis=0) - lin)
    out["tta_flip_spread0.2"] = lin + g * (np.mean([net, flip, at[0.75], at[1.25]], axis=0) - lin)
    return out


def score_sets(variants, argv=None, keys=tuple(SETS), width: int = 11) -> int:
    """Scores ``variants(fn, variables, sample) -> {name: (H, W) depth}`` of the checkpoint ``argv[0]`` (default
    pretrained/outdoor; ``fn``: its single-size read-out) on the sets ``keys`` of SETS, in that order; prints each
    set's RMSE / MAE [m] (means over frames) and the ratios to its ``linear``."""
    argv = sys.argv[1:] if argv is None else argv
    enable_compilation_cache()
    ck = load_checkpoint(argv[0] if argv else "pretrained/outdoor", which="latest")
    fn = inference_fn(single_size(ck.config.model), keys=("depth",))
    root = ro.REALDATA.resolve()
    for key in keys:
        spec = SETS[key]
        ds = ev.make_eval_dataset(ro.eval_config(ck, root, spec), holdout=spec.get("holdout", 0.0))
        scores = {}
        for i in range(len(ds)):
            s = ds.get(i)
            for name, pred in variants(fn, ck.variables, s).items():
                r = depth_metrics(pred[None, ..., None], s["gt"][None])
                scores.setdefault(name, []).append((float(r["rmse"][0]), float(r["mae"][0])))
        mean = {k: np.mean(v, axis=0) for k, v in scores.items()}
        print(key, flush=True)
        for name, (rmse, mae) in mean.items():
            print(f"  {name:{width}s} {rmse:.4f} / {mae:.4f}   {rmse / mean['linear'][0]:.3f}x / {mae / mean['linear'][1]:.3f}x",
                  flush=True)
    return 0


def main(argv=None) -> int:
    return score_sets(variants, argv)

if __name__ == "__main__":
    sys.exit(main())
