"""One process of the multi-process training tests (tests/test_distributed.py).

    python tests/distributed_worker.py '<json arguments>'

Runs ``prjax.train.train_and_evaluate`` on a really tiny synthetic config
(32x32 frames, global batch 4, 4 steps per epoch) and saves the parameters
and BatchNorm statistics of every checkpointed step to ``out`` (npz), as seen
by *this* process (its own device buffers). JSON arguments:

    workdir, out, cache        run directory, npz path ("" = none), compilation cache
    max_steps, parallel        "pmap" | "sharding"
    model                      "small" (a 2-conv stand-in with BatchNorm) | "real" (PR-Net)
    concat_shards              > 1: single-process reference that feeds, each step, the
                               concatenation of the batches the k shards would read (so
                               that with k local devices under pmap, device i sees shard i's
                               batch: the per-device BatchNorm groups of a k-process run)

The multi-process set-up comes from the environment (PRJAX_COORDINATOR_ADDRESS,
PRJAX_NUM_PROCESSES, PRJAX_PROCESS_ID), as a real launcher would give it.
"""
import json
import os
import sys

ARGS = json.loads(sys.argv[1])
if ARGS.get("dump_after"):     # a hung process prints where it is (the test kills it later)
    import faulthandler
    faulthandler.dump_traceback_later(float(ARGS["dump_after"]), exit=False)

import jax  # noqa: E402

jax.config.update("jax_cpu_collectives_implementation", "gloo")
if ARGS.get("cache"):
    jax.config.update("jax_compilation_cache_dir", ARGS["cache"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if ARGS.get("share_binary"):  # process 0 compiles the multi-process steps, hands out the binary
        jax.config.update("jax_share_binary_between_hosts", True)

import numpy as np  # noqa: E402

from prjax import train  # noqa: E402
from prjax.config import base_config  # noqa: E402
from conftest import config_with  # noqa: E402
from small_net import use_small_model  # noqa: E402


def tiny_config(max_steps: int, parallel: str):
    return config_with(base_config(), {
        "data.dataset": "synthetic", "data.scene": "indoor", "data.height": 32, "data.width": 32,
        "data.num_sparse": 40, "data.train_size": 16,          # 4 steps per epoch at global batch 4
        "data.val_size": 4, "data.prefetch": 1,
        "batch_size": 4,                                       # global: 2 rows per process with 2 processes
        "num_epochs": 2, "max_steps": max_steps, "parallel": parallel, "log_every_steps": 1,
        "checkpoint_every_steps": 2, "keep_checkpoints": 3, "eval_every_epochs": 1, "num_val_pictures": 1,
        "progress_bar": False})


class ConcatShards:
    """The training iterator of a k-process run, seen from one process: each step yields the
    k shards' batches one after the other (shard 0's rows first)."""

    def __init__(self, iters):
        self.iters = iters
        self.steps_per_epoch = iters[0].steps_per_epoch
        assert all(i.steps_per_epoch == self.steps_per_epoch for i in iters)

    def __iter__(self):
        return self

    def __next__(self):
        parts = [next(i) for i in self.iters]
        out = {k: np.concatenate([p[k] for p in parts]) for k in ("rgb", "sparse", "gt")}
        out["name"] = sum((p["name"] for p in parts), [])
        return out

    def state(self):
        return self.iters[0].state()

    def restore(self, state):
        for i in self.iters:
            i.restore(state)

    def close(self):
        for i in self.iters:
            i.close()


def use_concat_shards(k: int):
    from prjax.train import setup        # where Run looks up _make_data

    real = setup._make_data

    def make_data(config, shard_index, shard_count):
        assert (shard_index, shard_count) == (0, 1)
        train_ds, val_ds, _, val_iter, local_batch = real(config, 0, 1)
        parts = [real(config, i, k) for i in range(k)]
        return train_ds, val_ds, ConcatShards([p[2] for p in parts]), val_iter, local_batch

    setup._make_data = make_data


RECORD = {}


def record_host_states():
    orig = train.Task.host_state

    def host_state(self, placed):
        h = orig(self, placed)
        tree = {"params": h.params, "batch_stats": h.batch_stats}
        RECORD[int(h.step)] = {jax.tree_util.keystr(p): np.array(x)
                               for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]}
        return h

    train.Task.host_state = host_state


def main():
    if ARGS.get("model", "small") == "small":
        use_small_model()
    if ARGS.get("concat_shards", 1) > 1:
        use_concat_shards(int(ARGS["concat_shards"]))
    record_host_states()
    cfg = tiny_config(int(ARGS["max_steps"]), ARGS.get("parallel", "sharding"))
    summary = train.train_and_evaluate(cfg, ARGS["workdir"])
    if ARGS.get("out"):
        np.savez(ARGS["out"], **{f"{step}|{k}": v for step, d in RECORD.items() for k, v in d.items()})
    info = {"process_index": jax.process_index(), "process_count": jax.process_count(),
            "device_count": jax.device_count(), "local_device_count": jax.local_device_count(),
            "step": summary["step"], "resumed_from": summary["resumed_from"],
            "loss": summary["train"].get("loss"), "val_rmse": summary["val"].get("rmse"),
            "env": {k: v for k, v in os.environ.items() if k.startswith("PRJAX_")}}
    print("WORKER-SUMMARY " + json.dumps(info), flush=True)


if __name__ == "__main__":
    main()
