"""The study's pictures: RMSE per variant, training curves, and sample prediction panels."""
from __future__ import annotations

import pathlib
from typing import Mapping, Sequence

import cv2
import jax.numpy as jnp
import matplotlib
import numpy as np

from prjax import baselines as bl
from prjax import viz
from prjax.readout import inference_fn
from prjax.study.variants import VARIANT_BY_KEY, VARIANTS
from prjax.train import read_jsonl

__all__ = ["plot_rmse", "plot_training_curves", "save_baseline_panel", "save_sample_panel"]

def plot_rmse(summary: Mapping[str, dict], path) -> pathlib.Path:
    """Left: RMSE per variant (each seed a dot, mean +- std as a bar); baselines as dashed lines.
    Right: RMSE relative to the full model, ours vs the paper's NYU numbers."""
    keys = [v.key for v in VARIANTS if v.key in summary and summary[v.key].get("n")]
    trained = [k for k in keys if VARIANT_BY_KEY[k].trained]
    base = [k for k in keys if not VARIANT_BY_KEY[k].trained]
    fig = viz.figure(11, 0.42 * max(4, len(trained)) + 1.6)
    ax = fig.add_subplot(1, 2, 1)
    ys = np.arange(len(trained))[::-1]
    for y, k in zip(ys, trained):
        s = summary[k]
        ax.errorbar([s["mean"]], [y], xerr=[[s["std"]], [s["std"]]], fmt="o", color="tab:blue",
                    capsize=4, ms=6, zorder=3)
        ax.scatter(s["rmse"], [y] * len(s["rmse"]), s=14, color="tab:gray", alpha=0.8, zorder=4)
    colors = {"classical": "tab:red", "nearest": "tab:purple", "mean_sparse": "tab:brown"}
    for k in base:
        ax.axvline(summary[k]["mean"], ls="--", lw=1.2, color=colors.get(k, "k"), label=VARIANT_BY_KEY[k].label)
    ax.set_yticks(ys)
    ax.set_yticklabels([VARIANT_BY_KEY[k].label for k in trained], fontsize=9)
    ax.set_xlabel("RMSE [m] on the held-out synthetic set")
    ax.set_title("mean ± std over seeds (dots: seeds)", fontsize=10)
    ax.grid(True, axis="x", alpha=0.3)
    if base:
        ax.legend(fontsize=8, loc="best")
    ax2 = fig.add_subplot(1, 2, 2)
    rel = [k for k in trained if VARIANT_BY_KEY[k].paper_rmse is not None]
    if "full" in summary and summary["full"].get("n") and rel:
        full = summary["full"]["mean"]
        pf = VARIANT_BY_KEY["full"].paper_rmse
        yy = np.arange(len(rel))[::-1]
        ours = [summary[k]["mean"] / full for k in rel]
        err = [summary[k]["std"] / full for k in rel]
        paper = [VARIANT_BY_KEY[k].paper_rmse / pf for k in rel]
        ax2.barh(yy + 0.2, ours, height=0.4, xerr=err, color="tab:blue", label="ours (synthetic)", capsize=3)
        ax2.barh(yy - 0.2, paper, height=0.4, color="tab:orange", label="paper (NYU)")
        ax2.axvline(1.0, color="k", lw=0.8)
        ax2.set_yticks(yy)
        ax2.set_yticklabels([VARIANT_BY_KEY[k].label for k in rel], fontsize=9)
        lo = min(ours + paper) - 0.05
        ax2.set_xlim(max(0.0, min(0.9, lo)), None)
        ax2.legend(fontsize=8, loc="best")
    ax2.set_xlabel("RMSE / RMSE(full model)")
    ax2.set_title("relative to the full model", fontsize=10)
    ax2.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(p), format="png")
    return p


