"""The shipped outdoor network's pass in XLA (prjax jit) and in ONNX Runtime on its export, side by side (issue 51,
item 2).

    python bench/runtime_outdoor.py [--checkpoint pretrained/outdoor] [--sizes 352x1216,264x912,440x1520]
                                    [--threads 2] [--repeats 3]

One real KITTI crop (1216x352) resized to each size (``readout.resize_inputs``, as the multi-size read-out does:
the sizes are its working size and its 0.75 and 1.25 sizes), batch 1. For each size the network alone with the
same feeds (rgb, sparse and the host's linear prior): prjax's compiled pass (``readout.network_fn``, the measured
points kept) and the ONNX export of the same network (``prjax.export.export_onnx``, the single-size read-out: the
graph has no multi-size read-out) in ONNX Runtime (``OnnxModel``: CPU provider, ``threads`` intra-op threads, no
memory pattern). XLA's thread pool is sized by the process's CPU affinity, so the process is pinned to
``threads`` cores. The two runtimes alternate (after one call of each), medians of ``--repeats``; the depth and
confidence differences are checked against the export check's bound (tests/test_onnx.py: |depth difference| <=
1 mm + 2e-4 x the plane span, mean <= 0.1 mm, confidence <= 1e-3). Prints JSON with the CPU model. Not a test.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import tempfile
import time

A = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
A.add_argument("--checkpoint", default="pretrained/outdoor")
A.add_argument("--sizes", default="352x1216,264x912,440x1520", help="HxW, comma-separated")
A.add_argument("--threads", type=int, default=2)
A.add_argument("--repeats", type=int, default=3)


def main(argv=None) -> int:
    a = A.parse_args(argv)
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:a.threads])    # before jax sizes its pool
    import jax  # noqa: PLC0415
    import ml_collections  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    from prjax import readout  # noqa: PLC0415
    from prjax import export as export_lib  # noqa: PLC0415
    from prjax.checkpoint import load_checkpoint  # noqa: PLC0415
    from prjax.predict import load_user_frame  # noqa: PLC0415

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from predict_time import FRAMES, REALDATA  # noqa: PLC0415
    from outdoor_predict import cpu_model  # noqa: PLC0415

    ck = load_checkpoint(a.checkpoint, which="latest")
    ck.config.model = readout.single_size(ck.config.model)
    infer = readout.network_fn(ml_collections.FrozenConfigDict(ck.config.model), readout.INFERENCE_KEYS)
    rgb_path, sparse_path, scale = FRAMES["kitti_1216x352"]
    s = load_user_frame(REALDATA / rgb_path, REALDATA / sparse_path, None, scale)
    res = {"cpu": cpu_model(), "threads": a.threads, "load_average_start": os.getloadavg(), "sizes": {}}
    for size in a.sizes.split(","):
        h, w = (int(x) for x in size.split("x"))
        rgb, sparse = readout.resize_inputs(s["rgb"][None], s["sparse"][None], (h, w))
        prior = readout.prior_dense_for(sparse)
        t = time.perf_counter()
        proto, meta = export_lib.export_onnx(ck, h, w)
        export_s = time.perf_counter() - t
        with tempfile.TemporaryDirectory() as d:
            m = export_lib.OnnxModel(export_lib.save_onnx(pathlib.Path(d) / "m.onnx", proto), threads=a.threads)
            feeds = {"rgb": rgb, "sparse": sparse, "prior": prior}
            feeds = {k: feeds[k] for k in meta["inputs"]}
            runs = {"xla": lambda: jax.block_until_ready(infer(ck.variables, rgb, sparse, prior)),
                    "onnx": lambda: m.run(feeds)}
            times, outs = {k: [] for k in runs}, {}
            for _ in range(a.repeats + 1):
                for k, f in runs.items():
                    t = time.perf_counter()
                    outs[k] = f()
                    times[k].append(time.perf_counter() - t)
        x = {k: np.asarray(v) for k, v in outs["xla"].items()}
        o = dict(zip(meta["outputs"], outs["onnx"]))
        err = np.abs(o["depth"] - x["depth"])
        bound = 1e-3 + 2e-4 * float(x["planes"][0, -1] - x["planes"][0, 0])
        med = {k: statistics.median(v[1:]) for k, v in times.items()}
        res["sizes"][f"{w}x{h}"] = {
            "xla_s": round(med["xla"], 3), "onnx_s": round(med["onnx"], 3),
            "onnx_over_xla": round(med["onnx"] / med["xla"], 2),
            "first_call_s": {k: round(v[0], 2) for k, v in times.items()}, "export_s": round(export_s, 1),
            "depth_max_abs_diff_m": float(err.max()), "depth_mean_abs_diff_m": float(err.mean()), "bound_m": bound,
            "within_bound": bool(err.max() <= bound and err.mean() <= 1e-4 and np.abs(
                o["confidence"] - x["confidence"]).max() <= 1e-3),
            "confidence_max_abs_diff": float(np.abs(o["confidence"] - x["confidence"]).max())}
        print(json.dumps({size: res["sizes"][f"{w}x{h}"]}), file=sys.stderr, flush=True)
    res["load_average_end"] = os.getloadavg()
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
