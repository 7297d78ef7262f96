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

* ``PR-Net``            the checkpoint (``--checkpoint``);
* ``direct regression`` the regression baseline network (``--regression_checkpoint``);
* ``classical fill``    IP-Basic-style morphological filling (:func:`prjax.baselines.classical_fill`);
* ``nearest neighbour`` nearest valid point (:func:`prjax.baselines.nearest_fill`);
* ``mean sparse``       each frame's mean sparse depth everywhere (a constant; the floor to beat).

Units are the field's: NYU and synthetic indoor scenes report RMSE, MAE in m,
REL (a ratio) and delta1/2/3 in %; KITTI and synthetic outdoor scenes report
RMSE and MAE in mm, iRMSE and iMAE in 1/km (``--units`` overrides). Dataset
numbers are means of the per-image metrics (KITTI devkit convention), over the
frames with valid ground truth. Time per image is wall-clock with the device
synchronised (``block_until_ready``) and compilation excluded (one untimed
warm-up call per method and input shape).

Outputs in ``--out``: ``metrics.json`` (configuration, per-image and aggregated
numbers of every method, in table units and SI) and ``metrics.txt`` (the table).

Checkpoints: ``--checkpoint`` takes a training work directory (its ``best/``
checkpoint, or ``checkpoints/`` latest with ``--which latest``), its
``checkpoints/`` folder, or one step directory (``.../checkpoints/<step>``).
Without ``--config`` the ``config.json`` saved by training is used; with one, its
model settings must match the saved ones, and the parameter shapes must match
the network the config describes - otherwise the command stops with a message.
``--config.<field>=value`` overrides apply to ``--config`` or, without it, to the
saved config (data and evaluation fields only: the checkpoint fixes the model).

Bad input (missing files, mismatched checkpoint, frames without sparse points,
...) raises :class:`PRJaxError` (a ``ValueError``); the command lines print its
message on stderr and exit with status 2 (``--traceback`` shows the trace).
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import math
import os
import pathlib
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

from prjax import enable_compilation_cache
from prjax.config import load_config_file

__all__ = [
    "BASELINE_METHODS",
    "Checkpoint",
    "PRJaxError",
    "evaluate",
    "format_table",
    "inference_fn",
    "load_checkpoint",
    "load_config",
    "main",
    "table_units",
]

EXIT_BAD_INPUT = 2


class PRJaxError(ValueError):
    """Bad user input (file, checkpoint, config, frame); the command lines print it and exit 2."""


# ============================================================================ config
def _merge(cfg, d: dict, prefix: str = "") -> list[str]:
    """Copy the values of the nested dict ``d`` into the ConfigDict ``cfg``; returns unknown keys."""
    import ml_collections  # noqa: PLC0415

    unknown = []
    for k, v in d.items():
        if k not in cfg:
            unknown.append(prefix + k)
            continue
        if isinstance(cfg[k], ml_collections.ConfigDict):
            if isinstance(v, dict):
                unknown += _merge(cfg[k], v, f"{prefix}{k}.")
            continue
        try:
            cfg[k] = v
        except (TypeError, ValueError) as e:
            raise PRJaxError(f"saved config field {prefix}{k}={v!r} does not fit the schema: {e}") from e
    return unknown


def config_from_dict(d: dict):
    """The schema of :func:`prjax.config.base_config` filled with the values of a saved ``config.json``."""
    from prjax.config import base_config  # noqa: PLC0415

    cfg = base_config()
    _merge(cfg, d)  # fields of another schema version are ignored
    return cfg


def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        low = text.lower()
        if low in ("true", "false"):
            return low == "true"
        return text


