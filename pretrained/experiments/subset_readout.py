"""The network on random subsets of the scan, averaged (O37, not kept): read-outs of one checkpoint, no training.

    python pretrained/experiments/subset_readout.py [CHECKPOINT]      # default pretrained/outdoor

Stage 2 trains the outdoor network to predict held-out points from the other 80 % of a scan; at inference it
sees every point. This scores, on spread_blend.py's four sets (report_outdoor.py's three and
``pandaset_val_holdout``, the PandaSet validation frames with 20 % of their own scan held out):

* ``net``, ``linear``: the single-size network on every point (``prjax.readout.single_size``) and linear
  interpolation;
* ``o36``: the shipped read-out of O36 (the mean of the sizes 0.75, 1, 1.25 on every point, pulled to linear
  where the Delaunay triangle of the points is flat, spread < 0.2);
* ``sub<keep>x<K>``: the mean of the network on K random subsets of the points (each point kept with
  probability keep; subset k of a frame is seeded by k and a checksum of the frame's points, so the draws
  differ from frame to frame but repeat from run to run), each with its own linear prior, pulled to linear
  as O36 (the spread and the linear fill of every point); ``sub0.8x4_draw<j>``: four disjoint draws of four
  subsets (subsets 4j..4j+3), the spread of one draw; ``sub0.8x4_nopull`` without the pull;
  ``sub0.8x4_present``: at a pixel with an input point, the mean of those of the four subsets that kept it.

Prints RMSE / MAE [m] (means over frames) and the ratios to linear. Nothing here changes the shipped model.
"""
from __future__ import annotations

import pathlib
import sys
import zlib

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from spread_blend import score_sets  # noqa: E402

from prjax import baselines as bl  # noqa: E402
from prjax.readout import resize_inputs, resize_outputs  # noqa: E402

SIZES = (0.75, 1.0, 1.25)
N_SUBSETS = 16                       # of keep 0.8: K = 4, 8, 16 are its first K
OTHER_KEEPS = (0.7, 0.6)             # K = 4 each


def subsets(sparse, n: int, keep: float) -> list[np.ndarray]:
    """``n`` subsets of the (H, W, 1) points: subset k keeps a point where ``default_rng([k, crc32(points), keep in %])``'s
    uniform draw over the pixels is below ``keep``."""
    seed = zlib.crc32(np.ascontiguousarray(sparse, np.float32).tobytes())
    return [np.where((sparse > 0) & (np.random.default_rng([k, seed, round(keep * 100)]).random(sparse.shape) < keep),
                     sparse, 0.0).astype(np.float32) for k in range(n)]


def variants(fn, variables, s) -> dict:
    rgb, sp = s["rgb"][None], s["sparse"]
    h, w = sp.shape[:2]

    def run(points, f=1.0):
        if f == 1.0:
            return np.asarray(fn(variables, rgb, points[None])["depth"][0, ..., 0])
        r, p = resize_inputs(rgb, points[None], (round(h * f), round(w * f)))
        return resize_outputs({"depth": np.asarray(fn(variables, r, p)["depth"])}, (h, w))["depth"][0, ..., 0]

    lin = bl.linear_fill(sp)[..., 0]
    g = np.minimum(1.0, bl.triangle_spread(sp)[..., 0] / 0.2)

    def pull(d):
        return lin + g * (d - lin)

    full = {f: run(sp, f) for f in SIZES}
    out = {"linear": lin, "net": full[1.0], "o36": pull(np.mean(list(full.values()), axis=0))}
    subs = subsets(sp, N_SUBSETS, 0.8)
    depths = [run(p) for p in subs]
    for k in (1, 4, 8, 16):
        out[f"sub0.8x{k}"] = pull(np.mean(depths[:k], axis=0))
    for j in range(1, 4):
        out[f"sub0.8x4_draw{j}"] = pull(np.mean(depths[4 * j:4 * j + 4], axis=0))
    d4, kept = np.stack(depths[:4]), np.stack([p[..., 0] > 0 for p in subs[:4]])
    out["sub0.8x4_nopull"] = d4.mean(axis=0)
    n = kept.sum(axis=0)
    present = np.where(n > 0, (d4 * kept).sum(axis=0) / np.maximum(n, 1), d4.mean(axis=0))
    out["sub0.8x4_present"] = pull(np.where(sp[..., 0] > 0, present, d4.mean(axis=0)))
    for keep in OTHER_KEEPS:
        out[f"sub{keep}x4"] = pull(np.mean([run(p) for p in subsets(sp, 4, keep)], axis=0))
    return out


def main(argv=None) -> int:
    return score_sets(variants, argv, keys=("pandaset_val_holdout", "pandaset_val", "kitti_scans", "kitti_crops"),
                      width=16)                                             # PandaSet chooses: first


if __name__ == "__main__":
    sys.exit(main())
