"""Peak resident memory of a prediction with a shipped model, per frame size, and over a run of many frames
(issue 51, item 5).

    python bench/predict_memory.py sizes [--checkpoint pretrained/outdoor] [--sizes 352x1216,1200x1920]
                                          [--estimate 3000x4000]
    python bench/predict_memory.py run --frames 100 [--checkpoint pretrained/outdoor] [--work /tmp/x]

``sizes``: for each size, a child process reads one PandaSet frame, resizes it to the size
(``readout.resize_inputs``: RGB area-averaged or bilinear, each point to the pixel it falls in), predicts it twice
with the checkpoint's read-out (``readout.inference_fn``) and reports its peak RSS (``VmHWM``) and its RSS after
loading the model. ``--estimate`` sizes are only compiled, not run: XLA's memory analysis of each network pass
of the read-out (arguments + outputs + temporaries) says what a frame that size needs.
``run``: ``python -m prjax.predict`` on ``--frames`` frames (the PandaSet frames, linked under new names as
often as needed) in a child process whose RSS is sampled every 0.5 s; the RSS when each frame's line is
printed, its first and last values and the peak. Prints JSON with the CPU model. Not a test.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import threading
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from outdoor_predict import cpu_model  # noqa: E402
from predict_time import FRAMES, REALDATA  # noqa: E402


def _status_mb(pid, field: str) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def child(a) -> dict:
    import ml_collections  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    from prjax import readout  # noqa: PLC0415
    from prjax.checkpoint import load_checkpoint  # noqa: PLC0415
    from prjax.predict import load_user_frame  # noqa: PLC0415

    ck = load_checkpoint(a.checkpoint, which="latest")
    rgb_path, sparse_path, scale = FRAMES["pandaset_960x540"]
    s = load_user_frame(REALDATA / rgb_path, REALDATA / sparse_path, None, scale)
    h, w = (int(x) for x in a.size.split("x"))
    rgb, sparse = readout.resize_inputs(s["rgb"][None], s["sparse"][None], (h, w))
    loaded = _status_mb("self", "VmRSS")
    r = {"frame": f"{w}x{h}", "sparse_points": int((sparse > 0).sum()), "rss_after_loading_mb": round(loaded)}
    if a.estimate_only:
        ro = readout.read_out(ml_collections.FrozenConfigDict(ck.config.model), readout.INFERENCE_KEYS)
        prep = ro.prepare(rgb, sparse)
        passes = []
        for p in prep.passes:
            m = ro.infer.lower(ck.variables, p.rgb, p.sparse, p.prior, p.spread,
                               keep=p.keep).compile().memory_analysis()
            passes.append({"size": f"{p.size[1]}x{p.size[0]}", "temp_mb": round(m.temp_size_in_bytes / 2 ** 20),
                           "arguments_mb": round(m.argument_size_in_bytes / 2 ** 20),
                           "outputs_mb": round(m.output_size_in_bytes / 2 ** 20)})
        r["passes_compiled_not_run"] = passes
        r["largest_pass_mb"] = max(q["temp_mb"] + q["arguments_mb"] + q["outputs_mb"] for q in passes)
        return r
    fn = readout.inference_fn(ck.config.model)
    t = time.perf_counter()
    for _ in range(2):
        np.asarray(fn(ck.variables, rgb, sparse)["depth"])
    r["two_predictions_s"] = round(time.perf_counter() - t, 1)
    r["peak_rss_mb"] = round(_status_mb("self", "VmHWM"))
    return r


def sizes(a) -> dict:
    res = {}
    for size, est in [(s, False) for s in a.sizes.split(",") if s] + [(s, True) for s in a.estimate.split(",") if s]:
        cmd = [sys.executable, __file__, "child", "--checkpoint", a.checkpoint, "--size", size] + (
            ["--estimate_only"] if est else [])
        p = subprocess.run(cmd, capture_output=True, text=True)
        res[size + (" (estimate)" if est else "")] = (json.loads(p.stdout.strip().splitlines()[-1]) if p.returncode == 0
                                                       else {"error": p.stderr.strip().splitlines()[-3:]})
        print(json.dumps({size: res[size + (" (estimate)" if est else "")]}), file=sys.stderr, flush=True)
    return res


def run(a) -> dict:
    work = pathlib.Path(a.work)
    rgb_dir, sp_dir, out = work / "rgb", work / "sparse", work / "out"
    rgb_dir.mkdir(parents=True, exist_ok=True)
    sp_dir.mkdir(exist_ok=True)
    src = sorted((REALDATA / "pandaset" / "rgb").glob("*.png"))
    for i in range(a.frames):
        for d, sub in ((rgb_dir, "rgb"), (sp_dir, "sparse")):
            link = d / f"f{i:05d}.png"
            if not link.exists():
                link.symlink_to(REALDATA / "pandaset" / sub / src[i % len(src)].name)
    cmd = [sys.executable, "-m", "prjax.predict", "--checkpoint", a.checkpoint, "--rgb", str(rgb_dir), "--sparse",
           str(sp_dir), "--out", str(out), "--depth_scale", "1000", "--overwrite"] + a.extra
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    samples, lines = [], []
    done = threading.Event()

    def sample():
        while not done.is_set():
            samples.append((round(time.perf_counter() - t0, 1), _status_mb(p.pid, "VmRSS")))
            time.sleep(0.5)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    for line in p.stdout:
        if line.startswith("f") and " ms" in line:
            lines.append((round(time.perf_counter() - t0, 1), round(_status_mb(p.pid, "VmRSS"))))
    p.wait()
    peak = _status_mb(p.pid, "VmHWM")
    done.set()
    rss = [r for _, r in samples if r == r]
    return {"command": " ".join(cmd), "returncode": p.returncode, "frames": a.frames,
            "wall_s": round(time.perf_counter() - t0), "rss_mb_at_frame": [r for _, r in lines],
            "rss_first_frame_mb": lines[0][1] if lines else None, "rss_last_frame_mb": lines[-1][1] if lines else None,
            "peak_rss_sampled_mb": round(max(rss)) if rss else None,
            "peak_rss_vmhwm_mb": peak if peak == peak else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("sizes", "run", "child"))
    ap.add_argument("--checkpoint", default="pretrained/outdoor")
    ap.add_argument("--sizes", default="352x1216,1200x1920", help="HxW, comma-separated: run")
    ap.add_argument("--estimate", default="3000x4000", help="HxW, comma-separated: compiled only")
    ap.add_argument("--size", help=argparse.SUPPRESS)
    ap.add_argument("--estimate_only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--work", default="/tmp/prjax_predict_memory")
    ap.add_argument("extra", nargs="*", help="run: more arguments for prjax.predict (after --)")
    a = ap.parse_args(argv)
    if a.mode == "child":
        print(json.dumps(child(a)))
        return 0
    res = {"cpu": cpu_model(), "load_average_start": os.getloadavg(), "checkpoint": a.checkpoint}
    res.update(sizes(a) if a.mode == "sizes" else run(a))
    res["load_average_end"] = os.getloadavg()
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
