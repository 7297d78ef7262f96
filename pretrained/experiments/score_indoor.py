"""Score indoor checkpoints on the real frames of ../shared/realdata the way the research log reports them
(issue 21): the HoloLens validation frames (00305-00378, 540x360, 500 uniform points and the scan-line
pattern) and the four NYU frames (500 uniform points at 304x228 and 640x480), each with the
checkpoint's saved inference settings or the ones given, next to linear interpolation and nearest
neighbour on the same points. Frames and draws are those of ``python evaluate.py`` (the evaluation
split of the folder / NYU datasets, points seeded by frame index).

    python pretrained/experiments/score_indoor.py CKPT [CKPT ...] [--which latest] [--sets holo,holo_lines,nyu228,nyu480]
        [--config.model.prior_fill=linear --config.model.inference_max_side=256]    -> JSON lines on stdout

RMSE / MAE in metres and delta1 (means over frames), ratio = network / linear interpolation ([RMSE, MAE,
delta1] of linear interpolation and nearest neighbour alongside). Baseline numbers
are cached in runs_exp/baselines_cache.json (they depend on the frames and points only).
"""
import argparse
import json
import pathlib
import sys
import time

import numpy as np

import prjax
from prjax import baselines as bl
from prjax import cli
from prjax import evaluate as ev
from prjax import metrics
from prjax.checkpoint import load_for_inference
from prjax.config import base_config
from prjax.readout import inference_fn

REPO = pathlib.Path(__file__).resolve().parents[2]
REALDATA = REPO.parent / "shared" / "realdata"
SETS = {
    "holo": ("folder", REALDATA / "hololens", 0, 0, ["data.depth_scale=1000", "data.val_frames=00305-00378"]),
    "holo_lines": ("folder", REALDATA / "hololens", 0, 0, ["data.depth_scale=1000", "data.val_frames=00305-00378",
                                                             "data.eval_pattern=scanlines"]),
    "nyu228": ("nyu", REALDATA / "nyu", 228, 304, []),
    "nyu480": ("nyu", REALDATA / "nyu", 480, 640, []),
}
CACHE = REPO / "runs_exp" / "baselines_cache_v2.json"


def frames(name):
    dataset, path, h, w, ov = SETS[name]
    cfg = ev.prepare_data_config(base_config(), dataset, str(path), h, w, ov)
    ds = ev.make_eval_dataset(cfg)
    return [ds.get(i) for i in range(len(ds))]


def err(pred, gt):
    """(RMSE, MAE, delta1) of one (H, W) frame over its valid ground truth (evaluate.py's metrics)."""
    m = metrics.depth_metrics(np.reshape(pred, (1, *gt.shape, 1)), np.reshape(gt, (1, *gt.shape, 1)))
    return tuple(float(m[k][0]) for k in ("rmse", "mae", "delta1"))


def baselines(name, fr):
    cache = json.loads(CACHE.read_text()) if CACHE.is_file() else {}
    if name not in cache:
        out = {}
        for m in ("linear", "nearest"):
            r = [err(bl.BASELINES[m](s["sparse"]).reshape(s["gt"].shape)[..., 0], s["gt"][..., 0]) for s in fr]
            out[m] = [float(np.mean([x[k] for x in r])) for k in range(3)]
        cache[name] = out
        CACHE.parent.mkdir(exist_ok=True)
        CACHE.write_text(json.dumps(cache, indent=1))
    return cache[name]


def main(argv):
    argv, overrides = cli.split_overrides(argv)
    p = argparse.ArgumentParser()
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--which", default="latest")
    p.add_argument("--sets", default="holo,holo_lines,nyu228,nyu480")
    args = p.parse_args(argv)
    prjax.enable_compilation_cache()
    sets = {n: frames(n) for n in args.sets.split(",")}
    base = {n: baselines(n, fr) for n, fr in sets.items()}
    for path in args.checkpoints:
        ck = load_for_inference(path, None, overrides, args.which)
        fn = inference_fn(ck.config.model, keys=("depth",))
        rec = {"checkpoint": str(path), "step": ck.step, "overrides": overrides}
        t0 = time.time()
        for n, fr in sets.items():
            r = [err(np.asarray(fn(ck.variables, s["rgb"][None], s["sparse"][None])["depth"])[0, ..., 0],
                     s["gt"][..., 0]) for s in fr]
            rmse, mae, d1 = (float(np.mean([x[k] for x in r])) for k in range(3))
            lin = base[n]["linear"]
            rec[n] = {"rmse": round(rmse, 4), "mae": round(mae, 4), "d1": round(d1, 4),
                      "rmse_ratio": round(rmse / lin[0], 3),
                      "mae_ratio": round(mae / lin[1], 3), "linear": [round(x, 4) for x in lin],
                      "nearest": [round(x, 4) for x in base[n]["nearest"]]}
        rec["seconds"] = round(time.time() - t0, 1)
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
