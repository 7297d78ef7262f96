"""Inference-time variants of an outdoor checkpoint on report_outdoor.py's three real sets (RESEARCH.md, O6).

    python pretrained/experiments/outdoor_variants.py [CHECKPOINT]      # default pretrained/outdoor

Prints, per set, RMSE / MAE [m] (means over frames) and the ratios to linear interpolation of: the model as
shipped (``net``); its PR read-out before the gate (``pr_only``); the argmax read-out ``d_p_hat + r d_step``,
alone and through the gate (``hard``, ``hard_gated``); the horizontal-flip average (``tta_flip``); the input
points kept at their own pixels (``keep_input``, and with the flip: ``tta_keep``); the network's correction to
the prior scaled by a (``alpha<a>``: prior + a (net - prior)). Nothing here changes the shipped model.
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import report_outdoor as ro  # noqa: E402

from prjax import baselines as bl, enable_compilation_cache, evaluate as ev  # noqa: E402
from prjax.checkpoint import load_checkpoint  # noqa: E402
from prjax.metrics import depth_metrics  # noqa: E402
from prjax.readout import inference_fn, single_size  # noqa: E402

KEYS = ("depth", "pr_depth", "gate", "planes", "plane_index", "residual")


def variants(fn, variables, s) -> tuple[dict, np.ndarray]:
    rgb, sp = s["rgb"], s["sparse"]
    o = fn(variables, rgb[None], sp[None])
    d, pr, g, pi, r = (np.asarray(o[k][0, ..., 0]) for k in ("depth", "pr_depth", "gate", "plane_index", "residual"))
    planes = np.asarray(o["planes"][0])
    lin = bl.linear_fill(sp)[..., 0]
    prior = (d - g * pr) / np.maximum(1.0 - g, 1e-6)             # the prior the gate blended with
    hard = planes[pi] + r * (planes[1] - planes[0])               # UR planes: one step
    flip = np.asarray(fn(variables, rgb[None, :, ::-1], sp[None, :, ::-1])["depth"][0, :, ::-1, 0])
    points = sp[..., 0] > 0
    out = {"net": d, "linear": lin, "pr_only": pr, "hard": hard, "hard_gated": prior + g * (hard - prior),
           "tta_flip": 0.5 * (d + flip), "keep_input": np.where(points, sp[..., 0], d),
           "tta_keep": np.where(points, sp[..., 0], 0.5 * (d + flip))}
    out.update({f"alpha{a}": lin + a * (d - lin) for a in (0.5, 0.75, 1.25)})
    return out, g


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    enable_compilation_cache()
    ck = load_checkpoint(argv[0] if argv else "pretrained/outdoor", which="latest")
    fn = inference_fn(single_size(ck.config.model), keys=KEYS)    # the read-outs below start from one size (O36)
    root = ro.REALDATA.resolve()
    for key, spec in ro.SETS.items():
        ds = ev.make_eval_dataset(ro.eval_config(ck, root, spec), holdout=spec.get("holdout", 0.0))
        scores, gates = {}, []
        for i in range(len(ds)):
            s = ds.get(i)
            cand, g = variants(fn, ck.variables, s)
            gates.append(float(g[s["gt"][..., 0] > 0].mean()))
            for name, pred in cand.items():
                r = depth_metrics(pred[None, ..., None], s["gt"][None])
                scores.setdefault(name, []).append((float(r["rmse"][0]), float(r["mae"][0])))
        mean = {k: np.mean(v, axis=0) for k, v in scores.items()}
        print(f"{key} (mean gate on scored pixels {np.mean(gates):.3f})")
        for name, (rmse, mae) in mean.items():
            print(f"  {name:11s} {rmse:.4f} / {mae:.4f}   {rmse / mean['linear'][0]:.3f}x / {mae / mean['linear'][1]:.3f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
