"""Training pictures: the plots of ``train.jsonl`` / ``val.jsonl`` and the validation panels (``samples/``)."""
from __future__ import annotations

import numpy as np

from prjax import viz
from prjax.paths import absolute
from prjax.train.logs import read_jsonl

__all__ = ["TRAIN_PLOT_KEYS", "VAL_PLOT_KEYS", "make_plots", "save_val_pictures"]

TRAIN_PLOT_KEYS = ("loss", "depth_l1", "ce", "ce_refined", "residual", "lr", "grad_norm")

VAL_PLOT_KEYS = ("rmse", "mae", "rel", "delta1", "plane_expectation/rmse", "argmax_decode/rmse",
                 "mean_sparse/rmse")


def make_plots(workdir) -> list:
    """PNG plots of ``train.jsonl`` (loss terms, lr) and ``val.jsonl`` (metrics) in ``workdir/plots``."""
    workdir = absolute(workdir)
    out = []
    train = read_jsonl(workdir / "train.jsonl")
    if train:
        keys = [k for k in TRAIN_PLOT_KEYS if any(k in r for r in train)]
        out.append(viz.plot_curves(train, workdir / "plots" / "train.png", keys=keys, logy=False))
    val = read_jsonl(workdir / "val.jsonl")
    if val:
        keys = [k for k in VAL_PLOT_KEYS if any(k in r for r in val)]
        out.append(viz.plot_curves(val, workdir / "plots" / "val.png", keys=keys))
    return out


def save_val_pictures(path, pictures: dict, num_planes: int | None):
    """A column of prediction panels (RGB, sparse, prediction, planes, confidence, GT, error)."""
    n = len(pictures.get("rgb", []))
    if n == 0:
        return None
    panels = []
    for i in range(n):
        panels.append(viz.prediction_panel(
            pictures["rgb"][i], pictures["sparse"][i], pictures["depth"][i],
            plane_index=pictures["plane_index"][i] if "plane_index" in pictures else None,
            confidence=pictures["confidence"][i] if "confidence" in pictures else None,
            gt=pictures["gt"][i], num_planes=num_planes,
            planes=pictures["planes"][i] if "planes" in pictures else None))
    w = max(p.shape[1] for p in panels)
    panels = [np.pad(p, ((0, 0), (0, w - p.shape[1]), (0, 0))) for p in panels]
    return viz.save_png(path, viz.tile_images(panels, ncols=1, pad=6))
