"""The configuration schema shared by every config in ``configs/``.

``base_config()`` returns a locked ``ml_collections.ConfigDict`` holding every
field prjax reads, with the paper's NYU values as defaults; the files in
``configs/`` start from it and change what differs. Locking makes a misspelt
override (``--config.optim.lr=...``) an error instead of a silent no-op.

Sub-configs are read only by their own module (docs/design.md):
``model`` -> prjax/model.py, ``loss`` -> prjax/losses.py,
``data`` -> prjax/data/, ``optim`` -> prjax/train.py.

This module also owns what is done *to* a config: loading a config file,
``--config.<field>=value`` overrides (parsed by type with absl's flag parsers,
applied by ``ConfigDict.update_from_flattened_dict``), the JSON form saved in a
work directory and read back, and :func:`validate_config`.
"""
import difflib
import importlib.util
import json
import math
import os
import pathlib
import types
from typing import Sequence

import jax
import ml_collections
from absl import flags as absl_flags
from ml_collections.config_flags import config_path, tuple_parser

from prjax import pr
from prjax.data import pipeline
from prjax.data.sparse import HOLDOUT_PATTERNS, PATTERNS
from prjax.errors import ConfigError
from prjax.losses import RESIDUAL_FROM_DEPTH, RESIDUAL_TARGETS
from prjax.model import MODELS
from prjax.paths import absolute, not_found
from prjax.prior import PRIORS
from prjax.readout import PRIOR_FILLS



def _config_dir() -> pathlib.Path:
    """Where the shipped configs are: the package data ``prjax/configs/`` of a regular install or wheel
    (pyproject.toml maps the repository's ``configs/`` there, as it maps ``pretrained/``), else
    ``<repository>/configs/`` when prjax runs from its source tree (a checkout or an editable install)."""
    package = pathlib.Path(__file__).resolve().parent
    installed, source = package / "configs", package.parent / "configs"
    if installed.is_dir() or not (package.parent / "pyproject.toml").is_file():
        return installed
    return source


CONFIG_DIR = _config_dir()

SPARSE_MODES = ("uniform", "lidar", "given")
PARALLEL_MODES = ("pmap", "sharding")
DTYPES = ("float32", "bfloat16", "float16")


def config_names() -> list[str]:
    """The names of the shipped configs (``--config NAME``): the files of :data:`CONFIG_DIR`."""
    return sorted(f.stem for f in CONFIG_DIR.glob("*.py") if not f.name.startswith("_")) if CONFIG_DIR.is_dir() else []


def resolve_config_path(path) -> pathlib.Path:
    """A config file as given: the file when it is there; else a shipped config by name from any directory,
    spelt ``NAME``, ``NAME.py`` or ``configs/NAME.py`` (relative, or absolute below the current directory as the
    command lines make every path): ``CONFIG_DIR/NAME.py``. A local file of that name wins."""
    p = absolute(path)
    if p.exists():
        return p
    rel = pathlib.PurePath(path)
    if rel.is_absolute():
        try:
            rel = rel.relative_to(absolute("."))
        except ValueError:
            return p
    parts = rel.parts[1:] if rel.parts[:1] == ("configs",) else rel.parts
    if len(parts) == 1 and rel.suffix in ("", ".py"):
        cand = CONFIG_DIR / f"{pathlib.PurePath(parts[0]).stem}.py"
        if cand.is_file():
            return cand
    return p


def load_config_module(path) -> types.ModuleType:
    """Import a config file (``configs/*.py``, a shipped one by name, or a user's) as a module."""
    p = resolve_config_path(path)
    if not p.is_file():
        raise ConfigError(not_found(p, "config file") + f" (shipped configs: {', '.join(config_names())})")
    spec = importlib.util.spec_from_file_location(f"prjax_cfg_{p.stem}", p)
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except Exception as e:  # noqa: BLE001 -- a broken user file
        raise ConfigError(f"cannot load config file {p}: {type(e).__name__}: {e}") from e
    if not hasattr(mod, "get_config"):
        raise ConfigError(f"config file {p} has no get_config()")
    return mod


