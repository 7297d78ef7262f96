"""Deployment benchmark (issue 24): latency per frame and peak memory of PR-Net inference at batch 1 in
three runtimes, in one session on this machine: prjax jit (prjax.readout.inference_fn), the exported ONNX
file in ONNX Runtime (prjax-export --format onnx), and the PyTorch reference network
(../shared/bench/torch_prnet.py, eval mode, torch.inference_mode).

    python bench/deploy.py --out bench/deploy.json      # [--iters 5] [--threads 1,2] [--sizes 228x304x8,352x1216x64]
    python bench/deploy.py --runtimes onnx --sizes 352x1216x64 --threads 1 --ort_mem_pattern off

The network: the paper's PR-Net (configs' base config: ResNet-18 encoder, decoders P and R, guided filter
r = 4, UR planes, no prior), D = 8 at 304 x 228 and D = 64 at 1216 x 352, with its initial weights (speed
does not depend on them); inputs like the torch reference's: RGB U[0, 1), ~1 % sparse points U[0.5, 10) m.
prjax and ONNX take (rgb, sparse) and compute the planes and PR inputs inside; the torch reference gets
them precomputed and pads to a multiple of 32 before its guided filter (prjax crops first).

Every (runtime, size, threads) runs in its own process, so that each peak memory is its own: pinned to
``threads`` cores (``os.sched_setaffinity``) and with the runtime's own thread count set to the same number
(XLA:CPU sizes its pool from the affinity mask; ONNX Runtime intra_op_num_threads; torch.set_num_threads).
The runtimes of one (size, threads) run back to back, so that they see about the same machine load.
Latency: median and min over ``--iters`` frames after ``--warmup`` (compilation / the first run excluded
and reported as ``first_s``). Memory: the process's peak RSS (``VmHWM``) and its RSS once the runtime is
imported (``import_rss_mb``), i.e. the model's and the run's share is the difference.
The torch child runs under the torch venv's python (``$PRJAX_TORCH_VENV``, else the one compare.sh uses,
created on first use with ``pip install torch==2.13.0 numpy``).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parent
TORCH_BENCH = REPO.parent / "shared" / "bench"
TORCH_VENV = pathlib.Path(os.environ.get("PRJAX_TORCH_VENV", pathlib.Path(os.environ.get(
    "XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "prjax-torch-venv"))
RUNTIMES = ("prjax", "onnx", "torch")


def _status_mb(field: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _rss_mb() -> float:
    return _status_mb("VmRSS")


def _peak_mb() -> float:
    """This process's peak RSS since its exec (VmHWM; ru_maxrss would include the parent's before the exec)."""
    return _status_mb("VmHWM")


def _inputs(h, w):
    import numpy as np  # noqa: PLC0415

    rng = np.random.default_rng(0)
    rgb = rng.random((1, h, w, 3), dtype=np.float32)
    sparse = np.where(rng.random((1, h, w, 1)) > 0.99, rng.uniform(0.5, 10.0, (1, h, w, 1)), 0).astype(np.float32)
    return rgb, sparse


def _time(run, warmup: int, iters: int) -> dict:
    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    for _ in range(warmup - 1):
        run()
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return {"first_s": first, "median_s": statistics.median(times), "min_s": min(times), "times_s": times}


def _paper_net(d: int):
    """(config, module, variables) of the paper's PR-Net with D planes (the base config)."""
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    from prjax import config as config_lib  # noqa: PLC0415
    from prjax import model as model_lib  # noqa: PLC0415

    cfg = config_lib.base_config()
    cfg.model.num_planes = d
    net = model_lib.build_model(cfg.model)
    z = jnp.zeros((1, 64, 64, 1))
    planes = jnp.linspace(0.5, 10.0, d)[None]
    variables = jax.jit(lambda k: net.init(k, jnp.zeros((1, 64, 64, 3)), z, planes, train=False))(
        jax.random.PRNGKey(0))
    return cfg, net, variables


