"""Evaluation of a trained PR-Net next to its baselines: one table, one JSON.

    python evaluate.py --checkpoint runs/synthetic_tiny                 # config saved by training
    python evaluate.py --checkpoint runs/nyu --dataset nyu --data_path /data/nyudepthv2
    python evaluate.py --checkpoint runs/kitti/best/12000 --dataset kitti --data_path /data/kitti \\
        --regression_checkpoint runs/kitti_regression --out eval/kitti
    python evaluate.py --baselines_only --dataset kitti --data_path /data/kitti   # no network

The dataset's evaluation split is streamed through the jit-compiled network in
eval mode (BatchNorm running statistics; the planes are computed inside the
compiled function by ``pr.make_planes`` from each frame's sparse input). The
sparse input of every evaluation frame is seeded by its index (the datasets do
that), so two runs give identical numbers.

Rows of the table (every method sees the same frames and the same sparse input):

* ``PR-Net``               the checkpoint (``--checkpoint``);
* ``direct regression``    the regression baseline network (``--regression_checkpoint``);
* ``linear interpolation`` Delaunay-barycentric interpolation (:func:`prjax.baselines.linear_fill`),
                           the bar a network has to clear;
* ``classical fill``       IP-Basic-style morphological filling (:func:`prjax.baselines.classical_fill`);
* ``nearest neighbour``    nearest valid point (:func:`prjax.baselines.nearest_fill`);
* ``mean sparse``          each frame's mean sparse depth everywhere (a constant; the floor to beat).

Units are the field's: NYU and synthetic indoor scenes report RMSE, MAE in m,
REL (a ratio) and delta1/2/3 in %; KITTI and synthetic outdoor scenes report
RMSE and MAE in mm, iRMSE and iMAE in 1/km (``--units`` overrides). Dataset
numbers are means of the per-image metrics (KITTI devkit convention), over the
frames with valid ground truth. Time per image is wall-clock with the device
synchronised (``block_until_ready``) and compilation excluded (one untimed
warm-up call per method and input shape).

Outputs in ``--out``: ``metrics.json`` (configuration, per-image and aggregated
numbers of every method, in table units and SI) and ``metrics.txt`` (the table).

Sparse points beyond the model's range (:mod:`prjax.depth`): PR-Net's output keeps their measured
values at their pixels; their number and share are in ``metrics.json``
(``methods.prnet.sparse_beyond_range``, per image ``sparse_beyond_range``) and, when there are any,
in a ``warning:`` line on stderr and a ``note:`` line under the table.

Checkpoints are loaded by :func:`prjax.checkpoint.load_checkpoint`; the command line
(``python evaluate.py``) is :mod:`prjax.tools.evaluate`. Bad input (missing files,
frames without sparse points, ...) raises a :class:`~prjax.errors.PRJaxError`.
"""
from __future__ import annotations

import json
import math
import os
import pathlib
import sys
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from prjax import baselines as bl
from prjax import depth as depth_lib
from prjax import metrics as metrics_lib
from prjax.checkpoint import Checkpoint
from prjax.config import apply_overrides, config_to_dict
from prjax.data import pipeline
from prjax.data.sparse import holdout_unscored
from prjax.errors import DataError, OutputError, UsageError
from prjax.paths import absolute, not_found
from prjax.readout import inference_fn

__all__ = ["BASELINE_METHODS", "evaluate", "format_table", "json_default", "table_units"]


class Timer:
    """Per-method wall-clock seconds; first call per (method, shape) is an untimed warm-up."""

    def __init__(self):
        self.seen: set = set()
        self.seconds: dict[str, list[float]] = {}

    def run_device(self, method: str, fn: Callable, *args, n_images: int):
        key = (method, tuple(np.shape(a) for a in args[1:]))
        if key not in self.seen:
            jax.block_until_ready(fn(*args))  # compile + warm-up, not timed
            self.seen.add(key)
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        dt = time.perf_counter() - t0
        self.seconds.setdefault(method, []).extend([dt / max(1, n_images)] * n_images)
        return out

    def add(self, method: str, seconds: float) -> None:
        self.seconds.setdefault(method, []).append(seconds)

    def summary(self, method: str) -> dict:
        s = self.seconds.get(method, [])
        if not s:
            return {"mean": None, "median": None}
        return {"mean": float(np.mean(s)), "median": float(np.median(s))}


