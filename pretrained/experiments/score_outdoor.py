"""Score outdoor checkpoints on the real LiDAR frames of ../shared/realdata against linear interpolation and
IP-Basic (the goals of pretrained/outdoor, RESEARCH.md "Outdoor"):

* ``kitti_crops``: the 3 KITTI selected-validation crops, 1216x352, velodyne_raw in, groundtruth_depth scored;
* ``kitti_scans``: the 3 real KITTI scans (lidar_frames), 20 % of each scan's points held out and scored
  (``--holdout 0.2``);
* ``pandaset_val``: the PandaSet validation split (frames 00021-00027, never trained on), the spinning
  LiDAR's ``sparse/`` in, the forward LiDAR's ``gt/`` scored.

    python pretrained/experiments/score_outdoor.py CHECKPOINT [CHECKPOINT ...] [--which latest]
    -> one JSON object on stdout: {checkpoint: {set: {method: {rmse_mm, mae_mm}, ratios vs linear}}}

KITTI is measured only, never trained or tuned on (its licence; it is the check on another sensor).
"""
import argparse
import json
import os
import pathlib
import sys

from prjax import checkpoint as ckpt_lib
from prjax.evaluate import evaluate, prepare_data_config

REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", pathlib.Path(__file__).resolve().parents[3] / "shared" /
                                       "realdata"))
PANDASET_VAL = ("00021-00027",)
SETS = {
    "kitti_crops": dict(path=REALDATA / "kitti" / "depth_selection" / "val_selection_cropped", depth_scale=256.0),
    "kitti_scans": dict(path=REALDATA / "kitti" / "lidar_frames", depth_scale=256.0, holdout=0.2),
    "pandaset_val": dict(path=REALDATA / "pandaset", depth_scale=1000.0, val_frames=PANDASET_VAL),
}


def score_set(ck, spec: dict) -> dict:
    cfg = prepare_data_config(ck.config.copy_and_resolve_references(), "folder", str(spec["path"]), 0, 0, (),
                              spec["depth_scale"])
    if "val_frames" in spec:
        cfg.data.train_frames, cfg.data.val_frames = (), spec["val_frames"]
    res = evaluate(cfg, ck, baselines=("linear", "classical"), holdout=spec.get("holdout", 0.0), units="kitti",
                   verbose=False)
    out = {}
    for m, r in res["methods"].items():
        a = r["aggregate"]
        out[m] = {"rmse_mm": round(a["rmse"], 1), "mae_mm": round(a["mae"], 1),
                  "ms_per_frame": round(1000 * (r["seconds_per_image"]["median"] or 0.0), 1)}
    net = next(m for m in out if m not in ("linear", "classical"))
    for ref in ("linear", "classical"):
        out[f"{net}_vs_{ref}"] = {k: round(out[net][k] / out[ref][k], 3) for k in ("rmse_mm", "mae_mm")}
    out["frames"] = res.get("num_frames", None)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--which", default="best", choices=("best", "latest"))
    ap.add_argument("--sets", default=",".join(SETS))
    args = ap.parse_args(argv)
    result = {}
    for c in args.checkpoints:
        ck = ckpt_lib.load_checkpoint(c, None, args.which)
        result[c] = {name: score_set(ck, SETS[name]) for name in args.sets.split(",")}
        print(json.dumps({c: result[c]}), file=sys.stderr)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