def load_config_file(path) -> ml_collections.ConfigDict:
    """``get_config()`` of a config file; a bare name such as ``"nyu"`` means the shipped ``configs/nyu.py``
    (:func:`resolve_config_path`)."""
    p = resolve_config_path(path)
    mod = load_config_module(p)
    try:
        cfg = mod.get_config()
    except Exception as e:  # noqa: BLE001 -- a broken user file (a field the schema lacks, a typo)
        raise ConfigError(f"config file {p}: get_config() failed: {type(e).__name__}: {e}") from e
    if not isinstance(cfg, ml_collections.ConfigDict):
        raise ConfigError(f"config file {p}: get_config() returned a {type(cfg).__name__}, not an "
                          "ml_collections.ConfigDict (start from prjax.config.base_config())")
    return cfg


def base_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0

    # --- model (prjax/model.py) ---
    c.model = ml_collections.ConfigDict()
    c.model.name = "prnet"            # "prnet" | "regression" (direct-regression baseline)
    c.model.num_planes = 8            # D: 8 NYU, 64 KITTI
    c.model.plane_setup = "UR"        # "UR" | "UA" | "DR" | "DA" (paper sec. 4, ablation)
    c.model.min_depth = 0.1           # absolute range for UA/DA and the UR/DR fallback (m)
    c.model.max_depth = 10.0
    c.model.guided_filter = True      # channel-wise guided filter on the logits (sec. 3.3)
    c.model.gf_radius = 4
    c.model.gf_eps = 1e-2
    c.model.dtype = "float32"         # compute dtype: "float32" | "bfloat16" (params stay fp32)
    c.model.conv_impl = "fast"        # strided convs: "fast" (prjax.conv, s2d input gradient) | "xla" (nn.Conv);
                                      # the same function, ~0.9x train step time (bench/RESULTS.md)
    c.model.prior = "none"            # "none" (the paper) | "pyramid": a dense push-pull interpolation of the
                                      # sparse points as a fourth input (prjax/prior.py, pretrained/RESEARCH.md)
    c.model.prior_skip = False        # with a prior: the heads start from it and learn corrections (prjax/model.py)
    c.model.prior_gate = False        # with a prior: depth = prior + g (PR read-out - prior), a learned per-pixel g
    c.model.gate_spread = False       # with prior_gate and the linear prior: the gate also sees how flat each
                                      # pixel's Delaunay triangle is (prjax.baselines.spread_feature), zero-init
    c.model.prior_fill = "pushpull"   # what feeds the prior branch: "pushpull" (in the graph) | "linear" (the
                                      # Delaunay interpolation, on the host: in the data pipeline when training)
    # an inference-time setting (it does not change the parameters; prjax.readout.inference_fn):
    c.model.inference_max_side = 0    # > 0: frames with a longer side run at that size, outputs resized back
    c.model.inference_scales = ()     # also run at the frame resized by each factor (points kept); depths averaged
    c.model.inference_flat_spread = 0.0   # > 0: towards linear interpolation on flat Delaunay triangles:
                                      # depth = linear + min(1, spread / this) (depth - linear) (RESEARCH.md O36)

    # --- loss (prjax/losses.py) ---
    c.loss = ml_collections.ConfigDict()
    c.loss.ce_weight = 0.7            # lambda of L_P
    c.loss.use_confidence = True      # confidence-weighted residual loss (sec. 3.4)
    c.loss.residual_from_depth = "all"  # pixels whose L_D trains the residual: "all" (the paper) | "reachable"
                                      # (|gt - planes-only depth| < d_step / 2; prjax/losses.py)
    c.loss.residual_target = "nearest_plane"  # what L_R pulls r_pred to: "nearest_plane" (the paper's r_gt) |
                                      # "readout" ((gt - planes-only depth) / d_step: what the read-out needs)
    c.loss.flat_spread = 0.0          # > 0 (with model.prior_fill="linear"): the L1 on the final depth sees it pulled
                                      # to the linear prior on flat triangles, as model.inference_flat_spread pulls it
                                      # at inference: prior + min(1, spread / this) (depth - prior) (RESEARCH.md O38)

    # --- data (prjax/data/) ---
    c.data = ml_collections.ConfigDict()
    c.data.dataset = "synthetic"      # "synthetic" | "nyu" | "kitti" | "folder"
    c.data.scene = "indoor"           # synthetic only: "indoor" | "outdoor"
    c.data.path = ""                  # dataset root for nyu / kitti / folder
    c.data.height = 228
    c.data.width = 304
    c.data.train_size = 2048          # synthetic only: samples per epoch
    c.data.val_size = 64              # synthetic only / cap on validation samples (0 = all)
    c.data.sparse = "uniform"         # "uniform" | "lidar" | "given" (sparse input read from disk)
    c.data.num_sparse = 500           # uniform sampling: points per image
    c.data.eval_pattern = "uniform"   # validation / evaluation draws (synthetic, folder): uniform | scanlines | keypoints
    # folder data (prjax/data/folder.py: image/ or rgb/, gt/, optional sparse/, K.txt or intrinsics/):
    c.data.depth_scale = 256.0        # 16-bit depth PNG value per metre (1000 for millimetre PNGs)
    c.data.train_frames = ()          # training frames: names, 'first-last' ranges, globs; () = all but val_frames
    c.data.val_frames = ()            # validation frames; () = all but train_frames (both (): every frame, in both)
    c.data.resize_long_side = 0       # > 0: frames resized first so their long side has this many pixels
    c.data.val_whole_frames = False   # training's validation on whole frames, as evaluate.py scores them (one frame
                                      # per device per call; every validation frame one size), not centre windows
                                      # of height x width
    c.data.holdout_fraction = 0.0     # > 0: learn from scans alone: each training sample holds out this share of
                                      # its sparse points (seeded per frame and epoch) as its target, instead of
                                      # gt/; validation without gt/ scores held-out points as --holdout does
    c.data.holdout_pattern = "points"  # the training targets of scans (also mix_holdout_fraction's): "points" (random,
                                      # on the input's scan lines), "rows" (bands of image rows: between the
                                      # lines) or "mixed" (either per sample); validation always holds out points
    # mixed training (prjax/data/pipeline.py Mixed): real frames of a folder added to the training split
    c.data.mix_path = ""              # a folder of RGB-D frames (rgb/, gt/, K.txt: as folder data; or scans: below)
    c.data.mix_frames = ()            # its frames to train on (names, ranges, globs; () = all)
    c.data.mix_fraction = 0.0         # their share of every training epoch (0 = no mixing)
    c.data.mix_depth_scale = 1000.0   # its 16-bit PNG value per metre
    c.data.mix_resize_long_side = 0   # its frames resized first to this long side (0 = native)
    c.data.mix_holdout_fraction = 0.0  # > 0: a folder of scans (rgb/ + sparse/, no gt/) learnt from held-out points
    # synthetic training data made more like real frames (prjax/data/synthetic.py; pretrained/RESEARCH.md):
    c.data.sparse_density_range = (0.0, 0.0)  # (lo, hi) > 0: points per pixel, log-uniform per training frame
    c.data.sparse_patterns = ("uniform",)     # training patterns mixed per frame: uniform | scanlines | keypoints
    c.data.sensor_effects = False     # structured-light depth: noise ~ z^2, quantisation, holes (prjax/data/sensor.py)
    c.data.appearance_aug = False     # camera effects on training RGB: gamma, jitter, blur, noise, JPEG (synthetic
                                      # and folder training frames; not the frames of mix_path)
    c.data.clutter = False            # indoor rooms 2-10 m deep, more objects, wall furniture, fBm and decal textures
    c.data.rgb_dropout = 0.0          # probability that a training frame's RGB is blanked (flat grey)
    c.data.zoom_range = (1.0, 1.0)    # training focal length x a factor in [lo, hi] (log-uniform): crops of larger images
                                      # (folder frames: resized, a scan's points kept, so < 1 makes them denser)
    c.data.street_cameras = ()        # outdoor: street windows seen by these rigs' cameras and LiDARs, "kitti" |
                                      # "pandaset" (prjax/data/street.py: parallax, missing returns, beam layouts)
    c.data.augment = True             # training augmentation (each part below switchable)
    c.data.aug_scale = True
    c.data.aug_rotate = True
    c.data.aug_color = True
    c.data.aug_flip = True            # (nyu, folder: zoom [1, 1.5], rotation +-5 deg, flip, colour jitter)
    c.data.prefetch = 2               # batches prepared ahead in a background thread
    c.data.num_workers = 1            # background threads producing samples

    # --- optimiser and schedule (prjax/train.py) ---
    c.optim = ml_collections.ConfigDict()
    c.optim.lr = 1e-3
    c.optim.b1 = 0.9
    c.optim.b2 = 0.999
    c.optim.weight_decay = 1e-6       # L2 added to the gradient, as torch.optim.Adam
    c.optim.decay_factor = 0.2        # lr x 0.2 ...
    c.optim.decay_every_epochs = 5    # ... every 5 epochs
    c.optim.ema_decay = 0.0           # > 0: also keep an exponential moving average of the parameters and
                                      # BatchNorm statistics (ema <- decay ema + (1 - decay) live, every step,
                                      # from the initial ones); validation, best/ and every loaded model use it

    # --- training loop ---
    c.init_from = ""                  # fine-tune: start from this checkpoint's (or shipped model's) parameters and
                                      # BatchNorm statistics with a fresh optimiser and schedule (prjax/train.py)
    c.batch_size = 32                 # global batch, split over all devices
    c.num_epochs = 20
    c.max_steps = 0                   # > 0 stops early (tests, smoke runs)
    c.parallel = "pmap"               # "pmap" | "sharding" (jit with a sharded batch)
    c.log_every_steps = 10
    c.checkpoint_every_steps = 500    # a checkpoint every N steps and at the last step; 0: at every epoch end instead
                                      # (not both: an epoch of a few frames is a few steps, a 180 MB save each)
    c.keep_checkpoints = 3
    c.eval_every_epochs = 1
    c.num_val_pictures = 4
    c.progress_bar = True
    c.eval_max_depth = 0.0            # cap gt depth in validation metrics (m); 0 = no cap

    # --- multi-process (jax.distributed) ---
    c.distributed = ml_collections.ConfigDict()
    c.distributed.enabled = False
    c.distributed.coordinator_address = ""
    c.distributed.num_processes = 0
    c.distributed.process_id = -1
    c.distributed.coordinator_timeout = 300.0   # seconds to wait for the coordinator and every process
    c.lock()
    return c


