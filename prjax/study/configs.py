"""The study's budget (``configs/study.py``, the ``--quick`` overrides), each variant's training config and the
common held-out set's config; where the study lives."""
from __future__ import annotations

import copy
import os
import pathlib

from prjax.config import CONFIG_DIR, load_config_module
from prjax.study.variants import Variant

__all__ = ["DEFAULT_REALDATA", "REPO", "SOURCE_TREE", "apply_quick", "eval_config", "load_study_config", "variant_config"]

REPO = pathlib.Path(__file__).resolve().parents[2]
SOURCE_TREE = (REPO / "pyproject.toml").is_file()     # a checkout or editable install (not site-packages)
DEFAULT_REALDATA = pathlib.Path(os.environ.get("PRJAX_REALDATA", REPO.parent / "shared" / "realdata"))


def load_study_config():
    """(base training config, study settings) of ``configs/study.py``."""
    mod = load_config_module(CONFIG_DIR / "study.py")
    return mod.get_config(), mod.get_study_settings()


def apply_quick(config, settings):
    """CI-size budget: tiny images, a few steps (3: one epoch, one checkpoint save), 1 seed, 4 held-out images."""
    config.update_from_flattened_dict({
        "data.height": 32, "data.width": 48, "data.num_sparse": 40, "batch_size": 2, "num_epochs": 1,
        "data.train_size": 6, "data.val_size": 2, "eval_every_epochs": 1, "log_every_steps": 1})
    settings.update_from_flattened_dict({"seeds": (0,), "eval_images": 4, "eval_batch": 2})
    return config, settings


def variant_config(base, variant: Variant, seed: int):
    """The training config of ``variant`` with ``seed`` (a copy of ``base``)."""
    if not variant.trained:
        raise ValueError(f"variant {variant.key!r} is not trained")
    c = copy.deepcopy(base)
    c.update_from_flattened_dict(dict(variant.overrides))
    c.seed = int(seed)
    return c


def eval_config(base, settings):
    """The common held-out set: synthetic val split of data seed ``eval_seed``, ``eval_images`` frames."""
    c = copy.deepcopy(base)
    c.seed = int(settings.eval_seed)
    c.data.val_size = int(settings.eval_images)
    return c