def apply_overrides(cfg, overrides: Sequence[str]):
    """``--config.a.b=value`` overrides (already split into ``a.b=value`` strings)."""
    for item in overrides:
        if "=" not in item:
            raise PRJaxError(f"config override {item!r} must look like --config.field=value")
        key, text = item.split("=", 1)
        node = cfg
        *path, last = key.split(".")
        try:
            for p in path:
                node = node[p]
            if last not in node:
                raise KeyError(last)
            old = node[last]
            value = _parse_value(text)
            if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if isinstance(old, str) and not isinstance(value, str):
                value = text
            node[last] = value
        except KeyError:
            raise PRJaxError(f"unknown config field {key!r} in --config.{item}") from None
        except (TypeError, ValueError) as e:
            raise PRJaxError(f"bad value for --config.{key}: {e}") from e
    return cfg


def load_config(path=None, overrides: Sequence[str] = ()):
    """A config from a ``configs/*.py`` file (or None) with ``--config.x=v`` overrides applied."""
    cfg = load_config_file(path) if path else None
    if overrides:
        if cfg is None:
            raise PRJaxError("--config.<field>=value overrides need --config FILE "
                             "(or a checkpoint whose saved config they change)")
        apply_overrides(cfg, overrides)
    return cfg


def checkpoint_and_config(checkpoint, config_path=None, overrides: Sequence[str] = (), which: str = "best"):
    """Restore ``checkpoint`` with ``--config`` (+ overrides) or with its saved config + overrides.

    Without ``--config`` the overrides change the run's saved config; they may not change
    the model (``model.*`` other than ``model.dtype``), which the checkpoint fixes.
    """
    if config_path:
        return load_checkpoint(checkpoint, load_config(config_path, overrides), which)
    fixed = [o for o in overrides if o.startswith("model.") and not o.startswith("model.dtype=")]
    if fixed:
        raise PRJaxError(f"--config.{fixed[0].split('=')[0]}: the model settings come from the checkpoint's "
                         "saved config and cannot be overridden")
    ck = load_checkpoint(checkpoint, None, which)
    if overrides:
        from prjax import model as model_lib  # noqa: PLC0415

        apply_overrides(ck.config, overrides)
        ck.model = model_lib.build_model(ck.config.model)
    return ck


def _config_dict(cfg) -> dict:
    return json.loads(cfg.to_json_best_effort())


# ============================================================================ checkpoints
@dataclasses.dataclass
class Checkpoint:
    """A restored network: the step directory, its config, the module and its variables."""
    path: pathlib.Path
    workdir: pathlib.Path | None
    step: int
    config: Any
    model: Any
    variables: dict

    @property
    def name(self) -> str:
        return self.config.model.name

    @property
    def label(self) -> str:
        base = "PR-Net" if self.name == "prnet" else "direct regression"
        return f"{base} (step {self.step})"


def _is_step_dir(p: pathlib.Path) -> bool:
    return p.is_dir() and (p / "state").is_dir()


def _steps_in(d: pathlib.Path) -> list[int]:
    if not d.is_dir():
        return []
    return sorted(int(c.name) for c in d.iterdir() if c.name.isdigit() and _is_step_dir(c))


def resolve_checkpoint(path, which: str = "best") -> tuple[pathlib.Path, pathlib.Path | None, int]:
    """(step directory, work directory or None, step) of a workdir / checkpoints dir / step dir."""
    if which not in ("best", "latest"):
        raise PRJaxError(f"--which must be 'best' or 'latest', got {which!r}")
    p = pathlib.Path(path).expanduser()
    if not p.exists():
        raise PRJaxError(f"checkpoint not found: {p}")
    if _is_step_dir(p):
        step = int(p.name) if p.name.isdigit() else -1
        wd = p.parent.parent
        return p, (wd if (wd / "config.json").is_file() else None), step
    if p.is_dir() and p.name in ("checkpoints", "best") and _steps_in(p):
        wd = p.parent
        s = _steps_in(p)[-1]
        return p / str(s), (wd if (wd / "config.json").is_file() else None), s
    if p.is_dir() and ((p / "checkpoints").is_dir() or (p / "best").is_dir()):
        order = ("best", "checkpoints") if which == "best" else ("checkpoints", "best")
        for sub in order:
            steps = _steps_in(p / sub)
            if steps:
                return p / sub / str(steps[-1]), (p if (p / "config.json").is_file() else None), steps[-1]
        raise PRJaxError(f"no finished checkpoint in {p}/checkpoints or {p}/best (was the run killed "
                         "before its first save?)")
    raise PRJaxError(f"{p} is not a prjax checkpoint: expected a training work directory (with "
                     "checkpoints/ and config.json), its checkpoints/ folder or a step directory "
                     "checkpoints/<step>/")


