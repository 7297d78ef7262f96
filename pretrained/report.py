"""The report of a shipped model on the shared real frames: ``python pretrained/report.py``.

    python pretrained/report.py --checkpoint pretrained/indoor --out pretrained/indoor/report

Writes ``REPORT.md`` (tables, density curve, pictures), ``report.json`` and PNGs into ``--out``:

* on the real NYU Depth V2 frames of ``../shared/realdata/nyu`` (raw Kinect depth as ground
  truth, 500 uniform points seeded by frame index, the evaluation protocol of ``evaluate.py``),
  at the paper's 304x228 crop and at the full 640x480: RMSE, MAE, REL and delta1 of the model's
  full PR output, its planes-only read-out (``sum_p d_p sigma_p``) and its argmax decode
  (``d_p_hat + r d_step``, eq. 1), next to linear interpolation, nearest neighbour, the
  classical fill and the constant;
* the density curve (50 ... 5000 uniform points at 640x480), the same frames and draws for
  every method (:func:`prjax.robustness.run_robustness`);
* pictures (304x228): RGB, sparse input, prediction, error, confidence, and linear interpolation's error.

Every number is a mean of per-frame metrics over the frames with ground truth.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import pathlib
import sys

import numpy as np

from prjax import baselines as bl
from prjax import enable_compilation_cache, pr, viz
from prjax import evaluate as ev
from prjax import metrics as metrics_lib
from prjax.checkpoint import load_checkpoint
from prjax.readout import inference_fn
from prjax.robustness import Settings, run_robustness

REPO = pathlib.Path(__file__).resolve().parents[1]
REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))
SIZES = ((228, 304), (480, 640))
DENSITIES = (50, 100, 200, 500, 1000, 5000)
READOUTS = {"pr": "PR-Net (full PR output)", "planes": "planes only (sum d_p sigma_p)",
            "argmax": "argmax decode (d_p_hat + r d_step)",
            "pr_native": "PR-Net without the inference settings (push-pull prior, native size)"}


def readouts_fn(model_config):
    """The read-outs of one network through :func:`prjax.readout.inference_fn` (with ``model_config``'s
    inference settings: prior fill, working size), as evaluate and predict run it."""
    f = inference_fn(model_config, keys=("depth", "plane_depth", "plane_index", "residual", "confidence", "planes"))

    def readouts(variables, rgb, sparse):
        o = {k: np.asarray(v) for k, v in f(variables, rgb, sparse).items()}
        return {"pr": o["depth"], "planes": o["plane_depth"],
                "argmax": np.asarray(pr.decode(o["plane_index"], o["residual"], o["planes"])),
                "confidence": o["confidence"], "plane_index": o["plane_index"], "plane_depths": o["planes"]}
    return readouts


def native_config(model_config):
    """The same network as trained: the in-graph push-pull prior, at the frame's own size."""
    mc = copy.deepcopy(model_config)
    mc.prior_fill, mc.inference_max_side = "pushpull", 0
    return mc


def score(pred, gt):
    m = metrics_lib.depth_metrics(np.asarray(pred)[None], np.asarray(gt)[None])
    return {k: float(np.asarray(v)[0]) for k, v in m.items()}


def mean_rows(rows):
    return {k: float(np.mean([r[k] for r in rows])) for k in ("rmse", "mae", "rel", "delta1")}


def evaluate_sizes(ck, root, pictures_dir):
    fn = readouts_fn(ck.config.model)
    native = readouts_fn(native_config(ck.config.model))
    out = {}
    for h, w in SIZES:
        cfg = ev.prepare_data_config(copy.deepcopy(ck.config), "nyu", str(root / "nyu"), h, w)
        ds = ev.make_eval_dataset(cfg)
        rows = {k: [] for k in (*READOUTS, *bl.BASELINES)}
        for i in range(len(ds)):
            s = ds.get(i)
            o = fn(ck.variables, s["rgb"][None], s["sparse"][None])
            o["pr_native"] = native(ck.variables, s["rgb"][None], s["sparse"][None])["pr"]
            for k in READOUTS:
                rows[k].append(score(o[k][0], s["gt"]))
            fills = {k: f(s["sparse"]) for k, f in bl.BASELINES.items()}
            for k, p in fills.items():
                rows[k].append(score(p, s["gt"]))
            if i in (1, 3) and (h, w) == SIZES[0]:     # pictures at 304x228 (the 640x480 ones: 4x the bytes)
                panel = viz.prediction_panel(s["rgb"], s["sparse"], np.asarray(o["pr"][0]),
                                             plane_index=np.asarray(o["plane_index"][0]),
                                             confidence=np.asarray(o["confidence"][0]), gt=s["gt"],
                                             num_planes=int(ck.config.model.num_planes),
                                             planes=o["plane_depths"][0])
                lin = viz.prediction_panel(s["rgb"], s["sparse"], fills["linear"], gt=s["gt"])
                viz.save_png(pictures_dir / f"nyu{i}_{w}x{h}_prjax.png", panel)
                viz.save_png(pictures_dir / f"nyu{i}_{w}x{h}_linear.png", lin)
        out[f"{w}x{h}"] = {"frames": len(ds), "mean": {k: mean_rows(v) for k, v in rows.items()},
                           "per_frame_rmse": {k: [r["rmse"] for r in v] for k, v in rows.items()}}
    return out


