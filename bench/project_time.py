"""Time of prjax.project per frame on the real recordings of ../shared/realdata (prints JSON).

    python bench/project_time.py [--repeat 3]

Per recording: the whole command's time per frame (read the image and cloud, undistort, project, write both
PNGs and frames.txt), and the projection alone (prjax.recording.projection.project) and the show-through filter
alone, each the median over frames and repeats. Record the CPU model with the figures (bench/RESULTS.md).
"""
from __future__ import annotations

import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

from prjax.recording.occlusion import show_through
from prjax.recording.projection import project
from prjax.recording.run import Settings, _Cameras, folder_sources, run_project

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from outdoor_predict import cpu_model  # noqa: E402

REAL = pathlib.Path(os.environ.get("PRJAX_REALDATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "realdata"))


def recordings(tmp: pathlib.Path) -> dict:
    lf, a = REAL / "kitti" / "lidar_frames", REAL / "acfr_vlp16"
    (tmp / "acfr_pcd").mkdir(exist_ok=True)
    for n in (1, 2, 3):
        link = tmp / "acfr_pcd" / f"pose{n}.pcd"
        if not link.exists():
            os.symlink(a / "pcd" / f"pose{n}_full.pcd", link)
    return {"kitti_object (1242x375, HDL-64E .bin)": (lf / "image", lf / "velodyne", lf / "calib", None, False),
            "acfr fisheye (1920x1208, VLP-16 ASCII .pcd, undistorted)": (a / "images", tmp / "acfr_pcd",
                                                                        a / "camera_info.yaml", a / "T_cam_lidar.txt", False)}


def main(repeat: int) -> dict:
    out = {"cpu": cpu_model(), "cores": os.cpu_count(), "repeat": repeat, "recordings": {}}
    with tempfile.TemporaryDirectory() as d:
        tmp = pathlib.Path(d)
        for name, (img, pc, cal, T, inv) in recordings(tmp).items():
            totals, proj_s, filt_s = [], [], []
            for r in range(repeat):
                sources, _ = folder_sources(img, pc, cal, T, inv, Settings())
                t0 = time.perf_counter()
                s = run_project(sources, tmp / f"o{r}{abs(hash(name))}", Settings(), log=None)
                totals.append((time.perf_counter() - t0) / s["frames"])
                cams = _Cameras(None)
                for src in sources:
                    rgb = src.read_image()
                    K, _ = cams.get(src.rig.camera, rgb.shape[1], rgb.shape[0])
                    xyz = src.read_xyz()
                    t1 = time.perf_counter()
                    p = project(xyz, src.rig.T_cam_lidar, K, rgb.shape[0], rgb.shape[1])
                    t2 = time.perf_counter()
                    show_through(p.depth)
                    t3 = time.perf_counter()
                    proj_s.append(t2 - t1)
                    filt_s.append(t3 - t2)
            out["recordings"][name] = {"frames": s["frames"], "command_s_per_frame": float(np.median(totals)),
                                       "projection_s": float(np.median(proj_s)),
                                       "show_through_filter_s": float(np.median(filt_s))}
    return out


if __name__ == "__main__":
    n = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 3
    print(json.dumps(main(n), indent=1))
