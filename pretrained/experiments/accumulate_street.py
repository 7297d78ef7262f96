"""Accumulated targets (prjax.recording.accumulate) checked where the truth is known: synthetic street drives.

    python pretrained/experiments/accumulate_street.py [--drives 12] [--window 5] [--picture PATH.png]

Each drive (:func:`prjax.data.drive.street_drive`, validation streets 0..drives-1, the KITTI rig on even
drives and the PandaSet rig on odd ones, the bottom-centre 256x960 window): the rig at 10 m/s along the road
for 2k+1 frames at 10 Hz, one car ahead in the ego lane and two oncoming moving, parked cars static. Every
sweep (world points, each with the primitive it hit) is moved into the centre frame's camera
(:func:`prjax.recording.accumulate.sweep_map`, exact poses) and the window accumulated with these settings
(raw; moving-object confirmation only, min_confirm 2; show-through filter only; both; both with min_confirm 1
and 3; both after :func:`own_sweep_occluders`, a rule tried here), plus the single sweep alone and an oracle (the
other sweeps' moving-car points removed by the truth, then the show-through filter).
Each target (its uint16 encoding at depth scale 256, as gt/ holds it) is scored against the centre frame's
depth render on the pixels both have: density, MAE, RMSE, share off by more than 5 % and by more than 1 m,
the share of the target's pixels on moving cars, the moving cars' points of the other sweeps that it keeps (and
its static points of other sweeps), and of its pixels off by more than 1 m the shares that are moving-car points
of other sweeps and that lie where the camera sees a moving car (background seen where a car now is), and its
cabin's glass (which returns 10 % of the pulses).
Prints JSON (per rig and pooled over the drives; errors pooled over pixels).
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

import cv2
import numpy as np

from prjax import viz
from prjax.data import drive as drive_lib
from prjax.data import street, synthetic
from prjax.recording.accumulate import AccumulateSettings, accumulate_maps, sweep_map
from prjax.recording.occlusion import OcclusionFilter

H, W, SCALE = 256, 960, 256.0
RIGS = ("kitti", "pandaset")


def settings(k: int) -> dict:
    return {"raw": AccumulateSettings(k, min_confirm=0, occlusion=None),
            "moving": AccumulateSettings(k, min_confirm=2, occlusion=None),
            "show-through": AccumulateSettings(k, min_confirm=0, occlusion=OcclusionFilter()),
            "both": AccumulateSettings(k, min_confirm=2, occlusion=OcclusionFilter())}


def window_K(camera: str) -> np.ndarray:
    y0, x0 = street.window(camera, H, W, None)
    K = street.CAMERAS[camera].K.astype(np.float64)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def drive_maps(index: int, camera: str, k: int) -> dict:
    """The window's sweeps moved into the centre camera (metres), which of their pixels are moving-car points,
    and the centre frame's render."""
    drive = drive_lib.street_drive(0, index)
    rng = np.random.default_rng(np.random.SeedSequence([0, index, 51]))
    lidar = street.LIDARS[street.CAMERAS[camera].lidar]
    mount = [rng.uniform(lo, hi) for lo, hi in lidar.mount]
    K = window_K(camera)
    T = np.linalg.inv(drive.camera_to_world(0))
    moving_ids = drive.moving_prims()
    maps, moving = [], []
    for t in range(-k, k + 1):
        pts = drive_lib.sweep(drive, t, K, H, W, lidar, mount, rng)
        m = sweep_map(pts.world, T, K, H, W, depth_scale=SCALE, min_depth=0.1)
        mm = sweep_map(pts.world[np.isin(pts.prim, moving_ids)], T, K, H, W, depth_scale=SCALE, min_depth=0.1)
        maps.append(m)
        moving.append((mm > 0) & (np.abs(mm - m) < 1e-6))       # the pixel's winning point is a moving car's
    scene = drive.scene_at(0)
    rgb, depth = synthetic.render(scene, K.astype(np.float32), H, W, rng)
    seen = synthetic._cast_rays(scene, K.astype(np.float32), H, W)[2]           # the primitive of each pixel
    glass = np.isin(seen, [m.prims[1] for m in drive.movers]) & (depth > 0)     # a car's cabin
    return dict(maps=maps, moving=moving, rgb=rgb, depth=depth, own=k,
                seen_moving=np.isin(seen, moving_ids) & (depth > 0), seen_glass=glass)


def own_sweep_occluders(maps: list, own: int, along: int, across: int, margin: float = 0.2) -> list:
    """A rule tried here (not in prjax.recording): drop a point of another sweep where the frame's own sweep has a
    point nearer by more than ``margin`` (relative) within ``along`` rows and ``across`` columns, on either side:
    the own sweep shows where things are at the frame's time, so a point behind it (the background that other
    sweeps saw where a moving car now stands) is hidden."""
    d = np.where(maps[own] > 0, maps[own], np.inf).astype(np.float32)
    near = cv2.erode(d, np.ones((2 * along + 1, 2 * across + 1), np.uint8))
    return [m if j == own else np.where(near < m * (1 - margin), 0, m).astype(np.float32) for j, m in enumerate(maps)]


