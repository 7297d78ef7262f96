"""Data-rate benchmark: synthetic samples/s on one core, and BatchIterator batches/s.

Prints one JSON object, e.g.::

    python bench/data_rate.py                       # indoor 304x228 + outdoor 1216x256 lidar
    python bench/data_rate.py --samples 50 --workers 2 --batch 8

Fields: per source ``samples_per_s`` (single thread, ``dataset.get`` only, after one
warm-up sample, wall clock), ``samples_per_cpu_s`` (the same per CPU second of the
process: the one-core rate, robust to other load on the machine), ``lidar_density``
(fraction of valid sparse pixels) and ``iterator_batches_per_s`` /
``iterator_samples_per_s`` (BatchIterator with ``--workers`` threads and
``--prefetch``), plus the core count and load average, so that numbers from a
loaded machine can be read as such.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from prjax.data.pipeline import BatchIterator
from prjax.data.synthetic import SyntheticDataset


def rate(ds, n):
    """(samples per wall-clock second, samples per CPU second of the process)."""
    ds.get(0)
    t, c = time.perf_counter(), time.process_time()
    for i in range(n):
        ds.get(i % len(ds))
    return n / (time.perf_counter() - t), n / max(time.process_time() - c, 1e-9)


def iterator_rate(ds, batch, workers, prefetch, n_batches):
    with BatchIterator(ds, batch, seed=0, num_workers=workers, prefetch=prefetch) as it:
        next(it)
        t = time.perf_counter()
        for _ in range(n_batches):
            next(it)
        dt = time.perf_counter() - t
    return n_batches / dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=40, help="samples per single-thread measurement")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--batches", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--prefetch", type=int, default=2)
    ap.add_argument("--skip-outdoor", action="store_true")
    args = ap.parse_args(argv)

    cases = [("indoor_304x228_uniform", dict(scene="indoor", height=228, width=304, sparse="uniform"))]
    if not args.skip_outdoor:
        cases.append(("outdoor_1216x256_lidar", dict(scene="outdoor", height=256, width=1216, sparse="lidar")))
        cases.append(("outdoor_1216x352_lidar", dict(scene="outdoor", height=352, width=1216, sparse="lidar")))
    out = {"cpu_count": os.cpu_count(), "loadavg_1min": round(os.getloadavg()[0], 2), "results": {}}
    for name, kw in cases:
        ds = SyntheticDataset(size=max(args.samples, args.batch * (args.batches + 2)), seed=0, **kw)
        n = args.samples if kw["scene"] == "indoor" else max(4, args.samples // 8)
        wall, cpu = rate(ds, n)
        r = {"samples_per_s": round(wall, 2), "samples_per_cpu_s": round(cpu, 2)}
        if kw["sparse"] == "lidar":
            r["lidar_density"] = round(float(np.mean([(ds.get(i)["sparse"] > 0).mean() for i in range(3)])), 4)
        nb = args.batches if kw["scene"] == "indoor" else max(2, args.batches // 2)
        b = iterator_rate(ds, args.batch, args.workers, args.prefetch, nb)
        r["iterator_batches_per_s"] = round(b, 3)
        r["iterator_samples_per_s"] = round(b * args.batch, 2)
        out["results"][name] = r
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
