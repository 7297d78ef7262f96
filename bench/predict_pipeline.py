"""A folder of frames through ``prjax.predict``, pipelined (the default) and frame after frame, in one run (issue 51,
item 3).

    python bench/predict_pipeline.py [--checkpoint pretrained/outdoor] [--frames 6] [--rounds 2]

The first ``--frames`` PandaSet frames (960x540, ``--depth_scale 1000``), every file predict writes (PNG, .npy,
panel), ``predict_frames(..., pipeline=True)`` and ``pipeline=False`` alternating for ``--rounds`` rounds after
one run that compiles; wall seconds per frame of each (the median round), and whether the two wrote the same bytes.
Prints JSON with the CPU model. Not a test.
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

from prjax import enable_compilation_cache
from prjax.checkpoint import load_checkpoint
from prjax.predict import match_frames, predict_frames

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from outdoor_predict import cpu_model  # noqa: E402
from predict_time import REALDATA  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="pretrained/outdoor")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args(argv)
    enable_compilation_cache()
    ck = load_checkpoint(a.checkpoint, which="latest")
    frames = match_frames(REALDATA / "pandaset" / "rgb", REALDATA / "pandaset" / "sparse")[:a.frames]
    res = {"cpu": cpu_model(), "load_average_start": os.getloadavg(), "checkpoint": a.checkpoint,
           "frames": len(frames)}
    times = {True: [], False: []}
    with tempfile.TemporaryDirectory() as d:
        predict_frames(ck, frames[:1], pathlib.Path(d) / "warm", depth_scale=1000.0, verbose=False)   # compiles
        for r in range(a.rounds):
            for pipe in (True, False):
                t = time.perf_counter()
                predict_frames(ck, frames, pathlib.Path(d) / f"{pipe}{r}", depth_scale=1000.0, verbose=False,
                               pipeline=pipe)
                times[pipe].append((time.perf_counter() - t) / len(frames))
        same = all((pathlib.Path(d) / f"True{r}" / f.name).read_bytes() == f.read_bytes()
                   for r in range(a.rounds) for f in (pathlib.Path(d) / f"False{r}").iterdir()
                   if f.name != "predictions.json")
    res.update({"pipelined_s_per_frame": round(statistics.median(times[True]), 2),
                "sequential_s_per_frame": round(statistics.median(times[False]), 2),
                "all_s_per_frame": {"pipelined": [round(t, 2) for t in times[True]],
                                    "sequential": [round(t, 2) for t in times[False]]},
                "same_files": same, "load_average_end": os.getloadavg()})
    res["sequential_over_pipelined"] = round(res["sequential_s_per_frame"] / res["pipelined_s_per_frame"], 2)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
