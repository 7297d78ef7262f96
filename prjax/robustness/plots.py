"""The plots of the robustness report (PNG, matplotlib through :func:`prjax.viz.figure`)."""
from __future__ import annotations

import numpy as np

from prjax import viz
from prjax.robustness.settings import REPORT_METRICS, table_scale

__all__ = ["plot_beams", "plot_density", "plot_noise", "plot_patterns", "plot_reliability", "plot_sparsification"]

def _line_plot(ax, xs, rows, methods, metric, units, xlabel, log=False):
    f, u = table_scale(units)
    for m, label in methods.items():
        ys = [r["metrics"][m][metric] for r in rows]
        ys = [np.nan if y is None else (y if metric == "rel" else y * f) for y in ys]
        ax.plot(xs, ys, marker="o", ms=4, lw=1.5, label=label)
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("REL" if metric == "rel" else f"{metric.upper()} [{u}]")
    ax.grid(True, alpha=0.3)


def plot_density(res: dict, path) -> None:
    rows = res["protocols"]["density"]["settings"]
    fig = viz.figure(14, 4)
    for k, (metric, _) in enumerate(REPORT_METRICS):
        ax = fig.add_subplot(1, 3, k + 1)
        _line_plot(ax, [r["mean_points"] for r in rows], rows, res["methods"], metric, res["units"],
                   "sparse points (mean over frames, log scale)", log=True)
        if k == 0:
            ax.legend(fontsize=7)
    fig.suptitle("density sweep (uniform points of the ground truth)")
    fig.tight_layout()
    fig.savefig(str(path))


def plot_patterns(res: dict, path) -> None:
    rows = res["protocols"]["patterns"]["settings"]
    f, u = table_scale(res["units"])
    fig = viz.figure(8, 4)
    ax = fig.add_subplot(1, 1, 1)
    methods = list(res["methods"].items())
    w = 0.8 / max(1, len(methods))
    for j, (m, label) in enumerate(methods):
        ys = [np.nan if r["metrics"][m]["rmse"] is None else r["metrics"][m]["rmse"] * f for r in rows]
        ax.bar(np.arange(len(rows)) + (j - (len(methods) - 1) / 2) * w, ys, width=w, label=label)
    ax.set_xticks(np.arange(len(rows)))
    ax.set_xticklabels([f"{r['label']}\n({r['mean_points']:.0f} pts)" for r in rows])
    ax.set_ylabel(f"RMSE [{u}]")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("sparse patterns, same point count")
    fig.tight_layout()
    fig.savefig(str(path))


def plot_beams(res: dict, path) -> None:
    rows = res["protocols"]["beams"]["settings"]
    fig = viz.figure(7, 4)
    ax = fig.add_subplot(1, 1, 1)
    xs = np.arange(len(rows))
    _line_plot(ax, xs, rows, res["methods"], "rmse", res["units"], "rings kept (mean points per frame)")
    ax.set_xticks(xs)
    ax.set_xticklabels([f"{r['label']}\n({r['mean_points']:.0f})" for r in rows], fontsize=8)
    ax.legend(fontsize=7)
    ax.set_title("fewer LiDAR beams")
    fig.tight_layout()
    fig.savefig(str(path))


def plot_noise(res: dict, path) -> None:
    fig = viz.figure(12, 4)
    for k, (key, xlabel) in enumerate((("outliers", "outliers [% of the input points]"),
                                       ("noise", "relative depth noise sigma [%]"))):
        rows = res["protocols"][key]["settings"]
        ax = fig.add_subplot(1, 2, k + 1)
        _line_plot(ax, [100 * r["setting"] for r in rows], rows, res["methods"], "rmse", res["units"], xlabel)
        if k == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(str(path))


def plot_sparsification(cal: dict, path) -> None:
    fig = viz.figure(6.5, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    f = np.asarray(cal["fractions"])
    for k, style in (("model", "-"), ("oracle", "--"), ("random", ":")):
        ax.plot(f, cal["curves_normalised"][k], style, lw=1.8,
                label={"model": "by confidence", "oracle": "oracle (true error)", "random": "random"}[k])
    ax.fill_between(f, cal["curves_normalised"]["oracle"], cal["curves_normalised"]["model"], alpha=0.15)
    ax.set_xlabel("fraction of pixels removed")
    ax.set_ylabel("RMSE of the rest / RMSE of all")
    ax.set_title(f"sparsification (AUSE {cal['ause']:.4f}, AURG {cal['aurg']:.4f})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path))


def plot_reliability(rel: dict, path) -> None:
    fig = viz.figure(6.5, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    e = np.asarray(rel["edges"])
    mids, width = 0.5 * (e[:-1] + e[1:]), np.diff(e)
    acc = [np.nan if a is None else a for a in rel["accuracy"]]
    ax.bar(mids, acc, width=width * 0.9, color="tab:blue", alpha=0.8, label="fraction with the right plane")
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
    conf = [np.nan if c is None else c for c in rel["confidence"]]
    ax.plot(conf, acc, "o", color="tab:red", ms=4, label="bin mean confidence")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("confidence (max softmax probability)")
    ax.set_ylabel("accuracy of the plane index")
    ax.set_title(f"reliability (ECE {rel['ece']:.3f})")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(str(path))
