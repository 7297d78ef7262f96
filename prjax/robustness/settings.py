"""The settings of the robustness protocols (:data:`FULL`, :data:`QUICK`) and their seeding: every random
input of the report is drawn from :func:`protocol_rng` (seed, frame index, protocol, setting), and the
frames are a seeded subset of the evaluation split (:func:`select_frames`)."""
from __future__ import annotations

import dataclasses

import numpy as np

from prjax.data.sparse import PATTERNS
from prjax.errors import UsageError

__all__ = ["FULL", "PROTOCOLS", "QUICK", "REPORT_METRICS", "Settings", "ordinal", "protocol_rng", "select_frames",
           "setting_id", "table_scale"]

REPORT_METRICS = (("rmse", "RMSE"), ("mae", "MAE"), ("rel", "REL"))   # the metrics of the report's tables
PROTOCOLS = ("frames", "standard", "density", "patterns", "beams", "outliers", "noise", "calibration")
_TAG = 0x0B57  # separates the robustness streams from the training / evaluation streams


@dataclasses.dataclass(frozen=True)
class Settings:
    """The settings of every protocol (:data:`FULL`, or :data:`QUICK` for a smoke run)."""
    densities: tuple[int, ...] = (5, 50, 100, 200, 500, 1000, 5000, 20000)
    patterns: tuple[str, ...] = PATTERNS
    pattern_points: int = 500
    beam_steps: tuple[int, ...] = (2, 4, 8)            # keep every k-th ring: 64 -> 32 / 16 / 8 beams
    outlier_fractions: tuple[float, ...] = (0.01, 0.05, 0.10)
    noise_sigmas: tuple[float, ...] = (0.01, 0.05, 0.10)
    sparsification_steps: int = 100                    # fractions 0, 1/steps, ..., (steps-1)/steps
    reliability_bins: int = 10
    max_frames: int = 10

    def check(self) -> "Settings":
        if any(int(n) < 1 for n in self.densities):
            raise UsageError(f"densities must be >= 1 point, got {self.densities}")
        if not set(self.patterns) <= set(PATTERNS):
            raise UsageError(f"patterns must be some of {PATTERNS}, got {self.patterns}")
        if any(int(k) < 2 for k in self.beam_steps):
            raise UsageError(f"beam steps (keep every k-th ring) must be >= 2, got {self.beam_steps}")
        if any(not 0 < f <= 1 for f in self.outlier_fractions):
            raise UsageError(f"outlier fractions must be in (0, 1], got {self.outlier_fractions}")
        if any(not s > 0 for s in self.noise_sigmas):
            raise UsageError(f"noise sigmas must be > 0, got {self.noise_sigmas}")
        if self.sparsification_steps < 2 or self.reliability_bins < 1:
            raise UsageError("sparsification_steps must be >= 2 and reliability_bins >= 1")
        return self


FULL = Settings()

QUICK = Settings(densities=(5, 50, 500, 5000), beam_steps=(2, 4), outlier_fractions=(0.05,), noise_sigmas=(0.05,),
                 max_frames=2)


def protocol_rng(seed: int, index: int, protocol: str, setting: int = 0) -> np.random.Generator:
    """The generator of one random input: depends only on (seed, frame index, protocol, setting)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    return np.random.default_rng(np.random.SeedSequence(
        [int(seed), _TAG, int(index), PROTOCOLS.index(protocol), int(setting)]))


def setting_id(value: float) -> int:
    """An integer id of a fractional setting (1e-4 resolution) for :func:`protocol_rng`."""
    return int(round(float(value) * 10000))


def ordinal(k: int) -> str:
    k = int(k)
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"


def select_frames(num_available: int, num: int, seed: int = 0) -> list[int]:
    """``num`` distinct frame indices out of ``num_available`` (seeded, sorted); all when ``num`` is 0 or
    at least ``num_available``."""
    if num <= 0 or num >= num_available:
        return list(range(num_available))
    rng = protocol_rng(seed, num_available, "frames")
    return sorted(int(i) for i in rng.choice(num_available, size=int(num), replace=False))


def table_scale(units: str) -> tuple[float, str]:
    """(factor from metres, unit name) of RMSE / MAE in the table units."""
    return (1000.0, "mm") if units == "kitti" else (1.0, "m")
