"""Prediction time of the shipped outdoor model per frame, with its read-out and with the single-size one, in one run.

    python bench/outdoor_predict.py [--repeats 3] [--checkpoint pretrained/outdoor]

One real frame of each size under ../shared/realdata (a KITTI crop, 1216x352, and a PandaSet frame, 960x540),
batch 1, ``prjax.readout.inference_fn`` as evaluate and predict call it (the linear prior included, NumPy out).
The two read-outs alternate (after one call of each that compiles), so that both see the same machine load;
the medians and their ratio are printed as JSON with the CPU model. Skips a size whose frames are absent.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

import numpy as np

from prjax import enable_compilation_cache
from prjax import evaluate as ev
from prjax.checkpoint import load_checkpoint
from prjax.readout import inference_fn, single_size

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "pretrained"))
import report_outdoor as ro  # noqa: E402

SIZES = {"1216x352": "kitti_crops", "960x540": "pandaset_val"}


def cpu_model() -> str:
    try:
        info = pathlib.Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    get = lambda key: next((ln.split(":", 1)[1].strip() for ln in info if ln.startswith(key)), "?")  # noqa: E731
    return f"{get('model name')} (family {get('cpu family')}, model {get('model')}), {os.cpu_count()} CPUs"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="pretrained/outdoor")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    enable_compilation_cache()
    ck = load_checkpoint(a.checkpoint, which="latest")
    shipped = ck.config.model
    fns = {"shipped": inference_fn(shipped), "single_size": inference_fn(single_size(shipped))}
    root = ro.REALDATA.resolve()
    res = {"cpu": cpu_model(), "checkpoint": a.checkpoint, "repeats": a.repeats,
           "read_out": {"inference_scales": list(shipped.get("inference_scales") or ()),
                        "inference_flat_spread": float(shipped.get("inference_flat_spread") or 0.0)}, "sizes": {}}
    for label, key in SIZES.items():
        spec = ro.SETS[key]
        if not (root / spec["path"]).is_dir():
            res["sizes"][label] = "skipped: no frames"
            continue
        s = ev.make_eval_dataset(ro.eval_config(ck, root, spec)).get(0)
        rgb, sparse = s["rgb"][None], s["sparse"][None]
        times = {k: [] for k in fns}
        for _ in range(a.repeats + 1):                 # the first round compiles
            for name, fn in fns.items():
                t = time.perf_counter()
                np.asarray(fn(ck.variables, rgb, sparse)["depth"])
                times[name].append(time.perf_counter() - t)
        med = {k: statistics.median(v[1:]) for k, v in times.items()}
        res["sizes"][label] = {"frame": f"{rgb.shape[2]}x{rgb.shape[1]}", **{f"{k}_s": round(v, 3) for k, v in med.items()},
                               "ratio": round(med["shipped"] / med["single_size"], 2),
                               "first_call_s": {k: round(v[0], 2) for k, v in times.items()}}
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
