"""The study's runs: one (variant, seed) trained by :func:`prjax.train.train_and_evaluate` and scored on the
common held-out set (reused when finished), and the learning-free baselines scored on the same set."""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import time
import traceback
from typing import Any, Sequence

from prjax import checkpoint as ckpt_lib
from prjax import evaluate as ev
from prjax import train
from prjax.config import config_to_dict
from prjax.errors import CheckpointError, Interrupted
from prjax.study.configs import eval_config, variant_config
from prjax.study.variants import VARIANT_BY_KEY, Variant

__all__ = ["QUICK_XLA_FLAGS", "fast_compile_flags", "run_baselines", "run_variant_seed"]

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
    except Interrupted:   # SIGINT / SIGTERM: the training saved its steps; the study stops (prjax.study.run)
        raise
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
