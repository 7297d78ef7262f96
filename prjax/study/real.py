"""The study's real-frame section: the first seed's networks and the baselines on ``../shared/realdata``."""
from __future__ import annotations

import copy
import pathlib
import time
from typing import Sequence

from prjax import evaluate as ev
from prjax.study.plots import save_sample_panel

__all__ = ["evaluate_real", "real_data_sets"]

def real_data_sets(root: pathlib.Path, model_config_hw: tuple[int, int], num_sparse_density: float) -> list[dict]:
    """The real evaluation sets present under ``root``: list of dicts (key, title, dataset, path, h, w, n)."""
    sets = []
    nyu = root / "nyu"
    if (nyu / "val").is_dir():
        sets.append(dict(key="nyu", title="NYU Depth V2 (paper protocol: 304x228, 500 uniform points)",
                         dataset="nyu", path=nyu, height=228, width=304, num_sparse=500, units="nyu"))
        h, w = model_config_hw
        # the study's training scale: a 4:3 crop as wide as the training images, same point density
        hh = int(round(w * 0.75 / 4)) * 4
        n = max(10, int(round(num_sparse_density * hh * w)))
        sets.append(dict(key="nyu_small", title=f"NYU Depth V2 at the study's training scale ({w}x{hh}, "
                         f"{n} uniform points = {100 * num_sparse_density:.1f}% as in training)",
                         dataset="nyu", path=nyu, height=hh, width=w, num_sparse=n, units="nyu"))
    kitti = root / "kitti"
    if (kitti / "depth_selection" / "val_selection_cropped").is_dir():
        sets.append(dict(key="kitti", title="KITTI selected validation (1216x352; LiDAR input SIMULATED from "
                         "the ground truth)", dataset="kitti", path=kitti, height=352, width=1216,
                         num_sparse=0, units="kitti"))
    return sets


def evaluate_real(sets: Sequence[dict], base, full_ck, reg_ck, out: pathlib.Path, images_dir: pathlib.Path | None,
                  max_images: int = 0, say=print) -> list[dict]:
    """prjax.evaluate.evaluate of the networks + classical/nearest/mean-sparse on each real set."""

    rows = []
    for s in sets:
        cfg = copy.deepcopy(base)
        cfg = ev.prepare_data_config(cfg, s["dataset"], str(s["path"]), s["height"], s["width"])
        if s["num_sparse"]:
            cfg.data.num_sparse = int(s["num_sparse"])
        cfg.data.val_size = 0
        cfg.seed = 0
        ck, reg = full_ck, reg_ck
        if ck is None and reg is not None:
            ck, reg = reg, None
        t0 = time.time()
        try:
            res = ev.evaluate(cfg, ck, regression=reg, baselines=ev.BASELINE_METHODS,
                              out_dir=out / "real" / s["key"], batch_size=1, max_images=max_images,
                              verbose=False)
        except Exception as e:  # noqa: BLE001
            say(f"[study] real set {s['key']} failed: {type(e).__name__}: {e}")
            rows.append({**s, "path": str(s["path"]), "error": f"{type(e).__name__}: {e}"})
            continue
        picture = None
        if images_dir is not None and ck is not None and s["key"] == "nyu":
            try:
                ds = ev.make_eval_dataset(cfg, max_images)
                frame = ds.get(0)
                picture = save_sample_panel(ck, frame, images_dir / f"real_{s['key']}_full.png", max_width=460)
            except Exception as e:  # noqa: BLE001
                say(f"[study] picture for {s['key']} failed: {e}")
        rows.append({**s, "path": str(s["path"]), "num_images": res["num_images"], "seconds": time.time() - t0,
                     "methods": {k: {"label": m["label"], "aggregate": m["aggregate"],
                                     "aggregate_si": m["aggregate_si"]} for k, m in res["methods"].items()},
                     "table": res["table"], "picture": None if picture is None else str(picture)})
    return rows