# ============================================================================ units and tables
NYU_COLUMNS = (("rmse", "RMSE [m]", "{:.4f}"), ("mae", "MAE [m]", "{:.4f}"), ("rel", "REL", "{:.4f}"),
               ("delta1", "d1 [%]", "{:.2f}"), ("delta2", "d2 [%]", "{:.2f}"), ("delta3", "d3 [%]", "{:.2f}"))
KITTI_COLUMNS = (("rmse", "RMSE [mm]", "{:.1f}"), ("mae", "MAE [mm]", "{:.1f}"),
                 ("irmse", "iRMSE [1/km]", "{:.2f}"), ("imae", "iMAE [1/km]", "{:.2f}"))
UNIT_NAMES = {
    "nyu": {"rmse": "m", "mae": "m", "rel": "ratio", "delta1": "%", "delta2": "%", "delta3": "%",
            "irmse": "1/m", "imae": "1/m"},
    "kitti": {"rmse": "mm", "mae": "mm", "irmse": "1/km", "imae": "1/km", "rel": "ratio",
              "delta1": "fraction", "delta2": "fraction", "delta3": "fraction"},
}

BASELINE_METHODS = tuple(bl.BASELINES)          # every learning-free baseline, in table order


def table_units(data_config, model_config=None, units: str = "auto") -> str:
    """"nyu" (m, %) or "kitti" (mm, 1/km) for a dataset; ``units`` forces one."""
    if units in ("nyu", "kitti"):
        return units
    if units != "auto":
        raise UsageError(f"--units must be auto, nyu or kitti, got {units!r}")
    ds = data_config.dataset
    if ds == "kitti" or (ds == "synthetic" and data_config.scene == "outdoor"):
        return "kitti"
    if ds == "folder" and model_config is not None and float(model_config.max_depth) > 20.0:
        return "kitti"
    return "nyu"


def to_units(metrics: dict, units: str) -> dict:
    m = {k: (None if v is None or not math.isfinite(float(v)) else float(v)) for k, v in metrics.items()}
    vals = {k: v for k, v in m.items() if v is not None and k != "num_valid"}
    conv = metrics_lib.to_kitti_units(vals) if units == "kitti" else metrics_lib.to_nyu_units(vals)
    m.update(conv)
    return m


def format_table(rows: Sequence[tuple[str, dict, dict]], units: str) -> str:
    """Rows (label, aggregate in table units, time summary) -> fixed-width text table."""
    cols = KITTI_COLUMNS if units == "kitti" else NYU_COLUMNS
    w0 = max([len("method")] + [len(r[0]) for r in rows]) + 2
    head = "method".ljust(w0) + "".join(c[1].rjust(13) for c in cols) + "ms/image".rjust(11)
    lines = [head, "-" * len(head)]
    for label, agg, t in rows:
        cells = []
        for key, _, fmt in cols:
            v = agg.get(key)
            cells.append(("n/a" if v is None or not math.isfinite(v) else fmt.format(v)).rjust(13))
        ms = t.get("mean")
        lines.append(label.ljust(w0) + "".join(cells) + ("n/a" if ms is None else f"{ms * 1e3:.1f}").rjust(11))
    return "\n".join(lines)


# ============================================================================ datasets
DATASET_DEFAULTS = {
    "synthetic": {},
    "nyu": dict(height=228, width=304, sparse="uniform", num_sparse=500, val_size=0),
    "kitti": dict(height=352, width=1216, sparse="given", val_size=0),
    "folder": dict(height=0, width=0, sparse="given", num_sparse=500, eval_pattern="uniform", val_size=0,
                   resize_long_side=0),
}


