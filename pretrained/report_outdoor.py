"""The report of an outdoor model on the real LiDAR frames of ../shared/realdata: ``python pretrained/report_outdoor.py``.

    python pretrained/report_outdoor.py --checkpoint pretrained/outdoor --out pretrained/outdoor/report
    python pretrained/report_outdoor.py --checkpoint runs/pretrain_outdoor --out /tmp/score --scores_only

Writes ``REPORT.md``, ``report.json`` and pictures into ``--out`` (``--scores_only``: the JSON of the three
sets only, also printed). Every set compares the model with the learning-free fills on the same input:

* ``kitti_crops``: the 3 KITTI selected-validation crops, 1216x352, velodyne_raw in (simulated from the
  ground truth for these frames, MANIFEST.md), groundtruth_depth scored;
* ``kitti_scans``: the 3 real KITTI scans (lidar_frames, 1242x375 / 1224x370), 20 % of each scan's points
  held out and scored (``--holdout 0.2``);
* ``pandaset_val``: the PandaSet validation split (frames 00021-00027, never trained on), the spinning
  LiDAR's ``sparse/`` in, the forward LiDAR's ``gt/`` scored (another sensor: RMSE has a floor of ~2 m);
* the beam sweep on the KITTI crops (every 2nd / 4th ring kept: 64, 32, 16 beams;
  :func:`prjax.robustness.run_robustness`);
* pictures: RGB, the scan over the image, prediction, ground truth and error of a KITTI crop and a PandaSet
  validation frame, for the model and for linear interpolation.

KITTI is measured only, never trained or tuned on (its licence; it is the check on another sensor).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

import cv2
import numpy as np

from prjax import baselines as bl
from prjax import enable_compilation_cache, viz
from prjax import evaluate as ev
from prjax.checkpoint import load_checkpoint
from prjax.readout import inference_fn
from prjax.robustness import Settings, run_robustness

REPO = pathlib.Path(__file__).resolve().parents[1]
REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))
PANDASET_VAL = ("00021-00027",)
KITTI_CROPS = "kitti/depth_selection/val_selection_cropped"
SETS = {
    "kitti_crops": dict(path=KITTI_CROPS, depth_scale=256.0, label="KITTI crops 1216x352 (3, groundtruth_depth)"),
    "kitti_scans": dict(path="kitti/lidar_frames", depth_scale=256.0, holdout=0.2,
                        label="KITTI real scans (3, 20 % of the points held out)"),
    "pandaset_val": dict(path="pandaset", depth_scale=1000.0, val_frames=PANDASET_VAL,
                         label="PandaSet validation 960x540 (7, forward LiDAR as gt)"),
}
METHODS = ("linear", "classical", "nearest")


def eval_config(ck, root: pathlib.Path, spec: dict):
    cfg = ev.prepare_data_config(ck.config.copy_and_resolve_references(), "folder", str(root / spec["path"]), 0, 0,
                                 (), spec["depth_scale"])
    if "val_frames" in spec:
        cfg.data.train_frames, cfg.data.val_frames = (), spec["val_frames"]
    return cfg


def score_set(ck, root: pathlib.Path, spec: dict) -> dict:
    """{method: {rmse_mm, mae_mm, ms_per_frame}} and the network's ratios to linear and IP-Basic."""
    res = ev.evaluate(eval_config(ck, root, spec), ck, baselines=METHODS, holdout=spec.get("holdout", 0.0),
                      units="kitti", verbose=False)
    out = {}
    for m, r in res["methods"].items():
        a = r["aggregate"]
        out["prjax" if m not in METHODS else m] = {
            "rmse_mm": round(a["rmse"], 1), "mae_mm": round(a["mae"], 1),
            "ms_per_frame": round(1000 * (r["seconds_per_image"]["median"] or 0.0), 1)}
    for ref in ("linear", "classical"):
        out[f"prjax/{ref}"] = {k: round(out["prjax"][k] / out[ref][k], 3) for k in ("rmse_mm", "mae_mm")}
    return out


def beam_sweep(ck, root: pathlib.Path, out: pathlib.Path) -> dict:
    rep = run_robustness(ck, out / "beams", dataset="folder", data_path=root / KITTI_CROPS, lidar="yes",
                         depth_scale=256.0, settings=Settings(densities=(500,), patterns=("uniform",),
                                                              beam_steps=(2, 4), outlier_fractions=(0.05,),
                                                              noise_sigmas=(0.05,), max_frames=0),
                         baselines=("linear", "classical"), verbose=False)
    return {row["label"]: {m: {"rmse_mm": round(1000 * v["rmse"], 1), "mae_mm": round(1000 * v["mae"], 1)}
                           for m, v in row["metrics"].items()}
            for row in rep["protocols"]["beams"]["settings"]}