# ============================================================================ the JSON form
def config_to_dict(config) -> dict:
    """A plain nested dict of ``config`` (what ``config.json`` in a work directory holds)."""
    return json.loads(config.to_json_best_effort())


def _merge(cfg, d: dict, prefix: str = "") -> None:
    for k, v in d.items():
        if k not in cfg:
            continue                  # a field of another schema version
        if isinstance(cfg[k], ml_collections.ConfigDict):
            if isinstance(v, dict):
                _merge(cfg[k], v, f"{prefix}{k}.")
            continue
        try:
            cfg[k] = v
        except (TypeError, ValueError) as e:
            raise ConfigError(f"saved config field {prefix}{k}={v!r} does not fit the schema: {e}") from e


def config_from_dict(d: dict) -> ml_collections.ConfigDict:
    """The schema of :func:`base_config` filled with the values of a saved ``config.json``."""
    cfg = base_config()
    _merge(cfg, d)
    return cfg


# ============================================================================ overrides
_PARSERS = {bool: absl_flags.BooleanParser(), int: absl_flags.IntegerParser(), float: absl_flags.FloatParser(),
            str: absl_flags.ArgumentParser(), tuple: tuple_parser.TupleParser()}


def flatten_dict(d: dict, prefix: str = "") -> dict:
    """A nested dict (e.g. :func:`config_to_dict`'s) as ``{"model.num_planes": 8, ...}``."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_dict(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def field_names(cfg) -> list[str]:
    """The dotted names of every leaf field of ``cfg`` (``model.num_planes``, ...)."""
    return list(flatten_dict(config_to_dict(cfg)))


def _closest(key: str, cfg) -> str:
    """'; did you mean ...?' with the closest valid field names (whole name, then the last part)."""
    names = field_names(cfg)
    close = difflib.get_close_matches(key, names, n=3, cutoff=0.6)
    if not close:     # a right last part under the wrong group, e.g. optim.learning_rate -> optim.lr
        group, _, leaf = key.rpartition(".")
        last = {n.rpartition(".")[2]: n for n in names if n.startswith(group + ".") or not group}
        close = [last[m] for m in difflib.get_close_matches(leaf, list(last), n=3, cutoff=0.5)]
    if not close:
        close = difflib.get_close_matches(key, names, n=3, cutoff=0.0)
    return f"; did you mean {' or '.join(close)}?" if close else ""


def check_inference_overrides(overrides: Sequence[str], allowed: Sequence[str]) -> None:
    """A :class:`ConfigError` line for the first ``model.*`` override outside ``allowed`` (the model fields an
    inference command may change; the checkpoint fixes the others): a field that does not exist gets a "did you
    mean" (the allowed fields first), and the line names the fields that can be overridden."""
    can = ", ".join(f"model.{f}" for f in allowed)
    for item in overrides:
        key = item.partition("=")[0]
        field = key[len("model."):] if key.startswith("model.") else None
        if field is None or field in allowed:
            continue
        if field not in base_config().model:
            close = difflib.get_close_matches(field, list(allowed), n=1, cutoff=0.6)
            hint = f"; did you mean model.{close[0]}?" if close else _closest(key, base_config())
            raise ConfigError(f"unknown config field {key!r} (in --config.{item}){hint} (of model.*, only {can} "
                              "can be overridden: the checkpoint fixes the rest)")
        raise ConfigError(f"--config.{key}: the model settings come from the checkpoint's saved config and cannot "
                          f"be overridden (of model.*, only {can} can)")


