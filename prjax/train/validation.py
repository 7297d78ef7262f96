"""Validation during training: the validation split streamed through the compiled eval step, the metric
sums of every process added, the flat record of ``val.jsonl``."""
from __future__ import annotations

import collections
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils

from prjax import metrics as metrics_lib
from prjax import readout
from prjax.data import pipeline
from prjax.train.task import Task

__all__ = ["evaluate", "flat_val_record"]


def evaluate(task: Task, placed_state, val_iter, num_batches: int, local_batch: int,
             image_shape: tuple[int, int], num_pictures: int):
    """Stream the validation split -> (metrics per variant dict, pictures dict)."""
    accs: dict[str, Any] = {}
    pictures: dict[str, list] = collections.defaultdict(list)
    it = iter(val_iter)
    for _ in range(num_batches):
        host = next(it, None)
        padded, n_real = pipeline.pad_batch(host, local_batch, image_shape,
                                            optional=readout.host_inputs(task.config.model))
        per_image, extra = task.p_eval_step(placed_state, task.place_batch(padded))
        mask = np.zeros((local_batch,), bool)
        mask[:n_real] = True
        per_image = task.fetch(per_image)
        for variant, mets in per_image.items():
            mets = dict(mets)
            mets["num_valid"] = np.where(mask, mets["num_valid"], 0)
            accs.setdefault(variant, metrics_lib.MetricAccumulator()).update(mets)
        need = num_pictures - len(pictures["rgb"])
        if need > 0 and n_real > 0:
            extra_host = task.fetch(extra)
            k = min(need, n_real)
            for key in ("rgb", "sparse", "gt"):
                pictures[key].extend(np.asarray(host[key][:k]))
            for key, v in extra_host.items():
                pictures[key].extend(v[:k])
    if jax.process_count() > 1:
        accs = _merge_across_processes(accs)
    return {k: a.result() for k, a in accs.items()}, {k: v for k, v in pictures.items()}


def _merge_across_processes(accs: dict) -> dict:
    """Sum the host accumulators of all processes (each evaluates its own shard)."""
    out = {}
    for variant in sorted(accs):
        a = accs[variant]
        keys = sorted(a.sums)
        vec = np.asarray([a.sums[k] for k in keys] + [a.count], np.float64)
        allv = np.asarray(multihost_utils.process_allgather(vec)).reshape(-1, len(vec)).sum(0)
        m = metrics_lib.MetricAccumulator()
        m.sums = {k: float(v) for k, v in zip(keys, allv[:-1])}
        m.count = int(allv[-1])
        out[variant] = m
    return out


def flat_val_record(step: int, epoch: int, results: dict, main_variant: str) -> dict:
    rec = {"split": "val", "step": step, "epoch": epoch}
    rec.update({k: v for k, v in results[main_variant].items()})
    for variant, mets in results.items():
        if variant == main_variant:
            continue
        for k, v in mets.items():
            rec[f"{variant}/{k}"] = v
    rec["baseline_mean_sparse_rmse"] = results["mean_sparse"]["rmse"]
    return rec
