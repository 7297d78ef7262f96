"""STUDY.md from the aggregated numbers (:func:`write_report`, pure: no training, no JAX computation)."""
from __future__ import annotations

import datetime
import math
import os
import pathlib
import platform
import subprocess
from typing import Mapping, Sequence

import jax
import numpy as np

from prjax.study.aggregate import SPREAD_NAME, rank_of_full
from prjax.study.configs import REPO
from prjax.study.variants import VARIANT_BY_KEY, VARIANTS
from prjax.train import fmt_time

__all__ = ["comparison_lines", "direction_sentences", "real_lines", "real_verdict", "results_table",
           "settings_lines", "write_report"]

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
    lines = _header_lines(command, wall_seconds, quick, run_seconds)
    lines += ["## Setup", ""] + list(settings_text)
    lines += _results_lines(summary, failures)
    lines += _directions_lines(summary, comparisons)
    lines += _plots_lines(images)
    lines += _samples_lines(images)
    lines += real_lines(real, real_note, train_size)
    lines += ["## Reproduce", "", "```", command, "```", "",
              "Artefacts (per-run work directories with config.json, train.jsonl, val.jsonl, result.json, the "
              "scored numbers in eval_common/metrics.json; the aggregated study.json) are in the `--out` folder. "
              "Finished runs are reused when the command is repeated with the same `--out`.", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def _header_lines(command: str, wall_seconds: float, quick: bool, run_seconds: Sequence[float]) -> list[str]:
    lines = ["# PR-Net ablation study on synthetic data (prjax)", ""]
    if quick:
        lines += ["> **--quick smoke run**: a few steps on tiny images, one seed. The numbers below only show that "
                  "the study runs; they say nothing about the method.", ""]
    return lines + [
        "Written by `prjax/study/` (`python -m prjax.study`); do not edit by hand - re-run the command below.",
        "",
        f"- command: `{command}`",
        f"- wall time of this invocation: {fmt_time(wall_seconds)}"
        + (f"; the {len(run_seconds)} trained runs took {fmt_time(sum(run_seconds))} in total (mean "
           f"{fmt_time(float(np.mean(run_seconds)))} per run incl. compilation and scoring; a reused run "
           "counts the time it took when it was trained)" if len(run_seconds) else ""),
        f"- date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; host: {platform.node()}, "
        f"{os.cpu_count()} CPU(s), {_backend()}; git: {_git_rev()}",
        "",
    ]


def _results_lines(summary, failures: Sequence[dict]) -> list[str]:
    lines = ["", "## Results", "",
             "RMSE on the common held-out synthetic set (lower is better), next to the paper's NYU Depth V2 "
             f"ablation table. Spread = {SPREAD_NAME}; min–max over the seeds is given too. The paper's numbers "
             "are one run each on real NYU data at 304x228 after 20 epochs on ~48K images, so only the "
             "*directions* (and, loosely, the relative sizes in the `/ full` columns) are comparable, "
             "not the absolute values.", ""]
    lines += results_table(summary)
    if failures:
        lines += ["", "Failed runs (left out of the table):", ""]
        lines += [f"- {f['variant']} seed {f['seed']}: `{f['error']}`" for f in failures]
    return lines


def _directions_lines(summary, comparisons: Sequence[dict]) -> list[str]:
    lines = ["", "## Which of the paper's directions hold on this data", "",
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
    return lines


def _plots_lines(images: Mapping[str, str]) -> list[str]:
    lines = ["## Plots", ""]
    if "rmse" in images:
        lines += [f"![RMSE per variant]({images['rmse']})", "",
                  "Left: RMSE per variant, mean ± std over seeds (grey dots: single seeds); dashed lines: "
                  "learning-free baselines. Right: RMSE relative to the full model, ours vs the paper's.", ""]
    if "curves" in images:
        lines += [f"![training curves]({images['curves']})", "",
                  "Training curves, mean over seeds (band: min–max). The total loss differs between PR-Net "
                  "variants (L_D + λ·L_P + L_R/D, with D planes) and the regression baseline (L1), so the depth "
                  "L1 term on the right is the comparable one.", ""]
    return lines


def _samples_lines(images: Mapping[str, str]) -> list[str]:
    lines = ["## Sample predictions", ""]
    pics = [(k, v) for k, v in images.items() if k.startswith("sample_")]
    if not pics:
        return lines + ["(no sample pictures: the full model / regression baseline were not run)", ""]
    lines += ["The first image of the held-out set, first seed; tiles: RGB, sparse input, prediction, "
              "(PR-Net: plane index, confidence), ground truth, |error|.", ""]
    for k, v in pics:
        lines += [f"**{k[len('sample_'):].replace('_', ' ')}**", "", f"![{k}]({v})", ""]
    return lines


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