def apply_overrides(cfg, overrides: Sequence[str]):
    """Apply ``field.sub=value`` overrides (from ``--config.field.sub=value``) to ``cfg`` in place.

    Each value is parsed with the absl flag parser of the field's type (as ``ml_collections``'
    ``config_flags`` does) and set with ``update_from_flattened_dict``, so an unknown field or a
    value of the wrong type is a :class:`ConfigError` naming the field.
    """
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"config override {item!r} must look like --config.field=value")
        try:
            kind = config_path.get_type(key, cfg)
        except (KeyError, AttributeError, IndexError):
            raise ConfigError(f"unknown config field {key!r} (in --config.{item}){_closest(key, cfg)}") from None
        parser = _PARSERS.get(kind)
        if parser is None:
            raise ConfigError(f"--config.{key}: fields of type {kind.__name__} cannot be set on the command line")
        try:
            value = parser.parse(text)
            if kind is tuple and len(value) == 1 and isinstance(value[0], str) and "," in value[0]:
                # TupleParser reads an unquoted "(a,b)" / "a,b" as one string: split it into names
                value = tuple(v.strip().strip("'\"") for v in value[0].strip("()[] ").split(",") if v.strip())
            cfg.update_from_flattened_dict({key: value})
        except (absl_flags.Error, TypeError, ValueError, KeyError) as e:
            raise ConfigError(f"bad value for --config.{key}: {text!r} ({e})") from e
    return cfg