def child_prjax(a) -> dict:
    import jax  # noqa: PLC0415

    import prjax  # noqa: PLC0415
    from prjax import readout  # noqa: PLC0415

    import_rss = _rss_mb()
    cfg, _, variables = _paper_net(a.planes)
    fn = readout.inference_fn(cfg.model)
    rgb, sparse = _inputs(a.height, a.width)
    r = _time(lambda: jax.block_until_ready(fn(variables, rgb, sparse)["depth"]), a.warmup, a.iters)
    return {**r, "version": f"jax {jax.__version__}, jaxlib {jax.lib.__version__}, prjax {prjax.__version__}",
            "import_rss_mb": import_rss, "threads_setting": "affinity mask (XLA:CPU pool size)"}


def child_onnx(a) -> dict:
    import numpy as np  # noqa: PLC0415,F401
    import onnxruntime as ort  # noqa: PLC0415

    import_rss = _rss_mb()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = a.threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    opts.enable_mem_pattern = a.ort_mem_pattern == "on"
    t0 = time.perf_counter()
    sess = ort.InferenceSession(a.onnx, opts, providers=["CPUExecutionProvider"])
    load_s = time.perf_counter() - t0
    rgb, sparse = _inputs(a.height, a.width)
    r = _time(lambda: sess.run(["depth"], {"rgb": rgb, "sparse": sparse}), a.warmup, a.iters)
    return {**r, "version": f"onnxruntime {ort.__version__}", "session_s": load_s, "import_rss_mb": import_rss,
            "threads_setting": f"intra_op_num_threads={a.threads}, inter_op_num_threads=1",
            "enable_mem_pattern": opts.enable_mem_pattern}


def child_torch(a) -> dict:
    import torch  # noqa: PLC0415

    sys.path.insert(0, str(TORCH_BENCH))
    from torch_prnet import PRNet  # noqa: PLC0415 -- the yardstick; bench only, never prjax

    import_rss = _rss_mb()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = PRNet(a.planes).eval()
    h, w, d = -(-a.height // 32) * 32, -(-a.width // 32) * 32, a.planes
    rgb = torch.rand(1, 3, h, w)
    mask = (torch.rand(1, d, h, w) > 0.99).float()
    res = torch.rand(1, 1, h, w) - 0.5
    pd = torch.linspace(0.5, 10, d).repeat(1, 1)

    def run():
        with torch.inference_mode():
            net(rgb, mask, res, pd)[0].sum().item()

    r = _time(run, a.warmup, a.iters)
    return {**r, "version": f"torch {torch.__version__}", "import_rss_mb": import_rss,
            "threads_setting": f"torch.set_num_threads({a.threads})"}


def child(a) -> None:
    os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:a.threads]))
    out = {"onnx": child_onnx, "prjax": child_prjax, "torch": child_torch}[a.child](a)
    out.update(runtime=a.child, height=a.height, width=a.width, planes=a.planes, threads=a.threads, batch=1,
               cores=sorted(os.sched_getaffinity(0)), peak_rss_mb=_peak_mb())
    print(json.dumps(out))


# ---------------------------------------------------------------------------------------------- parent
def _machine() -> dict:
    info = {"cpu_model": "?", "amx": [], "nproc": os.cpu_count(), "python": platform.python_version()}
    try:
        text = pathlib.Path("/proc/cpuinfo").read_text()
        info["cpu_model"] = next(l.split(":", 1)[1].strip() for l in text.splitlines() if l.startswith("model name"))
        for key in ("cpu family", "model"):
            info[key.replace(" ", "_")] = next(l.split(":", 1)[1].strip() for l in text.splitlines()
                                               if l.split(":")[0].strip() == key)
        flags = set(next(l.split(":", 1)[1].split() for l in text.splitlines() if l.startswith("flags")))
        info["amx"] = sorted(f for f in flags if f.startswith("amx"))
        info["avx512"] = sorted(f for f in flags if f.startswith("avx512"))
        info["avx2"] = "avx2" in flags
        info["hypervisor"] = "hypervisor" in flags
    except (OSError, StopIteration):
        pass
    return info