def targets(dm: dict, k: int) -> dict:
    """name -> (target depth in metres as gt/ encodes it, its moving-car pixels of other sweeps, own sweep's,
    its pixels from other sweeps)."""
    maps, moving, own = dm["maps"], dm["moving"], dm["own"]
    none = np.zeros((H, W), bool)
    out = {"single": (maps[own], none, moving[own], none)}
    oracle = [m if j == own else np.where(moving[j], 0, m) for j, m in enumerate(maps)]
    runs = dict((name, (maps, s)) for name, s in settings(k).items())
    for c in (1, 3):
        runs[f"both, min_confirm {c}"] = (maps, AccumulateSettings(k, min_confirm=c))
    for along in (6, 10, 20):
        runs[f"both + own-sweep occluders a{along} c3"] = (own_sweep_occluders(maps, own, along, 3), settings(k)["both"])
    runs["oracle moving + show-through"] = (oracle, AccumulateSettings(k, min_confirm=0))
    for name, (ms, s) in runs.items():
        acc = accumulate_maps(ms, own, s, SCALE)
        other = np.zeros((H, W), bool)
        for j in range(len(maps)):
            if j != own:
                other |= (acc.source == j - own) & moving[j]
        from_others = (acc.source != -999) & (acc.source != 0)
        out[name] = (acc.encoded / SCALE, other, (acc.source == 0) & moving[own], from_others)
    return out


def score(target, moving_other, moving_own, other, truth, seen_moving, seen_glass) -> dict:
    """Sums over one frame's pixels (pooled over frames by :func:`summary`)."""
    pts = target > 0
    both = pts & (truth > 0)
    e = target[both] - truth[both]
    off1m = both & (np.abs(target - truth) > 1.0)
    return {"pixels": int(pts.sum()), "scored": int(both.sum()), "abs": float(np.abs(e).sum()),
            "sq": float((e ** 2).sum()), "off5": int((np.abs(e) > 0.05 * truth[both]).sum()),
            "off1m": int(off1m.sum()), "off1m_moving_other": int((off1m & moving_other).sum()),
            "off1m_seen_moving": int((off1m & seen_moving).sum()), "off1m_seen_glass": int((off1m & seen_glass).sum()),
            "moving_other": int(moving_other.sum()),
            "moving_own": int(moving_own.sum()), "static_other": int((other & ~moving_other & pts).sum()),
            "frames": 1}


def summary(rows: list[dict], single_pixels: int) -> dict:
    s = {key: sum(r[key] for r in rows) for key in rows[0]}
    moving_window = s["window_moving"]
    n = s["scored"]
    return {"density": s["pixels"] / (s["frames"] * H * W), "x_single": s["pixels"] / single_pixels,
            "mae": s["abs"] / n, "rmse": float(np.sqrt(s["sq"] / n)), "off5": s["off5"] / n,
            "off1m": s["off1m"] / n, "no_truth": 1 - n / s["pixels"],
            "moving_share": (s["moving_other"] + s["moving_own"]) / s["pixels"],
            "moving_other_kept": s["moving_other"], "moving_other_in_window": moving_window,
            "off1m_from_moving_other": s["off1m_moving_other"] / max(s["off1m"], 1),
            "off1m_where_camera_sees_moving_car": s["off1m_seen_moving"] / max(s["off1m"], 1),
            "off1m_where_camera_sees_its_glass": s["off1m_seen_glass"] / max(s["off1m"], 1),
            "static_other": s["static_other"]}


def picture(dm: dict, tg: dict, path: pathlib.Path) -> None:
    truth = dm["depth"]
    vmax = 60.0
    rgb = (dm["rgb"] * 255).astype(np.uint8)

    def sparse(d, r):
        return viz.draw_sparse(None, d, radius=r, vmin=1.0, vmax=vmax)

    def error(d):
        return viz.colorize_error(d, np.where(d > 0, truth, 0), vmax=2.0)

    tiles = [(rgb, "RGB (centre frame)"), (sparse(tg["single"][0], 1), "single sweep"),
             (sparse(tg["raw"][0], 0), "accumulated, raw"), (sparse(tg["both"][0], 0), "accumulated, both filters"),
             (error(tg["raw"][0]), "|raw - render| (0-2 m)"), (error(tg["both"][0]), "|both - render| (0-2 m)")]
    tiles = [viz._label(cv2.resize(t, (W // 2, H // 2), interpolation=cv2.INTER_NEAREST), s) for t, s in tiles]
    img = viz.tile_images(tiles, 2)
    viz.save_png(path, (img // 16) * 16 + 8)            # 16 levels a channel: the PNG stays < 200 KB


def main(drives: int, k: int, pic: str | None) -> dict:
    t0 = time.time()
    rows = {}
    for d in range(drives):
        camera = RIGS[d % 2]
        dm = drive_maps(d, camera, k)
        tg = targets(dm, k)
        if pic and d == 0:
            picture(dm, tg, pathlib.Path(pic))
        own = dm["own"]
        window_moving = sum(int(m.sum()) for j, m in enumerate(dm["moving"]) if j != own)
        for name, (target, mo, mown, other) in tg.items():
            r = score(target, mo, mown, other, dm["depth"], dm["seen_moving"], dm["seen_glass"])
            r["window_moving"] = window_moving
            for group in (camera, "all"):
                rows.setdefault(group, {}).setdefault(name, []).append(r)
    out = {"drives": drives, "window": k, "size": [H, W], "seconds": round(time.time() - t0, 1)}
    for group, by_name in rows.items():
        single = sum(r["pixels"] for r in by_name["single"])
        out[group] = {name: summary(rs, single) for name, rs in by_name.items()}
    return out


if __name__ == "__main__":
    args = sys.argv[1:]

    def arg(name, default):
        return args[args.index(name) + 1] if name in args else default

    print(json.dumps(main(int(arg("--drives", 12)), int(arg("--window", 5)), arg("--picture", None)), indent=1))