# ============================================================================ validation
def trained_working_size(config) -> tuple[int, str | None]:
    """The long side a run trains its frames at (``data.resize_long_side``, else with mixing
    ``data.mix_resize_long_side``) and the field that sets it; (0, None) for frames at their own size."""
    d = config.data
    if int(d.get("resize_long_side", 0) or 0) > 0:
        return int(d.resize_long_side), "data.resize_long_side"
    if float(d.get("mix_fraction", 0.0) or 0.0) > 0 and int(d.get("mix_resize_long_side", 0) or 0) > 0:
        return int(d.mix_resize_long_side), "data.mix_resize_long_side"
    return 0, None


def run_config(config) -> tuple[ml_collections.ConfigDict, str | None]:
    """(the config a training run saves as its ``config.json``, a one-line note or None). A run trained at a
    working size (:func:`trained_working_size`) predicts at it: its saved ``model.inference_max_side`` is that
    size (unless set), so evaluate, predict, ship and export run larger frames at the size the network learned."""
    side, field = trained_working_size(config)
    if not side or int(config.model.get("inference_max_side", 0) or 0):
        return config, None
    saved = config_from_dict(config_to_dict(config))
    saved.model.inference_max_side = side
    return saved, (f"note: config.json saves model.inference_max_side={side} ({field}={side}, the size this run "
                   "trains at): evaluate, predict, ship and export run larger frames at that size (pass "
                   "--config.model.inference_max_side=0 there for the full size)")


