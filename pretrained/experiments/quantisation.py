"""Issue 17 (6): how much does the prediction move when the sparse points are quantised to a 16-bit PNG
(1/256 m steps, <= 1.95 mm apart)? On the shared real NYU frames, float points vs the same points
rounded to 1/256 m, through the model's own inference function (its inference settings included).

    python pretrained/experiments/quantisation.py CHECKPOINT [CHECKPOINT ...]   -> JSON on stdout
"""
import json
import os
import pathlib
import sys

import numpy as np

import prjax
from prjax.checkpoint import load_checkpoint
from prjax.data.nyu import NYUDataset
from prjax.readout import inference_fn

REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", pathlib.Path(__file__).resolve().parents[3] / "shared" /
                                       "realdata"))


def main(paths):
    prjax.enable_compilation_cache()
    out = {}
    for path in paths:
        ck = load_checkpoint(path, which="latest")
        f = inference_fn(ck.config.model)
        res = {}
        for h, w in ((228, 304), (480, 640)):
            ds = NYUDataset(REALDATA / "nyu", split="val", height=h, width=w, num_sparse=500)
            rows = []
            for i in range(len(ds)):
                s = ds.get(i)
                q = np.round(s["sparse"] * 256.0) / 256.0
                a = np.asarray(f(ck.variables, s["rgb"][None], s["sparse"][None])["depth"])[0, ..., 0]
                b = np.asarray(f(ck.variables, s["rgb"][None], q[None].astype(np.float32))["depth"])[0, ..., 0]
                d = np.abs(a - b)
                rows.append({"max_input_change_mm": float(np.abs(q - s["sparse"]).max() * 1000),
                             "pixels_over_0.1m": int((d > 0.1).sum()), "pixels": int(d.size),
                             "max_change_m": float(d.max()), "mean_change_mm": float(d.mean() * 1000)})
            res[f"{w}x{h}"] = rows
        out[str(path)] = res
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