def _restore_state(step_dir: pathlib.Path) -> dict:
    import orbax.checkpoint as ocp  # noqa: PLC0415

    try:
        state = ocp.StandardCheckpointer().restore((step_dir / "state").resolve())
    except Exception as e:  # noqa: BLE001 -- orbax raises many kinds; all mean "unreadable"
        raise PRJaxError(f"cannot read checkpoint {step_dir}: {type(e).__name__}: {str(e)[:300]}") from e
    if not isinstance(state, dict) or "params" not in state:
        raise PRJaxError(f"checkpoint {step_dir} holds no network parameters ('params')")
    return state


def _abstract_variables(model, model_config, h: int = 32, w: int = 32):
    """Parameter shapes of ``model`` (no compilation: ``jax.eval_shape``)."""
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    d = int(model_config.num_planes)
    args = (jax.ShapeDtypeStruct((1, h, w, 3), jnp.float32), jax.ShapeDtypeStruct((1, h, w, 1), jnp.float32),
            jax.ShapeDtypeStruct((1, d), jnp.float32))
    return jax.eval_shape(lambda *a: model.init(jax.random.PRNGKey(0), *a, train=False), *args)


def _path_str(path) -> str:
    parts = []
    for k in path:
        parts.append(str(getattr(k, "key", getattr(k, "idx", k))))
    return "/".join(parts)


def check_variables(variables: dict, expected: dict, where: str, model_config) -> None:
    """Same tree and shapes as the network of ``model_config`` expects; finite values."""
    import jax  # noqa: PLC0415

    hint = (f" The config describes model.name={model_config.name!r}, num_planes={model_config.num_planes}, "
            f"guided_filter={model_config.guided_filter}; use the config the checkpoint was trained with "
            "(omit --config to use the run's config.json).")
    exp = {_path_str(p): tuple(x.shape) for p, x in jax.tree_util.tree_leaves_with_path(expected)}
    got = {_path_str(p): tuple(np.shape(x)) for p, x in jax.tree_util.tree_leaves_with_path(variables)}
    missing = sorted(set(exp) - set(got))
    extra = sorted(set(got) - set(exp))
    if missing or extra:
        raise PRJaxError(f"checkpoint {where} does not fit the network: "
                         + (f"missing {missing[:4]}{' ...' if len(missing) > 4 else ''}; " if missing else "")
                         + (f"unexpected {extra[:4]}{' ...' if len(extra) > 4 else ''}." if extra else "")
                         + hint)
    bad = [(k, got[k], exp[k]) for k in sorted(exp) if got[k] != exp[k]]
    if bad:
        k, g, e = bad[0]
        raise PRJaxError(f"checkpoint {where} does not fit the network: {k} has shape {g} in the checkpoint, "
                         f"the config expects {e} ({len(bad)} mismatching arrays)." + hint)
    for p, x in jax.tree_util.tree_leaves_with_path(variables):
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            raise PRJaxError(f"checkpoint {where}: {_path_str(p)} holds non-finite values")


