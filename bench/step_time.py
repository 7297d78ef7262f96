"""Seconds per training step / inference of PR-Net in prjax (counterpart of ../shared/bench/torch_prnet.py).

    python bench/step_time.py --mode train --height 228 --width 304 --batch 8 --planes 8 --iters 5
    -> one JSON line: {"framework": "prjax", "mode": ..., "median_s": ..., "compile_s": ..., ...}

train: one jit-compiled step = forward (BatchNorm in training mode), prjax.losses.pr_loss,
backward, prjax.train.make_optimizer (Adam lr 1e-3, betas 0.9/0.999, weight decay 1e-6
added to the gradient first, as torch.optim.Adam's ``weight_decay``). infer: the forward pass in eval
mode. Random inputs like the torch reference: rgb U[0,1), ~1 % sparse points, plane
depths linspace(0.5, 10, D), gt U[0,10). The model pads H, W to a multiple of 32 inside
(the network itself runs at the same padded size as the reference); the guided filter,
depth read-out and loss run at the requested H x W. Every timed call is synchronised
with ``block_until_ready``; compile_s is the explicit lower+compile time.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from prjax import config as config_lib
from prjax import model as model_lib
from prjax import train as train_lib
from prjax.losses import pr_loss


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=["train", "infer"], default="train")
    ap.add_argument("--height", type=int, default=228)
    ap.add_argument("--width", type=int, default=304)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--planes", type=int, default=8)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32")
    ap.add_argument("--no-guided-filter", action="store_true")
    ap.add_argument("--conv-impl", choices=["xla", "fast"], default=config_lib.base_config().model.conv_impl,
                    help="config.model.conv_impl (default: the config's default)")
    a = ap.parse_args(argv)
    if a.iters < 1:
        ap.error("--iters must be >= 1")

    b, h, w, d = a.batch, a.height, a.width, a.planes
    net = model_lib.PRNet(num_planes=d, use_guided_filter=not a.no_guided_filter,
                          dtype=model_lib.parse_dtype(a.dtype), conv_impl=a.conv_impl)
    k = jax.random.split(jax.random.PRNGKey(0), 6)
    rgb = jax.random.uniform(k[0], (b, h, w, 3))
    sparse = jnp.where(jax.random.uniform(k[1], (b, h, w, 1)) > 0.99,
                       jax.random.uniform(k[2], (b, h, w, 1), minval=0.5, maxval=10.0), 0.0)
    planes = jnp.tile(jnp.linspace(0.5, 10.0, d, dtype=jnp.float32)[None], (b, 1))
    gt = jax.random.uniform(k[3], (b, h, w, 1)) * 10.0

    variables = jax.jit(lambda key: net.init(key, rgb, sparse, planes, train=False))(k[4])
    params, batch_stats = variables["params"], variables["batch_stats"]
    n_params = int(sum(np.prod(p.shape) for p in jax.tree.leaves(params)))
    optim = config_lib.base_config().optim            # lr 1e-3, weight decay 1e-6, betas (0.9, 0.999)
    tx = train_lib.make_optimizer(optim, optax.constant_schedule(float(optim.lr)))

    if a.mode == "train":
        opt_state = tx.init(params)

        def train_step(params, batch_stats, opt_state, rgb, sparse, planes, gt):
            def f(p):
                out, upd = net.apply({"params": p, "batch_stats": batch_stats}, rgb, sparse, planes,
                                     train=True, mutable=["batch_stats"])
                loss, _ = pr_loss(out, gt, planes, num_planes=d)
                return loss, upd["batch_stats"]
            (loss, new_stats), grads = jax.value_and_grad(f, has_aux=True)(params)
            updates, opt_state = tx.update(grads, opt_state, params)
            return optax.apply_updates(params, updates), new_stats, opt_state, loss

        step = jax.jit(train_step, donate_argnums=(0, 1, 2))
        state = (params, batch_stats, opt_state)
        t0 = time.perf_counter()
        compiled = step.lower(*state, rgb, sparse, planes, gt).compile()
        compile_s = time.perf_counter() - t0

        def run():
            nonlocal state
            *new, loss = compiled(*state, rgb, sparse, planes, gt)
            state = tuple(new)
            jax.block_until_ready((state, loss))
    else:
        def infer(params, batch_stats, rgb, sparse, planes):
            return net.apply({"params": params, "batch_stats": batch_stats}, rgb, sparse, planes, train=False)

        step = jax.jit(infer)
        t0 = time.perf_counter()
        compiled = step.lower(params, batch_stats, rgb, sparse, planes).compile()
        compile_s = time.perf_counter() - t0

        def run():
            jax.block_until_ready(compiled(params, batch_stats, rgb, sparse, planes)["depth"])

    times = []
    for i in range(a.warmup + a.iters):
        t0 = time.perf_counter()
        run()
        if i >= a.warmup:
            times.append(time.perf_counter() - t0)

    pad = lambda n: -(-n // 32) * 32
    print(json.dumps({
        "framework": "prjax", "version": jax.__version__, "backend": jax.default_backend(),
        "devices": jax.device_count(), "cpus": os.cpu_count(), "mode": a.mode, "dtype": a.dtype, "conv_impl": a.conv_impl,
        "guided_filter": not a.no_guided_filter,
        "height": h, "width": w, "batch": b, "planes": d, "iters": a.iters, "warmup": a.warmup,
        "shapes": {"rgb": [b, h, w, 3], "sparse": [b, h, w, 1], "planes": [b, d], "network": [b, pad(h), pad(w)]},
        "params": n_params, "loss": "prjax.losses.pr_loss",
        "compile_s": compile_s, "median_s": statistics.median(times), "min_s": min(times),
    }))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
