"""The PyTorch yardstick for bench/conv_micro.py: the same conv shapes, timed in torch (fp32, NCHW like
../shared/bench/torch_prnet.py). Run it with the reference's own environment, e.g.

    ~/.cache/prjax-torch-venv/bin/python bench/torch_conv_micro.py --shapes nyu_l2,nyu_stem
    -> one JSON line per shape: {"shape", "ms": {"fwd", "bwd" (input + weight grad together)}, "ms_min": ...}

The shape table is read from conv_micro.py's source text (this file must not import jax).
"""
import argparse
import ast
import json
import os
import pathlib
import statistics
import time

import torch
import torch.nn.functional as F


def _shapes():
    src = (pathlib.Path(__file__).with_name("conv_micro.py")).read_text()
    tree = ast.parse(src)
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "SHAPES":
            return ast.literal_eval(node.value)
    raise RuntimeError("SHAPES not found in conv_micro.py")


def main():
    shapes = _shapes()
    ap = argparse.ArgumentParser()
    ap.add_argument("--shapes", default=",".join(shapes))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cpu-time", action="store_true", help="process CPU time (pin to one core with taskset)")
    a = ap.parse_args()
    clock = time.process_time if a.cpu_time else time.perf_counter
    torch.set_num_threads(len(os.sched_getaffinity(0)))
    torch.manual_seed(0)
    for name in a.shapes.split(","):
        b, h, w, cin, cout, k, s, pad = shapes[name]
        p = 0 if pad == "VALID" else k // 2
        x = torch.randn(b, cin, h, w, requires_grad=True)
        wt = (0.05 * torch.randn(cout, cin, k, k)).requires_grad_(True)
        fwd, bwd = [], []
        for i in range(a.rounds + 1):
            t0 = clock()
            y = F.conv2d(x, wt, None, s, p)
            t1 = clock()
            y.backward(torch.ones_like(y))
            t2 = clock()
            x.grad = wt.grad = None
            if i:
                fwd.append(t1 - t0)
                bwd.append(t2 - t1)
        ho, wo = y.shape[2:]
        gflop = 2.0 * b * ho * wo * k * k * cin * cout / 1e9
        print(json.dumps({"framework": "torch", "shape": name, "gflop": round(gflop, 3),
                          "ms": {"fwd": round(1e3 * statistics.median(fwd), 2), "bwd": round(1e3 * statistics.median(bwd), 2)},
                          "ms_min": {"fwd": round(1e3 * min(fwd), 2), "bwd": round(1e3 * min(bwd), 2)},
                          "threads": torch.get_num_threads(), "load1": round(os.getloadavg()[0], 2)}), flush=True)


if __name__ == "__main__":
    main()