def prepare_data_config(cfg, dataset: str | None = None, data_path: str | None = None,
                        height: int | None = None, width: int | None = None, overrides=(),
                        depth_scale: float | None = None):
    """``cfg`` with the evaluation dataset set; switching dataset resets size and sparse mode to its
    standard evaluation settings (NYU 304x228 + 500 points, KITTI 1216x352 + given LiDAR). Folder data
    is always evaluated by the folder standard: full frames at their native size (``--height`` /
    ``--width`` crop; the model's ``inference_max_side`` decides the size it runs at), the folder's
    ``sparse/`` or else 500 uniform points drawn from ``gt/``, the validation frames of the run's split
    when the folder is the run's own (every frame of another folder). ``data.*`` ``overrides``
    (``--config.data.x=v``) are applied last, so they win over these standards."""
    d = cfg.data
    if dataset is not None and dataset not in DATASET_DEFAULTS:
        raise UsageError(f"--dataset must be one of {sorted(DATASET_DEFAULTS)}, got {dataset!r}")
    switched = dataset is not None and dataset != d.dataset
    if switched:
        d.dataset = dataset
        for k, v in DATASET_DEFAULTS[dataset].items():
            d[k] = v
    for flag, v in (("--height", height), ("--width", width)):
        if v is not None and not (isinstance(v, (int, np.integer)) and v >= 0):
            raise UsageError(f"{flag} must be a positive number of pixels (0 = the dataset's size), got {v}")
    if data_path is not None:
        new_path = str(absolute(data_path))
        if d.dataset == "folder" and new_path != (str(absolute(d.path)) if d.path else ""):
            d.train_frames, d.val_frames = (), ()          # another folder: all of its frames
        d.path = new_path
    if d.dataset == "folder" and not switched:
        for k, v in DATASET_DEFAULTS["folder"].items():
            d[k] = v
    if height:
        d.height = int(height)
    if width:
        d.width = int(width)
    if depth_scale is not None:
        if not (math.isfinite(float(depth_scale)) and depth_scale > 0):
            raise UsageError(f"--depth_scale must be a positive, finite number (16-bit PNG value per metre), "
                             f"got {depth_scale}")
        d.depth_scale = float(depth_scale)
    apply_overrides(cfg, [o for o in overrides if o.startswith("data.")])
    if d.dataset != "synthetic":
        if not d.path:
            raise UsageError(f"--data_path is required for --dataset {d.dataset}")
        d.path = str(absolute(d.path))
        if not pathlib.Path(d.path).exists():
            raise DataError(not_found(d.path, "data path"))
    return cfg


class _Subset:
    def __init__(self, ds, n: int):
        self.ds, self.n = ds, min(int(n), len(ds))

    def __len__(self):
        return self.n

    def get(self, index: int, epoch: int = 0):
        return self.ds.get(index, epoch)


def make_eval_dataset(cfg, max_images: int = 0, holdout: float = 0.0):
    """The evaluation split of ``cfg.data`` (:func:`prjax.data.pipeline.make_dataset`, split "val");
    ``holdout`` > 0: scored on that fraction of each frame's points, held out of its input
    (:class:`prjax.data.pipeline.Holdout`, drawn with its evaluation seed, not the checkpoint's: every
    checkpoint is scored on the same points)."""
    d = cfg.data
    ds = pipeline.make_dataset(d, "val", cfg.seed, scale_flag="--depth_scale")   # evaluate's, robustness's option
    if len(ds) == 0:
        raise DataError(f"the {d.dataset} evaluation split is empty")
    if holdout:
        ds = pipeline.Holdout(ds, holdout)
    return _Subset(ds, max_images) if max_images and max_images > 0 else ds


def _iter_batches(ds, batch_size: int, workers: int = 1):
    """Batches of consecutive frames (the last may be smaller); frames may differ in size at batch 1."""
    with pipeline.BatchIterator(ds, batch_size, seed=0, shuffle=False, drop_last=False, num_epochs=1,
                       prefetch=2, num_workers=max(1, workers)) as it:
        yield from it


def check_sparse_frames(batch: dict) -> None:
    for name, s in zip(batch["name"], batch["sparse"]):
        if not (np.asarray(s) > 0).any():
            raise DataError(f"frame {name}: the sparse depth map has no valid (> 0) point; depth "
                             "completion needs at least one measurement (wrong file or --depth_scale?)")


