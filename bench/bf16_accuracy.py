"""Does bfloat16 compute train as well as float32? Validation RMSE on the synthetic benchmark.

    python bench/bf16_accuracy.py                    # seeds 0,1,2; reuses the study's fp32 runs in study_out
    python bench/bf16_accuracy.py --seeds 0 --out /tmp/bf16
    -> one JSON line: {"fp32": {...}, "bf16": {...}, "rel_diff_of_means": ..., "within_2pct": ...}

The synthetic benchmark is the study's (``configs/study.py``: 64x64 synthetic indoor
scenes, 300 steps, batch 4; scored on the study's common held-out set of 32 images
with fixed sparse samples). For every seed it trains the full PR-Net twice with
:func:`prjax.study.run_variant_seed` - ``model.dtype`` float32 and bfloat16 (bf16
convolutions and BatchNorm; fp32 master weights, heads, guided filter, softmax and
loss), everything else equal - and scores the final weights. Runs go to
``<out>/runs/full/seed<k>`` (the study's own fp32 runs, reused when ``--out`` is the
study's folder and their config is unchanged) and ``<out>/runs/full_bf16/seed<k>``.

The goal (issue 7): |mean RMSE(bf16) - mean RMSE(fp32)| <= 2 % of mean RMSE(fp32).
Also printed: the seed-to-seed spread of fp32 alone, the yardstick for whether a
difference means anything, and each run's training seconds per step (compilation included).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import sys

import numpy as np

from prjax import enable_compilation_cache
from prjax import study

BF16 = study.Variant("full_bf16", "PR-Net (full), bfloat16 compute", "model.dtype = bfloat16",
                     (("model.dtype", "bfloat16"),))


def _summary(recs):
    rmse = [r["metrics"]["rmse"] for r in recs]
    return {"rmse_per_seed": rmse, "rmse_mean": float(np.mean(rmse)),
            "rmse_std": float(np.std(rmse, ddof=1)) if len(rmse) > 1 else None,
            "train_s_per_step_incl_compile": float(np.mean([r["train_seconds"] / r["steps"] for r in recs
                                                if r.get("train_seconds") and r.get("steps")] or [np.nan]))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    p.add_argument("--out", default="study_out", help="work folder (the study's, to reuse its fp32 runs)")
    args = p.parse_args(argv)
    enable_compilation_cache()
    base, settings = study.load_study_config()
    seeds = study.parse_seeds(args.seeds, settings.seeds)
    out = pathlib.Path(args.out).expanduser().resolve()

    def say(*a):
        print(*a, file=sys.stderr, flush=True)

    recs = {"fp32": [], "bf16": []}
    for seed in seeds:
        for name, variant in (("fp32", study.VARIANT_BY_KEY["full"]), ("bf16", BF16)):
            with contextlib.redirect_stdout(sys.stderr):      # training logs; stdout is the JSON line
                rec = study.run_variant_seed(variant, seed, base, settings, out, keep_checkpoint=False, say=say)
            if "error" in rec:
                raise SystemExit(f"{name} seed {seed} failed: {rec['error']}")
            recs[name].append(rec)
    fp32, bf16 = _summary(recs["fp32"]), _summary(recs["bf16"])
    rel = (bf16["rmse_mean"] - fp32["rmse_mean"]) / fp32["rmse_mean"]
    print(json.dumps({"benchmark": "configs/study.py full model, common held-out set", "seeds": seeds,
                      "fp32": fp32, "bf16": bf16, "rel_diff_of_means": rel,
                      "within_2pct": bool(abs(rel) <= 0.02)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