def load_checkpoint(path, config=None, which: str = "best") -> Checkpoint:
    """Restore a network for inference.

    Args:
      path: a training work directory, its ``checkpoints/`` or ``best/`` folder, or a step dir.
      config: an explicit config (ConfigDict) or None for the ``config.json`` saved by training.
        When both exist their model settings must agree (``model.dtype`` may differ).
      which: "best" (lowest validation RMSE, the default) or "latest" for a work directory.

    Raises:
      PRJaxError: no checkpoint, no config, a config that differs from the saved one, or
        parameters whose shapes do not fit the network the config describes.
    """
    from prjax import checkpoint as ckpt_lib  # noqa: PLC0415
    from prjax import model as model_lib  # noqa: PLC0415

    step_dir, workdir, step = resolve_checkpoint(path, which)
    saved = ckpt_lib.load_config_dict(workdir) if workdir is not None else None
    if config is None and saved is None:
        raise PRJaxError(f"no config.json beside checkpoint {step_dir}; pass --config (the config it was "
                         "trained with)")
    if config is not None and saved is not None:
        diffs = ckpt_lib.config_differences(saved.get("model", {}), _config_dict(config).get("model", {}))
        diffs = {k: v for k, v in diffs.items() if k not in ckpt_lib.COMPATIBLE_MODEL_FIELDS}
        if diffs:
            lines = "; ".join(f"model.{k}: checkpoint {a!r} vs config {b!r}" for k, (a, b) in diffs.items())
            raise PRJaxError(f"--config does not match the config checkpoint {step_dir} was trained with "
                             f"({workdir / ckpt_lib.CONFIG_FILE}): {lines}. Omit --config to use the saved one.")
    cfg = config if config is not None else config_from_dict(saved)
    try:
        model = model_lib.build_model(cfg.model)
    except ValueError as e:
        raise PRJaxError(f"bad model config for {step_dir}: {e}") from e
    state = _restore_state(step_dir)
    variables = {"params": state["params"]}
    if state.get("batch_stats"):
        variables["batch_stats"] = state["batch_stats"]
    expected = _abstract_variables(model, cfg.model)
    check_variables(variables, dict(expected), str(step_dir), cfg.model)
    if step < 0 and "step" in state:
        step = int(np.asarray(state["step"]))
    import jax  # noqa: PLC0415

    variables = jax.tree.map(lambda x: jax.numpy.asarray(x), variables)
    return Checkpoint(path=step_dir, workdir=workdir, step=int(step), config=cfg, model=model,
                      variables=variables)


# ============================================================================ the compiled forward pass
_INFER_CACHE: dict[str, Callable] = {}


def inference_fn(model_config) -> Callable:
    """``f(variables, rgb (B,H,W,3), sparse (B,H,W,1)) -> dict`` jit-compiled, eval mode.

    PR-Net: ``depth``, ``plane_index``, ``confidence`` (B,H,W,1) and ``planes`` (B,D), the
    planes computed inside by ``pr.make_planes`` from the sparse input. Regression:
    ``depth`` only. One function per model config (cached), compiled once per input
    shape; the variables are an argument, so every checkpoint of one config shares it.
    """
    from prjax import model as model_lib  # noqa: PLC0415

    key = json.dumps(model_config.to_dict(), sort_keys=True, default=str)
    if key not in _INFER_CACHE:
        _INFER_CACHE[key] = _build_infer(model_lib.build_model(model_config), model_config)
    return _INFER_CACHE[key]


def forward(model, model_config, variables, rgb, sparse) -> dict:
    """The (traceable) eval-mode forward pass used by :func:`inference_fn` and the export."""
    from prjax import pr  # noqa: PLC0415

    if model_config.name == "prnet":
        planes = pr.make_planes(sparse, int(model_config.num_planes), model_config.plane_setup,
                                float(model_config.min_depth), float(model_config.max_depth))
        out = model.apply(variables, rgb, sparse, planes, train=False)
        return {"depth": out["depth"], "plane_index": out["plane_index"], "confidence": out["confidence"],
                "planes": planes}
    out = model.apply(variables, rgb, sparse, None, train=False)
    return {"depth": out["depth"]}


def _build_infer(model, model_config) -> Callable:
    import jax  # noqa: PLC0415

    @jax.jit
    def infer(variables, rgb, sparse):
        return forward(model, model_config, variables, rgb, sparse)

    return infer