def validate_config(config: ml_collections.ConfigDict, *, num_devices: int | None = None,
                    num_processes: int | None = None) -> None:
    """Raise :class:`ConfigError` naming the field(s) of every config error, before anything compiles.

    Checks value ranges and names (model, plane setup, dataset, sparse mode,
    parallel mode, dtype), that the global batch splits evenly over processes
    and devices, and that a real dataset's ``data.path`` exists. Unknown
    fields are already rejected by the locked ConfigDict.
    """
    errors: list[str] = []

    def need(cond, msg):
        if not cond:
            errors.append(msg)

    _check_model(config, need)
    _check_data(config.data, need)
    _check_optim(config.optim, need)
    _check_run(config, need, num_devices, num_processes)
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


def _check_model(config, need) -> None:
    """model.* and loss.* (``need(condition, message)`` collects the messages of the failed conditions)."""
    m = config.model
    models = tuple(MODELS)
    need(m.name in models, f"model.name={m.name!r}: unknown model; expected one of {models}")
    need(m.plane_setup in pr.SETUPS,
         f"model.plane_setup={m.plane_setup!r}: unknown plane setup; expected one of {pr.SETUPS}")
    need(isinstance(m.num_planes, int) and m.num_planes >= 2,
         f"model.num_planes={m.num_planes!r}: need an int >= 2")
    need(0 <= m.min_depth < m.max_depth,
         f"model.min_depth={m.min_depth}, model.max_depth={m.max_depth}: need 0 <= min_depth < max_depth")
    need(m.plane_setup not in ("DR", "DA") or m.min_depth > 0,
         f"model.min_depth={m.min_depth}: disparity setups need min_depth > 0")
    need(m.dtype in DTYPES, f"model.dtype={m.dtype!r}: expected one of {DTYPES}")
    need(isinstance(m.gf_radius, int) and m.gf_radius >= 1, f"model.gf_radius={m.gf_radius!r}: need an int >= 1")
    need(m.gf_eps > 0, f"model.gf_eps={m.gf_eps}: need > 0")
    need(0 <= config.loss.ce_weight, f"loss.ce_weight={config.loss.ce_weight}: need >= 0")
    need(m.prior in PRIORS, f"model.prior={m.prior!r}: expected one of {PRIORS}")
    need(m.prior == "none" or m.name == "prnet", f"model.prior={m.prior!r} needs model.name='prnet'")
    need(not m.prior_skip or m.prior != "none", "model.prior_skip=True needs a model.prior")
    need(not m.prior_gate or m.prior != "none", "model.prior_gate=True needs a model.prior")
    need(not m.get("gate_spread") or (m.prior_gate and m.prior_fill == "linear"),
         "model.gate_spread=True feeds the gate the flatness of the linear prior's triangles: it needs "
         "model.prior_gate=True and model.prior_fill='linear'")
    need(m.prior_fill in PRIOR_FILLS, f"model.prior_fill={m.prior_fill!r}: expected one of "
         f"{PRIOR_FILLS}")
    need(m.prior_fill == "pushpull" or m.prior == "pyramid",
         f"model.prior_fill={m.prior_fill!r} feeds the prior branch: it needs model.prior='pyramid'")
    need(not m.inference_max_side,
         f"model.inference_max_side={m.inference_max_side}: an inference-time setting (evaluate / predict); "
         "training runs at the frame size: set data.resize_long_side (folder frames) and the run saves it as "
         "its model.inference_max_side")
    for field in ("inference_scales", "inference_flat_spread"):
        need(not m.get(field), f"model.{field}={m.get(field)!r}: an inference-time setting (evaluate / predict), "
             "not one of training")
    flat = config.loss.get("flat_spread", 0.0)
    need(math.isfinite(flat) and flat >= 0, f"loss.flat_spread={flat!r}: must be finite and >= 0 (0 = off)")
    need(not flat or m.prior_fill == "linear",
         f"loss.flat_spread={flat} pulls the depth to the linear prior: it needs model.prior_fill='linear'")
    need(config.loss.residual_from_depth in RESIDUAL_FROM_DEPTH,
         f"loss.residual_from_depth={config.loss.residual_from_depth!r}: expected one of {RESIDUAL_FROM_DEPTH}")
    need(config.loss.residual_target in RESIDUAL_TARGETS,
         f"loss.residual_target={config.loss.residual_target!r}: expected one of {RESIDUAL_TARGETS}")


