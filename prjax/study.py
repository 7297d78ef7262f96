"""The ablation study of PR-Net on the embedded synthetic data, written up as STUDY.md.

    python -m prjax.study                      # full study: 10 trained variants x 3 seeds + baselines
    python -m prjax.study --quick              # CI-size smoke run (1 seed, a few steps, tiny images),
                                               # report in study_out/quick/STUDY.md
    python -m prjax.study --variants full,UA,regression --seeds 0,1
    python -m prjax.study --out study_out --report STUDY.md

What it does (paper sec. 4.3, table "Ablation study on our design choices"):

1. Trains every variant - the full model (UR planes, D=8, guided filter,
   confidence-weighted residual loss), the plane setups UA / DR / DA, D = 4 / 16
   / 32, no guided filter, no confidence, and the direct-regression baseline -
   with the same budget (``configs/study.py``) and the same seeds, each run by
   :func:`prjax.train.train_and_evaluate` in its own work directory
   ``<out>/runs/<variant>/seed<k>``.
2. Scores the *final* weights of every run (``which="latest"``, no selection on
   validation) with :func:`prjax.evaluate.evaluate` on one common held-out set:
   the synthetic val split of data seed ``eval_seed``, whose sparse samples are
   seeded by image index - so every variant and seed sees the same images and
   the same sparse points. The learning-free baselines (classical IP-Basic-style
   fill, nearest neighbour, mean sparse depth) are scored on the same set.
3. Aggregates over seeds (mean, sample std, min-max), compares each of the
   paper's claimed directions with the measured difference and its spread, and
   draws the plots and sample pictures.
4. Evaluates the first seed's full model and regression baseline, next to the
   classical fill, on the real frames in ``../shared/realdata`` (NYU h5 frames;
   KITTI selected-validation frames whose LiDAR input is SIMULATED).
5. Writes STUDY.md (``--report``) and its images in a folder beside it
   (``<report dir>/study/``), and the raw numbers in ``<out>/study.json``.

Re-running with the same ``--out`` reuses finished runs (``result.json`` with the
same config) and resumes unfinished ones from their checkpoints; ``--fresh``
retrains everything. Checkpoints (~300 MB per run) are deleted after scoring,
except those of the first seed's full model and regression baseline (needed for
the real-frame section and the pictures); ``--keep_checkpoints`` keeps all.
"""
from __future__ import annotations

import copy
import dataclasses
import datetime
import json
import math
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import time
import traceback
from typing import Any, Iterable, Mapping, Sequence

import cv2
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

from prjax import baselines as bl
from prjax import checkpoint as ckpt_lib
from prjax import evaluate as ev
from prjax import train, viz
from prjax.config import config_to_dict, load_config_module
from prjax.errors import CheckpointError, UsageError
from prjax.model import inference_fn
from prjax.paths import absolute
from prjax.train import fmt_time, read_jsonl

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))
SPREAD_NAME = "sample std over seeds (ddof=1)"
IMAGE_DIR_NAME = "study"


# ============================================================================ variants
@dataclasses.dataclass(frozen=True)
class Variant:
    key: str
    label: str
    change: str                              # what differs from the full model, for the table
    overrides: tuple = ()                    # ((dotted config field, value), ...)
    paper_rmse: float | None = None          # paper table "ablation", NYU Depth V2, RMSE [m]
    trained: bool = True
    baseline: str | None = None              # prjax.evaluate baseline method for untrained rows


VARIANTS: tuple[Variant, ...] = (
    Variant("full", "PR-Net (full)", "UR, D=8, guided filter, confidence", (), 0.104),
    Variant("UA", "plane setup UA", "uniform & absolute planes (min_depth..max_depth)",
            (("model.plane_setup", "UA"),), 0.113),
    Variant("DR", "plane setup DR", "disparity-spaced & relative planes", (("model.plane_setup", "DR"),), 0.114),
    Variant("DA", "plane setup DA", "disparity-spaced & absolute planes", (("model.plane_setup", "DA"),), 0.117),
    Variant("D4", "4 planes", "D = 4", (("model.num_planes", 4),), 0.111),
    Variant("D16", "16 planes", "D = 16", (("model.num_planes", 16),), 0.105),
    Variant("D32", "32 planes", "D = 32", (("model.num_planes", 32),), 0.106),
    Variant("no_gf", "no guided filter", "no l(p) filtering", (("model.guided_filter", False),), 0.105),
    Variant("no_conf", "no confidence", "residual loss not confidence-weighted",
            (("loss.use_confidence", False),), 0.122),
    Variant("regression", "direct regression", "same encoder-decoder, regresses depth (L1)",
            (("model.name", "regression"),), None),
    Variant("linear", "linear interpolation", "Delaunay-barycentric interpolation of the points, no training",
            (), None, trained=False, baseline="linear"),
    Variant("classical", "classical fill", "IP-Basic-style morphological fill, no training", (), None,
            trained=False, baseline="classical"),
    Variant("nearest", "nearest neighbour", "nearest sparse point, no training", (), None,
            trained=False, baseline="nearest"),
    Variant("mean_sparse", "mean sparse depth", "each image's mean sparse depth everywhere (a constant)",
            (), None, trained=False, baseline="mean_sparse"),
)
VARIANT_BY_KEY = {v.key: v for v in VARIANTS}
TRAINED_KEYS = tuple(v.key for v in VARIANTS if v.trained)
BASELINE_KEYS = tuple(v.key for v in VARIANTS if not v.trained)