class Timer:
    """Per-method wall-clock seconds; first call per (method, shape) is an untimed warm-up."""

    def __init__(self):
        self.seen: set = set()
        self.seconds: dict[str, list[float]] = {}

    def run_device(self, method: str, fn: Callable, *args, n_images: int):
        import jax  # noqa: PLC0415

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

BASELINE_METHODS = ("classical", "nearest", "mean_sparse")
BASELINE_LABELS = {"classical": "classical fill (IP-Basic)", "nearest": "nearest neighbour",
                   "mean_sparse": "mean sparse (constant)"}


def table_units(data_config, model_config=None, units: str = "auto") -> str:
    """"nyu" (m, %) or "kitti" (mm, 1/km) for a dataset; ``units`` forces one."""
    if units in ("nyu", "kitti"):
        return units
    if units != "auto":
        raise PRJaxError(f"--units must be auto, nyu or kitti, got {units!r}")
    ds = data_config.dataset
    if ds == "kitti" or (ds == "synthetic" and data_config.scene == "outdoor"):
        return "kitti"
    if ds == "folder" and model_config is not None and float(model_config.max_depth) > 20.0:
        return "kitti"
    return "nyu"


def to_units(metrics: dict, units: str) -> dict:
    from prjax import metrics as metrics_lib  # noqa: PLC0415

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
    "folder": dict(height=0, width=0, sparse="given", val_size=0),
}


def prepare_data_config(cfg, dataset: str | None = None, data_path: str | None = None,
                        height: int | None = None, width: int | None = None):
    """``cfg`` with the evaluation dataset set; switching dataset resets size and sparse mode to its
    standard evaluation settings (NYU 304x228 + 500 points, KITTI 1216x352 + given LiDAR)."""
    d = cfg.data
    if dataset is not None and dataset not in DATASET_DEFAULTS:
        raise PRJaxError(f"--dataset must be one of {sorted(DATASET_DEFAULTS)}, got {dataset!r}")
    if dataset is not None and dataset != d.dataset:
        d.dataset = dataset
        for k, v in DATASET_DEFAULTS[dataset].items():
            d[k] = v
    if data_path is not None:
        d.path = str(data_path)
    if height:
        d.height = int(height)
    if width:
        d.width = int(width)
    if d.dataset != "synthetic":
        if not d.path:
            raise PRJaxError(f"--data_path is required for --dataset {d.dataset}")
        if not pathlib.Path(d.path).expanduser().exists():
            raise PRJaxError(f"data path not found: {d.path}")
    return cfg


class _Subset:
    def __init__(self, ds, n: int):
        self.ds, self.n = ds, min(int(n), len(ds))

    def __len__(self):
        return self.n

    def get(self, index: int, epoch: int = 0):
        return self.ds.get(index, epoch)


def make_eval_dataset(cfg, max_images: int = 0, depth_scale: float = 256.0):
    """The evaluation split of ``cfg.data`` (folder: ``FolderDataset`` with ``depth_scale``)."""
    from prjax.data import pipeline  # noqa: PLC0415
    from prjax.data.folder import FolderDataset  # noqa: PLC0415

    d = cfg.data
    if d.dataset == "folder":
        ds = FolderDataset(d.path, depth_scale=depth_scale, height=int(d.height) or None,
                           width=int(d.width) or None, max_samples=int(d.val_size))
    else:
        ds = pipeline.make_dataset(d, "val", cfg.seed)
    if len(ds) == 0:
        raise PRJaxError(f"the {d.dataset} evaluation split is empty")
    return _Subset(ds, max_images) if max_images and max_images > 0 else ds


def _iter_batches(ds, batch_size: int, workers: int = 1):
    """Batches of consecutive frames (the last may be smaller); frames may differ in size at batch 1."""
    from prjax.data.pipeline import BatchIterator  # noqa: PLC0415

    with BatchIterator(ds, batch_size, seed=0, shuffle=False, drop_last=False, num_epochs=1,
                       prefetch=2, num_workers=max(1, workers)) as it:
        yield from it


