"""The configuration schema shared by every config in ``configs/``.

``base_config()`` returns a locked ``ml_collections.ConfigDict`` holding every
field prjax reads, with the paper's NYU values as defaults; the files in
``configs/`` start from it and change what differs. Locking makes a misspelt
override (``--config.optim.lr=...``) an error instead of a silent no-op.

Sub-configs are read only by their own module (DESIGN.md):
``model`` -> prjax/model.py, ``loss`` -> prjax/losses.py,
``data`` -> prjax/data/, ``optim`` -> prjax/train.py.
"""
import importlib.util
import pathlib
import types

import ml_collections

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[1] / "configs"


class ConfigFileError(ValueError):
    """A config file that is missing, does not load, or has no ``get_config()``."""


def load_config_module(path) -> types.ModuleType:
    """Import a config file (``configs/*.py`` or a user's) as a module."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise ConfigFileError(f"config file not found: {p}")
    spec = importlib.util.spec_from_file_location(f"prjax_cfg_{p.stem}", p)
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except Exception as e:  # noqa: BLE001 -- a broken user file
        raise ConfigFileError(f"cannot load config file {p}: {type(e).__name__}: {e}") from e
    if not hasattr(mod, "get_config"):
        raise ConfigFileError(f"config file {p} has no get_config()")
    return mod


def load_config_file(path) -> ml_collections.ConfigDict:
    """``get_config()`` of a config file; a bare name such as ``"nyu"`` means ``configs/nyu.py``."""
    p = pathlib.Path(path)
    if p.suffix != ".py" and not p.exists():
        p = CONFIG_DIR / f"{p}.py"
    return load_config_module(p).get_config()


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

    # --- loss (prjax/losses.py) ---
    c.loss = ml_collections.ConfigDict()
    c.loss.ce_weight = 0.7            # lambda of L_P
    c.loss.use_confidence = True      # confidence-weighted residual loss (sec. 3.4)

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
    c.data.augment = True             # training augmentation (each part below switchable)
    c.data.aug_scale = True
    c.data.aug_rotate = True
    c.data.aug_color = True
    c.data.aug_flip = True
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

    # --- training loop ---
    c.batch_size = 32                 # global batch, split over all devices
    c.num_epochs = 20
    c.max_steps = 0                   # > 0 stops early (tests, smoke runs)
    c.parallel = "pmap"               # "pmap" | "sharding" (jit with a sharded batch)
    c.log_every_steps = 10
    c.checkpoint_every_steps = 500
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
    c.lock()
    return c
