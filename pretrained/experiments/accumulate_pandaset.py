"""Accumulated targets on PandaSet (issue 50, item 2): the target against the forward LiDAR, and moving objects.

    python pretrained/experiments/accumulate_pandaset.py [--window 5] [--last 40]

For the training frames 00000-00020 (source frames 0-40, even) of ../shared/realdata/pandaset, the sweeps of
pandaset_raw within the window (and at most source frame --last, so that no sweep of the validation frames'
time, source 42 on, is used) are accumulated into each frame's camera with prjax.recording.accumulate, in four
settings (no filter, the moving-object filter, the show-through filter, both). Printed (JSON): per setting the
target's pixels (and x the single sweep's), and on the pixels it shares with pandaset/gt/ (the PandarGT, a second
LiDAR) MAE, RMSE and the share off by more than 2 m, beside the single sweep's; and, with the source's cuboids
(stationary False = moving), how many of the target's pixels are moving objects' points of *other* sweeps
(the points that land in the wrong place).
"""
from __future__ import annotations

import csv
import json
import pathlib
import sys

import cv2
import numpy as np

from prjax.recording.accumulate import AccumulateSettings, accumulate_maps, sweep_map, window_indices
from prjax.recording.occlusion import OcclusionFilter

REAL = pathlib.Path(__file__).resolve().parents[2].parent / "shared" / "realdata"
SETTINGS = {"none": AccumulateSettings(5, 0, 0.03, None), "moving": AccumulateSettings(5, 2, 0.03, None),
            "show_through": AccumulateSettings(5, 0, 0.03, OcclusionFilter()),
            "both": AccumulateSettings(5, 2, 0.03, OcclusionFilter())}


def moving_mask(xyz: np.ndarray, cuboid_csv: pathlib.Path) -> np.ndarray:
    """Points inside a cuboid marked not stationary (world frame; dimensions.x along the yaw-rotated x)."""
    out = np.zeros(len(xyz), bool)
    for r in csv.DictReader(open(cuboid_csv)):
        if r["stationary"] != "False":
            continue
        c = np.array([float(r[f"position.{a}"]) for a in "xyz"])
        d = np.array([float(r[f"dimensions.{a}"]) for a in "xyz"])
        yaw = float(r["yaw"])
        q = xyz - c
        x = np.cos(yaw) * q[:, 0] + np.sin(yaw) * q[:, 1]
        y = -np.sin(yaw) * q[:, 0] + np.cos(yaw) * q[:, 1]
        out |= (np.abs(x) <= d[0] / 2) & (np.abs(y) <= d[1] / 2) & (np.abs(q[:, 2]) <= d[2] / 2)
    return out


def stats(d, gt):
    m = (d > 0) & (gt > 0)
    e = np.abs(d[m] - gt[m])
    return {"pixels": int((d > 0).sum()), "common": int(m.sum()), "mae": float(e.mean()),
            "rmse": float(np.sqrt((e ** 2).mean())), "off_2m": float((e > 2).mean())}


def main(window: int, last: int) -> dict:
    raw, ps = REAL / "pandaset_raw", REAL / "pandaset"
    K = np.loadtxt(raw / "K.txt").reshape(3, 3)
    c2w = np.loadtxt(raw / "camera_to_world.txt").reshape(-1, 4, 4)
    sweeps = {j: np.load(raw / "sweeps" / f"{j:05d}.npz")["xyz"].astype(np.float64) for j in range(last + 1)}
    moving = {j: moving_mask(sweeps[j], raw / "cuboids" / f"{j:05d}.csv") for j in sweeps}
    rows = {k: [] for k in ["single", *SETTINGS]}
    for i in range(0, last // 2 + 1):
        s = 2 * i
        gt = cv2.imread(str(ps / "gt" / f"{i:05d}.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        idx = window_indices(s, last + 1, window)
        T = np.linalg.inv(c2w[s])
        maps = [sweep_map(sweeps[j], T, K, 540, 960, depth_scale=1000, min_depth=0.1) for j in idx]
        mov = [sweep_map(sweeps[j][moving[j]], T, K, 540, 960, depth_scale=1000, min_depth=0.1)
               if moving[j].any() else np.zeros_like(maps[0]) for j in idx]
        mov_win = [(m > 0) & (mv == m) for m, mv in zip(maps, mov)]          # the pixel's winner is a moving point
        own = idx.index(s)
        rows["single"].append({**stats(maps[own], gt), "moving_other_sweeps": 0})
        for name, st in SETTINGS.items():
            a = accumulate_maps(maps, own, st, 1000.0)
            src = a.source + own
            other_moving = sum(int(((src == jj) & mov_win[jj] & (a.depth > 0)).sum()) for jj in range(len(idx)) if jj != own)
            raw_other_moving = sum(int(mov_win[jj].sum()) for jj in range(len(idx)) if jj != own)
            rows[name].append({**stats(a.depth, gt), "moving_other_sweeps": other_moving,
                               "moving_other_sweeps_before": raw_other_moving})
    table = {}
    for name, r in rows.items():
        table[name] = {k: float(np.mean([x[k] for x in r])) for k in r[0]}
        table[name]["density_x"] = table[name]["pixels"] / table["single"]["pixels"]
    return {"window": window, "last_source_frame": last, "frames": len(rows["single"]), "mean_per_frame": table}


if __name__ == "__main__":
    w = int(sys.argv[sys.argv.index("--window") + 1]) if "--window" in sys.argv else 5
    last = int(sys.argv[sys.argv.index("--last") + 1]) if "--last" in sys.argv else 40
    print(json.dumps(main(w, last), indent=1))