def check_sparse_frames(batch: dict) -> None:
    for name, s in zip(batch["name"], batch["sparse"]):
        if not (np.asarray(s) > 0).any():
            raise PRJaxError(f"frame {name}: the sparse depth map has no valid (> 0) point; depth "
                             "completion needs at least one measurement (wrong file or --depth_scale?)")


def _pad_rows(x: np.ndarray, rows: int) -> np.ndarray:
    n = x.shape[0]
    if n >= rows:
        return x
    return np.concatenate([x, np.repeat(x[-1:], rows - n, axis=0)])


# ============================================================================ evaluation
def evaluate(cfg, checkpoint: Checkpoint | None = None, *, regression: Checkpoint | None = None,
             baselines: Sequence[str] = BASELINE_METHODS, out_dir=None, batch_size: int = 1,
             max_images: int = 0, units: str = "auto", depth_scale: float = 256.0,
             verbose: bool = True) -> dict:
    """Evaluate the networks and baselines on the evaluation split of ``cfg.data``.

    Returns the result dict written to ``out_dir/metrics.json`` (when ``out_dir``
    is given): ``methods[name]`` with ``label``, ``aggregate`` (table units),
    ``aggregate_si``, ``seconds_per_image`` and ``per_image`` (list of dicts with
    ``name``, ``num_valid`` and the metrics in table units; None without valid gt).
    """
    import jax.numpy as jnp  # noqa: PLC0415
    from prjax import baselines as bl  # noqa: PLC0415
    from prjax import metrics as metrics_lib  # noqa: PLC0415

    say = print if verbose else (lambda *a, **k: None)
    unknown = [b for b in baselines if b not in BASELINE_METHODS]
    if unknown:
        raise PRJaxError(f"unknown baselines {unknown}; expected some of {BASELINE_METHODS}")
    if batch_size < 1:
        raise PRJaxError(f"--batch_size must be >= 1, got {batch_size}")
    if regression is not None and regression.name != "regression":
        raise PRJaxError(f"--regression_checkpoint {regression.path} holds a {regression.name!r} model, "
                         "not the direct-regression baseline (model.name='regression')")
    u = table_units(cfg.data, cfg.model, units)
    ds = make_eval_dataset(cfg, max_images, depth_scale)
    max_depth = float(cfg.eval_max_depth) or None

    networks = []  # (method key, Checkpoint)
    if checkpoint is not None:
        networks.append(("prnet" if checkpoint.name == "prnet" else "regression", checkpoint))
    if regression is not None:
        networks.append(("regression" if checkpoint is None or checkpoint.name == "prnet" else "regression_2",
                         regression))
    methods = [k for k, _ in networks] + list(baselines)
    labels = {k: c.label for k, c in networks}
    labels.update(BASELINE_LABELS)
    accs = {m: metrics_lib.MetricAccumulator() for m in methods}
    per_image: dict[str, list] = {m: [] for m in methods}
    timer = Timer()
    shapes = set()
    n_frames = 0
    say(f"prjax evaluate: {cfg.data.dataset}"
        + (f" ({cfg.data.scene})" if cfg.data.dataset == "synthetic" else "")
        + f", {len(ds)} frames, methods: {', '.join(labels[m] for m in methods)}")

    def record(method, mets, names):
        host = {k: np.asarray(v) for k, v in mets.items()}
        accs[method].update(host)
        for i, name in enumerate(names):
            nv = int(host["num_valid"][i])
            row = {"name": name, "num_valid": nv}
            vals = {k: float(host[k][i]) for k in metrics_lib.METRIC_KEYS}
            row.update(to_units(vals, u) if nv > 0 else {k: None for k in metrics_lib.METRIC_KEYS})
            per_image[method].append(row)

    every = max(1, len(ds) // 10)
    for batch in _iter_batches(ds, batch_size, int(cfg.data.num_workers)):
        check_sparse_frames(batch)
        names = list(batch["name"])
        n = len(names)
        n_frames += n
        shapes.add(tuple(batch["rgb"].shape[1:3]))
        gt = jnp.asarray(batch["gt"])
        for method, ck in networks:
            fn = inference_fn(ck.config.model)
            rows = batch_size
            rgb = jnp.asarray(_pad_rows(batch["rgb"], rows))
            sparse = jnp.asarray(_pad_rows(batch["sparse"], rows))
            out = timer.run_device(method, fn, ck.variables, rgb, sparse, n_images=n)
            record(method, metrics_lib.depth_metrics(out["depth"][:n], gt, max_depth), names)
        for method in baselines:
            preds = []
            for s in batch["sparse"]:
                t0 = time.perf_counter()
                if method == "classical":
                    top = float(np.max(s))
                    p = bl.classical_fill(s, max_depth=max(100.0, 1.1 * top + 1.0))
                elif method == "nearest":
                    p = bl.nearest_fill(s)
                else:
                    p = np.full(s.shape, float(s[s > 0].mean()), np.float32)
                timer.add(method, time.perf_counter() - t0)
                preds.append(p)
            record(method, metrics_lib.depth_metrics(np.stack(preds), gt, max_depth), names)
        if sys.stdout.isatty():
            say(f"  {n_frames}/{len(ds)} frames", end="\r")
        elif n_frames == len(ds) or n_frames // every != (n_frames - n) // every:
            say(f"  {n_frames}/{len(ds)} frames")

    if n_frames and all(a.count == 0 for a in accs.values()):
        raise PRJaxError(f"none of the {n_frames} {cfg.data.dataset} evaluation frames has ground truth "
                         f"(depth > 0){' in ' + cfg.data.path if cfg.data.path else ''}: nothing to evaluate; "
                         "for dense depth without ground truth use python -m prjax.predict")
    results = {
        "dataset": cfg.data.dataset,
        "scene": cfg.data.scene if cfg.data.dataset == "synthetic" else None,
        "data_path": cfg.data.path,
        "num_images": n_frames,
        "image_sizes": sorted([list(s) for s in shapes]),
        "units": u,
        "unit_names": UNIT_NAMES[u],
        "eval_max_depth": max_depth,
        "checkpoint": None if checkpoint is None else str(checkpoint.path),
        "step": None if checkpoint is None else checkpoint.step,
        "regression_checkpoint": None if regression is None else str(regression.path),
        "timing": "wall-clock per image, device synchronised (block_until_ready), compilation excluded "
                  "(one untimed warm-up call per method and input shape); baselines on the host CPU",
        "config": _config_dict(cfg),
        "methods": {},
    }
    for m in methods:
        si = accs[m].result()
        results["methods"][m] = {
            "label": labels[m],
            "aggregate": to_units(si, u),
            "aggregate_si": {k: (float(v) if math.isfinite(v) else None) for k, v in si.items()},
            "num_images_with_gt": accs[m].count,
            "seconds_per_image": timer.summary(m),
            "per_image": per_image[m],
        }
    rows = [(labels[m], results["methods"][m]["aggregate"], results["methods"][m]["seconds_per_image"])
            for m in methods]
    table = format_table(rows, u)
    head = (f"{cfg.data.dataset}{' ' + cfg.data.scene if cfg.data.dataset == 'synthetic' else ''}: "
            f"{n_frames} frames ({', '.join('x'.join(map(str, s[::-1])) for s in sorted(shapes))} WxH), "
            f"mean over {accs[methods[0]].count} frames with ground truth")
    results["table"] = head + "\n" + table
    say(results["table"])
    if out_dir is not None:
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(results, indent=2, default=_json_default))
        (out / "metrics.txt").write_text(results["table"] + "\n")
        say(f"wrote {out / 'metrics.json'} and {out / 'metrics.txt'}")
    return results


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)


