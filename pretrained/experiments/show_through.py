"""The show-through filter (prjax.recording.occlusion) measured where the truth is known and on real frames.

    python pretrained/experiments/show_through.py street  [--frames 24]      # synthetic street world: precision/recall
    python pretrained/experiments/show_through.py real                        # PandaSet val vs gt/, KITTI scans holdout

Street world: the scan (rays cast from the LiDAR's own mount) against the camera's depth render; a scan point
is hidden (shows through) when the render at its pixel is nearer by more than max(0.1 m, 3 %). Prints JSON:
per setting the precision and recall of the removed points, and linear / IP-Basic ('classical') RMSE and MAE
against the render with and without the filter. Real: PandaSet val 00021-00027 against gt/ (a second LiDAR),
the KITTI lidar_frames with a seeded holdout of 20 % of the scan points as target (the targets are filtered
the same way as the input only in 'target filtered' rows).
"""
from __future__ import annotations

import json
import pathlib
import sys

import cv2
import numpy as np

from prjax import baselines
from prjax.data.street import StreetDataset
from prjax.recording.occlusion import OcclusionFilter, show_through

REAL = pathlib.Path(__file__).resolve().parents[2].parent / "shared" / "realdata"
SETTINGS = {"off": None, "a12c2m10": OcclusionFilter(12, 2, 0.1), "a8c2m10": OcclusionFilter(8, 2, 0.1),
            "a20c2m10": OcclusionFilter(20, 2, 0.1), "a12c1m10": OcclusionFilter(12, 1, 0.1),
            "a12c3m10": OcclusionFilter(12, 3, 0.1), "a12c2m05": OcclusionFilter(12, 2, 0.05),
            "a12c2m20": OcclusionFilter(12, 2, 0.2), "a30c2m10": OcclusionFilter(30, 2, 0.1),
            "a30c2m20": OcclusionFilter(30, 2, 0.2), "a20c2m20": OcclusionFilter(20, 2, 0.2),
            "a30c3m10": OcclusionFilter(30, 3, 0.1), "a40c2m10": OcclusionFilter(40, 2, 0.1)}


def _err(pred, gt):
    m = gt > 0
    e = pred[m] - gt[m]
    return float(np.sqrt(np.mean(e ** 2))), float(np.mean(np.abs(e)))


def _fills(sparse, gt, out, key):
    for name in ("linear", "classical"):
        r, a = _err(baselines.BASELINES[name](sparse)[..., 0], gt)
        out.setdefault(f"{name}_rmse", []).append(r)
        out.setdefault(f"{name}_mae", []).append(a)


def street(n: int) -> dict:
    ds = StreetDataset(n, 256, 960, seed=0, split="val")
    res = {k: {} for k in SETTINGS}
    for i in range(n):
        s = ds.get(i)
        sp, gt = s["sparse"][..., 0], s["gt"][..., 0]
        sp, gt = np.squeeze(sp), np.squeeze(gt)
        pts = sp > 0
        truth = pts & (gt > 0) & (sp - gt > np.maximum(0.1, 0.03 * sp))
        for k, st in SETTINGS.items():
            rm = np.zeros_like(pts) if st is None else show_through(sp, st)
            r = res[k]
            r.setdefault("removed", []).append(int(rm.sum()))
            r.setdefault("hidden", []).append(int(truth.sum()))
            r.setdefault("tp", []).append(int((rm & truth).sum()))
            r.setdefault("points", []).append(int(pts.sum()))
            _fills(np.where(rm, 0, sp).astype(np.float32), gt, r, k)
    table = {}
    for k, r in res.items():
        tp, rm, hid = sum(r["tp"]), sum(r["removed"]), sum(r["hidden"])
        table[k] = {"points": sum(r["points"]), "hidden": hid, "removed": rm,
                    "precision": tp / rm if rm else None, "recall": tp / hid if hid else None,
                    **{m: float(np.mean(r[m])) for m in ("linear_rmse", "linear_mae", "classical_rmse", "classical_mae")}}
    return table


def _read(p, scale):
    return cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float32) / scale


def real() -> dict:
    out = {}
    ps = REAL / "pandaset"
    frames = [f"{i:05d}" for i in range(21, 28)]
    for k, st in SETTINGS.items():
        r = {}
        for f in frames:
            sp, gt = _read(ps / "sparse" / f"{f}.png", 1000), _read(ps / "gt" / f"{f}.png", 1000)
            if st is not None:
                sp = np.where(show_through(sp, st), 0, sp).astype(np.float32)
            _fills(sp, gt, r, k)
        out.setdefault("pandaset_val", {})[k] = {m: float(np.mean(v)) for m, v in r.items()}
    kt = REAL / "kitti" / "lidar_frames" / "velodyne_raw"
    for k, st in SETTINGS.items():
        r = {}
        for p in sorted(kt.glob("*.png")):
            sp = _read(p, 256)
            rng = np.random.default_rng(0)
            hold = (sp > 0) & (rng.random(sp.shape) < 0.2)
            inp, tgt = np.where(hold, 0, sp).astype(np.float32), np.where(hold, sp, 0)
            if st is not None:
                inp = np.where(show_through(inp, st), 0, inp).astype(np.float32)
            _fills(inp, tgt, r, k)
        out.setdefault("kitti_scans_holdout0.2", {})[k] = {m: float(np.mean(v)) for m, v in r.items()}
    return out


if __name__ == "__main__":
    mode = sys.argv[1]
    n = int(sys.argv[sys.argv.index("--frames") + 1]) if "--frames" in sys.argv else 24
    print(json.dumps(street(n) if mode == "street" else real(), indent=1))
