"""Where a prediction's time goes, per frame, for a shipped model and its read-out (issue 51, item 1).

    python bench/predict_time.py [--checkpoint pretrained/outdoor] [--repeats 3] [--peak_n 2048]

For one real frame of each size under ../shared/realdata (a KITTI crop, 1216x352; a PandaSet frame, 960x540), batch
1, every step of :class:`prjax.readout.ReadOut` timed on its own (median of ``--repeats`` after one call that
compiles): reading the frame, each linear fill, the flat weights (the triangle spread, with the frame's fill), each
resize, each network pass, the blend, keeping the measured points, and writing the files predict writes (16-bit
PNG, .npy, panel); then the whole read-out and the single-size one. Per network pass its FLOPs (XLA's cost analysis
of the compiled pass) and GFLOP/s, against the machine's fp32 peak measured here on 2 threads (a large float32
matmul in NumPy/OpenBLAS and in XLA, best of 5), at the start and again next to each pass (the same load).
Prints one JSON object with the CPU model. Not a test.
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

import jax
import ml_collections
import numpy as np
import threadpoolctl

from prjax import enable_compilation_cache, readout, viz
from prjax.checkpoint import load_checkpoint
from prjax.predict import load_user_frame

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from outdoor_predict import cpu_model  # noqa: E402

REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", pathlib.Path(__file__).resolve().parents[2] / "shared"
                                       / "realdata"))
KITTI = "kitti/depth_selection/val_selection_cropped"
FRAMES = {   # label: (rgb, sparse, depth scale)
    "kitti_1216x352": (f"{KITTI}/image/2011_09_26_drive_0000_sync_image_0000000005_image_02.png",
                       f"{KITTI}/velodyne_raw/2011_09_26_drive_0000_sync_velodyne_raw_0000000005_image_02.png", 256.0),
    "pandaset_960x540": ("pandaset/rgb/00000.png", "pandaset/sparse/00000.png", 1000.0),
}


def timed(fn, repeats: int, cpu: list | None = None) -> tuple[float, object]:
    """(median seconds of ``repeats`` calls, the last result); ``fn`` blocks until its result is ready. ``cpu``:
    gets the median CPU seconds of the process (all its threads) per call, which a loaded machine inflates less."""
    times, cpus, res = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        res = fn()
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    if cpu is not None:
        cpu.append(statistics.median(cpus))
    return statistics.median(times), res


def fp32_peak(n: int) -> dict:
    """GFLOP/s of an n x n float32 matmul on 2 threads, NumPy (OpenBLAS) and XLA, best of 5; and per CPU second
    (``*_per_cpu_s``: the FLOPs over the CPU time of all threads, best of 5; x 2 is the 2-core rate of an
    unloaded machine, if the threads scale)."""
    a = np.random.default_rng(0).standard_normal((n, n), np.float32)
    f = jax.jit(lambda x: x @ x)
    x = jax.numpy.asarray(a)
    jax.block_until_ready(f(x))
    res = {}
    with threadpoolctl.threadpool_limits(2):
        a @ a
        for name, g in (("numpy", lambda: a @ a), ("xla", lambda: jax.block_until_ready(f(x)))):
            wall, cpu = [], []
            for _ in range(5):
                wall.append(timed(g, 1, cpu)[0])
            res[name] = round(2 * n ** 3 / min(wall) / 1e9, 1)
            res[f"{name}_per_cpu_s"] = round(2 * n ** 3 / min(cpu) / 1e9, 1)
    return res


def pass_flops(ro, variables, p) -> float:
    """XLA's FLOP count of one compiled network pass."""
    c = ro.infer.lower(variables, p.rgb, p.sparse, p.prior, p.spread, keep=p.keep).compile().cost_analysis()
    c = c[0] if isinstance(c, (list, tuple)) else c
    return float(c.get("flops", float("nan")))