@dataclasses.dataclass(frozen=True)
class Claim:
    """The paper's direction "``better`` has a lower RMSE than ``worse``"."""
    text: str
    better: str
    worse: str
    source: str = "ablation table"


CLAIMS: tuple[Claim, ...] = (
    Claim("UR planes better than UA (relative beats absolute, uniform)", "full", "UA"),
    Claim("UR planes better than DR (uniform beats disparity, relative)", "full", "DR"),
    Claim("UR planes better than DA", "full", "DA"),
    Claim("UA better than DA (uniform beats disparity, absolute)", "UA", "DA"),
    Claim("DR better than DA (relative beats absolute, disparity)", "DR", "DA"),
    Claim("D=8 better than D=4", "full", "D4"),
    Claim("D=8 better than D=16", "full", "D16"),
    Claim("D=8 better than D=32", "full", "D32"),
    Claim("D=16 better than D=4 (more planes than 4 help)", "D16", "D4"),
    Claim("guided filter on l(p) helps", "full", "no_gf"),
    Claim("confidence-guided residual loss helps", "full", "no_conf"),
    Claim("PR-Net better than direct regression", "full", "regression",
          "the paper's premise (no number in the table)"),
    Claim("PR-Net better than linear interpolation", "full", "linear", "not in the paper"),
    Claim("PR-Net better than the classical fill", "full", "classical", "not in the paper"),
)


def parse_variants(text: str | None) -> list[str]:
    """``"full,UA"`` -> keys in table order; None/"all" -> every variant. Unknown names: ValueError."""
    if not text or text == "all":
        return [v.key for v in VARIANTS]
    keys = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in keys if k not in VARIANT_BY_KEY]
    if bad:
        raise UsageError(f"unknown variant(s) {bad}; expected some of {[v.key for v in VARIANTS]}")
    return [v.key for v in VARIANTS if v.key in keys]


def parse_seeds(text: str | None, default: Sequence[int]) -> list[int]:
    if not text:
        return list(default)
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UsageError(f"--seeds must be comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds must name distinct integers, got {text!r}")
    return seeds


# ============================================================================ configs
def load_study_config():
    """(base training config, study settings) of ``configs/study.py``."""
    mod = load_config_module(REPO / "configs" / "study.py")
    return mod.get_config(), mod.get_study_settings()


def apply_quick(config, settings):
    """CI-size budget: tiny images, a few steps (3: one epoch, one checkpoint save), 1 seed, 4 held-out images."""
    config.update_from_flattened_dict({
        "data.height": 32, "data.width": 48, "data.num_sparse": 40, "batch_size": 2, "num_epochs": 1,
        "data.train_size": 6, "data.val_size": 2, "eval_every_epochs": 1, "log_every_steps": 1})
    settings.update_from_flattened_dict({"seeds": (0,), "eval_images": 4, "eval_batch": 2})
    return config, settings


def variant_config(base, variant: Variant, seed: int):
    """The training config of ``variant`` with ``seed`` (a copy of ``base``)."""
    if not variant.trained:
        raise ValueError(f"variant {variant.key!r} is not trained")
    c = copy.deepcopy(base)
    c.update_from_flattened_dict(dict(variant.overrides))
    c.seed = int(seed)
    return c


def eval_config(base, settings):
    """The common held-out set: synthetic val split of data seed ``eval_seed``, ``eval_images`` frames."""
    c = copy.deepcopy(base)
    c.seed = int(settings.eval_seed)
    c.data.val_size = int(settings.eval_images)
    return c