def table(res: dict) -> list[str]:
    labels = {**READOUTS, **bl.LABELS}
    lines = []
    for size, r in res.items():
        lin = r["mean"]["linear"]["rmse"]
        lines += [f"### NYU Depth V2, {size}, 500 uniform points ({r['frames']} frames)", "",
                  "| method | RMSE [m] | MAE [m] | REL | δ1 [%] | RMSE / linear | RMSE per frame [m] |",
                  "|---|---|---|---|---|---|---|"]
        for k, m in r["mean"].items():
            per = ", ".join(f"{x:.3f}" for x in r["per_frame_rmse"][k])
            lines.append(f"| {labels[k]} | {m['rmse']:.3f} | {m['mae']:.3f} | {m['rel']:.3f} | "
                         f"{100 * m['delta1']:.1f} | {m['rmse'] / lin:.2f} | {per} |")
        lines.append("")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="pretrained/indoor")
    p.add_argument("--which", default="latest", choices=("best", "latest"))
    p.add_argument("--out", required=True)
    p.add_argument("--realdata", default=str(REALDATA))
    args = p.parse_args(argv)
    enable_compilation_cache()
    root = pathlib.Path(args.realdata).resolve()
    if not (root / "nyu").is_dir():
        sys.exit(f"error: no NYU frames under {root} (set --realdata)")
    out = pathlib.Path(args.out).resolve()
    (out / "pictures").mkdir(parents=True, exist_ok=True)
    ck = load_checkpoint(args.checkpoint, which=args.which)
    res = evaluate_sizes(ck, root, out / "pictures")
    dens = run_robustness(ck, out / "density", dataset="nyu", data_path=root / "nyu", height=480, width=640,
                          settings=Settings(densities=DENSITIES, patterns=("uniform",), beam_steps=(2,),
                                            outlier_fractions=(0.05,), noise_sigmas=(0.05,), max_frames=0),
                          verbose=False)
    curve = {row["setting"]: {m: v["rmse"] for m, v in row["metrics"].items()}
             for row in dens["protocols"]["density"]["settings"]}
    (out / "report.json").write_text(json.dumps({"checkpoint": str(ck.path), "step": ck.step, "sizes": res,
                                                 "density_rmse_640x480": curve}, indent=2))
    lines = [f"# {ck.label} on the shared real NYU frames", "",
             f"Written by `python pretrained/report.py --checkpoint {args.checkpoint} --out {args.out}`.", ""]
    lines += table(res)
    methods = list(next(iter(curve.values())))
    lines += ["### Density: RMSE [m] at 640x480 against the number of uniform points", "",
              "| points | " + " | ".join(dens["methods"][m] for m in methods) + " |",
              "|---|" + "---|" * len(methods)]
    for n, row in curve.items():
        lines.append(f"| {n} | " + " | ".join(f"{row[m]:.3f}" for m in methods) + " |")
    lines += ["", "![density](density/density.png)", ""]
    for pic in sorted((out / "pictures").glob("*_prjax.png")):
        lines += [f"**{pic.stem.replace('_prjax', '')}** (prjax, then linear interpolation)", "",
                  f"![prjax](pictures/{pic.name})", "", f"![linear](pictures/{pic.name.replace('prjax', 'linear')})", ""]
    (out / "REPORT.md").write_text("\n".join(lines))
    print("\n".join(table(res)))
    print(f"wrote {out / 'REPORT.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
