"""Score checkpoints on the shared real NYU frames (500 uniform points, seeded by frame index) at 304x228 and
640x480: RMSE of the full PR output, the planes-only read-out, the argmax decode and linear interpolation.

    python pretrained/experiments/score_real.py WORKDIR [WORKDIR ...]     -> one JSON object on stdout
"""
import json
import os
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

import prjax
from prjax import pr
from prjax.baselines import linear_fill
from prjax.checkpoint import load_checkpoint
from prjax.data.nyu import NYUDataset
from prjax.model import forward

REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", pathlib.Path(__file__).resolve().parents[3] / "shared" /
                                       "realdata"))


def rmse(p, g):
    m = g > 0
    return float(np.sqrt(np.mean((p[m] - g[m]) ** 2)))


def main(paths):
    prjax.enable_compilation_cache()
    frames = {(h, w): [s for s in map(NYUDataset(REALDATA / "nyu", split="val", height=h, width=w,
                                                 num_sparse=500).get, range(4))] for h, w in ((228, 304), (480, 640))}
    out = {}
    for path in paths:
        ck = load_checkpoint(path, which="latest")

        @jax.jit
        def f(v, rgb, sp):
            o = forward(ck.model, ck.config.model, v, rgb, sp)
            return o["depth"], o["plane_depth"], pr.decode(o["plane_index"], o["residual"], o["planes"])

        res = {}
        for (h, w), fr in frames.items():
            r = {"pr": [], "planes": [], "argmax": [], "linear": []}
            for s in fr:
                g = s["gt"][..., 0]
                d, pe, ad = (np.asarray(a)[0, ..., 0] for a in f(ck.variables, jnp.asarray(s["rgb"][None]),
                                                                 jnp.asarray(s["sparse"][None])))
                for k, p in (("pr", d), ("planes", pe), ("argmax", ad), ("linear", linear_fill(s["sparse"])[..., 0])):
                    r[k].append(rmse(p, g))
            res[f"{w}x{h}"] = {k: [round(x, 4) for x in v] + [round(float(np.mean(v)), 4)] for k, v in r.items()}
        out[str(path)] = res
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
