"""Seconds per frame of the linear-interpolation baseline (prjax.baselines.linear_fill) at LiDAR densities, before
and after its LAPACK calls were put on one thread, on an idle and on a busy machine.

    python bench/linear_fill.py [--load 2] [--repeats 3]
    -> one JSON line: per frame set, the median wall and CPU seconds of "before" (the previous code:
       scipy's LinearNDInterpolator with OpenBLAS's default threads) and "after" (linear_fill), and their ratio

``--load N`` starts N busy processes (a Python loop each) for the timed part, as a training run or a test
suite beside an evaluation does. The frames: the real PandaSet (960x540, ~12,000 points) and KITTI scans
(1242x375 / 1216x352, ~18,000-20,000 points) of ../shared/realdata. Both versions give the same numbers
(tests/test_baselines.py); the CPU model is printed with the figures, and speeds compare as ratios in one run.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import time

import cv2
import numpy as np
import scipy.interpolate
import scipy.spatial

from prjax.baselines import linear_fill, nearest_fill

REAL = pathlib.Path(os.environ.get("PRJAX_REALDATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "realdata"))
SETS = {"pandaset 960x540": ("pandaset/sparse/*.png", 1000.0),
        "kitti scans 1242x375": ("kitti/lidar_frames/velodyne_raw/*.png", 256.0),
        "kitti crops 1216x352": ("kitti/depth_selection/val_selection_cropped/velodyne_raw/*.png", 256.0)}


def before(d: np.ndarray) -> np.ndarray:
    """linear_fill as it was (no thread limit): the reference of the timings."""
    out = nearest_fill(d)[..., 0]
    v, u = np.nonzero(d > 0)
    tri = scipy.spatial.Delaunay(np.stack([u, v], axis=1).astype(np.float64))
    gy, gx = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    lin = scipy.interpolate.LinearNDInterpolator(tri, d[v, u].astype(np.float64))(gx, gy)
    inside = np.isfinite(lin)
    out[inside] = lin[inside]
    np.clip(out, float(d[v, u].min()), float(d[v, u].max()), out=out)
    out[v, u] = d[v, u]
    return out[..., None]


def timed(fn, d, repeats):
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn(d)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def cpu_model() -> str:
    try:
        info = pathlib.Path("/proc/cpuinfo").read_text().splitlines()
        get = lambda k: next((ln.split(":", 1)[1].strip() for ln in info if ln.startswith(k)), "?")  # noqa: E731
        return f"{get('model name')} (family {get('cpu family')}, model {get('model')})"
    except OSError:
        return platform.processor()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the timing")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=3, help="frames per set")
    args = ap.parse_args(argv)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        res = {"cpu": cpu_model(), "cores": os.cpu_count(), "load": args.load, "sets": {}}
        for name, (pattern, scale) in SETS.items():
            files = sorted(glob.glob(str(REAL / pattern)))[: args.frames]
            if not files:
                continue
            rows = []
            for f in files:
                d = cv2.imread(f, cv2.IMREAD_UNCHANGED).astype(np.float32) / scale
                assert np.array_equal(before(d), linear_fill(d))
                (bw, bc), (aw, ac) = timed(before, d, args.repeats), timed(linear_fill, d, args.repeats)
                rows.append((bw, bc, aw, ac, int((d > 0).sum())))
            bw, bc, aw, ac, n = (statistics.median(x) for x in zip(*rows))
            res["sets"][name] = {"points": int(n), "before_wall_s": round(bw, 3), "before_cpu_s": round(bc, 3),
                                 "after_wall_s": round(aw, 3), "after_cpu_s": round(ac, 3),
                                 "speedup_wall": round(bw / aw, 1)}
    finally:
        for p in busy:
            p.kill()
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