def plot_training_curves(run_dirs: Mapping[str, Sequence], path) -> pathlib.Path:
    """Training loss (each variant's own objective) and train depth L1 vs step, mean over seeds."""


    fig = viz.figure(12.5, 4.0)
    axes = [fig.add_subplot(1, 2, i + 1) for i in range(2)]
    cmap = matplotlib.colormaps["tab20"]
    drawn = 0
    for i, (key, dirs) in enumerate(run_dirs.items()):
        for ax, metric in zip(axes, ("loss", "depth_l1")):
            curves = []
            for d in dirs:
                recs = [r for r in read_jsonl(pathlib.Path(d) / "train.jsonl") if metric in r and "step" in r]
                if recs:
                    curves.append({int(r["step"]): float(r[metric]) for r in recs})
            if not curves:
                continue
            steps = sorted(set.intersection(*[set(c) for c in curves]))
            if not steps:
                continue
            ys = np.asarray([[c[s] for s in steps] for c in curves])
            label = VARIANT_BY_KEY[key].label if key in VARIANT_BY_KEY else key
            color = cmap(i % 20)
            ax.plot(steps, ys.mean(0), lw=1.4, color=color, label=label,
                    ls="--" if key == "regression" else "-")
            if len(curves) > 1:
                ax.fill_between(steps, ys.min(0), ys.max(0), color=color, alpha=0.12, lw=0)
            drawn += 1
    if not drawn:
        raise ValueError("no train.jsonl with loss values in the run directories")
    axes[0].set_title("training loss (each variant's own objective)", fontsize=10)
    axes[1].set_title("training depth L1 [m] (comparable across variants)", fontsize=10)
    for ax in axes:
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(p), format="png")
    return p


def _upscale(img: np.ndarray, max_width: int = 620) -> np.ndarray:
    """Small panels x2 (nearest) for readability; large ones shrunk to ``max_width``."""

    h, w = img.shape[:2]
    if w * 2 <= max_width:
        return cv2.resize(img, (w * 2, h * 2), interpolation=cv2.INTER_NEAREST)
    if w > max_width:
        s = max_width / w
        return cv2.resize(img, (max_width, int(round(h * s))), interpolation=cv2.INTER_AREA)
    return img


def _enlarge(a, k: int):
    """Nearest-neighbour x``k`` of an (H, W[, C]) map, so that the panel labels stay readable."""
    if a is None or k <= 1:
        return a
    a = np.asarray(a)
    return np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def _panel(frame: dict, pred, plane_index=None, confidence=None, num_planes=None, tile_width: int = 192,
           max_width: int = 620, planes=None) -> np.ndarray:

    k = max(1, tile_width // int(np.shape(frame["rgb"])[1]))
    panel = viz.prediction_panel(
        _enlarge(frame["rgb"], k), _enlarge(frame["sparse"], k), _enlarge(pred, k),
        plane_index=_enlarge(plane_index, k), confidence=_enlarge(confidence, k), gt=_enlarge(frame["gt"], k),
        num_planes=num_planes, planes=planes)
    return _upscale(panel, max_width) if panel.shape[1] > max_width else panel


def save_sample_panel(ck, frame: dict, path, max_width: int = 620) -> pathlib.Path:
    """viz.prediction_panel of checkpoint ``ck`` on one frame (rgb, sparse, gt) -> PNG."""

    fn = inference_fn(ck.config.model)
    out = fn(ck.variables, jnp.asarray(frame["rgb"][None]), jnp.asarray(frame["sparse"][None]))
    pr = ck.name == "prnet"
    panel = _panel(frame, np.asarray(out["depth"][0]),
                   plane_index=np.asarray(out["plane_index"][0]) if pr else None,
                   confidence=np.asarray(out["confidence"][0]) if pr else None,
                   num_planes=int(ck.config.model.num_planes) if pr else None, max_width=max_width,
                   planes=np.asarray(out["planes"][0]) if pr else None)
    return viz.save_png(path, panel)


def save_baseline_panel(frame: dict, path, max_width: int = 620) -> pathlib.Path:

    s = frame["sparse"]
    pred = bl.BASELINES["classical"](s)
    return viz.save_png(path, _panel(frame, pred, max_width=max_width))
