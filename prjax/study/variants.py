"""What the ablation study compares: the variants (the full model, one change each, the regression baseline,
the learning-free baselines) and the paper's claimed directions between them."""
from __future__ import annotations

import dataclasses
from typing import Sequence

from prjax.errors import UsageError

__all__ = ["BASELINE_KEYS", "CLAIMS", "TRAINED_KEYS", "VARIANTS", "VARIANT_BY_KEY", "Claim", "Variant",
           "parse_seeds", "parse_variants"]


# ============================================================================ variants
@dataclasses.dataclass(frozen=True)
class Variant:
    key: str
    label: str
    change: str                              # what differs from the full model, for the table
    overrides: tuple = ()                    # ((dotted config field, value), ...)
    paper_rmse: float | None = None          # paper table "ablation", NYU Depth V2, RMSE [m]
    trained: bool = True
    baseline: str | None = None              # prjax.evaluate baseline method for untrained rows


VARIANTS: tuple[Variant, ...] = (
    Variant("full", "PR-Net (full)", "UR, D=8, guided filter, confidence", (), 0.104),
    Variant("UA", "plane setup UA", "uniform & absolute planes (min_depth..max_depth)",
            (("model.plane_setup", "UA"),), 0.113),
    Variant("DR", "plane setup DR", "disparity-spaced & relative planes", (("model.plane_setup", "DR"),), 0.114),
    Variant("DA", "plane setup DA", "disparity-spaced & absolute planes", (("model.plane_setup", "DA"),), 0.117),
    Variant("D4", "4 planes", "D = 4", (("model.num_planes", 4),), 0.111),
    Variant("D16", "16 planes", "D = 16", (("model.num_planes", 16),), 0.105),
    Variant("D32", "32 planes", "D = 32", (("model.num_planes", 32),), 0.106),
    Variant("no_gf", "no guided filter", "no l(p) filtering", (("model.guided_filter", False),), 0.105),
    Variant("no_conf", "no confidence", "residual loss not confidence-weighted",
            (("loss.use_confidence", False),), 0.122),
    Variant("regression", "direct regression", "same encoder-decoder, regresses depth (L1)",
            (("model.name", "regression"),), None),
    Variant("linear", "linear interpolation", "Delaunay-barycentric interpolation of the points, no training",
            (), None, trained=False, baseline="linear"),
    Variant("classical", "classical fill", "IP-Basic-style morphological fill, no training", (), None,
            trained=False, baseline="classical"),
    Variant("nearest", "nearest neighbour", "nearest sparse point, no training", (), None,
            trained=False, baseline="nearest"),
    Variant("mean_sparse", "mean sparse depth", "each image's mean sparse depth everywhere (a constant)",
            (), None, trained=False, baseline="mean_sparse"),
)
VARIANT_BY_KEY = {v.key: v for v in VARIANTS}
TRAINED_KEYS = tuple(v.key for v in VARIANTS if v.trained)
BASELINE_KEYS = tuple(v.key for v in VARIANTS if not v.trained)


@dataclasses.dataclass(frozen=True)
class Claim:
    """The paper's direction "``better`` has a lower RMSE than ``worse``"."""
    text: str
    better: str
    worse: str
    source: str = "ablation table"


CLAIMS: tuple[Claim, ...] = (
    Claim("UR planes better than UA (relative beats absolute, uniform)", "full", "UA"),
    Claim("UR planes better than DR (uniform beats disparity, relative)", "full", "DR"),
    Claim("UR planes better than DA", "full", "DA"),
    Claim("UA better than DA (uniform beats disparity, absolute)", "UA", "DA"),
    Claim("DR better than DA (relative beats absolute, disparity)", "DR", "DA"),
    Claim("D=8 better than D=4", "full", "D4"),
    Claim("D=8 better than D=16", "full", "D16"),
    Claim("D=8 better than D=32", "full", "D32"),
    Claim("D=16 better than D=4 (more planes than 4 help)", "D16", "D4"),
    Claim("guided filter on l(p) helps", "full", "no_gf"),
    Claim("confidence-guided residual loss helps", "full", "no_conf"),
    Claim("PR-Net better than direct regression", "full", "regression",
          "the paper's premise (no number in the table)"),
    Claim("PR-Net better than linear interpolation", "full", "linear", "not in the paper"),
    Claim("PR-Net better than the classical fill", "full", "classical", "not in the paper"),
)


def parse_variants(text: str | None) -> list[str]:
    """``"full,UA"`` -> keys in table order; None/"all" -> every variant. Unknown names or none: UsageError."""
    if text is None or text == "all":
        return [v.key for v in VARIANTS]
    keys = [k.strip() for k in text.split(",") if k.strip()]
    if not keys:
        raise UsageError(f"--variants {text!r} names no variant; give some of {[v.key for v in VARIANTS]} "
                         "or 'all'")
    bad = [k for k in keys if k not in VARIANT_BY_KEY]
    if bad:
        raise UsageError(f"unknown variant(s) {bad}; expected some of {[v.key for v in VARIANTS]}")
    return [v.key for v in VARIANTS if v.key in keys]


def parse_seeds(text: str | None, default: Sequence[int]) -> list[int]:
    """``"0,1"`` -> [0, 1]; None -> ``default``. Not distinct integers from 0 to 2**31 - 1: UsageError."""
    if text is None:
        return list(default)
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UsageError(f"--seeds must be comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds must name distinct integers, got {text!r}")
    bad = [s for s in seeds if not 0 <= s < 2 ** 31]
    if bad:
        raise UsageError(f"--seeds must be integers from 0 to 2**31 - 1, got {bad[0]}")
    return seeds