# ============================================================================ command line
def split_config_overrides(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Separate ``--config.a.b=v`` / ``--config.a.b v`` from the other arguments."""
    rest, overrides = [], []
    argv = list(argv)
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--config."):
            body = a[len("--config."):]
            if "=" not in body:
                if i + 1 >= len(argv):
                    raise PRJaxError(f"{a} needs a value")
                body = f"{body}={argv[i + 1]}"
                i += 1
            overrides.append(body)
        else:
            rest.append(a)
        i += 1
    return rest, overrides


def run_cli(body: Callable[[], int | None], traceback: bool) -> int:
    """Run ``body``; bad input (PRJaxError, DataError, other ValueError, OSError) -> stderr + exit 2."""
    try:
        return int(body() or 0)
    except (ValueError, OSError) as e:
        if traceback:
            raise
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="evaluate.py",
        description="Evaluate a PR-Net checkpoint next to the baselines (classical fill, nearest neighbour, "
                    "mean sparse depth, optionally the direct-regression network). Any config field can be "
                    "overridden with --config.<field>=value (of --config FILE, or else of the run's saved "
                    "config.json, whose model fields are then fixed).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--checkpoint", help="training work directory, its checkpoints/ or best/ folder, or a step dir")
    p.add_argument("--which", default="best", choices=("best", "latest"),
                   help="for a work directory: the best-validation or the latest checkpoint")
    p.add_argument("--config", help="config file (configs/*.py); default: the config.json saved by training")
    p.add_argument("--regression_checkpoint", help="a direct-regression baseline run to add to the table")
    p.add_argument("--baselines_only", action="store_true", help="no network: only the learning-free baselines")
    p.add_argument("--dataset", choices=tuple(DATASET_DEFAULTS), help="evaluation data (None = the config's)")
    p.add_argument("--data_path", help="dataset root (nyu, kitti) or frame folder (folder)")
    p.add_argument("--height", type=int, default=0, help="evaluation crop height (0 = the dataset's)")
    p.add_argument("--width", type=int, default=0, help="evaluation crop width (0 = the dataset's)")
    p.add_argument("--depth_scale", type=float, default=256.0, help="folder data: 16-bit PNG value per metre")
    p.add_argument("--max_images", type=int, default=0, help="evaluate only the first N frames (0 = all)")
    p.add_argument("--batch_size", type=int, default=1, help="frames per compiled call")
    p.add_argument("--units", default="auto", choices=("auto", "nyu", "kitti"),
                   help="table units: nyu = m and %%, kitti = mm and 1/km; auto = by dataset")
    p.add_argument("--out", help="output folder for metrics.json / metrics.txt "
                                 "(None = <workdir>/eval/<dataset>, or eval/<dataset>)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--traceback", action="store_true", help="show the Python trace on errors")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    traceback = "--traceback" in argv

    def body():
        rest, overrides = split_config_overrides(argv)
        args = build_parser().parse_args(rest)
        if not args.baselines_only and not args.checkpoint:
            raise PRJaxError("--checkpoint is required (or --baselines_only for the learning-free baselines)")
        enable_compilation_cache()
        ck = None
        if not args.baselines_only:
            ck = checkpoint_and_config(args.checkpoint, args.config, overrides, args.which)
            cfg = ck.config
        elif args.config:
            cfg = load_config(args.config, overrides)
        else:
            from prjax.config import base_config  # noqa: PLC0415
            cfg = apply_overrides(base_config(), overrides)
        reg = None
        if args.regression_checkpoint:
            reg = load_checkpoint(args.regression_checkpoint, None, args.which)
        cfg = prepare_data_config(cfg, args.dataset, args.data_path, args.height, args.width)
        out = args.out
        if out is None:
            base = ck.workdir / "eval" if ck is not None and ck.workdir is not None else pathlib.Path("eval")
            out = base / cfg.data.dataset
        evaluate(cfg, ck, regression=reg, out_dir=out, batch_size=args.batch_size, max_images=args.max_images,
                 units=args.units, depth_scale=args.depth_scale, verbose=not args.quiet)
        return 0

    return run_cli(body, traceback)


if __name__ == "__main__":
    sys.exit(main())