def _check_data(d, need) -> None:
    """data.*, and a real dataset's path."""
    datasets = tuple(pipeline.DATASETS)
    need(d.dataset in datasets, f"data.dataset={d.dataset!r}: unknown dataset; expected one of {datasets}")
    need(d.sparse in SPARSE_MODES, f"data.sparse={d.sparse!r}: expected one of {SPARSE_MODES}")
    need(d.height > 0 and d.width > 0, f"data.height/width={d.height}x{d.width}: need positive sizes")
    need(d.num_sparse > 0 or d.sparse == "given", f"data.num_sparse={d.num_sparse}: need > 0")
    need(d.prefetch >= 0 and d.num_workers >= 1,
         f"data.prefetch={d.prefetch}, data.num_workers={d.num_workers}: need prefetch >= 0, num_workers >= 1")
    lo, hi = (tuple(d.sparse_density_range) + (0.0, 0.0))[:2]
    need(len(d.sparse_density_range) == 2 and (hi == 0 or 0 < lo <= hi),
         f"data.sparse_density_range={tuple(d.sparse_density_range)}: need (lo, hi) with 0 < lo <= hi, or (0, 0)")
    need(len(d.sparse_patterns) > 0 and set(d.sparse_patterns) <= set(PATTERNS),
         f"data.sparse_patterns={tuple(d.sparse_patterns)}: expected a non-empty subset of {PATTERNS}")
    need(0.0 <= d.rgb_dropout <= 1.0, f"data.rgb_dropout={d.rgb_dropout}: need a probability in [0, 1]")
    need(d.eval_pattern in PATTERNS, f"data.eval_pattern={d.eval_pattern!r}: expected one of {PATTERNS}")
    need(d.depth_scale > 0 and math.isfinite(d.depth_scale),
         f"data.depth_scale={d.depth_scale}: need a positive number (16-bit PNG value per metre)")
    need(d.resize_long_side >= 0, f"data.resize_long_side={d.resize_long_side}: need >= 0 (0 = native size)")
    need(0.0 <= d.mix_fraction < 1.0, f"data.mix_fraction={d.mix_fraction}: need a share in [0, 1)")
    need(d.get("holdout_pattern", "points") in HOLDOUT_PATTERNS,
         f"data.holdout_pattern={d.get('holdout_pattern')!r}: expected one of {HOLDOUT_PATTERNS}")
    for field in ("holdout_fraction", "mix_holdout_fraction"):
        need(0.0 <= d[field] < 1.0, f"data.{field}={d[field]}: need a fraction in [0, 1) (0 = train on gt/)")
    need(not d.holdout_fraction or d.dataset == "folder",
         f"data.holdout_fraction={d.holdout_fraction} holds out points of folder data: it needs data.dataset='folder' "
         "(a mixed-in folder: data.mix_holdout_fraction)")
    need(not d.mix_holdout_fraction or d.mix_fraction,
         f"data.mix_holdout_fraction={d.mix_holdout_fraction} applies to the mixed-in folder: it needs "
         "data.mix_fraction > 0")
    need(not d.mix_path or d.mix_fraction > 0,
         f"data.mix_path={d.mix_path!r} without data.mix_fraction (0: no mixing): set the share of every epoch "
         "its frames take, e.g. --config.data.mix_fraction=0.5, or leave data.mix_path empty")
    need(not d.mix_fraction or (d.mix_path and os.path.isdir(os.path.expanduser(d.mix_path))),
         f"data.mix_fraction={d.mix_fraction} needs data.mix_path, an existing folder (got {d.mix_path!r})")
    need(not d.val_whole_frames or d.dataset == "folder",
         f"data.val_whole_frames validates on a folder's whole frames: it needs data.dataset='folder', not "
         f"{d.dataset!r}")
    need(all(isinstance(x, str) for x in tuple(d.train_frames) + tuple(d.val_frames)),
         f"data.train_frames={tuple(d.train_frames)}, data.val_frames={tuple(d.val_frames)}: need names (strings)")
    zl, zh = (tuple(d.zoom_range) + (1.0, 1.0))[:2]
    need(len(d.zoom_range) == 2 and 0 < zl <= zh, f"data.zoom_range={tuple(d.zoom_range)}: need 0 < lo <= hi")
    if d.dataset == "synthetic":
        need(d.scene in ("indoor", "outdoor"), f"data.scene={d.scene!r}: expected 'indoor' or 'outdoor'")
        need(d.train_size > 0, f"data.train_size={d.train_size}: need > 0 for synthetic data")
        need(d.val_size > 0, f"data.val_size={d.val_size}: need > 0 for synthetic data")
        need(d.sparse != "given", "data.sparse='given' needs a dataset with sparse input on disk, not synthetic")
        cams = tuple(d.street_cameras)
        need(not cams or (d.scene == "outdoor" and set(cams) <= {"kitti", "pandaset"}),
             f"data.street_cameras={cams}: street rigs are 'kitti' and 'pandaset', with data.scene='outdoor'")
    elif d.dataset in datasets:
        if not d.path:
            need(False, f"data.path is empty: {d.dataset} needs its dataset root, "
                          f"e.g. --config.data.path=/path/to/{d.dataset}")
        elif not os.path.isdir(os.path.expanduser(d.path)):
            need(False, f"data.path={d.path!r}: no such directory (dataset {d.dataset})")