# ============================================================================ running
QUICK_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def fast_compile_flags() -> bool:
    """--quick: XLA flags that halve CPU compile time (the steps run ~4x slower, irrelevant for 3 steps).

    Only possible before JAX's backend starts (a fresh ``python -m prjax.study`` process); XLA_FLAGS
    are part of the persistent-cache key, so these entries never mix with the normal ones.
    Returns whether the flags are in effect."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" in flags:
        return True
    try:
        from jax._src import xla_bridge  # noqa: PLC0415
        if xla_bridge.backends_are_initialized():
            return False
    except Exception:  # noqa: BLE001 -- private API moved: just compile normally
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + QUICK_XLA_FLAGS).strip()
    return True


def _checkpoint_exists(workdir: pathlib.Path) -> bool:
    try:
        ckpt_lib.resolve_checkpoint(workdir, "latest")
        return True
    except CheckpointError:
        return False


def run_variant_seed(variant: Variant, seed: int, base, settings, out: pathlib.Path, *,
                     fresh: bool = False, keep_checkpoint: bool = True, say=print) -> dict:
    """Train one (variant, seed) with train_and_evaluate, score its final weights on the common set.

    Returns (and writes to ``<workdir>/result.json``) ``variant``, ``seed``, ``workdir``,
    ``metrics`` (SI, mean over the held-out images), ``train_seconds``, ``compile_seconds``,
    ``eval_seconds``, ``steps``; or ``error`` (a message) when the run failed.
    """

    cfg = variant_config(base, variant, seed)
    ecfg = eval_config(base, settings)
    workdir = out / "runs" / variant.key / f"seed{seed}"
    result_path = workdir / "result.json"
    want = {"config": config_to_dict(cfg), "eval": config_to_dict(ecfg.data) | {"seed": ecfg.seed}}
    if fresh and workdir.exists():
        shutil.rmtree(workdir)
    if result_path.is_file():
        old = json.loads(result_path.read_text())
        if (old.get("config") == want["config"] and old.get("eval") == want["eval"] and "error" not in old
                and (not keep_checkpoint or _checkpoint_exists(workdir))):
            say(f"[study] {variant.key} seed {seed}: reusing {result_path}")
            return old
    saved = None
    if (workdir / "config.json").is_file():
        saved = json.loads((workdir / "config.json").read_text())
    if saved is not None and saved != want["config"]:
        say(f"[study] {variant.key} seed {seed}: {workdir} holds a run with another config; starting over")
        shutil.rmtree(workdir)
    elif result_path.is_file() and not _checkpoint_exists(workdir):
        shutil.rmtree(workdir)     # scored earlier, checkpoints deleted, but now needed (or eval changed)
    workdir.mkdir(parents=True, exist_ok=True)

    rec: dict[str, Any] = {"variant": variant.key, "seed": int(seed), "workdir": str(workdir), **want}
    t0 = time.time()
    try:
        summary = train.train_and_evaluate(cfg, str(workdir))
        rec.update(train_seconds=float(summary["seconds"]), compile_seconds=summary.get("compile_seconds"),
                   steps=int(summary["step"]), final_train=summary.get("train", {}))
        t1 = time.time()
        ck = ckpt_lib.load_checkpoint(workdir, None, "latest")
        res = ev.evaluate(ecfg, ck, baselines=(), out_dir=workdir / "eval_common",
                          batch_size=int(settings.eval_batch), verbose=False)
        m = res["methods"]["prnet" if ck.name == "prnet" else "regression"]
        rec.update(metrics=m["aggregate_si"], num_images=m["num_images_with_gt"],
                   eval_seconds=time.time() - t1, checkpoint_step=ck.step)
    except Exception as e:  # noqa: BLE001 -- one failed run must not stop the study
        rec.update(error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=8))
        say(f"[study] {variant.key} seed {seed} FAILED: {rec['error']}")
    rec["seconds"] = time.time() - t0
    result_path.write_text(json.dumps(rec, indent=2, default=ev.json_default))
    if "error" not in rec and not keep_checkpoint:
        for sub in ("checkpoints", "best"):
            shutil.rmtree(workdir / sub, ignore_errors=True)
    return rec


def run_baselines(keys: Sequence[str], base, settings, out: pathlib.Path) -> dict[str, dict]:
    """Score the learning-free baselines on the common held-out set -> {key: result record}."""

    methods = [VARIANT_BY_KEY[k].baseline for k in keys]
    if not methods:
        return {}
    ecfg = eval_config(base, settings)
    t0 = time.time()
    res = ev.evaluate(ecfg, None, baselines=tuple(methods), out_dir=out / "baselines",
                      batch_size=int(settings.eval_batch), verbose=False)
    dt = time.time() - t0
    recs = {}
    for k in keys:
        m = res["methods"][VARIANT_BY_KEY[k].baseline]
        recs[k] = {"variant": k, "seed": None, "metrics": m["aggregate_si"],
                   "num_images": m["num_images_with_gt"], "eval_seconds": dt / len(keys)}
    return recs


# ============================================================================ aggregation
def summarize(results: Mapping[str, Sequence[dict]]) -> dict[str, dict]:
    """Per variant: n, per-seed RMSE, mean, std (ddof=1; 0 for one value), min, max, and the means of
    every metric, over the records without ``error``. Untrained baselines: one record, std 0."""
    out = {}
    for key, recs in results.items():
        ok = [r for r in recs if "error" not in r and r.get("metrics")]
        failed = [r for r in recs if "error" in r]
        if not ok:
            out[key] = {"n": 0, "failed": len(failed)}
            continue
        rmse = np.asarray([float(r["metrics"]["rmse"]) for r in ok], np.float64)
        metric_keys = sorted(set.intersection(*[set(r["metrics"]) for r in ok]))
        means = {k: float(np.mean([float(r["metrics"][k]) for r in ok])) for k in metric_keys}
        train_s = [r["train_seconds"] for r in ok if r.get("train_seconds") is not None]
        out[key] = {
            "n": len(ok), "failed": len(failed),
            "seeds": [r.get("seed") for r in ok],
            "rmse": rmse.tolist(),
            "mean": float(rmse.mean()),
            "std": float(rmse.std(ddof=1)) if len(rmse) > 1 else 0.0,
            "min": float(rmse.min()), "max": float(rmse.max()),
            "metrics": means,
            "trained": VARIANT_BY_KEY[key].trained if key in VARIANT_BY_KEY else True,
            "train_seconds_mean": float(np.mean(train_s)) if train_s else None,
        }
    return out


def compare(summary: Mapping[str, dict], claims: Iterable[Claim] = CLAIMS) -> list[dict]:
    """Each claim whose two variants were run: paper delta, our delta, spread, verdict.

    delta = RMSE(worse) - RMSE(better): positive means the paper's direction holds.
    spread = sqrt(std_better^2 + std_worse^2), the std of a difference of two single runs.
    Paired per seed where both variants have that seed: how many seeds agree.
    """
    rows = []
    for c in claims:
        a, b = summary.get(c.better), summary.get(c.worse)
        if not a or not b or not a.get("n") or not b.get("n"):
            continue
        pa = VARIANT_BY_KEY[c.better].paper_rmse if c.better in VARIANT_BY_KEY else None
        pb = VARIANT_BY_KEY[c.worse].paper_rmse if c.worse in VARIANT_BY_KEY else None
        delta = b["mean"] - a["mean"]
        spread = math.sqrt(a["std"] ** 2 + b["std"] ** 2)
        n_spread = min(a["n"] if a["trained"] else 99, b["n"] if b["trained"] else 99)
        have_spread = n_spread >= 2
        # paired by seed (an untrained baseline pairs with every seed)
        pairs = []
        sa = dict(zip(a["seeds"], a["rmse"]))
        sb = dict(zip(b["seeds"], b["rmse"]))
        if not a["trained"]:
            sa = {s: a["mean"] for s in sb}
        if not b["trained"]:
            sb = {s: b["mean"] for s in sa}
        for s in sorted(set(sa) & set(sb), key=str):
            pairs.append(sb[s] - sa[s])
        agree = sum(1 for d in pairs if d > 0)
        if not have_spread:
            verdict = "holds" if delta > 0 else "does not hold"
            verdict += " (single seed: no spread)"
        elif delta > 0:
            verdict = "holds" if delta > spread else "holds, but within the spread"
        else:
            verdict = "does not hold (reversed, within the spread)" if -delta <= spread \
                else "does not hold (reversed beyond the spread)"
        rows.append({
            "claim": c.text, "better": c.better, "worse": c.worse, "source": c.source,
            "paper_delta": None if pa is None or pb is None else pb - pa,
            "delta": delta, "spread": spread if have_spread else None,
            "holds": delta > 0, "significant": have_spread and abs(delta) > spread,
            "seeds_agree": agree, "seeds_paired": len(pairs), "verdict": verdict,
        })
    return rows


def rank_of_full(summary: Mapping[str, dict]) -> tuple[int, int] | None:
    """(rank of the full model, number of PR-Net variants run) by mean RMSE, 1 = best."""
    pr = [k for k in TRAINED_KEYS if k != "regression" and summary.get(k, {}).get("n")]
    if "full" not in pr:
        return None
    order = sorted(pr, key=lambda k: summary[k]["mean"])
    return order.index("full") + 1, len(pr)


# ============================================================================ plots and pictures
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
           max_width: int = 620) -> np.ndarray:

    k = max(1, tile_width // int(np.shape(frame["rgb"])[1]))
    panel = viz.prediction_panel(
        _enlarge(frame["rgb"], k), _enlarge(frame["sparse"], k), _enlarge(pred, k),
        plane_index=_enlarge(plane_index, k), confidence=_enlarge(confidence, k), gt=_enlarge(frame["gt"], k),
        num_planes=num_planes)
    return _upscale(panel, max_width) if panel.shape[1] > max_width else panel


def save_sample_panel(ck, frame: dict, path, max_width: int = 620) -> pathlib.Path:
    """viz.prediction_panel of checkpoint ``ck`` on one frame (rgb, sparse, gt) -> PNG."""

    fn = inference_fn(ck.config.model)
    out = fn(ck.variables, jnp.asarray(frame["rgb"][None]), jnp.asarray(frame["sparse"][None]))
    pr = ck.name == "prnet"
    panel = _panel(frame, np.asarray(out["depth"][0]),
                   plane_index=np.asarray(out["plane_index"][0]) if pr else None,
                   confidence=np.asarray(out["confidence"][0]) if pr else None,
                   num_planes=int(ck.config.model.num_planes) if pr else None, max_width=max_width)
    return viz.save_png(path, panel)


def save_baseline_panel(frame: dict, path, max_width: int = 620) -> pathlib.Path:

    s = frame["sparse"]
    pred = bl.BASELINES["classical"](s)
    return viz.save_png(path, _panel(frame, pred, max_width=max_width))


# ============================================================================ real frames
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


# ============================================================================ the report
def _f(x, fmt="{:.4f}"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return fmt.format(x)


def results_table(summary: Mapping[str, dict]) -> list[str]:
    full = summary.get("full", {})
    pf = VARIANT_BY_KEY["full"].paper_rmse
    lines = [
        "| variant | change from the full model | paper NYU RMSE [m] | paper / full | ours RMSE [m] mean ± std "
        "| ours min–max | ours / full | MAE [m] | REL | δ1 [%] | runs |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for v in VARIANTS:
        s = summary.get(v.key)
        if s is None:
            continue
        paper = _f(v.paper_rmse, "{:.3f}")
        prel = _f(v.paper_rmse / pf, "{:.3f}") if v.paper_rmse is not None else "–"
        if not s.get("n"):
            lines.append(f"| {v.label} | {v.change} | {paper} | {prel} | failed ({s.get('failed', 0)} runs) "
                         "| | | | | | 0 |")
            continue
        ours = f"{s['mean']:.4f} ± {s['std']:.4f}" if v.trained else f"{s['mean']:.4f} (deterministic)"
        mm = f"{s['min']:.4f}–{s['max']:.4f}" if v.trained else "–"
        orel = _f(s["mean"] / full["mean"], "{:.3f}") if full.get("n") else "n/a"
        m = s["metrics"]
        runs = f"{s['n']}" + (f" ({s['failed']} failed)" if s.get("failed") else "") if v.trained else "no training"
        lines.append(f"| {v.label} | {v.change} | {paper} | {prel} | {ours} | {mm} | {orel} | "
                     f"{_f(m.get('mae'))} | {_f(m.get('rel'))} | {_f(100 * m['delta1'] if 'delta1' in m else None, '{:.1f}')} "
                     f"| {runs} |")
    return lines


def comparison_lines(rows: Sequence[dict]) -> list[str]:
    lines = [
        "| paper's direction | source | paper Δ [m] | ours Δ [m] | spread [m] | seeds agreeing | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['claim']} | {r['source']} | {_f(r['paper_delta'], '{:+.3f}')} | "
                     f"{r['delta']:+.4f} | {_f(r['spread'])} | {r['seeds_agree']}/{r['seeds_paired']} | "
                     f"**{r['verdict']}** |")
    return lines


def direction_sentences(rows: Sequence[dict]) -> list[str]:
    out = []
    for r in rows:
        rel = ""
        if r["spread"] is not None:
            rel = (", larger than the spread" if abs(r["delta"]) > r["spread"] else ", smaller than the spread") + \
                  f" {r['spread']:.4f}"
        out.append(f"- {r['claim']}: **{'holds' if r['holds'] else 'does not hold'}** "
                   f"(Δ = {r['delta']:+.4f} m{rel}; {r['seeds_agree']}/{r['seeds_paired']} seeds agree)")
    return out


def real_lines(real: Sequence[dict] | None, note: str | None, hw: str = "small") -> list[str]:
    lines = ["## Real frames (../shared/realdata)", ""]
    if note:
        return lines + [note, ""]
    if not real:
        return lines + ["No real evaluation set was found.", ""]
    lines += [
        f"The first seed's full model and direct-regression baseline (trained only on the {hw} "
        "synthetic indoor scenes above) next to the learning-free baselines, all on the same frames and the "
        "same sparse input (NYU: uniform points seeded by frame index). Evaluated with "
        "`prjax.evaluate.evaluate`; numbers are means of the per-image metrics.",
        "",
    ]
    for s in real:
        lines.append(f"### {s['title']}")
        lines.append("")
        if "error" in s:
            lines += [f"Failed: `{s['error']}`", ""]
            continue
        kitti = s["units"] == "kitti"
        lines.append(f"{s['num_images']} frames from `{s['path']}`.")
        lines.append("")
        if kitti:
            lines.append("| method | RMSE [mm] | MAE [mm] | iRMSE [1/km] | iMAE [1/km] |")
            lines.append("|---|---|---|---|---|")
        else:
            lines.append("| method | RMSE [m] | MAE [m] | REL | δ1 [%] |")
            lines.append("|---|---|---|---|---|")
        for k, m in s["methods"].items():
            a = m["aggregate"]
            if kitti:
                lines.append(f"| {m['label']} | {_f(a.get('rmse'), '{:.1f}')} | {_f(a.get('mae'), '{:.1f}')} | "
                             f"{_f(a.get('irmse'), '{:.2f}')} | {_f(a.get('imae'), '{:.2f}')} |")
            else:
                lines.append(f"| {m['label']} | {_f(a.get('rmse'))} | {_f(a.get('mae'))} | "
                             f"{_f(a.get('rel'))} | {_f(a.get('delta1'), '{:.1f}')} |")
        lines.append("")
        lines.append(real_verdict(s))
        lines.append("")
        if s.get("picture"):
            lines.append(f"![{s['key']}]({s['picture_rel']})" if s.get("picture_rel") else "")
            lines.append("")
    return lines


def real_verdict(s: dict) -> str:
    """One plain sentence: how the synthetic-trained network fares against the classical fill."""
    m = s["methods"]
    net = "prnet" if "prnet" in m else ("regression" if "regression" in m else None)
    if net is None or "classical" not in m:
        return ""
    a, c = m[net]["aggregate_si"]["rmse"], m["classical"]["aggregate_si"]["rmse"]
    unit, scale = ("mm", 1000.0) if s["units"] == "kitti" else ("m", 1.0)
    word = "better than" if a < c else "worse than"
    txt = (f"**The synthetic-trained PR-Net is {word} the classical fill here** (RMSE {a * scale:.4g} vs "
           f"{c * scale:.4g} {unit}, ratio {a / c:.2f}).")
    if "regression" in m and net == "prnet":
        r = m["regression"]["aggregate_si"]["rmse"]
        txt += f" The direct-regression baseline: {r * scale:.4g} {unit}."
    if s["units"] == "kitti":
        txt += (" The network was trained on indoor scenes of at most ~10 m; these outdoor frames (5-85 m) are "
                "far outside its trained range, and the velodyne_raw input is SIMULATED from the ground truth "
                "(every input point equals the ground truth; see MANIFEST.md), so **no accuracy conclusion** "
                "should be drawn from these numbers - they only show that the pipeline runs end to end.")
    else:
        txt += (" These are only a handful of frames (raw Kinect depth with holes as ground truth), so this is an "
                "anecdote, not a benchmark; the domain gap (synthetic boxes vs real rooms) is the dominant effect.")
    return txt


def write_report(path, *, summary, comparisons, settings_text: list[str], command: str, wall_seconds: float,
                 images: Mapping[str, str], real: Sequence[dict] | None, real_note: str | None,
                 failures: Sequence[dict] = (), quick: bool = False, run_seconds: Sequence[float] = (),
                 train_size: str = "small") -> pathlib.Path:
    """Render STUDY.md from the aggregated numbers (pure: no training, no JAX)."""
    path = pathlib.Path(path)
    lines = ["# PR-Net ablation study on synthetic data (prjax)", ""]
    if quick:
        lines += ["> **--quick smoke run**: a few steps on tiny images, one seed. The numbers below only show that "
                  "the study runs; they say nothing about the method.", ""]
    lines += [
        "Written by `prjax/study.py`; do not edit by hand - re-run the command below.",
        "",
        f"- command: `{command}`",
        f"- wall time of this invocation: {fmt_time(wall_seconds)}"
        + (f"; the {len(run_seconds)} trained runs took {fmt_time(sum(run_seconds))} in total (mean "
           f"{fmt_time(float(np.mean(run_seconds)))} per run incl. compilation and scoring; a reused run "
           "counts the time it took when it was trained)" if len(run_seconds) else ""),
        f"- date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; host: {platform.node()}, "
        f"{os.cpu_count()} CPU(s), {_backend()}; git: {_git_rev()}",
        "",
        "## Setup",
        "",
    ]
    lines += settings_text
    lines += ["", "## Results", "",
              "RMSE on the common held-out synthetic set (lower is better), next to the paper's NYU Depth V2 "
              f"ablation table. Spread = {SPREAD_NAME}; min–max over the seeds is given too. The paper's numbers "
              "are one run each on real NYU data at 304x228 after 20 epochs on ~48K images, so only the "
              "*directions* (and, loosely, the relative sizes in the `/ full` columns) are comparable, "
              "not the absolute values.", ""]
    lines += results_table(summary)
    if failures:
        lines += ["", "Failed runs (left out of the table):", ""]
        lines += [f"- {f['variant']} seed {f['seed']}: `{f['error']}`" for f in failures]
    lines += ["", "## Which of the paper's directions hold on this data", "",
              "Δ = RMSE(the variant the paper finds worse) − RMSE(the one it finds better), from the means over "
              "seeds: Δ > 0 means the paper's direction holds here. The spread of a difference is "
              "sqrt(std₁² + std₂²) (the std of the difference of two single runs). *Seeds agreeing* pairs the "
              "runs with the same seed (same training scenes and order). "
              "Verdicts: **holds** (Δ > 0 and larger than the spread), **holds, but within the spread**, "
              "**does not hold (reversed, within the spread)**, **does not hold (reversed beyond the spread)**.",
              ""]
    lines += comparison_lines(comparisons)
    lines += [""]
    lines += direction_sentences(comparisons)
    rk = rank_of_full(summary)
    if rk:
        lines += ["", f"The full model ranks {rk[0]} of {rk[1]} PR-Net variants by mean RMSE "
                  f"(the paper: 1 of 9)."]
    n_hold = sum(1 for r in comparisons if r["holds"])
    n_sig = sum(1 for r in comparisons if r["holds"] and r["significant"])
    n_rev = sum(1 for r in comparisons if not r["holds"] and r["significant"])
    if comparisons and all(r["spread"] is None for r in comparisons):
        lines += ["", f"In short: {n_hold} of {len(comparisons)} directions hold in the mean, from a single seed "
                  "(no spread, so none of them can be told apart from seed noise).", ""]
    elif comparisons:
        n_rest = len(comparisons) - n_sig - n_rev
        lines += ["", f"In short: {n_hold} of {len(comparisons)} directions hold in the mean, {n_sig} of them by "
                  f"more than the spread; {n_rev} {'is' if n_rev == 1 else 'are'} reversed by more than the "
                  f"spread; the other {n_rest} difference{'' if n_rest == 1 else 's'} "
                  f"{'is' if n_rest == 1 else 'are'} within the seed-to-seed spread of this budget.", ""]
    lines += ["## Plots", ""]
    if "rmse" in images:
        lines += [f"![RMSE per variant]({images['rmse']})", "",
                  "Left: RMSE per variant, mean ± std over seeds (grey dots: single seeds); dashed lines: "
                  "learning-free baselines. Right: RMSE relative to the full model, ours vs the paper's.", ""]
    if "curves" in images:
        lines += [f"![training curves]({images['curves']})", "",
                  "Training curves, mean over seeds (band: min–max). The total loss differs between PR-Net "
                  "variants (L_D + λ·L_P + L_R/D, with D planes) and the regression baseline (L1), so the depth "
                  "L1 term on the right is the comparable one.", ""]
    lines += ["## Sample predictions", ""]
    pics = [(k, v) for k, v in images.items() if k.startswith("sample_")]
    if pics:
        lines += ["The first image of the held-out set, first seed; tiles: RGB, sparse input, prediction, "
                  "(PR-Net: plane index, confidence), ground truth, |error|.", ""]
        for k, v in pics:
            lines += [f"**{k[len('sample_'):].replace('_', ' ')}**", "", f"![{k}]({v})", ""]
    else:
        lines += ["(no sample pictures: the full model / regression baseline were not run)", ""]
    lines += real_lines(real, real_note, train_size)
    lines += ["## Reproduce", "", "```", command, "```", "",
              "Artefacts (per-run work directories with config.json, train.jsonl, val.jsonl, result.json, the "
              "scored numbers in eval_common/metrics.json; the aggregated study.json) are in the `--out` folder. "
              "Finished runs are reused when the command is repeated with the same `--out`.", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def _backend() -> str:
    try:
        return f"jax {jax.__version__} on {jax.default_backend()} ({jax.device_count()} device(s))"
    except Exception:  # noqa: BLE001
        return "jax n/a"


def _git_rev() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return (rev or "n/a") + (" (uncommitted changes)" if dirty else "")
    except Exception:  # noqa: BLE001
        return "n/a"


def settings_lines(base, settings, seeds, variants, quick: bool) -> list[str]:
    d = base.data
    steps = d.train_size // base.batch_size * base.num_epochs
    if base.max_steps:
        steps = min(steps, base.max_steps)
    return [
        f"- data: embedded synthetic {d.scene} scenes, {d.width}x{d.height} (WxH), {d.num_sparse} uniform sparse "
        f"points per image ({100 * d.num_sparse / (d.width * d.height):.1f}% of the pixels); "
        f"{d.train_size} training scenes per seed (augmented, a new sparse draw every epoch)",
        f"- budget per run: {steps} steps at batch {base.batch_size} ({base.num_epochs} epochs), Adam lr "
        f"{base.optim.lr:g}, weight decay {base.optim.weight_decay:g}, lr x{base.optim.decay_factor:g} every "
        f"{base.optim.decay_every_epochs} epoch(s) (the paper's schedule shape: x0.2 at 1/4, 1/2, 3/4 of training)"
        f"; base config `configs/study.py`{' with --quick overrides' if quick else ''}",
        f"- seeds: {', '.join(map(str, seeds))} (config.seed: initialisation, training scenes, augmentation, "
        "sparse draws); every variant runs with every seed",
        f"- held-out set: the synthetic val split of data seed {settings.eval_seed}, {settings.eval_images} images, "
        "sparse points seeded by image index: **identical images and sparse samples for every variant and "
        "seed** (and disjoint from every training split). Each run is scored with its final weights "
        "(no checkpoint selection).",
        f"- variants: {', '.join(variants)}; the network is the paper's (ResNet-18 encoder-decoder, 14.6M params "
        "for D=8); each ablation changes one setting of the full model (UR, D=8, guided filter, confidence)",
    ]


# ============================================================================ main
def output_paths(out: str | None, report: str | None, *, quick: bool) -> tuple[pathlib.Path, pathlib.Path]:
    """The artefact folder and the report path; a --quick run defaults to its own folder and report."""
    out_p = absolute(out or ("study_out/quick" if quick else "study_out"))
    report_p = absolute(report) if report else (out_p / "STUDY.md" if quick else REPO / "STUDY.md")
    return out_p, report_p


def run_study(args, command: str) -> int:
    """The whole study (see the module docstring) with the options of ``python -m prjax.study``
    (:mod:`prjax.tools.study`): train, score, aggregate, plot, write the report."""
    t_start = time.time()
    keys = parse_variants(args.variants)
    base, settings = load_study_config()
    if args.quick:
        base, settings = apply_quick(base, settings)
        if not args.optimized_compile and fast_compile_flags():
            print(f"[study] --quick: XLA_FLAGS={os.environ['XLA_FLAGS']!r} (fast compilation)", flush=True)
    seeds = parse_seeds(args.seeds, settings.seeds)
    settings.seeds = tuple(seeds)
    if args.steps:   # keep the schedule's shape: the epochs stay, each gets steps / num_epochs batches
        base.data.train_size = max(1, int(args.steps) // int(base.num_epochs)) * int(base.batch_size)
    out, report = output_paths(args.out, args.report, quick=args.quick)
    out.mkdir(parents=True, exist_ok=True)
    img_dir = report.parent / IMAGE_DIR_NAME
    img_dir.mkdir(parents=True, exist_ok=True)

    def say(*a):
        print(*a, flush=True)

    trained = [k for k in keys if VARIANT_BY_KEY[k].trained]
    untrained = [k for k in keys if not VARIANT_BY_KEY[k].trained]
    keepers = {("full", seeds[0]), ("regression", seeds[0])}
    jobs = [(k, s) for s in seeds for k in trained]      # seeds outer: every variant has a result early
    say(f"[study] {len(jobs)} training runs ({len(trained)} variants x {len(seeds)} seeds) + "
        f"{len(untrained)} baselines; out {out}; report {report}")
    results: dict[str, list] = {k: [] for k in keys}
    done_seconds = []
    for i, (k, s) in enumerate(jobs):
        t0 = time.time()
        say(f"[study] run {i + 1}/{len(jobs)}: {k} seed {s}")
        rec = run_variant_seed(VARIANT_BY_KEY[k], s, base, settings, out, fresh=args.fresh,
                               keep_checkpoint=args.keep_checkpoints or (k, s) in keepers, say=say)
        results[k].append(rec)
        done_seconds.append(time.time() - t0)
        eta = np.mean(done_seconds) * (len(jobs) - i - 1)
        msg = f"rmse {rec['metrics']['rmse']:.4f}" if "metrics" in rec else "failed"
        say(f"[study] run {i + 1}/{len(jobs)} {k} seed {s}: {msg} in {fmt_time(done_seconds[-1])}; "
            f"elapsed {fmt_time(time.time() - t_start)}, ETA {fmt_time(eta)}")
    if untrained:
        for k, rec in run_baselines(untrained, base, settings, out).items():
            results[k].append(rec)

    summary = summarize(results)
    comparisons = compare(summary)
    failures = [r for recs in results.values() for r in recs if "error" in r]

    # ---- plots and pictures
    images: dict[str, str] = {}

    def rel(p):
        return os.path.relpath(p, report.parent)

    try:
        images["rmse"] = rel(plot_rmse(summary, img_dir / "rmse_per_variant.png"))
    except Exception as e:  # noqa: BLE001
        say(f"[study] RMSE plot failed: {e}")
    run_dirs = {k: [r["workdir"] for r in results[k] if "workdir" in r] for k in trained}
    if any(run_dirs.values()):
        try:
            images["curves"] = rel(plot_training_curves(run_dirs, img_dir / "training_curves.png"))
        except Exception as e:  # noqa: BLE001
            say(f"[study] training-curve plot failed: {e}")

    cks = {}
    for k in ("full", "regression"):
        rec = next((r for r in results.get(k, []) if r.get("seed") == seeds[0] and "error" not in r), None)
        if rec is not None:
            try:
                cks[k] = ckpt_lib.load_checkpoint(rec["workdir"], None, "latest")
            except Exception as e:  # noqa: BLE001
                say(f"[study] cannot load {k} seed {seeds[0]}: {e}")
    ecfg = eval_config(base, settings)
    frame = ev.make_eval_dataset(ecfg).get(0)
    sample_names = {"full": "sample_PR-Net_full_model", "regression": "sample_direct_regression"}
    for k, ck in cks.items():
        try:
            images[sample_names[k]] = rel(save_sample_panel(ck, frame, img_dir / f"sample_{k}.png"))
        except Exception as e:  # noqa: BLE001
            say(f"[study] sample picture {k} failed: {e}")
    if "classical" in keys:
        try:
            images["sample_classical_fill"] = rel(save_baseline_panel(frame, img_dir / "sample_classical.png"))
        except Exception as e:  # noqa: BLE001
            say(f"[study] sample picture classical failed: {e}")

    # ---- real frames
    real, real_note = None, None
    realroot = absolute(args.realdata)
    if args.no_real:
        real_note = "Skipped (`--no_real`)."
    elif not realroot.is_dir():
        real_note = (f"Skipped: the real frames folder `{realroot}` is absent (set `--realdata` or "
                     "`PRJAX_REALDATA`).")
    elif not cks:
        real_note = "Skipped: neither the full model nor the regression baseline was run (see `--variants`)."
    else:
        sets = real_data_sets(realroot, (int(base.data.height), int(base.data.width)),
                              base.data.num_sparse / (base.data.height * base.data.width))
        if not sets:
            real_note = f"Skipped: no NYU val/ or KITTI depth_selection/ folder under `{realroot}`."
        else:
            say(f"[study] real frames: {', '.join(s['key'] for s in sets)}")
            real = evaluate_real(sets, base, cks.get("full"), cks.get("regression"), out, img_dir,
                                 max_images=args.real_max_images, say=say)
            for s in real:
                if s.get("picture"):
                    s["picture_rel"] = rel(s["picture"])

    wall = time.time() - t_start
    ok_runs = [r for k in trained for r in results[k] if "error" not in r and "seconds" in r]
    path = write_report(report, summary=summary, comparisons=comparisons,
                        settings_text=settings_lines(base, settings, seeds, keys, args.quick), command=command,
                        wall_seconds=wall, images=images, real=real, real_note=real_note, failures=failures,
                        quick=args.quick, run_seconds=[r["seconds"] for r in ok_runs],
                        train_size=f"{base.data.width}x{base.data.height}")
    (out / "study.json").write_text(json.dumps(
        {"command": command, "wall_seconds": wall, "summary": summary, "comparisons": comparisons,
         "results": results, "real": real, "real_note": real_note, "images": images,
         "base_config": config_to_dict(base), "settings": settings.to_dict()}, indent=2, default=ev.json_default))
    say(f"[study] wrote {path} and {out / 'study.json'} in {fmt_time(wall)}")
    return 0


if __name__ == "__main__":
    from prjax.tools.study import main  # noqa: PLC0415 -- python -m prjax.study; tools imports this module

    sys.exit(main())