def pictures(ck, root: pathlib.Path, out: pathlib.Path) -> list[str]:
    fn = inference_fn(ck.config.model)
    names = []
    for key, index in (("kitti_crops", 0), ("pandaset_val", 0)):
        ds = ev.make_eval_dataset(eval_config(ck, root, SETS[key]))
        s = ds.get(index)
        o = fn(ck.variables, s["rgb"][None], s["sparse"][None])
        for name, pred, extra in (("prjax", np.asarray(o["depth"][0]), dict(confidence=np.asarray(o["confidence"][0]))),
                                  ("linear", bl.linear_fill(s["sparse"]), {})):
            save_jpeg(out / "pictures" / f"{key}_{name}.jpg",
                      viz.prediction_panel(s["rgb"], s["sparse"], pred, gt=s["gt"], **extra))
        names.append(key)
    return names


def save_jpeg(path: pathlib.Path, panel: np.ndarray) -> None:
    """A panel at half its size as JPEG (quality 90): the pictures of a shipped model's report stay ~0.3 MB each
    (full-size PNG panels of 1216x352 frames are 2 MB)."""
    small = cv2.resize(panel, (panel.shape[1] // 2, panel.shape[0] // 2), interpolation=cv2.INTER_AREA)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90]):
        raise OSError(f"could not write {path}")


def markdown(ck, args, scores: dict, beams: dict | None, pics: list[str]) -> list[str]:
    lines = [f"# {ck.label} on the real LiDAR frames of ../shared/realdata", "",
             f"Written by `python pretrained/report_outdoor.py --checkpoint {args.checkpoint} --out {args.out}`.", "",
             "| set | prjax RMSE / MAE [mm] | linear | IP-Basic | nearest | prjax / linear (RMSE, MAE) | "
             "prjax / IP-Basic |", "|---|---|---|---|---|---|---|"]
    for key, r in scores.items():
        cell = lambda m: f"{r[m]['rmse_mm']:.0f} / {r[m]['mae_mm']:.0f}"  # noqa: E731
        lines.append(f"| {SETS[key]['label']} | {cell('prjax')} | {cell('linear')} | {cell('classical')} | "
                     f"{cell('nearest')} | {r['prjax/linear']['rmse_mm']:.2f}, {r['prjax/linear']['mae_mm']:.2f} | "
                     f"{r['prjax/classical']['rmse_mm']:.2f}, {r['prjax/classical']['mae_mm']:.2f} |")
    if beams:
        lines += ["", "### Fewer beams (KITTI crops): RMSE / MAE [mm]", "", "| rings | prjax | linear | IP-Basic |",
                  "|---|---|---|---|"]
        for label, r in beams.items():
            net = next(m for m in r if m not in METHODS)
            lines.append(f"| {label} | " + " | ".join(f"{r[m]['rmse_mm']:.0f} / {r[m]['mae_mm']:.0f}"
                                                     for m in (net, "linear", "classical")) + " |")
    for key in pics:
        lines += ["", f"**{SETS[key]['label']}**: prjax, then linear interpolation", "",
                  f"![prjax](pictures/{key}_prjax.jpg)", "", f"![linear](pictures/{key}_linear.jpg)"]
    return lines + [""]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="pretrained/outdoor")
    p.add_argument("--which", default="latest", choices=("best", "latest"))
    p.add_argument("--out", required=True)
    p.add_argument("--realdata", default=str(REALDATA))
    p.add_argument("--scores_only", action="store_true", help="the three sets' scores, no beams or pictures")
    args = p.parse_args(argv)
    enable_compilation_cache()
    root = pathlib.Path(args.realdata).resolve()
    if not (root / "pandaset").is_dir() or not (root / "kitti").is_dir():
        sys.exit(f"error: no PandaSet / KITTI frames under {root} (set --realdata)")
    out = pathlib.Path(args.out).resolve()
    (out / "pictures").mkdir(parents=True, exist_ok=True)
    ck = load_checkpoint(args.checkpoint, which=args.which)
    scores = {k: score_set(ck, root, spec) for k, spec in SETS.items()}
    beams = None if args.scores_only else beam_sweep(ck, root, out)
    pics = [] if args.scores_only else pictures(ck, root, out)
    (out / "report.json").write_text(json.dumps({"checkpoint": str(ck.path), "step": ck.step, "sets": scores,
                                                 "beams_kitti_crops": beams}, indent=1))
    if not args.scores_only:
        (out / "REPORT.md").write_text("\n".join(markdown(ck, args, scores, beams, pics)))
    print(json.dumps(scores, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