def _check_optim(o, need) -> None:
    need(o.lr > 0, f"optim.lr={o.lr}: need > 0")
    need(0 <= o.b1 < 1 and 0 <= o.b2 < 1, f"optim.b1={o.b1}, optim.b2={o.b2}: need values in [0, 1)")
    need(o.weight_decay >= 0, f"optim.weight_decay={o.weight_decay}: need >= 0")
    need(0 < o.decay_factor <= 1, f"optim.decay_factor={o.decay_factor}: need 0 < factor <= 1")
    need(o.decay_every_epochs >= 1, f"optim.decay_every_epochs={o.decay_every_epochs}: need >= 1")
    need(0 <= o.ema_decay < 1, f"optim.ema_decay={o.ema_decay}: need 0 (off) <= decay < 1")


def _check_run(config, need, num_devices: int | None, num_processes: int | None) -> None:
    """The run's own fields, the batch split over processes and devices, config.distributed."""
    need(config.num_epochs >= 1, f"num_epochs={config.num_epochs}: need >= 1")
    need(config.max_steps >= 0, f"max_steps={config.max_steps}: need >= 0 (0 = no limit)")
    need(config.log_every_steps >= 1, f"log_every_steps={config.log_every_steps}: need >= 1")
    need(config.checkpoint_every_steps >= 0,
         f"checkpoint_every_steps={config.checkpoint_every_steps}: need >= 0 (0 = epoch ends only)")
    need(config.keep_checkpoints >= 1, f"keep_checkpoints={config.keep_checkpoints}: need >= 1")
    need(config.eval_every_epochs >= 1, f"eval_every_epochs={config.eval_every_epochs}: need >= 1")
    need(config.num_val_pictures >= 0, f"num_val_pictures={config.num_val_pictures}: need >= 0")
    need(config.eval_max_depth >= 0, f"eval_max_depth={config.eval_max_depth}: need >= 0 (0 = no cap)")
    need(config.parallel in PARALLEL_MODES,
         f"parallel={config.parallel!r}: expected one of {PARALLEL_MODES}")

    n_proc = jax.process_count() if num_processes is None else num_processes
    n_dev = jax.device_count() if num_devices is None else num_devices
    if config.batch_size < 1:
        need(False, f"batch_size={config.batch_size}: need >= 1")
    elif config.batch_size % n_dev or config.batch_size % n_proc:
        need(False, f"batch_size={config.batch_size} cannot be split evenly over {n_dev} device(s) in "
             f"{n_proc} process(es); use a multiple of {n_dev} (e.g. --config.batch_size="
             f"{n_dev * max(1, config.batch_size // n_dev)})")
    if config.distributed.enabled:
        dd = config.distributed
        need(dd.num_processes >= 0, f"distributed.num_processes={dd.num_processes}: need >= 0 (0 = from env)")
        need(dd.process_id >= -1, f"distributed.process_id={dd.process_id}: need >= -1 (-1 = from env)")
        need(dd.coordinator_timeout > 0, f"distributed.coordinator_timeout={dd.coordinator_timeout}: need > 0 "
             "(seconds; --coordinator_timeout)")