def frame_times(ck, ro, single, label, rgb_path, sparse_path, scale, repeats: int, peak_n: int) -> dict:
    """Every step of the read-out of one frame, timed."""
    r = {}
    r["read_s"], s = timed(lambda: load_user_frame(REALDATA / rgb_path, REALDATA / sparse_path, None, scale), repeats)
    rgb, sparse = s["rgb"][None], s["sparse"][None]
    h, w = rgb.shape[1:3]
    r["frame"] = f"{w}x{h}"
    r["sparse_points"] = int((sparse > 0).sum())
    prep = ro.prepare(rgb, sparse)
    first = time.perf_counter()
    jax.block_until_ready(ro.network(ck.variables, prep))
    r["first_network_call_s"] = round(time.perf_counter() - first, 2)       # compiles each pass
    r["linear_fill_frame_s"], _ = timed(lambda: readout.prior_dense_for(sparse), repeats)
    if ro.flat:     # the frame's linear fill and the blend's flat weights, from one triangulation (the read-out's)
        r["linear_fill_and_flat_weights_frame_s"], _ = timed(
            lambda: readout.prior_dense_and_flat_weights(sparse, ro.flat), repeats)
    passes = []
    for p in prep.passes:
        q = {"size": f"{p.size[1]}x{p.size[0]}", "back": p.back}
        if p.back is not None:
            q["resize_in_s"], _ = timed(lambda: readout.resize_inputs(rgb, sparse, p.size), repeats)
            q["linear_fill_s"], _ = timed(lambda: readout.prior_dense_for(p.sparse), repeats)
        cpu = []
        q["network_s"], out = timed(lambda: jax.block_until_ready(
            ro.infer(ck.variables, p.rgb, p.sparse, p.prior, p.spread, keep=p.keep)), repeats, cpu)
        q["network_cpu_s"] = cpu[0]
        if p.back is not None:
            o = out if p.back == "all" else {"depth": out["depth"]}
            q["resize_out_s"], _ = timed(lambda: readout.resize_outputs(o, (h, w)), repeats)
        q["gflop"] = round(pass_flops(ro, ck.variables, p) / 1e9, 1)
        q["gflop_per_s"] = round(q["gflop"] / q["network_s"], 1)
        q["gflop_per_cpu_s"] = round(q["gflop"] / q["network_cpu_s"], 1)
        q["peak_now"] = fp32_peak(peak_n)         # measured next to the pass, under the same load
        q["fraction_of_peak"] = round(q["gflop_per_s"] / max(q["peak_now"]["numpy"], q["peak_now"]["xla"]), 2)
        q["fraction_of_peak_per_cpu_s"] = round(q["gflop_per_cpu_s"] / max(
            q["peak_now"]["numpy_per_cpu_s"], q["peak_now"]["xla_per_cpu_s"]), 2)
        passes.append({k: round(v, 3) if isinstance(v, float) else v for k, v in q.items()})
    r["passes"] = passes
    outs = jax.block_until_ready(ro.network(ck.variables, prep))      # finish alone, not the network's wait
    r["finish_s"], res = timed(lambda: ro.finish(prep, outs), repeats)       # resizes back, blend, measured kept
    r["prepare_s"], _ = timed(lambda: ro.prepare(rgb, sparse), repeats)
    r["readout_s"], _ = timed(lambda: jax.block_until_ready(ro(ck.variables, rgb, sparse)), repeats)
    jax.block_until_ready(single(ck.variables, rgb, sparse))
    r["single_size_s"], _ = timed(lambda: jax.block_until_ready(single(ck.variables, rgb, sparse)), repeats)
    depth = np.asarray(res["depth"][0, ..., 0])
    with tempfile.TemporaryDirectory() as d:
        r["write_png16_s"], _ = timed(lambda: viz.save_depth_png16(f"{d}/x.png", depth), repeats)
        r["write_npy_s"], _ = timed(lambda: np.save(f"{d}/x.npy", depth), repeats)
        r["panel_s"], _ = timed(lambda: viz.save_png(f"{d}/p.png", viz.prediction_panel(
            s["rgb"], s["sparse"], depth, plane_index=np.asarray(res["plane_index"][0]),
            confidence=np.asarray(res["confidence"][0]), num_planes=int(ck.config.model.num_planes),
            planes=np.asarray(res["planes"][0]))), repeats)
    r["network_total_s"] = round(sum(q["network_s"] for q in passes), 3)
    r["gflop_total"] = round(sum(q["gflop"] for q in passes), 1)
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="pretrained/outdoor")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--peak_n", type=int, default=2048)
    a = p.parse_args(argv)
    enable_compilation_cache()
    ck = load_checkpoint(a.checkpoint, which="latest")
    mc = ck.config.model
    ro = readout.read_out(ml_collections.FrozenConfigDict(mc), readout.INFERENCE_KEYS)
    single = readout.inference_fn(readout.single_size(mc))
    res = {"cpu": cpu_model(), "load_average_start": os.getloadavg(), "checkpoint": a.checkpoint,
           "repeats": a.repeats, "jax": jax.__version__, "fp32_peak_gflop_per_s_2_threads": fp32_peak(a.peak_n),
           "frames": {}}
    for label, (rgb_path, sparse_path, scale) in FRAMES.items():
        if not (REALDATA / rgb_path).is_file():
            res["frames"][label] = "skipped: no frame"
            continue
        res["frames"][label] = frame_times(ck, ro, single, label, rgb_path, sparse_path, scale, a.repeats, a.peak_n)
    res["load_average_end"] = os.getloadavg()
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