# ============================================================================ evaluation
def evaluate(cfg, checkpoint: Checkpoint | None = None, *, regression: Checkpoint | None = None,
             baselines: Sequence[str] = BASELINE_METHODS, out_dir=None, batch_size: int = 1,
             max_images: int = 0, units: str = "auto", holdout: float = 0.0,
             verbose: bool = True) -> dict:
    """Evaluate the networks and baselines on the evaluation split of ``cfg.data``.

    Returns the result dict written to ``out_dir/metrics.json`` (when ``out_dir``
    is given): ``methods[name]`` with ``label``, ``aggregate`` (table units),
    ``aggregate_si``, ``seconds_per_image`` and ``per_image`` (list of dicts with
    ``name``, ``num_valid`` and the metrics in table units; None without valid gt).
    """
    say = print if verbose else (lambda *a, **k: None)
    _check_arguments(baselines, batch_size, max_images, regression, checkpoint)
    if out_dir is not None:
        check_out_dir(absolute(out_dir))         # before the evaluation, not after it
    u = table_units(cfg.data, cfg.model, units)
    ds = make_eval_dataset(cfg, max_images, holdout)
    max_depth = float(cfg.eval_max_depth) or None
    networks = _networks(checkpoint, regression)
    scores = _Scores(networks, baselines, u, holdout)
    say(f"prjax evaluate: {cfg.data.dataset}"
        + (f" ({cfg.data.scene})" if cfg.data.dataset == "synthetic" else "")
        + f", {len(ds)} frames, methods: {', '.join(scores.labels[m] for m in scores.methods)}")
    every = max(1, len(ds) // 10)
    for batch in _iter_batches(ds, batch_size, int(cfg.data.num_workers)):
        n = scores.add_batch(batch, batch_size, max_depth)
        if sys.stdout.isatty():
            say(f"  {scores.n_frames}/{len(ds)} frames", end="\r")
        elif scores.n_frames == len(ds) or scores.n_frames // every != (scores.n_frames - n) // every:
            say(f"  {scores.n_frames}/{len(ds)} frames")
    if scores.n_frames and all(a.count == 0 for a in scores.accs.values()):
        if scores.not_scored:
            raise DataError(f"none of the {scores.n_frames} evaluation frames could be scored with --holdout "
                            f"{holdout:g} (frame {scores.not_scored[0]['name']}: {scores.not_scored[0]['reason']})")
        raise DataError(f"none of the {scores.n_frames} {cfg.data.dataset} evaluation frames has ground truth "
                         f"(depth > 0){' in ' + cfg.data.path if cfg.data.path else ''}: nothing to evaluate; "
                         "for dense depth without ground truth use python -m prjax.predict")
    results = _results(cfg, scores, u, max_depth, holdout, checkpoint, regression)
    say(results["table"])
    if out_dir is not None:
        _write_results(results, absolute(out_dir), say)
    return results


def _check_arguments(baselines, batch_size, max_images, regression, checkpoint) -> None:
    bl.check_methods(baselines)
    if checkpoint is None and regression is None and not baselines:
        raise UsageError("no method to evaluate: name a network (--checkpoint, --regression_checkpoint) or some "
                         f"learning-free baselines (--baselines, from {','.join(BASELINE_METHODS)})")
    if batch_size < 1:
        raise UsageError(f"--batch_size must be >= 1, got {batch_size}")
    if not (isinstance(max_images, (int, np.integer)) and max_images >= 0):
        raise UsageError(f"--max_images must be >= 0 (0 = all frames), got {max_images}")
    if regression is not None and regression.name != "regression":
        raise UsageError(f"--regression_checkpoint {regression.path} holds a {regression.name!r} model, "
                         "not the direct-regression baseline (model.name='regression')")


def _networks(checkpoint, regression) -> list[tuple[str, Checkpoint]]:
    """(method key, Checkpoint) of the networks to evaluate, in table order."""
    networks = []
    if checkpoint is not None:
        networks.append(("prnet" if checkpoint.name == "prnet" else "regression", checkpoint))
    if regression is not None:
        networks.append(("regression" if checkpoint is None or checkpoint.name == "prnet" else "regression_2",
                         regression))
    return networks


class _Scores:
    """The per-image metrics of every method on the frames seen so far (:meth:`add_batch`), their sums,
    timings and (PR-Net) the sparse points beyond the model's range."""

    def __init__(self, networks, baselines: Sequence[str], units: str, holdout: float = 0.0):
        self.networks, self.baselines, self.units, self.holdout = networks, tuple(baselines), units, holdout
        self.not_scored: list[dict] = []            # --holdout: frames with too few points to hold any out
        self.methods = [k for k, _ in networks] + list(baselines)
        self.labels = {k: c.label for k, c in networks}
        self.labels.update({k: bl.LABELS[k] for k in baselines})
        self.accs = {m: metrics_lib.MetricAccumulator() for m in self.methods}
        self.per_image: dict[str, list] = {m: [] for m in self.methods}
        self.beyond: dict[str, list[dict]] = {}     # PR-Net: sparse points beyond the model's range, per frame
        self.timer = Timer()
        self.shapes: set = set()
        self.n_frames = 0

    def record(self, method, mets, names) -> None:
        host = {k: np.asarray(v) for k, v in mets.items()}
        self.accs[method].update(host)
        for i, name in enumerate(names):
            nv = int(host["num_valid"][i])
            row = {"name": name, "num_valid": nv}
            vals = {k: float(host[k][i]) for k in metrics_lib.METRIC_KEYS}
            row.update(to_units(vals, self.units) if nv > 0 else {k: None for k in metrics_lib.METRIC_KEYS})
            self.per_image[method].append(row)

    def check_held_out(self, names, batch) -> None:
        """--holdout: a frame left without a held-out point is recorded and said (one warning line each)."""
        for name, sp, gt in zip(names, batch["sparse"], batch["gt"]):
            if not (np.asarray(gt) > 0).any():
                reason = holdout_unscored(int((np.asarray(sp) > 0).sum()), self.holdout)
                self.not_scored.append({"name": name, "reason": reason})
                print(f"warning: frame {name}: {reason}", file=sys.stderr, flush=True)

    def add_batch(self, batch: dict, batch_size: int, max_depth) -> int:
        """Score every method on one batch of frames -> the number of frames in it."""
        check_sparse_frames(batch)
        names = list(batch["name"])
        n = len(names)
        if self.holdout:
            self.check_held_out(names, batch)
        self.n_frames += n
        self.shapes.add(tuple(batch["rgb"].shape[1:3]))
        gt = jnp.asarray(batch["gt"])
        for method, ck in self.networks:
            fn = inference_fn(ck.config.model)
            padded, _ = pipeline.pad_batch(batch, batch_size, batch["rgb"].shape[1:3])
            out = self.timer.run_device(method, fn, ck.variables, jnp.asarray(padded["rgb"]),
                                        jnp.asarray(padded["sparse"]), n_images=n)
            for name, d in zip(names, np.asarray(out["depth"][:n])):
                depth_lib.check_finite(d, f"frame {name}")
            self.record(method, metrics_lib.depth_metrics(out["depth"][:n], gt, max_depth), names)
            if "planes" in out:
                recs = depth_lib.beyond_range(padded["sparse"][:n], np.asarray(out["planes"])[:n])
                self.beyond.setdefault(method, []).extend(recs)
                for row, br in zip(self.per_image[method][-n:], recs):
                    row["sparse_beyond_range"] = br["points"]
        for method in self.baselines:
            preds = []
            for sp in batch["sparse"]:
                t0 = time.perf_counter()
                preds.append(bl.BASELINES[method](sp))
                self.timer.add(method, time.perf_counter() - t0)
            self.record(method, metrics_lib.depth_metrics(np.stack(preds), gt, max_depth), names)
        return n


def _results(cfg, scores: _Scores, u: str, max_depth, holdout: float, checkpoint, regression) -> dict:
    """The result dict (metrics.json) with its table; prints the beyond-range warnings on stderr."""
    results = {
        "dataset": cfg.data.dataset,
        "scene": cfg.data.scene if cfg.data.dataset == "synthetic" else None,
        "data_path": cfg.data.path,
        "num_images": scores.n_frames,
        "image_sizes": sorted([list(s) for s in scores.shapes]),
        "units": u,
        "unit_names": UNIT_NAMES[u],
        "eval_max_depth": max_depth,
        "holdout": float(holdout) or None,
        "holdout_not_scored": scores.not_scored if holdout else None,
        "checkpoint": None if checkpoint is None else str(checkpoint.path),
        "step": None if checkpoint is None else checkpoint.step,
        "regression_checkpoint": None if regression is None else str(regression.path),
        "timing": "wall-clock per image, device synchronised (block_until_ready), compilation excluded "
                  "(one untimed warm-up call per method and input shape); baselines on the host CPU",
        "config": config_to_dict(cfg),
        "methods": {},
    }
    for m in scores.methods:
        si = scores.accs[m].result()
        results["methods"][m] = {
            "label": scores.labels[m],
            "aggregate": to_units(si, u),
            "aggregate_si": {k: (float(v) if math.isfinite(v) else None) for k, v in si.items()},
            "num_images_with_gt": scores.accs[m].count,
            "seconds_per_image": scores.timer.summary(m),
            "per_image": scores.per_image[m],
        }
    notes = []
    for m, recs in scores.beyond.items():
        total = _sum_beyond(recs)
        results["methods"][m]["sparse_beyond_range"] = total
        if total["points"]:
            notes.append(f"{scores.labels[m]}: in {total['frames']} of {len(recs)} frames "
                         f"{depth_lib.describe_beyond_range(total)}"
                         + (" (the range of the first such frame)" if total["frames"] > 1 else ""))
    for note in notes:
        print(f"warning: {note}", file=sys.stderr, flush=True)
    rows = [(scores.labels[m], results["methods"][m]["aggregate"], results["methods"][m]["seconds_per_image"])
            for m in scores.methods]
    table = format_table(rows, u) + "".join(f"\nnote: {note}" for note in notes)
    shapes = scores.shapes
    head = (f"{cfg.data.dataset}{' ' + cfg.data.scene if cfg.data.dataset == 'synthetic' else ''}: "
            f"{scores.n_frames} frames ({', '.join('x'.join(map(str, s[::-1])) for s in sorted(shapes))} WxH), "
            f"mean over {scores.accs[scores.methods[0]].count} frames with ground truth"
            + (f"; ground truth = {holdout:.0%} of each frame's points, held out of the input" if holdout else "")
            + (f"; {len(scores.not_scored)} frame(s) not scored (too few points to hold any out)"
               if scores.not_scored else ""))
    results["table"] = head + "\n" + table
    return results


def check_out_dir(out: pathlib.Path) -> None:
    """An OutputError line unless ``out`` is (or can be created as) a folder evaluate can write ``metrics.json`` and
    ``metrics.txt`` in: its nearest existing part must be a writable folder."""
    for part in (out, *out.parents):
        if part.exists():
            if not part.is_dir():
                raise OutputError(f"cannot write the evaluation results in {out}: {part} is a file, not a folder")
            if not os.access(part, os.W_OK | os.X_OK):
                raise OutputError(f"cannot write the evaluation results in {out}: {part} is not writable")
            break
    for name in ("metrics.json", "metrics.txt"):
        if (out / name).is_dir():
            raise OutputError(f"cannot write the evaluation results in {out}: {out / name} is a folder")


def _write_results(results: dict, out: pathlib.Path, say) -> None:
    """metrics.json and metrics.txt in ``out``."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(results, indent=2, default=json_default))
        (out / "metrics.txt").write_text(results["table"] + "\n")
    except OSError as e:
        raise OutputError(f"cannot write the evaluation results in {out}: {e}") from e
    say(f"wrote {out / 'metrics.json'} and {out / 'metrics.txt'}")


def _sum_beyond(recs: list[dict]) -> dict:
    """Frames' :func:`prjax.depth.beyond_range` records summed (``range_m`` / ``planes_m``: of the first
    frame with such points, else of the first frame); ``frames``: how many have any."""
    hit = [r for r in recs if r["points"]]
    points, of = sum(r["points"] for r in recs), sum(r["of"] for r in recs)
    first = (hit or recs)[0]
    return {"points": points, "of": of, "share": points / of if of else 0.0, "frames": len(hit),
            "range_m": first["range_m"], "planes_m": first["planes_m"]}


def json_default(x):
    """``json.dumps(default=...)`` for prjax's results: numpy scalars and arrays, paths, the rest as str."""
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
