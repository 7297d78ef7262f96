"""Per-layer timings of the formulations in prjax.conv for the network's representative conv shapes.

    python bench/conv_micro.py                       # every shape, fp32 and bf16
    python bench/conv_micro.py --shapes nyu_stem,nyu_l2 --dtypes bfloat16 --kinds dw
    -> one JSON line per (shape, dtype, kind): {"shape", "dtype", "kind", "gflop", "ms": {variant: median ms},
       "gflops": {variant: GFLOP/s}, "best"}

kind fwd: y = conv(x, k); dx: the input gradient alone; dw: the weight gradient alone
(the other half of the VJP is dead code and removed by XLA). All variants of one
(shape, dtype, kind) are compiled first and then timed round-robin (``--rounds``
rounds; median and min reported, min is the more load-robust), so a change in machine load hits all of them alike: compare the
numbers of one line, not across runs.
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

from prjax import conv as C

# name: (B, H, W, Cin, Cout, k, stride, padding) ; padding None = torch k//2
SHAPES = {
    # NYU 304x228 -> padded 320x256, batch 8, D = 8
    "nyu_rgb_in": (8, 256, 320, 3, 48, 3, 1, None),
    "nyu_stem": (8, 256, 320, 64, 64, 7, 2, None),
    "nyu_l1": (8, 64, 80, 64, 64, 3, 1, None),
    "nyu_l2_s2": (8, 64, 80, 64, 128, 3, 2, None),
    "nyu_l2": (8, 32, 40, 128, 128, 3, 1, None),
    "nyu_l3": (8, 16, 20, 256, 256, 3, 1, None),
    "nyu_l4": (8, 8, 10, 512, 512, 3, 1, None),
    "nyu_dec_oo": (8, 129, 161, 64, 64, 2, 1, "VALID"),   # decoder's full-res 2x2 phase conv
    "nyu_head": (8, 256, 320, 64, 8, 3, 1, None),
    # KITTI 1216x256 batch 2, D = 64
    "kitti_stem": (2, 256, 1216, 64, 64, 7, 2, None),
    "kitti_l1": (2, 64, 304, 64, 64, 3, 1, None),
    "kitti_head_p": (2, 256, 1216, 64, 64, 3, 1, None),
    "kitti_guide2": (2, 256, 1216, 32, 64, 3, 1, None),
    "kitti_plane_in": (2, 256, 1216, 64, 8, 3, 1, None),
}

VARIANTS = {
    "fwd": ["xla", "tap", "row", "all"],
    "dx": ["xla", "xla_s2d", "tap", "row", "all"],
    "dw": ["xla", "xla_b2", "xla_b4", "dg_tap", "dg_row", "t_tap", "t_row", "t_all"],
}
IM2COL_LIMIT = 1.5e9      # bytes: skip "all" variants whose im2col operand would exceed this


def _impl(kind, v):
    if v.startswith("s2d:"):                       # "s2d:<variant>": the same on the space-to-depth rewrite
        import dataclasses
        return dataclasses.replace(_impl(kind, v[4:]), s2d=True)
    if kind == "fwd":
        return C.ConvImpl(fwd=v, dx="xla", dw="xla")
    if kind == "dx":
        return C.ConvImpl(fwd="xla", dx=v, dw="xla")
    return C.ConvImpl(fwd="xla", dx="xla", dw=v)


def _fn(kind, impl, stride, padding, cd):
    f = lambda x, k: C.conv2d(x, k, stride, padding, compute_dtype=cd, impl=impl)
    if kind == "fwd":
        return jax.jit(f)
    idx = 0 if kind == "dx" else 1
    return jax.jit(lambda x, k, gy: jax.vjp(f, x, k)[1](gy)[idx])


def bench_one(name, dtype, kind, variants, rounds, clock=time.perf_counter):
    b, h, w, cin, cout, ks, s, pad = SHAPES[name]
    cd = jnp.dtype(dtype)
    kx, kk, kg = jax.random.split(jax.random.PRNGKey(0), 3)
    x = jax.random.normal(kx, (b, h, w, cin), jnp.float32)
    k = jax.random.normal(kk, (ks, ks, cin, cout), jnp.float32) * 0.05
    pads = C.normalize_padding(pad, (h, w), (ks, ks), s)
    g = C._geometry(x.shape, k.shape, s, pads)
    gy = jax.random.normal(kg, (b, g.ho, g.wo, cout), cd)
    gflop = 2.0 * b * g.ho * g.wo * ks * ks * cin * cout / 1e9
    fns = {}
    for v in variants:
        if v.endswith("all") and g.rows * ks * ks * max(cin, cout) * cd.itemsize > IM2COL_LIMIT:
            continue
        f = _fn(kind, _impl(kind, v), s, pad, cd)
        args = (x, k) if kind == "fwd" else (x, k, gy)
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))                       # compile + warm-up
        jax.block_until_ready(f(*args))
        fns[v] = (f, args, time.perf_counter() - t0)
    times = {v: [] for v in fns}
    for _ in range(rounds):
        for v, (f, args, _) in fns.items():
            t0 = clock()
            jax.block_until_ready(f(*args))
            times[v].append(clock() - t0)
    ms = {v: round(1e3 * statistics.median(t), 2) for v, t in times.items()}
    ms_min = {v: round(1e3 * min(t), 2) for v, t in times.items()}
    return {"shape": name, "dims": SHAPES[name][:7], "dtype": dtype, "kind": kind, "gflop": round(gflop, 3),
            "ms": ms, "ms_min": ms_min, "gflops_min": {v: round(gflop / (m / 1e3), 1) for v, m in ms_min.items()},
            "best": min(ms_min, key=ms_min.get), "load1": round(os.getloadavg()[0], 2),
            "threads": len(os.sched_getaffinity(0)), "clock": clock.__name__}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default=",".join(SHAPES))
    ap.add_argument("--dtypes", default="float32,bfloat16")
    ap.add_argument("--kinds", default="fwd,dx,dw")
    ap.add_argument("--variants", default="", help="comma list of variants to time (names of VARIANTS, optionally prefixed 's2d:')")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cpu-time", action="store_true",
                    help="time with process CPU time instead of wall time: load-robust for a process pinned to one "
                         "core (taskset -c 0), which also makes XLA use one thread")
    a = ap.parse_args(argv)
    only = set(filter(None, a.variants.split(",")))
    for name in a.shapes.split(","):
        if name not in SHAPES:
            ap.error(f"unknown shape {name!r}; known: {', '.join(SHAPES)}")
        for dtype in a.dtypes.split(","):
            for kind in a.kinds.split(","):
                vs = ([v for v in a.variants.split(",") if v.split(":")[-1] in VARIANTS[kind]] if only
                      else VARIANTS[kind])
                print(json.dumps(bench_one(name, dtype, kind, vs, a.rounds,
                                                 time.process_time if a.cpu_time else time.perf_counter)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