def _uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def _torch_python() -> pathlib.Path:
    py = TORCH_VENV / "bin" / "python"
    if not py.exists():
        print(f"creating the torch venv {TORCH_VENV} (pip install torch==2.13.0 numpy)", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", TORCH_VENV], check=True)
        subprocess.run([py, "-m", "pip", "install", "-q", "torch==2.13.0", "numpy"], check=True)
    return py


def _export(h, w, d, folder: pathlib.Path) -> dict:
    from prjax import export as export_lib  # noqa: PLC0415
    from prjax.checkpoint import Checkpoint  # noqa: PLC0415

    cfg, net, variables = _paper_net(d)
    ck = Checkpoint(path=pathlib.Path("initial-weights"), workdir=None, step=0, config=cfg, model=net,
                    variables=variables)
    t0 = time.perf_counter()
    proto, meta = export_lib.export_onnx(ck, h, w)
    export_s = time.perf_counter() - t0
    p = export_lib.save_onnx(folder / f"prnet_{w}x{h}_d{d}.onnx", proto)
    return {"path": str(p), "export_s": export_s, "mb": p.stat().st_size / 1e6, "nodes": len(proto.graph.node)}


def parent(a) -> None:
    sizes = [tuple(int(x) for x in s.split("x")) for s in a.sizes.split(",")]       # HxWxD
    threads = [int(t) for t in a.threads.split(",")]
    runtimes = [r for r in a.runtimes.split(",") if r]
    report = {"command": "python bench/deploy.py " + " ".join(sys.argv[1:]), "machine": _machine(),
              "load_start": _uptime(), "iters": a.iters, "warmup": a.warmup, "runs": [], "exports": {}}
    torch_py = _torch_python() if "torch" in runtimes else None
    with tempfile.TemporaryDirectory(prefix="prjax_deploy_") as tmp:
        for h, w, d in sizes:
            if "onnx" in runtimes:
                report["exports"][f"{w}x{h}_d{d}"] = _export(h, w, d, pathlib.Path(tmp))
                print(f"exported {w}x{h} D={d}: {report['exports'][f'{w}x{h}_d{d}']}", file=sys.stderr)
        for h, w, d in sizes:
            for t in threads:
                for rt in runtimes:
                    py = torch_py if rt == "torch" else sys.executable
                    argv = [str(py), __file__, "--child", rt, "--height", str(h), "--width", str(w),
                            "--planes", str(d), "--threads", str(t), "--iters", str(a.iters),
                            "--warmup", str(a.warmup)]
                    if rt == "onnx":
                        argv += ["--onnx", report["exports"][f"{w}x{h}_d{d}"]["path"],
                                 "--ort_mem_pattern", a.ort_mem_pattern]
                    load = os.getloadavg()[0]
                    r = subprocess.run(argv, capture_output=True, text=True, timeout=3600)
                    if r.returncode:
                        raise SystemExit(f"{rt} {w}x{h} D={d} threads={t} failed:\n{r.stderr[-3000:]}")
                    run = json.loads(r.stdout.strip().splitlines()[-1])
                    run["load1_before"] = load
                    report["runs"].append(run)
                    print(f"{rt:6s} {w}x{h} D={d:2d} threads={t}: median {run['median_s']:.3f} s, min "
                          f"{run['min_s']:.3f} s, peak RSS {run['peak_rss_mb']:.0f} MB (load {load:.1f})",
                          file=sys.stderr)
    report["load_end"] = _uptime()
    text = json.dumps(report, indent=1)
    if a.out:
        pathlib.Path(a.out).write_text(text + "\n")
    print(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="", help="JSON file to write (default: stdout only)")
    ap.add_argument("--sizes", default="228x304x8,352x1216x64", help="HxWxD, comma-separated")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--runtimes", default=",".join(RUNTIMES))
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--ort_mem_pattern", choices=("on", "off"), default="on",
                    help="ONNX Runtime's SessionOptions.enable_mem_pattern (its default: on)")
    ap.add_argument("--child", choices=RUNTIMES, help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--planes", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--onnx", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        a.threads = int(a.threads)
        child(a)
    else:
        parent(a)


if __name__ == "__main__":
    main()
